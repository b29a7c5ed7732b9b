"""Scenario files: the scene and sensor a user describes, in TOML, checked against a published schema.

A scenario (``examples/*.toml``; schema ``sonarsim/schemas/scenario.schema.json``) gives the
seabed (a type with its parameters, or a heightmap file), the targets (a class with dimensions, or
a mesh file; position, yaw, pitch, roll, burial, material), the sensor (a named preset of
``sensors.SENSOR_PRESETS``, explicit fields, or a preset with fields replaced), the water (which
sets absorption) and the trajectory (OID pass headings; survey lines or a plan file).
:class:`Scenario` is its frozen-dataclass mirror for the Python API (``Scenario.from_toml``,
``Scenario.from_dict``); ``scenario_render`` turns it into the renderers' configs and scenes.

Paths inside a scenario (meshes, heightmaps, plans) are relative to the scenario file. A mistake
raises :class:`ScenarioError`, one line naming the file, the field as a JSON path
(``$.targets[1].dims_m[0]``) and what is wrong.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path

from sonarsim.core.errors import ConfigError
from sonarsim.physics.sensors import DEFAULT_SENSOR, SensorSpec, Water, sensor_preset

SCHEMA_RESOURCE = "schemas/scenario.schema.json"
"""The published schema, shipped inside the package."""
DEFAULT_OID_HEADINGS_DEG = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)
"""The paper's K = 6 views, 60 deg apart."""
SENSOR_FIELDS = ("frequency_khz", "beam_width_horizontal_deg", "beam_width_vertical_deg", "beam_tilt_deg", "range_m",
                 "bin_size_m", "pulse_length_s", "source_level_db", "noise_spectral_level_db", "directivity_index_db",
                 "sound_speed_mps", "absorption_db_per_m")
"""Sensor fields a scenario may give (besides ``preset`` and ``range_bins``)."""


class ScenarioError(ConfigError):
    """A scenario file is wrong: names the file, the field (a JSON path) and the mistake."""

    def __init__(self, source: str, path: str, message: str):
        self.source, self.path = source, path
        super().__init__(f"scenario {source}: {path}: {message}")


@lru_cache(maxsize=1)
def scenario_schema() -> dict:
    """The JSON Schema scenarios are checked against (``sonarsim/schemas/scenario.schema.json``)."""
    return json.loads(resources.files("sonarsim").joinpath(SCHEMA_RESOURCE).read_text(encoding="utf-8"))


def _json_path(parts) -> str:
    out = "$"
    for part in parts:
        out += f"[{part}]" if isinstance(part, int) else f".{part}"
    return out


def validate_scenario_dict(data: dict, source: str = "<dict>") -> None:
    """Check a scenario's plain data against the schema; ScenarioError for the first mistake
    (the deepest error of the earliest field, so that the message names the field itself)."""
    import jsonschema

    validator = jsonschema.Draft202012Validator(scenario_schema())
    errors = list(validator.iter_errors(data))
    if not errors:
        return
    error = jsonschema.exceptions.best_match(errors)
    while error.context:  # a oneOf/anyOf: report its most relevant branch's own mistake
        error = jsonschema.exceptions.best_match(error.context)
    message, where = error.message, list(error.absolute_path)
    if error.validator == "additionalProperties":
        allowed = sorted(error.schema.get("properties", {}))
        unknown = sorted(set(error.instance) - set(allowed))
        where.append(unknown[0])
        message = f"unknown field; allowed here: {', '.join(allowed)}"
    elif error.validator == "oneOf" or error.validator == "not":
        message = _one_of_message(error)
    raise ScenarioError(source, _json_path(where), message)


def _one_of_message(error) -> str:
    path = list(error.absolute_path)
    if path[:1] == ["targets"]:
        return "a target takes either class and dims_m, or mesh (with an optional class label and scale), not both"
    if path[:1] == ["sensor"]:
        return "give range_bins or bin_size_m, not both"
    if path[:1] == ["trajectory"]:
        return "give lines or plan, not both"
    return error.message


