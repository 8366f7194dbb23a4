"""Reliability checks on a tiny training run, in process: damaged checkpoints, a full disk and
non-finite values (``experiments/reliability.py`` runs them; the kill soak is ``kills.py``).

Each check returns ``{"tried": n, "passed": m, "cases": [...]}``; a case records what was
done to the run, what the code said, and whether that is what the issue asks for.
"""
from __future__ import annotations

import contextlib
import errno
import io
import os
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Callable

import numpy as np

from ...rundir import RunDir

REPO = Path(__file__).resolve().parents[3]

# The smallest network the pipeline accepts at a size the tiny synthetic drives have. Every
# step logged and a checkpoint every 2 steps, so that a kill or a fault always has a
# previous checkpoint and a metrics line to damage.
TINY = ["data.height=32", "data.width=128", "model.num_blocks=4", "model.width_multiplier=0.125",
        "model.fc_units=[16, 16]", "model.pose_cnn_widths=[4, 8, 8, 16, 16, 16, 16]",
        "loss.num_scales=2", "train.batch_size=2", "train.log_every=1", "train.val_every=0",
        "train.image_every=0", "train.checkpoint_every=2", "train.keep_checkpoints=3",
        "data.augment_color=false", "data.num_parallel_calls=1",
        # No XLA (the cpu preset's): each restart would recompile the step.
        "train.jit_compile=false"]


def tiny_config(*extra: str):
    from st_monodepth.config import Config
    return Config.load("cpu").override(TINY + list(extra))


def make_tiny_data(out: Path) -> Path:
    """A 3-drive synthetic KITTI raw root at 128x32 (a few seconds to render)."""
    from st_monodepth.data.synthetic import SyntheticConfig, generate
    if not (out / "meta.json").is_file():
        generate(out, SyntheticConfig(drives=3, frames=10, height=32, width=128, test_drives=1,
                                      val_drives=1, seed=5), log=None)
    return out


def trainer_for(cfg, data: Path, run_dir: Path, transform: Callable | None = None):
    """A Trainer on the tiny data; ``transform(dataset, skip)`` can poison batches."""
    from st_monodepth import training
    from st_monodepth.data import kitti, pipeline
    ds = kitti.RawDataset(data / "raw", kitti.read_split(data / "splits" / "train_files.txt"),
                          cfg.data.src_offsets)

    def train_data(skip):
        out = pipeline.make_dataset(ds, cfg.data, cfg.train.batch_size, training=True,
                                    seed=cfg.train.seed, repeat=True, skip_batches=skip)
        return transform(out, skip) if transform else out
    return training.Trainer(cfg, run_dir, train_data)


def checkpoint_problems(directory: Path) -> list[str]:
    """Every ckpt-N on disk read back tensor by tensor; the ones that fail, with why."""
    import tensorflow as tf
    from st_monodepth.checkpoints import checkpoint_prefixes
    bad = []
    for prefix in checkpoint_prefixes(directory):
        try:
            reader = tf.train.load_checkpoint(prefix)
            for name in reader.get_variable_to_shape_map():
                value = reader.get_tensor(name)
                if np.issubdtype(np.asarray(value).dtype, np.floating) and \
                        not np.all(np.isfinite(value)):
                    bad.append(f"{prefix}: non-finite {name}")
        except (tf.errors.OpError, ValueError) as e:
            bad.append(f"{prefix}: {str(e).splitlines()[0]}")
    return bad


def _case(cases: list, name: str, ok: bool, said: str) -> None:
    cases.append({"case": name, "ok": bool(ok), "said": said.strip()[:400]})


def _summary(cases: list) -> dict:
    return {"tried": len(cases), "passed": sum(c["ok"] for c in cases), "cases": cases}


@contextlib.contextmanager
def _stderr() -> io.StringIO:
    import tensorflow as tf
    tf.get_logger()   # bound to the real stderr before it is redirected, not to the buffer
    buf = io.StringIO()
    with contextlib.redirect_stderr(buf):
        yield buf


# --------------------------------------------------------------------------------------------
# Damaged checkpoints
# --------------------------------------------------------------------------------------------
def _newest(run: Path) -> str:
    from st_monodepth.checkpoints import checkpoint_prefixes
    return checkpoint_prefixes(RunDir(run).checkpoints)[-1]


def _data_file(prefix: str) -> Path:
    return next(Path(prefix).parent.glob(Path(prefix).name + ".data-*"))


