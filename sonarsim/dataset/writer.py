"""Rendering targets and writing them into a store, a whole unit (shard) per file.

The main thread renders batches of targets (the renderer overlaps the next batch's scene building
and the device-to-host copy with the device's work) and copies each target's views, as rendered
(float32), into the buffer of its unit (a unit wholly inside one batch skips that copy: its slice of
the batch is the unit's buffer); a full unit goes to a thread pool sized to the machine,
which converts it to the store's dtype (numpy releases the GIL for the cast, so the float16
conversion, the slowest host step when the main thread did it, runs on every core), hashes every
target (the completion records, from the bytes in memory), compresses the chunks, and writes the
unit's images and labels files and then its checksum file, each to a temporary name, flushed and
renamed. A written unit's buffers stage a later unit (fresh memory would cost page faults). A target is done once its checksum file is in place, which
happens only after its images and labels files are; a job killed at any moment leaves whole files
only, and the next run writes every unit without a checksum file again, to the same bytes.
"""

from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_bytes
from sonarsim.core.errors import DatasetError
from sonarsim.core.storable import unstorable_value
from sonarsim.dataset.config import DatasetConfig
from sonarsim.dataset.integrity import encode_chunk, store_key, target_record, thread_count, unit_file_bytes
from sonarsim.dataset.layout import StoreLayout, fsync_dir
from sonarsim.dataset.seeds import TargetDraw, draw_target
from sonarsim.oid.render import SideScanRenderer


def _render_job(config: DatasetConfig, draws: Sequence[TargetDraw]) -> tuple:
    """(specs, scene_index, heading_rad, seeds, noise_level) of every view of some targets, for the
    renderer (noise_level None: the sonar's own for every view)."""
    thetas_deg = np.concatenate([d.thetas_deg for d in draws])
    noise = None if config.scene.view_noise_level is None else np.concatenate([d.noise_levels for d in draws])
    return (
        [d.scene for d in draws],
        np.repeat(np.arange(len(draws)), config.view_count),
        # Reduce in degrees, exactly, as render_views does, so theta + 360 casts the same rays.
        np.radians(np.mod(thetas_deg, 360.0)),
        np.concatenate([d.speckle_seeds for d in draws]),
        noise,
    )


def check_fits_dtype(image: np.ndarray, dtype: str) -> None:
    """Refuse images the store's dtype cannot hold (a float16 overflow would store inf silently):
    the physical model keeps glints unclipped, so a strong one could exceed float16's 65504."""
    if image.size == 0 or np.dtype(dtype).kind != "f":
        return
    largest = float(np.max(image))
    limit = float(np.finfo(dtype).max)
    if not largest <= limit:
        raise DatasetError(f"a rendered pixel reads {largest:.4g} image units, more than dtype {dtype} holds "
                           f"({limit:.4g}): make the store with dtype float32")


def _stored_form(config: DatasetConfig, target_count: int, image: np.ndarray, labels: np.ndarray):
    """Rendered [view, H, W] arrays as the store holds them: [B, K, H, W] in the store's dtypes.

    Copies: the renderer's host arrays may alias its buffers, which the next launch reuses.
    """
    shape = (target_count, config.view_count, *config.image_shape)
    check_fits_dtype(image, config.dtype)
    return (
        np.array(image, dtype=config.dtype, copy=True).reshape(shape),
        np.array(labels, dtype=np.uint8, copy=True).reshape(shape),
    )


def render_draws(renderer, config: DatasetConfig, draws: Sequence[TargetDraw]) -> tuple[np.ndarray, np.ndarray]:
    """Render every view of some targets in one launch.

    Args:
        renderer: a ``SideScanRenderer`` built with ``config.sonar``.
        config: the dataset config (views per target, image dtype).
        draws: the targets.

    Returns:
        images: [B, K, H, W] in ``config.dtype``, linear intensity; labels: uint8 [B, K, H, W].
    """
    ((image, labels),) = list(renderer.render_many([_render_job(config, draws)]))
    return _stored_form(config, len(draws), image, labels)


