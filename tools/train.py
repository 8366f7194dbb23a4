#!/usr/bin/env python3
"""Train the combined or separate network on a KITTI raw root (real or synthetic).

    python tools/train.py --arch combined --data RAW_ROOT --split TRAIN_LIST \\
        [--val-split LIST] --out RUN [--config paper|cpu|FILE] [--set section.key=value ...] \\
        [--steps N | --epochs N] [--checkpoint-every N] [--resume] [--seed S] \\
        [--strategy default|mirrored|multiworker]
"""
from __future__ import annotations

import argparse

from _cli import add_config_args, load_config, run_main


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=["combined", "separate"], help="overrides model.arch")
    p.add_argument("--data", required=True, help="KITTI raw root (date folders inside)")
    p.add_argument("--split", required=True, help="training split file (monodepth2 format)")
    p.add_argument("--val-split", help="validation split file")
    p.add_argument("--out", required=True, help="run folder")
    add_config_args(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--steps", type=int, help="total training steps (overrides train.steps)")
    g.add_argument("--epochs", type=float, help="total epochs over the training split")
    p.add_argument("--checkpoint-every", type=int, help="overrides train.checkpoint_every")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--seed", type=int, help="overrides train.seed")
    p.add_argument("--strategy", choices=["default", "mirrored", "multiworker"],
                   help="overrides train.strategy")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    from st_monodepth.rundir import RunDir
    from st_monodepth.training import train_on_kitti_root
    out = RunDir(args.out)
    if args.resume and out.is_run():
        # A resumed run continues with its own resolved config; new --set values still apply.
        cfg = out.load_config().override(args.overrides)
    else:
        cfg = load_config(args)
    if args.arch:
        cfg.model.arch = args.arch
    if args.seed is not None:
        cfg.train.seed = args.seed
    if args.checkpoint_every is not None:
        cfg.train.checkpoint_every = args.checkpoint_every
    if args.strategy:
        cfg.train.strategy = args.strategy
    if args.steps is not None:
        cfg.train.steps = args.steps
    result = train_on_kitti_root(cfg, args.data, args.split, args.out, val_split=args.val_split,
                                 resume=args.resume, epochs=args.epochs,
                                 progress=not args.no_progress)
    fx, fy, x0, y0 = result.intrinsics_mean
    print(f"{result.stopped} at step {result.step} in {result.seconds:.0f} s; learned intrinsics "
          f"fx={fx:.2f} fy={fy:.2f} x0={x0:.2f} y0={y0:.2f} px at "
          f"{cfg.data.width}x{cfg.data.height}; run: {result.run_dir}")
    if result.observability:
        from st_monodepth.observability import summary_lines
        print("\n".join(summary_lines(result.observability)))
    return 130 if result.stopped == "interrupted" else 0


if __name__ == "__main__":
    run_main(main)
