"""View policies on precomputed features: V-QF, RAND1, RAND2, EXH and the exact ORACLE.

Every policy starts from slot 0 (the first contact) and returns further slots until STOP. They
share one interface, :class:`FeaturePolicy`:

- the planner's protocol (:class:`learn.rl.view_policies.ViewPolicy`, which ``planning`` uses):
  ``reset(target_index, rng)`` then ``next_view(captured_slots, context) -> int | None`` (None = STOP; the first call, with nothing captured, returns 0). The survey's
  target i is row ``rows[i]`` of the policy's feature table, as given to
  :meth:`FeaturePolicy.bind_targets` (default: row i), seen from first-view rotation
  ``rotations[i]`` if given, else from the planner's ``context.first_ring_index`` (slot s is
  then stored view ``(first_ring_index + s) mod K``, as in :mod:`learn.rl.env`), else 0;
- a batch method for evaluation, ``select_views(targets, rotations, rng) -> ViewSequences``:
  every episode's slots in capture order and its view count.

Policies (paper, Sec. IV and Table II):

- ``v-qf`` (:class:`VQFPolicy`): the trained DQN, greedy, captured slots masked.
- ``rand1`` (:class:`RandomViewsPolicy`): a uniform random count in 1..K (as the planner's
  ``RandomK``), the further views a random order of the other slots.
- ``rand2`` (:class:`MatchedRandomPolicy`): as many views as V-QF takes on the same episode
  (found by running V-QF), chosen at random.
- ``exh`` (:class:`ExhaustivePolicy`): all K slots, 0, 1, ..., K-1.
- ``oracle`` (:class:`OraclePolicy`), an upper bound no paper reports: knowing the true class and
  the classifier's prediction for every ordered view sequence, it takes the smallest number m of
  views (first view fixed) for which some sequence classifies the target correctly, and among
  those sequences the lexicographically first. If no sequence is right, it takes all K slots in
  order (as EXH). For GMVATR+AVG the prediction depends on the capture order, so the oracle
  searches ordered sequences: sum_{j=0}^{K-1} (K-1)!/(K-1-j)! = 326 per episode at K = 6,
  classified in batches on the device.

Why the oracle is an upper bound: if any policy is right on an episode with v views, its view
sequence is one of those the oracle searched, so the oracle is right there with at most v views.
Hence for every budget b, the oracle's count of episodes right within b views is at least any
policy's (:func:`evaluate_policies` reports ``correct_within_views``), and its reward is the
episode maximum (+10) wherever any sequence is right.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch

from sonarsim.core.errors import ConfigError
from learn.classifiers.features import DeviceFeatures, FeatureSet
from learn.classifiers.frozen import as_frozen_classifier
from learn.rl.rollouts import EpisodeOutcome, ViewReward, episode_metrics, run_episodes, sequence_actions
from learn.rl.view_policies import ViewSequences, exhaustive_orders, padded, random_orders
from learn.rl.vqf import greedy_actions, greedy_state_actions

__all__ = [
    "POLICY_NAMES",
    "ExhaustivePolicy",
    "FeaturePolicy",
    "MatchedRandomPolicy",
    "OraclePolicy",
    "PolicyEvaluation",
    "RandomViewsPolicy",
    "VQFPolicy",
    "ViewSequences",
    "evaluate_policies",
    "ordered_sequences",
]

POLICY_NAMES = ("v-qf", "rand1", "rand2", "exh", "oracle")
"""Names of the policies, as in reports."""


class FeaturePolicy:
    """Base of the policies: the planner protocol on top of :meth:`select_views`.

    Args:
        data: the feature table the episodes come from.
    """

    name = "policy"

    def __init__(self, data: FeatureSet) -> None:
        self.data = data
        self.view_count = data.view_count
        self._rows: np.ndarray | None = None
        self._rotations: np.ndarray | None = None
        self._target_index = 0
        self._episode: tuple[int, int] | None = None
        self._rng: np.random.Generator = np.random.default_rng(0)
        self._sequence: ViewSequences | None = None

    # -- the planner's protocol -----------------------------------------------------------------
    def bind_targets(self, rows: Sequence[int], rotations: Sequence[int] | None = None) -> FeaturePolicy:
        """Map the survey's target i to table row ``rows[i]`` and first-view rotation
        ``rotations[i]``; returns self. Without rotations, each target's rotation is the planner's
        ``context.first_ring_index`` (the ring leg of slot 0), or 0 when the planner gives none.

        Raises:
            ConfigError: a row or rotation outside the table.
        """
        rows_array = np.asarray(rows, dtype=np.int64).reshape(-1)
        if rows_array.size and (rows_array.min() < 0 or rows_array.max() >= self.data.target_count):
            raise ConfigError(f"bind_targets: rows must be in 0..{self.data.target_count - 1}")
        rotations_array = None
        if rotations is not None:
            rotations_array = np.asarray(rotations, dtype=np.int64).reshape(-1)
            if rows_array.shape != rotations_array.shape:
                raise ConfigError(f"bind_targets: {rows_array.size} rows but {rotations_array.size} rotations")
            if rotations_array.size and (rotations_array.min() < 0 or rotations_array.max() >= self.view_count):
                raise ConfigError(f"bind_targets: rotations must be in 0..{self.view_count - 1}")
        self._rows, self._rotations = rows_array, rotations_array
        return self

    def episode_of(self, target_index: int, first_ring_index: int | None = None) -> tuple[int, int]:
        """(row, rotation) of the survey's target ``target_index`` (see :meth:`bind_targets`);
        unbound, target i is row i."""
        if self._rows is None:
            if not 0 <= target_index < self.data.target_count:
                raise ConfigError(f"target {target_index} is not a row of the {self.data.target_count}-target table; "
                                  "call bind_targets(rows, rotations) first")
            row = int(target_index)
        elif not 0 <= target_index < self._rows.size:
            raise ConfigError(f"target {target_index} is not bound ({self._rows.size} targets bound)")
        else:
            row = int(self._rows[target_index])
        if self._rotations is not None and self._rows is not None:
            return row, int(self._rotations[target_index])
        return row, 0 if first_ring_index is None else int(first_ring_index) % self.view_count

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Start the survey's target ``target_index``; ``rng`` is its own generator."""
        self._target_index = target_index
        self._episode = None
        self._rng = rng
        self._sequence = None

    def _current_episode(self, context: Any) -> tuple[int, int]:
        """(row, rotation) of the target being reacquired, resolved at its first ``next_view``."""
        if self._episode is None:
            self._episode = self.episode_of(self._target_index, getattr(context, "first_ring_index", None))
        return self._episode

    def next_view(self, captured_slots: Sequence[int], context: Any = None) -> int | None:
        """The next slot to capture, or None for STOP (0 when nothing is captured yet)."""
        self._check_context(context)
        row, rotation = self._current_episode(context)
        if not captured_slots:
            return 0
        if len(captured_slots) >= self.view_count:
            return None
        if self._sequence is None:
            self._sequence = self.select_views(np.array([row]), np.array([rotation]), self._rng)
        count = int(self._sequence.counts[0])
        if len(captured_slots) >= count:
            return None
        remaining = [int(s) for s in self._sequence.slots[0, :count] if int(s) not in set(captured_slots)]
        return remaining[0] if remaining else None

    def _check_context(self, context: Any) -> None:
        view_count = getattr(context, "view_count", None)
        if view_count is not None and view_count != self.view_count:
            raise ConfigError(f"policy {self.name} knows K = {self.view_count} views per target, the survey has "
                              f"{view_count}")

    # -- batch ----------------------------------------------------------------------------------
    def select_views(self, targets: np.ndarray, rotations: np.ndarray,
                     rng: np.random.Generator | None = None) -> ViewSequences:
        """The views of E episodes (targets [E], rotations [E]); every policy implements it."""
        raise NotImplementedError


