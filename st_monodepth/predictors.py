"""Any exported model behind one per-frame interface: SavedModel, LiteRT or ONNX.

:func:`open_model` detects the format from the path:

* a directory with ``saved_model.pb`` -> SavedModel (needs TensorFlow);
* a ``.tflite`` file, or a directory holding ``depth.tflite`` -> LiteRT (needs only
  ``ai-edge-litert``; the ``st_monodepth.json`` sidecar next to the files is required);
* a ``.onnx`` file, or a directory holding ``depth.onnx`` -> ONNX (needs only ``onnxruntime``;
  the constants are the files' ``metadata_props``).

A predictor takes single RGB uint8 frames ``[H, W, 3]`` of any size. The fixed-size formats
run at the training size: frames are resized to it here (OpenCV area interpolation when
shrinking, bilinear when enlarging, close to the SavedModel's antialiased bilinear resize but
not bit-identical), and the outputs are mapped back to the input size (depth is metric and
resized as is; disparity in pixels scales with the width; intrinsics follow
``geometry.scale_intrinsics``' pixel-centre convention).
"""
from __future__ import annotations

import abc
import json
import os
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError, STError

SIDECAR = "st_monodepth.json"
LITERT_FILES = {"depth": "depth.tflite", "motion": "motion.tflite"}
ONNX_FILES = {"depth": "depth.onnx", "motion": "motion.onnx"}


class ModelError(STError, ValueError):
    """The path is not an exported model this module can open."""


def scale_intrinsics(k: np.ndarray, sx: float, sy: float) -> np.ndarray:
    """NumPy twin of ``geometry.scale_intrinsics``: fx, fy, x0, y0 of an image resized by
    (sx, sy) = new size / old size, pixel centres at integers."""
    fx, fy, x0, y0 = np.asarray(k, np.float64)
    return np.array([fx * sx, fy * sy, (x0 + 0.5) * sx - 0.5, (y0 + 0.5) * sy - 0.5])


def intrinsics_for_date(meta: dict, date: str | None) -> np.ndarray:
    """An export's learned K (fx, fy, x0, y0, pixels of the training size) for footage of a
    drive date: the date's own K for a per_sequence export that learned one, otherwise
    ``intrinsics_train`` (a per_sequence export's default, the mean of its learned K; the
    one K of any other export)."""
    per_date = meta.get("intrinsics_per_calibration") or {}
    return np.asarray(per_date.get(date, meta["intrinsics_train"]), np.float64)


