"""Survey-geometry side scan: full-swath waterfalls of survey lines, port and starboard.

A survey (:class:`SurveySpec`) is a region, straight survey lines flown in order, targets placed on
one procedural seabed, and a seed. Each line is flown at ``speed_mps``; the sonar pings every
two-way travel time of its range (``2 * range_m / c``, c = 1500 m/s), so the pings are
``speed_mps * 2 * range_m / c`` apart along the track (0.133 m at 2 m/s and 50 m); each ping
records both sides in slant-range bins of ``bin_size_m`` from 0 to ``range_m``. Bins before the
first bottom return (slant range below the height from bottom) hold no echo: the nadir gap of
every side scan record.

The seabed is never one mesh: the renderer (``swath_render``) builds, for each block of pings,
a tile of one world-anchored terrain grid (plus the targets on it), so memory stays bounded over
kilometres and the tiles agree exactly where they meet. Everything is deterministic per seed.

Frame: x east, y north [m] of the survey's origin (``SurveySpec.origin_lat_deg``,
``origin_lon_deg``; ``sonarsim.world.geodesy`` gives latitude/longitude and UTM); headings
counter-clockwise from +x (east) [rad]; z up, the seabed's reference plane z = 0. Navigation per ping: time, x, y, heading, altitude, roll (starboard down
positive), pitch (nose up positive).
"""

from __future__ import annotations

import dataclasses
import datetime
import math
from dataclasses import dataclass, field

import numpy as np

from sonarsim.physics.config import Materials, SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.world.geodesy import DEFAULT_ORIGIN_LAT_DEG, DEFAULT_ORIGIN_LON_DEG, GeoFrame, check_origin
from sonarsim.world.targets import CLASS_NAMES, CLASS_SHAPES, TargetSpec, sample_target
from sonarsim.world.terrain import TerrainSpec, terrain_to_dict

SOUND_SPEED_MPS = 1500.0
"""Speed of sound in sea water [m/s] (ping period and XTF)."""
FREQUENCY_KHZ = 900.0
"""Nominal centre frequency of the simulated sonar [kHz] (recorded in XTF; the physics is frequency-free)."""
EPOCH = datetime.datetime(2026, 1, 1, tzinfo=datetime.timezone.utc)
"""Survey time 0 s (``SurveySpec.start_time_s`` and every ping's ``time_s`` count from it), UTC."""

FLAT_TILE_SPACING_M = 10.0
"""Grid spacing of a flat seabed's terrain tiles [m] (``swath_render``): a plane needs no finer cells."""

SWATH_PHYSICS_VERSIONS = ("legacy", "physical-2")
"""Survey-line physics (``SwathConfig.physics_version``): 'legacy', Lambert's law alone; 'physical-2',
the physical model's lobe (acoustic convention), facet weights and Rician glints."""

SURVEY_STREAM = 0x53574154
"""Tag ("SWAT") of the survey seed streams: nothing else draws from them."""
_SONAR = SonarConfig()  # the OID views' physics defaults, shared by the swath


