"""How much the choice of the second view can matter: the "which side" headroom of a classifier.

``python -m learn headroom --data DIR --checkpoint CK --split val --json PATH``, or
``python -m learn headroom --features CK.val-features.npz --checkpoint CK --json PATH`` from the
classifier's feature table of the split (no store needed)

For every target n of a split and every first view i (an episode), the classifier sees view i
alone; where it is wrong, one more view j != i is added and the pair (i, j), in that capture
order, is classified again. Over the episodes whose first view is wrong the report gives the
accuracy after the second view chosen by

- ``random``: a uniformly random other view (the exact expectation over the K - 1 choices);
- ``best_fixed_offset``: the one offset (j - i) mod K that is best on this split (an in-sample
  upper bound of any fixed rule);
- ``probe``: a chooser trained on the first view's encoder features (their 32 leading principal
  components), one logistic regression per offset predicting whether that offset makes the pair right; it takes the offset of highest
  predicted probability. Cross-validated: folds by target, each fold scored by a probe fitted on
  the others;
- ``oracle``: any offset that makes the pair right (knows the label);
- ``best_fixed_offset_cv``: the best fixed offset cross-validated like the probe (each fold scored
  by the offset best on the other folds), the fair fixed habit to compare the probe with;
- ``knn``: the offsets' success rate among the 25 nearest training-fold episodes in the first
  view's features and posterior (standardised, 32 leading principal components), cross-validated
  like the probe;
- ``best_label_free`` (``best_label_free_chooser``): the best of the label-free choosers listed
  (``probe``, ``knn``, ``best_fixed_offset_cv``), each cross-validated. It is a lower bound on what
  a chooser that sees only the first view can reach: a better chooser may exist, and none of these
  is tuned to this split (picking the best of three on the same episodes is a mild optimism,
  within their intervals);
- ``pose_aware`` (where the store records the targets' yaw): knows the first view's true aspect bin,
  not the class, and takes the offset best for that bin on the other folds, the bin's success rate
  shrunk towards the other folds' overall rate with ``POSE_PRIOR_EPISODES`` pseudo-episodes: a
  realistic ceiling for a chooser that reads the pose from the first view;
- ``class_pose_aware``: the same with the class as well (key: class and aspect bin), each key's
  rate shrunk towards its class's (:func:`learn.analysis.choosers.class_pose_choices`); ``class_pose``
  reports the training episodes per key and says when too few to read it. It knows the label,
  so it is a bound, not a policy: it says how much of the oracle's gain is structure (this class
  at this aspect is best seen from there) rather than the luck of one view's noise and clutter;

plus single-view and all-view accuracy, single-view accuracy per class and aspect bin (the
target's yaw relative to the pass heading, 12 bins of 30 deg), and from that table how much the
accuracy turns with the aspect and what that alone would be worth to a chooser
(``aspect_modulation``). A large ``probe - random`` means the
first view tells where to look next; ``probe - best_fixed_offset`` means it beats a fixed habit.
``paired`` gives those differences (and ``oracle - random``) on the same episodes, each with a
percentile bootstrap 95% interval over targets (``learn.analysis.paired``; a target's episodes are
resampled together, and the statistic is the episode mean, like the headline numbers). The best
fixed offset is picked on the same split, so its interval is conditional on that pick.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from learn.analysis.choosers import LabelFreeInputs, class_pose_choices, cross_validate, lookup_choices, make_scorer
from sonarsim.core.errors import ConfigError
from learn.analysis.paired import paired_difference

__all__ = ["ASPECT_BINS", "aspect_modulation", "headroom_from_predictions", "headroom_report", "lookup_choices",
           "probe_choices"]

ASPECT_BINS = 12
"""Aspect bins over 360 deg of the per-class single-view accuracy."""
PROBE_FOLDS = 5
"""Cross-validation folds of the probe (by target)."""
PROBE_COMPONENTS = 32
"""Principal components of the first view's features the probe reads."""
KNN_NEIGHBOURS = 25
"""Neighbours of the kNN chooser."""
POSE_PRIOR_EPISODES = 10.0
"""Pseudo-episodes of the overall rate that each aspect bin's rate is shrunk towards (pose-aware)."""
LABEL_FREE_CHOOSERS = ("probe", "knn", "best_fixed_offset_cv")
"""The label-free choosers the report lists; ``best_label_free`` is the best of them."""
PAIRED_CONTRASTS = (("probe", "random"), ("probe", "best_fixed_offset"), ("oracle", "random"),
                    ("probe", "best_fixed_offset_cv"), ("knn", "random"), ("knn", "best_fixed_offset_cv"),
                    ("best_label_free", "random"), ("best_label_free", "best_fixed_offset_cv"),
                    ("pose_aware", "best_fixed_offset_cv"), ("class_pose_aware", "best_fixed_offset_cv"))
