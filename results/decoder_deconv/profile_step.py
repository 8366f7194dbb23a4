"""TF profiler op self-time of one preset's training step (two steps traced after two warm-up
steps), parsed from the xplane file: op types with their share, then every
``Conv2DBackpropInput`` by layer. Seconds per step, summed over the compute threads.

    python results/decoder_deconv/profile_step.py paper|cpu

Printed, not written (the trace goes to a temporary folder); results/decoder_deconv/README.md
has the 2026-12-23 run of ``paper`` (AMD EPYC, AVX2).
"""
import collections
import glob
import sys
import tempfile

import tensorflow as tf
from tensorflow.tsl.profiler.protobuf import xplane_pb2

from st_monodepth.bench.steps import _train_setup
from st_monodepth.config import Config

TRACED_STEPS = 2
# The executor's enclosing events on the compute threads, not ops.
NOT_OPS = {"Process", "Run"}


def op_times(trace_dir: str) -> collections.Counter:
    """``{(op type, op name): seconds}`` over the traced steps."""
    path = sorted(glob.glob(trace_dir + "/**/*.xplane.pb", recursive=True))[-1]
    space = xplane_pb2.XSpace()
    with open(path, "rb") as f:
        space.ParseFromString(f.read())
    times = collections.Counter()
    for plane in space.planes:
        for line in plane.lines:
            if "Eigen" not in line.name and "tf_Compute" not in line.name:
                continue
            for event in line.events:
                name = plane.event_metadata[event.metadata_id].name
                if ":" not in name:
                    continue
                op_name, op_type = name.rsplit(":", 1)
                if op_type.strip() not in NOT_OPS:
                    times[(op_type, op_name)] += event.duration_ps / 1e12
    return times


def main(preset: str) -> None:
    _, step, batch = _train_setup(Config.load(preset))
    for _ in range(2):
        float(step(batch, 1.0)[0]["loss"])
    with tempfile.TemporaryDirectory() as trace_dir:
        tf.profiler.experimental.start(trace_dir)
        for _ in range(TRACED_STEPS):
            float(step(batch, 1.0)[0]["loss"])
        tf.profiler.experimental.stop()
        times = op_times(trace_dir)
    by_type = collections.Counter()
    for (op_type, _), t in times.items():
        by_type[op_type] += t / TRACED_STEPS
    total = sum(by_type.values())
    print(f"op time per step: {total:.2f} s over the compute threads")
    for op_type, t in by_type.most_common(12):
        print(f"{op_type:32s} {t:7.3f} s {100 * t / total:5.1f} %")
    print("Conv2DBackpropInput by layer:")
    for (op_type, op_name), t in times.most_common():
        if op_type == "Conv2DBackpropInput":
            print(f"  {op_name[-80:]:80s} {t / TRACED_STEPS:6.3f} s")


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "paper")
