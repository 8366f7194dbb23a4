"""A/B in one process, steps alternating: the cpu preset's training step with XLA compiling
the whole step (``train.jit_scope: step``, the only way before), the same with the decoder's
transposed convolutions as forward convolutions (``model.deconv_formulation: forward``,
results/xla_deconv), and XLA compiling only the loss and its gradient with respect to the
network's outputs while the network runs TensorFlow's (oneDNN's) kernels (``jit_scope:
loss``). Each in float32 and mixed_bfloat16, same seed, the bench's random batch. The
``jit_scope`` option was measured and not kept: ``git apply results/jit_scope/jit_scope.patch``
first.

    python results/jit_scope/ab_jit_scope.py --json results/jit_scope/ab_<cpu>_<date>.json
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

VARIANTS = {"step": ["train.jit_scope=step"],
            "step, forward deconv": ["train.jit_scope=step", "model.deconv_formulation=forward"],
            "loss": ["train.jit_scope=loss"]}


def build(precision: str, overrides: list[str]):
    cfg = Config.load("cpu").override([f"train.precision={precision}", *overrides])
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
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
              "variants": VARIANTS, "first_loss": {}, "step_ms": {}, "step_ms_min": {}}
    calls = {}
    for precision in args.precisions.split(","):
        for name, overrides in VARIANTS.items():
            key = f"{precision} / {name}"
            calls[key], report["first_loss"][key] = build(precision, overrides)
            print(key, "first loss", report["first_loss"][key], flush=True)
    times = interleaved_times_ms(calls, args.repeats)
    for key, t in times.items():
        report["step_ms"][key] = statistics.median(t)
        report["step_ms_min"][key] = min(t)
        print(f"{key:40s} median {statistics.median(t):6.1f} ms  min {min(t):6.1f} ms")
    report["seconds"] = round(time.time() - started, 1)
    with open(args.json, "w") as f:
        json.dump(report, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
