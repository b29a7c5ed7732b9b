"""``python -m planning evaluate``: the paper's Tables I and II from assets, on tiny assets made here.

``make_tiny_assets`` writes every file the evaluation reads, in the real formats, from a toy store:
random-weight classifiers of every kind (IMVP with random CPTs), their test feature tables
(``learn export-features``), and random V-QF networks with the provenance the checks read. The
numbers mean nothing; the protocol, the checks and the files are what is tested.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from learn.classifiers.checkpoint import read_sidecar, save_checkpoint
from learn.dataset.store import read_store_info
from learn.rl.policy_checkpoint import save_policy_checkpoint
from learn.rl.vqf import QNetworkConfig, ViewQNetwork
from learn.classifiers.export_features import export_features, load_feature_table
from test_learn_data import make_toy_store, one_torch_thread  # noqa: F401  (autouse fixture)
from test_learn_models import tiny_model

from planning.evaluation.assets import CLASSIFIER_KINDS, POLICY_KINDS
from planning.evaluation.tables import COLUMNS, TABLE_ORDER, paper_methods

REPO_ROOT = Path(__file__).resolve().parents[1]
METHOD_NAMES = {method.key: method.name for method in paper_methods()}


def save_tiny_classifier(kind: str, path: Path, store: Path, *, seed: int = 1) -> Path:
    """A random-weight classifier checkpoint with the dataset provenance training would record."""
    info = read_store_info(store)
    provenance = {"dataset": {"target_count": info.target_count, "view_count": info.view_count,
                              "class_names": list(info.class_names), "config": info.attrs.get("config")},
                  "test_accuracy": 0.2, "val_accuracy": 0.2}
    return save_checkpoint(tiny_model(kind, seed=seed), path, provenance=provenance)


def save_tiny_policy(kind: str, root: Path, *, seed: int = 3) -> Path:
    """A random V-QF network on a classifier's test features, recording that classifier's hash."""
    table = load_feature_table(root / "features" / f"{kind}.test-features.npz")
    torch.manual_seed(seed)
    network = ViewQNetwork(QNetworkConfig(int(table["features"].shape[2]), 6, 5))
    network.set_feature_statistics(table["features"].astype(np.float32))
    sha = read_sidecar(root / "classifiers" / f"{kind}.pt")["weights_sha256"]
    return save_policy_checkpoint(network, root / "policies" / f"vqf-{kind}.pt",
                                  provenance={"data": {"train": {"checkpoint_sha256": sha}}, "environment_steps": 0})


def make_tiny_assets(root: Path, store: Path) -> Path:
    """Writes classifiers/, features/ and policies/ under ``root``; returns ``root``."""
    for kind in CLASSIFIER_KINDS:
        checkpoint = save_tiny_classifier(kind, root / "classifiers" / f"{kind}.pt", store)
        export_features(checkpoint, store, root / "features" / f"{kind}.test-features.npz", split="test",
                        device="cpu", progress=False)
    for kind in POLICY_KINDS:
        save_tiny_policy(kind, root)
    return root


@pytest.fixture(scope="module")
def tiny_assets(tmp_path_factory):
    """Tiny assets over a toy store of 100 targets (20 in the test split)."""
    base = tmp_path_factory.mktemp("assets")
    store = make_toy_store(base / "toy.zarr", target_count=100)
    return make_tiny_assets(base / "assets", store)


def _cli(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "planning", *args], cwd=REPO_ROOT, capture_output=True,
                          text=True, timeout=timeout)


@pytest.fixture(scope="module")
def small_run(tiny_assets, tmp_path_factory):
    """One CLI evaluation, 1 seed x 3 surveys, both strategies: (output folder, completed process)."""
    out = tmp_path_factory.mktemp("results")
    done = _cli("evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "3", "--strategy", "both",
                "--out", str(out), "--no-progress")
    assert done.returncode == 0, done.stderr
    return out, done


def _table_rows(path: Path) -> dict[str, list[str]]:
    """Row label -> cells of a Markdown table file."""
    return _rows_of(path.read_text())


def test_small_evaluation_has_every_row_and_column(small_run):
    """1 seed x 3 surveys writes both tables with every row and column, CSV, JSON, plots and
    REPRODUCTION.md, atomically (no temporary files left)."""
    out, done = small_run
    for table in (1, 2):
        text = (out / f"table{table}.md").read_text()
        header = next(line for line in text.splitlines() if line.startswith("| Method"))
        assert all(column.label in header for column in COLUMNS)
        rows = _table_rows(out / f"table{table}.md")
        assert list(rows) == [METHOD_NAMES[key] for key in TABLE_ORDER[table]]
        assert all(len(cells) == len(COLUMNS) and all(" ± " in cell for cell in cells) for cells in rows.values())
        assert "**" in text  # the best value of each column is bold
        assert _table_rows(out / f"table{table}_sr.md").keys() == rows.keys()
        with open(out / f"table{table}.csv") as stream:
            records = list(csv.DictReader(stream))
        assert [r["key"] for r in records] == list(TABLE_ORDER[table])
        assert {f"{c.metric}_mean" for c in COLUMNS} <= set(records[0])
    record = json.loads((out / "evaluation.json").read_text())
    assert record["seeds"] == [0] and record["survey_count"] == 3 and record["preset"] == "paper"
    assert record["commit"] and record["date_utc"] and record["wall_time_s"] > 0
    assert record["config"]["line_spacing_m"] == 100.0 and record["notes"] and record["comparison_notes"]
    assert set(record["assets"]["files"]) >= {"classifiers/sv.pt", "features/sv.test-features.npz",
                                              "policies/vqf-gmvatr-avg.pt"}
    assert set(record["metrics"]) == {"asr", "sr"}
    for name in ("accuracy_vs_time.png", "trajectory.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    reproduction = (out / "REPRODUCTION.md").read_text()
    assert all(name in reproduction for name in METHOD_NAMES.values())
    assert "Why our numbers differ" in reproduction and "0.952" in reproduction  # the paper's number, beside ours
    assert not list(out.glob(".*.tmp")) and not list(out.glob(".*.png"))
    assert "GMVATR + AVG + V-QF" in done.stdout


def test_metric_values_stay_in_range(small_run):
    """Accuracy and recall in [0, 1], AV in [1, K], every reacquiring row slower than the single pass."""
    out, _ = small_run
    record = json.loads((out / "evaluation.json").read_text())
    for strategy, by_method in record["metrics"].items():
        single_h = by_method["single-pass"]["time_h"]["mean"]
        assert by_method["single-pass"]["time_h"]["sd"] == pytest.approx(0.0, abs=1e-9)
        assert by_method["single-pass"]["views_over_targets"] == {"mean": 1.0, "sd": 0.0}
        for key, metrics in by_method.items():
            for name in ("accuracy", "recall"):
                assert 0.0 <= metrics[name]["mean"] <= 1.0, (strategy, key, name)
            assert 1.0 <= metrics["views_over_targets"]["mean"] <= 6.0, (strategy, key)
            assert metrics["contact_fraction"]["mean"] == 1.0
            if key != "single-pass":
                assert metrics["time_h"]["mean"] > single_h, (strategy, key)
            for name in ("coverage_rate_km2_per_h", "classification_efficiency_per_h"):
                assert math.isfinite(metrics[name]["mean"]) and metrics[name]["mean"] >= 0.0
        for key in ("sv-or+exh", "gmvatr+exh", "gmvatr-avg+exh"):
            assert by_method[key]["views_over_targets"] == {"mean": 6.0, "sd": 0.0}
        # Rows sharing a policy fly the same surveys; RAND2 copies V-QF's counts.
        assert by_method["sv-or+rand"]["time_h"] == by_method["gmvatr+rand1"]["time_h"]
        assert by_method["gmvatr+rand2"]["views_over_targets"]["mean"] == pytest.approx(
            by_method["gmvatr-avg+vqf"]["views_over_targets"]["mean"])
    assert record["metrics"]["asr"]["gmvatr-avg+exh"]["time_h"]["mean"] < \
        record["metrics"]["sr"]["gmvatr-avg+exh"]["time_h"]["mean"]


def test_same_seed_gives_the_same_tables(small_run, tiny_assets, tmp_path):
    """A second run with the same seed (in-process this time) writes byte-identical tables and CSVs."""
    from planning.cli import main

    out, _ = small_run
    again = tmp_path / "again"
    assert main(["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "3", "--strategy", "both",
                 "--out", str(again), "--no-progress", "--no-plots"]) == 0
    for name in ("table1.md", "table2.md", "table1.csv", "table2.csv", "table1_sr.md", "table2_sr.csv"):
        assert (again / name).read_bytes() == (out / name).read_bytes(), name


def test_ray_workers_give_the_tables_of_one_process(small_run, tiny_assets, tmp_path):
    """Surveys shared by 2 local Ray workers: the same tables, CSVs and per-seed numbers."""
    pytest.importorskip("ray")
    from planning.cli import main

    out, _ = small_run
    shared = tmp_path / "shared"
    assert main(["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "3", "--strategy", "both",
                 "--out", str(shared), "--no-progress", "--no-plots", "--workers", "2"]) == 0
    for name in ("table1.md", "table2.md", "table1.csv", "table2.csv", "table1_sr.md", "table2_sr.csv"):
        assert (shared / name).read_bytes() == (out / name).read_bytes(), name
    one, two = (json.loads((folder / "evaluation.json").read_text()) for folder in (out, shared))
    assert one["per_seed"] == two["per_seed"] and one["example_survey"] == two["example_survey"]
    assert two["workers"] == 2 and two["assets"]["workers"] == 2


def test_more_workers_than_the_cluster_holds_is_refused(tiny_assets, tmp_path, capsys):
    """Workers that could never be placed would wait forever: refused with one line instead."""
    ray = pytest.importorskip("ray")
    import logging

    ray.init(num_cpus=1, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR)
    try:
        line = _error_line(capsys, ["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "1",
                                    "--out", str(tmp_path / "out"), "--no-progress", "--workers", "2", "--ray", "auto"])
        # Without --workers, a joined cluster gets as many workers as it holds.
        from planning.cli import main

        assert main(["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "2", "--out",
                     str(tmp_path / "sized"), "--no-progress", "--no-plots", "--ray", "auto"]) == 0
    finally:
        ray.shutdown()
    assert "--workers 2" in line and "hold 1 of them" in line
    assert json.loads((tmp_path / "sized" / "evaluation.json").read_text())["workers"] == 1


@pytest.mark.parametrize("args, words", [(["--workers", "0"], "--workers must be >= 1"),
                                         (["--gpus-per-worker", "2"], "--gpus-per-worker must be in (0, 1]")])
def test_bad_worker_options_are_one_line_errors(tiny_assets, tmp_path, capsys, args, words):
    line = _error_line(capsys, ["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "1",
                                "--out", str(tmp_path / "out"), "--no-progress", *args])
    assert words in line


def _copy(assets: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "assets"
    shutil.copytree(assets, copy)
    return copy


def _error_line(capsys, args) -> str:
    from planning.cli import main

    assert main(args) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    return lines[0]


def test_missing_checkpoint_names_the_file(tiny_assets, tmp_path, capsys):
    """Without classifiers/sv.pt the command exits 2 with one line naming it and how to make it."""
    assets = _copy(tiny_assets, tmp_path)
    (assets / "classifiers" / "sv.pt").unlink()
    line = _error_line(capsys, ["evaluate", "--assets", str(assets), "--seeds", "1", "--surveys", "1",
                                "--methods", "all", "--out", str(tmp_path / "out"), "--no-progress"])
    assert "missing" in line and line.split()[2].endswith("classifiers/sv.pt")
    assert "python -m learn train --model sv" in line
    assert not (tmp_path / "out").exists()


def test_missing_policy_names_the_file(tiny_assets, tmp_path, capsys):
    """A missing V-QF checkpoint is named too; a run of rows that do not need it still works."""
    from planning.cli import main

    assets = _copy(tiny_assets, tmp_path)
    (assets / "policies" / "vqf-gmvatr.pt").unlink()
    line = _error_line(capsys, ["evaluate", "--assets", str(assets), "--seeds", "1", "--surveys", "1",
                                "--methods", "all", "--out", str(tmp_path / "out"), "--no-progress"])
    assert "missing" in line and "policies/vqf-gmvatr.pt" in line
    assert main(["evaluate", "--assets", str(assets), "--seeds", "1", "--surveys", "1", "--methods",
                 "single-pass,gmvatr-avg+vqf", "--out", str(tmp_path / "out"), "--no-progress", "--no-plots"]) == 0


@pytest.mark.parametrize("methods", [["--methods", "available"], []], ids=["named", "default"])
def test_methods_available_runs_the_rows_whose_files_the_folder_holds(tiny_assets, tmp_path, capsys, methods):
    """``--methods available`` (the default) runs every row the folder has the files of, says which
    it left out, and refuses a folder that holds no row's files."""
    from planning.cli import main

    assets = _copy(tiny_assets, tmp_path)
    (assets / "policies" / "vqf-gmvatr.pt").unlink()
    (assets / "features" / "imvp.test-features.npz").unlink()
    out = tmp_path / "out"
    assert main(["evaluate", "--assets", str(assets), "--seeds", "1", "--surveys", "1", *methods,
                 "--out", str(out), "--no-progress", "--no-plots"]) == 0
    left_out = capsys.readouterr().err
    assert "left out" in left_out and "gmvatr+vqf" in left_out and "imvp" in left_out
    ran = set(json.loads((out / "evaluation.json").read_text())["metrics"]["asr"])
    assert {"gmvatr-avg+vqf", "gmvatr+rand1", "view-gcn", "sv-mean+exh"} <= ran
    assert not {"gmvatr+vqf", "imvp"} & ran
    empty = tmp_path / "empty"
    empty.mkdir()
    line = _error_line(capsys, ["evaluate", "--assets", str(empty), "--seeds", "1", "--surveys", "1", *methods,
                                "--out", str(tmp_path / "out2"), "--no-progress"])
    assert "holds the files of no row" in line


