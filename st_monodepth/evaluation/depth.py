"""Depth metrics (Table I): crops, the per-image Eigen metrics, their mean over a test set,
the train-set-mean baseline, and monodepth's flip post-processing."""
from __future__ import annotations

from typing import Any, Sequence

import numpy as np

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
