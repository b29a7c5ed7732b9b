"""Nothing runs that the user did not ask for: files a user hands us are read without running code
(a hostile resume pickle is refused, its payload never runs), and stores are read only when they
hold folders and regular files (a symlinked ``images/``, an extra symlinked folder, a chunk file
that points out of the store: each refused in one line). Source scans keep every future load and
store opening on the same rules."""

from __future__ import annotations

import ast
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("sonarsim", "learn", "planning", "scripts", "benchmarks")
"""Our Python source folders (the tests build hostile inputs on purpose and are not scanned)."""


def source_files() -> list[Path]:
    return sorted(p for folder in PACKAGES for p in (REPO / folder).rglob("*.py"))


def error_lines(stderr: str) -> list[str]:
    """stderr without blank lines and the CUDA driver notice of a machine without a GPU."""
    return [line for line in stderr.splitlines() if line.strip() and "CUDA driver" not in line]


def run_module(module: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=600, env=env)


# ---------------------------------------------------------------------------------------------
# Code-free loads
# ---------------------------------------------------------------------------------------------

class _WritesMarker:
    """Pickles to a call of ``pathlib.Path.touch`` on a marker file: what a hostile file would do."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_hostile_resume_file_is_refused_and_never_run(tmp_path):
    """A ``NAME.resume.pt`` whose pickle would create a file when unpickled, placed beside the
    output: ``learn train --resume`` answers one ``error:`` line (exit 2) and the marker file is
    never made."""
    import torch

    sys.path.insert(0, str(REPO / "tests"))
    from test_learn_data import make_toy_store

    store = make_toy_store(tmp_path / "toy.zarr", target_count=10)
    marker = tmp_path / "ran.marker"
    torch.save({"format": "learn.classifiers.train-resume/2", "payload": _WritesMarker(marker)}, tmp_path / "sv.resume.pt")
    done = run_module("learn", "train", "--model", "sv", "--data", str(store), "--out", str(tmp_path / "sv.pt"),
                      "--epochs", "1", "--batch-size", "4", "--encoder-widths", "4,8,8,8", "--encoder-blocks",
                      "1,1,1,1", "--device", "cpu", "--no-progress", "--resume", cwd=tmp_path)
    lines = error_lines(done.stderr)
    assert not marker.exists(), "the resume file's pickle ran"
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert "sv.resume.pt" in lines[0] and "cannot be read" in lines[0]
    assert not (tmp_path / "sv.pt").exists()


def _call_name(node: ast.Call) -> str:
    """``torch.load`` for ``torch.load(...)``, ``load`` for ``load(...)``, ``?.eval`` for
    ``build().eval()`` (a method of a computed value)."""
    func = node.func
    parts = []
    while isinstance(func, ast.Attribute):
        parts.append(func.attr)
        func = func.value
    parts.append(func.id if isinstance(func, ast.Name) else "?")
    return ".".join(reversed(parts))


def _keyword(node: ast.Call, name: str):
    """The constant value of keyword ``name`` (``...`` when absent, None when not a constant)."""
    for keyword in node.keywords:
        if keyword.arg == name:
            return keyword.value.value if isinstance(keyword.value, ast.Constant) else None
    return ...


UNPICKLERS = frozenset({"pickle", "cPickle", "_pickle", "dill", "cloudpickle", "marshal", "shelve", "joblib"})
"""Modules whose loaders run code stored in their input; ours import none of them."""


def code_running_loads(tree: ast.AST) -> list[tuple[int, str]]:
    """Every call in ``tree`` that can run code hidden in its input: (line, why)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import | ast.ImportFrom):
            modules = [a.name for a in node.names] if isinstance(node, ast.Import) else [node.module or ""]
            found.extend((node.lineno, f"import {m}") for m in modules if m.split(".")[0] in UNPICKLERS)
        if not isinstance(node, ast.Call):
            continue
        name = _call_name(node)
        if name in ("eval", "exec", "builtins.eval", "builtins.exec"):
            literal = len(node.args) == 1 and isinstance(node.args[0], ast.Constant) and not node.keywords
            if not literal:  # a string literal written in our source runs no input
                found.append((node.lineno, f"{name}()"))
        elif name in ("pickle.load", "pickle.loads", "cPickle.load", "dill.load", "joblib.load", "marshal.load",
                      "marshal.loads", "pickle.Unpickler", "shelve.open", "pd.read_pickle", "pandas.read_pickle"):
            found.append((node.lineno, name))
        elif name == "torch.load" and _keyword(node, "weights_only") is not True:
            found.append((node.lineno, "torch.load without weights_only=True"))
        elif _keyword(node, "allow_pickle") is True:
            found.append((node.lineno, "allow_pickle=True"))
        elif name in ("np.load", "numpy.load") and _keyword(node, "allow_pickle") is not False:
            found.append((node.lineno, "np.load without allow_pickle=False"))
        elif name in ("yaml.load", "yaml.load_all", "yaml.unsafe_load", "yaml.full_load"):
            loader = next((k.value for k in node.keywords if k.arg == "Loader"), None)
            safe = isinstance(loader, ast.Attribute | ast.Name) and "Safe" in ast.unparse(loader)
            if not safe:
                found.append((node.lineno, f"{name} without SafeLoader"))
        for keyword in node.keywords:
            if keyword.arg == "weights_only" and isinstance(keyword.value, ast.Constant) and keyword.value.value is False:
                found.append((node.lineno, "weights_only=False"))
    return found


