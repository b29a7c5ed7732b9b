"""The learning results of a training run as tables: classifiers by number of views, and policies.

``python -m learn report --run RUN --out results/reproduction/`` reads what ``scripts/train_classifiers.sh`` and
``scripts/train_policies.sh`` wrote under ``RUN/seedS/`` (for every seed S found):

- ``{model}.test.json`` (``python -m learn evaluate``; ``sv-or.test.json`` is SV fused by max) and
  ``classifiers/{model}.json`` (the training sidecar: device, epochs, training time);
- ``vqf-{model}.test.json`` (``python -m learn evaluate-policy --baselines``), where present;
- ``survey/evaluation.json`` (``python -m planning evaluate`` on that seed's own assets, the
  pipeline's ``survey`` stage), where present: the survey Table I over training seeds;

and writes ``learning.md`` (Markdown, the paper's figures beside ours) and ``learning.json`` (every
number, with the seeds, commits and devices they came from). Means and standard deviations are over
training seeds (population SD, ``ddof = 0``; a single seed has SD 0).
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.atomic import atomic_write_files, finish_interrupted
from sonarsim.core.provenance import provenance_record

from sonarsim.core.errors import ConfigError
from learn.analysis.paper import PAPER_TABLE_II

CLASSIFIER_ROWS: tuple[tuple[str, str], ...] = (
    ("gmvatr-avg", "GMVATR + AVG"),
    ("gmvatr", "GMVATR (no AVG)"),
    ("view-gcn", "View-GCN"),
    ("sv", "SV + MEAN"),
    ("sv-or", "SV + OR"),
    ("imvp", "IMVP classifier"),
)
"""(file stem, row name) of the classifier table, in the paper's order."""

VIEW_COLUMNS: tuple[int, ...] = (1, 2, 3, 6)
"""Numbers of views reported (the issue's 1, 2, 3 and all 6)."""


SURVEY_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("accuracy", "Accuracy ↑", 3), ("time_h", "Time (h) ↓", 3), ("recall", "Recall ↑", 3),
    ("coverage_rate_km2_per_h", "CR (km² h⁻¹) ↑", 3), ("classification_efficiency_per_h", "CE (h⁻¹) ↑", 3),
    ("views_over_targets", "AV ↓", 2))
"""(metric, header, decimals) of the survey Table I over training seeds, as ``planning``'s tables."""

POLICY_ROWS: tuple[tuple[str, str], ...] = (
    ("v-qf", "V-QF"), ("rand1", "RAND1"), ("rand2", "RAND2"), ("exh", "EXH"), ("oracle", "oracle (upper bound)"))
"""(metrics key, row name) of the policy table."""


def _seed_dirs(run: Path) -> list[tuple[int, Path]]:
    found = []
    for path in run.glob("seed*"):
        match = re.fullmatch(r"seed(\d+)", path.name)
        if match and path.is_dir():
            found.append((int(match.group(1)), path))
    if not found:
        raise ConfigError(f"{run} has no seedS/ folders (made by scripts/train_classifiers.sh)")
    return sorted(found)


def _load(path: Path) -> dict | None:
    finish_interrupted(path.parent)  # a write of this folder's outputs cut short: finish it before reading
    return json.loads(path.read_text()) if path.is_file() else None


def _mean_sd(values: list[float]) -> dict[str, Any]:
    array = np.asarray(values, dtype=np.float64)
    return {"mean": float(array.mean()), "sd": float(array.std()), "n": int(array.size), "values": array.tolist()}


def _cell(stat: dict[str, Any] | None, digits: int = 3) -> str:
    if stat is None:
        return "—"
    return f"{stat['mean']:.{digits}f} ± {stat['sd']:.{digits}f}" if stat["n"] > 1 else f"{stat['mean']:.{digits}f}"


