"""The paper's Tables I and II from one call: seeds x surveys x methods, metrics, result files.

Protocol (each choice also recorded in the result JSON's ``notes``):

- Seeding, as ``planning.evaluate``: for seed s, ``np.random.default_rng(s).spawn(surveys)`` gives
  one generator per survey. It first draws the N target positions uniformly in the region (so the
  layouts are those of ``python -m planning survey`` with the same seeds), then the N targets: N
  distinct rows of the test split's feature tables (replayed views; rows repeat across surveys),
  or N new random scenes (live views, ``planning.live``). Its seed sequence seeds the policies;
  target i of a survey gets its own child generator, so every RAND1 row draws the same views, and
  SR and ASR capture the same views of the same target.
- Every row flies the same survey with the planner (``planning.asr.simulate_survey``): the first
  view of each contact is its closest OID leg (slot 0); later views come from the row's policy;
  the row's classifier decides at STOP on the views captured, in capture order
  (``planning.classified``). Rows that share a policy share the simulated survey.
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
per-method mean and SD, per-seed summaries, wall time), ``accuracy_vs_time.png``,
``trajectory.png``, and ``REPRODUCTION.md`` at the top (``planning.reproduction``). Every file is
written atomically.
"""

from __future__ import annotations

import dataclasses
import datetime
import json
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ._io import atomic_write_text
from .asr import Strategy, SurveyResult, simulate_survey
from .assets import (
    AssetLayout,
    classifier_summary,
    default_assets_dir,
    display_path,
    load_assets,
    policy_summary,
)
from .config import SurveyConfig
from .errors import ConfigError
from .evaluate import COMPARISON_NOTES, git_commit, lawnmower_summary, random_layout, survey_metrics, write_json
from .lawnmower import plan_lawnmower
from .metrics import mean_sd, summarize
from .tables import (
    PAPER_TABLE_1,
    PAPER_TABLE_2,
    TABLE_ORDER,
    Method,
    format_csv,
    format_table,
    paper_methods,
    select_methods,
)

RESULT_FORMAT = "planning.tables/1"
"""Format tag of ``evaluation.json``."""
VIEWS_MODES = ("replay", "live")
"""Where views come from: the test split's feature tables, or the simulator on demand."""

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
    "Single Pass LM: no reacquisition; the SV classifier classifies the closest OID leg's view, which "
    "stands for the survey-line image (not in the dataset; a survey-line view at HFB 10 m and up to 50 m "
    "range would be coarser).",
    "RAND / RAND1: slot 0 then a count drawn uniformly in 1..K and random other slots; all RAND1 rows "
    "share their draws.",
    "RAND2: random slots, as many as GMVATR + AVG + V-QF takes for that target from that first leg, for "
    "both classifiers (the paper's RAND2 rows both have AV 1.18, GMVATR + AVG + V-QF's).",
    "V-QF: masked greedy Q of learn.dqn's network on the captured views' frozen features, angles from "
    "the first view; STOP or all K ends the reacquisition.",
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
class LiveOptions:
    """Live views: overrides of the sonar the checkpoints were trained with (for cheap CPU runs)."""

    image_size: int | None = None
    """Pixels per side of a rendered view (None: the training data's)."""
    rays_per_bin: int | None = None
    """Fan rays per range bin (None: the training data's)."""
    along_track_rays: int | None = None
    """Along-track rays per ping (None: the training data's)."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready fields."""
        return dataclasses.asdict(self)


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
    """View-GCN's views: ``vqf`` (GMVATR + AVG V-QF's choices) or ``rand1``."""
    assets_dir: Path = field(default_factory=default_assets_dir)
    """The assets folder."""
    device: str = "cpu"
    """torch device of the models; in live mode also the renderer's."""
    live: LiveOptions = field(default_factory=LiveOptions)
    """Live views only: sonar overrides."""
    progress: bool = True
    """Show a progress bar over surveys x methods (stderr)."""

    def __post_init__(self) -> None:
        if isinstance(self.surveys, bool) or not isinstance(self.surveys, int) or self.surveys < 1:
            raise ConfigError(f"--surveys must be >= 1 (got {self.surveys!r})")
        if not self.seeds:
            raise ConfigError("--seeds must be >= 1")
        if self.views not in VIEWS_MODES:
            raise ConfigError(f"--views must be replay or live (got {self.views!r})")
        if not self.strategies:
            raise ConfigError("run at least one strategy")
        object.__setattr__(self, "strategies", tuple(Strategy(s) for s in self.strategies))
        object.__setattr__(self, "assets_dir", Path(self.assets_dir))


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

    from .classified import ReplayBank, classify_survey, make_view_policy, survey_items

    started = time.perf_counter()
    methods = select_methods(paper_methods(view_gcn_policy=config.view_gcn_policy), config.method_keys)
    classifier_kinds = list(dict.fromkeys(kind for method in methods for kind in method.classifier_kinds))
    policy_kinds = list(dict.fromkeys(kind for method in methods for kind in method.policy_kinds))
    live = config.views == "live"
    assets = load_assets(config.assets_dir, classifier_kinds=classifier_kinds,
                         table_kinds=() if live else classifier_kinds, policy_kinds=policy_kinds,
                         device=config.device)
    if live:
        from .live import LiveBank

        bank = LiveBank(assets, config.survey, config.live, device=config.device,
                        prefetch_ring=any(method.policy == "exh" for method in methods))
    else:
        bank = ReplayBank(assets, device=config.device)
    survey_config = config.survey
    if bank.view_count != survey_config.view_count:
        raise ConfigError(f"the classifiers see K = {bank.view_count} views per target, the survey flies "
                          f"K = {survey_config.view_count}: pass --view-count {bank.view_count}")

    plan = plan_lawnmower(survey_config)
    strategies = config.strategies
    policies = _policy_order(methods)
    by_policy = {key: [m for m in methods if m.policy == key] for key in policies}
    rows = {str(s): {m.key: [] for m in methods} for s in strategies}
    views = {str(s): {m.key: [] for m in methods} for s in strategies}
    per_seed: dict[str, dict[str, dict[str, Any]]] = {str(s): {m.key: {} for m in methods} for s in strategies}
    example: dict[str, Any] = {}
    total = len(config.seeds) * config.surveys * len(methods)
    with tqdm(total=total, desc=f"{config.preset} {config.views}", unit="row", disable=not config.progress,
              file=sys.stderr) as bar:
        for seed in config.seeds:
            seed_rows = {str(s): {m.key: [] for m in methods} for s in strategies}
            seed_views = {str(s): {m.key: [] for m in methods} for s in strategies}
            for survey_index, generator in enumerate(np.random.default_rng(seed).spawn(config.surveys)):
                layout = random_layout(survey_config, generator)
                targets = bank.draw_targets(generator, survey_config.target_count)
                policy_seed = generator.bit_generator.seed_seq
                results: dict[tuple[str, Strategy], SurveyResult] = {}
                for key in policies:
                    policy = make_view_policy(key, bank, targets)
                    for strategy in strategies:
                        results[key, strategy] = simulate_survey(strategy, layout, policy, survey_config, plan=plan,
                                                                 policy_seed=policy_seed)
                # One batched classifier call per classifier and survey; the rows then hit the cache.
                for kind in classifier_kinds:
                    items = [item for method in methods if method.classifier == kind for strategy in strategies
                             for item in survey_items(results[method.policy, strategy], targets, bank.view_count)[1]]
                    bank.warm(kind, items)
                for key in policies:
                    for method in by_policy[key]:
                        for strategy in strategies:
                            result = results[key, strategy]
                            y_true, y_pred = classify_survey(bank, targets, method, result)
                            seed_rows[str(strategy)][method.key].append(
                                survey_metrics(result, survey_config, y_true=y_true, y_pred=y_pred))
                            seed_views[str(strategy)][method.key].extend(result.view_counts.tolist())
                        bar.update(1)
                if not example:
                    example = _example(seed, survey_index, layout, targets, results, methods, bank)
                bank.end_survey()
            for strategy in map(str, strategies):
                for method in methods:
                    rows[strategy][method.key].extend(seed_rows[strategy][method.key])
                    views[strategy][method.key].extend(seed_views[strategy][method.key])
                    per_seed[strategy][method.key][str(seed)] = {
                        **summarize(seed_rows[strategy][method.key]),
                        "views_over_targets": mean_sd(seed_views[strategy][method.key]),
                    }
    summary = {s: {key: {**summarize(values), "views_over_targets": mean_sd(views[s][key])}
                   for key, values in by_method.items()} for s, by_method in rows.items()}
    provenance = _provenance(assets, bank, live)
    return TablesRun(config, methods, summary, per_seed, example, provenance, time.perf_counter() - started)


