"""The glint on survey lines (``SwathConfig.physics_version`` 'physical-2'): a steel cylinder's
specular lobe, where it falls, its Rician statistics, the seabed's exponential speckle, no clipping,
and the scenario's survey line with its glint."""

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from sonarsim.physics.materials import MATERIALS
from sonarsim.survey.spec import SurveyLine, SurveySpec, SurveyTarget, SwathConfig, VehicleMotion, line_navigation
from sonarsim.survey.render import SwathRenderer
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import TerrainSpec

REPO_ROOT = Path(__file__).resolve().parents[1]
FLAT = TerrainSpec(kind="flat", amplitude_m=0.0)
STEEL, SAND = MATERIALS["steel"], MATERIALS["sand"]
MEAN = dict(motion=VehicleMotion.still(), speckle_looks=0, noise_level=0.0, texture_contrast=0.0, range_m=30.0)
TARGET_XY_M = (50.0, 65.0)  # 15 m to port of the eastbound line y = 50
LINE = SurveyLine((40.0, 50.0), (60.0, 50.0))
CYLINDER_M = (1.0, 0.3)  # length, diameter


def _steel_cylinder(yaw_deg: float) -> SurveyTarget:
    target = TargetSpec("cylinder", CYLINDER_M, yaw_rad=math.radians(yaw_deg))
    return SurveyTarget(target, *TARGET_XY_M, mu=STEEL.lambert, specular=STEEL.specular, rms_slope=STEEL.rms_slope)


def _port_crop(config: SwathConfig, targets, *, seed: int = 0, pings: int = 80, window_m=(14.0, 20.0)):
    """Port side of the pings around the target's closest approach, cast over a slant window:
    (image float32 [ping, bin], labels uint8 [ping, bin], first ping, navigation)."""
    spec = SurveySpec(lines=(LINE,), targets=tuple(targets), terrain=FLAT, region_m=(0, 0, 100, 100),
                      mu_seabed=SAND.lambert, seed=seed)
    nav = line_navigation(spec, config, 0)
    first = int(np.argmin(np.abs(nav.x_m - TARGET_XY_M[0]))) - pings // 2
    renderer = SwathRenderer(config, spec, device="cpu", cpu_threads=1, aim_window_m=window_m, side=0)
    blocks = list(renderer.render_line(0, first_ping=first, ping_count=pings))
    image = np.concatenate([b.image for b in blocks])[:, 0]
    labels = np.concatenate([b.labels for b in blocks])[:, 0]
    return image, labels, first, nav


def _integrated_highlight(image, labels) -> float:
    """Summed intensity of the highlight pixels [image units x pixels]."""
    return float(image[labels == 1].sum())


def test_steel_cylinder_glints_broadside_and_falls_off_with_yaw():
    """Integrated highlight of a 1 x 0.3 m steel cylinder broadside to the line over the same
    cylinder at 45 deg: 10 to 20 dB (the band of measured cylinders, as the OID views' test asks);
    it falls by at least 3 dB at 15 deg and keeps falling to 30 and 45 deg. The legacy survey
    physics (Lambert alone) has no such lobe: there broadside over 45 deg is below 10 dB."""
    config = SwathConfig(physics_version="physical-2", **MEAN)
    highlight = {yaw: _integrated_highlight(*_port_crop(config, [_steel_cylinder(yaw)])[:2]) for yaw in (0, 15, 30, 45)}
    db = {yaw: 10 * math.log10(highlight[0] / highlight[yaw]) for yaw in (15, 30, 45)}
    assert 10.0 <= db[45] <= 20.0
    assert db[15] >= 3.0
    assert db[15] < db[30] <= db[45] + 1.0
    legacy = SwathConfig(**MEAN)
    old = {yaw: _integrated_highlight(*_port_crop(legacy, [_steel_cylinder(yaw)])[:2]) for yaw in (0, 45)}
    assert 10 * math.log10(old[0] / old[45]) < 10.0
    # the broadside glint stands far above the seabed beside it (per highlight pixel)
    image, labels, _, _ = _port_crop(config, [_steel_cylinder(0)])
    seabed = image[(labels == 0) & (image > 0)].mean()
    assert image[labels == 1].mean() > 100 * seabed


def test_glint_falls_where_the_target_was_put():
    """The broadside glint's intensity-weighted along-track centre is the ping of closest approach
    to the cylinder's centre (within one ping), and its brightest bin is the slant range from the
    sonar to the cylinder's surface point facing it (within one bin)."""
    config = SwathConfig(physics_version="physical-2", **MEAN)
    image, labels, first, nav = _port_crop(config, [_steel_cylinder(0)])
    glint = np.where(labels == 1, image, 0.0)
    per_ping = glint.sum(axis=1)
    centre_ping = first + float((np.arange(len(per_ping)) * per_ping).sum() / per_ping.sum())
    expected_ping = int(np.argmin(np.abs(nav.x_m - TARGET_XY_M[0])))
    assert abs(centre_ping - expected_ping) <= 1.0
    # the cylinder's axis lies radius_m above the seabed, 15 m to port; its glint point is radius_m
    # nearer the sonar than the axis along the line to the sonar
    radius_m = CYLINDER_M[1] / 2
    axis_m = math.hypot(TARGET_XY_M[1] - LINE.start_xy_m[1], config.altitude_m - radius_m)
    expected_bin = int((axis_m - radius_m) / config.bin_size_m)
    peak_bin = int(np.argmax(glint.max(axis=0)))
    assert abs(peak_bin - expected_bin) <= 1


