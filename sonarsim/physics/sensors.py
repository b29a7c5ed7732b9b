"""Side scan sensors: named presets with their sources, and the water they work in.

A :class:`SensorSpec` holds what a data sheet gives (frequency, beam widths, range) and what the
sonar equation needs beside it (source level, noise, pulse length). It feeds the existing configs:
``SensorSpec.sonar_config`` replaces the fields of a ``SonarConfig`` (OID views) and
``SensorSpec.swath_config`` those of a ``SwathConfig`` (survey lines). Absorption follows the
frequency and the water (:class:`Water`, ``absorption.absorption_db_per_m``, Francois and Garrison
1982), the noise spectrum level the frequency (Mellen's thermal noise) unless a field gives them.

Every preset says where each of its numbers comes from: ``source`` names the data sheet (maker and
model) or says that there is none; ``assumed`` lists the fields that sheet does not state, set by
this project (documented in ``docs/scenarios.md``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

from sonarsim.physics.absorption import ABSORPTION_FORMULAS, absorption_db_per_m, thermal_noise_spectral_level_db
from sonarsim.core.errors import ConfigError

REFERENCE_BEAM_DEG2 = 0.3 * 40.0
"""Beam solid angle (horizontal x vertical width) [deg^2] at which ``DirectivityIndex`` is 30 dB (the default sonar)."""
REFERENCE_DIRECTIVITY_DB = 30.0
"""Receive directivity index of the default sonar's 0.3 x 40 deg beam [dB]."""


@dataclass(frozen=True)
class Water:
    """The water the sonar works in: sets absorption (and nothing else yet)."""

    temperature_c: float = 10.0
    """Temperature [deg C]."""
    salinity_psu: float = 35.0
    """Salinity [PSU]."""
    depth_m: float = 20.0
    """Depth of the sonar [m] (absorption's pressure terms)."""
    ph: float = 8.0
    """Acidity (boric acid term)."""
    formula: str = "francois-garrison"
    """Absorption formula, one of ``absorption.ABSORPTION_FORMULAS``."""

    def __post_init__(self) -> None:
        if self.formula not in ABSORPTION_FORMULAS:
            raise ConfigError(f"water formula must be one of {', '.join(ABSORPTION_FORMULAS)} (got {self.formula!r})")
        absorption_db_per_m(100.0, temperature_c=self.temperature_c, salinity_psu=self.salinity_psu,
                            depth_m=self.depth_m, ph=self.ph)  # checks the ranges

    def absorption_db_per_m(self, frequency_khz: float) -> float:
        """One-way absorption at a frequency in this water [dB/m]."""
        return absorption_db_per_m(frequency_khz, temperature_c=self.temperature_c, salinity_psu=self.salinity_psu,
                                   depth_m=self.depth_m, ph=self.ph, formula=self.formula)


