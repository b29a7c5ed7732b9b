"""benchmarks/difficulty_sweep.py --collect: the store's ranges are checked, the verdict follows the targets."""

import importlib.util
import json
from pathlib import Path

import pytest

from sonarsim.cli import build_parser, dataset_config_from_args
from sonarsim.world.scene import DIFFICULTIES
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)

_PATH = Path(__file__).resolve().parent.parent / "benchmarks" / "difficulty_sweep.py"
_spec = importlib.util.spec_from_file_location("difficulty_sweep", _PATH)
difficulty_sweep = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(difficulty_sweep)


def _candidate_run(out: Path, name: str, accuracies: dict, *, made_as: str | None = None) -> None:
    """OUT/NAME laid out as the sweep leaves it: a store recording the flags of `made_as`, sidecars, test results."""
    import zarr

    folder = out / name
    store = make_toy_store(folder / "store", target_count=30)
    flags = difficulty_sweep.candidate_flags(made_as or name)
    config = dataset_config_from_args(build_parser().parse_args(["dataset", "--out", "x", "--targets", "30", *flags]))
    zarr.open_group(str(store), mode="r+").attrs["config"] = json.loads(json.dumps(config.to_dict()))
    for model, (one, six) in accuracies.items():
        sidecar = {"training_config": {"batch_size": 8, "time_limit_s": None, "model": {"encoder": {"stage_blocks": [1, 1, 1, 1]}}},
                   "epochs": 30, "epochs_run": 30, "best_epoch": 29, "device": "cpu", "training_seconds": 1.0}
        (folder / f"{model}.json").write_text(json.dumps(sidecar))
        metrics = {str(k): {"accuracy": one + (six - one) * (k - 1) / 5} for k in range(1, 7)}
        (folder / f"{model}.test.json").write_text(json.dumps({"metrics": metrics, "device": "cpu", "commit": "0" * 40}))


def test_collect_verdict_follows_the_targets(tmp_path):
    # The toy store's test split has 6 targets, classes rock, cylinder, cone, block, pyramid, rock: majority share 1/3.
    _candidate_run(tmp_path, "light-noisy", {"sv": (0.75, 0.93), "gmvatr-avg": (0.70, 0.92)})
    _candidate_run(tmp_path, "mild-noisier", {"sv": (0.75, 0.93), "gmvatr-avg": (0.70, 0.85)})
    _candidate_run(tmp_path, "noisy", {"sv": (0.85, 0.97), "gmvatr-avg": (0.70, 0.95)})
    md = tmp_path / "table.md"
    assert difficulty_sweep.main(["--out", str(tmp_path), "--only", "light-noisy", "mild-noisier", "noisy",
                                  "--collect", "--md", str(md)]) == 0
    rows = {row["candidate"]: row for row in json.loads((tmp_path / "sweep.json").read_text())["rows"]}
    assert rows["light-noisy"]["calibrated"]            # both single views in 0.6..0.8, six views >= 0.9
    assert not rows["mild-noisier"]["calibrated"]       # six views below 0.9
    assert not rows["noisy"]["calibrated"]              # SV's single view above 0.8
    assert rows["light-noisy"]["sv"]["training"]["batch_size"] == 8
    text = md.read_text()
    assert "tabulated with `--collect`" in text and "| light-noisy |" in text and "batch 8, 30 of 30 epochs" in text


def test_collect_refuses_a_store_made_with_other_ranges(tmp_path):
    _candidate_run(tmp_path, "light-noisy", {"sv": (0.75, 0.93), "gmvatr-avg": (0.70, 0.92)}, made_as="mild")
    with pytest.raises(SystemExit, match="not made with the flags of candidate 'light-noisy'"):
        difficulty_sweep.main(["--out", str(tmp_path), "--only", "light-noisy", "--collect"])


def test_collect_names_what_is_missing(tmp_path):
    _candidate_run(tmp_path, "noisy", {"sv": (0.75, 0.93)})
    with pytest.raises(SystemExit, match="gmvatr-avg.json is missing"):
        difficulty_sweep.main(["--out", str(tmp_path), "--only", "noisy", "--collect"])


#: The ranges of the candidate the GPU sweep judged in the band (results/performance/difficulty_sweep_gpu.md,
#: row light-snr-10: --size-spread 1.15 --tilt-scale 1.5 --burial 0 0.48 --terrain-amplitude-scale 1.5
#: --mu-jitter 0.45 1.6 --view-noise 0.004 10 on the easy ranges).
JUDGED_LIGHT_SNR_10 = dict(size_spread=1.15, tilt_scale=1.5, burial_fraction=(0.0, 0.48), terrain_amplitude_scale=1.5,
                           mu_jitter=(0.45, 1.6), view_noise_level=(0.004, 10.0))
#: The first ranges, on which assets/ was trained: burial up to 40%, backscatter +-50%, no per-view noise.
EASY = dict(size_spread=1.0, tilt_scale=1.0, burial_fraction=(0.0, 0.4), terrain_amplitude_scale=1.0,
            mu_jitter=(0.5, 1.5), view_noise_level=None)


def _scene_of(*flags: str):
    args = build_parser().parse_args(["dataset", "--out", "x", *flags])
    return dataset_config_from_args(args).scene


def test_the_calibrated_preset_is_the_sweep_candidate_that_was_judged():
    """``--difficulty calibrated`` and the sweep's light-snr-10 candidate are both the ranges recorded
    in the sweep's results table (the default was this preset until the physical one replaced it)."""
    from sonarsim import SceneRanges

    judged = SceneRanges(**JUDGED_LIGHT_SNR_10)
    assert _scene_of() == DIFFICULTIES["physical"].scene != judged  # the default is the physical preset now
    assert _scene_of("--difficulty", "calibrated") == judged
    assert _scene_of(*difficulty_sweep.candidate_flags("light-snr-10")) == judged


def test_the_sweep_base_is_the_easy_ranges():
    """The sweep's base candidate and ``--difficulty easy`` are the first, documented ranges."""
    from sonarsim import SceneRanges

    assert _scene_of(*difficulty_sweep.candidate_flags("base")) == SceneRanges(**EASY)
    assert _scene_of("--difficulty", "easy") == SceneRanges(**EASY)
