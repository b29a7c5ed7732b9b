"""The host's share of a dataset job, spread over processes: drawing targets, their metadata, and
each launch's host work (target meshes, the views' pass geometry: ``render_stream.prepare_job``),
a launch split in pieces over the workers so that even the first one is ready soon.

These are Python (scene sampling, rock meshes), so threads would share one core; a pool of worker
processes runs them on all of the machine's cores while the main process feeds the device. Every
result is a pure function of (config, target indices), so the store does not depend on whether
or how a pool was used. The workers are forked when the pool is made, which ``generate_dataset``
does before Warp, zarr or any thread of its own has started, and they never touch a device.
"""

from __future__ import annotations

import multiprocessing
import os
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from sonarsim.dataset.config import DatasetConfig
from sonarsim.dataset.seeds import TargetDraw, draw_target, metadata_arrays
from sonarsim.world.scene import sample_scene
from sonarsim.world.targets import CLASS_NAMES

MIN_TARGETS = 256
"""Jobs of fewer targets run this work in the main process (starting a pool costs more)."""
_GLOBAL_ARRAYS = ("split", "range_m", "along_m")
"""Metadata that is not per target (drawn once for the whole store)."""


def _draw_chunk(config: DatasetConfig, first: int, stop: int) -> tuple[list[TargetDraw], dict[str, np.ndarray]]:
    draws = [draw_target(config, n) for n in range(first, stop)]
    rows = metadata_arrays(config, draws)
    return draws, {name: values for name, values in rows.items() if name not in _GLOBAL_ARRAYS}


def _draws_of(config: DatasetConfig, indices: list[int]) -> list[TargetDraw]:
    return [draw_target(config, n) for n in indices]


MIN_PIECE_SCENES = 16
"""A launch's scenes are prepared in pieces of at least this many (fewer cost more in transfers)."""


def _prepare(specs):
    from sonarsim.oid.render import SideScanRenderer

    return SideScanRenderer.prepare_scenes(specs)


def _prepare_views(sonar, seeds):
    from sonarsim.oid.render_stream import prepare_views

    return prepare_views(sonar, seeds)


def _pieces(count: int, pieces: int) -> list[tuple[int, int]]:
    bounds = np.linspace(0, count, pieces + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def _warm_up() -> None:
    """Import and build once, before forking, what every worker would otherwise do itself (the
    renderer's modules, the unit meshes of every class)."""
    from sonarsim.oid.render import SideScanRenderer

    SideScanRenderer.prepare_scenes([sample_scene(np.random.default_rng(0), name) for name in CLASS_NAMES])


def _noop() -> int:
    return os.getpid()


def default_processes(target_count: int) -> int:
    """Worker processes for a job: none for small jobs, else one per core (at most 16)."""
    cores = os.cpu_count() or 1
    return 0 if target_count < MIN_TARGETS or cores < 2 else min(cores, 16)


class HostPool:
    """Worker processes for draws, metadata and target meshes (``processes`` 0: this process)."""

    def __init__(self, processes: int):
        self.processes = processes
        self._pool = None
        if processes > 0:
            _warm_up()
            self._pool = ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("fork"))
            # With fork, every worker starts on the first submission: do it now, before threads exist.
            self._pool.submit(_noop).result()

    @property
    def executor(self) -> ProcessPoolExecutor | None:
        """The worker processes, for other work of the same job (``integrity.check_targets``), or
        None without a pool."""
        return self._pool

    def draws_and_metadata(self, config: DatasetConfig) -> tuple[list[TargetDraw], dict[str, np.ndarray]]:
        """Every target's draw and the store's metadata arrays, as ``metadata_arrays`` gives them."""
        count = config.target_count
        if self._pool is None:
            draws = [draw_target(config, n) for n in range(count)]
            return draws, metadata_arrays(config, draws)
        step = max(1, -(-count // (4 * self.processes)))
        bounds = [(first, min(first + step, count)) for first in range(0, count, step)]
        parts = list(self._pool.map(_draw_chunk, [config] * len(bounds), *zip(*bounds)))
        draws = [d for part, _ in parts for d in part]
        whole = metadata_arrays(config, draws[:1])  # the arrays that are not per target, and the order
        metadata = {}
        for name, values in whole.items():
            metadata[name] = values if name in _GLOBAL_ARRAYS else np.concatenate([rows[name] for _, rows in parts])
        return draws, metadata

    def draws(self, config: DatasetConfig, indices: Sequence[int]) -> list[TargetDraw]:
        """``draw_target`` of each index, in order (in pieces over the workers)."""
        indices = [int(n) for n in indices]
        if self._pool is None or len(indices) < 2 * MIN_PIECE_SCENES:
            return _draws_of(config, indices)
        pieces = _pieces(len(indices), min(self.processes, len(indices) // MIN_PIECE_SCENES))
        parts = self._pool.map(_draws_of, [config] * len(pieces), [indices[a:b] for a, b in pieces])
        return [d for part in parts for d in part]

    def prepared_jobs(self, sonar, jobs, ahead: int | None = None) -> Iterator:
        """Render jobs (as ``SideScanRenderer.render_many`` takes them) with their host work done
        (``render_stream.prepare_job``), in order: each job's scenes and views split in pieces over
        the workers, ``ahead`` jobs in flight. Without a pool, the jobs as given (the renderer's
        own thread then does that work while the device renders).

        Args:
            sonar: the renderer's ``SonarConfig`` (the physical model's views need it).
            jobs: iterable of (specs, scene_index, heading_rad, seeds[, noise_level]).
        """
        if self._pool is None:
            yield from jobs
            return
        from sonarsim.oid.render_stream import merge_scenes, merge_views

        ahead = ahead or 2
        pending: deque = deque()

        def submit(job):
            specs, scene_index, heading_rad, seeds, *noise = job
            pieces = max(1, min(self.processes, len(specs) // MIN_PIECE_SCENES))
            scenes = [self._pool.submit(_prepare, list(specs[a:b])) for a, b in _pieces(len(specs), pieces)]
            views = ([self._pool.submit(_prepare_views, sonar, np.asarray(seeds)[a:b]) for a, b in _pieces(len(seeds), pieces)]
                     if sonar.is_physical else [])
            return scenes, views, (scene_index, heading_rad, seeds, *noise)

        def collect(item):
            scenes, views, rest = item
            prepared = merge_scenes([f.result() for f in scenes])
            if views:
                prepared.views = merge_views([f.result() for f in views])
            return (prepared, *rest)

        for job in jobs:
            pending.append(submit(job))
            if len(pending) >= ahead:
                yield collect(pending.popleft())
        while pending:
            yield collect(pending.popleft())

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None

    def __enter__(self) -> "HostPool":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["HostPool", "default_processes"]
