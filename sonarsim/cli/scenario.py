"""The command line's scenario and sensor parts: ``render --scenario``, ``swath --scenario``,
``dataset --scenario`` and ``sensors``. Only this module and ``cli``/``swath_cli`` know flags."""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sonarsim.core.device import resolve_device
from sonarsim.core.errors import ConfigError
from sonarsim.physics.sensors import SENSOR_PRESETS, Water

RENDER_SCENE_FLAGS = ("dims", "yaw", "pitch", "roll", "burial", "material", "seabed")
"""``render`` flags that describe a scene (None unless given): a scenario describes its own."""
RENDER_SCENE_DEFAULTS = {"target": "cone", "theta": 0.0, "seed": 0, "terrain": "perlin"}
"""``render`` flags with defaults that describe a scene: refused beside a scenario unless left at these."""


def add_sensors_parser(sub, fmt) -> None:
    s = sub.add_parser("sensors", formatter_class=fmt, help="list the sensor presets with their fields and sources",
                       description="List the named sensors a scenario's [sensor] preset may name: every field, where it "
                                   "comes from, and the values derived from it (absorption in the given water).")
    s.add_argument("--json", action="store_true", help="print JSON instead of a table")
    s.add_argument("--temperature-c", type=float, default=10.0, help="water temperature for the absorption column [deg C]")
    s.add_argument("--salinity-psu", type=float, default=35.0, help="salinity for the absorption column [PSU]")
    s.add_argument("--depth-m", type=float, default=20.0, help="depth for the absorption column [m]")


def cmd_sensors(args) -> int:
    water = Water(temperature_c=args.temperature_c, salinity_psu=args.salinity_psu, depth_m=args.depth_m)
    described = {name: spec.describe(water) for name, spec in SENSOR_PRESETS.items()}
    if args.json:
        print(json.dumps(described, indent=2))
        return 0
    for name, d in described.items():
        used = d["used"]
        print(f"{name}: {d['frequency_khz']:g} kHz, beam {d['beam_width_horizontal_deg']:g} x {d['beam_width_vertical_deg']:g} deg "
              f"(tilt {d['beam_tilt_deg']:g}), range {d['range_m']:g} m in {d['bin_size_m']:g} m bins, pulse "
              f"{d['pulse_length_s'] * 1e6:g} us ({used['range_resolution_m']:g} m), SL {d['source_level_db']:g} dB, "
              f"NL {used['noise_spectral_level_db']:g} dB/Hz, DI {used['directivity_index_db']:g} dB, "
              f"absorption {used['absorption_db_per_m']:g} dB/m")
        print(f"    source: {d['source']}")
        print(f"    assumed (not on that source): {', '.join(d['assumed']) or 'none'}")
    print(f"(absorption: Francois & Garrison 1982 at {water.temperature_c:g} C, {water.salinity_psu:g} PSU, {water.depth_m:g} m)")
    return 0


def load_scenario(path: str):
    from sonarsim.world.scenario import Scenario

    return Scenario.from_toml(path)


def render_scenario(args) -> int:
    """``render --scenario FILE``: every target's OID views into one .npz stack or a .png sheet."""
    from sonarsim.core.atomic import check_output_path
    from sonarsim.oid.scenario_render import render_oid_views, save_oid_views

    given = [f"--{name}" for name in RENDER_SCENE_FLAGS if getattr(args, name, None) is not None]
    given += [f"--{name}" for name, default in RENDER_SCENE_DEFAULTS.items() if getattr(args, name, default) != default]
    if given:
        raise ConfigError(f"--scenario describes the scene; drop {' '.join(given)} (or edit the scenario file)")
    scenario = load_scenario(args.scenario)
    out = Path(args.out) if args.out else Path(f"{Path(args.scenario).stem}_views.npz")
    if out.suffix.lower() not in (".npz", ".png"):
        raise ConfigError(f"--out {out} must end in .npz (the views' stack) or .png (a contact sheet)")
    check_output_path(out, create_parents=False, what="--out")
    device = resolve_device(args.device)
    image, labels, meta = render_oid_views(scenario, device=device, physics=args.physics, range_mode=args.range_mode)
    meta["argv"] = list(sys.argv)
    print(save_oid_views(out, image, labels, meta, palette=args.palette))
    return 0


