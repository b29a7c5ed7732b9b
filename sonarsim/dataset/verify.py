"""Verification of a dataset store: layout, metadata, split, completeness and recomputed samples.

``verify_dataset`` reads a store written by ``generate_dataset`` and reports, check by check,
what it found. Only a Zarr v3 store whose arrays name the expected codecs is read. Every array's
``zarr.json`` is compared with the one its config and layout give. Zarr returns the fill value for
a missing chunk, so chunks are looked for on disk; the targets' files (shards, or one file per
chunk in stores of the first layout) are read and checked by worker processes (threads for a
small store), and a corrupt chunk,
named by its target, fails to decode or no longer matches its per-target BLAKE2b record. Metadata is
drawn again from the seed and compared exactly. A few targets are rendered again and compared
byte for byte when this device kind is the one that made the store (else with a tolerance, as
CPU and GPU floating point differ in the last bits).
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sonarsim import __version__
from sonarsim.dataset.config import SPLIT_NAMES, SPLIT_PERCENT, DatasetConfig
from sonarsim.dataset.identity import array_differences
from sonarsim.dataset.integrity import check_targets, describe_problems, store_key
from sonarsim.dataset.layout import TARGET_ARRAYS, StoreLayout, array_specs, expected_array_metadata, open_store
from sonarsim.dataset.lock import StoreLock
from sonarsim.dataset.hostpool import HostPool, default_processes
from sonarsim.dataset.seeds import split_counts
from sonarsim.dataset.writer import render_draws
from sonarsim.core.device import run_arithmetic
from sonarsim.core.errors import ConfigError, DatasetError
from sonarsim.oid.render import SideScanRenderer, default_device

MAX_LISTED = 20
"""Problems listed per check; the rest are counted."""
IMAGE_TOLERANCE = 0.02
"""Largest relative L1 difference of a recomputed target's images on another device kind."""
LABEL_AGREEMENT = 0.99
"""Smallest fraction of equal labels of a recomputed target on another device kind."""


@dataclass
class Check:
    """One check's outcome."""

    name: str
    ok: bool
    summary: str
    """One line: what was checked and found."""
    details: list[str] = field(default_factory=list)
    """The problems (or notes), one per line."""


@dataclass
class VerifyReport:
    """Everything ``verify_dataset`` found."""

    path: str
    header: str = ""
    checks: list[Check] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    """Remarks that are not problems (other version, other device kind)."""
    elapsed_s: float = 0.0
    stage_s: dict[str, float] = field(default_factory=dict)
    """Seconds per stage, in order: 'open', 'draws' (the seed's draws and metadata, on every core),
    'layout', 'metadata', 'targets' (every shard read and checked), 'recompute'."""

    def timed(self, stage: str, started: float) -> float:
        """Record the seconds since ``started`` as ``stage``'s; returns now."""
        now = time.perf_counter()
        self.stage_s[stage] = round(now - started, 3)
        return now

    @property
    def problem_count(self) -> int:
        return sum(max(1, len(c.details)) for c in self.checks if not c.ok)

    @property
    def ok(self) -> bool:
        return all(c.ok for c in self.checks)

    def add(self, name: str, problems: list[str], summary_ok: str, summary_bad: str | None = None) -> bool:
        ok = not problems
        count = f"{len(problems)} problem{'s' if len(problems) != 1 else ''}"
        self.checks.append(Check(name, ok, summary_ok if ok else (summary_bad or count), list(problems)))
        return ok

    def format(self) -> str:
        """The report for people: a header, one line per check, problems under their check."""
        lines = [self.header or f"verify {self.path}"]
        for c in self.checks:
            lines.append(f"  {'ok  ' if c.ok else 'FAIL'}  {c.name}: {c.summary}")
            shown = c.details if c.ok else c.details[:MAX_LISTED]
            lines.extend(f"          {d}" for d in shown)
            if not c.ok and len(c.details) > MAX_LISTED:
                lines.append(f"          ... and {len(c.details) - MAX_LISTED} more")
        lines.extend(f"  note  {n}" for n in self.notes)
        if len(self.checks) == 1 and self.checks[0].name == "store" and not self.ok:
            return f"FAILED: {self.checks[0].details[0]}"  # not a store that can be read: one line
        if self.ok:
            lines.append(f"OK: no problems found ({self.elapsed_s:.1f} s)")
        else:
            count = self.problem_count
            lines.append(f"FAILED: {count} problem{'s' if count != 1 else ''} found ({self.elapsed_s:.1f} s)")
        return "\n".join(lines)


