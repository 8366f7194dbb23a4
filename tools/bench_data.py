#!/usr/bin/env python3
"""Measure the training input pipeline's throughput (samples per second).

    python tools/bench_data.py --data RAW_ROOT --split LIST [--height 256 --width 512]
        [--batch 4] [--batches 30] [--cache DIR] [--json [FILE]]
    python tools/bench_data.py --make-fake DIR [--fake-frames 40] ...   # full-size fake root

Runs the training pipeline (shuffle + default colour augmentation) from the PNG files, and,
with ``--cache DIR``, builds the resized uint8 cache (timed separately) and runs it again
from the cache. A sample is ``1 + len(src_offsets)`` frames of both cameras. ``--make-fake``
first writes a KITTI-layout root of 1242x375 textured PNGs (about the size and decode cost
of real KITTI frames) and benchmarks that.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from _cli import run_main


def write_fake_root(root: Path, frames: int = 40, width: int = 1242, height: int = 375,
                    seed: int = 0) -> Path:
    """A one-drive KITTI raw root of ``frames`` full-size stereo pairs; returns its split."""
    import cv2
    import numpy as np
    date, drive = "2011_09_26", "2011_09_26_drive_0001_sync"
    rng = np.random.default_rng(seed)
    # Multi-scale smooth noise plus a little pixel noise compresses like a real frame
    # (~1 MB PNG, ~10 ms decode at 1242x375).
    big_w = width + 8 * frames + 64
    tex = np.zeros((height, big_w, 3), np.float32)
    for cell, amp in ((8, 60.0), (32, 40.0), (128, 30.0)):
        n = rng.normal(0, 1, (height // cell + 2, big_w // cell + 2, 3)).astype(np.float32)
        tex += amp * cv2.resize(n, (big_w, height), interpolation=cv2.INTER_CUBIC)
    tex = np.clip(110 + tex + rng.normal(0, 4, tex.shape), 0, 255).astype(np.uint8)
    d = root / date
    d.mkdir(parents=True, exist_ok=True)
    fx, cx, cy = 721.5377, 609.5593, 172.854

    def p(tx):
        return f"{fx:e} 0.000000e+00 {cx:e} {tx:e} 0.000000e+00 {fx:e} {cy:e} 0.000000e+00 " \
               "0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00"
    eye = "1.000000e+00 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00 " \
          "0.000000e+00 0.000000e+00 1.000000e+00"
    (d / "calib_cam_to_cam.txt").write_text(
        f"calib_time: 09-Jan-2012 13:57:47\nS_rect_02: {width:e} {height:e}\nR_rect_00: {eye}\n"
        f"P_rect_02: {p(44.85728)}\nS_rect_03: {width:e} {height:e}\nP_rect_03: {p(-339.5242)}\n")
    (d / "calib_velo_to_cam.txt").write_text(
        f"calib_time: 15-Mar-2012 11:37:16\nR: {eye}\nT: 0.000000e+00 0.000000e+00 -2.700000e-01\n")
    for cam, shift in ((2, 32), (3, 0)):      # right view = left shifted: a 32 px disparity
        out = d / drive / f"image_{cam:02d}" / "data"
        out.mkdir(parents=True, exist_ok=True)
        for i in range(frames):
            x = 8 * i + shift
            cv2.imwrite(str(out / f"{i:010d}.png"), tex[:, x:x + width])
    split = root / "bench_split.txt"
    split.write_text("".join(f"{date}/{drive} {i:010d} l\n" for i in range(1, frames - 1)))
    return split


def _measure(ds, batches: int, warmup: int, batch: int) -> dict:
    it = iter(ds)
    for _ in range(warmup):
        next(it)
    t0 = time.perf_counter()
    for _ in range(batches):
        next(it)
    dt = time.perf_counter() - t0
    return {"samples_per_s": round(batches * batch / dt, 2), "batches": batches,
            "seconds": round(dt, 3)}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", help="KITTI raw root")
    p.add_argument("--split", help="split list")
    p.add_argument("--make-fake", metavar="DIR", help="write a full-size fake root here and use it")
    p.add_argument("--fake-frames", type=int, default=40)
    p.add_argument("--height", type=int, default=256)
    p.add_argument("--width", type=int, default=512)
    p.add_argument("--batch", type=int, default=4)
    p.add_argument("--batches", type=int, default=30, help="batches timed per path")
    p.add_argument("--warmup", type=int, default=2, help="batches run before timing")
    p.add_argument("--src-offsets", default="-1,1")
    p.add_argument("--num-parallel-calls", type=int, help="overrides data.num_parallel_calls")
    p.add_argument("--cache", metavar="DIR", help="also build and benchmark the resized cache here")
    p.add_argument("--json", nargs="?", const="-", metavar="FILE",
                   help="print the report as JSON (to FILE, or stdout)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    if args.make_fake:
        args.split = str(write_fake_root(Path(args.make_fake), args.fake_frames))
        args.data = args.make_fake
    if not (args.data and args.split):
        raise ValueError("give --data and --split, or --make-fake DIR")
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")
    from st_monodepth.config import DataConfig
    from st_monodepth.data.kitti import RawDataset
    from st_monodepth.data.pipeline import make_dataset, make_preprocessed_cache

    offsets = tuple(int(o) for o in args.src_offsets.split(",") if o.strip())
    cfg = DataConfig(height=args.height, width=args.width, src_offsets=offsets)
    if args.num_parallel_calls is not None:
        cfg.num_parallel_calls = args.num_parallel_calls
    dataset = RawDataset(args.data, args.split, offsets)
    report = {"height": cfg.height, "width": cfg.width, "batch": args.batch,
              "frames_per_sample": dataset.num_frames, "num_samples": len(dataset),
              "num_parallel_calls": cfg.num_parallel_calls, "cpu_count": os.cpu_count()}
    report["png"] = _measure(make_dataset(dataset, cfg, args.batch), args.batches, args.warmup, args.batch)
    if args.cache:
        t0 = time.perf_counter()
        make_preprocessed_cache(dataset, cfg, args.cache)
        report["cache_build_s"] = round(time.perf_counter() - t0, 2)
        cfg.cache = args.cache
        report["cached"] = _measure(make_dataset(dataset, cfg, args.batch), args.batches,
                                    args.warmup, args.batch)
    if args.json:
        text = json.dumps(report, indent=1)
        if args.json == "-":
            print(text)
        else:
            Path(args.json).write_text(text + "\n")
    if args.json != "-":
        for k in ("png", "cached"):
            if k in report:
                print(f"{k:>6}: {report[k]['samples_per_s']:8.1f} samples/s "
                      f"({cfg.width}x{cfg.height}, batch {args.batch})", file=sys.stderr)
    return 0


if __name__ == "__main__":
    run_main(main)
