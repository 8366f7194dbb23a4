"""Where the demo's t_ate comes from: each trained run's predicted frame-to-frame motions,
scored again with one part replaced by the ground truth's.

    python results/trajectory_errors/decompose.py DATA_ROOT RUN_DIR... > decompose.json

``DATA_ROOT`` is the synthetic dataset the runs were evaluated on (its ``odometry/``);
each ``RUN_DIR`` is an ``experiments/demo.py --out`` folder (``trajectories/NN_pred.txt``
and ``summary.json``). Per run and drive it prints t_ate (SE(3)-aligned, no scale, as the
demo) for:

- ``as_predicted``;
- ``true_rotation``: every step's rotation from the ground truth, the predicted translation;
- ``true_direction``: the translation's direction from the ground truth, its predicted length;
- ``true_scale``: every predicted translation scaled by the drive's least-squares factor;
- ``true_rotation_and_direction``: only the predicted translation lengths remain.

And the error statistics behind them, in the camera frame of the earlier frame (x right,
z forward, y down; yaw = rotation about y, rad, positive when the camera turns towards +x, to
the right): the translation scale (least squares of predicted on true lengths), the mean yaw
error on right turns, left turns (|true yaw| > 3 mrad) and
straight steps (< 1 mrad), and the mean lateral-to-forward ratio t_x / t_z, predicted minus
true. A principal point off by dx0 px moves the focus of expansion, which the network can
put back with t_x / t_z = -dx0 / fx; that product is printed beside it.
"""
import json
import sys
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from st_monodepth.data import kitti
from st_monodepth.evaluation.trajectory import (chain_relative_poses, load_trajectory,
                                                relative_poses_from_absolute,
                                                trajectory_metrics)

TURN_RAD, STRAIGHT_RAD = 3e-3, 1e-3


def _t_ate(gt, steps) -> float:
    poses = chain_relative_poses(steps, direction="cur_to_prev", initial_pose=gt[0])
    return round(float(trajectory_metrics(gt, poses, align="se3")["t_ate"]), 3)


def drive_errors(gt: np.ndarray, pred: np.ndarray) -> dict:
    """``gt``, ``pred``: ``[N, 4, 4]`` camera-to-world poses of one drive (m)."""
    g = relative_poses_from_absolute(gt, "cur_to_prev")
    p = relative_poses_from_absolute(pred, "cur_to_prev")
    tg, tp = g[:, :3, 3], p[:, :3, 3]
    ng, np_ = np.linalg.norm(tg, axis=1), np.linalg.norm(tp, axis=1)
    scale = float(np_ @ ng / (ng @ ng))
    yaw_g = Rotation.from_matrix(g[:, :3, :3]).as_rotvec()[:, 1]
    yaw_p = Rotation.from_matrix(p[:, :3, :3]).as_rotvec()[:, 1]
    right, left = yaw_g > TURN_RAD, yaw_g < -TURN_RAD          # y down: +yaw turns right
    straight = np.abs(yaw_g) < STRAIGHT_RAD

    def variant(rotation=False, direction=False, rescale=False):
        v = p.copy()
        if rotation:
            v[:, :3, :3] = g[:, :3, :3]
        if direction:
            v[:, :3, 3] = tg / np.maximum(ng, 1e-12)[:, None] * np_[:, None]
        if rescale:
            v[:, :3, 3] /= scale
        return _t_ate(gt, v)

    return {
        "t_ate": {"as_predicted": _t_ate(gt, p), "true_rotation": variant(rotation=True),
                  "true_direction": variant(direction=True), "true_scale": variant(rescale=True),
                  "true_rotation_and_direction": variant(rotation=True, direction=True)},
        "translation_scale": round(scale, 4),
        "yaw_error_mrad": {k: round(1e3 * float(np.mean(yaw_p[m] - yaw_g[m])), 2)
                           for k, m in (("left_turns", left), ("right_turns", right),
                                        ("straight", straight))},
        "true_yaw_mrad": {"left_turns": round(1e3 * float(np.mean(yaw_g[left])), 1),
                          "right_turns": round(1e3 * float(np.mean(yaw_g[right])), 1)},
        "steps": {"left_turns": int(left.sum()), "right_turns": int(right.sum()),
                  "straight": int(straight.sum())},
        "lateral_ratio_error": round(float(np.mean(tp[:, 0] / tp[:, 2] - tg[:, 0] / tg[:, 2])), 4),
    }


def run_errors(odom_root: Path, run: Path) -> dict:
    intr = json.loads((run / "summary.json").read_text())["intrinsics"]
    fx, dx0 = intr["fx"], intr["x0"]["learned"] - intr["x0"]["gt"]
    drives = {}
    for path in sorted((run / "trajectories").glob("*_pred.txt")):
        seq = path.name.split("_")[0]
        pred = load_trajectory(path).poses
        gt = kitti.OdometrySequence(odom_root, seq).poses[:len(pred)]
        drives[seq] = drive_errors(gt, pred)
    return {"fx_error": round(fx["learned"] / fx["gt"] - 1, 4), "x0_error_px": round(dx0, 2),
            "lateral_ratio_from_x0": round(-dx0 / fx["learned"], 4), "drives": drives}


def main(data_root: str, runs: list[str]) -> None:
    odom = Path(data_root) / "odometry"
    print(json.dumps({Path(r).name: run_errors(odom, Path(r)) for r in runs}, indent=1))


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2:])