def _store_arithmetic(attrs: dict) -> set[str]:
    """What made the bytes of the runs that may have rendered targets ('cpu', 'cuda', 'cpu heightfield':
    ``device.run_arithmetic``)."""
    return {run_arithmetic(r) for r in attrs.get("runs", []) if r.get("rendered_targets", 1)}


def stated_target_count(path: str | os.PathLike) -> int:
    """The target count a store's root ``zarr.json`` states (0 where it cannot be read): enough to
    size a worker pool before anything else is opened; verify checks the rest."""
    try:
        attrs = json.loads((Path(path) / "zarr.json").read_text(encoding="utf-8")).get("attributes", {})
        count = attrs.get("config", {}).get("target_count", 0)
    except (OSError, ValueError, AttributeError):
        return 0
    return count if isinstance(count, int) and not isinstance(count, bool) and count > 0 else 0


def verify_dataset(
    path: str | os.PathLike,
    *,
    samples: int = 3,
    seed: int = 0,
    device: str | None = None,
    progress: bool = False,
    host: HostPool | None = None,
) -> VerifyReport:
    """Check a store and report what is wrong with it.

    Args:
        path: the store's directory.
        samples: targets rendered again and compared with the store (0: none).
        seed: seed of the choice of those targets.
        device: Warp device for rendering them (default: CUDA where available).
        progress: progress bar over the targets on stderr.
        host: worker processes made by the caller for the draws and the targets' checks (kept
            open); default: a pool of one per core made here (none for stores below 256 targets).

    Returns:
        The report; ``report.ok`` is False when anything is wrong.

    Raises:
        DatasetError: ``path`` does not exist or is not a directory (a usage error).
    """
    started = time.perf_counter()
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"{path} does not exist")
    if not path.is_dir():
        raise DatasetError(f"{path} is not a directory")
    if not (isinstance(samples, int) and samples >= 0):
        raise ConfigError(f"samples must be an integer >= 0 (got {samples!r})", fields=("samples",))
    report = VerifyReport(str(path))
    _run_checks(report, path, samples=samples, seed=seed, device=device, progress=progress, host=host)
    report.elapsed_s = time.perf_counter() - started
    return report


