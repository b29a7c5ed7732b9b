"""Stores a job must not write into, refused in one line before anything is written: array metadata
that disagrees with the config, missing or extra members; and stores nobody should decode: Zarr v2,
or codecs that run code (refused by ``verify`` and by ``learn``'s loader alike)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from sonarsim import DatasetError, SonarConfig
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.world.scene import DIFFICULTIES
from sonarsim.dataset.verify import verify_dataset

CONFIG = DatasetConfig(target_count=4, view_count=2, seed=6, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1),
                       scene=DIFFICULTIES["calibrated"].scene)  # the legacy model's preset


@pytest.fixture(scope="module")
def good(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("refusals") / "ds"
    generate_dataset(CONFIG, path, device="cpu", shard_targets=2)
    return path


@pytest.fixture
def store(good, tmp_path) -> Path:
    path = tmp_path / "ds"
    shutil.copytree(good, path)
    return path


def snapshot(path: Path) -> dict[str, tuple[bytes, int]]:
    """Every file's bytes and modification time [ns]."""
    return {f.relative_to(path).as_posix(): (f.read_bytes(), f.stat().st_mtime_ns) for f in sorted(path.rglob("*")) if f.is_file()}


def edit_json(path: Path, change) -> None:
    meta = json.loads(path.read_text())
    change(meta)
    path.write_text(json.dumps(meta))


def set_dtype(meta):
    meta["data_type"] = "float32"


def set_shape(meta):
    meta["shape"][0] = 9


def set_shards(meta):
    meta["chunk_grid"]["configuration"]["chunk_shape"][0] = 4


def damage(store: Path, case: str) -> None:
    if case == "dtype":
        edit_json(store / "images/zarr.json", set_dtype)
    elif case == "shape":
        edit_json(store / "labels/zarr.json", set_shape)
    elif case == "shards":
        edit_json(store / "images/zarr.json", set_shards)
    elif case == "missing-metadata":
        (store / "checksum/zarr.json").unlink()
    elif case == "missing-array":
        shutil.rmtree(store / "volume_m3")
    elif case == "truncated-metadata":
        text = (store / "images/zarr.json").read_text()
        (store / "images/zarr.json").write_text(text[: len(text) // 2])
    elif case == "extra-group":
        (store / "extra").mkdir()
        (store / "extra/zarr.json").write_text(json.dumps({"zarr_format": 3, "node_type": "group", "attributes": {}}))
    elif case == "extra-folder":
        (store / "notes").mkdir()


@pytest.mark.parametrize(
    "case, words",
    [
        pytest.param("dtype", 'array images: data_type is "float32", expected "float16"', id="dtype"),
        pytest.param("shape", "array labels: shape is [9,2,120,120], expected [4,2,120,120]", id="shape"),
        pytest.param("shards", "array images: chunk_grid is", id="shards"),
        pytest.param("missing-metadata", "array checksum has no usable metadata", id="missing-metadata"),
        pytest.param("missing-array", "array volume_m3 has no usable metadata", id="missing-array"),
        pytest.param("truncated-metadata", "images/zarr.json is not valid JSON", id="truncated-metadata"),
        pytest.param("extra-group", "extra is an extra array or group", id="extra-group"),
        pytest.param("extra-folder", "notes is an extra folder", id="extra-folder"),
    ],
)
def test_metadata_mismatch_refused_before_any_write(store, case, words):
    """A rerun on a store whose array metadata disagrees with its config: one line naming the
    difference, every file's bytes and mtime unchanged; verify rejects the same store."""
    damage(store, case)
    before = snapshot(store)
    with pytest.raises(DatasetError) as info:
        generate_dataset(CONFIG, store, device="cpu")
    message = str(info.value)
    assert words in message and "\n" not in message and "use another out_path or delete" in message, message
    assert snapshot(store) == before
    assert not verify_dataset(store, samples=0).ok


def test_mismatch_refused_on_the_command_line(store, tmp_path):
    """The CLI prints the refusal as one error line and exits 2."""
    import subprocess
    import sys

    damage(store, "dtype")
    flags = ["--targets", "4", "--views", "2", "--seed", "6", "--difficulty", "calibrated", "--rays-per-bin", "1", "--along-track-rays", "1"]
    done = subprocess.run([sys.executable, "-m", "sonarsim", "dataset", "--out", str(store), *flags, "--device", "cpu"],
                          cwd=tmp_path, capture_output=True, text=True, timeout=300)
    lines = [line for line in done.stderr.splitlines() if line.strip() and "CUDA driver" not in line]
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert "data_type" in lines[0]


def test_other_shard_size_refused(store):
    """--shard-targets on an existing store must be its own: another size is refused, untouched."""
    before = snapshot(store)
    with pytest.raises(DatasetError, match="has 2 targets per shard file, not 3 targets per shard file"):
        generate_dataset(CONFIG, store, device="cpu", shard_targets=3)
    assert snapshot(store) == before


def v2_store(path: Path) -> Path:
    """A Zarr v2 group with the arrays of a dataset store (as a hostile store could be)."""
    import zarr

    group = zarr.open_group(str(path), mode="w", zarr_format=2)
    group.attrs.update({"format": "sonarsim-dataset/1", "complete": True, "class_names": ["a"]})
    for name, values in {"images": np.zeros((2, 2, 4, 4), np.float16), "classes": np.zeros(2, np.int64),
                         "thetas_deg": np.zeros((2, 2), np.float32), "split": np.zeros(2, np.uint8)}.items():
        group.create_array(name, data=values)
    return path


def pickle_codec_store(good: Path, path: Path) -> Path:
    """A v3 store whose images name numcodecs' pickle codec."""
    shutil.copytree(good, path)
    edit_json(path / "images/zarr.json", lambda m: m["codecs"][0]["configuration"]["codecs"].append({"name": "numcodecs.pickle"}))
    return path


@pytest.mark.parametrize("kind, words", [("v2", "is a Zarr v2 store"), ("pickle", "names the codec 'numcodecs.pickle'")])
def test_untrusted_stores_refused_by_verify_and_learn(good, tmp_path, kind, words):
    """Zarr v2, or a codec outside the safe list: verify reports the store check failed, learn's
    loader raises its DatasetError, both in one line naming the store, and nothing is decoded."""
    from learn.dataset.store import open_store
    from learn.core.errors import DatasetError as LearnDatasetError

    path = v2_store(tmp_path / "v2") if kind == "v2" else pickle_codec_store(good, tmp_path / "pickle")
    report = verify_dataset(path, samples=0)
    assert not report.ok and report.checks[0].name == "store" and words in report.checks[0].details[0]
    with pytest.raises(LearnDatasetError) as info:
        open_store(path)
    assert words in str(info.value) and str(path) in str(info.value) and "\n" not in str(info.value)


def test_lost_metadata_chunk_is_written_again(good, store):
    """A metadata array whose chunk is gone (its zarr.json intact) is not a mismatch: the seed gives
    it back, and the rerun writes the same bytes again, rendering nothing."""
    (store / "classes/c/0").unlink()
    warnings = []
    summary = generate_dataset(CONFIG, store, device="cpu", log=warnings.append)
    assert summary.rendered_targets == 0
    assert any("metadata array classes cannot be read" in w for w in warnings), warnings
    assert (store / "classes/c/0").read_bytes() == (good / "classes/c/0").read_bytes()
