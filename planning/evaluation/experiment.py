"""The paper's Tables I and II from one call: seeds x surveys x methods, metrics, result files.

Protocol (each choice also recorded in the result JSON's ``notes``):

- Seeding, as ``planning.evaluate``: for seed s, ``np.random.default_rng(s).spawn(surveys)`` gives
  one generator per survey. It first draws the N target positions uniformly in the region (so the
  layouts are those of ``python -m planning survey`` with the same seeds), then the N targets: N
  distinct rows of the test split's feature tables (replayed views; rows repeat across surveys),
  or N new random scenes (live views, ``planning.evaluation.live``). Its seed sequence seeds the policies;
  target i of a survey gets its own child generator, so every RAND1 row draws the same views, and
  SR and ASR capture the same views of the same target.
- Every row flies the same survey with the planner (``planning.survey.simulate_survey``): the first
  view of each contact is its closest OID leg (slot 0); later views come from the row's policy;
  the row's classifier decides at STOP on the views captured, in capture order
  (``planning.evaluation.classified``). Rows that share a policy share the simulated survey.
- Targets never contacted count as wrong (a false negative of their class); with the shipped
  presets every target lies in a swath, so none is missed.
- Per survey: accuracy, macro recall, time, coverage rate, CE = recall / T, average views
  (``planning.evaluate.survey_metrics``); then mean and sample SD over all seeds x surveys pooled,
  the paper's "M +- SD over 3 seeds x 100 surveys".
- Strategies: ASR (the paper's Algorithm 1) fills ``table1.md`` / ``table2.md``; SR (survey, then
  reacquire every contact) fills ``table1_sr.md`` / ``table2_sr.md`` when run.

Files written under ``out`` (the ``paper`` preset at the top, any other preset in a subfolder of
its name; live views add ``_live`` before the extension): ``table1.md``, ``table2.md``,
``table1.csv``, ``table2.csv``, ``evaluation.json`` (config, commit, date, assets' hashes, seeds,
per-method mean and SD, per-seed summaries, wall time), ``accuracy_vs_time.png``, ``trajectory.png``,
and ``REPRODUCTION.md`` at the top (``planning.evaluation.reproduction``), published together."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sonarsim.core.atomic import (
    atomic_write_text,
    finish_interrupted,
    make_folders,
    publish,
    remove_made_folders,
    staging_folder,
)
from sonarsim.core.errors import OutputError
from sonarsim.core.provenance import provenance_record

from planning.config import SurveyConfig
from sonarsim.core.errors import ConfigError
from planning.evaluate import lawnmower_summary, random_layout, survey_metrics
from planning.evaluation._ray import evaluate_on_ray
from planning.lawnmower import plan_lawnmower
from planning.metrics import mean_sd, summarize
from planning.survey import simulate_survey, survey_geometry
from planning.survey_model import Strategy, SurveyResult
from planning.evaluation.assets import (
    MANIFEST_GUARDS, AssetError, AssetLayout, check_files_exist, classifier_summary, default_assets_dir,
    display_path, load_assets, policy_summary,
)
from planning.evaluation.classified import (DECISION_BATCH, ReplayBank, classify_survey, decide_ahead, ring_of,
                                           survey_items)
from planning.evaluation.figures import plot_accuracy_vs_time, plot_trajectories
from planning.evaluation.live import LIVE_NOTES, LiveBank, LiveOptions
from planning.evaluation.reproduction import render_reproduction
from planning.evaluation.survey_record import COMPARISON_NOTES, write_json
from planning.evaluation.survey_views import attach_survey_views
from planning.evaluation.tables import (
    PAPER_TABLE_1, PAPER_TABLE_2, RESULT_FORMAT, TABLE_ORDER, Method, format_csv, format_table, paper_methods,
    select_methods,
)
from planning.policies import make_view_policy

VIEWS_MODES = ("replay", "live")
"""Where views come from: the test split's feature tables, or the simulator on demand."""
REPLAY_GROUP_SURVEYS = 64
"""Surveys of a replayed run whose decisions are made together (``decide_ahead``), ahead of their flights."""