# -- the dataclass mirror -------------------------------------------------------------------------
@dataclass(frozen=True)
class ScenarioSeabed:
    """The seabed: a type of ``terrain.SEABED_TYPES`` (or 'flat') with its parameters, or a heightmap."""

    type: str = "flat_sand"
    """'flat' (the plane z = 0), 'flat_sand', 'rippled_sand', 'mud', 'gravel' or 'heightmap'."""
    material: str = ""
    """Material of ``materials.MATERIALS``; '' : the type's own (sand for 'flat' and 'heightmap')."""
    relief_amplitude_m: float = 0.01
    """Amplitude of the fBm relief under the features [m] (0: none)."""
    relief_wavelength_m: float = 2.0
    """Base wavelength of the relief [m]."""
    ripple_height_m: float = 0.0
    """Sand ripple height, trough to crest [m] ('rippled_sand'; default there 0.05)."""
    ripple_wavelength_m: float = 0.8
    """Ripple wavelength [m]."""
    ripple_direction_deg: float = 0.0
    """Direction of the crests' normal, counter-clockwise from east [deg]."""
    ripple_defects: float = 0.2
    """Crest phase wander [wavelengths]."""
    stone_height_m: float = 0.0
    """Largest gravel stone [m] ('gravel'; default there 0.06)."""
    stone_size_m: float = 0.15
    """Gravel stone size [m]."""
    file: str = ""
    """'heightmap': the npz file, resolved against the scenario's folder."""
    origin_xy_m: tuple[float, float] | None = None
    """'heightmap': world (x, y) of element [0, 0] [m]; None: the file's."""
    height_offset_m: float = 0.0
    """'heightmap': added to the map's heights [m] (elevations near -25 m take 25)."""


@dataclass(frozen=True)
class ScenarioTarget:
    """One target placed on the seabed."""

    class_name: str
    """Class of ``targets.CLASS_NAMES`` (for a mesh: its label)."""
    dims_m: tuple[float, ...]
    """Class dimensions (``targets.CLASS_SHAPES``), or a mesh's bounding box after ``scale`` [m]."""
    position_xy_m: tuple[float, float]
    """World (x, y) of its centre [m]."""
    mesh: str = ""
    """Mesh file (OBJ, STL, PLY), resolved against the scenario's folder; '' for a class shape."""
    yaw_deg: float = 0.0
    """Heading of the body x axis, counter-clockwise from east [deg]."""
    pitch_deg: float = 0.0
    """Pitch about the body y axis [deg]."""
    roll_deg: float = 0.0
    """Roll about the body x axis [deg]."""
    burial_m: float = 0.0
    """Depth sunk into the seabed [m]."""
    material: str = "steel"
    """Material of ``materials.MATERIALS``."""


@dataclass(frozen=True)
class ScenarioTrajectory:
    """How the sensor flies: OID passes around each target, and survey lines."""

    oid_headings_deg: tuple[float, ...] = DEFAULT_OID_HEADINGS_DEG
    """Heading of each OID pass, counter-clockwise from east [deg]; the target on the port side."""
    altitude_m: float = 3.0
    """Height from bottom of the OID passes [m]."""
    closest_range_m: float = 12.0
    """Ground distance of the OID passes from the target at closest approach [m]."""
    patch_size_m: float = 3.0
    """Side of the OID view's square patch [m]."""
    pass_motion: str = "documented"
    """'documented' (``motion.PassMotion.documented``) or 'none' (level, straight passes)."""
    lines: tuple[tuple[tuple[float, float], tuple[float, float]], ...] = ()
    """Survey lines ((x0, y0), (x1, y1)) [m], flown in order."""
    plan: str = ""
    """Survey plan file (``swath.spec_from_dict``'s JSON; its lines), resolved against the scenario's folder."""
    survey_altitude_m: float = 10.0
    """Height from bottom on the survey lines [m]."""
    speed_mps: float = 2.0
    """Speed on the survey lines [m/s]."""
    vehicle_motion: bool = False
    """Smooth random attitude and heave on the survey lines (``swath.VehicleMotion``)."""


