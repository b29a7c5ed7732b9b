"""Small traps a new user met at the command line: a closed pipe, doubled defaults in ``--help``,
``--version``, the one ``--device`` default, and Warp's CUDA-driver warning on a CPU-only machine."""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pytest

from sonarsim import __version__
from sonarsim.core.device import _cuda_driver_loadable

REPO_ROOT = Path(__file__).resolve().parents[1]


def _env() -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    env.setdefault("WARP_CACHE_PATH", str(REPO_ROOT / ".warp_cache"))
    return env


def _parsers() -> dict[str, argparse.ArgumentParser]:
    from learn.cli.main import build_parser as learn_parser
    from planning.cli import build_parser as planning_parser
    from sonarsim.cli import build_parser as sonarsim_parser

    return {"sonarsim": sonarsim_parser(), "learn": learn_parser(), "planning": planning_parser()}


def _subcommand_parsers(parser: argparse.ArgumentParser):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            yield from action.choices.items()


@pytest.mark.parametrize("package", ["sonarsim", "learn", "planning"])
def test_version_flag(package):
    """``--version`` prints the package version and exits 0, in each of the three CLIs."""
    done = subprocess.run([sys.executable, "-m", package, "--version"], capture_output=True, text=True,
                          env=_env(), cwd=REPO_ROOT, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split()[:2] == ["sonarsim", __version__]


def test_help_states_each_default_once_and_never_none():
    """No option's help says ``(default: None)``, and none names its default twice (the help text's own
    words and the formatter's suffix)."""
    offenders = []
    for package, parser in _parsers().items():
        for name, sub in _subcommand_parsers(parser):
            text = sub.format_help()
            if "(default: None)" in text:
                offenders.append(f"{package} {name}: (default: None)")
            formatter = sub._get_formatter()
            for action in sub._actions:
                if action.help and action.help is not argparse.SUPPRESS:
                    shown = formatter._expand_help(action)
                    if shown.lower().count("default") > 1:
                        offenders.append(f"{package} {name} {action.option_strings}: {shown!r}")
    assert not offenders, offenders


def test_device_defaults_follow_one_rule():
    """Every ``--device`` of the three CLIs defaults to the one rule (cuda where available, else
    cpu): None, or the value that rule gives on this machine; planning's numpy-only ``survey`` is
    the one exception (its only choice is cpu)."""
    from sonarsim.core.device import parse_device

    import torch

    expected = parse_device(None, cuda_available=torch.cuda.is_available)
    seen = 0
    for package, parser in _parsers().items():
        for name, sub in _subcommand_parsers(parser):
            for action in sub._actions:
                if "--device" in action.option_strings:
                    seen += 1
                    if action.choices == ["cpu"]:
                        continue
                    assert action.default in (None, expected), (package, name, action.default)
    assert seen >= 8


def test_closed_pipe_ends_quietly():
    """``python -m planning presets | head -1``: the reader closes the pipe early; the command exits
    0 without an ``error:`` line or a traceback."""
    process = subprocess.Popen([sys.executable, "-m", "planning", "presets"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, env=_env(), cwd=REPO_ROOT)
    process.stdout.close()  # nobody reads: the first write past the pipe's buffer fails with EPIPE
    stderr = process.stderr.read().decode()
    assert process.wait(timeout=120) == 0
    assert stderr == ""


@pytest.mark.skipif(_cuda_driver_loadable(), reason="this machine has an NVIDIA driver library")
def test_no_cuda_driver_warning_on_a_cpu_only_machine(tmp_path):
    """A CPU render on a machine without an NVIDIA driver prints nothing on stderr (Warp's native
    'Could not find or load the NVIDIA CUDA driver' warning is not shown)."""
    out = tmp_path / "view.png"
    done = subprocess.run([sys.executable, "-m", "sonarsim", "render", "--target", "cone", "--device", "cpu",
                           "--out", str(out)], capture_output=True, text=True, env=_env(), cwd=REPO_ROOT, timeout=600)
    assert done.returncode == 0, done.stderr
    assert done.stderr == ""
    assert out.is_file()
