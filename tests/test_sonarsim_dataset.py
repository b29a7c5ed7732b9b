"""Dataset generation: layout, reproducibility, resume after a kill, refusals, bad arguments, Ray.

Stores are tiny (a few targets, 2-3 views) and most use one ray per pixel so the suite stays fast
on two CPU cores; the image size stays 120 x 120 as the layout promises. They are sharded with 4
targets per shard file, so that 8 targets make two shards; the first layout (one file per chunk),
sharded against unsharded, the lock and the refusals of damaged stores have test_dataset_*.py.
They name the calibrated preset (the legacy sonar model, which CHEAP_SONAR is) rather than the
default: what they test, the store's mechanics, does not depend on the preset.
"""

import dataclasses
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from sonarsim import CLASS_NAMES, DatasetError, SceneRanges, SonarConfig, sample_scene
from sonarsim.world.scene import DIFFICULTIES
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.dataset import (
    StoreLayout,
    draw_target,
    read_records,
    speckle_seed,
    split_codes,
    split_counts,
    store_key,
    target_record,
)

CHEAP_SONAR = SonarConfig(rays_per_bin=1, along_track_rays=1)
CHEAP_FLAGS = ["--difficulty", "calibrated", "--rays-per-bin", "1", "--along-track-rays", "1"]
CALIBRATED = DIFFICULTIES["calibrated"].scene
LOOKS = SonarConfig().speckle_looks
SMALL = DatasetConfig(target_count=8, view_count=3, seed=3, sonar=CHEAP_SONAR, scene=CALIBRATED)
SHARDS = 4
SMALL_FLAGS = ["--targets", "8", "--views", "3", "--seed", "3", *CHEAP_FLAGS, "--device", "cpu", "--shard-targets", "4"]


def store_bytes(path: Path) -> dict[str, bytes]:
    """Every file of a store but the root zarr.json (whose attrs record when and how it was made)."""
    files = {}
    for file in sorted(path.rglob("*")):
        rel = file.relative_to(path).as_posix()
        if file.is_file() and rel != "zarr.json":
            files[rel] = file.read_bytes()
    return files


def assert_same_store(a: Path, b: Path) -> None:
    """Same files with the same bytes, and the same identity attributes."""
    import zarr

    files_a, files_b = store_bytes(a), store_bytes(b)
    assert sorted(files_a) == sorted(files_b)
    differing = [name for name in files_a if files_a[name] != files_b[name]]
    assert not differing, f"files differ: {differing[:5]}"
    attrs_a, attrs_b = dict(zarr.open_group(str(a), mode="r").attrs), dict(zarr.open_group(str(b), mode="r").attrs)
    for key in ("config", "format", "class_names", "version", "complete"):
        assert attrs_a[key] == attrs_b[key], key


def run_cli(*args, cwd, timeout=300):
    return subprocess.run([sys.executable, "-m", "sonarsim", *args], cwd=cwd, capture_output=True, text=True, timeout=timeout)


def error_lines(stderr: str) -> list[str]:
    """stderr lines other than Warp's notice that no CUDA driver exists on a CPU machine."""
    return [line for line in stderr.splitlines() if line.strip() and "CUDA driver" not in line]


def run_main(args, capsys) -> tuple[int, list[str]]:
    """Run the CLI in this process (fast); returns (exit status, stderr lines)."""
    from sonarsim.cli import main

    try:
        rc = main(args)
    except SystemExit as exc:  # argparse's own errors
        rc = exc.code
    return rc, error_lines(capsys.readouterr().err)


@pytest.fixture(scope="module")
def reference(tmp_path_factory, cpu_kernels) -> Path:
    """The SMALL store made in one uninterrupted in-process run, 5 targets per launch."""
    path = tmp_path_factory.mktemp("reference") / "ds"
    summary = generate_dataset(SMALL, path, device="cpu", batch_targets=5, shard_targets=SHARDS)
    assert summary.complete and summary.rendered_targets == SMALL.target_count
    return path


