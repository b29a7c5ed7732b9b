"""Command line of the view policies: ``python -m learn train-policy|evaluate-policy``.

``learn.cli`` adds these subcommands with :func:`add_policy_commands` and dispatches them with
:func:`run_policy_command`; ``python -m learn.policy_cli`` runs them on their own. As in
``learn.cli``, user mistakes print one line, ``error: ...``, to stderr and exit with status 2;
other exceptions are bugs and keep their traceback.

- ``train-policy --classifier PATH (--data DIR | --features-train F --features-val F) --out PATH``
  trains V-QF (:func:`learn.dqn.train_dqn`) on the frozen classifier's features of the train split,
  selecting on val. With ``--data`` the store's train and val splits are encoded once first.
- ``evaluate-policy --policy PATH --split test (--data DIR | --features F)`` reports accuracy,
  macro recall, average views and mean reward of V-QF and, with ``--baselines``, of RAND1, RAND2,
  EXH and ORACLE on the same episodes (every target from every first view, or ``--episodes N``
  of them drawn with ``--seed``), and writes them with their provenance to JSON.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from .cli_base import OneLineErrorParser
from .errors import ConfigError, LearnError
from .paper import PAPER_TABLE_II

__all__ = ["POLICY_COMMANDS", "add_policy_commands", "main", "run_policy_command"]

POLICY_COMMANDS = ("train-policy", "evaluate-policy")
"""The subcommands this module adds."""



def add_policy_commands(subparsers: Any) -> None:
    """Add ``train-policy`` and ``evaluate-policy`` to an argparse subparsers object.

    Args:
        subparsers: what ``parser.add_subparsers()`` returned (its parser class is reused, so
            ``learn.cli``'s one-line errors apply).
    """
    from .data import SPLITS
    from .dqn import DQNConfig
    from .runtime import default_device

    formatter = argparse.ArgumentDefaultsHelpFormatter
    defaults = DQNConfig()
    train = subparsers.add_parser(
        "train-policy", help="train the V-QF view policy (DQN) on a frozen classifier", formatter_class=formatter,
        description="Train V-QF on the frozen classifier's features of the train split, select on val; writes "
                    "NAME.pt, NAME.json (provenance), NAME.train-log.csv and NAME.train-curve.png.")
    train.add_argument("--classifier", required=True, help="frozen classifier checkpoint (.pt or its .json)")
    train.add_argument("--data", default=None, help="dataset store; its train and val splits are encoded once")
    train.add_argument("--features-train", default=None, help="train-split feature table (.npz from export-features), "
                       "instead of --data")
    train.add_argument("--features-val", default=None, help="val-split feature table (.npz), with --features-train")
    train.add_argument("--out", required=True, help="policy weights file to write, e.g. assets/vqf-gmvatr-avg.pt")
    train.add_argument("--steps", type=int, default=defaults.total_steps, help="environment steps (paper: ~3.5M)")
    train.add_argument("--time-limit", type=float, default=None, metavar="SECONDS",
                       help="stop once past this wall time, keeping the best policy so far")
    train.add_argument("--envs", type=int, default=defaults.env_count, help="environments stepped in parallel")
    train.add_argument("--batch-size", type=int, default=defaults.batch_size, help="transitions per gradient step")
    train.add_argument("--updates-per-iteration", type=int, default=defaults.updates_per_iteration,
                       help="gradient steps per parallel environment step")
    train.add_argument("--buffer-size", type=int, default=defaults.buffer_size, help="replay capacity [transitions]")
    train.add_argument("--lr", type=float, default=defaults.learning_rate, help="Adam learning rate")
    train.add_argument("--gamma", type=float, default=defaults.gamma, help="discount factor")
    train.add_argument("--double", action="store_true", help="Double DQN targets")
    train.add_argument("--target-sync-steps", type=int, default=defaults.target_sync_steps,
                       help="environment steps between target-network updates")
    train.add_argument("--tau", type=float, default=defaults.tau, help="target update fraction (1: hard copy)")
    train.add_argument("--learning-starts", type=int, default=defaults.learning_starts,
                       help="environment steps of random actions before learning")
    train.add_argument("--exploration-fraction", type=float, default=defaults.exploration_fraction,
                       help="fraction of --steps over which epsilon decays")
    train.add_argument("--start-epsilon", type=float, default=defaults.start_epsilon, help="initial epsilon")
    train.add_argument("--end-epsilon", type=float, default=defaults.end_epsilon, help="final epsilon")
    train.add_argument("--hidden", type=int, default=defaults.hidden, help="Q-network width")
    train.add_argument("--class-probs", action="store_true",
                       help="also give the Q-network the classifier's probabilities (not in the paper)")
    train.add_argument("--first-view-only", action="store_true",
                       help="only physical view 0 is ever the first contact (default: all K)")
    train.add_argument("--log-every", type=int, default=defaults.log_every_steps,
                       help="environment steps between log rows")
    train.add_argument("--eval-every", type=int, default=defaults.eval_every_steps,
                       help="environment steps between validation evaluations (model selection)")
    train.add_argument("--encode-batch-size", type=int, default=64, help="targets per encoder batch (--data)")
    train.add_argument("--device", default=default_device(), help="torch device")
    train.add_argument("--seed", type=int, default=defaults.seed, help="seed of random, numpy, torch, environments")
    train.add_argument("--no-progress", action="store_true", help="no progress bar")
    _add_convergence_flags(train, defaults)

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
    evaluate.add_argument("--episodes", type=int, default=0,
                          help="episodes drawn with --seed (0: every target from every first view)")
    evaluate.add_argument("--json", default=None,
                          help="output JSON; if omitted, <policy stem>.eval-<split>.json beside the policy")
    evaluate.add_argument("--encode-batch-size", type=int, default=64, help="targets per encoder batch (--data)")
    evaluate.add_argument("--device", default=default_device(), help="torch device")
    evaluate.add_argument("--seed", type=int, default=0, help="seed of the episode sample and the random baselines")
    evaluate.add_argument("--no-progress", action="store_true", help="no progress bar")


def _add_convergence_flags(train: Any, defaults: Any) -> None:
    """train-policy's flags of the budget, the plateau stop, n-step returns and the leakage check."""
    train.add_argument("--gradient-steps", type=int, default=None,
                       help="budget in gradient steps instead of --steps (>= 1e5 for a converged run)")
    train.add_argument("--exploration-steps", type=int, default=defaults.exploration_steps,
                       help="environment steps after --learning-starts over which epsilon decays (0: "
                            "--exploration-fraction of the planned steps)")
    train.add_argument("--n-step", type=int, default=defaults.n_step, help="rewards summed per TD target")
    train.add_argument("--dueling", action="store_true", help="dueling Q head (Q = V + A - mean A)")
    train.add_argument("--plateau-patience", type=int, default=defaults.plateau_patience,
                       help="stop after this many val evaluations without progress, once exploration is over "
                            "(0: never)")
    train.add_argument("--plateau-min-delta", type=float, default=defaults.plateau_min_delta,
                       help="smallest rise of the val mean return that counts as progress")
    train.add_argument("--features-test", default=None,
                       help="test-split feature table (.npz): records policy_train_vs_test_gap in the sidecar")


def run_policy_command(args: argparse.Namespace) -> int:
    """Run a parsed ``train-policy`` or ``evaluate-policy``; returns the exit status (2: user mistake)."""
    import warnings

    # torch_geometric scripts a few helpers at import; torch warns about that on every run.
    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated", category=FutureWarning)
    commands = {"train-policy": _train_policy, "evaluate-policy": _evaluate_policy}
    try:
        commands[args.command](args)
    except LearnError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


# ---------------------------------------------------------------------------------------------
# train-policy
# ---------------------------------------------------------------------------------------------


def _load_classifier(path: str | Path, device: Any) -> tuple[Any, dict[str, Any], Path]:
    """(FrozenClassifier, its sidecar, its weights path), verified."""
    from .checkpoint import load_checkpoint
    from .frozen import FrozenClassifier

    loaded = load_checkpoint(path, device=device)
    return FrozenClassifier(loaded.model, device), loaded.sidecar, loaded.path


def _check_features_match(data: Any, classifier_sidecar: dict[str, Any], what: str) -> None:
    recorded = data.info.get("checkpoint_sha256")
    expected = classifier_sidecar.get("weights_sha256")
    if recorded is not None and recorded != expected:
        raise ConfigError(f"{what} was exported with classifier weights {str(recorded)[:12]}..., not this "
                          f"classifier's {str(expected)[:12]}...; export it with the same --checkpoint")


def _train_policy(args: argparse.Namespace) -> None:
    from .dqn import DQNConfig, train_dqn
    from .features import FeatureSet
    from .runtime import resolve_device

    use_tables = args.features_train is not None or args.features_val is not None
    if args.data is not None and use_tables:
        raise ConfigError("give either --data or --features-train/--features-val, not both")
    if args.data is None and not use_tables:
        raise ConfigError("give the training data: --data DIR or --features-train FILE --features-val FILE")
    if use_tables and (args.features_train is None or args.features_val is None):
        raise ConfigError("--features-train and --features-val go together")
    out = Path(args.out)
    if out.suffix != ".pt":
        raise ConfigError(f"--out must name a .pt weights file (got {args.out})")
    if args.encode_batch_size < 1:
        raise ConfigError(f"--encode-batch-size must be >= 1 (got {args.encode_batch_size})")
    device = resolve_device(args.device)
    cfg = DQNConfig(
        total_steps=args.steps, env_count=args.envs, buffer_size=args.buffer_size, batch_size=args.batch_size,
        updates_per_iteration=args.updates_per_iteration, learning_rate=args.lr, gamma=args.gamma,
        target_sync_steps=args.target_sync_steps, tau=args.tau, start_epsilon=args.start_epsilon,
        end_epsilon=args.end_epsilon, exploration_fraction=args.exploration_fraction,
        learning_starts=args.learning_starts, double_dqn=args.double, hidden=args.hidden,
        class_prob_input=args.class_probs, all_rotations=not args.first_view_only, log_every_steps=args.log_every,
        eval_every_steps=args.eval_every, seed=args.seed, device=str(device), time_limit_s=args.time_limit,
        progress=not args.no_progress, gradient_steps=args.gradient_steps,
        n_step=args.n_step, dueling=args.dueling, plateau_patience=args.plateau_patience or None,
        exploration_steps=args.exploration_steps or None,
        plateau_min_delta=args.plateau_min_delta)
    classifier, classifier_sidecar, classifier_path = _load_classifier(args.classifier, device)
    if use_tables:
        train_data, val_data = FeatureSet.load(args.features_train), FeatureSet.load(args.features_val)
        for data, flag in ((train_data, "--features-train"), (val_data, "--features-val")):
            _check_features_match(data, classifier_sidecar, f"{flag} {data.info.get('source')}")
    else:
        train_data, val_data = (FeatureSet.from_store(classifier_path, args.data, split, device=device,
                                                      batch_size=args.encode_batch_size,
                                                      progress=not args.no_progress) for split in ("train", "val"))
    provenance = {"classifier": {
        "path": os.path.relpath(classifier_path.resolve(), out.resolve().parent),
        "weights_sha256": classifier_sidecar.get("weights_sha256"),
        "model_kind": classifier_sidecar.get("model_config", {}).get("kind"),
        "commit": classifier_sidecar.get("commit"),
    }}
    if args.features_test is not None:
        from .leakage import leakage_record

        test_data = FeatureSet.load(args.features_test)
        _check_features_match(test_data, classifier_sidecar, f"--features-test {args.features_test}")
        provenance["leakage"] = leakage_record(classifier, train_data, test_data, device=device)
        print(f"policy_train_vs_test_gap: {provenance['leakage']['policy_train_vs_test_gap']:+.4f} "
              f"({'within' if provenance['leakage']['within_tolerance'] else 'OUTSIDE'} +-"
              f"{provenance['leakage']['tolerance']})")
    result = train_dqn(cfg, train_data, val_data, classifier, out_path=out, provenance=provenance)
    metrics = result.val_metrics
    print(f"val (greedy, {metrics['episode_count']} episodes): accuracy {metrics['accuracy']:.4f}, macro recall "
          f"{metrics['macro_recall']:.4f}, views {metrics['average_views']:.3f}, reward {metrics['mean_reward']:.3f}")
    print(f"wrote {result.path}, {result.path.with_suffix('.json').name}, "
          f"{result.path.with_suffix('.train-log.csv').name} and {result.path.with_suffix('.train-curve.png').name}")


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


def _evaluate_policy(args: argparse.Namespace) -> None:
    import numpy as np

    from .checkpoint import device_description, git_commit
    from .checkpoint import load_policy_checkpoint
    from .features import FeatureSet, all_episodes, sample_episodes
    from .rollouts import ViewReward
    from .policies import (
        ExhaustivePolicy,
        MatchedRandomPolicy,
        OraclePolicy,
        RandomViewsPolicy,
        VQFPolicy,
        evaluate_policies,
    )
    from .runtime import resolve_device, seed_everything

    if (args.data is None) == (args.features is None):
        raise ConfigError("give the split's data: --data DIR or --features FILE.npz (one of them)")
    if args.episodes < 0:
        raise ConfigError(f"--episodes must be >= 0 (got {args.episodes})")
    if args.encode_batch_size < 1:
        raise ConfigError(f"--encode-batch-size must be >= 1 (got {args.encode_batch_size})")
    device = resolve_device(args.device)
    seed_everything(args.seed)
    loaded = load_policy_checkpoint(args.policy, device=device)
    sidecar = loaded.sidecar
    classifier_path = Path(args.classifier) if args.classifier else _recorded_classifier(loaded.path, sidecar)
    classifier, classifier_sidecar, classifier_path = _load_classifier(classifier_path, device)
    recorded_sha = (sidecar.get("classifier") or {}).get("weights_sha256")
    if recorded_sha and recorded_sha != classifier_sidecar.get("weights_sha256"):
        raise ConfigError(f"classifier {classifier_path} is not the one policy {loaded.path} was trained with "
                          f"(sha256 {str(classifier_sidecar.get('weights_sha256'))[:12]}... vs {recorded_sha[:12]}...)")
    if args.features is not None:
        data = FeatureSet.load(args.features)
        table_split = data.info.get("split")
        if table_split is not None and table_split != args.split:
            raise ConfigError(f"--features {args.features} holds split {table_split!r}, not --split {args.split}")
        _check_features_match(data, classifier_sidecar, f"--features {args.features}")
    else:
        data = FeatureSet.from_store(classifier_path, args.data, args.split, device=device,
                                     batch_size=args.encode_batch_size, progress=not args.no_progress)
    dqn_config = sidecar.get("dqn_config", {})
    all_rotations = bool(dqn_config.get("all_rotations", True))
    reward = ViewReward(**dqn_config["reward"]) if "reward" in dqn_config else ViewReward()
    if args.episodes:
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
                     "sampled": bool(args.episodes), "seed": args.seed},
        "reward": dataclasses.asdict(reward),
        "metrics": evaluation.metrics,
        "paper_table_ii": paper,
        "commit": git_commit(),
        "device": device_description(device),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
    }
    json_path = Path(args.json) if args.json else loaded.path.with_name(f"{loaded.path.stem}.eval-{args.split}.json")
    json_path.parent.mkdir(parents=True, exist_ok=True)
    json_path.write_text(json.dumps(result, indent=2) + "\n")
    print(f"{args.split}: {targets.size} episodes ({data.target_count} targets"
          f"{', every first view' if all_rotations and not args.episodes else ''}); classifier {model_kind}")
    print(format_policy_table(evaluation.metrics, paper))
    print(f"wrote {json_path}")


# ---------------------------------------------------------------------------------------------
# Standalone entry point
# ---------------------------------------------------------------------------------------------


def build_parser() -> argparse.ArgumentParser:
    """A parser with just the policy subcommands (``python -m learn.policy_cli``)."""
    parser = OneLineErrorParser(prog="python -m learn.policy_cli", description="Train and evaluate the V-QF view policy.",
                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    commands = parser.add_subparsers(dest="command", required=True, metavar="{" + ",".join(POLICY_COMMANDS) + "}")
    add_policy_commands(commands)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Parse and run; returns the exit status."""
    return run_policy_command(build_parser().parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
