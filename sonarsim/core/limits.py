"""Up-front estimates of what a job needs (memory, disk, time), so that an impossible one is refused
in a second with the estimate, not after hours or a MemoryError.

The estimates are deliberately optimistic (the job surely needs at least this much), so a refusal
is never wrong; a job that passes may still need more. Rates are the measured ones recorded in
``results/performance/README.md`` (120 x 120 views at 16 rays per pixel). Imports neither Warp nor torch.
"""

from __future__ import annotations

import math
import os
import shutil
from dataclasses import dataclass
from pathlib import Path

from sonarsim.core.errors import ConfigError

__all__ = ["JobEstimate", "available_memory_bytes", "check_dataset_job", "check_swath_job", "dataset_estimate",
           "check_worker_processes", "free_disk_bytes", "rays_per_s", "swath_estimate"]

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
WORKER_PROCESS_BYTES = 100e6
"""Host memory of one worker process at least (a Python interpreter with numpy and Warp or torch
resident: a few hundred MB each)."""
SWATH_NAV_BYTES_PER_PING = 8 * 8
"""Host memory per ping of a swath line: its navigation, eight float64 arrays (the renderer and the
store each compute it, and the motion model holds temporaries: this counts one copy)."""
SWATH_DEVICE_BYTES_PER_CELL = 4 + 8 + 4 + 4 + 4 + 1
"""Renderer buffers per (ping, side, bin) cell of a block: energy (float32 and int64 fixed point),
hits, lost, image, labels."""
SWATH_COHERENT_BYTES_PER_CELL = 4 + 8 + 4
"""More per cell for survey physics 'physical-2': the specular energy (float32 and int64 fixed point)
and the noise floor of the physical finalisation."""
SWATH_HOST_BYTES_PER_CELL = 4 + 1
"""Host copies per cell of a block: the image (float32) and the labels (uint8)."""
SWATH_TILE_BYTES_PER_VERTEX = 12 + 24
"""Terrain tile per grid vertex: its position (3 float32) and two triangles' indices (6 int32); the
BVH comes on top."""
SWATH_BYTES_PER_TARGET = 1000
"""Host memory per survey target: its record and its triangle mesh (hundreds of vertices)."""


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
    """Memory this machine can give a new job now [B]: ``MemAvailable`` of ``/proc/meminfo``, else
    psutil's ``available``, else the physical memory; infinite where the OS does not say."""
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return float(line.split()[1]) * 1024.0
    except (OSError, ValueError, IndexError):
        pass
    try:
        import psutil

        return float(psutil.virtual_memory().available)
    except Exception:  # noqa: BLE001 - not installed, or the OS does not say
        pass
    try:
        return float(os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, OSError, ValueError):
        return float("inf")


def rays_per_s(device_kind: str, workers: int = 1) -> float:
    """Optimistic ray-casting rate [rays/s] of ``workers`` devices of one kind (``cpu``: one core each;
    ``cuda``: one GPU each): the OID views' rate at :data:`REFERENCE_RAYS_PER_PIXEL` over 120 x 120 pixels."""
    views = GPU_VIEWS_PER_S if device_kind == "cuda" else CPU_VIEWS_PER_S
    return views * REFERENCE_RAYS_PER_PIXEL * 120 * 120 * max(workers, 1)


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
                      device_kind: str, workers: int, out: str | os.PathLike,
                      rays: tuple[int, int] | None = None) -> JobEstimate:
    """Refuse a dataset job that this machine cannot hold or finish within :data:`MAX_DAYS`.

    Args:
        device_kind: ``cpu`` or ``cuda`` (the rate of one worker).
        workers: Ray workers (each with its own device), or 1.
        out: the store's folder (its file system's free space counts).
        rays: (rays per range bin, rays along track), named in the message where given.

    Raises:
        ConfigError: one line with the flags, the estimate and the limit that fails.
    """
    rate = (GPU_VIEWS_PER_S if device_kind == "cuda" else CPU_VIEWS_PER_S) * max(workers, 1)
    estimate = dataset_estimate(target_count=target_count, view_count=view_count, image_size=image_size,
                                image_bytes=image_bytes, rays_per_pixel=rays_per_pixel,
                                views_per_s_at_reference=rate)
    flags = f"--targets {target_count} --views {view_count} at {rays_per_pixel} rays per pixel"
    if rays is not None:
        flags += f" (--rays-per-bin {rays[0]} x --along-track-rays {rays[1]})"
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


