"""TF profiler op time of the paper-size SavedModel's ``depth_uint8`` on one 512x256 frame
(float32, untrained weights, as export_saved_model writes it now), by op type and by layer of
the depth network, with each layer's GFLOP/s (its FLOPs from accounting.architecture_plan).
Op time is summed over TensorFlow's two inter-op threads: ops that overlap count twice.

    python results/inference_overheads/profile_depth.py [CALLS]
"""
import collections, re, statistics, sys, tempfile, time
import numpy as np, tensorflow as tf
from st_monodepth import export
from st_monodepth.accounting import architecture_plan
from st_monodepth.bench.profile import profiled_op_times
from st_monodepth.bench.steps import FAKE_BASELINE_M, fake_intrinsics
from st_monodepth.config import Config
from st_monodepth.model import build_model

calls = int(sys.argv[1]) if len(sys.argv) > 1 else 5
cfg = Config.load("paper").override(["train.precision=float32"])
h, w = cfg.data.height, cfg.data.width
model = build_model(cfg.model, h, w, seed=0)
folder = tempfile.mkdtemp()
export.export_saved_model(model, folder, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
depth = tf.saved_model.load(folder).signatures["depth_uint8"]
frame = tf.constant(np.random.default_rng(0).integers(0, 256, (1, h, w, 3), dtype=np.uint8))
wall = []
for i in range(15):
    t0 = time.perf_counter()
    depth(image=frame)["depth"].numpy()
    wall.append(time.perf_counter() - t0)
by_type, by_name = collections.Counter(), collections.Counter()
for (op_type, op_name), seconds in profiled_op_times(
        lambda: depth(image=frame)["depth"].numpy(), calls).items():
    by_type[op_type] += 1e3 * seconds
    by_name[(op_type, op_name)] += 1e3 * seconds
print(f"wall {1e3 * statistics.median(wall[5:]):.1f} ms a frame (median of 10); "
      f"op time {sum(by_type.values()):.1f} ms")
for op_type, ms in by_type.most_common(15):
    print(f"  {op_type:34s} {ms:6.2f} ms")
flops = {(s.name if s.part != "decoder" or not s.name.startswith("disp") else s.name + "_conv"):
         s.flops for s in architecture_plan(cfg.model, h, w) if s.part in ("encoder", "decoder")}
per_layer, other = collections.Counter(), collections.Counter()
for (op_type, op_name), ms in by_name.items():
    match = re.search(r"depth_net/([^/]+)/", op_name)
    layer = match.group(1) if match else None
    if layer in flops:
        per_layer[layer] += ms
    else:
        other[(op_type, layer or op_name.rsplit("/", 1)[-1])] += ms
print("layer                      ms      GFLOP   GFLOP/s")
for layer, f in flops.items():
    print(f"  {layer:24s} {per_layer[layer]:6.2f}  {f / 1e9:7.3f}  {f / 1e6 / max(per_layer[layer], 1e-9):7.0f}")
print(f"  layers {sum(per_layer.values()):.1f} ms; other ops {sum(other.values()):.1f} ms, the largest:")
for (op_type, where), ms in other.most_common(12):
    print(f"    {op_type:28s} {where:28s} {ms:5.2f} ms")
