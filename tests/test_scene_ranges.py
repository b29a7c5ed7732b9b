"""The dataset's randomisation ranges (SceneRanges): what each knob does to the draws, and what it keeps."""

import dataclasses
import math

import numpy as np
import pytest

from sonarsim import CLASS_NAMES, SceneRanges, SonarConfig, sample_scene
from sonarsim import DatasetConfig
from sonarsim.dataset import check_identity, draw_target
from sonarsim.core.errors import ConfigError, DatasetError
from sonarsim.world.targets import BURIAL_FRACTION_RANGE, CLASS_SHAPES, spread_range, target_height_m


def _scenes(class_name, ranges, count=200, seed=0):
    return [sample_scene(np.random.default_rng([seed, n]), class_name, ranges=ranges) for n in range(count)]


def test_default_ranges_are_the_documented_ones_exactly():
    """SceneRanges() holds the documented easy ranges: sizes and tilts as CLASS_SHAPES gives them,
    burial up to 40% of the height, backscatter strengths jittered by +-50%, the relief's own
    amplitudes, one noise level for every view."""
    assert SceneRanges() == SceneRanges(size_spread=1.0, tilt_scale=1.0, burial_fraction=(0.0, 0.4),
                                        terrain_amplitude_scale=1.0, mu_jitter=(0.5, 1.5), view_noise_level=None)
    assert BURIAL_FRACTION_RANGE == (0.0, 0.4)


@pytest.mark.parametrize(
    ("class_name", "n", "expected"),
    [
        pytest.param("cylinder", 0, ((0.7559108123501284, 0.35306491748563096), 0.9057815605287021,
                                     0.15660820079594306, 0.04403869834940262, 1866217507, 909086626,
                                     0.10104728532024859, 0.5275591132430684, 0.6267565543374033, 1799343697),
                     id="cylinder"),
        pytest.param("rock", 3, ((0.3098480471438763, 0.3114736902572792, 0.32590547485036025), 5.730348068935706,
                                 0.17635926916560438, 0.012522540103261988, 2003323711, 1079441468,
                                 0.0756281541845201, 1.2935116760009904, 0.6140289651879971, 485948987),
                     id="rock"),
    ],
)
def test_default_ranges_draw_the_recorded_scenes(class_name, n, expected):
    """With the default ranges, sample_scene draws exactly the scenes recorded from the code that made
    the shipped assets' store (dims, yaw, tilt, burial, seeds, relief, backscatter strengths)."""
    scene = sample_scene(np.random.default_rng([1, n]), class_name, ranges=SceneRanges())
    t = scene.target
    drawn = (t.dims_m, t.yaw_rad, t.tilt_rad, t.burial_m, t.shape_seed, scene.terrain.seed, scene.terrain.amplitude_m,
             scene.mu_target, scene.mu_seabed, scene.texture_seed)
    assert drawn == expected


def test_knobs_change_values_but_never_the_number_of_draws():
    """Seeds drawn after the ranged values (rock shape, terrain, texture) are the same for any ranges,
    so a store's randomness stays a function of (seed, target, view) whatever the knobs."""
    wide = SceneRanges(size_spread=1.5, tilt_scale=2.0, burial_fraction=(0.2, 0.7), terrain_amplitude_scale=3.0,
                       mu_jitter=(0.2, 2.0))
    for name in CLASS_NAMES:
        for n in range(10):
            a = sample_scene(np.random.default_rng([2, n]), name)
            b = sample_scene(np.random.default_rng([2, n]), name, ranges=wide)
            assert a.texture_seed == b.texture_seed and a.terrain.seed == b.terrain.seed
            assert a.target.shape_seed == b.target.shape_seed and a.target.yaw_rad == b.target.yaw_rad
            assert a.target.dims_m != b.target.dims_m


