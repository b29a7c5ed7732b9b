"""``results/reproduction/summary.json``: the learning claims of a run, machine-readable.

``python -m learn summary --runs DIR... --out results/reproduction/summary.json`` reads training-seed folders
(each DIR is a run folder holding ``seedS/`` folders, or one ``seedS/`` folder itself) as the
pipeline (``scripts/pipeline.sh``) leaves them:

- ``seedS/paired-{model}.json``: :func:`learn.analysis.paired.compare` (policies on the same test episodes);
- ``seedS/policies/vqf-{model}.json``: the V-QF sidecar (its ``leakage`` record);
- ``seedS/{stem}.test.json``: ``python -m learn evaluate`` of each classifier (Table I);
- ``seedS/survey/evaluation.json``, where present: ``python -m planning evaluate`` on that seed's
  own assets (the pipeline's ``survey`` stage).

Keys: ``training_seeds``; ``vqf_minus_rand2``, ``vqf_minus_fixed_offset``, ``avg_minus_no_avg``
(``{"mean", "ci95"}``: test accuracy differences at equal views, per-target differences averaged
over the seeds, then a percentile bootstrap over targets, :func:`learn.analysis.paired.pooled_difference`);
``vqf_accuracy``, ``vqf_average_views``, ``single_view_accuracy``, ``six_view_accuracy`` (the
classifier's, GMVATR + AVG by default), ``policy_train_vs_test_gap`` and ``table1`` (accuracy by
number of views per classifier): ``{"mean", "sd", "values"}`` over training seeds (population SD);
``survey_table1`` and ``survey_table2``, the survey tables' rows over training seeds
(:func:`learn.analysis.report.survey_table`).
``policies`` has every policy of the comparison, with what it knows beyond the views.
``arms`` (where the study has several arms, e.g. resting poses and the authors' poses,
``scripts/study.sh``): arm name -> the keys of ``ARM_KEYS`` of that arm's own run folders; the
top-level keys are the default arm's.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.provenance import provenance_record

from sonarsim.core.errors import ConfigError
from learn.analysis.report import CLASSIFIER_ROWS, _mean_sd, survey_table

__all__ = ["ARM_KEYS", "SUMMARY_FORMAT", "seed_folders", "summarise", "write_summary"]

SUMMARY_FORMAT = "learn.summary/1"
"""Format tag of ``summary.json``."""

_DIFFERENCES = {"vqf_minus_rand2": ("v-qf", "rand2"), "vqf_minus_fixed_offset": ("v-qf", "confidence-fixed-order"),
                "vqf_minus_rand2_unmasked": ("v-qf", "rand2-unmasked"),
                "vqf_minus_fixed_order_equal_views": ("v-qf", "fixed-order"),
                "pose_aware_minus_vqf": ("pose-aware", "v-qf"), "oracle_minus_vqf": ("oracle", "v-qf")}
"""Summary key -> (A, B) of a pooled A - B difference."""
ARM_KEYS = ("training_seeds", "episodes", *_DIFFERENCES, "avg_minus_no_avg", "vqf_accuracy", "vqf_average_views",
            "single_view_accuracy", "six_view_accuracy", "policy_train_vs_test_gap", "policies", "table1",
            "survey_table1", "survey_table2", "sources")
"""The keys each arm of ``arms`` repeats (those its folders allow)."""


def seed_folders(runs: list[str | Path]) -> list[tuple[int, Path]]:
    """(seed, folder) of every ``seedS`` folder given or inside the given run folders, by seed."""
    found: dict[int, Path] = {}
    for run in map(Path, runs):
        if not run.is_dir():
            raise ConfigError(f"runs {run} is not a folder", fields=('runs',))
        candidates = [run] if re.fullmatch(r"seed\d+", run.name) else sorted(run.glob("seed*"))
        for folder in candidates:
            match = re.fullmatch(r"seed(\d+)", folder.name)
            if match and folder.is_dir():
                seed = int(match.group(1))
                if seed in found and found[seed] != folder:
                    raise ConfigError(f"training seed {seed} is in both {found[seed]} and {folder}")
                found[seed] = folder
    if not found:
        raise ConfigError(f"no seedS/ folders in {', '.join(map(str, runs))} (made by scripts/pipeline.sh)")
    return sorted(found.items())


def _read(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise ConfigError(f"{path} is missing; run the pipeline's stage that writes it (scripts/pipeline.sh)")
    return json.loads(path.read_text())


def _table1(folders: list[tuple[int, Path]]) -> dict[str, Any]:
    rows = {}
    for stem, name in CLASSIFIER_ROWS:
        evaluations = [json.loads(p.read_text()) for _, f in folders if (p := f / f"{stem}.test.json").is_file()]
        if not evaluations:
            continue
        views = sorted({int(v) for e in evaluations for v in e["metrics"] if str(v).isdigit()})
        rows[stem] = {"name": name, "seeds": len(evaluations),
                      "accuracy": {str(v): _mean_sd([e["metrics"][str(v)]["accuracy"] for e in evaluations
                                                     if str(v) in e["metrics"]]) for v in views}}
    return rows


def summarise(runs: list[str | Path], *, model: str = "gmvatr-avg", no_avg_model: str = "gmvatr",
              resamples: int = 10_000, seed: int = 0) -> dict[str, Any]:
    """The summary record (module docstring) of the seed folders in ``runs``."""
    from learn.analysis.paired import pooled_difference

    folders = seed_folders(runs)
    paired = [_read(folder / f"paired-{model}.json") for _, folder in folders]
    summary: dict[str, Any] = {"format": SUMMARY_FORMAT, "training_seeds": [s for s, _ in folders], "model": model,
                               "split": "test", "episodes": paired[0]["episodes"]}
    for key, (a, b) in _DIFFERENCES.items():
        if all(a in p["per_target"] and b in p["per_target"] for p in paired):
            per_seed = [{"target_index": p["per_target"]["target_index"],
                         "difference": np.subtract(p["per_target"][a], p["per_target"][b])} for p in paired]
            summary[key] = pooled_difference(per_seed, resamples=resamples, seed=seed)
    if all("avg_minus_no_avg" in p["per_target"] for p in paired):
        summary["avg_minus_no_avg"] = pooled_difference(
            [{"target_index": p["per_target"]["target_index"], "difference": p["per_target"]["avg_minus_no_avg"]}
             for p in paired], resamples=resamples, seed=seed)
        summary["avg_minus_no_avg"]["metric"] = f"Table I balanced accuracy, {model} minus {no_avg_model}, per target"
    summary["vqf_accuracy"] = _mean_sd([p["metrics"]["v-qf"]["accuracy"] for p in paired])
    summary["vqf_average_views"] = _mean_sd([p["metrics"]["v-qf"]["average_views"] for p in paired])
    evaluations = [_read(folder / f"{model}.test.json") for _, folder in folders]
    view_count = max(int(v) for v in evaluations[0]["metrics"] if str(v).isdigit())
    summary["single_view_accuracy"] = _mean_sd([e["metrics"]["1"]["accuracy"] for e in evaluations])
    summary["six_view_accuracy"] = _mean_sd([e["metrics"][str(view_count)]["accuracy"] for e in evaluations])
    leakage = [_read(folder / "policies" / f"vqf-{model}.json").get("leakage") for _, folder in folders]
    if all(leakage):
        gaps = [record["policy_train_vs_test_gap"] for record in leakage]
        summary["policy_train_vs_test_gap"] = {**_mean_sd(gaps), "max_abs": float(np.max(np.abs(gaps))),
                                               "standard_errors": [r.get("gap_standard_error") for r in leakage],
                                               "tolerance": leakage[0]["tolerance"],
                                               "within_tolerance": bool(all(r["within_tolerance"] for r in leakage))}
    summary["policies"] = {name: {"knows": m["knows"],
                                  "accuracy": _mean_sd([p["metrics"][name]["accuracy"] for p in paired]),
                                  "average_views": _mean_sd([p["metrics"][name]["average_views"] for p in paired])}
                           for name, m in paired[0]["metrics"].items() if all(name in p["metrics"] for p in paired)}
    summary["choices_on_val"] = [p["choices"] for p in paired]
    summary["table1"] = _table1(folders)
    for table in (1, 2):
        survey = survey_table(folders, table)
        if survey is not None:
            summary[f"survey_table{table}"] = survey
    summary["sources"] = [str(folder) for _, folder in folders]
    summary["commits"] = sorted({p.get("commit") for p in paired if p.get("commit")})
    summary.update(provenance_record(device=None, argv=sys.argv))
    return summary


def write_summary(runs: list[str | Path], out: str | Path, *, arms: dict[str, list[str | Path]] | None = None,
                  **options: Any) -> Path:
    """Write :func:`summarise`'s record to ``out`` atomically; returns the path.

    Args:
        runs: the default arm's run folders (the top-level keys).
        out: the JSON file.
        arms: arm name -> that arm's run folders; each adds ``arms[name]`` with the keys of
            ``ARM_KEYS`` (None: no ``arms``).
        **options: :func:`summarise`'s options.
    """
    from sonarsim.core.atomic import atomic_write_json, check_output_path

    path = check_output_path(out, what="--out")
    summary = summarise(runs, **options)
    if arms:
        summary["arms"] = {}
        for name, folders in arms.items():
            record = summarise(folders, **options)
            summary["arms"][name] = {key: record[key] for key in ARM_KEYS if key in record}
    return atomic_write_json(path, summary)
