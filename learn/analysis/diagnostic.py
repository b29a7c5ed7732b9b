"""The diagnostic's arithmetic: what choosing the second view can be worth, from the correctness of
every view of every target under independent speckle-and-motion draws (``learn diagnose``).

Inputs (N targets, K headings, D draws; draw d of heading k is one rendering of the same scene
with its own speckle, noise and pass motion, :mod:`sonarsim.dataset.redraw`):
``c`` bool [N, K, D] (view k of draw d alone is classified right) and ``pair`` bool [N, K, K, D]
(the ordered pair (i, j) of draw d, in that capture order, is classified right).

An episode is (target n, first heading i, draw d) with c[n, i, d] false. Its second view is
heading j != i of the same draw and its outcome is ``pair[n, i, j, d]``: the accuracy after two
views, the quantity a policy's V-QF - RAND2 is made of. Over first-wrong episodes each chooser's
gain is its mean outcome minus that of a uniformly random other heading (the exact expectation
over the K - 1 choices), with a percentile bootstrap 95% interval over targets
(:func:`learn.analysis.paired.paired_difference`). The choosers:

- ``draw_oracle``: the best second view of this draw (knows this draw's labels); no chooser of
  the second heading can do better on these episodes.
- ``heading_oracle``: the heading j whose single-view accuracy over the target's other draws
  (d' != d) is highest, ties shared equally; it knows the target's per-heading accuracy and is
  scored on a draw it did not use. An upper reference for what the side structure tied to the
  target is worth, not a bound on every policy: the pair's outcome depends on what the first view
  says (a confident wrong posterior needs a second view that outvotes it), which a chooser reading
  the first view sees and the heading oracle (single-view accuracies, averaged over the other
  draws) does not; and its per-heading accuracies are estimates from D - 1 draws.
- ``class_pose``: the offset best for the target's class and its first view's aspect bin (12 bins
  of 30 deg over 360), from the other folds' targets (5 folds by target), each key's success
  rate shrunk towards its class's rate with ``learn.analysis.choosers.CLASS_POSE_PRIOR_EPISODES``
  pseudo-episodes; it knows the label. The training episodes per key are reported, and the record
  says the figure cannot be read where their median is below ``learn.analysis.choosers.MIN_EPISODES_PER_KEY``.
- label-free choosers (:mod:`learn.analysis.choosers`): they see the first view's features, posterior and
  an aspect estimate only, cross-validated over targets; the best of them is
  ``best_label_free_chooser``. Its gain is a lower bound on what a label-free chooser can reach:
  it is what these particular choosers reach, and a better one may exist. (Picking the best of
  several on the same episodes is optimistic by the spread of their estimates; every chooser's
  gain is listed with its interval.)

``variance_shares`` splits the variance of c by a balanced nested random-effects ANOVA
(method of moments, negative components set to 0): between draws of one heading, between
headings of one target, between targets. ``vqf_minus_rand2_ceiling`` = f x s x g with f the share
of (target, first heading, draw) episodes whose first view is wrong, g the heading oracle's gain
and s = min(1, (v - 1) / f) the largest share of first-wrong episodes that can take a second view
at an average of v views per episode (every second view spent on a first-wrong episode, none on
third views): the V-QF - RAND2 at v views of a policy that spends its second views as well as
possible and chooses them like the heading oracle, and gains nothing on first-right episodes.
Its ``untargeted`` field puts the second views on a share v - 1 of all episodes instead.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from learn.analysis.choosers import (
    FOLDS,
    LabelFreeInputs,
    aspect_error_deg,
    class_pose_choices,
    cross_validate,
    make_scorer,
    out_of_fold_aspect,
)
from sonarsim.core.errors import ConfigError
from learn.analysis.paired import bootstrap_mean_ci, paired_difference

__all__ = ["ASPECT_BINS", "diagnostic_statistics", "episodes_of", "heading_oracle_outcome", "variance_shares",
           "vqf_ceiling"]

ASPECT_BINS = 12
"""Aspect bins of the class-and-pose chooser (over 360 deg)."""
LABEL_FREE_CHOOSERS = {
    "fixed_offset": ("fixed", ()),
    "logistic_features": ("logistic", ("features",)),
    "logistic_posterior_aspect": ("logistic", ("posterior", "aspect_estimate")),
    "logistic_all": ("logistic", ("features", "posterior", "aspect_estimate")),
    "knn_features": ("knn", ("features",)),
    "knn_features_posterior": ("knn", ("features", "posterior")),
    "knn_posterior_aspect": ("knn", ("posterior", "aspect_estimate")),
    "knn_all": ("knn", ("features", "posterior", "aspect_estimate")),
    "lookup_predicted_class_aspect": ("lookup", ("posterior", "aspect_estimate")),
}
"""Every label-free chooser tried: (method, inputs); all cross-validated over targets."""
READING = ("best_label_free_gain is a lower bound on what a label-free chooser can reach: it is what the best of the "
           "choosers tried here reaches (cross-validated over targets), and a better one may exist. heading_oracle_gain "
           "is an upper reference, not a bound on every policy: it knows each target's per-heading single-view accuracy "
           "(from the other draws) but not what this draw's first view says, which decides which second view can "
           "outvote it and which a chooser reading the first view sees. draw_oracle_gain bounds every "
           "chooser of the second heading on these episodes. vqf_minus_rand2_ceiling is what the heading oracle implies "
           "at the policy's view count, under the idealisations of its definition, not a bound.")
METHOD = ("balanced nested random-effects ANOVA of c[target, heading, draw] (method of moments): "
          "draws = MS_within; headings = (MS_heading - MS_within) / D; targets = (MS_target - MS_heading) / (K D); "
          "negative components set to 0; shares of their sum")


def variance_shares(c: np.ndarray) -> dict[str, float]:
    """Shares of the variance of c [N, K, D] between draws, headings and targets (see the module)."""
    c = np.asarray(c, dtype=np.float64)
    n, k, d = c.shape
    if n < 2 or k < 2 or d < 2:
        raise ConfigError(f"the variance split needs at least 2 targets, headings and draws (got {c.shape})")
    cell = c.mean(axis=2)
    target = cell.mean(axis=1)
    ms_within = ((c - cell[..., None]) ** 2).sum() / (n * k * (d - 1))
    ms_heading = d * ((cell - target[:, None]) ** 2).sum() / (n * (k - 1))
    ms_target = k * d * ((target - c.mean()) ** 2).sum() / (n - 1)
    parts = {"draws": ms_within, "headings": max(0.0, (ms_heading - ms_within) / d),
             "targets": max(0.0, (ms_target - ms_heading) / (k * d))}
    total = sum(parts.values())
    return {name: float(value / total) if total > 0 else 0.0 for name, value in parts.items()}


def _variance_record(c: np.ndarray, *, resamples: int, seed: int) -> dict[str, Any]:
    shares = variance_shares(c)
    rng = np.random.default_rng(seed)
    draws = np.array([list(variance_shares(c[rng.integers(0, len(c), len(c))]).values()) for _ in range(resamples)])
    record: dict[str, Any] = {name: {"share": shares[name], "ci95": [float(np.percentile(draws[:, i], 2.5)),
                                                                     float(np.percentile(draws[:, i], 97.5))]}
                              for i, name in enumerate(shares)}
    return {**record, "method": METHOD, "resamples": resamples, "seed": seed}


def episodes_of(c: np.ndarray, pair: np.ndarray):
    """(target, first heading, draw) int [E] each of the first-wrong episodes, and ``after`` bool
    [E, K - 1]: whether the pair with the heading ``o`` steps on (column o - 1) is right."""
    n, k, d = c.shape
    if pair.shape != (n, k, k, d):
        raise ConfigError(f"pair must be [N, K, K, D] = {(n, k, k, d)} (got {pair.shape})")
    target, first, draw = np.nonzero(~np.asarray(c, dtype=bool))
    second = (first[:, None] + np.arange(1, k)[None, :]) % k
    after = np.asarray(pair, dtype=bool)[target[:, None], first[:, None], second, draw[:, None]]
    return target, first, draw, after


def heading_oracle_outcome(score: np.ndarray, after: np.ndarray) -> np.ndarray:
    """float [E]: the outcome of the offsets of highest score, ties shared equally."""
    best = score >= score.max(axis=1, keepdims=True) - 1e-12
    return (after * best).sum(axis=1) / best.sum(axis=1)


def _held_out_accuracy(values: np.ndarray) -> np.ndarray:
    """[..., D]: each draw's value replaced by the mean over the other draws."""
    d = values.shape[-1]
    return (values.sum(axis=-1, keepdims=True) - values) / (d - 1)


