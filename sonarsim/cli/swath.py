"""``python -m sonarsim swath``: render survey lines into a survey store, with PNG, XTF and mosaic.

The lines come from ``--line X0 Y0 X1 Y1`` (repeatable) or a plan file (``--plan FILE.json``, the
format of ``sonarsim.survey.spec.spec_from_dict``; ``planning.evaluation.survey_plan.write_lawnmower_plan`` writes
the paper's lawnmower as one). Every output path is checked before any rendering starts.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from sonarsim.cli.scenario import swath_from_scenario
from sonarsim.core.argtypes import finite_float, path_text, positive_float, seed
from sonarsim.core.device import resolve_device
from sonarsim.core.errors import ConfigError
from sonarsim.survey.figure import VERTICAL_AXES, write_waterfall_figure


def add_swath_parser(sub, fmt) -> None:
    from sonarsim.survey.spec import SwathConfig
    from sonarsim.world.geodesy import DEFAULT_ORIGIN_LAT_DEG, DEFAULT_ORIGIN_LON_DEG
    from sonarsim.survey.xtf import NAV_UNITS, SAMPLE_FORMATS

    d = SwathConfig()
    s = sub.add_parser(
        "swath", formatter_class=fmt,
        help="render survey lines (full-swath waterfalls, both sides) into a Zarr store; PNG, XTF and mosaic",
        description="Render straight survey lines at survey geometry (paper: 50 m range, 10 m height from bottom, "
                    "2 m/s) over one procedural seabed with targets, into a Zarr v3 survey store at --out.")
    s.add_argument("--out", required=True, type=path_text, metavar="DIR", help="survey store (a new directory, e.g. survey.zarr)")
    s.add_argument("--line", type=finite_float, nargs=4, action="append", metavar=("X0", "Y0", "X1", "Y1"),
                   help="a survey line from (X0, Y0) to (X1, Y1) [m] (repeat for several, flown in order)")
    s.add_argument("--plan", metavar="FILE.json", help="survey plan: lines (and optionally region, targets, seed)")
    s.add_argument("--scenario", metavar="FILE.toml", help="a scenario file: its survey lines, targets, seabed and sensor "
                   "(instead of --line/--plan, --targets, --seed, --range-m, --altitude-m, --speed-mps)")
    s.add_argument("--region", type=finite_float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"), default=None,
                   help="survey region [m] (default: the plan's, else 0 0 1200 1200); every line must lie inside")
    s.add_argument("--targets", type=int, default=None, metavar="N",
                   help="random targets drawn from --seed over the region (default: the plan's targets, else 16)")
    s.add_argument("--origin", type=finite_float, nargs=2, metavar=("LAT_DEG", "LON_DEG"), default=None,
                   help="WGS 84 latitude and longitude of x = y = 0 (x, y are metres east and north of it; "
                        f"default: the plan's origin_lat_deg/origin_lon_deg, else {DEFAULT_ORIGIN_LAT_DEG:g} "
                        f"{DEFAULT_ORIGIN_LON_DEG:g})")
    s.add_argument("--seed", type=seed, default=None, help="survey seed: seabed, targets, motion, speckle (default: plan's, else 0)")
    s.add_argument("--range-m", type=positive_float, default=None,
                   help=f"slant range per side [m] (default: the plan's 'survey' entry, else {d.range_m:g})")
    s.add_argument("--altitude-m", type=positive_float, default=None,
                   help=f"height from bottom [m] (default: the plan's, else {d.altitude_m:g})")
    s.add_argument("--speed-mps", type=positive_float, default=None,
                   help=f"speed along the lines [m/s] (default: the plan's, else {d.speed_mps:g})")
    s.add_argument("--bin-size-m", type=positive_float, default=d.bin_size_m, help="slant-range bin [m]")
    s.add_argument("--rays-per-bin", type=int, default=d.rays_per_bin, help="fan rays per range bin")
    s.add_argument("--along-track-rays", type=int, default=d.along_track_rays, help="rays across the horizontal beam")
    s.add_argument("--block-pings", type=int, default=d.block_pings, help="pings per block (one terrain tile each)")
    s.add_argument("--terrain", choices=("perlin", "flat"), default="perlin", help="seabed relief")
    s.add_argument("--physics", choices=("full", "ideal"), default="full", help="'ideal': mu cos^2 only")
    s.add_argument("--no-motion", action="store_true", help="fly the lines exactly, level, at the nominal altitude")
    s.add_argument("--dtype", choices=("float16", "float32"), default="float16", help="storage type of the waterfalls")
    s.add_argument("--png", type=path_text, metavar="FILE.png", help="waterfall image of one line (--png-line)")
    s.add_argument("--png-line", type=int, default=0, help="which line --png shows")
    s.add_argument("--png-axes", choices=VERTICAL_AXES, nargs="?", const="along", default=None,
                   help="draw --png as a figure with axes (slant range [m] across; along-track [m] or ping number "
                        "up) and a colour bar in dB, instead of the plain image")
    s.add_argument("--xtf", type=path_text, metavar="DIR", help="also write one XTF file per line into DIR (line_000.xtf, ...)")
    s.add_argument("--xtf-format", choices=tuple(SAMPLE_FORMATS), default=next(iter(SAMPLE_FORMATS)),
                   help="XTF samples: 4-byte floats (the intensity itself) or 2-byte unsigned with a Weight")
    s.add_argument("--xtf-nav", choices=tuple(NAV_UNITS), default=next(iter(NAV_UNITS)),
                   help="XTF positions: WGS 84 longitude/latitude (NavUnits 3) or UTM easting/northing (NavUnits 0)")
    s.add_argument("--mosaic", type=path_text, metavar="FILE.png", help="geo-referenced mosaic of the survey with targets marked")
    s.add_argument("--mosaic-resolution-m", type=positive_float, default=1.0, help="mosaic cell size [m]")
    s.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda where available, else cpu)")
    s.add_argument("--no-progress", action="store_true", help="no per-line progress on stderr")


def _read_plan(path: str) -> dict:
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"--plan {path}: no such file") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"--plan {path}: not a readable JSON plan ({exc})") from None


SIZE_FIELDS = ("speed_mps", "range_m", "bin_size_m", "block_pings", "rays_per_bin", "along_track_rays", "target_count")
"""SwathConfig fields (and the plan's target count) that the size estimate reads, each the flag of its name."""


def _as_flags(message: str, plan_count: bool) -> str:
    """The fields of a size message as flags (the target count stays the plan's where no --targets was given)."""
    for name in SIZE_FIELDS:
        if name == "target_count":
            message = message.replace(name, "the plan's target_count" if plan_count else "--targets")
        else:
            message = message.replace(name, f"--{name.replace('_', '-')}")
    return message


def _flat(plan: dict) -> bool:
    terrain = plan.get("terrain") if isinstance(plan.get("terrain"), dict) else {}
    return terrain.get("kind") == "flat" or terrain.get("amplitude_m") == 0.0


def survey_from_args(args, device_kind: str = "cuda", device_free_bytes: float | None = None):
    """(SurveySpec, SwathConfig) that the flags describe; raises ConfigError naming the flag.

    The job's size (``sonarsim.core.limits.check_swath_job`` on ``device_kind``, ``cpu`` or ``cuda``, with
    a GPU's ``device_free_bytes`` where known) is checked before any target is drawn."""
    from sonarsim.core.limits import check_swath_job
    from sonarsim.survey.spec import FLAT_TILE_SPACING_M, SwathConfig, VehicleMotion, plan_target_count, spec_from_dict

    if getattr(args, "scenario", None):
        return swath_from_scenario(args)
    if bool(args.line) == bool(args.plan):
        raise ConfigError("give the lines with --line X0 Y0 X1 Y1 (repeatable) or --plan FILE.json, one of the two")
    plan = _read_plan(args.plan) if args.plan else {"lines": [{"start_xy_m": l[:2], "end_xy_m": l[2:]} for l in args.line]}
    if not isinstance(plan, dict):
        raise ConfigError(f"--plan {args.plan}: a plan is a JSON object with a list 'lines'")
    if args.region is not None:
        plan["region_m"] = list(args.region)
    if args.origin is not None:
        from sonarsim.world.geodesy import check_origin

        try:
            check_origin(*args.origin)
        except ConfigError as exc:
            raise ConfigError(f"--origin LAT_DEG LON_DEG: {exc}") from None
        plan["origin_lat_deg"], plan["origin_lon_deg"] = args.origin
    if args.terrain == "flat":
        plan["terrain"] = {"kind": "flat", "amplitude_m": 0.0}
    if args.targets is not None and args.targets < 0:
        raise ConfigError(f"--targets must be >= 0 (got {args.targets})")
    count = args.targets if args.targets is not None else (None if plan.get("targets") else plan.get("target_count", 16))
    if args.targets is not None:
        plan["targets"] = []
    for flag in ("rays_per_bin", "along_track_rays", "block_pings"):
        if getattr(args, flag) < 1:
            raise ConfigError(f"--{flag.replace('_', '-')} must be >= 1 (got {getattr(args, flag)})")
    survey = plan.get("survey") if isinstance(plan.get("survey"), dict) else {}
    given = {name: getattr(args, name) if getattr(args, name) is not None else survey.get(name, getattr(SwathConfig, name))
             for name in ("range_m", "altitude_m", "speed_mps")}
    config = SwathConfig(**given,
                         bin_size_m=args.bin_size_m, rays_per_bin=args.rays_per_bin,
                         along_track_rays=args.along_track_rays, block_pings=args.block_pings, physics=args.physics,
                         motion=VehicleMotion.still() if args.no_motion else VehicleMotion())
    lines = spec_from_dict(plan, seed=args.seed, target_count=0).lines  # lines and region checked, no target drawn
    try:
        check_swath_job(config, line_lengths_m=[line.length_m for line in lines],
                        target_count=plan_target_count(plan, count), device_kind=device_kind,
                        tile_spacing_m=FLAT_TILE_SPACING_M if _flat(plan) else None, device_free_bytes=device_free_bytes)
    except ConfigError as error:
        raise ConfigError(_as_flags(str(error), plan_count=args.plan is not None and args.targets is None)) from None
    return spec_from_dict(plan, seed=args.seed, target_count=count), config


def _check_outputs(args, spec) -> None:
    from sonarsim.core.atomic import check_output_path
    from sonarsim.survey.store import check_store_path

    check_store_path(args.out)
    for flag in ("png", "mosaic"):
        value = getattr(args, flag)
        if value is not None:
            if Path(value).suffix.lower() != ".png":
                raise ConfigError(f"--{flag} {value} must end in .png")
            check_output_path(value, what=f"--{flag}")
    if args.png_axes is not None and args.png is None:
        raise ConfigError("--png-axes draws the --png image: give --png FILE.png too")
    if args.png is not None and not 0 <= args.png_line < len(spec.lines):
        raise ConfigError(f"--png-line {args.png_line} does not exist: the survey has {len(spec.lines)} line(s)")
    if args.xtf is not None:
        check_output_path(Path(args.xtf) / "line_000.xtf", what="--xtf")
    if args.mosaic is not None:
        from sonarsim.survey.mosaic import mosaic_shape

        mosaic_shape(spec.region_m, args.mosaic_resolution_m)


def cmd_swath(args) -> int:
    """The store, PNG, XTF files and mosaic are staged, then published together
    (``sonarsim.core.atomic.written_together``): a failure (a full disk) or a kill leaves none of them,
    and the rerun is not refused."""
    import dataclasses

    from sonarsim.core.atomic import written_together
    from sonarsim.core.provenance import provenance_record
    from sonarsim.survey.store import open_survey, read_line, render_survey, waterfall_display, write_png

    device = resolve_device(args.device)
    free = None
    if device != "cpu":
        import warp as wp

        free = float(wp.get_device(device).free_memory)
    spec, config = survey_from_args(args, device_kind="cpu" if device == "cpu" else "cuda", device_free_bytes=free)
    _check_outputs(args, spec)
    lines = []
    with written_together(args.out, args.png, args.xtf, args.mosaic) as (out, png, xtf, mosaic):
        summary = render_survey(spec, config, out, device=device, dtype=args.dtype,
                                provenance=provenance_record(device=device, argv=sys.argv),
                                progress=not args.no_progress)
        lines.append(dataclasses.replace(summary, path=Path(args.out)).format())
        group = open_survey(summary.path)
        if png and args.png_axes:
            write_waterfall_figure(png, read_line(group, args.png_line), config.bin_size_m, vertical=args.png_axes)
        elif png:
            write_png(png, waterfall_display(read_line(group, args.png_line)))
        if xtf:
            from sonarsim.survey.xtf import write_xtf

            for index in range(len(spec.lines)):
                line = read_line(group, index)
                write_xtf(xtf / f"line_{index:03d}.xtf", line.port, line.starboard, line.nav, config,
                          epsg=int(group.attrs["crs_epsg"]), sample_format=args.xtf_format, nav_units=args.xtf_nav)
        if mosaic:
            from sonarsim.survey.mosaic import write_mosaic_png

            write_mosaic_png(group, mosaic, resolution_m=args.mosaic_resolution_m)
    lines += [args.png] if args.png else []
    lines += [str(Path(args.xtf) / f"line_{index:03d}.xtf") for index in range(len(spec.lines))] if args.xtf else []
    lines += [args.mosaic] if args.mosaic else []
    print("\n".join(lines))
    return 0
