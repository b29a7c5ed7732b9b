"""Which code made a file: the commit of this checkout, for every sidecar and results file.

``GIT_COMMIT``, where set, names the commit instead of git: a copy of the working tree (the GPU
machine's) may have no ``.git`` or a stale one. With neither, the commit is ``"unknown"``.
"""

from __future__ import annotations

import os
import re
import subprocess
from pathlib import Path

_HERE = Path(__file__).resolve().parent


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=_HERE, capture_output=True, text=True, timeout=10, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def git_commit() -> str:
    """``$GIT_COMMIT`` where set, else the commit of this checkout (full hash), else ``"unknown"``."""
    return os.environ.get("GIT_COMMIT") or _git("rev-parse", "HEAD") or "unknown"


def git_state() -> tuple[str, bool]:
    """(commit of this checkout, whether tracked files have local changes; False without git)."""
    return git_commit(), bool(_git("status", "--porcelain", "--untracked-files=no"))


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo where there is one), for results files' device names."""
    import platform

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def device_short_name(device: str, name: str) -> str:
    """'h100', 'h200', ... from a GPU's name (for result file names); 'cpu' for the CPU."""
    if not device.startswith("cuda"):
        return "cpu"
    found = re.search(r"\b([a-z]{1,2}\d{2,4})\b", name.lower())
    return found.group(1) if found else "cuda"


def _version(package: str) -> str | None:
    from importlib import metadata

    try:
        return metadata.version(package)
    except metadata.PackageNotFoundError:
        return None


def provenance_record(*, device: str | None = None, argv: list[str] | None = None) -> dict:
    """The one provenance schema of every sidecar and results file.

    Keys: ``commit`` (full hash or ``"unknown"``), ``dirty`` (tracked files had local changes),
    ``device`` (as the caller describes it, e.g. ``cuda:0 (NVIDIA H100 80GB HBM3)``), ``date_utc``
    (ISO 8601, seconds), ``argv`` (the command line, or None) and ``versions`` (python and the
    installed versions of the packages that shape the numbers; read from package metadata, so no
    package is imported).
    """
    import datetime
    import platform

    commit, dirty = git_state()
    return {
        "commit": commit,
        "dirty": dirty,
        "device": device,
        "date_utc": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "argv": list(argv) if argv is not None else None,
        "versions": {
            "python": platform.python_version(),
            **{name: _version(name) for name in ("sonarsim", "warp-lang", "numpy", "torch", "zarr")},
        },
    }
