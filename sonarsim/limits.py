"""Up-front estimates of what a job needs (memory, disk, time), so that an impossible one is refused
in a second with the estimate, not after hours or a MemoryError.

The estimates are deliberately optimistic (the job surely needs at least this much), so a refusal
is never wrong; a job that passes may still need more. Rates are the measured ones recorded in
``benchmarks/RESULTS.md`` (120 x 120 views at 16 rays per pixel). Imports neither Warp nor torch.
"""

from __future__ import annotations

import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from .errors import ConfigError

__all__ = ["JobEstimate", "available_memory_bytes", "check_dataset_job", "dataset_estimate", "free_disk_bytes"]

CPU_VIEWS_PER_S = 16.0
"""Views per second of one CPU core at 16 rays per pixel (measured 15.3 on the project's CPU)."""
GPU_VIEWS_PER_S = 1500.0
"""Views per second of one GPU at 16 rays per pixel (measured 1,271 on an H200, 1,452 on an H100)."""
REFERENCE_RAYS_PER_PIXEL = 16
"""Rays per pixel at which those rates were measured (4 per range bin x 4 along track)."""
HOST_BYTES_PER_TARGET = 512
"""Host memory per target that a dataset job holds for the whole store (its scene record, seeds,
split and checksum: a few hundred bytes)."""
MAX_DAYS = 7.0
"""Longest job the CLIs start: one week at the optimistic rate."""


@dataclass(frozen=True)
class JobEstimate:
    """What a job needs at least."""

    memory_bytes: float
    """host memory [B]"""
    disk_bytes: float
    """written to disk, uncompressed [B]"""
    duration_s: float
    """wall time at the optimistic rate [s]"""

    def describe(self) -> str:
        """``memory X, disk Y, time Z`` in readable units."""
        return f"memory {_bytes(self.memory_bytes)}, disk {_bytes(self.disk_bytes)}, time {_duration(self.duration_s)}"


def _bytes(value: float) -> str:
    for unit in ("B", "KB", "MB", "GB", "TB", "PB"):
        if value < 1000 or unit == "PB":
            return f"{value:,.3g} {unit}"
        value /= 1000
    return f"{value:.3g} PB"  # pragma: no cover - the loop returns


def _duration(seconds: float) -> str:
    for unit, size in (("years", 365.25 * 86400), ("days", 86400), ("h", 3600), ("min", 60)):
        if seconds >= size:
            return f"{seconds / size:,.3g} {unit}"
    return f"{seconds:.3g} s"


def available_memory_bytes() -> float:
    """Physical memory of this machine [B] (infinite where the OS does not say)."""
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return float("inf")


def free_disk_bytes(path: str | os.PathLike) -> float:
    """Free space [B] on the file system that would hold ``path`` (its nearest existing folder).

    Infinite when unknown: the folder cannot be read, or its file system reports no size at all (a
    pseudo file system such as /proc, where creating the output then fails with its own error).
    """
    folder = Path(path).absolute()
    while not folder.exists() and folder.parent != folder:
        folder = folder.parent
    try:
        usage = shutil.disk_usage(folder)
    except OSError:
        return float("inf")
    return float(usage.free) if usage.total > 0 else float("inf")


def dataset_estimate(*, target_count: int, view_count: int, image_size: int, image_bytes: int, rays_per_pixel: int,
                     views_per_s_at_reference: float) -> JobEstimate:
    """What a dataset store needs at least.

    Args:
        target_count, view_count: the store's N and K.
        image_size: pixels per side of a view.
        image_bytes: bytes per stored image pixel (2 for float16, 4 for float32); labels add 1.
        rays_per_pixel: rays per range bin x rays along track.
        views_per_s_at_reference: the devices' combined rate at 16 rays per pixel.
    """
    views = float(target_count) * view_count
    pixels = float(image_size) ** 2
    rate = views_per_s_at_reference * REFERENCE_RAYS_PER_PIXEL / rays_per_pixel
    return JobEstimate(memory_bytes=float(target_count) * HOST_BYTES_PER_TARGET,
                       disk_bytes=views * pixels * (image_bytes + 1), duration_s=views / rate)


def check_dataset_job(*, target_count: int, view_count: int, image_size: int, image_bytes: int, rays_per_pixel: int,
                      device_kind: str, workers: int, out: str | os.PathLike) -> JobEstimate:
    """Refuse a dataset job that this machine cannot hold or finish within :data:`MAX_DAYS`.

    Args:
        device_kind: ``cpu`` or ``cuda`` (the rate of one worker).
        workers: Ray workers (each with its own device), or 1.
        out: the store's folder (its file system's free space counts).

    Raises:
        ConfigError: one line with the flags, the estimate and the limit that fails.
    """
    rate = (GPU_VIEWS_PER_S if device_kind == "cuda" else CPU_VIEWS_PER_S) * max(workers, 1)
    estimate = dataset_estimate(target_count=target_count, view_count=view_count, image_size=image_size,
                                image_bytes=image_bytes, rays_per_pixel=rays_per_pixel,
                                views_per_s_at_reference=rate)
    flags = f"--targets {target_count} --views {view_count} at {rays_per_pixel} rays per pixel"
    memory, disk = available_memory_bytes(), free_disk_bytes(out)
    if estimate.memory_bytes > memory:
        raise ConfigError(f"{flags} needs at least {estimate.describe()}; this machine has {_bytes(memory)} of "
                          "memory: make fewer targets (several stores)")
    if estimate.disk_bytes > disk:
        raise ConfigError(f"{flags} needs at least {estimate.describe()}; {out} has {_bytes(disk)} free: make fewer "
                          "targets or free space")
    if estimate.duration_s > MAX_DAYS * 86400:
        raise ConfigError(f"{flags} needs at least {estimate.describe()} on {max(workers, 1)} {device_kind} "
                          f"worker(s), over the {MAX_DAYS:g}-day limit: fewer targets or rays, or more workers")
    return estimate
