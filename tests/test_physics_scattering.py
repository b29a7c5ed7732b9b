"""Physical model: Lambert per unit area on the flat seabed and on tilted facets, specular glints,
diffuse rocks and ripples that light up across their crests."""

import math

import numpy as np
import pytest
import warp as wp

from sonarsim.physics.config import SonarConfig
from sonarsim.physics.motion import PassMotion
from sonarsim.oid.render import SceneBatch, SideScanRenderer
from sonarsim.world.scene import SceneSpec
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import TerrainSpec
from sonarsim.oid.view import image_axes, render_views

MU = 0.5
LABEL_SEABED, LABEL_HIGHLIGHT = 0, 1


def ideal(**changes) -> SonarConfig:
    """The physical model without beam, noise or motion: each pixel is backscatter per flat-seabed area."""
    settings = dict(physics="ideal", image_size=48, rays_per_bin=4, along_track_rays=2, motion=PassMotion())
    settings.update(changes)
    return SonarConfig.physical(**settings)


def facet_batch(renderer: SideScanRenderer, corners: np.ndarray) -> SceneBatch:
    """A scene holding one planar quadrilateral as its (seabed) surface, nothing else."""
    d = renderer.device
    points = wp.array(corners.astype(np.float32), dtype=wp.vec3, device=d)
    mesh = wp.Mesh(points=points, indices=wp.array([0, 1, 2, 0, 2, 3], dtype=int, device=d),
                   groups=wp.array([0, 0], dtype=int, device=d))
    spec = SceneSpec(target=TargetSpec("block", (0.1, 0.1, 0.1)), terrain=TerrainSpec(kind="flat"), mu_target=1.0, mu_seabed=MU)
    z = corners[:, 2]
    one = lambda v: wp.array([v], dtype=float, device=d)  # noqa: E731
    return SceneBatch(specs=[spec], merged_mesh=mesh, terrain_face_count=2, mu_target=one(1.0), mu_seabed=one(MU),
                      texture_seed=wp.array([0], dtype=wp.uint32, device=d), terrain_low_m=np.array([z.min()], np.float32),
                      terrain_high_m=np.array([z.max()], np.float32), target_top_m=np.zeros(1, np.float32),
                      target_radius_m=np.zeros(1, np.float32), ground_height_m=np.zeros(1, np.float32), triangle_count=2,
                      build_timings={}, specular=one(0.0), two_slope2=one(0.02))


def flat_bin_area_m2(cfg: SonarConfig) -> np.ndarray:
    """Flat-seabed area of each slant-range column of one ping [m^2], float64 [cols]."""
    edges = cfg.bin_window_m[0] + np.arange(cfg.image_size + 1) * cfg.bin_size_m
    ground = np.sqrt(edges**2 - cfg.altitude_m**2)
    return np.diff(ground) * cfg.pixel_size_m


@pytest.mark.parametrize("altitude_m, range_m", [(10.0, 4.0), (6.0, 6.0), (3.0, 12.0)], ids=["inc-22", "inc-45", "inc-76"])
def test_flat_seabed_follows_lambert_per_unit_area(device, altitude_m, range_m):
    """A flat seabed reads mu cos^2(incidence) in every column within 5%, from steep to grazing incidence."""
    cfg = ideal(altitude_m=altitude_m, closest_range_m=range_m, patch_size_m=1.5)
    scene = SceneSpec(target=TargetSpec("block", (0.04, 0.04, 0.02)), terrain=TerrainSpec(kind="flat"), mu_target=1.0, mu_seabed=MU)
    (view,) = render_views([scene], [(0, 0.0, 1)], config=cfg, device=device)
    rows = np.abs(view.along_m) > 0.2
    measured = view.image[rows].mean(axis=0)
    expected = MU * (altitude_m / view.range_m) ** 2
    np.testing.assert_allclose(measured, expected, rtol=0.05)


