"""Two cuts of per-frame overhead, each against the code before it, in one process:

* ``infer ROUNDS``: the paper-size SavedModel's ``depth_uint8`` on one 512x256 frame (float32,
  untrained weights) as exported now (identity resizes skipped at the training size, the
  disparity heads as plain convolutions where oneDNN's kernels run) and as exported before
  (both resizes always run, the 16->2 head on column groups), saved, loaded and called in
  turn with the ceiling's convolution.
* ``paper-step ROUNDS``: the paper preset's float32 training step with its 16->2 head as a
  plain convolution (now, where oneDNN's kernels run) and on column groups (before), in turn.

    python results/inference_overheads/ab_overheads.py infer|paper-step ROUNDS [--json PATH]
"""
import argparse, contextlib, json, statistics, tempfile
import numpy as np, tensorflow as tf
from st_monodepth import export, layers, runtime
from st_monodepth.accounting import forward_gflops
from st_monodepth.bench.steps import (FAKE_BASELINE_M, _train_setup, ceiling_conv,
                                      counted_step_gflops, fake_intrinsics, measure_ceiling,
                                      time_in_turn)
from st_monodepth.bench.suite import machine_info
from st_monodepth.config import Config
from st_monodepth.model import build_model

on_column_groups = layers.SmallMapConv2D._on_column_groups


def groups_as_before(self, *args):
    """The rule before: column groups wherever the layer's shape allows, oneDNN or not."""
    saved, runtime.runs_onednn_kernels = runtime.runs_onednn_kernels, lambda: False
    try:
        return on_column_groups(self, *args)
    finally:
        runtime.runs_onednn_kernels = saved


@contextlib.contextmanager
def before(also_resize: bool):
    resize = export._resize
    layers.SmallMapConv2D._on_column_groups = groups_as_before
    if also_resize:
        export._resize = lambda images, size, antialias=False: tf.image.resize(
            images, size, method="bilinear", antialias=antialias)
    try:
        yield
    finally:
        layers.SmallMapConv2D._on_column_groups = on_column_groups
        export._resize = resize


def infer(cfg, rounds):
    h, w = cfg.data.height, cfg.data.width
    model = build_model(cfg.model, h, w, seed=0)
    frame = tf.constant(np.random.default_rng(0).integers(0, 256, (1, h, w, 3), dtype=np.uint8))
    calls, depths = {}, {}
    for name, ctx in (("now", contextlib.nullcontext()), ("before", before(True))):
        d = tempfile.mkdtemp()
        with ctx:
            export.export_saved_model(model, d, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
        sig = tf.saved_model.load(d).signatures["depth_uint8"]
        depths[name] = sig(image=frame)["depth"].numpy()
        calls[name] = lambda s=sig: s(image=frame)["depth"].numpy()
    rel = float(np.max(np.abs(depths["now"] / depths["before"] - 1)))
    return calls, forward_gflops(cfg.model, h, w), {"max_rel_diff_depth": rel}


def paper_step(cfg, rounds):
    calls, losses = {}, {}
    for name, ctx in (("now", contextlib.nullcontext()), ("before", before(False))):
        with ctx:
            _, step, batch = _train_setup(cfg)
            losses[name] = float(step(batch, 1.0)[0]["loss"])      # traced here
        calls[name] = lambda step=step, batch=batch: float(step(batch, 1.0)[0]["loss"])
    return calls, counted_step_gflops(cfg), {"first_loss": losses}


p = argparse.ArgumentParser()
p.add_argument("what", choices=["infer", "paper-step"])
p.add_argument("rounds", type=int)
p.add_argument("--json")
args = p.parse_args()
cfg = Config.load("paper").override(["train.precision=float32"])
calls, gflops, extra = (infer if args.what == "infer" else paper_step)(cfg, args.rounds)
ceiling = measure_ceiling()
names = list(calls)
times, conv = time_in_turn([calls[n] for n in names], args.rounds, 2, ceiling_conv())
report = {"what": args.what, "machine": machine_info(), "ceiling": ceiling,
          "rounds": args.rounds, "gflops": gflops, **extra,
          "ceiling_conv_in_turn_median_gflops": statistics.median(conv),
          "ms": {n: 1e3 * statistics.median(t) for n, t in zip(names, times)},
          "paired_fraction_fp32": {n: statistics.median(gflops / s / c for s, c in zip(t, conv))
                                   for n, t in zip(names, times)}}
report["speed_up"] = report["ms"]["before"] / report["ms"]["now"]
print(json.dumps({k: report[k] for k in ("ms", "paired_fraction_fp32", "speed_up")}),
      json.dumps(extra), "ceiling", round(ceiling["ceiling_gflops_fp32"]))
if args.json:
    with open(args.json, "w") as f:
        json.dump(report, f, indent=1)
