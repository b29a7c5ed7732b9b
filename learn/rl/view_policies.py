"""The view policies' rules, in one place: the planner's protocol, SP, EXH, FIRST-k, RAND1 and RAND2.

A policy sees slots, not headings: slot s is the OID leg ``2 pi s / K`` counter-clockwise of the
first leg flown (slot 0, the closest leg, which the paper's Algorithm 1 always takes first). The
survey planner calls ``reset(target_index, rng)`` once per target, then
``next_view(captured_slots, context)`` until it returns None (STOP) or every slot is captured:

- the first call has ``captured_slots == []``; returning 0 starts reacquisition with the closest
  leg, returning None skips it (the single pass: the survey's own view is all there is);
- later calls return a slot not yet captured, or None.

Decisions may depend on the target, the slots already captured and the policy's own generator,
but not on where the vehicle is: so the traditional survey (SR) and the adaptive one (ASR)
capture the same slots for the same target and seed.

Two ways to run the same rules: one target at a time from its own generator (the classes below,
which the survey planner drives through ``planning.policies``), and many episodes at once from one
generator (:func:`exhaustive_orders`, :func:`random_orders`, :func:`padded`, which
:mod:`learn.rl.policies` uses for the policy evaluation). Greedy V-QF action selection is
:func:`learn.rl.vqf.greedy_action`.

numpy only: ``planning`` imports this module and must not load torch.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from sonarsim.core.errors import ConfigError

__all__ = [
    "Exhaustive",
    "FirstK",
    "MatchedRandomK",
    "RandomK",
    "SinglePass",
    "ViewContext",
    "ViewPolicy",
    "ViewSequences",
    "exhaustive_orders",
    "padded",
    "random_orders",
]


@dataclass(frozen=True)
class ViewContext:
    """What the planner tells a policy about the target being reacquired."""

    target_index: int
    """Index of the target in the survey's layout (0..N-1)."""
    view_count: int
    """K: number of slots, 0..K-1."""
    slot_headings_rad: tuple[float, ...]
    """Heading of the OID leg of each slot [rad], shape [K]."""
    target_xy_m: tuple[float, float]
    """Target position [m]."""
    survey_heading_rad: float
    """Heading of the survey line on which the target became a contact [rad]."""
    first_ring_index: int | None = None
    """Ring index of slot 0 (the closest leg, fixed by the contact pose), so that slot s is ring
    leg ``(first_ring_index + s) % K``: how a policy that looks up a target's stored views finds
    the ones of the legs it flies. None when the planner does not say."""


@runtime_checkable
class ViewPolicy(Protocol):
    """Chooses which OID legs to fly for each target (the paper's next-best-view policy)."""

    name: str
    """Short name recorded with results, e.g. ``"exhaustive"``."""

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Starts a new target; ``rng`` is the target's own generator."""

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """The next slot to fly, or None for STOP."""


# ---------------------------------------------------------------------------------------------
# One target at a time (the planner's protocol)
# ---------------------------------------------------------------------------------------------


class SinglePass:
    """No reacquisition: the target is classified from its survey view alone (SV_LM)."""

    name = "single-pass"

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Nothing to prepare."""

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Always STOP."""
        return None


class FirstK:
    """The first k slots in order of increasing angle: 0, 1, ..., k-1."""

    def __init__(self, k: int) -> None:
        """Args: k: views per target, >= 1 (must not exceed K at run time)."""
        _require_k(k)
        self.k = k
        self.name = f"first-{k}"

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Nothing to prepare."""

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Slot ``len(captured_slots)`` until k are captured, then STOP."""
        if self.k > context.view_count:
            raise ConfigError(f"k = {self.k} exceeds view_count K = {context.view_count}")
        count = len(captured_slots)
        return count if count < self.k else None


class Exhaustive:
    """All K slots in order of increasing angle (EXH): the closest leg, then the other K-1."""

    name = "exhaustive"

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Nothing to prepare."""

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Slot ``len(captured_slots)`` until all K are captured."""
        count = len(captured_slots)
        return count if count < context.view_count else None


