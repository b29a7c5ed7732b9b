"""``generate_dataset``: write a store, or finish one that an earlier run of the same config began.

Order of a run: options checked; the store directory locked (one job per store); an existing
store's config, array metadata and per-target metadata compared with this config's, and one stored
target rendered again (a changed simulator is refused), all before anything is written; then the
targets without a completion record, and those of earlier runs that fail their check, are rendered
and written unit by unit; ``attrs["complete"]`` is set last. A fresh store is not read back: its
checksum records are computed from the bytes written, and ``verify`` reads everything.
"""

from __future__ import annotations

import os
import platform
import shutil
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.core.atomic import remove_after_writes
from sonarsim.core.device import run_arithmetic, terrain_query_for
from sonarsim.core.errors import ConfigError, DatasetError
from sonarsim.core.provenance import git_commit, provenance_record
from sonarsim.world.targets import CLASS_NAMES, CLASS_SHAPES
from sonarsim.dataset.config import DEFAULT_BATCH_TARGETS, FORMAT, SPLIT_NAMES, DatasetConfig
from sonarsim.dataset.hostpool import HostPool, default_processes
from sonarsim.dataset.identity import _json, check_arrays, check_identity
from sonarsim.dataset.integrity import (
    StoreBinding, check_targets, check_unit, describe_problems, read_records, read_target, store_key, target_record,
)
from sonarsim.dataset.layout import (
    STAGING_DIR, StoreLayout, array_specs, create_arrays, inspect_out_dir, open_store, publish_staged, read_attrs,
    remove_staging, remove_temp_files, store_size, write_attrs,
)
from sonarsim.dataset.lock import StoreLock
from sonarsim.dataset.writer import TargetRenderer, render_draws
from sonarsim.dataset.zarr_v3 import open_v3_group
from sonarsim.oid.render import SideScanRenderer, default_device
from sonarsim.oid.view import LABEL_NAMES


@dataclass
class DatasetSummary:
    """What a ``generate_dataset`` run did."""

    path: str
    target_count: int
    view_count: int
    rendered_targets: int
    """Targets rendered by this run (whole shards: those with a target not done or failing its check)."""
    reused_targets: int
    """Targets already complete in the store when this run started."""
    repaired_targets: int
    """Targets of earlier runs whose chunks failed their check, rendered again by this run."""
    class_counts: dict[str, int]
    split_counts: dict[str, int]
    device: str
    batch_targets: int
    workers: int
    wall_s: float
    """Whole run [s]."""
    render_s: float
    """Rendering and writing [s]."""
    views_per_s: float
    """Views rendered and written per second of ``render_s``."""
    store_bytes: int
    store_files: int
    disk_bytes: int
    complete: bool
    layout: str = "one file per chunk"
    """How the per-target arrays are split into files."""
    profile: dict = field(default_factory=dict)
    """Seconds per stage of this run (setup, check, render, stage, hash, compress, write; the pool's summed over threads)."""
    ranges: str = "defaults"
    """The scenes' randomisation ranges that differ from the defaults (``SceneRanges.describe``)."""

    def format(self) -> str:
        """A few lines for people."""
        views = self.rendered_targets * self.view_count
        lines = [
            f"dataset {self.path}: {self.target_count} targets x {self.view_count} views, "
            + ("complete" if self.complete else "INCOMPLETE"),
            f"  rendered {self.rendered_targets} targets ({views} views) now, {self.reused_targets} were already done"
            + (f", {self.repaired_targets} repaired" if self.repaired_targets else "")
            + f"; device {self.device}, batch {self.batch_targets}, {self.workers} worker{'s' if self.workers != 1 else ''}",
            "  classes: " + ", ".join(f"{k} {v}" for k, v in self.class_counts.items()),
            "  split: " + ", ".join(f"{k} {v}" for k, v in self.split_counts.items()),
            f"  scene ranges: {self.ranges}",
            f"  time {self.wall_s:.1f} s (rendering {self.render_s:.1f} s): {self.views_per_s:.1f} views/s",
            f"  store: {self.store_bytes / 1e6:.1f} MB in {self.store_files} files ({self.disk_bytes / 1e6:.1f} MB on disk), {self.layout}",
        ]
        return "\n".join(lines)