PROTOCOL_NOTES: tuple[str, ...] = (
    "Each survey: N targets placed uniformly in the region (the layout of `planning survey` with the "
    "same seed), each a distinct test-split target (replay: rows repeat across surveys, never within one) "
    "or a new random scene (live).",
    "The first view of each contact is its closest OID leg (slot 0); later views come from the row's "
    "policy; the row's classifier decides at STOP on the captured views in capture order.",
    "Slot s of a contact is ring leg (c + s) mod K, c the closest leg's ring index; replayed, it is "
    "the stored view (c + s) mod K of the target (stored view k lies 360 k / K deg from the first), "
    "so the features used are those of the legs flown.",
    "Targets never contacted count as wrong (false negatives); the shipped presets contact every target.",
    "Single Pass LM: no reacquisition; the SV classifier classifies the survey's own view of each contact, "
    "its crop of the survey line's swath at the real across-track range, HFB 10 m and the swath's resolution "
    "(planning.survey_views: rendered live, or replayed from assets/features/sv.survey-views.npz by range bin); "
    "without that bank the closest OID leg's view stands in (assets.single_pass_views says which).",
    "RAND / RAND1: slot 0 then a count drawn uniformly in 1..K and random other slots; all RAND1 rows "
    "share their draws.",
    "RAND2: random slots, as many as GMVATR + AVG + V-QF takes for that target from that first leg, for "
    "both classifiers (the paper's RAND2 rows both have AV 1.18, GMVATR + AVG + V-QF's).",
    "V-QF: masked greedy Q of learn.rl.vqf's network (learn.rl.vqf.greedy_padded_actions) on the captured views' "
    f"frozen features, angles from the first view, in forwards padded to {DECISION_BATCH} states of one view count "
    "(planning.evaluation.classified.DECISION_BATCH); STOP or all K ends the reacquisition.",
    "IMVP: its Bayes net plans (next view by expected classification likelihood, STOP once the class "
    "posterior reaches 0.85) and its posterior classifies.",
    "Classification: GMVATR + AVG runs on the features in capture order; GMVATR, View-GCN read the "
    "exact subset_probs row (replay) or run the model (live); SV + OR / MEAN fuse view_probs by max / mean.",
    "Metrics per survey (planning.evaluate.survey_metrics): accuracy, macro recall, T, CR = HW / T, "
    "CE = recall / T, AV; mean and sample SD over all seeds x surveys pooled.",
    "AV's SD in the tables (views_over_targets) is over every target of every survey, as the paper's evidently "
    "is (its RAND rows' 1.719 is the SD of a count uniform in 1..6; per-survey means of 16 such counts would "
    "vary by about 0.43); views_per_target holds the per-survey SD.",
)


@dataclass(frozen=True)
class TablesConfig:
    """One evaluation: a preset, the seeds x surveys, the rows and where views come from."""

    survey: SurveyConfig
    """Survey parameters (a preset, maybe with overrides)."""
    preset: str = "paper"
    """Name of the preset ``survey`` came from."""
    seeds: tuple[int, ...] = (0, 1, 2)
    """Seeds; each runs ``surveys`` surveys."""
    surveys: int = 100
    """Surveys per seed."""
    strategies: tuple[Strategy, ...] = (Strategy.ASR,)
    """Strategies flown (ASR fills table1/2.md, SR table1/2_sr.md)."""
    views: str = "replay"
    """``replay`` (feature tables) or ``live`` (rendered on demand)."""
    method_keys: tuple[str, ...] | None = None
    """Rows to run (None: every row of both tables)."""
    view_gcn_policy: str = "vqf"
    """View-GCN's views: ``vqf`` (GMVATR + AVG V-QF's choices), ``own-vqf`` (its own V-QF) or ``rand1``."""
    assets_dir: Path = field(default_factory=default_assets_dir)
    """The assets folder."""
    device: str = "cpu"
    """torch device of the models; in live mode also the renderer's."""
    live: LiveOptions = field(default_factory=LiveOptions)
    """Live views only: sonar overrides."""
    progress: bool = True
    """Show a progress bar over surveys x methods (stderr)."""
    workers: int | None = 1
    """Ray workers sharing the surveys (1 and no ``ray_address``: this process alone; None: 1, or
    as many as a joined cluster holds)."""
    ray_address: str | None = None
    """A running Ray cluster to join ('auto', 'ray://host:10001'), or 'local' to start one."""
    gpus_per_worker: float = 1.0
    """With Ray on CUDA: the share of a GPU each worker holds, in (0, 1]."""

    def __post_init__(self) -> None:
        if isinstance(self.surveys, bool) or not isinstance(self.surveys, int) or self.surveys < 1:
            raise ConfigError(f"surveys must be >= 1 (got {self.surveys!r})", fields=("surveys",))
        if not self.seeds:
            raise ConfigError("seeds must hold at least one seed", fields=("seeds",))
        if len(set(self.seeds)) != len(self.seeds):
            raise ConfigError(f"seeds must be distinct (got {list(self.seeds)})")
        if self.views not in VIEWS_MODES:
            raise ConfigError(f"views must be replay or live (got {self.views!r})", fields=("views",))
        if not self.strategies:
            raise ConfigError("run at least one strategy")
        if self.workers is not None and (isinstance(self.workers, bool) or not isinstance(self.workers, int)
                                         or self.workers < 1):
            raise ConfigError(f"workers must be >= 1 (got {self.workers!r})", fields=("workers",))
        if not (isinstance(self.gpus_per_worker, (int, float)) and 0 < self.gpus_per_worker <= 1):
            raise ConfigError(f"gpus_per_worker must be in (0, 1] (got {self.gpus_per_worker!r})", fields=("gpus_per_worker",))
        object.__setattr__(self, "strategies", tuple(Strategy(s) for s in self.strategies))
        object.__setattr__(self, "assets_dir", Path(self.assets_dir))

    def methods(self) -> tuple[Method, ...]:
        """The table rows this evaluation runs."""
        return select_methods(paper_methods(view_gcn_policy=self.view_gcn_policy), self.method_keys)


