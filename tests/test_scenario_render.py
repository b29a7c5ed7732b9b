"""Scenarios rendered: the two-target scenario's OID views and survey line (highlight where the file
put it, glint broadside), explicit render flags that survive the preset, a heightmap under the
targets, and ``dataset --scenario``'s base. CPU renders of a few views and one short line."""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

from sonarsim.world.scenario import Scenario

REPO_ROOT = Path(__file__).resolve().parents[1]
TWO_TARGETS = REPO_ROOT / "examples" / "two_targets.toml"
HIGHLIGHT = 1


def _two_targets(**trajectory) -> Scenario:
    scenario = Scenario.from_toml(TWO_TARGETS)
    return dataclasses.replace(scenario, trajectory=dataclasses.replace(scenario.trajectory, **trajectory))


@pytest.fixture(scope="module")
def oid_views():
    """The two-target scenario's OID views at four headings: along the cylinder's axis (0, 180 deg:
    broadside) and across it (90, 270 deg: end-on)."""
    from sonarsim.oid.scenario_render import render_oid_views, sonar_config

    scenario = _two_targets(oid_headings_deg=(0.0, 90.0, 180.0, 270.0))
    image, labels, meta = render_oid_views(scenario, device="cpu")
    return scenario, sonar_config(scenario), image, labels, meta


def test_two_target_scenario_renders_every_view(oid_views):
    """Two targets x four headings, each view with a highlight and a shadow, materials as the file says."""
    scenario, _, image, labels, meta = oid_views
    assert image.shape == labels.shape == (2, 4, 120, 120)
    assert np.all(np.isfinite(image))
    for t in range(2):
        for v in range(4):
            assert (labels[t, v] == HIGHLIGHT).sum() > 50 and (labels[t, v] == 2).sum() > 50
    materials = [m["scene"]["target_material"] for m in meta["views"][::4]]
    assert materials == ["steel", "concrete"]
    assert meta["views"][0]["scene"]["terrain"]["seabed_type"] == "rippled_sand"


def test_cylinder_glints_broadside_not_end_on(oid_views):
    """The steel cylinder lies along the line's heading: passes along its axis see its side and glint,
    several times brighter on its highlight than passes along its end."""
    _, _, image, labels, _ = oid_views
    mean = [image[0, v][labels[0, v] == HIGHLIGHT].mean() for v in range(4)]
    broadside, end_on = min(mean[0], mean[2]), max(mean[1], mean[3])
    assert broadside > 3.0 * end_on, mean


def test_oid_highlight_lies_at_the_targets_projected_position(oid_views):
    """In every view the highlight's centroid lies within a few pixels of where the target's upper
    surface projects: the middle ping row, and the slant-range bin of its near side at closest approach."""
    scenario, config, _, labels, _ = oid_views
    for t, target in enumerate(scenario.targets):
        height = target.dims_m[1] if target.class_name == "cylinder" else target.dims_m[2]
        for v in range(4):
            rows, cols = np.nonzero(labels[t, v] == HIGHLIGHT)
            ground = config.closest_range_m - 0.25 * min(target.dims_m[:2])  # the near half of the top
            slant = math.hypot(ground, config.altitude_m - 0.5 * height)
            column = (slant - config.bin_window_m[0]) / config.bin_size_m - 0.5
            assert abs(rows.mean() - (config.image_size - 1) / 2) < 4, (t, v, rows.mean())
            assert abs(cols.mean() - column) < 6, (t, v, cols.mean(), column)


def test_survey_line_puts_each_highlight_where_the_file_put_the_target():
    """On a survey line past both targets (no vehicle motion), each target's highlight centroid lies
    within a few pings and bins of its position in the file: ping = distance along the line / ping
    spacing, bin = slant range / bin size, on the port side (the targets lie left of the heading)."""
    from sonarsim.survey.scenario import scenario_survey
    from sonarsim.survey.render import SwathRenderer

    scenario = _two_targets(lines=(((-10.0, -15.0), (25.0, -15.0)),))
    spec, config = scenario_survey(scenario)
    renderer = SwathRenderer(config, spec, device="cpu")
    labels = np.concatenate([block.labels[:, 0, :] for block in renderer.render_line(0)], axis=0)  # port
    start_x, line_y = spec.lines[0].start_xy_m
    for target in scenario.targets:
        x, y = target.position_xy_m
        ping = (x - start_x) / config.ping_spacing_m
        height = target.dims_m[1] if target.class_name == "cylinder" else target.dims_m[2]
        slant = math.hypot(abs(y - line_y), config.altitude_m - 0.5 * height)
        rows, cols = np.nonzero(labels == HIGHLIGHT)
        near = np.abs(rows - ping) < 20
        assert near.sum() > 5
        assert abs(rows[near].mean() - ping) < 3, (target.class_name, rows[near].mean(), ping)
        assert abs(cols[near].mean() - slant / config.bin_size_m) < 4, (target.class_name, cols[near].mean())


