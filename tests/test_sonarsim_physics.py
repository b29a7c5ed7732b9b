"""Physics of the simulator: Lambert's law, shadow geometry, highlights, periodicity, seeds."""

import math

import numpy as np
import pytest

from sonarsim import SceneSpec, SonarConfig, TargetSpec, TerrainSpec, render_views, sample_scene
from sonarsim.oid.view import image_axes

MU_SEABED = 0.5
LABEL_SEABED, LABEL_HIGHLIGHT, LABEL_SHADOW, LABEL_NO_DATA = 0, 1, 2, 3


def flat_scene(class_name="block", dims=(0.6, 0.4, 0.25), yaw_deg=0.0):
    """A target of known pose on the flat seabed z = 0, no burial, no tilt."""
    target = TargetSpec(class_name, tuple(dims), yaw_rad=math.radians(yaw_deg))
    return SceneSpec(target=target, terrain=TerrainSpec(kind="flat"), mu_target=1.0, mu_seabed=MU_SEABED)


def render_one(scene, theta_deg=0.0, seed=1, device="cpu", **config):
    cfg = SonarConfig(**config)
    (view,) = render_views([scene], [(0, theta_deg, seed)], config=cfg, device=device)
    return view, cfg


def test_same_seed_same_view_other_seed_other_view(device):
    """The same scene, theta and seed give a bit-identical view; another seed gives another."""
    scene = sample_scene(np.random.default_rng(3), "cone")
    a, _ = render_one(scene, 60.0, seed=7, device=device)
    b, _ = render_one(scene, 60.0, seed=7, device=device)
    c, _ = render_one(scene, 60.0, seed=8, device=device)
    assert np.array_equal(a.image, b.image) and np.array_equal(a.labels, b.labels)
    assert not np.array_equal(a.image, c.image)
    other = sample_scene(np.random.default_rng(4), "cone")
    d, _ = render_one(other, 60.0, seed=7, device=device)
    assert not np.array_equal(a.image, d.image)


@pytest.mark.parametrize("range_mode", ["slant", "ground"])
def test_flat_seabed_follows_lambert_cos2(device, range_mode):
    """On a flat seabed (ideal model) each range bin's mean is mu * (H / r)^2 within 5%."""
    view, cfg = render_one(flat_scene(), device=device, physics="ideal", range_mode=range_mode)
    h = cfg.altitude_m
    slant = view.range_m if range_mode == "slant" else np.hypot(view.range_m, h)
    expected = MU_SEABED * (h / slant) ** 2
    # pings clear of the target and its shadow, where every bin sees open seabed
    seabed = (view.labels == LABEL_SEABED) & (np.abs(view.along_m)[:, None] > 0.5)
    columns = seabed.sum(axis=0) > 20
    assert columns.sum() > 100  # the test covers most of the swath
    measured = np.where(seabed, view.image, 0).sum(axis=0)[columns] / seabed.sum(axis=0)[columns]
    np.testing.assert_allclose(measured, expected[columns], rtol=0.05)
    # Lambert: the near range (steeper incidence) is brighter than the far range.
    assert measured[0] > measured[-1] * 1.3


@pytest.mark.parametrize("height_m", [0.2, 0.3])
def test_block_shadow_spans_far_edge_to_projection(device, height_m):
    """Behind a block of height h the shadow spans ground range x1 .. x1 H / (H - h)."""
    width = 0.4
    view, cfg = render_one(flat_scene(dims=(0.6, width, height_m)), device=device, physics="ideal", range_mode="ground")
    h = cfg.altitude_m
    x1 = cfg.closest_range_m + width / 2
    x_end = x1 * h / (h - height_m)
    bin_m = cfg.bin_size_m
    rows = np.abs(view.along_m) < 0.2  # pings that see the block's full width
    for row in np.flatnonzero(rows):
        labels = view.labels[row]
        shadow = np.flatnonzero(labels == LABEL_SHADOW)
        assert len(shadow) > 0
        start = view.range_m[shadow[0]] - bin_m / 2
        end = view.range_m[shadow[-1]] + bin_m / 2
        tolerance = bin_m + 0.05 * (x_end - x1)
        assert abs(start - x1) <= tolerance, (row, start, x1)
        assert abs(end - x_end) <= tolerance, (row, end, x_end)
        # label mask and intensities agree: shadow is silent (its edge bins are partly lit),
        # every silent bin is labelled shadow, and the seabed behind it returns again
        assert np.all(view.image[row, shadow[1:-1]] == 0)
        assert np.all(labels[view.image[row] == 0] == LABEL_SHADOW)
        after = view.range_m > x_end + tolerance
        assert np.all(view.image[row, after] > 0)
        assert np.all(labels[after] == LABEL_SEABED)


