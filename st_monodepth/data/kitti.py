"""Readers for the KITTI raw and odometry datasets, in their exact published formats.

numpy and OpenCV only (no TensorFlow), so evaluation scripts and data tools can use these
without importing TF. Layout of a raw root (as the official archives unpack)::

    ROOT/2011_09_26/calib_cam_to_cam.txt, calib_velo_to_cam.txt
    ROOT/2011_09_26/2011_09_26_drive_0001_sync/image_02/data/0000000000.png   (left colour)
    ROOT/2011_09_26/2011_09_26_drive_0001_sync/image_03/data/0000000000.png   (right colour)
    ROOT/2011_09_26/2011_09_26_drive_0001_sync/velodyne_points/data/0000000000.bin

and of an odometry root::

    ROOT/sequences/00/calib.txt, times.txt, image_2/000000.png, image_3/000000.png
    ROOT/poses/00.txt

Every bad input raises a specific subclass of :class:`KittiDataError` whose message names the
file (and key or line) at fault; missing files are also ``FileNotFoundError`` and malformed
content is also ``ValueError``, so command-line front ends can report them in one line.
"""
from __future__ import annotations

import datetime as _dt
import logging
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Sequence

import cv2
import numpy as np

from ..errors import STError

log = logging.getLogger(__name__)

__all__ = [
    "KittiDataError", "KittiFileNotFoundError", "KittiFormatError", "CalibrationKeyError",
    "SplitFormatError", "ImageReadError", "ImageSizeMismatchError",
    "read_calib_file", "RawCalibration", "load_raw_calibration",
    "SplitEntry", "read_split", "image_path", "velodyne_path", "read_image", "probe_image",
    "read_velodyne", "velodyne_to_depth", "gt_depth",
    "RawSample", "RawDataset",
    "OdometrySequence", "read_poses", "write_poses_kitti", "write_poses_tum",
    "rotation_to_quaternion", "read_timestamps",
]

CAM_TO_CAM = "calib_cam_to_cam.txt"
VELO_TO_CAM = "calib_velo_to_cam.txt"
IMAGE_EXTS = (".png", ".jpg")           # monodepth's training copies are JPEG conversions

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"    # zero-length IEND chunk incl. its CRC
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"


# ------------------------------------------------------------------------------------------
# Errors
# ------------------------------------------------------------------------------------------
class KittiDataError(STError):
    """Base class of every data error raised by this module."""


class KittiFileNotFoundError(KittiDataError, FileNotFoundError):
    """A file or folder the dataset needs does not exist (the message names it)."""

    def __str__(self) -> str:   # FileNotFoundError's own str() would print an errno tuple
        return str(self.args[0]) if self.args else ""


class KittiFormatError(KittiDataError, ValueError):
    """A file exists but its content is not in the expected format."""


class CalibrationKeyError(KittiFormatError):
    """A calibration file lacks a required key (the message names file and key)."""

    def __init__(self, path: Path, key: str, detail: str = "missing"):
        self.path, self.key = Path(path), key
        super().__init__(f"{path}: calibration key '{key}' is {detail}")


class SplitFormatError(KittiFormatError):
    """An empty or malformed line in a split list (the message names the line number)."""

    def __init__(self, path: Path, lineno: int, reason: str):
        self.path, self.lineno = Path(path), lineno
        super().__init__(f"{path}:{lineno}: {reason}")


class ImageReadError(KittiFormatError):
    """An image file that is unreadable, truncated or not an image."""

    def __init__(self, path: Path, reason: str):
        self.path = Path(path)
        super().__init__(f"{path}: {reason}")


class ImageSizeMismatchError(KittiFormatError):
    """Images of one sample whose sizes disagree (left/right, frames, or the calibration)."""


def _text_lines(path: Path) -> list[str]:
    """A text file's lines; a file that is not UTF-8 text is a :class:`KittiFormatError`."""
    try:
        return path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as e:
        raise KittiFormatError(f"{path}: not a text file (byte {e.start} is not UTF-8)") from None


# ------------------------------------------------------------------------------------------
# Calibration
# ------------------------------------------------------------------------------------------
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


# ------------------------------------------------------------------------------------------
# Split lists
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True, order=True)
class SplitEntry:
    """One line of a monodepth2 split list.

    Raw lines ``2011_09_26/2011_09_26_drive_0001_sync 0000000001 l`` give
    ``date='2011_09_26'``, ``drive='2011_09_26_drive_0001_sync'``. Odometry lines
    (``8 4056 r``) have no date: ``date=''`` and ``drive='08'`` (the sequence folder name).
    ``side`` is ``'l'`` (image_02) or ``'r'`` (image_03).
    """
    date: str
    drive: str
    frame: int
    side: str

    @property
    def is_odometry(self) -> bool:
        return self.date == ""

    @property
    def camera(self) -> int:
        return 2 if self.side == "l" else 3


