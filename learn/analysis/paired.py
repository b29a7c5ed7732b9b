"""Paired comparisons on the same test episodes, with bootstrap confidence intervals over targets.

Two policies (or two classifiers) are run on the same episodes: every test target from every first
view. Their difference is computed per target (the mean over its episodes of correct_A -
correct_B), so episodes of one target, which are not independent, count as one unit. The 95%
interval is the percentile bootstrap over targets: resample the T per-target differences with
replacement, ``resamples`` times from a seeded generator, and take the 2.5th and 97.5th
percentiles of the resampled means (Efron and Tibshirani, *An Introduction to the Bootstrap*,
1993, ch. 13). Training seeds are pooled by averaging each target's difference over the seeds
before resampling (:func:`pooled_difference`), so the interval covers the test sample's noise for
the seed-averaged system.

:func:`compare` builds the comparison file of one classifier and its V-QF
(``python -m learn compare``): every choice a baseline needs (fixed order, confidence threshold,
pose-aware orders) is made on validation or on the policy's training data, never on test.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.errors import ConfigError

__all__ = [
    "PAIRED_FORMAT",
    "bootstrap_mean_ci",
    "compare",
    "paired_difference",
    "per_target_balanced_accuracy",
    "per_target_means",
    "pooled_difference",
]

PAIRED_FORMAT = "learn.paired/1"
"""Format tag of the comparison file."""

KNOWLEDGE = {"oracle": "label (an upper bound no policy can reach)", "pose-aware": "true aspect (not the class)"}
"""What a policy knows beyond the views; the others know only what the views show."""

ASPECT_BINS = 12
"""Aspect bins (30 deg each) of the pose-aware chooser."""


def per_target_means(values: np.ndarray, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Mean of ``values`` [E] over the episodes of each target: (targets [T] ascending, means [T])."""
    targets = np.asarray(targets, dtype=np.int64)
    unique, inverse = np.unique(targets, return_inverse=True)
    sums = np.bincount(inverse, weights=np.asarray(values, dtype=np.float64), minlength=unique.size)
    return unique, sums / np.bincount(inverse, minlength=unique.size)


def bootstrap_mean_ci(differences: np.ndarray, *, weights: np.ndarray | None = None, resamples: int = 10_000,
                      seed: int = 0, level: float = 0.95) -> dict[str, Any]:
    """Mean of per-target differences [T] and its percentile bootstrap interval.

    Args:
        weights: per-target weights [T] (e.g. episode counts), or None for the plain mean over
            targets; each resample's statistic is then sum(w d) / sum(w) over the resampled targets.

    Returns:
        ``mean``, ``ci95`` ([low, high]), ``target_count``, ``resamples``, ``seed``.
    """
    differences = np.asarray(differences, dtype=np.float64)
    if differences.ndim != 1 or differences.size < 2:
        raise ConfigError(f"the bootstrap needs at least 2 per-target differences (got shape {differences.shape})")
    if resamples < 100:
        raise ConfigError(f"resamples must be >= 100 (got {resamples})")
    w = np.ones_like(differences) if weights is None else np.asarray(weights, dtype=np.float64)
    if w.shape != differences.shape or np.any(w <= 0):
        raise ConfigError("bootstrap weights must be positive, one per target")
    rng = np.random.default_rng(seed)
    means = np.empty(resamples)
    for start in range(0, resamples, 1000):  # blocks keep the index array small
        count = min(1000, resamples - start)
        index = rng.integers(0, differences.size, (count, differences.size))
        means[start:start + count] = (differences[index] * w[index]).sum(1) / w[index].sum(1)
    tail = 100.0 * (1.0 - level) / 2.0
    low, high = np.percentile(means, [tail, 100.0 - tail])
    return {"mean": float((differences * w).sum() / w.sum()), "ci95": [float(low), float(high)],
            "target_count": int(differences.size), "resamples": int(resamples), "seed": int(seed)}


