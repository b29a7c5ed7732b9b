"""``python -m learn diagnose``: the diagnostic before any policy (``results/diagnostic/diagnostic.json``).

Every target of a split is rendered again, each of its K headings with ``draws`` independent
speckle-and-motion draws, the scene (terrain, target, pose, materials) fixed
(:mod:`sonarsim.dataset.redraw`; draw 0 is the store's own view, and the file says how many
targets' draw 0 came out byte for byte equal to the store; where the store was made on this kind
of device, a difference is refused: the simulator changed since). The frozen classifier encodes every
view and classifies every single view and every ordered pair of each draw; :mod:`learn.analysis.diagnostic`
turns that into the keys (what each means: ``docs/diagnostic.md``).

Rendering runs in batches of targets (all their draws and headings in one launch) on the device of
``--device``; each batch's features are written to ``WORK/batch-*.npz`` (temporary file, then
renamed) as it finishes, so an interrupted run, started again with the same arguments, renders
only the batches it had not finished.
"""

from __future__ import annotations

import hashlib
import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from sonarsim.core.atomic import atomic_write

from sonarsim.core.errors import ConfigError
from sonarsim.dataset.hostpool import HostPool, default_processes
from learn.core.errors import DatasetError

__all__ = ["default_view_count", "diagnose", "format_diagnostic"]

VIEWS_PER_LAUNCH = {"cuda": 1536, "cpu": 96}
"""Views rendered per launch (targets per batch = this / (K x draws), at least 1)."""