def _positive(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
        raise ConfigError(f"{name} must be a finite number > 0 (got {value!r})")


def _non_negative(name: str, value) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
        raise ConfigError(f"{name} must be a finite number >= 0 (got {value!r})")


@dataclass(frozen=True)
class VehicleMotion:
    """Smooth random attitude and heave of the vehicle along a line: each is a sum of three
    sinusoids of random period (``period_range_s``) and phase, scaled to the given amplitude (peak
    of each component a third of it), drawn from the line's own seed stream."""

    roll_deg: float = 1.0
    """Roll amplitude [deg] (starboard down positive)."""
    pitch_deg: float = 0.5
    """Pitch amplitude [deg] (nose up positive)."""
    yaw_deg: float = 0.5
    """Heading wander about the line's heading [deg]."""
    heave_m: float = 0.1
    """Altitude wander about the nominal height from bottom [m]."""
    period_range_s: tuple[float, float] = (4.0, 30.0)
    """Periods of the sinusoids [s]."""

    def __post_init__(self) -> None:
        for name in ("roll_deg", "pitch_deg", "yaw_deg", "heave_m"):
            _non_negative(f"motion {name}", getattr(self, name))
        lo, hi = self.period_range_s
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ConfigError(f"motion period_range_s must be 0 < MIN <= MAX (got {self.period_range_s!r})")

    @classmethod
    def still(cls) -> "VehicleMotion":
        """No motion: the vehicle flies the line exactly, level, at the nominal altitude."""
        return cls(0.0, 0.0, 0.0, 0.0)


@dataclass(frozen=True)
class SwathConfig:
    """The survey sonar and how it is simulated; defaults are the paper's survey (50 m range,
    10 m height from bottom, 2 m/s) and the OID views' physics (``SonarConfig``'s defaults)."""

    range_m: float = 50.0
    """Slant range recorded on each side [m]; also sets the ping period 2 range / c."""
    altitude_m: float = 10.0
    """Nominal height from bottom of the sonar over the reference plane z = 0 [m]."""
    speed_mps: float = 2.0
    """Speed over ground along the line [m/s]."""
    bin_size_m: float = 0.05
    """Slant-range bin [m]. A 900 kHz class side scan resolves about c tau / 2 = 1.5 to 4 cm (pulses
    of 20 to 50 us); 5 cm is the coarse end of that, gives 1,000 bins per side at 50 m, and matches
    the 120 x 120 OID views' 2.5 cm pixels within a factor of two."""
    rays_per_bin: int = 2
    """Fan rays per range bin (per along-track ray)."""
    along_track_rays: int = 1
    """Rays across the horizontal beam of each ping."""
    beam_width_horizontal_deg: float = _SONAR.beam_width_horizontal_deg
    """Horizontal (along-track) beam width [deg]."""
    beam_tilt_deg: float = _SONAR.beam_tilt_deg
    """Depression of the vertical beam's axis below horizontal [deg]."""
    beam_width_vertical_deg: float = _SONAR.beam_width_vertical_deg
    """Vertical beam width (-3 dB, one way) [deg]."""
    absorption_db_per_m: float = _SONAR.absorption_db_per_m
    """Absorption, one way [dB/m]; the TVG compensates it exactly."""
    tvg_exponent: float = _SONAR.tvg_exponent
    """Receiver TVG N log10(r); two-way spreading is 40 log r."""
    reference_range_m: float = _SONAR.closest_range_m
    """Range at which spreading and TVG are normalised [m] (the OID views' closest range, so the
    survey's crops and the OID views share one intensity scale)."""
    physics: str = "full"
    """'full' (beam pattern, spreading, TVG, texture, speckle, noise) or 'ideal' (mu cos^2 only)."""
    texture_contrast: float = _SONAR.texture_contrast
    """Relative amplitude of the seabed reflectivity texture."""
    texture_wavelength_m: float = _SONAR.texture_wavelength_m
    """Base wavelength of the reflectivity texture [m]."""
    speckle_looks: int = _SONAR.speckle_looks
    """Gamma speckle looks (0 = off)."""
    noise_level: float = _SONAR.noise_level
    """Mean additive noise intensity (0 = off)."""
    terrain_resolution_m: float = 0.1
    """Spacing of the world terrain grid [m] (the relief's shortest wavelength is 0.8 m)."""
    block_pings: int = 512
    """Pings rendered per block (one terrain tile each): bounds the memory of a line."""
    motion: VehicleMotion = field(default_factory=VehicleMotion)
    """Vehicle motion along each line."""
    deterministic: bool = True
    """Accumulate in 64-bit fixed point (bit-identical on CUDA run to run)."""
    frequency_khz: float = FREQUENCY_KHZ
    """Centre frequency of the sonar [kHz], recorded in the XTF headers (a sensor preset sets it with
    the absorption it implies; the swath's scattering itself takes no frequency)."""
    physics_version: str = "legacy"
    """'legacy' (Lambert's law alone, as survey lines were first rendered) or 'physical-2' (the
    physical model's scattering, ``SWATH_PHYSICS_VERSIONS``): each target's Kirchhoff specular
    lobe in the acoustic convention (``SurveyTarget.specular``, ``materials.py``), every ray
    weighted by the area it stands for, and coherent glints with Rician statistics, unclipped.
    Scenario survey lines use 'physical-2'."""

    def __post_init__(self) -> None:
        for name in ("range_m", "altitude_m", "speed_mps", "bin_size_m", "frequency_khz", "beam_width_horizontal_deg",
                     "beam_width_vertical_deg", "reference_range_m", "texture_wavelength_m", "terrain_resolution_m"):
            _positive(name, getattr(self, name))
        for name in ("rays_per_bin", "along_track_rays", "block_pings"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name} must be an integer >= 1 (got {value!r})")
        if self.physics not in ("full", "ideal"):
            raise ConfigError(f"physics must be full or ideal (got {self.physics!r})")
        if self.physics_version not in SWATH_PHYSICS_VERSIONS:
            raise ConfigError(f"physics_version must be one of {', '.join(SWATH_PHYSICS_VERSIONS)} "
                              f"(got {self.physics_version!r})")
        if self.altitude_m >= self.range_m:
            raise ConfigError(f"altitude_m {self.altitude_m:g} must be below range_m {self.range_m:g}: "
                              "the sonar would record no seabed")
        if self.range_m / self.bin_size_m > 20000:
            raise ConfigError(f"range_m / bin_size_m gives {self.range_m / self.bin_size_m:.0f} bins; at most 20000")
        if self.motion.heave_m >= 0.5 * self.altitude_m:
            raise ConfigError(f"motion heave_m {self.motion.heave_m:g} must be below half the altitude {self.altitude_m:g}")

    # Derived timing and sampling, in one place.
    @property
    def ping_period_s(self) -> float:
        """Two-way travel time to the end of the range: one ping per period [s]."""
        return 2.0 * self.range_m / SOUND_SPEED_MPS

    @property
    def ping_spacing_m(self) -> float:
        """Along-track distance between pings [m]."""
        return self.speed_mps * self.ping_period_s

    @property
    def bin_count(self) -> int:
        """Slant-range bins per side."""
        return int(math.ceil(self.range_m / self.bin_size_m - 1e-9))

    def sonar_config(self) -> SonarConfig:
        """The OID sonar config of the same physics (what ``render.sonar_params`` packs)."""
        return SonarConfig(
            altitude_m=self.altitude_m, closest_range_m=self.reference_range_m,
            beam_width_horizontal_deg=self.beam_width_horizontal_deg, physics=self.physics,
            beam_tilt_deg=self.beam_tilt_deg, beam_width_vertical_deg=self.beam_width_vertical_deg,
            absorption_db_per_m=self.absorption_db_per_m, tvg_exponent=self.tvg_exponent,
            texture_contrast=self.texture_contrast, texture_wavelength_m=self.texture_wavelength_m,
            speckle_looks=self.speckle_looks, noise_level=self.noise_level, deterministic=self.deterministic,
            rays_per_bin=self.rays_per_bin, along_track_rays=self.along_track_rays,
            patch_size_m=min(3.0, self.reference_range_m),
        )

    def replace(self, **changes) -> "SwathConfig":
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_sonar(cls, sonar: SonarConfig, **changes) -> "SwathConfig":
        """The survey sonar with an OID sonar config's physics (beam, gain, texture, speckle, noise,
        rays, physics version), e.g. the one a dataset was rendered with; geometry from ``changes``
        or the defaults."""
        physics = {name: getattr(sonar, name) for name in (
            "beam_width_horizontal_deg", "beam_tilt_deg", "beam_width_vertical_deg", "absorption_db_per_m",
            "tvg_exponent", "physics", "texture_contrast", "texture_wavelength_m", "speckle_looks", "noise_level",
            "deterministic")}
        physics["reference_range_m"] = sonar.closest_range_m
        # The survey line's version of the views' physics: 'physical-2' has one (its lobe, facet
        # weights and glints); 'legacy' and the withdrawn 'physical' render as 'legacy'.
        physics["physics_version"] = "physical-2" if sonar.physics_version == "physical-2" else "legacy"
        return cls(**{**physics, **changes})

    def to_dict(self) -> dict:
        out = dataclasses.asdict(self)
        out["ping_period_s"] = self.ping_period_s
        out["ping_spacing_m"] = self.ping_spacing_m
        out["bin_count"] = self.bin_count
        out["sound_speed_mps"] = SOUND_SPEED_MPS
        return out


@dataclass(frozen=True)
class SurveyLine:
    """One straight survey line, flown from start to end."""

    start_xy_m: tuple[float, float]
    """Where the line starts (x, y) [m]."""
    end_xy_m: tuple[float, float]
    """Where it ends (x, y) [m]."""

    def __post_init__(self) -> None:
        for name in ("start_xy_m", "end_xy_m"):
            value = tuple(float(v) for v in getattr(self, name))
            if len(value) != 2 or not all(math.isfinite(v) for v in value):
                raise ConfigError(f"a line's {name} must be two finite numbers (got {getattr(self, name)!r})")
            object.__setattr__(self, name, value)
        if self.length_m <= 0:
            raise ConfigError(f"a survey line must have a length > 0 (start and end are both {self.start_xy_m})")

    @property
    def length_m(self) -> float:
        return math.hypot(self.end_xy_m[0] - self.start_xy_m[0], self.end_xy_m[1] - self.start_xy_m[1])

    @property
    def heading_rad(self) -> float:
        """Heading along the line, counter-clockwise from +x [rad]."""
        return math.atan2(self.end_xy_m[1] - self.start_xy_m[1], self.end_xy_m[0] - self.start_xy_m[0])

    def ping_count(self, config: SwathConfig) -> int:
        """Pings along the line: one at the start and every ``ping_spacing_m`` up to the end."""
        return int(math.floor(self.length_m / config.ping_spacing_m + 1e-9)) + 1


@dataclass(frozen=True)
class SurveyTarget:
    """A target on the survey's seabed."""

    target: TargetSpec
    """Class, size and pose (yaw in the world frame)."""
    x_m: float
    """Position of its centre, east [m]."""
    y_m: float
    """Position of its centre, north [m]."""
    mu: float = 1.0
    """Backscatter strength (Lambert's mu)."""
    specular: float = 0.0
    """Normal-incidence power reflection coefficient R^2 of its specular lobe, in image units
    (``materials.Material.specular``); 0: no lobe. Rendered by physics version 'physical-2' only."""
    rms_slope: float = 0.1
    """RMS slope of its surface's micro-facets, the lobe's width [rad]."""

    def __post_init__(self) -> None:
        _non_negative("target specular", self.specular)
        _positive("target rms_slope", self.rms_slope)


@dataclass(frozen=True)
class SurveySpec:
    """What a survey renders: region, lines in flight order, targets, seabed and seed."""

    lines: tuple[SurveyLine, ...]
    """Survey lines in flight order."""
    targets: tuple[SurveyTarget, ...] = ()
    """Targets on the seabed."""
    region_m: tuple[float, float, float, float] = (0.0, 0.0, 1200.0, 1200.0)
    """(x_min, y_min, x_max, y_max) of the survey region [m]; every line must lie inside it."""
    terrain: TerrainSpec = TerrainSpec()
    """The seabed's relief (one seabed for the whole survey; its seed is drawn from ``seed``)."""
    mu_seabed: float = 0.5
    """Mean backscatter strength of the seabed."""
    seed: int = 0
    """Survey seed: relief and texture seeds, each line's motion and speckle derive from it."""
    start_time_s: float = 0.0
    """Time of the first ping of the first line [s] (seconds after 2026-01-01T00:00:00 UTC in XTF)."""
    line_gap_s: float = 60.0
    """Time between the end of a line and the start of the next (the turn) [s]."""
    origin_lat_deg: float = DEFAULT_ORIGIN_LAT_DEG
    """Latitude of the local frame's origin (x = y = 0) [deg north, WGS 84]; x and y are metres
    east and north of it (``sonarsim.world.geodesy``). The default is open water in Buzzards Bay,
    Massachusetts."""
    origin_lon_deg: float = DEFAULT_ORIGIN_LON_DEG
    """Longitude of the origin [deg east, WGS 84]."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "lines", tuple(self.lines))
        lat, lon = check_origin(self.origin_lat_deg, self.origin_lon_deg)
        object.__setattr__(self, "origin_lat_deg", lat)
        object.__setattr__(self, "origin_lon_deg", lon)
        object.__setattr__(self, "targets", tuple(self.targets))
        if not self.lines:
            raise ConfigError("a survey needs at least one line")
        x0, y0, x1, y1 = (float(v) for v in self.region_m)
        if not (x1 > x0 and y1 > y0):
            raise ConfigError(f"region must be X_MIN Y_MIN X_MAX Y_MAX with X_MAX > X_MIN and Y_MAX > Y_MIN (got {self.region_m})")
        object.__setattr__(self, "region_m", (x0, y0, x1, y1))
        tol = 1e-6
        for index, line in enumerate(self.lines):
            for point in (line.start_xy_m, line.end_xy_m):
                if not (x0 - tol <= point[0] <= x1 + tol and y0 - tol <= point[1] <= y1 + tol):
                    raise ConfigError(f"line {index} point ({point[0]:g}, {point[1]:g}) lies outside the region "
                                      f"[{x0:g}, {x1:g}] x [{y0:g}, {y1:g}]: move the line or widen the region")
        for index, t in enumerate(self.targets):
            if not (x0 <= t.x_m <= x1 and y0 <= t.y_m <= y1):
                raise ConfigError(f"target {index} at ({t.x_m:g}, {t.y_m:g}) lies outside the region")
        _positive("mu_seabed", self.mu_seabed)
        _non_negative("line_gap_s", self.line_gap_s)

    def seed_sequence(self, *key: int) -> np.random.SeedSequence:
        """The survey's seed stream tagged by ``key`` (e.g. ``(line_index, 0)`` for its motion)."""
        return np.random.SeedSequence(int(self.seed), spawn_key=(SURVEY_STREAM, *key))

    def resolved_terrain(self) -> TerrainSpec:
        """The relief with its seed drawn from the survey seed (the same for every line)."""
        seed = int(self.seed_sequence(0xFFFF).generate_state(1)[0]) & 0x7FFFFFFF
        return dataclasses.replace(self.terrain, seed=seed)

    def geo_frame(self) -> GeoFrame:
        """The local frame on the Earth: latitude/longitude and UTM of every (x, y)."""
        return GeoFrame(self.origin_lat_deg, self.origin_lon_deg)

    def texture_seed(self) -> int:
        return int(self.seed_sequence(0xFFFE).generate_state(1)[0]) & 0x7FFFFFFF


@dataclass(frozen=True)
class LineNavigation:
    """Navigation of every ping of a line (float64 [ping] each)."""

    time_s: np.ndarray
    along_m: np.ndarray
    """Distance from the line's start along its heading [m]."""
    x_m: np.ndarray
    y_m: np.ndarray
    heading_rad: np.ndarray
    """Vehicle heading, counter-clockwise from +x [rad]."""
    altitude_m: np.ndarray
    """Height of the sonar over the reference plane z = 0 [m]."""
    roll_rad: np.ndarray
    pitch_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.time_s)

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}