@dataclass
class TablesRun:
    """What :func:`run_tables` returns."""

    config: TablesConfig
    """The evaluation's configuration."""
    methods: tuple[Method, ...]
    """The rows run."""
    summary: dict[str, dict[str, dict[str, dict[str, float]]]]
    """strategy -> method key -> metric -> ``{"mean", "sd"}`` over all seeds x surveys."""
    per_seed: dict[str, dict[str, dict[str, dict[str, dict[str, float]]]]]
    """strategy -> method key -> seed -> metric -> ``{"mean", "sd"}``."""
    example: dict[str, Any]
    """The first survey: layout, per-policy results per strategy, per-method views (for plots)."""
    provenance: dict[str, Any]
    """Assets' hashes and provenance, test split size, live-view settings."""
    wall_time_s: float
    """Seconds the evaluation took, loading included."""


def available_method_keys(methods: Sequence[Method], assets_dir: str | os.PathLike, *,
                          live: bool) -> tuple[list[str], list[str]]:
    """(the rows whose files ``assets_dir`` holds, the rows it does not), each in table order: the
    files :func:`planning.evaluation.assets.check_files_exist` asks of each row, as a run of that row
    alone would (``--methods available``).

    Raises:
        ConfigError: ``assets_dir`` holds the files of no row.
    """
    layout = AssetLayout(Path(assets_dir))
    present, missing = [], []
    for method in methods:
        try:
            check_files_exist(layout, classifier_kinds=method.classifier_kinds,
                              table_kinds=() if live else method.classifier_kinds, policy_kinds=method.policy_kinds)
        except AssetError:
            missing.append(method.key)
        else:
            present.append(method.key)
    if not present:
        raise ConfigError(f"{assets_dir} holds the files of no row of Tables I and II; "
                          "ship an assets folder with `bash scripts/ship_assets.sh RUN/seedS DIR`")
    return present, missing


def output_dir(out: str | os.PathLike, preset: str) -> Path:
    """Where a preset's files go: ``out`` for ``paper``, ``out/<preset>`` for any other."""
    out = Path(out)
    return out if preset == "paper" else out / preset


def file_suffix(views: str) -> str:
    """``""`` for replayed views, ``"_live"`` for live ones."""
    return "" if views == "replay" else "_live"


def _policy_order(methods: Sequence[Method]) -> list[str]:
    """Policies to simulate, each once per survey; exhaustive first (it asks for every view,
    which lets a live run render a target's views in one batch)."""
    keys = list(dict.fromkeys(method.policy for method in methods))
    return sorted(keys, key=lambda key: (key != "exh", keys.index(key)))


