# Collects this folder's narrow_steps.json from the runs of README.md: per run, the running
# mean of fx and x0 (what export stores) every 300 steps, the largest rotation spread of the
# last 100 logged steps, and the held-out figures of the run's intrinsics_recovery.json.
#   .venv/bin/python results/narrow_steps/collect.py CAMERA=RUN_DIR=RECOVERY_JSON ... --out F
import argparse
import json
import math
from pathlib import Path

from st_monodepth.rundir import RunDir, read_jsonl


def collect(run_dir: Path, recovery_json: Path, camera: str) -> dict:
    records = read_jsonl(RunDir(run_dir).metrics)
    logged = [r for r in records if "fx_ema" in r]
    last = logged[-1]["step"]
    spreads = [math.sqrt(max(r["rotation_spread_ms"], 0.0)) for r in records
               if "rotation_spread_ms" in r and r["step"] > last - 100]
    row = next(r for r in json.loads(recovery_json.read_text())["rows"]
               if r["camera"] == camera)
    return {"run": str(run_dir), "steps": last, "train_s": row["train_s"],
            "fx_gt": logged[-1]["fx_gt"], "x0_gt": logged[-1]["x0_gt"],
            "path_every_300_steps": {r["step"]: {"fx": round(r["fx_ema"], 1),
                                                 "x0": round(r["x0_ema"], 1)}
                                     for r in logged if r["step"] % 300 == 0},
            "max_spread_last_100_steps_rad": max(spreads),
            "held_out": {n: {k: row[n][k] for k in ("initial", "learned", "gt", "rel_error")}
                         for n in ("fx", "fy", "x0", "y0")}}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("runs", nargs="+", metavar="CAMERA=RUN_DIR=RECOVERY_JSON")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    out = {}
    for spec in args.runs:
        camera, run_dir, recovery = spec.split("=")
        out[camera] = collect(Path(run_dir), Path(recovery), camera)
    Path(args.out).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
