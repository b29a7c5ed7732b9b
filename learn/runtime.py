"""Devices and seeding, shared by training, evaluation and export."""

from __future__ import annotations

import random

import numpy as np
import torch

from .errors import ConfigError

__all__ = ["default_device", "resolve_device", "seed_everything"]


def default_device() -> str:
    """``cuda`` when a CUDA device is present, else ``cpu``."""
    return "cuda" if torch.cuda.is_available() else "cpu"


def resolve_device(name: str | None) -> torch.device:
    """A torch device from a ``--device`` value, refusing CUDA when none is present.

    Args:
        name: e.g. ``cpu``, ``cuda``, ``cuda:1``; None picks :func:`default_device`.

    Returns:
        The device.
    """
    name = default_device() if name is None else name
    try:
        device = torch.device(name)
    except (RuntimeError, ValueError):
        raise ConfigError(f"--device {name!r} is not a torch device (try cpu or cuda)") from None
    if device.type == "cuda":
        if not torch.cuda.is_available():
            raise ConfigError(f"--device {name} requested but no CUDA device is available; use --device cpu")
        if device.index is not None and device.index >= torch.cuda.device_count():
            raise ConfigError(f"--device {name}: only {torch.cuda.device_count()} CUDA device(s) present")
    elif device.type != "cpu":
        raise ConfigError(f"--device {name}: only cpu and cuda are supported")
    return device


def seed_everything(seed: int) -> torch.Generator:
    """Seed ``random``, numpy and torch (all devices) from one value.

    Args:
        seed: the run's seed.

    Returns:
        A CPU ``torch.Generator`` seeded with ``seed`` for data order and augmentation indices.
    """
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)  # also seeds every CUDA device
    generator = torch.Generator()
    generator.manual_seed(seed)
    return generator
