"""Shared command-line plumbing for the tools (config loading, error reporting)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

# Tools run from a checkout without installation too.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from st_monodepth.cli import run_main  # noqa: E402,F401  (re-exported for the tools)


def add_config_args(parser: argparse.ArgumentParser, default: str = "paper") -> None:
    parser.add_argument("--config", default=default,
                        help=f"preset name (paper, cpu) or YAML path (default: {default})")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE", help="override one config value (repeatable)")


def load_config(args):
    from st_monodepth.config import Config
    return Config.load(args.config).override(args.overrides)
