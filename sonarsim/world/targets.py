"""Target meshes for the five classes: cylinder, cone, block, pyramid and procedural rocks.

Each class has documented dimensions (metres, ``TargetSpec.dims_m``) and randomisation ranges.
Meshes are built from unit templates (made once) scaled, tilted, yawed and set on the seabed, so
building thousands of targets for a dataset batch costs milliseconds.

Body frame: x is the long axis, z up. Roll rotates about the body x axis, then tilt about the body
y axis (a pitch: one end of a cylinder lifts), then yaw about the vertical; the lowest point rests
on the seabed height under the target, then the target sinks by ``burial_m``.

Pose models (``POSE_MODELS``, ``SceneRanges.pose_model``): 'legacy' draws a yaw and a small tilt;
'resting' draws a 3-D resting pose (``poses.py``); 'authors' draws the paper's authors' convention.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.core.errors import ConfigError

CLASS_NAMES = ("cylinder", "cone", "block", "pyramid", "rock")
"""Class index -> name; the index is the dataset's class label."""


@dataclass(frozen=True)
class ClassShape:
    """Dimensions and randomisation ranges of one target class."""

    dim_names: tuple[str, ...]
    """Names of the dimensions given with --dims, in order [m]."""
    dim_ranges_m: tuple[tuple[float, float], ...]
    """Uniform range of each dimension when it is drawn at random [m]."""
    tilt_range_deg: float
    """Tilt is drawn uniformly in [-tilt_range_deg, +tilt_range_deg]."""
    material: str
    """Key into ``Materials``: 'target' or 'rock'."""


# Ranges overlap between classes on purpose (similar volumes, heights and lengths), so that a
# single view is ambiguous; volumes mostly span the 0.02 / 0.035 / 0.05 m^3 bins of IMVP.
CLASS_SHAPES: dict[str, ClassShape] = {
    "cylinder": ClassShape(("length", "diameter"), ((0.5, 1.0), (0.22, 0.36)), 10.0, "target"),
    "cone": ClassShape(("base_diameter", "height"), ((0.35, 0.65), (0.25, 0.5)), 8.0, "target"),
    "block": ClassShape(("length", "width", "height"), ((0.35, 0.75), (0.25, 0.5), (0.18, 0.4)), 10.0, "target"),
    "pyramid": ClassShape(("base_length", "base_width", "height"), ((0.4, 0.8), (0.4, 0.8), (0.25, 0.5)), 8.0, "target"),
    "rock": ClassShape(("length", "width", "height"), ((0.3, 1.0), (0.25, 0.7), (0.18, 0.5)), 15.0, "rock"),
}

POSE_MODELS = ("legacy", "resting", "authors")
"""How a target's pose is drawn (``sample_target``)."""

BURIAL_FRACTION_RANGE = (0.0, 0.4)
"""Random burial, as a fraction of the target's height."""
MAX_ANGLE_RAD = math.radians(360.0)
"""Largest magnitude of a pose angle: one turn either way holds every pose, and a larger value (a
plan file's 1e300, degrees where radians belong) is refused, never wrapped."""


@dataclass(frozen=True)
class TargetSpec:
    """One target: class, size and pose."""

    class_name: str
    """One of CLASS_NAMES."""
    dims_m: tuple[float, ...]
    """Dimensions in the order of ``CLASS_SHAPES[class_name].dim_names`` [m]."""
    yaw_rad: float = 0.0
    """Heading of the body x axis, counter-clockwise from the scene's +x [rad]."""
    tilt_rad: float = 0.0
    """Pitch about the body y axis [rad]."""
    roll_rad: float = 0.0
    """Roll about the body x axis, applied before the pitch [rad] (resting poses)."""
    burial_m: float = 0.0
    """Depth by which the target sinks below its resting height [m]."""
    shape_seed: int = 0
    """Seed of the procedural rock shape (unused by other classes)."""
    mesh_file: str = ""
    """A user's mesh (OBJ, STL or PLY, read by trimesh) in place of the class's shape; then
    ``dims_m`` is its (length, width, height) bounding box in the body frame [m] and ``class_name``
    only its label. '' (default): the class's own shape."""

    def __post_init__(self) -> None:
        if self.mesh_file:
            check_mesh_dims(self.class_name, self.dims_m)
        else:
            check_dims(self.class_name, self.dims_m)
        for name in ("yaw_rad", "tilt_rad", "roll_rad", "burial_m"):
            if not math.isfinite(getattr(self, name)):
                raise ConfigError(f"{name} must be finite (got {getattr(self, name)!r})")
        for name in ("yaw_rad", "tilt_rad", "roll_rad"):
            if abs(getattr(self, name)) > MAX_ANGLE_RAD:
                raise ConfigError(f"{name} must be within one turn, -2 pi to 2 pi (got {getattr(self, name)!r})")
        if self.burial_m < 0:
            raise ConfigError(f"burial_m must be >= 0 (got {self.burial_m})")

    @property
    def class_index(self) -> int:
        return CLASS_NAMES.index(self.class_name)

    @property
    def volume_m3(self) -> float:
        """Volume of the whole target (buried part included) [m^3]."""
        return target_volume_m3(self)


