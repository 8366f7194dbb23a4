"""Evaluate depth (Table I), odometry (Table II), intrinsics (Table III) or any trajectory pair.

  st-evaluate depth (--run RUN | --model DIR | --predictions FILE.npy |
        --baseline train-mean --train-split LIST) --data RAW_ROOT --split LIST --json OUT.json
        [--median-scaling] [--post-process] [--corrected-gt]
  st-evaluate odometry (--run RUN | --model DIR) --data ODOM_DIR --sequences 00 04 05 07
  st-evaluate intrinsics (--run RUN | --model DIR) --data RAW_ROOT --split LIST
  st-evaluate trajectory --gt GT.txt --pred PRED.txt [--align se3|sim3|none]

Every command prints the protocol it used and writes JSON with --json.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from . import run_main


def _model_args(p, required=True):
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--run", help="training run folder")
    g.add_argument("--model", help="SavedModel directory from st-export")
    return g


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="command", required=True)

    d = sub.add_parser("depth", help="depth metrics against Velodyne GT (Table I)")
    g = _model_args(d, required=False)
    g.add_argument("--predictions", help=".npy of predicted depths [N, H, W] in metres, one per split line")
    g.add_argument("--baseline", choices=["train-mean"],
                   help="the Train Set Mean baseline (mean training GT depth: Velodyne, or a "
                        "synthetic dataset's dense GT where its training drives have no scans)")
    d.add_argument("--train-split", help="training split (for --baseline train-mean)")
    d.add_argument("--data", required=True, help="KITTI raw root")
    d.add_argument("--split", required=True, help="test split file")
    d.add_argument("--median-scaling", action="store_true", help="per-image median scaling (not metric; labelled)")
    d.add_argument("--post-process", action="store_true", help="flip post-processing")
    d.add_argument("--corrected-gt", action="store_true", help="camera-z GT instead of the published lidar-x quirk")
    d.add_argument("--max-images", type=int, help="evaluate only the first N lines")

    o = sub.add_parser("odometry", help="full-sequence t_ate / r_ate and ATE-5 (Table II)")
    _model_args(o)
    o.add_argument("--data", required=True, help="KITTI odometry root (sequences/, poses/)")
    o.add_argument("--sequences", nargs="+", default=["00", "04", "05", "07"])
    o.add_argument("--out", help="folder for the predicted trajectories and plots")
    o.add_argument("--max-frames", type=int)

    k = sub.add_parser("intrinsics", help="learned vs GT intrinsics with the observability bound (Table III)")
    _model_args(k)
    k.add_argument("--data", required=True, help="KITTI raw root")
    k.add_argument("--split", required=True)
    k.add_argument("--gt-poses", help="KITTI-format camera poses of the split's drive, for the "
                                      "bound (default: <data>/../gt/<drive>/poses.txt of every "
                                      "drive of the split, if all are present)")
    k.add_argument("--max-pairs", type=int)

    t = sub.add_parser("trajectory", help="evaluate a KITTI- or TUM-format trajectory pair")
    t.add_argument("--gt", required=True)
    t.add_argument("--pred", required=True)
    t.add_argument("--align", choices=["se3", "sim3", "none"], default="se3")

    for s in (d, o, k, t):
        s.add_argument("--json", help="write the result here")
    return p.parse_args(argv)


def _public(result):
    """Drop private arrays (keys starting with '_') before printing/writing JSON."""
    if isinstance(result, dict):
        return {k: _public(v) for k, v in result.items() if not str(k).startswith("_")}
    return result


def _emit(result, args, protocol_lines):
    for line in protocol_lines:
        print(f"# {line}")
    text = json.dumps(_public(result), indent=2, default=float)
    print(text)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(text + "\n")


def main(argv=None):
    args = parse_args(argv)
    import numpy as np
    from st_monodepth import evaluation
    from st_monodepth.evaluation import protocols
    from st_monodepth.data import kitti

    if args.command == "trajectory":
        gt = evaluation.load_trajectory(args.gt).poses
        pred = evaluation.load_trajectory(args.pred).poses
        r = evaluation.trajectory_metrics(gt, pred, align=args.align)
        return _emit(r, args, [r["definitions"]])

    if args.command == "depth":
        entries = kitti.read_split(args.split)[: args.max_images]
        if args.baseline:
            if not args.train_split:
                raise ValueError("--baseline train-mean needs --train-split")
            train = kitti.read_split(args.train_split)
            dataset = Path(args.data).parent
            if (dataset / "meta.json").is_file() and not args.corrected_gt:
                # A synthetic dataset (RAW_ROOT = DATASET/raw). With the generator's
                # `velodyne: test` its training drives have no scans; train_mean_row then takes
                # their dense GT, as the demo and the tables do (and the scans where they exist).
                from st_monodepth.experiments.scores import train_mean_row
                r = train_mean_row(dataset, train, entries)
            else:
                r = protocols.train_mean_depth(args.data, train, entries,
                                               corrected_gt=args.corrected_gt)
        elif args.predictions:
            preds = np.load(args.predictions, allow_pickle=False)
            if len(preds) != len(entries):
                raise ValueError(f"{args.predictions} holds {len(preds)} depth maps for "
                                 f"{len(entries)} split lines")
            gts = [kitti.gt_depth(args.data, e, args.corrected_gt) for e in entries]
            r = protocols.score_depth(gts, list(preds), args.median_scaling, args.corrected_gt)
        else:
            if not (args.run or args.model):
                raise ValueError("give one of --run, --model, --predictions or --baseline")
            from st_monodepth.export import load_predictor
            pred, meta = load_predictor(args.run, args.model)
            r = protocols.evaluate_depth(pred, meta, args.data, entries, args.median_scaling,
                                         args.post_process, args.corrected_gt)
        return _emit(r, args, [r["protocol"]])

    from st_monodepth.export import load_predictor
    pred, meta = load_predictor(args.run, args.model)
    if args.command == "odometry":
        r = protocols.evaluate_odometry(pred, args.data, args.sequences, out_dir=args.out,
                                        max_frames=args.max_frames)
        defs = next(iter(r.values()))["definitions"] if r else ""
        return _emit(r, args, [defs])

    entries = kitti.read_split(args.split)
    rotations = None
    gt_poses = Path(args.gt_poses) if args.gt_poses else None
    drives = sorted({e.drive for e in entries})
    pose_files = [gt_poses] if gt_poses is not None else [
        Path(args.data).parent / "gt" / drive / "poses.txt" for drive in drives]
    if gt_poses is not None or all(f.exists() for f in pose_files):
        # The bound is over the footage's rotations: every drive's frame-to-frame pairs.
        rotations = np.concatenate([
            evaluation.relative_poses_from_absolute(kitti.read_poses(f))[:, :3, :3]
            for f in pose_files])
    r = protocols.evaluate_intrinsics(pred, meta, args.data, entries, gt_rotations=rotations,
                                      max_pairs=args.max_pairs)
    return _emit(r, args, [f"learned intrinsics: mean over {r['n_pairs']} (t, t-1) pairs, pixels "
                           f"at the training resolution {r['resolution']}; bound (eq. 9) from "
                           f"{r['bound_rotation_source']}"])


if __name__ == "__main__":
    run_main(main)
