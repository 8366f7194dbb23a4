#!/usr/bin/env python3
"""Table II (egomotion): chain the model's frame-to-frame motion over whole odometry
sequences and score it against the GT trajectory, next to the paper's published rows.

    python experiments/table2.py [--scale cpu|paper] [--steps N] [--set section.key=value]
        [--kitti-raw DIR --kitti-odom DIR | --run RUN --kitti-odom DIR]
        [--sequences 00 04 05 07] [--max-frames N]

The models are the two Table I evaluates, combined and separate (same config and data -> the
same run folders, reused when table1.py trained them already); as in the paper, one model
gives depth and egomotion.
Sequences: synthetic - every sequence of ``DIR/odometry`` (the held-out test drives
re-exported in the odometry layout); KITTI - 00 04 05 07 (raw Eigen *test* drives, so never
trained on).

Per sequence: t_ate (m) and r_ate (rad, also in degrees) after a rigid SE(3) alignment (no
scale correction: the model is metric), and the 5-frame snippet ATE-5 mean +- std. Writes
``results/table2.md``, ``.csv``, ``.tex``, ``.json``, the predicted trajectories
(``results/table2_trajectories/ARCH/NN_pred.txt``, KITTI format) and one x-z plot per sequence
(``results/table2_trajectory_NN.png``, GT vs both models, as the paper's Fig. 5).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import quiet_tensorflow, run_main
from st_monodepth.experiments import paper_results as P

MEASURED_COLUMNS = ["sequence", "method", "n_frames", "path_m", "t_ate", "r_ate", "r_ate_deg",
                    "ate5", "source"]
MEASURED_HEADERS = ["Seq.", "Method", "frames", "path (m)", "t_ate (m)", "r_ate (rad)",
                    "r_ate (deg)", "ATE-5 (m)", "Source"]
ARCH_NAMES = {"combined": "Ours", "separate": "Ours, separate pose CNN"}
ARCH_COLOURS = {"combined": "tab:red", "separate": "tab:blue"}
CSV_COLUMNS = ["source", "method", "sequence", "t_ate", "r_ate", "r_ate_deg", "ate5_mean",
               "ate5_std", "n_frames", "path_m"]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_common_args(p)
    p.add_argument("--sequences", nargs="+",
                   help="odometry sequences (default: synthetic - all; KITTI - 00 04 05 07)")
    p.add_argument("--max-frames", type=int, help="use only the first N frames of each sequence")
    return p.parse_args(argv)


def published_table() -> tuple[list[dict], list[str], list[str]]:
    """The paper's Table II in its own layout: one row per sequence, (t, r) per method."""
    cols, headers = ["sequence"], ["Seq."]
    for m in P.TABLE2_METHODS:
        cols += [f"{m}_t", f"{m}_r"]
        headers += [f"{m} t_ate", f"{m} r_ate"]
    rows = []
    for seq in P.TABLE2_SEQUENCES:
        row = {"sequence": seq}
        for m in P.TABLE2_METHODS:
            row[f"{m}_t"], row[f"{m}_r"] = P.TABLE2[m][seq]
        rows.append(row)
    return rows, cols, headers


def plot_trajectory(path: Path, seq: str, gt, preds: dict, metrics: dict, label: str) -> Path:
    """GT and each model's predicted camera centres in the x-z (ground) plane, all from
    frame 0's pose. ``preds`` and ``metrics`` are keyed by arch."""
    plt = C.setup_matplotlib()
    fig, ax = plt.subplots(figsize=(5.5, 5.5), dpi=110)
    ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", lw=2, label="ground truth")
    for arch, pred in preds.items():
        ax.plot(pred[:, 0, 3], pred[:, 2, 3], "-", color=ARCH_COLOURS[arch], lw=1.5,
                label=ARCH_NAMES[arch].lower())
    ax.plot([0], [0], "ko", ms=5)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best")
    scores = "; ".join(f"{arch}: t_ate {m['t_ate']:.3f} m, r_ate {m['r_ate']:.4f} rad"
                       for arch, m in metrics.items())
    ax.set_title(f"Sequence {seq}\n{scores}\n{label}", fontsize=7)
    fig.text(0.01, 0.01, "unaligned (both start at frame 0); metrics use SE(3) alignment",
             fontsize=6, color="0.4")
    return C.save_figure(fig, path)


