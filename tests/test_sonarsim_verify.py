"""`sonarsim verify`: a good store passes; deleted, corrupted or tampered chunks are found and named."""

import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sonarsim import SonarConfig
from sonarsim.dataset import DatasetConfig, digest, generate_dataset
from sonarsim.verify import verify_dataset

SMALL = DatasetConfig(target_count=6, view_count=2, seed=2, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1))


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "sonarsim", *args], cwd=cwd, capture_output=True, text=True, timeout=300)


@pytest.fixture(scope="module")
def good_store(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("verify") / "ds"
    generate_dataset(SMALL, path, device="cpu", batch_targets=4)
    return path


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


def test_corrupted_chunk_is_found_and_named(store, tmp_path):
    """A garbled chunk: exit 1, the report names the target and the chunk."""
    (store / "labels/c/4/0/0/0").write_bytes(b"\x28\xb5\x2f\xfd" + b"not zstd" * 8)
    done = run_cli("verify", str(store), "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    assert "FAIL  targets" in done.stdout and "target 4: labels/c/4/0/0/0 cannot be decoded" in done.stdout
    assert "FAILED: 1 problem found" in done.stdout


def test_silently_corrupted_chunk_is_found(store):
    """Bytes changed inside a chunk that still decodes: its checksum record no longer matches."""
    import zarr

    images = zarr.open_group(str(store), mode="r+")["images"]
    stack = images[1]
    stack[0, 60, 60] += np.float16(1.0)
    images[1] = stack
    report = verify_dataset(store, samples=0)
    assert not report.ok
    assert problems(report) == ["target 1: images/c/1/0/0/0 does not match its checksum record (corrupted)"]


def test_deleted_chunks_are_found_and_named(store):
    """Zarr would read a deleted chunk as its fill value; verify looks for the file and names it."""
    (store / "images/c/2/0/0/0").unlink()
    (store / "checksum/c/5/0").unlink()
    report = verify_dataset(store, samples=0)
    found = problems(report)
    assert "target 2: images/c/2/0/0/0 is missing" in found
    assert "target 5: checksum/c/5/0 is missing" in found
    assert len(found) == 2


def test_unwritten_target_and_incomplete_flag(store):
    """A target never written, and a store not marked complete, are both reported."""
    import zarr

    for name in ("images/c/3/0/0/0", "labels/c/3/0/0/0", "checksum/c/3/0"):
        (store / name).unlink()
    zarr.open_group(str(store), mode="r+").attrs["complete"] = False
    report = verify_dataset(store, samples=0)
    found = problems(report)
    assert "target 3: checksum/c/3/0 is missing: the target has not been written" in found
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
    g["checksum"][0] = np.array([digest(stack), digest(g["labels"][0])], dtype=np.uint64)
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
