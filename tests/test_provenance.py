"""Provenance: the commit named in every sidecar ($GIT_COMMIT overrides git: a copied tree's .git
may be stale), and the one schema (``provenance_record``) that every sidecar and results file carries
under the same keys."""

import ast
import datetime
import json
import re
from pathlib import Path

import numpy as np

from learn.classifiers.checkpoint import git_commit as learn_commit
from sonarsim.core.provenance import git_commit as sonarsim_commit
from sonarsim.core.provenance import provenance_record


def test_git_commit_env_overrides_checkout(monkeypatch):
    monkeypatch.setenv("GIT_COMMIT", "0123456789abcdef0123456789abcdef01234567")
    assert sonarsim_commit() == learn_commit() == "0123456789abcdef0123456789abcdef01234567"


def test_git_commit_without_env_is_a_hash_or_unknown(monkeypatch):
    monkeypatch.delenv("GIT_COMMIT", raising=False)
    for commit in (sonarsim_commit(), learn_commit()):
        assert commit == "unknown" or re.fullmatch(r"[0-9a-f]{40}", commit)
    assert sonarsim_commit() == learn_commit()


# -- one schema in every sidecar and results file -------------------------------------------------

REPO = Path(__file__).resolve().parents[1]
SCHEMA = {"commit", "dirty", "device", "date_utc", "argv", "versions"}
FAKE_COMMIT = "fedcba9876543210fedcba9876543210fedcba98"
DRIFTED_KEYS = {"created", "started_utc", "date"}
"""Date keys that writers used before the one schema (``date_utc``)."""


def _drifted_writes(tree: ast.AST) -> list[int]:
    """Lines that write a drifted date key (dict literal, item assignment, ``update(date=...)``)
    or shorten a commit where it is recorded (``git_commit()[:7]``)."""
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            lines += [k.lineno for k in node.keys if isinstance(k, ast.Constant) and k.value in DRIFTED_KEYS]
        elif isinstance(node, ast.Assign):
            lines += [t.lineno for t in node.targets if isinstance(t, ast.Subscript)
                      and isinstance(t.slice, ast.Constant) and t.slice.value in DRIFTED_KEYS]
        elif isinstance(node, ast.Call):
            lines += [node.lineno for k in node.keywords if k.arg in DRIFTED_KEYS]
        elif (isinstance(node, ast.Subscript) and isinstance(node.value, ast.Call)
              and getattr(node.value.func, "id", getattr(node.value.func, "attr", None)) == "git_commit"):
            lines.append(node.lineno)
    return lines


def test_scanner_finds_each_drifted_form():
    """The scanner below is not blind: each old form is reported."""
    source = ('a = {"created": 1}\nb["started_utc"] = 2\nc.update(date=3)\nd = {"commit": git_commit()[:7]}\n'
              'e = {"date_utc": 4, "commit": git_commit()}\n')
    assert sorted(_drifted_writes(ast.parse(source))) == [1, 2, 3, 4]


def test_no_writer_uses_a_drifted_provenance_key():
    """No module of sonarsim, learn, planning or benchmarks writes ``created``, ``started_utc`` or
    ``date`` (the schema's ``date_utc`` instead), nor a shortened commit."""
    found = []
    for package in ("sonarsim", "learn", "planning", "benchmarks"):
        for path in sorted((REPO / package).rglob("*.py")):
            found += [f"{path.relative_to(REPO)}:{line}" for line in _drifted_writes(ast.parse(path.read_text()))]
    assert not found, found


def _check_schema(record: dict, device: str) -> None:
    assert SCHEMA <= set(record), SCHEMA - set(record)
    assert record["commit"] == FAKE_COMMIT  # from provenance_record (it reads $GIT_COMMIT), full length
    assert record["device"] == device and isinstance(record["dirty"], bool) and isinstance(record["argv"], list)
    made = datetime.datetime.fromisoformat(record["date_utc"])
    now = datetime.datetime.now(datetime.timezone.utc)
    assert made.utcoffset() == datetime.timedelta(0) and abs((now - made).total_seconds()) < 600
    assert record["versions"]["numpy"] == np.__version__ and record["versions"]["python"]


def test_provenance_record_has_the_schema(monkeypatch):
    monkeypatch.setenv("GIT_COMMIT", FAKE_COMMIT)
    record = provenance_record(device="cpu", argv=["x", "--y"])
    assert set(record) == SCHEMA and record["argv"] == ["x", "--y"]
    _check_schema(record, "cpu")
    assert json.loads(json.dumps(record)) == record


def test_training_sidecar_carries_the_schema(monkeypatch, tmp_path):
    """``learn train``'s sidecar (a one-epoch CPU run on a toy store) holds the schema's keys."""
    from test_learn_data import make_toy_store
    from test_learn_models import TINY_ENCODER

    from learn.core.config import AugmentConfig, ModelConfig, TrainConfig
    from learn.classifiers.train import train

    monkeypatch.setenv("GIT_COMMIT", FAKE_COMMIT)
    store = make_toy_store(tmp_path / "toy.zarr", target_count=10)
    config = TrainConfig(data_path=str(store), out_path=str(tmp_path / "sv.pt"),
                         model=ModelConfig(kind="sv", encoder=TINY_ENCODER), augment=AugmentConfig(), epochs=1,
                         batch_size=8, seed=0, device="cpu", progress=False)
    sidecar = json.loads(train(config).with_suffix(".json").read_text())
    _check_schema(sidecar, "cpu")


def test_dataset_run_record_carries_the_schema(monkeypatch, tmp_path):
    """A dataset store's run record holds the schema's keys beside the job's own."""
    from sonarsim import SonarConfig
    from sonarsim import DatasetConfig, generate_dataset
    from sonarsim.dataset.layout import read_attrs

    monkeypatch.setenv("GIT_COMMIT", FAKE_COMMIT)
    config = DatasetConfig(target_count=2, view_count=2, seed=1, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1))
    generate_dataset(config, tmp_path / "ds", device="cpu", batch_targets=2)
    run = read_attrs(tmp_path / "ds")["runs"][-1]
    _check_schema(run, "cpu")
    assert run["status"] == "finished" and run["batch_targets"] == 2
