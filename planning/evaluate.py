"""Evaluation protocol: seeds x surveys of random layouts, per-survey metrics, mean +- SD.

Seeding: for each seed s, ``np.random.default_rng(s).spawn(surveys)`` gives one generator per
survey; it draws the survey's N targets uniformly in the region, and its seed sequence seeds the
policy (target i gets a child keyed by i, see ``planning.asr.target_generator``). SR and ASR see
the same layouts and the same policy draws.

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

import datetime
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from sonarsim.atomic import atomic_write_text
from sonarsim.provenance import git_commit

from .asr import Strategy, SurveyResult, simulate_survey, validate_layout
from .config import SurveyConfig
from .errors import ConfigError
from .lawnmower import LawnmowerPlan, coverage_fraction, plan_lawnmower
from .metrics import (
    accuracy,
    average_views,
    classification_efficiency,
    coverage_rate_km2_per_h,
    mean_sd,
    per_target_time_h,
    recall,
    summarize,
    total_time_h,
)
from .policies import ViewPolicy

Classifier = Callable[[SurveyResult], tuple[Sequence[int], Sequence[int]]]
"""Applied after a survey: returns ``(y_true, y_pred)`` per target (y_pred -1 if not found)."""

PAPER_TABLE_I: dict[str, dict[str, dict[str, float]]] = {
    "single-pass": {
        "time_h": {"mean": 3.871, "sd": 0.016},
        "coverage_rate_km2_per_h": {"mean": 0.442, "sd": 0.002},
        "views_per_target": {"mean": 1.0, "sd": 0.0},
    },
    "exhaustive": {
        "time_h": {"mean": 7.380, "sd": 0.028},
        "coverage_rate_km2_per_h": {"mean": 0.195, "sd": 0.001},
        "views_per_target": {"mean": 6.0, "sd": 0.0},
    },
}
"""The paper's Table I rows that need no classifier (Single Pass LM and SV + * + EXH)."""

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


@dataclass(frozen=True)
class EvaluationResult:
    """Metrics of seeds x surveys for each strategy."""

    config: SurveyConfig
    """The resolved survey configuration."""
    policy_name: str
    """Name of the view policy."""
    seeds: tuple[int, ...]
    """The seeds run."""
    surveys_per_seed: int
    """Surveys per seed."""
    rows: dict[Strategy, list[dict[str, float]]]
    """Per strategy, one metric dict per survey (seed-major order)."""
    summary: dict[Strategy, dict[str, dict[str, float]]]
    """Per strategy, metric -> mean and sample SD over all seeds x surveys."""
    per_seed: dict[Strategy, dict[int, dict[str, dict[str, float]]]]
    """Per strategy and seed, metric -> mean and SD over that seed's surveys."""
    views_over_targets: dict[Strategy, dict[str, float]]
    """Per strategy, views per target, mean and SD pooled over every target of every survey."""
    lawnmower: LawnmowerPlan
    """The lawnmower flown in every survey."""
    example_layout: np.ndarray
    """float64 [N, 2]: the first survey's targets [m] (for plotting)."""
    examples: dict[Strategy, SurveyResult]
    """The first survey of the first seed, per strategy (for plotting)."""
    results: dict[Strategy, list[SurveyResult]] = field(default_factory=dict)
    """Every survey, per strategy, when ``keep_results`` was set (else empty)."""


def random_layout(config: SurveyConfig, rng: np.random.Generator) -> np.ndarray:
    """N targets uniform in the region: float64 [N, 2] (x [m], y [m])."""
    scale = np.array([config.region_width_m, config.region_height_m])
    return rng.uniform(0.0, 1.0, size=(config.target_count, 2)) * scale


def survey_metrics(
    result: SurveyResult,
    config: SurveyConfig,
    *,
    y_true: Sequence[int] | None = None,
    y_pred: Sequence[int] | None = None,
) -> dict[str, float]:
    """The metrics of one survey.

    Args:
        result: the simulated survey.
        config: its configuration (region size).
        y_true: int [N] true classes, to add accuracy, recall and CE (with ``y_pred``).
        y_pred: int [N] predicted classes (-1 for a target never found).

    Returns:
        ``time_h``, ``per_target_time_h``, ``coverage_rate_km2_per_h``, ``views_per_target``,
        ``contact_fraction``, the path breakdown in km (``path_length_km``, ``survey_length_km``,
        ``transit_length_km``, ``oid_pass_length_km``) and ``dive_time_h``; with labels also
        ``accuracy``, ``recall`` and ``classification_efficiency_per_h`` (= recall / T).
    """
    breakdown = result.breakdown
    time_h = total_time_h(result.total_time_s)
    target_count = len(result.targets)
    metrics = {
        "time_h": time_h,
        "per_target_time_h": per_target_time_h(result.total_time_s, target_count),
        "coverage_rate_km2_per_h": coverage_rate_km2_per_h(
            config.region_width_m, config.region_height_m, time_h
        ),
        "views_per_target": average_views(result.view_counts),
        "contact_fraction": float(np.mean([record.contacted for record in result.targets])),
        "path_length_km": breakdown.path_length_m / 1e3,
        "survey_length_km": (breakdown.survey_line_m + breakdown.survey_turn_m) / 1e3,
        "transit_length_km": breakdown.transit_m / 1e3,
        "oid_pass_length_km": breakdown.oid_pass_m / 1e3,
        "dive_time_h": breakdown.dive_time_s / 3600.0,
    }
    if (y_true is None) != (y_pred is None):
        raise ValueError("pass both y_true and y_pred, or neither")
    if y_true is not None:
        macro_recall = recall(y_true, y_pred)
        metrics["accuracy"] = accuracy(y_true, y_pred)
        metrics["recall"] = macro_recall
        # TP / (TP + FN) taken as the macro recall: this is what the paper's Table I satisfies.
        metrics["classification_efficiency_per_h"] = classification_efficiency(
            macro_recall, 1.0 - macro_recall, time_h
        )
    return metrics