def _truncate(prefix):
    f = _data_file(prefix)
    f.write_bytes(f.read_bytes()[: f.stat().st_size // 2])


def _zero_data(prefix):
    _data_file(prefix).write_bytes(b"")


def _zero_index(prefix):
    Path(prefix + ".index").write_bytes(b"")


def _garbage(prefix):
    f = _data_file(prefix)
    f.write_bytes(np.random.default_rng(0).bytes(f.stat().st_size))


def _unreadable(prefix):
    # A directory where the data file was: unreadable even for root, unlike chmod 000.
    f = _data_file(prefix)
    f.unlink()
    f.mkdir()


def _state_garbage(prefix):
    (Path(prefix).parent / "checkpoint").write_bytes(b"\x00\xff not a checkpoint state {{")


def _state_deleted(prefix):
    (Path(prefix).parent / "checkpoint").unlink()


DAMAGE = {"truncated data file": _truncate, "zero-byte data file": _zero_data,
          "zero-byte index file": _zero_index, "random bytes in the data file": _garbage,
          "unreadable data file (a directory)": _unreadable,
          "garbled checkpoint state file": _state_garbage,
          "deleted checkpoint state file": _state_deleted}


def check_damaged_checkpoints(work: Path, data: Path, quick: bool = False) -> dict:
    """Damage the newest checkpoint of a 6-step run in each way, then resume: the resume
    must fall back to an older checkpoint and say so, or refuse naming the file."""
    from st_monodepth.errors import STError
    cfg = tiny_config()
    base = work / "damage_base"
    if not base.exists():
        trainer_for(cfg, data, base).fit(steps=6, progress=False)     # ckpt-2, -4, -6
    cases: list = []
    kinds = list(DAMAGE)[:3] if quick else list(DAMAGE)
    for kind in kinds:
        run = work / f"damage_{kind.split()[0]}_{kinds.index(kind)}"
        shutil.rmtree(run, ignore_errors=True)
        shutil.copytree(base, run)
        DAMAGE[kind](_newest(run))
        with _stderr() as err:
            try:
                step = trainer_for(cfg, data, run).restore()
                said = err.getvalue()
                ok = (step == 4 and "ckpt-6" in said and "previous good" in said) or \
                     (step == 6 and kind.endswith("state file"))
                _case(cases, kind, ok, f"resumed at step {step}; {said}")
            except STError as e:
                _case(cases, kind, "ckpt-6" in str(e), f"refused: {e}")
    for kind, overrides in (("another architecture", ["model.arch=separate"]),
                            ("another config (encoder widths)", ["model.width_multiplier=0.25"])):
        if quick and kind.startswith("another config"):
            continue
        try:
            with _stderr() as err:
                step = trainer_for(tiny_config(*overrides), data, base).restore()
            _case(cases, kind, False, f"silently resumed at step {step}: {err.getvalue()}")
        except STError as e:
            _case(cases, kind, "ckpt-6" in str(e) and "ckpt-2" in str(e), f"refused: {e}")
    if not quick:
        _case(cases, *_all_damaged_via_cli(work, data, base))
    return _summary(cases)


def _all_damaged_via_cli(work: Path, data: Path, base: Path) -> tuple[str, bool, str]:
    """Every checkpoint truncated, resumed through tools/train.py: one line naming them, exit
    code 2, no Python or TF traceback."""
    run = work / "damage_all"
    shutil.rmtree(run, ignore_errors=True)
    shutil.copytree(base, run)
    from st_monodepth.checkpoints import checkpoint_prefixes
    for prefix in checkpoint_prefixes(RunDir(run).checkpoints):
        _truncate(prefix)
    r = subprocess.run([sys.executable, str(REPO / "tools" / "train.py"), "--data",
                        str(data / "raw"), "--split", str(data / "splits" / "train_files.txt"),
                        "--out", str(run), "--resume", "--steps", "8", "--no-progress"],
                       capture_output=True, text=True, timeout=600,
                       env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"})
    said = r.stderr.strip().splitlines()
    tail = "\n".join(said[-4:])
    ok = r.returncode == 2 and "Traceback" not in r.stderr and "ckpt-2" in r.stderr
    return "every checkpoint truncated (tools/train.py --resume)", ok, tail


# --------------------------------------------------------------------------------------------
# Disk full
# --------------------------------------------------------------------------------------------
def _enospc(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


@contextlib.contextmanager
def small_filesystem(mount_point: Path, size_kb: int):
    """A tmpfs of ``size_kb`` at ``mount_point`` (root only); yields False where mounting is
    not permitted, so the caller falls back to injecting the fault."""
    mount_point.mkdir(parents=True, exist_ok=True)
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size_kb}k", "tmpfs",
                        str(mount_point)], capture_output=True, text=True)
    try:
        yield r.returncode == 0
    finally:
        if r.returncode == 0:
            subprocess.run(["umount", "-l", str(mount_point)], capture_output=True)


def _fill(directory: Path, keep_kb: int = 0) -> Path:
    """Fill the filesystem of ``directory`` to the last byte, then free ``keep_kb``."""
    filler = directory / "filler"
    with open(filler, "wb", buffering=0) as f:
        try:
            while True:
                f.write(b"\0" * 65536)
        except OSError:
            pass
        try:
            while True:
                f.write(b"\0")
        except OSError:
            pass
    if keep_kb:
        os.truncate(filler, max(0, filler.stat().st_size - keep_kb * 1024))
    return filler


def check_disk_full(work: Path, data: Path, quick: bool = False) -> dict:
    """A checkpoint, a metrics append and an export that hit a full disk: the error says the
    disk is full, the previous checkpoint still loads and the run resumes once space is back.

    On a real full filesystem (a small tmpfs) where mounting is permitted, otherwise (and in
    the quick form, which also leaves out the export) with ENOSPC injected at the write
    calls. One trainer serves every case, so the step is traced once."""
    import tensorflow as tf
    from st_monodepth import export, rundir, training
    from st_monodepth.errors import DiskFullError
    cfg = tiny_config()
    cases: list = []
    mount = work / "small_fs"
    with small_filesystem(mount, 24 * 1024) if not quick else contextlib.nullcontext(False) as real:
        run = (mount if real else work) / "full"
        shutil.rmtree(run, ignore_errors=True)
        how = "tmpfs filled to the last byte" if real else "ENOSPC injected"
        trainer = trainer_for(cfg, data, run)
        trainer.fit(steps=2, progress=False)                      # ckpt-2 is the good one
        for what in ("checkpoint", "metrics append") + (() if quick else ("export",)):
            good = trainer.manager.latest_checkpoint
            filler, patch = None, contextlib.nullcontext()
            if real:
                # Room for the metrics lines of the next steps but not for a checkpoint.
                filler = _fill(run.parent, keep_kb=16 if what == "checkpoint" else 0)
            elif what == "checkpoint":
                patch = _patched(tf.train.CheckpointManager, "save", _inject_tf_enospc)
            elif what == "metrics append":
                # Where the trainer looks it up (its own module), as kills.py patches it.
                patch = _patched(training.trainer, "append_jsonl", lambda f, record, path:
                                 rundir.append_jsonl(_FullFile(f), record, path))
            else:
                patch = _patched(export, "export_saved_model", _enospc)
            said = ""
            try:
                with patch:
                    if what == "export":
                        export.export_run(run, run / "model", baseline_m=0.5)
                    else:
                        trainer.fit(resume=True, steps=int(trainer.step_var.numpy()) + 2,
                                    progress=False)
            except DiskFullError as e:
                said = str(e)
            finally:
                if filler is not None:
                    filler.unlink()
            left = [p.name for p in run.rglob("*.partial")] + [p.name for p in run.rglob("*.tmp")]
            step = trainer.restore()
            ok = ("disk full" in said and not checkpoint_problems(RunDir(run).checkpoints)
                  and trainer.manager.latest_checkpoint == good and not left)
            _case(cases, f"{what} ({how})", ok,
                  f"{said or 'no DiskFullError'}; resumable from step {step}; leftovers {left}")
            rundir.read_jsonl(RunDir(run).metrics)             # parses: no torn record
            trainer.fit(resume=True, steps=step + 2, progress=False)   # space is back
    return _summary(cases)


class _FullFile:
    """A file whose writes fail as on a full disk after the first few bytes."""

    def __init__(self, f):
        self._f = f

    def write(self, text: str) -> int:
        self._f.write(text[:5])
        self._f.flush()
        _enospc()

    def __getattr__(self, name):
        return getattr(self._f, name)


def _inject_tf_enospc(self, *args, **kwargs):
    import tensorflow as tf
    raise tf.errors.ResourceExhaustedError(None, None, "ckpt-4_temp/part-00000-of-00001; "
                                                       "No space left on device")


@contextlib.contextmanager
def _patched(owner, name: str, replacement):
    original = getattr(owner, name)
    setattr(owner, name, replacement)
    try:
        yield
    finally:
        setattr(owner, name, original)


# --------------------------------------------------------------------------------------------
# Non-finite values
# --------------------------------------------------------------------------------------------
def _nan_batch_at(step: int):
    import tensorflow as tf

    def transform(data, skip):
        def poison(i, batch):
            bad = tf.equal(i + skip, step - 1)
            return {**batch, "left": tf.where(bad, tf.fill(tf.shape(batch["left"]), np.nan),
                                              batch["left"])}
        return data.enumerate().map(poison)
    return transform


def _nan_gradient_loss(original):
    """The paper loss plus a term that is 0 forward and NaN backward (an overflowing
    gradient that the loss value does not show)."""
    import tensorflow as tf

    @tf.custom_gradient
    def nan_grad(x):
        return tf.zeros([]), lambda dy: tf.fill(tf.shape(x), np.nan)

    def total_loss(batch, outputs, cfg, temporal_weight=1.0):
        loss, terms = original(batch, outputs, cfg, temporal_weight)
        return loss + nan_grad(tf.cast(outputs["translation"], tf.float32)), terms
    return total_loss


def check_nonfinite(work: Path, data: Path, quick: bool = False) -> dict:
    """NaN in a batch, a gradient and a weight, under on_nonfinite stop and skip: the guard
    trips, no checkpoint or export holds a non-finite value, and an unknown on_nonfinite
    value is refused at config load."""
    from st_monodepth import losses, training
    from st_monodepth.config import ConfigError
    from st_monodepth.errors import STError
    cases: list = []
    try:
        tiny_config("train.on_nonfinite=ignore")
        _case(cases, "train.on_nonfinite=ignore", False, "accepted")
    except ConfigError as e:
        _case(cases, "train.on_nonfinite=ignore", "on_nonfinite" in str(e), f"refused: {e}")
    modes = ("stop",) if quick else ("stop", "skip")
    for where in ("batch", "gradient", "weight"):
        for mode in modes:
            run = work / f"nan_{where}_{mode}"
            shutil.rmtree(run, ignore_errors=True)
            cfg = tiny_config(f"train.on_nonfinite={mode}")
            trainer = trainer_for(cfg, data, run, _nan_batch_at(3) if where == "batch" else None)
            patch, log_fn = contextlib.nullcontext(), None
            if where == "gradient":
                patch = _patched(losses, "total_loss", _nan_gradient_loss(losses.total_loss))
                trainer.train_step = training.TrainStep(trainer.model, trainer.optimizers, cfg,
                                                        trainer.strategy)
            elif where == "weight":
                kernel = trainer.model.weights[0]

                def log_fn(record, kernel=kernel):   # after ckpt-2, before step 4
                    if record["step"] == 3:
                        kernel.assign(np.full(kernel.shape, np.nan, np.float32))
            said, result = "", None
            try:
                with patch:
                    result = trainer.fit(steps=4, progress=False, log_fn=log_fn)
            except STError as e:
                said = str(e)
            bad_ckpt = checkpoint_problems(RunDir(run).checkpoints)
            export_said = _try_export(trainer, run)
            skipped = [r["step"] for r in _records(run) if r.get("skipped_nonfinite")]
            if mode == "stop":
                ok = "non-finite" in said and not bad_ckpt
            else:   # skip: the poisoned steps are skipped; a NaN weight is never saved
                ok = bool(skipped) and not bad_ckpt
            weights_finite = all(np.all(np.isfinite(w.numpy())) for w in trainer.model.weights)
            ok = ok and (weights_finite or "non-finite" in export_said)
            _case(cases, f"NaN {where}, on_nonfinite={mode}", ok,
                  f"{said or f'completed at step {result.step}'}; skipped steps {skipped}; "
                  f"non-finite in checkpoints: {bad_ckpt or 'none'}; export: {export_said}")
    return _summary(cases)


def _records(run: Path) -> list[dict]:
    from st_monodepth.rundir import RunDir, read_jsonl
    return read_jsonl(RunDir(run).metrics)


def _try_export(trainer, run: Path) -> str:
    from st_monodepth import export
    from st_monodepth.errors import STError
    try:
        export.export_model(trainer.model, run / "model", 0.5,
                            trainer.intrinsics_ema.numpy(), trainer.cfg.data.height,
                            trainer.cfg.data.width)
        return "written (finite)"
    except STError as e:
        return f"refused: {e}"