def default_view_count(summary: str | Path) -> float:
    """The shipped policy's average views per episode (``vqf_average_views`` of a summary JSON)."""
    path = Path(summary)
    try:
        value = json.loads(path.read_text())["vqf_average_views"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise ConfigError(f"cannot read vqf_average_views from {path} ({type(exc).__name__})") from None
    return float(value["mean"] if isinstance(value, dict) else value)


def _store(data: str | Path, split: str, max_targets: int | None):
    """(DatasetConfig, group, indices) of a split of a store written by ``sonarsim dataset``."""
    from sonarsim.dataset.config import DatasetConfig
    from learn.dataset.store import open_store, split_indices

    group = open_store(data)
    try:
        config = DatasetConfig.from_dict(dict(group.attrs.get("config") or {}))
    except (ConfigError, TypeError) as exc:
        raise DatasetError(f"dataset store {data} has no sonarsim dataset config to render it again ({exc})") from None
    if not {"yaw_deg", "speckle_seed"} <= set(group.array_keys()):
        raise DatasetError(f"dataset store {data} lacks yaw_deg or speckle_seed: not a sonarsim dataset store")
    indices = split_indices(group, split)
    if max_targets is not None:
        indices = indices[:max_targets]
    if len(indices) < 2:
        raise DatasetError(f"dataset store {data}: split {split!r} has {len(indices)} target(s); the diagnostic needs >= 2")
    return config, group, indices


def _identity(sha256: str, config, draws: int, batch: np.ndarray) -> str:
    text = json.dumps({"checkpoint": sha256, "store": config.to_dict(), "draws": draws, "targets": batch.tolist()},
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


def _refuse_redraw(group, store_path, target: int | None, what: str) -> None:
    made = str(group.attrs.get("commit", "unknown"))[:12]
    where = f"target {target} of {store_path}" if target is not None else f"{store_path}"
    raise DatasetError(f"{where} renders differently now than when it was stored ({what}; the simulator changed "
                       f"since commit {made}): the classifier would be diagnosed on another world; run at the "
                       "store's commit")


def _comparable_run(group, config, device: torch.device) -> bool:
    """Whether this device renders with the arithmetic that made the store (its draw 0 must then
    reproduce the store but for BVH edge choices: ``DRAW0_PIXEL_SHARE``)."""
    from sonarsim.core.device import run_arithmetic, terrain_query_for

    kind = "cuda" if device.type == "cuda" else "cpu"
    query = terrain_query_for(config.sonar.physics_version)
    return _store_arithmetic(group) == {run_arithmetic({"device_kind": kind, "terrain_query": query})}


def _store_arithmetic(group) -> set[str]:
    """What made the store's bytes ('cpu', 'cuda heightfield', ...: ``sonarsim.core.device.run_arithmetic``)."""
    from sonarsim.core.device import run_arithmetic

    return {run_arithmetic(r) for r in group.attrs.get("runs", []) if r.get("rendered_targets", 1)}


DRAW0_PIXEL_SHARE = 0.01
"""Most a target's draw 0 may differ from its stored views, as a share of its pixels, on the kind of
device that made the store: on CUDA a launch's targets share one BVH build, so a ray that meets an
edge two triangles share can take either of them when the launch holds other targets, and a few
pixels of a few targets change (a changed simulator changes far more)."""
DRAW0_TARGET_SHARE = 0.05
"""Most targets whose draw 0 may differ at all, as a share of the targets checked (one always may)."""


def _finished(path: Path, identity: str) -> bool:
    """Whether a batch file exists and was made for this batch (checkpoint, store, draws, targets)."""
    if not path.exists():
        return False
    try:
        with np.load(path, allow_pickle=False) as part:
            return str(part["identity"]) == identity
    except (OSError, ValueError, KeyError):  # not ours, or unreadable: rendered again
        return False


def _render_and_encode(model, config, group, indices, *, draws: int, device: torch.device, work: Path,
                       sha256: str, batch_targets: int | None, progress: bool, store_path,
                       host=None) -> tuple[np.ndarray, dict]:
    """float32 [N, K, D, F] features of every draw of every view, and the draw-0 check (refused where
    the store was made on this kind of device and draw 0 does not reproduce it but for BVH edge
    choices: ``DRAW0_PIXEL_SHARE``, ``DRAW0_TARGET_SHARE``)."""
    from tqdm import tqdm

    from learn.dataset.store import read_rows

    from sonarsim.dataset.redraw import render_redraws
    from sonarsim.oid.render import SideScanRenderer

    from learn.classifiers.export_features import encode_views

    k = config.view_count
    kind = "cuda" if device.type == "cuda" else "cpu"
    per_batch = batch_targets or max(1, VIEWS_PER_LAUNCH[kind] // (k * draws))
    batches = [indices[i:i + per_batch] for i in range(0, len(indices), per_batch)]
    work.mkdir(parents=True, exist_ok=True)
    parts = [work / f"batch-{int(b[0]):06d}-{len(b)}.npz" for b in batches]
    ids = [_identity(sha256, config, draws, b) for b in batches]
    done = [_finished(p, i) for p, i in zip(parts, ids)]
    comparable = _comparable_run(group, config, device)
    todo = [b for b, ok in zip(batches, done) if not ok]
    if todo:
        warp_device = f"cuda:{device.index or 0}" if kind == "cuda" else "cpu"
        renderer = SideScanRenderer(config.sonar, device=warp_device)
        todo_parts = [(p, i) for p, i, ok in zip(parts, ids, done) if not ok]
        bar = tqdm(total=sum(len(b) for b in todo) * k * draws, desc="render+encode views", unit="view", disable=not progress)
        for batch, (path, identity), images in zip(todo, todo_parts, render_redraws(renderer, config, todo, draws, host=host)):
            stored = read_rows(group["images"], np.asarray(batch, dtype=np.int64), str(store_path)).astype(np.float32)
            pixel_share = [float(np.mean(images[t, 0] != stored[t])) for t in range(len(batch))]
            if comparable and max(pixel_share) > DRAW0_PIXEL_SHARE:
                _refuse_redraw(group, store_path, int(batch[int(np.argmax(pixel_share))]),
                               f"{max(pixel_share):.1%} of its pixels differ")
            same = sum(share == 0.0 for share in pixel_share)
            features = encode_views(model, images.reshape(-1, *images.shape[-2:]), device)
            features = features.reshape(len(batch), draws, k, -1).transpose(0, 2, 1, 3)  # [B, K, D, F]
            atomic_write(path, lambda tmp, f=features, s=same, m=max(pixel_share), i=identity: np.savez(
                tmp, features=f, draw0_identical=s, draw0_max_pixel_share=m, identity=i), suffix=".npz")
            bar.update(images.shape[0] * draws * k)
        bar.close()
    features, identical, max_share = [], 0, 0.0
    for path in parts:
        with np.load(path, allow_pickle=False) as part:
            features.append(part["features"])
            identical += int(part["draw0_identical"])
            max_share = max(max_share, float(part["draw0_max_pixel_share"]) if "draw0_max_pixel_share" in part else 0.0)
    differing = int(len(indices)) - identical
    if comparable and differing > max(1.0, DRAW0_TARGET_SHARE * len(indices)):
        _refuse_redraw(group, store_path, None, f"{differing} of {len(indices)} targets differ")
    check = {"targets_checked": int(len(indices)), "identical": identical, "differing": differing,
             "max_pixel_share": max_share,
             "what": "targets whose draw 0 reproduced the store's float images byte for byte, and the largest share "
                     "of one target's pixels that differed; on the kind of device that made the store, a target "
                     f"with more than {DRAW0_PIXEL_SHARE:.0%} of its pixels changed or more than "
                     f"{DRAW0_TARGET_SHARE:.0%} of the targets (and more than one) changed is refused (a changed simulator); fewer "
                     "changes are the CUDA BVH's choice between triangles that share an edge, which depends on "
                     "the other targets of a launch; on another kind of device the last bits may differ"}
    return np.concatenate(features), check


def _classify(model, features: np.ndarray, angles_rad: np.ndarray, labels: np.ndarray, device: torch.device):
    """(c [N, K, D], pair [N, K, K, D], posterior [N, K, D, C], all-view correct [N, D])."""
    from learn.classifiers.evaluate import classify_subsets

    n, k, d, _ = features.shape
    pairs = [(i, j) for i in range(k) for j in range(k) if i != j]
    subsets = [(i,) for i in range(k)] + pairs + [tuple(range(k))]
    c = np.zeros((n, k, d), dtype=bool)
    pair = np.zeros((n, k, k, d), dtype=bool)
    posterior = np.zeros((n, k, d, model.config.class_count), dtype=np.float32)
    all_views = np.zeros((n, d), dtype=bool)
    angles = torch.from_numpy(np.asarray(angles_rad, dtype=np.float32))
    for draw in range(d):
        probs = classify_subsets(model, torch.from_numpy(np.ascontiguousarray(features[:, :, draw])), angles, subsets,
                                 device=device)
        right = probs.argmax(-1) == labels[:, None]
        c[:, :, draw], posterior[:, :, draw] = right[:, :k], probs[:, :k]
        for column, (i, j) in enumerate(pairs):
            pair[:, i, j, draw] = right[:, k + column]
        all_views[:, draw] = right[:, -1]
    return c, pair, posterior, all_views


def diagnose(checkpoint: str | Path, data: str | Path, *, split: str = "val", draws: int = 4,
             view_count: float, device: str | None = None, seed: int = 0, work: str | Path,
             max_targets: int | None = None, batch_targets: int | None = None, resamples: int = 2000,
             progress: bool = False, arrays: str | Path | None = None) -> dict[str, Any]:
    """The diagnostic of a classifier on one split of a store (see the module docstring).

    Args:
        checkpoint: the frozen classifier (weights or sidecar).
        data: the store it was trained on (rendered again from its config).
        split: the split (model decisions: ``val``).
        draws: speckle-and-motion draws per heading (>= 2; the variance split and the heading
            oracle need held-out draws).
        view_count: the policy's average views per episode (the ceiling's v).
        device: torch device; rendering runs on the same kind of device.
        seed: seed of the cross-validation folds and the bootstrap (the renders are seeded by the store).
        work: folder of the per-batch feature files (resume).
        max_targets: only the first this many targets of the split.
        batch_targets: targets per launch (None: ``VIEWS_PER_LAUNCH`` views).
        resamples: bootstrap resamples over targets.
        progress: show a progress bar.
        arrays: an ``.npz`` to write the per-view tables to (``c`` bool [N, K, D], ``pair`` bool
            [N, K, K, D], ``posterior`` float32 [N, K, D, C], ``classes``, ``aspect_deg`` [N, K],
            ``target_index``), or None.

    Returns:
        The keys of ``results/diagnostic/diagnostic.json`` but the provenance record.
    """
    from learn.classifiers.checkpoint import load_checkpoint
    from learn.dataset.store import view_angles_rad
    from learn.analysis.diagnostic import diagnostic_statistics
    from learn.core.runtime import resolve_device

    if not (isinstance(draws, int) and draws >= 2):
        raise ConfigError(f"draws must be an integer >= 2 (got {draws!r}): the heading oracle needs held-out draws")
    torch_device = resolve_device(device)
    config, group, indices = _store(data, split, max_targets)  # the cheap refusals first
    # The redraws' host work on worker processes, forked before the classifier reaches the device.
    with HostPool(default_processes(len(indices))) as host:
        loaded = load_checkpoint(checkpoint, device=torch_device)
        model = loaded.model
        if config.view_count != model.config.view_count:
            raise ConfigError(f"the store has {config.view_count} views, the checkpoint expects {model.config.view_count}")
        if not 1.0 <= view_count <= config.view_count:  # before any rendering
            raise ConfigError(f"view_count must lie in [1, {config.view_count}] (got {view_count}): the policy's "
                              "average views per episode")
        sha256 = str(loaded.sidecar.get("weights_sha256"))
        started = time.perf_counter()
        features, check = _render_and_encode(model, config, group, indices, draws=draws, device=torch_device,
                                             work=Path(work), sha256=sha256, batch_targets=batch_targets,
                                             progress=progress, store_path=data, host=host)
    labels = np.asarray(group["classes"][:], dtype=np.int64)[indices]
    thetas = np.asarray(group["thetas_deg"][:], dtype=np.float64)[indices]
    aspect = np.mod(np.asarray(group["yaw_deg"][:], dtype=np.float64)[indices][:, None] - thetas, 360.0)
    rendered = time.perf_counter()
    c, pair, posterior, all_views = _classify(model, features, view_angles_rad(thetas), labels, torch_device)
    classified = time.perf_counter()
    if arrays is not None:
        atomic_write(arrays, lambda tmp: np.savez_compressed(tmp, c=c, pair=pair, posterior=posterior, classes=labels,
                                                            aspect_deg=aspect, target_index=indices), suffix=".npz")
    result = diagnostic_statistics(c, pair, features, posterior, labels, aspect_deg=aspect, view_count=view_count,
                                   resamples=resamples, seed=seed)
    trained_on = (loaded.sidecar.get("dataset") or {}).get("config")
    result.update({
        "all_view_accuracy": float(all_views.mean()),
        "pair_accuracy": float(pair[:, ~np.eye(config.view_count, dtype=bool)].mean()),
        "draw0_matches_store": check,
        "wall_s": {"render_and_encode": rendered - started, "classify": classified - rendered,
                   "statistics": time.perf_counter() - classified,
                   "what": "seconds of this run (render_and_encode: batches read back from the work folder cost none)"},
        "config": {"checkpoint": str(checkpoint), "checkpoint_sha256": sha256, "model_kind": model.config.kind.value,
                   "data": str(data), "split": split, "draws": draws, "max_targets": max_targets,
                   "view_count": view_count, "resamples": resamples, "store_config": config.to_dict(),
                   "checkpoint_trained_on_this_store_config": None if trained_on is None else trained_on == config.to_dict()},
        "seeds": {"store_seed": config.seed, "folds_and_bootstrap": seed,
                  "draws": "draw 0: the store's speckle seed SeedSequence([store_seed, 1, n, k]); draw d >= 1: "
                           "SeedSequence([store_seed, 4, n, k, d]) (sonarsim.dataset.redraw); the scene from "
                           "default_rng([store_seed, 0, n]) in every draw"},
        "target_index": indices.tolist(),
    })
    return result


def format_diagnostic(result: dict) -> str:
    """A few lines for the terminal."""
    def show(key, record=None):
        value = (record or result).get(key)
        if not isinstance(value, dict) or value.get("mean") is None:
            return "n/a"
        ci = value.get("ci95")
        return f"{value['mean']:+.3f}" + (f" [{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else "")

    shares = result["variance_shares"]
    lines = [f"{result['target_count']} targets x {result['heading_count']} headings x {result['draw_count']} draws: "
             f"single view {result['single_view_accuracy']:.3f}, first view wrong {result['first_wrong_share']['mean']:.3f}",
             "variance of single-view correctness: " + ", ".join(f"{name} {shares[name]['share']:.2f}"
                                                                 for name in ("draws", "headings", "targets")),
             f"gains over a random second view on first-wrong episodes: draw oracle {show('draw_oracle_gain')}, "
             f"heading oracle {show('heading_oracle_gain')}, class+pose {show('class_pose_gain')}",
             f"best label-free ({result.get('best_label_free_chooser')}, a lower bound): {show('best_label_free_gain')}",
             f"V-QF - RAND2 ceiling at {result['config']['view_count']:.3f} views: {show('vqf_minus_rand2_ceiling')}"]
    return "\n".join(lines)
