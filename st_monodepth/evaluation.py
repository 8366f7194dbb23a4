"""Evaluation library: depth metrics, trajectory metrics, learned intrinsics, table output.

Pure numpy plus the ``evo`` package (OpenCV only for the bilinear disparity resize), so it
can score predictions saved by any model without importing TensorFlow.

Conventions (docs/design.md):

* Depth maps are metres, disparities a fraction of the image width.
* Intrinsics are vectors ``(fx, fy, x0, y0)`` in pixels of the image they refer to.
* ``T_a_to_b`` maps points in camera a's coordinates to camera b's: ``X_b = R X_a + t``.
  The network predicts ``T_src_to_t``; for odometry src = frame k-1 and t = frame k, i.e.
  ``T_{k-1->k}`` (called ``T_prev_to_cur`` below).
* An absolute pose ``P_k`` is camera-k-to-world (``X_world = P_k X_k``), as in KITTI
  ``poses/XX.txt`` and TUM files. Hence ``P_k = P_{k-1} . inv(T_{k-1->k})``.

Protocols follow the anchors (shared/notes/anchors.md section 1): Garg crop, GT in
(1e-3, 80) m, predictions clipped to [1e-3, 80] m, per-image metrics averaged over images,
optional median scaling, monodepth's flip post-processing, SfMLearner/monodepth2 ATE-5 and
evo's APE with Umeyama alignment.
"""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Sequence

import numpy as np
from evo.core import geometry as evo_geometry
from evo.core import lie_algebra as evo_lie
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface as evo_files

from . import observability

__all__ = [
    # depth
    "GARG_CROP", "EIGEN_CROP", "garg_crop_mask", "crop_mask", "depth_metrics",
    "evaluate_depth_set", "disparity_to_gt_depth", "train_mean_baseline",
    "post_process_disparity", "DEPTH_METRIC_NAMES",
    # poses and trajectories
    "pose_vectors_to_matrices", "chain_relative_poses", "relative_poses_from_absolute",
    "trajectory_metrics", "ate5", "ate5_from_relative", "snippet_ate",
    "load_trajectory", "LoadedTrajectory", "write_kitti_poses", "write_tum_trajectory",
    # intrinsics
    "observability_bound", "intrinsics_report", "intrinsics_rows",
    # tables
    "format_markdown_table", "format_latex_table", "write_csv",
]

# =========================================================================================
# Depth
# =========================================================================================

DEPTH_METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")

# Crops as fractions (top, bottom, left, right) of the GT image, half-open [top, bottom).
# Garg et al. (ECCV 2016), as used by monodepth --garg_crop and monodepth2 for eigen.
GARG_CROP = (0.40810811, 0.99189189, 0.03594771, 0.96405229)
# monodepth's "Eigen crop" (found by trial and error there); rarely what tables report.
EIGEN_CROP = (0.3324324, 0.91351351, 0.0359477, 0.96405229)


def crop_mask(h: int, w: int, crop: str | None = "garg") -> np.ndarray:
    """Boolean ``[h, w]`` mask of the evaluation crop: "garg", "eigen" or None (all).

    The fractional bounds are multiplied by the GT size and truncated to int, exactly as
    monodepth/monodepth2 do (``astype(np.int32)``), so row/column ranges match theirs.
    """
    mask = np.zeros((h, w), dtype=bool)
    if crop is None:
        mask[:] = True
        return mask
    fractions = {"garg": GARG_CROP, "eigen": EIGEN_CROP}.get(crop)
    if fractions is None:
        raise ValueError(f"crop must be 'garg', 'eigen' or None, got {crop!r}")
    top, bottom, left, right = fractions
    mask[int(top * h):int(bottom * h), int(left * w):int(right * w)] = True
    return mask


def garg_crop_mask(h: int, w: int) -> np.ndarray:
    """Garg crop as a boolean ``[h, w]`` mask.

    On 375x1242 this selects rows 153..370 and columns 44..1196 (inclusive); on 370x1224
    rows 151..365 and columns 43..1179 (slices 151:366, 43:1180).
    """
    return crop_mask(h, w, "garg")


def _valid_mask(gt: np.ndarray, min_depth: float, max_depth: float,
                crop: str | None) -> np.ndarray:
    # Strict inequalities on both ends, as every anchor does: GT 0 means "no lidar point".
    valid = (gt > min_depth) & (gt < max_depth)
    return valid & crop_mask(gt.shape[0], gt.shape[1], crop)


def depth_metrics(gt: np.ndarray, pred: np.ndarray, min_depth: float = 1e-3,
                  max_depth: float = 80.0, crop: str | None = "garg",
                  median_scaling: bool = False) -> dict[str, float]:
    """Standard depth metrics of one image.

    Args:
        gt: ``[H, W]`` ground-truth depth, metres; pixels without GT hold 0 (or anything
            outside ``(min_depth, max_depth)``) and are ignored.
        pred: ``[H, W]`` predicted depth, metres, already at GT resolution (use
            :func:`disparity_to_gt_depth` to get there from a network disparity).
        min_depth, max_depth: GT validity range (exclusive) and prediction clip range, m.
        crop: "garg" (default), "eigen" or None.
        median_scaling: multiply the prediction by ``median(gt) / median(pred)`` over the
            valid pixels before clipping (mono protocol; a stereo-trained metric model such
            as ours is normally evaluated without it).

    Returns:
        ``abs_rel``, ``sq_rel`` (m), ``rmse`` (m), ``rmse_log``, ``a1``, ``a2``, ``a3``
        (fractions in [0, 1]), ``n_valid`` (pixels) and, with median scaling,
        ``scale_ratio``.
    """
    gt = np.asarray(gt, dtype=np.float64)
    pred = np.asarray(pred, dtype=np.float64)
    if gt.ndim != 2 or gt.shape != pred.shape:
        raise ValueError(f"gt and pred must both be [H, W] of the same shape, got "
                         f"{gt.shape} and {pred.shape}")
    valid = _valid_mask(gt, min_depth, max_depth, crop)
    g = gt[valid]
    p = pred[valid]
    if g.size == 0:
        raise ValueError("no valid ground-truth pixels inside the crop and depth range")

    out: dict[str, float] = {}
    if median_scaling:
        ratio = float(np.median(g) / np.median(p))
        p = p * ratio
        out["scale_ratio"] = ratio
    # Clip after scaling (monodepth2/SfMLearner order); also turns inf depth from zero
    # disparity into max_depth instead of poisoning the mean.
    p = np.clip(p, min_depth, max_depth)

    thresh = np.maximum(g / p, p / g)
    diff = g - p
    out.update(
        abs_rel=float(np.mean(np.abs(diff) / g)),
        sq_rel=float(np.mean(diff ** 2 / g)),
        rmse=float(np.sqrt(np.mean(diff ** 2))),
        rmse_log=float(np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2))),
        a1=float(np.mean(thresh < 1.25)),
        a2=float(np.mean(thresh < 1.25 ** 2)),
        a3=float(np.mean(thresh < 1.25 ** 3)),
        n_valid=int(g.size),
    )
    return out


