"""Opening a dataset store that may come from anyone: Zarr v3 only, and only codecs that run no code.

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

from ..errors import DatasetError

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


def open_v3_group(path: str | os.PathLike, *, mode: str = "r"):
    """``check_v3_tree``, then ``zarr.open_group(..., zarr_format=3)``. Raises DatasetError."""
    import zarr

    check_v3_tree(path)
    try:
        return zarr.open_group(str(path), mode=mode, zarr_format=3)
    except Exception as exc:  # zarr raises several types for an unreadable group
        detail = " ".join(str(exc).split())
        raise DatasetError(f"{path} is not a readable Zarr v3 group ({type(exc).__name__}: {detail})") from None


__all__ = ["SAFE_CODECS", "check_v3_tree", "open_v3_group", "read_json"]
