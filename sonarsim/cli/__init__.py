"""Command line: ``python -m sonarsim render | gallery | sensors | dataset | verify | swath | import | realism``.

Each subcommand builds a config and calls a library function. User mistakes print one line,
``error: ...``, on stderr and exit with status 2; bugs keep their traceback. This folder is the only
place that knows flags: the parser and the commands live here, the subcommands of survey lines
(``swath``), sensors (``scenario``), recordings (``imports``) and the realism report (``realism``)
beside it; they may import every layer of ``sonarsim``, and the library's errors name config fields
that ``FIELD_FLAGS`` turns into flags.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core import argtypes
from sonarsim.core.argtypes import angle_deg, finite_float, non_negative_int, path_text, positive_int, seed
from sonarsim.physics.config import PHYSICAL_VERSIONS
from sonarsim.core.device import quiet_warp, resolve_device
from sonarsim.core.errors import ConfigError, run_command
from sonarsim.core.interrupt import run_main
from sonarsim.physics.materials import MATERIALS


TARGETS = ("cylinder", "cone", "block", "pyramid", "rock")
#: The flag that sets each config field (or library argument) an error may name: the library speaks
#: in fields, and ``run_command`` writes them as these flags (``sonarsim.core.errors.flag_message``).
FIELD_FLAGS = {
    # DatasetConfig, its layout and generate_dataset's arguments
    "target_count": "--targets", "view_count": "--views", "seed": "--seed", "class_weights": "--class-weights",
    "dtype": "--dtype", "terrain": "--terrain", "shard_targets": "--shard-targets", "batch_targets": "--batch",
    "workers": "--workers", "gpus_per_worker": "--gpus-per-worker", "difficulty": "--difficulty",
    # SceneRanges
    "size_spread": "--size-spread", "tilt_scale": "--tilt-scale", "terrain_amplitude_scale": "--terrain-amplitude-scale",
    "burial_fraction": "--burial", "mu_jitter": "--mu-jitter", "view_noise_level": "--view-noise",
    "pose_model": "--pose-model", "seabed_model": "--seabed-model", "material_model": "--material-model",
    # verify_dataset, the survey mosaic
    "samples": "--samples", "resolution_m": "--mosaic-resolution-m",
    # every command's output and device; generate_dataset's Ray cluster
    "out_path": "--out", "device": "--device", "ray_address": "--ray",
}
#: A store's config keys, as ``check_identity`` names the first one that differs (``sonar.rays_per_bin``).
FIELD_FLAGS.update({f"sonar.{name}": f"--{name.replace('_', '-')}" for name in (
    "physics", "physics_version", "range_mode", "rays_per_bin", "along_track_rays", "noise_level")})
FIELD_FLAGS.update({f"scene.{name}": FIELD_FLAGS[name] for name in (
    "size_spread", "tilt_scale", "burial_fraction", "terrain_amplitude_scale", "mu_jitter", "view_noise_level",
    "pose_model", "seabed_model", "material_model")})


class _Parser(argparse.ArgumentParser):
    """argparse that reports a mistake in one line (no usage dump)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def _add_sonar_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--physics", choices=("full", "ideal"), default="full", help="sonar model: 'ideal' has no noise, beam pattern, spreading or gain")
    p.add_argument("--range-mode", choices=("slant", "ground"), default="slant", help="columns in slant range or flat-seabed ground range")
    p.add_argument("--physics-version", choices=PHYSICAL_VERSIONS, default=None,
                   help="version of the physical model (--difficulty physical only; default: the latest, physical-2; "
                        "physical: the first, with the radar-form specular lobe, incoherent glints and clipping)")
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda where available, else cpu)")


def _physics_version(args, preset) -> dict:
    """``physics_version`` of ``--physics-version``, which only a preset with the physical sonar takes."""
    if args.physics_version is None:
        return {}
    if not preset.sonar.is_physical:
        raise ConfigError(f"--physics-version needs --difficulty physical (got --difficulty {preset.name})")
    return {"physics_version": args.physics_version}


