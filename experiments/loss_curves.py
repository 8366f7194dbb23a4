#!/usr/bin/env python3
"""Fig. 6 and the run-time section: training loss per epoch of the ``separate`` (pose CNN)
and ``combined`` (shared encoder) networks over R independent runs each, their parameter
counts and measured seconds per epoch, next to the paper's published numbers.

    python experiments/loss_curves.py [--scale cpu|paper] [--runs R] [--epochs E]
        [--steps N] [--set section.key=value] [--kitti-raw DIR ...]

Run r of both variants uses ``train.seed = seed + r``; runs are interleaved (separate r,
combined r, separate r+1, ...) so that both see the same share of whatever else the machine
is doing. Every step is logged (``train.log_every = 1``) and validation is off
(``train.val_every = 0``) so that ``RUN/metrics.jsonl`` holds the exact training loss of
every step and its wall-clock ``time_s``; the epoch length is ``steps_per_epoch`` of
``RUN/data_info.json``. The loss per epoch is the mean over that epoch's steps; only complete
epochs are shown. Seconds per epoch are differences of ``time_s`` at epoch ends; the first
epoch includes tracing and is reported separately, and the median is over the later ones
(an epoch during which a run was resumed is left out). Reused runs keep the timing measured
when they were trained.

Writes ``results/loss_curves.png`` (mean ± one std per epoch, against the epoch and against
the wall clock), ``results/loss_curves.md`` (with seconds per step and a verdict on the
paper's "faster training" claim), ``.csv`` (per epoch and variant) and ``.json``.
"""
from __future__ import annotations

import argparse
import copy
import math
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import quiet_tensorflow, run_main
from st_monodepth.config import ARCHS as CONFIG_ARCHS
from st_monodepth.experiments import paper_results as P

# The paper's order (Fig. 6): the separate network first.
ARCHS = tuple(reversed(CONFIG_ARCHS))


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_common_args(p, runs=True)
    p.add_argument("--epochs", type=float, help="epochs per run (default: per scale); "
                   "--steps, if given, sets the length in steps instead")
    args = p.parse_args(argv)
    if args.run is not None:
        p.error("--run does not apply: the study trains 2 x R runs")
    return args


def epoch_stats(records: list[dict], steps_per_epoch: int) -> dict:
    """Per complete epoch: mean training loss and wall-clock seconds (None when the epoch
    spans a resume, i.e. time_s goes backwards)."""
    recs = sorted((r for r in records if "loss" in r and not r.get("skipped_nonfinite")),
                  key=lambda r: r["step"])
    if not recs:
        return {"loss": [], "seconds": [], "end_s": []}
    last = recs[-1]["step"]
    n_epochs = last // steps_per_epoch
    by_step = {r["step"]: r for r in recs}
    losses, seconds, ends = [], [], []
    prev_t = 0.0
    for e in range(1, n_epochs + 1):
        lo, hi = (e - 1) * steps_per_epoch, e * steps_per_epoch
        chunk = [r for r in recs if lo < r["step"] <= hi]
        losses.append(float(sum(r["loss"] for r in chunk) / len(chunk)) if chunk else None)
        end = by_step.get(hi)
        times = [r["time_s"] for r in chunk]
        monotonic = all(b >= a for a, b in zip(times, times[1:])) and (
            not times or times[0] >= prev_t)
        if end is not None and monotonic:
            seconds.append(float(end["time_s"] - prev_t))
        else:
            seconds.append(None)
        prev_t = end["time_s"] if end is not None else float("nan")
        ends.append(float(prev_t))
    return {"loss": losses, "seconds": seconds, "end_s": ends}


def first_crossing(mean_sep: list[float], mean_comb: list[float]) -> int | None:
    """First epoch at which (combined - separate) changes sign."""
    d = [c - s for s, c in zip(mean_sep, mean_comb)]
    for e in range(1, len(d)):
        if d[e - 1] != 0 and d[e] != 0 and (d[e - 1] < 0) != (d[e] < 0):
            return e + 1
    return None


def analytic_params(preset: str, arch: str) -> int:
    """Trainable parameters of a preset's network at the preset's input size, from the layer
    plan (tests/test_model.py checks the plan against built models). The size matters when
    the FC groups read a flattened bottleneck."""
    from st_monodepth.config import Config
    from st_monodepth.model import architecture_plan
    cfg = Config.load(preset)
    cfg.model.arch = arch
    plan = architecture_plan(cfg.model, cfg.data.height, cfg.data.width)
    return int(sum(s.params for s in plan))


