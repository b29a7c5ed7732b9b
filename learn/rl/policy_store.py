"""The policy's store of its own, streamed: targets rendered, encoded and kept as feature tables.

V-QF learns per-target structure and needs many more targets than the classifiers' store holds.
:func:`policy_features` draws ``target_count`` new targets of the classifiers' store config (same
physics, pose model, sensor and seed) at target indices ``[first_target, first_target +
target_count)``, all at or after the classifiers' store's last index, so that no target, scene or
speckle seed of the classifiers' store is drawn again: target n's randomness is a function of
(store seed, n, view) alone (:mod:`sonarsim.dataset.seeds`), so target n of this range is what
target n of a larger store with the same config would be. Images are never written: each chunk of
targets is rendered in one launch on the device (:func:`sonarsim.dataset.redraw.render_redraws`,
draw 0: the store's own seeds), encoded by every frozen classifier given
(:func:`learn.classifiers.export_features.encode_views`), and only its features are kept.

Each chunk's features are written to ``WORK/chunk-*.npz`` (temporary file, then renamed) with an
identity (checkpoints, store config, target range); a run started again with the same arguments
renders only the chunks it had not finished. When every chunk is done, each classifier's table is
joined into the ``learn export-features`` layout (split ``policy-store``, no ``subset_probs``), so
``learn train-policy --features-train`` reads it unchanged. Every table records both seed ranges
(``seed_ranges_json``), and :func:`check_disjoint_seeds` checks them.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.atomic import atomic_write
from sonarsim.core.provenance import provenance_record

from sonarsim.core.errors import ConfigError
from sonarsim.dataset.hostpool import HostPool, default_processes
from learn.core.errors import DatasetError

__all__ = ["POLICY_STORE_SPLIT", "TARGETS_PER_CHUNK", "check_disjoint_seeds", "policy_features", "seed_ranges",
           "table_seed_ranges"]

POLICY_STORE_SPLIT = "policy-store"
"""The ``split`` entry of a policy store's feature table."""
TARGETS_PER_CHUNK = {"cuda": 256, "cpu": 16}
"""Targets per launch and resumable chunk, by device kind (the dataset job's launch size,
``sonarsim.dataset.config.DEFAULT_BATCH_TARGETS``)."""


def seed_ranges(store_config, first_target: int, target_count: int) -> dict[str, Any]:
    """The record of both target ranges (store seed, first index, count) of a policy store.

    Args:
        store_config: the classifiers' store's :class:`sonarsim.dataset.config.DatasetConfig`.
        first_target: first target index of the policy store.
        target_count: targets of the policy store.
    """
    return {"classifier_store": {"seed": int(store_config.seed), "first_target": 0,
                                 "target_count": int(store_config.target_count)},
            "policy_store": {"seed": int(store_config.seed), "first_target": int(first_target),
                             "target_count": int(target_count)},
            "what": "target n's scene and speckle derive from (seed, n, view) alone: ranges of one seed that do not "
                    "overlap draw no target twice"}


def check_disjoint_seeds(ranges: dict[str, Any]) -> None:
    """Refuse a policy store whose targets overlap the classifiers' store.

    Args:
        ranges: a :func:`seed_ranges` record (``seed_ranges_json`` of a table).

    Raises:
        ConfigError: the two ranges share a seed and a target index.
    """
    store, policy = ranges["classifier_store"], ranges["policy_store"]
    if store["seed"] != policy["seed"]:
        return
    low = max(store["first_target"], policy["first_target"])
    high = min(store["first_target"] + store["target_count"], policy["first_target"] + policy["target_count"])
    if low < high:
        raise ConfigError(f"policy store targets [{policy['first_target']}, {policy['first_target'] + policy['target_count']}) "
                          f"overlap the classifiers' store's [{store['first_target']}, "
                          f"{store['first_target'] + store['target_count']}) of seed {store['seed']}: set first_target "
                          f">= {store['first_target'] + store['target_count']}")


def _store_config(data: str | Path):
    from sonarsim.dataset.config import DatasetConfig

    from learn.dataset.store import open_store

    group = open_store(data)
    try:
        return DatasetConfig.from_dict(dict(group.attrs.get("config") or {}))
    except (ConfigError, TypeError) as exc:
        raise DatasetError(f"dataset store {data} has no sonarsim dataset config to draw its policy store from ({exc})") from None


