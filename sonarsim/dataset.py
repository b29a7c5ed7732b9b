"""Multi-view datasets: N targets x K views in a Zarr v3 store, reproducible, resumable, scalable.

``generate_dataset`` writes (or finishes) a store that a learning user opens with ``zarr`` alone.
Layout of the group at DIR (N targets, K views, H x W = 120 x 120 pixels):

- ``images``: float16 (or float32) [N, K, H, W], linear intensity; rows along-track, columns range.
- ``labels``: uint8 [N, K, H, W]: 0 seabed, 1 target highlight, 2 shadow, 3 no data.
  Both have one chunk per target, (1, K, H, W).
- ``classes``: int64 [N], index into ``attrs["class_names"]``; ``split``: uint8 [N], 0 train,
  1 val, 2 test; ``thetas_deg``: float32 [N, K], view k at ``thetas_deg[n, 0] + 360 k / K`` (not
  reduced mod 360); ``volume_m3``: float32 [N].
- Per-target metadata: ``dims_m`` float32 [N, 3] (NaN-padded for 2-dimension classes),
  ``yaw_deg``, ``tilt_deg``, ``burial_m``, ``mu_target``, ``mu_seabed``, terrain parameters,
  ``terrain_seed``, ``texture_seed``, ``shape_seed`` [N] and ``speckle_seed`` int64 [N, K];
  with per-view noise levels (``config.scene.view_noise_level``), ``noise_level`` float32 [N, K].
- ``range_m`` [W] and ``along_m`` [H]: the image axes.
- ``checksum``: uint64 [N, 2] (BLAKE2b-64 of the target's images and labels chunks' raw bytes),
  one chunk per target: the completion record, written after the target's images and labels.
- ``attrs``: ``format``, ``class_names``, ``label_names``, ``config`` (everything that defines the
  bytes), ``seed``, ``version``, ``commit``, ``complete``, and ``runs`` (how it was made: device,
  batch, workers, wall time, views/s), kept apart from ``config``.

Randomness. Every draw derives from (seed, target index, view index) only, through NumPy seed
sequences with a stream tag as the second word: target n draws its class, scene and first heading
from ``default_rng([seed, 0, n])`` in that order; view k's speckle seed is the first word of
``SeedSequence([seed, 1, n, k])`` (31 bits); per-view noise levels, where asked for, are the K
draws of ``default_rng([seed, 3, n])``, so they change nothing else; the split permutes ``range(N)`` with
``default_rng([seed, 2])`` and gives the first round(0.7 N) targets of the permutation to train,
the next round(0.1 N) to val and the rest to test. (The tag matters: a seed sequence pads short
entropy with zeros, so untagged ``[seed, n]`` and ``[seed, n, 0]`` would be the same stream.) The
renderer's result for a view does not depend on the other scenes of its batch, so the store is the
same whichever batch size, worker count or number of runs made it.

Resume. All metadata is computed from the seed and written when the store is created. A target
counts as done once its checksum record is present and readable; a restarted job renders every
other target again (overwriting any partial chunk), then reads the whole store back and checks
every target against its record before it sets ``attrs["complete"]``. A second job on the same
store at the same time is not guarded against: run one job per store.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import platform
import re
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from . import __version__
from .config import Materials, SonarConfig
from .errors import ConfigError, DatasetError
from .provenance import git_state
from .scene import DEFAULT_DIFFICULTY, DIFFICULTY_PRESETS, SceneRanges, SceneSpec, draw_view_noise_levels, sample_scene
from .targets import CLASS_NAMES
from .terrain import TERRAIN_KINDS
from .view import LABEL_NAMES

FORMAT = "sonarsim-dataset/1"
"""Layout and randomness scheme of the store; a store of another format is never resumed."""
DEFAULT_CLASS_WEIGHTS = (0.125, 0.125, 0.125, 0.125, 0.5)
"""Class balance of the paper's data: about half rocks, the four man-made classes alike."""
SPLIT_NAMES = ("train", "val", "test")
SPLIT_PERCENT = (70, 10, 20)
MAX_VIEW_COUNT = 12
IMAGE_DTYPES = ("float16", "float32")
DEFAULT_BATCH_TARGETS = {"cuda": 256, "cpu": 16}
"""Targets per launch: ~1500 views on a GPU; on the CPU a launch runs on one core whatever its
size, so smaller batches only make the progress bar move more often."""

_STREAM_TARGET = 0
_STREAM_VIEW = 1
_STREAM_SPLIT = 2
_STREAM_VIEW_NOISE = 3
_ZSTD_LEVEL = 3
_PARTIAL_FILE = re.compile(r"\.[0-9a-f]{32}\.partial$")
"""Name of the temporary file zarr's LocalStore writes before renaming it onto a chunk."""


# ---------------------------------------------------------------------------------------------
# Configuration


