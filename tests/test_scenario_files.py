"""Scenario files: the schema, the dataclass mirror, and one clear error per kind of mistake."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sonarsim.physics.materials import MATERIALS
from sonarsim.world.scenario import Scenario, ScenarioError, scenario_schema
from sonarsim.physics.sensors import SENSOR_PRESETS
from sonarsim.world.targets import CLASS_NAMES
from sonarsim.world.terrain import SEABED_TYPES

REPO_ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = REPO_ROOT / "examples"

GOOD = """
seed = 1
[sensor]
preset = "oid-900"
[[targets]]
class = "cylinder"
dims_m = [1.0, 0.3]
position_xy_m = [0.0, 0.0]
"""


def write(tmp_path: Path, text: str, name: str = "bad.toml") -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def test_schema_choices_are_the_librarys():
    """The published schema's enums list exactly the presets, classes, materials and seabed types the
    library knows (one source of truth, checked)."""
    props = scenario_schema()["properties"]
    assert props["sensor"]["properties"]["preset"]["enum"] == list(SENSOR_PRESETS)
    target = props["targets"]["items"]["properties"]
    assert target["class"]["enum"] == list(CLASS_NAMES)
    assert set(target["material"]["enum"]) == set(MATERIALS)
    assert set(props["seabed"]["properties"]["type"]["enum"]) == {"flat", "heightmap", *SEABED_TYPES}


@pytest.mark.parametrize("path", sorted(EXAMPLES.rglob("*.toml")), ids=lambda p: p.name)
def test_examples_are_valid_scenarios(path):
    """Every example scenario reads, with its files found beside it."""
    scenario = Scenario.from_toml(path)
    assert scenario.targets and scenario.source == str(path)
    for target in scenario.targets:
        assert not target.mesh or Path(target.mesh).is_file()


def test_mirror_holds_what_the_file_says(tmp_path):
    """Fields land in the dataclasses; range_bins sets the bin size; a preset field can be replaced."""
    text = GOOD.replace('preset = "oid-900"', 'preset = "klein-3900-445"\nrange_m = 100.0\nrange_bins = 2000') + """
yaw_deg = 30.0
pitch_deg = 5.0
material = "plastic"
[seabed]
type = "gravel"
[water]
temperature_c = 4.0
"""
    s = Scenario.from_toml(write(tmp_path, text, "good.toml"))
    assert s.sensor.range_m == 100.0 and s.sensor.bin_size_m == pytest.approx(0.05)
    assert s.sensor.frequency_khz == 445.0 and s.sensor.name == "klein-3900-445+custom"
    t = s.targets[0]
    assert (t.class_name, t.dims_m, t.yaw_deg, t.pitch_deg, t.material) == ("cylinder", (1.0, 0.3), 30.0, 5.0, "plastic")
    assert s.seabed.type == "gravel" and s.seabed.stone_height_m > 0
    assert s.water.temperature_c == 4.0 and s.seed == 1
    json.dumps(s.to_dict())  # the record written beside outputs is plain JSON


MISTAKES = [
    pytest.param(GOOD + "colour = 'red'\n", "$.targets[0].colour", "unknown field", id="unknown-field"),
    pytest.param(GOOD.replace("seed = 1", "seed = 'one'"), "$.seed", "not of type 'integer'", id="wrong-type"),
    pytest.param(GOOD.replace("[1.0, 0.3]", "[1.0, -0.3]"), "$.targets[0].dims_m[1]", "-0.3", id="negative-dimension"),
    pytest.param(GOOD.replace('"oid-900"', '"edgetech-9000"'), "$.sensor.preset", "edgetech-9000", id="unknown-preset"),
    pytest.param(GOOD.replace('class = "cylinder"\ndims_m = [1.0, 0.3]', 'mesh = "nowhere.obj"'), "$.targets[0].mesh",
                 "not found", id="missing-mesh-file"),
    pytest.param(GOOD.replace("[1.0, 0.3]", "[1.0, 0.3, 0.2]"), "$.targets[0].dims_m", "takes 2 dimensions", id="dims-count"),
    pytest.param(GOOD + "burial_m = 0.5\n", "$.targets[0].burial_m", "buries the whole target", id="buried"),
    pytest.param(GOOD + "material = 'gold'\n", "$.targets[0].material", "gold", id="unknown-material"),
    pytest.param(GOOD + "[seabed]\ntype = 'heightmap'\nfile = 'none.npz'\n", "$.seabed.file", "not found", id="missing-map"),
    pytest.param(GOOD + "[trajectory]\nlines = [{start_xy_m = [0, 0], end_xy_m = [1]}]\n",
                 "$.trajectory.lines[0].end_xy_m", "too short", id="short-point"),
    pytest.param(GOOD + "[sensor2]\n", "$.sensor2", "unknown field; allowed here: description", id="unknown-table"),
    pytest.param("[[targets]]\nclass = 'cone'\n", "$.targets[0]", "position_xy_m", id="missing-field"),
    pytest.param("seed = [\n", "$", "not valid TOML", id="bad-toml"),
    pytest.param(GOOD + "[seabed]\ntype = 'heightmap'\nfile = 'bad.toml'\n", "$.seabed.file", "must be an .npz",
                 id="map-not-npz"),
]


@pytest.mark.parametrize("text, path, words", MISTAKES)
def test_mistakes_name_the_file_the_field_and_the_problem(tmp_path, text, path, words):
    """Each mistake raises ScenarioError whose one line names the file, the JSON path and the problem."""
    file = write(tmp_path, text)
    with pytest.raises(ScenarioError) as info:
        Scenario.from_toml(file)
    message = str(info.value)
    assert "\n" not in message
    assert message.startswith(f"scenario {file}: {path}: "), message
    assert words in message, message


@pytest.mark.parametrize("command", ["render", "swath"])
def test_cli_prints_one_error_line_and_writes_nothing(tmp_path, capsys, command):
    """``render --scenario`` and ``swath --scenario`` with a bad file: exit 2, one ``error:`` line
    naming file and field, and no output."""
    from sonarsim.cli import main

    file = write(tmp_path, GOOD.replace("[1.0, 0.3]", "[1.0, -0.3]"))
    out = tmp_path / ("views.npz" if command == "render" else "survey.zarr")
    assert main([command, "--scenario", str(file), "--out", str(out), "--device", "cpu"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: scenario {file}: $.targets[0].dims_m[1]: "), err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["bad.toml"]


def test_render_refuses_scene_flags_with_a_scenario(tmp_path, capsys):
    """A scenario describes the scene: --dims beside it is refused, not silently ignored."""
    from sonarsim.cli import main

    file = write(tmp_path, GOOD, "good.toml")
    assert main(["render", "--scenario", str(file), "--dims", "1", "0.3", "--out", str(tmp_path / "v.npz")]) == 2
    assert "--dims" in capsys.readouterr().err


def test_mesh_target_takes_its_bounding_box_and_volume():
    """The example's OBJ tyre (a torus R = 0.225 m, r = 0.1 m): its bounding box becomes dims_m; its
    volume is trimesh's own for the file, and the torus's 2 pi^2 R r^2 less the 12 x 32 faceting's 5 %."""
    import trimesh

    from sonarsim.oid.scenario_render import target_spec

    scenario = Scenario.from_toml(EXAMPLES / "mesh" / "tyre.toml")
    assert scenario.targets[0].dims_m == pytest.approx((0.65, 0.65, 0.2), abs=1e-3)
    spec = target_spec(scenario, 0)
    assert spec.volume_m3 == pytest.approx(trimesh.load(scenario.targets[0].mesh, force="mesh").volume, rel=1e-6)
    assert spec.volume_m3 == pytest.approx(2 * math.pi**2 * 0.225 * 0.1**2, rel=0.07)
    assert spec.volume_m3 < 2 * math.pi**2 * 0.225 * 0.1**2  # an inscribed faceting is smaller


