"""``python -m sonarsim realism``: the realism report of a recording against a simulation.

The report itself is ``sonarsim.real.realism_report.write_realism_report``; this module holds its
flags.
"""

from __future__ import annotations

from pathlib import Path

from sonarsim.core.argtypes import path_text
from sonarsim.core.atomic import check_output_path
from sonarsim.real.realism_report import OUTPUTS, write_realism_report

__all__ = ["add_realism_parser", "cmd_realism"]


def add_realism_parser(sub, fmt) -> None:
    p = sub.add_parser("realism", formatter_class=fmt,
                       help="compare a recording's survey store with a simulated one (statistics, plots)",
                       description="The same statistics on line 0 of a real and of a simulated survey store: "
                                   "mean intensity against grazing angle, first return against altitude, the "
                                   "intensity distribution of homogeneous seabed, autocorrelation lengths, shadow "
                                   "contrast; JSON, Markdown and PNG plots into --out.")
    p.add_argument("--real", required=True, type=path_text, metavar="STORE", help="store of the recording")
    p.add_argument("--sim", required=True, type=path_text, metavar="STORE", help="store of the simulated line")
    p.add_argument("--out", required=True, type=path_text, metavar="DIR", help="report folder (files replaced)")


def cmd_realism(args) -> int:
    for name in OUTPUTS:  # refused in the flags' words, before any work
        check_output_path(Path(args.out) / name, what="--out")
    paths = write_realism_report(args.real, args.sim, args.out)
    print("\n".join(str(p) for p in paths))
    return 0
