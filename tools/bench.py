#!/usr/bin/env python3
"""Speed and memory of training and inference, measured against this machine's own ceiling.

    python tools/bench.py --json results/bench.json [--quick] [--trace DIR]

Everything is measured in one process and one run, so the ratios (achieved fraction of the
ceiling, combined/separate, bf16/fp32, pipeline/demand) compare like with like even on a
noisy shared machine; the absolute seconds are only indicative.

Sections (and JSON keys):

* ``ceiling``: best-of-repeats GFLOP/s of a large matmul and a large 3x3 convolution in
  float32 (``ceiling_gflops_fp32`` = the larger) and bfloat16 (``ceiling_gflops_bf16``).
* ``train``: the full training step (paper loss over both time steps and both cameras, Adam
  update) on random images, for each size (``paper`` 256x512 with the paper preset's model,
  ``cpu`` the cpu preset's model and resolution), arch (combined, separate) and precision
  (float32, mixed_bfloat16): seconds per step (median), samples/s, the step's FLOPs as
  tf.profiler counts them on the traced forward+backward graph (Adam's few FLOPs per
  parameter are not included) and the achieved fraction of the fp32 ceiling.
  ``train_step_s`` is the same as a flat ``{arch}/{precision}/{size}`` map.
* ``infer_ms``: one 256x512 uint8 frame through the exported SavedModel's ``depth`` signature
  and one pair through ``motion`` (untrained weights: speed does not depend on them), per
  precision, median of repeats.
* ``pipeline``: the training input pipeline's samples/s from full-size (1242x375) PNGs and
  from the resized uint8 cache, per size, and ``pipeline_over_train_demand``: that over the
  samples/s the fastest measured train step of the size consumes. Measured while nothing
  else runs; during training the pipeline shares the cores with the step.
* ``breakdown``: where the combined fp32 step's time goes, per size (forward, loss,
  backward, update).
* ``peak_rss_mb``: peak resident memory of this process (and after each section).

``--quick`` times the cpu size only, three of the four (arch, precision) variants, fp32
inference and no breakdown; ``--tiny`` uses
toy sizes for the test suite (its figures mean nothing). ``--trace DIR`` writes a TF
profiler trace of a few fp32 combined steps of the largest size (open with TensorBoard's
profile plugin) to see where the time goes.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import statistics
import sys
import tempfile
import time
from pathlib import Path

from _cli import run_main

ARCHS = ("combined", "separate")
PRECISIONS = ("float32", "mixed_bfloat16")


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # Linux: KiB


def _timed(fn, repeats: int, warmup: int = 1) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t0)
    return out


# --------------------------------------------------------------------------------------------
# Ceiling
# --------------------------------------------------------------------------------------------
def measure_ceiling(matmul_n: int = 4096, conv_hw: tuple[int, int] = (128, 256),
                    conv_channels: int = 128, repeats: int = 5) -> dict:
    """GFLOP/s of ``[n,n] x [n,n]`` and of a batch-4 3x3 conv (``C -> C`` channels, same
    padding) in float32 and bfloat16; the best repeat counts (the ceiling, not the mean)."""
    import tensorflow as tf
    out = {}
    h, w = conv_hw
    c = conv_channels
    for dtype, tag in ((tf.float32, "fp32"), (tf.bfloat16, "bf16")):
        a = tf.random.normal([matmul_n, matmul_n], dtype=tf.float32)
        a = tf.cast(a, dtype)
        mm = tf.function(lambda x: tf.reduce_sum(tf.cast(tf.matmul(x, x), tf.float32)))
        t = min(_timed(lambda: mm(a).numpy(), repeats))
        out[f"matmul_gflops_{tag}"] = 2 * matmul_n ** 3 / t / 1e9
        x = tf.cast(tf.random.normal([4, h, w, c]), dtype)
        k = tf.cast(tf.random.normal([3, 3, c, c]) * 0.05, dtype)
        conv = tf.function(lambda x, k: tf.reduce_sum(tf.cast(
            tf.nn.conv2d(x, k, 1, "SAME"), tf.float32)))
        t = min(_timed(lambda: conv(x, k).numpy(), repeats))
        out[f"conv_gflops_{tag}"] = 2 * 4 * h * w * c * c * 9 / t / 1e9
    out["ceiling_gflops_fp32"] = max(out["matmul_gflops_fp32"], out["conv_gflops_fp32"])
    out["ceiling_gflops_bf16"] = max(out["matmul_gflops_bf16"], out["conv_gflops_bf16"])
    return out


# --------------------------------------------------------------------------------------------
# Training step
# --------------------------------------------------------------------------------------------
def random_batch(cfg, seed: int = 0) -> dict:
    """A batch in the pipeline's format (design.md) of random images: timing only."""
    import numpy as np
    import tensorflow as tf
    rng = np.random.default_rng(seed)
    b, f = cfg.train.batch_size, 1 + len(cfg.data.src_offsets)
    h, w = cfg.data.height, cfg.data.width
    img = lambda: tf.constant(rng.uniform(0, 1, (b, f, h, w, 3)).astype(np.float32))
    return {"left": img(), "right": img(),
            "intrinsics_gt": tf.constant(np.tile([[0.58 * w, 1.92 * h, 0.5 * w, 0.5 * h]],
                                                 (b, 1)).astype(np.float32)),
            "baseline_m": tf.constant(np.full([b], 0.54, np.float32))}


