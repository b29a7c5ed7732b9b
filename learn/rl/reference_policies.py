"""Reference policies for the paired comparisons: the paper's unmasked RAND, a fixed-order policy
that stops on confidence, and a pose-aware chooser. All are :class:`learn.rl.policies.FeaturePolicy`
subclasses (slot 0 first), so :func:`learn.rl.policies.evaluate_policies` runs them on the same
episodes as V-QF.

- ``rand1-unmasked`` / ``rand2-unmasked`` (:class:`UnmaskedRandomPolicy`): the authors' random
  baselines. After the first view, every further view is drawn uniformly from all K slots, repeats
  allowed; a repeated slot is flown again but adds no information. RAND1 draws the count
  uniformly in 1..K, RAND2 takes V-QF's count on the episode. ``flown_counts`` keeps the flights
  (the budget), the sequences keep the distinct slots (what the classifier sees).
- ``confidence-fixed-order`` (:class:`ConfidenceStopPolicy`): views in one fixed order of slots
  (:func:`best_fixed_order`, chosen on validation), stopping as soon as the classifier's top class
  probability reaches a threshold (:func:`threshold_for_views`, chosen on validation so that its
  average views equal V-QF's there). The strongest policy that needs no learning of *which* side.
- ``fixed-order`` (``ConfidenceStopPolicy`` with ``counts``): the same order, V-QF's per-episode
  view counts (equal views episode by episode, like RAND2).
- ``pose-aware`` (:class:`PoseAwarePolicy`): knows the target's true aspect (its yaw relative to the
  first pass, from the store's metadata), not its class: per aspect bin of the first view, the best
  fixed order on the policy's training data, V-QF's counts. A realistic ceiling for a policy that
  infers the aspect from the first view; the label oracle (:class:`learn.rl.policies.OraclePolicy`)
  knows the class itself and is no such ceiling.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from sonarsim.core.errors import ConfigError
from learn.classifiers.features import DeviceFeatures, FeatureSet
from learn.classifiers.frozen import as_frozen_classifier
from learn.rl.policies import FeaturePolicy, VQFPolicy
from learn.rl.rollouts import run_episodes
from learn.rl.view_policies import ViewSequences, padded

__all__ = [
    "ConfidenceStopPolicy",
    "PoseAwarePolicy",
    "UnmaskedRandomPolicy",
    "aspect_bins_of_episodes",
    "best_fixed_order",
    "threshold_for_views",
]


class UnmaskedRandomPolicy(FeaturePolicy):
    """The paper's RAND1 (``count_policy`` None) or RAND2 (V-QF's counts): draws with repeats."""

    def __init__(self, data: FeatureSet, count_policy: VQFPolicy | None = None) -> None:
        super().__init__(data)
        self.count_policy = count_policy
        self.name = "rand1-unmasked" if count_policy is None else "rand2-unmasked"
        self.flown_counts: np.ndarray | None = None
        """int64 [E] of the last :meth:`select_views`: views flown, repeats included"""

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        rng = np.random.default_rng(0) if rng is None else rng
        episode_count, view_count = np.asarray(targets).size, self.view_count
        if self.count_policy is None:
            counts = rng.integers(1, view_count + 1, size=episode_count)
        else:
            counts = self.count_policy.select_views(targets, rotations).counts
        draws = rng.integers(0, view_count, size=(episode_count, view_count - 1))
        slots = np.full((episode_count, view_count), -1, dtype=np.int64)
        distinct = np.zeros(episode_count, dtype=np.int64)
        for row in range(episode_count):
            seen = [0, *dict.fromkeys(int(s) for s in draws[row, :counts[row] - 1] if s != 0)]
            slots[row, :len(seen)] = seen
            distinct[row] = len(seen)
        self.flown_counts = counts.astype(np.int64)
        return ViewSequences(slots, distinct)


@torch.no_grad()
def _prefix_correct(features: DeviceFeatures, classify: Any, targets: torch.Tensor, rotations: torch.Tensor,
                    prefix: torch.Tensor) -> torch.Tensor:
    """bool [E]: the classifier is right on each episode's slot sequence ``prefix`` [E, L]."""
    slots = torch.full((prefix.shape[0], features.view_count), -1, dtype=torch.long, device=features.device)
    slots[:, :prefix.shape[1]] = prefix
    nodes, angles, batch = features.gather_nodes(targets, rotations, slots)
    return classify(nodes, angles, batch, slots.shape[0]).argmax(1) == features.classes[targets]


