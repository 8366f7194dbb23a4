"""Measure the training input pipeline's throughput (samples per second).

    st-bench-data --data RAW_ROOT --split LIST [--height 256 --width 512]
        [--batch 4] [--batches 30] [--cache DIR] [--json [FILE]]
    st-bench-data --make-fake DIR [--fake-frames 40] ...   # full-size fake root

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
from pathlib import Path

from . import quiet_tensorflow, run_main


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
        from ..bench.pipeline import write_fake_root
        args.split = str(write_fake_root(Path(args.make_fake), args.fake_frames))
        args.data = args.make_fake
    if not (args.data and args.split):
        raise ValueError("give --data and --split, or --make-fake DIR")
    quiet_tensorflow()
    from ..bench.pipeline import pipeline_throughput
    from ..config import DataConfig
    from ..data.kitti import RawDataset

    offsets = tuple(int(o) for o in args.src_offsets.split(",") if o.strip())
    cfg = DataConfig(height=args.height, width=args.width, src_offsets=offsets)
    if args.num_parallel_calls is not None:
        cfg.num_parallel_calls = args.num_parallel_calls
    dataset = RawDataset(args.data, args.split, offsets)
    report = {"height": cfg.height, "width": cfg.width, "batch": args.batch,
              "frames_per_sample": dataset.num_frames, "num_samples": len(dataset),
              "num_parallel_calls": cfg.num_parallel_calls, "cpu_count": os.cpu_count(),
              **pipeline_throughput(dataset, cfg, args.batch, args.batches, args.warmup,
                                    cache_dir=args.cache)}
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
