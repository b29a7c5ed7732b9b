"""The store on disk: its arrays, its layout (shards or one file per chunk), creating and opening it.

Layouts. ``images``, ``labels`` and ``checksum`` have one chunk per target. In a sharded store
(``attrs["layout"] = {"kind": "sharded", "shard_targets": S}``) S consecutive targets' chunks sit
in one shard file per array (Zarr's ``sharding_indexed`` codec), so a reader sees the same arrays
and the store has S times fewer files; a store without ``attrs["layout"]`` has the first layout,
one file per chunk, and is read, verified and resumed as it is. Either way the unit a job writes is
one file per array: a whole shard (or one target's chunk), images and labels first, then the
checksum file, so a file on disk is never half of a unit.
"""

from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_json, check_name_lengths
from sonarsim.core.errors import ConfigError, DatasetError
from sonarsim.dataset.config import FORMAT, DatasetConfig
from sonarsim.dataset.zarr_v3 import memory_group, open_v3_group, read_json

DEFAULT_SHARD_TARGETS = 32
"""Targets per shard file of a new store: 8,000 targets make 250 shards per array."""
MAX_SHARD_TARGETS = 1024
ZSTD_LEVEL = 3
TARGET_ARRAYS = ("images", "labels", "checksum")
"""Arrays with one chunk per target, written as targets are rendered."""
_TEMP_FILE = re.compile(r"(\.[0-9a-f]{32}\.partial$)|(^\..*\.tmp$)")
"""Temporary files of a killed writer: zarr's (``<name>.<hex>.partial``) and ours
(``.tmp-XXXXXXXX.tmp``; older versions wrote ``.<name>.*.tmp``)."""

STAGING_DIR = ".creating"
"""Folder inside a store's directory in which a new store is made before it is moved into place."""

ARRAY_DESCRIPTIONS = {
    "images": "linear intensity of each view; rows along-track (pings), columns range bins",
    "labels": "per-pixel label: 0 seabed, 1 target highlight, 2 shadow, 3 no data",
    "checksum": "completion record: BLAKE2b-64 of (store key, target index, array, chunk bytes) of the images and "
                "labels chunks, and of (store key, target index) (0: not written)",
    "classes": "class index into attrs.class_names",
    "split": "0 train, 1 val, 2 test",
    "thetas_deg": "heading of each view's pass [deg]; view k = thetas_deg[:, 0] + 360 k / K, not reduced mod 360",
    "speckle_seed": "speckle and noise seed of each view",
    "noise_level": "mean additive noise intensity of each view, on the images' linear scale (only in stores "
                   "made with per-view noise levels, config.scene.view_noise_level)",
    "volume_m3": "volume of the whole target, buried part included [m^3]",
    "dims_m": "target dimensions in the class's order (attrs.class_dims), NaN-padded [m]",
    "yaw_deg": "heading of the target's body x axis, counter-clockwise from the scene's +x [deg]",
    "tilt_deg": "pitch of the target about its body y axis [deg]",
    "burial_m": "depth by which the target sinks below its resting height [m]",
    "shape_seed": "seed of the procedural rock shape (unused by other classes)",
    "mu_target": "backscatter strength of the target (dimensionless)",
    "mu_seabed": "mean backscatter strength of the seabed (dimensionless)",
    "texture_seed": "seed of the seabed reflectivity texture",
    "terrain_seed": "seed of the seabed relief noise",
    "terrain_amplitude_m": "amplitude of the seabed relief [m]",
    "terrain_wavelength_m": "base wavelength of the seabed relief [m]",
    "terrain_persistence": "fBm gain per octave of the relief",
    "range_m": "slant (or ground) range of each image column's centre [m]",
    "along_m": "along-track position of each image row relative to closest approach [m]",
}


