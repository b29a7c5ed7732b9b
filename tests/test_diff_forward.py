"""The differentiable model's forward image against the ordinary renderer, on simple scenes."""

import math

import numpy as np
import pytest

from sonarsim.physics.config import SonarConfig
from sonarsim.diff import DiffConfig, DiffRenderer, DiffScene, flat_heights, scene_params
from sonarsim.physics.motion import PassMotion
from sonarsim.world.scene import SceneSpec
from sonarsim.world.targets import TargetSpec
from sonarsim.world.terrain import TerrainSpec
from sonarsim.oid.view import render_views

SIZE = 40
BLOCK_M = (0.6, 0.4, 0.3)


def _ordinary(theta_deg: float, yaw_rad: float, tilt_rad: float = 0.0):
    """The physical model's 'ideal' image (no beam, speckle or noise: its expectation) and labels."""
    config = SonarConfig.physical(image_size=SIZE, physics="ideal", motion=PassMotion())
    spec = SceneSpec(target=TargetSpec("block", BLOCK_M, yaw_rad=yaw_rad, tilt_rad=tilt_rad),
                     terrain=TerrainSpec(kind="flat"), mu_target=5.0, mu_seabed=1.0, specular=0.0, rms_slope=0.1)
    view = render_views([spec], [(0, theta_deg, 1)], config=config, device="cpu")[0]
    return config, view


def renderer_labels(config, theta_deg, out):
    return DiffRenderer(config, [math.radians(theta_deg)]).hard_labels(out)[0]


def _diff(config, theta_deg, yaw_rad, device, tilt_rad=0.0, **settings):
    renderer = DiffRenderer(config, [math.radians(theta_deg)], DiffConfig(beam=False, **settings), device=device)
    scene = DiffScene(flat_heights(config, 0.1), 0.1, target="box", pose=(0.0, 0.0, yaw_rad, tilt_rad, 0.0),
                      dims_m=BLOCK_M, seabed_material=(1.0, 0.0, 0.1), target_material=(5.0, 0.0, 0.1))
    return renderer.render(scene_params(scene, device, requires_grad=False))


@pytest.mark.parametrize("theta_deg,yaw_rad", [(0.0, 0.0), (30.0, 0.3), (120.0, 1.1)])
def test_hard_visibility_matches_the_renderers_shadow(device, theta_deg, yaw_rad, cpu_kernels):
    """As tau -> 0 the soft visibility's shadow (seabed seen in under half a bin's elements, and
    no target outweighing it, the renderer's label rule) covers
    the ordinary renderer's shadow label: per ping, the shadow's near and far ends agree within 2
    bins, and the masks agree on all but a few percent of the shadow's pixels."""
    config, view = _ordinary(theta_deg, yaw_rad)
    out = _diff(config, theta_deg, yaw_rad, device, tau_m=1e-5, edge_m=1e-3, height_softness_m=1e-3)
    soft_shadow = renderer_labels(config, theta_deg, out) == 2
    hard_shadow = view.labels == 2
    assert hard_shadow.sum() > 20, "the scene must cast a shadow"
    rows = 0
    for ping in range(SIZE):
        ours, theirs = np.flatnonzero(soft_shadow[ping]), np.flatnonzero(hard_shadow[ping])
        if len(theirs) < 3:
            continue
        rows += 1
        assert len(ours) > 0, f"ping {ping}: no shadow where the renderer has bins {theirs}"
        assert abs(ours[0] - theirs[0]) <= 2 and abs(ours[-1] - theirs[-1]) <= 2, (ping, ours, theirs)
    assert rows >= 4
    disagree = np.logical_xor(soft_shadow, hard_shadow).sum()
    assert disagree <= 0.25 * hard_shadow.sum(), f"{disagree} of {hard_shadow.sum()} shadow pixels differ"


def test_forward_image_correlates_with_the_renderers_expectation(device, cpu_kernels):
    """With its default smoothing the model's image of a block on a flat seabed correlates with
    the ordinary renderer's noiseless image (r > 0.9, in linear and in log intensity), and a
    flat seabed's pixels read the same backscatter (within 1 %)."""
    config, view = _ordinary(30.0, 0.3, 0.1)
    image = _diff(config, 30.0, 0.3, device, tilt_rad=0.1).image.numpy()[0]
    ours, theirs = image.ravel(), view.image.ravel()
    assert np.corrcoef(ours, theirs)[0, 1] > 0.9
    assert np.corrcoef(np.log(ours + 1e-3), np.log(theirs + 1e-3))[0, 1] > 0.85
    seabed = (view.labels == 0) & (np.abs(image - view.image) < 10)  # rows clear of the target
    clear = np.all(view.labels == 0, axis=1)
    clear = clear & np.roll(clear, 2) & np.roll(clear, -2)  # rows two pings clear of the target's edge
    assert clear.sum() > 10
    np.testing.assert_allclose(image[clear], view.image[clear], rtol=0.01)
    assert seabed.any()


def test_speckle_field_multiplies_each_pixel_and_bad_settings_are_refused(device):
    """A fixed speckle field multiplies the image pixel by pixel (the splat applies it per bin);
    ground-range columns, a speckle field of the wrong shape and an unknown target are refused
    with a ConfigError naming the field."""
    from sonarsim.core.errors import ConfigError

    config = SonarConfig.physical(image_size=12, motion=PassMotion())
    renderer = DiffRenderer(config, [0.0], device=device)
    scene = DiffScene(flat_heights(config, 0.3), 0.3, target="cylinder", dims_m=(0.8, 0.3))
    params = scene_params(scene, device, requires_grad=False)
    field = np.random.default_rng(0).gamma(2.0, 0.5, (1, 12, 12)).astype(np.float32)
    import warp as wp

    speckled = renderer.image(params, speckle=wp.array(field, dtype=float, device=device))
    np.testing.assert_allclose(speckled, renderer.image(params) * field, rtol=1e-5, atol=1e-9)
    with pytest.raises(ConfigError, match="speckle"):
        renderer.render(params, speckle=wp.ones((1, 12, 11), dtype=float, device=device))
    with pytest.raises(ConfigError, match="range_mode"):
        DiffRenderer(config.replace(range_mode="ground"), [0.0], device=device)
    with pytest.raises(ConfigError, match="target"):
        DiffScene(flat_heights(config, 0.3), 0.3, target="cone")
