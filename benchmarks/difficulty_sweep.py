"""Calibrate the dataset's difficulty: candidate randomisation ranges, each judged by real classifiers.

    python benchmarks/difficulty_sweep.py --out /tmp/sweep --targets 2500 --device cuda --only base light mild all
    python benchmarks/difficulty_sweep.py --out /tmp/sweep --targets 30 --device cpu --epochs 1 --only base
    python benchmarks/difficulty_sweep.py --out /tmp/sweep --only light-noisy --collect --md table.md

For every candidate (a name and the `sonarsim dataset` flags that make it) this renders a store,
trains the single-view classifier (SV) and GMVATR + AVG on it, all candidates' trainings at once
on one device with a time limit each, evaluates both on the test split and reads their accuracy
with one view and with all six. The dataset issue asks for one view near the paper's 0.6 to 0.8 and
six views at 0.9 or more. Writes ``OUT/sweep.json`` and, with ``--md``, a Markdown table (device,
commit, date). Stores stay under OUT (they are large); nothing is deleted.

``--collect`` renders and trains nothing: it tabulates the runs already under OUT (each
``OUT/NAME/`` with ``store/`` and, per model, the checkpoint's ``.json`` sidecar and
``.test.json``), for example a run made step by step with the same CLIs, or one whose
evaluation finished before the job was stopped. Either way each row first checks that the
store's recorded ranges are the candidate's, and the table names the training settings that
the checkpoints record (batch, epochs run, device) rather than what was asked for.

Small stores need many epochs: 1,750 training targets are 28 optimizer steps an epoch, and 15
epochs left SV at the majority class on every candidate. A row whose accuracy is within 0.02 of
the test split's majority-class share is marked as not learned: its number says nothing about the
data. Timing on one H200, 2,500-target stores: 4 candidates x 2 models at once take about 6 s an
epoch for GMVATR + AVG and 4 s for SV; 8 candidates at once, about twice that.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path

from sonarsim.core.atomic import atomic_write_text, written_together
from sonarsim.core.provenance import provenance_record

SINGLE_VIEW_BAND = (0.6, 0.8)
NOT_LEARNED_MARGIN = 0.02
"""Accuracy this close to the majority-class share means the classifier learned nothing."""
ALL_VIEWS_FLOOR = 0.9
MODELS = ("sv", "gmvatr-avg")
BASE_FLAGS = ["--difficulty", "easy"]
"""Every candidate's flags apply on top of the easy ranges (SceneRanges()'s defaults)."""
CANDIDATES = {
    # name: flags of `python -m sonarsim dataset`, after BASE_FLAGS. The single knobs show what makes single views
    # easy; light < mild < all < strong is a ladder of every knob at once, to land inside the band.
    # (Full retraining on mild: GMVATR + AVG 0.71 with one view but 0.85 with six; results/difficulty-mild/ at commit 09f5cb4.)
    "base": "",
    "sizes": "--size-spread 1.6",
    "pose": "--tilt-scale 3 --burial 0 0.7",
    "clutter": "--terrain-amplitude-scale 3 --mu-jitter 0.3 2.0",
    "noise": "--noise-level 0.01",
    "light": "--size-spread 1.15 --tilt-scale 1.5 --burial 0 0.48 --terrain-amplitude-scale 1.5 --mu-jitter 0.45 1.6 --noise-level 0.004",
    "mild": "--size-spread 1.3 --tilt-scale 2 --burial 0 0.55 --terrain-amplitude-scale 2 --mu-jitter 0.4 1.75 --noise-level 0.006",
    "all": "--size-spread 1.6 --tilt-scale 3 --burial 0 0.7 --terrain-amplitude-scale 3 --mu-jitter 0.3 2.0 --noise-level 0.01",
    "strong": "--size-spread 1.8 --tilt-scale 3 --burial 0 0.8 --terrain-amplitude-scale 4 --mu-jitter 0.25 2.5 --noise-level 0.02",
    # Noise is the one knob drawn afresh for every view: it hides the acoustic shadow of one view
    # (at 0.03 the seabed is about twice the shadow's level, against nine times at the default)
    # while six views together still show it. The target's own draws (size, pose, burial, seabed,
    # reflectivity) are shared by its views, so no number of views undoes them.
    "mild-noisy": "--size-spread 1.3 --tilt-scale 2 --burial 0 0.55 --terrain-amplitude-scale 2 --mu-jitter 0.4 1.75 --noise-level 0.02",
    "light-noisy": "--size-spread 1.15 --tilt-scale 1.5 --burial 0 0.48 --terrain-amplitude-scale 1.5 --mu-jitter 0.45 1.6 --noise-level 0.03",
    "light-noisier": "--size-spread 1.15 --tilt-scale 1.5 --burial 0 0.48 --terrain-amplitude-scale 1.5 --mu-jitter 0.45 1.6 --noise-level 0.045",
    "mild-noisier": "--size-spread 1.3 --tilt-scale 2 --burial 0 0.55 --terrain-amplitude-scale 2 --mu-jitter 0.4 1.75 --noise-level 0.03",
    "noisy": "--noise-level 0.04",
    # Per-view signal-to-noise ratio: each view's noise level drawn log-uniformly (--view-noise),
    # so some passes of a target are too noisy to tell its class while others are clear. At a
    # noise level of 1 the highlight (about 1 where a face looks at the sonar) is barely above
    # the noise; the ranges' upper ends set the share of such views.
    "snr-3": "--view-noise 0.002 3",
    "snr-10": "--view-noise 0.002 10",
    "light-snr-3": "--size-spread 1.15 --tilt-scale 1.5 --burial 0 0.48 --terrain-amplitude-scale 1.5 --mu-jitter 0.45 1.6 --view-noise 0.004 3",
    "light-snr-10": "--size-spread 1.15 --tilt-scale 1.5 --burial 0 0.48 --terrain-amplitude-scale 1.5 --mu-jitter 0.45 1.6 --view-noise 0.004 10",
    # light-snr-10 became the calibrated preset (sonarsim.world.scene.DIFFICULTIES).
    "calibrated": "--difficulty calibrated",
}


def candidate_flags(name: str) -> list[str]:
    """The `sonarsim dataset` arguments of a candidate (a later --difficulty replaces the base's)."""
    return [*BASE_FLAGS, *shlex.split(CANDIDATES[name])]


def run(command: list[str], log: Path, env: dict) -> subprocess.Popen:
    log.parent.mkdir(parents=True, exist_ok=True)
    return subprocess.Popen(command, stdout=log.open("w"), stderr=subprocess.STDOUT, env=env)


def read_store(name: str, store: Path) -> dict:
    """The store's target count and its test split's majority-class share (what a classifier that
    learned nothing scores); refuses a store whose recorded scene ranges or sonar settings are not
    the candidate's flags."""
    import numpy as np
    from sonarsim.dataset.zarr_v3 import open_v3_group

    from sonarsim.cli import build_parser, dataset_config_from_args
    from sonarsim import DatasetConfig

    root = open_v3_group(store, mode="r")
    recorded = DatasetConfig.from_dict(dict(root.attrs["config"]))
    asked = dataset_config_from_args(build_parser().parse_args(["dataset", "--out", str(store), *candidate_flags(name)]))
    if (recorded.scene, recorded.sonar) != (asked.scene, asked.sonar):
        raise SystemExit(f"error: {store} was not made with the flags of candidate {name!r} "
                         f"(it records scene ranges: {recorded.scene.describe()}, noise level {recorded.sonar.noise_level:g})")
    classes = np.asarray(root["classes"][:])
    test = classes[np.asarray(root["split"][:]) == 2]
    return {"targets": int(len(classes)), "majority_share": float(np.bincount(test).max() / len(test))}


def training_record(sidecar: Path) -> dict:
    """What the checkpoint's sidecar says of its training (not what the sweep asked for)."""
    meta = json.loads(sidecar.read_text())
    config = meta["training_config"]
    return {"batch_size": config["batch_size"], "epochs": meta["epochs"], "epochs_run": meta["epochs_run"],
            "best_epoch": meta["best_epoch"], "time_limit_s": config.get("time_limit_s"), "device": meta["device"],
            "encoder_blocks": config["model"]["encoder"].get("stage_blocks"), "training_s": meta.get("training_seconds")}


def commits(rows: list[dict]) -> str:
    """'commit abc1234' or, when the rows were evaluated at several commits, each with its candidates."""
    by_commit: dict[str, list[str]] = {}
    for row in rows:
        for model in MODELS:
            names = by_commit.setdefault(row[model]["commit"][:7], [])
            if row["candidate"] not in names:
                names.append(row["candidate"])
    if len(by_commit) == 1:
        return f"commit `{next(iter(by_commit))}`"
    return "commits " + ", ".join(f"`{c}` ({', '.join(names)})" for c, names in by_commit.items())


def wait_all(processes: dict[str, subprocess.Popen], what: str) -> None:
    failed = [name for name, p in processes.items() if p.wait() != 0]
    if failed:
        raise SystemExit(f"error: {what} failed for {', '.join(failed)} (see the logs under --out)")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--out", type=Path, required=True, help="folder for the stores, checkpoints and logs")
    p.add_argument("--targets", type=int, default=3000, help="targets per candidate store")
    p.add_argument("--device", default="cuda", help="device of rendering, training and evaluation")
    p.add_argument("--epochs", type=int, default=80, help="training epochs (the time limit usually stops them first)")
    p.add_argument("--time-limit", type=float, default=200.0, help="seconds per training run (all run at once)")
    p.add_argument("--train-args", default="--encoder-blocks 1,1,1,1", help="extra `learn train` flags")
    p.add_argument("--only", nargs="+", default=None, choices=sorted(CANDIDATES), help="run these candidates only")
    p.add_argument("--md", type=Path, default=None, help="write the Markdown table here")
    p.add_argument("--collect", action="store_true",
                   help="render and train nothing: tabulate the runs already under --out (see the module docstring)")
    args = p.parse_args(argv)
    if args.targets < 10:
        raise SystemExit("error: --targets must be >= 10 (every split needs targets)")
    names = args.only or list(CANDIDATES)
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    py = sys.executable
    t0 = time.time()

    stores = {name: args.out / name / "store" for name in names}
    if args.collect:
        return tabulate(args, names, stores, {"render_s": None, "train_s": None, "wall_s": None, "collected": True})
    for name in names:  # one at a time: each launch fills the device
        store = stores[name]
        command = [py, "-m", "sonarsim", "dataset", "--out", str(store), "--targets", str(args.targets), "--views", "6",
                   "--seed", "0", "--device", args.device, "--no-progress", *candidate_flags(name)]
        wait_all({name: run(command, args.out / name / "dataset.log", env)}, "the dataset")
    render_s = time.time() - t0

    trainings = {}
    for name in names:
        for model in MODELS:
            command = [py, "-m", "learn", "train", "--model", model, "--data", str(stores[name]),
                       "--out", str(args.out / name / f"{model}.pt"), "--epochs", str(args.epochs), "--device", args.device,
                       "--seed", "0", "--no-progress", "--time-limit", str(args.time_limit), *shlex.split(args.train_args)]
            trainings[f"{name}/{model}"] = run(command, args.out / name / f"{model}.train.log", env)
    wait_all(trainings, "training")
    train_s = time.time() - t0 - render_s

    evaluations = {}
    for name in names:
        for model in MODELS:
            command = [py, "-m", "learn", "evaluate", "--checkpoint", str(args.out / name / f"{model}.pt"),
                       "--data", str(stores[name]), "--split", "test", "--device", args.device,
                       "--json", str(args.out / name / f"{model}.test.json")]
            evaluations[f"{name}/{model}"] = run(command, args.out / name / f"{model}.test.log", env)
    wait_all(evaluations, "evaluation")
    return tabulate(args, names, stores, {"render_s": round(render_s, 1), "train_s": round(train_s, 1),
                                          "wall_s": round(time.time() - t0, 1), "collected": False})


def tabulate(args, names: list[str], stores: dict[str, Path], timing: dict) -> int:
    """Read every candidate's test results; write OUT/sweep.json and the Markdown table."""
    rows = []
    for name in names:
        for path in [stores[name]] + [args.out / name / f"{m}{ext}" for m in MODELS for ext in (".json", ".test.json")]:
            if not path.exists():
                raise SystemExit(f"error: {path} is missing: run the sweep for {name!r} without --collect first")
        row = {"candidate": name, "flags": CANDIDATES[name], **read_store(name, stores[name])}
        for model in MODELS:
            record = json.loads((args.out / name / f"{model}.test.json").read_text())
            views = sorted(record["metrics"], key=int)
            all_views = record["metrics"][views[-1]]["accuracy"]
            row[model] = {"one_view": record["metrics"]["1"]["accuracy"], "all_views": all_views,
                          "learned": all_views > row["majority_share"] + NOT_LEARNED_MARGIN,
                          "device": record["device"], "commit": record["commit"],
                          "training": training_record(args.out / name / f"{model}.json")}
        row["calibrated"] = all(row[m]["learned"] and SINGLE_VIEW_BAND[0] <= row[m]["one_view"] <= SINGLE_VIEW_BAND[1]
                                for m in MODELS) and row["gmvatr-avg"]["all_views"] >= ALL_VIEWS_FLOOR
        rows.append(row)
    targets = {row["candidate"]: row["targets"] for row in rows}
    asked = {} if timing["collected"] else {"epochs": args.epochs, "time_limit_s": args.time_limit, "train_args": args.train_args}
    record = {"targets": targets, **asked, **timing,
              **provenance_record(device=None, argv=sys.argv), "rows": rows}

    first = rows[0][MODELS[0]]
    how = ("tabulated with `--collect` from runs already under --out" if timing["collected"] else
           f"`python benchmarks/difficulty_sweep.py --targets {args.targets} --epochs {args.epochs} --time-limit {args.time_limit:g} "
           f"--device {args.device} --train-args '{args.train_args}'`, all trainings at once")
    lines = ["## Difficulty sweep: candidate ranges judged by the trained classifiers", "",
             f"{how}; evaluated on {first['device']}, {commits(rows)}, {record['date_utc']}. Each store: targets x 6 views "
             f"(seed 0, 70/10/20 split); SV and GMVATR + AVG trained as their checkpoints record (last column). "
             f"Target: one view in {SINGLE_VIEW_BAND[0]} to {SINGLE_VIEW_BAND[1]}, six views at least {ALL_VIEWS_FLOOR}.", "",
             "| candidate | `sonarsim dataset` flags (after `--difficulty easy`) | targets | SV, 1 view | SV + MEAN, 6 views | GMVATR + AVG, 1 view | "
             "GMVATR + AVG, 6 views | in band | training (SV; GMVATR + AVG) |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: | :---: | --- |"]

    def trained(row: dict) -> str:
        parts = []
        for model in MODELS:
            t = row[model]["training"]
            parts.append(f"{t['device']}, blocks {','.join(map(str, t['encoder_blocks']))}, batch {t['batch_size']}, "
                         f"{t['epochs_run']} of {t['epochs']} epochs")
        return "; ".join(parts)

    def cell(row: dict, model: str, key: str) -> str:
        return f"{row[model][key]:.3f}" + ("" if row[model]["learned"] else " (not learned)")

    for row in rows:
        lines.append(f"| {row['candidate']} | `{row['flags'] or '(none: the easy ranges)'}` | {row['targets']} | {cell(row, 'sv', 'one_view')} | "
                     f"{cell(row, 'sv', 'all_views')} | {cell(row, 'gmvatr-avg', 'one_view')} | {cell(row, 'gmvatr-avg', 'all_views')} | "
                     f"{'yes' if row['calibrated'] else 'no'} | {trained(row)} |")
    if not all(row[m]["learned"] for row in rows for m in MODELS):
        lines += ["", f"(not learned): accuracy within {NOT_LEARNED_MARGIN} of the majority class's share of the test "
                  "split; raise --epochs or --time-limit."]
    text = "\n".join(lines) + "\n"
    print(text)
    with written_together(args.out / "sweep.json", args.md) as (js, md):  # the record and its table together
        atomic_write_text(js, json.dumps(record, indent=1))
        if md:
            atomic_write_text(md, text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
