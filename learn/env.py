"""Which side to scan next: the View-Q Function's MDP as a Gymnasium environment (paper, Sec. III-C).

One episode is one target. The vehicle has its first view (slot 0, the first contact, at 0 rad);
it then captures more views, one per step, until it chooses STOP. A frozen classifier predicts the
class from the captured views after every capture. Two implementations share these rules:

- :class:`ViewSelectionEnv`, a ``gymnasium.Env`` (registered as ``learn/ViewSelection-v0`` by
  ``import learn``), one episode at a time, numpy observations;
- :class:`VectorViewSelectionEnv`, B episodes at once on torch tensors (CPU or CUDA), with one
  batched classifier call per step and automatic reset: the DQN trains on it.

**Episodes.** A feature table holds, for each of N targets, the frozen encoder's features of its K
physical views and their angles (``learn.export_features``). An episode draws a target n and a
rotation r (physical view r is the first contact; with ``all_rotations`` every one of the K can
be, so N targets give N*K episodes). Slots are relabelled so that slot 0 is the first contact:
slot s is physical view ``(r + s) mod K``, at ``(angles_rad[n, (r+s) % K] - angles_rad[n, r]) mod
2 pi`` [rad] from it. The classifier always gets the captured views in capture order with these
angles.

**Actions.** ``Discrete(K + 1)``: action a < K captures slot a (angle offset 2 pi a / K from the
first contact), action K is STOP.

**Reward** (paper: +10 if the prediction is right, -10 if wrong, -1 for every view after the first
correct classification). Let k_FCC be the step at which the prediction is first right, step 0
being the first view alone (so k_FCC = 0 when the first view already suffices).

- The first view is given and costs nothing.
- Capturing a new slot at step k gives ``extra_view`` (-1) if k > k_FCC, i.e. if the classifier
  was already right at some earlier step, else 0. Then the classifier predicts on the new set.
- STOP gives ``correct`` (+10) if the current prediction is right, else ``wrong`` (-10), and ends
  the episode (termination; there is no truncation).
- Capturing the K-th view also ends the episode: that step's reward then includes the STOP
  reward, applied automatically.
- Choosing a slot already captured is a no-op that gives ``revisit`` (-1) and leaves the state
  unchanged (the paper does not say; our choice). The DQN masks captured slots, so it never
  chooses one: the paper did not mask, which is one of our improvements.

With a classifier that is right only once slot 3 is in the set: [3, STOP] gives 0 + 10 = 10,
[1, 3, 5, STOP] gives 0 + 0 - 1 + 10 = 9, [STOP] gives -10, and [1, 2, 3, 4, 5] (the fifth capture
ends the episode) gives 0 + 0 + 0 - 1 + (-1 + 10) = 8.

**Observation** (Gymnasium, ``spaces.Dict``): ``features`` float32 [K, F] (rows in capture order,
zero padded), ``angles_rad`` float32 [K] (capture order, zero padded), ``slots`` int64 [K] (slots
in capture order, -1 padded), ``visited`` int8 [K] (by slot) and ``count`` (views captured, 1..K).
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces

from .errors import ConfigError, DatasetError

__all__ = [
    "ENV_ID",
    "BatchClassifier",
    "DeviceFeatures",
    "EpisodeOutcome",
    "FeatureSet",
    "VectorStep",
    "VectorViewSelectionEnv",
    "ViewReward",
    "ViewSelectionEnv",
    "all_episodes",
    "episode_metrics",
    "run_episodes",
    "sample_episodes",
    "sequence_actions",
    "visited_from_slots",
]

ENV_ID = "learn/ViewSelection-v0"
"""Gymnasium id of :class:`ViewSelectionEnv` (registered by ``learn/__init__.py``): ``gymnasium.make(ENV_ID)``
plays the shipped classifier's test split, ``gymnasium.make(ENV_ID, data=..., classifier=...)`` any other."""

_TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class ViewReward:
    """The reward of the V-QF MDP (module docstring); defaults are the paper's values."""

    correct: float = 10.0
    """STOP with the right prediction (paper: +10)"""
    wrong: float = -10.0
    """STOP with a wrong prediction (paper: -10)"""
    extra_view: float = -1.0
    """each view captured after the first correct classification (paper: -1)"""
    revisit: float = -1.0
    """choosing a slot already captured, a no-op (ours; the masked DQN never does it)"""


# ---------------------------------------------------------------------------------------------
# Data: per-target features of every physical view
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class FeatureSet:
    """Frozen-encoder features of every view of every target of one split.

    Args:
        features: float32 [N, K, F], physical view k of target n (any float dtype is converted).
        angles_rad: float32 [N, K], view k's angle from the target's view 0 [rad].
        classes: int64 [N], true class.
        class_names: class names in label order (may be empty).
        info: JSON-ready provenance (source file, split, classifier sha256, ...).
    """

    features: np.ndarray
    angles_rad: np.ndarray
    classes: np.ndarray
    class_names: tuple[str, ...] = ()
    info: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        features = np.asarray(self.features, dtype=np.float32)
        angles = np.asarray(self.angles_rad, dtype=np.float32)
        classes = np.asarray(self.classes, dtype=np.int64)
        if features.ndim != 3 or features.shape[0] < 1 or features.shape[1] < 2:
            raise DatasetError(f"features must be [N, K, F] with N >= 1 and K >= 2 (got {features.shape})")
        if angles.shape != features.shape[:2]:
            raise DatasetError(f"angles_rad must be [N, K] = {features.shape[:2]} (got {angles.shape})")
        if classes.shape != features.shape[:1]:
            raise DatasetError(f"classes must be [N] = ({features.shape[0]},) (got {classes.shape})")
        if not np.isfinite(features).all():
            raise DatasetError("features contain NaN or infinite values")
        if classes.min() < 0:
            raise DatasetError(f"classes must be >= 0 (got {classes.min()})")
        object.__setattr__(self, "features", features)
        object.__setattr__(self, "angles_rad", angles)
        object.__setattr__(self, "classes", classes)
        object.__setattr__(self, "class_names", tuple(str(name) for name in self.class_names))
        object.__setattr__(self, "info", dict(self.info))

    @property
    def target_count(self) -> int:
        """N."""
        return int(self.features.shape[0])

    @property
    def view_count(self) -> int:
        """K."""
        return int(self.features.shape[1])

    @property
    def feature_dim(self) -> int:
        """F."""
        return int(self.features.shape[2])

    @classmethod
    def from_table(cls, table: Mapping[str, Any], *, source: str | None = None) -> FeatureSet:
        """From a table as returned by :func:`learn.export_features.load_feature_table`.

        Raises:
            DatasetError: the table has no ``features`` (exported with ``--no-features``).
        """
        if "features" not in table:
            where = f" {source}" if source else ""
            raise DatasetError(f"feature table{where} has no per-view features; export it without --no-features")
        info = {key: table[key] for key in ("split", "model_kind", "checkpoint_sha256") if key in table}
        if source is not None:
            info["source"] = source
        return cls(table["features"], table["angles_rad"], table["classes"],
                   tuple(table.get("class_names", ())), info)

    @classmethod
    def load(cls, path: str | Path) -> FeatureSet:
        """Read a feature table ``.npz`` written by ``python -m learn export-features``."""
        from .checkpoint import file_sha256
        from .export_features import load_feature_table

        table = load_feature_table(path)
        data = cls.from_table(table, source=str(path))
        data.info["file_sha256"] = file_sha256(path)
        return data

    @classmethod
    def from_store(cls, classifier_checkpoint: str | Path, store: str | Path, split: str, *,
                   device: torch.device | str = "cpu", batch_size: int = 64, progress: bool = False) -> FeatureSet:
        """Encode one split of a dataset store with a classifier's (frozen) encoder.

        Args:
            classifier_checkpoint: the classifier's weights (.pt) or sidecar.
            store: dataset store directory.
            split: ``train``, ``val``, ``test`` or ``all``.
            device: where to run the encoder.
            batch_size: targets per encoder batch.
            progress: show a progress bar.
        """
        from .checkpoint import load_checkpoint
        from .data import ViewStackDataset
        from .evaluate import encode_dataset

        loaded = load_checkpoint(classifier_checkpoint, device=device)
        config = loaded.model.config
        dataset = ViewStackDataset(store, split, volume_bin_edges_m3=config.volume_bin_edges_m3,
                                   aspect_bin_count=config.aspect_bins)
        if dataset.info.view_count != config.view_count:
            raise ConfigError(f"store {store} has {dataset.info.view_count} views, the classifier expects "
                              f"{config.view_count}")
        encoded = encode_dataset(loaded.model, dataset, device=torch.device(device), batch_size=batch_size,
                                 progress=progress)
        info = {"source": str(store), "split": split, "model_kind": config.kind.value,
                "checkpoint_sha256": str(loaded.sidecar.get("weights_sha256"))}
        return cls(encoded.features.numpy(), encoded.angles_rad.numpy(), encoded.labels.numpy(),
                   dataset.info.class_names, info)

    def slot_views(self, target: int, rotation: int) -> tuple[np.ndarray, np.ndarray]:
        """The K views of one episode, by slot.

        Args:
            target: row n.
            rotation: r, the physical view that is the first contact.

        Returns:
            features: float32 [K, F], row s = physical view (r + s) mod K.
            angles_rad: float32 [K], slot s's angle from the first contact, in [0, 2 pi) [rad].
        """
        physical = (rotation + np.arange(self.view_count)) % self.view_count
        angles = np.mod(self.angles_rad[target, physical].astype(np.float64)
                        - float(self.angles_rad[target, rotation]), _TWO_PI)
        return self.features[target, physical], angles.astype(np.float32)


