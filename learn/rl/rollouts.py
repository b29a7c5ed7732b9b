"""Rollouts of the V-QF MDP on torch tensors: the vector environment, fixed episode lists, metrics.

:class:`VectorViewSelectionEnv` steps B episodes at once (CPU or CUDA) with one batched classifier
call per step and automatic reset: the DQN trains on it. :func:`run_episodes` plays fixed episode
lists with any action chooser, :func:`episode_metrics` scores them. The rules (reward, actions,
episodes) are in :mod:`learn.rl.env`'s docstring; :class:`ViewReward` holds the reward's values.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch

from sonarsim.core.errors import ConfigError
from learn.classifiers.features import DeviceFeatures, FeatureSet
from learn.classifiers.frozen import as_frozen_classifier

__all__ = ["ActionChooser", "EpisodeOutcome", "VectorStep", "VectorViewSelectionEnv", "ViewReward", "episode_metrics",
           "run_episodes", "sequence_actions"]


@dataclass(frozen=True)
class ViewReward:
    """The reward of the V-QF MDP (rules in :mod:`learn.rl.env`); defaults are the paper's values."""

    correct: float = 10.0
    """STOP with the right prediction (paper: +10)"""
    wrong: float = -10.0
    """STOP with a wrong prediction (paper: -10)"""
    extra_view: float = -1.0
    """each view captured after the first correct classification (paper: -1)"""
    revisit: float = -1.0
    """choosing a slot already captured, a no-op (ours; the masked DQN never does it)"""


class VectorStep(NamedTuple):
    """What :meth:`VectorViewSelectionEnv.step` returns, per environment (before any auto-reset)."""

    reward: torch.Tensor
    """float32 [B], this step's reward"""
    done: torch.Tensor
    """bool [B], the episode ended at this step (STOP or all K views)"""
    next_slots: torch.Tensor
    """int64 [B, K], captured slots after the step, capture order, -1 padded"""
    next_count: torch.Tensor
    """int64 [B], views captured after the step"""
    next_probs: torch.Tensor
    """float32 [B, C], classifier probabilities on the captured set after the step"""
    correct: torch.Tensor
    """bool [B], the prediction after the step is right"""
    prediction: torch.Tensor
    """int64 [B], the predicted class after the step"""
    episode_return: torch.Tensor
    """float32 [B], the episode's return up to and including this step"""


