#!/usr/bin/env python3
"""Run an exported model on a video or a folder of images.

    python tools/infer.py --model MODEL_DIR --input FOLDER_OR_VIDEO --out OUT [--fps F]

Writes OUT/depth/NNNNNN.png (uint16, metres x 256, KITTI convention), OUT/preview/*.jpg,
OUT/trajectory_kitti.txt and trajectory_tum.txt (readable by evo), OUT/trajectory.png and
OUT/intrinsics.json (per-pair and mean fx, fy, x0, y0 in pixels of the input size).
"""
from __future__ import annotations

import argparse
import sys

from _cli import run_main


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--model", required=True, help="SavedModel directory from tools/export.py")
    p.add_argument("--input", required=True, help="video file or folder of images")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--fps", type=float, help="frame rate for timestamps (default: the video's, or 10)")
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    args = p.parse_args(argv)
    from st_monodepth.inference import run_inference
    s = run_inference(args.model, args.input, args.out, fps=args.fps, max_frames=args.max_frames)
    k = s["intrinsics_mean"]
    msg = f"{s['frames']} frames -> {args.out}"
    if k:
        msg += f"; mean intrinsics fx={k['fx']:.1f} fy={k['fy']:.1f} x0={k['x0']:.1f} y0={k['y0']:.1f} px"
    print(msg, file=sys.stdout)


if __name__ == "__main__":
    run_main(main)
