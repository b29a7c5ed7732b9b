"""The policy's own store (``learn policy-features``, ``learn.rl.policy_store``) and the pre-registration
(``learn preregister``, ``learn.analysis.preregistration``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from learn.classifiers.checkpoint import save_checkpoint
from learn.cli.main import main
from sonarsim.core.errors import ConfigError
from learn.rl.policy_store import check_disjoint_seeds, seed_ranges
from learn.analysis.preregistration import check_preregistration, differences, write_preregistration
from test_learn_data import one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_env import tiny_classifier

FAST = ["--rays-per-bin", "1", "--along-track-rays", "1", "--difficulty", "physical"]
"""Store flags of a quick CPU render (the physics' default model, one ray per bin)."""


def _store(path, targets: int) -> None:
    from sonarsim.cli import main as sonarsim_main

    assert sonarsim_main(["dataset", "--out", str(path), "--targets", str(targets), "--views", "6", "--seed", "0",
                          "--device", "cpu", "--no-progress", *FAST]) == 0


@pytest.fixture(scope="module")
def stores(tmp_path_factory):
    """A 12-target store (the classifiers'), a 15-target store of the same config (its targets 12..14
    are what the policy store must draw) and a tiny classifier."""
    root = tmp_path_factory.mktemp("policy-store")
    _store(root / "small", 12)
    _store(root / "large", 15)
    save_checkpoint(tiny_classifier(seed=0), root / "classifier.pt", provenance={"commit": "test"}, dtype="float32")
    return root


def test_seed_ranges_overlap_is_refused():
    """Ranges of one seed that share an index are refused, naming the first free index; adjacent
    ranges and ranges of another seed pass."""

    class Config:
        seed, target_count = 0, 100

    check_disjoint_seeds(seed_ranges(Config, 100, 50))
    with pytest.raises(ConfigError, match="first_target >= 100"):
        check_disjoint_seeds(seed_ranges(Config, 99, 50))
    with pytest.raises(ConfigError, match="overlap"):
        check_disjoint_seeds(seed_ranges(Config, 0, 1))
    other = seed_ranges(Config, 0, 50)
    other["policy_store"]["seed"] = 1
    check_disjoint_seeds(other)


def test_policy_store_is_the_next_targets_of_the_classifiers_store(stores, capsys):
    """The table holds targets 12..14 of the store's seed, exactly those a 15-target store holds
    (classes, headings, aspects, volumes equal; features those export-features gives them), records
    both seed ranges, and is read by the policy's feature loader."""
    from learn.classifiers.features import FeatureSet

    out = stores / "policy.npz"
    assert main(["policy-features", "--checkpoint", str(stores / "classifier.pt"), "--data", str(stores / "small"),
                 "--targets", "3", "--out", str(out), "--chunk-targets", "2", "--device", "cpu", "--no-progress"]) == 0
    assert main(["export-features", "--checkpoint", str(stores / "classifier.pt"), "--data", str(stores / "large"),
                 "--split", "all", "--out", str(stores / "large.npz"), "--no-subset-probs", "--device", "cpu",
                 "--no-progress"]) == 0
    table, large = np.load(out), np.load(stores / "large.npz")
    rows = [list(large["target_index"]).index(n) for n in (12, 13, 14)]
    assert list(table["target_index"]) == [12, 13, 14] and str(table["split"]) == "policy-store"
    for key in ("classes", "angles_rad", "aspect_deg", "volume_m3"):
        np.testing.assert_array_equal(table[key], large[key][rows], err_msg=key)
    np.testing.assert_allclose(table["features"].astype(np.float32), large["features"][rows].astype(np.float32),
                               rtol=2e-3, atol=2e-3)
    ranges = json.loads(str(table["seed_ranges_json"]))
    assert ranges["classifier_store"] == {"seed": 0, "first_target": 0, "target_count": 12}
    assert ranges["policy_store"] == {"seed": 0, "first_target": 12, "target_count": 3}
    data = FeatureSet.load(out)
    assert data.features.shape[:2] == (3, 6)


def test_policy_store_resumes_by_chunks(stores, monkeypatch):
    """A second run renders nothing (every chunk is done); a lost chunk is the only one rendered again."""
    import sonarsim.dataset.redraw

    out = stores / "resume.npz"
    argv = ["policy-features", "--checkpoint", str(stores / "classifier.pt"), "--data", str(stores / "small"),
            "--targets", "3", "--out", str(out), "--chunk-targets", "2", "--device", "cpu", "--no-progress"]
    assert main(argv) == 0
    first = dict(np.load(out))
    rendered = []
    real = sonarsim.dataset.redraw.render_redraws

    def counting(renderer, config, batches, draws, stored=None, host=None):
        rendered.extend(list(map(list, batches)))
        return real(renderer, config, batches, draws, stored=stored, host=host)

    monkeypatch.setattr(sonarsim.dataset.redraw, "render_redraws", counting)
    assert main(argv) == 0
    assert rendered == []
    (out.with_suffix(".parts") / "chunk-00000014-1.npz").unlink()
    assert main(argv) == 0
    assert rendered == [[14]]
    again = np.load(out)
    for key in ("features", "classes", "angles_rad", "aspect_deg", "volume_m3", "target_index"):
        np.testing.assert_array_equal(again[key], first[key], err_msg=key)


def test_policy_store_overlapping_the_classifiers_store_is_refused(stores, capsys):
    """--seed-offset inside the classifiers' store: one error line naming the flag, exit 2, nothing written."""
    out = stores / "overlap.npz"
    assert main(["policy-features", "--checkpoint", str(stores / "classifier.pt"), "--data", str(stores / "small"),
                 "--targets", "3", "--seed-offset", "10", "--out", str(out), "--device", "cpu", "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "--seed-offset >= 12" in err[0]
    assert not out.exists() and not out.with_suffix(".parts").exists()


def test_preregistration_refuses_changed_settings(tmp_path, capsys):
    """A run whose settings differ from the pre-registration is refused, each changed setting named
    (a changed value, an added and a removed setting); the same settings pass."""
    settings = {"arm": {"resting": {"vqf": {"gradient_steps": 50000, "seeds": ["0", "1", "2"]}}},
                "evaluation": {"bootstrap_resamples": 10000}}
    path = tmp_path / "preregistration.json"
    (tmp_path / "s.json").write_text(json.dumps(settings))
    assert main(["preregister", "--settings", str(tmp_path / "s.json"), "--out", str(path)]) == 0
    record = json.loads(path.read_text())
    assert record["settings"] == settings and "commit" in record
    assert main(["preregister", "--settings", str(tmp_path / "s.json"), "--out", str(path), "--check"]) == 0
    changed = json.loads(json.dumps(settings))
    changed["arm"]["resting"]["vqf"]["gradient_steps"] = 100000
    changed["evaluation"]["views"] = [1, 2]
    del changed["evaluation"]["bootstrap_resamples"]
    assert differences(settings, changed) == ["arm.resting.vqf.gradient_steps", "evaluation.bootstrap_resamples",
                                              "evaluation.views"]
    (tmp_path / "c.json").write_text(json.dumps(changed))
    capsys.readouterr()
    assert main(["preregister", "--settings", str(tmp_path / "c.json"), "--out", str(path), "--check"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "arm.resting.vqf.gradient_steps" in err[0] and "evaluation.views" in err[0]
    with pytest.raises(ConfigError, match="not found"):
        check_preregistration(tmp_path / "missing.json", settings)
    write_preregistration(settings, tmp_path / "again.json")
    assert check_preregistration(tmp_path / "again.json", settings)["settings"] == settings
