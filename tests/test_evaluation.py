"""Tests of st_monodepth.evaluation against hand-computed values and the evo package."""
from __future__ import annotations

import csv
import math
import os
from pathlib import Path

import numpy as np
import pytest
from evo.core import lie_algebra as lie
from evo.core import metrics as evo_metrics
from evo.core.trajectory import PosePath3D
from evo.tools import file_interface

from st_monodepth import evaluation as ev


def _kitti_shared() -> Path:
    env = os.environ.get("ST_KITTI_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "kitti"


KITTI_POSES_00 = _kitti_shared() / "odometry" / "poses" / "00.txt"


def _rot_y(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _se3(r: np.ndarray, t) -> np.ndarray:
    out = np.eye(4)
    out[:3, :3] = r
    out[:3, 3] = t
    return out


def _wiggly_trajectory(n: int = 60, seed: int = 0) -> np.ndarray:
    """Camera-to-world poses along a curving, slightly climbing path (not collinear)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n - 1)
    rot = np.stack([0.01 * np.sin(k / 5.0), 0.05 * np.sin(k / 9.0),
                    0.005 * np.cos(k / 7.0)], axis=1)
    trans = np.stack([0.05 * np.sin(k / 4.0), 0.02 * np.cos(k / 6.0),
                      1.0 + 0.1 * np.sin(k)], axis=1) + 0.01 * rng.standard_normal((n - 1, 3))
    return ev.chain_relative_poses(ev.pose_vectors_to_matrices(rot, trans))


# ------------------------------------------------------------------------------- depth

def test_depth_metrics_hand_computed():
    # Valid pairs (g, p): (2, 1), (4, 4), (8, 10); the GT 0 pixel is ignored.
    gt = np.array([[2.0, 4.0], [8.0, 0.0]])
    pred = np.array([[1.0, 4.0], [10.0, 5.0]])
    m = ev.depth_metrics(gt, pred, crop=None)
    assert m["n_valid"] == 3
    assert m["abs_rel"] == pytest.approx((1 / 2 + 0 / 4 + 2 / 8) / 3)            # 0.25
    assert m["sq_rel"] == pytest.approx((1 / 2 + 0 / 4 + 4 / 8) / 3)             # 1/3
    assert m["rmse"] == pytest.approx(math.sqrt((1 + 0 + 4) / 3))
    assert m["rmse_log"] == pytest.approx(
        math.sqrt((math.log(2) ** 2 + 0 + math.log(8 / 10) ** 2) / 3))
    # max(g/p, p/g) = 2, 1, 1.25: 1.25 is not < 1.25, so a1 = 1/3; 1.25^2 = 1.5625 and
    # 1.25^3 = 1.953 both admit 1 and 1.25 but not 2.
    assert m["a1"] == pytest.approx(1 / 3)
    assert m["a2"] == pytest.approx(2 / 3)
    assert m["a3"] == pytest.approx(2 / 3)
    assert "scale_ratio" not in m


def test_depth_metrics_min_max_masking_and_clipping():
    # GT 80 (not < 80) and 90 are excluded; predictions 100 and 0 are clipped to 80 / 1e-3.
    gt = np.array([[10.0, 80.0], [90.0, 20.0], [5e-4, 40.0]])
    pred = np.array([[100.0, 1.0], [1.0, 0.0], [3.0, 40.0]])
    m = ev.depth_metrics(gt, pred, crop=None)
    assert m["n_valid"] == 3            # 10, 20, 40
    assert m["abs_rel"] == pytest.approx((70 / 10 + (20 - 1e-3) / 20 + 0.0) / 3)
    assert m["rmse"] == pytest.approx(math.sqrt((70 ** 2 + (20 - 1e-3) ** 2 + 0) / 3))
    with pytest.raises(ValueError):
        ev.depth_metrics(np.zeros((3, 3)), np.ones((3, 3)), crop=None)


def test_median_scaling_restores_scaled_prediction():
    rng = np.random.default_rng(1)
    gt = rng.uniform(2.0, 70.0, size=(40, 60))
    gt[rng.random(gt.shape) < 0.5] = 0.0
    m = ev.depth_metrics(gt, 0.37 * gt, crop=None, median_scaling=True)
    assert m["scale_ratio"] == pytest.approx(1 / 0.37)
    assert m["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert m["rmse"] == pytest.approx(0.0, abs=1e-9)
    assert m["a1"] == 1.0
    unscaled = ev.depth_metrics(gt, 0.37 * gt, crop=None)
    assert unscaled["abs_rel"] == pytest.approx(0.63)


@pytest.mark.parametrize("h, w, rows, cols", [(375, 1242, (153, 370), (44, 1196)),
                                              (370, 1224, (151, 365), (43, 1179))])
def test_garg_crop_indices(h, w, rows, cols):
    mask = ev.garg_crop_mask(h, w)
    r = np.flatnonzero(mask.any(axis=1))
    c = np.flatnonzero(mask.any(axis=0))
    assert (r[0], r[-1]) == rows and (c[0], c[-1]) == cols
    assert mask.sum() == (rows[1] - rows[0] + 1) * (cols[1] - cols[0] + 1)


def test_crop_excludes_pixels_outside():
    gt = np.full((375, 1242), 10.0)
    pred = np.full_like(gt, 10.0)
    pred[:153] = 1.0          # wrong only above the crop
    assert ev.depth_metrics(gt, pred)["abs_rel"] == 0.0
    assert ev.depth_metrics(gt, pred, crop=None)["abs_rel"] > 0.0


def test_disparity_to_gt_depth():
    # Constant disparity 0.25 of the width at w = 4 with fx = 2 px there; GT 4x8:
    # fx_gt = 2 * 8/4 = 4 px, d_px = 0.25 * 8 = 2 px, depth = 0.5 * 4 / 2 = 1 m.
    depth = ev.disparity_to_gt_depth(np.full((2, 4), 0.25), 2.0, 0.5, (4, 8))
    assert depth.shape == (4, 8)
    np.testing.assert_allclose(depth, 1.0)
    # A horizontal ramp 0.1..0.4 upsampled x2 by bilinear with half-pixel centres:
    # output column 2 samples source x = (2 + 0.5)/2 - 0.5 = 0.75 -> disp 0.175.
    ramp = np.tile([0.1, 0.2, 0.3, 0.4], (2, 1))
    depth = ev.disparity_to_gt_depth(ramp, 2.0, 0.5, (4, 8))
    assert depth[1, 2] == pytest.approx(0.5 * 4.0 / (0.175 * 8))
    # Same size: no resize, depth = B fx / (disp w).
    d = ev.disparity_to_gt_depth(np.array([[0.1, 0.0]]), 100.0, 0.54, (1, 2))
    assert d[0, 0] == pytest.approx(0.54 * 100.0 / (0.1 * 2))
    assert np.isinf(d[0, 1])


def test_evaluate_depth_set_means_per_image():
    gt1 = np.array([[2.0, 4.0]])
    gt2 = np.array([[10.0, 10.0], [10.0, 10.0]])
    pred1 = np.array([[1.0, 4.0]])           # abs_rel (0.5 + 0) / 2 = 0.25
    pred2 = np.full((2, 2), 11.0)            # abs_rel 0.1 on all 4 pixels
    out = ev.evaluate_depth_set([gt1, gt2], [pred1, pred2], crop=None)
    # Per-image mean (0.25 + 0.1) / 2, not the pooled (0.5 + 0.4) / 6.
    assert out["abs_rel"] == pytest.approx(0.175)
    assert out["n_images"] == 2
    assert "no median scaling" in out["protocol"] and "2 images" in out["protocol"]
    with pytest.raises(ValueError, match="disparit"):
        ev.evaluate_depth_set([gt2], [np.ones((1, 1))], crop=None)
    # Disparity predictions at network size are resized and converted per image.
    disp = np.full((1, 1), 0.1)
    out = ev.evaluate_depth_set([gt2], [disp], crop=None, pred_kind="disparity",
                                fx_px=100.0, baseline_m=0.01)
    assert out["abs_rel"] == pytest.approx(0.0, abs=1e-12)   # 0.01 * 100 / (0.1 * 1) = 10
    scaled = ev.evaluate_depth_set([gt1, gt2], [3 * gt1, 0.5 * gt2], crop=None,
                                   median_scaling=True)
    assert scaled["abs_rel"] == pytest.approx(0.0, abs=1e-12)
    assert scaled["scale_ratio_median"] == pytest.approx((1 / 3 + 2) / 2)


def test_train_mean_baseline():
    a = np.array([[2.0, 0.0], [4.0, 90.0]])   # valid: 2, 4
    b = np.array([[6.0, 6.0], [0.0, 0.0]])    # valid: 6, 6
    # Pooled over valid pixels: (2 + 4 + 6 + 6) / 4, not mean of image means (3 + 6) / 2.
    assert ev.train_mean_baseline([a, b], crop=None) == pytest.approx(4.5)
    per_px = ev.train_mean_baseline([a, b], crop=None, per_pixel=True)
    np.testing.assert_allclose(per_px, [[4.0, 6.0], [4.0, 4.5]])


def test_cli_train_mean_on_synthetic_data_without_training_scans(tmp_path):
    """``st-evaluate depth --baseline train-mean`` on a synthetic dataset whose training drives
    have no Velodyne scans (the generator's ``velodyne: test``) takes their dense GT, as the
    demo does, instead of failing on the first missing scan."""
    import json
    from st_monodepth.cli import evaluate
    from st_monodepth.data import kitti
    from st_monodepth.data.synthetic import SyntheticConfig, generate
    from st_monodepth.experiments.scores import train_mean_row
    root = tmp_path / "data"
    generate(root, SyntheticConfig(drives=3, frames=6, height=32, width=128, test_drives=1,
                                   val_drives=1, seed=4, velodyne="test"), log=None)
    train, test = (root / "splits" / f"{s}_files.txt" for s in ("train", "test"))
    e = kitti.read_split(train)[0]
    assert not kitti.velodyne_path(root / "raw", e.date, e.drive, e.frame).is_file()
    out = tmp_path / "baseline.json"
    evaluate.main(["depth", "--baseline", "train-mean", "--train-split", str(train),
                   "--data", str(root / "raw"), "--split", str(test), "--json", str(out)])
    r = json.loads(out.read_text())
    assert "dense synthetic GT" in r["gt_source"]
    expected = train_mean_row(root, kitti.read_split(train), kitti.read_split(test))
    assert r["abs_rel"] == pytest.approx(expected["abs_rel"])
    assert r["train_mean_m"] > 0


def test_post_process_ramp():
    w = 101                                   # x = i / 100
    disp = np.ones((3, w))
    flipped_back = np.full((3, w), 3.0)
    out = ev.post_process_disparity(disp, flipped_back)
    assert out.shape == (3, w)
    # Leftmost 5 % (x <= 0.05) only the flipped prediction, rightmost only the direct one.
    np.testing.assert_allclose(out[:, :6], 3.0)
    np.testing.assert_allclose(out[:, -6:], 1.0)
    # x = 0.07: l = 1 - 20 * 0.02 = 0.6, r = 0 -> 0.6 * 3 + 0.4 * mean(1, 3) = 2.6.
    assert out[0, 7] == pytest.approx(2.6)
    assert out[0, 100 - 7] == pytest.approx(0.6 * 1 + 0.4 * 2)
    # From x = 0.1 to 0.9: the plain average.
    np.testing.assert_allclose(out[:, 10:91], 2.0)


# ----------------------------------------------------------------------- trajectories

def test_pose_vectors_match_evo_exp():
    rng = np.random.default_rng(2)
    w = np.vstack([rng.normal(scale=0.3, size=(5, 3)), np.zeros((1, 3)), [[1e-10, 0, 0]]])
    t = rng.normal(size=(7, 3))
    mats = ev.pose_vectors_to_matrices(w, t)
    for i in range(7):
        np.testing.assert_allclose(mats[i, :3, :3], lie.so3_exp(w[i]), atol=1e-12)
        np.testing.assert_allclose(mats[i, :3, 3], t[i])


def test_chain_known_motion_and_inverse():
    # Frame 0 -> 1: drive 1 m forward (z); points ahead get 1 m closer, t_{0->1} = (0,0,-1).
    # Frame 1 -> 2: turn +90 deg about y in place; the camera's axes rotate by R_y(90), so
    # T_{1->2} = [R_y(90)^T | 0]. Frame 2 -> 3: 1 m forward again, now along world +x.
    t01 = _se3(np.eye(3), [0, 0, -1])
    t12 = _se3(_rot_y(math.pi / 2).T, [0, 0, 0])
    t23 = _se3(np.eye(3), [0, 0, -1])
    poses = ev.chain_relative_poses(np.stack([t01, t12, t23]))
    assert poses.shape == (4, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4))
    np.testing.assert_allclose(poses[1][:3, 3], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(poses[2][:3, 3], [0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(poses[3][:3, 3], [1, 0, 1], atol=1e-12)
    np.testing.assert_allclose(poses[3][:3, 2], [1, 0, 0], atol=1e-12)   # looks along +x
    # A world point seen from consecutive cameras obeys X_k = T_{k-1->k} X_{k-1}.
    x_w = np.array([3.0, -1.0, 7.0, 1.0])
    for k, t in enumerate([t01, t12, t23], start=1):
        x_prev = np.linalg.inv(poses[k - 1]) @ x_w
        x_cur = np.linalg.inv(poses[k]) @ x_w
        np.testing.assert_allclose(x_cur, t @ x_prev, atol=1e-12)
    rel = ev.relative_poses_from_absolute(poses)
    np.testing.assert_allclose(rel, np.stack([t01, t12, t23]), atol=1e-12)
    # The other direction: T_{k->k-1} chained by plain multiplication.
    back = ev.relative_poses_from_absolute(poses, direction="cur_to_prev")
    np.testing.assert_allclose(ev.chain_relative_poses(back, direction="cur_to_prev"),
                               poses, atol=1e-12)
    np.testing.assert_allclose(back, np.linalg.inv(rel), atol=1e-12)


def test_chain_random_round_trip_with_initial_pose():
    poses = _wiggly_trajectory(30)
    start = _se3(_rot_y(0.3), [5.0, 1.0, -2.0])
    moved = np.einsum("ij,njk->nik", start, poses)
    rebuilt = ev.chain_relative_poses(ev.relative_poses_from_absolute(moved),
                                      initial_pose=moved[0])
    np.testing.assert_allclose(rebuilt, moved, atol=1e-10)


def test_identical_trajectories_zero_error():
    poses = _wiggly_trajectory()
    for align in ("se3", "sim3", "none"):
        m = ev.trajectory_metrics(poses, poses, align=align)
        assert m["t_ate"] == pytest.approx(0.0, abs=1e-9)
        assert m["r_ate"] == pytest.approx(0.0, abs=1e-7)
        assert m["ate5_mean"] == pytest.approx(0.0, abs=1e-12)
        assert m["n_poses"] == 60 and m["align"] == align
        assert "rad" in m["definitions"] and "RMSE" in m["definitions"]


def test_rigid_and_scaled_predictions():
    gt = _wiggly_trajectory()
    offset = _se3(lie.so3_exp(np.array([0.1, -0.4, 0.2])), [3.0, -2.0, 10.0])
    rigid = np.einsum("ij,njk->nik", offset, gt)
    m = ev.trajectory_metrics(gt, rigid, align="se3")
    assert m["t_ate"] < 1e-9 and m["r_ate"] < 1e-7 and m["scale"] == 1.0
    m = ev.trajectory_metrics(gt, rigid, align="none")
    assert m["t_ate"] > 1.0 and m["r_ate"] == pytest.approx(
        np.linalg.norm([0.1, -0.4, 0.2]), rel=1e-9)
    # ATE-5 only sees relative motion: unaffected by the rigid offset.
    assert m["ate5_mean"] == pytest.approx(0.0, abs=1e-12)

    scaled = rigid.copy()
    scaled[:, :3, 3] *= 1.7
    m_sim = ev.trajectory_metrics(gt, scaled, align="sim3")
    assert m_sim["t_ate"] < 1e-9 and m_sim["r_ate"] < 1e-7
    assert m_sim["scale"] == pytest.approx(1 / 1.7)
    assert ev.trajectory_metrics(gt, scaled, align="se3")["t_ate"] > 1.0
    assert ev.trajectory_metrics(gt, scaled, align="none")["t_ate"] > 1.0
    assert m_sim["ate5_mean"] == pytest.approx(0.0, abs=1e-12)


def test_translation_offset_without_alignment():
    gt = _wiggly_trajectory()
    shifted = gt.copy()
    shifted[:, :3, 3] += [0.3, 0.0, -0.4]
    m = ev.trajectory_metrics(gt, shifted, align="none")
    assert m["t_ate"] == pytest.approx(0.5)
    assert m["r_ate"] == pytest.approx(0.0, abs=1e-7)


def test_slightly_non_orthonormal_rotations_are_accepted():
    # float32 network rotations chained over a sequence drift off SO(3); evo's so3_log
    # would refuse them, so they are projected back before the rotation error.
    gt = _wiggly_trajectory()
    pred = gt.copy()
    pred[::3, :3, :3] *= 1.0 + 1e-4
    m = ev.trajectory_metrics(gt, pred, align="se3")
    assert m["r_ate"] < 1e-6 and m["t_ate"] < 1e-9


def test_chained_float32_rotations_near_evo_tolerance_are_accepted():
    # Each step passes evo's SO(3) test on its own, but products of 150 of them (and of the
    # alignment) do not: a demo run failed this way before predictions were projected.
    rng = np.random.default_rng(3)
    steps = np.stack([_se3(lie.so3_exp(rng.normal(0, 0.02, 3)), rng.normal(0, 1, 3))
                      for _ in range(150)])
    noisy = steps.astype(np.float32).astype(np.float64)
    noisy[:, :3, :3] *= 1.0 + 5e-6
    gt = ev.chain_relative_poses(steps)
    pred = ev.chain_relative_poses(noisy)
    m = ev.trajectory_metrics(gt, pred, align="se3")
    assert m["r_ate"] < 1e-3 and np.isfinite(m["t_ate"])
    aligned = ev.align_trajectory(gt, pred)
    assert aligned.shape == gt.shape
    np.testing.assert_allclose(aligned[:, :3, 3], gt[:, :3, 3], atol=0.5)


def test_degenerate_alignment_raises():
    straight = np.stack([_se3(np.eye(3), [0, 0, k]) for k in range(5)])
    with pytest.raises(ValueError, match="Umeyama"):
        ev.trajectory_metrics(straight, straight, align="se3")


@pytest.fixture(scope="module")
def kitti_00_perturbed():
    """KITTI 00 GT and a prediction = GT + noise + drift + 5 % scale + rigid offset."""
    if not KITTI_POSES_00.exists():
        pytest.skip("shared KITTI poses not available")
    gt = ev.load_trajectory(KITTI_POSES_00)
    n = gt.poses.shape[0]
    rng = np.random.default_rng(3)
    pred = gt.poses.copy()
    pred[:, :3, 3] += 0.2 * rng.standard_normal((n, 3))                  # noise
    pred[:, :3, 3] += np.outer(np.arange(n), [2e-3, -1e-3, 1e-3])        # drift
    for i in range(n):                                                   # rotation noise
        pred[i, :3, :3] = pred[i, :3, :3] @ lie.so3_exp(2e-3 * rng.standard_normal(3))
    pred[:, :3, 3] *= 1.05
    offset = _se3(lie.so3_exp(np.array([0.02, 0.5, -0.01])), [10.0, -1.0, 4.0])
    return gt, np.einsum("ij,njk->nik", offset, pred)                   # rigid offset


@pytest.mark.parametrize("align", ["se3", "sim3"])
def test_agrees_with_evo_on_kitti_00(kitti_00_perturbed, align):
    gt, pred = kitti_00_perturbed
    assert gt.fmt == "kitti" and gt.poses.shape == (4541, 4, 4)

    ours = ev.trajectory_metrics(gt.poses, pred, align=align)

    ref = file_interface.read_kitti_poses_file(str(KITTI_POSES_00))
    est = PosePath3D(poses_se3=list(pred))
    est.align(ref, correct_scale=(align == "sim3"))
    for key, relation in (("t_ate", evo_metrics.PoseRelation.translation_part),
                          ("r_ate", evo_metrics.PoseRelation.rotation_angle_rad)):
        ape = evo_metrics.APE(relation)
        ape.process_data((ref, est))
        expected = ape.get_statistic(evo_metrics.StatisticsType.rmse)
        assert abs(ours[key] - expected) < 1e-9, key
    assert ours["t_ate"] > 0.1
    assert ours["n_poses"] == 4541
    assert np.isfinite(ours["ate5_mean"]) and ours["ate5_mean"] > 0


def test_kitti_00_without_alignment_is_plain_rmse(kitti_00_perturbed):
    # Independent of evo: with align="none" t_ate is the RMSE of the position differences.
    gt, pred = kitti_00_perturbed
    raw = ev.trajectory_metrics(gt.poses, pred, align="none")
    diff = pred[:, :3, 3] - gt.poses[:, :3, 3]
    assert raw["t_ate"] == pytest.approx(np.sqrt(np.mean(np.sum(diff ** 2, axis=1))),
                                         rel=1e-12)
    assert raw["t_ate"] > ev.trajectory_metrics(gt.poses, pred, align="sim3")["t_ate"]


def test_ate5_hand_example():
    # GT positions (0,0,i); prediction (0,0,2i) except the last frame at (1,0,8).
    gt = np.stack([_se3(np.eye(3), [0, 0, i]) for i in range(5)])
    pred = np.stack([_se3(np.eye(3), [0, 0, 2 * i]) for i in range(4)]
                    + [_se3(np.eye(3), [1, 0, 8])])
    # s = sum(i * 2i) / (sum(4 i^2) + 1) = 60/121; errors (0, 0, -i/121) for i < 4 and
    # (60/121, 0, -4/121) for i = 4: SSE = (0+1+4+9+16 + 3600) / 121^2; ATE = sqrt(SSE)/5.
    expected_full = math.sqrt(3630) / 121 / 5
    g_xyz = gt[:, :3, 3]
    p_xyz = pred[:, :3, 3]
    assert ev.snippet_ate(g_xyz, p_xyz) == pytest.approx(expected_full)
    # Only the prediction is shifted onto the GT start (GT snippets start at the origin).
    assert ev.snippet_ate(g_xyz, p_xyz - 2.0) == pytest.approx(expected_full)

    full = ev.ate5(gt, pred, full_snippets_only=True)
    assert full["n_snippets"] == 1
    assert full["mean"] == pytest.approx(expected_full) and full["std"] == 0.0

    # monodepth2 also starts snippets at frames 1, 2, 3 (4, 3 and 2 frames long).
    # Frames 1..4: g = 0,1,2,3 (z); p = (0,0,0),(0,0,2),(0,0,4),(1,0,6); s = 28/57;
    #   errors -1/57, -2/57 (z) and (28/57, 0, -3/57): sqrt(1+4+784+9)/57/4.
    # Frames 2..4: g = 0,1,2; p = (0,0,0),(0,0,2),(1,0,4); s = 10/21;
    #   errors (0,0,-1/21), (10/21, 0, -2/21): sqrt(1+100+4)/21/3.
    # Frames 3..4: g = 0,1; p = (0,0,0),(1,0,2); s = 2/5; error (0.4, 0, -0.2): sqrt(0.2)/2.
    expected = np.array([expected_full, math.sqrt(798) / 57 / 4, math.sqrt(105) / 21 / 3,
                         math.sqrt(0.2) / 2])
    for chaining in ("monodepth2", "sfmlearner"):     # identical without rotation
        out = ev.ate5(gt, pred, chaining=chaining)
        assert out["n_snippets"] == 4
        np.testing.assert_allclose(out["per_snippet"], expected, rtol=1e-12)
        assert out["mean"] == pytest.approx(expected.mean())
        assert out["std"] == pytest.approx(expected.std())


def test_ate5_chaining_conventions_with_rotation():
    gt = _wiggly_trajectory(12, seed=4)
    pred = _wiggly_trajectory(12, seed=5)
    gt_rel = ev.relative_poses_from_absolute(gt)
    pred_rel = ev.relative_poses_from_absolute(pred)
    # monodepth2, written out: local T = inv(inv(G_{i-1}) G_i); xyz of acc = acc @ T.
    expected = []
    for i in range(len(gt) - 1):
        xyz = []
        for rels in (gt_rel[i:i + 4], pred_rel[i:i + 4]):
            acc, pts = np.eye(4), [np.zeros(3)]
            for t in rels:
                acc = acc @ t
                pts.append(acc[:3, 3])
            xyz.append(np.array(pts))
        g, p = xyz
        p = p + (g[0] - p[0])
        s = np.sum(g * p) / np.sum(p ** 2)
        expected.append(np.sqrt(np.sum((s * p - g) ** 2)) / len(g))
    np.testing.assert_allclose(
        gt_rel, [np.linalg.inv(np.linalg.inv(gt[i - 1]) @ gt[i]) for i in range(1, 12)],
        atol=1e-12)
    out = ev.ate5(gt, pred, chaining="monodepth2")
    np.testing.assert_allclose(out["per_snippet"], expected, rtol=1e-10)
    # "sfmlearner" snippet positions are the frames' positions in the first frame.
    phys = ev.ate5(gt, pred, chaining="sfmlearner", full_snippets_only=True)
    i = 2
    g = np.array([(np.linalg.inv(gt[i]) @ gt[i + j])[:3, 3] for j in range(5)])
    p = np.array([(np.linalg.inv(pred[i]) @ pred[i + j])[:3, 3] for j in range(5)])
    assert phys["per_snippet"][i] == pytest.approx(ev.snippet_ate(g, p), rel=1e-10)
    assert phys["n_snippets"] == 12 - 4
    assert not np.allclose(phys["per_snippet"], out["per_snippet"][:8])


# -------------------------------------------------------------------------- files

def test_trajectory_file_round_trip(tmp_path):
    poses = _wiggly_trajectory(20)
    ev.write_kitti_poses(tmp_path / "kitti.txt", poses)
    loaded = ev.load_trajectory(tmp_path / "kitti.txt")
    assert loaded.fmt == "kitti" and loaded.timestamps is None
    np.testing.assert_allclose(loaded.poses, poses, atol=1e-15)
    assert len((tmp_path / "kitti.txt").read_text().splitlines()[0].split()) == 12

    stamps = 0.1 * np.arange(20) + 3.0
    ev.write_tum_trajectory(tmp_path / "sub" / "tum.txt", poses, stamps)
    loaded = ev.load_trajectory(tmp_path / "sub" / "tum.txt")
    assert loaded.fmt == "tum"
    np.testing.assert_allclose(loaded.timestamps, stamps)
    np.testing.assert_allclose(loaded.poses, poses, atol=1e-12)

    (tmp_path / "bad.txt").write_text("# comment\n1 2 3 4 5 6 7\n")
    with pytest.raises(ValueError, match="12 \\(KITTI\\) or 8 \\(TUM\\)"):
        ev.load_trajectory(tmp_path / "bad.txt")


# ---------------------------------------------------------------------- intrinsics

def test_observability_bound_numeric():
    gt = (295.8, 489.2, 252.7, 124.9)
    b = ev.observability_bound(gt, 512, 256, np.array([[0.0, 0.02, 0.0]]))
    assert b["fx"] == pytest.approx(2 * 295.8 ** 2 / (512 ** 2 * 0.02))   # 33.38 px
    assert b["fx"] == pytest.approx(33.3777, abs=1e-4)
    assert math.isinf(b["fy"])                                           # no pitch
    # Matrices give the same as axis-angle; signs do not matter.
    rots = np.array([[0.005, -0.01, 0.0], [-0.005, 0.03, 0.001]])
    mats = ev.pose_vectors_to_matrices(rots, np.zeros((2, 3)))[:, :3, :3]
    b_vec = ev.observability_bound(gt, 512, 256, rots)
    b_mat = ev.observability_bound(gt, 512, 256, mats)
    r_y = math.sqrt((0.01 ** 2 + 0.03 ** 2) / 2)                         # RMS
    assert b_vec["r_y"] == pytest.approx(r_y)
    assert b_vec["fx"] == pytest.approx(2 * 295.8 ** 2 / (512 ** 2 * r_y))
    assert b_vec["fy"] == pytest.approx(2 * 489.2 ** 2 / (256 ** 2 * 0.005))
    assert b_mat["fx"] == pytest.approx(b_vec["fx"], rel=1e-9)
    assert b_mat["fy"] == pytest.approx(b_vec["fy"], rel=1e-9)
    med = ev.observability_bound(gt, 512, 256, rots, aggregate="median")
    assert med["r_y"] == pytest.approx(0.02)
    zero = ev.observability_bound(gt, 512, 256, np.zeros((3, 3)))
    assert math.isinf(zero["fx"]) and math.isinf(zero["fy"])


def test_intrinsics_report():
    gt = np.array([295.8, 489.2, 252.7, 124.9])
    learned = np.array([[297.0, 480.0, 254.0, 126.0], [299.8, 486.2, 255.6, 129.6]])
    rots = np.tile([[0.001, 0.1, 0.0]], (200, 1))   # 200 pairs: strong yaw, weak pitch
    rep = ev.intrinsics_report(learned, gt, width=512, height=256, rotations=rots)
    assert set(rep) == {"fx", "fy", "x0", "y0"}
    fx = rep["fx"]
    assert fx["learned"] == pytest.approx(298.4)
    assert fx["learned_std"] == pytest.approx(math.sqrt(2 * 1.4 ** 2))  # ddof=1 of 2
    assert fx["gt"] == 295.8
    assert fx["rel_error"] == pytest.approx(2.6 / 295.8)
    bound_fx = 2 * 295.8 ** 2 / (512 ** 2 * 0.1)                        # 6.68 px
    assert fx["bound_px"] == pytest.approx(bound_fx)
    assert fx["relative_bound"] == pytest.approx(bound_fx / 295.8)
    assert fx["verdict"] == "determined" and fx["observable"] is True     # 2 % of fx
    assert rep["x0"]["bound_px"] == pytest.approx(bound_fx)
    assert rep["x0"]["verdict"] == "determined"    # inherits fx
    bound_fy = 2 * 489.2 ** 2 / (256 ** 2 * 0.001)                      # 7303 px
    assert rep["fy"]["bound_px"] == pytest.approx(bound_fy)
    assert rep["fy"]["verdict"] == rep["y0"]["verdict"] == "not determined"    # 15 x fy
    assert rep["fy"]["observable"] is False
    # One pair alone carries too little signal, however strong its yaw.
    one = ev.intrinsics_report(learned, gt, width=512, height=256, rotations=rots[:1])
    assert one["fx"]["verdict"] == "not determined"
    assert rep["y0"]["learned"] == pytest.approx(127.8)
    single = ev.intrinsics_report(gt, gt)
    assert single["fx"]["rel_error"] == 0.0 and single["fx"]["learned_std"] == 0.0
    assert single["fx"]["bound_px"] is None and single["fx"]["verdict"] is None
    rows = ev.intrinsics_rows(rep)
    assert [r["parameter"] for r in rows] == ["fx", "fy", "x0", "y0"]


# -------------------------------------------------------------------------- tables

def test_table_formatters(tmp_path):
    rows = [{"method": "Ours", "abs_rel": 0.14123, "rmse": 5.6291, "note": None},
            {"method": "Train_mean", "abs_rel": 0.361, "rmse": float("nan")}]
    cols = ["method", "abs_rel", "rmse", "note"]
    md = ev.format_markdown_table(rows, cols, floatfmt={"abs_rel": ".3f", "rmse": ".2f"})
    assert md == ("| method | abs_rel | rmse | note |\n"
                  "|---|---|---|---|\n"
                  "| Ours | 0.141 | 5.63 | - |\n"
                  "| Train_mean | 0.361 | - | - |\n")
    tex = ev.format_latex_table(rows, cols, floatfmt=".3f", caption="Depth 80%",
                                label="tab:depth")
    assert "\\begin{tabular}{lccc}" in tex
    assert "Train\\_mean & 0.361 & - & - \\\\" in tex
    assert "abs\\_rel" in tex and "\\caption{Depth 80\\%}" in tex
    assert "\\label{tab:depth}" in tex
    raw = ev.format_latex_table(rows[:1], ["method", "abs_rel"], headers=["M", "$\\delta$"],
                                escape=False)
    assert "M & $\\delta$ \\\\" in raw and "\\begin{table}" not in raw
    ev.write_csv(tmp_path / "out" / "t.csv", rows, cols)
    with open(tmp_path / "out" / "t.csv", newline="") as f:
        read = list(csv.reader(f))
    assert read[0] == cols
    assert read[1] == ["Ours", "0.14123", "5.6291", ""]
    assert float(read[2][2]) != float(read[2][2])      # NaN survives as "nan"


def test_parse_markdown_tables_reads_back_what_format_markdown_table_wrote():
    from st_monodepth.evaluation import format_markdown_table, parse_markdown_tables
    rows = [{"name": "a", "x": 1.23456, "y": None}, {"name": "b", "x": 2.0, "y": 3}]
    text = ("intro | not a table\n\n" + format_markdown_table(rows, ["name", "x", "y"], ".2f")
            + "\nbetween\n\n" + format_markdown_table(rows[:1], ["name"], headers=["N"]))
    first, second = parse_markdown_tables(text)
    assert first == [{"name": "a", "x": "1.23", "y": "-"}, {"name": "b", "x": "2.00", "y": "3"}]
    assert second == [{"N": "a"}]
