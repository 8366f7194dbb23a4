"""ONNX export: ``depth.onnx`` and ``motion.onnx``, converted by tf2onnx, run by onnxruntime.

Written by :func:`export_onnx` (``tools/export.py --format onnx``) into one directory. Inputs
and outputs are those of the LiteRT export (``export_litert.py``): uint8 RGB
``[1, Ht, Wt, 3]`` of exactly the training size named ``image`` (depth) or ``image_t``,
``image_t_prime`` (motion); outputs ``depth``/``disparity`` ``[1, Ht, Wt]`` and
``T_t_prime_to_t``/``rotation``/``translation``/``intrinsics``.

Each file carries the SavedModel's constants in its ``metadata_props`` (a string-to-string
map, so every value is JSON: ``float(props["baseline_m"])``,
``json.loads(props["intrinsics_train"])``), which onnxruntime exposes as
``session.get_modelmeta().custom_metadata_map``; no sidecar is needed.
"""
from __future__ import annotations

import json
import os
from pathlib import Path

from .export import DepthMotionModule, ExportError

OPSET = 17
FILES = {"depth": "depth.onnx", "motion": "motion.onnx"}
# Operator sets besides the standard one whose ops onnxruntime implements.
_RUNTIME_DOMAINS = ("com.microsoft",)


def unknown_ops(model_proto) -> list[str]:
    """``domain::op`` of the nodes that are not ONNX operators at ``OPSET`` (tf2onnx leaves
    a TF op it cannot convert in the graph under its TF name)."""
    import onnx
    bad = []
    for node in model_proto.graph.node:
        domain = node.domain or ""
        if domain in _RUNTIME_DOMAINS:
            continue
        if domain not in ("", "ai.onnx") or not onnx.defs.has(node.op_type, domain):
            bad.append(f"{domain + '::' if domain else ''}{node.op_type}")
    return list(dict.fromkeys(bad))


def convert(fn, specs, what: str = "graph", opset: int = OPSET):
    """A variable-free ``tf.function`` with input ``specs`` -> ``onnx.ModelProto``.

    Raises :class:`ExportError` naming the ops tf2onnx could not convert.
    """
    import tf2onnx
    try:
        proto, _ = tf2onnx.convert.from_function(fn, input_signature=specs, opset=opset)
    except Exception as e:  # tf2onnx raises assorted types; keep its message
        raise ExportError(f"ONNX conversion (tf2onnx {tf2onnx.__version__}, opset {opset}) of "
                          f"the {what} network failed: {type(e).__name__}: {e}") from e
    bad = unknown_ops(proto)
    if bad:
        raise ExportError(f"ONNX conversion of the {what} network left op(s) that tf2onnx "
                          f"cannot convert and onnxruntime cannot run: {', '.join(bad)}")
    return proto


def set_metadata(model_proto, metadata: dict) -> None:
    """Store ``metadata`` as ``metadata_props``, every value JSON-encoded."""
    del model_proto.metadata_props[:]
    for key, value in metadata.items():
        entry = model_proto.metadata_props.add()
        entry.key, entry.value = str(key), json.dumps(value)


def export_onnx(module: DepthMotionModule, out_dir: str | os.PathLike,
                metadata: dict | None = None) -> Path:
    """Write ``depth.onnx`` and ``motion.onnx`` (constants in ``metadata_props``)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = {**module.metadata(), **(metadata or {}), "format": "onnx", "opset": OPSET,
            "input": "uint8 RGB [1, train_height, train_width, 3]"}
    for name, (fn, specs) in module.fixed_functions(batch=1).items():
        proto = convert(fn, specs, what=name)
        set_metadata(proto, {**meta, "network": name})
        (out_dir / FILES[name]).write_bytes(proto.SerializeToString())
    return out_dir
