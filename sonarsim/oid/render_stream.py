"""Streams of render batches: each batch's host work and uploads overlapped with the device's
rendering of the batch before.

A batch's work has three parts:
  - host: the target meshes (``SideScanRenderer.prepare_scenes``) and, for the physical model,
    every view's pass geometry, motion and noise floor (``prepare_views``); pure functions of the
    job, so they can run in a thread or in worker processes (``dataset.hostpool``);
  - building: terrain, uploads and BVHs (``build_scenes``), the views' arguments (``upload_views``);
  - launches (``launch``) and the copy of images and labels into pinned host buffers.

``render_stream`` runs them as a pipeline. A producer thread does the host part two jobs ahead
(or passes on what a host pool made). On CUDA, building and uploads run on a stream of their own:
a copy from pageable host memory and the terrain summary read back wait for the work queued
before them on their stream, so on the render stream they would wait for the whole render of the
batch before, leaving the device idle while the host then does the rest. The render waits on the
build's event; the copies into pinned buffers (two slots, one filled while the caller reads the
other) are queued after the launches and waited for only when the batch is handed over, one batch
later. A batch's scenes and inputs are held until its copies are done, so the stream-ordered
allocator never frees memory a queued launch still reads. The renderer's scratch and output
buffers, and the pinned slots, are of fixed capacity, allocated at the first (largest) batch.

``render_serial`` is the reference: one batch after another, host work inline. Every view is a pure
function of its inputs, so both give the same bytes (tests/test_render_stream.py).
"""

from __future__ import annotations

import contextlib
import queue
import threading
import time
from dataclasses import dataclass, replace

import numpy as np
import warp as wp

from sonarsim.physics import pass_geometry
from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.world.scene import SceneSpec
from sonarsim.world.targets import target_mesh

_END = object()


@dataclass
class PreparedScenes:
    """Host-side half of a scene batch: target meshes at rest on z = 0, grouped by scene."""

    specs: list[SceneSpec]
    target_points: np.ndarray
    """float32 [P, 3] [m]."""
    target_faces: np.ndarray
    """int32 [3 F], indices into target_points."""
    target_groups: np.ndarray
    """int32 [F]: the scene of each face."""
    vertex_scene: np.ndarray
    """int [P]: the scene of each vertex."""
    target_top_m: np.ndarray
    """float32 [scene]: highest target point above its resting height [m]."""
    target_radius_m: np.ndarray
    """float32 [scene]: horizontal reach of each target from its centre [m]."""
    host_s: float
    """Seconds this took."""
    views: object = None
    """``render_stream.PreparedViews`` of the job's views, made ahead with the meshes (None: at render)."""


def prepare_scenes(specs: list[SceneSpec]) -> PreparedScenes:
    """Host half of building: target meshes in their resting pose on z = 0 (no device work,
    so it can overlap a render still running on the device, or run in another process)."""
    if not specs:
        raise ConfigError("build_scenes needs at least one scene")
    start = time.perf_counter()
    points, faces, groups = [], [], []
    count = len(specs)
    top = np.empty(count, dtype=np.float32)
    radius = np.empty(count, dtype=np.float32)
    offset = 0
    for s, spec in enumerate(specs):
        p, f = target_mesh(spec.target, ground_height_m=0.0)
        points.append(p)
        faces.append(f + offset)
        groups.append(np.full(len(f), s, dtype=np.int32))
        offset += len(p)
        top[s] = p[:, 2].max()
        radius[s] = np.hypot(p[:, 0], p[:, 1]).max()
    return PreparedScenes(
        specs=list(specs),
        target_points=np.concatenate(points),
        target_faces=np.concatenate(faces).ravel(),
        target_groups=np.concatenate(groups),
        vertex_scene=np.repeat(np.arange(count), [len(p) for p in points]),
        target_top_m=top,
        target_radius_m=radius,
        host_s=time.perf_counter() - start,
    )


@dataclass
class PreparedViews:
    """The physical model's per-view host work (``pass_geometry``), made ahead of the render."""

    seeds: np.ndarray
    """int64 [view]: the seeds these were drawn for (``render`` checks they are the job's)."""
    geometry: np.ndarray
    """float32 [view, pass_geometry.VIEW_COLUMNS]: each view's pass geometry."""
    ping_motion: np.ndarray
    """float32 [view, ping, 2]: heave [m] and roll [rad] of every ping."""
    floor: np.ndarray
    """float32 [view, bin]: noise-equivalent intensity per range bin."""


