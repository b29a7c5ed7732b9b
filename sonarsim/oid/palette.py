"""Display mapping of linear sonar intensity to 8-bit images, gray or the paper's gold palette."""

from __future__ import annotations

import numpy as np

PALETTES = ("gray", "gold")

# Anchor colours (RGB) of the gold palette, from black through bronze to pale yellow.
_GOLD_ANCHORS = np.array(
    [[0, 0, 0], [60, 30, 5], [140, 85, 20], [215, 160, 50], [250, 225, 130], [255, 250, 220]], dtype=np.float64
)


def display_level(image: np.ndarray, *, percentile: float = 99.5, gamma: float = 0.5) -> np.ndarray:
    """Compress a linear-intensity image to [0, 1]: divide by a high percentile, then a gamma.

    Sonar returns span decades (highlights are far brighter than seabed), so a gamma below 1 keeps
    seabed texture visible while highlights saturate.
    """
    image = np.asarray(image, dtype=np.float64)
    # a high percentile, but never below ten times the median (the seabed), so that a view with
    # few highlight pixels does not blow up its seabed
    scale = max(np.percentile(image, percentile), 10.0 * np.median(image))
    if not np.isfinite(scale) or scale <= 0:
        scale = max(float(image.max()), 1e-12)
    return np.clip(image / scale, 0.0, 1.0) ** gamma


def gold_lut() -> np.ndarray:
    """uint8 [256, 3] lookup table of the gold palette."""
    x = np.linspace(0, 1, len(_GOLD_ANCHORS))
    t = np.linspace(0, 1, 256)
    return np.stack([np.interp(t, x, _GOLD_ANCHORS[:, c]) for c in range(3)], axis=1).round().astype(np.uint8)


def to_display(image: np.ndarray, *, palette: str = "gray") -> np.ndarray:
    """uint8 [rows, cols] (gray) or [rows, cols, 3] RGB (gold)."""
    if palette not in PALETTES:
        raise ValueError(f"palette must be one of {', '.join(PALETTES)} (got {palette!r})")
    level = (display_level(image) * 255).round().astype(np.uint8)
    if palette == "gray":
        return level
    return gold_lut()[level]
