"""One job per store: an OS lock on the store's directory, held for the whole job.

``fcntl.flock`` on the directory itself (not on a file in it: zarr warns about any file in a group
that is not part of the hierarchy). The kernel releases the lock when the holder's process ends,
however it ends, so a job killed with SIGKILL never blocks the next one. The holder is named from
the run record it writes in the store's attributes (pid, host, start time).
"""

from __future__ import annotations

import fcntl
import os
import platform
from pathlib import Path

from sonarsim.core.errors import DatasetError


def _alive_here(run: dict) -> bool:
    """False for a run record of this host whose process is gone (a killed job's record)."""
    if run.get("host") != platform.node() or not isinstance(run.get("pid"), int):
        return True
    try:
        os.kill(run["pid"], 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # alive, another user's
        return True
    return True


def _holder(path: Path) -> str:
    """Who holds the lock, from the newest running run record (best effort)."""
    from sonarsim.dataset.layout import read_attrs

    try:
        runs = read_attrs(path).get("runs", [])
        run = runs[-1] if runs and runs[-1].get("status") == "running" else None
    except (DatasetError, AttributeError, TypeError):
        run = None
    if not run or not _alive_here(run):
        return "a job still starting: its run record is not written yet"
    return f"pid {run.get('pid', '?')} on host {run.get('host', '?')}, started {run.get('date_utc', run.get('started_utc', '?'))}"


class StoreLock:
    """Exclusive (job) or shared (reader) lock on a store directory; a context manager."""

    def __init__(self, path: str | os.PathLike, *, shared: bool = False):
        self.path = Path(path)
        self.shared = shared
        self._fd: int | None = None

    def try_acquire(self) -> bool:
        """Take the lock without waiting; False if another process holds it (exclusively, or at
        all for an exclusive lock)."""
        fd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, (fcntl.LOCK_SH if self.shared else fcntl.LOCK_EX) | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            return False
        self._fd = fd
        return True

    def acquire(self) -> "StoreLock":
        """Take the lock or raise DatasetError naming the job that holds it."""
        try:
            if self.try_acquire():
                return self
        except OSError as exc:
            raise DatasetError(f"cannot lock out_path {self.path}: {exc.strerror}", fields=('out_path',)) from None
        raise DatasetError(
            f"{self.path} is in use by another dataset job ({_holder(self.path)}); wait for it to end or stop it, "
            "then run the command again"
        )

    def holder(self) -> str:
        return _holder(self.path)

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)  # closing the descriptor releases the lock
            self._fd = None

    def __enter__(self) -> "StoreLock":
        return self.acquire()

    def __exit__(self, *exc) -> None:
        self.release()


__all__ = ["StoreLock"]