@dataclass(frozen=True)
class DatasetConfig:
    """Everything that defines a store's bytes (its identity). Defaults: the paper's 8000 x 6."""

    target_count: int = 8000
    """Targets N (one scene each)."""
    view_count: int = 6
    """Views K per target, 360/K deg apart (1..12)."""
    seed: int = 0
    """Dataset seed in [0, 2^32): every scene, heading, speckle and the split derive from it."""
    class_weights: tuple[float, ...] = DEFAULT_CLASS_WEIGHTS
    """Relative frequency of cylinder, cone, block, pyramid, rock (normalised to sum 1)."""
    dtype: str = "float16"
    """Storage type of ``images``: 'float16' (half the size) or 'float32'."""
    terrain: str = "perlin"
    """Seabed relief of every scene: 'perlin' or 'flat'."""
    sonar: SonarConfig = field(default_factory=SonarConfig)
    """Sonar, pass and image settings."""
    scene: SceneRanges = field(default_factory=lambda: DIFFICULTY_PRESETS[DEFAULT_DIFFICULTY])
    """Randomisation ranges of the scenes and views (the difficulty knobs); default: the
    calibrated preset (``scene.DIFFICULTY_PRESETS``)."""

    def __post_init__(self) -> None:
        def is_int(value) -> bool:
            return isinstance(value, (int, np.integer)) and not isinstance(value, bool)

        if not (is_int(self.target_count) and self.target_count >= 1):
            raise ConfigError(f"--targets must be an integer >= 1 (got {self.target_count!r})")
        if not (is_int(self.view_count) and 1 <= self.view_count <= MAX_VIEW_COUNT):
            raise ConfigError(f"--views must be an integer in 1..{MAX_VIEW_COUNT} (got {self.view_count!r})")
        if not (is_int(self.seed) and 0 <= self.seed < 2**32):
            raise ConfigError(f"--seed must be an integer in [0, 2^32) (got {self.seed!r})")
        weights = tuple(float(w) for w in self.class_weights)
        if (
            len(weights) != len(CLASS_NAMES)
            or not all(math.isfinite(w) and w >= 0 for w in weights)
            or sum(weights) <= 0
        ):
            raise ConfigError(
                f"--class-weights takes {len(CLASS_NAMES)} numbers >= 0 ({' '.join(CLASS_NAMES)}) "
                f"with a positive sum (got {' '.join(str(w) for w in self.class_weights)})"
            )
        total = sum(weights)
        # Normalise once: weights that already sum to 1 (as stored) are kept as they are, so a
        # config read back from a store is exactly the one that made it.
        if abs(total - 1.0) > 1e-12:
            weights = tuple(w / total for w in weights)
        object.__setattr__(self, "class_weights", weights)
        object.__setattr__(self, "target_count", int(self.target_count))
        object.__setattr__(self, "view_count", int(self.view_count))
        object.__setattr__(self, "seed", int(self.seed))
        if self.dtype not in IMAGE_DTYPES:
            raise ConfigError(f"--dtype must be one of {', '.join(IMAGE_DTYPES)} (got {self.dtype!r})")
        if self.terrain not in TERRAIN_KINDS:
            raise ConfigError(f"--terrain must be one of {', '.join(TERRAIN_KINDS)} (got {self.terrain!r})")
        if not isinstance(self.sonar, SonarConfig):
            raise ConfigError(f"sonar must be a SonarConfig (got {type(self.sonar).__name__})")
        if not isinstance(self.scene, SceneRanges):
            raise ConfigError(f"scene must be a SceneRanges (got {type(self.scene).__name__})")

    def to_dict(self) -> dict:
        """Plain-JSON view (the store's ``attrs["config"]``)."""
        return {
            "target_count": self.target_count,
            "view_count": self.view_count,
            "seed": self.seed,
            "class_weights": list(self.class_weights),
            "dtype": self.dtype,
            "terrain": self.terrain,
            "sonar": self.sonar.to_dict(),
            "scene": self.scene.to_dict(),
        }

    @classmethod
    def from_dict(cls, data: dict) -> "DatasetConfig":
        """Inverse of ``to_dict``. Raises ConfigError on unknown or missing keys.

        A config without ``scene`` (stores made before the ranges were settings) has the easy
        ranges (``SceneRanges()``), which is what made it; a ``scene`` without a later knob has
        that knob's ``SceneRanges`` default, which is what the earlier code did.
        """
        try:
            sonar = dict(data["sonar"])
            materials = Materials(**sonar.pop("materials"))
            fields = {k: v for k, v in data.items() if k not in ("sonar", "scene")}
            fields["class_weights"] = tuple(fields["class_weights"])
            scene = SceneRanges.from_dict(data["scene"]) if "scene" in data else SceneRanges()
            return cls(**fields, sonar=SonarConfig(**sonar, materials=materials), scene=scene)
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(f"not a dataset config ({type(exc).__name__}: {exc})") from None

    @property
    def image_shape(self) -> tuple[int, int]:
        """(H, W) of a view [px]."""
        return (self.sonar.image_size, self.sonar.image_size)


# ---------------------------------------------------------------------------------------------
# Per-target randomness: functions of (seed, target index, view index) only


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
    from .view import image_axes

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


