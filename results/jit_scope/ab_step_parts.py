"""Where the hybrid's gain goes in the real train step: ``TrainStep.loss_and_gradients``, the
step's compute (with the gradients' bookkeeping) and the full step (with the gated update),
for ``train.jit_scope`` step and loss, alternating in one process. Needs the option:
``git apply results/jit_scope/jit_scope.patch`` first.

    python results/jit_scope/ab_step_parts.py float32|mixed_bfloat16 REPEATS
"""
import statistics, sys
import tensorflow as tf
from st_monodepth.config import Config
from st_monodepth import losses
from st_monodepth.bench.steps import _model_precision, _train_setup
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.training import TrainStep, make_optimizers
prec = sys.argv[1]; reps = int(sys.argv[2])
w = tf.constant(1.0)
with _model_precision(Config.load("cpu").override([f"train.precision={prec}"])):
    calls = {}
    for scope in ("step", "loss"):
        cfg = Config.load("cpu").override([f"train.precision={prec}", f"train.jit_scope={scope}"])
        model, step, batch = _train_setup(cfg)
        tot = lambda g: tf.add_n([tf.reduce_sum(tf.cast(x, tf.float32)) for x in g])
        f_lg = tf.function(lambda b, step=step: tot(step.loss_and_gradients(b, w)[3]), jit_compile=(scope == "step"))
        calls[f"{scope} loss_and_gradients"] = (lambda f=f_lg, b=batch: f(b).numpy())
        calls[f"{scope} compute"] = (lambda s=step, b=batch: s._compute_xla(b, w)[3].numpy())
        calls[f"{scope} full step"] = (lambda s=step, b=batch: s(b, 1.0)[2].numpy())
    t = interleaved_times_ms(calls, reps)
for k, v in t.items():
    print(f"{prec} {k:26s} median {statistics.median(v):7.1f} ms  min {min(v):7.1f}")
