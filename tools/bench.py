#!/usr/bin/env python3
"""`python tools/bench.py` is `st-bench`:
the command lives in st_monodepth/cli/bench.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.bench()