def _stderr(message: str) -> None:
    print(message, file=sys.stderr)


def _make_dir(path: Path) -> bool:
    """Create the store's directory if it is missing; whether this call made it."""
    try:
        path.mkdir()
        return True
    except FileExistsError:  # a folder, or another job's just now: the lock decides
        return False
    except OSError as exc:
        raise DatasetError(f"cannot create out_path {path}: {exc.strerror}", fields=('out_path',)) from None


def _check_options(batch_targets, workers, gpus_per_worker, host_processes) -> None:
    for name, value in (("batch_targets", batch_targets), ("workers", workers)):
        if value is not None and not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
            raise ConfigError(f"{name} must be an integer >= 1 (got {value!r})", fields=(name,))
    if not (isinstance(gpus_per_worker, (int, float)) and 0 < gpus_per_worker <= 1):
        raise ConfigError(f"gpus_per_worker must be in (0, 1] (got {gpus_per_worker!r})", fields=("gpus_per_worker",))
    if host_processes is not None and not (isinstance(host_processes, int) and host_processes >= 0):
        raise ConfigError(f"host_processes must be an integer >= 0 (got {host_processes!r})")


def _resolve_local_device(device: str | None) -> str:
    import warp as wp

    try:
        return str(wp.get_device(device or default_device()))
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(f"device {device}: {exc}", fields=('device',)) from None


def _describe_layout(layout: StoreLayout) -> str:
    return f"{layout.shard_targets} targets per shard file" if layout.sharded else "one file per chunk"


@dataclass
class _Job:
    """What one run works with (filled in as the run goes)."""

    config: DatasetConfig
    path: Path
    layout: StoreLayout
    device: str
    workers: int
    batch_targets: int
    runner: object | None
    log: Callable[[str], None]
    progress: bool
    gpus_per_worker: float
    ray_address: str | None
    host: HostPool
    profile: dict = field(default_factory=dict)
    local: TargetRenderer | None = None

    @property
    def device_kind(self) -> str:
        return "cuda" if self.device.startswith("cuda") else "cpu"

    @property
    def terrain_query(self) -> str:
        return terrain_query_for(self.config.sonar.physics_version)

    @property
    def arithmetic(self) -> str:
        """What this run's bytes come from, as ``device.run_arithmetic`` names a run record's."""
        return run_arithmetic({"device_kind": self.device_kind, "terrain_query": self.terrain_query})

    def local_renderer(self) -> TargetRenderer:
        """In-process rendering keeps one renderer for the whole run (it also renders the canary)."""
        if self.local is None:
            self.local = TargetRenderer(self.config, self.path, self.layout, device=self.device,
                                        batch_targets=self.batch_targets, host=self.host)
        return self.local


