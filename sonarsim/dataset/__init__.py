"""Multi-view datasets: N targets x K views in a Zarr v3 store, reproducible, resumable, scalable.

``generate_dataset`` writes (or finishes) a store that a learning user opens with ``zarr`` alone.
Layout of the group at DIR (N targets, K views, H x W = 120 x 120 pixels):

- ``images``: float16 (or float32) [N, K, H, W], linear intensity; rows along-track, columns range.
- ``labels``: uint8 [N, K, H, W]: 0 seabed, 1 target highlight, 2 shadow, 3 no data.
  Both have one chunk per target, (1, K, H, W); a new store packs 32 targets' chunks into one
  shard file per array (``attrs["layout"]``; see ``layout``), a store without that attribute has
  one file per chunk.
- ``classes``: int64 [N], index into ``attrs["class_names"]``; ``split``: uint8 [N], 0 train,
  1 val, 2 test; ``thetas_deg``: float32 [N, K], view k at ``thetas_deg[n, 0] + 360 k / K`` (not
  reduced mod 360); ``volume_m3``: float32 [N].
- Per-target metadata: ``dims_m`` float32 [N, 3] (NaN-padded for 2-dimension classes),
  ``yaw_deg``, ``tilt_deg``, ``burial_m``, ``mu_target``, ``mu_seabed``, terrain parameters,
  ``terrain_seed``, ``texture_seed``, ``shape_seed`` [N] and ``speckle_seed`` int64 [N, K];
  with per-view noise levels (``config.scene.view_noise_level``), ``noise_level`` float32 [N, K].
- ``range_m`` [W] and ``along_m`` [H]: the image axes.
- ``checksum``: uint64 [N, 3], one chunk per target: the completion record, written after the
  target's images and labels: BLAKE2b-64 digests of its images and labels chunks and a tag, each
  keyed by the store's config and the target's index (``integrity``), so a chunk in another
  target's place, or from another store, fails its check.
- ``attrs``: ``format`` (``sonarsim-dataset/2``; older formats are refused: make them again),
  ``store_key`` (hex of ``integrity.store_key``), ``layout``, ``class_names``, ``label_names``,
  ``config`` (everything that defines the bytes), ``seed``, ``version``, ``commit``,
  ``complete``, and ``runs`` (how it was made: ``sonarsim.core.provenance.provenance_record``'s keys,
  batch, workers, wall time, views/s), kept apart from ``config``.

Randomness (``seeds``): every draw derives from (seed, target index, view index) only, and the
renderer's result for a view does not depend on the other scenes of its batch, so the store's
arrays are the same whichever batch size, worker count, layout or number of runs made it.

Resume (``generate``, ``writer``): all metadata is computed from the seed and written when the
store is created (made whole in a staging folder, then moved into place with its root
``zarr.json`` last, so a job killed while it creates the store leaves one that the next run makes
again); a target counts as done once its checksum record is present and readable; a
restarted job checks the targets of earlier runs, then renders every unit with a target not done
(or failing its check) again, to the same bytes. One job per store: a job locks the store's
directory and a second one is refused (``lock``).

Modules: ``config`` (the identity), ``seeds`` (per-target randomness and metadata), ``layout``
(arrays, files, creating and opening), ``identity`` (checks before a job writes), ``integrity``
(checksums, the shard format, target checks), ``writer`` (rendering and writing units),
``hostpool`` (draws and target meshes in worker processes), ``redraw`` (the same scenes with the
speckle and motion drawn again), ``lock``, ``zarr_v3`` (opening
untrusted stores), ``generate`` (the job). Submodules are imported on first
use, so ``sonarsim.dataset.zarr_v3`` loads no Warp.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "DEFAULT_CLASS_WEIGHTS": "config",
    "DEFAULT_BATCH_TARGETS": "config",
    "FORMAT": "config",
    "IMAGE_DTYPES": "config",
    "MAX_VIEW_COUNT": "config",
    "SPLIT_NAMES": "config",
    "SPLIT_PERCENT": "config",
    "TargetDraw": "seeds",
    "draw_target": "seeds",
    "metadata_arrays": "seeds",
    "speckle_seed": "seeds",
    "split_codes": "seeds",
    "split_counts": "seeds",
    "redraw_job": "redraw",
    "redraw_seed": "redraw",
    "redraw_target": "redraw",
    "render_redraws": "redraw",
    "ARRAY_DESCRIPTIONS": "layout",
    "DEFAULT_SHARD_TARGETS": "layout",
    "TARGET_ARRAYS": "layout",
    "StoreLayout": "layout",
    "open_store": "layout",
    "store_size": "layout",
    "check_arrays": "identity",
    "check_identity": "identity",
    "TargetProblem": "integrity",
    "check_targets": "integrity",
    "digest": "integrity",
    "incomplete_targets": "integrity",
    "store_key": "integrity",
    "target_record": "integrity",
    "read_records": "integrity",
    "StoreLock": "lock",
    "TargetRenderer": "writer",
    "render_draws": "writer",
    "render_shard": "writer",
    "DatasetSummary": "generate",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        value = getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
