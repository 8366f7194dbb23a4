#!/usr/bin/env python3
"""`python tools/model_summary.py` is `st-model-summary`:
the command lives in st_monodepth/cli/model_summary.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.model_summary()
