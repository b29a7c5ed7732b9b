"""A scene: one target on one seabed, with its materials. Views of a scene differ in theta and, where
``SceneRanges.view_noise_level`` asks for it, in their noise level (the pass's signal-to-noise ratio)."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from .config import Materials
from .errors import ConfigError
from .targets import BURIAL_FRACTION_RANGE, CLASS_SHAPES, TargetSpec, sample_target, spread_range
from .terrain import TerrainSpec, sample_terrain

MU_JITTER = (0.5, 1.5)
"""Random factor on each scene's seabed and target backscatter strengths."""
MAX_TILT_DEG = 45.0
"""Largest tilt range a SceneRanges may ask for [deg]."""
MAX_TERRAIN_AMPLITUDE_SCALE = 10.0
"""Largest relief scale: 10 x 12 cm stays well below the sonar's 3 m altitude."""


@dataclass(frozen=True)
class SceneRanges:
    """How widely ``sample_scene`` randomises a scene: the dataset's difficulty knobs.

    The defaults are the documented ranges (``targets.CLASS_SHAPES``, ``BURIAL_FRACTION_RANGE``,
    ``terrain.AMPLITUDE_RANGE_M``, ``MU_JITTER``) and give exactly the draws of a store made
    before these knobs existed. Every setting changes values, never the number of draws, so the
    (seed, target, view) derivation of the randomness holds for any ranges.
    """

    size_spread: float = 1.0
    """Each class's dimension ranges widened (> 1) or narrowed (< 1) about their centres: more
    overlap between classes makes a single view's size less telling."""
    tilt_scale: float = 1.0
    """Each class's tilt range times this (0: every target level)."""
    burial_fraction: tuple[float, float] = BURIAL_FRACTION_RANGE
    """(min, max) burial as a fraction of the target's height, in [0, 1)."""
    terrain_amplitude_scale: float = 1.0
    """The seabed relief's amplitude range times this (clutter and false shadows)."""
    mu_jitter: tuple[float, float] = MU_JITTER
    """(min, max) random factor on the target's and the seabed's backscatter strengths."""
    view_noise_level: tuple[float, float] | None = None
    """(min, max) of each view's mean additive noise intensity, drawn log-uniformly for every view
    (``draw_view_noise_levels``), in place of the sonar's one ``noise_level``: passes of one target
    differ in signal-to-noise ratio, so a view can be too noisy to tell the class while another of
    the same target is clear. None: every view has the sonar's ``noise_level``."""

    def __post_init__(self) -> None:
        for name, flag in (("burial_fraction", "--burial"), ("mu_jitter", "--mu-jitter"), ("view_noise_level", "--view-noise")):
            value = getattr(self, name)
            if value is None and name == "view_noise_level":  # off: one noise level for every view
                continue
            try:
                pair = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                pair = ()
            if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
                raise ConfigError(f"{flag} takes MIN MAX, two finite numbers (got {value!r})")
            object.__setattr__(self, name, pair)
        for name in ("size_spread", "tilt_scale", "terrain_amplitude_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"--{name.replace('_', '-')} must be a finite number >= 0 (got {value!r})")
            object.__setattr__(self, name, float(value))
        if self.size_spread <= 0:
            raise ConfigError(f"--size-spread must be > 0 (got {self.size_spread:g})")
        # Widening [lo, hi] by s about its centre keeps lo > 0 while s < (hi + lo) / (hi - lo).
        limit = min((hi + lo) / (hi - lo) for shape in CLASS_SHAPES.values() for lo, hi in shape.dim_ranges_m)
        if self.size_spread >= limit:
            raise ConfigError(f"--size-spread {self.size_spread:g} takes some class's size to 0 m or below; "
                              f"use less than {math.floor(limit * 1000) / 1000:g}")
        widest = max(shape.tilt_range_deg for shape in CLASS_SHAPES.values()) * self.tilt_scale
        if widest > MAX_TILT_DEG:
            raise ConfigError(f"--tilt-scale {self.tilt_scale:g} gives tilts up to {widest:g} deg; at most {MAX_TILT_DEG:g}")
        if self.terrain_amplitude_scale > MAX_TERRAIN_AMPLITUDE_SCALE:
            raise ConfigError(f"--terrain-amplitude-scale must be at most {MAX_TERRAIN_AMPLITUDE_SCALE:g} "
                              f"(got {self.terrain_amplitude_scale:g})")
        lo, hi = self.burial_fraction
        if not 0 <= lo <= hi < 1:
            raise ConfigError(f"--burial takes MIN MAX with 0 <= MIN <= MAX < 1 (got {lo:g} {hi:g})")
        lo, hi = self.mu_jitter
        if not 0 < lo <= hi:
            raise ConfigError(f"--mu-jitter takes MIN MAX with 0 < MIN <= MAX (got {lo:g} {hi:g})")
        if self.view_noise_level is not None and not 0 < self.view_noise_level[0] <= self.view_noise_level[1]:
            lo, hi = self.view_noise_level
            raise ConfigError(f"--view-noise takes MIN MAX with 0 < MIN <= MAX (got {lo:g} {hi:g})")

    def to_dict(self) -> dict:
        return {"size_spread": self.size_spread, "tilt_scale": self.tilt_scale,
                "burial_fraction": list(self.burial_fraction),
                "terrain_amplitude_scale": self.terrain_amplitude_scale, "mu_jitter": list(self.mu_jitter),
                "view_noise_level": None if self.view_noise_level is None else list(self.view_noise_level)}

    @classmethod
    def from_dict(cls, data: dict) -> "SceneRanges":
        return cls(**data)

    def describe(self) -> str:
        """One line for logs: the preset these ranges are, or the settings that differ from the
        easy preset (``SceneRanges()``)."""
        for name, preset in DIFFICULTY_PRESETS.items():
            if self == preset:
                return f"{name} preset"
        defaults = SceneRanges().to_dict()
        return ", ".join(f"{k} {v}" for k, v in self.to_dict().items() if v != defaults[k])


DIFFICULTY_PRESETS: dict[str, SceneRanges] = {
    # The first ranges (SceneRanges()'s defaults, on which assets/ was trained): one view already
    # tells the class at 0.89 to 0.95 (benchmarks/results/difficulty_gpu.md).
    "easy": SceneRanges(),
    # Chosen by training SV and GMVATR + AVG on candidate stores (benchmarks/difficulty_sweep.py,
    # candidate light-snr-10): the ranges widened a little, and every view's noise level drawn
    # log-uniformly over 3.4 decades, so that about 30% of the passes bury the highlight in
    # noise while most of a target's six are clear. At full size the graph classifiers score 0.74
    # to 0.76 with one view and 0.96 with six, SV 0.84 and 0.96 (results/difficulty-calibrated/;
    # the 4,000-target sweep: benchmarks/results/difficulty_sweep_gpu.md).
    "calibrated": SceneRanges(size_spread=1.15, tilt_scale=1.5, burial_fraction=(0.0, 0.48), terrain_amplitude_scale=1.5,
                              mu_jitter=(0.45, 1.6), view_noise_level=(0.004, 10.0)),
}
"""Named randomisation ranges (``sonarsim dataset --difficulty NAME``)."""
DEFAULT_DIFFICULTY = "calibrated"
"""The preset of ``DatasetConfig``'s and ``sonarsim dataset``'s default ranges."""


@dataclass(frozen=True)
class SceneSpec:
    """Everything that makes a scene, reproducible from its fields alone."""

    target: TargetSpec
    terrain: TerrainSpec
    mu_target: float
    """Backscatter strength of the target (dimensionless)."""
    mu_seabed: float
    """Mean backscatter strength of the seabed (dimensionless)."""
    texture_seed: int = 0
    """Seed of the seabed reflectivity texture."""

    def __post_init__(self) -> None:
        for name in ("mu_target", "mu_seabed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0 (got {value!r})")

    def to_dict(self) -> dict:
        """Plain-JSON description (for metadata)."""
        out = dataclasses.asdict(self)
        out["target"]["volume_m3"] = self.target.volume_m3
        return out


def sample_scene(
    rng: np.random.Generator,
    class_name: str,
    *,
    materials: Materials = Materials(),
    terrain_kind: str = "perlin",
    dims_m=None,
    yaw_rad=None,
    jitter_materials: bool = True,
    ranges: SceneRanges = SceneRanges(),
) -> SceneSpec:
    """Draw a random scene of a class: size, pose, burial, terrain and materials.

    Args:
        rng: the only source of randomness.
        class_name: target class.
        materials: nominal backscatter strengths.
        terrain_kind: 'perlin' or 'flat'.
        dims_m: explicit dimensions (else drawn from the class's ranges) [m].
        yaw_rad: explicit yaw (else uniform) [rad].
        jitter_materials: draw mu around the nominal values (off for exact physics checks).
        ranges: how widely sizes, tilt, burial, relief and mu are drawn.
    """
    target = sample_target(rng, class_name, dims_m=dims_m, yaw_rad=yaw_rad, size_spread=ranges.size_spread,
                           tilt_scale=ranges.tilt_scale, burial_fraction=ranges.burial_fraction)
    terrain = sample_terrain(rng, terrain_kind, amplitude_scale=ranges.terrain_amplitude_scale)
    jitter = rng.uniform(*ranges.mu_jitter, size=2) if jitter_materials else np.ones(2)
    mu_nominal = getattr(materials, CLASS_SHAPES[class_name].material)
    return SceneSpec(
        target=target,
        terrain=terrain,
        mu_target=float(mu_nominal * jitter[0]),
        mu_seabed=float(materials.seabed * jitter[1]),
        texture_seed=int(rng.integers(0, 2**31 - 1)),
    )


def draw_view_noise_levels(rng: np.random.Generator, ranges: SceneRanges, count: int) -> np.ndarray | None:
    """Mean additive noise intensity of each of ``count`` views, log-uniform in
    ``ranges.view_noise_level`` (every decade of signal-to-noise ratio equally likely), as float32,
    the precision the renderer uses; None where the ranges draw no per-view noise (no draw is made).
    """
    if ranges.view_noise_level is None:
        return None
    lo, hi = ranges.view_noise_level
    return np.exp(rng.uniform(math.log(lo), math.log(hi), size=count)).astype(np.float32)