def test_layout_readable_with_zarr_alone(reference):
    """The store is a Zarr v3 group with the promised arrays, dtypes, chunks and attributes."""
    import zarr

    g = zarr.open_group(str(reference), mode="r")
    n, k = SMALL.target_count, SMALL.view_count
    expected = {
        "images": ((n, k, 120, 120), np.float16, (1, k, 120, 120)),
        "labels": ((n, k, 120, 120), np.uint8, (1, k, 120, 120)),
        "classes": ((n,), np.int64, None),
        "thetas_deg": ((n, k), np.float32, None),
        "volume_m3": ((n,), np.float32, None),
        "split": ((n,), np.uint8, None),
        "dims_m": ((n, 3), np.float32, None),
        "yaw_deg": ((n,), np.float32, None),
        "tilt_deg": ((n,), np.float32, None),
        "burial_m": ((n,), np.float32, None),
        "terrain_seed": ((n,), np.int64, None),
        "mu_target": ((n,), np.float32, None),
        "mu_seabed": ((n,), np.float32, None),
        "checksum": ((n, 3), np.uint64, (1, 3)),
    }
    for name, (shape, dtype, chunks) in expected.items():
        array = g[name]
        assert array.shape == shape and array.dtype == dtype, name
        if chunks:
            assert array.chunks == chunks, name
    attrs = dict(g.attrs)
    assert attrs["class_names"] == list(CLASS_NAMES)
    assert attrs["complete"] is True and attrs["seed"] == 3
    assert attrs["config"]["target_count"] == n and attrs["config"]["sonar"]["rays_per_bin"] == 1
    assert attrs["config"]["dtype"] == "float16" and len(attrs["config"]["class_weights"]) == 5
    assert attrs["version"] and attrs["commit"]
    run = attrs["runs"][-1]
    assert run["device"] == "cpu" and run["batch_targets"] == 5 and run["views_per_s"] > 0
    assert "device" not in attrs["config"] and "batch_targets" not in attrs["config"]

    images, labels = g["images"][:], g["labels"][:]
    assert np.all(np.isfinite(images)) and images.min() >= 0 and images.max() > 0
    assert labels.max() <= 3 and np.any(labels == 1) and np.any(labels == 2)
    thetas = g["thetas_deg"][:]
    assert np.all((thetas[:, 0] >= 0) & (thetas[:, 0] < 360))
    for view in range(k):
        assert np.array_equal(thetas[:, view], (thetas[:, 0].astype(np.float64) + 360.0 * view / k).astype(np.float32))
    classes, dims = g["classes"][:], g["dims_m"][:]
    two_dims = np.isin(classes, [CLASS_NAMES.index("cylinder"), CLASS_NAMES.index("cone")])
    assert np.all(np.isnan(dims[two_dims, 2])) and not np.any(np.isnan(dims[~two_dims]))
    assert np.all(np.isfinite(dims[:, :2])) and np.all(g["volume_m3"][:] > 0)
    assert sorted(np.bincount(g["split"][:], minlength=3)) == sorted(split_counts(n))
    assert np.all(g["checksum"][:] != 0)