def count_graph_flops(concrete_fn) -> int:
    """Total FLOPs tf.profiler registers for the ops of a traced function's graph (nested
    function bodies included)."""
    import tensorflow as tf
    opts = tf.compat.v1.profiler.ProfileOptionBuilder.float_operation()
    opts["output"] = "none"
    logger = tf.get_logger()
    level = logger.level
    logger.setLevel("ERROR")     # the v1 profiler's deprecation warnings are noise here
    try:
        total = 0
        graphs = [concrete_fn.graph]
        graphs += [f.graph for f in getattr(concrete_fn.graph, "_functions", {}).values()
                   if hasattr(f, "graph")]
        for g in graphs:
            total += int(tf.compat.v1.profiler.profile(graph=g, cmd="op",
                                                       options=opts).total_float_ops)
    finally:
        logger.setLevel(level)
    return total


@contextlib.contextmanager
def _model_precision(cfg):
    """Keras' global dtype policy set to ``cfg.train.precision`` while models are built and
    traced, float32 again afterwards (the next measurement starts from the default)."""
    from st_monodepth.training import set_precision
    set_precision(cfg.train.precision)
    try:
        yield
    finally:
        set_precision("float32")


def _train_setup(cfg):
    """A freshly seeded model of ``cfg``, its train step and a random batch."""
    import keras
    import tensorflow as tf
    from st_monodepth.model import build_model
    from st_monodepth.training import TrainStep, make_optimizers
    keras.utils.set_random_seed(0)
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=0)
    step = TrainStep(model, make_optimizers(model, cfg.train), cfg, tf.distribute.get_strategy())
    return model, step, random_batch(cfg)


def bench_train_step(cfg, steps: int, warmup: int = 2, count_flops: bool = True,
                     trace_dir: str | None = None) -> dict:
    """Seconds per full training step of ``cfg`` (its arch, precision, size and batch)."""
    import tensorflow as tf
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
        t0 = time.perf_counter()
        terms, _, finite = step(batch, 1.0)
        first_s = time.perf_counter() - t0
        times = _timed(lambda: float(step(batch, 1.0)[0]["loss"].numpy()), steps, warmup)
        if trace_dir:
            tf.profiler.experimental.start(trace_dir)
            for _ in range(3):
                float(step(batch, 1.0)[0]["loss"].numpy())
            tf.profiler.experimental.stop()
        result = {"arch": cfg.model.arch, "precision": cfg.train.precision,
                  "height": cfg.data.height, "width": cfg.data.width,
                  "batch": cfg.train.batch_size, "steps_timed": steps,
                  "step_s": statistics.median(times), "step_s_min": min(times),
                  "first_step_s": first_s, "finite": bool(finite.numpy()),
                  "loss": float(terms["loss"].numpy()),
                  "parameters": int(sum(int(tf.size(v)) for v in model.trainable_variables))}
        result["samples_per_s"] = cfg.train.batch_size / result["step_s"]
        if count_flops:
            result["step_gflops"] = count_graph_flops(step.concrete_function(batch)) / 1e9
        return result


