"""The one ``--device`` rule of every command, and its Warp resolution.

:func:`parse_device` is the rule itself and imports neither Warp nor torch: ``learn.core.runtime``
(torch) and :func:`resolve_device` (Warp) both call it, each with its own CUDA availability check,
so both packages accept and refuse the same values with the same messages.
"""

from __future__ import annotations

import ctypes
import logging
import os
import re
import sys
from collections.abc import Callable

from sonarsim.core.errors import ConfigError

_CUDA_INDEX = re.compile(r"cuda:(0|[1-9][0-9]*)")
"""``cuda:N``: a decimal index without sign or leading zeros."""


def parse_device(name: str | None, *, cuda_available: Callable[[], bool]) -> str:
    """The ``--device`` rule: ``cpu``, ``cuda`` or ``cuda:N``, as given; None picks ``cuda`` where
    ``cuda_available()`` says a CUDA device exists, else ``cpu``.

    ``cuda_available`` is called only when the answer depends on it (never for ``cpu``).

    Raises:
        ConfigError: any other value, or a CUDA device on a machine without one (one line naming
            the ``device`` field, which a command writes as ``--device``, and the fix).
    """
    if name is None:
        return "cuda" if cuda_available() else "cpu"
    if name not in ("cpu", "cuda") and not _CUDA_INDEX.fullmatch(name):
        raise ConfigError(f"device must be cpu, cuda or cuda:N (got {name!r})", fields=('device',))
    if name != "cpu" and not cuda_available():
        raise ConfigError(f"device {name}: no CUDA devices on this machine; use device cpu", fields=('device',))
    return name


def quiet_warp() -> None:
    """Warp logs warnings and errors only (no module-load chatter among a command's output), and
    starts without its CUDA-driver warning on a machine that has no NVIDIA driver at all.

    Warp's runtime prints that warning from native code when it cannot load ``libcuda``; there it
    says nothing the user can act on (every command runs on the CPU and ``--device cuda`` is refused
    with its own line), so the runtime is started with the process's stderr briefly closed. Where a
    driver library exists, Warp starts as usual and any CUDA problem is printed."""
    import warp as wp

    wp.config.log_level = logging.WARNING
    if _cuda_driver_loadable():  # (wp.init() starts the runtime once; later calls return at once)
        wp.init()
        return
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        wp.init()
    finally:
        os.close(devnull)
        os.dup2(saved, 2)
        os.close(saved)


def _cuda_driver_loadable() -> bool:
    """Whether the NVIDIA driver library that Warp loads (``libcuda.so``/``.so.1``) can be loaded."""
    if not sys.platform.startswith("linux"):
        return True  # Warp's message is left alone where we cannot tell
    for name in ("libcuda.so.1", "libcuda.so"):
        try:
            ctypes.CDLL(name)
        except OSError:
            continue
        return True
    return False


def resolve_device(name: str | None) -> str:
    """A Warp device name from a ``--device`` value (:func:`parse_device`): ``cpu`` or ``cuda:N``
    (``cuda`` and the CUDA default are ``cuda:0``). Raises ConfigError if unusable."""
    quiet_warp()
    import warp as wp

    parsed = parse_device(name, cuda_available=wp.is_cuda_available)
    return "cuda:0" if parsed == "cuda" else parsed


def terrain_query_for(physics_version: str) -> str:
    """How rays find the terrain by default: the grid walk for the physical model (on the CPU about
    twice as fast as the BVH; on an H200 2.7 times, results/performance/README.md), the BVH for the legacy
    model, whose stores keep their bytes (``SideScanRenderer(terrain_query=...)``)."""
    return "bvh" if physics_version == "legacy" else "heightfield"


def run_arithmetic(record: dict) -> str:
    """What made a store run's bytes, as far as the last bits go: the device kind, plus the terrain
    query where it is not the BVH ('cpu', 'cuda', 'cpu heightfield'). Runs made before the key was
    recorded used the BVH."""
    kind = str(record.get("device_kind", "?"))
    query = record.get("terrain_query", "bvh")
    return kind if query == "bvh" else f"{kind} {query}"