def test_size_spread_widens_about_the_centre():
    for name in ("cylinder", "block"):
        shape = CLASS_SHAPES[name]
        scenes = _scenes(name, SceneRanges(size_spread=1.5))
        for d, (lo, hi) in enumerate(shape.dim_ranges_m):
            values = np.array([s.target.dims_m[d] for s in scenes])
            wide_lo, wide_hi = spread_range(lo, hi, 1.5)
            assert wide_lo == pytest.approx(lo - 0.25 * (hi - lo)) and wide_hi == pytest.approx(hi + 0.25 * (hi - lo))
            assert values.min() >= wide_lo and values.max() <= wide_hi
            assert values.min() < lo or values.max() > hi  # 200 draws reach outside the default range
    narrow = _scenes("cone", SceneRanges(size_spread=0.1))
    lo, hi = CLASS_SHAPES["cone"].dim_ranges_m[0]
    base = np.array([s.target.dims_m[0] for s in narrow])
    assert np.all(np.abs(base - 0.5 * (lo + hi)) <= 0.05 * (hi - lo) + 1e-12)


def test_tilt_burial_relief_and_mu():
    level = _scenes("block", SceneRanges(tilt_scale=0.0), count=30)
    assert all(s.target.tilt_rad == 0.0 for s in level)
    buried = _scenes("cone", SceneRanges(burial_fraction=(0.5, 0.5)), count=30)
    for s in buried:
        assert s.target.burial_m == pytest.approx(0.5 * target_height_m("cone", s.target.dims_m))
    flat = _scenes("rock", SceneRanges(terrain_amplitude_scale=0.0), count=30)
    assert all(s.terrain.amplitude_m == 0.0 for s in flat)
    fixed = _scenes("pyramid", SceneRanges(mu_jitter=(1.0, 1.0)), count=10)
    assert all(s.mu_target == 1.0 and s.mu_seabed == 0.5 for s in fixed)
    tilted = _scenes("cylinder", SceneRanges(tilt_scale=2.0))
    limit = math.radians(2.0 * CLASS_SHAPES["cylinder"].tilt_range_deg)
    tilts = np.abs([s.target.tilt_rad for s in tilted])
    assert tilts.max() <= limit and tilts.max() > math.radians(CLASS_SHAPES["cylinder"].tilt_range_deg)


@pytest.mark.parametrize(
    "kwargs, words",
    [
        ({"size_spread": 0.0}, "size_spread must be > 0"),
        ({"size_spread": 5.0}, "use less than 1.857"),
        ({"size_spread": 1.9}, "use less than 1.857"),  # the rock's height is the tightest range
        ({"burial_fraction": (0.1, 0.2, 0.3)}, "burial_fraction takes MIN MAX"),
        ({"burial_fraction": 0.3}, "burial_fraction takes MIN MAX"),
        ({"mu_jitter": ("a", "b")}, "mu_jitter takes MIN MAX"),
        ({"terrain_amplitude_scale": 20.0}, "terrain_amplitude_scale must be at most 10"),
        ({"tilt_scale": -1.0}, "tilt_scale must be"),
        ({"tilt_scale": 4.0}, "at most 45"),
        ({"burial_fraction": (0.3, 0.1)}, "burial_fraction"),
        ({"burial_fraction": (0.0, 1.0)}, "burial_fraction"),
        ({"mu_jitter": (0.0, 1.0)}, "mu_jitter"),
        ({"terrain_amplitude_scale": float("nan")}, "terrain_amplitude_scale"),
    ],
)
def test_bad_ranges_are_one_line_errors(kwargs, words):
    """A bad range is one line that names the config field (the library knows no flags)."""
    with pytest.raises(ConfigError) as info:
        SceneRanges(**kwargs)
    assert words in str(info.value) and "\n" not in str(info.value)
    assert "--" not in str(info.value) and set(info.value.fields) <= set(kwargs)