def _smooth_wander(rng: np.random.Generator, time_s: np.ndarray, amplitude: float, periods_s) -> np.ndarray:
    periods = rng.uniform(periods_s[0], periods_s[1], size=3)
    phases = rng.uniform(0.0, 2.0 * math.pi, size=3)
    if amplitude == 0.0:
        return np.zeros_like(time_s)
    waves = np.sin(2.0 * math.pi * time_s[:, None] / periods[None, :] + phases[None, :])
    return amplitude / 3.0 * waves.sum(axis=1)


def line_navigation(spec: SurveySpec, config: SwathConfig, line_index: int) -> LineNavigation:
    """Pose of every ping of a line: on the line, with the line's own seeded motion."""
    line = spec.lines[line_index]
    count = line.ping_count(config)
    ping = np.arange(count, dtype=np.float64)
    along_m = ping * config.ping_spacing_m
    start_s = spec.start_time_s + sum(
        spec.lines[i].ping_count(config) * config.ping_period_s + spec.line_gap_s for i in range(line_index))
    local_s = ping * config.ping_period_s
    heading = line.heading_rad
    rng = np.random.default_rng(spec.seed_sequence(line_index, 0))
    m = config.motion
    roll = _smooth_wander(rng, local_s, math.radians(m.roll_deg), m.period_range_s)
    pitch = _smooth_wander(rng, local_s, math.radians(m.pitch_deg), m.period_range_s)
    yaw = _smooth_wander(rng, local_s, math.radians(m.yaw_deg), m.period_range_s)
    heave = _smooth_wander(rng, local_s, m.heave_m, m.period_range_s)
    return LineNavigation(
        time_s=start_s + local_s,
        along_m=along_m,
        x_m=line.start_xy_m[0] + along_m * math.cos(heading),
        y_m=line.start_xy_m[1] + along_m * math.sin(heading),
        heading_rad=heading + yaw,
        altitude_m=config.altitude_m + heave,
        roll_rad=roll,
        pitch_rad=pitch,
    )