"""Choosers compared on the same episodes, with a bootstrap 95% interval over targets (those with
the aware choosers only where the aspects are known)."""


def probe_choices(features: np.ndarray, correct: np.ndarray, groups: np.ndarray, *, folds: int = PROBE_FOLDS,
                  l2: float = 1e-2, seed: int = 0) -> np.ndarray:
    """Cross-validated choice of an offset per episode from its first view's features: one
    logistic regression per offset on the training folds' 32 leading principal components
    (:func:`learn.analysis.choosers.logistic_scores`).

    Args:
        features: float [E, F] first-view features of each episode.
        correct: bool [E, O] whether each offset makes the pair right.
        groups: int [E] target of each episode (a target's episodes share a fold).
        folds: cross-validation folds.
        l2: L2 penalty on the standardised features.
        seed: seed of the fold assignment.

    Returns:
        int [E]: the chosen offset's column in ``correct``.
    """
    return cross_validate(make_scorer("logistic", ("features",), l2=l2, components=PROBE_COMPONENTS),
                          LabelFreeInputs.from_arrays(features=features), correct, groups, folds=folds, seed=seed)


def _aspect_table(correct1: np.ndarray, classes: np.ndarray, bins: np.ndarray, class_names) -> dict:
    """Single-view accuracy and count per class and aspect bin (``bins``: of each view, like ``correct1``)."""
    table = {}
    for c, name in enumerate(class_names):
        rows = classes == c
        accuracy, count = [], []
        for b in range(ASPECT_BINS):
            cell = correct1[rows][bins[rows] == b]
            count.append(int(cell.size))
            accuracy.append(float(cell.mean()) if cell.size else None)
        table[name] = {"accuracy": accuracy, "count": count}
    return {"bin_width_deg": 360.0 / ASPECT_BINS, "by_class": table}


def _choice_gain(accuracy: np.ndarray, count: np.ndarray, view_count: int, span_bins: int) -> np.ndarray:
    """Best minus mean of the other views' bin accuracies, averaged over first-view bins by count.

    The K headings are ``span_bins / K`` bins apart (``span_bins`` = all bins: 360/K deg; half of
    them: 180/K deg). The first contact is any of the K views alike, and view j lies j - i steps
    from first view i, so the gain is averaged over i too (over a whole turn every i sees the
    same others). ``accuracy``: [..., bins]; returns [...]."""
    step = span_bins // view_count
    gains = []
    for first in range(view_count):
        others = np.stack([np.roll(accuracy, -(j - first) * step, axis=-1) for j in range(view_count) if j != first])
        gains.append(((others.max(axis=0) - others.mean(axis=0)) * count).sum(axis=-1) / count.sum())
    return np.mean(gains, axis=0)