def read_split(path: str | os.PathLike) -> list[SplitEntry]:
    """Read a split list; blank lines are allowed only at the end of the file."""
    path = Path(path)
    if not path.is_file():
        raise KittiFileNotFoundError(f"split file {path} does not exist")
    lines = _text_lines(path)
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise SplitFormatError(path, 1, "split file is empty")
    entries = []
    for lineno, line in enumerate(lines, 1):
        parts = line.split()
        if not parts:
            raise SplitFormatError(path, lineno, "empty line")
        if len(parts) != 3:
            raise SplitFormatError(path, lineno, f"expected 'folder frame side', got {line!r}")
        folder, frame, side = parts
        if side not in ("l", "r"):
            raise SplitFormatError(path, lineno, f"side must be 'l' or 'r', got {side!r}")
        if not frame.isdigit():
            raise SplitFormatError(path, lineno, f"frame must be a non-negative integer, got {frame!r}")
        if "/" in folder:
            date, _, drive = folder.partition("/")
            if not date or not drive or "/" in drive:
                raise SplitFormatError(path, lineno, f"folder must be 'date/drive', got {folder!r}")
        elif folder.isdigit():
            date, drive = "", f"{int(folder):02d}"
        else:
            raise SplitFormatError(path, lineno,
                                   f"folder must be 'date/drive' or an odometry sequence number, got {folder!r}")
        entries.append(SplitEntry(date, drive, int(frame), side))
    return entries


# ------------------------------------------------------------------------------------------
# Images and Velodyne scans
# ------------------------------------------------------------------------------------------
def image_path(root: str | os.PathLike, date: str, drive: str, camera: int, frame: int) -> Path:
    """Path of a raw colour image; ``camera`` 2 (left) or 3 (right).

    Returns the ``.png`` if it exists, else the ``.jpg`` if that exists, else the ``.png``
    path (so that the error raised on reading names the file the official layout has).
    """
    if camera not in (2, 3):
        raise ValueError(f"camera must be 2 or 3, got {camera!r}")
    base = Path(root) / date / drive / f"image_{camera:02d}" / "data" / f"{int(frame):010d}"
    for ext in IMAGE_EXTS:
        p = base.with_suffix(ext)
        if p.is_file():
            return p
    return base.with_suffix(".png")


def velodyne_path(root: str | os.PathLike, date: str, drive: str, frame: int) -> Path:
    return Path(root) / date / drive / "velodyne_points" / "data" / f"{int(frame):010d}.bin"


def _check_complete(path: Path, head: bytes, tail: bytes) -> None:
    """Raise unless the bytes look like a complete PNG or JPEG file.

    libpng/libjpeg decode truncated files inconsistently (OpenCV returns None for some and a
    partially grey image for others, with only a warning on stderr), so completeness is
    decided from the file structure: a PNG must end with its IEND chunk, a JPEG with EOI.
    """
    if head.startswith(_PNG_SIGNATURE):
        if not tail.endswith(_PNG_IEND):
            raise ImageReadError(path, "truncated PNG (no IEND chunk at the end)")
    elif head.startswith(_JPEG_SOI):
        if not tail.rstrip(b"\x00").endswith(_JPEG_EOI):
            raise ImageReadError(path, "truncated JPEG (no end-of-image marker)")
    else:
        raise ImageReadError(path, "not a PNG or JPEG file")


