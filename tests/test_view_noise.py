"""Per-view noise levels (SceneRanges.view_noise_level): the draws, the physics, and the store."""

import dataclasses
import math

import numpy as np
import pytest

from sonarsim import SceneRanges, SideScanRenderer, SonarConfig, draw_view_noise_levels, verify_dataset
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.dataset import check_identity, draw_target, render_draws
from sonarsim.core.errors import ConfigError, DatasetError

CHEAP_SONAR = SonarConfig(rays_per_bin=1, along_track_rays=1)
NOISY = SceneRanges(view_noise_level=(0.01, 1.0))


def test_levels_are_log_uniform_within_the_range():
    levels = draw_view_noise_levels(np.random.default_rng(0), NOISY, 20000)
    assert levels.dtype == np.float32 and levels.min() >= 0.01 * (1 - 1e-6) and levels.max() <= 1.0 * (1 + 1e-6)
    # log10 of the level is uniform on [-2, 0]: each decade holds half the draws, the median is 0.1
    logs = np.log10(levels.astype(np.float64))
    assert abs(np.mean(logs < -1) - 0.5) < 0.02
    assert abs(np.std(logs) - 2 / math.sqrt(12)) < 0.01
    assert draw_view_noise_levels(np.random.default_rng(0), SceneRanges(), 6) is None


def test_draws_depend_on_seed_and_indices_and_change_nothing_else():
    plain = DatasetConfig(target_count=20, view_count=6, seed=4, scene=SceneRanges())
    noisy = dataclasses.replace(plain, scene=NOISY)
    for n in (0, 7, 19):
        a, b = draw_target(plain, n), draw_target(noisy, n)
        assert a.noise_levels is None and b.noise_levels.shape == (6,)
        # Their own stream: the scene, the headings and the speckle seeds are those without them.
        assert a.scene == b.scene and np.array_equal(a.thetas_deg, b.thetas_deg)
        assert np.array_equal(a.speckle_seeds, b.speckle_seeds)
        assert np.array_equal(b.noise_levels, draw_target(noisy, n).noise_levels)
    assert not np.array_equal(draw_target(noisy, 0).noise_levels, draw_target(noisy, 1).noise_levels)
    other_seed = dataclasses.replace(noisy, seed=5)
    assert not np.array_equal(draw_target(noisy, 3).noise_levels, draw_target(other_seed, 3).noise_levels)


def test_noise_adds_its_mean_and_leaves_the_labels():
    """The noise is additive and exponential with the view's mean: two renders of one view that
    differ only in the level differ, pixel by pixel, by (level difference) x the same Exp(1) draw."""
    config = DatasetConfig(target_count=2, view_count=2, seed=1, sonar=CHEAP_SONAR, scene=SceneRanges())
    draw = draw_target(config, 0)
    renderer = SideScanRenderer(CHEAP_SONAR, device="cpu")
    low = dataclasses.replace(draw, noise_levels=np.array([0.002, 0.002], np.float32),
                              thetas_deg=np.repeat(draw.thetas_deg[:1], 2), speckle_seeds=np.repeat(draw.speckle_seeds[:1], 2))
    per_view = dataclasses.replace(config, scene=SceneRanges(view_noise_level=(0.001, 1.0)), dtype="float32")
    image, labels = render_draws(renderer, per_view, [dataclasses.replace(low, noise_levels=np.array([0.002, 0.5], np.float32))])
    same, _ = render_draws(renderer, per_view, [low])
    assert np.array_equal(labels[0, 0], labels[0, 1])
    difference = (image[0, 1] - image[0, 0]).astype(np.float64)
    assert difference.min() >= 0
    # mean of 14,400 Exp(1) draws x 0.498: within 4 standard errors of 0.498
    assert abs(difference.mean() - 0.498) < 4 * 0.498 / math.sqrt(difference.size)
    # The level the sonar config gives every view renders the same bytes with or without the array.
    default, _ = render_draws(renderer, dataclasses.replace(config, dtype="float32"), [dataclasses.replace(low, noise_levels=None)])
    assert np.array_equal(default[0], same[0])


def test_store_records_the_levels_and_verifies(tmp_path):
    import zarr

    config = DatasetConfig(target_count=3, view_count=2, seed=2, sonar=CHEAP_SONAR, scene=NOISY)
    generate_dataset(config, tmp_path / "ds", device="cpu")
    root = zarr.open_group(str(tmp_path / "ds"), mode="r")
    expected = np.stack([draw_target(config, n).noise_levels for n in range(3)])
    assert np.array_equal(root["noise_level"][:], expected)
    assert root.attrs["config"]["scene"]["view_noise_level"] == [0.01, 1.0]
    report = verify_dataset(tmp_path / "ds", samples=1, device="cpu", progress=False)
    assert report.ok, [c.details for c in report.checks if not c.ok]
    with pytest.raises(DatasetError, match="scene.view_noise_level 0.01 1, not 0.01 2"):
        check_identity(tmp_path, dict(root.attrs), dataclasses.replace(config, scene=SceneRanges(view_noise_level=(0.01, 2.0))))
    with pytest.raises(DatasetError, match=r"scene.view_noise_level 0.01 1, not \(not given\)"):
        check_identity(tmp_path, dict(root.attrs), dataclasses.replace(config, scene=SceneRanges()))


def test_configs_from_before_the_knob_read_as_without_it():
    data = DatasetConfig(target_count=4).to_dict()
    del data["scene"]["view_noise_level"]
    assert DatasetConfig.from_dict(data).scene.view_noise_level is None
    assert DatasetConfig.from_dict(DatasetConfig(target_count=4, scene=NOISY).to_dict()).scene == NOISY


@pytest.mark.parametrize("value", [(0.0, 1.0), (2.0, 1.0), (0.1, float("inf")), (0.1,), "ab"])
def test_bad_ranges_are_one_line_errors(value):
    with pytest.raises(ConfigError, match="view_noise_level takes MIN MAX") as info:
        SceneRanges(view_noise_level=value)
    assert "\n" not in str(info.value)