def run_tables(config: TablesConfig) -> TablesRun:
    """Runs every requested row of Tables I and II over seeds x surveys.

    Args:
        config: the evaluation.

    Returns:
        Summaries per strategy and method, the first survey for plots, provenance.

    Raises:
        AssetError: a missing or mismatched asset (one line naming the file or files).
        ConfigError: a bad setting (e.g. more targets per survey than the test split holds).
    """
    import torch

    # The per-target models are tiny: on one thread they run fastest and do not fight a busy core
    # (torch's thread pool on small scatters costs milliseconds per call). Live views keep the
    # pool for the encoders; the setting is restored on the way out.
    threads = torch.get_num_threads()
    if config.views == "replay":
        torch.set_num_threads(1)
    try:
        return _run_tables(config)
    finally:
        torch.set_num_threads(threads)


def _run_tables(config: TablesConfig) -> TablesRun:
    from tqdm import tqdm

    started = time.perf_counter()
    methods = config.methods()
    strategies = [str(s) for s in config.strategies]
    pairs = [(seed, index) for seed in config.seeds for index in range(config.surveys)]
    with tqdm(total=len(pairs) * len(methods), desc=f"{config.preset} {config.views}", unit="row",
              disable=not config.progress, file=sys.stderr) as bar:
        if config.workers in (1, None) and config.ray_address is None:
            evaluator = SurveyEvaluator(config)
            done = {**evaluator.run(pairs, on_row=lambda: bar.update(1)), "provenance": evaluator.provenance()}
        else:
            done = evaluate_on_ray(config, pairs, SurveyEvaluator, on_surveys=lambda count: bar.update(count * len(methods)))
    # Every survey's rows in (seed, survey) order, whichever process evaluated them.
    rows = {s: {m.key: [] for m in methods} for s in strategies}
    views = {s: {m.key: [] for m in methods} for s in strategies}
    per_seed: dict[str, dict[str, dict[str, Any]]] = {s: {m.key: {} for m in methods} for s in strategies}
    for seed in config.seeds:
        surveys = [survey for survey in done["surveys"] if survey["seed"] == seed]
        for strategy in strategies:
            for method in methods:
                seed_rows = [survey["rows"][strategy][method.key] for survey in surveys]
                seed_views = [v for survey in surveys for v in survey["views"][strategy][method.key]]
                rows[strategy][method.key].extend(seed_rows)
                views[strategy][method.key].extend(seed_views)
                per_seed[strategy][method.key][str(seed)] = {**summarize(seed_rows),
                                                             "views_over_targets": mean_sd(seed_views)}
    summary = {s: {key: {**summarize(values), "views_over_targets": mean_sd(views[s][key])}
                   for key, values in by_method.items()} for s, by_method in rows.items()}
    return TablesRun(config, methods, summary, per_seed, done["example"], done["provenance"],
                     time.perf_counter() - started)


