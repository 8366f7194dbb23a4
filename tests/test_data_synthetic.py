"""The synthetic KITTI-format generator: layout, formats, and geometric ground truth.

The datasets here are tiny (64x208, a handful of frames) so the whole module runs in
seconds; the geometry checks use the project's KITTI readers, so they also cover the
contract between generator and readers (calibration chain, pixel conventions, splits).
"""
from __future__ import annotations

import hashlib
import json
import re
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from st_monodepth.data import kitti
from st_monodepth.data import synthetic as syn

REPO = Path(__file__).resolve().parents[1]
DATE = "2021_09_27"
W, H = 208, 64
INTR = dict(fx=118.0, fy=125.0, cx=101.3, cy=30.2)      # deliberately not KITTI's ratios
BASELINE = 0.55
FRAMES = 6


def tiny_config(**kw) -> syn.SyntheticConfig:
    base = dict(drives=2, frames=FRAMES, height=H, width=W, test_drives=1, val_drives=0,
                baseline=BASELINE, seed=3, date=DATE, **INTR)
    base.update(kw)
    return syn.SyntheticConfig(**base)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("syn") / "data"
    return out, syn.generate(out, tiny_config(), log=None)


def drives_of(meta: dict, split: str | None = None) -> list[str]:
    return [d["name"] for d in meta["drives"] if split is None or d["split"] == split]


def read_rgb(root: Path, drive: str, cam: int, k: int) -> np.ndarray:
    return kitti.read_image(kitti.image_path(root / "raw", DATE, drive, cam, k)).astype(np.float32) / 255


def read_gt_depth(root: Path, drive: str, k: int) -> np.ndarray:
    d = cv2.imread(str(root / "gt" / drive / "depth" / f"{k:010d}.png"), cv2.IMREAD_UNCHANGED)
    assert d is not None and d.dtype == np.uint16
    return d.astype(np.float32) / syn.DEPTH_PNG_SCALE


