"""The surveys' view policies: the one adapter from ``planning`` to the policies of ``learn``.

The protocol (:class:`ViewContext`, :class:`ViewPolicy`) and every simple policy (single pass,
EXH, FIRST-k, RAND1, RAND2) are :mod:`learn.rl.view_policies`, which the policy evaluation uses too.
The learned ones fly by asking a view bank (``planning.evaluation.classified.ViewBank``: the views, V-QF's
greedy action from :func:`learn.rl.vqf.greedy_action`, IMVP's next view) for each decision:
:class:`VQFPolicy`, :class:`IMVPPolicy`, and RAND2 with V-QF's counts (:func:`rand2_policy`).
:func:`make_policy` builds a policy from the survey CLI's names, :func:`make_view_policy` from a
table row's key (``planning.evaluation.tables.POLICY_KEYS``).

It imports :mod:`learn.rl.view_policies` only (numpy) and reaches the bank by duck typing: planning
proper loads no torch and nothing of the evaluation harness.
"""

from __future__ import annotations

from collections.abc import Hashable
from typing import Any, Callable

import numpy as np

from learn.rl.view_policies import (
    Exhaustive,
    FirstK,
    MatchedRandomK,
    RandomK,
    SinglePass,
    ViewContext,
    ViewPolicy,
)

from planning.errors import PolicyError

from sonarsim.core.errors import ConfigError

__all__ = ["POLICY_NAMES", "Exhaustive", "FirstK", "IMVPPolicy", "MatchedRandomK", "RandomK", "SinglePass",
           "VQFPolicy", "ViewContext", "ViewPolicy", "make_policy", "make_view_policy", "rand2_policy"]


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
        raise ConfigError(f"k applies to first-k and random-k only (got {k} for {name})", fields=("k",))
    return factories[name]()


def _required_k(k: int | None) -> int:
    if k is None:
        raise ConfigError("policy first-k needs k (views per target, 1 to K)", fields=("k",))
    return k


def _first_ring(context: ViewContext, name: str) -> int:
    if context.first_ring_index is None:
        raise PolicyError(f"policy {name} needs ViewContext.first_ring_index to find the views it flies")
    return int(context.first_ring_index)


class VQFPolicy:
    """V-QF (Algorithm 1): slot 0, then the masked greedy action of the Q-network until STOP.

    Args:
        bank: where the captured views' features come from.
        targets: the survey's targets.
        kind: the classifier whose features the V-QF was trained on.
    """

    def __init__(self, bank: Any, targets: Any, kind: str) -> None:
        self.bank, self.targets, self.kind = bank, targets, kind
        self.name = f"vqf-{kind}"
        self._key: Hashable = None

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Looks up the target; V-QF draws nothing."""
        self._key = self.targets.keys[target_index]

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Slot 0 first; then V-QF's action on the captured views."""
        if not captured_slots:
            return 0
        return self.bank.vqf_next(self.kind, self._key, _first_ring(context, self.name), tuple(captured_slots))


def rand2_policy(bank: Any, targets: Any, kind: str = "gmvatr-avg") -> MatchedRandomK:
    """RAND2: as many views as V-QF (on classifier ``kind``) takes for this target from this first
    leg, the other slots at random (:class:`learn.rl.view_policies.MatchedRandomK`)."""

    def vqf_count(target_index: int, context: ViewContext) -> int:
        return len(bank.vqf_slots(kind, targets.keys[target_index], _first_ring(context, "rand2")))

    return MatchedRandomK(vqf_count)


class IMVPPolicy:
    """IMVP's own planner: the Bayes net's next best view until its posterior reaches 0.85.

    Args:
        bank: where the heads' per-view outputs come from.
        targets: the survey's targets.
    """

    name = "imvp"

    def __init__(self, bank: Any, targets: Any) -> None:
        self.bank, self.targets = bank, targets
        self._key: Hashable = None

    def reset(self, target_index: int, rng: np.random.Generator) -> None:
        """Looks up the target; IMVP draws nothing."""
        self._key = self.targets.keys[target_index]

    def next_view(self, captured_slots: list[int], context: ViewContext) -> int | None:
        """Slot 0 first; then the slot of highest expected classification likelihood, or STOP."""
        if not captured_slots:
            return 0
        return self.bank.imvp_next(self._key, _first_ring(context, self.name), tuple(captured_slots))


def make_view_policy(key: str, bank: Any, targets: Any) -> ViewPolicy:
    """The view policy of a table row (``planning.evaluation.tables.POLICY_KEYS``) for one survey.

    Raises:
        ConfigError: an unknown key.
    """
    if key == "single-pass":
        return SinglePass()
    if key == "exh":
        return Exhaustive()
    if key == "rand1":
        return RandomK(None)
    if key == "rand2":
        return rand2_policy(bank, targets, "gmvatr-avg")
    if key == "imvp":
        return IMVPPolicy(bank, targets)
    if key.startswith("vqf-"):
        return VQFPolicy(bank, targets, key.removeprefix("vqf-"))
    raise ConfigError(f"unknown view policy {key!r}")
