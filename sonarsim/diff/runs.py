"""The two uses as runs that write their results: a JSON with the provenance record and a PNG.

Each run records its finished parts (a view count, a target) in ``<name>.partial.json`` beside
the results as it goes, so an interrupted run resumes after them; the results file and the
figure are written (atomically) at the end and the partial record removed.
"""

from __future__ import annotations

import dataclasses
import io
import time
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_bytes, atomic_write_json, written_together
from sonarsim.core.provenance import provenance_record
from sonarsim.diff import bathymetry, pose
from sonarsim.diff.fitting import load_partial, save_partial


OBSERVER_NOTES = {
    "model": "observed and fitted by the differentiable model (sonarsim.diff)",
    "renderer": "observed by the ordinary renderer (physical model, 'ideal' physics), fitted by the differentiable model",
}


def _device_name(device: str) -> str:
    import warp as wp

    return f"{device} ({wp.get_device(device).name})" if device.startswith("cuda") else "cpu"


def _figure_bytes(fig) -> bytes:
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=80)
    return buffer.getvalue()


def run_bathymetry(config: bathymetry.BathymetryConfig, out_dir: Path, device: str, argv=None) -> dict:
    """Invert each view count of ``config``; write ``bathymetry.json``, ``.npz`` and ``.png`` into out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = {"use": "bathymetry", **dataclasses.asdict(config)}
    partial = out_dir / "bathymetry.partial.json"
    entries = load_partial(partial, settings)
    done = {e["view_count"] for e in entries}
    truth = None
    for view_count in config.view_counts:
        truth, observed = bathymetry.observe(config, view_count, device)
        if view_count in done:
            continue
        entry, estimate = bathymetry.invert(config, view_count, truth, observed, device)
        entry["estimate_m"] = estimate.tolist()
        entries.append(entry)
        save_partial(partial, settings, entries)
    estimates = {e["view_count"]: np.asarray(e.pop("estimate_m"), np.float32) for e in entries}
    results = {"provenance": provenance_record(device=_device_name(device), argv=argv), "settings": settings,
               "renderer": OBSERVER_NOTES[config.observer], "truth_rms_m": float(truth.std()), "results": entries}
    buffer = io.BytesIO()
    np.savez_compressed(buffer, truth_m=truth, **{f"estimate_{k}_views_m": v for k, v in estimates.items()})
    figure = _figure_bytes(bathymetry_figure(config, truth, estimates, entries))
    names = [out_dir / f"bathymetry.{suffix}" for suffix in ("npz", "png", "json")]
    with written_together(*names) as (npz_path, png_path, json_path):  # the three appear together
        atomic_write_bytes(npz_path, buffer.getvalue())
        atomic_write_bytes(png_path, figure)
        atomic_write_json(json_path, results)
    partial.unlink(missing_ok=True)
    return results


def bathymetry_figure(config, truth, estimates: dict, entries: list):
    """Truth beside each recovered heightfield (same colour scale), the evaluation disc outlined."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = truth.shape[0]
    half = 0.5 * (n - 1) * config.grid_spacing_m
    extent = (-half, half, -half, half)
    limit = float(np.abs(truth).max())
    fig, axes = plt.subplots(1, 1 + len(estimates), figsize=(3.0 * (1 + len(estimates)), 3.2), squeeze=False)
    by_count = {e["view_count"]: e for e in entries}
    panels = [("truth", truth)] + [(f"{k} view{'s' if k > 1 else ''}: RMSE {by_count[k]['rmse_m'] * 100:.1f} cm, "
                                    f"r {by_count[k]['correlation']:.2f}", v) for k, v in sorted(estimates.items())]
    for ax, (title, field) in zip(axes[0], panels):
        im = ax.imshow(field, origin="lower", extent=extent, cmap="viridis", vmin=-limit, vmax=limit)
        ax.add_patch(plt.Circle((0, 0), config.sonar().patch_size_m / 2, fill=False, color="white", lw=0.8))
        ax.set_title(title, fontsize=7)
        ax.set_xlabel("x [m]", fontsize=7)
        ax.tick_params(labelsize=6)
    axes[0][0].set_ylabel("y [m]", fontsize=7)
    fig.colorbar(im, ax=axes[0].tolist(), shrink=0.8, label="height [m]")
    return fig


def run_refine_pose(config: pose.PoseConfig, out_dir: Path, device: str, argv=None) -> dict:
    """Refine ``config.target_count`` targets; write ``refine-pose.json`` and ``.png`` into out_dir."""
    out_dir.mkdir(parents=True, exist_ok=True)
    settings = {"use": "refine-pose", **dataclasses.asdict(config)}
    partial = out_dir / "refine-pose.partial.json"
    entries = load_partial(partial, settings)
    renderer = pose.make_renderer(config, device)
    start = time.perf_counter()
    for index in range(len(entries), config.target_count):
        entries.append(pose.refine_target(config, pose.draw_target(config, index), renderer, device))
        save_partial(partial, settings, entries)
    results = {"provenance": provenance_record(device=_device_name(device), argv=argv), "settings": settings,
               "renderer": OBSERVER_NOTES[config.observer], "summary": pose.summarise(entries), "wall_s_this_session": time.perf_counter() - start,
               "targets": entries}
    figure = _figure_bytes(pose_figure(entries))
    with written_together(out_dir / "refine-pose.png", out_dir / "refine-pose.json") as (png_path, json_path):
        atomic_write_bytes(png_path, figure)
        atomic_write_json(json_path, results)
    partial.unlink(missing_ok=True)
    return results


def pose_figure(entries: list):
    """Each target's error before (first estimate) and after refinement: yaw, pitch, dimensions."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(9, 3))
    for ax, key, label, scale in zip(axes, ("yaw_deg", "pitch_deg", "dims_rel_max"),
                                     ("|yaw error| [deg]", "|pitch error| [deg]", "largest |dimension error| [%]"),
                                     (1.0, 1.0, 100.0)):
        before = np.abs([e["initial_errors"][key] for e in entries]) * scale
        after = np.abs([e["errors"][key] for e in entries]) * scale
        ax.scatter(before, after, s=8)
        line = np.linspace(0.0, max(before.max(), after.max()) * 1.05 + 1e-9, 200)
        ax.plot(line, line, color="grey", lw=0.6)  # no change
        ax.set_xlabel(f"first estimate: {label}", fontsize=7)
        ax.set_ylabel(f"refined: {label}", fontsize=7)
        ax.set_xscale("symlog", linthresh=0.1)
        ax.set_yscale("symlog", linthresh=0.1)
        ax.tick_params(labelsize=6)
    fig.suptitle(f"{len(entries)} targets, six OID views each", fontsize=8)
    fig.tight_layout()
    return fig
