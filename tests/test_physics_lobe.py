"""Physical model, version 'physical-2': the specular lobe's normalisation checked from first
principles, the Rician statistics of coherent glints, a steel cylinder's integrated highlight and
images that are not clipped."""

import math

import numpy as np
import pytest
import warp as wp

from sonarsim.physics import _kernels_physical
from sonarsim.physics.config import SonarConfig
from sonarsim.physics.materials import ACOUSTIC_LOBE_SCALE, IMAGE_REFERENCE_DB, MATERIALS, lobe_scale
from sonarsim.physics.motion import PassMotion
from sonarsim.oid.render import sonar_params
from sonarsim.world.scene import SceneSpec
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import TerrainSpec
from sonarsim.oid.view import render_views

LABEL_SEABED, LABEL_HIGHLIGHT = 0, 1


@wp.kernel
def _sigma_kernel(mu: float, specular: float, two_slope2: float, scale: float, cos_inc: wp.array(dtype=float),
                  out_sigma: wp.array(dtype=float)):
    i = wp.tid()
    out_sigma[i] = _kernels_physical.backscatter_per_area(mu, specular, two_slope2, scale, cos_inc[i])


def kernel_sigma(mu: float, specular: float, rms_slope: float, scale: float, cos_inc: np.ndarray) -> np.ndarray:
    """The renderer's own backscatter per unit area (``_kernels_physical.backscatter_per_area``)."""
    c = wp.array(cos_inc.astype(np.float32), dtype=float, device="cpu")
    out = wp.zeros(len(cos_inc), dtype=float, device="cpu")
    wp.launch(_sigma_kernel, dim=len(cos_inc), inputs=[mu, specular, 2.0 * rms_slope**2, scale, c], outputs=[out], device="cpu")
    return out.numpy().astype(np.float64)


def plate_return(mu: float, specular: float, rms_slope: float, scale: float, altitude_m: float = 3.0) -> float:
    """sum of sigma(theta) dA / r^4 over an unbounded flat plate under a monostatic sonar at height h.

    With t = tan(theta) = rho / h: dA = 2 pi h^2 t dt and r^4 = h^4 (1 + t^2)^2.
    """
    t = np.concatenate([np.linspace(0.0, 2.0, 400_001)[:-1], np.geomspace(2.0, 2.0e3, 200_001)])
    sigma = kernel_sigma(mu, specular, rms_slope, scale, 1.0 / np.sqrt(1.0 + t * t))
    h = altitude_m
    integrand = sigma * 2.0 * math.pi * h * h * t / (h**4 * (1.0 + t * t) ** 2)
    return float(np.sum(0.5 * (integrand[1:] + integrand[:-1]) * np.diff(t)))


@pytest.mark.parametrize("name", [n for n, m in MATERIALS.items() if m.specular > 0])
def test_lobe_over_a_flat_plate_returns_its_mirror(name):
    """The kernel's lobe (no Lambert term) summed over a flat plate returns R^2 / (4 h^2), what a
    mirror of the same R^2 returns from its image source at 2 h, within 1%; the radar sigma0 form
    (version 'physical') returns 4 pi times that."""
    m = MATERIALS[name]
    h = 3.0
    mirror = m.specular / (4.0 * h * h)
    tiny_mu = 1e-30  # the lobe alone
    acoustic = plate_return(tiny_mu, m.specular, m.rms_slope, lobe_scale("physical-2"), h)
    assert acoustic / mirror == pytest.approx(1.0, rel=0.01)
    radar = plate_return(tiny_mu, m.specular, m.rms_slope, lobe_scale("physical"), h)
    assert radar / mirror == pytest.approx(4.0 * math.pi, rel=0.01)


@pytest.mark.parametrize("name", list(MATERIALS))
def test_no_material_returns_more_than_a_perfect_mirror(name):
    """Lambert plus lobe over a flat plate (lobe R^2 plus 2 pi mu, per steradian) never exceeds a
    perfect mirror (R^2 = 1) at the same height: no material scatters more than it receives."""
    m = MATERIALS[name]
    h = 3.0
    perfect_mirror = 10.0 ** (-IMAGE_REFERENCE_DB / 10.0) / (4.0 * h * h)  # R^2 = 1 in image units
    total = plate_return(m.lambert, m.specular, m.rms_slope, ACOUSTIC_LOBE_SCALE, h)
    assert total <= perfect_mirror
    # Lambert's share: pi mu / (2 h^2) in closed form (checks the integration itself)
    lambert = plate_return(m.lambert, 0.0, m.rms_slope, ACOUSTIC_LOBE_SCALE, h)
    assert lambert == pytest.approx(math.pi * m.lambert / (2.0 * h * h), rel=0.01)


