"""Checksums and the bytes of a unit's files: encoding them for the writer, checking them for
``verify`` and for a resumed job.

Every target has a completion record, ``checksum[n] = (images digest, labels digest, tag)``,
computed from the arrays in memory before they are compressed. A digest is the BLAKE2b-64 of the
store's key, the target's index, the array's name and the chunk's raw little-endian bytes; the tag
is the BLAKE2b-64 of the key and the index alone. The key (``store_key``) is the BLAKE2b-128 of the
store's format and config. A record therefore binds its chunks to their target and their store: a
shard moved to another target's place, or taken from another store, no longer matches, and the
tag names the target whose data it holds (``TargetProblem.holds``). A chunk is the Zarr v3 codec chain ``bytes`` (little endian) then ``zstd``
(level 3, no frame checksum); a shard file is its chunks one after the other, then the shard index
(offset and length of each chunk, uint64 little endian, 2^64-1 for an absent chunk) and the index's
CRC32C, as Zarr's ``sharding_indexed`` codec (index at the end) reads it. The arrays' ``zarr.json``
are checked to name exactly this chain before any of this code reads a file.
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Iterable
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sonarsim.oid.view import LABEL_NAMES
from sonarsim.dataset.config import FORMAT, DatasetConfig
from sonarsim.dataset.layout import TARGET_ARRAYS, ZSTD_LEVEL, StoreLayout

EMPTY = 2**64 - 1
"""Offset and length of an absent chunk in a shard index."""


def _numbers_as_floats(value):
    """A JSON tree with every number a float, so that 3 and 3.0 (equal settings) give one key."""
    if isinstance(value, dict):
        return {str(k): _numbers_as_floats(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_numbers_as_floats(v) for v in value]
    if isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool):
        return float(value)
    return value


def store_key(config: DatasetConfig) -> bytes:
    """16 bytes naming a store: BLAKE2b-128 of its format and the canonical JSON of its config."""
    tree = _numbers_as_floats({"format": FORMAT, "config": config.to_dict()})
    text = json.dumps(tree, sort_keys=True, separators=(",", ":"))
    return hashlib.blake2b(text.encode(), digest_size=16).digest()


def _nonzero_hash(*parts: bytes) -> int:
    """BLAKE2b-64 of some byte strings, as a non-zero integer (0 = no record)."""
    h = hashlib.blake2b(digest_size=8)
    for part in parts:
        h.update(part)
    return int.from_bytes(h.digest(), "little") or 1


def digest(values: np.ndarray, *, key: bytes, index: int, array: str) -> int:
    """Digest of one target's chunk of ``array`` ('images' or 'labels'): BLAKE2b-64 of the store's
    key, the target's index, the array's name and the values' little-endian C-order bytes."""
    values = np.ascontiguousarray(values, dtype=values.dtype.newbyteorder("<"))
    return _nonzero_hash(key, int(index).to_bytes(8, "little"), array.encode(), values.data)


def target_tag(key: bytes, index: int) -> int:
    """The record's third column: BLAKE2b-64 of the store's key and the target's index."""
    return _nonzero_hash(key, int(index).to_bytes(8, "little"), b"tag")


