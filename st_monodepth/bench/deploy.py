"""Every export format side by side: per-frame depth latency, file size and agreement with
the SavedModel (what quantisation costs), all in one process (``st-bench-deploy``)."""
from __future__ import annotations

import statistics
from pathlib import Path

from .steps import FAKE_BASELINE_M, fake_intrinsics
from .timing import interleaved_times_ms

THREADS = 2
VARIANTS = ("saved_model", "litert_fp32", "litert_fp16", "litert_int8", "onnx")


def _bytes(path: Path) -> int:
    return sum(f.stat().st_size for f in path.rglob("*") if f.is_file()) if path.is_dir() \
        else path.stat().st_size


def _smooth_frames(h: int, w: int, seed: int = 0):
    """Two uint8 ``[1, h, w, 3]`` frames: random colours at 1/4 resolution, upsampled."""
    import cv2
    import numpy as np
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 256, (2, max(h // 4, 1), max(w // 4, 1), 3), dtype=np.uint8)
    return [cv2.resize(s, (w, h), interpolation=cv2.INTER_CUBIC)[None] for s in small]


def _motion_outputs(dirs: dict, pair) -> dict:
    """``{variant: motion outputs of the pair}`` through each export (at the training size,
    so the predictors do no resizing)."""
    from ..predictors import open_model
    return {name: open_model(d, num_threads=THREADS).motion(pair[0][0], pair[1][0])
            for name, d in dirs.items()}


def bench_deploy(cfg, out_dir, repeats: int = 10) -> dict:
    """Export ``cfg``'s model (at ``cfg.data`` size, float32) in every format under
    ``out_dir`` and time per-frame depth.

    Returns ``{"height", "width", "repeats", "threads", "depth_ms": {variant: median ms},
    "depth_ms_min": {variant: fastest repeat, ms; on a busy machine the least disturbed},
    "depth_bytes": {variant: bytes of the depth network}, "total_bytes": {variant: bytes of
    the whole export}, "median_rel_diff_vs_saved_model": {variant: float}, "motion_diff_vs_
    saved_model": {variant: {"translation_m", "rotation_rad", "fx_px"}}}`` (largest absolute
    differences) with variants :data:`VARIANTS`. ``depth_bytes`` of the SavedModel is its
    whole directory (depth and motion share the weights there). The frames are smooth random
    colour fields (white noise would be an unusually easy input for the network).
    """
    import numpy as np
    import onnxruntime as ort
    import tensorflow as tf
    from ai_edge_litert.interpreter import Interpreter
    from ..export import export_model
    from ..model import build_model
    from ..runtime import set_precision

    out_dir = Path(out_dir)
    h, w = cfg.data.height, cfg.data.width
    set_precision("float32")   # the exports are float32 graphs; quantisation is the variant
    model = build_model(cfg.model, h, w, seed=0)
    consts = (FAKE_BASELINE_M, fake_intrinsics(h, w), h, w)
    dirs = {"saved_model": out_dir / "saved_model", "onnx": out_dir / "onnx"}
    export_model(model, dirs["saved_model"], *consts, fmt="saved_model")
    export_model(model, dirs["onnx"], *consts, fmt="onnx")
    for q in ("fp32", "fp16", "int8"):
        dirs[f"litert_{q}"] = out_dir / f"litert_{q}"
        export_model(model, dirs[f"litert_{q}"], *consts, fmt="litert",
                     quantize="none" if q == "fp32" else q)

    frame, frame2 = _smooth_frames(h, w)
    runners = {}
    saved = tf.saved_model.load(str(dirs["saved_model"])).signatures["depth_uint8"]
    frame_tf = tf.constant(frame)
    runners["saved_model"] = lambda: saved(image=frame_tf)["depth"].numpy()[0]
    for q in ("fp32", "fp16", "int8"):
        runner = Interpreter(model_path=str(dirs[f"litert_{q}"] / "depth.tflite"),
                             num_threads=THREADS).get_signature_runner()
        runners[f"litert_{q}"] = lambda r=runner: r(image=frame)["depth"][0]
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = THREADS
    sess = ort.InferenceSession(str(dirs["onnx"] / "depth.onnx"), sess_options=opts,
                                providers=["CPUExecutionProvider"])
    runners["onnx"] = lambda: sess.run(["depth"], {"image": frame})[0][0]

    motions = _motion_outputs(dirs, pair=(frame2, frame))
    ref, ref_m = runners["saved_model"](), motions["saved_model"]
    report = {"height": h, "width": w, "repeats": repeats, "threads": THREADS,
              "depth_ms": {}, "depth_ms_min": {}, "depth_bytes": {}, "total_bytes": {},
              "median_rel_diff_vs_saved_model": {}, "motion_diff_vs_saved_model": {}}
    times = interleaved_times_ms({name: runners[name] for name in VARIANTS}, repeats)
    for name in VARIANTS:
        report["depth_ms"][name] = statistics.median(times[name])
        report["depth_ms_min"][name] = min(times[name])
        depth = runners[name]()
        report["median_rel_diff_vs_saved_model"][name] = float(np.median(np.abs(depth / ref - 1)))
        m = motions[name]
        report["motion_diff_vs_saved_model"][name] = {
            "translation_m": float(np.max(np.abs(m["translation"] - ref_m["translation"]))),
            "rotation_rad": float(np.max(np.abs(m["rotation"] - ref_m["rotation"]))),
            "fx_px": float(abs(m["intrinsics"][0] - ref_m["intrinsics"][0]))}
        d = dirs[name]
        report["total_bytes"][name] = _bytes(d)
        report["depth_bytes"][name] = _bytes(d) if name == "saved_model" else _bytes(
            d / ("depth.onnx" if name == "onnx" else "depth.tflite"))
    return report


def format_table(report: dict) -> str:
    """A Markdown table of one :func:`bench_deploy` report."""
    ref = report["depth_ms"]["saved_model"]
    lines = [f"| {report['width']}x{report['height']} | depth ms/frame (median, min) | speed vs SavedModel | "
             "depth file MB | median rel. depth diff | max translation diff m | "
             "max rotation diff rad | fx diff px |", "|---|---|---|---|---|---|---|---|"]
    for name in VARIANTS:
        ms = report["depth_ms"][name]
        m = report["motion_diff_vs_saved_model"][name]
        lines.append(f"| {name} | {ms:.1f}, {report['depth_ms_min'][name]:.1f} | {ref / ms:.2f}x | "
                     f"{report['depth_bytes'][name] / 1e6:.2f} | "
                     f"{report['median_rel_diff_vs_saved_model'][name]:.1e} | "
                     f"{m['translation_m']:.1e} | {m['rotation_rad']:.1e} | {m['fx_px']:.1e} |")
    return "\n".join(lines)
