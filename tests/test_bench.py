"""st_monodepth.bench (st-bench, tools/bench.py): the pieces measure what they claim, and the JSON carries the keys other
tools and the README rely on (toy sizes: the figures themselves are not checked)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from st_monodepth import bench
from st_monodepth.bench.suite import train_variants
from st_monodepth.cli import bench as bench_cli
from st_monodepth.config import ARCHS
from st_monodepth.model import flops_breakdown


def tiny_cfg(*overrides):
    return next(iter(bench.size_configs(quick=True, tiny=True).values())).override(list(overrides))


def test_ceiling_is_positive_and_takes_the_larger():
    c = bench.measure_ceiling(matmul_n=256, conv_hw=(16, 32), conv_channels=16, repeats=1)
    assert all(v > 0 for v in c.values())
    assert c["ceiling_gflops_fp32"] == max(c["matmul_gflops_fp32"], c["conv_gflops_fp32"])


@pytest.mark.parametrize("probe_s, size", ((1e9, 128), (0.0, 32)))
def test_ceiling_matmul_grows_only_while_one_call_is_quick(probe_s, size):
    # Emulated bf16 (no AVX512-BF16/AMX) would otherwise spend minutes per 4096² call.
    c = bench.measure_ceiling(matmul_n=128, matmul_start=32, conv_hw=(16, 32),
                              conv_channels=16, repeats=1, probe_s=probe_s)
    assert c["matmul_n_fp32"] == c["matmul_n_bf16"] == size


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_counted_step_flops_cover_forward_and_backward():
    # The profiler's count of the traced train step must exceed the analytic forward count
    # of the depth network over every image of the batch (backward is about twice forward).
    cfg = tiny_cfg()
    r = bench.bench_train_step(cfg, steps=1, warmup=0)
    images = cfg.train.batch_size * (1 + len(cfg.data.src_offsets))
    forward = flops_breakdown(cfg.model, cfg.data.height, cfg.data.width)["depth_per_image"] * images
    assert r["finite"] and r["step_s"] > 0
    assert 2.0 * forward < r["step_gflops"] < 20.0 * forward


def test_summary_ratios_from_measured_rows():
    rows = [{"size": "s", "arch": a, "precision": p, "step_s": t, "samples_per_s": 4 / t,
             "step_gflops": 10.0}
            for a, p, t in (("combined", "float32", 1.0), ("separate", "float32", 1.2),
                            ("combined", "mixed_bfloat16", 0.5), ("separate", "mixed_bfloat16", 0.6))]
    report = {"ceiling": {"ceiling_gflops_fp32": 100.0, "ceiling_gflops_bf16": 200.0},
              "train": rows,
              "infer_ms": {"float32": {"depth_ms": 250.0, "motion_ms": 1.0, "depth_gflops": 5.0,
                                       "height": 8, "width": 16}},
              "pipeline": {"s": {"png": {"samples_per_s": 16.0}, "cached": {"samples_per_s": 80.0}}}}
    s = bench.summarise(report)
    assert s["combined_over_separate_speed"]["float32/s"] == pytest.approx(1.2)
    assert s["bf16_over_fp32_speed"]["combined/s"] == pytest.approx(2.0)
    assert s["achieved_fraction_fp32"]["combined/float32/s"] == pytest.approx(0.1)
    assert s["infer_fraction_fp32"] == pytest.approx(0.2)       # 5 GFLOP in 0.25 s of 100
    # Demand is the fastest step of the size (bf16 combined: 8 samples/s).
    assert s["pipeline_over_train_demand"]["s"]["png"] == pytest.approx(2.0)
    assert s["pipeline_over_train_demand"]["s"]["cached"] == pytest.approx(10.0)
    assert s["bf16_ratio_applicable"]            # no machine info: nothing says otherwise
    report["machine"] = {"native_bf16": False}
    assert not bench.summarise(report)["bf16_ratio_applicable"]
    text = bench.format_table({**report, "summary": bench.summarise(report),
                               "machine": {"cpu_count": 2, "tensorflow": "x", "date": "d",
                                           "cpu_flags": ["avx2"], "native_bf16": False,
                                           "native_bf16_reason": "none"},
                               "peak_rss_mb": 1.0, "seconds": 1.0})
    assert "not applicable" in text and "CPU flags: avx2; native bf16: no" in text
    assert "TensorFlow oneDNN ops: off" in text
    assert "depth 250.0 ms (0.20 of the fp32 ceiling)" in text


def test_time_in_turn_calls_each_runner_and_the_conv_once_per_round():
    calls = []
    runners = [lambda: calls.append("a"), lambda: calls.append("b")]
    conv = (lambda: calls.append("conv"), 2.0)          # 2 GFLOP a call
    times, conv_gflops = bench.time_in_turn(runners, repeats=3, warmup=1, conv=conv)
    assert calls[3:] == ["a", "b", "conv"] * 3           # after one warm-up call of each
    assert [len(t) for t in times] == [3, 3] and len(conv_gflops) == 3
    assert all(g > 0 for g in conv_gflops)
    times, conv_gflops = bench.time_in_turn(runners, repeats=2, warmup=0)
    assert [len(t) for t in times] == [2, 2] and conv_gflops == []


def test_summary_pairs_each_round_with_the_ceiling_conv_of_that_round():
    # Round 2 ran on a machine twice as slow: the step and the conv alike.
    rows = [{"size": "s", "arch": "combined", "precision": "float32", "step_s": 1.5,
             "step_s_rounds": [1.0, 2.0, 1.0], "samples_per_s": 4.0, "step_gflops": 10.0}]
    report = {"ceiling": {"ceiling_gflops_fp32": 90.0, "ceiling_gflops_bf16": 1.0},
              "train": rows, "ceiling_conv_in_turn": {"train_s": [100.0, 50.0, 100.0],
                                                      "inference": [80.0, 80.0]},
              "infer_ms": {"float32": {"depth_ms": 100.0, "depth_ms_rounds": [100.0, 200.0],
                                       "motion_ms": 1.0, "depth_gflops": 4.0,
                                       "height": 8, "width": 16}}}
    s = bench.summarise(report)
    # The best the conv ran in the whole run beats the start's 90.
    assert s["ceiling_gflops_fp32"] == 100.0 and s["ceiling_gflops_fp32_at_start"] == 90.0
    assert s["achieved_fraction_fp32"]["combined/float32/s"] == pytest.approx(0.1 / 1.5)
    assert s["paired_fraction_fp32"]["combined/float32/s"] == pytest.approx(0.1)
    assert s["ceiling_conv_in_turn"]["train_s"] == {"median_gflops": 100.0, "best_gflops": 100.0,
                                                    "worst_gflops": 50.0, "rounds": 3}
    assert s["infer_paired_fraction_fp32"] == pytest.approx(0.375)  # 40 and 20 of 80: median 30
    # Rows timed alone (no rounds, or no conv in turn) get no paired figure.
    del rows[0]["step_s_rounds"]
    assert bench.summarise(report)["paired_fraction_fp32"] == {}
    text = bench.format_table({**report, "summary": bench.summarise(report),
                               "machine": {"cpu_count": 2, "tensorflow": "x", "date": "d"},
                               "peak_rss_mb": 1.0, "seconds": 1.0})
    assert "ceiling: fp32 100 GFLOP/s (90 at the start)" in text
    assert ("ceiling conv timed in turn with train s: median 100 GFLOP/s, 50-100 over 3 rounds"
            in text)
    assert "(0.40 of the fp32 ceiling, paired 0.38)" in text


@pytest.mark.slow
def test_tiny_run_writes_the_documented_keys(tmp_path):
    # The whole bench at toy sizes (about two minutes here: eleven traced train steps).
    out = tmp_path / "bench.json"
    assert bench_cli.main(["--tiny", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    s = report["summary"]
    for key in ("ceiling_gflops_fp32", "train_step_s", "achieved_fraction_fp32",
                "combined_over_separate_speed", "bf16_over_fp32_speed",
                "pipeline_over_train_demand", "infer_ms", "paired_fraction_fp32",
                "ceiling_conv_in_turn", "infer_paired_fraction_fp32"):
        assert key in s, key
    # Every variant was timed in turn with the ceiling's convolution.
    assert set(s["paired_fraction_fp32"]) == set(s["train_step_s"])
    assert set(s["ceiling_conv_in_turn"]) == {"train_tiny", "inference"}
    assert set(s["train_step_s"]) == {f"{a}/{p}/tiny" for a in ARCHS for p in bench.PRECISIONS}
    assert set(report["infer_ms"]) == set(bench.PRECISIONS)
    assert report["infer_ms"]["float32"]["depth_ms"] > 0
    assert 0 < s["infer_fraction_fp32"] == pytest.approx(
        report["infer_ms"]["float32"]["depth_gflops"] * 1e3
        / report["infer_ms"]["float32"]["depth_ms"] / s["ceiling_gflops_fp32"])
    assert report["pipeline"]["tiny"]["cached"]["samples_per_s"] > 0
    b = report["breakdown"]["tiny"]
    assert b["forward_s"] > 0 and b["forward_loss_grad_s"] > b["forward_s"]
    assert report["peak_rss_mb"] > 100


def test_size_selection():
    assert list(bench.size_configs(quick=True, tiny=False)) == ["cpu"]
    assert list(bench.size_configs(quick=False, tiny=False)) == ["paper", "cpu"]
    paper = bench.size_configs(quick=False, tiny=False, names=("paper",))["paper"]
    assert (paper.data.height, paper.data.width) == (256, 512)
    with pytest.raises(ValueError, match="unknown size"):
        bench.size_configs(quick=False, tiny=False, names=("gpu",))
    assert len(train_variants(quick=True)) == 3 and len(train_variants(False)) == 4


def test_precision_selection():
    assert train_variants(False, ("float32",)) == [(a, "float32") for a in ARCHS]
    assert train_variants(True, ("mixed_bfloat16",)) == [("combined", "mixed_bfloat16")]
    with pytest.raises(ValueError, match="unknown precision"):
        train_variants(False, ("float16",))
    with pytest.raises(ValueError, match="unknown precision"):
        train_variants(False, ())
    assert bench_cli.parse_args(["--precisions", "float32"]).precisions == "float32"


def test_ab_runs_builds_every_variant_once_and_times_them_alternately(tmp_path):
    order, built = [], []

    def builder(name, loss):
        def build():
            built.append(name)
            return (lambda: order.append(name)), loss
        return build

    path = tmp_path / "ab.json"
    report = bench.run_ab({"a": builder("a", 1.5), "b": builder("b", 2.5)}, repeats=3,
                          json_path=str(path), ceiling={"ceiling_gflops_fp32": 1.0},
                          extra={"variants": ["a", "b"]})
    assert built == ["a", "b"]
    assert order == ["a", "a", "b", "b"] + ["a", "b"] * 3      # two warm-ups each, then turns
    assert report["first_loss"] == {"a": 1.5, "b": 2.5}
    assert set(report["step_ms"]) == set(report["step_ms_min"]) == {"a", "b"}
    assert report["variants"] == ["a", "b"] and report["repeats"] == 3
    assert json.loads(path.read_text()) == report


def test_train_step_call_prepares_the_model_then_traces_one_step():
    seen = []
    call, first = bench.ab.train_step_call(tiny_cfg("train.jit_compile=false"),
                                           prepare=lambda model: seen.append(model.name))
    assert len(seen) == 1
    second = call()
    assert isinstance(first, float) and isinstance(second, float)
    assert second != first          # the first step updated the weights


def test_profiled_op_times_sees_the_ops_of_a_traced_function(tmp_path):
    import tensorflow as tf
    from st_monodepth.bench.profile import op_times, profiled_op_times
    a = tf.random.stateless_normal([64, 64], seed=[1, 2])
    fn = tf.function(lambda: tf.matmul(a, a) + 1.0)
    fn()
    times = profiled_op_times(lambda: fn().numpy(), 2)
    matmuls = [t for (op_type, _), t in times.items() if "MatMul" in op_type]
    assert matmuls and all(t > 0 for t in matmuls), dict(times)
    with pytest.raises(FileNotFoundError, match=str(tmp_path)):
        op_times(str(tmp_path))


def test_xla_thunk_times_see_the_thunks_of_a_compiled_function():
    """With XLA's trace events on (a fresh interpreter: XLA reads its flags once), the
    thunks of a compiled function are timed by their HLO names (its fusions among them),
    and nothing else is (no TensorFlow or runtime event names, which hold capitals, spaces
    or colons)."""
    script = (
        "import os\n"
        "os.environ['XLA_FLAGS'] = '--xla_cpu_enable_xprof_traceme=true'\n"
        "import tensorflow as tf\n"
        "from st_monodepth.bench.profile import profiled_op_times, xla_thunk_times\n"
        "a = tf.random.stateless_normal([256, 256], seed=[1, 2])\n"
        "fn = tf.function(lambda: tf.nn.relu(tf.matmul(a, a)) + 1.0, jit_compile=True)\n"
        "fn()\n"
        "times = profiled_op_times(lambda: fn().numpy(), 2, reader=xla_thunk_times)\n"
        "assert times and all(t > 0 for t in times.values()), dict(times)\n"
        "assert any('fusion' in n for n in times), dict(times)\n"
        "assert all(n == n.lower() and ' ' not in n and ':' not in n for n in times)\n"
        "print('ok', sorted(times))\n")
    env = {**os.environ, "TF_CPP_MIN_LOG_LEVEL": "3"}
    env.pop("XLA_FLAGS", None)
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True,
                         timeout=180)
    assert out.returncode == 0 and out.stdout.startswith("ok"), out.stderr[-2000:]
