"""The odometry layout: pose files (KITTI and TUM) and sequences."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .calibration import _numeric, read_calib_file
from .errors import KittiFileNotFoundError, KittiFormatError, _record_lines
from .files import IMAGE_EXTS, read_image


def read_poses(path: str | os.PathLike) -> np.ndarray:
    """KITTI pose file (12 numbers a line: the top 3x4 of a camera-to-world matrix) as
    ``float64 [N, 4, 4]``; translations in metres."""
    path = Path(path)
    lines = _record_lines(path, "pose file")
    poses = np.tile(np.eye(4), (len(lines), 1, 1))
    for i, line in enumerate(lines):
        try:
            vals = [float(v) for v in line.split()]
        except ValueError:
            vals = []
        if len(vals) != 12:
            raise KittiFormatError(f"{path}:{i + 1}: expected 12 numbers, got {line!r}")
        poses[i, :3, :] = np.reshape(vals, (3, 4))
    return poses


def _as_poses(poses) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] not in ((4, 4), (3, 4)):
        raise ValueError(f"poses must be [N, 4, 4] or [N, 3, 4], got shape {poses.shape}")
    return poses


def write_poses_kitti(path: str | os.PathLike, poses, fmt: str = "%e") -> None:
    """Write ``[N, 4, 4]`` (or ``[N, 3, 4]``) poses in KITTI format: the top 3x4 row-major,
    12 numbers a line separated by single spaces, no trailing space. The default ``%e``
    matches the official files byte for byte."""
    poses = _as_poses(poses)
    rows = poses[:, :3, :].reshape(len(poses), 12)
    text = "".join(" ".join(fmt % v for v in r) + "\n" for r in rows)
    Path(path).write_text(text)


def rotation_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(qx, qy, qz, qw)`` of a 3x3 rotation matrix, with ``qw >= 0``.

    Shepperd's method: pick the largest of the four squared components to divide by, which
    keeps it accurate for rotations near 180 degrees.
    """
    r = np.asarray(r, dtype=np.float64)
    t = np.trace(r)
    d = np.array([t, r[0, 0], r[1, 1], r[2, 2]])
    k = int(np.argmax(d))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + t)
        q = [(r[2, 1] - r[1, 2]) / s, (r[0, 2] - r[2, 0]) / s, (r[1, 0] - r[0, 1]) / s, s / 4]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + r[0, 0] - r[1, 1] - r[2, 2])
        q = [s / 4, (r[0, 1] + r[1, 0]) / s, (r[0, 2] + r[2, 0]) / s, (r[2, 1] - r[1, 2]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 - r[0, 0] + r[1, 1] - r[2, 2])
        q = [(r[0, 1] + r[1, 0]) / s, s / 4, (r[1, 2] + r[2, 1]) / s, (r[0, 2] - r[2, 0]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 - r[0, 0] - r[1, 1] + r[2, 2])
        q = [(r[0, 2] + r[2, 0]) / s, (r[1, 2] + r[2, 1]) / s, s / 4, (r[1, 0] - r[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def write_poses_tum(path: str | os.PathLike, times, poses) -> None:
    """Write a TUM trajectory: ``timestamp tx ty tz qx qy qz qw`` a line (seconds, metres)."""
    poses = _as_poses(poses)
    times = np.asarray(times, dtype=np.float64).reshape(-1)
    if len(times) != len(poses):
        raise ValueError(f"{len(times)} timestamps for {len(poses)} poses")
    lines = []
    for t, p in zip(times, poses):
        vals = [t, *p[:3, 3], *rotation_to_quaternion(p[:3, :3])]
        lines.append(" ".join(f"{v:.9f}" for v in vals))
    Path(path).write_text("\n".join(lines) + "\n")


class OdometrySequence:
    """One sequence of the KITTI odometry benchmark; files are read lazily on first use so
    that, say, only poses and times are needed for trajectory evaluation.

    ``calib``: ``{'P0'..'P3', 'Tr'}`` 3x4 float64 (P in pixels, Tr velodyne -> camera 0);
    ``times``: seconds since the first frame, ``[N]``; ``poses``: ``[N, 4, 4]`` camera-0
    to world (the first camera frame), metres — only sequences 00-10 have them.
    """

    def __init__(self, root: str | os.PathLike, seq: int | str):
        self.root = Path(root)
        if not self.root.is_dir():
            raise KittiFileNotFoundError(f"KITTI odometry root {self.root} does not exist")
        self.seq = f"{int(seq):02d}"
        self.seq_dir = self.root / "sequences" / self.seq
        self._calib = self._times = self._poses = None

    @property
    def calib(self) -> dict[str, np.ndarray]:
        if self._calib is None:
            path = self.seq_dir / "calib.txt"
            raw = read_calib_file(path)
            self._calib = {k: _numeric(raw, path, k, 12).reshape(3, 4)
                           for k in ("P0", "P1", "P2", "P3", "Tr")}
        return self._calib

    @property
    def times(self) -> np.ndarray:
        if self._times is None:
            path = self.seq_dir / "times.txt"
            if not path.is_file():
                raise KittiFileNotFoundError(f"times file {path} does not exist")
            try:
                self._times = np.loadtxt(path, dtype=np.float64, ndmin=1)
            except ValueError as e:
                raise KittiFormatError(f"{path}: {e}") from e
        return self._times

    @property
    def poses(self) -> np.ndarray:
        if self._poses is None:
            self._poses = read_poses(self.root / "poses" / f"{self.seq}.txt")
        return self._poses

    def __len__(self) -> int:
        return len(self.times)

    @property
    def baseline_m(self) -> float:
        """Colour-camera baseline from P2/P3 (as :attr:`RawCalibration.baseline_m`)."""
        p2, p3 = self.calib["P2"], self.calib["P3"]
        return float(p3[0, 3] / -p3[0, 0] - p2[0, 3] / -p2[0, 0])

    def image_path(self, camera: int, frame: int) -> Path:
        if camera not in (2, 3):
            raise ValueError(f"camera must be 2 or 3, got {camera!r}")
        base = self.seq_dir / f"image_{camera}" / f"{int(frame):06d}"
        for ext in IMAGE_EXTS:
            if base.with_suffix(ext).is_file():
                return base.with_suffix(ext)
        return base.with_suffix(".png")

    def read_image(self, camera: int, frame: int) -> np.ndarray:
        return read_image(self.image_path(camera, frame))
