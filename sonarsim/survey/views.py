"""A target as the survey line saw it: the contact's crop cut from the line's own swath.

The single pass of a survey classifies the one image the lawnmower took of a contact: its swath
where the line passed the target, at whatever range that was, at the survey's height from bottom,
and at the swath's resolution (pings ``ping_spacing_m`` apart along-track, ``bin_size_m`` slant bins).
:func:`render_survey_views` renders, for each request, the pings of a short piece of survey line
that passes the target at its real across-track distance and heading (vehicle motion, seabed,
speckle and all, ``swath_render``), and cuts the crop the classifier needs: the same patch as an
OID view (``patch_size_m`` square on the ground, centred on the target; columns the slant ranges of
its near and far edges, rows along the heading), resampled (linear interpolation) to
``image_size`` x ``image_size``. A starboard contact's crop has its rows reversed, so every crop
looks to port like the OID views (the geometry of a starboard pass is that of a port pass flown
the other way).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sonarsim.core.errors import ConfigError
from sonarsim.world.scene import SceneSpec
from sonarsim.survey.spec import SurveyLine, SurveySpec, SurveyTarget, SwathConfig, line_navigation

_CENTRE_M = 100.0  # where the target sits in the crop's own little survey region
_TOP_MARGIN_M = 1.5  # above the seabed, the highest a target reaches (rays aimed past it may hit it)


@dataclass(frozen=True)
class SurveyViewRequest:
    """One contact: a scene passed by a survey line."""

    scene: SceneSpec
    """Target, seabed relief (its amplitude, wavelength, persistence; its seed is drawn from ``seed``)
    and materials, in the scene's frame (the target at its origin)."""
    heading_rad: float
    """Heading of the survey line in the scene's frame [rad]."""
    across_m: float
    """Ground distance of the target from the track, positive to port, negative to starboard [m]."""
    seed: int
    """Seed of the line's seabed, motion and speckle."""
    noise_level: float | None = None
    """Mean additive noise intensity of the crop (None: the config's)."""


@dataclass
class SurveyView:
    """A survey-geometry crop."""

    image: np.ndarray
    """float32 [image_size, image_size]: linear intensity; rows along the heading, columns slant range."""
    labels: np.ndarray
    """uint8 [image_size, image_size]: nearest swath pixel's label."""
    slant_range_m: float
    """Slant range to the target's centre at closest approach [m]."""
    grazing_deg: float
    """Grazing angle of the ray to the target's centre at closest approach [deg]."""
    rows_per_ping: float
    """Crop rows per ping: how much the crop is upsampled along-track."""


def crop_window(ground_m: float, altitude_m: float, patch_size_m: float) -> tuple[float, float]:
    """Slant ranges of the crop's near and far edges [m] (the OID views' slant window)."""
    g0, g1 = max(ground_m - patch_size_m / 2, 0.0), ground_m + patch_size_m / 2
    return math.hypot(g0, altitude_m), math.hypot(g1, altitude_m)


