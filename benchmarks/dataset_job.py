"""The whole dataset job, timed: ``generate_dataset`` into a fresh store, then ``verify`` of it.

    python benchmarks/dataset_job.py --targets 8000 --views 6 --device cuda --out-dir results/performance
    python benchmarks/dataset_job.py --targets 40 --views 6 --device cpu --out-dir /tmp/bench   # a small CPU run
    python benchmarks/dataset_job.py --targets 8000 --views 6 --device cuda --difficulty physical   # another preset

Writes ``OUT_DIR/dataset_<gpu or cpu>.json`` for the dataset's default preset, and
``OUT_DIR/dataset_<gpu or cpu>_<preset>.json`` for another ``--difficulty`` (rendered with that
preset's sonar model, as ``sonarsim dataset --difficulty`` does), each written after the job and
again after verify, with
  - ``views_per_s``: views of the whole job (setup, store creation, rendering, writing) per second
    of its wall time ``wall_s``;
  - ``render_views_per_s``: views per second of the time the job's main thread spent in the
    renderer (scene building, launches, waiting for the device and the copies to the host);
  - ``write_views_per_s``: views per second that the write pool sustains when all its threads are
    busy (views / (summed thread seconds hashing, compressing, writing / threads));
  - ``verify_s``: ``verify`` of the store (every chunk read and checked, 3 targets rendered again);
    ``verify_stage_s`` splits it by stage (``VerifyReport.stage_s``);
  - ``files``, ``bytes``: the store's file count and size; ``device_name``, the provenance keys (``commit``, ``dirty``, ``device``, ``date_utc``, ``argv``, ``versions``),
    ``config``; ``profile``: seconds per stage.
and ``warmup_s``: a two-target job into a throwaway store first (not in ``wall_s``), so that a fresh
machine's kernel compilation, paid once per kernel version, is not inside the timed job (as the other
benchmarks warm up), and ``host_pool_s``: the start of the host's worker processes
(``host_processes`` of them), made once before Warp starts and used by the warm-up, the job and
verify (not in ``wall_s`` nor ``verify_s``). It prints the profile. Into its default ``--out-dir results/performance`` it also regenerates results/performance/README.md.
The store goes to a temporary folder (``--store`` to choose; removed unless ``--keep``).
"""

from __future__ import annotations

import argparse
import logging
import os
import runpy
import shutil
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE.parent / "results" / "performance"
"""Where the benchmarks' results live (results/performance/README.md is made from them)."""


def parse_args(argv=None):
    from sonarsim.world.scene import DEFAULT_DIFFICULTY, DIFFICULTIES

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--targets", type=int, default=8000, help="targets N")
    p.add_argument("--views", type=int, default=6, help="views K per target")
    p.add_argument("--seed", type=int, default=0, help="dataset seed")
    p.add_argument("--difficulty", choices=sorted(DIFFICULTIES), default=DEFAULT_DIFFICULTY,
                   help="scene ranges and sonar model (sonarsim dataset's presets)")
    p.add_argument("--device", choices=("cpu", "cuda"), default="cuda", help="Warp device")
    p.add_argument("--batch", type=int, default=None, help="targets per launch (None: the job's default)")
    p.add_argument("--shard-targets", type=int, default=None, help="targets per shard file (None: the default)")
    p.add_argument("--out-dir", type=Path, default=RESULTS, help="folder of the results JSON")
    p.add_argument("--store", type=Path, default=None, help="store directory (must not exist; default: a temporary one)")
    p.add_argument("--keep", action="store_true", help="keep the store")
    return p.parse_args(argv)


def device_name(device: str) -> str:
    import warp as wp

    from sonarsim.core.provenance import cpu_model

    if device.startswith("cuda"):
        return wp.get_device(device).name
    return f"{cpu_model()} ({os.cpu_count()} cores)"


def job_record(args, summary, wall_s: float, device: str) -> dict:
    from sonarsim.core.provenance import provenance_record

    views = args.targets * args.views
    profile = summary.profile
    threads = profile.get("write_threads", 1)
    busy_s = (profile.get("cast_s", 0) + profile.get("hash_s", 0) + profile.get("compress_s", 0) + profile.get("write_s", 0)) / max(threads, 1)
    return {
        "benchmark": "dataset_job",
        "device_name": device_name(device),
        **provenance_record(device=summary.device, argv=sys.argv),
        "config": {"targets": args.targets, "views": args.views, "seed": args.seed, "difficulty": args.difficulty,
                   "batch_targets": summary.batch_targets,
                   "layout": summary.layout},
        "views": views,
        "wall_s": round(wall_s, 3),
        "views_per_s": round(views / wall_s, 1),
        "render_views_per_s": round(views / profile["render_s"], 1) if profile.get("render_s") else None,
        "write_views_per_s": round(views / busy_s, 1) if busy_s > 0 else None,
        "verify_s": None,
        "files": summary.store_files,
        "bytes": summary.store_bytes,
        "profile": profile,
    }


