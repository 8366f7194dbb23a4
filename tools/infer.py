#!/usr/bin/env python3
"""`python tools/infer.py` is `st-infer`:
the command lives in st_monodepth/cli/infer.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.infer()
