"""``scripts/vqf_variants.sh`` end to end at the tiny budget on the CPU: the held-out store is new
targets, each variant's runs carry their options, the pooled file has every variant, and a rerun
does no work."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


def _variants(out: Path, **env) -> subprocess.CompletedProcess:
    environment = {**os.environ, "BUDGET": "tiny", "DEVICE": "cpu", "ONLY": "registered aspect",
                   "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}", **env}
    return subprocess.run(["bash", str(ROOT / "scripts" / "vqf_variants.sh"), str(out)], cwd=ROOT, env=environment,
                          capture_output=True, text=True, timeout=1800)


def test_tiny_variants_run_compare_on_new_targets_and_resume(tmp_path):
    out = tmp_path / "v"
    done = _variants(out)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    summary = json.loads((out / "vqf_variants.json").read_text())
    assert list(summary["variants"]) == ["registered", "aspect"]
    for name, aspect in (("registered", False), ("aspect", True)):
        record = summary["variants"][name]
        assert record["seeds"] == [0, 1, 2]
        assert [t["aspect_input"] for t in record["training"]] == [aspect] * 3
        assert {"mean", "ci95", "per_seed_mean"} <= set(record["vqf_minus_rand2"])
    # the held-out store: other targets than the classifiers' store (another dataset seed), every split
    held = dict(np.load(out / "heldout-features.npz"))
    val = dict(np.load(out / "val-features.npz"))
    assert str(held["split"]) == "all" and len(held["classes"]) == 12
    assert not np.array_equal(held["features"][: len(val["features"])], val["features"][: len(held["features"])])
    stores = [json.loads((out / name / "zarr.json").read_text())["attributes"]["config"]["seed"] for name in ("store", "heldout")]
    assert stores == [0, 1]
    # a rerun trains and compares nothing again
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.pt")} | {p: p.stat().st_mtime_ns for p in out.rglob("paired.json")}
    again = _variants(out)
    assert again.returncode == 0, again.stderr[-2000:]
    assert {p: p.stat().st_mtime_ns for p in before} == before
    refused = _variants(tmp_path / "w", ONLY="nothing")
    assert refused.returncode == 2 and refused.stderr.strip().startswith("error: ONLY names none")
