"""Paths and readers of one frame's files: images, Velodyne scans, ground-truth depth."""
from __future__ import annotations

import os
import struct
from pathlib import Path

import cv2
import numpy as np

from .calibration import RawCalibration, load_raw_calibration
from .errors import ImageReadError, KittiFileNotFoundError, KittiFormatError
from .splits import SplitEntry


IMAGE_EXTS = (".png", ".jpg")           # monodepth's training copies are JPEG conversions

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
_PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"    # zero-length IEND chunk incl. its CRC
_JPEG_SOI = b"\xff\xd8"
_JPEG_EOI = b"\xff\xd9"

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
