"""Dataset-store integrity: records bound to their target and store, images a store can hold, and a
store creation that a kill cannot leave half made.

- Swapped or foreign shards: every completion record binds its target's index and the store's
  config (``integrity.store_key``), so ``verify`` fails them with its default options and a rerun
  names them and renders them again, instead of blaming the renderer.
- Values a float16 store cannot hold are refused before a store exists (an impossible noise level)
  or before a shard is written (anything else non-finite, negative or beyond float16), while the
  brightest highlight a sonar records is kept.
- A job killed (SIGKILL, SIGINT) at any step of the store's creation leaves a directory that the
  next run makes again, to the bytes of an uninterrupted run, and that ``verify`` answers in one line.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sonarsim import DatasetError, SonarConfig
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.dataset import StoreLayout
from sonarsim.core.errors import ConfigError
from sonarsim.world.scene import DIFFICULTIES
from test_sonarsim_dataset import assert_same_store, error_lines, run_cli

REPO_ROOT = Path(__file__).resolve().parents[1]
CHEAP = SonarConfig(rays_per_bin=1, along_track_rays=1)
CONFIG = DatasetConfig(target_count=8, view_count=2, seed=4, sonar=CHEAP, scene=DIFFICULTIES["calibrated"].scene)
FLAGS = ["--targets", "8", "--views", "2", "--seed", "4", "--difficulty", "calibrated", "--rays-per-bin", "1",
         "--along-track-rays", "1", "--device", "cpu", "--no-progress", "--shard-targets", "4"]
TARGET_FILES = ("images/c/{}/0/0/0", "labels/c/{}/0/0/0", "checksum/c/{}/0")


@pytest.fixture(scope="module")
def reference(tmp_path_factory, cpu_kernels) -> Path:
    """CONFIG made in one uninterrupted run: 8 targets in two shards of 4."""
    path = tmp_path_factory.mktemp("integrity") / "ds"
    generate_dataset(CONFIG, path, device="cpu", shard_targets=4)
    return path


@pytest.fixture
def swapped(reference, tmp_path) -> Path:
    """A copy of the reference whose two shards swapped places, each with its checksum file."""
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    for pattern in TARGET_FILES:
        a, b = out / pattern.format(0), out / pattern.format(1)
        a.rename(a.with_name("swap"))
        b.rename(a)
        a.with_name("swap").rename(b)
    return out


# -- records bound to their target and store ------------------------------------------------------

def test_verify_fails_swapped_shards_with_default_samples(swapped, tmp_path):
    """`sonarsim verify` (default --samples) on the swapped store: exit 1, both moves named."""
    done = run_cli("verify", str(swapped), "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "targets 0..3 hold the data of targets 4..7 (their files were swapped or moved)" in done.stdout
    assert "targets 4..7 hold the data of targets 0..3" in done.stdout
    assert "OK: no problems found" not in done.stdout


def test_rerun_names_the_swap_and_repairs_it(swapped, reference):
    """A dataset rerun on the swapped store warns with the moves (not 'the renderer changed'),
    renders both shards again and ends equal to the uninterrupted store."""
    warnings: list[str] = []
    summary = generate_dataset(CONFIG, swapped, device="cpu", log=warnings.append)
    assert summary.repaired_targets == 8, warnings
    assert any("targets 0..3 hold the data of targets 4..7" in w for w in warnings), warnings
    assert_same_store(reference, swapped)


def test_shard_from_another_store_is_refused(reference, tmp_path):
    """A shard copied from a store of another config (seed), in the same place and of the same
    shape: its records name no target of this store, so verify fails it and a rerun repairs it."""
    from sonarsim.dataset.verify import verify_dataset

    other = tmp_path / "other"
    generate_dataset(DatasetConfig(target_count=4, view_count=2, seed=5, sonar=CHEAP, scene=CONFIG.scene), other,
                     device="cpu", shard_targets=4)
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    for pattern in TARGET_FILES:
        shutil.copyfile(other / pattern.format(0), out / pattern.format(0))
    report = verify_dataset(out, samples=0)
    details = [d for c in report.checks if not c.ok for d in c.details]
    assert not report.ok and len(details) == 4, details
    assert all("holds a record of no target of this store" in d for d in details), details
    summary = generate_dataset(CONFIG, out, device="cpu")
    assert summary.repaired_targets == 4
    assert_same_store(reference, out)


def test_record_binds_index_store_and_bytes():
    """The record changes with the target's index, the store's config and each byte of the chunk."""
    from sonarsim.dataset import store_key, target_record

    images = np.zeros((2, 4, 4), np.float16)
    labels = np.zeros((2, 4, 4), np.uint8)
    key = store_key(CONFIG)
    base = target_record(key, 3, images, labels)
    assert np.all(base != 0)
    changed = images.copy()
    changed[1, 2, 3] = np.float16(2.0**-24)  # the smallest float16 step
    others = [target_record(key, 4, images, labels), target_record(store_key(DatasetConfig(seed=5)), 3, images, labels),
              target_record(key, 3, changed, labels)]
    for other in others:
        assert not np.array_equal(other[:2], base[:2])


def test_older_format_is_refused_everywhere(reference, tmp_path):
    """A store of format 1 (records that bind no index): dataset, verify and learn refuse it, in
    one line saying to make it again; nothing is changed."""
    from learn.dataset.store import open_store
    from learn.core.errors import DatasetError as LearnDatasetError
    from sonarsim.dataset.verify import verify_dataset

    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    meta = json.loads((out / "zarr.json").read_text())
    meta["attributes"]["format"] = "sonarsim-dataset/1"
    (out / "zarr.json").write_text(json.dumps(meta))
    before = {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}
    with pytest.raises(DatasetError, match="format sonarsim-dataset/1, which this sonarsim does not read"):
        generate_dataset(CONFIG, out, device="cpu")
    assert verify_dataset(out, samples=0).format().startswith("FAILED: ")
    assert "make it again" in verify_dataset(out, samples=0).format()
    with pytest.raises(LearnDatasetError, match="make it again"):
        open_store(out)
    assert {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()} == before


# -- values a store can hold ----------------------------------------------------------------------

def test_overflowing_noise_level_is_refused_before_a_store_exists(tmp_path):
    """`dataset --difficulty easy --noise-level 1e30` (float16): exit 2, one line naming the noise
    level and float16's limit; no store is created."""
    out = tmp_path / "ds"
    done = run_cli("dataset", "--out", str(out), "--targets", "2", "--views", "1", "--difficulty", "easy",
                   "--noise-level", "1e30", "--device", "cpu", "--no-progress", cwd=tmp_path)
    lines = error_lines(done.stderr)
    assert done.returncode == 2 and len(lines) == 1, done.stdout + done.stderr
    assert "noise level (--noise-level) 1e+30" in lines[0] and "65504" in lines[0] and "--dtype float32" in lines[0]
    assert not out.exists()