def _render_meta(tmp_path: Path, *flags: str) -> dict:
    from sonarsim.cli import main

    out = tmp_path / "view.npz"
    assert main(["render", *flags, "--device", "cpu", "--out", str(out)]) == 0
    with np.load(out) as data:
        return json.loads(str(data["meta"]))


def test_explicit_dims_and_yaw_keep_the_block_on_the_face_given(tmp_path):
    """``render --target block --dims 0.6 0.6 0.2 --yaw 0`` under the default (physical) preset: the
    block lies as described, 0.2 m high, level and unrotated. (Seed 0's resting pose used to stand it
    on a 0.6 x 0.2 face: pitch -88 deg.)"""
    meta = _render_meta(tmp_path, "--target", "block", "--dims", "0.6", "0.6", "0.2", "--yaw", "0", "--seed", "0")
    target = meta["scene"]["target"]
    assert target["dims_m"] == [0.6, 0.6, 0.2] and target["yaw_rad"] == 0.0
    assert target["tilt_rad"] == 0.0 and target["roll_rad"] == 0.0
    assert 0.0 <= target["burial_m"] < 0.2 * 0.4 + 1e-9


def test_explicit_pose_material_and_seabed_survive_the_preset(tmp_path):
    """--pitch, --roll, --burial, --material and --seabed land in the scene exactly as given."""
    from sonarsim.physics.materials import MATERIALS

    meta = _render_meta(tmp_path, "--target", "cylinder", "--yaw", "30", "--pitch", "5", "--roll", "3", "--burial", "0.04",
                        "--material", "steel", "--seabed", "mud", "--seed", "2")
    scene = meta["scene"]
    target = scene["target"]
    assert target["yaw_rad"] == pytest.approx(math.radians(30))
    assert target["tilt_rad"] == pytest.approx(math.radians(5)) and target["roll_rad"] == pytest.approx(math.radians(3))
    assert target["burial_m"] == 0.04
    assert scene["target_material"] == "steel" and scene["specular"] == MATERIALS["steel"].specular
    assert scene["rms_slope"] == MATERIALS["steel"].rms_slope and scene["mu_target"] == MATERIALS["steel"].lambert
    assert scene["terrain"]["seabed_type"] == "mud"


def test_material_flag_needs_the_physical_preset(tmp_path, capsys):
    """--material under the legacy (easy) preset is refused with one error line."""
    from sonarsim.cli import main

    assert main(["render", "--material", "steel", "--difficulty", "easy", "--out", str(tmp_path / "v.npz")]) == 2
    assert capsys.readouterr().err.startswith("error: a target material needs the physical material model")


def test_heightmap_sets_the_seabed_under_each_target():
    """The bathymetry example's targets sit on the map's crest (0 m) and trough (-1.2 m): the scene
    built for each has that ground height under its centre."""
    from sonarsim.oid.render import SideScanRenderer
    from sonarsim.oid.scenario_render import scene_specs, sonar_config

    scenario = Scenario.from_toml(REPO_ROOT / "examples" / "bathymetry" / "sand_wave.toml")
    batch = SideScanRenderer(sonar_config(scenario), device="cpu").build_scenes(scene_specs(scenario))
    expected = [s.terrain.heightmap().sample(*t.position_xy_m) for s, t in zip(scene_specs(scenario), scenario.targets)]
    assert batch.ground_height_m == pytest.approx(np.array(expected, dtype=np.float32).ravel(), abs=1e-4)
    assert batch.ground_height_m == pytest.approx([0.0, -1.2], abs=0.02)


