"""Where each job's time goes, from the JSON files the benchmarks write (``gpu_suite.sh``'s OUT).

    python benchmarks/performance_plot.py --results OUT --gpu h100 --out docs/images/performance_h100.png

Reads ``throughput_<gpu>.json`` (``benchmarks/throughput.py``), ``dataset_<gpu>.json``
(``dataset_job.py``), ``swath_<gpu>.json`` (``swath.py``) and ``live_<gpu>.json`` where present, and
draws one horizontal bar per job, split into the parts each JSON records (seconds): for the render
benchmark, the launches (its render-only rate) and the rest of the end-to-end time (host work and
copies the pipeline did not hide); for the dataset job, setup, store creation, the renderer, staging,
waiting for the write pool, the rest, and verify; for the swath, the rendering and the host work
after it; for the live loop, its views, crops, decisions and the planner's host stages. A missing
file leaves its bar out.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--results", type=Path, default=Path("results/performance"), help="folder of the JSON files")
    p.add_argument("--gpu", default="h100", help="the files' device name (throughput_<gpu>.json, ...)")
    p.add_argument("--out", type=Path, required=True, help="the PNG to write")
    return p.parse_args(argv)


def _load(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


JOBS = ("throughput", "dataset", "swath", "live")
"""The benchmarks whose ``<job>_<gpu>.json`` the plot reads."""


def load_records(results: Path, gpu: str) -> dict[str, dict]:
    """{job: its JSON} for the files of :data:`JOBS` that exist."""
    records = {job: _load(results / f"{job}_{gpu}.json") for job in JOBS}
    return {job: record for job, record in records.items() if record}


def job_parts(records: dict[str, dict]) -> dict[str, list[tuple[str, float]]]:
    """{job label: [(part, seconds), ...]} from :func:`load_records`' JSON files."""
    jobs = {}
    t = records.get("throughput")
    if t and t.get("end_to_end_s"):
        launches = t["views"] / t["render_views_per_s"]
        jobs[f"render end to end ({t['views']} views)"] = [("launches", launches),
                                                             ("not overlapped", max(t["end_to_end_s"] - launches, 0.0))]
    d = records.get("dataset")
    if d:
        p = d.get("profile", {})
        named = [("setup", p.get("setup_s", 0.0)), ("store creation", p.get("create_s", 0.0)), ("renderer", p.get("render_s", 0.0)),
                 ("staging", p.get("stage_s", 0.0)), ("waiting for writes", p.get("wait_s", 0.0))]
        rest = max(d["wall_s"] - sum(s for _, s in named), 0.0)
        jobs[f"dataset job ({d['views']} views)"] = [*named, ("other", rest)]
        if d.get("verify_s") is not None:
            jobs["verify"] = [("verify", d["verify_s"])]
    s = records.get("swath")
    if s and s.get("survey_wall_s"):
        render = s.get("survey_render_s", 0.0)
        jobs[f"swath ({s['pings']} pings)"] = [("rendering", render), ("host work", max(s["survey_wall_s"] - render, 0.0))]
    live = records.get("live")
    if live and live.get("wall_s"):
        jobs["live closed loop"] = live_parts(live)
    return jobs


def live_parts(live: dict) -> list[tuple[str, float]]:
    """The live loop's parts from what its JSON times (``benchmarks/live.py``): OID views rendered,
    encoded, the Single Pass crops, the classifiers' and policies' decisions, the planner's host
    stages, and whatever is left of ``wall_s``. A JSON from before a part was timed leaves it in
    the rest ("not split out")."""
    named = [("OID views", live.get("render_s", 0.0)), ("encoding", live.get("encode_s", 0.0)),
             ("Single Pass crops", live.get("survey_crops_s", 0.0)),
             ("decisions", sum((live.get("decision_s") or {}).values())),
             ("planner (host)", sum((live.get("stage_s") or {}).values()))]
    named = [(name, float(seconds)) for name, seconds in named if seconds]
    rest = max(live["wall_s"] - sum(seconds for _, seconds in named), 0.0)
    return [*named, ("not split out", rest)] if rest > 0.01 * live["wall_s"] or not named else named


def plot(jobs: dict, title: str, out: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sonarsim.core.atomic import atomic_write_bytes

    fig, ax = plt.subplots(figsize=(10, 0.6 * len(jobs) + 1.6))
    colours = {}
    cycle = plt.get_cmap("tab20").colors
    for row, (label, parts) in enumerate(jobs.items()):
        left = 0.0
        for name, seconds in parts:
            colour = colours.setdefault(name, cycle[len(colours) % len(cycle)])
            ax.barh(row, seconds, left=left, color=colour, label=name if name not in ax.get_legend_handles_labels()[1] else None)
            left += seconds
    ax.set_yticks(range(len(jobs)), list(jobs))
    ax.invert_yaxis()
    ax.set_xlabel("wall time [s]")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    fig.tight_layout()
    import io

    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=110)
    plt.close(fig)
    atomic_write_bytes(out, buffer.getvalue())


def main(argv=None) -> int:
    args = parse_args(argv)
    records = load_records(args.results, args.gpu)
    jobs = job_parts(records)
    if not jobs:
        print(f"error: no throughput_/dataset_/swath_/live_{args.gpu}.json in {args.results}: run benchmarks/gpu_suite.sh "
              f"first, or pass --results and --gpu", file=sys.stderr)
        return 2
    commits = sorted({str(record.get("commit", "?"))[:7] for record in records.values()})
    plot(jobs, f"Where the time goes ({args.gpu}, commit {', '.join(commits)})", args.out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