def read_image(path: str | os.PathLike) -> np.ndarray:
    """Read a colour image as ``uint8 [H, W, 3]`` RGB; grey images are expanded to 3 channels."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise KittiFileNotFoundError(f"image {path} does not exist") from None
    except OSError as e:
        raise ImageReadError(path, f"cannot read file: {e}") from e
    if not data:
        raise ImageReadError(path, "empty file")
    _check_complete(path, data[:16], data[-16:])
    img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if img is None or img.ndim != 3 or img.shape[2] != 3:
        raise ImageReadError(path, "cannot decode image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _jpeg_size(path: Path, f) -> tuple[int, int]:
    f.seek(2)
    while True:
        marker = f.read(2)
        if len(marker) < 2 or marker[0] != 0xFF:
            raise ImageReadError(path, "malformed JPEG header")
        m = marker[1]
        if m == 0xFF:             # fill byte: step one byte
            f.seek(-1, 1)
            continue
        if m in (0xD8, 0x01) or 0xD0 <= m <= 0xD7:
            continue              # markers without a length field
        length = struct.unpack(">H", f.read(2))[0]
        # SOF0..SOF15 except DHT (C4), JPG (C8) and DAC (CC) carry the frame size.
        if 0xC0 <= m <= 0xCF and m not in (0xC4, 0xC8, 0xCC):
            _, h, w = struct.unpack(">BHH", f.read(5))
            return w, h
        f.seek(length - 2, 1)


def probe_image(path: str | os.PathLike) -> tuple[int, int]:
    """``(W, H)`` of a PNG/JPEG from its header, after checking it is complete — without
    decoding, so validating a whole split costs two small reads per file."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(32)
            f.seek(0, 2)
            size = f.tell()
            f.seek(max(0, size - 16))
            tail = f.read()
            if not head:
                raise ImageReadError(path, "empty file")
            _check_complete(path, head, tail)
            if head.startswith(_PNG_SIGNATURE):
                if head[12:16] != b"IHDR":
                    raise ImageReadError(path, "malformed PNG header")
                w, h = struct.unpack(">II", head[16:24])
                return int(w), int(h)
            return _jpeg_size(path, f)
    except FileNotFoundError:
        raise KittiFileNotFoundError(f"image {path} does not exist") from None
    except (OSError, struct.error) as e:
        raise ImageReadError(path, f"cannot read header: {e}") from e


def read_velodyne(path: str | os.PathLike) -> np.ndarray:
    """A Velodyne scan as ``float32 [N, 4]``: x, y, z in metres (x forward, y left, z up)
    and reflectance in [0, 1]."""
    path = Path(path)
    if not path.is_file():
        raise KittiFileNotFoundError(f"Velodyne scan {path} does not exist")
    nbytes = path.stat().st_size
    if nbytes % 16:
        raise KittiFormatError(f"{path}: size {nbytes} bytes is not a multiple of 16 "
                               "(4 float32 per point); the file is truncated or not a scan")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)


def velodyne_to_depth(calib: RawCalibration, points: np.ndarray, cam: int = 2,
                      vel_depth: bool = True) -> np.ndarray:
    """Sparse GT depth map ``float32 [H, W]`` in metres (0 = no measurement), at S_rect_02 size.

    The Eigen-split protocol of monodepth/monodepth2, reproduced exactly so numbers are
    comparable with published tables (docs: anchors.md §1.1):

    * project with ``P_rect_0{cam} · R_rect_00 · T_velo_to_cam`` (camera 0's rectifying
      rotation for every camera) after dropping points behind the lidar (x < 0);
    * pixel = ``round(u) - 1``, ``round(v) - 1`` (the KITTI MATLAB convention), keep only
      pixels inside the image;
    * ``vel_depth=True`` (default, what published numbers use) stores the lidar forward
      coordinate x instead of the camera depth — the known quirk (mrharicot/monodepth #166);
      ``vel_depth=False`` stores the projective camera depth z;
    * each pixel first gets the value of the last point that falls on it; then points are
      grouped by the reference linear index ``row * (W - 1) + col - 1`` (sic: the off-by-one
      ``sub2ind`` of the reference code, nianticlabs/monodepth2 #506) and every group of two
      or more writes its minimum depth at the pixel of its first point. With the correct
      index that would just be "nearest point wins"; the quirk additionally merges the last
      column of row r with the first column of row r + 1;
    * negative depths become 0.

    ``points``: ``[N, >=3]`` Velodyne points (x, y, z, ...), metres; reflectance is ignored.
    """
    w, h = calib.image_size
    p = calib.projection(cam)
    rect = np.eye(4)
    rect[:3, :3] = calib.R_rect_00
    p_velo_to_im = p @ rect @ calib.T_velo_to_cam                  # 3x4

    pts = np.asarray(points, dtype=np.float64)[:, :3]
    pts = pts[pts[:, 0] >= 0]
    homo = np.concatenate([pts, np.ones((len(pts), 1))], axis=1)
    im = homo @ p_velo_to_im.T
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.round(im[:, 0] / im[:, 2]) - 1
        v = np.round(im[:, 1] / im[:, 2]) - 1
    z = pts[:, 0] if vel_depth else im[:, 2]
    keep = (u >= 0) & (v >= 0) & (u < w) & (v < h)
    u, v, z = u[keep].astype(np.int64), v[keep].astype(np.int64), z[keep]

    depth = np.zeros((h, w), dtype=np.float64)
    if len(z):
        # Last point per pixel (explicitly, rather than relying on numpy's unspecified order
        # of duplicate fancy-index assignment).
        lin = v * w + u
        rev_first = np.unique(lin[::-1], return_index=True)[1]
        last = len(lin) - 1 - rev_first
        depth[v[last], u[last]] = z[last]
        # The reference duplicate pass, with its off-by-one linear index.
        q = v * (w - 1) + u - 1
        order = np.argsort(q, kind="stable")
        qs = q[order]
        starts = np.flatnonzero(np.r_[True, qs[1:] != qs[:-1]])
        counts = np.diff(np.r_[starts, len(qs)])
        mins = np.minimum.reduceat(z[order], starts)
        dup = counts > 1
        first = order[starts[dup]]                 # stable sort: first point of each group
        depth[v[first], u[first]] = mins[dup]
    depth[depth < 0] = 0
    return depth.astype(np.float32)