def swath_from_scenario(args):
    """(SurveySpec, SwathConfig) of ``swath --scenario FILE``; flags that describe the survey are refused."""
    from sonarsim.survey.scenario import scenario_survey

    given = [f"--{name.replace('_', '-')}" for name in ("line", "plan", "region", "targets", "seed", "range_m", "altitude_m",
                                                       "speed_mps") if getattr(args, name, None) is not None]
    if args.terrain != "perlin":
        given.append("--terrain")
    if given:
        raise ConfigError(f"--scenario describes the survey; drop {' '.join(given)} (or edit the scenario file)")
    scenario = load_scenario(args.scenario)
    changes = dict(rays_per_bin=args.rays_per_bin, along_track_rays=args.along_track_rays, block_pings=args.block_pings,
                   physics=args.physics)
    if args.no_motion:
        from sonarsim.survey.spec import VehicleMotion

        changes["motion"] = VehicleMotion.still()
    return scenario_survey(scenario, **changes)


def dataset_base_from_scenario(path: str, sonar, scene):
    """(SonarConfig, SceneRanges) of ``dataset --scenario FILE``: the preset's, with the scenario's
    sensor (beam, sonar equation, absorption) and, under the 'types' seabed model, its seabed type, or
    its heightmap (``heightmap_ranges``: every scene on the file's seabed, around a drawn centre).
    What the dataset still draws: targets (class, size, pose, material), where they lie on a
    heightmap, and a seabed type's parameters."""
    import dataclasses

    from sonarsim.world.terrain import SEABED_TYPES

    scenario = load_scenario(path)
    sonar = scenario.sensor.sonar_config(sonar, scenario.water)
    if scenario.seabed.type in SEABED_TYPES:
        if scene.seabed_model != "types":
            raise ConfigError(f"the scenario's seabed type {scenario.seabed.type!r} needs seabed types (--difficulty "
                              "physical or --seabed-model types)")
        scene = dataclasses.replace(scene, seabed_type=scenario.seabed.type)
    elif scenario.seabed.type == "heightmap":
        scene = dataclasses.replace(scene, **heightmap_ranges(path, scenario, sonar))
    return sonar, scene


def heightmap_ranges(path: str, scenario, sonar) -> dict:
    """SceneRanges fields of a scenario's heightmap seabed: its file, placement, the box inside the
    map where every scene (the terrain grid around its target, ``render``) lies on it, and the
    file's SHA-256; a map smaller than one scene, or a seabed material other than sand, is refused."""
    import math

    from sonarsim.world.heightmap import load_heightmap
    from sonarsim.world.scene import heightmap_sha256
    from sonarsim.world.terrain import terrain_grid_size

    seabed = scenario.seabed
    if seabed.material not in ("", "sand"):
        raise ConfigError(f"scenario {path}: $.seabed.material: a dataset on a heightmap draws its materials as on "
                          f"sand; drop {seabed.material!r} or use a seabed type")
    cells = terrain_grid_size(sonar.patch_size_m, sonar.terrain_resolution_m) - 1
    half_m = 0.5 * cells * sonar.terrain_resolution_m + sonar.terrain_resolution_m
    x0, y0, x1, y1 = load_heightmap(seabed.file, seabed.origin_xy_m, seabed.height_offset_m).extent_m
    box = (x0 + half_m, y0 + half_m, x1 - half_m, y1 - half_m)
    if box[0] > box[2] or box[1] > box[3]:
        raise ConfigError(f"scenario {path}: $.seabed.file: the heightmap ({x1 - x0:g} x {y1 - y0:g} m) is smaller "
                          f"than one scene ({math.ceil(2 * half_m * 100) / 100:g} m a side): use a larger map")
    return {"heightmap_file": str(Path(seabed.file).resolve()), "heightmap_origin_xy_m": seabed.origin_xy_m,
            "heightmap_offset_m": float(seabed.height_offset_m), "heightmap_box_m": box,
            "heightmap_sha256": heightmap_sha256(seabed.file)}