def swath_estimate(config, *, line_lengths_m, target_count: int, device_kind: str, cpu_cores: int | None = None,
                   image_bytes: int = 2, tile_spacing_m: float | None = None) -> JobEstimate:
    """What rendering survey lines needs at least (``sonarsim.survey.spec.render_survey``).

    Memory: the longest line's navigation, the block buffers (on the host for ``cpu``; their host
    copies for ``cuda``) and the targets. Work: two sides per ping, ``rays_per_bin`` rays per bin
    beyond the nadir (the fan starts at 0.9 of the height from bottom) times ``along_track_rays``.

    Args:
        config: a ``sonarsim.survey.spec.SwathConfig`` (range, bins, speed, rays, block size).
        line_lengths_m: length of each survey line [m].
        target_count: targets on the seabed.
        device_kind: ``cpu`` or ``cuda``.
        cpu_cores: cores a CPU render uses (default: this machine's).
        image_bytes: bytes per stored sample (2 for float16); labels add 1. The store compresses, so
            the disk figure (uncompressed) is reported, not checked.
        tile_spacing_m: grid spacing of the terrain tiles [m] (default: ``terrain_resolution_m``;
            a flat seabed's is coarser). A tile covers a block's track and both swaths.
    """
    spacing_m = config.speed_mps * 2.0 * config.range_m / 1500.0
    pings = [math.floor(float(length) / spacing_m) + 1.0 for length in line_lengths_m]
    bins = math.ceil(config.range_m / config.bin_size_m - 1e-9)
    fan_bins = max(bins - math.floor(0.9 * config.altitude_m / config.bin_size_m), 1)
    block = min(float(config.block_pings), max(pings, default=1.0))
    cells = float(config.block_pings) * 2 * bins
    spacing = config.terrain_resolution_m if tile_spacing_m is None else tile_spacing_m
    margin_m = config.range_m * math.sin(min(math.radians(config.beam_width_horizontal_deg) / 2, math.pi / 4))
    tile_vertices = ((block - 1) * spacing_m + 2 * margin_m) / spacing * (2 * (config.range_m + margin_m)) / spacing
    per_cell = SWATH_DEVICE_BYTES_PER_CELL
    if getattr(config, "physics_version", "legacy") != "legacy":
        per_cell += SWATH_COHERENT_BYTES_PER_CELL
    on_device = cells * per_cell + tile_vertices * SWATH_TILE_BYTES_PER_VERTEX
    memory = (max(pings, default=0.0) * SWATH_NAV_BYTES_PER_PING + float(target_count) * SWATH_BYTES_PER_TARGET
              + block * 2 * bins * SWATH_HOST_BYTES_PER_CELL + (on_device if device_kind == "cpu" else 0.0))
    rays = sum(pings) * 2.0 * fan_bins * config.rays_per_bin * config.along_track_rays
    workers = (cpu_cores or os.cpu_count() or 1) if device_kind == "cpu" else 1
    return JobEstimate(memory_bytes=memory, disk_bytes=sum(pings) * 2.0 * bins * (image_bytes + 1),
                       duration_s=rays / rays_per_s(device_kind, workers))


def check_swath_job(config, *, line_lengths_m, target_count: int, device_kind: str,
                    tile_spacing_m: float | None = None, device_free_bytes: float | None = None) -> JobEstimate:
    """Refuse survey lines this machine cannot hold or render within :data:`MAX_DAYS`
    (:func:`swath_estimate`); every field it reads is named in the message. With ``device_free_bytes``
    (a GPU's free memory [B]), the block buffers and the terrain tile must also fit the GPU.

    Raises:
        ConfigError: one line with the sizes, the estimate and the limit that fails.
    """
    estimate = swath_estimate(config, line_lengths_m=line_lengths_m, target_count=target_count, device_kind=device_kind,
                              tile_spacing_m=tile_spacing_m)
    sizes = (f"{len(line_lengths_m)} line(s) of {sum(map(float, line_lengths_m)):,.6g} m at speed_mps {config.speed_mps:g}, "
             f"range_m {config.range_m:g}, bin_size_m {config.bin_size_m:g}, block_pings {config.block_pings}, "
             f"rays_per_bin {config.rays_per_bin} x along_track_rays {config.along_track_rays}, target_count {target_count:,}")
    memory = available_memory_bytes()
    fix = "fewer pings per block, a shorter range, a higher speed, fewer targets or shorter lines"
    if estimate.memory_bytes > memory:
        raise ConfigError(f"{sizes} need at least {estimate.describe()}; this machine has {_bytes(memory)} of memory "
                          f"available: {fix}")
    if device_kind == "cuda" and device_free_bytes is not None:
        on_device = swath_estimate(config, line_lengths_m=line_lengths_m, target_count=0, device_kind="cpu",
                                   tile_spacing_m=tile_spacing_m).memory_bytes  # the CPU count: buffers on the device
        if on_device > device_free_bytes:
            raise ConfigError(f"{sizes} need at least {_bytes(on_device)} of GPU memory for a block; the GPU has "
                              f"{_bytes(device_free_bytes)} free: {fix}")
    if estimate.duration_s > MAX_DAYS * 86400:
        raise ConfigError(f"{sizes} need at least {estimate.describe()} on {device_kind}, over the {MAX_DAYS:g}-day "
                          "limit: fewer rays, shorter lines or a GPU")
    return estimate


def check_worker_processes(workers: int | None, what: str = "workers") -> float:
    """Refuse ``workers`` local worker processes (Ray workers, data loaders) that this machine's
    memory cannot hold, at :data:`WORKER_PROCESS_BYTES` each; returns the estimate [B].

    Args:
        workers: processes started on this machine (None or < 2: none beyond this one).
        what: the field's name in the message.

    Raises:
        ConfigError: one line with the count, the estimate and the memory available.
    """
    count = float(workers or 0)
    memory = count * WORKER_PROCESS_BYTES
    available = available_memory_bytes()
    if memory > available:
        raise ConfigError(f"{what} {workers} local processes need at least {_bytes(memory)} of memory; this machine has "
                          f"{_bytes(available)} available: use fewer workers (a few per core)")
    return memory
