"""Stopping on a plateau of a validation metric: one rule for the classifiers and for V-QF.

A run is *converged* when its validation metric has not improved by more than ``min_delta``
for ``patience`` consecutive evaluations. :class:`PlateauStopper` keeps that count; the training
loops (:func:`learn.classifiers.train.train`, :func:`learn.rl.dqn.train_dqn`) ask it after each evaluation and
record why they stopped (:data:`STOP_REASONS`) and at which evaluation the best value was seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from sonarsim.core.errors import ConfigError

__all__ = ["STOP_REASONS", "PlateauStopper"]

STOP_REASONS = ("plateau", "budget", "time_limit")
"""Why a run ended: its validation metric plateaued, it ran its planned epochs or steps, or it
reached its wall-time limit."""


@dataclass
class PlateauStopper:
    """Counts evaluations without improvement of a metric to be maximised.

    Args:
        patience: evaluations without an improvement > ``min_delta`` after which to stop
            (None: never stop on a plateau).
        min_delta: smallest rise that counts as an improvement (same unit as the metric).
        min_evaluations: evaluations before the plateau rule may stop a run (0: from the first).
            A run that starts on a flat validation curve (a classifier still predicting the
            majority class on a small store) is not stopped before it has begun to learn.
    """

    patience: int | None = None
    min_delta: float = 0.0
    min_evaluations: int = 0
    best: float = field(default=-math.inf, init=False)
    """best value seen so far"""
    best_index: int = field(default=-1, init=False)
    """0-based evaluation index of the best value (-1 before the first)"""
    evaluations: int = field(default=0, init=False)
    """evaluations seen"""
    since_best: int = field(default=0, init=False)
    """evaluations since the last improvement"""

    def __post_init__(self) -> None:
        if self.patience is not None and self.patience < 1:
            raise ConfigError(f"patience must be >= 1 evaluations (got {self.patience})")
        if not self.min_delta >= 0:
            raise ConfigError(f"min_delta must be >= 0 (got {self.min_delta})")
        if self.min_evaluations < 0:
            raise ConfigError(f"min_evaluations must be >= 0 (got {self.min_evaluations})")

    def update(self, value: float) -> bool:
        """Record one evaluation; returns True when it is a new best.

        The first value is always a new best; a later one must beat the best by more than
        ``min_delta`` to reset the patience count. Only a real improvement (any rise above the
        best) replaces the best value, so the weights kept are those of the highest value seen.
        """
        index, self.evaluations = self.evaluations, self.evaluations + 1
        significant = value > self.best + self.min_delta or self.best_index < 0
        improved = value > self.best
        if improved:
            self.best, self.best_index = float(value), index
        self.since_best = 0 if significant else self.since_best + 1
        return improved

    def state(self) -> dict[str, float | int | None]:
        """Every field, as plain values (what a resume file keeps)."""
        return dict(vars(self))

    @classmethod
    def from_state(cls, state: dict[str, float | int | None]) -> PlateauStopper:
        """The stopper :meth:`state` described."""
        stopper = cls(state["patience"], state["min_delta"], state["min_evaluations"])
        stopper.best, stopper.best_index = float(state["best"]), int(state["best_index"])
        stopper.evaluations, stopper.since_best = int(state["evaluations"]), int(state["since_best"])
        return stopper

    @property
    def plateaued(self) -> bool:
        """True once ``patience`` evaluations in a row brought no significant improvement, and at
        least ``min_evaluations`` evaluations were made."""
        return (self.patience is not None and self.since_best >= self.patience
                and self.evaluations >= self.min_evaluations)
