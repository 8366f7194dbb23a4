"""The data an experiment runs on: the synthetic default dataset (generated once, reused while
its ``meta.json`` matches) or KITTI raw/odometry roots with monodepth2's split lists.

Without ``--kitti-raw`` every script runs on the project's synthetic KITTI-layout dataset
(:mod:`st_monodepth.data.synthetic`), generated once into ``<data-root>/synthetic_<scale>/``
with :func:`default_synthetic` and reused while its ``meta.json`` matches that config
(``--synthetic DIR`` uses another generated dataset). With ``--kitti-raw DIR`` (a KITTI raw
root: ``DIR/2011_09_26/...``) the training, validation and test lists are monodepth2's split
files, which a KITTI user has from a monodepth2 checkout:

* ``--train-split`` (default ``<splits>/eigen_zhou/train_files.txt``),
* ``--val-split`` (default ``<splits>/eigen_zhou/val_files.txt``, if present),
* ``--test-split`` (default ``<splits>/eigen/test_files.txt``, the 697 Eigen test images),

where ``<splits>`` is ``--splits-dir``, else ``$ST_KITTI_SPLITS``, else the first of
``<kitti-raw>/../splits`` and ``<kitti-raw>/splits`` that exists. ``--kitti-odom DIR`` is a
KITTI odometry root (``sequences/NN/image_2``, ``poses/NN.txt``) for Table II.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .args import SCALES


def default_synthetic(scale: str = "cpu"):
    """The synthetic dataset an experiment at ``scale`` runs on when no KITTI is given.

    cpu: 10 drives x 150 frames at 512x128 (4 test drives with simulated Velodyne scans, which
    are also the 4 odometry sequences of Table II, as KITTI's 00/04/05/07; 1 validation drive;
    5 training drives) - about a minute to render on two cores. paper: 24 drives x 200 frames at 832x256 (KITTI's aspect ratio;
    4 test drives = 800 test images, about the Eigen test set's 697; 18 training drives, so
    the intrinsics study can give each of its 10 models its own drive).
    Velodyne scans are written for the test drives only (a 100 deg HDL-64E scan is ~0.5 MB a
    frame); the train-set-mean baseline then averages the dense synthetic GT of the training
    drives instead (table1.py says so in its output).
    """
    from st_monodepth.data.synthetic import SyntheticConfig
    workers = max(1, min(2, os.cpu_count() or 1))
    if scale == "cpu":
        return SyntheticConfig(drives=10, frames=150, height=128, width=512, test_drives=4,
                               val_drives=1, velodyne="test", seed=0, workers=workers)
    if scale == "paper":
        return SyntheticConfig(drives=24, frames=200, height=256, width=832, test_drives=4,
                               val_drives=2, velodyne="test", seed=0, workers=workers)
    raise ValueError(f"scale must be one of {SCALES}, got {scale!r}")


# Fields that do not change the generated content (only how fast it is rendered).
_SYNTHETIC_NON_CONTENT = ("workers",)
# Fields the generator gained after datasets had been written. At their default they generate
# what it wrote before, so there they stay out of a dataset's identity: an older dataset,
# whose meta.json lacks them, and a new one of the same content then match (and keep their
# training runs).
_SYNTHETIC_ADDED_LATER = ("speed_variation", "turn_slowdown")


def synthetic_identity(config_dict: dict) -> dict:
    from st_monodepth.data.synthetic import SyntheticConfig
    at_default = {f.name: f.default for f in dataclasses.fields(SyntheticConfig)
                  if f.name in _SYNTHETIC_ADDED_LATER}
    return {k: v for k, v in config_dict.items()
            if k not in _SYNTHETIC_NON_CONTENT and not (k in at_default and v == at_default[k])}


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
    want = synthetic_identity(resolve_config(cfg).to_dict())
    return synthetic_identity(meta.get("config", {})) == want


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


def file_digest(path: Path | None) -> str:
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
        fp = json.dumps(synthetic_identity(meta.get("config", {})), sort_keys=True)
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
    fp = "|".join([str(raw), file_digest(train), file_digest(val), str(odom)])
    return Data("kitti", raw, train, val, test, odom, None, None,
                hashlib.sha1(fp.encode()).hexdigest()[:12])