def disparity_to_gt_depth(disp_fraction: np.ndarray, fx_px_at_width_w: float,
                          baseline_m: float, gt_shape: Sequence[int]) -> np.ndarray:
    """Metric depth at GT resolution from a network disparity (fraction of image width).

    The disparity, not the depth, is resized (OpenCV bilinear, half-pixel centres as in
    monodepth2): depth is a non-linear function of disparity, so interpolating depth would
    blur occlusion edges differently from the published protocols. A fraction-of-width
    disparity is resolution independent, so after resizing ``d_px = disp * W_gt`` and the
    focal length is rescaled to GT width, ``fx_gt = fx * W_gt / w``;
    ``depth = baseline * fx_gt / d_px`` (the GT width cancels).

    Args:
        disp_fraction: ``[h, w]`` disparity as a fraction of the width ``w``.
        fx_px_at_width_w: focal length in pixels at width ``w`` (the learned f̂x, or GT).
        baseline_m: stereo baseline, metres.
        gt_shape: ``(H_gt, W_gt)``.

    Returns:
        ``[H_gt, W_gt]`` float64 depth in metres; ``inf`` where the disparity is <= 0
        (clipped to max_depth by :func:`depth_metrics`).
    """
    disp = np.asarray(disp_fraction, dtype=np.float64)
    if disp.ndim != 2:
        raise ValueError(f"disp_fraction must be [h, w], got shape {disp.shape}")
    h_gt, w_gt = int(gt_shape[0]), int(gt_shape[1])
    w = disp.shape[1]
    if disp.shape != (h_gt, w_gt):
        import cv2  # local: only this function needs OpenCV

        disp = cv2.resize(disp, (w_gt, h_gt), interpolation=cv2.INTER_LINEAR)
    fx_gt = float(fx_px_at_width_w) * w_gt / w
    d_px = disp * w_gt
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(d_px > 0, float(baseline_m) * fx_gt / d_px, np.inf)
    return depth


def _depth_protocol(min_depth: float, max_depth: float, crop: str | None,
                    median_scaling: bool, n_images: int) -> str:
    crop_txt = {"garg": "Garg crop", "eigen": "Eigen crop", None: "no crop"}[crop]
    scale_txt = ("per-image median scaling" if median_scaling
                 else "no median scaling (metric)")
    return (f"{crop_txt}; GT valid in ({min_depth:g}, {max_depth:g}) m; predictions "
            f"clipped to [{min_depth:g}, {max_depth:g}] m; {scale_txt}; per-image metrics "
            f"averaged over {n_images} images")


def evaluate_depth_set(gts: Sequence[np.ndarray], preds: Sequence[np.ndarray],
                       min_depth: float = 1e-3, max_depth: float = 80.0,
                       crop: str | None = "garg", median_scaling: bool = False,
                       pred_kind: str = "depth",
                       fx_px: float | Sequence[float] | None = None,
                       baseline_m: float | Sequence[float] | None = None,
                       return_per_image: bool = False) -> dict[str, Any]:
    """Depth metrics over a test set: each metric computed per image, then averaged.

    Args:
        gts: list of ``[H_i, W_i]`` GT depth maps (metres; sizes may differ per drive).
        preds: list of predictions. With ``pred_kind="depth"`` they are depth maps (metres)
            that must already have the GT size. With ``pred_kind="disparity"`` they are
            fraction-of-width disparities at network resolution, converted by
            :func:`disparity_to_gt_depth` with ``fx_px`` (focal at network width; one value
            or one per image) and ``baseline_m`` (one value or one per image).
        min_depth, max_depth, crop, median_scaling: see :func:`depth_metrics`.
        return_per_image: also return the list of per-image metric dicts.

    Returns:
        The mean of each metric in ``DEPTH_METRIC_NAMES``, ``n_images``, ``protocol`` (a
        one-line description) and, with median scaling, ``scale_ratio_median`` and
        ``scale_ratio_std`` (std of ratio / median ratio, as monodepth2 prints).
    """
    if len(gts) != len(preds):
        raise ValueError(f"{len(gts)} GT maps but {len(preds)} predictions")
    if len(gts) == 0:
        raise ValueError("empty test set")
    if pred_kind not in ("depth", "disparity"):
        raise ValueError(f"pred_kind must be 'depth' or 'disparity', got {pred_kind!r}")
    n = len(gts)
    if pred_kind == "disparity":
        if fx_px is None or baseline_m is None:
            raise ValueError("pred_kind='disparity' needs fx_px and baseline_m")
        fxs = np.broadcast_to(np.asarray(fx_px, dtype=np.float64), (n,))
        baselines = np.broadcast_to(np.asarray(baseline_m, dtype=np.float64), (n,))

    per_image = []
    for i, (gt, pred) in enumerate(zip(gts, preds)):
        gt = np.asarray(gt)
        if pred_kind == "disparity":
            pred = disparity_to_gt_depth(pred, fxs[i], baselines[i], gt.shape)
        elif np.shape(pred) != gt.shape:
            # Resizing depth would not match any published protocol (anchors 1.5).
            raise ValueError(
                f"image {i}: prediction {np.shape(pred)} differs from GT {gt.shape}; pass "
                "disparities with pred_kind='disparity' so that the disparity is resized")
        per_image.append(depth_metrics(gt, pred, min_depth, max_depth, crop,
                                       median_scaling))

    out: dict[str, Any] = {k: float(np.mean([m[k] for m in per_image]))
                           for k in DEPTH_METRIC_NAMES}
    out["n_images"] = n
    if median_scaling:
        ratios = np.array([m["scale_ratio"] for m in per_image])
        med = float(np.median(ratios))
        out["scale_ratio_median"] = med
        out["scale_ratio_std"] = float(np.std(ratios / med))
    out["protocol"] = _depth_protocol(min_depth, max_depth, crop, median_scaling, n)
    if return_per_image:
        out["per_image"] = per_image
    return out