def evaluate(
    config: SurveyConfig,
    policy: ViewPolicy,
    *,
    seeds: Sequence[int],
    surveys: int,
    strategies: Sequence[Strategy | str] = (Strategy.ASR, Strategy.SR),
    layout: np.ndarray | None = None,
    classifier: Classifier | None = None,
    keep_results: bool = False,
    progress: bool = False,
) -> EvaluationResult:
    """Runs ``len(seeds) x surveys`` random surveys with each strategy.

    Args:
        config: survey parameters.
        policy: view policy (reset per target, so one instance serves every survey).
        seeds: one generator per seed; surveys spawned from it.
        surveys: surveys per seed, >= 1.
        strategies: which of SR / ASR to run, on the same layouts.
        layout: float [N, 2] fixed target positions [m] for every survey (then only the
            policy's draws vary); None draws a random layout per survey.
        classifier: optional; applied to each survey to add accuracy, recall and CE.
        keep_results: keep every ``SurveyResult`` (memory grows with the run).
        progress: show a progress bar over surveys (stderr).

    Returns:
        Per-survey rows, pooled and per-seed summaries, and the first survey for plotting.
    """
    if isinstance(surveys, bool) or not isinstance(surveys, int) or surveys < 1:
        raise ConfigError(f"surveys must be an integer >= 1 (got {surveys!r})")
    if len(seeds) < 1:
        raise ConfigError("seeds must name at least one seed")
    strategies = tuple(Strategy(s) for s in strategies)
    fixed_layout = None if layout is None else validate_layout(layout, config)
    plan = plan_lawnmower(config)
    rows = {s: [] for s in strategies}
    per_seed = {s: {} for s in strategies}
    views = {s: [] for s in strategies}
    results = {s: [] for s in strategies} if keep_results else {}
    examples: dict[Strategy, SurveyResult] = {}
    example_layout = None
    with tqdm(total=len(seeds) * surveys, desc="surveys", unit="survey", disable=not progress) as bar:
        for seed in seeds:
            seed_rows = {s: [] for s in strategies}
            for generator in np.random.default_rng(seed).spawn(surveys):
                if fixed_layout is None:
                    layout = random_layout(config, generator)
                else:
                    layout = fixed_layout
                policy_seed = generator.bit_generator.seed_seq
                for strategy in strategies:
                    result = simulate_survey(
                        strategy, layout, policy, config, plan=plan, policy_seed=policy_seed
                    )
                    labels = classifier(result) if classifier is not None else (None, None)
                    row = survey_metrics(result, config, y_true=labels[0], y_pred=labels[1])
                    seed_rows[strategy].append(row)
                    views[strategy].extend(result.view_counts.tolist())
                    if keep_results:
                        results[strategy].append(result)
                    examples.setdefault(strategy, result)
                if example_layout is None:
                    example_layout = layout
                bar.update(1)
            for strategy in strategies:
                rows[strategy].extend(seed_rows[strategy])
                per_seed[strategy][int(seed)] = summarize(seed_rows[strategy])
    return EvaluationResult(
        config=config,
        policy_name=str(getattr(policy, "name", type(policy).__name__)),
        seeds=tuple(int(seed) for seed in seeds),
        surveys_per_seed=surveys,
        rows=rows,
        summary={s: summarize(rows[s]) for s in strategies},
        per_seed=per_seed,
        views_over_targets={s: mean_sd(views[s]) for s in strategies},
        lawnmower=plan,
        example_layout=example_layout,
        examples=examples,
        results=results,
    )


def lawnmower_summary(plan: LawnmowerPlan, config: SurveyConfig) -> dict:
    """Line count, lengths [m], time [h] and swath coverage of the lawnmower."""
    return {
        "line_count": len(plan.legs),
        "line_x_m": [float(leg.start[0]) for leg in plan.legs],
        "leg_length_m": plan.leg_length_m,
        "turn_length_m": plan.turn_length_m,
        "length_m": plan.length_m,
        "time_h": plan.length_m / config.speed_mps / 3600.0,
        "coverage_fraction": coverage_fraction(
            plan.swaths, config.region_width_m, config.region_height_m, grid_step_m=5.0
        ),
    }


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
        "commit": git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": "cpu (numpy)",
        "wall_time_s": wall_time_s,
        "argv": list(argv) if argv is not None else None,
    }
    return record


def write_json(path: str | os.PathLike, data: dict) -> Path:
    """Writes ``data`` as JSON atomically (temporary file, then rename), creating parents."""
    return atomic_write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")
