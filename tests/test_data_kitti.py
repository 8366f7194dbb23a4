"""KITTI readers: real files (calibration, splits, stereo pairs, poses) and every error path."""
from __future__ import annotations

import json
import subprocess
import sys
from collections import Counter
from pathlib import Path

import cv2
import numpy as np
import pytest

from st_monodepth.data import kitti as K
from st_monodepth.data.kitti import (CalibrationKeyError, ImageReadError, ImageSizeMismatchError,
                                     KittiFileNotFoundError, KittiFormatError, RawDataset,
                                     SplitEntry, SplitFormatError)

REPO = Path(__file__).resolve().parents[1]
DATE, DRIVE = "2011_09_26", "2011_09_26_drive_0001_sync"


# ------------------------------------------------------------------------------------------
# Real calibration, splits, images, poses
# ------------------------------------------------------------------------------------------
def test_real_calibration_values(kitti_shared):
    c = K.load_raw_calibration(kitti_shared / "raw" / DATE)
    assert c.fx == pytest.approx(721.5377) and c.fy == pytest.approx(721.5377)
    assert (c.cx, c.cy) == pytest.approx((609.5593, 172.854))
    assert c.baseline_m == pytest.approx(0.5327, abs=1e-3)
    assert c.image_size == (1242, 375)
    assert c.P_rect_02.shape == c.P_rect_03.shape == (3, 4) and c.R_rect_00.shape == (3, 3)
    assert c.T_velo_to_cam.shape == (4, 4)
    np.testing.assert_allclose(c.T_velo_to_cam[:3, 3], [-4.069766e-03, -7.631618e-02, -2.717806e-01])
    np.testing.assert_array_equal(c.T_velo_to_cam[3], [0, 0, 0, 1])
    raw = K.read_calib_file(kitti_shared / "raw" / DATE / "calib_cam_to_cam.txt")
    assert raw["calib_time"] == "09-Jan-2012 13:57:47"        # non-numeric value kept as text
    # Intrinsics at the working resolution, pixel-centre convention.
    np.testing.assert_allclose(c.intrinsics_at(1242, 375), [c.fx, c.fy, c.cx, c.cy], rtol=1e-6)
    sx, sy = 512 / 1242, 256 / 375
    np.testing.assert_allclose(c.intrinsics_at(512, 256),
                               [c.fx * sx, c.fy * sy, (c.cx + .5) * sx - .5, (c.cy + .5) * sy - .5],
                               rtol=1e-6)
    assert c.intrinsics_at(512, 256).dtype == np.float32


def test_real_split_lists(kitti_shared):
    s = kitti_shared / "splits"
    eigen = K.read_split(s / "eigen" / "test_files.txt")
    assert len(eigen) == 697
    assert len({(e.date, e.drive) for e in eigen}) == 28
    assert {e.side for e in eigen} == {"l"}
    assert eigen[0] == SplitEntry(DATE, "2011_09_26_drive_0002_sync", 69, "l")
    per_drive = Counter(e.drive for e in eigen)
    assert per_drive["2011_09_26_drive_0048_sync"] == 22 and per_drive["2011_09_28_drive_0002_sync"] == 25
    for name, count in (("eigen_zhou/train_files.txt", 39810), ("eigen_zhou/val_files.txt", 4424),
                        ("eigen_full/train_files.txt", 45200), ("eigen_full/val_files.txt", 1776)):
        entries = K.read_split(s / name)
        assert len(entries) == count
        assert all(not e.is_odometry and e.drive.startswith(e.date) for e in entries)
    for name in ("train_files.txt", "val_files.txt", "test_files_09.txt", "test_files_10.txt"):
        entries = K.read_split(s / "odom" / name)
        assert entries and all(e.is_odometry and len(e.drive) == 2 for e in entries)
    assert K.read_split(s / "odom" / "test_files_09.txt")[0] == SplitEntry("", "09", 0, "l")


