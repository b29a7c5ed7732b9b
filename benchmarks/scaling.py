"""Scaling of dataset generation over Ray workers, and the check that every store is the same.

    python benchmarks/scaling.py --targets 8000 --workers 1 2 4 --device cuda --out /tmp/scaling
    python benchmarks/scaling.py --targets 48 --workers 1 2 --device cpu --out /tmp/scaling --md results/performance/scaling_cpu.md
    python benchmarks/scaling.py --targets 8000 --workers 1 2 4 --device cuda --gpus-per-worker 0.25 --live-surveys 20 --out /tmp/scaling

With ``--live-surveys N`` it also runs the closed-loop survey evaluation (``planning evaluate
--views live``) on 1..G workers and checks that its tables equal the one-worker run's.

For each worker count G it runs ``python -m sonarsim dataset --workers G`` (G = 1 as a real
one-worker Ray run) into its own store, reads the job's own wall time from the store's ``attrs["runs"]``, and compares every target's images and labels with the first store's, target by
target. Scaling efficiency is views/s(G) / (G * views/s(1)). Writes a Markdown table with device,
commit and date.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_text, written_together
from sonarsim.core.provenance import provenance_record


def run_store(out: Path, targets: int, workers: int, device: str, seed: int, gpus_per_worker: float) -> dict:
    if out.exists():
        shutil.rmtree(out)
    command = [sys.executable, "-m", "sonarsim", "dataset", "--out", str(out), "--targets", str(targets),
               "--views", "6", "--seed", str(seed), "--device", device, "--workers", str(workers), "--ray", "local",
               "--gpus-per-worker", str(gpus_per_worker), "--no-progress"]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:
        raise SystemExit(f"error: {' '.join(command)} failed: {done.stderr.strip().splitlines()[-1:]}")
    from sonarsim.dataset.zarr_v3 import open_v3_group

    run = open_v3_group(out, mode="r").attrs["runs"][-1]
    return {"workers": workers, "run": run, "summary": done.stdout.strip()}


def same_targets(a: Path, b: Path) -> tuple[int, int]:
    """(targets equal, targets compared), chunk by chunk."""
    from sonarsim.dataset.zarr_v3 import open_v3_group

    ga, gb = open_v3_group(a, mode="r"), open_v3_group(b, mode="r")
    equal = 0
    n = ga["images"].shape[0]
    for i in range(n):
        if np.array_equal(ga["images"][i], gb["images"][i], equal_nan=True) and np.array_equal(ga["labels"][i], gb["labels"][i]):
            equal += 1
    return equal, n


def live_scaling(args) -> list[str]:
    """The closed-loop evaluation (every view rendered on demand) on 1..G workers: Markdown lines."""
    rows = []
    for workers in args.workers:
        out = args.out / f"live{workers}"
        command = [sys.executable, "-m", "planning", "evaluate", "--preset", "paper", "--views", "live", "--seeds", "1",
                   "--surveys", str(args.live_surveys), "--device", args.device, "--workers", str(workers), "--ray", "local",
                   "--gpus-per-worker", str(args.gpus_per_worker), "--out", str(out), "--no-plots", "--no-progress"]
        if args.assets:
            command += ["--assets", args.assets]
        done = subprocess.run(command, capture_output=True, text=True)
        if done.returncode != 0:
            raise SystemExit(f"error: {' '.join(command)} failed: {done.stderr.strip().splitlines()[-1:]}")
        record = json.loads((out / "evaluation_live.json").read_text())
        tables = b"".join((out / name).read_bytes() for name in ("table1_live.csv", "table2_live.csv"))
        rows.append({"workers": workers, "wall_s": record["wall_time_s"], "tables": tables,
                     "views": record["assets"]["live"]["views_rendered"]})
        print(f"live, {workers} worker(s): {record['wall_time_s']:.1f} s", flush=True)
    base = rows[0]
    lines = ["", f"Closed-loop evaluation (`planning evaluate --views live`, 1 seed x {args.live_surveys} surveys, "
                 f"{base['views']} views rendered on demand) on the same workers:", "",
             "| workers | wall s | speed-up | tables identical to the first run |", "| ---: | ---: | ---: | :---: |"]
    for row in rows:
        lines.append(f"| {row['workers']} | {row['wall_s']:.1f} | {base['wall_s'] / row['wall_s']:.2f} | "
                     f"{'yes' if row['tables'] == base['tables'] else 'no'} |")
    return lines


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--targets", type=int, default=8000, help="targets per store")
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4], help="worker counts to run")
    p.add_argument("--device", default="cuda", help="device of every worker")
    p.add_argument("--seed", type=int, default=0, help="dataset seed")
    p.add_argument("--gpus-per-worker", type=float, default=1.0,
                   help="share of a GPU per worker (e.g. 0.25: up to four workers on one GPU)")
    p.add_argument("--out", type=Path, required=True, help="folder for the stores")
    p.add_argument("--md", type=Path, default=None, help="write the Markdown table here")
    p.add_argument("--live-surveys", type=int, default=0,
                   help="also time `planning evaluate --views live` on the same workers with this many surveys (0: no)")
    p.add_argument("--assets", default=None, help="assets folder of the live evaluation (None: the shipped assets/)")
    args = p.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for workers in args.workers:
        rows.append(run_store(args.out / f"w{workers}", args.targets, workers, args.device, args.seed, args.gpus_per_worker))
        rows[-1]["views_per_s"] = args.targets * 6 / rows[-1]["run"]["wall_s"]
        print(f"{workers} worker(s): {rows[-1]['views_per_s']:.1f} views/s over the whole job", flush=True)
    base = rows[0]
    for row in rows:
        row["equal"], row["compared"] = same_targets(args.out / f"w{base['workers']}", args.out / f"w{row['workers']}")
    provenance = provenance_record(device=args.device, argv=sys.argv)
    commit, date = provenance["commit"][:7], provenance["date_utc"]
    machine = f"{platform.node()} ({os.cpu_count()} cores)"
    lines = [f"## Dataset scaling over Ray workers ({args.device})", "",
             f"`python benchmarks/scaling.py --targets {args.targets} --workers {' '.join(map(str, args.workers))} --device {args.device}"
             f"{f' --gpus-per-worker {args.gpus_per_worker:g}' if args.gpus_per_worker != 1 else ''}"
             f"{f' --live-surveys {args.live_surveys}' if args.live_surveys else ''}`; "
             f"{machine}, commit `{commit}`, {date}. Wall time is the job's own record (`attrs['runs']`); views/s = views / wall time.", "",
             "| workers | wall s | views/s | scaling efficiency | targets identical to the first store |",
             "| ---: | ---: | ---: | ---: | ---: |"]
    base_rate = base["views_per_s"]
    for row in rows:
        rate = row["views_per_s"]
        lines.append(f"| {row['workers']} | {row['run']['wall_s']:.1f} | {rate:.1f} | {rate / (row['workers'] * base_rate):.0%} | "
                     f"{row['equal']} / {row['compared']} |")
    if args.live_surveys > 0:
        lines += live_scaling(args)
    text = "\n".join(lines) + "\n"
    print(text)
    with written_together(args.out / "scaling.json", args.md) as (js, md):
        atomic_write_text(js, json.dumps({**provenance, "rows": rows}, indent=1, default=str))
        if md:
            atomic_write_text(md, text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