@pytest.mark.parametrize("incidence_deg", [20.0, 35.0, 50.0, 65.0, 80.0])
def test_tilted_facet_follows_lambert_per_unit_area(device, incidence_deg):
    """A planar facet tilted towards the sonar returns the integral of mu cos^2(incidence) over its
    area within 5% (the legacy weight mu cos^2 per ray gives cos^3 and fails this)."""
    cfg = ideal()
    renderer = SideScanRenderer(cfg, device=device)
    h, r = cfg.altitude_m, cfg.closest_range_m
    grazing = math.atan2(h, r)
    tilt = math.radians(90.0 - incidence_deg) - grazing  # facet rises away from the sonar by this
    half_along, half_up = 0.8, 0.3
    up = np.array([0.0, math.cos(tilt), math.sin(tilt)])
    corners = np.array([[-half_along, 0, 0] - half_up * up, [half_along, 0, 0] - half_up * up,
                        [half_along, 0, 0] + half_up * up, [-half_along, 0, 0] + half_up * up]) + [0, 0, 0.4]
    out = renderer.render(facet_batch(renderer, corners), scene_index=[0], heading_rad=[0.0], seeds=[1])
    image = out.image.numpy()[0].astype(np.float64)
    measured = (image * flat_bin_area_m2(cfg)[None, :]).sum()
    # oracle: mu cos^2 over the facet, incidence from the broadside ping of each point
    a, b = np.meshgrid(np.linspace(-half_along, half_along, 201), np.linspace(-half_up, half_up, 201), indexing="ij")
    points = np.stack([a, b * up[1], 0.4 + b * up[2]], axis=-1)
    normal = np.array([0.0, -math.sin(tilt), math.cos(tilt)])
    to_sonar = np.array([0.0, -r, h]) - points * [0, 1, 1]
    cos_inc = (to_sonar @ normal) / np.linalg.norm(to_sonar, axis=-1)
    expected = (MU * cos_inc**2).mean() * (2 * half_along) * (2 * half_up)
    assert measured == pytest.approx(expected, rel=0.05)


def highlight_energy(class_name, dims, yaw_deg, device, **scene):
    """Sum of the image over highlight pixels: a target on a flat seabed, the ideal physical model."""
    target = TargetSpec(class_name, dims, yaw_rad=math.radians(yaw_deg), shape_seed=scene.pop("shape_seed", 0))
    spec = SceneSpec(target=target, terrain=TerrainSpec(kind="flat"), mu_seabed=MU, **scene)
    (view,) = render_views([spec], [(0, 0.0, 1)], config=ideal(image_size=60), device=device)
    return float(view.image[view.labels == LABEL_HIGHLIGHT].sum())


def test_smooth_cylinder_glints_broadside_rock_does_not(device):
    """A steel cylinder's highlight is >= 10 dB stronger broadside than at 45 deg; a rock's (diffuse)
    changes by less than 3 dB."""
    from sonarsim.physics.materials import MATERIALS

    steel = MATERIALS["steel"]
    metal = dict(mu_target=steel.lambert, specular=steel.specular, rms_slope=steel.rms_slope)
    broadside = highlight_energy("cylinder", (0.8, 0.3), 0.0, device, **metal)
    oblique = highlight_energy("cylinder", (0.8, 0.3), 45.0, device, **metal)
    assert 10 * math.log10(broadside / oblique) >= 10.0
    rock = dict(mu_target=MATERIALS["rock"].lambert, shape_seed=11)
    a = highlight_energy("rock", (0.55, 0.45, 0.35), 0.0, device, **rock)
    b = highlight_energy("rock", (0.55, 0.45, 0.35), 45.0, device, **rock)
    assert abs(10 * math.log10(a / b)) < 3.0


def test_ripples_light_up_across_their_crests(device):
    """Rippled sand (6 cm at 0.4 m, steepness 0.15) looked at across its crests: its lit flanks (the
    upper decile of the seabed) are >= 5 dB brighter than looking along them, and its mean >= 2 dB.

    Under Lambert's law the mean gain is bounded by sin(grazing + slope) / sin(grazing) over the
    flanks the rays can reach (the far flanks are in shadow): about 2 to 3 dB at 14 deg grazing.
    """
    levels = {}
    for name, direction_deg in (("across", 90.0), ("along", 0.0)):
        terrain = TerrainSpec(kind="perlin", amplitude_m=0.0, seabed_type="rippled_sand", ripple_height_m=0.06,
                              ripple_wavelength_m=0.4, ripple_direction_rad=math.radians(direction_deg))
        spec = SceneSpec(target=TargetSpec("block", (0.04, 0.04, 0.02)), terrain=terrain, mu_target=1.0, mu_seabed=MU)
        (view,) = render_views([spec], [(0, 0.0, 1)], config=ideal(image_size=40), device=device)
        seabed = view.image[view.labels != LABEL_HIGHLIGHT]
        levels[name] = np.array([np.percentile(seabed, 90), seabed.mean()])
    flanks_db, mean_db = 10 * np.log10(levels["across"] / levels["along"])
    assert flanks_db >= 5.0 and mean_db >= 2.0
