"""A scene: one target on one seabed, with its materials. Views of a scene differ in theta and, where
``SceneRanges.view_noise_level`` asks for it, in their noise level (the pass's signal-to-noise ratio)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from dataclasses import dataclass

import numpy as np

from sonarsim.physics.config import Materials, SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.physics.materials import CLASS_MATERIALS, MATERIALS
from sonarsim.world.poses import posed_height_m, sample_target_with_pose
from sonarsim.world.targets import (
    BURIAL_FRACTION_RANGE, CLASS_SHAPES, POSE_MODELS, TargetSpec, spread_range, target_to_dict,
)
from sonarsim.world.terrain import (
    HEIGHTMAP_KIND, SEABED_MODELS, SEABED_TYPES, TerrainSpec, sample_seabed, sample_terrain, terrain_to_dict,
)

MATERIAL_MODELS = ("legacy", "physical")
"""'legacy': one Lambert strength per target class group (``config.Materials``); 'physical': each
scene's target made of a material of ``materials.CLASS_MATERIALS`` (diffuse and specular)."""
SPECULAR_JITTER = (0.7, 1.4)
"""Random factor on a physical material's reflection coefficient R^2."""
SLOPE_JITTER = (0.8, 1.25)
"""Random factor on a physical material's RMS slope (the lobe's width)."""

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
    before these knobs existed. Under the legacy models every setting changes values, never the number
    of draws; the 'resting'/'authors' poses, 'types' seabeds and 'physical' materials draw more (and
    other) values, but still only from the target's own generator, so the (seed, target, view)
    derivation of the randomness holds for any ranges.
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
    pose_model: str = "legacy"
    """How poses are drawn: 'legacy' (yaw and a small tilt), 'resting' (3-D resting poses) or
    'authors' (Euler angles uniform in +-90 deg, largest dimension 0.5 m); see ``poses.py``."""
    seabed_model: str = "legacy"
    """'legacy' (fBm relief) or 'types' (flat sand, rippled sand, mud, gravel; ``terrain.SEABED_TYPES``)."""
    material_model: str = "legacy"
    """'legacy' (``config.Materials``) or 'physical' (a material per scene, ``materials.CLASS_MATERIALS``)."""
    seabed_type: str = ""
    """Under the 'types' seabed model: every scene's seabed of this type (``terrain.SEABED_TYPES``),
    its parameters still drawn; '' (default): the type drawn by the types' shares."""
    heightmap_file: str = ""
    """A user's bathymetry (``dataset --scenario`` with a heightmap seabed): every scene's seabed is
    this file's (``heightmap.load_heightmap``) around a target centre drawn uniformly in
    ``heightmap_box_m``, in place of a drawn relief; '' (default): none."""
    heightmap_origin_xy_m: tuple[float, float] | None = None
    """World (x, y) of the map's element [0, 0] [m]; None: the file's."""
    heightmap_offset_m: float = 0.0
    """Added to every height of the map [m]."""
    heightmap_box_m: tuple[float, float, float, float] | None = None
    """(x_min, y_min, x_max, y_max) where the target centres are drawn [m]: the map less a scene's
    half-width, so that every scene lies on it."""
    heightmap_sha256: str = ""
    """SHA-256 of the file's bytes when the store was made: a changed file is refused."""

    def __post_init__(self) -> None:
        if self.heightmap_file:
            _check_heightmap_ranges(self)
        if self.seabed_type and (self.seabed_model != "types" or self.seabed_type not in SEABED_TYPES):
            raise ConfigError(f"seabed_type must be one of {', '.join(SEABED_TYPES)} under the 'types' seabed model "
                              f"(got {self.seabed_type!r} with seabed_model {self.seabed_model!r})")
        for name, choices in (("pose_model", POSE_MODELS), ("seabed_model", SEABED_MODELS), ("material_model", MATERIAL_MODELS)):
            if getattr(self, name) not in choices:
                raise ConfigError(f"{name} must be one of {', '.join(choices)} (got {getattr(self, name)!r})",
                                  fields=(name,))
        for name in ("burial_fraction", "mu_jitter", "view_noise_level"):
            value = getattr(self, name)
            if value is None and name == "view_noise_level":  # off: one noise level for every view
                continue
            try:
                pair = tuple(float(v) for v in value)
            except (TypeError, ValueError):
                pair = ()
            if len(pair) != 2 or not all(math.isfinite(v) for v in pair):
                raise ConfigError(f"{name} takes MIN MAX, two finite numbers (got {value!r})", fields=(name,))
            object.__setattr__(self, name, pair)
        for name in ("size_spread", "tilt_scale", "terrain_amplitude_scale"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a finite number >= 0 (got {value!r})", fields=(name,))
            object.__setattr__(self, name, float(value))
        if self.size_spread <= 0:
            raise ConfigError(f"size_spread must be > 0 (got {self.size_spread:g})", fields=("size_spread",))
        # Widening [lo, hi] by s about its centre keeps lo > 0 while s < (hi + lo) / (hi - lo).
        limit = min((hi + lo) / (hi - lo) for shape in CLASS_SHAPES.values() for lo, hi in shape.dim_ranges_m)
        if self.size_spread >= limit:
            raise ConfigError(f"size_spread {self.size_spread:g} takes some class's size to 0 m or below; "
                              f"use less than {math.floor(limit * 1000) / 1000:g}", fields=("size_spread",))
        widest = max(shape.tilt_range_deg for shape in CLASS_SHAPES.values()) * self.tilt_scale
        if widest > MAX_TILT_DEG:
            raise ConfigError(f"tilt_scale {self.tilt_scale:g} gives tilts up to {widest:g} deg; at most {MAX_TILT_DEG:g}",
                              fields=("tilt_scale",))
        if self.terrain_amplitude_scale > MAX_TERRAIN_AMPLITUDE_SCALE:
            raise ConfigError(f"terrain_amplitude_scale must be at most {MAX_TERRAIN_AMPLITUDE_SCALE:g} "
                              f"(got {self.terrain_amplitude_scale:g})", fields=("terrain_amplitude_scale",))
        lo, hi = self.burial_fraction
        if not 0 <= lo <= hi < 1:
            raise ConfigError(f"burial_fraction takes MIN MAX with 0 <= MIN <= MAX < 1 (got {lo:g} {hi:g})",
                              fields=("burial_fraction",))
        lo, hi = self.mu_jitter
        if not 0 < lo <= hi:
            raise ConfigError(f"mu_jitter takes MIN MAX with 0 < MIN <= MAX (got {lo:g} {hi:g})", fields=("mu_jitter",))
        if self.view_noise_level is not None and not 0 < self.view_noise_level[0] <= self.view_noise_level[1]:
            lo, hi = self.view_noise_level
            raise ConfigError(f"view_noise_level takes MIN MAX with 0 < MIN <= MAX (got {lo:g} {hi:g})",
                              fields=("view_noise_level",))

    def to_dict(self) -> dict:
        return {"size_spread": self.size_spread, "tilt_scale": self.tilt_scale,
                "burial_fraction": list(self.burial_fraction),
                "terrain_amplitude_scale": self.terrain_amplitude_scale, "mu_jitter": list(self.mu_jitter),
                "view_noise_level": None if self.view_noise_level is None else list(self.view_noise_level),
                "pose_model": self.pose_model, "seabed_model": self.seabed_model, "material_model": self.material_model,
                # only where set, so that a store made before the field existed keeps its identity
                **({"seabed_type": self.seabed_type} if self.seabed_type else {}),
                **({"heightmap_file": self.heightmap_file, "heightmap_origin_xy_m": self.heightmap_origin_xy_m,
                    "heightmap_offset_m": self.heightmap_offset_m, "heightmap_box_m": self.heightmap_box_m,
                    "heightmap_sha256": self.heightmap_sha256} if self.heightmap_file else {})}

    @classmethod
    def from_dict(cls, data: dict) -> "SceneRanges":
        return cls(**data)

    def describe(self) -> str:
        """One line for logs: the preset these ranges are, or the settings that differ from the
        easy preset (``SceneRanges()``)."""
        for name, preset in DIFFICULTIES.items():
            if self == preset.scene:
                return f"{name} preset"
        defaults = SceneRanges().to_dict()
        return ", ".join(f"{k} {v}" for k, v in self.to_dict().items() if v != defaults.get(k))


def heightmap_sha256(path: str) -> str:
    """SHA-256 (hex) of a heightmap file's bytes: the identity of a store's seabed."""
    import hashlib

    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def _check_heightmap_ranges(ranges: SceneRanges) -> None:
    """Heightmap fields as tuples, a non-empty box, and the file the store was made with."""
    if ranges.heightmap_origin_xy_m is not None:
        object.__setattr__(ranges, "heightmap_origin_xy_m", tuple(float(v) for v in ranges.heightmap_origin_xy_m))
    box = tuple(float(v) for v in ranges.heightmap_box_m or ())
    if len(box) != 4 or not (box[0] <= box[2] and box[1] <= box[3]):
        raise ConfigError(f"heightmap_box_m must be X_MIN Y_MIN X_MAX Y_MAX with MIN <= MAX (got {ranges.heightmap_box_m!r})")
    object.__setattr__(ranges, "heightmap_box_m", box)
    if not Path(ranges.heightmap_file).is_file():
        raise ConfigError(f"heightmap_file {ranges.heightmap_file}: no such file")
    if ranges.heightmap_sha256 and heightmap_sha256(ranges.heightmap_file) != ranges.heightmap_sha256:
        raise ConfigError(f"heightmap_file {ranges.heightmap_file} has changed since the store was made (its SHA-256 "
                          f"is not {ranges.heightmap_sha256[:12]}...): restore the file, or make a new store")


@dataclass(frozen=True)
class DifficultyPreset:
    """One difficulty: the ranges its scenes are drawn from and the sonar model they are rendered with.

    Example::

        preset = DIFFICULTIES["physical"]
        config = DatasetConfig(sonar=preset.sonar_config(rays_per_bin=4), scene=preset.scene)
    """

    name: str
    """The preset's name (``difficulty``), a key of ``DIFFICULTIES``."""
    scene: SceneRanges
    """The randomisation ranges of its scenes (sizes, poses, burial, seabed, materials)."""
    sonar: SonarConfig
    """Its sonar model at the model's defaults: ``SonarConfig()`` (legacy) or ``SonarConfig.physical()``."""

    def sonar_config(self, **changes) -> SonarConfig:
        """The preset's sonar model with ``changes`` (``SonarConfig`` fields) replaced."""
        return dataclasses.replace(self.sonar, **changes) if changes else self.sonar


DIFFICULTIES: dict[str, DifficultyPreset] = {
    # The first ranges (SceneRanges()'s defaults, on which assets/ was first trained), legacy sonar
    # (results/performance/difficulty_gpu.md).
    "easy": DifficultyPreset("easy", SceneRanges(), SonarConfig()),
    # Chosen by training SV and GMVATR + AVG on candidate stores (benchmarks/difficulty_sweep.py,
    # candidate light-snr-10): the ranges widened a little, and every view's noise level drawn
    # log-uniformly over 3.4 decades, so that a share of the passes bury the highlight in noise while
    # most of a target's six are clear (results/difficulty-calibrated/ at commit 09f5cb4; the 4,000-target sweep:
    # results/performance/difficulty_sweep_gpu.md). Legacy sonar.
    "calibrated": DifficultyPreset(
        "calibrated",
        SceneRanges(size_spread=1.15, tilt_scale=1.5, burial_fraction=(0.0, 0.48), terrain_amplitude_scale=1.5,
                    mu_jitter=(0.45, 1.6), view_noise_level=(0.004, 10.0)),
        SonarConfig()),
    # The physical model's scenes: 3-D resting poses, seabed types with ripples and stones, a
    # material per target; no per-view noise lottery (the sonar equation sets the noise), rendered
    # with SonarConfig.physical().
    "physical": DifficultyPreset(
        "physical",
        SceneRanges(size_spread=1.15, burial_fraction=(0.0, 0.3), mu_jitter=(0.7, 1.4),
                    pose_model="resting", seabed_model="types", material_model="physical"),
        SonarConfig.physical()),
}
"""The named difficulties (``difficulty``; ``sonarsim dataset --difficulty NAME``)."""
DEFAULT_DIFFICULTY = "physical"
"""The difficulty of ``DatasetConfig``'s and ``sonarsim dataset``'s defaults: scene ranges and sonar
model. Chosen on the validation split of a full 8,000 x 6 store with GMVATR + AVG (results/headroom/store-8000):
the shadow/seabed contrast an operator sees, and no per-view noise lottery, which was all that made
``calibrated`` hard (results/difficulty-calibrated/ at commit 09f5cb4). Version 'physical-2' (``SonarConfig.physical()``
now) is measured by ``scripts/physics_study.sh`` (docs/physics.md)."""


def difficulty_preset(name: str) -> DifficultyPreset:
    """The preset named ``name``; a ``ConfigError`` naming ``difficulty`` for any other name."""
    preset = DIFFICULTIES.get(name)
    if preset is None:
        raise ConfigError(f"difficulty must be one of {', '.join(sorted(DIFFICULTIES))} (got {name!r})")
    return preset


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
    target_material: str = ""
    """The target's material (``materials.MATERIALS``; '' under the legacy material model)."""
    specular: float = 0.0
    """Normal-incidence reflection coefficient R^2 of the target's specular lobe, image units (physical model)."""
    rms_slope: float = 0.1
    """RMS slope of the target's surface, the lobe's width [rad] (physical model)."""

    def __post_init__(self) -> None:
        for name in ("mu_target", "mu_seabed", "rms_slope"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be > 0 (got {value!r})")
        if not (math.isfinite(self.specular) and self.specular >= 0):
            raise ConfigError(f"specular must be >= 0 (got {self.specular!r})")

    def to_dict(self) -> dict:
        """Plain-JSON description (for metadata)."""
        out = dataclasses.asdict(self)
        out["target"] = target_to_dict(self.target)
        out["target"]["volume_m3"] = self.target.volume_m3
        out["terrain"] = terrain_to_dict(self.terrain)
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
    target = sample_target_with_pose(rng, class_name, ranges.pose_model, dims_m=dims_m, yaw_rad=yaw_rad,
                                     size_spread=ranges.size_spread, tilt_scale=ranges.tilt_scale,
                                     burial_fraction=ranges.burial_fraction)
    if ranges.heightmap_file:  # the user's bathymetry, around a drawn centre
        x0, y0, x1, y1 = ranges.heightmap_box_m
        centre = (float(rng.uniform(x0, x1)), float(rng.uniform(y0, y1)))
        terrain = TerrainSpec(kind=HEIGHTMAP_KIND, amplitude_m=0.0, heightmap_file=ranges.heightmap_file,
                              heightmap_origin_xy_m=ranges.heightmap_origin_xy_m, heightmap_centre_xy_m=centre,
                              heightmap_offset_m=ranges.heightmap_offset_m)
    elif ranges.seabed_model == "types":
        terrain = sample_seabed(rng, terrain_kind, amplitude_scale=ranges.terrain_amplitude_scale, seabed_type=ranges.seabed_type)
    else:
        terrain = sample_terrain(rng, terrain_kind, amplitude_scale=ranges.terrain_amplitude_scale)
    jitter = rng.uniform(*ranges.mu_jitter, size=2) if jitter_materials else np.ones(2)
    if ranges.material_model == "physical":
        return _physical_materials(rng, target, terrain, jitter, jitter_materials)
    mu_nominal = getattr(materials, CLASS_SHAPES[class_name].material)
    return SceneSpec(
        target=target,
        terrain=terrain,
        mu_target=float(mu_nominal * jitter[0]),
        mu_seabed=float(materials.seabed * jitter[1]),
        texture_seed=int(rng.integers(0, 2**31 - 1)),
    )


def _physical_materials(rng, target: TargetSpec, terrain: TerrainSpec, jitter, jitter_materials: bool) -> SceneSpec:
    """A scene whose target is made of a material drawn from its class's (physical model)."""
    choices = CLASS_MATERIALS[target.class_name]
    name = choices[int(rng.integers(0, len(choices)))]
    material = MATERIALS[name]
    spread = rng.uniform(size=2) if jitter_materials else np.full(2, 0.5)
    seabed = MATERIALS[SEABED_TYPES[terrain.seabed_type][0]] if terrain.seabed_type else MATERIALS["sand"]
    return SceneSpec(
        target=target,
        terrain=terrain,
        mu_target=float(material.lambert * jitter[0]),
        mu_seabed=float(seabed.lambert * jitter[1]),
        texture_seed=int(rng.integers(0, 2**31 - 1)),
        target_material=name,
        specular=float(material.specular * (SPECULAR_JITTER[0] + spread[0] * (SPECULAR_JITTER[1] - SPECULAR_JITTER[0]))),
        rms_slope=float(material.rms_slope * (SLOPE_JITTER[0] + spread[1] * (SLOPE_JITTER[1] - SLOPE_JITTER[0]))),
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


def physical_scene_metadata(spec: SceneSpec) -> dict[str, float]:
    """Per-target values of the physical model a store may record beside the legacy ones (for
    analysis; ``verify`` draws them again from the seed anyway). Materials and seabed types are
    indices into ``materials.MATERIALS`` and ``terrain.SEABED_TYPES`` (-1: the legacy model).

    Keys: ``roll_deg``, ``target_material`` (index), ``specular`` (R^2, image units), ``rms_slope``
    [rad], ``seabed_type`` (index), ``ripple_height_m``, ``ripple_wavelength_m``,
    ``ripple_direction_deg``, ``ripple_defects``, ``stone_height_m``, ``stone_size_m``.
    """
    terrain = spec.terrain
    return {
        "roll_deg": math.degrees(spec.target.roll_rad),
        "target_material": float(list(MATERIALS).index(spec.target_material)) if spec.target_material else -1.0,
        "specular": spec.specular,
        "rms_slope": spec.rms_slope,
        "seabed_type": float(list(SEABED_TYPES).index(terrain.seabed_type)) if terrain.seabed_type else -1.0,
        "ripple_height_m": terrain.ripple_height_m,
        "ripple_wavelength_m": terrain.ripple_wavelength_m,
        "ripple_direction_deg": math.degrees(terrain.ripple_direction_rad),
        "ripple_defects": terrain.ripple_defects,
        "stone_height_m": terrain.stone_height_m,
        "stone_size_m": terrain.stone_size_m,
    }


def with_explicit(spec: SceneSpec, ranges: SceneRanges, *, pitch_rad=None, roll_rad=None, burial_m=None,
                  material: str | None = None) -> SceneSpec:
    """A drawn scene with the values a user gave explicitly in place of the drawn ones.

    A pose given without a burial keeps the drawn burial's fraction of the posed height (at most
    the ranges' largest), so that a drawn nose-down burial does not swallow a target laid level.

    Args:
        spec: the scene ``sample_scene`` drew.
        ranges: the ranges it was drawn with.
        pitch_rad, roll_rad: pose [rad]; burial_m: burial [m]; material: a name of ``materials.MATERIALS``
            (the physical material model only). None: keep the drawn value.
    """
    target = spec.target
    if pitch_rad is not None or roll_rad is not None:
        drawn_height = posed_height_m(target.class_name, target.dims_m, target.roll_rad, target.tilt_rad, target.shape_seed)
        tilt = target.tilt_rad if pitch_rad is None else float(pitch_rad)
        roll = target.roll_rad if roll_rad is None else float(roll_rad)
        fraction = min(target.burial_m / drawn_height, ranges.burial_fraction[1])
        burial = fraction * posed_height_m(target.class_name, target.dims_m, roll, tilt, target.shape_seed)
        target = dataclasses.replace(target, tilt_rad=tilt, roll_rad=roll, burial_m=burial)
    if burial_m is not None:
        height = posed_height_m(target.class_name, target.dims_m, target.roll_rad, target.tilt_rad, target.shape_seed)
        if not 0 <= burial_m < height:
            raise ConfigError(f"burial must be >= 0 m and below the target's posed height {height:.3g} m (got {burial_m:g})")
        target = dataclasses.replace(target, burial_m=float(burial_m))
    spec = dataclasses.replace(spec, target=target)
    if material is not None:
        if ranges.material_model != "physical":
            raise ConfigError("a target material needs the physical material model (difficulty physical)",
                              fields=("difficulty",))
        if material not in MATERIALS:
            raise ConfigError(f"unknown material {material!r}; choose one of {', '.join(MATERIALS)}")
        m = MATERIALS[material]
        spec = dataclasses.replace(spec, target_material=material, mu_target=m.lambert, specular=m.specular,
                                   rms_slope=m.rms_slope)
    return spec
