#!/usr/bin/env python3
"""`python tools/bench_data.py` is `st-bench-data`:
the command lives in st_monodepth/cli/bench_data.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.bench_data()
