"""Absorption of sound in sea water from frequency, temperature, salinity and depth.

Two published formulas (both sums of a boric acid relaxation, a magnesium sulphate relaxation and
the viscous absorption of pure water):

- Francois, R. E. and Garrison, G. R. (1982), "Sound absorption based on ocean measurements.
  Part II: Boric acid contribution and equation for total absorption", J. Acoust. Soc. Am. 72(6),
  1879-1890: valid from 200 Hz to 1 MHz, -2 to 22 C, salinity 30 to 35, any depth. The default.
- Ainslie, M. A. and McColm, J. G. (1998), "A simplified formula for viscous and chemical
  absorption in sea water", J. Acoust. Soc. Am. 103(3), 1671-1672: a fit of the same data with
  fewer terms, agreeing with Francois and Garrison to within about 10 % where both apply.

Units: frequency [kHz], temperature [deg C], salinity [PSU], depth [m], pH; the result is the
one-way absorption coefficient [dB/m] (the formulas give dB/km).
"""

from __future__ import annotations

import math

from sonarsim.core.errors import ConfigError

ABSORPTION_FORMULAS = ("francois-garrison", "ainslie-mccolm")
"""Names of the formulas (``absorption_db_per_m``'s ``formula``)."""


def _check(frequency_khz: float, temperature_c: float, salinity_psu: float, depth_m: float, ph: float) -> None:
    checks = (("frequency_khz", frequency_khz, 0.0, 10000.0), ("temperature_c", temperature_c, -2.0, 40.0),
              ("salinity_psu", salinity_psu, 0.0, 45.0), ("depth_m", depth_m, 0.0, 11000.0), ("ph", ph, 6.0, 9.0))
    for name, value, lo, hi in checks:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ConfigError(f"{name} must be a finite number (got {value!r})")
        if not lo <= value <= hi or (name == "frequency_khz" and value <= 0):
            raise ConfigError(f"{name} must lie in {'(' if name == 'frequency_khz' else '['}{lo:g}, {hi:g}] (got {value:g})")


def francois_garrison_db_per_km(frequency_khz: float, temperature_c: float, salinity_psu: float, depth_m: float,
                                ph: float = 8.0) -> float:
    """Francois and Garrison (1982), equation for total absorption [dB/km]."""
    f, t, s, d = float(frequency_khz), float(temperature_c), float(salinity_psu), float(depth_m)
    c = 1412.0 + 3.21 * t + 1.19 * s + 0.0167 * d
    theta = 273.0 + t
    # Boric acid
    a1 = 8.86 / c * 10.0 ** (0.78 * ph - 5.0)
    f1 = 2.8 * math.sqrt(s / 35.0) * 10.0 ** (4.0 - 1245.0 / theta)
    boric = a1 * f1 * f * f / (f * f + f1 * f1)
    # Magnesium sulphate
    a2 = 21.44 * s / c * (1.0 + 0.025 * t)
    p2 = 1.0 - 1.37e-4 * d + 6.2e-9 * d * d
    f2 = 8.17 * 10.0 ** (8.0 - 1990.0 / theta) / (1.0 + 0.0018 * (s - 35.0))
    magnesium = a2 * p2 * f2 * f * f / (f * f + f2 * f2)
    # Pure water
    if t <= 20.0:
        a3 = 4.937e-4 - 2.59e-5 * t + 9.11e-7 * t * t - 1.50e-8 * t**3
    else:
        a3 = 3.964e-4 - 1.146e-5 * t + 1.45e-7 * t * t - 6.5e-10 * t**3
    p3 = 1.0 - 3.83e-5 * d + 4.9e-10 * d * d
    return boric + magnesium + a3 * p3 * f * f


def ainslie_mccolm_db_per_km(frequency_khz: float, temperature_c: float, salinity_psu: float, depth_m: float,
                             ph: float = 8.0) -> float:
    """Ainslie and McColm (1998), their simplified formula [dB/km]."""
    f, t, s, z_km = float(frequency_khz), float(temperature_c), float(salinity_psu), float(depth_m) / 1000.0
    f1 = 0.78 * math.sqrt(s / 35.0) * math.exp(t / 26.0)
    f2 = 42.0 * math.exp(t / 17.0)
    boric = 0.106 * f1 * f * f / (f * f + f1 * f1) * math.exp((ph - 8.0) / 0.56)
    magnesium = 0.52 * (1.0 + t / 43.0) * (s / 35.0) * f2 * f * f / (f * f + f2 * f2) * math.exp(-z_km / 6.0)
    water = 0.00049 * f * f * math.exp(-(t / 27.0 + z_km / 17.0))
    return boric + magnesium + water


def absorption_db_per_m(frequency_khz: float, *, temperature_c: float = 10.0, salinity_psu: float = 35.0,
                        depth_m: float = 20.0, ph: float = 8.0, formula: str = "francois-garrison") -> float:
    """One-way absorption coefficient of sea water [dB/m].

    Args:
        frequency_khz: acoustic frequency [kHz].
        temperature_c: water temperature [deg C].
        salinity_psu: salinity [PSU].
        depth_m: depth of the sonar [m].
        ph: acidity (boric acid term only; negligible above some tens of kHz).
        formula: one of ``ABSORPTION_FORMULAS``.
    """
    _check(frequency_khz, temperature_c, salinity_psu, depth_m, ph)
    if formula == "francois-garrison":
        return francois_garrison_db_per_km(frequency_khz, temperature_c, salinity_psu, depth_m, ph) / 1000.0
    if formula == "ainslie-mccolm":
        return ainslie_mccolm_db_per_km(frequency_khz, temperature_c, salinity_psu, depth_m, ph) / 1000.0
    raise ConfigError(f"absorption formula must be one of {', '.join(ABSORPTION_FORMULAS)} (got {formula!r})")


def thermal_noise_spectral_level_db(frequency_khz: float) -> float:
    """Thermal (molecular agitation) noise spectrum level -15 + 20 log10(f / kHz) [dB re 1 uPa^2/Hz]
    (Mellen 1952), the floor of the ambient noise above about 100 kHz."""
    return -15.0 + 20.0 * math.log10(frequency_khz)