ARRAY_DESCRIPTIONS = {
    "images": "linear intensity of each view; rows along-track (pings), columns range bins",
    "labels": "per-pixel label: 0 seabed, 1 target highlight, 2 shadow, 3 no data",
    "checksum": "completion record: BLAKE2b-64 of the images and labels chunks' raw bytes (0: not written)",
    "classes": "class index into attrs.class_names",
    "split": "0 train, 1 val, 2 test",
    "thetas_deg": "heading of each view's pass [deg]; view k = thetas_deg[:, 0] + 360 k / K, not reduced mod 360",
    "speckle_seed": "speckle and noise seed of each view",
    "noise_level": "mean additive noise intensity of each view, on the images' linear scale (only in stores "
                   "made with per-view noise levels, config.scene.view_noise_level)",
    "volume_m3": "volume of the whole target, buried part included [m^3]",
    "dims_m": "target dimensions in the class's order (attrs.class_dims), NaN-padded [m]",
    "yaw_deg": "heading of the target's body x axis, counter-clockwise from the scene's +x [deg]",
    "tilt_deg": "pitch of the target about its body y axis [deg]",
    "burial_m": "depth by which the target sinks below its resting height [m]",
    "shape_seed": "seed of the procedural rock shape (unused by other classes)",
    "mu_target": "backscatter strength of the target (dimensionless)",
    "mu_seabed": "mean backscatter strength of the seabed (dimensionless)",
    "texture_seed": "seed of the seabed reflectivity texture",
    "terrain_seed": "seed of the seabed relief noise",
    "terrain_amplitude_m": "amplitude of the seabed relief [m]",
    "terrain_wavelength_m": "base wavelength of the seabed relief [m]",
    "terrain_persistence": "fBm gain per octave of the relief",
    "range_m": "slant (or ground) range of each image column's centre [m]",
    "along_m": "along-track position of each image row relative to closest approach [m]",
}
TARGET_ARRAYS = ("images", "labels", "checksum")
"""Arrays with one chunk per target, written as targets are rendered."""


# ---------------------------------------------------------------------------------------------
# Rendering and writing targets


def digest(values: np.ndarray) -> int:
    """BLAKE2b-64 of an array's little-endian C-order bytes, as a non-zero integer (0 = no record)."""
    values = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))
    value = int.from_bytes(hashlib.blake2b(values.tobytes(), digest_size=8).digest(), "little")
    return value or 1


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


def _stored_form(config: DatasetConfig, target_count: int, image: np.ndarray, labels: np.ndarray):
    """Rendered [view, H, W] arrays as the store holds them: [B, K, H, W] in the store's dtypes.

    Copies: the renderer's host arrays may alias its buffers, which the next launch reuses.
    """
    shape = (target_count, config.view_count, *config.image_shape)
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


def contiguous_runs(indices: Sequence[int]) -> list[tuple[int, int, int]]:
    """(position in ``indices``, first index, stop index) of each run of consecutive indices."""
    runs = []
    start = 0
    for i in range(1, len(indices) + 1):
        if i == len(indices) or indices[i] != indices[i - 1] + 1:
            runs.append((start, int(indices[start]), int(indices[i - 1]) + 1))
            start = i
    return runs


class TargetRenderer:
    """Renders targets and writes them into a store.

    One ``SideScanRenderer`` (compiled kernels, buffers) serves every batch; its ``render_many``
    builds the next batch's target meshes while the device renders, and a writer thread
    compresses and writes a batch while the next one renders.
    """

    def __init__(
        self,
        config: DatasetConfig,
        path: str | os.PathLike,
        *,
        device: str,
        batch_targets: int,
        cpu_threads: int | None = None,
    ):
        """
        Args:
            config: the store's config.
            path: the store (created already).
            device: Warp device.
            batch_targets: targets per launch.
            cpu_threads: CPU threads per launch (default: all cores; a Ray task uses its share).
        """
        import zarr

        from .render import SideScanRenderer

        self.config = config
        self.batch_targets = batch_targets
        self.renderer = SideScanRenderer(config.sonar, device=device, cpu_threads=cpu_threads)
        group = zarr.open_group(str(path), mode="r+")
        self.images = group["images"]
        self.labels = group["labels"]
        self.checksum = group["checksum"]

    def write(self, indices: Sequence[int], images: np.ndarray, labels: np.ndarray) -> None:
        """Write targets' chunks, then (after they are all in the store) their checksum records."""
        records = np.array([[digest(im), digest(lb)] for im, lb in zip(images, labels)], dtype=np.uint64)
        runs = contiguous_runs(indices)
        for pos, first, stop in runs:
            self.images[first:stop] = images[pos : pos + stop - first]
            self.labels[first:stop] = labels[pos : pos + stop - first]
        for pos, first, stop in runs:
            self.checksum[first:stop] = records[pos : pos + stop - first]

    def run(self, indices: Sequence[int], draw: Callable[[int], TargetDraw], on_done: Callable[[int], None] | None = None) -> int:
        """Render and write targets in batches; ``on_done(targets)`` after each batch is written."""
        indices = [int(n) for n in indices]
        batches = [indices[i : i + self.batch_targets] for i in range(0, len(indices), self.batch_targets)]
        jobs = (_render_job(self.config, [draw(n) for n in batch]) for batch in batches)
        with ThreadPoolExecutor(max_workers=1, thread_name_prefix="dataset-writer") as writer:
            pending = None
            for batch, (image, labels) in zip(batches, self.renderer.render_many(jobs)):
                images, labels = _stored_form(self.config, len(batch), image, labels)
                if pending is not None:
                    pending[0].result()
                    if on_done:
                        on_done(pending[1])
                pending = (writer.submit(self.write, batch, images, labels), len(batch))
            if pending is not None:
                pending[0].result()
                if on_done:
                    on_done(pending[1])
        return len(indices)


