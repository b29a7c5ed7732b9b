"""Rendering survey lines block by block over terrain tiles (see ``swath`` for the model).

``SwathRenderer.render_line`` walks a line in blocks of ``block_pings`` pings. For each block it
builds one mesh: the tile of the world terrain grid under the block's swath (its bounding box,
heights from ``swath_kernels.tile_heights``) and the targets whose footprint meets it; casts both
sides' fans of every ping in one launch (``swath_kernels.cast_swath``); and finalises pixels and
labels with the OID views' own kernel (``_kernels.finalize_views``, one "view" per ping and side,
seeded per ping so that speckle does not depend on the blocking). Device memory holds one block.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import warp as wp

from sonarsim.physics import _kernels, _kernels_physical
from sonarsim.physics.materials import lobe_scale
from sonarsim.survey import _kernels as swath_kernels
from sonarsim.oid.render import default_device, launch_split, sonar_params
from sonarsim.survey.spec import FLAT_TILE_SPACING_M, SurveySpec, SwathConfig, line_navigation, ping_seeds
from sonarsim.world.targets import target_mesh
from sonarsim.world.terrain import HEIGHTMAP_KIND

@dataclass
class SwathBlock:
    """Pings ``[first_ping, first_ping + len)`` of a line, copied to the host."""

    first_ping: int
    image: np.ndarray
    """float32 [ping, side, bin]: linear intensity; side 0 port, 1 starboard; bin 0 at the sonar."""
    labels: np.ndarray
    """uint8 [ping, side, bin]: 0 seabed, 1 target highlight, 2 shadow, 3 no data."""
    tile_vertices: int
    """Vertices of the block's terrain tile."""
    ray_count: int
    """Rays cast for the block."""
    render_s: float = 0.0
    """Wall time of the block's tile, casts and finalisation, up to the device's completion [s]."""
    copy_s: float = 0.0
    """Wall time of the copies of its pixels and labels to the host (and the labels' nadir fix) [s]."""


@dataclass
class _HostTarget:
    points: np.ndarray  # float32 [P, 3] world frame
    faces: np.ndarray  # int32 [F, 3]
    x_m: float
    y_m: float
    radius_m: float
    top_m: float
    mu: float
    specular: float
    rms_slope: float