def test_mismatched_feature_table_names_both_files(tiny_assets, tmp_path, capsys):
    """A feature table exported from another checkpoint gives one line naming the table and the checkpoint."""
    assets = _copy(tiny_assets, tmp_path)
    store = next(tiny_assets.parent.glob("toy.zarr"))
    save_tiny_classifier("sv", assets / "classifiers" / "sv.pt", store, seed=7)  # retrained, table not re-exported
    line = _error_line(capsys, ["evaluate", "--assets", str(assets), "--seeds", "1", "--surveys", "1",
                                "--out", str(tmp_path / "out"), "--no-progress"])
    assert "features/sv.test-features.npz" in line and "classifiers/sv.pt" in line and "another checkpoint" in line


def test_mismatched_policy_and_corrupted_checkpoint(tiny_assets, tmp_path, capsys):
    """A V-QF trained on another classifier, and weights that do not match their sidecar, each give one line."""
    assets = _copy(tiny_assets, tmp_path)
    sidecar_path = assets / "policies" / "vqf-gmvatr.json"
    sidecar = json.loads(sidecar_path.read_text())
    sidecar["data"]["train"]["checkpoint_sha256"] = "0" * 64
    sidecar_path.write_text(json.dumps(sidecar))
    args = ["evaluate", "--assets", str(assets), "--seeds", "1", "--surveys", "1", "--out", str(tmp_path / "out"),
            "--no-progress"]
    line = _error_line(capsys, args)
    assert "policies/vqf-gmvatr.pt" in line and "classifiers/gmvatr.pt" in line
    weights = assets / "classifiers" / "view-gcn.pt"
    weights.write_bytes(weights.read_bytes()[:-8] + b"corrupt!")
    line = _error_line(capsys, args)
    assert "view-gcn.pt" in line and "corrupted" in line


