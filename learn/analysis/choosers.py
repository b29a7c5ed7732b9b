"""Second-view choosers fitted on some targets and scored on others: the cross-validated arithmetic
of ``learn headroom`` and ``learn diagnose``.

An episode is a target's first view that the classifier got wrong; ``after`` [E, O] says, for each
of the O = K - 1 offsets of the second view, whether the pair (first view, second view) is then
classified right. A chooser turns what it may see of an episode into a score per offset and takes
the best. Cross-validation is by target (:func:`target_folds`): every fold is scored by a chooser
fitted on the other folds' episodes, so no episode is scored by a chooser that saw its outcome.

Label-free choosers see a :class:`LabelFreeInputs` of the episode alone (the first view's encoder
features, the classifier's posterior, an aspect estimate made from the features by a regression
fitted on other targets): the type holds no other field and refuses any other name, and
:func:`cross_validate` hands a chooser the test fold's inputs without their outcomes, so a chooser
that reads the label cannot be built from these parts.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from learn.classifiers.aspect_readout import apply_aspect_readout, fit_aspect_readout, standard_basis
from sonarsim.core.errors import ConfigError

__all__ = [
    "LABEL_FREE_FIELDS",
    "LabelFreeInputs",
    "aspect_error_deg",
    "class_pose_choices",
    "cross_validate",
    "fit_logistic",
    "knn_scores",
    "logistic_scores",
    "lookup_choices",
    "make_scorer",
    "predicted_class_aspect_scores",
    "out_of_fold_aspect",
    "target_folds",
]

FOLDS = 5
"""Cross-validation folds (by target)."""
COMPONENTS = 32
"""Principal components of the standardised inputs a logistic or kNN chooser reads."""
LABEL_FREE_FIELDS = ("features", "posterior", "aspect_estimate")
"""What a label-free chooser may see of an episode's first view."""
CLASS_POSE_PRIOR_EPISODES = 10.0
"""Pseudo-episodes of the class's rate that each class-and-aspect key's rate is shrunk towards."""
MIN_EPISODES_PER_KEY = 30
"""Median training episodes per class-and-aspect key below which the class+pose figure is starved."""


def target_folds(groups: np.ndarray, folds: int, seed: int) -> np.ndarray:
    """Fold of each episode [E]; a target's episodes share a fold (seeded permutation of targets)."""
    unique = np.unique(groups)
    fold_of_group = np.random.default_rng(seed).permutation(len(unique)) % max(2, min(folds, len(unique)))
    return fold_of_group[np.searchsorted(unique, groups)]


def fit_logistic(x: np.ndarray, y: np.ndarray, *, l2: float, steps: int = 300, lr: float = 0.5) -> np.ndarray:
    """Weights [F + 1, O] of O independent L2-regularised logistic regressions (full-batch gradient
    descent with a fixed step on standardised inputs; convex, so the result is deterministic)."""
    xb = np.concatenate([x, np.ones((len(x), 1))], axis=1)
    w = np.zeros((xb.shape[1], y.shape[1]))
    for _ in range(steps):
        p = 1.0 / (1.0 + np.exp(-np.clip(xb @ w, -30, 30)))
        grad = xb.T @ (p - y) / len(x)
        grad[:-1] += l2 * w[:-1]
        w -= lr * grad
    return w


def logistic_scores(x_train: np.ndarray, after_train: np.ndarray, x_test: np.ndarray, *, l2: float = 1e-2,
                    components: int = COMPONENTS) -> np.ndarray:
    """Per-offset success probability [E_test, O]: one logistic regression per offset on the
    training rows' leading principal components."""
    mean, std, basis = standard_basis(x_train, components)
    w = fit_logistic(((x_train - mean) / std) @ basis, after_train.astype(np.float64), l2=l2)
    zt = ((x_test - mean) / std) @ basis
    return np.concatenate([zt, np.ones((len(zt), 1))], axis=1) @ w