def best_fixed_order(data: FeatureSet, classifier: Any, targets: np.ndarray, rotations: np.ndarray, *,
                     groups: np.ndarray | None = None, group_count: int = 1,
                     device: torch.device | str = "cpu") -> np.ndarray:
    """The greedy best order of slots per group of episodes: int64 [group_count, K], slot 0 first.

    Slot j+1 of a group's order is the one, among those not yet in it, that maximises the
    accuracy of the first j+2 views on the group's episodes (ties: the lowest slot). Choose it on
    validation (or the policy's training data), never on test.

    Args:
        data: features of the episodes.
        classifier: the frozen classifier.
        targets, rotations: int [E], the episodes.
        groups: int [E] in 0..group_count-1 (None: one group).
        group_count: G.
        device: where to classify.
    """
    device = torch.device(device)
    features, classify = DeviceFeatures(data, device), as_frozen_classifier(classifier, device)
    groups = np.zeros(np.asarray(targets).size, dtype=np.int64) if groups is None else np.asarray(groups, np.int64)
    view_count = data.view_count
    orders = np.zeros((group_count, view_count), dtype=np.int64)
    for group in range(group_count):
        members = np.flatnonzero(groups == group)
        order = [0]
        if members.size == 0:  # an empty group keeps the ring order
            orders[group] = np.arange(view_count)
            continue
        target_t = torch.as_tensor(np.asarray(targets)[members], device=device)
        rotation_t = torch.as_tensor(np.asarray(rotations)[members], device=device)
        while len(order) < view_count:
            scores = {}
            for slot in (s for s in range(view_count) if s not in order):
                prefix = torch.as_tensor([*order, slot], device=device).repeat(members.size, 1)
                scores[slot] = float(_prefix_correct(features, classify, target_t, rotation_t, prefix).float().mean())
            order.append(max(scores, key=lambda s: (scores[s], -s)))
        orders[group] = order
    return orders


class ConfidenceStopPolicy(FeaturePolicy):
    """Slots in a fixed order; STOP once max_c p(c | views) >= threshold, or after ``counts`` views.

    Args:
        data: the feature table.
        classifier: the frozen classifier.
        order: int [K], slot 0 first (e.g. :func:`best_fixed_order`).
        threshold: confidence to stop at, in [0, 1] (ignored with ``count_policy``).
        count_policy: stop at this policy's per-episode view count instead (equal views).
        device: where to run.
    """

    def __init__(self, data: FeatureSet, classifier: Any, order: Sequence[int], *, threshold: float = 1.0,
                 count_policy: FeaturePolicy | None = None, device: torch.device | str = "cpu") -> None:
        super().__init__(data)
        order = np.asarray(order, dtype=np.int64)
        if order.shape != (data.view_count,) or order[0] != 0 or sorted(order) != list(range(data.view_count)):
            raise ConfigError(f"order must be a permutation of 0..{data.view_count - 1} starting at 0 (got {order})")
        self.order, self.threshold, self.count_policy = order, float(threshold), count_policy
        self.device = torch.device(device)
        self.classifier = as_frozen_classifier(classifier, self.device)
        self.features = DeviceFeatures(data, self.device)
        self.name = "fixed-order" if count_policy is not None else "confidence-fixed-order"

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        targets, rotations = np.asarray(targets), np.asarray(rotations)
        if self.count_policy is not None:
            counts = self.count_policy.select_views(targets, rotations, rng).counts
            return padded(np.tile(self.order, (targets.size, 1)), counts)
        order = torch.as_tensor(self.order, device=self.device)
        threshold, view_count = self.threshold, self.view_count

        def choose(env, episodes):
            following = order[env.count.clamp(max=view_count - 1)]
            confident = env.probs.max(1).values >= threshold
            return torch.where(confident, torch.full_like(following, view_count), following)

        outcome = run_episodes(self.features, self.classifier, targets, rotations, choose, device=self.device)
        return ViewSequences(outcome.slots, outcome.views)


