"""A scenario file's survey lines: one ``SurveySpec`` with every target on one world seabed.

The lines are rendered with the survey physics version 'physical-2': each target's material gives
its Lambert mu and its specular lobe (the glint, with Rician statistics). The survey seabed has no
ripples (its relief is the fBm), so the ripples are the OID views' (``sonarsim.oid.scenario_render``),
whose seabed and target specs this module reuses.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from sonarsim.core.errors import ConfigError
from sonarsim.oid.scenario_render import seabed_material, target_spec, terrain_spec
from sonarsim.physics.materials import MATERIALS
from sonarsim.survey.spec import SurveyLine, SurveySpec, SurveyTarget, SwathConfig, VehicleMotion, spec_from_dict
from sonarsim.world.scenario import Scenario
from sonarsim.world.terrain import HEIGHTMAP_KIND

__all__ = ["scenario_survey"]


def _lines(scenario: Scenario):
    traj = scenario.trajectory
    if traj.plan:
        try:
            data = json.loads(Path(traj.plan).read_text(encoding="utf-8"))
            return spec_from_dict({"lines": data.get("lines") if isinstance(data, dict) else None,
                                   "region_m": (-1e9, -1e9, 1e9, 1e9)}).lines
        except (OSError, UnicodeDecodeError, json.JSONDecodeError, ConfigError) as exc:
            raise ConfigError(f"scenario {scenario.source}: $.trajectory.plan: {traj.plan} is not a readable survey "
                              f"plan ({exc})") from None
    if not traj.lines:
        raise ConfigError(f"scenario {scenario.source}: $.trajectory: no survey lines; add trajectory.lines "
                          "([{start_xy_m = [x, y], end_xy_m = [x, y]}]) or trajectory.plan")
    return tuple(SurveyLine(a, b) for a, b in traj.lines)


def scenario_survey(scenario: Scenario, **changes):
    """(SurveySpec, SwathConfig) of the scenario's survey lines: every target on one seabed, the
    sensor's range, bins, beam and absorption; ``changes`` replace SwathConfig fields."""
    lines = _lines(scenario)
    seabed = MATERIALS[seabed_material(scenario)]
    targets = tuple(SurveyTarget(target_spec(scenario, i), float(t.position_xy_m[0]), float(t.position_xy_m[1]),
                                 MATERIALS[t.material].lambert, MATERIALS[t.material].specular,
                                 MATERIALS[t.material].rms_slope) for i, t in enumerate(scenario.targets))
    traj = scenario.trajectory
    config = SwathConfig(altitude_m=traj.survey_altitude_m, speed_mps=traj.speed_mps, physics_version="physical-2",
                         motion=VehicleMotion() if traj.vehicle_motion else VehicleMotion.still())
    config = scenario.sensor.swath_config(config, scenario.water).replace(**changes)
    config = _with_origin(config, scenario)
    xs = [p[0] for line in lines for p in (line.start_xy_m, line.end_xy_m)] + [t.x_m for t in targets]
    ys = [p[1] for line in lines for p in (line.start_xy_m, line.end_xy_m)] + [t.y_m for t in targets]
    margin = config.range_m
    region = (min(xs) - margin, min(ys) - margin, max(xs) + margin, max(ys) + margin)
    terrain = terrain_spec(scenario)
    if terrain.kind == "perlin" or terrain.kind == HEIGHTMAP_KIND:  # no ripples or stones on survey lines
        terrain = dataclasses.replace(terrain, seabed_type="", ripple_height_m=0.0, stone_height_m=0.0)
    spec = SurveySpec(lines=lines, targets=targets, region_m=region, terrain=terrain, mu_seabed=seabed.lambert,
                      seed=int(scenario.seed))
    return spec, config


def _with_origin(config, scenario: Scenario):
    """The scenario's geographic origin in the survey config, where it has the fields for it."""
    names = {f.name for f in dataclasses.fields(config)}
    if scenario.origin_lat_lon_deg is None or not {"origin_lat_deg", "origin_lon_deg"} <= names:
        return config
    lat, lon = scenario.origin_lat_lon_deg
    return config.replace(origin_lat_deg=lat, origin_lon_deg=lon)