def check_dims(class_name: str, dims_m) -> None:
    """Raise ConfigError unless ``dims_m`` fits the class: right count, finite and > 0."""
    if class_name not in CLASS_SHAPES:
        raise ConfigError(f"unknown target {class_name!r}; choose one of {', '.join(CLASS_NAMES)}")
    names = CLASS_SHAPES[class_name].dim_names
    if len(dims_m) != len(names):
        raise ConfigError(
            f"{class_name} takes {len(names)} dimensions ({' '.join(names)}, metres), got {len(dims_m)}"
        )
    for name, value in zip(names, dims_m):
        if not (math.isfinite(value) and value > 0):
            raise ConfigError(f"{class_name} {name} must be a finite number > 0 m (got {value!r})")


def check_mesh_dims(class_name: str, dims_m) -> None:
    """Raise ConfigError unless a mesh target's label is a class and its bounding box three sizes > 0 m."""
    if class_name not in CLASS_SHAPES:
        raise ConfigError(f"unknown target label {class_name!r}; choose one of {', '.join(CLASS_NAMES)}")
    if len(dims_m) != 3 or not all(math.isfinite(v) and v > 0 for v in dims_m):
        raise ConfigError(f"a mesh target's dims_m is its bounding box, three sizes > 0 m (got {tuple(dims_m)!r})")


def target_to_dict(spec: TargetSpec) -> dict:
    """Plain-JSON fields of a target; ``mesh_file`` only where one is used (so the metadata of the
    classes' own shapes reads as it did before meshes could be loaded)."""
    import dataclasses

    out = dataclasses.asdict(spec)
    if not spec.mesh_file:
        del out["mesh_file"]
    return out


@functools.lru_cache(maxsize=16)
def load_mesh_file(path: str) -> tuple[np.ndarray, np.ndarray]:
    """A user's mesh file as (points float64 [P, 3], faces int32 [F, 3]), outward-wound.

    Raises:
        ConfigError: the file is missing, unreadable, or holds no triangles.
    """
    import trimesh

    try:
        mesh = trimesh.load(path, force="mesh")
    except FileNotFoundError:
        raise ConfigError(f"mesh file {path}: no such file") from None
    except Exception as exc:  # trimesh raises many kinds for a bad file
        raise ConfigError(f"mesh file {path}: not a readable OBJ/STL/PLY mesh ({type(exc).__name__}: {exc})") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ConfigError(f"mesh file {path}: holds no triangles")
    mesh.fix_normals()
    points, faces = np.array(mesh.vertices, dtype=np.float64), np.array(mesh.faces, dtype=np.int32)
    points.setflags(write=False)  # shared by every caller through the cache
    faces.setflags(write=False)
    return points, faces


def mesh_file_extents_m(path: str) -> tuple[float, float, float]:
    """Bounding-box size (x, y, z) of a mesh file in its own units [m]."""
    points, _ = load_mesh_file(path)
    extent = points.max(axis=0) - points.min(axis=0)
    if not np.all(extent > 0):
        raise ConfigError(f"mesh file {path}: is flat (bounding box {tuple(float(e) for e in extent)})")
    return tuple(float(e) for e in extent)


def dims_help() -> str:
    """One line per class describing --dims."""
    return "; ".join(f"{c}: {' '.join(s.dim_names)}" for c, s in CLASS_SHAPES.items())


def spread_range(lo: float, hi: float, spread: float) -> tuple[float, float]:
    """[lo, hi] widened (spread > 1) or narrowed (spread < 1) about its centre; spread 1 keeps it exactly."""
    if spread == 1.0:
        return lo, hi
    centre, half = 0.5 * (lo + hi), 0.5 * (hi - lo) * spread
    return centre - half, centre + half