def threshold_for_views(data: FeatureSet, classifier: Any, order: Sequence[int], targets: np.ndarray,
                        rotations: np.ndarray, target_views: float, *, device: torch.device | str = "cpu",
                        iterations: int = 20) -> tuple[float, float]:
    """The confidence threshold whose average views on these episodes is closest to ``target_views``.

    Average views rise monotonically with the threshold (a higher bar stops later), so a bisection
    over [0, 1] finds it. Use validation episodes.

    Returns:
        (threshold, its average views).
    """
    low, high, best = 0.0, 1.0, (1.0, float(data.view_count))

    def views_at(threshold: float) -> float:
        policy = ConfidenceStopPolicy(data, classifier, order, threshold=threshold, device=device)
        return float(policy.select_views(targets, rotations).counts.mean())

    for _ in range(iterations):
        middle = 0.5 * (low + high)
        views = views_at(middle)
        if abs(views - target_views) < abs(best[1] - target_views):
            best = (middle, views)
        if views < target_views:
            low = middle
        else:
            high = middle
    return best


def aspect_bins(aspect_deg: np.ndarray, bin_count: int) -> np.ndarray:
    """The aspect bin of each aspect [deg]: int64 of the same shape, in 0..bin_count-1."""
    wrapped = np.mod(np.asarray(aspect_deg, np.float64), 360.0)
    return np.minimum((wrapped / (360.0 / bin_count)).astype(np.int64), bin_count - 1)


def aspect_bins_of_episodes(aspect_deg: np.ndarray, targets: np.ndarray, rotations: np.ndarray,
                            bin_count: int) -> np.ndarray:
    """The aspect bin of each episode's first view: int64 [E] in 0..bin_count-1.

    Args:
        aspect_deg: [N, K], the target's yaw relative to each view's pass heading [deg].
        targets, rotations: int [E].
        bin_count: bins over 360 deg.
    """
    return aspect_bins(np.asarray(aspect_deg, np.float64)[np.asarray(targets), np.asarray(rotations)], bin_count)


class PoseAwarePolicy(FeaturePolicy):
    """Knows the first view's true aspect bin; flies that bin's best fixed order for V-QF's counts.

    Args:
        data: the feature table of the episodes it flies.
        aspect_deg: [N, K] of ``data``: each view's aspect [deg] (the store's yaw minus heading).
        orders: int64 [B, K], the best order per aspect bin (:func:`best_fixed_order` with
            ``groups = aspect_bins_of_episodes(...)`` on the policy's training data).
        count_policy: whose per-episode view counts to take (V-QF: equal views).
    """

    name = "pose-aware"

    def __init__(self, data: FeatureSet, aspect_deg: np.ndarray, orders: np.ndarray,
                 count_policy: FeaturePolicy) -> None:
        super().__init__(data)
        self.aspect_deg = np.asarray(aspect_deg, dtype=np.float64)
        if self.aspect_deg.shape != (data.target_count, data.view_count):
            raise ConfigError(f"aspect_deg must be [N, K] = {(data.target_count, data.view_count)} "
                              f"(got {self.aspect_deg.shape})")
        self.orders, self.count_policy = np.asarray(orders, dtype=np.int64), count_policy

    def select_views(self, targets, rotations, rng=None) -> ViewSequences:
        bins = aspect_bins_of_episodes(self.aspect_deg, targets, rotations, self.orders.shape[0])
        counts = self.count_policy.select_views(targets, rotations, rng).counts
        return padded(self.orders[bins], counts)