def write_unit(root: Path, layout: StoreLayout, unit: int, images: np.ndarray, labels: np.ndarray,
               dtype: str, key: bytes) -> dict[str, float]:
    """Convert one unit's images to the store's ``dtype``; hash, compress and write the unit: images
    and labels files, then the checksum file.

    Args:
        key: the store's ``integrity.store_key`` (the records bind it and each target's index).

    Returns:
        Seconds spent converting (cast_s), hashing, compressing and writing (for profiles).
    """
    began = time.perf_counter()
    with np.errstate(over="ignore", invalid="ignore"):  # an overflow is refused below, by value
        rendered, images = images, images.astype(dtype, copy=False)
    staged = time.perf_counter()
    first = unit * layout.unit_targets  # the unit's first target
    bad = unstorable_value(rendered, images)
    if bad is not None:  # refused before any file of the unit is written: the store stays resumable
        (target, view, ping, column), value, why = bad
        raise DatasetError(f"target {first + target} view {view}: intensity {value:g} at ping {ping}, bin {column} {why}; "
                           f"nothing of its shard was written. Such values do not belong in a store: lower the noise "
                           f"level, or make a dtype float32 store (another out_path)", fields=('dtype', 'out_path'))
    records = [target_record(key, first + i, im, lb) for i, (im, lb) in enumerate(zip(images, labels))]
    hashed = time.perf_counter()
    files = {
        "images": unit_file_bytes(layout, [encode_chunk(im) for im in images]),
        "labels": unit_file_bytes(layout, [encode_chunk(lb) for lb in labels]),
        "checksum": unit_file_bytes(layout, [encode_chunk(r) for r in records]),
    }
    compressed = time.perf_counter()
    for name in ("images", "labels"):
        target = root / layout.unit_key(name, 4, unit)
        atomic_write_bytes(target, files[name])
        fsync_dir(target.parent)
    atomic_write_bytes(root / layout.unit_key("checksum", 2, unit), files["checksum"])
    return {"cast_s": staged - began, "hash_s": hashed - staged, "compress_s": compressed - hashed, "write_s": time.perf_counter() - compressed}


def unit_folders(root: Path, layout: StoreLayout, units: Sequence[int]) -> None:
    """Create the folders of the units' files up front (from one thread)."""
    for unit in units:
        for name, ndim in (("images", 4), ("labels", 4), ("checksum", 2)):
            (root / layout.unit_key(name, ndim, unit)).parent.mkdir(parents=True, exist_ok=True)


def unit_runs(batch: Sequence[int], layout: StoreLayout) -> list[tuple[int, int]]:
    """[pos, stop) runs of a batch (sorted targets) whose targets are consecutive and of one unit."""
    runs, pos = [], 0
    for k in range(1, len(batch) + 1):
        if k == len(batch) or batch[k] != batch[k - 1] + 1 or layout.unit_of(batch[k]) != layout.unit_of(batch[pos]):
            runs.append((pos, k))
            pos = k
    return runs


