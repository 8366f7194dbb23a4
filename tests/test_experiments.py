"""The experiment scripts: the paper's published numbers, the shared helpers, and one tiny
end-to-end smoke run of each script through its ``main(argv)`` (a 4-drive x 10-frame
synthetic dataset at 128x32, a tiny network, a few steps). The smoke runs check plumbing and
outputs, not results."""
from __future__ import annotations

import csv
import functools
import importlib.util
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from st_monodepth import experiments as C
from st_monodepth.config import INTRINSICS_NAMES
from st_monodepth.experiments import paper_results as P

REPO = Path(__file__).resolve().parents[1]


@functools.cache
def script(name: str):
    """``experiments/<name>.py`` as a module (the scripts import only the library)."""
    spec = importlib.util.spec_from_file_location(f"experiments_{name}",
                                                  REPO / "experiments" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module

# Tiny network, as tests/test_training.py's TINY, as --set arguments.
TINY_SET = ["data.height=32", "data.width=128", "model.num_blocks=4",
            "model.width_multiplier=0.125", "model.fc_units=[32, 32]",
            "model.pose_cnn_widths=[4, 8, 8, 16, 16, 16, 16]", "loss.num_scales=3",
            "train.batch_size=2", "train.log_every=1", "train.val_every=0",
            "train.checkpoint_every=0",
            # No preprocessed-image cache: the cpu preset's relative data/cache would be
            # written into the working directory.
            "data.cache=",
            # XLA compiling (the cpu preset's) costs more than it saves at this size.
            "train.jit_compile=false"]
TINY_ARGS = [a for s in TINY_SET for a in ("--set", s)]


def paper_text() -> str | None:
    d = Path(os.environ.get("ST_PAPER_DIR", REPO.parent / "shared" / "paper"))
    files = sorted(d.glob("*.txt")) if d.is_dir() else []
    for f in files:
        text = f.read_text(errors="replace")
        if "TABLE I:" in text:
            return text
    return None


# ------------------------------------------------------------------------------------------
# paper_results
# ------------------------------------------------------------------------------------------
def test_paper_results_known_numbers():
    ours = P.TABLE1_ROWS[-1]
    assert ours.abs_rel == 0.141 and ours.sq_rel == 1.227 and ours.rmse == 5.629
    assert (ours.type, ours.ac, ours.comb, ours.intr) == ("ST", "N", "Y", "Y")
    assert len(P.TABLE1_ROWS) == 15
    assert P.TABLE1_TRAIN_SET_MEAN.abs_rel == 0.361 and P.TABLE1_TRAIN_SET_MEAN.a3 == 0.894
    gordon = next(r for r in P.TABLE1_ROWS if r.cite == "Gordon2019")
    assert gordon.rmse_log is None and gordon.a1 is None
    assert P.TABLE2["Ours"]["00"] == (0.0712, 0.0014)
    assert P.TABLE2["VISO-M"]["07"] == (0.4803, 0.0018)
    assert P.TABLE3["fx"] == (298.4, 2.3, 295.8)
    assert P.TABLE3["y0"] == (127.8, 1.7, 124.9)
    assert P.RUNTIME["params_combined_m"] == 27.6 and P.RUNTIME["curves_cross_epoch"] == 20


def _cells(line: str) -> list[str]:
    line = line.split(r"\\")[0]
    cells = [re.sub(r"\\textbf\{([^}]*)\}", r"\1", c).strip() for c in line.split("&")]
    return cells


def _num(cell: str):
    return None if cell == "-" else float(cell)


def test_paper_results_match_the_latex_tables():
    text = paper_text()
    if text is None:
        pytest.skip("the paper's LaTeX text is not available (set ST_PAPER_DIR)")
    table1 = text[text.index("TABLE I:"):text.index("TABLE II:")].splitlines()
    lines = text.splitlines()

    def line_with(token: str, lines=lines) -> str:
        found = [l for l in lines if token in l and "&" in l]
        assert len(found) == 1, (token, found)
        return found[0]

    for row in (P.TABLE1_TRAIN_SET_MEAN,) + P.TABLE1_ROWS:
        token = (r"\cite{" + row.cite + "}" if row.cite else
                 "Train~Set~Mean" if row.type == "D" else r"\textbf{Ours}")
        cells = _cells(line_with(token, table1))
        assert cells[1:5] == [row.type, row.ac, row.comb, row.intr], row.method
        assert [_num(c) for c in cells[5:12]] == list(row.metrics().values()), row.method
    for seq in P.TABLE2_SEQUENCES:
        cells = _cells(next(l for l in lines if l.strip().startswith(f"{seq} &")))
        nums = [float(c) for c in cells[1:9]]
        expected = [v for m in P.TABLE2_METHODS for v in P.TABLE2[m][seq]]
        assert nums == expected, seq
    for name in INTRINSICS_NAMES:
        token = {"fx": "($f_x$)", "fy": "($f_y$)", "x0": "($x_0$)", "y0": "($y_0$)"}[name]
        cells = _cells(line_with(token))
        mean, std = (float(x) for x in cells[1].split(r"$\pm$"))
        assert (mean, std, float(cells[2])) == P.TABLE3[name], name
    assert r"${\sim}27.6$ million" in text and r"${\sim}30$ million" in text
    assert r"$8\%$ savings" in text and r"$2.4$ million" in text
    assert r"roughly at $20$ epochs" in text


# ------------------------------------------------------------------------------------------
# st_monodepth.experiments
# ------------------------------------------------------------------------------------------
@pytest.fixture(scope="session")
def tiny_data(tmp_path_factory) -> Path:
    from st_monodepth.data.synthetic import SyntheticConfig, generate
    out = tmp_path_factory.mktemp("exp_synthetic") / "synthetic_tiny"
    # 2 training drives (the intrinsics study trains one model on each), Velodyne on the
    # test drive only, as the default dataset.
    generate(out, SyntheticConfig(drives=4, frames=10, height=32, width=128, test_drives=1,
                                  val_drives=1, velodyne="test", seed=3), log=None)
    return out


@pytest.fixture(scope="session")
def workspace(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("exp_workspace")
    return {"runs": root / "runs", "results": root / "results"}


def script_args(tiny_data, workspace, *extra, steps=4):
    return ["--synthetic", str(tiny_data), "--runs-dir", str(workspace["runs"]),
            "--results", str(workspace["results"]), "--no-progress", "--steps", str(steps),
            *TINY_ARGS, *extra]


def test_default_synthetic_configs():
    cpu, paper = C.default_synthetic("cpu"), C.default_synthetic("paper")
    assert (cpu.drives, cpu.frames, cpu.width, cpu.height, cpu.velodyne) == (10, 150, 512, 128, "test")
    # Table II's four odometry sequences, as KITTI's 00/04/05/07, at both scales; the
    # intrinsics study gives each of its runs its own training drive.
    for syn, scale in ((cpu, "cpu"), (paper, "paper")):
        assert syn.test_drives == 4
        n_train = syn.drives - syn.test_drives - syn.val_drives
        assert n_train >= C.SCALE_DEFAULTS[scale]["intrinsics_runs"]
    assert paper.height >= 256
    with pytest.raises(ValueError):
        C.default_synthetic("huge")


def test_ensure_synthetic_generates_once_and_reuses(tmp_path):
    from st_monodepth.data.synthetic import SyntheticConfig
    cfg = SyntheticConfig(drives=2, frames=3, height=16, width=32, test_drives=1,
                          val_drives=0, velodyne="none", supersample=1)
    out = C.ensure_synthetic("cpu", tmp_path, cfg, log=None)
    assert out == tmp_path / "synthetic_cpu" and C.synthetic_matches(out, cfg)
    stamp = (out / "meta.json").stat().st_mtime_ns
    assert C.ensure_synthetic("cpu", tmp_path, cfg, log=None) == out
    assert (out / "meta.json").stat().st_mtime_ns == stamp           # reused, not rewritten
    other = SyntheticConfig(**{**cfg.to_dict(), "seed": 1})
    assert not C.synthetic_matches(out, other)
    C.ensure_synthetic("cpu", tmp_path, other, log=None)             # regenerated in place
    assert C.synthetic_matches(out, other)
    assert not (tmp_path / "synthetic_cpu.partial").exists()


def test_a_dataset_older_than_a_generator_field_matches_that_field_at_its_default(tmp_path):
    from st_monodepth.data.synthetic import SyntheticConfig, resolve_config
    cfg = SyntheticConfig(drives=2, frames=3, height=16, width=32, test_drives=1,
                          val_drives=0, velodyne="none", supersample=1)
    out = C.ensure_synthetic("cpu", tmp_path, cfg, log=None)
    meta = json.loads((out / "meta.json").read_text())
    for key in ("speed_variation", "turn_slowdown"):      # as written before they existed
        del meta["config"][key]
    (out / "meta.json").write_text(json.dumps(meta))
    assert C.synthetic_matches(out, cfg)
    varied = SyntheticConfig(**{**cfg.to_dict(), "speed_variation": 0.3})
    assert not C.synthetic_matches(out, varied)
    # ... and has the same identity, so runs trained on either are the same runs.
    new = C.synthetic_identity(resolve_config(cfg).to_dict())
    assert C.synthetic_identity(meta["config"]) == new


def test_epoch_stats_and_crossing():
    loss_curves = script("loss_curves")
    recs = [{"step": s, "loss": float(10 - s), "time_s": 1.0 * s} for s in range(1, 9)]
    st = loss_curves.epoch_stats(recs, steps_per_epoch=4)
    assert st["loss"] == [7.5, 3.5] and st["seconds"] == [4.0, 4.0]
    resumed = [dict(r) for r in recs]
    for r in resumed[5:]:
        r["time_s"] -= 5.5                  # a resume restarts the clock mid-epoch 2
    assert loss_curves.epoch_stats(resumed, 4)["seconds"] == [4.0, None]
    assert loss_curves.first_crossing([3.0, 2.0, 1.0], [2.0, 1.5, 1.2]) == 3
    assert loss_curves.first_crossing([3.0, 2.0], [2.0, 1.0]) is None


def test_kitti_splits_default_to_monodepth2_lists(kitti_shared, tmp_path):
    import argparse
    parser = argparse.ArgumentParser()
    C.add_common_args(parser)
    args = parser.parse_args(["--kitti-raw", str(kitti_shared / "raw")])
    data = C.resolve_data(args)          # <raw>/../splits is the monodepth2 splits folder
    assert data.kind == "kitti" and data.synthetic_root is None
    assert data.train_split == (kitti_shared / "splits/eigen_zhou/train_files.txt").resolve()
    assert data.val_split == (kitti_shared / "splits/eigen_zhou/val_files.txt").resolve()
    assert data.test_split == (kitti_shared / "splits/eigen/test_files.txt").resolve()
    assert "KITTI raw" in data.description()
    args = parser.parse_args(["--kitti-raw", str(kitti_shared / "raw"),
                              "--splits-dir", str(tmp_path)])
    with pytest.raises(FileNotFoundError, match="--train-split"):
        C.resolve_data(args)
    args = parser.parse_args(["--kitti-odom", str(tmp_path)])
    with pytest.raises(ValueError, match="--kitti-raw"):
        C.resolve_data(args)


@pytest.mark.parametrize("name", ["table1", "table2", "intrinsics_study", "loss_curves",
                                  "figures"])
def test_scripts_have_help(name, capsys):
    module = script(name)
    with pytest.raises(SystemExit) as exc:
        module.parse_args(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    assert "--scale" in out and "--kitti-raw" in out and "--synthetic" in out


def test_train_or_reuse_refuses_a_run_of_another_config(tmp_path):
    from st_monodepth.config import Config
    cfg = Config.load("cpu").override(TINY_SET)
    run = tmp_path / "run"
    run.mkdir()
    cfg.save(run / "config.yaml")
    other = Config.load("cpu").override(TINY_SET + ["train.steps=7"])
    split = tmp_path / "split.txt"
    with pytest.raises(FileNotFoundError, match="split.txt"):
        C.train_or_reuse(run, other, tmp_path, split, log=None)
    split.write_text("2021_09_27/2021_09_27_drive_0001_sync 0000000001 l\n")
    with pytest.raises(FileExistsError, match="train.steps"):
        C.train_or_reuse(run, other, tmp_path, split, log=None)


# ------------------------------------------------------------------------------------------
# End-to-end smoke runs (tiny: they check outputs, not results)
# ------------------------------------------------------------------------------------------
def _csv(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# Slow (two tiny trainings, ~40 s): test_table2_smoke_reuses_the_table1_run and
# test_figures_smoke reuse its runs, so they are slow with it.
@pytest.mark.slow
def test_table1_smoke(tiny_data, workspace, capsys):
    table1 = script("table1")
    assert table1.main(script_args(tiny_data, workspace, "--post-process")) == 0
    out = capsys.readouterr().out
    res = workspace["results"]
    md = (res / "table1.md").read_text()
    assert md in out                                       # printed == written
    assert "Eigen-style depth protocol" in md and "no median scaling" in md
    label = "this implementation, synthetic (cpu scale, 4 steps)"
    for needle in ("Ours (Chen et al. 2021)", "0.141", "1.227", "Train Set Mean", "0.361",
                   "Guizilini et al.", "published, KITTI Eigen split", label,
                   "median-scaled - NOT metric", "flip post-processed",
                   "Train Set Mean (this implementation)", "dense synthetic GT",
                   "Ours, separate pose CNN (this implementation)", "run (separate)",
                   "Commit ", "training runs: 2"):
        assert needle in md, needle
    rows = _csv(res / "table1.csv")
    published = [r for r in rows if r["source"] == P.TABLE1_SOURCE]
    measured = [r for r in rows if r["source"].startswith("this implementation")]
    # Train Set Mean, then metric, post-processed and median-scaled rows of both models.
    assert len(published) == 16 and len(measured) == 7
    ours = next(r for r in measured if r["method"] == "Ours (this implementation)")
    assert 0 <= float(ours["abs_rel"]) < 100 and int(ours["n_images"]) == 10
    sep = next(r for r in measured if r["method"].startswith("Ours, separate"))
    assert sep["comb"] == "N" and ours["comb"] == "Y" and sep["abs_rel"] != ours["abs_rel"]
    tex = (res / "table1.tex").read_text()
    assert r"\begin{tabular}" in tex and r"$\delta<1.25$" in tex and "0.141" in tex
    info = json.loads((res / "table1.json").read_text())
    assert {a: m["steps"] for a, m in info["models"].items()} == {"combined": 4, "separate": 4}
    assert info["provenance"]["runs"] == 2 and info["provenance"]["machine"]


@pytest.mark.slow
def test_table2_smoke_reuses_the_table1_run(tiny_data, workspace, capsys):
    table2 = script("table2")
    assert table2.main(script_args(tiny_data, workspace)) == 0
    out = capsys.readouterr().out
    res = workspace["results"]
    md = (res / "table2.md").read_text()
    assert md in out
    assert "reused (already finished)" in md               # same config + data as table1
    for needle in ("0.0712", "0.0014", "UnDEMoN", "SfMLearner", "VISO-M",
                   "published, KITTI odometry", "this implementation, synthetic"):
        assert needle in md, needle
    rows = _csv(res / "table2.csv")
    for method in ("Ours (this implementation)", "Ours, separate pose CNN (this implementation)"):
        ours = [r for r in rows if r["method"] == method]
        assert [r["sequence"] for r in ours] == ["00"] and float(ours[0]["t_ate"]) >= 0
        assert float(ours[0]["ate5_std"]) >= 0
    assert len([r for r in rows if r["source"] == P.TABLE2_SOURCE]) == 16
    assert (res / "table2_trajectory_00.png").stat().st_size > 1000
    for arch in ("combined", "separate"):
        assert (res / "table2_trajectories" / arch / "00_pred.txt").is_file()


# Two trainings each: 17-36 s measured on the shared 2-core machine, so marked slow.
@pytest.mark.slow
def test_intrinsics_study_smoke(tiny_data, workspace, capsys):
    intrinsics_study = script("intrinsics_study")
    assert intrinsics_study.main(script_args(tiny_data, workspace, "--runs", "2")) == 0
    capsys.readouterr()
    res = workspace["results"]
    md = (res / "table3.md").read_text()
    for needle in ("298.4 ± 2.3", "295.8", "483.1 ± 3.6", "published, KITTI 2011_09_28",
                   "2021_09_27_drive_0001_sync", "2021_09_27_drive_0002_sync",
                   "ground-truth rotations", "δfx bound", "What the footage determines",
                   " fy** ("):
        assert needle in md, needle
    rows = _csv(res / "table3.csv")
    runs = [r for r in rows if r["row"] == "run"]
    assert [r["seed"] for r in runs] == ["0", "1"]
    assert all(float(r["fx"]) > 0 and float(r["bound_fx"]) > 0 for r in runs)
    assert runs[0]["init_fx"] != runs[1]["init_fx"]        # different random initialisation
    gt_fx = float(runs[0]["gt_fx"])
    meta = json.loads((tiny_data / "meta.json").read_text())
    assert gt_fx == pytest.approx(meta["intrinsics"]["fx"], rel=1e-3)   # same 128x32 size
    agg = next(r for r in rows if r["row"] == "mean_std" and r["source"].startswith("this"))
    assert float(agg["fx"]) == pytest.approx(np.mean([float(r["fx"]) for r in runs]))


# Four trainings (two sequences x two heads).
@pytest.mark.slow
def test_intrinsics_study_reports_both_heads_on_the_same_runs(tiny_data, workspace, capsys):
    intrinsics_study = script("intrinsics_study")
    results = workspace["results"] / "heads"
    args = script_args(tiny_data, workspace, "--runs", "2", "--heads", "fc", "per_sequence")
    args[args.index("--results") + 1] = str(results)
    assert intrinsics_study.main(args) == 0
    capsys.readouterr()
    md = (results / "table3.md").read_text()
    for needle in ("Learned, ours (", "Learned, ours per-sequence (", "error % per-sequence",
                   "Fang et al., ICRA 2022", "training runs: 4"):
        assert needle in md, needle
    rows = _csv(results / "table3.csv")
    runs = [r for r in rows if r["row"] == "run"]
    assert [(r["head"], r["seed"]) for r in runs] == [
        ("fc", "0"), ("fc", "1"), ("per_sequence", "0"), ("per_sequence", "1")]
    fc, per_seq = runs[:2], runs[2:]
    for a, b in zip(fc, per_seq):       # the same drive and initial draw for both heads
        assert (a["drive"], a["init_fx"], a["init_x0"]) == (b["drive"], b["init_fx"], b["init_x0"])
    assert fc[0]["fx"] != per_seq[0]["fx"]
    info = json.loads((results / "table3.json").read_text())
    assert set(info["aggregate_by_head"]) == {"fc", "per_sequence"}
    assert info["aggregate"] == info["aggregate_by_head"]["fc"]


@pytest.mark.slow
def test_loss_curves_smoke(tiny_data, workspace, capsys):
    loss_curves = script("loss_curves")
    # 16 training samples / batch 2 = 8 steps per epoch; --steps is not passed.
    args = [a for a in script_args(tiny_data, workspace) if a not in ("--steps", "4")]
    assert loss_curves.main(args + ["--runs", "1", "--epochs", "2"]) == 0
    capsys.readouterr()
    res = workspace["results"]
    md = (res / "loss_curves.md").read_text()
    paper_preset = f"{loss_curves.analytic_params('paper', 'combined'):,}"
    for needle in ("~30 M", "~27.6 M", "~8 %", "roughly 20 epochs", paper_preset,
                   "this implementation, synthetic", "s/step (same)",
                   "combined network trains faster", "what differs between the variants"):
        assert needle in md, needle
    rows = _csv(res / "loss_curves.csv")
    assert sorted((r["arch"], r["epoch"]) for r in rows) == [
        ("combined", "1"), ("combined", "2"), ("separate", "1"), ("separate", "2")]
    assert all(np.isfinite(float(r["loss_mean"])) for r in rows)
    info = json.loads((res / "loss_curves.json").read_text())
    assert info["params"]["separate"] > 0 and info["params"]["combined"] > 0
    assert info["timing"]["combined"]["median_epoch_s"] > 0
    assert info["timing"]["separate"]["step_s"] > 0
    assert len(info["curves"]["combined"]["end_s_mean"]) == 2
    assert (res / "loss_curves.png").stat().st_size > 1000


def test_run_progress_gives_an_eta_from_the_runs_trained_so_far():
    lines, clock = [], iter([0.0, 0.0, 600.0, 600.0, 600.0, 660.0, 660.0]).__next__
    progress = C.RunProgress(3, log=lines.append)
    progress._clock, progress.started = clock, 0.0
    run = lambda reused: C.TrainedRun(Path("r"), None, 1, reused=reused)
    progress.start("a")
    progress.done(run(False))                  # trained in 600 s
    progress.start("b")
    progress.done(run(True))                   # reused: no time
    progress.start("c")
    assert "[run 1/3] a" in lines[0] and "ETA unknown" in lines[0]
    assert "[run 2/3] b - 10.0 min elapsed, ETA 20 min" in lines[1]
    assert "[run 3/3] c" in lines[2] and "ETA 10 min" in lines[2]


def test_loss_curves_speed_verdict_compares_per_step_and_at_equal_wall_time():
    verdict = script("loss_curves").training_speed_verdict
    timing = {"combined": {"step_s": 0.3}, "separate": {"step_s": 0.4}}
    curve = lambda ends, losses: {"end_s_mean": ends, "mean": losses}
    faster = {"combined": curve([60, 120], [1.0, 0.8]), "separate": curve([80, 160], [1.1, 0.9])}
    assert "trains faster holds here" in verdict(timing, faster)
    assert "0.3000 s" not in verdict(timing, faster) and "(1.33x)" in verdict(timing, faster)
    # Per step faster, but at the separate run's 2 min the separate loss is lower.
    slower_loss = {"combined": curve([60, 120], [1.0, 0.95]),
                   "separate": curve([80, 160], [0.9, 0.7])}
    assert "holds only per step" in verdict(timing, slower_loss)
    timing_slow = {"combined": {"step_s": 0.5}, "separate": {"step_s": 0.4}}
    assert "does not hold" in verdict(timing_slow, slower_loss)
    assert "not enough" in verdict({"combined": {"step_s": None},
                                    "separate": {"step_s": 0.4}}, faster)


@pytest.mark.slow
def test_figures_smoke(tiny_data, workspace, capsys):
    import cv2
    figures = script("figures")
    assert figures.main(script_args(tiny_data, workspace, "--num-images", "2")) == 0
    out = capsys.readouterr().out
    assert "dense synthetic GT" in out
    img = cv2.imread(str(workspace["results"] / "depth_figure.png"))
    assert img is not None and img.shape[1] > img.shape[0] > 100


def test_figures_dilate_sparse_depth_to_the_nearest_point():
    figures = script("figures")
    assert figures.dilate_sparse(np.array([[0, 10.0, 0], [0, 0, 0], [0, 0, 2.0]]),
                                 3)[1, 1] == pytest.approx(2.0)    # the nearest point wins


@pytest.mark.slow
def test_time_to_learn_scores_every_kept_checkpoint_at_its_wall_time(tiny_data, tmp_path,
                                                                     capsys):
    from st_monodepth.config import Config
    from st_monodepth.rundir import read_jsonl
    cfg = Config.load("cpu").override(TINY_SET + ["train.steps=4", "train.checkpoint_every=2",
                                                  "train.keep_checkpoints=5"])
    run = tmp_path / "run"
    C.train_or_reuse(run, cfg, tiny_data / "raw", tiny_data / "splits" / "train_files.txt",
                     log=None)
    ttl = script("time_to_learn")
    png, js = tmp_path / "ttl.png", tmp_path / "ttl.json"
    assert ttl.main(["--run", f"tiny={run}", "--out", str(png), "--json", str(js),
                     "--depth-data", str(tiny_data)]) == 0
    assert "step 2: Abs Rel" in capsys.readouterr().out
    depth = json.loads(js.read_text())["tiny"]["depth"]
    assert depth["step"] == [2, 4]
    times = {r["step"]: r["time_s"] / 60 for r in read_jsonl(run / "metrics.jsonl")
             if "time_s" in r}
    assert depth["minutes"] == [times[2], times[4]]
    assert all(a > 0 for a in depth["abs_rel"])
    assert depth["abs_rel_over_baseline"] == pytest.approx(
        [a / depth["baseline_abs_rel"] for a in depth["abs_rel"]])
    assert png.stat().st_size > 0
    with pytest.raises(ValueError, match="no logged step"):
        ttl.minutes_at([{"step": 3, "time_s": 1.0}], 2)


def test_demo_reports_the_first_step_from_which_the_running_mean_stays_within_tolerance():
    gt = 100.0
    ema = [130.0, 110.0, 102.0, 104.0, 101.0, 99.0, 100.5]     # leaves the band once at 104
    records = [{"step": 25 * (i + 1), "time_s": 10.0 * (i + 1), "fx_ema": v, "fx_gt": gt}
               for i, v in enumerate(ema)]
    assert C.first_step_staying_within(records, "fx", 0.03) == (125, 50.0)
    assert C.first_step_staying_within(records, "fx", 0.05) == (75, 30.0)
    assert C.first_step_staying_within(records[:4], "fx", 0.03) == (None, None)
    assert C.first_step_staying_within(records, "x0", 0.03) == (None, None)   # not logged


def test_intrinsics_recovery_cameras_start_30_percent_off_and_the_table_reads_them():
    R = script("intrinsics_recovery")
    kitti_fx = 0.58                                     # KITTI's fx / W, as the generator scales it
    for name, (fx_frac, _, _, (lo, hi)) in R.CAMERAS.items():
        truth = kitti_fx if fx_frac is None else fx_frac
        assert min(abs(lo - truth), abs(hi - truth)) / truth >= 0.30, name
    row = {"camera": "wide", "steps": 10, "train_s": 120.0,
           **{n: {"initial": 100.0, "learned": 98.0, "gt": 97.0, "rel_error": 1 / 97,
                  "bound_px": 20.0, "verdict": "determined"} for n in INTRINSICS_NAMES}}
    text = R.markdown([row], 300.0)
    assert "| wide | fx | 100.0 → 98.0 → 97.0 | +3 % | 1.0 % | 20 | determined | 10 steps, 2.0 min |" in text
    with pytest.raises(ValueError, match="unknown camera"):
        R.main(["--cameras", "fisheye"])


def test_observability_check_judges_verdicts_against_what_was_learned():
    O = script("observability_check")
    row = lambda learned, truth, verdict: {
        "learned": learned, "truth": truth, "rel_error": (learned - truth) / truth,
        "self_verdict": verdict, "self_bound_px": 30.0, "self_relative_bound": 0.2,
        "self_informative_pairs": 300, "gt_verdict": verdict, "gt_bound_px": 31.0,
        "gt_relative_bound": 0.21, "bound_ratio": 30 / 31,
        "determined_is_right": (abs(learned - truth) / truth <= O.DETERMINED_WITHIN
                                if verdict == "determined" else None),
        "far_off_not_determined": (verdict != "determined"
                                   if abs(learned - truth) / truth > O.FAR_OFF else None)}
    run = {"steps": 1800, "train_s": 700.0, "reused": False}
    good = [{"footage": "turning", "params": {"fx": row(145.0, 148.7, "determined"),
                                             "fy": row(30.0, 123.0, "not determined")}, **run},
            {"footage": "straight", "params": {"fx": row(175.0, 148.7, "not determined")},
             **run}]
    assert all(ok for _, ok in O.checks(good))
    # A verdict of "determined" on an fx that ended 18 % off fails two checks.
    bad = [{"footage": "straight", "params": {"fx": row(175.0, 148.7, "determined")}}]
    failed = [name for name, ok in O.checks(bad) if not ok]
    assert failed == ["straight: fx not determined",
                      "straight: fx called determined, within 5 %",
                      "straight: fx ends > 10 % off, not called determined"]
    text = O.markdown(good, O.checks(good), 60.0)
    assert "| turning | fx | 145.0 → 148.7 | -2.5 % | determined (0.20, 300) |" in text


def test_dry_run_names_every_missing_file_and_plans_the_runs(make_fake_raw_root, tmp_path,
                                                            capsys):
    from st_monodepth.data.kitti import SplitEntry
    date, drive = "2011_09_26", "2011_09_26_drive_0001_sync"
    fake = make_fake_raw_root(drives={(date, drive): 6})
    train = fake.write_split(fake.entries[1:5], "train.txt")
    # Two lines of another drive (absent) and one frame past the end; the Velodyne scans of
    # the test lines are absent too.
    gone = [SplitEntry(date, "2011_09_26_drive_0002_sync", 3, "l"),
            SplitEntry(date, "2011_09_26_drive_0002_sync", 4, "l"), SplitEntry(date, drive, 9, "l")]
    test = fake.write_split(fake.entries[2:4] + gone, "test.txt")
    bench = tmp_path / "bench.json"
    bench.write_text(json.dumps({"train": [{"arch": "combined", "precision": "float32",
                                            "height": 64, "width": 256, "step_s": 0.5}]}))
    args = ["--kitti-raw", str(fake.root), "--train-split", str(train), "--test-split",
            str(test), "--runs-dir", str(tmp_path / "runs"), "--results",
            str(tmp_path / "results"), "--dry-run", "--bench", str(bench),
            "--set", "train.precision=float32"]
    table1 = script("table1")
    assert table1.main(args) == 1
    out = capsys.readouterr().out
    assert "3 of 5 lines cannot be read" in out
    assert "2011_09_26_drive_0002_sync does not exist" in out
    assert "0000000009.png does not exist" in out
    assert "5 Velodyne scans (the depth GT) are missing" in out
    assert "planned runs (2):" in out and "combined, 256x64, batch 4" in out
    assert "1800 steps x 0.500 s/step" in out and "~0.2 h" in out      # combined: bench
    assert "no bench figure for separate/float32 at 256x64" in out     # separate: none
    assert not (tmp_path / "runs").exists() and not (tmp_path / "results").exists()
    # Complete data: exit 0 and no problem lines.
    test_ok = fake.write_split(fake.entries[2:4], "test_ok.txt")
    for e in fake.entries[2:4]:
        p = fake.root / date / drive / "velodyne_points" / "data" / f"{e.frame:010d}.bin"
        p.parent.mkdir(parents=True, exist_ok=True)
        np.zeros((4, 4), np.float32).tofile(p)
    args[args.index(str(test))] = str(test_ok)
    assert table1.main(args) == 0
    assert "data: complete for these splits" in capsys.readouterr().out


def test_reports_state_what_precision_auto_picked_on_this_machine(monkeypatch):
    from st_monodepth import runtime
    from st_monodepth.config import Config
    cfg = Config.load("cpu")
    assert cfg.train.precision == "auto"
    for native, picked in ((True, "mixed_bfloat16"), (False, "float32")):
        monkeypatch.setattr(runtime, "native_bf16", lambda flags=None, n=native: (n, "test"))
        assert C.describe_config(cfg).endswith(f"steps, precision auto = {picked} on this machine")
    cfg = cfg.override(["train.precision=float32"])
    assert C.describe_config(cfg).endswith("1800 steps, float32")