def generate_dataset(
    config: DatasetConfig,
    out_dir: str | os.PathLike,
    *,
    device: str | None = None,
    batch_targets: int | None = None,
    workers: int | None = None,
    ray_address: str | None = None,
    gpus_per_worker: float = 1.0,
    shard_targets: int | None = None,
    host_processes: int | None = None,
    host: HostPool | None = None,
    progress: bool = False,
    log: Callable[[str], None] | None = None,
) -> DatasetSummary:
    """Write the store at ``out_dir``, or finish one that an earlier run of the same config began.

    Before it changes an existing store, a run checks its config and package version, every
    array's metadata, the metadata drawn again from the seed, and (on the store's device kind) that
    one stored target renders to the same bytes again: resuming never mixes two simulators in one
    store. One job at a time: a second job on the same store is refused.

    Args:
        config: what the store holds (its identity).
        out_dir: the store's directory: new, empty, or a store made with the same config.
        device: Warp device for in-process rendering ('cpu', 'cuda', 'cuda:0'); with Ray, 'cpu' or
            'cuda' for the workers (default: CUDA where a GPU exists).
        batch_targets: targets per launch (and per Ray task); default 256 on CUDA, 16 on the CPU.
        workers: Ray workers; more than 1 starts a local Ray cluster (None or 1: in-process).
        ray_address: join this Ray cluster ('auto', 'ray://host:10001', ...), or 'local' to start
            a local one with ``workers`` workers even for one worker.
        gpus_per_worker: with Ray on CUDA, the share of a GPU each task holds, in (0, 1].
        shard_targets: targets per shard file of a new store (default 32; 0: one file per chunk);
            an existing store keeps its own layout.
        host_processes: worker processes for the host's share (drawing targets, target meshes);
            default one per core for jobs of 256 targets or more, none for smaller ones.
        host: a ``HostPool`` made by the caller (forked before Warp started, and kept open after
            the job: a benchmark or pipeline that runs several jobs makes it once); not with
            ``host_processes``.
        progress: show a progress bar (views, views/s, ETA) on stderr.
        log: receives warnings (default: stderr).

    Returns:
        A summary of the run.

    Raises:
        ConfigError, DatasetError: bad options, a store made otherwise, or one in use by another
            job (nothing is created or changed then).
    """
    started = time.perf_counter()
    path = Path(out_dir)
    _check_options(batch_targets, workers, gpus_per_worker, host_processes)
    requested = None if shard_targets is None else StoreLayout(shard_targets)
    inspect_out_dir(path)  # a bad --out is refused before anything starts
    if host is not None and host_processes is not None:
        raise ConfigError("give host_processes or a host pool, not both", fields=("host_processes",))
    own_host = host is None  # else the caller's, left open
    # Forked first, before Warp, zarr or this run start threads.
    if own_host:
        host = HostPool(default_processes(config.target_count) if host_processes is None else host_processes)
    runner = None
    use_ray = ray_address is not None or (workers or 1) > 1
    try:
        if use_ray:
            from sonarsim.dataset._ray import RayRunner

            runner = RayRunner(workers=workers, address=ray_address, device=device, gpus_per_worker=gpus_per_worker,
                               log=log or _stderr)
            device, workers = runner.device, runner.workers
        else:
            device, workers = _resolve_local_device(device), 1
        created = _make_dir(path)
        with StoreLock(path):
            kind = "cuda" if device.startswith("cuda") else "cpu"
            job = _Job(config, path, requested or StoreLayout(), device, workers,
                       batch_targets or DEFAULT_BATCH_TARGETS[kind], runner, log or _stderr, progress,
                       gpus_per_worker, ray_address, host)
            try:
                return _run(job, requested, started)
            except BaseException:
                if created and path.is_dir() and not any(path.iterdir()):
                    path.rmdir()  # made by this run, nothing in it: as if never asked for
                raise
    finally:
        if own_host:
            host.close()
        if runner is not None:
            runner.close()