def plot(path: Path, curves: dict, runs: int, label: str) -> Path:
    """Mean ± 1 std training loss per epoch against the epoch (steps) and against the
    wall clock at the epoch's end (mean over runs), side by side."""
    import numpy as np
    plt = C.setup_matplotlib()
    fig, axes = plt.subplots(1, 2, figsize=(10.5, 4.2), dpi=110, sharey=True)
    colours = {"separate": "tab:blue", "combined": "tab:orange"}
    for arch in ARCHS:
        mean, std = np.asarray(curves[arch]["mean"]), np.asarray(curves[arch]["std"])
        for ax, x in ((axes[0], np.arange(1, len(mean) + 1)),
                      (axes[1], np.asarray(curves[arch]["end_s_mean"]) / 60.0)):
            ax.plot(x, mean, "-o" if len(x) < 15 else "-", ms=3, color=colours[arch],
                    label=f"{arch.capitalize()} (n={runs})")
            ax.fill_between(x, mean - std, mean + std, color=colours[arch], alpha=0.25, lw=0)
    axes[0].set_xlabel("epoch")
    axes[1].set_xlabel("wall time at the end of the epoch (min, mean over runs)")
    axes[0].set_ylabel("mean training loss")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend()
    if len(curves["combined"]["mean"]) < 15:
        axes[0].set_xticks(range(1, len(curves["combined"]["mean"]) + 1))
    fig.suptitle(f"Training loss, mean ± 1 std over {runs} runs\n{label}", fontsize=9)
    return C.save_figure(fig, path)


def motion_inputs(cfg) -> dict[str, str]:
    """What each variant's FC groups read (the one difference beside the encoder sharing)."""
    from st_monodepth.model import motion_feature_width
    out = {}
    for arch in ARCHS:
        c = copy.deepcopy(cfg.model)
        c.arch = arch
        width = motion_feature_width(c, cfg.data.height, cfg.data.width)
        out[arch] = (f"{width} features: the depth encoder's bottleneck codes of t and t', "
                     f"{c.motion_features}" if arch == "combined" else
                     f"{width} features: the pose CNN ({len(c.pose_cnn_widths)} stride-2 convs "
                     "on the channel-stacked pair), globally averaged")
    return out


def training_speed_verdict(timing: dict, curves: dict) -> str:
    """Does the combined network train faster here? Per step and at equal wall time."""
    import numpy as np
    c, s = timing["combined"]["step_s"], timing["separate"]["step_s"]
    if c is None or s is None:
        return "not enough timed epochs to compare the speed per step"
    per_step = (f"a combined step took {c:.3f} s and a separate one {s:.3f} s "
                f"({s / c:.2f}x)")
    # Loss at the wall time when the slower variant finished its last shown epoch.
    t_end = min(curves[a]["end_s_mean"][-1] for a in ARCHS)
    at = {a: float(np.interp(t_end, curves[a]["end_s_mean"], curves[a]["mean"])) for a in ARCHS}
    lower = min(at, key=at.get)
    faster = "holds" if c < s and lower == "combined" else \
        "holds only per step" if c < s else \
        "holds only in loss per unit of time" if lower == "combined" else "does not hold"
    return (f"The paper's claim that the combined network trains faster {faster} here: "
            f"{per_step}; at {t_end / 60:.1f} min of training the mean loss was "
            f"{at['combined']:.4f} (combined) vs {at['separate']:.4f} (separate).")


