"""The benchmarks' own tools: throughput.py's refusal of ``--embree`` without embreex, make_results.py's
page, performance_plot.py's split of the live loop."""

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


def test_the_live_loops_parts_add_up_to_its_wall_time():
    """performance_plot.live_parts splits the live JSON into what it times, which sum to wall_s; a
    JSON from before a part was timed keeps the difference as "not split out"."""
    import performance_plot

    live = {"wall_s": 76.288, "render_s": 13.118, "encode_s": 2.97, "survey_crops_s": 30.693,
            "decision_s": {"class_probs": 3.93, "vqf": 1.434, "imvp": 1.22},
            "stage_s": {"load": 6.873, "targets": 4.472, "geometry": 0.544, "chain_walk": 3.454, "flights": 5.417,
                        "classify_and_metrics": 1.886}, "rest_s": 0.277}
    parts = dict(performance_plot.live_parts(live))
    assert list(parts) == ["OID views", "encoding", "Single Pass crops", "decisions", "planner (host)"]
    assert abs(sum(parts.values()) + live["rest_s"] - live["wall_s"]) < 1e-9
    older = dict(performance_plot.live_parts({"wall_s": 100.0, "render_s": 10.0, "survey_crops_s": 20.0}))
    assert older == {"OID views": 10.0, "Single Pass crops": 20.0, "not split out": 70.0}
    assert performance_plot.live_parts({"wall_s": 5.0}) == [("not split out", 5.0)]