def train_mean_baseline(train_gts: Sequence[np.ndarray], min_depth: float = 1e-3,
                        max_depth: float = 80.0, crop: str | None = "garg",
                        per_pixel: bool = False) -> float | np.ndarray:
    """The "Train Set Mean" baseline of Table I: one depth predicted for every pixel.

    What is averaged (default, ``per_pixel=False``): every GT pixel of every training map
    that the evaluation would count — inside ``crop`` and with ``min_depth < gt <
    max_depth`` — pooled together, each pixel weighted equally (so images with more lidar
    returns weigh more; this is not a mean of per-image means). Returns a float in metres;
    predict ``np.full(gt.shape, value)`` for each test image.

    With ``per_pixel=True`` (all maps must share one shape) the mean is taken per pixel
    over the images that have a valid GT there, giving an ``[H, W]`` map in metres; pixels
    that never have GT get the pooled scalar mean, and pixels outside the crop are filled
    the same way (they are never scored).
    """
    if len(train_gts) == 0:
        raise ValueError("no training GT maps")
    total = 0.0
    count = 0
    sums = counts = None
    for gt in train_gts:
        gt = np.asarray(gt, dtype=np.float64)
        valid = _valid_mask(gt, min_depth, max_depth, crop)
        total += float(gt[valid].sum())
        count += int(valid.sum())
        if per_pixel:
            if sums is None:
                sums, counts = np.zeros(gt.shape), np.zeros(gt.shape)
            elif gt.shape != sums.shape:
                raise ValueError("per_pixel=True needs all GT maps to share one shape")
            sums += np.where(valid, gt, 0.0)
            counts += valid
    if count == 0:
        raise ValueError("no valid GT pixels in the training maps")
    scalar = total / count
    if not per_pixel:
        return scalar
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), scalar)


def post_process_disparity(disp: np.ndarray, disp_flipped_back: np.ndarray) -> np.ndarray:
    """monodepth's flip post-processing ("pp") of a disparity map.

    Args:
        disp: ``[..., H, W]`` disparity of the image.
        disp_flipped_back: ``[..., H, W]`` disparity predicted for the horizontally
            mirrored image, already mirrored back (``np.flip(d, -1)``) into the
            original frame.

    With x the normalised column in [0, 1] (``linspace(0, 1, W)``), the ramp is
    ``l(x) = 1 - clip(20 (x - 0.05), 0, 1)`` and ``r = l`` mirrored. Output
    ``= r * disp + l * disp_flipped_back + (1 - l - r) * mean``: the leftmost 5 % of
    columns come only from the flipped prediction (the stereo-trained left disparity has
    disocclusion artefacts at the left border, the mirrored one has them on the right),
    ramping to the plain average by 10 %; the right border is the mirror image of that.
    Units are those of the input.
    """
    disp = np.asarray(disp, dtype=np.float64)
    disp_fb = np.asarray(disp_flipped_back, dtype=np.float64)
    if disp.shape != disp_fb.shape:
        raise ValueError(f"shapes differ: {disp.shape} vs {disp_fb.shape}")
    w = disp.shape[-1]
    x = np.linspace(0.0, 1.0, w)
    l_mask = 1.0 - np.clip(20.0 * (x - 0.05), 0.0, 1.0)
    r_mask = l_mask[::-1]
    mean = 0.5 * (disp + disp_fb)
    return r_mask * disp + l_mask * disp_fb + (1.0 - l_mask - r_mask) * mean


# =========================================================================================
# Poses and trajectories
# =========================================================================================

def _as_pose_array(poses: Any, name: str) -> np.ndarray:
    """``[N, 4, 4]`` float64 from ``[N, 4, 4]`` or KITTI-style ``[N, 3, 4]`` input."""
    p = np.asarray(poses, dtype=np.float64)
    if p.ndim == 3 and p.shape[1:] == (3, 4):
        bottom = np.broadcast_to(np.array([0.0, 0.0, 0.0, 1.0]), (p.shape[0], 1, 4))
        p = np.concatenate([p, bottom], axis=1)
    if p.ndim != 3 or p.shape[1:] != (4, 4):
        raise ValueError(f"{name} must be [N, 4, 4] (or [N, 3, 4]), got shape {p.shape}")
    return p


def _se3_inverse(t: np.ndarray) -> np.ndarray:
    """Batched closed-form inverse of rigid transforms ``[..., 4, 4]``."""
    r_t = np.swapaxes(t[..., :3, :3], -1, -2)
    out = np.zeros_like(t)
    out[..., :3, :3] = r_t
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", r_t, t[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def _nearest_rotation(r: np.ndarray) -> np.ndarray:
    """Project ``[..., 3, 3]`` onto SO(3) (SVD, determinant fixed to +1)."""
    u, _, vt = np.linalg.svd(r)
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


