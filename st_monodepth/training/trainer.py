"""The trainer loop: checkpoints, exact resume, logging, signals and the non-finite guard."""
from __future__ import annotations

import json
import math
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import tensorflow as tf
import keras

from ..config import INTRINSICS_NAMES, Config
from .. import cluster
from .. import observability
from ..checkpoints import has_checkpoint_files, make_manager, restore_newest_good
from ..errors import DiskFullError, STError, is_disk_full
from ..rundir import RunDir, append_jsonl, atomic_write_text, read_jsonl
from ..runtime import make_strategy, set_precision
from .optimizers import LearningRate, make_optimizers
from .step import TrainStep, make_eval_step, temporal_weight_at


class NonFiniteLossError(STError, RuntimeError):
    """Raised when a step produces a non-finite loss or gradient and on_nonfinite='stop', or
    when weights about to be checkpointed are not finite."""


def _warn(message: str) -> None:
    print(message, file=sys.stderr)


def _all_finite(v) -> bool:
    value = np.asarray(v.numpy())
    return not np.issubdtype(value.dtype, np.floating) or bool(np.all(np.isfinite(value)))


def _truncate_jsonl(path: Path, last_step: int) -> None:
    """On resume, drop records logged after the checkpoint we restart from, so the log has
    neither a gap nor a repeat."""
    if path.exists():
        kept = [r for r in read_jsonl(path) if r.get("step", -1) <= last_step]
        atomic_write_text(path, "".join(json.dumps(r) + "\n" for r in kept))


class Progress:
    """A one-line progress bar with steps/s and ETA (plain lines when not on a terminal)."""

    def __init__(self, total: int, start: int, stream=sys.stderr, every: int = 50):
        self.total, self.start, self.stream, self.every = total, start, stream, every
        self.t0 = time.perf_counter()
        self.tty = hasattr(stream, "isatty") and stream.isatty()
        self._last = 0.0

    def update(self, step: int, info: str) -> None:
        now = time.perf_counter()
        done = step - self.start
        rate = done / max(now - self.t0, 1e-9)
        eta = (self.total - step) / rate if rate > 0 else float("inf")
        eta_s = time.strftime("%H:%M:%S", time.gmtime(eta)) if math.isfinite(eta) else "--:--:--"
        frac = step / max(self.total, 1)
        bar = "#" * int(frac * 24) + "-" * (24 - int(frac * 24))
        line = f"step {step}/{self.total} [{bar}] {rate:.2f} step/s ETA {eta_s} {info}"
        if self.tty:
            if now - self._last > 0.2 or step == self.total:
                self.stream.write("\r" + line[:160].ljust(160))
                self.stream.flush()
                self._last = now
        elif step % self.every == 0 or step == self.total:
            self.stream.write(line + "\n")
            self.stream.flush()

    def close(self):
        if self.tty:
            self.stream.write("\n")


# --------------------------------------------------------------------------------------------
# The trainer
# --------------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    run_dir: Path
    step: int
    stopped: str            # "completed", "interrupted" or "nonfinite"
    intrinsics_mean: list[float]
    seconds: float
    # RUN/observability.json's content: the intrinsics verdict (observability.py).
    observability: dict | None = None
    # intrinsics_head=per_sequence: the learned K by drive date and "default" (what a date
    # not in training gets), pixels at the working resolution; None for the other heads.
    calibrations: dict[str, list[float]] | None = None