def test_flat_seabed_keeps_exponential_speckle():
    """Without targets, version 'physical-2' gives the seabed fully developed speckle: each bin's
    pixels over pings, divided by that bin's mean over pings, are exponential of mean 1 (std/mean
    1 within 3 %, Kolmogorov-Smirnov distance below the 1 % critical value)."""
    config = SwathConfig(physics_version="physical-2", **{**MEAN, "speckle_looks": 1})
    image, labels, _, _ = _port_crop(config, [], pings=240, window_m=(14.0, 24.0))
    bins = np.flatnonzero((labels == 0).all(axis=0))
    assert len(bins) > 150
    x = (image[:, bins] / image[:, bins].mean(axis=0)).ravel()
    assert x.std() / x.mean() == pytest.approx(1.0, abs=0.03)
    assert stats.kstest(x, "expon").statistic < 1.63 / math.sqrt(len(x))


def test_glint_is_coherent_and_stored_unclipped(tmp_path):
    """Over survey seeds the broadside glint's brightest pixels keep their level (contrast below
    0.5: the coherent part dominates, Rician), while the seabed beside it speckles fully (about 1).
    The survey store (float32) holds the glint as rendered, well above any receiver scale, and
    records the physics version."""
    from sonarsim.survey.store import open_survey, read_line, render_survey

    config = SwathConfig(physics_version="physical-2", **{**MEAN, "speckle_looks": 1})
    crops = [_port_crop(config, [_steel_cylinder(0)], seed=seed) for seed in range(8)]
    stack = np.stack([c[0] for c in crops]).astype(np.float64)  # [seed, ping, bin]
    labels = crops[0][1]
    mean = stack.mean(axis=0)
    brightest = np.argsort(np.where(labels == 1, mean, 0.0).ravel())[-10:]
    pixels = stack.reshape(len(crops), -1)[:, brightest]
    assert np.mean(pixels.std(axis=0) / pixels.mean(axis=0)) < 0.5
    seabed = np.flatnonzero(((labels == 0) & (mean > 0)).ravel())[:200]
    sand = stack.reshape(len(crops), -1)[:, seabed]
    assert np.mean(sand.std(axis=0) / sand.mean(axis=0)) > 0.7

    spec = SurveySpec(lines=(SurveyLine((45.0, 50.0), (55.0, 50.0)),), targets=(_steel_cylinder(0),), terrain=FLAT,
                      region_m=(0, 0, 100, 100), mu_seabed=SAND.lambert)
    render_survey(spec, config, tmp_path / "s.zarr", device="cpu", dtype="float32", progress=False)
    group = open_survey(tmp_path / "s.zarr")
    assert group.attrs["config"]["physics_version"] == "physical-2"
    stored = read_line(group, 0)
    rendered = np.concatenate([b.image for b in SwathRenderer(config, spec, device="cpu").render_line(0)])
    np.testing.assert_array_equal(stored.port, rendered[:, 0])
    assert stored.port.max() > 1000 * np.median(stored.port[stored.port > 0])


def test_scenario_survey_line_shows_the_cylinders_glint():
    """The issue's scenario (examples/two_targets.toml): on its survey line the steel cylinder
    broadside to the track outshines the concrete block at 45 deg beside it (the glint), and its
    highlight lies at the ping and range the file put it."""
    from sonarsim.world.scenario import Scenario
    from sonarsim.survey.scenario import scenario_survey as survey

    scenario = Scenario.from_toml(REPO_ROOT / "examples" / "two_targets.toml")
    spec, config = survey(scenario)
    assert config.physics_version == "physical-2"
    assert spec.targets[0].specular == pytest.approx(STEEL.specular)
    nav = line_navigation(spec, config, 0)
    found = {}
    for index, target in enumerate(spec.targets):
        ground_m = target.y_m - nav.y_m[0]
        slant_m = math.hypot(ground_m, config.altitude_m)
        renderer = SwathRenderer(config, spec, device="cpu", side=0, aim_window_m=(slant_m - 1.5, slant_m + 1.5))
        closest = int(np.argmin(np.abs(nav.x_m - target.x_m)))
        blocks = list(renderer.render_line(0, first_ping=closest - 12, ping_count=24))
        image = np.concatenate([b.image for b in blocks])[:, 0]
        labels = np.concatenate([b.labels for b in blocks])[:, 0]
        # the highlight of this target only: pings and bins within its footprint
        pings, bins = np.nonzero(labels == 1)
        assert len(pings) > 0
        found[index] = (image[labels == 1].sum(), closest - 12 + np.median(pings), np.median(bins) * config.bin_size_m,
                        closest, slant_m)
    cylinder, block = found[0], found[1]
    assert cylinder[0] > 3 * block[0]
    assert abs(cylinder[1] - cylinder[3]) <= 6  # the 1 m cylinder spans about 8 pings
    assert abs(cylinder[2] - cylinder[4]) < 0.5
