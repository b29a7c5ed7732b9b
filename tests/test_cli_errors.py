"""Bad input across every CLI (``sonarsim``, ``learn``, ``planning``): one ``error:`` line on stderr,
exit status 2, no traceback, no file written (no partial output, no ``.tmp``), and refused before
the work starts (each case runs in well under a few seconds; the size limits in under one)."""

from __future__ import annotations

import json
import shutil
import time
from pathlib import Path

import numpy as np
import pytest

from sonarsim.core.shipped import assets_dir

ASSETS = assets_dir()
REPO = Path(__file__).resolve().parents[1]
SV = str(ASSETS / "classifiers" / "sv.pt")
GMVATR = str(ASSETS / "classifiers" / "gmvatr-avg.pt")
GMVATR_TABLE = str(ASSETS / "features" / "gmvatr-avg.test-features.npz")
POLICY = str(ASSETS / "policies" / "vqf-gmvatr-avg.pt")


@pytest.fixture(scope="module")
def inputs(tmp_path_factory) -> Path:
    """Broken inputs: feature tables (empty, truncated, a PNG), sidecars (a traversal path as the
    weights file, a number in its place), a store, a folder where a file should be, a file where a
    folder should be."""
    from test_learn_data import make_toy_store

    root = tmp_path_factory.mktemp("inputs")
    make_toy_store(root / "toy.zarr", target_count=5)
    table = Path(GMVATR_TABLE).read_bytes()
    (root / "empty.npz").write_bytes(b"")
    (root / "truncated.npz").write_bytes(table[: len(table) // 3])
    shutil.copy(REPO / "docs" / "images" / "gallery.png", root / "picture.npz")
    sidecar = json.loads(Path(SV).with_suffix(".json").read_text())
    for name, weights_file in (("traversal", "../../sv.pt"), ("wrong-type", 5)):
        (root / name).mkdir()
        shutil.copy(SV, root / name / "sv.pt")
        (root / name / "sv.json").write_text(json.dumps({**sidecar, "weights_file": weights_file}))
    (root / "folder.png").mkdir()
    (root / "folder.json").mkdir()
    (root / "folder.pt").mkdir()
    (root / "plain-file").write_text("not a folder\n")
    return root


def _sonarsim(argv):
    from sonarsim.cli import main

    return main(argv)


def _learn(argv):
    from learn.cli.main import main

    return main(argv)


def _planning(argv):
    from planning.cli import main

    return main(argv)


CLIS = {"sonarsim": _sonarsim, "learn": _learn, "planning": _planning}
BIG = "1000000000000"

CASES = [
    # (cli, argv with {d} for the inputs folder and {o} for a fresh output folder, words in the message)
    pytest.param("sonarsim", "render --seed -1 --device cpu --out {o}/x.png", "--seed", id="render-negative-seed"),
    pytest.param("sonarsim", "gallery --seed -1 --device cpu --out {o}/g.png", "--seed", id="gallery-negative-seed"),
    pytest.param("sonarsim", "verify {d}/toy.zarr --seed -1", "--seed", id="verify-negative-seed"),
    pytest.param("sonarsim", "verify {d}/toy.zarr --samples -2", "--samples", id="verify-negative-samples"),
    pytest.param("sonarsim", "render --theta nan --out {o}/x.png", "--theta", id="render-nan-theta"),
    pytest.param("sonarsim", "render --device cpu --out {d}/folder.png", "is a folder", id="render-out-is-folder"),
    pytest.param("sonarsim", "render --device cpu --out {d}/plain-file/x.png", "not a folder", id="render-out-under-file"),
    pytest.param("sonarsim", f"dataset --out {{o}}/ds --targets {BIG} --device cpu", "memory", id="dataset-targets-bound"),
    pytest.param("sonarsim", "dataset --out {o}/ds --rays-per-bin 100000 --device cpu", "7-day",
                 id="dataset-rays-bound"),
    pytest.param("sonarsim", "dataset --out {o}/ds --targets 3 --device cpu --class-weights 1e308 1e308 1e308 1e308 1e308",
                 "--class-weights", id="dataset-class-weights-overflow"),
    pytest.param("learn", "train --model sv --data {d}/toy.zarr --out {o}/m.pt --lr nan", "--lr", id="train-lr-nan"),
    pytest.param("learn", "train --model sv --data {d}/toy.zarr --out {o}/m.pt --lr inf", "--lr", id="train-lr-inf"),
    pytest.param("learn", "train --model sv --data {d}/toy.zarr --out {o}/m.pt --seed -3", "--seed", id="train-negative-seed"),
    pytest.param("learn", "train --model sv --data {d}/toy.zarr --out {o}/m.pt --epochs 0", "--epochs", id="train-zero-epochs"),
    pytest.param("learn", "train --model sv --data {d}/toy.zarr --out {d}/folder.pt", "is a folder", id="train-out-is-folder"),
    pytest.param("learn", f"train --model sv --data {{d}}/toy.zarr --out {{o}}/m.pt --epochs {BIG}", "7-day",
                 id="train-epochs-bound"),
    pytest.param("learn", f"train-policy --classifier {GMVATR} --features-train {GMVATR_TABLE} --features-val {GMVATR_TABLE} "
                 f"--out {{o}}/p.pt --steps {BIG}000 --device cpu", "7-day", id="train-policy-steps-bound"),
    pytest.param("learn", f"evaluate --checkpoint {SV} --data {{d}}/toy.zarr --json {{d}}/folder.json --device cpu",
                 "is a folder", id="evaluate-json-is-folder"),
    pytest.param("learn", "evaluate --checkpoint {d}/traversal/sv.json --data {d}/toy.zarr --json {o}/e.json --device cpu",
                 "weights_file", id="sidecar-traversal"),
    pytest.param("learn", "evaluate --checkpoint {d}/wrong-type/sv.json --data {d}/toy.zarr --json {o}/e.json --device cpu",
                 "weights_file", id="sidecar-wrong-type"),
    pytest.param("learn", f"export-features --checkpoint {SV} --data {{d}}/toy.zarr --out {{d}}/plain-file/f.npz --device cpu",
                 "not a folder", id="export-out-under-file"),
    pytest.param("learn", f"evaluate-policy --policy {POLICY} --features {{d}}/empty.npz --json {{o}}/p.json --device cpu",
                 "is empty", id="features-empty"),
    pytest.param("learn", f"evaluate-policy --policy {POLICY} --features {{d}}/truncated.npz --json {{o}}/p.json --device cpu",
                 "truncated", id="features-truncated"),
    pytest.param("learn", f"evaluate-policy --policy {POLICY} --features {{d}}/picture.npz --json {{o}}/p.json --device cpu",
                 "PNG", id="features-png"),
    pytest.param("learn", f"train-policy --classifier {GMVATR} --features-train {GMVATR_TABLE} --features-val {GMVATR_TABLE} "
                 "--out {o}/p.pt --lr nan --device cpu", "--lr", id="train-policy-lr-nan"),
    pytest.param("learn", f"diagnose --checkpoint {GMVATR} --data {{d}}/toy.zarr --out {{o}}/d.json --device cpu",
                 "no sonarsim dataset config", id="diagnose-toy-store"),
    pytest.param("learn", f"diagnose --checkpoint {GMVATR} --data {{d}}/toy.zarr --out {{d}}/folder.json --device cpu",
                 "is a folder", id="diagnose-out-is-folder"),
    pytest.param("learn", f"diagnose --checkpoint {GMVATR} --data {{d}}/toy.zarr --out {{o}}/d.json --draws 1",
                 "--draws", id="diagnose-one-draw"),
    pytest.param("learn", f"diagnose --checkpoint {GMVATR} --data {{d}}/toy.zarr --out {{o}}/d.json --view-count 0.5",
                 "--view-count", id="diagnose-view-count"),
    pytest.param("learn", f"diagnose --checkpoint {GMVATR} --data {{d}}/toy.zarr --out {{o}}/d.json "
                 "--summary {d}/plain-file", "--view-count", id="diagnose-no-summary"),
    pytest.param("planning", f"survey --target-count {BIG} --out {{o}}/s.json", "memory", id="survey-target-bound"),
    pytest.param("planning", "survey --seed -1 --out {o}/s.json", "--seed", id="survey-negative-seed"),
    pytest.param("planning", "survey --surveys 0 --out {o}/s.json", "--surveys", id="survey-zero-surveys"),
    pytest.param("planning", "survey --seeds 1 --surveys 1 --out {o}/s.json --plot {d}/folder.png", "--plot",
                 id="survey-plot-is-folder"),
    pytest.param("planning", "survey --seeds 1 --surveys 1 --out {d}/folder.json", "is a folder", id="survey-out-is-folder"),
    pytest.param("planning", "evaluate --seed -1 --seeds 1 --surveys 1 --out {o}/ev", "--seed", id="evaluate-negative-seed"),
    pytest.param("planning", "evaluate --seeds 1 --surveys 1 --out {d}/plain-file/ev", "not a folder",
                 id="evaluate-out-under-file"),
    pytest.param("planning", f"evaluate --target-count {BIG} --out {{o}}/ev", "memory", id="evaluate-target-bound"),
    pytest.param("planning", "evaluate --views live --live-rays-per-bin 100000 --out {o}/ev", "7-day",
                 id="evaluate-live-rays-bound"),
]


@pytest.mark.parametrize("cli, argv, words", CASES)
def test_bad_input_is_one_error_line_and_no_file(cli, argv, words, inputs, tmp_path, capsys):
    """The command exits 2 with exactly one stderr line, ``error: ...`` naming the flag or path,
    before any work: nothing appears in the output folder or beside the inputs."""
    before = sorted(p.relative_to(inputs) for p in inputs.rglob("*"))
    started = time.perf_counter()
    try:
        code = CLIS[cli](argv.format(d=inputs, o=tmp_path).split())
    except SystemExit as exit_:  # argparse's usage errors
        code = exit_.code
    elapsed_s = time.perf_counter() - started
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert code == 2, captured.err
    assert len(lines) == 1 and lines[0].startswith("error: "), captured.err
    assert words in lines[0] and "Traceback" not in captured.err
    assert list(tmp_path.iterdir()) == []
    assert sorted(p.relative_to(inputs) for p in inputs.rglob("*")) == before
    assert elapsed_s < 10.0


def test_size_limits_answer_in_under_a_second():
    """The size checks themselves (no imports, no work) answer in well under a second, with the estimate."""
    from planning.config import SurveyConfig
    from planning.limits import check_survey_size
    from sonarsim.core.errors import ProjectError
    from sonarsim.core.limits import check_dataset_job

    started = time.perf_counter()
    with pytest.raises(ProjectError, match=r"memory .* PB"):
        check_dataset_job(target_count=10**12, view_count=6, image_size=120, image_bytes=2, rays_per_pixel=16,
                          device_kind="cuda", workers=1, out=".")
    with pytest.raises(ProjectError, match="years"):
        check_dataset_job(target_count=8000, view_count=6, image_size=120, image_bytes=2, rays_per_pixel=400_000,
                          device_kind="cpu", workers=1, out=".")
    with pytest.raises(ProjectError, match="memory"):
        check_survey_size(SurveyConfig.from_preset("paper", target_count=10**12), seeds=3, surveys=100)
    assert time.perf_counter() - started < 1.0


def test_size_limits_pass_real_jobs():
    """The paper's jobs pass: 8,000 x 6 views on one GPU, 3 x 100 surveys of 16 targets; the
    estimates scale linearly (twice the targets, twice the disk and time)."""
    from planning.config import SurveyConfig
    from planning.limits import check_survey_size
    from sonarsim.core.limits import check_dataset_job, dataset_estimate

    check_dataset_job(target_count=8000, view_count=6, image_size=120, image_bytes=2, rays_per_pixel=16,
                      device_kind="cuda", workers=1, out=".")
    check_survey_size(SurveyConfig.from_preset("paper"), seeds=3, surveys=100)
    one = dataset_estimate(target_count=100, view_count=6, image_size=120, image_bytes=2, rays_per_pixel=16,
                           views_per_s_at_reference=10.0)
    two = dataset_estimate(target_count=200, view_count=6, image_size=120, image_bytes=2, rays_per_pixel=16,
                           views_per_s_at_reference=10.0)
    assert one.disk_bytes == 100 * 6 * 120 * 120 * 3 and two.disk_bytes == 2 * one.disk_bytes
    assert one.duration_s == pytest.approx(60.0) and two.duration_s == pytest.approx(2 * one.duration_s)


def test_non_finite_weights_are_never_saved(tmp_path):
    """A diverged model (NaN weights) is refused by the checkpoint writer: nothing is written."""
    import torch

    from learn.classifiers.checkpoint import load_checkpoint, save_checkpoint
    from learn.core.errors import CheckpointError

    model = load_checkpoint(SV).model
    with torch.no_grad():
        next(model.parameters()).fill_(float("nan"))
    with pytest.raises(CheckpointError, match="diverged"):
        save_checkpoint(model, tmp_path / "m.pt", provenance={})
    assert list(tmp_path.iterdir()) == []
    assert np.isnan(next(model.parameters()).detach().numpy()).all()


def test_a_diverged_policy_is_never_saved(tmp_path):
    """The V-QF writer refuses a Q-network holding infinities: nothing is written."""
    import torch

    from learn.rl.policy_checkpoint import load_policy_checkpoint, save_policy_checkpoint
    from learn.core.errors import CheckpointError

    network = load_policy_checkpoint(POLICY).network
    with torch.no_grad():
        next(network.parameters())[0] = float("inf")
    with pytest.raises(CheckpointError, match="diverged"):
        save_policy_checkpoint(network, tmp_path / "p.pt", provenance={})
    assert list(tmp_path.iterdir()) == []


def test_a_diverged_loss_stops_training():
    """A NaN or infinite loss stops training with one line naming where; a finite one passes."""
    from learn.classifiers.checkpoint import finite_loss
    from learn.core.errors import CheckpointError

    assert finite_loss(0.25, "epoch 1") == 0.25
    for value in (float("nan"), float("inf")):
        with pytest.raises(CheckpointError, match="diverged: the loss is .* at epoch 2; lower lr") as caught:
            finite_loss(value, "epoch 2")
        # the library names the field; learn's commands write it as the flag
        from learn.cli.base import LIBRARY_FLAGS
        from sonarsim.core.errors import flag_message

        assert flag_message(caught.value, LIBRARY_FLAGS).endswith("at epoch 2; lower --lr")


def test_survey_plot_into_a_read_only_folder_writes_nothing(tmp_path, monkeypatch, capsys):
    """``planning survey --plot`` into a read-only folder is refused before the surveys run: one
    line naming --plot, and no JSON written (the folder is made read-only through os.access, which
    the check asks, so the test also holds where it runs as root)."""
    import os

    import sonarsim.core.atomic as atomic
    from planning.cli import main

    read_only = tmp_path / "read-only"
    read_only.mkdir()
    real_access = os.access
    monkeypatch.setattr(atomic.os, "access", lambda path, mode: Path(path) != read_only and real_access(path, mode))
    out = tmp_path / "s.json"
    assert main(["survey", "--seeds", "1", "--surveys", "1", "--out", str(out), "--plot", str(read_only / "p.png")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --plot") and "not writable" in err[0]
    assert not out.exists() and list(read_only.iterdir()) == []
