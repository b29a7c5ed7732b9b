"""Tests of training to convergence and of the policy's data: the plateau rule, the exploration
schedule, n-step returns, Double DQN's target, the policy holdout and the leakage check."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch

from learn.dataset.store import ViewStackDataset, open_store, split_indices
from learn.rl.dqn import DQNConfig, bootstrap_values, epsilon_at, train_dqn
from sonarsim.core.errors import ConfigError
from learn.dataset.holdout import policy_holdout_mask
from learn.rl.leakage import GAP_TOLERANCE, gap_standard_error, leakage_record, single_view_accuracy
from learn.classifiers.features import FeatureSet
from learn.rl.nstep import NStepAccumulator, nstep_targets
from learn.rl.rollouts import VectorStep
from learn.core.stopping import PlateauStopper
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_dqn import SHORT_RUN
from test_learn_env import K, SumStub, informative_table, ring_angles


def test_plateau_stopper_counts_only_significant_rises():
    """Patience 2, min_delta 0.1: rises of 0.05 do not reset the count, a rise of 0.2 does; the best
    value is the highest seen even when the rise was too small to count."""
    stopper = PlateauStopper(patience=2, min_delta=0.1)
    assert stopper.update(1.0) and not stopper.plateaued
    assert stopper.update(1.05) and stopper.since_best == 1  # new best, but not significant
    assert stopper.update(1.3) and stopper.since_best == 0   # 1.3 > 1.05 + 0.1
    assert not stopper.update(1.2) and not stopper.plateaued
    assert not stopper.update(1.35 - 0.06) and stopper.plateaued
    assert stopper.best == pytest.approx(1.3) and stopper.best_index == 2
    assert not PlateauStopper(patience=None).plateaued
    with pytest.raises(ConfigError):
        PlateauStopper(patience=0)
    with pytest.raises(ConfigError):
        PlateauStopper(patience=2, min_evaluations=-1)


def test_plateau_stopper_waits_for_min_evaluations():
    """A flat start (the majority-class accuracy, epoch after epoch) plateaus after `patience`
    evaluations without min_evaluations, and only at evaluation `min_evaluations` with it; a rise
    after that resets the count as usual."""
    eager, patient = PlateauStopper(patience=2), PlateauStopper(patience=2, min_evaluations=5)
    flags = []
    for value in (0.495, 0.495, 0.495, 0.495, 0.495):
        eager.update(value)
        patient.update(value)
        flags.append((eager.plateaued, patient.plateaued))
    assert flags == [(False, False), (False, False), (True, False), (True, False), (True, True)]
    assert patient.update(0.6) and not patient.plateaued and patient.best_index == 5


def test_epsilon_decays_over_fixed_steps_not_the_planned_total():
    """The schedule is the same for a 1 M and a 10 M step plan: 1 during learning_starts, then
    linear to end_epsilon over exploration_steps; the old fraction rule is kept when asked for."""
    short = DQNConfig(total_steps=1_000_000, learning_starts=1000, exploration_steps=10_000)
    long = dataclasses.replace(short, total_steps=10_000_000)
    for steps in (0, 999, 1000, 6000, 11_000, 500_000):
        assert epsilon_at(short, steps) == epsilon_at(long, steps)
    assert epsilon_at(short, 999) == 1.0
    assert epsilon_at(short, 6000) == pytest.approx(1.0 + (0.05 - 1.0) * 0.5)
    assert epsilon_at(short, 11_000) == pytest.approx(0.05)
    old = dataclasses.replace(short, exploration_steps=None, exploration_fraction=0.5, env_count=1000)
    assert old.decay_steps == pytest.approx(500_000)


def test_gradient_step_budget_plans_enough_iterations():
    """With gradient_steps set, the plan covers learning_starts plus the gradient steps."""
    cfg = DQNConfig(gradient_steps=100_000, env_count=256, updates_per_iteration=8, learning_starts=50_000)
    learning_iterations = cfg.iterations - int(np.ceil(50_000 / 256)) - 1
    assert learning_iterations * cfg.updates_per_iteration >= 100_000
    default = DQNConfig()
    assert (default.total_steps - default.learning_starts) / default.env_count * default.updates_per_iteration >= 1e5


def test_nstep_reference_on_a_known_trajectory():
    """Two episodes (3 and 2 steps), gamma 0.5, n = 2: sums of up to two rewards that stop at the
    episode's end, done where the episode ended within them."""
    rewards = np.array([1.0, 2.0, 4.0, 8.0, 16.0])
    dones = np.array([False, False, True, False, True])
    returns, steps, done = nstep_targets(rewards, dones, 0.5, 2)
    np.testing.assert_allclose(returns, [1 + 0.5 * 2, 2 + 0.5 * 4, 4, 8 + 0.5 * 16, 16])
    np.testing.assert_array_equal(steps, [2, 2, 1, 2, 1])
    np.testing.assert_array_equal(done, [False, True, True, True, True])
    one_step = nstep_targets(rewards, dones, 0.5, 1)
    np.testing.assert_allclose(one_step[0], rewards)


