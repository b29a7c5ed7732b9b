"""Bathymetry from side scan: recover a seabed heightfield from views of a known sensor.

Two observers (``BathymetryConfig.observer``). 'model': the truth is a smooth random heightfield
(``truth_heights``) and its views (one pass, two opposite passes, or the six OID passes) are
rendered by the differentiable model itself, optionally times a fixed speckle field: the
inversion without model mismatch. 'renderer': the truth is the ordinary renderer's procedural
fBm seabed (``terrain.terrain_points``, sampled on the estimate's grid) and the views are the
ordinary renderer's physical model in its noiseless 'ideal' physics (no beam pattern, so the fit
runs without one): the inversion across two different renderers. From a flat
start, Adam descends the log-intensity misfit plus a smoothness prior
``smoothness_weight * mean(|grad h|^2)`` (slopes of neighbouring grid nodes). Scores: the height
RMSE and the correlation against the truth over the disc of radius ``patch_size_m / 2`` that
every view images, and the wall time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.physics.motion import PassMotion
from sonarsim.diff.fitting import Adam, gamma_speckle, log_misfit
from sonarsim.world.terrain import TerrainSpec, terrain_grid_size, terrain_points
from sonarsim.diff.forward import DiffConfig, DiffRenderer, DiffScene, flat_heights, scene_params

OBSERVERS = ("model", "renderer")
"""Who renders the observed views (``BathymetryConfig.observer``)."""
VIEW_SETS = {1: (0.0,), 2: (0.0, 180.0), 6: (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)}
"""Headings [deg] of each number of views: one pass, two opposite passes, the six OID passes."""


@dataclass(frozen=True)
class BathymetryConfig:
    """One bathymetry experiment (full size by default; the tests and the CPU run shrink it)."""

    image_size: int = 120
    """Pixels per side of each view (``SonarConfig.image_size``)."""
    grid_spacing_m: float = 0.1
    """Spacing of the height grid, truth and estimate alike [m]."""
    relief_rms_m: float = 0.05
    """RMS height of the true relief [m]."""
    relief_wavelength_m: float = 1.0
    """Correlation length of the true relief (Gaussian spectrum) [m]."""
    iterations: int = 300
    """Adam steps per experiment."""
    learning_rate_m: float = 0.004
    """Adam's step size [m]."""
    smoothness_weight: float = 0.01
    """Weight of the prior mean(|grad h|^2) against the log-intensity misfit."""
    speckle_looks: int = 0
    """Looks of a fixed gamma speckle field on the observed views (0: none, the expectation)."""
    view_counts: tuple[int, ...] = (1, 2, 6)
    """Experiments to run, by number of views (keys of ``VIEW_SETS``)."""
    observer: str = "model"
    """One of ``OBSERVERS``: 'model' (this model renders the views) or 'renderer' (the ordinary
    renderer's 'ideal' physical model over its procedural seabed, base wavelength twice
    ``relief_wavelength_m``, scaled to ``relief_rms_m``)."""
    seed: int = 0
    """Seed of the truth and the speckle."""

    def __post_init__(self) -> None:
        if self.observer not in OBSERVERS:
            raise ConfigError(f"observer must be one of {', '.join(OBSERVERS)} (got {self.observer!r})")
        for name in ("grid_spacing_m", "relief_rms_m", "relief_wavelength_m", "learning_rate_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0 (got {value!r})")
        for name, low in (("image_size", 4), ("iterations", 1), ("speckle_looks", 0)):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= low):
                raise ConfigError(f"{name} must be an integer >= {low} (got {getattr(self, name)!r})")
        if not (math.isfinite(self.smoothness_weight) and self.smoothness_weight >= 0):
            raise ConfigError(f"smoothness_weight must be >= 0 (got {self.smoothness_weight!r})")
        bad = [v for v in self.view_counts if v not in VIEW_SETS]
        if bad or not self.view_counts:
            raise ConfigError(f"view_counts must be among {sorted(VIEW_SETS)} (got {list(self.view_counts)})")

    def sonar(self) -> SonarConfig:
        """The sensor: the physical model at the OID geometry, without pass motion."""
        return SonarConfig.physical(image_size=self.image_size, motion=PassMotion())