class Trainer:
    """Runs ``cfg.train.steps`` steps of the paper's training on a batched tf.data pipeline.

    ``make_train_data(skip_batches)`` must return an (infinitely repeating) dataset of global
    batches in the documented layout that starts ``skip_batches`` batches into the
    deterministic stream; that is how a resumed run sees exactly the batches an uninterrupted
    one would have. On several workers it is called as ``make_train_data(skip_batches,
    shard=pipeline.Shard(...))`` and returns this worker's per-replica batches of the same
    stream. ``make_val_data()`` returns a finite dataset (or None); only the chief validates.
    """

    def __init__(self, cfg: Config, run_dir: str | os.PathLike,
                 make_train_data: Callable[[int], tf.data.Dataset],
                 make_val_data: Callable[[], tf.data.Dataset | None] | None = None,
                 strategy: tf.distribute.Strategy | None = None,
                 model_builder: Callable | None = None):
        from ..model import build_model
        self.cfg = cfg
        self.run = RunDir(run_dir).create()
        self.run_dir = self.run.path
        self.make_train_data, self.make_val_data = make_train_data, make_val_data
        self.precision = set_precision(cfg.train.precision)   # "auto" resolved
        self.strategy = strategy or make_strategy(cfg.train.strategy, cfg.train.cluster_timeout_s)
        self.role = cluster.role_of(self.strategy)
        n = self.strategy.num_replicas_in_sync
        if cfg.train.batch_size % n:
            raise ValueError(f"train.batch_size={cfg.train.batch_size} is not divisible by the "
                             f"{n} replicas of the '{cfg.train.strategy}' strategy")
        keras.utils.set_random_seed(cfg.train.seed)
        builder = model_builder or build_model
        with self.strategy.scope():
            self.model = builder(cfg.model, cfg.data.height, cfg.data.width, seed=cfg.train.seed)
            self.optimizers = make_optimizers(self.model, cfg.train)
            self.step_var = tf.Variable(0, dtype=tf.int64, trainable=False, name="step")
            # Running mean of the predicted intrinsics (pixels at the working resolution):
            # what export stores as "the learned camera" for single-image depth.
            self.intrinsics_ema = tf.Variable(tf.zeros([4]), trainable=False, name="intrinsics_ema")
        ckpt_objects = {"model": self.model, "step": self.step_var,
                        "intrinsics_ema": self.intrinsics_ema}
        for i, (opt, _) in enumerate(self.optimizers):
            ckpt_objects[f"optimizer_{i}"] = opt
        self.checkpoint = tf.train.Checkpoint(**ckpt_objects)
        self.manager = make_manager(self.checkpoint,
                                    cluster.checkpoint_dir(self.run_dir, self.role),
                                    cfg.train.keep_checkpoints, report=_warn)
        self.train_step = TrainStep(self.model, self.optimizers, cfg, self.strategy)
        # Whether XLA runs the step's convolutions as oneDNN calls (None without XLA).
        self.xla_onednn = self.train_step.xla_onednn
        self.eval_step = make_eval_step(self.model, cfg)
        self.metrics_path = self.run.metrics
        self.val_path = self.run.val_metrics
        self.observability_path = self.run.observability
        pairs = cfg.train.batch_size * len(cfg.data.src_offsets)
        self.diagnosis = observability.SelfDiagnosis(
            cfg.train.observability_window, pairs, cfg.data.width, cfg.data.height,
            pairs_per_replica=pairs // self.strategy.num_replicas_in_sync)
        self._motion_warned = False
        self._k_warned = False
        self._stop_signal: int | None = None

    # -- checkpoints ---------------------------------------------------------------------------
    def restore(self) -> int:
        """Restore the newest of the chief's checkpoints that loads (damaged ones are
        reported and skipped, and moved aside by the chief); returns the step it holds, 0 for a
        folder without checkpoints."""
        latest = restore_newest_good(self.checkpoint, self.run.checkpoints, report=_warn,
                                     move_damaged=self.role.is_chief)
        if self.role.is_chief and latest is not None and latest != self.manager.latest_checkpoint:
            # The manager still lists what was moved aside; rebuild it from the files.
            self.manager = make_manager(self.checkpoint, self.run.checkpoints,
                                        self.cfg.train.keep_checkpoints, report=_warn)
        step = int(self.step_var.numpy())
        if self.role.num_workers > 1:
            cluster.agree_on_step(self.strategy, self.role, step, self.run.checkpoints)
        if self.role.is_chief and latest is not None:
            _truncate_jsonl(self.metrics_path, step)
            _truncate_jsonl(self.val_path, step)
        logged = [r for r in read_jsonl(self.metrics_path) if "rotation_x_ms_recent" in r]
        if logged and latest is not None:
            self.diagnosis.restore(logged[-1], step)
        return step

    def _chief_checkpoint(self) -> str | None:
        # Every worker resumes from the chief's checkpoints; its own are scratch.
        return tf.train.latest_checkpoint(str(self.run.checkpoints))

    def save(self) -> str:
        """Checkpoint the current state. Refuses non-finite weights (a NaN must never reach
        a checkpoint); a full disk raises :class:`DiskFullError` and leaves the previous
        checkpoints as they were (the manager deletes old ones only after a complete save)."""
        step = int(self.step_var.numpy())
        bad = [v.path for v in self.checkpoint_variables() if not _all_finite(v)]
        if bad:
            raise NonFiniteLossError(
                f"step {step}: non-finite values in {', '.join(bad[:3])}"
                f"{' ...' if len(bad) > 3 else ''}; checkpoint not written. Last good "
                f"checkpoint: {self.manager.latest_checkpoint}")
        try:
            path = self.manager.save(checkpoint_number=step)
        except (tf.errors.OpError, OSError) as e:
            if not is_disk_full(e):
                raise
            raise DiskFullError(
                28, f"disk full while writing the step-{step} checkpoint in "
                    f"{self.run.checkpoints}; the previous checkpoint "
                    f"{self.manager.latest_checkpoint} is still valid: free space and "
                    "--resume") from None
        if not self.role.is_chief:
            # TF's multi-worker rule: every task saves, only the chief's copy is kept.
            shutil.rmtree(cluster.scratch_dir(self.run_dir, self.role), ignore_errors=True)
        return path

    def checkpoint_variables(self) -> list[tf.Variable]:
        """The model's weights, the optimisers' slots and the intrinsics running mean."""
        out = list(self.model.weights) + [self.intrinsics_ema]
        for opt, _ in self.optimizers:
            out.extend(opt.variables)
        return out

    # -- the loop ------------------------------------------------------------------------------
    def _on_signal(self, signum, frame):
        self._stop_signal = signum

    def _update_ema(self, intr: np.ndarray, step: int) -> None:
        # A plain mean over the first 100 logged values, an EMA afterwards, so the estimate
        # is neither dominated by the random initialisation nor slow to follow convergence.
        k = min(max(step, 1), 100)   # step counts from 1: the first value has weight 1
        self.intrinsics_ema.assign(self.intrinsics_ema + (intr - self.intrinsics_ema) / k)

    def fit(self, resume: bool = False, steps: int | None = None, progress: bool = True,
            log_fn: Callable[[dict], None] | None = None) -> TrainResult:
        cfg = self.cfg
        total = int(steps if steps is not None else cfg.train.steps)
        start = self.restore() if resume else 0
        if not resume and has_checkpoint_files(self.run.checkpoints):
            raise FileExistsError(f"{self.run_dir} already holds checkpoints; pass --resume to "
                                  "continue that run or choose another --out")
        chief = self.role.is_chief
        if not resume and chief:
            for p in (self.metrics_path, self.val_path):
                p.unlink(missing_ok=True)
        if chief:
            cfg.save(self.run.config)
            writer = tf.summary.create_file_writer(str(self.run.tensorboard))
        else:
            writer = tf.summary.create_noop_writer()
        iterator = iter(self._distributed_train_data(start))
        old_handlers = {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        bar = Progress(total, start, every=cfg.train.log_every) if progress else None
        t0 = time.perf_counter()
        step = start
        stopped = "completed"
        report = None
        log_file = open(self.metrics_path if chief else os.devnull, "a")
        try:
            while step < total:
                batch = self._cluster_call(step, next, iterator)
                tw = temporal_weight_at(step, cfg.loss)
                terms, intr, finite = self._cluster_call(step, self.train_step, batch, tw)
                if not bool(finite.numpy()):
                    self._skip_or_stop_nonfinite(step, terms, log_file)
                    step += 1
                    self.step_var.assign(step)
                    continue
                step += 1
                self.step_var.assign(step)
                intr_np = intr.numpy()
                self._update_ema(intr_np, step)
                self.diagnosis.update(step, {k: float(terms[k].numpy())
                                             for k in observability.SelfDiagnosis.STEP_FIELDS})
                if chief and not self._motion_warned and self.diagnosis.motion_collapsed():
                    _warn(f"step {step}: " + self.diagnosis.motion_warning())
                    self._motion_warned = True
                if chief and not self._k_warned:
                    k_warning = observability.implausible_intrinsics_warning(
                        intr_np, cfg.data.width, cfg.data.height)
                    if k_warning:
                        _warn(f"step {step}: " + k_warning)
                        self._k_warned = True
                if chief and (step % cfg.train.log_every == 0 or step == total):
                    record = self._record(step, terms, intr_np, batch, tw, time.perf_counter() - t0)
                    append_jsonl(log_file, record, self.metrics_path)
                    self._tensorboard(writer, record, step, batch)
                    if log_fn:
                        log_fn(record)
                if bar:
                    bar.update(step, f"loss {float(terms['loss'].numpy()):.4f} "
                                     f"fx {intr_np[0]:.1f} x0 {intr_np[2]:.1f}")
                if (chief and self.make_val_data and cfg.train.val_every
                        and step % cfg.train.val_every == 0):
                    self.validate(step, writer)
                if cfg.train.checkpoint_every and step % cfg.train.checkpoint_every == 0:
                    self.save()
                if self._stop_signal is not None:
                    stopped = "interrupted"
                    break
            if stopped in ("completed", "interrupted"):
                self.save()
                report = self.write_observability() if chief else None
        finally:
            log_file.close()
            writer.close()
            if bar:
                bar.close()
            for s, h in old_handlers.items():
                signal.signal(s, h)
        return TrainResult(self.run_dir, step, stopped, self.intrinsics_ema.numpy().tolist(),
                           time.perf_counter() - t0, report, self.learned_calibrations())

    def learned_calibrations(self) -> dict[str, list[float]] | None:
        """:attr:`TrainResult.calibrations` of the model as it is now."""
        learned = self.model.learned_calibrations()
        if learned is None:
            return None
        per_date, default = learned
        return {**{d: k.tolist() for d, k in per_date.items()}, "default": default.tolist()}

    def _skip_or_stop_nonfinite(self, step: int, terms, log_file) -> None:
        """Step ``step + 1`` had a non-finite loss or gradient and applied no update: log it
        and go on under ``train.on_nonfinite=skip``, else stop with the last good checkpoint."""
        if self.cfg.train.on_nonfinite == "skip":
            append_jsonl(log_file, {"step": step + 1, "skipped_nonfinite": True},
                         self.metrics_path)
            return
        raise NonFiniteLossError(
            f"non-finite loss or gradient at step {step + 1} "
            f"(loss={float(terms['loss'].numpy())}); no update was applied and no checkpoint "
            f"written after it. Last good checkpoint: {self.manager.latest_checkpoint}. Lower "
            "train.learning_rate, set train.clip_global_norm, or set train.on_nonfinite=skip "
            "to skip such batches.")

    def write_observability(self) -> dict:
        """``RUN/observability.json``: whether this footage determined the learned intrinsics,
        self-diagnosed from the predicted rotations (no ground truth)."""
        intr = self.intrinsics_ema.numpy().tolist()
        if self.cfg.model.intrinsics == "calibrated":
            params = observability.calibrated_report(intr)
            source = "model.intrinsics=calibrated: K from the dataset's calibration"
        else:
            params = self.diagnosis.report(intr)
            source = (f"self-diagnosis: eq. 9 with the learned intrinsics and the predicted "
                      f"rotations of the last {self.diagnosis.n_pairs()} training pairs")
        report = {"step": int(self.step_var.numpy()), "intrinsics_mode": self.cfg.model.intrinsics,
                  "resolution": [self.cfg.data.width, self.cfg.data.height],
                  "source": source, "thresholds": observability.THRESHOLDS_TEXT,
                  "parameters": params,
                  "intrinsics_warning": observability.implausible_intrinsics_warning(
                      intr, self.cfg.data.width, self.cfg.data.height),
                  "warning": observability.metric_scale_warning(params),
                  "motion_warning": self.diagnosis.motion_warning()}
        atomic_write_text(self.observability_path,
                          json.dumps(observability.jsonable(report), indent=2))
        return report

    def _distributed_train_data(self, start: int):
        from ..data import pipeline
        if self.role.num_workers == 1:
            return self.strategy.experimental_distribute_dataset(self.make_train_data(start))

        def shard_data(ctx: tf.distribute.InputContext):
            shard = pipeline.Shard(ctx.num_input_pipelines, ctx.input_pipeline_id,
                                   ctx.num_replicas_in_sync // ctx.num_input_pipelines)
            return self.make_train_data(start, shard=shard)
        return self.strategy.distribute_datasets_from_function(shard_data)

    def _cluster_call(self, step: int, fn, *args):
        """``fn(*args)``; a task of the cluster that stopped is reported as such (the distributed
        iterator and the step both run collectives, so either can see it first)."""
        try:
            return fn(*args)
        except tf.errors.UnavailableError as e:
            raise cluster.lost_cluster_error(self.role, step + 1, e.message,
                                             self._chief_checkpoint()) from e

    def _record(self, step, terms, intr, batch, tw, elapsed) -> dict[str, Any]:
        lr = float(LearningRate.from_train_config(self.cfg.train)(step - 1).numpy())
        rec: dict[str, Any] = {"step": step, "time_s": round(elapsed, 3), "lr": lr,
                               "temporal_weight": tw}
        rec.update({k: float(v.numpy()) for k, v in terms.items()})
        rec.update({n: float(v) for n, v in zip(INTRINSICS_NAMES, intr)})
        # The running mean is what export stores as the learned camera: log it too, so that
        # convergence can be read from the log as it will be deployed.
        rec.update({f"{n}_ema": float(v)
                    for n, v in zip(INTRINSICS_NAMES, self.intrinsics_ema.numpy())})
        rec.update(self.diagnosis.record(self.intrinsics_ema.numpy()))
        t = self.cfg.train
        for group in self.model.parameter_groups():
            rec[f"lr_{group}"] = float(LearningRate.for_group(t, group)(step - 1))
        gt = self._first_local(batch["intrinsics_gt"]).numpy().mean(axis=0)
        rec.update({f"{n}_gt": float(v) for n, v in zip(INTRINSICS_NAMES, gt)})
        return rec

    def _first_local(self, value):
        return self.strategy.experimental_local_results(value)[0]

    def _tensorboard(self, writer, record, step, batch):
        with writer.as_default(step=step):
            for k, v in record.items():
                if isinstance(v, (int, float)) and k != "step":
                    tf.summary.scalar(k, v)
            if self.cfg.train.image_every and step % self.cfg.train.image_every == 0:
                left = self._first_local(batch["left"])[:2, 0]
                disp = self.model.depth(left)[0][..., :1]
                disp = disp / (tf.reduce_max(disp, axis=[1, 2, 3], keepdims=True) + 1e-6)
                tf.summary.image("disparity_left", tf.cast(disp, tf.float32), max_outputs=2)
                tf.summary.image("image_left", left, max_outputs=2)

    def validate(self, step: int, writer=None) -> dict[str, float] | None:
        data = self.make_val_data() if self.make_val_data else None
        if data is None:
            return None
        sums: dict[str, float] = {}
        intr_sum = np.zeros(4)
        n = 0
        for batch in data.take(self.cfg.train.val_batches):
            terms, intr = self.eval_step(batch)
            for k, v in terms.items():
                sums[k] = sums.get(k, 0.0) + float(v.numpy())
            intr_sum += intr.numpy()
            n += 1
        if n == 0:
            return None
        rec = {"step": step, **{k: v / n for k, v in sums.items()},
               **{n_: float(v) for n_, v in zip(INTRINSICS_NAMES, intr_sum / n)}}
        with open(self.val_path, "a") as f:
            append_jsonl(f, rec, self.val_path)
        if writer is not None:
            with writer.as_default(step=step):
                for k, v in rec.items():
                    if k != "step":
                        tf.summary.scalar(f"val/{k}", v)
        return rec