def _orb_stereo_offsets(left: np.ndarray, right: np.ndarray):
    """Matched ORB keypoints left -> right: (dx = x_l - x_r, dy = y_l - y_r)."""
    orb = cv2.ORB_create(3000)
    kl, dl = orb.detectAndCompute(cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), None)
    kr, dr = orb.detectAndCompute(cv2.cvtColor(right, cv2.COLOR_RGB2GRAY), None)
    matches = [m for m in cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True).match(dl, dr)
               if m.distance < 40]
    pl = np.array([kl[m.queryIdx].pt for m in matches])
    pr = np.array([kr[m.trainIdx].pt for m in matches])
    return pl[:, 0] - pr[:, 0], pl[:, 1] - pr[:, 1]


def test_real_stereo_pairs_load_and_are_rectified(kitti_shared):
    raw = kitti_shared / "raw"
    ds = RawDataset(raw, [SplitEntry(DATE, DRIVE, i, "l") for i in range(4)], src_offsets=(-1, 1))
    # Frames 0 and 3 lack a neighbour among the four shipped frames.
    assert len(ds) == 2 and ds.stats["missing_neighbours"] == 2
    assert [s.entry.frame for s in ds] == [1, 2]
    assert ds[0].left[1].name == "0000000000.png" and ds[0].right[2].name == "0000000002.png"
    assert ds.validate(decode=True) == {"checked": 2, "skipped": {}}
    for i in range(4):
        left = K.read_image(K.image_path(raw, DATE, DRIVE, 2, i))
        right = K.read_image(K.image_path(raw, DATE, DRIVE, 3, i))
        assert left.shape == right.shape == (375, 1242, 3) and left.dtype == np.uint8
        dx, dy = _orb_stereo_offsets(left, right)
        assert len(dx) > 300
        on_row = np.abs(dy) < 2
        assert np.median(np.abs(dy)) < 0.5 and on_row.mean() > 0.85     # same rows: rectified
        assert np.median(dx[on_row]) > 2 and (dx[on_row] > -1).mean() > 0.98   # left->right shift > 0
        if i == 0:
            # The check is discriminating: a 4-row misalignment is caught.
            _, dy_bad = _orb_stereo_offsets(left, np.roll(right, 4, axis=0))
            assert np.median(np.abs(dy_bad)) > 3
            # RGB channel order (OpenCV decodes BGR).
            bgr = cv2.imread(str(K.image_path(raw, DATE, DRIVE, 2, i)), cv2.IMREAD_COLOR)
            np.testing.assert_array_equal(left, bgr[..., ::-1])


def test_real_timestamps(kitti_shared):
    t = K.read_timestamps(kitti_shared / "raw" / DATE / DRIVE / "image_02" / "timestamps.txt")
    assert t.shape == (4,) and t.dtype == np.float64
    # 2011-09-26 13:02:25.961661696 (read as UTC)
    assert t[0] == pytest.approx(1317042145.961661696, abs=1e-6)
    np.testing.assert_allclose(np.diff(t), [0.103123456, 0.103138304, 0.103000576], atol=1e-6)


def test_real_poses_round_trip(kitti_shared, tmp_path):
    src = kitti_shared / "odometry" / "poses" / "00.txt"
    poses = K.read_poses(src)
    assert poses.shape == (4541, 4, 4)
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-6)
    np.testing.assert_array_equal(poses[:, 3], np.tile([0, 0, 0, 1], (4541, 1)))
    out = tmp_path / "00.txt"
    K.write_poses_kitti(out, poses)
    assert out.read_text() == src.read_text()          # byte for byte
    assert not any(line.endswith(" ") for line in out.read_text().splitlines())
    np.testing.assert_array_equal(K.read_poses(out), poses)

    seq = K.OdometrySequence(kitti_shared / "odometry", 0)
    assert len(seq) == 4541 and seq.poses.shape == (4541, 4, 4)
    tum = tmp_path / "00.tum"
    K.write_poses_tum(tum, seq.times, seq.poses)
    rows = np.loadtxt(tum)
    assert rows.shape == (4541, 8)
    np.testing.assert_allclose(rows[:, 0], seq.times, atol=1e-9)
    np.testing.assert_allclose(rows[:, 1:4], poses[:, :3, 3], atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(rows[:, 4:], axis=1), 1, atol=1e-8)
    for i in (1, 1000, 4540):
        np.testing.assert_allclose(_quat_to_matrix(rows[i, 4:]), poses[i, :3, :3], atol=1e-6)
    # Sequence 00 ships without calib.txt in the shared folder: a named error, lazily.
    with pytest.raises(KittiFileNotFoundError, match="calib.txt"):
        seq.calib


