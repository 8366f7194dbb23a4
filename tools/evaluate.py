#!/usr/bin/env python3
"""`python tools/evaluate.py` is `st-evaluate`:
the command lives in st_monodepth/cli/evaluate.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.evaluate()