def bilinear(img: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Sample ``img`` [H, W, C] at sub-pixel (u, v) (pixel centres at integers); NaN outside."""
    out = cv2.remap(img.astype(np.float32), u.astype(np.float32).reshape(1, -1),
                    v.astype(np.float32).reshape(1, -1), cv2.INTER_LINEAR,
                    borderMode=cv2.BORDER_CONSTANT, borderValue=(np.nan,) * 4)
    return out.reshape(len(u), -1)


def project_velodyne(calib: kitti.RawCalibration, pts: np.ndarray):
    """The Eigen chain P_rect_02 R_rect_00 T_velo->cam: sub-pixel (u, v) and camera-2 z."""
    rect = np.eye(4)
    rect[:3, :3] = calib.R_rect_00
    h = np.c_[pts[:, :3], np.ones(len(pts))] @ (calib.P_rect_02 @ rect @ calib.T_velo_to_cam).T
    z = h[:, 2]
    return h[:, 0] / z, h[:, 1] / z, z


# ------------------------------------------------------------------------------------------
# Layout and formats
# ------------------------------------------------------------------------------------------
def test_layout(dataset):
    root, meta = dataset
    date_dir = root / "raw" / DATE
    for name in ("calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"):
        assert (date_dir / name).is_file()
    assert [d["name"] for d in meta["drives"]] == [f"{DATE}_drive_0001_sync", f"{DATE}_drive_0002_sync"]
    for drive in drives_of(meta):
        d = date_dir / drive
        for sub, ext in (("image_02", "png"), ("image_03", "png"), ("velodyne_points", "bin")):
            files = sorted(p.name for p in (d / sub / "data").iterdir())
            assert files == [f"{k:010d}.{ext}" for k in range(FRAMES)]
            assert len((d / sub / "timestamps.txt").read_text().splitlines()) == FRAMES
        assert sorted(p.name for p in (root / "gt" / drive / "depth").iterdir()) == \
            [f"{k:010d}.png" for k in range(FRAMES)]
        assert kitti.read_poses(root / "gt" / drive / "poses.txt").shape == (FRAMES, 4, 4)
        img = kitti.read_image(kitti.image_path(root / "raw", DATE, drive, 2, 0))
        assert img.shape == (H, W, 3) and img.dtype == np.uint8
        assert kitti.read_velodyne(kitti.velodyne_path(root / "raw", DATE, drive, 0)).shape[1] == 4
    for split in ("train", "val", "test"):
        assert (root / "splits" / f"{split}_files.txt").is_file()
    seq = root / "odometry" / "sequences" / "00"
    assert sorted(p.name for p in (seq / "image_2").iterdir()) == [f"{k:06d}.png" for k in range(FRAMES)]
    assert (seq / "image_3").is_dir() and (seq / "calib.txt").is_file() and (seq / "times.txt").is_file()
    assert (root / "odometry" / "poses" / "00.txt").is_file()


NUM = re.compile(r"^-?\d\.\d{6}e[+-]\d{2}$")


def _calib_lines(path: Path) -> list[tuple[str, list[str]]]:
    out = []
    for line in path.read_text().splitlines():
        key, _, val = line.partition(": ")
        out.append((key, val.split()))
    return out


@pytest.mark.parametrize("name", ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"])
def test_calibration_text_format(dataset, name):
    """Same keys in the same order as KITTI's files, '%e' numbers, a KITTI-style calib_time."""
    root, _ = dataset
    path = root / "raw" / DATE / name
    text = path.read_text()
    assert text.endswith("\n") and "\n\n" not in text and "-0.000000e+00" not in text
    lines = _calib_lines(path)
    assert lines[0][0] == "calib_time"
    assert re.fullmatch(r"\d{2}-[A-Z][a-z]{2}-\d{4} \d{2}:\d{2}:\d{2}", " ".join(lines[0][1]))
    for key, vals in lines[1:]:
        assert vals and all(NUM.match(v) for v in vals), (key, vals)
    keys = [k for k, _ in lines]
    expected = {
        "calib_cam_to_cam.txt": ["calib_time", "corner_dist"] + [
            f"{k}_{c:02d}" for c in range(4) for k in ("S", "K", "D", "R", "T", "S_rect", "R_rect", "P_rect")],
        "calib_velo_to_cam.txt": ["calib_time", "R", "T", "delta_f", "delta_c"],
        "calib_imu_to_velo.txt": ["calib_time", "R", "T"],
    }[name]
    assert keys == expected


@pytest.mark.parametrize("name", ["calib_cam_to_cam.txt", "calib_velo_to_cam.txt", "calib_imu_to_velo.txt"])
def test_calibration_keys_match_real_kitti(dataset, kitti_shared, name):
    root, _ = dataset
    real = _calib_lines(kitti_shared / "raw" / "2011_09_26" / name)
    ours = _calib_lines(root / "raw" / DATE / name)
    assert [k for k, _ in ours] == [k for k, _ in real]
    assert [len(v) for k, v in ours[1:]] == [len(v) for k, v in real[1:]]


def test_timestamps_format(dataset, kitti_shared):
    root, meta = dataset
    real = (kitti_shared / "raw" / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02"
            / "timestamps.txt").read_text().splitlines()[0]
    pattern = re.compile(r"^\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2}\.\d{9}$")
    assert pattern.match(real)
    drive = drives_of(meta)[0]
    for sub in ("image_02", "image_03", "velodyne_points"):
        lines = (root / "raw" / DATE / drive / sub / "timestamps.txt").read_text().splitlines()
        assert all(pattern.match(x) for x in lines)
        assert lines[0].startswith(DATE.replace("_", "-"))
    t = kitti.read_timestamps(root / "raw" / DATE / drive / "image_02" / "timestamps.txt")
    assert np.allclose(np.diff(t), 0.1, atol=1e-3)


def test_calibration_roundtrip(dataset):
    root, _ = dataset
    calib = kitti.load_raw_calibration(root / "raw" / DATE)
    assert calib.image_size == (W, H)
    assert (calib.fx, calib.fy, calib.cx, calib.cy) == pytest.approx(tuple(INTR.values()), abs=1e-4)
    assert calib.baseline_m == pytest.approx(BASELINE, abs=1e-5)
    assert calib.intrinsics_at(W, H) == pytest.approx(list(INTR.values()), abs=1e-3)
    # Rectified rig: same K for both colour cameras, pure x offsets, camera 2 ~6 cm left of 0.
    assert np.allclose(calib.P_rect_02[:, :3], calib.P_rect_03[:, :3])
    assert calib.P_rect_02[0, 3] == pytest.approx(INTR["fx"] * syn.CAM2_OFFSET_M, abs=1e-4)
    assert calib.P_rect_03[0, 3] == pytest.approx(-INTR["fx"] * (BASELINE - syn.CAM2_OFFSET_M), abs=1e-3)
    assert np.allclose(calib.P_rect_02[1:, 3], 0) and np.allclose(calib.P_rect_03[1:, 3], 0)
    # R_rect_00 is a small but real rotation (so the chain must use it).
    angle = np.degrees(np.arccos((np.trace(calib.R_rect_00) - 1) / 2))
    assert 0.2 < angle < 1.0
    # Unrectified keys are consistent: R_rect_0x R_0x = R_rect_00 for every camera.
    raw = kitti.read_calib_file(root / "raw" / DATE / "calib_cam_to_cam.txt")
    for c in range(4):
        r = raw[f"R_rect_{c:02d}"].reshape(3, 3) @ raw[f"R_{c:02d}"].reshape(3, 3)
        assert np.allclose(r, calib.R_rect_00, atol=2e-6)


def test_default_intrinsics_scale_kitti():
    c = syn.resolve_config(syn.SyntheticConfig())
    assert (c.width, c.height) == (416, 128)
    assert c.fx == pytest.approx(721.5377 * 416 / 1242)
    assert c.fy == pytest.approx(721.5377 * 128 / 375)
    assert c.cx == pytest.approx((609.5593 + 0.5) * 416 / 1242 - 0.5)
    assert c.cy == pytest.approx((172.854 + 0.5) * 128 / 375 - 0.5)
    assert c.baseline == pytest.approx(0.5327)
    assert (c.speed, c.yaw_rate) == (10.0, 0.05)


# ------------------------------------------------------------------------------------------
# Geometry: stereo, Velodyne and depth agree
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("k", [1, FRAMES - 1])
def test_stereo_velodyne_calibration_consistent(dataset, k):
    """Project the written scan with the written calibration (Eigen chain): the rendered depth
    there is the point's z, and the right image at x - fx B / z matches the left image."""
    root, meta = dataset
    drive = drives_of(meta)[0]
    calib = kitti.load_raw_calibration(root / "raw" / DATE)
    pts = kitti.read_velodyne(kitti.velodyne_path(root / "raw", DATE, drive, k))
    assert len(pts) > 1000
    u, v, z = project_velodyne(calib, pts)
    ok = (z > 1.0) & (u > 1) & (u < W - 2) & (v > 1) & (v < H - 2)
    u, v, z = u[ok], v[ok], z[ok]
    assert len(z) > 500
    # Renderer depth: inverse depth is affine in (u, v) on a plane, so bilinear interpolation
    # of 1/z is exact inside faces; lidar-camera parallax (occlusion) gives a few outliers.
    gt = read_gt_depth(root, drive, k)
    inv = np.where(gt > 0, 1.0 / np.maximum(gt, 1e-6), 0.0)
    z_r = 1.0 / bilinear(inv, u, v)[:, 0]
    rel = np.abs(z_r - z) / z
    assert np.median(rel) < 2e-3
    assert np.mean(rel < 0.01) > 0.85
    # Stereo: left at (u, v) == right at (u - fx B / z, v).
    left, right = read_rgb(root, drive, 2, k), read_rgb(root, drive, 3, k)
    d = calib.fx * calib.baseline_m / z
    l_ = bilinear(left, u, v)

    def err(disp):
        return np.nanmedian(np.abs(l_ - bilinear(right, u - disp, v)).mean(1))
    e_gt = err(d)
    assert e_gt < 0.01
    assert err(d * 1.3 + 1.0) > 4 * e_gt
    assert err(np.zeros_like(d)) > 4 * e_gt


def test_reader_depth_matches_renderer(dataset):
    """velodyne_to_depth(vel_depth=False) gives the renderer's depth. The reader keeps the
    reference code's pixel convention round(u) - 1, so its pixel (r, c) is our (r+1, c+1)."""
    root, meta = dataset
    drive = drives_of(meta, "test")[0]
    calib = kitti.load_raw_calibration(root / "raw" / DATE)
    k = 2
    pts = kitti.read_velodyne(kitti.velodyne_path(root / "raw", DATE, drive, k))
    sparse = kitti.velodyne_to_depth(calib, pts, cam=2, vel_depth=False)
    assert sparse.shape == (H, W)
    gt = read_gt_depth(root, drive, k)
    r, c = np.nonzero(sparse[:-1, :-1] > 0)
    assert len(r) > 300
    a, b = sparse[r, c], gt[r + 1, c + 1]
    rel = np.abs(a - b) / a
    assert np.median(rel) < 0.01
    assert np.mean(rel < 0.03) > 0.85
    # The lidar-x variant (published protocol) differs from camera z by the 27 cm offset.
    vx = kitti.velodyne_to_depth(calib, pts, cam=2, vel_depth=True)
    m = (vx > 0) & (sparse > 0)
    assert 0.1 < np.median(vx[m] - sparse[m]) < 0.5


def test_temporal_warp_with_gt_pose_and_depth(dataset):
    """Warping frame k+1 into k with GT depth of k and the GT poses reproduces frame k."""
    root, meta = dataset
    calib = kitti.load_raw_calibration(root / "raw" / DATE)
    uu, vv = np.meshgrid(np.arange(W), np.arange(H))
    for drive in drives_of(meta):
        poses = kitti.read_poses(root / "gt" / drive / "poses.txt")
        assert np.array_equal(poses[0], np.eye(4))
        for k in (0, FRAMES - 2):
            z = read_gt_depth(root, drive, k)
            x = np.stack([(uu - calib.cx) / calib.fx * z, (vv - calib.cy) / calib.fy * z, z], -1).reshape(-1, 3)
            t = np.linalg.inv(poses[k + 1]) @ poses[k]
            y = x @ t[:3, :3].T + t[:3, 3]
            u1 = calib.fx * y[:, 0] / y[:, 2] + calib.cx
            v1 = calib.fy * y[:, 1] / y[:, 2] + calib.cy
            img0, img1 = read_rgb(root, drive, 2, k), read_rgb(root, drive, 2, k + 1)
            warped = bilinear(img1, u1, v1)
            valid = (z.ravel() > 0) & ~np.isnan(warped[:, 0]) & (y[:, 2] > 0.5)
            assert valid.mean() > 0.5
            e = np.abs(warped - img0.reshape(-1, 3)).mean(1)[valid]
            e_id = np.abs(img1 - img0).reshape(-1, 3).mean(1)[valid]
            assert np.median(e) < 0.01
            assert e.mean() < 0.35 * e_id.mean()
            # A wrong pose (no rotation, 20 % more translation) is clearly worse.
            t_bad = t.copy()
            t_bad[:3, :3] = np.eye(3)
            t_bad[:3, 3] *= 1.2
            y2 = x @ t_bad[:3, :3].T + t_bad[:3, 3]
            bad = bilinear(img1, calib.fx * y2[:, 0] / y2[:, 2] + calib.cx, calib.fy * y2[:, 1] / y2[:, 2] + calib.cy)
            e_bad = np.abs(bad - img0.reshape(-1, 3)).mean(1)[valid]
            assert np.nanmean(e_bad) > 1.5 * e.mean()


def test_velodyne_frame(dataset):
    """Points are in the Velodyne frame (x forward, y left, z up), ~1.73 m above the road."""
    root, meta = dataset
    pts = kitti.read_velodyne(kitti.velodyne_path(root / "raw", DATE, drives_of(meta)[0], 0))
    assert np.all(pts[:, 0] > 0)
    rng_m = np.linalg.norm(pts[:, :3], axis=1)
    assert rng_m.min() >= syn.LIDAR_MIN_RANGE_M - 1e-3 and rng_m.max() <= syn.LIDAR_MAX_RANGE_M + 1e-3
    low = np.percentile(pts[:, 2], 2)
    assert -1.9 < low < -1.55
    assert 0 <= pts[:, 3].min() and pts[:, 3].max() <= 1


# ------------------------------------------------------------------------------------------
# Splits, odometry, meta
# ------------------------------------------------------------------------------------------
def test_splits(dataset):
    root, meta = dataset
    entries = {s: kitti.read_split(root / "splits" / f"{s}_files.txt")
               for s in ("train", "test")}
    line = (root / "splits" / "train_files.txt").read_text().splitlines()[0]
    assert re.fullmatch(rf"{DATE}/{DATE}_drive_\d{{4}}_sync \d{{10}} l", line)
    assert (root / "splits" / "val_files.txt").read_text() == ""        # val_drives=0
    train_drives = {e.drive for e in entries["train"]}
    test_drives = {e.drive for e in entries["test"]}
    assert train_drives == set(drives_of(meta, "train")) and test_drives == set(drives_of(meta, "test"))
    assert not train_drives & test_drives
    assert sorted(e.frame for e in entries["train"]) == list(range(1, FRAMES - 1))
    assert sorted(e.frame for e in entries["test"]) == list(range(FRAMES))
    ds = kitti.RawDataset(root / "raw", entries["train"], src_offsets=(-1, 1))
    assert len(ds) == len(entries["train"]) and ds.stats["missing_neighbours"] == 0
    assert ds.validate()["checked"] == len(ds)
    assert ds[0].baseline_m == pytest.approx(BASELINE, abs=1e-5)


def test_val_split_disjoint(tmp_path):
    cfg = tiny_config(drives=3, val_drives=1, test_drives=1, frames=3, velodyne="none", odometry_sequences=0)
    meta = syn.generate(tmp_path / "d", cfg, log=None)
    assert [d["split"] for d in meta["drives"]] == ["train", "val", "test"]
    folders = {s: {ln.split()[0] for ln in (tmp_path / "d" / "splits" / f"{s}_files.txt").read_text().splitlines()}
               for s in ("train", "val", "test")}
    assert all(len(v) == 1 for v in folders.values())
    assert not (folders["train"] & folders["val"]) and not (folders["val"] & folders["test"])
    assert not (tmp_path / "d" / "odometry").exists()
    assert not (tmp_path / "d" / "raw" / DATE / meta["drives"][0]["name"] / "velodyne_points").exists()


def test_odometry_layout(dataset):
    root, meta = dataset
    seq = kitti.OdometrySequence(root / "odometry", 0)
    assert len(seq.times) == len(list((seq.seq_dir / "image_2").iterdir())) == FRAMES
    assert seq.times[0] == 0 and np.all(np.diff(seq.times) > 0)
    for line in (root / "odometry" / "poses" / "00.txt").read_text().splitlines():
        assert len(line.split()) == 12
    assert seq.poses.shape == (FRAMES, 4, 4) and np.array_equal(seq.poses[0], np.eye(4))
    assert seq.calib["P2"][0, 0] == pytest.approx(INTR["fx"])
    assert seq.baseline_m == pytest.approx(BASELINE, abs=1e-6)
    calib = kitti.load_raw_calibration(root / "raw" / DATE)
    rect = np.eye(4)
    rect[:3, :3] = calib.R_rect_00
    assert np.allclose(seq.calib["Tr"], (rect @ calib.T_velo_to_cam)[:3], atol=1e-6)
    # The sequence is the test drive re-exported: same pixels, and camera-0 poses are the
    # camera-2 poses conjugated by camera 2's offset (c2 = -0.06 m along x).
    drive = meta["odometry"]["00"]
    assert drive in drives_of(meta, "test")
    assert np.array_equal(seq.read_image(2, 3), kitti.read_image(kitti.image_path(root / "raw", DATE, drive, 2, 3)))
    p2 = kitti.read_poses(root / "gt" / drive / "poses.txt")
    c = np.eye(4)
    c[0, 3] = -syn.CAM2_OFFSET_M                     # camera 2 -> camera 0 coordinates
    assert np.allclose(c @ p2 @ np.linalg.inv(c), seq.poses, atol=1e-5)


def test_meta(dataset):
    root, meta = dataset
    on_disk = json.loads((root / "meta.json").read_text())
    assert on_disk["config"]["fx"] == INTR["fx"] and on_disk["baseline_m"] == BASELINE
    for d in on_disk["drives"]:
        assert d["intrinsics"] == INTR and d["baseline_m"] == BASELINE and d["frames"] == FRAMES
        assert d["path_length_m"] > 2.0 and "max_yaw_rate_rad_per_frame" in d
    assert on_disk["timing"]["frames_per_second"] > 0
    assert on_disk["splits"] == {"train": FRAMES - 2, "val": 0, "test": FRAMES}


# ------------------------------------------------------------------------------------------
# Determinism and motion profiles
# ------------------------------------------------------------------------------------------
def _tree(root: Path) -> dict[str, bytes]:
    files = {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}
    meta = json.loads(files.pop("meta.json"))
    meta.pop("timing")                      # measured speed
    meta["config"].pop("workers")           # records how it was run, not what was made
    files["meta.json"] = json.dumps(meta, sort_keys=True).encode()
    return files


def test_deterministic_and_worker_independent(dataset, tmp_path):
    root, _ = dataset
    again = tmp_path / "again"
    syn.generate(again, tiny_config(workers=2), log=None)
    a, b = _tree(root), _tree(again)
    assert a.keys() == b.keys()
    diff = [k for k in a if a[k] != b[k]]
    assert not diff, diff[:5]


# The dataset fixture's digest as the one-module generator wrote it, before it was split into
# the data/synthetic/ package (issue 11). A deliberate change to what the generator renders
# or writes updates this value and says so in the commit: an existing dataset whose config
# matches is reused (st_monodepth/experiments/data.py), so it would not be regenerated by itself.
# Since the config gained speed_variation and turn_slowdown, meta.json records them (0.0,
# 0.4); without those keys the tree hashes to the digest before them, 17d1abe4...
DATASET_SHA256 = "e35f564c655f64f920d973914baf1e3b90e5e0270a317026babcb12d844ef264"


def test_bytes_unchanged(dataset):
    root, _ = dataset
    h = hashlib.sha256()
    for name, data in sorted(_tree(root).items()):
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    assert h.hexdigest() == DATASET_SHA256


def test_different_seed_differs(dataset, tmp_path):
    root, meta = dataset
    syn.generate(tmp_path / "other", tiny_config(seed=4, frames=3, velodyne="none"), log=None)
    name = f"raw/{DATE}/{drives_of(meta)[0]}/image_02/data/0000000000.png"
    assert (root / name).read_bytes() != (tmp_path / "other" / name).read_bytes()


def _rates(tmp_path, **kw) -> np.ndarray:
    cfg = syn.SyntheticConfig(drives=1, test_drives=0, val_drives=0, odometry_sequences=0, frames=60,
                              height=24, width=80, velodyne="none", seed=11, **kw)
    syn.generate(tmp_path, cfg, log=None)
    poses = kitti.read_poses(tmp_path / "gt" / f"{cfg.date}_drive_0001_sync" / "poses.txt")
    return syn.relative_rotation_rates(poses)


def test_drive_profile_reaches_yaw_rate(tmp_path):
    rates = _rates(tmp_path, yaw_rate=0.04, pitch_amp=0.01, roll_amp=0.005)
    yaw = np.abs(rates[:, 1])
    assert 0.9 * 0.04 < yaw.max() < 1.05 * 0.04
    assert np.abs(rates[:, 0]).max() < 0.01 and np.abs(rates[:, 2]).max() < 0.01


def test_handheld_profile_has_strong_pitch_and_roll(tmp_path):
    drive = _rates(tmp_path / "d")
    hand = _rates(tmp_path / "h", profile="handheld")
    for axis in (0, 2):                                  # pitch (x), roll (z)
        rms_h = np.sqrt((hand[:, axis] ** 2).mean())
        assert rms_h > 0.015
        assert rms_h > 5 * np.sqrt((drive[:, axis] ** 2).mean())
    assert np.abs(hand[:, 1]).max() > 0.02               # yaw from panning


def test_trajectory_stays_on_road():
    cfg = syn.resolve_config(syn.SyntheticConfig(frames=200, yaw_rate=0.05))
    traj = syn.simulate_trajectory(cfg, cfg.frames, np.random.default_rng(5))
    # Distance of every camera position from the road centreline: the right lane (1.75 m).
    d = np.min(np.linalg.norm(traj.c0[:, None, [0, 2]] - traj.road[None], axis=2), axis=1)
    assert np.all(np.abs(d - syn.LANE_OFFSET_M) < 0.4)
    assert np.all(np.abs(traj.c0[:, 1] + 1.65) < 0.05)  # camera height above the ground (y down)


def _step_lengths(yaw_rate: float = 0.0, **kw) -> np.ndarray:
    cfg = syn.resolve_config(syn.SyntheticConfig(frames=150, yaw_rate=yaw_rate, **kw))
    traj = syn.simulate_trajectory(cfg, cfg.frames, np.random.default_rng(3))
    return np.linalg.norm(np.diff(traj.c0[:, [0, 2]], axis=0), axis=1)


def test_speed_variation_changes_the_speed_on_straight_drives_and_is_off_by_default():
    steady = _step_lengths()
    np.testing.assert_array_equal(steady, _step_lengths(speed_variation=0.0))
    # Off: 3 % speed ripple plus the lateral wander. On: the speed itself moves.
    assert steady.max() / steady.min() < 1.1
    varied = _step_lengths(speed_variation=0.3)
    assert varied.max() / varied.min() > 1.3
    assert np.all(varied > 0.5 * steady.mean())


def test_turn_slowdown_sets_the_speed_drop_in_turns():
    def steps(**kw):
        return _step_lengths(yaw_rate=0.05, **kw)
    np.testing.assert_array_equal(steps(), steps(turn_slowdown=0.4))     # the default
    slowed, kept = steps(), steps(turn_slowdown=0.0)
    assert slowed.min() < 0.7 * slowed.max()
    assert kept.min() > 0.9 * kept.max()


# ------------------------------------------------------------------------------------------
# Errors and the command line
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("kw, msg", [
    (dict(profile="bike"), "profile"),
    (dict(drives=2, test_drives=1, val_drives=1), "no training drive"),
    (dict(frames=2), "frames"),
    (dict(supersample=4), "supersample"),
    (dict(date="2021-09-27"), "date"),
    (dict(odometry_sequences=3, test_drives=2), "odometry_sequences"),
    (dict(speed_variation=1.0), "speed_variation"),
    (dict(turn_slowdown=-0.1), "turn_slowdown"),
])
def test_config_errors(kw, msg):
    with pytest.raises(ValueError, match=msg):
        syn.resolve_config(syn.SyntheticConfig(**kw))


def test_refuses_foreign_folder(tmp_path):
    (tmp_path / "keep.txt").write_text("not ours")
    with pytest.raises(FileExistsError):
        syn.generate(tmp_path, tiny_config(frames=3), log=None)
    assert (tmp_path / "keep.txt").read_text() == "not ours"


def test_cli(tmp_path):
    out = tmp_path / "cli"
    cmd = [sys.executable, str(REPO / "tools" / "make_synthetic_kitti.py"), "--out", str(out), "--drives", "2",
           "--frames", "3", "--height", "32", "--width", "96", "--test-drives", "1", "--val-drives", "0",
           "--velodyne", "test", "--profile", "handheld", "--lighting-jitter", "0.1", "--speed-variation", "0.2",
           "--turn-slowdown", "0.2", "--quiet"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    assert summary["frames"] == 6 and summary["odometry"] == {"00": f"{DATE}_drive_0002_sync"}
    meta = json.loads((out / "meta.json").read_text())
    assert meta["config"]["profile"] == "handheld" and meta["config"]["lighting_jitter"] == 0.1
    assert meta["config"]["speed_variation"] == 0.2 and meta["config"]["turn_slowdown"] == 0.2
    assert not (out / "raw" / DATE / f"{DATE}_drive_0001_sync" / "velodyne_points").exists()
    assert (out / "raw" / DATE / f"{DATE}_drive_0002_sync" / "velodyne_points" / "data").is_dir()
    # Rerunning into its own output replaces it; bad options exit 2 with one line.
    assert subprocess.run(cmd, capture_output=True, timeout=120).returncode == 0
    bad = subprocess.run(cmd[:4] + ["--drives", "1", "--frames", "3"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.startswith("error:")
