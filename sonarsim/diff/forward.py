"""The differentiable forward model: a scene's parameters -> the physical model's intensity image.

What it renders: the calibrated intensity image of ``SonarConfig.physical()`` before speckle
(TVG removes spreading and absorption exactly, so what remains is backscatter per flat-seabed
area times the two-way beam pattern), or that image times a speckle field the caller fixes. Each
ping's ground line (the beam's axis; the horizontal beam's width enters as its mean two-way gain)
is sampled by elements evenly spaced in ground distance; the scene's height there is the seabed
grid's, or the posed target's 2.5-D top over it (``_kernels.surface_at``). An element returns
sigma(incidence) (``materials``: Lambert plus the Kirchhoff lobe, the physical model's own
``backscatter_per_area``) times its surface area, its soft visibility and the beam; its energy is
splatted into slant-range bins by a Gaussian of ``kernel_sigma_bins`` bins.

What the gradient means at shadow edges and silhouettes: the first-hit image is discontinuous
there (an element is seen or hidden), so its true derivative is zero almost everywhere and a
delta at the edge. This model's visibility is smooth (``soft_visibility``: a sigmoid of the soft
maximum of the line-of-sight margins, temperature ``tau_m``), and the target's footprint has soft
edges (``edge_m``): the gradient is the exact derivative of that smoothed image. As tau and the
edge width go to 0 the smoothed image tends to the hard one away from the edges, and the gradient
at an edge tends to the (unbounded) derivative of the edge's position; at finite tau it moves
edges, which is what makes shadows usable for fitting heights and poses.

Differentiable parameters (``SceneParams``): seabed heights (a grid), the target's pose
(x, y, yaw, pitch, roll) and dimensions, both materials' (mu, R^2, rms slope), the sensor's
altitude and beam tilt. The bins' slant ranges are the data's (fixed by the config's nominal
geometry): a change of altitude moves the scene within the window, as it would in a recording.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from sonarsim.physics.config import SonarConfig
from sonarsim.core.errors import ConfigError
from sonarsim.world.terrain import terrain_grid_size
from sonarsim.diff import _kernels

TARGET_KINDS = {"none": _kernels.TARGET_NONE, "box": _kernels.TARGET_BOX, "cylinder": _kernels.TARGET_CYLINDER}
"""Targets the model draws as a 2.5-D surface: a box (block) or a lying cylinder, or none."""


@dataclass(frozen=True)
class DiffConfig:
    """Smoothing and sampling of the differentiable model."""

    tau_m: float = 0.005
    """Temperature of the soft visibility: the line-of-sight height margin [m] over which an
    element fades from seen to shadowed (0 would be the hard first hit)."""
    gap_m: float = 0.15
    """Elements nearer than this along the ground line do not shadow [m]: a flat seabed's own
    neighbours sit just below its line of sight and would darken it at finite tau; a backslope
    is still hidden by its own crest beyond the gap, and within it by the facing term."""
    edge_m: float = 0.02
    """Width of the soft edges of the target's footprint [m]."""
    height_softness_m: float = 0.01
    """Width of the soft max(seabed, target top) [m]."""
    facing_width: float = 0.02
    """Width of the sigmoid in cos(incidence) that fades out facets turned away from the sonar."""
    elements_per_bin: int = 2
    """Ground-line elements per range bin."""
    kernel_sigma_bins: float = 0.5
    """Standard deviation of the splatting Gaussian [bins]."""
    beam: bool = True
    """Apply the vertical beam pattern and the horizontal beam's mean gain (False: the 'ideal' physics)."""

    def __post_init__(self) -> None:
        for name in ("tau_m", "gap_m", "edge_m", "height_softness_m", "facing_width", "kernel_sigma_bins"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ConfigError(f"{name} must be a finite number > 0 (got {value!r})")
        if not (isinstance(self.elements_per_bin, int) and self.elements_per_bin >= 1):
            raise ConfigError(f"elements_per_bin must be an integer >= 1 (got {self.elements_per_bin!r})")


@dataclass
class DiffScene:
    """A scene in the model's parameters (host values)."""

    heights_m: np.ndarray
    """float32 [rows, cols]: seabed heights on a grid centred on the origin, x along columns [m]."""
    grid_spacing_m: float
    """Spacing of the height grid [m]."""
    target: str = "box"
    """One of ``TARGET_KINDS``."""
    pose: tuple[float, ...] = (0.0, 0.0, 0.0, 0.0, 0.0)
    """x [m], y [m], yaw [rad], pitch [rad], roll [rad], as ``targets.TargetSpec`` (roll first)."""
    dims_m: tuple[float, ...] = (0.6, 0.4, 0.3)
    """Box: length, width, height; cylinder: length, diameter, (unused) [m]."""
    seabed_material: tuple[float, float, float] = (1.0, 0.0, 0.1)
    """(mu, R^2, rms slope) of the seabed in image units (``materials.Material``)."""
    target_material: tuple[float, float, float] = (5.0, 0.0, 0.1)
    """(mu, R^2, rms slope) of the target in image units."""
    altitude_m: float = 3.0
    """Height of the sonar above z = 0 [m]."""
    beam_tilt_rad: float = math.radians(15.0)
    """Depression of the vertical beam's axis [rad]."""

    def __post_init__(self) -> None:
        if self.target not in TARGET_KINDS:
            raise ConfigError(f"target must be one of {', '.join(TARGET_KINDS)} (got {self.target!r})")
        heights = np.asarray(self.heights_m)
        if heights.ndim != 2 or min(heights.shape) < 2:
            raise ConfigError(f"heights_m must be a 2-D grid of at least 2 x 2 (got shape {heights.shape})")


@dataclass
class SceneParams:
    """The differentiated parameters of a scene as Warp arrays (``requires_grad`` where asked)."""

    heights: wp.array
    """float32 [rows, cols] [m]."""
    pose: wp.array
    """float32 [5]: x, y [m], yaw, pitch, roll [rad]."""
    dims: wp.array
    """float32 [3] [m]."""
    materials: wp.array
    """float32 [2, 3]: seabed and target, each (mu, R^2, rms slope)."""
    sensor: wp.array
    """float32 [2]: altitude [m], beam tilt [rad]."""
    grid_spacing_m: float = 0.05
    target: str = "box"

    def arrays(self) -> dict[str, wp.array]:
        return {"heights": self.heights, "pose": self.pose, "dims": self.dims, "materials": self.materials,
                "sensor": self.sensor}


def scene_params(scene: DiffScene, device, *, requires_grad: bool = True) -> SceneParams:
    """Copy a scene's values to the device as differentiable arrays."""

    def arr(values, shape=None):
        data = np.asarray(values, dtype=np.float32)
        return wp.array(data if shape is None else data.reshape(shape), dtype=float, device=device,
                        requires_grad=requires_grad)

    dims = list(scene.dims_m) + [1.0] * (3 - len(scene.dims_m))
    return SceneParams(
        heights=arr(scene.heights_m),
        pose=arr(scene.pose),
        dims=arr(dims[:3]),
        materials=arr([scene.seabed_material, scene.target_material]),
        sensor=arr([scene.altitude_m, scene.beam_tilt_rad]),
        grid_spacing_m=float(scene.grid_spacing_m),
        target=scene.target,
    )


def flat_heights(config: SonarConfig, spacing_m: float) -> np.ndarray:
    """A flat seabed grid covering the patch in any heading (the ordinary renderer's extent) [m]."""
    size = terrain_grid_size(config.patch_size_m, spacing_m)
    return np.zeros((size, size), np.float32)


def along_beam_gain(config: SonarConfig) -> float:
    """Mean two-way horizontal beam gain over the ordinary renderer's along-track rays."""
    n = config.along_track_rays
    x = (np.arange(n) + 0.5) / n - 0.5  # psi / beam width
    return float(np.mean(np.exp(-2.7725887 * x * x) ** 2))


@dataclass
class RenderedDiff:
    """One forward pass: the image and the intermediate arrays the tape holds."""

    image: wp.array
    """float32 [view, ping, bin]: intensity (image units of ``materials.IMAGE_REFERENCE_DB``)."""
    visibility: wp.array
    """float32 [view, ping, element]: soft visibility of each ground-line element."""
    seabed_weight: wp.array
    """float32 [view, ping, bin]: splat weight of seabed elements in each bin."""
    seabed_visible: wp.array
    """float32 [view, ping, bin]: the same, times visibility (their ratio: the seen share)."""
    target_visible: wp.array
    """float32 [view, ping, bin]: splat weight of the target's elements times their visibility."""
    extras: dict = field(default_factory=dict)


class DiffRenderer:
    """Renders views of one scene with the differentiable model; call ``render`` inside a
    ``wp.Tape`` to differentiate.

    Args:
        config: the sonar (slant-range columns; its nominal altitude places the bins).
        heading_rad: float [view]: each view's heading [rad] (``view.render_views``' theta).
        diff: smoothing and sampling settings.
        device: Warp device.
    """

    def __init__(self, config: SonarConfig, heading_rad, diff: DiffConfig = DiffConfig(), *, device: str = "cpu"):
        if config.range_mode != "slant":
            raise ConfigError(f"range_mode must be 'slant' for the differentiable model (got {config.range_mode!r})")
        self.config = config
        self.diff = diff
        self.device = device
        self.heading_rad = np.asarray(heading_rad, dtype=np.float32).reshape(-1)
        if len(self.heading_rad) == 0:
            raise ConfigError("heading_rad must name at least one view")
        self.view_count = len(self.heading_rad)
        h = config.altitude_m
        half = config.patch_size_m / 2
        bin_near = config.bin_window_m[0]
        far = bin_near + config.image_size * config.bin_size_m
        ground_bin = config.bin_size_m * config.closest_range_m / math.hypot(config.closest_range_m, h)
        self.element_spacing_m = ground_bin / diff.elements_per_bin
        # nearest: the grid's corner in any heading; farthest: a point 1 m up seen at the far edge
        self.element_near_m = max(config.closest_range_m - half * math.sqrt(2.0) - 0.5, 0.5)
        top = min(1.0, 0.5 * h)
        element_far = math.sqrt(far * far - (h - top) ** 2) + 0.1
        self.element_count = int(math.ceil((element_far - self.element_near_m) / self.element_spacing_m))
        self.gap_elements = int(math.ceil(diff.gap_m / self.element_spacing_m))
        self.view_heading = wp.array(self.heading_rad, dtype=float, device=device)
        self.view_range = wp.array(np.full(self.view_count, config.closest_range_m, np.float32), dtype=float, device=device)
        self.view_bin_near = wp.array(np.full(self.view_count, bin_near, np.float32), dtype=float, device=device)

    def params(self, scene: SceneParams) -> _kernels.DiffParams:
        """The kernels' parameter struct for a scene."""
        cfg, diff = self.config, self.diff
        p = _kernels.DiffParams()
        p.ping_count = cfg.image_size
        p.ping_spacing_m = cfg.pixel_size_m
        p.first_ping_m = -cfg.patch_size_m / 2 + cfg.pixel_size_m / 2
        p.bin_count = cfg.image_size
        p.bin_size_m = cfg.bin_size_m
        p.element_count = self.element_count
        p.element_near_m = self.element_near_m
        p.element_spacing_m = self.element_spacing_m
        p.grid_spacing_m = scene.grid_spacing_m
        p.target_kind = TARGET_KINDS[scene.target]
        p.edge_m = diff.edge_m
        p.height_softness_m = diff.height_softness_m
        p.normal_step_m = 0.5 * min(diff.edge_m, scene.grid_spacing_m)
        p.tau_m = diff.tau_m
        p.gap_elements = self.gap_elements
        p.facing_width = diff.facing_width
        p.use_beam = int(diff.beam)
        p.beam_width_v_rad = math.radians(cfg.beam_width_vertical_deg)
        p.along_beam_gain = along_beam_gain(cfg)
        p.kernel_sigma_bins = diff.kernel_sigma_bins
        return p

    def render(self, scene: SceneParams, *, speckle: wp.array | None = None) -> RenderedDiff:
        """Launch the four kernels (recorded by an enclosing ``wp.Tape``).

        Args:
            scene: the parameters.
            speckle: float32 [view, ping, bin] multiplicative field (None: 1, the expectation).
        """
        p = self.params(scene)
        shape_e = (self.view_count, self.config.image_size, self.element_count)
        shape_b = (self.view_count, self.config.image_size, self.config.image_size)
        dev = self.device

        def buffer(shape):
            return wp.zeros(shape, dtype=float, device=dev, requires_grad=True)

        elevation, energy, slant, on_target, occlusion, visibility = (buffer(shape_e) for _ in range(6))
        image, seabed_weight, seabed_visible, target_visible = (buffer(shape_b) for _ in range(4))
        if speckle is None:
            speckle = wp.full(shape_b, 1.0, dtype=float, device=dev)
        elif tuple(speckle.shape) != shape_b:
            raise ConfigError(f"speckle must have shape {shape_b} (got {tuple(speckle.shape)})")
        wp.launch(_kernels.ground_elements, dim=shape_e, device=dev,
                  inputs=[p, scene.heights, scene.pose, scene.dims, scene.materials, scene.sensor,
                          self.view_heading, self.view_range],
                  outputs=[elevation, energy, slant, on_target])
        wp.launch(_kernels.occlusion_terms, dim=(*shape_e, self.element_count), device=dev, inputs=[p, elevation],
                  outputs=[occlusion])
        wp.launch(_kernels.soft_visibility, dim=shape_e, device=dev, inputs=[occlusion], outputs=[visibility])
        wp.launch(_kernels.splat_elements, dim=shape_e, device=dev,
                  inputs=[p, scene.sensor, self.view_bin_near, energy, visibility, slant, on_target, speckle],
                  outputs=[image, seabed_weight, seabed_visible, target_visible])
        return RenderedDiff(image, visibility, seabed_weight, seabed_visible, target_visible,
                            {"elevation": elevation, "energy": energy, "slant": slant, "on_target": on_target})

    def hard_labels(self, out: RenderedDiff) -> np.ndarray:
        """Labels in the ordinary renderer's rule (``_kernels.pixel_label``) from the splat weights,
        uint8 [view, ping, bin]: highlight where the seen target outweighs the seen seabed, else
        shadow where under half of the bin's seabed is seen, else seabed."""
        seabed_w = out.seabed_weight.numpy()
        seen = out.seabed_visible.numpy()
        target = out.target_visible.numpy()
        labels = np.zeros(seabed_w.shape, np.uint8)
        labels[seen < 0.5 * seabed_w] = 2
        labels[(target > 0) & (target >= seen)] = 1
        return labels

    def image(self, scene: SceneParams, **kwargs) -> np.ndarray:
        """The forward image alone, float32 [view, ping, bin] (no tape)."""
        return self.render(scene, **kwargs).image.numpy()

    def gradient(self, scene: SceneParams, image_adjoint: np.ndarray, **kwargs) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """The image and the gradient of sum(image * image_adjoint) with respect to each parameter.

        Args:
            scene: parameters whose arrays require gradients (``scene_params``).
            image_adjoint: float32 [view, ping, bin]: dLoss/dImage.

        Returns:
            (image float32 [view, ping, bin], {name: gradient shaped as the parameter}).
        """
        _, image, grads = self.value_and_gradient(scene, lambda image: (0.0, image_adjoint), **kwargs)
        return image, grads

    def value_and_gradient(self, scene: SceneParams, misfit, **kwargs) -> tuple[float, np.ndarray, dict[str, np.ndarray]]:
        """One forward and one backward pass of a loss of the image.

        Args:
            scene: parameters whose arrays require gradients (``scene_params``).
            misfit: image float32 [view, ping, bin] -> (loss, dLoss/dImage of the image's shape).

        Returns:
            (loss, image, {name: dLoss/dParameter shaped as the parameter}).
        """
        for array in scene.arrays().values():
            array.grad.zero_()
        tape = wp.Tape()
        with tape:
            out = self.render(scene, **kwargs)
        image = out.image.numpy()
        loss, image_adjoint = misfit(image)
        adjoint = wp.array(np.asarray(image_adjoint, dtype=np.float32), dtype=float, device=self.device)
        tape.backward(grads={out.image: adjoint})
        grads = {name: array.grad.numpy().copy() for name, array in scene.arrays().items()}
        tape.zero()
        return loss, image, grads
