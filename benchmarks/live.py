"""The closed loop live: ``planning evaluate --views live`` end to end, timed.

    python benchmarks/live.py --device cuda --seeds 3 --surveys 100 --out results/performance
    python benchmarks/live.py --device cpu --seeds 1 --surveys 1 --target-count 2 \\
        --live-rays-per-bin 1 --live-along-track-rays 1 --out /tmp/live     # a CPU smoke run

Runs the paper preset's rows (those whose files the assets folder holds unless ``--methods``, as
``planning evaluate --methods available``; ``rows_left_out`` names the others) over seeds x surveys with live views
(``planning.evaluation.experiment.run_tables``, the shipped assets unless ``--assets``): at each
decision step the views due in all surveys and rows of a group (``--batch-scenes`` scenes resident
at once) are rendered in one launch and the V-QF decisions due made in padded batches
(``planning.evaluation.classified.decide_ahead``). Writes
``OUT/live_<cpu, h100, ...>.json`` atomically with ``wall_s`` (the whole evaluation, loading
included), ``views_rendered``, ``views_per_s`` (views over ``wall_s``), the seconds spent
rendering and encoding OID views and rendering and classifying the Single Pass row's survey crops
(one swath render per contact: ``sonarsim.survey.views``), computing the class probabilities and
the V-QF and IMVP decisions (``decision_s``, with their counts, less any views rendered inside
them; ``vqf_forwards``, the padded V-QF forwards that made them), the host work around them
(``stage_s``: ``load`` of assets, models and renderer; ``targets``, the layouts and scenes drawn;
``geometry``, contacts and OID rings; ``chain_walk``, asking every row's policy ahead of the
flights; ``flights``, the SR/ASR routes; ``classify_and_metrics``; each less the timers above inside
it), ``rest_s`` (the wall time none of these holds: table building, provenance), the launches and
decision steps, ``device_name``, ``commit`` and the provenance record.
``--compare-unbatched`` also runs the same evaluation rendering each view when first asked for,
one survey at a time (``LiveOptions(batch_scenes=None)``), and records its wall time and whether
the two runs' tables (every strategy, Markdown and CSV) are byte-identical; keep it to a few
surveys, the unbatched run is the slow one.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time
from pathlib import Path


def _device_names(device: str) -> tuple[str, str]:
    """The device's name and the file suffix: ('NVIDIA H100 80GB HBM3', 'h100'), or the CPU's model and 'cpu'."""
    import torch

    from sonarsim.core.provenance import cpu_model, device_short_name

    if not device.startswith("cuda"):
        return f"{cpu_model()} ({os.cpu_count()} cores)", "cpu"
    name = torch.cuda.get_device_name(torch.device(device))
    return name, device_short_name(device, name)


def _tables_text(run) -> dict[str, str]:
    """Every table of a run as ``planning evaluate`` writes it (Markdown and CSV, per strategy)."""
    from planning.evaluation.experiment import _caption
    from planning.evaluation.tables import format_csv, format_table

    config = run.config
    survey_count = len(config.seeds) * config.surveys
    text = {}
    for strategy in config.strategies:
        summary = run.summary[str(strategy)]
        for table in (1, 2):
            name = f"table{table}_{strategy}"
            text[name + ".md"] = format_table(summary, run.methods, table, caption=_caption(run, table, strategy))
            text[name + ".csv"] = format_csv(summary, run.methods, table, survey_count=survey_count)
    return text


def _rows(args: argparse.Namespace) -> tuple[tuple[str, ...], list[str]]:
    """(the rows to run, the paper's rows left out): ``--methods``, or every row the assets allow."""
    from planning.evaluation.assets import default_assets_dir
    from planning.evaluation.experiment import available_method_keys
    from planning.evaluation.tables import paper_methods

    if args.methods:
        return tuple(args.methods), []
    present, missing = available_method_keys(paper_methods(), Path(args.assets) if args.assets else default_assets_dir(),
                                             live=True)
    return tuple(present), missing


def _evaluate(args: argparse.Namespace, batch_scenes: int | None, rows: tuple[str, ...]):
    """One live evaluation at the benchmark's settings; returns (run, seconds)."""
    from planning import SurveyConfig
    from planning.evaluation.assets import default_assets_dir
    from planning.evaluation.experiment import LiveOptions, TablesConfig, run_tables

    survey = SurveyConfig.paper()
    if args.target_count is not None:
        survey = dataclasses.replace(survey, target_count=args.target_count)
    config = TablesConfig(
        survey=survey, seeds=tuple(range(args.seeds)), surveys=args.surveys, views="live", method_keys=rows,
        assets_dir=Path(args.assets) if args.assets else default_assets_dir(), device=args.device, progress=False,
        live=LiveOptions(image_size=args.live_image_size, rays_per_bin=args.live_rays_per_bin,
                         along_track_rays=args.live_along_track_rays, batch_scenes=batch_scenes,
                         views_per_launch=args.views_per_launch))
    started = time.perf_counter()
    run = run_tables(config)
    return run, time.perf_counter() - started


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--device", default="cuda", help="torch and Warp device (cpu, cuda)")
    parser.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1")
    parser.add_argument("--surveys", type=int, default=100, help="surveys per seed")
    parser.add_argument("--target-count", type=int, default=None, help="targets per survey (unset: the preset's)")
    parser.add_argument("--methods", nargs="*", default=None, help="table rows (unset: every row the assets allow)")
    parser.add_argument("--assets", default=None, help="assets folder (unset: the shipped assets)")
    parser.add_argument("--batch-scenes", type=int, default=1024, help="scenes resident on the device at once")
    parser.add_argument("--views-per-launch", type=int, default=4096, help="most views one render launch holds")
    parser.add_argument("--live-image-size", type=int, default=None, help="unset: the training data's")
    parser.add_argument("--live-rays-per-bin", type=int, default=None, help="unset: the training data's")
    parser.add_argument("--live-along-track-rays", type=int, default=None, help="unset: the training data's")
    parser.add_argument("--compare-unbatched", action="store_true",
                        help="also run unbatched and record whether the tables are byte-identical")
    parser.add_argument("--out", default="results/performance", help="folder for live_<gpu>.json")
    args = parser.parse_args(argv)
    if args.seeds < 1 or args.surveys < 1:
        print("error: --seeds and --surveys must be >= 1", file=sys.stderr)
        return 2
    from sonarsim.core.errors import run_command

    return run_command(lambda parsed: _run(parsed, argv), args)


def _run(args: argparse.Namespace, argv: list[str] | None = None) -> int:
    import logging

    import warp as wp

    from sonarsim.core.atomic import atomic_write_json
    from sonarsim.core.provenance import provenance_record

    wp.config.log_level = logging.WARNING  # as planning's CLI: no Warp banner in the output
    device_name, suffix = _device_names(args.device)
    shown = argv if argv is not None else sys.argv[1:]
    rows, left_out = _rows(args)
    run, wall_s = _evaluate(args, args.batch_scenes, rows)
    live = run.provenance["live"]
    record = {
        "command": "python benchmarks/live.py " + shlex.join(shown),
        "device_name": device_name,
        **provenance_record(device=args.device, argv=[sys.argv[0], *shown]),
        "rows": len(run.methods),
        "rows_left_out": left_out,
        "surveys": args.seeds * args.surveys,
        "target_count": run.config.survey.target_count,
        "wall_s": round(wall_s, 3),
        "views_rendered": live["views_rendered"],
        "views_per_s": round(live["views_rendered"] / wall_s, 1),
        "render_s": live["render_s"],
        "encode_s": live["encode_s"],
        "survey_crops_s": live["survey_crops_s"],
        "decision_s": live["decision_s"],  # computing class probabilities, V-QF and IMVP actions
        "decisions": live["decisions"],
        "vqf_forwards": live["batching"]["vqf_forwards"],
        "stage_s": live["stage_s"],
        "rest_s": round(wall_s - sum(live["stage_s"].values()) - sum(live["decision_s"].values()) - live["render_s"]
                        - live["encode_s"] - live["survey_crops_s"], 3),
        "render_launches": live["render_launches"],
        "decision_steps": live["batching"]["decision_steps"],
        "batch_scenes": args.batch_scenes,
        "views_per_launch": args.views_per_launch,
        "sonar_summary": live["sonar_summary"],
    }
    if args.compare_unbatched:
        reference, reference_s = _evaluate(args, None, rows)
        record["unbatched_wall_s"] = round(reference_s, 3)
        record["unbatched_render_launches"] = reference.provenance["live"]["render_launches"]
        record["tables_identical"] = _tables_text(run) == _tables_text(reference)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    path = atomic_write_json(out / f"live_{suffix}.json", record)
    print(f"{record['rows']} rows x {record['surveys']} surveys live on {device_name}: {wall_s:.1f} s, "
          f"{record['views_rendered']} views ({record['views_per_s']:.0f} views/s), {record['render_launches']} "
          f"launches" + (f"; unbatched {record['unbatched_wall_s']:.1f} s, tables identical: "
                         f"{record['tables_identical']}" if args.compare_unbatched else "") + f" -> {path}")
    return 0 if record.get("tables_identical", True) else 1


if __name__ == "__main__":
    sys.exit(main())