def survey_table(seeds: list[tuple[int, Path]], table: int = 1, strategy: str = "asr") -> dict[str, Any] | None:
    """The survey Table I (or II) over training seeds, from each seed's ``survey/evaluation.json``.

    Each seed's evaluation is one survey experiment (survey seeds x surveys) on that seed's own
    classifiers and policies; the rows are the table's methods it ran. Per metric: the seeds' means
    (``values``), their mean and population SD over training seeds, and ``survey_sd``, the mean over
    training seeds of each experiment's own SD over surveys. Methods that not every seed ran (the
    Single Pass LM row needs a survey-view bank, made for the shipped seed only) keep their seeds'
    count in ``seeds``. None when no seed folder has an evaluation.
    """
    records = [(seed, record) for seed, folder in seeds
               if (record := _load(folder / "survey" / "evaluation.json")) is not None]
    if not records:
        return None
    first = records[0][1]
    same = ("preset", "views", "config", "seeds", "surveys_per_seed", "target_count")
    for seed, record in records[1:]:
        differing = [key for key in same if record.get(key) != first.get(key)]
        if differing:
            raise ConfigError(f"seed {seed}'s survey evaluation differs from seed {records[0][0]}'s in "
                              f"{', '.join(differing)}: evaluate every seed with the same planning options")
    rows: dict[str, Any] = {}
    names = {method["key"]: method["name"] for method in first["methods"]}
    for key in first["tables"][str(table)]:
        ran = [(seed, record["metrics"][strategy][key]) for seed, record in records if key in record["metrics"][strategy]]
        if not ran:
            continue
        row: dict[str, Any] = {"name": names[key], "seeds": [seed for seed, _ in ran]}
        for metric, _, _ in SURVEY_COLUMNS:
            row[metric] = {**_mean_sd([m[metric]["mean"] for _, m in ran]),
                           "survey_sd": float(np.mean([m[metric]["sd"] for _, m in ran]))}
        rows[key] = row
    return {"table": table, "strategy": strategy, "preset": first["preset"], "views": first["views"],
            "survey_seeds": first["seeds"], "surveys_per_seed": first["surveys_per_seed"],
            "training_seeds": [seed for seed, _ in records],
            "commits": sorted({r.get("commit") for _, r in records if r.get("commit")}), "rows": rows}


def collect(run: str | Path) -> dict[str, Any]:
    """Every number of the two tables, gathered from ``run``'s seed folders."""
    run = Path(run)
    seeds = _seed_dirs(run)
    classifiers: dict[str, Any] = {}
    provenance: dict[str, Any] = {"commits": set(), "devices": set(), "datasets": set()}
    for stem, _ in CLASSIFIER_ROWS:
        by_views: dict[int, list[float]] = {v: [] for v in VIEW_COLUMNS}
        recall6, seconds, epochs, used = [], [], [], []
        for seed, folder in seeds:
            evaluation = _load(folder / f"{stem}.test.json")
            if evaluation is None:
                continue
            used.append(seed)
            for views in VIEW_COLUMNS:
                by_views[views].append(evaluation["metrics"][str(views)]["accuracy"])
            recall6.append(evaluation["metrics"][str(VIEW_COLUMNS[-1])]["macro_recall"])
            provenance["commits"].add(evaluation.get("commit"))
            sidecar = _load(folder / "classifiers" / f"{stem.removesuffix('-or')}.json") or {}
            if sidecar:
                seconds.append(sidecar["training_seconds"])
                epochs.append(sidecar.get("epochs_run", sidecar["epochs"]))
                provenance["devices"].add(sidecar["device"])
                dataset = sidecar["dataset"]
                config = dataset.get("config") or {}
                provenance["datasets"].add(json.dumps({
                    **{k: dataset.get(k) for k in ("seed", "commit", "target_count")},
                    # the randomisation ranges: what the difficulty check is about
                    "scene": config.get("scene"), "noise_level": (config.get("sonar") or {}).get("noise_level")}))
        if used:
            classifiers[stem] = {
                "seeds": used,
                "accuracy": {str(v): _mean_sd(by_views[v]) for v in VIEW_COLUMNS},
                "macro_recall_all_views": _mean_sd(recall6),
                "training_seconds": _mean_sd(seconds) if seconds else None,
                "epochs_run": epochs,
                # the paper's Table II accuracy with every view (its EXH rows)
                "paper_all_views": PAPER_TABLE_II.get(stem, {}).get("exh", {}).get("accuracy"),
            }
    policies: dict[str, Any] = {}
    for kind in PAPER_TABLE_II:
        rows: dict[str, dict[str, list[float]]] = {}
        used = []
        training_devices: set[str] = set()
        for seed, folder in seeds:
            evaluation = _load(folder / f"vqf-{kind}.test.json")
            if evaluation is None:
                continue
            used.append(seed)
            for key, _ in POLICY_ROWS:
                metrics = evaluation["metrics"].get(key)
                if metrics is None:
                    continue
                row = rows.setdefault(key, {"accuracy": [], "macro_recall": [], "average_views": [], "mean_reward": []})
                for name in row:
                    row[name].append(metrics[name])
            sidecar = _load(folder / "policies" / f"vqf-{kind}.json") or {}
            if sidecar:
                rows.setdefault("_training", {"wall_time_s": [], "environment_steps": []})
                rows["_training"]["wall_time_s"].append(sidecar["wall_time_s"])
                rows["_training"]["environment_steps"].append(sidecar["environment_steps"])
                training_devices.add(sidecar["device"])
                provenance["devices"].add(sidecar["device"])
        if used:
            policies[kind] = {"seeds": used, **{key: {name: _mean_sd(values) for name, values in row.items()}
                                                 for key, row in rows.items()},
                              "paper": PAPER_TABLE_II[kind], "training_devices": sorted(training_devices)}
    return {"run": str(run), "seeds": [s for s, _ in seeds], "classifiers": classifiers, "policies": policies,
            "survey_table1": survey_table(seeds, 1), "survey_table2": survey_table(seeds, 2),
            "commits": sorted(c for c in provenance["commits"] if c), "devices": sorted(provenance["devices"]),
            "datasets": [json.loads(d) for d in sorted(provenance["datasets"])]}


