"""Tests of the view-selection environments (``learn.rl.env``), plus the tiny problems and classifier
stubs that the DQN and policy tests import.

The stubs implement ``classify_features(features [V, F], angles_rad [V], batch [V], graph_count)``:

- :class:`SlotStub` reads one-hot slot features (:func:`slot_table`) and predicts class 1 once a
  given physical view is in the set, class 0 before: a target of class 1 is classified right only
  once that view is captured.
- :class:`SumStub` predicts class 1 when feature 0 summed over the captured views is positive;
  in :func:`informative_table` only view 3's feature 0 carries the class, the others are small
  noise, so view 3 is the one informative view.
"""

from __future__ import annotations

import math
import subprocess
import sys
import warnings

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from learn.core.config import EncoderConfig, ModelConfig
from learn.rl.env import ENV_ID, ViewSelectionEnv
from learn.classifiers.features import DeviceFeatures, FeatureSet, all_episodes, sample_episodes
from learn.rl.rollouts import VectorViewSelectionEnv, ViewReward, episode_metrics, run_episodes, sequence_actions
from learn.classifiers.frozen import FrozenClassifier
from learn.rl.vqf import visited_from_slots
from learn.classifiers.factory import build_model
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)

K = 6
STOP = K
TINY_ENCODER = EncoderConfig(stage_widths=(4, 8, 8, 8), stage_blocks=(1, 1, 1, 1))


class SlotStub:
    """Predicts class 1 once physical view ``slot`` (one-hot feature ``slot``) is captured, else 0."""

    def __init__(self, slot: int = 3) -> None:
        self.slot = slot

    def classify_features(self, features, angles_rad, batch, graph_count):
        seen = torch.zeros(graph_count, device=features.device).index_add_(0, batch, features[:, self.slot])
        return torch.stack([0.5 - seen, seen - 0.5], dim=1)


class SumStub:
    """Predicts class 1 when feature 0 summed over the captured views is > 0, else class 0."""

    def classify_features(self, features, angles_rad, batch, graph_count):
        total = torch.zeros(graph_count, device=features.device).index_add_(0, batch, features[:, 0])
        return torch.stack([-total, total], dim=1) * 10.0


def ring_angles(target_count: int) -> np.ndarray:
    """float32 [N, K], view k at 2 pi k / K [rad]."""
    return np.tile(np.arange(K, dtype=np.float32) * (2 * math.pi / K), (target_count, 1))


def slot_table(target_count: int = 1, label: int = 1) -> FeatureSet:
    """Targets whose view k has the one-hot feature e_k, all of class ``label``."""
    features = np.tile(np.eye(K, dtype=np.float32)[None], (target_count, 1, 1))
    return FeatureSet(features, ring_angles(target_count), np.full(target_count, label), ("no", "yes"))


def informative_table(target_count: int = 64, *, informative_view: int = 3, seed: int = 0) -> FeatureSet:
    """Two classes; only view ``informative_view`` shows the class (feature 0 = +-1), others show noise."""
    rng = np.random.default_rng(seed)
    classes = rng.integers(0, 2, target_count)
    features = rng.normal(0.0, 1.0, (target_count, K, 4)).astype(np.float32)
    features[:, :, 0] = rng.uniform(-0.1, 0.1, (target_count, K))
    features[:, informative_view, 0] = np.where(classes == 1, 1.0, -1.0)
    return FeatureSet(features, ring_angles(target_count), classes, ("minus", "plus"))


def random_table(target_count: int = 8, feature_dim: int = 8, *, class_count: int = 5, seed: int = 0,
                 jitter_rad: float = 0.0) -> FeatureSet:
    """Random non-negative features, random classes, ring angles (optionally jittered)."""
    rng = np.random.default_rng(seed)
    features = np.abs(rng.normal(size=(target_count, K, feature_dim))).astype(np.float32)
    angles = ring_angles(target_count) + rng.uniform(-jitter_rad, jitter_rad, (target_count, K)).astype(np.float32)
    angles[:, 0] = 0.0
    return FeatureSet(features, angles, rng.integers(0, class_count, target_count))