def test_too_few_test_targets_is_a_clear_error(tiny_assets, tmp_path, capsys):
    """Asking for more targets per survey than the test split holds says how many there are."""
    line = _error_line(capsys, ["evaluate", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "1",
                                "--target-count", "40", "--out", str(tmp_path / "out"), "--no-progress"])
    assert "20 test targets" in line and "--target-count" in line


def test_authors_code_preset_sits_beside_paper(tiny_assets, tmp_path):
    """``--preset all`` writes the paper preset at the top and authors-code in a subfolder; REPRODUCTION.md
    reports both."""
    from planning.cli import main

    out = tmp_path / "out"
    assert main(["evaluate", "--preset", "all", "--assets", str(tiny_assets), "--seeds", "1", "--surveys", "2",
                 "--methods", "single-pass,sv-mean+exh,gmvatr-avg+vqf", "--out", str(out), "--no-progress",
                 "--no-plots"]) == 0
    paper = json.loads((out / "evaluation.json").read_text())
    authors = json.loads((out / "authors-code" / "evaluation.json").read_text())
    assert paper["config"]["line_spacing_m"] == 100.0 and authors["config"]["line_spacing_m"] == 60.0
    # The single pass is the lawnmower alone: 2.179 h (paper) and 3.679 h (authors-code), see planning.evaluate.
    assert paper["metrics"]["asr"]["single-pass"]["time_h"]["mean"] == pytest.approx(2.179, abs=1e-3)
    assert authors["metrics"]["asr"]["single-pass"]["time_h"]["mean"] == pytest.approx(3.679, abs=1e-3)
    assert list(_table_rows(out / "authors-code" / "table1.md")) == [
        "Single Pass LM", "SV + MEAN + EXH", "GMVATR + AVG + V-QF (ours)"]
    reproduction = (out / "REPRODUCTION.md").read_text()
    assert "## Preset `paper`" in reproduction and "## Preset `authors-code`" in reproduction
    assert not (out / "authors-code" / "REPRODUCTION.md").exists()


