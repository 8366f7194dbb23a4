#!/usr/bin/env python3
"""Table III (learned camera intrinsics): train N independent models, each on a different
sequence of one calibration, from random initial intrinsics, and compare what they learn
with the ground truth, next to the paper's published numbers.

    python experiments/intrinsics_study.py [--scale cpu|paper] [--runs N] [--steps N]
        [--set section.key=value] [--kitti-raw DIR [--date 2011_09_28] [--drives D ...]]
        [--heads fc per_sequence]

Sequences: synthetic - the training drives of the synthetic dataset (one rig, one date; if it
has fewer than N, a dataset with N training drives is generated next to it); KITTI - the
drives of ``--date`` (default 2011_09_28, the paper's choice) found under ``--kitti-raw``, or
``--drives``. Model i trains on all frames of sequence i that have both neighbours (a split
file written under the runs folder), with ``train.seed = seed + i``, which also draws its
random initial intrinsics. Each model is then evaluated on its own sequence (the paper
reports the intrinsics "regressed during training") with ``protocols.evaluate_intrinsics``:
the mean prediction over the sequence's (t, t-1) pairs at the training resolution vs the
calibration scaled to it. The per-sequence observability bound (eq. 9) uses the GT rotations
of the pairs when the data has poses (synthetic ``gt/DRIVE/poses.txt``), otherwise the
predicted ones (KITTI raw has no poses here; the output says which).

``--heads fc per_sequence`` trains every sequence's model once per intrinsics head, with the
same seed (so the same initial draw), and reports the heads side by side: ``fc`` is the
paper's intrinsics FC group (the default), ``per_sequence`` one learnable K per calibration
(``model.intrinsics_head``, after Fang et al., ICRA 2022).

Writes ``results/table3.md``, ``.csv`` (one row per run plus the aggregate and the published
rows), ``.tex`` and ``.json``.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import quiet_tensorflow, run_main
from st_monodepth.config import INTRINSICS_HEADS, INTRINSICS_NAMES
from st_monodepth.experiments import paper_results as P

HEAD_LABELS = {"fc": "FC group", "per_sequence": "per-sequence"}
HEAD_TEXT = {"fc": "fc - the paper's intrinsics FC group, K predicted per frame pair and "
                   "averaged over the sequence",
             "per_sequence": "per_sequence - one learnable K per calibration (Fang et al., "
                             "ICRA 2022), read for the sequence's date"}
CSV_COLUMNS = ["source", "row", "head", "drive", "seed", "steps", "init_fx", "init_fy", "init_x0",
               "init_y0", "fx", "fy", "x0", "y0", "fx_std", "fy_std", "x0_std", "y0_std",
               "gt_fx", "gt_fy", "gt_x0", "gt_y0", "r_y_rms", "r_x_rms", "bound_fx", "bound_fy",
               "fx_verdict", "fy_verdict", "bound_rotations", "resolution", "n_pairs"]


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_common_args(p, runs=True)
    p.add_argument("--date", default="2011_09_28", help="KITTI date folder (default 2011_09_28)")
    p.add_argument("--drives", nargs="+", help="KITTI drive folders to use (default: the first "
                   "--runs drives of --date)")
    p.add_argument("--max-pairs", type=int, help="evaluate on at most N pairs per sequence")
    p.add_argument("--heads", nargs="+", choices=INTRINSICS_HEADS, default=["fc"],
                   help="intrinsics heads to train and report on the same drives and seeds "
                        "(default: fc, the paper's; add per_sequence for one learnable K per "
                        "calibration, as Fang et al. 2022)")
    args = p.parse_args(argv)
    if args.run is not None:
        p.error("--run does not apply: the study trains one model per sequence")
    return args


def _frames_of(raw_root: Path, date: str, drive: str) -> list[int]:
    folder = raw_root / date / drive / "image_02" / "data"
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder} does not exist")
    return sorted(int(p.stem) for p in folder.iterdir()
                  if p.suffix.lower() in (".png", ".jpg", ".jpeg") and p.stem.isdigit())


def sequences(args, data: C.Data, n: int, log=print) -> tuple[C.Data, str, list[str]]:
    """(data, date, drives) of the study; may generate a synthetic dataset with more drives."""
    if data.kind == "synthetic":
        drives = data.train_drives()
        if len(drives) < n:
            if args.synthetic is not None:
                raise ValueError(f"--synthetic {args.synthetic} has {len(drives)} training "
                                 f"drives; --runs {n} needs as many")
            base = C.default_synthetic(args.scale)
            cfg = dataclasses.replace(base, drives=n + base.test_drives + base.val_drives)
            root = C.ensure_synthetic(args.scale, args.data_root, cfg,
                                      name=f"synthetic_{args.scale}_drives{cfg.drives}", log=log)
            args = copy.copy(args)
            args.synthetic = root
            data = C.resolve_data(args, log=log)
            drives = data.train_drives()
        return data, data.meta["date"], drives[:n]
    if data.raw_root is None:
        raise ValueError("the intrinsics study on KITTI needs --kitti-raw")
    date_dir = data.raw_root / args.date
    if args.drives:
        drives = list(args.drives)
    else:
        if not date_dir.is_dir():
            raise FileNotFoundError(f"{date_dir} does not exist (pass --date or --drives)")
        drives = sorted(p.name for p in date_dir.iterdir() if p.is_dir() and
                        (p / "image_02" / "data").is_dir() and (p / "image_03" / "data").is_dir())
        if len(drives) < n:
            log(f"only {len(drives)} drives of {args.date} found under {data.raw_root}; "
                f"using all of them instead of {n}")
        drives = drives[:n]
    if not drives:
        raise FileNotFoundError(f"no drives with image_02 and image_03 under {date_dir}")
    return data, args.date, drives


def write_drive_split(path: Path, date: str, drive: str, frames: list[int]) -> Path:
    """Every frame with both temporal neighbours (t-1, t+1), left camera."""
    have = set(frames)
    lines = [f"{date}/{drive} {f:010d} l\n" for f in frames if f - 1 in have and f + 1 in have]
    if not lines:
        raise ValueError(f"{drive} has no frame with both neighbours")
    return C.write_text(path, "".join(lines))


def initial_intrinsics(cfg) -> list[float] | None:
    """The random initial (fx, fy, x0, y0) in pixels that the model of ``cfg`` starts from
    (the draw build_model makes from train.seed)."""
    from st_monodepth import model as model_lib
    draw = getattr(model_lib, "_draw_initial_intrinsics", None)
    if draw is None:
        return None
    fx, fy, x0, y0 = draw(cfg.model, cfg.train.seed)
    w, h = cfg.data.width, cfg.data.height
    return [fx * w, fy * h, x0 * w, y0 * h]


def run_config(base_cfg, head: str, i: int):
    """Run i of the study with intrinsics head ``head``: its own seed (hence its own initial
    intrinsics draw, the same for both heads), nothing else changed."""
    cfg = copy.deepcopy(base_cfg)
    cfg.train.seed = base_cfg.train.seed + i
    cfg.model.intrinsics_head = head
    return cfg


def evaluate_run(run, data, drive: str, split: Path, max_pairs) -> tuple[dict, list]:
    """The run's intrinsics on its own sequence (the calibration's date K for per_sequence)
    with the eq. 9 bound: ``(row, gt)``."""
    from st_monodepth import evaluation
    from st_monodepth.data import kitti
    from st_monodepth.evaluation import protocols
    from st_monodepth.export import load_predictor
    predictor, meta = load_predictor(run=run.run_dir)
    entries = kitti.read_split(split)
    rotations = None
    poses = data.gt_poses(drive) if data.kind == "synthetic" else None
    if poses is not None:
        rel = evaluation.relative_poses_from_absolute(poses)
        idx = [e.frame - 1 for e in entries if 1 <= e.frame <= len(rel)]
        rotations = rel[idx, :3, :3]
    rep = protocols.evaluate_intrinsics(predictor, meta, data.raw_root, entries,
                                        gt_rotations=rotations, max_pairs=max_pairs)
    row = {**{nm: rep[nm]["learned"] for nm in INTRINSICS_NAMES},
           **{f"gt_{nm}": rep[nm]["gt"] for nm in INTRINSICS_NAMES},
           "r_y_rms": rep["fx"]["r_rad"], "r_x_rms": rep["fy"]["r_rad"],
           "bound_fx": rep["fx"]["bound_px"], "bound_fy": rep["fy"]["bound_px"],
           "fx_verdict": rep["fx"]["verdict"], "fy_verdict": rep["fy"]["verdict"],
           "bound_rotations": rep["bound_rotation_source"], "resolution": rep["resolution"],
           "n_pairs": rep["n_pairs"], "report": rep}
    return row, [rep[nm]["gt"] for nm in INTRINSICS_NAMES]


def run_tag(head: str, drive: str) -> str:
    """The run folder's name before its hash (the FC head's runs keep their older name)."""
    return f"intrinsics-{drive}" if head == "fc" else f"intrinsics-{head}-{drive}"


def footage_verdict(per_run: list[dict], aggs: dict) -> str:
    """Plain sentences: per focal length (and its principal point, which inherits its bound),
    how many sequences determine it by eq. 9 and how far the learned mean is from the truth."""
    lines = []
    for focal, centre in (("fx", "x0"), ("fy", "y0")):
        verdicts = [r[f"{focal}_verdict"] for r in per_run]
        counts = {v: verdicts.count(v) for v in ("determined", "weakly determined",
                                                  "not determined")}
        bounds = [r[f"bound_{focal}"] for r in per_run]
        errs = ", ".join(f"{head} {aggs[head][focal]['rel_error'] * 100:.1f} % / "
                         f"{aggs[head][centre]['rel_error'] * 100:.1f} %" for head in aggs)
        gt = per_run[0][f"gt_{focal}"]
        n_det = counts["determined"] + counts["weakly determined"]
        what = ("determines" if counts["determined"] == len(verdicts) else
                "weakly determines" if n_det == len(verdicts) else
                "does not determine" if n_det == 0 else "only partly determines")
        tally = ", ".join(f"{n} {v}" for v, n in counts.items() if n)
        lines.append(f"- The footage **{what} {focal}** (runs: {tally}; eq. 9 bound "
                     f"{min(bounds):.4g}-{max(bounds):.4g} px against {focal} = {gt:.1f} px); "
                     f"learned mean error {focal} / {centre}: {errs}."
                     + ("" if n_det else f" Its {focal} and {centre} values are what the "
                        "loss's flat direction left them at, not measurements."))
    return "\n".join(lines) + "\n"


def main(argv=None):
    args = parse_args(argv)
    quiet_tensorflow()
    base_cfg = C.load_config(args)
    n = int(C.scale_default(args, "intrinsics_runs", args.runs))
    if n < 1:
        raise ValueError("--runs must be >= 1")
    data = C.resolve_data(args, need_test=False)
    data, date, drives = sequences(args, data, n)

    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.observability import THRESHOLDS_TEXT

    split_dir = args.runs_dir / args.scale / data.kind / "intrinsics_splits"
    if args.dry_run:
        # The drives were found with both cameras by sequences(); each run trains on all
        # frames of its drive (the split is written when it trains).
        # A drive's split exists once its run has started: then the plan can say whether
        # that run is finished (reused) or partial.
        planned = []
        for head in args.heads:
            for i, drive in enumerate(drives):
                cfg, split = run_config(base_cfg, head, i), split_dir / f"{drive}.txt"
                planned.append(C.PlannedRun(
                    f"intrinsics ({head}) {date}/{drive}, seed {cfg.train.seed}", cfg,
                    C.run_dir_for(args, data, cfg, run_tag(head, drive), split)
                    if split.is_file() else None))
        return C.dry_run("intrinsics_study", args, dataclasses.replace(
            data, train_split=None, val_split=None, test_split=None), planned,
            base_cfg.data.src_offsets, need_test=False)
    per_run, learned = [], {head: [] for head in args.heads}
    gt = None
    runs = []
    progress = C.RunProgress(len(drives) * len(args.heads))
    for head in args.heads:
        for i, drive in enumerate(drives):
            frames = (list(range(int(data.meta["config"]["frames"]))) if data.kind == "synthetic"
                      else _frames_of(data.raw_root, date, drive))
            split = write_drive_split(split_dir / f"{drive}.txt", date, drive, frames)
            cfg = run_config(base_cfg, head, i)
            progress.start(f"{head} head, {drive}, seed {cfg.train.seed}, {cfg.train.steps} steps")
            run = C.train_or_reuse(C.run_dir_for(args, data, cfg, run_tag(head, drive), split),
                                   cfg, data.raw_root, split, None, data.fingerprint,
                                   progress=not args.no_progress)
            progress.done(run)
            runs.append(run)
            row, g = evaluate_run(run, data, drive, split, args.max_pairs)
            if gt is not None and not np.allclose(gt, g, rtol=1e-4):
                raise ValueError(f"{drive} has another calibration ({g}) than the first "
                                 f"sequence ({gt}); the study needs one calibration")
            gt = g
            learned[head].append([row[nm] for nm in INTRINSICS_NAMES])
            init = initial_intrinsics(cfg)
            per_run.append({"source": C.training_label(data, args.scale, run), "row": "run",
                            "head": head, "drive": drive, "seed": cfg.train.seed,
                            "steps": run.steps,
                            **{f"init_{nm}": (init[j] if init else None)
                               for j, nm in enumerate(INTRINSICS_NAMES)}, **row})

    aggs = {head: evaluation.intrinsics_report(np.asarray(learned[head]), gt)
            for head in args.heads}
    first_head = args.heads[0]
    agg = aggs[first_head]
    res = per_run[0]["resolution"]
    label = f"this implementation, {data.short} ({args.scale} scale, {runs[0].steps} steps)"
    n_runs = len(drives)
    main_rows = []
    for nm in INTRINSICS_NAMES:
        pm, ps, pg = P.TABLE3[nm]
        row = {"parameter": P.TABLE3_NAMES[nm], "ours_gt": agg[nm]["gt"],
               "paper": C.fmt_pm(pm, ps, ".1f"), "paper_gt": pg,
               "paper_err": abs(pm - pg) / pg * 100}
        for head in args.heads:
            a = aggs[head][nm]
            row[f"ours_{head}"] = C.fmt_pm(a["learned"], a["learned_std"] if n_runs > 1
                                           else None, ".1f")
            row[f"err_{head}"] = a["rel_error"] * 100
        main_rows.append(row)
    w, h = P.TABLE3_RESOLUTION
    main_cols = ["parameter"]
    main_headers = ["Camera parameter"]
    for head in args.heads:
        name = "" if head == "fc" else f" {HEAD_LABELS[head]}"
        main_cols += [f"ours_{head}", f"err_{head}"]
        main_headers += [f"Learned, ours{name} ({res})", f"error %{name}"]
    main_cols += ["ours_gt", "paper", "paper_gt", "paper_err"]
    main_headers += [f"GT ({res})", f"Learned, published ({w}x{h})", f"GT ({w}x{h})",
                     "error % (from published)"]
    floats = {"ours_gt": ".1f", "paper_gt": ".1f", "paper_err": ".1f",
              **{f"err_{head}": ".1f" for head in args.heads}}
    seq_cols = ["head", "drive", "seed", "init", "learned", "r_y_rms", "bound_fx", "fx_verdict",
                "r_x_rms", "bound_fy", "fy_verdict"]
    seq_headers = ["Head", "Sequence", "seed", "initial fx, fy, x0, y0", "learned fx, fy, x0, y0",
                   "r_y RMS (rad)", "δfx bound (px)", "fx verdict",
                   "r_x RMS (rad)", "δfy bound (px)", "fy verdict"]
    seq_rows = []
    for r in per_run:
        init = ", ".join("-" if r[f"init_{nm}"] is None else f"{r[f'init_{nm}']:.1f}"
                         for nm in INTRINSICS_NAMES)
        seq_rows.append({**r, "init": init,
                         "learned": ", ".join(f"{r[nm]:.1f}" for nm in INTRINSICS_NAMES)})

    report = C.Report("Table III - learned camera intrinsics", runs=len(runs))
    report.protocol = [
        f"data: {data.description()}",
        f"sequences: {len(drives)} drives of {date} sharing one calibration: "
        + ", ".join(drives),
        f"scale: {args.scale} (preset experiments/configs/{args.scale}.yaml); model: "
        f"{C.describe_config(base_cfg)}; {len(drives)} independent runs per head, train.seed "
        f"{base_cfg.train.seed}..{base_cfg.train.seed + len(drives) - 1} (random initial "
        "intrinsics drawn from the seed, the same draw for every head)",
        "intrinsics heads: " + "; ".join(HEAD_TEXT[head] for head in args.heads),
        *(f"run: {r.describe()}" for r in runs),
        f"learned = (fc) the mean prediction over the training sequence's (t, t-1) pairs, "
        f"(per_sequence) the learned K of the sequence's date; pixels at "
        f"the training resolution {res}; GT = the calibration scaled to {res}; mean ± std "
        "(sample std, ddof=1) over the runs; error % = |mean learned - GT| / GT",
        "observability bound (eq. 9): δfx < 2 fx² / (w² r_y), δfy < 2 fy² / (h² r_x) with "
        "the RMS per-pair yaw r_y and pitch r_x of the sequence, from "
        f"{per_run[0]['bound_rotations']}; verdict (st_monodepth/observability.py): "
        + THRESHOLDS_TEXT,
        f"published rows ({P.TABLE3_SOURCE}): {P.PAPER}, Table III - {P.TABLE3_RUNS} models "
        f"on ten 2011_09_28 sequences, image_02, pixels at {w}x{h}; the published 'error %' "
        "column is computed here from the published mean and GT",
    ]
    report.add("Table III (mean ± std over runs)", evaluation.format_markdown_table(
        main_rows, main_cols, floats, main_headers))
    report.add("What the footage determines", footage_verdict(per_run, aggs))
    report.add("Per sequence (this implementation)", evaluation.format_markdown_table(
        seq_rows, seq_cols, {"r_y_rms": ".2e", "r_x_rms": ".2e", "bound_fx": ".4g",
                             "bound_fy": ".4g"}, seq_headers))

    results = args.results
    csv_rows = [{k: v for k, v in r.items() if k != "report"} for r in per_run]
    for head in args.heads:
        a = aggs[head]
        csv_rows.append({"source": label, "row": "mean_std", "head": head,
                         "steps": runs[0].steps,
                         **{nm: a[nm]["learned"] for nm in INTRINSICS_NAMES},
                         **{f"{nm}_std": a[nm]["learned_std"] for nm in INTRINSICS_NAMES},
                         **{f"gt_{nm}": a[nm]["gt"] for nm in INTRINSICS_NAMES},
                         "resolution": res})
    csv_rows.append({"source": P.TABLE3_SOURCE, "row": "mean_std",
                     **{nm: P.TABLE3[nm][0] for nm in INTRINSICS_NAMES},
                     **{f"{nm}_std": P.TABLE3[nm][1] for nm in INTRINSICS_NAMES},
                     **{f"gt_{nm}": P.TABLE3[nm][2] for nm in INTRINSICS_NAMES},
                     "resolution": f"{w}x{h}"})
    csv_path = results / "table3.csv"
    evaluation.write_csv(csv_path, csv_rows, CSV_COLUMNS)
    tex = evaluation.format_latex_table(
        C.escaped_rows(main_rows, main_cols), main_cols, floats,
        [C.latex_escape(x) for x in main_headers], escape=False,
        caption=f"Table III: learned intrinsics ({label}; published: {P.TABLE3_SOURCE}). "
                "Pixels at the training resolution.", label="tab:intrinsics")
    tex_path = C.write_text(results / "table3.tex", tex)
    json_path = C.write_json(results / "table3.json", {
        "protocol": report.protocol, "provenance": report.provenance(), "heads": args.heads,
        "aggregate": agg, "aggregate_by_head": aggs,
        "runs": per_run,
        "published": P.TABLE3, "published_resolution": P.TABLE3_RESOLUTION})
    C.finish(report, results, "table3", [csv_path, tex_path, json_path])
    return 0


if __name__ == "__main__":
    run_main(main)
