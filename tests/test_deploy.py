"""LiteRT and ONNX exports: round trips against the SavedModel and the Keras model, the
constants they carry, loading without TensorFlow on real KITTI frames, inference through any
format and on a single image, the ops-named errors, and the deploy bench at toy size.

One tiny run (untrained weights restored from a checkpoint: agreement does not need learned
ones) is exported once per session in every format.
"""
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

from st_monodepth import export, predictors, training
from st_monodepth.export_litert import convert as litert_convert
from st_monodepth.export_onnx import unknown_ops
from st_monodepth.model import build_model
from st_monodepth.training import set_precision

from conftest import kitti_shared_dir
from test_training import tiny_config

REPO = Path(__file__).resolve().parents[1]
BASELINE = 0.54
# fp32 agreement the issue asks for: depth, and motion/intrinsics.
DEPTH_REL = 1e-4
TRANS_M, ROT_RAD, FX_PX = 0.01, 1e-3, 0.5


def _untrained_run(cfg, run: Path) -> Path:
    """A run folder as the trainer leaves it (config, data_info, checkpoint), no training;
    its model built under ``cfg.train.precision``, as the trainer builds it."""
    run.mkdir(parents=True, exist_ok=True)
    cfg.save(run / "config.yaml")
    (run / "data_info.json").write_text(json.dumps({"baseline_m": BASELINE}))
    h, w = cfg.data.height, cfg.data.width
    set_precision(cfg.train.precision)
    try:
        model = build_model(cfg.model, h, w, seed=cfg.train.seed)
    finally:
        set_precision("float32")
    ema = tf.Variable([0.58 * w, 1.92 * h, 0.49 * w, 0.46 * h], name="intrinsics_ema")
    tf.train.Checkpoint(model=model, intrinsics_ema=ema).save(str(run / "checkpoints" / "ckpt"))
    return run


@pytest.fixture(scope="session")
def deploy_run(tmp_path_factory) -> Path:
    return _untrained_run(tiny_config(), tmp_path_factory.mktemp("deploy_run"))


