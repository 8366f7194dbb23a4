"""What determines a synthetic dataset: the config, the motion profiles, KITTI's camera."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

# KITTI 2011_09_26 rectified colour camera (public calibration values, metres and pixels).
KITTI_SIZE = (1242, 375)
KITTI_FOCAL = 721.5377
KITTI_CX = 609.5593
KITTI_CY = 172.8540
KITTI_BASELINE_M = 0.5327

PROFILES: dict[str, dict[str, float]] = {
    # speed m/s, yaw_rate rad/frame (peak), pitch/roll amplitude rad, camera height m.
    "drive": dict(speed=10.0, yaw_rate=0.05, pitch_amp=0.01, roll_amp=0.005, height=1.65),
    # A walking, hand-held rig: slow, with strong pitch and roll (makes fy, y0 observable)
    # and yaw mostly from panning, since a pedestrian path cannot turn at 0.05 rad/frame.
    "handheld": dict(speed=1.5, yaw_rate=0.04, pitch_amp=0.10, roll_amp=0.10, height=1.50),
}


@dataclass
class SyntheticConfig:
    """Everything that determines a synthetic dataset (same config -> identical bytes).

    Units: pixels at the output resolution for fx, fy, cx, cy (``None`` = KITTI's values
    scaled to ``width`` x ``height`` with the pixel-centre convention); metres for the
    baseline; m/s for ``speed``; radians per frame for ``yaw_rate`` (peak yaw change between
    consecutive frames); radians for the pitch/roll amplitudes; frames per second for ``fps``;
    a fraction of ``speed`` for ``speed_variation`` and ``turn_slowdown``.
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
    # Relative amplitude of a slow speed change that does not follow the turns (0: the
    # profile's steady speed, which drops only in turns).
    speed_variation: float = 0.0
    # How much slower the drive profile is at a turn's peak yaw rate, a fraction of speed.
    turn_slowdown: float = 0.4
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
        (0 <= c.speed_variation < 1, f"speed_variation must lie in [0, 1), got {c.speed_variation}"),
        (0 <= c.turn_slowdown < 1, f"turn_slowdown must lie in [0, 1), got {c.turn_slowdown}"),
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
