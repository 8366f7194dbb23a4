"""The paper preset's fp32 training step with ``model.conv_gradients`` forward and tensorflow,
built in one process and called alternately (after one untimed warm-up call each), with the
fp32 ceiling measured in the same process.

    python results/bench_epyc_704b4e6_2026-12-24/ab_paper_step.py [REPEATS] [--json FILE]
"""
import argparse
import json
import statistics

from st_monodepth.bench.steps import _train_setup, measure_ceiling
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.config import Config


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("repeats", nargs="?", type=int, default=3)
    parser.add_argument("--json")
    args = parser.parse_args()
    runners, first_loss = {}, {}
    for mode in ("tensorflow", "forward"):
        cfg = Config.load("paper").override(["train.precision=float32",
                                             f"model.conv_gradients={mode}"])
        _, step, batch = _train_setup(cfg)
        first_loss[mode] = float(step(batch, 1.0)[0]["loss"])
        runners[mode] = lambda step=step, batch=batch: float(step(batch, 1.0)[0]["loss"])
    ceiling = measure_ceiling()["ceiling_gflops_fp32"]
    times = interleaved_times_ms(runners, args.repeats, warmup=1)
    out = {"ceiling_gflops_fp32": ceiling, "first_loss": first_loss, "repeats": args.repeats,
           "step_s": {m: statistics.median(t) / 1e3 for m, t in times.items()},
           "step_s_all": {m: [round(v / 1e3, 3) for v in t] for m, t in times.items()}}
    print(json.dumps(out, indent=1))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