@dataclass(frozen=True)
class StoreLayout:
    """How the per-target arrays are split into files (not part of the store's identity: every
    layout holds the same arrays)."""

    shard_targets: int = DEFAULT_SHARD_TARGETS
    """Targets per shard file; 0: one file per chunk (the first layout)."""

    def __post_init__(self) -> None:
        s = self.shard_targets
        if not (isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_SHARD_TARGETS):
            raise ConfigError(f"shard_targets must be an integer in 0..{MAX_SHARD_TARGETS} (got {s!r})",
                              fields=("shard_targets",))

    @property
    def sharded(self) -> bool:
        return self.shard_targets > 0

    @property
    def unit_targets(self) -> int:
        """Targets per write unit: a shard, or one target."""
        return max(1, self.shard_targets)

    def to_attrs(self) -> dict:
        return {"kind": "sharded", "shard_targets": self.shard_targets} if self.sharded else {"kind": "chunks"}

    @classmethod
    def from_attrs(cls, value) -> "StoreLayout":
        """The layout an ``attrs["layout"]`` records (absent: one file per chunk)."""
        if value is None:
            return cls(0)
        if isinstance(value, dict) and value.get("kind") == "chunks":
            return cls(0)
        if isinstance(value, dict) and value.get("kind") == "sharded":
            count = value.get("shard_targets")
            if isinstance(count, int) and not isinstance(count, bool) and 1 <= count <= MAX_SHARD_TARGETS:
                return cls(count)
        raise DatasetError(f"attrs.layout {json.dumps(value)} is not a layout this code knows")

    def unit_of(self, index: int) -> int:
        return index // self.unit_targets

    def unit_range(self, unit: int, target_count: int) -> tuple[int, int]:
        """[first, stop) targets of a unit."""
        first = unit * self.unit_targets
        return first, min(first + self.unit_targets, target_count)

    def units(self, indices, target_count: int) -> list[int]:
        """Sorted units that hold any of ``indices``."""
        return sorted({self.unit_of(int(n)) for n in indices})

    def unit_key(self, name: str, ndim: int, unit: int) -> str:
        """Key of a unit's file inside the store, e.g. 'images/c/5/0/0/0'."""
        return f"{name}/c/{unit}" + "/0" * (ndim - 1)


def array_specs(config: DatasetConfig, metadata: dict[str, np.ndarray], layout: StoreLayout) -> dict[str, dict]:
    """Every array of the store: shape, dtype, chunks, shards, fill value and dimension names."""
    n, k = config.target_count, config.view_count
    h, w = config.image_shape
    s = layout.shard_targets

    def per_target(shape, dtype, fill, dims):
        chunks = (1, *shape[1:])
        shards = (s, *shape[1:]) if layout.sharded else None
        return {"shape": shape, "dtype": np.dtype(dtype), "chunks": chunks, "shards": shards, "fill_value": fill,
                "dimension_names": dims}

    # Fill values that no rendered target has, so a missing chunk is visible to any reader.
    specs = {
        "images": per_target((n, k, h, w), config.dtype, np.nan, ("target", "view", "ping", "bin")),
        "labels": per_target((n, k, h, w), "uint8", 255, ("target", "view", "ping", "bin")),
        "checksum": per_target((n, 3), "uint64", 0, ("target", "record")),
    }
    for name, values in metadata.items():
        dims = {1: ("target",), 2: ("target", "view" if name in ("thetas_deg", "speckle_seed") else "dim")}[values.ndim]
        if name == "range_m":
            dims = ("bin",)
        elif name == "along_m":
            dims = ("ping",)
        specs[name] = {"shape": values.shape, "dtype": values.dtype, "chunks": values.shape, "shards": None,
                       "fill_value": np.nan if values.dtype.kind == "f" else 0, "dimension_names": dims}
    return specs


def create_arrays(group, specs: dict[str, dict]) -> dict:
    """Create every array of ``specs`` in ``group`` (any zarr store); returns them by name."""
    from zarr.codecs import ZstdCodec

    arrays = {}
    for name, spec in specs.items():
        arrays[name] = group.create_array(
            name=name,
            shape=spec["shape"],
            dtype=spec["dtype"],
            chunks=spec["chunks"],
            shards=spec["shards"],
            fill_value=spec["fill_value"],
            dimension_names=spec["dimension_names"],
            attributes={"description": ARRAY_DESCRIPTIONS[name]},
            compressors=ZstdCodec(level=ZSTD_LEVEL),
            config={"write_empty_chunks": True},
        )
    return arrays


def expected_array_metadata(specs: dict[str, dict]) -> dict[str, dict]:
    """The ``zarr.json`` of every array as zarr writes it for ``specs`` (made in memory)."""
    group, store = memory_group()
    create_arrays(group, specs)
    return {name: json.loads(store._store_dict[f"{name}/zarr.json"].to_bytes()) for name in specs}


def read_attrs(path: Path) -> dict:
    """The root group's attributes, read from its zarr.json (DatasetError if unreadable)."""
    meta = read_json(path / "zarr.json", f"{path} is not a readable dataset store")
    attrs = meta.get("attributes", {})
    return attrs if isinstance(attrs, dict) else {}


def write_attrs(path: Path, attrs: dict) -> None:
    """Replace the root group's attributes (the whole zarr.json written atomically)."""
    meta = read_json(path / "zarr.json", f"{path} is not a readable dataset store")
    meta["attributes"] = attrs
    atomic_write_json(path / "zarr.json", meta)