# -- coherent glints: Rician statistics --------------------------------------------------------------


def finalize(specular: float, diffuse: float, *, looks: int = 1, views: int = 3) -> np.ndarray:
    """Pixels of ``finalize_views_physical`` whose every bin holds the given mean coherent and diffuse
    intensities (image units), one look, speckle uncorrelated between pixels, no noise, no blur.

    Returns: float64 [views * 120 * 120].
    """
    cfg = SonarConfig.physical(correlated_speckle=False, pulse_blur=False, speckle_looks=looks, deterministic=False)
    p = sonar_params(cfg)
    n = cfg.image_size
    rays = cfg.rays_per_pixel
    d = "cpu"
    shape = (views, n, n)
    full = lambda value, dtype=float: wp.array(np.full(shape, value, dtype=np.float32 if dtype is float else np.int64),  # noqa: E731
                                               dtype=dtype, device=d)
    energy, glint = full(diffuse * rays), full(specular * rays)
    hits = wp.array(np.full(shape, rays, dtype=np.int32), dtype=int, device=d)  # all seabed rays
    lost = wp.zeros(shape, dtype=int, device=d)
    image = wp.zeros(shape, dtype=float, device=d)
    labels = wp.zeros(shape, dtype=wp.uint8, device=d)
    seeds = wp.array(np.arange(11, 11 + views, dtype=np.uint32), dtype=wp.uint32, device=d)
    wp.launch(_kernels_physical.finalize_views_physical, dim=shape,
              inputs=[p, _kernels_physical.NO_SATURATION, 0.0, 1, 1, 1, seeds, wp.zeros(views, dtype=float, device=d),
                      wp.zeros((views, n), dtype=float, device=d), energy, full(0, wp.int64), glint, full(0, wp.int64), hits, lost],
              outputs=[image, labels], device=d)
    return image.numpy().astype(np.float64).ravel()


def ks_statistic(samples: np.ndarray, cdf) -> float:
    """Kolmogorov-Smirnov distance between the samples' empirical CDF and ``cdf``."""
    x = np.sort(samples)
    f = cdf(x)
    n = len(x)
    return float(max(np.max(np.arange(1, n + 1) / n - f), np.max(f - np.arange(n) / n)))


def test_diffuse_pixels_are_fully_developed_speckle():
    """Pure diffuse pixels: mean as given, contrast std/mean 1, exponential by a KS test (alpha 0.01)."""
    x = finalize(0.0, 0.8)
    assert x.mean() == pytest.approx(0.8, rel=0.02)
    assert x.std() / x.mean() == pytest.approx(1.0, abs=0.03)
    assert ks_statistic(x, lambda v: 1.0 - np.exp(-v / 0.8)) < 1.63 / math.sqrt(len(x))


def test_specular_pixels_carry_no_speckle():
    """Pure coherent pixels keep their intensity: contrast about 0."""
    x = finalize(5.0, 0.0)
    assert x.mean() == pytest.approx(5.0, rel=1e-5)
    assert x.std() / x.mean() < 1e-5


@pytest.mark.parametrize("k_factor", [0.5, 2.0, 8.0])
def test_mixed_pixels_are_rician(k_factor):
    """Coherent S on diffuse D: mean S + D, contrast sqrt(1 + 2K) / (1 + K) with K = S / D, and
    the intensity follows the Rician law (2 I / D is noncentral chi-square, 2 dof, 2K) by a KS test."""
    from scipy import stats

    diffuse = 0.5
    specular = k_factor * diffuse
    x = finalize(specular, diffuse)
    assert x.mean() == pytest.approx(specular + diffuse, rel=0.02)
    expected_contrast = math.sqrt(1.0 + 2.0 * k_factor) / (1.0 + k_factor)
    assert x.std() / x.mean() == pytest.approx(expected_contrast, rel=0.04)
    cdf = lambda v: stats.ncx2.cdf(2.0 * v / diffuse, 2, 2.0 * k_factor)  # noqa: E731
    assert ks_statistic(x, cdf) < 1.63 / math.sqrt(len(x))


# -- a steel cylinder on flat sand -------------------------------------------------------------------