class SwathRenderer:
    """Renders a survey's lines; owns the device, the kernel parameters and one block's buffers.

    Example:
        >>> renderer = SwathRenderer(SwathConfig(), spec, device="cpu")
        >>> for block in renderer.render_line(0): ...
    """

    def __init__(self, config: SwathConfig, spec: SurveySpec, *, device=None, cpu_threads: int | None = None,
                 aim_window_m: tuple[float, float] | None = None, side: int | None = None,
                 ground_band_m: tuple[float, float] | None = None):
        """
        Args:
            config: sonar and sampling.
            spec: the survey (lines, targets, seabed, seed).
            device: Warp device ('cpu', 'cuda', 'cuda:0'); default CUDA where available.
            cpu_threads: on the CPU, each block's pings are cast by this many threads (a Warp CPU
                launch runs on one core); results do not depend on it. Default: all cores.
            aim_window_m: cast only the rays aimed (on the flat seabed) at slant ranges in
                [near, far) [m]: for a crop around one target (``swath_views``); bins outside get
                no rays. Default: the whole swath.
            side: cast one side only (0 port, 1 starboard; the other stays empty). Default: both.
            ground_band_m: the ground ranges [near, far] [m] from the track that the terrain tiles
                must cover (rays aimed inside ``aim_window_m`` land there). Default: [0, range_m].
        """
        self.config = config
        self.spec = spec
        self.device = wp.get_device(device or default_device())
        self.cpu_threads = max(1, cpu_threads or os.cpu_count() or 1)
        self.terrain = spec.resolved_terrain()
        self.heightmap = self.terrain.heightmap() if self.terrain.kind == HEIGHTMAP_KIND else None
        self.flat = self.heightmap is None and (self.terrain.kind == "flat" or self.terrain.amplitude_m == 0.0)
        self.tile_spacing_m = FLAT_TILE_SPACING_M if self.flat else config.terrain_resolution_m
        self.texture_seed = spec.texture_seed()
        self.params = self._sonar_params()
        self.targets = self._host_targets()
        relief_top = float(self.heightmap.height_m.max()) if self.heightmap is not None else self.terrain.amplitude_m
        top = max([t.top_m for t in self.targets], default=0.0) + (0.0 if self.flat else relief_top)
        self._top_m = top
        lowest = config.altitude_m - config.motion.heave_m - top
        first_bin, end_bin = max(0, int(math.floor(0.9 * lowest / config.bin_size_m))), config.bin_count
        if aim_window_m is not None:
            first_bin = max(first_bin, int(math.floor(aim_window_m[0] / config.bin_size_m)))
            end_bin = max(first_bin + 1, min(end_bin, int(math.ceil(aim_window_m[1] / config.bin_size_m))))
        self.swath_params = self._swath_params(first_bin, end_bin)
        self.sides = (0, 1) if side is None else (int(side),)
        self.swath_params.first_side = self.sides[0]
        self.ground_band_m = (0.0, config.range_m) if ground_band_m is None else tuple(map(float, ground_band_m))
        self.texture = wp.array(np.ones((2, 2), np.float32), dtype=float, device=self.device)
        self._allocate()

    # -- setup ----------------------------------------------------------------------------------
    def _sonar_params(self) -> _kernels.SonarParams:
        cfg = self.config
        p = sonar_params(cfg.sonar_config())
        # One "view" of finalize_views is one ping of one side: a single row of bin_count bins.
        p.ping_count = 1
        p.bin_count = cfg.bin_count
        p.bin_near_m = 0.0
        p.bin_size_m = cfg.bin_size_m
        p.ground_range = 0
        p.max_slant_range_m = cfg.range_m
        return p

    def _swath_params(self, first_bin: int, end_bin: int) -> swath_kernels.SwathParams:
        cfg = self.config
        s = swath_kernels.SwathParams()
        s.bin_count = cfg.bin_count
        s.bin_size_m = cfg.bin_size_m
        s.fan_first_bin = min(first_bin, cfg.bin_count - 1)
        s.fan_count = (end_bin - s.fan_first_bin) * cfg.rays_per_bin
        s.rays_per_bin = cfg.rays_per_bin
        s.along_rays = cfg.along_track_rays
        s.max_slant_m = cfg.bin_count * cfg.bin_size_m
        s.beam_width_h_rad = math.radians(cfg.beam_width_horizontal_deg)
        s.beam_tilt_rad = math.radians(cfg.beam_tilt_deg)
        s.beam_width_v_rad = math.radians(cfg.beam_width_vertical_deg)
        s.absorption_db_per_m = cfg.absorption_db_per_m
        s.tvg_exponent = cfg.tvg_exponent
        s.reference_range_m = cfg.reference_range_m
        s.full = int(cfg.physics == "full")
        s.deterministic = int(cfg.deterministic)
        s.coherent = int(cfg.physics_version != "legacy")
        s.lobe_scale = lobe_scale(cfg.physics_version) if s.coherent else 1.0
        return s

    def seabed_heights(self, xy_m: np.ndarray) -> np.ndarray:
        """Height of the relief at points, float32 [P] [m] for float [P, 2] (x, y)."""
        xy = np.asarray(xy_m, np.float32).reshape(-1, 2)
        if self.flat or len(xy) == 0:
            return np.zeros(len(xy), np.float32)
        if self.heightmap is not None:
            return self.heightmap.sample(xy[:, 0], xy[:, 1])
        t = self.terrain
        out = wp.zeros(len(xy), dtype=float, device=self.device)
        wp.launch(swath_kernels.seabed_heights_at, dim=len(xy),
                  inputs=[wp.uint32(t.seed), float(t.amplitude_m), float(t.wavelength_m), float(t.persistence),
                          int(t.octaves), wp.array(xy, dtype=wp.vec2, device=self.device)],
                  outputs=[out], device=self.device)
        return out.numpy()

    def _host_targets(self) -> list[_HostTarget]:
        targets = self.spec.targets
        ground = self.seabed_heights(np.array([[t.x_m, t.y_m] for t in targets], np.float64).reshape(-1, 2))
        out = []
        for t, z in zip(targets, ground):
            points, faces = target_mesh(t.target, ground_height_m=float(z))
            radius = float(np.hypot(points[:, 0], points[:, 1]).max())
            points = points + np.array([t.x_m, t.y_m, 0.0], np.float32)
            out.append(_HostTarget(points, faces, t.x_m, t.y_m, radius, float(points[:, 2].max() - z), t.mu,
                                   t.specular, t.rms_slope))
        return out

    def _allocate(self) -> None:
        cfg, d = self.config, self.device
        shape = (cfg.block_pings * 2, 1, cfg.bin_count)
        self._energy = wp.zeros(shape, dtype=float, device=d)
        self._energy_fixed = wp.zeros(shape, dtype=wp.int64, device=d)
        # physics 'physical-2': the coherent (specular) part apart; 'legacy' never writes it (one bin)
        coherent_shape = shape if self.swath_params.coherent else (shape[0], 1, 1)
        self._specular = wp.zeros(coherent_shape, dtype=float, device=d)
        self._specular_fixed = wp.zeros(coherent_shape, dtype=wp.int64, device=d)
        self._noise_floor = wp.zeros((shape[0], coherent_shape[2]), dtype=float, device=d)
        self._hits = wp.zeros(shape, dtype=int, device=d)
        self._lost = wp.zeros(shape, dtype=int, device=d)
        self._image = wp.zeros(shape, dtype=float, device=d)
        self._labels = wp.zeros(shape, dtype=wp.uint8, device=d)
        self._noise = wp.full(cfg.block_pings * 2, float(cfg.noise_level), dtype=float, device=d)

    # -- tiles ----------------------------------------------------------------------------------
    def tile_bounds(self, x_m: np.ndarray, y_m: np.ndarray, heading_rad: np.ndarray, pitch_rad: np.ndarray):
        """World-grid index box ``(ix0, iy0, columns, rows)`` of the seabed a block of pings can see:
        every ping's swath (the ground band, ``[0, range_m]`` by default, on each side cast) plus the
        along-track reach of the horizontal beam and the pitch at full range, and two grid cells."""
        cfg = self.config
        reach = cfg.range_m
        port_x, port_y = -np.sin(heading_rad), np.cos(heading_rad)
        xs, ys = [], []
        for side in self.sides:
            sign = 1.0 if side == 0 else -1.0
            for ground in self.ground_band_m:
                xs.append(x_m + sign * ground * port_x)
                ys.append(y_m + sign * ground * port_y)
        xs, ys = np.concatenate(xs), np.concatenate(ys)
        spread = math.radians(cfg.beam_width_horizontal_deg) / 2 + float(np.abs(pitch_rad).max(initial=0.0))
        margin = reach * math.sin(min(spread, math.pi / 4)) + 2.0 * self.tile_spacing_m
        sp = self.tile_spacing_m
        ix0 = int(math.floor((xs.min() - margin) / sp))
        iy0 = int(math.floor((ys.min() - margin) / sp))
        ix1 = int(math.ceil((xs.max() + margin) / sp))
        iy1 = int(math.ceil((ys.max() + margin) / sp))
        return ix0, iy0, ix1 - ix0 + 1, iy1 - iy0 + 1

    def _tile_mesh(self, bounds):
        """The block's mesh: the terrain tile, then the targets that reach into it."""
        ix0, iy0, columns, rows = bounds
        d, t, sp = self.device, self.terrain, self.tile_spacing_m
        vertex_count = columns * rows
        face_count = 2 * (columns - 1) * (rows - 1)
        x0, y0 = ix0 * sp, iy0 * sp
        x1, y1 = (ix0 + columns - 1) * sp, (iy0 + rows - 1) * sp
        inside = [h for h in self.targets
                  if x0 - h.radius_m <= h.x_m <= x1 + h.radius_m and y0 - h.radius_m <= h.y_m <= y1 + h.radius_m]
        target_points = np.concatenate([h.points for h in inside]) if inside else np.zeros((0, 3), np.float32)
        offsets = np.cumsum([0] + [len(h.points) for h in inside])
        target_faces = (np.concatenate([h.faces + o for h, o in zip(inside, offsets)]) + vertex_count
                        if inside else np.zeros((0, 3), np.int32))
        face_target = (np.concatenate([np.full(len(h.faces), i, np.int32) for i, h in enumerate(inside)])
                       if inside else np.zeros(1, np.int32))
        mu = np.array([h.mu for h in inside] or [1.0], np.float32)
        specular = np.array([h.specular for h in inside] or [0.0], np.float32)
        two_slope2 = np.array([2.0 * h.rms_slope**2 for h in inside] or [1.0], np.float32)

        points = wp.empty(vertex_count + len(target_points), dtype=wp.vec3, device=d)
        indices = wp.empty(3 * face_count + target_faces.size, dtype=int, device=d)
        wp.launch(swath_kernels.tile_heights, dim=(rows, columns),
                  inputs=[wp.uint32(t.seed), 0.0 if self.flat else float(t.amplitude_m), float(t.wavelength_m),
                          float(t.persistence), int(t.octaves), ix0, iy0, columns, sp],
                  outputs=[points], device=d)
        if self.heightmap is not None:  # a user's bathymetry: the same world grid, heights from the map
            gx, gy = np.meshgrid(np.arange(ix0, ix0 + columns) * sp, np.arange(iy0, iy0 + rows) * sp)
            grid = np.stack([gx, gy, self.heightmap.sample(gx, gy)], axis=-1).astype(np.float32).reshape(-1, 3)
            wp.copy(points, wp.array(grid, dtype=wp.vec3, device=d), count=vertex_count)
        wp.launch(swath_kernels.tile_faces, dim=(rows - 1, columns - 1), inputs=[columns], outputs=[indices], device=d)
        if inside:
            wp.copy(points, wp.array(target_points, dtype=wp.vec3, device=d), dest_offset=vertex_count)
            wp.copy(indices, wp.array(target_faces.ravel().astype(np.int32), dtype=int, device=d),
                    dest_offset=3 * face_count)
        mesh = wp.Mesh(points=points, indices=indices)
        materials = [wp.array(values, dtype=float, device=d) for values in (mu, specular, two_slope2)]
        return mesh, face_count, wp.array(face_target, dtype=int, device=d), materials

    # -- lines ----------------------------------------------------------------------------------
    def render_line(self, line_index: int, *, first_ping: int = 0, ping_count: int | None = None,
                    block_pings: int | None = None) -> Iterator[SwathBlock]:
        """Render pings ``[first_ping, first_ping + ping_count)`` of a line, block by block.

        Args:
            line_index: which line of the survey.
            first_ping, ping_count: a part of the line (default: all of it).
            block_pings: pings per block (default and maximum: the config's ``block_pings``).

        Yields:
            SwathBlock per block, in ping order.
        """
        nav = line_navigation(self.spec, self.config, line_index)
        total = len(nav)
        ping_count = total - first_ping if ping_count is None else ping_count
        if first_ping < 0 or ping_count < 1 or first_ping + ping_count > total:
            raise ValueError(f"pings [{first_ping}, {first_ping + ping_count}) outside the line's {total}")
        step = min(block_pings or self.config.block_pings, self.config.block_pings)
        for a in range(first_ping, first_ping + ping_count, step):
            b = min(a + step, first_ping + ping_count)
            yield self._render_block(line_index, nav, a, b)

    def _render_block(self, line_index: int, nav, a: int, b: int) -> SwathBlock:
        started = time.perf_counter()
        cfg, d, s = self.config, self.device, self.swath_params
        n = b - a
        bounds = self.tile_bounds(nav.x_m[a:b], nav.y_m[a:b], nav.heading_rad[a:b], nav.pitch_rad[a:b])
        mesh, terrain_faces, face_target, target_materials = self._tile_mesh(bounds)
        position = np.stack([nav.x_m[a:b], nav.y_m[a:b], nav.altitude_m[a:b]], axis=1).astype(np.float32)
        arrays = [wp.array(position, dtype=wp.vec3, device=d)] + [
            wp.array(getattr(nav, name)[a:b].astype(np.float32), dtype=float, device=d)
            for name in ("heading_rad", "roll_rad", "pitch_rad")]
        views = 2 * n
        outputs = [self._energy[:views], self._energy_fixed[:views], self._specular[:views],
                   self._specular_fixed[:views], self._hits[:views], self._lost[:views]]
        for out in outputs:
            out.zero_()
        rays_per_ping = s.fan_count * s.along_rays

        def cast(i0: int, i1: int) -> None:
            wp.launch(swath_kernels.cast_swath, dim=(i1 - i0, len(self.sides), rays_per_ping),
                      inputs=[mesh.id, terrain_faces, self.params, s, *(x[i0:i1] for x in arrays), face_target,
                              *target_materials, float(self.spec.mu_seabed), wp.uint32(self.texture_seed),
                              self.texture],
                      outputs=[o[2 * i0:2 * i1] for o in outputs], device=d)

        launch_split(cast, n, self.cpu_threads if d.is_cpu else 1)
        seeds = wp.array(ping_seeds(self.spec, line_index, a, n), dtype=wp.uint32, device=d)
        image, labels = self._image[:views], self._labels[:views]
        if s.coherent:  # the physical model's finalisation: Rician glints over exponential speckle, no clipping
            wp.launch(_kernels_physical.finalize_views_physical, dim=(views, 1, cfg.bin_count),
                      inputs=[self.params, _kernels_physical.NO_SATURATION, 0.0, 1, 1, 1, seeds, self._noise[:views],
                              self._noise_floor[:views], *outputs], outputs=[image, labels], device=d)
        else:
            energy, energy_fixed, _, _, hits, lost = outputs
            wp.launch(_kernels.finalize_views, dim=(views, 1, cfg.bin_count),
                      inputs=[self.params, seeds, self._noise[:views], energy, energy_fixed, hits, lost],
                      outputs=[image, labels], device=d)
        wp.synchronize_device(d)
        rendered = time.perf_counter()
        labels_host = _host_copy(labels).reshape(n, 2, cfg.bin_count)
        # Bins wholly nearer than the seabed below the vehicle are the water column (the nadir
        # gap): no echo can come from there, so they hold no data rather than a shadow.
        water = (np.arange(1, cfg.bin_count + 1) * cfg.bin_size_m)[None, :] < nav.altitude_m[a:b, None] - self._top_m
        labels_host[water[:, None, :] & (labels_host == _kernels.LABEL_SHADOW)] = _kernels.LABEL_NO_DATA
        image_host = _host_copy(image).reshape(n, 2, cfg.bin_count)
        return SwathBlock(
            first_ping=a,
            image=image_host,
            labels=labels_host,
            tile_vertices=bounds[2] * bounds[3],
            ray_count=n * len(self.sides) * rays_per_ping,
            render_s=rendered - started,
            copy_s=time.perf_counter() - rendered,
        )


def _host_copy(array: wp.array) -> np.ndarray:
    """A numpy array of its own holding ``array``'s values: from a CUDA array, the one device-to-host
    copy ``.numpy()`` makes; from a CPU array (whose ``.numpy()`` is a view of the block buffers, which
    the next block reuses), a copy."""
    values = array.numpy()
    return values if array.device.is_cuda else values.copy()
