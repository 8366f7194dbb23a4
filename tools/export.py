#!/usr/bin/env python3
"""Export a training run as a SavedModel with `depth` and `motion` signatures.

    python tools/export.py --run RUN --out MODEL_DIR [--baseline METRES]

Load it anywhere with plain TensorFlow:  m = tf.saved_model.load(MODEL_DIR); m.depth(images)
"""
from __future__ import annotations

import argparse

from _cli import run_main


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run", required=True, help="training run folder")
    p.add_argument("--out", required=True, help="SavedModel directory to write")
    p.add_argument("--baseline", type=float, help="stereo baseline in metres (default: the run's)")
    args = p.parse_args(argv)
    from st_monodepth.export import export_run
    out = export_run(args.run, args.out, baseline_m=args.baseline)
    print(f"wrote SavedModel {out}")


if __name__ == "__main__":
    run_main(main)