def cylinder_views(yaws_deg, version: str = "physical-2", **changes):
    """A 0.8 x 0.3 m steel cylinder on flat sand at each yaw (0: broadside), the mean image (no
    speckle, no motion) of the full physics (beam pattern, noise floor)."""
    steel, sand = MATERIALS["steel"], MATERIALS["sand"]
    settings = dict(physics_version=version, speckle_looks=0, motion=PassMotion())
    settings.update(changes)
    cfg = SonarConfig.physical(**settings)
    specs = [SceneSpec(target=TargetSpec("cylinder", (0.8, 0.3), yaw_rad=math.radians(y)), terrain=TerrainSpec(kind="flat"),
                       mu_target=steel.lambert, mu_seabed=sand.lambert, specular=steel.specular, rms_slope=steel.rms_slope)
             for y in yaws_deg]
    return cfg, render_views(specs, [(i, 0.0, 1) for i in range(len(specs))], config=cfg, device="cpu")


def integrated_highlight(view) -> float:
    """The summed intensity of the highlight pixels [image units x pixels]."""
    return float(view.image[view.labels == LABEL_HIGHLIGHT].sum())


def test_steel_cylinder_glint_is_in_the_measured_band():
    """Integrated highlight broadside over 45 deg: 10 to 20 dB (measured cylinders); at +-15 deg
    and end-on the glint falls below broadside; a handful of pixels at most reach saturation."""
    cfg, views = cylinder_views([0.0, 15.0, -15.0, 45.0, 90.0])
    broadside, plus15, minus15, oblique, end_on = (integrated_highlight(v) for v in views)
    assert 10.0 <= 10 * math.log10(broadside / oblique) <= 20.0
    for other in (plus15, minus15, end_on):
        assert 10 * math.log10(broadside / other) >= 3.0
    saturated = [int((v.image >= cfg.saturation).sum()) for v in views]
    assert max(saturated) <= 10


def test_images_keep_linear_intensity_unclipped():
    """With the saturation level set below the glint, version 'physical-2' stores the glint as it
    is (the level only counts saturated pixels); version 'physical' clips to it."""
    level = 20.0
    _, (new,) = cylinder_views([0.0], saturation=level)
    _, (old,) = cylinder_views([0.0], version="physical", saturation=level)
    assert new.image.max() > 5 * level
    assert old.image.max() == pytest.approx(level)


def test_a_pixel_beyond_float16_is_refused_not_stored_as_inf():
    """The store keeps intensity unclipped, so a float16 store refuses a pixel above 65504 (one
    line naming the dtype and the fix) instead of writing inf; float32 holds it."""
    from sonarsim.dataset.writer import check_fits_dtype
    from sonarsim.core.errors import DatasetError

    image = np.array([[1.0, 7.0e4]], dtype=np.float32)
    with pytest.raises(DatasetError, match="more than dtype float16 holds .*float32"):
        check_fits_dtype(image, "float16")
    check_fits_dtype(image, "float32")
    check_fits_dtype(np.array([[1.0, 6.5e4]], dtype=np.float32), "float16")


def test_rendered_glints_are_steady_from_pass_to_pass():
    """The renderer passes the glint through the coherent path: the brightest pixels of a broadside
    steel cylinder change little between speckle seeds in version 'physical-2' (contrast < 0.5), while
    version 'physical' speckles them like the seabed (contrast > 0.7)."""
    contrast = {}
    for version in ("physical-2", "physical"):
        steel, sand = MATERIALS["steel"], MATERIALS["sand"]
        # no clipping in either (version 'physical' would otherwise hold its glints at the saturation)
        cfg = SonarConfig.physical(physics_version=version, motion=PassMotion(), image_size=60, saturation=1e9)
        spec = SceneSpec(target=TargetSpec("cylinder", (0.8, 0.3)), terrain=TerrainSpec(kind="flat"), mu_target=steel.lambert,
                         mu_seabed=sand.lambert, specular=steel.specular, rms_slope=steel.rms_slope)
        views = render_views([spec], [(0, 0.0, seed) for seed in range(1, 9)], config=cfg, device="cpu")
        stack = np.stack([v.image for v in views]).astype(np.float64)  # [seed, rows, cols]
        mean = stack.mean(axis=0)
        brightest = np.argsort(mean.ravel())[-20:]
        pixels = stack.reshape(len(views), -1)[:, brightest]
        contrast[version] = float(np.mean(pixels.std(axis=0) / pixels.mean(axis=0)))
    assert contrast["physical-2"] < 0.5 and contrast["physical"] > 0.7
