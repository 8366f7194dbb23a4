"""KITTI raw calibration files (``calib_cam_to_cam.txt``, ``calib_velo_to_cam.txt``)."""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import CalibrationKeyError, KittiFileNotFoundError, KittiFormatError, _text_lines


CAM_TO_CAM = "calib_cam_to_cam.txt"
VELO_TO_CAM = "calib_velo_to_cam.txt"


def read_calib_file(path: str | os.PathLike) -> dict[str, np.ndarray | str]:
    """Parse a KITTI calibration file of ``KEY: v v v`` lines.

    Numeric values become float64 arrays (flat, as written); values that are not numbers
    (``calib_time: 09-Jan-2012 13:57:47``) are kept as the stripped string. Only the first
    colon separates key from value, because time stamps contain colons themselves.
    """
    path = Path(path)
    if not path.is_file():
        raise KittiFileNotFoundError(f"calibration file {path} does not exist")
    out: dict[str, np.ndarray | str] = {}
    for lineno, line in enumerate(_text_lines(path), 1):
        line = line.strip()
        if not line:
            continue
        if ":" not in line:
            raise KittiFormatError(f"{path}:{lineno}: expected 'KEY: values', got {line!r}")
        key, value = line.split(":", 1)
        try:
            out[key.strip()] = np.array([float(v) for v in value.split()], dtype=np.float64)
        except ValueError:
            out[key.strip()] = value.strip()
    return out


def _numeric(calib: dict, path: Path, key: str, size: int) -> np.ndarray:
    if key not in calib:
        raise CalibrationKeyError(path, key)
    v = calib[key]
    if isinstance(v, str) or v.size != size:
        got = "a string" if isinstance(v, str) else f"{v.size} numbers"
        raise CalibrationKeyError(path, key, f"malformed (expected {size} numbers, got {got})")
    return v


@dataclass(frozen=True)
class RawCalibration:
    """Calibration of one KITTI raw recording date (all drives of a day share it).

    Units: projection matrices in pixels of the full-resolution rectified images (the
    ``S_rect_02`` size); translations in metres.
    """
    P_rect_02: np.ndarray          # 3x4, left colour camera, rectified
    P_rect_03: np.ndarray          # 3x4, right colour camera, rectified
    R_rect_00: np.ndarray          # 3x3, rectifying rotation of camera 0 (used for every camera)
    T_velo_to_cam: np.ndarray      # 4x4, Velodyne -> unrectified camera 0
    image_size: tuple[int, int]    # (W, H) of the rectified colour images, from S_rect_02
    date_dir: Path | None = field(default=None, compare=False)

    @property
    def fx(self) -> float:
        return float(self.P_rect_02[0, 0])

    @property
    def fy(self) -> float:
        return float(self.P_rect_02[1, 1])

    @property
    def cx(self) -> float:
        return float(self.P_rect_02[0, 2])

    @property
    def cy(self) -> float:
        return float(self.P_rect_02[1, 2])

    @property
    def baseline_m(self) -> float:
        """Distance between the colour cameras in metres (about 0.5327 for 2011_09_26).

        Each rectified projection is ``P = K [I | t]`` with ``P[0, 3] = fx * t_x``, so the
        camera's offset along x is ``-P[0, 3] / fx``; the baseline is the difference. This is
        the per-date value monodepth's Eigen evaluation uses, not the nominal 0.54 m.
        """
        x2 = self.P_rect_02[0, 3] / -self.P_rect_02[0, 0]
        x3 = self.P_rect_03[0, 3] / -self.P_rect_03[0, 0]
        return float(x3 - x2)

    def intrinsics_at(self, width: int, height: int) -> np.ndarray:
        """``float32[4]`` = (fx, fy, x0, y0) of image_02 resized to ``width`` x ``height`` px.

        Pixel-centre convention (docs/design.md: centres at integer coordinates): a resize
        by ``s`` maps a coordinate as ``x' = (x + 0.5) * s - 0.5``, which is what area and
        half-pixel bilinear resizing do. Focal lengths scale by ``s`` alone. (The often-quoted
        ``cx * W' / W`` differs by ``0.5 * (1 - s)`` px.) For evaluation/logging only: the GT
        intrinsics never enter the loss.
        """
        w0, h0 = self.image_size
        sx, sy = width / w0, height / h0
        return np.array([self.fx * sx, self.fy * sy,
                         (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5], np.float32)

    def projection(self, cam: int) -> np.ndarray:
        if cam == 2:
            return self.P_rect_02
        if cam == 3:
            return self.P_rect_03
        raise ValueError(f"camera must be 2 (left colour) or 3 (right colour), got {cam!r}")


def load_raw_calibration(date_dir: str | os.PathLike) -> RawCalibration:
    """Read ``calib_cam_to_cam.txt`` and ``calib_velo_to_cam.txt`` of a raw date folder."""
    date_dir = Path(date_dir)
    if not date_dir.is_dir():
        raise KittiFileNotFoundError(f"KITTI raw date folder {date_dir} does not exist")
    c2c_path, v2c_path = date_dir / CAM_TO_CAM, date_dir / VELO_TO_CAM
    c2c = read_calib_file(c2c_path)
    v2c = read_calib_file(v2c_path)
    p2 = _numeric(c2c, c2c_path, "P_rect_02", 12).reshape(3, 4)
    p3 = _numeric(c2c, c2c_path, "P_rect_03", 12).reshape(3, 4)
    r0 = _numeric(c2c, c2c_path, "R_rect_00", 9).reshape(3, 3)
    size = _numeric(c2c, c2c_path, "S_rect_02", 2)
    t = np.eye(4)
    t[:3, :3] = _numeric(v2c, v2c_path, "R", 9).reshape(3, 3)
    t[:3, 3] = _numeric(v2c, v2c_path, "T", 3)
    return RawCalibration(P_rect_02=p2, P_rect_03=p3, R_rect_00=r0, T_velo_to_cam=t,
                          image_size=(int(round(size[0])), int(round(size[1]))),
                          date_dir=date_dir)
