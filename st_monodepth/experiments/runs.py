"""Training runs of the experiments: trained, resumed or reused, never silently stale.

A script's training runs live in ``<runs-dir>/<scale>/<data>/<tag>-<hash>`` where the hash
covers the full resolved config and the data's identity, so a changed config, step count or
dataset never silently reuses an old model; :func:`train_or_reuse` reuses a finished run,
resumes a partial one and trains otherwise. ``--run RUN`` skips training and uses an existing
run folder instead.
"""
from __future__ import annotations

import hashlib
import copy
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from ..rundir import RunDir, read_jsonl
from .data import Data, file_digest

@dataclass
class TrainedRun:
    run_dir: Path
    cfg: Any                    # the run's Config
    steps: int                  # steps the run has
    reused: bool                # True: nothing was trained now
    resumed: bool = False
    seconds: float | None = None
    note: str = ""              # e.g. trained by another code version

    def describe(self) -> str:
        how = ("reused (already finished)" if self.reused else
               "resumed and finished now" if self.resumed else "trained now")
        extra = f" in {self.seconds:.0f} s" if self.seconds is not None else ""
        note = f" ({self.note})" if self.note else ""
        return f"{self.run_dir} - {self.cfg.model.arch}, {self.steps} steps, seed " \
               f"{self.cfg.train.seed}, {how}{extra}{note}"