def _run(job: _Job, requested: StoreLayout | None, started: float) -> DatasetSummary:
    """The run, with the store locked."""
    config, path = job.config, job.path
    state = inspect_out_dir(path)
    if state == "store":
        remove_staging(path)  # a creation killed after its last rename: the store is whole
    attrs = _existing_attrs(job, requested) if state == "store" else None
    began = time.perf_counter()
    draws, metadata = job.host.draws_and_metadata(config)
    commit = git_commit()
    job.profile["setup_s"] = time.perf_counter() - began
    if attrs is not None:
        check_arrays(path, config, metadata, job.layout)
        unreadable = _check_metadata(path, metadata)
        done = read_records(path, job.layout, config)
        runs = list(attrs.get("runs", []))
        _check_canary(job, attrs, draws, done, runs)
        _rewrite_metadata(path, metadata, unreadable, job.log)  # every refusal is behind us
    else:
        began = time.perf_counter()
        _new_store(path, config, metadata, commit, job.layout)
        attrs, done, runs = read_attrs(path), np.zeros(config.target_count, dtype=bool), []
        job.profile["create_s"] = time.perf_counter() - began
    run_record = _run_record(job)
    runs.append(run_record)
    attrs["runs"] = runs
    write_attrs(path, attrs)
    remove_temp_files(path)

    began = time.perf_counter()
    repaired = _check_done(job, done) if done.any() else []
    job.profile["check_s"] = time.perf_counter() - began
    todo_units = job.layout.units(set(np.flatnonzero(~done).tolist()) | set(repaired), config.target_count)
    todo = [n for u in todo_units for n in range(*job.layout.unit_range(u, config.target_count))]
    reused = config.target_count - len(todo)
    if todo:
        attrs["complete"] = False
        write_attrs(path, attrs)
    _warn_mixed_devices(job, runs, todo, reused)
    render_s = _render(job, draws, todo, reused) if todo else 0.0
    remove_temp_files(path)  # a Ray worker killed while writing leaves one (its retry wrote the file)

    views_per_s = len(todo) * config.view_count / render_s if todo and render_s > 0 else 0.0
    wall_s = time.perf_counter() - started
    run_record.update(status="finished", rendered_targets=len(todo), repaired_targets=len(repaired),
                      wall_s=round(wall_s, 3), render_s=round(render_s, 3), views_per_s=round(views_per_s, 3))
    attrs.update({"runs": runs, "complete": True})
    write_attrs(path, attrs)
    return _summary(job, metadata, todo, reused, repaired, wall_s, render_s, views_per_s)


def _existing_attrs(job: _Job, requested: StoreLayout | None) -> dict:
    """The attrs of the store at ``job.path`` after its identity checks; sets ``job.layout``."""
    path = job.path
    try:
        attrs = dict(open_store(path).attrs)
    except DatasetError as exc:
        raise DatasetError(f"{exc}; use another out_path or delete {path}", fields=('out_path',)) from None
    check_identity(path, attrs, job.config)
    layout = StoreLayout.from_attrs(attrs.get("layout"))
    if requested is not None and requested != layout:
        raise DatasetError(f"{path} has {_describe_layout(layout)}, not {_describe_layout(requested)}; leave out "
                           f"shard_targets to finish it, or use another out_path", fields=('shard_targets', 'out_path'))
    job.layout = layout
    return attrs


def _run_record(job: _Job) -> dict:
    """One run's record in the store's ``runs``: the shared provenance keys (commit, dirty, device,
    date_utc, argv, versions) and this job's own (pid, host, workers, status...)."""
    use_ray = job.runner is not None
    return {
        **provenance_record(device=job.device, argv=sys.argv),
        "pid": os.getpid(),
        "host": platform.node(),
        "device_kind": job.device_kind,
        "terrain_query": job.terrain_query,
        "batch_targets": job.batch_targets,
        "workers": job.workers,
        "gpus_per_worker": job.gpus_per_worker if use_ray and job.device == "cuda" else None,
        "ray": job.ray_address if job.ray_address is not None else ("local" if use_ray else None),
        "status": "running",
    }


def _warn_mixed_devices(job: _Job, runs: list, todo: list, reused: int) -> None:
    earlier = {run_arithmetic(r) for r in runs[:-1] if r.get("rendered_targets", 1)}
    if todo and reused and earlier != {job.arithmetic}:
        job.log(f"warning: {job.path} was begun on {'/'.join(sorted(earlier))}; targets rendered on "
                f"{job.arithmetic} now differ from those in their last bits (CPU and GPU arithmetic differ)")


def _check_done(job: _Job, done: np.ndarray) -> list[int]:
    """Targets of earlier runs whose chunks fail their check (rendered again by this run)."""
    problems = check_targets(job.path, job.layout, job.config, np.flatnonzero(done), executor=job.host.executor,
                             workers=job.host.processes)
    bad = sorted({p.index for p in problems})
    if bad:
        lines = describe_problems(problems)
        more = f" (and {len(lines) - 3} more)" if len(lines) > 3 else ""
        job.log(f"warning: {len(bad)} targets of earlier runs failed the check of their chunks: "
                f"{'; '.join(lines[:3])}{more}; rendering them again")
    return bad


