"""Ray scale-out of the survey evaluation (the optional ``ray`` extra; the connection is sonarsim's).

Each Ray worker is an actor holding one evaluator (the caller's class, in practice
:class:`planning.evaluation.experiment.SurveyEvaluator`: assets, view bank and plan loaded once) and flies
the shards of (seed, survey index) pairs it is given; the driver keeps the shards in order, so the tables are those of a one-process run whatever the
number of workers. On CUDA each worker holds ``gpus_per_worker`` of a GPU (several may share one).
Ray is imported only here, and only when asked for.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from sonarsim.core.errors import ConfigError, SonarSimError

ACTOR_RESTARTS = 2
"""Times a worker that died is started again (its shard is then run again)."""
SHARDS_PER_WORKER = 4
"""Shards per worker: small enough for a live progress bar, large enough to keep workers busy."""
LIVE_COUNTERS = ("views_rendered", "render_launches", "render_s", "encode_s")
"""Live-view counters that add up over workers."""


class _Worker:
    """Body of a Ray actor: one evaluator for the whole run."""

    def __init__(self, config, evaluator_class):
        import torch

        if config.views == "replay":  # as run_tables does in one process
            torch.set_num_threads(1)
        self.evaluator = evaluator_class(config)

    def run(self, pairs):
        return self.evaluator.run(pairs)

    def provenance(self):
        return self.evaluator.provenance()


def _merge_provenance(parts: list[dict[str, Any]], workers: int) -> dict[str, Any]:
    """The first worker's provenance, with the live counters summed over all of them."""
    merged = dict(parts[0])
    if "live" in merged:
        live = dict(merged["live"])
        for key in LIVE_COUNTERS:
            if key in live:
                total = sum(part["live"][key] for part in parts)
                live[key] = round(total, 3) if isinstance(total, float) else total
        merged["live"] = live
    merged["workers"] = workers
    return merged


def evaluate_on_ray(config, pairs: Sequence[tuple[int, int]], evaluator_class: type, *,
                    on_surveys: Callable[[int], None] | None = None) -> dict:
    """Evaluate ``pairs`` on Ray workers; returns what ``evaluator.run`` returns, plus provenance.

    Args:
        config: the evaluation (``workers``, ``ray_address``, ``gpus_per_worker``, ``device``).
        pairs: (seed, survey index) of every survey, in table order.
        evaluator_class: built once per worker as ``evaluator_class(config)``; its ``run(pairs)``
            flies surveys and its ``provenance()`` describes them.
        on_surveys: receives the number of surveys done after each shard (progress).
    """
    from sonarsim.dataset._ray import connect, shutdown_quietly

    try:
        ray, owned = connect(config.ray_address, config.workers)
    except SonarSimError as exc:  # no Ray, or no cluster: one line, as the CLI prints it
        raise ConfigError(str(exc)) from None
    workers = []
    try:
        cuda = config.device.startswith("cuda")
        resources = ray.cluster_resources()
        gpus, cpus = resources.get("GPU", 0), resources.get("CPU", 0)
        if cuda and not gpus:
            raise ConfigError("device cuda: the Ray cluster has no GPU; use device cpu", fields=('device',))
        # Every worker must be placed at once, or its shards would wait forever.
        fit = int(gpus / config.gpus_per_worker + 1e-9) if cuda else int(cpus)
        count = config.workers or max(1, fit)  # unset: as many as the cluster holds
        if count > fit:
            what = f"{gpus:g} GPU{'s' if gpus != 1 else ''} at {config.gpus_per_worker:g} per worker" if cuda else f"{cpus:g} CPUs"
            raise ConfigError(f"workers {count}: the Ray cluster's {what} hold {fit} of them; "
                              f"ask for at most {fit}{' or lower gpus_per_worker' if cuda else ''}", fields=('workers', 'gpus_per_worker'))
        # Inside an actor Ray shows only its own GPU, as cuda:0; paths must mean the same to every worker.
        worker_config = dataclasses.replace(config, progress=False, workers=1, ray_address=None,
                                            device="cuda" if cuda else config.device,
                                            assets_dir=Path(config.assets_dir).resolve())
        actor = ray.remote(num_cpus=1, num_gpus=config.gpus_per_worker if cuda else 0, max_restarts=ACTOR_RESTARTS,
                           max_task_retries=ACTOR_RESTARTS)(_Worker)
        workers += [actor.remote(worker_config, evaluator_class) for _ in range(count)]
        size = max(1, math.ceil(len(pairs) / (SHARDS_PER_WORKER * count)))
        shards = deque(enumerate(pairs[i : i + size] for i in range(0, len(pairs), size)))
        idle, pending, done = deque(workers), {}, {}
        while shards or pending:
            while shards and idle:
                index, shard = shards.popleft()
                worker = idle.popleft()
                pending[worker.run.remote(list(shard))] = (index, worker, shard)
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                index, worker, shard = pending.pop(ref)
                try:
                    done[index] = ray.get(ref)
                except ray.exceptions.RayError as exc:
                    cause = getattr(exc, "cause", None) or exc
                    first, last = shard[0], shard[-1]
                    raise ConfigError(f"surveys {first}..{last} failed on a Ray worker: {type(cause).__name__}: "
                                      f"{' '.join(str(cause).split())}") from None
                idle.append(worker)
                if on_surveys is not None:
                    on_surveys(len(shard))
        parts = [done[i] for i in sorted(done)]
        provenance = _merge_provenance(ray.get([w.provenance.remote() for w in workers]), count)
        example = next((part["example"] for part in parts if part["example"] is not None), None)
        return {"surveys": [s for part in parts for s in part["surveys"]], "example": example, "provenance": provenance}
    finally:
        for worker in workers:  # a cluster we joined keeps running: free its GPUs now
            ray.kill(worker)
        if owned:
            shutdown_quietly(ray)
