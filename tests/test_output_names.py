"""Long file names: any name the file system allows is written (temporary names are short and do
not grow with the final name), and a name it does not allow, the command's own or that of a file
it writes beside it, is refused in one line before the work starts."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from sonarsim.core.atomic import TEMP_PREFIX, atomic_write, atomic_write_bytes, check_name_lengths, check_output_path
from sonarsim.core.errors import OutputError

REPO = Path(__file__).resolve().parents[1]


def name_max(folder: Path) -> int:
    return os.pathconf(folder, "PC_NAME_MAX")


def long_name(length: int, ending: str) -> str:
    """A name of ``length`` bytes ending in ``ending``."""
    return "n" * (length - len(ending)) + ending


def run_module(module: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run([sys.executable, "-m", module, *args], cwd=cwd, capture_output=True, text=True, timeout=600,
                          env=env)


def error_lines(stderr: str) -> list[str]:
    return [line for line in stderr.splitlines() if line.strip() and "CUDA driver" not in line]


@pytest.mark.parametrize("length", [242, 250, 255])
def test_atomic_write_takes_every_legal_name(tmp_path, length):
    """A file whose name is as long as the file system allows is written, and no temporary file
    is left; the temporary name does not hold the final one."""
    assert name_max(tmp_path) == 255
    out = tmp_path / long_name(length, ".json")
    seen = []

    def write(tmp: str) -> None:
        seen.append(Path(tmp).name)
        Path(tmp).write_text("{}\n")

    atomic_write(out, write)
    assert out.read_text() == "{}\n" and sorted(p.name for p in tmp_path.iterdir()) == [out.name]
    assert seen[0].startswith(TEMP_PREFIX) and len(seen[0]) <= 20, seen


def test_name_past_the_limit_is_refused_before_any_write(tmp_path):
    """256 bytes: check_output_path refuses it, naming the length and the limit, and nothing is made."""
    out = tmp_path / long_name(256, ".png")
    with pytest.raises(OutputError) as info:
        check_output_path(out, what="--out")
    message = str(info.value)
    assert "256 bytes" in message and "at most 255" in message and "\n" not in message, message
    with pytest.raises(OutputError):
        atomic_write_bytes(out, b"x")
    assert list(tmp_path.iterdir()) == []


def test_folder_still_to_be_made_is_checked(tmp_path):
    """A folder on the path that does not exist yet, with a name too long, is refused too."""
    out = tmp_path / long_name(300, "") / "table.csv"
    with pytest.raises(OutputError, match="300 bytes"):
        check_output_path(out, what="--out")


def test_companion_names_are_checked(tmp_path):
    """``NAME.pt`` fits, ``NAME.train-curve.png`` beside it does not: refused before any work."""
    out = tmp_path / long_name(250, ".pt")
    check_output_path(out, what="--out")
    with pytest.raises(OutputError, match="train-curve.png"):
        check_output_path(out, what="--out", companions=(".json", ".train-curve.png"))


def test_staging_bytes_count(tmp_path):
    """A folder written under a staging name 10 bytes longer (the survey store's) must leave room
    for them: 245 bytes pass, 246 are refused, naming what the staging name adds."""
    check_name_lengths(tmp_path / long_name(245, ".zarr"), staging_bytes=10)
    with pytest.raises(OutputError, match="with the 10 its temporary name adds"):
        check_name_lengths(tmp_path / long_name(246, ".zarr"), staging_bytes=10)


@pytest.mark.parametrize("length", [250, 255])
def test_render_writes_a_long_name(tmp_path, length):
    """``sonarsim render --out`` with a 250- and a 255-byte name: exit 0, the file is there."""
    name = long_name(length, ".npz")
    done = run_module("sonarsim", "render", "--target", "cone", "--out", name, "--device", "cpu", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_dataset_store_with_a_255_byte_name(tmp_path):
    """``sonarsim dataset --out`` a 255-byte folder name: exit 0, and the store verifies."""
    from sonarsim.dataset.verify import verify_dataset

    name = long_name(255, ".zarr")
    done = run_module("sonarsim", "dataset", "--out", name, "--targets", "1", "--views", "1", "--rays-per-bin", "1",
                      "--along-track-rays", "1", "--device", "cpu", "--no-progress", cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert verify_dataset(tmp_path / name, samples=0).ok


def test_train_refuses_a_name_whose_companions_do_not_fit(tmp_path):
    """``learn train --out NAME.pt`` (244 bytes): the weights, sidecar and log would fit but
    ``NAME.train-curve.png`` (257 bytes) would not; one ``error:`` line, exit 2, before the store
    is even read (a missing --data is not reached) and nothing is written."""
    name = long_name(244, ".pt")
    done = run_module("learn", "train", "--model", "sv", "--data", "missing.zarr", "--out", name, "--device", "cpu",
                      cwd=tmp_path)
    lines = error_lines(done.stderr)
    assert done.returncode == 2 and len(lines) == 1 and lines[0].startswith("error: --out"), done.stderr
    assert "NAME.train-curve.png beside it" in lines[0] and "257 bytes long" in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []


def test_swath_takes_a_long_store_name_and_refuses_one_past_the_limit(tmp_path):
    """``sonarsim swath --out`` of 250 bytes: written (its staging folder keeps at most 96
    characters of the name, and the store inside it keeps its own name), no staging left; one of
    256 bytes: refused in one line before any rendering."""
    name = long_name(250, ".zarr")
    line = ["--line", "100", "100", "100", "130", "--region", "90", "90", "110", "140", "--targets", "1",
            "--device", "cpu", "--no-progress"]
    done = run_module("sonarsim", "swath", "--out", name, *line, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert [p.name for p in tmp_path.iterdir()] == [name]
    other = tmp_path / "other"
    other.mkdir()
    done = run_module("sonarsim", "swath", "--out", long_name(256, ".zarr"), *line, cwd=other)
    lines = error_lines(done.stderr)
    assert done.returncode == 2 and len(lines) == 1, done.stderr
    assert list(other.iterdir()) == []