@pytest.fixture(scope="session")
def exports(deploy_run, tmp_path_factory) -> dict:
    """``{format: directory}``; LiteRT fp32 through the command line, the rest in-process."""
    root = tmp_path_factory.mktemp("exports")
    out = {}
    r = subprocess.run([sys.executable, str(REPO / "tools" / "export.py"), "--run", str(deploy_run),
                        "--out", str(root / "litert"), "--format", "litert"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "wrote LiteRT (none)" in r.stdout
    out["litert"] = root / "litert"
    # The rest from one restored model (export_run would rebuild and restore it each time).
    model, cfg, intr = training.load_trained_model(deploy_run)
    consts = (BASELINE, intr, cfg.data.height, cfg.data.width)
    for fmt in ("saved_model", "onnx"):
        out[fmt] = export.export_model(model, root / fmt, *consts, fmt=fmt)
    for q in ("fp16", "int8"):
        out[f"litert_{q}"] = export.export_model(model, root / f"litert_{q}", *consts,
                                                 fmt="litert", quantize=q)
    return out


@pytest.fixture(scope="session")
def saved(exports) -> predictors.Predictor:
    """The reference: the SavedModel export, loaded once."""
    return predictors.open_model(exports["saved_model"])


def _frames(hw, n=3, seed=0) -> np.ndarray:
    """``[n, H, W, 3]`` uint8: smooth random colour fields (a blurred texture has the
    structure of an image; white noise would make every frame look alike to the net)."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        small = rng.integers(0, 256, (hw[0] // 4, hw[1] // 4, 3), dtype=np.uint8)
        out.append(cv2.resize(small, (hw[1], hw[0]), interpolation=cv2.INTER_CUBIC))
    return np.stack(out)


def _train_hw(run: Path) -> tuple[int, int]:
    """(H, W) the run trained at, from its config."""
    from st_monodepth.config import Config
    cfg = Config.load(run / "config.yaml")
    return cfg.data.height, cfg.data.width


def _median_rel(a, b) -> float:
    return float(np.median(np.abs(np.asarray(a) / np.asarray(b) - 1)))


def _assert_motion_agrees(got: dict, ref: dict) -> None:
    np.testing.assert_allclose(got["translation"], ref["translation"], atol=TRANS_M)
    np.testing.assert_allclose(got["rotation"], ref["rotation"], atol=ROT_RAD)
    assert abs(float(got["intrinsics"][0]) - float(ref["intrinsics"][0])) <= FX_PX
    np.testing.assert_allclose(got["intrinsics"], ref["intrinsics"], atol=FX_PX)
    np.testing.assert_allclose(got["T_t_prime_to_t"], ref["T_t_prime_to_t"], atol=TRANS_M)


def test_a_run_trained_in_bfloat16_exports_float32_graphs(exports, tmp_path):
    """``train.precision=mixed_bfloat16`` (what ``auto`` picks where bf16 is native): the
    export rebuilds the model in float32 from the same float32 variables, so LiteRT converts
    to builtins and gives the depth of the float32 run with the same weights."""
    run = _untrained_run(tiny_config("train.precision=mixed_bfloat16"), tmp_path / "run")
    out = export.export_run(run, tmp_path / "litert", fmt="litert")
    model, _, _ = training.load_trained_model(run)
    assert model.dtype_policy.name == "float32"
    frame = _frames(_train_hw(run), 1)[0]
    got = predictors.open_model(out).depth(frame)["depth"]
    ref = predictors.open_model(exports["litert"]).depth(frame)["depth"]
    assert _median_rel(got, ref) <= DEPTH_REL


@pytest.mark.parametrize("fmt", ["litert", "onnx"])
def test_fp32_export_matches_saved_model_and_keras(deploy_run, exports, saved, fmt):
    frames = _frames(_train_hw(deploy_run))
    keras_module, _ = export.load_predictor(run=deploy_run)
    deployed = predictors.open_model(exports[fmt])
    assert deployed.format == fmt and saved.format == "saved_model" and deployed.has_motion
    for i in range(len(frames)):
        ref = saved.depth(frames[i])
        got = deployed.depth(frames[i])
        keras_depth = keras_module.depth(tf.constant(frames[i:i + 1]))["depth"].numpy()[0]
        assert got["depth"].shape == ref["depth"].shape == frames[i].shape[:2]
        assert np.all(np.isfinite(got["depth"])) and got["depth"].min() > 0
        assert _median_rel(got["depth"], ref["depth"]) <= DEPTH_REL
        assert _median_rel(got["depth"], keras_depth) <= DEPTH_REL
        assert _median_rel(got["disparity"], ref["disparity"]) <= DEPTH_REL
    # The untrained net's depth still varies over the image: a constant would hide a mix-up.
    assert np.ptp(ref["depth"]) > 0.01 * np.median(ref["depth"])
    for a, b in ((1, 0), (2, 1)):
        _assert_motion_agrees(deployed.motion(frames[a], frames[b]),
                              saved.motion(frames[a], frames[b]))


def test_other_input_sizes_are_resized_to_the_training_size(deploy_run, exports, saved):
    # Double the training size: the fixed-size formats resize around the graph (OpenCV area),
    # the SavedModel inside it (antialiased bilinear), so they agree only closely.
    h, w = _train_hw(deploy_run)
    big = _frames((2 * h, 2 * w), n=2, seed=5)
    lite = predictors.open_model(exports["litert"] / "depth.tflite")   # a file path works too
    d_ref, d = saved.depth(big[0]), lite.depth(big[0])
    assert d["depth"].shape == (2 * h, 2 * w)
    assert _median_rel(d["depth"], d_ref["depth"]) < 0.02
    assert _median_rel(d["disparity"], d_ref["disparity"]) < 0.02
    k_ref, k = saved.motion(big[1], big[0])["intrinsics"], lite.motion(big[1], big[0])["intrinsics"]
    np.testing.assert_allclose(k, k_ref, rtol=0.02)   # pixels of the 2x input


def test_quantised_litert_is_smaller_and_close(deploy_run, exports):
    frames = _frames(_train_hw(deploy_run), n=2, seed=1)
    fp32 = predictors.open_model(exports["litert"])
    size = {k: (exports[k] / "depth.tflite").stat().st_size
            for k in ("litert", "litert_fp16", "litert_int8")}
    # Ratios of a tiny model, whose graph structure weighs as much as its weights (at the cpu
    # preset size they are 0.5 and 0.25: README).
    assert size["litert_fp16"] < 0.7 * size["litert"], size
    assert size["litert_int8"] < 0.5 * size["litert"], size
    for q, tol in (("fp16", 1e-2), ("int8", 0.1)):
        model = predictors.open_model(exports[f"litert_{q}"])
        assert model.meta["quantize"] == q
        for f in frames:
            assert _median_rel(model.depth(f)["depth"], fp32.depth(f)["depth"]) < tol, q


def test_every_export_carries_the_saved_models_constants(exports):
    import onnx
    ref = json.loads((exports["saved_model"] / "st_monodepth.json").read_text())
    keys = ("baseline_m", "train_height", "train_width", "intrinsics_train", "pose_convention")
    assert ref["baseline_m"] == pytest.approx(BASELINE)
    side = json.loads((exports["litert"] / "st_monodepth.json").read_text())
    assert side["format"] == "litert" and side["files"] == {"depth": "depth.tflite",
                                                             "motion": "motion.tflite"}
    for k in keys:
        assert side[k] == ref[k], k     # JSON floats written from the same Python floats
    for name in ("depth", "motion"):
        props = {p.key: json.loads(p.value)
                 for p in onnx.load(str(exports["onnx"] / f"{name}.onnx")).metadata_props}
        assert props["network"] == name
        for k in keys:
            assert props[k] == ref[k], (name, k)


def _kitti_frames() -> list[Path]:
    d = kitti_shared_dir() / "raw" / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data"
    return sorted(d.glob("*.png"))[:2] if d.is_dir() else []


def _blocker(*packages: str) -> str:
    """Python code that, run first in a fresh interpreter, makes importing any of
    ``packages`` raise ImportError, as on a robot without them."""
    return textwrap.dedent(f"""
        import sys
        class _Block:
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in {packages!r}:
                    raise ModuleNotFoundError(f"{{name}} is blocked in this test")
                return None
        sys.meta_path.insert(0, _Block())
    """)


_NO_TF = ("tensorflow", "keras", "tf2onnx")


def test_runs_without_tensorflow_on_real_kitti_frames(deploy_run, exports, saved, tmp_path):
    files = _kitti_frames()
    if len(files) < 2:
        pytest.skip(f"real KITTI frames not found under {kitti_shared_dir()}")
    h, w = _train_hw(deploy_run)
    rgb = [cv2.cvtColor(cv2.imread(str(f)), cv2.COLOR_BGR2RGB) for f in files]
    batch = np.stack([cv2.resize(x, (w, h), interpolation=cv2.INTER_AREA) for x in rgb])
    np.save(tmp_path / "frames.npy", batch)
    script = _blocker(*_NO_TF, "st_monodepth") + textwrap.dedent(f"""
        import json, numpy as np
        try:
            import tensorflow
        except ImportError:
            pass
        else:
            raise SystemExit("tensorflow imported despite the blocker")
        from ai_edge_litert.interpreter import Interpreter
        import onnxruntime as ort
        x = np.load({str(tmp_path / 'frames.npy')!r})
        one = lambda i: x[i:i + 1]
        out = {{}}
        lite = {str(exports['litert'])!r}
        meta = json.load(open(lite + "/st_monodepth.json"))
        d = Interpreter(model_path=lite + "/depth.tflite", num_threads=2).get_signature_runner()
        m = Interpreter(model_path=lite + "/motion.tflite", num_threads=2).get_signature_runner()
        out["lite_depth"] = d(image=one(0))["depth"]
        mo = m(image_t=one(1), image_t_prime=one(0))
        out.update({{"lite_" + k: v for k, v in mo.items()}})
        onnx_dir = {str(exports['onnx'])!r}
        sd = ort.InferenceSession(onnx_dir + "/depth.onnx", providers=["CPUExecutionProvider"])
        sm = ort.InferenceSession(onnx_dir + "/motion.onnx", providers=["CPUExecutionProvider"])
        props = sd.get_modelmeta().custom_metadata_map
        assert json.loads(props["baseline_m"]) == meta["baseline_m"], props
        out["onnx_depth"] = sd.run(["depth"], {{"image": one(0)}})[0]
        names = [o.name for o in sm.get_outputs()]
        mo = dict(zip(names, sm.run(names, {{"image_t": one(1), "image_t_prime": one(0)}})))
        out.update({{"onnx_" + k: v for k, v in mo.items()}})
        import sys
        leaked = [p for p in sys.modules if p.split(".")[0] in ("tensorflow", "st_monodepth")]
        assert not leaked, leaked
        np.savez({str(tmp_path / 'out.npz')!r}, **out)
        print("OK")
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300,
                       cwd=tmp_path)
    assert r.returncode == 0 and "OK" in r.stdout, r.stdout[-2000:] + r.stderr[-3000:]
    got = np.load(tmp_path / "out.npz")
    ref_depth = saved.depth(batch[0])["depth"]
    ref_motion = saved.motion(batch[1], batch[0])
    for rt in ("lite", "onnx"):
        assert _median_rel(got[f"{rt}_depth"][0], ref_depth) <= DEPTH_REL, rt
        _assert_motion_agrees({k: got[f"{rt}_{k}"][0] for k in ref_motion}, ref_motion)


@pytest.mark.parametrize("fmt", ["saved_model", "litert", "onnx"])
def test_infer_on_a_single_image(deploy_run, exports, saved, tmp_path, fmt):
    h, w = _train_hw(deploy_run)
    image = _frames((3 * h, 3 * w), n=1, seed=7)[0]       # not the training size
    src = tmp_path / "photo.png"
    cv2.imwrite(str(src), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    out = tmp_path / "out"
    model = exports[fmt] / "depth.onnx" if fmt == "onnx" else exports[fmt]
    if fmt == "saved_model":
        # In-process: a fresh interpreter would spend most of this test importing TensorFlow.
        from st_monodepth.inference import run_inference
        run_inference(model, src, out)
    else:
        # tools/infer.py itself, where TensorFlow cannot be imported: these formats need none.
        argv = [str(REPO / "tools" / "infer.py"), "--model", str(model), "--input", str(src),
                "--out", str(out)]
        script = _blocker(*_NO_TF) + (f"import runpy; sys.argv = {argv!r}; "
                                      f"runpy.run_path(sys.argv[0], run_name='__main__')")
        r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                           timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        assert "motion skipped: motion needs two frames" in r.stdout and f"{fmt} model" in r.stdout
    d = cv2.imread(str(out / "depth" / "000000.png"), cv2.IMREAD_UNCHANGED)
    assert d.dtype == np.uint16 and d.shape == image.shape[:2] and d.min() > 0
    preview = cv2.imread(str(out / "preview" / "000000.jpg"))
    assert preview.shape[:2] == (2 * image.shape[0], image.shape[1])   # image over depth
    info = json.loads((out / "intrinsics.json").read_text())
    assert info["frames"] == 1 and info["model_format"] == fmt
    assert "two frames" in info["motion"] and not (out / "trajectory_kitti.txt").exists()
    # Learned intrinsics at the input size (3x the training size; pixel-centre convention).
    k = info["intrinsics_mean"]
    assert k["fx"] == pytest.approx(3 * 0.58 * w, rel=1e-5)
    assert k["x0"] == pytest.approx((0.49 * w + 0.5) * 3 - 0.5, rel=1e-5)
    # Metric depth: the PNG holds metres x 256 of what the SavedModel predicts (the
    # fixed-size formats resize differently: a few per cent).
    ref = saved.depth(image)["depth"]
    assert np.median(np.abs(d / 256.0 / ref - 1)) < (1e-3 if fmt == "saved_model" else 0.03)


def test_infer_folder_through_litert_writes_a_trajectory(exports, tmp_path):
    frames = _frames((64, 256), n=3, seed=3)
    src = tmp_path / "frames"
    src.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(src / f"{i:03d}.png"), cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    from st_monodepth.inference import run_inference
    s = run_inference(exports["litert"], src, tmp_path / "out", num_threads=2)
    assert s["model_format"] == "litert" and len(s["intrinsics_per_pair"]) == 2
    assert len((tmp_path / "out" / "trajectory_kitti.txt").read_text().splitlines()) == 3


def test_litert_conversion_names_the_op_without_a_builtin():
    # SegNet's original unpooling indices: not a LiteRT builtin (the reason for the mask).
    def argmax_pool(x):
        pooled, idx = tf.nn.max_pool_with_argmax(x, 2, 2, "VALID")
        return {"pooled": pooled, "idx": tf.cast(idx, tf.float32)}
    fn = tf.function(argmax_pool, input_signature=[tf.TensorSpec([1, 4, 4, 1], tf.float32, "x")])
    with pytest.raises(export.ExportError, match=r"tf\.MaxPoolWithArgmax"):
        litert_convert(fn, what="toy")


def test_normalized_difference_and_leaky_fc_convert_to_builtins():
    """model.motion_pair=normalized_difference and fc_activation=leaky_relu (options the
    presets do not use) have LiteRT builtins, and the converted ops compute the same."""
    import keras
    from st_monodepth.networks.motion import NormalizedDifference, code_norm
    norm, pair = code_norm(), NormalizedDifference()
    # Constant weights: the converter takes variable-free functions (export folds them).
    kernel = tf.constant(np.random.default_rng(1).normal(size=(3 * 16, 8)).astype(np.float32))

    def heads(a, b):
        hidden = tf.matmul(pair([norm(a), norm(b)]), kernel)
        return {"out": keras.activations.get("leaky_relu")(hidden)}
    spec = [tf.TensorSpec([2, 16], tf.float32, "a"), tf.TensorSpec([2, 16], tf.float32, "b")]
    fn = tf.function(heads, input_signature=spec)
    interp = tf.lite.Interpreter(model_content=litert_convert(fn, what="toy"))
    run = interp.get_signature_runner()
    rng = np.random.default_rng(0)
    a, b = (1e-3 * rng.normal(size=(2, 16)).astype(np.float32) for _ in range(2))
    np.testing.assert_allclose(run(a=a, b=b)["out"], fn(a, b)["out"].numpy(),
                               rtol=1e-4, atol=1e-5)


def test_onnx_check_names_ops_onnxruntime_cannot_run():
    from onnx import TensorProto, helper
    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 4])
    y = helper.make_tensor_value_info("y", TensorProto.FLOAT, [1, 4])
    graph = helper.make_graph([helper.make_node("Relu", ["x"], ["r"]),
                               helper.make_node("SegNetUnpool", ["r"], ["y"])], "g", [x], [y])
    assert unknown_ops(helper.make_model(graph)) == ["SegNetUnpool"]
    ok = helper.make_graph([helper.make_node("Relu", ["x"], ["y"])], "g", [x], [y])
    assert unknown_ops(helper.make_model(ok)) == []


