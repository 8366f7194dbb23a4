"""Evaluation protocols: run a predictor over a dataset and score it.

A *predictor* is anything with the exported interface (``depth(image)``, ``motion(image_t,
image_t_prime)``): a SavedModel loaded with ``tf.saved_model.load`` or the in-process module
of a training run (:func:`st_monodepth.export.load_predictor`). The metric arithmetic lives
in the other modules of :mod:`st_monodepth.evaluation`; this one only feeds them images,
ground truth and predictions, so ``tools/evaluate.py``, the experiment scripts and the demo
share one path.
"""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ..data import kitti
from ..predictors import intrinsics_for_date
from .depth import evaluate_depth_set, post_process_disparity, train_mean_baseline
from .intrinsics import intrinsics_report
from .trajectory import chain_relative_poses, trajectory_metrics, write_kitti_poses

DEPTH_PROTOCOL = ("Eigen-style depth protocol: GT from the Velodyne scan projected into image_02 "
                  "(P_rect_02 . R_rect_00 . T_velo_to_cam){gt}; Garg crop; GT and predictions "
                  "in [{min_d:g}, {max_d:g}] m; metrics per image, then averaged over images; "
                  "{scaling}{pp}.")


def _image(root, entry: kitti.SplitEntry) -> np.ndarray:
    return kitti.read_image(kitti.image_path(root, entry.date, entry.drive, entry.camera,
                                             entry.frame))


def predict_depth(predictor, meta: dict, image: np.ndarray, post_process: bool = False,
                  date: str | None = None) -> np.ndarray:
    """Metric depth ``[H, W]`` (metres) of one RGB uint8 image at its own size.

    ``post_process`` averages with the prediction on the mirrored image using monodepth's
    edge ramp; the disparity, not the depth, is averaged. ``date`` (the image's drive date)
    matters for a per_sequence export only: its depth uses the default fx, so it is rescaled
    to that date's learned fx (depth = B fx / d).
    """
    import tensorflow as tf
    out = predictor.depth(tf.constant(image[None]))
    depth = out["depth"].numpy()[0]
    if "intrinsics_per_calibration" in meta:
        fx_ratio = intrinsics_for_date(meta, date)[0] / float(meta["intrinsics_train"][0])
        depth = depth * np.float32(fx_ratio)
    if not post_process:
        return depth
    disp = out["disparity"].numpy()[0]
    flipped = predictor.depth(tf.constant(np.ascontiguousarray(image[None, :, ::-1])))
    disp_pp = post_process_disparity(disp, flipped["disparity"].numpy()[0][:, ::-1])
    # depth * disparity_px is the constant baseline * fx at this width.
    k = float(np.median(depth * disp))
    return k / np.maximum(disp_pp, 1e-6)


def evaluate_depth(predictor, meta: dict, root, entries: Sequence[kitti.SplitEntry],
                   median_scaling: bool = False, post_process: bool = False,
                   corrected_gt: bool = False, min_depth: float = 1e-3, max_depth: float = 80.0,
                   keep_predictions: bool = False) -> dict:
    """Table I metrics of a predictor on split entries, against Velodyne GT."""
    gts, preds = [], []
    for e in entries:
        gts.append(kitti.gt_depth(root, e, corrected=corrected_gt))
        preds.append(predict_depth(predictor, meta, _image(root, e), post_process, e.date))
    result = score_depth(gts, preds, median_scaling, corrected_gt, post_process, min_depth, max_depth)
    if keep_predictions:
        result["_predictions"], result["_gts"] = preds, gts
    return result


def score_depth(gts, preds, median_scaling=False, corrected_gt=False, post_process=False,
                min_depth=1e-3, max_depth=80.0) -> dict:
    if not gts:
        raise ValueError("no images to evaluate")
    result = evaluate_depth_set(gts, preds, min_depth=min_depth, max_depth=max_depth,
                                crop="garg", median_scaling=median_scaling)
    result["protocol"] = DEPTH_PROTOCOL.format(
        gt=", camera-z depth (corrected variant)" if corrected_gt else
        ", storing the lidar forward coordinate as published (monodepth/monodepth2 quirk)",
        min_d=min_depth, max_d=max_depth,
        scaling="per-image median scaling (LABELLED: not metric)" if median_scaling
        else "no median scaling (the model is metric)",
        pp="; flip post-processing" if post_process else "")
    return result


