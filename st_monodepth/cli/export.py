"""Export a training run: a SavedModel (default), LiteRT .tflite files or ONNX files.

    st-export --run RUN --out MODEL_DIR [--baseline METRES]
    st-export --run RUN --out MODEL_DIR --format litert [--quantize none|fp16|int8]
    st-export --run RUN --out MODEL_DIR --format onnx

saved_model: any input size, uint8 or float, load with plain TensorFlow:
    m = tf.saved_model.load(MODEL_DIR); m.depth(images)
litert: MODEL_DIR/depth.tflite, motion.tflite and the st_monodepth.json sidecar (builtin ops
    only; run with ai-edge-litert). onnx: MODEL_DIR/depth.onnx, motion.onnx (constants in
    metadata_props; run with onnxruntime). Both take uint8 RGB [1, H, W, 3] of exactly the
    training size. --quantize (litert only): fp16 weights, or int8 dynamic-range.
"""
from __future__ import annotations

import argparse

from . import run_main

FORMATS = ("saved_model", "litert", "onnx")
QUANTIZE = ("none", "fp16", "int8")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="training run folder")
    p.add_argument("--out", required=True, help="directory to write the model(s) into")
    p.add_argument("--baseline", type=float, help="stereo baseline in metres (default: the run's)")
    p.add_argument("--format", default="saved_model", choices=FORMATS,
                   help="saved_model (default), litert (.tflite) or onnx")
    p.add_argument("--quantize", default="none", choices=QUANTIZE,
                   help="litert only: none (float32), fp16 weights or int8 dynamic-range")
    args = p.parse_args(argv)
    if args.quantize != "none" and args.format != "litert":
        p.error(f"--quantize {args.quantize} applies to --format litert only")
    from st_monodepth.export import export_run
    out = export_run(args.run, args.out, baseline_m=args.baseline, fmt=args.format,
                     quantize=args.quantize)
    what = {"saved_model": "SavedModel", "litert": f"LiteRT ({args.quantize})",
            "onnx": "ONNX"}[args.format]
    print(f"wrote {what} {out}")


if __name__ == "__main__":
    run_main(main)