def test_imvp_and_capture_order_agree_with_learn(tiny_assets):
    """IMVP flies what its greedy planner chooses, and GMVATR + AVG classifies the legs flown in
    capture order. (V-QF's choice is one function, ``learn.rl.vqf.greedy_action``, for both.)"""
    from learn.classifiers.frozen import FrozenClassifier
    from planning.evaluation.assets import load_assets
    from planning.evaluation.classified import ReplayBank

    assets = load_assets(tiny_assets, classifier_kinds=CLASSIFIER_KINDS, table_kinds=CLASSIFIER_KINDS,
                         policy_kinds=POLICY_KINDS)
    bank = ReplayBank(assets)
    table = assets.tables["gmvatr-avg"]
    frozen = FrozenClassifier.from_checkpoint(tiny_assets / "classifiers" / "gmvatr-avg.pt")

    net = bank.imvp_net
    imvp = assets.tables["imvp"]
    for row in range(bank.row_count):
        for first in range(6):
            slots = (0,)
            while len(slots) < 6 and (action := bank.imvp_next(row, first, slots)) is not None:
                slots = (*slots, action)
            greedy = net.run_greedy(imvp["shape_obs"][row], imvp["volume_obs"][row], first)
            assert [(first + s) % 6 for s in slots] == greedy.slots

    ring = (4, 5, 1)
    angles = np.mod(table["angles_rad"][3, list(ring)].astype(np.float64) - table["angles_rad"][3, 4], 2 * np.pi)
    expected = frozen.predict_proba(table["features"][3, list(ring)].astype(np.float32), angles.astype(np.float32))
    assert bank.predict("gmvatr-avg", None, [(3, ring)])[0] == int(np.argmax(expected))
    np.testing.assert_allclose(bank.class_probs("gmvatr-avg", [(3, ring)])[0], expected, rtol=1e-5, atol=1e-6)


