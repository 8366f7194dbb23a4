"""Finding and restoring a run's checkpoints when some of them are damaged.

``tf.train.CheckpointManager`` trusts its state file (``checkpoints/checkpoint``): a deleted
or garbled state file makes ``latest_checkpoint`` None and a resume would start from scratch,
and a truncated ``ckpt-N`` file surfaces as a raw ``DataLossError`` traceback. Here the
candidates are the ``ckpt-N.index`` files on disk (plus whatever the state file lists),
tried newest first; each one that fails is reported with its file and problem, and the
caller gets the newest one that restored, or a :class:`CheckpointError` listing them all.
"""
from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Callable

from .errors import CheckpointError

_NUMBERED = re.compile(r"^(?P<prefix>.+)-(?P<n>\d+)\.index$")


def checkpoint_prefixes(directory: str | os.PathLike) -> list[str]:
    """Every ``PREFIX-N`` checkpoint in ``directory`` that has an index file, oldest first."""
    directory = Path(directory)
    if not directory.is_dir():
        return []
    found = []
    for p in directory.iterdir():
        m = _NUMBERED.match(p.name)
        if m:
            found.append((int(m["n"]), str(directory / p.name[:-len(".index")])))
    return [prefix for _, prefix in sorted(found)]


def checkpoint_step(prefix: str | os.PathLike) -> int:
    """The training step N of a ``PREFIX-N`` checkpoint prefix."""
    return int(str(prefix).rsplit("-", 1)[-1])


def has_checkpoint_files(directory: str | os.PathLike) -> bool:
    """True if anything checkpoint-like is there (even without an index), so that a folder
    whose checkpoints are all damaged is never mistaken for a fresh one."""
    directory = Path(directory)
    return directory.is_dir() and any(p.name.startswith("ckpt") or p.name == "checkpoint"
                                      for p in directory.iterdir())


def _problem(exc: BaseException) -> str:
    """The first line of a TF / checkpoint error: what is wrong, without the C++ stack."""
    text = str(exc).strip().splitlines()
    first = text[0] if text else type(exc).__name__
    return f"{type(exc).__name__}: {first[:300]}"


def make_manager(checkpoint, directory: str | os.PathLike, max_to_keep: int,
                 report: Callable[[str], None] = print):
    """``tf.train.CheckpointManager`` over ``directory``, with its state file rebuilt from the
    ``ckpt-N.index`` files when it is missing or unreadable (the manager itself fails on a
    garbled one with a UnicodeDecodeError, and forgets every checkpoint without one)."""
    import tensorflow as tf
    directory = Path(directory)
    state = directory / "checkpoint"
    prefixes = checkpoint_prefixes(directory)
    try:
        manager = tf.train.CheckpointManager(checkpoint, str(directory), max_to_keep=max_to_keep)
        if manager.checkpoints or not prefixes:
            return manager
        problem = "missing" if not state.exists() else "lists no checkpoint"
    except Exception as e:   # noqa: BLE001 - a garbled text proto fails in many ways
        problem = f"unreadable ({_problem(e)})"
    report(f"warning: checkpoint state file {state} is {problem}; rebuilt from "
           f"{', '.join(Path(p).name for p in prefixes) or 'no ckpt-N files'}")
    state.unlink(missing_ok=True)
    if prefixes:
        tf.compat.v1.train.update_checkpoint_state(str(directory), prefixes[-1], prefixes)
    return tf.train.CheckpointManager(checkpoint, str(directory), max_to_keep=max_to_keep)


def quarantine(prefix: str) -> Path:
    """Move a damaged checkpoint's files into ``checkpoints/damaged/`` (kept as evidence, out
    of the way of the step that will rewrite that number)."""
    prefix_path = Path(prefix)
    dest = prefix_path.parent / "damaged"
    dest.mkdir(exist_ok=True)
    for f in prefix_path.parent.glob(prefix_path.name + ".*"):
        os.replace(f, dest / f.name)
    return dest


def restore_newest_good(checkpoint, directory: str | os.PathLike, *, partial: bool = False,
                        report: Callable[[str], None] = print,
                        move_damaged: bool = False) -> str | None:
    """Restore the newest checkpoint of ``directory`` that loads into ``checkpoint``.

    ``partial``: the checkpoint may hold more objects than ``checkpoint`` (export and
    evaluation restore the model only); otherwise every object of ``checkpoint`` must be
    matched. Returns the restored prefix, None if the folder holds no checkpoint at all.
    Each damaged checkpoint skipped on the way is ``report``-ed (and, with ``move_damaged``,
    moved aside by :func:`quarantine`); if none restores, raises :class:`CheckpointError`
    naming every file tried and its problem, and moves nothing.
    """
    candidates = checkpoint_prefixes(directory)
    if not candidates:
        if has_checkpoint_files(directory):
            raise CheckpointError(f"{directory} holds checkpoint files but no readable "
                                  "ckpt-N.index; refusing to start over from step 0")
        return None
    problems, damaged = [], []
    for prefix in reversed(candidates):
        status = None
        try:
            status = checkpoint.restore(prefix)
            if partial:
                status.expect_partial()
            else:
                status.assert_existing_objects_matched()
        except Exception as e:   # noqa: BLE001 - TF's reader also raises IndexError etc.
            if status is not None:
                status.expect_partial()   # no second complaint when it is garbage-collected
            problems.append(f"{prefix}: {_problem(e)}")
            damaged.append(prefix)
            continue
        for p in problems:
            report(f"warning: damaged checkpoint skipped, {p}")
        if move_damaged:
            for d in damaged:
                report(f"moved {d} into {quarantine(d)}")
        if problems:
            report(f"resuming from the previous good checkpoint {prefix}")
        return prefix
    raise CheckpointError("no checkpoint in {} can be restored (it is damaged or belongs to "
                          "another architecture or config):\n  {}".format(
                              directory, "\n  ".join(problems)))
