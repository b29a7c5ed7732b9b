"""Survey-geometry side scan throughput: the paper's whole lawnmower, and a 100 m segment of a line.

    python benchmarks/swath.py --device cuda --out results/performance      # swath_gpu.json
    python benchmarks/swath.py --device cpu --out results/performance --segment-only   # swath_cpu.json
    python benchmarks/swath.py --device cpu --out /tmp/swath --region-m 200 100 --rays-per-bin 1  # 2 lines of 100 m

Measures, at the renderer's defaults (50 m range, 10 m height from bottom, 2 m/s, 5 cm bins,
2 rays per bin, vehicle motion, 16 random targets):

- ``survey_wall_s``: the paper's lawnmower (``planning.evaluation.survey_plan``: 12 lines of 1.2 km, both
  sides) rendered end to end into a new Zarr survey store (tiles, rays, finalisation, copies to the
  host, compression and writes), after one warm-up ping has compiled the kernels; ``survey_split_s``
  says where that time went: ``render`` (tiles, casts, finalisation, up to the device's completion),
  ``copy`` (pixels and labels to the host), ``write_wait`` (the rendering thread waiting for the
  writer pool, the last writes included) and ``other`` (the rest: the store's setup, navigation,
  consolidated metadata, the rendering thread's own overhead); ``survey_write_busy_s`` is the
  writer pool's work summed over its ``survey_write_threads`` threads, overlapped with the render;
- ``line_wall_s``: a 100 m segment of one line (751 pings), rendered and copied to the host;
- ``pings`` (of the survey, or of the segment with ``--segment-only``), ``rays``,
  ``peak_device_memory_bytes`` (CUDA: Warp's memory pool high-water mark; CPU: the process's peak
  resident memory), ``device_name``, the provenance keys (``commit``, ``dirty``, ``device``, ``date_utc``, ``argv``,
  ``versions``), the config.

Results go to ``OUT/swath_<gpu|cpu>.json``, written as each part finishes, and a Markdown section
``OUT/swath_<gpu|cpu>.md`` that ``benchmarks/make_results.py`` includes in results/performance/README.md.
"""

from __future__ import annotations

import argparse
import logging
import resource
import sys
import tempfile
import time
from pathlib import Path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--device", choices=("cpu", "cuda"), default="cuda", help="Warp device")
    p.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "results" / "performance",
                   help="folder of swath_<gpu|cpu>.json")
    p.add_argument("--segment-only", action="store_true", help="skip the whole survey (CPU)")
    p.add_argument("--seed", type=int, default=0, help="survey seed")
    p.add_argument("--store-dir", type=Path, default=None, help="where the survey store is written (default: a temporary folder, removed)")
    p.add_argument("--region-m", type=float, nargs=2, default=None, metavar=("WIDTH", "HEIGHT"),
                   help="a smaller lawnmower of the paper's geometry (default: the paper's 1200 x 1200 m); "
                        "200 100 gives 2 lines of 100 m, which a CPU renders")
    p.add_argument("--rays-per-bin", type=int, default=None, help="fan rays per range bin (default: the renderer's)")
    p.add_argument("--write-threads", type=int, default=None, help="writer threads of the store (default: sonarsim.survey.store.WRITE_THREADS, at most the cores)")
    return p.parse_args(argv)


def _peak_memory(device) -> int:
    import warp as wp

    if device.is_cuda:
        return int(wp.get_mempool_used_mem_high(device))
    return int(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss) * 1024