def test_survey_captures_match_the_ring(tiny_assets):
    """In a simulated survey each contact's slots map to ring views (c + s) mod K, and the V-QF's captures
    are its own rollout from that first leg."""
    from planning import SurveyConfig, random_layout, simulate_survey
    from planning.evaluation.assets import load_assets
    from planning.evaluation.classified import ReplayBank, ring_of, survey_items
    from planning.policies import VQFPolicy

    assets = load_assets(tiny_assets, classifier_kinds=["gmvatr-avg"], table_kinds=["gmvatr-avg"],
                         policy_kinds=["gmvatr-avg"])
    bank = ReplayBank(assets)
    config = SurveyConfig.paper()
    rng = np.random.default_rng(5)
    layout = random_layout(config, rng)
    targets = bank.draw_targets(rng, 16)
    assert len(set(targets.keys)) == 16
    result = simulate_survey("asr", layout, VQFPolicy(bank, targets, "gmvatr-avg"), config)
    firsts = set()
    for record in result.targets:
        first = record.first_ring_index
        firsts.add(first)
        assert record.captured_slots == bank.vqf_slots("gmvatr-avg", targets.keys[record.target_index], first)
        assert ring_of(record, 6) == tuple((first + s) % 6 for s in record.captured_slots)
    assert len(firsts) > 1  # the closest leg varies with the approach
    indices, items = survey_items(result, targets, 6)
    assert indices == list(range(16)) and all(item[1][0] == result.targets[i].first_ring_index
                                             for i, item in zip(indices, items))


