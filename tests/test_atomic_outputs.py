"""Every output goes through ``sonarsim.core.atomic``: a write that fails midway (a full disk) leaves the
old file intact, no temporary file behind, and one ``error:`` line with exit status 2."""

from __future__ import annotations

import errno
import hashlib
import re
from pathlib import Path

import numpy as np
import pytest

from sonarsim.core.shipped import assets_dir

ROOT = Path(__file__).resolve().parent.parent
SV = str(assets_dir() / "classifiers" / "sv.pt")


def _disk_full_after(fraction: float, write):
    """A writer that writes ``fraction`` of what ``write`` would, then fails as a full disk does."""

    def failing(target, *args, **kwargs):
        write(target, *args, **kwargs)
        path = Path(target)
        data = path.read_bytes()
        path.write_bytes(data[: int(len(data) * fraction)])
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    return failing


def _digest(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> Path:
    from test_learn_data import make_toy_store

    return make_toy_store(tmp_path_factory.mktemp("atomic") / "toy.zarr", target_count=5)


def _one_error_line(capsys) -> str:
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip() and "%|" not in line]
    assert len(err) == 1 and err[0].startswith("error: ") and "No space left" in err[0], err
    return err[0]


def test_export_features_on_a_full_disk_keeps_the_old_table(store, tmp_path, monkeypatch, capsys):
    """``learn export-features --out F.npz`` over an existing table, the disk filling mid-write:
    F.npz is byte-identical to before (still a readable table), and no temporary file is left."""
    from learn.cli.main import main
    from learn.classifiers.export_features import load_feature_table

    out = tmp_path / "f.npz"
    argv = ["export-features", "--checkpoint", SV, "--data", str(store), "--split", "all", "--out", str(out),
            "--device", "cpu", "--no-progress"]
    assert main(argv) == 0
    before = out.read_bytes()
    monkeypatch.setattr(np, "savez_compressed", _disk_full_after(0.5, np.savez_compressed))
    assert main([*argv, "--no-features"]) == 2
    _one_error_line(capsys)
    assert out.read_bytes() == before and load_feature_table(out)["features"].shape[:2] == (5, 6)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.npz"]


def test_evaluate_json_on_a_full_disk_keeps_the_old_file(store, tmp_path, monkeypatch, capsys):
    """``learn evaluate --json F.json`` over an existing result, the disk filling mid-write: the
    old JSON is intact and parses; no temporary file is left."""
    import json

    from learn.cli.main import main

    out = tmp_path / "e.json"
    out.write_text(json.dumps({"old": True}) + "\n")
    monkeypatch.setattr(Path, "write_text", _disk_full_after(0.3, Path.write_text))
    assert main(["evaluate", "--checkpoint", SV, "--data", str(store), "--split", "all", "--views", "1",
                 "--json", str(out), "--device", "cpu", "--no-progress"]) == 2
    _one_error_line(capsys)
    assert json.loads(out.read_text()) == {"old": True}
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e.json"]


def test_planning_evaluate_on_a_full_disk_leaves_the_results_folder_as_it_was(tmp_path, monkeypatch, capsys):
    """A second ``planning evaluate`` into a results folder, the disk filling at its third file:
    every file of the folder is byte-identical to the first run's (no mix of two runs), and no
    staging folder is left behind."""
    from planning.cli import main

    argv = ["evaluate", "--seeds", "1", "--surveys", "1", "--methods", "sv-or+exh,single-pass", "--no-plots",
            "--no-progress", "--out", str(tmp_path)]
    assert main(argv) == 0
    before = _digest(tmp_path)
    assert {"table1.md", "table1.csv", "evaluation.json", "REPRODUCTION.md"} <= set(before)
    import sonarsim.core.atomic as atomic

    calls = []
    real = Path.write_text

    def fill_up(path, *args, **kwargs):
        calls.append(path)
        return (_disk_full_after(0.5, real) if len(calls) == 3 else real)(path, *args, **kwargs)

    monkeypatch.setattr(atomic.Path, "write_text", fill_up)
    assert main([*argv, "--seed", "7"]) == 2
    _one_error_line(capsys)
    assert _digest(tmp_path) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(before)