class ExhaustivePolicy(FeaturePolicy):
    """EXH: all K slots in order, 0, 1, ..., K-1."""

    name = "exh"

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        return exhaustive_orders(np.asarray(targets).size, self.view_count)


class RandomViewsPolicy(FeaturePolicy):
    """RAND1: a uniform random view count in 1..K, the further views at random."""

    name = "rand1"

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        rng = np.random.default_rng(0) if rng is None else rng
        episode_count = np.asarray(targets).size
        counts = rng.integers(1, self.view_count + 1, size=episode_count)
        return padded(random_orders(episode_count, self.view_count, rng), counts)


class VQFPolicy(FeaturePolicy):
    """V-QF: the trained Q-network, greedy over the slots not yet captured.

    Args:
        network: a :class:`learn.rl.vqf.ViewQNetwork` (e.g. ``load_policy_checkpoint(path).network``).
        data: the feature table.
        classifier: the frozen classifier the network was trained with (its predictions decide
            the reward, and the network may take its probabilities as input).
        device: where to run.
        reward: reward values (for the rollouts; they do not change the greedy choice).
    """

    name = "v-qf"

    def __init__(self, network: Any, data: FeatureSet, classifier: Any, *, device: torch.device | str = "cpu",
                 reward: ViewReward = ViewReward()) -> None:
        super().__init__(data)
        self.device = torch.device(device)
        self.network = network.to(self.device).eval()
        if network.config.view_count != data.view_count or network.config.feature_dim != data.feature_dim:
            raise ConfigError(f"V-QF network expects K = {network.config.view_count}, F = "
                              f"{network.config.feature_dim}; the features have K = {data.view_count}, "
                              f"F = {data.feature_dim}")
        self.classifier = as_frozen_classifier(classifier, self.device)
        self.features = DeviceFeatures(data, self.device)
        self.reward = reward

    @classmethod
    def from_checkpoint(cls, path: str | Path, data: FeatureSet, classifier: Any, *,
                        device: torch.device | str = "cpu") -> VQFPolicy:
        """Load a verified V-QF checkpoint (see :func:`learn.rl.policy_checkpoint.load_policy_checkpoint`)."""
        from learn.rl.policy_checkpoint import load_policy_checkpoint

        return cls(load_policy_checkpoint(path, device=device).network, data, classifier, device=device)

    def rollout(self, targets: np.ndarray, rotations: np.ndarray) -> EpisodeOutcome:
        """Greedy episodes (targets [E], rotations [E])."""
        return run_episodes(self.features, self.classifier, targets, rotations, greedy_actions(self.network),
                            device=self.device, reward=self.reward)

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        outcome = self.rollout(np.asarray(targets), np.asarray(rotations))
        return ViewSequences(outcome.slots, outcome.views)

    @torch.no_grad()
    def next_view(self, captured_slots: Sequence[int], context: Any = None) -> int | None:
        """The greedy action on exactly the captured slots (no precomputed sequence)."""
        self._check_context(context)
        row, rotation = self._current_episode(context)
        if not captured_slots:
            return 0
        if len(captured_slots) >= self.view_count:
            return None
        slots = torch.full((1, self.view_count), -1, dtype=torch.long, device=self.device)
        slots[0, :len(captured_slots)] = torch.as_tensor(list(captured_slots), dtype=torch.long)
        target = torch.tensor([row], device=self.device)
        rotation_tensor = torch.tensor([rotation], device=self.device)
        probs = None
        if self.network.config.class_prob_input:
            features, angles, batch = self.features.gather_nodes(target, rotation_tensor, slots)
            probs = self.classifier(features, angles, batch, 1)
        action = int(greedy_state_actions(self.network, self.features, target, rotation_tensor, slots, probs)[0])
        return None if action == self.view_count else action


