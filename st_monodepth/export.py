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
  (fx, fy, x0, y0 at the training resolution), ``intrinsics_mode`` (``learned`` or
  ``calibrated``), ``intrinsics_head`` (``fc`` or ``per_sequence``) and
  ``observability_json``: the training run's ``observability.json`` (whether its footage
  determined each intrinsic, :mod:`st_monodepth.observability`), e.g.
  ``json.loads(tf.saved_model.load(d).observability_json.numpy())``.
* ``intrinsics_head=per_sequence`` (one learned K per drive date): also
  ``calibration_dates`` (string ``[C]``) and ``intrinsics_per_calibration`` (``[C, 4]``, pixels
  of the training size, row i for date i), and ``st_monodepth.json`` lists them by date
  (``intrinsics_per_calibration``). ``intrinsics_train`` is then the model's default K, the
  mean of the C learned ones, which is also what ``motion`` returns and ``depth`` uses
  (they take no date); for a known date read its K from the table
  (``predictors.intrinsics_for_date``).

uint8 and float32 inputs are separate concrete functions of the same ``tf.function``; the
serving signatures are ``depth``, ``depth_uint8``, ``motion`` and ``motion_uint8``.

The fixed-size formats (LiteRT, ONNX: ``export_litert.py``, ``export_onnx.py``) are built from
the same module's ``fixed_depth`` / ``fixed_motion`` functions: uint8 input of exactly the
training size, no resizing in the graph (the antialiased resize is not a LiteRT builtin, and a
robot's camera has one size anyway), the same outputs. At the training size they compute what
``depth`` / ``motion`` compute (the resizes there are identities).
"""
from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import tensorflow as tf

from . import geometry
from .errors import STError
from .convolutions import flipped_deconv_kernel
from .layers import convolutions_only, pre_flipped_kernels, stride1_deconvs
from .observability import unknown_observability
from .rundir import RunDir, staged_dir

POSE_CONVENTION = "T_t_prime_to_t maps points from camera t' to camera t (metres)"
# The metadata's word on a per_sequence export's default K (docs/architecture.md).
PER_CALIBRATION_DEFAULT = ("intrinsics_train: the mean of intrinsics_per_calibration, what a "
                           "date not listed gets and what depth and motion use")


class ExportError(STError, RuntimeError):
    """A part of the network cannot be expressed in the requested format (names the op)."""


def _to_float(image):
    if image.dtype == tf.uint8:
        return tf.cast(image, tf.float32) / 255.0
    return tf.cast(image, tf.float32)


def _resize(images, size, antialias: bool = False):
    """Bilinear ``tf.image.resize`` of ``images [N, H, W, C]`` to ``size`` (H', W'), skipped
    where ``images`` already has that size: the resize is then an identity (to 6e-8 with
    antialiasing) that still cost a pass over the frame, 1.5-3 ms at 512x256
    (results/inference_overheads). The sizes are compared when the graph runs: the signatures
    take any size."""
    same = tf.reduce_all(tf.equal(tf.shape(images)[1:3], size))
    return tf.cond(same, lambda: tf.identity(images),
                   lambda: tf.image.resize(images, size, method="bilinear", antialias=antialias))


def _with_structure(flat_fn, structure):
    """``flat_fn`` (returns a flat list of tensors) returning ``structure``'s dict instead."""
    def named(*images):
        return tf.nest.pack_sequence_as(structure, flat_fn(*images))
    return named


class DepthMotionModule(tf.Module):
    """The exported object. Works on any input size by resizing to the training size."""

    def __init__(self, model, baseline_m: float, intrinsics_train, train_height: int,
                 train_width: int, observability: dict | None = None):
        super().__init__(name="st_monodepth")
        self.model = model
        self.baseline_m = tf.Variable(float(baseline_m), trainable=False, name="baseline_m")
        self.intrinsics_train = tf.Variable(np.asarray(intrinsics_train, np.float32),
                                            trainable=False, name="intrinsics_train")
        self.train_height = tf.Variable(int(train_height), trainable=False, name="train_height")
        self.train_width = tf.Variable(int(train_width), trainable=False, name="train_width")
        self._hw = (int(train_height), int(train_width))
        mode = getattr(getattr(model, "cfg", None), "intrinsics", "learned")
        # Kept as text: tf.Module would wrap a dict attribute for tracking.
        self._observability_text = json.dumps(observability if observability is not None
                                              else unknown_observability(mode))
        self._intrinsics_mode = mode
        self.intrinsics_mode = tf.Variable(mode, trainable=False, name="intrinsics_mode")
        self._intrinsics_head = getattr(getattr(model, "cfg", None), "intrinsics_head", "fc")
        self.intrinsics_head = tf.Variable(self._intrinsics_head, trainable=False,
                                           name="intrinsics_head")
        per_calibration = _per_calibration(model, intrinsics_train)
        # JSON text for the reason the observability is (tf.Module wraps a dict attribute).
        self._per_calibration_text = json.dumps(per_calibration)
        if per_calibration is not None:
            self.calibration_dates = tf.Variable(list(per_calibration), trainable=False,
                                                 name="calibration_dates")
            self.intrinsics_per_calibration = tf.Variable(
                np.asarray(list(per_calibration.values()), np.float32), trainable=False,
                name="intrinsics_per_calibration")
        self.observability_json = tf.Variable(self._observability_text, trainable=False,
                                              name="observability_json")
        # The depth signatures run the decoder's stride-1 transposed convolutions as
        # forward convolutions on kernels flipped once, here (layers.pre_flipped_kernels).
        self.flipped_deconv_kernels = [
            tf.Variable(flipped_deconv_kernel(layer.kernel), trainable=False,
                        name=f"{layer.name}_flipped") for layer in stride1_deconvs(model)]
        # Constants for the fixed-size graphs: LiteRT keeps tf.Variables as resource variables
        # that its interpreter only fills through a separate initialiser subgraph.
        self._baseline = float(baseline_m)
        self._intrinsics = [float(v) for v in np.asarray(intrinsics_train, np.float32)]

    def _prepare(self, image):
        image = _resize(_to_float(image), self._hw, antialias=True)
        return tf.ensure_shape(image, [None, *self._hw, 3])

    def _disparity(self, image_train_size):
        """``[N, Ht, Wt, 3]`` float (0..1) -> left disparity ``[N, Ht, Wt, 1]``, fraction of W."""
        return tf.cast(self.model.depth(image_train_size)[0][..., 0:1], tf.float32)

    def _metric(self, disp_fraction, width, baseline_m, fx_train):
        """Disparity (fraction of ``width``) -> ``{"depth": m, "disparity": px}``."""
        w_f = tf.cast(width, tf.float32)
        disp_px = disp_fraction * w_f
        fx_in = fx_train * w_f / float(self._hw[1])
        depth = baseline_m * fx_in / tf.maximum(disp_px, 1e-6)
        return {"depth": depth, "disparity": disp_px}

    def _pose(self, out):
        """The motion network's dict -> float32 pose, with the 4x4 transform."""
        rot = tf.cast(out["rotation"], tf.float32)
        trans = tf.cast(out["translation"], tf.float32)
        return {"T_t_prime_to_t": geometry.pose_vec_to_matrix(rot, trans),
                "rotation": rot, "translation": trans,
                "intrinsics": tf.cast(out["intrinsics"], tf.float32)}

    def _depth(self, image):
        shape = tf.shape(image)
        h, w = shape[1], shape[2]

        def compute():
            disp = self._disparity(self._prepare(image))
            disp = _resize(disp, tf.stack([h, w]))[..., 0]
            return self._metric(disp, w, self.baseline_m, self.intrinsics_train[0])

        empty = tf.zeros(tf.stack([0, h, w]))
        return _unless_empty(shape[0], compute, {"depth": empty, "disparity": empty})

    def _motion(self, image_t, image_t_prime):
        shape = tf.shape(image_t)
        h, w = tf.cast(shape[1], tf.float32), tf.cast(shape[2], tf.float32)

        def compute():
            out = self._pose(self.model.motion(self._prepare(image_t),
                                               self._prepare(image_t_prime)))
            sx = w / tf.cast(self.train_width, tf.float32)
            sy = h / tf.cast(self.train_height, tf.float32)
            out["intrinsics"] = geometry.scale_intrinsics(out["intrinsics"], sx, sy)
            return out

        empty = {"T_t_prime_to_t": tf.zeros([0, 4, 4]), "rotation": tf.zeros([0, 3]),
                 "translation": tf.zeros([0, 3]), "intrinsics": tf.zeros([0, 4])}
        return _unless_empty(shape[0], compute, empty)

    @tf.function(jit_compile=False)
    def depth(self, image):
        with pre_flipped_kernels(self.model, self.flipped_deconv_kernels):
            return self._depth(image)

    @tf.function(jit_compile=False)
    def motion(self, image_t, image_t_prime):
        return self._motion(image_t, image_t_prime)

    # -- the fixed-size graphs of the LiteRT and ONNX exports --------------------------------
    def fixed_spec(self, batch: int | None = 1) -> tf.TensorSpec:
        """uint8 ``[batch, Ht, Wt, 3]``: the only input the fixed-size graphs take."""
        return tf.TensorSpec([batch, *self._hw, 3], tf.uint8)

    def fixed_depth(self, image):
        """uint8 ``[N, Ht, Wt, 3]`` -> ``depth`` (m) and ``disparity`` (px), ``[N, Ht, Wt]``."""
        return self._metric(self._disparity(_to_float(image))[..., 0], self._hw[1],
                            self._baseline, self._intrinsics[0])

    def fixed_motion(self, image_t, image_t_prime):
        """Two uint8 ``[N, Ht, Wt, 3]`` -> the ``motion`` outputs, intrinsics in pixels of
        the training size."""
        return self._pose(self.model.motion(_to_float(image_t), _to_float(image_t_prime)))

    def fixed_functions(self, batch: int | None = 1) -> dict:
        """``{"depth": (fn, specs), "motion": (fn, specs)}``: the fixed-size graphs as
        ``tf.function`` s with the weights frozen into constants, and their input specs.

        Frozen because the LiteRT converter kept this model's Keras 3 variables (which share
        one name per layer type) as resource variables: the interpreter then reads
        uninitialised ones and every output is NaN. The frozen graph is variable-free, so the
        converters see plain constants, and the wrapper restores the named outputs. Traced with
        convolutions on every map size (:func:`st_monodepth.layers.convolutions_only`), which
        the converters quantise.
        """
        from tensorflow.python.framework.convert_to_constants import \
            convert_variables_to_constants_v2
        spec = self.fixed_spec(batch)
        graphs = {"depth": (self.fixed_depth, ("image",)),
                  "motion": (self.fixed_motion, ("image_t", "image_t_prime"))}
        out = {}
        for name, (fn, inputs) in graphs.items():
            specs = [tf.TensorSpec.from_spec(spec, n) for n in inputs]
            with convolutions_only(self.model):
                concrete = tf.function(fn, autograph=False).get_concrete_function(*specs)
            frozen = convert_variables_to_constants_v2(concrete)
            out[name] = (tf.function(_with_structure(frozen, concrete.structured_outputs),
                                     input_signature=specs, autograph=False), specs)
        return out

    def _per_calibration_metadata(self) -> dict:
        per_calibration = json.loads(self._per_calibration_text)
        if per_calibration is None:
            return {}
        return {"intrinsics_per_calibration": per_calibration,
                "intrinsics_default": PER_CALIBRATION_DEFAULT}

    def metadata(self) -> dict:
        """The constants every export carries (JSON-serialisable)."""
        return {"baseline_m": self._baseline, "intrinsics_train": list(self._intrinsics),
                "train_height": self._hw[0], "train_width": self._hw[1],
                "pose_convention": POSE_CONVENTION,
                "intrinsics_mode": self._intrinsics_mode,
                "intrinsics_head": self._intrinsics_head,
                **self._per_calibration_metadata(),
                "observability": json.loads(self._observability_text)}


def _per_calibration(model, intrinsics_train) -> dict[str, list[float]] | None:
    """A per_sequence model's learned K by date (pixels of the training size), after checking
    that ``intrinsics_train`` is its default K (else depth and motion would disagree); None
    for the other heads."""
    learned = getattr(model, "learned_calibrations", lambda: None)()
    if learned is None:
        return None
    per_date, default = learned
    if not np.allclose(np.asarray(intrinsics_train, np.float64), default, rtol=1e-5):
        raise ExportError(f"intrinsics_train {list(np.asarray(intrinsics_train))} is not this "
                          f"per_sequence model's default K {default.tolist()} (the mean of its "
                          "learned per-date K, what training.load_trained_model returns)")
    return {date: [float(v) for v in k] for date, k in per_date.items()}


def export_saved_model(model, out_dir: str | os.PathLike, baseline_m: float, intrinsics_train,
                       train_height: int, train_width: int, metadata: dict | None = None,
                       observability: dict | None = None) -> Path:
    """Write the SavedModel (and ``st_monodepth.json`` with human-readable metadata)."""
    out_dir = Path(out_dir)
    module = DepthMotionModule(model, baseline_m, intrinsics_train, train_height, train_width,
                               observability)
    img = lambda dt: tf.TensorSpec([None, None, None, 3], dt)
    signatures = {}
    for suffix, dt in (("", tf.float32), ("_uint8", tf.uint8)):
        signatures["depth" + suffix] = module.depth.get_concrete_function(img(dt))
        signatures["motion" + suffix] = module.motion.get_concrete_function(img(dt), img(dt))
    signatures["serving_default"] = signatures["depth"]
    tf.saved_model.save(module, str(out_dir), signatures=signatures)
    meta = {**module.metadata(), "format": "saved_model", **(metadata or {})}
    (out_dir / "st_monodepth.json").write_text(json.dumps(meta, indent=2))
    return out_dir


FORMATS = ("saved_model", "litert", "onnx")


def export_model(model, out_dir: str | os.PathLike, baseline_m: float, intrinsics_train,
                 train_height: int, train_width: int, fmt: str = "saved_model",
                 quantize: str = "none", metadata: dict | None = None,
                 observability: dict | None = None) -> Path:
    """Write ``model`` in one of :data:`FORMATS` to ``out_dir`` (a directory).

    ``saved_model``: :func:`export_saved_model`. ``litert``: ``depth.tflite``,
    ``motion.tflite`` and the ``st_monodepth.json`` sidecar (``export_litert.py``).
    ``onnx``: ``depth.onnx`` and ``motion.onnx`` with the constants in ``metadata_props``
    (``export_onnx.py``). ``quantize`` (``none``, ``fp16``, ``int8``) is for LiteRT only.
    The files are written into a staging folder that replaces ``out_dir`` only when
    complete, so a killed or failed export (disk full: :class:`DiskFullError`) leaves the
    previous export, if any, as it was. Non-finite weights or constants are refused.
    """
    if fmt not in FORMATS:
        raise ValueError(f"unknown export format {fmt!r}; formats are {list(FORMATS)}")
    if quantize != "none" and fmt != "litert":
        raise ValueError(f"--quantize {quantize} applies to the litert format only, not {fmt}")
    bad = [w.path for w in model.weights if not np.all(np.isfinite(w.numpy()))]
    if bad or not np.all(np.isfinite(intrinsics_train)) or not np.isfinite(baseline_m):
        what = ", ".join(bad[:3]) or "the intrinsics or baseline"
        raise ExportError(f"refusing to export non-finite values ({what}) to {out_dir}")
    out_dir = Path(out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()) and not _is_export(out_dir):
        raise ExportError(f"{out_dir} exists and holds something other than an export; an "
                          "export replaces its folder as a whole, so choose another --out")
    with staged_dir(out_dir, f"{fmt} export") as stage:
        if fmt == "saved_model":
            export_saved_model(model, stage, baseline_m, intrinsics_train, train_height,
                               train_width, metadata, observability)
        else:
            module = DepthMotionModule(model, baseline_m, intrinsics_train, train_height,
                                       train_width, observability)
            meta = {**module.metadata(), **(metadata or {})}
            if fmt == "litert":
                from .export_litert import export_litert
                export_litert(module, stage, quantize, meta)
            else:
                from .export_onnx import export_onnx
                export_onnx(module, stage, meta)
    return out_dir


def _unless_empty(batch, compute, empty: dict) -> dict:
    """``compute()`` for a batch of at least one frame, ``empty`` (zero-length outputs) for
    none. With oneDNN's ops on (TensorFlow's default on AVX-512 CPUs), its fused convolution
    rejects a zero-size batch ("input depth must be evenly divisible by filter depth: 3 vs
    4", TF 2.22), where the plain kernels return empty outputs."""
    return tf.cond(batch > 0, compute, lambda: empty)


def _is_export(folder: Path) -> bool:
    """A folder a previous export wrote (and a new one may therefore replace)."""
    return any((folder / name).exists() for name in ("st_monodepth.json", "saved_model.pb",
                                                     "depth.onnx", "depth.tflite"))


def export_run(run_dir: str | os.PathLike, out_dir: str | os.PathLike,
               baseline_m: float | None = None, fmt: str = "saved_model",
               quantize: str = "none") -> Path:
    """Export a training run's latest checkpoint in format ``fmt`` (:func:`export_model`).

    The baseline is the one the run trained with (the mean of its data, stored in
    ``RUN/data_info.json`` by the trainer CLI) unless given.
    """
    from .training import load_trained_model
    run_dir = Path(run_dir)
    model, cfg, intr = load_trained_model(run_dir)
    if baseline_m is None:
        baseline_m = RunDir(run_dir).baseline_m()
    if not np.all(np.isfinite(intr)) or intr[0] <= 0:
        raise ValueError(f"run {run_dir} has no valid learned intrinsics ({intr}); was it trained?")
    return export_model(model, out_dir, baseline_m, intr, cfg.data.height, cfg.data.width,
                        fmt=fmt, quantize=quantize,
                        metadata={"run": str(run_dir), "arch": cfg.model.arch},
                        observability=read_observability(run_dir, cfg.model.intrinsics))


def read_observability(run_dir: str | os.PathLike, mode: str = "learned") -> dict:
    """``RUN/observability.json`` (written by the trainer), or :func:`unknown_observability`."""
    path = RunDir(run_dir).observability
    if not path.is_file():
        return unknown_observability(mode)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e}); re-run training's end or delete "
                         "it to export without a verdict") from e


def load_predictor(run: str | os.PathLike | None = None, model: str | os.PathLike | None = None,
                   checkpoint: str | None = None):
    """Something with the exported ``depth`` / ``motion`` interface.

    ``run``: an in-process module built from a training run (same code path as the export),
    from its newest good checkpoint or from ``checkpoint`` (a prefix in ``RUN/checkpoints``);
    ``model``: a SavedModel directory written by :func:`export_saved_model`. Exactly one.
    Also returns the metadata dict (baseline, training size, learned intrinsics).
    """
    if (run is None) == (model is None):
        raise ValueError("give exactly one of a training run (--run) or a SavedModel (--model)")
    if checkpoint is not None and run is None:
        raise ValueError("a checkpoint belongs to a training run: give run= with it")
    if run is not None:
        from .training import load_trained_model
        net, cfg, intr = load_trained_model(run, checkpoint)
        baseline = RunDir(run).baseline_m()
        module = DepthMotionModule(net, baseline, intr, cfg.data.height, cfg.data.width,
                                   read_observability(run, cfg.model.intrinsics))
        meta = {**module.metadata(), "run": str(run), "arch": cfg.model.arch}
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
