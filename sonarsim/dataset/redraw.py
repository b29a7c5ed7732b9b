"""Redraws of a store's targets: the scene fixed, the speckle and the platform motion drawn again.

A store's per-target randomness (``seeds``) falls into two independent streams: the scene stream
``default_rng([seed, 0, n])`` (class, target, pose, materials, terrain, first heading) and one
speckle seed per view, the first word of ``SeedSequence([seed, 1, n, k])``, from which the renderer
draws the view's speckle, additive noise and its pass motion (altitude and range errors, roll,
pitch, crab, heave; ``sonarsim.physics.motion``). The per-view noise levels, where the ranges draw them,
have a stream of their own (``[seed, 3, n]``) and are part of the fixed conditions here.

Draw ``d`` of view k of target n keeps the scene, the headings and the noise levels and replaces
only the speckle seed: draw 0 is the store's own seed (so it renders the store's view, byte for
byte, on the same kind of device), draw d >= 1 is the first word of
``SeedSequence([seed, 4, n, k, d])``, a stream no store uses.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from sonarsim.core.errors import ConfigError
from sonarsim.dataset.config import DatasetConfig
from sonarsim.dataset.seeds import TargetDraw, draw_target, speckle_seed

__all__ = ["redraw_job", "redraw_seed", "redraw_target", "render_redraws"]

_STREAM_REDRAW = 4


def redraw_seed(seed: int, target_index: int, view_index: int, draw: int) -> int:
    """Speckle-and-motion seed of draw ``draw`` of view k of target n (31 bits).

    Draw 0 is the store's :func:`~sonarsim.dataset.seeds.speckle_seed`; a later draw is the first
    word of ``SeedSequence([seed, 4, n, k, draw])``.
    """
    if not (isinstance(draw, (int, np.integer)) and draw >= 0):
        raise ConfigError(f"draw must be an integer >= 0 (got {draw!r})")
    if draw == 0:
        return speckle_seed(seed, target_index, view_index)
    state = np.random.SeedSequence([seed, _STREAM_REDRAW, target_index, view_index, int(draw)]).generate_state(1)
    return int(state[0]) & 0x7FFFFFFF


def redraw_target(config: DatasetConfig, index: int, draw: int) -> TargetDraw:
    """Target ``index`` of the store with ``config``, its speckle seeds those of draw ``draw``
    (everything else, the scene included, as the store drew it)."""
    stored = draw_target(config, index)
    seeds = np.array([redraw_seed(config.seed, index, k, draw) for k in range(config.view_count)], dtype=np.int64)
    return dataclasses.replace(stored, speckle_seeds=seeds)


def redraw_job(config: DatasetConfig, indices: Sequence[int], draw_count: int,
               stored: Sequence[TargetDraw] | None = None) -> tuple:
    """The renderer's job for ``draw_count`` draws of every view of some targets.

    Each scene is built once and viewed ``draw_count * K`` times; views are ordered target-major,
    then draw, then heading.
    ``stored``: the targets' ``draw_target`` results where the caller has drawn them (None: drawn here).

    Returns:
        (specs, scene_index, heading_rad, seeds, noise_level), as ``SideScanRenderer.render_many``
        takes them (noise_level None: the sonar's own for every view).
    """
    if not (isinstance(draw_count, int) and draw_count >= 1):
        raise ConfigError(f"draw_count must be an integer >= 1 (got {draw_count!r})")
    if stored is None:
        stored = [draw_target(config, int(n)) for n in indices]
    k = config.view_count
    seeds = np.array([[[redraw_seed(config.seed, int(n), v, d) for v in range(k)] for d in range(draw_count)]
                      for n in indices], dtype=np.int64)
    thetas_deg = np.stack([np.tile(t.thetas_deg, draw_count) for t in stored])
    noise = None
    if config.scene.view_noise_level is not None:
        noise = np.concatenate([np.tile(t.noise_levels, draw_count) for t in stored])
    return (
        [t.scene for t in stored],
        np.repeat(np.arange(len(stored)), draw_count * k),
        # reduced in degrees, exactly, as the store's own renders are (writer._render_job)
        np.radians(np.mod(thetas_deg.reshape(-1), 360.0)),
        seeds.reshape(-1),
        noise,
    )


def render_redraws(renderer, config: DatasetConfig, batches: Sequence[Sequence[int]], draw_count: int,
                   stored=None, host=None):
    """Render ``draw_count`` draws of every view of batches of targets, one launch per batch.

    Args:
        renderer: a ``SideScanRenderer`` built with ``config.sonar``.
        config: the store's config.
        batches: lists of target indices.
        draw_count: draws per view (draw 0 is the store's).
        stored: optional iterable, one list of the batch's ``draw_target`` results per batch (drawn
            once by a caller that also keeps their metadata), consumed as the batches are rendered;
            None: drawn here.
        host: a ``dataset.hostpool.HostPool`` for the host work (the targets' draws where not
            ``stored``, their meshes and the views' pass geometry, on its worker processes; None:
            the renderer's one producer thread does it, which bounded a 300,000-view policy store
            below 1,300 views/s on an H200).

    Yields:
        float32 [B, draw_count, K, H, W] per batch, linear intensity, rounded to the store's
        ``dtype`` (what a classifier reading the store sees), in order.
    """
    if stored is None:
        stored = (host.draws(config, batch) if host is not None else None for batch in batches)
    jobs = (redraw_job(config, batch, draw_count, drawn) for batch, drawn in zip(batches, stored))
    if host is not None:
        jobs = host.prepared_jobs(config.sonar, jobs)
    for batch, (image, _labels) in zip(batches, renderer.render_many(jobs)):
        shape = (len(batch), draw_count, config.view_count, *config.image_shape)
        yield np.asarray(image, dtype=config.dtype).astype(np.float32).reshape(shape)
