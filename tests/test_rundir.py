"""RunDir and the run folder's kill- and disk-full-safe writes (st_monodepth/rundir.py)."""
from __future__ import annotations

import errno

import pytest

from st_monodepth import rundir
from st_monodepth.errors import DiskFullError, RunDirError


def _enospc(*_args, **_kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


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


