"""The heightfield walk (``_heightfield``) meets what the merged BVH meets, and renders the same views."""

import math

import numpy as np
import pytest
import warp as wp

from sonarsim.physics import _heightfield
from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.oid.render import SideScanRenderer
from sonarsim.world.scene import DIFFICULTIES, SceneSpec, sample_scene
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import TerrainSpec


@wp.kernel(enable_backward=False)
def _cast_both(mesh: wp.uint64, hf: _heightfield.Heightfield, bvh: _heightfield.Heightfield, scene: wp.array(dtype=int),
               origin: wp.array(dtype=wp.vec3), direction: wp.array(dtype=wp.vec3),
               out_t: wp.array2d(dtype=float), out_face: wp.array2d(dtype=int), out_cos: wp.array2d(dtype=float)):
    i = wp.tid()
    for which in range(2):
        terrain = bvh
        if which == 1:
            terrain = hf
        hit = _heightfield.scene_query(mesh, terrain, scene[i], origin[i], direction[i], 30.0)
        if hit.result:
            out_t[which, i] = hit.t
            out_face[which, i] = hit.face
            out_cos[which, i] = wp.abs(wp.dot(hit.normal, direction[i]))


def sonar_rays(count: int, rng: np.random.Generator, azimuth_deg=None):
    """Rays from 3 m above z = 0 and 8 to 14 m away, each aimed at a point of z = 0 within 1.6 m of the centre."""
    azimuth = np.radians(rng.uniform(0, 360, count) if azimuth_deg is None else np.full(count, azimuth_deg))
    ground = rng.uniform(8.0, 14.0, count)
    aim = np.column_stack([rng.uniform(-1.6, 1.6, (count, 2)), np.zeros(count)])
    origin = aim + np.column_stack([-ground * np.cos(azimuth), -ground * np.sin(azimuth), np.full(count, 3.0)])
    direction = (aim - origin) / np.linalg.norm(aim - origin, axis=1, keepdims=True)
    return origin.astype(np.float32), direction.astype(np.float32)


def cast_both(scenes, scene, origin, direction, device="cpu"):
    """(t, face, |cos incidence|) [2, ray] through the BVH (row 0) and the heightfield (row 1); t -1 for a miss."""
    n = len(origin)
    t = wp.full((2, n), -1.0, dtype=float, device=device)
    face = wp.full((2, n), -1, dtype=int, device=device)
    cos = wp.zeros((2, n), dtype=float, device=device)
    wp.launch(_cast_both, dim=n, inputs=[scenes.mesh.id, scenes.heightfield, _heightfield.disabled(),
                                         wp.array(scene, dtype=int, device=device), wp.array(origin, dtype=wp.vec3, device=device),
                                         wp.array(direction, dtype=wp.vec3, device=device)], outputs=[t, face, cos], device=device)
    return t.numpy(), face.numpy(), cos.numpy()


def test_heightfield_meets_what_the_bvh_meets(device):
    """Rough seabeds of every type with their targets: the same hit or miss for every ray, the same
    face for all but edge-grazing rays, and the same distance and incidence within float rounding."""
    rng = np.random.default_rng(5)
    specs = [sample_scene(rng, name, ranges=DIFFICULTIES["physical"].scene) for name in ("cylinder", "cone", "block", "rock")]
    cfg = SonarConfig.physical()
    scenes = SideScanRenderer(cfg, device=device, terrain_query="heightfield").build_scenes(specs)
    n = 40000
    origin, direction = sonar_rays(n, rng)
    scene = rng.integers(0, len(specs), n)
    t, face, cos = cast_both(scenes, scene, origin, direction, device)
    hit = t >= 0
    assert hit[0].mean() > 0.99  # the rays are aimed inside the grid
    assert np.array_equal(hit[0], hit[1])
    on_target = face >= scenes.terrain_face_count
    assert on_target[0].sum() > 200 and np.array_equal(on_target[0], on_target[1])
    both = hit[0]
    assert (face[0] == face[1])[both].mean() > 0.999
    assert np.abs(t[0] - t[1])[both].max() < 2e-3
    same = both & (face[0] == face[1])
    assert np.abs(cos[0] - cos[1])[same].max() < 1e-4


@pytest.mark.parametrize("azimuth_deg", [0.0, 90.0, 180.0, 270.0])
def test_flat_seabed_hit_is_analytic_even_along_a_grid_axis(azimuth_deg):
    """Rays along a grid axis (a zero direction component) end where the plane z = 0 says."""
    spec = SceneSpec(target=TargetSpec("block", (0.05, 0.05, 0.02)), terrain=TerrainSpec(kind="perlin", amplitude_m=0.0),
                     mu_target=1.0, mu_seabed=0.5)
    scenes = SideScanRenderer(SonarConfig.physical(), device="cpu", terrain_query="heightfield").build_scenes([spec])
    rng = np.random.default_rng(1)
    origin, direction = sonar_rays(500, rng, azimuth_deg=azimuth_deg)
    direction[:, 1 if azimuth_deg in (0.0, 180.0) else 0] = 0.0
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    t, face, cos = cast_both(scenes, np.zeros(500, int), origin, direction)
    expected = origin[:, 2] / -direction[:, 2]
    ground = (face[1] >= 0) & (face[1] < scenes.terrain_face_count)
    assert ground.mean() > 0.95
    np.testing.assert_allclose(t[1][ground], expected[ground], rtol=1e-5)
    np.testing.assert_allclose(cos[1][ground], -direction[ground, 2], atol=1e-5)


