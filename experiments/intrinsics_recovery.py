#!/usr/bin/env python3
"""Do the intrinsics get there from a bad start? Three synthetic cameras, cpu preset.

    python experiments/intrinsics_recovery.py [--out results] [--data-root data]
        [--runs-dir runs/intrinsics_recovery] [--cameras kitti,wide,narrow] [--set k=v ...]

Each camera is a synthetic dataset made like ``tools/make_synthetic_kitti.py`` does (8 drives
x 150 frames at 512x128, 2 test drives, the ``drive`` motion profile) with its own scene seed
and focal length: ``kitti`` (KITTI's calibration scaled, fx = 0.58 W), ``wide`` (fx = 0.5 W)
and ``narrow`` (fx = 1.2 W); fy = fx and the principal point is KITTI's. The cpu preset
trains on each (combined network), with initial intrinsics drawn by the run's own seed from
ranges that start fx at least 30 % away from that camera's truth (``INIT``; the x0 range is
the preset's). Reported per camera: initial (the first logged batch mean, while the
intrinsics group is still frozen) -> learned (mean over the test drives' (t, t-1) pairs,
Table III protocol) -> truth, for fx, fy, x0, y0, with eq. 9's bound from the ground-truth
rotations and the training wall time. Written to ``results/intrinsics_recovery.{md,json}``.
Nothing here was tuned on these cameras: the recipe was chosen on the demo's dataset.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import run_main
from st_monodepth.config import INTRINSICS_NAMES

# camera -> (fx as a fraction of the width or None for KITTI's, scene seed, train seed,
# fx/W initial range). Initial ranges start >= 30 % from the truth: kitti 0.58 W -> +31..38 %,
# wide 0.5 W -> +44..60 %, narrow 1.2 W -> -33..-40 %.
CAMERAS = {
    "kitti": (None, 11, 101, (0.76, 0.80)),
    "wide": (0.5, 12, 102, (0.72, 0.80)),
    "narrow": (1.2, 13, 103, (0.72, 0.80)),
}
SIZE = dict(drives=8, frames=150, height=128, width=512, test_drives=2, val_drives=1,
            velodyne="test")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="results", help="folder for intrinsics_recovery.{md,json}")
    p.add_argument("--data-root", default="data", help="where the camera datasets are generated")
    p.add_argument("--runs-dir", default="runs/intrinsics_recovery")
    p.add_argument("--cameras", default=",".join(CAMERAS), help="comma-separated subset")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    return p.parse_args(argv)


def camera_dataset(name: str, data_root: Path, **generator) -> Path:
    """The camera's dataset under ``data_root`` (made once); ``generator`` sets further
    ``SyntheticConfig`` fields (the development cameras of results/motion_code_collapse)."""
    import os
    from st_monodepth.data.synthetic import SyntheticConfig
    fx_frac, scene_seed, _, _ = CAMERAS[name]
    cfg = SyntheticConfig(seed=scene_seed, workers=max(1, min(2, os.cpu_count() or 1)), **SIZE,
                          **generator)
    if fx_frac is not None:
        cfg.fx = cfg.fy = fx_frac * SIZE["width"]
    return C.ensure_synthetic("cpu", root=data_root, cfg=cfg, name=f"camera_{name}")


def camera_config(name: str, data_root: Path, overrides: list[str]):
    """The cpu preset with the camera's train seed and initial fx range, the cache under
    ``data_root``, then ``overrides`` (which win)."""
    from st_monodepth.config import Config
    _, _, train_seed, fx_range = CAMERAS[name]
    return Config.load("cpu").override(
        [f"train.seed={train_seed}", f"model.init_fx_range=[{fx_range[0]}, {fx_range[1]}]",
         f"data.cache={Path(data_root) / 'cache'}"] + list(overrides))


def run_camera(name: str, args) -> dict:
    from st_monodepth.data import kitti
    from st_monodepth.rundir import RunDir, read_jsonl
    train_seed = CAMERAS[name][2]
    root = camera_dataset(name, Path(args.data_root))
    cfg = camera_config(name, args.data_root, args.overrides)
    run_dir = Path(args.runs_dir) / name
    run, predictor, meta = C.train_and_export(run_dir, cfg, root)
    test = kitti.read_split(root / "splits" / "test_files.txt")
    intr = C.intrinsics_on_test_drives(root, predictor, meta, test)["mean"]
    records = read_jsonl(RunDir(run_dir / "run").metrics)
    return {"camera": name, "dataset": str(root), "train_seed": train_seed, "steps": run.steps,
            "train_s": C.training_seconds(run_dir / "run"), "reused": run.reused,
            **{n: {"initial": records[0][n], **intr[n]} for n in INTRINSICS_NAMES}}


def markdown(rows: list[dict], wall_s: float) -> str:
    lines = ["| camera | param | initial → learned → truth (px at 256×64) | initial error | "
             "learned error | eq. 9 bound (px) | verdict (GT rotations) | training |",
             "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        for n in INTRINSICS_NAMES:
            v = r[n]
            init_err = (v["initial"] - v["gt"]) / v["gt"]
            lines.append(
                f"| {r['camera']} | {n} | {v['initial']:.1f} → {v['learned']:.1f} → {v['gt']:.1f} "
                f"| {100 * init_err:+.0f} % | {100 * v['rel_error']:.1f} % | {v['bound_px']:.0f} | "
                f"{v['verdict']} | {r['steps']} steps, "
                f"{r['train_s'] / 60:.1f} min |")
    lines += ["", f"Wall time of the whole script: {wall_s / 60:.1f} min."]
    return "\n".join(lines) + "\n"


def main(argv=None):
    args = parse_args(argv)
    names = [c.strip() for c in args.cameras.split(",") if c.strip()]
    unknown = set(names) - set(CAMERAS)
    if unknown:
        raise ValueError(f"unknown camera(s) {sorted(unknown)}; cameras are {list(CAMERAS)}")
    t0 = time.perf_counter()
    rows = [run_camera(n, args) for n in names]
    wall = time.perf_counter() - t0
    report = C.Report(
        "Intrinsics from a bad start: three synthetic cameras (cpu preset)",
        protocol=["combined network, cpu preset (experiments/configs/cpu.yaml), one run per "
                  "camera with its own seed; learned = mean over the test drives' (t, t-1) "
                  "pairs; error = |learned - truth| / truth; bound: eq. 9 from the "
                  "ground-truth rotations",
                  f"commit {C.code_version()}; machine: {_machine()}"])
    report.add("Results", markdown(rows, wall))
    out = Path(args.out)
    C.write_json(out / "intrinsics_recovery.json", {"rows": rows, "wall_s": wall,
                                                          "overrides": args.overrides})
    C.write_text(out / "intrinsics_recovery.md", report.markdown())
    print(report.markdown())
    return 0


def _machine() -> str:
    import os
    import platform
    from st_monodepth.runtime import cpu_model
    return f"{cpu_model()}, {os.cpu_count()} cores, {platform.python_version()}"


if __name__ == "__main__":
    run_main(main)