def _run_checks(report: VerifyReport, path: Path, *, samples: int, seed: int, device, progress: bool,
                host: HostPool | None) -> None:
    mark = time.perf_counter()
    try:
        group = open_store(path)
        attrs = dict(group.attrs)
        config = DatasetConfig.from_dict(attrs.get("config") if isinstance(attrs.get("config"), dict) else {})
        layout = StoreLayout.from_attrs(attrs.get("layout"))
    except (DatasetError, ConfigError) as exc:
        report.add("store", [f"{path}: {exc}" if str(path) not in str(exc) else str(exc)], "")
        return
    kinds = _store_arithmetic(attrs)
    report.header = (
        f"verify {path}: {config.target_count} targets x {config.view_count} views, images {config.dtype}, "
        f"seed {config.seed}, sonarsim {attrs.get('version')} (commit {str(attrs.get('commit', 'unknown'))[:12]}), "
        f"rendered on {'/'.join(sorted(kinds)) or 'nothing yet'}"
    )
    if attrs.get("version") != __version__:
        report.notes.append(f"the store was made by sonarsim {attrs.get('version')}, this is {__version__}")
    lock = StoreLock(path, shared=True)
    if lock.try_acquire():
        lock.release()
    else:
        report.notes.append(f"a dataset job is writing this store now ({lock.holder()}); what it has not written yet "
                            "is reported as missing")
    mark = report.timed("open", mark)
    # The draws and the targets, on every core.
    with contextlib.nullcontext(host) if host is not None else HostPool(default_processes(config.target_count)) as pool:
        draws, metadata = pool.draws_and_metadata(config)
        mark = report.timed("draws", mark)
        usable = _check_layout(report, path, config, metadata, layout)
        mark = report.timed("layout", mark)
        if attrs.get("store_key") != store_key(config).hex():
            report.notes.append(f"attrs.store_key {attrs.get('store_key')!r} is not the key of the store's config "
                                f"({store_key(config).hex()}); the targets are checked against the config's")
        stored = _check_metadata(report, path, group, config, metadata, usable)
        if "split" in stored:
            _check_split(report, stored["split"], config.target_count)
        mark = report.timed("metadata", mark)
        bad: set[int] = set()
        targets_usable = all(name in usable for name in TARGET_ARRAYS)
        if targets_usable:
            bad = _check_targets(report, path, layout, config, progress, pool)
        mark = report.timed("targets", mark)
    report.add(
        "complete",
        [] if attrs.get("complete") is True else ["attrs.complete is not true: generation has not finished; "
                                                  "run the same dataset command again to finish it"],
        "attrs.complete is true",
        "the store is not marked complete",
    )
    # Recompute a few good targets and compare.
    good = [n for n in range(config.target_count) if n not in bad] if targets_usable else []
    if samples and good:
        report.checks.append(_recompute(group, config, draws, good, samples=samples, seed=seed, device=device, kinds=kinds))
        report.timed("recompute", mark)


def _check_layout(report: VerifyReport, path: Path, config, metadata, layout: StoreLayout) -> set[str]:
    """Every array's zarr.json as this config and layout give it, and nothing else; returns the
    arrays that can be read."""
    expected = expected_array_metadata(array_specs(config, metadata, layout))
    problems = array_differences(path, expected)
    usable = {name for name in expected if not any(p.startswith((f"array {name} ", f"array {name}:")) for p in problems)}
    shape = f"{layout.shard_targets} targets per shard file" if layout.sharded else "one file per chunk"
    report.add("layout", problems, f"{len(expected)} arrays with the expected metadata ({shape})")
    return usable


def _check_metadata(report: VerifyReport, path: Path, group, config, metadata, usable: set[str]) -> dict:
    """Metadata drawn again from the seed, compared exactly; returns the arrays read."""
    problems = []
    stored = {}
    for name, expected in metadata.items():
        if name not in usable:
            continue
        array = group[name]
        key = f"{name}/c/" + "/".join(["0"] * array.ndim)
        if not (path / key).is_file():
            problems.append(f"{name}: chunk {key} is missing")
            continue
        try:
            values = np.asarray(array[...])
        except Exception as exc:  # zarr raises codec-specific errors for corrupt chunks
            problems.append(f"{name}: chunk {key} cannot be decoded ({type(exc).__name__}: {exc})")
            continue
        stored[name] = values
        equal = values == expected
        if values.dtype.kind == "f":
            equal |= np.isnan(values) & np.isnan(expected)
        if not np.all(equal):
            wrong = np.argwhere(~equal)
            problems.append(
                f"{name}: {len(wrong)} of {values.size} values differ from those seed {config.seed} gives "
                f"(first at index {tuple(int(i) for i in wrong[0])}); chunk {key}"
            )
    report.add("metadata", problems, f"{len(metadata)} arrays equal those drawn again from seed {config.seed}")
    return stored


