"""SavedModel export round trip, and inference on a tiny synthetic video and image folder."""
from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import cv2
import numpy as np
import pytest
import tensorflow as tf

from st_monodepth import export, inference, predictors, training
from st_monodepth.data import kitti, pipeline
from st_monodepth.evaluation import protocols
from st_monodepth.convolutions import flipped_deconv_kernel
from st_monodepth.layers import stride1_deconvs
from st_monodepth.model import build_model

from test_training import tiny_config

REPO = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def trained_run(synthetic_root, tmp_path_factory):
    cfg = tiny_config("train.checkpoint_every=0", "train.steps=3")
    run = tmp_path_factory.mktemp("run")
    result = training.train_on_kitti_root(cfg, synthetic_root / "raw",
                                          synthetic_root / "splits" / "train_files.txt", run,
                                          progress=False)
    assert result.step == cfg.train.steps or result.step > 0
    return run


@pytest.fixture(scope="module")
def exported(trained_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("model") / "saved"
    export.export_run(trained_run, out)
    return out


def _frames(synthetic_root, n=4):
    ds = kitti.RawDataset(synthetic_root / "raw", synthetic_root / "splits" / "test_files.txt", (-1,))
    return [kitti.read_image(s.left[0]) for s in ds.samples[:n]]


def test_exported_model_matches_in_process_model(synthetic_root, trained_run, exported, tmp_path):
    module, meta = export.load_predictor(run=trained_run)
    frames = _frames(synthetic_root)
    batch = np.stack(frames[:2])
    ref_depth = module.depth(tf.constant(batch))
    ref_motion = module.motion(tf.constant(batch[1:2]), tf.constant(batch[0:1]))
    np.save(tmp_path / "batch.npy", batch)
    # A fresh interpreter that never imports st_monodepth: plain TensorFlow must suffice.
    script = textwrap.dedent(f"""
        import sys, numpy as np, tensorflow as tf
        # (the editable install's import hook "__editable___st_monodepth..." may be loaded)
        project = lambda: [p for p in sys.modules if p.split(".")[0] == "st_monodepth"]
        assert not project()
        m = tf.saved_model.load({str(exported)!r})
        x = np.load({str(tmp_path / 'batch.npy')!r})
        d = m.depth(tf.constant(x))
        d_float = m.depth(tf.constant(x.astype(np.float32) / 255.0))
        mo = m.motion(tf.constant(x[1:2]), tf.constant(x[0:1]))
        sig = m.signatures["depth_uint8"](image=tf.constant(x))
        np.savez({str(tmp_path / 'out.npz')!r}, depth=d["depth"].numpy(), disp=d["disparity"].numpy(),
                 depth_float=d_float["depth"].numpy(), T=mo["T_t_prime_to_t"].numpy(),
                 K=mo["intrinsics"].numpy(), sig=sig["depth"].numpy(),
                 baseline=m.baseline_m.numpy())
        assert not project(), project()
        print("OK")
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-3000:]
    out = np.load(tmp_path / "out.npz")
    np.testing.assert_allclose(out["depth"], ref_depth["depth"].numpy(), rtol=1e-5)
    np.testing.assert_allclose(out["disp"], ref_depth["disparity"].numpy(), rtol=1e-5)
    np.testing.assert_allclose(out["depth_float"], out["depth"], rtol=1e-4)
    np.testing.assert_allclose(out["sig"], out["depth"], rtol=1e-6)
    np.testing.assert_allclose(out["T"], ref_motion["T_t_prime_to_t"].numpy(), atol=1e-6)
    np.testing.assert_allclose(out["K"], ref_motion["intrinsics"].numpy(), rtol=1e-5)
    assert float(out["baseline"]) == pytest.approx(meta["baseline_m"])
    assert out["depth"].shape == batch.shape[:3]


def _op_types(concrete) -> set[str]:
    graph_def = concrete.graph.as_graph_def()
    nodes = list(graph_def.node) + [n for f in graph_def.library.function for n in f.node_def]
    return {n.op for n in nodes}


def test_savedmodel_depth_runs_the_decoder_on_kernels_flipped_once(trained_run, exported):
    # No kernel flip left in the served graph: each one cost about what it saved.
    loaded = tf.saved_model.load(str(exported))
    model = training.load_trained_model(trained_run)[0]
    flipped = loaded.flipped_deconv_kernels
    assert len(flipped) == len(stride1_deconvs(model)) > 0
    for layer, kernel in zip(stride1_deconvs(model), flipped):
        np.testing.assert_array_equal(kernel.numpy(), flipped_deconv_kernel(layer.kernel).numpy())
    assert "ReverseV2" not in _op_types(loaded.signatures["depth_uint8"])


@pytest.mark.parametrize("antialias", [False, True])
def test_resize_is_skipped_where_the_size_is_already_right(antialias):
    """The signatures take any size, so the check runs in the graph: at the training size
    the frame passes bit for bit (the resize would change it by rounding), elsewhere it is
    tf.image.resize's."""
    fn = tf.function(lambda x, size: export._resize(x, size, antialias),
                     input_signature=[tf.TensorSpec([None, None, None, 3]),
                                      tf.TensorSpec([2], tf.int32)])
    x = tf.random.stateless_uniform([2, 6, 10, 3], seed=[3, 4])
    np.testing.assert_array_equal(fn(x, tf.constant([6, 10])).numpy(), x.numpy())
    for size in ([12, 20], [6, 20], [3, 10]):
        np.testing.assert_array_equal(
            fn(x, tf.constant(size)).numpy(),
            tf.image.resize(x, size, method="bilinear", antialias=antialias).numpy())


def test_an_empty_batch_gives_empty_outputs(exported):
    """[0, H, W, 3] through the SavedModel: zero-length outputs of the right shapes, also
    where oneDNN's fused convolution rejects a zero-size batch (AVX-512 CPUs)."""
    m = tf.saved_model.load(str(exported))
    none = tf.zeros([0, 40, 100, 3], tf.uint8)
    d = m.depth(none)
    assert d["depth"].shape == d["disparity"].shape == (0, 40, 100)
    mo = m.motion(none, none)
    assert mo["T_t_prime_to_t"].shape == (0, 4, 4) and mo["intrinsics"].shape == (0, 4)
    assert mo["rotation"].shape == mo["translation"].shape == (0, 3)
    frame = tf.zeros([1, 40, 100, 3], tf.uint8)     # and one frame still runs the network
    assert m.depth(frame)["depth"].shape == (1, 40, 100)
    assert m.motion(frame, frame)["intrinsics"].shape == (1, 4)


def test_depth_is_metric_and_size_independent(synthetic_root, exported):
    m, meta = export.load_predictor(model=exported)
    frame = _frames(synthetic_root, 1)[0]
    big = cv2.resize(frame, (frame.shape[1] * 2, frame.shape[0] * 2), interpolation=cv2.INTER_LINEAR)
    d1 = m.depth(tf.constant(frame[None]))
    d2 = m.depth(tf.constant(big[None]))
    # depth = B * fx / disparity_px, with fx the learned focal at the input width.
    fx_in = meta["intrinsics_train"][0] * frame.shape[1] / meta["train_width"]
    np.testing.assert_allclose(d1["depth"].numpy() * d1["disparity"].numpy(),
                               meta["baseline_m"] * fx_in, rtol=1e-4)
    small_of_big = cv2.resize(d2["depth"].numpy()[0], frame.shape[1::-1], interpolation=cv2.INTER_AREA)
    assert np.median(np.abs(small_of_big / d1["depth"].numpy()[0] - 1)) < 0.1
    k1 = m.motion(tf.constant(frame[None]), tf.constant(frame[None]))["intrinsics"].numpy()[0]
    k2 = m.motion(tf.constant(big[None]), tf.constant(big[None]))["intrinsics"].numpy()[0]
    np.testing.assert_allclose(k2[:2], 2 * k1[:2], rtol=0.05)   # pixels of the input size


def _write_video(path: Path, frames, fps=10):
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    for f in frames:
        vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    vw.release()


# The video form decodes the same frames from an MP4 (8 s): slow.
@pytest.mark.parametrize("kind", ["folder", pytest.param("video", marks=pytest.mark.slow)])
def test_infer_writes_depth_trajectory_and_intrinsics(synthetic_root, exported, tmp_path, kind):
    frames = _frames(synthetic_root, 5)
    if kind == "folder":
        src = tmp_path / "frames"
        src.mkdir()
        for i, f in enumerate(frames):
            cv2.imwrite(str(src / f"{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    else:
        src = tmp_path / "clip.avi"
        _write_video(src, frames)
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, str(REPO / "tools" / "infer.py"), "--model", str(exported),
                        "--input", str(src), "--out", str(out)], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    depth = sorted((out / "depth").glob("*.png"))
    assert len(depth) == len(frames)
    d = cv2.imread(str(depth[0]), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and d.shape == frames[0].shape[:2] and d.max() > 0
    kitti_lines = (out / "trajectory_kitti.txt").read_text().splitlines()
    tum_lines = (out / "trajectory_tum.txt").read_text().splitlines()
    assert len(kitti_lines) == len(tum_lines) == len(frames)
    assert all(len(l.split()) == 12 for l in kitti_lines) and all(len(l.split()) == 8 for l in tum_lines)
    info = json.loads((out / "intrinsics.json").read_text())
    assert len(info["intrinsics_per_pair"]) == len(frames) - 1
    assert info["intrinsics_mean"]["fx"] > 0
    # Three training steps determine nothing: the verdict travels with the model, and infer
    # says that the metric scale rests on an undetermined fx.
    assert info["observability"]["parameters"]["fx"]["verdict"] == "not determined"
    assert "fx is not determined" in info["metric_scale_warning"]
    assert "WARNING: fx is not determined" in r.stderr
    assert (out / "trajectory.png").exists() and len(list((out / "preview").glob("*.jpg"))) == len(frames)


@pytest.mark.parametrize("make_input, message", [
    (lambda d: d / "missing", "does not exist"),
    (lambda d: (d / "empty").mkdir() or d / "empty", "holds no images"),
    (lambda d: (d / "notes.txt").write_text("hello") and d / "notes.txt", "not a video"),
])
def test_infer_bad_input_is_a_clear_error(exported, tmp_path, make_input, message):
    src = make_input(tmp_path)
    r = subprocess.run([sys.executable, str(REPO / "tools" / "infer.py"), "--model", str(exported),
                        "--input", str(src), "--out", str(tmp_path / "o")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode != 0
    assert message in r.stderr, r.stderr[-2000:]


def test_infer_unreadable_frame_names_the_file(exported, tmp_path):
    src = tmp_path / "frames"
    src.mkdir()
    cv2.imwrite(str(src / "0000.png"), np.zeros((32, 128, 3), np.uint8))
    (src / "0001.png").write_bytes(b"\x89PNG not really")
    with pytest.raises(inference.InputError, match="0001.png"):
        inference.run_inference(exported, src, tmp_path / "o")


def test_savedmodel_carries_the_runs_observability_verdict(trained_run, exported):
    """Readable with plain tf.saved_model.load, no project import."""
    report = json.loads((trained_run / "observability.json").read_text())
    code = textwrap.dedent(f"""
        import json, tensorflow as tf
        m = tf.saved_model.load({str(exported)!r})
        print(json.dumps({{"mode": m.intrinsics_mode.numpy().decode(),
                           "obs": json.loads(m.observability_json.numpy())}}))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    got = json.loads(r.stdout.strip().splitlines()[-1])
    assert got["mode"] == "learned" and got["obs"] == report
    meta = json.loads((exported / "st_monodepth.json").read_text())
    assert meta["observability"] == report and meta["intrinsics_mode"] == "learned"
    assert meta["intrinsics_head"] == "fc" and "intrinsics_per_calibration" not in meta


def test_export_of_a_run_without_observability_says_it_is_unknown(trained_run, tmp_path):
    import shutil
    run = tmp_path / "old_run"
    shutil.copytree(trained_run, run)
    (run / "observability.json").unlink()
    out = export.export_run(run, tmp_path / "model")
    meta = json.loads((out / "st_monodepth.json").read_text())
    assert meta["observability"]["parameters"] == {}
    assert "unknown" in meta["observability"]["warning"]


# -- model.intrinsics_head=per_sequence ---------------------------------------------------
PER_SEQUENCE_RAW = np.array([[0.45, 1.05, 0.02, -0.03],      # 2011_09_26
                             [0.60, 1.30, -0.04, 0.05]],     # the synthetic data's date
                            np.float32)


@pytest.fixture(scope="module")
def per_sequence_run(synthetic_root, tmp_path_factory):
    """A per_sequence run folder as the trainer leaves it, with two distinct learned K (set,
    not trained: export only has to carry them) and a running mean that is neither."""
    (date,) = [d.name for d in (synthetic_root / "raw").iterdir() if d.is_dir()]
    cfg = tiny_config("model.intrinsics_head=per_sequence",
                      f"model.calibration_dates=['2011_09_26', '{date}']")
    run = tmp_path_factory.mktemp("per_sequence_run")
    cfg.save(run / "config.yaml")
    (run / "data_info.json").write_text(json.dumps({"baseline_m": 0.54}))
    training.set_precision(cfg.train.precision)
    model = build_model(cfg.model, cfg.data.height, cfg.data.width, seed=cfg.train.seed)
    model.sequence_intrinsics.raw.assign(PER_SEQUENCE_RAW)
    ema = tf.Variable([1.0, 2.0, 3.0, 4.0], name="intrinsics_ema")
    tf.train.Checkpoint(model=model, intrinsics_ema=ema).save(str(run / "checkpoints" / "ckpt"))
    return run


# 16-37 s on the shared 2-core machine (the SavedModel round trip of a trained run).
@pytest.mark.slow
def test_per_sequence_export_carries_the_learned_k_per_date(synthetic_root, per_sequence_run,
                                                            tmp_path):
    model, cfg, default = training.load_trained_model(per_sequence_run)
    per_date, k = model.learned_calibrations()
    dates = cfg.model.calibration_dates
    h, w = cfg.data.height, cfg.data.width
    want = {d: [float(v) for v in per_date[d]] for d in dates}
    assert not np.allclose(want[dates[0]], want[dates[1]])
    np.testing.assert_allclose(default, np.mean(list(want.values()), axis=0), rtol=1e-6)
    out = export.export_run(per_sequence_run, tmp_path / "model")

    meta = json.loads((out / "st_monodepth.json").read_text())
    assert meta["intrinsics_head"] == "per_sequence"
    assert list(meta["intrinsics_per_calibration"]) == list(dates)
    for d in dates:
        np.testing.assert_allclose(meta["intrinsics_per_calibration"][d], want[d], rtol=1e-6)
    np.testing.assert_allclose(meta["intrinsics_train"], k, rtol=1e-6)    # not the EMA
    assert meta["intrinsics_default"] == export.PER_CALIBRATION_DEFAULT

    loaded = tf.saved_model.load(str(out))
    assert loaded.intrinsics_head.numpy().decode() == "per_sequence"
    assert [d.decode() for d in loaded.calibration_dates.numpy()] == list(dates)
    np.testing.assert_allclose(loaded.intrinsics_per_calibration.numpy(),
                               [want[d] for d in dates], rtol=1e-6)
    frame = _frames(synthetic_root, 1)[0]
    assert frame.shape[:2] == (h, w)
    mo = loaded.motion(tf.constant(frame[None]), tf.constant(frame[None]))
    np.testing.assert_allclose(mo["intrinsics"].numpy()[0], k, rtol=1e-5)   # no date: default
    depth_default = loaded.depth(tf.constant(frame[None]))
    np.testing.assert_allclose(depth_default["depth"].numpy()
                               * depth_default["disparity"].numpy(), 0.54 * k[0], rtol=1e-4)

    # A predictor looks a known date up; any other date gets the default.
    pred = predictors.open_model(out)
    for d in dates:
        np.testing.assert_allclose(pred.intrinsics_at(h, w, d), want[d], rtol=1e-6)
        np.testing.assert_allclose(pred.intrinsics_at(2 * h, 2 * w, d)[:2],
                                   2 * np.asarray(want[d][:2]), rtol=1e-6)
    np.testing.assert_allclose(pred.intrinsics_at(h, w, "2000_01_01"), k, rtol=1e-6)
    np.testing.assert_allclose(pred.intrinsics_at(h, w), k, rtol=1e-6)

    # Table III on the synthetic date's test drive reports that date's K, not the default.
    module, run_meta = export.load_predictor(model=out)
    entries = kitti.read_split(synthetic_root / "splits" / "test_files.txt")
    report = protocols.evaluate_intrinsics(module, run_meta, synthetic_root / "raw", entries,
                                           max_pairs=2)
    learned = [report[n]["learned"] for n in ("fx", "fy", "x0", "y0")]
    np.testing.assert_allclose(learned, want[dates[1]], rtol=1e-5)
    # Metric depth of a known date uses that date's fx.
    depth = protocols.predict_depth(module, run_meta, frame, date=dates[1])
    np.testing.assert_allclose(depth, depth_default["depth"].numpy()[0] * want[dates[1]][0]
                               / k[0], rtol=1e-5)
    # infer.py knows no date: the default K, and intrinsics.json says why.
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(_frames(synthetic_root, 2)):
        cv2.imwrite(str(folder / f"{i:04d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    summary = inference.run_inference(out, folder, tmp_path / "infer")
    assert summary["intrinsics_head"] == "per_sequence" and "default K" in \
        summary["intrinsics_source"]
    np.testing.assert_allclose([summary["intrinsics_mean"][n] for n in ("fx", "fy", "x0", "y0")],
                               k, rtol=1e-5)


# Needs the trained per_sequence_run fixture (~10 s): slow, as the other users of it.
@pytest.mark.slow
def test_per_sequence_export_refuses_a_camera_other_than_its_default(per_sequence_run,
                                                                     tmp_path):
    model, cfg, default = training.load_trained_model(per_sequence_run)
    with pytest.raises(export.ExportError, match="is not this per_sequence model's default K"):
        export.export_model(model, tmp_path / "m", 0.54, np.asarray(default) * 1.1,
                            cfg.data.height, cfg.data.width)
    assert not (tmp_path / "m").exists()
