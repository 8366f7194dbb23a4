"""Shared command-line plumbing for the tools (config loading, error reporting)."""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

# Tools run from a checkout without installation too.
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def add_config_args(parser: argparse.ArgumentParser, default: str = "paper") -> None:
    parser.add_argument("--config", default=default,
                        help=f"preset name (paper, cpu) or YAML path (default: {default})")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE", help="override one config value (repeatable)")


def load_config(args):
    from st_monodepth.config import Config
    return Config.load(args.config).override(args.overrides)


def run_main(main) -> None:
    """Turn expected errors into one clear line and a non-zero exit code (ST_DEBUG=1 shows
    the traceback)."""
    try:
        sys.exit(main() or 0)
    except KeyboardInterrupt:
        sys.exit(130)
    except (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, KeyError,
            RuntimeError) as e:
        if os.environ.get("ST_DEBUG"):
            raise
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