@pytest.mark.parametrize(
    "argv, field, flag_words",
    [
        pytest.param(["--size-spread", "0"], "size_spread", "error: --size-spread must be > 0 (got 0)", id="size-spread"),
        pytest.param(["--burial", "0.5", "0.2"], "burial_fraction", "error: --burial takes MIN MAX", id="burial"),
        pytest.param(["--targets", "0"], "target_count", "error: --targets must be an integer >= 1 (got 0)", id="targets"),
    ],
)
def test_the_cli_writes_the_field_as_its_flag(argv, field, flag_words, tmp_path, capsys):
    """The library's message names the field; ``sonarsim dataset`` prints it with the flag that sets
    the field (``FIELD_FLAGS``), one line, exit 2."""
    from sonarsim.cli import FIELD_FLAGS, main

    assert FIELD_FLAGS[field] == argv[0]
    status = main(["dataset", "--out", str(tmp_path / "store"), "--device", "cpu", "--no-progress", *argv])
    err = capsys.readouterr().err
    assert status == 2 and err.startswith(flag_words) and err.count("\n") == 1 and field not in err


def test_the_config_records_the_ranges_and_reads_old_configs():
    ranges = SceneRanges(size_spread=1.3, burial_fraction=(0.1, 0.6))
    config = DatasetConfig(target_count=4, scene=ranges)
    data = config.to_dict()
    assert data["scene"]["size_spread"] == 1.3 and data["scene"]["burial_fraction"] == [0.1, 0.6]
    assert DatasetConfig.from_dict(data) == config
    assert SceneRanges().describe() == "easy preset"
    assert DatasetConfig().scene.describe() == "physical preset"  # the dataset's default ranges
    assert ranges.describe() == "size_spread 1.3, burial_fraction [0.1, 0.6]"
    old = DatasetConfig(target_count=4, sonar=SonarConfig()).to_dict()  # the legacy model made those stores
    del old["scene"]  # a store made before the ranges were settings
    assert DatasetConfig.from_dict(old).scene == SceneRanges()
    target = draw_target(config, 2).scene.target
    assert target.burial_m >= 0.1 * target_height_m(target.class_name, target.dims_m) - 1e-12


def test_identity_of_a_store_from_before_the_ranges(tmp_path):
    """A store whose config has no 'scene' has the easy ranges: it matches them, refuses others, and
    the refusal of the (physical) default says how to finish it."""
    from sonarsim import __version__
    import json

    old = json.loads(json.dumps(DatasetConfig(target_count=4, scene=SceneRanges()).to_dict()))
    del old["scene"]
    attrs = {"version": __version__, "config": old}
    check_identity(tmp_path, attrs, DatasetConfig(target_count=4, scene=SceneRanges()))
    with pytest.raises(DatasetError, match="scene.size_spread 1, not 1.5.*add difficulty easy") as knob:
        check_identity(tmp_path, attrs, DatasetConfig(target_count=4, scene=SceneRanges(size_spread=1.5)))
    assert knob.value.fields == ("scene.size_spread", "difficulty", "out_path") and "--" not in str(knob.value)
    # two whole presets: the refusal names the presets, not the first knob in which they differ
    with pytest.raises(DatasetError, match="made with difficulty easy, not difficulty physical; "
                                           "add difficulty easy to finish it") as refused:
        check_identity(tmp_path, attrs, DatasetConfig(target_count=4))
    assert "size_spread" not in str(refused.value) and refused.value.fields == ("difficulty", "out_path")