def _example(seed, survey_index, layout, targets, results, methods, bank) -> dict[str, Any]:
    """The first survey, kept for the trajectory plot and the JSON."""
    from .classified import classify_survey, ring_of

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
        "classifiers": {kind: classifier_summary(sidecar) for kind, sidecar in assets.classifier_sidecars.items()},
        "policies": {kind: policy_summary(sidecar) for kind, sidecar in assets.policy_sidecars.items()},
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
        from .live import LIVE_NOTES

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
        "commit": git_commit(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": config.device,
        "wall_time_s": round(run.wall_time_s, 3),
        "argv": list(argv) if argv is not None else None,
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
    """Writes a run's tables, CSVs, JSON and plots, then regenerates ``REPRODUCTION.md``.

    Args:
        run: what :func:`run_tables` returned.
        out: the results folder (``--out``); a preset other than ``paper`` writes into a subfolder.
        argv: the command line, recorded in the JSON.
        plots: also draw the two figures.

    Returns:
        The files written.
    """
    from .reproduction import write_reproduction

    config = run.config
    folder = output_dir(out, config.preset)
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
    written.append(write_json(folder / f"evaluation{suffix}.json", record))
    if plots:
        from .figures import plot_accuracy_vs_time, plot_trajectories

        first = config.strategies[0]
        written.append(plot_accuracy_vs_time(run.summary[str(first)], run.methods,
                                             folder / f"accuracy_vs_time{suffix}.png",
                                             title=f"{config.preset}, {first.upper()}, {config.views} views"))
        written.append(plot_trajectories(run.example, run.methods, config.survey, first,
                                         folder / f"trajectory{suffix}.png"))
    written.append(write_reproduction(out))
    return written


def load_record(path: str | os.PathLike) -> dict[str, Any]:
    """Reads an ``evaluation.json`` written by :func:`write_outputs`."""
    with open(path) as stream:
        record = json.load(stream)
    if record.get("format") != RESULT_FORMAT:
        raise ConfigError(f"{path} is not a {RESULT_FORMAT} result")
    return record
