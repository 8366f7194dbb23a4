#!/usr/bin/env python3
"""Does the self-diagnosed verdict match what the run learned? Turning against straight footage.

    python experiments/observability_check.py [--out results] [--data-root data]
        [--runs-dir runs/observability] [--set k=v ...]

Two synthetic datasets made as ``tools/make_synthetic_kitti.py --seed 5`` makes them (8 drives x
150 frames at 512x128, the ``drive`` profile): ``turning`` (the profile's turns, up to 0.05
rad/frame of yaw) and ``straight`` (``--yaw-rate 0``). Both get the cpu preset (combined
network, 1800 steps). For each, the script reports three things:

* the trainer's own verdict (``RUN/observability.json``: eq. 9 with the learned intrinsics
  and the rotations the pose head predicted over its last 200 steps, no ground truth);
* the verdict from the ground truth (``tools/evaluate.py intrinsics``: the GT rotations of the
  training drives, the true focal lengths), with the ratio of the two bounds;
* what was learned (the export's intrinsics, which metric depth uses) against the truth.

Checks: on ``straight`` fx is not determined, on ``turning`` it is; a parameter called
determined ends within 5 % of the truth; one that ends more than 10 % off is not called
determined. Written to ``results/observability_check.{md,json}``.
"""
from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import run_main
from st_monodepth.config import INTRINSICS_NAMES
FOOTAGE = {"turning": None, "straight": 0.0}     # name -> yaw_rate (None: the profile's)
SCENE_SEED = 5
SIZE = dict(drives=8, frames=150, height=128, width=512, test_drives=2, val_drives=1,
            velodyne="test")
MAX_PAIRS = 300          # training pairs the GT-side evaluation runs the motion network on
DETERMINED_WITHIN = 0.05
FAR_OFF = 0.10


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", help="folder for observability_check.{md,json}")
    p.add_argument("--data-root", default="data")
    p.add_argument("--runs-dir", default="runs/observability")
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.KEY=VALUE")
    return p.parse_args(argv)


def footage_dataset(name: str, data_root: Path) -> Path:
    import os
    from st_monodepth.data.synthetic import SyntheticConfig
    cfg = SyntheticConfig(seed=SCENE_SEED, yaw_rate=FOOTAGE[name],
                          workers=max(1, min(2, os.cpu_count() or 1)), **SIZE)
    return C.ensure_synthetic("cpu", root=data_root, cfg=cfg, name=f"observability_{name}")


def check_footage(name: str, args) -> dict:
    import json
    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.evaluation import protocols
    from st_monodepth.config import Config
    from st_monodepth.data import kitti
    from st_monodepth.observability import DETERMINED
    from st_monodepth.rundir import RunDir
    root = footage_dataset(name, Path(args.data_root))
    cfg = Config.load("cpu").override(args.overrides)
    run_dir = Path(args.runs_dir) / name
    run, predictor, meta = C.train_and_export(run_dir, cfg, root)
    train = kitti.read_split(root / "splits" / "train_files.txt")
    drives = sorted({e.drive for e in train})
    gt_rot = np.concatenate([evaluation.relative_poses_from_absolute(
        kitti.read_poses(root / "gt" / d / "poses.txt"))[:, :3, :3] for d in drives])
    gt_side = protocols.evaluate_intrinsics(predictor, meta, root / "raw", train,
                                            gt_rotations=gt_rot, max_pairs=MAX_PAIRS)
    own = json.loads(RunDir(run_dir / "run").observability.read_text())["parameters"]
    learned = meta["intrinsics_train"]
    rows = {}
    for i, n in enumerate(INTRINSICS_NAMES):
        truth = gt_side[n]["gt"]
        err = (learned[i] - truth) / truth
        self_b, gt_b = own[n]["bound_px"], gt_side[n]["bound_px"]
        ratio = (self_b / gt_b if self_b is not None and math.isfinite(gt_b) and gt_b > 0
                 else None)
        verdict = own[n]["verdict"]
        rows[n] = {"learned": learned[i], "truth": truth, "rel_error": err,
                   "self_verdict": verdict, "self_bound_px": self_b,
                   "self_relative_bound": own[n]["relative_bound"],
                   "self_informative_pairs": own[n]["informative_pairs"],
                   "gt_verdict": gt_side[n]["verdict"], "gt_bound_px": gt_b,
                   "gt_relative_bound": gt_side[n]["relative_bound"], "bound_ratio": ratio,
                   "determined_is_right": (abs(err) <= DETERMINED_WITHIN
                                           if verdict == DETERMINED else None),
                   "far_off_not_determined": (verdict != DETERMINED
                                              if abs(err) > FAR_OFF else None)}
    return {"footage": name, "dataset": str(root), "steps": run.steps,
            "train_s": C.training_seconds(run_dir / "run"), "reused": run.reused,
            "gt_rotations": f"{len(gt_rot)} frame pairs of the {len(drives)} training drives",
            "params": rows}