def _check_split(report: VerifyReport, codes: np.ndarray, target_count: int) -> None:
    """Split codes in range and of the exact 70/10/20 sizes."""
    expected_counts = split_counts(target_count)
    counts = [int(np.sum(codes == s)) for s in range(len(SPLIT_NAMES))]
    problems = []
    if np.any(codes >= len(SPLIT_NAMES)):
        problems.append(f"split holds codes outside 0..{len(SPLIT_NAMES) - 1}")
    if tuple(counts) != expected_counts:
        problems.append(f"split sizes {counts}, expected {list(expected_counts)}")
    text = ", ".join(f"{name} {c}" for name, c in zip(SPLIT_NAMES, counts))
    report.add("split", problems, f"{text} ({'/'.join(str(p) for p in SPLIT_PERCENT)})")


def _check_targets(report: VerifyReport, path: Path, layout: StoreLayout, config, progress: bool,
                   pool: HostPool) -> set[int]:
    """Every chunk present, decodable, finite and equal to its record (files read by the pool's
    processes, or on a thread pool without them); returns the targets with problems."""
    from tqdm import tqdm

    n = config.target_count
    with tqdm(total=n, unit="target", desc="verify", disable=not progress, dynamic_ncols=True) as bar:
        problems = check_targets(path, layout, config, range(n), on_done=bar.update, executor=pool.executor,
                                 workers=pool.processes)
    bad = {p.index for p in problems}
    report.add(
        "targets",
        describe_problems(problems),
        f"{n} of {n} complete; chunks present, decodable, finite and equal to their checksums",
        f"{n - len(bad)} of {n} complete, {len(bad)} with problems",
    )
    return bad


def _recompute(group, config, draws, good, *, samples, seed, device, kinds) -> Check:
    import warp as wp

    try:
        device = str(wp.get_device(device or default_device()))
    except (RuntimeError, ValueError) as exc:
        raise ConfigError(f"device {device}: {exc}", fields=('device',)) from None
    renderer = SideScanRenderer(config.sonar, device=device)
    kind = run_arithmetic({"device_kind": "cuda" if device.startswith("cuda") else "cpu", "terrain_query": renderer.terrain_query})
    rng = np.random.default_rng(seed)
    pick = sorted(int(n) for n in rng.choice(good, size=min(samples, len(good)), replace=False))
    images, labels = render_draws(renderer, config, [draws[n] for n in pick])
    exact = kinds == {kind} and group.attrs.get("version") == __version__
    which = ", ".join(str(n) for n in pick)
    problems, worst_l1, worst_labels = [], 0.0, 1.0
    for i, n in enumerate(pick):
        stored_images = np.asarray(group["images"][n])
        stored_labels = np.asarray(group["labels"][n])
        if exact:
            if stored_images.tobytes() != images[i].tobytes():
                problems.append(f"target {n}: images rendered again on {device} differ from the store")
            if stored_labels.tobytes() != labels[i].tobytes():
                problems.append(f"target {n}: labels rendered again on {device} differ from the store")
            continue
        a = stored_images.astype(np.float64)
        b = images[i].astype(np.float64)
        l1 = float(np.abs(a - b).sum() / max(np.abs(b).sum(), 1e-30))
        agreement = float(np.mean(stored_labels == labels[i]))
        worst_l1, worst_labels = max(worst_l1, l1), min(worst_labels, agreement)
        if l1 > IMAGE_TOLERANCE:
            problems.append(f"target {n}: images differ by {l1:.1%} (relative L1) from those rendered again on {device}")
        if agreement < LABEL_AGREEMENT:
            problems.append(f"target {n}: only {agreement:.1%} of labels agree with those rendered again on {device}")
    if exact:
        ok_text = f"targets {which} rendered again on {device}: identical bytes"
    else:
        made = "/".join(sorted(kinds)) or "?"
        ok_text = (
            f"targets {which} rendered again on {device} (store made on {made}, so compared with a tolerance: "
            f"relative L1 {worst_l1:.2%} <= {IMAGE_TOLERANCE:.0%}, labels agree {worst_labels:.2%} >= {LABEL_AGREEMENT:.0%})"
        )
    ok = not problems
    return Check("recompute", ok, ok_text if ok else f"{len(problems)} problems", problems)


__all__ = ["Check", "VerifyReport", "verify_dataset"]
