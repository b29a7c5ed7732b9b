"""Vehicle motion during an OID pass: the bounds (``PassMotion``), one draw per pass, and the
per-view geometry the renderer casts from.

A real pass is never the planned one. The vehicle holds its height from bottom to a few tens of
centimetres, the cross-track distance to the contact to about a metre, and rolls, pitches and
crabs (heading differs from track in a current) by a few degrees; swell adds a slow heave and
roll. Each pass draws, uniformly within the bounds:

- a constant altitude error, closest-range error, roll, pitch and crab angle;
- a sinusoidal heave and roll series over the pass's pings (amplitude uniform in [0, bound],
  along-track period uniform in ``wave_period_range_m``, random phases).

Altitude and range errors change the grazing angle and the shadow; roll moves the target through
the vertical beam pattern; crab turns the look direction (the aspect) and shifts the contact
along-track, pitch shifts it a little: the crop stays centred on the contact, as a survey's crop
is. Heave moves the seabed from ping to ping in range, as on real records.

Draws come from a stream of their own, ``default_rng([view_seed, MOTION_STREAM])`` where
``view_seed`` is the view's speckle seed, so a store's scenes, headings and speckle are those of
the same store without motion. This module imports neither Warp nor torch.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sonarsim.core.errors import ConfigError

MOTION_STREAM = 0x6D6F74  # "mot": tags the motion stream of a view's seed
MOTION_FIELDS = ("altitude_error_m", "range_error_m", "roll_rad", "pitch_rad", "crab_rad",
                 "heave_amplitude_m", "roll_amplitude_rad", "wave_number_per_m", "heave_phase_rad", "roll_phase_rad")
"""Columns of one pass's motion (``draw_pass_motion``)."""


@dataclass(frozen=True)
class PassMotion:
    """Bounds of the motion of one pass; every draw is uniform in [-bound, +bound] unless said.
    The default (all zero) is no motion: the planned pass."""

    altitude_error_m: float = 0.0
    """Constant error of the height from bottom [m]."""
    range_error_m: float = 0.0
    """Constant error of the closest-approach ground range [m]."""
    roll_deg: float = 0.0
    """Constant roll [deg] (positive lifts the port side, raising the port beam)."""
    pitch_deg: float = 0.0
    """Constant pitch [deg]."""
    crab_deg: float = 0.0
    """Constant crab angle (heading minus track) [deg]."""
    heave_amplitude_m: float = 0.0
    """Largest amplitude of the sinusoidal heave over the pass [m] (drawn in [0, bound])."""
    roll_amplitude_deg: float = 0.0
    """Largest amplitude of the sinusoidal roll over the pass [deg] (drawn in [0, bound])."""
    wave_period_range_m: tuple[float, float] = (8.0, 20.0)
    """Along-track period of the heave and roll series [m] (a 4 to 10 s swell at 2 m/s)."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if f.name == "wave_period_range_m":
                continue
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) or value < 0:
                raise ConfigError(f"motion.{f.name} must be a finite number >= 0 (got {value!r})")
        try:
            lo, hi = (float(v) for v in self.wave_period_range_m)
        except (TypeError, ValueError):
            raise ConfigError(f"motion.wave_period_range_m takes MIN MAX (got {self.wave_period_range_m!r})") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
            raise ConfigError(f"motion.wave_period_range_m takes 0 < MIN <= MAX (got {lo:g} {hi:g})")
        object.__setattr__(self, "wave_period_range_m", (lo, hi))
        if self.roll_deg + self.roll_amplitude_deg > 20 or self.pitch_deg > 20 or self.crab_deg > 20:
            raise ConfigError("motion angles must stay within 20 deg (roll + roll amplitude, pitch, crab)")

    @property
    def enabled(self) -> bool:
        """Whether any bound is non-zero."""
        return any(getattr(self, f.name) != 0 for f in dataclasses.fields(self) if f.name != "wave_period_range_m")

    @classmethod
    def documented(cls) -> "PassMotion":
        """The physical preset's bounds: +-0.5 m altitude, +-1 m range, +-3 deg roll, +-2 deg
        pitch, +-3 deg crab, heave up to 5 cm and roll up to 1 deg over the pass."""
        return cls(altitude_error_m=0.5, range_error_m=1.0, roll_deg=3.0, pitch_deg=2.0, crab_deg=3.0,
                   heave_amplitude_m=0.05, roll_amplitude_deg=1.0)


def draw_pass_motion(view_seed: int, bounds: PassMotion) -> np.ndarray:
    """The motion of one pass, float64 [len(MOTION_FIELDS)], from ``default_rng([view_seed, MOTION_STREAM])``."""
    rng = np.random.default_rng([int(view_seed), MOTION_STREAM])
    u = rng.uniform(-1.0, 1.0, size=5)
    amplitude = rng.uniform(0.0, 1.0, size=2)
    period_m = rng.uniform(*bounds.wave_period_range_m)
    phase = rng.uniform(0.0, 2 * math.pi, size=2)
    return np.array([
        u[0] * bounds.altitude_error_m,
        u[1] * bounds.range_error_m,
        math.radians(u[2] * bounds.roll_deg),
        math.radians(u[3] * bounds.pitch_deg),
        math.radians(u[4] * bounds.crab_deg),
        amplitude[0] * bounds.heave_amplitude_m,
        math.radians(amplitude[1] * bounds.roll_amplitude_deg),
        2 * math.pi / period_m,
        phase[0],
        phase[1],
    ])


def pass_motion(view_seeds, bounds: PassMotion) -> np.ndarray:
    """Motion of many passes, float64 [view, len(MOTION_FIELDS)]; all zero when the bounds are."""
    seeds = np.asarray(view_seeds, dtype=np.int64).ravel()
    if not bounds.enabled:
        return np.zeros((len(seeds), len(MOTION_FIELDS)))
    return np.stack([draw_pass_motion(int(s), bounds) for s in seeds]) if len(seeds) else np.zeros((0, len(MOTION_FIELDS)))