@dataclass
class ViewInputs:
    """A batch's per-view arguments on the device (``SideScanRenderer.upload_views``)."""

    view_count: int
    fan_count_host: np.ndarray
    """int32 [view]: fan rays of each view (the launch's third dimension is their maximum)."""
    scene: wp.array
    heading: wp.array
    fan_first: wp.array
    fan_count: wp.array
    seed: wp.array
    noise: wp.array
    geometry: wp.array | None = None
    """The physical model's pass geometry, ping motion and noise floor (None for the legacy model)."""
    ping_motion: wp.array | None = None
    floor: wp.array | None = None


def prepare_views(config: SonarConfig, seeds) -> PreparedViews:
    """Pass geometry, ping motion and noise floor of every view (host only: NumPy).

    Args:
        config: the sonar.
        seeds: int [view]: the views' speckle seeds (their motion streams).
    """
    seeds = np.asarray(seeds, dtype=np.int64)
    geometry, ping_motion, _ = pass_geometry.view_geometry(config, seeds)
    floor = pass_geometry.noise_floor_per_bin(config, geometry).astype(np.float32, copy=False)
    return PreparedViews(seeds=seeds, geometry=geometry, ping_motion=ping_motion, floor=floor)


def merge_views(parts: list[PreparedViews]) -> PreparedViews:
    """One ``PreparedViews`` of consecutive pieces' views (the same arrays as made whole)."""
    return PreparedViews(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("seeds", "geometry", "ping_motion", "floor")))


def merge_scenes(parts: list):
    """One ``PreparedScenes`` of consecutive pieces' scenes, equal array for array to
    ``prepare_scenes`` of all their specs (faces, groups and vertex scenes offset)."""
    points_before = np.cumsum([0] + [len(p.target_points) for p in parts])
    scenes_before = np.cumsum([0] + [len(p.specs) for p in parts])

    def offset(name: str, before: np.ndarray) -> np.ndarray:
        arrays = [getattr(p, name) for p in parts]
        return np.concatenate([a + before[i].astype(a.dtype) for i, a in enumerate(arrays)]).astype(arrays[0].dtype, copy=False)

    return PreparedScenes(
        specs=[s for p in parts for s in p.specs],
        target_points=np.concatenate([p.target_points for p in parts]),
        target_faces=offset("target_faces", points_before),
        target_groups=offset("target_groups", scenes_before),
        vertex_scene=offset("vertex_scene", scenes_before),
        target_top_m=np.concatenate([p.target_top_m for p in parts]),
        target_radius_m=np.concatenate([p.target_radius_m for p in parts]),
        host_s=float(sum(p.host_s for p in parts)),
    )


def prepare_job(config: SonarConfig, job) -> tuple:
    """A render job's host work done: (PreparedScenes with its ``views``, scene_index, heading_rad,
    seeds, noise_level or None). Work already done (a ``PreparedScenes``, its views) is kept."""
    specs, scene_index, heading_rad, seeds, *noise = job
    prepared = specs if isinstance(specs, PreparedScenes) else prepare_scenes(specs)
    if config.is_physical and (prepared.views is None or not np.array_equal(prepared.views.seeds, np.asarray(seeds, dtype=np.int64))):
        prepared = replace(prepared, views=prepare_views(config, seeds))
    return prepared, scene_index, heading_rad, seeds, noise[0] if noise else None


@contextlib.contextmanager
def _producer(config: SonarConfig, jobs, depth: int = 2):
    """Iterate ``prepare_job`` of ``jobs`` made by a thread, ``depth`` jobs ahead of the caller."""
    ready: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def put(item) -> bool:
        while not stop.is_set():
            try:
                ready.put(item, timeout=0.05)
                return True
            except queue.Full:
                continue
        return False

    def produce() -> None:
        try:
            for job in jobs:
                if not put(prepare_job(config, job)):
                    return
            put(_END)
        except BaseException as exc:  # handed to the caller, raised there
            put(exc)

    thread = threading.Thread(target=produce, name="render-host", daemon=True)
    thread.start()

    def items():
        while True:
            item = ready.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    try:
        yield items()
    finally:
        stop.set()
        thread.join()


