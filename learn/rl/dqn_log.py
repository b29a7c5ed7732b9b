"""What a V-QF run (:func:`learn.rl.dqn.train_dqn`) records: the sums of one log window, the CSV
writer of ``NAME.train-log.csv``, and :func:`save_run`, which writes the finished run's checkpoint,
sidecar, log and curve.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import sys
import time
from pathlib import Path
from typing import Any, NamedTuple

import torch

from sonarsim.core.atomic import atomic_write_text, written_together

__all__ = ["LOG_COLUMNS", "LogWindow", "TrainedPolicy", "save_run", "write_log"]


class TrainedPolicy(NamedTuple):
    """What :func:`learn.rl.dqn.train_dqn` returns."""

    path: Path
    """the checkpoint weights file"""
    network: Any
    """the selected (best validation) network (a :class:`learn.rl.vqf.ViewQNetwork`), eval mode"""
    val_metrics: dict[str, Any]
    """its validation metrics"""
    log_rows: list[dict[str, Any]]
    """the training log (also in NAME.train-log.csv)"""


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
        """Count the episodes that ``step`` (a :class:`learn.rl.rollouts.VectorStep`) finished."""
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
        from learn.classifiers.checkpoint import finite_loss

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


def save_run(run: Any, out_path: Path, stop_reason: str, provenance: dict[str, Any] | None) -> TrainedPolicy:
    """Load a finished run's best weights (a ``learn.rl.dqn._Run``) and write its checkpoint, sidecar, log
    and curve; returns its :class:`TrainedPolicy`."""
    from sonarsim.core.provenance import provenance_record

    from learn.classifiers.checkpoint import device_description
    from learn.rl.policy_checkpoint import save_policy_checkpoint
    from learn.core.plots import plot_learning_curves, png_if_drawable

    cfg, q_network = run.cfg, run.q_network
    q_network.load_state_dict(run.best["state"])
    q_network.eval()
    wall_s = time.perf_counter() - run.started
    sidecar = {
        "policy": "v-qf",
        "dqn_config": _plain(dataclasses.asdict(cfg)),
        "network_config": dataclasses.asdict(q_network.config),
        "data": {"train": _data_info(run.train_features.source), "val": _data_info(run.val_features.source)},
        "seed": cfg.seed,
        **provenance_record(device=device_description(run.device), argv=sys.argv),
        "torch": torch.__version__,
        "environment_steps": run.steps_done,
        "planned_environment_steps": cfg.iterations * cfg.env_count,
        "gradient_steps": run.gradient_steps,
        "replay_ratio": cfg.batch_size * cfg.updates_per_iteration / cfg.env_count,
        "exploration": {"schedule": "linear after learning_starts", "start_epsilon": cfg.start_epsilon,
                        "end_epsilon": cfg.end_epsilon, "learning_starts": cfg.learning_starts,
                        "decay_environment_steps": cfg.decay_steps, "final_epsilon": run.epsilon},
        "stopping": {"reason": stop_reason, "plateau_patience": cfg.plateau_patience,
                     "plateau_min_delta": cfg.plateau_min_delta, "metric": "val mean return (greedy)",
                     "evaluations_counted": run.stopper.evaluations,
                     "evaluations_since_best": run.stopper.since_best},
        "wall_time_s": round(wall_s, 2),
        "selected_step": run.best["step"],
        "val_metrics": run.best["metrics"],
        **(provenance or {}),
    }
    title = (f"V-QF {out_path.stem}: {run.steps_done:,} steps, {run.gradient_steps:,} updates, {wall_s:.0f} s, "
             f"{device_description(run.device)}")
    # weights, sidecar, log and curve appear together (sonarsim.core.atomic.written_together)
    with written_together(out_path, out_path.with_suffix(".train-log.csv"),
                          png_if_drawable(out_path.with_suffix(".train-curve.png"))) as (weights, log, curve):
        save_policy_checkpoint(q_network, weights, provenance=sidecar)
        write_log(run.log_rows, log)
        if curve:
            plot_learning_curves(run.log_rows, curve, title=title)
    return TrainedPolicy(out_path, q_network, run.best["metrics"], run.log_rows)


def _plain(value: Any) -> Any:
    """JSON-ready copy of nested dataclass dicts."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    return value


def _data_info(data: Any) -> dict[str, Any]:
    return {"target_count": data.target_count, "view_count": data.view_count, "feature_dim": data.feature_dim,
            "class_names": list(data.class_names), **data.info}