def test_bad_model_paths_and_options_are_clear_errors(tmp_path, exports):
    with pytest.raises(predictors.ModelError, match="does not exist"):
        predictors.open_model(tmp_path / "nothing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(predictors.ModelError, match="not an exported model"):
        predictors.open_model(tmp_path / "empty")
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "depth.tflite").write_bytes((exports["litert"] / "depth.tflite").read_bytes())
    with pytest.raises(predictors.ModelError, match="st_monodepth.json is missing"):
        predictors.open_model(lone)
    r = subprocess.run([sys.executable, str(REPO / "tools" / "export.py"), "--run", "x", "--out",
                        str(tmp_path / "o"), "--quantize", "int8"], capture_output=True, text=True,
                       timeout=60)
    assert r.returncode == 2 and "applies to --format litert only" in r.stderr


@pytest.mark.slow   # 13-58 s here: make test stays within 8 min; make test-all runs it
def test_bench_deploy_reports_every_variant_at_toy_size(tmp_path):
    from st_monodepth.bench import deploy as bench_deploy
    # Two blocks: five conversions of a smaller graph (the figures themselves mean nothing).
    cfg = tiny_config("model.num_blocks=2", "model.num_scales=1", "data.height=16",
                      "data.width=32")
    r = bench_deploy.bench_deploy(cfg, tmp_path, repeats=2)
    assert set(r["depth_ms"]) == set(bench_deploy.VARIANTS)
    assert all(0 < r["depth_ms_min"][k] <= v for k, v in r["depth_ms"].items())
    assert r["median_rel_diff_vs_saved_model"]["saved_model"] == 0.0
    assert r["median_rel_diff_vs_saved_model"]["litert_fp32"] <= DEPTH_REL
    assert r["median_rel_diff_vs_saved_model"]["onnx"] <= DEPTH_REL
    for name in ("litert_fp32", "onnx"):
        m = r["motion_diff_vs_saved_model"][name]
        assert m["translation_m"] <= TRANS_M and m["rotation_rad"] <= ROT_RAD
        assert m["fx_px"] <= FX_PX
    # (No size ratio at this size: dynamic-range quantisation leaves tensors under 1024
    # elements in float32, i.e. all of this toy model's.)
    assert all(v > 0 for v in r["depth_bytes"].values())
    assert r["total_bytes"]["saved_model"] >= r["depth_bytes"]["saved_model"]
    assert (r["height"], r["width"]) == (16, 32)
    assert "litert_int8" in bench_deploy.format_table(r)


