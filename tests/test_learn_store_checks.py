"""learn refuses a dataset store that is not whole, in one line naming the targets, before any figure.

Zarr reads a missing chunk (or a whole missing shard) as the fill value, NaN, so a store with a
deleted images shard used to be evaluated as if complete; a shard whose index was damaged gave a
``ValueError`` traceback from inside zarr. Every reader of ``learn`` opens a store through
``learn.dataset.store.open_store``, which checks every shard's index (and a sonarsim store's completion
records) first; the source scan below keeps it that way.
"""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from learn.cli.main import main
from learn.core.errors import DatasetError
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)

REPO_ROOT = Path(__file__).resolve().parents[1]
TINY_FLAGS = ["--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu", "--no-progress"]
SHARD = 8
"""Targets per shard file of the toy store: 30 targets in shards 0..3 (the last one of 6)."""


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A sharded toy store and a two-epoch gmvatr-avg checkpoint trained on it through the CLI."""
    root = tmp_path_factory.mktemp("checks")
    store = make_toy_store(root / "toy.zarr", target_count=30, shard_targets=SHARD)
    assert main(["train", "--model", "gmvatr-avg", "--data", str(store), "--out", str(root / "m.pt"),
                 "--epochs", "2", "--batch-size", "8", "--seed", "1", *TINY_FLAGS]) == 0
    return store, root


def _copy(store: Path, tmp_path: Path) -> Path:
    import shutil

    out = tmp_path / "copy.zarr"
    shutil.copytree(store, out)
    return out


def _damage_index(path: Path) -> None:
    """Flip a byte of a shard's index (its last 4 + 16 * SHARD bytes), so that its CRC32C fails."""
    data = bytearray(path.read_bytes())
    data[-10] ^= 0xFF
    path.write_bytes(bytes(data))


def _one_error_line(capsys) -> str:
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert "Traceback" not in captured.err
    return lines[0]


@pytest.mark.parametrize("damage, words", [
    pytest.param(lambda s: (s / "images/c/1/0/0/0").unlink(), "targets 8..15 cannot be read whole (images/c/1/0/0/0 "
                 "is missing)", id="images-shard-deleted"),
    pytest.param(lambda s: _damage_index(s / "images/c/2/0/0/0"), "targets 16..23 cannot be read whole "
                 "(images/c/2/0/0/0 cannot be decoded (shard index does not match its CRC32C))", id="shard-index-corrupt"),
    pytest.param(lambda s: (s / "images/c/3/0/0/0").write_bytes(b""), "targets 24..29 cannot be read whole",
                 id="shard-emptied"),
])
def test_evaluate_refuses_an_incomplete_store(trained, tmp_path, capsys, damage, words):
    """`learn evaluate --split all` on a store with a deleted, index-damaged or emptied images shard:
    exit 2, one line naming the shard's targets and the file, no metrics and no JSON written."""
    store, root = trained
    broken = _copy(store, tmp_path)
    damage(broken)
    out = tmp_path / "eval.json"
    code = main(["evaluate", "--checkpoint", str(root / "m.pt"), "--data", str(broken), "--split", "all",
                 "--device", "cpu", "--no-progress", "--json", str(out)])
    line = _one_error_line(capsys)
    assert code == 2 and words in line and str(broken) in line, line
    assert not out.exists()


def test_evaluate_of_the_whole_store_still_works(trained, tmp_path, capsys):
    """The same command on the undamaged store exits 0 (the check refuses only what is wrong)."""
    store, root = trained
    code = main(["evaluate", "--checkpoint", str(root / "m.pt"), "--data", str(store), "--split", "all",
                 "--device", "cpu", "--no-progress", "--json", str(tmp_path / "eval.json")])
    assert code == 0, capsys.readouterr().err


def _readers():
    """Every public way learn reads a store, each as a function of the store's path."""
    from learn.dataset.store import ViewStackDataset, open_store, read_store_info

    return {
        "open_store": open_store,
        "read_store_info": read_store_info,
        "dataset-train": lambda p: ViewStackDataset(p, "train"),
        "dataset-test-preload": lambda p: ViewStackDataset(p, "test", preload=True),
        "dataset-all": lambda p: ViewStackDataset(p, "all"),
    }


