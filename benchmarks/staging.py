"""The dataset writer's host staging, timed while its write pool is busy.

    python benchmarks/staging.py                       # this machine: its cores as write threads
    python benchmarks/staging.py --write-threads 16    # as on a 16-core GPU host

The main thread of a dataset job copies each rendered batch (float32 images, uint8 labels) out of
the renderer's pinned buffers into the buffers of the store's units (shards), while the write pool
converts, hashes, compresses and writes full units. Each copy releases the GIL, and the main thread
must take it back before the next one, from pool threads that hold it in turns between their own
GIL-free calls. So the number of copies per batch, not the bytes, can set the staging time. This
benchmark times two ways of staging the same batches:
  - ``per-target``: one copy per target and array (the writer up to commit a8ced24);
  - ``per-run``: one copy per run of a unit's consecutive targets and array (``unit_runs``, now);
each with the pool idle (0 threads) and with ``--write-threads`` threads running the store's own
``write_unit`` on synthetic units into a temporary folder the whole time. No renderer, no GPU: the
copies read a seeded random batch. The busy writers' own rate is reported too (views converted,
hashed, compressed and written per second while the main thread stages): the host's write capacity,
which a dataset job needs above the renderer's rate. It counts the units finished between the first
and the last timing, whole, so it may be off by up to one unit per thread at either end.
Writes ``OUT_DIR/staging_<cores>cores_<threads>threads.json`` and ``.md``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from sonarsim.core.atomic import atomic_write_json, atomic_write_text, written_together
from sonarsim.dataset.integrity import thread_count
from sonarsim.dataset.layout import StoreLayout
from sonarsim.dataset.writer import unit_folders, unit_runs, write_unit
from sonarsim.core.provenance import cpu_model, provenance_record

RESULTS = Path(__file__).resolve().parents[1] / "results" / "performance"
"""Where the benchmarks' results live."""
STRATEGIES = ("per-target", "per-run")
IMAGE_SHAPE = (120, 120)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--write-threads", type=int, default=thread_count(), help="busy write threads (default: the cores)")
    p.add_argument("--batch-targets", type=int, default=256, help="targets per rendered batch")
    p.add_argument("--shard-targets", type=int, default=32, help="targets per unit (shard)")
    p.add_argument("--views", type=int, default=6, help="views per target")
    p.add_argument("--batches", type=int, default=16, help="batches staged per timing")
    p.add_argument("--repeats", type=int, default=9, help="timings per case (the median is reported)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic batch and units")
    p.add_argument("--out-dir", type=Path, default=RESULTS, help="folder of the results")
    args = p.parse_args(argv)
    for name in ("batch_targets", "shard_targets", "views", "batches", "repeats"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be at least 1")
    if args.write_threads < 0:
        p.error("--write-threads must be 0 or more")
    return args


def copy_spans(strategy: str, batch: list[int], layout: StoreLayout) -> list[tuple[int, int]]:
    """[pos, stop) spans of a batch that one copy each moves into a unit buffer."""
    if strategy == "per-target":
        return [(pos, pos + 1) for pos in range(len(batch))]
    return unit_runs(batch, layout)


def stage(strategy: str, args, layout: StoreLayout, image: np.ndarray, labels: np.ndarray, units: dict) -> float:
    """Seconds to stage ``args.batches`` batches into unit buffers, as the writer does."""
    batch = list(range(args.batch_targets))
    spans = copy_spans(strategy, batch, layout)
    began = time.perf_counter()
    for _ in range(args.batches):
        for pos, stop in spans:
            unit = layout.unit_of(batch[pos])
            at = batch[pos] - unit * layout.unit_targets
            units[unit][0][at : at + stop - pos] = image[pos:stop]
            units[unit][1][at : at + stop - pos] = labels[pos:stop]
    return time.perf_counter() - began


def keep_writing(folder: Path, layout: StoreLayout, unit: int, images: np.ndarray, labels: np.ndarray,
                 stop: threading.Event, written: list[int]) -> None:
    """Write one unit again and again until ``stop``; ``written[unit]`` counts the finished writes
    (one slot per thread, so no two threads update the same count)."""
    while not stop.is_set():
        write_unit(folder, layout, unit, images, labels, "float16", bytes(16))
        written[unit] += 1


def timed(threads: int, args, layout, image, labels, units, unit_data, folder: Path) -> tuple[dict[str, list[float]], dict]:
    """Staging timings [µs per view] of each strategy with ``threads`` busy writers, the strategies
    taking turns (so that both meet the same mix of the writers' phases), and the writers' rate over
    the same time."""
    stop = threading.Event()
    written = [0] * threads
    workers = [threading.Thread(target=keep_writing, args=(folder, layout, i, *unit_data, stop, written), daemon=True)
               for i in range(threads)]
    for worker in workers:
        worker.start()
    try:
        time.sleep(0.5 if threads else 0.0)  # let the writers get going
        views = args.batches * args.batch_targets * args.views
        times: dict[str, list[float]] = {strategy: [] for strategy in STRATEGIES}
        units_before, began = sum(written), time.perf_counter()
        for _ in range(args.repeats):
            for strategy in STRATEGIES:
                times[strategy].append(stage(strategy, args, layout, image, labels, units) / views * 1e6)
        seconds, units_written = time.perf_counter() - began, sum(written) - units_before
        unit_views = layout.unit_targets * args.views
        pool = {"write_threads": threads, "units_written": units_written, "seconds": round(seconds, 6),
                "write_views_per_s": round(units_written * unit_views / seconds, 1) if threads else None}
        return times, pool
    finally:
        stop.set()
        for worker in workers:
            worker.join()


def markdown(record: dict) -> str:
    c = record["config"]
    lines = [
        "## Host staging of the dataset writer, with its write pool busy",
        "",
        f"`python benchmarks/staging.py --write-threads {c['write_threads']}` on {record['device_name']}, "
        f"commit {record['commit'][:7]}, {record['date_utc']}. Batches of {c['batch_targets']} targets x {c['views']} views "
        f"(120 x 120 float32 images and uint8 labels) copied into units of {c['shard_targets']} targets; "
        f"median of {c['repeats']} timings of {c['batches']} batches each, the two stagings taking turns.",
        "",
        "| staging | copies per batch | write threads busy | µs per view, median | range |",
        "| --- | ---: | ---: | ---: | ---: |",
    ]
    for row in record["rows"]:
        lines.append(f"| {row['strategy']} | {row['copies_per_batch']} | {row['write_threads']} | {row['us_per_view']:.1f} | {row['us_per_view_min']:.1f}-{row['us_per_view_max']:.1f} |")
    for pool in record["write_pool"]:
        if pool["write_threads"]:
            lines += ["", f"Meanwhile the {pool['write_threads']} busy writers finished {pool['units_written']} units of "
                      f"{c['shard_targets'] * c['views']} views in {pool['seconds']:.1f} s: {pool['write_views_per_s']:,.0f} views/s "
                      "converted to float16, hashed, compressed and written (the host's write capacity beside the staging)."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    args = parse_args(argv)
    layout = StoreLayout(args.shard_targets)
    rng = np.random.default_rng(args.seed)
    shape = (args.batch_targets, args.views, *IMAGE_SHAPE)
    image = rng.gamma(2.0, 0.5, size=shape).astype(np.float32)
    labels = rng.integers(0, 3, size=shape, dtype=np.uint8)
    unit_count = layout.unit_of(args.batch_targets - 1) + 1
    units = {u: (np.empty((layout.unit_targets, *shape[1:]), np.float32), np.empty((layout.unit_targets, *shape[1:]), np.uint8))
             for u in range(unit_count)}
    unit_data = (image[: layout.unit_targets].copy(), labels[: layout.unit_targets].copy())
    rows, pools = [], []
    with tempfile.TemporaryDirectory(prefix="sonarsim-staging-") as temp:
        folder = Path(temp)
        unit_folders(folder, layout, range(args.write_threads))
        for threads in sorted({0, args.write_threads}):
            timings, pool = timed(threads, args, layout, image, labels, units, unit_data, folder)
            pools.append(pool)
            if threads:
                print(f"write pool: {threads} threads, {pool['units_written']} units in {pool['seconds']:.1f} s, "
                      f"{pool['write_views_per_s']:,.0f} views/s", flush=True)
            for strategy, times in timings.items():
                copies = 2 * len(copy_spans(strategy, list(range(args.batch_targets)), layout))  # images and labels
                row = {"strategy": strategy, "copies_per_batch": copies,
                       "write_threads": threads, "us_per_view": round(statistics.median(times), 2),
                       "us_per_view_min": round(min(times), 2), "us_per_view_max": round(max(times), 2),
                       "us_per_view_all": [round(t, 2) for t in times]}
                rows.append(row)
                print(f"{strategy:10s} {row['copies_per_batch']:4d} copies/batch, {threads:2d} busy writers: "
                      f"median {row['us_per_view']:6.1f} µs/view (range {row['us_per_view_min']:.1f}-{row['us_per_view_max']:.1f})", flush=True)
    record = {"benchmark": "staging", "device_name": f"{cpu_model()} ({os.cpu_count()} cores)", **provenance_record(device="cpu", argv=sys.argv),
              "config": {k: getattr(args, k) for k in ("write_threads", "batch_targets", "shard_targets", "views", "batches", "repeats", "seed")},
              "rows": rows, "write_pool": pools}
    name = f"staging_{os.cpu_count()}cores_{args.write_threads}threads"
    with written_together(args.out_dir / f"{name}.json", args.out_dir / f"{name}.md") as (js, md):
        atomic_write_json(js, record)
        atomic_write_text(md, markdown(record))
    print(f"wrote {args.out_dir / name}.json and .md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
