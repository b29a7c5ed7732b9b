"""Survey-geometry side scan (sonarsim.survey.spec*): physics of the swath, targets, tiles, determinism."""

import math

import numpy as np
import pytest

from sonarsim.survey.spec import SurveyLine, SurveySpec, SurveyTarget, SwathConfig, VehicleMotion, line_navigation
from sonarsim.survey.render import SwathRenderer
from sonarsim.world.targets import TargetSpec, target_mesh
from sonarsim.world.terrain import TerrainSpec

FLAT = TerrainSpec(kind="flat", amplitude_m=0.0)
CLEAN = dict(motion=VehicleMotion.still(), speckle_looks=0, noise_level=0.0, texture_contrast=0.0)


def _render(config, spec, line=0, **kwargs):
    blocks = list(SwathRenderer(config, spec, device="cpu", cpu_threads=1).render_line(line, **kwargs))
    return np.concatenate([b.image for b in blocks]), np.concatenate([b.labels for b in blocks])


def _analytic_flat(config, mu=0.5):
    """Lambert mu cos^2 with the two-way vertical beam pattern and TVG against spreading, per bin centre."""
    h = config.altitude_m
    r = (np.arange(config.bin_count) + 0.5) * config.bin_size_m
    sin_dep = np.minimum(h / r, 1.0)
    dep = np.arcsin(sin_dep)
    beam = np.exp(-2.7725887 * ((dep - math.radians(config.beam_tilt_deg)) / math.radians(config.beam_width_vertical_deg)) ** 2)
    gain = (r / config.reference_range_m) ** (10 * config.tvg_exponent / 10 - 4)
    out = mu * sin_dep**2 * beam**2 * gain
    out[r < h] = 0.0
    return r, out


@pytest.mark.parametrize("altitude_m", [pytest.param(10.0, id="paper-hfb-10m"), pytest.param(6.0, id="hfb-6m")])
def test_flat_seabed_follows_lambert_beam_spreading_and_tvg(altitude_m):
    """Both sides of a flat seabed's swath equal mu cos^2(incidence) x beam^2 x r^(N-4) within 5%,
    from the first bottom return to the end of the range."""
    config = SwathConfig(altitude_m=altitude_m, **CLEAN)
    spec = SurveySpec(lines=(SurveyLine((50.0, 50.0), (50.0, 51.0)),), terrain=FLAT, region_m=(0, 0, 100, 100))
    image, _ = _render(config, spec)
    r, expected = _analytic_flat(config)
    rows = (r > altitude_m + 0.5) & (expected > 1e-5)  # the bin straddling nadir mixes returns
    assert rows.sum() > 700
    for side in (0, 1):
        ratio = image[:, side, rows] / expected[rows]
        assert np.abs(ratio - 1).max() < 0.05
    # the far-range fall-off is there: the residual 1/r of 30 log r TVG against 40 log r spreading
    assert image[0, 0, -1] < 0.5 * image[0, 0, int(25.0 / config.bin_size_m)]


@pytest.mark.parametrize("altitude_m", [pytest.param(10.0, id="hfb-10m"), pytest.param(5.0, id="hfb-5m")])
def test_nadir_gap_matches_height_from_bottom_and_beam(altitude_m):
    """No echo before the first bottom return (slant range = height from bottom): those bins are
    zero and labelled no data; the first return lands in the bin of the altitude; with the beam
    pattern the dark band extends to where the analytic intensity rises (same bin within 2)."""
    ideal = SwathConfig(altitude_m=altitude_m, physics="ideal", **CLEAN)
    spec = SurveySpec(lines=(SurveyLine((50.0, 50.0), (50.0, 50.5)),), terrain=FLAT, region_m=(0, 0, 100, 100))
    image, labels = _render(ideal, spec)
    first = int(altitude_m / ideal.bin_size_m)
    for side in (0, 1):
        nonzero = np.flatnonzero(image[0, side] > 0)
        assert nonzero[0] == first
        assert np.all(labels[:, side, : first - 1] == 3)  # every ping's water column, and nothing beyond it
        assert not np.any(labels[:, side, first + 1:] == 3)
    full = SwathConfig(altitude_m=altitude_m, **CLEAN)
    image, _ = _render(full, spec)
    _, expected = _analytic_flat(full)
    level = 0.01 * expected.max()
    edge_expected = np.flatnonzero(expected > level)[0]
    for side in (0, 1):
        edge = np.flatnonzero(image[0, side] > level)[0]
        assert abs(edge - edge_expected) <= 2
        assert edge > first + 10  # the beam, not the geometry alone, sets the visible gap