def bench_step_breakdown(cfg, repeats: int) -> dict:
    """Where a training step's time goes: median seconds of the forward pass alone, forward
    plus the paper loss, forward + loss + gradients, and the whole step (the difference is
    the all-reduce bookkeeping and the Adam update)."""
    import tensorflow as tf
    from st_monodepth import losses
    with _model_precision(cfg):
        model, step, batch = _train_setup(cfg)
        offsets = cfg.data.src_offsets
        forward = tf.function(lambda b: model(b["left"], training=True, src_offsets=offsets)
                              ["intrinsics"], jit_compile=False)

        @tf.function(jit_compile=False)
        def forward_loss(b):
            return losses.total_loss(b, model(b["left"], training=True, src_offsets=offsets),
                                     cfg.loss, 1.0)[0]

        @tf.function(jit_compile=False)
        def gradients(b):
            with tf.GradientTape() as tape:
                loss = losses.total_loss(b, model(b["left"], training=True, src_offsets=offsets),
                                         cfg.loss, 1.0)[0]
            return tape.gradient(loss, model.trainable_variables)[0]

        med = lambda fn: statistics.median(_timed(lambda: fn(batch).numpy(), repeats, warmup=1))
        out = {"forward_s": med(forward), "forward_loss_s": med(forward_loss),
               "forward_loss_grad_s": med(gradients),
               "step_s": statistics.median(_timed(
                   lambda: float(step(batch, 1.0)[0]["loss"].numpy()), repeats, warmup=1))}
        out["loss_s"] = out["forward_loss_s"] - out["forward_s"]
        out["backward_s"] = out["forward_loss_grad_s"] - out["forward_loss_s"]
        out["update_s"] = out["step_s"] - out["forward_loss_grad_s"]
        return out


# --------------------------------------------------------------------------------------------
# Inference through the SavedModel
# --------------------------------------------------------------------------------------------
def bench_inference(cfg, out_dir: Path, repeats: int) -> dict:
    """Median ms of ``depth_uint8`` on one frame and ``motion_uint8`` on one pair of the
    training size, through an exported SavedModel loaded with plain ``tf.saved_model.load``."""
    import numpy as np
    import tensorflow as tf
    from st_monodepth.export import export_saved_model
    from st_monodepth.model import build_model
    h, w = cfg.data.height, cfg.data.width
    with _model_precision(cfg):
        model = build_model(cfg.model, h, w, seed=0)
        export_saved_model(model, out_dir, 0.54, [0.58 * w, 1.92 * h, 0.5 * w, 0.5 * h], h, w)
    loaded = tf.saved_model.load(str(out_dir))
    rng = np.random.default_rng(0)
    frame = tf.constant(rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8))
    frame2 = tf.constant(rng.integers(0, 256, (1, h, w, 3), dtype=np.uint8))
    depth = loaded.signatures["depth_uint8"]
    motion = loaded.signatures["motion_uint8"]
    t_depth = _timed(lambda: depth(image=frame)["depth"].numpy(), repeats, warmup=2)
    t_motion = _timed(lambda: motion(image_t=frame, image_t_prime=frame2)["intrinsics"].numpy(),
                      repeats, warmup=2)
    return {"depth_ms": 1e3 * statistics.median(t_depth),
            "motion_ms": 1e3 * statistics.median(t_motion),
            "height": h, "width": w, "repeats": repeats}


