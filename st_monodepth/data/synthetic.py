"""Synthetic KITTI-format stereo video: the project's embedded default dataset.

KITTI itself is not reachable from here, so this module renders textured street scenes seen
by a rectified stereo rig and writes them in the exact file layout and text formats of the
KITTI raw and odometry releases, plus the ground truth that KITTI does not have (dense depth,
exact poses, exact intrinsics). Everything downstream (``data/kitti.py`` readers, the
pipeline, training, evaluation, the demo) reads it as if it were KITTI.

Output layout of ``generate(out_dir, cfg)`` (DATE = ``cfg.date``, DRIVE =
``DATE_drive_XXXX_sync``, frames ``NNNNNNNNNN``)::

    DIR/raw/DATE/calib_cam_to_cam.txt, calib_velo_to_cam.txt, calib_imu_to_velo.txt
    DIR/raw/DATE/DRIVE/image_02/data/NNNNNNNNNN.png  + image_02/timestamps.txt   (left)
    DIR/raw/DATE/DRIVE/image_03/data/NNNNNNNNNN.png  + image_03/timestamps.txt   (right)
    DIR/raw/DATE/DRIVE/velodyne_points/data/NNNNNNNNNN.bin + timestamps{,_start,_end}.txt
    DIR/gt/DRIVE/depth/NNNNNNNNNN.png    camera-2 depth, uint16 PNG, metres * 256, 0 = none
    DIR/gt/DRIVE/poses.txt               camera-2 poses, KITTI format, world = first frame
    DIR/odometry/sequences/NN/image_2|image_3/NNNNNN.png, calib.txt, times.txt
    DIR/odometry/poses/NN.txt            camera-0 poses in the first camera-0 frame
    DIR/splits/train_files.txt, val_files.txt, test_files.txt   (monodepth2 line format)
    DIR/meta.json                        config, GT intrinsics/baseline/motion per drive, timing

Geometry and conventions (docs/design.md): camera x right, y down, z forward; pixel centres at
integer coordinates. The world has y down with the ground plane at y = 0; the first frame
defines nothing special in the world, but all written poses are relative to frame 0.

The rig (one per date, like KITTI): all four cameras share the rectified orientation, so
``P_rect_0x = K [I | -c_x]`` with camera centres in the rectified camera-0 frame
``c_0 = 0``, ``c_1 = (0.5372, 0, 0)`` (grey stereo pair), ``c_2 = (-0.06, 0, 0)`` (KITTI's
colour camera 2 sits about 6 cm left of camera 0) and ``c_3 = c_2 + (baseline, 0, 0)``. Hence
``P_rect_02[0,3] = 0.06 fx`` and ``P_rect_03[0,3] = -fx (baseline - 0.06)``, and the third
row of ``P_rect_02`` is ``(0, 0, 1, 0)``: the projective depth the Eigen chain returns is the
exact camera-2 z. ``R_rect_00`` is a small random rotation (about 0.5 deg, like KITTI), so a
reader that forgets it in ``P_rect_02 R_rect_00 T_velo->cam`` misplaces every lidar point by
several pixels. The unrectified keys (``K_0x``, ``D_0x``, ``R_0x``, ``T_0x``) describe the
same pinholes without distortion, rotated by ``R_rect_0x^T``; only rectified images are
written, as in the ``_sync`` archives.

Rendering: the scene is made of analytic primitives (the ground plane, box faces for
buildings, parked cars, poles, lamps, signs and trees, sky at infinity), generated along the
drive's road so the trajectory stays on the road and inside the scene. Every sample ray is
intersected exactly with the face planes inside each face's conservative screen bounds
(vectorised numpy: one pass per large face, front to back with an occlusion test, and one
batched pass for all small faces), so depth is the exact ray-plane distance. Textures
(multi-octave value noise at 0.1-6 m, bricks/panels/plaster, window grids, asphalt with lane
markings, kerbs, paving, verge; all edges box-filtered when baked) are baked once per drive
into a mip-mapped atlas and looked up trilinearly at each sample's footprint, so they do not
alias; each face has one constant shading factor, so brightness constancy holds (optional
per-frame exposure jitter multiplies whole frames). Antialiasing (``supersample=2``): rays
are traced on a grid twice as dense as the pixels that *includes* every pixel centre. A pixel
whose 3 x 3 window of samples sees a single surface is shaded once at its centre with the
texture prefiltered for the pixel footprint; a pixel on a depth or surface edge averages its
window with the [1, 2, 1]/4 tent. GT depth is the pixel-centre ray's z at no extra cost.
``supersample=3`` uses 3 x 3 samples per pixel (box), ``1`` one ray per pixel.

The Velodyne HDL-64E is simulated by casting its 64 beams (+2 to -24.9 deg) against the same
primitives from its own origin, so every point is exact w.r.t. the scene (points the cameras
cannot see, because of the lidar-camera parallax, are there as in real KITTI). Note that the
reference Eigen protocol (``kitti.velodyne_to_depth``) puts a point projecting to (u, v) at
pixel ``(round(u) - 1, round(v) - 1)``; our projections use the design's 0-based pixel
centres, so that sparse GT sits one pixel up-left of the image content, exactly as the
reproduced reference code does. The dense ``gt/`` depth has no such offset.

Splits: drives are train, then val, then test (the last ``test_drives``), so test drives are
disjoint from training ones. Train/val lists hold frames 1..F-2 (both neighbours exist), test
lists every ``test_stride``-th frame; all lines use the left camera (``l``). Odometry sequence
NN is the NN-th test drive, re-exported with camera-0 poses (``meta.json['odometry']``).
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import multiprocessing
import os
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import cv2
import numpy as np

__all__ = [
    "SyntheticConfig", "PROFILES", "generate", "resolve_config", "make_rig", "Rig",
    "simulate_trajectory", "Trajectory", "build_scene", "Scene", "render_frame",
    "relative_rotation_rates", "DEPTH_PNG_SCALE",
]

# KITTI 2011_09_26 rectified colour camera (public calibration values, metres and pixels).
KITTI_SIZE = (1242, 375)
KITTI_FOCAL = 721.5377
KITTI_CX = 609.5593
KITTI_CY = 172.8540
KITTI_BASELINE_M = 0.5327

CAM2_OFFSET_M = 0.06        # camera-2 centre this far left of camera 0 (KITTI: 0.0622 m)
GREY_BASELINE_M = 0.5372    # camera 0 -> camera 1
DEPTH_PNG_SCALE = 256.0     # GT depth PNG value = round(z * 256); 0 = no depth (sky, > 255 m)
LANE_OFFSET_M = 1.75        # the vehicle drives in the right lane, 1.75 m right of the centre
MIN_TURN_RADIUS_M = 10.0    # tighter road turns would fold the scene onto itself

PROFILES: dict[str, dict[str, float]] = {
    # speed m/s, yaw_rate rad/frame (peak), pitch/roll amplitude rad, camera height m.
    "drive": dict(speed=10.0, yaw_rate=0.05, pitch_amp=0.01, roll_amp=0.005, height=1.65),
    # A walking, hand-held rig: slow, with strong pitch and roll (makes fy, y0 observable)
    # and yaw mostly from panning, since a pedestrian path cannot turn at 0.05 rad/frame.
    "handheld": dict(speed=1.5, yaw_rate=0.04, pitch_amp=0.10, roll_amp=0.10, height=1.50),
}

# Velodyne HDL-64E: upper block +2..-8.33 deg, lower block -8.87..-24.87 deg.
LIDAR_ELEVATIONS_DEG = np.concatenate([np.linspace(2.0, -8.33, 32), np.linspace(-8.87, -24.87, 32)])
LIDAR_MIN_RANGE_M = 0.9
LIDAR_MAX_RANGE_M = 120.0

_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")
_MIP_LEVELS = 5             # atlas mip levels above level 0
_GUTTER = 2 ** _MIP_LEVELS  # texels around every atlas region (and region alignment)
_ATLAS_WIDTH = 4096
_STRIP_HALF_WIDTH_M = 12.0  # the (s, d) road texture covers |d| < this
_ATLAS_BUDGET = 32e6        # texels per drive (4 bytes each, plus half again for the mips)
_LAYOUT_CELL_M = 0.5
_LAYOUT_RADIUS_M = 45.0
_FAR = 1.0e4


# ==========================================================================================
# Configuration
# ==========================================================================================
@dataclass
class SyntheticConfig:
    """Everything that determines a synthetic dataset (same config -> identical bytes).

    Units: pixels at the output resolution for fx, fy, cx, cy (``None`` = KITTI's values
    scaled to ``width`` x ``height`` with the pixel-centre convention); metres for the
    baseline; m/s for ``speed``; radians per frame for ``yaw_rate`` (peak yaw change between
    consecutive frames); radians for the pitch/roll amplitudes; frames per second for ``fps``.
    ``None`` motion parameters take the ``profile``'s value (:data:`PROFILES`).
    """
    drives: int = 8
    frames: int = 150
    height: int = 128
    width: int = 416
    fx: float | None = None
    fy: float | None = None
    cx: float | None = None
    cy: float | None = None
    baseline: float = KITTI_BASELINE_M
    seed: int = 0
    date: str = "2021_09_27"
    test_drives: int = 2
    val_drives: int = 1
    odometry_sequences: int | None = None   # None = every test drive; 0 = no odometry layout
    profile: str = "drive"
    speed: float | None = None
    yaw_rate: float | None = None
    pitch_amp: float | None = None
    roll_amp: float | None = None
    fps: float = 10.0
    lighting_jitter: float = 0.0            # std of the per-frame log exposure gain
    supersample: int = 2                    # 1 (none), 2 (tent on a 2x grid), 3 (3x3 box)
    velodyne: str = "all"                   # "all", "test" (test drives only) or "none"
    lidar_hfov_deg: float = 100.0           # azimuth range of the simulated scan, centred ahead
    lidar_azimuth_res_deg: float = 0.2
    test_stride: int = 1                    # every n-th frame of a test drive in test_files
    workers: int = 1                        # processes rendering drives in parallel
    png_compression: int = 1                # zlib level of the written PNGs (0-9)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def kitti_intrinsics(width: int, height: int) -> tuple[float, float, float, float]:
    """KITTI's (fx, fy, cx, cy) resized to ``width`` x ``height`` (pixel centres at integers:
    ``x' = (x + 0.5) s - 0.5``), pixels."""
    sx, sy = width / KITTI_SIZE[0], height / KITTI_SIZE[1]
    return (KITTI_FOCAL * sx, KITTI_FOCAL * sy, (KITTI_CX + 0.5) * sx - 0.5, (KITTI_CY + 0.5) * sy - 0.5)


def resolve_config(cfg: SyntheticConfig) -> SyntheticConfig:
    """A copy with every ``None`` filled in (intrinsics, profile motion), validated."""
    if cfg.profile not in PROFILES:
        raise ValueError(f"profile must be one of {sorted(PROFILES)}, got {cfg.profile!r}")
    c = dataclasses.replace(cfg)
    fx, fy, cx, cy = kitti_intrinsics(c.width, c.height)
    c.fx = float(fx if c.fx is None else c.fx)
    c.fy = float(fy if c.fy is None else c.fy)
    c.cx = float(cx if c.cx is None else c.cx)
    c.cy = float(cy if c.cy is None else c.cy)
    prof = PROFILES[c.profile]
    for k in ("speed", "yaw_rate", "pitch_amp", "roll_amp"):
        if getattr(c, k) is None:
            setattr(c, k, float(prof[k]))
    if c.odometry_sequences is None:
        c.odometry_sequences = c.test_drives
    checks = [
        (c.width >= 16 and c.height >= 8, f"image size {c.width}x{c.height} is too small"),
        (c.frames >= 3, "frames must be >= 3 (train lines need both neighbours)"),
        (c.drives >= 1 and c.test_drives >= 0 and c.val_drives >= 0, "drive counts must be >= 0"),
        (c.drives > c.test_drives + c.val_drives,
         f"{c.drives} drives leave no training drive after {c.test_drives} test + {c.val_drives} val"),
        (0 <= c.odometry_sequences <= c.test_drives,
         f"odometry_sequences ({c.odometry_sequences}) re-exports test drives, so it must be "
         f"between 0 and test_drives ({c.test_drives})"),
        (c.fx > 0 and c.fy > 0, "focal lengths must be positive"),
        (c.baseline > 0, "baseline must be positive"),
        (c.fps > 0 and c.speed > 0, "fps and speed must be positive"),
        (c.yaw_rate >= 0 and c.pitch_amp >= 0 and c.roll_amp >= 0, "motion amplitudes must be >= 0"),
        (c.supersample in (1, 2, 3), "supersample must be 1, 2 or 3"),
        (c.velodyne in ("all", "test", "none"), "velodyne must be 'all', 'test' or 'none'"),
        (0 < c.lidar_hfov_deg <= 360 and c.lidar_azimuth_res_deg > 0, "bad lidar field of view"),
        (c.test_stride >= 1 and c.workers >= 1, "test_stride and workers must be >= 1"),
        (0 <= c.png_compression <= 9, "png_compression must be 0..9"),
        (c.lighting_jitter >= 0, "lighting_jitter must be >= 0"),
        (len(c.date) == 10 and c.date[4] == c.date[7] == "_" and c.date.replace("_", "").isdigit(),
         f"date must look like YYYY_MM_DD, got {c.date!r}"),
    ]
    for ok, msg in checks:
        if not ok:
            raise ValueError(msg)
    return c


def drive_name(date: str, index: int) -> str:
    """KITTI drive folder name of drive ``index`` (1-based)."""
    return f"{date}_drive_{index:04d}_sync"


def drive_splits(cfg: SyntheticConfig) -> list[str]:
    """'train' / 'val' / 'test' of every drive, in drive order: the last drives are test."""
    n_train = cfg.drives - cfg.val_drives - cfg.test_drives
    return ["train"] * n_train + ["val"] * cfg.val_drives + ["test"] * cfg.test_drives


# ==========================================================================================
# Small geometry helpers
# ==========================================================================================
def _rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]], np.float64)


def _rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]], np.float64)


def _rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]], np.float64)


def _rodrigues(v) -> np.ndarray:
    v = np.asarray(v, np.float64)
    th = float(np.linalg.norm(v))
    if th < 1e-15:
        return np.eye(3)
    k = v / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def _small_rotation(rng: np.random.Generator, deg: float) -> np.ndarray:
    """A rotation by exactly ``deg`` degrees about a random axis."""
    axis = rng.normal(size=3)
    return _rodrigues(axis / np.linalg.norm(axis) * math.radians(deg))