def _sonar_config(args, preset, **changes):
    """The ``--difficulty`` preset's sonar model with the sonar flags (and ``changes``) applied."""
    return preset.sonar_config(physics=args.physics, range_mode=args.range_mode, **changes,
                               **_physics_version(args, preset))


def _add_scene_preset(p: argparse.ArgumentParser, default: str) -> None:
    from sonarsim.world.scene import DIFFICULTIES

    p.add_argument("--difficulty", choices=sorted(DIFFICULTIES), default=default,
                   help="scene ranges and sonar model: physical is the physical model (specular targets, resting "
                        "poses, seabed types, pass motion, sonar-equation noise)")


def build_parser() -> argparse.ArgumentParser:
    from sonarsim.world.scene import DEFAULT_DIFFICULTY
    from sonarsim.world.targets import dims_help

    parser = _Parser(prog="python -m sonarsim", description="GPU ray-traced side scan sonar simulator (NVIDIA Warp).")
    parser.add_argument("--version", action="version", version=f"sonarsim {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    fmt = argtypes.HelpFormatter

    r = sub.add_parser("render", help="render one OID view of a target, or a scenario file's OID views", formatter_class=fmt)
    r.add_argument("--scenario", metavar="FILE.toml", default=None,
                   help="render the scenario's OID views (every target x every heading) into --out: .npz (a stack "
                        "[target, view, rows, cols] with meta) or .png (a contact sheet); the scene flags do not apply")
    r.add_argument("--target", choices=TARGETS, default="cone", help="target class")
    r.add_argument("--theta", type=angle_deg, default=0.0, help="heading of the pass [deg], -360 to 360")
    r.add_argument("--seed", type=seed, default=0, help="seed of the scene (size, pose, terrain) and of the speckle")
    r.add_argument("--terrain", choices=("perlin", "flat"), default="perlin", help="seabed relief")
    r.add_argument("--dims", type=finite_float, nargs="+", metavar="M", help=f"target dimensions [m]: {dims_help()}")
    r.add_argument("--yaw", type=angle_deg, default=None, help="target yaw [deg], -360 to 360; unset: drawn from the seed")
    r.add_argument("--pitch", type=angle_deg, default=None,
                   help="target pitch about its body y axis [deg] (default: the preset's pose; 0 when --dims is given "
                        "under a 3-D pose model, so that the dimensions stand as given)")
    r.add_argument("--roll", type=angle_deg, default=None, help="target roll about its body x axis [deg] (default: as --pitch)")
    r.add_argument("--burial", type=finite_float, default=None, metavar="M", help="depth the target sinks into the seabed [m] (default: drawn)")
    from sonarsim.world.terrain import SEABED_TYPES

    r.add_argument("--material", choices=tuple(MATERIALS), default=None,
                   help="target material (physical preset; default: drawn from the class's)")
    r.add_argument("--seabed", choices=tuple(SEABED_TYPES), default=None,
                   help="seabed type (physical preset; default: drawn by the types' shares); its parameters are drawn")
    r.add_argument("--out", type=path_text, default=None, help="output .png (8-bit display image) or .npz (arrays + meta); default <target>_theta<deg>.png")
    r.add_argument("--palette", choices=("gray", "gold"), default="gray", help="PNG colours")
    _add_sonar_options(r)
    _add_scene_preset(r, DEFAULT_DIFFICULTY)

    g = sub.add_parser("gallery", help="contact sheet: five classes x six angles", formatter_class=fmt)
    g.add_argument("--out", type=path_text, default="gallery.png", help="output .png")
    g.add_argument("--seed", type=seed, default=0, help="seed of the scenes")
    g.add_argument("--palette", choices=("gray", "gold"), default="gold", help="colours")
    g.add_argument("--scale", type=int, default=1, choices=(1, 2, 3, 4), help="pixels per image pixel")
    _add_sonar_options(g)
    _add_scene_preset(g, DEFAULT_DIFFICULTY)

    from sonarsim.cli.scenario import add_sensors_parser

    add_sensors_parser(sub, fmt)
    _add_dataset_parser(sub, fmt)
    _add_verify_parser(sub, fmt)
    from sonarsim.cli.swath import add_swath_parser

    add_swath_parser(sub, fmt)
    from sonarsim.cli.imports import add_import_parser

    add_import_parser(sub, fmt)
    from sonarsim.cli.realism import add_realism_parser

    add_realism_parser(sub, fmt)
    return parser


def _add_dataset_parser(sub, fmt) -> None:
    from sonarsim.dataset import DEFAULT_CLASS_WEIGHTS, IMAGE_DTYPES, MAX_VIEW_COUNT
    from sonarsim.world.scene import DEFAULT_DIFFICULTY, DIFFICULTIES

    d = sub.add_parser(
        "dataset",
        help="render N targets x K views into a Zarr store (reproducible, resumable, Ray scale-out)",
        description="Render a multi-view dataset into a Zarr v3 store at DIR. Started again with the same "
        "arguments on an existing store, it finishes it; with other arguments it refuses.",
        formatter_class=fmt,
    )
    d.add_argument("--out", type=path_text, required=True, metavar="DIR", help="store directory: new, empty, or a store begun with the same arguments")
    d.add_argument("--targets", type=int, default=8000, metavar="N", help="targets (one scene each)")
    d.add_argument("--scenario", metavar="FILE.toml", default=None,
                   help="base the store on a scenario: its sensor (beam, sonar equation, absorption) and seabed type "
                        "replace the preset's; targets and the seabed's parameters are still drawn")
    d.add_argument("--views", type=int, default=6, metavar="K", help=f"views per target, 360/K deg apart (1..{MAX_VIEW_COUNT})")
    d.add_argument("--seed", type=seed, default=0, help="dataset seed: scenes, headings, speckle and the 70/10/20 split derive from it")
    d.add_argument(
        "--class-weights", type=finite_float, nargs=5, default=list(DEFAULT_CLASS_WEIGHTS),
        metavar=("CYLINDER", "CONE", "BLOCK", "PYRAMID", "ROCK"),
        help="relative class frequencies; about half rocks, as in the paper's data",
    )
    d.add_argument("--dtype", choices=IMAGE_DTYPES, default="float16", help="storage type of the images")
    d.add_argument("--terrain", choices=("perlin", "flat"), default="perlin", help="seabed relief")
    d.add_argument("--rays-per-bin", type=int, default=4, help="advanced: fan rays per range bin (part of the store's identity)")
    d.add_argument("--along-track-rays", type=int, default=4, help="advanced: rays across the horizontal beam (part of the identity)")
    _add_sonar_options(d)
    d.add_argument("--noise-level", type=finite_float, default=None,
                   help="advanced: one mean additive noise intensity (exponential) for every view, on the images' "
                        "linear scale, where the ranges draw none per view (--difficulty easy); default 0.002")
    ranges = d.add_argument_group(
        "randomisation ranges (the difficulty knobs; part of the store's identity)",
        "A preset sets every knob; a knob given on the command line replaces the preset's value.")
    ranges.add_argument("--difficulty", choices=sorted(DIFFICULTIES), default=DEFAULT_DIFFICULTY,
                        help="calibrated: per-view noise levels, so that one view is ambiguous and six are not (graph "
                             "classifiers about 0.75 accurate with one view, 0.96 with six); easy: the first ranges, "
                             "on which assets/ was trained; physical: the physical model (specular targets, resting "
                             "poses, seabed types, pass motion, sonar-equation noise; SonarConfig.physical())")
    def knob(flag: str, field: str, help: str, pair: bool = False) -> None:
        def show(value):
            return "off" if value is None else " ".join(f"{v:g}" for v in value) if pair else f"{value:g}"

        presets = ", ".join(f"{name} {show(getattr(p.scene, field))}" for name, p in sorted(DIFFICULTIES.items()))
        # dest: the SceneRanges field; SUPPRESS leaves it out of args unless given
        ranges.add_argument(flag, type=finite_float, nargs=2 if pair else None, default=argparse.SUPPRESS, dest=field,
                            metavar=("MIN", "MAX") if pair else "X", help=f"{help} (presets: {presets})")

    knob("--size-spread", "size_spread", "every class's size ranges widened (>1) or narrowed (<1) about their centres")
    knob("--tilt-scale", "tilt_scale", "every class's tilt range times this")
    knob("--burial", "burial_fraction", "burial as a fraction of the target's height", pair=True)
    knob("--terrain-amplitude-scale", "terrain_amplitude_scale", "seabed relief amplitudes times this")
    knob("--mu-jitter", "mu_jitter", "random factor on the target's and the seabed's backscatter strengths", pair=True)
    knob("--view-noise", "view_noise_level", "draw each view's noise level log-uniformly in [MIN, MAX]: passes of one "
         "target differ in signal-to-noise ratio", pair=True)
    from sonarsim.world.scene import MATERIAL_MODELS
    from sonarsim.world.targets import POSE_MODELS
    from sonarsim.world.terrain import SEABED_MODELS

    for flag, field, choices, what in (("--pose-model", "pose_model", POSE_MODELS, "target poses: legacy (yaw, small tilt), "
                                        "resting (3-D resting poses) or authors (Euler angles +-90 deg, largest side 0.5 m)"),
                                       ("--seabed-model", "seabed_model", SEABED_MODELS, "seabed: legacy fBm or types (flat "
                                        "sand, rippled sand, mud, gravel with stones)"),
                                       ("--material-model", "material_model", MATERIAL_MODELS, "target materials: legacy or "
                                        "physical (steel, plastic, concrete, rock; diffuse and specular)")):
        presets = ", ".join(f"{name} {getattr(p.scene, field)}" for name, p in sorted(DIFFICULTIES.items()))
        ranges.add_argument(flag, choices=choices, default=argparse.SUPPRESS, dest=field, help=f"{what} (presets: {presets})")
    d.add_argument("--batch", type=positive_int, default=None, metavar="B", help="targets per launch and per Ray task (None: 256 on cuda, 16 on cpu)")
    d.add_argument("--workers", type=positive_int, default=None, metavar="W",
                   help="W > 1 starts a local Ray cluster of W workers (one GPU each where GPUs exist); None: in-process")
    d.add_argument("--ray", default=None, metavar="ADDRESS",
                   help="join a running Ray cluster (e.g. auto, ray://host:10001), or 'local' to start one even for --workers 1")
    d.add_argument("--gpus-per-worker", type=finite_float, default=1.0, metavar="F",
                   help="with Ray on CUDA: share of a GPU each worker holds, in (0, 1]; 0.25 lets four workers share one GPU")
    d.add_argument("--shard-targets", type=int, default=None, metavar="S",
                   help="targets per shard file of a new store (None: 32; 0: one file per chunk); a store keeps its own")
    d.add_argument("--no-progress", action="store_true", help="no progress bar (also off when stderr is not a terminal)")


def _add_verify_parser(sub, fmt) -> None:
    v = sub.add_parser(
        "verify",
        help="check a dataset store: layout, metadata, split, completeness, recomputed samples",
        description="Check a dataset store. Exit status 0: all good; 1: problems found (listed); 2: usage error.",
        formatter_class=fmt,
    )
    v.add_argument("dir", metavar="DIR", help="the store's directory")
    v.add_argument("--samples", type=non_negative_int, default=3, help="targets rendered again and compared with the store (0: none)")
    v.add_argument("--seed", type=seed, default=0, help="seed of the choice of targets rendered again")
    v.add_argument("--device", default=None, help="cpu, cuda or cuda:N for rendering them (None: cuda where available, else cpu)")
    v.add_argument("--no-progress", action="store_true", help="no progress bar (also off when stderr is not a terminal)")


def cmd_render(args) -> int:
    import dataclasses

    from sonarsim.world.scene import difficulty_preset, sample_scene, with_explicit
    from sonarsim.oid.view import check_output_path, render_views

    if args.scenario is not None:
        from sonarsim.cli.scenario import render_scenario

        return render_scenario(args)
    out = Path(args.out) if args.out is not None else Path(f"{args.target}_theta{args.theta:g}.png")
    check_output_path(out)
    preset = difficulty_preset(args.difficulty)
    config = _sonar_config(args, preset)
    rng = np.random.default_rng(args.seed)
    yaw_rad = None if args.yaw is None else math.radians(args.yaw)
    ranges = preset.scene
    if args.seabed is not None:
        if ranges.seabed_model != "types":
            raise ConfigError(f"--seabed needs seabed types (--difficulty physical); {args.difficulty} has the legacy seabed")
        ranges = dataclasses.replace(ranges, seabed_type=args.seabed)
    scene = sample_scene(rng, args.target, materials=config.materials, terrain_kind=args.terrain, dims_m=args.dims, yaw_rad=yaw_rad,
                         ranges=ranges)
    pitch, roll = args.pitch, args.roll
    if args.dims is not None and ranges.pose_model != "legacy":  # the dimensions stand as given
        pitch, roll = (0.0 if pitch is None else pitch), (0.0 if roll is None else roll)
    if any(v is not None for v in (pitch, roll, args.burial, args.material)):
        scene = with_explicit(scene, ranges, pitch_rad=None if pitch is None else math.radians(pitch),
                              roll_rad=None if roll is None else math.radians(roll), burial_m=args.burial, material=args.material)
    speckle_seed = int(np.random.default_rng([args.seed, 1]).integers(0, 2**31 - 1))
    device = resolve_device(args.device)
    (view,) = render_views([scene], [(0, args.theta, speckle_seed)], config=config, device=device)
    view.meta["seed"] = args.seed
    view.save(out, palette=args.palette)
    print(out)
    return 0


def cmd_gallery(args) -> int:
    from sonarsim.oid.gallery import render_gallery
    from sonarsim.oid.view import check_output_path

    out = Path(args.out)
    check_output_path(out)
    if out.suffix.lower() != ".png":
        raise ConfigError(f"gallery output must be a .png (got {out})")
    device = resolve_device(args.device)
    from sonarsim.world.scene import difficulty_preset

    preset = difficulty_preset(args.difficulty)
    render_gallery(out, config=_sonar_config(args, preset), seed=args.seed, device=device, palette=args.palette,
                   scale=args.scale, ranges=preset.scene)
    print(out)
    return 0


def dataset_config_from_args(args):
    """The ``DatasetConfig`` that ``sonarsim dataset`` flags describe (parsed by ``build_parser``):
    the ``--difficulty`` preset's ranges, with each knob given on the command line in its place."""
    import dataclasses

    from sonarsim.dataset.config import DatasetConfig
    from sonarsim.world.scene import SceneRanges, difficulty_preset

    total = sum(args.class_weights)  # each is finite (argparse); their sum may still overflow
    if min(args.class_weights) < 0 or not 0 < total < math.inf:
        raise ConfigError(f"--class-weights must be >= 0 with a finite sum > 0 (got {' '.join(map(str, args.class_weights))}); "
                          "they are relative, e.g. 1 1 1 1 4")
    given = {f.name: getattr(args, f.name) for f in dataclasses.fields(SceneRanges) if hasattr(args, f.name)}
    preset = difficulty_preset(args.difficulty)
    scene = dataclasses.replace(preset.scene, **given)
    if args.noise_level is not None and scene.view_noise_level is not None:
        raise ConfigError("--noise-level sets one level for every view, but these ranges draw each view's (--view-noise); "
                          "use --difficulty easy with --noise-level, or --view-noise MIN MAX")
    noise = {} if args.noise_level is None else {"noise_level": args.noise_level}
    # the preset's sonar model (legacy, or SonarConfig.physical() for the physical preset)
    sonar = _sonar_config(args, preset, rays_per_bin=args.rays_per_bin, along_track_rays=args.along_track_rays, **noise)
    if getattr(args, "scenario", None):
        from sonarsim.cli.scenario import dataset_base_from_scenario

        sonar, scene = dataset_base_from_scenario(args.scenario, sonar, scene)
    return DatasetConfig(
        target_count=args.targets,
        view_count=args.views,
        seed=args.seed,
        class_weights=tuple(args.class_weights),
        dtype=args.dtype,
        terrain=args.terrain,
        sonar=sonar,
        scene=scene,
    )


def cmd_dataset(args) -> int:
    from sonarsim.dataset.generate import generate_dataset
    from sonarsim.dataset.hostpool import HostPool, default_processes

    config = dataset_config_from_args(args)
    use_ray = args.ray is not None or (args.workers or 1) > 1
    # The host's worker processes, forked before Warp starts (resolving the device starts it):
    # sixteen forks of a process that holds a CUDA context took longer than the draws they serve.
    with HostPool(0 if use_ray else default_processes(config.target_count)) as host:
        # With Ray the workers' devices count, not this machine's: the cluster checks --device.
        quiet_warp()
        device = args.device if use_ray else resolve_device(args.device)
        _check_dataset_size(config, args, device)
        summary = generate_dataset(
            config,
            args.out,
            device=device,
            batch_targets=args.batch,
            workers=args.workers,
            ray_address=args.ray,
            gpus_per_worker=args.gpus_per_worker,
            shard_targets=args.shard_targets,
            host=None if use_ray else host,
            progress=not args.no_progress and sys.stderr.isatty(),
        )
    print(summary.format())
    return 0


def _check_dataset_size(config, args, device: str | None) -> None:
    """Refuse, in well under a second, a store this machine cannot hold or render within a week
    (:func:`sonarsim.core.limits.check_dataset_job`); with Ray and no --device, the workers are taken to have GPUs."""
    from sonarsim.core.limits import check_dataset_job, check_worker_processes

    if args.ray in (None, "local"):  # a cluster elsewhere holds its own workers
        check_worker_processes(args.workers, "--workers")
    check_dataset_job(target_count=config.target_count, view_count=config.view_count,
                      image_size=config.sonar.image_size, image_bytes=np.dtype(config.dtype).itemsize,
                      rays_per_pixel=config.sonar.rays_per_bin * config.sonar.along_track_rays,
                      device_kind="cpu" if device == "cpu" else "cuda", workers=args.workers or 1, out=args.out,
                      rays=(config.sonar.rays_per_bin, config.sonar.along_track_rays))


def cmd_verify(args) -> int:
    from sonarsim.dataset.hostpool import HostPool, default_processes
    from sonarsim.dataset.verify import stated_target_count, verify_dataset

    # The worker processes for the draws and the shards' checks, forked before Warp starts.
    with HostPool(default_processes(stated_target_count(args.dir))) as host:
        device = resolve_device(args.device) if args.samples > 0 else None
        report = verify_dataset(args.dir, samples=args.samples, seed=args.seed, device=device,
                                progress=not args.no_progress and sys.stderr.isatty(), host=host)
    print(report.format())
    return 0 if report.ok else 1


def console_main() -> None:
    """The ``sonarsim`` console script: :func:`main` under :func:`sonarsim.core.interrupt.run_main`
    (Ctrl-C at any moment: one line, exit 130)."""
    run_main(main)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from sonarsim.cli.imports import cmd_import
    from sonarsim.cli.realism import cmd_realism
    from sonarsim.cli.swath import cmd_swath

    from sonarsim.cli.scenario import cmd_sensors

    handlers = {"render": cmd_render, "gallery": cmd_gallery, "dataset": cmd_dataset, "verify": cmd_verify,
                "swath": cmd_swath, "sensors": cmd_sensors, "import": cmd_import,
                "realism": cmd_realism}
    return run_command(handlers[args.command], args, flags=FIELD_FLAGS)