def markdown(record: dict) -> str:
    """The results/performance/README.md section of one run."""
    def cell(value, digits=1):
        return "-" if value is None else f"{value:,.{digits}f}"

    config = record["config"]
    survey = record["survey"]
    memory = record.get("peak_device_memory_bytes")
    on_cpu = record["device_name"].startswith("cpu")
    what = "peak resident memory of the process" if on_cpu else "Warp memory pool high-water mark"
    return "\n".join([
        f"## Survey-geometry swath ({record['device_name']})", "",
        f"The paper's lawnmower ({survey['lines']} lines of {survey['line_length_m']:g} m, both sides, "
        f"{config['range_m']:g} m range, HFB {config['altitude_m']:g} m, {config['speed_mps']:g} m/s, a ping every "
        f"{config['ping_period_s'] * 1000:.1f} ms = {config['ping_spacing_m'] * 100:.1f} cm, {config['bin_count']} bins of "
        f"{config['bin_size_m'] * 100:g} cm per side, {config['rays_per_bin']} x {config['along_track_rays']} rays per bin, "
        f"{survey['targets']} targets) rendered end to end into a Zarr survey store, and a 100 m segment of one line "
        "(`benchmarks/swath.py`).", "",
        "| device | survey wall s | survey pings | 100 m segment wall s | segment pings | peak memory |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
        f"| {record['device_name']} | {cell(record.get('survey_wall_s'))} | "
        f"{record['pings'] if record.get('survey_wall_s') is not None else '-'} | {cell(record['line_wall_s'], 2)} | "
        f"{record['line_pings']} | {cell(memory / 2**20 if memory else None, 0)} MiB |", "",
        *([f"Where the survey's time went (`survey_split_s`): "
           + ", ".join(f"{name.replace('_', ' ')} {value:.2f} s" for name, value in record["survey_split_s"].items())
           + f"; the writer pool worked {record['survey_write_busy_s']:.2f} s over {record['survey_write_threads']} "
           "threads beside the render.", ""] if record.get("survey_split_s") else []),
        f"Peak memory: {what}. Commit `{record['commit']}`, {record['date_utc']} (`swath_{record['_kind']}.json`).", ""])


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.region_m is not None and min(args.region_m) <= 0:
        print("error: --region-m WIDTH HEIGHT must be positive [m]", file=sys.stderr)
        return 2
    for flag in ("rays_per_bin", "write_threads"):
        if getattr(args, flag) is not None and getattr(args, flag) < 1:
            print(f"error: --{flag.replace('_', '-')} must be >= 1", file=sys.stderr)
            return 2
    import dataclasses

    import warp as wp

    wp.config.log_level = logging.WARNING
    from planning.config import SurveyConfig
    from planning.evaluation.survey_plan import lawnmower_plan_json, swath_config_for
    from sonarsim.core.atomic import atomic_write_json, atomic_write_text, written_together
    from sonarsim.core.provenance import provenance_record
    from sonarsim.survey.spec import spec_from_dict
    from sonarsim.survey.render import SwathRenderer
    from sonarsim.survey.store import render_survey

    device = wp.get_device("cuda:0" if args.device == "cuda" else "cpu")
    kind = "gpu" if device.is_cuda else "cpu"
    out_file = args.out / f"swath_{kind}.json"
    survey = SurveyConfig.paper()
    if args.region_m is not None:
        survey = dataclasses.replace(survey, region_width_m=args.region_m[0], region_height_m=args.region_m[1])
    config = swath_config_for(survey, **({} if args.rays_per_bin is None else {"rays_per_bin": args.rays_per_bin}))
    spec = spec_from_dict(lawnmower_plan_json(survey, seed=args.seed))
    provenance = provenance_record(device=str(device), argv=sys.argv)  # also the store's, made before the timer
    record = {
        "device_name": device.name if device.is_cuda else f"cpu ({device.name})",
        **provenance,
        "config": config.to_dict(),
        "survey": {"lines": len(spec.lines), "line_length_m": spec.lines[0].length_m, "targets": len(spec.targets)},
        "survey_wall_s": None, "line_wall_s": None, "pings": None, "rays": None, "peak_device_memory_bytes": None,
    }

    def save() -> None:
        with written_together(out_file, out_file.with_suffix(".md")) as (js, md):
            atomic_write_json(js, record)
            atomic_write_text(md, markdown({**record, "_kind": kind}))

    # Warm-up: compile (or load) the kernels on one ping.
    started = time.perf_counter()
    renderer = SwathRenderer(config, spec, device=device)
    list(renderer.render_line(0, ping_count=1))
    wp.synchronize_device(device)
    record["warmup_s"] = round(time.perf_counter() - started, 3)

    # A 100 m segment of the first line, from its middle.
    segment = 100.0
    line_pings = spec.lines[0].ping_count(config)
    count = min(int(segment / config.ping_spacing_m) + 1, line_pings)  # a shorter line (--region-m): all of it
    first = min(line_pings // 2, line_pings - count)
    started = time.perf_counter()
    rays = sum(block.ray_count for block in renderer.render_line(0, first_ping=first, ping_count=count))
    wp.synchronize_device(device)
    record.update(line_wall_s=round(time.perf_counter() - started, 3), line_pings=count, line_rays=rays,
                  pings=count, rays=rays, peak_device_memory_bytes=_peak_memory(device))
    save()
    print(f"100 m segment: {count} pings in {record['line_wall_s']:.2f} s on {record['device_name']}")

    if not args.segment_only:
        with tempfile.TemporaryDirectory(dir=args.store_dir) as folder:
            started = time.perf_counter()
            summary = render_survey(spec, config, Path(folder) / "survey.zarr", device=device, renderer=renderer,
                                    progress=True, write_threads=args.write_threads, provenance=provenance)
            wp.synchronize_device(device)
            wall_s = time.perf_counter() - started
            split = {"render": summary.render_s - summary.copy_s, "copy": summary.copy_s,
                     "write_wait": summary.write_wait_s}
            split["other"] = wall_s - sum(split.values())
            record.update(survey_wall_s=round(wall_s, 3), pings=summary.pings,
                          rays=summary.rays, survey_render_s=round(summary.render_s, 3),
                          survey_split_s={k: round(v, 3) for k, v in split.items()},
                          survey_write_busy_s=round(summary.write_s, 3), survey_write_threads=summary.write_threads,
                          survey_setup_s=round(summary.setup_s, 3), survey_finish_s=round(summary.finish_s, 3),
                          peak_device_memory_bytes=_peak_memory(device), pings_per_s=round(summary.pings / wall_s, 1),
                          survey_flight_h=round(sum(l.length_m for l in spec.lines) / config.speed_mps / 3600, 3))
        save()
        print(f"survey: {summary.pings} pings ({len(spec.lines)} lines) in {record['survey_wall_s']:.1f} s: "
              + ", ".join(f"{k} {v:.2f} s" for k, v in record["survey_split_s"].items())
              + f"; writer pool busy {record['survey_write_busy_s']:.2f} s over {summary.write_threads} threads")
    print(out_file)
    return 0


if __name__ == "__main__":
    sys.exit(main())