def _readme_litert_example() -> str:
    text = (REPO / "README.md").read_text()
    start = text.index("<!-- litert-example -->")
    block = text[start:].split("```python\n", 1)[1].split("```", 1)[0]
    return block


def test_readme_litert_example_runs_with_only_litert_and_numpy(exports, tmp_path):
    code = _readme_litert_example()
    assert len(code.strip().splitlines()) <= 10
    assert "models/kitti_litert" in code
    script = (_blocker(*_NO_TF, "st_monodepth", "cv2", "onnxruntime")
              + code.replace("models/kitti_litert", str(exports["litert"]))
              + "\nassert depth_m.ndim == 2 and depth_m.min() > 0 and T.shape == (4, 4)"
              + " and K.shape == (4,)\nprint('OK')\n")
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120,
                       cwd=tmp_path)
    assert r.returncode == 0 and "OK" in r.stdout, r.stderr[-3000:]


@pytest.mark.parametrize("fmt", ["onnx", "litert"])
def test_per_sequence_exports_carry_the_per_date_table(fmt, tmp_path):
    """The fixed-size formats of a per_sequence model: the learned K by date in their
    metadata (ONNX metadata_props are JSON-encoded one by one), the default from motion."""
    cfg = tiny_config("model.intrinsics_head=per_sequence",
                      "model.calibration_dates=['2011_09_26', '2011_09_30']")
    h, w = cfg.data.height, cfg.data.width
    set_precision(cfg.train.precision)
    model = build_model(cfg.model, h, w, seed=cfg.train.seed)
    model.sequence_intrinsics.raw.assign([[0.45, 1.05, 0.02, -0.03], [0.6, 1.3, -0.04, 0.05]])
    per_date, default = model.learned_calibrations()
    out = export.export_model(model, tmp_path / fmt, BASELINE, default, h, w, fmt=fmt)
    pred = predictors.open_model(out)
    assert pred.meta["intrinsics_head"] == "per_sequence"
    for date, k in per_date.items():
        np.testing.assert_allclose(pred.meta["intrinsics_per_calibration"][date], k, rtol=1e-6)
        np.testing.assert_allclose(pred.intrinsics_at(h, w, date), k, rtol=1e-6)
    frame = _frames((h, w), 1)[0]
    np.testing.assert_allclose(pred.motion(frame, frame)["intrinsics"], default, rtol=1e-4)
