"""Survey metrics: formulas on hand-made cases, the paper's table, and mean +- SD summaries."""

import math

import numpy as np
import pytest

from planning import (
    SurveyConfig,
    accuracy,
    average_views,
    classification_efficiency,
    coverage_rate_km2_per_h,
    evaluate,
    Exhaustive,
    mean_sd,
    per_target_time_h,
    recall,
    summarize,
    survey_metrics,
    simulate_asr,
    total_time_h,
    true_positive_false_negative,
)


@pytest.mark.parametrize(
    "y_true, y_pred, acc, rec",
    [
        pytest.param([0, 1, 1, 2], [0, 1, 2, 2], 0.75, (1 + 0.5 + 1) / 3, id="three-classes"),
        pytest.param([0, 0, 0, 1], [0, 0, 0, 0], 0.75, (1 + 0) / 2, id="macro-not-micro"),
        pytest.param([3, 3], [3, -1], 0.5, 0.5, id="missed-target-is-wrong"),
        pytest.param([1, 2, 3], [1, 2, 3], 1.0, 1.0, id="all-correct"),
    ],
)
def test_accuracy_and_macro_recall(y_true, y_pred, acc, rec):
    """Accuracy is the fraction correct; recall the mean over present classes of TP/(TP+FN)."""
    assert accuracy(y_true, y_pred) == pytest.approx(acc)
    assert recall(y_true, y_pred) == pytest.approx(rec)


def test_true_positive_false_negative_counts():
    """TP counts correct targets, FN the rest."""
    assert true_positive_false_negative([0, 1, 1, 2], [0, 1, 2, -1]) == (2, 2)


@pytest.mark.parametrize(
    "tp, fn, time_h, ce",
    [
        pytest.param(3, 1, 2.0, 3 / 8, id="3tp-1fn-2h"),
        pytest.param(16, 0, 4.0, 0.25, id="perfect-4h"),
        pytest.param(0, 5, 1.0, 0.0, id="none-right"),
    ],
)
def test_classification_efficiency(tp, fn, time_h, ce):
    """CE = TP / (T (TP + FN))."""
    assert classification_efficiency(tp, fn, time_h) == pytest.approx(ce)


@pytest.mark.parametrize(
    "recall_, time_h, cr, ce",
    [
        pytest.param(0.802, 7.380, 0.195, 0.109, id="sv-or-exh"),
        pytest.param(0.890, 7.380, 0.195, 0.121, id="sv-mean-exh"),
        pytest.param(0.732, 6.001, 0.240, 0.122, id="sv-or-rand"),
        pytest.param(0.872, 5.963, 0.242, 0.146, id="imvp"),
        pytest.param(0.910, 4.880, 0.295, 0.186, id="view-gcn"),
        pytest.param(0.930, 4.858, 0.296, 0.191, id="ours"),
    ],
)
def test_formulas_reproduce_paper_table_i(recall_, time_h, cr, ce):
    """CR = HW/T and CE = recall/T reproduce the paper's Table I rows to their rounding."""
    assert coverage_rate_km2_per_h(1200.0, 1200.0, time_h) == pytest.approx(cr, abs=0.0015)
    assert classification_efficiency(recall_, 1 - recall_, time_h) == pytest.approx(ce, abs=0.0015)


def test_paper_single_pass_row_implies_another_time():
    """The paper's single-pass CR (0.442) and CE (0.171) both hold at T = 3.26 h under our formulas,
    not at its stated 3.871 h (which gives CR 0.372 and CE 0.144)."""
    from planning.evaluation.tables import PAPER_TABLE_1

    row = PAPER_TABLE_1["single-pass"]
    recall_, stated_h = row["recall"][0], row["time_h"][0]
    implied_h = 3.26
    assert coverage_rate_km2_per_h(1200.0, 1200.0, implied_h) == pytest.approx(row["coverage_rate_km2_per_h"][0],
                                                                             abs=0.001)
    assert classification_efficiency(recall_, 1 - recall_, implied_h) == pytest.approx(
        row["classification_efficiency_per_h"][0], abs=0.001)
    assert coverage_rate_km2_per_h(1200.0, 1200.0, stated_h) == pytest.approx(0.372, abs=0.001)
    assert classification_efficiency(recall_, 1 - recall_, stated_h) == pytest.approx(0.144, abs=0.001)