def test_heightmap_samples_bilinearly_and_refuses_points_outside(tmp_path):
    """A plane z = a x + b y + c read from a file is reproduced exactly between grid points; a point
    outside the grid is an error naming the map's extent."""
    from sonarsim.core.errors import ConfigError
    from sonarsim.world.heightmap import load_heightmap

    x, y = np.arange(0.0, 5.01, 0.5), np.arange(-2.0, 2.01, 0.5)
    gx, gy = np.meshgrid(x, y)
    path = tmp_path / "plane.npz"
    np.savez(path, height_m=(0.1 * gx - 0.05 * gy + 0.3).astype(np.float32), resolution_m=0.5, origin_xy_m=[0.0, -2.0])
    heightmap = load_heightmap(str(path))
    px, py = np.array([0.2, 1.37, 4.99]), np.array([-1.9, 0.11, 1.8])
    assert heightmap.sample(px, py) == pytest.approx(0.1 * px - 0.05 * py + 0.3, abs=1e-5)
    with pytest.raises(ConfigError, match="covers x 0..5"):
        heightmap.sample(np.array([6.0]), np.array([0.0]))


@pytest.mark.parametrize("raster_type", [1, 2], ids=["pixel-is-area", "pixel-is-point"])
def test_geotiff_heightmap_is_placed_by_its_tiepoint_and_scale(tmp_path, raster_type):
    """A GeoTIFF of a plane z = a x + b y + c (first row north, placed by ModelTiepointTag and
    ModelPixelScaleTag, pixel-is-area or -point) reads back as that plane at world points; a height
    offset adds to it; a no-data pixel is refused."""
    tifffile = pytest.importorskip("tifffile")
    from sonarsim.core.errors import ConfigError
    from sonarsim.world.heightmap import load_heightmap

    def plane(x, y):
        return 0.02 * x - 0.01 * y - 3.0

    rows, cols, res, x0, y0 = 30, 40, 0.5, 100.0, 200.0
    centre = 0.5 if raster_type == 1 else 0.0
    gx = x0 + (np.arange(cols) + centre) * res
    gy = y0 - (np.arange(rows) + centre) * res
    raster = plane(gx[None, :], gy[:, None]).astype(np.float32)
    tags = [(33550, "d", 3, (res, res, 0.0), False), (33922, "d", 6, (0.0, 0.0, 0.0, x0, y0, 0.0), False),
            (34735, "H", 8, (1, 1, 0, 1, 1025, 0, 1, raster_type), False)]
    path = tmp_path / "map.tif"
    tifffile.imwrite(path, raster, extratags=tags)
    heightmap = load_heightmap(str(path), height_offset_m=3.0)
    px, py = np.array([101.0, 110.3, 117.9]), np.array([199.0, 192.2, 186.4])
    assert heightmap.resolution_m == res
    assert heightmap.sample(px, py) == pytest.approx(plane(px, py) + 3.0, abs=1e-4)
    raster[3, 4] = -9999.0
    holes = tmp_path / "holes.tif"
    tifffile.imwrite(holes, raster, extratags=[*tags, (42113, "s", 0, "-9999", False)])
    with pytest.raises(ConfigError, match="no-data"):
        load_heightmap(str(holes))
