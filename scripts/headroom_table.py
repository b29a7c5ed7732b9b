"""One Markdown table of several "which side" headroom reports (``python -m learn headroom --json``).

    python scripts/headroom_table.py --run physical=results/headroom/physical.json \
        --run easy=results/headroom/easy.json --stats physical=results/headroom/physical.stats.json \
        --title "..." --out results/headroom/README.md

Every number comes from the JSON files named (headroom reports and, optionally, the store
statistics of ``benchmarks/physics_stats.py``); the table says which commit, device and date made
each. The output is written to a temporary file and renamed (``sonarsim.core.atomic``).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from learn.analysis.headroom import aspect_modulation
from sonarsim.core.atomic import atomic_write_text, check_output_path


def named_path(text: str) -> tuple[str, Path]:
    name, sep, path = text.partition("=")
    if not sep or not name or not path:
        raise argparse.ArgumentTypeError(f"expected NAME=PATH, got {text!r}")
    return name, Path(path)


def named_runs(text: str) -> tuple[str, list[str]]:
    """LABEL=NAME|NAME|... -> (LABEL, [NAME, ...]), the names as written (not paths)."""
    label, sep, names = text.partition("=")
    if not sep or not label or not names:
        raise argparse.ArgumentTypeError(f"expected LABEL=NAME|NAME|..., got {text!r}")
    return label, names.split("|")


def load(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError) as error:
        raise SystemExit(f"error: cannot read {path}: {error}") from None


def fmt(x, digits=3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def contrast(report: dict, key: str) -> str:
    item = report.get("paired", {}).get(key)
    if item is None:
        return "-"
    low, high = item["ci95"]
    return f"{item['mean']:+.3f} [{low:+.3f}, {high:+.3f}]"


def class_accuracy(report: dict) -> dict[str, float]:
    """Single-view accuracy of each class, from the per-aspect table (counts as weights)."""
    table = report.get("single_view_by_aspect", {}).get("by_class", {})
    out = {}
    for name, cell in table.items():
        count = np.asarray(cell["count"], dtype=float)
        accuracy = np.asarray([0.0 if a is None else a for a in cell["accuracy"]])
        out[name] = float((accuracy * count).sum() / count.sum()) if count.sum() else None
    return out


def modulation_lines(runs: list[tuple[str, dict]], classes: list[str]) -> list[str]:
    """How single-view accuracy turns with the aspect (``learn.analysis.headroom.aspect_modulation``)."""
    rows = [(name, aspect_modulation(r["single_view_by_aspect"], r["view_count"]))
            for name, r in runs if r.get("single_view_by_aspect")]
    if not rows:
        return []
    lines = ["", "How single-view accuracy turns with the aspect, per class: its range over the 30-degree bins and "
             "the amplitude of its 180-degree harmonic (range / harmonic); and the aspect-table gain: the best of "
             "the other views' bin accuracies minus their mean, averaged over first views, which is what "
             "choosing the side would be worth if a view's correctness depended on class and aspect alone, beside "
             "the same gain for accuracies that do not depend on the aspect (binomial noise in bins of these counts): "
             "a best of five noisy bins gains something even then. The last two columns are the same what-if for "
             "six headings spread over half a turn (30 degrees apart) rather than a whole one, read off the same "
             "table: to headings 60 degrees apart a shape that looks the same after a half turn shows only three "
             "aspects, the view 180 degrees round repeating the first.", "",
             "| run | " + " | ".join(classes) + " | aspect-table gain | noise alone | half-turn headings | noise alone |",
             "| --- |" + " ---: |" * (len(classes) + 4)]
    for name, m in rows:
        cells = ["-" if m.get(c) is None else f"{m[c]['range']:.2f} / {fmt(m[c]['second_harmonic'])}" for c in classes]
        gains = [fmt(m["all"].get(key)) for key in ("choice_gain", "null_gain", "half_turn_gain", "half_turn_null_gain")]
        lines.append(f"| {name} | " + " | ".join(cells + gains) + " |")
    return lines


SPREAD_COLUMNS = (("1 view", lambda r: r["single_view_accuracy"]), ("6 views", lambda r: r["all_view_accuracy"]),
                  ("oracle - random", lambda r: r["paired"]["oracle_minus_random"]["mean"]),
                  ("pose-aware - fixed (cv)", lambda r: r["paired"]["pose_aware_minus_best_fixed_offset_cv"]["mean"]),
                  ("class + pose - fixed (cv)",
                   lambda r: r["paired"]["class_pose_aware_minus_best_fixed_offset_cv"]["mean"]))
"""The columns of the spread table: name, and the number read off one headroom report."""


def spread_lines(runs: list[tuple[str, dict]], groups: list[tuple[str, list[str]]] | None) -> list[str]:
    """Mean +- SD (population, over the group's runs: training seeds) of a few headroom numbers."""
    if not groups:
        return []
    by_name = dict(runs)
    lines = ["", "Over training seeds: mean +- SD (population SD over the runs named, each a classifier trained with "
             "another seed and scored on the same episodes). A difference between two runs smaller than the SD is "
             "no difference.", "", "| runs | seeds | " + " | ".join(name for name, _ in SPREAD_COLUMNS) + " |",
             "| --- | ---: |" + " ---: |" * len(SPREAD_COLUMNS)]
    for label, names in groups:
        missing = [name for name in names if name not in by_name]
        if missing:
            raise SystemExit(f"error: --spread {label}: no --run named {missing[0]!r}")
        cells = []
        for column, read in SPREAD_COLUMNS:
            values = np.asarray([read(by_name[name]) for name in names], dtype=float)
            sign = "+" if " - " in column else ""  # differences carry their sign
            cells.append(f"{values.mean():{sign}.3f} +- {values.std():.3f}")
        lines.append(f"| {label} | {len(names)} | " + " | ".join(cells) + " |")
    return lines


def stats_lines(stats: dict[str, dict]) -> list[str]:
    """The store statistics' tables: SNR and contrast, then the SNR spread between and within targets by class."""
    if not stats:
        return []
    lines = ["", "Store statistics (`benchmarks/physics_stats.py`): the target highlight's SNR (median lit pixel) "
             "and the shadow/seabed contrast, over every view.", "",
             "| run | views | highlight SNR p5 / p50 / p95 [dB] | 5-95% spread [dB] | contrast p5 [dB] | views with contrast >= 6 dB |",
             "| --- | ---: | ---: | ---: | ---: | ---: |"]
    for name, s in stats.items():
        snr, con = s["highlight_snr_db"], s["contrast_db"]
        lines.append(f"| {name} | {s['views']} | {snr['p5']:.1f} / {snr['p50']:.1f} / {snr['p95']:.1f} | "
                     f"{snr['spread_5_95']:.1f} | {con['p5']:.1f} | {100 * s['contrast_ok_share']:.1f}% |")
    decomposed = {name: s for name, s in stats.items() if s.get("highlight_snr_decomposition", {}).get("targets")}
    if not decomposed:
        return lines
    classes = list(next(iter(decomposed.values()))["by_class"])
    lines += ["", "The highlight SNR's 5-95% spread [dB] split in two, as between / within: between targets (the spread "
              "of each target's mean over its views: material, size, burial, seabed) and within a target (each "
              "view's deviation from its target's mean: aspect, the pass's motion, speckle).", "",
              "| run | all | " + " | ".join(classes) + " |", "| --- | ---: |" + " ---: |" * len(classes)]

    def pair(d: dict) -> str:
        if not d.get("targets"):
            return "-"
        return f"{d['between_target_spread_5_95']:.1f} / {d['within_target_spread_5_95']:.1f}"

    for name, s in decomposed.items():
        cells = [pair(s["by_class"][c].get("highlight_snr_decomposition", {})) for c in classes]
        lines.append(f"| {name} | {pair(s['highlight_snr_decomposition'])} | " + " | ".join(cells) + " |")
    return lines


def markdown(runs: list[tuple[str, dict]], stats: dict[str, dict], title: str,
             groups: list[tuple[str, list[str]]] | None = None) -> str:
    lines = [f"# {title}", "", "Made by `python scripts/headroom_table.py` from the headroom reports of "
             "`python -m learn headroom` (and the store statistics of `benchmarks/physics_stats.py`). "
             "Over the episodes whose first view is wrong: accuracy after one more view chosen at random, "
             "by the best fixed offset (picked on the same split), by the cross-validated probe on the first "
             "view's features, and by the label oracle. Differences are paired on the same episodes, with "
             "a bootstrap 95% interval over targets.", "",
             "| run | split | targets | 1 view | 6 views | first view wrong | random | best fixed (deg) | probe | oracle "
             "| probe - random | probe - best fixed | oracle - random |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for name, r in runs:
        best = f"{fmt(r.get('best_fixed_offset'))} ({r.get('best_fixed_offset_deg', 0):g})"
        lines.append(f"| {name} | {r.get('split')} | {r['target_count']} | {fmt(r['single_view_accuracy'])} | "
                     f"{fmt(r['all_view_accuracy'])} | {r['first_view_wrong_episodes']} | {fmt(r.get('random'))} | {best} | "
                     f"{fmt(r.get('probe'))} | {fmt(r.get('oracle'))} | {contrast(r, 'probe_minus_random')} | "
                     f"{contrast(r, 'probe_minus_best_fixed_offset')} | {contrast(r, 'oracle_minus_random')} |")
    if any(r.get("best_fixed_offset_cv") is not None for _, r in runs):
        lines += ["", "Cross-validated choosers (folds by target, each fold scored by a rule fitted on the others): the "
                  "best fixed offset, the probe, the kNN on the first view's features and posterior, the best of these "
                  "label-free choosers (a lower bound on what a chooser that sees only the first view can reach, not "
                  "a ceiling), the pose-aware chooser (knows the first view's true aspect bin, not the class), and the "
                  "class-and-pose-aware bound (knows the label too; each key's rate shrunk towards its class's, and "
                  "marked * where its keys had too few episodes to read it). Pose-aware minus fixed "
                  "is how much knowing the pose is worth; probe minus fixed, how much the first view's features give; "
                  "class-and-pose-aware minus fixed, how much of the oracle's gain is structure (this class at this "
                  "aspect is best seen from there) rather than the luck of one view.", "",
                  "| run | best fixed (cv) | probe | kNN | best label-free (lower bound) | pose-aware "
                  "| class + pose (knows label) | probe - fixed (cv) | best label-free - fixed (cv) "
                  "| pose-aware - fixed (cv) | class + pose - fixed (cv) |",
                  "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
        for name, r in runs:
            starved = "*" if (r.get("class_pose") or {}).get("enough_episodes") is False else ""
            best = (f"{fmt(r.get('best_label_free'))} ({r['best_label_free_chooser']})"
                    if r.get("best_label_free_chooser") else "-")
            lines.append(f"| {name} | {fmt(r.get('best_fixed_offset_cv'))} | {fmt(r.get('probe'))} | "
                         f"{fmt(r.get('knn'))} | {best} | "
                         f"{fmt(r.get('pose_aware'))} | {fmt(r.get('class_pose_aware'))}{starved} | "
                         f"{contrast(r, 'probe_minus_best_fixed_offset_cv')} | "
                         f"{contrast(r, 'best_label_free_minus_best_fixed_offset_cv')} | "
                         f"{contrast(r, 'pose_aware_minus_best_fixed_offset_cv')} | "
                         f"{contrast(r, 'class_pose_aware_minus_best_fixed_offset_cv')} |")
    classes = list(dict.fromkeys(c for _, r in runs for c in class_accuracy(r)))  # first seen first
    lines += ["", "Single-view accuracy by class:", "", "| run | " + " | ".join(classes) + " |",
              "| --- |" + " ---: |" * len(classes)]
    for name, r in runs:
        per_class = class_accuracy(r)
        lines.append(f"| {name} | " + " | ".join(fmt(per_class.get(c)) for c in classes) + " |")
    lines += modulation_lines(runs, classes)
    lines += spread_lines(runs, groups)
    lines += stats_lines(stats)
    lines += ["", "Provenance:", ""]
    for name, r in runs:
        lines.append(f"- {name}: device {r.get('device')}, commit `{str(r.get('commit'))[:7]}`"
                     f"{' (dirty)' if r.get('dirty') else ''}, {r.get('date_utc')}, checkpoint sha256 "
                     f"`{str(r.get('checkpoint_sha256'))[:12]}`, "
                     + (f"feature table `{r['features']}`" if r.get("features") else f"data `{r.get('data')}`"))
    for name, s in stats.items():
        lines.append(f"- {name} statistics: commit `{str(s.get('commit'))[:7]}`, {s.get('date_utc')}, "
                     f"store seed {s.get('config', {}).get('seed')}")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--run", type=named_path, action="append", required=True, metavar="NAME=JSON",
                   help="a headroom report (repeat for each run, in table order)")
    p.add_argument("--stats", type=named_path, action="append", default=[], metavar="NAME=JSON",
                   help="store statistics of benchmarks/physics_stats.py (optional, repeatable)")
    p.add_argument("--spread", type=named_runs, action="append", default=[], metavar="LABEL=NAME|NAME|...",
                   help="runs (by their --run names, separated by '|') to give as mean +- SD over training seeds")
    p.add_argument("--title", default="Which side: headroom reports", help="heading of the Markdown file")
    p.add_argument("--out", type=Path, required=True, help="Markdown file to write")
    args = p.parse_args(argv)
    runs = [(name, load(path)) for name, path in args.run]
    for name, r in runs:
        if "first_view_wrong_episodes" not in r:
            raise SystemExit(f"error: {name}: not a headroom report (no first_view_wrong_episodes)")
    stats = {name: load(path) for name, path in args.stats}
    check_output_path(args.out, what="--out")
    atomic_write_text(args.out, markdown(runs, stats, args.title, args.spread))
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
