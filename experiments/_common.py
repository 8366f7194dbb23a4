"""Shared plumbing of the experiment scripts (table1, table2, intrinsics_study, loss_curves,
figures): command-line options, the data each script runs on, training-or-reusing runs,
report formatting and output files.

Data. Without ``--kitti-raw`` every script runs on the project's synthetic KITTI-layout
dataset (:mod:`st_monodepth.data.synthetic`), generated once into
``<data-root>/synthetic_<scale>/`` with :func:`default_synthetic` and reused while its
``meta.json`` matches that config (``--synthetic DIR`` uses another generated dataset). With
``--kitti-raw DIR`` (a KITTI raw root: ``DIR/2011_09_26/...``) the training, validation and
test lists are monodepth2's split files, which a KITTI user has from a monodepth2 checkout:

* ``--train-split`` (default ``<splits>/eigen_zhou/train_files.txt``),
* ``--val-split`` (default ``<splits>/eigen_zhou/val_files.txt``, if present),
* ``--test-split`` (default ``<splits>/eigen/test_files.txt``, the 697 Eigen test images),

where ``<splits>`` is ``--splits-dir``, else ``$ST_KITTI_SPLITS``, else the first of
``<kitti-raw>/../splits`` and ``<kitti-raw>/splits`` that exists. ``--kitti-odom DIR`` is a
KITTI odometry root (``sequences/NN/image_2``, ``poses/NN.txt``) for Table II.

Runs. A script's training runs live in ``<runs-dir>/<scale>/<data>/<tag>-<hash>`` where the
hash covers the full resolved config and the data's identity, so a changed config, step
count or dataset never silently reuses an old model; :func:`train_or_reuse` reuses a
finished run, resumes a partial one and trains otherwise. ``--run RUN`` skips training and
uses an existing run folder instead.
"""
from __future__ import annotations

import argparse
import copy
import hashlib
import json
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

REPO = Path(__file__).resolve().parents[1]
# The scripts run from a checkout without installation too.
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

SCALES = ("cpu", "paper")

# Per-scale defaults that are not part of the training config (the preset holds those).
SCALE_DEFAULTS: dict[str, dict[str, Any]] = {
    # cpu: minutes-to-an-hour on a 2-core machine; paper: the paper's protocol (a GPU job).
    "cpu": {"intrinsics_runs": 3, "loss_runs": 2, "loss_epochs": 3.0},
    "paper": {"intrinsics_runs": 10, "loss_runs": 10, "loss_epochs": 100.0},
}


# ============================================================================================
# The synthetic default dataset (shared with the demo)
# ============================================================================================
def default_synthetic(scale: str = "cpu"):
    """The synthetic dataset an experiment at ``scale`` runs on when no KITTI is given.

    cpu: 8 drives x 150 frames at 512x128 (2 test drives with simulated Velodyne scans, which
    are also the odometry sequences; 1 validation drive; 5 training drives) - about a minute
    to render on two cores. paper: 24 drives x 200 frames at 832x256 (KITTI's aspect ratio;
    4 test drives = 800 test images, about the Eigen test set's 697; 18 training drives, so
    the intrinsics study can give each of its 10 models its own drive).
    Velodyne scans are written for the test drives only (a 100 deg HDL-64E scan is ~0.5 MB a
    frame); the train-set-mean baseline then averages the dense synthetic GT of the training
    drives instead (table1.py says so in its output).
    """
    from st_monodepth.data.synthetic import SyntheticConfig
    workers = max(1, min(2, os.cpu_count() or 1))
    if scale == "cpu":
        return SyntheticConfig(drives=8, frames=150, height=128, width=512, test_drives=2,
                               val_drives=1, velodyne="test", seed=0, workers=workers)
    if scale == "paper":
        return SyntheticConfig(drives=24, frames=200, height=256, width=832, test_drives=4,
                               val_drives=2, velodyne="test", seed=0, workers=workers)
    raise ValueError(f"scale must be one of {SCALES}, got {scale!r}")


