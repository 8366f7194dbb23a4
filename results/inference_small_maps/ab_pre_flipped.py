"""The paper-size SavedModel's depth_uint8 on one 512x256 frame (float32, untrained weights),
exported with the decoder's stride-1 transposed convolutions on pre-flipped kernels (what
export_saved_model writes since this change) and without (the same code with
layers.pre_flipped_kernels made a no-op: TensorFlow's transposed convolution where oneDNN is on),
saved, loaded and called in turn with the ceiling's convolution in one process.

    python results/inference_small_maps/ab_pre_flipped.py ROUNDS [--json PATH]
"""
import argparse, contextlib, json, os, statistics, tempfile
import numpy as np, tensorflow as tf
from st_monodepth import export
from st_monodepth.accounting import forward_gflops
from st_monodepth.bench.steps import (FAKE_BASELINE_M, ceiling_conv, fake_intrinsics,
                                      measure_ceiling, time_in_turn)
from st_monodepth.bench.suite import machine_info
from st_monodepth.config import Config
from st_monodepth.model import build_model

p = argparse.ArgumentParser()
p.add_argument("rounds", type=int)
p.add_argument("--json")
args = p.parse_args()
cfg = Config.load("paper").override(["train.precision=float32"])
h, w = cfg.data.height, cfg.data.width
model = build_model(cfg.model, h, w, seed=0)
size_mb = lambda d: sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(d) for f in fs) / 1e6
frame = tf.constant(np.random.default_rng(0).integers(0, 256, (1, h, w, 3), dtype=np.uint8))
signatures, sizes, depths = {}, {}, {}
real = export.pre_flipped_kernels
for name, ctx in (("pre-flipped", real), ("transposed", lambda *a: contextlib.nullcontext())):
    export.pre_flipped_kernels = ctx
    d = tempfile.mkdtemp()
    export.export_saved_model(model, d, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
    export.pre_flipped_kernels = real
    signatures[name] = tf.saved_model.load(d).signatures["depth_uint8"]
    sizes[name] = size_mb(d)
    depths[name] = signatures[name](image=frame)["depth"].numpy()
ref = (export.DepthMotionModule(model, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
       ._metric(model.depth(tf.cast(frame, tf.float32) / 255.0)[0][..., 0], w, FAKE_BASELINE_M,
                fake_intrinsics(h, w)[0])["depth"].numpy())
ceiling = measure_ceiling()
names = list(signatures)
times, conv = time_in_turn([lambda s=signatures[n]: s(image=frame)["depth"].numpy() for n in names],
                           args.rounds, 2, ceiling_conv())
g = forward_gflops(cfg.model, h, w)
report = {"machine": machine_info(), "ceiling": ceiling, "rounds": args.rounds,
          "depth_gflops": g, "savedmodel_mb": sizes,
          "max_rel_diff_vs_model": {n: float(np.max(np.abs(depths[n] / ref - 1))) for n in names},
          "depth_ms": {}, "paired_fraction_fp32": {},
          "ceiling_conv_in_turn_median_gflops": statistics.median(conv)}
for n, t in zip(names, times):
    report["depth_ms"][n] = 1e3 * statistics.median(t)
    report["paired_fraction_fp32"][n] = statistics.median(g / s / c for s, c in zip(t, conv))
print(json.dumps(report["depth_ms"]), json.dumps(report["paired_fraction_fp32"]),
      json.dumps(report["max_rel_diff_vs_model"]), json.dumps(sizes),
      "ceiling", round(ceiling["ceiling_gflops_fp32"]))
if args.json:
    with open(args.json, "w") as f:
        json.dump(report, f, indent=1)
