"""A store's identity and shape, checked before a job writes anything into it.

``check_identity`` compares the config a store records with the one asked for (naming the flag
that differs); ``check_arrays`` compares every array's ``zarr.json`` with the one this config and
layout give, and refuses missing or extra arrays and groups, so that a store whose metadata
disagrees is refused in one line before a single chunk is written.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core.errors import ConfigError, DatasetError
from sonarsim.dataset.config import DatasetConfig
from sonarsim.dataset.layout import StoreLayout, array_specs, expected_array_metadata
from sonarsim.dataset.zarr_v3 import read_json
from sonarsim.world.scene import DIFFICULTIES


def _json(value):
    """JSON round trip (tuples become lists), as attributes read back."""
    return json.loads(json.dumps(value))


def _preset_name(scene) -> str | None:
    """The difficulty preset whose ranges are exactly ``scene`` (a JSON dict), or None."""
    for name, preset in DIFFICULTIES.items():
        if _json(preset.scene.to_dict()) == scene:
            return name
    return None


def _first_difference(old, new, prefix: str = ""):
    """(dotted key, old value, new value) of the first difference between two JSON trees."""
    if isinstance(old, dict) and isinstance(new, dict):
        for key in list(new) + [k for k in old if k not in new]:
            found = _first_difference(old.get(key), new.get(key), f"{prefix}{key}.")
            if found:
                return found
        return None
    return None if old == new else (prefix.rstrip("."), old, new)


def _describe(value) -> str:
    if value is None:
        return "(not given)"
    if isinstance(value, list):
        return " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in value)
    return f"{value:g}" if isinstance(value, float) else str(value)


def check_identity(path: Path, attrs: dict, config: DatasetConfig) -> None:
    """Raise DatasetError naming the first setting in which the store differs from ``config``: its
    dotted config key (``sonar.rays_per_bin``), or the difficulty preset when both are whole
    presets; the error's ``fields`` list them, for a CLI to write as its flags."""
    fix = f"use another out_path or delete {path}"
    if attrs.get("version") != __version__:
        raise DatasetError(f"{path} was made by sonarsim {attrs.get('version')}, not {__version__}; {fix}",
                           fields=("out_path",))
    stored = attrs.get("config")
    try:  # a store from before a setting existed compares as if it had the setting's default
        stored = _json(DatasetConfig.from_dict(stored).to_dict())
    except (ConfigError, TypeError, ValueError, AttributeError):
        pass
    wanted = _json(config.to_dict())
    found = _first_difference(stored, wanted)
    if found:
        key, old, new = found
        made_with = _preset_name(stored.get("scene")) if isinstance(stored, dict) else None
        asked_for = _preset_name(wanted.get("scene"))
        if made_with and asked_for and made_with != asked_for:
            # both sides are whole presets: name the preset, not the first knob in which they differ
            raise DatasetError(f"{path} was made with difficulty {made_with}, not difficulty {asked_for}; "
                               f"add difficulty {made_with} to finish it, or use another out_path or delete {path}",
                               fields=("difficulty", "out_path"))
        fields = (key, "out_path")
        if key.startswith("scene.") and made_with:
            fix = f"add difficulty {made_with} to finish it (it has those ranges), or use another out_path or delete {path}"
            fields = (key, "difficulty", "out_path")
        raise DatasetError(f"{path} was made with {key} {_describe(old)}, not {_describe(new)}; {fix}", fields=fields)


_COMPARED_KEYS = ("zarr_format", "node_type", "shape", "data_type", "chunk_grid", "chunk_key_encoding", "fill_value",
                  "codecs", "dimension_names", "storage_transformers")


def _brief(value) -> str:
    text = json.dumps(value, separators=(",", ":"))
    return text if len(text) <= 120 else text[:117] + "..."


def array_differences(path: Path, expected: dict[str, dict]) -> list[str]:
    """One line per array whose ``zarr.json`` is missing, unreadable or differs from ``expected``,
    and per member of the group that the store should not have."""
    problems = []
    for name, want in expected.items():
        try:
            found = read_json(path / name / "zarr.json", f"array {name}")
        except DatasetError as exc:
            problems.append(f"array {name} has no usable metadata ({str(exc).split(': ', 1)[-1]})")
            continue
        for key in _COMPARED_KEYS:
            if found.get(key) != want.get(key):
                problems.append(f"array {name}: {key} is {_brief(found.get(key))}, expected {_brief(want.get(key))}")
                break
    for entry in sorted(os.scandir(path), key=lambda e: e.name):
        if entry.is_dir(follow_symlinks=False) and entry.name not in expected:
            kind = "array or group" if (Path(entry.path) / "zarr.json").exists() else "folder"
            problems.append(f"{entry.name} is an extra {kind} that a dataset store does not have")
    return problems


def check_arrays(path: Path, config: DatasetConfig, metadata: dict[str, np.ndarray], layout: StoreLayout) -> None:
    """Raise DatasetError (one line) naming the first array whose metadata differs from what
    ``config`` and ``layout`` give, or an extra member; reads JSON only."""
    problems = array_differences(path, expected_array_metadata(array_specs(config, metadata, layout)))
    if problems:
        more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
        raise DatasetError(f"{path}: {problems[0]}{more}; the store does not match its config: use another out_path or delete {path}", fields=('out_path',))


__all__ = ["array_differences", "check_arrays", "check_identity"]