# Fields that do not change the generated content (only how fast it is rendered).
_SYNTHETIC_NON_CONTENT = ("workers",)


def _synthetic_identity(config_dict: dict) -> dict:
    return {k: v for k, v in config_dict.items() if k not in _SYNTHETIC_NON_CONTENT}


def synthetic_matches(directory: str | os.PathLike, cfg) -> bool:
    """True if ``directory`` holds a complete dataset generated from ``cfg``."""
    from st_monodepth.data.synthetic import resolve_config
    meta_path = Path(directory) / "meta.json"
    if not meta_path.is_file():
        return False
    try:
        meta = json.loads(meta_path.read_text())
    except (OSError, ValueError):
        return False
    want = _synthetic_identity(resolve_config(cfg).to_dict())
    return _synthetic_identity(meta.get("config", {})) == want


def ensure_synthetic(scale: str = "cpu", root: str | os.PathLike = "data", cfg=None,
                     name: str | None = None, log: Callable[[str], None] | None = print) -> Path:
    """``<root>/synthetic_<scale>`` (or ``<root>/<name>``) holding ``cfg`` (default
    :func:`default_synthetic`), generated if missing or generated from another config.

    Generation writes to ``<dir>.partial`` and renames at the end, so an interrupted run never
    leaves a half dataset where a complete one is expected.
    """
    from st_monodepth.data.synthetic import generate
    cfg = cfg or default_synthetic(scale)
    out = Path(root) / (name or f"synthetic_{scale}")
    if synthetic_matches(out, cfg):
        return out
    if out.exists() and not (out / "meta.json").is_file() and any(out.iterdir()):
        raise FileExistsError(f"{out} exists but holds no synthetic dataset (no meta.json); "
                              "move it away or pass --data-root/--synthetic")
    partial = out.with_name(out.name + ".partial")
    if partial.exists():
        shutil.rmtree(partial)      # our own scratch folder from an interrupted generation
    if log:
        log(f"generating the synthetic dataset {out} ({cfg.drives} drives x {cfg.frames} "
            f"frames at {cfg.width}x{cfg.height}) ...")
    t0 = time.perf_counter()
    generate(partial, cfg, log=None)
    if out.exists():
        shutil.rmtree(out)          # a dataset of this generator, from another config
    os.replace(partial, out)
    if log:
        log(f"generated {out} in {time.perf_counter() - t0:.0f} s")
    return out


