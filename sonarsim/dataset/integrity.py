"""Checksums and the bytes of a unit's files: encoding them for the writer, checking them for
``verify`` and for a resumed job.

Every target has a completion record, ``checksum[n] = (BLAKE2b-64 of its images chunk's raw
little-endian bytes, the same of its labels chunk)``, computed from the arrays in memory before
they are compressed. A chunk is the Zarr v3 codec chain ``bytes`` (little endian) then ``zstd``
(level 3, no frame checksum); a shard file is its chunks one after the other, then the shard index
(offset and length of each chunk, uint64 little endian, 2^64-1 for an absent chunk) and the index's
CRC32C, as Zarr's ``sharding_indexed`` codec (index at the end) reads it. The arrays' ``zarr.json``
are checked to name exactly this chain before any of this code reads a file.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..view import LABEL_NAMES
from .config import DatasetConfig
from .layout import TARGET_ARRAYS, ZSTD_LEVEL, StoreLayout

EMPTY = 2**64 - 1
"""Offset and length of an absent chunk in a shard index."""


def digest(values: np.ndarray) -> int:
    """BLAKE2b-64 of an array's little-endian C-order bytes, as a non-zero integer (0 = no record)."""
    values = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))
    value = int.from_bytes(hashlib.blake2b(values.data, digest_size=8).digest(), "little")
    return value or 1


def _zstd():
    from numcodecs.zstd import Zstd

    return Zstd(level=ZSTD_LEVEL)


def _crc32c(data: bytes) -> bytes:
    import google_crc32c

    return int(google_crc32c.value(data)).to_bytes(4, "little")


def encode_chunk(values: np.ndarray) -> bytes:
    """One chunk's file bytes (or its bytes inside a shard): raw little endian, zstd."""
    values = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))
    return bytes(_zstd().encode(values))


def shard_bytes(chunks: list[bytes], slots: int) -> bytes:
    """A shard file holding ``chunks`` in its first slots (the rest absent)."""
    index = np.full((slots, 2), EMPTY, dtype="<u8")
    offset = 0
    for i, chunk in enumerate(chunks):
        index[i] = (offset, len(chunk))
        offset += len(chunk)
    raw = index.tobytes()
    return b"".join(chunks) + raw + _crc32c(raw)


def unit_file_bytes(layout: StoreLayout, chunks: list[bytes]) -> bytes:
    """The file of a unit: a shard of its chunks, or (one file per chunk) the one chunk."""
    return shard_bytes(chunks, layout.shard_targets) if layout.sharded else chunks[0]


def split_unit_file(layout: StoreLayout, data: bytes, count: int) -> list[bytes | None]:
    """The chunks of a unit's file, in target order (None: absent). Raises ValueError for a shard
    whose index is cut short, fails its CRC32C or points outside the file."""
    if not layout.sharded:
        return [data]
    slots = layout.shard_targets
    size = slots * 16 + 4
    if len(data) < size:
        raise ValueError(f"shard of {len(data)} bytes is shorter than its index ({size} bytes)")
    raw = data[-size:-4]
    if _crc32c(raw) != data[-4:]:
        raise ValueError("shard index does not match its CRC32C")
    index = np.frombuffer(raw, dtype="<u8").reshape(slots, 2)
    chunks: list[bytes | None] = []
    for offset, length in index[:count]:
        if offset == EMPTY and length == EMPTY:
            chunks.append(None)
        elif int(offset) + int(length) > len(data) - size:
            raise ValueError("shard index points outside the shard")
        else:
            chunks.append(data[int(offset) : int(offset) + int(length)])
    return chunks


def decode_chunk(data: bytes, dtype: np.dtype, shape: tuple[int, ...]) -> np.ndarray:
    """A chunk's values. Raises ValueError (or numcodecs' errors) if it does not decode to them."""
    raw = _zstd().decode(data)
    expected = int(np.prod(shape)) * np.dtype(dtype).itemsize
    if len(raw) != expected:
        raise ValueError(f"decodes to {len(raw)} bytes, expected {expected}")
    return np.frombuffer(raw, dtype=np.dtype(dtype).newbyteorder("<")).reshape(shape)


