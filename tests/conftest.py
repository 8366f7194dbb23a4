"""Shared fixtures: the genuine KITTI files in ../shared/kitti, and tiny fake KITTI raw roots.

The real files are read in place (never copied into the repository): from ``$ST_KITTI_SHARED``
or ``<repo>/../shared/kitti``; tests that need them skip cleanly when they are absent.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np
import pytest

# Quieter TensorFlow start-up in test logs.
os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def kitti_shared_dir() -> Path:
    env = os.environ.get("ST_KITTI_SHARED")
    return Path(env) if env else Path(__file__).resolve().parents[2] / "shared" / "kitti"


@pytest.fixture(scope="session")
def kitti_shared() -> Path:
    """Root of the genuine KITTI test material (raw/, splits/, odometry/)."""
    d = kitti_shared_dir()
    if not (d / "raw").is_dir():
        pytest.skip(f"real KITTI test files not found at {d} (set ST_KITTI_SHARED)")
    return d


# ------------------------------------------------------------------------------------------
# Fake raw roots
# ------------------------------------------------------------------------------------------
def format_calib_line(key: str, values) -> str:
    """One line as the official files write it: ``KEY: 7.215377e+02 0.000000e+00 ...``."""
    return f"{key}: " + " ".join(f"{v:e}" for v in np.ravel(values))


def write_raw_calibration(date_dir: Path, width: int, height: int, fx: float, fy: float,
                          cx: float, cy: float, baseline_m: float, x2_m: float = -0.06,
                          drop_key: str | None = None) -> None:
    """Write calib_cam_to_cam.txt / calib_velo_to_cam.txt in the real format.

    Camera 2 sits at ``x2_m`` along x (P[0,3] = -fx * x2), camera 3 at ``x2_m + baseline``.
    ``drop_key`` leaves one key out (for error-path tests).
    """
    date_dir.mkdir(parents=True, exist_ok=True)
    k = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], float)

    def proj(x_m):
        p = np.zeros((3, 4))
        p[:, :3] = k
        p[0, 3] = -fx * x_m
        return p

    r_rect = np.array([[0.9999239, 0.0098378, -0.0074450],    # the real 2011_09_26 value
                       [-0.0098698, 0.9999421, -0.0042785],
                       [0.0074025, 0.0043516, 0.9999631]])
    c2c = [("calib_time", None), ("corner_dist", [0.0995]),
           ("S_rect_00", [width, height]), ("R_rect_00", r_rect), ("P_rect_00", proj(0.0)),
           ("S_rect_02", [width, height]), ("R_rect_02", np.eye(3)), ("P_rect_02", proj(x2_m)),
           ("S_rect_03", [width, height]), ("R_rect_03", np.eye(3)),
           ("P_rect_03", proj(x2_m + baseline_m))]
    lines = []
    for key, v in c2c:
        if key == drop_key:
            continue
        lines.append("calib_time: 09-Jan-2012 13:57:47" if v is None else format_calib_line(key, v))
    (date_dir / "calib_cam_to_cam.txt").write_text("\n".join(lines) + "\n")
    r_v2c = np.array([[7.533745e-03, -9.999714e-01, -6.166020e-04],
                      [1.480249e-02, 7.280733e-04, -9.998902e-01],
                      [9.998621e-01, 7.523790e-03, 1.480755e-02]])
    v2c = ["calib_time: 15-Mar-2012 11:37:16"]
    for key, v in (("R", r_v2c), ("T", [-4.069766e-03, -7.631618e-02, -2.717806e-01])):
        if key != drop_key:
            v2c.append(format_calib_line(key, v))
    v2c += ["delta_f: 0.000000e+00 0.000000e+00", "delta_c: 0.000000e+00 0.000000e+00"]
    (date_dir / "calib_velo_to_cam.txt").write_text("\n".join(v2c) + "\n")


def default_image(date: str, drive: str, camera: int, frame: int, width: int, height: int) -> np.ndarray:
    """A reproducible random RGB texture, different for every camera and frame."""
    key = [int(c) for c in (date + drive).encode()] + [camera, frame]
    rng = np.random.default_rng(key)
    return rng.integers(0, 256, (height, width, 3), dtype=np.uint8)


def write_image(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)):
        raise OSError(f"could not write {path}")


@dataclass
class FakeRawRoot:
    root: Path
    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    baseline_m: float
    drives: dict[tuple[str, str], int]                    # (date, drive) -> number of frames
    entries: list = field(default_factory=list)           # SplitEntry for every frame

    def write_split(self, entries=None, name: str = "split.txt") -> Path:
        entries = self.entries if entries is None else entries
        path = self.root.parent / name
        path.write_text("".join(f"{e.date}/{e.drive} {e.frame:010d} {e.side}\n" for e in entries))
        return path

    def image(self, date: str, drive: str, camera: int, frame: int, ext: str = ".png") -> Path:
        return (self.root / date / drive / f"image_{camera:02d}" / "data" / f"{frame:010d}{ext}")


def _make_fake_raw_root(root: Path, drives: dict[tuple[str, str], int] | None = None,
                        width: int = 48, height: int = 16, fx: float | None = None,
                        fy: float | None = None, cx: float | None = None, cy: float | None = None,
                        baseline_m: float = 0.5327, ext: str = ".png",
                        image_fn: Callable[..., np.ndarray] | None = None) -> FakeRawRoot:
    from st_monodepth.data.kitti import SplitEntry
    drives = drives or {("2011_09_26", "2011_09_26_drive_0001_sync"): 5}
    fx = 0.58 * width if fx is None else fx
    fy = 1.92 * height if fy is None else fy
    cx = 0.49 * width if cx is None else cx
    cy = 0.46 * height if cy is None else cy
    image_fn = image_fn or default_image
    fake = FakeRawRoot(root, width, height, fx, fy, cx, cy, baseline_m, dict(drives))
    for date in sorted({d for d, _ in drives}):
        write_raw_calibration(root / date, width, height, fx, fy, cx, cy, baseline_m)
    for (date, drive), n in drives.items():
        for cam in (2, 3):
            stamps = []
            for i in range(n):
                write_image(fake.image(date, drive, cam, i, ext),
                            image_fn(date, drive, cam, i, width, height))
                stamps.append(f"{date.replace('_', '-')} 13:02:{25 + 0.1 * i:012.9f}")
            (root / date / drive / f"image_{cam:02d}" / "timestamps.txt").write_text("\n".join(stamps) + "\n")
        fake.entries += [SplitEntry(date, drive, i, "l") for i in range(n)]
    return fake


@pytest.fixture
def make_fake_raw_root(tmp_path) -> Callable[..., FakeRawRoot]:
    """Factory: ``make_fake_raw_root(name='raw', drives={(date, drive): n_frames}, width=48,
    height=16, ..., image_fn=fn(date, drive, camera, frame, width, height) -> RGB uint8)``
    writes a fake raw root (PNG images, calibration in the real text format)."""
    def make(name: str = "raw", **kw) -> FakeRawRoot:
        return _make_fake_raw_root(tmp_path / name, **kw)
    return make


@pytest.fixture
def fake_raw_root(make_fake_raw_root) -> FakeRawRoot:
    """One date, one drive of 5 frames, 48x16 random-texture PNGs."""
    return make_fake_raw_root()


@pytest.fixture
def bfloat16_policy():
    """Keras' global policy mixed_bfloat16 for one test, float32 again afterwards."""
    import keras
    keras.mixed_precision.set_global_policy("mixed_bfloat16")
    try:
        yield
    finally:
        keras.mixed_precision.set_global_policy("float32")


@pytest.fixture(scope="session")
def synthetic_root(tmp_path_factory) -> Path:
    """A tiny synthetic KITTI-layout root (3 drives of 10 frames at 128x32) for training runs."""
    from st_monodepth.data.synthetic import SyntheticConfig, generate
    out = tmp_path_factory.mktemp("synthetic")
    generate(out, SyntheticConfig(drives=3, frames=10, height=32, width=128, test_drives=1,
                                  val_drives=1, seed=3), log=None)
    return out
