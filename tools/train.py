#!/usr/bin/env python3
"""`python tools/train.py` is `st-train`:
the command lives in st_monodepth/cli/train.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.train()
