"""Provenance is not taken on trust: the assets' MANIFEST.json covers every sidecar, so an edited
``test_accuracy`` is refused before it can reach a result; without a manifest no sidecar figure is
quoted."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from planning.evaluation.assets import MANIFEST_NAME, AssetError, classifier_summary, load_assets, write_manifest
from sonarsim.core.shipped import assets_dir


@pytest.fixture
def copied(tmp_path) -> Path:
    """A copy of the shipped SV and GMVATR + AVG checkpoints, their tables and one policy, with a manifest."""
    root = tmp_path / "assets"
    for folder, names in (("classifiers", ("sv.pt", "sv.json", "gmvatr-avg.pt", "gmvatr-avg.json")),
                          ("features", ("sv.test-features.npz",)),
                          ("policies", ("vqf-gmvatr-avg.pt", "vqf-gmvatr-avg.json"))):
        (root / folder).mkdir(parents=True)
        for name in names:
            shutil.copy(assets_dir() / folder / name, root / folder / name)
    write_manifest(root)
    return root


def test_shipped_manifest_covers_every_shipped_file():
    """The shipped manifest lists every file under classifiers/, features/ and policies/ with its hash."""
    from learn.classifiers.checkpoint import file_sha256

    root = assets_dir()
    files = json.loads((root / MANIFEST_NAME).read_text())["files"]
    on_disk = {p.relative_to(root).as_posix() for folder in ("classifiers", "features", "policies")
               for p in (root / folder).iterdir() if p.is_file()}
    assert set(files) == on_disk
    for name in ("classifiers/sv.json", "features/sv.test-features.npz"):
        assert files[name]["sha256"] == file_sha256(root / name)


def test_an_edited_sidecar_accuracy_is_refused(copied):
    """Raising a sidecar's test accuracy after shipping: loading refuses it, naming the file."""
    load_assets(copied, classifier_kinds=["sv"], table_kinds=["sv"], policy_kinds=["gmvatr-avg"])  # as shipped: fine
    sidecar_path = copied / "classifiers" / "sv.json"
    sidecar = json.loads(sidecar_path.read_text())
    sidecar["test_accuracy"] = 0.999
    sidecar_path.write_text(json.dumps(sidecar, indent=2) + "\n")
    with pytest.raises(AssetError, match=r"classifiers/sv\.json does not match MANIFEST\.json"):
        load_assets(copied, classifier_kinds=["sv"])


def test_an_edited_policy_sidecar_is_refused(copied):
    """The same for a V-QF sidecar's validation metrics."""
    path = copied / "policies" / "vqf-gmvatr-avg.json"
    sidecar = json.loads(path.read_text())
    sidecar["val_metrics"]["accuracy"] = 1.0
    path.write_text(json.dumps(sidecar))
    with pytest.raises(AssetError, match="vqf-gmvatr-avg.json does not match"):
        load_assets(copied, classifier_kinds=["gmvatr-avg"], policy_kinds=["gmvatr-avg"])


def test_without_a_manifest_no_sidecar_figure_is_quoted(copied):
    """Assets without a manifest load, but their sidecars' figures are not reported; with one they are."""
    verified = load_assets(copied, classifier_kinds=["sv"])
    assert verified.verified
    quoted = classifier_summary(verified.classifier_sidecars["sv"], verified=True)["test_accuracy"]
    assert quoted == json.loads((copied / "classifiers" / "sv.json").read_text())["test_accuracy"]
    (copied / MANIFEST_NAME).unlink()
    unverified = load_assets(copied, classifier_kinds=["sv"])
    assert not unverified.verified
    summary = classifier_summary(unverified.classifier_sidecars["sv"], verified=unverified.verified)
    assert summary["test_accuracy"] is None and summary["val_accuracy"] is None


def test_a_sidecar_figure_of_the_wrong_type_is_not_quoted():
    """A string or a boolean where a number belongs is left out, never formatted into a report."""
    summary = classifier_summary({"test_accuracy": "0.99", "val_accuracy": True, "dataset": [1]}, verified=True)
    assert summary["test_accuracy"] is None and summary["val_accuracy"] is None
    assert summary["dataset"]["target_count"] is None