def test_planning_cli_stays_light():
    """Importing the planning CLI (what ``python -m planning survey`` loads) imports neither torch nor warp."""
    code = "import sys, planning.cli; print(any(m in sys.modules for m in ('torch', 'warp', 'learn.classifiers.interface')))"
    done = subprocess.run([sys.executable, "-c", code], cwd=REPO_ROOT, capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def test_table_marks_best_and_second_per_column():
    """Bold marks the best mean of each column (highest accuracy, lowest time), italics the second,
    ties share the mark, and rows come in the paper's order whatever the summary's order."""
    from planning.evaluation.tables import format_table

    methods = paper_methods()

    def stats(accuracy, time_h):
        values = {c.metric: {"mean": 0.5, "sd": 0.1} for c in COLUMNS}
        values["accuracy"] = {"mean": accuracy, "sd": 0.0}
        values["time_h"] = {"mean": time_h, "sd": 0.0}
        return values

    summary = {"gmvatr-avg+vqf": stats(0.9, 5.0), "single-pass": stats(0.6, 2.0), "imvp": stats(0.9, 6.0)}
    rows = _rows_of(format_table(summary, methods, 1, caption="caption"))
    assert list(rows) == ["Single Pass LM", "IMVP", "GMVATR + AVG + V-QF (ours)"]
    assert rows["IMVP"][0] == rows["GMVATR + AVG + V-QF (ours)"][0] == "**0.900 ± 0.000**"
    assert rows["Single Pass LM"][0] == "*0.600 ± 0.000*"
    assert rows["Single Pass LM"][1] == "**2.000 ± 0.000**" and rows["IMVP"][1] == "6.000 ± 0.000"
    assert rows["GMVATR + AVG + V-QF (ours)"][1] == "*5.000 ± 0.000*"


def _rows_of(text: str) -> dict[str, list[str]]:
    """Row label -> cells of a Markdown table (header and rule skipped)."""
    rows = {}
    for line in text.splitlines():
        if line.startswith("| ") and not line.startswith("| Method"):
            cells = [cell.strip() for cell in line.strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def test_live_counters_add_up_over_ray_workers():
    """Provenance of a Ray run: the first worker's, with views rendered and times summed."""
    from planning.evaluation._ray import _merge_provenance

    parts = [{"files": {"a": 1}, "live": {"views_rendered": 10, "render_launches": 2, "render_s": 1.25,
                                          "encode_s": 0.5, "sonar": {"image_size": 120}}},
             {"files": {"a": 1}, "live": {"views_rendered": 7, "render_launches": 1, "render_s": 0.75,
                                          "encode_s": 0.25, "sonar": {"image_size": 120}}}]
    merged = _merge_provenance(parts, 2)
    assert merged["live"]["views_rendered"] == 17 and merged["live"]["render_launches"] == 3
    assert merged["live"]["render_s"] == pytest.approx(2.0) and merged["live"]["encode_s"] == pytest.approx(0.75)
    assert merged["live"]["sonar"] == {"image_size": 120} and merged["workers"] == 2
    assert parts[0]["live"]["views_rendered"] == 10  # the parts are not changed