@pytest.mark.parametrize("snippet, words", [
    pytest.param("torch.load(p, weights_only=False)", "weights_only", id="weights-only-false"),
    pytest.param("torch.load(p)", "weights_only=True", id="torch-load-default"),
    pytest.param("np.load(p, allow_pickle=True)", "allow_pickle=True", id="allow-pickle"),
    pytest.param("np.lib.format.read_array(f, allow_pickle=True)", "allow_pickle=True", id="read-array-pickle"),
    pytest.param("np.load(p)", "allow_pickle=False", id="np-load-default"),
    pytest.param("pickle.load(f)", "pickle.load", id="pickle"),
    pytest.param("from pickle import load", "import pickle", id="pickle-import"),
    pytest.param("import dill", "import dill", id="dill-import"),
    pytest.param("yaml.load(text)", "SafeLoader", id="yaml"),
    pytest.param("yaml.load(text, Loader=yaml.Loader)", "SafeLoader", id="yaml-full-loader"),
    pytest.param("eval(text)", "eval", id="eval"),
    pytest.param("exec(text)", "exec", id="exec"),
])
def test_load_scan_catches_each_kind(snippet, words):
    """The scan below is not blind: each code-running load is found in a one-line program."""
    found = code_running_loads(ast.parse(snippet))
    assert found and words in found[0][1], found


@pytest.mark.parametrize("snippet", ["torch.load(p, map_location='cpu', weights_only=True)",
                                     "np.load(p, allow_pickle=False)", "yaml.load(t, Loader=yaml.SafeLoader)",
                                     "model.eval()", "build(c).eval()", "json.loads(t)"])
def test_load_scan_passes_safe_loads(snippet):
    """Safe loads (and methods that share a name, such as ``model.eval()``) are not flagged."""
    assert code_running_loads(ast.parse(snippet)) == []


def test_no_code_running_loads_in_the_source():
    """No file of ours loads anything in a way that can run code stored in it: no
    ``weights_only=False``, no ``torch.load`` without ``weights_only=True``, no
    ``allow_pickle=True`` (nor ``np.load`` without ``allow_pickle=False``), no pickle, no
    ``yaml.load`` without SafeLoader, no ``eval``/``exec``."""
    problems = [f"{path.relative_to(REPO)}:{line}: {why}" for path in source_files()
                for line, why in code_running_loads(ast.parse(path.read_text(encoding="utf-8")))]
    assert problems == [], "\n".join(problems)


# ---------------------------------------------------------------------------------------------
# Links inside stores
# ---------------------------------------------------------------------------------------------

STORE_HELPER = Path("sonarsim/dataset/zarr_v3.py")
"""The one module that opens Zarr stores (``open_v3_group``, ``memory_group``)."""
ZARR_OPENERS = frozenset({"open", "open_group", "open_array", "open_consolidated", "open_like", "group", "array",
                          "create", "create_array", "create_group", "create_hierarchy", "load", "save",
                          "save_array", "save_group", "from_array", "LocalStore", "FsspecStore", "ZipStore",
                          "DirectoryStore"})
"""Names in ``zarr`` (and ``zarr.storage``) that open, create or read a store."""


def zarr_store_opens(tree: ast.AST) -> list[tuple[int, str]]:
    """Every use in ``tree`` of a zarr function or store class that opens a store: (line, name)."""
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "zarr":
            found.extend((node.lineno, f"from {node.module} import {a.name}") for a in node.names
                         if a.name in ZARR_OPENERS or a.name == "*")
        elif isinstance(node, ast.Attribute) and node.attr in ZARR_OPENERS:
            base = ast.unparse(node.value)
            if base in ("zarr", "zarr.storage", "zarr.api.synchronous"):
                found.append((node.lineno, f"{base}.{node.attr}"))
    return found


@pytest.mark.parametrize("snippet", ["zarr.open_group(p, mode='r')", "zarr.open(p)", "g = zarr.open_array(p)",
                                     "from zarr import open_group", "zarr.storage.LocalStore(p)",
                                     "from zarr.storage import LocalStore"])
