"""CPU inference time per target of the shipped classifiers: six 120 x 120 views in, class out.

    python benchmarks/inference_cpu.py [--assets DIR] [--targets 50] [--threads 1 2]

One target is one forward pass over its K views (encoder on the K images as one batch, then the
head on the view graph), batch size 1, eval mode, no autograd, float32. The images are drawn from a
seeded gamma distribution (the timing of these fixed-shape networks does not depend on content);
the first 5 targets warm up and are not timed. Writes results/performance/inference_cpu.md and .json.
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np
import torch

from learn.classifiers.checkpoint import load_checkpoint
from sonarsim.core.atomic import atomic_write_json, atomic_write_text, written_together
from sonarsim.core.provenance import provenance_record
from sonarsim.core.shipped import assets_dir

KINDS = ("gmvatr-avg", "gmvatr", "view-gcn", "sv", "imvp")
WARMUP = 5


def time_per_target(model, views: torch.Tensor, angles: torch.Tensor, targets: int) -> list[float]:
    """Wall seconds of each timed target's forward pass."""
    seconds = []
    with torch.no_grad():
        for index in range(WARMUP + targets):
            started = time.perf_counter()
            model(views[index], angles)
            if index >= WARMUP:
                seconds.append(time.perf_counter() - started)
    return seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    parser.add_argument("--assets", type=Path, default=assets_dir(), help="shipped classifiers (default: the installed assets)")
    parser.add_argument("--targets", type=int, default=50, help="timed targets per model")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="torch intra-op thread counts")
    parser.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "results" / "performance" / "inference_cpu")
    args = parser.parse_args(argv)
    if args.targets < 1 or min(args.threads) < 1:
        parser.error("--targets and --threads must be >= 1")

    rows = []
    for kind in KINDS:
        loaded = load_checkpoint(args.assets / "classifiers" / f"{kind}.pt", device="cpu")
        model, config = loaded.model.eval(), loaded.model.config
        size = loaded.sidecar["dataset"]["image_shape"]
        rng = np.random.default_rng(0)
        views = torch.from_numpy(rng.gamma(1.0, 0.05, size=(WARMUP + args.targets, config.view_count, 1, *size))
                                 .astype(np.float32))
        angles = torch.arange(config.view_count, dtype=torch.float32) * (2 * np.pi / config.view_count)
        for threads in args.threads:
            torch.set_num_threads(threads)
            seconds = np.asarray(time_per_target(model, views, angles, args.targets))
            rows.append({"model": kind, "threads": threads, "views": config.view_count,
                         "median_ms": 1e3 * float(np.median(seconds)), "p90_ms": 1e3 * float(np.quantile(seconds, 0.9)),
                         "parameters": sum(p.numel() for p in model.parameters())})
            print(f"{kind:10s} {threads} thread(s): {rows[-1]['median_ms']:.1f} ms per target (median)", flush=True)

    record = {"rows": rows, **provenance_record(device="cpu", argv=sys.argv),
              "machine": f"{platform.processor() or platform.machine()} ({os.cpu_count()} cores)",
        "torch": torch.__version__, "targets": args.targets, "assets": str(args.assets)}
    lines = ["## CPU inference time per target (shipped classifiers)", "",
             f"`python benchmarks/inference_cpu.py --targets {args.targets} "
             f"--threads {' '.join(map(str, args.threads))}` on {record['machine']}, torch {record['torch']}, "
             f"commit {record['commit'][:7]}, {record['date_utc']}. One "
             "target = its 6 views through the encoder as one batch, then the head; batch size 1, float32, "
             f"{WARMUP} warm-up targets.", "",
             "| model | parameters | torch threads | median [ms] | p90 [ms] |", "| --- | ---: | ---: | ---: | ---: |"]
    lines += [f"| {r['model']} | {r['parameters']:,} | {r['threads']} | {r['median_ms']:.1f} | {r['p90_ms']:.1f} |"
              for r in rows]
    with written_together(args.out.with_suffix(".json"), args.out.with_suffix(".md")) as (js, md):
        atomic_write_json(js, record)
        atomic_write_text(md, "\n".join(lines) + "\n")
    print(f"wrote {args.out.with_suffix('.md')} and .json")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
