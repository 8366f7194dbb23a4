#!/usr/bin/env python3
"""Intrinsics and depth error against training wall time, for one or more runs (issue: time
to learn).

    python experiments/time_to_learn.py --run LABEL=RUN_DIR [--run LABEL=RUN_DIR ...] \\
        --out results/time_to_learn.png [--json results/time_to_learn.json] \\
        [--depth-data data/synthetic_cpu]

For each run it reads ``RUN/metrics.jsonl`` and plots the relative error of fx and x0 against
the ground truth the pipeline logs next to them (never used by the loss): the running mean
that export stores (``*_ema``), and the per-step batch mean faintly behind it. With
``--depth-data`` (a synthetic dataset folder: ``raw/``, ``splits/``) every checkpoint kept in
``RUN/checkpoints`` is also scored on that dataset's held-out test drives (metric Abs Rel, no
median scaling, as a multiple of the Train Set Mean baseline's), placed at the wall time the
run had reached at that step; train with ``train.checkpoint_every`` small and
``train.keep_checkpoints`` large enough to keep them all. The JSON holds the same curves and,
per run, the first step (and minute) from which the running mean stays within 3 % and 5 %.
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
    p.add_argument("--depth-data", metavar="DATASET",
                   help="synthetic dataset folder whose test drives score each kept checkpoint")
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


def minutes_at(records: list[dict], step: int) -> float:
    """Training minutes logged at ``step`` (the last logged step at or before it)."""
    before = [r for r in records if r["step"] <= step]
    if not before:
        raise ValueError(f"no logged step at or before {step}")
    return before[-1]["time_s"] / 60


def depth_curve(run_dir: Path, dataset: Path, baseline_abs_rel: float) -> dict:
    """Metric Abs Rel of every kept checkpoint of ``run_dir`` on ``dataset``'s test drives."""
    import keras
    from st_monodepth.checkpoints import checkpoint_prefixes, checkpoint_step
    from st_monodepth.data import kitti
    from st_monodepth.evaluation import protocols
    from st_monodepth.export import load_predictor
    from st_monodepth.rundir import RunDir, read_jsonl
    run = RunDir(run_dir)
    prefixes = checkpoint_prefixes(run.checkpoints)
    if not prefixes:
        raise ValueError(f"{run.checkpoints} has no checkpoints to score")
    records = [r for r in read_jsonl(run.metrics) if "time_s" in r]
    test = kitti.read_split(dataset / "splits" / "test_files.txt")
    out = {"baseline_abs_rel": baseline_abs_rel, "step": [], "minutes": [], "abs_rel": [],
           "abs_rel_over_baseline": []}
    for prefix in prefixes:
        step = checkpoint_step(prefix)
        predictor, meta = load_predictor(run=run_dir, checkpoint=prefix)
        abs_rel = protocols.evaluate_depth(predictor, meta, dataset / "raw", test)["abs_rel"]
        out["step"].append(step)
        out["minutes"].append(minutes_at(records, step))
        out["abs_rel"].append(abs_rel)
        out["abs_rel_over_baseline"].append(abs_rel / baseline_abs_rel)
        print(f"{run_dir} step {step}: Abs Rel {abs_rel:.3f} "
              f"({abs_rel / baseline_abs_rel:.2f}x the baseline)", flush=True)
        keras.backend.clear_session()   # one model per checkpoint would otherwise pile up
    return out


def main(argv=None):
    args = parse_args(argv)
    runs, run_dirs = {}, {}
    for item in args.run:
        if "=" not in item:
            raise SystemExit(f"--run {item!r}: expected LABEL=RUN_DIR")
        label, path = item.split("=", 1)
        run_dirs[label] = Path(path)
        runs[label] = curves(run_dirs[label])
    panels = list(NAMES)
    if args.depth_data:
        from st_monodepth.data import kitti
        dataset = Path(args.depth_data)
        splits = dataset / "splits"
        baseline = C.train_mean_row(dataset, kitti.read_split(splits / "train_files.txt"),
                                    kitti.read_split(splits / "test_files.txt"))["abs_rel"]
        for label, run_dir in run_dirs.items():
            runs[label]["depth"] = depth_curve(run_dir, dataset, baseline)
        panels.append("depth")
    plt = C.setup_matplotlib()
    fig, axes = plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.6), sharex=True)
    # The curves' keys are the --x choices themselves.
    xlabel = "training wall time (min)" if args.x == "minutes" else "training step"
    if "depth" in panels:
        ax = axes[-1]
        for label, c in runs.items():
            d = c["depth"]
            ax.plot(d[args.x], d["abs_rel_over_baseline"], marker="o", label=label)
        ax.axhline(0.35, color="k", linestyle=":", linewidth=0.8)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("depth Abs Rel / Train Set Mean's")
        ax.set_title("held-out depth, metric (checkpoints)", fontsize=9)
        ax.legend(fontsize=8)
    for ax, n in zip(axes, NAMES):
        for label, c in runs.items():
            x = c[args.x]
            line, = ax.plot(x, [100 * v for v in c.get(f"{n}_ema_rel", c[f"{n}_rel"])],
                            label=label)
            ax.plot(x, [100 * v for v in c[f"{n}_rel"]], color=line.get_color(),
                    alpha=0.2, linewidth=0.8)
        for y in (-3, 3):
            ax.axhline(y, color="k", linestyle=":", linewidth=0.8)
        ax.set_xlabel(xlabel)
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
