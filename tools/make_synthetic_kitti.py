#!/usr/bin/env python3
"""`python tools/make_synthetic_kitti.py` is `st-make-synthetic`; the command lives in
st_monodepth/cli/make_synthetic.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.make_synthetic()