def render_shard(
    config: DatasetConfig,
    path: str | os.PathLike,
    indices: Sequence[int],
    *,
    device: str,
    batch_targets: int,
    cpu_threads: int | None = None,
) -> int:
    """Render and write some targets of an existing store (the body of a Ray task).

    Returns:
        The number of targets written.
    """
    writer = TargetRenderer(config, path, device=device, batch_targets=batch_targets, cpu_threads=cpu_threads)
    return writer.run(indices, lambda n: draw_target(config, n))


# ---------------------------------------------------------------------------------------------
# Checking targets against their records (also used by ``verify``)


@dataclass(frozen=True)
class TargetProblem:
    """Something wrong with one target's chunks."""

    index: int
    """Target index."""
    chunk: str
    """Chunk key inside the store, e.g. 'images/c/5/0/0/0'."""
    reason: str
    """What is wrong."""

    def __str__(self) -> str:
        return f"target {self.index}: {self.chunk} {self.reason}"


def chunk_key(array, coords: tuple[int, ...]) -> str:
    """Key of a chunk inside the store, e.g. 'images/c/5/0/0/0'."""
    return f"{array.path}/{array.metadata.chunk_key_encoding.encode_chunk_key(coords)}"


def _target_chunk(array, index: int) -> str:
    return chunk_key(array, (index,) + (0,) * (array.ndim - 1))


def _read_rows(array, first: int, stop: int):
    """Rows first..stop-1, or per row (None where undecodable) if the block fails; and errors."""
    try:
        return list(array[first:stop]), {}
    except Exception:  # zarr raises codec-specific errors for corrupt chunks
        rows, errors = [], {}
        for n in range(first, stop):
            try:
                rows.append(array[n])
            except Exception as exc:
                rows.append(None)
                errors[n] = f"{type(exc).__name__}: {exc}"
        return rows, errors


def check_targets(
    path: str | os.PathLike,
    group,
    indices: Iterable[int],
    *,
    block_targets: int = 64,
    on_done: Callable[[int], None] | None = None,
) -> list[TargetProblem]:
    """Check targets' chunks: present, decodable, finite, labels in range, equal to their records.

    A missing chunk reads as the fill value in Zarr, so presence is checked on disk; a corrupt one
    fails to decode or no longer matches its BLAKE2b record.

    Returns:
        The problems found, in target order (empty when all is well).
    """
    root = Path(path)
    images, labels, checksum = (group[name] for name in TARGET_ARRAYS)
    indices = sorted(int(n) for n in indices)
    blocks = [indices[i : i + block_targets] for i in range(0, len(indices), block_targets)]

    def check_block(block: list[int]) -> list[TargetProblem]:
        found = []
        for _, first, stop in contiguous_runs(block):
            rows = {name: _read_rows(group[name], first, stop) for name in TARGET_ARRAYS}
            for n in range(first, stop):
                found.extend(_check_target(root, images, labels, checksum, n, rows, n - first))
        return found

    problems: list[TargetProblem] = []
    # Decoding and hashing release the GIL: a few threads read the store several times faster.
    with ThreadPoolExecutor(max_workers=min(8, os.cpu_count() or 1), thread_name_prefix="dataset-check") as pool:
        for block, found in zip(blocks, pool.map(check_block, blocks)):
            problems.extend(found)
            if on_done:
                on_done(len(block))
    return problems


def _check_target(root: Path, images, labels, checksum, n: int, rows: dict, row: int) -> list[TargetProblem]:
    keys = {a.path: _target_chunk(a, n) for a in (images, labels, checksum)}
    missing = {name for name, key in keys.items() if not (root / key).is_file()}
    if missing == set(keys):
        return [TargetProblem(n, keys["checksum"], "is missing: the target has not been written")]
    problems = [TargetProblem(n, keys[name], "is missing") for name in TARGET_ARRAYS if name in missing]
    values = {}
    for name in TARGET_ARRAYS:
        data, errors = rows[name]
        if n in errors and name not in missing:
            problems.append(TargetProblem(n, keys[name], f"cannot be decoded ({errors[n]})"))
        elif name not in missing:
            values[name] = data[row]
    if "checksum" in values and 0 in values["checksum"]:
        problems.append(TargetProblem(n, keys["checksum"], "holds no completion record"))
        values.pop("checksum")
    if "images" in values:
        im = values["images"]
        if not np.all(np.isfinite(im)):
            problems.append(TargetProblem(n, keys["images"], "holds non-finite values"))
        elif np.any(im < 0):
            problems.append(TargetProblem(n, keys["images"], "holds negative intensities"))
    if "labels" in values and np.any(values["labels"] >= len(LABEL_NAMES)):
        problems.append(TargetProblem(n, keys["labels"], f"holds labels outside 0..{len(LABEL_NAMES) - 1}"))
    if "checksum" in values:
        for column, name in enumerate(("images", "labels")):
            if name in values and digest(values[name]) != int(values["checksum"][column]):
                problems.append(TargetProblem(n, keys[name], "does not match its checksum record (corrupted)"))
    return problems


def read_records(group) -> np.ndarray:
    """bool [N]: targets whose checksum record is present and readable (the resume test)."""
    checksum = group["checksum"]
    count = checksum.shape[0]
    done = np.zeros(count, dtype=bool)
    for start in range(0, count, 4096):
        rows, errors = _read_rows(checksum, start, min(start + 4096, count))
        for i, row in enumerate(rows):
            done[start + i] = row is not None and bool(np.all(row != 0))
    return done


