"""Batched side scan rendering: many scenes resident on the device, many views in one launch.

``SideScanRenderer.build_scenes`` turns scene specs into two grouped meshes (all terrains, all
targets; one BVH group per scene, so a ray only traverses its own scene and every scene keeps its
own coordinates). ``SideScanRenderer.render`` casts every view's rays in one launch of
``dim=(view, ping * along_ray, fan_ray)`` and finalises images and labels in a second launch.
A single view (the CLI) is a batch of one through the same kernels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from . import _kernels
from .config import SonarConfig
from .errors import ConfigError
from .scene import SceneSpec
from .targets import target_mesh
from .terrain import terrain_faces, terrain_grid_size, terrain_heights_summary, terrain_points


def default_device() -> str:
    """CUDA where a GPU exists, else the CPU."""
    return "cuda:0" if wp.is_cuda_available() else "cpu"


def sonar_params(config: SonarConfig) -> _kernels.SonarParams:
    """Pack a config into the kernels' parameter struct (SI units, radians)."""
    p = _kernels.SonarParams()
    p.altitude_m = config.altitude_m
    p.closest_range_m = config.closest_range_m
    p.ping_count = config.image_size
    p.ping_spacing_m = config.pixel_size_m
    p.first_ping_m = -config.patch_size_m / 2 + config.pixel_size_m / 2
    p.bin_count = config.image_size
    p.bin_near_m = config.bin_window_m[0]
    p.bin_size_m = config.bin_size_m
    p.ground_range = int(config.range_mode == "ground")
    p.max_slant_range_m = config.max_slant_range_m
    p.rays_per_bin = config.rays_per_bin
    p.along_rays = config.along_track_rays
    p.beam_width_h_rad = math.radians(config.beam_width_horizontal_deg)
    p.full = int(config.physics == "full")
    p.beam_tilt_rad = math.radians(config.beam_tilt_deg)
    p.beam_width_v_rad = math.radians(config.beam_width_vertical_deg)
    p.absorption_db_per_m = config.absorption_db_per_m
    p.tvg_exponent = config.tvg_exponent
    p.texture_contrast = config.texture_contrast
    p.texture_wavelength_m = config.texture_wavelength_m
    p.use_texture_image = 0
    p.texture_extent_m = config.patch_size_m * math.sqrt(2.0)
    p.speckle_looks = config.speckle_looks if config.physics == "full" else 0
    p.noise_level = config.noise_level if config.physics == "full" else 0.0
    p.deterministic = int(config.deterministic)
    return p


@dataclass
class SceneBatch:
    """Scenes resident on a device: grouped meshes and per-scene arrays."""

    specs: list[SceneSpec]
    terrain_mesh: wp.Mesh
    target_mesh: wp.Mesh
    mu_target: wp.array
    mu_seabed: wp.array
    texture_seed: wp.array
    height_low_m: np.ndarray
    """Lowest point of each scene (terrain or target) [m], float32 [scene]."""
    height_high_m: np.ndarray
    """Highest point of each scene [m], float32 [scene]."""
    ground_height_m: np.ndarray
    """Terrain height under each target's centre [m], float32 [scene]."""
    triangle_count: int
    """Triangles in both meshes together."""

    def __len__(self) -> int:
        return len(self.specs)


@dataclass
class RenderedViews:
    """Outputs of one render call, on the renderer's device (valid until the next call)."""

    image: wp.array
    """float32 [view, ping, bin]: linear intensity; rows along-track, columns range."""
    labels: wp.array
    """uint8 [view, ping, bin]: 0 seabed, 1 target highlight, 2 shadow, 3 no data."""
    ray_count: int
    """Rays cast by this call (threads that traced a ray)."""


