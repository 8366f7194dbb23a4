"""Reliability under faults and bad input: the short form (seconds) of experiments/reliability.py,
plus the whole suite in its quick form (slow). The full soak is `make reliability`."""
from __future__ import annotations

import errno
import json
import sys
from pathlib import Path

import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import rundir
from st_monodepth.checkpoints import make_manager, restore_newest_good
from st_monodepth.config import Config, ConfigError
from st_monodepth.errors import CheckpointError, DiskFullError, InputError, RunDirError

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "experiments"))


def _enospc(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


# -- the run folder's files -------------------------------------------------------------------
def test_read_jsonl_drops_a_torn_last_line_and_refuses_a_torn_middle(tmp_path):
    path = tmp_path / "metrics.jsonl"
    path.write_text('{"step": 1}\n{"step": 2}\n{"st')
    assert rundir.read_jsonl(path) == [{"step": 1}, {"step": 2}]
    path.write_text('{"step": 1}\n{"st\n{"step": 3}\n')
    with pytest.raises(RunDirError, match=r"metrics.jsonl:2"):
        rundir.read_jsonl(path)


def test_append_that_hits_a_full_disk_leaves_only_whole_lines(tmp_path):
    path = tmp_path / "metrics.jsonl"

    class HalfWrite:
        def __init__(self, f):
            self.f = f

        def write(self, text):
            self.f.write(text[:4])
            self.f.flush()
            _enospc()

        def __getattr__(self, name):
            return getattr(self.f, name)

    with open(path, "a") as f:
        rundir.append_jsonl(f, {"step": 1}, path)
        with pytest.raises(DiskFullError, match="disk full while appending step 2"):
            rundir.append_jsonl(HalfWrite(f), {"step": 2}, path)
    assert path.read_text() == '{"step": 1}\n'


def test_atomic_write_on_a_full_disk_keeps_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "data_info.json"
    rundir.atomic_write_text(path, "old")
    monkeypatch.setattr(rundir.os, "replace", _enospc)
    with pytest.raises(DiskFullError, match="disk full while writing .*data_info.json"):
        rundir.atomic_write_text(path, "new")
    assert path.read_text() == "old" and [p.name for p in tmp_path.iterdir()] == [path.name]


def test_staged_dir_replaces_whole_or_not_at_all(tmp_path):
    out = tmp_path / "model"
    with rundir.staged_dir(out) as stage:
        (stage / "a").write_text("1")
    with pytest.raises(DiskFullError, match="previous version is unchanged"):
        with rundir.staged_dir(out) as stage:
            (stage / "a").write_text("2")
            _enospc()
    assert (out / "a").read_text() == "1" and sorted(p.name for p in tmp_path.iterdir()) == ["model"]
    # A kill between the two renames leaves only .model.old: the next attempt puts it back.
    out.rename(tmp_path / ".model.old")
    with pytest.raises(RuntimeError):
        with rundir.staged_dir(out):
            raise RuntimeError("killed")
    assert (out / "a").read_text() == "1"


def test_rundir_names_the_file_it_cannot_use(tmp_path):
    run = rundir.RunDir(tmp_path)
    with pytest.raises(RunDirError, match="config.yaml is missing"):
        run.load_config()
    with pytest.raises(RunDirError, match="data_info.json is missing"):
        run.baseline_m()
    run.data_info.write_text("{not json")
    with pytest.raises(RunDirError, match="data_info.json is not valid JSON"):
        run.read_data_info()
    run.write_data_info({"split": "x"})
    with pytest.raises(RunDirError, match="no numeric baseline_m"):
        run.baseline_m()


# -- checkpoints ------------------------------------------------------------------------------
def _three_checkpoints(directory: Path):
    value = tf.Variable(np.arange(1000, dtype=np.float32))
    ckpt = tf.train.Checkpoint(value=value)
    manager = tf.train.CheckpointManager(ckpt, str(directory), max_to_keep=5)
    for n in (1, 2, 3):
        value.assign_add(tf.ones([1000]))
        manager.save(checkpoint_number=n)
    return ckpt, value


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


# -- non-finite values ------------------------------------------------------------------------
def test_on_nonfinite_is_checked_at_load():
    assert Config().override(["train.on_nonfinite=skip"]).train.on_nonfinite == "skip"
    with pytest.raises(ConfigError, match=r"train.on_nonfinite: must be one of \['stop', 'skip'\]"):
        Config().override(["train.on_nonfinite=ignore"])


def test_export_refuses_non_finite_weights(tmp_path):
    from reliability_runs import tiny_config
    from st_monodepth.export import ExportError, export_model
    from st_monodepth.model import build_model
    cfg = tiny_config()
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=0)
    model.weights[3].assign(np.full(model.weights[3].shape, np.inf, np.float32))
    with pytest.raises(ExportError, match="non-finite"):
        export_model(model, tmp_path / "m", 0.5, [100.0, 100, 64, 16], 32, 128)
    assert not (tmp_path / "m").exists()


# -- bad input --------------------------------------------------------------------------------
def test_fuzzed_parsers_short_form():
    from reliability_fuzz import check_fuzz
    result = check_fuzz(30)
    assert result["cases"] >= 270
    assert result["crashes"] == 0, json.dumps(result["targets"], indent=1)


def test_a_video_with_an_undecodable_frame_is_reported(tmp_path):
    from reliability_inputs import _video_with_bad_frame
    from st_monodepth.inference import FrameSource
    src = FrameSource.open(_video_with_bad_frame(tmp_path / "bad.avi"))
    frames = []
    with pytest.raises(InputError, match=r"bad.avi: frame 2 of 6 cannot be decoded"):
        for f in src.frames():
            frames.append(f)
    assert len(frames) == 2


# -- the whole suite --------------------------------------------------------------------------
@pytest.mark.slow
def test_reliability_suite_quick_form(tmp_path):
    import reliability
    assert reliability.main(["--quick", "--out", str(tmp_path), "--work", str(tmp_path / "w")]) == 0
    r = json.loads((tmp_path / "reliability.json").read_text())
    assert r["steps_lost"] == 0 and r["steps_repeated"] == 0 and r["fuzz_crashes"] == 0
    assert "| 1. kill soak" in (tmp_path / "reliability.md").read_text()
