"""Up-front size checks of training jobs: refuse, with the estimate, a run that cannot end within a
week (``sonarsim.limits.MAX_DAYS``) even at an optimistic rate.

The rates are above any measured here: the shipped classifiers trained at about 960 views per
second each while 15 runs shared one H100 (``assets/README.md``), and V-QF ran 3.5 M environment
steps in 280 s on one H200 (12,500 steps/s).
"""

from __future__ import annotations

from sonarsim.limits import MAX_DAYS, JobEstimate

from .errors import ConfigError

__all__ = ["check_policy_steps", "check_training_size"]

TRAIN_VIEWS_PER_S = 20_000.0
"""Optimistic classifier training rate: views through encoder forward and backward per second."""
POLICY_STEPS_PER_S = 100_000.0
"""Optimistic V-QF rate: environment steps (with their gradient updates) per second."""
TRAIN_SPLIT_FRACTION = 0.7
"""Share of a store's targets in its training split (sonarsim's 70/10/20 split)."""


def _refuse_if_too_long(duration_s: float, what: str, fix: str) -> float:
    if duration_s > MAX_DAYS * 86400:
        estimate = JobEstimate(memory_bytes=0.0, disk_bytes=0.0, duration_s=duration_s).describe().split(", ")[-1]
        raise ConfigError(f"{what} needs at least {estimate} at an optimistic rate, over the {MAX_DAYS:g}-day limit: {fix}")
    return duration_s


def check_training_size(*, epochs: int, target_count: int, view_count: int) -> float:
    """Refuse ``--epochs`` over a store that no machine trains through within a week.

    Args:
        epochs: passes over the training split.
        target_count: targets in the store (or ``--max-targets``), of which 70% train.
        view_count: views per target.

    Returns:
        The optimistic training time [s].
    """
    views = float(epochs) * target_count * TRAIN_SPLIT_FRACTION * view_count
    return _refuse_if_too_long(views / TRAIN_VIEWS_PER_S, f"--epochs {epochs} over {target_count} targets x {view_count} views",
                               "use fewer epochs (or --time-limit)")


def check_policy_steps(steps: int, what: str | None = None) -> float:
    """Refuse a V-QF run of ``steps`` environment steps that no machine runs within a week; returns
    the optimistic time [s]. ``what`` names the flag that planned them (default ``--steps STEPS``)."""
    return _refuse_if_too_long(float(steps) / POLICY_STEPS_PER_S, what or f"--steps {steps}",
                               "use fewer steps (the paper used about 3.5 M) or --time-limit")
