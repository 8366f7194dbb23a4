"""Train the combined or separate network on a KITTI raw root (real or synthetic).

    st-train --arch combined --data RAW_ROOT --split TRAIN_LIST \\
        [--val-split LIST] --out RUN [--config paper|cpu|FILE] [--set section.key=value ...] \\
        [--steps N | --epochs N] [--checkpoint-every N] [--resume] [--seed S] \\
        [--strategy default|mirrored|multiworker]
"""
from __future__ import annotations

import argparse

from ..config import ARCHS, STRATEGIES
from . import add_config_args, load_config, positive_int, run_main


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--arch", choices=ARCHS, help="overrides model.arch")
    p.add_argument("--data", required=True, help="KITTI raw root (date folders inside)")
    p.add_argument("--split", required=True, help="training split file (monodepth2 format)")
    p.add_argument("--val-split", help="validation split file")
    p.add_argument("--out", required=True, help="run folder")
    add_config_args(p)
    g = p.add_mutually_exclusive_group()
    g.add_argument("--steps", type=positive_int, help="total training steps (overrides train.steps)")
    g.add_argument("--epochs", type=float, help="total epochs over the training split")
    p.add_argument("--checkpoint-every", type=int, help="overrides train.checkpoint_every")
    p.add_argument("--resume", action="store_true", help="continue from the latest checkpoint in --out")
    p.add_argument("--seed", type=int, help="overrides train.seed")
    p.add_argument("--strategy", choices=STRATEGIES,
                   help="overrides train.strategy")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


# The shorthand options, applied as --set overrides after the --set ones.
FLAGS = {"arch": "model.arch", "seed": "train.seed", "checkpoint_every": "train.checkpoint_every",
         "strategy": "train.strategy", "steps": "train.steps"}


def main(argv=None):
    args = parse_args(argv)
    from st_monodepth.rundir import RunDir
    from st_monodepth.training import train_on_kitti_root
    out = RunDir(args.out)
    # A resumed run continues with its own resolved config; new --set values still apply.
    preset = out.config if args.resume and out.is_run() else None
    cfg = load_config(args, preset=preset, flags=FLAGS)
    result = train_on_kitti_root(cfg, args.data, args.split, args.out, val_split=args.val_split,
                                 resume=args.resume, epochs=args.epochs,
                                 progress=not args.no_progress)
    fx, fy, x0, y0 = result.intrinsics_mean
    print(f"{result.stopped} at step {result.step} in {result.seconds:.0f} s; learned intrinsics "
          f"fx={fx:.2f} fy={fy:.2f} x0={x0:.2f} y0={y0:.2f} px at "
          f"{cfg.data.width}x{cfg.data.height}; run: {result.run_dir}")
    for date, (fx, fy, x0, y0) in (result.calibrations or {}).items():
        print(f"  per-sequence K {date}: fx={fx:.2f} fy={fy:.2f} x0={x0:.2f} y0={y0:.2f} px")
    if result.observability:
        from st_monodepth.observability import summary_lines
        print("\n".join(summary_lines(result.observability)))
    return 130 if result.stopped == "interrupted" else 0


if __name__ == "__main__":
    run_main(main)