@dataclass(frozen=True)
class SensorSpec:
    """One side scan sonar (one frequency channel)."""

    name: str
    """Preset name (``SENSOR_PRESETS``), or 'custom'."""
    frequency_khz: float
    """Centre frequency [kHz]: sets absorption and, unless given, the thermal noise level."""
    beam_width_horizontal_deg: float
    """Horizontal (along-track) beam width, -3 dB [deg]."""
    beam_width_vertical_deg: float
    """Vertical (across-track) beam width, -3 dB [deg]."""
    beam_tilt_deg: float
    """Depression of the vertical beam's axis below horizontal [deg]."""
    range_m: float
    """Slant range recorded per side [m] (survey lines)."""
    bin_size_m: float = 0.05
    """Slant-range bin of a survey line [m] (``range_bins`` in a scenario sets range_m / bins)."""
    pulse_length_s: float = 50e-6
    """Pulse length tau [s] (bandwidth 1 / tau)."""
    source_level_db: float = 205.0
    """Source level [dB re 1 uPa at 1 m]."""
    noise_spectral_level_db: float | None = None
    """Noise spectrum level [dB re 1 uPa^2/Hz]; None: thermal noise at ``frequency_khz``."""
    directivity_index_db: float | None = None
    """Receive directivity index [dB]; None: 30 dB scaled by the beam's solid angle against 0.3 x 40 deg."""
    sound_speed_mps: float = 1500.0
    """Sound speed [m/s] (pulse length to range resolution)."""
    absorption_db_per_m: float | None = None
    """One-way absorption [dB/m]; None: from the frequency and the water (``Water``)."""
    source: str = ""
    """Where the numbers come from: a maker's data sheet by name and model, or 'none'."""
    assumed: tuple[str, ...] = ()
    """Fields that source does not state (set by this project)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "assumed", tuple(self.assumed))
        for name in ("frequency_khz", "beam_width_horizontal_deg", "beam_width_vertical_deg", "range_m", "bin_size_m",
                     "pulse_length_s", "sound_speed_mps"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value <= 0:
                raise ConfigError(f"sensor {name} must be a finite number > 0 (got {value!r})")
        if not 0 <= self.beam_tilt_deg < 90:
            raise ConfigError(f"sensor beam_tilt_deg must lie in [0, 90) (got {self.beam_tilt_deg!r})")
        if self.beam_width_vertical_deg >= 180 or self.beam_width_horizontal_deg >= 90:
            raise ConfigError("sensor beam widths must be below 180 deg (vertical) and 90 deg (horizontal)")
        for name in ("source_level_db", "noise_spectral_level_db", "directivity_index_db", "absorption_db_per_m"):
            value = getattr(self, name)
            if value is not None and (isinstance(value, bool) or not math.isfinite(value)):
                raise ConfigError(f"sensor {name} must be a finite number (got {value!r})")
        if self.absorption_db_per_m is not None and self.absorption_db_per_m < 0:
            raise ConfigError(f"sensor absorption_db_per_m must be >= 0 (got {self.absorption_db_per_m!r})")

    # -- derived values -----------------------------------------------------------------------
    def noise_level_db(self) -> float:
        """Noise spectrum level used [dB re 1 uPa^2/Hz]."""
        if self.noise_spectral_level_db is not None:
            return float(self.noise_spectral_level_db)
        return thermal_noise_spectral_level_db(self.frequency_khz)

    def directivity_db(self) -> float:
        """Receive directivity index used [dB]."""
        if self.directivity_index_db is not None:
            return float(self.directivity_index_db)
        solid = self.beam_width_horizontal_deg * self.beam_width_vertical_deg
        return REFERENCE_DIRECTIVITY_DB + 10.0 * math.log10(REFERENCE_BEAM_DEG2 / solid)

    def absorption(self, water: Water) -> float:
        """One-way absorption used [dB/m]."""
        if self.absorption_db_per_m is not None:
            return float(self.absorption_db_per_m)
        return water.absorption_db_per_m(self.frequency_khz)

    @property
    def range_resolution_m(self) -> float:
        """c tau / 2 [m]."""
        return self.sound_speed_mps * self.pulse_length_s / 2.0

    # -- configs --------------------------------------------------------------------------------
    def sonar_config(self, base, water: Water = Water()):
        """``base`` (a ``SonarConfig``) with this sensor's beam, sonar-equation and absorption fields."""
        if self.range_m < base.max_slant_range_m:
            raise ConfigError(f"sensor range_m {self.range_m:g} is shorter than the OID view's far edge "
                              f"({base.max_slant_range_m:.2f} m slant): lower closest_range_m or pick a longer range")
        return base.replace(
            beam_width_horizontal_deg=float(self.beam_width_horizontal_deg),
            beam_width_vertical_deg=float(self.beam_width_vertical_deg), beam_tilt_deg=float(self.beam_tilt_deg),
            absorption_db_per_m=self.absorption(water), source_level_db=float(self.source_level_db),
            noise_spectral_level_db=self.noise_level_db(), directivity_index_db=self.directivity_db(),
            pulse_length_s=float(self.pulse_length_s), sound_speed_mps=float(self.sound_speed_mps))

    def swath_config(self, base, water: Water = Water()):
        """``base`` (a ``SwathConfig``) with this sensor's frequency, range, bins, beam and absorption."""
        return base.replace(range_m=float(self.range_m), bin_size_m=float(self.bin_size_m),
                            frequency_khz=float(self.frequency_khz),
                            beam_width_horizontal_deg=float(self.beam_width_horizontal_deg),
                            beam_width_vertical_deg=float(self.beam_width_vertical_deg),
                            beam_tilt_deg=float(self.beam_tilt_deg), absorption_db_per_m=self.absorption(water))

    def replace(self, **changes) -> "SensorSpec":
        return dataclasses.replace(self, **changes)

    def describe(self, water: Water = Water()) -> dict:
        """Every field, and the derived values used, for ``sonarsim sensors``."""
        out = dataclasses.asdict(self)
        out["assumed"] = list(self.assumed)
        out["used"] = {"noise_spectral_level_db": round(self.noise_level_db(), 2),
                       "directivity_index_db": round(self.directivity_db(), 2),
                       "absorption_db_per_m": round(self.absorption(water), 4),
                       "range_resolution_m": round(self.range_resolution_m, 4)}
        return out


