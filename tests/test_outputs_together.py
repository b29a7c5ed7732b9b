"""Outputs of one command appear together or not at all, and a dead run's leftovers are removed by
the next: ``sonarsim swath`` (store, PNG, XTF, mosaic) and ``planning survey`` (JSON, plot)."""

from __future__ import annotations

import errno
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
BLOCK = {"class_name": "block", "dims_m": [1.2, 1.0, 0.6], "yaw_rad": 0.0, "x_m": 38.0, "y_m": 24.0}


def _swath_argv(tmp_path: Path, out: Path, *extra: str) -> list[str]:
    plan = tmp_path / "plan.json"
    plan.write_text(json.dumps({"region_m": [0, 0, 60, 60], "targets": [BLOCK], "seed": 2,
                                "lines": [{"start_xy_m": [50, 20], "end_xy_m": [50, 28]}]}))
    return ["swath", "--out", str(out), "--plan", str(plan), "--range-m", "20", "--bin-size-m", "0.1",
            "--device", "cpu", "--no-progress", *extra]


def _full_disk(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def _entries(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


@pytest.mark.parametrize("writer", ["sonarsim.survey.store.write_png", "sonarsim.survey.xtf.write_xtf",
                                    "sonarsim.survey.mosaic.write_mosaic_png"], ids=["png", "xtf", "mosaic"])
def test_swath_on_a_full_disk_leaves_no_output_and_the_rerun_works(writer, tmp_path, monkeypatch, capsys):
    """The disk fills while ``--png``, ``--xtf`` or ``--mosaic`` is written after the store: exit 2
    with one line, and none of the outputs, no empty ``xtf/`` or ``ev/`` folder and no staging are
    left (before the fix: the finished store stayed and the rerun was refused, "--out already
    exists"); the same command then succeeds."""
    from sonarsim.cli import main
    import sonarsim.survey.mosaic  # noqa: F401  (binds store.write_png at import: import it before the patch)
    import sonarsim.survey.xtf  # noqa: F401

    module, name = writer.rsplit(".", 1)
    work = tmp_path / "work"
    work.mkdir()
    before = _entries(tmp_path)
    argv = _swath_argv(work, tmp_path / "ev" / "s.zarr", "--png", str(tmp_path / "ev" / "w.png"),
                       "--xtf", str(tmp_path / "ev" / "xtf"), "--mosaic", str(tmp_path / "m.png"))
    monkeypatch.setattr(f"{module}.{name}", _full_disk)
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and "No space left" in err[0], err
    assert _entries(tmp_path) == sorted([*before, "work/plan.json"])
    monkeypatch.undo()
    assert main(argv) == 0
    assert {"ev/s.zarr/zarr.json", "ev/w.png", "ev/xtf/line_000.xtf", "m.png"} <= set(_entries(tmp_path))
    assert [p for p in _entries(tmp_path) if Path(p).name.startswith(".")] == []


@pytest.mark.parametrize("signum", [signal.SIGKILL, signal.SIGTERM], ids=["SIGKILL", "SIGTERM"])
def test_swath_killed_mid_render_leaves_debris_the_next_run_removes(signum, tmp_path):
    """``swath`` killed while it renders (its staging folder exists): no store under ``--out``; the
    next run for that ``--out`` succeeds and removes the dead run's staging folder (before the fix:
    ``.s.zarr.<random>/`` folders stayed for ever)."""
    out = tmp_path / "s.zarr"
    argv = [sys.executable, "-m", "sonarsim", *_swath_argv(tmp_path, out)]
    job = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while not any(p.name.startswith(".s.zarr.") for p in tmp_path.iterdir()) and time.monotonic() < deadline:
        assert job.poll() is None, "the job ended before it staged anything"
        time.sleep(0.02)
    job.send_signal(signum)
    assert job.wait(timeout=60) == -signum
    assert not out.exists() and any(p.name.startswith(".s.zarr.") for p in tmp_path.iterdir())
    done = subprocess.run(argv, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert (out / "zarr.json").is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_planning_survey_on_a_full_disk_at_the_plot_writes_no_json(tmp_path, monkeypatch, capsys):
    """``planning survey --out R.json --plot P.png``, the disk filling as the plot is written: exit
    2 with one line and neither file (before the fix: the JSON was written, then the plot failed)."""
    from planning.cli import main

    argv = ["survey", "--seeds", "1", "--surveys", "1", "--no-progress", "--out", str(tmp_path / "out" / "r.json"),
            "--plot", str(tmp_path / "out" / "p.png")]
    monkeypatch.setattr("planning.plot.plot_surveys", _full_disk)
    assert main(argv) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and "No space left" in err[0], err
    assert _entries(tmp_path) == []
    monkeypatch.undo()
    assert main(argv) == 0
    assert _entries(tmp_path) == ["out", "out/p.png", "out/r.json"]


# Project functions that each write one output (or one pair, all or nothing) to the path given.
OUTPUT_WRITERS = {
    "atomic_write", "atomic_write_bytes", "atomic_write_text", "atomic_write_json", "write_json", "write_png",
    "write_xtf", "write_mosaic_png", "write_reproduction", "plot_surveys", "plot_accuracy_vs_time",
    "plot_trajectories", "plot_training_curve", "plot_learning_curves", "plot_confusions", "save_checkpoint",
    "save_policy_checkpoint", "render_survey", "write_log", "write_report", "write_summary",
}
GUARDS = {"written_together", "staging_folder"}
SEVERAL_ALLOWED = {
    "sonarsim/oid/view.py:save": "one output: a PNG or an .npz, one branch each",
    "planning/evaluation/experiment.py:_stage_outputs": "writes into the staging folder its caller publishes",
    "learn/analysis/report.py:replot_training_curve": "one output: a classifier's curve or a policy's, one branch each",
    "sonarsim/oid/scenario_render.py:save_oid_views": "one output: a PNG contact sheet or an .npz, one branch each",
}


def _call_name(call) -> str | None:
    func = call.func
    return func.attr if hasattr(func, "attr") else getattr(func, "id", None)


def _writes(node, guarded: bool = False):
    """(writer name, inside a ``with written_together(...)``) of every call in ``node``, nested
    functions left out."""
    import ast

    for child in ast.iter_child_nodes(node):
        if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
            continue
        inner = guarded or (isinstance(child, ast.With) and any(
            isinstance(item.context_expr, ast.Call) and _call_name(item.context_expr) in GUARDS for item in child.items))
        if isinstance(child, ast.Call) and _call_name(child) in OUTPUT_WRITERS:
            yield _call_name(child), guarded
        yield from _writes(child, inner)


def test_no_command_writes_several_outputs_one_at_a_time():
    """The next member of the class: no function of sonarsim (but its dataset store), learn,
    planning or benchmarks calls two output writers outside ``written_together`` (or a staging
    folder), where a failure or a kill between them would leave one output new beside another old."""
    import ast

    offenders = []
    for folder in ("sonarsim", "learn", "planning", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = path.relative_to(ROOT).as_posix()
            if name.startswith(("sonarsim/dataset", "sonarsim/atomic")):
                continue
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    loose = [writer for writer, guarded in _writes(node) if not guarded]
                    if len(loose) >= 2 and f"{name}:{node.name}" not in SEVERAL_ALLOWED:
                        offenders.append(f"{name}:{node.lineno} {node.name}: {', '.join(loose)}")
    assert offenders == []


def test_the_scan_sees_a_command_that_writes_two_outputs():
    """The scan's own check: it flags the shape of the old ``swath`` command and not its fix."""
    import ast

    old = ast.parse("def cmd(a):\n    render_survey(a)\n    write_png(a)\n").body[0]
    new = ast.parse("def cmd(a):\n    with written_together(a) as (b,):\n        render_survey(b)\n"
                    "        write_png(b)\n").body[0]
    assert [g for _, g in _writes(old)] == [False, False] and [g for _, g in _writes(new)] == [True, True]


def test_learn_train_on_a_full_disk_keeps_the_old_checkpoint_and_curve(tmp_path, monkeypatch):
    """A second ``learn train`` into the same NAME.pt, the disk filling as the checkpoint is written
    (after the curve was drawn): weights, sidecar and curve are all the first run's, byte for byte,
    and no staging is left (before the fix: the new curve beside the old checkpoint)."""
    import hashlib

    from learn.core.config import AugmentConfig, ModelConfig, TrainConfig
    from learn.classifiers.train import train
    from sonarsim.core.errors import OutputError
    from test_learn_data import make_toy_store
    from test_learn_models import TINY_ENCODER

    store = make_toy_store(tmp_path / "toy.zarr", target_count=12)
    out = tmp_path / "run" / "gmvatr.pt"

    def config(seed: int) -> TrainConfig:
        return TrainConfig(data_path=str(store), out_path=str(out), model=ModelConfig(kind="gmvatr", encoder=TINY_ENCODER),
                           augment=AugmentConfig(), epochs=1, batch_size=8, seed=seed, device="cpu", progress=False)

    train(config(3))
    names = ("gmvatr.pt", "gmvatr.json", "gmvatr.train-curve.png")
    before = {name: hashlib.sha256((out.parent / name).read_bytes()).hexdigest() for name in names}
    monkeypatch.setattr("learn.classifiers.train.save_checkpoint", _full_disk)
    with pytest.raises(OutputError, match="No space left"):
        train(config(4))
    assert {name: hashlib.sha256((out.parent / name).read_bytes()).hexdigest() for name in names} == before
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".")] == []
