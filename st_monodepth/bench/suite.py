"""The whole bench (``st-bench``): the ceiling, training steps, SavedModel inference and the
input pipeline measured in one process and one run, and the headline ratios.

Everything runs in one process, so the ratios (achieved fraction of the ceiling,
combined/separate, bf16/fp32, pipeline/demand) compare like with like even on a noisy shared
machine; the absolute seconds are only indicative. The variants of one section (the train
steps of a size, the inference exports) are built first and then timed in turn, one call of
each per round, together with the ceiling's convolution (``steps.ceiling_conv``): a burst of
load from elsewhere then slows all of them alike. The report's sections (and JSON keys):

* ``ceiling``: best-of-repeats GFLOP/s of a large matmul and a large 3x3 convolution in
  float32 and bfloat16, at the start. The summary's ``ceiling_gflops_fp32`` is the best
  float32 figure of the whole run (that start, or the convolution timed in turn, whichever
  was faster; ``ceiling_gflops_fp32_at_start`` is the start's), ``ceiling_gflops_bf16`` the
  start's bf16 one.
* ``ceiling_conv_in_turn``: per section (``train_<size>``, ``inference``), the convolution's
  GFLOP/s in each round; the summary gives their median, best and worst.
* ``train``: the full training step (paper loss over both time steps and both cameras, Adam
  update) on random images, for each size (``paper`` 256x512 with the paper preset's model,
  ``cpu`` the cpu preset's model and resolution), arch (:data:`config.ARCHS`) and precision
  (:data:`PRECISIONS`): seconds per step (median, and every round's), samples/s, the step's
  FLOPs as tf.profiler counts them on the traced forward+backward graph (Adam's few FLOPs per
  parameter are not included) and the achieved fraction of the fp32 ceiling.
  ``train_step_s`` is the same as a flat ``{arch}/{precision}/{size}`` map;
  ``paired_fraction_fp32`` the median over rounds of the step's GFLOP/s over the ceiling
  convolution's in the same round.
* ``infer_ms``: one 256x512 uint8 frame through the exported SavedModel's ``depth`` signature
  and one pair through ``motion`` (untrained weights: speed does not depend on them), per
  precision, median of repeats; ``infer_fraction_fp32``: the depth network's forward FLOPs
  per frame over the float32 depth time, as a fraction of the fp32 ceiling, and
  ``infer_paired_fraction_fp32`` the same paired round by round.
* ``pipeline``: the training input pipeline's samples/s from full-size (1242x375) PNGs and
  from the resized uint8 cache, per size, and ``pipeline_over_train_demand``: that over the
  samples/s the fastest measured train step of the size consumes. Measured while nothing
  else runs; during training the pipeline shares the cores with the step.
* ``breakdown``: where the combined fp32 step's time goes, per size (forward, loss,
  backward, update).
* ``peak_rss_mb``: peak resident memory of this process (and after each section).
"""
from __future__ import annotations

import copy
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

from ..config import ARCHS, PRECISIONS as CONFIG_PRECISIONS
from .pipeline import pipeline_throughput, write_fake_root
from .steps import (bench_inference, bench_step_breakdown, bench_train_steps, ceiling_conv,
                    measure_ceiling)
from .timing import peak_rss_mb

# The precisions timed: every concrete one ("auto" only picks one of them).
PRECISIONS = tuple(p for p in CONFIG_PRECISIONS if p != "auto")


SIZES = ("paper", "cpu")


def size_configs(quick: bool, tiny: bool, names: tuple[str, ...] | None = None) -> dict:
    """``{size name: Config}`` with the preset's model and resolution: ``names`` (default
    both, or only ``cpu`` with ``quick``), or one toy size with ``tiny``."""
    from ..config import Config
    if tiny:
        cfg = Config.load("cpu").override(["data.height=32", "data.width=64", "model.num_blocks=5",
                                           "train.batch_size=2", "loss.num_scales=2"])
        return {"tiny": cfg}
    names = names or (("cpu",) if quick else SIZES)
    unknown = set(names) - set(SIZES)
    if unknown:
        raise ValueError(f"unknown size(s) {sorted(unknown)}; sizes are {list(SIZES)}")
    return {n: Config.load(n) for n in SIZES if n in names}


