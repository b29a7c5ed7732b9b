"""The V-QF training log (:func:`learn.dqn.train_dqn`): the sums of one log window and the CSV
writer of ``NAME.train-log.csv``.
"""

from __future__ import annotations

import csv
import io
import time
from pathlib import Path
from typing import Any

import torch

from sonarsim.atomic import atomic_write_text

__all__ = ["LOG_COLUMNS", "LogWindow", "write_log"]


class LogWindow:
    """Sums over the episodes finished and the updates made since the last log row; they stay on the
    device so that the loop does not wait on the GPU between log rows."""

    _SUMS = ("episodes", "return", "correct", "views", "loss", "q")

    def __init__(self, device: torch.device, started: float) -> None:
        zero = torch.zeros((), device=device)
        self.sums = {key: zero.clone() for key in self._SUMS}
        self.updates = 0
        self.started = started
        self.step = 0

    def add_step(self, step: Any) -> None:
        """Count the episodes that ``step`` (a :class:`learn.rollouts.VectorStep`) finished."""
        done = step.done.float()
        self.sums["episodes"] += done.sum()
        self.sums["return"] += (step.episode_return * done).sum()
        self.sums["correct"] += (step.correct.float() * done).sum()
        self.sums["views"] += (step.next_count.float() * done).sum()

    def add_update(self, loss: torch.Tensor, q_mean: torch.Tensor) -> None:
        self.sums["loss"] += loss.detach()
        self.sums["q"] += q_mean
        self.updates += 1

    def row(self, steps_done: int, epsilon: float, run_started: float) -> dict[str, Any]:
        """The training-log row of this window; then the window starts again.

        Raises:
            CheckpointError: the summed loss is not finite (training diverged; nothing is saved).
        """
        from .checkpoint import finite_loss

        now = time.perf_counter()
        sums = self.sums
        episodes = max(sums["episodes"].item(), 1.0)
        updates = max(self.updates, 1)
        row = {"step": steps_done, "split": "train", "episodes": int(sums["episodes"].item()),
               "return": sums["return"].item() / episodes, "accuracy": sums["correct"].item() / episodes,
               "views": sums["views"].item() / episodes, "epsilon": epsilon,
               "loss": finite_loss(sums["loss"].item(), f"step {steps_done}") / updates if self.updates else float("nan"),
               "q_mean": sums["q"].item() / updates if self.updates else float("nan"),
               "steps_per_s": (steps_done - self.step) / max(now - self.started, 1e-9),
               "wall_s": now - run_started}
        for value in sums.values():
            value.zero_()
        self.updates, self.started, self.step = 0, now, steps_done
        return row


LOG_COLUMNS = ("step", "split", "episodes", "return", "accuracy", "macro_recall", "views", "epsilon", "loss",
               "q_mean", "gradient_steps", "steps_per_s", "wall_s")
"""Columns of ``NAME.train-log.csv``: one row per log window (split train) and per validation."""


def write_log(rows: list[dict[str, Any]], path: Path) -> None:
    """The training log as CSV (columns :data:`LOG_COLUMNS`), written atomically."""
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=LOG_COLUMNS, extrasaction="ignore")
    writer.writeheader()
    writer.writerows(rows)
    atomic_write_text(path, text.getvalue())