def test_time_conversions():
    """T in hours, PTT = T / N, CR = HW / T, AV the mean of view counts."""
    assert total_time_h(7200.0) == 2.0
    assert per_target_time_h(3600.0 * 16, 16) == 1.0
    assert coverage_rate_km2_per_h(1000.0, 500.0, 0.25) == pytest.approx(2.0)
    assert average_views([1, 6, 2, 3]) == 3.0


def test_survey_metrics_of_a_survey():
    """survey_metrics converts a survey's breakdown to hours, km and views; labels add CE."""
    config = SurveyConfig.paper()
    result = simulate_asr([[300.0, 300.0], [900.0, 200.0]], Exhaustive(), config)
    metrics = survey_metrics(result, config, y_true=[0, 1], y_pred=[0, 2])
    time_h = result.total_time_s / 3600
    assert metrics["time_h"] == pytest.approx(time_h)
    assert metrics["per_target_time_h"] == pytest.approx(time_h / 2)
    assert metrics["coverage_rate_km2_per_h"] == pytest.approx(1.44 / time_h)
    assert metrics["views_per_target"] == 6.0
    assert metrics["oid_pass_length_km"] == pytest.approx(2 * 6 * 0.075)
    assert metrics["accuracy"] == 0.5 and metrics["recall"] == 0.5
    assert metrics["classification_efficiency_per_h"] == pytest.approx(0.5 / time_h)


@pytest.mark.parametrize(
    "values, mean, sd",
    [
        pytest.param([1.0, 2.0, 3.0], 2.0, 1.0, id="sample-sd-ddof1"),
        pytest.param([4.0], 4.0, 0.0, id="single-value-sd-0"),
        pytest.param([2.0, 2.0], 2.0, 0.0, id="constant"),
    ],
)
def test_mean_sd(values, mean, sd):
    """mean_sd gives the mean and the sample SD (ddof = 1), 0 for one value."""
    assert mean_sd(values) == {"mean": pytest.approx(mean), "sd": pytest.approx(sd)}


def test_summarize_rows():
    """summarize gives per-metric mean and SD over survey rows and rejects ragged rows."""
    rows = [{"time_h": 1.0, "views": 2.0}, {"time_h": 3.0, "views": 2.0}]
    summary = summarize(rows)
    assert summary["time_h"] == {"mean": 2.0, "sd": pytest.approx(math.sqrt(2.0))}
    assert summary["views"] == {"mean": 2.0, "sd": 0.0}
    with pytest.raises(ValueError):
        summarize([{"a": 1.0}, {"b": 1.0}])
    with pytest.raises(ValueError):
        summarize([])


def test_evaluation_summary_pools_seeds_and_surveys():
    """The pooled summary is over all seeds x surveys; per-seed summaries over each seed's."""
    evaluation = evaluate(SurveyConfig.paper(), Exhaustive(), seeds=[0, 1], surveys=4)
    rows = evaluation.rows["asr"]
    times = np.array([row["time_h"] for row in rows])
    assert len(rows) == 8
    assert evaluation.summary["asr"]["time_h"]["mean"] == pytest.approx(times.mean())
    assert evaluation.summary["asr"]["time_h"]["sd"] == pytest.approx(times.std(ddof=1))
    assert evaluation.per_seed["asr"][1]["time_h"]["mean"] == pytest.approx(times[4:].mean())


@pytest.mark.parametrize(
    "call",
    [
        pytest.param(lambda: classification_efficiency(1, 1, 0.0), id="ce-zero-time"),
        pytest.param(lambda: coverage_rate_km2_per_h(1, 1, -1.0), id="cr-negative-time"),
        pytest.param(lambda: accuracy([0, 1], [0]), id="accuracy-length-mismatch"),
        pytest.param(lambda: average_views([]), id="no-views"),
        pytest.param(lambda: per_target_time_h(10.0, 0), id="zero-targets"),
    ],
)
def test_metric_errors_are_one_line(call):
    """Bad metric inputs raise a one-line ValueError."""
    with pytest.raises(ValueError) as error:
        call()
    assert "\n" not in str(error.value)
