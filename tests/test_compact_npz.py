"""Feature tables stored with LZMA-compressed members: the same arrays, read as before, smaller."""

from __future__ import annotations

import zipfile
from pathlib import Path

import numpy as np
import pytest

from learn.classifiers.export_features import FEATURES_FORMAT, load_feature_table
from planning.evaluation.assets import CLASSIFIER_KINDS, compact_npz, unread_table_arrays
from learn.core.errors import DatasetError

REPO_ROOT = Path(__file__).resolve().parents[1]


def _table(path: Path) -> dict[str, np.ndarray]:
    """A small feature table as ``learn export-features`` writes it (deflate, ``np.savez_compressed``)."""
    rng = np.random.default_rng(0)
    arrays = {
        "format": np.array(FEATURES_FORMAT), "model_kind": np.array("sv"),
        "class_names": np.array(["cylinder", "cone", "block", "pyramid", "rock"]),
        "target_index": np.arange(40, dtype=np.int64),
        "features": rng.normal(size=(40, 6, 16)).astype(np.float16),
        "subset_probs": np.where(rng.random((40, 64, 5)) < 0.1, np.nan, rng.random((40, 64, 5))).astype(np.float16),
    }
    np.savez_compressed(path, **arrays)
    return arrays


def test_compact_npz_keeps_every_array_and_its_order(tmp_path):
    """Each member is LZMA-compressed afterwards, ``np.load`` gives the same names in the same order
    and the same dtypes and values (NaN included), and a second call leaves the file alone."""
    path = tmp_path / "t.npz"
    arrays = _table(path)
    compact_npz(path)
    with zipfile.ZipFile(path) as archive:
        assert {info.compress_type for info in archive.infolist()} == {zipfile.ZIP_LZMA}
    with np.load(path, allow_pickle=False) as again:
        assert list(again.files) == list(arrays)
        for name, array in arrays.items():
            assert again[name].dtype == array.dtype
            np.testing.assert_array_equal(again[name], array)
    before = path.read_bytes()
    assert compact_npz(path) == 0 and path.read_bytes() == before
    assert load_feature_table(path)["class_names"] == list(arrays["class_names"])


def test_compact_npz_drops_the_named_arrays_and_keeps_the_rest(tmp_path):
    """``drop``: the named arrays are gone, every other one is unchanged and in its order; a table
    already compact and without them is left alone."""
    path = tmp_path / "t.npz"
    arrays = _table(path)
    assert compact_npz(path, drop=("features", "absent")) > 0
    kept = [name for name in arrays if name != "features"]
    with np.load(path, allow_pickle=False) as again:
        assert list(again.files) == kept
        for name in kept:
            np.testing.assert_array_equal(again[name], arrays[name])
    before = path.read_bytes()
    assert compact_npz(path, drop=("features",)) == 0 and path.read_bytes() == before


def test_only_features_no_row_reads_are_left_out():
    """The per-view features go only where the rows read probabilities alone and no V-QF is shipped:
    GMVATR with and without AVG classify from features; View-GCN keeps them for its own V-QF."""
    dropped = {kind for kind in CLASSIFIER_KINDS if unread_table_arrays(kind, has_policy=False)}
    assert dropped == {"view-gcn", "sv", "imvp"}
    assert not any(unread_table_arrays(kind, has_policy=True) for kind in CLASSIFIER_KINDS)


def test_a_corrupted_lzma_table_is_one_error(tmp_path):
    """Bytes damaged inside an LZMA member: a DatasetError naming the file, not an LZMAError."""
    path = tmp_path / "t.npz"
    _table(path)
    compact_npz(path)
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo("features.npy")
    start = info.header_offset + 30 + len(info.filename) + len(info.extra) + 16
    data[start:start + 64] = bytes(64)
    path.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="truncated or corrupted"):
        load_feature_table(path)


@pytest.mark.parametrize("path", sorted((REPO_ROOT / "assets" / "features").glob("*.test-features.npz")),
                         ids=lambda p: p.name)
def test_shipped_feature_tables_are_lzma(path):
    """``scripts/ship_assets.sh`` compacted every shipped test-split table."""
    with zipfile.ZipFile(path) as archive:
        assert {info.compress_type for info in archive.infolist()} == {zipfile.ZIP_LZMA}