def main(argv=None):
    args = parse_args(argv)
    quiet_tensorflow()
    base = C.load_config(args)
    base.train.log_every = 1
    base.train.val_every = 0
    runs = int(C.scale_default(args, "loss_runs", args.runs))
    epochs = float(C.scale_default(args, "loss_epochs", args.epochs))
    if runs < 1 or epochs <= 0:
        raise ValueError("--runs must be >= 1 and --epochs > 0")
    data = C.resolve_data(args, need_test=False)
    if data.raw_root is None or data.train_split is None:
        raise ValueError("the loss curves need training data (--kitti-raw with its splits)")

    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.data import kitti
    from st_monodepth.model import count_parameters
    from st_monodepth.rundir import RunDir, read_jsonl
    from st_monodepth.training import load_trained_model

    n_train = len(kitti.RawDataset(data.raw_root, kitti.read_split(data.train_split),
                                   base.data.src_offsets,
                                   # a dry run lists what is missing instead
                                   skip_unreadable=base.data.skip_unreadable or args.dry_run))
    steps_per_epoch = int(math.ceil(n_train / base.train.batch_size))
    if args.steps is None:
        base.train.steps = max(1, int(math.ceil(epochs * n_train / base.train.batch_size)))
    epochs = base.train.steps / steps_per_epoch
    if base.train.steps < steps_per_epoch:
        raise ValueError(f"{base.train.steps} steps are less than one epoch "
                         f"({steps_per_epoch} steps)")

    def run_cfg(arch, r):
        cfg = copy.deepcopy(base)
        cfg.model.arch = arch
        cfg.train.seed = base.train.seed + r
        return cfg

    if args.dry_run:
        planned = [C.PlannedRun(f"loss curves {arch}, seed {base.train.seed + r}",
                                run_cfg(arch, r), C.run_dir_for(args, data, run_cfg(arch, r),
                                                                f"loss-{arch}", data.train_split))
                   for r in range(runs) for arch in ARCHS]
        return C.dry_run("loss_curves", args, data, planned, base.data.src_offsets, need_test=False)
    trained: dict[str, list] = {a: [] for a in ARCHS}
    stats: dict[str, list] = {a: [] for a in ARCHS}
    progress = C.RunProgress(runs * len(ARCHS))
    for r in range(runs):
        for arch in ARCHS:
            cfg = run_cfg(arch, r)
            progress.start(f"{arch}, seed {cfg.train.seed}, {cfg.train.steps} steps")
            run = C.train_or_reuse(C.run_dir_for(args, data, cfg, f"loss-{arch}",
                                                 data.train_split), cfg, data.raw_root,
                                   data.train_split, None, data.fingerprint,
                                   progress=not args.no_progress)
            folder = RunDir(run.run_dir)
            spe = int(folder.read_data_info()["steps_per_epoch"])
            progress.done(run)
            trained[arch].append(run)
            stats[arch].append(epoch_stats(read_jsonl(folder.metrics), spe))

    n_ep = min(len(s["loss"]) for a in ARCHS for s in stats[a])
    curves, timing, params = {}, {}, {}
    for arch in ARCHS:
        losses = np.array([s["loss"][:n_ep] for s in stats[arch]], dtype=float)
        ddof = 1 if runs > 1 else 0
        ends = np.array([s["end_s"][:n_ep] for s in stats[arch]], dtype=float)
        curves[arch] = {"mean": losses.mean(axis=0).tolist(),
                        "std": losses.std(axis=0, ddof=ddof).tolist(),
                        "per_run": losses.tolist(),
                        "end_s_mean": np.nanmean(ends, axis=0).tolist()}
        first = [s["seconds"][0] for s in stats[arch] if s["seconds"] and s["seconds"][0]]
        later = [t for s in stats[arch] for t in s["seconds"][1:n_ep] if t is not None]
        median_epoch = float(np.median(later)) if later else None
        timing[arch] = {"first_epoch_s": float(np.median(first)) if first else None,
                        "median_epoch_s": median_epoch,
                        "step_s": median_epoch / steps_per_epoch if later else None,
                        "n_epochs_timed": len(later)}
        model, _, _ = load_trained_model(trained[arch][0].run_dir)
        params[arch] = count_parameters(model)["total"]
        params[f"{arch}_paper_preset"] = analytic_params("paper", arch)
    cross = first_crossing(curves["separate"]["mean"], curves["combined"]["mean"])
    savings = (params["separate"] - params["combined"]) / params["separate"] * 100
    savings_paper = ((params["separate_paper_preset"] - params["combined_paper_preset"])
                     / params["separate_paper_preset"] * 100)

    label = (f"this implementation, {data.short} ({args.scale} scale, {base.train.steps} "
             f"steps = {epochs:g} epochs)")
    results = args.results
    png = plot(results / "loss_curves.png", curves, runs, label)

    rt_rows = []
    for arch in ARCHS:
        pub = P.RUNTIME["params_separate_m" if arch == "separate" else "params_combined_m"]
        t = timing[arch]
        rt_rows.append({"arch": arch, "params": f"{params[arch]:,}",
                        "params_paper_preset": f"{params[f'{arch}_paper_preset']:,}",
                        "published": f"~{pub:g} M", "first_epoch_s": t["first_epoch_s"],
                        "median_epoch_s": t["median_epoch_s"], "step_s": t["step_s"],
                        "steps_per_epoch": steps_per_epoch})
    rt_cols = ["arch", "params", "params_paper_preset", "published", "first_epoch_s",
               "median_epoch_s", "step_s", "steps_per_epoch"]
    rt_headers = ["Variant", "trainable params (this config)",
                  "trainable params (paper preset)", "published (paper)",
                  "s/epoch, epoch 1 (with tracing)", "s/epoch, median of later epochs",
                  "s/step (same)", "steps/epoch"]
    show = list(range(1, n_ep + 1))
    if n_ep > 20:
        show = sorted({1, 2, 3, 5, n_ep} | set(range(10, n_ep + 1, 10)))
    ep_rows = [{"epoch": e,
                "separate": C.fmt_pm(curves["separate"]["mean"][e - 1],
                                     curves["separate"]["std"][e - 1]),
                "combined": C.fmt_pm(curves["combined"]["mean"][e - 1],
                                     curves["combined"]["std"][e - 1]),
                "lower": ("combined" if curves["combined"]["mean"][e - 1]
                          < curves["separate"]["mean"][e - 1] else "separate")}
               for e in show]

    verdict = training_speed_verdict(timing, curves)
    inputs = motion_inputs(base)
    report = C.Report("Fig. 6 and run-time - separate vs combined network", runs=2 * runs)
    report.protocol = [
        f"measured: {label}",
        f"data: {data.description()}; {n_train} training samples, {steps_per_epoch} steps "
        "per epoch",
        f"scale: {args.scale} (preset experiments/configs/{args.scale}.yaml); model: "
        f"{C.describe_config(base)} (arch set per variant); every step logged, no validation",
        f"{runs} run(s) per variant, train.seed {base.train.seed}..{base.train.seed + runs - 1}, "
        f"{base.train.steps} steps each ({epochs:g} epochs; {n_ep} complete epochs shown); "
        "runs interleaved separate/combined in this one invocation, so both variants' seconds "
        "per step are measured on the same machine at the same time",
        "what differs between the variants, and nothing else: the pose/intrinsics encoder "
        "(combined: the depth encoder itself, run on t and t'; separate: its own pose CNN) "
        f"and hence what the FC groups read (combined: {inputs['combined']}; separate: "
        f"{inputs['separate']}); the FC groups, depth network, loss and recipe are the same",
        *(f"run: {r.describe()}" for a in ARCHS for r in trained[a]),
        "loss = the total training loss of eq. 3 (photometric stereo + temporal + "
        "left-right + smoothness) per step, averaged per epoch; mean ± std over runs "
        f"(ddof={1 if runs > 1 else 0})",
        "seconds per epoch: wall clock from metrics.jsonl time_s on this machine (2 shared "
        "cores), not comparable with the paper's GPU",
        "parameters: st_monodepth.model.count_parameters of the trained models; paper "
        "preset column from the layer plan of experiments/configs/paper.yaml",
        f"published ({P.RUNTIME_SOURCE}; {P.PAPER}, run-time section and Fig. 6): "
        f"{P.RUNTIME_TEXT}",
    ]
    cross_txt = (f"the mean curves cross at epoch {cross}" if cross else
                 f"the mean curves do not cross within {n_ep} epochs")
    c0, s0 = curves["combined"]["mean"][0], curves["separate"]["mean"][0]
    report.add("Parameters and time per epoch", evaluation.format_markdown_table(
        rt_rows, rt_cols, {"first_epoch_s": ".1f", "median_epoch_s": ".1f", "step_s": ".3f"},
        rt_headers)
        + f"\nParameter savings of combined vs separate, (separate - combined) / separate: "
          f"{savings:.1f} % (this config), {savings_paper:.1f} % (paper preset; negative = "
          f"combined is larger); published: ~{P.RUNTIME['savings_percent']:g} % "
          f"({P.RUNTIME['extra_params_m']:g} M parameters).\n")
    report.add(f"Training loss per epoch (mean ± std over {runs} run(s))",
               evaluation.format_markdown_table(ep_rows, ["epoch", "separate", "combined",
                                                          "lower"],
                                                headers=["Epoch", "Separate", "Combined",
                                                         "lower"])
               + f"\nEpoch 1: combined {'lower' if c0 < s0 else 'higher'} than separate "
                 f"({c0:.4f} vs {s0:.4f}); {cross_txt}. Published: combined starts lower, "
                 f"the curves cross at roughly {P.RUNTIME['curves_cross_epoch']} epochs "
                 f"(over {P.RUNTIME['epochs']} epochs, {P.RUNTIME['runs']} runs).\n"
                 f"\n{verdict}\n\nFigure: {png}\n")

    csv_rows = []
    for arch in ARCHS:
        for e in range(n_ep):
            csv_rows.append({"source": label, "arch": arch, "epoch": e + 1,
                             "loss_mean": curves[arch]["mean"][e],
                             "loss_std": curves[arch]["std"][e], "n_runs": runs,
                             "params": params[arch],
                             "median_epoch_s": timing[arch]["median_epoch_s"]})
    csv_path = results / "loss_curves.csv"
    evaluation.write_csv(csv_path, csv_rows, ["source", "arch", "epoch", "loss_mean",
                                              "loss_std", "n_runs", "params",
                                              "median_epoch_s"])
    json_path = C.write_json(results / "loss_curves.json", {
        "protocol": report.protocol, "curves": curves, "timing": timing, "params": params,
        "savings_percent": savings, "savings_percent_paper_preset": savings_paper,
        "crossing_epoch": cross, "steps_per_epoch": steps_per_epoch,
        "verdict": verdict, "motion_inputs": inputs, "provenance": report.provenance(),
        "runs": {a: [str(r.run_dir) for r in trained[a]] for a in ARCHS},
        "published": P.RUNTIME})
    C.finish(report, results, "loss_curves", [csv_path, json_path, png])
    return 0


if __name__ == "__main__":
    run_main(main)
