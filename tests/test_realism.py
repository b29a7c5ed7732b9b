"""The realism statistics (``sonarsim.real.realism``) on images whose answer is known, and the report
command (``python -m sonarsim realism``) on two small imported stores."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sonarsim.real import realism
from sonarsim.cli import main

BIN_M = 0.02


def _windows(shape):
    return [(p, b) for p in range(0, shape[0] - 64 + 1, 64) for b in range(0, shape[1] - 64 + 1, 64)]


def test_exponential_speckle_has_rayleigh_moments_and_k_texture_its_shape():
    rng = np.random.default_rng(0)
    speckle = rng.exponential(1.0, (1024, 1024))
    s = realism.intensity_statistics(speckle, _windows(speckle.shape))
    assert s["contrast"] == pytest.approx(1.0, abs=0.02) and s["m2"] == pytest.approx(2.0, abs=0.05)
    # K intensity: gamma texture of shape nu (constant over each window) times exponential speckle;
    # within a window only the speckle varies, so the texture is drawn per pixel here
    nu = 2.0
    k = rng.gamma(nu, 1.0 / nu, (1024, 1024)) * rng.exponential(1.0, (1024, 1024))
    s = realism.intensity_statistics(k, _windows(k.shape))
    assert s["m2"] == pytest.approx(2.0 * (1 + 1 / nu), rel=0.05)
    assert s["k_shape"] == pytest.approx(nu, rel=0.2)


def test_correlation_lengths_of_white_and_of_ar1_fields():
    rng = np.random.default_rng(1)
    white = rng.normal(10.0, 1.0, (512, 512))
    c = realism.correlation_lengths(white, _windows(white.shape), 0.1, BIN_M)
    assert c["along_m"] < 0.1 and c["across_m"] < BIN_M  # below one ping and one bin
    length_bins = 4.0  # AR(1) across track with rho = exp(-1 / 4): the 1/e lag is 4 bins
    rho = math.exp(-1.0 / length_bins)
    field = np.zeros_like(white)
    noise = rng.normal(0.0, 1.0, white.shape)
    for b in range(white.shape[1]):
        field[:, b] = noise[:, b] if b == 0 else rho * field[:, b - 1] + math.sqrt(1 - rho ** 2) * noise[:, b]
    c = realism.correlation_lengths(field + 10.0, _windows(field.shape), 0.1, BIN_M)
    # a 64-bin window's own mean removes a little correlation: within 20 %
    assert c["across_m"] == pytest.approx(length_bins * BIN_M, rel=0.2)
    assert c["along_m"] < 0.1


def test_first_return_found_at_the_altitude():
    rng = np.random.default_rng(2)
    altitude = np.linspace(2.0, 4.0, 200)
    image = rng.exponential(0.01, (200, 400))
    first_bin = np.ceil(altitude / BIN_M).astype(int)
    for i, b in enumerate(first_bin):
        image[i, b:] += rng.exponential(1.0, 400 - b)
    r = realism.first_returns(image, altitude, BIN_M, smooth_pings=0)
    assert r["found_fraction"] == 1.0
    assert abs(r["offset_m_median"]) <= 1.5 * BIN_M and r["offset_m_p90"] - r["offset_m_p10"] <= 3 * BIN_M


def test_grazing_profile_follows_a_known_law():
    altitude = np.full(300, 3.0)
    r = realism.slant_range_m(1500, BIN_M)
    angle = realism.grazing_deg(altitude, r)
    image = np.where(np.isfinite(angle), np.sin(np.radians(np.nan_to_num(angle))) ** 2, 0.0)
    p = realism.grazing_profile(image, altitude, BIN_M, np.isfinite(angle))
    ref = image[(angle >= 20) & (angle < 40)].mean()
    for centre, value in zip(p["grazing_deg"], p["relative_db"]):
        if value is not None:  # the bin's mean of sin^2, within the bin's spread
            lo, hi = np.sin(np.radians(centre - 1)) ** 2, np.sin(np.radians(centre + 1)) ** 2
            assert 10 * math.log10(lo / ref) - 1e-9 <= value <= 10 * math.log10(hi / ref) + 1e-9
    assert sum(v is not None for v in p["relative_db"]) >= 20


def test_shadow_contrast_of_a_dark_block():
    rng = np.random.default_rng(3)
    image = rng.exponential(1.0, (400, 400))
    image[100:160, 200:280] *= 0.1  # a -10 dB shadow over 3 % of the image
    s = realism.shadow_contrast(image, np.ones(image.shape, bool))
    assert s["shadow_fraction"] == pytest.approx(60 * 80 / 400 ** 2, rel=0.25)
    assert s["contrast_db"] == pytest.approx(-10.0, abs=1.5)
    none = realism.shadow_contrast(rng.exponential(1.0, (400, 400)), np.ones((400, 400), bool))
    assert none["contrast_db"] is None


def test_realism_command_writes_the_report(tmp_path, capsys):
    from tests.test_humminbird import write_recording

    stores = []
    for name, seed in (("a", 0), ("b", 1)):
        folder = tmp_path / name
        folder.mkdir()
        dat, _ = write_recording(folder, pings=140, samples=400, seed=seed, depth_step=0)
        assert main(["import", str(dat), "--out", str(folder / "s.zarr")]) == 0
        stores.append(folder / "s.zarr")
    out = tmp_path / "report"
    assert main(["realism", "--real", str(stores[0]), "--sim", str(stores[1]), "--out", str(out)]) == 0
    report = json.loads((out / "realism.json").read_text())
    side = report["real"]["sides"]["port"]
    assert side["intensity"]["windows"] > 0 and side["quantisation"]["distinct_values"] <= 256
    # uniform 8-bit samples: contrast of a uniform law on 0..255 is 1/sqrt(3)
    assert side["intensity"]["contrast"] == pytest.approx(1 / math.sqrt(3), rel=0.1)
    for name in ("realism.md", "waterfalls.png", "grazing.png", "first_return.png", "intensity.png",
                 "correlation.png"):
        assert (out / name).stat().st_size > 0
    assert "| contrast std/mean |" in (out / "realism.md").read_text()


def test_realism_refuses_a_folder_that_is_no_store(tmp_path, capsys):
    (tmp_path / "x").mkdir()
    assert main(["realism", "--real", str(tmp_path / "x"), "--sim", str(tmp_path / "x"),
                 "--out", str(tmp_path / "r")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and "not a survey store" in err[0]


def test_realism_refuses_an_out_that_is_a_file_before_any_work(tmp_path, capsys):
    (tmp_path / "report").write_text("a file")
    assert main(["realism", "--real", str(tmp_path / "nowhere"), "--sim", str(tmp_path / "nowhere"),
                 "--out", str(tmp_path / "report")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: --out") and (tmp_path / "report").read_text() == "a file"
