"""Several classifier runs trained in one process (``python -m learn train-group``).

Every (model, seed) of a group is a run of :func:`learn.classifiers.train.train` with its own
:class:`learn.core.config.TrainConfig`: its own model, optimiser, schedule, data-order generator, early
stopping, log, resume file and outputs. What the runs share is read once: the store's train and val
splits, held in device memory (:class:`learn.dataset.resident.ResidentSplit`).

The runs take their steps in turn on one device stream (round robin): run 1's step, run 2's step,
..., each step :func:`learn.classifiers.train.train_step`, the one step of a single run. A step never waits for
the device, so the host queues the next run's kernels while the device works, and the device sees
one process instead of one context per run. Stacking same-architecture runs with ``torch.func``
would fuse their kernels further but would not cover the five model kinds' different heads, nor
BatchNorm's running statistics, without changing what a run computes; CUDA streams would need one
host thread per run to fill them. Round robin keeps every run's arithmetic exactly that of a
separate ``learn train`` run.

**Per-run randomness.** Global random state (torch's CPU and device generators, ``random`` and
numpy), which weight initialisation, augmentation and dropout draw from, is swapped in and out per
run around each of its steps, so each run draws exactly the numbers it would draw alone: a run's
weights do not depend on which runs share its group.

**Resumption.** A run whose sidecar exists is finished and skipped; an unfinished one continues
from its resume file (``cfg.resume``) as ``learn train --resume`` does. Runs of one group may then
stand at different epochs; each ends on its own plateau, time limit or epoch budget and writes its
outputs as it ends.
"""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import torch

from learn.core.config import TrainConfig
from sonarsim.core.errors import ConfigError
from learn.classifiers.train import RunProgress, RunSetup, epoch_stacks, load_splits, prepare_run, train_step

__all__ = ["SHARED_FIELDS", "run_is_finished", "train_group"]

SHARED_FIELDS = ("data_path", "device", "preload", "max_targets", "train_targets", "train_subset_seed",
                 "train_split")
"""TrainConfig fields every run of a group must share: they fix which targets and images it reads
and where (the model's volume bin edges too)."""


def run_is_finished(cfg: TrainConfig) -> bool:
    """True when the run's sidecar (NAME.json beside NAME.pt) exists: its outputs are complete
    (they are written together, :func:`sonarsim.core.atomic.written_together`)."""
    return Path(cfg.out_path).with_suffix(".json").exists()


class _RandomState:
    """A run's own copy of the global random generators (torch CPU and device, random, numpy)."""

    def __init__(self, device: torch.device) -> None:
        self.device = device
        self.capture()

    def capture(self) -> None:
        """Take the current global state as this run's."""
        self.torch = torch.get_rng_state()
        self.cuda = torch.cuda.get_rng_state(self.device) if self.device.type == "cuda" else None
        self.python = random.getstate()
        self.numpy = np.random.get_state()

    def restore(self) -> None:
        """Make this run's state the global one."""
        torch.set_rng_state(self.torch)
        if self.cuda is not None:
            torch.cuda.set_rng_state(self.cuda, self.device)
        random.setstate(self.python)
        np.random.set_state(self.numpy)


class _GroupRun:
    """One run of the group: its setup, epoch progress, random state and current epoch's batches."""

    def __init__(self, cfg: TrainConfig, splits) -> None:
        self.setup: RunSetup = prepare_run(cfg, splits)
        self.progress = RunProgress(self.setup)  # restores an interrupted run (and its random state)
        self.random = _RandomState(self.setup.device)
        self.batches = None
        self.loss_sum = None

    def advance(self) -> bool:
        """This run's next step (or its epoch's end); True once the run has finished."""
        self.random.restore()
        try:
            if self.batches is None:
                self.setup.model.train()
                self.batches = epoch_stacks(self.setup)
                self.loss_sum = torch.zeros((), dtype=torch.float64, device=self.setup.device)
            stack = next(self.batches, None)
            if stack is not None:
                self.loss_sum += train_step(self.setup, stack)
                return False
            from learn.classifiers.checkpoint import finite_loss

            epoch = self.progress.epoch + 1
            train_loss = finite_loss(float(self.loss_sum), f"epoch {epoch} of {self.name}") / len(self.setup.train_set)
            self.batches = None
            if not self.progress.end_epoch(train_loss):
                return False
            self.progress.finish()
            return True
        finally:
            self.random.capture()

    @property
    def name(self) -> str:
        return f"{self.setup.cfg.model.kind.value} seed {self.setup.cfg.seed}"


def _check_group(configs: list[TrainConfig]) -> None:
    if not configs:
        raise ConfigError("a training group needs at least one run (models x seeds)")
    first = configs[0]
    for cfg in configs[1:]:
        for name in SHARED_FIELDS:
            if getattr(cfg, name) != getattr(first, name):
                raise ConfigError(f"every run of a group must share {name} (got {getattr(first, name)!r} and "
                                  f"{getattr(cfg, name)!r})")
        if cfg.model.volume_bin_edges_m3 != first.model.volume_bin_edges_m3:
            raise ConfigError("every run of a group must share model volume_bin_edges_m3")
    outs = [str(Path(cfg.out_path).resolve()) for cfg in configs]
    if len(set(outs)) != len(outs):
        raise ConfigError("two runs of the group write the same out_path; give each (model, seed) its own")


def train_group(configs: list[TrainConfig]) -> list[Path]:
    """Train every run of ``configs`` in this process, their steps in turn (module docstring).

    Args:
        configs: one per run; they share :data:`SHARED_FIELDS` and differ in ``out_path``. A run
            whose sidecar exists is skipped.

    Returns:
        The checkpoint weights path of every run, in the order of ``configs``.
    """
    from tqdm import tqdm

    _check_group(configs)
    pending = [cfg for cfg in configs if not run_is_finished(cfg)]
    for cfg in configs:
        if cfg not in pending:
            tqdm.write(f"{cfg.out_path} is finished (its sidecar exists): skipped")
    if pending:
        splits = load_splits(pending[0])
        active = [_GroupRun(cfg, splits) for cfg in pending]
        finished = [run for run in active if run.progress.done]  # resumed after their last epoch
        for run in finished:
            run.random.restore()
            run.progress.finish()
        active = [run for run in active if run not in finished]
        while active:
            active = [run for run in active if not run.advance()]
    return [Path(cfg.out_path) for cfg in configs]