# ---------------------------------------------------------------------------------------------
# The store


def _json(value):
    """JSON round trip (tuples become lists), as attributes read back."""
    return json.loads(json.dumps(value))


def _inspect_out_dir(path: Path) -> str:
    """'create' (DIR missing, its folder writable), 'empty' (an empty folder) or 'store'.

    Raises DatasetError for anything else; touches nothing.
    """
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise DatasetError(f"--out {path} is not a directory")
        if not os.access(path, os.W_OK | os.X_OK):
            raise DatasetError(f"--out {path} is not writable")
        if (path / "zarr.json").is_file():
            return "store"
        if any(path.iterdir()):
            raise DatasetError(f"--out {path} is not empty and is not a dataset store; use another --out or delete it")
        return "empty"
    parent = path.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise DatasetError(f"cannot create --out {path}: {parent} {what}")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise DatasetError(f"cannot create --out {path}: folder {parent} is not writable")
    return "create"


def open_store(path: str | os.PathLike, *, mode: str = "r"):
    """Open a dataset store's group and check it is one of ours. Raises DatasetError."""
    import zarr

    path = Path(path)
    if not (path / "zarr.json").is_file():
        raise DatasetError(f"{path} is not a dataset store (no zarr.json)")
    try:
        group = zarr.open_group(str(path), mode=mode)
        attrs = dict(group.attrs)
    except Exception as exc:  # zarr raises several types for an unreadable group
        raise DatasetError(f"{path} is not a readable Zarr group ({type(exc).__name__}: {exc})") from None
    if attrs.get("format") != FORMAT:
        raise DatasetError(f"{path} is not a sonarsim dataset store of format {FORMAT} (found {attrs.get('format')!r})")
    return group


_FLAGS = {
    "target_count": "--targets",
    "view_count": "--views",
    "seed": "--seed",
    "class_weights": "--class-weights",
    "dtype": "--dtype",
    "terrain": "--terrain",
    "sonar.physics": "--physics",
    "sonar.range_mode": "--range-mode",
    "sonar.rays_per_bin": "--rays-per-bin",
    "sonar.along_track_rays": "--along-track-rays",
    "sonar.noise_level": "--noise-level",
    "scene.size_spread": "--size-spread",
    "scene.tilt_scale": "--tilt-scale",
    "scene.burial_fraction": "--burial",
    "scene.terrain_amplitude_scale": "--terrain-amplitude-scale",
    "scene.mu_jitter": "--mu-jitter",
    "scene.view_noise_level": "--view-noise",
}