class RandomK:
    """Slot 0 (the closest leg), then k-1 other slots in random order (RAND).

    With ``k=None`` the count is drawn per target uniformly from 1..K (the paper's RAND1:
    random views, random count). Per target, from its own generator: the count (when drawn), then
    a permutation of slots 1..K-1 whose first count - 1 are flown.
    """

    def __init__(self, k: int | None = None) -> None:
        """Args: k: views per target, >= 1, or None for a uniform random count in 1..K."""
        if k is not None:
            _require_k(k)
        self.k = k
        self.name = "random-k" if k is None else f"random-{k}"
        self._order: list[int] = []
        self._rng: np.random.Generator | None = None
        self._target_index = 0

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Keeps the target's generator; the order is drawn at the first call (K known then)."""
        self._rng = rng
        self._order = []
        self._target_index = target_index

    def _count(self, context: ViewContext, rng: np.random.Generator) -> int:
        if self.k is not None:
            return self.k
        return int(rng.integers(1, context.view_count + 1))

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Slot 0, then the drawn slots, until the count is reached."""
        view_count = context.view_count
        if self.k is not None and self.k > view_count:
            raise ConfigError(f"k = {self.k} exceeds view_count K = {view_count}")
        if not captured_slots or not self._order:
            if self._rng is None:
                raise RuntimeError(f"{type(self).__name__}.reset(target_index, rng) must be called first")
            count = self._count(context, self._rng)
            others = self._rng.permutation(np.arange(1, view_count))[: count - 1]
            self._order = [0, *(int(slot) for slot in others)]
        count = len(captured_slots)
        return self._order[count] if count < len(self._order) else None


class MatchedRandomK(RandomK):
    """RAND2: as many views as another policy (V-QF) takes for this target, the others at random.

    Args:
        count_of: ``count_of(target_index, context)``, the matched policy's view count (>= 1).
    """

    name = "rand2"

    def __init__(self, count_of: Callable[[int, ViewContext], int]) -> None:
        super().__init__(None)
        self.name = "rand2"
        self._count_of = count_of

    def _count(self, context: ViewContext, rng: np.random.Generator) -> int:
        return int(self._count_of(self._target_index, context))


def _require_k(k: int) -> None:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ConfigError(f"k must be an integer >= 1 (got {k!r})")


# ---------------------------------------------------------------------------------------------
# Many episodes at once (the policy evaluation)
# ---------------------------------------------------------------------------------------------


class ViewSequences(NamedTuple):
    """Views chosen for E episodes."""

    slots: np.ndarray
    """int64 [E, K], slots in capture order (slot 0 first), -1 after the last"""
    counts: np.ndarray
    """int64 [E], views taken (1..K)"""


def padded(order: np.ndarray, counts: np.ndarray) -> ViewSequences:
    """Keep the first ``counts[e]`` slots of each row of ``order`` [E, K]; -1 after them."""
    keep = np.arange(order.shape[1])[None, :] < counts[:, None]
    return ViewSequences(np.where(keep, order, -1).astype(np.int64), counts.astype(np.int64))


def exhaustive_orders(episode_count: int, view_count: int) -> ViewSequences:
    """EXH for E episodes: slots 0, 1, ..., K-1 each."""
    order = np.tile(np.arange(view_count, dtype=np.int64), (episode_count, 1))
    return ViewSequences(order, np.full(episode_count, view_count, dtype=np.int64))


def random_orders(episode_count: int, view_count: int, rng: np.random.Generator) -> np.ndarray:
    """Slot 0, then a uniformly random order of slots 1..K-1, per episode: int64 [E, K]."""
    others = np.argsort(rng.random((episode_count, view_count - 1)), axis=1) + 1
    return np.concatenate([np.zeros((episode_count, 1), dtype=np.int64), others], axis=1)
