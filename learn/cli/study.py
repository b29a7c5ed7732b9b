"""Command line of the study's own steps: ``python -m learn policy-features|preregister``.

``learn.cli.main`` adds these subcommands with :func:`add_study_commands` and dispatches them with
:func:`run_study_command`. User mistakes print one line, ``error: ...``, to stderr and exit with
status 2; other exceptions are bugs and keep their traceback.

- ``policy-features --checkpoint C [C ...] --data STORE --targets N [--seed-offset FIRST] --out T [T ...]``:
  the policy's store of its own, streamed through the frozen classifiers (:mod:`learn.rl.policy_store`);
  one ``learn export-features`` table per checkpoint, resumable by chunks.
- ``preregister --settings S.json --out FILE [--check]``: write the pre-registration of a study's
  settings, or (``--check``) refuse settings that differ from it (:mod:`learn.analysis.preregistration`).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from sonarsim.core import argtypes
from learn.cli.base import LIBRARY_FLAGS
from sonarsim.core.errors import run_command

from sonarsim.core.errors import ConfigError

__all__ = ["STUDY_COMMANDS", "add_study_commands", "run_study_command"]

STUDY_COMMANDS = ("policy-features", "preregister")
"""The subcommands this module adds."""


def add_study_commands(subparsers: Any) -> None:
    """Add ``policy-features`` and ``preregister`` to an argparse subparsers object."""
    from learn.core.runtime import default_device

    formatter = argtypes.HelpFormatter
    store = subparsers.add_parser(
        "policy-features", help="the policy's own store, rendered and encoded without writing images (.npz)",
        formatter_class=formatter,
        description="Draw new targets of the classifiers' store config at target indices the store does not hold, "
                    "render them chunk by chunk on the device, encode every view with each frozen classifier and "
                    "write one feature table per classifier in export-features' layout (split 'policy-store'), "
                    "recording both seed ranges. A restarted run renders only the chunks it had not finished.")
    store.add_argument("--checkpoint", nargs="+", required=True, help="frozen classifiers (.pt or sidecar), one table each")
    store.add_argument("--data", required=True, help="the classifiers' dataset store (its config is drawn from)")
    store.add_argument("--targets", type=argtypes.positive_int, required=True, help="targets of the policy store")
    store.add_argument("--seed-offset", type=argtypes.non_negative_int, default=None,
                       help="first target index of the policy store (default: the store's target count; a range "
                            "overlapping the store's targets is refused)")
    store.add_argument("--out", nargs="+", type=argtypes.path_text, required=True, help="one table (.npz) per --checkpoint")
    store.add_argument("--work", default=None, help="folder of the per-chunk files (default: the first --out with .parts)")
    store.add_argument("--chunk-targets", type=argtypes.positive_int, default=None,
                       help="targets per render launch and resumable chunk (default: 256 on CUDA, 16 on the CPU)")
    store.add_argument("--device", default=default_device(), help="torch device; rendering runs on it too")
    store.add_argument("--no-progress", action="store_true", help="no progress bar")

    register = subparsers.add_parser(
        "preregister", help="write, or check against, a study's pre-registration (JSON)", formatter_class=formatter,
        description="Write the settings of every stage of a study, with the commit, before the test split is read; "
                    "with --check, refuse settings that differ from the file's, naming each.")
    register.add_argument("--settings", required=True, help="the study's settings (a JSON file)")
    register.add_argument("--out", type=argtypes.path_text, required=True, help="the pre-registration file")
    register.add_argument("--check", action="store_true", help="check the settings against --out instead of writing it")


def _policy_features(args: argparse.Namespace) -> None:
    from sonarsim.core.atomic import check_output_path

    from learn.rl.policy_store import policy_features

    if len(args.out) != len(args.checkpoint):
        raise ConfigError(f"give one --out per --checkpoint (got {len(args.checkpoint)} and {len(args.out)})")
    for out in args.out:
        check_output_path(out, what="--out")
    work = args.work or str(Path(args.out[0]).with_suffix(".parts"))
    try:
        written = policy_features(args.checkpoint, args.data, args.out, target_count=args.targets,
                                  first_target=args.seed_offset, device=args.device, work=work,
                                  chunk_targets=args.chunk_targets, progress=not args.no_progress)
    except ConfigError as error:
        raise ConfigError(str(error).replace("first_target", "--seed-offset").replace("target_count", "--targets")) from None
    for path in written:
        print(f"wrote {path} ({path.stat().st_size / 1e6:.2f} MB)")


def _preregister(args: argparse.Namespace) -> None:
    from sonarsim.core.atomic import check_output_path

    from learn.analysis.preregistration import check_preregistration, write_preregistration

    try:
        settings = json.loads(Path(args.settings).read_text())
    except (OSError, ValueError) as exc:
        raise ConfigError(f"--settings {args.settings} is not readable JSON ({type(exc).__name__})") from None
    if args.check:
        record = check_preregistration(args.out, settings)
        print(f"settings match the pre-registration {args.out} (commit {str(record.get('commit'))[:12]})")
        return
    path = write_preregistration(settings, check_output_path(args.out, what="--out"))
    print(f"wrote {path}")


def run_study_command(args: argparse.Namespace) -> int:
    """Run a parsed ``policy-features`` or ``preregister``; returns the exit status (2: user mistake)."""
    commands = {"policy-features": _policy_features, "preregister": _preregister}
    return run_command(commands[args.command], args, flags=LIBRARY_FLAGS)