def gt_depth(root: str | os.PathLike, entry: SplitEntry, corrected: bool = False) -> np.ndarray:
    """GT depth map of a raw split entry from its Velodyne scan (:func:`velodyne_to_depth`).

    The camera follows the entry's side (``l`` -> image_02, as every Eigen test line is).
    ``corrected=True`` stores camera depth instead of the published lidar-x quirk.
    """
    if entry.is_odometry:
        raise ValueError(f"{entry}: GT depth needs a raw-dataset entry, not an odometry one")
    calib = load_raw_calibration(Path(root) / entry.date)
    pts = read_velodyne(velodyne_path(root, entry.date, entry.drive, entry.frame))
    return velodyne_to_depth(calib, pts, cam=entry.camera, vel_depth=not corrected)


# ------------------------------------------------------------------------------------------
# Raw dataset: split entries resolved to stereo-video samples
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RawSample:
    """A training sample: frames t, t'_1..t'_S of both colour cameras of one drive."""
    entry: SplitEntry
    left: tuple[Path, ...]         # image_02 at t, t'_1, ..., t'_S
    right: tuple[Path, ...]        # image_03, same frames
    calib: RawCalibration

    @property
    def baseline_m(self) -> float:
        return self.calib.baseline_m

    def intrinsics_at(self, width: int, height: int) -> np.ndarray:
        """GT (fx, fy, x0, y0) of image_02 at a working resolution (``RawCalibration``)."""
        return self.calib.intrinsics_at(width, height)


def _list_frames(folder: Path) -> dict[int, Path]:
    """frame number -> image path of one ``image_0X/data`` folder (.png preferred)."""
    frames: dict[int, Path] = {}
    with os.scandir(folder) as it:
        for e in it:
            stem, ext = os.path.splitext(e.name)
            if ext.lower() in IMAGE_EXTS and stem.isdigit():
                n = int(stem)
                if n not in frames or ext.lower() == ".png":
                    frames[n] = Path(e.path)
    return frames


