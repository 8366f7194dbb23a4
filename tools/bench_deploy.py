#!/usr/bin/env python3
"""`python tools/bench_deploy.py` is `st-bench-deploy`:
the command lives in st_monodepth/cli/bench_deploy.py."""
from st_monodepth.cli import entry_points

if __name__ == "__main__":
    entry_points.bench_deploy()