class TargetRenderer:
    """Renders targets and writes them into a store, unit by unit (see the module's docstring)."""

    def __init__(
        self,
        config: DatasetConfig,
        path: str | os.PathLike,
        layout: StoreLayout,
        *,
        device: str,
        batch_targets: int,
        cpu_threads: int | None = None,
        write_threads: int | None = None,
        host=None,
    ):
        """
        Args:
            config: the store's config.
            path: the store (created already).
            layout: the store's layout.
            device: Warp device.
            batch_targets: targets per launch.
            cpu_threads: CPU threads per launch (default: all cores; a Ray task uses its share).
            write_threads: threads hashing, compressing and writing (default: the machine's cores).
            host: a ``HostPool`` that builds the target meshes of the coming launches in worker
                processes (None: the renderer builds them while the device works).
        """
        self.config = config
        self.root = Path(path)
        self.layout = layout
        self.batch_targets = batch_targets
        self.renderer = SideScanRenderer(config.sonar, device=device, cpu_threads=cpu_threads)
        self.write_threads = write_threads or thread_count()
        self.host = host
        self.key = store_key(config)
        self.profile = {"render_s": 0.0, "stage_s": 0.0, "cast_s": 0.0, "hash_s": 0.0, "compress_s": 0.0, "write_s": 0.0, "wait_s": 0.0}
        """Seconds: rendering (the main thread in the renderer, host_copy_wait_s of it waiting for
        device-to-host copies), staging (the main thread's copies into unit buffers), and summed
        over the pool's threads converting to the store's dtype, hashing, compressing, writing;
        wait_s: the main thread waiting for the pool."""

    def _unit_buffers(self, unit: int, spare: list) -> dict:
        """A unit's staging buffers: a written unit's, where one of the same shape is spare (reusing
        them spares the main thread the page faults of fresh memory, about half of a copy's time),
        else new ones."""
        first, stop = self.layout.unit_range(unit, self.config.target_count)
        shape = (stop - first, self.config.view_count, *self.config.image_shape)
        if spare and spare[-1][0].shape == shape:
            images, labels = spare.pop()
        else:
            images, labels = np.empty(shape, dtype=np.float32), np.empty(shape, dtype=np.uint8)
        return {"first": first, "left": stop - first, "images": images, "labels": labels}

    def _jobs(self, batches: list[list[int]], draw: Callable[[int], TargetDraw]):
        """The renderer's jobs, one per batch; their host work made ahead by the host pool."""
        from sonarsim.dataset.hostpool import HostPool

        host = self.host or HostPool(0)
        draws = ([draw(n) for n in batch] for batch in batches)
        yield from host.prepared_jobs(self.config.sonar, (_render_job(self.config, batch) for batch in draws))

    def run(self, indices: Sequence[int], draw: Callable[[int], TargetDraw], on_done: Callable[[int], None] | None = None) -> int:
        """Render and write whole units; ``on_done(targets)`` as each unit's checksum file lands.

        ``indices`` must be every target of the units they touch.
        """
        from concurrent.futures import ThreadPoolExecutor

        indices = sorted(int(n) for n in indices)
        units = self.layout.units(indices, self.config.target_count)
        if sum(len(range(*self.layout.unit_range(u, self.config.target_count))) for u in units) != len(indices):
            raise DatasetError("internal: targets to render must fill whole shards")
        unit_folders(self.root, self.layout, units)
        batches = [indices[i : i + self.batch_targets] for i in range(0, len(indices), self.batch_targets)]
        jobs = self._jobs(batches, draw)
        buffers: dict[int, dict] = {}
        pending: deque = deque()
        k = self.config.view_count

        spare: list[tuple[np.ndarray, np.ndarray]] = []  # buffers of written units, free again

        def finish(future, buf: dict) -> None:
            began = time.perf_counter()
            for key, value in future.result().items():
                self.profile[key] += value
            self.profile["wait_s"] += time.perf_counter() - began
            if buf.get("staged", True):  # a slice of a rendered batch is not a buffer to reuse
                spare.append((buf["images"], buf["labels"]))
            if on_done:
                on_done(len(buf["images"]))

        with ThreadPoolExecutor(max_workers=self.write_threads, thread_name_prefix="dataset-writer") as pool:
            rendered = iter(self.renderer.render_many(jobs))
            for batch in batches:
                began = time.perf_counter()
                image, labels = next(rendered)
                staged = time.perf_counter()
                self.profile["render_s"] += staged - began
                image = image.reshape(len(batch), k, *self.config.image_shape)
                labels = labels.reshape(len(batch), k, *self.config.image_shape)
                for pos, stop in unit_runs(batch, self.layout):
                    unit = self.layout.unit_of(batch[pos])
                    if unit not in buffers and (batch[pos], batch[stop - 1] + 1) == self.layout.unit_range(unit, self.config.target_count):
                        # The whole unit is in this batch: its slice of the batch (the renderer's copy,
                        # the caller's own) goes to the pool as it is, with no staging copy.
                        whole = {"images": image[pos:stop], "labels": labels[pos:stop], "staged": False}
                        future = pool.submit(write_unit, self.root, self.layout, unit, whole["images"], whole["labels"],
                                             self.config.dtype, self.key)
                        pending.append((future, whole))
                        continue
                    # One copy per run of a unit's targets, not one per target: each copy hands the
                    # GIL to the busy write pool and waits to get it back (benchmarks/staging.py).
                    buf = buffers.get(unit) or buffers.setdefault(unit, self._unit_buffers(unit, spare))
                    at = batch[pos] - buf["first"]
                    buf["images"][at : at + stop - pos] = image[pos:stop]
                    buf["labels"][at : at + stop - pos] = labels[pos:stop]
                    buf["left"] -= stop - pos
                    if buf["left"] == 0:
                        del buffers[unit]
                        future = pool.submit(write_unit, self.root, self.layout, unit, buf["images"], buf["labels"],
                                             self.config.dtype, self.key)
                        pending.append((future, buf))
                self.profile["stage_s"] += time.perf_counter() - staged
                while len(pending) > 2 * self.write_threads or (pending and pending[0][0].done()):
                    finish(*pending.popleft())
            while pending:
                finish(*pending.popleft())
        self.profile["host_copy_wait_s"] = self.renderer.host_copy_wait_s
        return len(indices)


def render_shard(
    config: DatasetConfig,
    path: str | os.PathLike,
    indices: Sequence[int],
    layout: dict,
    *,
    device: str,
    batch_targets: int,
    cpu_threads: int | None = None,
) -> int:
    """Render and write some whole units of an existing store (the body of a Ray task).

    Returns:
        The number of targets written.
    """
    writer = TargetRenderer(config, path, StoreLayout.from_attrs(layout), device=device, batch_targets=batch_targets,
                            cpu_threads=cpu_threads, write_threads=cpu_threads)
    return writer.run(indices, lambda n: draw_target(config, n))


__all__ = ["TargetRenderer", "render_draws", "render_shard", "write_unit"]
