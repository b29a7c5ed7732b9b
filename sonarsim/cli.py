"""Command line: ``python -m sonarsim render | gallery | dataset | verify``.

Each subcommand builds a config and calls a library function. User mistakes print one line,
``error: ...``, on stderr and exit with status 2; bugs keep their traceback.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
from pathlib import Path

import numpy as np

from .errors import SonarSimError

TARGETS = ("cylinder", "cone", "block", "pyramid", "rock")


class _Parser(argparse.ArgumentParser):
    """argparse that reports a mistake in one line (no usage dump)."""

    def error(self, message: str):  # noqa: D401 - argparse API
        self.exit(2, f"error: {message} (see {self.prog} --help)\n")


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def positive_float(text: str) -> float:
    value = finite_float(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"expected a number > 0, got {text!r}")
    return value


def _quiet_warp() -> None:
    import warp as wp

    wp.config.log_level = logging.WARNING


def resolve_device(name: str | None) -> str:
    """'cpu', 'cuda' or 'cuda:N'; default CUDA where available. Raises SonarSimError if unusable."""
    _quiet_warp()
    import warp as wp

    from .errors import ConfigError

    if name is None:
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if name.startswith("cuda"):
        if not wp.is_cuda_available():
            raise ConfigError(f"--device {name}: no CUDA device on this machine; use --device cpu")
        return "cuda:0" if name == "cuda" else name
    if name != "cpu":
        raise ConfigError(f"--device must be cpu, cuda or cuda:N (got {name!r})")
    return name


def _add_sonar_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--physics", choices=("full", "ideal"), default="full", help="sonar model: 'ideal' has no noise, beam pattern, spreading or gain")
    p.add_argument("--range-mode", choices=("slant", "ground"), default="slant", help="columns in slant range or flat-seabed ground range")
    p.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda where available, else cpu)")


def _sonar_config(args):
    from .config import SonarConfig

    return SonarConfig(physics=args.physics, range_mode=args.range_mode)


def build_parser() -> argparse.ArgumentParser:
    from .targets import dims_help

    parser = _Parser(prog="python -m sonarsim", description="GPU ray-traced side scan sonar simulator (NVIDIA Warp).")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    fmt = argparse.ArgumentDefaultsHelpFormatter

    r = sub.add_parser("render", help="render one OID view of a target", formatter_class=fmt)
    r.add_argument("--target", choices=TARGETS, default="cone", help="target class")
    r.add_argument("--theta", type=finite_float, default=0.0, help="heading of the pass [deg]")
    r.add_argument("--seed", type=int, default=0, help="seed of the scene (size, pose, terrain) and of the speckle")
    r.add_argument("--terrain", choices=("perlin", "flat"), default="perlin", help="seabed relief")
    r.add_argument("--dims", type=finite_float, nargs="+", metavar="M", help=f"target dimensions [m]: {dims_help()}")
    r.add_argument("--yaw", type=finite_float, default=None, help="target yaw [deg] (default: random)")
    r.add_argument("--out", default=None, help="output .png (8-bit display image) or .npz (arrays + meta); default <target>_theta<deg>.png")
    r.add_argument("--palette", choices=("gray", "gold"), default="gray", help="PNG colours")
    _add_sonar_options(r)

    g = sub.add_parser("gallery", help="contact sheet: five classes x six angles", formatter_class=fmt)
    g.add_argument("--out", default="gallery.png", help="output .png")
    g.add_argument("--seed", type=int, default=0, help="seed of the scenes")
    g.add_argument("--palette", choices=("gray", "gold"), default="gold", help="colours")
    _add_sonar_options(g)
    return parser


def cmd_render(args) -> int:
    from .scene import sample_scene
    from .view import check_output_path, render_views

    out = Path(args.out) if args.out else Path(f"{args.target}_theta{args.theta:g}.png")
    check_output_path(out)
    config = _sonar_config(args)
    rng = np.random.default_rng(args.seed)
    yaw_rad = None if args.yaw is None else math.radians(args.yaw)
    scene = sample_scene(rng, args.target, materials=config.materials, terrain_kind=args.terrain, dims_m=args.dims, yaw_rad=yaw_rad)
    speckle_seed = int(np.random.default_rng([args.seed, 1]).integers(0, 2**31 - 1))
    device = resolve_device(args.device)
    (view,) = render_views([scene], [(0, args.theta, speckle_seed)], config=config, device=device)
    view.meta["seed"] = args.seed
    view.save(out, palette=args.palette)
    print(out)
    return 0


def cmd_gallery(args) -> int:
    from .gallery import render_gallery
    from .view import check_output_path

    out = Path(args.out)
    check_output_path(out)
    if out.suffix.lower() != ".png":
        from .errors import ConfigError

        raise ConfigError(f"gallery output must be a .png (got {out})")
    device = resolve_device(args.device)
    render_gallery(out, config=_sonar_config(args), seed=args.seed, device=device, palette=args.palette)
    print(out)
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    handlers = {"render": cmd_render, "gallery": cmd_gallery}
    try:
        return handlers[args.command](args)
    except SonarSimError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("error: interrupted", file=sys.stderr)
        return 130