def all_episodes(data: FeatureSet, *, all_rotations: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Every (target, rotation) episode of a split: int64 targets [E] and rotations [E].

    With ``all_rotations`` E = N*K (target-major); otherwise E = N, all rotation 0.
    """
    rotation_count = data.view_count if all_rotations else 1
    targets = np.repeat(np.arange(data.target_count, dtype=np.int64), rotation_count)
    rotations = np.tile(np.arange(rotation_count, dtype=np.int64), data.target_count)
    return targets, rotations


def sample_episodes(data: FeatureSet, episode_count: int, rng: np.random.Generator, *,
                    all_rotations: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """A seeded sample, without replacement, of ``episode_count`` (target, rotation) episodes."""
    targets, rotations = all_episodes(data, all_rotations=all_rotations)
    if episode_count >= targets.size:
        return targets, rotations
    chosen = np.sort(rng.choice(targets.size, size=episode_count, replace=False))
    return targets[chosen], rotations[chosen]


# ---------------------------------------------------------------------------------------------
# The frozen classifier, batched on one device
# ---------------------------------------------------------------------------------------------


class BatchClassifier:
    """A frozen classifier called on flat batches of view sets, on one device.

    Accepts a :class:`learn.frozen.FrozenClassifier`, a :class:`learn.models.MultiViewClassifier`
    or any object with ``classify_features(features [V, F], angles_rad [V], batch [V], graph_count)
    -> logits [G, C]`` (test stubs). A model on another device is copied, not moved.

    Args:
        classifier: the classifier.
        device: where to run it.
    """

    def __init__(self, classifier: Any, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        model = getattr(classifier, "model", classifier)
        if not hasattr(model, "classify_features"):
            raise ConfigError(f"classifier {type(classifier).__name__} has no classify_features(features, "
                              "angles_rad, batch, graph_count)")
        if isinstance(model, torch.nn.Module):
            parameter = next(iter(model.parameters()), None)
            if parameter is not None and parameter.device != self.device:
                model = copy.deepcopy(model).to(self.device)
            model.eval()
            for parameter in model.parameters():
                parameter.requires_grad_(False)
        self.model = model

    @torch.no_grad()
    def __call__(self, features: torch.Tensor, angles_rad: torch.Tensor, batch: torch.Tensor,
                 graph_count: int) -> torch.Tensor:
        """Class probabilities.

        Args:
            features: float32 [V, F]; each set's rows contiguous, in capture order.
            angles_rad: float32 [V] [rad].
            batch: int64 [V], non-decreasing set index.
            graph_count: G.

        Returns:
            float32 [G, C].
        """
        logits = self.model.classify_features(features, angles_rad, batch, graph_count)
        return torch.softmax(logits.float(), dim=-1)

    def predict_proba(self, features: np.ndarray, angles_rad: np.ndarray) -> np.ndarray:
        """Probabilities float32 [C] of one view set (features [n, F], angles [n], capture order)."""
        x = torch.as_tensor(np.asarray(features), dtype=torch.float32, device=self.device)
        angles = torch.as_tensor(np.asarray(angles_rad), dtype=torch.float32, device=self.device)
        batch = torch.zeros(x.shape[0], dtype=torch.long, device=self.device)
        return self(x, angles, batch, 1)[0].cpu().numpy()


def as_batch_classifier(classifier: Any, device: torch.device | str) -> BatchClassifier:
    """``classifier`` itself if it is a :class:`BatchClassifier` on ``device``, else a wrapper."""
    if isinstance(classifier, BatchClassifier) and classifier.device == torch.device(device):
        return classifier
    return BatchClassifier(getattr(classifier, "model", classifier), device)


# ---------------------------------------------------------------------------------------------
# Torch-side episode state
# ---------------------------------------------------------------------------------------------


class DeviceFeatures:
    """A :class:`FeatureSet` on a device, indexed by (target, rotation, slot).

    Attributes:
        features: float32 [N, K, F] by physical view.
        slot_angles_rad: float32 [N, K, K], [n, r, s] = angle of slot s when physical view r is
            the first contact [rad], in [0, 2 pi).
        physical_view: int64 [K, K], [r, s] = (r + s) mod K.
        classes: int64 [N].
    """

    def __init__(self, data: FeatureSet, device: torch.device | str = "cpu") -> None:
        self.device = torch.device(device)
        self.source = data
        view_count = data.view_count
        self.view_count = view_count
        slots = np.arange(view_count)
        physical = (slots[:, None] + slots[None, :]) % view_count
        angles = data.angles_rad.astype(np.float64)
        slot_angles = np.mod(angles[:, physical] - angles[:, :, None], _TWO_PI)
        self.features = torch.as_tensor(data.features, dtype=torch.float32, device=self.device)
        self.slot_angles_rad = torch.as_tensor(slot_angles, dtype=torch.float32, device=self.device)
        self.physical_view = torch.as_tensor(physical, dtype=torch.long, device=self.device)
        self.classes = torch.as_tensor(data.classes, dtype=torch.long, device=self.device)

    @property
    def target_count(self) -> int:
        return int(self.features.shape[0])

    @property
    def feature_dim(self) -> int:
        return int(self.features.shape[2])

    def gather_nodes(self, target: torch.Tensor, rotation: torch.Tensor,
                     slots: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The flat node tensors of B captured view sets, for ``classify_features`` and the Q-network.

        Args:
            target: int64 [B].
            rotation: int64 [B].
            slots: int64 [B, K], slots in capture order, -1 after the last (a prefix of each row).

        Returns:
            features: float32 [V, F], each set's rows contiguous and in capture order.
            angles_rad: float32 [V], angles from the first contact [rad].
            batch: int64 [V], the set of each row (non-decreasing).
        """
        captured = slots >= 0
        safe = slots.clamp(min=0)
        physical = self.physical_view[rotation[:, None], safe]  # [B, K]
        features = self.features[target[:, None], physical][captured]
        angles = self.slot_angles_rad[target[:, None], rotation[:, None], safe][captured]
        rows = torch.arange(slots.shape[0], device=slots.device)[:, None].expand_as(slots)
        return features, angles, rows[captured]


def visited_from_slots(slots: torch.Tensor, view_count: int) -> torch.Tensor:
    """bool [B, K] visited-by-slot mask from slots in capture order ([B, K], -1 padded)."""
    visited = torch.zeros(slots.shape[0], view_count + 1, dtype=torch.bool, device=slots.device)
    # Padding (-1) is sent to the extra column K, which is then dropped.
    index = torch.where(slots >= 0, slots, torch.full_like(slots, view_count))
    visited.scatter_(1, index, True)
    return visited[:, :view_count]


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
        classifier: the frozen classifier (see :class:`BatchClassifier`).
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
        self.classify = as_batch_classifier(classifier, self.device)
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
    batch_classifier = as_batch_classifier(classifier, device)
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
    from .evaluate import confusion_matrix, macro_recall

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


# ---------------------------------------------------------------------------------------------
# The Gymnasium environment
# ---------------------------------------------------------------------------------------------


class ViewSelectionEnv(gym.Env):
    """One target per episode: capture views until STOP (rules in the module docstring).

    Args:
        data: a :class:`FeatureSet` or a feature table dict (``load_feature_table``); None (with
            ``classifier`` None): the shipped GMVATR + AVG test split (:mod:`learn.shipped`).
        classifier: the frozen classifier: an object with ``predict_proba(features [n, F],
            angles_rad [n]) -> [C]`` (e.g. :class:`learn.frozen.FrozenClassifier`) or with
            ``classify_features`` (see :class:`BatchClassifier`); None: the shipped one.
        reward: reward values.
        all_rotations: every physical view may be the first contact (False: only view 0).
        render_mode: must be None (nothing to render).

    ``reset(seed=..., options={"target": n, "rotation": r})`` fixes the episode; without options
    both are drawn from the environment's generator. ``info`` holds ``target``, ``rotation``,
    ``label``, ``prediction``, ``correct``, ``probs`` and ``first_correct_step`` (k_FCC, or -1).
    """

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(self, data: FeatureSet | Mapping[str, Any] | None = None, classifier: Any = None, *,
                 reward: ViewReward = ViewReward(), all_rotations: bool = True, render_mode: str | None = None) -> None:
        if render_mode is not None:
            raise ConfigError(f"ViewSelectionEnv has no render modes (got {render_mode!r})")
        if (data is None) != (classifier is None):
            raise ConfigError("ViewSelectionEnv: give both data and classifier, or neither (the shipped gmvatr-avg)")
        if data is None:
            from .shipped import shipped_environment_inputs

            data, classifier = shipped_environment_inputs()
        self.render_mode = None
        self.data = data if isinstance(data, FeatureSet) else FeatureSet.from_table(data)
        if hasattr(classifier, "predict_proba"):
            self._predict: Callable[[np.ndarray, np.ndarray], np.ndarray] = classifier.predict_proba
        else:
            self._predict = BatchClassifier(classifier, "cpu").predict_proba
        self.reward = reward
        self.all_rotations = all_rotations
        view_count, feature_dim = self.data.view_count, self.data.feature_dim
        self.view_count = view_count
        low = min(float(self.data.features.min()), 0.0)  # 0 is the padding
        high = max(float(self.data.features.max()), 0.0)
        self.observation_space = spaces.Dict({
            "features": spaces.Box(low, high, shape=(view_count, feature_dim), dtype=np.float32),
            "angles_rad": spaces.Box(0.0, _TWO_PI, shape=(view_count,), dtype=np.float32),
            "slots": spaces.Box(-1, view_count - 1, shape=(view_count,), dtype=np.int64),
            "visited": spaces.MultiBinary(view_count),
            "count": spaces.Discrete(view_count + 1),
        })
        self.action_space = spaces.Discrete(view_count + 1)
        self._slot_features = np.zeros((view_count, feature_dim), np.float32)
        self._slot_angles = np.zeros(view_count, np.float32)
        self._slots: list[int] = []
        self._target = self._rotation = self._label = 0
        self._probs = np.zeros(0, np.float32)
        self._first_correct_step = -1
        self._step_index = 0
        self._done = True

    def _observation(self) -> dict[str, Any]:
        view_count, count = self.view_count, len(self._slots)
        features = np.zeros((view_count, self.data.feature_dim), np.float32)
        angles = np.zeros(view_count, np.float32)
        slots = np.full(view_count, -1, np.int64)
        visited = np.zeros(view_count, np.int8)
        features[:count] = self._slot_features[self._slots]
        angles[:count] = np.clip(self._slot_angles[self._slots], 0.0, np.float32(_TWO_PI))
        slots[:count] = self._slots
        visited[self._slots] = 1
        return {"features": features, "angles_rad": angles, "slots": slots, "visited": visited,
                "count": np.int64(count)}

    def _info(self) -> dict[str, Any]:
        prediction = int(np.argmax(self._probs))
        return {"target": self._target, "rotation": self._rotation, "label": self._label,
                "prediction": prediction, "correct": prediction == self._label, "probs": self._probs.copy(),
                "first_correct_step": self._first_correct_step}

    def _classify(self) -> bool:
        """Predict on the captured set; True if right."""
        self._probs = np.asarray(self._predict(self._slot_features[self._slots], self._slot_angles[self._slots]),
                                 dtype=np.float32).reshape(-1)
        return int(np.argmax(self._probs)) == self._label

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
        super().reset(seed=seed)
        options = options or {}
        target = options.get("target")
        rotation = options.get("rotation")
        if target is None:
            target = int(self.np_random.integers(self.data.target_count))
        if rotation is None:
            rotation = int(self.np_random.integers(self.view_count)) if self.all_rotations else 0
        if not 0 <= int(target) < self.data.target_count or not 0 <= int(rotation) < self.view_count:
            raise ConfigError(f"episode (target {target}, rotation {rotation}) outside {self.data.target_count} "
                              f"targets x {self.view_count} rotations")
        self._target, self._rotation = int(target), int(rotation)
        self._label = int(self.data.classes[self._target])
        self._slot_features, self._slot_angles = self.data.slot_views(self._target, self._rotation)
        self._slots = [0]
        self._step_index = 0
        self._first_correct_step = 0 if self._classify() else -1
        self._done = False
        return self._observation(), self._info()

    def step(self, action: int) -> tuple[dict[str, Any], float, bool, bool, dict[str, Any]]:
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        action = int(action)
        if not 0 <= action <= self.view_count:
            raise ValueError(f"action {action} outside 0..{self.view_count} (K = STOP)")
        reward, terminated = 0.0, False
        if action == self.view_count:
            terminated = True
        elif action in self._slots:
            reward = self.reward.revisit
        else:
            self._step_index += 1
            if self._first_correct_step >= 0:  # the classifier was already right: this view was not needed
                reward += self.reward.extra_view
            self._slots.append(action)
            if self._classify() and self._first_correct_step < 0:
                self._first_correct_step = self._step_index
            terminated = len(self._slots) == self.view_count
        if terminated:
            correct = int(np.argmax(self._probs)) == self._label
            reward += self.reward.correct if correct else self.reward.wrong
            self._done = True
        return self._observation(), float(reward), terminated, False, self._info()