def code_version() -> str:
    """Git commit of the checkout the package is imported from, with "+dirty" when
    st_monodepth/ has local changes ("unknown" outside a git checkout).

    Recorded with each run: the config hash cannot see code changes, so a reused run whose
    code version differs from the current one is flagged in the report."""
    import subprocess
    package = str(Path(__file__).resolve().parents[1])
    try:
        head = subprocess.run(["git", "-C", package, "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", package, "status", "--porcelain", "--", "."],
                               capture_output=True, text=True, timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def latest_checkpoint_step(run_dir: Path) -> int:
    """Step of the newest checkpoint in ``RUN/checkpoints`` (0 if none)."""
    from ..checkpoints import checkpoint_prefixes, checkpoint_step
    prefixes = checkpoint_prefixes(RunDir(run_dir).checkpoints)
    return checkpoint_step(prefixes[-1]) if prefixes else 0


def config_identity(cfg) -> dict:
    """The config fields that differ from the dataclass defaults, by section.

    What a run hash covers: a field added later with a default that keeps the old behaviour
    leaves the hash of every earlier run unchanged (so those runs are still found)."""
    from ..config import Config
    have, default = cfg.to_dict(), Config().to_dict()
    return {sec: {k: v for k, v in vals.items() if default.get(sec, {}).get(k, object()) != v}
            for sec, vals in have.items()}


def run_hash(cfg, data: Data, split: Path | None = None, extra: str = "") -> str:
    """Short hash of everything that determines a run: config, data, split."""
    blob = json.dumps({"config": config_identity(cfg), "data": data.fingerprint,
                       "split": file_digest(split) if split else "", "extra": extra},
                      sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def run_dir_for(args, data: Data, cfg, tag: str, split: Path | None = None) -> Path:
    return args.runs_dir / args.scale / data.kind / f"{tag}-{run_hash(cfg, data, split)}"


_STAMP = "experiment.json"


def train_or_reuse(run_dir: str | os.PathLike, cfg, data_root, split, val_split=None,
                   fingerprint: str = "", progress: bool = True,
                   log: Callable[[str], None] | None = print) -> TrainedRun:
    """Reuse ``run_dir`` if it holds a finished run of ``cfg`` on the same data; resume it if
    it holds a partial one; train it otherwise. Never deletes anything: a folder holding a
    run of another config or other data is an error.

    "Same config" compares ``RUN/config.yaml`` with ``cfg`` field by field (train.steps
    included); "same data" compares the data root, split file contents and ``fingerprint``
    recorded in ``RUN/experiment.json`` when the run was started here.
    """
    from ..training import train_on_kitti_root
    run_dir = Path(run_dir)
    for what, path in (("training split", split), ("validation split", val_split)):
        if path is not None and not Path(path).is_file():
            raise FileNotFoundError(f"{what} {path} does not exist")
    stamp = {"data_root": str(data_root), "split": str(split),
             "split_digest": file_digest(Path(split)),
             "val_split": str(val_split or ""),
             "val_digest": file_digest(Path(val_split)) if val_split else "",
             "fingerprint": fingerprint, "code_version": code_version()}
    resume = False
    note = ""
    run = RunDir(run_dir)
    if run.is_run():
        have = run.load_config()
        if have.to_dict() != cfg.to_dict():
            diff = _config_diff(have.to_dict(), cfg.to_dict())
            raise FileExistsError(f"{run_dir} holds a run of another config ({diff}); "
                                  "remove it or choose another --runs-dir")
        stamp_path = run_dir / _STAMP
        if stamp_path.exists():
            old = json.loads(stamp_path.read_text())
            keys = ("split_digest", "val_digest", "fingerprint")
            if any(old.get(k) != stamp[k] for k in keys):
                raise FileExistsError(f"{run_dir} was trained on other data ({old}); remove "
                                      "it or choose another --runs-dir")
            was = old.get("code_version", "unknown")
            if was != stamp["code_version"] or was.endswith("+dirty"):
                note = (f"trained with code {was}, now {stamp['code_version']}: delete the "
                        "run folder to retrain if the model code changed")
        step = latest_checkpoint_step(run_dir)
        if step >= cfg.train.steps:
            if log:
                log(f"reusing finished run {run_dir} ({step} steps)"
                    + (f"; {note}" if note else ""))
            return TrainedRun(run_dir, have, step, reused=True, note=note)
        resume = step > 0
        if log and resume:
            log(f"resuming {run_dir} from step {step} of {cfg.train.steps}")
    elif latest_checkpoint_step(run_dir) > 0:
        raise FileExistsError(f"{run_dir} has checkpoints but no {run.config.name}; remove it")
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and (run_dir / _STAMP).exists():
        # Keep the record of the code that started the run; note the one that finishes it.
        old = json.loads((run_dir / _STAMP).read_text())
        stamp["code_version"] = old.get("code_version", "unknown")
        stamp["resumed_with_code_version"] = code_version()
    (run_dir / _STAMP).write_text(json.dumps(stamp, indent=2) + "\n")
    if log and not resume:
        log(f"training {cfg.model.arch} for {cfg.train.steps} steps into {run_dir}")
    result = train_on_kitti_root(cfg, data_root, split, run_dir,
                                 val_split=val_split, resume=resume, progress=progress)
    if result.stopped == "interrupted":
        raise KeyboardInterrupt(f"training of {run_dir} interrupted at step {result.step}; "
                                "rerun to resume")
    if result.stopped != "completed":
        raise RuntimeError(f"training of {run_dir} stopped: {result.stopped}")
    return TrainedRun(run_dir, run.load_config(), result.step, reused=False,
                      resumed=resume, seconds=result.seconds)


def train_and_export(folder: Path, cfg, dataset_root: Path):
    """Train (or reuse) ``folder/run`` on a synthetic dataset's training split, export it to
    ``folder/model``. Returns ``(TrainedRun, predictor, meta)`` of the exported SavedModel."""
    from ..export import export_run, load_predictor
    folder, dataset_root = Path(folder), Path(dataset_root)
    run = train_or_reuse(folder / "run", cfg, dataset_root / "raw",
                         dataset_root / "splits" / "train_files.txt")
    export_run(folder / "run", folder / "model")
    predictor, meta = load_predictor(model=folder / "model")
    return run, predictor, meta


def training_seconds(run_dir: Path) -> float:
    """The training loop's own clock at its last logged step (a reused run reports the time
    it took when it ran)."""
    return read_jsonl(RunDir(run_dir).metrics)[-1]["time_s"]


def _config_diff(a: dict, b: dict) -> str:
    out = []
    for sec in sorted(set(a) | set(b)):
        for k in sorted(set(a.get(sec, {})) | set(b.get(sec, {}))):
            va, vb = a.get(sec, {}).get(k), b.get(sec, {}).get(k)
            if va != vb:
                out.append(f"{sec}.{k}: {va!r} there, {vb!r} wanted")
    return "; ".join(out[:5]) + (" ..." if len(out) > 5 else "")


def existing_run(path: Path) -> TrainedRun:
    """A user-given ``--run``: must have a config and a checkpoint."""
    run = RunDir(path)
    cfg = run.load_config()
    step = latest_checkpoint_step(run.path)
    if step == 0:
        raise FileNotFoundError(f"--run {path} has no checkpoint")
    return TrainedRun(run.path, cfg, step, reused=True)


def main_run(args, cfg, data: Data, tag: str = "combined",
             log: Callable[[str], None] | None = print) -> TrainedRun:
    """The model that Tables I and II (and the figure) evaluate: ``--run`` if given, else the
    run of ``cfg`` on the data's training split, trained or reused."""
    if getattr(args, "run", None) is not None:
        return existing_run(args.run)
    if data.raw_root is None or data.train_split is None:
        raise ValueError("no training data: pass --kitti-raw (with its splits) or --run")
    return train_or_reuse(run_dir_for(args, data, cfg, tag, data.train_split), cfg,
                          data.raw_root, data.train_split, data.val_split, data.fingerprint,
                          progress=not args.no_progress, log=log)


def model_runs(args, cfg, data: Data, archs=None,
               log: Callable[[str], None] | None = print) -> dict[str, TrainedRun]:
    """The models Tables I and II and the figures evaluate, by arch: ``--run`` alone if given
    (under its own arch), else one run of ``cfg`` per arch of ``archs`` (default: both, the
    paper's combined network and its separate baseline), trained or reused. Only
    ``model.arch`` differs between them, so they are like for like."""
    from ..config import ARCHS
    if getattr(args, "run", None) is not None:
        run = existing_run(args.run)
        return {run.cfg.model.arch: run}
    runs = {}
    for arch in archs or ARCHS:
        # override() works in place: never change the caller's config.
        arch_cfg = copy.deepcopy(cfg).override([f"model.arch={arch}"])
        runs[arch] = main_run(args, arch_cfg, data, tag=arch, log=log)
    return runs


class RunProgress:
    """One line per training run with elapsed time and an ETA, for scripts that train
    several (the intrinsics study, the loss curves). The ETA is the mean time of the runs
    trained so far (reused runs cost nothing) times the runs left; unknown before the first."""

    def __init__(self, total: int, log: Callable[[str], None] | None = print):
        import time
        self.total, self.log, self._clock = total, log, time.perf_counter
        self.started, self.trained_s, self.index = self._clock(), [], 0

    def start(self, label: str) -> None:
        if self.log:
            elapsed = (self._clock() - self.started) / 60
            left = self.total - self.index
            eta = (f"ETA {sum(self.trained_s) / len(self.trained_s) * left / 60:.0f} min"
                   if self.trained_s else "ETA unknown until a run has trained")
            self.log(f"[run {self.index + 1}/{self.total}] {label} - {elapsed:.1f} min "
                     f"elapsed, {eta}")
        self._t0 = self._clock()

    def done(self, run: TrainedRun) -> None:
        if not run.reused:
            self.trained_s.append(self._clock() - self._t0)
        self.index += 1


def training_label(data: Data, scale: str, run: TrainedRun) -> str:
    """How measured rows are labelled in every table."""
    return f"this implementation, {data.short} ({scale} scale, {run.steps} steps)"


def describe_precision(policy: str) -> str:
    """``train.precision`` as a report should state it: ``auto`` with what it picks on this
    machine (bf16 where it is native), since the two differ numerically."""
    from ..runtime import resolve_precision   # imports TensorFlow: only when reporting
    if policy != "auto":
        return policy
    return f"precision auto = {resolve_precision(policy)} on this machine"


def describe_config(cfg) -> str:
    m, t = cfg.model, cfg.train
    return (f"{m.arch} network, {cfg.data.width}x{cfg.data.height} input, {m.num_blocks} "
            f"encoder blocks x{m.width_multiplier:g} width, batch {t.batch_size}, lr "
            f"{t.learning_rate:g} ({t.lr_schedule}), {t.steps} steps, "
            f"{describe_precision(t.precision)}")


def first_step_staying_within(records, name: str, tolerance: float = 0.03):
    """``(step, time_s)`` of the first logged step from which the running mean of intrinsic
    ``name`` (``{name}_ema``, what export stores) stays within ``tolerance`` (relative) of the
    ground truth in every later record of ``RUN/metrics.jsonl``; ``(None, None)`` if it never
    settles."""
    found = (None, None)
    for r in reversed([r for r in records if f"{name}_ema" in r and f"{name}_gt" in r]):
        if abs(r[f"{name}_ema"] - r[f"{name}_gt"]) > tolerance * abs(r[f"{name}_gt"]):
            break
        found = (r["step"], r.get("time_s"))
    return found
