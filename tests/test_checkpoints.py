"""Restoring past damaged checkpoints (st_monodepth/checkpoints.py)."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tensorflow as tf

from st_monodepth.checkpoints import (checkpoint_prefixes, checkpoint_step, make_manager,
                                      restore_newest_good)
from st_monodepth.errors import CheckpointError


def _three_checkpoints(directory: Path):
    value = tf.Variable(np.arange(1000, dtype=np.float32))
    ckpt = tf.train.Checkpoint(value=value)
    manager = tf.train.CheckpointManager(ckpt, str(directory), max_to_keep=5)
    for n in (1, 2, 3):
        value.assign_add(tf.ones([1000]))
        manager.save(checkpoint_number=n)
    return ckpt, value


def test_checkpoint_prefixes_are_oldest_first_with_their_steps(tmp_path):
    _three_checkpoints(tmp_path)
    prefixes = checkpoint_prefixes(tmp_path)
    assert [checkpoint_step(p) for p in prefixes] == [1, 2, 3]
    assert checkpoint_step(tmp_path / "ckpt-1800") == 1800


def test_a_damaged_newest_checkpoint_falls_back_and_says_so(tmp_path):
    ckpt, value = _three_checkpoints(tmp_path)
    data = next(tmp_path.glob("ckpt-3.data-*"))
    data.write_bytes(data.read_bytes()[:100])
    said = []
    assert restore_newest_good(ckpt, tmp_path, report=said.append, move_damaged=True).endswith("ckpt-2")
    assert float(value[0]) == 2.0
    assert "ckpt-3" in said[0] and "previous good checkpoint" in said[-1]
    assert (tmp_path / "damaged" / data.name).exists() and not data.exists()


def test_no_restorable_checkpoint_is_refused_naming_each_file(tmp_path):
    ckpt, _ = _three_checkpoints(tmp_path)
    for data in tmp_path.glob("ckpt-*.data-*"):
        data.write_bytes(b"")
    with pytest.raises(CheckpointError) as e:
        restore_newest_good(ckpt, tmp_path, report=lambda m: None)
    assert all(f"ckpt-{n}" in str(e.value) for n in (1, 2, 3)) and "Traceback" not in str(e.value)
    for index in tmp_path.glob("*.index"):
        index.unlink()
    with pytest.raises(CheckpointError, match="refusing to start over"):
        restore_newest_good(ckpt, tmp_path, report=lambda m: None)


def test_a_garbled_state_file_is_rebuilt_from_the_checkpoint_files(tmp_path):
    ckpt, _ = _three_checkpoints(tmp_path)
    (tmp_path / "checkpoint").write_bytes(b"\xff\x00 garbage {")
    said = []
    manager = make_manager(ckpt, tmp_path, 5, report=said.append)
    assert manager.latest_checkpoint.endswith("ckpt-3") and "unreadable" in said[0]