def ping_seeds(spec: SurveySpec, line_index: int, first_ping: int, count: int) -> np.ndarray:
    """Speckle seed of every (ping, side) in ``[first_ping, first_ping + count)``: uint32 [count * 2],
    ping-major, a hash of (survey seed, line, ping, side) so a ping's speckle does not depend on the
    block it was rendered in."""
    base = np.uint64(int(spec.seed_sequence(line_index, 1).generate_state(1, dtype=np.uint64)[0]))
    index = (np.arange(first_ping, first_ping + count, dtype=np.uint64)[:, None] * np.uint64(2)
             + np.arange(2, dtype=np.uint64)[None, :]).ravel()
    with np.errstate(over="ignore"):  # splitmix64: wrapping arithmetic is the point
        z = base + (index + np.uint64(1)) * np.uint64(0x9E3779B97F4A7C15)
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z & np.uint64(0x7FFFFFFF)).astype(np.uint32)


# -- survey files: a plan as JSON, random targets --------------------------------------------------
def draw_survey_targets(rng: np.random.Generator, count: int, region_m, *, margin_m: float = 2.0,
                        materials=None) -> tuple[SurveyTarget, ...]:
    """``count`` random targets, uniform over the region (``margin_m`` inside its edges): class
    uniform over the five, size and pose as the OID data draw them (``targets.sample_target``), mu
    the class material's nominal strength."""
    materials = materials or Materials()
    x0, y0, x1, y1 = region_m
    margin_x_m, margin_y_m = min(margin_m, (x1 - x0) / 4), min(margin_m, (y1 - y0) / 4)  # a small region: its middle
    out = []
    for _ in range(count):
        class_name = CLASS_NAMES[int(rng.integers(0, len(CLASS_NAMES)))]
        target = sample_target(rng, class_name)
        x = float(rng.uniform(x0 + margin_x_m, x1 - margin_x_m))
        y = float(rng.uniform(y0 + margin_y_m, y1 - margin_y_m))
        out.append(SurveyTarget(target, x, y, float(getattr(materials, CLASS_SHAPES[class_name].material))))
    return tuple(out)


