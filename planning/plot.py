"""Drawing a survey's trajectory with its targets and OID legs, as in the paper's figure 2.

matplotlib is imported when a plot is drawn, not when ``planning`` is imported, and only its
Agg canvas is used (no pyplot, no global backend switch), so plotting works headless.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

from sonarsim.core.atomic import atomic_write
from planning.survey_model import PieceKind, SurveyResult
from planning.config import SurveyConfig
from planning.oid_legs import oid_legs_for

_STYLE = {
    PieceKind.SURVEY_LINE: {"color": "0.45", "linewidth": 0.8, "label": "lawnmower"},
    PieceKind.SURVEY_TURN: {"color": "0.45", "linewidth": 0.8, "label": None},
    PieceKind.TRANSIT: {
        "color": "tab:blue", "linewidth": 0.9, "linestyle": "--", "label": "transit (Dubins)"
    },
    PieceKind.OID_PASS: {"color": "tab:orange", "linewidth": 1.8, "label": "OID legs flown"},
}


def plot_surveys(
    results: Sequence[SurveyResult],
    config: SurveyConfig,
    path: str | os.PathLike,
    *,
    step_m: float = 2.0,
    show_all_legs: bool = True,
    dpi: int = 150,
) -> Path:
    """Draws surveys side by side (e.g. SR and ASR of one layout) and writes a PNG.

    Args:
        results: one panel per survey.
        config: their configuration (region, OID geometry).
        path: output image; parent folders are created, the file is replaced atomically.
        step_m: sampling step of the trajectory [m].
        show_all_legs: also draw each target's K ring legs, faintly.
        dpi: resolution of the image.

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6.0 * len(results), 6.6), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(1, len(results), squeeze=False)[0]
    for ax, result in zip(axes, results):
        _draw(ax, result, config, step_m=step_m, show_all_legs=show_all_legs)
    return atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=dpi, format="png"), suffix=".png")


def _draw(
    ax, result: SurveyResult, config: SurveyConfig, *, step_m: float, show_all_legs: bool
) -> None:
    width_m, height_m = config.region_width_m, config.region_height_m
    ax.add_patch(_rectangle(width_m, height_m))
    labelled = set()
    for piece in result.pieces:
        poses = piece.path.sample(step_m)
        style = dict(_STYLE[piece.kind])
        label = style.pop("label")
        if label in labelled:
            label = None
        labelled.add(label)
        ax.plot(poses[:, 0], poses[:, 1], label=label, **style)
    if show_all_legs:
        for record in result.targets:
            if record.contacted:
                for leg in oid_legs_for(record.xy_m, config):
                    ax.plot(
                        [leg.entry[0], leg.exit[0]], [leg.entry[1], leg.exit[1]],
                        color="tab:orange", alpha=0.3, linewidth=0.6,
                    )
    xs = [record.xy_m[0] for record in result.targets]
    ys = [record.xy_m[1] for record in result.targets]
    ax.scatter(xs, ys, s=14, color="tab:red", zorder=5, label="targets")
    start = result.pieces[0].path.start
    ax.scatter([start[0]], [start[1]], marker="^", color="black", zorder=6, label="start")
    hours = result.total_time_s / 3600.0
    views = result.view_counts.mean()
    title = f"{result.strategy.upper()}, {result.policy_name}: T = {hours:.3f} h, AV = {views:.2f}"
    ax.set_title(title)
    ax.set_aspect("equal")
    ax.set_xlabel("x (east) [m]")
    ax.set_ylabel("y (north) [m]")
    # Below the axes, so that it hides no target.
    ax.legend(
        loc="upper center", bbox_to_anchor=(0.5, -0.09), ncol=5, fontsize="x-small", frameon=False
    )


def _rectangle(width_m: float, height_m: float):
    from matplotlib.patches import Rectangle

    return Rectangle((0.0, 0.0), width_m, height_m, fill=False, edgecolor="black", linewidth=0.8)
