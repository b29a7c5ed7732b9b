"""Up-front size check of a survey job: refuse, in well under a second and with the estimate, one
that this machine cannot hold or finish within a week (as ``sonarsim.core.limits`` does for datasets).

Measured on the project's 2-core CPU (``planning survey``, paper preset): about 28 kB of memory
per target of a survey and 6 to 10 ms per target and survey; the estimates take a third of that
time, so that a refusal is never wrong.
"""

from __future__ import annotations

from sonarsim.core.limits import (
    CPU_VIEWS_PER_S, GPU_VIEWS_PER_S, MAX_DAYS, REFERENCE_RAYS_PER_PIXEL, JobEstimate, available_memory_bytes,
)

from planning.config import SurveyConfig
from sonarsim.core.errors import ConfigError

__all__ = ["check_live_rendering", "check_survey_size", "survey_estimate"]

BYTES_PER_TARGET = 20e3
"""Memory per target of one survey (its layout, contacts, legs and the recorded example paths) [B]."""
SECONDS_PER_TARGET_SURVEY = 2e-3
"""Optimistic time per target and survey [s]."""
BYTES_PER_VIEW = 2e3
"""Memory per OID leg (view) of a target of one survey [B] (about 6 kB measured at K = 600 and 6,000)."""
SECONDS_PER_VIEW_SURVEY = 6e-5
"""Optimistic time per OID leg of a target and survey [s] (0.2 to 0.4 ms measured at K = 600 and 6,000)."""


def survey_estimate(config: SurveyConfig, *, seeds: int, surveys: int) -> JobEstimate:
    """What ``seeds x surveys`` surveys of ``config.target_count`` targets need at least."""
    target_surveys = float(config.target_count) * seeds * surveys
    views = float(config.target_count) * config.view_count
    return JobEstimate(memory_bytes=float(config.target_count) * BYTES_PER_TARGET + views * BYTES_PER_VIEW, disk_bytes=0.0,
                       duration_s=target_surveys * (SECONDS_PER_TARGET_SURVEY + config.view_count * SECONDS_PER_VIEW_SURVEY))


def check_survey_size(config: SurveyConfig, *, seeds: int, surveys: int) -> JobEstimate:
    """Refuse a survey job over this machine's memory or over :data:`sonarsim.core.limits.MAX_DAYS`.

    Raises:
        ConfigError: one line with the sizes, the estimate and the fix.
    """
    estimate = survey_estimate(config, seeds=seeds, surveys=surveys)
    sizes = f"--target-count {config.target_count} x --view-count {config.view_count} with --seeds {seeds} --surveys {surveys}"
    memory = available_memory_bytes()
    if estimate.memory_bytes > memory:
        raise ConfigError(f"{sizes} needs at least {estimate.describe()}, more than this machine's "
                          f"{memory / 1e9:.3g} GB of memory: use fewer targets or views per target")
    if estimate.duration_s > MAX_DAYS * 86400:
        raise ConfigError(f"{sizes} needs at least {estimate.describe()}, over the {MAX_DAYS:g}-day limit: "
                          "use fewer targets, views or surveys")
    return estimate


def check_live_rendering(*, views: int, image_size: int, rays_per_pixel: int, device: str, workers: int) -> float:
    """Refuse a live evaluation whose rendering alone would take over :data:`sonarsim.core.limits.MAX_DAYS`
    at the measured rate (``views`` rendered at most once each: seeds x surveys x N x K).

    Returns:
        The optimistic rendering time [s].

    Raises:
        ConfigError: one line with the estimate and the fix.
    """
    if rays_per_pixel < 1 or image_size < 1:
        return 0.0  # not a size: the renderer's own check names the flag
    rate = (GPU_VIEWS_PER_S if device.startswith("cuda") else CPU_VIEWS_PER_S) * max(workers, 1)
    rate *= REFERENCE_RAYS_PER_PIXEL / rays_per_pixel * (120 / image_size) ** 2
    duration_s = views / rate
    if duration_s > MAX_DAYS * 86400:
        estimate = JobEstimate(memory_bytes=0.0, disk_bytes=0.0, duration_s=duration_s)
        raise ConfigError(f"the live survey renders up to {views:,} views of live_image_size {image_size} px at "
                          f"{rays_per_pixel} rays per pixel (live_rays_per_bin x live_along_track_rays): "
                          f"{estimate.describe().split(', ')[-1]} on {max(workers, 1)} {device} worker(s), over the "
                          f"{MAX_DAYS:g}-day limit: fewer seeds, surveys or rays, or more workers",
                          fields=("live_image_size", "live_rays_per_bin", "live_along_track_rays"))
    return duration_s
