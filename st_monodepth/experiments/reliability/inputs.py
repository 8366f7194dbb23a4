"""Bad inputs to an exported model and to ``run_inference`` (the code behind tools/infer.py).

Each case must give a clear error (an ``STError`` that says what is wrong) or the documented
behaviour (any frame size is resized to the training size and back), never a crash; after a
failed inference run every file in the output folder must be whole (decodes, no ``.tmp``).
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np

from . import runs as R


def tiny_export(work: Path) -> Path:
    """An untrained tiny model exported as a SavedModel (behaviour, not accuracy, is tested)."""
    from st_monodepth.export import export_model
    from st_monodepth.model import build_model
    out = work / "inputs_model"
    if not (out / "saved_model.pb").exists():
        cfg = R.tiny_config()
        h, w = cfg.data.height, cfg.data.width
        model = build_model(cfg.model, h, w, seed=0)
        export_model(model, out, 0.54, [0.58 * w, 1.92 * h, 0.5 * w, 0.5 * h], h, w)
    return out


def _frames(n: int, h: int = 32, w: int = 128, seed: int = 0) -> list[np.ndarray]:
    rng = np.random.default_rng(seed)
    return [cv2.GaussianBlur((rng.random((h, w, 3)) * 255).astype(np.uint8), (5, 5), 0)
            for _ in range(n)]


def _video_with_bad_frame(path: Path, n: int = 6, bad: int = 2) -> Path:
    """An MJPEG AVI whose frame ``bad`` has its JPEG data zeroed."""
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, (128, 32))
    for f in _frames(n):
        writer.write(f)
    writer.release()
    blob = bytearray(path.read_bytes())
    starts = [i for i in range(len(blob) - 1) if blob[i] == 0xFF and blob[i + 1] == 0xD8]
    blob[starts[bad] + 2: starts[bad] + 600] = bytes(598)
    path.write_bytes(bytes(blob))
    return path


def _folder(path: Path, sizes: list[tuple[int, int]], corrupt: int | None = None) -> Path:
    path.mkdir(parents=True, exist_ok=True)
    for i, (h, w) in enumerate(sizes):
        cv2.imwrite(str(path / f"{i:04d}.png"), _frames(1, h, w, seed=i)[0])
    if corrupt is not None:
        (path / f"{corrupt:04d}.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return path


def _whole_outputs(out: Path) -> list[str]:
    """Files under ``out`` that are not whole: leftovers or files that do not decode."""
    bad = []
    for f in out.rglob("*"):
        if f.is_dir():
            continue
        if f.suffix == ".tmp" or f.name.endswith(".tmp"):
            bad.append(f.name)
        elif f.suffix in (".png", ".jpg") and cv2.imread(str(f), cv2.IMREAD_UNCHANGED) is None:
            bad.append(f.name)
        elif f.suffix == ".json":
            try:
                json.loads(f.read_text())
            except ValueError:
                bad.append(f.name)
    return bad


def check_bad_inputs(work: Path) -> dict:
    import tensorflow as tf
    from st_monodepth.errors import STError
    from st_monodepth.inference import run_inference
    from st_monodepth.predictors import open_model
    model_dir = tiny_export(work)
    predictor = open_model(model_dir)
    cases: list = []

    def frame_case(name, frame, expect_shape=None):
        try:
            d = predictor.depth(frame)
            ok = expect_shape is not None and d["depth"].shape == expect_shape and \
                np.all(np.isfinite(d["depth"]))
            R._case(cases, name, ok, f"resized: depth {d['depth'].shape} (documented)")
        except STError as e:
            R._case(cases, name, expect_shape is None, f"refused: {e}")
        except Exception as e:   # noqa: BLE001 - a crash is what is being counted
            R._case(cases, name, False, f"crash {type(e).__name__}: {e}")

    frame = _frames(1)[0]
    frame_case("float64 frame", frame.astype(np.float64))
    frame_case("int32 frame", frame.astype(np.int32))
    frame_case("rank-2 (grey) frame", frame[..., 0])
    frame_case("rank-4 frame (a batch)", frame[None])
    frame_case("4-channel frame", np.concatenate([frame, frame[..., :1]], -1))
    frame_case("1-channel frame", frame[..., :1])
    frame_case("empty frame 0x0", np.zeros((0, 0, 3), np.uint8))
    frame_case("1x1 image", frame[:1, :1], (1, 1))
    frame_case("10,000-pixel-wide image", np.tile(frame[:4], (1, 79, 1))[:, :10000], (4, 10000))
    try:
        d = predictor._model.depth(tf.zeros([0, 32, 128, 3], tf.uint8))
        R._case(cases, "empty batch [0, H, W, 3] (SavedModel)", d["depth"].shape[0] == 0,
                f"empty outputs {tuple(d['depth'].shape)}")
    except Exception as e:   # noqa: BLE001
        R._case(cases, "empty batch [0, H, W, 3] (SavedModel)", False,
                f"{type(e).__name__}: {str(e).splitlines()[0]}")
    inputs = {
        "video with an undecodable frame in the middle": _video_with_bad_frame(work / "bad.avi"),
        "folder with mixed image sizes": _folder(work / "mixed", [(32, 128), (32, 128), (40, 100)]),
        "folder with a corrupt image in the middle": _folder(work / "corrupt", [(32, 128)] * 4, 2),
        "empty folder": _folder(work / "empty", []),
        "text file as input": _text(work / "notes.txt"),
    }
    for name, path in inputs.items():
        out = work / f"infer_{path.stem}"
        shutil.rmtree(out, ignore_errors=True)
        try:
            s = run_inference(model_dir, path, out)
            R._case(cases, name, False, f"ran on {s['frames']} frames without a word")
        except STError as e:
            broken = _whole_outputs(out) if out.exists() else []
            R._case(cases, name, not broken, f"refused: {e}; broken outputs: {broken or 'none'}")
        except Exception as e:   # noqa: BLE001
            R._case(cases, name, False, f"crash {type(e).__name__}: {e}")
    return R._summary(cases)


def _text(path: Path) -> Path:
    path.write_text("not a video\n")
    return path