def _fake_step(reward: torch.Tensor, done: torch.Tensor, marker: torch.Tensor) -> VectorStep:
    count = reward.shape[0]
    next_slots = marker[:, None].repeat(1, K)
    zeros = torch.zeros(count)
    return VectorStep(reward, done, next_slots, torch.ones(count, dtype=torch.long), torch.zeros(count, 2),
                      done, torch.zeros(count, dtype=torch.long), zeros)


@pytest.mark.parametrize("n", [1, 2, 3, 6])
def test_nstep_accumulator_matches_the_reference(n):
    """Three environments with different episode lengths: every emitted transition's sum, step
    count, done flag and next state match the reference computed per environment."""
    rng = np.random.default_rng(n)
    time_steps, env_count, gamma = 24, 3, 0.9
    rewards = rng.normal(size=(time_steps, env_count))
    dones = rng.random((time_steps, env_count)) < 0.35
    dones[-1] = True
    accumulator = NStepAccumulator(n, gamma)
    emitted = {}
    for t in range(time_steps):
        tag = torch.full((env_count,), t)  # the transition's start time, carried in 'target'
        step = _fake_step(torch.as_tensor(rewards[t], dtype=torch.float32), torch.as_tensor(dones[t]),
                          torch.full((env_count,), t))
        batch = accumulator.push(tag, torch.arange(env_count), torch.zeros(env_count, K, dtype=torch.long),
                                 torch.zeros(env_count, 2), torch.zeros(env_count, dtype=torch.long), step)
        for i in range(batch.target.shape[0]):
            env = int(batch.rotation[i])
            emitted[(int(batch.target[i]), env)] = (float(batch.reward[i]), int(batch.steps[i]), bool(batch.done[i]),
                                                    int(batch.next_slots[i, 0]))
    assert len(emitted) == time_steps * env_count  # every transition exactly once
    for env in range(env_count):
        returns, steps, done = nstep_targets(rewards[:, env], dones[:, env], gamma, n)
        for t in range(time_steps):
            got = emitted[(t, env)]
            assert got[0] == pytest.approx(returns[t], rel=1e-5, abs=1e-5)
            assert got[1:3] == (steps[t], done[t])
            assert got[3] == t + steps[t] - 1  # the next state is the one m steps later


def test_double_dqn_target_selection():
    """DQN bootstraps from the target network's max; Double DQN values the online network's
    argmax with the target network, so an action the online network prefers but the target
    network rates low gives the lower value."""
    target_q = torch.tensor([[1.0, 5.0, 2.0], [0.0, float("-inf"), 3.0]])
    online_q = torch.tensor([[9.0, 0.0, 1.0], [4.0, float("-inf"), 1.0]])
    assert bootstrap_values(target_q, None).tolist() == [5.0, 3.0]
    assert bootstrap_values(target_q, online_q).tolist() == [1.0, 0.0]


def test_vqf_stops_on_a_validation_plateau_and_records_why(tmp_path):
    """With a tiny plateau patience a run whose budget is far away stops early, records
    'plateau' and the exploration schedule, and took gradient steps after learning started."""
    cfg = dataclasses.replace(SHORT_RUN, total_steps=200_000, exploration_steps=1000, eval_every_steps=640,
                              log_every_steps=640, plateau_patience=2, plateau_min_delta=100.0, n_step=2,
                              double_dqn=True)
    train_dqn(cfg, informative_table(16, seed=0), informative_table(8, seed=1), SumStub(), out_path=tmp_path / "p.pt")
    sidecar = json.loads((tmp_path / "p.json").read_text())
    assert sidecar["stopping"]["reason"] == "plateau"
    assert sidecar["environment_steps"] < 200_000 // 10
    assert sidecar["exploration"]["decay_environment_steps"] == 1000
    assert sidecar["gradient_steps"] > 0 and sidecar["dqn_config"]["n_step"] == 2


