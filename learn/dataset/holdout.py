"""The policy's part of the train split: targets the classifier never trains on.

V-QF learns from the frozen classifier's outputs. On targets the classifier was trained on, it is
more confident and more often right than on new targets, so a policy trained there learns to stop
too early. The train split is therefore cut once, by class, into two named parts:

- ``train-fit``: what the classifier trains on (``python -m learn train --train-split train-fit``);
- ``train-policy``: a seeded, class-stratified :data:`POLICY_HOLDOUT_FRACTION` of every class,
  from which V-QF draws its training episodes (``export-features --split train-policy``).

Val and test are untouched; both models select on val. The cut depends on the store's classes
and split codes alone, so every run on the same store gets the same parts.
:func:`learn.rl.leakage.policy_train_vs_test_gap` checks the result: the classifier's single-view
accuracy on ``train-policy`` should be within 0.01 of its test accuracy.
"""

from __future__ import annotations

import numpy as np

from sonarsim.core.errors import ConfigError

__all__ = ["HOLDOUT_SEED", "HOLDOUT_SPLITS", "POLICY_HOLDOUT_FRACTION", "policy_holdout_mask"]

POLICY_HOLDOUT_FRACTION = 0.25
"""Share of each class's train targets kept for the policy (1,400 of 5,600 at the default size)."""

HOLDOUT_SEED = 20
"""Seed of the cut (fixed: the parts are a property of the store, not of a run)."""

HOLDOUT_SPLITS = ("train-fit", "train-policy")
"""The two parts of the train split, by name."""


def policy_holdout_mask(classes: np.ndarray, *, fraction: float = POLICY_HOLDOUT_FRACTION,
                        seed: int = HOLDOUT_SEED) -> np.ndarray:
    """Which train targets belong to the policy's part, stratified by class.

    Args:
        classes: int [n], the classes of the train split's targets, in store order.
        fraction: share of each class to hold out, in (0, 1).
        seed: seed of the per-class permutation.

    Returns:
        bool [n]; per class c with n_c targets, round(fraction * n_c) of them are True (at least
        one and at most n_c - 1 when n_c >= 2).
    """
    if not 0.0 < fraction < 1.0:
        raise ConfigError(f"policy holdout fraction must be in (0, 1) (got {fraction})")
    classes = np.asarray(classes, dtype=np.int64)
    mask = np.zeros(classes.shape, dtype=bool)
    rng = np.random.default_rng(seed)
    for label in np.unique(classes):
        members = np.flatnonzero(classes == label)
        take = int(round(fraction * members.size))
        if members.size >= 2:
            take = min(max(take, 1), members.size - 1)
        mask[rng.permutation(members)[:take]] = True
    return mask
