"""Configuration of the side scan sonar model: geometry, rays, physics and noise.

Every field carries its unit in its name or docstring. Defaults are the paper's OID geometry
(pass length 75 m, closest approach 12 m, height from bottom 3 m, 120 x 120 pixels over a
3 m x 3 m patch) and this project's default ray density (4 x 4 = 16 rays per pixel).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from sonarsim.core.errors import ConfigError
from sonarsim.physics.motion import PassMotion

PHYSICS_MODELS = ("full", "ideal")
PHYSICS_VERSIONS = ("legacy", "physical", "physical-2")
"""'legacy': the model before the physical one, bit for bit (old stores verify); 'physical':
per-material Lambert and specular scattering, pass motion, noise from the sonar equation, with the
specular lobe in the radar normalisation (4 pi too strong), glints under the diffuse speckle and
receiver clipping, kept bit for bit so that its stores verify; 'physical-2' (``physical()``): the
lobe in the acoustic convention (``materials.py``), coherent glints with Rician statistics and
images that keep linear intensity unclipped."""
PHYSICAL_VERSIONS = ("physical", "physical-2")
"""The versions rendered by the physical kernels (``_kernels_physical``)."""
RANGE_MODES = ("slant", "ground")


@dataclass(frozen=True)
class Materials:
    """Lambertian backscatter strengths mu (dimensionless, intensity = mu * cos^2(incidence))."""

    seabed: float = 0.5
    """mu of the seabed before its reflectivity texture (sand-like)."""
    target: float = 1.0
    """mu of man-made targets (cylinder, cone, block, pyramid)."""
    rock: float = 1.0
    """mu of rocks (as targets': brightness alone must not give a rock away)."""


@dataclass(frozen=True)
class SonarConfig:
    """Side scan sonar, OID pass and image settings.

    The vehicle flies a straight pass at ``altitude_m`` above the reference seabed plane z = 0,
    whose closest point of approach is ``closest_range_m`` from the target (ground distance).
    The target is on the port side. Only the pings and ranges that cover the
    ``patch_size_m`` x ``patch_size_m`` patch centred on the target are cast.
    """

    # Geometry
    altitude_m: float = 3.0
    """Height of the sonar above the reference seabed plane (HFB) [m]."""
    closest_range_m: float = 12.0
    """Ground distance from the track to the target at closest approach (R) [m]."""
    pass_length_m: float = 75.0
    """Length of the OID pass (L) [m]; recorded in metadata, only the patch's pings are cast."""
    patch_size_m: float = 3.0
    """Side of the square patch imaged around the target [m] (the paper's text: 3 m)."""
    image_size: int = 120
    """Pixels per side of the view: rows are pings (along-track), columns range bins."""
    range_mode: str = "slant"
    """'slant': columns are slant-range bins (what a side scan records); 'ground': columns are
    ground-range bins, using the flat-seabed slant-to-ground correction."""

    # Rays
    rays_per_bin: int = 4
    """Fan rays per range bin and along-track ray, spaced uniformly in range on a flat seabed."""
    along_track_rays: int = 4
    """Rays per ping spread across the horizontal beam width."""
    beam_width_horizontal_deg: float = 0.3
    """Horizontal (along-track) beam width [deg]."""

    terrain_resolution_m: float = 0.05
    """Grid spacing of the terrain heightmap mesh [m] (a flat seabed uses one cell)."""

    # Physics
    physics: str = "full"
    """'full': beam pattern, spreading loss, TVG and speckle; 'ideal': each pixel is the mean
    of mu * cos^2(incidence) over its rays, nothing else."""
    physics_version: str = "legacy"
    """Scattering and noise model, one of ``PHYSICS_VERSIONS``. Stays 'legacy' by default: a store
    made before this field existed reads back as legacy. The physical model is
    ``SonarConfig.physical()`` (the dataset's ``--difficulty physical``)."""
    materials: Materials = field(default_factory=Materials)
    """Backscatter strengths (legacy materials; the physical model's are ``materials.MATERIALS``)."""
    beam_tilt_deg: float = 15.0
    """Depression angle of the vertical beam's axis below horizontal [deg]."""
    beam_width_vertical_deg: float = 40.0
    """Vertical beam width (-3 dB, one way) [deg]."""
    absorption_db_per_m: float = 0.1
    """Acoustic absorption, one way [dB/m] (about 0.1 dB/m near 500 kHz in sea water)."""
    tvg_exponent: float = 3.0
    """Time-varying gain N log10(r) applied by the receiver (30 log r by default); spreading is
    40 log r two way, so a residual 1/r remains, as on many real systems."""
    texture_contrast: float = 0.35
    """Relative amplitude of the procedural seabed reflectivity texture (0 = uniform)."""
    texture_wavelength_m: float = 0.6
    """Base wavelength of the seabed reflectivity texture [m]."""

    # Noise
    speckle_looks: int = 1
    """Looks L of the gamma speckle (mean 1, variance 1/L); 1 is exponential intensity (fully
    developed single-look speckle, the hardest case for a classifier); 0 = off."""
    noise_level: float = 0.002
    """Mean of the additive (exponentially distributed) noise intensity; 0 = off."""

    # Physical model (physics_version 'physical' or 'physical-2'; ignored by 'legacy'). A store made before these
    # fields existed has the legacy version, which reads none of them.
    source_level_db: float = 205.0
    """Source level SL [dB re 1 uPa at 1 m] (small 900 kHz class side scans: 200 to 215)."""
    noise_spectral_level_db: float = 44.0
    """Noise spectrum level NL [dB re 1 uPa^2/Hz]: thermal noise at 900 kHz, -15 + 20 log10(f / kHz)."""
    directivity_index_db: float = 30.0
    """Receive directivity index DI [dB] (a 0.3 x 40 deg beam)."""
    pulse_length_s: float = 50e-6
    """Pulse length tau [s]: bandwidth 1/tau, range resolution c tau / 2."""
    sound_speed_mps: float = 1500.0
    """Sound speed c [m/s]."""
    pulse_blur: bool = True
    """Spread each return over the pulse's range extent c tau / 2 (``pass_geometry.pulse_spill``)."""
    correlated_speckle: bool = True
    """Speckle correlated over the resolution cell (``pass_geometry.speckle_cell``), not per pixel."""
    saturation: float = 1000.0
    """Receiver saturation [image units, 30 dB above ``materials.IMAGE_REFERENCE_DB``]: version
    'physical' clips every pixel to it; 'physical-2' keeps linear intensity unclipped (the store
    holds what the sonar equation gives) and this level only counts saturated pixels (displays clip)."""
    motion: PassMotion = field(default_factory=PassMotion)
    """Bounds of the vehicle's motion per pass (default: none)."""

    # Numerics
    deterministic: bool = True
    """Accumulate returns in 64-bit fixed point (integer atomics do not depend on order), so a
    batch is bit-identical run to run on CUDA too. False uses float atomics."""

    def __post_init__(self) -> None:
        if isinstance(self.motion, dict):  # read back from a store's JSON
            object.__setattr__(self, "motion", PassMotion(**self.motion))
        self.validate()

    def validate(self) -> None:
        """Raise ConfigError naming the first bad value."""
        positive = {
            "altitude_m": self.altitude_m,
            "closest_range_m": self.closest_range_m,
            "pass_length_m": self.pass_length_m,
            "patch_size_m": self.patch_size_m,
            "beam_width_horizontal_deg": self.beam_width_horizontal_deg,
            "beam_width_vertical_deg": self.beam_width_vertical_deg,
            "texture_wavelength_m": self.texture_wavelength_m,
            "terrain_resolution_m": self.terrain_resolution_m,
        }
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0 (got {value!r})")
        for name in ("image_size", "rays_per_bin", "along_track_rays"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"{name} must be an integer >= 1 (got {value!r})")
        if self.physics not in PHYSICS_MODELS:
            raise ConfigError(f"physics must be one of {', '.join(PHYSICS_MODELS)} (got {self.physics!r})")
        if self.range_mode not in RANGE_MODES:
            raise ConfigError(f"range_mode must be one of {', '.join(RANGE_MODES)} (got {self.range_mode!r})")
        if self.patch_size_m / 2 >= self.closest_range_m:
            raise ConfigError(
                f"patch_size_m must be < 2 * closest_range_m (got {self.patch_size_m} with R = {self.closest_range_m})"
            )
        if not (isinstance(self.speckle_looks, int) and self.speckle_looks >= 0):
            raise ConfigError(f"speckle_looks must be an integer >= 0 (got {self.speckle_looks!r})")
        for name in ("noise_level", "absorption_db_per_m", "texture_contrast"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0 (got {value!r})")
        if self.physics_version not in PHYSICS_VERSIONS:
            raise ConfigError(f"physics_version must be one of {', '.join(PHYSICS_VERSIONS)} (got {self.physics_version!r})")
        for name in ("pulse_length_s", "sound_speed_mps", "saturation"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0 (got {value!r})")
        for name in ("source_level_db", "noise_spectral_level_db", "directivity_index_db"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be finite (got {getattr(self, name)!r})")
        for name in ("pulse_blur", "correlated_speckle", "deterministic"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"{name} must be true or false (got {getattr(self, name)!r})")
        if not isinstance(self.motion, PassMotion):
            raise ConfigError(f"motion must be a PassMotion (got {type(self.motion).__name__})")
        for name in ("seabed", "target", "rock"):
            value = getattr(self.materials, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"materials.{name} must be > 0 (got {value!r})")

    def replace(self, **changes) -> "SonarConfig":
        """Return a copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def ideal(cls, **changes) -> "SonarConfig":
        """The 'ideal' physics: no beam pattern, spreading, gain, texture or noise."""
        return cls(physics="ideal", **changes)

    @classmethod
    def physical(cls, **changes) -> "SonarConfig":
        """The physical model in its latest version ('physical-2'): Lambert and specular scattering
        per material, the documented pass motion, noise from the sonar equation (no extra additive
        noise) and the absorption of sea water at 900 kHz (Francois and Garrison 1982, about
        0.3 dB/m at 10 C)."""
        settings = dict(physics_version="physical-2", motion=PassMotion.documented(), noise_level=0.0,
                        absorption_db_per_m=0.3)
        settings.update(changes)
        return cls(**settings)

    @property
    def is_physical(self) -> bool:
        """Rendered by the physical kernels (any of ``PHYSICAL_VERSIONS``)."""
        return self.physics_version in PHYSICAL_VERSIONS

    # Derived geometry, in one place.
    @property
    def pixel_size_m(self) -> float:
        """Along-track spacing of pings and ground size of a pixel [m]."""
        return self.patch_size_m / self.image_size

    @property
    def ground_window_m(self) -> tuple[float, float]:
        """Ground range from the track covered by the patch [m]."""
        half = self.patch_size_m / 2
        return self.closest_range_m - half, self.closest_range_m + half

    @property
    def bin_window_m(self) -> tuple[float, float]:
        """Range covered by the image columns in the column's own unit (slant or ground) [m]."""
        g0, g1 = self.ground_window_m
        if self.range_mode == "ground":
            return g0, g1
        h = self.altitude_m
        return math.hypot(g0, h), math.hypot(g1, h)

    @property
    def bin_size_m(self) -> float:
        """Width of one range bin [m]."""
        u0, u1 = self.bin_window_m
        return (u1 - u0) / self.image_size

    @property
    def max_slant_range_m(self) -> float:
        """Slant range of the far edge of the window [m]: hits beyond it cannot land in the image."""
        u1 = self.bin_window_m[1]
        return u1 if self.range_mode == "slant" else math.hypot(u1, self.altitude_m)

    @property
    def rays_per_pixel(self) -> int:
        """Rays aimed at each pixel on a flat seabed."""
        return self.rays_per_bin * self.along_track_rays

    def to_dict(self) -> dict:
        """Plain-JSON view of the config."""
        return dataclasses.asdict(self)
