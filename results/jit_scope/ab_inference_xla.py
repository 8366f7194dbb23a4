"""The paper-size depth network's forward pass on one 256x512 frame (what the SavedModel's
``depth`` runs), float32, with and without XLA, each with the decoder's transposed convolutions
in TensorFlow's transposed form and in the forward form; alternating calls in one process.

    python results/jit_scope/ab_inference_xla.py REPEATS
"""
import statistics, sys
import numpy as np, tensorflow as tf
from st_monodepth.config import Config
from st_monodepth.model import build_model
from st_monodepth.layers import set_deconv_formulation
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.bench.steps import measure_ceiling
from st_monodepth.accounting import forward_gflops
cfg = Config.load("paper").override(["train.precision=float32"])
h, w = cfg.data.height, cfg.data.width
model = build_model(cfg.model, h, w, seed=0)
x = tf.constant(np.random.default_rng(0).random((1, h, w, 3), dtype=np.float32))
calls, outs = {}, {}
for form in ("transpose", "forward"):
    for jit in (False, True):
        set_deconv_formulation(model, form)
        fn = tf.function(lambda im: model.depth(im), jit_compile=jit)
        fn.get_concrete_function(tf.TensorSpec([1, h, w, 3], tf.float32))
        out = fn(x)
        key = f"{form} xla={jit}"
        outs[key] = out
        def call(f=fn):
            o = f(x); tf.nest.flatten(o)[0].numpy()
        calls[key] = call
print("ceiling", measure_ceiling(), flush=True)
g = forward_gflops(cfg.model, h, w)
times = interleaved_times_ms(calls, int(sys.argv[1]) if len(sys.argv) > 1 else 20)
ref = tf.nest.flatten(outs["transpose xla=False"])[0].numpy()
for k, t in times.items():
    d = np.abs(tf.nest.flatten(outs[k])[0].numpy() - ref).max()
    print(f"{k:22s} median {statistics.median(t):7.1f} ms min {min(t):7.1f}  {g/statistics.median(t)*1e3:.0f} GFLOP/s  maxdiff {d:.2e}")
