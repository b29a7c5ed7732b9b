"""The trained files shipped in ``assets/`` and the tables committed under ``results/``.

A fresh clone must be able to run the survey evaluation on the CPU from these files alone: they
load with their hashes verified, fit the size budget, agree with one another's provenance, and the
committed tables were made from exactly these files.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from learn.classifiers.checkpoint import file_sha256
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)

from planning.evaluation.assets import CLASSIFIER_KINDS, AssetLayout, default_assets_dir, load_assets
from planning.evaluation.tables import COLUMNS, TABLE_ORDER, paper_methods

REPO_ROOT = Path(__file__).resolve().parents[1]
ASSETS = default_assets_dir()
BUDGET_BYTES = 15 * 1024 * 1024
"""All of assets/ together (the learning issue's budget)."""
SHIPPED_POLICY_KINDS = ("gmvatr-avg",)
"""The V-QF policies shipped: the registered study trains V-QF on GMVATR + AVG alone
(docs/reproduction.md), so Table II's GMVATR + V-QF row has no policy here."""


def test_assets_fit_the_budget():
    total = sum(p.stat().st_size for p in ASSETS.rglob("*") if p.is_file())
    assert 0 < total < BUDGET_BYTES, f"assets/ holds {total / 2**20:.1f} MiB"


def test_every_shipped_file_loads_and_matches_its_provenance():
    """Every checkpoint's weights match its sidecar's hash and every table its checkpoint
    (load_assets' checks); all classifiers were trained on one store, whose whole test split the
    tables hold; the policies were trained on the shipped classifiers' features."""
    assets = load_assets(ASSETS, classifier_kinds=CLASSIFIER_KINDS, table_kinds=CLASSIFIER_KINDS,
                         policy_kinds=SHIPPED_POLICY_KINDS, device="cpu")
    assert sorted(p.name for p in (ASSETS / "policies").glob("*.pt")) == [f"vqf-{k}.pt" for k in SHIPPED_POLICY_KINDS]
    datasets = {json.dumps({k: s["dataset"][k] for k in ("target_count", "seed", "commit")}, sort_keys=True)
                for s in assets.classifier_sidecars.values()}
    assert len(datasets) == 1, datasets
    for kind, sidecar in assets.classifier_sidecars.items():
        assert assets.tables[kind]["classes"].shape[0] == sidecar["dataset"]["split_sizes"]["test"], kind
        if sidecar["training_config"]["evaluate_test"]:
            assert 0.0 <= sidecar["test_accuracy"] <= 1.0
        else:  # the registered study reads the test split once, after training (results/reproduction/)
            assert sidecar["test_accuracy"] is None, kind
    for kind, sidecar in assets.policy_sidecars.items():
        assert sidecar["data"]["train"]["checkpoint_sha256"] == assets.classifier_sidecars[kind]["weights_sha256"]


@pytest.fixture(scope="module")
def shipped_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("shipped")
    done = subprocess.run([sys.executable, "-m", "planning", "evaluate", "--seeds", "1", "--surveys", "3",
                           "--out", str(out), "--no-progress", "--no-plots"],
                          cwd=REPO_ROOT, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    return out, done.stderr


def test_small_evaluation_on_the_shipped_assets(shipped_run):
    """1 seed x 3 surveys on assets/: both tables with every column and every row whose policy is
    shipped (the others named on stderr), values in range."""
    shipped_run, stderr = shipped_run
    methods = paper_methods()
    names = {method.key: method.name for method in methods}
    unshipped = {m.key for m in methods if not set(m.policy_kinds) <= set(SHIPPED_POLICY_KINDS)}
    assert unshipped == {"gmvatr+vqf"} and "left out gmvatr+vqf" in stderr
    for table in (1, 2):
        lines = (shipped_run / f"table{table}.md").read_text().splitlines()
        header = next(line for line in lines if line.startswith("| Method"))
        assert all(column.label in header for column in COLUMNS)
        for key in TABLE_ORDER[table]:
            present = any(line.startswith(f"| {names[key]} |") or line.startswith(f"| **{names[key]}") for line in lines)
            assert present == (key not in unshipped), key
    record = json.loads((shipped_run / "evaluation.json").read_text())
    for key, metrics in record["metrics"]["asr"].items():
        assert 0.0 <= metrics["accuracy"]["mean"] <= 1.0 and 0.0 <= metrics["recall"]["mean"] <= 1.0, key
        assert 1.0 <= metrics["views_over_targets"]["mean"] <= 6.0, key


@pytest.mark.parametrize("record_name", ["evaluation.json", "authors-code/evaluation.json", "evaluation_live.json"])
def test_committed_tables_were_made_from_the_shipped_files(record_name):
    """Each committed survey record under results/reproduction/ (replayed, the authors-code preset,
    the closed loop) names the shipped files it read, each with its current hash."""
    record = json.loads((REPO_ROOT / "results" / "reproduction" / record_name).read_text())
    layout = AssetLayout(ASSETS)
    assert record["surveys_per_seed"] == 100 and len(record["seeds"]) == 3
    assert record["assets"]["files"]
    for name, info in record["assets"]["files"].items():
        path = layout.root / name
        assert path.is_file(), f"results/reproduction/{record_name} names {name}, which assets/ lacks"
        assert file_sha256(path) == info["sha256"], f"{name} changed since results/reproduction/{record_name} was made"
