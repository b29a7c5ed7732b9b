"""Rows of a store's per-target arrays (``images``, ``labels``) read straight from its files.

Zarr's reader pays about a millisecond of overhead per chunk and per request: a split's targets are
scattered over the store, so reading one through Zarr costs one request per run of neighbours, and
a whole training split of 5,600 targets took 18 s of a GPU host's time. The store's byte layout is
fixed (``sonarsim.dataset.integrity``: one chunk per target, ``bytes`` then ``zstd``, in shard files
with the index at the end), so :class:`TargetRows` reads each shard file once, splits it by its
index and decodes the chunks it needs on a thread pool (zstd releases the GIL). It is used only
where the array's ``zarr.json`` names exactly that layout (:func:`target_rows`); anything else is
read through Zarr. The values are Zarr's, byte for byte (``tests/test_dataset_rows.py``).
"""

from __future__ import annotations

import json
import os
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from sonarsim.dataset.integrity import decode_chunk, split_unit_file
from sonarsim.dataset.layout import ZSTD_LEVEL, StoreLayout, read_attrs

_ZSTD = {"name": "zstd", "configuration": {"level": ZSTD_LEVEL, "checksum": False}}
_INDEX_CODECS = [{"name": "bytes", "configuration": {"endian": "little"}}, {"name": "crc32c"}]


class TargetRows:
    """A per-target array's rows, read from the store's unit files (a shard, or one chunk each).

    Args:
        path: the store.
        name: the array (``images`` or ``labels``).
        layout: the store's layout.
        dtype: the array's dtype.
        shape: the array's shape, targets first.
        threads: decoding threads (default: the cores, at most 8).
    """

    def __init__(self, path: str | os.PathLike, name: str, layout: StoreLayout, dtype: np.dtype,
                 shape: tuple[int, ...], threads: int | None = None) -> None:
        self.path = Path(path)
        self.name = name
        self.layout = layout
        self.dtype = np.dtype(dtype)
        self.shape = tuple(int(s) for s in shape)
        self.threads = threads or min(8, os.cpu_count() or 1)
        self._cached: tuple[int, list[bytes | None]] | None = None  # the last unit row() read

    def _unit_chunks(self, unit: int) -> list[bytes | None]:
        """The chunks of one unit's file, in target order (None: absent)."""
        first, stop = self.layout.unit_range(unit, self.shape[0])
        data = (self.path / self.layout.unit_key(self.name, len(self.shape), unit)).read_bytes()
        return split_unit_file(self.layout, data, stop - first)

    def _decode(self, chunks: list[bytes | None], unit: int, index: int) -> np.ndarray:
        chunk = chunks[index - unit * self.layout.unit_targets]
        if chunk is None:
            raise ValueError(f"the chunk of target {index} is absent")
        try:
            return decode_chunk(chunk, self.dtype, self.shape[1:])
        except (RuntimeError, ValueError) as exc:  # numcodecs raises RuntimeError for a bad frame
            raise ValueError(f"the chunk of target {index} does not decode ({exc})") from None

    def row(self, index: int) -> np.ndarray:
        """One target's row (its unit's file read once for consecutive calls)."""
        unit = self.layout.unit_of(index)
        if self._cached is None or self._cached[0] != unit:
            self._cached = (unit, self._unit_chunks(unit))
        return self._decode(self._cached[1], unit, index).copy()

    def read(self, indices: np.ndarray) -> np.ndarray:
        """Rows ``indices`` (any order, repeats allowed), as one array [len(indices), *shape[1:]].

        Raises:
            ValueError: an index outside the array, or a unit file that does not split or decode.
            OSError: a unit file that cannot be read.
        """
        indices = np.asarray(indices, dtype=np.int64)
        if indices.size and (indices.min() < 0 or indices.max() >= self.shape[0]):
            raise ValueError(f"target indices must be in 0..{self.shape[0] - 1}")
        out = np.empty((indices.shape[0], *self.shape[1:]), dtype=self.dtype)
        units = indices // self.layout.unit_targets
        order = np.argsort(units, kind="stable")
        bounds = np.flatnonzero(np.diff(units[order])) + 1
        groups = np.split(order, bounds) if order.size else []

        def fill(positions: np.ndarray) -> None:
            unit = int(units[positions[0]])
            chunks = self._unit_chunks(unit)
            for position in positions:
                out[position] = self._decode(chunks, unit, int(indices[position]))

        with ThreadPoolExecutor(self.threads) as pool:
            list(pool.map(fill, groups))  # raises the first group's error
        return out


def target_rows(path: str | os.PathLike, name: str, threads: int | None = None) -> TargetRows | None:
    """A :class:`TargetRows` of array ``name`` of the store at ``path``, or None where the array's
    ``zarr.json`` is not exactly the per-target layout this module reads (then read it with Zarr)."""
    root = Path(path)
    try:
        attrs = read_attrs(root)
        layout = StoreLayout.from_attrs(attrs.get("layout"))
        meta = json.loads((root / name / "zarr.json").read_text())
    except Exception:  # not a store this module knows: Zarr reads it and reports what is wrong
        return None
    shape = meta.get("shape")
    if not (isinstance(shape, list) and len(shape) >= 2 and all(isinstance(s, int) for s in shape)):
        return None
    data_type = meta.get("data_type")
    if data_type not in ("float16", "float32", "uint8"):
        return None
    inner = [1, *shape[1:]]
    # one-byte values have no byte order: zarr writes their bytes codec without one
    chunk_codecs = [{"name": "bytes"} if data_type == "uint8" else {"name": "bytes", "configuration": {"endian": "little"}},
                    _ZSTD]
    if layout.sharded:
        codecs = [{"name": "sharding_indexed", "configuration": {
            "chunk_shape": inner, "codecs": chunk_codecs, "index_codecs": _INDEX_CODECS, "index_location": "end"}}]
        outer = [layout.shard_targets, *shape[1:]]
    else:
        codecs, outer = chunk_codecs, inner
    grid = {"name": "regular", "configuration": {"chunk_shape": outer}}
    if meta.get("codecs") != codecs or meta.get("chunk_grid") != grid:
        return None
    return TargetRows(root, name, layout, np.dtype(data_type), tuple(shape), threads)