def _first_difference(old, new, prefix: str = ""):
    """(dotted key, old value, new value) of the first difference between two JSON trees."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in list(new) + [k for k in old if k not in new]:
            found = _first_difference(old.get(key), new.get(key), f"{prefix}{key}.")
            if found:
                return found
        return None
    return None if old == new else (prefix.rstrip("."), old, new)


def _describe(value) -> str:
    if value is None:
        return "(not given)"
    if isinstance(value, list):
        return " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def check_identity(path: Path, attrs: dict, config: DatasetConfig) -> None:
    """Raise DatasetError naming the first setting in which the store differs from ``config``."""
    fix = f"use another --out or delete {path}"
    if attrs.get("version") != __version__:
        raise DatasetError(f"{path} was made by sonarsim {attrs.get('version')}, not {__version__}; {fix}")
    stored = attrs.get("config")
    try:  # a store from before a setting existed compares as if it had the setting's default
        stored = _json(DatasetConfig.from_dict(stored).to_dict())
    except (ConfigError, TypeError, ValueError, AttributeError):
        pass
    found = _first_difference(stored, _json(config.to_dict()))
    if found:
        key, old, new = found
        if key.startswith("scene.") and isinstance(stored, dict) and stored.get("scene") == _json(SceneRanges().to_dict()):
            fix = f"add --difficulty easy to finish it (it has the easy ranges), or use another --out or delete {path}"
        if key in _FLAGS:
            raise DatasetError(f"{path} was made with {_FLAGS[key]} {_describe(old)}, not {_describe(new)}; {fix}")
        raise DatasetError(f"{path} was made with {key} = {_describe(old)}, not {_describe(new)}; {fix}")


def _create_store(path: Path, config: DatasetConfig, metadata: dict[str, np.ndarray], commit: str):
    """Create the group, every array and the metadata; the flag ``metadata_written`` goes last."""
    import warp as wp
    import zarr
    from zarr.codecs import ZstdCodec

    from .targets import CLASS_SHAPES

    group = zarr.open_group(str(path), mode="w", zarr_format=3)
    group.attrs.update(
        {
            "format": FORMAT,
            "class_names": list(CLASS_NAMES),
            "class_dims": {name: list(CLASS_SHAPES[name].dim_names) for name in CLASS_NAMES},
            "label_names": list(LABEL_NAMES),
            "split_names": list(SPLIT_NAMES),
            "config": _json(config.to_dict()),
            "seed": config.seed,
            "version": __version__,
            "commit": commit,
            "warp_version": wp.__version__,
            "randomness": (
                "target n: default_rng([seed, 0, n]) draws class, scene, theta_0; view k speckle: "
                "SeedSequence([seed, 1, n, k]).generate_state(1)[0] & 0x7fffffff; split: "
                "default_rng([seed, 2]).permutation(N), first round(0.7N) train, next round(0.1N) val, rest test"
            ),
            "complete": False,
            "metadata_written": False,
            "runs": [],
        }
    )
    n, k = config.target_count, config.view_count
    h, w = config.image_shape
    common = {"compressors": ZstdCodec(level=_ZSTD_LEVEL), "config": {"write_empty_chunks": True}}

    def create(name, shape, dtype, chunks, fill_value, dimension_names):
        attributes = {"description": ARRAY_DESCRIPTIONS[name]}
        return group.create_array(
            name=name,
            shape=shape,
            dtype=dtype,
            chunks=chunks,
            fill_value=fill_value,
            dimension_names=dimension_names,
            attributes=attributes,
            **common,
        )

    # Fill values that no rendered target has, so a missing chunk is visible to any reader.
    create("images", (n, k, h, w), config.dtype, (1, k, h, w), np.nan, ("target", "view", "ping", "bin"))
    create("labels", (n, k, h, w), "uint8", (1, k, h, w), 255, ("target", "view", "ping", "bin"))
    create("checksum", (n, 2), "uint64", (1, 2), 0, ("target", "array"))
    for name, values in metadata.items():
        dims = {1: ("target",), 2: ("target", "view" if name in ("thetas_deg", "speckle_seed") else "dim")}[values.ndim]
        if name == "range_m":
            dims = ("bin",)
        elif name == "along_m":
            dims = ("ping",)
        fill = np.nan if values.dtype.kind == "f" else 0
        array = create(name, values.shape, values.dtype, values.shape, fill, dims)
        array[...] = values
    group.attrs["metadata_written"] = True
    return group


def _remove_partial_files(path: Path) -> int:
    """Delete temporary chunk files left by a killed writer (zarr writes them, then renames)."""
    removed = 0
    for folder, _, files in os.walk(path):
        for name in files:
            if _PARTIAL_FILE.search(name):
                os.unlink(os.path.join(folder, name))
                removed += 1
    return removed


def store_size(path: str | os.PathLike) -> tuple[int, int, int]:
    """(bytes in files, file count, bytes allocated on disk) of a store."""
    size = files = disk = 0
    for folder, _, names in os.walk(path):
        for name in names:
            st = os.stat(os.path.join(folder, name))
            size += st.st_size
            disk += getattr(st, "st_blocks", 0) * 512
            files += 1
    return size, files, disk


# ---------------------------------------------------------------------------------------------
# Generation


@dataclass
class DatasetSummary:
    """What a ``generate_dataset`` run did."""

    path: str
    target_count: int
    view_count: int
    rendered_targets: int
    """Targets rendered by this run (including any rendered again after the final check)."""
    reused_targets: int
    """Targets already complete in the store when this run started."""
    repaired_targets: int
    """Targets whose chunks failed the final check and were rendered again."""
    class_counts: dict[str, int]
    split_counts: dict[str, int]
    device: str
    batch_targets: int
    workers: int
    wall_s: float
    """Whole run [s]."""
    render_s: float
    """Rendering and writing [s]."""
    views_per_s: float
    """Views rendered and written per second of ``render_s``."""
    store_bytes: int
    store_files: int
    disk_bytes: int
    complete: bool
    ranges: str = "defaults"
    """The scenes' randomisation ranges that differ from the defaults (``SceneRanges.describe``)."""

    def format(self) -> str:
        """A few lines for people."""
        views = self.rendered_targets * self.view_count
        lines = [
            f"dataset {self.path}: {self.target_count} targets x {self.view_count} views, "
            + ("complete" if self.complete else "INCOMPLETE"),
            f"  rendered {self.rendered_targets} targets ({views} views) now, {self.reused_targets} were already done"
            + (f", {self.repaired_targets} repaired" if self.repaired_targets else "")
            + f"; device {self.device}, batch {self.batch_targets}, {self.workers} worker{'s' if self.workers != 1 else ''}",
            "  classes: " + ", ".join(f"{k} {v}" for k, v in self.class_counts.items()),
            "  split: " + ", ".join(f"{k} {v}" for k, v in self.split_counts.items()),
            f"  scene ranges: {self.ranges}",
            f"  time {self.wall_s:.1f} s (rendering {self.render_s:.1f} s): {self.views_per_s:.1f} views/s",
            f"  store: {self.store_bytes / 1e6:.1f} MB in {self.store_files} files ({self.disk_bytes / 1e6:.1f} MB on disk)",
        ]
        return "\n".join(lines)


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def _check_positive(flag: str, value) -> None:
    if value is not None and not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
        raise ConfigError(f"{flag} must be an integer >= 1 (got {value!r})")


def _resolve_local_device(device: str | None) -> str:
    import warp as wp

    from .render import default_device

    try:
        return str(wp.get_device(device or default_device()))
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(f"--device {device}: {exc}") from None


