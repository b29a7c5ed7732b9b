"""``python -m sonarsim.diff bathymetry|refine-pose``: the two uses of the differentiable model.

Flags only: each subcommand builds its config (``bathymetry.BathymetryConfig``,
``pose.PoseConfig``) and calls ``runs``. Defaults are the full size (one GPU); the CPU runs
shrink ``--image-size``, ``--iterations`` and ``--targets``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from sonarsim.core.argtypes import HelpFormatter, non_negative_int, positive_float, positive_int, seed
from sonarsim.core.errors import ConfigError, run_command


def _parser() -> argparse.ArgumentParser:
    from sonarsim.diff.bathymetry import OBSERVERS, VIEW_SETS, BathymetryConfig
    from sonarsim.diff.pose import PoseConfig

    parser = argparse.ArgumentParser(prog="python -m sonarsim.diff", formatter_class=HelpFormatter,
                                     description="Uses of the differentiable side scan model (docs/differentiable.md).")
    sub = parser.add_subparsers(dest="command", required=True)
    b, d = sub.add_parser("bathymetry", formatter_class=HelpFormatter,
                          help="recover a heightfield from 1, 2 or 6 views by gradient descent"), BathymetryConfig()
    b.add_argument("--views", type=int, nargs="+", choices=sorted(VIEW_SETS), default=list(d.view_counts),
                   help="numbers of views to invert from (1: one pass, 2: opposite passes, 6: the OID passes)")
    b.add_argument("--grid-spacing-m", type=positive_float, default=d.grid_spacing_m, help="height grid spacing [m]")
    b.add_argument("--relief-rms-m", type=positive_float, default=d.relief_rms_m, help="RMS height of the truth [m]")
    b.add_argument("--learning-rate-m", type=positive_float, default=d.learning_rate_m, help="Adam step [m]")
    b.add_argument("--smoothness-weight", type=float, default=d.smoothness_weight, help="weight of the slope prior")
    r, p = sub.add_parser("refine-pose", formatter_class=HelpFormatter,
                          help="refine yaw, pitch and dimensions of targets from their six OID views"), PoseConfig()
    r.add_argument("--targets", type=positive_int, default=p.target_count, help="targets to refine")
    r.add_argument("--box-material", default=p.box_material, help="material of the boxes (materials.MATERIALS)")
    r.add_argument("--cylinder-material", default=p.cylinder_material, help="material of the cylinders")
    for s, cfg in ((b, d), (r, p)):
        s.add_argument("--observer", choices=OBSERVERS, default=cfg.observer,
                       help="who renders the observed views: this model, or the ordinary renderer ('ideal' physics)")
        s.add_argument("--image-size", type=positive_int, default=cfg.image_size, help="pixels per side of each view")
        s.add_argument("--iterations", type=positive_int, default=cfg.iterations, help="Adam steps")
        s.add_argument("--speckle-looks", type=non_negative_int, default=cfg.speckle_looks,
                       help="looks of a fixed speckle field on the observed views (0: none)")
        s.add_argument("--seed", type=seed, default=cfg.seed, help="seed of the truth, first estimates and speckle")
        s.add_argument("--device", default=None, help="cpu, cuda or cuda:N (default: cuda where present)")
        s.add_argument("--out", required=True, metavar="DIR", help="folder for the results JSON and figure")
    return parser


def _run(args) -> int:
    from sonarsim.core.atomic import check_output_path
    from sonarsim.core.device import resolve_device
    from sonarsim.diff import runs

    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ConfigError(f"--out {out} is a file; name a folder")
    check_output_path(out / "results.json", what="--out")
    device = resolve_device(args.device)
    if args.command == "bathymetry":
        from sonarsim.diff.bathymetry import BathymetryConfig

        config = _config(BathymetryConfig, view_counts=tuple(dict.fromkeys(args.views)), image_size=args.image_size,
                         grid_spacing_m=args.grid_spacing_m, relief_rms_m=args.relief_rms_m,
                         learning_rate_m=args.learning_rate_m, smoothness_weight=args.smoothness_weight,
                         iterations=args.iterations, speckle_looks=args.speckle_looks, seed=args.seed,
                         observer=args.observer)
        results = runs.run_bathymetry(config, out, device, argv=sys.argv)
        for e in results["results"]:
            print(f"{e['view_count']} views: height RMSE {e['rmse_m']:.4f} m, correlation {e['correlation']:.3f}, "
                  f"{e['wall_s']:.1f} s")
    else:
        from sonarsim.diff.pose import PoseConfig

        config = _config(PoseConfig, target_count=args.targets, image_size=args.image_size, iterations=args.iterations,
                         speckle_looks=args.speckle_looks, seed=args.seed, observer=args.observer,
                         box_material=args.box_material, cylinder_material=args.cylinder_material)
        summary = runs.run_refine_pose(config, out, device, argv=sys.argv)["summary"]
        final = summary["final"]
        print(f"{summary['target_count']} targets: converged {summary['converged_share']:.0%}; median |yaw error| "
              f"{final['yaw_deg']['median']:.2f} deg, |pitch error| {final['pitch_deg']['median']:.2f} deg, "
              f"largest dimension error {final['dims_rel_max']['median']:.1%}")
    print(f"wrote {out}")
    return 0


_FLAGS = {"view_counts": "--views", "image_size": "--image-size", "grid_spacing_m": "--grid-spacing-m",
          "relief_rms_m": "--relief-rms-m", "learning_rate_m": "--learning-rate-m",
          "smoothness_weight": "--smoothness-weight", "iterations": "--iterations", "speckle_looks": "--speckle-looks",
          "target_count": "--targets", "seed": "--seed", "box_material": "--box-material",
          "cylinder_material": "--cylinder-material"}


def _config(cls, **fields):
    """Build a config; a bad value's message names the flag, not the field."""
    try:
        return cls(**fields)
    except ConfigError as exc:
        message = str(exc)
        for name, flag in _FLAGS.items():
            if message.startswith(name + " "):
                message = flag + message[len(name):]
                break
        raise ConfigError(message) from None


def main(argv=None) -> int:
    args = _parser().parse_args(argv)
    return run_command(_run, args)
