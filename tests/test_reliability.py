"""Reliability under faults and bad input: the short form (seconds) of experiments/reliability.py,
plus the whole suite in its quick form (slow). The full soak is `make reliability`."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from st_monodepth.config import Config, ConfigError
from st_monodepth.errors import InputError

REPO = Path(__file__).resolve().parents[1]


# -- non-finite values ------------------------------------------------------------------------
def test_on_nonfinite_is_checked_at_load():
    assert Config().override(["train.on_nonfinite=skip"]).train.on_nonfinite == "skip"
    with pytest.raises(ConfigError, match=r"'ignore' is not one of \['stop', 'skip'\]"):
        Config().override(["train.on_nonfinite=ignore"])


def test_export_refuses_non_finite_weights(tmp_path):
    from st_monodepth.experiments.reliability.runs import tiny_config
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
    from st_monodepth.experiments.reliability.fuzz import check_fuzz
    result = check_fuzz(30)
    assert result["cases"] >= 270
    assert result["crashes"] == 0, json.dumps(result["targets"], indent=1)


def test_a_video_with_an_undecodable_frame_is_reported(tmp_path):
    from st_monodepth.experiments.reliability.inputs import _video_with_bad_frame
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
    spec = importlib.util.spec_from_file_location("reliability", REPO / "experiments" / "reliability.py")
    reliability = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(reliability)
    assert reliability.main(["--quick", "--out", str(tmp_path), "--work", str(tmp_path / "w")]) == 0
    r = json.loads((tmp_path / "reliability.json").read_text())
    assert r["steps_lost"] == 0 and r["steps_repeated"] == 0 and r["fuzz_crashes"] == 0
    assert "| 1. kill soak" in (tmp_path / "reliability.md").read_text()