def paired_difference(correct_a: np.ndarray, correct_b: np.ndarray, targets: np.ndarray, *, per_episode: bool = False,
                      **bootstrap: Any) -> dict[str, Any]:
    """A - B accuracy on the same episodes (bool [E] each, targets [E]) with its bootstrap interval.

    Targets are the resampled unit either way. ``per_episode=False``: the mean over targets of each
    target's mean difference; ``per_episode=True``: the mean over episodes (targets weighted by their
    episode count), for sets where targets have unequal numbers of episodes.
    """
    correct_a, correct_b = np.asarray(correct_a, np.float64), np.asarray(correct_b, np.float64)
    if correct_a.shape != correct_b.shape or correct_a.shape != np.shape(targets):
        raise ConfigError("paired outcomes must cover the same episodes")
    _, differences = per_target_means(correct_a - correct_b, targets)
    weights = np.unique(np.asarray(targets, dtype=np.int64), return_counts=True)[1] if per_episode else None
    return bootstrap_mean_ci(differences, weights=weights, **bootstrap)


def pooled_difference(per_seed: list[dict[str, np.ndarray]], **bootstrap: Any) -> dict[str, Any]:
    """Pool per-target differences over training seeds, then bootstrap over targets.

    Args:
        per_seed: one ``{"target_index": [T], "difference": [T]}`` per seed; only targets present
            in every seed are used.
    """
    if not per_seed:
        raise ConfigError("no seeds to pool")
    common = set(np.asarray(per_seed[0]["target_index"]).tolist())
    for item in per_seed[1:]:
        common &= set(np.asarray(item["target_index"]).tolist())
    keep = np.array(sorted(common), dtype=np.int64)
    stacked = []
    for item in per_seed:
        lookup = dict(zip(np.asarray(item["target_index"]).tolist(), np.asarray(item["difference"], np.float64)))
        stacked.append([lookup[t] for t in keep.tolist()])
    result = bootstrap_mean_ci(np.mean(stacked, axis=0), **bootstrap)
    result["per_seed_mean"] = [float(np.mean(row)) for row in stacked]
    return result


def per_target_balanced_accuracy(table: dict[str, Any]) -> np.ndarray:
    """Per target, the mean over view counts of the accuracy over all subsets of that size: [N].

    Reads an exported feature table's ``subset_probs`` [N, 2^K, C] (row m: the subset whose bit k
    is set for slot k) and ``classes``: Table I's balanced accuracy, target by target.
    """
    if "subset_probs" not in table:
        raise ConfigError("the feature table has no subset_probs; export it with `python -m learn export-features` without --no-subset-probs")
    probs, classes = np.asarray(table["subset_probs"], np.float32), np.asarray(table["classes"])
    masks = np.arange(1, probs.shape[1])
    sizes = np.array([bin(int(m)).count("1") for m in masks])
    correct = probs[:, masks].argmax(-1) == classes[:, None]
    by_size = [correct[:, sizes == size].mean(1) for size in np.unique(sizes)]
    return np.mean(by_size, axis=0)


# ---------------------------------------------------------------------------------------------
# One classifier and its V-QF: every policy on the same test episodes
# ---------------------------------------------------------------------------------------------


def _val_choices(vqf_network: Any, classifier: Any, val: Any, device: Any) -> dict[str, Any]:
    """The fixed order and the confidence threshold, both chosen on validation episodes."""
    from learn.classifiers.features import all_episodes
    from learn.rl.policies import VQFPolicy
    from learn.rl.reference_policies import best_fixed_order, threshold_for_views

    targets, rotations = all_episodes(val)
    vqf_views = float(VQFPolicy(vqf_network, val, classifier, device=device).select_views(
        targets, rotations).counts.mean())
    order = best_fixed_order(val, classifier, targets, rotations, device=device)[0]
    threshold, views = threshold_for_views(val, classifier, order, targets, rotations, vqf_views, device=device)
    return {"split": "val", "vqf_average_views": vqf_views, "fixed_order": order.tolist(),
            "confidence_threshold": threshold, "confidence_average_views": views}