def target_record(key: bytes, index: int, images: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """The completion record of one target: uint64 [3] (images digest, labels digest, tag)."""
    return np.array([digest(images, key=key, index=index, array="images"),
                     digest(labels, key=key, index=index, array="labels"), target_tag(key, index)], dtype=np.uint64)


def tag_owners(key: bytes, target_count: int) -> dict[int, int]:
    """Tag -> target index, for naming the target whose data a misplaced chunk holds."""
    return {target_tag(key, n): n for n in range(target_count)}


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


def index_size(layout: StoreLayout) -> int:
    """Bytes at the end of a shard file: the index and its CRC32C."""
    return layout.shard_targets * 16 + 4


def shard_slots(layout: StoreLayout, tail: bytes, file_size: int, count: int) -> list[tuple[int, int] | None]:
    """(offset, length) of the first ``count`` chunks of a shard from the file's last
    ``index_size`` bytes (None: absent). Raises ValueError for an index that is cut short, fails
    its CRC32C or points outside the file."""
    size = index_size(layout)
    if file_size < size or len(tail) < size:
        raise ValueError(f"shard of {file_size} bytes is shorter than its index ({size} bytes)")
    raw = tail[-size:-4]
    if _crc32c(raw) != tail[-4:]:
        raise ValueError("shard index does not match its CRC32C")
    slots: list[tuple[int, int] | None] = []
    for offset, length in np.frombuffer(raw, dtype="<u8").reshape(layout.shard_targets, 2)[:count]:
        if offset == EMPTY and length == EMPTY:
            slots.append(None)
        elif int(offset) + int(length) > file_size - size:
            raise ValueError("shard index points outside the shard")
        else:
            slots.append((int(offset), int(length)))
    return slots


def split_unit_file(layout: StoreLayout, data: bytes, count: int) -> list[bytes | None]:
    """The chunks of a unit's file, in target order (None: absent). Raises ValueError for a shard
    whose index is cut short, fails its CRC32C or points outside the file."""
    if not layout.sharded:
        return [data]
    slots = shard_slots(layout, data[-index_size(layout):], len(data), count)
    return [None if slot is None else data[slot[0] : slot[0] + slot[1]] for slot in slots]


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
    holds: int | None = None
    """The target whose data (chunks and record) sit in this target's place, when they were moved
    or swapped there whole; None otherwise."""

    def __str__(self) -> str:
        return f"target {self.index}: {self.chunk} {self.reason}"


def _chunk_shapes(config: DatasetConfig) -> dict[str, tuple[np.dtype, tuple[int, ...]]]:
    k, (h, w) = config.view_count, config.image_shape
    return {"images": (np.dtype(config.dtype), (k, h, w)), "labels": (np.dtype(np.uint8), (k, h, w)),
            "checksum": (np.dtype(np.uint64), (3,))}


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


@dataclass(frozen=True)
class StoreBinding:
    """What a record is checked against: the store's key and every target's tag."""

    key: bytes
    """``store_key`` of the store's config."""
    owners: dict[int, int]
    """``tag_owners``: tag -> target index."""

    @classmethod
    def of(cls, config: DatasetConfig) -> "StoreBinding":
        key = store_key(config)
        return cls(key, tag_owners(key, config.target_count))


def check_unit(root: Path, layout: StoreLayout, config: DatasetConfig, unit: int,
               binding: StoreBinding | None = None) -> list[TargetProblem]:
    """Problems of every target of a unit: chunks present, decodable, finite, labels in range,
    equal to their records, and the records those of this target of this store."""
    binding = binding or StoreBinding.of(config)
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
        problems.extend(_check_values(n, values, where, binding))
    return problems


_FLOAT_BITS = {2: (np.uint16, 0x7C00, 0x8000), 4: (np.uint32, 0x7F800000, 0x80000000)}
"""Per float size: the unsigned type of its bits, the exponent mask (all ones: inf or NaN), the sign bit."""


def image_value_problem(images: np.ndarray) -> str | None:
    """'holds non-finite values', 'holds negative intensities' (below zero; -0.0 is not), or None.

    Read from the bits (exponent all ones; sign set on a non-zero value): the same answers as
    ``np.isfinite`` and ``< 0``, several times faster on float16, which numpy compares in float32.
    """
    bits = _FLOAT_BITS.get(images.dtype.itemsize) if images.dtype.kind == "f" else None
    if bits is None:  # another dtype: numpy's own tests
        return "holds non-finite values" if not np.all(np.isfinite(images)) else (
            "holds negative intensities" if np.any(images < 0) else None)
    kind, exponent, sign = bits
    raw = np.ascontiguousarray(images, dtype=images.dtype.newbyteorder("=")).view(kind)
    if np.any((raw & kind(exponent)) == kind(exponent)):
        return "holds non-finite values"
    if np.any(raw > kind(sign)):  # finite here: sign bit set and not -0.0
        return "holds negative intensities"
    return None


def _check_values(n: int, values: dict, where: dict, binding: StoreBinding) -> list[TargetProblem]:
    problems = []
    if "checksum" in values and 0 in values["checksum"]:
        problems.append(TargetProblem(n, where["checksum"], "holds no completion record"))
        values.pop("checksum")
    if "images" in values:
        why = image_value_problem(values["images"])
        if why is not None:
            problems.append(TargetProblem(n, where["images"], why))
    if "labels" in values and np.any(values["labels"] >= len(LABEL_NAMES)):
        problems.append(TargetProblem(n, where["labels"], f"holds labels outside 0..{len(LABEL_NAMES) - 1}"))
    if "checksum" not in values:
        return problems
    record = [int(v) for v in values["checksum"]]
    owner = binding.owners.get(record[2])
    if owner is None:
        return problems + [TargetProblem(n, where["checksum"], "holds a record of no target of this store (from "
                                         "another store, or corrupted)")]
    matches = all(name not in values or digest(values[name], key=binding.key, index=owner, array=name) == record[c]
                  for c, name in enumerate(("images", "labels")))
    if owner != n:
        if matches:
            return problems + [TargetProblem(n, where["checksum"], f"holds the data of target {owner} (its files were "
                                             "swapped or moved)", holds=owner)]
        return problems + [TargetProblem(n, where["checksum"], f"holds the record of target {owner}, whose data "
                                         "its chunks do not match either (files swapped or moved, and corrupted)")]
    for column, name in enumerate(("images", "labels")):
        if name in values and digest(values[name], key=binding.key, index=n, array=name) != record[column]:
            problems.append(TargetProblem(n, where[name], "does not match its checksum record (corrupted)"))
    return problems


def describe_indices(indices) -> str:
    """Sorted target indices as runs: '0..3, 7, 9..12'."""
    values = sorted(int(n) for n in indices)
    runs, start = [], 0
    for k in range(1, len(values) + 1):
        if k == len(values) or values[k] != values[k - 1] + 1:
            first, last = values[start], values[k - 1]
            runs.append(str(first) if first == last else f"{first}..{last}")
            start = k
    return ", ".join(runs[:8]) + (f" and {len(runs) - 8} more runs" if len(runs) > 8 else "")


def describe_problems(problems: list[TargetProblem]) -> list[str]:
    """One line per problem, runs of moved targets folded into one line each: 'targets 0..3 hold
    the data of targets 4..7 (their files were swapped or moved)'."""
    lines, run = [], []

    def flush() -> None:
        if len(run) == 1:
            lines.append(str(run[0]))
        elif run:
            lines.append(f"targets {run[0].index}..{run[-1].index} hold the data of targets {run[0].holds}.."
                         f"{run[-1].holds} (their files were swapped or moved)")
        run.clear()

    for p in sorted(problems, key=lambda p: p.index):
        if p.holds is None:
            flush()
            lines.append(str(p))
        elif run and p.index == run[-1].index + 1 and p.holds == run[-1].holds + 1:
            run.append(p)
        else:
            flush()
            run.append(p)
    flush()
    return lines


def thread_count() -> int:
    """Threads for compressing, hashing and file I/O (all release the GIL): the machine's cores."""
    return max(1, min(32, os.cpu_count() or 1))


def _check_units(root: Path, layout: StoreLayout, config: DatasetConfig, units: list[int]) -> list[list[TargetProblem]]:
    """``check_unit`` of each unit, the binding made once (a worker process's task)."""
    binding = StoreBinding.of(config)
    return [check_unit(root, layout, config, unit, binding) for unit in units]


def check_targets(
    path: str | os.PathLike,
    layout: StoreLayout,
    config: DatasetConfig,
    indices: Iterable[int],
    *,
    on_done: Callable[[int], None] | None = None,
    executor: Executor | None = None,
    workers: int = 1,
) -> list[TargetProblem]:
    """Check the units holding ``indices``; problems in target order.

    A missing chunk reads as the fill value in Zarr, so presence is checked on disk; a corrupt one
    fails to decode or no longer matches its BLAKE2b record; a moved one matches the record of
    another target (``TargetProblem.holds``).

    Args:
        executor: worker processes to spread the units over (``HostPool.executor``), in about four
            tasks per worker; None: a thread pool. Decoding and hashing release the GIL only while
            they run, and a target's checks around them hold it, so threads scale poorly (16
            threads checked the default store about 1.8 times as fast as one); processes scale
            with the cores.
        workers: the executor's worker count (how many pieces the units are cut into).
    """
    root = Path(path)
    wanted = {int(n) for n in indices}
    units = layout.units(wanted, config.target_count)
    problems: list[TargetProblem] = []

    def done(unit_list: list[int], found: list[list[TargetProblem]]) -> None:
        for unit, unit_problems in zip(unit_list, found):
            problems.extend(p for p in unit_problems if p.index in wanted)
            if on_done:
                first, stop = layout.unit_range(unit, config.target_count)
                on_done(len(wanted.intersection(range(first, stop))))

    if executor is None:
        binding = StoreBinding.of(config)
        with ThreadPoolExecutor(max_workers=thread_count(), thread_name_prefix="dataset-check") as pool:
            for unit, found in zip(units, pool.map(lambda u: check_unit(root, layout, config, u, binding), units)):
                done([unit], [found])
        return sorted(problems, key=lambda p: p.index)
    size = max(1, -(-len(units) // (4 * max(1, workers))))
    pieces = [list(units[i:i + size]) for i in range(0, len(units), size)]
    for piece, found in zip(pieces, executor.map(_check_units, [root] * len(pieces), [layout] * len(pieces),
                                                 [config] * len(pieces), pieces)):
        done(piece, found)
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


def _unit_gaps(root: Path, layout: StoreLayout, name: str, ndim: int, unit: int, count: int) -> str | None:
    """Why a unit's file of ``name`` does not hold all its ``count`` chunks (None: it does).
    Reads only a shard's index (the file's tail), or checks a chunk file's presence."""
    key = layout.unit_key(name, ndim, unit)
    path = root / key
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if not layout.sharded:
                return None if size > 0 else f"{key} is empty"
            f.seek(max(0, size - index_size(layout)))
            slots = shard_slots(layout, f.read(), size, count)
    except FileNotFoundError:
        return f"{key} is missing"
    except OSError as exc:
        return f"{key} cannot be read ({exc.strerror})"
    except ValueError as exc:
        return f"{key} cannot be decoded ({exc})"
    absent = [i for i, slot in enumerate(slots) if slot is None]
    return f"{key} lacks {len(absent)} of its {count} chunks" if absent else None


def incomplete_targets(path: str | os.PathLike, layout: StoreLayout, target_count: int, arrays: dict[str, int],
                       *, records: bool) -> list[TargetProblem]:
    """Targets a reader cannot read whole: a unit file of one of ``arrays`` (name -> ndim) missing
    or unreadable, a shard index that fails its check or lacks a chunk, or (``records``) a
    completion record missing, undecodable or zero. Cheap: shards' indexes and the records only,
    no image is decoded (``check_targets`` is the full check)."""
    root = Path(path)
    units = list(range(layout.unit_of(target_count - 1) + 1))

    def unit_problems(unit: int) -> list[TargetProblem]:
        first, stop = layout.unit_range(unit, target_count)
        for name, ndim in arrays.items():
            why = _unit_gaps(root, layout, name, ndim, unit, stop - first)
            if why:
                return [TargetProblem(n, layout.unit_key(name, ndim, unit), why.split(" ", 1)[1]) for n in range(first, stop)]
        if not records:
            return []
        key = layout.unit_key("checksum", 2, unit)
        try:
            chunks = split_unit_file(layout, (root / key).read_bytes(), stop - first)
        except (OSError, ValueError) as exc:
            return [TargetProblem(n, key, f"cannot be read ({exc})") for n in range(first, stop)]
        out = []
        for n, chunk in zip(range(first, stop), chunks):
            try:
                ok = chunk is not None and bool(np.all(decode_chunk(chunk, np.dtype(np.uint64), (3,)) != 0))
            except Exception:  # an undecodable record
                ok = False
            if not ok:
                out.append(TargetProblem(n, key, "holds no completion record"))
        return out

    with ThreadPoolExecutor(max_workers=thread_count(), thread_name_prefix="dataset-complete") as pool:
        return [p for found in pool.map(unit_problems, units) for p in found]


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


__all__ = ["StoreBinding", "TargetProblem", "check_targets", "check_unit", "decode_chunk", "describe_indices", "describe_problems", "digest",
           "encode_chunk", "incomplete_targets", "index_size", "read_records", "read_target", "shard_bytes", "shard_slots", "split_unit_file",
           "store_key", "tag_owners", "target_record", "target_tag", "unit_file_bytes"]