def _render(job: _Job, draws: list, indices: list[int], reused: int) -> float:
    from tqdm import tqdm

    config = job.config
    views = config.view_count
    began = time.perf_counter()
    with tqdm(total=config.target_count * views, initial=reused * views, unit="view", desc="dataset",
              disable=not job.progress, dynamic_ncols=True, file=sys.stderr) as bar:
        if job.runner is not None:
            job.runner.render(config, job.path, indices, job.layout.to_attrs(), unit_targets=job.layout.unit_targets,
                              batch_targets=job.batch_targets, on_done=lambda t: bar.update(t * views))
        else:
            renderer = job.local_renderer()
            renderer.run(indices, draws.__getitem__, on_done=lambda t: bar.update(t * views))
            job.profile.update({key: round(value, 4) for key, value in renderer.profile.items()})
            job.profile["write_threads"] = renderer.write_threads
    return time.perf_counter() - began


def _summary(job: _Job, metadata: dict, todo: list, reused: int, repaired: list, wall_s: float, render_s: float,
             views_per_s: float) -> DatasetSummary:
    config = job.config
    size, files, disk = store_size(job.path)
    classes, splits = metadata["classes"], metadata["split"]
    return DatasetSummary(
        ranges=config.scene.describe(),
        path=str(job.path),
        target_count=config.target_count,
        view_count=config.view_count,
        rendered_targets=len(todo),
        reused_targets=reused,
        repaired_targets=len(repaired),
        class_counts={name: int(np.sum(classes == c)) for c, name in enumerate(CLASS_NAMES)},
        split_counts={name: int(np.sum(splits == s)) for s, name in enumerate(SPLIT_NAMES)},
        device=job.device,
        batch_targets=job.batch_targets,
        workers=job.workers,
        wall_s=wall_s,
        render_s=render_s,
        views_per_s=views_per_s,
        store_bytes=size,
        store_files=files,
        disk_bytes=disk,
        complete=True,
        layout=_describe_layout(job.layout),
        profile=dict(job.profile),
    )


def _new_store(path: Path, config: DatasetConfig, metadata: dict[str, np.ndarray], commit: str, layout: StoreLayout) -> None:
    """Create the store in ``path`` (empty, or left by a creation that was killed): made whole in a
    staging folder inside it, then moved into place, its root ``zarr.json`` last
    (``layout.publish_staged``), so that a ``zarr.json`` in ``path`` always has every attribute,
    array and metadata chunk beside it."""
    staging = path / STAGING_DIR
    try:
        for entry in list(path.iterdir()):  # a killed creation's leftovers: nothing rendered yet
            shutil.rmtree(entry) if entry.is_dir() and not entry.is_symlink() else entry.unlink()
        staging.mkdir()
        try:
            _create_store(staging, config, metadata, commit, layout)
        except BaseException:
            remove_after_writes(staging)  # as if never begun (a kill leaves it to the next run)
            raise
        publish_staged(staging, path)
    except OSError as exc:
        raise DatasetError(f"cannot write the store at {path}: {exc.strerror}") from None


def _create_store(path: Path, config: DatasetConfig, metadata: dict[str, np.ndarray], commit: str, layout: StoreLayout):
    """Create the group, every array and the metadata in ``path`` (the staging folder)."""
    import warp as wp

    group = open_v3_group(path, mode="w-")
    attrs = {
        "format": FORMAT,
        "store_key": store_key(config).hex(),
        "layout": layout.to_attrs(),
        "class_names": list(CLASS_NAMES),
        "class_dims": {name: list(CLASS_SHAPES[name].dim_names) for name in CLASS_NAMES},
        "label_names": list(LABEL_NAMES),
        "split_names": list(SPLIT_NAMES),
        "config": _json(config.to_dict()),
        "seed": config.seed,
        "version": __version__,
        "commit": commit,
        "warp_version": wp.__version__,
        "randomness": (
            "target n: default_rng([seed, 0, n]) draws class, scene, theta_0; view k speckle: "
            "SeedSequence([seed, 1, n, k]).generate_state(1)[0] & 0x7fffffff; split: "
            "default_rng([seed, 2]).permutation(N), first round(0.7N) train, next round(0.1N) val, rest test"
        ),
        "complete": False,
        "runs": [],
    }
    arrays = create_arrays(group, array_specs(config, metadata, layout))
    for name, values in metadata.items():
        arrays[name][...] = values
    write_attrs(path, attrs)


