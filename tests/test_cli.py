"""st_monodepth.cli: every command has one console script, a ``python -m`` module and a thin
``tools/`` file; no script patches ``sys.path``; shorthand options are checked as ``--set``."""
from __future__ import annotations

import argparse
import configparser
import importlib
import re
import subprocess
import sys
from pathlib import Path

import pytest

from st_monodepth.cli import entry_points, load_config
from st_monodepth.config import ConfigError

REPO = Path(__file__).resolve().parents[1]
# tools/ file -> command, where the file keeps an older name the README uses.
TOOL_NAMES = {"make_synthetic_kitti": "make_synthetic"}


def console_scripts() -> dict[str, str]:
    cfg = configparser.ConfigParser()
    cfg.read(REPO / "setup.cfg")
    lines = [l.strip() for l in cfg["options.entry_points"]["console_scripts"].splitlines()]
    pairs = [tuple(x.strip() for x in l.split("=")) for l in lines if l]
    names = [n for n, _ in pairs]
    assert len(names) == len(set(names)), names
    return dict(pairs)


def test_every_command_has_one_console_script_pointing_at_its_main():
    scripts = console_scripts()
    assert scripts == {f"st-{c.replace('_', '-')}": f"st_monodepth.cli.entry_points:{c}"
                       for c in entry_points.COMMANDS}
    for target in scripts.values():
        module, attr = target.split(":")
        assert callable(getattr(importlib.import_module(module), attr))
    for command in entry_points.COMMANDS:
        assert callable(importlib.import_module(f"st_monodepth.cli.{command}").main)


@pytest.mark.parametrize("command", entry_points.COMMANDS)
def test_help_of_every_command(command, capsys):
    module = importlib.import_module(f"st_monodepth.cli.{command}")
    with pytest.raises(SystemExit) as e:
        module.main(["--help"])
    assert e.value.code == 0 and "usage:" in capsys.readouterr().out


def test_tools_are_thin_files_calling_the_library():
    tools = sorted((REPO / "tools").glob("*.py"))
    commands = {TOOL_NAMES.get(p.stem, p.stem) for p in tools}
    assert commands == set(entry_points.COMMANDS)
    for path in tools:
        text = path.read_text()
        command = TOOL_NAMES.get(path.stem, path.stem)
        assert f"entry_points.{command}()" in text, path
        assert len(text.splitlines()) <= 8, f"{path} holds more than the call"


def test_no_script_or_test_patches_sys_path():
    pattern = re.compile(r"sys\.path\.(insert|append)|syspath_prepend")
    files = [p for d in ("tools", "experiments", "st_monodepth", "tests")
             for p in (REPO / d).rglob("*.py") if p != Path(__file__).resolve()]
    offenders = [f"{p.relative_to(REPO)}:{i}" for p in files
                 for i, line in enumerate(p.read_text().splitlines(), 1) if pattern.search(line)]
    assert not offenders


def test_the_installed_console_script_runs_with_the_shared_error_handling():
    script = Path(sys.executable).parent / "st-bench-data"
    assert script.is_file(), "install the package (make install) to get the console scripts"
    r = subprocess.run([str(script), "--data", "somewhere"], capture_output=True, text=True,
                       timeout=120)
    # A user error (raised before anything heavy is imported): one line, exit code 2.
    assert (r.returncode, r.stderr) == (2, "error: give --data and --split, or --make-fake DIR\n")


def test_shorthand_options_become_checked_overrides():
    args = argparse.Namespace(config="cpu", overrides=["train.seed=1", "train.steps=9"],
                              seed=5, steps=None, arch="separate")
    flags = {"seed": "train.seed", "steps": "train.steps", "arch": "model.arch"}
    cfg = load_config(args, flags=flags)
    assert (cfg.train.seed, cfg.train.steps, cfg.model.arch) == (5, 9, "separate")
    with pytest.raises(ConfigError, match=r"model\.arch: 'sideways' is not one of"):
        load_config(argparse.Namespace(config="cpu", overrides=[], arch="sideways"),
                    flags=flags)
