"""Batched side scan rendering: many scenes resident on the device, many views in one launch.

``SideScanRenderer.build_scenes`` turns scene specs into two grouped meshes (all terrains, all
targets; one BVH group per scene, so a ray only traverses its own scene and every scene keeps its
own coordinates). ``SideScanRenderer.render`` casts every view's rays in one launch of
``dim=(view, ping * along_ray, fan_ray)`` and finalises images and labels in a second launch.
A single view (the CLI) is a batch of one through the same kernels.
"""

from __future__ import annotations

import math
import os
import time
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from sonarsim.physics import _heightfield, _kernels, _kernels_physical, pass_geometry
from sonarsim.physics.config import SonarConfig
from sonarsim.core.device import parse_device, terrain_query_for
from sonarsim.core.errors import ConfigError
from sonarsim.physics.materials import lobe_scale
from sonarsim.oid.render_stream import (
    PreparedScenes, ViewInputs, prepare_scenes, prepare_views, render_serial, render_stream,
)
from sonarsim.world.scene import SceneSpec
from sonarsim.world.terrain import (terrain_face_count, terrain_faces, terrain_grid_size, terrain_heights_summary,
                                    terrain_points)


def launch_split(launch, count: int, threads: int) -> None:
    """Run ``launch(a, b)`` over ``[0, count)``: in one call, or split over ``threads`` threads (a Warp
    CPU launch runs on one core; CUDA needs one launch)."""
    threads = min(threads, count)
    if threads <= 1:
        launch(0, count)
        return
    bounds = np.linspace(0, count, threads + 1).round().astype(int)
    with ThreadPoolExecutor(threads) as pool:
        list(pool.map(launch, bounds[:-1], bounds[1:]))


def default_device() -> str:
    """CUDA where a GPU exists (``cuda:0``), else the CPU: ``--device``'s default (sonarsim.core.device)."""
    return "cuda:0" if parse_device(None, cuda_available=wp.is_cuda_available) == "cuda" else "cpu"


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
    p.deterministic = int(config.deterministic)
    return p


@dataclass
class SceneBatch:
    """Scenes resident on a device: grouped meshes and per-scene arrays."""

    specs: list[SceneSpec]
    merged_mesh: wp.Mesh | None
    """Every scene's terrain and target in one mesh, one BVH group per scene; None until :attr:`mesh`
    first builds it where the heightfield query serves the kernels (they never read it then)."""
    terrain_face_count: int
    """Faces [0, terrain_face_count) are terrain, the rest targets."""
    mu_target: wp.array
    mu_seabed: wp.array
    texture_seed: wp.array
    terrain_low_m: np.ndarray
    """Lowest terrain point of each scene [m], float32 [scene]."""
    terrain_high_m: np.ndarray
    """Highest terrain point of each scene [m], float32 [scene]."""
    target_top_m: np.ndarray
    """Highest point of each target [m], float32 [scene]."""
    target_radius_m: np.ndarray
    """Horizontal distance of each target's farthest point from its centre [m], float32 [scene]."""
    ground_height_m: np.ndarray
    """Terrain height under each target's centre [m], float32 [scene]."""
    triangle_count: int
    """Triangles of all scenes."""
    build_timings: dict
    """Seconds spent building: host (target meshes), terrain (device, until its summary is read
    back), mesh (uploads and BVH; includes the device time only when the renderer profiles)."""
    specular: wp.array | None = None
    """Reflection coefficient R^2 of each target's specular lobe [image units] (physical model)."""
    two_slope2: wp.array | None = None
    """2 s^2 of each target's RMS slope s (physical model)."""
    heightfield: object = None
    """``_heightfield.Heightfield`` of the terrain grids, for the physical kernel (disabled: the BVH)."""
    target_mesh: wp.Mesh | None = None
    """The targets alone, one group per scene (only with the heightfield query)."""
    build_merged_mesh: Callable[[], wp.Mesh] | None = field(default=None, repr=False)
    """Builds :attr:`merged_mesh` on demand (where it was deferred)."""

    def __len__(self) -> int:
        return len(self.specs)

    @property
    def mesh(self) -> wp.Mesh:
        """The merged mesh, built on first use where it was deferred (the BVH path of a comparison, a test)."""
        if self.merged_mesh is None:
            self.merged_mesh = self.build_merged_mesh()
        return self.merged_mesh

    @property
    def scene_mesh_id(self) -> int:
        """The merged mesh's id for the kernels; 0 while it is deferred: with the heightfield query on,
        ``_heightfield.scene_query`` reads the heightfield and the targets' mesh, never this id."""
        if self.merged_mesh is None and self.heightfield is not None and self.heightfield.enabled:
            return 0
        return self.mesh.id


