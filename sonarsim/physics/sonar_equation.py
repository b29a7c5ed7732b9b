"""The noise floor of the physical model from the active sonar equation.

An echo from seabed or target of backscatter cross-section sigma per unit area arrives with

    EL = SL - 2 TL(r) + 10 log10(sigma) + 10 log10(A(r))        [dB re 1 uPa^2]

where TL(r) = 20 log10(r) + alpha r is the one-way transmission loss (spherical spreading and
absorption), and A(r) = r phi_h (c tau / 2) / cos(beta) is the seabed area of one range cell (the
horizontal beam's footprint r phi_h times the range resolution over the grazing angle beta).
The noise the receiver integrates over the pulse's bandwidth 1/tau, after its directivity, is

    N = NL + 10 log10(1 / tau) - DI                               [dB re 1 uPa^2].

The renderer's images are calibrated: time-varied gain removes 2 TL and the cell area, so a pixel
reads sigma (times the two-way beam pattern) in image units. Noise, which the gain amplifies
alike, then reads as the noise-equivalent backscatter

    NESZ(r) = N - SL + 2 TL(r) - 10 log10(A(r))                  [dB re 1 m^2/m^2]

which grows with range (about 40 log10 r plus absorption). A pixel's signal-to-noise ratio is
sigma B^2 / NESZ: it follows range, grazing angle (through Lambert's law) and the beam. The
defaults (``SonarConfig``) are those of a small 900 kHz side scan: SL 205 dB, thermal noise
spectrum level 44 dB re 1 uPa^2/Hz at 900 kHz (Mellen's thermal noise, -15 + 20 log10 f[kHz]),
DI 30 dB, a 50 us pulse, absorption 0.3 dB/m.
"""

from __future__ import annotations

import math

import numpy as np

from sonarsim.physics.materials import IMAGE_REFERENCE_DB


def transmission_loss_db(range_m, absorption_db_per_m: float):
    """One-way transmission loss 20 log10(r) + alpha r [dB] (numpy or float)."""
    return 20.0 * np.log10(range_m) + absorption_db_per_m * np.asarray(range_m)


def noise_equivalent_sigma_db(config, slant_range_m, altitude_m):
    """Noise-equivalent backscatter per unit area at slant ranges [dB re 1 m^2/m^2].

    Args:
        config: a ``SonarConfig`` (source and noise levels, DI, pulse length, beam, absorption).
        slant_range_m: float array, slant ranges [m].
        altitude_m: height of the sonar above the seabed [m] (sets the grazing angle).
    """
    r = np.maximum(np.asarray(slant_range_m, dtype=np.float64), altitude_m * 1.0001)
    noise_db = config.noise_spectral_level_db + 10.0 * math.log10(1.0 / config.pulse_length_s) - config.directivity_index_db
    cos_grazing = np.sqrt(np.maximum(1.0 - (altitude_m / r) ** 2, 1e-6))
    cell_m2 = r * math.radians(config.beam_width_horizontal_deg) * (config.sound_speed_mps * config.pulse_length_s / 2) / cos_grazing
    return noise_db - config.source_level_db + 2.0 * transmission_loss_db(r, config.absorption_db_per_m) - 10.0 * np.log10(cell_m2)


def noise_floor(config, slant_range_m, altitude_m) -> np.ndarray:
    """Mean noise intensity in image units (``materials.IMAGE_REFERENCE_DB``) at slant ranges, float32."""
    nesz_db = noise_equivalent_sigma_db(config, slant_range_m, altitude_m)
    return (10.0 ** ((nesz_db - IMAGE_REFERENCE_DB) / 10.0)).astype(np.float32)
