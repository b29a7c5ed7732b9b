"""Physical model: vehicle motion per pass (bounds, its own stream, what it does to the view), the
sonar equation's noise floor, and the shadow length with motion off."""

import dataclasses
import json
import math

import numpy as np
import pytest

from sonarsim import render_views, sample_scene
from sonarsim.physics.config import SonarConfig
from sonarsim.physics.motion import MOTION_FIELDS, PassMotion, draw_pass_motion, pass_motion
from sonarsim.physics.pass_geometry import view_geometry
from sonarsim.world.scene import DIFFICULTIES, SceneRanges, SceneSpec
from sonarsim.physics.sonar_equation import noise_equivalent_sigma_db, noise_floor
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import TerrainSpec
from sonarsim.physics import pass_geometry
from sonarsim.physics._kernels_physical import PING_COLUMNS, VIEW_COLUMNS

MU = 0.5
LABEL_SHADOW = 2


def flat_scene(dims=(0.6, 0.4, 0.25)):
    return SceneSpec(target=TargetSpec("block", dims), terrain=TerrainSpec(kind="flat"), mu_target=1.0, mu_seabed=MU)


def test_motion_stays_within_its_bounds_and_fills_them():
    """500 passes: every constant term within +-bound and reaching 90% of it; amplitudes in [0, bound];
    the wave period inside its range."""
    bounds = PassMotion.documented()
    motion = pass_motion(np.arange(500), bounds)
    limits = {"altitude_error_m": bounds.altitude_error_m, "range_error_m": bounds.range_error_m,
              "roll_rad": math.radians(bounds.roll_deg), "pitch_rad": math.radians(bounds.pitch_deg),
              "crab_rad": math.radians(bounds.crab_deg)}
    for name, limit in limits.items():
        column = motion[:, MOTION_FIELDS.index(name)]
        assert np.abs(column).max() <= limit and np.abs(column).max() >= 0.9 * limit, name
        assert column.min() < 0 < column.max(), name
    for name, limit in (("heave_amplitude_m", bounds.heave_amplitude_m), ("roll_amplitude_rad", math.radians(bounds.roll_amplitude_deg))):
        column = motion[:, MOTION_FIELDS.index(name)]
        assert column.min() >= 0 and column.max() <= limit and column.max() >= 0.9 * limit, name
    period = 2 * math.pi / motion[:, MOTION_FIELDS.index("wave_number_per_m")]
    assert period.min() >= bounds.wave_period_range_m[0] and period.max() <= bounds.wave_period_range_m[1]


def test_motion_is_its_own_stream_and_off_by_default():
    """The same view seed gives the same motion; the default bounds draw nothing (all zero)."""
    bounds = PassMotion.documented()
    assert np.array_equal(draw_pass_motion(42, bounds), draw_pass_motion(42, bounds))
    assert not np.array_equal(draw_pass_motion(42, bounds), draw_pass_motion(43, bounds))
    assert not PassMotion().enabled and not np.any(pass_motion([1, 2, 3], PassMotion()))
    geometry, ping_motion, _ = view_geometry(SonarConfig.physical(), [5, 6])
    assert geometry.shape == (2, VIEW_COLUMNS) and VIEW_COLUMNS == pass_geometry.VIEW_COLUMNS
    assert ping_motion.shape == (2, SonarConfig().image_size, PING_COLUMNS)
    assert np.abs(ping_motion[..., 0]).max() <= PassMotion.documented().heave_amplitude_m + 1e-7


def test_altitude_error_reaches_the_kernel(device):
    """A flat seabed seen from a pass with motion reads mu (h / r)^2 with the pass's own height h and
    window, not the nominal ones."""
    bounds = PassMotion(altitude_error_m=0.5, range_error_m=1.0)
    cfg = SonarConfig.physical(physics="ideal", image_size=40, along_track_rays=2, motion=bounds)
    seed = 3
    geometry, _, motion = view_geometry(cfg, [seed])
    h = cfg.altitude_m + motion[0, 0]
    assert abs(motion[0, 0]) > 0.1  # this seed moves the sonar noticeably
    (view,) = render_views([flat_scene((0.05, 0.05, 0.02))], [(0, 0.0, seed)], config=cfg, device=device)
    slant = geometry[0, 2] + (np.arange(cfg.image_size) + 0.5) * cfg.bin_size_m
    measured = view.image[np.abs(view.along_m) > 0.3].mean(axis=0)
    np.testing.assert_allclose(measured, MU * (h / slant) ** 2, rtol=0.05)