def test_command_line_presets_and_knobs():
    from sonarsim.cli import build_parser, dataset_config_from_args
    from sonarsim.world.scene import DIFFICULTIES

    def config(*flags):
        return dataset_config_from_args(build_parser().parse_args(["dataset", "--out", "x", *flags]))

    assert config().scene == DIFFICULTIES["physical"].scene == DatasetConfig().scene
    assert config().sonar == SonarConfig.physical()
    assert config("--difficulty", "easy").scene == SceneRanges()
    # a knob replaces the preset's value and keeps the rest
    tilted = config("--difficulty", "calibrated", "--tilt-scale", "2").scene
    assert tilted.tilt_scale == 2.0 and tilted.view_noise_level == (0.004, 10.0) and tilted.size_spread == 1.15
    assert config("--tilt-scale", "2").scene == dataclasses.replace(DIFFICULTIES["physical"].scene, tilt_scale=2.0)
    assert config("--difficulty", "easy", "--noise-level", "0.01").sonar.noise_level == 0.01
    assert config("--difficulty", "calibrated").sonar.noise_level == 0.002
    with pytest.raises(ConfigError, match="--noise-level sets one level for every view"):
        config("--difficulty", "calibrated", "--noise-level", "0.01")


def test_the_default_config_is_one_preset_whole():
    """DatasetConfig()'s ranges and sonar model are the default preset's both, so that changing
    ``DEFAULT_DIFFICULTY`` cannot pair one preset's scenes with another's sonar model."""
    from sonarsim.world.scene import DEFAULT_DIFFICULTY, DIFFICULTIES

    config = DatasetConfig()
    assert config.scene == DIFFICULTIES[DEFAULT_DIFFICULTY].scene
    assert config.sonar == DIFFICULTIES[DEFAULT_DIFFICULTY].sonar_config()
    assert DIFFICULTIES["physical"].sonar_config() != DIFFICULTIES["calibrated"].sonar_config()  # the check can fail


def test_each_difficulty_is_one_frozen_preset_of_ranges_and_sonar():
    """Each difficulty is one frozen object holding its scene ranges and its sonar model: the physical
    preset renders with ``SonarConfig.physical()``, the legacy ones with ``SonarConfig()``; sonar
    changes replace fields of the preset's model; the default dataset config is the default preset's;
    an unknown name is refused with the config field's name (``difficulty``), not a flag's."""
    from sonarsim.world.scene import DEFAULT_DIFFICULTY, DIFFICULTIES, DifficultyPreset, difficulty_preset

    assert sorted(DIFFICULTIES) == ["calibrated", "easy", "physical"]
    for name, preset in DIFFICULTIES.items():
        assert isinstance(preset, DifficultyPreset) and preset.name == name and difficulty_preset(name) is preset
        with pytest.raises(dataclasses.FrozenInstanceError):
            preset.scene = SceneRanges()
    assert DIFFICULTIES["physical"].sonar == SonarConfig.physical()
    assert DIFFICULTIES["easy"].sonar == DIFFICULTIES["calibrated"].sonar == SonarConfig()
    assert DIFFICULTIES["easy"].scene == SceneRanges()
    assert DIFFICULTIES["physical"].sonar_config(rays_per_bin=2, range_mode="ground") == \
        SonarConfig.physical(rays_per_bin=2, range_mode="ground")
    assert DIFFICULTIES["easy"].sonar_config(noise_level=0.01) == SonarConfig(noise_level=0.01)
    default = DatasetConfig()
    assert (default.scene, default.sonar) == (DIFFICULTIES[DEFAULT_DIFFICULTY].scene, DIFFICULTIES[DEFAULT_DIFFICULTY].sonar)
    with pytest.raises(ConfigError, match=r"^difficulty must be one of calibrated, easy, physical \(got 'hard'\)$"):
        difficulty_preset("hard")


@pytest.mark.parametrize("command", ["render", "gallery"])
def test_view_commands_default_to_the_default_difficulty(command):
    """``render`` and ``gallery`` take the same default preset as ``dataset`` (the physical one)."""
    from sonarsim.cli import build_parser
    from sonarsim.world.scene import DEFAULT_DIFFICULTY

    extra = ["--out", "x.npz"] if command == "render" else []
    assert build_parser().parse_args([command, *extra]).difficulty == DEFAULT_DIFFICULTY
