"""One process, calls alternating: the cpu preset's loss and gradients (no update), summed to
a scalar, four ways: the whole computation as one XLA cluster; no XLA; the network in
TensorFlow's kernels with only the loss and its gradient w.r.t. the network's outputs as an XLA
cluster ("hybrid"); and one XLA cluster with the decoder's transposed convolutions in the
forward form. Self-contained (needs no patch).

``--parts`` times the hybrid's parts instead: the network's forward alone, its forward and
backward given fixed output gradients, and the loss's cluster. ``--threads`` sets TensorFlow's
intra-op threads.

    python results/jit_scope/ab_loss_cluster.py float32|mixed_bfloat16 REPEATS [--parts] [--threads N]
"""
import argparse
import statistics

import tensorflow as tf

from st_monodepth import losses
from st_monodepth.bench.steps import _model_precision, _train_setup, measure_ceiling
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.config import Config
from st_monodepth.layers import set_deconv_formulation


def total(tensors):
    return tf.add_n([tf.reduce_sum(tf.cast(x, tf.float32)) for x in tensors if x is not None])


def variants(model, cfg, vs, loss_cluster):
    off = cfg.data.src_offsets

    def fused(b):
        with tf.GradientTape() as tape:
            out = model(b["left"], training=True, src_offsets=off)
            loss = losses.total_loss(b, out, cfg.loss, 1.0)[0]
        return loss, total(tape.gradient(loss, vs))

    @tf.function(jit_compile=False)
    def hybrid(b):
        with tf.GradientTape() as tape:
            out = model(b["left"], training=True, src_offsets=off)
        loss, cot = loss_cluster(b, out)
        g = tape.gradient(tf.nest.flatten(out), vs, output_gradients=tf.nest.flatten(cot))
        return loss, total(g)

    return {"xla whole": tf.function(fused, jit_compile=True),
            "no xla": tf.function(fused, jit_compile=False),
            "hybrid": hybrid,
            "xla forward": tf.function(fused, jit_compile=True)}


def parts(model, cfg, vs, loss_cluster, batch):
    off = cfg.data.src_offsets
    out0 = model(batch["left"], training=True, src_offsets=off)
    cot0 = loss_cluster(batch, out0)[1]

    @tf.function
    def forward(b):
        return total(tf.nest.flatten(model(b["left"], training=True, src_offsets=off)))

    @tf.function
    def forward_backward(b, cot):
        with tf.GradientTape() as tape:
            out = model(b["left"], training=True, src_offsets=off)
        return total(tape.gradient(tf.nest.flatten(out), vs, output_gradients=tf.nest.flatten(cot)))

    return {"model fwd": lambda: forward(batch).numpy(),
            "model fwd+bwd": lambda: forward_backward(batch, cot0).numpy(),
            "loss+cot xla": lambda: loss_cluster(batch, out0)[0].numpy()}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("precision", choices=["float32", "mixed_bfloat16"])
    p.add_argument("repeats", type=int)
    p.add_argument("--parts", action="store_true")
    p.add_argument("--threads", type=int)
    args = p.parse_args()
    if args.threads:
        tf.config.threading.set_intra_op_parallelism_threads(args.threads)
    cfg = Config.load("cpu").override([f"train.precision={args.precision}"])
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)

        @tf.function(jit_compile=True)
        def loss_cluster(b, out):
            with tf.GradientTape() as tape:
                tape.watch(out)
                loss = losses.total_loss(b, out, cfg.loss, 1.0)[0]
            return loss, tape.gradient(loss, out, unconnected_gradients="zero")

        if args.parts:
            calls = parts(model, cfg, step.variables, loss_cluster, batch)
        else:
            calls = {}
            for name, fn in variants(model, cfg, step.variables, loss_cluster).items():
                # Traced at the first call, so the formulation set here is the one it keeps.
                set_deconv_formulation(model, "forward" if name == "xla forward" else "auto")
                print(name, "first loss, gradient sum", [float(x) for x in fn(batch)], flush=True)
                calls[name] = lambda fn=fn: fn(batch)[1].numpy()
        print("fp32 ceiling", measure_ceiling()["ceiling_gflops_fp32"])
        times = interleaved_times_ms(calls, args.repeats)
    for name, t in times.items():
        print(f"{args.precision} {name:14s} median {statistics.median(t):7.1f} ms  min {min(t):7.1f}")


if __name__ == "__main__":
    main()