def test_policy_holdout_is_stratified_disjoint_and_fixed(tmp_path):
    """train-fit and train-policy partition the train split; each class gives a quarter (rounded)
    to the policy; the cut is the same on every call."""
    classes = np.repeat(np.arange(5), [40, 40, 20, 8, 4])
    mask = policy_holdout_mask(classes)
    for label, count in zip(range(5), (40, 40, 20, 8, 4)):
        assert mask[classes == label].sum() == round(0.25 * count)
    np.testing.assert_array_equal(mask, policy_holdout_mask(classes))
    store = make_toy_store(tmp_path / "toy.zarr", target_count=60)
    group = open_store(store)
    train, fit, policy = (split_indices(group, s) for s in ("train", "train-fit", "train-policy"))
    assert set(fit).isdisjoint(policy) and sorted([*fit, *policy]) == list(train) and policy.size > 0
    assert len(ViewStackDataset(store, "train-policy")) == policy.size


class _ViewOracle:
    """A classifier that is right on feature 0 > 0 (class 1) else class 0; single views only matter."""

    def classify_features(self, features, angles_rad, batch, graph_count):
        total = torch.zeros(graph_count).index_add_(0, batch, features[:, 0])
        return torch.stack([-total, total], dim=1)


def test_leakage_gap_is_the_single_view_accuracy_difference():
    """Tables where 9/12 and 6/12 views are classified right give a gap of +0.25, outside 0.01;
    the same table on both sides gives 0."""
    classes = np.array([1, 0])

    def table(right_per_target):
        features = np.zeros((2, K, 3), np.float32)
        for n, right in enumerate(right_per_target):
            sign = 1.0 if classes[n] == 1 else -1.0
            features[n, :, 0] = [sign if k < right else -sign for k in range(K)]
        return FeatureSet(features, ring_angles(2), classes, ("a", "b"))

    policy_train, test = table([5, 4]), table([3, 3])
    assert single_view_accuracy(_ViewOracle(), policy_train) == pytest.approx(9 / 12)
    record = leakage_record(_ViewOracle(), policy_train, test)
    assert record["policy_train_vs_test_gap"] == pytest.approx(0.25) and not record["within_tolerance"]
    same = leakage_record(_ViewOracle(), test, test)
    assert same["policy_train_vs_test_gap"] == 0.0 and same["within_tolerance"] and GAP_TOLERANCE == 0.01
    # per-target accuracies 5/6, 4/6 and 3/6, 3/6: variances 1/72 and 0 over 2 targets each
    assert record["gap_standard_error"] == pytest.approx(np.sqrt((1 / 72) / 2))
    assert record["gap_in_standard_errors"] == pytest.approx(0.25 / np.sqrt(1 / 144))
    assert same["gap_standard_error"] == 0.0 and same["gap_in_standard_errors"] is None


def test_gap_standard_error_matches_the_spread_of_repeated_draws():
    """Two splits drawn from one population of targets (each with its own accuracy, K correlated
    views): the formula's error is close to the SD of the gap over many such draws, and well above
    the error that treats every view as independent."""
    rng = np.random.default_rng(0)

    def split(n):
        p = rng.beta(2.0, 1.0, size=(n, 1))  # each target's own accuracy
        return rng.random((n, K)) < p

    gaps, errors = [], []
    for _ in range(400):
        a, b = split(300), split(100)
        gaps.append(a.mean() - b.mean())
        errors.append(gap_standard_error(a, b))
    assert np.mean(errors) == pytest.approx(np.std(gaps), rel=0.12)
    a, b = split(300), split(100)
    per_view = np.sqrt(a.mean() * (1 - a.mean()) / a.size + b.mean() * (1 - b.mean()) / b.size)
    assert gap_standard_error(a, b) > 1.3 * per_view  # sqrt(0.083 / 0.037) = 1.5 expected