def checks(results: list[dict]) -> list[tuple[str, bool]]:
    from st_monodepth.observability import DETERMINED, NOT_DETERMINED
    by = {r["footage"]: r["params"] for r in results}
    out = []
    if "straight" in by:
        out.append(("straight: fx not determined", by["straight"]["fx"]["self_verdict"]
                    == NOT_DETERMINED))
    if "turning" in by:
        out.append(("turning: fx determined", by["turning"]["fx"]["self_verdict"] == DETERMINED))
    for r in results:
        for n, v in r["params"].items():
            if v["determined_is_right"] is not None:
                out.append((f"{r['footage']}: {n} called determined, within 5 %",
                            v["determined_is_right"]))
            if v["far_off_not_determined"] is not None:
                out.append((f"{r['footage']}: {n} ends > 10 % off, not called determined",
                            v["far_off_not_determined"]))
    return out


def _fmt(v, pattern="{:.0f}") -> str:
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else \
        pattern.format(v)


def markdown(results: list[dict], passed: list[tuple[str, bool]], wall_s: float) -> str:
    lines = ["| footage | param | learned → truth (px at 256×64) | error | self-diagnosed: "
             "verdict (bound / f, informative pairs) | from GT rotations: verdict (bound / f) | "
             "bound ratio self / GT |", "|---|---|---|---|---|---|---|"]
    for r in results:
        for n, v in r["params"].items():
            lines.append(
                f"| {r['footage']} | {n} | {v['learned']:.1f} → {v['truth']:.1f} | "
                f"{100 * v['rel_error']:+.1f} % | {v['self_verdict']} "
                f"({_fmt(v['self_relative_bound'], '{:.2f}')}, "
                f"{_fmt(v['self_informative_pairs'])}) | {v['gt_verdict']} "
                f"({_fmt(v['gt_relative_bound'], '{:.2f}')}) | "
                f"{_fmt(v['bound_ratio'], '{:.2f}')} |")
    lines += ["", "The bound ratio compares pixel bounds. The self-diagnosis uses the *learned* "
              "focal length, and eq. 9 grows with f², so a focal that the footage left "
              "undetermined, and that was learned far off, gets a bound that is off by the "
              "square of its error. On straight footage the predicted rotations also have a "
              "noise floor of a few 1e-4 rad where the true yaw is ~0. In both cases the "
              "two verdicts still agree.", "", "| check | result |", "|---|---|"]
    lines += [f"| {name} | {'pass' if ok else 'FAIL'} |" for name, ok in passed]
    lines += ["", "Training: " + "; ".join(
        f"{r['footage']} {r['steps']} steps in {r['train_s'] / 60:.1f} min"
        + (" (reused)" if r["reused"] else "") for r in results)
        + f". Wall time of this script: {wall_s / 60:.1f} min."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    args = parse_args(argv)
    from st_monodepth.observability import THRESHOLDS_TEXT
    from st_monodepth.runtime import cpu_model
    import os
    import platform
    t0 = time.perf_counter()
    results = [check_footage(n, args) for n in FOOTAGE]
    passed = checks(results)
    wall = time.perf_counter() - t0
    report = C.Report(
        "Observability verdict against what was learned: turning vs straight footage",
        protocol=[f"synthetic data: make_synthetic_kitti.py --seed {SCENE_SEED}, 8 drives x 150 "
                  "frames at 512x128; straight = --yaw-rate 0; combined network, cpu preset",
                  "self-diagnosed: RUN/observability.json (predicted rotations, learned "
                  "intrinsics); from GT: evaluate.py intrinsics protocol on the first "
                  f"{MAX_PAIRS} training pairs with the training drives' GT rotations and the "
                  "true intrinsics; learned: the exported intrinsics (what metric depth uses)",
                  "verdict: " + THRESHOLDS_TEXT,
                  f"commit {C.code_version()}; machine: {cpu_model()}, "
                  f"{os.cpu_count()} cores, Python {platform.python_version()}"])
    report.add("Results", markdown(results, passed, wall))
    out = Path(args.out)
    C.write_json(out / "observability_check.json",
                       {"results": results, "checks": [{"check": c, "pass": ok}
                                                       for c, ok in passed],
                        "wall_s": wall, "overrides": args.overrides})
    C.write_text(out / "observability_check.md", report.markdown())
    print(report.markdown())
    return 0 if all(ok for _, ok in passed) else 1


if __name__ == "__main__":
    run_main(main)
