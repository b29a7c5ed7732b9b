"""The survey store's host path: a line's blocks gathered in slabs and written by a thread hold
exactly the waterfalls and labels the renderer gives, block by block."""

import numpy as np

from sonarsim.survey import store as swath_store
from sonarsim.survey.spec import SurveyLine, SurveySpec, SurveyTarget, SwathConfig
from sonarsim.survey.render import SwathRenderer
from sonarsim.survey.store import open_survey, read_line, render_survey
from sonarsim.world.targets import TargetSpec


def test_slabs_hold_the_rendered_blocks(tmp_path, monkeypatch):
    """Blocks of 8 pings in slabs of 3 blocks (so each line has full slabs and a partial last one), on
    3 writer threads: every stored ping and bin, both sides, equals the renderer's own blocks."""
    monkeypatch.setattr(swath_store, "SLAB_BLOCKS", 3)
    config = SwathConfig(range_m=20.0, bin_size_m=0.1, block_pings=8)
    spec = SurveySpec(lines=(SurveyLine((30.0, 30.0), (32.1, 32.1)), SurveyLine((34.0, 40.0), (32.0, 40.0))),
                      targets=(SurveyTarget(TargetSpec("block", (1.2, 1.0, 0.6), yaw_rad=0.3), 36.5, 25.5),),
                      region_m=(0, 0, 60, 60), seed=4)
    out = tmp_path / "survey.zarr"
    summary = render_survey(spec, config, out, device="cpu", dtype="float32", write_threads=3)
    # the split: copies are part of the render; the rendering thread's render, waits and setup are
    # disjoint parts of the wall time; the pool did work
    assert 0 < summary.copy_s < summary.render_s and summary.write_s > 0 and summary.write_threads == 3
    assert summary.setup_s + summary.render_s + summary.write_wait_s <= summary.wall_s
    group = open_survey(out)
    renderer = SwathRenderer(config, spec, device="cpu")
    highlight = 0
    for index in range(2):
        blocks = list(renderer.render_line(index))
        image = np.concatenate([b.image for b in blocks])
        labels = np.concatenate([b.labels for b in blocks])
        assert len(blocks) > 3 and len(image) % (3 * 8) != 0  # several slabs, the last one partial
        stored = read_line(group, index)
        assert stored.port.shape == image[:, 0].shape
        for s, side in enumerate(("port", "starboard")):
            assert np.array_equal(getattr(stored, side), image[:, s]), side
            assert np.array_equal(getattr(stored, f"labels_{side}"), labels[:, s]), side
        assert image.max() > 0
        highlight += int(np.sum(labels == 1))
    assert highlight > 0  # the target was in a swath