# --------------------------------------------------------------------------------------------
# Input pipeline
# --------------------------------------------------------------------------------------------
def bench_pipeline(data_cfg, batch: int, root: Path, split: Path, batches: int) -> dict:
    """Samples/s of the training pipeline (shuffle, augmentation) from PNGs and from the
    resized uint8 cache (built first, timed separately)."""
    import dataclasses
    from bench_data import _measure
    from st_monodepth.data.kitti import RawDataset
    from st_monodepth.data.pipeline import make_dataset, make_preprocessed_cache
    dataset = RawDataset(root, split, tuple(data_cfg.src_offsets))
    cfg = dataclasses.replace(data_cfg, cache="")
    out = {"png": _measure(make_dataset(dataset, cfg, batch), batches, 2, batch)}
    cache = root / "cache"
    t0 = time.perf_counter()
    make_preprocessed_cache(dataset, cfg, cache)
    out["cache_build_s"] = time.perf_counter() - t0
    cfg = dataclasses.replace(cfg, cache=str(cache))
    out["cached"] = _measure(make_dataset(dataset, cfg, batch), batches, 2, batch)
    return out


# --------------------------------------------------------------------------------------------
# The run
# --------------------------------------------------------------------------------------------
SIZES = ("paper", "cpu")


def size_configs(quick: bool, tiny: bool, names: tuple[str, ...] | None = None) -> dict:
    """``{size name: Config}`` with the preset's model and resolution: ``names`` (default
    both, or only ``cpu`` with ``quick``), or one toy size with ``tiny``."""
    from st_monodepth.config import Config
    if tiny:
        cfg = Config.load("cpu").override(["data.height=32", "data.width=64", "model.num_blocks=5",
                                           "train.batch_size=2", "loss.num_scales=2"])
        return {"tiny": cfg}
    names = names or (("cpu",) if quick else SIZES)
    unknown = set(names) - set(SIZES)
    if unknown:
        raise ValueError(f"unknown size(s) {sorted(unknown)}; sizes are {list(SIZES)}")
    return {n: Config.load(n) for n in SIZES if n in names}


def train_variants(quick: bool) -> list[tuple[str, str]]:
    """(arch, precision) pairs timed: all four, or with ``quick`` the three that give both
    ratios (tracing each train step costs ~30 s here, which is most of the quick budget)."""
    if quick:
        return [("combined", "float32"), ("separate", "float32"), ("combined", "mixed_bfloat16")]
    return [(a, p) for a in ARCHS for p in PRECISIONS]


def summarise(report: dict) -> dict:
    """The headline ratios from the measured sections (keys documented in the module)."""
    ceiling = report["ceiling"]["ceiling_gflops_fp32"]
    train = report["train"]
    step_s = {f"{r['arch']}/{r['precision']}/{r['size']}": r["step_s"] for r in train}
    find = lambda arch, prec, size: next((r for r in train if (r["arch"], r["precision"], r["size"])
                                          == (arch, prec, size)), None)
    out = {"ceiling_gflops_fp32": ceiling,
           "ceiling_gflops_bf16": report["ceiling"]["ceiling_gflops_bf16"],
           "train_step_s": step_s, "achieved_fraction_fp32": {},
           "combined_over_separate_speed": {}, "bf16_over_fp32_speed": {},
           "pipeline_over_train_demand": {}, "infer_ms": report.get("infer_ms", {})}
    for r in train:
        if "step_gflops" in r:
            r["achieved_gflops"] = r["step_gflops"] / r["step_s"]
            r["achieved_fraction_fp32"] = r["achieved_gflops"] / ceiling
            out["achieved_fraction_fp32"][f"{r['arch']}/{r['precision']}/{r['size']}"] = \
                r["achieved_fraction_fp32"]
    for size in {r["size"] for r in train}:
        for prec in PRECISIONS:
            c, s = find("combined", prec, size), find("separate", prec, size)
            if c and s:
                out["combined_over_separate_speed"][f"{prec}/{size}"] = s["step_s"] / c["step_s"]
        for arch in ARCHS:
            f32, bf16 = find(arch, "float32", size), find(arch, "mixed_bfloat16", size)
            if f32 and bf16:
                out["bf16_over_fp32_speed"][f"{arch}/{size}"] = f32["step_s"] / bf16["step_s"]
        pipe = report.get("pipeline", {}).get(size)
        if pipe:
            demand = max(r["samples_per_s"] for r in train if r["size"] == size)
            out["pipeline_over_train_demand"][size] = {
                k: pipe[k]["samples_per_s"] / demand for k in ("png", "cached")}
            out["pipeline_over_train_demand"][size]["train_demand_samples_per_s"] = demand
    # Without native bfloat16 the ratio measures TensorFlow's emulation, not the hardware:
    # recorded, but no target applies to it.
    out["bf16_ratio_applicable"] = bool(report.get("machine", {}).get("native_bf16", True))
    return out