def _pose_orders(classifier: Any, fit: Any, fit_aspect: np.ndarray, device: Any) -> np.ndarray:
    from learn.classifiers.features import all_episodes
    from learn.rl.reference_policies import aspect_bins_of_episodes, best_fixed_order

    targets, rotations = all_episodes(fit)
    groups = aspect_bins_of_episodes(fit_aspect, targets, rotations, ASPECT_BINS)
    return best_fixed_order(fit, classifier, targets, rotations, groups=groups, group_count=ASPECT_BINS,
                            device=device)


def _build_policies(vqf: Any, classifier: Any, test: Any, choices: dict[str, Any], pose: tuple | None,
                    device: Any) -> list[Any]:
    from learn.rl.policies import ExhaustivePolicy, MatchedRandomPolicy, OraclePolicy, RandomViewsPolicy
    from learn.rl.reference_policies import ConfidenceStopPolicy, PoseAwarePolicy, UnmaskedRandomPolicy

    order = choices["fixed_order"]
    policies = [vqf, MatchedRandomPolicy(vqf), UnmaskedRandomPolicy(test, vqf), RandomViewsPolicy(test),
                UnmaskedRandomPolicy(test), ExhaustivePolicy(test),
                ConfidenceStopPolicy(test, classifier, order, threshold=choices["confidence_threshold"], device=device),
                ConfidenceStopPolicy(test, classifier, order, count_policy=vqf, device=device),
                OraclePolicy(test, classifier, device=device)]
    if pose is not None:
        policies.append(PoseAwarePolicy(test, pose[0], pose[1], vqf))
    return policies


_COMPARISONS = (("vqf_minus_rand2", "v-qf", "rand2"), ("vqf_minus_rand2_unmasked", "v-qf", "rand2-unmasked"),
                ("vqf_minus_fixed_offset", "v-qf", "confidence-fixed-order"),
                ("vqf_minus_fixed_order_equal_views", "v-qf", "fixed-order"),
                ("pose_aware_minus_vqf", "pose-aware", "v-qf"), ("oracle_minus_vqf", "oracle", "v-qf"))
"""(key, A, B) of the differences A - B reported."""


