"""Trainer: short runs, exact resume, interruption, the non-finite guard, distribution,
gradients of the paper's loss, and a small overfitting check."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import cluster, observability, training
from st_monodepth.config import Config
from st_monodepth.data import kitti, pipeline
from st_monodepth.losses import total_loss
from st_monodepth.model import build_model
from st_monodepth.rundir import RunDir

TINY = ["data.height=32", "data.width=128", "model.num_blocks=4", "model.width_multiplier=0.125",
        "model.fc_units=[32, 32]", "model.pose_cnn_widths=[4, 8, 8, 16, 16, 16, 16]",
        "loss.num_scales=3", "train.batch_size=2", "train.log_every=1", "train.val_every=0",
        "train.checkpoint_every=4", "data.augment_color=true",
        # The cpu preset compiles the step with XLA; at this size compiling costs more than it
        # saves (test_xla_compiled_step_matches_the_graph_step covers the XLA step).
        "train.jit_compile=false",
        # The suite computes alike on every CPU: "auto" would train in bf16 where it is native.
        # The bf16 paths have their own tests, which set the policy themselves.
        "train.precision=float32"]


def tiny_config(*extra) -> Config:
    return Config.load("cpu").override(TINY + list(extra))


def _trainer(cfg, root, run_dir, poison_step=None):
    ds = kitti.RawDataset(root / "raw", kitti.read_split(root / "splits" / "train_files.txt"),
                          cfg.data.src_offsets)

    def train_data(skip):
        data = pipeline.make_dataset(ds, cfg.data, cfg.train.batch_size, training=True,
                                     seed=cfg.train.seed, repeat=True, skip_batches=skip)
        if poison_step is None:
            return data

        def poison(i, batch):
            bad = tf.equal(i + skip, poison_step - 1)
            left = tf.where(bad, tf.fill(tf.shape(batch["left"]), np.nan), batch["left"])
            return {**batch, "left": left}
        return data.enumerate().map(poison)
    return training.Trainer(cfg, run_dir, train_data)


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_short_run_writes_config_metrics_checkpoints(synthetic_root, tmp_path):
    cfg = tiny_config()
    result = _trainer(cfg, synthetic_root, tmp_path / "run").fit(steps=5, progress=False)
    assert result.stopped == "completed" and result.step == 5
    assert Config.load(tmp_path / "run" / "config.yaml") == cfg
    records = training.read_jsonl(tmp_path / "run" / "metrics.jsonl")
    assert [r["step"] for r in records] == [1, 2, 3, 4, 5]
    for key in ("loss", "photometric_stereo", "temporal", "lr_consistency", "smoothness",
                "lr", "fx", "fy", "x0", "y0"):
        assert all(np.isfinite(r[key]) for r in records), key
    assert tf.train.latest_checkpoint(str(tmp_path / "run" / "checkpoints")).endswith("ckpt-5")
    assert list((tmp_path / "run" / "tensorboard").glob("events.*"))
    # The self-diagnosis of the intrinsics: logged every step and written at the end.
    assert all(r["verdict_fx"] in observability.VERDICTS for r in records)
    report = json.loads((tmp_path / "run" / observability.REPORT_FILE).read_text())
    assert report == observability.jsonable(result.observability)
    assert report["intrinsics_mode"] == "learned" and report["step"] == 5
    assert set(report["parameters"]) == {"fx", "fy", "x0", "y0"}
    # Five steps of a barely-initialised pose head carry no rotation signal.
    assert report["parameters"]["fx"]["verdict"] == observability.NOT_DETERMINED
    assert report["parameters"]["fx"]["n_pairs"] == 5 * cfg.train.batch_size * len(
        cfg.data.src_offsets)
    # A fresh pose head answers different pairs differently; the collapse check waits for a
    # full window anyway.
    assert all(r["rotation_spread_max"] > 0 and not r["motion_collapsed"] for r in records)
    assert report["motion_warning"] is None
    assert report["intrinsics_warning"] is None


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_a_principal_point_outside_the_image_is_warned_about(synthetic_root, tmp_path, capsys):
    """A K that is no camera's (here x0 starts at 1.5-1.6 W, as a diverged run's would be) is
    printed once during training and kept in observability.json."""
    cfg = tiny_config("model.init_x0_range=[1.5, 1.6]")
    _trainer(cfg, synthetic_root, tmp_path / "run").fit(steps=3, progress=False)
    err = capsys.readouterr().err
    assert err.count("the learned intrinsics are not a camera's") == 1
    assert "step 1: the learned intrinsics are not a camera's: x0 = " in err
    report = json.loads((tmp_path / "run" / observability.REPORT_FILE).read_text())
    assert "lies outside the image (0 to 128 px)" in report["intrinsics_warning"]
    assert observability.report_warnings(report)[0] == report["intrinsics_warning"]


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_calibrated_mode_trains_pose_and_depth_with_the_calibration(synthetic_root, tmp_path):
    cfg = tiny_config("model.intrinsics=calibrated")
    with pytest.raises(ValueError, match="model.calibration"):
        build_model(cfg.model, cfg.data.height, cfg.data.width)
    ds = kitti.RawDataset(synthetic_root / "raw",
                          kitti.read_split(synthetic_root / "splits" / "train_files.txt"),
                          cfg.data.src_offsets)
    calib = np.mean([s.calib.intrinsics_at(cfg.data.width, cfg.data.height)
                     for s in ds.samples], axis=0)
    given = cfg
    cfg = training.with_calibration(cfg, calib)
    assert given.model.calibration == () and len(cfg.model.calibration) == 4
    trainer = _trainer(cfg, synthetic_root, tmp_path / "run")
    assert trainer.model.parameter_groups()["intrinsics"] == []
    before = [v.numpy().copy() for v in trainer.model.trainable_variables]
    result = trainer.fit(steps=3, progress=False)
    np.testing.assert_allclose(result.intrinsics_mean, calib, rtol=1e-5)
    moved = [not np.allclose(a, v.numpy()) for a, v in zip(before, trainer.model.trainable_variables)]
    assert any(moved)
    assert result.observability["parameters"]["fx"]["verdict"] == observability.CALIBRATED
    model, loaded_cfg, intr = training.load_trained_model(tmp_path / "run")
    assert loaded_cfg.model.calibration == cfg.model.calibration
    np.testing.assert_allclose(intr, calib, rtol=1e-5)
    img = tf.zeros([1, cfg.data.height * 2, cfg.data.width * 2, 3])
    out = model.motion(tf.image.resize(img, [cfg.data.height, cfg.data.width]),
                       tf.image.resize(img, [cfg.data.height, cfg.data.width]))
    np.testing.assert_allclose(out["intrinsics"].numpy()[0], calib, rtol=1e-5)
    # Export stores the calibration as the camera metric depth uses, and says where K is from.
    from st_monodepth import export
    (tmp_path / "run" / "data_info.json").write_text(json.dumps({"baseline_m": 0.54}))
    saved = export.export_run(tmp_path / "run", tmp_path / "model")
    meta = json.loads((saved / "st_monodepth.json").read_text())
    np.testing.assert_allclose(meta["intrinsics_train"], calib, rtol=1e-5)
    assert meta["intrinsics_mode"] == "calibrated"
    assert meta["observability"]["parameters"]["fx"]["verdict"] == observability.CALIBRATED
    assert meta["observability"]["warning"] is None


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_resume_is_exact(synthetic_root, tmp_path):
    cfg = tiny_config()
    full = _trainer(cfg, synthetic_root, tmp_path / "full")
    full.fit(steps=8, progress=False)
    part = _trainer(cfg, synthetic_root, tmp_path / "part")
    part.fit(steps=5, progress=False)           # checkpoint at 4 and 5
    # Simulate a crash after step 5 was logged but only checkpoint 4 survived.
    (tmp_path / "part" / "checkpoints" / "checkpoint").write_text(
        'model_checkpoint_path: "ckpt-4"\nall_model_checkpoint_paths: "ckpt-4"\n')
    resumed = _trainer(cfg, synthetic_root, tmp_path / "part")
    result = resumed.fit(resume=True, steps=8, progress=False)
    assert result.step == 8
    a = training.read_jsonl(tmp_path / "full" / "metrics.jsonl")
    b = training.read_jsonl(tmp_path / "part" / "metrics.jsonl")
    assert [r["step"] for r in b] == list(range(1, 9))   # no gap, no repeat
    np.testing.assert_allclose([r["loss"] for r in b], [r["loss"] for r in a], rtol=2e-4)
    for va, vb in zip(full.model.weights, resumed.model.weights):
        np.testing.assert_allclose(va.numpy(), vb.numpy(), rtol=1e-4, atol=1e-5)


def test_signal_saves_a_checkpoint_and_stops(synthetic_root, tmp_path):
    cfg = tiny_config("train.checkpoint_every=0")

    def interrupt(record):
        if record["step"] == 3:
            os.kill(os.getpid(), signal.SIGINT)
    result = _trainer(cfg, synthetic_root, tmp_path / "run").fit(steps=10, progress=False,
                                                                 log_fn=interrupt)
    assert result.stopped == "interrupted" and result.step == 3
    assert tf.train.latest_checkpoint(str(tmp_path / "run" / "checkpoints")).endswith("ckpt-3")


def test_nonfinite_loss_stops_and_keeps_last_good_checkpoint(synthetic_root, tmp_path):
    cfg = tiny_config()
    trainer = _trainer(cfg, synthetic_root, tmp_path / "run", poison_step=6)
    with pytest.raises(training.NonFiniteLossError, match="step 6.*ckpt-4"):
        trainer.fit(steps=10, progress=False)
    assert all(np.all(np.isfinite(v.numpy())) for v in trainer.model.weights)
    assert tf.train.latest_checkpoint(str(tmp_path / "run" / "checkpoints")).endswith("ckpt-4")


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_nonfinite_batch_can_be_skipped(synthetic_root, tmp_path):
    cfg = tiny_config("train.on_nonfinite=skip")
    trainer = _trainer(cfg, synthetic_root, tmp_path / "run", poison_step=3)
    result = trainer.fit(steps=5, progress=False)
    assert result.step == 5
    records = training.read_jsonl(tmp_path / "run" / "metrics.jsonl")
    assert [r.get("skipped_nonfinite", False) for r in records] == [False, False, True, False, False]
    assert all(np.all(np.isfinite(v.numpy())) for v in trainer.model.weights)


@pytest.mark.parametrize("arch", ["combined", "separate"])
def test_every_variable_gets_a_gradient_from_the_paper_loss(synthetic_root, arch):
    cfg = tiny_config(f"model.arch={arch}")
    ds = kitti.RawDataset(synthetic_root / "raw", synthetic_root / "splits" / "train_files.txt",
                          cfg.data.src_offsets)
    batch = next(iter(pipeline.make_dataset(ds, cfg.data, 2, training=False, repeat=False)))
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=1)
    with tf.GradientTape() as tape:
        loss, _ = total_loss(batch, model(batch["left"], training=True), cfg.loss)
    grads = tape.gradient(loss, model.trainable_variables)
    dead = [v.path for v, g in zip(model.trainable_variables, grads)
            if g is None or not np.any(g.numpy() != 0)]
    assert not dead, f"variables without gradient: {dead}"


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_mirrored_step_equals_single_device_step(synthetic_root, tmp_path):
    """Two logical CPUs must be configured before TF starts, hence the subprocess."""
    script = textwrap.dedent(f"""
        import sys, numpy as np, tensorflow as tf
        cpu = tf.config.list_physical_devices("CPU")[0]
        tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
        from st_monodepth import cluster, training
        from st_monodepth.config import Config
        from st_monodepth.data import kitti, pipeline
        from st_monodepth.model import build_model
        cfg = Config.from_dict({tiny_config("train.clip_global_norm=1.0").to_dict()!r})
        root = {str(synthetic_root)!r}
        ds = kitti.RawDataset(root + "/raw", root + "/splits/train_files.txt", cfg.data.src_offsets)
        data = pipeline.make_dataset(ds, cfg.data, 2, training=False, repeat=False)
        batch = next(iter(data))
        out = {{}}
        for name in ("default", "mirrored"):
            strategy = training.make_strategy(name)
            with strategy.scope():
                model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=7)
                opts = training.make_optimizers(model, cfg.train)
            step = training.TrainStep(model, opts, cfg, strategy)
            dist = next(iter(strategy.experimental_distribute_dataset(data)))
            terms, _, ok = step(dist, 1.0)
            out[name] = (float(terms["loss"]), [v.numpy() for v in model.trainable_variables],
                         strategy.num_replicas_in_sync)
        (l1, w1, n1), (l2, w2, n2) = out["default"], out["mirrored"]
        assert (n1, n2) == (1, 2), (n1, n2)
        assert abs(l1 - l2) <= 1e-4 * max(1.0, abs(l1)), (l1, l2)
        err = max(float(np.max(np.abs(a - b))) for a, b in zip(w1, w2))
        # Adam's first step is ~lr * sign(g), so round-off in near-zero gradients shows up
        # at the 1e-5 level; 1e-4 is a tenth of one step.
        assert err < 1e-4, err
        print("OK", l1, l2, err)
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                       env={**os.environ, "TF_CPP_MIN_LOG_LEVEL": "2"})
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout[-2000:] + r.stderr[-4000:]


