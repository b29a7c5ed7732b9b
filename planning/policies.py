"""View policies: given the views captured of a target so far, the next view slot or STOP.

A policy sees slots, not headings: slot s is the OID leg ``2 pi s / K`` counter-clockwise of the
first leg flown (slot 0, the closest leg, which Algorithm 1 always takes first). The planner
calls ``reset(target_index, rng)`` once per target, then ``next_view(captured_slots, context)``
until it returns None (STOP) or every slot has been captured:

- the first call has ``captured_slots == []``; returning 0 starts reacquisition with the closest
  leg, returning None skips it (the single pass: the survey's own view is all there is);
- later calls return a slot not yet captured, or None.

Decisions may depend on the target (``target_index``, to look up its images), the slots already
captured and the policy's own generator, but not on where the vehicle is: so the traditional
survey (SR) and the adaptive one (ASR) capture the same slots for the same target and seed.
Learned policies (V-QF, IMVP) implement the same protocol in another package.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np

from .errors import ConfigError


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
    random views, random count).
    """

    def __init__(self, k: int | None = None) -> None:
        """Args: k: views per target, >= 1, or None for a uniform random count in 1..K."""
        if k is not None:
            _require_k(k)
        self.k = k
        self.name = "random-k" if k is None else f"random-{k}"
        self._order: list[int] = []
        self._rng: np.random.Generator | None = None

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Keeps the target's generator; the order is drawn at the first call (K known then)."""
        self._rng = rng
        self._order = []

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Slot 0, then the drawn slots, until the count is reached."""
        view_count = context.view_count
        if self.k is not None and self.k > view_count:
            raise ConfigError(f"k = {self.k} exceeds view_count K = {view_count}")
        if not captured_slots or not self._order:
            if self._rng is None:
                raise RuntimeError("RandomK.reset(target_index, rng) must be called first")
            rng = self._rng
            count = self.k if self.k is not None else int(rng.integers(1, view_count + 1))
            others = rng.permutation(np.arange(1, view_count))[: count - 1]
            self._order = [0, *(int(slot) for slot in others)]
        count = len(captured_slots)
        return self._order[count] if count < len(self._order) else None


POLICY_NAMES: tuple[str, ...] = ("single-pass", "exhaustive", "first-k", "random-k")
"""Policy names accepted by ``make_policy`` and the CLI's ``--policy``."""


def make_policy(name: str, k: int | None = None) -> ViewPolicy:
    """Builds a policy by name.

    Args:
        name: one of ``POLICY_NAMES``.
        k: views per target for ``first-k`` (required) and ``random-k`` (None = random count).

    Raises:
        ConfigError: unknown name, missing or invalid k.
    """
    factories: dict[str, Callable[[], ViewPolicy]] = {
        "single-pass": SinglePass,
        "exhaustive": Exhaustive,
        "first-k": lambda: FirstK(_required_k(k)),
        "random-k": lambda: RandomK(k),
    }
    if name not in factories:
        raise ConfigError(f"unknown policy {name!r}: choose one of {', '.join(POLICY_NAMES)}")
    if k is not None and name in ("single-pass", "exhaustive"):
        raise ConfigError(f"--k applies to first-k and random-k only (got k = {k} for {name})")
    return factories[name]()


def _required_k(k: int | None) -> int:
    if k is None:
        raise ConfigError("policy first-k needs k: pass --k N with 1 <= N <= K")
    return k


def _require_k(k: int) -> None:
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 1:
        raise ConfigError(f"k must be an integer >= 1 (got {k!r})")
