"""Classifier training steps per second: separate ``learn train`` processes against one ``train-group``.

    python benchmarks/classifier_group.py --device cuda --out benchmarks/results

Trains the same runs (``--models`` x ``--seeds``, 5 x 3 by default, as ``scripts/pipeline.sh``) for
``--epochs`` fixed epochs (no early stopping) in each mode:

- ``separate``: one ``python -m learn train`` process per run, all at once (the pipeline's
  ``CLASSIFIER_JOBS``), each with one math thread;
- ``group``: one ``python -m learn train-group`` process (:mod:`learn.classifiers.train_group`);
- ``group-bf16``, ``group-channels-last``, ``group-bf16-channels-last``: the group with ``--amp``
  and/or ``--channels-last``.

A mode's rate is the runs' optimiser steps (epochs x steps per epoch, from the sidecars), and the
training targets they passed over (comparable across ``--batch-size`` flags), over the mode's wall
time, process start, store reads, per-epoch validation and the outputs included: what the pipeline
waits for; ``steady_train_targets_per_s`` is the rate of every run's last epoch (its training log's
seconds, validation included), summed over the runs: the device's rate once warm. The store (``--data``) is rendered first when it does not exist
(``--targets`` targets x 6 views, seed 0). Writes ``OUT/classifier_group_<cpu, h100, ...>.json``
after every mode, with the config, commit, device and date.
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

MODES = {"separate": None, "group": [], "group-bf16": ["--amp"], "group-channels-last": ["--channels-last"],
         "group-bf16-channels-last": ["--amp", "--channels-last"]}
"""Each mode and, for a group, its extra flags."""


def _steps(sidecar: dict) -> int:
    train_targets = sidecar["dataset"]["split_sizes"]["train"]
    batch_size = sidecar["training_config"]["batch_size"]
    return sidecar["epochs_run"] * -(-train_targets // batch_size)


def _last_epoch_s(log: Path) -> float:
    """Seconds of a run's last epoch (training and its validation pass), from its training log."""
    import csv

    with open(log, newline="") as f:
        return float(list(csv.DictReader(f))[-1]["seconds"])


