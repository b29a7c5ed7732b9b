"""Evaluation protocol: seeds x surveys of random layouts, per-survey metrics, mean +- SD.

Seeding: for each seed s, ``np.random.default_rng(s).spawn(surveys)`` gives one generator per
survey; it draws the survey's N targets uniformly in the region, and its seed sequence seeds the
policy (target i gets a child keyed by i, see ``planning.survey.target_generator``). SR and ASR see
the same layouts and the same policy draws.

The JSON record of an evaluation, and how its times compare with the paper's, are
``planning.evaluation.survey_record``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
from tqdm import tqdm

from planning.survey import simulate_survey, survey_geometry, validate_layout
from planning.survey_model import Strategy, SurveyResult
from planning.config import SurveyConfig
from sonarsim.core.errors import ConfigError
from planning.lawnmower import LawnmowerPlan, coverage_fraction, plan_lawnmower
from planning.metrics import (
    accuracy, average_views, classification_efficiency, coverage_rate_km2_per_h, mean_sd, per_target_time_h, recall,
    summarize, total_time_h,
)
from planning.policies import ViewPolicy

Classifier = Callable[[SurveyResult], tuple[Sequence[int], Sequence[int]]]
"""Applied after a survey: returns ``(y_true, y_pred)`` per target (y_pred -1 if not found)."""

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
                layout = random_layout(config, generator) if fixed_layout is None else fixed_layout
                flown = _fly_strategies(strategies, layout, policy, config, plan, generator, classifier)
                for strategy, (result, row) in flown.items():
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


def _fly_strategies(strategies, layout, policy, config, plan, generator, classifier):
    """Each strategy's survey of one layout, with the policy seeded from the survey's generator, and
    its metrics row: strategy -> (SurveyResult, row)."""
    policy_seed = generator.bit_generator.seed_seq
    geometry = survey_geometry(layout, config, plan)  # the same contacts and rings for every strategy
    flown = {}
    for strategy in strategies:
        result = simulate_survey(strategy, layout, policy, config, plan=plan, policy_seed=policy_seed,
                                 geometry=geometry)
        labels = classifier(result) if classifier is not None else (None, None)
        flown[strategy] = result, survey_metrics(result, config, y_true=labels[0], y_pred=labels[1])
    return flown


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
