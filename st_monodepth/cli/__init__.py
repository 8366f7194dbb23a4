"""The command lines, one module each, and what they share (config options, error reporting).

Every command is a ``main(argv=None)`` here and runs three ways, with the same options:
the console script ``st-NAME`` that setup.cfg declares (``[options.entry_points]``, through
:mod:`st_monodepth.cli.entry_points`), ``python -m st_monodepth.cli.NAME`` and the
README's ``python tools/NAME.py`` (a file that only calls this ``main``). The modules import
nothing heavy before their arguments are parsed, so ``--help`` and usage errors are instant.
Importing this package must not import TensorFlow: ``st-infer`` runs LiteRT and ONNX
exports where TensorFlow is not installed.
"""
from __future__ import annotations

import argparse
import os
import sys
from typing import Mapping

from ..errors import STError

# Errors a user can fix from the message alone (a bad path, config key or value).
USER_ERRORS = (STError, ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, KeyError,
               RuntimeError)


def run_main(main) -> None:
    """Run ``main()`` and exit with its code; expected errors become one line on stderr and
    exit code 2, an interrupt exit code 130 (``ST_DEBUG=1`` shows the traceback)."""
    try:
        sys.exit(main() or 0)
    except KeyboardInterrupt as e:
        if str(e):
            print(f"interrupted: {e}", file=sys.stderr)
        sys.exit(130)
    except USER_ERRORS as e:
        if os.environ.get("ST_DEBUG"):
            raise
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


def quiet_tensorflow() -> None:
    """TensorFlow's C++ log at warnings and above only; call before TensorFlow is imported."""
    os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "2")


def add_config_args(parser: argparse.ArgumentParser, default: str = "paper") -> None:
    """``--config NAME_OR_PATH`` and the repeatable ``--set section.key=value``."""
    parser.add_argument("--config", default=default,
                        help=f"preset name (paper, cpu) or YAML path (default: {default})")
    add_set_arg(parser)


def add_set_arg(parser) -> None:
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        metavar="SECTION.KEY=VALUE", help="override one config value (repeatable)")


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1."""
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def load_config(args, preset=None, flags: Mapping[str, str] | None = None):
    """The config of ``preset`` (default ``args.config``) with the ``--set`` overrides, then
    the shorthand options in ``flags`` (``{argparse dest: "section.key"}``, e.g.
    ``{"steps": "train.steps"}``) that were given. The shorthands become ``section.key=value``
    overrides, so they are parsed and checked exactly as ``--set`` is."""
    from st_monodepth.config import Config
    shorthands = [f"{key}={getattr(args, dest)}" for dest, key in (flags or {}).items()
                  if getattr(args, dest, None) is not None]
    return Config.load(preset or args.config).override(
        [*(getattr(args, "overrides", None) or []), *shorthands])