def test_dataset_takes_the_scenarios_sensor_and_seabed_type():
    """``dataset --scenario`` keeps the preset's draws but with the scenario's sensor fields and seabed
    type: every drawn scene lies on rippled sand."""
    from sonarsim.cli import build_parser, dataset_config_from_args
    from sonarsim.world.scene import sample_scene
    from sonarsim.physics.sensors import SENSOR_PRESETS

    args = build_parser().parse_args(["dataset", "--out", "unused", "--scenario", str(TWO_TARGETS)])
    config = dataset_config_from_args(args)
    sensor = SENSOR_PRESETS["klein-3900-900"]
    assert config.sonar.beam_width_horizontal_deg == sensor.beam_width_horizontal_deg
    assert config.sonar.beam_tilt_deg == sensor.beam_tilt_deg
    assert config.scene.seabed_type == "rippled_sand"
    assert "seabed_type rippled_sand" in config.scene.describe()  # the store's summary line
    for seed in range(10):
        scene = sample_scene(np.random.default_rng(seed), "cone", ranges=config.scene)
        assert scene.terrain.seabed_type == "rippled_sand" and scene.terrain.ripple_height_m > 0


def _rays_meet_disk(sonar_xy, sonar_z, points_xy, points_z, centre_xy, radius_m):
    """Highest height [m] at which rays from the sonar positions [S, 2] (height sonar_z) to seabed
    points [P, 2] (heights [P]) pass over a disk (centre, radius): for each ray the height where it
    leaves the disk towards the seabed point (its lowest over the disk); -inf where it misses it."""
    s = sonar_xy[:, None, :]
    d = points_xy[None, :, :] - s  # [S, P, 2]
    f = s - centre_xy
    a = (d * d).sum(-1)
    b = 2 * (f * d).sum(-1)
    c = (f * f).sum(-1) - radius_m**2
    disc = b * b - 4 * a * c
    hit = disc >= 0
    t_out = np.where(hit, (-b + np.sqrt(np.maximum(disc, 0))) / (2 * a), -1.0)
    t_in = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 2.0)
    hit &= (t_out >= 0) & (t_in <= 1)
    t = np.clip(t_out, 0, 1)
    height = sonar_z + t * (points_z[None, :] - sonar_z)
    return np.where(hit, height, -np.inf)


def test_each_oid_view_of_the_two_target_scenario_is_clear_of_the_other_target():
    """OID scenes hold one target each (the renderer's scene is one target on the terrain grid of its
    patch). For the issue's scenario that loses nothing. The other target lies off the grid, so no
    ray aimed at the patch lands on it; it could only shadow the patch, and no ray of any view (from
    each ping over the patch, on either side of the target, to every point of the grid) crosses its
    footprint at the file's headings (0, 60, ..., 300 deg). At 90 and 270 deg, where the sonar
    flies just beyond the other target, rays do cross its footprint, and pass above its top."""
    from sonarsim.oid.scenario_render import sonar_config
    from sonarsim.world.terrain import terrain_grid_size

    scenario = Scenario.from_toml(TWO_TARGETS)
    cfg = sonar_config(scenario)
    half_grid_m = 0.5 * (terrain_grid_size(cfg.patch_size_m, cfg.terrain_resolution_m) - 1) * cfg.terrain_resolution_m
    ripple_m = scenario.seabed.ripple_height_m
    grid = np.linspace(-half_grid_m, half_grid_m, 25)
    pings = np.linspace(-cfg.patch_size_m / 2, cfg.patch_size_m / 2, 13)

    def crossings(headings_deg):
        """(rays crossing the other target's footprint, lowest height over its top [m]) over views."""
        count, lowest = 0, np.inf
        for i, target in enumerate(scenario.targets):
            centre = np.array(target.position_xy_m, float)
            points = centre + np.stack(np.meshgrid(grid, grid), -1).reshape(-1, 2)
            points_z = np.full(len(points), ripple_m / 2)  # the grid's highest seabed
            for other in scenario.targets[:i] + scenario.targets[i + 1:]:
                other_xy = np.array(other.position_xy_m, float)
                block = other.class_name == "block"
                radius_m = 0.5 * math.hypot(*other.dims_m[:2]) if block else 0.5 * max(other.dims_m)
                top_m = (other.dims_m[2] if block else other.dims_m[1]) + ripple_m / 2
                assert np.linalg.norm(other_xy - centre) - radius_m > math.sqrt(2) * half_grid_m  # off the grid
                for heading_deg in headings_deg:
                    h = math.radians(heading_deg)
                    track, port = np.array([math.cos(h), math.sin(h)]), np.array([-math.sin(h), math.cos(h)])
                    for side in (1.0, -1.0):
                        sonar = centre - side * cfg.closest_range_m * port + pings[:, None] * track
                        passing = _rays_meet_disk(sonar, cfg.altitude_m, points, points_z, other_xy, radius_m)
                        crossing = passing[np.isfinite(passing)]
                        count += crossing.size
                        if crossing.size:
                            lowest = min(lowest, float(crossing.min() - top_m))
        return count, lowest

    assert crossings(scenario.trajectory.oid_headings_deg)[0] == 0
    count, lowest_over_top_m = crossings((90.0, 270.0))
    assert count > 0 and lowest_over_top_m > 0.0


