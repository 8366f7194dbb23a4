"""Op and XLA thunk time from the TF profiler: what the README's and results' profiles are read
with."""
from __future__ import annotations

import collections
import glob
import re
import tempfile

# The executor's enclosing events on the compute threads, not ops.
NOT_OPS = {"Process", "Run"}


# A thunk's trace event is named after its HLO instruction (``ynn_fusion.17``,
# ``custom-call.3.clone__onednn$convolution``): lower case, no spaces or colons, unlike
# TensorFlow's and the runtime's own events ("EagerExecute", "end: ynn_fusion", "op:Type").
HLO_NAME = re.compile(r"^[a-z][a-z0-9_.$-]*$")


def _newest_space(trace_dir: str):
    """The newest ``*.xplane.pb`` under ``trace_dir`` (a ``tf.profiler.experimental`` trace)."""
    from tensorflow.tsl.profiler.protobuf import xplane_pb2
    paths = sorted(glob.glob(trace_dir + "/**/*.xplane.pb", recursive=True))
    if not paths:
        raise FileNotFoundError(f"no *.xplane.pb under {trace_dir}: was the profiler started?")
    space = xplane_pb2.XSpace()
    with open(paths[-1], "rb") as f:
        space.ParseFromString(f.read())
    return space


def xla_thunk_times(trace_dir: str) -> collections.Counter:
    """``{thunk name: seconds}`` summed over all threads of the newest trace under
    ``trace_dir``: the HLO instructions (fusions, custom calls such as
    ``custom-call.3.clone__onednn$convolution``, ``ynn_fusion.17``) that XLA's CPU runtime
    ran, on its worker threads or the calling one. XLA records them only with
    ``--xla_cpu_enable_xprof_traceme=true`` in ``XLA_FLAGS`` at the first compilation; each
    event's own cost then inflates short thunks."""
    space = _newest_space(trace_dir)
    times = collections.Counter()
    for plane in space.planes:
        for line in plane.lines:
            for event in line.events:
                name = plane.event_metadata[event.metadata_id].name
                if HLO_NAME.match(name):
                    times[name] += event.duration_ps / 1e12
    return times


def op_times(trace_dir: str) -> collections.Counter:
    """``{(op type, op name): seconds}`` summed over the compute threads of the newest
    ``*.xplane.pb`` under ``trace_dir`` (a ``tf.profiler.experimental`` trace). Ops that run
    at once on TensorFlow's inter-op threads each count in full."""
    space = _newest_space(trace_dir)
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


def profiled_op_times(fn, calls: int, reader=op_times) -> collections.Counter:
    """``reader``'s times (:func:`op_times`, or :func:`xla_thunk_times`) of ``calls`` calls
    of ``fn()``, traced into a temporary folder, per call (seconds)."""
    import tensorflow as tf
    with tempfile.TemporaryDirectory() as trace_dir:
        tf.profiler.experimental.start(trace_dir)
        try:
            for _ in range(calls):
                fn()
        finally:
            tf.profiler.experimental.stop()
        times = reader(trace_dir)
    return collections.Counter({key: t / calls for key, t in times.items()})
