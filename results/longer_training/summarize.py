"""The decision rule's figures (decision_rule.txt) from demo summaries.

    python results/longer_training/summarize.py BASELINE_GLOB CANDIDATE_GLOB [...]

Each glob matches ``summary.json`` files written by ``experiments/demo.py``. Prints one JSON
object: per arm, each seed's Abs Rel (x the train-set-mean baseline), mean t_ate over the
test drives (m), fx and x0 errors (%), training time (min), and the arm's means and the count
of seeds with fx and x0 both within 3 %.
"""
import glob
import json
import re
import sys


def seed_row(path: str) -> dict:
    d = json.load(open(path))
    t_ate = [v["t_ate"] for v in d["odometry"].values()]
    return {"file": path,
            # "RUN - combined, 2400 steps, seed 0, trained now in 657 s"
            "seed": int(re.search(r"seed (\d+)", d["run"])[1]),
            "abs_rel_x": round(d["abs_rel_over_baseline"], 4),
            "t_ate_mean_m": round(sum(t_ate) / len(t_ate), 3),
            "fx_err_pct": round(100 * d["intrinsics"]["fx"]["rel_error"], 2),
            "x0_err_pct": round(100 * d["intrinsics"]["x0"]["rel_error"], 2),
            "train_min": round(d["timings_s"]["train_s"] / 60, 2),
            "steps": d["steps"]}


def arm(pattern: str) -> dict:
    rows = [seed_row(p) for p in sorted(glob.glob(pattern))]
    n = len(rows)
    mean = lambda k: round(sum(r[k] for r in rows) / n, 4) if n else None
    return {"pattern": pattern, "n": n, "rows": rows,
            "mean_abs_rel_x": mean("abs_rel_x"), "mean_t_ate_m": mean("t_ate_mean_m"),
            "fx_and_x0_within_3pct": sum(r["fx_err_pct"] <= 3 and r["x0_err_pct"] <= 3
                                         for r in rows)}


print(json.dumps([arm(p) for p in sys.argv[1:]], indent=1))
