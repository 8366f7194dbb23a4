"""The layout of a training run's folder, written down once.

A run folder holds::

    RUN/config.yaml          the resolved Config (written atomically); for
                             model.intrinsics_head=per_sequence its model.calibration_dates is
                             the date -> learned-K table (row i = date i)
    RUN/data_info.json       training data facts: root, split, sample count, mean baseline,
                             and the precision train.precision resolved to
    RUN/checkpoints/         tf.train.CheckpointManager's ckpt-N files and its state file
    RUN/metrics.jsonl        one JSON object per logged training step
    RUN/val_metrics.jsonl    one JSON object per validation
    RUN/observability.json   the observability verdict of the learned intrinsics
    RUN/tensorboard/         TensorBoard events

Every module that reads or writes one of these goes through :class:`RunDir`, so a missing or
unreadable file is reported the same way everywhere: a :class:`RunDirError` naming the file.
The small file helpers here (atomic text writes, JSON-lines append and read) are what makes
the folder survive a SIGKILL or a full disk: a file is either the old or the new version,
and a line torn by a kill in the middle of an append is recognised as such.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any, Iterator

from .errors import DiskFullError, RunDirError, is_disk_full
from .observability import REPORT_FILE


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename, so that a reader (or a
    resume after a kill) sees the old content or the new one, never half of it."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        tmp.unlink(missing_ok=True)
        if is_disk_full(e):
            raise DiskFullError(e.errno, f"disk full while writing {path}; the previous "
                                         "version of it (if any) is unchanged") from e
        raise


@contextlib.contextmanager
def staged_file(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary name beside ``path`` for a writer that takes a path (OpenCV, evo,
    matplotlib); it becomes ``path`` by a rename only if the writer returns."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as e:
        tmp.unlink(missing_ok=True)
        if isinstance(e, Exception) and is_disk_full(e):
            raise DiskFullError(28, f"disk full while writing {path}") from None
        raise


@contextlib.contextmanager
def staged_dir(out_dir: str | os.PathLike, what: str = "output") -> Iterator[Path]:
    """Build a directory beside ``out_dir`` and put it in place only when complete.

    Yields the staging folder (``.NAME.partial`` next to ``out_dir``). On success a previous
    ``out_dir`` is replaced; on any failure (a kill, a full disk) ``out_dir`` is untouched and
    the staging folder is removed (or, after a kill, removed by the next attempt).
    """
    out_dir = Path(out_dir)
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    stage = out_dir.with_name(f".{out_dir.name}.partial")
    old = out_dir.with_name(f".{out_dir.name}.old")
    if old.exists() and not out_dir.exists():
        os.replace(old, out_dir)   # a kill between the two renames below: undo the first
    shutil.rmtree(old, ignore_errors=True)
    shutil.rmtree(stage, ignore_errors=True)
    stage.mkdir()
    try:
        yield stage
    except BaseException as e:
        shutil.rmtree(stage, ignore_errors=True)
        if isinstance(e, Exception) and is_disk_full(e):
            kept = "its previous version is unchanged" if out_dir.exists() else "nothing was kept"
            raise DiskFullError(28, f"disk full while writing the {what} {out_dir}; {kept}") from None
        raise
    if out_dir.exists():
        os.replace(out_dir, old)
    os.replace(stage, out_dir)
    shutil.rmtree(old, ignore_errors=True)


def append_jsonl(f: IO[str], record: dict[str, Any], path: str | os.PathLike) -> None:
    """Append one record as one line and flush it. A write that fails half-way (disk full)
    is cut back to the last complete line, so the log never keeps a torn record."""
    line = json.dumps(record) + "\n"
    start = f.tell()
    try:
        f.write(line)
        f.flush()
    except OSError as e:
        try:
            f.truncate(start)
        except OSError:
            pass   # a torn tail is still recognised by read_jsonl
        if is_disk_full(e):
            raise DiskFullError(e.errno, f"disk full while appending step {record.get('step')} "
                                         f"to {path}") from e
        raise


def read_jsonl(path: str | os.PathLike) -> list[dict]:
    """The records of a JSON-lines file ([] if it does not exist).

    A last line without its newline that does not parse is the trace of a kill during an
    append and is dropped; any other unparsable line is a :class:`RunDirError` naming the
    file and line.
    """
    path = Path(path)
    if not path.exists():
        return []
    text = path.read_text()
    lines = text.split("\n")
    records = []
    for lineno, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError as e:
            torn_tail = lineno == len(lines) and not text.endswith("\n")
            if torn_tail:
                break
            raise RunDirError(f"{path}:{lineno}: not a JSON record ({e.msg})") from None
    return records


@dataclass(frozen=True)
class RunDir:
    """A training run's folder; the paths of its files and the checked readers of them."""
    path: Path

    def __init__(self, path: str | os.PathLike):
        object.__setattr__(self, "path", Path(path))

    def __str__(self) -> str:
        return str(self.path)

    @property
    def config(self) -> Path:
        return self.path / "config.yaml"

    @property
    def data_info(self) -> Path:
        return self.path / "data_info.json"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def metrics(self) -> Path:
        return self.path / "metrics.jsonl"

    @property
    def val_metrics(self) -> Path:
        return self.path / "val_metrics.jsonl"

    @property
    def observability(self) -> Path:
        return self.path / REPORT_FILE

    @property
    def tensorboard(self) -> Path:
        return self.path / "tensorboard"

    def create(self) -> "RunDir":
        self.path.mkdir(parents=True, exist_ok=True)
        return self

    def is_run(self) -> bool:
        return self.config.is_file()

    def load_config(self):
        """The run's resolved ``Config``."""
        from .config import Config
        if not self.config.is_file():
            raise RunDirError(f"{self.path} is not a training run: {self.config} is missing")
        return Config.load(self.config)

    def read_data_info(self) -> dict[str, Any]:
        if not self.data_info.is_file():
            raise RunDirError(f"{self.data_info} is missing (written by the trainer when it "
                              "starts on a dataset)")
        try:
            info = json.loads(self.data_info.read_text())
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise RunDirError(f"{self.data_info} is not valid JSON: {e}") from None
        if not isinstance(info, dict):
            raise RunDirError(f"{self.data_info} must hold a JSON object, got {type(info).__name__}")
        return info

    def write_data_info(self, info: dict[str, Any]) -> None:
        atomic_write_text(self.data_info, json.dumps(info, indent=2))

    def baseline_m(self) -> float:
        """The stereo baseline (m) the run trained with."""
        info = self.read_data_info()
        try:
            return float(info["baseline_m"])
        except (KeyError, TypeError, ValueError):
            raise RunDirError(f"{self.data_info} has no numeric baseline_m; pass the stereo "
                              "baseline explicitly") from None
