"""The project's exception base and the errors of the run folder.

Every error a user can fix from its message alone derives from :class:`STError`; the command
lines (``cli.run_main``) print those as one line and let anything else keep its traceback,
because anything else is a bug. Modules keep their own subclasses (``ConfigError``,
``KittiDataError``, ``ModelError``, ...) next to the code that raises them; the ones below
are shared by several modules (the run folder, checkpoints, writes, user inputs).
"""
from __future__ import annotations

import errno


class STError(Exception):
    """Base of every expected, user-fixable error of st_monodepth."""


class RunDirError(STError, ValueError):
    """A run folder lacks a file it needs, or one of its files is unreadable (names it)."""


class CheckpointError(STError, RuntimeError):
    """No checkpoint of a run can be restored; the message names each file and its problem."""


class InputError(STError, ValueError):
    """An input (video, image folder, image, frame) that cannot be used as given."""


class DiskFullError(STError, OSError):
    """A write failed because the disk (or quota) is full; names what was being written and
    what is still valid."""


def is_disk_full(exc: BaseException) -> bool:
    """True for ENOSPC / EDQUOT, raised by Python or reported inside a TensorFlow error."""
    if isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT):
        return True
    text = str(exc).lower()
    return "no space left on device" in text or "disk quota exceeded" in text
