"""Which linear intensities an image store's dtype can hold, checked before anything is written.

A float16 image holds finite values up to 65504; a larger intensity becomes ``inf`` in the cast,
silently. The renderers' legitimate values stay far below that: the physical model clips every
pixel at the receiver's ``SonarConfig.saturation`` (its brightest glint), and the legacy model's
backscatter is a few image units times speckle. What overflows is an additive noise level that no
sonar has (``noise_level`` or the per-view ``view_noise_level``), or a saturation set above
float16's range. ``float16_refusal`` refuses such a config before a store exists;
``unstorable_value`` is the write-time check every image store runs on the values it is about to
write (non-finite, negative, or beyond the dtype), so nothing wrong is ever stored as complete.
Imports neither Warp nor torch.
"""

from __future__ import annotations

import math

import numpy as np

FLOAT16_MAX = float(np.finfo(np.float16).max)
"""Largest finite float16 (65504)."""
NOISE_TAIL_FACTOR = 40.0
"""Largest exponential noise draw of a store, in units of its mean: the noise of a pixel exceeds
``m * NOISE_TAIL_FACTOR`` with probability exp(-40), i.e. nowhere in any store that fits a disk."""

__all__ = ["FLOAT16_MAX", "NOISE_TAIL_FACTOR", "float16_refusal", "unstorable_value"]


def float16_refusal(sonar, view_noise_level: tuple[float, float] | None) -> str | None:
    """Why float16 images cannot hold what ``sonar`` renders (None: they can).

    Args:
        sonar: a ``SonarConfig``.
        view_noise_level: the scene ranges' per-view noise levels (MIN, MAX) or None.

    Returns:
        A sentence naming the setting and its value, or None.
    """
    if sonar.physics_version == "physical":  # every pixel is clipped at the saturation
        if sonar.saturation > FLOAT16_MAX:
            return (f"the receiver saturation sonar.saturation {sonar.saturation:g} is above float16's largest "
                    f"value {FLOAT16_MAX:g}")
        return None
    levels = [("noise level (--noise-level)", float(sonar.noise_level))]
    if view_noise_level is not None:
        levels.append(("per-view noise level (--view-noise MAX)", float(view_noise_level[1])))
    for what, level in levels:
        if math.isfinite(level) and level * NOISE_TAIL_FACTOR > FLOAT16_MAX:
            return (f"the {what} {level:g} makes noise draws above float16's largest value {FLOAT16_MAX:g} "
                    f"(above {FLOAT16_MAX / NOISE_TAIL_FACTOR:g} they are certain somewhere)")
    return None


def unstorable_value(values: np.ndarray, stored: np.ndarray) -> tuple[tuple[int, ...], float, str] | None:
    """The first value that its stored form does not hold faithfully, or None.

    Args:
        values: the rendered intensities (float32, any shape).
        stored: the same cast to the store's dtype.

    Returns:
        (index, rendered value, what is wrong) of the first bad element: not finite as rendered,
        negative, or beyond the stored dtype's range (finite as rendered, infinite as stored).
    """
    ok = np.isfinite(stored)
    ok &= stored >= 0
    if ok.all():
        return None
    index = tuple(int(i) for i in np.argwhere(~ok)[0])
    value = float(values[index])
    if not math.isfinite(value):
        why = "is not finite"
    elif value < 0:
        why = "is negative"
    else:
        why = f"exceeds {stored.dtype}'s largest value {float(np.finfo(stored.dtype).max):g}"
    return index, value, why
