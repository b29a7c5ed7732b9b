"""Devices and seeding, shared by training, evaluation and export."""

from __future__ import annotations

import random

import numpy as np
import torch

from sonarsim.core.device import parse_device
from sonarsim.core.errors import ConfigError

__all__ = ["default_device", "resolve_device", "seed_everything"]


def default_device() -> str:
    """``cuda`` when a CUDA device is present, else ``cpu`` (``--device``'s default, sonarsim.core.device)."""
    return parse_device(None, cuda_available=torch.cuda.is_available)


def resolve_device(name: str | None) -> torch.device:
    """A torch device from a ``--device`` value, refusing CUDA when none is present.

    Args:
        name: ``cpu``, ``cuda`` or ``cuda:N`` (``sonarsim.core.device.parse_device``); None picks
            :func:`default_device`.

    Returns:
        The device.
    """
    name = parse_device(name, cuda_available=torch.cuda.is_available)  # the one rule of every command
    device = torch.device(name)
    if device.index is not None and device.index >= torch.cuda.device_count():
        raise ConfigError(f"device {name}: only {torch.cuda.device_count()} CUDA GPU(s) present", fields=('device',))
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
