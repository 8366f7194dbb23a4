#!/usr/bin/env python3
"""`python tools/fetch_kitti.py` is `st-fetch-kitti`:
the command lives in st_monodepth/cli/fetch_kitti.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.fetch_kitti()
