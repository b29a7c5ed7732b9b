"""A missing heavy dependency fails in its one home with one clear project error."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


def _run_without(package: str, code: str) -> subprocess.CompletedProcess:
    """Runs ``code`` in a fresh interpreter in which ``import package`` fails."""
    prelude = f"import sys; sys.modules[{package!r}] = None\n"
    return subprocess.run([sys.executable, "-c", prelude + code], cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=300)


def test_a_missing_torch_geometric_raises_one_learn_error_naming_it():
    """Importing a graph model without torch_geometric raises LearnError with the install command."""
    result = _run_without("torch_geometric", (
        "from learn.core.errors import LearnError\n"
        "try:\n"
        "    import learn.classifiers.gmvatr\n"
        "except LearnError as error:\n"
        "    print('LearnError:', error)\n"))
    assert result.returncode == 0, result.stderr
    assert "LearnError:" in result.stdout and "torch_geometric" in result.stdout
    assert 'pip install "torch-geometric' in result.stdout


def test_a_missing_pgmpy_raises_one_learn_error_and_the_fit_falls_back_to_counting():
    """Without pgmpy the exact reference raises LearnError; the CPT fit still runs (numpy counts)."""
    result = _run_without("pgmpy", (
        "import numpy as np\n"
        "from learn.core.errors import LearnError\n"
        "from learn.classifiers.imvp import IMVPBayesNet\n"
        "z = np.zeros(4, dtype=np.int64)\n"
        "net = IMVPBayesNet.fit(z, z, z, z, z, class_count=2, volume_bin_count=2, aspect_bin_count=2,"
        " view_count=2)\n"
        "print('prior', net.class_prior.tolist())\n"
        "try:\n"
        "    net.to_pgmpy()\n"
        "except LearnError as error:\n"
        "    print('LearnError:', error)\n"))
    assert result.returncode == 0, result.stderr
    # 4 records of class 0, pseudo count 1: (4 + 1) / 6 and 1 / 6.
    assert "prior [0.8333333333333334, 0.16666666666666666]" in result.stdout
    assert "LearnError:" in result.stdout and "pgmpy" in result.stdout
