"""The rectified stereo rig of one date and its KITTI calibration files."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .config import SyntheticConfig
from .rotations import _small_rotation

CAM2_OFFSET_M = 0.06        # camera-2 centre this far left of camera 0 (KITTI: 0.0622 m)
GREY_BASELINE_M = 0.5372    # camera 0 -> camera 1
_MONTHS = ("Jan", "Feb", "Mar", "Apr", "May", "Jun", "Jul", "Aug", "Sep", "Oct", "Nov", "Dec")


def _fmt_e(values) -> str:
    """KITTI calibration numbers: ``%e`` separated by spaces (no negative zeros)."""
    return " ".join(f"{float(v) + 0.0:e}" for v in np.ravel(values))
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
