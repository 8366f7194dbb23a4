"""One process, calls alternating: the cpu preset's loss and gradients (no update), summed to a
scalar, four ways: the whole computation as one XLA cluster; no XLA; the network in TensorFlow's
kernels with only the loss and its gradient w.r.t. the network's outputs as an XLA cluster
("hybrid"); and one XLA cluster with the decoder's transposed convolutions in the forward form.
Self-contained (needs no patch).

    python results/jit_scope/ab_loss_cluster.py float32|mixed_bfloat16 REPEATS
"""
import statistics, sys
import tensorflow as tf
from st_monodepth.config import Config
from st_monodepth import losses
from st_monodepth.bench.steps import _model_precision, _train_setup, measure_ceiling
from st_monodepth.bench.timing import interleaved_times_ms

prec = sys.argv[1] if len(sys.argv) > 1 else "float32"
reps = int(sys.argv[2]) if len(sys.argv) > 2 else 20
cfg = Config.load("cpu").override([f"train.precision={prec}"])
calls, firsts = {}, {}
with _model_precision(cfg):
    model, step, batch = _train_setup(cfg)
    off = cfg.data.src_offsets
    vs = step.variables

    def fused(b):
        with tf.GradientTape() as tape:
            out = model(b["left"], training=True, src_offsets=off)
            loss = losses.total_loss(b, out, cfg.loss, 1.0)[0]
        g = tape.gradient(loss, vs)
        return loss, tf.add_n([tf.reduce_sum(tf.cast(x, tf.float32)) for x in g if x is not None])

    @tf.function(jit_compile=True)
    def loss_and_cotangents(b, out):
        with tf.GradientTape() as tape:
            tape.watch(out)
            loss = losses.total_loss(b, out, cfg.loss, 1.0)[0]
        return loss, tape.gradient(loss, out, unconnected_gradients="zero")

    @tf.function(jit_compile=False)
    def hybrid(b):
        with tf.GradientTape() as tape:
            out = model(b["left"], training=True, src_offsets=off)
        loss, cot = loss_and_cotangents(b, out)
        flat, fcot = tf.nest.flatten(out), tf.nest.flatten(cot)
        g = tape.gradient(flat, vs, output_gradients=fcot)
        return loss, tf.add_n([tf.reduce_sum(tf.cast(x, tf.float32)) for x in g if x is not None])

    variants = {"xla whole": tf.function(fused, jit_compile=True),
                "no xla": tf.function(fused, jit_compile=False),
                "hybrid": hybrid,
                "xla forward": tf.function(fused, jit_compile=True)}
    from st_monodepth.layers import set_deconv_formulation
    for k, fn in variants.items():
        set_deconv_formulation(model, "forward" if k == "xla forward" else "auto")
        l, s = fn(batch)
        firsts[k] = (float(l), float(s))
        print(k, firsts[k], flush=True)
        calls[k] = (lambda fn=fn: fn(batch)[1].numpy())
print("ceiling", measure_ceiling()["ceiling_gflops_fp32"])
t = interleaved_times_ms(calls, reps)
for k, v in t.items():
    print(f"{prec} {k:12s} median {statistics.median(v):7.1f} ms  min {min(v):7.1f}")
