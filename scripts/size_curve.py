"""Accuracy against training-set size: one classifier trained on seeded, nested subsets of the train
split (``learn train --train-targets N``), each evaluated on the validation split, gathered into one
JSON (single-view and all-view accuracy against N).

    python scripts/size_curve.py --data STORE --out RUN/size-curve --sizes 500 1000 2000 all \\
        --model gmvatr-avg --device cuda --jobs 4 -- --encoder-blocks 1,1,1,1 --epochs 150 --patience 10

Everything after ``--`` goes to ``learn train`` unchanged. Each size is one unit under OUT/nN/:
skipped when its validation JSON exists, and its training continues from its last epoch
(``--resume``), so the script can be started again after any interruption. OUT/size_curve.json
is written (atomically) after every finished unit, with the provenance record. The test split is
never read.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from learn.dataset.store import open_store, split_indices
from sonarsim.core.atomic import atomic_write_json
from sonarsim.core.provenance import provenance_record


def parse_args(argv=None) -> tuple[argparse.Namespace, list[str]]:
    argv = list(sys.argv[1:] if argv is None else argv)
    extra = []
    if "--" in argv:
        cut = argv.index("--")
        argv, extra = argv[:cut], argv[cut + 1:]
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset store (Zarr directory)")
    parser.add_argument("--out", required=True, help="output folder (one subfolder per size, size_curve.json)")
    parser.add_argument("--sizes", nargs="+", required=True, help="train targets per run; 'all' for the whole split")
    parser.add_argument("--model", default="gmvatr-avg", help="classifier kind (learn train --model)")
    parser.add_argument("--train-split", default="train", choices=("train", "train-fit"), help="split the subsets come from")
    parser.add_argument("--device", default="cuda", help="torch device")
    parser.add_argument("--seed", type=int, default=0, help="training seed (the subsets' seed is --train-subset-seed)")
    parser.add_argument("--train-subset-seed", type=int, default=0, help="seed of the nested subsets")
    parser.add_argument("--jobs", type=int, default=1, help="trainings at once")
    args = parser.parse_args(argv)
    return args, extra


def resolve_sizes(sizes: list[str], available: int) -> list[int]:
    """Target counts, 'all' as the split's size; each must fit the split (else exit 2)."""
    out = []
    for text in sizes:
        value = available if text == "all" else int(text) if text.isdigit() else -1
        if not 1 <= value <= available:
            print(f"error: --sizes {text!r} must be 'all' or an integer in [1, {available}] (the train split's targets)",
                  file=sys.stderr)
            raise SystemExit(2)
        out.append(value)
    return sorted(set(out))


def run_unit(args, extra: list[str], size: int, available: int) -> None:
    """Train (resumable) and evaluate on val one size; its logs beside its outputs."""
    unit = Path(args.out) / f"n{size}"
    unit.mkdir(parents=True, exist_ok=True)
    checkpoint = unit / f"{args.model}.pt"
    if not checkpoint.with_suffix(".json").exists():
        subset = [] if size == available else ["--train-targets", str(size), "--train-subset-seed", str(args.train_subset_seed)]
        command = [sys.executable, "-m", "learn", "train", "--model", args.model, "--data", args.data, "--out", str(checkpoint),
                   "--train-split", args.train_split, "--device", args.device, "--seed", str(args.seed), "--resume",
                   "--no-progress", *subset, *extra]
        with open(unit / "train.log", "w") as log:
            subprocess.run(command, stdout=log, stderr=subprocess.STDOUT, check=True)
    evaluation = unit / f"{args.model}.val.json"
    if evaluation.exists():
        return
    with open(unit / "evaluate.log", "w") as log:
        subprocess.run([sys.executable, "-m", "learn", "evaluate", "--checkpoint", str(checkpoint), "--data", args.data,
                        "--split", "val", "--device", args.device, "--no-progress", "--json", str(evaluation)],
                       stdout=log, stderr=subprocess.STDOUT, check=True)


def gather(args, sizes: list[int]) -> dict:
    """The curve from every finished unit: per size, val accuracy with 1 and with all views."""
    points = []
    for size in sizes:
        unit = Path(args.out) / f"n{size}"
        evaluation = unit / f"{args.model}.val.json"
        if not evaluation.exists():
            continue
        metrics = json.loads(evaluation.read_text())["metrics"]
        sidecar = json.loads((unit / f"{args.model}.json").read_text())
        views = max(int(n) for n in metrics)
        points.append({"train_targets": size, "single_view_accuracy": metrics["1"]["accuracy"],
                       "all_views_accuracy": metrics[str(views)]["accuracy"], "view_count": views,
                       "epochs_run": sidecar.get("epochs_run"), "best_epoch": sidecar.get("best_epoch"),
                       "checkpoint": str(unit / f"{args.model}.pt")})
    return {"model": args.model, "data": args.data, "split_evaluated": "val", "train_split": args.train_split,
            "train_subset_seed": args.train_subset_seed, "seed": args.seed, "points": points,
            **provenance_record(device=args.device, argv=sys.argv)}


def main(argv=None) -> int:
    args, extra = parse_args(argv)
    available = len(split_indices(open_store(args.data), args.train_split))
    sizes = resolve_sizes(args.sizes, available)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    failed = []
    lock = threading.Lock()

    def unit(size: int) -> None:
        try:
            run_unit(args, extra, size, available)
        except subprocess.CalledProcessError:
            failed.append(size)
        with lock:  # one writer at a time
            atomic_write_json(out / "size_curve.json", gather(args, sizes))

    with ThreadPoolExecutor(max(1, args.jobs)) as pool:
        list(pool.map(unit, sorted(sizes, reverse=True)))  # the longest first
    atomic_write_json(out / "size_curve.json", gather(args, sizes))
    print(f"wrote {out / 'size_curve.json'}")
    if failed:
        print(f"error: sizes {sorted(failed)} failed (see {out}/nN/train.log and evaluate.log)", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
