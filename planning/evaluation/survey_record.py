"""The record of a survey evaluation (``python -m planning survey``): JSON with provenance, and the
paper's Table I rows that need no classifier beside it.

How our times compare with the paper's Table I (single pass 3.871 +- 0.016 h, exhaustive
7.380 +- 0.028 h); ours are closed-form path length / speed, 3 seeds x 100 surveys, ASR:

- ``paper``: single pass 2.179 +- 0.000 h, exhaustive 4.885 +- 0.008 h. The lawnmower is
  12 lines x 1200 m + 11 Dubins turns of pi * 15 + 70 m = 15.69 km, and the single pass is
  exactly that, whatever the layout (SD 0). The paper's 3.871 h is 27.9 km at 2 m/s, more
  survey line than its stated 100 m spacing gives: its exact lawnmower conventions are unknown.
- ``authors-code``: single pass 3.679 +- 0.000 h (21 lines + 20 turns of 4 pi + 52 m =
  26.49 km), exhaustive 6.069 +- 0.009 h. The paper's reacquisition increment (exhaustive minus
  single pass, 3.509 h) is what this preset gives once the authors' two double counts are added
  back (each OID pass once more: 96 x 75 m = 1.0 h; a straight jump from the last exit back to
  the waypoint: about 0.7 km, 0.09 h): 7.162 - 3.679 = 3.483 h. The remaining 0.19 h of the
  single pass (and its non-zero SD) is unexplained; it would match one extra pass per target
  (16 x 75 m = 0.167 h). We do not reproduce the double counts.
- The paper's single-pass row is not self-consistent: its CR 0.442 and CE 0.171 both imply
  T = 3.26 h (1.44 / 0.442; 0.558 / 0.171), not the 3.871 h of its time column. The other rows
  satisfy CR = H W / T and CE = recall / T.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path

from sonarsim.core.atomic import atomic_write_text
from sonarsim.core.provenance import provenance_record

from sonarsim.core.errors import ConfigError
from planning.evaluate import EvaluationResult, lawnmower_summary
from planning.survey_model import Strategy
from planning.evaluation.tables import PAPER_TABLE_1

__all__ = ["COMPARISON_NOTES", "PAPER_TABLE_I", "result_record", "write_json"]

PAPER_TABLE_I: dict[str, dict[str, dict[str, float]]] = {
    policy: {
        "time_h": dict(zip(("mean", "sd"), PAPER_TABLE_1[row]["time_h"])),
        "coverage_rate_km2_per_h": dict(zip(("mean", "sd"), PAPER_TABLE_1[row]["coverage_rate_km2_per_h"])),
        "views_per_target": dict(zip(("mean", "sd"), PAPER_TABLE_1[row]["views_over_targets"])),
    }
    for policy, row in (("single-pass", "single-pass"), ("exhaustive", "sv-or+exh"))
}
"""The paper's Table I rows that need no classifier (Single Pass LM and SV + * + EXH), by survey
policy name, from the one copy of Table I (``planning.evaluation.tables.PAPER_TABLE_1``)."""

COMPARISON_NOTES: tuple[str, ...] = (
    "Times are closed-form path length / speed (plus dives when a vertical speed is set); the "
    "single pass is the lawnmower alone and does not depend on the layout (SD 0).",
    "paper preset: 12 lines x 1200 m + 11 turns (pi*15 + 70 m) = 15.69 km = 2.179 h at 2 m/s. The "
    "paper's 3.871 h (27.9 km) implies more survey line than its stated 100 m spacing gives; its "
    "exact lawnmower conventions are unknown.",
    "authors-code preset: 21 lines + 20 turns (4*pi + 52 m) = 26.49 km = 3.679 h. The authors' code "
    "also counted each OID pass once more (exhaustive: 96 x 75 m = 1.0 h) and a straight jump back "
    "to the waypoint (~0.7 km); with those added, exhaustive minus single pass is 3.48 h against "
    "the paper's 3.509 h. We do not reproduce them. The single pass's remaining 0.19 h is "
    "unexplained (one extra pass per target, 16 x 75 m = 0.167 h, would match it).",
    "The paper's single-pass row is not self-consistent: its CR 0.442 and CE 0.171 imply "
    "T = 3.26 h, not 3.871 h; the other rows satisfy CR = HW/T and CE = recall/T.",
)


def result_record(
    evaluation: EvaluationResult,
    *,
    strategy: Strategy | str = Strategy.ASR,
    preset: str | None = None,
    policy_k: int | None = None,
    argv: Sequence[str] | None = None,
    wall_time_s: float | None = None,
) -> dict:
    """The JSON-ready record of an evaluation: config, seeds, metrics, provenance.

    Args:
        evaluation: what ``evaluate`` returned.
        strategy: whose metrics go under ``"metrics"`` (all strategies run are under
            ``"metrics_by_strategy"``).
        preset: name of the preset the config came from, if any.
        policy_k: the policy's k, if any.
        argv: the command line, recorded as given.
        wall_time_s: how long the evaluation took [s].
    """
    strategy = Strategy(strategy)
    if strategy not in evaluation.summary:
        ran = ", ".join(str(s) for s in evaluation.summary)
        raise ConfigError(f"strategy {strategy} was not run: pick one of {ran}")
    record = {
        "kind": "planning.survey",
        "preset": preset,
        "config": evaluation.config.to_dict(),
        "policy": {"name": evaluation.policy_name, "k": policy_k},
        "strategy": str(strategy),
        "seeds": list(evaluation.seeds),
        "surveys_per_seed": evaluation.surveys_per_seed,
        "survey_count": len(evaluation.seeds) * evaluation.surveys_per_seed,
        "sd": "sample SD (ddof=1) pooled over all seeds x surveys",
        "units": {"time_h": "h", "coverage_rate_km2_per_h": "km^2/h", "*_km": "km"},
        "metrics": evaluation.summary[strategy],
        "metrics_by_strategy": {str(s): summary for s, summary in evaluation.summary.items()},
        "per_seed": {
            str(s): {str(seed): summary for seed, summary in seeds.items()}
            for s, seeds in evaluation.per_seed.items()
        },
        "views_over_targets": {str(s): v for s, v in evaluation.views_over_targets.items()},
        "lawnmower": lawnmower_summary(evaluation.lawnmower, evaluation.config),
        "paper_table_i": PAPER_TABLE_I.get(evaluation.policy_name),
        "notes": list(COMPARISON_NOTES),
        **provenance_record(device="cpu (numpy)", argv=argv),
        "wall_time_s": wall_time_s,
    }
    return record


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """Writes ``data`` as JSON atomically (temporary file, then rename), creating parents."""
    return atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")
