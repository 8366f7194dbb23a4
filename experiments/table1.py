#!/usr/bin/env python3
"""Table I (depth): train or reuse the combined model and the separate baseline (the same
config but for ``model.arch``), evaluate both on the test split, and print them next to the
paper's published KITTI rows.

    python experiments/table1.py [--scale cpu|paper] [--steps N] [--set section.key=value]
        [--kitti-raw DIR [--splits-dir DIR | --train-split F --test-split F]]
        [--run RUN] [--post-process] [--max-test-images N]

Measured rows (labelled with the data and training they come from), for each of the two
models (``--run RUN`` evaluates that one run instead, under its own arch):

* the model, metric depth (no median scaling), as the paper evaluates it;
* the same predictions median-scaled per image (labelled: not a metric result);
* with ``--post-process``, monodepth's flip post-processing (an "additional component");
* the Train Set Mean baseline on the same data: the mean training GT depth predicted
  everywhere. On KITTI, and on synthetic data whose training drives have Velodyne scans,
  that is ``protocols.train_mean_depth`` (training-set Velodyne GT). The synthetic default
  writes scans for the test drives only, so there the mean comes from the dense synthetic
  GT of the training drives (same crop and depth range) and the row says so.

Writes ``results/table1.md``, ``.csv``, ``.tex`` and ``.json`` (see experiments/C.py
for the data, run and output options).
"""
from __future__ import annotations

import argparse
import sys

from st_monodepth import experiments as C
from st_monodepth.cli import quiet_tensorflow, run_main
from st_monodepth.experiments import paper_results as P

COLUMNS = ["method", "type", "ac", "comb", "int", "abs_rel", "sq_rel", "rmse", "rmse_log",
           "a1", "a2", "a3", "source"]
HEADERS = ["Method", "Type", "A.C.", "Comb.", "Int.", "Abs Rel", "Sq Rel", "RMSE", "RMSE log",
           "δ<1.25", "δ<1.25²", "δ<1.25³", "Source"]
LATEX_HEADERS = ["Method", "Type", "A.C.", "Comb.", "Int.", "Abs Rel", "Sq Rel", "RMSE",
                 r"RMSE$_{log}$", r"$\delta<1.25$", r"$\delta<1.25^2$", r"$\delta<1.25^3$",
                 "Source"]
CSV_COLUMNS = ["method", "cite", "type", "ac", "comb", "int", "abs_rel", "sq_rel", "rmse",
               "rmse_log", "a1", "a2", "a3", "source", "n_images"]
FLOATS = {k: ".3f" for k in P.DEPTH_METRICS}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_common_args(p)
    p.add_argument("--post-process", action="store_true",
                   help="also report flip post-processing (twice the inference)")
    p.add_argument("--max-test-images", type=int,
                   help="evaluate only the first N test lines (quick checks)")
    p.add_argument("--max-train-mean-images", type=int, default=200,
                   help="training GT maps averaged for the Train Set Mean (default 200)")
    return p.parse_args(argv)


def published_rows() -> list[dict]:
    rows = []
    for r in (P.TABLE1_TRAIN_SET_MEAN,) + P.TABLE1_ROWS:
        method = r.method + (f" [{r.cite}]" if r.cite else "")
        rows.append({"method": method, "cite": r.cite, "type": r.type, "ac": r.ac,
                     "comb": r.comb, "int": r.intr, **r.metrics(),
                     "source": P.TABLE1_SOURCE})
    return rows


def measured_row(method, result, label, type_="ST", ac="N", comb="Y", intr="Y") -> dict:
    return {"method": method, "cite": "", "type": type_, "ac": ac, "comb": comb, "int": intr,
            **{k: result[k] for k in P.DEPTH_METRICS}, "source": label,
            "n_images": result.get("n_images")}


ARCH_NAMES = {"combined": "Ours (this implementation)",
              "separate": "Ours, separate pose CNN (this implementation)"}


