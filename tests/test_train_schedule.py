"""The cosine schedule fitted to a time limit: after epoch 2 the epoch budget becomes the epochs run
plus what the rest of the limit holds at the last epoch's rate, the learning rate then reaches 0 at that budget's end, the fitted
budget survives a resume, and a run without a time limit keeps its schedule."""

from __future__ import annotations

import math
import time

import pytest
import torch

from learn.classifiers.train import CosineDecay, RunProgress, prepare_run
from learn.core.config import AugmentConfig, ModelConfig, TrainConfig
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_models import TINY_ENCODER


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory):
    return make_toy_store(tmp_path_factory.mktemp("schedule") / "toy.zarr", target_count=20)


def _progress(store, out, **overrides) -> RunProgress:
    values = dict(data_path=str(store), out_path=str(out), model=ModelConfig(kind="sv", encoder=TINY_ENCODER),
                  augment=AugmentConfig(), epochs=20, batch_size=8, seed=0, device="cpu", progress=False)
    values.update(overrides)
    return RunProgress(prepare_run(TrainConfig(**values)))


def test_cosine_decay_is_one_then_half_then_zero():
    decay = CosineDecay(100)
    assert decay(0) == 1.0
    assert decay(50) == pytest.approx(0.5)
    assert decay(100) == pytest.approx(0.0, abs=1e-12)
    assert decay(250) == pytest.approx(0.0, abs=1e-12)  # held at 0 past the end


def test_budget_is_fitted_to_the_time_limit_after_epoch_two(toy_store, tmp_path):
    progress = _progress(toy_store, tmp_path / "sv.pt", time_limit_s=250.0)
    run = progress.run
    progress.epoch, progress.started, progress.rows = 1, time.time() - 80.0, [{"seconds": 80.0}]
    progress._fit_budget()  # after epoch 1: not yet
    assert progress.epoch_budget == 20
    # epoch 1 took 80 s with its warm-up, epoch 2 20 s: the 150 s left hold 7 more epochs at 20 s
    # (the mean of 50 s an epoch would have held 5 in all)
    progress.epoch, progress.started = 2, time.time() - 100.0
    progress.rows = [{"seconds": 80.0}, {"seconds": 20.0}]
    progress._fit_budget()
    assert progress.epoch_budget == 9
    schedule = run.scheduler.lr_lambdas[0]
    assert schedule.total_steps == 9 * run.steps_per_epoch
    assert schedule(9 * run.steps_per_epoch) == pytest.approx(0.0, abs=1e-12)
    # the scheduler's state (what a resume file keeps) carries the fitted length
    state = run.scheduler.state_dict()
    fresh = torch.optim.lr_scheduler.LambdaLR(run.optimizer, CosineDecay(20 * run.steps_per_epoch))
    fresh.load_state_dict(state)
    assert fresh.lr_lambdas[0].total_steps == 9 * run.steps_per_epoch


def test_budget_is_never_cut_below_the_next_epoch(toy_store, tmp_path):
    progress = _progress(toy_store, tmp_path / "sv.pt", time_limit_s=10.0)
    progress.epoch, progress.started = 2, time.time() - 100.0  # already past the limit
    progress.rows = [{"seconds": 60.0}, {"seconds": 40.0}]
    progress._fit_budget()
    assert progress.epoch_budget == 3


@pytest.mark.parametrize("overrides", [{}, {"time_limit_s": 250.0, "fit_schedule_to_time_limit": False},
                                       {"time_limit_s": 250.0, "cosine_schedule": False}])
def test_budget_stays_without_a_fitted_cosine(toy_store, tmp_path, overrides):
    progress = _progress(toy_store, tmp_path / "sv.pt", **overrides)
    progress.epoch, progress.started, progress.rows = 2, time.time() - 100.0, [{"seconds": 50.0}] * 2
    progress._fit_budget()
    assert progress.epoch_budget == 20
    schedule = progress.run.scheduler.lr_lambdas[0]
    assert not isinstance(schedule, CosineDecay) or schedule.total_steps == 20 * progress.run.steps_per_epoch


def test_a_fitted_run_ends_at_its_budget_and_says_why(toy_store, tmp_path):
    progress = _progress(toy_store, tmp_path / "sv.pt", time_limit_s=1e6, epochs=4)
    progress.epoch_budget = 2  # as if fitted
    assert not progress.end_epoch(1.0)
    assert progress.end_epoch(1.0)
    assert progress.stop_reason == "time_limit" and progress.epoch == 2
    assert math.isfinite(progress.rows[-1]["val_accuracy"])
