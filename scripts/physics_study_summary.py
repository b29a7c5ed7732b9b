"""One JSON of the physics study's stage 1 (``scripts/physics_study.sh``): validation accuracy by
input transform and model, the shadow / highlight ablation and the training-set-size curve.

    python scripts/physics_study_summary.py --run RUN --out RUN/physics_study.json

Reads RUN/GROUP/MODEL.val.json (``learn evaluate``) and RUN/GROUP/MODEL.ablation.json (``learn
ablate``) for the groups db and log1p (input transforms on the default store) and variant-VERSION
(other physics versions, dB input), RUN/size-curve/size_curve.json and the checkpoints' sidecars; a
missing file leaves its entry out (``missing`` lists it). Every figure is on the validation split.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sonarsim.core.atomic import atomic_write_json
from sonarsim.core.provenance import provenance_record

TRANSFORMS = ("db", "log1p")


def read_json(path: Path, missing: list[str]):
    if not path.exists():
        missing.append(str(path))
        return None
    return json.loads(path.read_text())


def model_entry(run: Path, transform: str, model: str, missing: list[str]) -> dict:
    """Val accuracy by views, the ablation's figures and the training facts of one classifier."""
    entry: dict = {}
    evaluation = read_json(run / transform / f"{model}.val.json", missing)
    if evaluation is not None:
        metrics = evaluation["metrics"]
        views = max(int(n) for n in metrics)
        entry["single_view_accuracy"] = metrics["1"]["accuracy"]
        entry["all_views_accuracy"] = metrics[str(views)]["accuracy"]
        entry["accuracy_by_views"] = {n: m["accuracy"] for n, m in metrics.items()}
    ablated = not transform.startswith("variant-")  # the variants are judged by accuracy alone
    ablation = read_json(run / transform / f"{model}.ablation.json", missing) if ablated else None
    if ablation is not None:
        entry["ablation"] = {key: ablation[key] for key in ("conditions", "shadow_cost", "highlight_cost", "replacement")}
    sidecars = sorted((run / transform).glob(f"seed*/classifiers/{model}.json"))
    if sidecars:
        sidecar = json.loads(sidecars[0].read_text())
        entry["training"] = {key: sidecar.get(key) for key in ("epochs_run", "best_epoch", "stop_reason", "training_seconds")}
        entry["training"]["split_sizes"] = sidecar.get("dataset", {}).get("split_sizes")
        entry["training"]["sonar_physics_version"] = (sidecar.get("dataset", {}).get("config") or {}).get("sonar", {}).get("physics_version")
    return entry


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--run", required=True, help="the study's RUN folder")
    parser.add_argument("--out", required=True, help="output JSON")
    args = parser.parse_args(argv)
    run = Path(args.run)
    if not run.is_dir():
        print(f"error: --run {run} is not a folder (run scripts/physics_study.sh first)", file=sys.stderr)
        return 2
    missing: list[str] = []
    models = {}
    groups = list(TRANSFORMS) + sorted(d.name for d in run.glob("variant-*") if d.is_dir())
    for transform in groups:
        for path in sorted(run.glob(f"{transform}/*.val.json")) + sorted(run.glob(f"{transform}/*.ablation.json")):
            name = path.name.split(".")[0]
            models.setdefault(transform, {})[name] = None
    result = {"split": "val", "models": {}, "size_curve": read_json(run / "size-curve" / "size_curve.json", missing)}
    for transform, names in models.items():
        result["models"][transform] = {name: model_entry(run, transform, name, missing) for name in names}
    result["missing"] = missing
    result.update(provenance_record(argv=sys.argv))
    atomic_write_json(Path(args.out), result)
    print(f"wrote {args.out}" + (f" ({len(missing)} inputs missing)" if missing else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
