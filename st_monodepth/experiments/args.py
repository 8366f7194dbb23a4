"""The command-line options every experiment script shares, and its config."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ..cli import add_set_arg, load_config as _load, positive_int

SCALES = ("cpu", "paper")

# Per-scale defaults that are not part of the training config (the preset holds those).
SCALE_DEFAULTS: dict[str, dict[str, Any]] = {
    # cpu: minutes-to-an-hour on a 2-core machine; paper: the paper's protocol (a GPU job).
    # cpu: five intrinsics runs, one per training drive of the default synthetic dataset.
    "cpu": {"intrinsics_runs": 5, "loss_runs": 2, "loss_epochs": 3.0},
    "paper": {"intrinsics_runs": 10, "loss_runs": 10, "loss_epochs": 100.0},
}


def add_common_args(p: argparse.ArgumentParser, runs: bool = False, train: bool = True) -> None:
    """Options every script shares. ``runs``: add ``--runs``; ``train``: training options.
    The default folders are relative to the working directory (the Makefile runs from the
    checkout's root)."""
    p.add_argument("--scale", choices=SCALES, default="cpu",
                   help="preset experiments/configs/<scale>.yaml and per-scale defaults "
                        "(default: cpu)")
    g = p.add_argument_group("data")
    g.add_argument("--kitti-raw", type=Path, help="KITTI raw root (date folders inside); "
                   "default: the synthetic dataset")
    g.add_argument("--kitti-odom", type=Path, help="KITTI odometry root (sequences/, poses/)")
    g.add_argument("--splits-dir", type=Path,
                   help="monodepth2 splits/ folder (default: $ST_KITTI_SPLITS, else "
                        "<kitti-raw>/../splits or <kitti-raw>/splits)")
    g.add_argument("--train-split", type=Path, help="default <splits>/eigen_zhou/train_files.txt")
    g.add_argument("--val-split", type=Path, help="default <splits>/eigen_zhou/val_files.txt")
    g.add_argument("--test-split", type=Path, help="default <splits>/eigen/test_files.txt")
    g.add_argument("--synthetic", type=Path, metavar="DIR",
                   help="use this generated synthetic dataset instead of "
                        "<data-root>/synthetic_<scale>")
    g.add_argument("--data-root", type=Path, default=Path("data"),
                   help="where the synthetic default dataset is generated (default: data/)")
    o = p.add_argument_group("runs and outputs")
    o.add_argument("--runs-dir", type=Path, default=Path("runs", "experiments"),
                   help="training runs (default: runs/experiments)")
    o.add_argument("--results", type=Path, default=Path("results"),
                   help="output folder for tables and figures (default: results/)")
    if train:
        t = p.add_argument_group("training")
        t.add_argument("--run", type=Path, help="use this finished training run instead of "
                       "training (its own config is used)")
        t.add_argument("--steps", type=positive_int, help="training steps (default: the preset's)")
        t.add_argument("--seed", type=int, help="train.seed of the (first) run (default: the "
                       "preset's)")
        add_set_arg(t)
        t.add_argument("--no-progress", action="store_true", help="no training progress bar")
        t.add_argument("--dry-run", action="store_true",
                       help="check the data against the split lists (naming every missing "
                            "file), print the planned runs with an estimated time from "
                            "--bench, and stop")
        t.add_argument("--bench", type=Path, default=Path("results", "bench.json"),
                       help="make bench's JSON, for --dry-run's time estimate (default: "
                            "results/bench.json)")
        if runs:
            t.add_argument("--runs", type=int, help="number of independent runs (default: per "
                           "scale)")


# The shorthand training options, applied as --set overrides after the --set ones.
FLAGS = {"steps": "train.steps", "seed": "train.seed"}


def load_config(args):
    """The preset of ``args.scale`` with the ``--set`` overrides, ``--steps`` and ``--seed``."""
    return _load(args, preset=args.scale, flags=FLAGS)


def scale_default(args, key: str, value=None):
    """``value`` if given (a command-line option), else the per-scale default."""
    return SCALE_DEFAULTS[args.scale][key] if value is None else value
