"""Where training runs: number precision, whose kernels XLA runs, and the ``tf.distribute`` strategy.

``train.precision: auto`` (the default) picks ``mixed_bfloat16`` only where the device computes
bfloat16 natively: a CPU with AMX-BF16 or AVX512-BF16, or a GPU of compute capability >= 8.0.
Elsewhere TensorFlow emulates bfloat16, which measured 3x *slower* than float32 on an AVX-512
CPU without those units, so ``auto`` means float32 there.

``train.xla_kernels`` says whether a step XLA compiles runs its CPU convolutions and matmuls as
oneDNN calls or on XLA's own kernels (:func:`set_xla_kernels`; results/xla_onednn).
"""
from __future__ import annotations

import os
from pathlib import Path

import keras
import tensorflow as tf

from .config import PRECISIONS, STRATEGIES, XLA_KERNELS
# /proc/cpuinfo flags of the x86 units that run bfloat16 arithmetic natively.
BF16_CPU_FLAGS = ("amx_bf16", "avx512_bf16")
# The vector extensions worth reporting next to a speed figure.
REPORTED_CPU_FLAGS = ("avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile",
                      "amx_bf16", "amx_int8")


def _cpuinfo_field(names: tuple[str, ...], cpuinfo: str | os.PathLike) -> str | None:
    """The value of the first ``/proc/cpuinfo`` line starting with one of ``names``."""
    try:
        text = Path(cpuinfo).read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith(names):
            return line.split(":", 1)[1].strip()
    return None


def cpu_flags(cpuinfo: str | os.PathLike = "/proc/cpuinfo") -> set[str]:
    """The CPU feature flags the kernel reports (empty where there is no /proc/cpuinfo)."""
    return set((_cpuinfo_field(("flags", "Features"), cpuinfo) or "").split())


def cpu_model(cpuinfo: str | os.PathLike = "/proc/cpuinfo") -> str:
    """The CPU's model name, ``"?"`` where the kernel does not say."""
    return _cpuinfo_field(("model name",), cpuinfo) or "?"


def onednn_enabled() -> bool:
    """Whether TensorFlow's oneDNN CPU ops are on in this process: set by
    ``TF_ENABLE_ONEDNN_OPTS``, else TensorFlow's default (on for x86 CPUs with AVX512-VNNI,
    AVX512-BF16 or AMX, off elsewhere). False when this TensorFlow does not say."""
    try:
        from tensorflow.python.util import _pywrap_util_port
        return bool(_pywrap_util_port.IsMklEnabled())
    except (ImportError, AttributeError):
        return False


# XLA's option that rewrites its CPU convolutions and matmuls into oneDNN calls (TF 2.22).
XLA_ONEDNN_FLAG = "--xla_cpu_experimental_onednn_custom_call"


def resolve_xla_kernels(mode: str) -> bool:
    """``train.xla_kernels`` -> whether XLA should call oneDNN. "auto": where TensorFlow's own
    oneDNN ops are on and there is no GPU, the machines it was measured on (config.py)."""
    if mode not in XLA_KERNELS:
        raise ValueError(f"train.xla_kernels must be one of {list(XLA_KERNELS)}, got {mode!r}")
    if mode == "auto":
        return onednn_enabled() and not tf.config.list_physical_devices("GPU")
    return mode == "onednn"


def set_xla_kernels(mode: str) -> bool:
    """Put ``train.xla_kernels``' choice into ``XLA_FLAGS`` and return whether XLA will call
    oneDNN. XLA reads ``XLA_FLAGS`` once, at the process's first XLA compilation, so this must
    run before it (the train step does, when it is built); a choice the user already wrote
    into ``XLA_FLAGS`` is kept and reported."""
    flags = os.environ.get("XLA_FLAGS", "")
    for word in flags.split():
        name, _, value = word.partition("=")
        if name == XLA_ONEDNN_FLAG:
            return value.lower() in ("", "true", "1")     # a bare flag means true
    on = resolve_xla_kernels(mode)
    os.environ["XLA_FLAGS"] = f"{flags} {XLA_ONEDNN_FLAG}={str(on).lower()}".strip()
    return on


def xla_compiling() -> bool:
    """Whether the graph being traced now will be compiled by XLA: the body of a
    ``tf.function(jit_compile=True)`` or of a function nested in one. False outside any trace,
    and when this TensorFlow does not say (the check is TensorFlow's own, not a public API;
    ``tests/test_runtime.py`` fails if it stops answering)."""
    try:
        from tensorflow.python.framework import ops
        from tensorflow.python.ops import control_flow_util
        return bool(control_flow_util.GraphOrParentsInXlaContext(ops.get_default_graph()))
    except (ImportError, AttributeError):
        return False


def runs_onednn_kernels() -> bool:
    """Whether the graph being traced now runs TensorFlow's oneDNN kernels: oneDNN's ops are on
    in this process and XLA is not compiling the graph (XLA has convolutions of its own)."""
    return onednn_enabled() and not xla_compiling()


def native_bf16(flags: set[str] | None = None) -> tuple[bool, str]:
    """``(supported, reason)``: does this machine compute bfloat16 natively?"""
    for gpu in tf.config.list_physical_devices("GPU"):
        cc = tf.config.experimental.get_device_details(gpu).get("compute_capability")
        if cc and tuple(cc) >= (8, 0):
            return True, f"GPU {gpu.name} with compute capability {cc[0]}.{cc[1]}"
    flags = cpu_flags() if flags is None else flags
    found = [f for f in BF16_CPU_FLAGS if f in flags]
    if found:
        return True, f"CPU flags {', '.join(found)}"
    return False, f"no GPU >= 8.0 and none of the CPU flags {', '.join(BF16_CPU_FLAGS)}"


def resolve_precision(policy: str, flags: set[str] | None = None) -> str:
    """``auto`` -> ``mixed_bfloat16`` where bfloat16 is native, else ``float32``; the other
    values are returned as they are (after validation)."""
    if policy not in PRECISIONS:
        raise ValueError(f"train.precision must be one of {PRECISIONS}, got {policy!r}")
    if policy != "auto":
        return policy
    return "mixed_bfloat16" if native_bf16(flags)[0] else "float32"


def set_precision(policy: str) -> str:
    """Set the global Keras dtype policy before the model is built; returns the policy used."""
    resolved = resolve_precision(policy)
    keras.mixed_precision.set_global_policy(resolved)
    return resolved


def make_strategy(name: str, cluster_timeout_s: float | None = None) -> tf.distribute.Strategy:
    """``default`` (one device), ``mirrored`` (all local GPUs, or all logical CPUs when there
    are no GPUs) or ``multiworker`` (hosts described by the ``TF_CONFIG`` environment, see
    :mod:`st_monodepth.cluster`; ``cluster_timeout_s`` bounds the wait for every task and is
    required for it)."""
    if name == "default":
        return tf.distribute.get_strategy()
    if name == "mirrored":
        gpus = tf.config.list_logical_devices("GPU")
        devices = [d.name for d in gpus] or [d.name for d in tf.config.list_logical_devices("CPU")]
        return tf.distribute.MirroredStrategy(devices)
    if name == "multiworker":
        from .cluster import multiworker_strategy
        return multiworker_strategy(cluster_timeout_s)
    raise ValueError(f"train.strategy must be one of {STRATEGIES}, got {name!r}")
