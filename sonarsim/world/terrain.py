"""Seabed terrain: heightmap meshes of fBm Perlin noise (``wp.noise`` octaves), or flat; with the
'types' seabed model, each scene's seabed is one of ``SEABED_TYPES``: flat sand, rippled sand,
mud or gravel with stones (``sample_seabed``).

All scenes of a batch share one grid layout: a square of side ``patch * sqrt(2) + 2 * margin``
centred on the target, which covers the patch at every heading. Heights are computed on the
device in one launch for the whole batch.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import warp as wp

from sonarsim.physics import _kernels, _kernels_physical
from sonarsim.core.errors import ConfigError

TERRAIN_KINDS = ("perlin", "flat")
HEIGHTMAP_KIND = "heightmap"
"""A ``TerrainSpec`` kind besides ``TERRAIN_KINDS``: heights from a user's file (``heightmap.py``);
scenarios only (a dataset's --terrain does not offer it)."""
SEABED_MODELS = ("legacy", "types")
"""'legacy': fBm relief of the legacy ranges, one seabed strength; 'types': ``SEABED_TYPES``."""
SEABED_TYPES: dict[str, tuple[str, float]] = {
    "flat_sand": ("sand", 0.25),
    "rippled_sand": ("sand", 0.35),
    "mud": ("mud", 0.2),
    "gravel": ("gravel", 0.2),
}
"""Seabed type -> (material of ``materials.MATERIALS``, share of scenes)."""
RIPPLE_WAVELENGTH_RANGE_M = (0.3, 1.5)
"""Sand ripple wavelength [m] (wave ripples of medium sand)."""
RIPPLE_HEIGHT_RANGE_M = (0.01, 0.10)
"""Sand ripple height, trough to crest [m] (the drawn steepness times the wavelength, clipped to this)."""
RIPPLE_STEEPNESS_RANGE = (0.04, 0.17)
"""Ripple height over wavelength: wave ripples stay below about 0.17 (sand's angle of repose)."""
RIPPLE_DEFECT_RANGE = (0.1, 0.6)
"""Crest phase wander, in wavelengths, of the ripple defects (bends, splits, crest ends)."""
STONE_HEIGHT_RANGE_M = (0.03, 0.10)
"""Largest gravel stone height [m]."""
STONE_SIZE_RANGE_M = (0.08, 0.2)
"""Gravel stone size (the noise scale of the stone field) [m]."""

AMPLITUDE_RANGE_M = (0.01, 0.12)
"""Random terrain amplitude (peak of the fBm) [m]."""
WAVELENGTH_RANGE_M = (0.8, 4.0)
"""Random base wavelength of the relief [m]."""
PERSISTENCE_RANGE = (0.35, 0.6)
"""Random fBm persistence (gain per octave): higher is rougher."""


@dataclass(frozen=True)
class TerrainSpec:
    """One seabed."""

    kind: str = "perlin"
    """'perlin' (fBm relief) or 'flat' (the plane z = 0)."""
    seed: int = 0
    """Seed of the relief noise."""
    amplitude_m: float = 0.04
    """Amplitude of the relief [m]."""
    wavelength_m: float = 2.0
    """Base wavelength of the relief [m]."""
    persistence: float = 0.5
    """fBm gain per octave."""
    octaves: int = 4
    """fBm octaves."""
    seabed_type: str = ""
    """One of ``SEABED_TYPES`` ('' for the legacy seabed)."""
    ripple_height_m: float = 0.0
    """Sand ripple height, trough to crest [m]; 0: no ripples."""
    ripple_wavelength_m: float = 0.6
    """Sand ripple wavelength [m]."""
    ripple_direction_rad: float = 0.0
    """Direction of the ripples' crest normal, counter-clockwise from the scene's +x [rad]."""
    ripple_defects: float = 0.0
    """Crest phase wander of the defects [wavelengths]."""
    stone_height_m: float = 0.0
    """Largest gravel stone height [m]; 0: no stones."""
    stone_size_m: float = 0.15
    """Gravel stone size [m]."""
    heightmap_file: str = ""
    """kind 'heightmap': the npz the heights come from (``heightmap.load_heightmap``)."""
    heightmap_origin_xy_m: tuple[float, float] | None = None
    """kind 'heightmap': world (x, y) of the map's element [0, 0] [m]; None: the file's."""
    heightmap_centre_xy_m: tuple[float, float] = (0.0, 0.0)
    """kind 'heightmap': world (x, y) of the scene's origin (the target's centre) [m]."""
    heightmap_offset_m: float = 0.0
    """kind 'heightmap': added to every height of the map [m]."""

    def __post_init__(self) -> None:
        if self.kind not in (*TERRAIN_KINDS, HEIGHTMAP_KIND):
            raise ConfigError(f"unknown terrain {self.kind!r}; choose one of {', '.join(TERRAIN_KINDS)}")
        if (self.kind == HEIGHTMAP_KIND) != bool(self.heightmap_file):
            raise ConfigError("a terrain of kind 'heightmap' needs heightmap_file, and only it takes one")
        if not (math.isfinite(self.amplitude_m) and self.amplitude_m >= 0):
            raise ConfigError(f"terrain amplitude_m must be >= 0 (got {self.amplitude_m!r})")
        if not (math.isfinite(self.wavelength_m) and self.wavelength_m > 0):
            raise ConfigError(f"terrain wavelength_m must be > 0 (got {self.wavelength_m!r})")
        if self.seabed_type and self.seabed_type not in SEABED_TYPES:
            raise ConfigError(f"unknown seabed type {self.seabed_type!r}; choose one of {', '.join(SEABED_TYPES)}")
        for name in ("ripple_height_m", "stone_height_m", "ripple_defects"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise ConfigError(f"terrain {name} must be >= 0 (got {getattr(self, name)!r})")
        for name in ("ripple_wavelength_m", "stone_size_m"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ConfigError(f"terrain {name} must be > 0 (got {getattr(self, name)!r})")

    def heightmap(self):
        """The ``heightmap.Heightmap`` of a 'heightmap' terrain."""
        from sonarsim.world.heightmap import load_heightmap

        return load_heightmap(self.heightmap_file, self.heightmap_origin_xy_m, self.heightmap_offset_m)

    @property
    def has_features(self) -> bool:
        """Whether the seabed has ripples or stones (rendered by the seabed kernel)."""
        return self.ripple_height_m > 0 or self.stone_height_m > 0


def terrain_to_dict(spec: TerrainSpec) -> dict:
    """Plain-JSON fields of a terrain; the heightmap fields only for a 'heightmap' terrain (so the
    metadata of procedural seabeds reads as it did before heightmaps could be loaded)."""
    import dataclasses

    out = dataclasses.asdict(spec)
    if spec.kind != HEIGHTMAP_KIND:
        for name in ("heightmap_file", "heightmap_origin_xy_m", "heightmap_centre_xy_m", "heightmap_offset_m"):
            del out[name]
    return out


def sample_terrain(rng: np.random.Generator, kind: str = "perlin", *, amplitude_scale: float = 1.0) -> TerrainSpec:
    """Draw a random seabed of the given kind; ``amplitude_scale`` multiplies the relief's range."""
    seed = int(rng.integers(0, 2**31 - 1))
    if kind == "flat":
        return TerrainSpec(kind="flat", seed=seed, amplitude_m=0.0)
    return TerrainSpec(
        kind=kind,
        seed=seed,
        amplitude_m=float(rng.uniform(AMPLITUDE_RANGE_M[0] * amplitude_scale, AMPLITUDE_RANGE_M[1] * amplitude_scale)),
        wavelength_m=float(rng.uniform(*WAVELENGTH_RANGE_M)),
        persistence=float(rng.uniform(*PERSISTENCE_RANGE)),
    )


def sample_seabed(rng: np.random.Generator, kind: str = "perlin", *, amplitude_scale: float = 1.0,
                  seabed_type: str = "") -> TerrainSpec:
    """Draw a seabed of the 'types' model: its type by ``SEABED_TYPES``'s shares, then its relief.

    Flat sand and mud have gentle relief (mud smoother), rippled sand adds ripples of random
    wavelength, height and crest direction with defects, gravel is rougher and strewn with stones.
    ``kind`` 'flat' keeps the plane z = 0 but still draws (and records) a type. ``seabed_type``
    fixes the type (the type's draw is still made, so the later draws are the same values).
    """
    names = list(SEABED_TYPES)
    shares = np.array([SEABED_TYPES[n][1] for n in names])
    drawn = names[int(np.searchsorted(np.cumsum(shares) / shares.sum(), rng.random(), side="right").clip(0, len(names) - 1))]
    if seabed_type and seabed_type not in SEABED_TYPES:
        raise ConfigError(f"unknown seabed type {seabed_type!r}; choose one of {', '.join(SEABED_TYPES)}")
    seabed_type = seabed_type or drawn
    seed = int(rng.integers(0, 2**31 - 1))
    relief = {"flat_sand": (0.005, 0.03, 0.4), "rippled_sand": (0.005, 0.02, 0.4), "mud": (0.003, 0.015, 0.35),
              "gravel": (0.01, 0.05, 0.6)}[seabed_type]
    amplitude = float(rng.uniform(relief[0], relief[1])) * amplitude_scale
    wavelength = float(rng.uniform(*WAVELENGTH_RANGE_M))
    extras = {}
    if seabed_type == "rippled_sand":
        ripple_wavelength_m = float(rng.uniform(*RIPPLE_WAVELENGTH_RANGE_M))
        ripple_height_m = float(np.clip(rng.uniform(*RIPPLE_STEEPNESS_RANGE) * ripple_wavelength_m, *RIPPLE_HEIGHT_RANGE_M))
        extras = dict(ripple_height_m=ripple_height_m, ripple_wavelength_m=ripple_wavelength_m,
                      ripple_direction_rad=float(rng.uniform(0.0, math.pi)),
                      ripple_defects=float(rng.uniform(*RIPPLE_DEFECT_RANGE)))
    elif seabed_type == "gravel":
        extras = dict(stone_height_m=float(rng.uniform(*STONE_HEIGHT_RANGE_M)), stone_size_m=float(rng.uniform(*STONE_SIZE_RANGE_M)))
    if kind == "flat":
        return TerrainSpec(kind="flat", seed=seed, amplitude_m=0.0, seabed_type=seabed_type)
    return TerrainSpec(kind=kind, seed=seed, amplitude_m=amplitude, wavelength_m=wavelength, persistence=relief[2],
                       seabed_type=seabed_type, **extras)


def terrain_grid_size(patch_size_m: float, resolution_m: float, margin_m: float = 0.3) -> int:
    """Vertices per side of the terrain grid; odd, so that the target's centre is a vertex."""
    side = patch_size_m * math.sqrt(2.0) + 2 * margin_m
    cells = int(math.ceil(side / resolution_m))
    cells += cells % 2
    return cells + 1


def terrain_points(
    specs: list[TerrainSpec], grid_size: int, spacing_m: float, device
) -> wp.array:
    """Heights of every scene's grid, computed on the device.

    Returns:
        points: wp.vec3 [len(specs) * grid_size^2] in each scene's frame [m].
    """
    count = len(specs)
    if any(s.kind == HEIGHTMAP_KIND for s in specs):
        return _heightmap_points(specs, grid_size, spacing_m, device)
    seeds = np.array([s.seed % (2**31) for s in specs], dtype=np.uint32)
    amplitude = np.array([0.0 if s.kind == "flat" else s.amplitude_m for s in specs], dtype=np.float32)
    wavelength = np.array([s.wavelength_m for s in specs], dtype=np.float32)
    persistence = np.array([s.persistence for s in specs], dtype=np.float32)
    octaves = max(s.octaves for s in specs)
    points = wp.empty(count * grid_size * grid_size, dtype=wp.vec3, device=device)
    if any(s.has_features for s in specs):
        return _seabed_points(specs, seeds, amplitude, wavelength, persistence, octaves, grid_size, spacing_m, points, device)
    wp.launch(
        _kernels.terrain_heights,
        dim=(count, grid_size, grid_size),
        inputs=[
            wp.array(seeds, dtype=wp.uint32, device=device),
            wp.array(amplitude, dtype=float, device=device),
            wp.array(wavelength, dtype=float, device=device),
            wp.array(persistence, dtype=float, device=device),
            octaves,
            grid_size,
            spacing_m,
        ],
        outputs=[points],
        device=device,
    )
    return points


def _heightmap_points(specs, grid_size: int, spacing_m: float, device) -> wp.array:
    """Grids of 'heightmap' terrains, sampled on the host in the layout of ``_kernels.terrain_heights``
    (vertex (s, iy, ix) at x = ix spacing - half, y = iy spacing - half in the scene's frame)."""
    if not all(s.kind == HEIGHTMAP_KIND for s in specs):
        raise ConfigError("a batch of scenes mixes heightmap and procedural terrains; render them in separate batches")
    half = 0.5 * (grid_size - 1) * spacing_m
    local = np.arange(grid_size, dtype=np.float64) * spacing_m - half
    gx, gy = np.meshgrid(local, local)  # [iy, ix]
    out = np.empty((len(specs), grid_size, grid_size, 3), dtype=np.float32)
    for s, spec in enumerate(specs):
        cx, cy = spec.heightmap_centre_xy_m
        out[s, :, :, 0], out[s, :, :, 1] = gx, gy
        out[s, :, :, 2] = spec.heightmap().sample(gx + cx, gy + cy)
    return wp.array(out.reshape(-1, 3), dtype=wp.vec3, device=device)


def _seabed_points(specs, seeds, amplitude, wavelength, persistence, octaves, grid_size, spacing_m, points, device):
    """Heights of seabeds with ripples or stones (``_kernels_physical.terrain_heights_seabed``)."""
    flat = [s.kind == "flat" for s in specs]
    ripple = np.array([(0.0 if f else s.ripple_height_m, s.ripple_wavelength_m, s.ripple_direction_rad, s.ripple_defects)
                       for s, f in zip(specs, flat)], dtype=np.float32)
    stones = np.array([(0.0 if f else s.stone_height_m, s.stone_size_m) for s, f in zip(specs, flat)], dtype=np.float32)
    wp.launch(
        _kernels_physical.terrain_heights_seabed,
        dim=(len(specs), grid_size, grid_size),
        inputs=[
            wp.array(seeds, dtype=wp.uint32, device=device),
            wp.array(amplitude, dtype=float, device=device),
            wp.array(wavelength, dtype=float, device=device),
            wp.array(persistence, dtype=float, device=device),
            wp.array(ripple, dtype=wp.vec4, device=device),
            wp.array(stones, dtype=wp.vec2, device=device),
            octaves,
            grid_size,
            spacing_m,
        ],
        outputs=[points],
        device=device,
    )
    return points


def terrain_face_count(scene_count: int, grid_size: int) -> int:
    """Triangles of all scenes' grids: two a cell."""
    return scene_count * 2 * (grid_size - 1) ** 2


def terrain_faces(scene_count: int, grid_size: int, device) -> tuple[wp.array, wp.array]:
    """Triangle indices and per-face scene groups of all scenes' grids, made on the device.

    Returns:
        indices: int32 [scene_count * 2 (grid_size - 1)^2 * 3]; groups: int32 [faces].
    """
    cells = grid_size - 1
    faces = terrain_face_count(scene_count, grid_size)
    indices = wp.empty(3 * faces, dtype=int, device=device)
    groups = wp.empty(faces, dtype=int, device=device)
    wp.launch(_kernels.terrain_faces, dim=(scene_count, cells, cells), inputs=[grid_size], outputs=[indices, groups], device=device)
    return indices, groups


def terrain_heights_summary(points: wp.array, scene_count: int, grid_size: int, device):
    """Lowest, highest and centre (under the target) terrain height of every scene [m].

    Returns:
        (low, high, centre): float32 [scene_count] each.
    """
    low = wp.full(scene_count, 1.0e9, dtype=float, device=device)
    high = wp.full(scene_count, -1.0e9, dtype=float, device=device)
    centre = wp.zeros(scene_count, dtype=float, device=device)
    per_scene = grid_size * grid_size
    centre_vertex = (grid_size // 2) * grid_size + grid_size // 2
    wp.launch(
        _kernels.terrain_extents,
        dim=(scene_count, per_scene),
        inputs=[points, per_scene, centre_vertex],
        outputs=[low, high, centre],
        device=device,
    )
    return low.numpy(), high.numpy(), centre.numpy()
