"""What both uses share: Adam, the image misfit, the speckle field, partial results to resume from.

NumPy only (the gradients come from ``forward.DiffRenderer.gradient``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_json

LOG_FLOOR = 0.01
"""Intensity added before the logarithm of the misfit [image units]: below it (a shadow, the noise
floor of a real record) differences count little, so glints and shadows weigh alike."""


@dataclass
class Adam:
    """Adam (Kingma and Ba 2015) on a NumPy vector, with a learning rate per entry."""

    learning_rate: np.ndarray
    """float64, the parameter's shape: the step size of each entry, in its unit."""
    beta1: float = 0.9
    beta2: float = 0.999
    eps: float = 1e-12

    def __post_init__(self) -> None:
        self.learning_rate = np.asarray(self.learning_rate, dtype=np.float64)
        self.m = np.zeros_like(self.learning_rate)
        self.v = np.zeros_like(self.learning_rate)
        self.t = 0

    def step(self, x: np.ndarray, grad: np.ndarray) -> np.ndarray:
        """One update of x against its gradient; returns the new x (float64)."""
        self.t += 1
        g = np.asarray(grad, dtype=np.float64)
        self.m = self.beta1 * self.m + (1 - self.beta1) * g
        self.v = self.beta2 * self.v + (1 - self.beta2) * g * g
        m_hat = self.m / (1 - self.beta1**self.t)
        v_hat = self.v / (1 - self.beta2**self.t)
        return np.asarray(x, dtype=np.float64) - self.learning_rate * m_hat / (np.sqrt(v_hat) + self.eps)


def log_misfit(image: np.ndarray, observed: np.ndarray) -> tuple[float, np.ndarray]:
    """Mean squared difference of log(I + floor) and its gradient with respect to the image.

    Args:
        image, observed: float [view, ping, bin] intensities.

    Returns:
        (loss, dLoss/dImage float32 of the image's shape).
    """
    residual = np.log(image + LOG_FLOOR) - np.log(observed + LOG_FLOOR)
    count = residual.size
    loss = float(np.sum(residual * residual) / count)
    return loss, (2.0 * residual / (image + LOG_FLOOR) / count).astype(np.float32)


def gamma_speckle(shape, looks: int, seed: int) -> np.ndarray | None:
    """A fixed multiplicative speckle field, gamma(L, 1/L) per pixel (mean 1), float32; None for 0 looks."""
    if looks <= 0:
        return None
    rng = np.random.default_rng(seed)
    return rng.gamma(looks, 1.0 / looks, size=shape).astype(np.float32)


def percentile_summary(values) -> dict:
    """Median and 90th percentile of absolute values (NaN for none)."""
    a = np.abs(np.asarray(values, dtype=np.float64))
    if a.size == 0:
        return {"median": math.nan, "p90": math.nan}
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90))}


def load_partial(path: Path, settings: dict) -> list:
    """Entries of an interrupted run made with the same settings (else none: it starts over)."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return []
    return list(data.get("entries", [])) if data.get("settings") == settings else []


def save_partial(path: Path, settings: dict, entries: list) -> None:
    """Record the entries done so far (atomically), so that a rerun resumes after them."""
    atomic_write_json(path, {"settings": settings, "entries": entries})