def test_block_shadow_in_slant_range(device):
    """In slant range the shadow spans sqrt(x1^2 + H^2) .. sqrt(x_end^2 + H^2)."""
    width, height_m = 0.4, 0.25
    view, cfg = render_one(flat_scene(dims=(0.6, width, height_m)), device=device, physics="ideal")
    h = cfg.altitude_m
    x1 = cfg.closest_range_m + width / 2
    x_end = x1 * h / (h - height_m)
    r_start, r_end = math.hypot(x1, h), math.hypot(x_end, h)
    bin_m = cfg.bin_size_m
    for row in np.flatnonzero(np.abs(view.along_m) < 0.2):
        shadow = np.flatnonzero(view.labels[row] == LABEL_SHADOW)
        tolerance = bin_m + 0.05 * (r_end - r_start)
        assert abs(view.range_m[shadow[0]] - bin_m / 2 - r_start) <= tolerance
        assert abs(view.range_m[shadow[-1]] + bin_m / 2 - r_end) <= tolerance


def test_faces_toward_sonar_are_bright_faces_away_are_shadowed(device):
    """A pyramid's sonar-facing slope outshines the seabed; its far slope lies in shadow."""
    base, height_m = 0.8, 0.5
    view, cfg = render_one(flat_scene("pyramid", (base, base, height_m)), device=device, physics="ideal", range_mode="ground")
    seabed_mean = view.image[view.labels == LABEL_SEABED].mean()
    apex = cfg.closest_range_m
    rows = np.abs(view.along_m) < 0.05
    front = (view.range_m > apex - base / 2 + 0.05) & (view.range_m < apex - 0.05)
    back = (view.range_m > apex + 0.05) & (view.range_m < apex + base / 2 - 0.05)
    front_pixels = view.image[np.ix_(rows, front)]
    assert view.labels[np.ix_(rows, front)].min() == LABEL_HIGHLIGHT
    assert front_pixels.mean() > 5 * seabed_mean
    assert np.all(view.image[np.ix_(rows, back)] == 0)
    assert np.all(view.labels[np.ix_(rows, back)] == LABEL_SHADOW)


def test_theta_is_periodic_and_asymmetric_targets_change_with_theta(device):
    """theta and theta + 360 give the same view; an elongated block differs at another theta."""
    scene = sample_scene(np.random.default_rng(11), "block", dims_m=(0.75, 0.3, 0.3), yaw_rad=math.radians(60))
    a, _ = render_one(scene, 60.0, device=device)
    b, _ = render_one(scene, 420.0, device=device)
    c, _ = render_one(scene, 150.0, device=device)
    assert np.array_equal(a.image, b.image)
    assert not np.array_equal(a.labels, c.labels)
    # long side along the track at theta = 60, end-on at 150: the shadow spans ~30 vs ~12 pings
    rows_a = int((a.labels == LABEL_SHADOW).any(axis=1).sum())
    rows_c = int((c.labels == LABEL_SHADOW).any(axis=1).sum())
    assert rows_a > rows_c + 8, (rows_a, rows_c)


def test_view_outputs_and_axes(device):
    """A view is 120 x 120 float32 with uint8 labels, increasing axes in metres and metadata."""
    scene = sample_scene(np.random.default_rng(0), "rock")
    view, cfg = render_one(scene, 30.0, device=device)
    assert view.image.shape == (120, 120) and view.image.dtype == np.float32
    assert view.labels.shape == (120, 120) and view.labels.dtype == np.uint8
    assert np.all(np.isfinite(view.image)) and view.image.min() >= 0
    assert set(np.unique(view.labels)) <= {0, 1, 2, 3}
    assert (view.labels == LABEL_HIGHLIGHT).sum() > 0 and (view.labels == LABEL_SHADOW).sum() > 0
    range_m, along_m = image_axes(cfg)
    assert np.array_equal(view.range_m, range_m) and np.all(np.diff(range_m) > 0)
    assert along_m[0] < 0 < along_m[-1] and np.isclose(along_m[-1] - along_m[0], cfg.patch_size_m - cfg.pixel_size_m)
    for key in ("class_name", "theta_deg", "speckle_seed", "scene", "sonar", "version"):
        assert key in view.meta
    assert view.meta["scene"]["target"]["class_name"] == "rock"
