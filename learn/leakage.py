"""Does the policy see the classifier as it is on new data? ``policy_train_vs_test_gap``.

V-QF learns when to stop from the frozen classifier's predictions on its training episodes. If
the classifier trained on those targets, it is right there more often than on the test split and
the policy learns to stop too early. The check compares the classifier's single-view accuracy
(every view of every target, each classified alone) on the policy's training data with that on
the test split:

    policy_train_vs_test_gap = accuracy(policy train data) - accuracy(test)

and calls the data clean when ``|gap| <= 0.01`` (:data:`GAP_TOLERANCE`). With the policy's part of
the train split held out from the classifier (:mod:`learn.holdout`), the two accuracies estimate
the same quantity and differ only by sampling noise; on the classifier's own training targets
the gap is typically several points.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .features import FeatureSet
from .frozen import as_frozen_classifier

__all__ = ["GAP_TOLERANCE", "leakage_record", "single_view_accuracy", "single_view_correct"]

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


def leakage_record(classifier: Any, policy_train: FeatureSet, test: FeatureSet, *,
                   device: torch.device | str = "cpu") -> dict[str, Any]:
    """The sidecar/summary record of the check (JSON-ready).

    Returns:
        ``policy_train_single_view_accuracy``, ``test_single_view_accuracy``,
        ``policy_train_vs_test_gap`` (their difference), ``tolerance``, ``within_tolerance``, and
        the splits the two tables hold.
    """
    train_accuracy = single_view_accuracy(classifier, policy_train, device=device)
    test_accuracy = single_view_accuracy(classifier, test, device=device)
    gap = train_accuracy - test_accuracy
    return {"policy_train_single_view_accuracy": train_accuracy, "test_single_view_accuracy": test_accuracy,
            "policy_train_vs_test_gap": gap, "tolerance": GAP_TOLERANCE,
            "within_tolerance": bool(abs(gap) <= GAP_TOLERANCE),
            "policy_train_split": policy_train.info.get("split"), "test_split": test.info.get("split")}