def aspect_table(target_count: int = 8, feature_dim: int = 8, *, class_count: int = 5, seed: int = 0,
                 noise: float = 0.05) -> FeatureSet:
    """Targets of random yaw seen from jittered headings, with the store's conventions: aspect_deg =
    yaw - heading_k, angles_rad = heading_k - heading_0. Features 0 and 1 are each view's
    (cos 2a, sin 2a) plus noise, the rest positive noise."""
    rng = np.random.default_rng(seed)
    yaw_deg = rng.uniform(0.0, 360.0, target_count)
    headings_deg = rng.uniform(0.0, 360.0, (target_count, 1)) + np.arange(K) * 360.0 / K + rng.uniform(-15, 15, (target_count, K))
    aspect_deg = np.mod(yaw_deg[:, None] - headings_deg, 360.0)
    angles = np.radians(np.mod(headings_deg - headings_deg[:, :1], 360.0))
    features = np.abs(rng.normal(size=(target_count, K, feature_dim)))
    features[:, :, 0] = np.cos(np.radians(2 * aspect_deg)) + rng.normal(0, noise, (target_count, K))
    features[:, :, 1] = np.sin(np.radians(2 * aspect_deg)) + rng.normal(0, noise, (target_count, K))
    return FeatureSet(features.astype(np.float32), angles.astype(np.float32), rng.integers(0, class_count, target_count),
                      aspect_deg=aspect_deg.astype(np.float32))


def tiny_classifier(kind: str = "gmvatr-avg", seed: int = 0):
    """A randomly initialised classifier (its head runs on 8-feature inputs), eval mode."""
    torch.manual_seed(seed)
    return build_model(ModelConfig(kind=kind, encoder=TINY_ENCODER)).eval()


def play(env: ViewSelectionEnv, actions: list[int], **options) -> tuple[list[float], bool]:
    """Per-step rewards of an action list from a reset with ``options``, and whether it terminated."""
    env.reset(seed=0, options=options)
    rewards, terminated = [], False
    for action in actions:
        _, reward, terminated, truncated, _ = env.step(action)
        assert not truncated
        rewards.append(reward)
    return rewards, terminated


# ---------------------------------------------------------------------------------------------


def test_check_env_passes_for_stub_and_frozen_classifier():
    """gymnasium's env checker passes, without warnings, for a classifier stub and for a real
    frozen GMVATR+AVG classifier (predict_proba interface), both made through gymnasium.make."""
    for classifier, data in ((SlotStub(), slot_table(3)),
                             (FrozenClassifier(tiny_classifier()), random_table(4))):
        env = gym.make(ENV_ID, data=data, classifier=classifier)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            check_env(env.unwrapped)
        assert not [w for w in caught if "gymnasium" in str(w.filename) or "gym" in str(w.message).lower()], \
            [str(w.message) for w in caught]
        env.close()