@dataclass(frozen=True)
class Scenario:
    """A whole scenario: seabed, targets, sensor, water, trajectory and seed."""

    targets: tuple[ScenarioTarget, ...]
    """The targets (at least one)."""
    seabed: ScenarioSeabed = field(default_factory=ScenarioSeabed)
    """The seabed."""
    sensor: SensorSpec = field(default_factory=lambda: sensor_preset(DEFAULT_SENSOR))
    """The sensor (a preset, or explicit fields)."""
    water: Water = field(default_factory=Water)
    """The water (absorption)."""
    trajectory: ScenarioTrajectory = field(default_factory=ScenarioTrajectory)
    """OID passes and survey lines."""
    seed: int = 0
    """Seed of every random draw."""
    name: str = ""
    """Name of the scenario."""
    origin_lat_lon_deg: tuple[float, float] | None = None
    """WGS 84 (latitude, longitude) of the world origin [deg]; None: not geo-referenced."""
    source: str = "<dict>"
    """Where it was read from (error messages, metadata)."""

    @classmethod
    def from_toml(cls, path) -> "Scenario":
        """Read and check a scenario file; ScenarioError naming the file and field on any mistake."""
        path = Path(path)
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            raise ScenarioError(str(path), "$", "no such file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise ScenarioError(str(path), "$", f"cannot be read ({exc})") from None
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise ScenarioError(str(path), "$", f"not valid TOML ({exc})") from None
        return cls.from_dict(data, source=str(path), base_dir=path.parent)

    @classmethod
    def from_dict(cls, data: dict, *, source: str = "<dict>", base_dir=None) -> "Scenario":
        """A scenario from its plain data (the TOML's tables), checked against the schema and for
        meaning (files exist, dimensions fit the class, the sensor reaches the OID window).

        Args:
            data: the scenario's tables.
            source: how errors name it.
            base_dir: folder relative paths are resolved against (default: the working folder).
        """
        validate_scenario_dict(data, source)
        base = Path(base_dir) if base_dir is not None else Path(".")
        water = _water(data.get("water", {}), source)
        scenario = cls(
            targets=tuple(_target(t, i, base, source) for i, t in enumerate(data["targets"])),
            seabed=_seabed(data.get("seabed", {}), base, source),
            sensor=_sensor(data.get("sensor", {}), source),
            water=water,
            trajectory=_trajectory(data.get("trajectory", {}), base, source),
            seed=int(data.get("seed", 0)),
            name=str(data.get("name", Path(source).stem)),
            origin_lat_lon_deg=(float(data["origin"]["lat_deg"]), float(data["origin"]["lon_deg"])) if "origin" in data else None,
            source=source,
        )
        _check_meaning(scenario)
        return scenario

    def to_dict(self) -> dict:
        """Plain JSON of the resolved scenario (recorded with every output)."""
        import dataclasses

        out = dataclasses.asdict(self)
        out["sensor"] = self.sensor.describe(self.water)
        return out


# -- from plain data to the mirror ----------------------------------------------------------------
def _in_context(source: str, path: str, build):
    """``build()``, with a ConfigError from the library turned into a ScenarioError at ``path``."""
    try:
        return build()
    except ScenarioError:
        raise
    except ConfigError as exc:
        raise ScenarioError(source, path, str(exc)) from None


def _resolve(base: Path, name: str, source: str, path: str, what: str) -> str:
    file = Path(name) if Path(name).is_absolute() else base / name
    if not file.is_file():
        raise ScenarioError(source, path, f"{what} {name!r} not found (looked for {file})")
    return str(file)


def _water(data: dict, source: str) -> Water:
    return _in_context(source, "$.water", lambda: Water(**data))


def _sensor(data: dict, source: str) -> SensorSpec:
    preset = sensor_preset(data.get("preset", DEFAULT_SENSOR))
    changes = {name: float(data[name]) for name in SENSOR_FIELDS if name in data}
    if "range_bins" in data:
        changes["bin_size_m"] = changes.get("range_m", preset.range_m) / int(data["range_bins"])
    if changes:  # the scenario's own values: no longer the preset's source, nor assumed by it
        changes["name"] = f"{preset.name}+custom" if "preset" in data else "custom"
        changes["source"] = f"{preset.source}; replaced by the scenario: {', '.join(sorted(changes))}"
        changes["assumed"] = tuple(f for f in preset.assumed if f not in changes)
    return _in_context(source, "$.sensor", lambda: preset.replace(**changes))


def _seabed(data: dict, base: Path, source: str) -> ScenarioSeabed:
    kind = data.get("type", "flat_sand")
    defaults = {"rippled_sand": {"ripple_height_m": 0.05}, "gravel": {"stone_height_m": 0.06}}.get(kind, {})
    values = {**defaults, **{k: v for k, v in data.items() if k not in ("file", "origin_xy_m", "height_offset_m")}}
    if kind == "heightmap":
        if "file" not in data:
            raise ScenarioError(source, "$.seabed.file", "a seabed of type 'heightmap' needs file = \"map.npz\"")
        values["file"] = _resolve(base, data["file"], source, "$.seabed.file", "heightmap file")
        if "origin_xy_m" in data:
            values["origin_xy_m"] = tuple(float(v) for v in data["origin_xy_m"])
        values["height_offset_m"] = float(data.get("height_offset_m", 0.0))
        _in_context(source, "$.seabed.file", lambda: _load_heightmap(values))
    elif any(k in data for k in ("file", "origin_xy_m", "height_offset_m")):
        raise ScenarioError(source, "$.seabed.file", f"only a seabed of type 'heightmap' takes a file (type is {kind!r})")
    return ScenarioSeabed(**values)


def _load_heightmap(values: dict):
    from sonarsim.world.heightmap import load_heightmap

    return load_heightmap(values["file"], values.get("origin_xy_m"), values["height_offset_m"])


def _target(data: dict, index: int, base: Path, source: str) -> ScenarioTarget:
    from sonarsim.world.targets import check_dims, mesh_file_extents_m

    where = f"$.targets[{index}]"
    common = dict(position_xy_m=tuple(float(v) for v in data["position_xy_m"]),
                  **{k: float(data[k]) for k in ("yaw_deg", "pitch_deg", "roll_deg", "burial_m") if k in data})
    if "material" in data:
        common["material"] = data["material"]
    if "mesh" in data:
        mesh = _resolve(base, data["mesh"], source, f"{where}.mesh", "mesh file")
        extent = _in_context(source, f"{where}.mesh", lambda: mesh_file_extents_m(mesh))
        dims = tuple(e * float(data.get("scale", 1.0)) for e in extent)
        return ScenarioTarget(class_name=data.get("class", "rock"), dims_m=dims, mesh=mesh, **common)
    if "scale" in data:
        raise ScenarioError(source, f"{where}.scale", "only a mesh target takes a scale")
    dims = tuple(float(v) for v in data["dims_m"])
    _in_context(source, f"{where}.dims_m", lambda: check_dims(data["class"], dims))
    return ScenarioTarget(class_name=data["class"], dims_m=dims, **common)


def _trajectory(data: dict, base: Path, source: str) -> ScenarioTrajectory:
    values = {k: v for k, v in data.items() if k not in ("lines", "plan", "oid_headings_deg")}
    if "oid_headings_deg" in data:
        values["oid_headings_deg"] = tuple(float(v) for v in data["oid_headings_deg"])
    if "lines" in data:
        values["lines"] = tuple((tuple(map(float, l["start_xy_m"])), tuple(map(float, l["end_xy_m"]))) for l in data["lines"])
        for i, (a, b) in enumerate(values["lines"]):
            if a == b:
                raise ScenarioError(source, f"$.trajectory.lines[{i}]", "start_xy_m and end_xy_m are the same point")
    if "plan" in data:
        values["plan"] = _resolve(base, data["plan"], source, "$.trajectory.plan", "plan file")
    return ScenarioTrajectory(**values)


def _check_meaning(scenario: Scenario) -> None:
    """What the schema cannot say: the burial below the target's height, the sensor reaching the
    OID window, the OID patch beside its pass, distinct targets."""
    from sonarsim.world.poses import posed_height_m

    source, traj = scenario.source, scenario.trajectory
    if traj.patch_size_m / 2 >= traj.closest_range_m:
        raise ScenarioError(source, "$.trajectory.patch_size_m", f"must be < 2 * closest_range_m ({2 * traj.closest_range_m:g})")
    far_slant = math.hypot(traj.closest_range_m + traj.patch_size_m / 2, traj.altitude_m)
    if scenario.sensor.range_m < far_slant:
        raise ScenarioError(source, "$.sensor.range_m", f"{scenario.sensor.range_m:g} m does not reach the OID view's far "
                            f"edge ({far_slant:.2f} m slant): lower trajectory.closest_range_m or lengthen the range")
    for i, t in enumerate(scenario.targets):
        height = posed_height_m(t.class_name, t.dims_m, math.radians(t.roll_deg), math.radians(t.pitch_deg), 0, t.mesh)
        if t.burial_m >= height:
            raise ScenarioError(source, f"$.targets[{i}].burial_m", f"{t.burial_m:g} m buries the whole target "
                                f"(height {height:.3g} m in its pose); give less than its height")
        if max(t.dims_m) >= 0.9 * traj.altitude_m:
            raise ScenarioError(source, f"$.targets[{i}].dims_m", f"a {max(t.dims_m):g} m target reaches the OID passes' "
                                f"altitude {traj.altitude_m:g} m; raise trajectory.altitude_m")