class RawDataset:
    """Samples of a KITTI raw root for a split list, with their calibration.

    Every split line becomes one sample holding image_02 and image_03 at the target frame t
    and at each ``t + offset`` of ``src_offsets`` (same drive). Resolution is done once,
    from one directory listing per camera folder:

    * Lines are deduplicated by (date, drive, frame), keeping the first: stereo training
      uses both cameras of every sample anyway, so the split's side column only matters for
      evaluation (where :func:`gt_depth` honours it).
    * Samples whose temporal neighbours do not exist (drive boundaries) are dropped and
      counted in ``stats['missing_neighbours']`` (logged as a warning with the count).
    * A missing date/drive folder or target image is an error naming it; with
      ``skip_unreadable=True`` the sample is skipped and counted under
      ``stats['skipped']`` instead, and a warning says how many. Nothing is dropped silently.

    Calibration is loaded once per date. ``stats`` also holds ``lines`` and ``duplicates``.
    """

    def __init__(self, root: str | os.PathLike, split_entries: Iterable[SplitEntry] | str | os.PathLike,
                 src_offsets: Sequence[int] = (-1, 1), skip_unreadable: bool = False):
        self.root = Path(root)
        if not self.root.is_dir():
            raise KittiFileNotFoundError(f"KITTI raw root {self.root} does not exist")
        if isinstance(split_entries, (str, os.PathLike)):
            split_entries = read_split(split_entries)
        self.src_offsets = tuple(int(o) for o in src_offsets)
        if 0 in self.src_offsets:
            raise ValueError("src_offsets must not contain 0 (frame 0 of a sample is t itself)")
        self.skip_unreadable = bool(skip_unreadable)
        self.stats: dict = {"lines": 0, "duplicates": 0, "missing_neighbours": 0, "skipped": {}}
        self.skipped: list[tuple[str, str]] = []        # (what, reason) for each skipped sample
        self._calib: dict[str, RawCalibration] = {}
        self._frames: dict[Path, dict[int, Path]] = {}
        self.samples: list[RawSample] = []

        seen: set[tuple[str, str, int]] = set()
        for entry in split_entries:
            self.stats["lines"] += 1
            key = (entry.date, entry.drive, entry.frame)
            if key in seen:
                self.stats["duplicates"] += 1
                continue
            seen.add(key)
            if entry.is_odometry:
                raise ValueError(f"split entry {entry} is an odometry line; use OdometrySequence")
            try:
                sample = self._resolve(entry)
            except KittiFileNotFoundError as e:
                if not self.skip_unreadable:
                    raise
                self._skip(f"{entry.date}/{entry.drive} {entry.frame}", "missing", str(e))
                continue
            if sample is None:
                self.stats["missing_neighbours"] += 1
            else:
                self.samples.append(sample)
        if self.stats["missing_neighbours"]:
            log.warning("%s: dropped %d of %d samples whose neighbours %s do not exist",
                     self.root, self.stats["missing_neighbours"], self.stats["lines"], self.src_offsets)
        self._report_skips("resolving the split")

    # -- resolution ----------------------------------------------------------------------
    def calibration(self, date: str) -> RawCalibration:
        if date not in self._calib:
            self._calib[date] = load_raw_calibration(self.root / date)
        return self._calib[date]

    def _frames_of(self, date: str, drive: str, camera: int) -> dict[int, Path]:
        folder = self.root / date / drive / f"image_{camera:02d}" / "data"
        if folder not in self._frames:
            if not folder.is_dir():
                missing = next(p for p in (self.root / date, self.root / date / drive,
                                           folder.parent, folder) if not p.is_dir())
                raise KittiFileNotFoundError(f"folder {missing} does not exist")
            self._frames[folder] = _list_frames(folder)
        return self._frames[folder]

    def _resolve(self, entry: SplitEntry) -> RawSample | None:
        left = self._frames_of(entry.date, entry.drive, 2)
        right = self._frames_of(entry.date, entry.drive, 3)
        for cam, frames in ((2, left), (3, right)):
            if entry.frame not in frames:
                raise KittiFileNotFoundError(
                    f"image {image_path(self.root, entry.date, entry.drive, cam, entry.frame)} does not exist")
        ids = [entry.frame] + [entry.frame + o for o in self.src_offsets]
        if not all(i in left and i in right for i in ids):
            return None
        calib = self.calibration(entry.date)
        return RawSample(entry, tuple(left[i] for i in ids), tuple(right[i] for i in ids), calib)

    def _skip(self, what: str, reason: str, detail: str) -> None:
        self.stats["skipped"][reason] = self.stats["skipped"].get(reason, 0) + 1
        self.skipped.append((what, detail))

    def _report_skips(self, when: str) -> None:
        n = sum(self.stats["skipped"].values())
        if n:
            log.warning("%s: skipped %d samples while %s (%s); first: %s", self.root, n, when,
                        ", ".join(f"{k}: {v}" for k, v in self.stats["skipped"].items()),
                        self.skipped[0][1])

    # -- access --------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.samples)

    def __getitem__(self, i: int) -> RawSample:
        return self.samples[i]

    @property
    def num_frames(self) -> int:
        """F = 1 + number of source frames."""
        return 1 + len(self.src_offsets)

    def image_paths(self) -> list[Path]:
        """Every distinct image file the samples use, in first-use order."""
        return list(dict.fromkeys(p for s in self.samples for p in s.left + s.right))

    def validate(self, decode: bool = False) -> dict:
        """Open every image of every sample and check the sizes agree.

        Checks per file that it is a complete PNG/JPEG (IEND/EOI present) and, with
        ``decode=True``, that it decodes; per sample that left and right have the same size,
        that all frames share it, and that it equals the calibration's S_rect_02 size (which
        the GT intrinsics are scaled from). Without ``skip_unreadable`` the first problem
        raises (``ImageReadError`` / ``ImageSizeMismatchError`` naming the files); with it,
        bad samples are removed and counted in ``stats['skipped']`` with a warning. Returns
        ``{'checked': n_samples, 'skipped': {reason: count}}`` for this call.
        """
        sizes: dict[Path, tuple[int, int] | KittiDataError] = {}

        def size_of(p: Path):
            if p not in sizes:
                try:
                    sizes[p] = read_image(p).shape[1::-1] if decode else probe_image(p)
                except KittiDataError as e:
                    sizes[p] = e
            return sizes[p]

        before = dict(self.stats["skipped"])
        good = []
        for s in self.samples:
            try:
                self._check_sample(s, size_of)
            except (ImageReadError, KittiFileNotFoundError, ImageSizeMismatchError) as e:
                if not self.skip_unreadable:
                    raise
                reason = "size_mismatch" if isinstance(e, ImageSizeMismatchError) else "unreadable"
                self._skip(f"{s.entry.date}/{s.entry.drive} {s.entry.frame}", reason, str(e))
                continue
            good.append(s)
        checked = len(self.samples)
        self.samples = good
        self._report_skips("validating images")
        now = self.stats["skipped"]
        return {"checked": checked,
                "skipped": {k: now[k] - before.get(k, 0) for k in now if now[k] != before.get(k, 0)}}

    @staticmethod
    def _check_sample(s: RawSample, size_of) -> None:
        for p in s.left + s.right:
            r = size_of(p)
            if isinstance(r, Exception):
                raise r
        lsz, rsz = size_of(s.left[0]), size_of(s.right[0])
        if lsz != rsz:
            raise ImageSizeMismatchError(
                f"left/right size mismatch: {s.left[0]} is {lsz[0]}x{lsz[1]} but "
                f"{s.right[0]} is {rsz[0]}x{rsz[1]}")
        for p in s.left[1:] + s.right[1:]:
            if size_of(p) != lsz:
                sz = size_of(p)
                raise ImageSizeMismatchError(
                    f"frame size mismatch: {p} is {sz[0]}x{sz[1]} but {s.left[0]} is {lsz[0]}x{lsz[1]}")
        if tuple(lsz) != tuple(s.calib.image_size):
            cw, ch = s.calib.image_size
            raise ImageSizeMismatchError(
                f"{s.left[0]} is {lsz[0]}x{lsz[1]} but S_rect_02 in "
                f"{s.calib.date_dir / CAM_TO_CAM if s.calib.date_dir else 'the calibration'} says {cw}x{ch}")


