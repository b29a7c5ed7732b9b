"""Figures of a table run: accuracy against survey time per row, and one survey's trajectories.

matplotlib's Agg canvas only (no pyplot, no global backend switch), imported when a figure is
drawn; every PNG is written atomically.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from sonarsim.core.atomic import atomic_write
from planning.config import SurveyConfig
from planning.survey_model import Strategy
from planning.evaluation.tables import Method
from planning.plot import _draw


def _save(figure, path: str | os.PathLike, dpi: int) -> Path:
    return atomic_write(path, lambda tmp: figure.savefig(tmp, dpi=dpi, format="png"), suffix=".png")


def plot_accuracy_vs_time(
    summary: Mapping[str, Mapping[str, Mapping[str, float]]],
    methods: Sequence[Method],
    path: str | os.PathLike,
    *,
    title: str = "",
    dpi: int = 150,
) -> Path:
    """Accuracy against total survey time, one point (mean +- SD both ways) per row.

    Args:
        summary: method key -> metric -> ``{"mean", "sd"}``.
        methods: the rows.
        path: PNG to write.
        title: figure title.
        dpi: resolution.

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(8.0, 5.6), layout="constrained")
    FigureCanvasAgg(figure)
    ax = figure.subplots()
    import matplotlib

    colours = matplotlib.colormaps["tab10"]
    markers = {(1,): "o", (2,): "s", (1, 2): "*"}
    for index, method in enumerate(methods):
        if method.key not in summary:
            continue
        stats = summary[method.key]
        marker = markers.get(method.tables, "o")
        time_h, accuracy = stats["time_h"], stats["accuracy"]
        colour = colours(index % 10)
        ax.errorbar(time_h["mean"], accuracy["mean"], xerr=time_h["sd"], yerr=accuracy["sd"], fmt=marker,
                    color=colour, markersize=10 if marker == "*" else 6, capsize=2, linewidth=0.7, alpha=0.85)
        ax.annotate(method.name, (time_h["mean"], accuracy["mean"]), textcoords="offset points", xytext=(5, 4),
                    fontsize=6.5, color=colour)
    ax.set_xlabel("total survey time T [h]")
    ax.set_ylabel("accuracy")
    ax.grid(alpha=0.3)
    ax.set_title(title + ("; " if title else "") + "mean ± SD over surveys (○ Table I, □ Table II, ★ both)",
                 fontsize=9)
    return _save(figure, path, dpi)


def plot_trajectories(
    example: Mapping[str, Any],
    methods: Sequence[Method],
    config: SurveyConfig,
    strategy: Strategy,
    path: str | os.PathLike,
    *,
    step_m: float = 3.0,
    dpi: int = 110,
) -> Path:
    """One survey flown by each view policy, the OID legs it took drawn thick; rows that share a
    policy share a panel (their trajectories are identical).

    Args:
        example: ``TablesRun.example`` (results per (policy, strategy), views per method).
        methods: the rows.
        config: the survey configuration.
        strategy: whose trajectories to draw.
        path: PNG to write.
        step_m: sampling step of the paths [m].
        dpi: resolution.

    Returns:
        The path written.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    policies = list(dict.fromkeys(method.policy for method in methods))
    columns = min(4, len(policies))
    rows = math.ceil(len(policies) / columns)
    figure = Figure(figsize=(4.6 * columns, 5.2 * rows), layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots(rows, columns, squeeze=False)
    for ax in axes.flat[len(policies):]:
        ax.axis("off")
    results = example["results"]
    for ax, policy in zip(axes.flat, policies):
        result = results[policy, strategy]
        _draw(ax, result, config, step_m=step_m, show_all_legs=True)
        names = [method.name for method in methods if method.policy == policy]
        hours = result.total_time_s / 3600.0
        title = f"{policy}: T = {hours:.2f} h, AV = {result.view_counts.mean():.2f}\n" + "\n".join(names)
        ax.set_title(title, fontsize=7)
        ax.tick_params(labelsize=6)
        ax.xaxis.label.set_size(7)
        ax.yaxis.label.set_size(7)
        legend = ax.get_legend()
        if legend is not None:
            legend.remove()
    handles = {}
    for ax in axes.flat[: len(policies)]:
        for handle, label in zip(*ax.get_legend_handles_labels()):
            handles.setdefault(label, handle)
    figure.legend(list(handles.values()), list(handles), loc="outside lower center", ncol=5, fontsize=7,
                  frameon=False)
    figure.suptitle(f"seed {example['seed']}, survey {example['survey']}: {strategy.upper()} with each view "
                    "policy (thick: OID legs flown)", fontsize=9)
    return _save(figure, path, dpi)
