#!/usr/bin/env python3
"""The README's main command (`make demo`): synthetic KITTI-format data -> train the combined
model with the cpu preset -> evaluate depth, trajectory and intrinsics against the synthetic
ground truth -> export a SavedModel -> run inference on a held-out drive -> REPORT.md.

    python experiments/demo.py --out runs/demo [--steps N] [--data-root data] [--set k=v ...]

Everything is reused when it is already there (dataset, finished training run), so a second
`make demo` only re-evaluates. Delete runs/demo to train again.
"""
from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

from st_monodepth import experiments as C


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="runs/demo", help="demo folder (run, model, inference, report)")
    p.add_argument("--data-root", default="data", help="where the synthetic dataset is generated")
    p.add_argument("--steps", type=int, help="training steps (default: the cpu preset's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="SECTION.KEY=VALUE")
    p.add_argument("--synthetic-frames", type=int, help="frames per drive (default: the cpu dataset's)")
    return p.parse_args(argv)


def _fmt(v, nd=3):
    return f"{v:.{nd}f}" if isinstance(v, float) else str(v)


def depth_figure(path: Path, image, pred, gt_dense):
    import numpy as np
    plt = C.setup_matplotlib()
    vmax = float(np.percentile(gt_dense[gt_dense > 0], 95)) if np.any(gt_dense > 0) else 40.0
    fig, axes = plt.subplots(3, 1, figsize=(7, 5.2))
    for ax, data, title in zip(axes, (image, pred, np.where(gt_dense > 0, gt_dense, np.nan)),
                               ("input (held-out test drive)", "predicted metric depth (m)",
                                "ground-truth depth (m)")):
        if data.ndim == 3:
            ax.imshow(data)
        else:
            im = ax.imshow(data, cmap="magma_r", vmin=0, vmax=vmax)
            fig.colorbar(im, ax=ax, fraction=0.025, pad=0.01)
        ax.set_title(title, fontsize=9)
        ax.axis("off")
    C.save_figure(fig, path, dpi=110)


def trajectory_figure(path: Path, gt, pred, title):
    plt = C.setup_matplotlib()
    fig, ax = plt.subplots(figsize=(4.6, 4.6))
    ax.plot(gt[:, 0, 3], gt[:, 2, 3], "k-", label="ground truth")
    ax.plot(pred[:, 0, 3], pred[:, 2, 3], "r--", label="predicted (SE(3)-aligned)")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("z (m)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=8)
    C.save_figure(fig, path, dpi=110)


def main(argv=None):
    args = parse_args(argv)
    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.evaluation import protocols
    from st_monodepth.config import Config
    from st_monodepth.data import kitti
    from st_monodepth.export import export_run, load_predictor
    from st_monodepth.inference import run_inference

    t_start = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    timings = {}

    # 1. Data ------------------------------------------------------------------------------
    t0 = time.perf_counter()
    syn_cfg = C.default_synthetic("cpu")
    if args.synthetic_frames:
        syn_cfg.frames = args.synthetic_frames
    root = C.ensure_synthetic("cpu", root=args.data_root, cfg=syn_cfg,
                                    name=None if not args.synthetic_frames else
                                    f"synthetic_cpu_{args.synthetic_frames}f")
    raw, splits = root / "raw", root / "splits"
    timings["data_s"] = time.perf_counter() - t0

    # 2. Train -----------------------------------------------------------------------------
    cfg = Config.load("cpu").override(args.overrides)
    cfg.data.cache = str(Path(args.data_root) / "cache")
    if args.steps:
        cfg.train.steps = args.steps
    t0 = time.perf_counter()
    run = C.train_or_reuse(out / "run", cfg, raw, splits / "train_files.txt",
                                 val_split=splits / "val_files.txt")
    timings["train_s"] = time.perf_counter() - t0

    # 3. Export ----------------------------------------------------------------------------
    model_dir = out / "model"
    export_run(out / "run", model_dir)
    predictor, meta = load_predictor(model=model_dir)

    # 4. Evaluate --------------------------------------------------------------------------
    t0 = time.perf_counter()
    test = kitti.read_split(splits / "test_files.txt")
    depth = protocols.evaluate_depth(predictor, meta, raw, test, keep_predictions=True)
    depth_med = protocols.evaluate_depth(predictor, meta, raw, test, median_scaling=True)
    train_entries = kitti.read_split(splits / "train_files.txt")
    baseline = C.train_mean_row(root, train_entries, test)
    odom = protocols.evaluate_odometry(predictor, root / "odometry",
                                       sorted(p.name for p in (root / "odometry" / "sequences").iterdir()),
                                       out_dir=out / "trajectories")
    intrinsics = C.intrinsics_on_test_drives(root, predictor, meta, test)
    intr_reports = intrinsics["per_drive"]
    timings["evaluate_s"] = time.perf_counter() - t0

    # 5. Inference on a held-out drive ----------------------------------------------------
    held_out = test[0]
    frames_dir = raw / held_out.date / held_out.drive / "image_02" / "data"
    infer = run_inference(model_dir, frames_dir, out / "inference")

    # 6. Figures and report ---------------------------------------------------------------
    import cv2
    i = len(test) // 3
    e = test[i]
    image = kitti.read_image(kitti.image_path(raw, e.date, e.drive, 2, e.frame))
    dense = cv2.imread(str(root / "gt" / e.drive / "depth" / f"{e.frame:010d}.png"),
                       cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
    depth_figure(out / "depth.png", image, depth["_predictions"][i], dense)
    seq = sorted(odom)[0]
    trajectory_figure(out / "trajectory.png", odom[seq]["_gt"],
                      evaluation.align_trajectory(odom[seq]["_gt"], odom[seq]["_pred"]),
                      f"odometry sequence {seq}: t_ate {odom[seq]['t_ate']:.2f} m")
    timings["total_s"] = time.perf_counter() - t_start
    summary = _summary(cfg, run, depth, depth_med, baseline, odom, intrinsics["mean"], infer,
                       timings)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    report = _report(summary, depth, odom, intr_reports)
    (out / "REPORT.md").write_text(report)
    print(report)


def _convergence(run_dir: Path) -> dict:
    from st_monodepth.rundir import RunDir, read_jsonl
    records = read_jsonl(RunDir(run_dir).metrics)
    out = {}
    for name in ("fx", "x0"):
        step, t = C.first_step_staying_within(records, name)
        out[name] = {"step": step, "time_s": t}
    return out


def _seconds_per_step(run_dir: Path) -> float | None:
    """The run's training seconds per step from its log (XLA compiling, validation and
    checkpoints included), whether it trained now or was reused."""
    from st_monodepth.rundir import RunDir, read_jsonl
    timed = [r for r in read_jsonl(RunDir(run_dir).metrics) if "time_s" in r]
    return timed[-1]["time_s"] / timed[-1]["step"] if timed else None


def _precision(run_dir: Path) -> str:
    """The precision the run trained at (``train.precision`` resolved where it ran)."""
    from st_monodepth.rundir import RunDir
    return RunDir(run_dir).read_data_info().get("precision", "not recorded (older run)")


def _self_diagnosis(run_dir: Path) -> dict:
    """The training run's own verdict per parameter (``RUN/observability.json``)."""
    from st_monodepth.rundir import RunDir
    path = RunDir(run_dir).observability
    if not path.is_file():
        return {}
    return {k: {"verdict": v["verdict"], "relative_bound": v["relative_bound"]}
            for k, v in json.loads(path.read_text())["parameters"].items()}


def _summary(cfg, run, depth, depth_med, baseline, odom, intr_mean, infer, timings):
    pick = lambda d: {k: d[k] for k in ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3", "n_images")}
    return {"steps": run.steps,
            "resolution": f"{cfg.data.width}x{cfg.data.height}",
            "depth": pick(depth), "depth_median_scaled": pick(depth_med),
            "train_set_mean": pick(baseline),
            "abs_rel_over_baseline": depth["abs_rel"] / baseline["abs_rel"],
            "odometry": {s: {k: m[k] for k in ("t_ate", "r_ate", "ate5_mean", "ate5_std", "n_frames")}
                         for s, m in odom.items()},
            "intrinsics": intr_mean, "inference_frames": infer["frames"],
            "within_3_percent_from": _convergence(Path(run.run_dir)),
            "train_step_s": _seconds_per_step(Path(run.run_dir)),
            "run": run.describe(),
            "provenance": {"commit": C.code_version(), "machine": C.machine_summary(),
                           "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())},
            "precision": _precision(Path(run.run_dir)),
            "self_diagnosis": _self_diagnosis(Path(run.run_dir)),
            "timings_s": timings}


def _pct(rel) -> str:
    return "no rotation" if rel is None or not math.isfinite(rel) else f"{100 * rel:.0f} %"


def _report(s, depth, odom, intr_reports):
    from st_monodepth.observability import THRESHOLDS_TEXT
    lines = ["# st_monodepth demo report", "",
             f"Synthetic KITTI-format data, combined model, `cpu` preset at {s['resolution']}, "
             f"{s['steps']} steps. Wall time {s['timings_s']['total_s'] / 60:.1f} min "
             f"(training {s['timings_s']['train_s'] / 60:.1f} min"
             + (f", {s['train_step_s']:.3f} s per step" if s["train_step_s"] else "") + ").", "",
             f"Commit {s['provenance']['commit']}; {s['provenance']['machine']}; "
             f"{s['provenance']['date']}. Run: {s['run']}; trained at {s['precision']}.", "",
             "Running mean of the learned intrinsics within 3 % of the truth (and staying there) "
             "from: " + "; ".join(
                 f"{k} step {v['step']} ({v['time_s'] / 60:.1f} min of training)"
                 if v["step"] is not None else f"{k} never"
                 for k, v in s["within_3_percent_from"].items()) + ".", "",
             "## Depth (held-out test drives, Velodyne GT, Garg crop, 1e-3..80 m)", "",
             f"Protocol: {depth['protocol']}", "",
             "| | Abs Rel | Sq Rel | RMSE | RMSE log | δ<1.25 | δ<1.25² | δ<1.25³ |",
             "|---|---|---|---|---|---|---|---|"]
    for name, d in (("ours, metric (learned fx, no scaling)", s["depth"]),
                    ("ours, median-scaled (not metric)", s["depth_median_scaled"]),
                    ("Train Set Mean baseline", s["train_set_mean"])):
        lines.append(f"| {name} | " + " | ".join(_fmt(d[k]) for k in
                     ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")) + " |")
    lines += ["", f"Abs Rel is {s['abs_rel_over_baseline']:.2f}x the Train Set Mean baseline's.", "",
              "![depth](depth.png)", "",
              "## Trajectory (odometry layout of the held-out drives)", "",
              "SE(3)-aligned, no scale correction (the model is metric). t_ate: translational "
              "RMSE (m); r_ate: RMSE of the rotation angle (rad); ATE-5: SfMLearner 5-frame "
              "snippets (scale-aligned per snippet).", "",
              "| sequence | frames | t_ate (m) | r_ate (rad) | ATE-5 |", "|---|---|---|---|---|"]
    for seq, m in s["odometry"].items():
        lines.append(f"| {seq} | {m['n_frames']} | {m['t_ate']:.3f} | {m['r_ate']:.4f} | "
                     f"{m['ate5_mean']:.4f} ± {m['ate5_std']:.4f} |")
    lines += ["", "![trajectory](trajectory.png)", "",
              f"## Intrinsics (pixels at {s['resolution']}; mean over the test drives' pairs)", "",
              "| | learned | ground truth | rel. error | bound δ (eq. 9, px) | verdict from GT "
              "rotations | self-diagnosed in training |",
              "|---|---|---|---|---|---|---|"]
    diag = s.get("self_diagnosis", {})
    for k, v in s["intrinsics"].items():
        own = diag.get(k, {})
        own_text = (f"{own['verdict']} ({_pct(own['relative_bound'])})" if own else "-")
        lines.append(f"| {k} | {v['learned']:.1f} | {v['gt']:.1f} | {100 * v['rel_error']:.1f} % | "
                     f"{v['bound_px']:.1f} | {v['verdict']} ({_pct(v['relative_bound'])}) | "
                     f"{own_text} |")
    lines += ["", "Verdicts (`st_monodepth/observability.py`): the eq. 9 bound relative to the "
              "focal length, in brackets; " + THRESHOLDS_TEXT + "."]
    lines += ["", f"Inference: {s['inference_frames']} frames of a held-out drive through the "
              "exported SavedModel -> `inference/` (16-bit depth PNGs, KITTI/TUM trajectories, "
              "intrinsics.json).", ""]
    return "\n".join(lines)


if __name__ == "__main__":
    main()
