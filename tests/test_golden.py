"""Golden outputs: a small store, one render and the replayed Tables I/II, pinned by SHA-256.

These hashes were recorded from the code before the package layout was reorganised. Moving code
between modules must not change a single byte of what the simulator, the dataset writer or the
survey evaluation produce; a change that is meant to alter these outputs updates the hashes in the
same commit and says why.

Everything that defines the bytes is spelled out on the command line (difficulty preset, sonar
settings, class weights, dtype), so that a later change of a CLI default does not show up here. What
legitimately varies between runs (wall times, commit, dates, host) is left out of the hashes.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]

#: sonarsim dataset: 3 targets x 2 views, seed 5, easy ranges, today's sonar defaults written out.
DATASET_ARGS = [
    "dataset", "--targets", "3", "--views", "2", "--seed", "5", "--device", "cpu",
    "--difficulty", "easy", "--class-weights", "0.125", "0.125", "0.125", "0.125", "0.5",
    "--dtype", "float16", "--terrain", "perlin", "--rays-per-bin", "4", "--along-track-rays", "4",
    "--physics", "full", "--range-mode", "slant", "--noise-level", "0.002", "--batch", "16",
    "--no-progress",
]
#: sonarsim render: one cone view at heading 60 deg, seed 3, easy ranges, full physics, slant range.
RENDER_ARGS = [
    "render", "--target", "cone", "--theta", "60", "--seed", "3", "--difficulty", "easy", "--terrain", "perlin",
    "--physics", "full", "--range-mode", "slant", "--device", "cpu",
]
#: planning evaluate: replay from the shipped assets, paper preset, ASR and SR, 1 seed x 2 surveys.
EVALUATE_ARGS = [
    "evaluate", "--preset", "paper", "--seeds", "1", "--surveys", "2", "--seed", "0",
    "--strategy", "both", "--views", "replay", "--device", "cpu", "--no-plots", "--no-progress",
]

# The pixels and arrays: recorded before the restructuring and unchanged since (the sharded store
# layout, the physical model's new config fields and the survey-geometry Single Pass LM left them
# alone). Store format 2 changed the checksum array alone, on purpose: [N, 3] records that bind each
# target's index and the store's config (every other array, images and labels included, is the
# same bytes as before).
GOLDEN_STORE_ARRAYS = "4c6d90f7c9ea115c3ec69e51cbe81075e4ac7634f84f65b66e2897ad4108add5"
GOLDEN_RENDER_ARRAYS = "f59d2bc0e5fa11d75438dd953652374cd53272afceeff57f484302363a4fe5bf"
# What deliberately changed since the first recording: the store's config and the view's
# metadata gained the physical model's fields (physics_version, motion, poses, seabed and material
# models, all at their legacy values here); Table I's Single Pass LM row is classified from the
# survey line's own crop (assets/features/sv.survey-views.npz) instead of an OID view; the tables
# then changed with the models: assets/ was trained again on the physical default
# (results/reproduction/), so every table row moved; and again with the registered study's models
# (physics physical-2, registration 7), which ship no GMVATR V-QF, so Table II lacks that row;
# and Table I's Single Pass LM row once more when its crops took the views' physics version
# (bank format 2: 'physical-2' crops, where format 1 rendered them in 'legacy').
GOLDEN_STORE_CONFIG = "472e215379d379c3e2e4f93c9fb65487fa4d37eb05968eec61cacc13522f907a"
GOLDEN_RENDER = "ea77ad21089f2555222049b76657c44aa354b91e0d1f6ad7f80d51c2b5f9e60f"
GOLDEN_TABLES = {
    "evaluation.json:metrics": "aec2be3bc26fdc745cbdf2848c2b42fc19d2cf3463a6510438c06fb18227a954",
    "evaluation.json:per_seed": "6b2dd8b1e0117d1a66e24196a2cf4758457bedf2d9bdf4d8aaf49ff1a9fad7cb",
    "table1.csv": "6188a5de2e97695987675680cf81e7c1911621d2ef49c89233cde1c4cc65b3c7",
    "table1_sr.csv": "4fec3f67cd6024c660720ce01080d2b0ea0ea3374a9198e2513396adbf422988",
    "table2.csv": "f7f9fcd350d37ab86ba92da8cde8807793cb60eb13532ac0a9ab9b84b485f682",
    "table2_sr.csv": "1e4db4fb0bf81f962d762504de6f65ba95eab324dfb8431a0cab91bf42ea2593",
}


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _array_digest(name: str, array: np.ndarray) -> bytes:
    array = np.ascontiguousarray(array)
    header = f"{name}|{array.dtype.str}|{array.shape}|".encode()
    return header + hashlib.sha256(array.tobytes()).digest()


def _canonical_json(value) -> bytes:
    return json.dumps(value, sort_keys=True, separators=(",", ":")).encode()


def store_digests(store_dir: Path) -> dict[str, str]:
    """SHA-256 of a store's config and of every array (name, dtype, shape and bytes, in name order)."""
    import zarr

    root = zarr.open_group(str(store_dir), mode="r")
    arrays = hashlib.sha256()
    for name in sorted(root.array_keys()):
        arrays.update(_array_digest(name, root[name][...]))
    return {"config": _sha256(_canonical_json(root.attrs["config"])), "arrays": arrays.hexdigest()}


