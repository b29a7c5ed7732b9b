"""Per-target randomness: every draw a function of (seed, target index, view index) only.

Target n draws its class, scene and first heading from ``default_rng([seed, 0, n])`` in that order;
view k's speckle seed is the first word of ``SeedSequence([seed, 1, n, k])`` (31 bits); per-view
noise levels, where asked for, are the K draws of ``default_rng([seed, 3, n])``; the split permutes
``range(N)`` with ``default_rng([seed, 2])``. (The stream tag matters: a seed sequence pads short
entropy with zeros, so untagged ``[seed, n]`` and ``[seed, n, 0]`` would be the same stream.)
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from sonarsim.core.errors import ConfigError
from sonarsim.world.scene import SceneSpec, draw_view_noise_levels, sample_scene
from sonarsim.world.targets import CLASS_NAMES
from sonarsim.dataset.config import SPLIT_PERCENT, DatasetConfig

_STREAM_TARGET = 0
_STREAM_VIEW = 1
_STREAM_SPLIT = 2
_STREAM_VIEW_NOISE = 3


@dataclass(frozen=True)
class TargetDraw:
    """Everything random about one target, drawn from (seed, index) alone."""

    index: int
    """Target index n."""
    scene: SceneSpec
    """Target, seabed and materials."""
    thetas_deg: np.ndarray
    """float64 [K]: heading of each view's pass, theta_0 + 360 k / K [deg]."""
    speckle_seeds: np.ndarray
    """int64 [K]: speckle and noise seed of each view."""
    noise_levels: np.ndarray | None = None
    """float32 [K]: mean additive noise intensity of each view, where the ranges draw it per view
    (``SceneRanges.view_noise_level``); None: the sonar's ``noise_level`` for every view."""

    @property
    def class_index(self) -> int:
        return self.scene.target.class_index


def speckle_seed(seed: int, target_index: int, view_index: int) -> int:
    """Speckle seed of view k of target n: 31 bits of ``SeedSequence([seed, 1, n, k])``."""
    state = np.random.SeedSequence([seed, _STREAM_VIEW, target_index, view_index]).generate_state(1)
    return int(state[0]) & 0x7FFFFFFF


def draw_target(config: DatasetConfig, index: int) -> TargetDraw:
    """Draw target ``index``: class (by the class weights), scene, then the first heading.

    The headings are computed from theta_0 rounded to float32 (the stored value), so that
    ``thetas_deg[n, k] == thetas_deg[n, 0] + 360 k / K`` holds for what was rendered.
    """
    if not 0 <= index < config.target_count:
        raise ConfigError(f"target index must lie in [0, {config.target_count}) (got {index})")
    rng = np.random.default_rng([config.seed, _STREAM_TARGET, index])
    cumulative = np.cumsum(config.class_weights)
    drawn = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
    # Rounding can put the draw just past the end; the last class with a weight takes it.
    class_index = min(drawn, int(np.flatnonzero(np.asarray(config.class_weights) > 0)[-1]))
    scene = sample_scene(rng, CLASS_NAMES[class_index], materials=config.sonar.materials, terrain_kind=config.terrain,
                         ranges=config.scene)
    theta0_deg = np.float32(rng.uniform(0.0, 360.0))
    if theta0_deg >= 360.0:  # float32 rounding of a draw just below 360
        theta0_deg = np.float32(0.0)
    k = np.arange(config.view_count, dtype=np.float64)
    thetas_deg = float(theta0_deg) + 360.0 * k / config.view_count
    seeds = np.array([speckle_seed(config.seed, index, int(v)) for v in k], dtype=np.int64)
    # A stream of its own: the scene, the headings and the speckle are those of the same store
    # without per-view noise levels.
    noise_rng = np.random.default_rng([config.seed, _STREAM_VIEW_NOISE, index])
    noise_levels = draw_view_noise_levels(noise_rng, config.scene, config.view_count)
    return TargetDraw(index=index, scene=scene, thetas_deg=thetas_deg, speckle_seeds=seeds, noise_levels=noise_levels)


def split_counts(target_count: int) -> tuple[int, int, int]:
    """Exact (train, val, test) sizes: round(0.7 N), round(0.1 N), the rest."""
    train = (SPLIT_PERCENT[0] * target_count + 50) // 100
    val = (SPLIT_PERCENT[1] * target_count + 50) // 100
    return train, val, target_count - train - val


def split_codes(config: DatasetConfig) -> np.ndarray:
    """uint8 [N]: 0 train, 1 val, 2 test, from a permutation drawn with ``default_rng([seed, 2])``."""
    order = np.random.default_rng([config.seed, _STREAM_SPLIT]).permutation(config.target_count)
    train, val, _ = split_counts(config.target_count)
    codes = np.full(config.target_count, 2, dtype=np.uint8)
    codes[order[:train]] = 0
    codes[order[train : train + val]] = 1
    return codes


def metadata_arrays(config: DatasetConfig, draws: Sequence[TargetDraw]) -> dict[str, np.ndarray]:
    """The per-target arrays of the store (everything but images, labels and checksums)."""
    from sonarsim.oid.view import image_axes

    count = len(draws)
    dims = np.full((count, 3), np.nan, dtype=np.float32)
    for n, d in enumerate(draws):
        dims[n, : len(d.scene.target.dims_m)] = d.scene.target.dims_m

    def per_target(get, dtype):
        return np.array([get(d) for d in draws], dtype=dtype)

    range_m, along_m = image_axes(config.sonar)
    per_view = {}
    if config.scene.view_noise_level is not None:
        per_view["noise_level"] = np.stack([d.noise_levels for d in draws]).astype(np.float32)
    return {
        **per_view,
        "classes": per_target(lambda d: d.class_index, np.int64),
        "split": split_codes(config),
        "thetas_deg": np.stack([d.thetas_deg for d in draws]).astype(np.float32),
        "speckle_seed": np.stack([d.speckle_seeds for d in draws]).astype(np.int64),
        "volume_m3": per_target(lambda d: d.scene.target.volume_m3, np.float32),
        "dims_m": dims,
        "yaw_deg": per_target(lambda d: math.degrees(d.scene.target.yaw_rad), np.float32),
        "tilt_deg": per_target(lambda d: math.degrees(d.scene.target.tilt_rad), np.float32),
        "burial_m": per_target(lambda d: d.scene.target.burial_m, np.float32),
        "shape_seed": per_target(lambda d: d.scene.target.shape_seed, np.int64),
        "mu_target": per_target(lambda d: d.scene.mu_target, np.float32),
        "mu_seabed": per_target(lambda d: d.scene.mu_seabed, np.float32),
        "texture_seed": per_target(lambda d: d.scene.texture_seed, np.int64),
        "terrain_seed": per_target(lambda d: d.scene.terrain.seed, np.int64),
        "terrain_amplitude_m": per_target(lambda d: d.scene.terrain.amplitude_m, np.float32),
        "terrain_wavelength_m": per_target(lambda d: d.scene.terrain.wavelength_m, np.float32),
        "terrain_persistence": per_target(lambda d: d.scene.terrain.persistence, np.float32),
        "range_m": range_m,
        "along_m": along_m,
    }