def _run_mode(mode: str, args: argparse.Namespace, work: Path, env: dict) -> dict:
    out_dir = work / mode
    shutil.rmtree(out_dir, ignore_errors=True)
    common = ["--data", str(args.data), "--epochs", str(args.epochs), "--device", args.device, "--no-progress",
              "--no-test-eval", *shlex.split(args.flags)]
    runs = [(model, seed) for seed in args.seeds for model in args.models]
    start = time.perf_counter()
    if MODES[mode] is None:
        processes = []
        for model, seed in runs:
            out = out_dir / f"seed{seed}" / "classifiers" / f"{model}.pt"
            out.parent.mkdir(parents=True, exist_ok=True)
            log = open(out.with_suffix(".log"), "w")
            processes.append((subprocess.Popen([sys.executable, "-m", "learn", "train", "--model", model, "--seed",
                                                str(seed), "--out", str(out), *common], stdout=log,
                                               stderr=subprocess.STDOUT, env={**env, "OMP_NUM_THREADS": "1"}), log))
        codes = [process.wait() for process, _ in processes]
        for _, log in processes:
            log.close()
    else:
        out_dir.mkdir(parents=True, exist_ok=True)
        with open(out_dir / "group.log", "w") as log:
            codes = [subprocess.call([sys.executable, "-m", "learn", "train-group", "--models", ",".join(args.models),
                                      "--seeds", ",".join(map(str, args.seeds)), "--out-dir", str(out_dir), *common,
                                      *MODES[mode]], stdout=log, stderr=subprocess.STDOUT, env=env)]
    wall_s = time.perf_counter() - start
    if any(codes):
        raise SystemExit(f"error: mode {mode} failed; see the logs under {out_dir}")
    sidecars = [json.loads((out_dir / f"seed{seed}" / "classifiers" / f"{model}.json").read_text())
                for model, seed in runs]
    steps = sum(_steps(s) for s in sidecars)
    targets = sum(s["epochs_run"] * s["dataset"]["split_sizes"]["train"] for s in sidecars)
    # the last epoch of every run (all running at once, past the warm-up and the store read): the
    # steady rate the device trains at, without the start-up costs that wall_s includes
    last_epoch_s = [_last_epoch_s(out_dir / f"seed{seed}" / "classifiers" / f"{model}.train-log.csv")
                    for model, seed in runs]
    steady = sum(s["dataset"]["split_sizes"]["train"] / t for s, t in zip(sidecars, last_epoch_s))
    return {"mode": mode, "runs": len(runs), "steps": steps, "wall_s": round(wall_s, 2),
            "steps_per_s": round(steps / wall_s, 2),
            "train_targets_per_s": round(targets / wall_s, 1),  # comparable across batch sizes
            "last_epoch_s": [round(t, 2) for t in last_epoch_s],
            "steady_train_targets_per_s": round(steady, 1),
            "val_accuracy": {f"{s['model_config']['kind']}-s{s['seed']}": s["val_accuracy"] for s in sidecars}}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", default=None, help="dataset store (default: a temporary one of --targets targets)")
    parser.add_argument("--targets", type=int, default=1500, help="targets of the store rendered when --data is absent")
    parser.add_argument("--models", default="gmvatr-avg,gmvatr,view-gcn,sv,imvp", help="comma-separated models")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--epochs", type=int, default=2, help="fixed epochs per run")
    parser.add_argument("--modes", default="separate,group,group-bf16",
                        help=f"comma-separated modes of {', '.join(MODES)}")
    parser.add_argument("--flags", default="--encoder-blocks 1,1,1,1", help="extra training flags of every run")
    parser.add_argument("--device", default="cuda", help="torch device")
    parser.add_argument("--out", default="benchmarks/results", help="folder of the JSON")
    args = parser.parse_args()
    args.models = args.models.split(",")
    args.seeds = [int(s) for s in args.seeds.split(",")]
    modes = args.modes.split(",")
    unknown = [m for m in modes if m not in MODES]
    if unknown:
        parser.error(f"--modes: unknown mode(s) {', '.join(unknown)} (choose from {', '.join(MODES)})")

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from sonarsim.core.atomic import atomic_write_json
    from sonarsim.core.provenance import provenance_record
    from vqf_throughput import _device_names

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parents[1]),
                                                         os.environ.get("PYTHONPATH", "")])}
    work = Path(tempfile.mkdtemp(prefix="classifier_group_"))
    if args.data is None:
        args.data = str(work / "store.zarr")
    if not Path(args.data).exists():
        subprocess.check_call([sys.executable, "-m", "sonarsim", "dataset", "--out", args.data, "--targets",
                               str(args.targets), "--views", "6", "--seed", "0", "--device", args.device,
                               "--no-progress"], env=env, stdout=subprocess.DEVNULL)
    device_name, suffix = _device_names(args.device)
    out = Path(args.out) / f"classifier_group_{suffix}.json"
    record = {"benchmark": "classifier_group", "device_name": device_name, "data": args.data,
              "config": {k: v for k, v in vars(args).items() if k != "out"}, "modes": [],
              **provenance_record(device=device_name, argv=sys.argv)}
    for mode in modes:
        result = _run_mode(mode, args, work, env)
        record["modes"].append(result)
        print(f"{mode}: {result['steps']} steps in {result['wall_s']} s = {result['steps_per_s']} steps/s", flush=True)
        base = next((m for m in record["modes"] if m["mode"] == "separate"), None)
        if base is not None:
            record["speedup_over_separate"] = {m["mode"]: round(m["steps_per_s"] / base["steps_per_s"], 3)
                                               for m in record["modes"]}
        atomic_write_json(out, record)  # after every mode: a lost machine keeps the modes done
    print(f"wrote {out}")
    shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
