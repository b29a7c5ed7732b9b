"""Survey metrics of the paper (Sec. IV-C), as pure functions, and their summary over surveys.

- Accuracy: fraction of targets classified correctly.
- Recall: macro recall, the mean over the classes present in ``y_true`` of TP_c / (TP_c + FN_c).
  (The paper does not say which; its Table I satisfies CE = recall / T in every row, so recall
  is what enters CE, and macro recall differs from accuracy, which micro recall would equal.)
- Total time T [h]; per-target time T / N [h].
- Classification efficiency CE = TP / (T (TP + FN)) [1/h]; with TP / (TP + FN) the recall.
- Coverage rate CR = H W / T [km^2 / h].
- Average views: mean views per target.

A target the survey never found has no prediction: pass a label that is no class (e.g. -1),
and it counts as wrong (a false negative of its class).

``summarize`` gives mean and SD over a list of per-survey metric dicts; the SD is the sample SD
(ddof = 1) when there are two or more values, else 0. The paper's "M +- SD over 3 seeds x 100
surveys" does not say which; we pool all seeds x surveys (n = 300) into one sample.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence

import numpy as np

_SECONDS_PER_HOUR = 3600.0


def accuracy(y_true: Sequence[int], y_pred: Sequence[int]) -> float:
    """Fraction of targets whose predicted class equals the true one.

    Args:
        y_true: int [N], true classes.
        y_pred: int [N], predicted classes (any non-class value, e.g. -1, counts as wrong).
    """
    truth, pred = _labels(y_true, y_pred)
    return float(np.mean(truth == pred))


def recall(y_true: Sequence[int], y_pred: Sequence[int]) -> float:
    """Macro recall: mean over the classes present in ``y_true`` of TP_c / (TP_c + FN_c)."""
    truth, pred = _labels(y_true, y_pred)
    per_class = [np.mean(pred[truth == label] == label) for label in np.unique(truth)]
    return float(np.mean(per_class))


def true_positive_false_negative(y_true: Sequence[int], y_pred: Sequence[int]) -> tuple[int, int]:
    """Summed over classes: TP = targets classified correctly, FN = the rest."""
    truth, pred = _labels(y_true, y_pred)
    true_positive = int(np.sum(truth == pred))
    return true_positive, len(truth) - true_positive


def total_time_h(total_time_s: float) -> float:
    """T [h] from seconds."""
    return total_time_s / _SECONDS_PER_HOUR


def per_target_time_h(total_time_s: float, target_count: int) -> float:
    """PTT = T / N [h]."""
    _require_positive_count("target_count", target_count)
    return total_time_h(total_time_s) / target_count


def classification_efficiency(true_positive: float, false_negative: float, time_h: float) -> float:
    """CE = TP / (T (TP + FN)) [1/h].

    Args:
        true_positive: TP (a count, or a rate with ``false_negative = 1 - rate``).
        false_negative: FN.
        time_h: T [h], > 0.
    """
    _require_positive_time(time_h)
    total = true_positive + false_negative
    if total <= 0:
        raise ValueError(f"TP + FN must be > 0 (got {total})")
    return true_positive / (time_h * total)


def coverage_rate_km2_per_h(width_m: float, height_m: float, time_h: float) -> float:
    """CR = H W / T [km^2 / h]."""
    _require_positive_time(time_h)
    return width_m * height_m / 1e6 / time_h


def average_views(view_counts: Sequence[int]) -> float:
    """Mean views per target (AV)."""
    counts = np.asarray(view_counts, dtype=float)
    if counts.size == 0:
        raise ValueError("view_counts must not be empty")
    return float(counts.mean())


def mean_sd(values: Iterable[float]) -> dict[str, float]:
    """``{"mean": ..., "sd": ...}``: sample SD (ddof = 1) for two or more values, else 0."""
    array = np.asarray(list(values), dtype=float)
    if array.size == 0:
        raise ValueError("cannot summarise an empty list of values")
    sd = float(array.std(ddof=1)) if array.size > 1 else 0.0
    return {"mean": float(array.mean()), "sd": sd}


def summarize(rows: Sequence[Mapping[str, float]]) -> dict[str, dict[str, float]]:
    """Mean and SD of every metric over surveys.

    Args:
        rows: one dict per survey, metric name -> value; every row has the same names.

    Returns:
        name -> ``{"mean": ..., "sd": ...}`` (sample SD, ddof = 1, when there are >= 2 rows).
    """
    if not rows:
        raise ValueError("cannot summarise zero surveys")
    names = list(rows[0])
    for index, row in enumerate(rows):
        if list(row) != names:
            raise ValueError(f"survey {index} has metrics {sorted(row)}, expected {sorted(names)}")
    return {name: mean_sd(row[name] for row in rows) for name in names}


def _labels(y_true, y_pred) -> tuple[np.ndarray, np.ndarray]:
    truth, pred = np.asarray(y_true), np.asarray(y_pred)
    if truth.shape != pred.shape or truth.ndim != 1 or truth.size == 0:
        raise ValueError(
            f"y_true and y_pred must be non-empty 1-D of equal length (got {truth.shape}, {pred.shape})"
        )
    return truth, pred


def _require_positive_time(time_h: float) -> None:
    if not (math.isfinite(time_h) and time_h > 0):
        raise ValueError(f"time_h must be > 0 (got {time_h})")


def _require_positive_count(name: str, count: int) -> None:
    if count < 1:
        raise ValueError(f"{name} must be >= 1 (got {count})")
