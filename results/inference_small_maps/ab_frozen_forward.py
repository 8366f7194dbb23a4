"""The paper-size SavedModel's depth_uint8 on one 512x256 frame, three ways, called in turn in
one process: as exported now (variables, the decoder on TensorFlow's transposed convolutions),
and as a graph with the weights frozen into constants (so grappler can fold the kernel flips)
in the transposed and in the forward form. With SAME_PAD=1 the forward form's stride-1 layers
use "SAME" padding (fusable with bias and ReLU) and its stride-2 layer stays transposed.

    [SAME_PAD=1] python results/inference_small_maps/ab_frozen_forward.py ROUNDS
"""
import statistics, sys, tempfile, os, time
import numpy as np, tensorflow as tf
from tensorflow.python.framework.convert_to_constants import convert_variables_to_constants_v2
from st_monodepth.config import Config
from st_monodepth.model import build_model
from st_monodepth.export import export_saved_model, DepthMotionModule
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.bench.steps import measure_ceiling, FAKE_BASELINE_M, fake_intrinsics
from st_monodepth.accounting import forward_gflops
cfg = Config.load("paper").override(["train.precision=float32"])
h, w = cfg.data.height, cfg.data.width
model = build_model(cfg.model, h, w, seed=0)
d0 = tempfile.mkdtemp()
export_saved_model(model, d0, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
mod = DepthMotionModule(model, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
spec = tf.TensorSpec([None, None, None, 3], tf.uint8)
from st_monodepth.layers import set_deconv_formulation, Deconv2D
import st_monodepth.layers as L, os
if os.environ.get("SAME_PAD"):
    def _stride1(self, inputs, kernel):
        flipped = tf.transpose(tf.reverse(kernel, [0, 1]), [0, 1, 3, 2])
        return tf.nn.conv2d(inputs, flipped, 1, "SAME")
    Deconv2D._stride1 = _stride1
    _orig2 = Deconv2D._stride2
    def call(self, inputs):
        if self.uses_forward_convs() and self.strides[0] == 2:
            return L.keras.layers.Conv2DTranspose.call(self, inputs)
        return _orig_call(self, inputs)
    _orig_call = Deconv2D.call
    Deconv2D.call = call
def frozen_for(form):
    set_deconv_formulation(model, form)
    conc = tf.function(lambda im: mod._depth(im)).get_concrete_function(spec)
    set_deconv_formulation(model, "auto")
    return convert_variables_to_constants_v2(conc)
class M(tf.Module):
    def __init__(self, frozen):
        super().__init__(); self.f = frozen
    @tf.function(input_signature=[spec])
    def depth(self, image):
        out = self.f(image)
        return {"out%d" % i: o for i, o in enumerate(out)} if isinstance(out, (list, tuple)) else out
dirs = {}
for form in ("transpose", "forward"):
    m = M(frozen_for(form))
    dirs[form] = tempfile.mkdtemp()
    tf.saved_model.save(m, dirs[form], signatures={"depth_uint8": m.depth.get_concrete_function()})
d1 = dirs["transpose"]; d2 = dirs["forward"]
du = lambda d: sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(d) for f in fs) / 1e6
print("sizes MB", du(d0), du(d1), du(d2))
t = time.time(); l0 = tf.saved_model.load(d0); print("load0", time.time() - t)
t = time.time(); l1 = tf.saved_model.load(d1); print("load1", time.time() - t)
s0, s1 = l0.signatures["depth_uint8"], l1.signatures["depth_uint8"]
s2 = tf.saved_model.load(d2).signatures["depth_uint8"]
print("maxrel forward frozen", float(tf.reduce_max(tf.abs(s0(image=tf.zeros([1,h,w,3],tf.uint8)+100)["depth"] / s2(image=tf.zeros([1,h,w,3],tf.uint8)+100)["out0"] - 1))))
u8 = tf.constant(np.random.default_rng(0).integers(0, 256, (1, h, w, 3), dtype=np.uint8))
a, b = s0(image=u8), s1(image=u8)
print({k: v.shape for k, v in b.items()})
print("maxrel", float(tf.reduce_max(tf.abs(a["depth"] / b["out0"] - 1))))
calls = {"savedmodel now": lambda: s0(image=u8)["depth"].numpy(),
         "savedmodel frozen transpose": lambda: s1(image=u8)["out0"].numpy(),
         "savedmodel frozen forward": lambda: s2(image=u8)["out0"].numpy()}
print("ceiling", measure_ceiling()["ceiling_gflops_fp32"], flush=True)
g = forward_gflops(cfg.model, h, w)
times = interleaved_times_ms(calls, int(sys.argv[1]) if len(sys.argv) > 1 else 20)
for k, t in times.items():
    print(f"{k:28s} median {statistics.median(t):7.1f} ms min {min(t):7.1f}  {g/statistics.median(t)*1e3:.0f} GFLOP/s")