class VectorViewSelectionEnv:
    """B view-selection episodes at once on torch tensors (rules in the module docstring).

    Episodes are drawn uniformly from all (target, rotation) pairs unless :meth:`reset` is given
    them. With ``auto_reset`` a finished episode is replaced at once by a new draw (its last
    transition is in the :class:`VectorStep`); without it, finished episodes stay finished and
    ignore further actions (reward 0), which is how fixed episode lists are evaluated.

    Args:
        data: the split's features (a :class:`FeatureSet` is put on ``device``).
        classifier: the frozen classifier (see :class:`learn.classifiers.frozen.FrozenClassifier`).
        env_count: B.
        device: cpu or cuda.
        reward: reward values.
        all_rotations: every physical view may be the first contact (False: only view 0).
        auto_reset: start a new episode where one ends.
        seed: seeds the episode draws.

    Attributes (current state, all [B] unless noted):
        target, rotation: int64, the episode.
        slots: int64 [B, K], captured slots in capture order, -1 padded; count: int64 views.
        visited: bool [B, K] by slot; probs: float32 [B, C]; correct: bool; active: bool.
    """

    def __init__(self, data: FeatureSet | DeviceFeatures, classifier: Any, *, env_count: int,
                 device: torch.device | str = "cpu", reward: ViewReward = ViewReward(),
                 all_rotations: bool = True, auto_reset: bool = True, seed: int = 0) -> None:
        if env_count < 1:
            raise ConfigError(f"env_count must be >= 1 (got {env_count})")
        self.device = torch.device(device)
        self.data = data if isinstance(data, DeviceFeatures) else DeviceFeatures(data, self.device)
        self.classify = as_frozen_classifier(classifier, self.device)
        self.reward = reward
        self.env_count = env_count
        self.view_count = self.data.view_count
        self.all_rotations = all_rotations
        self.auto_reset = auto_reset
        self.generator = torch.Generator(device=self.device)
        self.generator.manual_seed(seed)
        shape, device = (env_count,), self.device
        self.target = torch.zeros(shape, dtype=torch.long, device=device)
        self.rotation = torch.zeros(shape, dtype=torch.long, device=device)
        self.slots = torch.full((env_count, self.view_count), -1, dtype=torch.long, device=device)
        self.count = torch.ones(shape, dtype=torch.long, device=device)
        self.visited = torch.zeros(env_count, self.view_count, dtype=torch.bool, device=device)
        self.probs = torch.zeros(env_count, 1, device=device)
        self.correct = torch.zeros(shape, dtype=torch.bool, device=device)
        self.fcc_seen = torch.zeros(shape, dtype=torch.bool, device=device)
        """a correct prediction has occurred in this episode (k_FCC is behind us)"""
        self.episode_return = torch.zeros(shape, device=device)
        self.active = torch.zeros(shape, dtype=torch.bool, device=device)

    def reset(self, targets: torch.Tensor | np.ndarray | None = None,
              rotations: torch.Tensor | np.ndarray | None = None) -> None:
        """Start B episodes: the given (target, rotation) pairs, or random draws."""
        everything = torch.ones(self.env_count, dtype=torch.bool, device=self.device)
        if targets is not None:
            targets = self._long(targets)
            rotations = torch.zeros_like(targets) if rotations is None else self._long(rotations)
            if targets.shape[0] != self.env_count or rotations.shape[0] != self.env_count:
                raise ConfigError(f"reset needs {self.env_count} targets and rotations (got "
                                  f"{targets.shape[0]} and {rotations.shape[0]})")
        self._begin(everything, targets, rotations)

    def _long(self, values: torch.Tensor | np.ndarray) -> torch.Tensor:
        values = values if torch.is_tensor(values) else torch.from_numpy(np.asarray(values, dtype=np.int64))
        return values.to(self.device, torch.long).reshape(-1)

    def _draw(self, count: int) -> tuple[torch.Tensor, torch.Tensor]:
        targets = torch.randint(self.data.target_count, (count,), device=self.device, generator=self.generator)
        if not self.all_rotations:
            return targets, torch.zeros_like(targets)
        rotations = torch.randint(self.view_count, (count,), device=self.device, generator=self.generator)
        return targets, rotations

    def _begin(self, starting: torch.Tensor, targets: torch.Tensor | None = None,
               rotations: torch.Tensor | None = None) -> None:
        """New episodes where ``starting`` [B] is set: slot 0 captured, first prediction made."""
        index = torch.nonzero(starting).squeeze(1)
        if index.numel() == 0:
            return
        if targets is None:
            targets, rotations = self._draw(index.numel())
        else:
            targets, rotations = targets[index], rotations[index]
        self.target[index] = targets
        self.rotation[index] = rotations
        slots = torch.full((index.numel(), self.view_count), -1, dtype=torch.long, device=self.device)
        slots[:, 0] = 0
        self.slots[index] = slots
        self.count[index] = 1
        self.visited[index] = False
        self.visited[index, 0] = True
        probs = self._classify(targets, rotations, slots)
        if self.probs.shape[1] != probs.shape[1]:
            self.probs = torch.zeros(self.env_count, probs.shape[1], device=self.device)
        self.probs[index] = probs
        correct = probs.argmax(1) == self.data.classes[targets]
        self.correct[index] = correct
        self.fcc_seen[index] = correct
        self.episode_return[index] = 0.0
        self.active[index] = True

    def _classify(self, targets: torch.Tensor, rotations: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
        features, angles, batch = self.data.gather_nodes(targets, rotations, slots)
        return self.classify(features, angles, batch, slots.shape[0])

    def step(self, actions: torch.Tensor) -> VectorStep:
        """Apply one action per environment.

        Args:
            actions: int [B], slot a < K to capture or K for STOP (ignored where not active).

        Returns:
            The transition of every environment; where ``done``, auto-reset (if on) has already
            started the next episode in the state attributes.
        """
        view_count, reward_values = self.view_count, self.reward
        actions = actions.to(self.device, torch.long)
        active = self.active
        stop = active & (actions == view_count)
        slot = actions.clamp(0, view_count - 1)
        capture = active & (actions >= 0) & (actions < view_count)
        revisit = capture & self.visited.gather(1, slot[:, None]).squeeze(1)
        new = capture & ~revisit
        reward = torch.zeros(self.env_count, device=self.device)
        reward = torch.where(revisit, reward + reward_values.revisit, reward)
        # -1 for a view taken when the classifier was already right earlier in the episode.
        reward = torch.where(new & self.fcc_seen, reward + reward_values.extra_view, reward)

        position = self.count.clamp(max=view_count - 1)[:, None]
        written = torch.where(new[:, None], slot[:, None], self.slots.gather(1, position))
        self.slots.scatter_(1, position, written)
        self.visited |= new[:, None] & torch.nn.functional.one_hot(slot, view_count).bool()
        self.count += new.long()
        # Only sets that changed are re-classified into the state, so a prediction never changes
        # without a capture (GPU scatter sums need not be bitwise reproducible).
        probs = self._classify(self.target, self.rotation, self.slots)
        self.probs = torch.where(new[:, None], probs, self.probs)
        prediction = self.probs.argmax(1)
        self.correct = prediction == self.data.classes[self.target]
        self.fcc_seen |= new & self.correct

        done = stop | (new & (self.count == view_count))
        terminal = torch.where(self.correct, reward_values.correct, reward_values.wrong)
        reward = torch.where(done, reward + terminal, reward)
        self.episode_return += reward
        result = VectorStep(reward, done, self.slots.clone(), self.count.clone(), self.probs.clone(),
                            self.correct.clone(), prediction, self.episode_return.clone())
        if self.auto_reset:
            self._begin(done)
        else:
            self.active = active & ~done
        return result


# ---------------------------------------------------------------------------------------------
# Fixed episode lists: rollouts and their metrics
# ---------------------------------------------------------------------------------------------


class EpisodeOutcome(NamedTuple):
    """Finished episodes (numpy), as from :func:`run_episodes`."""

    targets: np.ndarray
    """int64 [E]"""
    rotations: np.ndarray
    """int64 [E]"""
    slots: np.ndarray
    """int64 [E, K], slots captured in capture order, -1 padded"""
    views: np.ndarray
    """int64 [E], views captured (1..K)"""
    episode_return: np.ndarray
    """float32 [E], undiscounted return"""
    correct: np.ndarray
    """bool [E], prediction right at the end"""
    prediction: np.ndarray
    """int64 [E], predicted class at the end"""
    labels: np.ndarray
    """int64 [E], true class"""


ActionChooser = Callable[[VectorViewSelectionEnv, torch.Tensor], torch.Tensor]
"""``choose(env, episodes)``: given the environments' current state and the index [B] of each
environment's episode in the whole list, the action [B] of each."""


def sequence_actions(slots: torch.Tensor | np.ndarray, counts: torch.Tensor | np.ndarray,
                     device: torch.device | str = "cpu") -> ActionChooser:
    """Actions that replay fixed view sequences (slot 0 first) and STOP after ``counts`` views.

    Args:
        slots: int [E, K], each episode's slots in capture order (-1 padded, slot 0 first).
        counts: int [E], views to take in total (1..K).
        device: the environments' device.
    """
    slots = torch.as_tensor(np.asarray(slots), dtype=torch.long, device=device)
    counts = torch.as_tensor(np.asarray(counts), dtype=torch.long, device=device)

    def choose(env: VectorViewSelectionEnv, episodes: torch.Tensor) -> torch.Tensor:
        view_count = env.view_count
        position = env.count.clamp(max=view_count - 1)[:, None]
        following = slots[episodes].gather(1, position).squeeze(1)
        return torch.where(env.count < counts[episodes], following, torch.full_like(following, view_count))

    return choose


def run_episodes(data: FeatureSet | DeviceFeatures, classifier: Any, targets: np.ndarray, rotations: np.ndarray,
                 choose: ActionChooser, *, device: torch.device | str = "cpu", reward: ViewReward = ViewReward(),
                 chunk_size: int = 16384) -> EpisodeOutcome:
    """Play fixed episodes to the end with a batched action chooser.

    Args:
        data: the split's features.
        classifier: the frozen classifier.
        targets: int [E].
        rotations: int [E].
        choose: ``choose(env, episodes)`` returns the actions [B] of the environments of one
            chunk; ``episodes`` [B] indexes the chunk's episodes in the whole list.
        device: where to run.
        reward: reward values.
        chunk_size: episodes played at once.

    Returns:
        Every episode's outcome, in the given order.

    Raises:
        RuntimeError: an episode did not end within 4 K steps (a chooser repeating visited slots).
    """
    device = torch.device(device)
    features = data if isinstance(data, DeviceFeatures) else DeviceFeatures(data, device)
    batch_classifier = as_frozen_classifier(classifier, device)
    targets, rotations = np.asarray(targets, np.int64), np.asarray(rotations, np.int64)
    parts: list[tuple[np.ndarray, ...]] = []
    for start in range(0, targets.size, chunk_size):
        chunk = slice(start, min(start + chunk_size, targets.size))
        env = VectorViewSelectionEnv(features, batch_classifier, env_count=chunk.stop - chunk.start, device=device,
                                     reward=reward, auto_reset=False)
        env.reset(targets[chunk], rotations[chunk])
        episodes = torch.arange(chunk.start, chunk.stop, device=device)
        slots, views = env.slots.clone(), env.count.clone()
        episode_return = torch.zeros(env.env_count, device=device)
        correct = torch.zeros(env.env_count, dtype=torch.bool, device=device)
        prediction = torch.zeros(env.env_count, dtype=torch.long, device=device)
        for _ in range(4 * features.view_count):
            if not bool(env.active.any()):
                break
            was_active = env.active.clone()
            step = env.step(choose(env, episodes))
            ended = was_active & step.done
            slots = torch.where(ended[:, None], step.next_slots, slots)
            views = torch.where(ended, step.next_count, views)
            episode_return = torch.where(ended, step.episode_return, episode_return)
            correct = torch.where(ended, step.correct, correct)
            prediction = torch.where(ended, step.prediction, prediction)
        if bool(env.active.any()):
            raise RuntimeError(f"episodes did not end within {4 * features.view_count} steps: the action "
                               "chooser repeats captured slots")
        parts.append(tuple(t.cpu().numpy() for t in (slots, views, episode_return, correct, prediction)))
    slots, views, episode_return, correct, prediction = (np.concatenate(column) for column in zip(*parts))
    labels = features.classes.cpu().numpy()[targets]
    return EpisodeOutcome(targets, rotations, slots.astype(np.int64), views.astype(np.int64),
                          episode_return.astype(np.float32), correct.astype(bool), prediction.astype(np.int64),
                          labels)


def episode_metrics(outcome: EpisodeOutcome, class_count: int | None = None) -> dict[str, Any]:
    """Accuracy, macro recall, average views and mean reward of finished episodes.

    Args:
        outcome: the episodes.
        class_count: C (None: the largest class seen + 1; macro recall only counts classes that
            occur, so this changes nothing but the confusion matrix's size).

    Returns:
        ``accuracy``, ``macro_recall`` (mean recall over classes present), ``average_views``,
        ``mean_reward`` (undiscounted return), ``episode_count``, and
        ``correct_within_views``: list over budgets b = 1..K of the fraction of episodes that are
        right and used at most b views.
    """
    from learn.classifiers.evaluate import confusion_matrix, macro_recall

    if class_count is None:
        class_count = int(max(outcome.labels.max(initial=0), outcome.prediction.max(initial=0))) + 1
    confusion = confusion_matrix(outcome.labels, outcome.prediction, class_count)
    view_count = outcome.slots.shape[1]
    within = [float(np.mean(outcome.correct & (outcome.views <= budget))) for budget in range(1, view_count + 1)]
    return {
        "accuracy": float(np.mean(outcome.correct)),
        "macro_recall": macro_recall(confusion),
        "average_views": float(np.mean(outcome.views)),
        "mean_reward": float(np.mean(outcome.episode_return)),
        "episode_count": int(outcome.views.size),
        "correct_within_views": within,
    }
