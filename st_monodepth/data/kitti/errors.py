"""The readers' errors: each names the file (and key or line) at fault."""
from __future__ import annotations

from pathlib import Path


from ...errors import STError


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


def _record_lines(path: Path, what: str) -> list[str]:
    """The lines of a one-record-a-line file (``what``: "pose file", ...) without trailing
    blank lines; a missing file is a :class:`KittiFileNotFoundError` naming it."""
    if not path.is_file():
        raise KittiFileNotFoundError(f"{what} {path} does not exist")
    lines = _text_lines(path)
    while lines and not lines[-1].strip():
        lines.pop()
    return lines