@pytest.mark.parametrize("changes, words", [
    pytest.param({"sonar": CHEAP.replace(noise_level=1e30)}, "noise level (--noise-level) 1e+30", id="noise-level"),
    pytest.param({"sonar": CHEAP.replace(noise_level=2000.0)}, "noise level (--noise-level) 2000", id="noise-level-tail"),
    pytest.param({"sonar": CHEAP, "scene": dataclasses.replace(DIFFICULTIES["calibrated"].scene, view_noise_level=(0.01, 1e6))},
                 "per-view noise level (--view-noise MAX) 1e+06", id="view-noise"),
    pytest.param({"sonar": SonarConfig.physical(saturation=1e6, physics_version="physical")}, "sonar.saturation 1e+06",
                 id="saturation"),  # version "physical" clips at the saturation; "physical-2" keeps linear values
])
def test_config_that_overflows_float16_is_refused(changes, words):
    """Every setting whose images float16 cannot hold is refused by the config; float32 accepts it."""
    with pytest.raises(ConfigError, match="dtype float16 cannot hold these images") as info:
        DatasetConfig(**changes)
    assert words in str(info.value)
    DatasetConfig(dtype="float32", **changes)


@pytest.mark.parametrize("value, why", [
    pytest.param(np.inf, "is not finite", id="inf"),
    pytest.param(np.nan, "is not finite", id="nan"),
    pytest.param(1e5, "exceeds float16's largest value 65504", id="float16-overflow"),
    pytest.param(-1.0, "is negative", id="negative"),
])
def test_unit_with_an_unstorable_value_is_not_written(tmp_path, value, why):
    """write_unit refuses a unit holding one bad pixel, naming its target, view, ping and bin, and
    writes no file of the unit (the target stays to do: the store is resumable)."""
    from sonarsim.dataset.writer import unit_folders, write_unit

    layout = StoreLayout(4)
    images = np.ones((4, 2, 8, 8), np.float32)
    images[2, 1, 5, 6] = value
    unit_folders(tmp_path, layout, [1])
    with pytest.raises(DatasetError, match=f"target 6 view 1: intensity .* at ping 5, bin 6 {why}"):
        write_unit(tmp_path, layout, 1, images, np.zeros(images.shape, np.uint8), "float16", bytes(16))
    assert [p for p in tmp_path.rglob("*") if p.is_file()] == []


