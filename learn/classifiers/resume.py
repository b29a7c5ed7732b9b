"""Resuming a classifier's training after an interruption.

With ``TrainConfig.resume`` the training loop writes ``NAME.resume.pt`` beside the checkpoint after
every epoch (atomically): weights, optimiser, learning-rate schedule, gradient scaler, the plateau
counter, the best weights so far, the log rows and every random state (Python, numpy, torch on
the CPU and CUDA, the data-order generator). A run started again with the same configuration
continues from the epoch after the last one saved and takes the same steps as a run never
interrupted; a different configuration is refused with one line. The file is removed when the
run finishes.

The file is read with ``torch.load(weights_only=True)``: it holds tensors, numbers, strings and
plain containers only (numpy's random state is stored as a tensor and a tuple, the plateau
counter as a dict), so a file placed beside the output by someone else can hold no code that
reading it would run; such a file is refused with one line.
"""

from __future__ import annotations

import io
import random
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sonarsim.core.errors import ConfigError

__all__ = ["RESUME_FORMAT", "load_training_state", "resume_path", "save_training_state"]

RESUME_FORMAT = "learn.classifiers.train-resume/2"
"""Format tag of the resume file."""

_IGNORED_FIELDS = ("progress", "time_limit_s", "resume", "workers")
"""Config fields that may change between the interrupted run and its resumption."""


def resume_path(out_path: str | Path) -> Path:
    """``NAME.resume.pt`` beside the checkpoint ``NAME.pt``."""
    out_path = Path(out_path)
    return out_path.with_name(out_path.stem + ".resume.pt")


def _comparable(config: dict[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in config.items() if key not in _IGNORED_FIELDS}


def save_training_state(path: Path, *, config: dict[str, Any], epoch: int, elapsed_s: float,
                        modules: dict[str, Any], extra: dict[str, Any], generator: torch.Generator) -> None:
    """Write the state after ``epoch`` (objects with ``state_dict`` in ``modules``; plain values in ``extra``)."""
    from sonarsim.core.atomic import atomic_write_bytes

    state = {
        "format": RESUME_FORMAT, "config": _comparable(config), "epoch": epoch, "elapsed_s": elapsed_s,
        "modules": {name: module.state_dict() for name, module in modules.items()}, "extra": extra,
        "random": {"python": random.getstate(), "numpy": _numpy_state(), "torch": torch.get_rng_state(),
                   "cuda": torch.cuda.get_rng_state_all() if torch.cuda.is_available() else [],
                   "generator": generator.get_state()},
    }
    buffer = io.BytesIO()
    torch.save(state, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def _numpy_state() -> tuple:
    """numpy's legacy random state as (name, tensor of the 624 key words, position, has_gauss, cached)."""
    name, keys, position, has_gauss, cached = np.random.get_state()
    return name, torch.from_numpy(keys.astype(np.int64)), int(position), int(has_gauss), float(cached)


def _set_numpy_state(state) -> None:
    name, keys, position, has_gauss, cached = state
    np.random.set_state((name, keys.numpy().astype(np.uint32), position, has_gauss, cached))


def load_training_state(path: Path, *, config: dict[str, Any], modules: dict[str, Any],
                        generator: torch.Generator) -> dict[str, Any] | None:
    """Restore a saved state into ``modules`` and the random generators.

    Returns:
        None when there is no resume file; else ``{"epoch", "elapsed_s", "extra"}``.

    Raises:
        ConfigError: the file is unreadable, holds anything but tensors and plain values (a pickle
            that would run code), or was written by a run with another configuration.
    """
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises several types for a damaged or code-carrying file
        raise ConfigError(f"resume file {path} cannot be read as tensors and plain values ({type(exc).__name__}; "
                          "nothing in it was run); delete it to start over") from None
    if not isinstance(state, dict) or state.get("format") != RESUME_FORMAT:
        raise ConfigError(f"{path} is not a {RESUME_FORMAT} file; delete it to start over")
    if state["config"] != _comparable(config):
        changed = sorted(k for k in set(state["config"]) | set(_comparable(config))
                         if state["config"].get(k) != config.get(k))
        raise ConfigError(f"resume file {path} was written with other settings ({', '.join(changed)}); "
                          "use the same flags or delete it to start over")
    for name, module in modules.items():
        module.load_state_dict(state["modules"][name])
    rng = state["random"]
    random.setstate(rng["python"])
    _set_numpy_state(rng["numpy"])
    torch.set_rng_state(rng["torch"])
    if rng["cuda"] and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(rng["cuda"])
    generator.set_state(rng["generator"])
    return {"epoch": int(state["epoch"]), "elapsed_s": float(state["elapsed_s"]), "extra": state["extra"]}
