"""Command line of the paired comparisons and the summary: ``python -m learn compare|summary``.

``learn.cli.main`` adds these subcommands with :func:`add_compare_commands` and dispatches them with
:func:`run_compare_command`. User mistakes print one line, ``error: ...``, to stderr and exit with
status 2; other exceptions are bugs and keep their traceback.

- ``compare --policy P --features-val F --features-test F [--features-fit F] [--no-avg-features-test F]
  --json OUT``: every policy on the same test episodes, choices on val (:func:`learn.analysis.paired.compare`).
- ``summary --runs DIR... --out results/reproduction/summary.json`` (:mod:`learn.analysis.summary`).
- ``select-policy --candidates A.pt B.pt ... --out vqf-KIND.pt``: of V-QF runs that differ only in
  their options (Double DQN, n-step, posterior input), keep the one with the highest validation
  return (ties: the first listed), copied with its sidecar, which then names the candidates and
  their validation returns. The test split plays no part.
"""

from __future__ import annotations

import argparse
from typing import Any

from sonarsim.core import argtypes
from learn.cli.base import LIBRARY_FLAGS
from sonarsim.core.errors import run_command

__all__ = ["COMPARE_COMMANDS", "add_compare_commands", "run_compare_command"]

COMPARE_COMMANDS = ("compare", "summary", "select-policy")
"""The subcommands this module adds."""


def add_compare_commands(subparsers: Any) -> None:
    """Add ``compare``, ``summary`` and ``select-policy`` to an argparse subparsers object."""
    from learn.core.runtime import default_device

    formatter = argtypes.HelpFormatter
    compare = subparsers.add_parser(
        "compare", help="paired comparisons of V-QF and the baselines with bootstrap CIs", formatter_class=formatter,
        description="Run V-QF, RAND1/2 (masked and the paper's unmasked), EXH, confidence stop + best fixed order, "
                    "the pose-aware chooser and the label oracle on the same test episodes; the baselines' choices "
                    "are made on val; writes the paired differences with 95%% bootstrap intervals over targets.")
    compare.add_argument("--policy", required=True, help="V-QF checkpoint (.pt or its .json)")
    compare.add_argument("--classifier", default=None, help="classifier (default: the one the policy records)")
    compare.add_argument("--features-val", required=True, help="val-split feature table (.npz)")
    compare.add_argument("--features-test", required=True, help="test-split feature table with subset_probs (.npz)")
    compare.add_argument("--features-fit", default=None,
                         help="the policy's training table (train-policy, with aspect_deg): fits the pose-aware chooser")
    compare.add_argument("--no-avg-features-test", default=None,
                         help="test table of the same-seed classifier without AVG: adds avg_minus_no_avg")
    compare.add_argument("--json", type=argtypes.path_text, required=True, help="output JSON")
    compare.add_argument("--resamples", type=argtypes.positive_int, default=10_000, help="bootstrap resamples")
    compare.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the random policies and the bootstrap")
    compare.add_argument("--device", default=default_device(), help="torch device")

    summary = subparsers.add_parser(
        "summary", help="results/reproduction/summary.json from the pipeline's seed folders", formatter_class=formatter,
        description="Pool the paired comparisons and evaluations of every training seed into one JSON "
                    "(layout: learn.analysis.summary).")
    summary.add_argument("--runs", nargs="+", required=True, help="run folders holding seedS/ (or seedS/ folders)")
    summary.add_argument("--out", type=argtypes.path_text, default="results/reproduction/summary.json", help="output JSON")
    summary.add_argument("--model", default="gmvatr-avg", help="classifier whose V-QF the summary is about")
    summary.add_argument("--resamples", type=argtypes.positive_int, default=10_000, help="bootstrap resamples")
    summary.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the bootstrap")
    summary.add_argument("--arm", action="append", default=None, metavar="NAME=DIR",
                         help="an arm of the study and its run folder (repeat: one per arm, the default arm's "
                              "--runs included); adds 'arms' with each arm's keys")

    select = subparsers.add_parser(
        "select-policy", help="keep the V-QF variant with the best validation return", formatter_class=formatter,
        description="Copy the candidate with the highest val mean return (from its sidecar) to --out, with its "
                    "sidecar, recording every candidate's val return.")
    select.add_argument("--candidates", nargs="+", required=True, help="V-QF checkpoints (.pt) of one classifier")
    select.add_argument("--out", type=argtypes.path_text, required=True, help="the selected policy's path, e.g. policies/vqf-gmvatr-avg.pt")


def check_resamples(resamples: int) -> None:
    """``--resamples`` against this machine's memory (``learn.core.limits.check_bootstrap``), naming the flag."""
    from sonarsim.core.errors import ConfigError
    from learn.core.limits import check_bootstrap

    try:
        check_bootstrap(resamples)
    except ConfigError as error:
        raise ConfigError(str(error).replace("resamples", "--resamples", 1)) from None


def _compare(args: argparse.Namespace) -> None:
    from sonarsim.core.atomic import atomic_write_json, check_output_path

    from learn.analysis.paired import compare
    from learn.core.runtime import resolve_device, seed_everything

    path = check_output_path(args.json, what="--json")
    check_resamples(args.resamples)
    seed_everything(args.seed)
    result = compare(args.policy, args.features_val, args.features_test, classifier_path=args.classifier,
                     fit_features=args.features_fit, no_avg_test_features=args.no_avg_features_test, seed=args.seed,
                     resamples=args.resamples, device=str(resolve_device(args.device)))
    atomic_write_json(path, result)
    print(f"{'policy':<24} {'knows':<12} {'accuracy':>9} {'views':>6}")
    for name, metrics in result["metrics"].items():
        print(f"{name:<24} {metrics['knows'].split(' ')[0]:<12} {metrics['accuracy']:>9.4f} "
              f"{metrics['average_views']:>6.2f}")
    for key, value in result["comparisons"].items():
        low, high = value["ci95"]
        print(f"{key:<34} {value['mean']:+.4f}  95% CI [{low:+.4f}, {high:+.4f}]")
    print(f"wrote {path}")


def _summary(args: argparse.Namespace) -> None:
    from learn.analysis.summary import write_summary

    from sonarsim.core.errors import ConfigError

    check_resamples(args.resamples)
    arms: dict[str, list[str]] = {}
    for text in args.arm or []:
        name, _, folder = text.partition("=")
        if not name or not folder:
            raise ConfigError(f"--arm {text!r}: expected NAME=DIR, e.g. --arm authors=runs/study/authors")
        if name in arms:
            raise ConfigError(f"--arm {name} given twice")
        arms[name] = [folder]
    path = write_summary(args.runs, args.out, arms=arms or None, model=args.model, resamples=args.resamples,
                         seed=args.seed)
    print(f"wrote {path}")


def _select(args: argparse.Namespace) -> None:
    from learn.rl.selection import select_policy

    sidecar = select_policy(args.candidates, args.out)
    for name, value in sidecar["selection"]["candidates"].items():
        print(f"{name:<40} val return {value:8.4f}{'  (selected)' if name == sidecar['selection']['selected'] else ''}")
    print(f"wrote {args.out}")


def run_compare_command(args: argparse.Namespace) -> int:
    """Run a parsed ``compare``, ``summary`` or ``select-policy``; returns the exit status (2: user mistake)."""
    return run_command({"compare": _compare, "summary": _summary, "select-policy": _select}[args.command], args, flags=LIBRARY_FLAGS)
