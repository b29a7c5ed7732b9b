"""Command line: ``python -m planning survey|evaluate|presets|swath-plan|survey-views``.

Example (the paper's exhaustive baseline, 3 seeds x 100 surveys, a few seconds)::

    python -m planning survey --preset paper --policy exhaustive --seeds 3 --surveys 100 \\
        --out results/paper-exhaustive.json --plot results/paper-exhaustive.png

Every row of the paper's Tables I and II from the shipped checkpoints (``planning.evaluation.experiment``)::

    python -m planning evaluate --preset paper --seeds 3 --surveys 100 --out results/reproduction/
    python -m planning evaluate --preset authors-code --out results/reproduction/   # into results/reproduction/authors-code/
    python -m planning evaluate --views live --seeds 1 --surveys 2 --out live/   # rendered live

Bad input prints one line ``error: ...`` to stderr and exits 2, without a traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core import argtypes
from sonarsim.core.atomic import atomic_write_files, check_output_path, written_together
from sonarsim.core.errors import ConfigError, ProjectError, run_command
from sonarsim.core.interrupt import run_main
from sonarsim.core.limits import check_worker_processes

from planning import plot
from planning.config import PRESETS, SurveyConfig, describe_presets
from planning.errors import LayoutError
from planning.evaluate import evaluate
from planning.evaluation.survey_plan import check_plan_size, write_lawnmower_plan
from planning.evaluation.survey_record import result_record, write_json
from planning.evaluation.survey_views import accuracy_report, bank_path, build_survey_view_bank
from planning.evaluation.tables import paper_methods
from planning.limits import check_live_rendering, check_survey_size
from planning.policies import POLICY_NAMES, make_policy
from planning.survey_model import Strategy
from learn.core.errors import LearnError


#: The flag that sets each config field an error may name: the library speaks in fields (the
#: evaluation's ``TablesConfig``, ``make_policy``'s ``k``), ``run_command`` writes them as these flags.
FIELD_FLAGS = {"surveys": "--surveys", "seeds": "--seeds", "views": "--views", "workers": "--workers",
               "gpus_per_worker": "--gpus-per-worker", "k": "--k", "target_count": "--target-count",
               "view_count": "--view-count", "device": "--device", "assets_path": "--assets",
               "live_image_size": "--live-image-size", "live_rays_per_bin": "--live-rays-per-bin",
               "live_along_track_rays": "--live-along-track-rays"}


class _Parser(argparse.ArgumentParser):
    """Reports usage errors as one line, like every other user mistake."""

    def error(self, message: str) -> None:  # noqa: D401 - argparse's hook
        sys.stderr.write(f"error: {message}\n")
        raise SystemExit(2)


def build_parser() -> argparse.ArgumentParser:
    """The ``planning`` argument parser, with its subcommands."""
    formatter = argtypes.HelpFormatter
    parser = _Parser(
        prog="python -m planning", description=__doc__.splitlines()[0], formatter_class=formatter
    )
    parser.add_argument("--version", action="version", version=f"sonarsim {__version__} (planning)")
    commands = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    survey = commands.add_parser(
        "survey",
        help="simulate seeds x surveys of random layouts and write metrics as JSON",
        description="Simulate SR and ASR surveys of random target layouts; write mean +- SD "
        "of the metrics that need no classifier (time, views, coverage rate).",
        formatter_class=formatter,
    )
    survey.add_argument("--preset", choices=list(PRESETS), default="paper", help="survey parameters")
    survey.add_argument("--policy", choices=POLICY_NAMES, default="exhaustive", help="view policy")
    survey.add_argument(
        "--k", type=int, default=None,
        help="views per target for first-k / random-k (random-k without it: random count 1..K)",
    )
    survey.add_argument(
        "--strategy", choices=[str(s) for s in Strategy], default="asr",
        help="whose metrics go under 'metrics' (SR and ASR are both run and recorded)",
    )
    survey.add_argument("--seeds", type=int, default=3, help="number of seeds: --seed, --seed + 1, ...")
    survey.add_argument("--surveys", type=int, default=100, help="surveys per seed")
    survey.add_argument("--seed", type=argtypes.seed, default=0, help="first seed")
    survey.add_argument("--out", type=argtypes.path_text, default="results/survey.json", help="JSON result (folders made)")
    survey.add_argument("--plot", type=argtypes.path_text, default=None, help="also draw the first survey (SR, ASR) to PNG")
    survey.add_argument(
        "--targets-csv", default=None, help="fixed layout for every survey: CSV, header x_m,y_m"
    )
    survey.add_argument("--device", choices=["cpu"], default="cpu", help="planning runs on numpy")
    survey.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    overrides = survey.add_argument_group("overrides of the preset (default: the preset's value)")
    overrides.add_argument("--target-count", type=int, default=None, help="N, targets per survey")
    overrides.add_argument("--view-count", type=int, default=None, help="K, OID legs per target")
    overrides.add_argument("--speed-mps", type=argtypes.finite_float, default=None, help="horizontal speed [m/s]")
    overrides.add_argument(
        "--vertical-speed-mps", type=argtypes.finite_float, default=None,
        help="dive speed [m/s] (unset: dives not modelled)",
    )
    overrides.add_argument("--nadir-gap-m", type=argtypes.finite_float, default=None, help="nadir gap half-width [m]")

    _add_evaluate(commands, formatter)

    commands.add_parser(
        "presets", help="print every field of every preset side by side", formatter_class=formatter
    )
    _add_swath_plan(commands, formatter)
    _add_survey_views(commands, formatter)
    return parser


def _add_evaluate(commands, formatter) -> None:
    """The ``evaluate`` subcommand: the paper's Tables I and II from the shipped assets."""
    from planning.evaluation.assets import default_assets_dir

    evaluate = commands.add_parser(
        "evaluate",
        help="every row of the paper's Tables I and II: tables, CSV, JSON, plots, REPRODUCTION.md",
        description="Run every method of the paper's Tables I and II over seeds x surveys of N test targets "
        "(classifiers and V-QF policies from --assets) and write table1.md, table2.md, CSV, evaluation.json, "
        "plots and REPRODUCTION.md under --out.",
        formatter_class=formatter,
    )
    evaluate.add_argument("--preset", choices=[*PRESETS, "all"], default="paper",
                          help="survey parameters; 'all' runs every preset (others go to OUT/<preset>/)")
    evaluate.add_argument("--seeds", type=int, default=3, help="number of seeds: --seed, --seed + 1, ...")
    evaluate.add_argument("--surveys", type=int, default=100, help="surveys per seed")
    evaluate.add_argument("--seed", type=argtypes.seed, default=0, help="first seed")
    evaluate.add_argument("--out", type=argtypes.path_text, default="results/reproduction", help="results folder (made if missing)")
    evaluate.add_argument("--assets", default=str(default_assets_dir()),
                          help="folder of classifiers/, features/ and policies/")
    evaluate.add_argument("--strategy", choices=["asr", "sr", "both"], default="asr",
                          help="asr: Algorithm 1 (table1.md); sr: survey then reacquire (table1_sr.md)")
    evaluate.add_argument("--views", choices=["replay", "live"], default="replay",
                          help="replay the test split's feature tables, or render every view on demand")
    evaluate.add_argument("--device", default=None,
                          help="cpu, cuda or cuda:N: the models' device (live: also the renderer's); "
                               "default: cuda where available, else cpu")
    evaluate.add_argument("--methods", default="available",
                          help="comma-separated row keys to run (see planning.evaluation.tables); 'all': every row, "
                               "a missing file an error; 'available' (default): every row whose files --assets "
                               "holds, the others named")
    evaluate.add_argument("--view-gcn-policy", choices=["vqf", "own-vqf", "rand1"], default="vqf",
                          help="View-GCN's views: GMVATR + AVG V-QF's choices, its own V-QF "
                               "(policies/vqf-view-gcn.pt), or RAND1")
    evaluate.add_argument("--target-count", type=int, default=None,
                          help="N, targets per survey; unset: the preset's (16)")
    evaluate.add_argument("--view-count", type=int, default=None,
                          help="K, OID legs per target; unset: the preset's (6)")
    evaluate.add_argument("--live-image-size", type=argtypes.positive_int, default=None,
                          help="live: pixels per side of a view; unset: the training data's")
    evaluate.add_argument("--live-rays-per-bin", type=argtypes.positive_int, default=None,
                          help="live: fan rays per range bin; unset: the training data's")
    evaluate.add_argument("--live-along-track-rays", type=argtypes.positive_int, default=None,
                          help="live: along-track rays per ping; unset: the training data's")
    evaluate.add_argument("--workers", type=int, default=None,
                          help="W > 1 shares the surveys among W local Ray workers (same tables as one process); "
                               "unset: this process, or as many workers as a --ray cluster holds")
    evaluate.add_argument("--ray", default=None, metavar="ADDRESS",
                          help="join a running Ray cluster (e.g. auto), or 'local' to start one even for --workers 1")
    evaluate.add_argument("--gpus-per-worker", type=argtypes.finite_float, default=1.0,
                          help="with Ray on CUDA: share of a GPU each worker holds, in (0, 1]")
    evaluate.add_argument("--no-plots", action="store_true", help="skip the two figures")
    evaluate.add_argument("--no-progress", action="store_true", help="hide the progress bar")


