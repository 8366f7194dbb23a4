#!/usr/bin/env python3
"""How closely LiteRT and ONNX exports of a *trained* run follow its SavedModel.

    python experiments/deploy_agreement.py --run runs/demo/run --data data/synthetic_cpu \\
        [--out results] [--every 3] [--pairs 60]

Exports the run as a SavedModel, LiteRT fp32 / fp16 / int8 (dynamic range) and ONNX, then on
the dataset's held-out test split (every ``--every``-th image, resized once to the training
size so that every format sees the same input) scores each format's metric
depth against the Velodyne ground truth (Table I protocol, no median scaling) and against the
SavedModel's depth (median relative difference), and on ``--pairs`` (t, t-1) test pairs its
motion against the SavedModel's (largest translation and rotation difference, largest fx
difference). Every format goes through the same per-frame interface
(:mod:`st_monodepth.predictors`). Writes ``results/deploy_agreement.{md,json}``.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import run_main

VARIANTS = {"saved_model": ("saved_model", "none"), "litert_fp32": ("litert", "none"),
            "litert_fp16": ("litert", "fp16"), "litert_int8": ("litert", "int8"),
            "onnx": ("onnx", "none")}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="a finished training run")
    p.add_argument("--data", required=True, help="synthetic dataset root (raw/, splits/)")
    p.add_argument("--out", default="results")
    p.add_argument("--every", type=int, default=3, help="use every n-th test image")
    p.add_argument("--pairs", type=int, default=60, help="(t, t-1) pairs for the motion check")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    import numpy as np
    from st_monodepth.evaluation import protocols
    from st_monodepth.data import kitti
    from st_monodepth.export import export_run
    from st_monodepth.predictors import open_model
    t0 = time.perf_counter()
    root = Path(args.data)
    test = kitti.read_split(root / "splits" / "test_files.txt")[::max(1, args.every)]
    pairs = kitti.RawDataset(root / "raw", kitti.read_split(root / "splits" / "test_files.txt"),
                             src_offsets=(-1,)).samples[:args.pairs]
    import cv2
    from st_monodepth.rundir import RunDir
    cfg = RunDir(args.run).load_config()
    size = (cfg.data.width, cfg.data.height)
    # Every format gets the same frames at the training size, resized once here: the
    # comparison is then of the networks, not of the formats' own resizing.
    small = lambda img: cv2.resize(img, size, interpolation=cv2.INTER_AREA)
    gts = [kitti.gt_depth(root / "raw", e) for e in test]
    images = [small(kitti.read_image(kitti.image_path(root / "raw", e.date, e.drive, e.camera,
                                                      e.frame))) for e in test]
    pair_images = [(small(kitti.read_image(s.left[0])), small(kitti.read_image(s.left[1])))
                   for s in pairs]
    depth, motion, rows = {}, {}, {}
    with tempfile.TemporaryDirectory(prefix="st_deploy_") as tmp:
        for name, (fmt, quantize) in VARIANTS.items():
            model_dir = export_run(args.run, Path(tmp) / name, fmt=fmt, quantize=quantize)
            predictor = open_model(model_dir)
            depth[name] = [predictor.depth(img)["depth"] for img in images]
            motion[name] = [predictor.motion(a, b) for a, b in pair_images]
    ref_d, ref_m = depth["saved_model"], motion["saved_model"]
    for name in VARIANTS:
        # Depth is metric: scored at the GT's size after a bilinear resize.
        scored = protocols.score_depth(gts, [cv2.resize(d, gt.shape[::-1], interpolation=cv2.INTER_LINEAR)
                                             for d, gt in zip(depth[name], gts)])
        rel = np.median(np.concatenate([np.abs(d - r).ravel() / np.maximum(r.ravel(), 1e-6)
                                        for d, r in zip(depth[name], ref_d)]))
        largest = lambda key, sl=slice(None): float(max(
            np.max(np.abs(np.asarray(m[key])[sl] - np.asarray(r[key])[sl]))
            for m, r in zip(motion[name], ref_m)))
        rows[name] = {"abs_rel": scored["abs_rel"], "a1": scored["a1"],
                      "median_rel_depth_diff": float(rel),
                      "max_translation_diff_m": largest("translation"),
                      "max_rotation_diff_rad": largest("rotation"),
                      "max_fx_diff_px": largest("intrinsics", slice(0, 1))}
    base = rows["saved_model"]["abs_rel"]
    lines = ["| format | Abs Rel vs GT | change vs SavedModel | δ<1.25 | median rel. depth diff "
             "| max translation diff (m) | max rotation diff (rad) | max fx diff (px) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['abs_rel']:.4f} | {r['abs_rel'] - base:+.4f} | {r['a1']:.3f} | "
                     f"{r['median_rel_depth_diff']:.1e} | {r['max_translation_diff_m']:.1e} | "
                     f"{r['max_rotation_diff_rad']:.1e} | {r['max_fx_diff_px']:.2e} |")
    wall = time.perf_counter() - t0
    report = C.Report(
        "Exports of a trained run against its SavedModel",
        protocol=[f"run {args.run}; {len(test)} held-out test images of {root} (every "
                  f"{args.every}-th), Velodyne GT, Garg crop, no median scaling; motion on "
                  f"{len(pairs)} (t, t-1) test pairs; LiteRT XNNPACK, ONNX Runtime CPU",
                  f"commit {C.code_version()}; wall time {wall / 60:.1f} min"])
    report.add("Agreement", "\n".join(lines))
    out = Path(args.out)
    C.write_json(out / "deploy_agreement.json", {"rows": rows, "run": str(args.run),
                                                       "n_images": len(test), "wall_s": wall})
    C.write_text(out / "deploy_agreement.md", report.markdown())
    print(report.markdown())
    return 0


if __name__ == "__main__":
    run_main(main)