def _quat_to_matrix(q):
    x, y, z, w = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def test_quaternion_near_180_degrees():
    for axis in ([1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 0]):
        a = np.array(axis, float) / np.linalg.norm(axis)
        r = cv2.Rodrigues(a * (np.pi - 1e-9))[0]
        np.testing.assert_allclose(_quat_to_matrix(K.rotation_to_quaternion(r)), r, atol=1e-9)


def test_odometry_sequence_layout(tmp_path):
    seq_dir = tmp_path / "sequences" / "04"
    seq_dir.mkdir(parents=True)
    p = np.arange(12.0).reshape(3, 4)
    (seq_dir / "calib.txt").write_text(
        "".join(f"{k}: " + " ".join(f"{v:e}" for v in (p + i).ravel()) + "\n"
                for i, k in enumerate(["P0", "P1", "P2", "P3", "Tr"])))
    (seq_dir / "times.txt").write_text("0.000000e+00\n1.037359e-01\n")
    (seq_dir / "image_2").mkdir()
    seq = K.OdometrySequence(tmp_path, 4)
    assert set(seq.calib) == {"P0", "P1", "P2", "P3", "Tr"} and seq.calib["Tr"].shape == (3, 4)
    np.testing.assert_array_equal(seq.calib["P2"], p + 2)
    assert len(seq) == 2
    assert seq.image_path(2, 7) == seq_dir / "image_2" / "000007.png"
    with pytest.raises(KittiFileNotFoundError, match="poses.04.txt"):
        seq.poses


# ------------------------------------------------------------------------------------------
# Velodyne ground truth
# ------------------------------------------------------------------------------------------
def _reference_depth(calib, points, cam, vel_depth):
    """A literal, loop-based transcription of the published protocol (the test oracle)."""
    rect = np.eye(4)
    rect[:3, :3] = calib.R_rect_00
    p = calib.projection(cam) @ rect @ calib.T_velo_to_cam
    w, h = calib.image_size
    velo = np.concatenate([points[:, :3], np.ones((len(points), 1))], 1)
    velo = velo[velo[:, 0] >= 0]
    im = velo @ p.T
    im[:, :2] /= im[:, 2:3]
    if vel_depth:
        im[:, 2] = velo[:, 0]
    im[:, :2] = np.round(im[:, :2]) - 1
    ok = (im[:, 0] >= 0) & (im[:, 1] >= 0) & (im[:, 0] < w) & (im[:, 1] < h)
    im = im[ok]
    depth = np.zeros((h, w))
    for x, y, z in im:
        depth[int(y), int(x)] = z
    inds = im[:, 1] * (w - 1) + im[:, 0] - 1
    for ind, count in Counter(inds.tolist()).items():
        if count > 1:
            pts = np.where(inds == ind)[0]
            depth[int(im[pts[0], 1]), int(im[pts[0], 0])] = im[pts, 2].min()
    depth[depth < 0] = 0
    return depth


def _velo_point_for_pixel(calib, u, v, z):
    """A Velodyne point that projects to stored pixel (u, v) at camera-2 depth z."""
    rect = np.eye(4)
    rect[:3, :3] = calib.R_rect_00
    m = calib.P_rect_02 @ rect @ calib.T_velo_to_cam           # 3x4: velo -> image
    # Solve m @ [X, 1] = z * [u + 1, v + 1, 1] (the +1 undoes the MATLAB -1).
    return np.linalg.solve(m[:, :3], z * np.array([u + 1.0, v + 1.0, 1.0]) - m[:, 3])