def knn_scores(x_train: np.ndarray, after_train: np.ndarray, x_test: np.ndarray, *, neighbours: int = 25,
               components: int = COMPONENTS) -> np.ndarray:
    """Per-offset success rate [E_test, O] among the ``neighbours`` nearest training episodes
    (Euclidean, in the training rows' standardised leading principal components)."""
    mean, std, basis = standard_basis(x_train, components)
    z, zt = ((x_train - mean) / std) @ basis, ((x_test - mean) / std) @ basis
    k = min(neighbours, len(z))
    scores = np.empty((len(zt), after_train.shape[1]))
    y = after_train.astype(np.float64)
    for start in range(0, len(zt), 1024):  # blocks keep the distance matrix small
        block = zt[start:start + 1024]
        d2 = (block**2).sum(1)[:, None] - 2.0 * block @ z.T + (z**2).sum(1)[None, :]
        nearest = np.argpartition(d2, k - 1, axis=1)[:, :k]
        scores[start:start + 1024] = y[nearest].mean(axis=1)
    return scores


@dataclass(frozen=True, eq=False)
class LabelFreeInputs:
    """What a label-free chooser sees of each episode's first view, and nothing else.

    Build it with :meth:`from_arrays`, which refuses any name but ``LABEL_FREE_FIELDS``.
    """

    features: np.ndarray
    """float [E, F]: the first view's encoder features."""
    posterior: np.ndarray | None = None
    """float [E, C]: the classifier's class probabilities from the first view, or None."""
    aspect_estimate: np.ndarray | None = None
    """float [E, 2]: (cos 2a, sin 2a) of the first view's aspect a as estimated from its features
    by a regression fitted on other targets (:func:`out_of_fold_aspect`), or None."""

    @classmethod
    def from_arrays(cls, **arrays: np.ndarray) -> "LabelFreeInputs":
        """The inputs from named arrays; a name outside ``LABEL_FREE_FIELDS`` (a class, a
        correctness, a true pose) is refused."""
        extra = sorted(set(arrays) - set(LABEL_FREE_FIELDS))
        if extra:
            raise ConfigError(f"a label-free chooser sees only {', '.join(LABEL_FREE_FIELDS)}; refused {', '.join(extra)}")
        if "features" not in arrays:
            raise ConfigError("label-free inputs need the first view's features")
        inputs = cls(**{name: np.asarray(value, dtype=np.float64) for name, value in arrays.items()})
        rows = {len(value) for value in (inputs.features, inputs.posterior, inputs.aspect_estimate) if value is not None}
        if len(rows) != 1:
            raise ConfigError("label-free inputs must have one row per episode")
        return inputs

    def __len__(self) -> int:
        return len(self.features)

    def rows(self, mask: np.ndarray) -> "LabelFreeInputs":
        """The inputs of some episodes (bool or index [E])."""
        pick = lambda a: None if a is None else a[mask]  # noqa: E731
        return LabelFreeInputs(pick(self.features), pick(self.posterior), pick(self.aspect_estimate))

    def matrix(self, parts: tuple[str, ...]) -> np.ndarray:
        """float [E, sum of widths]: the named fields side by side."""
        missing = [p for p in parts if p not in LABEL_FREE_FIELDS or getattr(self, p) is None]
        if missing:
            raise ConfigError(f"label-free inputs lack {missing}")
        return np.concatenate([getattr(self, p) for p in parts], axis=1)


Scorer = Callable[[LabelFreeInputs, np.ndarray, LabelFreeInputs], np.ndarray]
"""fit on (training inputs, training outcomes [E_train, O]), score the test inputs -> [E_test, O]."""


def cross_validate(scorer: Scorer, inputs: LabelFreeInputs, after: np.ndarray, groups: np.ndarray, *,
                   folds: int = FOLDS, seed: int = 0) -> np.ndarray:
    """Cross-validated choice of an offset per episode: each fold's episodes are chosen for by a
    scorer fitted on the other folds; the test fold's outcomes are never handed to it.

    Returns:
        int [E]: the chosen offset's column in ``after``.
    """
    if not isinstance(inputs, LabelFreeInputs):
        raise ConfigError("a label-free chooser takes LabelFreeInputs")
    fold = target_folds(groups, folds, seed)
    chosen = np.zeros(len(inputs), dtype=np.int64)
    for f in np.unique(fold):
        train, test = fold != f, fold == f
        if train.any():
            chosen[test] = np.argmax(scorer(inputs.rows(train), after[train], inputs.rows(test)), axis=1)
    return chosen