def test_learning_rate_schedule():
    lr = training.LearningRate(1e-3, "exponential", 0.5, 100, warmup_steps=10, multiplier=2.0)
    assert float(lr(0)) == pytest.approx(2e-3 * 0.1)
    assert float(lr(9)) == pytest.approx(2e-3 * 0.5 ** 0.09, rel=1e-5)
    assert float(lr(100)) == pytest.approx(1e-3)
    step = training.LearningRate(1e-3, "step", 0.1, 50)
    assert float(step(49)) == pytest.approx(1e-3) and float(step(50)) == pytest.approx(1e-4)


def test_an_early_only_multiplier_returns_to_the_base_rate():
    lr = training.LearningRate(1e-3, "step", 0.1, 50, multiplier=0.3, multiplier_steps=20)
    assert [float(lr(s)) for s in (0, 19, 20, 49, 50)] == pytest.approx(
        [3e-4, 3e-4, 1e-3, 1e-3, 1e-4])
    again = training.LearningRate.from_config(lr.get_config())
    assert float(again(19)) == pytest.approx(3e-4) and float(again(20)) == pytest.approx(1e-3)


def test_groups_with_different_multiplier_steps_get_their_own_optimisers():
    cfg = tiny_config("train.lr_multipliers={encoder: 0.3, decoder: 0.3}",
                      "train.lr_multiplier_steps={encoder: 5}")
    model = build_model(cfg.model, cfg.data.height, cfg.data.width)
    groups = model.parameter_groups()
    rates = {}
    for opt, variables in training.make_optimizers(model, cfg.train):
        for name in ("encoder", "decoder"):
            if any(v is groups[name][0] for v in variables):
                opt.iterations.assign(10)
                rates[name] = float(opt.learning_rate)
    base = float(training.LearningRate.from_train_config(cfg.train)(10))
    assert rates == pytest.approx({"encoder": base, "decoder": 0.3 * base})


