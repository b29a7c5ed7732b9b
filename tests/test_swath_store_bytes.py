"""The survey store's bytes, pinned: the host path after the render (threads, slabs, the order of
writes) may change how fast a store is written, never what it holds.

``SURVEY_BYTES`` is the SHA-256 of every file of a small float16 store (two lines whose last blocks
are partial, a target in a swath, vehicle motion, speckle and noise), recorded from the store as
written by one writer thread in slabs of 16 blocks, before the writes were spread over a pool. The
root's ``zarr.json`` enters without its attributes (commit, date, host and config are the run's,
not the host path's); its consolidated metadata, what readers open, enters canonically (sorted keys).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from sonarsim.core.errors import DatasetError
from sonarsim.survey import store as swath_store
from sonarsim.survey.render import SwathRenderer
from sonarsim.survey.spec import SurveyLine, SurveySpec, SurveyTarget, SwathConfig
from sonarsim.survey.store import open_survey, read_line, render_survey
from sonarsim.world.targets import TargetSpec

SURVEY_BYTES = "6900944051f4a4e7bb1d996ec7e9ae48abb2eafa757d2f86d8edcbdea7243ba0"

CONFIG = SwathConfig(range_m=20.0, bin_size_m=0.1, block_pings=8)
SPEC = SurveySpec(lines=(SurveyLine((30.0, 30.0), (32.3, 32.3)), SurveyLine((34.0, 40.0), (32.0, 40.0))),
                  targets=(SurveyTarget(TargetSpec("block", (1.2, 1.0, 0.6), yaw_rad=0.3), 36.5, 25.5),),
                  region_m=(0, 0, 60, 60), seed=4)


def store_digest(path: Path) -> str:
    """SHA-256 over (relative path, bytes) of every file of a store, sorted by path; the root
    ``zarr.json`` without its attributes and with sorted keys."""
    digest = hashlib.sha256()
    for file in sorted(p for p in path.rglob("*") if p.is_file()):
        name = file.relative_to(path).as_posix()
        data = file.read_bytes()
        if name == "zarr.json":
            meta = json.loads(data)
            meta.pop("attributes")
            data = json.dumps(meta, sort_keys=True).encode()
        digest.update(name.encode() + b"\0" + len(data).to_bytes(8, "little") + data)
    return digest.hexdigest()


def test_store_bytes_are_those_of_the_single_writer(tmp_path):
    """Every chunk and metadata file of the small store hashes to the recorded digest."""
    out = tmp_path / "survey.zarr"
    summary = render_survey(SPEC, CONFIG, out, device="cpu")
    assert summary.pings == sum(line.ping_count(CONFIG) for line in SPEC.lines)
    assert all(line.ping_count(CONFIG) % CONFIG.block_pings for line in SPEC.lines)  # partial last blocks
    assert store_digest(out) == SURVEY_BYTES


def test_store_bytes_do_not_depend_on_writer_threads_or_slabs(tmp_path, monkeypatch):
    """One writer thread with one block per slab, and four threads with slabs of two blocks, write
    the same files (the digest of the store of the defaults)."""
    digests = []
    for threads, slab in ((1, 1), (4, 2)):
        monkeypatch.setattr(swath_store, "SLAB_BLOCKS", slab)
        out = tmp_path / f"survey-{threads}-{slab}.zarr"
        render_survey(SPEC, CONFIG, out, device="cpu", write_threads=threads)
        digests.append(store_digest(out))
    assert digests == [SURVEY_BYTES, SURVEY_BYTES]


class _Poisoned:
    """A renderer whose line 1 holds an intensity float16 cannot hold at two pings of two blocks."""

    def __init__(self, renderer, pings):
        self.renderer, self.pings = renderer, pings
        self.device, self.terrain = renderer.device, renderer.terrain

    def seabed_heights(self, xy_m):
        return self.renderer.seabed_heights(xy_m)

    def render_line(self, index, **kwargs):
        for block in self.renderer.render_line(index, **kwargs):
            for ping in self.pings if index == 1 else ():
                if block.first_ping <= ping < block.first_ping + len(block.image):
                    block.image[ping - block.first_ping, 1, 7] = 1e6
            yield block


def test_the_first_unstorable_ping_is_the_one_refused_and_no_store_is_left(tmp_path):
    """Line 1's pings 13 (second block) and 2 (first block) overflow float16 on the starboard side:
    whichever writer thread finds one first, the error names ping 2, the earliest, and the store's
    name stays free."""
    out = tmp_path / "survey.zarr"
    renderer = _Poisoned(SwathRenderer(CONFIG, SPEC, device="cpu"), pings=(13, 2))
    with pytest.raises(DatasetError, match=r"line 1 starboard ping 2: intensity 1e\+06 exceeds float16"):
        render_survey(SPEC, CONFIG, out, device="cpu", renderer=renderer, write_threads=4)
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")] == []
    render_survey(SPEC, CONFIG, out, device="cpu")  # the name is free again
    assert np.isfinite(read_line(open_survey(out), 1).starboard).all()


@pytest.mark.parametrize("dtype", ["float16", "float32", "uint8"])
def test_rows_writer_leaves_out_the_chunks_zarr_leaves_out(tmp_path, dtype):
    """``_write_rows`` into an array of ``write_empty_chunks`` True stores the same chunk files as a
    plain assignment into zarr's default array: chunks of zero bits (the partial last one included)
    left out, a chunk of -0.0 (other bits) and a chunk with one non-zero value kept."""
    from zarr.codecs import ZstdCodec

    from sonarsim.dataset.zarr_v3 import open_v3_group

    rows, bins = 4, 6
    values = np.zeros((5 * rows + 2, bins), dtype)  # chunks: data, zeros, -0.0 (or zeros), one value, zeros, partial
    values[:rows] = np.arange(rows * bins).reshape(rows, bins) + 1
    if values.dtype.kind == "f":
        values[2 * rows:3 * rows] = -0.0
    values[3 * rows + 1, 2] = 7
    group = open_v3_group(tmp_path / "a.zarr", mode="w")
    common = dict(shape=values.shape, dtype=dtype, chunks=(rows, bins), compressors=ZstdCodec(level=1), fill_value=0)
    plain = group.create_array(name="plain", **common)
    ours = group.create_array(name="ours", config={"write_empty_chunks": True}, **common)
    plain[...] = values
    swath_store._write_rows(ours, 0, values[: 3 * rows], rows)  # two calls, as two slabs
    swath_store._write_rows(ours, 3 * rows, values[3 * rows:], rows)
    chunk_files = {}
    for name in ("plain", "ours"):
        folder = tmp_path / "a.zarr" / name / "c"
        chunk_files[name] = {p.relative_to(folder).as_posix(): p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    kept = {"0/0", "3/0"} | ({"2/0"} if values.dtype.kind == "f" else set())
    assert set(chunk_files["plain"]) == kept  # zarr's default leaves out the zero chunks
    assert chunk_files["ours"] == chunk_files["plain"]
    assert np.array_equal(np.asarray(ours[...]).view(f"u{values.dtype.itemsize}"),
                          values.view(f"u{values.dtype.itemsize}"))
