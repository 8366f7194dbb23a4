"""A/B of the decoder's transposed convolutions in one process, calls alternating: the same
model built with ``keras.layers.Conv2DTranspose`` (TensorFlow's ``conv2d_transpose``, the
decoder before 86354d9) and with ``st_monodepth.layers.Deconv2D`` computing with forward
convolutions (``formulation="forward"``, what ``auto`` picks where oneDNN is off), same seed,
so the same weights.

    python results/decoder_deconv/ab_deconv.py --json results/decoder_deconv/ab_<cpu>.json

Times (median of ``--repeats`` alternating calls, after two warm-up calls each) the SavedModel path's ``depth`` function
(``DepthMotionModule._depth``: uint8 frame, resize, network, metric depth) at the paper and the
cpu preset's sizes, and one full training step of each preset (the bench's random batch), and
reports the largest relative depth difference. The fraction of the ceiling uses the depth
network's forward FLOPs (``accounting.forward_gflops``), measured in the same process.
"""
from __future__ import annotations

import argparse
import functools
import json
import platform
import statistics
import time

import keras
import numpy as np
import tensorflow as tf

import st_monodepth.networks.depth as depth_module
from st_monodepth.accounting import forward_gflops
from st_monodepth.bench.steps import (FAKE_BASELINE_M, _train_setup, fake_intrinsics,
                                      measure_ceiling)
from st_monodepth.bench.suite import machine_info
from st_monodepth.bench.timing import interleaved_times_ms
from st_monodepth.config import Config
from st_monodepth.export import DepthMotionModule

VARIANTS = {"conv2d_transpose": keras.layers.Conv2DTranspose,
            "deconv2d": functools.partial(depth_module.Deconv2D, formulation="forward")}


def with_layer(cls, build):
    """``build()`` while the depth network's transposed-conv layer class is ``cls``."""
    saved = depth_module.Deconv2D
    depth_module.Deconv2D = cls
    try:
        return build()
    finally:
        depth_module.Deconv2D = saved


def alternate(calls: dict, repeats: int) -> dict:
    """Median and fastest seconds of each call, the calls made in turn in every repeat."""
    times = interleaved_times_ms(calls, repeats)
    return {k: {"median_s": statistics.median(v) / 1e3, "min_s": min(v) / 1e3}
            for k, v in times.items()}


def inference(size: str, repeats: int) -> dict:
    from st_monodepth.model import build_model
    cfg = Config.load(size)
    h, w = cfg.data.height, cfg.data.width
    frame = tf.constant(np.random.default_rng(0).integers(0, 256, (1, h, w, 3), np.uint8))
    fns = {}
    for name, cls in VARIANTS.items():
        model = with_layer(cls, lambda: build_model(cfg.model, h, w, seed=0))
        module = DepthMotionModule(model, FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
        fns[name] = tf.function(module._depth)
    depth = {k: f(frame)["depth"].numpy() for k, f in fns.items()}
    ref = depth["conv2d_transpose"]
    out = alternate({k: (lambda f=f: f(frame)["depth"].numpy()) for k, f in fns.items()}, repeats)
    return {"height": h, "width": w, "gflops": forward_gflops(cfg.model, h, w),
            "max_rel_depth_diff": float(np.max(np.abs(depth["deconv2d"] - ref) / ref)), **out}


def train_step(size: str, repeats: int) -> dict:
    cfg = Config.load(size)
    steps = {}
    for name, cls in VARIANTS.items():
        _, step, batch = with_layer(cls, lambda: _train_setup(cfg))
        float(step(batch, 1.0)[0]["loss"])                    # trace (and compile) first
        steps[name] = step
    out = alternate({k: (lambda s=s: float(s(batch, 1.0)[0]["loss"])) for k, s in steps.items()},
                    repeats)
    return {"height": cfg.data.height, "width": cfg.data.width, "batch": cfg.train.batch_size,
            "jit_compile": cfg.train.jit_compile, **out}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--json", required=True)
    p.add_argument("--infer-repeats", type=int, default=20)
    p.add_argument("--paper-steps", type=int, default=3)
    p.add_argument("--cpu-steps", type=int, default=30)
    a = p.parse_args(argv)
    t0 = time.time()
    report = {"machine": machine_info(), "python": platform.python_version(),
              "inference": {s: inference(s, a.infer_repeats) for s in ("paper", "cpu")},
              "train_step": {"cpu": train_step("cpu", a.cpu_steps),
                             "paper": train_step("paper", a.paper_steps)}}
    report["ceiling_gflops_fp32"] = measure_ceiling(matmul_n=2048)["ceiling_gflops_fp32"]
    ceiling = report["ceiling_gflops_fp32"]
    for r in report["inference"].values():
        for k in VARIANTS:
            r[k]["fraction_of_ceiling"] = r["gflops"] / r[k]["median_s"] / ceiling
    report["seconds"] = time.time() - t0
    with open(a.json, "w") as f:
        json.dump(report, f, indent=2)
    for kind, rows in (("inference", report["inference"]), ("train_step", report["train_step"])):
        for size, r in rows.items():
            print(kind, size, {k: round(1e3 * r[k]["median_s"], 1) for k in VARIANTS}, "ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