def test_temporal_warmup_weight():
    cfg = Config().override(["loss.temporal_start_step=10", "loss.temporal_ramp_steps=5"])
    w = [training.temporal_weight_at(s, cfg.loss) for s in (0, 9, 10, 12, 14, 100)]
    assert w == [0.0, 0.0, 0.2, 0.6, 1.0, 1.0]


def test_group_beta_1_gets_its_own_optimiser():
    # (Unknown group names are rejected when the config loads: tests/test_config.py.)
    cfg = tiny_config("train.group_beta_1={intrinsics: 0.99}", "train.lr_multipliers={}",
                      "train.lr_start_steps={}")
    model = build_model(cfg.model, cfg.data.height, cfg.data.width)
    opts = training.make_optimizers(model, cfg.train)
    groups = model.parameter_groups()
    intr = {id(v) for v in groups["intrinsics"] + groups["intrinsics_code"]}
    by_beta = {float(opt.beta_1): {id(v) for v in vs} for opt, vs in opts}
    assert set(by_beta) == {cfg.train.beta_1, 0.99} and by_beta[0.99] == intr


def _optimiser_of(opts, variable):
    """The ``(optimiser, variables)`` of ``make_optimizers`` that trains ``variable``."""
    (found,) = [(opt, vs) for opt, vs in opts if any(v is variable for v in vs)]
    return found