def render_serial(renderer, jobs):
    """``render_many`` without overlap: each job prepared, built, rendered and copied in turn."""
    for job in jobs:
        prepared, scene_index, heading_rad, seeds, noise = prepare_job(renderer.config, job)
        scenes = renderer.build_scenes(prepared)
        views = renderer.render(scenes, scene_index=scene_index, heading_rad=heading_rad, seeds=seeds,
                                noise_level=noise, views=prepared.views)
        image, labels = views.numpy()
        yield image.copy(), labels.copy()  # the renderer's output buffers are filled again next batch


def render_stream(renderer, jobs):
    """``SideScanRenderer.render_many``'s pipeline (see the module's docstring); yields (image, labels)."""
    device = renderer.device
    with _producer(renderer.config, jobs) as prepared_jobs:
        if device.is_cpu:  # a CPU launch returns when done: the thread's host work overlaps it
            for prepared, scene_index, heading_rad, seeds, noise in prepared_jobs:
                scenes = renderer.build_scenes(prepared)
                views = renderer.render(scenes, scene_index=scene_index, heading_rad=heading_rad, seeds=seeds,
                                        noise_level=noise, views=prepared.views)
                image, labels = views.numpy()
                yield image.copy(), labels.copy()  # the output buffers are filled again next batch
            return
        build = wp.Stream(device)
        render_on = wp.get_stream(device)
        previous = None
        for slot, (prepared, scene_index, heading_rad, seeds, noise) in enumerate(prepared_jobs):
            with wp.ScopedStream(build, sync_enter=False):
                scenes = renderer.build_scenes(prepared)
                inputs = renderer.upload_views(scenes, scene_index=scene_index, heading_rad=heading_rad, seeds=seeds,
                                               noise_level=noise, views=prepared.views)
                built = build.record_event()
            render_on.wait_event(built)
            current = (_copy_to_host(renderer, renderer.launch(scenes, inputs), slot % 2), scenes, inputs)
            del scenes, inputs
            if previous is not None:
                out = _host_arrays(renderer, previous[0])
                previous = None  # its launches and copies are done: its memory may go
                yield out
            previous = current
        if previous is not None:
            out = _host_arrays(renderer, previous[0])
            previous = None
            yield out


def _copy_to_host(renderer, views, slot: int):
    """Queue the copy of a render's outputs into pinned host buffer ``slot`` (two slots: one being
    filled by the device while the host reads the other); what ``_host_arrays`` waits for. Both
    slots are allocated together, at the first (largest) batch, so a later batch never waits for
    the allocation of page-locked memory (about 0.1 s for a 4,096-view slot on an H100 host)."""
    count = views.image.shape[0]
    image, labels = renderer._pinned.get(slot, (None, None))
    if image is None or image.shape[0] < count:
        shape = (count, *views.image.shape[1:])
        for s in (0, 1):
            renderer._pinned[s] = (wp.empty(shape, dtype=float, device="cpu", pinned=True),
                                   wp.empty(shape, dtype=wp.uint8, device="cpu", pinned=True))
        image, labels = renderer._pinned[slot]
    wp.copy(image[:count], views.image)
    wp.copy(labels[:count], views.labels)
    event = wp.get_stream(renderer.device).record_event()  # done once both copies are
    return image, labels, count, event


def _host_arrays(renderer, copied):
    """Wait for a queued copy; copies of the host arrays [view, rows, cols] it filled (the pinned
    slot is filled again two batches later, while a caller such as the dataset writer may still be
    writing what it was handed)."""
    image, labels, count, event = copied
    began = time.perf_counter()
    wp.synchronize_event(event)
    renderer.host_copy_wait_s += time.perf_counter() - began
    return image.numpy()[:count].copy(), labels.numpy()[:count].copy()


__all__ = ["PreparedScenes", "PreparedViews", "ViewInputs", "merge_scenes", "merge_views", "prepare_job", "prepare_scenes", "prepare_views", "render_serial",
           "render_stream"]
