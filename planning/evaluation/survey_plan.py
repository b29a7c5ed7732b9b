"""The lawnmower as a side scan survey plan: line specs for ``sonarsim swath``.

``sonarsim`` imports nothing of ``planning``, so the survey's lines reach the renderer as plain
data: :func:`lawnmower_plan_json` turns a :class:`~planning.lawnmower.LawnmowerPlan` into the plan
file format of ``sonarsim.survey.spec.spec_from_dict`` (region, lines in flight order, targets or a target
count, seed). Render the paper's whole survey with::

    python -m planning swath-plan --out plan.json                 # 12 lines of 1.2 km, 16 targets
    python -m sonarsim swath --plan plan.json --out survey.zarr --mosaic survey.png

or from Python, :func:`render_lawnmower`. Imports neither Warp nor torch (``render_lawnmower``
imports sonarsim's renderer when called).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from planning.config import SurveyConfig
from planning.lawnmower import LawnmowerPlan, plan_lawnmower
from sonarsim.core.atomic import atomic_write_json
from sonarsim.core.limits import check_swath_job


def lawnmower_lines(plan: LawnmowerPlan) -> list[dict[str, list[float]]]:
    """The survey lines in flight order, ``{"start_xy_m": [x, y], "end_xy_m": [x, y]}`` each [m]."""
    lines = []
    for leg in plan.legs:
        x_end, y_end, _ = leg.end
        # rounded to the nanometre: cos(-pi / 2) is not exactly 0
        lines.append({"start_xy_m": [round(float(leg.start[0]), 9), round(float(leg.start[1]), 9)],
                      "end_xy_m": [round(float(x_end), 9), round(float(y_end), 9)]})
    return lines


def lawnmower_plan_json(config: SurveyConfig, *, seed: int = 0, target_count: int | None = None,
                        targets: list[dict] | None = None) -> dict[str, Any]:
    """A survey plan (``sonarsim.survey.spec.spec_from_dict``'s format) of a survey configuration's lawnmower.

    Args:
        config: region, line spacing and placement (``plan_lawnmower``); the swath's range, height
            from bottom and speed are the renderer's settings (``sonarsim swath --range-m ...``;
            :func:`swath_config_for` gives them from ``config``).
        seed: the survey seed (seabed, targets, motion, speckle).
        target_count: random targets drawn from the seed (default: ``config.target_count``).
        targets: explicit targets (``sonarsim.survey.spec.target_to_dict`` entries) instead.
    """
    plan = plan_lawnmower(config)
    out: dict[str, Any] = {
        "region_m": [0.0, 0.0, float(config.region_width_m), float(config.region_height_m)],
        "lines": lawnmower_lines(plan),
        "seed": int(seed),
        "line_gap_s": float(plan.turn_length_m / max(len(plan.turns), 1) / config.speed_mps),
        "survey": {"range_m": config.sensor_range_m, "altitude_m": config.survey_altitude_m, "speed_mps": config.speed_mps},
    }
    if targets is not None:
        out["targets"] = list(targets)
    else:
        out["target_count"] = int(config.target_count if target_count is None else target_count)
    return out


def write_lawnmower_plan(path: str | os.PathLike, config: SurveyConfig, **kwargs) -> Path:
    """Writes :func:`lawnmower_plan_json` to ``path`` (atomically)."""
    return atomic_write_json(path, lawnmower_plan_json(config, **kwargs))


def swath_config_for(config: SurveyConfig, **changes):
    """The ``sonarsim.survey.spec.SwathConfig`` of a survey configuration: its sensor range, survey height
    from bottom and speed, the renderer's defaults for the rest."""
    from sonarsim.survey.spec import SwathConfig

    return SwathConfig(range_m=config.sensor_range_m, altitude_m=config.survey_altitude_m,
                       speed_mps=config.speed_mps, **changes)


def render_lawnmower(config: SurveyConfig, out: str | os.PathLike, *, seed: int = 0, target_count: int | None = None,
                     device=None, progress: bool = False, **swath_changes):
    """Renders the whole lawnmower of ``config`` into a survey store at ``out``.

    Returns:
        ``sonarsim.survey.store.SurveySummary``.
    """
    from sonarsim.survey.spec import spec_from_dict
    from sonarsim.survey.store import render_survey

    spec = spec_from_dict(lawnmower_plan_json(config, seed=seed, target_count=target_count))
    return render_survey(spec, swath_config_for(config, **swath_changes), out, device=device, progress=progress)


def check_plan_size(config: SurveyConfig, *, target_count: int | None = None) -> None:
    """Refuse a plan that ``sonarsim swath --plan`` could not render on this machine, even on a GPU
    (``sonarsim.core.limits.check_swath_job``): the plan says nothing of the device, so the fastest counts.

    Raises:
        sonarsim.core.errors.ConfigError: one line naming the target count and the estimate.
    """
    lengths = [float(leg.length_m) for leg in plan_lawnmower(config).legs]
    count = config.target_count if target_count is None else target_count
    check_swath_job(swath_config_for(config), line_lengths_m=lengths, target_count=count, device_kind="cuda")
