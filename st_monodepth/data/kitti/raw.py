"""A KITTI raw root as training samples (target frame, sources, stereo pair, calibration)."""
from __future__ import annotations

import logging
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np

from .calibration import CAM_TO_CAM, RawCalibration, load_raw_calibration
from .errors import ImageReadError, ImageSizeMismatchError, KittiDataError, KittiFileNotFoundError
from .files import IMAGE_EXTS, image_path, probe_image, read_image
from .splits import SplitEntry, read_split


log = logging.getLogger(__name__)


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