def truth_heights(config: BathymetryConfig) -> np.ndarray:
    """A smooth random heightfield (white noise under a Gaussian spectrum), zero mean, RMS
    ``relief_rms_m``, float32 [n, n] on the grid of ``forward.flat_heights``."""
    grid = flat_heights(config.sonar(), config.grid_spacing_m)
    n = grid.shape[0]
    rng = np.random.default_rng(config.seed)
    k = np.fft.fftfreq(n, d=config.grid_spacing_m)
    kx, ky = np.meshgrid(k, k)
    spectrum = np.exp(-0.5 * (2 * np.pi) ** 2 * (kx**2 + ky**2) * (config.relief_wavelength_m / 2) ** 2)
    field = np.real(np.fft.ifft2(np.fft.fft2(rng.standard_normal((n, n))) * spectrum))
    field -= field.mean()
    return (field * config.relief_rms_m / field.std()).astype(np.float32)


def smoothness(heights: np.ndarray, spacing_m: float) -> tuple[float, np.ndarray]:
    """mean(|grad h|^2) over the grid's neighbour pairs, and its gradient (float64 like heights)."""
    dx = np.diff(heights, axis=1) / spacing_m
    dy = np.diff(heights, axis=0) / spacing_m
    count = dx.size + dy.size
    grad = np.zeros_like(heights, dtype=np.float64)
    grad[:, 1:] += 2 * dx / spacing_m
    grad[:, :-1] -= 2 * dx / spacing_m
    grad[1:, :] += 2 * dy / spacing_m
    grad[:-1, :] -= 2 * dy / spacing_m
    return float((np.sum(dx * dx) + np.sum(dy * dy)) / count), grad / count


def evaluation_mask(config: BathymetryConfig, shape) -> np.ndarray:
    """Grid nodes within the disc every view images (radius patch_size_m / 2), bool [n, n]."""
    n = shape[0]
    axis = (np.arange(n) - 0.5 * (n - 1)) * config.grid_spacing_m
    x, y = np.meshgrid(axis, axis)
    return np.hypot(x, y) <= config.sonar().patch_size_m / 2


def scores(config: BathymetryConfig, estimate: np.ndarray, truth: np.ndarray) -> dict:
    """Height RMSE [m], Pearson correlation, the mean offset (estimate - truth) [m] and the RMSE
    without it, over the evaluation disc."""
    mask = evaluation_mask(config, truth.shape)
    e, t = estimate[mask].astype(np.float64), truth[mask].astype(np.float64)
    corr = float(np.corrcoef(e, t)[0, 1]) if e.std() > 0 else 0.0
    offset = float(np.mean(e - t))
    return {"rmse_m": float(np.sqrt(np.mean((e - t) ** 2))), "correlation": corr, "mean_offset_m": offset,
            "rmse_without_offset_m": float(np.sqrt(np.mean((e - t - offset) ** 2)))}


def renderer_truth(config: BathymetryConfig, device: str):
    """The ordinary renderer's procedural seabed for the 'renderer' observer: its TerrainSpec,
    scaled to ``relief_rms_m`` over its grid, and its heights sampled (bilinearly) on the
    estimate's grid, float32 [n, n] [m]."""
    sonar = config.sonar()
    spacing = sonar.terrain_resolution_m
    size = terrain_grid_size(sonar.patch_size_m, spacing)

    def grid(amplitude_m):
        spec = TerrainSpec(kind="perlin", seed=config.seed, amplitude_m=amplitude_m,
                           wavelength_m=2.0 * config.relief_wavelength_m)
        return spec, terrain_points([spec], size, spacing, device).numpy().reshape(size, size, 3)[..., 2]

    _, unit = grid(1.0)
    spec, heights = grid(float(config.relief_rms_m / unit.std()))
    n = flat_heights(sonar, config.grid_spacing_m).shape[0]
    axis = (np.arange(n) - 0.5 * (n - 1)) * config.grid_spacing_m / spacing + 0.5 * (size - 1)
    u = np.clip(axis, 0.0, size - 1.0)
    i0 = np.minimum(u.astype(int), size - 2)
    f = u - i0
    rows = heights[i0] * (1 - f)[:, None] + heights[i0 + 1] * f[:, None]  # along y
    sampled = rows[:, i0] * (1 - f)[None, :] + rows[:, i0 + 1] * f[None, :]  # along x
    return spec, sampled.astype(np.float32)