def generate_dataset(
    config: DatasetConfig,
    out_dir: str | os.PathLike,
    *,
    device: str | None = None,
    batch_targets: int | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    gpus_per_worker: float = 1.0,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> DatasetSummary:
    """Write the store at ``out_dir``, or finish one that an earlier run of the same config began.

    Before it changes an existing store, a run checks that the store was made with the same config
    and package version, that the metadata this code draws from the seed equals the stored
    metadata, and (when the device kind is the store's) that one stored target renders to the same
    bytes again; so resuming never mixes two simulators in one store.

    Args:
        config: what the store holds (its identity).
        out_dir: the store's directory: new, empty, or a store made with the same config.
        device: Warp device for in-process rendering ('cpu', 'cuda', 'cuda:0'); with Ray, 'cpu' or
            'cuda' for the workers (default: CUDA where a GPU exists).
        batch_targets: targets per launch (and per Ray task); default 256 on CUDA, 16 on the CPU.
        workers: Ray workers; more than 1 starts a local Ray cluster (None or 1: in-process).
        ray_address: join this Ray cluster ('auto', 'ray://host:10001', ...), or 'local' to start
            a local one with ``workers`` workers even for one worker.
        gpus_per_worker: with Ray on CUDA, the share of a GPU each task holds, in (0, 1]; 0.25 lets
            four tasks share one GPU (their CPU-side work overlaps the others' rendering).
        progress: show a progress bar (views, views/s, ETA) on stderr.
        log: receives warnings (default: stderr).

    Returns:
        A summary of the run.

    Raises:
        ConfigError, DatasetError: bad options, or a store made otherwise (nothing is created or
            changed then).
    """
    log = log or _stderr
    started = time.perf_counter()
    path = Path(out_dir)
    _check_positive("--batch", batch_targets)
    _check_positive("--workers", workers)
    if not (isinstance(gpus_per_worker, (int, float)) and 0 < gpus_per_worker <= 1):
        raise ConfigError(f"--gpus-per-worker must be in (0, 1] (got {gpus_per_worker!r})")
    state = _inspect_out_dir(path)
    existing = None
    if state == "store":
        try:
            existing = open_store(path, mode="r+")
        except DatasetError as exc:
            raise DatasetError(f"{exc}; use another --out or delete {path}") from None
        check_identity(path, dict(existing.attrs), config)
        if not existing.attrs.get("metadata_written", False):
            existing = None  # its creation was killed before the metadata was all written

    runner = None
    use_ray = ray_address is not None or (workers or 1) > 1
    if use_ray:
        from ._ray import RayRunner

        runner = RayRunner(workers=workers, address=ray_address, device=device, gpus_per_worker=gpus_per_worker, log=log)
        device, workers = runner.device, runner.workers
    else:
        device, workers = _resolve_local_device(device), 1
    try:
        device_kind = "cuda" if device.startswith("cuda") else "cpu"
        batch_targets = batch_targets or DEFAULT_BATCH_TARGETS[device_kind]
        draws = [draw_target(config, n) for n in range(config.target_count)]
        metadata = metadata_arrays(config, draws)
        commit, dirty = git_state()
        # In-process rendering keeps one renderer for the whole run (it also renders the canary).
        local = None

        def local_renderer() -> TargetRenderer:
            nonlocal local
            if local is None:
                local = TargetRenderer(config, path, device=device, batch_targets=batch_targets)
            return local

        if existing is not None:
            group = existing
            _check_metadata(path, group, metadata, log)
            done = read_records(group)
            runs = list(group.attrs.get("runs", []))
            _check_canary(path, group, config, draws, done, runs, device_kind, runner, local_renderer)
        else:
            group = _new_store(path, state, config, metadata, commit)
            done = np.zeros(config.target_count, dtype=bool)
            runs = []

        run_record = {
            "started_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "device": device,
            "device_kind": device_kind,
            "batch_targets": batch_targets,
            "workers": workers,
            "gpus_per_worker": gpus_per_worker if use_ray and device == "cuda" else None,
            "ray": ray_address if ray_address is not None else ("local" if use_ray else None),
            "host": platform.node(),
            "commit": commit,
            "commit_dirty": dirty,
            "warp_version": _warp_version(),
            "status": "running",
        }
        runs.append(run_record)
        group.attrs["runs"] = runs

        _remove_partial_files(path)
        todo = [int(n) for n in np.flatnonzero(~done)]
        reused = config.target_count - len(todo)
        if todo:
            group.attrs["complete"] = False
        earlier = {r.get("device_kind") for r in runs[:-1] if r.get("rendered_targets", 1)}
        if todo and reused and earlier != {device_kind}:
            log(f"warning: {path} was begun on {'/'.join(sorted(str(k) for k in earlier))}; targets rendered on "
                f"{device_kind} now differ from those in their last bits (CPU and GPU arithmetic differ)")

        def render(indices: list[int], description: str) -> float:
            from tqdm import tqdm

            views = config.view_count
            total, initial = (config.target_count, reused) if description == "dataset" else (len(indices), 0)
            began = time.perf_counter()
            with tqdm(total=total * views, initial=initial * views, unit="view", desc=description,
                      disable=not progress, dynamic_ncols=True, file=sys.stderr) as bar:
                if runner is not None:
                    runner.render(config, path, indices, batch_targets=batch_targets, on_done=lambda t: bar.update(t * views))
                else:
                    local_renderer().run(indices, draws.__getitem__, on_done=lambda t: bar.update(t * views))
            return time.perf_counter() - began

        render_s = render(todo, "dataset") if todo else 0.0

        # Read everything back: 'complete' means every target was checked against its record.
        _remove_partial_files(path)
        problems = check_targets(path, group, range(config.target_count))
        repaired = sorted({p.index for p in problems})
        if repaired:
            log(f"warning: {len(repaired)} targets failed the final check (first: {problems[0]}); rendering them again")
            group.attrs["complete"] = False
            for n in repaired:
                group["checksum"][n] = 0
            render_s += render(repaired, "repair")
            problems = check_targets(path, group, repaired)
            if problems:
                raise DatasetError(f"{len(problems)} problems remain after rendering again; first: {problems[0]}")

        rendered = len(todo) + len(repaired)
        views_per_s = rendered * config.view_count / render_s if rendered and render_s > 0 else 0.0
        wall_s = time.perf_counter() - started
        run_record.update(
            status="finished",
            rendered_targets=rendered,
            repaired_targets=len(repaired),
            wall_s=round(wall_s, 3),
            render_s=round(render_s, 3),
            views_per_s=round(views_per_s, 3),
        )
        group.attrs.update({"runs": runs, "complete": True})
        size, files, disk = store_size(path)
        classes, splits = metadata["classes"], metadata["split"]
        return DatasetSummary(
            ranges=config.scene.describe(),
            path=str(path),
            target_count=config.target_count,
            view_count=config.view_count,
            rendered_targets=rendered,
            reused_targets=reused,
            repaired_targets=len(repaired),
            class_counts={name: int(np.sum(classes == c)) for c, name in enumerate(CLASS_NAMES)},
            split_counts={name: int(np.sum(splits == s)) for s, name in enumerate(SPLIT_NAMES)},
            device=device,
            batch_targets=batch_targets,
            workers=workers,
            wall_s=wall_s,
            render_s=render_s,
            views_per_s=views_per_s,
            store_bytes=size,
            store_files=files,
            disk_bytes=disk,
            complete=True,
        )
    finally:
        if runner is not None:
            runner.close()


def _new_store(path: Path, state: str, config: DatasetConfig, metadata: dict[str, np.ndarray], commit: str):
    """Create the directory (if needed) and the store in it."""
    if state == "create":
        try:
            path.mkdir()
        except OSError as exc:
            raise DatasetError(f"cannot create --out {path}: {exc.strerror}") from None
    try:
        return _create_store(path, config, metadata, commit)
    except OSError as exc:
        raise DatasetError(f"cannot write the store at {path}: {exc.strerror}") from None


def _check_metadata(path: Path, group, metadata: dict[str, np.ndarray], log: Callable[[str], None]) -> None:
    """Refuse a store whose metadata differs from what this code draws from the same config (the
    scene sampler changed since); rewrite a metadata array that cannot be read."""
    differing = []
    for name, expected in metadata.items():
        try:
            stored = np.asarray(group[name][...])
        except Exception as exc:  # missing or corrupt: the seed gives it back
            log(f"warning: {path}: metadata array {name} cannot be read ({type(exc).__name__}); writing it again")
            group[name][...] = expected
            continue
        if stored.shape != expected.shape or not np.array_equal(stored, expected, equal_nan=expected.dtype.kind == "f"):
            differing.append(name)
    if differing:
        made = str(group.attrs.get("commit", "unknown"))[:12]
        raise DatasetError(
            f"{path} holds other scenes than this code draws for its arguments ({', '.join(differing[:4])} differ): "
            f"the scene sampler changed since commit {made} made it; use another --out or delete {path}"
        )


def _check_canary(path, group, config, draws, done, runs, device_kind, runner, local_renderer) -> None:
    """Render one stored target again and refuse the store if its bytes changed (the renderer or
    its defaults changed since). Skipped where the bytes could differ anyway: another device kind
    made the store, or the workers are on a cluster this process cannot render like."""
    if not done.any():
        return
    kinds = {r.get("device_kind") for r in runs if r.get("rendered_targets", 1)}
    if kinds != {device_kind} or (runner is not None and not runner.local):
        return
    # The canary: the first stored target whose chunks match their record (a corrupt one is
    # repaired later, and says nothing about the renderer).
    for n in np.flatnonzero(done)[:8]:
        n = int(n)
        try:
            record = [int(v) for v in group["checksum"][n]]
            if record == [digest(np.asarray(group["images"][n])), digest(np.asarray(group["labels"][n]))]:
                break
        except Exception:  # unreadable: rendered again later anyway
            continue
    else:
        return
    if runner is None:
        renderer = local_renderer().renderer
    else:
        from .render import SideScanRenderer

        renderer = SideScanRenderer(config.sonar, device="cuda:0" if device_kind == "cuda" else "cpu")
    images, labels = render_draws(renderer, config, [draws[n]])
    if record != [digest(images[0]), digest(labels[0])]:
        made = str(group.attrs.get("commit", "unknown"))[:12]
        raise DatasetError(
            f"{path}: target {n} renders differently now than when it was stored (the renderer changed since "
            f"commit {made}); use another --out or delete {path}"
        )


def _warp_version() -> str:
    import warp as wp

    return wp.__version__


__all__ = [
    "DEFAULT_CLASS_WEIGHTS",
    "FORMAT",
    "DatasetConfig",
    "DatasetSummary",
    "TargetDraw",
    "TargetProblem",
    "check_targets",
    "draw_target",
    "generate_dataset",
    "metadata_arrays",
    "open_store",
    "render_draws",
    "speckle_seed",
    "split_codes",
    "split_counts",
]