def _gain(outcome: np.ndarray, random: np.ndarray, groups: np.ndarray, *, resamples: int, seed: int) -> dict:
    if len(np.unique(groups)) < 2:
        return {"mean": float(np.mean(outcome - random)) if len(outcome) else None, "ci95": None,
                "note": "fewer than 2 targets with a first-wrong episode: no interval"}
    return paired_difference(outcome, random, groups, per_episode=True, resamples=resamples, seed=seed)


def _class_pose(classes, aspect_deg, target, first, after, *, seed: int) -> tuple[np.ndarray, dict]:
    from learn.rl.reference_policies import aspect_bins  # the headroom's and the compare's binning

    bins = aspect_bins(aspect_deg, ASPECT_BINS)[target, first]
    return class_pose_choices(classes[target], bins, after, target, bins=ASPECT_BINS, seed=seed)


def _label_free(features, posterior, aspect_deg, target, first, draw, after, *, seed: int):
    """({name: int [E] choices}, aspect estimate quality) of every label-free chooser."""
    n, k, d, f = features.shape
    arrays = {"features": features[target, first, draw], "posterior": posterior[target, first, draw]}
    quality = None
    if aspect_deg is not None:
        views = features.reshape(-1, f)
        view_aspect = np.broadcast_to(aspect_deg[:, :, None], (n, k, d)).reshape(-1)
        view_target = np.broadcast_to(np.arange(n)[:, None, None], (n, k, d)).reshape(-1)
        estimate = out_of_fold_aspect(views, view_aspect, view_target, seed=seed).reshape(n, k, d, 2)
        arrays["aspect_estimate"] = estimate[target, first, draw]
        error = aspect_error_deg(estimate.reshape(-1, 2), view_aspect)
        quality = {"median_error_deg": float(np.median(error)), "chance_median_error_deg": 45.0,
                   "what": "aspect mod 180 deg from the view's features, ridge regression fitted on other folds' targets"}
    inputs = LabelFreeInputs.from_arrays(**arrays)
    choices = {}
    for name, (method, parts) in LABEL_FREE_CHOOSERS.items():
        if "aspect_estimate" in parts and inputs.aspect_estimate is None:
            continue
        choices[name] = cross_validate(make_scorer(method, parts), inputs, after, target, seed=seed)
    return choices, quality