def test_velodyne_to_depth_hand_made_points(kitti_shared):
    calib = K.load_raw_calibration(kitti_shared / "raw" / DATE)
    w, h = calib.image_size
    targets = [(100, 200, 10.0), (600, 180, 25.0), (1241, 374, 5.0), (0, 0, 40.0)]
    pts = [_velo_point_for_pixel(calib, u, v, z) for u, v, z in targets]
    near = _velo_point_for_pixel(calib, 600, 180, 12.0)           # same pixel, nearer: wins
    behind = -_velo_point_for_pixel(calib, 300, 150, 8.0)          # lidar x < 0: dropped
    outside = _velo_point_for_pixel(calib, 1400, 150, 8.0)         # off the image: dropped
    cloud = np.array(pts + [near, behind, outside])
    cloud = np.concatenate([cloud, np.full((len(cloud), 1), 0.3)], 1).astype(np.float32)

    quirk = K.velodyne_to_depth(calib, cloud)
    fixed = K.velodyne_to_depth(calib, cloud, vel_depth=False)
    assert quirk.shape == (h, w) == (375, 1242) and quirk.dtype == np.float32
    assert np.count_nonzero(fixed) == 4
    for (u, v, z), x in zip(targets, cloud[:, 0]):
        want = 12.0 if (u, v) == (600, 180) else z
        assert fixed[v, u] == pytest.approx(want, rel=1e-5)                 # camera depth
        assert quirk[v, u] == pytest.approx(x if want == z else cloud[4, 0], rel=1e-5)  # lidar x
    # The quirk stores lidar x: the lidar sits ~0.27 m behind the camera, so x > camera z.
    diff = quirk[fixed > 0] - fixed[fixed > 0]
    assert np.all((diff > 0.1) & (diff < 0.35))
    np.testing.assert_array_equal(quirk, _reference_depth(calib, cloud.astype(np.float64), 2, True))


def test_velodyne_sub2ind_quirk_is_reproduced(kitti_shared):
    calib = K.load_raw_calibration(kitti_shared / "raw" / DATE)
    w = calib.image_size[0]
    # Last column of row 50 and first column of row 51 share the reference's linear index.
    a = _velo_point_for_pixel(calib, w - 1, 50, 10.0)
    b = _velo_point_for_pixel(calib, 0, 51, 5.0)
    d = K.velodyne_to_depth(calib, np.array([a, b]), vel_depth=False)
    assert d[50, w - 1] == pytest.approx(5.0, rel=1e-5)   # took the other pixel's nearer depth
    assert d[51, 0] == pytest.approx(5.0, rel=1e-5)
    d = K.velodyne_to_depth(calib, np.array([b, a]), vel_depth=False)
    assert d[51, 0] == pytest.approx(5.0, rel=1e-5) and d[50, w - 1] == pytest.approx(10.0, rel=1e-5)


def test_velodyne_to_depth_matches_reference_on_a_random_cloud(kitti_shared):
    calib = K.load_raw_calibration(kitti_shared / "raw" / DATE)
    rng = np.random.default_rng(0)
    n = 40000           # dense enough for many same-pixel collisions
    cloud = np.stack([rng.uniform(-5, 60, n), rng.uniform(-20, 20, n), rng.uniform(-2.5, 1.5, n),
                      rng.uniform(0, 1, n)], 1)
    for cam in (2, 3):
        for vel in (True, False):
            got = K.velodyne_to_depth(calib, cloud, cam=cam, vel_depth=vel)
            np.testing.assert_array_equal(got, _reference_depth(calib, cloud, cam, vel).astype(np.float32))


def test_velodyne_files_and_gt_depth(fake_raw_root, kitti_shared):
    root = fake_raw_root.root
    calib = K.load_raw_calibration(root / DATE)
    pts = np.array([[10.0, 0.2, -0.5, 0.5], [20.0, -1.0, 0.3, 0.1]], np.float32)
    path = K.velodyne_path(root, DATE, DRIVE, 2)
    path.parent.mkdir(parents=True)
    pts.tofile(path)
    np.testing.assert_array_equal(K.read_velodyne(path), pts)
    entry = SplitEntry(DATE, DRIVE, 2, "l")
    np.testing.assert_array_equal(K.gt_depth(root, entry), K.velodyne_to_depth(calib, pts))
    np.testing.assert_array_equal(K.gt_depth(root, entry, corrected=True),
                                  K.velodyne_to_depth(calib, pts, vel_depth=False))
    path.write_bytes(pts.tobytes()[:-4])
    with pytest.raises(KittiFormatError, match=r"0000000002\.bin.*multiple of 16"):
        K.read_velodyne(path)
    with pytest.raises(KittiFileNotFoundError, match=r"0000000003\.bin"):
        K.gt_depth(root, SplitEntry(DATE, DRIVE, 3, "l"))