def machine_info() -> dict:
    import tensorflow as tf
    from st_monodepth.runtime import REPORTED_CPU_FLAGS, cpu_flags, cpu_model, native_bf16
    flags = cpu_flags()
    bf16, reason = native_bf16(flags)
    info = {"cpu_count": os.cpu_count(), "python": platform.python_version(),
            "tensorflow": tf.__version__, "platform": platform.platform(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "cpu_flags": [f for f in REPORTED_CPU_FLAGS if f in flags],
            "native_bf16": bf16, "native_bf16_reason": reason, "cpu": cpu_model()}
    return info


def run(quick: bool = False, tiny: bool = False, trace_dir: str | None = None,
        sizes: tuple[str, ...] | None = None,
        log=lambda s: print(s, file=sys.stderr, flush=True)) -> dict:
    import dataclasses
    from bench_data import write_fake_root
    t_start = time.perf_counter()
    report: dict = {"quick": quick, "tiny": tiny, "machine": machine_info(), "rss_mb": {}}
    small = quick or tiny
    log("ceiling ...")
    report["ceiling"] = measure_ceiling(matmul_n=512 if tiny else 2048 if quick else 4096,
                                        conv_hw=(32, 64) if tiny else (128, 256),
                                        conv_channels=32 if tiny else 128,
                                        repeats=2 if tiny else 5)
    report["rss_mb"]["after_ceiling"] = peak_rss_mb()
    report["train"] = []
    sizes = size_configs(quick, tiny, sizes)
    largest = next(iter(sizes))
    for size, base in sizes.items():
        steps = 2 if tiny else (4 if size == "paper" else 5 if quick else 20)
        for arch, prec in train_variants(quick):
            cfg = base.override([f"model.arch={arch}", f"train.precision={prec}"])
            log(f"train step {size} {cfg.data.width}x{cfg.data.height} {arch} {prec} ...")
            trace = (trace_dir if trace_dir and size == largest and arch == "combined"
                     and prec == "float32" else None)
            r = bench_train_step(cfg, steps=steps, warmup=1 if small else 2,
                                 count_flops=(prec == "float32"), trace_dir=trace)
            r["size"] = size
            report["train"].append(r)
            log(f"  {r['step_s']:.3f} s/step, {r['samples_per_s']:.2f} samples/s")
        if not quick:
            log(f"step breakdown {size} combined float32 ...")
            report.setdefault("breakdown", {})[size] = bench_step_breakdown(
                base.override(["model.arch=combined", "train.precision=float32"]),
                repeats=2 if tiny else (3 if size == "paper" else 10))
        report["rss_mb"][f"after_train_{size}"] = peak_rss_mb()
    # FLOPs do not depend on precision: bf16 rows get the fp32 count of the same graph.
    for r in report["train"]:
        if "step_gflops" not in r:
            twin = next(t for t in report["train"] if t["size"] == r["size"]
                        and t["arch"] == r["arch"] and "step_gflops" in t)
            r["step_gflops"] = twin["step_gflops"]
    with tempfile.TemporaryDirectory(prefix="st_bench_") as tmp:
        tmp = Path(tmp)
        infer_cfg = next(iter(size_configs(False, tiny).values()))   # paper: 256x512
        report["infer_ms"] = {}
        for prec in PRECISIONS[:1] if quick else PRECISIONS:
            log(f"inference {infer_cfg.data.width}x{infer_cfg.data.height} {prec} ...")
            cfg = infer_cfg.override([f"train.precision={prec}"])
            report["infer_ms"][prec] = bench_inference(cfg, tmp / f"model_{prec}",
                                                       repeats=5 if small else 20)
        report["rss_mb"]["after_inference"] = peak_rss_mb()
        log("input pipeline ...")
        split = write_fake_root(tmp / "raw", frames=12 if small else 40,
                                width=248 if tiny else 1242, height=75 if tiny else 375)
        report["pipeline"] = {}
        for size, base in sizes.items():
            report["pipeline"][size] = bench_pipeline(
                dataclasses.replace(base.data, cache=""), base.train.batch_size, tmp / "raw",
                split, batches=4 if small else 20)
    report["rss_mb"]["after_pipeline"] = peak_rss_mb()
    report["summary"] = summarise(report)
    report["peak_rss_mb"] = peak_rss_mb()
    report["seconds"] = time.perf_counter() - t_start
    return report


def format_table(report: dict) -> str:
    s = report["summary"]
    m = report["machine"]
    lines = [f"machine: {m.get('cpu', '?')}, {m['cpu_count']} cores, TF {m['tensorflow']}, "
             f"{m['date']}",
             f"CPU flags: {' '.join(m.get('cpu_flags', [])) or '-'}; native bf16: "
             f"{'yes' if m.get('native_bf16') else 'no'} ({m.get('native_bf16_reason', '?')})",
             f"ceiling: fp32 {s['ceiling_gflops_fp32']:.0f} GFLOP/s, "
             f"bf16 {s['ceiling_gflops_bf16']:.0f} GFLOP/s", "",
             f"{'size':>6} {'arch':>9} {'precision':>15} {'s/step':>8} {'samples/s':>9} "
             f"{'GFLOP/step':>10} {'of fp32 ceiling':>15}"]
    for r in report["train"]:
        lines.append(f"{r['size']:>6} {r['arch']:>9} {r['precision']:>15} {r['step_s']:8.3f} "
                     f"{r['samples_per_s']:9.2f} {r['step_gflops']:10.1f} "
                     f"{r['achieved_fraction_fp32']:15.2f}")
    lines.append("")
    for k, v in s["combined_over_separate_speed"].items():
        lines.append(f"combined / separate speed ({k}): {v:.2f}x")
    applicable = s.get("bf16_ratio_applicable", True)
    for k, v in s["bf16_over_fp32_speed"].items():
        lines.append(f"bf16 / fp32 speed ({k}): {v:.2f}x"
                     + ("" if applicable else " (not applicable: no native bf16 on this machine)"))
    for k, v in s["pipeline_over_train_demand"].items():
        lines.append(f"pipeline / train demand ({k}): PNG {v['png']:.1f}x, cached "
                     f"{v['cached']:.1f}x (demand {v['train_demand_samples_per_s']:.1f} samples/s)")
    for size, b in report.get("breakdown", {}).items():
        lines.append(f"step breakdown ({size}, combined fp32): forward {b['forward_s']:.3f} s, "
                     f"loss {b['loss_s']:.3f} s, backward {b['backward_s']:.3f} s, "
                     f"update {b['update_s']:.3f} s")
    for prec, m in report["infer_ms"].items():
        lines.append(f"inference {m['width']}x{m['height']} {prec}: depth {m['depth_ms']:.1f} ms, "
                     f"motion {m['motion_ms']:.1f} ms")
    lines.append(f"peak RSS {report['peak_rss_mb']:.0f} MB; bench took {report['seconds']:.0f} s")
    return "\n".join(lines)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", metavar="FILE", help="write the full report as JSON here")
    p.add_argument("--quick", action="store_true", help="cpu size only, fewer variants and repeats")
    p.add_argument("--tiny", action="store_true", help="toy sizes for the test suite")
    p.add_argument("--trace", metavar="DIR", help="write a TF profiler trace of a few steps")
    p.add_argument("--sizes", help=f"comma-separated subset of {','.join(SIZES)} to time "
                                   "(default: both; cpu with --quick)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    sizes = tuple(x.strip() for x in args.sizes.split(",") if x.strip()) if args.sizes else None
    report = run(quick=args.quick, tiny=args.tiny, trace_dir=args.trace, sizes=sizes)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    print(format_table(report))
    return 0


if __name__ == "__main__":
    run_main(main)
