"""Raw ``timestamps.txt`` files."""
from __future__ import annotations

import datetime as _dt
import os
from pathlib import Path

import numpy as np

from .errors import KittiFormatError, _record_lines


def read_timestamps(path: str | os.PathLike) -> np.ndarray:
    """Raw ``timestamps.txt`` (``2011-09-26 13:02:25.964389445`` a line) as ``float64 [N]``
    seconds since the Unix epoch.

    The clock time is read as UTC (KITTI recorded local time; only differences matter).
    The nanosecond fraction is parsed separately because ``datetime`` stops at
    microseconds; float64 keeps ~0.2 us at today's epoch values.
    """
    path = Path(path)
    lines = _record_lines(path, "timestamp file")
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
