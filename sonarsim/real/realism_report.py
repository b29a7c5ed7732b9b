"""The realism report (``python -m sonarsim realism --real STORE --sim STORE --out DIR``).

The statistics of ``sonarsim.real.realism`` on line 0 of a recording's store (``sonarsim import``) and of
a simulated one (``sonarsim swath``), written to DIR as ``realism.json`` (every number),
``realism.md`` (the tables) and PNG plots: ``waterfalls.png`` (a patch of each, side by side),
``grazing.png``, ``first_return.png``, ``intensity.png``, ``correlation.png``. The files are
staged and published together (``sonarsim.core.atomic.written_together``).
"""

from __future__ import annotations

import io
import json
import sys
from pathlib import Path

import numpy as np

FIGURES = ("waterfalls", "grazing", "first_return", "intensity", "correlation")
OUTPUTS = ("realism.json", "realism.md", *(f"{name}.png" for name in FIGURES))
PATCH_ALONG_M = 40.0
"""Along-track length of the waterfall patches [m]."""


def _store_stats(path: str) -> tuple[dict, object, dict]:
    from sonarsim.real.realism import line_statistics
    from sonarsim.survey.store import open_survey, read_line

    group = open_survey(path)
    line = read_line(group, 0)
    config = dict(group.attrs["config"])
    stats = line_statistics(line, float(config["bin_size_m"]))
    info = {"store": Path(path).name, "config": config, "source": group.attrs.get("source", {"format": "sonarsim swath"}),
            "commit": group.attrs.get("commit"), "device": group.attrs.get("device")}
    return stats, line, info


def _figure(width_in: float = 9.0, height_in: float = 3.4, cols: int = 2):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width_in, height_in), dpi=100)
    FigureCanvasAgg(fig)
    return fig, [fig.add_subplot(1, cols, i + 1) for i in range(cols)]


def _png(fig) -> bytes:
    buffer = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buffer, format="png", dpi=100)
    return buffer.getvalue()


def _patch(line, stats: dict) -> np.ndarray:
    """dB image [ping, 2 bins] of the first ``PATCH_ALONG_M`` of the line (port far range at the
    left), over the median of its positive values; NaN where a bin holds nothing (padding, no echo)."""
    pings = max(2, min(line.port.shape[0], int(PATCH_ALONG_M / max(stats["ping_spacing_m"], 1e-6))))
    full = np.concatenate([line.port[:pings, ::-1], line.starboard[:pings]], axis=1).astype(np.float64)
    positive = full > 0
    median = float(np.median(full[positive])) if positive.any() else 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(positive, 10.0 * np.log10(np.where(positive, full, 1.0) / median), np.nan)