ON_A_MAP = """
name = "on-a-map"
seed = 2
[seabed]
type = "heightmap"
file = "map.npz"
[[targets]]
class = "cylinder"
dims_m = [1.0, 0.3]
position_xy_m = [0.0, 0.0]
material = "steel"
[trajectory]
oid_headings_deg = [0.0]
pass_motion = "none"
"""


def _map_scenario(tmp_path, size_m=(20.0, 12.0)) -> Path:
    """A scenario on a sloped, waved heightmap of ``size_m`` (x, y) [m] at 0.25 m from (-4, -4)."""
    from sonarsim.core.atomic import atomic_write_bytes
    import io

    x = np.arange(0.0, size_m[0] + 1e-9, 0.25)
    y = np.arange(0.0, size_m[1] + 1e-9, 0.25)
    gx, gy = np.meshgrid(x, y)
    height = (0.05 * gx + 0.2 * np.sin(2 * np.pi * gy / 5.0)).astype(np.float32)
    buffer = io.BytesIO()
    np.savez(buffer, height_m=height, resolution_m=np.float32(0.25), origin_xy_m=np.array([-4.0, -4.0], np.float32))
    atomic_write_bytes(tmp_path / "map.npz", buffer.getvalue())
    scenario = tmp_path / "on_a_map.toml"
    scenario.write_text(ON_A_MAP)
    return scenario


def test_dataset_on_a_heightmap_draws_its_scenes_on_the_files_seabed(tmp_path):
    """``dataset --scenario`` with a heightmap seabed (refused before): every drawn scene is the file's
    seabed around a centre drawn inside the map, less a scene's half-width, different from draw to
    draw; the target rests on the map's height at that centre; the store renders and verifies; and a
    store's ranges refuse the file once it has changed."""
    from sonarsim.cli import build_parser, dataset_config_from_args, main
    from sonarsim.core.errors import ConfigError
    from sonarsim.oid.render import SideScanRenderer
    from sonarsim.world.scene import SceneRanges, sample_scene

    scenario = _map_scenario(tmp_path)
    args = build_parser().parse_args(["dataset", "--out", "unused", "--scenario", str(scenario)])
    config = dataset_config_from_args(args)
    ranges = config.scene
    assert Path(ranges.heightmap_file) == (tmp_path / "map.npz").resolve()
    x0, y0, x1, y1 = ranges.heightmap_box_m
    assert -4.0 + 2.4 < x0 < x1 < 16.0 - 2.4 and -4.0 + 2.4 < y0 < y1 < 8.0 - 2.4
    scenes = [sample_scene(np.random.default_rng(seed), "cone", ranges=ranges) for seed in range(6)]
    centres = np.array([s.terrain.heightmap_centre_xy_m for s in scenes])
    assert all(s.terrain.kind == "heightmap" for s in scenes)
    assert ((centres >= [x0, y0]) & (centres <= [x1, y1])).all()
    assert len({tuple(c) for c in centres}) == len(scenes)
    batch = SideScanRenderer(config.sonar, device="cpu").build_scenes(scenes)
    expected = [s.terrain.heightmap().sample(*c) for s, c in zip(scenes, centres)]
    assert batch.ground_height_m == pytest.approx(np.array(expected, np.float32).ravel(), abs=1e-3)
    assert np.ptp(batch.ground_height_m) > 0.05  # the slope and waves of the file, not a flat seabed

    store = tmp_path / "store.zarr"
    assert main(["dataset", "--scenario", str(scenario), "--out", str(store), "--targets", "2", "--views", "1",
                 "--device", "cpu", "--no-progress"]) == 0
    assert main(["verify", str(store), "--samples", "2", "--device", "cpu", "--no-progress"]) == 0

    (tmp_path / "map.npz").write_bytes((tmp_path / "map.npz").read_bytes() + b"changed")
    with pytest.raises(ConfigError, match="has changed since the store was made"):
        SceneRanges.from_dict(json.loads(json.dumps(ranges.to_dict())))