def test_brightest_legitimate_values_are_kept(tmp_path, cpu_kernels):
    """A highlight at float16's top (65000) is written; the physical preset (specular targets) is a
    valid float16 config, its receiver saturation below float16's limit, and a store of it is
    complete with every pixel at most the saturation."""
    import zarr

    from sonarsim.dataset.writer import unit_folders, write_unit
    from sonarsim.world.scene import DIFFICULTIES
    from sonarsim.core.storable import FLOAT16_MAX

    layout = StoreLayout(4)
    images = np.full((4, 1, 8, 8), 65000.0, np.float32)
    unit_folders(tmp_path / "u", layout, [0])
    write_unit(tmp_path / "u", layout, 0, images, np.zeros(images.shape, np.uint8), "float16", bytes(16))

    sonar = DIFFICULTIES["physical"].sonar_config(rays_per_bin=1, along_track_rays=1)
    assert sonar.saturation < FLOAT16_MAX
    config = DatasetConfig(target_count=3, view_count=2, seed=2, sonar=sonar, scene=DIFFICULTIES["physical"].scene,
                           class_weights=(1, 0, 0, 0, 0))  # cylinders: the brightest broadside glints
    summary = generate_dataset(config, tmp_path / "ds", device="cpu")
    stored = zarr.open_group(str(tmp_path / "ds"), mode="r")["images"][...]
    assert summary.complete and np.isfinite(stored).all() and stored.max() <= sonar.saturation


# -- a kill during the store's creation -----------------------------------------------------------

_KILLER = r"""
import asyncio, os, signal, sys
mode, count, action = sys.argv[1], int(sys.argv[2]), sys.argv[3]
calls = [0]

def hit():
    calls[0] += 1
    if calls[0] == count:
        if action == "kill":
            os._exit(9)
        os.kill(os.getpid(), signal.SIGINT)  # Ctrl-C: KeyboardInterrupt in the main thread

if mode in ("zarr-write", "zarr-write-late"):  # after the count-th file zarr writes (zarr.json first)
    from zarr.storage import LocalStore
    original = LocalStore.set
    async def counted(self, key, value, *args, **kwargs):
        mine = calls[0] + 1
        if mode == "zarr-write-late" and mine > count:
            await asyncio.sleep(0.3)  # the writes beside the interrupted one land after it, in flight
        await original(self, key, value, *args, **kwargs)
        hit()
        await asyncio.sleep(0.2)  # let the signal reach the main thread here
    LocalStore.set = counted
elif mode == "rename":  # after the count-th rename out of the staging folder
    original_rename = os.rename
    def rename(src, dst, *args, **kwargs):
        original_rename(src, dst, *args, **kwargs)
        if ".creating" in str(src):
            hit()
    os.rename = rename
elif mode == "rmdir":  # before the empty staging folder is removed
    original_rmdir = os.rmdir
    def rmdir(path, *args, **kwargs):
        if str(path).endswith(".creating"):
            hit()
        original_rmdir(path, *args, **kwargs)
    os.rmdir = rmdir
from sonarsim.cli import main
sys.exit(main(sys.argv[4:]))
"""