def compare(policy_path: str | Path, val_features: str | Path, test_features: str | Path, *,
            classifier_path: str | Path | None = None, fit_features: str | Path | None = None,
            no_avg_test_features: str | Path | None = None, seed: int = 0, resamples: int = 10_000,
            device: str = "cpu") -> dict[str, Any]:
    """Every policy on the same test episodes, and the paired differences (module docstring).

    Args:
        policy_path: the V-QF checkpoint.
        val_features: the classifier's val-split table (choices of the baselines).
        test_features: its test-split table (with ``subset_probs`` for the AVG comparison).
        classifier_path: the classifier (default: the one the policy's sidecar records).
        fit_features: the policy's training table (``train-policy``, with ``aspect_deg``): fits the
            pose-aware chooser; without it (or without aspects) that policy is left out.
        no_avg_test_features: the test table of the same-seed classifier without AVG (``gmvatr``):
            adds ``avg_minus_no_avg``, Table I's balanced accuracy per target, A = this classifier.
        seed: seeds the random policies and the bootstrap.
        resamples: bootstrap resamples.
        device: torch device.

    Returns:
        The JSON-ready comparison record (format :data:`PAIRED_FORMAT`).
    """
    from sonarsim.core.provenance import provenance_record

    from learn.classifiers.checkpoint import device_description
    from learn.rl.policy_checkpoint import load_policy_checkpoint
    from learn.classifiers.export_features import load_feature_table
    from learn.classifiers.features import FeatureSet, all_episodes
    from learn.classifiers.frozen import FrozenClassifier
    from learn.rl.policies import VQFPolicy, evaluate_policies

    loaded = load_policy_checkpoint(policy_path, device=device)
    classifier_path = Path(classifier_path) if classifier_path else _recorded_classifier(loaded.path, loaded.sidecar)
    classifier = FrozenClassifier.from_checkpoint(classifier_path, device)
    val, test = FeatureSet.load(val_features), FeatureSet.load(test_features)
    choices = _val_choices(loaded.network, classifier, val, device)
    pose = None
    if fit_features is not None:
        fit_table, test_table = load_feature_table(fit_features), load_feature_table(test_features)
        if "aspect_deg" in fit_table and "aspect_deg" in test_table:
            orders = _pose_orders(classifier, FeatureSet.load(fit_features), fit_table["aspect_deg"], device)
            pose = (test_table["aspect_deg"], orders)
            choices["pose_aware_orders"] = {"fit_split": fit_table.get("split"), "aspect_bins": ASPECT_BINS,
                                            "orders": orders.tolist()}
    vqf = VQFPolicy(loaded.network, test, classifier, device=device)
    policies = _build_policies(vqf, classifier, test, choices, pose, device)
    targets, rotations = all_episodes(test)
    evaluation = evaluate_policies(policies, test, classifier, targets=targets, rotations=rotations, device=device,
                                   seed=seed, class_count=loaded.network.config.class_count)
    target_index = np.asarray(load_feature_table(test_features)["target_index"], dtype=np.int64)
    per_target: dict[str, Any] = {"target_index": target_index.tolist()}
    for name, outcome in evaluation.outcomes.items():
        per_target[name] = per_target_means(outcome.correct, outcome.targets)[1].tolist()
    metrics = {name: {**m, "knows": KNOWLEDGE.get(name, "views only")} for name, m in evaluation.metrics.items()}
    for policy in policies:
        if getattr(policy, "flown_counts", None) is not None:
            metrics[policy.name]["average_flown_views"] = float(policy.flown_counts.mean())
    comparisons = {key: paired_difference(evaluation.outcomes[a].correct, evaluation.outcomes[b].correct, targets,
                                          resamples=resamples, seed=seed)
                   for key, a, b in _COMPARISONS if a in evaluation.outcomes and b in evaluation.outcomes}
    if no_avg_test_features is not None:
        comparisons["avg_minus_no_avg"], per_target["avg_minus_no_avg"] = _avg_comparison(
            test_features, no_avg_test_features, resamples, seed)
    return {"format": PAIRED_FORMAT, "policy": str(loaded.path), "classifier": str(classifier_path),
            "model_kind": (loaded.sidecar.get("classifier") or {}).get("model_kind"),
            "episodes": {"count": int(targets.size), "targets": test.target_count, "all_rotations": True},
            "choices": choices, "metrics": metrics, "comparisons": comparisons, "per_target": per_target,
            **provenance_record(device=device_description(device), argv=sys.argv)}


def _recorded_classifier(policy_path: Path, sidecar: dict[str, Any]) -> Path:
    """The classifier a policy's sidecar names, resolved beside the policy."""
    recorded = (sidecar.get("classifier") or {}).get("path")
    candidate = policy_path.parent / str(recorded)
    if not recorded or not candidate.is_file():
        raise ConfigError(f"policy {policy_path} names no classifier found beside it; pass classifier_path PATH", fields=('classifier_path',))
    return candidate


def _avg_comparison(with_avg: str | Path, without_avg: str | Path, resamples: int,
                    seed: int) -> tuple[dict[str, Any], list[float]]:
    from learn.classifiers.export_features import load_feature_table

    a, b = load_feature_table(with_avg), load_feature_table(without_avg)
    if not np.array_equal(a["target_index"], b["target_index"]):
        raise ConfigError(f"{with_avg} and {without_avg} hold different targets; export the same split of one store")
    differences = per_target_balanced_accuracy(a) - per_target_balanced_accuracy(b)
    result = bootstrap_mean_ci(differences, resamples=resamples, seed=seed)
    result["metric"] = "balanced accuracy over all view subsets (Table I), per target"
    return result, differences.tolist()