def test_store_scan_catches_each_kind(snippet):
    """The scan below finds each way of opening a store without the helper."""
    assert zarr_store_opens(ast.parse(snippet)), snippet


def test_every_store_is_opened_through_the_helper():
    """Only ``sonarsim/dataset/zarr_v3.py`` opens Zarr stores; everything else goes through its
    ``open_v3_group`` (which refuses links, unsafe codecs and Zarr v2) or ``memory_group``."""
    problems = [f"{path.relative_to(REPO)}:{line}: {name}" for path in source_files()
                if path.relative_to(REPO) != STORE_HELPER
                for line, name in zarr_store_opens(ast.parse(path.read_text(encoding="utf-8")))]
    assert problems == [], "\n".join(problems)
    helper = (REPO / STORE_HELPER).read_text(encoding="utf-8")
    assert "check_store_files(path)" in helper and zarr_store_opens(ast.parse(helper))


@pytest.fixture(scope="module")
def good_store(tmp_path_factory, cpu_kernels) -> Path:
    """A tiny dataset store (4 targets x 2 views, 2 targets per shard file)."""
    from sonarsim import generate_dataset

    path = tmp_path_factory.mktemp("links") / "ds"
    generate_dataset(_dataset_config(), path, device="cpu", shard_targets=2)
    return path


def _dataset_config():
    from sonarsim import SonarConfig
    from sonarsim import DatasetConfig
    from sonarsim.world.scene import DIFFICULTIES

    return DatasetConfig(target_count=4, view_count=2, seed=6, sonar=SonarConfig(rays_per_bin=1, along_track_rays=1),
                         scene=DIFFICULTIES["calibrated"].scene)


DATASET_FLAGS = ["--targets", "4", "--views", "2", "--seed", "6", "--difficulty", "calibrated", "--rays-per-bin", "1",
                 "--along-track-rays", "1", "--device", "cpu"]
"""The command line of ``_dataset_config()``."""


@pytest.fixture
def store(good_store, tmp_path) -> Path:
    """A private copy of the good store, free to damage."""
    path = tmp_path / "ds"
    shutil.copytree(good_store, path)
    return path


def snapshot(path: Path) -> dict[str, bytes]:
    """Every regular file's bytes, links not followed."""
    return {f.relative_to(path).as_posix(): f.read_bytes() for f in sorted(path.rglob("*"))
            if f.is_file() and not f.is_symlink()}


def link_images_folder(store: Path, outside: Path) -> None:
    """``images/`` moved out of the store and linked back in."""
    shutil.move(store / "images", outside)
    (store / "images").symlink_to(outside, target_is_directory=True)


def link_extra_folder(store: Path, outside: Path) -> None:
    """An extra folder in the store that is a link to a folder elsewhere."""
    outside.mkdir()
    (outside / "notes.txt").write_text("kept elsewhere")
    (store / "notes").symlink_to(outside, target_is_directory=True)


def link_chunk_file(store: Path, outside: Path) -> None:
    """One shard file of ``images`` replaced by a link to a copy outside the store."""
    chunk = next(p for p in sorted((store / "images").rglob("*")) if p.is_file() and p.name != "zarr.json")
    shutil.copy(chunk, outside)
    chunk.unlink()
    chunk.symlink_to(outside)


LINKS = {"images-folder": (link_images_folder, "ds/images is a symbolic link"),
         "extra-folder": (link_extra_folder, "ds/notes is a symbolic link"),
         "chunk-file": (link_chunk_file, "is a symbolic link")}


@pytest.mark.parametrize("case", list(LINKS))
def test_dataset_rerun_refuses_links_in_the_store(store, tmp_path, case):
    """``sonarsim dataset`` on a store holding a link: one ``error:`` line naming it, exit 2, and
    no file of the store (nor what the link points to) changed."""
    make, words = LINKS[case]
    make(store, tmp_path / "outside")
    before, outside = snapshot(store), snapshot(tmp_path)
    done = run_module("sonarsim", "dataset", "--out", str(store), *DATASET_FLAGS, cwd=tmp_path)
    lines = error_lines(done.stderr)
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert words in lines[0] and "a store holds no links" in lines[0], lines[0]
    assert snapshot(store) == before and snapshot(tmp_path) == outside


