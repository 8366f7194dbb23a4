"""One training step: forward, the paper's loss, all-reduce, clipping and the guarded update
(and the evaluation step)."""
from __future__ import annotations

import tensorflow as tf

from ..config import Config
from ..runtime import set_xla_kernels
from .. import losses as losses_lib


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
    whose own pitch / yaw is informative for fy / fx at the predicted focal lengths, and the
    rotation's spread over the pairs."""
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
            "rotation_y_informative": informative(rot[:, 1], intr[:, 0], w),
            # Variance over the pairs (mean of the three axes): 0 when the pose head answers
            # every pair alike, which is what a collapsed motion code does.
            "rotation_spread_ms": tf.reduce_mean(tf.math.reduce_variance(rot, axis=0))}


class TrainStep:
    """The train step: forward, paper loss, all-reduce, clip, guarded update.

    Gradients are all-reduced here (not inside the optimiser) so that global-norm clipping
    and the non-finite check see the gradient of the global batch, exactly as on one device.
    Keras optimisers all-reduce (sum) again inside ``apply`` when called in a replica context,
    so the summed gradient is handed over divided by the replica count.

    Two ways to gate the update on a finite loss and gradient:

    * one device (the default strategy): a single ``tf.function`` whose ``tf.cond`` skips
      ``optimizer.apply``, so a step is one graph call with no host round trip (with
      ``jit_compile`` the compute and the update are two XLA clusters on either side of it);
    * mirrored / multi-worker: the update runs as a second ``strategy.run`` only when the
      host has seen a finite step, because a ``tf.cond`` around ``optimizer.apply`` cannot
      cross the optimiser's synchronisation point inside a replica context (MirroredStrategy
      refuses it). Applying zeros instead would still move Adam's moments.

    ``jit_compile`` compiles the step with XLA (the network has no argmax ops, see
    :mod:`st_monodepth.layers`), as one cluster for forward, loss and gradients and one for
    the update, with its convolutions as oneDNN calls where ``train.xla_kernels`` says
    (:func:`st_monodepth.runtime.set_xla_kernels`).
    """

    def __init__(self, model, optimizers, cfg: Config, strategy: tf.distribute.Strategy,
                 jit_compile: bool | None = None):
        self.model, self.optimizers, self.cfg, self.strategy = model, optimizers, cfg, strategy
        self.variables = [v for _, vs in optimizers for v in vs]
        jit = cfg.train.jit_compile if jit_compile is None else bool(jit_compile)
        # Whether XLA calls oneDNN for this step (train.xla_kernels); None without XLA.
        self.xla_onednn = set_xla_kernels(cfg.train.xla_kernels) if jit else None
        self.single_device = strategy.num_replicas_in_sync == 1 and not isinstance(
            strategy, (tf.distribute.MirroredStrategy, tf.distribute.MultiWorkerMirroredStrategy))
        if self.single_device and jit:
            # XLA compiles the compute and the update as two clusters, and the finiteness gate
            # is a TensorFlow cond between them. One cluster with the cond inside had XLA turn
            # the cond into selects and copy every variable and Adam moment first (153 copies,
            # ~34 ms of a 0.25 s cpu-preset step on an AMD EPYC).
            self._compute_xla = tf.function(self._replica_compute, jit_compile=True,
                                            reduce_retracing=True)
            self._apply_xla = tf.function(self._replica_apply, jit_compile=True)
            self._step = tf.function(self._gated_step, jit_compile=False, reduce_retracing=True)
        elif self.single_device:
            self._step = tf.function(self._fused_step, jit_compile=False, reduce_retracing=True)
        else:
            self._compute = tf.function(self._distributed_compute, jit_compile=jit,
                                        reduce_retracing=True)
            self._apply = tf.function(self._distributed_apply, jit_compile=jit)

    def _replica_compute(self, batch, temporal_weight):
        ctx = tf.distribute.get_replica_context()
        n = tf.cast(ctx.num_replicas_in_sync, tf.float32)
        if self.cfg.model.intrinsics_head == "per_sequence" and "calibration_index" not in batch:
            # Without it every sample would train the default K, i.e. all entries alike.
            raise ValueError("model.intrinsics_head=per_sequence trains on batches with a "
                             "calibration_index: build them with pipeline.make_dataset("
                             "calibration_dates=training.batch_calibration_dates(cfg))")
        with tf.GradientTape() as tape:
            outputs = self.model(batch["left"], training=True,
                                 src_offsets=self.cfg.data.src_offsets,
                                 calibration_index=batch.get("calibration_index"))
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
        return self._gate(self._replica_compute(batch, temporal_weight), self._replica_apply)

    def _gated_step(self, batch, temporal_weight):
        return self._gate(self._compute_xla(batch, temporal_weight), self._apply_xla)

    @staticmethod
    def _gate(computed, apply_fn):
        """``apply_fn(grads)`` inside a ``tf.cond`` on the step's finiteness."""
        grads, terms, intr, finite = computed

        def apply():
            apply_fn(grads)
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


def make_eval_step(model, cfg: Config):
    """Loss terms and mean predicted intrinsics on a batch, in inference mode."""
    @tf.function(jit_compile=False, reduce_retracing=True)
    def step(batch):
        outputs = model(batch["left"], training=False, src_offsets=cfg.data.src_offsets,
                        calibration_index=batch.get("calibration_index"))
        _, terms = losses_lib.total_loss(batch, outputs, cfg.loss, 1.0)
        intr = tf.reduce_mean(tf.cast(outputs["intrinsics"], tf.float32), axis=[0, 1])
        return {k: tf.cast(v, tf.float32) for k, v in terms.items()}, intr
    return step
