"""A/B in one process, steps alternating: the cpu preset's XLA-compiled training step with the
decoder's transposed convolutions (``Deconv2D``) in TensorFlow's transposed form, which
``formulation="auto"`` picked before wherever TensorFlow's oneDNN ops are on, against their
forward-convolution form (``model.deconv_formulation: forward``), and the forward form with the
stride-1 convolutions' gradients also as forward convolutions (``model.conv_gradients:
forward``; the preset says ``tensorflow``). Each in float32 and mixed_bfloat16, same seed,
the bench's random batch.

    python results/xla_deconv/ab_xla_deconv.py --json results/xla_deconv/ab_<cpu>.json
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

from st_monodepth.bench.steps import _model_precision, _train_setup, measure_ceiling
from st_monodepth.bench.suite import machine_info
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.config import Config
from st_monodepth.layers import set_conv_gradients, set_deconv_formulation

VARIANTS = {"transpose": ("transpose", "tensorflow"),
            "forward": ("forward", "tensorflow"),
            "forward, forward gradients": ("forward", "forward")}


def build(precision: str, formulation: str, gradients: str):
    cfg = Config.load("cpu").override([f"train.precision={precision}"])
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
        set_deconv_formulation(model, formulation)
        set_conv_gradients(model, gradients)
        loss = float(step(batch, 1.0)[0]["loss"])        # traces under this precision
    return (lambda: float(step(batch, 1.0)[0]["loss"])), loss


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--json", required=True)
    p.add_argument("--repeats", type=int, default=40)
    p.add_argument("--precisions", default="float32,mixed_bfloat16")
    args = p.parse_args(argv)
    started = time.time()
    report = {"machine": machine_info(), "ceiling": measure_ceiling(), "repeats": args.repeats,
              "first_loss": {}, "step_ms": {}, "step_ms_min": {}}
    calls = {}
    for precision in args.precisions.split(","):
        for name, (formulation, gradients) in VARIANTS.items():
            key = f"{precision} / {name}"
            calls[key], report["first_loss"][key] = build(precision, formulation, gradients)
            print(key, "first loss", report["first_loss"][key], flush=True)
    times = interleaved_times_ms(calls, args.repeats)
    for key, t in times.items():
        report["step_ms"][key] = statistics.median(t)
        report["step_ms_min"][key] = min(t)
        print(f"{key:45s} median {statistics.median(t):6.1f} ms  min {min(t):6.1f} ms")
    report["seconds"] = round(time.time() - started, 1)
    with open(args.json, "w") as f:
        json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
