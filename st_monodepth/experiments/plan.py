"""``--dry-run`` of the experiment scripts: check the dataset against the split lists with the
training readers, then print the runs a script would train and how long they would take.

Meant for ``SCALE=paper KITTI_RAW=... KITTI_ODOM=...`` before a long GPU job: every missing
file is named by the same readers (and in the same words) as training and evaluation would,
but all of them at once instead of the first one. The time estimate is the number of steps
times the step time that ``make bench`` measured for the run's arch, precision and input
size (``results/bench.json``); without a matching bench figure the plan says so.
"""
from __future__ import annotations

import copy
import json
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from .data import Data

# How many missing files of one kind are listed before "... and N more".
SHOW = 5


@dataclass
class PlannedRun:
    what: str                   # e.g. "combined", "intrinsics 2011_09_28_drive_0001_sync"
    cfg: object                 # its Config
    run_dir: Path | None = None
    exists: str = ""            # "finished" / "partial (step N)" / "" (to train)


def planned_model_runs(args, cfg, data: Data, archs=None) -> list[PlannedRun]:
    """What :func:`~st_monodepth.experiments.runs.model_runs` would train (``--run`` given:
    nothing)."""
    from ..config import ARCHS
    from .runs import run_dir_for
    if getattr(args, "run", None) is not None or data.train_split is None:
        return []
    out = []
    for arch in archs or ARCHS:
        c = copy.deepcopy(cfg).override([f"model.arch={arch}"])   # override() is in place
        out.append(PlannedRun(arch, c, run_dir_for(args, data, c, arch, data.train_split)))
    return out


def check_layout(data: Data, src_offsets, need_test: bool = True,
                 odometry: list[str] | None = None) -> list[str]:
    """Problems of ``data`` (empty: it is complete) for training with ``src_offsets``,
    evaluating depth on the test split and odometry on ``odometry`` sequences.

    Uses :class:`~st_monodepth.data.kitti.RawDataset` with ``skip_unreadable`` so that every
    missing folder or image is collected with the reader's own message rather than the
    first one raised; samples without temporal neighbours are reported as training would
    drop them (a warning there, a note here)."""
    from ..data import kitti
    problems: list[str] = []
    if data.raw_root is not None:
        for name, split in (("train", data.train_split), ("val", data.val_split),
                            ("test", data.test_split if need_test else None)):
            if split is None:
                continue
            try:
                entries = kitti.read_split(split)
                ds = kitti.RawDataset(data.raw_root, entries,
                                      src_offsets if name != "test" else (-1,),
                                      skip_unreadable=True)
            except kitti.KittiDataError as e:
                problems.append(f"{name} split {split}: {e}")
                continue
            missing = [detail for _, detail in ds.skipped]
            if missing:
                problems.append(f"{name} split {split}: {len(missing)} of {len(entries)} lines "
                                "cannot be read: " + _first(missing))
            if ds.stats["missing_neighbours"] and name != "test":
                problems.append(f"note: {name} split {split}: {ds.stats['missing_neighbours']} "
                                f"lines have no frame at offsets {tuple(src_offsets)} and would "
                                "be dropped (as training does, with a warning)")
            if name == "test":
                scans = [str(kitti.velodyne_path(data.raw_root, e.date, e.drive, e.frame))
                         for e in entries]
                gone = [p for p in scans if not Path(p).is_file()]
                if gone:
                    problems.append(f"test split {split}: {len(gone)} of {len(scans)} Velodyne "
                                    "scans (the depth GT) are missing: " + _first(gone))
    for seq in odometry or []:
        try:
            s = kitti.OdometrySequence(data.odom_root, seq)
            n = len(s)
            s.poses
            first = s.image_path(2, 0)
            if n == 0 or not Path(first).is_file():
                problems.append(f"odometry sequence {seq}: no image_2 frames ({first})")
        except (kitti.KittiDataError, OSError, ValueError) as e:
            problems.append(f"odometry sequence {seq}: {e}")
    return problems


def _first(items: list[str]) -> str:
    more = f" ... and {len(items) - SHOW} more" if len(items) > SHOW else ""
    return "; ".join(items[:SHOW]) + more


def bench_step_seconds(bench: Path) -> dict[tuple[str, str, int, int], float]:
    """``{(arch, precision, height, width): median s/step}`` from ``make bench``'s JSON
    (empty when there is none)."""
    if not bench.is_file():
        return {}
    report = json.loads(bench.read_text())
    return {(r["arch"], r["precision"], int(r["height"]), int(r["width"])): float(r["step_s"])
            for r in report.get("train", [])}


def estimate(run: PlannedRun, steps_s: dict, bench: Path) -> tuple[float | None, str]:
    """``(seconds, how)`` for one run from the bench's step time of the same arch, precision
    and size."""
    from ..runtime import resolve_precision
    c = run.cfg
    precision = resolve_precision(c.train.precision)
    key = (c.model.arch, precision, c.data.height, c.data.width)
    if key not in steps_s:
        return None, (f"no bench figure for {key[0]}/{precision} at {key[3]}x{key[2]} in "
                      f"{bench} (run `make bench` on the machine that will train)")
    s = steps_s[key]
    return s * c.train.steps, f"{c.train.steps} steps x {s:.3f} s/step (bench, this machine)"


def dry_run(script: str, args, data: Data, runs: list[PlannedRun], src_offsets,
            need_test: bool = True, odometry: list[str] | None = None,
            out: Callable[[str], None] = print) -> int:
    """Print the layout check and the plan; 0 when the data is complete, 1 otherwise."""
    from .runs import latest_checkpoint_step
    bench = Path(args.bench)
    out(f"{script} --dry-run on {data.description()}")
    problems = check_layout(data, src_offsets, need_test, odometry)
    errors = [p for p in problems if not p.startswith("note:")]
    for p in problems:
        out(f"  {'!' if p in errors else '-'} {p}")
    if not problems:
        out("  data: complete for these splits")
    steps_s = bench_step_seconds(bench)
    total, unknown = 0.0, 0
    out(f"planned runs ({len(runs)}):")
    for r in runs:
        state = ""
        if r.run_dir is not None and r.run_dir.is_dir():
            step = latest_checkpoint_step(r.run_dir)
            state = (" - finished, reused" if step >= r.cfg.train.steps else
                     f" - partial (step {step}), resumed" if step else "")
        secs, how = estimate(r, steps_s, bench)
        if secs is None:
            unknown += 1
        elif "reused" not in state:
            total += secs
        eta = f"~{secs / 3600:.1f} h" if secs is not None else "time unknown"
        out(f"  {r.what}: {r.cfg.model.arch}, {r.cfg.data.width}x{r.cfg.data.height}, "
            f"batch {r.cfg.train.batch_size}, {eta} ({how}){state}"
            + (f"\n    -> {r.run_dir}" if r.run_dir else ""))
    out(f"estimated training time: ~{total / 3600:.1f} h"
        + (f" plus {unknown} run(s) without a bench figure" if unknown else ""))
    if errors:
        print(f"{script} --dry-run: the data is incomplete ({len(errors)} problem(s) above)",
              file=sys.stderr)
    return 1 if errors else 0