def test_dataset_refuses_a_heightmap_smaller_than_one_scene(tmp_path, capsys):
    """A map too small to hold one scene (the terrain grid around a target) is one error line, exit 2."""
    from sonarsim.cli import main

    scenario = _map_scenario(tmp_path, size_m=(3.0, 3.0))
    assert main(["dataset", "--scenario", str(scenario), "--out", str(tmp_path / "s.zarr"), "--targets", "1",
                 "--device", "cpu", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "smaller than one scene" in err[0]
    assert not (tmp_path / "s.zarr").exists()


SMALL = """
name = "small"
seed = 4
origin = {lat_deg = 43.1, lon_deg = 5.9}
[seabed]
type = "flat"
[[targets]]
class = "cone"
dims_m = [0.5, 0.4]
position_xy_m = [3.0, 4.0]
material = "plastic"
[trajectory]
oid_headings_deg = [0.0, 90.0]
pass_motion = "none"
"""


def test_render_scenario_writes_one_npz_stack_and_a_png_sheet(tmp_path):
    """``render --scenario`` writes the views as one npz [target, view, rows, cols] with headings and
    the resolved scenario (origin included), or as a PNG contact sheet of 1 x 2 views."""
    import cv2

    from sonarsim.cli import main

    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL)
    out = tmp_path / "views.npz"
    assert main(["render", "--scenario", str(scenario), "--device", "cpu", "--out", str(out)]) == 0
    with np.load(out) as data:
        assert data["image"].shape == data["labels"].shape == (1, 2, 120, 120)
        assert data["heading_deg"].tolist() == [0.0, 90.0]
        meta = json.loads(str(data["meta"]))
    assert meta["scenario"]["name"] == "small" and meta["scenario"]["origin_lat_lon_deg"] == [43.1, 5.9]
    assert [v["theta_deg"] for v in meta["views"]] == [0.0, 90.0]
    sheet = tmp_path / "views.png"
    assert main(["render", "--scenario", str(scenario), "--device", "cpu", "--out", str(sheet)]) == 0
    assert cv2.imread(str(sheet), cv2.IMREAD_UNCHANGED).shape[:2] == (120, 240)


def test_plan_file_gives_the_survey_lines(tmp_path):
    """A trajectory's plan file supplies the survey lines, flown in order; the region covers lines and targets."""
    from sonarsim.survey.scenario import scenario_survey

    (tmp_path / "plan.json").write_text(json.dumps({"lines": [{"start_xy_m": [0, -20], "end_xy_m": [60, -20]},
                                                              {"start_xy_m": [60, 20], "end_xy_m": [0, 20]}]}))
    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL + 'plan = "plan.json"\n')
    spec, config = scenario_survey(Scenario.from_toml(scenario))
    assert [(line.start_xy_m, line.end_xy_m) for line in spec.lines] == [((0.0, -20.0), (60.0, -20.0)), ((60.0, 20.0), (0.0, 20.0))]
    assert spec.targets[0].x_m == 3.0 and spec.targets[0].y_m == 4.0
    x0, y0, x1, y1 = spec.region_m
    assert x0 <= 0 and y0 <= -20 and x1 >= 60 and y1 >= 20
    assert config.range_m == Scenario.from_toml(scenario).sensor.range_m


def test_swath_scenario_writes_the_survey_store(tmp_path):
    """``swath --scenario`` renders the scenario's line into a survey store with the sensor's range and
    bins, and the target's highlight on the port side; flags that describe the survey are refused."""
    from sonarsim.cli import main
    from sonarsim.survey.store import open_survey, read_line

    scenario = tmp_path / "small.toml"
    scenario.write_text(SMALL + "survey_altitude_m = 6.0\nlines = [{start_xy_m = [-5.0, -6.0], end_xy_m = [12.0, -6.0]}]\n"
                        "[sensor]\npreset = 'oid-900'\nrange_m = 20.0\nrange_bins = 400\n")
    out = tmp_path / "survey.zarr"
    assert main(["swath", "--scenario", str(scenario), "--out", str(out), "--device", "cpu", "--no-progress"]) == 0
    line = read_line(open_survey(out), 0)
    assert line.port.shape[1] == 400 and line.starboard.shape[1] == 400
    assert (line.labels_port == 1).sum() > 5 and (line.labels_starboard == 1).sum() == 0
    assert main(["swath", "--scenario", str(scenario), "--out", str(tmp_path / "again.zarr"), "--seed", "3"]) == 2