class MatchedRandomPolicy(FeaturePolicy):
    """RAND2: as many views as V-QF takes on the same episode, the further views at random.

    Args:
        vqf: the V-QF policy whose counts are matched (run on the same episodes).
    """

    name = "rand2"

    def __init__(self, vqf: VQFPolicy) -> None:
        super().__init__(vqf.data)
        self.vqf = vqf

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        rng = np.random.default_rng(0) if rng is None else rng
        counts = self.vqf.select_views(targets, rotations).counts
        return padded(random_orders(counts.size, self.view_count, rng), counts)


def ordered_sequences(view_count: int) -> list[tuple[int, ...]]:
    """Every ordered sequence of distinct slots that starts with slot 0, by length then lexicographically.

    Args:
        view_count: K.

    Returns:
        sum_{j=0}^{K-1} (K-1)! / (K-1-j)! tuples (326 for K = 6).
    """
    others = range(1, view_count)
    return [(0, *rest) for length in range(view_count) for rest in itertools.permutations(others, length)]


class OraclePolicy(FeaturePolicy):
    """ORACLE: the fewest views that some ordered sequence needs to be right (module docstring).

    Args:
        data: the feature table (with the true classes).
        classifier: the frozen classifier.
        device: where to classify the sequences.
        graphs_per_batch: view sets classified per call (memory: about 5 nodes each).
    """

    name = "oracle"

    def __init__(self, data: FeatureSet, classifier: Any, *, device: torch.device | str = "cpu",
                 graphs_per_batch: int = 131072) -> None:
        super().__init__(data)
        self.device = torch.device(device)
        self.classifier = as_frozen_classifier(classifier, self.device)
        self.features = DeviceFeatures(data, self.device)
        sequences = ordered_sequences(self.view_count)
        order = np.full((len(sequences), self.view_count), -1, dtype=np.int64)
        for row, sequence in enumerate(sequences):
            order[row, :len(sequence)] = sequence
        self.sequence_slots = torch.as_tensor(order, device=self.device)
        """int64 [S, K], the searched sequences, -1 padded"""
        self.sequence_lengths = torch.as_tensor([len(s) for s in sequences], device=self.device)
        self._exhaustive_index = sequences.index(tuple(range(self.view_count)))
        self.graphs_per_batch = graphs_per_batch

    @torch.no_grad()
    def correct_sequences(self, targets: np.ndarray, rotations: np.ndarray) -> torch.Tensor:
        """bool [E, S]: whether each searched sequence classifies each episode correctly."""
        sequence_count = self.sequence_slots.shape[0]
        episodes_per_batch = max(1, self.graphs_per_batch // sequence_count)
        targets_t = torch.as_tensor(np.asarray(targets), dtype=torch.long, device=self.device)
        rotations_t = torch.as_tensor(np.asarray(rotations), dtype=torch.long, device=self.device)
        parts = []
        for start in range(0, targets_t.numel(), episodes_per_batch):
            target = targets_t[start:start + episodes_per_batch].repeat_interleave(sequence_count)
            rotation = rotations_t[start:start + episodes_per_batch].repeat_interleave(sequence_count)
            slots = self.sequence_slots.repeat(target.numel() // sequence_count, 1)
            features, angles, batch = self.features.gather_nodes(target, rotation, slots)
            probs = self.classifier(features, angles, batch, slots.shape[0])
            parts.append((probs.argmax(1) == self.features.classes[target]).view(-1, sequence_count))
        return torch.cat(parts) if parts else torch.zeros(0, sequence_count, dtype=torch.bool, device=self.device)

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        correct = self.correct_sequences(targets, rotations)
        # Sequences are sorted by length then lexicographically, so the first correct one is the
        # shortest, ties broken lexicographically (argmax returns the first maximum).
        first = correct.int().argmax(1)
        chosen = torch.where(correct.any(1), first, torch.full_like(first, self._exhaustive_index))
        return ViewSequences(self.sequence_slots[chosen].cpu().numpy(), self.sequence_lengths[chosen].cpu().numpy())


class PolicyEvaluation(NamedTuple):
    """What :func:`evaluate_policies` returns."""

    metrics: dict[str, dict[str, Any]]
    """policy name -> :func:`learn.rl.rollouts.episode_metrics`"""
    outcomes: dict[str, EpisodeOutcome]
    """policy name -> its episodes"""


def evaluate_policies(policies: Sequence[FeaturePolicy], data: FeatureSet | DeviceFeatures, classifier: Any, *,
                      targets: np.ndarray, rotations: np.ndarray, device: torch.device | str = "cpu", seed: int = 0,
                      reward: ViewReward = ViewReward(), class_count: int | None = None) -> PolicyEvaluation:
    """Run policies on the same episodes and score them with the environment's reward.

    Args:
        policies: the policies (names must differ).
        data: the features the episodes index.
        classifier: the frozen classifier.
        targets: int [E].
        rotations: int [E].
        device: where to run.
        seed: seeds the random policies (policy i gets ``default_rng([seed, i])``).
        reward: reward values.
        class_count: C, for the confusion matrix (None: from the predictions).

    Returns:
        Metrics and outcomes per policy name.
    """
    device = torch.device(device)
    features = data if isinstance(data, DeviceFeatures) else DeviceFeatures(data, device)
    batch_classifier = as_frozen_classifier(classifier, device)
    names = [policy.name for policy in policies]
    if len(set(names)) != len(names):
        raise ConfigError(f"policy names must differ (got {names})")
    metrics, outcomes = {}, {}
    for index, policy in enumerate(policies):
        chosen = policy.select_views(np.asarray(targets), np.asarray(rotations), np.random.default_rng([seed, index]))
        outcome = run_episodes(features, batch_classifier, targets, rotations,
                               sequence_actions(chosen.slots, chosen.counts, device), device=device, reward=reward)
        outcomes[policy.name] = outcome
        metrics[policy.name] = episode_metrics(outcome, class_count)
    return PolicyEvaluation(metrics, outcomes)