def target_to_dict(t: SurveyTarget) -> dict:
    spec = t.target
    return {"class_name": spec.class_name, "dims_m": list(spec.dims_m), "yaw_rad": spec.yaw_rad,
            "tilt_rad": spec.tilt_rad, "burial_m": spec.burial_m, "shape_seed": spec.shape_seed,
            "x_m": t.x_m, "y_m": t.y_m, "mu": t.mu, "specular": t.specular, "rms_slope": t.rms_slope}


def target_from_dict(d: dict) -> SurveyTarget:
    try:
        spec = TargetSpec(class_name=d["class_name"], dims_m=tuple(float(v) for v in d["dims_m"]),
                          yaw_rad=float(d.get("yaw_rad", 0.0)), tilt_rad=float(d.get("tilt_rad", 0.0)),
                          burial_m=float(d.get("burial_m", 0.0)), shape_seed=int(d.get("shape_seed", 0)))
        return SurveyTarget(spec, float(d["x_m"]), float(d["y_m"]), float(d.get("mu", 1.0)),
                            float(d.get("specular", 0.0)), float(d.get("rms_slope", 0.1)))
    except ConfigError as exc:  # a value out of range: the spec's own message
        raise ConfigError(f"a target of the plan: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(f"a target needs class_name, dims_m, x_m and y_m ({exc})") from None


def spec_to_dict(spec: SurveySpec) -> dict:
    """Plain JSON of a survey (the plan file format, targets included)."""
    return {
        "region_m": list(spec.region_m),
        "lines": [{"start_xy_m": list(line.start_xy_m), "end_xy_m": list(line.end_xy_m)} for line in spec.lines],
        "targets": [target_to_dict(t) for t in spec.targets],
        "terrain": terrain_to_dict(spec.terrain),
        "mu_seabed": spec.mu_seabed,
        "seed": spec.seed,
        "start_time_s": spec.start_time_s,
        "line_gap_s": spec.line_gap_s,
        "origin_lat_deg": spec.origin_lat_deg,
        "origin_lon_deg": spec.origin_lon_deg,
    }


def spec_from_dict(data: dict, *, seed: int | None = None, target_count: int | None = None) -> SurveySpec:
    """A survey from its plan JSON: ``lines`` (each ``start_xy_m``, ``end_xy_m``) and optional
    ``region_m``, ``targets``, ``target_count`` (random targets drawn from the seed when no targets
    are listed), ``terrain``, ``mu_seabed``, ``seed``, ``start_time_s``, ``line_gap_s``,
    ``origin_lat_deg``, ``origin_lon_deg``.

    Args:
        seed, target_count: override the file's values where given.
    """
    if not isinstance(data, dict) or not isinstance(data.get("lines"), list):
        raise ConfigError("a survey plan is a JSON object with a list 'lines' of {start_xy_m, end_xy_m}")
    try:
        lines = tuple(SurveyLine(tuple(line["start_xy_m"]), tuple(line["end_xy_m"])) for line in data["lines"])
    except (KeyError, TypeError) as exc:
        raise ConfigError(f"every line of a plan needs start_xy_m and end_xy_m ({exc})") from None
    seed = int(data.get("seed", 0) if seed is None else seed)
    region = tuple(float(v) for v in data.get("region_m", (0.0, 0.0, 1200.0, 1200.0)))
    if len(region) != 4:
        raise ConfigError(f"region_m must be X_MIN Y_MIN X_MAX Y_MAX (got {data.get('region_m')!r})")
    terrain = TerrainSpec(**data["terrain"]) if isinstance(data.get("terrain"), dict) else TerrainSpec()
    targets = tuple(target_from_dict(t) for t in data.get("targets") or ())
    spec = SurveySpec(lines=lines, targets=targets, region_m=region, terrain=terrain,
                      mu_seabed=float(data.get("mu_seabed", 0.5)), seed=seed,
                      start_time_s=float(data.get("start_time_s", 0.0)), line_gap_s=float(data.get("line_gap_s", 60.0)),
                      origin_lat_deg=data.get("origin_lat_deg", DEFAULT_ORIGIN_LAT_DEG),
                      origin_lon_deg=data.get("origin_lon_deg", DEFAULT_ORIGIN_LON_DEG))
    count = plan_target_count(data, target_count)
    if not targets and count:  # drawn once the region is known to be valid
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(SURVEY_STREAM, 0xFFFD)))
        spec = dataclasses.replace(spec, targets=draw_survey_targets(rng, count, spec.region_m))
    return spec


def plan_target_count(data: dict, target_count: int | None = None) -> int:
    """Targets a plan puts on the seabed: its listed ``targets``, else ``target_count`` (the argument,
    else the plan's), before any is drawn; raises ConfigError for a count that is not an integer >= 0."""
    if isinstance(data.get("targets"), list) and data["targets"]:
        return len(data["targets"])
    count = data.get("target_count", 0) if target_count is None else target_count
    if isinstance(count, bool) or not isinstance(count, (int, float)) or count != int(count) or count < 0:
        raise ConfigError(f"target_count must be an integer >= 0 (got {count!r})")
    return int(count)
