"""Which side to scan next: the View-Q Function's MDP as a Gymnasium environment (paper, Sec. III-C).

One episode is one target. The vehicle has its first view (slot 0, the first contact, at 0 rad);
it then captures more views, one per step, until it chooses STOP. A frozen classifier predicts the
class from the captured views after every capture. Two implementations share these rules:

- :class:`ViewSelectionEnv`, a ``gymnasium.Env`` (registered as ``learn/ViewSelection-v0`` by
  ``import learn``), one episode at a time, numpy observations;
- :class:`learn.rl.rollouts.VectorViewSelectionEnv`, B episodes at once on torch tensors (CPU or CUDA), with one
  batched classifier call per step and automatic reset: the DQN trains on it.

**Episodes.** A feature table holds, for each of N targets, the frozen encoder's features of its K
physical views and their angles (``learn.classifiers.export_features``). An episode draws a target n and a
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

**Time limit.** Registered with ``max_episode_steps`` = :data:`MAX_EPISODE_STEPS`: ``gymnasium.make``
wraps the environment in ``TimeLimit``, which truncates an episode of revisits (a policy that never
stops). Actions must be integers (Python or numpy); anything else is refused.

**Action mask.** ``info["action_mask"]``: int8 [K + 1], 1 where the action is allowed (a slot not
yet captured, and STOP), 0 elsewhere; all 0 once the episode has ended.

**Rendering.** ``render_mode="rgb_array"``: ``render()`` returns uint8 [H, W, 3], the K slots on a
ring around the target (slot 0, the first contact, at the bottom, angles counter-clockwise):
captured slots filled (:data:`TAKEN_RGB`), the others dim (:data:`OPEN_RGB`), the target green
while the prediction is right, red while it is wrong.

**Observation** (Gymnasium, ``spaces.Dict``): ``features`` float32 [K, F] (rows in capture order,
zero padded), ``angles_rad`` float32 [K] (capture order, zero padded), ``slots`` int64 [K] (slots
in capture order, -1 padded), ``visited`` int8 [K] (by slot) and ``count`` (views captured, 1..K).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from sonarsim.core.errors import ConfigError
from learn.classifiers.features import FeatureSet
from learn.classifiers.frozen import FrozenClassifier
from learn.rl.registration import ENV_ID, MAX_EPISODE_STEPS
from learn.rl.rollouts import ViewReward

__all__ = ["ENV_ID", "MAX_EPISODE_STEPS", "ViewSelectionEnv"]

# ENV_ID (registered by ``learn.rl.registration``): ``gymnasium.make(ENV_ID)`` plays the shipped classifier's
# test split, ``gymnasium.make(ENV_ID, data=..., classifier=...)`` any other; MAX_EPISODE_STEPS its time limit.
RENDER_SIZE_PX = 128
"""Side of the ``rgb_array`` image [px]."""
TAKEN_RGB = (255, 200, 60)
"""Colour of a captured slot (the gold palette's highlight)."""
OPEN_RGB = (70, 70, 90)
"""Colour of a slot not yet captured."""

_TWO_PI = 2.0 * math.pi


# ---------------------------------------------------------------------------------------------
# The Gymnasium environment
# ---------------------------------------------------------------------------------------------


class ViewSelectionEnv(gym.Env):
    """One target per episode: capture views until STOP (rules in the module docstring).

    Args:
        data: a :class:`FeatureSet` or a feature table dict (``load_feature_table``); None (with
            ``classifier`` None): the shipped GMVATR + AVG test split (:mod:`learn.rl.shipped`).
        classifier: the frozen classifier: an object with ``predict_proba(features [n, F],
            angles_rad [n]) -> [C]`` (e.g. :class:`learn.classifiers.frozen.FrozenClassifier`) or with
            ``classify_features`` (see :class:`learn.classifiers.frozen.FrozenClassifier`); None: the shipped one.
        reward: reward values.
        all_rotations: every physical view may be the first contact (False: only view 0).
        render_mode: None, or ``"rgb_array"`` (``render()`` draws the slots taken).

    ``reset(seed=..., options={"target": n, "rotation": r})`` fixes the episode; without options
    both are drawn from the environment's generator. ``info`` holds ``target``, ``rotation``,
    ``label``, ``prediction``, ``correct``, ``probs``, ``first_correct_step`` (k_FCC, or -1) and
    ``action_mask`` (int8 [K + 1], 1 = allowed).
    """

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(self, data: FeatureSet | Mapping[str, Any] | None = None, classifier: Any = None, *,
                 reward: ViewReward = ViewReward(), all_rotations: bool = True, render_mode: str | None = None) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ConfigError(f"ViewSelectionEnv render_mode must be None or 'rgb_array' (got {render_mode!r})")
        if (data is None) != (classifier is None):
            raise ConfigError("ViewSelectionEnv: give both data and classifier, or neither (the shipped gmvatr-avg)")
        if data is None:
            from learn.rl.shipped import shipped_environment_inputs

            data, classifier = shipped_environment_inputs()
        self.render_mode = render_mode
        self.data = data if isinstance(data, FeatureSet) else FeatureSet.from_table(data)
        if hasattr(classifier, "predict_proba"):
            self._predict: Callable[[np.ndarray, np.ndarray], np.ndarray] = classifier.predict_proba
        else:
            self._predict = FrozenClassifier(classifier, "cpu").predict_proba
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

    def action_mask(self) -> np.ndarray:
        """int8 [K + 1]: 1 for the slots not yet captured and STOP, 0 elsewhere (all 0 once done)."""
        mask = np.zeros(self.view_count + 1, np.int8)
        if not self._done:
            mask[:] = 1
            mask[self._slots] = 0
        return mask

    def _info(self) -> dict[str, Any]:
        prediction = int(np.argmax(self._probs))
        return {"target": self._target, "rotation": self._rotation, "label": self._label,
                "prediction": prediction, "correct": prediction == self._label, "probs": self._probs.copy(),
                "first_correct_step": self._first_correct_step, "action_mask": self.action_mask()}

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
        if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
            raise ConfigError(f"action must be an integer 0..{self.view_count} (K = STOP), got {action!r} "
                              f"of type {type(action).__name__}")
        action = int(action)
        if not 0 <= action <= self.view_count:
            raise ConfigError(f"action {action} outside 0..{self.view_count} (K = STOP)")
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


    def render(self) -> np.ndarray | None:
        """The slots taken, as uint8 [RENDER_SIZE_PX, RENDER_SIZE_PX, 3] (``render_mode="rgb_array"``), else None."""
        if self.render_mode != "rgb_array":
            return None
        size = RENDER_SIZE_PX
        image = np.full((size, size, 3), 16, np.uint8)
        rows, cols = np.mgrid[0:size, 0:size].astype(np.float32) + 0.5
        right = bool(self._probs.size) and int(np.argmax(self._probs)) == self._label
        _disc(image, rows, cols, (size / 2, size / 2), size * 0.12, (60, 200, 90) if right else (220, 60, 60))
        taken = set(self._slots)
        for slot in range(self.view_count):
            row, col = slot_centre_px(slot, self.view_count, size)
            _disc(image, rows, cols, (row, col), size * 0.07, TAKEN_RGB if slot in taken else OPEN_RGB)
        return image


def slot_centre_px(slot: int, view_count: int, size_px: int = RENDER_SIZE_PX) -> tuple[float, float]:
    """(row, column) [px] of slot ``slot``'s disc in :meth:`ViewSelectionEnv.render`'s image: on a ring of
    radius 0.38 size, slot 0 at the bottom, angle 2 pi slot / K counter-clockwise."""
    angle = _TWO_PI * slot / view_count
    radius = 0.38 * size_px
    return size_px / 2 + radius * math.cos(angle), size_px / 2 + radius * math.sin(angle)


def _disc(image: np.ndarray, rows: np.ndarray, cols: np.ndarray, centre: tuple[float, float], radius: float,
          rgb: tuple[int, int, int]) -> None:
    image[(rows - centre[0]) ** 2 + (cols - centre[1]) ** 2 <= radius**2] = rgb
