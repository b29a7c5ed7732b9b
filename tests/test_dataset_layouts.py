"""Store layouts: a sharded store holds exactly the arrays of an unsharded one; its shard files are
the bytes zarr's own sharding codec writes; a store of the first layout (one file per chunk, no
``attrs["layout"]``) still reads, verifies and resumes."""

import shutil
from pathlib import Path

import numpy as np
import pytest

from sonarsim import SonarConfig
from sonarsim import DatasetConfig, generate_dataset
from sonarsim.dataset import StoreLayout, store_size
from sonarsim.dataset.verify import verify_dataset

CHEAP = SonarConfig(rays_per_bin=1, along_track_rays=1)
CONFIG = DatasetConfig(target_count=7, view_count=2, seed=4, sonar=CHEAP)


def arrays(path: Path) -> dict[str, tuple[str, tuple, bytes]]:
    """Every array of a store as (dtype, shape, raw bytes), read with zarr."""
    import zarr

    group = zarr.open_group(str(path), mode="r", zarr_format=3)
    return {name: (str(a.dtype), a.shape, np.asarray(a[...]).tobytes()) for name, a in group.arrays()}


def old_store(path: Path, config: DatasetConfig = CONFIG) -> Path:
    """A store as the first layout's code made it: one file per chunk and no layout attribute."""
    import zarr

    generate_dataset(config, path, device="cpu", batch_targets=3, shard_targets=0)
    group = zarr.open_group(str(path), mode="r+", zarr_format=3)
    attrs = dict(group.attrs)
    del attrs["layout"]
    group.attrs.clear()
    group.attrs.update(attrs)
    return path


@pytest.fixture(scope="module")
def stores(tmp_path_factory) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("layouts")
    sharded = root / "sharded"
    generate_dataset(CONFIG, sharded, device="cpu", batch_targets=2, shard_targets=3)
    return {"sharded": sharded, "old": old_store(root / "old")}


def test_sharded_and_unsharded_hold_the_same_arrays(stores):
    """Same names, dtypes, shapes and bytes in every array; chunks of one target in both; the
    sharded store has fewer files (3 shards per array instead of 7 chunk files)."""
    import zarr

    sharded, old = arrays(stores["sharded"]), arrays(stores["old"])
    assert sorted(sharded) == sorted(old)
    for name in old:
        assert sharded[name] == old[name], name
    g = zarr.open_group(str(stores["sharded"]), mode="r")
    assert g["images"].chunks == (1, 2, 120, 120) and g["images"].shards == (3, 2, 120, 120)
    assert len(list((stores["sharded"] / "images" / "c").iterdir())) == 3
    assert len(list((stores["old"] / "images" / "c").iterdir())) == 7
    assert store_size(stores["sharded"])[1] == store_size(stores["old"])[1] - 3 * (7 - 3)


def test_shard_files_are_what_zarr_writes(stores, tmp_path):
    """The writer's own shard encoding equals zarr's: the same arrays written through zarr's
    sharding codec give byte-identical files, the last, partial shard included."""
    import zarr

    from sonarsim.dataset.layout import array_specs, create_arrays

    src = zarr.open_group(str(stores["sharded"]), mode="r")
    specs = array_specs(CONFIG, {}, StoreLayout(3))
    made = create_arrays(zarr.open_group(str(tmp_path / "z"), mode="w", zarr_format=3), specs)
    for name in ("images", "labels", "checksum"):
        made[name][...] = src[name][...]
        for shard in range(3):
            key = f"{name}/c/{shard}" + "/0" * (src[name].ndim - 1)
            assert (tmp_path / "z" / key).read_bytes() == (stores["sharded"] / key).read_bytes(), key


def test_old_layout_verifies(stores):
    """A store of the first layout passes verify, which reads one file per chunk."""
    report = verify_dataset(stores["old"], samples=1, device="cpu")
    assert report.ok, report.format()
    assert "one file per chunk" in report.checks[0].summary


