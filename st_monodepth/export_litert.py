"""LiteRT (TFLite) export: ``depth.tflite`` and ``motion.tflite`` with builtin ops only.

Written by :func:`export_litert` (``tools/export.py --format litert``) into one directory:

* ``depth.tflite`` — signature ``serving_default``, input ``image`` uint8 ``[1, Ht, Wt, 3]``
  (RGB, exactly the training size), outputs ``depth`` (m) and ``disparity`` (px), float32
  ``[1, Ht, Wt]``.
* ``motion.tflite`` — inputs ``image_t``, ``image_t_prime`` (same spec), outputs
  ``T_t_prime_to_t`` ``[1, 4, 4]``, ``rotation`` (rad) and ``translation`` (m) ``[1, 3]``,
  ``intrinsics`` ``[1, 4]`` (fx, fy, x0, y0 in pixels of the training size).
* ``st_monodepth.json`` — the sidecar with the SavedModel's constants (baseline, training
  size, learned intrinsics), the quantisation and the file names: the LiteRT runtime reads
  no metadata a robot could use without extra packages, JSON it can read with the standard
  library.

Only ``TFLITE_BUILTINS`` are allowed. A Flex (``SELECT_TF_OPS``) model would convert but the
``ai-edge-litert`` interpreter has no Flex delegate, so it could not run where it is meant to;
an op without a builtin is an :class:`~st_monodepth.export.ExportError` naming it instead.

Quantisation (``quantize``): ``none`` (float32), ``fp16`` (weights stored as float16,
dequantised at load: half the file, float32 arithmetic), ``int8`` (dynamic-range: int8
weights, activations quantised on the fly by the kernels that support it).
"""
from __future__ import annotations

import json
import os
import re
from pathlib import Path

import tensorflow as tf

from .export import DepthMotionModule, ExportError

QUANTIZE = ("none", "fp16", "int8")
SIDECAR = "st_monodepth.json"
FILES = {"depth": "depth.tflite", "motion": "motion.tflite"}


def _ops_named_in(message: str) -> list[str]:
    """TF op names (``tf.MaxPoolWithArgmax`` ...) a converter error mentions, in order."""
    return list(dict.fromkeys(re.findall(r"\btf\.([A-Z][A-Za-z0-9_]*)", message)))


def convert(fn, quantize: str = "none", what: str = "graph") -> bytes:
    """A variable-free ``tf.function`` with an input signature -> ``.tflite`` bytes with one
    ``serving_default`` signature, builtin ops only.

    Raises :class:`ExportError` naming the ops that have no LiteRT builtin.
    """
    if quantize not in QUANTIZE:
        raise ValueError(f"unknown quantisation {quantize!r}; choose one of {list(QUANTIZE)}")
    # An (empty) trackable makes the converter write the signature with the named inputs and
    # outputs; the function holds no variables for it to track.
    conv = tf.lite.TFLiteConverter.from_concrete_functions([fn.get_concrete_function()],
                                                           tf.Module())
    conv.target_spec.supported_ops = [tf.lite.OpsSet.TFLITE_BUILTINS]
    if quantize != "none":
        conv.optimizations = [tf.lite.Optimize.DEFAULT]   # alone: dynamic-range int8
    if quantize == "fp16":
        conv.target_spec.supported_types = [tf.float16]
    try:
        return conv.convert()
    except Exception as e:  # the converter raises ConverterError or plain exceptions
        ops = _ops_named_in(str(e))
        named = f"op(s) without a LiteRT builtin: {', '.join('tf.' + o for o in ops)}" if ops \
            else "no op named by the converter"
        raise ExportError(f"LiteRT conversion of the {what} network failed ({named}); "
                          f"converter said: {str(e).strip()[-1500:]}") from e


def export_litert(module: DepthMotionModule, out_dir: str | os.PathLike, quantize: str = "none",
                  metadata: dict | None = None) -> Path:
    """Write ``depth.tflite``, ``motion.tflite`` and the sidecar into ``out_dir``."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if quantize not in QUANTIZE:
        raise ValueError(f"unknown quantisation {quantize!r}; choose one of {list(QUANTIZE)}")
    sizes = {}
    for name, (fn, _) in module.fixed_functions(batch=1).items():
        blob = convert(fn, quantize, what=name)
        (out_dir / FILES[name]).write_bytes(blob)
        sizes[name] = len(blob)
    meta = {**module.metadata(), **(metadata or {}), "format": "litert", "quantize": quantize,
            "files": dict(FILES), "file_bytes": sizes,
            "input": "uint8 RGB [1, train_height, train_width, 3]"}
    (out_dir / SIDECAR).write_text(json.dumps(meta, indent=2))
    return out_dir
