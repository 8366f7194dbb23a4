"""TF profiler op self-time of one preset's training step (two steps traced after two warm-up
steps), parsed from the xplane file: op types with their share, then every
``Conv2DBackpropInput`` by layer. Seconds per step, summed over the compute threads.

    python results/decoder_deconv/profile_step.py paper|cpu

Printed, not written (the trace goes to a temporary folder); results/decoder_deconv/README.md
has the 2026-12-23 run of ``paper`` (AMD EPYC, AVX2).
"""
import collections
import sys

from st_monodepth.bench.profile import profiled_op_times
from st_monodepth.bench.steps import _train_setup
from st_monodepth.config import Config

TRACED_STEPS = 2


def main(preset: str) -> None:
    _, step, batch = _train_setup(Config.load(preset))
    for _ in range(2):
        float(step(batch, 1.0)[0]["loss"])
    times = profiled_op_times(lambda: float(step(batch, 1.0)[0]["loss"]), TRACED_STEPS)
    by_type = collections.Counter()
    for (op_type, _), t in times.items():
        by_type[op_type] += t
    total = sum(by_type.values())
    print(f"op time per step: {total:.2f} s over the compute threads")
    for op_type, t in by_type.most_common(12):
        print(f"{op_type:32s} {t:7.3f} s {100 * t / total:5.1f} %")
    print("Conv2DBackpropInput by layer:")
    for (op_type, op_name), t in times.most_common():
        if op_type == "Conv2DBackpropInput":
            print(f"  {op_name[-80:]:80s} {t:6.3f} s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "paper")
