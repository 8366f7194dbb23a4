"""SavedModel export, and the small helpers ``tools/infer.py`` builds on.

The exported directory loads with plain ``tf.saved_model.load`` (no project import) and has:

* ``depth(image)`` — ``image``: ``[N, H, W, 3]`` RGB, uint8 (0..255) or float32 (0..1), any
  H, W. Returns ``depth`` (metres, ``[N, H, W]``) and ``disparity`` (pixels at the input
  width, ``[N, H, W]``). Depth is ``baseline_m * fx / disparity_px`` with the learned focal
  length (the training run's running mean of the intrinsics head) and the training baseline,
  both stored in the model. Because the network's disparity is a fraction of the image width,
  the metric depth does not depend on the input size.
* ``motion(image_t, image_t_prime)`` — two ``[N, H, W, 3]`` batches. Returns ``T_t_prime_to_t``
  (``[N, 4, 4]``: maps points in the camera at t' to the camera at t, metres; for a video with
  t' = previous frame, the camera pose chains as ``P_t = P_t' @ inv(T)``), ``rotation``
  (axis-angle, rad) and ``translation`` (m), and ``intrinsics`` ``[N, 4]`` = fx, fy, x0, y0 in
  pixels **of the input size**.
* Constants: ``baseline_m``, ``train_height``, ``train_width``, ``intrinsics_train``
  (fx, fy, x0, y0 at the training resolution).

uint8 and float32 inputs are separate concrete functions of the same ``tf.function``; the
serving signatures are ``depth``, ``depth_uint8``, ``motion`` and ``motion_uint8``.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import tensorflow as tf

from . import geometry


def _to_float(image):
    if image.dtype == tf.uint8:
        return tf.cast(image, tf.float32) / 255.0
    return tf.cast(image, tf.float32)


class DepthMotionModule(tf.Module):
    """The exported object. Works on any input size by resizing to the training size."""

    def __init__(self, model, baseline_m: float, intrinsics_train, train_height: int,
                 train_width: int):
        super().__init__(name="st_monodepth")
        self.model = model
        self.baseline_m = tf.Variable(float(baseline_m), trainable=False, name="baseline_m")
        self.intrinsics_train = tf.Variable(np.asarray(intrinsics_train, np.float32),
                                            trainable=False, name="intrinsics_train")
        self.train_height = tf.Variable(int(train_height), trainable=False, name="train_height")
        self.train_width = tf.Variable(int(train_width), trainable=False, name="train_width")
        self._hw = (int(train_height), int(train_width))

    def _prepare(self, image):
        image = _to_float(image)
        return tf.image.resize(image, self._hw, method="bilinear", antialias=True)

    def _depth(self, image):
        shape = tf.shape(image)
        h, w = shape[1], shape[2]
        disp = tf.cast(self.model.depth(self._prepare(image))[0][..., 0:1], tf.float32)
        disp = tf.image.resize(disp, tf.stack([h, w]), method="bilinear")[..., 0]
        w_f = tf.cast(w, tf.float32)
        disp_px = disp * w_f
        fx_in = self.intrinsics_train[0] * w_f / tf.cast(self.train_width, tf.float32)
        depth = self.baseline_m * fx_in / tf.maximum(disp_px, 1e-6)
        return {"depth": depth, "disparity": disp_px}

    def _motion(self, image_t, image_t_prime):
        shape = tf.shape(image_t)
        h, w = tf.cast(shape[1], tf.float32), tf.cast(shape[2], tf.float32)
        out = self.model.motion(self._prepare(image_t), self._prepare(image_t_prime))
        rot = tf.cast(out["rotation"], tf.float32)
        trans = tf.cast(out["translation"], tf.float32)
        intr = tf.cast(out["intrinsics"], tf.float32)
        sx = w / tf.cast(self.train_width, tf.float32)
        sy = h / tf.cast(self.train_height, tf.float32)
        return {"T_t_prime_to_t": geometry.pose_vec_to_matrix(rot, trans),
                "rotation": rot, "translation": trans,
                "intrinsics": geometry.scale_intrinsics(intr, sx, sy)}

    @tf.function(jit_compile=False)
    def depth(self, image):
        return self._depth(image)

    @tf.function(jit_compile=False)
    def motion(self, image_t, image_t_prime):
        return self._motion(image_t, image_t_prime)


def export_saved_model(model, out_dir: str | os.PathLike, baseline_m: float, intrinsics_train,
                       train_height: int, train_width: int, metadata: dict | None = None) -> Path:
    """Write the SavedModel (and ``st_monodepth.json`` with human-readable metadata)."""
    out_dir = Path(out_dir)
    module = DepthMotionModule(model, baseline_m, intrinsics_train, train_height, train_width)
    img = lambda dt: tf.TensorSpec([None, None, None, 3], dt)
    signatures = {}
    for suffix, dt in (("", tf.float32), ("_uint8", tf.uint8)):
        signatures["depth" + suffix] = module.depth.get_concrete_function(img(dt))
        signatures["motion" + suffix] = module.motion.get_concrete_function(img(dt), img(dt))
    signatures["serving_default"] = signatures["depth"]
    tf.saved_model.save(module, str(out_dir), signatures=signatures)
    meta = {"baseline_m": float(baseline_m),
            "intrinsics_train": [float(v) for v in np.asarray(intrinsics_train)],
            "train_height": int(train_height), "train_width": int(train_width),
            "pose_convention": "T_t_prime_to_t maps points from camera t' to camera t (metres)",
            **(metadata or {})}
    (out_dir / "st_monodepth.json").write_text(json.dumps(meta, indent=2))
    return out_dir


def export_run(run_dir: str | os.PathLike, out_dir: str | os.PathLike,
               baseline_m: float | None = None) -> Path:
    """Export a training run's latest checkpoint.

    The baseline is the one the run trained with (the mean of its data, stored in
    ``RUN/data_info.json`` by the trainer CLI) unless given.
    """
    from .training import load_trained_model
    run_dir = Path(run_dir)
    model, cfg, intr = load_trained_model(run_dir)
    info_path = run_dir / "data_info.json"
    info = json.loads(info_path.read_text()) if info_path.exists() else {}
    if baseline_m is None:
        if "baseline_m" not in info:
            raise ValueError(f"{info_path} has no baseline_m; pass the stereo baseline explicitly")
        baseline_m = float(info["baseline_m"])
    if not np.all(np.isfinite(intr)) or intr[0] <= 0:
        raise ValueError(f"run {run_dir} has no valid learned intrinsics ({intr}); was it trained?")
    return export_saved_model(model, out_dir, baseline_m, intr, cfg.data.height, cfg.data.width,
                              metadata={"run": str(run_dir), "arch": cfg.model.arch})


def load_predictor(run: str | os.PathLike | None = None, model: str | os.PathLike | None = None):
    """Something with the exported ``depth`` / ``motion`` interface.

    ``run``: an in-process module built from a training run (same code path as the export);
    ``model``: a SavedModel directory written by :func:`export_saved_model`. Exactly one.
    Also returns the metadata dict (baseline, training size, learned intrinsics).
    """
    if (run is None) == (model is None):
        raise ValueError("give exactly one of a training run (--run) or a SavedModel (--model)")
    if run is not None:
        from .training import load_trained_model
        net, cfg, intr = load_trained_model(run)
        info_path = Path(run) / "data_info.json"
        if not info_path.exists():
            raise FileNotFoundError(f"{info_path} is missing; cannot know the training baseline")
        baseline = float(json.loads(info_path.read_text())["baseline_m"])
        module = DepthMotionModule(net, baseline, intr, cfg.data.height, cfg.data.width)
        meta = {"baseline_m": baseline, "intrinsics_train": [float(v) for v in intr],
                "train_height": cfg.data.height, "train_width": cfg.data.width,
                "run": str(run), "arch": cfg.model.arch}
        return module, meta
    model = Path(model)
    if not (model / "saved_model.pb").exists():
        raise FileNotFoundError(f"{model} is not a SavedModel directory (no saved_model.pb)")
    loaded = tf.saved_model.load(str(model))
    meta_path = model / "st_monodepth.json"
    meta = json.loads(meta_path.read_text()) if meta_path.exists() else {
        "baseline_m": float(loaded.baseline_m.numpy()),
        "intrinsics_train": loaded.intrinsics_train.numpy().tolist(),
        "train_height": int(loaded.train_height.numpy()),
        "train_width": int(loaded.train_width.numpy())}
    return loaded, meta
