"""Per-frame depth latency and file size of every export format, side by side in one run.

    st-bench-deploy [--size cpu|paper] [--repeats N] [--json results/deploy.json]

:func:`st_monodepth.bench.deploy.bench_deploy` exports one model (untrained weights: speed
does not depend on them) as a SavedModel, LiteRT fp32 / fp16 / int8 (dynamic range) and ONNX,
then times one uint8 frame of the training size through each ``depth`` graph, in turn within
every repeat (so load from other jobs hits all variants alike): the SavedModel's
``depth_uint8`` signature (TensorFlow, its default threads), LiteRT with XNNPACK on 2 threads
and ONNX Runtime's CPU provider on 2 threads. It also reports each export's agreement with the
SavedModel (median relative depth difference; largest translation, rotation and fx difference
of the motion network on one pair), which tells what quantisation costs. Everything runs in
one process, so the ratios compare like with like on a shared machine; the absolute
milliseconds are only indicative.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..bench.suite import SIZES
from . import run_main

def main(argv=None):
    import tempfile
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", action="append", choices=SIZES,
                   help="preset whose model and resolution to time (repeatable; default cpu)")
    p.add_argument("--repeats", type=int, default=10)
    p.add_argument("--json", help="write the reports here")
    args = p.parse_args(argv)
    from ..bench.deploy import bench_deploy, format_table
    from ..config import Config
    reports = {}
    for size in args.size or ["cpu"]:
        with tempfile.TemporaryDirectory() as tmp:
            reports[size] = bench_deploy(Config.load(size), tmp, args.repeats)
        print(format_table(reports[size]), flush=True)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(reports, indent=2))
    return 0


if __name__ == "__main__":
    run_main(main)