def test_intrinsics_code_has_the_intrinsics_settings_unless_named():
    intr = ("train.lr_multipliers={intrinsics: 30.0}", "train.lr_start_steps={intrinsics: 5}",
            "train.group_beta_1={intrinsics: 0.99}")
    cfg = tiny_config(*intr)
    model = build_model(cfg.model, cfg.data.height, cfg.data.width)
    head = model.intrinsics_head
    groups = model.parameter_groups()
    assert [v.path for v in groups["intrinsics"]] == [head.out.bias.path]
    assert len(groups["intrinsics_code"]) == len(head.trainable_variables) - 1
    # Not named: one optimiser holds the whole head, in the head's own order.
    opts = training.make_optimizers(model, cfg.train)
    _, shared = _optimiser_of(opts, head.out.bias)
    assert [v.path for v in shared] == [v.path for v in head.trainable_variables]
    # Named: its own multiplier; the start step and beta_1 still come from intrinsics.
    cfg = tiny_config(*intr, "train.lr_multipliers={intrinsics: 30.0, intrinsics_code: 1.0}")
    opts = training.make_optimizers(model, cfg.train)
    bias_opt, _ = _optimiser_of(opts, head.out.bias)
    code_opt, _ = _optimiser_of(opts, head.out.kernel)
    assert bias_opt is not code_opt
    base = float(training.LearningRate.from_train_config(cfg.train)(10))
    rates = {}
    for name, opt in (("bias", bias_opt), ("code", code_opt)):
        assert float(opt.beta_1) == pytest.approx(0.99)
        opt.iterations.assign(4)
        assert float(opt.learning_rate) == 0.0
        opt.iterations.assign(10)
        rates[name] = float(opt.learning_rate)
    assert rates == pytest.approx({"bias": 30 * base, "code": base})


