"""Ray scale-out of dataset generation (the optional ``ray`` extra).

Shards of target indices (``batch_targets`` each) run as Ray tasks, one GPU each where the
cluster has GPUs; each task renders its targets and writes them straight into the store, which
must sit on a filesystem every worker sees. A task whose worker dies is retried
(``max_retries``); a retry writes the same bytes again, so the store does not depend on how the
work was spread. Ray is imported only here, and only when asked for.
"""

from __future__ import annotations

import atexit
import contextlib
import logging
import os
import signal
import sys
import threading
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path

from sonarsim.core.errors import DatasetError

INSTALL_HINT = 'pip install -e ".[ray]" (or pip install "ray>=2.9")'
TASK_RETRIES = 3
"""Times a shard is run again after its worker died."""


def import_ray():
    """The ``ray`` module, or DatasetError telling how to install it."""
    try:
        import ray
    except ImportError:
        raise DatasetError(f"workers > 1 and ray_address need Ray, which is not installed; install it with {INSTALL_HINT}", fields=('workers', 'ray_address')) from None
    return ray


def connect(address: str | None, workers: int | None):
    """Ray, with a cluster: this process's own if it has one, else a local cluster of ``workers``
    CPUs (``address`` None or 'local') or the running one at ``address``.

    Returns:
        (the ``ray`` module, whether this call started the connection, to shut it down after).

    Raises:
        DatasetError: Ray is not installed, or the cluster could not be started or joined.
    """
    local = address in (None, "local")
    if not local:
        check_reachable(address)  # in seconds, where ray.init would retry for minutes
    ray = import_ray()
    if ray.is_initialized():
        return ray, False
    options = dict(include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR, configure_logging=True)
    # Workers compile nothing if they share the driver's Warp kernel cache.
    cache = os.environ.get("WARP_CACHE_PATH")
    if cache:
        options["runtime_env"] = {"env_vars": {"WARP_CACHE_PATH": str(Path(cache).resolve())}}
    try:
        with stdout_to_stderr():  # Ray's banners and warnings never mix with a command's results
            if local:
                ray.init(address="local", num_cpus=workers or 1, **options)
            else:
                ray.init(address=address, **options)
    except Exception as exc:  # Ray raises ConnectionError, RuntimeError, ValueError, ...
        where = "start a local Ray cluster" if local else f"join the Ray cluster at {address}"
        detail = " ".join(str(exc).split())  # one line, whatever Ray wrote
        raise DatasetError(f"cannot {where}: {type(exc).__name__}: {detail}") from None
    if local:
        shutdown_with_driver(ray)
    return ray, True


REACH_TIMEOUT_S = 5.0
"""How long a cluster's address may take to answer a TCP connection [s] (Ray itself retries for minutes)."""


