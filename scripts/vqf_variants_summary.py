"""Pool the V-QF variants of ``scripts/vqf_variants.sh`` into one JSON (results/diagnostic/vqf_variants.json).

For each variant: the paired differences on the held-out store, per-target differences averaged over
the three training seeds then a percentile bootstrap over targets (as ``learn summary``), V-QF's
accuracy and views, and what each seed's training did (gradient steps, stopping, val return).

    python scripts/vqf_variants_summary.py --runs OUT --variants registered longer wide aspect wide-aspect \\
        --out OUT/vqf_variants.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from learn.analysis.paired import pooled_difference  # noqa: E402
from learn.analysis.report import _mean_sd  # noqa: E402
from learn.analysis.summary import _DIFFERENCES  # noqa: E402
from sonarsim.core.atomic import atomic_write_json  # noqa: E402
from sonarsim.core.errors import ConfigError, run_command  # noqa: E402
from sonarsim.core.provenance import provenance_record  # noqa: E402

DIFFERENCES = {key: _DIFFERENCES[key] for key in ("vqf_minus_rand2", "vqf_minus_rand2_unmasked",
                                                  "vqf_minus_fixed_offset", "pose_aware_minus_vqf", "oracle_minus_vqf")}
"""key -> (A, B) of a pooled A - B accuracy difference at equal views (the summary's names)."""


def _read(path: Path) -> dict:
    if not path.is_file():
        raise ConfigError(f"{path} not found; run scripts/vqf_variants.sh to the end first")
    return json.loads(path.read_text())


def variant_record(folder: Path, resamples: int) -> dict:
    """The pooled record of one variant's seedS/ folders."""
    seeds = sorted(folder.glob("seed*/paired.json"))
    if not seeds:
        raise ConfigError(f"{folder} has no seedS/paired.json")
    paired = [_read(path) for path in seeds]
    sidecars = [_read(path.parent / "vqf.json") for path in seeds]
    record: dict = {"seeds": [int(path.parent.name[4:]) for path in seeds]}
    for key, (a, b) in DIFFERENCES.items():
        if all(a in p["per_target"] and b in p["per_target"] for p in paired):
            record[key] = pooled_difference([{"target_index": p["per_target"]["target_index"],
                                              "difference": np.subtract(p["per_target"][a], p["per_target"][b])}
                                             for p in paired], resamples=resamples, seed=0)
    for name in ("v-qf", "rand1", "oracle"):
        if all(name in p["metrics"] for p in paired):
            record[f"{name}_accuracy"] = _mean_sd([p["metrics"][name]["accuracy"] for p in paired])
    record["vqf_average_views"] = _mean_sd([p["metrics"]["v-qf"]["average_views"] for p in paired])
    record["training"] = [{key: sidecar.get(key) for key in ("gradient_steps", "environment_steps", "selected_step", "wall_time_s")}
                          | {"stopping": (sidecar.get("stopping") or {}).get("reason"),
                             "val_return": (sidecar.get("val_metrics") or {}).get("mean_reward"),
                             "val_accuracy": (sidecar.get("val_metrics") or {}).get("accuracy"),
                             "hidden": sidecar.get("dqn_config", {}).get("hidden"),
                             "aspect_input": sidecar.get("dqn_config", {}).get("aspect_input", False),
                             "time_limit_s": sidecar.get("dqn_config", {}).get("time_limit_s")}
                          for sidecar in sidecars]
    record["episodes"] = paired[0].get("episodes")
    record["made_on"] = sorted({f"{item.get('device')} at {item.get('commit')}" for item in (*sidecars, *paired)})
    return record


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", required=True, help="the OUT folder of scripts/vqf_variants.sh")
    parser.add_argument("--variants", nargs="+", required=True, help="variant folders inside --runs, in report order")
    parser.add_argument("--out", required=True, help="output JSON")
    parser.add_argument("--resamples", type=int, default=10_000, help="bootstrap resamples")
    args = parser.parse_args(argv)

    def run(args: argparse.Namespace) -> None:
        runs = Path(args.runs)
        summary = {"format": "learn.vqf-variants/1",
                   "evaluation": "held-out store: dataset seed 1, every target (no model, checkpoint or baseline choice "
                                 "saw it); choices of the baselines and V-QF's checkpoint on the classifiers' val split",
                   "variants": {name: variant_record(runs / name, args.resamples) for name in args.variants}}
        log = runs / "variants.log"
        if log.is_file():
            summary["log"] = log.read_text().splitlines()
        summary.update(provenance_record(device=None, argv=sys.argv))
        atomic_write_json(args.out, summary)
        for name, record in summary["variants"].items():
            d = record.get("vqf_minus_rand2", {})
            steps = [t.get("gradient_steps") for t in record["training"]]
            print(f"{name:12s} V-QF - RAND2 {d.get('mean', float('nan')):+.4f} {d.get('ci95')}  "
                  f"V-QF {record['v-qf_accuracy']['mean']:.4f} at {record['vqf_average_views']['mean']:.3f} views, "
                  f"steps {steps}")

    return run_command(run, args)


if __name__ == "__main__":
    raise SystemExit(main())