def sample_target(
    rng: np.random.Generator,
    class_name: str,
    *,
    dims_m=None,
    yaw_rad=None,
    size_spread: float = 1.0,
    tilt_scale: float = 1.0,
    burial_fraction=BURIAL_FRACTION_RANGE,
) -> TargetSpec:
    """Draw a target of a class with random size (unless given), yaw (unless given), tilt and burial.

    Args:
        rng: the only source of randomness (the same draws whatever the ranges).
        class_name: one of CLASS_NAMES.
        dims_m: explicit dimensions, else drawn from the class's ranges [m].
        yaw_rad: explicit heading, else uniform [rad].
        size_spread: the class's dimension ranges widened about their centres by this factor.
        tilt_scale: the class's tilt range times this factor.
        burial_fraction: (min, max) burial as a fraction of the target's height.

    The legacy pose (yaw and a small tilt); ``poses.sample_target_with_pose`` draws the others.
    """
    if class_name not in CLASS_SHAPES:
        raise ConfigError(f"unknown target {class_name!r}; choose one of {', '.join(CLASS_NAMES)}")
    shape = CLASS_SHAPES[class_name]
    drawn = tuple(float(rng.uniform(*spread_range(lo, hi, size_spread))) for lo, hi in shape.dim_ranges_m)
    yaw_drawn = float(rng.uniform(0.0, 2 * math.pi))
    tilt_range_deg = shape.tilt_range_deg * tilt_scale
    tilt = math.radians(float(rng.uniform(-tilt_range_deg, tilt_range_deg)))
    burial_fraction = float(rng.uniform(*burial_fraction))
    shape_seed = int(rng.integers(0, 2**31 - 1))
    dims = tuple(float(d) for d in dims_m) if dims_m is not None else drawn
    check_dims(class_name, dims)
    return TargetSpec(
        class_name=class_name,
        dims_m=dims,
        yaw_rad=yaw_drawn if yaw_rad is None else float(yaw_rad),
        tilt_rad=tilt,
        burial_m=burial_fraction * target_height_m(class_name, dims),
        shape_seed=shape_seed,
    )


def target_height_m(class_name: str, dims_m) -> float:
    """Height of the untilted target [m] (a mesh target's: ``dims_m[2]``)."""
    if class_name == "cylinder" and len(dims_m) == 2:
        return dims_m[1]
    if class_name == "cone" and len(dims_m) == 2:
        return dims_m[1]
    return dims_m[2]


def target_volume_m3(spec: TargetSpec) -> float:
    """Closed-form volume (mesh volume for rocks) [m^3]."""
    d = spec.dims_m
    if spec.mesh_file:
        points, faces = _body_mesh(spec)
        return mesh_volume_m3(points, faces)
    if spec.class_name == "cylinder":
        return math.pi * (d[1] / 2) ** 2 * d[0]
    if spec.class_name == "cone":
        return math.pi * (d[0] / 2) ** 2 * d[1] / 3
    if spec.class_name == "block":
        return d[0] * d[1] * d[2]
    if spec.class_name == "pyramid":
        return d[0] * d[1] * d[2] / 3
    points, faces = _body_mesh(spec)
    return mesh_volume_m3(points, faces)


def mesh_volume_m3(points: np.ndarray, faces: np.ndarray) -> float:
    """Volume enclosed by a closed, outward-wound triangle mesh (divergence theorem) [m^3]."""
    a, b, c = (points[faces[:, i]].astype(np.float64) for i in range(3))
    return float(abs(np.einsum("ij,ij->i", a, np.cross(b, c)).sum()) / 6.0)


# ---------------------------------------------------------------------------------------------
# Unit templates: points [P, 3] float64, faces [F, 3] int32, outward winding. trimesh makes them
# (``trimesh_template``); the package ships what it made (``TEMPLATES_FILE``, written by
# scripts/make_target_templates.py, checked against trimesh by tests/test_target_templates.py), so
# that drawing and rendering targets does not import trimesh and SciPy (2.5 s of a cold start on a
# GPU host, in every process that draws or renders).

_SECTIONS = 32
TEMPLATES_FILE = Path(__file__).with_name("target_templates.npz")


@functools.lru_cache(maxsize=None)
def _template(class_name: str) -> tuple[np.ndarray, np.ndarray]:
    if class_name not in CLASS_SHAPES:  # pragma: no cover - guarded by check_dims
        raise ConfigError(f"unknown target {class_name!r}")
    with np.load(TEMPLATES_FILE, allow_pickle=False) as shipped:
        points, faces = shipped[f"{class_name}_points"], shipped[f"{class_name}_faces"]
    points.setflags(write=False)  # shared by every caller through the cache
    faces.setflags(write=False)
    return points, faces


