"""``REPRODUCTION.md``: our Tables I and II beside the paper's, row by row, generated from results.

Everything in the file is computed from the ``evaluation*.json`` files of a results folder (the
``paper`` preset at the top, other presets in subfolders) and from the paper's numbers in
``planning.evaluation.tables``; nothing in it is typed by hand, so it is regenerated after every run and
never drifts from the tables beside it.

For every preset and view mode found: Table I and Table II as "ours / paper (ours - paper)" per
cell, then each row's differences with the facts that explain them (how much of the time is the
lawnmower and how much reacquisition, what fixes the average views of the row's policy, what the
classifier was trained on), the SR strategy beside ASR when it was run, and live views beside
replayed ones when both exist. A closing section lists the causes shared by all rows: our
simulator is not the authors', no ImageNet weights (a compact encoder trained from scratch, not
ResNet-50), the presets' lawnmower conventions (``planning.evaluation.survey_record.COMPARISON_NOTES``), the
contradiction inside the paper's single-pass row, and the protocol choices where the paper is
silent.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from sonarsim.core.atomic import atomic_write_text, finish_interrupted

from planning.config import PRESETS
from planning.evaluation.tables import COLUMNS, PAPER_TABLE_1, PAPER_TABLE_2, RESULT_FORMAT, TABLE_ORDER

_METRIC_NAMES = {
    "accuracy": "accuracy", "time_h": "time", "recall": "recall", "coverage_rate_km2_per_h": "CR",
    "classification_efficiency_per_h": "CE", "views_over_targets": "AV",
}
_UNITS = {"time_h": " h", "coverage_rate_km2_per_h": " km²/h", "classification_efficiency_per_h": " /h"}
_PAPER_SINGLE_PASS_H = PAPER_TABLE_1["single-pass"]["time_h"][0]


def _count(count: int, noun: str) -> str:
    return f"{count} {noun}{'' if count == 1 else 's'}"


def find_records(out: str | os.PathLike, *,
                 replace: dict[Path, dict[str, Any]] | None = None) -> list[tuple[Path, dict[str, Any]]]:
    """The result files of a results folder, ``paper`` first, replayed before live views.

    ``replace``: records that stand for (or add) the file at their path, e.g. a run's record before
    it is renamed into place.
    """
    out = Path(out)
    replace = replace or {}
    found = []
    finish_interrupted(out)  # a run killed while its files were renamed into place: finish it first
    for preset in PRESETS:
        folder = out if preset == "paper" else out / preset
        for name in ("evaluation.json", "evaluation_live.json"):
            path = folder / name
            if path in replace:
                found.append((path, replace[path]))
            elif path.is_file():
                try:
                    record = json.loads(path.read_text())
                except (OSError, ValueError):
                    continue
                if record.get("format") == RESULT_FORMAT:
                    found.append((path, record))
    return found


def _mean(metrics: dict[str, Any], key: str, metric: str) -> float | None:
    """A row's mean of one metric, or None when the record does not have it."""
    value = metrics.get(key, {}).get(metric)
    if value is None and metric == "views_over_targets":  # records from before the pooled AV SD
        value = metrics.get(key, {}).get("views_per_target")
    return None if value is None else value["mean"]


def _cell(ours: dict[str, float] | None, paper: float | None, digits: int = 3) -> str:
    if ours is None:
        return "–"
    text = f"{ours['mean']:.{digits}f}"
    if paper is None:
        return text
    return f"{text} / {paper:.{digits}f} ({ours['mean'] - paper:+.{digits}f})"


def _names(record: dict[str, Any]) -> dict[str, str]:
    return {method["key"]: method["name"] for method in record["methods"]}


