"""Run an exported model on a video, a folder of images or a single image.

    st-infer --model MODEL --input IMAGE_FOLDER_OR_VIDEO --out OUT [--fps F]

MODEL is any export of st-export, detected from the path: a SavedModel directory, a
.tflite file or a directory of them (LiteRT, no TensorFlow needed), a .onnx file or a
directory of them (onnxruntime). Writes OUT/depth/NNNNNN.png (uint16, metres x 256, KITTI
convention), OUT/preview/*.jpg, OUT/trajectory_kitti.txt and trajectory_tum.txt (readable by
evo), OUT/trajectory.png and OUT/intrinsics.json (per-pair and mean fx, fy, x0, y0 in pixels
of the input size). A single image gets its depth, preview and the learned intrinsics;
motion needs two frames, so it is skipped.
"""
from __future__ import annotations

import argparse
import sys

from . import run_main


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True,
                   help="export of st-export: SavedModel dir, .tflite or .onnx file or dir")
    p.add_argument("--input", required=True, help="video file, folder of images or one image")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--fps", type=float, help="frame rate for timestamps (default: the video's, or 10)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument("--threads", type=int, help="LiteRT / ONNX Runtime threads (default: theirs)")
    args = p.parse_args(argv)
    from st_monodepth.inference import run_inference
    s = run_inference(args.model, args.input, args.out, fps=args.fps, max_frames=args.max_frames,
                      num_threads=args.threads)
    k = s["intrinsics_mean"]
    msg = f"{s['frames']} frame(s) through the {s['model_format']} model -> {args.out}"
    if "motion" in s:
        msg += f"; motion {s['motion']}; learned intrinsics"
    else:
        msg += "; mean intrinsics"
    msg += f" fx={k['fx']:.1f} fy={k['fy']:.1f} x0={k['x0']:.1f} y0={k['y0']:.1f} px"
    print(msg, file=sys.stdout)
    from st_monodepth.observability import report_warnings
    for warning in report_warnings(s["observability"]):
        print(f"WARNING: {warning}", file=sys.stderr)


if __name__ == "__main__":
    run_main(main)