def warm_up(config, device: str, host) -> float:
    """Seconds of a two-target job of ``config`` into a throwaway store: it compiles (or loads) the kernels."""
    from dataclasses import replace

    from sonarsim import generate_dataset

    began = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="sonarsim-dataset-warm-up-") as folder:
        generate_dataset(replace(config, target_count=min(2, config.target_count)), Path(folder) / "store", device=device,
                         host=host)
    return time.perf_counter() - began


def save(record: dict, path: Path) -> None:
    from sonarsim.core.atomic import atomic_write_json

    atomic_write_json(path, record)


def print_profile(record: dict) -> None:
    p = record["profile"]
    print(f"{record['device_name']}: {record['views']} views in {record['wall_s']:.2f} s = {record['views_per_s']:.0f} views/s "
          f"(render {record['render_views_per_s']} views/s, write pool {record['write_views_per_s']} views/s)")
    print(f"  main thread: setup (draws, metadata) {p.get('setup_s', 0):.2f} s, store creation {p.get('create_s', 0):.2f} s, "
          f"renderer {p.get('render_s', 0):.2f} s (of it waiting for device-to-host copies {p.get('host_copy_wait_s', 0):.2f} s), "
          f"host staging {p.get('stage_s', 0):.2f} s, "
          f"waiting for the write pool {p.get('wait_s', 0):.2f} s")
    print(f"  write pool ({p.get('write_threads')} threads, summed): dtype conversion {p.get('cast_s', 0):.2f} s, "
          f"checksums {p.get('hash_s', 0):.2f} s, "
          f"compression {p.get('compress_s', 0):.2f} s, writes {p.get('write_s', 0):.2f} s")
    print(f"  store: {record['files']} files, {record['bytes'] / 1e6:.1f} MB ({record['config']['layout']})")
    if record["verify_s"] is not None:
        stages = ", ".join(f"{k} {v:.2f}" for k, v in record.get("verify_stage_s", {}).items())
        print(f"  verify: {record['verify_s']:.2f} s ({stages}), {'OK' if record['verify_ok'] else 'FAILED'}")


def main(argv=None) -> int:
    args = parse_args(argv)
    from sonarsim.dataset.hostpool import HostPool, default_processes

    # One pool for the warm-up, the job and verify, forked before Warp starts (as the dataset and
    # verify commands fork theirs at their start); forking this process once it holds a CUDA context
    # took longer than the draws it serves. Its start is timed apart (host_pool_s).
    began = time.perf_counter()
    host = HostPool(default_processes(args.targets))
    host_pool_s = time.perf_counter() - began
    try:
        return _main(args, host, host_pool_s)
    finally:
        host.close()


def _main(args, host, host_pool_s: float) -> int:
    import warp as wp

    wp.config.log_level = logging.WARNING
    from sonarsim.core.atomic import check_output_path
    from sonarsim import DatasetConfig, generate_dataset
    from sonarsim.core.errors import ProjectError
    from sonarsim.world.scene import DEFAULT_DIFFICULTY, DIFFICULTIES
    from sonarsim.dataset.verify import verify_dataset

    device = "cuda:0" if args.device == "cuda" else "cpu"
    temp = None
    store = args.store
    if store is None:
        temp = Path(tempfile.mkdtemp(prefix="sonarsim-dataset-job-"))
        store = temp / "store"
    try:
        config = DatasetConfig(target_count=args.targets, view_count=args.views, seed=args.seed,
                               sonar=DIFFICULTIES[args.difficulty].sonar_config(), scene=DIFFICULTIES[args.difficulty].scene)
        check_output_path(args.out_dir / "dataset_cpu.json", what="--out-dir")
        warmup_s = warm_up(config, device, host)
        began = time.perf_counter()
        summary = generate_dataset(config, store, device=device, batch_targets=args.batch, shard_targets=args.shard_targets,
                                   host=host)
        wall_s = time.perf_counter() - began
        record = job_record(args, summary, wall_s, device)
        record.update(warmup_s=round(warmup_s, 3), host_pool_s=round(host_pool_s, 3), host_processes=host.processes)
        preset = "" if args.difficulty == DEFAULT_DIFFICULTY else f"_{args.difficulty}"
        from sonarsim.core.provenance import device_short_name

        out = args.out_dir / f"dataset_{device_short_name(device, record['device_name'])}{preset}.json"
        save(record, out)
        began = time.perf_counter()
        report = verify_dataset(store, samples=3, device=device, host=host)
        record.update(verify_s=round(time.perf_counter() - began, 3), verify_stage_s=report.stage_s, verify_ok=report.ok)
        save(record, out)
        print_profile(record)
        if not report.ok:
            print(report.format())
        print(f"wrote {out}")
    except ProjectError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    finally:
        if temp is not None and not args.keep:
            shutil.rmtree(temp, ignore_errors=True)
    if args.out_dir.resolve() == RESULTS.resolve():
        runpy.run_path(str(HERE / "make_results.py"), run_name="make_results")["main"]([])
    return 0 if report.ok else 1


if __name__ == "__main__":
    sys.exit(main())
