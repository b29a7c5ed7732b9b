"""`sonarsim verify`: a good store passes; deleted, corrupted or tampered chunks are found and named.

The store is sharded, 4 targets per shard file (targets 0-3 in shard 0, 4-5 in shard 1); stores of
the first layout (one file per chunk) are covered in test_dataset_old_layout.py.
"""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sonarsim import SonarConfig
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.dataset import store_key, target_record
from sonarsim.dataset.integrity import split_unit_file
from sonarsim.dataset.layout import StoreLayout
from sonarsim.dataset.verify import verify_dataset

SMALL = DatasetConfig(target_count=6, view_count=2, seed=2, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1))


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "sonarsim", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def good_store(tmp_path_factory, cpu_kernels) -> Path:
    path = tmp_path_factory.mktemp("verify") / "ds"
    generate_dataset(SMALL, path, device="cpu", batch_targets=3, shard_targets=4)
    return path


def garble_chunk(store: Path, key: str, slot: int) -> None:
    """Overwrite the chunk in ``slot`` of the shard file ``key`` with bytes that are no zstd frame,
    leaving the shard's index (and its CRC32C) intact."""
    path = store / key
    data = bytearray(path.read_bytes())
    chunk = split_unit_file(StoreLayout(4), bytes(data), 4)[slot]
    start = bytes(data).index(chunk)
    data[start + 4 : start + len(chunk)] = b"x" * (len(chunk) - 4)
    path.write_bytes(bytes(data))


@pytest.fixture
def store(good_store, tmp_path) -> Path:
    """A private copy of the good store, free to damage."""
    path = tmp_path / "ds"
    shutil.copytree(good_store, path)
    return path


def problems(report) -> list[str]:
    return [d for c in report.checks if not c.ok for d in c.details]


def test_good_store_passes_on_the_command_line(good_store, tmp_path):
    """Exit 0, every check ok, recomputed samples identical byte for byte on the same device kind."""
    done = run_cli("verify", str(good_store), "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr
    out = done.stdout
    for words in ("ok    layout", "ok    metadata", "ok    split: train 4, val 1, test 1", "6 of 6 complete",
                  "identical bytes", "OK: no problems found"):
        assert words in out, out
    assert "FAIL" not in out


def test_the_stated_target_count_sizes_the_command_line_pool(good_store, tmp_path):
    """``stated_target_count`` reads the count from the root zarr.json alone (the CLI sizes its
    worker pool with it before Warp starts), and says 0 where there is nothing to read."""
    from sonarsim.dataset.verify import stated_target_count

    assert stated_target_count(good_store) == SMALL.target_count
    assert stated_target_count(tmp_path / "absent") == 0
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "zarr.json").write_text("{not json")
    assert stated_target_count(tmp_path / "broken") == 0


def test_stage_times_cover_the_run_in_order(good_store):
    """``stage_s`` names every stage in the order run, each non-negative, and together they are the
    whole of ``elapsed_s`` but for the argument checks (a few ms)."""
    report = verify_dataset(good_store, samples=1, device="cpu")
    assert list(report.stage_s) == ["open", "draws", "layout", "metadata", "targets", "recompute"]
    assert all(v >= 0 for v in report.stage_s.values())
    assert report.elapsed_s - 0.05 <= sum(report.stage_s.values()) <= report.elapsed_s + 0.01


def test_corrupted_chunk_is_found_and_named(store, tmp_path):
    """A garbled chunk inside a shard: exit 1, the report names the target, the shard and the slot."""
    garble_chunk(store, "labels/c/1/0/0/0", 1)  # target 5
    done = run_cli("verify", str(store), "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "FAIL  targets" in done.stdout
    assert "target 5: labels/c/1/0/0/0 (chunk 1 of the shard) cannot be decoded" in done.stdout
    assert "FAILED: 1 problem found" in done.stdout


def test_corrupted_shard_index_names_its_targets(store):
    """A shard whose index fails its CRC32C: every target of that shard is named, no other."""
    path = store / "images/c/0/0/0/0"
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))
    found = problems(verify_dataset(store, samples=0))
    assert [p.split(":")[0] for p in found] == [f"target {n}" for n in range(4)]
    assert all("shard index does not match its CRC32C" in p for p in found)


def test_silently_corrupted_chunk_is_found(store):
    """Bytes changed inside a chunk that still decodes: its checksum record no longer matches."""
    import zarr

    images = zarr.open_group(str(store), mode="r+")["images"]
    stack = images[1]
    stack[0, 60, 60] += np.float16(1.0)
    images[1] = stack
    report = verify_dataset(store, samples=0)
    assert not report.ok
    assert problems(report) == ["target 1: images/c/0/0/0/0 (chunk 1 of the shard) does not match its checksum record (corrupted)"]


