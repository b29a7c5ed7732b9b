"""The commit named in every sidecar: $GIT_COMMIT overrides git (a copied tree's .git may be stale)."""

import re

from learn.checkpoint import git_commit as learn_commit
from sonarsim.provenance import git_commit as sonarsim_commit


def test_git_commit_env_overrides_checkout(monkeypatch):
    monkeypatch.setenv("GIT_COMMIT", "0123456789abcdef0123456789abcdef01234567")
    assert sonarsim_commit() == learn_commit() == "0123456789abcdef0123456789abcdef01234567"


def test_git_commit_without_env_is_a_hash_or_unknown(monkeypatch):
    monkeypatch.delenv("GIT_COMMIT", raising=False)
    for commit in (sonarsim_commit(), learn_commit()):
        assert commit == "unknown" or re.fullmatch(r"[0-9a-f]{40}", commit)
    assert sonarsim_commit() == learn_commit()
