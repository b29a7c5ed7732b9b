"""Does the policy see the classifier as it is on new data? ``policy_train_vs_test_gap``.

V-QF learns when to stop from the frozen classifier's predictions on its training episodes. If
the classifier trained on those targets, it is right there more often than on the test split and
the policy learns to stop too early. The check compares the classifier's single-view accuracy
(every view of every target, each classified alone) on the policy's training data with that on
the test split:

    policy_train_vs_test_gap = accuracy(policy train data) - accuracy(test)

and calls the data clean when ``|gap| <= 0.01`` (:data:`GAP_TOLERANCE`). With the policy's part of
the train split held out from the classifier (:mod:`learn.dataset.holdout`), the two accuracies estimate
the same quantity and differ only by sampling noise; on the classifier's own training targets
the gap is typically several points.

How large that sampling noise is, the record says too: targets are drawn independently, so the
gap's standard error is sqrt(s_a^2 / n_a + s_b^2 / n_b), with s^2 the variance over targets of
each target's single-view accuracy (the mean over its K views, which are not independent of one
another) and n the target counts. A 400-target test split at an accuracy near 0.7 has an error of
the order of 0.02 on its own, so a gap inside two standard errors but outside 0.01 says that the
split is too small for the 0.01 criterion, not that the policy's data leaked.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from learn.classifiers.features import FeatureSet
from learn.classifiers.frozen import as_frozen_classifier

__all__ = ["GAP_TOLERANCE", "gap_standard_error", "leakage_record", "single_view_accuracy", "single_view_correct"]

GAP_TOLERANCE = 0.01
"""Largest |policy_train_vs_test_gap| accepted (the issue's criterion)."""


@torch.no_grad()
def single_view_correct(classifier: Any, data: FeatureSet, *, device: torch.device | str = "cpu",
                        chunk: int = 65536) -> np.ndarray:
    """Whether the classifier gets each view right on its own: bool [N, K]."""
    frozen = as_frozen_classifier(classifier, device)
    features = torch.as_tensor(data.features.reshape(-1, data.feature_dim), device=frozen.device)
    labels = torch.as_tensor(np.repeat(data.classes, data.view_count), device=frozen.device)
    parts = []
    for start in range(0, features.shape[0], chunk):
        rows = features[start:start + chunk]
        count = rows.shape[0]
        # One node per graph, at angle 0 from itself (the first contact).
        probs = frozen(rows, torch.zeros(count, device=frozen.device),
                       torch.arange(count, device=frozen.device), count)
        parts.append((probs.argmax(1) == labels[start:start + count]).cpu())
    return torch.cat(parts).numpy().reshape(data.target_count, data.view_count)


def single_view_accuracy(classifier: Any, data: FeatureSet, *, device: torch.device | str = "cpu") -> float:
    """Mean single-view accuracy over every view of every target."""
    return float(single_view_correct(classifier, data, device=device).mean())


def gap_standard_error(correct_a: np.ndarray, correct_b: np.ndarray) -> float:
    """Standard error of ``correct_a.mean() - correct_b.mean()`` over independent targets.

    Args:
        correct_a, correct_b: bool [N, K] tables of :func:`single_view_correct` (the K views of
            one target are correlated, so each target's mean is the independent unit).
    """
    variance = 0.0
    for correct in (correct_a, correct_b):
        per_target = np.asarray(correct, dtype=np.float64).mean(axis=1)
        if per_target.size > 1:
            variance += per_target.var(ddof=1) / per_target.size
    return float(np.sqrt(variance))


def leakage_record(classifier: Any, policy_train: FeatureSet, test: FeatureSet, *,
                   device: torch.device | str = "cpu") -> dict[str, Any]:
    """The sidecar/summary record of the check (JSON-ready).

    Returns:
        ``policy_train_single_view_accuracy``, ``test_single_view_accuracy``,
        ``policy_train_vs_test_gap`` (their difference), ``tolerance``, ``within_tolerance``,
        ``gap_standard_error`` (:func:`gap_standard_error`) and ``gap_in_standard_errors`` (None
        where the error is 0), and the splits the two tables hold.
    """
    train_correct = single_view_correct(classifier, policy_train, device=device)
    test_correct = single_view_correct(classifier, test, device=device)
    train_accuracy, test_accuracy = float(train_correct.mean()), float(test_correct.mean())
    gap = train_accuracy - test_accuracy
    standard_error = gap_standard_error(train_correct, test_correct)
    return {"policy_train_single_view_accuracy": train_accuracy, "test_single_view_accuracy": test_accuracy,
            "policy_train_vs_test_gap": gap, "tolerance": GAP_TOLERANCE,
            "within_tolerance": bool(abs(gap) <= GAP_TOLERANCE),
            "gap_standard_error": standard_error,
            "gap_in_standard_errors": gap / standard_error if standard_error > 0 else None,
            "policy_train_split": policy_train.info.get("split"), "test_split": test.info.get("split")}