def _resize(img: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    if img.shape[:2] == tuple(hw):
        return img
    shrink = hw[0] * hw[1] < img.shape[0] * img.shape[1]
    return cv2.resize(img, (hw[1], hw[0]), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


def _check_frame(frame: np.ndarray) -> np.ndarray:
    frame = np.asarray(frame)
    if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
        raise InputError(f"a frame must be RGB uint8 [H, W, 3], got {frame.dtype} {frame.shape}")
    if frame.shape[0] == 0 or frame.shape[1] == 0:
        raise InputError(f"a frame must have at least one pixel, got {frame.shape}")
    return frame


class Predictor(abc.ABC):
    """Per-frame depth and per-pair motion of an exported model.

    ``meta``: the export's constants (``baseline_m``, ``train_height``, ``train_width``,
    ``intrinsics_train`` = fx, fy, x0, y0 in pixels of the training size, ...).
    ``format``: ``saved_model``, ``litert`` or ``onnx``. ``has_motion``: False for a lone
    depth file.
    """
    format = ""
    has_motion = True

    def __init__(self, meta: dict, source: Path):
        missing = [k for k in ("baseline_m", "train_height", "train_width", "intrinsics_train")
                   if k not in meta]
        if missing:
            raise ModelError(f"{source}: the export's metadata lacks {', '.join(missing)}")
        self.meta, self.source = meta, source
        self.train_hw = (int(meta["train_height"]), int(meta["train_width"]))

    @abc.abstractmethod
    def depth(self, frame: np.ndarray) -> dict:
        """``frame`` RGB uint8 ``[H, W, 3]`` -> ``depth`` (m) and ``disparity`` (px),
        float32 ``[H, W]``."""

    @abc.abstractmethod
    def motion(self, frame_t: np.ndarray, frame_t_prime: np.ndarray) -> dict:
        """Two frames of one size -> ``T_t_prime_to_t`` ``[4, 4]`` (m), ``rotation`` (rad),
        ``translation`` (m) ``[3]`` and ``intrinsics`` ``[4]`` in pixels of the input size."""

    def intrinsics_at(self, height: int, width: int, date: str | None = None) -> np.ndarray:
        """The learned intrinsics (the training run's mean; with ``date``, that drive date's
        K if the export learned one per date: :func:`intrinsics_for_date`) in pixels of an
        ``height x width`` image."""
        th, tw = self.train_hw
        return scale_intrinsics(intrinsics_for_date(self.meta, date), width / tw, height / th)


class SavedModelPredictor(Predictor):
    format = "saved_model"

    def __init__(self, path: Path):
        import tensorflow as tf
        self._tf = tf
        try:
            self._model = tf.saved_model.load(str(path))
        except (OSError, IOError, ValueError) as e:
            raise ModelError(f"{path} is not a SavedModel written by tools/export.py: {e}") from e
        meta_path = path / SIDECAR
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {
            "baseline_m": float(self._model.baseline_m.numpy()),
            "intrinsics_train": self._model.intrinsics_train.numpy().tolist(),
            "train_height": int(self._model.train_height.numpy()),
            "train_width": int(self._model.train_width.numpy())}
        if "observability" not in meta and hasattr(self._model, "observability_json"):
            meta["observability"] = json.loads(self._model.observability_json.numpy())
        super().__init__(meta, path)

    def depth(self, frame):
        d = self._model.depth(self._tf.constant(_check_frame(frame)[None]))
        return {k: d[k].numpy()[0] for k in ("depth", "disparity")}

    def motion(self, frame_t, frame_t_prime):
        m = self._model.motion(self._tf.constant(_check_frame(frame_t)[None]),
                               self._tf.constant(_check_frame(frame_t_prime)[None]))
        return {k: v.numpy()[0] for k, v in m.items()}


class _FixedSizePredictor(Predictor):
    """Shared resizing around a runtime that takes uint8 ``[1, Ht, Wt, 3]`` only."""

    @abc.abstractmethod
    def _run(self, network: str, feeds: dict) -> dict:
        """Run ``network`` (``depth`` or ``motion``) on named uint8 inputs -> named outputs."""

    def depth(self, frame):
        frame = _check_frame(frame)
        h, w = frame.shape[:2]
        out = self._run("depth", {"image": _resize(frame, self.train_hw)[None]})
        depth, disp = out["depth"][0], out["disparity"][0]
        if (h, w) != self.train_hw:
            depth = cv2.resize(depth, (w, h), interpolation=cv2.INTER_LINEAR)
            disp = cv2.resize(disp, (w, h), interpolation=cv2.INTER_LINEAR) * (w / self.train_hw[1])
        return {"depth": depth.astype(np.float32), "disparity": disp.astype(np.float32)}

    def motion(self, frame_t, frame_t_prime):
        frame_t, frame_t_prime = _check_frame(frame_t), _check_frame(frame_t_prime)
        if frame_t.shape != frame_t_prime.shape:
            raise ValueError(f"motion needs two frames of one size, got {frame_t.shape} and "
                             f"{frame_t_prime.shape}")
        if not self.has_motion:
            raise ModelError(f"{self.source}: no motion network next to the depth network")
        out = self._run("motion", {"image_t": _resize(frame_t, self.train_hw)[None],
                                   "image_t_prime": _resize(frame_t_prime, self.train_hw)[None]})
        out = {k: np.asarray(v)[0] for k, v in out.items()}
        h, w = frame_t.shape[:2]
        out["intrinsics"] = scale_intrinsics(out["intrinsics"], w / self.train_hw[1],
                                             h / self.train_hw[0]).astype(np.float32)
        return out


class LiteRTPredictor(_FixedSizePredictor):
    """``depth.tflite`` / ``motion.tflite`` through ``ai_edge_litert`` (XNNPACK on CPU)."""
    format = "litert"

    def __init__(self, directory: Path, num_threads: int | None = None):
        sidecar = directory / SIDECAR
        if not sidecar.exists():
            raise ModelError(f"{sidecar} is missing: the LiteRT export's constants (baseline, "
                             "training size, intrinsics) are in that sidecar")
        meta = json.loads(sidecar.read_text())
        super().__init__(meta, directory)
        from ai_edge_litert.interpreter import Interpreter
        files = {**LITERT_FILES, **meta.get("files", {})}
        self._runners = {}
        for network, name in files.items():
            path = directory / name
            if not path.exists():
                if network == "depth":
                    raise ModelError(f"{path} is missing (listed in {sidecar})")
                self.has_motion = False
                continue
            interp = Interpreter(model_path=str(path), num_threads=num_threads)
            self._runners[network] = interp.get_signature_runner()

    def _run(self, network, feeds):
        return self._runners[network](**feeds)


class OnnxPredictor(_FixedSizePredictor):
    """``depth.onnx`` / ``motion.onnx`` through ``onnxruntime`` (CPU provider)."""
    format = "onnx"

    def __init__(self, directory: Path, num_threads: int | None = None):
        import onnxruntime as ort
        opts = ort.SessionOptions()
        if num_threads:
            opts.intra_op_num_threads = int(num_threads)
        self._sessions = {}
        meta = None
        for network, name in ONNX_FILES.items():
            path = directory / name
            if not path.exists():
                continue
            sess = ort.InferenceSession(str(path), sess_options=opts,
                                        providers=["CPUExecutionProvider"])
            self._sessions[network] = sess
            if meta is None:
                props = sess.get_modelmeta().custom_metadata_map
                meta = {k: json.loads(v) for k, v in props.items()}
        if "depth" not in self._sessions:
            raise ModelError(f"{directory / ONNX_FILES['depth']} is missing")
        super().__init__(meta or {}, directory)
        self.has_motion = "motion" in self._sessions

    def _run(self, network, feeds):
        sess = self._sessions[network]
        names = [o.name for o in sess.get_outputs()]
        return dict(zip(names, sess.run(names, feeds)))


def detect_format(path: str | os.PathLike) -> tuple[str, Path]:
    """``(format, directory)`` of an exported model path (module docstring)."""
    path = Path(path)
    if not path.exists():
        raise ModelError(f"model {path} does not exist")
    if path.is_file():
        if path.suffix == ".tflite":
            return "litert", path.parent
        if path.suffix == ".onnx":
            return "onnx", path.parent
        raise ModelError(f"{path} is a file but not a .tflite or .onnx model")
    if (path / "saved_model.pb").exists():
        return "saved_model", path
    if (path / LITERT_FILES["depth"]).exists():
        return "litert", path
    if (path / ONNX_FILES["depth"]).exists():
        return "onnx", path
    raise ModelError(f"{path} is not an exported model: no saved_model.pb, "
                     f"{LITERT_FILES['depth']} or {ONNX_FILES['depth']} in it")


def open_model(path: str | os.PathLike, num_threads: int | None = None) -> Predictor:
    """The :class:`Predictor` for an exported model path of any format."""
    fmt, directory = detect_format(path)
    if fmt == "saved_model":
        return SavedModelPredictor(directory)
    if fmt == "litert":
        return LiteRTPredictor(directory, num_threads)
    return OnnxPredictor(directory, num_threads)