class SurveyEvaluator:
    """Flies and classifies surveys of one evaluation: the assets, the view bank and the plan,
    loaded once, for any surveys asked of it (in this process, or as a Ray worker).

    A survey depends only on its (seed, survey index): its generator is child ``index`` of
    ``default_rng(seed).spawn(surveys)``, so any split of the surveys over processes gives the
    same rows.
    """

    def __init__(self, config: TablesConfig):
        started = time.perf_counter()
        self.config = config
        self.methods = methods = config.methods()
        self.classifier_kinds = list(dict.fromkeys(kind for method in methods for kind in method.classifier_kinds))
        policy_kinds = list(dict.fromkeys(kind for method in methods for kind in method.policy_kinds))
        self.live = config.views == "live"
        self.assets = load_assets(config.assets_dir, classifier_kinds=self.classifier_kinds,
                                  table_kinds=() if self.live else self.classifier_kinds, policy_kinds=policy_kinds,
                                  device=config.device)
        if self.live:
            self.bank = LiveBank(self.assets, config.survey, config.live, device=config.device,
                                 prefetch_ring=any(method.policy == "exh" for method in methods))
        else:
            self.bank = ReplayBank(self.assets, device=config.device)
        if self.bank.view_count != config.survey.view_count:
            raise ConfigError(f"the classifiers see K = {self.bank.view_count} views per target, the survey flies "
                              f"K = {config.survey.view_count}: set view_count to {self.bank.view_count}",
                              fields=("view_count",))
        self.plan = plan_lawnmower(config.survey)

        self.single_pass_views = attach_survey_views(self)
        self.policies = _policy_order(methods)
        self.by_policy = {key: [m for m in methods if m.policy == key] for key in self.policies}
        self.bank.stage_seconds["load"] = time.perf_counter() - started  # assets, models, renderer

    def run(self, pairs: Sequence[tuple[int, int]], *, on_row: Callable[[], None] | None = None) -> dict[str, Any]:
        """The surveys ``pairs`` ((seed, survey index) each).

        Args:
            pairs: which surveys.
            on_row: called after each method of each survey (progress).

        Returns:
            ``surveys``: per pair, ``{seed, survey, rows: strategy -> method -> metrics, views:
            strategy -> method -> views per target}``; ``example``: the evaluation's first survey
            if it is among the pairs, else None.
        """
        config, bank, methods = self.config, self.bank, self.methods
        survey_config, strategies = config.survey, config.strategies
        generators = {seed: np.random.default_rng(seed).spawn(config.surveys) for seed in dict.fromkeys(s for s, _ in pairs)}
        first = (config.seeds[0], 0)
        surveys, example = [], None
        # Decisions (and live views) of a group of surveys are made ahead of the flights, all together:
        # the same bits as made one by one (planning.evaluation.classified), in fewer forwards.
        if not self.live:
            batch, group_size = True, REPLAY_GROUP_SURVEYS
        else:
            batch = config.live.batch_scenes is not None
            group_size = max(1, config.live.batch_scenes // survey_config.target_count) if batch else 1
        for start in range(0, len(pairs), group_size):
            group = pairs[start:start + group_size]
            drawn = []  # per survey: layout, targets, policy seed (its generator draws them in this order)
            with bank.stage("targets"):  # layouts and the targets' scenes
                for seed, survey_index in group:
                    generator = generators[seed][survey_index]
                    layout = random_layout(survey_config, generator)
                    drawn.append((layout, bank.draw_targets(generator, survey_config.target_count),
                                  generator.bit_generator.seed_seq))
            # Contacts and rings depend on the layout alone: made once per survey for every row and strategy.
            with bank.stage("geometry"):
                geometries = [survey_geometry(layout, survey_config, self.plan) for layout, _, _ in drawn]
            if batch:  # every decision the group's rows will make (and view they will fly), step by step
                with bank.stage("chain_walk"):
                    decide_ahead(bank, [(geometry, targets, policy_seed) for geometry, (_, targets, policy_seed)
                                        in zip(geometries, drawn)], self.policies, survey_config)
            for (seed, survey_index), (layout, targets, policy_seed), geometry in zip(group, drawn, geometries):
                results: dict[tuple[str, Strategy], SurveyResult] = {}
                with bank.stage("flights"):
                    for key in self.policies:
                        policy = make_view_policy(key, bank, targets)
                        for strategy in strategies:
                            results[key, strategy] = simulate_survey(strategy, layout, policy, survey_config,
                                                                     plan=self.plan, policy_seed=policy_seed,
                                                                     geometry=geometry)
                with bank.stage("classify_and_metrics"):
                    # One batched classifier call per classifier and survey; the rows then hit the cache.
                    for kind in self.classifier_kinds:
                        items = [item for method in methods if method.classifier == kind for strategy in strategies
                                 for item in survey_items(results[method.policy, strategy], targets,
                                                          bank.view_count)[1]]
                        bank.warm(kind, items)
                    rows = {str(s): {} for s in strategies}
                    views = {str(s): {} for s in strategies}
                    for key in self.policies:
                        for method in self.by_policy[key]:
                            for strategy in strategies:
                                result = results[key, strategy]
                                y_true, y_pred = classify_survey(bank, targets, method, result)
                                rows[str(strategy)][method.key] = survey_metrics(result, survey_config, y_true=y_true,
                                                                                 y_pred=y_pred)
                                views[str(strategy)][method.key] = result.view_counts.tolist()
                            if on_row is not None:
                                on_row()
                if (seed, survey_index) == first:
                    example = _example(seed, survey_index, layout, targets, results, methods, bank)
                bank.end_survey()
                surveys.append({"seed": seed, "survey": survey_index, "rows": rows, "views": views})
        return {"surveys": surveys, "example": example}

    def provenance(self) -> dict[str, Any]:
        """Assets' hashes and provenance; the test split (replay) or what was rendered (live)."""
        return {**_provenance(self.assets, self.bank, self.live), "single_pass_views": self.single_pass_views}


def _example(seed, survey_index, layout, targets, results, methods, bank) -> dict[str, Any]:
    """The first survey, kept for the trajectory plot and the JSON."""
    views, predictions = {}, {}
    for method in methods:
        strategy = next(s for (key, s) in results if key == method.policy)
        result = results[method.policy, strategy]
        views[method.key] = [list(ring_of(record, bank.view_count)) for record in result.targets]
        predictions[method.key] = classify_survey(bank, targets, method, result)[1].tolist()
    return {
        "seed": int(seed),
        "survey": int(survey_index),
        "layout_m": np.asarray(layout).round(3).tolist(),
        "classes": np.asarray(targets.classes).tolist(),
        "views": views,
        "predictions": predictions,
        "results": results,
    }


def _provenance(assets, bank, live: bool) -> dict[str, Any]:
    layout: AssetLayout = assets.layout
    info: dict[str, Any] = {
        "dir": display_path(layout.root),
        "files": assets.files,
        "classifiers": {kind: classifier_summary(sidecar, verified=assets.verified)
                        for kind, sidecar in assets.classifier_sidecars.items()},
        "policies": {kind: policy_summary(sidecar, verified=assets.verified)
                     for kind, sidecar in assets.policy_sidecars.items()},
        "verified_by_manifest": assets.verified,
        "manifest_guards": MANIFEST_GUARDS,
    }
    if live:
        info["live"] = bank.describe()
    else:
        classes = bank.classes
        info["test_split"] = {
            "target_count": int(classes.shape[0]),
            "class_names": bank.class_names,
            "class_counts": np.bincount(classes, minlength=bank.class_count).tolist(),
        }
    return info


def result_record(run: TablesRun, *, argv: Sequence[str] | None = None) -> dict[str, Any]:
    """The JSON-ready record of a run (``evaluation.json``)."""
    config = run.config
    notes = list(PROTOCOL_NOTES)
    if config.views == "live":
        notes += list(LIVE_NOTES)
    return {
        "format": RESULT_FORMAT,
        "kind": "planning.tables",
        "preset": config.preset,
        "views": config.views,
        "strategies": [str(s) for s in config.strategies],
        "config": config.survey.to_dict(),
        "seeds": list(config.seeds),
        "surveys_per_seed": config.surveys,
        "survey_count": len(config.seeds) * config.surveys,
        "target_count": config.survey.target_count,
        "view_gcn_policy": config.view_gcn_policy,
        "methods": [dataclasses.asdict(method) for method in run.methods],
        "tables": {str(table): [key for key in keys if key in {m.key for m in run.methods}]
                   for table, keys in TABLE_ORDER.items()},
        "sd": "sample SD (ddof=1) pooled over all seeds x surveys",
        "units": {"time_h": "h", "per_target_time_h": "h", "coverage_rate_km2_per_h": "km^2/h",
                  "classification_efficiency_per_h": "1/h", "*_km": "km", "dive_time_h": "h"},
        "metrics": run.summary,
        "per_seed": run.per_seed,
        "paper": {"table1": {k: {m: {"mean": v[0], "sd": v[1]} for m, v in row.items()}
                             for k, row in PAPER_TABLE_1.items()},
                  "table2": PAPER_TABLE_2},
        "assets": run.provenance,
        "lawnmower": lawnmower_summary(plan_lawnmower(config.survey), config.survey),
        "example_survey": {key: value for key, value in run.example.items() if key != "results"},
        "notes": notes,
        "comparison_notes": list(COMPARISON_NOTES),
        **provenance_record(device=config.device, argv=argv),
        "workers": run.provenance.get("workers", 1),
        "wall_time_s": round(run.wall_time_s, 3),
    }


def write_text(path: str | os.PathLike, text: str) -> Path:
    """Writes text atomically (temporary file beside it, then rename), creating parents."""
    return atomic_write_text(path, text)


def _caption(run: TablesRun, table: int, strategy: Strategy) -> str:
    config = run.config
    survey = config.survey
    strategy_text = "ASR (Algorithm 1)" if strategy is Strategy.ASR else "SR (survey, then reacquire)"
    views = "replayed test-split views" if config.views == "replay" else "live views rendered on demand"
    return (f"**Table {'I' if table == 1 else 'II'} (ours)**: preset `{config.preset}`, {strategy_text}, "
            f"{views}; mean ± SD over {len(config.seeds)} seed{'s' if len(config.seeds) != 1 else ''} x "
            f"{config.surveys} survey{'s' if config.surveys != 1 else ''} (AV: SD over targets), "
            f"N = {survey.target_count}, (H, W) = ({survey.region_height_m / 1e3:g} km, "
            f"{survey.region_width_m / 1e3:g} km). Best per column in bold, second best in italics.")


def write_outputs(run: TablesRun, out: str | os.PathLike, *, argv: Sequence[str] | None = None,
                  plots: bool = True) -> list[Path]:
    """Writes a run's tables, CSVs, JSON and plots, and regenerates ``REPRODUCTION.md``, all or nothing.

    ``out`` is usually a folder that also holds other files (the tracked ``results/``: READMEs, other
    presets' and live runs' files), so one rename of one folder cannot publish a run. Instead every
    file is first written into a locked staging folder inside ``out`` (same file system), then they
    are renamed into place under a journal written first (:func:`sonarsim.core.atomic.publish`). A
    failure before the journal (a full disk) leaves ``out`` as it was; a kill during the renames is
    finished by the next run or reader (:func:`finish_results`), so ``out`` never holds Table I of
    one run beside Table II of another. Staging folders of killed runs are removed by the next run.

    Args:
        run: what :func:`run_tables` returned.
        out: the results folder (``--out``); a preset other than ``paper`` writes into a subfolder.
        argv: the command line, recorded in the JSON.
        plots: also draw the two figures.

    Returns:
        The files written.
    """
    out = Path(out)
    folder = output_dir(out, run.config.preset)
    made = make_folders(folder)
    try:
        with staging_folder(out / "evaluate", legacy_prefixes=[".evaluate-"]) as staging:
            # staged at the path each file will have under ``out``: ``out/P`` is staged as ``staging/P``
            staged, record_path, record = _stage_outputs(run, staging / folder.relative_to(out), argv=argv,
                                                         plots=plots)
            reproduction = render_reproduction(out, replace={folder / record_path.name: record})
            staged.append(write_text(staging / "REPRODUCTION.md", reproduction))
            moves = [(path, out / path.relative_to(staging)) for path in staged]
            return publish(moves, journal_folder=out, remove=[staging])
    except OSError as error:
        remove_made_folders(made)
        raise OutputError(f"cannot write {folder}: {error.strerror or error}") from None
    except BaseException:
        remove_made_folders(made)
        raise


def finish_results(out: str | os.PathLike) -> None:
    """Finishes a ``planning evaluate`` publish into ``out`` that a kill cut short (every reader of a
    results folder calls it first): afterwards the folder holds one run's files, never two runs'."""
    finish_interrupted(out)


def _stage_outputs(run: TablesRun, folder: Path, *, argv: Sequence[str] | None,
                   plots: bool) -> tuple[list[Path], Path, dict[str, Any]]:
    """Writes a run's files into ``folder``; returns them, the result JSON's path and record."""
    config = run.config
    suffix = file_suffix(config.views)
    survey_count = len(config.seeds) * config.surveys
    written = []
    for strategy in config.strategies:
        tag = "" if strategy is Strategy.ASR else f"_{strategy}"
        summary = run.summary[str(strategy)]
        for table in (1, 2):
            caption = _caption(run, table, strategy)
            written.append(write_text(folder / f"table{table}{tag}{suffix}.md",
                                      format_table(summary, run.methods, table, caption=caption)))
            written.append(write_text(folder / f"table{table}{tag}{suffix}.csv",
                                      format_csv(summary, run.methods, table, survey_count=survey_count)))
    record = result_record(run, argv=argv)
    record_path = write_json(folder / f"evaluation{suffix}.json", record)
    written.append(record_path)
    if plots:
        first = config.strategies[0]
        written.append(plot_accuracy_vs_time(run.summary[str(first)], run.methods,
                                             folder / f"accuracy_vs_time{suffix}.png",
                                             title=f"{config.preset}, {first.upper()}, {config.views} views"))
        written.append(plot_trajectories(run.example, run.methods, config.survey, first,
                                         folder / f"trajectory{suffix}.png"))
    return written, record_path, record


def load_record(path: str | os.PathLike) -> dict[str, Any]:
    """Reads an ``evaluation.json`` written by :func:`write_outputs` (finishing an interrupted one)."""
    for folder in (Path(path).parent, Path(path).parent.parent):  # the paper preset's, another preset's
        finish_results(folder)
    with open(path) as stream:
        record = json.load(stream)
    if record.get("format") != RESULT_FORMAT:
        raise ConfigError(f"{path} is not a {RESULT_FORMAT} result")
    return record
