"""The planner's view policies: the adapter from ``planning`` to the one implementation in learn.

The protocol (:class:`ViewContext`, :class:`ViewPolicy`) and every simple policy (single pass,
EXH, FIRST-k, RAND1, RAND2) are :mod:`learn.view_policies`, which the policy evaluation uses too;
the learned ones (V-QF, IMVP) are driven by ``planning.classified`` through the same protocol.
This module adds the names the survey CLI accepts (:func:`make_policy`).

It imports :mod:`learn.view_policies` only (numpy): planning proper loads no torch.
"""

from __future__ import annotations

from typing import Callable

from learn.view_policies import (
    Exhaustive,
    FirstK,
    MatchedRandomK,
    RandomK,
    SinglePass,
    ViewContext,
    ViewPolicy,
)

from .errors import ConfigError

__all__ = ["POLICY_NAMES", "Exhaustive", "FirstK", "MatchedRandomK", "RandomK", "SinglePass", "ViewContext",
           "ViewPolicy", "make_policy"]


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