def observe(config: BathymetryConfig, view_count: int, device: str) -> tuple[np.ndarray, np.ndarray]:
    """The truth on the estimate's grid (float32 [n, n] [m]) and its observed views (float32
    [view, ping, bin]) for ``config.observer``."""
    headings_deg = VIEW_SETS[view_count]
    if config.observer == "model":
        truth = truth_heights(config)
        renderer = DiffRenderer(config.sonar(), [math.radians(t) for t in headings_deg], DiffConfig(), device=device)
        observed = renderer.image(scene_params(DiffScene(truth, config.grid_spacing_m, target="none"), device,
                                               requires_grad=False))
    else:
        from sonarsim.world.scene import SceneSpec
        from sonarsim.world.targets import TargetSpec
        from sonarsim.oid.view import render_views

        terrain, truth = renderer_truth(config, device)
        hidden = TargetSpec("block", (0.1, 0.1, 0.1), burial_m=1.0)  # a scene needs a target: this one is buried
        scene = SceneSpec(target=hidden, terrain=terrain, mu_target=1.0, mu_seabed=1.0, specular=0.0, rms_slope=0.1)
        sonar = config.sonar().replace(physics="ideal")
        views = render_views([scene], [(0, t, config.seed) for t in headings_deg], config=sonar, device=device)
        observed = np.stack([v.image for v in views])
    speckle = gamma_speckle(observed.shape, config.speckle_looks, config.seed + 1)
    return truth, observed if speckle is None else (observed * speckle).astype(np.float32)


def invert(config: BathymetryConfig, view_count: int, truth: np.ndarray, observed: np.ndarray,
           device: str) -> tuple[dict, np.ndarray]:
    """Recover the heights from ``view_count`` observed views by gradient descent from flat.

    Returns:
        (result entry: scores against the truth, the flat start's RMSE, loss history and wall
        time; the estimate, float32 [n, n] [m]).
    """
    headings = [math.radians(t) for t in VIEW_SETS[view_count]]
    diff = DiffConfig(beam=config.observer == "model")
    renderer = DiffRenderer(config.sonar(), headings, diff, device=device)
    estimate = np.zeros(truth.shape, np.float64)
    params = scene_params(DiffScene(estimate.astype(np.float32), config.grid_spacing_m, target="none"), device)
    adam = Adam(np.full(truth.shape, config.learning_rate_m))
    history = []
    start = time.perf_counter()
    for step in range(config.iterations):
        params.heights.assign(estimate.astype(np.float32))
        misfit, _, grads = renderer.value_and_gradient(params, lambda image: log_misfit(image, observed))
        prior, prior_grad = smoothness(estimate, config.grid_spacing_m)
        grad = grads["heights"] + config.smoothness_weight * prior_grad
        estimate = adam.step(estimate, grad)
        if step % 10 == 0 or step == config.iterations - 1:
            history.append({"step": step, "misfit": misfit, "prior": prior})
    wall_s = time.perf_counter() - start
    mask = evaluation_mask(config, truth.shape)
    entry = {"view_count": view_count, "headings_deg": list(VIEW_SETS[view_count]), **scores(config, estimate, truth),
             "flat_start_rmse_m": float(np.sqrt(np.mean(truth[mask] ** 2))), "wall_s": wall_s, "history": history}
    return entry, estimate.astype(np.float32)