_ASSUMED_SONAR_EQUATION = ("pulse_length_s", "source_level_db", "noise_spectral_level_db", "directivity_index_db",
                           "bin_size_m")

SENSOR_PRESETS: dict[str, SensorSpec] = {
    "oid-900": SensorSpec(
        "oid-900", 900.0, 0.3, 40.0, 15.0, 50.0, noise_spectral_level_db=44.0, directivity_index_db=30.0,
        source="none: this project's default OID sonar (SonarConfig's defaults), a generic 900 kHz class towfish; "
               "no single product's data sheet",
        assumed=("beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m",
                 *_ASSUMED_SONAR_EQUATION)),
    "klein-3900-445": SensorSpec(
        "klein-3900-445", 445.0, 0.21, 40.0, 10.0, 150.0, bin_size_m=0.1,
        source="Klein Marine Systems, Klein 3900 dual-frequency side scan sonar (445 and 900 kHz: "
               "https://pubs.usgs.gov/ds/739/Data_acquisition_SideScan_Cat.html); the beam widths and the "
               "range are assumptions, not confirmed by a source read",
        assumed=("beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m",
                 *_ASSUMED_SONAR_EQUATION)),
    "klein-3900-900": SensorSpec(
        "klein-3900-900", 900.0, 0.08, 40.0, 10.0, 50.0, bin_size_m=0.05,
        source="Klein Marine Systems, Klein 3900 dual-frequency side scan sonar (445 and 900 kHz: "
               "https://pubs.usgs.gov/ds/739/Data_acquisition_SideScan_Cat.html); the beam widths and the "
               "range are assumptions, not confirmed by a source read",
        assumed=("beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m",
                 *_ASSUMED_SONAR_EQUATION)),
    "humminbird-si-455": SensorSpec(
        "humminbird-si-455", 455.0, 1.0, 86.0, 45.0, 73.0, bin_size_m=0.1, pulse_length_s=100e-6, source_level_db=200.0,
        source="Humminbird (Johnson Outdoors) Side Imaging, 455 kHz channel (the frequency: a Helix unit's side "
               "scan at 455 kHz, https://github.com/CameronBodine/PINGMapper/discussions/108; Humminbird states cone "
               "angles at a dB down point such as -10 dB, the 958c/998c SI manual's glossary, "
               "https://manualsdump.com/en/manuals/humminbird-409000-1-409010-1-408710-1-958c-998c_si-858c-898c_si/"
               "237897/154); the 86 deg side beam is an assumption, not confirmed by a source read (if it is a "
               "-10 dB angle, the -3 dB width this field means is narrower)",
        assumed=("beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m",
                 *_ASSUMED_SONAR_EQUATION)),
    "humminbird-si-800": SensorSpec(
        "humminbird-si-800", 800.0, 0.6, 55.0, 35.0, 38.0, bin_size_m=0.05, pulse_length_s=100e-6, source_level_db=200.0,
        source="Humminbird (Johnson Outdoors) Side Imaging, 800 kHz channel (the frequency: users of the units, "
               "http://forums.sideimagingsoft.com/index.php?topic=2452.5;wap2, who also note that Humminbird quotes "
               "beam angles at -10 dB, not -3 dB); the 55 deg side beam is an assumption, not confirmed by a source read",
        assumed=("beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m",
                 *_ASSUMED_SONAR_EQUATION)),
}
"""Named sensors (``sonarsim sensors`` lists them). The Klein 3900 is the dual-frequency survey sonar
(one preset per channel), the Humminbird Side Imaging units the recreational 455 / 800 kHz ones. Each
``source`` cites the page that confirms what it names; every number no page confirmed is listed in
``assumed``."""
DEFAULT_SENSOR = "oid-900"


def sensor_preset(name: str) -> SensorSpec:
    """The preset of that name; ConfigError naming the choices otherwise."""
    if name not in SENSOR_PRESETS:
        raise ConfigError(f"unknown sensor preset {name!r}; choose one of {', '.join(SENSOR_PRESETS)}")
    return SENSOR_PRESETS[name]