def _check_metadata(path: Path, metadata: dict[str, np.ndarray]) -> list[tuple[str, str]]:
    """Refuse a store whose metadata differs from what this code draws from the same config (the
    scene sampler changed since); returns the metadata arrays whose chunk cannot be read (name, why)."""
    group = open_v3_group(path, mode="r")
    differing, unreadable = [], []
    for name, expected in metadata.items():
        try:
            stored = np.asarray(group[name][...])
        except Exception as exc:  # missing or corrupt chunk: the seed gives it back
            unreadable.append((name, type(exc).__name__))
            continue
        if not (path / name / "c" / "/".join(["0"] * expected.ndim)).is_file():
            unreadable.append((name, "chunk missing"))
        elif stored.shape != expected.shape or not np.array_equal(stored, expected, equal_nan=expected.dtype.kind == "f"):
            differing.append(name)
    if differing:
        made = str(group.attrs.get("commit", "unknown"))[:12]
        raise DatasetError(
            f"{path} holds other scenes than this code draws for its arguments ({', '.join(differing[:4])} differ): "
            f"the scene sampler changed since commit {made} made it; use another out_path or delete {path}",
            fields=("out_path",),
        )
    return unreadable


def _rewrite_metadata(path: Path, metadata: dict[str, np.ndarray], unreadable: list, log: Callable[[str], None]) -> None:
    """Write again, from the seed, the metadata arrays whose chunk could not be read."""
    if not unreadable:
        return
    group = open_v3_group(path, mode="r+")
    for name, why in unreadable:
        log(f"warning: {path}: metadata array {name} cannot be read ({why}); writing it again")
        group[name][...] = metadata[name]


def _check_canary(job: _Job, attrs: dict, draws: list, done: np.ndarray, runs: list) -> None:
    """Render one stored target again and refuse the store if its bytes changed (the renderer or
    its defaults changed since). Skipped where the bytes could differ anyway: another device kind
    made the store, or the workers are on a cluster this process cannot render like."""
    if not done.any():
        return
    kinds = {run_arithmetic(r) for r in runs if r.get("rendered_targets", 1)}
    if kinds != {job.arithmetic} or (job.runner is not None and not job.runner.local):
        return
    # The canary: the first stored target whose chunks match their record (a corrupt one is
    # rendered again later, and says nothing about the renderer).
    config, layout = job.config, job.layout
    binding = StoreBinding.of(config)
    for unit in layout.units(np.flatnonzero(done)[: 8 * layout.unit_targets], config.target_count)[:8]:
        bad = {p.index for p in check_unit(job.path, layout, config, unit, binding)}
        good = [n for n in range(*layout.unit_range(unit, config.target_count)) if done[n] and n not in bad]
        if good:
            n = good[0]
            record = read_target(job.path, layout, config, n)["checksum"]
            break
    else:
        return
    if job.runner is None:
        renderer = job.local_renderer().renderer
    else:
        renderer = SideScanRenderer(config.sonar, device="cuda:0" if job.device_kind == "cuda" else "cpu")
    images, labels = render_draws(renderer, config, [draws[n]])
    if not np.array_equal(record, target_record(store_key(config), n, images[0], labels[0])):
        made = str(attrs.get("commit", "unknown"))[:12]
        raise DatasetError(
            f"{job.path}: target {n} renders differently now than when it was stored (the renderer changed since "
            f"commit {made}); use another out_path or delete {job.path}",
            fields=("out_path",),
        )


__all__ = ["DatasetSummary", "generate_dataset"]
