"""The hybrid's parts, timed alternately in one process: the network's forward alone, its forward
and backward given fixed output gradients (TensorFlow's kernels), and the loss with its output
gradients as an XLA cluster. A third argument sets TensorFlow's intra-op threads.

    python results/jit_scope/loss_cluster_parts.py float32|mixed_bfloat16 REPEATS [THREADS]
"""
import statistics, sys
import tensorflow as tf
from st_monodepth.config import Config
from st_monodepth import losses
from st_monodepth.bench.steps import _model_precision, _train_setup
from st_monodepth.bench.timing import interleaved_times_ms
prec = sys.argv[1]; reps = int(sys.argv[2])
if len(sys.argv) > 3: tf.config.threading.set_intra_op_parallelism_threads(int(sys.argv[3]))
cfg = Config.load("cpu").override([f"train.precision={prec}"])
with _model_precision(cfg):
    model, step, batch = _train_setup(cfg)
    off = cfg.data.src_offsets; vs = step.variables
    out0 = model(batch["left"], training=True, src_offsets=off)
    @tf.function(jit_compile=True)
    def loss_and_cot(b, out):
        with tf.GradientTape() as tape:
            tape.watch(out)
            loss = losses.total_loss(b, out, cfg.loss, 1.0)[0]
        return loss, tape.gradient(loss, out, unconnected_gradients="zero")
    _, cot0 = loss_and_cot(batch, out0)
    @tf.function
    def fwd(b):
        out = model(b["left"], training=True, src_offsets=off)
        return tf.add_n([tf.reduce_sum(tf.cast(x, tf.float32)) for x in tf.nest.flatten(out)])
    @tf.function
    def fwd_bwd(b, cot):
        with tf.GradientTape() as tape:
            out = model(b["left"], training=True, src_offsets=off)
        g = tape.gradient(tf.nest.flatten(out), vs, output_gradients=tf.nest.flatten(cot))
        return tf.add_n([tf.reduce_sum(tf.cast(x, tf.float32)) for x in g if x is not None])
    calls = {"model fwd": lambda: fwd(batch).numpy(),
             "model fwd+bwd": lambda: fwd_bwd(batch, cot0).numpy(),
             "loss+cot xla": lambda: loss_and_cot(batch, out0)[0].numpy()}
    t = interleaved_times_ms(calls, reps)
for k, v in t.items():
    print(f"{prec} {k:14s} median {statistics.median(v):7.1f} ms  min {min(v):7.1f}")
