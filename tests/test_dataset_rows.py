"""Rows read straight from a store's files (``sonarsim.dataset.rows``) are Zarr's, byte for byte, in
both layouts, in any order and with repeats; a store of another codec chain is left to Zarr; a
damaged shard is a one-line error naming the store."""

from pathlib import Path

import numpy as np
import pytest

from sonarsim import DatasetConfig, SonarConfig, generate_dataset
from learn.core.errors import DatasetError
from sonarsim.dataset.rows import target_rows
from learn.dataset.store import ViewStackDataset, open_store, read_rows
from test_learn_data import make_toy_store

CONFIG = DatasetConfig(target_count=9, view_count=2, seed=5, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1))


@pytest.fixture(scope="module", params=[4, 0], ids=["sharded", "one-file-per-chunk"])
def store(request, tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("rows") / "store"
    generate_dataset(CONFIG, path, device="cpu", batch_targets=3, shard_targets=request.param)
    return path


def zarr_rows(path: Path, name: str, indices: np.ndarray) -> np.ndarray:
    array = open_store(path)[name]
    return np.stack([np.asarray(array[int(n)]) for n in indices])


@pytest.mark.parametrize("name", ["images", "labels"])
def test_rows_are_zarrs_bytes_in_any_order(store, name):
    rows = target_rows(store, name)
    assert rows is not None  # the store's own layout is read directly
    indices = np.array([8, 0, 5, 5, 3, 1, 7], dtype=np.int64)  # across units, out of order, a repeat
    direct = rows.read(indices)
    assert direct.dtype == open_store(store)[name].dtype
    assert direct.tobytes() == zarr_rows(store, name, indices).tobytes()
    assert rows.read(np.zeros(0, np.int64)).shape == (0, *rows.shape[1:])
    for n in (4, 3, 8):  # one row at a time, through the one-unit cache
        assert rows.row(n).tobytes() == zarr_rows(store, name, np.array([n])).tobytes()[: direct[0].nbytes]


def test_learn_reads_the_same_split_through_either_path(store):
    dataset = ViewStackDataset(store, "all", preload=True)
    array = open_store(store)["images"]
    assert dataset.all_images().tobytes() == read_rows(array, dataset.indices).tobytes()  # no path: Zarr
    lazy = ViewStackDataset(store, "all")
    assert np.stack([lazy.view_images(i) for i in range(len(lazy))]).tobytes() == dataset.all_images().tobytes()


def test_an_index_outside_the_array_is_refused(store):
    with pytest.raises(ValueError, match="target indices must be in 0..8"):
        target_rows(store, "images").read(np.array([9]))


def test_another_codec_chain_is_left_to_zarr(tmp_path):
    path = make_toy_store(tmp_path / "toy.zarr", target_count=6, shard_targets=2)  # zarr's default codecs
    assert target_rows(path, "images") is None
    dataset = ViewStackDataset(path, "all", preload=True)
    assert dataset.all_images().shape == (6, 6, 32, 32)


def test_a_damaged_shard_is_a_one_line_error(store, tmp_path):
    import shutil

    copy = tmp_path / "damaged"
    shutil.copytree(store, copy)
    rows = target_rows(copy, "images")
    unit_file = copy / rows.layout.unit_key("images", 4, 0)
    data = bytearray(unit_file.read_bytes())
    data[:64] = bytes(64)  # the first chunk's zstd frame
    unit_file.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=r"images of target.* cannot be read") as error:
        read_rows(open_store(copy)["images"], np.array([0, 1]), str(copy))
    assert "\n" not in str(error.value)