def train_mean_row(dataset_root: str | os.PathLike, train_entries, test_entries,
                   max_images: int | None = 200) -> dict:
    """Table I's "Train Set Mean" baseline on our data: the mean training GT depth predicted
    for every pixel of every test image, scored against the test Velodyne GT.

    ``dataset_root``: a synthetic dataset folder (``raw/``, ``gt/``, ``meta.json``) or a
    KITTI raw root. When the training lines have Velodyne scans this is exactly
    ``protocols.train_mean_depth``. The synthetic default writes scans for the test drives
    only; then the mean is taken over the dense synthetic GT (``gt/DRIVE/depth``) of the
    same (up to ``max_images``, same random sample) training frames, with the same crop and
    depth range. The result's ``gt_source`` says which was used.
    """
    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.evaluation import protocols
    from st_monodepth.data import kitti
    from st_monodepth.data.synthetic import DEPTH_PNG_SCALE
    root = Path(dataset_root)
    synthetic = (root / "meta.json").is_file() and (root / "raw").is_dir()
    raw = root / "raw" if synthetic else root
    train_entries, test_entries = list(train_entries), list(test_entries)
    if not train_entries or not test_entries:
        raise ValueError("the Train Set Mean needs training and test lines")
    e0 = train_entries[0]
    if kitti.velodyne_path(raw, e0.date, e0.drive, e0.frame).is_file():
        r = protocols.train_mean_depth(raw, train_entries, test_entries,
                                       max_train_images=max_images)
        r["gt_source"] = (f"mean of the training-set Velodyne GT ({r['n_train_images']} maps, "
                          "pooled over valid pixels in the Garg crop)")
        return r
    if not synthetic:
        raise FileNotFoundError(f"no Velodyne scan for training line {e0}; the Train Set Mean "
                                "needs training-set GT")
    entries = train_entries
    if max_images and len(entries) > max_images:
        # The same sample as protocols.train_mean_depth draws.
        idx = np.random.default_rng(0).choice(len(entries), max_images, replace=False)
        entries = [entries[i] for i in sorted(idx)]
    import cv2
    maps = []
    for e in entries:
        path = root / "gt" / e.drive / "depth" / f"{e.frame:010d}.png"
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise FileNotFoundError(f"{path}: the training drives have neither Velodyne scans "
                                    "nor dense GT")
        maps.append(d.astype(np.float32) / DEPTH_PNG_SCALE)
    mean = float(evaluation.train_mean_baseline(maps))
    gts = [kitti.gt_depth(raw, e) for e in test_entries]
    r = protocols.score_depth(gts, [np.full(g.shape, mean, np.float32) for g in gts])
    r.update(train_mean_m=mean, n_train_images=len(entries),
             gt_source=(f"mean of the dense synthetic GT of {len(entries)} training frames "
                        "(Garg crop, (0.001, 80) m; the training drives have no Velodyne "
                        "scans), scored against the test Velodyne GT"))
    return r


# ============================================================================================
# Command line
# ============================================================================================
def add_common_args(p: argparse.ArgumentParser, runs: bool = False, train: bool = True) -> None:
    """Options every script shares. ``runs``: add ``--runs``; ``train``: training options."""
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
    g.add_argument("--data-root", type=Path, default=REPO / "data",
                   help="where the synthetic default dataset is generated (default: data/)")
    o = p.add_argument_group("runs and outputs")
    o.add_argument("--runs-dir", type=Path, default=REPO / "runs" / "experiments",
                   help="training runs (default: runs/experiments)")
    o.add_argument("--results", type=Path, default=REPO / "results",
                   help="output folder for tables and figures (default: results/)")
    if train:
        t = p.add_argument_group("training")
        t.add_argument("--run", type=Path, help="use this finished training run instead of "
                       "training (its own config is used)")
        t.add_argument("--steps", type=int, help="training steps (default: the preset's)")
        t.add_argument("--seed", type=int, help="train.seed of the (first) run (default: the "
                       "preset's)")
        t.add_argument("--set", dest="overrides", action="append", default=[],
                       metavar="SECTION.KEY=VALUE", help="override a config value (repeatable)")
        t.add_argument("--no-progress", action="store_true", help="no training progress bar")
        if runs:
            t.add_argument("--runs", type=int, help="number of independent runs (default: per "
                           "scale)")


def load_config(args):
    """The preset of ``args.scale`` with ``--set`` overrides, ``--steps`` and ``--seed``."""
    from st_monodepth.config import Config
    cfg = Config.load(args.scale).override(list(getattr(args, "overrides", []) or []))
    if getattr(args, "steps", None) is not None:
        if args.steps < 1:
            raise ValueError(f"--steps must be >= 1, got {args.steps}")
        cfg.train.steps = int(args.steps)
    if getattr(args, "seed", None) is not None:
        cfg.train.seed = int(args.seed)
    return cfg


def scale_default(args, key: str, value=None):
    """``value`` if given (a command-line option), else the per-scale default."""
    return SCALE_DEFAULTS[args.scale][key] if value is None else value