def render_markdown(data: dict[str, Any], *, command: str) -> str:
    """``learning.md`` from :func:`collect`'s output."""
    lines = ["# Learning results: classifiers and view-selection policies", "",
             f"Made by `{command}` on {data['date_utc']} from the run folder `{data['run']}` "
             f"(training seeds {', '.join(map(str, data['seeds']))}). Devices: {'; '.join(data['devices']) or '?'}. "
             f"Commits: {', '.join(c[:7] for c in data['commits']) or '?'}. "
             f"Dataset: {'; '.join(json.dumps(d) for d in data['datasets']) or '?'}.", "",
             "## Classifiers: test accuracy by number of views", "",
             "Accuracy over every subset of that many of the six views (all C(6, n) subsets of each test target), "
             "mean ± SD over training seeds. The paper's figure is its Table II with every view (EXH); it reports "
             "no per-view-count accuracy for its classifiers.", "",
             "| model | " + " | ".join(f"{v} view{'s' if v > 1 else ''}" for v in VIEW_COLUMNS)
             + " | macro recall, 6 views | paper, 6 views | training time [s] | epochs run |",
             "| --- | " + " | ".join("---:" for _ in VIEW_COLUMNS) + " | ---: | ---: | ---: | ---: |"]
    for stem, name in CLASSIFIER_ROWS:
        row = data["classifiers"].get(stem)
        if row is None:
            continue
        paper = row["paper_all_views"]
        time_cell = "same run as SV + MEAN" if stem == "sv-or" else _cell(row["training_seconds"], 0)
        lines.append(f"| {name} | " + " | ".join(_cell(row["accuracy"][str(v)]) for v in VIEW_COLUMNS)
                     + f" | {_cell(row['macro_recall_all_views'])} | {paper if paper is not None else '—'}"
                     f" | {time_cell} | {', '.join(map(str, row['epochs_run']))} |")
    lines += ["", "Training times are wall times on the devices above, of runs that shared one device "
                  "(all models and seeds at once).", ""]
    if data["policies"]:
        lines += ["## View-selection policies on the test split", "",
                  "Every test target, every view as the first contact (K episodes per target); V-QF greedy with "
                  "views already taken masked; RAND2 takes as many views as V-QF did for that episode; the oracle "
                  "takes the fewest views that make the classifier right (from the predictions of every subset). "
                  "Paper: its Table II.", ""]
        for kind, policy in data["policies"].items():
            name = dict(CLASSIFIER_ROWS)[kind]
            lines += [f"### {name}", "",
                      "| policy | accuracy | macro recall | average views | mean reward | paper accuracy "
                      "| paper views |",
                      "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
            for key, row_name in POLICY_ROWS:
                row = policy.get(key)
                if row is None:
                    continue
                paper = policy["paper"].get(key, {})
                lines.append(f"| {row_name} | {_cell(row['accuracy'])} | {_cell(row['macro_recall'])} | "
                             f"{_cell(row['average_views'], 2)} | {_cell(row['mean_reward'], 2)} | "
                             f"{paper.get('accuracy', '—')} | {paper.get('average_views', '—')} |")
            training = policy.get("_training")
            if training:
                on = ", ".join(policy.get("training_devices", [])) or "?"
                lines += ["", f"V-QF training: {_cell(training['environment_steps'], 0)} environment steps in "
                              f"{_cell(training['wall_time_s'], 0)} s on {on}."]
            lines.append("")
    for survey in (data.get("survey_table1"), data.get("survey_table2")):
        if not survey:
            continue
        lines += [f"## Survey Table {'I' * survey['table']} over training seeds", "",
                  f"`python -m planning evaluate` on each training seed's own classifiers and policies "
                  f"(preset `{survey['preset']}`, {survey['views']} views, strategy {survey['strategy'].upper()}, "
                  f"{len(survey['survey_seeds'])} survey seeds x {survey['surveys_per_seed']} surveys each): mean ± "
                  "SD over training seeds of each seed's mean; in brackets the mean SD over surveys within a "
                  "seed (AV: over targets). A gap between two rows smaller than the SD over training seeds is no "
                  "gap. A row run for one seed only has no SD over seeds.", "",
                  "| method | training seeds | " + " | ".join(h for _, h, _ in SURVEY_COLUMNS) + " |",
                  "| --- | ---: | " + " | ".join("---:" for _ in SURVEY_COLUMNS) + " |"]
        for row in survey["rows"].values():
            cells = [f"{_cell(row[m], d)} ({row[m]['survey_sd']:.{d}f})" for m, _, d in SURVEY_COLUMNS]
            lines.append(f"| {row['name']} | {', '.join(map(str, row['seeds']))} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def write_report(run: str | Path, out_dir: str | Path, *, command: str) -> tuple[Path, Path]:
    """Write ``learning.md`` and ``learning.json`` under ``out_dir``; returns both paths."""
    data = collect(run)
    data.update(provenance_record(device=None, argv=sys.argv))
    data["command"] = command
    out_dir = Path(out_dir)
    md, js = out_dir / "learning.md", out_dir / "learning.json"
    atomic_write_files({md: render_markdown(data, command=command).encode(),  # the two change together
                        js: (json.dumps(data, indent=2) + "\n").encode()})
    return md, js


def replot_training_curve(log_csv: str | Path) -> Path:
    """Draw ``NAME.train-curve.png`` again from ``NAME.train-log.csv`` (a classifier's log has an
    ``epoch`` column, a V-QF log a ``step`` column), e.g. for runs made where matplotlib was
    missing. The title comes from the sidecar ``NAME.json`` when it is there."""
    import csv

    log_csv = Path(log_csv)
    if not log_csv.name.endswith(".train-log.csv") or not log_csv.is_file():
        raise ConfigError(f"{log_csv} is not a NAME.train-log.csv file")
    with open(log_csv, newline="") as handle:
        rows = [{k: _number(v) for k, v in row.items()} for row in csv.DictReader(handle)]
    if not rows:
        raise ConfigError(f"{log_csv} has no rows")
    stem = log_csv.name.removesuffix(".train-log.csv")
    png = log_csv.with_name(stem + ".train-curve.png")
    sidecar = _load(log_csv.with_name(stem + ".json")) or {}
    if "epoch" in rows[0]:
        from learn.core.plots import plot_training_curve

        best = max(range(len(rows)), key=lambda i: (rows[i]["val_accuracy"], -i))
        kind = (sidecar.get("model_config") or {}).get("kind", stem)
        plot_training_curve(rows, int(rows[best]["epoch"]), f"{kind}, seed {sidecar.get('seed', '?')}", png)
    elif "step" in rows[0]:
        from learn.core.plots import plot_learning_curves

        title = (f"V-QF {stem}: {sidecar['environment_steps']:,} steps, {sidecar['wall_time_s']:.0f} s, "
                 f"{sidecar['device']}") if sidecar else f"V-QF {stem}"
        plot_learning_curves(rows, png, title=title)
    else:
        raise ConfigError(f"{log_csv} has neither an epoch nor a step column")
    return png


def _number(text: str) -> Any:
    """A CSV cell as int, else float, else the text itself (empty cells and the split column)."""
    for parse in (int, float):
        try:
            return parse(text)
        except ValueError:
            pass
    return text