@pytest.mark.parametrize("reader", sorted(_readers()))
@pytest.mark.parametrize("sharded", [True, False], ids=["sharded", "one-file-per-chunk"])
def test_every_reader_refuses_a_missing_chunk(tmp_path, reader, sharded):
    """Whichever entry point and split, and in either layout: a store missing target 3's images
    chunk (or its shard) is refused with one line naming the target, even where the split read
    does not include the target (a store is whole or it is not)."""
    store = make_toy_store(tmp_path / "toy.zarr", target_count=12, size=16, shard_targets=4 if sharded else None)
    (store / ("images/c/0/0/0/0" if sharded else "images/c/3/0/0/0")).unlink()
    with pytest.raises(DatasetError) as info:
        _readers()[reader](store)
    message = str(info.value)
    assert ("targets 0..3" if sharded else "target 3 ") in message and "\n" not in message, message


def test_sonarsim_store_with_a_missing_record_is_refused(tmp_path, cpu_kernels):
    """A sonarsim store whose checksum shard (the completion records) is gone, its images intact,
    is refused too: a target without its record was never finished."""
    from learn.dataset.store import open_store
    from sonarsim import SonarConfig
    from sonarsim import DatasetConfig, generate_dataset

    config = DatasetConfig(target_count=4, view_count=1, seed=1, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1))
    path = tmp_path / "ds"
    generate_dataset(config, path, device="cpu", shard_targets=2)
    open_store(path)  # whole: accepted
    (path / "checksum/c/1/0").unlink()
    with pytest.raises(DatasetError, match=r"targets 2\.\.3 cannot be read whole \(checksum/c/1/0 cannot be read"):
        open_store(path)


def test_chunk_damaged_after_the_check_is_one_line(tmp_path):
    """A chunk whose bytes no longer decode (its index intact) reads as one DatasetError naming the
    target, not a codec traceback, when the view is read."""
    from learn.dataset.store import ViewStackDataset
    from sonarsim.dataset.integrity import split_unit_file
    from sonarsim.dataset.layout import StoreLayout

    store = make_toy_store(tmp_path / "toy.zarr", target_count=8, size=16, shard_targets=4)
    dataset = ViewStackDataset(store, "all")
    shard = store / "images/c/0/0/0/0"
    data = bytearray(shard.read_bytes())
    chunk = split_unit_file(StoreLayout(4), bytes(data), 4)[2]
    start = bytes(data).index(chunk)
    data[start : start + len(chunk)] = b"x" * len(chunk)
    shard.write_bytes(bytes(data))
    with pytest.raises(DatasetError, match="images of target 2 cannot be read"):
        dataset[2]
    assert np.isfinite(dataset[5].images.numpy()).all()


def _zarr_opens(path: Path) -> list[str]:
    """Functions of a module that call zarr.open / zarr.open_group / zarr.open_array."""
    tree = ast.parse(path.read_text())
    found = []
    for func in [n for n in ast.walk(tree) if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef))]:
        for node in ast.walk(func):
            if (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                    and node.func.attr in ("open", "open_group", "open_array", "open_consolidated")
                    and isinstance(node.func.value, ast.Name) and node.func.value.id == "zarr"):
                found.append(f"{path.relative_to(REPO_ROOT)}:{func.name}")
    return found


def test_every_learn_and_planning_read_goes_through_open_store():
    """No module of learn or planning opens a Zarr store itself: every open goes through
    ``sonarsim.dataset.zarr_v3`` (learn.dataset.store's lazy reopen of the images in a DataLoader worker too,
    after open_store checked the store in the constructor)."""
    opens = [hit for package in ("learn", "planning") for path in sorted((REPO_ROOT / package).rglob("*.py"))
             for hit in _zarr_opens(path)]
    assert opens == []
