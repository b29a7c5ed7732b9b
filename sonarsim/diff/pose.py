"""Target pose and size refinement: recover a target's yaw, pitch and dimensions from its six OID views.

Each target (boxes and lying cylinders in turn, sizes from ``targets.CLASS_SHAPES``' block and
cylinder ranges, materials from ``materials.MATERIALS``: by default concrete blocks and steel
cylinders, on sand) is seen in the six OID passes (headings 0, 60, ..., 300 deg) by the differentiable model,
optionally times a fixed speckle field, or (``observer`` 'renderer') by the ordinary renderer's
physical model in its noiseless 'ideal' physics, whose targets are meshes (the fit then runs
without the beam pattern, as 'ideal' has none). From the truth plus seeded noise (the first estimate a
detector would give) Adam descends the log-intensity misfit over yaw, pitch and the dimensions;
position and roll are known. Errors are taken modulo the body's symmetry: (yaw + pi, -pitch) is
the same pose of a box or a cylinder.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.physics.materials import MATERIALS
from sonarsim.physics.motion import PassMotion
from sonarsim.world.targets import CLASS_SHAPES, TargetSpec
from sonarsim.diff.fitting import Adam, gamma_speckle, log_misfit, percentile_summary
from sonarsim.diff.forward import DiffConfig, DiffRenderer, DiffScene, flat_heights, scene_params
from sonarsim.world.scene import SceneSpec
from sonarsim.world.terrain import TerrainSpec

OID_HEADINGS_DEG = (0.0, 60.0, 120.0, 180.0, 240.0, 300.0)
KINDS = (("box", "block"), ("cylinder", "cylinder"))
"""(model target, class whose size ranges it takes), drawn in turn."""
MIN_DIM_M = 0.05


@dataclass(frozen=True)
class PoseConfig:
    """One refinement experiment (full size by default; the tests and the CPU run shrink it)."""

    target_count: int = 100
    """Targets to refine."""
    image_size: int = 120
    """Pixels per side of each view."""
    iterations: int = 150
    """Adam steps per target."""
    learning_rate_rad: float = 0.01
    """Adam's step for yaw and pitch [rad]."""
    learning_rate_m: float = 0.005
    """Adam's step for the dimensions [m]."""
    yaw_noise_deg: float = 8.0
    """Standard deviation of the first estimate's yaw error [deg]."""
    pitch_noise_deg: float = 3.0
    """Standard deviation of the first estimate's pitch error [deg]."""
    dims_noise: float = 0.1
    """Standard deviation of the first estimate's relative dimension errors."""
    max_pitch_deg: float = 8.0
    """True pitch is uniform in +-this [deg]."""
    speckle_looks: int = 0
    """Looks of a fixed gamma speckle field on the observed views (0: none, the expectation)."""
    converged_yaw_deg: float = 2.0
    """A target counts as converged with yaw within this [deg], ..."""
    converged_pitch_deg: float = 1.0
    """... pitch within this [deg] ..."""
    converged_dims: float = 0.05
    """... and every dimension within this relative error."""
    observer: str = "model"
    """Who renders the observed views: 'model' (this model) or 'renderer' (the ordinary renderer,
    'ideal' physics, the target as its mesh)."""
    box_material: str = "concrete"
    """Material of the boxes (a key of ``materials.MATERIALS``)."""
    cylinder_material: str = "steel"
    """Material of the cylinders (a key of ``materials.MATERIALS``)."""
    seed: int = 0
    """Seed of the targets, the first estimates and the speckle."""

    def __post_init__(self) -> None:
        for name in ("box_material", "cylinder_material"):
            if getattr(self, name) not in MATERIALS:
                raise ConfigError(f"{name} must be one of {', '.join(MATERIALS)} (got {getattr(self, name)!r})")
        if self.observer not in ("model", "renderer"):
            raise ConfigError(f"observer must be 'model' or 'renderer' (got {self.observer!r})")
        for name, low in (("target_count", 1), ("image_size", 4), ("iterations", 1), ("speckle_looks", 0)):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= low):
                raise ConfigError(f"{name} must be an integer >= {low} (got {getattr(self, name)!r})")
        for name in ("learning_rate_rad", "learning_rate_m", "converged_yaw_deg", "converged_pitch_deg", "converged_dims"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"{name} must be a finite number > 0 (got {getattr(self, name)!r})")
        for name in ("yaw_noise_deg", "pitch_noise_deg", "dims_noise", "max_pitch_deg"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ConfigError(f"{name} must be a finite number >= 0 (got {getattr(self, name)!r})")

    def sonar(self) -> SonarConfig:
        """The sensor: the physical model at the OID geometry, without pass motion."""
        return SonarConfig.physical(image_size=self.image_size, motion=PassMotion())


def draw_target(config: PoseConfig, index: int) -> dict:
    """Target ``index``'s truth and first estimate, from its own seed stream."""
    rng = np.random.default_rng([config.seed, index])
    kind, class_name = KINDS[index % len(KINDS)]
    material = config.box_material if kind == "box" else config.cylinder_material
    ranges = CLASS_SHAPES[class_name].dim_ranges_m
    dims = [float(rng.uniform(lo, hi)) for lo, hi in ranges]
    yaw = float(rng.uniform(0.0, math.pi))
    pitch = float(rng.uniform(-1.0, 1.0) * math.radians(config.max_pitch_deg))
    start = {
        "yaw_rad": yaw + float(rng.normal() * math.radians(config.yaw_noise_deg)),
        "pitch_rad": pitch + float(rng.normal() * math.radians(config.pitch_noise_deg)),
        "dims_m": [max(d * (1.0 + float(rng.normal() * config.dims_noise)), MIN_DIM_M) for d in dims],
    }
    return {"index": index, "target": kind, "material": material,
            "truth": {"yaw_rad": yaw, "pitch_rad": pitch, "dims_m": dims}, "start": start}


def pose_errors(estimate: dict, truth: dict) -> dict:
    """Yaw and pitch errors [deg] modulo the (yaw + pi, -pitch) symmetry, relative dimension errors."""
    best = None
    for flip in (0, 1):
        yaw = estimate["yaw_rad"] + flip * math.pi
        pitch = -estimate["pitch_rad"] if flip else estimate["pitch_rad"]
        d_yaw = (yaw - truth["yaw_rad"] + math.pi) % (2 * math.pi) - math.pi
        d_pitch = pitch - truth["pitch_rad"]
        if best is None or abs(d_yaw) < abs(best[0]):
            best = (d_yaw, d_pitch)
    dims = [e / t - 1.0 for e, t in zip(estimate["dims_m"], truth["dims_m"])]
    return {"yaw_deg": math.degrees(best[0]), "pitch_deg": math.degrees(best[1]), "dims_rel": dims,
            "dims_rel_max": max(abs(d) for d in dims)}


def _scene(config: PoseConfig, draw: dict, pose: dict) -> DiffScene:
    sonar = config.sonar()
    target = MATERIALS[draw["material"]]
    seabed = MATERIALS["sand"]
    dims = list(pose["dims_m"]) + [1.0] * (3 - len(pose["dims_m"]))
    return DiffScene(flat_heights(sonar, 0.25), 0.25, target=draw["target"],
                     pose=(0.0, 0.0, pose["yaw_rad"], pose["pitch_rad"], 0.0), dims_m=tuple(dims),
                     seabed_material=(seabed.lambert, seabed.specular, seabed.rms_slope),
                     target_material=(target.lambert, target.specular, target.rms_slope))


def _renderer_views(config: PoseConfig, draw: dict, device: str) -> np.ndarray:
    """The ordinary renderer's six OID views of the true target, float32 [6, ping, bin]."""
    from sonarsim.oid.view import render_views

    class_name = dict(KINDS)[draw["target"]]
    truth = draw["truth"]
    material = MATERIALS[draw["material"]]
    spec = SceneSpec(target=TargetSpec(class_name, tuple(truth["dims_m"]), yaw_rad=truth["yaw_rad"], tilt_rad=truth["pitch_rad"]),
                     terrain=TerrainSpec(kind="flat"), mu_target=material.lambert, mu_seabed=MATERIALS["sand"].lambert,
                     specular=material.specular, rms_slope=material.rms_slope, target_material=draw["material"])
    views = render_views([spec], [(0, t, config.seed) for t in OID_HEADINGS_DEG], config=config.sonar().replace(physics="ideal"),
                         device=device)
    return np.stack([v.image for v in views])


def refine_target(config: PoseConfig, draw: dict, renderer: DiffRenderer, device: str) -> dict:
    """Refine one target from its first estimate; its result entry (truth, start, estimate, errors)."""
    n_dims = len(draw["truth"]["dims_m"])
    if config.observer == "model":
        observed = renderer.image(scene_params(_scene(config, draw, draw["truth"]), device, requires_grad=False))
    else:
        observed = _renderer_views(config, draw, device)
    speckle = gamma_speckle(observed.shape, config.speckle_looks, config.seed * 100003 + draw["index"])
    if speckle is not None:
        observed = observed * speckle
    x = np.array([draw["start"]["yaw_rad"], draw["start"]["pitch_rad"], *draw["start"]["dims_m"]], np.float64)
    adam = Adam(np.array([config.learning_rate_rad] * 2 + [config.learning_rate_m] * n_dims))
    params = scene_params(_scene(config, draw, draw["start"]), device)
    start = time.perf_counter()
    loss = math.nan
    for _ in range(config.iterations):
        params.pose.assign(np.array([0.0, 0.0, x[0], x[1], 0.0], np.float32))
        params.dims.assign(np.array(list(x[2:]) + [1.0] * (3 - n_dims), np.float32))
        loss, _, grads = renderer.value_and_gradient(params, lambda image: log_misfit(image, observed))
        grad = np.concatenate([grads["pose"][2:4], grads["dims"][:n_dims]])
        x = adam.step(x, grad)
        x[2:] = np.maximum(x[2:], MIN_DIM_M)
    estimate = {"yaw_rad": float(x[0]), "pitch_rad": float(x[1]), "dims_m": [float(d) for d in x[2:]]}
    final = pose_errors(estimate, draw["truth"])
    converged = (abs(final["yaw_deg"]) <= config.converged_yaw_deg and abs(final["pitch_deg"]) <= config.converged_pitch_deg
                 and final["dims_rel_max"] <= config.converged_dims)
    return {**draw, "estimate": estimate, "initial_errors": pose_errors(draw["start"], draw["truth"]),
            "errors": final, "converged": bool(converged), "final_misfit": float(loss),
            "wall_s": time.perf_counter() - start}


def make_renderer(config: PoseConfig, device: str) -> DiffRenderer:
    """The six OID views' renderer (shared by every target; no beam pattern against the 'renderer' observer)."""
    return DiffRenderer(config.sonar(), [math.radians(t) for t in OID_HEADINGS_DEG], DiffConfig(beam=config.observer == "model"),
                        device=device)


def summarise(entries: list[dict]) -> dict:
    """Median and 90th percentile errors, before and after, and the share converged."""
    out = {"target_count": len(entries), "converged_share": float(np.mean([e["converged"] for e in entries]))}
    for when, key in (("initial", "initial_errors"), ("final", "errors")):
        out[when] = {
            "yaw_deg": percentile_summary([e[key]["yaw_deg"] for e in entries]),
            "pitch_deg": percentile_summary([e[key]["pitch_deg"] for e in entries]),
            "dims_rel_max": percentile_summary([e[key]["dims_rel_max"] for e in entries]),
        }
    return out
