"""Tests of the dataset reader, plus the tiny-store writer the other learn tests import.

``make_toy_store`` writes a store with the layout of ``sonarsim dataset`` using zarr directly.
Its images make the class decidable only from several views: each view shows a horizontal or a
vertical bar, and each class is a different sequence of bar orientations around the ring of
views (distinct up to rotation), so one view narrows five classes to two or three.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from learn.dataset.store import ViewStackDataset, aspect_bins_of, read_store_info, view_angles_rad, volume_bins_of
from learn.core.errors import DatasetError

CLASS_NAMES = ["cylinder", "cone", "block", "pyramid", "rock"]

# Bar orientation (0 horizontal, 1 vertical) of each class around the ring of views. Every class
# shows both orientations and the five sequences differ under every rotation, so a single view
# never decides the class while all six always do. Each target starts at a random rotation.
TOY_PATTERNS = np.array([
    [0, 0, 0, 0, 0, 1],
    [0, 0, 0, 0, 1, 1],
    [0, 0, 0, 1, 0, 1],
    [0, 0, 1, 0, 0, 1],
    [0, 0, 0, 1, 1, 1],
])


def toy_view(orientation: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """One toy view: speckled seabed, a bright bar and its shadow, float32 [size, size]."""
    image = rng.exponential(0.1, size=(size, size)).astype(np.float32)
    centre, half_long, half_short = size // 2, size // 4, max(1, size // 16)
    rows = slice(centre - half_short, centre + half_short)
    cols = slice(centre - half_long, centre + half_long)
    if orientation == 1:
        rows, cols = cols, rows
    image[rows, cols] = rng.exponential(1.0, size=image[rows, cols].shape) + 1.0
    shadow_cols = slice(cols.stop, min(size, cols.stop + size // 8))
    image[rows, shadow_cols] = 0.0  # the shadow falls away from the sonar, towards far range
    return image


def make_toy_store(path: Path, *, target_count: int = 30, view_count: int = 6, size: int = 32, seed: int = 0,
                   with_yaw: bool = True, with_volume: bool = True, complete: bool = True,
                   dtype: str = "float16", shard_targets: int | None = None) -> Path:
    """Write a tiny dataset store with the ``sonarsim`` layout (one file per chunk, or
    ``shard_targets`` targets per shard file); returns its path."""
    import zarr

    rng = np.random.default_rng(seed)
    classes = np.arange(target_count, dtype=np.int64) % len(CLASS_NAMES)
    first_heading_deg = rng.uniform(0.0, 360.0, target_count)
    thetas_deg = np.mod(first_heading_deg[:, None] + 360.0 * np.arange(view_count)[None, :] / view_count, 360.0)
    images = np.empty((target_count, view_count, size, size), dtype=np.float32)
    ring = TOY_PATTERNS.shape[1]
    for n in range(target_count):
        rotation = int(rng.integers(ring))
        for k in range(view_count):
            images[n, k] = toy_view(int(TOY_PATTERNS[classes[n], (k + rotation) % ring]), size, rng)
    split = np.zeros(target_count, dtype=np.uint8)
    split[int(0.6 * target_count):int(0.8 * target_count)] = 1
    split[int(0.8 * target_count):] = 2
    group = zarr.open_group(str(path), mode="w")
    shards = None if shard_targets is None else (shard_targets, view_count, size, size)
    group.create_array("images", data=images.astype(dtype), chunks=(1, view_count, size, size), shards=shards)
    group.create_array("labels", data=np.zeros((target_count, view_count, size, size), np.uint8),
                       chunks=(1, view_count, size, size), shards=shards)
    group.create_array("classes", data=classes)
    group.create_array("thetas_deg", data=thetas_deg.astype(np.float32))
    group.create_array("split", data=split)
    if with_volume:
        group.create_array("volume_m3", data=rng.uniform(0.01, 0.06, target_count).astype(np.float32))
    if with_yaw:
        group.create_array("yaw_deg", data=rng.uniform(0.0, 360.0, target_count).astype(np.float32))
    group.attrs.update({"config": {"toy": True, "size_px": size}, "seed": seed, "version": "toy-1",
                        "commit": "unknown", "class_names": CLASS_NAMES, "complete": complete})
    if shard_targets is not None:
        group.attrs["layout"] = {"kind": "sharded", "shard_targets": shard_targets}
    return path


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Tiny models run fastest, and unaffected by a busy neighbour core, on one thread."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def toy_store(tmp_path_factory) -> Path:
    return make_toy_store(tmp_path_factory.mktemp("store") / "toy.zarr")


def test_dataset_items_have_documented_shapes(toy_store):
    """A ViewStack holds [K, 1, H, W] float32 images, a label, K angles and the IMVP bins."""
    dataset = ViewStackDataset(toy_store, "train")
    item = dataset[0]
    assert item.images.shape == (6, 1, 32, 32) and item.images.dtype == torch.float32
    assert item.label.dtype == torch.int64 and item.angles_rad.shape == (6,)
    assert item.aspect_bins.shape == (6,) and 0 <= int(item.volume_bin) <= 3
    assert (item.images >= 0).all()


@pytest.mark.parametrize("split, count", [("train", 18), ("val", 6), ("test", 6), ("all", 30)])
def test_split_sizes(toy_store, split, count):
    """Each split selects the targets whose split code matches (all: every target)."""
    assert len(ViewStackDataset(toy_store, split)) == count


def test_preload_matches_lazy_reading(toy_store):
    """Preloading the split gives exactly the images read lazily per target."""
    lazy, eager = ViewStackDataset(toy_store, "val"), ViewStackDataset(toy_store, "val", preload=True)
    for item in range(len(lazy)):
        assert torch.equal(lazy[item].images, eager[item].images)


def test_angles_are_offsets_from_first_contact():
    """Angles are (theta_k - theta_0) mod 360 in radians, wrap-safe at 360 deg."""
    thetas = np.array([[350.0, 50.0, 110.0, 170.0, 230.0, 290.0]])
    expected = np.deg2rad([0.0, 60.0, 120.0, 180.0, 240.0, 300.0])
    np.testing.assert_allclose(view_angles_rad(thetas)[0], expected, atol=1e-6)


def test_volume_bins_follow_authors_edges():
    """Volumes split at 0.02 / 0.035 / 0.05 m^3 into 4 bins."""
    bins = volume_bins_of(np.array([0.01, 0.02, 0.03, 0.04, 0.05, 0.2]), (0.02, 0.035, 0.05))
    assert bins.tolist() == [0, 1, 1, 2, 3, 3]


def test_aspect_bins_shift_by_one_per_slot():
    """With K views 60 deg apart, view k's aspect bin is (bin of view 0 - k) mod K."""
    thetas = (17.0 + 60.0 * np.arange(6))[None, :]
    bins = aspect_bins_of(np.array([100.0]), thetas, 6)[0]
    assert bins.tolist() == [(bins[0] - k) % 6 for k in range(6)]


def test_store_info_reads_attributes(toy_store):
    """Store info reports sizes, class names and optional arrays."""
    info = read_store_info(toy_store)
    assert (info.target_count, info.view_count, info.image_shape) == (30, 6, (32, 32))
    assert info.class_names == tuple(CLASS_NAMES) and info.has_yaw and info.has_volume


def test_missing_and_incomplete_stores_are_rejected(tmp_path):
    """A missing store and one whose writing is unfinished raise DatasetError."""
    with pytest.raises(DatasetError, match="does not exist"):
        ViewStackDataset(tmp_path / "nowhere.zarr")
    store = make_toy_store(tmp_path / "partial.zarr", target_count=5, complete=False)
    with pytest.raises(DatasetError, match="incomplete"):
        ViewStackDataset(store)


def test_toy_views_need_several_views():
    """In the toy problem no single view decides the class, but the full ring always does."""
    assert all(set(pattern.tolist()) == {0, 1} for pattern in TOY_PATTERNS)
    rings = [{tuple(np.roll(p, r)) for r in range(p.size)} for p in TOY_PATTERNS]
    assert all(not (a & b) for i, a in enumerate(rings) for b in rings[i + 1:])
