# How often does the pose head collapse? One short cpu-preset run per (camera, training seed),
# the development cameras trained like dev_cameras.py's (and "demo": the demo's dataset with
# the preset's own initial draw), then each run's per-step rotation spread as the trainer logs
# it (sqrt of metrics.jsonl's rotation_spread_ms, rad over a batch's pairs).
#   .venv/bin/python results/motion_code_collapse/collapse_rate.py --cameras narrow_dev,demo \
#       --seeds 303,1,2 --runs-dir runs/collapse_rate [--steps 400] [--set k=v ...] [--json F]
# Verdict from the largest spread logged in a run's last 100 steps: "alive" from 5e-4 rad,
# "collapsed" below 1e-5, "in between" otherwise. Of this folder's 28 runs of 400 steps
# (collapse_rate_log.json), the live ones ended at 6e-4 to 2e-2 and the collapsed ones below
# 7e-6, and three in between (6e-5 to 5e-4). A live head ends near 1e-2; the trainer's own
# collapse warning is at 1e-8. Finished runs are reused (same config and data), so a sweep
# can be extended seed by seed.
import argparse
import importlib.util
import json
import math
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
spec = importlib.util.spec_from_file_location("dev_cameras", HERE / "dev_cameras.py")
dev = importlib.util.module_from_spec(spec)
spec.loader.exec_module(dev)
C = dev.recovery.C
ALIVE_RAD, COLLAPSED_RAD = 5e-4, 1e-5
LAST_STEPS = 100


def spreads(run_dir: Path) -> dict[int, float]:
    from st_monodepth.rundir import RunDir, read_jsonl
    return {r["step"]: math.sqrt(max(r["rotation_spread_ms"], 0.0))
            for r in read_jsonl(RunDir(run_dir).metrics) if "rotation_spread_ms" in r}


def train(camera: str, seed: int, args) -> Path:
    from st_monodepth.config import Config
    root = Path(args.data_root)
    overrides = [f"train.steps={args.steps}", *args.overrides, f"train.seed={seed}"]
    if camera == "demo":
        dataset = C.ensure_synthetic("cpu", root=root)
        cfg = Config.load("cpu").override([f"data.cache={root / 'cache'}", *overrides])
    else:
        dataset = dev.camera_dataset(camera, root)
        cfg = dev.recovery.camera_config(camera, root, overrides)
    run_dir = Path(args.runs_dir) / f"{camera}_seed{seed}"
    C.train_or_reuse(run_dir, cfg, dataset / "raw", dataset / "splits" / "train_files.txt",
                     progress=False)
    return run_dir


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--cameras", required=True,
                   help=f"comma-separated, of {', '.join(['demo', *dev.CAMERAS])}")
    p.add_argument("--seeds", required=True, help="comma-separated training seeds")
    p.add_argument("--runs-dir", required=True)
    p.add_argument("--data-root", default="data")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--set", dest="overrides", action="append", default=[],
                   metavar="SECTION.KEY=VALUE")
    p.add_argument("--json", help="write every run's logged spreads here")
    args = p.parse_args(argv)
    cameras, seeds = args.cameras.split(","), [int(s) for s in args.seeds.split(",")]
    unknown = set(cameras) - {"demo", *dev.CAMERAS}
    if unknown:
        p.error(f"unknown camera(s) {sorted(unknown)}")
    rows = []
    for camera in cameras:
        for seed in seeds:
            series = spreads(train(camera, seed, args))
            last = max(series)
            tail = max(v for s, v in series.items() if s > last - LAST_STEPS)
            verdict = ("alive" if tail >= ALIVE_RAD else
                       "collapsed" if tail < COLLAPSED_RAD else "in between")
            rows.append({"camera": camera, "seed": seed, "verdict": verdict,
                         "last_steps_max_rad": tail, "spread_rad": series})
            print(f"{camera} seed {seed}: {verdict} (largest spread of steps "
                  f"{max(1, last - LAST_STEPS + 1)}-{last}: {tail:.1e} rad)", flush=True)
    for camera in cameras:
        mine = [r for r in rows if r["camera"] == camera]
        print(f"{camera}: " + ", ".join(
            f"{v} {[r['seed'] for r in mine if r['verdict'] == v]}"
            for v in ("alive", "in between", "collapsed")))
    if args.json:
        Path(args.json).write_text(json.dumps(
            {"steps": args.steps, "overrides": args.overrides, "alive_rad": ALIVE_RAD,
             "collapsed_rad": COLLAPSED_RAD, "runs": rows}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
