#!/usr/bin/env python3
"""A qualitative depth figure in the spirit of the paper's Fig. 4: input image, predicted
depth and ground-truth depth for a few test images.

    python experiments/figures.py [--scale cpu|paper] [--run RUN | --model SAVEDMODEL]
        [--num-images 4] [--kitti-raw DIR ...] [--steps N] [--set section.key=value]

Without ``--run``/``--model`` the model is the one Table I evaluates (trained or reused with
the same options as table1.py). Images are spread evenly over the test split. GT: the dense
synthetic depth of ``DIR/gt/DRIVE/depth`` when the data has it, otherwise the sparse
Velodyne GT, dilated (nearest point wins) so that it is visible. Depth is shown as inverse
depth (near = bright, like the usual disparity figures) on one colour scale per row for
prediction and GT; the colour bar is labelled in metres; pixels without GT are grey. Each
row's title gives that image's Abs Rel (Garg crop, 80 m cap, no median scaling).

Writes ``results/depth_figure.png``.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from st_monodepth import experiments as C
from st_monodepth.cli import quiet_tensorflow, run_main


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    C.add_common_args(p)
    p.add_argument("--model", type=Path, help="a SavedModel exported by tools/export.py")
    p.add_argument("--num-images", type=int, default=4, help="rows of the figure (default 4)")
    p.add_argument("--gt", choices=["auto", "dense", "velodyne"], default="auto",
                   help="GT shown: dense synthetic depth, Velodyne (dilated), or auto (dense "
                        "when the data has it)")
    p.add_argument("--out", type=Path, help="output PNG (default <results>/depth_figure.png)")
    args = p.parse_args(argv)
    if args.run is not None and args.model is not None:
        p.error("give --run or --model, not both")
    if args.num_images < 1:
        p.error("--num-images must be >= 1")
    return args


def pick(entries: list, n: int) -> list:
    """n entries spread evenly over the list (first and last included)."""
    if len(entries) <= n:
        return list(entries)
    if n == 1:
        return [entries[len(entries) // 2]]
    step = (len(entries) - 1) / (n - 1)
    return [entries[round(i * step)] for i in range(n)]


def dilate_sparse(depth, size: int = 5):
    """Spread sparse depth points over ``size`` x ``size`` pixels, the nearest point winning
    (dilating inverse depth, so a far point never paints over a near one)."""
    import cv2
    import numpy as np
    inv = np.where(depth > 0, 1.0 / np.maximum(depth, 1e-6), 0.0).astype(np.float32)
    inv = cv2.dilate(inv, np.ones((size, size), np.uint8))
    return np.where(inv > 0, 1.0 / np.maximum(inv, 1e-12), 0.0)


def colourbar_ticks(vmin: float, vmax: float) -> list[float]:
    """Round depths (m) for an inverse-depth colour bar, at least 12 % of its length apart,
    so far depths (which crowd together in inverse depth) do not overprint each other."""
    keep: list[float] = []
    for d in (1, 2, 3, 5, 7, 10, 15, 20, 30, 50, 80):
        v = 1.0 / d
        if vmin <= v <= vmax and all(abs(v - 1.0 / k) >= 0.12 * (vmax - vmin) for k in keep):
            keep.append(d)
    return keep


def main(argv=None):
    args = parse_args(argv)
    quiet_tensorflow()
    from st_monodepth import evaluation
    from st_monodepth.evaluation import protocols
    from st_monodepth.data import kitti
    from st_monodepth.export import load_predictor
    import numpy as np

    data = C.resolve_data(args, need_raw=args.run is None and args.model is None)
    if data.test_split is None:
        raise ValueError("no test split (pass --test-split)")
    if args.dry_run:
        cfg = C.load_config(args)
        planned = [] if args.model is not None else \
            C.planned_model_runs(args, cfg, data, archs=["combined"])
        return C.dry_run("figures", args, data, planned, cfg.data.src_offsets)
    if args.model is not None:
        predictor, meta = load_predictor(model=args.model)
        source = f"SavedModel {args.model}"
    else:
        cfg = C.load_config(args)
        run = C.main_run(args, cfg, data)
        predictor, meta = load_predictor(run=run.run_dir)
        source = f"{C.training_label(data, args.scale, run)}; run {run.run_dir}"

    entries = pick(kitti.read_split(data.test_split), args.num_images)
    rows = []
    for e in entries:
        image = kitti.read_image(kitti.image_path(data.raw_root, e.date, e.drive, e.camera,
                                                  e.frame))
        pred = protocols.predict_depth(predictor, meta, image)
        dense = None
        if args.gt != "velodyne" and data.kind == "synthetic":
            dense = data.dense_gt(e.drive, e.frame)
        if args.gt == "dense" and dense is None:
            raise FileNotFoundError(f"no dense GT for {e} (only synthetic data has it)")
        if dense is not None:
            gt_eval = gt_show = dense
            gt_kind = "dense synthetic GT"
        else:
            gt_eval = kitti.gt_depth(data.raw_root, e)
            gt_show = dilate_sparse(gt_eval)
            gt_kind = "Velodyne GT (dilated)"
        m = evaluation.depth_metrics(gt_eval, pred)
        rows.append((e, image, pred, gt_show, gt_kind, m))

    plt = C.setup_matplotlib()
    import matplotlib.colors as mcolors
    h, w = rows[0][1].shape[:2]
    panel_w = 4.2
    panel_h = panel_w * h / w
    fig, axes = plt.subplots(len(rows), 3, squeeze=False, layout="constrained",
                             figsize=(3 * panel_w + 0.9, len(rows) * (panel_h + 0.35) + 0.4),
                             dpi=120)
    cmap = plt.get_cmap("magma").with_extremes(bad="0.55")     # grey where there is no GT
    for i, (e, image, pred, gt, gt_kind, m) in enumerate(rows):
        inv_pred = 1.0 / np.clip(pred, 1e-3, 80.0)
        valid = (gt > 1e-3) & (gt < 80.0)
        inv_gt = np.ma.masked_where(~valid, 1.0 / np.where(valid, gt, 1.0))
        both = np.concatenate([inv_pred.ravel(), inv_gt.compressed()])
        vmin, vmax = 1.0 / 80.0, float(np.percentile(both, 98))
        norm = mcolors.Normalize(vmin=vmin, vmax=max(vmax, vmin * 1.01))
        axes[i, 0].imshow(image)
        axes[i, 1].imshow(inv_pred, cmap=cmap, norm=norm)
        im = axes[i, 2].imshow(inv_gt, cmap=cmap, norm=norm)
        axes[i, 0].set_title(f"{e.drive} frame {e.frame}", fontsize=8)
        axes[i, 1].set_title(f"predicted depth (Abs Rel {m['abs_rel']:.3f}, RMSE "
                             f"{m['rmse']:.2f} m)", fontsize=8)
        axes[i, 2].set_title(gt_kind, fontsize=8)
        for ax in axes[i]:
            ax.set_xticks([])
            ax.set_yticks([])
        ticks = colourbar_ticks(norm.vmin, norm.vmax)
        cb = fig.colorbar(im, ax=list(axes[i]), fraction=0.015, pad=0.005,
                          ticks=[1.0 / d for d in ticks])
        cb.ax.set_yticklabels([f"{d} m" for d in ticks], fontsize=7)
    fig.suptitle(f"Input / predicted depth / GT (grey: no GT) - {source}", fontsize=9)
    out = args.out or args.results / "depth_figure.png"
    C.save_figure(fig, out, tight=False)
    print(f"# Depth figure\n\n- data: {data.description()}\n- model: {source}\n"
          f"- images: {len(rows)} of {data.test_split}; GT: {rows[0][4]}\n"
          f"- per-image Abs Rel: " + ", ".join(f"{r[5]['abs_rel']:.3f}" for r in rows))
    print(f"wrote: {out}")
    return 0


if __name__ == "__main__":
    run_main(main)