def _add_swath_plan(commands, formatter) -> None:
    """The ``swath-plan`` subcommand of ``python -m planning``."""
    p = commands.add_parser(
        "swath-plan", formatter_class=formatter,
        help="write a preset's lawnmower as a survey plan for python -m sonarsim swath --plan",
        description="Write the lawnmower of a preset (lines in flight order, region, targets, seed, and the "
                    "survey's range, height from bottom and speed) as a JSON plan for python -m sonarsim swath.")
    p.add_argument("--preset", choices=list(PRESETS), default="paper", help="survey parameters")
    p.add_argument("--seed", type=argtypes.seed, default=0, help="survey seed (seabed, targets, motion, speckle)")
    p.add_argument("--target-count", type=int, default=None, help="random targets; unset: the preset's N")
    p.add_argument("--out", type=argtypes.path_text, required=True, metavar="FILE.json", help="the plan file")


def _swath_plan(args: argparse.Namespace) -> int:
    """``python -m planning swath-plan``: one line naming the file written."""
    if args.target_count is not None and args.target_count < 0:
        raise ConfigError(f"--target-count must be >= 0 (got {args.target_count})")
    try:
        check_output_path(args.out, what="--out")
        config = SurveyConfig.from_preset(args.preset)
        try:
            check_plan_size(config, target_count=args.target_count)
        except ProjectError as error:
            raise ConfigError(str(error).replace("target_count", "--target-count")) from None
        path = write_lawnmower_plan(args.out, config, seed=args.seed, target_count=args.target_count)
    except ProjectError as error:
        raise ConfigError(str(error)) from None
    print(path)
    return 0


