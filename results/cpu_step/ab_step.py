"""The cpu preset's training step with this session's three changes switched on one by one, in
one process, calls alternating (``bench.timing.interleaved_times_ms``):

* ``before``: SSIM on ``[N, H, W, C]`` with ``tf.pad(mode="REFLECT")`` (the code before 54c9d05,
  reproduced below), convolutions on every map size, one XLA cluster with the finiteness cond
  inside;
* ``+ssim``: SSIM on the merged ``[N, H, W*C]`` view (``losses.ssim``, 54c9d05);
* ``+small_maps``: also maps of <= 16 pixels convolved as matmuls (``SmallMapConv2D``, 93646d8);
* ``+split_gate``: also compute and update as two XLA clusters (``TrainStep``, 0c4d5ad).

All four start from the same seed and batch (the bench's random one) and give the same loss.

    python results/cpu_step/ab_step.py --json results/cpu_step/ab_<cpu>.json [--repeats 30]

Prints the median and minimum seconds per step and the fraction of the fp32 ceiling measured
in the same process (``bench.steps.measure_ceiling``), with the step's FLOPs counted as
``make bench`` counts them.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import time

import tensorflow as tf

import st_monodepth.losses as losses
from st_monodepth.bench.steps import _train_setup, count_graph_flops, measure_ceiling
from st_monodepth.bench.suite import machine_info
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.config import Config
from st_monodepth.layers import Deconv2D, SmallMapConv2D

VARIANTS = ("before", "+ssim", "+small_maps", "+split_gate")
_REFLECT_1 = [[0, 0], [1, 1], [1, 1], [0, 0]]


def _box3_valid_nhwc(padded):
    rows = padded[:, :-2] + padded[:, 1:-1] + padded[:, 2:]
    return (rows[:, :, :-2] + rows[:, :, 1:-1] + rows[:, :, 2:]) * (1.0 / 9.0)


@tf.custom_gradient
def _box3_nhwc(images):
    def grad(upstream):
        spread = _box3_valid_nhwc(tf.pad(upstream, [[0, 0], [2, 2], [2, 2], [0, 0]]))
        return tf.raw_ops.MirrorPadGrad(input=spread, paddings=_REFLECT_1, mode="REFLECT")
    return _box3_valid_nhwc(tf.pad(images, _REFLECT_1, mode="REFLECT")), grad


def ssim_nhwc(x, y, c1=losses.SSIM_C1, c2=losses.SSIM_C2):
    """``losses.ssim`` as it was before 54c9d05 (same values)."""
    x = tf.convert_to_tensor(x)
    y = tf.cast(y, x.dtype)
    mu_x, mu_y = _box3_nhwc(x), _box3_nhwc(y)
    sigma_x = _box3_nhwc(x * x) - mu_x * mu_x
    sigma_y = _box3_nhwc(y * y) - mu_y * mu_y
    sigma_xy = _box3_nhwc(x * y) - mu_x * mu_y
    return ((2.0 * mu_x * mu_y + c1) * (2.0 * sigma_xy + c2)
            / ((mu_x * mu_x + mu_y * mu_y + c1) * (sigma_x + sigma_y + c2)))


@contextlib.contextmanager
def old_ssim():
    """``losses.ssim`` replaced by the [N, H, W, C] version while steps are traced."""
    new = losses.ssim
    losses.ssim = ssim_nhwc
    try:
        yield
    finally:
        losses.ssim = new


def build(variant: str, cfg: Config):
    """(train step, batch) of ``variant``, traced and run once."""
    level = VARIANTS.index(variant)
    model, step, batch = _train_setup(cfg)
    if level < 2:                                   # convolutions on every map size
        for layer in model._flatten_layers():
            if isinstance(layer, (SmallMapConv2D, Deconv2D)):
                layer.matmul_max_pixels = 0
    if level < 3:                                   # one XLA cluster, cond inside
        step._step = tf.function(step._fused_step, jit_compile=True, reduce_retracing=True)
    with old_ssim() if level < 1 else contextlib.nullcontext():
        loss = float(step(batch, 1.0)[0]["loss"])
        flops = count_graph_flops(step.concrete_function(batch))
    return step, batch, loss, flops


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--repeats", type=int, default=30)
    args = parser.parse_args()
    t0 = time.perf_counter()
    cfg = Config.load("cpu")
    ceiling = measure_ceiling()["ceiling_gflops_fp32"]
    built = {v: build(v, cfg) for v in VARIANTS}
    times = interleaved_times_ms(
        {v: (lambda s=s, b=b: float(s(b, 1.0)[0]["loss"])) for v, (s, b, _, _) in built.items()},
        args.repeats)
    out = {"machine": machine_info(), "ceiling_gflops_fp32": ceiling, "repeats": args.repeats,
           "variants": {}}
    for v, (_, _, loss, flops) in built.items():
        med = statistics.median(times[v]) / 1e3
        out["variants"][v] = {"step_s": med, "step_s_min": min(times[v]) / 1e3,
                              "first_loss": loss, "step_gflops": flops / 1e9,
                              "fraction_fp32": flops / 1e9 / med / ceiling}
        print(f"{v:12s} {med:.3f} s/step (min {min(times[v]) / 1e3:.3f}), "
              f"{flops / 1e9:.2f} GFLOP, {flops / 1e9 / med / ceiling:.2f} of "
              f"{ceiling:.0f} GFLOP/s, first loss {loss:.6f}")
    out["seconds"] = time.perf_counter() - t0
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
