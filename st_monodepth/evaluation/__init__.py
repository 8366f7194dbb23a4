"""Evaluation library: depth metrics (``depth``), trajectory metrics (``trajectory``), learned
intrinsics (``intrinsics``), table output (``tables``), and the protocols that run a predictor
over a dataset and score it (``protocols``: ``from st_monodepth.evaluation import protocols``).

Pure numpy plus the ``evo`` package (OpenCV only for the bilinear disparity resize), so it
can score predictions saved by any model without importing TensorFlow; only ``protocols``
runs a predictor (and imports TensorFlow when it does).

Conventions (docs/design.md):

* Depth maps are metres, disparities a fraction of the image width.
* Intrinsics are vectors ``(fx, fy, x0, y0)`` in pixels of the image they refer to.
* ``T_a_to_b`` maps points in camera a's coordinates to camera b's: ``X_b = R X_a + t``.
  The network predicts ``T_src_to_t``; for odometry src = frame k-1 and t = frame k, i.e.
  ``T_{k-1->k}`` (called ``T_prev_to_cur`` below).
* An absolute pose ``P_k`` is camera-k-to-world (``X_world = P_k X_k``), as in KITTI
  ``poses/XX.txt`` and TUM files. Hence ``P_k = P_{k-1} . inv(T_{k-1->k})``.

Protocols follow the reference implementations: Garg crop, GT in (1e-3, 80) m, predictions
clipped to [1e-3, 80] m, per-image metrics averaged over images, optional median scaling
(monodepth, monodepth2), monodepth's flip post-processing, SfMLearner/monodepth2 ATE-5 and
evo's APE with Umeyama alignment.
"""
from .depth import (DEPTH_METRIC_NAMES, EIGEN_CROP, GARG_CROP, crop_mask, depth_metrics, disparity_to_gt_depth,
                    evaluate_depth_set, garg_crop_mask, post_process_disparity, train_mean_baseline)
from .intrinsics import intrinsics_report, intrinsics_rows, observability_bound
from .tables import format_latex_table, format_markdown_table, parse_markdown_tables, write_csv
from .trajectory import (LoadedTrajectory, align_trajectory, ate5, ate5_from_relative, chain_relative_poses,
                         load_trajectory, pose_vectors_to_matrices, relative_poses_from_absolute, snippet_ate,
                         trajectory_metrics, write_kitti_poses, write_tum_trajectory)

__all__ = [
    # depth
    "GARG_CROP", "EIGEN_CROP", "garg_crop_mask", "crop_mask", "depth_metrics",
    "evaluate_depth_set", "disparity_to_gt_depth", "train_mean_baseline",
    "post_process_disparity", "DEPTH_METRIC_NAMES",
    # poses and trajectories
    "pose_vectors_to_matrices", "chain_relative_poses", "relative_poses_from_absolute",
    "trajectory_metrics", "align_trajectory", "ate5", "ate5_from_relative", "snippet_ate",
    "load_trajectory", "LoadedTrajectory", "write_kitti_poses", "write_tum_trajectory",
    # intrinsics
    "observability_bound", "intrinsics_report", "intrinsics_rows",
    # tables
    "format_markdown_table", "format_latex_table", "parse_markdown_tables", "write_csv",
]