def _interp_rows(values: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Linear interpolation along axis 0 at fractional indices (clamped)."""
    position = np.clip(position, 0, len(values) - 1)
    lo = np.floor(position).astype(int)
    hi = np.minimum(lo + 1, len(values) - 1)
    w = (position - lo)[:, None]
    return values[lo] * (1 - w) + values[hi] * w


def cut_crop(side_image: np.ndarray, side_labels: np.ndarray, along_m: np.ndarray, target_along_m: float,
             slant_window_m: tuple[float, float], bin_size_m: float, *, patch_size_m: float, image_size: int):
    """Resample one side's waterfall to the crop: rows at along-track positions centred on the target
    (``patch_size_m`` wide), columns uniform in slant range over ``slant_window_m``.

    Returns:
        (image float32 [n, n], labels uint8 [n, n]).
    """
    n = image_size
    rows_m = target_along_m - patch_size_m / 2 + (np.arange(n) + 0.5) * patch_size_m / n
    spacing = float(along_m[1] - along_m[0]) if len(along_m) > 1 else 1.0
    ping_pos = (rows_m - along_m[0]) / spacing
    u0, u1 = slant_window_m
    bin_pos = (u0 + (np.arange(n) + 0.5) * (u1 - u0) / n) / bin_size_m - 0.5
    # Only the bins the columns read ([first, last], clamped as _interp_rows clamps) are interpolated
    # along-track: the same values, without resampling the whole swath width. Shifting the positions
    # by the integer ``first`` is exact, so the weights are those of the whole width's.
    bins = side_image.shape[1]
    clamped = np.clip(bin_pos, 0, bins - 1)
    first = int(np.floor(clamped.min()))
    last = min(int(np.floor(clamped.max())) + 1, bins - 1)
    rows = _interp_rows(side_image[:, first:last + 1].astype(np.float64), ping_pos)  # [n, last - first + 1]
    image = _interp_rows(rows.T, bin_pos - first).T
    ping_idx = np.clip(np.rint(ping_pos).astype(int), 0, len(along_m) - 1)
    bin_idx = np.clip(np.rint(bin_pos).astype(int), 0, side_labels.shape[1] - 1)
    return image.astype(np.float32), side_labels[np.ix_(ping_idx, bin_idx)]


def render_survey_view(request: SurveyViewRequest, config: SwathConfig, *, patch_size_m: float = 3.0,
                       image_size: int = 120, device=None) -> SurveyView:
    """Render the contact's piece of survey line and cut its crop (see the module docstring)."""
    from sonarsim.survey.render import SwathRenderer

    ground_m = abs(float(request.across_m))
    if not (math.isfinite(ground_m) and ground_m + patch_size_m / 2 < config.range_m):
        raise ConfigError(f"a target {ground_m:g} m across-track is outside the {config.range_m:g} m swath")
    if request.noise_level is not None:
        config = config.replace(noise_level=float(request.noise_level))
    heading = float(request.heading_rad)
    track = np.array([math.cos(heading), math.sin(heading)])
    port = np.array([-track[1], track[0]])
    target_xy = np.array([_CENTRE_M, _CENTRE_M])
    closest = target_xy - float(request.across_m) * port
    half = patch_size_m / 2 + 4 * config.ping_spacing_m
    line = SurveyLine(tuple(closest - half * track), tuple(closest + half * track))
    config = config.replace(block_pings=line.ping_count(config))  # one block, buffers of its size
    scene = request.scene
    spec = SurveySpec(lines=(line,), targets=(SurveyTarget(scene.target, *target_xy, mu=scene.mu_target),),
                      region_m=(0.0, 0.0, 2 * _CENTRE_M, 2 * _CENTRE_M), terrain=scene.terrain,
                      mu_seabed=scene.mu_seabed, seed=int(request.seed))
    h = config.altitude_m
    lift = h / max(h - _TOP_MARGIN_M, 1e-3)  # a ray aimed this much further can still meet a target's top
    aim = (math.hypot(max(ground_m - patch_size_m / 2 - 1.0, 0.0), h + config.motion.heave_m) - 0.5,
           math.hypot((ground_m + patch_size_m / 2) * lift + 1.0, h) + 0.5)
    side = 0 if request.across_m >= 0 else 1
    band = (max(ground_m - patch_size_m / 2 - 1.0, 0.0), (ground_m + patch_size_m / 2) * lift + 1.0)
    renderer = SwathRenderer(config, spec, device=device, aim_window_m=aim, side=side, ground_band_m=band)
    blocks = list(renderer.render_line(0))
    image = np.concatenate([b.image for b in blocks])
    labels = np.concatenate([b.labels for b in blocks])
    nav = line_navigation(spec, config, 0)
    closest_ping = int(np.argmin(np.abs(nav.along_m - half)))
    altitude = float(nav.altitude_m[closest_ping])
    window = crop_window(ground_m, altitude, patch_size_m)
    crop, crop_labels = cut_crop(image[:, side], labels[:, side], nav.along_m, half, window, config.bin_size_m,
                                 patch_size_m=patch_size_m, image_size=image_size)
    if side == 1:
        crop, crop_labels = crop[::-1].copy(), crop_labels[::-1].copy()
    return SurveyView(crop, crop_labels, math.hypot(ground_m, altitude), math.degrees(math.atan2(altitude, ground_m)),
                      image_size / (patch_size_m / config.ping_spacing_m))


def render_survey_views(requests, config: SwathConfig, *, patch_size_m: float = 3.0, image_size: int = 120,
                        device=None) -> list[SurveyView]:
    """:func:`render_survey_view` of each request, in order."""
    return [render_survey_view(r, config, patch_size_m=patch_size_m, image_size=image_size, device=device)
            for r in requests]
