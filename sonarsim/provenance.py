"""Which code made a file: the commit of this checkout, for every sidecar and results file.

A copy of the repository without ``.git`` (the GPU machine gets the working tree only) reports the
``GIT_COMMIT`` environment variable instead, so a run there can still name its commit; with
neither, the commit is ``"unknown"``.
"""

from __future__ import annotations

import os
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
    """Commit of this checkout (full hash), ``$GIT_COMMIT`` without git, or ``"unknown"``."""
    return _git("rev-parse", "HEAD") or os.environ.get("GIT_COMMIT", "unknown")


def git_state() -> tuple[str, bool]:
    """(commit of this checkout, whether tracked files have local changes; False without git)."""
    return git_commit(), bool(_git("status", "--porcelain", "--untracked-files=no"))
