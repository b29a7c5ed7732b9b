"""The render pipeline (sonarsim.oid.render_stream): host work made ahead, in a thread or in worker
processes and in pieces, changes no byte of any view."""

from dataclasses import replace

import numpy as np
import pytest

from sonarsim import CLASS_NAMES, SideScanRenderer, sample_scene
from sonarsim.oid.render_stream import merge_scenes, merge_views, prepare_views
from sonarsim.world.scene import DIFFICULTIES

VIEWS = 6


def _specs(count: int, seed: int):
    rng = np.random.default_rng(seed)
    return [sample_scene(rng, CLASS_NAMES[(seed + i) % len(CLASS_NAMES)], ranges=DIFFICULTIES["physical"].scene)
            for i in range(count)]


def _config(difficulty: str = "physical"):
    # a small image (fewer rays) keeps the CPU renders short; the pipeline does not care
    return replace(DIFFICULTIES[difficulty].sonar_config(), image_size=24, patch_size_m=1.2)


def _jobs(sizes, noise: bool = False):
    """Jobs of different sizes (the buffers are sized by the first, then reused), distinct seeds."""
    jobs, first_seed = [], 0
    for j, count in enumerate(sizes):
        scene_index = np.repeat(np.arange(count), VIEWS)
        heading = np.tile(np.radians(np.arange(VIEWS) * 60.0 + 7.0 * j), count)
        seeds = np.arange(first_seed, first_seed + len(scene_index)) * 7919 + 13
        first_seed += len(scene_index)
        job = (_specs(count, 100 + j), scene_index, heading, seeds)
        if noise:
            job = (*job, np.linspace(0.001, 0.004, len(scene_index)).astype(np.float32))
        jobs.append(job)
    return jobs


def _copies(stream):
    """The yielded arrays copied."""
    return [(image.copy(), labels.copy()) for image, labels in stream]


def test_merged_pieces_equal_the_whole():
    """Scenes and views prepared in pieces and merged are array for array those prepared whole
    (faces, groups and vertex scenes offset by the pieces before)."""
    specs = _specs(7, 3)
    whole = SideScanRenderer.prepare_scenes(specs)
    merged = merge_scenes([SideScanRenderer.prepare_scenes(specs[a:b]) for a, b in ((0, 2), (2, 3), (3, 7))])
    for name in ("target_points", "target_faces", "target_groups", "vertex_scene", "target_top_m", "target_radius_m"):
        a, b = getattr(whole, name), getattr(merged, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b), name
    assert merged.specs == whole.specs
    config = _config()
    seeds = np.arange(40) * 31 + 5
    views = prepare_views(config, seeds)
    parts = merge_views([prepare_views(config, seeds[a:b]) for a, b in ((0, 13), (13, 14), (14, 40))])
    for name in ("seeds", "geometry", "ping_motion", "floor"):
        assert np.array_equal(getattr(views, name), getattr(parts, name)), name
    assert views.geometry.shape[0] == 40 and np.ptp(views.geometry[:, 0]) > 0  # motion differs per view


@pytest.mark.parametrize("difficulty, noise", [pytest.param("physical", True, id="physical-noise"),
                                               pytest.param("physical", False, id="physical"),
                                               pytest.param("easy", False, id="legacy")])
def test_pipelined_equals_serial(device, difficulty, noise):
    """``render_many`` (host work in a thread ahead of the device, builds on their own stream on
    CUDA) yields byte for byte what one batch after another does, for jobs of changing sizes."""
    renderer = SideScanRenderer(_config(difficulty), device=device, cpu_threads=2)
    jobs = _jobs((3, 1, 2), noise=noise)
    serial = _copies(renderer.render_many(jobs, pipelined=False))
    pipelined = _copies(renderer.render_many(jobs))
    assert len(serial) == len(pipelined) == 3
    for (si, sl), (pi, pl) in zip(serial, pipelined):
        assert si.shape == pi.shape and si.tobytes() == pi.tobytes()
        assert sl.tobytes() == pl.tobytes()
    assert all(image.max() > 0 for image, _ in serial)  # something was rendered
    assert not np.array_equal(serial[0][0][:VIEWS], serial[2][0][:VIEWS])  # the jobs differ


def test_yielded_arrays_are_the_callers(device):
    """The arrays ``render_many`` yields stay what they were when the caller holds them past later
    batches (the dataset writer hands them to its write pool): on CUDA the pipeline's pinned slots
    are filled again two batches later, so it must hand out copies."""
    renderer = SideScanRenderer(_config(), device=device, cpu_threads=2)
    jobs = _jobs((2, 1, 3, 2))
    serial = _copies(renderer.render_many(jobs, pipelined=False))
    held = list(renderer.render_many(jobs))  # not copied by the caller
    for (si, sl), (hi, hl) in zip(serial, held):
        assert si.tobytes() == hi.tobytes() and sl.tobytes() == hl.tobytes()


def test_host_pool_pieces_change_nothing():
    """Jobs prepared by worker processes in pieces (``HostPool.prepared_jobs``) render to the same
    bytes as the jobs as given."""
    from sonarsim.dataset.hostpool import HostPool, MIN_PIECE_SCENES

    renderer = SideScanRenderer(_config(), device="cpu", cpu_threads=2)
    jobs = _jobs((2 * MIN_PIECE_SCENES + 3, 2))
    jobs = [(specs, si[: 2 * VIEWS], h[: 2 * VIEWS], s[: 2 * VIEWS]) for specs, si, h, s in jobs]  # few views, many scenes
    with HostPool(2) as pool:
        prepared = list(pool.prepared_jobs(renderer.config, jobs))
    assert prepared[0][0].views is not None and len(prepared[0][0].specs) == 2 * MIN_PIECE_SCENES + 3
    pooled = _copies(renderer.render_many(prepared))
    serial = _copies(renderer.render_many(jobs, pipelined=False))
    assert len(pooled) == len(serial) == 2
    for (pi, pl), (si, sl) in zip(pooled, serial):
        assert pi.tobytes() == si.tobytes() and pl.tobytes() == sl.tobytes()


def test_producer_error_reaches_the_caller():
    """A job whose host work fails raises in the caller (no hang, no silent end)."""
    from sonarsim.core.errors import ConfigError

    renderer = SideScanRenderer(_config(), device="cpu", cpu_threads=1)
    bad = [([], np.zeros(1, dtype=int), np.zeros(1), np.zeros(1, dtype=int))]
    with pytest.raises(ConfigError, match="at least one scene"):
        list(renderer.render_many(bad))