def lookup_choices(keys: np.ndarray, correct: np.ndarray, groups: np.ndarray, *, folds: int = FOLDS, seed: int = 0,
                   prior_keys: np.ndarray | None = None, prior_weight: float = 0.0,
                   counts: list | None = None) -> np.ndarray:
    """Cross-validated choice of an offset per episode from a discrete key (e.g. class and aspect bin).

    Each fold's episodes take, for their key, the offset with the highest success rate among the
    other folds' episodes of that key; with ``prior_keys`` (e.g. the class) that rate is shrunk
    towards the rate of the episodes of the same prior key, as if ``prior_weight`` more episodes
    of it had been seen: (successes + w p_prior) / (episodes + w). A key absent from the other folds
    takes its prior key's best offset, or their best offset overall. With a single key this is the
    cross-validated best fixed offset. Folds by target (the same seed gives the same folds).

    Args:
        keys: int [E] key of each episode.
        correct: bool [E, O] whether each offset makes the pair right.
        groups: int [E] target of each episode.
        prior_keys: int [E] coarser key of each episode to shrink towards, or None.
        prior_weight: pseudo-episodes of the prior (0: no shrinkage).
        counts: a list that receives the training episodes of each test key, per fold and key.

    Returns:
        int [E]: the chosen offset's column in ``correct``.
    """
    fold = target_folds(groups, folds, seed)
    keys = np.asarray(keys, dtype=np.int64)
    prior = np.zeros_like(keys) if prior_keys is None else np.asarray(prior_keys, dtype=np.int64)
    y = np.asarray(correct, dtype=np.float64)
    chosen = np.zeros(len(keys), dtype=np.int64)
    for f in np.unique(fold):
        train, test = fold != f, fold == f
        if not train.any():
            continue
        overall = y[train].mean(axis=0)
        for key in np.unique(keys[test]):
            cell = test & (keys == key)
            prior_rows = train & (prior == prior[cell][0])
            p = y[prior_rows].mean(axis=0) if prior_rows.any() else overall
            rows = train & (keys == key)
            n = int(rows.sum())
            if counts is not None:
                counts.append(n)
            rate = (y[rows].sum(axis=0) + prior_weight * p) / (n + prior_weight) if n + prior_weight > 0 else p
            chosen[cell] = int(np.argmax(rate))
    return chosen


def class_pose_choices(class_of_episode: np.ndarray, aspect_bin: np.ndarray, after: np.ndarray, groups: np.ndarray,
                       *, bins: int, seed: int = 0) -> tuple[np.ndarray, dict]:
    """The class-and-pose chooser (knows the label): per class and first-view aspect bin, the offset
    best on the other folds, each key's rate shrunk towards its class's with
    ``CLASS_POSE_PRIOR_EPISODES`` pseudo-episodes (:func:`lookup_choices`).

    Returns:
        (int [E] choices, a record of the key, the prior and the training episodes per key; where
        their median is below ``MIN_EPISODES_PER_KEY`` it says the figure is starved).
    """
    counts: list[int] = []
    classes = np.asarray(class_of_episode, dtype=np.int64)
    chosen = lookup_choices(classes * bins + np.asarray(aspect_bin, dtype=np.int64), after, groups, seed=seed,
                            prior_keys=classes, prior_weight=CLASS_POSE_PRIOR_EPISODES, counts=counts)
    median = float(np.median(counts)) if counts else 0.0
    info = {"key": f"class x first view's aspect bin ({bins} bins of {360 / bins:g} deg)",
            "prior_episodes": CLASS_POSE_PRIOR_EPISODES,
            "training_episodes_per_key": {"min": int(min(counts, default=0)), "median": median,
                                          "max": int(max(counts, default=0))},
            "enough_episodes": bool(median >= MIN_EPISODES_PER_KEY), "min_episodes_per_key": MIN_EPISODES_PER_KEY}
    if not info["enough_episodes"]:
        info["note"] = (f"too few episodes per key (median {median:g} < {MIN_EPISODES_PER_KEY}): the class+pose "
                        "figure is biased low (a key's choice reverts to its class's best offset); more targets or draws are "
                        "needed to read it")
    return chosen, info