# ---------------------------------------------------------------------------------------------
# Checking targets against their records


@dataclass(frozen=True)
class TargetProblem:
    """Something wrong with one target's chunks."""

    index: int
    """Target index."""
    chunk: str
    """Where: the chunk's file, e.g. 'images/c/5/0/0/0', and in a sharded store the chunk's slot."""
    reason: str
    """What is wrong."""

    def __str__(self) -> str:
        return f"target {self.index}: {self.chunk} {self.reason}"


def _chunk_shapes(config: DatasetConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    k, (h, w) = config.view_count, config.image_shape
    return {"images": (np.dtype(config.dtype), (k, h, w)), "labels": (np.dtype(np.uint8), (k, h, w)),
            "checksum": (np.dtype(np.uint64), (2,))}


def _read_unit(root: Path, layout: StoreLayout, unit: int, count: int) -> dict:
    """Per array: ('missing'), ('error', text) or ('chunks', list of bytes | None)."""
    files = {}
    for name in TARGET_ARRAYS:
        key = layout.unit_key(name, 2 if name == "checksum" else 4, unit)
        try:
            data = (root / key).read_bytes()
        except FileNotFoundError:
            files[name] = ("missing", key)
            continue
        except OSError as exc:
            files[name] = ("error", key, f"cannot be read ({exc.strerror})")
            continue
        try:
            files[name] = ("chunks", key, split_unit_file(layout, data, count))
        except ValueError as exc:
            files[name] = ("error", key, f"cannot be decoded ({exc})")
    return files


def check_unit(root: Path, layout: StoreLayout, config: DatasetConfig, unit: int) -> list[TargetProblem]:
    """Problems of every target of a unit: chunks present, decodable, finite, labels in range,
    equal to their records."""
    first, stop = layout.unit_range(unit, config.target_count)
    files = _read_unit(root, layout, unit, stop - first)
    shapes = _chunk_shapes(config)
    if all(f[0] == "missing" for f in files.values()):
        key = files["checksum"][1]
        return [TargetProblem(n, key, "is missing: the target has not been written") for n in range(first, stop)]
    problems = []
    for n in range(first, stop):
        values, where = {}, {}
        for name in TARGET_ARRAYS:
            kind, key, *rest = files[name]
            where[name] = key if not layout.sharded else f"{key} (chunk {n - first} of the shard)"
            if kind == "missing":
                problems.append(TargetProblem(n, key, "is missing"))
            elif kind == "error":
                problems.append(TargetProblem(n, where[name], rest[0]))
            elif rest[0][n - first] is None:
                problems.append(TargetProblem(n, where[name], "is missing"))
            else:
                try:
                    values[name] = decode_chunk(rest[0][n - first], *shapes[name])
                except Exception as exc:  # numcodecs raises RuntimeError for corrupt frames
                    problems.append(TargetProblem(n, where[name], f"cannot be decoded ({type(exc).__name__}: {exc})"))
        problems.extend(_check_values(n, values, where))
    return problems


def _check_values(n: int, values: dict, where: dict) -> list[TargetProblem]:
    problems = []
    if "checksum" in values and 0 in values["checksum"]:
        problems.append(TargetProblem(n, where["checksum"], "holds no completion record"))
        values.pop("checksum")
    if "images" in values:
        im = values["images"]
        if not np.all(np.isfinite(im)):
            problems.append(TargetProblem(n, where["images"], "holds non-finite values"))
        elif np.any(im < 0):
            problems.append(TargetProblem(n, where["images"], "holds negative intensities"))
    if "labels" in values and np.any(values["labels"] >= len(LABEL_NAMES)):
        problems.append(TargetProblem(n, where["labels"], f"holds labels outside 0..{len(LABEL_NAMES) - 1}"))
    if "checksum" in values:
        for column, name in enumerate(("images", "labels")):
            if name in values and digest(values[name]) != int(values["checksum"][column]):
                problems.append(TargetProblem(n, where[name], "does not match its checksum record (corrupted)"))
    return problems


def thread_count() -> int:
    """Threads for compressing, hashing and file I/O (all release the GIL): the machine's cores."""
    return max(1, min(32, os.cpu_count() or 1))


def check_targets(
    path: str | os.PathLike,
    layout: StoreLayout,
    config: DatasetConfig,
    indices: Iterable[int],
    *,
    on_done: Callable[[int], None] | None = None,
) -> list[TargetProblem]:
    """Check the units holding ``indices``, on a thread pool; problems in target order.

    A missing chunk reads as the fill value in Zarr, so presence is checked on disk; a corrupt one
    fails to decode or no longer matches its BLAKE2b record.
    """
    root = Path(path)
    wanted = {int(n) for n in indices}
    units = layout.units(wanted, config.target_count)
    problems: list[TargetProblem] = []
    with ThreadPoolExecutor(max_workers=thread_count(), thread_name_prefix="dataset-check") as pool:
        for unit, found in zip(units, pool.map(lambda u: check_unit(root, layout, config, u), units)):
            problems.extend(p for p in found if p.index in wanted)
            if on_done:
                first, stop = layout.unit_range(unit, config.target_count)
                on_done(len(wanted.intersection(range(first, stop))))
    return sorted(problems, key=lambda p: p.index)


def read_records(path: str | os.PathLike, layout: StoreLayout, config: DatasetConfig) -> np.ndarray:
    """bool [N]: targets whose checksum record is present, decodable and non-zero (the resume test)."""
    root = Path(path)
    count = config.target_count
    dtype, shape = _chunk_shapes(config)["checksum"]

    def unit_records(unit: int) -> list[bool]:
        first, stop = layout.unit_range(unit, count)
        try:
            data = (root / layout.unit_key("checksum", 2, unit)).read_bytes()
            chunks = split_unit_file(layout, data, stop - first)
        except (OSError, ValueError):
            return [False] * (stop - first)
        done = []
        for chunk in chunks:
            try:
                done.append(chunk is not None and bool(np.all(decode_chunk(chunk, dtype, shape) != 0)))
            except Exception:  # an undecodable record: the target is not done
                done.append(False)
        return done

    units = range(layout.unit_of(count - 1) + 1)
    with ThreadPoolExecutor(max_workers=thread_count(), thread_name_prefix="dataset-records") as pool:
        flags = [flag for unit in pool.map(unit_records, units) for flag in unit]
    return np.array(flags, dtype=bool)


def read_target(path: str | os.PathLike, layout: StoreLayout, config: DatasetConfig, index: int) -> dict[str, np.ndarray]:
    """One target's images, labels and checksum record, decoded from the unit's files.

    Raises:
        ValueError (or OSError, numcodecs' errors): a file is missing or does not decode.
    """
    unit = layout.unit_of(index)
    first, stop = layout.unit_range(unit, config.target_count)
    values = {}
    for name, (dtype, shape) in _chunk_shapes(config).items():
        data = (Path(path) / layout.unit_key(name, 2 if name == "checksum" else 4, unit)).read_bytes()
        chunk = split_unit_file(layout, data, stop - first)[index - first]
        if chunk is None:
            raise ValueError(f"{name} chunk of target {index} is absent")
        values[name] = decode_chunk(chunk, dtype, shape)
    return values


__all__ = ["TargetProblem", "check_targets", "check_unit", "decode_chunk", "digest", "encode_chunk", "read_target",
           "read_records", "shard_bytes", "split_unit_file", "unit_file_bytes"]