def test_roll_moves_the_seabed_through_the_vertical_beam(device):
    """With the beam on and the noise negligible, a rolled pass's seabed changes by the two-way
    Gaussian beam pattern's ratio at the rolled and the level axis."""
    cfg = SonarConfig.physical(image_size=32, along_track_rays=2, speckle_looks=0, source_level_db=320.0,
                               beam_width_vertical_deg=20.0, texture_contrast=0.0, motion=PassMotion(roll_deg=3.0))
    level = dataclasses.replace(cfg, motion=PassMotion())
    seed = 11
    roll = view_geometry(cfg, [seed])[2][0, MOTION_FIELDS.index("roll_rad")]
    assert abs(math.degrees(roll)) > 1.0
    scene = flat_scene((0.05, 0.05, 0.02))
    (rolled,) = render_views([scene], [(0, 0.0, seed)], config=cfg, device=device)
    (flat,) = render_views([scene], [(0, 0.0, seed)], config=level, device=device)
    dep = math.atan2(cfg.altitude_m, cfg.closest_range_m)
    beam2 = lambda off: math.exp(-2.7725887 * (off / math.radians(20.0)) ** 2) ** 2  # noqa: E731
    expected = beam2(dep - math.radians(15.0) + roll) / beam2(dep - math.radians(15.0))
    column = cfg.image_size // 2
    ratio = rolled.image[:, column].mean() / flat.image[:, column].mean()
    assert ratio == pytest.approx(expected, rel=0.02)
    assert abs(10 * math.log10(expected)) > 0.3  # the test sees a real change


def test_noise_floor_follows_the_sonar_equation(device):
    """NESZ grows by 40 log r + 2 alpha dr - 10 log(cell area ratio) with range; a shadow's mean
    intensity equals the floor of its range bins."""
    cfg = SonarConfig.physical(motion=PassMotion(), image_size=48, along_track_rays=2)
    r1, r2, h = 11.0, 14.0, 3.0
    db = noise_equivalent_sigma_db(cfg, np.array([r1, r2]), h)
    cell = lambda r: r / math.sqrt(1 - (h / r) ** 2)  # noqa: E731
    expected = 40 * math.log10(r2 / r1) + 2 * cfg.absorption_db_per_m * (r2 - r1) - 10 * math.log10(cell(r2) / cell(r1))
    assert db[1] - db[0] == pytest.approx(expected, abs=1e-6)
    (view,) = render_views([flat_scene((1.4, 0.4, 0.4))], [(0, 0.0, 7)], config=cfg, device=device)
    shadow = view.labels == LABEL_SHADOW
    for axis in (0, 1):  # interior shadow only: its edge pixels are partly lit
        shadow = shadow & np.roll(shadow, 1, axis=axis) & np.roll(shadow, -1, axis=axis)
    floor = noise_floor(cfg, view.range_m, cfg.altitude_m)
    assert shadow.sum() >= 300
    ratio = view.image[shadow].mean() / np.broadcast_to(floor, view.image.shape)[shadow].mean()
    assert ratio == pytest.approx(1.0, rel=0.12)


@pytest.mark.parametrize("height_m", [0.2, 0.3])
def test_shadow_length_with_motion_off(device, height_m):
    """Physical model, motion off: behind a block the shadow spans ground range x1 .. x1 H / (H - h)."""
    width = 0.4
    cfg = SonarConfig.physical(physics="ideal", range_mode="ground", motion=PassMotion(), image_size=60, along_track_rays=2)
    (view,) = render_views([flat_scene((0.6, width, height_m))], [(0, 0.0, 1)], config=cfg, device=device)
    h = cfg.altitude_m
    x1 = cfg.closest_range_m + width / 2
    x_end = x1 * h / (h - height_m)
    tolerance = cfg.bin_size_m + 0.05 * (x_end - x1)
    for row in np.flatnonzero(np.abs(view.along_m) < 0.2):
        shadow = np.flatnonzero(view.labels[row] == LABEL_SHADOW)
        start = view.range_m[shadow[0]] - cfg.bin_size_m / 2
        end = view.range_m[shadow[-1]] + cfg.bin_size_m / 2
        assert abs(start - x1) <= tolerance and abs(end - x_end) <= tolerance, (row, start, end)


def test_configs_round_trip_and_old_dicts_mean_legacy():
    """A physical SonarConfig and SceneRanges survive JSON; dicts without the new fields (old stores)
    read back as the legacy model."""
    sonar = DIFFICULTIES["physical"].sonar_config()
    again = SonarConfig(**{**json.loads(json.dumps(sonar.to_dict())), "materials": sonar.materials})
    assert again == sonar and again.physics_version == "physical-2" and again.motion.enabled
    old = SonarConfig().to_dict()
    for key in ("physics_version", "source_level_db", "noise_spectral_level_db", "directivity_index_db", "pulse_length_s",
                "sound_speed_mps", "pulse_blur", "correlated_speckle", "saturation",
                "motion"):
        old.pop(key)
    legacy = SonarConfig(**{**old, "materials": SonarConfig().materials})
    assert legacy == SonarConfig() and legacy.physics_version == "legacy" and not legacy.motion.enabled
    ranges = DIFFICULTIES["physical"].scene
    assert SceneRanges.from_dict(json.loads(json.dumps(ranges.to_dict()))) == ranges
    old_ranges = SceneRanges().to_dict()
    for key in ("pose_model", "seabed_model", "material_model"):
        old_ranges.pop(key)
    assert SceneRanges.from_dict(old_ranges) == SceneRanges()


