"""benchmarks/throughput.py refuses ``--embree`` without embreex in one line, before any work."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import throughput  # noqa: E402


def test_embree_without_embreex_is_one_line_before_any_work(monkeypatch, capsys):
    real_find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a, **k: None if name == "embreex" else real_find_spec(name, *a, **k))
    started = []
    monkeypatch.setattr("sonarsim.dataset.hostpool.HostPool", lambda *a, **k: started.append(1))
    assert throughput.main(["--device", "cpu", "--views", "2", "--batch", "2", "--embree"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: --embree needs embreex") and err.count("\n") == 1 and ".[bench]" in err
    assert started == []  # refused before the host pool or Warp started


def test_make_results_includes_the_other_sections_not_its_own_output(tmp_path):
    """make_results.py includes every section file of the folder verbatim, but never the README it
    writes (read back, it doubled the page on every run)."""
    import make_results

    (tmp_path / "README.md").write_text("# Benchmark results\n\nOLD PAGE\n")
    (tmp_path / "scaling_cpu.md").write_text("## Scaling\n\nSECTION\n")
    assert make_results.main(["--results", str(tmp_path), "--out", str(tmp_path / "README.md")]) == 0
    page = (tmp_path / "README.md").read_text()
    assert page.count("# Benchmark results") == 1 and "OLD PAGE" not in page and page.count("SECTION") == 1