def test_physical_views_agree_between_the_queries(device):
    """A physical render through either query: the same labels and, up to rounding, the same images."""
    rng = np.random.default_rng(2)
    specs = [sample_scene(rng, name, ranges=DIFFICULTIES["physical"].scene) for name in ("cylinder", "rock")]
    cfg = SonarConfig.physical(image_size=48)
    views = {}
    for query in ("bvh", "heightfield"):
        renderer = SideScanRenderer(cfg, device=device, terrain_query=query)
        out = renderer.render(renderer.build_scenes(specs), scene_index=[0, 0, 1, 1],
                              heading_rad=[0.0, math.pi / 3, 0.0, math.pi], seeds=[1, 2, 3, 4])
        views[query] = out.numpy()
    (a, la), (b, lb) = views["bvh"], views["heightfield"]
    assert (la == lb).mean() > 0.999
    assert np.abs(a - b).sum() / np.abs(a).sum() < 1e-3


def test_the_merged_bvh_is_built_only_when_asked_for(device):
    """With the heightfield query the kernels never read the merged BVH: a render leaves it unbuilt
    and gives the same bytes as a render after it was built; built on demand, it holds every
    terrain face before the targets' (the count the batch records) and the triangles it states."""
    rng = np.random.default_rng(4)
    specs = [sample_scene(rng, name, ranges=DIFFICULTIES["physical"].scene) for name in ("cone", "block", "rock")]
    renderer = SideScanRenderer(SonarConfig.physical(image_size=32), device=device, terrain_query="heightfield")
    scenes = renderer.build_scenes(specs)
    views = dict(scene_index=[0, 1, 2], heading_rad=[0.0, 1.0, 2.0], seeds=[1, 2, 3])
    before = renderer.render(scenes, **views).numpy()
    assert scenes.merged_mesh is None and scenes.scene_mesh_id == 0
    mesh = scenes.mesh
    groups = mesh.groups.numpy()
    assert len(groups) == scenes.triangle_count
    assert np.array_equal(np.unique(groups[:scenes.terrain_face_count]), np.arange(3))
    assert np.array_equal(np.unique(groups[scenes.terrain_face_count:]), np.arange(3))
    assert scenes.scene_mesh_id == mesh.id != 0
    after = renderer.render(scenes, **views).numpy()
    assert all(np.array_equal(x, y) for x, y in zip(before, after))
    bvh = SideScanRenderer(SonarConfig.physical(image_size=32), device=device, terrain_query="bvh").build_scenes(specs)
    assert bvh.merged_mesh is not None and bvh.triangle_count == scenes.triangle_count


def test_defaults_and_refusals(device):
    assert SideScanRenderer(SonarConfig.physical(), device=device).terrain_query == "heightfield"
    assert SideScanRenderer(SonarConfig(), device=device).terrain_query == "bvh"  # legacy stores keep their bytes
    with pytest.raises(ConfigError, match="physical model"):
        SideScanRenderer(SonarConfig(), device="cpu", terrain_query="heightfield")
    with pytest.raises(ConfigError, match="'bvh' or 'heightfield'"):
        SideScanRenderer(SonarConfig.physical(), device="cpu", terrain_query="kd-tree")


def test_a_store_records_its_terrain_query_and_verify_honours_it(tmp_path):
    """A physical store made on the CPU records the grid walk and verifies byte for byte; one whose
    runs say the BVH made it (as before the walk existed) is compared with a tolerance, and passes."""
    import zarr

    from sonarsim import DatasetConfig, generate_dataset
    from sonarsim.core.device import run_arithmetic
    from sonarsim.dataset.verify import verify_dataset

    config = DatasetConfig(target_count=2, view_count=2, seed=4,
                           sonar=SonarConfig.physical(image_size=32, rays_per_bin=1, along_track_rays=1),
                           scene=DIFFICULTIES["physical"].scene)
    store = tmp_path / "ds"
    generate_dataset(config, store, device="cpu")
    group = zarr.open_group(str(store), mode="r+")
    runs = group.attrs["runs"]
    assert runs[-1]["terrain_query"] == "heightfield" and run_arithmetic(runs[-1]) == "cpu heightfield"
    report = verify_dataset(store, samples=1, device="cpu")
    assert report.ok and "identical bytes" in report.checks[-1].summary, report.format()
    del runs[-1]["terrain_query"]
    group.attrs["runs"] = runs
    report = verify_dataset(store, samples=1, device="cpu")
    assert report.ok and "compared with a tolerance" in report.checks[-1].summary, report.format()