def _variant(cfg, *assignments):
    """A copy of ``cfg`` with ``assignments``: ``Config.override`` changes a config in place."""
    return copy.deepcopy(cfg).override(list(assignments))


def train_variants(quick: bool, precisions: tuple[str, ...] = PRECISIONS) -> list[tuple[str, str]]:
    """(arch, precision) pairs timed: all four, or with ``quick`` the three that give both
    ratios (tracing each train step costs ~30 s here, which is most of the quick budget);
    only those in ``precisions``."""
    unknown = set(precisions) - set(PRECISIONS)
    if unknown or not precisions:
        raise ValueError(f"unknown precision(s) {sorted(unknown)}; precisions are "
                         f"{list(PRECISIONS)}")
    if quick:
        pairs = [("combined", "float32"), ("separate", "float32"), ("combined", "mixed_bfloat16")]
    else:
        pairs = [(a, p) for a in ARCHS for p in PRECISIONS]
    return [(a, p) for a, p in pairs if p in precisions]


def _spread(gflops: list[float]) -> dict:
    return {"median_gflops": statistics.median(gflops), "best_gflops": max(gflops),
            "worst_gflops": min(gflops), "rounds": len(gflops)}


def _paired(gflop: float, seconds: list[float] | None, conv_gflops: list[float] | None):
    """Median over rounds of a workload's GFLOP/s over the ceiling convolution's in the same
    round (None unless both were timed in turn)."""
    if not seconds or not conv_gflops or len(seconds) != len(conv_gflops):
        return None
    return statistics.median(gflop / t / g for t, g in zip(seconds, conv_gflops))


def summarise(report: dict) -> dict:
    """The headline ratios from the measured sections (keys documented in the module)."""
    in_turn = report.get("ceiling_conv_in_turn", {})
    # The best the ceiling's convolution ran at any time in the run, if it beat the start.
    ceiling = max([report["ceiling"]["ceiling_gflops_fp32"]]
                  + [g for rounds in in_turn.values() for g in rounds])
    train = report["train"]
    step_s = {f"{r['arch']}/{r['precision']}/{r['size']}": r["step_s"] for r in train}
    find = lambda arch, prec, size: next((r for r in train if (r["arch"], r["precision"], r["size"])
                                          == (arch, prec, size)), None)
    out = {"ceiling_gflops_fp32": ceiling,
           "ceiling_gflops_fp32_at_start": report["ceiling"]["ceiling_gflops_fp32"],
           "ceiling_gflops_bf16": report["ceiling"]["ceiling_gflops_bf16"],
           "ceiling_conv_in_turn": {k: _spread(v) for k, v in in_turn.items() if v},
           "paired_fraction_fp32": {},
           "train_step_s": step_s, "achieved_fraction_fp32": {},
           "combined_over_separate_speed": {}, "bf16_over_fp32_speed": {},
           "pipeline_over_train_demand": {}, "infer_ms": report.get("infer_ms", {})}
    for r in train:
        if "step_gflops" in r:
            r["achieved_gflops"] = r["step_gflops"] / r["step_s"]
            r["achieved_fraction_fp32"] = r["achieved_gflops"] / ceiling
            key = f"{r['arch']}/{r['precision']}/{r['size']}"
            out["achieved_fraction_fp32"][key] = r["achieved_fraction_fp32"]
            paired = _paired(r["step_gflops"], r.get("step_s_rounds"),
                             in_turn.get(f"train_{r['size']}"))
            if paired is not None:
                out["paired_fraction_fp32"][key] = paired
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
    f32 = out["infer_ms"].get("float32")
    if f32 and "depth_gflops" in f32:
        out["infer_fraction_fp32"] = f32["depth_gflops"] / (f32["depth_ms"] / 1e3) / ceiling
        rounds = f32.get("depth_ms_rounds")
        paired = _paired(f32["depth_gflops"], rounds and [t / 1e3 for t in rounds],
                         in_turn.get("inference"))
        if paired is not None:
            out["infer_paired_fraction_fp32"] = paired
    # Without native bfloat16 the ratio measures TensorFlow's emulation, not the hardware:
    # recorded, but no target applies to it.
    out["bf16_ratio_applicable"] = bool(report.get("machine", {}).get("native_bf16", True))
    return out


