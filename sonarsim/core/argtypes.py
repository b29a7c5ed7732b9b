"""Command-line value types shared by every CLI (``sonarsim``, ``learn``, ``planning``).

Each is an ``argparse`` ``type=``: a bad value becomes argparse's one-line usage error (exit 2)
that names the flag, before any work starts. Imports neither Warp nor torch.
"""

from __future__ import annotations

import argparse
import math

__all__ = ["MAX_ANGLE_DEG", "MAX_SEED", "HelpFormatter", "angle_deg", "finite_float", "non_negative_int", "path_text",
           "positive_finite_float", "positive_float", "positive_int", "seed"]

MAX_SEED = 2**32 - 1
"""Largest seed: every generator the project seeds (numpy, random, torch, Warp) takes 0 .. 2^32 - 1."""
MAX_ANGLE_DEG = 360.0
"""Largest magnitude of an angle given in degrees: one turn either way names every direction, and a
larger value is a slip (a value in other units, a missing decimal point), never wrapped silently
(far from zero a float cannot even hold the wrapped remainder)."""


def finite_float(text: str) -> float:
    """A finite number (no nan, no inf)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def angle_deg(text: str) -> float:
    """An angle in degrees, finite, from -360 to 360 (:data:`MAX_ANGLE_DEG`)."""
    value = finite_float(text)
    if abs(value) > MAX_ANGLE_DEG:
        raise argparse.ArgumentTypeError(f"expected an angle from -{MAX_ANGLE_DEG:g} to {MAX_ANGLE_DEG:g} deg, "
                                         f"got {text!r}")
    return value


def path_text(text: str) -> str:
    """A path: not empty (an empty ``--out`` would name the working folder, or fall back to a default)."""
    if not text.strip():
        raise argparse.ArgumentTypeError(f"expected a path, got {text!r}")
    return text


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


positive_finite_float = positive_float
"""Alias that says both conditions, for rates such as ``--lr``."""


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"invalid int value: {text!r}") from None


def non_negative_int(text: str) -> int:
    """An integer >= 0."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}")
    return value


def seed(text: str) -> int:
    """A seed: an integer in 0 .. 2^32 - 1."""
    value = _integer(text)
    if not 0 <= value <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"a seed is an integer from 0 to {MAX_SEED}, got {text!r}")
    return value


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default, said once: nothing is appended where the help text
    already speaks of the default, or where there is none to show (None, or a False switch)."""

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if "default" in text or action.default is None or action.default is False:
            return text
        return super()._get_help_string(action)