def _identity(shas: Sequence[str], config, chunk: np.ndarray) -> str:
    text = json.dumps({"checkpoints": list(shas), "store": config.to_dict(), "targets": [int(chunk[0]), len(chunk)]},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _finished(path: Path, identity: str) -> bool:
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as part:
            return str(part["identity"]) == identity
    except (OSError, ValueError, KeyError):  # not ours, or unreadable: rendered again
        return False


def policy_features(checkpoints: Sequence[str | Path], data: str | Path, outs: Sequence[str | Path], *,
                    target_count: int, first_target: int | None = None, device: str | None = None,
                    work: str | Path, chunk_targets: int | None = None, progress: bool = False) -> list[Path]:
    """Render a policy store chunk by chunk and write one feature table per classifier.

    Args:
        checkpoints: frozen classifiers (weights or sidecars), all trained on the store ``data``.
        data: the classifiers' store (its config is drawn from; its images are not read).
        outs: one ``.npz`` per checkpoint.
        target_count: targets of the policy store.
        first_target: its first target index (None: the classifiers' store's target count, the
            first index that store does not hold).
        device: torch device; rendering runs on the same kind of device.
        work: folder of the per-chunk feature files (resume).
        chunk_targets: targets per chunk (None: ``TARGETS_PER_CHUNK`` of the device kind).
        progress: show a progress bar.

    Returns:
        The written tables, in the order of ``outs``.

    Raises:
        ConfigError: overlapping seed ranges, mismatched lists or sizes, a classifier trained on
            another store config.
    """
    from learn.core.limits import check_policy_store_job

    if len(checkpoints) != len(outs) or not checkpoints:
        raise ConfigError(f"give one output per checkpoint (got {len(checkpoints)} checkpoints, {len(outs)} outputs)")
    if not (isinstance(target_count, int) and target_count >= 2):
        raise ConfigError(f"target_count must be an integer >= 2 (got {target_count!r})")
    kind = "cuda" if str(device or "").startswith("cuda") else "cpu"
    # views >= targets (K >= 1): a policy store no machine renders or holds is refused before anything is read
    check_policy_store_job(target_count=target_count, view_count=1, tables=len(checkpoints), device_kind=kind)
    store = _store_config(data)
    first = store.target_count if first_target is None else int(first_target)
    if first < 0:
        raise ConfigError(f"first_target must be >= 0 (got {first})")
    ranges = seed_ranges(store, first, target_count)
    check_disjoint_seeds(ranges)  # before any rendering
    # The host's share (draws, meshes, pass geometry) on worker processes, forked before the
    # classifiers reach the device.
    with HostPool(default_processes(target_count)) as host:
        return _policy_features(checkpoints, data, outs, store, first, ranges, target_count, device, work,
                                chunk_targets, progress, host)


def _policy_features(checkpoints, data, outs, store, first, ranges, target_count, device, work, chunk_targets,
                     progress, host) -> list[Path]:
    from learn.dataset.store import view_angles_rad
    from learn.classifiers.export_features import FEATURES_FORMAT
    from learn.core.limits import check_policy_store_job
    from learn.core.runtime import resolve_device

    torch_device = resolve_device(device)
    kind = "cuda" if torch_device.type == "cuda" else "cpu"
    check_policy_store_job(target_count=target_count, view_count=store.view_count, tables=len(checkpoints),
                           device_kind=kind)
    loaded = _load_classifiers(checkpoints, store, data, torch_device)
    config = dataclasses.replace(store, target_count=first + target_count)
    per_chunk = chunk_targets or TARGETS_PER_CHUNK[kind]
    indices = np.arange(first, first + target_count)
    chunks = [indices[i:i + per_chunk] for i in range(0, len(indices), per_chunk)]
    shas = [str(item.sidecar.get("weights_sha256")) for item in loaded]
    work = Path(work)
    work.mkdir(parents=True, exist_ok=True)
    parts = [work / f"chunk-{int(c[0]):08d}-{len(c)}.npz" for c in chunks]
    ids = [_identity(shas, config, c) for c in chunks]
    todo = [(c, p, i) for c, p, i in zip(chunks, parts, ids) if not _finished(p, i)]
    if todo:
        _render_chunks(loaded, config, todo, torch_device, progress, host)
    features, meta = [], []
    for path in parts:
        with np.load(path, allow_pickle=False) as part:
            features.append(part["features"])
            meta.append({key: part[key] for key in _METADATA})
    joined = np.concatenate(features, axis=1)  # [M, N, K, F]
    metadata = {key: np.concatenate([m[key] for m in meta]) for key in _METADATA}
    return _write_tables(loaded, outs, indices, joined, metadata, ranges, str(torch_device), FEATURES_FORMAT,
                         view_angles_rad)


def _load_classifiers(checkpoints, store, data, torch_device) -> list:
    """The frozen classifiers (eval mode), each checked against the store's config and view count."""
    from sonarsim.dataset.config import DatasetConfig

    from learn.classifiers.checkpoint import load_checkpoint

    loaded = [load_checkpoint(c, device=torch_device) for c in checkpoints]
    for path, item in zip(checkpoints, loaded):
        trained_on = (item.sidecar.get("dataset") or {}).get("config")
        if trained_on is not None and DatasetConfig.from_dict(trained_on) != store:
            raise ConfigError(f"classifier {path} was trained on another store config than {data}'s")
        if item.model.config.view_count != store.view_count:
            raise ConfigError(f"classifier {path} expects {item.model.config.view_count} views, the store has {store.view_count}")
        item.model.eval()
    return loaded


def _render_chunks(loaded, config, todo, torch_device, progress: bool, host) -> None:
    """Render, encode and write each chunk of ``todo`` ((targets, path, identity) triples), one launch each."""
    from tqdm import tqdm

    from sonarsim.dataset.redraw import render_redraws
    from sonarsim.oid.render import SideScanRenderer

    from learn.classifiers.export_features import encode_views

    warp_device = f"cuda:{torch_device.index or 0}" if torch_device.type == "cuda" else "cpu"
    renderer = SideScanRenderer(config.sonar, device=warp_device)
    bar = tqdm(total=sum(len(c) for c, _, _ in todo) * config.view_count, desc="render+encode views", unit="view",
               disable=not progress)
    drawn: list[list] = []  # each chunk's targets, drawn once: rendered, and their metadata kept

    def stored():
        for chunk, _, _ in todo:
            drawn.append(host.draws(config, chunk))
            yield drawn[-1]

    rendered = render_redraws(renderer, config, [c for c, _, _ in todo], 1, stored=stored(), host=host)
    for number, ((chunk, path, identity), images) in enumerate(zip(todo, rendered)):
        draws = drawn[number]  # drawn when its job was built, before its images came back
        flat = images.reshape(-1, *images.shape[-2:])  # [B K, H, W]
        features = np.stack([encode_views(item.model, flat, torch_device).reshape(len(chunk), config.view_count, -1)
                             for item in loaded])  # [M, B, K, F]
        meta = _metadata(draws)
        atomic_write(path, lambda tmp, f=features, i=identity, m=meta: np.savez(
            tmp, features=f.astype(np.float16), identity=i, **m), suffix=".npz")
        bar.update(flat.shape[0])
    bar.close()


_METADATA = ("classes", "thetas_deg", "yaw_deg", "volume_m3")
"""Per-target arrays each chunk file keeps beside its features (as the store's metadata holds them)."""


def _metadata(draws) -> dict[str, np.ndarray]:
    """The ``_METADATA`` arrays of some targets' draws, in the store's dtypes (``sonarsim.dataset.seeds``)."""
    return {"classes": np.array([d.class_index for d in draws], dtype=np.int64),
            "thetas_deg": np.stack([d.thetas_deg for d in draws]).astype(np.float32),
            "yaw_deg": np.array([np.degrees(d.scene.target.yaw_rad) for d in draws], dtype=np.float32),
            "volume_m3": np.array([d.scene.target.volume_m3 for d in draws], dtype=np.float32)}


def _write_tables(loaded, outs, indices, features, metadata, ranges, device, features_format,
                  view_angles_rad) -> list[Path]:
    """Each classifier's table in the ``learn export-features`` layout (no ``subset_probs``)."""
    from sonarsim.world.targets import CLASS_NAMES

    thetas_deg, yaw_deg = metadata["thetas_deg"], metadata["yaw_deg"]
    common = {
        "format": np.array(features_format),
        "provenance_json": np.array(json.dumps(provenance_record(device=device, argv=sys.argv))),
        "split": np.array(POLICY_STORE_SPLIT),
        "seed_ranges_json": np.array(json.dumps(ranges)),
        "class_names": np.array(list(CLASS_NAMES)),
        "target_index": indices.astype(np.int64),
        "classes": metadata["classes"],
        "angles_rad": view_angles_rad(thetas_deg).astype(np.float32),
        "volume_m3": metadata["volume_m3"],
        # as ViewStackDataset computes it from the store's float32 yaw and thetas
        "aspect_deg": np.mod(yaw_deg.astype(np.float64)[:, None] - thetas_deg.astype(np.float64), 360.0).astype(np.float32),
    }
    written = []
    for m, (item, out) in enumerate(zip(loaded, outs)):
        table = {**common, "model_kind": np.array(item.model.config.kind.value),
                 "checkpoint_sha256": np.array(str(item.sidecar.get("weights_sha256"))),
                 "sidecar_json": np.array(json.dumps(item.sidecar)), "features": features[m]}
        written.append(atomic_write(out, lambda tmp, t=table: np.savez_compressed(tmp, **t), suffix=".npz"))
    return written


def table_seed_ranges(table: dict[str, Any]) -> dict[str, Any]:
    """The seed ranges a policy store's table records (raises DatasetError where it records none)."""
    text = table.get("seed_ranges_json")
    if text is None:
        raise DatasetError("this feature table records no seed ranges: not written by `python -m learn policy-features`")
    return json.loads(str(text))