# ------------------------------------------------------------------------------------------
# Error paths on a fake root
# ------------------------------------------------------------------------------------------
def test_missing_folders_are_named(fake_raw_root, tmp_path):
    root = fake_raw_root.root
    with pytest.raises(KittiFileNotFoundError, match="nowhere"):
        RawDataset(tmp_path / "nowhere", fake_raw_root.entries)
    with pytest.raises(KittiFileNotFoundError, match=r"2011_09_30 does not exist"):
        RawDataset(root, [SplitEntry("2011_09_30", "2011_09_30_drive_0016_sync", 1, "l")])
    with pytest.raises(KittiFileNotFoundError, match=r"drive_0002_sync does not exist"):
        RawDataset(root, [SplitEntry(DATE, "2011_09_26_drive_0002_sync", 1, "l")])
    with pytest.raises(KittiFileNotFoundError, match=r"image_03.data.0000000009\.png"):
        # frame 9 exists on the left only
        img = fake_raw_root.image(DATE, DRIVE, 2, 9)
        img.write_bytes(fake_raw_root.image(DATE, DRIVE, 2, 0).read_bytes())
        RawDataset(root, [SplitEntry(DATE, DRIVE, 9, "l")])
    with pytest.raises(KittiFileNotFoundError, match=r"KITTI raw date folder .*2011_10_03"):
        K.load_raw_calibration(root / "2011_10_03")

    # skip_unreadable: skipped and counted, not fatal.
    bad = [SplitEntry("2011_09_30", "2011_09_30_drive_0016_sync", 1, "l"),
           SplitEntry(DATE, "2011_09_26_drive_0002_sync", 1, "l")]
    ds = RawDataset(root, bad + fake_raw_root.entries[:5], skip_unreadable=True)
    assert len(ds) == 3 and ds.stats["skipped"] == {"missing": 2}
    assert ds.stats["missing_neighbours"] == 2 and len(ds.skipped) == 2


def test_missing_calibration_key_names_file_and_key(make_fake_raw_root):
    fake = make_fake_raw_root()
    date_dir = fake.root / DATE
    from conftest import write_raw_calibration
    for key, fname in (("P_rect_03", "calib_cam_to_cam.txt"), ("S_rect_02", "calib_cam_to_cam.txt"),
                       ("T", "calib_velo_to_cam.txt")):
        write_raw_calibration(date_dir, fake.width, fake.height, fake.fx, fake.fy, fake.cx, fake.cy,
                              fake.baseline_m, drop_key=key)
        with pytest.raises(CalibrationKeyError, match=rf"{fname}: calibration key '{key}' is missing") as e:
            K.load_raw_calibration(date_dir)
        assert e.value.key == key and e.value.path.name == fname
        # ... and through the dataset too.
        with pytest.raises(CalibrationKeyError, match=fname):
            RawDataset(fake.root, fake.entries)
    (date_dir / "calib_velo_to_cam.txt").unlink()
    with pytest.raises(KittiFileNotFoundError, match="calib_velo_to_cam.txt does not exist"):
        K.load_raw_calibration(date_dir)
    write_raw_calibration(date_dir, fake.width, fake.height, fake.fx, fake.fy, fake.cx, fake.cy,
                          fake.baseline_m)
    (date_dir / "calib_cam_to_cam.txt").write_text("P_rect_02: 1 2 3\n")
    with pytest.raises(CalibrationKeyError, match="'P_rect_02' is malformed"):
        K.load_raw_calibration(date_dir)
    (date_dir / "calib_cam_to_cam.txt").write_text("no colon here\n")
    with pytest.raises(KittiFormatError, match=r"calib_cam_to_cam.txt:1"):
        K.load_raw_calibration(date_dir)


