"""Regenerate results/performance/README.md and its plot from the JSON files that the benchmarks wrote.

    python benchmarks/make_results.py            # reads results/performance/*.json

Nothing in that README is typed by hand: every number comes from a results file, with the device,
commit and date that produced it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sonarsim.core.atomic import atomic_write, atomic_write_text

RESULTS = Path(__file__).resolve().parents[1] / "results" / "performance"
"""The one home of the benchmarks' results: their JSON files, this README and its plot."""


def load(folder: Path) -> list[dict]:
    runs = []
    for path in sorted(folder.glob("*.json")):
        data = json.loads(path.read_text())
        data["_file"] = path.name
        runs.append(data)
    return runs


def fmt(x, digits=0):
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    if abs(x) >= 1e9:
        return f"{x / 1e9:.2f} G"
    if abs(x) >= 1e6:
        return f"{x / 1e6:.2f} M"
    return f"{x:,.{digits}f}"


def provenance(run: dict) -> str:
    return f"{run['device_name']}, warp {run['warp_version']}, commit `{str(run['commit'])[:7]}`, {run.get('date_utc', run.get('date'))} (`{run['_file']}`)"


def throughput_section(runs: list[dict]) -> list[str]:
    out = ["## Render throughput", "",
           "Default settings: 120 x 120 views, 16 rays per pixel, `full` physics, deterministic int64 sums, "
           "5 cm terrain grid; K = 6 views per scene. *End to end*: scenes built (terrain, targets, BVH), "
           "views rendered, images and labels copied to the host. *Render*: scenes resident, render launches only. "
           "*Ray cast*: the same rays through the same `mesh_query_ray` call with nothing else "
           "(on the CPU both split over the same threads). *Scenes*: the `--difficulty` preset (its sonar model), "
           "and how rays find the terrain (BVH, or the physical model's heightfield walk).", "",
           "| device | scenes | views | batch | end to end views/s | render views/s | rays/view | render rays/s | ray-cast rays/s | render / ray cast | compile s | build s/launch | memory/view |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in runs:
        mem = r.get("device_memory_bytes_per_view")
        scenes = f"{r.get('config', {}).get('difficulty', 'easy')}, {r.get('terrain_query', 'bvh')}"
        out.append(
            f"| {r['device_name']} | {scenes} | {r['views']} | {r['batch_views']} | {fmt(r.get('views_per_s'))} | {fmt(r['render_views_per_s'])} | "
            f"{fmt(r['rays_per_view'])} | {fmt(r['rays_per_s'])} | {fmt(r['raycast_rays_per_s'])} | {r['render_over_raycast']:.0%} | "
            f"{r['compile_s']:.1f} | {r['bvh_build_s_per_launch']:.3f} | {fmt(mem / 2**20, 2) + ' MiB' if mem else '-'} |")
    out.append("")
    for r in runs:
        b = r.get("build_breakdown_s_per_launch")
        if b:
            out.append(f"- {r['device_name']}: building one launch's scenes takes {b['host_s']:.3f} s on the host (target meshes), "
                       f"{b['terrain_s']:.3f} s for the terrain (device, with its read-back) and {b['mesh_s']:.3f} s for uploads and the BVH.")
        if r.get("device_memory_high_bytes"):
            out.append(f"- {r['device_name']}: peak device memory over the whole run {r['device_memory_high_bytes'] / 2**30:.2f} GiB.")
    out += ["", "Runs: " + "; ".join(provenance(r) for r in runs), ""]
    return out


def sweep_section(runs: list[dict]) -> list[str]:
    out = []
    titles = {
        "batch": ("Batch size", "batch_views", "views per launch"),
        "rays": ("Rays per pixel", "rays_per_pixel", "rays per pixel"),
        "terrain": ("Terrain resolution", "terrain_resolution_m", "terrain grid [m]"),
        "bvh": ("BVH builder", "bvh_constructor", "builder"),
        "determinism": ("Determinism", "mode", "accumulation"),
    }
    for key, (title, column, label) in titles.items():
        rows = [(r, row) for r in runs for row in r.get("sweeps", {}).get(key, [])]
        if not rows:
            continue
        out += [f"### {title}", "", f"| device | {label} | triangles/scene | rays/view | end to end views/s | render views/s | render rays/s | build ms/view | bit-identical | note |",
                "| --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
        for r, row in rows:
            if "error" in row:
                out.append(f"| {r['device_name']} | {row.get(column)} | - | - | - | - | - | - | - | failed: {row['error'][:160]} |")
                continue
            same = row.get("bit_identical_run_to_run")
            out.append(
                f"| {r['device_name']} | {row.get(column)} | {fmt(row['triangles_per_scene'])} | {fmt(row['rays_per_view'])} | "
                f"{fmt(row.get('views_per_s'))} | {fmt(row['render_views_per_s'])} | {fmt(row['rays_per_s'])} | "
                f"{row['bvh_build_s_per_view'] * 1e3:.3f} | {'-' if same is None else same} | |")
        out.append("")
    return out


def embree_section(runs: list[dict]) -> list[str]:
    rows = [r for r in runs if "embree" in r]
    if not rows:
        return []
    out = ["## Peer: Embree on the CPU, the same rays", "",
           "trimesh's Embree backend (`embreex`) casts exactly the rays of the Warp kernels (same origins and "
           "directions, same count) against the same scene's terrain and target merged into one mesh, first hit "
           "only, from one thread; Warp's figure is the whole render (cast, backscatter, binning, speckle) over all "
           "the machine's cores. With the physical preset the peer casts each view's fan without the vehicle's "
           "motion (the same fans and scenes; motion moves the rays by centimetres). *Paired*: Warp's render of "
           "each scene's views timed right after Embree's cast of them, so that a shared machine's drift hits both.", "",
           "| machine | scenes | Embree rays/s | Embree views/s | Warp render rays/s (this run's device) | Warp paired rays/s | paired ratio | device |",
           "| --- | --- | ---: | ---: | ---: | ---: | ---: | --- |"]
    for r in rows:
        e = r["embree"]
        scenes = f"{r.get('config', {}).get('difficulty', 'easy')}, {r.get('terrain_query', 'bvh')}"
        ratio = f"{e['warp_over_embree']:.2f}" if "warp_over_embree" in e else "-"
        out.append(f"| {r['device_name']} | {scenes} | {fmt(e['embree_rays_per_s'])} | {e['embree_views_per_s']:.1f} | "
                   f"{fmt(r['rays_per_s'])} | {fmt(e.get('warp_rays_per_s_paired'))} | {ratio} | {r['device']} |")
    return out + [""]


def dataset_job_section(jobs: list[dict]) -> list[str]:
    """One row per ``benchmarks/dataset_job.py`` result: the whole job, then verify."""
    if not jobs:
        return []
    out = ["## Dataset job: generate and verify", "",
           "`benchmarks/dataset_job.py`: `generate_dataset` into a fresh store (setup, creation, rendering, checksums, "
           "compression, writes), then `verify` of it (every chunk read and checked, 3 targets rendered again). "
           "*Render*: views per second of the job's time in the renderer; *write pool*: views per second the "
           "write threads sustain when all are busy.", "",
           "| device | preset | targets x views | whole job views/s | wall s | render views/s | write pool views/s | verify s | files | MB | layout | commit, date |",
           "| --- | --- | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |"]
    for r in jobs:
        c = r["config"]
        verify = "-" if r.get("verify_s") is None else f"{r['verify_s']:.1f}"
        out.append(f"| {r['device_name']} | {c.get('difficulty', '-')} | {c['targets']} x {c['views']} | {fmt(r['views_per_s'])} | {r['wall_s']:.1f} | "
                   f"{fmt(r.get('render_views_per_s'))} | {fmt(r.get('write_views_per_s'))} | {verify} | {r['files']:,} | "
                   f"{r['bytes'] / 1e6:.0f} | {c['layout']} | `{str(r['commit'])[:7]}`, {r.get('date_utc', r.get('date'))} (`{r['_file']}`) |")
    return out + [""]


def plot(runs: list[dict], path: Path) -> bool:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 4))
    drawn = False
    for r in runs:
        rows = r.get("sweeps", {}).get("batch", [])
        if not rows:
            continue
        x = [row["batch_views"] for row in rows]
        ax.plot(x, [row.get("views_per_s") for row in rows], "o-", label=f"{r['device_name'][:30]}: end to end")
        ax.plot(x, [row["render_views_per_s"] for row in rows], "s--", label=f"{r['device_name'][:30]}: render")
        drawn = True
    if not drawn:
        plt.close(fig)
        return False
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axhline(5000, color="gray", lw=0.8, ls=":")
    ax.text(1.1, 5200, "goal 5,000 views/s", fontsize=8, color="gray")
    ax.set_xlabel("views per launch")
    ax.set_ylabel("views / s")
    ax.set_title("120 x 120 OID views, 16 rays per pixel")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, dpi=120, format="png"), suffix=".png")
    plt.close(fig)
    return True


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--results", type=Path, default=RESULTS, help="folder of JSON results")
    p.add_argument("--out", type=Path, default=RESULTS / "README.md", help="Markdown file to write")
    args = p.parse_args(argv)
    loaded = load(args.results)
    jobs = [r for r in loaded if r.get("benchmark") == "dataset_job"]
    runs = [r for r in loaded if "render_views_per_s" in r and r.get("benchmark") != "dataset_job"]
    lines = ["# Benchmark results", "",
             "Generated by `python benchmarks/make_results.py` from `results/performance/*.json`, which "
             "`benchmarks/throughput.py` and `benchmarks/dataset_job.py` write. Do not edit by hand.", ""]
    lines += throughput_section(runs)
    png = args.out.with_name("throughput.png")
    if plot(runs, png):
        lines += [f"![views per second against batch size]({png.name})", ""]
    lines += sweep_section(runs)
    lines += embree_section(runs)
    lines += dataset_job_section(jobs)
    extra = sorted(path for path in args.results.glob("*.md") if path.resolve() != args.out.resolve())  # not itself
    for path in extra:  # sections other scripts write (dataset timings, scaling), included verbatim
        lines += [path.read_text().rstrip(), ""]
    atomic_write_text(args.out, "\n".join(lines) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