def out_of_fold_aspect(features: np.ndarray, aspect_deg: np.ndarray, groups: np.ndarray, *, folds: int = FOLDS,
                       seed: int = 0, l2: float = 1.0, components: int = 64) -> np.ndarray:
    """Each view's aspect mod 180 deg estimated from its features by :func:`fit_aspect_readout`
    fitted on the other folds' targets (their true aspects).

    Args:
        features: float [V, F] encoder features of views.
        aspect_deg: float [V] each view's true aspect (target yaw relative to the heading) [deg].
        groups: int [V] target of each view (folds by target, as :func:`target_folds`).

    Returns:
        float [V, 2]: the estimated (cos 2a, sin 2a), normalised to unit length.
    """
    fold = target_folds(groups, folds, seed)
    x = np.asarray(features, dtype=np.float64)
    aspect = np.asarray(aspect_deg, dtype=np.float64)
    out = np.zeros((len(x), 2))
    for f in np.unique(fold):
        train, test = fold != f, fold == f
        if not train.any():
            continue
        out[test] = apply_aspect_readout(fit_aspect_readout(x[train], aspect[train], l2=l2, components=components),
                                         x[test])
    return out


def aspect_error_deg(estimate: np.ndarray, aspect_deg: np.ndarray) -> np.ndarray:
    """Absolute error [deg] of an aspect-mod-180 estimate (cos 2a, sin 2a) [V, 2] against the truth [V]."""
    estimated = np.degrees(np.arctan2(estimate[:, 1], estimate[:, 0])) / 2.0
    return np.abs((estimated - np.asarray(aspect_deg, np.float64) + 90.0) % 180.0 - 90.0)


def _predicted_key(inputs: LabelFreeInputs, bins: int) -> tuple[np.ndarray, np.ndarray]:
    """(key, predicted class) [E] each: the posterior's class x the estimated aspect's bin over 180 deg."""
    predicted = np.argmax(inputs.matrix(("posterior",)), axis=1)
    estimate = inputs.matrix(("aspect_estimate",))
    half_turn = np.mod(np.degrees(np.arctan2(estimate[:, 1], estimate[:, 0])) / 2.0, 180.0)
    return predicted * bins + np.minimum((half_turn / (180.0 / bins)).astype(np.int64), bins - 1), predicted


def predicted_class_aspect_scores(train: LabelFreeInputs, after_train: np.ndarray, test: LabelFreeInputs, *,
                                  bins: int = 6, prior_weight: float = CLASS_POSE_PRIOR_EPISODES) -> np.ndarray:
    """Per-offset success rate [E_test, O] of the training episodes of the same key (the predicted
    class and the estimated aspect's bin of ``180 / bins`` deg), shrunk towards the predicted class's
    rate: the label-free counterpart of :func:`class_pose_choices`."""
    key, cls = _predicted_key(train, bins)
    key_test, cls_test = _predicted_key(test, bins)
    y = after_train.astype(np.float64)
    overall = y.mean(axis=0)
    scores = np.tile(overall, (len(test), 1))
    for c in np.unique(cls_test):
        rows = cls == c
        prior = y[rows].mean(axis=0) if rows.any() else overall
        scores[cls_test == c] = prior
        for k in np.unique(key_test[cls_test == c]):
            cell = key == k
            scores[key_test == k] = (y[cell].sum(axis=0) + prior_weight * prior) / (cell.sum() + prior_weight)
    return scores


def make_scorer(method: str, parts: tuple[str, ...] = (), **options) -> Scorer:
    """A label-free scorer: ``fixed`` (the training episodes' best offset, whatever the inputs),
    ``logistic`` (:func:`logistic_scores`) or ``knn`` (:func:`knn_scores`) on the named fields, or
    ``lookup`` (:func:`predicted_class_aspect_scores`, on the posterior and the aspect estimate)."""
    if method == "fixed":
        return lambda train, after, test: np.tile(after.mean(axis=0), (len(test), 1))
    if method == "lookup":
        return lambda train, after, test: predicted_class_aspect_scores(train, after, test, **options)
    fn = {"logistic": logistic_scores, "knn": knn_scores}.get(method)
    if fn is None or not parts:
        raise ConfigError(f"unknown scorer {method!r} (fixed, or logistic or knn on some of {LABEL_FREE_FIELDS})")
    return lambda train, after, test: fn(train.matrix(parts), after, test.matrix(parts), **options)