# ============================================================================================
# Data
# ============================================================================================
@dataclass
class Data:
    """What a script runs on. Paths are absolute; splits may be None when not needed."""
    kind: str                                  # "synthetic" or "kitti"
    raw_root: Path | None
    train_split: Path | None = None
    val_split: Path | None = None
    test_split: Path | None = None
    odom_root: Path | None = None
    synthetic_root: Path | None = None         # DIR of a synthetic dataset (raw/, gt/, ...)
    meta: dict | None = None                   # its meta.json
    fingerprint: str = ""                      # identity of the data, for run hashes

    @property
    def short(self) -> str:
        return "synthetic" if self.kind == "synthetic" else "KITTI"

    def description(self) -> str:
        if self.kind == "synthetic":
            m = self.meta or {}
            c = m.get("config", {})
            return (f"synthetic KITTI-layout stereo video {self.synthetic_root} "
                    f"({c.get('drives')} drives x {c.get('frames')} frames at "
                    f"{c.get('width')}x{c.get('height')}, seed {c.get('seed')}; splits "
                    f"train/val/test = {m.get('splits', {})} lines; test drives held out; "
                    "GT: simulated Velodyne HDL-64E scans, exact poses and intrinsics) - "
                    "NOT KITTI")
        parts = [f"KITTI raw {self.raw_root}" if self.raw_root else None,
                 f"train {self.train_split}" if self.train_split else None,
                 f"val {self.val_split}" if self.val_split else None,
                 f"test {self.test_split}" if self.test_split else None,
                 f"odometry {self.odom_root}" if self.odom_root else None]
        return "KITTI: " + "; ".join(p for p in parts if p)

    def train_drives(self) -> list[str]:
        """Synthetic only: names of the training drives, in order."""
        return [d["name"] for d in (self.meta or {}).get("drives", []) if d["split"] == "train"]

    def dense_gt(self, drive: str, frame: int):
        """Synthetic only: the dense GT depth (metres, 0 = none) of a frame, or None."""
        if self.synthetic_root is None:
            return None
        path = self.synthetic_root / "gt" / drive / "depth" / f"{int(frame):010d}.png"
        if not path.is_file():
            return None
        import cv2
        from st_monodepth.data.synthetic import DEPTH_PNG_SCALE
        d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if d is None:
            raise ValueError(f"cannot read {path}")
        return d.astype("float32") / DEPTH_PNG_SCALE

    def gt_poses(self, drive: str):
        """Synthetic only: ``[N, 4, 4]`` camera-2 poses of a drive, or None."""
        if self.synthetic_root is None:
            return None
        path = self.synthetic_root / "gt" / drive / "poses.txt"
        if not path.is_file():
            return None
        from st_monodepth.data import kitti
        return kitti.read_poses(path)


def _file_digest(path: Path | None) -> str:
    if path is None:
        return ""
    return hashlib.sha1(Path(path).read_bytes()).hexdigest()[:12]


def _find_splits_dir(args) -> Path | None:
    if args.splits_dir:
        return args.splits_dir
    env = os.environ.get("ST_KITTI_SPLITS")
    if env:
        return Path(env)
    for cand in (args.kitti_raw.parent / "splits", args.kitti_raw / "splits"):
        if cand.is_dir():
            return cand
    return None


def _kitti_split(args, given: Path | None, rel: str, required: bool, what: str) -> Path | None:
    if given is not None:
        if not given.is_file():
            raise FileNotFoundError(f"{what} split {given} does not exist")
        return given.resolve()
    splits = _find_splits_dir(args)
    cand = splits / rel if splits else None
    if cand is not None and cand.is_file():
        return cand.resolve()
    if required:
        raise FileNotFoundError(
            f"no {what} split: pass --{what}-split, or --splits-dir pointing at monodepth2's "
            f"splits/ folder (looked for {cand or '<splits>/' + rel})")
    return None


