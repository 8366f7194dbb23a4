"""The console scripts' targets: setup.cfg declares each ``st-NAME = ...:NAME`` once, and
each target runs ``st_monodepth.cli.NAME.main`` with the shared error handling."""
from __future__ import annotations

import importlib

from . import run_main

COMMANDS = ("train", "evaluate", "export", "infer", "make_synthetic", "fetch_kitti",
            "model_summary", "bench", "bench_data", "bench_deploy")


def _command(name: str):
    def run() -> None:
        run_main(importlib.import_module(f"{__package__}.{name}").main)
    run.__name__ = run.__qualname__ = name
    run.__doc__ = f"The console script st-{name.replace('_', '-')}."
    return run


(train, evaluate, export, infer, make_synthetic, fetch_kitti, model_summary, bench, bench_data,
 bench_deploy) = (_command(n) for n in COMMANDS)