def check_reachable(address: str, timeout_s: float = REACH_TIMEOUT_S) -> None:
    """Refuse, within ``timeout_s``, a cluster address that is malformed or where nothing listens.

    ``auto`` (Ray finds the cluster itself) passes untouched; ``host:port`` and ``ray://host:port``
    must name a port, resolve and accept a TCP connection.

    Raises:
        DatasetError: one line naming the address and what is wrong with it.
    """
    import socket

    if address == "auto":
        return
    where = address.removeprefix("ray://")
    host, _, port = where.rpartition(":")
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise DatasetError(f"Ray address {address!r} is not auto, local, HOST:PORT or ray://HOST:PORT")
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout_s):
            pass
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise DatasetError(f"no Ray cluster answers at {address} ({reason}): start one there (ray start --head) "
                           "or give its address") from None


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[None]:
    """Send what is written to stdout, by Python or by native code (file descriptor 1), to stderr."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def shutdown_with_driver(ray) -> None:
    """Shut a cluster this process started down when the process ends: at exit, and on SIGTERM or
    SIGHUP (a scheduler stopping the job, a closed terminal), which would otherwise end the
    process without running exit handlers and leave Ray's agents running. SIGINT already raises
    KeyboardInterrupt, after which the exit handler runs. Nothing can run on SIGKILL."""
    atexit.register(shutdown_quietly, ray)
    if threading.current_thread() is not threading.main_thread():
        return  # signal handlers can only be set from the main thread

    def on_signal(signum, frame):
        shutdown_quietly(ray)
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)  # end as the signal would have, with its exit status

    for signum in (signal.SIGTERM, signal.SIGHUP):
        if signal.getsignal(signum) in (signal.SIG_DFL, None):
            signal.signal(signum, on_signal)


def shutdown_quietly(ray) -> None:
    """``ray.shutdown()`` if connected, with anything Ray prints sent to stderr."""
    if ray.is_initialized():
        with stdout_to_stderr():
            ray.shutdown()


def _render_shard_task(config_dict: dict, path: str, indices: list[int], layout: dict, device: str, batch_targets: int) -> int:
    """Body of a Ray task: render and write whole units (shards) of targets; returns the count written.

    A CPU task holds one of the cluster's CPUs, so it renders on one thread.
    """
    from sonarsim.dataset.config import DatasetConfig
    from sonarsim.dataset.writer import render_shard

    config = DatasetConfig.from_dict(config_dict)
    return render_shard(config, path, indices, layout, device=device, batch_targets=batch_targets, cpu_threads=1)


def _tasks(indices: list[int], unit_targets: int, batch_targets: int) -> list[list[int]]:
    """Sorted target indices cut into tasks of whole units, about ``batch_targets`` targets each."""
    units: dict[int, list[int]] = {}
    for n in sorted(indices):
        units.setdefault(n // unit_targets, []).append(n)
    tasks, current = [], []
    for unit in sorted(units):
        current.extend(units[unit])
        if len(current) >= batch_targets:
            tasks.append(current)
            current = []
    return tasks + ([current] if current else [])


class RayRunner:
    """A Ray connection for one ``generate_dataset`` run: local cluster or joined cluster."""

    def __init__(self, *, workers: int | None, address: str | None, device: str | None, log: Callable[[str], None],
                 gpus_per_worker: float = 1.0):
        """
        Args:
            workers: tasks in flight at once (a local cluster gets as many CPUs); None: 1 on a
                local cluster, as many as the joined cluster has GPUs (or CPUs) otherwise.
            address: None or 'local' to start a local cluster, else a cluster address to join.
            device: 'cpu', 'cuda' (or 'cuda:N', taken as 'cuda'), or None for GPUs where the
                cluster has them.
            log: receives warnings.
            gpus_per_worker: share of a GPU each CUDA task holds, in (0, 1].
        """
        local = address in (None, "local")
        # A local cluster renders like this process does (same machine, same devices).
        self.local = local
        ray, self._owned = connect(address, workers)
        self._ray = ray
        try:
            gpus = int(ray.cluster_resources().get("GPU", 0))
            if device is None:
                kind = "cuda" if gpus else "cpu"
            elif device == "cpu" or device.startswith("cuda"):
                kind = "cpu" if device == "cpu" else "cuda"
            else:
                raise DatasetError(f"device must be cpu, cuda or cuda:N (got {device!r})", fields=('device',))
            if kind == "cuda" and not gpus:
                raise DatasetError("device cuda: the Ray cluster has no GPU; use device cpu", fields=('device',))
            fit = int(gpus / gpus_per_worker + 1e-9)  # CUDA tasks the cluster's GPUs hold at once
            if workers is None:
                workers = 1 if local else max(1, fit if kind == "cuda" else int(ray.cluster_resources().get("CPU", 1)))
            if kind == "cuda" and workers > fit:
                log(f"warning: {workers} workers asked for but the cluster's {gpus} GPU{'s' if gpus != 1 else ''} hold "
                    f"{fit} task{'s' if fit != 1 else ''} of {gpus_per_worker:g} GPU at once")
        except BaseException:
            self.close()
            raise
        self.device = kind
        self.workers = workers
        # Inside a task Ray shows the task only its own GPU, as cuda:0.
        self._task_device = "cuda:0" if kind == "cuda" else "cpu"
        self._task = ray.remote(
            num_cpus=1, num_gpus=gpus_per_worker if kind == "cuda" else 0, max_retries=TASK_RETRIES, retry_exceptions=False
        )(_render_shard_task).options(name="render_shard")

    def render(
        self,
        config,
        path: Path,
        indices: Sequence[int],
        layout: dict,
        *,
        unit_targets: int,
        batch_targets: int,
        on_done: Callable[[int], None] | None = None,
    ) -> int:
        """Render targets on the cluster, ``workers`` tasks at a time, each task about
        ``batch_targets`` targets made of whole store units (shards of ``unit_targets``).

        Returns:
            Targets written. Raises DatasetError if a task fails after its retries (the store
            stays resumable).
        """
        ray = self._ray
        shards = deque(_tasks([int(n) for n in indices], unit_targets, batch_targets))
        config_dict = config.to_dict()
        where = str(Path(path).resolve())
        pending: dict = {}
        written = 0
        while shards or pending:
            while shards and len(pending) < self.workers:
                shard = shards.popleft()
                pending[self._task.remote(config_dict, where, shard, layout, self._task_device, batch_targets)] = shard
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                shard = pending.pop(ref)
                try:
                    count = ray.get(ref)
                except ray.exceptions.RayTaskError as exc:
                    cause = exc.cause if getattr(exc, "cause", None) is not None else exc
                    detail = " ".join(str(cause).split())
                    raise DatasetError(f"targets {shard[0]}..{shard[-1]} failed on a Ray worker: {type(cause).__name__}: {detail}") from None
                except ray.exceptions.RayError as exc:
                    detail = " ".join(str(exc).split())
                    raise DatasetError(
                        f"targets {shard[0]}..{shard[-1]} failed after {TASK_RETRIES} retries: {type(exc).__name__}: {detail}"
                    ) from None
                written += count
                if on_done:
                    on_done(count)
        return written

    def close(self) -> None:
        """Shut down a Ray connection this runner opened (one it found open stays open)."""
        if self._owned:
            shutdown_quietly(self._ray)
