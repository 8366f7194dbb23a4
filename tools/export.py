#!/usr/bin/env python3
"""`python tools/export.py` is `st-export`:
the command lives in st_monodepth/cli/export.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.export()