def test_import_learn_registers_the_environment_without_loading_it():
    """``import learn`` registers the environment (``gymnasium.make`` then works as the Gymnasium API
    expects) without importing learn.rl.env or torch_geometric; make loads it."""
    code = ("import gymnasium, learn, sys; assert 'learn/ViewSelection-v0' in gymnasium.registry; "
            "assert 'learn.rl.env' not in sys.modules and 'torch_geometric' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=120)


SLOT3_EPISODES = [
    pytest.param([3, STOP], [0.0, 10.0], id="capture-3-stop"),
    pytest.param([1, 3, 5, STOP], [0.0, 0.0, -1.0, 10.0], id="1-3-5-stop: -1 for view 5 only"),
    pytest.param([STOP], [-10.0], id="stop-at-once-wrong"),
    pytest.param([1, STOP], [0.0, -10.0], id="uninformative-view-then-stop"),
    pytest.param([1, 2, 3, 4, 5], [0.0, 0.0, 0.0, -1.0, 9.0], id="all-views-auto-stop"),
    pytest.param([3, 3, STOP], [0.0, -1.0, 10.0], id="revisit-is-a-penalised-no-op"),
    pytest.param([3, 1, 2, STOP], [0.0, -1.0, -1.0, 10.0], id="two-views-after-fcc"),
]


@pytest.mark.parametrize("actions, expected", SLOT3_EPISODES)
def test_rewards_on_hand_built_episodes(actions, expected):
    """Rewards of hand-built episodes with a classifier that is right only once slot 3 is
    captured, in the Gymnasium env and in the vectorised env alike."""
    env = ViewSelectionEnv(slot_table(), SlotStub(3))
    rewards, terminated = play(env, actions, target=0, rotation=0)
    assert rewards == expected
    assert terminated
    vector = VectorViewSelectionEnv(slot_table(), SlotStub(3), env_count=1, auto_reset=False)
    vector.reset(np.array([0]), np.array([0]))
    vector_rewards = [float(vector.step(torch.tensor([a])).reward[0]) for a in actions]
    assert vector_rewards == expected
    assert not bool(vector.active[0])


@pytest.mark.parametrize("actions, expected", [
    pytest.param([STOP], [10.0], id="right-from-the-first-view"),
    pytest.param([2, STOP], [-1.0, 10.0], id="k_fcc-0: every further view costs"),
])
def test_first_view_already_right(actions, expected):
    """With k_FCC = 0 (the first view alone is right) every further view costs -1."""
    env = ViewSelectionEnv(slot_table(), SlotStub(0))
    assert play(env, actions, target=0, rotation=0)[0] == expected


def test_rotation_relabels_slots():
    """With physical view 2 as the first contact, slot 1 is physical view 3: capturing it makes
    the slot-3 stub right; slot s's angle is 2 pi s / K from the first contact."""
    env = ViewSelectionEnv(slot_table(), SlotStub(3))
    assert play(env, [1, STOP], target=0, rotation=2)[0] == [0.0, 10.0]
    observation, _ = env.reset(options={"target": 0, "rotation": 2})
    assert observation["slots"].tolist() == [0, -1, -1, -1, -1, -1]
    assert observation["features"][0].tolist() == np.eye(K)[2].tolist()
    features, angles = slot_table().slot_views(0, 2)
    np.testing.assert_allclose(angles, np.arange(K) * 2 * math.pi / K, atol=1e-6)
    assert features.argmax(1).tolist() == [2, 3, 4, 5, 0, 1]


def test_observation_layout():
    """Observation: capture-order features and angles, -1-padded slots, visited by slot, count."""
    data = random_table(2, seed=3, jitter_rad=0.05)
    env = ViewSelectionEnv(data, SlotStub(0))
    env.reset(options={"target": 1, "rotation": 4})
    observation, *_ = env.step(3)
    observation, *_ = env.step(1)
    features, angles = data.slot_views(1, 4)
    assert observation["slots"].tolist() == [0, 3, 1, -1, -1, -1]
    assert observation["visited"].tolist() == [1, 1, 0, 1, 0, 0]
    assert int(observation["count"]) == 3
    np.testing.assert_array_equal(observation["features"][:3], features[[0, 3, 1]])
    assert not observation["features"][3:].any()
    np.testing.assert_allclose(observation["angles_rad"][:3], angles[[0, 3, 1]])
    assert angles[0] == 0.0 and (angles >= 0).all() and (angles < 2 * math.pi).all()
    assert env.observation_space.contains(observation)


def test_vector_env_matches_gymnasium_env_on_random_episodes():
    """The vectorised env and the Gymnasium env give the same rewards, terminations and captured
    slots on random episodes (revisits included) with a real GMVATR+AVG head."""
    data, classifier = random_table(5, seed=1, jitter_rad=0.1), tiny_classifier(seed=2)
    rng = np.random.default_rng(0)
    env_count = 40
    targets, rotations = rng.integers(0, 5, env_count), rng.integers(0, K, env_count)
    actions = rng.integers(0, K + 1, (env_count, 12))
    actions[:, 0] = np.where(rng.random(env_count) < 0.3, 0, actions[:, 0])  # revisit slot 0 early
    vector = VectorViewSelectionEnv(data, classifier, env_count=env_count, auto_reset=False)
    vector.reset(targets, rotations)
    gym_env = ViewSelectionEnv(data, FrozenClassifier(classifier))
    vector_rewards = np.zeros((env_count, 12))
    for step in range(12):
        vector_rewards[:, step] = vector.step(torch.as_tensor(actions[:, step])).reward.numpy()
    for index in range(env_count):
        gym_env.reset(options={"target": int(targets[index]), "rotation": int(rotations[index])})
        for step in range(12):
            observation, reward, terminated, _, _ = gym_env.step(int(actions[index, step]))
            assert reward == pytest.approx(vector_rewards[index, step], abs=1e-6), (index, step)
            if terminated:
                assert not vector_rewards[index, step + 1:].any()
                break
        assert observation["slots"].tolist() == vector.slots[index].tolist()


def test_vector_env_auto_reset_and_statistics():
    """Auto-reset starts a fresh episode (slot 0 only) where one ended; returns are per episode."""
    vector = VectorViewSelectionEnv(slot_table(4), SlotStub(3), env_count=4, seed=1, all_rotations=False)
    vector.reset()
    step = vector.step(torch.tensor([3, STOP, 1, 3]))
    assert step.done.tolist() == [False, True, False, False]
    assert step.episode_return.tolist()[1] == -10.0
    assert vector.slots[1].tolist() == [0, -1, -1, -1, -1, -1] and int(vector.count[1]) == 1
    step = vector.step(torch.tensor([STOP, STOP, STOP, STOP]))
    assert step.done.all() and step.reward.tolist()[0] == 10.0 and step.reward.tolist()[2] == -10.0
    assert step.next_count.tolist() == [2, 1, 2, 2]


def test_run_episodes_replays_sequences_and_metrics():
    """Fixed sequences replayed through run_episodes give the expected returns and metrics."""
    slots = np.array([[0, 3, -1, -1, -1, -1], [0, 1, 3, 5, -1, -1], [0, -1, -1, -1, -1, -1], [0, 1, 2, 3, 4, 5]])
    counts = np.array([2, 4, 1, 6])
    outcome = run_episodes(slot_table(), SlotStub(3), np.zeros(4, np.int64), np.zeros(4, np.int64),
                           sequence_actions(slots, counts), chunk_size=3)
    assert outcome.episode_return.tolist() == [10.0, 9.0, -10.0, 8.0]
    assert outcome.views.tolist() == [2, 4, 1, 6]
    np.testing.assert_array_equal(outcome.slots, slots)
    metrics = episode_metrics(outcome, 2)
    assert metrics["accuracy"] == 0.75 and metrics["average_views"] == 3.25 and metrics["mean_reward"] == 4.25
    assert metrics["correct_within_views"] == [0.0, 0.25, 0.25, 0.5, 0.5, 0.75]


def test_episode_lists_and_visited_mask():
    """all_episodes covers every (target, rotation); samples are seeded; visited matches slots."""
    data = slot_table(3)
    targets, rotations = all_episodes(data)
    assert len(set(zip(targets.tolist(), rotations.tolist()))) == 3 * K
    assert all_episodes(data, all_rotations=False)[1].tolist() == [0, 0, 0]
    first = sample_episodes(data, 5, np.random.default_rng(7))
    again = sample_episodes(data, 5, np.random.default_rng(7))
    assert np.array_equal(first[0], again[0]) and np.array_equal(first[1], again[1]) and first[0].size == 5
    visited = visited_from_slots(torch.tensor([[0, 4, 2, -1, -1, -1]]), K)
    assert visited.tolist() == [[True, False, True, False, True, False]]


def test_device_features_gather_in_capture_order():
    """gather_nodes returns each set's rows contiguous, in capture order, with relative angles."""
    data = random_table(3, seed=5, jitter_rad=0.1)
    device_data = DeviceFeatures(data)
    slots = torch.tensor([[0, 5, 2, -1, -1, -1], [0, -1, -1, -1, -1, -1]])
    features, angles, batch = device_data.gather_nodes(torch.tensor([2, 1]), torch.tensor([3, 5]), slots)
    expected_features, expected_angles = data.slot_views(2, 3)
    assert batch.tolist() == [0, 0, 0, 1]
    np.testing.assert_allclose(features[:3].numpy(), expected_features[[0, 5, 2]])
    np.testing.assert_allclose(angles[:3].numpy(), expected_angles[[0, 5, 2]], atol=1e-6)
    assert float(angles[3]) == 0.0


def test_bad_inputs_raise_one_line_errors():
    """Malformed tables and episodes raise one-line errors."""
    from sonarsim.core.errors import ConfigError
    from learn.core.errors import DatasetError

    with pytest.raises(DatasetError, match="angles_rad"):
        FeatureSet(np.zeros((2, K, 3)), np.zeros((2, K - 1)), np.zeros(2))
    env = ViewSelectionEnv(slot_table(), SlotStub())
    with pytest.raises(ConfigError, match="outside"):
        env.reset(options={"target": 5})
    env.reset()
    with pytest.raises(ValueError, match="outside"):
        env.step(K + 1)


def test_reward_values_are_configurable():
    """ViewReward changes the values, not the rules."""
    env = ViewSelectionEnv(slot_table(), SlotStub(3), reward=ViewReward(correct=1.0, wrong=-2.0, extra_view=-0.5))
    assert play(env, [3, 1, STOP], target=0, rotation=0)[0] == [0.0, -0.5, 1.0]
    assert play(env, [STOP], target=0, rotation=0)[0] == [-2.0]