def _add_survey_views(commands, formatter) -> None:
    """The ``survey-views`` subcommand of ``python -m planning``."""
    from planning.evaluation.assets import default_assets_dir

    p = commands.add_parser(
        "survey-views", formatter_class=formatter,
        help="make the survey-geometry view bank of the Single Pass LM row, and its accuracy by range",
        description="Render every test-split target's survey-geometry crop in each across-track range bin "
                    "(0-5 m, ..., 45-50 m) and store the SV classifier's probabilities (the bank replayed "
                    "evaluations read for the Single Pass LM row); --report writes the accuracy by range bin "
                    "beside the OID views'.")
    p.add_argument("--assets", default=str(default_assets_dir()), help="assets folder (sv checkpoint and feature table)")
    p.add_argument("--preset", choices=list(PRESETS), default="paper", help="survey geometry (range, HFB, speed)")
    p.add_argument("--out", type=argtypes.path_text, default=None, metavar="FILE.npz", help="the bank; unset: ASSETS/features/sv.survey-views.npz")
    p.add_argument("--report", type=argtypes.path_text, default=None, metavar="FILE.md", help="also write the accuracy by range bin here")
    p.add_argument("--rows", type=int, default=None, help="only the first N test targets (a small CPU bank)")
    p.add_argument("--device", default=None,
                   help="cpu, cuda or cuda:N (renderer and classifier); default: cuda where available, else cpu")
    p.add_argument("--no-progress", action="store_true", help="no progress lines")


def _survey_views(args: argparse.Namespace) -> int:
    """``python -m planning survey-views``: builds and writes the bank (and the report)."""
    import io

    from sonarsim.core.device import resolve_device

    from planning.evaluation.assets import load_assets

    if args.rows is not None and args.rows < 1:
        raise ConfigError(f"--rows must be >= 1 (got {args.rows})")
    out = Path(args.out) if args.out else bank_path(args.assets)
    try:
        check_output_path(out, what="--out")
        if args.report:
            check_output_path(args.report, what="--report")
        device = resolve_device(args.device)  # the one --device rule; cpu or cuda:N
        assets = load_assets(args.assets, classifier_kinds=["sv"], table_kinds=["sv"],
                             device="cuda" if device.startswith("cuda") else "cpu")
        bank = build_survey_view_bank(assets, SurveyConfig.from_preset(args.preset), rows=args.rows, device=device,
                                      progress=not args.no_progress)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **bank)
        files = {out: buffer.getvalue()}
        if args.report:
            files[Path(args.report)] = accuracy_report(bank).encode()
        print("\n".join(str(path) for path in atomic_write_files(files)))  # the bank and its report together
    except ProjectError as error:
        raise ConfigError(str(error)) from None
    return 0