def test_a_frozen_intrinsics_code_leaves_the_bias_learning():
    cfg = tiny_config("train.lr_multipliers={intrinsics: 30.0, intrinsics_code: 0.0}",
                      "train.lr_start_steps={}")
    model = build_model(cfg.model, cfg.data.height, cfg.data.width)
    opts = training.make_optimizers(model, cfg.train)
    trained = {id(v) for _, vs in opts for v in vs}
    groups = model.parameter_groups()
    assert not any(id(v) in trained for v in groups["intrinsics_code"])
    assert all(id(v) in trained for v in groups["intrinsics"])


def test_train_on_kitti_root_sets_the_steps_from_epochs_in_a_copy(synthetic_root, tmp_path,
                                                                   monkeypatch):
    seen = {}

    class RecordingTrainer:       # stands in for the real one: only the config handed over
        role = cluster.Role(0, 1)  # a one-process run's chief, which writes data_info.json
        precision = "mixed_bfloat16"   # as "auto" resolves where bf16 is native
        xla_onednn = True              # as xla_kernels "auto" resolves where oneDNN is on

        def __init__(self, cfg, run_dir, *args, **kwargs):
            seen["cfg"] = cfg
            self.run_dir = Path(run_dir)
            self.run_dir.mkdir(parents=True)

        def fit(self, **kwargs):
            return seen["cfg"].train.steps

    monkeypatch.setattr(training.runs, "Trainer", RecordingTrainer)
    cfg = tiny_config("train.steps=7")
    before = cfg.to_dict()
    split = synthetic_root / "splits" / "train_files.txt"
    n = len(kitti.RawDataset(synthetic_root / "raw", split, cfg.data.src_offsets))
    steps = training.train_on_kitti_root(cfg, synthetic_root / "raw", split, tmp_path / "run",
                                         epochs=2.0)
    assert steps == seen["cfg"].train.steps == math.ceil(2.0 * n / cfg.train.batch_size) != 7
    assert cfg.to_dict() == before and seen["cfg"].model == cfg.model
    # The precision and XLA's kernels the trainer resolved are kept with the run, for reports
    # written elsewhere.
    info = RunDir(tmp_path / "run").read_data_info()
    assert info["precision"] == "mixed_bfloat16" and info["xla_onednn"] is True