def vqf_ceiling(first_wrong: np.ndarray, gain_sum: np.ndarray, episodes_per_target: int, view_count: float, *,
                targeted: bool = True) -> float:
    """f x min(1, (v - 1) / f) x g from per-target first-wrong counts [N] and summed gains [N]
    (``targeted``: every second view on a first-wrong episode); else f x min(1, v - 1) x g (second
    views on a share v - 1 of all episodes, whatever the first view, and nothing gained on first-right ones)."""
    f = first_wrong.sum() / (len(first_wrong) * episodes_per_target)
    if f <= 0:
        return 0.0
    g = gain_sum.sum() / first_wrong.sum()
    share = min(1.0, (view_count - 1.0) / f) if targeted else min(1.0, view_count - 1.0)
    return float(f * share * g)


def _ceiling_record(target, gain, n, episodes_per_target, view_count, *, resamples: int, seed: int) -> dict:
    wrong = np.bincount(target, minlength=n).astype(np.float64)
    gain_sum = np.bincount(target, weights=gain, minlength=n)
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(resamples):
        pick = rng.integers(0, n, n)
        draws.append([vqf_ceiling(wrong[pick], gain_sum[pick], episodes_per_target, view_count, targeted=t)
                      for t in (True, False)])
    draws = np.asarray(draws)
    untargeted = vqf_ceiling(wrong, gain_sum, episodes_per_target, view_count, targeted=False)
    return {"mean": vqf_ceiling(wrong, gain_sum, episodes_per_target, view_count),
            "ci95": [float(np.percentile(draws[:, 0], 2.5)), float(np.percentile(draws[:, 0], 97.5))],
            "view_count": float(view_count), "resamples": resamples, "seed": seed,
            "definition": "first_wrong_share x min(1, (view_count - 1) / first_wrong_share) x heading_oracle_gain: "
                          "every second view spent on a first-wrong episode, chosen like the heading oracle",
            "untargeted": {"mean": untargeted, "ci95": [float(np.percentile(draws[:, 1], 2.5)),
                                                        float(np.percentile(draws[:, 1], 97.5))],
                           "definition": "first_wrong_share x min(1, view_count - 1) x heading_oracle_gain: second "
                                         "views on a share view_count - 1 of the episodes whatever the first view "
                                         "says, nothing gained on first-right ones"}}