def main(argv=None):
    args = parse_args(argv)
    quiet_tensorflow()
    cfg = C.load_config(args)
    data = C.resolve_data(args, need_raw=args.run is None, need_test=False, need_odom=True)
    if args.sequences:
        sequences = [f"{int(s):02d}" for s in args.sequences]
    elif data.kind == "synthetic":
        sequences = sorted((data.meta or {}).get("odometry", {}))
    else:
        sequences = list(P.TABLE2_SEQUENCES)
    if not sequences:
        raise ValueError(f"no odometry sequences in {data.odom_root}")
    if args.dry_run:
        return C.dry_run("table2", args, data, C.planned_model_runs(args, cfg, data),
                         cfg.data.src_offsets, need_test=False, odometry=sequences)
    runs = C.model_runs(args, cfg, data)

    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.evaluation import protocols
    from st_monodepth.export import load_predictor

    results = args.results
    res, gts, preds = {}, {}, {}
    for arch, run in runs.items():
        predictor, meta = load_predictor(run=run.run_dir)
        print(f"predicting the {arch} model's motion over sequences {' '.join(sequences)} ...",
              file=sys.stderr)
        res[arch] = protocols.evaluate_odometry(predictor, data.odom_root, sequences,
                                                out_dir=results / "table2_trajectories" / arch,
                                                max_frames=args.max_frames)
        for seq, m in res[arch].items():
            gts[seq] = m.pop("_gt")
            preds.setdefault(seq, {})[arch] = m.pop("_pred")
    measured, plots = [], []
    for seq in sequences:
        gt = gts[seq]
        path_m = float(np.sum(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1)))
        for arch, run in runs.items():
            m = res[arch][seq]
            m["path_m"] = path_m
            if data.kind == "synthetic":
                m["drive"] = (data.meta or {}).get("odometry", {}).get(seq, "")
            measured.append({"sequence": seq, "n_frames": m["n_frames"], "path_m": path_m,
                             "t_ate": m["t_ate"], "r_ate": m["r_ate"],
                             "r_ate_deg": m["r_ate_deg"],
                             "ate5": C.fmt_pm(m["ate5_mean"], m["ate5_std"]),
                             "ate5_mean": m["ate5_mean"], "ate5_std": m["ate5_std"],
                             "source": C.training_label(data, args.scale, run),
                             "method": ARCH_NAMES[arch] + " (this implementation)"})
        plots.append(plot_trajectory(results / f"table2_trajectory_{seq}.png", seq, gt,
                                     preds[seq], {a: res[a][seq] for a in runs},
                                     f"this implementation, {data.short}"))
    pub_rows, pub_cols, pub_headers = published_table()

    first = next(iter(res.values()))
    seq_note = ("synthetic sequences are the held-out test drives "
                + ", ".join(f"{s} = {m.get('drive', '')}" for s, m in first.items())
                if data.kind == "synthetic" else
                "KITTI odometry sequences (00/04/05/07 are raw Eigen test drives)")
    report = C.Report("Table II - egomotion", runs=len(runs))
    report.protocol = [
        f"data: {data.description()}",
        f"odometry: {data.odom_root}; {seq_note}; image_2 (left colour) frames, consecutive "
        "pairs (t-1 -> t) chained into a trajectory",
        f"scale: {args.scale} (preset experiments/configs/{args.scale}.yaml); models: "
        + "; ".join(C.describe_config(r.cfg) for r in runs.values())
        + " (identical but for model.arch)",
        *[f"run ({arch}): {r.describe()}" for arch, r in runs.items()],
        f"metrics: {next(iter(first.values()))['definitions']}",
        "the GT is camera 0's pose; image_2 sits ~6 cm beside it without rotation, which the "
        "SE(3) alignment absorbs",
        f"published rows ({P.TABLE2_SOURCE}): {P.PAPER}, Table II, t_ate and r_ate on KITTI "
        "odometry 00/04/05/07 (the paper states no unit for r_ate and reports no ATE-5). "
        "Synthetic sequence numbers are not KITTI's: the two tables share no rows.",
    ]
    report.add("This implementation (measured)", evaluation.format_markdown_table(
        measured, MEASURED_COLUMNS, {"t_ate": ".4f", "r_ate": ".4f", "r_ate_deg": ".3f",
                                     "path_m": ".1f"}, MEASURED_HEADERS))
    report.add(f"Published ({P.TABLE2_SOURCE}; {P.PAPER}, Table II)",
               evaluation.format_markdown_table(pub_rows, pub_cols, ".4f", pub_headers))
    report.add("Figures", "\n".join(f"- {p}" for p in plots))

    csv_rows = [dict(r) for r in measured]
    for m in P.TABLE2_METHODS:
        for seq in P.TABLE2_SEQUENCES:
            t, r = P.TABLE2[m][seq]
            csv_rows.append({"source": P.TABLE2_SOURCE, "method": m, "sequence": seq,
                             "t_ate": t, "r_ate": r})
    csv_path = results / "table2.csv"
    evaluation.write_csv(csv_path, csv_rows, CSV_COLUMNS)
    tex = evaluation.format_latex_table(
        C.escaped_rows(measured, MEASURED_COLUMNS), MEASURED_COLUMNS,
        {"t_ate": ".4f", "r_ate": ".4f", "r_ate_deg": ".3f", "path_m": ".1f"},
        ["Seq.", "frames", "path (m)", r"$t_{ate}$ (m)", r"$r_{ate}$ (rad)",
         r"$r_{ate}$ (deg)", "ATE-5 (m)", "Source"], escape=False,
        caption=f"Table II (this implementation, {data.short} data): absolute trajectory "
                "errors after SE(3) alignment.", label="tab:odometry-ours")
    tex += "\n" + evaluation.format_latex_table(
        pub_rows, pub_cols, ".4f",
        ["Seq."] + [f"{m} {x}" for m in P.TABLE2_METHODS for x in
                    (r"$t_{ate}$", r"$r_{ate}$")], escape=False,
        caption=f"Table II as published ({P.TABLE2_SOURCE}; {P.PAPER}).",
        label="tab:odometry-published")
    tex_path = C.write_text(results / "table2.tex", tex)
    json_path = C.write_json(results / "table2.json", {
        "protocol": report.protocol, "provenance": report.provenance(),
        "runs": {arch: {"run": str(r.run_dir), "steps": r.steps} for arch, r in runs.items()},
        "sequences": res, "rows": measured, "published": P.TABLE2})
    C.finish(report, results, "table2", [csv_path, tex_path, json_path, *plots])
    return 0


if __name__ == "__main__":
    run_main(main)