def machine_info() -> dict:
    import tensorflow as tf
    from ..runtime import REPORTED_CPU_FLAGS, cpu_flags, cpu_model, native_bf16, onednn_enabled
    flags = cpu_flags()
    bf16, reason = native_bf16(flags)
    info = {"cpu_count": os.cpu_count(), "python": platform.python_version(),
            "tensorflow": tf.__version__, "platform": platform.platform(),
            "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
            "cpu_flags": [f for f in REPORTED_CPU_FLAGS if f in flags],
            "native_bf16": bf16, "native_bf16_reason": reason, "cpu": cpu_model(),
            # Decides how the decoder's Deconv2D layers compute (st_monodepth/layers.py).
            "onednn": onednn_enabled()}
    return info


def run(quick: bool = False, tiny: bool = False, trace_dir: str | None = None,
        sizes: tuple[str, ...] | None = None, precisions: tuple[str, ...] = PRECISIONS,
        log=lambda s: print(s, file=sys.stderr, flush=True)) -> dict:
    from ..data.kitti import RawDataset
    t_start = time.perf_counter()
    variants = train_variants(quick, precisions)
    report: dict = {"quick": quick, "tiny": tiny, "precisions": list(precisions),
                    "machine": machine_info(), "rss_mb": {}}
    small = quick or tiny
    log("ceiling ...")
    conv_hw, conv_channels = ((32, 64), 32) if tiny else ((128, 256), 128)
    report["ceiling"] = measure_ceiling(matmul_n=512 if tiny else 2048 if quick else 4096,
                                        conv_hw=conv_hw, conv_channels=conv_channels,
                                        repeats=2 if tiny else 5)
    report["rss_mb"]["after_ceiling"] = peak_rss_mb()
    report["train"] = []
    # Timed in turn with every measured workload: how fast the machine was in those minutes.
    conv = ceiling_conv(conv_hw, conv_channels)
    report["ceiling_conv_in_turn"] = {}
    sizes = size_configs(quick, tiny, sizes)
    largest = next(iter(sizes))
    for size, base in sizes.items():
        steps = 2 if tiny else (4 if size == "paper" else 5 if quick else 20)
        cfgs = [_variant(base, f"model.arch={arch}", f"train.precision={prec}")
                for arch, prec in variants]
        log(f"train steps {size} {base.data.width}x{base.data.height}: "
            + ", ".join(f"{a} {p}" for a, p in variants) + ", timed in turn ...")
        trace = next((i for i, (a, p) in enumerate(variants)
                      if a == "combined" and p == "float32"), None)
        rows, report["ceiling_conv_in_turn"][f"train_{size}"] = bench_train_steps(
            cfgs, steps=steps, warmup=1 if small else 2,
            count_flops=[p == "float32" or "float32" not in precisions for _, p in variants],
            trace_dir=trace_dir if size == largest else None, trace_index=trace, conv=conv)
        for r in rows:
            r["size"] = size
            report["train"].append(r)
            log(f"  {r['arch']} {r['precision']}: {r['step_s']:.3f} s/step, "
                f"{r['samples_per_s']:.2f} samples/s")
        if not quick:
            log(f"step breakdown {size} combined float32 ...")
            report.setdefault("breakdown", {})[size] = bench_step_breakdown(
                _variant(base, "model.arch=combined", "train.precision=float32"),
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
        precs = [p for p in (PRECISIONS[:1] if quick else PRECISIONS) if p in precisions]
        log(f"inference {infer_cfg.data.width}x{infer_cfg.data.height} {', '.join(precs)}, "
            "timed in turn ...")
        report["infer_ms"], report["ceiling_conv_in_turn"]["inference"] = bench_inference(
            [_variant(infer_cfg, f"train.precision={p}") for p in precs], tmp,
            repeats=5 if small else 20, conv=conv)
        report["rss_mb"]["after_inference"] = peak_rss_mb()
        log("input pipeline ...")
        split = write_fake_root(tmp / "raw", frames=12 if small else 40,
                                width=248 if tiny else 1242, height=75 if tiny else 375)
        report["pipeline"] = {}
        for size, base in sizes.items():
            report["pipeline"][size] = pipeline_throughput(
                RawDataset(tmp / "raw", split, tuple(base.data.src_offsets)), base.data,
                base.train.batch_size, batches=4 if small else 20, cache_dir=tmp / "raw" / "cache")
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
             f"{'yes' if m.get('native_bf16') else 'no'} ({m.get('native_bf16_reason', '?')}); "
             f"TensorFlow oneDNN ops: {'on' if m.get('onednn') else 'off'}",
             f"ceiling: fp32 {s['ceiling_gflops_fp32']:.0f} GFLOP/s "
             f"({s.get('ceiling_gflops_fp32_at_start', s['ceiling_gflops_fp32']):.0f} at the "
             f"start), bf16 {s['ceiling_gflops_bf16']:.0f} GFLOP/s"]
    for section, c in s.get("ceiling_conv_in_turn", {}).items():
        lines.append(f"ceiling conv timed in turn with {section.replace('_', ' ')}: median "
                     f"{c['median_gflops']:.0f} GFLOP/s, {c['worst_gflops']:.0f}-"
                     f"{c['best_gflops']:.0f} over {c['rounds']} rounds")
    paired = s.get("paired_fraction_fp32", {})
    lines += ["", f"{'size':>6} {'arch':>9} {'precision':>15} {'s/step':>8} {'samples/s':>9} "
                  f"{'GFLOP/step':>10} {'of fp32 ceiling':>15} {'paired':>6} "
                  f"{'conv gradients':>14}"]
    for r in report["train"]:
        pair = paired.get(f"{r['arch']}/{r['precision']}/{r['size']}")
        lines.append(f"{r['size']:>6} {r['arch']:>9} {r['precision']:>15} {r['step_s']:8.3f} "
                     f"{r['samples_per_s']:9.2f} {r['step_gflops']:10.1f} "
                     f"{r['achieved_fraction_fp32']:15.2f} "
                     f"{'-' if pair is None else f'{pair:.2f}':>6} "
                     f"{r.get('conv_gradients', '?'):>14}")
    lines.append("")
    for k, v in s["combined_over_separate_speed"].items():
        lines.append(f"combined / separate speed ({k}): {v:.2f}x")
    applicable = s.get("bf16_ratio_applicable", True)
    if not s["bf16_over_fp32_speed"]:
        lines.append(f"bf16 / fp32 speed: not timed (precisions {', '.join(report.get('precisions', []))})")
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
        fraction = ""
        if prec == "float32" and "infer_fraction_fp32" in s:
            fraction = f" ({s['infer_fraction_fp32']:.2f} of the fp32 ceiling"
            if "infer_paired_fraction_fp32" in s:
                fraction += f", paired {s['infer_paired_fraction_fp32']:.2f}"
            fraction += ")"
        lines.append(f"inference {m['width']}x{m['height']} {prec}: depth {m['depth_ms']:.1f} ms"
                     f"{fraction}, motion {m['motion_ms']:.1f} ms")
    lines.append(f"peak RSS {report['peak_rss_mb']:.0f} MB; bench took {report['seconds']:.0f} s")
    return "\n".join(lines)
