"""The legacy physics stays bit-for-bit: stores made before the physical model must still verify."""

import hashlib

import numpy as np
import pytest

from sonarsim import SonarConfig, render_views, sample_scene
from sonarsim.world.scene import DIFFICULTIES
from sonarsim.world.targets import CLASS_NAMES

# Recorded on the CPU with the code as it was before the physical model existed (commit 628fd54).
LEGACY_SHA256 = {
    ("full", "slant"): "e32c46f3ead1aec0f6dd5d2deba32fcfa1bb6f754f0fefae7acb26aea6b9c968",
    ("ideal", "slant"): "de3eec80736a0e51349b999a7c9e4c0b737c9af11c5f7d193f5fd4e6b2527522",
    ("full", "ground"): "ae9c27fbe0f0eccdb9afffd5bdb8e274bc6cc3d2088a9dc3ea2503fe7d726250",
}


@pytest.mark.parametrize("physics, range_mode", list(LEGACY_SHA256), ids=lambda v: str(v))
def test_legacy_settings_render_the_recorded_bytes(physics, range_mode):
    """Every class under the calibrated ranges, two headings each: images and labels hash as recorded."""
    rng = np.random.default_rng(1234)
    scenes = [sample_scene(rng, c, ranges=DIFFICULTIES["calibrated"].scene) for c in CLASS_NAMES]
    views = [(s, 37.0 + 60.0 * k, 1000 + 10 * s + k) for s in range(len(scenes)) for k in range(2)]
    out = render_views(scenes, views, config=SonarConfig(physics=physics, range_mode=range_mode), device="cpu")
    digest = hashlib.sha256()
    for view in out:
        digest.update(np.ascontiguousarray(view.image, dtype="<f4").tobytes())
        digest.update(view.labels.tobytes())
    assert digest.hexdigest() == LEGACY_SHA256[(physics, range_mode)]


def test_a_legacy_store_is_refused_by_the_physical_preset(tmp_path, capsys):
    """Finishing a legacy store with --difficulty physical exits 2 with one line naming both presets."""
    from sonarsim.cli import main

    out = tmp_path / "store"
    common = ["dataset", "--out", str(out), "--targets", "1", "--views", "1", "--device", "cpu", "--no-progress"]
    assert main(common + ["--difficulty", "easy"]) == 0
    capsys.readouterr()
    assert main(common + ["--difficulty", "physical"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "made with --difficulty easy, not --difficulty physical" in err[0]


# Version 'physical' rendered on the CPU by the code before version 'physical-2' existed (commit a70d233).
PHYSICAL_V1_SHA256 = "3cbf42b1708902497c45ed49dc8cc2a1132a380295a21deed931289ee43295ca"


def test_physical_version_1_renders_the_recorded_bytes():
    """Version 'physical' (radar-form lobe, incoherent glints, clipping) still renders bit for bit, so
    that its stores verify: every class under the physical ranges, two headings each, 60 x 60."""
    rng = np.random.default_rng(7)
    scenes = [sample_scene(rng, c, ranges=DIFFICULTIES["physical"].scene) for c in CLASS_NAMES]
    views = [(s, 37.0 + 60.0 * k, 1000 + 10 * s + k) for s in range(len(scenes)) for k in range(2)]
    config = SonarConfig.physical(physics_version="physical", image_size=60)
    digest = hashlib.sha256()
    for view in render_views(scenes, views, config=config, device="cpu"):
        digest.update(np.ascontiguousarray(view.image, dtype="<f4").tobytes())
        digest.update(view.labels.tobytes())
    assert digest.hexdigest() == PHYSICAL_V1_SHA256


def test_physics_version_flag_renders_the_old_version_on_request(tmp_path, capsys):
    """`sonarsim dataset --physics-version physical` makes a store of the first physical version (for a
    comparison of versions); the default is 'physical-2'; the flag outside the physical preset exits 2."""
    import json

    import zarr

    from sonarsim.cli import main

    common = ["dataset", "--targets", "1", "--views", "1", "--device", "cpu", "--no-progress"]
    for version, flags in (("physical", ["--physics-version", "physical"]), ("physical-2", [])):
        out = tmp_path / version
        assert main([*common, "--out", str(out), *flags]) == 0
        config = zarr.open_group(str(out), mode="r").attrs["config"]
        assert json.loads(json.dumps(config))["sonar"]["physics_version"] == version
    capsys.readouterr()
    assert main([*common, "--out", str(tmp_path / "easy"), "--difficulty", "easy", "--physics-version", "physical"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: --physics-version needs --difficulty physical (got --difficulty easy)"]