def _sanitize_rotations(poses: np.ndarray) -> np.ndarray:
    """Re-orthonormalise rotations that evo would reject.

    evo's rotation metrics call ``so3_log``, which refuses matrices further than 1e-6 from
    SO(3). float32 network outputs chained over thousands of frames can drift past that,
    so only those poses are projected; valid ones (e.g. KITTI GT) are left bit-identical.
    The test is evo's ``is_so3`` (np.allclose, atol 1e-6, rtol 1e-5), vectorised.
    """
    r = poses[:, :3, :3]
    det_ok = np.abs(np.linalg.det(r) - 1.0) <= 1e-6 + 1e-5
    gram_err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3))
    orth_ok = np.all(gram_err <= 1e-6 + 1e-5 * np.eye(3), axis=(-1, -2))
    bad = ~(det_ok & orth_ok)
    if not bad.any():
        return poses
    out = poses.copy()
    out[bad, :3, :3] = _nearest_rotation(r[bad])
    return out


def pose_vectors_to_matrices(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """4x4 transforms from axis-angle rotations and translations (the network's outputs).

    Args:
        rotation: ``[..., 3]`` axis-angle (Rodrigues) vectors, radians.
        translation: ``[..., 3]`` translations, metres.

    Returns:
        ``[..., 4, 4]`` with ``R = exp([rotation]x)`` and ``t = translation``.
    """
    w = np.asarray(rotation, dtype=np.float64)
    t = np.asarray(translation, dtype=np.float64)
    theta = np.linalg.norm(w, axis=-1)[..., None, None]
    k = np.zeros(w.shape[:-1] + (3, 3))
    k[..., 0, 1], k[..., 0, 2] = -w[..., 2], w[..., 1]
    k[..., 1, 0], k[..., 1, 2] = w[..., 2], -w[..., 0]
    k[..., 2, 0], k[..., 2, 1] = -w[..., 1], w[..., 0]
    small = theta < 1e-8
    safe = np.where(small, 1.0, theta)
    # R = I + a K + b K^2 with K the skew matrix of the (unnormalised) vector; Taylor
    # coefficients below 1e-8 rad avoid 0/0.
    a = np.where(small, 1.0 - theta ** 2 / 6.0, np.sin(safe) / safe)
    b = np.where(small, 0.5 - theta ** 2 / 24.0, (1.0 - np.cos(safe)) / safe ** 2)
    out = np.zeros(w.shape[:-1] + (4, 4))
    out[..., :3, :3] = np.eye(3) + a * k + b * (k @ k)
    out[..., :3, 3] = t
    out[..., 3, 3] = 1.0
    return out


def chain_relative_poses(t_rel: np.ndarray, direction: str = "prev_to_cur",
                         initial_pose: np.ndarray | None = None) -> np.ndarray:
    """Absolute camera-to-world poses from relative motions.

    Args:
        t_rel: ``[N, 4, 4]`` relative transforms between consecutive frames.
            ``direction="prev_to_cur"`` (default, what the network predicts):
            ``t_rel[k-1] = T_{k-1->k}``, mapping points in camera k-1's coordinates into
            camera k's, so ``P_k = P_{k-1} . inv(T_{k-1->k})``.
            ``direction="cur_to_prev"``: ``t_rel[k-1] = T_{k->k-1}`` (the pose of camera k
            in camera k-1's frame), so ``P_k = P_{k-1} . T_{k->k-1}``.
        initial_pose: ``P_0`` (4x4), identity by default.

    Returns:
        ``[N + 1, 4, 4]`` poses ``P_0 .. P_N`` with ``X_world = P_k X_k`` (metres).
    """
    t_rel = _as_pose_array(t_rel, "t_rel")
    if direction == "prev_to_cur":
        steps = _se3_inverse(t_rel)
    elif direction == "cur_to_prev":
        steps = t_rel
    else:
        raise ValueError(f"direction must be 'prev_to_cur' or 'cur_to_prev', got "
                         f"{direction!r}")
    out = np.empty((t_rel.shape[0] + 1, 4, 4))
    out[0] = np.eye(4) if initial_pose is None else np.asarray(initial_pose, np.float64)
    for k in range(t_rel.shape[0]):
        out[k + 1] = out[k] @ steps[k]
    return out


def relative_poses_from_absolute(poses: np.ndarray,
                                 direction: str = "prev_to_cur") -> np.ndarray:
    """Inverse of :func:`chain_relative_poses`.

    Args:
        poses: ``[N + 1, 4, 4]`` camera-to-world poses.
        direction: "prev_to_cur" returns ``T_{k-1->k} = inv(P_k) . P_{k-1}`` (the
            network's target); "cur_to_prev" returns ``T_{k->k-1} = inv(P_{k-1}) . P_k``.

    Returns:
        ``[N, 4, 4]`` relative transforms (translations in metres).
    """
    p = _as_pose_array(poses, "poses")
    if direction == "prev_to_cur":
        return _se3_inverse(p[1:]) @ p[:-1]
    if direction == "cur_to_prev":
        return _se3_inverse(p[:-1]) @ p[1:]
    raise ValueError(f"direction must be 'prev_to_cur' or 'cur_to_prev', got "
                     f"{direction!r}")


def snippet_ate(gt_xyz: np.ndarray, pred_xyz: np.ndarray) -> float:
    """SfMLearner's ``compute_ate`` for one snippet, in metres.

    Translate the prediction so the first positions coincide (no rotation alignment: both
    snippets are expressed in their first frame), fit the least-squares scale
    ``s = sum<g_i, p_i> / sum ||p_i||^2``, and return ``sqrt(sum ||s p_i - g_i||^2) / N``.
    Note the division by N, not sqrt(N): the value is RMSE / sqrt(N), kept for
    comparability with published ATE-5 numbers.
    """
    g = np.asarray(gt_xyz, dtype=np.float64)
    p = np.asarray(pred_xyz, dtype=np.float64)
    p = p + (g[0] - p[0])[None, :]
    denom = float(np.sum(p ** 2))
    # A prediction that is all zeros after the shift has no defined scale; s = 0 then
    # reports the GT extent as the error instead of NaN.
    scale = float(np.sum(g * p)) / denom if denom > 0 else 0.0
    err = scale * p - g
    return float(np.sqrt(np.sum(err ** 2)) / g.shape[0])


def _snippet_positions(t_rel: np.ndarray, chaining: str) -> np.ndarray:
    """Positions of a snippet from its ``T_{k-1->k}`` transforms, first frame at 0."""
    acc = np.eye(4)
    xyz = [acc[:3, 3].copy()]
    for t in t_rel:
        if chaining == "monodepth2":
            # monodepth2 evaluate_pose.py dump_xyz: cam_to_world = cam_to_world . T with
            # T = T_{k-1->k}, taken literally (monodepth2 issue #143 questions it).
            acc = acc @ t
        else:
            # Physically: P_k = P_{k-1} . inv(T_{k-1->k}) = pose of frame k in frame 0.
            acc = acc @ _se3_inverse(t)
        xyz.append(acc[:3, 3].copy())
    return np.array(xyz)


def ate5_from_relative(gt_rel: np.ndarray, pred_rel: np.ndarray, track_length: int = 5,
                       chaining: str = "monodepth2",
                       full_snippets_only: bool = False) -> dict[str, Any]:
    """SfMLearner/monodepth2 snippet ATE ("ATE-5") from relative motions.

    Args:
        gt_rel, pred_rel: ``[N, 4, 4]`` ``T_{k-1->k}`` for k = 1..N (metres).
        track_length: frames per snippet (5).
        chaining: how positions are accumulated within a snippet.
            "monodepth2" (default): exactly monodepth2's ``dump_xyz``,
            ``acc = acc . T_{k-1->k}``, the protocol behind the published pair-network
            ATE-5 numbers. "sfmlearner": the physical positions of the snippet's frames in
            its first camera's frame, ``acc = acc . inv(T_{k-1->k})`` — what SfMLearner's
            own per-snippet GT files contain. Both are zero for a perfect prediction; they
            differ slightly when the camera rotates.
        full_snippets_only: monodepth2 starts a snippet at every frame 0..N-1, so the last
            ``track_length - 2`` snippets are shorter; True keeps only full snippets.

    Returns:
        ``mean`` and ``std`` (np.std, ddof=0, as monodepth2) over snippets of
        :func:`snippet_ate` (metres), ``n_snippets`` and ``per_snippet`` (array).
    """
    gt_rel = _as_pose_array(gt_rel, "gt_rel")
    pred_rel = _as_pose_array(pred_rel, "pred_rel")
    if gt_rel.shape != pred_rel.shape:
        raise ValueError(f"gt_rel {gt_rel.shape} and pred_rel {pred_rel.shape} differ")
    if chaining not in ("monodepth2", "sfmlearner"):
        raise ValueError(f"chaining must be 'monodepth2' or 'sfmlearner', got "
                         f"{chaining!r}")
    n_rel = gt_rel.shape[0]
    steps = track_length - 1
    last_start = n_rel - steps if full_snippets_only else n_rel - 1
    errors = []
    for i in range(0, last_start + 1):
        g = _snippet_positions(gt_rel[i:i + steps], chaining)
        p = _snippet_positions(pred_rel[i:i + steps], chaining)
        errors.append(snippet_ate(g, p))
    if not errors:
        raise ValueError(f"{n_rel} relative poses are too few for {track_length}-frame "
                         "snippets")
    errors = np.array(errors)
    return {"mean": float(np.mean(errors)), "std": float(np.std(errors)),
            "n_snippets": int(errors.size), "per_snippet": errors}


def ate5(gt_poses: np.ndarray, pred_poses: np.ndarray, track_length: int = 5,
         chaining: str = "monodepth2", full_snippets_only: bool = False) -> dict[str, Any]:
    """ATE-5 from absolute camera-to-world poses ``[N, 4, 4]`` (see ate5_from_relative).

    Both trajectories are first turned into ``T_{k-1->k} = inv(P_k) . P_{k-1}`` (as
    monodepth2 does for GT with ``inv(inv(G_{k-1}) . G_k)``), so any global rigid or scale
    offset of the prediction is irrelevant.
    """
    gt_poses = _as_pose_array(gt_poses, "gt_poses")
    pred_poses = _as_pose_array(pred_poses, "pred_poses")
    return ate5_from_relative(relative_poses_from_absolute(gt_poses),
                              relative_poses_from_absolute(pred_poses),
                              track_length, chaining, full_snippets_only)


_TRAJECTORY_DEFINITIONS = (
    "Poses are camera-to-world. Alignment ({align}) is evo's Umeyama on positions "
    "(se3: rotation+translation; sim3: plus scale; none: raw), applied to the whole "
    "prediction. t_ate = RMSE over poses of ||t_est,i - t_ref,i|| after alignment (m; evo "
    "APE translation_part). r_ate = RMSE over poses of the angle of "
    "E_i = inv(P_est,i) P_ref,i after alignment (rad; evo APE rotation_angle_rad). "
    "ate5_mean/std = SfMLearner/monodepth2 5-frame snippet ATE ({chaining} chaining, "
    "per-snippet first-position offset and least-squares scale, sqrt(SSE)/N, mean and "
    "std over {n_snippets} snippets; m; independent of the global alignment).")


def _aligned_paths(gt_poses, pred_poses, align: str):
    if align not in ("se3", "sim3", "none"):
        raise ValueError(f"align must be 'se3', 'sim3' or 'none', got {align!r}")
    gt = _sanitize_rotations(_as_pose_array(gt_poses, "gt_poses"))
    # Predictions are always projected: rotations that pass evo's SO(3) test one by one can
    # still fail it after the products taken in alignment and in the error E = inv(P_gt) P.
    pred = _as_pose_array(pred_poses, "pred_poses").copy()
    pred[:, :3, :3] = _nearest_rotation(pred[:, :3, :3])
    if gt.shape != pred.shape:
        raise ValueError(f"gt_poses {gt.shape} and pred_poses {pred.shape} differ")
    traj_ref = PosePath3D(poses_se3=list(gt))
    traj_est = PosePath3D(poses_se3=list(pred.copy()))
    scale = 1.0
    if align != "none":
        try:
            _, _, scale = traj_est.align(traj_ref, correct_scale=(align == "sim3"))
        except evo_geometry.GeometryException as exc:
            raise ValueError(f"Umeyama alignment failed ({exc}); use align='none' or "
                             "ATE-5 for short or straight trajectories") from exc
    return gt, pred, traj_ref, traj_est, float(scale)


def align_trajectory(gt_poses: np.ndarray, pred_poses: np.ndarray,
                     align: str = "se3") -> np.ndarray:
    """``pred_poses`` ``[N, 4, 4]`` mapped onto ``gt_poses`` by the same Umeyama fit that
    :func:`trajectory_metrics` scores (for plots)."""
    return np.asarray(_aligned_paths(gt_poses, pred_poses, align)[3].poses_se3)


def trajectory_metrics(gt_poses: np.ndarray, pred_poses: np.ndarray, align: str = "se3",
                       ate5_chaining: str = "monodepth2") -> dict[str, Any]:
    """Absolute trajectory errors of a full sequence, via evo.

    Args:
        gt_poses, pred_poses: ``[N, 4, 4]`` camera-to-world poses (e.g. KITTI GT and
            :func:`chain_relative_poses` of the network's ``T_{k-1->k}``), metres.
        align: "se3" (default; rigid Umeyama — our depth and hence trajectory are metric,
            so scale is not corrected), "sim3" (also scale, what the mono literature and
            ``evo_ape -as`` report) or "none".
        ate5_chaining: passed to :func:`ate5`.

    Returns:
        ``t_ate`` (m), ``r_ate`` (rad), ``r_ate_deg``, ``ate5_mean``, ``ate5_std`` (m),
        ``n_poses``, ``align``, ``scale`` (the Sim(3) scale applied; 1 otherwise) and
        ``definitions`` (a sentence stating all of the above).

    Raises:
        ValueError: if Umeyama alignment is degenerate (fewer than 3 poses or collinear
            positions); use ``align="none"`` or ATE-5 for such snippets.
    """
    gt, pred, traj_ref, traj_est, scale = _aligned_paths(gt_poses, pred_poses, align)

    stats = {}
    for key, relation in (("t_ate", evo_metrics.PoseRelation.translation_part),
                          ("r_ate", evo_metrics.PoseRelation.rotation_angle_rad)):
        ape = evo_metrics.APE(relation)
        ape.process_data((traj_ref, traj_est))
        stats[key] = float(ape.get_statistic(evo_metrics.StatisticsType.rmse))

    five = ate5(gt, pred, chaining=ate5_chaining)
    return {
        "t_ate": stats["t_ate"],
        "r_ate": stats["r_ate"],
        "r_ate_deg": math.degrees(stats["r_ate"]),
        "ate5_mean": five["mean"],
        "ate5_std": five["std"],
        "n_poses": int(gt.shape[0]),
        "align": align,
        "scale": float(scale),
        "definitions": _TRAJECTORY_DEFINITIONS.format(
            align=align, chaining=ate5_chaining, n_snippets=five["n_snippets"]),
    }


class LoadedTrajectory(NamedTuple):
    """A trajectory file's content: camera-to-world ``poses`` ``[N, 4, 4]`` (metres),
    ``timestamps`` ``[N]`` in seconds (None for KITTI files) and ``fmt`` ("kitti"/"tum")."""
    poses: np.ndarray
    timestamps: np.ndarray | None
    fmt: str


def _first_data_line(path: Path) -> str:
    with open(path, encoding="utf-8-sig") as f:
        for line in f:
            if line.strip() and not line.lstrip().startswith("#"):
                return line
    raise ValueError(f"{path}: no pose lines")


def load_trajectory(path: str | os.PathLike) -> LoadedTrajectory:
    """Read a KITTI (12 numbers a line) or TUM (8 columns) trajectory file.

    The format is detected from the number of whitespace-separated fields of the first
    non-comment line; parsing is evo's ``file_interface``. TUM quaternions (qx qy qz qw)
    become rotation matrices.
    """
    path = Path(path)
    n_fields = len(_first_data_line(path).split())
    if n_fields == 12:
        traj = evo_files.read_kitti_poses_file(str(path))
        return LoadedTrajectory(np.array(traj.poses_se3, dtype=np.float64), None, "kitti")
    if n_fields == 8:
        traj = evo_files.read_tum_trajectory_file(str(path))
        return LoadedTrajectory(np.array(traj.poses_se3, dtype=np.float64),
                                np.asarray(traj.timestamps, dtype=np.float64), "tum")
    raise ValueError(f"{path}: {n_fields} fields per line; expected 12 (KITTI) or 8 (TUM)")


def write_kitti_poses(path: str | os.PathLike, poses: np.ndarray) -> None:
    """Write ``[N, 4, 4]`` camera-to-world poses as KITTI lines (top 3x4, row-major)."""
    poses = _as_pose_array(poses, "poses")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    evo_files.write_kitti_poses_file(str(path), PosePath3D(poses_se3=list(poses)))


def write_tum_trajectory(path: str | os.PathLike, poses: np.ndarray,
                         timestamps: np.ndarray | None = None) -> None:
    """Write ``[N, 4, 4]`` poses as TUM lines "t tx ty tz qx qy qz qw".

    ``timestamps`` in seconds (e.g. KITTI ``times.txt``); frame indices 0..N-1 if None.
    """
    poses = _as_pose_array(poses, "poses")
    stamps = (np.arange(poses.shape[0], dtype=np.float64) if timestamps is None
              else np.asarray(timestamps, dtype=np.float64))
    if stamps.shape != (poses.shape[0],):
        raise ValueError(f"{stamps.shape[0]} timestamps for {poses.shape[0]} poses")
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    evo_files.write_tum_trajectory_file(
        str(path), PoseTrajectory3D(poses_se3=list(poses), timestamps=stamps))


# =========================================================================================
# Intrinsics
# =========================================================================================

INTRINSIC_NAMES = ("fx", "fy", "x0", "y0")


def _rotation_vectors(rotations: np.ndarray) -> np.ndarray:
    """``[M, 3]`` axis-angle vectors (rad) from ``[M, 3]`` vectors or ``[M, 3, 3]``."""
    r = np.asarray(rotations, dtype=np.float64)
    if r.ndim == 2 and r.shape[1] == 3:
        return r
    if r.ndim == 3 and r.shape[1:] == (3, 3):
        return np.array([evo_lie.so3_log(m if evo_lie.is_so3(m) else _nearest_rotation(m))
                         for m in r]).reshape(-1, 3)
    raise ValueError(f"rotations must be [M, 3] axis-angle or [M, 3, 3], got {r.shape}")


def _aggregate(values: np.ndarray, how: str) -> float:
    a = np.abs(values)
    if how == "rms":
        return float(np.sqrt(np.mean(a ** 2)))
    if how == "median":
        return float(np.median(a))
    if how == "mean":
        return float(np.mean(a))
    if how == "max":
        return float(np.max(a))
    raise ValueError(f"aggregate must be 'rms', 'median', 'mean' or 'max', got {how!r}")


def observability_bound(gt_intrinsics: Sequence[float], width: float, height: float,
                        rotations: np.ndarray, aggregate: str = "rms") -> dict[str, float]:
    """Eq. 9 of the paper: ``dfx < 2 fx^2 / (w^2 r_y)``, ``dfy < 2 fy^2 / (h^2 r_x)``.

    The bound is the focal error (pixels) that shifts the rotation-induced flow at the
    image border by about one pixel, so errors below it are not constrained by the
    temporal photometric loss.

    Args:
        gt_intrinsics: ``(fx, fy, x0, y0)`` in pixels at ``width`` x ``height``.
        width, height: image size the intrinsics and the network work at, pixels.
        rotations: rotations between adjacent frames, ``[M, 3]`` axis-angle (radians) or
            ``[M, 3, 3]`` matrices (e.g. GT ``T_{k-1->k}``). In camera coordinates (x right,
            y down, z forward) ``r_y`` is the yaw, the axis-angle component about y, and
            ``r_x`` the pitch, the component about x (exact for a pure yaw/pitch, first
            order otherwise). The sign is irrelevant (absolute values).
        aggregate: how the per-pair ``|r|`` are combined; "rms" (default), "median",
            "mean" or "max". RMS is the default because the focal-induced border
            residual of a pair is proportional to its rotation and the loss averages over
            pairs: the RMS rotation gives a one-pixel RMS residual over the set. "median"
            is the robust alternative (a typical pair).

    Returns:
        ``fx``, ``fy``: bounds in pixels (``inf`` when the aggregated rotation is 0, i.e.
        the focal is unobservable); ``r_x``, ``r_y``: aggregated angles (rad);
        ``n_pairs``; ``aggregate``.
    """
    fx, fy = float(gt_intrinsics[0]), float(gt_intrinsics[1])
    vecs = _rotation_vectors(rotations)
    if vecs.shape[0] == 0:
        raise ValueError("no rotations given")
    r_x = _aggregate(vecs[:, 0], aggregate)
    r_y = _aggregate(vecs[:, 1], aggregate)

    bound = observability.focal_bound
    return {"fx": bound(fx, float(width), r_y), "fy": bound(fy, float(height), r_x),
            "r_x": r_x, "r_y": r_y, "n_pairs": int(vecs.shape[0]), "aggregate": aggregate}


def intrinsics_report(learned: np.ndarray, gt: Sequence[float],
                      width: float | None = None, height: float | None = None,
                      rotations: np.ndarray | None = None,
                      aggregate: str = "rms") -> dict[str, dict[str, Any]]:
    """Learned vs. GT intrinsics (Table III) with the eq. 9 bound and the verdict.

    Args:
        learned: ``[N, 4]`` estimates (e.g. one per independent run, or per frame pair) or
            ``[4]``, as ``(fx, fy, x0, y0)`` pixels at ``width`` x ``height``.
        gt: ``[4]`` GT intrinsics at the same resolution.
        width, height, rotations, aggregate: for :func:`observability_bound`; without
            them ``bound_px``, ``verdict`` and ``observable`` are None.

    Returns:
        ``{"fx"|"fy"|"x0"|"y0": {learned (mean, px), learned_std (px, sample std ddof=1
        over the N estimates; 0 for N=1), gt (px), error_px (mean - gt), rel_error
        (|mean - gt| / gt), bound_px, relative_bound (bound / GT focal), verdict,
        observable (verdict == determined), r_rad, n_estimates}}``.
        The verdict is :func:`st_monodepth.observability.verdict` from the GT rotations and
        intrinsics (the same function as the trainer's self-diagnosis, which uses the
        predicted ones). The paper gives no bound for the principal point; x0 inherits the
        fx bound and verdict and y0 the fy ones.
    """
    est = np.atleast_2d(np.asarray(learned, dtype=np.float64))
    gt_v = np.asarray(gt, dtype=np.float64).reshape(-1)
    if est.shape[1] != 4 or gt_v.shape != (4,):
        raise ValueError(f"learned must be [N, 4] or [4] and gt [4], got {est.shape}, "
                         f"{gt_v.shape}")
    mean = est.mean(axis=0)
    std = est.std(axis=0, ddof=1) if est.shape[0] > 1 else np.zeros(4)
    bounds = verdicts = None
    if rotations is not None:
        if width is None or height is None:
            raise ValueError("width and height are needed with rotations")
        bounds = observability_bound(gt_v, width, height, rotations, aggregate)
        verdicts = observability.diagnose_rotations(gt_v, width, height,
                                                    _rotation_vectors(rotations))
    # Which focal bound and rotation axis each parameter inherits.
    source = {"fx": ("fx", "r_y"), "fy": ("fy", "r_x"), "x0": ("fx", "r_y"),
              "y0": ("fy", "r_x")}
    report: dict[str, dict[str, Any]] = {}
    for i, name in enumerate(INTRINSIC_NAMES):
        entry: dict[str, Any] = {
            "learned": float(mean[i]), "learned_std": float(std[i]), "gt": float(gt_v[i]),
            "error_px": float(mean[i] - gt_v[i]),
            "rel_error": float(abs(mean[i] - gt_v[i]) / abs(gt_v[i])),
            "bound_px": None, "relative_bound": None, "verdict": None, "observable": None,
            "r_rad": None, "n_estimates": int(est.shape[0]),
        }
        if bounds is not None:
            bkey, rkey = source[name]
            entry["bound_px"] = bounds[bkey]
            entry["r_rad"] = bounds[rkey]
            entry["relative_bound"] = bounds[bkey] / abs(gt_v[0 if bkey == "fx" else 1])
            entry["verdict"] = observability.verdict(entry["relative_bound"],
                                                     verdicts[name]["informative_pairs"])
            entry["observable"] = entry["verdict"] == observability.DETERMINED
        report[name] = entry
    return report


def intrinsics_rows(report: Mapping[str, Mapping[str, Any]]) -> list[dict[str, Any]]:
    """Table rows (one per parameter) from :func:`intrinsics_report`, for the formatters."""
    return [{"parameter": name, **report[name]}
            for name in INTRINSIC_NAMES if name in report]


# =========================================================================================
# Tables
# =========================================================================================

def _format_cell(value: Any, fmt: str) -> str:
    if value is None:
        return "-"
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if isinstance(value, (float, np.floating)):
        if math.isnan(value):
            return "-"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return format(float(value), fmt)
    return str(value)


def _cells(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
           floatfmt: str | Mapping[str, str]) -> list[list[str]]:
    def fmt_of(col: str) -> str:
        if isinstance(floatfmt, str):
            return floatfmt
        return floatfmt.get(col, ".4f")
    return [[_format_cell(row.get(c), fmt_of(c)) for c in columns] for row in rows]


def format_markdown_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                          floatfmt: str | Mapping[str, str] = ".4f",
                          headers: Sequence[str] | None = None) -> str:
    """A GitHub-markdown table. ``floatfmt`` is a format spec for every float column or a
    ``{column: spec}`` dict (default ".4f"); missing values, None and NaN print as "-"."""
    headers = list(columns) if headers is None else list(headers)
    body = _cells(rows, columns, floatfmt)
    lines = ["| " + " | ".join(headers) + " |",
             "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in body]
    return "\n".join(lines) + "\n"


_LATEX_ESCAPES = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$",
                  "#": r"\#", "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}",
                  "^": r"\textasciicircum{}"}


