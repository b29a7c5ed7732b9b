"""Gradients of the differentiable model against central finite differences.

Each case perturbs one parameter group along a seeded random direction d and compares the
tape's directional derivative grad . d with (L(x + h d) - L(x - h d)) / 2h, where L is the image
weighted by fixed random weights. Warp's kernels here run in float32, so the step h is chosen
well above float32's relative rounding of L (1e-7 of a sum of a few thousand pixels gives a
difference quotient good to about 1e-4 at these steps) and well below the model's smoothing
scales (tau_m, edge_m of 20 to 50 mm; h is 1 to 2 mm or mrad), so that the truncation error
(h / scale)^2 is of order 1e-3. Tolerance: 1 % relative error of the directional derivative.
"""

import math

import numpy as np
import pytest

from sonarsim.physics.config import SonarConfig
from sonarsim.diff import DiffConfig, DiffRenderer, DiffScene, scene_params

TOLERANCE = 0.01
SMOOTH = DiffConfig(tau_m=0.02, edge_m=0.05, height_softness_m=0.02, gap_m=0.15)


def _scene(target: str, rng: np.random.Generator) -> DiffScene:
    spacing = 0.25
    heights = (0.04 * rng.standard_normal((19, 19))).astype(np.float32)
    dims = (0.8, 0.5, 0.4) if target == "box" else (0.9, 0.4, 1.0)
    return DiffScene(heights, spacing, target=target, pose=(0.05, -0.1, 0.4, 0.12, 0.06), dims_m=dims,
                     seabed_material=(1.0, 0.0, 0.1), target_material=(4.0, 0.6, 0.2),
                     altitude_m=3.0, beam_tilt_rad=math.radians(15.0))


def _check(device: str, target: str, group: str, step: float, seed: int = 0):
    rng = np.random.default_rng(seed)
    config = SonarConfig.physical(image_size=16)
    renderer = DiffRenderer(config, [0.3, 0.3 + math.pi], SMOOTH, device=device)
    scene = _scene(target, rng)
    params = scene_params(scene, device)
    weights = rng.uniform(0.0, 1.0, (2, 16, 16)).astype(np.float32)
    image, grads = renderer.gradient(params, weights)
    base = params.arrays()[group].numpy()
    direction = rng.standard_normal(base.shape).astype(np.float32)
    if group == "materials":  # relative steps: mu, R^2 and the slope differ in scale
        direction *= base
    analytic = float(np.sum(grads[group].astype(np.float64) * direction))

    def loss(sign: float) -> float:
        shifted = scene_params(scene, device, requires_grad=False)
        shifted.arrays()[group].assign((base + sign * step * direction).astype(np.float32))
        return float(np.sum(renderer.image(shifted).astype(np.float64) * weights))

    numeric = (loss(1.0) - loss(-1.0)) / (2.0 * step)
    assert abs(numeric) > 1e-6, f"{group}: the image does not depend on it (finite difference {numeric})"
    error = abs(analytic - numeric) / abs(numeric)
    assert error < TOLERANCE, f"{group} ({target}): tape {analytic:.6g} vs finite difference {numeric:.6g} ({error:.2%})"


@pytest.mark.parametrize("target,group,step", [
    pytest.param("box", "heights", 2e-3, id="heights"),
    pytest.param("box", "pose", 2e-3, id="box-pose"),
    pytest.param("box", "dims", 2e-3, id="box-dims"),
    pytest.param("cylinder", "pose", 2e-3, id="cylinder-pose"),
    pytest.param("cylinder", "dims", 2e-3, id="cylinder-dims"),
    pytest.param("box", "materials", 2e-3, id="materials"),
    pytest.param("box", "sensor", 1e-3, id="altitude-tilt"),
])
def test_gradient_matches_finite_differences(device, target, group, step):
    """The tape's gradient of a weighted image, along a random direction, is within 1 % of the
    central finite difference, for every differentiated parameter group."""
    _check(device, target, group, step)


def test_each_sensor_and_pose_component_has_its_own_gradient(device):
    """Altitude and tilt, and each pose component alone, match their finite differences (a
    random direction could hide one wrong component behind a large correct one)."""
    rng = np.random.default_rng(1)
    config = SonarConfig.physical(image_size=16)
    renderer = DiffRenderer(config, [0.3], SMOOTH, device=device)
    scene = _scene("box", rng)
    params = scene_params(scene, device)
    weights = rng.uniform(0.0, 1.0, (1, 16, 16)).astype(np.float32)
    _, grads = renderer.gradient(params, weights)
    for group, count in (("sensor", 2), ("pose", 5)):
        base = params.arrays()[group].numpy()
        for k in range(count):
            step = 1e-3
            values = []
            for sign in (1.0, -1.0):
                shifted = scene_params(scene, device, requires_grad=False)
                moved = base.copy()
                moved[k] += sign * step
                shifted.arrays()[group].assign(moved)
                values.append(float(np.sum(renderer.image(shifted).astype(np.float64) * weights)))
            numeric = (values[0] - values[1]) / (2 * step)
            analytic = float(grads[group][k])
            assert abs(analytic - numeric) <= TOLERANCE * abs(numeric) + 1e-4, f"{group}[{k}]: {analytic} vs {numeric}"
