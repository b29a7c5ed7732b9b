"""``scripts/study.sh`` end to end at the tiny budget on the CPU: every stage, its resume (a second run
does no work) and the pre-registration's refusal."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
STAGES = ["preregister", "store", "classifiers", "diagnostic", "policy-features", "vqf", "evaluation", "compare",
          "summary", "tables"]

pytestmark = pytest.mark.slow


def _study(out: Path, **env) -> subprocess.CompletedProcess:
    environment = {**os.environ, "BUDGET": "tiny", "DEVICE": "cpu", "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",
                   **env}
    return subprocess.run(["bash", str(ROOT / "scripts" / "study.sh"), str(out)], cwd=ROOT, env=environment,
                          capture_output=True, text=True, timeout=3000)


def _files(out: Path) -> dict[str, int]:
    """Every file under OUT but the logs and the lock, with its modification time [ns]."""
    return {str(p.relative_to(out)): p.stat().st_mtime_ns for p in out.rglob("*")
            if p.is_file() and not p.name.endswith(".log") and p.name != ".lock" and p.name != "settings.json"}


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    """One tiny study run to its end."""
    out = tmp_path_factory.mktemp("study") / "run"
    done = _study(out)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return out


def test_tiny_study_runs_every_stage(study):
    """Every stage ran and left its results: both arms' stores, classifiers, policy-store tables (with
    disjoint seed ranges), policies, comparisons; the diagnostic; the summary with both arms; the
    survey tables; the timing record with one entry per stage."""
    import numpy as np

    from learn.rl.policy_store import check_disjoint_seeds, table_seed_ranges

    for arm in ("resting", "authors"):
        seed = study / arm / "seed0"
        assert (seed / "classifiers" / "gmvatr-avg.pt").is_file()
        table = dict(np.load(seed / "features" / "gmvatr-avg.train-policy-features.npz"))
        assert str(table["split"]) == "policy-store"
        ranges = table_seed_ranges(table)
        check_disjoint_seeds(ranges)
        assert ranges["policy_store"]["first_target"] == ranges["classifier_store"]["target_count"] == 30
        assert (seed / "policies" / "vqf-gmvatr-avg.pt").is_file()
        assert (seed / "paired-gmvatr-avg.json").is_file()
    stores = [json.loads((study / arm / "store" / "zarr.json").read_text())["attributes"]["config"]
              for arm in ("resting", "authors")]
    assert stores[0]["scene"]["pose_model"] == "resting" and stores[1]["scene"]["pose_model"] == "authors"
    assert "vqf_minus_rand2_ceiling" in json.loads((study / "diagnostic.json").read_text())
    summary = json.loads((study / "summary.json").read_text())
    for key in ("training_seeds", "vqf_minus_rand2", "vqf_minus_fixed_offset", "vqf_accuracy", "vqf_average_views",
                "single_view_accuracy", "six_view_accuracy", "policy_train_vs_test_gap"):
        assert key in summary and key in summary["arms"]["resting"] and key in summary["arms"]["authors"]
    assert summary["arms"]["resting"]["vqf_minus_rand2"] == summary["vqf_minus_rand2"]
    assert (study / "resting" / "seed0" / "survey" / "evaluation.json").is_file()
    record = json.loads((study / "pipeline_cpu.json").read_text())
    assert list(record["stage_s"]) == STAGES
    assert record["wall_s"] == pytest.approx(sum(record["stage_s"].values()), abs=0.01)
    assert record["device_name"] == "cpu" and "commit" in record and "versions" in record
    registered = json.loads((study / "preregistration.json").read_text())
    assert registered["settings"] == json.loads((study / "settings.json").read_text())


def test_tiny_study_rerun_does_no_work(study):
    """Started again on a finished folder, every stage is skipped and no file changes."""
    before = _files(study)
    again = _study(study)
    assert again.returncode == 0, again.stderr[-2000:]
    assert all(f"stage {name}: done before, skipped" in again.stdout for name in STAGES)
    assert _files(study) == before


def test_tiny_study_refuses_a_changed_preregistration(study, tmp_path):
    """A stage that reads the test split, run against a pre-registration whose settings differ,
    stops with one error line naming the setting, and writes nothing."""
    registered = json.loads((study / "preregistration.json").read_text())
    registered["settings"]["arm"]["resting"]["vqf"]["gradient_steps"] += 1
    changed = tmp_path / "preregistration.json"
    changed.write_text(json.dumps(registered))
    (study / ".done" / "compare").unlink()
    before = _files(study)
    refused = _study(study, STAGES="compare", PREREGISTRATION=str(changed))
    assert refused.returncode != 0
    errors = [line for line in refused.stderr.splitlines() if line.startswith("error:")]
    assert len(errors) == 1 and "arm.resting.vqf.gradient_steps" in errors[0]
    assert not (study / ".done" / "compare").exists()
    assert _files(study) == before
    (study / ".done" / "compare").touch()