def diagnostic_statistics(c: np.ndarray, pair: np.ndarray, features: np.ndarray, posterior: np.ndarray,
                          classes: np.ndarray, *, aspect_deg: np.ndarray | None, view_count: float,
                          resamples: int = 2000, seed: int = 0) -> dict[str, Any]:
    """Every key of the diagnostic but the provenance (see the module docstring).

    Args:
        c: bool [N, K, D]; pair: bool [N, K, K, D] (diagonal unused).
        features: float [N, K, D, F] encoder features; posterior: float [N, K, D, C] single-view
            class probabilities.
        classes: int [N] true class; aspect_deg: float [N, K] target yaw relative to each heading
            [deg], or None (no class+pose chooser, no aspect estimate).
        view_count: the policy's average views per episode (the ceiling's v).
        resamples: bootstrap resamples over targets; seed: of the folds and the bootstrap.
    """
    n, k, d = c.shape
    if not 1.0 <= view_count <= k:
        raise ConfigError(f"view_count must lie in [1, {k}] (got {view_count})")
    target, first, draw, after = episodes_of(c, pair)
    per_target = np.bincount(target, minlength=n) / (k * d)
    result: dict[str, Any] = {
        "reading": READING,
        "target_count": int(n), "heading_count": int(k), "draw_count": int(d),
        "single_view_accuracy": float(np.mean(c)), "first_wrong_episodes": int(len(target)),
        "first_wrong_share": {**bootstrap_mean_ci(per_target, resamples=max(resamples, 100), seed=seed),
                              "what": "share of (target, first heading, draw) episodes whose first view is wrong"},
        "variance_shares": _variance_record(c, resamples=resamples, seed=seed),
    }
    if len(target) == 0:
        result["note"] = "no first view is wrong: no gains to measure"
        return result
    random = after.mean(axis=1)
    rows = np.arange(len(target))
    outcomes = {"draw_oracle": after.any(axis=1).astype(np.float64),
                "heading_oracle": heading_oracle_outcome(
                    _held_out_accuracy(c.astype(np.float64))[target[:, None], (first[:, None] + np.arange(1, k)) % k,
                                                             draw[:, None]], after),
                "heading_pair_oracle": heading_oracle_outcome(
                    _held_out_accuracy(pair.astype(np.float64))[target[:, None], first[:, None],
                                                                (first[:, None] + np.arange(1, k)) % k, draw[:, None]],
                    after)}
    if aspect_deg is not None:
        chosen, result["class_pose"] = _class_pose(classes, aspect_deg, target, first, after, seed=seed)
        outcomes["class_pose"] = after[rows, chosen].astype(np.float64)
    label_free, result["aspect_estimate"] = _label_free(features, posterior, aspect_deg, target, first, draw, after,
                                                        seed=seed)
    gains = {name: _gain(outcome, random, target, resamples=resamples, seed=seed) for name, outcome in outcomes.items()}
    tried = {name: _gain(after[rows, chosen].astype(np.float64), random, target, resamples=resamples, seed=seed)
             for name, chosen in label_free.items()}
    best = max(tried, key=lambda name: tried[name]["mean"])
    result.update({
        "random_second_view_accuracy": float(random.mean()),
        "draw_oracle_gain": gains["draw_oracle"], "heading_oracle_gain": gains["heading_oracle"],
        "class_pose_gain": gains.get("class_pose"),
        "heading_pair_oracle_gain": {**gains["heading_pair_oracle"], "what": (
            "knows each target's accuracy of the pair (first heading, second heading) from its other draws; a "
            "reference beside heading_oracle_gain, not used in the ceiling")},
        "best_label_free_gain": {**tried[best], "bound": "lower bound on what a label-free chooser can reach"},
        "best_label_free_chooser": best,
        "label_free_choosers": {name: {"inputs": list(LABEL_FREE_CHOOSERS[name][1]) or ["none (a fixed offset)"],
                                       "method": LABEL_FREE_CHOOSERS[name][0], "gain": gain}
                                for name, gain in tried.items()},
        "vqf_minus_rand2_ceiling": _ceiling_record(target, outcomes["heading_oracle"] - random, n, k * d, view_count,
                                                   resamples=resamples, seed=seed),
        "second_view_alone": _second_view_alone(c, target, first, draw, resamples=resamples, seed=seed),
        "folds": {"count": FOLDS, "by": "target", "seed": seed},
    })
    return result


def _second_view_alone(c, target, first, draw, *, resamples: int, seed: int) -> dict:
    """The two oracles' gains when the outcome is the second view alone (not the pair)."""
    k = c.shape[1]
    second = (first[:, None] + np.arange(1, k)) % k
    alone = c[target[:, None], second, draw[:, None]].astype(np.float64)
    heading = heading_oracle_outcome(_held_out_accuracy(c.astype(np.float64))[target[:, None], second, draw[:, None]],
                                     alone)
    random = alone.mean(axis=1)
    return {"what": "outcome: the second view alone classified right",
            "draw_oracle_gain": _gain(alone.max(axis=1), random, target, resamples=resamples, seed=seed),
            "heading_oracle_gain": _gain(heading, random, target, resamples=resamples, seed=seed)}