def console_main() -> None:
    """The console script: :func:`main` under :func:`sonarsim.core.interrupt.run_main` (Ctrl-C at any
    moment: one line, exit 130)."""
    run_main(main)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m planning``; returns the exit status (``sonarsim.core.errors.run_command``:
    one ``error:`` line and 2 for a user mistake or a failed environment, 130 on Ctrl-C)."""
    args = build_parser().parse_args(argv)
    args.command_line = list(sys.argv[1:] if argv is None else argv)
    return run_command(_run, args, flags=FIELD_FLAGS)


def _run(args: argparse.Namespace) -> int:
    command_line = args.command_line
    try:
        if args.command == "presets":
            print(describe_presets())
            return 0
        if args.command == "evaluate":
            return _evaluate(args, command_line)
        if args.command == "swath-plan":
            return _swath_plan(args)
        if args.command == "survey-views":
            return _survey_views(args)
        return _survey(args, command_line)
    except ConfigError:
        raise  # already one line, naming its fields (run_command writes them as flags)
    except ValueError as error:  # numpy-level refusals of planning proper are user mistakes here
        raise ConfigError(str(error)) from None


def _survey(args: argparse.Namespace, argv: list[str]) -> int:
    config = SurveyConfig.from_preset(
        args.preset,
        target_count=args.target_count,
        view_count=args.view_count,
        speed_mps=args.speed_mps,
        vertical_speed_mps=args.vertical_speed_mps,
        nadir_gap_m=args.nadir_gap_m,
    )
    check_output_path(args.out, what="--out")
    if args.plot:
        check_output_path(args.plot, what="--plot")
    check_survey_size(config, seeds=args.seeds, surveys=args.surveys)
    policy = make_policy(args.policy, args.k)
    if args.k is not None and args.k > config.view_count:
        raise ConfigError(f"--k {args.k} exceeds the view count K = {config.view_count}")
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1 (got {args.seeds})")
    if args.surveys < 1:
        raise ConfigError(f"--surveys must be >= 1 (got {args.surveys})")
    layout = _read_layout(args.targets_csv) if args.targets_csv else None

    started = time.perf_counter()
    evaluation = evaluate(
        config,
        policy,
        seeds=[args.seed + i for i in range(args.seeds)],
        surveys=args.surveys,
        layout=layout,
        progress=not args.no_progress,
    )
    wall_time_s = time.perf_counter() - started
    record = result_record(
        evaluation, strategy=args.strategy, preset=args.preset, policy_k=args.k, argv=argv,
        wall_time_s=round(wall_time_s, 3),
    )
    with written_together(args.out, args.plot) as (json_path, plot_path):  # both or neither
        write_json(json_path, record)
        if plot_path:
            examples = [evaluation.examples[Strategy.SR], evaluation.examples[Strategy.ASR]]
            plot.plot_surveys(examples, config, plot_path)
    out = Path(args.out)
    time_h = record["metrics"]["time_h"]
    views = record["metrics"]["views_per_target"]
    print(
        f"{args.preset} {evaluation.policy_name} {args.strategy}: "
        f"T = {time_h['mean']:.3f} +- {time_h['sd']:.3f} h, "
        f"AV = {views['mean']:.2f} +- {views['sd']:.2f} "
        f"({record['survey_count']} surveys, {wall_time_s:.1f} s) -> {out}"
    )
    return 0


def _evaluate(args: argparse.Namespace, argv: list[str]) -> int:
    # Heavy modules (torch, torch_geometric, warp) load here, so that `survey` stays light.
    import warnings

    from planning.evaluation.experiment import LiveOptions, TablesConfig, output_dir, run_tables, write_outputs

    warnings.filterwarnings("ignore", message=r".*torch\.jit\.script.*deprecated", category=FutureWarning)
    if args.views == "live":  # as sonarsim's CLI: no Warp banner in the middle of the progress bar
        import logging

        import warp as wp

        wp.config.log_level = logging.WARNING
    if args.seeds < 1:
        raise ConfigError(f"--seeds must be >= 1 (got {args.seeds})")
    if args.surveys < 1:
        raise ConfigError(f"--surveys must be >= 1 (got {args.surveys})")
    check_output_path(Path(args.out) / "REPRODUCTION.md", what="--out")
    if args.ray in (None, "local"):  # a cluster elsewhere holds its own workers

        check_worker_processes(args.workers, "--workers")
    presets = list(PRESETS) if args.preset == "all" else [args.preset]
    device = _torch_device(args.device)  # unset: cuda where available, else cpu
    for preset in presets:  # every preset's size is checked before the first runs
        survey = SurveyConfig.from_preset(preset, target_count=args.target_count, view_count=args.view_count)
        check_survey_size(survey, seeds=args.seeds, surveys=args.surveys)
        if args.views == "live":
            check_live_rendering(views=args.seeds * args.surveys * survey.target_count * survey.view_count,
                                 image_size=args.live_image_size or 120,
                                 rays_per_pixel=(args.live_rays_per_bin or 4) * (args.live_along_track_rays or 4),
                                 device=device, workers=args.workers or 1)
    strategies = (Strategy.ASR, Strategy.SR) if args.strategy == "both" else (Strategy(args.strategy),)
    methods, left_out = None, None
    if args.methods == "available":
        from planning.evaluation.experiment import available_method_keys

        present, missing = available_method_keys(paper_methods(view_gcn_policy=args.view_gcn_policy), args.assets,
                                                 live=args.views == "live")
        if missing:  # said once every option has been checked (the configs below), before the work
            left_out = (f"left out {', '.join(missing)}: their files are not in {args.assets} "
                        "(--methods all makes a missing file an error)")
        methods = tuple(present)
    elif args.methods != "all":
        methods = tuple(key.strip() for key in args.methods.split(",") if key.strip())
    live = LiveOptions(args.live_image_size, args.live_rays_per_bin, args.live_along_track_rays)
    configs = [
        TablesConfig(
            survey=SurveyConfig.from_preset(preset, target_count=args.target_count,
                                            view_count=args.view_count),
            preset=preset,
            seeds=tuple(args.seed + i for i in range(args.seeds)),
            surveys=args.surveys,
            strategies=strategies,
            views=args.views,
            method_keys=methods,
            view_gcn_policy=args.view_gcn_policy,
            assets_dir=args.assets,
            device=device,
            live=live,
            progress=not args.no_progress,
            workers=args.workers,
            ray_address=args.ray,
            gpus_per_worker=args.gpus_per_worker,
        )
        for preset in presets
    ]
    if left_out:
        print(left_out, file=sys.stderr)
    for preset, config in zip(presets, configs):
        run = run_tables(config)
        write_outputs(run, args.out, argv=argv, plots=not args.no_plots)
        summary = run.summary[str(strategies[0])]
        ours = summary.get("gmvatr-avg+vqf") or next(iter(summary.values()))
        name = "GMVATR + AVG + V-QF" if "gmvatr-avg+vqf" in summary else next(iter(summary))
        surveys = len(config.seeds) * config.surveys
        print(f"{preset} {args.views} {strategies[0]}: {len(run.methods)} rows x {surveys} surveys in "
              f"{run.wall_time_s:.1f} s; {name}: accuracy {ours['accuracy']['mean']:.3f}, "
              f"T = {ours['time_h']['mean']:.3f} h, AV = {ours['views_per_target']['mean']:.2f} "
              f"-> {output_dir(args.out, preset)}")
    return 0


def _torch_device(name: str) -> str:
    """``--device`` checked against what torch has (one-line error for a missing CUDA device)."""
    from learn.core.runtime import resolve_device

    try:
        return str(resolve_device(name))
    except LearnError as error:
        raise ConfigError(str(error)) from None


def _read_layout(path: str) -> np.ndarray:
    """Target positions from a CSV with a header line ``x_m,y_m``: float64 [N, 2] [m]."""
    with open(path) as stream:
        header = stream.readline().strip().replace(" ", "")
        if header != "x_m,y_m":
            raise LayoutError(f"{path}: first line must be the header x_m,y_m (got {header!r})")
        with warnings.catch_warnings():  # an empty file is reported by validate_layout, once
            warnings.simplefilter("ignore")
            rows = np.loadtxt(stream, delimiter=",", ndmin=2)
    return rows
