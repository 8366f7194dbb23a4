"""Learned intrinsics against the ground truth (Table III), with the observability bound of
eq. 9 and the verdict of :mod:`st_monodepth.observability`."""
from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np
from evo.core import lie_algebra as evo_lie

from .. import observability
from ..config import INTRINSICS_NAMES
from .trajectory import _nearest_rotation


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
    for i, name in enumerate(INTRINSICS_NAMES):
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
            for name in INTRINSICS_NAMES if name in report]
