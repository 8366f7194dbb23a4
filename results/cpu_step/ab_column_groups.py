"""The cpu preset's training step with the disparity layers convolved plainly or on column
groups (``layers.conv2d_column_groups``), in one process, calls alternating
(``bench.timing.interleaved_times_ms``). Both start from the same seed and batch (the bench's
random one); the first loss is printed for each.

    python results/cpu_step/ab_column_groups.py [--preset cpu] [--repeats 30] [--json FILE]

The fraction of the fp32 ceiling uses the ceiling measured in the same process and the step's
FLOPs as ``make bench`` counts them (``bench.steps.counted_step_gflops``).
"""
from __future__ import annotations

import argparse
import json
import statistics

from st_monodepth.bench.steps import _train_setup, counted_step_gflops, measure_ceiling
from st_monodepth.bench.suite import machine_info
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.config import Config
from st_monodepth.layers import SmallMapConv2D


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", default="cpu")
    p.add_argument("--repeats", type=int, default=30)
    p.add_argument("--json")
    args = p.parse_args(argv)
    cfg = Config.load(args.preset)
    runners, first_loss = {}, {}
    for name in ("convolution", "column_groups"):
        model, step, batch = _train_setup(cfg)
        if name == "convolution":
            for layer in model._flatten_layers():
                if isinstance(layer, SmallMapConv2D):
                    layer.column_groups = False
        first_loss[name] = float(step(batch, 1.0)[0]["loss"])
        runners[name] = lambda step=step, batch=batch: float(step(batch, 1.0)[0]["loss"])
    times = interleaved_times_ms(runners, args.repeats)
    ceiling = measure_ceiling()["ceiling_gflops_fp32"]
    gflops = counted_step_gflops(cfg)
    out = {"preset": args.preset, "repeats": args.repeats, "machine": machine_info(),
           "ceiling_gflops_fp32": ceiling, "step_gflops": gflops, "variants": {}}
    for name, ms in times.items():
        median = statistics.median(ms)
        out["variants"][name] = {"first_loss": first_loss[name], "median_ms": median,
                                 "min_ms": min(ms),
                                 "fraction_of_ceiling": gflops / (median / 1e3) / ceiling}
        print(f"{name:14s} first loss {first_loss[name]:.6f}  median {median:6.1f} ms  "
              f"min {min(ms):6.1f} ms  {out['variants'][name]['fraction_of_ceiling']:.3f} "
              f"of {ceiling:.0f} GFLOP/s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