def render_digests(npz_path: Path) -> tuple[str, str]:
    """SHA-256 of a rendered view's arrays, and of the arrays with its metadata (less the version)."""
    with np.load(npz_path) as data:
        digest = hashlib.sha256()
        for name in ("image", "labels", "range_m", "along_m"):
            digest.update(_array_digest(name, data[name]))
        meta = json.loads(str(data["meta"]))
    arrays = digest.hexdigest()
    meta.pop("version", None)
    digest.update(_canonical_json(meta))
    return arrays, digest.hexdigest()


def table_digests(out_dir: Path) -> dict[str, str]:
    """SHA-256 of each table's CSV and of the per-seed metrics in evaluation.json."""
    digests = {path.name: _sha256(path.read_bytes()) for path in sorted(out_dir.glob("table*.csv"))}
    record = json.loads((out_dir / "evaluation.json").read_text())
    digests["evaluation.json:per_seed"] = _sha256(_canonical_json(record["per_seed"]))
    digests["evaluation.json:metrics"] = _sha256(_canonical_json(record["metrics"]))
    return digests


@pytest.fixture(scope="module")
def golden_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("golden")


def test_small_store_bytes_are_unchanged(golden_dir):
    """A 3-target easy store rendered on the CPU holds exactly the pinned arrays and config."""
    from sonarsim.cli import main

    store = golden_dir / "store"
    assert main([*DATASET_ARGS, "--out", str(store)]) == 0
    assert store_digests(store) == {"config": GOLDEN_STORE_CONFIG, "arrays": GOLDEN_STORE_ARRAYS}


def test_render_bytes_are_unchanged(golden_dir):
    """One rendered cone view (image, labels, axes, metadata) is byte for byte the pinned one."""
    from sonarsim.cli import main

    out = golden_dir / "cone.npz"
    assert main([*RENDER_ARGS, "--out", str(out)]) == 0
    assert render_digests(out) == (GOLDEN_RENDER_ARRAYS, GOLDEN_RENDER)


def test_replayed_tables_are_unchanged(golden_dir):
    """Tables I/II replayed from the shipped assets (ASR and SR) give the pinned CSVs and metrics."""
    from planning.cli import main

    out = golden_dir / "tables"
    args = [*EVALUATE_ARGS, "--assets", str(REPO_ROOT / "assets"), "--out", str(out)]
    assert main(args) == 0
    assert table_digests(out) == GOLDEN_TABLES
