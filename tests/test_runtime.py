"""Precision selection (train.precision: auto) and strategies."""
import os
import subprocess
import sys

import pytest
import tensorflow as tf

from st_monodepth import runtime


def test_cpu_flags_are_read_from_cpuinfo(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nmodel name\t: Some CPU\nflags\t\t: fpu avx2 fma avx512f\n")
    assert runtime.cpu_flags(info) == {"fpu", "avx2", "fma", "avx512f"}
    assert runtime.cpu_flags(tmp_path / "missing") == set()
    assert runtime.cpu_model(info) == "Some CPU"
    assert runtime.cpu_model(tmp_path / "missing") == "?"


@pytest.mark.parametrize("flags, expected", [
    ({"avx2", "fma"}, "float32"),
    ({"avx512f", "avx512_vnni"}, "float32"),              # AVX-512 alone emulates bf16
    ({"avx512f", "avx512_bf16"}, "mixed_bfloat16"),
    ({"avx512f", "amx_tile", "amx_bf16"}, "mixed_bfloat16"),
])
def test_auto_picks_bf16_only_with_native_support(flags, expected):
    if tf.config.list_physical_devices("GPU"):
        pytest.skip("a GPU decides before the CPU flags")
    assert runtime.resolve_precision("auto", flags) == expected
    supported, reason = runtime.native_bf16(flags)
    assert supported == (expected == "mixed_bfloat16") and reason


def test_explicit_precisions_pass_through_and_unknown_ones_are_refused():
    assert runtime.resolve_precision("float32", {"amx_bf16"}) == "float32"
    assert runtime.resolve_precision("mixed_bfloat16", set()) == "mixed_bfloat16"
    with pytest.raises(ValueError, match="train.precision must be one of"):
        runtime.resolve_precision("fp16")


def test_set_precision_returns_the_policy_it_set():
    import keras
    try:
        assert runtime.set_precision("float32") == "float32"
        assert keras.mixed_precision.global_policy().name == "float32"
        used = runtime.set_precision("auto")
        assert keras.mixed_precision.global_policy().name == used
    finally:
        keras.mixed_precision.set_global_policy("float32")


def test_unknown_strategy_and_multiworker_without_tf_config(monkeypatch):
    with pytest.raises(ValueError, match="must be one of"):
        runtime.make_strategy("tpu")
    monkeypatch.delenv("TF_CONFIG", raising=False)
    with pytest.raises(ValueError, match="TF_CONFIG"):
        runtime.make_strategy("multiworker")


@pytest.mark.parametrize("setting,expected", [("0", "False"), ("1", "True")])
def test_onednn_enabled_follows_tensorflows_switch(setting, expected):
    """TF_ENABLE_ONEDNN_OPTS decides it when set (read once, when TensorFlow loads: hence a
    fresh interpreter per setting)."""
    env = {**os.environ, "TF_ENABLE_ONEDNN_OPTS": setting, "TF_CPP_MIN_LOG_LEVEL": "3"}
    out = subprocess.run([sys.executable, "-c", "from st_monodepth.runtime import "
                          "onednn_enabled; print(onednn_enabled())"],
                         env=env, capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip().splitlines()[-1] == expected


def test_xla_compiling_is_true_only_while_tracing_a_jit_compiled_function():
    seen = {}

    def probe(key):
        def fn(x):
            seen[key] = runtime.xla_compiling()
            return x
        return fn

    tf.function(probe("xla"), jit_compile=True)(tf.constant(1.0))
    tf.function(probe("graph"), jit_compile=False)(tf.constant(1.0))
    # A plain tf.function called from an XLA-compiled one is compiled with it.
    inner = tf.function(probe("nested"))
    tf.function(lambda x: inner(x), jit_compile=True)(tf.constant(1.0))
    assert seen == {"xla": True, "graph": False, "nested": True}
    assert runtime.xla_compiling() is False          # eager


@pytest.mark.parametrize("onednn,mode,expected", [(True, "auto", True), (False, "auto", False),
                                                  (False, "onednn", True), (True, "xla", False)])
def test_xla_kernels_auto_follows_tensorflows_onednn_ops(monkeypatch, onednn, mode, expected):
    monkeypatch.setattr(runtime, "onednn_enabled", lambda: onednn)
    assert runtime.resolve_xla_kernels(mode) is expected
    monkeypatch.setenv("XLA_FLAGS", "--xla_dump_hlo_as_text")
    assert runtime.set_xla_kernels(mode) is expected
    assert os.environ["XLA_FLAGS"] == (f"--xla_dump_hlo_as_text {runtime.XLA_ONEDNN_FLAG}="
                                       f"{str(expected).lower()}")


@pytest.mark.parametrize("flags,expected", [("--xla_cpu_experimental_onednn_custom_call=false", False),
                                            ("--xla_cpu_experimental_onednn_custom_call", True)])
def test_set_xla_kernels_keeps_the_users_own_flag(monkeypatch, flags, expected):
    monkeypatch.setenv("XLA_FLAGS", flags)
    assert runtime.set_xla_kernels("onednn" if not expected else "xla") is expected
    assert os.environ["XLA_FLAGS"] == flags


def test_xla_kernels_refuses_an_unknown_mode():
    with pytest.raises(ValueError, match="train.xla_kernels"):
        runtime.resolve_xla_kernels("on")


def test_xla_onednn_flag_set_after_importing_tensorflow_reaches_xla(tmp_path):
    """XLA reads XLA_FLAGS at its first compilation, not at import: set then, its CPU
    convolution becomes a oneDNN call (a fresh interpreter, since the flags are read once)."""
    script = (
        "import os, glob, tensorflow as tf\n"
        "from st_monodepth.runtime import set_xla_kernels\n"
        f"os.environ['XLA_FLAGS'] = '--xla_dump_to={tmp_path} --xla_dump_hlo_as_text'\n"
        "assert set_xla_kernels('onednn')\n"
        "k = tf.ones([3, 3, 8, 8])\n"
        "tf.function(lambda x: tf.nn.conv2d(x, k, 1, 'SAME'), jit_compile=True)(tf.ones([1, 8, 8, 8]))\n"
        f"hlo = ''.join(open(p).read() for p in glob.glob('{tmp_path}/*after_optimizations.txt'))\n"
        "print('onednn' if '__onednn$convolution' in hlo else 'xla')\n")
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    env.pop("XLA_FLAGS", None)
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=180, check=True)
    assert out.stdout.strip().splitlines()[-1] == "onednn", out.stderr[-2000:]