def trimesh_template(class_name: str) -> tuple[np.ndarray, np.ndarray]:
    """The unit template of a class as trimesh makes it (what ``TEMPLATES_FILE`` holds)."""
    import trimesh

    if class_name == "cylinder":
        # Unit length along x, unit diameter.
        mesh = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=_SECTIONS)
        mesh.apply_transform(trimesh.transformations.rotation_matrix(math.pi / 2, [0, 1, 0]))
    elif class_name == "cone":
        # Unit base diameter, unit height, base at z = 0.
        mesh = trimesh.creation.cone(radius=0.5, height=1.0, sections=_SECTIONS)
    elif class_name == "block":
        mesh = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    elif class_name == "pyramid":
        points = np.array([[-0.5, -0.5, 0], [0.5, -0.5, 0], [0.5, 0.5, 0], [-0.5, 0.5, 0], [0, 0, 1.0]])
        faces = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
        mesh = trimesh.Trimesh(points, faces, process=False)
    elif class_name == "rock":
        mesh = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    else:  # pragma: no cover - guarded by check_dims
        raise ConfigError(f"unknown target {class_name!r}")
    mesh.fix_normals()
    return np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32)


@functools.lru_cache(maxsize=1024)
def _rock_unit_points(seed: int) -> np.ndarray:
    """A rock of ``seed`` in a unit box centred on the origin (read-only; kept, since a draw asks for
    the same rock's mesh more than once: its resting height, its volume, its scene)."""
    points = _rock_points(_template("rock")[0], seed)
    extent = points.max(axis=0) - points.min(axis=0)
    points = (points - points.min(axis=0) - extent / 2) / extent
    points.flags.writeable = False
    return points


def _rock_points(unit_sphere: np.ndarray, seed: int) -> np.ndarray:
    """Noise-displaced sphere: a sum of random smooth lobes plus a few flat facets."""
    rng = np.random.default_rng(seed)
    radius = np.ones(len(unit_sphere))
    for _ in range(6):  # smooth lobes of random direction and width
        axis = rng.normal(size=3)
        axis /= np.linalg.norm(axis)
        sharpness = rng.uniform(1.5, 5.0)
        radius += rng.uniform(-0.18, 0.25) * np.exp(sharpness * (unit_sphere @ axis - 1.0))
    for _ in range(8):  # fine roughness
        k = rng.normal(size=3) * rng.uniform(3.0, 7.0)
        radius += 0.03 * np.sin(unit_sphere @ k + rng.uniform(0, 2 * math.pi))
    points = unit_sphere * radius[:, None]
    for _ in range(int(rng.integers(2, 5))):  # flat fracture faces: clip to random planes
        normal = rng.normal(size=3)
        normal /= np.linalg.norm(normal)
        offset = rng.uniform(0.6, 0.9)
        height = points @ normal
        excess = np.maximum(height - offset, 0.0)
        points -= excess[:, None] * normal
    return points


def _body_mesh(spec: TargetSpec) -> tuple[np.ndarray, np.ndarray]:
    """Target in its body frame (untilted, unyawed, resting on z = 0): points [P,3], faces [F,3]."""
    d = spec.dims_m
    if spec.mesh_file:  # a user's mesh, centred and scaled to its bounding box dims_m
        points, faces = load_mesh_file(spec.mesh_file)
        extent = points.max(axis=0) - points.min(axis=0)
        points = (points - (points.max(axis=0) + points.min(axis=0)) / 2) / extent * np.asarray(d, dtype=np.float64)
        points[:, 2] -= points[:, 2].min()
        return points, faces
    points, faces = _template(spec.class_name)
    if spec.class_name == "cylinder":
        scale = (d[0], d[1], d[1])
    elif spec.class_name == "cone":
        scale = (d[0], d[0], d[1])
    elif spec.class_name == "rock":
        points = _rock_unit_points(spec.shape_seed)
        scale = d
    else:
        scale = d
    points = points * np.asarray(scale, dtype=np.float64)
    points[:, 2] -= points[:, 2].min()
    return points, faces


def target_mesh(spec: TargetSpec, *, ground_height_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Target placed at the scene origin on a seabed of the given height.

    Args:
        spec: the target.
        ground_height_m: seabed height under the target's centre [m].

    Returns:
        points: float32 [P, 3] in the scene frame [m]; faces: int32 [F, 3].
    """
    points, faces = _body_mesh(spec)
    ct, st = math.cos(spec.tilt_rad), math.sin(spec.tilt_rad)
    cy, sy = math.cos(spec.yaw_rad), math.sin(spec.yaw_rad)
    pitch = np.array([[ct, 0, st], [0, 1, 0], [-st, 0, ct]])
    yaw = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    rotation = yaw @ pitch
    if spec.roll_rad != 0.0:  # resting poses only: the legacy product is left exactly as it was
        cr, sr = math.cos(spec.roll_rad), math.sin(spec.roll_rad)
        rotation = rotation @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    centre = np.array([(points[:, 0].max() + points[:, 0].min()) / 2, (points[:, 1].max() + points[:, 1].min()) / 2, 0])
    points = (points - centre) @ rotation.T
    points[:, 2] += ground_height_m - points[:, 2].min() - spec.burial_m
    return points.astype(np.float32), faces.astype(np.int32)