def test_documented_recipe_reproduces_a_target(reference):
    """Target n's scene and headings follow from default_rng([seed, 0, n]) as documented."""
    import zarr

    g = zarr.open_group(str(reference), mode="r")
    n = 5
    rng = np.random.default_rng([SMALL.seed, 0, n])
    cumulative = np.cumsum(SMALL.class_weights)
    class_index = int(np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right"))
    scene = sample_scene(rng, CLASS_NAMES[class_index], materials=SMALL.sonar.materials)
    theta0 = np.float32(rng.uniform(0, 360))
    assert g["classes"][n] == class_index
    assert g["thetas_deg"][n, 0] == theta0
    assert g["terrain_seed"][n] == scene.terrain.seed
    assert np.isclose(g["yaw_deg"][n], np.degrees(scene.target.yaw_rad))
    assert g["speckle_seed"][n, 2] == np.random.SeedSequence([SMALL.seed, 1, n, 2]).generate_state(1)[0] & 0x7FFFFFFF


def test_randomness_depends_on_seed_and_indices_only():
    """A target's draw does not depend on N; other seeds, targets and views draw other values."""
    small, large = SMALL, DatasetConfig(target_count=500, view_count=3, seed=3, sonar=CHEAP_SONAR, scene=CALIBRATED)
    for n in (0, 4, 7):
        a, b = draw_target(small, n), draw_target(large, n)
        assert a.scene == b.scene and np.array_equal(a.thetas_deg, b.thetas_deg)
        assert np.array_equal(a.speckle_seeds, b.speckle_seeds)
    assert draw_target(small, 1).scene != draw_target(DatasetConfig(target_count=8, seed=4), 1).scene
    seeds = {speckle_seed(3, n, k) for n in range(50) for k in range(6)}
    assert len(seeds) == 300
    # The split is exact and fixed by the seed.
    assert np.array_equal(split_codes(large), split_codes(DatasetConfig(target_count=500, view_count=6, seed=3)))
    assert not np.array_equal(split_codes(large), split_codes(DatasetConfig(target_count=500, seed=4)))


@pytest.mark.parametrize("count, expected", [(1, (1, 0, 0)), (8, (6, 1, 1)), (200, (140, 20, 40)), (8000, (5600, 800, 1600))])
def test_split_sizes(count, expected):
    """70/10/20 exactly (rounded), and every target in one split."""
    assert split_counts(count) == expected
    codes = split_codes(DatasetConfig(target_count=count, seed=1))
    assert tuple(np.bincount(codes, minlength=3)) == expected


def test_class_balance_and_weights():
    """By default about half the targets are rocks; --class-weights changes the balance."""
    config = DatasetConfig(target_count=3000, seed=11)
    classes = np.array([draw_target(config, n).class_index for n in range(config.target_count)])
    share = np.bincount(classes, minlength=5) / len(classes)
    assert abs(share[4] - 0.5) < 0.04 and np.all(np.abs(share[:4] - 0.125) < 0.03)
    cones = DatasetConfig(target_count=50, class_weights=(0, 1, 0, 0, 0))
    assert {draw_target(cones, n).class_index for n in range(50)} == {1}
    assert DatasetConfig(class_weights=(1, 1, 1, 1, 4)).class_weights == config.class_weights
    fifths = DatasetConfig(class_weights=(1, 1, 1, 1, 1))
    assert DatasetConfig.from_dict(fifths.to_dict()) == fifths  # normalised once, read back exactly


def test_batch_size_does_not_change_bytes(reference, tmp_path, device):
    """One target per launch writes the same bytes as five per launch (on each device)."""
    five = reference
    if device != "cpu":
        five = tmp_path / "five"
        generate_dataset(SMALL, five, device=device, batch_targets=5, shard_targets=SHARDS)
    generate_dataset(SMALL, tmp_path / "one", device=device, batch_targets=1, shard_targets=SHARDS)
    assert_same_store(five, tmp_path / "one")


def test_a_callers_host_pool_changes_no_byte_and_stays_open(reference, tmp_path):
    """A pool made by the caller (as benchmarks/dataset_job.py makes one for the warm-up, the job and
    verify) writes the reference's bytes, verifies it, and is the caller's to close; with
    host_processes as well it is refused."""
    from sonarsim.core.errors import ConfigError
    from sonarsim.dataset.hostpool import HostPool
    from sonarsim.dataset.verify import verify_dataset

    with HostPool(2) as pool:
        generate_dataset(SMALL, tmp_path / "pooled", device="cpu", batch_targets=5, shard_targets=SHARDS, host=pool)
        assert verify_dataset(tmp_path / "pooled", samples=1, device="cpu", host=pool).ok
        assert pool.executor is not None and pool.executor.submit(int, "7").result() == 7  # still open
        with pytest.raises(ConfigError, match="not both"):
            generate_dataset(SMALL, tmp_path / "both", device="cpu", host=pool, host_processes=2)
    assert_same_store(reference, tmp_path / "pooled")
    assert not (tmp_path / "both").exists()


def test_whole_shards_in_a_launch_are_written_without_staging(reference, tmp_path, monkeypatch):
    """Launches of whole shards (4 and 8 targets, shards of 4) hand each shard's slice of the batch
    to the write pool as it is (no staging buffer is made) and write the reference's bytes."""
    from sonarsim.dataset.writer import TargetRenderer

    staged = []
    original = TargetRenderer._unit_buffers
    monkeypatch.setattr(TargetRenderer, "_unit_buffers", lambda self, unit, spare: staged.append(unit) or original(self, unit, spare))
    for batch in (SHARDS, 2 * SHARDS):
        generate_dataset(SMALL, tmp_path / f"b{batch}", device="cpu", batch_targets=batch, shard_targets=SHARDS)
        assert_same_store(reference, tmp_path / f"b{batch}")
    assert staged == []
    generate_dataset(SMALL, tmp_path / "b3", device="cpu", batch_targets=3, shard_targets=SHARDS)
    assert staged  # launches across shard boundaries still stage
    assert_same_store(reference, tmp_path / "b3")


def test_killed_mid_shard_and_resumed_equals_uninterrupted(tmp_path):
    """SIGKILL mid-run (one target per launch, killed as soon as two shards are on disk, so while the
    third is being rendered),
    then the same command again: the store equals an uninterrupted run's, byte for byte; the killed
    run's whole shards are kept, its partial one is rendered again."""
    config = DatasetConfig(target_count=24, view_count=2, seed=9, sonar=CHEAP_SONAR, scene=CALIBRATED)
    flags = ["--targets", "24", "--views", "2", "--seed", "9", *CHEAP_FLAGS, "--device", "cpu", "--no-progress",
             "--shard-targets", "3"]
    uninterrupted = tmp_path / "uninterrupted"
    generate_dataset(config, uninterrupted, device="cpu", batch_targets=7, shard_targets=3)

    out = tmp_path / "ds"
    job = subprocess.Popen([sys.executable, "-m", "sonarsim", "dataset", "--out", str(out), "--batch", "1", *flags],
                           cwd=tmp_path, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def records() -> int:  # targets with a completion record (each shard file appears by a rename)
        return int(read_records(out, StoreLayout(3), config).sum()) if (out / "checksum").is_dir() else 0

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and job.poll() is None and records() < 6:
        time.sleep(0.005)
    assert job.poll() is None, "the job ended before it could be killed"
    job.send_signal(signal.SIGKILL)
    job.wait()
    written = records()
    assert 6 <= written < config.target_count and written % 3 == 0, written

    done = run_cli("dataset", "--out", str(out), "--batch", "5", *flags, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert f"rendered {config.target_count - written} targets" in done.stdout
    assert f"{written} were already done" in done.stdout
    assert_same_store(uninterrupted, out)


def test_resume_renders_missing_and_corrupt_shards(reference, tmp_path):
    """A shard without its checksum file is rendered again; a shard corrupted behind valid records
    is found by the check of earlier runs' targets and rendered again; stray temporary files are
    removed; the store ends equal to the uninterrupted one."""
    import zarr

    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    (out / "checksum/c/0/0").unlink()  # shard 0 (targets 0-3) counts as not written
    images = out / "images/c/1/0/0/0"  # shard 1 (targets 4-7): a byte changed behind its records
    data = bytearray(images.read_bytes())
    data[100] ^= 0xFF
    images.write_bytes(bytes(data))
    (out / "images/c/0/0/0/.0.abc.tmp").write_bytes(b"left by a killed writer")
    zarr.open_group(str(out), mode="r+").attrs["complete"] = False

    warnings = []
    summary = generate_dataset(SMALL, out, device="cpu", batch_targets=2, log=warnings.append)
    assert summary.rendered_targets == 8 and summary.reused_targets == 0
    assert summary.repaired_targets >= 1
    assert any("failed the check of their chunks" in w and "images/c/1/0/0/0" in w for w in warnings), warnings
    assert_same_store(reference, out)


def test_rerun_of_complete_store_changes_nothing(reference, tmp_path):
    """Running the same command on a complete store renders nothing and keeps every byte."""
    out = tmp_path / "ds"
    shutil.copytree(reference, out)
    summary = generate_dataset(SMALL, out, device="cpu")
    assert summary.rendered_targets == 0 and summary.reused_targets == SMALL.target_count
    assert_same_store(reference, out)


def test_resume_refuses_a_changed_simulator(reference, tmp_path):
    """If this code draws other metadata, or renders a stored target to other bytes, than the code
    that began the store, resuming refuses (one store never mixes two simulators)."""
    import zarr

    sampler = tmp_path / "sampler"
    shutil.copytree(reference, sampler)
    burial = zarr.open_group(str(sampler), mode="r+")["burial_m"]
    burial[:] = burial[:] * 1.5  # as if the burial range had changed since
    before = store_bytes(sampler)
    with pytest.raises(DatasetError, match="holds other scenes than this code draws .*burial_m"):
        generate_dataset(SMALL, sampler, device="cpu")
    assert store_bytes(sampler) == before

    renderer = tmp_path / "renderer"
    shutil.copytree(reference, renderer)
    g = zarr.open_group(str(renderer), mode="r+")
    stack = g["images"][0]
    stack[0, 0, 0] += np.float16(0.5)  # stored bytes (and their record) from "another renderer"
    g["images"][0] = stack
    g["checksum"][0] = target_record(store_key(SMALL), 0, stack, g["labels"][0])
    (renderer / "checksum/c/1/0").unlink()  # something left to do (targets 4-7)
    before = store_bytes(renderer)
    with pytest.raises(DatasetError, match="target 0 renders differently now"):
        generate_dataset(SMALL, renderer, device="cpu")
    assert store_bytes(renderer) == before


@pytest.mark.parametrize(
    "changes, words",
    [
        pytest.param({"target_count": 9}, "target_count 8, not 9", id="targets"),
        pytest.param({"view_count": 2}, "view_count 3, not 2", id="views"),
        pytest.param({"seed": 4}, "seed 3, not 4", id="seed"),
        pytest.param({"dtype": "float32"}, "dtype float16, not float32", id="dtype"),
        pytest.param({"class_weights": (1, 1, 1, 1, 1)}, "class_weights 0.125 0.125 0.125 0.125 0.5, not 0.2", id="weights"),
        pytest.param({"sonar": SonarConfig()}, "sonar.rays_per_bin 1, not 4", id="rays"),
        pytest.param({"sonar": CHEAP_SONAR.replace(speckle_looks=LOOKS + 1)}, f"sonar.speckle_looks {LOOKS}, not {LOOKS + 1}",
                     id="sonar-field"),
        pytest.param({"scene": dataclasses.replace(SMALL.scene, size_spread=1.2)}, "scene.size_spread 1.15, not 1.2", id="size-spread"),
        pytest.param({"scene": dataclasses.replace(SMALL.scene, burial_fraction=(0.1, 0.6))}, "scene.burial_fraction 0 0.48, not 0.1 0.6",
                     id="burial"),
        pytest.param({"scene": dataclasses.replace(SMALL.scene, view_noise_level=(0.01, 1.0))}, "scene.view_noise_level 0.004 10, not 0.01 1",
                     id="view-noise"),
    ],
)
def test_mismatched_arguments_refused(reference, changes, words):
    """Other arguments on an existing store: one line naming the setting; the store is untouched."""
    import dataclasses

    before = store_bytes(reference)
    root = (reference / "zarr.json").read_bytes()
    with pytest.raises(DatasetError) as info:
        generate_dataset(dataclasses.replace(SMALL, **changes), reference, device="cpu")
    message = str(info.value)
    assert words in message and "use another out_path or delete" in message and "\n" not in message
    assert "out_path" in info.value.fields  # the CLI writes it as --out
    assert store_bytes(reference) == before and (reference / "zarr.json").read_bytes() == root


def test_mismatch_on_the_command_line(reference, tmp_path, capsys):
    """The CLI prints the refusal as one error line and exits 2."""
    args = ["--views", "3", "--seed", "3", *CHEAP_FLAGS, "--targets", "100", "--device", "cpu"]
    rc, lines = run_main(["dataset", "--out", str(reference), *args], capsys)
    assert rc == 2 and len(lines) == 1
    assert lines[0] == f"error: {reference} was made with --targets 8, not 100; use another --out or delete {reference}"


@pytest.mark.parametrize(
    "args, words",
    [
        pytest.param(["--targets", "0"], ["--targets", ">= 1", "0"], id="zero-targets"),
        pytest.param(["--targets", "-5"], ["--targets", ">= 1"], id="negative-targets"),
        pytest.param(["--views", "0"], ["--views", "1..12"], id="zero-views"),
        pytest.param(["--views", "13"], ["--views", "1..12", "13"], id="thirteen-views"),
        pytest.param(["--batch", "0"], ["--batch", ">= 1"], id="zero-batch"),
        pytest.param(["--workers", "0"], ["--workers", ">= 1"], id="zero-workers"),
        pytest.param(["--class-weights", "1", "1", "1", "1", "-1"], ["--class-weights", ">= 0"], id="negative-weight"),
        pytest.param(["--seed", "-1"], ["--seed"], id="negative-seed"),
        pytest.param(["--targets", "ten"], ["--targets", "ten"], id="not-a-number"),
        pytest.param(["--burial", "0.5", "0.2"], ["--burial", "MIN <= MAX"], id="burial-order"),
        pytest.param(["--size-spread", "9"], ["--size-spread", "use less than"], id="size-spread-too-wide"),
        pytest.param(["--tilt-scale", "10"], ["--tilt-scale", "at most"], id="tilt-too-wide"),
        pytest.param(["--mu-jitter", "0", "1"], ["--mu-jitter", "0 < MIN"], id="mu-jitter-zero"),
        pytest.param(["--difficulty", "easy", "--noise-level", "-1"], ["noise_level", ">= 0"], id="negative-noise"),
        pytest.param(["--view-noise", "0", "1"], ["--view-noise", "0 < MIN"], id="view-noise-zero"),
        pytest.param(["--gpus-per-worker", "1.5"], ["--gpus-per-worker", "(0, 1]"], id="gpu-share"),
        pytest.param(["--shard-targets", "-1"], ["--shard-targets", "0..1024"], id="negative-shards"),
    ],
)
def test_bad_arguments_one_line_exit_2_nothing_created(tmp_path, capsys, args, words):
    """Bad numbers: one 'error:' line naming the flag, exit 2, and no store created."""
    out = tmp_path / "ds"
    rc, lines = run_main(["dataset", "--out", str(out), "--device", "cpu", *args], capsys)
    assert rc == 2 and len(lines) == 1 and lines[0].startswith("error:"), lines
    for word in words:
        assert word in lines[0]
    assert not out.exists()


def test_bad_output_directories(tmp_path, capsys):
    """A file, a folder that does not exist, an unwritable place or a foreign folder is refused."""
    (tmp_path / "file").write_text("x")
    (tmp_path / "foreign").mkdir()
    (tmp_path / "foreign" / "notes.txt").write_text("mine")
    cases = [
        (tmp_path / "file", "is not a directory"),
        (tmp_path / "missing" / "ds", "does not exist"),
        (tmp_path / "file" / "ds", "is not a folder"),
        (Path("/proc/sonarsim_dataset"), "cannot create"),
        (tmp_path / "foreign", "is not empty and is not a dataset store"),
    ]
    for out, words in cases:
        rc, lines = run_main(["dataset", "--out", str(out), "--targets", "2", "--device", "cpu"], capsys)
        assert rc == 2 and len(lines) == 1 and lines[0].startswith("error:") and words in lines[0], (out, lines)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file", "foreign"]
    assert [p.name for p in (tmp_path / "foreign").iterdir()] == ["notes.txt"]
    assert not Path("/proc/sonarsim_dataset").exists()


def test_command_line_run_and_summary(tmp_path):
    """The CLI writes the store and prints a summary with classes, splits, time and throughput."""
    done = run_cli("dataset", "--out", "ds", "--targets", "3", "--views", "2", "--seed", "1", *CHEAP_FLAGS,
                   "--device", "cpu", "--dtype", "float32", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    for words in ("3 targets x 2 views, complete", "classes:", "split: train 2, val 0, test 1", "views/s", "MB"):
        assert words in done.stdout
    import zarr

    assert zarr.open_group(str(tmp_path / "ds"), mode="r")["images"].dtype == np.float32


def test_without_ray_the_extra_is_named(tmp_path, capsys, monkeypatch):
    """--workers 2 or --ray without Ray installed: one line telling how to install the extra."""
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` fail
    for extra in (["--workers", "2"], ["--ray", "auto"]):
        rc, lines = run_main(["dataset", "--out", str(tmp_path / "ds"), "--targets", "2", *extra], capsys)
        assert rc == 2 and len(lines) == 1 and 'pip install -e ".[ray]"' in lines[0], lines
    assert not (tmp_path / "ds").exists()


# ---------------------------------------------------------------------------------------------
# Ray: one local session of 2 workers for the module


@pytest.fixture(scope="module")
def ray_session():
    """A local Ray cluster with 2 CPU workers, shared by the Ray tests."""
    ray = pytest.importorskip("ray")
    import logging

    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    yield ray
    ray.shutdown()


def test_two_ray_workers_equal_one_process(reference, ray_session, tmp_path):
    """Shards on 2 Ray workers write exactly the bytes of a single-process run."""
    summary = generate_dataset(SMALL, tmp_path / "ds", device="cpu", batch_targets=3, workers=2, shard_targets=SHARDS)
    assert summary.workers == 2 and summary.rendered_targets == SMALL.target_count
    assert_same_store(reference, tmp_path / "ds")


def test_ray_one_worker_equals_in_process(reference, ray_session, tmp_path):
    """A real 1-worker Ray run (--ray local --workers 1) equals the in-process run too."""
    generate_dataset(SMALL, tmp_path / "ds", device="cpu", batch_targets=4, workers=1, ray_address="local",
                     shard_targets=SHARDS)
    assert_same_store(reference, tmp_path / "ds")


def test_killed_ray_worker_is_retried(ray_session, tmp_path):
    """A worker killed while rendering a shard: Ray retries the task; the store is unchanged by it."""
    psutil = pytest.importorskip("psutil")
    config = DatasetConfig(target_count=4, view_count=2, seed=5)  # full ray density: shards last ~1 s
    generate_dataset(config, tmp_path / "reference", device="cpu", batch_targets=4)
    result = {}

    def job():
        try:
            result["summary"] = generate_dataset(config, tmp_path / "ds", device="cpu", batch_targets=2, workers=2)
        except BaseException as exc:  # reported by the assertion below
            result["error"] = exc

    thread = threading.Thread(target=job)
    thread.start()
    killed = None
    deadline = time.monotonic() + 120
    while killed is None and thread.is_alive() and time.monotonic() < deadline:
        for process in psutil.Process().children(recursive=True):
            try:
                title = process.cmdline()
            except psutil.Error:
                continue
            if title and title[0].startswith("ray::render_shard"):
                process.send_signal(signal.SIGKILL)
                killed = process.pid
                break
        time.sleep(0.01)
    thread.join(timeout=300)
    assert killed is not None, "no running shard was found to kill"
    assert "error" not in result, result.get("error")
    assert result["summary"].complete
    assert_same_store(tmp_path / "reference", tmp_path / "ds")


def test_command_line_starts_local_ray(reference, tmp_path):
    """`--workers 2` starts (and stops) its own local Ray cluster; same bytes again."""
    pytest.importorskip("ray")
    done = run_cli("dataset", "--out", "ds", *SMALL_FLAGS, "--workers", "2", "--batch", "4", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert "2 workers" in done.stdout
    assert_same_store(reference, tmp_path / "ds")
