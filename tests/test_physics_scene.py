"""Physical model scenes: resting poses on a stable face, the authors' pose convention, seabed types
and per-scene materials."""

import math

import numpy as np
import pytest

from sonarsim.world.poses import (
    AUTHORS_LARGEST_DIMENSION_M, NOSE_DOWN_BURIAL_FRACTION, posed_height_m, sample_target_with_pose,
)
from sonarsim.world.scene import DIFFICULTIES, SceneRanges, sample_scene
from sonarsim.world.targets import target_mesh
from sonarsim.world.terrain import RIPPLE_HEIGHT_RANGE_M, RIPPLE_WAVELENGTH_RANGE_M, SEABED_TYPES, sample_seabed


def resting(class_name, seed, **ranges):
    settings = dict(tilt_scale=0.0, burial_fraction=(0.0, 0.0))
    settings.update(ranges)
    return sample_target_with_pose(np.random.default_rng(seed), class_name, "resting", **settings)


def lowest_vertices(spec, tolerance_m=1e-4) -> int:
    points, _ = target_mesh(spec)
    return int((points[:, 2] < points[:, 2].min() + tolerance_m).sum())


@pytest.mark.parametrize("class_name, on_face", [("block", 4), ("pyramid", 3)])
def test_blocks_and_pyramids_rest_on_a_face(class_name, on_face):
    """With no seabed tilt every drawn pose puts a whole face on the seabed (4 corners of a block face,
    3 of a pyramid's side face or 4 of its base), and several different faces occur."""
    heights = set()
    for seed in range(40):
        spec = resting(class_name, seed)
        assert lowest_vertices(spec) >= on_face, (seed, spec)
        points, _ = target_mesh(spec)
        heights.add(round(float(np.ptp(points[:, 2])) / max(spec.dims_m), 2))
    assert len(heights) >= 3 if class_name == "block" else len(heights) >= 2


def test_cones_stand_or_lie_on_their_slant_line():
    """A cone stands on its base or lies with apex and a rim point on the seabed; both occur."""
    upright = tipped = 0
    for seed in range(40):
        spec = resting("cone", seed)
        points, _ = target_mesh(spec)
        low = points[:, 2] < points[:, 2].min() + 2e-3
        if abs(spec.tilt_rad) < 1e-9:
            upright += 1
            assert low.sum() >= 8  # the base rim
        else:
            tipped += 1
            half_angle = math.atan(spec.dims_m[0] / 2 / spec.dims_m[1])
            assert abs(abs(spec.tilt_rad) - (math.pi / 2 + half_angle)) < 1e-9
            xy = points[low][:, :2]
            span = np.linalg.norm(xy[:, None] - xy[None], axis=-1).max()  # apex to rim along the slant line
            assert span == pytest.approx(math.hypot(spec.dims_m[0] / 2, spec.dims_m[1]), rel=0.02)
    assert upright > 5 and tipped > 5


def test_nose_down_cylinders_are_steep_and_partly_buried():
    """About one cylinder in four stands nose-down, pitched 25 to 60 deg and buried 20 to 50 % of its
    posed height; the rest lie on their side."""
    nose_down = 0
    for seed in range(80):
        spec = resting("cylinder", seed)
        if abs(spec.tilt_rad) > math.radians(20):
            nose_down += 1
            assert math.radians(25) <= abs(spec.tilt_rad) <= math.radians(60)
            height = posed_height_m("cylinder", spec.dims_m, spec.roll_rad, spec.tilt_rad, spec.shape_seed)
            lo, hi = NOSE_DOWN_BURIAL_FRACTION
            assert lo * height - 1e-9 <= spec.burial_m <= hi * height + 1e-9
    assert 10 <= nose_down <= 30


def test_authors_convention():
    """The authors' poses: roll, pitch and yaw within +-90 deg, the largest dimension 0.5 m."""
    for seed in range(20):
        spec = sample_target_with_pose(np.random.default_rng(seed), "block", "authors")
        assert max(spec.dims_m) == pytest.approx(AUTHORS_LARGEST_DIMENSION_M)
        for angle in (spec.roll_rad, spec.tilt_rad, spec.yaw_rad):
            assert abs(angle) <= math.pi / 2


def test_seabed_types_and_ripples():
    """Every seabed type occurs near its share; ripples stay in their documented ranges; gravel has stones."""
    rng = np.random.default_rng(0)
    seabeds = [sample_seabed(rng) for _ in range(600)]
    names = [s.seabed_type for s in seabeds]
    for name, (_, share) in SEABED_TYPES.items():
        assert abs(names.count(name) / len(names) - share) < 0.06, name
    for s in seabeds:
        has_ripples = s.seabed_type == "rippled_sand"
        assert (s.ripple_height_m > 0) == has_ripples and (s.stone_height_m > 0) == (s.seabed_type == "gravel")
        if has_ripples:
            assert RIPPLE_WAVELENGTH_RANGE_M[0] <= s.ripple_wavelength_m <= RIPPLE_WAVELENGTH_RANGE_M[1]
            assert RIPPLE_HEIGHT_RANGE_M[0] <= s.ripple_height_m <= RIPPLE_HEIGHT_RANGE_M[1]
            assert 0 <= s.ripple_direction_rad < math.pi


def test_physical_materials_per_class():
    """Under the physical preset rocks are diffuse (no lobe) and man-made targets have a specular lobe."""
    ranges = DIFFICULTIES["physical"].scene
    rng = np.random.default_rng(1)
    for class_name in ("cylinder", "cone", "block", "pyramid", "rock"):
        scene = sample_scene(rng, class_name, ranges=ranges)
        assert (scene.specular > 0) == (class_name != "rock"), class_name
    legacy = sample_scene(np.random.default_rng(1), "cylinder", ranges=SceneRanges())
    assert legacy.specular == 0 and legacy.target_material == "" and legacy.terrain.seabed_type == ""


def test_physical_scene_metadata_names_material_and_seabed():
    """The metadata helper gives indices into MATERIALS and SEABED_TYPES, -1 under the legacy models."""
    from sonarsim.physics.materials import MATERIALS
    from sonarsim.world.scene import physical_scene_metadata

    scene = sample_scene(np.random.default_rng(3), "cylinder", ranges=DIFFICULTIES["physical"].scene)
    meta = physical_scene_metadata(scene)
    assert list(MATERIALS)[int(meta["target_material"])] == scene.target_material
    assert list(SEABED_TYPES)[int(meta["seabed_type"])] == scene.terrain.seabed_type
    assert meta["roll_deg"] == pytest.approx(math.degrees(scene.target.roll_rad))
    legacy = physical_scene_metadata(sample_scene(np.random.default_rng(3), "cylinder"))
    assert legacy["target_material"] == -1 and legacy["seabed_type"] == -1 and legacy["specular"] == 0
