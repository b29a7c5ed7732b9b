"""Host side of the physical model's passes: each view's geometry under vehicle motion, the fan
rays it needs, and its noise floor per range bin. NumPy only; ``render.py`` launches with them.

The image window stays centred on the contact, as a survey's crop is: its near edge is the near
edge of the ground patch seen from the pass's actual height and range, and its pings are shifted
along track by where crab and pitch move the beam's centre on the seabed.
"""

from __future__ import annotations

import math

import numpy as np

from sonarsim.physics.config import SonarConfig
from sonarsim.physics.motion import MOTION_FIELDS, pass_motion
from sonarsim.physics.sonar_equation import noise_floor

VIEW_COLUMNS = 7  # _kernels_physical.VIEW_COLUMNS (a test checks they agree)
FAN_MARGIN_RAYS = 2
"""Extra fan rays on each side of the computed extent (pitch lengthens a ray's way to the seabed)."""


def view_geometry(config: SonarConfig, seeds) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each view's pass geometry for ``_kernels_physical`` and the motion it was drawn from.

    Args:
        config: the sonar (``config.motion`` bounds the motion).
        seeds: int [view]: each view's speckle seed, whose motion stream (``motion.py``) is drawn.

    Returns:
        geometry: float32 [view, VIEW_COLUMNS] (columns ``_kernels_physical.VIEW_*``);
        ping_motion: float32 [view, ping, 2]: heave [m] and roll [rad] of every ping;
        motion: float64 [view, len(MOTION_FIELDS)].
    """
    motion = pass_motion(seeds, config.motion)
    col = {name: motion[:, i] for i, name in enumerate(MOTION_FIELDS)}
    h = config.altitude_m + col["altitude_error_m"]
    r = config.closest_range_m + col["range_error_m"]
    half = config.patch_size_m / 2
    bin_near = r - half if config.range_mode == "ground" else np.hypot(r - half, h)
    # Where the centre ray (aimed at ground range r) meets the seabed along track: shift the pings back.
    sin_dep = h / np.hypot(r, h)
    cos_dep = np.sqrt(1 - sin_dep**2)
    crab, pitch = col["crab_rad"], col["pitch_rad"]
    d_track = np.sin(crab) * cos_dep * np.cos(pitch) - sin_dep * np.sin(pitch)
    d_up = -sin_dep * np.cos(pitch) - np.sin(crab) * cos_dep * np.sin(pitch)
    along_offset = h / -d_up * d_track
    first_ping = -half + config.pixel_size_m / 2 - along_offset
    geometry = np.stack([h, r, bin_near, first_ping, crab, np.cos(pitch), np.sin(pitch)], axis=1)
    assert geometry.shape[1] == VIEW_COLUMNS
    s = first_ping[:, None] + np.arange(config.image_size)[None, :] * config.pixel_size_m
    wave = col["wave_number_per_m"][:, None] * s
    heave = col["heave_amplitude_m"][:, None] * np.sin(wave + col["heave_phase_rad"][:, None])
    roll = col["roll_rad"][:, None] + col["roll_amplitude_rad"][:, None] * np.sin(wave + col["roll_phase_rad"][:, None])
    ping_motion = np.stack([heave, roll], axis=-1)
    return geometry.astype(np.float32), ping_motion.astype(np.float32), motion


def heave_bound_m(config: SonarConfig) -> float:
    """Largest heave of any ping [m]."""
    return config.motion.heave_amplitude_m


def window_far_slant_m(config: SonarConfig, geometry: np.ndarray) -> np.ndarray:
    """Slant range of each view's far window edge [m], float64 [view] (highest heave included)."""
    g = geometry.astype(np.float64)
    far = g[:, 2] + config.image_size * config.bin_size_m
    if config.range_mode == "ground":
        far = np.hypot(far, g[:, 0] + heave_bound_m(config))
    return far