def train_mean_depth(root, train_entries: Sequence[kitti.SplitEntry], test_entries,
                     max_train_images: int | None = 200, corrected_gt: bool = False,
                     seed: int = 0) -> dict:
    """The "Train Set Mean" row: predict the mean training GT depth everywhere."""
    train_entries = list(train_entries)
    if max_train_images and len(train_entries) > max_train_images:
        idx = np.random.default_rng(seed).choice(len(train_entries), max_train_images, replace=False)
        train_entries = [train_entries[i] for i in sorted(idx)]
    mean = train_mean_baseline([kitti.gt_depth(root, e, corrected_gt) for e in train_entries])
    gts = [kitti.gt_depth(root, e, corrected_gt) for e in test_entries]
    preds = [np.full(g.shape, float(mean), np.float32) for g in gts]
    result = score_depth(gts, preds, corrected_gt=corrected_gt)
    result["train_mean_m"] = float(mean)
    result["n_train_images"] = len(train_entries)
    return result


def predict_sequence_motion(predictor, images) -> tuple[np.ndarray, np.ndarray]:
    """``T_{k-1 -> k}`` ``[N-1, 4, 4]`` and intrinsics ``[N-1, 4]`` (pixels of the image
    size) for consecutive frames of an iterable of RGB uint8 images."""
    import tensorflow as tf
    rel, intr, prev = [], [], None
    for img in images:
        cur = tf.constant(img[None])
        if prev is not None:
            m = predictor.motion(cur, prev)
            rel.append(m["T_t_prime_to_t"].numpy()[0].astype(np.float64))
            intr.append(m["intrinsics"].numpy()[0])
        prev = cur
    if not rel:
        raise ValueError("need at least two frames to predict motion")
    return np.stack(rel), np.stack(intr)


def evaluate_odometry(predictor, odom_root, sequences: Sequence[str], out_dir=None,
                      max_frames: int | None = None) -> dict:
    """Table II: chain predicted motion over whole odometry sequences, score vs poses/NN.txt.

    t_ate and r_ate after SE(3) alignment (no scale: the model is metric) plus ATE-5.
    The GT is camera 0's pose; image_2 is offset by ~6 cm without rotation, which the SE(3)
    alignment absorbs up to a sub-centimetre residual.
    """
    results = {}
    for seq in sequences:
        s = kitti.OdometrySequence(odom_root, seq)
        n = len(s) if max_frames is None else min(len(s), max_frames)
        rel, _ = predict_sequence_motion(predictor, (s.read_image(2, i) for i in range(n)))
        pred = chain_relative_poses(rel)
        gt = s.poses[:n]
        m = trajectory_metrics(gt, pred, align="se3")
        m["n_frames"] = n
        if out_dir is not None:
            out = Path(out_dir)
            out.mkdir(parents=True, exist_ok=True)
            write_kitti_poses(out / f"{s.seq}_pred.txt", pred)
            m["trajectory_file"] = str(out / f"{s.seq}_pred.txt")
            m["_gt"], m["_pred"] = gt, pred
        results[s.seq] = m
    return results


def evaluate_intrinsics(predictor, meta: dict, root, entries: Sequence[kitti.SplitEntry],
                        gt_rotations: np.ndarray | None = None, max_pairs: int | None = None) -> dict:
    """Table III: learned intrinsics (mean over (t, t-1) pairs, pixels of the training
    resolution) against the calibration scaled to that resolution, with the observability
    bound of eq. 9. A per_sequence export's K of a pair is its drive date's learned K
    (``predictors.intrinsics_for_date``: the default for a date it did not learn), not the
    default its ``motion`` returns.

    The bound uses the GT rotations of the pairs when given (synthetic data writes them);
    otherwise the predicted rotations stand in, and the report says so.
    """
    ds = kitti.RawDataset(root, entries, src_offsets=(-1,))
    if len(ds) == 0:
        raise ValueError("no (t, t-1) pairs in the split")
    samples = ds.samples[:max_pairs] if max_pairs else ds.samples
    tw, th = int(meta["train_width"]), int(meta["train_height"])
    per_date = "intrinsics_per_calibration" in meta
    learned, rots, gts = [], [], []
    import tensorflow as tf
    for s in samples:
        cur, prev = kitti.read_image(s.left[0]), kitti.read_image(s.left[1])
        m = predictor.motion(tf.constant(cur[None]), tf.constant(prev[None]))
        h, w = cur.shape[:2]
        k = m["intrinsics"].numpy()[0] * np.array([tw / w, th / h, tw / w, th / h])
        learned.append(intrinsics_for_date(meta, s.entry.date) if per_date else k)
        rots.append(m["rotation"].numpy()[0])
        gts.append(s.calib.intrinsics_at(tw, th))
    gt = np.mean(gts, axis=0)
    source = "ground-truth rotations"
    if gt_rotations is None:
        gt_rotations, source = np.asarray(rots), "predicted rotations (no GT poses given)"
    report = intrinsics_report(np.asarray(learned), gt, width=tw, height=th,
                               rotations=gt_rotations)
    report["n_pairs"] = len(samples)
    report["resolution"] = f"{tw}x{th}"
    report["bound_rotation_source"] = source
    return report
