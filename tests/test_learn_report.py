"""Tests of learn.analysis.report: the run tables' means and SDs over seeds, and a clear error on a bad run."""

from __future__ import annotations

import json
import math

import pytest

from learn.cli.main import main
from learn.analysis.report import collect, render_markdown


def _evaluation(accuracy_by_views: dict[int, float]) -> dict:
    return {"commit": "abc1234def", "metrics": {str(v): {"accuracy": a, "macro_recall": a / 2}
                                               for v, a in accuracy_by_views.items()}}


def _write_run(root, accuracies: list[float]):
    for seed, base in enumerate(accuracies):
        folder = root / f"seed{seed}"
        (folder / "classifiers").mkdir(parents=True)
        (folder / "gmvatr.test.json").write_text(json.dumps(_evaluation({v: base + 0.01 * v for v in range(1, 7)})))
        (folder / "classifiers" / "gmvatr.json").write_text(json.dumps(
            {"training_seconds": 100.0 + seed, "epochs": 20, "epochs_run": 20 - seed, "device": "cuda:0 (X)",
             "dataset": {"seed": 0, "commit": "c", "target_count": 8000}}))
    return root


def test_means_and_sds_over_seeds(tmp_path):
    """Two seeds at 0.70 and 0.80 (+ 0.01 per view) give mean 0.75 + 0.01 v and population SD 0.05."""
    data = collect(_write_run(tmp_path, [0.70, 0.80]))
    row = data["classifiers"]["gmvatr"]
    for views in (1, 2, 3, 6):
        stat = row["accuracy"][str(views)]
        assert stat["n"] == 2 and math.isclose(stat["mean"], 0.75 + 0.01 * views)
        assert math.isclose(stat["sd"], 0.05, rel_tol=1e-9)
    assert row["epochs_run"] == [20, 19] and math.isclose(row["training_seconds"]["mean"], 100.5)
    assert row["paper_all_views"] == 0.97 and set(data["classifiers"]) == {"gmvatr"}
    data["date_utc"] = "today"
    text = render_markdown(data, command="python -m learn report")
    assert "| GMVATR (no AVG) | 0.760 ± 0.050 | 0.770 ± 0.050 | 0.780 ± 0.050 | 0.810 ± 0.050 |" in text
    assert "GMVATR + AVG |" not in text  # no files, no row


def test_run_without_seed_folders_is_one_line_error(tmp_path, capsys):
    assert main(["report", "--run", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "seed" in err[0]


def test_cli_writes_both_files(tmp_path):
    _write_run(tmp_path / "run", [0.9])
    assert main(["report", "--run", str(tmp_path / "run"), "--out", str(tmp_path / "out")]) == 0
    saved = json.loads((tmp_path / "out" / "learning.json").read_text())
    assert saved["classifiers"]["gmvatr"]["accuracy"]["6"]["sd"] == pytest.approx(0.0)
    assert (tmp_path / "out" / "learning.md").read_text().startswith("# Learning results")


def _survey_record(accuracy: float, *, surveys: int = 100, with_single_pass: bool = True) -> dict:
    """An evaluation.json of ``planning evaluate`` with two Table I rows (metric mean and SD over surveys)."""
    from learn.analysis.report import SURVEY_COLUMNS

    def row(value: float) -> dict:
        return {metric: {"mean": value, "sd": 0.1} for metric, _, _ in SURVEY_COLUMNS}

    metrics = {"gmvatr-avg+vqf": row(accuracy)}
    if with_single_pass:
        metrics["single-pass"] = row(0.5)
    return {"preset": "paper", "views": "replay", "config": {"line_spacing_m": 100.0}, "seeds": [0, 1, 2],
            "surveys_per_seed": surveys, "target_count": 16, "commit": "abc",
            "tables": {"1": ["single-pass", "gmvatr-avg+vqf"], "2": ["gmvatr-avg+vqf"]},
            "methods": [{"key": "single-pass", "name": "Single Pass LM"},
                        {"key": "gmvatr-avg+vqf", "name": "GMVATR + AVG + V-QF (ours)"}],
            "metrics": {"asr": metrics}}


def test_survey_table_over_training_seeds(tmp_path):
    """Each seed's survey evaluation is one value: mean and population SD over training seeds, the
    surveys' own SD kept apart; a row that one seed ran has that seed only; different survey
    settings are refused."""
    from sonarsim.core.errors import ConfigError
    from learn.analysis.report import survey_table

    seeds = []
    for seed, accuracy in enumerate([0.80, 0.90]):
        folder = tmp_path / f"seed{seed}"
        (folder / "survey").mkdir(parents=True)
        record = _survey_record(accuracy, with_single_pass=seed == 0)
        (folder / "survey" / "evaluation.json").write_text(json.dumps(record))
        seeds.append((seed, folder))
    table = survey_table(seeds, 1)
    ours = table["rows"]["gmvatr-avg+vqf"]
    assert ours["seeds"] == [0, 1] and math.isclose(ours["accuracy"]["mean"], 0.85)
    assert math.isclose(ours["accuracy"]["sd"], 0.05) and math.isclose(ours["accuracy"]["survey_sd"], 0.1)
    assert table["rows"]["single-pass"]["seeds"] == [0] and table["rows"]["single-pass"]["accuracy"]["sd"] == 0.0
    assert list(survey_table(seeds, 2)["rows"]) == ["gmvatr-avg+vqf"]
    data = collect(_write_run(tmp_path, [0.7, 0.8]))
    data["date_utc"] = "today"
    text = render_markdown(data, command="python -m learn report")
    assert "## Survey Table I over training seeds" in text
    assert "| GMVATR + AVG + V-QF (ours) | 0, 1 | 0.850 ± 0.050 (0.100) |" in text
    (tmp_path / "seed1" / "survey" / "evaluation.json").write_text(json.dumps(_survey_record(0.9, surveys=50)))
    with pytest.raises(ConfigError, match="surveys_per_seed"):
        survey_table(seeds, 1)