def _methods(record: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {method["key"]: method for method in record["methods"]}


def _table_one(record: dict[str, Any], strategy: str) -> list[str]:
    metrics = record["metrics"][strategy]
    names = _names(record)
    lines = ["| Method | " + " | ".join(c.label for c in COLUMNS) + " |", "|:--|" + "--:|" * len(COLUMNS)]
    for key in TABLE_ORDER[1]:
        if key not in metrics:
            continue
        paper = PAPER_TABLE_1.get(key, {})
        cells = [_cell(metrics[key].get(c.metric), paper.get(c.metric, (None,))[0]) for c in COLUMNS]
        lines.append(f"| {names[key]} | " + " | ".join(cells) + " |")
    return lines


def _table_two(record: dict[str, Any], strategy: str) -> list[str]:
    metrics = record["metrics"][strategy]
    names = _names(record)
    columns = [c for c in COLUMNS if c.metric in ("accuracy", "recall", "views_over_targets")]
    others = [c for c in COLUMNS if c not in columns]
    lines = ["| Method | " + " | ".join(c.label for c in columns) + " | " + " | ".join(
        f"{c.label} (ours)" for c in others) + " |", "|:--|" + "--:|" * (len(columns) + len(others))]
    for key in TABLE_ORDER[2]:
        if key not in metrics:
            continue
        paper = PAPER_TABLE_2.get(key, {})
        cells = [_cell(metrics[key].get(c.metric), paper.get(c.metric), 2) for c in columns]
        cells += [_cell(metrics[key].get(c.metric), None) for c in others]
        lines.append(f"| {names[key]} | " + " | ".join(cells) + " |")
    return lines


def _classifier_fact(record: dict[str, Any], kind: str) -> str:
    info = (record.get("assets", {}).get("classifiers") or {}).get(kind) or {}
    encoder = info.get("encoder") or {}
    dataset = info.get("dataset") or {}
    text = f"classified by our {kind} model"
    if encoder:
        widths = encoder.get("stage_widths")
        text += f" ({encoder.get('arch', '?')} encoder" + (f" of widths {widths}" if widths else "")
        text += ", trained from scratch"
        if dataset.get("target_count"):
            text += f" on {dataset['target_count']} targets of our simulator"
        text += ")"
    if info.get("test_accuracy") is not None:
        text += f", whose test accuracy averaged over 1..K views is {info['test_accuracy']:.3f}"
    return text


def _policy_fact(record: dict[str, Any], key: str, method: dict[str, Any], metrics: dict[str, Any]) -> str:
    policy = method["policy"]
    views = _mean(metrics, key, "views_over_targets") or float("nan")
    if policy == "single-pass":
        source = str((record.get("assets") or {}).get("single_pass_views") or "")
        if source.startswith("survey-geometry"):
            return ("one view in both; ours is the contact's crop of the survey line's swath (HFB 10 m, at the "
                    "target's across-track range, the swath's resolution; planning.survey_views), as the paper's; "
                    "near nadir and at steep grazing the crops are least like the 3 m / 12 m OID views the "
                    "classifier was trained on (results/performance/survey_views_cpu.md)")
        return ("one view in both; ours is the closest OID leg's view at HFB 3 m and 12 m range standing for the "
                "survey-line image, which the dataset does not hold, so this row is an upper bound for a single pass")
    if policy == "exh":
        return "EXH flies all K = 6 legs in both"
    if policy == "rand1":
        return ("RAND1 draws its count uniformly in 1..K, expected AV 3.5; the paper's Table I RAND rows "
                "(3.62 ± 1.72) agree with that, its Table II RAND1 rows (4.59) cannot come from it")
    if policy == "rand2":
        vqf = _mean(metrics, "gmvatr-avg+vqf", "views_over_targets")
        ref = f" ({vqf:.2f} here)" if vqf is not None else ""
        return (f"RAND2 takes GMVATR + AVG + V-QF's count for each target, so its AV is that row's{ref}, as in the "
                "paper (1.18 for both RAND2 rows)")
    if policy == "imvp":
        return ("IMVP flies until its Bayes posterior reaches 0.85, so its AV ({:.2f}) follows how confident our "
                "heads and CPTs are after each view").format(views)
    if policy.startswith("vqf"):
        kind = policy.removeprefix("vqf-")
        kind_steps = ((record.get("assets", {}).get("policies") or {}).get(kind) or {}).get("environment_steps")
        trained = (f"{kind_steps:,} environment steps" if kind_steps is not None
                   else "an unknown number of steps")
        who = "" if key.startswith(kind) else f" (the {kind} V-QF's choices, classified by {method['classifier']})"
        return (f"V-QF{who} stops when it expects more views not to pay: its AV ({views:.2f}) depends on our "
                f"classifier and on its training ({trained}; the paper: about 3.5 M)")
    return ""


def _time_fact(metrics: dict[str, Any], key: str, record: dict[str, Any]) -> str:
    ours_t = metrics[key]["time_h"]["mean"]
    if "single-pass" in metrics:
        lawnmower = metrics["single-pass"]["time_h"]["mean"]
    else:
        lawnmower = record.get("lawnmower", {}).get("time_h", float("nan"))
    paper = PAPER_TABLE_1.get(key, {}).get("time_h")
    text = (f"the lawnmower alone takes {lawnmower:.3f} h here against the paper's single pass "
            f"{_PAPER_SINGLE_PASS_H:.3f} h")
    if key != "single-pass":
        text += f"; reacquisition adds {ours_t - lawnmower:.3f} h here"
        if paper is not None:
            text += f" against {paper[0] - _PAPER_SINGLE_PASS_H:.3f} h in the paper"
        # Per leg flown, the reacquisition time no longer depends on how many legs a policy flies.
        ours_views = _mean(metrics, key, "views_over_targets")
        paper_views = PAPER_TABLE_1.get(key, {}).get("views_over_targets", (None,))[0]
        if ours_views and paper is not None and paper_views:
            ours_min = 60.0 * (ours_t - lawnmower) / (ours_views * record["target_count"])
            paper_min = 60.0 * (paper[0] - _PAPER_SINGLE_PASS_H) / (paper_views * 16)
            text += f", i.e. {ours_min:.1f} min per leg flown here against {paper_min:.1f} min there"
    return text


def _row_notes(record: dict[str, Any], strategy: str) -> list[str]:
    metrics = record["metrics"][strategy]
    methods = _methods(record)
    lines = []
    for table in (1, 2):
        for key in TABLE_ORDER[table]:
            if key not in metrics or (table == 2 and key in TABLE_ORDER[1]):
                continue
            method = methods[key]
            paper1, paper2 = PAPER_TABLE_1.get(key), PAPER_TABLE_2.get(key)
            deltas = []
            for column in COLUMNS:
                ours = _mean(metrics, key, column.metric)
                paper = paper1[column.metric][0] if paper1 else (paper2 or {}).get(column.metric)
                if paper is None or ours is None:
                    continue
                unit = _UNITS.get(column.metric, "")
                deltas.append(f"{_METRIC_NAMES[column.metric]} {ours:.3f} vs {paper:.3f}{unit} ({ours - paper:+.3f})")
            facts = [_classifier_fact(record, method["classifier"]), _policy_fact(record, key, method, metrics)]
            if paper1:
                facts.append(_time_fact(metrics, key, record))
            if key == "single-pass":
                facts.append("the paper's own row is inconsistent: its CR 0.442 and CE 0.171 imply T = 3.26 h, "
                             "not its 3.871 h")
            lines.append(f"- **{method['name']}**: " + "; ".join(deltas) + ". " +
                         "; ".join(f for f in facts if f) + ".")
    return lines


def _strategy_lines(record: dict[str, Any]) -> list[str]:
    if not {"asr", "sr"} <= set(record["metrics"]):
        return []
    names = _names(record)
    lines = ["", "SR (the whole lawnmower, then a tour reacquiring every contact) beside ASR (Algorithm 1), "
             "same layouts and views:", "", "| Method | T ASR (h) | T SR (h) | SR - ASR (h) |", "|:--|--:|--:|--:|"]
    for key in dict.fromkeys(TABLE_ORDER[1] + TABLE_ORDER[2]):
        if key in record["metrics"]["asr"]:
            asr = record["metrics"]["asr"][key]["time_h"]["mean"]
            sr = record["metrics"]["sr"][key]["time_h"]["mean"]
            lines.append(f"| {names[key]} | {asr:.3f} | {sr:.3f} | {sr - asr:+.3f} |")
    return lines


def _live_lines(replay: dict[str, Any], live: dict[str, Any]) -> list[str]:
    strategy = "asr" if "asr" in live["metrics"] and "asr" in replay["metrics"] else None
    if strategy is None:
        return []
    names = _names(live)
    info = live.get("assets", {}).get("live") or {}
    caveats = []
    if live["survey_count"] < replay["survey_count"]:
        caveats.append("with fewer live surveys the live means are rougher")
    if live["target_count"] != replay["target_count"]:
        caveats.append(f"N differs ({replay['target_count']} vs {live['target_count']}), so times are not comparable")
    if live.get("config") != replay.get("config"):
        caveats.append("the survey configurations differ")
    lines = [
        "", f"### Closed loop: live views beside replayed ones (preset `{live['preset']}`, ASR)", "",
        f"Live: {_count(live['survey_count'], 'survey')} of {live['target_count']} new random targets and terrains, "
        f"every view rendered when the planner asked for it ({info.get('views_rendered', '?')} views, sonar "
        f"{info.get('sonar_summary', '?')}, on {live.get('device')}). Replayed: "
        f"{_count(replay['survey_count'], 'survey')} of {replay['target_count']} test-split targets."
        + (" Caveats: " + "; ".join(caveats) + "." if caveats else ""), "",
        "| Method | Accuracy replay / live | Recall replay / live | AV replay / live | T (h) replay / live |",
        "|:--|--:|--:|--:|--:|",
    ]
    for key in dict.fromkeys(TABLE_ORDER[1] + TABLE_ORDER[2]):
        if key in live["metrics"][strategy] and key in replay["metrics"][strategy]:
            cells = [f"{_mean(replay['metrics'][strategy], key, m):.3f} / "
                     f"{_mean(live['metrics'][strategy], key, m):.3f}"
                     for m in ("accuracy", "recall", "views_over_targets", "time_h")]
            lines.append(f"| {names[key]} | " + " | ".join(cells) + " |")
    return lines


def _findings(record: dict[str, Any], strategy: str) -> list[str]:
    metrics = record["metrics"][strategy]
    names = _names(record)
    rows = [key for key in TABLE_ORDER[1] if key in metrics]
    out = []
    for column in COLUMNS:
        if len(rows) < 2:
            break
        pick = max if column.higher_is_better else min
        if any(_mean(metrics, k, column.metric) is None for k in rows):
            continue
        ours = pick(rows, key=lambda k: _mean(metrics, k, column.metric))
        paper_rows = [k for k in rows if k in PAPER_TABLE_1]
        paper = pick(paper_rows, key=lambda k: PAPER_TABLE_1[k][column.metric][0]) if paper_rows else None
        if ours == paper:
            out.append(f"- best {_METRIC_NAMES[column.metric]} in Table I: {names[ours]}, as in the paper")
        else:
            out.append(f"- best {_METRIC_NAMES[column.metric]} in Table I: {names[ours]} here; in the paper "
                       f"{names.get(paper, paper)}")
    return out


def _common_causes(records: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    record = records[0][1]
    classifiers = record.get("assets", {}).get("classifiers") or {}
    encoder = next((c.get("encoder") for c in classifiers.values() if c.get("encoder")), None) or {}
    dataset = next((c.get("dataset") for c in classifiers.values() if c.get("dataset")), None) or {}
    lines = [
        "## Why our numbers differ from the paper's (every row)", "",
        "1. **The simulator is not theirs.** The paper rendered with a CUDA/OptiX ray tracer, composited onto real "
        "seabed images, with Blender rocks; ours (`sonarsim`) is a Warp ray tracer with procedural Perlin terrain, a "
        "procedural reflectivity texture and procedural rocks. Class difficulty, speckle and shadows differ, so "
        "accuracies are not comparable in absolute terms, only in how the rows rank." +
        (f" Our classifiers were trained on {dataset.get('target_count')} targets x "
         f"{dataset.get('view_count')} views (the paper: 8,000 x 6)." if dataset.get("target_count") else ""),
        "2. **No ImageNet weights.** The paper's encoders were ResNet-50s initialised from ImageNet; those weights "
        "cannot be downloaded here, so every classifier uses a compact ResNet"
        + (f" ({encoder.get('arch')}, stage widths {encoder.get('stage_widths')})" if encoder else "")
        + " trained from scratch, small enough to ship in `assets/`.",
        "3. **Lawnmower conventions and presets.** Survey times are closed-form path length / speed. "
        "`paper` follows the paper's text, `authors-code` the authors' published code (without its double "
        "counts). In `planning.evaluate`'s words:",
    ]
    lines += [f"   - {note}" for note in record.get("comparison_notes", [])]
    lines += [
        "4. **The paper's Single Pass LM row contradicts itself**: CR 0.442 km²/h and CE 0.171 /h both imply "
        "T = 3.26 h, not the 3.871 h of its time column; every other row satisfies CR = HW/T and CE = recall/T.",
        "   Its IMVP row's CR SD (0.312 km²/h) cannot follow from its time SD: 0.125 h around 5.963 h gives "
        "about 1.44 x 0.125 / 5.963² = 0.005 km²/h.",
        "5. **Protocol choices where the paper is silent** (recorded in each `evaluation*.json`):",
    ]
    lines += [f"   - {note}" for note in record.get("notes", [])]
    lines += [
        "6. **Masking and training budget of V-QF.** Our V-QF masks slots already captured (the paper's did not) and "
        "was trained for the number of steps in its sidecar (quoted per row above), against about 3.5 M in the paper.",
        "7. **Recall** is the macro recall (mean over classes of TP_c / (TP_c + FN_c)), which makes the paper's "
        "Table I satisfy CE = recall / T; SDs pool all seeds x surveys (n = seeds x surveys).",
    ]
    return lines


def render_reproduction(out: str | os.PathLike, *, replace: dict[Path, dict[str, Any]] | None = None) -> str:
    """The text of ``REPRODUCTION.md`` for a results folder (see the module docstring); ``replace``
    as for :func:`find_records`."""
    out = Path(out)
    records = find_records(out, replace=replace)
    lines = [
        "# Reproduction of \"Learning Which Side to Scan\": our Tables I and II beside the paper's", "",
        "Generated by `python -m planning evaluate` from the result files listed below; do not edit it, run the "
        "evaluation again. Cells read *ours / paper (ours − paper)*; the paper's Table II gives means only.", "",
    ]
    if not records:
        return "\n".join(lines + ["No result files were found.", ""])
    lines += ["| File | Preset | Views | Strategies | Surveys | Commit | Date | Wall time |",
              "|:--|:--|:--|:--|--:|:--|:--|--:|"]
    for path, record in records:
        lines.append(f"| `{path.relative_to(out).as_posix()}` | {record['preset']} | {record['views']} | "
                     f"{', '.join(record['strategies'])} | {len(record['seeds'])} x {record['surveys_per_seed']} "
                     f"(N = {record['target_count']}) | `{str(record.get('commit'))[:10]}` | {record.get('date_utc', record.get('date'))} | "
                     f"{record.get('wall_time_s', 0):.1f} s |")
    replayed = {record["preset"]: record for _, record in records if record["views"] == "replay"}
    for path, record in records:
        strategy = "asr" if "asr" in record["metrics"] else record["strategies"][0]
        views = "replayed test-split views" if record["views"] == "replay" else "live views rendered on demand"
        lines += ["", f"## Preset `{record['preset']}`, {views}, {strategy.upper()}", "",
                  f"{_count(len(record['seeds']), 'seed')} x {_count(record['surveys_per_seed'], 'survey')} of N = "
                  f"{record['target_count']} targets; `{path.relative_to(out).as_posix()}`.", "",
                  "### Table I", ""]
        lines += _table_one(record, strategy)
        lines += ["", "### Table II", ""]
        lines += _table_two(record, strategy)
        lines += ["", "### Row by row", ""]
        lines += _row_notes(record, strategy)
        findings = _findings(record, strategy)
        if findings:
            lines += ["", "Rankings:", ""] + findings
        lines += _strategy_lines(record)
        if record["views"] == "live" and record["preset"] in replayed:
            lines += _live_lines(replayed[record["preset"]], record)
    lines += [""] + _common_causes(records) + [""]
    return "\n".join(lines)


def write_reproduction(out: str | os.PathLike) -> Path:
    """Regenerates ``out/REPRODUCTION.md`` from the result files under ``out`` (atomically)."""
    return atomic_write_text(Path(out) / "REPRODUCTION.md", render_reproduction(out))
