"""3-D resting poses of targets on the seabed, and the paper's authors' pose convention.

'resting' (what lies on a real seabed, every pose with a uniform yaw):

- cylinder: on its side (3 in 4), rolled about its axis, or nose-down (1 in 4): its axis pitched
  25 to 60 deg and its lower end buried, 20 to 50 % of the posed height;
- cone: upright (3 in 5) or tipped onto its side (apex and a base rim point on the seabed: the
  axis pitched by 90 deg plus the half-angle, so that it points down towards the apex);
- block: on any of its three face pairs (a roll or pitch of 90 deg);
- pyramid: on its base (3 in 5) or on a side face (pitched by 180 deg minus atan(2 H / L));
- rock: a uniformly random orientation.

Every pose but the nose-down cylinder adds the class's small tilt (``ClassShape.tilt_range_deg``
times ``tilt_scale``), for a seabed that is never quite level, and sinks by ``burial_fraction``
of the posed height. Tipped cones, side-lying pyramids and nose-down cylinders break the
180-degree mirror symmetry of the upright shapes, so opposite views differ.

'authors': the roll, pitch and yaw Euler angles are uniform in +-90 deg and the target is scaled
so that its largest dimension is 0.5 m, the convention of the paper's published code.
"""

from __future__ import annotations

import math

import numpy as np

from sonarsim.core.errors import ConfigError
from sonarsim.world.targets import CLASS_SHAPES, TargetSpec, _body_mesh, check_dims, sample_target, spread_range

NOSE_DOWN_PITCH_DEG = (25.0, 60.0)
"""Pitch of a nose-down cylinder's axis [deg]."""
NOSE_DOWN_BURIAL_FRACTION = (0.2, 0.5)
"""Burial of a nose-down cylinder, as a fraction of its posed height."""
AUTHORS_LARGEST_DIMENSION_M = 0.5
"""The authors' convention scales every target so that its largest dimension is this [m]."""


def _resting_angles(rng: np.random.Generator, class_name: str, dims, tilt_rad: float) -> tuple[float, float, bool]:
    """(roll, pitch, nose_down) of a resting pose; ``tilt_rad`` is the small seabed tilt to add."""
    u = rng.random()
    sign = 1.0 if rng.random() < 0.5 else -1.0
    if class_name == "cylinder":
        if u < 0.25:
            return 0.0, sign * math.radians(rng.uniform(*NOSE_DOWN_PITCH_DEG)), True
        return rng.uniform(0.0, 2 * math.pi), tilt_rad, False
    if class_name == "cone":
        if u < 0.4:
            half_angle = math.atan(dims[0] / 2 / dims[1])
            return 0.0, sign * (math.pi / 2 + half_angle) + tilt_rad, False
        return 0.0, tilt_rad, False
    if class_name == "block":
        face = int(u * 3)
        if face == 1:
            return sign * math.pi / 2, tilt_rad, False  # on a length x height face
        if face == 2:
            return 0.0, sign * math.pi / 2 + tilt_rad, False  # on a width x height face
        return 0.0, tilt_rad, False
    if class_name == "pyramid":
        if u < 0.4:
            if rng.random() < 0.5:  # the face over a base edge of length W (normal in x-z)
                return 0.0, sign * (math.pi - math.atan(2 * dims[2] / dims[0])), False
            return sign * (math.pi + math.atan(2 * dims[2] / dims[1])), 0.0, False
        return 0.0, tilt_rad, False
    # rock: uniform orientation (with the uniform yaw: roll uniform, pitch asin-uniform)
    return rng.uniform(-math.pi, math.pi), math.asin(rng.uniform(-1.0, 1.0)), False


def posed_height_m(class_name: str, dims_m, roll_rad: float, tilt_rad: float, shape_seed: int, mesh_file: str = "") -> float:
    """Vertical extent of a target in a pose (yaw does not change it) [m]."""
    spec = TargetSpec(class_name, tuple(dims_m), tilt_rad=tilt_rad, roll_rad=roll_rad, shape_seed=shape_seed, mesh_file=mesh_file)
    points, _ = _body_mesh(spec)
    ct, st, cr, sr = math.cos(tilt_rad), math.sin(tilt_rad), math.cos(roll_rad), math.sin(roll_rad)
    # z row of pitch @ roll
    z = -st * points[:, 0] + ct * sr * points[:, 1] + ct * cr * points[:, 2]
    return float(z.max() - z.min())


def sample_posed_target(rng: np.random.Generator, class_name: str, pose_model: str, *, dims_m=None, yaw_rad=None,
                        size_spread: float = 1.0, tilt_scale: float = 1.0, burial_fraction=(0.0, 0.4)) -> TargetSpec:
    """Draw a target of a class with a 'resting' or 'authors' pose (see the module docstring)."""
    if class_name not in CLASS_SHAPES:
        raise ConfigError(f"unknown target {class_name!r}; choose one of {', '.join(CLASS_SHAPES)}")
    if pose_model not in ("resting", "authors"):
        raise ConfigError(f"pose model must be legacy, resting or authors (got {pose_model!r})")
    shape = CLASS_SHAPES[class_name]
    drawn = tuple(float(rng.uniform(*spread_range(lo, hi, size_spread))) for lo, hi in shape.dim_ranges_m)
    dims = tuple(float(d) for d in dims_m) if dims_m is not None else drawn
    check_dims(class_name, dims)
    shape_seed = int(rng.integers(0, 2**31 - 1))
    burial = float(rng.uniform(*burial_fraction))
    if pose_model == "authors":
        roll, tilt, yaw = (math.radians(a) for a in rng.uniform(-90.0, 90.0, size=3))
        if dims_m is None:
            dims = tuple(d * AUTHORS_LARGEST_DIMENSION_M / max(dims) for d in dims)
    else:
        yaw = float(rng.uniform(0.0, 2 * math.pi))
        tilt_range = math.radians(shape.tilt_range_deg * tilt_scale)
        roll, tilt, nose_down = _resting_angles(rng, class_name, dims, float(rng.uniform(-tilt_range, tilt_range)))
        if nose_down:
            burial = float(rng.uniform(*NOSE_DOWN_BURIAL_FRACTION))
    height = posed_height_m(class_name, dims, roll, tilt, shape_seed)
    return TargetSpec(class_name=class_name, dims_m=dims, yaw_rad=float(yaw) if yaw_rad is None else float(yaw_rad),
                      tilt_rad=float(tilt), roll_rad=float(roll), burial_m=burial * height, shape_seed=shape_seed)


def sample_target_with_pose(rng: np.random.Generator, class_name: str, pose_model: str = "legacy", **draw) -> TargetSpec:
    """Draw a target under a pose model: 'legacy' (``targets.sample_target``: yaw and a small tilt),
    'resting' or 'authors' (:func:`sample_posed_target`). ``draw`` holds the other keyword arguments
    of those functions (dims_m, yaw_rad, size_spread, tilt_scale, burial_fraction)."""
    if pose_model == "legacy":
        return sample_target(rng, class_name, **draw)
    return sample_posed_target(rng, class_name, pose_model, **draw)