def test_physical_preset_scenes_are_reproducible():
    """The physical preset draws the same scene from the same generator state."""
    a = sample_scene(np.random.default_rng(9), "cylinder", ranges=DIFFICULTIES["physical"].scene)
    b = sample_scene(np.random.default_rng(9), "cylinder", ranges=DIFFICULTIES["physical"].scene)
    assert a == b and a.target_material in ("steel", "plastic") and a.terrain.seabed_type


def test_a_view_does_not_depend_on_its_launch(device):
    """Physical model with motion: a view rendered alone and beside other scenes' views is bit-identical
    (image and labels), as the dataset's resume and verify need."""
    cfg = SonarConfig.physical(image_size=32, along_track_rays=2)
    rng = np.random.default_rng(4)
    scenes = [sample_scene(rng, name, ranges=DIFFICULTIES["physical"].scene) for name in ("cone", "rock", "cylinder")]
    alone = render_views([scenes[0]], [(0, 30.0, 5)], config=cfg, device=device)[0]
    batch = render_views(scenes, [(1, 200.0, 9), (0, 30.0, 5), (2, 75.0, 2)], config=cfg, device=device)[1]
    assert np.array_equal(alone.image, batch.image) and np.array_equal(alone.labels, batch.labels)


def test_pulse_blur_spreads_each_bin_into_its_neighbours(device):
    """With the pulse blur a view is the unblurred one convolved along range with [s, 1 - 2 s, s],
    s = (c tau / 2) / (8 bin) (about 0.19 for a 50 us pulse)."""
    cfg = SonarConfig.physical(image_size=32, along_track_rays=2, speckle_looks=0, source_level_db=320.0,
                               motion=PassMotion())
    spill = pass_geometry.pulse_spill(cfg)
    assert spill == pytest.approx(1500 * 50e-6 / 2 / (8 * cfg.bin_size_m))
    scene = flat_scene((0.4, 0.3, 0.25))
    (blurred,) = render_views([scene], [(0, 20.0, 3)], config=cfg, device=device)
    (sharp,) = render_views([scene], [(0, 20.0, 3)], config=dataclasses.replace(cfg, pulse_blur=False), device=device)
    padded = np.pad(sharp.image.astype(np.float64), ((0, 0), (1, 1)))
    expected = (1 - 2 * spill) * padded[:, 1:-1] + spill * (padded[:, :-2] + padded[:, 2:])
    np.testing.assert_allclose(blurred.image, expected, rtol=1e-5, atol=1e-9)
    assert np.array_equal(blurred.labels, sharp.labels)


def _lag_correlation(x: np.ndarray, lag: int, axis: int) -> float:
    a = np.moveaxis(x, axis, 0)
    return float(np.corrcoef(a[:-lag].ravel(), a[lag:].ravel())[0, 1])


def test_speckle_is_exponential_and_correlated_over_the_resolution_cell(device):
    """Flat seabed, no noise: intensity over its local mean has mean 1 and variance 1 (single look);
    neighbours correlate as (overlap / cell)^2 of the cell (3 pings x 2 bins here): about 0.44 one ping
    apart, 0.25 one bin apart, none a whole cell apart; per-pixel speckle has no correlation."""
    cfg = SonarConfig.physical(rays_per_bin=1, along_track_rays=1, source_level_db=320.0, texture_contrast=0.0,
                               pulse_blur=False, motion=PassMotion())
    assert pass_geometry.speckle_cell(cfg) == (3, 2)
    scene = flat_scene((0.05, 0.05, 0.02))
    (view,) = render_views([scene], [(0, 0.0, 21)], config=cfg, device=device)
    ratio = view.image / view.image.mean(axis=0, keepdims=True)
    assert ratio.mean() == pytest.approx(1.0, abs=0.02) and ratio.var() == pytest.approx(1.0, rel=0.15)
    assert 0.3 < _lag_correlation(ratio, 1, axis=0) < 0.6 and abs(_lag_correlation(ratio, 3, axis=0)) < 0.08
    assert 0.12 < _lag_correlation(ratio, 1, axis=1) < 0.4 and abs(_lag_correlation(ratio, 2, axis=1)) < 0.08
    (white,) = render_views([scene], [(0, 0.0, 21)], config=dataclasses.replace(cfg, correlated_speckle=False), device=device)
    white_ratio = white.image / white.image.mean(axis=0, keepdims=True)
    assert abs(_lag_correlation(white_ratio, 1, axis=0)) < 0.08