def resolve_data(args, need_raw: bool = True, need_test: bool = True, need_odom: bool = False,
                 log: Callable[[str], None] | None = print) -> Data:
    """The data a script runs on (see the module docstring), generating the synthetic
    default when needed."""
    if args.kitti_raw is None and args.kitti_odom is None:
        if args.synthetic is not None:
            root = args.synthetic
            if not (root / "meta.json").is_file():
                raise FileNotFoundError(f"--synthetic {root} holds no generated dataset "
                                        "(meta.json missing)")
        else:
            root = ensure_synthetic(args.scale, args.data_root, log=log)
        root = root.resolve()
        meta = json.loads((root / "meta.json").read_text())
        odom = root / "odometry" if (root / "odometry").is_dir() else None
        if need_odom and odom is None:
            raise FileNotFoundError(f"{root} has no odometry/ layout (odometry_sequences=0)")
        fp = json.dumps(_synthetic_identity(meta.get("config", {})), sort_keys=True)
        return Data("synthetic", root / "raw", root / "splits" / "train_files.txt",
                    root / "splits" / "val_files.txt", root / "splits" / "test_files.txt",
                    odom, root, meta, hashlib.sha1(fp.encode()).hexdigest()[:12])
    if args.synthetic is not None:
        raise ValueError("--synthetic cannot be combined with --kitti-raw/--kitti-odom")
    raw = args.kitti_raw.resolve() if args.kitti_raw else None
    if raw is not None and not raw.is_dir():
        raise FileNotFoundError(f"--kitti-raw {raw} is not a directory")
    if need_raw and raw is None:
        raise ValueError("this needs --kitti-raw (to train on KITTI) or --run with an "
                         "existing training run")
    odom = args.kitti_odom.resolve() if args.kitti_odom else None
    if need_odom and odom is None:
        raise ValueError("Table II on KITTI needs --kitti-odom (the odometry root)")
    if odom is not None and not odom.is_dir():
        raise FileNotFoundError(f"--kitti-odom {odom} is not a directory")
    train = val = test = None
    if raw is not None:
        train = _kitti_split(args, args.train_split, "eigen_zhou/train_files.txt",
                             required=need_raw and getattr(args, "run", None) is None,
                             what="train")
        val = _kitti_split(args, args.val_split, "eigen_zhou/val_files.txt", False, "val")
        test = _kitti_split(args, args.test_split, "eigen/test_files.txt", need_test, "test")
    fp = "|".join([str(raw), _file_digest(train), _file_digest(val), str(odom)])
    return Data("kitti", raw, train, val, test, odom, None, None,
                hashlib.sha1(fp.encode()).hexdigest()[:12])


# ============================================================================================
# Training or reusing runs
# ============================================================================================
@dataclass
class TrainedRun:
    run_dir: Path
    cfg: Any                    # the run's Config
    steps: int                  # steps the run has
    reused: bool                # True: nothing was trained now
    resumed: bool = False
    seconds: float | None = None
    note: str = ""              # e.g. trained by another code version

    def describe(self) -> str:
        how = ("reused (already finished)" if self.reused else
               "resumed and finished now" if self.resumed else "trained now")
        extra = f" in {self.seconds:.0f} s" if self.seconds is not None else ""
        note = f" ({self.note})" if self.note else ""
        return f"{self.run_dir} - {self.cfg.model.arch}, {self.steps} steps, seed " \
               f"{self.cfg.train.seed}, {how}{extra}{note}"


def code_version() -> str:
    """Git commit of the checkout, with "+dirty" when st_monodepth/ has local changes.

    Recorded with each run: the config hash cannot see code changes, so a reused run whose
    code version differs from the current one is flagged in the report."""
    import subprocess
    try:
        head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"],
                              capture_output=True, text=True, timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO), "status", "--porcelain", "--",
                                "st_monodepth"], capture_output=True, text=True,
                               timeout=10).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return (head or "unknown") + ("+dirty" if dirty else "")


