"""Training: optimiser and schedule, the distributed train step, and the trainer loop.

The trainer owns everything that makes a run reproducible and safe to interrupt: the resolved
config in ``RUN/config.yaml``, ``RUN/metrics.jsonl`` (one JSON object per logged step),
TensorBoard events, checkpoints (model, optimisers, step, intrinsics running mean) written
through ``tf.train.CheckpointManager``, exact resume, SIGINT/SIGTERM handling and the
non-finite guard.

Batch and learning-rate semantics under ``tf.distribute``: ``train.batch_size`` is the
*global* batch; each of the N replicas gets ``batch_size / N`` samples, computes the mean loss
over its share, and the gradients are summed and divided by N, i.e. the update is the gradient
of the mean loss over the global batch. The learning rate therefore means the same thing for
any number of replicas; scale it yourself if you scale the global batch.

Several hosts (``multiworker``, :mod:`st_monodepth.cluster`): the replicas are every device of
every worker, each worker reads its own slice of each global batch (``pipeline.Shard``), only
the chief writes the run folder (config, ``metrics.jsonl``, TensorBoard, validation, data info,
checkpoints), and every worker resumes from the chief's checkpoints.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np
import tensorflow as tf
import keras

from .config import INTRINSICS_NAMES, LR_SCHEDULES, Config, TrainConfig
from . import cluster
from . import losses as losses_lib
from . import observability
from .checkpoints import has_checkpoint_files, make_manager, restore_newest_good
from .errors import DiskFullError, STError, is_disk_full
from .rundir import RunDir, append_jsonl, atomic_write_text, read_jsonl
from .runtime import make_strategy, set_precision  # noqa: F401  (re-exported)


class NonFiniteLossError(STError, RuntimeError):
    """Raised when a step produces a non-finite loss or gradient and on_nonfinite='stop', or
    when weights about to be checkpointed are not finite."""


# --------------------------------------------------------------------------------------------
# Schedule, optimisers (precision and strategy: runtime.py)
# --------------------------------------------------------------------------------------------
@keras.saving.register_keras_serializable("st_monodepth")
class LearningRate(keras.optimizers.schedules.LearningRateSchedule):
    """Linear warm-up, then constant / exponential / step decay, times a group multiplier."""

    def __init__(self, base: float, schedule: str = "constant", decay_rate: float = 0.5,
                 decay_steps: int = 1, warmup_steps: int = 0, multiplier: float = 1.0,
                 start_step: int = 0):
        if schedule not in LR_SCHEDULES:
            raise ValueError(f"train.lr_schedule must be one of {LR_SCHEDULES}, got {schedule!r}")
        self.base, self.schedule, self.decay_rate = float(base), schedule, float(decay_rate)
        self.decay_steps, self.warmup_steps = max(1, int(decay_steps)), int(warmup_steps)
        self.multiplier, self.start_step = float(multiplier), int(start_step)

    @classmethod
    def from_train_config(cls, t: TrainConfig, multiplier: float = 1.0,
                          start_step: int = 0) -> "LearningRate":
        return cls(t.learning_rate, t.lr_schedule, t.lr_decay_rate, t.lr_decay_steps,
                   t.warmup_steps, multiplier, start_step)

    def __call__(self, step):
        step = tf.cast(step, tf.float32)
        lr = tf.constant(self.base * self.multiplier, tf.float32)
        if self.schedule == "exponential":
            lr = lr * tf.pow(self.decay_rate, step / self.decay_steps)
        elif self.schedule == "step":
            lr = lr * tf.pow(self.decay_rate, tf.floor(step / self.decay_steps))
        if self.warmup_steps > 0:
            lr = lr * tf.minimum(1.0, (step + 1.0) / self.warmup_steps)
        if self.start_step > 0:
            lr = lr * tf.cast(step >= self.start_step, tf.float32)
        return lr

    def get_config(self):
        return dict(base=self.base, schedule=self.schedule, decay_rate=self.decay_rate,
                    decay_steps=self.decay_steps, warmup_steps=self.warmup_steps,
                    multiplier=self.multiplier)


def make_optimizers(model, t: TrainConfig) -> list[tuple[keras.optimizers.Optimizer, list]]:
    """One Adam per distinct (learning-rate multiplier, start step, beta_1) of the parameter
    groups.

    Adam is invariant to gradient scale, so a per-group learning rate cannot be had by scaling
    gradients; groups that share a setting share an optimiser instead. The group names were
    checked when the config loaded (``config.ParameterGroup``).
    """
    by_setting: dict[tuple[float, int, float], list] = {}
    groups = model.parameter_groups()
    covered = set()
    for name, variables in groups.items():
        if not variables:      # e.g. the intrinsics group of model.intrinsics=calibrated
            continue
        key = (float(t.lr_multipliers.get(name, 1.0)), int(t.lr_start_steps.get(name, 0)),
               float(t.group_beta_1.get(name, t.beta_1)))
        by_setting.setdefault(key, []).extend(variables)
        covered.update(id(v) for v in variables)
    rest = [v for v in model.trainable_variables if id(v) not in covered]
    if rest:
        by_setting.setdefault((1.0, 0, float(t.beta_1)), []).extend(rest)
    result = []
    for (m, start, beta_1), variables in sorted(by_setting.items()):
        if m == 0.0:
            continue  # a frozen group
        opt = keras.optimizers.Adam(learning_rate=LearningRate.from_train_config(t, m, start),
                                    beta_1=beta_1, beta_2=t.beta_2)
        opt.build(variables)
        result.append((opt, variables))
    return result


# --------------------------------------------------------------------------------------------
# The train step
# --------------------------------------------------------------------------------------------
def temporal_weight_at(step: int, loss_cfg) -> float:
    """Stereo warm-up: 0 before temporal_start_step, then a linear ramp to 1."""
    if step < loss_cfg.temporal_start_step:
        return 0.0
    if loss_cfg.temporal_ramp_steps <= 0:
        return 1.0
    return min(1.0, (step - loss_cfg.temporal_start_step + 1) / loss_cfg.temporal_ramp_steps)


def _motion_stats(outputs, height, width) -> dict[str, tf.Tensor]:
    """Batch RMS of the predicted rotation (rad) and translation (m): a cheap way to watch
    the pose head wake up, since the intrinsics only converge once it predicts rotation.

    Also what the self-diagnosis of the intrinsics (:mod:`st_monodepth.observability`)
    accumulates: the mean square of the pitch (r_x) and yaw (r_y), and the fraction of pairs
    whose own pitch / yaw is informative for fy / fx at the predicted focal lengths."""
    rot = tf.reshape(tf.cast(outputs["rotation"], tf.float32), [-1, 3])
    trans = tf.cast(outputs["translation"], tf.float32)
    intr = tf.reshape(tf.cast(outputs["intrinsics"], tf.float32), [-1, 4])
    w, h = tf.cast(width, tf.float32), tf.cast(height, tf.float32)
    # |r| >= 2 f / size^2: this pair alone bounds the focal error below f (observability.py).
    informative = lambda r, f, size: tf.reduce_mean(
        tf.cast(tf.abs(r) >= 2.0 * f / size ** 2, tf.float32))
    return {"rotation_rms": tf.sqrt(tf.reduce_mean(tf.reduce_sum(rot ** 2, -1))),
            "translation_rms": tf.sqrt(tf.reduce_mean(tf.reduce_sum(trans ** 2, -1))),
            "rotation_x_ms": tf.reduce_mean(rot[:, 0] ** 2),
            "rotation_y_ms": tf.reduce_mean(rot[:, 1] ** 2),
            "rotation_x_informative": informative(rot[:, 0], intr[:, 1], h),
            "rotation_y_informative": informative(rot[:, 1], intr[:, 0], w)}


class TrainStep:
    """The train step: forward, paper loss, all-reduce, clip, guarded update.

    Gradients are all-reduced here (not inside the optimiser) so that global-norm clipping
    and the non-finite check see the gradient of the global batch, exactly as on one device.
    Keras optimisers all-reduce (sum) again inside ``apply`` when called in a replica context,
    so the summed gradient is handed over divided by the replica count.

    Two ways to gate the update on a finite loss and gradient:

    * one device (the default strategy): a single ``tf.function`` whose ``tf.cond`` skips
      ``optimizer.apply``, so a step is one graph call with no host round trip;
    * mirrored / multi-worker: the update runs as a second ``strategy.run`` only when the
      host has seen a finite step, because a ``tf.cond`` around ``optimizer.apply`` cannot
      cross the optimiser's synchronisation point inside a replica context (MirroredStrategy
      refuses it). Applying zeros instead would still move Adam's moments.

    ``jit_compile`` compiles the step with XLA (the network has no argmax ops, see
    :mod:`st_monodepth.layers`).
    """

    def __init__(self, model, optimizers, cfg: Config, strategy: tf.distribute.Strategy,
                 jit_compile: bool | None = None):
        self.model, self.optimizers, self.cfg, self.strategy = model, optimizers, cfg, strategy
        self.variables = [v for _, vs in optimizers for v in vs]
        jit = cfg.train.jit_compile if jit_compile is None else bool(jit_compile)
        self.single_device = strategy.num_replicas_in_sync == 1 and not isinstance(
            strategy, (tf.distribute.MirroredStrategy, tf.distribute.MultiWorkerMirroredStrategy))
        if self.single_device:
            self._step = tf.function(self._fused_step, jit_compile=jit, reduce_retracing=True)
        else:
            self._compute = tf.function(self._distributed_compute, jit_compile=jit,
                                        reduce_retracing=True)
            self._apply = tf.function(self._distributed_apply, jit_compile=jit)

    def _replica_compute(self, batch, temporal_weight):
        ctx = tf.distribute.get_replica_context()
        n = tf.cast(ctx.num_replicas_in_sync, tf.float32)
        with tf.GradientTape() as tape:
            outputs = self.model(batch["left"], training=True,
                                 src_offsets=self.cfg.data.src_offsets)
            loss, terms = losses_lib.total_loss(batch, outputs, self.cfg.loss, temporal_weight)
            scaled = loss / n
        grads = tape.gradient(scaled, self.variables)
        grads = [tf.zeros_like(v) if g is None else tf.convert_to_tensor(g)
                 for g, v in zip(grads, self.variables)]
        grads = ctx.all_reduce(tf.distribute.ReduceOp.SUM, grads)
        gnorm = tf.linalg.global_norm(grads)
        mean_loss = ctx.all_reduce(tf.distribute.ReduceOp.SUM, scaled)
        finite = tf.logical_and(tf.math.is_finite(gnorm), tf.math.is_finite(mean_loss))
        clip = self.cfg.train.clip_global_norm
        if clip > 0:
            factor = tf.minimum(1.0, clip / tf.maximum(gnorm, 1e-12))
            grads = [g * factor for g in grads]
        grads = [g / n for g in grads]
        intr = tf.reduce_mean(tf.cast(outputs["intrinsics"], tf.float32), axis=[0, 1])
        intr = ctx.all_reduce(tf.distribute.ReduceOp.SUM, intr) / n
        terms = dict(terms, **_motion_stats(outputs, tf.shape(batch["left"])[2],
                                            tf.shape(batch["left"])[3]))
        terms = {k: ctx.all_reduce(tf.distribute.ReduceOp.SUM, tf.cast(v, tf.float32)) / n
                 for k, v in terms.items()}
        terms["loss"] = mean_loss
        terms["grad_norm"] = gnorm
        return grads, terms, intr, finite

    def _fused_step(self, batch, temporal_weight):
        grads, terms, intr, finite = self._replica_compute(batch, temporal_weight)

        def apply():
            self._replica_apply(grads)
            return tf.constant(True)

        tf.cond(finite, apply, lambda: tf.constant(False))
        return terms, intr, finite

    def _distributed_compute(self, batch, temporal_weight):
        return self.strategy.run(self._replica_compute, args=(batch, temporal_weight))

    def _replica_apply(self, grads):
        i = 0
        for opt, vs in self.optimizers:
            opt.apply(grads[i:i + len(vs)], vs)
            i += len(vs)

    def _distributed_apply(self, grads):
        def apply(grads):
            # MultiWorkerMirroredStrategy's all-reduce inside optimizer.apply needs tensors
            # placed on the replica's device, which the function's inputs are not.
            self._replica_apply([tf.identity(g) for g in grads])
        self.strategy.run(apply, args=(grads,))

    def __call__(self, batch, temporal_weight: float):
        """Returns ``(terms, mean intrinsics, finite)``; the update is applied iff finite."""
        weight = tf.constant(temporal_weight, tf.float32)
        if self.single_device:
            return self._step(batch, weight)
        grads, terms, intr, finite = self._compute(batch, weight)
        first = lambda v: self.strategy.experimental_local_results(v)[0]
        finite = first(finite)
        if bool(finite.numpy()):
            self._apply(grads)
        return {k: first(v) for k, v in terms.items()}, first(intr), finite

    def concrete_function(self, batch, temporal_weight: float = 1.0):
        """The traced graph of one step (for FLOP counting)."""
        fn = self._step if self.single_device else self._compute
        return fn.get_concrete_function(batch, tf.constant(temporal_weight, tf.float32))


def _warn(message: str) -> None:
    print(message, file=sys.stderr)


def _all_finite(v) -> bool:
    value = np.asarray(v.numpy())
    return not np.issubdtype(value.dtype, np.floating) or bool(np.all(np.isfinite(value)))


def make_eval_step(model, cfg: Config):
    """Loss terms and mean predicted intrinsics on a batch, in inference mode."""
    @tf.function(jit_compile=False, reduce_retracing=True)
    def step(batch):
        outputs = model(batch["left"], training=False, src_offsets=cfg.data.src_offsets)
        _, terms = losses_lib.total_loss(batch, outputs, cfg.loss, 1.0)
        intr = tf.reduce_mean(tf.cast(outputs["intrinsics"], tf.float32), axis=[0, 1])
        return {k: tf.cast(v, tf.float32) for k, v in terms.items()}, intr
    return step


# --------------------------------------------------------------------------------------------
# Run folder helpers
# --------------------------------------------------------------------------------------------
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
        from .model import build_model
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
        self.eval_step = make_eval_step(self.model, cfg)
        self.metrics_path = self.run.metrics
        self.val_path = self.run.val_metrics
        self.observability_path = self.run.observability
        self.diagnosis = observability.SelfDiagnosis(
            cfg.train.observability_window, cfg.train.batch_size * len(cfg.data.src_offsets),
            cfg.data.width, cfg.data.height)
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
                    if cfg.train.on_nonfinite == "skip":
                        record = {"step": step + 1, "skipped_nonfinite": True}
                        append_jsonl(log_file, record, self.metrics_path)
                        step += 1
                        self.step_var.assign(step)
                        continue
                    stopped = "nonfinite"
                    last = self.manager.latest_checkpoint
                    raise NonFiniteLossError(
                        f"non-finite loss or gradient at step {step + 1} "
                        f"(loss={float(terms['loss'].numpy())}); no update was applied and no "
                        f"checkpoint written after it. Last good checkpoint: {last}. Lower "
                        "train.learning_rate, set train.clip_global_norm, or set "
                        "train.on_nonfinite=skip to skip such batches.")
                step += 1
                self.step_var.assign(step)
                intr_np = intr.numpy()
                self._update_ema(intr_np, step)
                self.diagnosis.update(step, {k: float(terms[k].numpy())
                                             for k in observability.SelfDiagnosis.FIELDS})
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
                           time.perf_counter() - t0, report)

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
                  "warning": observability.metric_scale_warning(params)}
        atomic_write_text(self.observability_path,
                          json.dumps(observability.jsonable(report), indent=2))
        return report

    def _distributed_train_data(self, start: int):
        from .data import pipeline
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
            rec[f"lr_{group}"] = float(LearningRate.from_train_config(
                t, t.lr_multipliers.get(group, 1.0), t.lr_start_steps.get(group, 0))(step - 1))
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


def load_trained_model(run_dir: str | os.PathLike, checkpoint: str | None = None):
    """Rebuild a run's model from ``RUN/config.yaml`` and restore its latest checkpoint.

    Returns ``(model, cfg, intrinsics_mean)``; intrinsics_mean is the running mean of the
    predicted (fx, fy, x0, y0) at the working resolution.
    """
    from .model import build_model
    run = RunDir(run_dir)
    cfg = run.load_config()
    set_precision(cfg.train.precision)
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=cfg.train.seed)
    intrinsics_ema = tf.Variable(tf.zeros([4]), trainable=False, name="intrinsics_ema")
    ckpt = tf.train.Checkpoint(model=model, intrinsics_ema=intrinsics_ema)
    if checkpoint is not None:
        ckpt.restore(checkpoint).expect_partial()
    elif restore_newest_good(ckpt, run.checkpoints, partial=True, report=_warn) is None:
        raise FileNotFoundError(f"no checkpoint in {run.checkpoints}")
    return model, cfg, intrinsics_ema.numpy()


def with_calibration(cfg: Config, intrinsics_px) -> Config:
    """``cfg`` with ``model.calibration`` from the data's mean calibration ``(fx, fy, x0, y0)``
    (pixels at the working resolution) when ``model.intrinsics=calibrated`` and none is set.

    Returns a new config (the given one is not changed). KITTI's dates differ in their
    calibration by well under 1 %, so one K for the whole training set is accurate enough.
    """
    m = cfg.model
    if m.intrinsics != "calibrated" or m.calibration:
        return cfg
    w, h = float(cfg.data.width), float(cfg.data.height)
    fx, fy, x0, y0 = (float(v) for v in intrinsics_px)
    model = dataclasses.replace(m, calibration=(fx / w, fy / h, x0 / w, y0 / h))
    return dataclasses.replace(cfg, model=model)


def train_on_kitti_root(cfg: Config, data_root: str | os.PathLike, split: str | os.PathLike,
                        run_dir: str | os.PathLike, val_split: str | os.PathLike | None = None,
                        resume: bool = False, epochs: float | None = None,
                        progress: bool = True, strategy: tf.distribute.Strategy | None = None,
                        log_fn: Callable[[dict], None] | None = None) -> TrainResult:
    """Train on a KITTI raw root (real, or the synthetic generator's ``DIR/raw``).

    ``epochs`` (if given) sets ``train.steps`` from the split size in a copy: ``cfg`` itself
    is never changed (the run's own ``RUN/config.yaml`` has the steps trained). Writes
    ``RUN/data_info.json`` (root, split, sample count, mean baseline) next to the config.
    """
    from .data import kitti, pipeline
    train_set = kitti.RawDataset(data_root, kitti.read_split(split), cfg.data.src_offsets,
                                 skip_unreadable=cfg.data.skip_unreadable)
    if len(train_set) == 0:
        raise ValueError(f"split {split} selects no usable training samples under {data_root}")
    if epochs is not None:
        steps = max(1, int(math.ceil(epochs * len(train_set) / cfg.train.batch_size)))
        cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, steps=steps))
    val_set = None
    if val_split:
        val_set = kitti.RawDataset(data_root, kitti.read_split(val_split), cfg.data.src_offsets,
                                   skip_unreadable=cfg.data.skip_unreadable)
    calibration = np.mean([s.calib.intrinsics_at(cfg.data.width, cfg.data.height)
                           for s in train_set.samples], axis=0)
    cfg = with_calibration(cfg, calibration)

    def train_data(skip_batches: int, shard: pipeline.Shard = pipeline.WHOLE):
        return pipeline.make_dataset(train_set, cfg.data, cfg.train.batch_size, training=True,
                                     seed=cfg.train.seed, repeat=True, skip_batches=skip_batches,
                                     shard=shard)

    def val_data():
        return pipeline.make_dataset(val_set, cfg.data, cfg.train.batch_size, training=False,
                                     seed=0, repeat=False)

    trainer = Trainer(cfg, run_dir, train_data, val_data if val_set else None, strategy=strategy)
    info = {"data_root": str(data_root), "split": str(split), "val_split": str(val_split or ""),
            "n_train_samples": len(train_set), "n_val_samples": len(val_set) if val_set else 0,
            "baseline_m": float(np.mean([s.baseline_m for s in train_set.samples])),
            "intrinsics_gt_at_working_resolution": calibration.tolist(),
            "steps_per_epoch": int(math.ceil(len(train_set) / cfg.train.batch_size))}
    if trainer.role.is_chief:
        RunDir(trainer.run_dir).write_data_info(info)
    return trainer.fit(resume=resume, progress=progress, log_fn=log_fn)