def test_worker_processes_find_what_threads_find(store, monkeypatch):
    """The targets checked by worker processes (as ``verify`` does for stores of 256 targets or more,
    here forced for six) give the same problems, in the same order, as the thread pool: a garbled
    chunk, a silently changed one and a deleted shard, across both shards."""
    import zarr

    import sonarsim.dataset.hostpool as hostpool
    import sonarsim.dataset.verify as verify

    garble_chunk(store, "labels/c/1/0/0/0", 1)  # target 5
    images = zarr.open_group(str(store), mode="r+")["images"]
    stack = images[2]
    stack[1, 10, 10] += np.float16(1.0)
    images[2] = stack  # target 2: decodes, no longer matches its record
    (store / "checksum/c/1/0").unlink()  # targets 4 and 5: their records are gone
    by_threads = problems(verify_dataset(store, samples=0))
    assert len(by_threads) >= 3 and any("target 2" in p for p in by_threads)
    executors = []
    check = verify.check_targets

    def spy(*args, executor=None, workers=1, **kwargs):
        executors.append((executor, workers))
        return check(*args, executor=executor, workers=workers, **kwargs)

    monkeypatch.setattr(hostpool, "MIN_TARGETS", 1)
    monkeypatch.setattr(verify, "check_targets", spy)
    by_processes = problems(verify_dataset(store, samples=0))
    (executor, workers), = executors
    assert executor is not None and workers >= 2
    assert by_processes == by_threads


def test_deleted_chunks_are_found_and_named(store):
    """Zarr would read a deleted shard as its fill value; verify looks for the file and names the
    targets it held."""
    (store / "images/c/0/0/0/0").unlink()
    (store / "checksum/c/1/0").unlink()
    report = verify_dataset(store, samples=0)
    found = problems(report)
    assert found == [f"target {n}: images/c/0/0/0/0 is missing" for n in range(4)] + [
        f"target {n}: checksum/c/1/0 is missing" for n in (4, 5)]


def test_unwritten_target_and_incomplete_flag(store):
    """A target never written, and a store not marked complete, are both reported."""
    import zarr

    for name in ("images/c/1/0/0/0", "labels/c/1/0/0/0", "checksum/c/1/0"):
        (store / name).unlink()
    zarr.open_group(str(store), mode="r+").attrs["complete"] = False
    report = verify_dataset(store, samples=0)
    found = problems(report)
    assert "target 4: checksum/c/1/0 is missing: the target has not been written" in found
    assert "target 5: checksum/c/1/0 is missing: the target has not been written" in found
    assert any("attrs.complete is not true" in p for p in found)


def test_tampered_metadata_is_found(store):
    """Metadata is drawn again from the seed: a changed class label is caught."""
    import zarr

    classes = zarr.open_group(str(store), mode="r+")["classes"]
    values = classes[:]
    values[0] = (values[0] + 1) % 5
    classes[:] = values
    found = problems(verify_dataset(store, samples=0))
    assert len(found) == 1 and found[0].startswith("classes: 1 of 6 values differ") and "index (0,)" in found[0]


def test_recompute_catches_wrong_pixels_behind_a_matching_record(store):
    """Pixels changed and the record updated to match: only rendering again can tell."""
    import zarr

    g = zarr.open_group(str(store), mode="r+")
    stack = g["images"][0]
    stack[1, 10:20, 10:20] = 0
    g["images"][0] = stack
    g["checksum"][0] = target_record(store_key(SMALL), 0, stack, g["labels"][0])
    report = verify_dataset(store, samples=SMALL.target_count, device="cpu")
    assert problems(report) == ["target 0: images rendered again on cpu differ from the store"]


def test_other_device_kind_compares_with_tolerance(store):
    """A store made on another device kind is compared with a tolerance, and the report says so."""
    import zarr

    g = zarr.open_group(str(store), mode="r+")
    runs = g.attrs["runs"]
    runs[-1]["device_kind"] = "cuda"
    g.attrs["runs"] = runs
    report = verify_dataset(store, samples=2, device="cpu")
    assert report.ok, report.format()
    assert "compared with a tolerance" in report.checks[-1].summary


def test_recompute_on_each_device(good_store, device):
    """Rendering samples again on each device agrees with a CPU-made store (exactly on the CPU)."""
    report = verify_dataset(good_store, samples=3, device=device)
    assert report.ok, report.format()
    expected = "identical bytes" if device == "cpu" else "compared with a tolerance"
    assert expected in report.checks[-1].summary


def test_usage_errors_exit_2(tmp_path):
    """A missing DIR is a usage error (2); a folder that is no store is a problem found (1)."""
    done = run_cli("verify", str(tmp_path / "nowhere"), cwd=tmp_path)
    lines = [l for l in done.stderr.splitlines() if l.strip() and "CUDA driver" not in l]
    assert done.returncode == 2 and lines == [f"error: {tmp_path / 'nowhere'} does not exist"]
    (tmp_path / "empty").mkdir()
    done = run_cli("verify", str(tmp_path / "empty"), "--samples", "0", cwd=tmp_path)
    assert done.returncode == 1 and "is not a dataset store" in done.stdout