class SideScanRenderer:
    """Owns the device, the kernel parameters and the output buffers; renders batches of views.

    Example:
        >>> renderer = SideScanRenderer(SonarConfig(), device="cpu")
        >>> scenes = renderer.build_scenes([spec])
        >>> out = renderer.render(scenes, scene_index=[0], heading_rad=[0.0], seeds=[1])
    """

    def __init__(self, config: SonarConfig | None = None, *, device=None, texture: np.ndarray | None = None):
        """
        Args:
            config: sonar settings (defaults: the paper's OID geometry).
            device: Warp device ('cpu', 'cuda', 'cuda:0'); default CUDA where available.
            texture: optional user seabed reflectivity image, float [rows, cols], mean about 1,
                spanning ``patch_size_m * sqrt(2)`` on a side centred on the target; replaces
                the procedural texture.
        """
        self.config = config or SonarConfig()
        self.device = wp.get_device(device or default_device())
        self.params = sonar_params(self.config)
        if texture is not None:
            texture = np.asarray(texture, dtype=np.float32)
            if texture.ndim != 2 or min(texture.shape) < 2 or not np.all(np.isfinite(texture)) or texture.min() < 0:
                raise ConfigError("texture must be a finite, non-negative 2-D image of at least 2 x 2 pixels")
            self.params.use_texture_image = 1
        else:
            texture = np.ones((2, 2), dtype=np.float32)
        self.texture = wp.array(texture, dtype=float, device=self.device)
        self._capacity = 0

    # -- scenes ---------------------------------------------------------------------------
    def build_scenes(self, specs: list[SceneSpec]) -> SceneBatch:
        """Build the grouped terrain and target meshes of these scenes on the device."""
        if not specs:
            raise ConfigError("build_scenes needs at least one scene")
        cfg = self.config
        device = self.device
        count = len(specs)
        all_flat = all(s.terrain.kind == "flat" for s in specs)
        side_m = cfg.patch_size_m * math.sqrt(2.0) + 0.6
        # A flat seabed needs no tessellation: the same extent with two cells per side.
        resolution_m = side_m / 2 if all_flat else cfg.terrain_resolution_m
        grid_size = terrain_grid_size(cfg.patch_size_m, resolution_m)
        spacing_m = side_m / (grid_size - 1) if all_flat else resolution_m

        points = terrain_points([s.terrain for s in specs], grid_size, spacing_m, device)
        indices, groups = terrain_faces(count, grid_size, device)
        terrain = wp.Mesh(points=points, indices=indices, groups=groups)
        low, high, centre = terrain_heights_summary(points, count, grid_size, device)

        target_points, target_faces, target_groups = [], [], []
        offset = 0
        for s, spec in enumerate(specs):
            p, f = target_mesh(spec.target, ground_height_m=float(centre[s]))
            target_points.append(p)
            target_faces.append(f + offset)
            target_groups.append(np.full(len(f), s, dtype=np.int32))
            offset += len(p)
            low[s] = min(low[s], float(p[:, 2].min()))
            high[s] = max(high[s], float(p[:, 2].max()))
        target = wp.Mesh(
            points=wp.array(np.concatenate(target_points), dtype=wp.vec3, device=device),
            indices=wp.array(np.concatenate(target_faces).ravel(), dtype=int, device=device),
            groups=wp.array(np.concatenate(target_groups), dtype=int, device=device),
        )
        if np.any(high >= 0.9 * cfg.altitude_m):
            raise ConfigError(f"a scene reaches {high.max():.2f} m, too close to the sonar altitude {cfg.altitude_m} m")
        return SceneBatch(
            specs=list(specs),
            terrain_mesh=terrain,
            target_mesh=target,
            mu_target=wp.array([s.mu_target for s in specs], dtype=float, device=device),
            mu_seabed=wp.array([s.mu_seabed for s in specs], dtype=float, device=device),
            texture_seed=wp.array([s.texture_seed % (2**31) for s in specs], dtype=wp.uint32, device=device),
            height_low_m=low,
            height_high_m=high,
            ground_height_m=centre,
            triangle_count=int(indices.shape[0] // 3 + sum(len(f) for f in target_faces)),
        )

    # -- views ----------------------------------------------------------------------------
    def fan_extent(self, height_low_m: np.ndarray, height_high_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fan rays needed per view: rays before the window and rays in all.

        A ray can land in the image only if it meets something between the window's near and
        far slant ranges at a height inside the scene's [low, high]; that bounds its depression
        angle, hence the flat-seabed range it is aimed at.

        Returns:
            (fan_first, fan_count): int32 arrays shaped like the inputs.
        """
        cfg = self.config
        h = cfg.altitude_m
        u0, u1 = cfg.bin_window_m
        near_slant = math.hypot(u0, h) if cfg.range_mode == "ground" else u0
        far_slant = cfg.max_slant_range_m
        low = np.minimum(np.asarray(height_low_m, dtype=np.float64), 0.0)
        high = np.maximum(np.asarray(height_high_m, dtype=np.float64), 0.0)
        aim_near = h * near_slant / (h - low)
        aim_far = h * far_slant / (h - high)
        if cfg.range_mode == "ground":
            aim_near = np.sqrt(np.maximum(aim_near**2 - h * h, 0.0))
            aim_far = np.sqrt(aim_far**2 - h * h)
        step = cfg.bin_size_m / cfg.rays_per_bin
        before = np.ceil((u0 - aim_near) / step).astype(np.int64) + 1
        after = np.ceil((aim_far - u1) / step).astype(np.int64) + 1
        window = cfg.image_size * cfg.rays_per_bin
        return before.astype(np.int32), (before + window + after).astype(np.int32)

    def _buffers(self, view_count: int) -> None:
        if view_count <= self._capacity:
            return
        shape = (view_count, self.config.image_size, self.config.image_size)
        d = self.device
        self._energy = wp.zeros(shape, dtype=float, device=d)
        self._energy_fixed = wp.zeros(shape, dtype=wp.int64, device=d)
        self._hits = wp.zeros(shape, dtype=int, device=d)
        self._lost = wp.zeros(shape, dtype=int, device=d)
        self._image = wp.zeros(shape, dtype=float, device=d)
        self._labels = wp.zeros(shape, dtype=wp.uint8, device=d)
        self._capacity = view_count

    def render(self, scenes: SceneBatch, *, scene_index, heading_rad, seeds) -> RenderedViews:
        """Render views of resident scenes in one launch.

        Args:
            scenes: from ``build_scenes``.
            scene_index: int [view]: which scene each view looks at.
            heading_rad: float [view]: heading theta of each view's pass [rad].
            seeds: int [view]: speckle and noise seed of each view.

        Returns:
            RenderedViews whose arrays are [view, image_size, image_size] on the device.
        """
        scene_index = np.asarray(scene_index, dtype=np.int32)
        heading_rad = np.asarray(heading_rad, dtype=np.float64)
        seeds = np.asarray(seeds, dtype=np.int64)
        view_count = len(scene_index)
        if not (len(heading_rad) == view_count == len(seeds)) or view_count == 0:
            raise ConfigError("scene_index, heading_rad and seeds must be non-empty and of one length")
        if scene_index.min() < 0 or scene_index.max() >= len(scenes):
            raise ConfigError(f"scene_index must lie in [0, {len(scenes)})")
        if not np.all(np.isfinite(heading_rad)):
            raise ConfigError("heading_rad must be finite")
        # Reduce the heading once, in float64, so theta and theta + 360 deg cast the same rays.
        heading_rad = np.mod(heading_rad, 2 * math.pi)

        fan_first, fan_count = self.fan_extent(scenes.height_low_m[scene_index], scenes.height_high_m[scene_index])
        cfg = self.config
        d = self.device
        self._buffers(view_count)
        shape = (view_count, cfg.image_size, cfg.image_size)
        energy = self._energy[:view_count]
        energy_fixed = self._energy_fixed[:view_count]
        hits = self._hits[:view_count]
        lost = self._lost[:view_count]
        for a in (energy, energy_fixed, hits, lost):
            a.zero_()
        image = self._image[:view_count]
        labels = self._labels[:view_count]

        wp.launch(
            _kernels.cast_views,
            dim=(view_count, cfg.image_size * cfg.along_track_rays, int(fan_count.max())),
            inputs=[
                scenes.terrain_mesh.id,
                scenes.target_mesh.id,
                self.params,
                wp.array(scene_index, dtype=int, device=d),
                wp.array(heading_rad.astype(np.float32), dtype=float, device=d),
                wp.array(fan_first, dtype=int, device=d),
                wp.array(fan_count, dtype=int, device=d),
                scenes.mu_target,
                scenes.mu_seabed,
                scenes.texture_seed,
                self.texture,
            ],
            outputs=[energy, energy_fixed, hits, lost],
            device=d,
        )
        wp.launch(
            _kernels.finalize_views,
            dim=shape,
            inputs=[self.params, wp.array((seeds % (2**31)).astype(np.uint32), dtype=wp.uint32, device=d), energy, energy_fixed, hits, lost],
            outputs=[image, labels],
            device=d,
        )
        rays = int(fan_count.sum()) * cfg.image_size * cfg.along_track_rays
        return RenderedViews(image=image, labels=labels, ray_count=rays)
