"""monodepth2's split lists (``date/drive frame side`` a line)."""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

from .errors import SplitFormatError, _record_lines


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
    lines = _record_lines(path, "split file")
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