# ------------------------------------------------------------------------------------------
# Odometry
# ------------------------------------------------------------------------------------------
def read_poses(path: str | os.PathLike) -> np.ndarray:
    """KITTI pose file (12 numbers a line: the top 3x4 of a camera-to-world matrix) as
    ``float64 [N, 4, 4]``; translations in metres."""
    path = Path(path)
    if not path.is_file():
        raise KittiFileNotFoundError(f"pose file {path} does not exist")
    lines = _text_lines(path)
    while lines and not lines[-1].strip():
        lines.pop()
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


# ------------------------------------------------------------------------------------------
# Timestamps
# ------------------------------------------------------------------------------------------
def read_timestamps(path: str | os.PathLike) -> np.ndarray:
    """Raw ``timestamps.txt`` (``2011-09-26 13:02:25.964389445`` a line) as ``float64 [N]``
    seconds since the Unix epoch.

    The clock time is read as UTC (KITTI recorded local time; only differences matter).
    The nanosecond fraction is parsed separately because ``datetime`` stops at
    microseconds; float64 keeps ~0.2 us at today's epoch values.
    """
    path = Path(path)
    if not path.is_file():
        raise KittiFileNotFoundError(f"timestamp file {path} does not exist")
    lines = _text_lines(path)
    while lines and not lines[-1].strip():
        lines.pop()
    out = np.empty(len(lines), dtype=np.float64)
    for i, line in enumerate(lines):
        s = line.strip()
        whole, _, frac = s.partition(".")
        try:
            t = _dt.datetime.strptime(whole, "%Y-%m-%d %H:%M:%S").replace(tzinfo=_dt.timezone.utc)
            if frac and not frac.isdigit():
                raise ValueError(frac)
        except ValueError:
            raise KittiFormatError(f"{path}:{i + 1}: expected 'YYYY-MM-DD hh:mm:ss.fffffffff', "
                                   f"got {line!r}") from None
        out[i] = t.timestamp() + (int(frac) / 10 ** len(frac) if frac else 0.0)
    return out