@pytest.mark.slow   # XLA's compile alone is ~30 s here
def test_xla_compiled_step_matches_the_graph_step(synthetic_root):
    """The whole step (network, loss, gradients, gated update) compiles with XLA: the
    network has no argmax ops left. A non-finite batch leaves the weights and Adam's state
    untouched in both (with XLA the gate is a cond between the compiled compute and update)."""
    cfg = tiny_config()
    ds = kitti.RawDataset(synthetic_root / "raw", synthetic_root / "splits" / "train_files.txt",
                          cfg.data.src_offsets)
    batch = next(iter(pipeline.make_dataset(ds, cfg.data, 2, training=False, repeat=False)))
    results = []
    for jit in (False, True):
        model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=5)
        step = training.TrainStep(model, training.make_optimizers(model, cfg.train), cfg,
                                  tf.distribute.get_strategy(), jit_compile=jit)
        terms, _, finite = step(batch, 1.0)
        assert bool(finite)
        results.append((float(terms["loss"]), [v.numpy() for v in model.trainable_variables]))
        state = [v.numpy() for opt, _ in step.optimizers for v in opt.variables]
        poisoned = {**batch, "left": tf.fill(tf.shape(batch["left"]), np.nan)}
        assert not bool(step(poisoned, 1.0)[2])
        for before, v in zip(results[-1][1], model.trainable_variables):
            np.testing.assert_array_equal(v.numpy(), before, err_msg=v.path)
        for before, v in zip(state, [v for opt, _ in step.optimizers for v in opt.variables]):
            np.testing.assert_array_equal(v.numpy(), before, err_msg=v.path)
    (l0, w0), (l1, w1) = results
    assert abs(l0 - l1) <= 1e-4 * max(1.0, abs(l0))
    # Adam's first step is lr * sign(g): where XLA's round-off flips the sign of a near-zero
    # gradient, that weight differs by up to 2 lr. Nearly all weights must agree closely.
    diff = np.concatenate([np.abs(a - b).ravel() for a, b in zip(w0, w1)])
    assert np.mean(diff < 1e-4) > 0.99, np.mean(diff < 1e-4)
    assert diff.max() <= 2.0 * cfg.train.learning_rate * 1.01


