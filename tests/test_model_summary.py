"""st-model-summary (tools/model_summary.py): JSON output at a small size, in-process (no
second TF start-up)."""
import json

import pytest

from st_monodepth.cli import model_summary
from st_monodepth.config import Config
from st_monodepth.model import build_model, count_parameters, forward_gflops

SMALL = ["--set", "model.num_blocks=4", "--set", "model.width_multiplier=0.25",
         "--set", "model.fc_units=[32, 16]"]


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_json_summary(capsys, arch):
    model_summary.main(["--arch", arch, "--height", "32", "--width", "64", "--config", "cpu",
                        *SMALL, "--json", "--profile"])
    out = json.loads(capsys.readouterr().out)
    cfg = Config.load("cpu").override([a for a in SMALL if a != "--set"])
    cfg.model.arch = arch
    counts = count_parameters(build_model(cfg.model, 32, 64))
    assert out["arch"] == arch and (out["height"], out["width"]) == (32, 64)
    assert out["params_total"] == counts["total"]
    assert out["params_total"] == out["encoder"] + out["decoder"] + out["heads"] \
        + out.get("pose_cnn", 0)
    assert ("pose_cnn" in out) == (arch == "separate")
    assert out["gflops_per_image"] == pytest.approx(forward_gflops(cfg.model, 32, 64), abs=1e-4)
    assert out["profiler_gflops_per_image"] == pytest.approx(out["gflops_per_image"], rel=0.01)
    # cpu preset's motion features (default "flatten", all channels): 2 x (2x4 cells) x 64;
    # the separate heads read the pose CNN's 256 pooled features.
    assert out["fc_input_width"] == (2 * 8 * 64 if arch == "combined" else 256)
    assert out["motion_features"] == ("flatten" if arch == "combined" else "pose_cnn+gap")
    assert "motion_code" not in out


def test_json_summary_with_motion_code(capsys):
    model_summary.main(["--arch", "combined", "--height", "32", "--width", "64", *SMALL,
                        "--set", "model.motion_code_channels=8", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert out["motion_code"] == 64 * 8 + 8                       # 1x1 conv C_N = 64 -> 8
    assert out["fc_input_width"] == 2 * 8 * 8
    assert out["params_total"] == out["encoder"] + out["decoder"] + out["heads"]  # code in heads


def test_text_summary_and_size_error(capsys):
    model_summary.main(["--arch", "combined", "--height", "32", "--width", "64", *SMALL])
    text = capsys.readouterr().out
    assert "params_total" in text and "GFLOP per image" in text and "FC input" in text
    with pytest.raises(ValueError, match=r"width 72 is not divisible by 2\*\*num_blocks"):
        model_summary.main(["--height", "32", "--width", "72", *SMALL])


def test_layer_tables(capsys, monkeypatch):
    """--layers prints the Keras table of depth_net and motion_net, wired at the requested
    size: every layer with its concrete output shape and parameters, and the totals."""
    monkeypatch.delenv("COLUMNS", raising=False)      # the tool must widen the table itself
    model_summary.main(["--arch", "combined", "--height", "32", "--width", "64", *SMALL,
                        "--set", "model.motion_code_channels=8", "--layers"])
    text = capsys.readouterr().out
    cfg = Config.load("paper").override([a for a in SMALL if a != "--set"]
                                          + ["model.motion_code_channels=8"])
    cfg.model.arch = "combined"
    counts = count_parameters(build_model(cfg.model, 32, 64))
    depth, motion = text.split('Model: "depth_net"')[1].split('Model: "motion_net"')
    assert f"Total params: {counts['encoder'] + counts['decoder']:,}" in depth
    assert f"Total params: {counts['encoder'] + counts['heads']:,}" in motion
    # block4_conv_s1: 3x3, 64 -> 64 channels at 1/16 of 32x64; motion_code 1x1 64 -> 8.
    row = next(line for line in depth.splitlines() if "block4_conv_s1 (SmallMapConv2D)" in line)
    assert "(None, 2, 4, 64)" in row and f"{3 * 3 * 64 * 64 + 64:,}" in row
    for name in ("block3_maxmask (MaxPoolMask)", "block2_unpool (MaskedUnpool)", "disp0 ("):
        assert name in depth
    assert "motion_code (SmallMapConv2D)" in motion and "intrinsics (PixelIntrinsics)" in motion
    assert "(None, 2, 4, 8)" in motion


def test_layer_rows_json(capsys):
    model_summary.main(["--arch", "separate", "--height", "32", "--width", "64", *SMALL,
                        "--layers", "--json"])
    out = json.loads(capsys.readouterr().out)
    rows = out["layers"]
    assert set(rows) == {"depth_net", "motion_net"}
    assert sum(r["params"] for r in rows["depth_net"]) == out["encoder"] + out["decoder"]
    assert sum(r["params"] for r in rows["motion_net"]) == out["pose_cnn"] + out["heads"]
    first = next(r for r in rows["motion_net"] if r["name"] == "conv1")
    assert first["type"] == "SmallMapConv2D" and first["output_shape"] == [None, 16, 32, 16]