def _latex_escape(text: str) -> str:
    return "".join(_LATEX_ESCAPES.get(ch, ch) for ch in text)


def format_latex_table(rows: Sequence[Mapping[str, Any]], columns: Sequence[str],
                       floatfmt: str | Mapping[str, str] = ".4f",
                       headers: Sequence[str] | None = None,
                       caption: str | None = None, label: str | None = None,
                       escape: bool = True) -> str:
    """A LaTeX ``tabular`` (wrapped in ``table`` when a caption or label is given).

    With ``escape`` (default) cells, headers and caption are escaped (``_``, ``%``,
    ``&``...), so pass plain text; use ``escape=False`` to pass LaTeX such as
    ``$\\delta<1.25$`` headers. First column left-aligned, the rest centred.
    """
    headers = list(columns) if headers is None else list(headers)
    body = _cells(rows, columns, floatfmt)
    esc = _latex_escape if escape else (lambda text: text)
    spec = "l" + "c" * (len(columns) - 1)
    lines = [f"\\begin{{tabular}}{{{spec}}}", "\\hline",
             " & ".join(esc(h) for h in headers) + " \\\\", "\\hline"]
    lines += [" & ".join(esc(c) for c in r) + " \\\\" for r in body]
    lines += ["\\hline", "\\end{tabular}"]
    if caption is None and label is None:
        return "\n".join(lines) + "\n"
    wrapped = ["\\begin{table}[t]", "\\centering"]
    if caption is not None:
        wrapped.append(f"\\caption{{{esc(caption)}}}")
    if label is not None:
        wrapped.append(f"\\label{{{label}}}")
    return "\n".join(wrapped + lines + ["\\end{table}"]) + "\n"


def write_csv(path: str | os.PathLike, rows: Sequence[Mapping[str, Any]],
              columns: Sequence[str]) -> None:
    """Write ``rows`` (dicts) to a CSV with a header of ``columns``.

    Floats are written with full precision (repr) so the CSV is the machine-readable
    record; missing values and None are empty cells. Parent folders are created.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.writer(f)
        writer.writerow(list(columns))
        for row in rows:
            out = []
            for c in columns:
                v = row.get(c)
                if v is None:
                    out.append("")
                elif isinstance(v, (float, np.floating)):
                    out.append(repr(float(v)))
                elif isinstance(v, np.integer):
                    out.append(str(int(v)))
                else:
                    out.append(str(v))
            writer.writerow(out)
