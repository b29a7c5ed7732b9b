"""The dataset's difficulty check on the real classifiers: is one view ambiguous, are six informative?

    python benchmarks/difficulty_check.py            # reads results/reproduction/learning.json and results/reproduction/evaluation.json
    python benchmarks/difficulty_check.py --learning RUN/learning.json \
        --evaluation RUN/evaluation.json --out results/performance/difficulty_gpu_RUN

The dataset issue asks for single-view test accuracy near the paper's (0.6 to 0.8) and at least 0.9
with all six views. This reads what ``python -m learn report`` and ``python -m planning evaluate``
wrote for the trained classifiers (mean over training seeds, every view of every test target alone,
then all six) and the single-pass row of the survey table (the SV classifier on the closest OID leg's
view, the paper's 0.628), and checks both targets.

It also bounds the paper's own single-view accuracy from its Table II. A policy's first view is
given; a target classified after one view used one view, any other at least two, so with average
views AV at least a fraction 2 - AV of the targets stopped after one view. Their accuracy is then
at least (acc - (AV - 1)) / (2 - AV), and over all targets the classifier's single-view accuracy on
the first view is at least acc - (AV - 1): the accuracy that the targets with more views could have
added at most. Writes ``results/performance/difficulty_gpu.md`` and ``.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sonarsim.core.atomic import atomic_write_text, written_together
from sonarsim.core.provenance import provenance_record

ROOT = Path(__file__).resolve().parent.parent
SINGLE_VIEW_BAND = (0.6, 0.8)
"""The dataset issue's target for single-view test accuracy (the paper's single pass: 0.628)."""
ALL_VIEWS_FLOOR = 0.9
"""The dataset issue's target for six views."""
MODEL_NAMES = {"gmvatr-avg": "GMVATR + AVG", "gmvatr": "GMVATR (no AVG)", "view-gcn": "View-GCN",
               "sv": "SV + MEAN", "imvp": "IMVP classifier"}


def first_view_bound(accuracy: float, average_views: float) -> tuple[float, float]:
    """(bound over all targets, bound over the targets that stopped after one view).

    Args:
        accuracy: a policy's accuracy whose first view is given.
        average_views: its average views per target, in [1, 2].
    """
    if not 1.0 <= average_views <= 2.0:
        raise ValueError(f"the bound needs 1 <= average views <= 2 (got {average_views})")
    extra = average_views - 1.0
    single = 2.0 - average_views
    return accuracy - extra, (accuracy - extra) / single


def load_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise SystemExit(f"error: cannot read {path} ({exc}); run `python -m learn report` and "
                         "`python -m planning evaluate` first") from None


def classifier_rows(learning: dict) -> list[dict]:
    """Each classifier's accuracy with one and six views, and whether each meets its target."""
    rows = []
    for kind, name in MODEL_NAMES.items():
        record = learning["classifiers"].get(kind)
        if record is None:
            continue
        one, six = record["accuracy"]["1"], record["accuracy"]["6"]
        rows.append({"model": kind, "name": name, "one_view": one, "six_views": six,
                     "one_view_in_band": SINGLE_VIEW_BAND[0] <= one["mean"] <= SINGLE_VIEW_BAND[1],
                     "six_views_ok": six["mean"] >= ALL_VIEWS_FLOOR})
    return rows


def paper_bounds(learning: dict) -> list[dict]:
    """Lower bounds on the paper's single-view accuracy from its Table II rows with few views."""
    bounds = []
    for kind, policies in learning["policies"].items():
        for policy in ("rand2", "v-qf"):
            paper = policies["paper"][policy]
            if paper["average_views"] > 2.0:  # too many views for the bound to say anything
                continue
            over_all, over_stopped = first_view_bound(paper["accuracy"], paper["average_views"])
            bounds.append({"classifier": kind, "policy": policy, "paper_accuracy": paper["accuracy"],
                           "paper_average_views": paper["average_views"], "single_view_at_least": over_all,
                           "stopped_targets_at_least": over_stopped})
    return bounds


