"""Poses and trajectories (Table II): pose conversions and chaining, ATE-5, evo's APE after
alignment, and trajectory files (KITTI, TUM)."""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from evo.core import geometry as evo_geometry
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PosePath3D, PoseTrajectory3D
from evo.tools import file_interface as evo_files

from ..errors import STError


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


class TrajectoryFormatError(STError, ValueError):
    """A trajectory file that is not KITTI or TUM poses (names the file)."""


def _first_data_line(path: Path) -> str:
    try:
        with open(path, encoding="utf-8-sig") as f:
            for line in f:
                if line.strip() and not line.lstrip().startswith("#"):
                    return line
    except UnicodeDecodeError as e:
        raise TrajectoryFormatError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None
    raise TrajectoryFormatError(f"{path}: no pose lines")


def load_trajectory(path: str | os.PathLike) -> LoadedTrajectory:
    """Read a KITTI (12 numbers a line) or TUM (8 columns) trajectory file.

    The format is detected from the number of whitespace-separated fields of the first
    non-comment line; parsing is evo's ``file_interface``. TUM quaternions (qx qy qz qw)
    become rotation matrices.
    """
    path = Path(path)
    n_fields = len(_first_data_line(path).split())
    if n_fields not in (8, 12):
        raise TrajectoryFormatError(f"{path}: {n_fields} fields per line; expected 12 (KITTI) "
                                    "or 8 (TUM)")
    try:
        if n_fields == 12:
            traj = evo_files.read_kitti_poses_file(str(path))
            return LoadedTrajectory(np.array(traj.poses_se3, dtype=np.float64), None, "kitti")
        traj = evo_files.read_tum_trajectory_file(str(path))
        return LoadedTrajectory(np.array(traj.poses_se3, dtype=np.float64),
                                np.asarray(traj.timestamps, dtype=np.float64), "tum")
    except (evo_files.FileInterfaceException, ValueError, IndexError) as e:
        # evo names neither the file nor the line; this adds the file.
        raise TrajectoryFormatError(f"{path}: {e}") from None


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
