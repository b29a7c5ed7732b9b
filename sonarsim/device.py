"""Warp device resolution for every sonarsim command: one rule for ``--device``."""

from __future__ import annotations

import logging


def quiet_warp() -> None:
    """Warp logs warnings and errors only (no module-load chatter among a command's output)."""
    import warp as wp

    wp.config.log_level = logging.WARNING


def resolve_device(name: str | None) -> str:
    """'cpu', 'cuda' or 'cuda:N'; default CUDA where available. Raises SonarSimError if unusable."""
    quiet_warp()
    import warp as wp

    from .errors import ConfigError

    if name is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if name.startswith("cuda"):
        if not wp.is_cuda_available():
            raise ConfigError(f"--device {name}: no CUDA device on this machine; use --device cpu")
        return "cuda:0" if name == "cuda" else name
    if name != "cpu":
        raise ConfigError(f"--device must be cpu, cuda or cuda:N (got {name!r})")
    return name