def fan_extent(config: SonarConfig, geometry: np.ndarray, terrain_low_m, terrain_high_m, target_top_m, target_radius_m):
    """Fan rays needed per view (before the window, and all), as ``SideScanRenderer.fan_extent``
    but for each view's own height and window, over the heave's lowest and highest height.

    Returns:
        (fan_first, fan_count): int32 [view] each.
    """
    g = geometry.astype(np.float64)
    u0 = g[:, 2]
    u1 = u0 + config.image_size * config.bin_size_m
    far_slant = window_far_slant_m(config, geometry)
    low = np.minimum(np.asarray(terrain_low_m, np.float64), 0.0)
    high = np.maximum(np.asarray(terrain_high_m, np.float64), 0.0)
    top = np.maximum(np.asarray(target_top_m, np.float64), high)
    before = np.zeros(len(g))
    after = np.zeros(len(g))
    step = config.bin_size_m / config.rays_per_bin
    heave = heave_bound_m(config)
    for h in (g[:, 0] - heave, g[:, 0] + heave):
        near_slant = np.hypot(u0, h) if config.range_mode == "ground" else u0
        far_ground = np.sqrt(np.maximum(far_slant**2 - h * h, 0.0))
        target_ground = np.minimum(g[:, 1] + np.asarray(target_radius_m, np.float64), far_ground)
        target_slant = np.minimum(np.hypot(target_ground, h - top), far_slant)

        def to_bin(aim_slant, h=h):
            return np.sqrt(np.maximum(aim_slant**2 - h * h, 0.0)) if config.range_mode == "ground" else aim_slant

        aim_near = to_bin(h * near_slant / (h - low))
        aim_far = np.maximum(to_bin(h * target_slant / (h - top)), to_bin(h * far_slant / (h - high)))
        before = np.maximum(before, np.ceil((u0 - aim_near) / step) + 1 + FAN_MARGIN_RAYS)
        after = np.maximum(after, np.ceil((aim_far - u1) / step) + 1 + FAN_MARGIN_RAYS)
    window = config.image_size * config.rays_per_bin
    return before.astype(np.int32), (before + window + after).astype(np.int32)


def noise_floor_per_bin(config: SonarConfig, geometry: np.ndarray) -> np.ndarray:
    """Mean noise intensity of each view's range bins from the sonar equation, float32 [view, bins]."""
    g = geometry.astype(np.float64)
    centres = g[:, 2:3] + (np.arange(config.image_size) + 0.5) * config.bin_size_m
    h = g[:, 0:1]
    slant = np.hypot(centres, h) if config.range_mode == "ground" else centres
    return noise_floor(config, slant, h)


def describe_motion(motion_row) -> dict:
    """One pass's motion as a plain dict in the units of ``MOTION_FIELDS`` (angles in degrees)."""
    out = {}
    for name, value in zip(MOTION_FIELDS, motion_row):
        if name.endswith("_rad") and "phase" not in name:
            out[name.replace("_rad", "_deg")] = math.degrees(float(value))
        else:
            out[name] = float(value)
    return out


def pulse_spill(config: SonarConfig) -> float:
    """Share of a bin's returns the pulse spreads into each neighbouring range bin.

    A return at a uniformly random range within a bin of width D, spread over L = c tau / 2 (a
    rectangular pulse), reaches past the bin's edge by max(0, u + L/2 - D): on average a share
    L / (8 D) on each side (for L <= 2 D; capped at 1/4). 0 without ``pulse_blur`` and in the
    'ideal' physics.
    """
    if not config.pulse_blur or config.physics == "ideal":
        return 0.0
    length_m = config.sound_speed_mps * config.pulse_length_s / 2
    width_m = config.bin_size_m
    if config.range_mode == "ground":  # a ground bin is wider in slant range by 1 / cos(grazing)
        width_m *= math.cos(math.atan2(config.altitude_m, config.closest_range_m))
    return min(length_m / (8 * width_m), 0.25)


def speckle_cell(config: SonarConfig) -> tuple[int, int]:
    """(pings, range bins) of the resolution cell over which speckle is correlated: the horizontal
    beam's footprint R phi_h over the ping spacing, the range resolution c tau / 2 over the bin
    (each at least 1; (1, 1) without ``correlated_speckle``: every pixel its own)."""
    if not config.correlated_speckle:
        return 1, 1
    slant_m = math.hypot(config.closest_range_m, config.altitude_m)
    pings = slant_m * math.radians(config.beam_width_horizontal_deg) / config.pixel_size_m
    bins = config.sound_speed_mps * config.pulse_length_s / 2 / config.bin_size_m
    return max(1, round(pings)), max(1, round(bins))