def unfinished_creation(path: Path) -> bool:
    """Whether ``path`` holds what a killed creation leaves: no ``zarr.json``, the staging folder,
    and nothing but the store's own arrays beside it (``publish_staged`` was cut short)."""
    if (path / "zarr.json").exists() or not (path / STAGING_DIR).is_dir():
        return False
    return all(name == STAGING_DIR or name in ARRAY_DESCRIPTIONS for name in os.listdir(path))


def fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (a checksum file must not outlive its data)."""
    fd = os.open(folder, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def publish_staged(staging: Path, path: Path) -> None:
    """Move a store made whole in ``staging`` (inside ``path``) into place: every array's folder,
    then the root ``zarr.json`` (from that rename on the store exists, whole), then the staging
    folder removed. A kill before the last rename leaves ``unfinished_creation``; after it, an
    empty staging folder (``remove_staging``)."""
    for name in sorted(os.listdir(staging)):
        if name != "zarr.json":
            os.rename(staging / name, path / name)
    fsync_dir(path)
    os.rename(staging / "zarr.json", path / "zarr.json")
    fsync_dir(path)
    os.rmdir(staging)


def remove_staging(path: Path) -> None:
    """Remove the staging folder that a creation killed after its last rename left (empty)."""
    import shutil

    if (path / STAGING_DIR).is_dir() and not (path / STAGING_DIR).is_symlink():
        shutil.rmtree(path / STAGING_DIR)


def inspect_out_dir(path: Path) -> str:
    """'create' (DIR missing, its folder writable), 'empty' (an empty folder), 'unfinished' (a
    creation killed before the store was in place: made again) or 'store'.

    Raises DatasetError for anything else; touches nothing.
    """
    if path.exists() or path.is_symlink():
        if not path.is_dir():
            raise DatasetError(f"out_path {path} is not a directory", fields=('out_path',))
        if not os.access(path, os.W_OK | os.X_OK):
            raise DatasetError(f"out_path {path} is not writable", fields=('out_path',))
        if (path / "zarr.json").is_file():
            return "store"
        if unfinished_creation(path):
            return "unfinished"
        if any(path.iterdir()):
            raise DatasetError(f"out_path {path} is not empty and is not a dataset store; use another out_path or delete it", fields=('out_path',))
        return "empty"
    check_name_lengths(path, what="--out")
    parent = path.parent
    if not parent.is_dir():
        what = "is not a folder" if parent.exists() else "does not exist"
        raise DatasetError(f"cannot create out_path {path}: {parent} {what}", fields=('out_path',))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise DatasetError(f"cannot create out_path {path}: folder {parent} is not writable", fields=('out_path',))
    return "create"


def open_store(path: str | os.PathLike, *, mode: str = "r"):
    """Open a dataset store's group (Zarr v3 only, safe codecs only) and check it is one of ours.

    Raises:
        DatasetError: not a store, not Zarr v3, or of another format.
    """
    path = Path(path)
    if unfinished_creation(path):
        raise DatasetError(f"{path} is a dataset store whose creation did not finish (the job was stopped while it "
                           "made the store); run the same `python -m sonarsim dataset` command again to make it")
    if not (path / "zarr.json").is_file() and not any((path / n).exists() for n in (".zgroup", ".zarray")):
        raise DatasetError(f"{path} is not a dataset store (no zarr.json)")
    group = open_v3_group(path, mode=mode)
    check_format(path, dict(group.attrs))
    return group


def check_format(path: Path, attrs: dict) -> None:
    """Refuse a store whose ``attrs["format"]`` is not ``FORMAT`` (one line; an older format of ours
    is told to be made again)."""
    found = attrs.get("format")
    if found == FORMAT:
        return
    if isinstance(found, str) and found.startswith("sonarsim-dataset/"):
        raise DatasetError(f"{path} is a dataset store of format {found}, which this sonarsim does not read (it reads "
                           f"{FORMAT}, whose checksums bind each target's index); make it again with `python -m "
                           "sonarsim dataset` into a new out_path", fields=('out_path',))
    raise DatasetError(f"{path} is not a sonarsim dataset store of format {FORMAT} (found {found!r})")


def remove_temp_files(path: Path) -> int:
    """Delete temporary files left by a killed writer (every file is written, then renamed)."""
    removed = 0
    for folder, _, files in os.walk(path):
        for name in files:
            if _TEMP_FILE.search(name):
                os.unlink(os.path.join(folder, name))
                removed += 1
    return removed


def store_size(path: str | os.PathLike) -> tuple[int, int, int]:
    """(bytes in files, file count, bytes allocated on disk) of a store."""
    size = files = disk = 0
    for folder, _, names in os.walk(path):
        for name in names:
            st = os.stat(os.path.join(folder, name))
            size += st.st_size
            disk += getattr(st, "st_blocks", 0) * 512
            files += 1
    return size, files, disk