def aspect_modulation(by_aspect: dict, view_count: int, *, null_draws: int = 200, seed: int = 0) -> dict[str, Any]:
    """How much single-view accuracy turns with the aspect, per class, and what that is worth.

    From the per-class aspect table (``single_view_by_aspect``) of a store whose K views are
    360/K deg apart: per class, the accuracy's range over the bins (max - min), the amplitudes of
    its first and second harmonics (periods 360 and 180 deg; for accuracy m + A cos(2 aspect) the
    second is A), and the aspect-table gain: over first views in each bin (weighted by count), the
    best of the other K - 1 views' bin accuracies minus their mean. That gain is what choosing the
    second view's side would be worth if a view's correctness depended on class and aspect alone
    (not on the first view's being wrong), so it measures how far the physics' aspect dependence,
    as this classifier sees it, can carry any chooser. A best-of-five over noisy bins is biased
    upwards, so ``null_gain`` gives the same gain for a class whose accuracy does not depend on the
    aspect at all (each bin binomial with the class's pooled accuracy and the bin's count; the mean
    over ``null_draws`` seeded draws). ``all``: both averaged over the classes by their counts. A
    class with an empty bin, or bins that are not a multiple of K, gets None.

    ``half_turn_gain`` and ``half_turn_null_gain`` (where the bins are a multiple of 2K) are the
    same two numbers for K headings spread over half a turn, 180/K deg apart, read off the same
    table: a what-if for the survey's reacquisition plan. A shape that looks the same after a half
    turn shows only K/2 distinct aspects to headings 360/K apart (the view 180 deg round repeats the
    first), and K distinct aspects to headings 180/K apart.
    """
    rng = np.random.default_rng(seed)
    out: dict[str, Any] = {}
    keys = ("choice_gain", "null_gain", "half_turn_gain", "half_turn_null_gain")
    weighted: dict[str, list[tuple[float, float]]] = {key: [] for key in keys}  # (value, views) per class
    for name, cell in by_aspect["by_class"].items():
        count = np.asarray(cell["count"], dtype=np.float64)
        bins = len(count)
        if any(a is None for a in cell["accuracy"]) or bins % view_count or count.min() == 0:
            out[name] = None
            continue
        accuracy = np.asarray(cell["accuracy"], dtype=np.float64)
        spectrum = np.abs(np.fft.rfft(accuracy)) * 2.0 / bins
        pooled = float((accuracy * count).sum() / count.sum())
        null = rng.binomial(count.astype(np.int64), pooled, size=(null_draws, bins)) / count
        values = {"choice_gain": float(_choice_gain(accuracy, count, view_count, bins)),
                  "null_gain": float(_choice_gain(null, count, view_count, bins).mean()),
                  "half_turn_gain": None, "half_turn_null_gain": None}
        if bins % (2 * view_count) == 0:
            values["half_turn_gain"] = float(_choice_gain(accuracy, count, view_count, bins // 2))
            values["half_turn_null_gain"] = float(_choice_gain(null, count, view_count, bins // 2).mean())
        out[name] = {"range": float(accuracy.max() - accuracy.min()), "first_harmonic": float(spectrum[1]),
                     "second_harmonic": float(spectrum[2]) if bins > 4 else None, **values}
        for key in keys:
            if values[key] is not None:
                weighted[key].append((values[key], float(count.sum())))
    out["all"] = {key: float(np.average([v for v, _ in pairs], weights=[w for _, w in pairs])) if pairs else None
                  for key, pairs in weighted.items()}
    return out


def _label_free_outcomes(features: np.ndarray, posterior: np.ndarray | None, episodes: np.ndarray,
                         groups: np.ndarray, seed: int) -> dict[str, np.ndarray]:
    """Per-episode outcome of every label-free chooser (cross-validated; they see the first view only)."""
    rows = np.arange(len(episodes))
    knn_inputs = ("features",) if posterior is None else ("features", "posterior")
    inputs = LabelFreeInputs.from_arrays(features=features, **({} if posterior is None else {"posterior": posterior}))
    chosen = {"probe": probe_choices(features, episodes, groups, seed=seed),
              "knn": cross_validate(make_scorer("knn", knn_inputs, neighbours=KNN_NEIGHBOURS), inputs, episodes, groups,
                                    seed=seed),
              "best_fixed_offset_cv": lookup_choices(np.zeros(len(episodes)), episodes, groups, seed=seed)}
    return {name: episodes[rows, c] for name, c in chosen.items()}


def _aware_outcomes(aspect_bin: np.ndarray, class_of_episode: np.ndarray, episodes: np.ndarray, groups: np.ndarray,
                    seed: int) -> tuple[dict[str, np.ndarray], dict]:
    """Outcomes of the pose-aware and class-and-pose-aware choosers (``aspect_bin``: of each
    episode's first view), and the class-and-pose record."""
    rows = np.arange(len(episodes))
    pose = lookup_choices(aspect_bin, episodes, groups, seed=seed, prior_keys=np.zeros_like(aspect_bin),
                          prior_weight=POSE_PRIOR_EPISODES)
    class_pose, record = class_pose_choices(class_of_episode, aspect_bin, episodes, groups, bins=ASPECT_BINS, seed=seed)
    return {"pose_aware": episodes[rows, pose], "class_pose_aware": episodes[rows, class_pose]}, record


def headroom_from_predictions(correct1: np.ndarray, correct2: np.ndarray, correct_all: np.ndarray,
                              features: np.ndarray, classes: np.ndarray, *, aspect_deg: np.ndarray | None = None,
                              posterior: np.ndarray | None = None, class_names=None, seed: int = 0) -> dict[str, Any]:
    """The headroom numbers from per-episode correctness (the report's arithmetic).

    Args:
        correct1: bool [N, K]: view i alone is classified right.
        correct2: bool [N, K, K]: the ordered pair (i, j) is classified right (diagonal unused).
        correct_all: bool [N]: all K views together are classified right.
        features: float [N, K, F]: encoder features of each view (the probe's input).
        classes: int [N]: true class.
        aspect_deg: float [N, K]: target yaw relative to each view's heading [deg], or None.
        posterior: float [N, K, C]: each view's class probabilities alone (the kNN's input with the
            features), or None.
        class_names: names of the classes (for the aspect table).
        seed: seed of the probe's folds.
    """
    n, k = correct1.shape
    if correct2.shape != (n, k, k) or correct_all.shape != (n,) or features.shape[:2] != (n, k) or k < 2:
        raise ConfigError("headroom needs correct1 [N, K], correct2 [N, K, K], correct_all [N], features [N, K, F], K >= 2")
    offsets = np.arange(1, k)
    # after[n, i, o-1]: the pair (i, i + o) is right
    after = np.stack([correct2[np.arange(n)[:, None], np.arange(k)[None, :], (np.arange(k)[None, :] + o) % k] for o in offsets],
                     axis=-1)
    wrong = ~correct1
    episodes = after[wrong].astype(bool)  # [E, K - 1]
    target_of_episode = np.nonzero(wrong)[0]
    result: dict[str, Any] = {
        "single_view_accuracy": float(correct1.mean()),
        "six_view_accuracy": float(correct_all.mean()) if k == 6 else None,
        "all_view_accuracy": float(correct_all.mean()),
        "view_count": int(k),
        "target_count": int(n),
        "first_view_wrong_episodes": int(len(episodes)),
    }
    if len(episodes) == 0:
        result.update(random=None, best_fixed_offset=None, probe=None, knn=None, oracle=None, best_fixed_offset_cv=None,
                      pose_aware=None, class_pose_aware=None, best_label_free=None, best_label_free_chooser=None,
                      per_offset={})
        return result
    per_offset = episodes.mean(axis=0)
    best = int(np.argmax(per_offset))
    label_free = _label_free_outcomes(features[wrong], None if posterior is None else posterior[wrong], episodes,
                                      target_of_episode, seed)
    best_label_free = max(LABEL_FREE_CHOOSERS, key=lambda name: label_free[name].mean())
    # per episode: the random choice's expected outcome, and each chooser's outcome
    outcome = {"random": episodes.mean(axis=1), "best_fixed_offset": episodes[:, best], "oracle": episodes.any(axis=1),
               **label_free, "best_label_free": label_free[best_label_free]}
    bins = None
    if aspect_deg is not None:
        from learn.rl.reference_policies import aspect_bins  # the compare's pose-aware chooser bins the same way

        bins = aspect_bins(aspect_deg, ASPECT_BINS)  # [N, K]
        aware, result["class_pose"] = _aware_outcomes(bins[wrong], classes[target_of_episode], episodes,
                                                      target_of_episode, seed)
        outcome.update(aware)
    means = {name: float(value.mean()) for name, value in outcome.items()}
    result.update(
        {name: means[name] for name in ("random", "probe", "knn", "oracle", "best_fixed_offset_cv", "best_label_free")},
        best_fixed_offset=float(per_offset[best]),
        best_fixed_offset_deg=float(360.0 * offsets[best] / k),
        best_label_free_chooser=best_label_free,
        best_label_free_is="a lower bound on what a chooser that sees only the first view can reach: the best of the "
                           "label-free choosers listed (" + ", ".join(LABEL_FREE_CHOOSERS) + "), cross-validated",
        pose_aware=means.get("pose_aware"),
        class_pose_aware=means.get("class_pose_aware"),
        per_offset={f"{360.0 * o / k:g}": float(a) for o, a in zip(offsets, per_offset)},
    )
    if len(np.unique(target_of_episode)) >= 2:
        result["paired"] = {f"{a}_minus_{b}": paired_difference(outcome[a], outcome[b], target_of_episode,
                                                                per_episode=True, seed=seed)
                            for a, b in PAIRED_CONTRASTS if a in outcome and b in outcome}
    if bins is not None:
        names = class_names or [str(c) for c in range(int(classes.max()) + 1)]
        result["single_view_by_aspect"] = _aspect_table(correct1, classes[:, None].repeat(k, 1), bins, names)
        result["aspect_modulation"] = aspect_modulation(result["single_view_by_aspect"], k)
    return result


def headroom_report(checkpoint: str | Path, data: str | Path | None = None, *, features: str | Path | None = None,
                    split: str = "val", device: str | None = None, batch_size: int = 64, seed: int = 0,
                    progress: bool = False) -> dict[str, Any]:
    """``headroom_from_predictions`` of a classifier on one split, encoded from a dataset store
    (``data`` and ``split``) or read from that classifier's feature table of the split (``features``,
    ``python -m learn export-features``: its float16 encoder features, labels and aspects, so no store
    is needed). Either way the head classifies every single view, every ordered pair in its capture
    order and all K views."""
    from learn.classifiers.checkpoint import load_checkpoint
    from learn.classifiers.evaluate import classify_subsets
    from learn.core.runtime import resolve_device

    if (data is None) == (features is None):
        raise ConfigError("headroom needs a dataset store (data_path) or a feature table (features_path), not both", fields=('data_path', 'features_path'))
    torch_device = resolve_device(device)
    loaded = load_checkpoint(checkpoint, device=torch_device)
    model, config = loaded.model, loaded.model.config
    if features is not None:
        encoded, source = _table_inputs(features, loaded.sidecar.get("weights_sha256")), {"features": str(features)}
    else:
        encoded, source = _store_inputs(model, data, split, torch_device, batch_size, progress), {"data": str(data)}
    features_nkf, angles, labels, aspect, class_names, split = encoded
    k = features_nkf.shape[1]
    if k != config.view_count:
        raise ConfigError(f"the split has {k} views, checkpoint expects {config.view_count}")
    singles = [(i,) for i in range(k)]
    pairs = [(i, j) for i in range(k) for j in range(k) if i != j]
    probs = classify_subsets(model, features_nkf, angles, singles + pairs + [tuple(range(k))], device=torch_device)
    predicted = probs.argmax(-1) == labels[:, None]
    correct1 = predicted[:, :k]
    correct2 = np.zeros((len(labels), k, k), dtype=bool)
    for column, (i, j) in enumerate(pairs):
        correct2[:, i, j] = predicted[:, k + column]
    result = headroom_from_predictions(correct1, correct2, predicted[:, -1], features_nkf.numpy(), labels,
                                       aspect_deg=aspect, posterior=probs[:, :k], class_names=class_names, seed=seed)
    result.update(split=split, checkpoint=str(checkpoint), checkpoint_sha256=str(loaded.sidecar.get("weights_sha256")),
                  model_kind=config.kind.value, **source)
    return result


def _store_inputs(model: Any, data: str | Path, split: str, device: Any, batch_size: int, progress: bool):
    """(features [N, K, F], angles [N, K], labels [N], aspect [N, K] or None, class names, split) of a
    split encoded from a store."""
    from learn.dataset.store import ViewStackDataset, open_store
    from learn.classifiers.evaluate import encode_dataset

    config = model.config
    dataset = ViewStackDataset(data, split, volume_bin_edges_m3=config.volume_bin_edges_m3, aspect_bin_count=config.aspect_bins)
    encoded = encode_dataset(model, dataset, device=device, batch_size=batch_size, progress=progress)
    group = open_store(data)
    indices = encoded.indices.numpy()
    aspect = None
    if "yaw_deg" in group and "thetas_deg" in group:
        yaw = np.asarray(group["yaw_deg"][:], dtype=np.float64)[indices]
        thetas = np.asarray(group["thetas_deg"][:], dtype=np.float64)[indices]
        aspect = yaw[:, None] - thetas
    return (encoded.features, encoded.angles_rad, encoded.labels.numpy(), aspect, list(dataset.info.class_names), split)


def _table_inputs(path: str | Path, weights_sha256: str | None):
    """The same from a feature table exported with this checkpoint (refused otherwise)."""
    import torch

    from learn.classifiers.export_features import load_feature_table

    table = load_feature_table(path)
    if "features" not in table:
        raise ConfigError(f"feature table {path} has no encoder features; export it with `python -m learn export-features` without --no-features")
    if weights_sha256 is not None and table.get("checkpoint_sha256") != weights_sha256:
        raise ConfigError(f"feature table {path} was exported with another checkpoint "
                          f"({str(table.get('checkpoint_sha256'))[:12]}..., not {weights_sha256[:12]}...)")
    features = torch.from_numpy(np.asarray(table["features"], dtype=np.float32))
    angles = torch.from_numpy(np.asarray(table["angles_rad"], dtype=np.float32))
    aspect = np.asarray(table["aspect_deg"], dtype=np.float64) if "aspect_deg" in table else None
    return (features, angles, np.asarray(table["classes"]), aspect, list(table["class_names"]), str(table["split"]))


def format_headroom(result: dict[str, Any]) -> str:
    """A few lines for the terminal."""
    def show(key):
        value = result.get(key)
        return "n/a" if value is None else f"{value:.3f}"

    lines = [f"split {result.get('split')}: single view {show('single_view_accuracy')}, all views {show('all_view_accuracy')}",
             f"first view wrong: {result['first_view_wrong_episodes']} episodes; second view chosen by "
             f"random {show('random')}, best fixed offset {show('best_fixed_offset')}"
             + (f" ({result['best_fixed_offset_deg']:g} deg)" if result.get("best_fixed_offset_deg") is not None else "")
             + f", probe {show('probe')}, oracle {show('oracle')}",
             f"cross-validated: best fixed offset {show('best_fixed_offset_cv')}, kNN {show('knn')}, pose-aware "
             f"{show('pose_aware')}, class-and-pose-aware {show('class_pose_aware')} (knows the label)",
             f"best label-free chooser: {result.get('best_label_free_chooser')} {show('best_label_free')} "
             "(a lower bound on what a chooser that sees only the first view can reach)"]
    starved = (result.get("class_pose") or {}).get("note")
    if starved:
        lines.append(f"class-and-pose-aware: {starved}")
    if result.get("probe") is not None:
        paired = result.get("paired", {})

        def contrast(name, a, b):
            ci = paired.get(f"{a}_minus_{b}", {}).get("ci95")
            return f"{name} {result[a] - result[b]:+.3f}" + (f" [{ci[0]:+.3f}, {ci[1]:+.3f}]" if ci else "")

        lines.append(", ".join([contrast("probe - random", "probe", "random"),
                                contrast("probe - best fixed", "probe", "best_fixed_offset"),
                                contrast("oracle - random", "oracle", "random")]) + (" (95% CI over targets)" if paired else ""))
        cv = [contrast("probe - fixed (cv)", "probe", "best_fixed_offset_cv"),
              contrast("kNN - fixed (cv)", "knn", "best_fixed_offset_cv"),
              contrast("best label-free - random", "best_label_free", "random")]
        if result.get("pose_aware") is not None:
            cv.append(contrast("pose-aware - fixed (cv)", "pose_aware", "best_fixed_offset_cv"))
            cv.append(contrast("class-and-pose-aware - fixed (cv)", "class_pose_aware", "best_fixed_offset_cv"))
        lines.append(", ".join(cv))
    modulation = (result.get("aspect_modulation") or {}).get("all", {})
    if modulation.get("choice_gain") is not None:
        lines.append(f"aspect-table gain of the best other view {modulation['choice_gain']:.3f} "
                     f"(accuracies that ignore the aspect: {modulation['null_gain']:.3f})")
        if modulation.get("half_turn_gain") is not None:
            lines.append(f"  the same for headings spread over half a turn: {modulation['half_turn_gain']:.3f} "
                         f"(ignoring the aspect: {modulation['half_turn_null_gain']:.3f})")
    return "\n".join(lines)

