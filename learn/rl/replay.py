"""Experience replay for the V-QF DQN, held on the training device.

A state of the view-selection MDP is fully described by its episode (target row, first-view
rotation) and the slots captured so far in capture order: the node features and angles are looked
up in the split's :class:`learn.classifiers.features.DeviceFeatures` when a batch is sampled. So a transition takes
a few dozen bytes instead of two [K, F] feature blocks, and a million of them fit in a few tens
of megabytes of GPU memory. The frozen classifier's probabilities are stored only when the
Q-network takes them as an input (``class_count > 0``).

The buffer is a ring: once full, each new transition overwrites the oldest. Sampling is uniform
with replacement over the stored transitions.
"""

from __future__ import annotations

from typing import NamedTuple

import torch

from sonarsim.core.errors import ConfigError

__all__ = ["STORAGE_FIELDS", "ReplayBuffer", "Transitions", "stored_transitions"]


class Transitions(NamedTuple):
    """A batch of transitions (int64 / float32 / bool tensors on the buffer's device)."""

    target: torch.Tensor
    """int64 [M], target row of the episode"""
    rotation: torch.Tensor
    """int64 [M], physical view that is the first contact"""
    slots: torch.Tensor
    """int64 [M, K], captured slots before the action, capture order, -1 padded"""
    probs: torch.Tensor
    """float32 [M, C] classifier probabilities before the action (C = 0 when not stored)"""
    action: torch.Tensor
    """int64 [M], slot captured, or K for STOP"""
    reward: torch.Tensor
    """float32 [M]"""
    next_slots: torch.Tensor
    """int64 [M, K], captured slots after the action"""
    next_probs: torch.Tensor
    """float32 [M, C] after the action"""
    done: torch.Tensor
    """bool [M], the episode ended with this transition (no bootstrapping from next_*)"""
    steps: torch.Tensor
    """int64 [M], rewards summed in ``reward`` (n-step returns, :mod:`learn.rl.nstep`); the
    bootstrap from next_* is discounted by gamma^steps"""


STORAGE_FIELDS = ("_target", "_rotation", "_slots", "_probs", "_action", "_reward", "_next_slots", "_next_probs",
                  "_done", "_steps")
"""The storage tensors of :class:`ReplayBuffer`, in the order of :class:`Transitions`'s fields."""


_LOSS_DTYPES = {"_probs": torch.float32, "_reward": torch.float32, "_next_probs": torch.float32, "_done": torch.bool}
"""What the loss reads of the compactly stored fields; the others (slots, actions, ...) as int64."""


def stored_transitions(rows: dict[str, torch.Tensor]) -> Transitions:
    """A :class:`Transitions` of gathered storage rows (keyed as :data:`STORAGE_FIELDS`, any leading
    shape), each widened from its stored dtype to what the loss reads."""
    return Transitions(*(rows[name].to(_LOSS_DTYPES.get(name, torch.int64)) for name in STORAGE_FIELDS))


class ReplayBuffer:
    """Ring buffer of transitions on one device.

    Args:
        capacity: transitions kept.
        view_count: K (at most 32767).
        class_count: C of the stored probabilities, or 0 to store none.
        device: where the buffer lives (the training device).
    """

    def __init__(self, capacity: int, view_count: int, class_count: int = 0,
                 device: torch.device | str = "cpu") -> None:
        if capacity < 1:
            raise ConfigError(f"replay buffer capacity must be >= 1 (got {capacity})")
        if not 1 <= view_count <= torch.iinfo(torch.int16).max:
            raise ConfigError(f"view_count must be in 1..32767 (got {view_count})")
        self.capacity = capacity
        self.view_count = view_count
        self.class_count = class_count
        self.device = torch.device(device)
        self.size = 0
        """transitions stored (at most capacity)"""
        self.position = 0
        """ring index of the next write"""
        self.added = 0
        """transitions ever added"""

        def empty(*shape: int, dtype: torch.dtype) -> torch.Tensor:
            return torch.zeros(capacity, *shape, dtype=dtype, device=self.device)

        # Compact dtypes: slots and actions are < K, probabilities need no more than float16.
        self._target = empty(dtype=torch.int32)
        self._rotation = empty(dtype=torch.int16)
        self._slots = empty(view_count, dtype=torch.int16)
        self._probs = empty(class_count, dtype=torch.float16)
        self._action = empty(dtype=torch.int16)
        self._reward = empty(dtype=torch.float32)
        self._next_slots = empty(view_count, dtype=torch.int16)
        self._next_probs = empty(class_count, dtype=torch.float16)
        self._done = empty(dtype=torch.bool)
        self._steps = empty(dtype=torch.int16)

    def __len__(self) -> int:
        return self.size

    def add(self, target: torch.Tensor, rotation: torch.Tensor, slots: torch.Tensor, probs: torch.Tensor | None,
            action: torch.Tensor, reward: torch.Tensor, next_slots: torch.Tensor, next_probs: torch.Tensor | None,
            done: torch.Tensor, steps: torch.Tensor | None = None) -> None:
        """Append B transitions (shapes as in :class:`Transitions`, with M = B).

        ``probs`` and ``next_probs`` are ignored (may be None) when the buffer stores none;
        ``steps`` None means one-step transitions.
        """
        count = int(target.shape[0])
        if count > self.capacity:
            raise ConfigError(f"cannot add {count} transitions to a buffer of capacity {self.capacity}")
        index = (self.position + torch.arange(count, device=self.device)) % self.capacity
        self._target[index] = target.to(self.device, torch.int32)
        self._rotation[index] = rotation.to(self.device, torch.int16)
        self._slots[index] = slots.to(self.device, torch.int16)
        self._action[index] = action.to(self.device, torch.int16)
        self._reward[index] = reward.to(self.device, torch.float32)
        self._next_slots[index] = next_slots.to(self.device, torch.int16)
        self._done[index] = done.to(self.device, torch.bool)
        self._steps[index] = 1 if steps is None else steps.to(self.device, torch.int16)
        if self.class_count:
            self._probs[index] = probs.to(self.device, torch.float16)
            self._next_probs[index] = next_probs.to(self.device, torch.float16)
        self.position = (self.position + count) % self.capacity
        self.size = min(self.size + count, self.capacity)
        self.added += count

    def sample(self, batch_size: int, generator: torch.Generator | None = None) -> Transitions:
        """A uniform sample with replacement of ``batch_size`` stored transitions.

        Raises:
            RuntimeError: the buffer is empty.
        """
        if self.size == 0:
            raise RuntimeError("cannot sample from an empty replay buffer")
        index = torch.randint(self.size, (batch_size,), device=self.device, generator=generator)
        return stored_transitions({name: getattr(self, name)[index] for name in STORAGE_FIELDS})
