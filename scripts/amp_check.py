"""Does mixed precision (or channels-last) change a classifier's result beyond the seed spread? (fp32 against fp16, bf16, fp16 channels-last)

    python -m sonarsim dataset --out /tmp/amp_store --targets 1500 --views 6 --seed 0 --device cuda
    python scripts/amp_check.py --data /tmp/amp_store --out-dir /tmp/amp_check --json results/amp_check.json

For each precision (float32: ``--no-mixed-precision``; float16: the default autocast with a
gradient scaler; bfloat16: ``--amp``; float16-channels-last: float16 with the encoder in
channels-last layout, as the study trains) one ``learn train-group`` trains ``--models`` x ``--seeds``
with the same flags (``--flags``, default early stopping on the validation split), into
OUT_DIR/<precision>/. Per model it compares the validation balanced accuracy of the best epoch
(the sidecar's ``val_accuracy``) between precisions: the difference of the means over seeds
against the seed spread (the sample standard deviation over seeds at float32). A precision passes
for a model when |mean - mean at float32| <= that spread. The test split is not read.

Writes ``--json`` after every precision: per precision and model the accuracies by seed, mean and
SD, wall time of the group; then the differences and the verdicts, with the provenance record.
Resumable: a finished run is skipped (its wall time is then not a measurement; ``resumed`` says so).
Mixed precision is CUDA only: on a CPU all three precisions would train in float32, so the script
refuses a CPU device.
"""

from __future__ import annotations

import argparse
import json
import shlex
import statistics
import subprocess
import sys
import time
from pathlib import Path

PRECISIONS = {"float32": ["--no-mixed-precision"], "float16": [], "bfloat16": ["--amp"],
              "float16-channels-last": ["--channels-last"]}
"""Each precision (and layout) and the train-group flags that select it."""


def _summary(values: list[float]) -> dict:
    return {"mean": statistics.fmean(values), "sd": statistics.stdev(values) if len(values) > 1 else 0.0}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--data", required=True, help="dataset store (Zarr directory)")
    parser.add_argument("--out-dir", required=True, help="folder of the runs, one subfolder per precision")
    parser.add_argument("--json", default="results/amp_check.json", help="output JSON")
    parser.add_argument("--models", default="gmvatr-avg,sv", help="comma-separated models")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--precisions", default="float32,float16,bfloat16,float16-channels-last",
                        help=f"comma-separated, of {', '.join(PRECISIONS)}; float32 is the reference")
    parser.add_argument("--flags", default="--epochs 60 --patience 8 --min-delta 0.002 --encoder-blocks 1,1,1,1",
                        help="training flags of every run")
    parser.add_argument("--device", default="cuda", help="torch device (CUDA: mixed precision is CUDA only)")
    args = parser.parse_args()
    precisions = args.precisions.split(",")
    if not args.device.startswith("cuda"):
        print("error: --device must be a CUDA device: on a CPU every precision trains in float32", file=sys.stderr)
        return 2
    if "float32" not in precisions or any(p not in PRECISIONS for p in precisions):
        print(f"error: --precisions must include float32 and name only {', '.join(PRECISIONS)}", file=sys.stderr)
        return 2
    models, seeds = args.models.split(","), [int(s) for s in args.seeds.split(",")]

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from sonarsim.core.atomic import atomic_write_json
    from sonarsim.core.provenance import provenance_record

    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    record = {"claim": "mixed precision and channels-last change validation accuracy by no more than the seed spread",
              "data": args.data, "models": models, "seeds": seeds, "flags": args.flags, "precisions": {},
              **provenance_record(device=args.device, argv=sys.argv)}
    for precision in precisions:
        out_dir = Path(args.out_dir) / precision
        sidecars = {(m, s): out_dir / f"seed{s}" / "classifiers" / f"{m}.json" for m in models for s in seeds}
        resumed = any(path.exists() for path in sidecars.values())
        start = time.perf_counter()
        code = subprocess.call([sys.executable, "-m", "learn", "train-group", "--models", ",".join(models), "--seeds",
                                ",".join(map(str, seeds)), "--data", args.data, "--out-dir", str(out_dir),
                                "--device", args.device, "--no-progress", "--no-test-eval", "--resume",
                                *shlex.split(args.flags), *PRECISIONS[precision]])
        if code:
            print(f"error: the {precision} group failed (exit {code})", file=sys.stderr)
            return 1
        accuracy = {m: [json.loads(sidecars[(m, s)].read_text())["val_accuracy"] for s in seeds] for m in models}
        record["precisions"][precision] = {
            "wall_s": round(time.perf_counter() - start, 1), "resumed": resumed,
            "val_accuracy": {m: {"by_seed": dict(zip(map(str, seeds), accuracy[m])), **_summary(accuracy[m])}
                             for m in models}}
        atomic_write_json(args.json, record)
    reference = record["precisions"]["float32"]["val_accuracy"]
    record["comparison"] = {}
    for precision in precisions:
        if precision == "float32":
            continue
        ours = record["precisions"][precision]["val_accuracy"]
        record["comparison"][precision] = {
            m: {"mean_difference": ours[m]["mean"] - reference[m]["mean"], "seed_sd_float32": reference[m]["sd"],
                "within_seed_spread": abs(ours[m]["mean"] - reference[m]["mean"]) <= reference[m]["sd"]}
            for m in models}
    atomic_write_json(args.json, record)
    for precision, per_model in record["comparison"].items():
        for model, row in per_model.items():
            print(f"{precision} {model}: mean difference {row['mean_difference']:+.4f}, seed SD "
                  f"{row['seed_sd_float32']:.4f}: {'within' if row['within_seed_spread'] else 'BEYOND'} the seed spread")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
