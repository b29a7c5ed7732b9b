"""A command's outputs appear whole: killed (SIGKILL, nothing runs) between two renames, a reader
sees the old set or the new set, never a mix, and the next run removes a dead run's staging."""

from __future__ import annotations

import hashlib
import shutil
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from sonarsim.core.shipped import assets_dir

ROOT = Path(__file__).resolve().parent.parent
SV = assets_dir() / "classifiers" / "sv.pt"
VQF = assets_dir() / "policies" / "vqf-gmvatr-avg.pt"

KILLER = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path

    folder, name = Path(sys.argv[1]).resolve(), sys.argv[2]
    real = os.replace

    def replace(source, target, *args, **kwargs):
        target = Path(target).resolve()
        into_place = name != "*staging*" and target.parent == folder and target.name == name
        staging = name == "*staging*" and any(p.name.startswith(".evaluate") for p in target.parents)
        if into_place or staging:
            os.kill(os.getpid(), signal.SIGKILL)  # as a power cut: no finally, no clean-up
        return real(source, target, *args, **kwargs)

    os.replace = replace
""")


def _killed(folder: Path, name: str, code: str, *args: str) -> None:
    """Run ``code`` (``sys.argv[3:]``: ``args``) in a child whose ``os.replace`` kills it (SIGKILL) as
    it renames ``name`` into ``folder`` (``*staging*``: as it writes into a staging folder)."""
    job = subprocess.run([sys.executable, "-c", KILLER + textwrap.dedent(code), str(folder), name, *args], cwd=ROOT,
                         capture_output=True, text=True, timeout=600)
    assert job.returncode == -signal.SIGKILL, job.stderr[-2000:]


def _files(folder: Path) -> list[str]:
    return sorted(p.relative_to(folder).as_posix() for p in folder.rglob("*"))


SAVE_CLASSIFIER = """
    from learn.classifiers.checkpoint import load_checkpoint, save_checkpoint
    save_checkpoint(load_checkpoint(sys.argv[3]).model, folder / "m.pt", provenance={"run": "new"})
"""
SAVE_POLICY = """
    from learn.rl.policy_checkpoint import load_policy_checkpoint, save_policy_checkpoint
    save_policy_checkpoint(load_policy_checkpoint(sys.argv[3]).network, folder / "m.pt", provenance={"run": "new"})
"""


@pytest.mark.parametrize("kind", ["classifier", "policy"])
@pytest.mark.parametrize("kill_at", ["m.pt", "m.json"], ids=["before-weights", "between-weights-and-sidecar"])
def test_a_checkpoint_killed_between_its_renames_loads_as_one_pair(kind, kill_at, tmp_path):
    """A checkpoint saved over an old one, the process killed as the weights (or then the sidecar)
    are renamed into place: the next load gives a verified pair, the new one once its weights were
    in place (before the fix: new weights beside the old sidecar, refused, both checkpoints lost),
    and no staged file or journal is left."""
    from learn.classifiers.checkpoint import load_checkpoint, save_checkpoint
    from learn.rl.policy_checkpoint import load_policy_checkpoint, save_policy_checkpoint

    source, load, save, code = ((SV, load_checkpoint, save_checkpoint, SAVE_CLASSIFIER) if kind == "classifier" else
                                (VQF, load_policy_checkpoint, save_policy_checkpoint, SAVE_POLICY))
    model = load(source)[0]
    save(model, tmp_path / "m.pt", provenance={"run": "old"})
    _killed(tmp_path, kill_at, code, str(source))
    loaded = load(tmp_path / "m.pt")  # verifies the weights' sha256 against the sidecar
    assert loaded.sidecar["run"] == ("new" if kill_at == "m.json" else loaded.sidecar["run"])
    assert loaded.sidecar["run"] in ("old", "new")
    assert _files(tmp_path) == ["m.json", "m.pt"]


EVALUATE = ["evaluate", "--seeds", "1", "--surveys", "1", "--methods", "sv-or+exh,single-pass", "--no-plots",
            "--no-progress"]
RUN_EVALUATE = """
    from planning.cli import main
    main(sys.argv[3:])
"""
TABLES = ("table1.md", "table2.md", "table1.csv", "table2.csv")


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory) -> tuple[Path, Path]:
    """(results folder of a seed-1 run, results folder of a seed-7 run), each made whole."""
    from planning.cli import main

    first, second = tmp_path_factory.mktemp("first"), tmp_path_factory.mktemp("second")
    assert main([*EVALUATE, "--out", str(first)]) == 0
    assert main([*EVALUATE, "--seed", "7", "--out", str(second)]) == 0
    assert (first / "table1.md").read_text() != (second / "table1.md").read_text()  # the runs can be told apart
    return first, second


def _digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def test_planning_evaluate_killed_at_a_rename_never_mixes_two_runs(two_runs, tmp_path):
    """``planning evaluate --seed 7`` over a seed-1 results folder, killed as it renames Table II
    into place (Table I already renamed): a reader of the folder (``REPRODUCTION.md``'s
    ``find_records``) finds every table and the JSON of the seed-7 run (before the fix: Table I of
    seed 7 beside Table II and ``evaluation.json`` of seed 1), and no staging or journal is left."""
    import json

    from planning.evaluation.reproduction import find_records

    first, second = two_runs
    out = tmp_path / "results"
    shutil.copytree(first, out)
    _killed(out, "table2.md", RUN_EVALUATE, *EVALUATE, "--seed", "7", "--out", str(out))
    assert [record["seeds"] for _, record in find_records(out)] == [json.loads((second / "evaluation.json")
                                                                                .read_text())["seeds"]]
    assert {name: _digest(out / name) for name in TABLES} == {name: _digest(second / name) for name in TABLES}
    assert _files(out) == _files(first)


def test_planning_evaluate_removes_a_dead_runs_staging(two_runs, tmp_path):
    """A run killed while it stages its files leaves the folder as it was; the next run removes the
    staging folder the dead one left (before the fix: ``.evaluate-*`` folders piled up)."""
    from planning.cli import main

    first, _ = two_runs
    out = tmp_path / "results"
    shutil.copytree(first, out)
    _killed(out, "*staging*", RUN_EVALUATE, *EVALUATE, "--seed", "7", "--out", str(out))
    assert {name: _digest(out / name) for name in TABLES} == {name: _digest(first / name) for name in TABLES}
    assert main([*EVALUATE, "--out", str(out)]) == 0
    assert [p.name for p in out.iterdir() if p.name.startswith(".")] == []


def test_a_planted_journal_moves_nothing_but_staged_outputs(tmp_path):
    """A journal placed beside a checkpoint by someone else, naming a rename of a file that is no
    staged output (here: a file of another folder over the weights) and the removal of a folder: the
    load refuses it with one line naming the journal, and no file moves or disappears."""
    import json

    from learn.classifiers.checkpoint import load_checkpoint, save_checkpoint
    from sonarsim.core.errors import OutputError

    save_checkpoint(load_checkpoint(SV).model, tmp_path / "m" / "m.pt", provenance={"run": "old"})
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "secret.txt").write_text("keep")
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    for record in ({"moves": [["../other/secret.txt", "m.pt"]], "remove": []},
                   {"moves": [], "remove": ["../other"]}):
        journal = tmp_path / "m" / ".publish-0123456789abcdef.json"
        journal.write_text(json.dumps({"format": "sonarsim.atomic.publish/1", **record}))
        with pytest.raises(OutputError, match="is not a staged output"):
            load_checkpoint(tmp_path / "m" / "m.pt")
        journal.unlink()
        assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before