def test_classifier_stops_on_a_plateau_and_trains_on_train_fit(tmp_path):
    """Patience 1 with an unreachable min_delta: a 6-epoch run stops after epoch 2, keeps epoch 1
    or 2 as its best, says why in the sidecar, and learned from train-fit only; with min_epochs 4
    the same run stops after epoch 4."""
    from learn.core.config import ModelConfig, TrainConfig
    from learn.classifiers.train import train
    from test_learn_env import TINY_ENCODER

    store = make_toy_store(tmp_path / "toy.zarr", target_count=30, size=32)
    cfg = TrainConfig(data_path=str(store), out_path=str(tmp_path / "sv.pt"),
                      model=ModelConfig(kind="sv", encoder=TINY_ENCODER), epochs=6, batch_size=8, progress=False,
                      patience_epochs=1, min_delta=1.0, train_split="train-fit")
    sidecar = json.loads(train(cfg).with_suffix(".json").read_text())
    assert sidecar["epochs_run"] == 2 and sidecar["stop_reason"] == "plateau"
    assert sidecar["best_epoch"] in (1, 2) and sidecar["early_stopping"]["patience_epochs"] == 1
    assert sidecar["dataset"]["train_split"] == "train-fit"
    assert sidecar["dataset"]["split_sizes"]["train"] == split_indices(open_store(store), "train-fit").size
    later = dataclasses.replace(cfg, out_path=str(tmp_path / "sv-later.pt"), min_epochs=4)
    sidecar = json.loads(train(later).with_suffix(".json").read_text())
    assert sidecar["epochs_run"] == 4 and sidecar["stop_reason"] == "plateau"
    assert sidecar["early_stopping"]["min_epochs"] == 4


def test_interrupted_classifier_training_resumes_to_the_same_weights(tmp_path, monkeypatch):
    """A 3-epoch run interrupted after epoch 1 and started again ends with the same weights as one
    never interrupted; the resume file is gone afterwards, and other settings are refused."""
    import learn.classifiers.train as train_module
    from learn.core.config import AugmentConfig, ModelConfig, TrainConfig
    from learn.classifiers.resume import resume_path
    from test_learn_env import TINY_ENCODER

    store = make_toy_store(tmp_path / "toy.zarr", target_count=24, size=32)

    def config(name, **changes):
        return TrainConfig(data_path=str(store), out_path=str(tmp_path / name / "sv.pt"),
                           model=ModelConfig(kind="sv", encoder=TINY_ENCODER), augment=AugmentConfig(), epochs=3,
                           batch_size=8, progress=False, resume=True, seed=5, **changes)

    straight = json.loads(train_module.train(config("a")).with_suffix(".json").read_text())
    real_write_log, calls = train_module._write_log, []

    def interrupting_write_log(rows, path):
        calls.append(len(rows))
        real_write_log(rows, path)
        if len(calls) == 2:
            raise KeyboardInterrupt  # during epoch 2, after epoch 1's state was saved

    monkeypatch.setattr(train_module, "_write_log", interrupting_write_log)
    with pytest.raises(KeyboardInterrupt):
        train_module.train(config("b"))
    monkeypatch.setattr(train_module, "_write_log", real_write_log)
    assert resume_path(tmp_path / "b" / "sv.pt").is_file()
    with pytest.raises(ConfigError, match="other settings"):
        train_module.train(config("b", lr=1e-3))
    epochs_trained = []
    monkeypatch.setattr(train_module, "_write_log", lambda rows, path: (epochs_trained.append(rows[-1]["epoch"]),
                                                                        real_write_log(rows, path)))
    resumed = json.loads(train_module.train(config("b")).with_suffix(".json").read_text())
    assert epochs_trained == [2, 3]  # it continued; it did not start over
    assert resumed["weights_sha256"] == straight["weights_sha256"] and resumed["epochs_run"] == 3
    assert not resume_path(tmp_path / "b" / "sv.pt").exists()


def test_dueling_head_mean_q_is_the_state_value(tmp_path):
    """With the dueling head, the mean Q over the K + 1 actions equals the value head's output for
    every state (the centring that makes V and A identifiable); a saved dueling policy loads as one."""
    from learn.rl.policy_checkpoint import load_policy_checkpoint, save_policy_checkpoint
    from learn.classifiers.features import DeviceFeatures
    from learn.rl.vqf import state_q_values
    from test_learn_dqn import random_network
    from test_learn_env import random_table

    network = random_network(dueling=True)
    values = []
    network.value.register_forward_hook(lambda module, inputs, output: values.append(output.squeeze(1)))
    data = DeviceFeatures(random_table(5, seed=4))
    slots = torch.full((5, K), -1)
    slots[:, :2] = torch.tensor([0, 3])
    with torch.no_grad():
        q = state_q_values(network, data, torch.arange(5), torch.arange(5) % K, slots)
    torch.testing.assert_close(q.mean(1), values[0])
    assert not torch.allclose(q, q[:, :1].expand_as(q))  # the advantages are not all equal
    save_policy_checkpoint(network, tmp_path / "d.pt", provenance={})
    loaded = load_policy_checkpoint(tmp_path / "d.pt").network
    assert loaded.config.dueling
    with torch.no_grad():
        torch.testing.assert_close(state_q_values(loaded, data, torch.arange(5), torch.arange(5) % K, slots), q)
