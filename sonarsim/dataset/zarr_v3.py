"""Opening a store that may come from anyone: Zarr v3 only, only codecs that run no code, no links.

Every Zarr store of the project (dataset stores, survey stores) is opened, read or created through
this module and nothing else (``tests/test_structure.py`` scans the source for it).

A store holds folders and regular files only. A symbolic link inside it (a symlinked ``images/``,
an extra symlinked folder, a chunk file that points out of the store) would let zarr read what
the checks below never saw, so any link, FIFO or device file below the root is refused before
anything is parsed (:func:`check_store_files`). The root itself may be a link: where the user
keeps a store is the user's choice.

A Zarr v2 store (``.zgroup``, ``.zarray``) can name any numcodecs codec, the pickle codec among
them, and zarr would decode it; a v3 store names its codecs in each array's ``zarr.json``. So a
store is read only if its root and every array under it are v3 metadata whose codecs (those nested
in a shard included) are in ``SAFE_CODECS``; this is checked on the JSON before zarr parses
anything. Imports neither Warp nor torch (``learn`` opens stores through it too).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

from sonarsim.core.errors import DatasetError

SAFE_CODECS = frozenset({"bytes", "zstd", "crc32c", "sharding_indexed", "transpose", "gzip", "blosc"})
"""Codecs a store may name: byte order, compression, checksums and sharding, none of which
deserialises objects."""
V2_FILES = (".zgroup", ".zarray", ".zattrs", ".zmetadata")


def read_json(path: Path, what: str) -> dict:
    """A metadata file as a dict; DatasetError (one line) when it is missing, empty or not JSON."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise DatasetError(f"{what}: {path} is missing") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise DatasetError(f"{what}: {path} cannot be read ({type(exc).__name__})") from None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DatasetError(f"{what}: {path} is not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(value, dict):
        raise DatasetError(f"{what}: {path} does not hold a JSON object")
    return value


def _codec_names(codecs) -> list[str]:
    """Names of a codec list and of the codecs nested in sharding codecs."""
    names = []
    for codec in codecs if isinstance(codecs, list) else [codecs]:
        name = codec.get("name") if isinstance(codec, dict) else codec
        names.append(str(name))
        config = codec.get("configuration", {}) if isinstance(codec, dict) else {}
        if isinstance(config, dict):
            for key in ("codecs", "index_codecs"):
                if key in config:
                    names.extend(_codec_names(config[key]))
    return names


def check_v3_tree(path: str | os.PathLike) -> None:
    """Refuse a store that is not Zarr v3 throughout or names a codec outside ``SAFE_CODECS``.

    Reads only JSON: the root ``zarr.json`` and that of each array or group below it (chunk
    folders are not walked).

    Raises:
        DatasetError: one line naming the path and what is wrong.
    """
    root = Path(path)
    found = [name for name in V2_FILES if (root / name).exists()]
    if found and not (root / "zarr.json").exists():
        raise DatasetError(f"{root} is a Zarr v2 store ({found[0]}); only Zarr v3 stores are read")
    if found:
        raise DatasetError(f"{root} holds Zarr v2 metadata ({found[0]}) beside zarr.json; only Zarr v3 stores are read")
    meta = read_json(root / "zarr.json", f"{root} is not a readable Zarr v3 store")
    if meta.get("zarr_format") != 3:
        raise DatasetError(f"{root}/zarr.json is Zarr format {meta.get('zarr_format')!r}; only Zarr v3 stores are read")
    if meta.get("node_type") == "array":
        unsafe = [n for n in _codec_names(meta.get("codecs", [])) if n not in SAFE_CODECS]
        if unsafe:
            raise DatasetError(f"{root}/zarr.json names the codec {unsafe[0]!r}, which this project does not decode")
        return
    for entry in sorted(os.scandir(root), key=lambda e: e.name):
        if entry.is_dir(follow_symlinks=False):
            child = Path(entry.path)
            if (child / "zarr.json").exists() or any((child / name).exists() for name in V2_FILES):
                check_v3_tree(child)


def check_store_files(path: str | os.PathLike) -> None:
    """Refuse a store that holds anything but folders and regular files below its root.

    Walks the whole tree without following links (``lstat`` only, nothing opened).

    Raises:
        DatasetError: one line naming the first link (and where it points) or special file.
    """
    root = Path(path)
    pending = [root]
    while pending:
        folder = pending.pop()
        try:
            entries = sorted(os.scandir(folder), key=lambda e: e.name)
        except OSError as exc:
            raise DatasetError(f"{root}: {folder} cannot be listed ({exc.strerror or exc})") from None
        for entry in entries:
            inside = root / Path(entry.path).relative_to(root)
            if entry.is_symlink():
                raise DatasetError(f"{inside} is a symbolic link (to {os.readlink(entry.path)}); a store holds no "
                                   "links: replace it with a copy of what it points to, or delete it")
            if entry.is_dir(follow_symlinks=False):
                pending.append(Path(entry.path))
            elif not entry.is_file(follow_symlinks=False):
                raise DatasetError(f"{inside} is not a regular file or folder; a store holds only those: delete it")


def open_v3_group(path: str | os.PathLike, *, mode: str = "r"):
    """Open a store's root group: for reading or updating (``mode`` "r" or "r+") after
    :func:`check_store_files` and :func:`check_v3_tree`; for creating ("w-": ``path`` empty or
    missing; "w": a fresh folder of the caller's) a Zarr v3 group.

    Raises:
        DatasetError: one line, for a store refused by the checks or that zarr cannot read.
    """
    import zarr

    if mode in ("r", "r+"):
        check_store_files(path)
        check_v3_tree(path)
    elif mode not in ("w", "w-"):
        raise ValueError(f"open_v3_group: mode must be 'r', 'r+', 'w' or 'w-' (got {mode!r})")
    try:
        return zarr.open_group(str(path), mode=mode, zarr_format=3)
    except Exception as exc:  # zarr raises several types for an unreadable group
        detail = " ".join(str(exc).split())
        raise DatasetError(f"{path} is not a readable Zarr v3 group ({type(exc).__name__}: {detail})") from None


def memory_group():
    """A new Zarr v3 group in memory and its store (for metadata as zarr would write it)."""
    import zarr
    from zarr.storage import MemoryStore

    store = MemoryStore()
    return zarr.open_group(store, mode="w", zarr_format=3), store


__all__ = ["SAFE_CODECS", "check_store_files", "check_v3_tree", "memory_group", "open_v3_group", "read_json"]