@pytest.mark.slow
def test_overfits_one_sample_and_disparity_moves_to_truth(synthetic_root, tmp_path):
    """A few hundred steps on one stereo+temporal sample: the loss falls substantially and the
    predicted disparity approaches the ground truth rendered with the scene."""
    cfg = tiny_config("train.learning_rate=1e-3", "data.augment_color=false")
    ds = kitti.RawDataset(synthetic_root / "raw", synthetic_root / "splits" / "train_files.txt",
                          cfg.data.src_offsets)
    ds.samples = ds.samples[:1]
    sample = ds.samples[0]
    batch = next(iter(pipeline.make_dataset(ds, cfg.data, 1, training=False, repeat=False)))
    gt_path = (synthetic_root / "gt" / sample.entry.drive / "depth" / f"{sample.entry.frame:010d}.png")
    import cv2
    gt_depth = cv2.imread(str(gt_path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 256.0
    fx = sample.calib.intrinsics_at(cfg.data.width, cfg.data.height)[0]
    valid = (gt_depth > 0) & (gt_depth < 60)
    gt_disp = np.where(valid, sample.baseline_m * fx / np.maximum(gt_depth, 1e-3) / cfg.data.width, 0)

    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=0)
    opts = training.make_optimizers(model, cfg.train)
    step = training.TrainStep(model, opts, cfg, tf.distribute.get_strategy())

    def disp_error():
        d = model.depth(batch["left"][:, 0])[0].numpy()[0, ..., 0]
        return float(np.mean(np.abs(d - gt_disp)[valid]) / np.mean(gt_disp[valid]))

    err0 = disp_error()
    losses = [float(step(batch, 1.0)[0]["loss"]) for _ in range(400)]
    err1 = disp_error()
    assert np.mean(losses[-10:]) < 0.6 * np.mean(losses[:5]), (losses[:5], losses[-10:])
    # The disparity starts at model.init_disparity (0.02 of the width, near the scene's
    # typical disparity), so the initial error is already ~0.46 of the GT mean. Measured here
    # (2026-12-25, bf16-native AMD EPYC): 0.46 -> 0.368-0.371 after 300 steps, on the 0.8x
    # limit whichever way the disparity head rounds; 0.331-0.335 after 400, 0.25 after 600.
    assert err1 < 0.8 * err0 and err1 < 0.4, (err0, err1)


def test_intrinsics_running_mean_is_unbiased_from_the_first_step():
    class Holder:
        intrinsics_ema = tf.Variable(tf.zeros([4]))
    holder = Holder()
    value = np.array([150.0, 120.0, 125.0, 30.0], np.float32)
    for step in range(1, 5):
        training.Trainer._update_ema(holder, value, step)
        np.testing.assert_allclose(holder.intrinsics_ema.numpy(), value, rtol=1e-6)
    training.Trainer._update_ema(holder, value + 100.0, 200)       # an EMA of weight 1/100 now
    np.testing.assert_allclose(holder.intrinsics_ema.numpy(), value + 1.0, rtol=1e-6)


# -- model.intrinsics_head=per_sequence ---------------------------------------------------
def _two_date_root(synthetic_root: Path, tmp_path: Path, dates: tuple[str, str]):
    """The synthetic root's training drive under two drive dates (a link per date, so one
    calibration file each): ``(raw root, split)``, the split listing every frame twice."""
    src = synthetic_root / "raw"
    (date0,) = [d.name for d in src.iterdir() if d.is_dir()]
    root = tmp_path / "raw"
    root.mkdir()
    lines = (synthetic_root / "splits" / "train_files.txt").read_text().splitlines()
    assert lines and all(line.startswith(date0 + "/") for line in lines)
    for date in dates:
        (root / date).symlink_to(src / date0, target_is_directory=True)
    split = tmp_path / "train_two_dates.txt"
    split.write_text("".join(date + line[len(date0):] + "\n" for date in dates for line in lines))
    return root, split


def test_calibration_dates_come_from_the_training_split():
    cfg = tiny_config("model.intrinsics_head=per_sequence")
    got = training.with_calibration_dates(cfg, ["2011_09_30", "2011_09_26", "2011_09_30"])
    assert got.model.calibration_dates == ("2011_09_26", "2011_09_30")        # sorted, once
    assert cfg.model.calibration_dates == ()                                   # not changed
    assert training.batch_calibration_dates(got) == ("2011_09_26", "2011_09_30")
    # A given list is kept if it covers the training dates, refused (naming them) if not.
    assert training.with_calibration_dates(got, ["2011_09_26"]) is got
    with pytest.raises(ValueError, match=r"lacks the training date\(s\) \['2011_10_03'\]"):
        training.with_calibration_dates(got, ["2011_10_03", "2011_09_26"])
    # The FC head has no list and its batches no calibration_index.
    fc = tiny_config()
    assert training.with_calibration_dates(fc, ["2011_09_26"]) is fc
    assert training.batch_calibration_dates(fc) == ()


def test_intrinsics_group_options_apply_to_the_per_sequence_table():
    """lr multiplier, start step and beta_1 of the intrinsics group reach its variable."""
    cfg = tiny_config("model.intrinsics_head=per_sequence", "model.calibration_dates=['a', 'b']")
    assert cfg.train.lr_start_steps == {"intrinsics": 600}                    # cpu preset
    model = build_model(cfg.model, cfg.data.height, cfg.data.width)
    raw = model.sequence_intrinsics.raw
    (opt, _), = [(o, vs) for o, vs in training.make_optimizers(model, cfg.train)
                 if any(v is raw for v in vs)]
    assert opt.beta_1 == cfg.train.group_beta_1["intrinsics"] == 0.99
    base = training.LearningRate.from_train_config(cfg.train)
    for step, want in ((599, 0.0), (600, 30 * float(base(600)))):
        opt.iterations.assign(step)
        assert float(opt.learning_rate) == pytest.approx(want, rel=1e-6, abs=0.0), step


# 16-31 s on the shared 2-core machine: the combined per_sequence run covers the fast path.
@pytest.mark.slow
def test_per_sequence_train_step_of_the_separate_arch(synthetic_root):
    """One train step of the separate arch (the run below trains the combined one) on a real
    batch: the rows of the batch's calibrations move, a calibration without samples not."""
    cfg = tiny_config("model.arch=separate", "model.intrinsics_head=per_sequence",
                      "model.calibration_dates=['a', 'b', 'c']", "train.lr_start_steps={}")
    ds = kitti.RawDataset(synthetic_root / "raw", synthetic_root / "splits" / "train_files.txt",
                          cfg.data.src_offsets)
    batch = next(iter(pipeline.make_dataset(ds, cfg.data, 2, training=False)))
    batch["calibration_index"] = tf.constant([2, 0], tf.int32)
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=0)
    before = model.sequence_intrinsics.raw.numpy()
    step = training.TrainStep(model, training.make_optimizers(model, cfg.train), cfg,
                              tf.distribute.get_strategy(), jit_compile=False)
    assert bool(step(batch, 1.0)[2])
    moved = np.any(model.sequence_intrinsics.raw.numpy() != before, axis=1)
    assert moved.tolist() == [True, False, True]