@pytest.mark.parametrize("case", list(LINKS))
def test_verify_refuses_links_in_the_store(store, tmp_path, case):
    """``sonarsim verify`` on a store holding a link: exit 1 (problems found), one ``FAILED:`` line
    naming the link (the store is not opened), and nothing else is read."""
    make, words = LINKS[case]
    make(store, tmp_path / "outside")
    done = run_module("sonarsim", "verify", str(store), "--samples", "0", "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 1, done.stdout + done.stderr
    failed = [line for line in done.stdout.splitlines() if "FAIL" in line]
    assert len(failed) == 1 and failed[0].startswith("FAILED: ") and "is a symbolic link" in failed[0], done.stdout
    assert words in failed[0], done.stdout
    assert error_lines(done.stderr) == [], done.stderr


def _pickle_codec_folder(images: Path, outside: Path) -> None:
    """A copy of ``images/`` whose zarr.json names numcodecs' pickle codec."""
    shutil.copytree(images, outside)
    meta = json.loads((outside / "zarr.json").read_text())
    meta["codecs"].append({"name": "numcodecs.pickle"})
    (outside / "zarr.json").write_text(json.dumps(meta))


@pytest.fixture(scope="module")
def toy_checkpoint(tmp_path_factory):
    """A toy store and a one-epoch sv checkpoint trained on it through the CLI."""
    sys.path.insert(0, str(REPO / "tests"))
    from test_learn_data import make_toy_store

    from learn.cli.main import main

    root = tmp_path_factory.mktemp("evaluate")
    store = make_toy_store(root / "toy.zarr", target_count=10)
    assert main(["train", "--model", "sv", "--data", str(store), "--out", str(root / "sv.pt"), "--epochs", "1",
                 "--batch-size", "4", "--encoder-widths", "4,8,8,8", "--encoder-blocks", "1,1,1,1", "--device", "cpu",
                 "--no-progress"]) == 0
    return store, root / "sv.pt"


def test_learn_evaluate_refuses_a_symlinked_images_folder(toy_checkpoint, tmp_path):
    """``images/`` a link to a folder whose zarr.json names the pickle codec (the codec check used
    to skip linked folders): ``learn evaluate`` answers one ``error:`` line naming the link, exit 2,
    and writes nothing."""
    good, checkpoint = toy_checkpoint
    store = tmp_path / "toy.zarr"
    shutil.copytree(good, store)
    _pickle_codec_folder(store / "images", tmp_path / "hostile-images")
    shutil.rmtree(store / "images")
    (store / "images").symlink_to(tmp_path / "hostile-images", target_is_directory=True)
    out = tmp_path / "eval.json"
    done = run_module("learn", "evaluate", "--checkpoint", str(checkpoint), "--data", str(store), "--json", str(out),
                      "--device", "cpu", "--no-progress", cwd=tmp_path)
    lines = error_lines(done.stderr)
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: "), done.stderr
    assert "toy.zarr/images is a symbolic link" in lines[0], lines[0]
    assert not out.exists()


def test_store_may_be_reached_through_a_linked_root(good_store, tmp_path):
    """The root itself may be a link (where a user keeps a store is the user's choice): a linked
    store verifies like the store."""
    from sonarsim.dataset.verify import verify_dataset

    link = tmp_path / "linked.zarr"
    link.symlink_to(good_store, target_is_directory=True)
    assert verify_dataset(link, samples=0).ok


def test_survey_store_with_a_link_is_refused(tmp_path):
    """A survey store (``sonarsim swath``'s) whose line group is a link out of the store: opening
    it is refused in one line naming the link."""
    from sonarsim.dataset.zarr_v3 import open_v3_group
    from sonarsim.core.errors import DatasetError
    from sonarsim.survey.schema import FORMAT_VERSION
    from sonarsim.survey.store import FORMAT, open_survey

    store = tmp_path / "survey.zarr"
    group = open_v3_group(store, mode="w")
    group.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION, "complete": True})
    group.create_group("targets")
    outside = open_v3_group(tmp_path / "elsewhere", mode="w")
    outside.attrs["made"] = "outside the store"
    assert open_survey(store).attrs["format"] == FORMAT
    (store / "line_000").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    with pytest.raises(DatasetError) as info:
        open_survey(store)
    assert "survey.zarr/line_000 is a symbolic link" in str(info.value) and "\n" not in str(info.value)


def test_special_files_in_a_store_are_refused(tmp_path):
    """A FIFO where a chunk file should be (reading it would hang): refused by the walk, which
    opens nothing, in one line naming it."""
    from sonarsim.dataset.zarr_v3 import check_store_files
    from sonarsim.core.errors import DatasetError

    (tmp_path / "ds" / "images" / "c").mkdir(parents=True)
    (tmp_path / "ds" / "zarr.json").write_text("{}")
    check_store_files(tmp_path / "ds")
    os.mkfifo(tmp_path / "ds" / "images" / "c" / "0")
    with pytest.raises(DatasetError, match=r"ds/images/c/0 is not a regular file or folder"):
        check_store_files(tmp_path / "ds")