def latest_checkpoint_step(run_dir: Path) -> int:
    """Step of the newest checkpoint in ``RUN/checkpoints`` (0 if none)."""
    from st_monodepth.checkpoints import checkpoint_prefixes
    from st_monodepth.rundir import RunDir
    prefixes = checkpoint_prefixes(RunDir(run_dir).checkpoints)
    return int(prefixes[-1].rsplit("-", 1)[-1]) if prefixes else 0


def run_hash(cfg, data: Data, split: Path | None = None, extra: str = "") -> str:
    """Short hash of everything that determines a run: config, data, split."""
    blob = json.dumps({"config": cfg.to_dict(), "data": data.fingerprint,
                       "split": _file_digest(split) if split else "", "extra": extra},
                      sort_keys=True)
    return hashlib.sha1(blob.encode()).hexdigest()[:10]


def run_dir_for(args, data: Data, cfg, tag: str, split: Path | None = None) -> Path:
    return args.runs_dir / args.scale / data.kind / f"{tag}-{run_hash(cfg, data, split)}"


_STAMP = "experiment.json"


def train_or_reuse(run_dir: str | os.PathLike, cfg, data_root, split, val_split=None,
                   fingerprint: str = "", progress: bool = True,
                   log: Callable[[str], None] | None = print) -> TrainedRun:
    """Reuse ``run_dir`` if it holds a finished run of ``cfg`` on the same data; resume it if
    it holds a partial one; train it otherwise. Never deletes anything: a folder holding a
    run of another config or other data is an error.

    "Same config" compares ``RUN/config.yaml`` with ``cfg`` field by field (train.steps
    included); "same data" compares the data root, split file contents and ``fingerprint``
    recorded in ``RUN/experiment.json`` when the run was started here.
    """
    from st_monodepth.rundir import RunDir
    from st_monodepth.training import train_on_kitti_root
    run = RunDir(run_dir)
    run_dir = run.path
    for what, path in (("training split", split), ("validation split", val_split)):
        if path is not None and not Path(path).is_file():
            raise FileNotFoundError(f"{what} {path} does not exist")
    stamp = {"data_root": str(data_root), "split": str(split),
             "split_digest": _file_digest(Path(split)),
             "val_split": str(val_split or ""),
             "val_digest": _file_digest(Path(val_split)) if val_split else "",
             "fingerprint": fingerprint, "code_version": code_version()}
    resume = False
    note = ""
    if run.is_run():
        have = run.load_config()
        if have.to_dict() != cfg.to_dict():
            diff = _config_diff(have.to_dict(), cfg.to_dict())
            raise FileExistsError(f"{run_dir} holds a run of another config ({diff}); "
                                  "remove it or choose another --runs-dir")
        stamp_path = run_dir / _STAMP
        if stamp_path.exists():
            old = json.loads(stamp_path.read_text())
            keys = ("split_digest", "val_digest", "fingerprint")
            if any(old.get(k) != stamp[k] for k in keys):
                raise FileExistsError(f"{run_dir} was trained on other data ({old}); remove "
                                      "it or choose another --runs-dir")
            was = old.get("code_version", "unknown")
            if was != stamp["code_version"] or was.endswith("+dirty"):
                note = (f"trained with code {was}, now {stamp['code_version']}: delete the "
                        "run folder to retrain if the model code changed")
        step = latest_checkpoint_step(run_dir)
        if step >= cfg.train.steps:
            if log:
                log(f"reusing finished run {run_dir} ({step} steps)"
                    + (f"; {note}" if note else ""))
            return TrainedRun(run_dir, have, step, reused=True, note=note)
        resume = step > 0
        if log and resume:
            log(f"resuming {run_dir} from step {step} of {cfg.train.steps}")
    elif latest_checkpoint_step(run_dir) > 0:
        raise FileExistsError(f"{run_dir} has checkpoints but no {run.config.name}; remove it")
    run_dir.mkdir(parents=True, exist_ok=True)
    if resume and (run_dir / _STAMP).exists():
        # Keep the record of the code that started the run; note the one that finishes it.
        old = json.loads((run_dir / _STAMP).read_text())
        stamp["code_version"] = old.get("code_version", "unknown")
        stamp["resumed_with_code_version"] = code_version()
    (run_dir / _STAMP).write_text(json.dumps(stamp, indent=2) + "\n")
    if log and not resume:
        log(f"training {cfg.model.arch} for {cfg.train.steps} steps into {run_dir}")
    # The trainer may adjust its config (epochs -> steps); keep the caller's intact.
    result = train_on_kitti_root(copy.deepcopy(cfg), data_root, split, run_dir,
                                 val_split=val_split, resume=resume, progress=progress)
    if result.stopped == "interrupted":
        raise KeyboardInterrupt(f"training of {run_dir} interrupted at step {result.step}; "
                                "rerun to resume")
    if result.stopped != "completed":
        raise RuntimeError(f"training of {run_dir} stopped: {result.stopped}")
    return TrainedRun(run_dir, run.load_config(), result.step, reused=False,
                      resumed=resume, seconds=result.seconds)