def waterfalls_png(lines: dict, stats: dict) -> bytes:
    """Both lines' first ``PATCH_ALONG_M`` side by side, block-averaged in dB to about 220 x 220."""
    from sonarsim.survey.store import block_mean

    fig, axes = _figure(9.0, 4.6)
    for ax, (name, line) in zip(axes, lines.items()):
        s = stats[name]
        image = _patch(line, s)
        half = s["bins"] * s["bin_size_m"]
        along = image.shape[0] * s["ping_spacing_m"]
        shown = block_mean(image, max(1, image.shape[0] // 220), max(1, image.shape[1] // 220))
        lo, hi = np.percentile(shown[np.isfinite(shown)], [2, 99.5])
        ax.imshow(shown[::-1], cmap="gray", vmin=lo, vmax=hi, aspect="auto",
                  extent=(-half, half, 0, along), interpolation="nearest")
        ax.set_title(f"{name}: first {along:.0f} m (dB over the median, 2-99.5 %)", fontsize=9)
        ax.set_xlabel("slant range [m] (port < 0 < starboard)")
        ax.set_ylabel("along track [m]")
    return _png(fig)


def grazing_png(stats: dict) -> bytes:
    fig, axes = _figure()
    for ax, side in zip(axes, ("port", "starboard")):
        for name, style in (("real", "-o"), ("sim", "-s")):
            g = stats[name]["sides"][side]["grazing"]
            x = [a for a, v in zip(g["grazing_deg"], g["relative_db"]) if v is not None]
            y = [v for v in g["relative_db"] if v is not None]
            ax.plot(x, y, style, markersize=3, label=name)
        ax.set_title(f"{side}: mean intensity (stored units) / mean at 20-40 deg", fontsize=9)
        ax.set_xlabel("grazing angle [deg] (flat seabed)")
        ax.set_ylabel("dB")
        ax.legend(fontsize=8)
    return _png(fig)


def first_return_png(stats: dict) -> bytes:
    fig, axes = _figure()
    for ax, name in zip(axes, ("real", "sim")):
        series = stats[name]["sides"]["port"]["_first_return_series"]
        ping = np.arange(len(series["altitude_m"]))
        ax.plot(ping, series["altitude_m"], "-", label="altitude (navigation)", linewidth=1)
        ax.plot(ping, series["first_return_m"], ".", markersize=1, label="first return (port)")
        ax.set_title(f"{name}: first bottom return and altitude", fontsize=9)
        ax.set_xlabel("ping")
        ax.set_ylabel("slant range [m]")
        ax.legend(fontsize=8, markerscale=6)
    return _png(fig)


def intensity_png(stats: dict) -> bytes:
    fig, axes = _figure()
    for ax, side in zip(axes, ("port", "starboard")):
        for name in ("real", "sim"):
            i = stats[name]["sides"][side]["intensity"]
            if i["contrast"] is None:
                continue
            edges = np.array(i["histogram_edges"])
            ax.step(0.5 * (edges[1:] + edges[:-1]), i["histogram"], where="mid",
                    label=f"{name}: std/mean {i['contrast']:.2f}")
        x = np.linspace(0, 4, 200)
        ax.plot(x, np.exp(-x), ":", color="gray", label="exponential (Rayleigh speckle)")
        ax.set_title(f"{side}: homogeneous seabed, intensity / window mean", fontsize=9)
        ax.set_xlabel("I / <I>")
        ax.set_ylabel("density")
        ax.legend(fontsize=8)
    return _png(fig)


def correlation_png(stats: dict) -> bytes:
    fig, axes = _figure()
    for ax, axis in zip(axes, ("along", "across")):
        for name, style in (("real", "-o"), ("sim", "-s")):
            c = stats[name]["sides"]["port"]["correlation"]
            ax.plot(c[f"{axis}_lag_m"], c[f"{axis}_acf"], style, markersize=3, label=name)
        ax.axhline(1 / np.e, color="gray", linestyle=":", label="1/e")
        ax.set_title(f"port, homogeneous seabed: {axis}-track autocorrelation", fontsize=9)
        ax.set_xlabel("lag [m]")
        ax.legend(fontsize=8)
    return _png(fig)


def _fmt(value, digits: int = 3) -> str:
    if value is None:
        return "none"
    return f"{value:.{digits}g}" if isinstance(value, float) else str(value)


def markdown(stats: dict, infos: dict) -> str:
    rows = [("mean intensity, 10-12 deg grazing vs 20-40 deg [dB]", lambda s: s["grazing"]["relative_db"][4]),
            ("mean intensity, 60-62 deg grazing vs 20-40 deg [dB]", lambda s: s["grazing"]["relative_db"][29]),
            ("first return - altitude, median [m]", lambda s: s["first_return"]["offset_m_median"]),
            ("first return - altitude, 10-90 % [m]",
             lambda s: f"{s['first_return']['offset_m_p10']:.2f} to {s['first_return']['offset_m_p90']:.2f}"),
            ("homogeneous windows", lambda s: s["intensity"]["windows"]),
            ("contrast std/mean", lambda s: s["intensity"]["contrast"]),
            ("m2 = <I^2>/<I>^2", lambda s: s["intensity"]["m2"]),
            ("K shape nu (single look; none: m2 <= 2, Rayleigh or smoother)", lambda s: s["intensity"]["k_shape"]),
            ("along-track 1/e length [m]", lambda s: s["correlation"]["along_m"]),
            ("across-track 1/e length [m]", lambda s: s["correlation"]["across_m"]),
            ("shadow / seabed [dB]", lambda s: s["shadow"]["contrast_db"]),
            ("shadow separation [seabed std]", lambda s: s["shadow"]["separation_sigmas"]),
            ("shadow fraction", lambda s: s["shadow"]["shadow_fraction"]),
            ("distinct sample values", lambda s: s["quantisation"]["distinct_values"])]
    lines = ["# Realism report: statistics of a real and a simulated line", "",
             "| | real | sim |", "| --- | --- | --- |"]
    for key in ("bin_size_m", "ping_spacing_m", "altitude_m_median", "pings", "bins"):
        lines.append(f"| {key} | {_fmt(stats['real'][key])} | {_fmt(stats['sim'][key])} |")
    lines += ["", "| statistic | real port | real starboard | sim port | sim starboard |",
              "| --- | --- | --- | --- | --- |"]
    for label, get in rows:
        cells = [_fmt(get(stats[n]["sides"][side])) for n in ("real", "sim") for side in ("port", "starboard")]
        lines.append(f"| {label} | " + " | ".join(cells) + " |")
    lines += ["", f"real: {infos['real']['store']} ({json.dumps(infos['real']['source'])})",
              f"sim: {infos['sim']['store']} (commit {infos['sim']['commit']}, device {infos['sim']['device']})", ""]
    return "\n".join(lines)


def write_realism_report(real_store: str | Path, sim_store: str | Path, out_dir: str | Path, *,
                         argv: list[str] | None = None) -> list[Path]:
    """Write the realism report of line 0 of ``real_store`` (a recording) and ``sim_store`` (a
    simulation) into ``out_dir``: the files of ``OUTPUTS``, published together. Returns their paths.

    Args:
        real_store, sim_store: survey stores (``sonarsim import``, ``sonarsim swath``).
        out_dir: the report's folder; its files are replaced.
        argv: the command line recorded in the report's provenance (default: ``sys.argv``).
    """
    from sonarsim.core.atomic import atomic_write_bytes, atomic_write_text, check_output_path, written_together
    from sonarsim.core.provenance import provenance_record

    out = Path(out_dir)
    paths = [check_output_path(out / name, what="out_dir") for name in OUTPUTS]  # before any work
    stats, lines, infos = {}, {}, {}
    for name, store in (("real", real_store), ("sim", sim_store)):
        stats[name], lines[name], infos[name] = _store_stats(str(store))
    figures = {"waterfalls": waterfalls_png(lines, stats), "grazing": grazing_png(stats),
               "first_return": first_return_png(stats), "intensity": intensity_png(stats),
               "correlation": correlation_png(stats)}
    public = {n: {**s, "sides": {side: {k: v for k, v in d.items() if not k.startswith("_")}
                                 for side, d in s["sides"].items()}} for n, s in stats.items()}
    report = {"real": public["real"], "sim": public["sim"], "inputs": infos,
              "provenance": provenance_record(device="cpu", argv=sys.argv if argv is None else argv)}
    with written_together(*paths) as staged:  # the report's files appear together or not at all
        atomic_write_text(staged[0], json.dumps(report, indent=1, default=_jsonable) + "\n")
        atomic_write_text(staged[1], markdown(stats, infos))
        for path, name in zip(staged[2:], FIGURES):
            atomic_write_bytes(path, figures[name])
    return paths


def _jsonable(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON: {type(value)}")