@pytest.mark.parametrize("mode, count, action", [
    pytest.param("zarr-write", 1, "kill", id="kill-as-zarr.json-appears"),
    pytest.param("zarr-write", 2, "kill", id="kill-at-second-write"),
    pytest.param("zarr-write", 1, "sigint", id="sigint-as-zarr.json-appears"),
    pytest.param("zarr-write", 3, "sigint", id="sigint-at-third-write"),
    pytest.param("zarr-write-late", 3, "sigint", id="sigint-with-writes-in-flight"),
    pytest.param("zarr-write", 20, "kill", id="kill-among-the-arrays"),
    pytest.param("zarr-write", 40, "kill", id="kill-among-the-metadata-chunks"),
    pytest.param("rename", 3, "kill", id="kill-while-moving-into-place"),
    pytest.param("rmdir", 1, "kill", id="kill-before-staging-removed"),
])
def test_killed_creation_is_made_again(reference, tmp_path, mode, count, action):
    """The job stopped at a step of the store's creation (SIGKILL or Ctrl-C, exit 130 and no
    traceback); `verify` on a directory left without its zarr.json answers in one line; the same
    command then completes the store, equal byte for byte to an uninterrupted run."""
    out = tmp_path / "ds"
    job = subprocess.run([sys.executable, "-c", _KILLER, mode, str(count), action, "dataset", "--out", str(out), *FLAGS],
                         cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert job.returncode == (9 if action == "kill" else 130), job.stderr
    assert "Traceback" not in job.stderr, job.stderr
    if action == "sigint":  # one line, and the staging folder gone (zarr's writes in flight settled first)
        lines = [line for line in job.stderr.splitlines() if line.strip() and "CUDA" not in line]
        assert lines == ["error: interrupted"], job.stderr
        assert not (out / ".creating").exists()
    if out.exists() and not (out / "zarr.json").exists():
        check = run_cli("verify", str(out), "--samples", "0", cwd=tmp_path)
        lines = [line for line in (check.stdout + check.stderr).splitlines() if line.strip() and "CUDA" not in line]
        assert check.returncode != 0 and len(lines) == 1, check.stdout + check.stderr
        assert "creation did not finish" in lines[0] and "run the same" in lines[0], lines
    done = run_cli("dataset", "--out", str(out), *FLAGS, cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    assert_same_store(reference, out)


def test_half_made_store_is_one_line_for_every_reader(tmp_path):
    """A directory left by a killed creation (staging folder, some arrays moved, no zarr.json):
    verify and learn each answer in one line that says so, neither a traceback."""
    from learn.dataset.store import open_store
    from learn.core.errors import DatasetError as LearnDatasetError

    out = tmp_path / "ds"
    (out / ".creating" / "images").mkdir(parents=True)
    (out / ".creating" / "zarr.json").write_text("{}")
    (out / "classes").mkdir()
    check = run_cli("verify", str(out), "--samples", "0", cwd=tmp_path)
    assert check.returncode == 1 and check.stdout.count("\n") == 1 and "creation did not finish" in check.stdout
    with pytest.raises(LearnDatasetError, match="creation did not finish"):
        open_store(out)


def test_swath_waterfall_that_overflows_float16_is_refused(tmp_path):
    """The other float16 writer: a survey swath with an impossible noise level is refused with one
    line (no store in place) in float16, and written in float32."""
    from sonarsim.survey.spec import SurveyLine, SurveySpec, SwathConfig, VehicleMotion
    from sonarsim.survey.store import render_survey
    from sonarsim.world.terrain import TerrainSpec

    config = SwathConfig(motion=VehicleMotion.still(), noise_level=1e30)
    spec = SurveySpec(lines=(SurveyLine((50.0, 50.0), (50.0, 50.5)),), terrain=TerrainSpec(kind="flat", amplitude_m=0.0),
                      region_m=(0, 0, 100, 100))
    with pytest.raises(DatasetError, match=r"line 0 port ping \d+: intensity .* exceeds float16's largest value") as info:
        render_survey(spec, config, tmp_path / "survey.zarr", device="cpu")
    assert "\n" not in str(info.value) and not (tmp_path / "survey.zarr").exists()
    render_survey(spec, config, tmp_path / "wide.zarr", device="cpu", dtype="float32")
    assert (tmp_path / "wide.zarr" / "zarr.json").is_file()


def test_store_key_is_that_of_the_settings_not_their_spelling():
    """Equal configs give one key however their numbers are spelled (3 or 3.0), and the key of the
    config read back from a store's attrs equals the key of the config that made it."""
    from sonarsim.dataset import store_key

    spelled = [store_key(DatasetConfig(sonar=SonarConfig(altitude_m=h))) for h in (3, 3.0)]
    assert spelled[0] == spelled[1]
    assert store_key(DatasetConfig.from_dict(json.loads(json.dumps(CONFIG.to_dict())))) == store_key(CONFIG)
    assert store_key(DatasetConfig(seed=1)) != store_key(DatasetConfig(seed=2))


def test_job_stopped_by_an_unstorable_value_leaves_a_resumable_store(reference, tmp_path, monkeypatch):
    """A job whose second shard holds an infinite pixel stops with one line naming the target; the
    first shard stays written, the second is not, and the same job without the fault (rerun)
    renders the second shard only and equals the uninterrupted store."""
    from sonarsim.dataset import writer

    original = writer.write_unit

    def faulty(root, layout, unit, images, labels, dtype, key):
        if unit == 1:
            images = images.copy()
            images[1, 0, 7, 9] = np.inf
        return original(root, layout, unit, images, labels, dtype, key)

    out = tmp_path / "ds"
    monkeypatch.setattr(writer, "write_unit", faulty)
    with pytest.raises(DatasetError, match="target 5 view 0: intensity inf at ping 7, bin 9 is not finite") as info:
        generate_dataset(CONFIG, out, device="cpu", shard_targets=4)
    assert "\n" not in str(info.value)
    assert (out / "checksum/c/0/0").is_file() and not (out / "images/c/1/0/0/0").exists()
    monkeypatch.setattr(writer, "write_unit", original)
    summary = generate_dataset(CONFIG, out, device="cpu")
    assert summary.rendered_targets == 4 and summary.reused_targets == 4
    assert_same_store(reference, out)


@pytest.mark.parametrize("dtype", ["float16", "float32", "<f2", ">f4"])
def test_image_checks_from_the_bits_agree_with_numpy(dtype):
    """``image_value_problem`` (exponent and sign bits) names the same problem as ``np.isfinite``
    and ``< 0`` on every edge value: zeros of both signs, subnormals, the largest finite, inf, NaN."""
    from sonarsim.dataset.integrity import image_value_problem

    info = np.finfo(np.dtype(dtype))
    edges = [0.0, -0.0, float(info.smallest_subnormal), -float(info.smallest_subnormal), float(info.tiny), 1.0,
             float(info.max), -float(info.max), np.inf, -np.inf, np.nan, -1.5]
    rng = np.random.default_rng(5)
    for _ in range(200):
        picked = rng.choice(len(edges), size=rng.integers(1, 6))
        images = np.abs(rng.normal(size=(2, 3, 4))).astype(dtype)
        flat = images.reshape(-1)
        flat[rng.choice(flat.size, size=len(picked), replace=False)] = [edges[i] for i in picked]
        values = images.astype(np.float64)
        expected = ("holds non-finite values" if not np.all(np.isfinite(values)) else
                    "holds negative intensities" if np.any(values < 0) else None)
        assert image_value_problem(images) == expected, [edges[i] for i in picked]
