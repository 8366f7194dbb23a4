"""Speed and memory of training and inference, measured against this machine's own ceiling.

    st-bench --json results/bench.json [--quick] [--trace DIR] [--sizes paper,cpu]
             [--precisions float32,mixed_bfloat16]

What is measured, and the report's JSON keys: :mod:`st_monodepth.bench.suite`.
``--quick`` times the cpu size only, three of the four (arch, precision) variants, fp32
inference and no breakdown; ``--tiny`` uses toy sizes for the test suite (its figures mean
nothing). ``--trace DIR`` writes a TF profiler trace of a few fp32 combined steps of the
largest size (open with TensorBoard's profile plugin) to see where the time goes.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from ..bench.suite import PRECISIONS, SIZES
from . import quiet_tensorflow, run_main


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", metavar="FILE", help="write the full report as JSON here")
    p.add_argument("--quick", action="store_true", help="cpu size only, fewer variants and repeats")
    p.add_argument("--tiny", action="store_true", help="toy sizes for the test suite")
    p.add_argument("--trace", metavar="DIR", help="write a TF profiler trace of a few steps")
    p.add_argument("--sizes", help=f"comma-separated subset of {','.join(SIZES)} to time "
                                   "(default: both; cpu with --quick)")
    p.add_argument("--precisions", default=",".join(PRECISIONS),
                   help=f"comma-separated subset of {','.join(PRECISIONS)} to time (default: "
                        "all; float32 alone skips bfloat16, which without native support only "
                        "measures TensorFlow's emulation at ~1/3 of the speed)")
    return p.parse_args(argv)


def main(argv=None):
    args = parse_args(argv)
    quiet_tensorflow()
    sizes = tuple(x.strip() for x in args.sizes.split(",") if x.strip()) if args.sizes else None
    from ..bench.suite import format_table, run
    precisions = tuple(x.strip() for x in args.precisions.split(",") if x.strip())
    report = run(quick=args.quick, tiny=args.tiny, trace_dir=args.trace, sizes=sizes,
                 precisions=precisions)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(report, indent=1) + "\n")
    print(format_table(report))
    return 0


if __name__ == "__main__":
    run_main(main)