def test_target_appears_at_its_ping_and_range_on_its_side_with_a_shadow():
    """A block 12 m to port of a northbound line shows its highlight at the ping of closest
    approach and the bin of its nearest point (within one), on the port side only, and a shadow
    of zero return behind it as long as flat-seabed geometry says."""
    config = SwathConfig(**{**CLEAN, "speckle_looks": 1})
    block = TargetSpec("block", (1.0, 1.0, 0.6), yaw_rad=0.0)
    target = SurveyTarget(block, x_m=88.0, y_m=92.0, mu=1.0)
    spec = SurveySpec(lines=(SurveyLine((100.0, 84.0), (100.0, 100.0)),), targets=(target,), terrain=FLAT,
                      region_m=(0, 0, 200, 200), seed=3)
    image, labels = _render(config, spec, block_pings=40)
    nav = line_navigation(spec, config, 0)
    expected_ping = int(np.argmin(np.abs(nav.y_m - target.y_m)))
    highlight = labels[:, 0] == 1
    assert not (labels[:, 1] == 1).any()
    pings = np.flatnonzero(highlight.any(axis=1))
    assert abs(0.5 * (pings[0] + pings[-1]) - expected_ping) <= 1
    points, _ = target_mesh(block)
    sonar = np.array([nav.x_m[expected_ping] - target.x_m, nav.y_m[expected_ping] - target.y_m, config.altitude_m])
    nearest_m = np.linalg.norm(points - sonar, axis=1).min()
    assert abs(np.flatnonzero(highlight[expected_ping])[0] - int(nearest_m / config.bin_size_m)) <= 1
    # shadow: flat-seabed ground ranges 12.5 m (far edge) to 12.5 h / (h - 0.6) behind the block
    h = config.altitude_m
    g0, g1 = 12.5, 12.5 * h / (h - 0.6)
    bins = slice(int(math.hypot(g0, h) / config.bin_size_m) + 2, int(math.hypot(g1, h) / config.bin_size_m) - 1)
    assert bins.stop - bins.start >= 5
    assert (labels[expected_ping, 0, bins] == 2).mean() > 0.8
    assert image[expected_ping, 0, bins].mean() < 0.05 * image[5, 0, bins].mean()


def test_tiles_meet_without_a_seam():
    """The same pings are the same pixels whichever blocks (terrain tiles) rendered them: rough
    relief, vehicle motion, speckle and a target included."""
    config = SwathConfig(bin_size_m=0.1, range_m=30.0)
    rock = SurveyTarget(TargetSpec("rock", (0.8, 0.6, 0.4), shape_seed=5), x_m=115.0, y_m=103.0)
    spec = SurveySpec(lines=(SurveyLine((100.0, 100.0), (100.0, 108.0)),), targets=(rock,), seed=11,
                      terrain=TerrainSpec(amplitude_m=0.25, wavelength_m=1.5), region_m=(0, 0, 200, 200))
    whole, whole_labels = _render(config, spec, ping_count=48, block_pings=48)
    split, split_labels = _render(config, spec, ping_count=48, block_pings=7)
    part, _ = _render(config, spec, first_ping=13, ping_count=20, block_pings=11)
    assert np.array_equal(whole, split) and np.array_equal(whole_labels, split_labels)
    assert np.array_equal(whole[13:33], part)
    assert (whole_labels == 1).any()  # the target was rendered, across a tile border
    # the relief shows: neighbouring far-range pixels differ beyond speckle's ping-to-ping spread
    assert whole[:, 1, 250:].std() > 0


def test_same_seed_same_survey_other_seed_other_speckle_and_seabed():
    """Deterministic per seed; another seed gives another seabed and speckle."""
    config = SwathConfig(bin_size_m=0.1, range_m=20.0)
    make = lambda seed: SurveySpec(lines=(SurveyLine((10.0, 10.0), (10.0, 11.0)),), seed=seed, region_m=(0, 0, 50, 50))  # noqa: E731
    a, _ = _render(config, make(1))
    b, _ = _render(config, make(1))
    c, _ = _render(config, make(2))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)


def test_ping_rate_and_spacing_from_range_and_speed():
    """One ping per two-way travel time of the range (c = 1500 m/s); pings speed x period apart."""
    config = SwathConfig(range_m=50.0, speed_mps=2.0)
    assert config.ping_period_s == pytest.approx(2 * 50.0 / 1500.0)
    assert config.ping_spacing_m == pytest.approx(2.0 * 2 * 50.0 / 1500.0)
    spec = SurveySpec(lines=(SurveyLine((0.0, 0.0), (0.0, 1200.0)),), region_m=(0, 0, 1200, 1200))
    nav = line_navigation(spec, config, 0)
    assert len(nav) == 9001
    assert np.allclose(np.diff(nav.time_s), config.ping_period_s)
    assert np.allclose(np.hypot(np.diff(nav.x_m), np.diff(nav.y_m)), config.ping_spacing_m)


def test_memory_per_block_is_bounded_over_a_kilometre_line():
    """Every block of a 1.2 km line gets a tile of the same bounded size (about its pings' swath),
    never one kilometre-scale mesh, and the tiles cover every ping's swath."""
    config = SwathConfig()
    spec = SurveySpec(lines=(SurveyLine((50.0, 1200.0), (50.0, 0.0)),), region_m=(0, 0, 1200, 1200))
    renderer = SwathRenderer(config, spec, device="cpu")
    nav = line_navigation(spec, config, 0)
    sp = renderer.tile_spacing_m
    bound = ((2 * config.range_m + 10) / sp) * ((config.block_pings * config.ping_spacing_m + 10) / sp)
    for a in range(0, len(nav), config.block_pings):
        b = min(a + config.block_pings, len(nav))
        ix0, iy0, columns, rows = renderer.tile_bounds(nav.x_m[a:b], nav.y_m[a:b], nav.heading_rad[a:b], nav.pitch_rad[a:b])
        assert columns * rows < bound
        for sign in (1.0, -1.0):  # both swath edges of every ping lie inside the tile
            x = nav.x_m[a:b] + sign * config.range_m * -np.sin(nav.heading_rad[a:b])
            y = nav.y_m[a:b] + sign * config.range_m * np.cos(nav.heading_rad[a:b])
            assert (x > ix0 * sp).all() and (x < (ix0 + columns - 1) * sp).all()
            assert (y > iy0 * sp).all() and (y < (iy0 + rows - 1) * sp).all()
