#!/usr/bin/env python3
"""Intrinsics against training wall time, for one or more runs (issue: time to learn).

    python experiments/time_to_learn.py --run LABEL=RUN_DIR [--run LABEL=RUN_DIR ...] \\
        --out results/time_to_learn.png [--json results/time_to_learn.json]

For each run it reads ``RUN/metrics.jsonl`` and plots the relative error of fx and x0 against
the ground truth the pipeline logs next to them (never used by the loss): the running mean
that export stores (``*_ema``), and the per-step batch mean faintly behind it. The JSON holds
the same curves and, per run, the first step (and minute) from which the running mean stays
within 3 % and 5 %.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import run_main

NAMES = ("fx", "x0")


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", action="append", required=True, metavar="LABEL=RUN_DIR")
    p.add_argument("--out", required=True, help="PNG to write")
    p.add_argument("--json", help="curves and convergence steps as JSON")
    p.add_argument("--x", choices=("minutes", "step"), default="minutes",
                   help="x axis: training wall time (only comparable between runs that had the "
                        "machine to themselves) or training step")
    return p.parse_args(argv)


def curves(run_dir: Path) -> dict:
    from st_monodepth.rundir import RunDir, read_jsonl
    metrics = RunDir(run_dir).metrics
    records = [r for r in read_jsonl(metrics) if "fx_gt" in r]
    if not records:
        raise ValueError(f"{metrics} has no logged intrinsics")
    out = {"step": [r["step"] for r in records], "minutes": [r["time_s"] / 60 for r in records]}
    for n in NAMES:
        gt = [r[f"{n}_gt"] for r in records]
        out[f"{n}_rel"] = [(r[n] - g) / g for r, g in zip(records, gt)]
        if f"{n}_ema" in records[0]:
            out[f"{n}_ema_rel"] = [(r[f"{n}_ema"] - g) / g for r, g in zip(records, gt)]
        for tol in (0.03, 0.05):
            step, t = C.first_step_staying_within(records, n, tol)
            out[f"{n}_within_{int(tol * 100)}pct"] = {
                "step": step, "minutes": None if t is None else t / 60}
    return out


def main(argv=None):
    args = parse_args(argv)
    runs = {}
    for item in args.run:
        if "=" not in item:
            raise SystemExit(f"--run {item!r}: expected LABEL=RUN_DIR")
        label, path = item.split("=", 1)
        runs[label] = curves(Path(path))
    plt = C.setup_matplotlib()
    fig, axes = plt.subplots(1, len(NAMES), figsize=(10, 3.6), sharex=True)
    for ax, n in zip(axes, NAMES):
        for label, c in runs.items():
            x = c["minutes"] if args.x == "minutes" else c["step"]
            line, = ax.plot(x, [100 * v for v in c.get(f"{n}_ema_rel", c[f"{n}_rel"])],
                            label=label)
            ax.plot(x, [100 * v for v in c[f"{n}_rel"]], color=line.get_color(),
                    alpha=0.2, linewidth=0.8)
        for y in (-3, 3):
            ax.axhline(y, color="k", linestyle=":", linewidth=0.8)
        ax.set_xlabel("training wall time (min)" if args.x == "minutes" else "training step")
        ax.set_ylabel(f"{n} error vs ground truth (%)")
        ax.set_title(f"{n}: running mean (batch means faint)", fontsize=9)
        ax.legend(fontsize=8)
    C.save_figure(fig, Path(args.out), dpi=110)
    if args.json:
        Path(args.json).write_text(json.dumps(runs, indent=1) + "\n")
    for label, c in runs.items():
        print(label, {k: v for k, v in c.items() if "within" in k})
    return 0


if __name__ == "__main__":
    run_main(main)