def test_old_layout_resumes_missing_invalid_and_corrupt_targets(stores, tmp_path):
    """In a store of the first layout, missing or unreadable records are rendered again, a corrupt
    chunk behind a valid record is found and rendered again, stray temporary files are removed:
    target by target, and the store ends byte-identical to the uninterrupted one (still unsharded)."""
    import zarr

    out = tmp_path / "ds"
    shutil.copytree(stores["old"], out)
    (out / "checksum/c/1/0").unlink()  # record missing: target 1 counts as not written
    (out / "images/c/2/0/0/0").write_bytes(b"partial")  # a partial chunk and no record
    (out / "checksum/c/2/0").unlink()
    (out / "checksum/c/3/0").write_bytes(b"\x00garbage")  # an undecodable record
    (out / "labels/c/4/0/0/0").unlink()  # chunk gone behind a valid record
    (out / "images/c/6/0/0/0").write_bytes(b"\x28\xb5\x2f\xfd" + b"x" * 64)  # corrupt behind a valid record
    (out / "images/c/0/0/0/0.0123456789abcdef0123456789abcdef.partial").write_bytes(b"left by zarr")
    zarr.open_group(str(out), mode="r+").attrs["complete"] = False

    warnings = []
    summary = generate_dataset(CONFIG, out, device="cpu", batch_targets=2, log=warnings.append)
    assert (summary.rendered_targets, summary.repaired_targets, summary.reused_targets) == (5, 2, 2)
    assert any("failed the check of their chunks" in w for w in warnings)
    assert summary.layout == "one file per chunk"
    files = lambda p: {f.relative_to(p).as_posix(): f.read_bytes() for f in sorted(p.rglob("*")) if f.is_file()}  # noqa: E731
    before, after = files(stores["old"]), files(out)
    before.pop("zarr.json"), after.pop("zarr.json")
    assert before == after
    assert "layout" not in dict(zarr.open_group(str(out), mode="r").attrs)
    assert verify_dataset(out, samples=0).ok


def test_host_pool_changes_nothing(stores, tmp_path):
    """Draws, metadata and target meshes made by worker processes give the same store as those
    made in this process."""
    from sonarsim.dataset.hostpool import HostPool

    with HostPool(2) as pool:
        draws, metadata = pool.draws_and_metadata(CONFIG)
    serial_draws, serial = HostPool(0).draws_and_metadata(CONFIG)
    assert [d.scene for d in draws] == [d.scene for d in serial_draws]
    assert sorted(metadata) == sorted(serial)
    for name in serial:
        assert metadata[name].dtype == serial[name].dtype and metadata[name].tobytes() == serial[name].tobytes(), name
    generate_dataset(CONFIG, tmp_path / "pooled", device="cpu", batch_targets=2, shard_targets=3, host_processes=2)
    assert arrays(tmp_path / "pooled") == arrays(stores["sharded"])
    for unit in range(3):
        key = f"images/c/{unit}/0/0/0"
        assert (tmp_path / "pooled" / key).read_bytes() == (stores["sharded"] / key).read_bytes()


def test_reused_staging_buffers_change_nothing(stores, tmp_path, monkeypatch):
    """With one write thread, one target a launch and two a unit (so every unit but the last, of one
    target, is staged across launches), the writer stages later units in the buffers of units
    already written; the store's arrays are still those of the module's stores."""
    from sonarsim.dataset import writer

    monkeypatch.setattr(writer, "thread_count", lambda: 1)
    seen: list[int] = []
    unit_buffers = writer.TargetRenderer._unit_buffers

    def spy(self, unit, spare):
        buf = unit_buffers(self, unit, spare)
        seen.append(id(buf["images"]))
        return buf

    monkeypatch.setattr(writer.TargetRenderer, "_unit_buffers", spy)
    generate_dataset(CONFIG, tmp_path / "reused", device="cpu", batch_targets=1, shard_targets=2)
    assert len(seen) == CONFIG.target_count // 2 and len(set(seen)) < len(seen)  # some buffers were reused
    reused, sharded = arrays(tmp_path / "reused"), arrays(stores["sharded"])
    for name in ("images", "labels", "checksum"):
        assert reused[name] == sharded[name], name
    assert verify_dataset(tmp_path / "reused", device="cpu", progress=False).ok


def test_unit_runs_split_at_unit_boundaries_and_gaps():
    """The writer stages a batch in runs of consecutive targets of one unit: a run ends where the
    unit changes or a target is skipped (a repair renders only some units), and the runs cover the
    batch exactly once, in order."""
    from sonarsim.dataset.writer import unit_runs

    layout = StoreLayout(shard_targets=3)
    batch = [1, 2, 3, 4, 5, 9, 10, 12]
    runs = unit_runs(batch, layout)
    assert runs == [(0, 2), (2, 5), (5, 7), (7, 8)]
    assert [n for a, b in runs for n in batch[a:b]] == batch
    for a, b in runs:
        assert len({layout.unit_of(n) for n in batch[a:b]}) == 1
        assert batch[b - 1] - batch[a] == b - a - 1
    assert unit_runs([], layout) == []