@dataclass
class RenderedViews:
    """Outputs of one render call, on the renderer's device (valid until the next call)."""

    image: wp.array
    """float32 [view, ping, bin]: linear intensity; rows along-track, columns range."""
    labels: wp.array
    """uint8 [view, ping, bin]: 0 seabed, 1 target highlight, 2 shadow, 3 no data."""
    ray_count: int
    """Rays cast by this call (threads that traced a ray)."""

    def to_torch(self):
        """(image, labels) as torch tensors sharing the device memory (zero copy)."""
        return wp.to_torch(self.image), wp.to_torch(self.labels)

    def numpy(self):
        """(image, labels) copied to host numpy arrays."""
        return self.image.numpy(), self.labels.numpy()


class SideScanRenderer:
    """Owns the device, the kernel parameters and the output buffers; renders batches of views.

    Example:
        >>> renderer = SideScanRenderer(SonarConfig(), device="cpu")
        >>> scenes = renderer.build_scenes([spec])
        >>> out = renderer.render(scenes, scene_index=[0], heading_rad=[0.0], seeds=[1])
    """

    def __init__(
        self,
        config: SonarConfig | None = None,
        *,
        device=None,
        texture: np.ndarray | None = None,
        bvh_constructor: str | None = None,
        cpu_threads: int | None = None,
        profile: bool = False,
        terrain_query: str | None = None,
    ):
        """
        Args:
            config: sonar settings (defaults: the paper's OID geometry).
            device: Warp device ('cpu', 'cuda', 'cuda:0'); default CUDA where available.
            texture: optional user seabed reflectivity image, float [rows, cols], mean about 1,
                spanning ``patch_size_m * sqrt(2)`` on a side centred on the target; replaces
                the procedural texture.
            bvh_constructor: Warp's BVH builder for the meshes ('sah', 'median', 'lbvh'; default
                Warp's choice for the device).
            cpu_threads: on the CPU, views are split over this many threads, each launching the
                kernels on its own views (a Warp CPU launch runs on one core and releases the
                GIL); default: all cores. Results do not depend on it.
            profile: synchronise after each build phase so that ``SceneBatch.build_timings``
                measure device time too (slower; for benchmarks).
            terrain_query: how the physical model's rays find the terrain: 'bvh' (one BVH over
                terrain and target) or 'heightfield' (a walk over the terrain's grid, the target
                through its own BVH: ``_heightfield``); default: 'heightfield' (about twice as
                fast on the CPU, 2.7 times on an H200). The two agree up to float rounding, so a
                store's bytes depend on it as they depend on the device kind. The legacy model
                always uses the BVH (its stores' bytes).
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
        self.bvh_constructor = bvh_constructor
        if terrain_query not in (None, "bvh", "heightfield"):
            raise ConfigError(f"terrain_query must be 'bvh' or 'heightfield' (got {terrain_query!r})")
        if terrain_query == "heightfield" and not self.config.is_physical:
            raise ConfigError("terrain_query 'heightfield' needs the physical model (physics_version 'physical-2')")
        self.terrain_query = terrain_query or terrain_query_for(self.config.physics_version)
        self.cpu_threads = max(1, cpu_threads or os.cpu_count() or 1)
        self.profile = profile
        self._capacity = 0
        self._pinned: dict[int, tuple[wp.array, wp.array]] = {}  # host copy slots of render_many (CUDA)
        self.host_copy_wait_s = 0.0
        """Seconds ``render_many`` has waited for device-to-host copies (CUDA; for profiles)."""

    # -- scenes ---------------------------------------------------------------------------
    prepare_scenes = staticmethod(prepare_scenes)
    """Host half of building (``render_stream.prepare_scenes``)."""

    def build_scenes(self, specs) -> SceneBatch:
        """Build one mesh holding every scene's terrain and target on the device.

        Args:
            specs: scene specs, or the result of ``prepare_scenes``.
        """
        prepared = specs if isinstance(specs, PreparedScenes) else prepare_scenes(specs)
        specs = prepared.specs
        cfg = self.config
        device = self.device
        count = len(specs)
        all_flat = all(s.terrain.kind == "flat" for s in specs)
        side_m = cfg.patch_size_m * math.sqrt(2.0) + 0.6
        # A flat seabed needs no tessellation: the same extent with two cells per side.
        resolution_m = side_m / 2 if all_flat else cfg.terrain_resolution_m
        grid_size = terrain_grid_size(cfg.patch_size_m, resolution_m)
        spacing_m = side_m / (grid_size - 1) if all_flat else resolution_m
        start = time.perf_counter()
        host_s = prepared.host_s
        top = prepared.target_top_m.copy()
        radius = prepared.target_radius_m

        points = terrain_points([s.terrain for s in specs], grid_size, spacing_m, device)
        low, high, centre = terrain_heights_summary(points, count, grid_size, device)
        top += centre  # each target rests on the seabed height under its centre
        sync_s = time.perf_counter() - start

        terrain_faces_n = terrain_face_count(count, grid_size)
        target_p = prepared.target_points.copy()
        target_p[:, 2] += centre[prepared.vertex_scene]
        target_g = prepared.target_groups

        def merged_mesh() -> wp.Mesh:
            """One mesh: terrain vertices and faces first (made on the device), targets appended."""
            indices, groups = terrain_faces(count, grid_size, device)
            terrain_vertices = points.shape[0]
            target_f = prepared.target_faces + terrain_vertices
            all_points = wp.empty(terrain_vertices + len(target_p), dtype=wp.vec3, device=device)
            all_indices = wp.empty(indices.shape[0] + len(target_f), dtype=int, device=device)
            all_groups = wp.empty(terrain_faces_n + len(target_g), dtype=int, device=device)
            wp.copy(all_points, points)
            wp.copy(all_points, wp.array(target_p, dtype=wp.vec3, device=device), dest_offset=terrain_vertices)
            wp.copy(all_indices, indices)
            wp.copy(all_indices, wp.array(target_f, dtype=int, device=device), dest_offset=indices.shape[0])
            wp.copy(all_groups, groups)
            wp.copy(all_groups, wp.array(target_g, dtype=int, device=device), dest_offset=terrain_faces_n)
            return wp.Mesh(points=all_points, indices=all_indices, groups=all_groups, bvh_constructor=self.bvh_constructor)

        by_heightfield = self.terrain_query == "heightfield"
        # With the heightfield query the kernels never read the merged BVH: it is built only if asked for
        # (on a CPU its SAH build took 3.3 s of a 1,024-scene batch, more than the batch's rendering).
        mesh = None if by_heightfield else merged_mesh()
        heightfield, target_mesh = _heightfield.build_heightfield(
            by_heightfield, points, count, grid_size, spacing_m, low, high, int(terrain_faces_n),
            target_p, prepared.target_faces, target_g, prepared.vertex_scene, device)
        if self.profile:
            wp.synchronize_device(device)
        mesh_s = time.perf_counter() - start - sync_s
        if np.any(top >= 0.9 * cfg.altitude_m) or np.any(high >= 0.9 * cfg.altitude_m):
            raise ConfigError(f"a scene reaches {max(top.max(), high.max()):.2f} m, too close to the sonar altitude {cfg.altitude_m} m")
        return SceneBatch(
            specs=list(specs),
            merged_mesh=mesh,
            terrain_face_count=int(terrain_faces_n),
            mu_target=wp.array([s.mu_target for s in specs], dtype=float, device=device),
            mu_seabed=wp.array([s.mu_seabed for s in specs], dtype=float, device=device),
            texture_seed=wp.array([s.texture_seed % (2**31) for s in specs], dtype=wp.uint32, device=device),
            terrain_low_m=low,
            terrain_high_m=high,
            target_top_m=top,
            target_radius_m=radius,
            ground_height_m=centre,
            triangle_count=int(terrain_faces_n + len(target_g)),
            build_timings={"host_s": host_s, "terrain_s": sync_s, "mesh_s": mesh_s},
            specular=wp.array([s.specular for s in specs], dtype=float, device=device),
            two_slope2=wp.array([2.0 * s.rms_slope**2 for s in specs], dtype=float, device=device),
            heightfield=heightfield,
            target_mesh=target_mesh,
            build_merged_mesh=merged_mesh,
        )

    # -- views ----------------------------------------------------------------------------
    def fan_extent(self, scenes: SceneBatch, scene_index: np.ndarray):
        """Fan rays needed per view: those before the window, and all of them.

        A ray can land in the image only if it meets something between the window's near and far
        slant ranges; the lowest and highest terrain and the target's top and horizontal extent
        bound its depression angle, hence the flat-seabed range it is aimed at. Rays are indexed
        by aimed range, uniformly spaced, rays_per_bin to a bin.

        Returns:
            (fan_first, fan_count): int32 [view] each.
        """
        cfg = self.config
        h = cfg.altitude_m
        u0, u1 = cfg.bin_window_m
        near_slant = math.hypot(u0, h) if cfg.range_mode == "ground" else u0
        far_slant = cfg.max_slant_range_m
        low = np.minimum(scenes.terrain_low_m[scene_index].astype(np.float64), 0.0)
        high = np.maximum(scenes.terrain_high_m[scene_index].astype(np.float64), 0.0)
        top = np.maximum(scenes.target_top_m[scene_index].astype(np.float64), high)
        # Farthest ground range of the target from the track, and the slant range of its top there.
        far_ground = math.sqrt(max(far_slant**2 - h * h, 0.0))
        target_ground = np.minimum(cfg.closest_range_m + scenes.target_radius_m[scene_index], far_ground)
        target_slant = np.minimum(np.hypot(target_ground, h - top), far_slant)

        def to_bin_coordinate(aim_slant):
            return np.sqrt(np.maximum(aim_slant**2 - h * h, 0.0)) if cfg.range_mode == "ground" else aim_slant

        aim_near = to_bin_coordinate(h * near_slant / (h - low))
        aim_terrain_far = to_bin_coordinate(h * far_slant / (h - high))
        aim_far = np.maximum(to_bin_coordinate(h * target_slant / (h - top)), aim_terrain_far)
        step = cfg.bin_size_m / cfg.rays_per_bin
        before = np.ceil((u0 - aim_near) / step).astype(np.int64) + 1
        after = np.ceil((aim_far - u1) / step).astype(np.int64) + 1
        window = cfg.image_size * cfg.rays_per_bin
        as_int = lambda a: a.astype(np.int32)  # noqa: E731
        return as_int(before), as_int(before + window + after)

    def _buffers(self, view_count: int) -> None:
        if view_count <= self._capacity:
            return
        shape = (view_count, self.config.image_size, self.config.image_size)
        d = self.device
        self._energy = wp.zeros(shape, dtype=float, device=d)
        self._energy_fixed = wp.zeros(shape, dtype=wp.int64, device=d)
        # the coherent (specular) returns of the physical model, apart from the diffuse ones
        self._specular = wp.zeros(shape if self.config.is_physical else (1, 1, 1), dtype=float, device=d)
        self._specular_fixed = wp.zeros(shape if self.config.is_physical else (1, 1, 1), dtype=wp.int64, device=d)
        self._hits = wp.zeros(shape, dtype=int, device=d)
        self._lost = wp.zeros(shape, dtype=int, device=d)
        self._image = wp.zeros(shape, dtype=float, device=d)
        self._labels = wp.zeros(shape, dtype=wp.uint8, device=d)
        self._capacity = view_count

    def _check_views(self, scenes: SceneBatch, scene_index, heading_rad, seeds, noise_level):
        """``render``'s per-view arguments as arrays, checked; headings reduced to [0, 2 pi)."""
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
        if noise_level is None:
            noise_level = np.full(view_count, self.config.noise_level, dtype=np.float32)
        noise_level = np.asarray(noise_level, dtype=np.float32)
        if noise_level.shape != (view_count,) or not np.all(np.isfinite(noise_level)) or noise_level.min() < 0:
            raise ConfigError("noise_level must hold one finite value >= 0 per view")
        return scene_index, heading_rad, seeds, noise_level

    def _launch_split(self, launch, view_count: int) -> None:
        launch_split(launch, view_count, self.cpu_threads if self.device.is_cpu else 1)

    def render(self, scenes: SceneBatch, *, scene_index, heading_rad, seeds, noise_level=None, views=None) -> RenderedViews:
        """Render views of resident scenes in one launch.

        Args:
            scenes: from ``build_scenes``.
            scene_index: int [view]: which scene each view looks at.
            heading_rad: float [view]: heading theta of each view's pass [rad].
            seeds: int [view]: speckle and noise seed of each view.
            noise_level: float [view]: mean additive noise intensity of each view (the full
                physics only); None: the config's ``noise_level`` for every view.
            views: the physical model's per-view host work made ahead (``render_stream.prepare_views``
                of these seeds), or None to make it here.

        Returns:
            RenderedViews whose arrays are [view, image_size, image_size] on the device.
        """
        inputs = self.upload_views(scenes, scene_index=scene_index, heading_rad=heading_rad, seeds=seeds,
                                   noise_level=noise_level, views=views)
        return self.launch(scenes, inputs)

    def upload_views(self, scenes: SceneBatch, *, scene_index, heading_rad, seeds, noise_level=None, views=None) -> ViewInputs:
        """``render``'s first half: the views' arguments checked, their pass geometry and fan extents
        computed on the host and copied to the device (on the current stream). Arguments as ``render``'s."""
        scene_index, heading_rad, seeds, noise_level = self._check_views(scenes, scene_index, heading_rad, seeds, noise_level)
        cfg = self.config
        d = self.device
        extra = {}
        if cfg.is_physical:
            if views is None or not np.array_equal(views.seeds, seeds):
                views = prepare_views(cfg, seeds)
            fan_first, fan_count = pass_geometry.fan_extent(
                cfg, views.geometry, scenes.terrain_low_m[scene_index], scenes.terrain_high_m[scene_index],
                scenes.target_top_m[scene_index], scenes.target_radius_m[scene_index])
            extra = {"geometry": wp.array(views.geometry, dtype=float, device=d),
                     "ping_motion": wp.array(views.ping_motion, dtype=float, device=d),
                     "floor": wp.array(views.floor, dtype=float, device=d)}
        else:
            fan_first, fan_count = self.fan_extent(scenes, scene_index)
        return ViewInputs(
            view_count=len(scene_index),
            fan_count_host=fan_count,
            scene=wp.array(scene_index, dtype=int, device=d),
            heading=wp.array(heading_rad.astype(np.float32), dtype=float, device=d),
            fan_first=wp.array(fan_first, dtype=int, device=d),
            fan_count=wp.array(fan_count, dtype=int, device=d),
            seed=wp.array((seeds % (2**31)).astype(np.uint32), dtype=wp.uint32, device=d),
            noise=wp.array(noise_level, dtype=float, device=d),  # read by the full physics only
            **extra,
        )

    def launch(self, scenes: SceneBatch, inputs: ViewInputs) -> RenderedViews:
        """``render``'s second half: the launches over uploaded views (no host work, no host copy)."""
        view_count = inputs.view_count
        cfg = self.config
        d = self.device
        self._buffers(view_count)
        energy = self._energy[:view_count]
        energy_fixed = self._energy_fixed[:view_count]
        hits = self._hits[:view_count]
        lost = self._lost[:view_count]
        for a in (energy, energy_fixed, hits, lost):
            a.zero_()
        image = self._image[:view_count]
        labels = self._labels[:view_count]
        fan_count = inputs.fan_count_host
        if cfg.is_physical:
            return self._render_physical(scenes, inputs)
        view_scene, view_heading, view_fan_first, view_fan_count = inputs.scene, inputs.heading, inputs.fan_first, inputs.fan_count
        view_seed, view_noise = inputs.seed, inputs.noise

        def launch(a: int, b: int) -> None:
            """Cast and finalise views [a, b): every per-view array is sliced alike."""
            wp.launch(
                _kernels.cast_views,
                dim=(b - a, cfg.image_size * cfg.along_track_rays, int(fan_count[a:b].max())),
                inputs=[
                    scenes.scene_mesh_id,
                    scenes.terrain_face_count,
                    self.params,
                    view_scene[a:b],
                    view_heading[a:b],
                    view_fan_first[a:b],
                    view_fan_count[a:b],
                    scenes.mu_target,
                    scenes.mu_seabed,
                    scenes.texture_seed,
                    self.texture,
                ],
                outputs=[energy[a:b], energy_fixed[a:b], hits[a:b], lost[a:b]],
                device=d,
            )
            wp.launch(
                _kernels.finalize_views,
                dim=(b - a, cfg.image_size, cfg.image_size),
                inputs=[self.params, view_seed[a:b], view_noise[a:b], energy[a:b], energy_fixed[a:b], hits[a:b], lost[a:b]],
                outputs=[image[a:b], labels[a:b]],
                device=d,
            )

        self._launch_split(launch, view_count)
        rays = int(fan_count.sum()) * cfg.image_size * cfg.along_track_rays
        return RenderedViews(image=image, labels=labels, ray_count=rays)

    def _render_physical(self, scenes, inputs) -> RenderedViews:
        """``launch`` for the physical model (``_kernels_physical``): per-view pass geometry and noise floor."""
        cfg = self.config
        d = self.device
        view_count, fan_count = inputs.view_count, inputs.fan_count_host
        view_scene, view_heading, view_fan_first, view_fan_count = inputs.scene, inputs.heading, inputs.fan_first, inputs.fan_count
        view_seed, view_noise = inputs.seed, inputs.noise
        view_geometry, view_ping_motion, floor = inputs.geometry, inputs.ping_motion, inputs.floor
        params = self.params  # max_slant_range_m unused: each view casts to its own far edge
        terrain = scenes.heightfield if scenes.heightfield is not None else _heightfield.disabled()
        spill = pass_geometry.pulse_spill(cfg)
        cell_pings, cell_bins = pass_geometry.speckle_cell(cfg)
        energy, energy_fixed = self._energy[:view_count], self._energy_fixed[:view_count]
        specular, specular_fixed = self._specular[:view_count], self._specular_fixed[:view_count]
        for a in (specular, specular_fixed):
            a.zero_()
        hits, lost = self._hits[:view_count], self._lost[:view_count]
        image, labels = self._image[:view_count], self._labels[:view_count]
        # version 'physical' renders as its stores were made: radar-form lobe, one incoherent sum, clipping
        coherent = int(cfg.physics_version != "physical")
        lobe = lobe_scale(cfg.physics_version)
        saturation = cfg.saturation if cfg.physics_version == "physical" else _kernels_physical.NO_SATURATION

        def launch(a: int, b: int) -> None:
            """Cast and finalise views [a, b): every per-view array is sliced alike."""
            wp.launch(
                _kernels_physical.cast_views_physical,
                dim=(b - a, cfg.image_size * cfg.along_track_rays, int(fan_count[a:b].max())),
                inputs=[scenes.scene_mesh_id, terrain, scenes.terrain_face_count, params, lobe, coherent, view_scene[a:b], view_heading[a:b],
                        view_fan_first[a:b], view_fan_count[a:b], view_geometry[a:b], view_ping_motion[a:b],
                        scenes.mu_target, scenes.specular, scenes.two_slope2, scenes.mu_seabed, scenes.texture_seed,
                        self.texture],
                outputs=[energy[a:b], energy_fixed[a:b], specular[a:b], specular_fixed[a:b], hits[a:b], lost[a:b]],
                device=d,
            )
            wp.launch(
                _kernels_physical.finalize_views_physical,
                dim=(b - a, cfg.image_size, cfg.image_size),
                inputs=[params, saturation, spill, cell_pings, cell_bins, coherent, view_seed[a:b], view_noise[a:b], floor[a:b],
                        energy[a:b], energy_fixed[a:b], specular[a:b], specular_fixed[a:b], hits[a:b], lost[a:b]],
                outputs=[image[a:b], labels[a:b]],
                device=d,
            )

        self._launch_split(launch, view_count)
        rays = int(fan_count.sum()) * cfg.image_size * cfg.along_track_rays
        return RenderedViews(image=image, labels=labels, ray_count=rays)

    def render_many(self, jobs, *, pipelined: bool = True):
        """Render a stream of batches, the host work of later batches (target meshes, pass
        geometry, uploads) overlapping the device's rendering of the current one
        (``render_stream.render_stream``; ``pipelined=False``: one batch after another, the same bytes).

        Args:
            jobs: iterable of (specs, scene_index, heading_rad, seeds) or (specs, scene_index,
                heading_rad, seeds, noise_level), as for ``build_scenes`` and ``render``; specs may
                be ``PreparedScenes`` made ahead (``prepare_scenes``, ``render_stream.prepare_job``).

        Yields:
            (image, labels) numpy arrays [view, rows, cols] per job, in order: the caller's own
            (copies of the renderer's buffers, which later batches fill again).
        """
        return render_stream(self, jobs) if pipelined else render_serial(self, jobs)