def _config_diff(a: dict, b: dict) -> str:
    out = []
    for sec in sorted(set(a) | set(b)):
        for k in sorted(set(a.get(sec, {})) | set(b.get(sec, {}))):
            va, vb = a.get(sec, {}).get(k), b.get(sec, {}).get(k)
            if va != vb:
                out.append(f"{sec}.{k}: {va!r} there, {vb!r} wanted")
    return "; ".join(out[:5]) + (" ..." if len(out) > 5 else "")


def existing_run(path: Path) -> TrainedRun:
    """A user-given ``--run``: must have a config and a checkpoint."""
    from st_monodepth.rundir import RunDir
    run = RunDir(path)
    cfg = run.load_config()
    step = latest_checkpoint_step(run.path)
    if step == 0:
        raise FileNotFoundError(f"--run {path} has no checkpoint")
    return TrainedRun(run.path, cfg, step, reused=True)


def main_run(args, cfg, data: Data, tag: str = "combined",
             log: Callable[[str], None] | None = print) -> TrainedRun:
    """The model that Tables I and II (and the figure) evaluate: ``--run`` if given, else the
    run of ``cfg`` on the data's training split, trained or reused."""
    if getattr(args, "run", None) is not None:
        return existing_run(args.run)
    if data.raw_root is None or data.train_split is None:
        raise ValueError("no training data: pass --kitti-raw (with its splits) or --run")
    return train_or_reuse(run_dir_for(args, data, cfg, tag, data.train_split), cfg,
                          data.raw_root, data.train_split, data.val_split, data.fingerprint,
                          progress=not args.no_progress, log=log)


def training_label(data: Data, scale: str, run: TrainedRun) -> str:
    """How measured rows are labelled in every table."""
    return f"this implementation, {data.short} ({scale} scale, {run.steps} steps)"


def describe_config(cfg) -> str:
    m, t = cfg.model, cfg.train
    return (f"{m.arch} network, {cfg.data.width}x{cfg.data.height} input, {m.num_blocks} "
            f"encoder blocks x{m.width_multiplier:g} width, batch {t.batch_size}, lr "
            f"{t.learning_rate:g} ({t.lr_schedule}), {t.steps} steps, {t.precision}")