# Direct writes that are not outputs, or that write a temporary file inside sonarsim.core.atomic.
ALLOWED = {
    "sonarsim/core/atomic.py": "the one atomic writer",
    "benchmarks/difficulty_sweep.py": "a subprocess's live log (stdout=log.open('w')), appended as it runs",
    "benchmarks/classifier_group.py": "the training subprocesses' live logs, written as they run",
    "sonarsim/survey/xtf.py": "writes the temporary file that atomic_write hands it (a nested writer, then the rename)",
    "planning/evaluation/assets.py": "compact_npz writes the members of the temporary zip that atomic_write hands it",
}
DIRECT_WRITE = re.compile(r"open\([^)]*['\"][wa]b?['\"]|\.write_text\(|\.write_bytes\(|np\.savez|\.savefig\(|"
                          r"torch\.save\(|\.to_csv\(|os\.replace\(|\.rename\(")
THROUGH_ATOMIC = re.compile(r"atomic_write\(|lambda tmp:|torch\.save\(.*, buffer\)|savez_compressed\(\s*buffer|"
                            r"savefig\(\s*buffer")


def test_no_output_is_written_in_place():
    """No module of sonarsim (but its dataset store), learn, planning or benchmarks writes an output
    file directly: every write goes through sonarsim.core.atomic (a temporary file, then a rename)."""
    offenders = []
    for folder in ("sonarsim", "learn", "planning", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            name = path.relative_to(ROOT).as_posix()
            if name in ALLOWED or name.startswith(("sonarsim/dataset", "sonarsim/verify")):
                continue
            lines = path.read_text().splitlines()
            for number, line in enumerate(lines, 1):
                code = line.split("#")[0]
                call = code + " ".join(lines[number:number + 1]).strip()  # a call whose arguments wrap
                if DIRECT_WRITE.search(code) and not THROUGH_ATOMIC.search(call):
                    offenders.append(f"{name}:{number}: {line.strip()}")
    assert offenders == []


def test_a_checkpoint_and_its_sidecar_change_together(tmp_path, monkeypatch):
    """Saving a checkpoint over an old one, the disk filling while the sidecar is written: both old
    files are intact (never new weights beside an old sidecar), and nothing else is left."""
    import os

    import sonarsim.core.atomic as atomic
    from learn.classifiers.checkpoint import load_checkpoint, save_checkpoint
    from sonarsim.core.errors import OutputError

    model = load_checkpoint(SV).model
    out = tmp_path / "m.pt"
    save_checkpoint(model, out, provenance={"run": "old"})
    before = _digest(tmp_path)
    calls, real_fsync = [], os.fsync

    def fsync(fd):
        calls.append(fd)
        if len(calls) == 2:  # the sidecar, after the weights
            raise OSError(errno.ENOSPC, "No space left on device")
        real_fsync(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    with pytest.raises(OutputError, match="No space left"):
        save_checkpoint(model, out, provenance={"run": "new"})
    monkeypatch.undo()
    assert _digest(tmp_path) == before and len(calls) == 2
    assert load_checkpoint(out).sidecar["run"] == "old"


def test_settle_background_writes_waits_for_zarrs_tasks_in_flight(tmp_path):
    """A write zarr still runs on its I/O loop (the caller stopped waiting, as a Ctrl-C does) has
    landed once settle_background_writes returns, so the folder can be removed after it; with the
    loop idle it returns at once."""
    import asyncio
    import time

    import zarr.core.sync as zsync
    from sonarsim.core.atomic import settle_background_writes

    landed = tmp_path / "landed"

    async def late_write():
        await asyncio.sleep(0.5)
        landed.write_text("x")

    asyncio.run_coroutine_threadsafe(late_write(), zsync._get_loop())  # nobody waits for it
    assert not landed.exists()
    settle_background_writes(timeout_s=5.0)
    assert landed.exists()
    start = time.monotonic()
    settle_background_writes(timeout_s=5.0)
    assert time.monotonic() - start < 1.0
