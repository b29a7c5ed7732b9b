"""Command line of the view policies: ``python -m learn train-policy|evaluate-policy``.

``learn.cli.main`` adds these subcommands with :func:`add_policy_commands` and dispatches them with
:func:`run_policy_command`; ``python -m learn.cli.policy`` runs them on their own. As in
``learn.cli.main``, user mistakes print one line, ``error: ...``, to stderr and exit with status 2;
other exceptions are bugs and keep their traceback.

- ``train-policy --classifier PATH (--data DIR | --features-train F --features-val F) --out PATH``
  (several classifiers, tables, outs and seeds: a group of runs trained at once, :mod:`learn.rl.dqn_group`)
  trains V-QF (:func:`learn.rl.dqn.train_dqn`) on the frozen classifier's features of the train split,
  selecting on val. With ``--data`` the store's train and val splits are encoded once first.
- ``evaluate-policy --policy PATH --split test (--data DIR | --features F)`` reports accuracy,
  macro recall, average views and mean reward of V-QF and, with ``--baselines``, of RAND1, RAND2,
  EXH and ORACLE on the same episodes (every target from every first view, or ``--episodes N``
  of them drawn with ``--seed``), and writes them with their provenance to JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sonarsim.core import argtypes
from sonarsim.core.atomic import atomic_write_text, check_output_path
from sonarsim.core.errors import run_command

from learn.analysis.paper import PAPER_TABLE_II
from learn.cli.base import LIBRARY_FLAGS, ConfigFlag, OneLineErrorParser, add_config_flags, config_kwargs, fields_as_flags
from sonarsim.core.errors import ConfigError

__all__ = ["POLICY_COMMANDS", "add_policy_commands", "main", "run_policy_command"]

POLICY_COMMANDS = ("train-policy", "evaluate-policy")
"""The subcommands this module adds."""



def _count_or_none(text: str) -> int | None:
    """An integer >= 0, where 0 means None (no such limit)."""
    return argtypes.non_negative_int(text) or None


DQN_FLAGS: tuple[ConfigFlag, ...] = (
    ConfigFlag("--steps", "total_steps", type=argtypes.positive_int),
    ConfigFlag("--gradient-steps", "gradient_steps", type=argtypes.positive_int,
               help="budget in gradient steps instead of --steps (>= 1e5 for a converged run)"),
    ConfigFlag("--time-limit", "time_limit_s", type=argtypes.finite_float, metavar="SECONDS"),
    ConfigFlag("--envs", "env_count", type=argtypes.positive_int),
    ConfigFlag("--batch-size", "batch_size", type=argtypes.positive_int),
    ConfigFlag("--updates-per-iteration", "updates_per_iteration"),
    ConfigFlag("--buffer-size", "buffer_size", type=argtypes.positive_int),
    ConfigFlag("--lr", "learning_rate", type=argtypes.positive_float),
    ConfigFlag("--gamma", "gamma", type=argtypes.finite_float),
    ConfigFlag("--double", "double_dqn"),
    ConfigFlag("--n-step", "n_step", type=argtypes.positive_int),
    ConfigFlag("--dueling", "dueling"),
    ConfigFlag("--target-sync-steps", "target_sync_steps"),
    ConfigFlag("--tau", "tau", type=argtypes.finite_float),
    ConfigFlag("--learning-starts", "learning_starts"),
    ConfigFlag("--exploration-steps", "exploration_steps", type=_count_or_none,
               help="environment steps after --learning-starts over which epsilon decays (0: "
                    "--exploration-fraction of the planned steps)"),
    ConfigFlag("--exploration-fraction", "exploration_fraction", type=argtypes.finite_float),
    ConfigFlag("--start-epsilon", "start_epsilon", type=argtypes.finite_float),
    ConfigFlag("--end-epsilon", "end_epsilon", type=argtypes.finite_float),
    ConfigFlag("--hidden", "hidden", type=argtypes.positive_int),
    ConfigFlag("--class-probs", "class_prob_input"),
    ConfigFlag("--aspect-input", "aspect_input"),
    ConfigFlag("--first-view-only", "all_rotations", help="only physical view 0 is ever the first contact "
               "(default: all K)"),
    ConfigFlag("--log-every", "log_every_steps"),
    ConfigFlag("--eval-every", "eval_every_steps"),
    ConfigFlag("--plateau-patience", "plateau_patience", type=_count_or_none,
               help="stop after this many val evaluations without progress, once exploration is over (0: never)"),
    ConfigFlag("--plateau-min-delta", "plateau_min_delta", type=argtypes.finite_float),
    ConfigFlag("--no-progress", "progress", help="no progress bar"),
    ConfigFlag("--no-cuda-graph", "cuda_graph", help="on CUDA, launch a group's gradient step kernel by kernel "
               "instead of replaying it as one captured CUDA graph"),
)
"""train-policy's flags, each setting one :class:`learn.rl.dqn.DQNConfig` field (its default and docstring);
``--seed`` is added on its own (one value per run of a group)."""



def add_policy_commands(subparsers: Any) -> None:
    """Add ``train-policy`` and ``evaluate-policy`` to an argparse subparsers object.

    Args:
        subparsers: what ``parser.add_subparsers()`` returned (its parser class is reused, so
            ``learn.cli.main``'s one-line errors apply).
    """
    from learn.dataset.store import SPLITS
    from learn.rl.dqn import DQNConfig
    from learn.core.runtime import default_device

    formatter = argtypes.HelpFormatter
    train = subparsers.add_parser(
        "train-policy", help="train the V-QF view policy (DQN) on a frozen classifier", formatter_class=formatter,
        description="Train V-QF on the frozen classifier's features of the train split, select on val; writes "
                    "NAME.pt, NAME.json (provenance), NAME.train-log.csv and NAME.train-curve.png.")
    train.add_argument("--classifier", required=True, nargs="+",
                       help="frozen classifier checkpoint (.pt or its .json); several: a group of runs, one per "
                            "classifier, trained at once (learn.rl.dqn_group), each with its own tables, --out and --seed")
    train.add_argument("--data", default=None, help="dataset store; its train and val splits are encoded once")
    train.add_argument("--features-train", default=None, nargs="+",
                       help="train-split feature table (.npz from export-features), instead of --data")
    train.add_argument("--features-val", default=None, nargs="+", help="val-split feature table (.npz), with --features-train")
    train.add_argument("--out", type=argtypes.path_text, required=True, nargs="+",
                       help="policy weights file to write, e.g. assets/vqf-gmvatr-avg.pt")
    train.add_argument("--seed", type=argtypes.seed, nargs="+", default=[0],
                       help="seed of random, numpy, torch and the environments (one, or one per run of a group)")
    add_config_flags(train, DQNConfig, DQN_FLAGS)
    train.add_argument("--encode-batch-size", type=argtypes.positive_int, default=64, help="targets per encoder batch (--data)")
    train.add_argument("--device", default=default_device(), help="torch device")
    train.add_argument("--features-test", default=None, nargs="+",
                       help="test-split feature table (.npz): records policy_train_vs_test_gap in the sidecar")

    evaluate = subparsers.add_parser(
        "evaluate-policy", help="accuracy, recall, views and reward of V-QF and the baselines",
        formatter_class=formatter,
        description="Run V-QF (and with --baselines RAND1, RAND2, EXH, ORACLE) on the same episodes of a split; "
                    "prints a table and writes JSON.")
    evaluate.add_argument("--policy", required=True, help="V-QF checkpoint (.pt or its .json)")
    evaluate.add_argument("--split", choices=list(SPLITS), default="test", help="split")
    evaluate.add_argument("--data", default=None, help="dataset store (the split is encoded with the classifier)")
    evaluate.add_argument("--features", default=None, help="feature table of the split (.npz), instead of --data")
    evaluate.add_argument("--classifier", default=None,
                          help="classifier checkpoint; if omitted, the one recorded in the policy's sidecar")
    evaluate.add_argument("--baselines", action="store_true", help="also RAND1, RAND2, EXH and ORACLE")
    evaluate.add_argument("--episodes", type=argtypes.positive_int, default=None,
                          help="episodes drawn with --seed (unset: every target from every first view)")
    evaluate.add_argument("--json", type=argtypes.path_text, default=None,
                          help="output JSON; if omitted, <policy stem>.eval-<split>.json beside the policy")
    evaluate.add_argument("--encode-batch-size", type=argtypes.positive_int, default=64, help="targets per encoder batch (--data)")
    evaluate.add_argument("--device", default=default_device(), help="torch device")
    evaluate.add_argument("--seed", type=argtypes.seed, default=0, help="seed of the episode sample and the random baselines")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")


def run_policy_command(args: argparse.Namespace) -> int:
    """Run a parsed ``train-policy`` or ``evaluate-policy``; returns the exit status (2: user mistake)."""
    import warnings

    # torch_geometric scripts a few helpers at import; torch warns about that on every run.
    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated", category=FutureWarning)
    commands = {"train-policy": _train_policy, "evaluate-policy": _evaluate_policy}
    return run_command(commands[args.command], args, flags=LIBRARY_FLAGS)


# ---------------------------------------------------------------------------------------------
# train-policy
# ---------------------------------------------------------------------------------------------


#: train-policy's and evaluate-policy's flags for the arguments of learn.rl.run_inputs
RUN_INPUT_FLAGS = {"features_train": "--features-train", "features_val": "--features-val",
                   "features_test": "--features-test", "classifier_path": "--classifier", "store": "--data"}


def _group_lists(args: argparse.Namespace) -> list[dict[str, Any]]:
    """One dict per run (classifier, features_train, features_val, features_test, out, seed) from
    train-policy's lists, which have one entry per run (--seed also one for all)."""
    count = len(args.out)
    lists = {"classifier": args.classifier, "features_train": args.features_train,
             "features_val": args.features_val, "features_test": args.features_test, "seed": args.seed}
    if count > 1 and args.data is not None:
        raise ConfigError("a group of runs (several --out) trains on feature tables: give --features-train and "
                          "--features-val, one per run, instead of --data")
    for name, values in lists.items():
        if values is None:
            lists[name] = [None] * count
        elif name == "seed" and len(values) == 1:
            lists[name] = values * count
        elif len(values) != count:
            flag = "--" + name.replace("_", "-")
            raise ConfigError(f"{flag} names {len(values)} for {count} run{'s' if count != 1 else ''} (--out): give one per run")
    return [{name: values[index] for name, values in lists.items()} | {"out": args.out[index]}
            for index in range(count)]


def _train_policy(args: argparse.Namespace) -> None:
    from learn.classifiers.checkpoint import CHECKPOINT_COMPANIONS
    from learn.rl.dqn import DQNConfig, train_dqn
    from learn.rl.dqn_group import train_dqn_group
    from learn.core.runtime import resolve_device

    use_tables = args.features_train is not None or args.features_val is not None
    if args.data is not None and use_tables:
        raise ConfigError("give either --data or --features-train/--features-val, not both")
    if args.data is None and not use_tables:
        raise ConfigError("give the training data: --data DIR or --features-train FILE --features-val FILE")
    if use_tables and (args.features_train is None or args.features_val is None):
        raise ConfigError("--features-train and --features-val go together")
    runs = _group_lists(args)
    for run in runs:
        out = Path(run["out"])
        if out.suffix != ".pt":
            raise ConfigError(f"--out must name a .pt weights file (got {run['out']})")
        check_output_path(out, what="--out", companions=CHECKPOINT_COMPANIONS)
    device = resolve_device(args.device)
    try:
        cfgs = [DQNConfig(**config_kwargs(args, DQN_FLAGS), seed=run["seed"], device=str(device)) for run in runs]
    except ConfigError as error:
        raise ConfigError(_as_flags(str(error))) from None
    cfg = cfgs[0]
    from learn.core.limits import check_policy_job, check_policy_steps

    if cfg.time_limit_s is None:  # a time limit bounds the run itself
        check_policy_steps(cfg.iterations * cfg.env_count, what=f"--steps {cfg.total_steps}" if cfg.gradient_steps
                           is None else f"--gradient-steps {cfg.gradient_steps}")
    try:
        check_policy_job(cfg)
    except ConfigError as error:
        raise ConfigError(_as_flags(str(error))) from None
    members = [_member(run, args, cfg, device) for run in runs]
    if len(members) == 1:
        member = members[0]
        results = [train_dqn(cfg, member.train_data, member.val_data, member.classifier, out_path=member.out_path,
                             provenance=member.provenance)]
    else:
        results = train_dqn_group(cfgs, members)
    for result in results:
        metrics = result.val_metrics
        print(f"{result.path.name} val (greedy, {metrics['episode_count']} episodes): accuracy "
              f"{metrics['accuracy']:.4f}, macro recall {metrics['macro_recall']:.4f}, views "
              f"{metrics['average_views']:.3f}, reward {metrics['mean_reward']:.3f}")
        print(f"wrote {result.path}, {result.path.with_suffix('.json').name}, "
              f"{result.path.with_suffix('.train-log.csv').name} and {result.path.with_suffix('.train-curve.png').name}")


def _as_flags(message: str) -> str:
    """A DQNConfig message with each field named by its flag (DQN_FLAGS)."""
    return fields_as_flags(message, DQN_FLAGS)


def _member(run: dict[str, Any], args: argparse.Namespace, cfg: Any, device: Any) -> Any:
    """One run's classifier, tables and provenance (:func:`learn.rl.run_inputs.load_run_inputs`),
    its errors in flags; the train-versus-test gap printed when a test table was given."""
    from learn.rl.run_inputs import load_run_inputs

    try:
        member = load_run_inputs(run["classifier"], run["out"], device=device, features_train=run["features_train"],
                                 features_val=run["features_val"], features_test=run["features_test"],
                                 store=args.data, encode_batch_size=args.encode_batch_size, progress=cfg.progress)
    except ConfigError as error:
        raise ConfigError(fields_as_flags(str(error), RUN_INPUT_FLAGS)) from None
    leakage = member.provenance.get("leakage")
    if leakage is not None:
        print(f"{member.out_path.name} policy_train_vs_test_gap: {leakage['policy_train_vs_test_gap']:+.4f} "
              f"({'within' if leakage['within_tolerance'] else 'OUTSIDE'} +-{leakage['tolerance']}; "
              f"standard error {leakage['gap_standard_error']:.4f} over targets)")
    return member


# ---------------------------------------------------------------------------------------------
# evaluate-policy
# ---------------------------------------------------------------------------------------------


def _recorded_classifier(policy_path: Path, sidecar: dict[str, Any]) -> Path:
    recorded = (sidecar.get("classifier") or {}).get("path")
    if not recorded:
        raise ConfigError(f"policy {policy_path} records no classifier; pass --classifier PATH")
    for candidate in (policy_path.parent / recorded, Path(recorded)):
        if candidate.is_file():
            return candidate
    raise ConfigError(f"classifier {recorded} recorded by {policy_path} not found beside it; pass --classifier PATH")


def format_policy_table(metrics: dict[str, dict[str, Any]], paper: dict[str, dict[str, float]] | None = None) -> str:
    """A fixed-width table of policy metrics, with the paper's Table II beside them when known."""
    header = f"{'policy':<8} {'accuracy':>9} {'recall':>8} {'views':>7} {'reward':>8}"
    if paper:
        header += f"   {'paper acc':>9} {'recall':>7} {'views':>6}"
    lines = [header, "-" * len(header)]
    for name, m in metrics.items():
        line = (f"{name:<8} {m['accuracy']:>9.4f} {m['macro_recall']:>8.4f} {m['average_views']:>7.3f} "
                f"{m['mean_reward']:>8.3f}")
        if paper and name in paper:
            p = paper[name]
            line += f"   {p['accuracy']:>9.2f} {p['recall']:>7.2f} {p['average_views']:>6.2f}"
        lines.append(line)
    return "\n".join(lines)


def _policy_classifier(args: argparse.Namespace, loaded: Any, device: Any) -> tuple[Any, dict[str, Any], Path]:
    """The classifier ``--classifier`` names, or the one the policy's sidecar records; checked to be
    the one the policy was trained with."""
    sidecar = loaded.sidecar
    classifier_path = Path(args.classifier) if args.classifier else _recorded_classifier(loaded.path, sidecar)
    from learn.rl.run_inputs import load_classifier

    classifier, classifier_sidecar, classifier_path = load_classifier(classifier_path, device)
    recorded_sha = (sidecar.get("classifier") or {}).get("weights_sha256")
    if recorded_sha and recorded_sha != classifier_sidecar.get("weights_sha256"):
        raise ConfigError(f"classifier {classifier_path} is not the one policy {loaded.path} was trained with "
                          f"(sha256 {str(classifier_sidecar.get('weights_sha256'))[:12]}... vs {recorded_sha[:12]}...)")
    return classifier, classifier_sidecar, classifier_path


def _evaluation_features(args: argparse.Namespace, classifier_sidecar: dict[str, Any], classifier_path: Path,
                         device: Any) -> Any:
    """The split's FeatureSet: ``--features`` (checked against the split and classifier) or encoded ``--data``."""
    from learn.classifiers.features import FeatureSet
    from learn.rl.run_inputs import check_features_match

    if args.features is not None:
        data = FeatureSet.load(args.features)
        table_split = data.info.get("split")
        if table_split is not None and table_split != args.split:
            raise ConfigError(f"--features {args.features} holds split {table_split!r}, not --split {args.split}")
        check_features_match(data, classifier_sidecar, f"--features {args.features}")
        return data
    return FeatureSet.from_store(classifier_path, args.data, args.split, device=device,
                                 batch_size=args.encode_batch_size, progress=not args.no_progress)


def _evaluate_policy(args: argparse.Namespace) -> None:
    import numpy as np

    from sonarsim.core.provenance import provenance_record

    from learn.classifiers.checkpoint import device_description
    from learn.rl.policy_checkpoint import load_policy_checkpoint
    from learn.classifiers.features import all_episodes, sample_episodes
    from learn.rl.rollouts import ViewReward
    from learn.rl.policies import (
        ExhaustivePolicy,
        MatchedRandomPolicy,
        OraclePolicy,
        RandomViewsPolicy,
        VQFPolicy,
        evaluate_policies,
    )
    from learn.core.runtime import resolve_device, seed_everything

    if (args.data is None) == (args.features is None):
        raise ConfigError("give the split's data: --data DIR or --features FILE.npz (one of them)")
    policy = Path(args.policy)
    check_output_path(args.json or policy.with_name(f"{policy.stem}.eval-{args.split}.json"),
                      what="--json" if args.json else "the default --json (beside the policy)")
    device = resolve_device(args.device)
    seed_everything(args.seed)
    loaded = load_policy_checkpoint(args.policy, device=device)
    sidecar = loaded.sidecar
    classifier, classifier_sidecar, classifier_path = _policy_classifier(args, loaded, device)
    data = _evaluation_features(args, classifier_sidecar, classifier_path, device)
    dqn_config = sidecar.get("dqn_config", {})
    all_rotations = bool(dqn_config.get("all_rotations", True))
    reward = ViewReward(**dqn_config["reward"]) if "reward" in dqn_config else ViewReward()
    if args.episodes is not None:
        targets, rotations = sample_episodes(data, args.episodes, np.random.default_rng(args.seed),
                                             all_rotations=all_rotations)
    else:
        targets, rotations = all_episodes(data, all_rotations=all_rotations)

    vqf = VQFPolicy(loaded.network, data, classifier, device=device, reward=reward)
    policies = [vqf]
    if args.baselines:
        policies += [RandomViewsPolicy(data), MatchedRandomPolicy(vqf), ExhaustivePolicy(data),
                     OraclePolicy(data, classifier, device=device)]
    class_count = loaded.network.config.class_count
    evaluation = evaluate_policies(policies, data, classifier, targets=targets, rotations=rotations, device=device,
                                   seed=args.seed, reward=reward, class_count=class_count)
    model_kind = (sidecar.get("classifier") or {}).get("model_kind") or classifier_sidecar.get(
        "model_config", {}).get("kind")
    paper = PAPER_TABLE_II.get(str(model_kind))
    result = {
        "format": "learn.policy-eval/1",
        "policy": {"path": str(loaded.path), "weights_sha256": sidecar.get("weights_sha256")},
        "classifier": {"path": str(classifier_path), "weights_sha256": classifier_sidecar.get("weights_sha256"),
                       "model_kind": model_kind},
        "split": args.split,
        "data": {"source": data.info.get("source"), "target_count": data.target_count,
                 "file_sha256": data.info.get("file_sha256")},
        "episodes": {"count": int(targets.size), "all_rotations": all_rotations,
                     "sampled": args.episodes is not None, "seed": args.seed},
        "reward": dataclasses.asdict(reward),
        "metrics": evaluation.metrics,
        "paper_table_ii": paper,
        **provenance_record(device=device_description(device), argv=sys.argv),
    }
    json_path = Path(args.json) if args.json else loaded.path.with_name(f"{loaded.path.stem}.eval-{args.split}.json")
    atomic_write_text(json_path, json.dumps(result, indent=2) + "\n")
    print(f"{args.split}: {targets.size} episodes ({data.target_count} targets"
          f"{', every first view' if all_rotations and args.episodes is None else ''}); classifier {model_kind}")
    print(format_policy_table(evaluation.metrics, paper))
    print(f"wrote {json_path}")


# ---------------------------------------------------------------------------------------------
# Standalone entry point
# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """A parser with just the policy subcommands (``python -m learn.cli.policy``)."""
    parser = OneLineErrorParser(prog="python -m learn.cli.policy", description="Train and evaluate the V-QF view policy.",
                     formatter_class=argtypes.HelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(POLICY_COMMANDS) + "}")
    add_policy_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse and run; returns the exit status."""
    return run_policy_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