def intrinsics_on_test_drives(dataset_root: Path, predictor, meta: dict, test_entries) -> dict:
    """Table III figures of a synthetic dataset's test drives: per drive, the learned
    intrinsics (mean over its (t, t-1) pairs) against the truth with eq. 9's bound from the
    drive's ground-truth rotations; and ``mean``: per parameter, the drive average of
    ``learned``, ``gt``, ``rel_error``, ``bound_px`` and ``relative_bound``, and the least
    determined of the drives' verdicts (:mod:`st_monodepth.observability`).
    """
    import numpy as np
    from st_monodepth import evaluation, observability
    from st_monodepth.evaluation import protocols
    from st_monodepth.data import kitti
    dataset_root = Path(dataset_root)
    per_drive = {}
    for drive in sorted({e.drive for e in test_entries}):
        entries = [e for e in test_entries if e.drive == drive]
        rel = evaluation.relative_poses_from_absolute(
            kitti.read_poses(dataset_root / "gt" / drive / "poses.txt"))
        per_drive[drive] = protocols.evaluate_intrinsics(predictor, meta, dataset_root / "raw",
                                                         entries, gt_rotations=rel[:, :3, :3])
    mean = {}
    for k in ("fx", "fy", "x0", "y0"):
        vals = [r[k] for r in per_drive.values()]
        mean[k] = {q: float(np.mean([v[q] for v in vals]))
                   for q in ("learned", "gt", "rel_error", "bound_px", "relative_bound")}
        mean[k]["verdict"] = observability.weakest([v["verdict"] for v in vals])
    return {"per_drive": per_drive, "mean": mean}


# ============================================================================================
# Reports and output files
# ============================================================================================
@dataclass
class Report:
    """A Markdown report: title, protocol lines, then sections of text/tables. What is
    printed to stdout is exactly what is written to ``results/<stem>.md``."""
    title: str
    protocol: list[str] = field(default_factory=list)
    sections: list[tuple[str, str]] = field(default_factory=list)

    def add(self, heading: str, body: str) -> None:
        self.sections.append((heading, body.rstrip() + "\n"))

    def markdown(self) -> str:
        lines = [f"# {self.title}", "", "Protocol:", ""]
        lines += [f"- {p}" for p in self.protocol]
        text = "\n".join(lines) + "\n"
        for heading, body in self.sections:
            text += f"\n## {heading}\n\n{body}" if heading else f"\n{body}"
        return text


def latex_escape(text: str) -> str:
    repl = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
            "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
            "^": r"\textasciicircum{}", "±": r"$\pm$", "δ": r"$\delta$"}
    return "".join(repl.get(ch, ch) for ch in str(text))


def escaped_rows(rows: Sequence[dict], columns: Sequence[str]) -> list[dict]:
    """Rows with string cells LaTeX-escaped (numbers untouched), for format_latex_table(escape=False)."""
    return [{c: (latex_escape(r[c]) if isinstance(r.get(c), str) else r.get(c)) for c in columns}
            for r in rows]


def write_text(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, path)
    return path


def write_json(path: Path, obj: Any) -> Path:
    return write_text(path, json.dumps(_jsonable(obj), indent=2) + "\n")


def _jsonable(obj):
    import numpy as np
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items() if not str(k).startswith("_")}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, float) and not math.isfinite(obj):
        return str(obj)
    return obj


def finish(report: Report, results: Path, stem: str, files: Iterable[Path] = ()) -> list[Path]:
    """Write ``<results>/<stem>.md``, print the report and the list of written files."""
    md = write_text(results / f"{stem}.md", report.markdown())
    print(report.markdown())
    written = [md, *files]
    print("wrote: " + ", ".join(str(p) for p in written))
    return written


def fmt_pm(mean: float | None, std: float | None, spec: str = ".4f") -> str:
    if mean is None:
        return "-"
    if std is None:
        return format(mean, spec)
    return f"{format(mean, spec)} ± {format(std, spec)}"


def setup_matplotlib():
    """matplotlib with the non-interactive Agg backend (no display here or in CI)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def save_figure(fig, path: Path, dpi: int | None = None, tight: bool = True) -> Path:
    """Lay out (``tight``; not for a figure with a layout engine of its own), write
    (creating the folder) and close ``fig``; returns ``path``."""
    import matplotlib.pyplot as plt
    if tight:
        fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return Path(path)


def quiet_tensorflow() -> None:
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def run_cli(main) -> None:
    """The tools' error handling (:func:`st_monodepth.cli.run_main`)."""
    from st_monodepth.cli import run_main
    run_main(main)