# A short training (~13 s quiet): slow, so that make test stays within 8 min.
@pytest.mark.slow
def test_per_sequence_run_learns_one_k_per_date(synthetic_root, tmp_path):
    """train_on_kitti_root with per_sequence: batches carry calibration_index, each date's K
    moves from the seeded initial draw, a listed date without samples keeps it, and the
    run folder's config holds the date list."""
    dates = ("2021_09_27", "2021_09_28")
    root, split = _two_date_root(synthetic_root, tmp_path, dates)
    listed = dates + ("1999_01_01",)                  # no sample: its K gets no gradient
    cfg = tiny_config("model.intrinsics_head=per_sequence", "train.lr_start_steps={}",
                      "train.steps=3", "train.jit_compile=false", "train.checkpoint_every=0",
                      f"model.calibration_dates={list(listed)}")
    initial = build_model(cfg.model, cfg.data.height, cfg.data.width,
                          seed=cfg.train.seed).learned_calibrations()[0]
    result = training.train_on_kitti_root(cfg, root, split, tmp_path / "run", progress=False)
    assert result.stopped == "completed"
    assert list(result.calibrations) == list(listed) + ["default"]
    for date in dates:
        assert np.all(np.abs(np.subtract(result.calibrations[date], initial[date])) > 1e-3), date
    np.testing.assert_allclose(result.calibrations["1999_01_01"], initial["1999_01_01"],
                               rtol=1e-6)
    np.testing.assert_allclose(result.calibrations["default"],
                               np.mean([result.calibrations[d] for d in listed], axis=0),
                               rtol=1e-5)
    saved = Config.load(tmp_path / "run" / "config.yaml")
    assert saved.model.calibration_dates == listed
    model, _, intr = training.load_trained_model(tmp_path / "run")
    np.testing.assert_allclose(intr, result.calibrations["default"], rtol=1e-6)
    # Training without the key is refused rather than training every row alike.
    ds = kitti.RawDataset(root, kitti.read_split(split), cfg.data.src_offsets)
    batch = next(iter(pipeline.make_dataset(ds, cfg.data, 2, training=False)))
    step = training.TrainStep(model, training.make_optimizers(model, cfg.train), saved,
                              tf.distribute.get_strategy())
    with pytest.raises(ValueError, match="calibration_index"):
        step(batch, 1.0)