def calibration_verdict(rows: list[dict]) -> str:
    """One line: calibrated, or what is outside its target."""
    band_ok = all(r["one_view_in_band"] for r in rows)
    six_ok = all(r["six_views_ok"] for r in rows)
    if band_ok and six_ok:
        return "calibrated: every classifier's single view is in the band and six views reach 0.9"
    problems = []
    if not band_ok:
        outside = [r["name"] for r in rows if not r["one_view_in_band"]]
        easier = all(r["one_view"]["mean"] > SINGLE_VIEW_BAND[1] for r in rows if not r["one_view_in_band"])
        problems.append(f"single views {'above' if easier else 'outside'} the band for {', '.join(outside)}")
    if not six_ok:
        problems.append("six views below 0.9 for " + ", ".join(r["name"] for r in rows if not r["six_views_ok"]))
    return "not calibrated: " + "; ".join(problems)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--learning", type=Path, default=ROOT / "results" / "reproduction" / "learning.json", help="learn report's JSON")
    p.add_argument("--evaluation", type=Path, default=ROOT / "results" / "reproduction" / "evaluation.json", help="planning evaluate's JSON")
    p.add_argument("--out", type=Path, default=ROOT / "results" / "performance" / "difficulty_gpu", help="output stem (.md, .json)")
    args = p.parse_args(argv)
    learning, evaluation = load_json(args.learning), load_json(args.evaluation)

    rows, bounds = classifier_rows(learning), paper_bounds(learning)
    single_pass = evaluation["metrics"]["asr"]["single-pass"]["accuracy"]
    paper_single_pass = evaluation["paper"]["table1"]["single-pass"]["accuracy"]["mean"]

    provenance = provenance_record(device=None, argv=sys.argv)
    date = provenance["date_utc"]
    devices = ", ".join(learning.get("devices", [])) or "?"
    commits = ", ".join(c[:7] for c in learning.get("commits", [])) or "?"
    def shown(path: Path) -> str:
        return str(path.resolve().relative_to(ROOT)) if path.resolve().is_relative_to(ROOT) else str(path)

    command = "python benchmarks/difficulty_check.py" + "".join(
        f" --{name} {shown(path)}" for name, path in (("learning", args.learning), ("evaluation", args.evaluation),
                                                      ("out", args.out)) if path != p.get_default(name))
    ranges = sorted({json.dumps({k: d.get(k) for k in ("scene", "noise_level")}) for d in learning.get("datasets", [])})
    lines = [f"## Difficulty check on the trained classifiers ({shown(args.learning)})", "",
             f"`{command}` on {date}, from `{shown(args.learning)}` (models trained on "
             f"{devices}, commit {commits}, seeds {', '.join(map(str, learning['seeds']))}) and `{shown(args.evaluation)}`. "
             f"Targets of the dataset issue: one view in {SINGLE_VIEW_BAND[0]} to {SINGLE_VIEW_BAND[1]}, six views at least "
             f"{ALL_VIEWS_FLOOR}.", "",
             "Dataset ranges (`sonarsim.SceneRanges` and the noise level; null: a store made before they were recorded): "
             + "; ".join(f"`{r}`" for r in ranges) + ".", "",
             "| classifier | 1 view | 6 views | 1 view in the band | 6 views >= 0.9 |", "| --- | ---: | ---: | :---: | :---: |"]
    for row in rows:
        lines.append(f"| {row['name']} | {row['one_view']['mean']:.3f} ± {row['one_view']['sd']:.3f} | "
                     f"{row['six_views']['mean']:.3f} ± {row['six_views']['sd']:.3f} | "
                     f"{'yes' if row['one_view_in_band'] else 'no'} | {'yes' if row['six_views_ok'] else 'no'} |")
    lines += ["", f"Single Pass LM in the survey table (SV on the closest OID leg's view): {single_pass['mean']:.3f} ± "
              f"{single_pass['sd']:.3f}; the paper's {paper_single_pass}.", "",
              "The paper's own single-view accuracy, bounded from its Table II (first view given; see the script's docstring):", "",
              "| classifier | policy | paper accuracy | paper AV | single view at least | targets stopped after one view at least |",
              "| --- | --- | ---: | ---: | ---: | ---: |"]
    for b in bounds:
        lines.append(f"| {MODEL_NAMES[b['classifier']]} | {b['policy'].upper()} | {b['paper_accuracy']:.2f} | "
                     f"{b['paper_average_views']:.2f} | {b['single_view_at_least']:.2f} | {b['stopped_targets_at_least']:.2f} |")
    band_ok = all(r["one_view_in_band"] for r in rows)
    six_ok = all(r["six_views_ok"] for r in rows)
    verdict = calibration_verdict(rows)
    lines += ["", f"Verdict: {verdict}.", ""]
    text = "\n".join(lines)
    with written_together(args.out.with_suffix(".md"), args.out.with_suffix(".json")) as (md, js):
        atomic_write_text(md, text)
        atomic_write_text(js, json.dumps(
            {**provenance, "rows": rows, "single_pass": single_pass, "paper_single_pass": paper_single_pass,
             "paper_bounds": bounds, "calibrated": band_ok and six_ok, "band": SINGLE_VIEW_BAND,
             "six_view_floor": ALL_VIEWS_FLOOR, "sources": [str(args.learning), str(args.evaluation)]}, indent=1))
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