def _log_rotation(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector (radians) of rotation matrices ``[..., 3, 3]``."""
    r = np.asarray(r, np.float64)
    cos = np.clip((np.trace(r, axis1=-2, axis2=-1) - 1) / 2, -1, 1)
    th = np.arccos(cos)
    w = np.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    s = np.sin(th)
    scale = np.where(s > 1e-9, th / np.maximum(2 * s, 1e-300), 0.5)
    return w * scale[..., None]


def relative_rotation_rates(poses: np.ndarray) -> np.ndarray:
    """Per-frame rotation ``[N-1, 3]`` (rx, ry, rz) in radians between consecutive camera
    poses (camera-to-world ``[N, 4, 4]``), expressed in the earlier camera's frame: with
    x right, y down, z forward, ``rx`` is pitch, ``ry`` yaw and ``rz`` roll (eq. 9's r_x, r_y)."""
    r = np.asarray(poses, np.float64)[:, :3, :3]
    rel = np.einsum("nji,njk->nik", r[:-1], r[1:])
    return _log_rotation(rel)


def _fmt_e(values) -> str:
    """KITTI calibration numbers: ``%e`` separated by spaces (no negative zeros)."""
    return " ".join(f"{float(v) + 0.0:e}" for v in np.ravel(values))


# ==========================================================================================
# The rig and its calibration files
# ==========================================================================================
@dataclass
class Rig:
    """Rectified stereo rig + Velodyne + IMU of one date.

    ``centres[c]``: camera ``c`` centre in the rectified camera-0 frame (metres).
    ``R_rect[c]``: ``R_rect_0c``. ``T_velo_to_cam``: Velodyne -> *unrectified* camera 0 (4x4,
    as calib_velo_to_cam.txt). ``size``: (W, H) pixels.
    """
    K: np.ndarray
    size: tuple[int, int]
    baseline: float
    centres: dict[int, np.ndarray]
    R_rect: dict[int, np.ndarray]
    T_velo_to_cam: np.ndarray
    T_imu_to_velo: np.ndarray

    def P(self, cam: int) -> np.ndarray:
        """``P_rect_0{cam}`` (3x4): rectified camera-0 coordinates -> pixels of camera cam."""
        p = np.zeros((3, 4))
        p[:, :3] = self.K
        p[:, 3] = -self.K @ self.centres[cam]
        return p

    @property
    def T_velo_to_rect(self) -> np.ndarray:
        """Velodyne -> rectified camera 0 (4x4): ``R_rect_00 T_velo_to_cam`` (odometry's Tr)."""
        rect = np.eye(4)
        rect[:3, :3] = self.R_rect[0]
        return rect @ self.T_velo_to_cam

    def cam_to_cam_text(self, calib_time: str) -> str:
        w, h = self.size
        lines = [f"calib_time: {calib_time}", "corner_dist: " + _fmt_e([0.0995])]
        r00 = self.R_rect[0]
        for c in range(4):
            # Unrectified camera c: the same pinhole, rotated so that R_rect_0c rectifies it
            # onto camera 0's rectified orientation: R_rect_0c R_0c = R_rect_00.
            r0c = self.R_rect[c].T @ r00
            c_unrect = r00.T @ self.centres[c]            # centre in unrectified camera 0
            t0c = -r0c @ c_unrect
            if c == 0:
                r0c, t0c = np.eye(3), np.zeros(3)
            lines += [
                f"S_{c:02d}: " + _fmt_e([w, h]),
                f"K_{c:02d}: " + _fmt_e(self.K),
                f"D_{c:02d}: " + _fmt_e(np.zeros(5)),
                f"R_{c:02d}: " + _fmt_e(r0c),
                f"T_{c:02d}: " + _fmt_e(t0c),
                f"S_rect_{c:02d}: " + _fmt_e([w, h]),
                f"R_rect_{c:02d}: " + _fmt_e(self.R_rect[c]),
                f"P_rect_{c:02d}: " + _fmt_e(self.P(c)),
            ]
        return "\n".join(lines) + "\n"

    def velo_to_cam_text(self, calib_time: str) -> str:
        t = self.T_velo_to_cam
        return "\n".join([f"calib_time: {calib_time}", "R: " + _fmt_e(t[:3, :3]), "T: " + _fmt_e(t[:3, 3]),
                          "delta_f: " + _fmt_e([0, 0]), "delta_c: " + _fmt_e([0, 0])]) + "\n"

    def imu_to_velo_text(self, calib_time: str) -> str:
        t = self.T_imu_to_velo
        return "\n".join([f"calib_time: {calib_time}", "R: " + _fmt_e(t[:3, :3]),
                          "T: " + _fmt_e(t[:3, 3])]) + "\n"

    def odometry_calib_text(self) -> str:
        """KITTI odometry calib.txt: P0..P3 and Tr (Velodyne -> rectified camera 0), ``%.12e``."""
        rows = [(f"P{c}", self.P(c)) for c in range(4)] + [("Tr", self.T_velo_to_rect[:3])]
        return "".join(f"{k}: " + " ".join(f"{float(v) + 0.0:.12e}" for v in np.ravel(m)) + "\n"
                       for k, m in rows)


def make_rig(cfg: SyntheticConfig) -> Rig:
    """The rig of a (resolved) config; the small rotations are drawn from ``cfg.seed``."""
    rng = np.random.default_rng([cfg.seed, 0x52494721])
    k = np.array([[cfg.fx, 0, cfg.cx], [0, cfg.fy, cfg.cy], [0, 0, 1]], np.float64)
    centres = {0: np.zeros(3), 1: np.array([GREY_BASELINE_M, 0, 0]),
               2: np.array([-CAM2_OFFSET_M, 0, 0]), 3: np.array([-CAM2_OFFSET_M + cfg.baseline, 0, 0])}
    r_rect = {c: _small_rotation(rng, rng.uniform(0.3, 0.8) if c == 0 else rng.uniform(0.2, 1.4))
              for c in range(4)}
    # Velodyne axes x forward, y left, z up -> camera axes x right, y down, z forward, with a
    # small mounting error; the lidar sits 7.6 cm above and 27 cm behind camera 0 (KITTI-like).
    axes = np.array([[0, -1, 0], [0, 0, -1], [1, 0, 0]], np.float64)
    t_vc = np.eye(4)
    t_vc[:3, :3] = _small_rotation(rng, 0.6) @ axes
    t_vc[:3, 3] = [-0.004, -0.076, -0.272]
    t_iv = np.eye(4)
    t_iv[:3, :3] = _small_rotation(rng, 0.5)
    t_iv[:3, 3] = [-0.81, 0.32, -0.80]
    return Rig(K=k, size=(cfg.width, cfg.height), baseline=float(cfg.baseline), centres=centres,
               R_rect=r_rect, T_velo_to_cam=t_vc, T_imu_to_velo=t_iv)


def _calib_time(date: str, hour: int) -> str:
    y, m, d = (int(x) for x in date.split("_"))
    return f"{d:02d}-{_MONTHS[m - 1]}-{y:04d} {hour:02d}:00:00"


# ==========================================================================================
# Trajectory
# ==========================================================================================
@dataclass
class Trajectory:
    """Sampled motion of one drive.

    ``times``: seconds since frame 0 ``[N]``; ``stamps_ns``: absolute nanoseconds since the
    epoch ``[N]``; ``R_wc``: rectified-rig orientation, camera -> world ``[N, 3, 3]``;
    ``c0``: camera-0 centre in the world ``[N, 3]`` (metres, world y down, ground y = 0);
    ``road``: road centreline ``[M, 2]`` (world x, z) at 0.5 m arc spacing, extending 15 m
    before the first and 120 m beyond the last frame; ``yaw_rate_path``: the path's peak yaw
    rate actually used (rad/frame; lower than requested if the turn radius limit bit).
    """
    times: np.ndarray
    stamps_ns: np.ndarray
    R_wc: np.ndarray
    c0: np.ndarray
    road: np.ndarray
    yaw_rate_path: float

    def camera_poses(self, rig: Rig, cam: int) -> np.ndarray:
        """Camera ``cam`` -> world ``[N, 4, 4]``."""
        n = len(self.times)
        t = np.tile(np.eye(4), (n, 1, 1))
        t[:, :3, :3] = self.R_wc
        t[:, :3, 3] = self.c0 + self.R_wc @ rig.centres[cam]
        return t

    def relative_poses(self, rig: Rig, cam: int) -> np.ndarray:
        """Camera ``cam`` poses in its first frame (KITTI pose files) ``[N, 4, 4]``."""
        t = self.camera_poses(rig, cam)
        r0, p0 = t[0, :3, :3], t[0, :3, 3]
        out = t.copy()
        out[:, :3, :3] = np.einsum("ji,njk->nik", r0, t[:, :3, :3])
        out[:, :3, 3] = (t[:, :3, 3] - p0) @ r0
        out[0] = np.eye(4)                    # exactly, not up to rounding
        return out


def _turn_schedule(rng, duration: float, peak: float) -> list[tuple[float, float, float]]:
    """(start s, length s, peak rad/s) of the turns of a drive: short straight first, then the
    first turn at the full peak (so every drive long enough reaches the requested rate), then
    alternating straights and turns of random sign and 50-100 % of the peak."""
    turns, t, first = [], rng.uniform(0.3, 1.5), True
    while t < duration:
        length = rng.uniform(2.5, 5.0)
        amp = peak if first else peak * rng.uniform(0.5, 1.0)
        turns.append((t, length, amp * (1.0 if rng.random() < 0.5 else -1.0)))
        t += length + rng.uniform(1.5, 5.0)
        first = False
    return turns


def _sines(rng, t: np.ndarray, amp: float, freqs: tuple[tuple[float, float], ...],
           weights: tuple[float, ...]) -> np.ndarray:
    out = np.zeros_like(t)
    for (lo, hi), wgt in zip(freqs, weights):
        out += wgt * np.sin(2 * np.pi * rng.uniform(lo, hi) * t + rng.uniform(0, 2 * np.pi))
    return amp * out


def simulate_trajectory(cfg: SyntheticConfig, n_frames: int, rng: np.random.Generator) -> Trajectory:
    """Smooth motion of the rig for one drive (``cfg`` resolved).

    ``drive``: the vehicle follows its path in the right lane; turns have a sin^2 yaw-rate
    profile peaking at ``cfg.yaw_rate`` rad/frame, the speed drops by up to 40 % in turns, and
    pitch/roll/height oscillate a little (sums of two sines, 0.3-2.5 Hz). ``handheld``: a
    walking camera; the path turns gently (radius >= 10 m) and a panning oscillation supplies
    the yaw rate, with strong pitch/roll at walking frequencies.
    """
    fps, v0 = float(cfg.fps), float(cfg.speed)
    handheld = cfg.profile == "handheld"
    duration = (n_frames - 1) / fps
    dt = 1.0 / (fps * 8.0)
    t_pre, t_post = 15.0 / v0, 120.0 / v0
    t = np.arange(-t_pre, duration + t_post + dt, dt)

    # Path yaw rate (rad/s), limited so that the turn radius stays >= MIN_TURN_RADIUS_M.
    want = cfg.yaw_rate * fps
    slow = 0.4 if not handheld else 0.0
    v_turn = v0 * (1.0 - slow)
    peak = min(want if not handheld else 0.5 * want, v_turn / MIN_TURN_RADIUS_M)
    omega = np.zeros_like(t)
    for start, length, amp in _turn_schedule(rng, duration, peak):
        m = (t >= start) & (t < start + length)
        omega[m] += amp * np.sin(np.pi * (t[m] - start) / length) ** 2
    speed = v0 * (1.0 - slow * np.abs(omega) / max(peak, 1e-12)) \
        * (1.0 + 0.03 * np.sin(2 * np.pi * t / rng.uniform(6, 12) + rng.uniform(0, 6.3)))
    if peak > 0:
        omega = np.clip(omega, -speed / MIN_TURN_RADIUS_M, speed / MIN_TURN_RADIUS_M)

    # Integrate heading and position (trapezoid), then put frame 0 at the origin, heading +z.
    def integrate(y):
        out = np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dt)])
        return out - np.interp(0.0, t, out)

    psi = integrate(omega)
    x, z = integrate(speed * np.sin(psi)), integrate(speed * np.cos(psi))

    if handheld:
        # Panning: one dominant sine whose peak rate is the requested yaw rate (a period of
        # 3-5 s, so any clip of a few seconds reaches it), plus a small faster wobble.
        f1, f2 = rng.uniform(0.2, 0.33), rng.uniform(0.6, 0.9)
        a_pan = min(want / (2 * np.pi * f1), 0.5)
        ph1, ph2 = rng.uniform(0, 6.3, 2)
        pan = a_pan * (np.sin(2 * np.pi * f1 * t + ph1) + 0.05 * np.sin(2 * np.pi * f2 * t + ph2))
        pitch = _sines(rng, t, cfg.pitch_amp, ((0.4, 0.9), (1.6, 2.4)), (0.65, 0.35))
        roll = _sines(rng, t, cfg.roll_amp, ((0.3, 0.8), (0.9, 1.4)), (0.65, 0.35))
        height = PROFILES["handheld"]["height"] + _sines(rng, t, 0.03, ((1.7, 2.1),), (1.0,))
        lateral = _sines(rng, t, 0.06, ((0.8, 1.0), (0.1, 0.2)), (0.6, 0.4))
    else:
        pan = np.zeros_like(t)
        pitch = _sines(rng, t, cfg.pitch_amp, ((0.3, 0.8), (1.2, 2.5)), (0.65, 0.35))
        roll = _sines(rng, t, cfg.roll_amp, ((0.2, 0.6), (1.0, 2.0)), (0.65, 0.35))
        height = PROFILES["drive"]["height"] + _sines(rng, t, 0.01, ((1.0, 2.0),), (1.0,))
        lateral = _sines(rng, t, 0.08, ((0.05, 0.15),), (1.0,))

    # Frame times: nominal 1/fps with sub-millisecond jitter (KITTI's are not exactly even).
    jitter = np.clip(rng.normal(0.0, 2e-4, n_frames), -6e-4, 6e-4)
    jitter[0] = 0.0
    times = np.arange(n_frames) / fps + jitter
    at = lambda y: np.interp(times, t, y)  # noqa: E731
    psi_f, x_f, z_f = at(psi), at(x), at(z)
    right = np.stack([np.cos(psi_f), -np.sin(psi_f)], 1)
    lat_f = at(lateral)
    c0 = np.stack([x_f + lat_f * right[:, 0], -at(height), z_f + lat_f * right[:, 1]], 1)
    r_wc = np.stack([_rot_y(a) @ _rot_x(p) @ _rot_z(r)
                     for a, p, r in zip(psi_f + at(pan), at(pitch), at(roll))])

    # Road centreline: the path shifted left by the lane offset, resampled every 0.5 m.
    road = np.stack([x - LANE_OFFSET_M * np.cos(psi), z + LANE_OFFSET_M * np.sin(psi)], 1)
    seg = np.hypot(*np.diff(road, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s_new = np.arange(0.0, arc[-1], _LAYOUT_CELL_M)
    road = np.stack([np.interp(s_new, arc, road[:, 0]), np.interp(s_new, arc, road[:, 1])], 1)

    y0, mo, d = (int(v) for v in cfg.date.split("_"))
    day = _dt.datetime(y0, mo, d, tzinfo=_dt.timezone.utc)
    start_ns = int(day.timestamp()) * 10 ** 9 + int(rng.integers(9 * 3600, 17 * 3600)) * 10 ** 9 \
        + int(rng.integers(0, 10 ** 9))
    stamps = start_ns + np.round(times * 1e9).astype(np.int64)
    return Trajectory(times=times, stamps_ns=stamps, R_wc=r_wc, c0=c0, road=road,
                      yaw_rate_path=float(peak / fps))


def _stamp_text(ns: np.ndarray) -> str:
    """KITTI raw timestamps: ``2011-09-26 13:02:25.961661696`` one a line."""
    out = []
    for v in np.asarray(ns, np.int64):
        sec, frac = divmod(int(v), 10 ** 9)
        t = _dt.datetime.fromtimestamp(sec, tz=_dt.timezone.utc)
        out.append(t.strftime("%Y-%m-%d %H:%M:%S") + f".{frac:09d}")
    return "\n".join(out) + "\n"


# ==========================================================================================
# Procedural textures (baked into the atlas)
# ==========================================================================================
def _hash01(i: np.ndarray, j: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic uniform [0, 1) per integer lattice node (splitmix64-style mixing), so
    noise depends only on (seed, absolute position) and any two bakes of the same area agree."""
    mask = np.uint64(0xFFFFFFFFFFFFFFFF)
    h = (np.asarray(i, np.int64).view(np.uint64) * np.uint64(0x9E3779B97F4A7C15)) \
        ^ (np.asarray(j, np.int64).view(np.uint64) * np.uint64(0xC2B2AE3D27D4EB4F)) \
        ^ np.uint64((seed * 0x165667B19E3779F9) & 0xFFFFFFFFFFFFFFFF)
    h &= mask
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xFF51AFD7ED558CCD)
    h ^= h >> np.uint64(33)
    h *= np.uint64(0xC4CEB9FE1A85EC53)
    h ^= h >> np.uint64(33)
    return (h >> np.uint64(11)).astype(np.float64) * (1.0 / 2 ** 53)


def _regular_step(x: np.ndarray, axis: int) -> float | None:
    """Spacing of a regular coordinate vector shaped (1, W) (axis 1) or (H, 1) (axis 0)."""
    if x.ndim != 2 or x.shape[1 - axis] != 1 or x.shape[axis] < 2:
        return None
    return float(x.flat[-1] - x.flat[0]) / (x.shape[axis] - 1)


def _noise(seed: int, x: np.ndarray, y: np.ndarray, cell: float, period: tuple[float, float] | None = None
           ) -> np.ndarray:
    """Smooth value noise (about unit variance) at coordinates ``x``, ``y`` (metres) with
    feature size ``cell``. ``period`` (px, py) in metres makes it tile (a multiple of
    ``cell``): hashed lattice values interpolated bicubically at arbitrary coordinates, so
    it depends only on (seed, position). Without a period, on the regular texel grids of a
    bake (x a row, y a column), a random lattice every ``round(cell / texel)`` texels is
    upsampled with one aligned ``cv2.resize`` (much faster; consistent within one bake)."""
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    sx, sy = _regular_step(x, 1), _regular_step(y, 0)
    if period is None and sx is not None and sy is not None and abs(sx - sy) < 1e-3 * sx:
        k = max(1, int(round(cell / sx)))
        h, w = y.shape[0], x.shape[1]
        nh, nw = -(-h // k) + 1, -(-w // k) + 1
        lat = np.random.default_rng(seed & 0xFFFFFFFFFFFF).standard_normal((nh, nw)).astype(np.float32)
        if k == 1:
            return lat[:h, :w]
        up = cv2.resize(lat, (nw * k, nh * k), interpolation=cv2.INTER_CUBIC)
        return up[:h, :w] * np.float32(1.6)
    i0 = int(math.floor(float(x.min()) / cell)) - 2
    j0 = int(math.floor(float(y.min()) / cell)) - 2
    ni = int(math.floor(float(x.max()) / cell)) + 3 - i0 + 1
    nj = int(math.floor(float(y.max()) / cell)) + 3 - j0 + 1
    ii, jj = np.meshgrid(np.arange(i0, i0 + ni), np.arange(j0, j0 + nj))
    if period is not None:
        ii = np.mod(ii, int(round(period[0] / cell)))
        jj = np.mod(jj, int(round(period[1] / cell)))
    grid = ((_hash01(ii, jj, seed) - 0.5) * 3.4641).astype(np.float32)     # unit variance
    mx = (x / cell - i0).astype(np.float32)
    my = (y / cell - j0).astype(np.float32)
    shape = np.broadcast_shapes(mx.shape, my.shape)
    mx, my = np.broadcast_to(mx, shape), np.broadcast_to(my, shape)
    flat = shape if len(shape) == 2 else (1, int(np.prod(shape)))
    out = cv2.remap(grid, np.ascontiguousarray(mx).reshape(flat), np.ascontiguousarray(my).reshape(flat),
                    cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    return (out.reshape(shape) * 1.6).astype(np.float32)   # bicubic lattice noise has std ~0.6


def _fbm(seed: int, x, y, cells: tuple[float, ...], amps: tuple[float, ...], period=None) -> np.ndarray:
    """Multi-octave value noise: sum of ``amps[i] * noise(cells[i])`` (octave i seeded
    ``seed + i``). On bake grids, octaves finer than 1.5 texels are left out: they would
    only be averaged away by the mip levels."""
    x, y = np.asarray(x), np.asarray(y)
    step = _regular_step(x, 1)
    out = np.float32(0.0)
    if period is None and step is not None and _regular_step(y, 0) is not None:
        # Octaves >= 8 texels are summed on a grid 4x coarser and upsampled once (they are
        # smooth at that spacing): one full-resolution pass instead of three per octave.
        coarse = [(i, c, a) for i, (c, a) in enumerate(zip(cells, amps)) if c >= 8 * step]
        if coarse and min(x.shape[1], y.shape[0]) >= 16:
            k = 4
            xc, yc = x[:, ::k], y[::k, :]
            acc = np.float32(0.0)
            for i, c, a in coarse:
                acc = acc + np.float32(a) * _noise(seed * 31 + i, xc, yc, c)
            h, w = y.shape[0], x.shape[1]
            acc = np.broadcast_to(acc, (yc.shape[0], xc.shape[1])).astype(np.float32)
            # Coarse sample j sits at fine index k j: align with an exact affine remap.
            up = cv2.resize(acc, (acc.shape[1] * k, acc.shape[0] * k), interpolation=cv2.INTER_LINEAR)
            shift = (k - 1) / 2.0
            m_ = np.float32([[1, 0, shift], [0, 1, shift]])
            up = cv2.warpAffine(up, m_, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
            out = up
        else:
            coarse = []
        done = {i for i, _, _ in coarse}
    else:
        done = set()
    for i, (c, a) in enumerate(zip(cells, amps)):
        if i in done or (period is None and step is not None and c < 1.5 * step):
            continue
        out = out + np.float32(a) * _noise(seed * 31 + i, x, y, c, period)
    return out


def _pulses(x: np.ndarray, period: float, start: float, width: float, m: float) -> np.ndarray:
    """Box-filtered coverage in [0, 1] of intervals ``[start + k period, + width)`` over the
    texel ``[x - m/2, x + m/2]`` (exact integral, so thin lines do not alias when baked)."""
    def cum(v):
        r = v - start
        return np.floor(r / period) * width + np.clip(np.mod(r, period), 0.0, width)
    return (cum(x + 0.5 * m) - cum(x - 0.5 * m)) / m


def _interval(x: np.ndarray, lo: float, hi: float, m: float) -> np.ndarray:
    """Box-filtered coverage of ``[lo, hi]`` over the texel around ``x``."""
    return (np.clip(x + 0.5 * m, lo, hi) - np.clip(x - 0.5 * m, lo, hi)) / m


def _mix(a: np.ndarray, b, t: np.ndarray) -> np.ndarray:
    return a + (np.asarray(b, np.float32) - a) * t[..., None]


def _rgb(base, shape) -> np.ndarray:
    return np.broadcast_to(np.asarray(base, np.float32), tuple(shape) + (3,)).astype(np.float32)


_FACADE_COLOURS = {
    "brick": [(0.55, 0.30, 0.22), (0.62, 0.40, 0.30), (0.50, 0.36, 0.30), (0.70, 0.58, 0.42)],
    "plaster": [(0.80, 0.76, 0.68), (0.72, 0.66, 0.55), (0.62, 0.66, 0.70), (0.78, 0.68, 0.58),
                (0.66, 0.62, 0.60), (0.74, 0.74, 0.64)],
    "panel": [(0.58, 0.58, 0.56), (0.66, 0.64, 0.60), (0.50, 0.54, 0.58)],
}


def _facade_params(rng, height: float) -> dict:
    style = ("brick", "plaster", "panel")[int(rng.choice(3, p=[0.4, 0.4, 0.2]))]
    cols = _FACADE_COLOURS[style]
    base = np.array(cols[int(rng.integers(len(cols)))]) * rng.uniform(0.88, 1.08, 3)
    bw = rng.uniform(0.40, 0.65)
    return dict(
        style=style, base=np.clip(base, 0.1, 0.9), height=height,
        brick=(bw, bw * rng.uniform(0.45, 0.55), rng.uniform(0.025, 0.04)),
        mortar=np.array([0.78, 0.76, 0.72]) * rng.uniform(0.8, 1.05),
        panel=(rng.uniform(1.2, 2.4), rng.uniform(1.0, 1.8)),
        ground_floor=rng.uniform(3.4, 4.4), floor=rng.uniform(2.8, 3.4),
        bay=rng.uniform(2.4, 3.6), win_w=rng.uniform(0.9, 1.5), win_h=rng.uniform(1.2, 1.7),
        sill=rng.uniform(0.8, 1.0), frame=rng.uniform(0.05, 0.09),
        frame_col=np.array([0.85, 0.84, 0.80]) * rng.uniform(0.6, 1.05),
        glass=np.array([0.16, 0.19, 0.24]) * rng.uniform(0.8, 1.4),
        shops=bool(rng.random() < 0.5), windows=bool(rng.random() < 0.9),
        tone_seed=int(rng.integers(2 ** 31)),
    )


def _bake_facade(seed: int, p: dict, x: np.ndarray, y: np.ndarray, m: float, face_len: float,
                 windows: bool) -> np.ndarray:
    """Facade texture at face coordinates ``x`` (along, m, a row) and ``y`` (down from the
    roof line, m, a column); RGB float32. Bricks / panels / plaster with multi-octave
    weathering, plinth and cornice bands, and a window grid. Every edge is box-filtered over
    the texel, so nothing aliases at any texel size; the matchable texture lives mostly at
    0.15-3 m, well above the sampling limit."""
    f32 = np.float32
    x = x.astype(f32)
    y = y.astype(f32)
    zg = f32(p["height"]) - y                                      # height above ground, column
    tones = np.random.default_rng(p["tone_seed"]).normal(0, 1, (67, 61)).astype(f32)
    base = np.asarray(p["base"], f32)
    amp = 1.6 if p["style"] == "plaster" else 1.0
    lum = 1 + _fbm(seed, x, y, (3.0, 1.1, 0.45, 0.18), tuple(a * amp for a in (0.05, 0.05, 0.045, 0.035)))
    joint = None
    if p["style"] == "brick":
        bw, bh, mw = p["brick"]
        row = np.floor(zg / bh)
        xo = x + np.mod(row, 2) * f32(0.5 * bw)                  # running bond
        col = np.floor(xo / bw)
        lum = lum * (1 + f32(0.09) * tones[row.astype(np.int64) % 67, col.astype(np.int64) % 61])
        joint = 1 - (1 - _pulses(zg, bh, 0.0, mw, m)) * (1 - _pulses(xo, bw, 0.0, mw, m))
        joint_col = np.asarray(p["mortar"], f32) * f32(base.mean() / 0.55)
    elif p["style"] == "panel":
        pw, ph = p["panel"]
        ti = np.floor(zg / ph).astype(np.int64) % 67
        tj = np.floor(x / pw).astype(np.int64) % 61
        lum = lum * (1 + f32(0.06) * tones[ti, tj])
        joint = 1 - (1 - _pulses(zg, ph, 0.0, 0.03, m)) * (1 - _pulses(x, pw, 0.0, 0.03, m))
        joint_col = base * f32(0.45)
    # Plinth (darker) and cornice (lighter) bands.
    lum = lum * (1 - f32(0.45) * _interval(zg, -10.0, 0.45, m)) * (1 + f32(0.15) * _interval(y, -10.0, 0.35, m))
    shape = lum.shape
    w_frame = w_glass = None
    if windows and p["windows"]:
        bay = p["bay"]
        n_bays = max(int((face_len - 0.8) // bay), 0)
        x0 = 0.5 * (face_len - n_bays * bay)
        in_bays = _interval(x, x0, x0 + n_bays * bay, m)
        ww, wh, fr = p["win_w"], p["win_h"], p["frame"]
        gf, fl = p["ground_floor"], p["floor"]
        upper = _interval(zg, gf, p["height"] - 0.9, m)
        wz = gf + p["sill"]
        fx_ = _pulses(x, bay, x0 + 0.5 * (bay - ww) - fr, ww + 2 * fr, m) * in_bays
        gx_ = _pulses(x, bay, x0 + 0.5 * (bay - ww), ww, m) * in_bays
        w_frame = fx_ * (_pulses(zg, fl, wz - fr, wh + 2 * fr, m) * upper)
        w_glass = gx_ * (_pulses(zg, fl, wz, wh, m) * upper)
        if p["shops"]:
            sw = 0.8 * bay
            w_frame = w_frame + _pulses(x, bay, x0 + 0.5 * (bay - sw) - fr, sw + 2 * fr, m) * in_bays \
                * _interval(zg, 0.45 - fr, gf - 0.7 + fr, m)
            w_glass = w_glass + _pulses(x, bay, x0 + 0.5 * (bay - sw), sw, m) * in_bays \
                * _interval(zg, 0.45, gf - 0.7, m)
        w_glass = np.clip(w_glass, 0, 1)
        w_frame = np.clip(w_frame, 0, 1) - w_glass                 # the frame ring only
        # Per-window glass tone (a few lit or curtained), brighter towards the top (sky reflection).
        wi = (np.floor((zg - gf) / fl).astype(np.int64) + 7) % 67
        wj = (np.floor((x - x0) / bay).astype(np.int64) * 7 + 3) % 61
        t = tones[wi, wj]
        lit = (t > 1.3).astype(f32)
        glass_l = (1 + f32(0.25) * t) * (1 + f32(0.25) * np.mod(-zg, fl) / f32(fl))
    out = np.empty(shape + (3,), f32)
    glass = np.asarray(p["glass"], f32)
    frame = np.asarray(p["frame_col"], f32)
    warm = np.asarray([0.35, 0.30, 0.18], f32)
    for c in range(3):
        v = lum * base[c]
        if joint is not None:
            v = v + (lum * joint_col[c] - v) * joint
        if w_frame is not None:
            v = v * (1 - w_frame - w_glass) + w_frame * frame[c] + w_glass * (glass_l * glass[c] + lit * warm[c])
        out[..., c] = v
    return out


def _bake_ground_strip(seed: int, s: np.ndarray, d: np.ndarray, m: float) -> np.ndarray:
    """Road texture in road coordinates: ``s`` arc length (row vector), ``d`` signed lateral
    offset (column, positive right), metres. Asphalt lanes with repair patches, dashed centre
    line, edge lines, parking bays, kerb, paving slabs, then a grass/gravel verge.

    Each material is evaluated only on the rows of its band of |d| (plus the texel rows it
    shares with its neighbours, blended by box-filtered coverage)."""
    f32 = np.float32
    s = s.astype(f32)
    d = d.astype(f32)
    out = np.zeros((d.shape[0], s.shape[1], 3), f32)
    ad_all = np.abs(d[:, 0])
    octave = iter(range(10_000))

    def ns(ss, dd, cells, amps):
        return _fbm(seed * 101 + next(octave), ss, dd, cells, amps)

    def asphalt(dd, ad):
        a = 0.34 * (1 + ns(s, dd, (4.0, 1.2, 0.4, 0.13), (0.06, 0.06, 0.06, 0.05)))
        a = a * (1 - 0.35 * np.clip(ns(s, dd, (6.0,), (1.0,)) - 0.9, 0, 0.4))
        wear = np.clip(1 - 0.25 * ns(s, dd, (0.5, 0.15), (1.0, 0.7)), 0.4, 1.0)
        paint = np.clip(_interval(dd, -0.075, 0.075, m) * _pulses(s, 9.0, 0.0, 3.0, m)
                        + _interval(ad, 3.44, 3.56, m)
                        + _interval(ad, 3.6, 5.6, m) * _pulses(s, 6.0, 0.0, 0.12, m), 0, 1) * wear
        return [a * t * (1 - paint) + paint * wv for t, wv in zip((1.0, 1.0, 1.03), (0.86, 0.86, 0.84))]

    def kerb(dd, ad):
        k = 1 + ns(s, dd, (0.8, 0.2), (0.05, 0.05))
        return [k * t for t in (0.62, 0.61, 0.58)]

    def pave(dd, ad):
        tones = np.random.default_rng(seed + next(octave)).normal(0, 1, (61, 997)).astype(f32)
        tile = tones[np.floor(dd / 0.6).astype(np.int64) % 61, np.floor(s / 0.6).astype(np.int64) % 997]
        joints = 1 - (1 - _pulses(s, 0.6, 0.0, 0.02, m)) * (1 - _pulses(ad, 0.6, 0.0, 0.02, m))
        pv = (1 + 0.07 * tile + ns(s, dd, (1.5, 0.3), (0.04, 0.04))) * (1 - 0.48 * joints)
        return [pv * t for t in (0.58, 0.55, 0.50)]

    def verge(dd, ad):
        v = 1 + ns(s, dd, (3.0, 0.9, 0.3, 0.1), (0.12, 0.1, 0.08, 0.06))
        return [v * t for t in (0.36, 0.38, 0.24)]

    bands = [(asphalt, 0.0, 5.7), (kerb, 5.7, 5.95), (pave, 5.95, 9.0), (verge, 9.0, 1e6)]
    for fn, lo, hi in bands:
        for side in ((1,) if lo == 0.0 else (-1, 1)):
            dlo, dhi = (-hi, hi) if lo == 0.0 else ((lo, hi) if side > 0 else (-hi, -lo))
            rows = np.flatnonzero((d[:, 0] + 0.5 * m > dlo) & (d[:, 0] - 0.5 * m < dhi))
            if len(rows) == 0:
                continue
            r0, r1 = rows[0], rows[-1] + 1
            dd, ad = d[r0:r1], np.abs(d[r0:r1])
            wgt = _interval(ad, lo, hi, m) if lo > 0 else _interval(ad, -1.0, hi, m)
            for c, v in enumerate(fn(dd, ad)):
                out[r0:r1, :, c] += v * wgt
    del ad_all
    return out


def _bake_generic_ground(seed: int, x, y, period: float) -> np.ndarray:
    """Tileable grass / dirt for ground away from the road (world x, z in metres)."""
    shape = np.broadcast_shapes(x.shape, y.shape)
    g = _fbm(seed, x, y, (6.4, 1.6, 0.8, 0.4, 0.1), (0.12, 0.1, 0.08, 0.06, 0.05), period=(period, period))
    dirt = np.clip(_fbm(seed + 1, x, y, (12.8, 3.2), (1.0, 0.5), period=(period, period)), -1, 1)
    col = _rgb((0.34, 0.38, 0.22), shape) + (dirt * 0.5 + 0.5)[..., None] * np.float32([0.08, 0.02, 0.0])
    return col * (1 + g)[..., None]


def _bake_clouds(seed: int, x, y, period: float) -> np.ndarray:
    """Tileable cloud layer: RGB cloud colour, alpha cloud density."""
    f = _fbm(seed, x, y, (1024.0, 512.0, 256.0, 128.0), (0.6, 0.3, 0.2, 0.1), period=(period, period))
    a = np.clip((f - 0.05) * 1.6, 0, 0.85)
    shade = 0.9 + 0.08 * _fbm(seed + 1, x, y, (256.0, 128.0), (1.0, 0.5), period=(period, period))
    rgb = np.stack([shade * 0.97, shade * 0.97, shade], -1)
    return np.concatenate([rgb, a[..., None]], -1)


def _bake_simple(seed: int, x, y, base, cells, amps) -> np.ndarray:
    shape = np.broadcast_shapes(x.shape, y.shape)
    return _rgb(base, shape) * (1 + _fbm(seed, x, y, cells, amps))[..., None]


# ==========================================================================================
# Texture atlas with a packed mip pyramid
# ==========================================================================================
@dataclass
class _Region:
    nx: int                     # texels of content (without gutter)
    ny: int
    m: float                    # metres per texel
    bake: Callable              # bake(x_m [1, W], y_m [H, 1], m) -> [H, W, 3 or 4] float
    ax: int = 0                 # atlas position (top-left of the gutter)
    ay: int = 0

    @property
    def w(self) -> int:
        return -(-(self.nx + 2 * _GUTTER) // _GUTTER) * _GUTTER

    @property
    def h(self) -> int:
        return -(-(self.ny + 2 * _GUTTER) // _GUTTER) * _GUTTER

    @property
    def u0(self) -> float:
        """Level-0 atlas x of the content's left edge (texel i's centre is at i + 0.5)."""
        return float(self.ax + _GUTTER)

    @property
    def v0(self) -> float:
        return float(self.ay + _GUTTER)


class _Atlas:
    """All textures of a drive in one uint8 RGBA image plus its mip levels, packed side by side
    (level 0 left, levels 1.. stacked on the right) so that one ``cv2.remap`` per trilinear
    tap serves every sample of a view. Regions are aligned to and padded by 2^levels texels
    baked from the texture's own extension, so no level bleeds across regions."""

    def __init__(self):
        self.regions: list[_Region] = []

    def add(self, width_m: float, height_m: float, m: float, bake: Callable) -> _Region:
        # (the epsilon keeps exact multiples of the texel from gaining a texel to rounding)
        r = _Region(max(1, int(math.ceil(width_m / m - 1e-6))), max(1, int(math.ceil(height_m / m - 1e-6))), m, bake)
        self.regions.append(r)
        return r

    def texels(self) -> int:
        return sum(r.w * r.h for r in self.regions)

    def build(self) -> None:
        # Shelf packing, tallest first (order of baking stays the order of creation, which
        # keeps the random streams, hence the bytes, independent of the packing).
        order = sorted(range(len(self.regions)), key=lambda i: (-self.regions[i].h, i))
        x = y = shelf = 0
        for i in order:
            r = self.regions[i]
            if r.w > _ATLAS_WIDTH:
                raise ValueError("atlas region wider than the atlas")
            if x + r.w > _ATLAS_WIDTH:
                x, y, shelf = 0, y + shelf, 0
            r.ax, r.ay = x, y
            x += r.w
            shelf = max(shelf, r.h)
        h0 = y + shelf
        h0 = -(-h0 // _GUTTER) * _GUTTER
        w0 = _ATLAS_WIDTH
        lvl0 = np.zeros((h0, w0, 4), np.uint8)
        for r in self.regions:
            xs = ((np.arange(r.w) - _GUTTER + 0.5) * r.m).astype(np.float32)[None, :]
            ys = ((np.arange(r.h) - _GUTTER + 0.5) * r.m).astype(np.float32)[:, None]
            tex = np.ascontiguousarray(r.bake(xs, ys, r.m), np.float32)
            dst = lvl0[r.ay:r.ay + r.h, r.ax:r.ax + r.w]
            # One saturating, rounding pass to uint8 (textures are >= 0; alpha 255 if absent).
            dst[..., :tex.shape[-1]] = cv2.convertScaleAbs(tex, alpha=255.0).reshape(tex.shape)
            if tex.shape[-1] == 3:
                dst[..., 3] = 255
            r.bake = None                   # frees what the closure holds (e.g. the whole road strip)
        packed = np.zeros((h0, w0 + w0 // 2, 4), np.uint8)
        packed[:, :w0] = lvl0
        cur, yy = lvl0, 0
        for _ in range(_MIP_LEVELS):
            cur = cv2.resize(cur, (cur.shape[1] // 2, cur.shape[0] // 2), interpolation=cv2.INTER_AREA)
            packed[yy:yy + cur.shape[0], w0:w0 + cur.shape[1]] = cur
            yy += cur.shape[0]
        self.packed = packed

    def sample(self, u: np.ndarray, v: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """Trilinear lookup ``[N, 4]`` uint8 (0-255) at level-0 texel coordinates ``u``,
        ``v`` (texel i's centre at i + 0.5) and mip level ``lam`` (log2 of the footprint in
        level-0 texels). Level l >= 1 sits at x = W0, y = H0 (1 - 2^(1-l)) of the packed
        image, so its coordinates are analytic (no table gathers)."""
        n = len(u)
        if n == 0:
            return np.zeros((0, 4), np.uint8)
        cols = min(n, 1024)
        rows = -(-n // cols)
        f32 = np.float32
        lam = np.clip(lam, f32(0.0), f32(_MIP_LEVELS))
        l0 = np.minimum(lam.astype(np.int32), _MIP_LEVELS - 1)
        h0, w0 = f32(self.packed.shape[0]), f32(self.packed.shape[1] * 2 // 3)
        sc = np.ldexp(f32(1.0), -l0).astype(f32)                  # 2^-l0
        pos = (l0 > 0).astype(f32)
        maps = np.zeros((5, rows * cols), f32)                     # x0, y0, x1, y1, frac
        np.multiply(u, sc, out=maps[0, :n])
        maps[0, :n] += pos * w0 - f32(0.5)
        np.multiply(v, sc, out=maps[1, :n])
        maps[1, :n] += pos * h0 * (1 - 2 * sc) - f32(0.5)
        np.multiply(u, f32(0.5) * sc, out=maps[2, :n])
        maps[2, :n] += w0 - f32(0.5)
        np.multiply(v, f32(0.5) * sc, out=maps[3, :n])
        maps[3, :n] += h0 * (1 - sc) - f32(0.5)
        np.subtract(lam, l0, out=maps[4, :n])
        maps = maps.reshape(5, rows, cols)
        t0 = cv2.remap(self.packed, maps[0], maps[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        t1 = cv2.remap(self.packed, maps[2], maps[3], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        mixed = cv2.blendLinear(t0, t1, np.ascontiguousarray(1.0 - maps[4]), np.ascontiguousarray(maps[4]))
        return mixed.reshape(-1, 4)[:n]


# ==========================================================================================
# Scene
# ==========================================================================================
class _FaceList:
    """Planar rectangles ``p0 + s a + q b``, ``0 <= s <= la``, ``0 <= q <= lb``, outward normal
    ``n`` (world, metres), each with a texture mapping and a constant colour factor."""

    def __init__(self):
        self.rows: list[tuple] = []

    def add(self, p0, a, b, n, la, lb, region: _Region, s_off, q_off, mult, refl, s_scale=1.0,
            q_scale=1.0):
        self.rows.append((np.asarray(p0, float), np.asarray(a, float), np.asarray(b, float),
                          np.asarray(n, float), float(la), float(lb), region, float(s_off), float(q_off),
                          np.asarray(mult, float), float(refl), float(s_scale), float(q_scale)))


_DOWN = np.array([0.0, 1.0, 0.0])


def _box_faces(faces: _FaceList, centre_xz, along_xz, half_along: float, half_across: float,
               y_top: float, y_bottom: float, tex: Callable[[str, float, float], tuple],
               sun: np.ndarray, colour, refl: float, skip: tuple[str, ...] = ()):
    """Add the faces of an upright box (ground-aligned, yawed along ``along_xz``).

    ``tex(kind, la, lb) -> (region, s_off, q_off)`` gives each face's texture, ``kind`` one of
    'front' (facing -across), 'back', 'left', 'right', 'top', 'bottom'. Vertical faces are
    parametrised with s to the right as seen from outside and q downward from the top edge.
    """
    u = np.array([along_xz[0], 0.0, along_xz[1]])
    v = np.array([along_xz[1], 0.0, -along_xz[0]])      # u rotated -90 deg about y: to the "right"
    c = np.array([centre_xz[0], 0.0, centre_xz[1]])
    hgt = y_bottom - y_top
    sides = {"front": (-v, half_across, 2 * half_along), "back": (v, half_across, 2 * half_along),
             "left": (-u, half_along, 2 * half_across), "right": (u, half_along, 2 * half_across)}
    for kind, (n, dist, width) in sides.items():
        if kind in skip:
            continue
        a = np.cross(n, _DOWN)                              # right, seen from outside
        p0 = c + n * dist - a * (0.5 * width) + np.array([0.0, y_top, 0.0])
        region, so, qo, *sc = tex(kind, width, hgt)
        shade = 0.62 + 0.38 * max(0.0, float(-n @ sun))
        faces.add(p0, a, _DOWN, n, width, hgt, region, so, qo, np.asarray(colour) * shade, refl, *sc)
    for kind, y, n in (("top", y_top, -_DOWN), ("bottom", y_bottom, _DOWN)):
        if kind in skip:
            continue
        p0 = c - u * half_along - v * half_across + np.array([0.0, y, 0.0])
        region, so, qo, *sc = tex(kind, 2 * half_along, 2 * half_across)
        shade = (0.62 + 0.38 * max(0.0, float(-n @ sun))) if kind == "top" else 0.5
        faces.add(p0, u, v, n, 2 * half_along, 2 * half_across, region, so, qo,
                  np.asarray(colour) * shade, refl, *sc)


@dataclass
class Scene:
    """Everything the renderer needs for one drive (world coordinates, metres)."""
    p0: np.ndarray          # [F, 3] face corner
    a: np.ndarray           # [F, 3] unit s axis
    b: np.ndarray           # [F, 3] unit q axis
    n: np.ndarray           # [F, 3] outward unit normal
    la: np.ndarray          # [F] extent along a
    lb: np.ndarray          # [F] extent along b
    tex_u0: np.ndarray      # [F] atlas u of s = 0
    tex_v0: np.ndarray
    tex_su: np.ndarray      # [F] texels per metre along s
    tex_sv: np.ndarray
    mult: np.ndarray        # [F, 3] constant colour factor (shading x tint)
    refl: np.ndarray        # [F] lidar reflectance
    atlas: _Atlas
    layout: np.ndarray      # [Hl, Wl, 2] float32 (s, d) road coordinates on a 0.5 m grid
    layout_origin: tuple[float, float]
    strip: dict             # ground strip chunks
    generic: dict           # off-road ground tile
    sky: dict               # cloud tile + colours
    ground_mult: np.ndarray
    n_objects: dict

    def __post_init__(self):
        centre = self.p0 + 0.5 * (self.la[:, None] * self.a + self.lb[:, None] * self.b)
        self.centre_xz = centre[:, [0, 2]]
        self.radius = float(0.5 * np.hypot(self.la, self.lb).max()) if len(self.la) else 0.0


def _layout_map(road: np.ndarray, cell: float, radius: float):
    """Road coordinates (s arc length, d signed lateral offset, metres) of every cell of a grid
    around the centreline (nearest centreline sample, refined along its tangent); cells
    farther than ``radius`` get d = _FAR."""
    tang = np.gradient(road, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    right = np.stack([tang[:, 1], -tang[:, 0]], 1)
    arc = np.arange(len(road)) * cell
    lo = road.min(0) - radius - 2 * cell
    hi = road.max(0) + radius + 2 * cell
    nx, nz = int((hi[0] - lo[0]) / cell) + 1, int((hi[1] - lo[1]) / cell) + 1
    out = np.empty((nz, nx, 2), np.float32)
    out[..., 0] = 0.0
    out[..., 1] = _FAR
    blk = 32
    road32 = road.astype(np.float32)
    for bz in range(0, nz, blk):
        for bx in range(0, nx, blk):
            cz = lo[1] + (bz + blk / 2) * cell
            cxx = lo[0] + (bx + blk / 2) * cell
            reach = radius + blk * cell * 0.75
            near = np.flatnonzero(np.abs(road[:, 0] - cxx) + np.abs(road[:, 1] - cz) < reach * 1.42)
            if len(near) == 0:
                continue
            gz = lo[1] + (np.arange(bz, min(bz + blk, nz)) + 0.5) * cell
            gx = lo[0] + (np.arange(bx, min(bx + blk, nx)) + 0.5) * cell
            px, pz = np.meshgrid(gx.astype(np.float32), gz.astype(np.float32))
            pts = np.stack([px.ravel(), pz.ravel()], 1)
            cand = road32[near]
            # |p - c|^2 up to the per-point constant |p|^2, as one matrix product.
            d2 = (cand * cand).sum(1)[None, :] - 2.0 * (pts @ cand.T)
            k = near[np.argmin(d2, axis=1)]
            rel = pts - road[k]
            s = arc[k] + (rel * tang[k]).sum(1)
            d = (rel * right[k]).sum(1)
            far = np.hypot(rel[:, 0], rel[:, 1]) > radius
            d[far] = _FAR
            out[bz:bz + len(gz), bx:bx + len(gx), 0] = s.reshape(px.shape)
            out[bz:bz + len(gz), bx:bx + len(gx), 1] = d.reshape(px.shape)
    return out, (float(lo[0]), float(lo[1]))


def _lookup_layout(layout: np.ndarray, origin, x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Bilinear (s, d) at world (x, z) ``[N, 2]``; outside the grid d = _FAR."""
    mx = ((x - origin[0]) / _LAYOUT_CELL_M - 0.5).astype(np.float32)
    mz = ((z - origin[1]) / _LAYOUT_CELL_M - 0.5).astype(np.float32)
    n = len(mx)
    if n == 0:
        return np.zeros((0, 2), np.float32)
    cols = min(n, 1024)
    pad = (-n) % cols
    mx = np.concatenate([mx, np.full(pad, -10, np.float32)]).reshape(-1, cols)
    mz = np.concatenate([mz, np.full(pad, -10, np.float32)]).reshape(-1, cols)
    out = cv2.remap(layout, mx, mz, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                    borderValue=(0.0, _FAR, 0, 0))
    return out.reshape(-1, 2)[:n]


def build_scene(traj: Trajectory, cfg: SyntheticConfig, rng: np.random.Generator) -> Scene:
    """Street scene along the drive's road: facades at varying setbacks on both sides (with
    gaps and a taller back row), parked cars, poles with lamps and signs, trees, the road
    surface in road coordinates, off-road ground and a cloud layer. Objects whose footprint
    would come closer to the centreline than their class allows (e.g. inside tight turns) are
    dropped, so the vehicle never drives into anything."""
    road = traj.road
    layout, origin = _layout_map(road, _LAYOUT_CELL_M, _LAYOUT_RADIUS_M)
    tang = np.gradient(road, axis=0)
    tang /= np.linalg.norm(tang, axis=1, keepdims=True)
    right = np.stack([tang[:, 1], -tang[:, 0]], 1)
    arc_len = (len(road) - 1) * _LAYOUT_CELL_M
    f_ss = max(cfg.fx, cfg.fy) * cfg.supersample
    # Texel size: about 3 samples per texel at the face's nearest viewing distance (bilinear
    # magnification is smooth), never finer than 3 cm nor coarser than 25 cm.
    texel = lambda dist: float(np.clip(3.0 * max(dist, 1.0) / f_ss, 0.03, 0.25))  # noqa: E731

    sun_el, sun_az = rng.uniform(0.5, 1.0), rng.uniform(0, 2 * np.pi)
    sun = -np.array([math.cos(sun_el) * math.sin(sun_az), -math.sin(sun_el), math.cos(sun_el) * math.cos(sun_az)])
    sun = sun / np.linalg.norm(sun)          # direction the light travels (downward)

    atlas = _Atlas()
    faces = _FaceList()

    def frame_at(s):
        i = int(np.clip(round(s / _LAYOUT_CELL_M), 0, len(road) - 1))
        return road[i], tang[i], right[i]

    def clearance(centre, along, ha, hc):
        """Min |d| of the footprint outline (sampled every 0.5 m)."""
        across = np.array([along[1], -along[0]])
        ts = np.linspace(-1, 1, max(3, int(2 * ha / 0.5) + 1))
        tc = np.linspace(-1, 1, max(3, int(2 * hc / 0.5) + 1))
        pts = np.concatenate([
            centre + np.outer(ts * ha, along) + hc * across, centre + np.outer(ts * ha, along) - hc * across,
            centre + np.outer(tc * hc, across) + ha * along, centre + np.outer(tc * hc, across) - ha * along])
        sd = _lookup_layout(layout, origin, pts[:, 0], pts[:, 1])
        return float(np.abs(sd[:, 1]).min())

    counts = dict(buildings=0, cars=0, poles=0, trees=0, rejected=0)

    # -- buildings -------------------------------------------------------------------------
    def building(s0, width, side, setback, depth, height):
        centre_s = s0 + width / 2
        c, t, r = frame_at(centre_s)
        centre = c + side * (setback + depth / 2) * r
        if clearance(centre, t, width / 2, depth / 2) < 8.6:
            counts["rejected"] += 1
            return
        p = _facade_params(rng, height)
        seed = int(rng.integers(2 ** 31))
        m_front = texel(setback - LANE_OFFSET_M if side > 0 else setback + LANE_OFFSET_M)
        m_side = texel(setback)
        m_back = float(np.clip(4 * m_front, 0.1, 0.25))

        def tex(kind, la, lb, p=p, seed=seed):
            facing_road = (kind == "front" and side > 0) or (kind == "back" and side < 0)
            m = m_front if facing_road else (m_side if kind in ("left", "right") else m_back)
            windows = facing_road or (kind in ("left", "right") and p["shops"])
            fseed = seed + ("front", "back", "left", "right").index(kind)

            def bake(xs, ys, mm, la=la, p=p, windows=windows, fseed=fseed):
                return _bake_facade(fseed, p, xs, ys, mm, la, windows)
            return (atlas.add(la, lb, m, bake), 0.0, 0.0)

        colour = np.ones(3)
        _box_faces(faces, centre, t, width / 2, depth / 2, -height, 0.0, tex, sun, colour, 0.35,
                   skip=("top", "bottom"))
        counts["buildings"] += 1

    for side in (-1, 1):
        s = -rng.uniform(0, 10)
        while s < arc_len:
            width = rng.uniform(7, 22)
            if rng.random() < 0.22:
                s += rng.uniform(4, 14)          # a gap: shows the back row, sky, ground
                continue
            building(s, width, side, 9.0 + rng.uniform(0, 5.0), rng.uniform(8, 14), rng.uniform(5, 20))
            s += width + rng.uniform(0, 1.5)
        s = -rng.uniform(0, 20)
        while s < arc_len:                       # the taller back row, seen through the gaps
            width = rng.uniform(12, 30)
            building(s, width, side, rng.uniform(26, 38), rng.uniform(10, 18), rng.uniform(10, 30))
            s += width + rng.uniform(2, 10)

    # -- parked cars (shared textures: 6 variants) -----------------------------------------
    car_palette = [(0.75, 0.1, 0.1), (0.15, 0.25, 0.6), (0.85, 0.85, 0.85), (0.2, 0.2, 0.22),
                   (0.55, 0.56, 0.58), (0.2, 0.45, 0.25)]
    variants = []
    m_car = texel(3.0)
    for vi in range(6):
        length, width = rng.uniform(3.8, 4.6), rng.uniform(1.7, 1.85)
        body_h, cab_h = rng.uniform(0.85, 1.0), rng.uniform(0.45, 0.55)
        cab_len = length * rng.uniform(0.5, 0.6)
        colour = np.array(car_palette[vi]) * rng.uniform(0.9, 1.05)
        vseed = int(rng.integers(2 ** 31))

        def body_bake(xs, ys, mm, colour=colour, vseed=vseed, length=length, body_h=body_h):
            col = _rgb(colour, np.broadcast_shapes(xs.shape, ys.shape)) * \
                (1 + _fbm(vseed, xs, ys, (0.8, 0.3, 0.1), (0.05, 0.04, 0.03)))[..., None]
            # Side view: two wheels (discs) and a dark sill; harmless on the other faces too.
            for wx in (0.8, length - 0.8):
                dist = np.hypot(xs - wx, ys - body_h + 0.05)
                col = _mix(col, (0.06, 0.06, 0.06), np.clip((0.34 - dist) / mm + 0.5, 0, 1))
                col = _mix(col, (0.5, 0.5, 0.52), np.clip((0.16 - dist) / mm + 0.5, 0, 1))
            col = _mix(col, (0.1, 0.1, 0.1), _interval(ys, body_h - 0.22, 10, mm) * 0.7)
            col = _mix(col, (0.9, 0.9, 0.8), _interval(ys, 0.12, 0.22, mm) * 0.25)
            return col

        def cab_bake(xs, ys, mm, colour=colour, vseed=vseed):
            shape = np.broadcast_shapes(xs.shape, ys.shape)
            col = _rgb(colour, shape) * (1 + _fbm(vseed + 1, xs, ys, (0.5, 0.15), (0.04, 0.03)))[..., None]
            glass = _rgb((0.12, 0.14, 0.18), shape) * (1 + _fbm(vseed + 2, xs, ys, (0.6, 0.2), (0.25, 0.15)))[..., None]
            win = _interval(ys, 0.06, 0.42, mm) * np.clip(_pulses(xs, 1.1, 0.08, 0.95, mm), 0, 1)
            return col + (glass - col) * win[..., None]
        body = atlas.add(length + 0.2, max(length, body_h) + 0.2, m_car, body_bake)
        cab = atlas.add(max(cab_len, width) + 0.2, max(cab_len, cab_h, width) + 0.2, m_car, cab_bake)
        variants.append((length, width, body_h, cab_h, cab_len, body, cab))

    for side in (-1, 1):
        s = rng.uniform(0, 6)
        while s < arc_len:
            if rng.random() < 0.45:
                length, width, body_h, cab_h, cab_len, body, cab = variants[int(rng.integers(6))]
                c, t, r = frame_at(s)
                d = side * rng.uniform(4.45, 4.75)
                yaw = rng.normal(0, 0.04)                  # not parked perfectly straight
                cy_, sy_ = math.cos(yaw), math.sin(yaw)
                t2 = np.array([t[0] * cy_ - t[1] * sy_, t[0] * sy_ + t[1] * cy_])
                centre = c + d * r
                if clearance(centre, t2, length / 2, width / 2) < 3.6:
                    counts["rejected"] += 1
                else:
                    tint = rng.uniform(0.85, 1.1)
                    texf = lambda kind, la, lb, reg=body: (reg, 0.1, 0.1)  # noqa: E731
                    _box_faces(faces, centre, t2, length / 2, width / 2, -body_h, 0.0, texf, sun,
                               np.ones(3) * tint, 0.6, skip=("bottom",))
                    off = rng.uniform(-0.1, 0.3)
                    ccen = centre + t2 * (off - 0.05 * length)
                    texc = lambda kind, la, lb, reg=cab: (reg, 0.1, 0.1)  # noqa: E731
                    _box_faces(faces, ccen, t2, cab_len / 2, width / 2 * 0.92, -body_h - cab_h, -body_h,
                               texc, sun, np.ones(3) * tint, 0.5, skip=("bottom",))
                    counts["cars"] += 1
            s += rng.uniform(5.5, 8.0)

    # -- poles, lamps, signs, trees (shared textures) --------------------------------------
    m_pole = texel(4.5)
    pole_reg = atlas.add(2.0, 9.0, m_pole, lambda xs, ys, mm, r=int(rng.integers(2 ** 31)): _bake_simple(
        r, xs, ys, (0.45, 0.46, 0.47), (1.0, 0.3, 0.1), (0.08, 0.06, 0.05))
        * (1 + 0.15 * _pulses(ys, 1.7, 0.0, 0.1, mm))[..., None])
    sign_regs = []
    for col, col2 in (((0.1, 0.25, 0.7), (0.9, 0.9, 0.9)), ((0.8, 0.1, 0.1), (0.92, 0.92, 0.9)),
                      ((0.9, 0.75, 0.1), (0.15, 0.15, 0.15))):
        def sign_bake(xs, ys, mm, col=col, col2=col2):
            shape = np.broadcast_shapes(xs.shape, ys.shape)
            base = _rgb(col, shape)
            ring = np.clip((0.26 - np.hypot(xs - 0.35, ys - 0.35)) / mm + 0.5, 0, 1) \
                - np.clip((0.17 - np.hypot(xs - 0.35, ys - 0.35)) / mm + 0.5, 0, 1)
            bar = _interval(ys, 0.31, 0.39, mm) * _interval(xs, 0.18, 0.52, mm)
            return _mix(base, col2, np.clip(ring + bar, 0, 1))
        sign_regs.append(atlas.add(0.7, 0.7, texel(5.0), sign_bake))
    bark = atlas.add(1.5, 3.0, texel(6.0), lambda xs, ys, mm, r=int(rng.integers(2 ** 31)): _bake_simple(
        r, xs, ys, (0.33, 0.25, 0.18), (0.6, 0.2, 0.07), (0.1, 0.1, 0.08)))
    leaves = []
    for li in range(3):
        def leaf_bake(xs, ys, mm, r=int(rng.integers(2 ** 31)), li=li):
            shape = np.broadcast_shapes(xs.shape, ys.shape)
            g = _fbm(r, xs, ys, (1.2, 0.5, 0.22, 0.1), (0.18, 0.16, 0.14, 0.1))
            base = _rgb(((0.20, 0.36, 0.15), (0.26, 0.40, 0.12), (0.18, 0.30, 0.17))[li], shape)
            return base * (1 + g)[..., None]
        leaves.append(atlas.add(4.2, 4.2, texel(6.0), leaf_bake))

    for side in (-1, 1):
        s = rng.uniform(0, 20)
        while s < arc_len:
            c, t, r = frame_at(s)
            d = side * 6.3
            centre = c + d * r
            if clearance(centre, t, 1.0, 1.0) >= 5.2:
                h = rng.uniform(5.5, 8.0)
                texp = lambda kind, la, lb, h=h: (pole_reg, 0.0, 9.0 - lb if lb < 9 else 0.0)  # noqa: E731
                _box_faces(faces, centre, t, 0.09, 0.09, -h, 0.0, texp, sun, np.ones(3), 0.5, skip=("bottom",))
                # Lamp arm over the kerb side of the road and a lamp head.
                arm_c = centre - side * 0.8 * r
                _box_faces(faces, arm_c, t, 0.06, 0.8, -h, -h + 0.12, texp, sun, np.ones(3), 0.5)
                head_c = centre - side * 1.5 * r
                _box_faces(faces, head_c, t, 0.25, 0.18, -h + 0.05, -h + 0.35, texp, sun,
                           np.ones(3) * 0.8, 0.5)
                if rng.random() < 0.4:
                    sc = centre - side * 0.1 * r
                    reg = sign_regs[int(rng.integers(3))]
                    texs = lambda kind, la, lb, reg=reg: (reg, 0.0, 0.0)  # noqa: E731
                    # The plate faces the traffic (normals along the road).
                    _box_faces(faces, sc, t, 0.03, 0.35, -2.9, -2.2, texs, sun, np.ones(3), 0.9)
                counts["poles"] += 1
            else:
                counts["rejected"] += 1
            s += rng.uniform(18, 32)
        s = rng.uniform(5, 15)
        while s < arc_len:
            if rng.random() < 0.5:
                c, t, r = frame_at(s)
                centre = c + side * rng.uniform(7.2, 8.0) * r
                crown = rng.uniform(1.2, 2.0)
                if clearance(centre, t, crown, crown) >= 5.0:
                    trunk_h = rng.uniform(2.3, 3.0)
                    top = trunk_h + rng.uniform(2.5, 4.0)
                    texb = lambda kind, la, lb: (bark, 0.0, 0.0)  # noqa: E731
                    _box_faces(faces, centre, t, 0.15, 0.15, -trunk_h, 0.0, texb, sun, np.ones(3), 0.3,
                               skip=("bottom", "top"))
                    reg = leaves[int(rng.integers(3))]
                    texl = lambda kind, la, lb, reg=reg: (reg, 0.0, 0.0)  # noqa: E731
                    _box_faces(faces, centre, t, crown, crown, -top, -trunk_h, texl, sun, np.ones(3), 0.25)
                    counts["trees"] += 1
                else:
                    counts["rejected"] += 1
            s += rng.uniform(9, 16)

    # -- texel budget ----------------------------------------------------------------------
    # Long drives or large images would make the atlas huge (and cv2.remap addresses at most
    # 32767 rows): coarsen every texture uniformly to stay within _ATLAS_BUDGET texels.
    m_g = float(np.clip(4.0 * 5.0 / f_ss, 0.04, 0.12))
    strip_rows = 2 * _STRIP_HALF_WIDTH_M / m_g + 2 * _GUTTER
    need = atlas.texels() + (arc_len / m_g + 2 * _GUTTER) * strip_rows + 2e6
    if need > _ATLAS_BUDGET:
        f = math.sqrt(need / _ATLAS_BUDGET) * 1.05
        for r in atlas.regions:
            w_m, h_m = r.nx * r.m, r.ny * r.m
            r.m *= f
            r.nx, r.ny = max(1, int(math.ceil(w_m / r.m - 1e-6))), max(1, int(math.ceil(h_m / r.m - 1e-6)))
        m_g *= f

    # -- ground: road strip in (s, d), baked once and cut into atlas-wide chunks ----------
    strip_seed = int(rng.integers(2 ** 31))
    chunk_texels = _ATLAS_WIDTH - 2 * _GUTTER
    chunk_m = chunk_texels * m_g
    s_lo = 0.0
    n_chunks = max(1, int(math.ceil(arc_len / chunk_m)))
    chunk_regs = []
    strip_cache: dict = {}

    def strip_bake(xs, ys, mm, k):
        # One continuous bake of the whole strip, so chunk gutters hold exactly the content
        # of the neighbouring chunk (no seams at any mip level).
        if "full" not in strip_cache:
            width = (n_chunks - 1) * chunk_texels + _ATLAS_WIDTH
            sv = ((np.arange(width) - _GUTTER + 0.5) * mm + s_lo)[None, :]
            strip_cache["full"] = _bake_ground_strip(strip_seed, sv, ys - _STRIP_HALF_WIDTH_M, mm)
        return strip_cache["full"][:, k * chunk_texels:k * chunk_texels + xs.shape[1]]

    for k in range(n_chunks):
        length = min(chunk_m, arc_len - k * chunk_m + 1.0)
        chunk_regs.append(atlas.add(length, 2 * _STRIP_HALF_WIDTH_M, m_g,
                                    lambda xs, ys, mm, k=k: strip_bake(xs, ys, mm, k)))
    gen_period = 25.6
    gen_m = 0.05 if f_ss < 1200 else 0.025
    gseed = int(rng.integers(2 ** 31))
    generic = atlas.add(gen_period, gen_period, gen_m,
                        lambda xs, ys, mm: _bake_generic_ground(gseed, xs, ys, gen_period))
    cloud_period, cloud_m = 8192.0, 32.0
    cseed = int(rng.integers(2 ** 31))
    clouds = atlas.add(cloud_period, cloud_period, cloud_m,
                       lambda xs, ys, mm: _bake_clouds(cseed, xs, ys, cloud_period))
    atlas.build()

    rows = faces.rows
    p0 = np.array([r[0] for r in rows])
    la = np.array([r[4] for r in rows])
    lb = np.array([r[5] for r in rows])
    regs = [r[6] for r in rows]
    su = np.array([r[11] / g.m for r, g in zip(rows, regs)])
    sv = np.array([r[12] / g.m for r, g in zip(rows, regs)])
    u0 = np.array([g.u0 + r[7] / g.m for r, g in zip(rows, regs)])
    v0 = np.array([g.v0 + r[8] / g.m for r, g in zip(rows, regs)])
    ground_shade = 0.62 + 0.38 * max(0.0, float(sun @ _DOWN))
    return Scene(
        p0=p0, a=np.array([r[1] for r in rows]), b=np.array([r[2] for r in rows]),
        n=np.array([r[3] for r in rows]), la=la, lb=lb, tex_u0=u0, tex_v0=v0, tex_su=su, tex_sv=sv,
        mult=np.array([r[9] for r in rows], np.float32), refl=np.array([r[10] for r in rows], np.float32),
        atlas=atlas, layout=layout, layout_origin=origin,
        strip=dict(chunk_m=chunk_m, m=m_g, s_lo=s_lo, n=n_chunks,
                   u0=np.array([r.u0 for r in chunk_regs], np.float32),
                   v0=np.array([r.v0 for r in chunk_regs], np.float32)),
        generic=dict(m=gen_m, period=gen_period, u0=generic.u0, v0=generic.v0, n=generic.nx),
        sky=dict(m=cloud_m, period=cloud_period, u0=clouds.u0, v0=clouds.v0, n=clouds.nx, height=1500.0,
                 zenith=np.float32([0.30, 0.47, 0.80]), horizon=np.float32([0.74, 0.80, 0.88])),
        ground_mult=np.float32([ground_shade] * 3), n_objects=counts,
    )


# ==========================================================================================
# Ray grids and the caster
# ==========================================================================================
class _PinholeGrid:
    """Sample rays of a pinhole camera, ``r = ((u - cx)/fx, (v - cy)/fy, 1)`` (so the ray
    parameter of a hit is its z depth), on a grid ``ss`` times denser than the pixels that
    contains every pixel centre."""

    def __init__(self, K: np.ndarray, width: int, height: int, ss: int):
        self.ss, self.W, self.H = ss, width, height
        fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
        if ss == 2:
            u = (np.arange(2 * width + 1) - 1) / 2.0
            v = (np.arange(2 * height + 1) - 1) / 2.0
        else:
            u = (np.arange(width * ss) + 0.5) / ss - 0.5
            v = (np.arange(height * ss) + 0.5) / ss - 0.5
        self.u, self.v = u, v
        self.X = ((u - cx) / fx).astype(np.float32)
        self.Y = ((v - cy) / fy).astype(np.float32)
        self.shape = (len(v), len(u))
        self.fx, self.fy, self.cx, self.cy = fx, fy, cx, cy
        self.Xf = np.broadcast_to(self.X[None, :], self.shape).ravel()
        self.Yf = np.broadcast_to(self.Y[:, None], self.shape).ravel()
        self.lr15 = (0.75 * np.log2(1.0 + self.Xf ** 2 + self.Yf ** 2)).astype(np.float32)
        self.f_ss = float(max(fx, fy) * ss)
        # Flat sample index of every pixel centre, in pixel order.
        k = 1 if ss > 1 else 0
        rr, cc = np.mgrid[0:height, 0:width]
        self.centre_idx = ((k + ss * rr) * self.shape[1] + (k + ss * cc)).ravel()

    def linear(self, c, r0, r1, c0, c1) -> np.ndarray:
        """``c . r`` over the sample block ``[r0:r1, c0:c1]``; ``c`` is ``[3]`` or ``[k, 3]``
        (then ``[k, h, w]``): separable, one broadcast add per element."""
        c = np.asarray(c, np.float32)
        if c.ndim == 1:
            return (c[1] * self.Y[r0:r1] + c[2])[:, None] + (c[0] * self.X[c0:c1])[None, :]
        return (c[:, 1, None] * self.Y[None, r0:r1] + c[:, 2, None])[:, :, None] \
            + (c[:, 0, None] * self.X[None, c0:c1])[:, None, :]

    def rays(self, r: np.ndarray, c: np.ndarray):
        """Ray components at sample (row, col) index arrays."""
        return np.take(self.X, c), np.take(self.Y, r), None

    def index_range(self, lo, hi, axis: int):
        """Sample indices whose pixel coordinate lies in [lo, hi] (with one sample margin)."""
        coords = self.u if axis == 0 else self.v
        step = coords[1] - coords[0]
        i0 = np.floor((lo - coords[0]) / step).astype(np.int64)
        i1 = np.ceil((hi - coords[0]) / step).astype(np.int64) + 2
        n = len(coords)
        return np.clip(i0, 0, n), np.clip(i1, 0, n)

    def filter(self, img: np.ndarray) -> np.ndarray:
        """Samples ``[Hs, Ws, C]`` -> pixels ``[H, W, C]``: [1,2,1]/4 tent for ss = 2, box else."""
        if self.ss == 1:
            return img
        if self.ss == 2:
            img = 0.25 * img[0:-1:2] + 0.5 * img[1::2] + 0.25 * img[2::2]
            return 0.25 * img[:, 0:-1:2] + 0.5 * img[:, 1::2] + 0.25 * img[:, 2::2]
        h, w = self.H, self.W
        return img.reshape(h, self.ss, w, self.ss, -1).mean(axis=(1, 3))

    def centres(self, a: np.ndarray) -> np.ndarray:
        """The samples at pixel centres ``[H, W]``."""
        if self.ss == 2:
            return a[1::2, 1::2]
        k = (self.ss - 1) // 2
        return a[k::self.ss, k::self.ss]


class _SphericalGrid:
    """Velodyne rays: rows = beams (descending elevation), columns = azimuth (Velodyne frame:
    x forward, y left, z up); unit directions, so the ray parameter is the range."""

    def __init__(self, hfov_deg: float, res_deg: float):
        el = np.radians(LIDAR_ELEVATIONS_DEG)
        n_az = max(1, int(round(hfov_deg / res_deg)))
        az = np.radians((np.arange(n_az) + 0.5) * res_deg - hfov_deg / 2)
        self.el, self.az = el, az
        ce = np.cos(el)[:, None]
        self.RX = (ce * np.cos(az)[None]).astype(np.float32)
        self.RY = (ce * np.sin(az)[None]).astype(np.float32)
        self.RZ = np.broadcast_to(np.sin(el)[:, None], self.RX.shape).astype(np.float32)
        self.shape = self.RX.shape
        self.R = np.stack([self.RX, self.RY, self.RZ])
        self.res = math.radians(res_deg)
        self.full = hfov_deg >= 359.999

    def linear(self, c, r0, r1, c0, c1) -> np.ndarray:
        c = np.asarray(c, np.float32)
        blk = self.R[:, r0:r1, c0:c1]
        if c.ndim == 1:
            return c[0] * blk[0] + c[1] * blk[1] + c[2] * blk[2]
        return np.tensordot(c, blk, axes=1)

    def rays(self, r: np.ndarray, c: np.ndarray):
        i = r * self.shape[1] + c
        return np.take(self.RX, i), np.take(self.RY, i), np.take(self.RZ, i)


def _view_faces(scene: Scene, R_vw: np.ndarray, o: np.ndarray, max_range: float):
    """Faces in view coordinates (front-facing, within range): dict of arrays."""
    # Range first, on precomputed centres (cheap), so long drives cost what their
    # neighbourhood costs.
    dx, dz = scene.centre_xz[:, 0] - o[0], scene.centre_xz[:, 1] - o[2]
    near = np.flatnonzero(dx * dx + dz * dz < (max_range + scene.radius) ** 2)
    rel = scene.p0[near] - o
    P0 = rel @ R_vw.T
    N = scene.n[near] @ R_vw.T
    h = np.einsum("ij,ij->i", N, P0)
    front = np.flatnonzero(h < -1e-6)
    keep = near[front]
    P0, N, h = P0[front], N[front], h[front]
    A = scene.a[keep] @ R_vw.T
    B = scene.b[keep] @ R_vw.T
    la, lb = scene.la[keep], scene.lb[keep]
    corners = np.stack([P0, P0 + la[:, None] * A, P0 + la[:, None] * A + lb[:, None] * B,
                        P0 + lb[:, None] * B], 1)
    return dict(idx=keep, P0=P0, A=A, B=B, N=N, h=h, la=la, lb=lb, corners=corners,
                sa0=np.einsum("ij,ij->i", A, P0), sb0=np.einsum("ij,ij->i", B, P0))


def _clip_near(poly: np.ndarray, near: float) -> np.ndarray:
    """Clip a convex polygon ``[k, 3]`` to z >= near (Sutherland-Hodgman, one plane)."""
    out = []
    k = len(poly)
    for i in range(k):
        p, q = poly[i], poly[(i + 1) % k]
        pin, qin = p[2] >= near, q[2] >= near
        if pin:
            out.append(p)
        if pin != qin:
            t = (near - p[2]) / (q[2] - p[2])
            out.append(p + t * (q - p))
    return np.array(out) if out else np.zeros((0, 3))


def _pinhole_bounds(vf: dict, grid: _PinholeGrid, near: float = 0.05):
    """Per-face sample-index bounds (r0, r1, c0, c1) and the max inverse depth; faces entirely
    behind the camera or off screen get empty bounds."""
    c = vf["corners"]
    z = c[..., 2]
    n = len(z)
    umin = np.full(n, np.inf)
    umax = np.full(n, -np.inf)
    vmin, vmax = umin.copy(), umax.copy()
    zmin = np.maximum(z.min(1), near)
    front = z.min(1) >= near
    if front.any():
        cf = c[front]
        u = grid.fx * cf[..., 0] / cf[..., 2] + grid.cx
        v = grid.fy * cf[..., 1] / cf[..., 2] + grid.cy
        umin[front], umax[front] = u.min(1), u.max(1)
        vmin[front], vmax[front] = v.min(1), v.max(1)
    for i in np.flatnonzero(~front & (z.max(1) > near)):
        poly = _clip_near(c[i], near)
        u = grid.fx * poly[:, 0] / poly[:, 2] + grid.cx
        v = grid.fy * poly[:, 1] / poly[:, 2] + grid.cy
        umin[i], umax[i], vmin[i], vmax[i] = u.min(), u.max(), v.min(), v.max()
    ok = np.isfinite(umin)
    c0, c1 = grid.index_range(np.where(ok, umin, 0), np.where(ok, umax, -1), 0)
    r0, r1 = grid.index_range(np.where(ok, vmin, 0), np.where(ok, vmax, -1), 1)
    empty = ~ok | (c1 <= c0) | (r1 <= r0)
    r1 = np.where(empty, r0, r1)
    return np.stack([r0, r1, c0, c1], 1), 1.0 / zmin


def _spherical_bounds(vf: dict, grid: _SphericalGrid, samples: int = 8):
    """Bounds of faces in (beam, azimuth) indices from densely sampled outlines."""
    c = vf["corners"]
    t = (np.arange(samples) / samples)[None, None, :, None]
    nxt = np.roll(c, -1, axis=1)
    pts = (c[:, :, None, :] * (1 - t) + nxt[:, :, None, :] * t).reshape(len(c), -1, 3)
    az = np.arctan2(pts[..., 1], pts[..., 0])
    el = np.arctan2(pts[..., 2], np.hypot(pts[..., 0], pts[..., 1]))
    a_lo, a_hi = az.min(1), az.max(1)
    wrap = (a_hi - a_lo > np.pi) & (pts[..., 0].min(1) < 0)
    margin = 2 * grid.res
    n_az = grid.shape[1]
    a0 = grid.az[0] - 0.5 * grid.res
    c0 = np.floor((a_lo - margin - a0) / grid.res).astype(np.int64)
    c1 = np.ceil((a_hi + margin - a0) / grid.res).astype(np.int64) + 1
    c0 = np.where(wrap, 0, np.clip(c0, 0, n_az))
    c1 = np.where(wrap, n_az, np.clip(c1, 0, n_az))
    el_desc = grid.el
    e_margin = np.radians(0.6)
    # rows are in descending elevation: row i is inside if el_lo - m <= el[i] <= el_hi + m
    r0 = np.searchsorted(-el_desc, -(el.max(1) + e_margin), side="left")
    r1 = np.searchsorted(-el_desc, -(el.min(1) - e_margin), side="right")
    empty = (c1 <= c0) | (r1 <= r0)
    r1 = np.where(empty, r0, r1)
    return np.stack([r0, r1, c0, c1], 1), 1.0 / np.maximum(np.abs(vf["h"]), 1e-3)


def _cast(grid, vf: dict, bounds: np.ndarray, wmax: np.ndarray, ground: tuple | None, want_sq: bool = True):
    """Nearest hit of every ray: returns ``w`` (1 / ray parameter, 0 = no hit), ``ids``
    (-1 sky, 0 ground, k >= 1 view face k - 1), and ``sq`` ``[2, ...]``: the hit's face
    coordinates (m, offset by the face's sa0 / sb0), or None without ``want_sq``.

    Each face: ``w = (n/h) . r`` (linear in the ray), ``s = (a . r) / w``, ``q = (b . r) / w``
    over its conservative bounds; a sample takes the face if it is nearer (larger w) and
    (s, q) lies inside the rectangle. Faces go front to back and are skipped when everything
    in their bounds is already nearer than the face can be."""
    shape = grid.shape
    w = np.zeros(shape, np.float32)
    ids = np.full(shape, -1, np.int16)
    sq = np.zeros((2,) + shape, np.float32) if want_sq else None
    if ground is not None:
        n_g, h_g = ground
        wg = grid.linear(n_g / h_g, 0, shape[0], 0, shape[1])
        w = np.maximum(wg, np.float32(0.0))
        ids = np.where(wg > 0, np.int16(0), np.int16(-1))
    coef = np.stack([vf["N"] / vf["h"][:, None], vf["A"], vf["B"]], 1).astype(np.float32)   # [F, 3, 3]
    lo = np.stack([vf["sa0"], vf["sb0"]], 1).astype(np.float32)
    hi = lo + np.stack([vf["la"], vf["lb"]], 1).astype(np.float32)
    order = np.argsort(-wmax, kind="stable")
    area = (bounds[:, 1] - bounds[:, 0]) * (bounds[:, 3] - bounds[:, 2])
    valid = area > 0
    small = valid & (area <= _SMALL_FACE_SAMPLES)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for k in order[(valid & ~small)[order]]:
            r0, r1, c0, c1 = bounds[k]
            wb = w[r0:r1, c0:c1]
            if wb.min() >= wmax[k]:
                continue                        # everything here is already nearer
            lin = grid.linear(coef[k], r0, r1, c0, c1)
            wk = lin[0]
            m = wk > wb
            if not m.any():
                continue
            st = lin[1:] / wk
            inside = (st >= lo[k, :, None, None]) & (st <= hi[k, :, None, None])
            m &= inside[0] & inside[1]
            if not m.any():
                continue
            wb[...] = np.where(m, wk, wb)
            ib = ids[r0:r1, c0:c1]
            ib[...] = np.where(m, np.int16(k + 1), ib)
            if want_sq:
                sb = sq[:, r0:r1, c0:c1]
                sb[...] = np.where(m, st, sb)
        if small.any():
            _cast_small(grid, np.flatnonzero(small), bounds, coef, lo, hi, w, ids, sq)
    return w, ids, sq


_SMALL_FACE_SAMPLES = 512


def _cast_small(grid, faces: np.ndarray, bounds, coef, lo, hi, w, ids, sq) -> None:
    """All small faces at once: one flat array of (face, sample) pairs, tested like the big
    faces, then the nearest candidate per sample wins (order-independent, like the loop).
    Replaces a Python iteration per face (most faces are small: far cars, poles, signs)."""
    b = bounds[faces]
    hh, ww = b[:, 1] - b[:, 0], b[:, 3] - b[:, 2]
    area = hh * ww
    n = int(area.sum())
    f = np.repeat(np.arange(len(faces)), area)
    j = np.arange(n) - np.repeat(np.cumsum(area) - area, area)
    wrep = np.repeat(ww, area)
    r = np.repeat(b[:, 0], area) + j // wrep
    c = np.repeat(b[:, 2], area) + j % wrep
    rx, ry, rz = grid.rays(r, c)
    cf = coef[faces][f]                                   # [n, 3, 3]
    if rz is None:                                        # pinhole: r = (X, Y, 1)
        lin = cf[:, :, 0] * rx[:, None] + cf[:, :, 1] * ry[:, None] + cf[:, :, 2]
    else:
        lin = cf[:, :, 0] * rx[:, None] + cf[:, :, 1] * ry[:, None] + cf[:, :, 2] * rz[:, None]
    flat = r * w.shape[1] + c
    wk = lin[:, 0]
    st = lin[:, 1:] / wk[:, None]
    fl, fh = lo[faces][f], hi[faces][f]
    ok = (wk > np.take(w.ravel(), flat)) & np.all((st >= fl) & (st <= fh), axis=1)
    if not ok.any():
        return
    cand = np.flatnonzero(ok)
    # Nearest per sample: sort by (sample, -w), keep the first of each sample.
    o = cand[np.lexsort((-wk[cand], flat[cand]))]
    first = np.concatenate([[True], flat[o][1:] != flat[o][:-1]])
    win = o[first]
    idx = flat[win]
    w.ravel()[idx] = wk[win]
    ids.ravel()[idx] = (faces[f[win]] + 1).astype(np.int16)
    if sq is not None:
        sq.reshape(2, -1)[:, idx] = st[win].T


def _ground_plane(R_vw: np.ndarray, o: np.ndarray):
    """The ground (world y = 0, normal up) in view coordinates: (n, h) with n . X = h."""
    n = R_vw @ np.array([0.0, -1.0, 0.0])
    h = float(n @ (R_vw @ (np.zeros(3) - o)))
    return n, h


# ==========================================================================================
# Shading
# ==========================================================================================
def _shade(scene: Scene, grid: _PinholeGrid, vf: dict, R_wv: np.ndarray, o: np.ndarray,
           w: np.ndarray, ids: np.ndarray, sq: np.ndarray, h_ground: float) -> np.ndarray:
    """Linear RGB image ``[H, W, 3]`` float32 from the traced sample grid.

    Pixels whose whole filter window (3 x 3 samples) sees one surface are shaded once, at the
    centre sample, with the texture prefiltered for the pixel footprint (mip level + log2 of
    the window in samples): for a planar face that is what averaging its samples gives, at a
    third of the cost. Pixels straddling a depth edge or a surface boundary shade every
    sample of their window and filter them (tent for ss = 2, box for ss = 3)."""
    H, W, ss = grid.H, grid.W, grid.ss
    Ws = grid.shape[1]
    n_c = H * W
    if ss == 1:
        sel, extra = grid.centre_idx, 0.0
    else:
        # Every pixel's centre sample is shaded at the pixel footprint (in pixel order, so
        # the result is the image without a scatter); edge pixels are then replaced by the
        # filtered samples of their window.
        st = ss                                   # window stride in samples (2 or 3)
        c_ids = ids[1::st, 1::st][:H, :W]
        edge = np.zeros((H, W), bool)
        for dy in range(3):
            for dx in range(3):
                if dy != 1 or dx != 1:
                    edge |= ids[dy:dy + st * H:st, dx:dx + st * W:st] != c_ids
        need = np.zeros(grid.shape, bool)
        for dy in range(3):
            for dx in range(3):
                need[dy:dy + st * H:st, dx:dx + st * W:st] |= edge
        edge_idx = np.flatnonzero(need)
        sel = np.concatenate([grid.centre_idx, edge_idx])
        extra = math.log2(ss)
    wf, idf = np.take(w.ravel(), sel), np.take(ids.ravel(), sel)
    sq0, sq1 = np.take(sq[0].ravel(), sel), np.take(sq[1].ravel(), sel)
    col = np.empty((len(sel), 3), np.float32)
    lam_extra = np.zeros(len(sel), np.float32)
    lam_extra[:n_c] = extra
    atlas = scene.atlas
    fm, gm, km = idf > 0, idf == 0, idf < 0
    with np.errstate(divide="ignore", invalid="ignore"):
        lw = 1.5 * np.log2(wf)

    # Faces: atlas coordinates from the hit's face coordinates; mip level from the sample's
    # footprint (metres per sample z |r| / f, stretched by 1/sqrt(cos) on tilted faces).
    fsel = np.flatnonzero(fm)
    fid = idf[fsel].astype(np.intp) - 1
    g = vf["idx"]
    su, sv = scene.tex_su[g], scene.tex_sv[g]
    off_u = (scene.tex_u0[g] - vf["sa0"] * su).astype(np.float32)
    off_v = (scene.tex_v0[g] - vf["sb0"] * sv).astype(np.float32)
    lam_off = np.log2(np.sqrt(su * sv) / (grid.f_ss * np.sqrt(np.abs(vf["h"])))).astype(np.float32)
    su32, sv32 = su.astype(np.float32), sv.astype(np.float32)
    ri = sel[fsel]
    uf = sq0[fsel] * np.take(su32, fid) + np.take(off_u, fid)
    vfc = sq1[fsel] * np.take(sv32, fid) + np.take(off_v, fid)
    lam_f = np.take(lam_off, fid) + grid.lr15[ri] - lw[fsel] + lam_extra[fsel]

    # Ground: world hit -> road coordinates -> strip chunk, or the off-road tile.
    gsel = np.flatnonzero(gm)
    ri = sel[gsel]
    t_g = 1.0 / wf[gsel]
    X, Y = grid.Xf[ri], grid.Yf[ri]
    R = R_wv.astype(np.float32)
    xw = np.float32(o[0]) + t_g * (R[0, 0] * X + R[0, 1] * Y + R[0, 2])
    zw = np.float32(o[2]) + t_g * (R[2, 0] * X + R[2, 1] * Y + R[2, 2])
    sd = _lookup_layout(scene.layout, scene.layout_origin, xw, zw)
    strip = scene.strip
    s_r, d_r = sd[:, 0], sd[:, 1]
    on_strip = (np.abs(d_r) < _STRIP_HALF_WIDTH_M - 0.05) & (s_r >= strip["s_lo"]) \
        & (s_r < strip["s_lo"] + strip["n"] * strip["chunk_m"])
    ch = np.clip(((s_r - strip["s_lo"]) * np.float32(1.0 / strip["chunk_m"])).astype(np.intp), 0, strip["n"] - 1)
    gen = scene.generic
    ug = np.where(on_strip, np.take(strip["u0"], ch) + (s_r - strip["s_lo"] - ch * strip["chunk_m"]) / strip["m"],
                  gen["u0"] + np.mod(xw / gen["m"], gen["n"])).astype(np.float32)
    vg = np.where(on_strip, np.take(strip["v0"], ch) + (d_r + _STRIP_HALF_WIDTH_M) / strip["m"],
                  gen["v0"] + np.mod(zw / gen["m"], gen["n"])).astype(np.float32)
    lam0 = np.float32(math.log2(1.0 / (grid.f_ss * math.sqrt(abs(h_ground)))))
    lam_g = np.where(on_strip, np.float32(-math.log2(strip["m"])), np.float32(-math.log2(gen["m"]))) \
        + lam0 + grid.lr15[ri] - lw[gsel] + lam_extra[gsel]

    # Sky: gradient by elevation plus a cloud layer at a fixed height, both functions of the
    # world direction only (infinitely far: no parallax, a pure-rotation cue).
    ksel = np.flatnonzero(km)
    ri = sel[ksel]
    X, Y = grid.Xf[ri], grid.Yf[ri]
    dx, dy, dz = (R[i, 0] * X + R[i, 1] * Y + R[i, 2] for i in range(3))
    norm = np.sqrt(dx * dx + dy * dy + dz * dz)
    sin_e = -dy / norm
    sky = scene.sky
    up = np.maximum(sin_e, np.float32(0.03))
    k_ = np.float32(sky["height"] / sky["m"]) / (norm * up)
    u_sky = (sky["u0"] + np.mod(dx * k_, sky["n"])).astype(np.float32)
    v_sky = (sky["v0"] + np.mod(dz * k_, sky["n"])).astype(np.float32)
    lam_s = np.log2(np.float32(sky["height"] / (grid.f_ss * sky["m"])) / up ** 1.5) + lam_extra[ksel]

    tex = atlas.sample(np.concatenate([uf, ug, u_sky]), np.concatenate([vfc, vg, v_sky]),
                       np.concatenate([lam_f, lam_g, lam_s]))
    nf, ng = len(fsel), len(gsel)
    inv = np.float32(1.0 / 255.0)
    col[fsel] = tex[:nf, :3] * np.take(scene.mult[g] * inv, fid, axis=0)
    col[gsel] = tex[nf:nf + ng, :3] * (scene.ground_mult * inv)
    ts = np.clip((sin_e + 0.05) / 0.6, 0, 1)[:, None] ** 0.7
    grad = sky["horizon"] + (sky["zenith"] - sky["horizon"]) * ts
    alpha = tex[nf + ng:, 3:4] * (inv * np.clip((sin_e[:, None] - 0.02) / 0.15, 0, 1))
    col[ksel] = grad + (tex[nf + ng:, :3] * inv - grad) * alpha

    img = col[:n_c]
    if ss > 1 and len(edge_idx):
        # Filter edge pixels from their window samples: sample index -> row of col.
        pos = np.zeros(grid.shape[0] * Ws, np.int64)
        pos[edge_idx] = np.arange(n_c, len(sel))
        er, ec = np.nonzero(edge)
        wts = (0.25, 0.5, 0.25) if ss == 2 else (1 / 3, 1 / 3, 1 / 3)
        acc = np.zeros((len(er), 3), np.float32)
        for dy in range(3):
            for dx in range(3):
                k = pos[(st * er + dy) * Ws + st * ec + dx]
                acc += np.float32(wts[dy] * wts[dx]) * np.take(col, k, axis=0)
        img[er * W + ec] = acc
    return img.reshape(H, W, 3)


# ==========================================================================================
# Rendering one frame
# ==========================================================================================
@dataclass
class _Sensors:
    rig: Rig
    cam: _PinholeGrid
    lidar: _SphericalGrid | None
    max_range: float = 600.0


def _render_camera(scene: Scene, sensors: _Sensors, R_wc: np.ndarray, centre: np.ndarray, gain):
    grid = sensors.cam
    R_vw = R_wc.T
    vf = _view_faces(scene, R_vw, centre, sensors.max_range)
    bounds, wmax = _pinhole_bounds(vf, grid)
    n_g, h_g = _ground_plane(R_vw, centre)
    w, ids, sq = _cast(grid, vf, bounds, wmax, (n_g, h_g))
    img = _shade(scene, grid, vf, R_wc, centre, w, ids, sq, h_g) * np.float32(gain)
    img8 = np.clip(np.round(img * 255.0), 0, 255).astype(np.uint8)
    wc = grid.centres(w)
    with np.errstate(divide="ignore"):
        depth = np.where(wc > 0, 1.0 / wc, 0.0).astype(np.float32)
    return img8, depth


def _render_lidar(scene: Scene, sensors: _Sensors, R_wc: np.ndarray, c0: np.ndarray) -> np.ndarray:
    """Velodyne scan ``[N, 4]`` float32 (x, y, z metres in the Velodyne frame, reflectance)."""
    grid = sensors.lidar
    t_vr = sensors.rig.T_velo_to_rect
    R_wv = R_wc @ t_vr[:3, :3]                      # Velodyne -> world
    o = c0 + R_wc @ t_vr[:3, 3]
    R_vw = R_wv.T
    vf = _view_faces(scene, R_vw, o, LIDAR_MAX_RANGE_M + 20)
    bounds, wmax = _spherical_bounds(vf, grid)
    n_g, h_g = _ground_plane(R_vw, o)
    w, ids, _ = _cast(grid, vf, bounds, wmax, (n_g, h_g), want_sq=False)
    with np.errstate(divide="ignore"):
        rng_m = np.where(w > 0, 1.0 / w, np.inf)
    ok = (rng_m >= LIDAR_MIN_RANGE_M) & (rng_m <= LIDAR_MAX_RANGE_M)
    # Column-major (by azimuth, then beam) like a spinning scan.
    okT = ok.T
    r = rng_m.T[okT]
    pts = np.stack([grid.RX.T[okT] * r, grid.RY.T[okT] * r, grid.RZ.T[okT] * r], 1)
    idv = ids.T[okT].astype(np.int64)
    refl = np.empty(len(r), np.float32)
    face = idv > 0
    refl[face] = scene.refl[vf["idx"][idv[face] - 1]]
    gmask = idv == 0
    if gmask.any():
        pw = pts[gmask].astype(np.float64) @ R_wv.T + o
        sd = _lookup_layout(scene.layout, scene.layout_origin, pw[:, 0], pw[:, 2])
        ad = np.abs(sd[:, 1])
        refl[gmask] = np.where(ad < 5.7, 0.12, np.where(ad < 9.0, 0.28, 0.2))
    return np.concatenate([pts.astype(np.float32), refl[:, None]], 1)


def render_frame(scene: Scene, sensors: _Sensors, traj: Trajectory, k: int, gain=1.0, lidar=True):
    """Frame ``k``: (left uint8 [H, W, 3] RGB, right, camera-2 depth [H, W] m (0 = sky),
    Velodyne points [N, 4] or None)."""
    rig = sensors.rig
    R, c0 = traj.R_wc[k], traj.c0[k]
    left, depth = _render_camera(scene, sensors, R, c0 + R @ rig.centres[2], gain)
    right, _ = _render_camera(scene, sensors, R, c0 + R @ rig.centres[3], gain)
    pts = _render_lidar(scene, sensors, R, c0) if (lidar and sensors.lidar is not None) else None
    return left, right, depth, pts


# ==========================================================================================
# Writing a drive
# ==========================================================================================
def _write_png(path: Path, img: np.ndarray, level: int) -> None:
    params = [cv2.IMWRITE_PNG_COMPRESSION, int(level)]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2BGR)
        # Textured renders have no long repeats for LZ77 to find: Huffman-only coding gives
        # the same size at about half the encoding time.
        params += [cv2.IMWRITE_PNG_STRATEGY, cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY]
    if not cv2.imwrite(str(path), img, params):
        raise OSError(f"could not write {path}")


def _poses_text(poses: np.ndarray) -> str:
    rows = np.asarray(poses)[:, :3, :].reshape(len(poses), 12)
    return "".join(" ".join(f"{v + 0.0:e}" for v in r) + "\n" for r in rows)


def _motion_summary(poses: np.ndarray, fps: float) -> dict:
    rates = relative_rotation_rates(poses)
    steps = np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1)
    r = poses[:, :3, :3]
    # Pitch / roll of each camera w.r.t. the first one (small-angle decomposition).
    rel = _log_rotation(np.einsum("ji,njk->nik", r[0], r))
    out = dict(path_length_m=float(steps.sum()), mean_speed_mps=float(steps.mean() * fps) if len(steps) else 0.0)
    for i, name in enumerate(("pitch", "yaw", "roll")):
        a = np.abs(rates[:, i]) if len(rates) else np.zeros(1)
        out[f"max_{name}_rate_rad_per_frame"] = float(a.max())
        out[f"rms_{name}_rate_rad_per_frame"] = float(np.sqrt((a ** 2).mean()))
    out["pitch_range_rad"] = float(np.ptp(rel[:, 0]))
    out["roll_range_rad"] = float(np.ptp(rel[:, 2]))
    return out


def _render_drive(job: dict) -> dict:
    """Render and write one drive (runs in a worker process when ``workers > 1``)."""
    cfg: SyntheticConfig = job["cfg"]
    prev_threads = cv2.getNumThreads()
    cv2.setNumThreads(1)            # one core per drive; parallelism comes from --workers
    try:
        t_start = time.perf_counter()
        index, name, split = job["index"], job["name"], job["split"]
        out, date = Path(job["out"]), cfg.date
        rng = np.random.default_rng([cfg.seed, 0x44524956, index])
        rig = make_rig(cfg)
        traj = simulate_trajectory(cfg, cfg.frames, rng)
        t0 = time.perf_counter()
        scene = build_scene(traj, cfg, rng)
        t_scene = time.perf_counter() - t0
        with_lidar = cfg.velodyne == "all" or (cfg.velodyne == "test" and split == "test")
        sensors = _Sensors(rig, _PinholeGrid(rig.K, cfg.width, cfg.height, cfg.supersample),
                           _SphericalGrid(cfg.lidar_hfov_deg, cfg.lidar_azimuth_res_deg) if with_lidar else None)
        ddir = out / "raw" / date / name
        gdir = out / "gt" / name
        dirs = [ddir / "image_02" / "data", ddir / "image_03" / "data", gdir / "depth"]
        if with_lidar:
            dirs.append(ddir / "velodyne_points" / "data")
        for d in dirs:
            d.mkdir(parents=True, exist_ok=True)
        gains = np.exp(rng.normal(0.0, cfg.lighting_jitter, cfg.frames)) if cfg.lighting_jitter > 0 \
            else np.ones(cfg.frames)
        t0 = time.perf_counter()
        n_points = 0
        for k in range(cfg.frames):
            left, right, depth, pts = render_frame(scene, sensors, traj, k, gains[k], with_lidar)
            fn = f"{k:010d}"
            _write_png(ddir / "image_02" / "data" / f"{fn}.png", left, cfg.png_compression)
            _write_png(ddir / "image_03" / "data" / f"{fn}.png", right, cfg.png_compression)
            d16 = np.round(depth * DEPTH_PNG_SCALE)
            d16 = np.where((d16 > 0) & (d16 <= 65535), d16, 0).astype(np.uint16)
            _write_png(gdir / "depth" / f"{fn}.png", d16, cfg.png_compression)
            if pts is not None:
                pts.astype("<f4").tofile(ddir / "velodyne_points" / "data" / f"{fn}.bin")
                n_points += len(pts)
        t_render = time.perf_counter() - t0
        stamps = _stamp_text(traj.stamps_ns)
        for cam in ("image_02", "image_03"):
            (ddir / cam / "timestamps.txt").write_text(stamps)
        if with_lidar:
            # The simulated scan is instantaneous at the camera trigger; start/end bracket it
            # by half a revolution (10 Hz spin) as KITTI's files do.
            half = int(0.5e9 / 10)
            (ddir / "velodyne_points" / "timestamps.txt").write_text(stamps)
            (ddir / "velodyne_points" / "timestamps_start.txt").write_text(_stamp_text(traj.stamps_ns - half))
            (ddir / "velodyne_points" / "timestamps_end.txt").write_text(_stamp_text(traj.stamps_ns + half))
        poses2 = traj.relative_poses(rig, 2)
        (gdir / "poses.txt").write_text(_poses_text(poses2))
        summary = dict(
            name=name, split=split, frames=cfg.frames, velodyne=with_lidar,
            intrinsics=dict(fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy), baseline_m=cfg.baseline,
            path_yaw_rate_rad_per_frame=traj.yaw_rate_path,
            duration_s=float(traj.times[-1]), objects=scene.n_objects, faces=int(len(scene.la)),
            atlas_texels=int(scene.atlas.packed.shape[0] * scene.atlas.packed.shape[1]),
            mean_lidar_points=float(n_points / cfg.frames) if with_lidar else 0.0,
            **_motion_summary(poses2, cfg.fps),
        )
        timing = dict(seconds=time.perf_counter() - t_start, scene_seconds=t_scene, render_seconds=t_render,
                      frames_per_second=cfg.frames / max(t_render, 1e-9))
        return dict(summary=summary, timing=timing, times=traj.times.tolist(),
                    poses0=traj.relative_poses(rig, 0).tolist())
    finally:
        cv2.setNumThreads(prev_threads)


# ==========================================================================================
# The dataset
# ==========================================================================================
_MANAGED = ("raw", "gt", "odometry", "splits", "meta.json")


def _prepare_out(out: Path) -> None:
    """Create ``out``; a previous output of this generator there is replaced, anything else
    refused (never delete files we did not write)."""
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"{out} exists and is not a directory")
    if out.is_dir() and any(out.iterdir()):
        meta = out / "meta.json"
        ok = False
        if meta.is_file():
            try:
                ok = json.loads(meta.read_text()).get("generator") == __name__
            except (OSError, ValueError):
                ok = False
        if not ok:
            raise FileExistsError(f"{out} is not empty and holds no synthetic dataset "
                                  "(meta.json); choose an empty or new folder")
        for name in _MANAGED:
            p = out / name
            if p.is_dir():
                shutil.rmtree(p)
            elif p.exists():
                p.unlink()
    out.mkdir(parents=True, exist_ok=True)


def generate(out_dir: str | os.PathLike, cfg: SyntheticConfig | None = None, log=print) -> dict:
    """Render a whole dataset into ``out_dir`` (layout in the module docstring) and return
    the summary that is also written to ``out_dir/meta.json``.

    Deterministic: the same config gives byte-identical files, whatever ``workers`` is
    (except ``meta.json['timing']``, which holds the measured speed).
    """
    cfg = resolve_config(cfg or SyntheticConfig())
    out = Path(out_dir)
    _prepare_out(out)
    t_start = time.perf_counter()
    rig = make_rig(cfg)
    date_dir = out / "raw" / cfg.date
    date_dir.mkdir(parents=True, exist_ok=True)
    (date_dir / "calib_cam_to_cam.txt").write_text(rig.cam_to_cam_text(_calib_time(cfg.date, 7)))
    (date_dir / "calib_velo_to_cam.txt").write_text(rig.velo_to_cam_text(_calib_time(cfg.date, 7)))
    (date_dir / "calib_imu_to_velo.txt").write_text(rig.imu_to_velo_text(_calib_time(cfg.date, 7)))

    splits = drive_splits(cfg)
    jobs = [dict(cfg=cfg, index=i + 1, name=drive_name(cfg.date, i + 1), split=sp, out=str(out))
            for i, sp in enumerate(splits)]
    if cfg.workers > 1 and len(jobs) > 1:
        ctx = multiprocessing.get_context("spawn")   # the caller may hold TensorFlow threads
        with ctx.Pool(min(cfg.workers, len(jobs))) as pool:
            results = pool.map(_render_drive, jobs, chunksize=1)
    else:
        results = []
        for job in jobs:
            results.append(_render_drive(job))
            if log:
                r = results[-1]
                log(f"{job['name']} ({job['split']}): {cfg.frames} frames, "
                    f"{r['timing']['frames_per_second']:.1f} frames/s")

    # Splits (monodepth2 format). Train/val: only frames with both neighbours; left camera.
    sdir = out / "splits"
    sdir.mkdir(parents=True, exist_ok=True)
    lines = {"train": [], "val": [], "test": []}
    for job in jobs:
        folder = f"{cfg.date}/{job['name']}"
        if job["split"] == "test":
            frames = range(0, cfg.frames, cfg.test_stride)
        else:
            frames = range(1, cfg.frames - 1)
        lines[job["split"]] += [f"{folder} {k:010d} l" for k in frames]
    for sp, ls in lines.items():
        (sdir / f"{sp}_files.txt").write_text("".join(x + "\n" for x in ls))

    # Odometry layout: the first test drives re-exported (as KITTI odometry 00-10 are raw
    # drives), with camera-0 poses.
    odo = {}
    test_jobs = [(j, r) for j, r in zip(jobs, results) if j["split"] == "test"]
    for seq, (job, res) in enumerate(test_jobs[:cfg.odometry_sequences]):
        sq = f"{seq:02d}"
        sdir_ = out / "odometry" / "sequences" / sq
        src = out / "raw" / cfg.date / job["name"]
        for cam in (2, 3):
            (sdir_ / f"image_{cam}").mkdir(parents=True, exist_ok=True)
            for k in range(cfg.frames):
                shutil.copyfile(src / f"image_{cam:02d}" / "data" / f"{k:010d}.png",
                                sdir_ / f"image_{cam}" / f"{k:06d}.png")
        (sdir_ / "calib.txt").write_text(rig.odometry_calib_text())
        times = np.asarray(res["times"])
        (sdir_ / "times.txt").write_text("".join(f"{t - times[0] + 0.0:e}\n" for t in times))
        (out / "odometry" / "poses").mkdir(parents=True, exist_ok=True)
        (out / "odometry" / "poses" / f"{sq}.txt").write_text(_poses_text(np.asarray(res["poses0"])))
        odo[sq] = job["name"]
        for r in results:
            if r["summary"]["name"] == job["name"]:
                r["summary"]["odometry_sequence"] = sq

    seconds = time.perf_counter() - t_start
    render_s = sum(r["timing"]["render_seconds"] for r in results)
    n_frames = cfg.frames * cfg.drives
    meta = dict(
        generator=__name__, format_version=1, config=cfg.to_dict(), date=cfg.date,
        image_size=[cfg.width, cfg.height],
        intrinsics=dict(fx=cfg.fx, fy=cfg.fy, cx=cfg.cx, cy=cfg.cy), baseline_m=cfg.baseline,
        camera2_offset_m=CAM2_OFFSET_M,
        formats=dict(
            gt_depth=f"gt/DRIVE/depth/NNNNNNNNNN.png: uint16, camera-2 z in metres * {DEPTH_PNG_SCALE:g} "
                     "at pixel centres, 0 = no depth (sky or beyond 255.99 m)",
            gt_poses="gt/DRIVE/poses.txt: camera 2 -> camera 2 at frame 0, KITTI 3x4 row-major",
            odometry_poses="odometry/poses/NN.txt: camera 0 -> camera 0 at frame 0",
            velodyne="float32 x, y, z (m, x forward, y left, z up), reflectance; exact ray casts",
        ),
        drives=[r["summary"] for r in results],
        splits={k: len(v) for k, v in lines.items()}, odometry=odo,
        timing=dict(seconds=seconds, render_seconds=render_s, frames=n_frames,
                    frames_per_second=n_frames / max(seconds, 1e-9),
                    render_frames_per_second=n_frames / max(render_s, 1e-9),
                    per_drive=[dict(name=r["summary"]["name"], **r["timing"]) for r in results]),
    )
    (out / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    return meta