def main(argv=None):
    args = parse_args(argv)
    quiet_tensorflow()
    cfg = C.load_config(args)
    data = C.resolve_data(args, need_raw=args.run is None)
    if data.test_split is None:
        raise ValueError("no test split (pass --test-split)")
    if args.dry_run:
        return C.dry_run("table1", args, data, C.planned_model_runs(args, cfg, data),
                         cfg.data.src_offsets)
    runs = C.model_runs(args, cfg, data)

    from st_monodepth.evaluation import protocols
    from st_monodepth.data import kitti
    from st_monodepth.export import load_predictor

    test_entries = kitti.read_split(data.test_split)[: args.max_test_images]
    evaluated = {}
    for arch, run in runs.items():
        predictor, meta = load_predictor(run=run.run_dir)
        print(f"evaluating the {arch} model on {len(test_entries)} test images ...",
              file=sys.stderr)
        metric = protocols.evaluate_depth(predictor, meta, data.raw_root, test_entries,
                                          keep_predictions=True)
        preds, gts = metric.pop("_predictions"), metric.pop("_gts")
        median = protocols.score_depth(gts, preds, median_scaling=True)
        pp = (protocols.evaluate_depth(predictor, meta, data.raw_root, test_entries,
                                       post_process=True) if args.post_process else None)
        evaluated[arch] = {"run": run, "meta": meta, "metric": metric, "median": median,
                           "post_processed": pp}
    tsm = None
    if data.train_split is not None:
        tsm = C.train_mean_row(data.synthetic_root or data.raw_root,
                               kitti.read_split(data.train_split), test_entries,
                               args.max_train_mean_images)

    ours = []
    if tsm is not None:
        ours.append(measured_row("Train Set Mean (this implementation)", tsm,
                                 f"this implementation, {data.short}", "D", "-", "-", "-"))
    for arch, e in evaluated.items():
        label = C.training_label(data, args.scale, e["run"])
        comb = "Y" if arch == "combined" else "N"
        name = ARCH_NAMES[arch]
        ours.append(measured_row(name, e["metric"], label, comb=comb))
        if e["post_processed"] is not None:
            ours.append(measured_row(f"{name}, flip post-processed", e["post_processed"],
                                     label, ac="Y", comb=comb))
    for arch, e in evaluated.items():
        ours.append(measured_row(f"{ARCH_NAMES[arch]}, median-scaled - NOT metric",
                                 e["median"], C.training_label(data, args.scale, e["run"]),
                                 comb="Y" if arch == "combined" else "N"))
    published = published_rows()

    from st_monodepth import evaluation
    report = C.Report("Table I - monocular depth", runs=len(evaluated))
    first = next(iter(evaluated.values()))
    report.protocol = [
        f"data: {data.description()}",
        f"scale: {args.scale} (preset experiments/configs/{args.scale}.yaml); models: "
        + "; ".join(C.describe_config(e["run"].cfg) for e in evaluated.values())
        + " (identical but for model.arch)",
        *[f"run ({arch}): {e['run'].describe()}" for arch, e in evaluated.items()],
        *[f"metric depth ({arch}) uses its learned focal length "
          f"fx={e['meta']['intrinsics_train'][0]:.2f} px (at {e['meta']['train_width']}x"
          f"{e['meta']['train_height']}) and the known baseline {e['meta']['baseline_m']:.4f} m"
          for arch, e in evaluated.items()],
        f"evaluation ({first['metric']['n_images']} test images): {first['metric']['protocol']}",
        "median-scaled rows: the same predictions, each multiplied by median(GT)/median(pred) "
        "(scale ratio median / std-over-median: " + "; ".join(
            f"{arch} {e['median']['scale_ratio_median']:.3f} / {e['median']['scale_ratio_std']:.3f}"
            for arch, e in evaluated.items()) + "); not a metric result",
    ]
    if args.post_process:
        report.protocol.append("post-processed rows: monodepth's flip post-processing of the "
                               "disparity (an additional component, hence A.C. = Y)")
    if tsm is not None:
        report.protocol.append(f"Train Set Mean (ours): {tsm['gt_source']}; predicts "
                               f"{tsm['train_mean_m']:.2f} m everywhere")
    report.protocol.append(
        f"published rows ({P.TABLE1_SOURCE}): copied from {P.PAPER}, Table I (KITTI Eigen "
        "split, 697 test images, Garg crop, 80 m cap; other methods as the paper quotes "
        "them). Rows measured on synthetic data are not comparable with them.")
    rows = published + ours
    report.add("Table I (published rows, then this implementation's)",
               evaluation.format_markdown_table(rows, COLUMNS, FLOATS, HEADERS))

    results = args.results
    csv_path = results / "table1.csv"
    evaluation.write_csv(csv_path, rows, CSV_COLUMNS)
    tex = evaluation.format_latex_table(
        C.escaped_rows(rows, COLUMNS), COLUMNS, FLOATS, LATEX_HEADERS, escape=False,
        caption="Table I: monocular depth. Rows marked 'this implementation' are measured "
                f"on {data.short} data; the rest are the published KITTI Eigen-split numbers.",
        label="tab:depth")
    tex_path = C.write_text(results / "table1.tex", tex)
    json_path = C.write_json(results / "table1.json", {
        "protocol": report.protocol, "provenance": report.provenance(),
        "data": data.description(), "train_set_mean": tsm, "rows": rows,
        "models": {arch: {"run": str(e["run"].run_dir), "steps": e["run"].steps,
                          "metric": e["metric"], "median_scaled": e["median"],
                          "post_processed": e["post_processed"]}
                   for arch, e in evaluated.items()}})
    C.finish(report, results, "table1", [csv_path, tex_path, json_path])
    return 0


if __name__ == "__main__":
    run_main(main)