def test_truncated_and_unreadable_images(fake_raw_root):
    root = fake_raw_root.root
    good = fake_raw_root.image(DATE, DRIVE, 2, 1)
    data = good.read_bytes()
    good.write_bytes(data[: len(data) // 2])
    with pytest.raises(ImageReadError, match=r"image_02.data.0000000001\.png: truncated PNG"):
        K.read_image(good)
    with pytest.raises(ImageReadError, match=r"0000000001\.png: truncated PNG"):
        K.probe_image(good)
    good.write_bytes(data[:-12])      # everything but the IEND chunk: OpenCV may half-decode it
    with pytest.raises(ImageReadError, match="truncated PNG"):
        K.read_image(good)
    other = fake_raw_root.image(DATE, DRIVE, 3, 2)
    other.write_text("not an image")
    with pytest.raises(ImageReadError, match=r"image_03.data.0000000002\.png: not a PNG or JPEG"):
        K.read_image(other)
    empty = fake_raw_root.image(DATE, DRIVE, 3, 3)
    empty.write_bytes(b"")
    with pytest.raises(ImageReadError, match="empty file"):
        K.read_image(empty)
    with pytest.raises(KittiFileNotFoundError, match=r"0000000042\.png"):
        K.read_image(fake_raw_root.image(DATE, DRIVE, 2, 42))

    # validate(): named error, or skipped and counted.
    ds = RawDataset(root, fake_raw_root.entries)            # samples at frames 1, 2, 3
    with pytest.raises(ImageReadError, match=r"0000000001\.png"):
        ds.validate()
    ds = RawDataset(root, fake_raw_root.entries, skip_unreadable=True)
    assert len(ds) == 3
    report = ds.validate()
    # frame 1 (left) is bad -> samples 1 and 2 use it; frames 2 and 3 (right) -> all three.
    assert report == {"checked": 3, "skipped": {"unreadable": 3}}
    assert len(ds) == 0 and ds.stats["skipped"] == {"unreadable": 3}


def test_truncated_jpeg_and_jpg_layout(make_fake_raw_root):
    fake = make_fake_raw_root(ext=".jpg")
    p = K.image_path(fake.root, DATE, DRIVE, 2, 1)
    assert p.suffix == ".jpg"
    img = K.read_image(p)
    assert img.shape == (16, 48, 3) and K.probe_image(p) == (48, 16)
    ds = RawDataset(fake.root, fake.entries)
    assert ds.validate(decode=True)["checked"] == 3 and ds[0].left[0].suffix == ".jpg"
    data = p.read_bytes()
    p.write_bytes(data[:-100])
    with pytest.raises(ImageReadError, match=r"0000000001\.jpg: truncated JPEG"):
        K.read_image(p)
    # .png is preferred when both exist; a missing frame resolves to the .png path.
    assert K.image_path(fake.root, DATE, DRIVE, 2, 99).suffix == ".png"


def test_left_right_size_mismatch_names_both_files(fake_raw_root):
    from conftest import write_image
    right = fake_raw_root.image(DATE, DRIVE, 3, 2)
    write_image(right, np.zeros((16, 40, 3), np.uint8))
    ds = RawDataset(fake_raw_root.root, fake_raw_root.entries[2:3])
    with pytest.raises(ImageSizeMismatchError,
                       match=r"left/right size mismatch: .*image_02.data.0000000002\.png is 48x16 "
                             r"but .*image_03.data.0000000002\.png is 40x16"):
        ds.validate()
    ds = RawDataset(fake_raw_root.root, fake_raw_root.entries, skip_unreadable=True)
    assert ds.validate(decode=True)["skipped"] == {"size_mismatch": 3}
    # All frames the same size but not the calibration's S_rect_02: also named.
    for cam in (2, 3):
        for i in range(5):
            write_image(fake_raw_root.image(DATE, DRIVE, cam, i), np.zeros((16, 40, 3), np.uint8))
    with pytest.raises(ImageSizeMismatchError, match=r"S_rect_02 in .*calib_cam_to_cam.txt says 48x16"):
        RawDataset(fake_raw_root.root, fake_raw_root.entries).validate()


def test_split_errors_name_the_line(tmp_path):
    p = tmp_path / "s.txt"
    ok = f"{DATE}/{DRIVE} 0000000001 l\n"
    p.write_text(ok + ok.replace(" l", " r") + "\n\n  \n")      # trailing blank lines are fine
    assert K.read_split(p) == [SplitEntry(DATE, DRIVE, 1, "l"), SplitEntry(DATE, DRIVE, 1, "r")]
    cases = {
        ok + "\n" + ok: (2, "empty line"),
        ok + f"{DATE}/{DRIVE} 0000000002\n": (2, "expected 'folder frame side'"),
        ok + ok + f"{DATE}/{DRIVE} 3 x\n": (3, "side must be"),
        f"{DATE}/{DRIVE} -1 l\n": (1, "frame must be"),
        f"{DRIVE} 1 l\n": (1, "folder must be"),
        "": (1, "split file is empty"),
    }
    for text, (lineno, msg) in cases.items():
        p.write_text(text)
        with pytest.raises(SplitFormatError, match=rf"s\.txt:{lineno}: {msg}") as e:
            K.read_split(p)
        assert e.value.lineno == lineno
    with pytest.raises(KittiFileNotFoundError, match="missing.txt"):
        K.read_split(tmp_path / "missing.txt")


def test_other_format_errors(tmp_path):
    p = tmp_path / "poses.txt"
    p.write_text("1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(KittiFormatError, match=r"poses.txt:2: expected 12 numbers"):
        K.read_poses(p)
    t = tmp_path / "timestamps.txt"
    t.write_text("2011-09-26 13:02:25.961661696\n2011-09-26 13:02\n")
    with pytest.raises(KittiFormatError, match=r"timestamps.txt:2"):
        K.read_timestamps(t)
    with pytest.raises(ValueError, match="3 timestamps for 2 poses"):
        K.write_poses_tum(tmp_path / "x.tum", [0, 1, 2], np.tile(np.eye(4), (2, 1, 1)))


def test_dataset_dedupes_lines_and_resolves_neighbours(make_fake_raw_root):
    drives = {(DATE, DRIVE): 6, (DATE, "2011_09_26_drive_0002_sync"): 4}
    fake = make_fake_raw_root(drives=drives)
    entries = fake.entries + [SplitEntry(DATE, DRIVE, 2, "r"), SplitEntry(DATE, DRIVE, 2, "l")]
    ds = RawDataset(fake.root, entries, src_offsets=(-2, 1))
    assert ds.stats["lines"] == 12 and ds.stats["duplicates"] == 2
    # drive 1: frames 2..4 have t-2 and t+1; drive 2: frames 2
    assert [(s.entry.drive[-9:-5], s.entry.frame) for s in ds] == \
        [("0001", 2), ("0001", 3), ("0001", 4), ("0002", 2)]
    assert ds.stats["missing_neighbours"] == 10 - 4
    s = ds[3]
    assert [p.name for p in s.left] == ["0000000002.png", "0000000000.png", "0000000003.png"]
    assert all("drive_0002" in str(p) and "image_03" in str(p) for p in s.right)
    assert s.baseline_m == pytest.approx(0.5327) and ds.num_frames == 3
    assert ds[0].calib is ds[3].calib            # one calibration object per date
    with pytest.raises(ValueError, match="must not contain 0"):
        RawDataset(fake.root, entries, src_offsets=(0, 1))
    with pytest.raises(ValueError, match="odometry"):
        RawDataset(fake.root, [SplitEntry("", "08", 1, "l")])


def test_fetch_kitti_dry_run_on_real_split(kitti_shared):
    s = kitti_shared / "splits"
    out = subprocess.run(
        [sys.executable, str(REPO / "tools" / "fetch_kitti.py"), "--split", str(s / "eigen" / "test_files.txt"),
         "--archive-list", str(s / "kitti_archives_to_download.txt"), "--dry-run", "--json"],
        capture_output=True, text=True, timeout=60, check=True)
    info = json.loads(out.stdout)
    assert info["count"] == 33 == len(info["archives"])          # 28 drives + 5 dates' calib
    assert info["missing_from_list"] == [] and info["odometry"] == []
    listed = set((s / "kitti_archives_to_download.txt").read_text().split())
    assert set(info["archives"]) <= listed
    assert info["archives"][0].endswith("2011_09_26_calib.zip")
    assert any(u.endswith("2011_09_26_drive_0002/2011_09_26_drive_0002_sync.zip") for u in info["archives"])
