"""A ray query that walks the terrain as a heightfield instead of through a BVH.

The terrain of every scene is a regular grid of heights (``terrain.terrain_points``), two
triangles per cell (``_kernels.terrain_faces``). A sonar ray meets it at a few degrees of grazing,
so a BVH over the grid is a poor fit: the ray runs almost parallel to the surface and overlaps
many boxes. Walking the grid's cells along the ray instead (a 2-D DDA, Amanatides and Woo) between
the heights where the ray enters and leaves the terrain's height band, and skipping every cell
whose highest corner lies below the ray, tests only the triangles of a few cells. The target is a
small separate mesh (its own BVH, one group per scene), queried only up to the terrain's hit.

Same hits as the merged BVH up to float rounding (tested): the triangle test is Moeller-Trumbore
with its barycentric bounds widened by ``EDGE_TOLERANCE`` so that a ray through the edge two
triangles share meets one of them (the test is not watertight; the BVH's is). On the CPU it casts
about twice the rays per second of the merged BVH; the renderer uses it there for the physical
model (``SideScanRenderer(terrain_query=...)``). Legacy stores keep the BVH, and their bytes.
"""

import numpy as np
import warp as wp

wp.set_module_options({"enable_backward": False})

EDGE_TOLERANCE = 1.0e-4  # widening of the barycentric bounds (a fraction of an edge)
BAND_MARGIN_M = 1.0e-3  # the height band is widened by this much at both ends [m]
BOX_MARGIN_M = 1.0e-3  # the targets' bounding boxes are widened by this much [m]
NO_HIT_T = 1.0e30


@wp.struct
class Heightfield:
    """The terrain grids of a scene batch and its targets' mesh, for ``scene_query``."""

    enabled: int  # 0: scene_query casts through the merged BVH instead
    points: wp.array(dtype=wp.vec3)  # terrain vertices, scene-major, grid_size^2 per scene [m]
    cell_top_m: wp.array(dtype=float)  # highest corner of every cell, (grid_size - 1)^2 per scene [m]
    low_m: wp.array(dtype=float)  # lowest and highest vertex of each scene [m]
    high_m: wp.array(dtype=float)
    grid_size: int
    spacing_m: float
    terrain_face_count: int  # target faces are numbered after the terrain's, as in the merged mesh
    target_mesh: wp.uint64  # the targets alone, one BVH group per scene
    target_low_m: wp.array(dtype=wp.vec3)  # each scene's target's bounding box [m]
    target_high_m: wp.array(dtype=wp.vec3)


@wp.struct
class SceneHit:
    """What ``wp.mesh_query_ray`` returns, of the fields the kernels use."""

    result: bool
    t: float
    face: int
    normal: wp.vec3


@wp.func
def ray_triangle_t(o: wp.vec3, d: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> float:
    """Distance along the ray to triangle abc (Moeller-Trumbore), or -1 if it misses."""
    e1 = b - a
    e2 = c - a
    pv = wp.cross(d, e2)
    det = wp.dot(e1, pv)
    if wp.abs(det) < 1.0e-14:
        return -1.0
    inv = 1.0 / det
    tv = o - a
    u = wp.dot(tv, pv) * inv
    if u < -EDGE_TOLERANCE or u > 1.0 + EDGE_TOLERANCE:
        return -1.0
    q = wp.cross(tv, e1)
    v = wp.dot(d, q) * inv
    if v < -EDGE_TOLERANCE or u + v > 1.0 + EDGE_TOLERANCE:
        return -1.0
    return wp.dot(e2, q) * inv


@wp.func
def heightfield_query(hf: Heightfield, scene: int, origin: wp.vec3, d: wp.vec3, max_t: float) -> SceneHit:
    """First terrain triangle of ``scene`` along the ray within max_t (a downward-looking ray)."""
    hit = SceneHit()
    hit.result = False
    hit.t = NO_HIT_T
    hit.face = -1
    if d[2] >= 0.0:
        return hit
    cells = hf.grid_size - 1
    half = 0.5 * float(cells) * hf.spacing_m
    # The part of the ray inside the terrain's height band and over its grid.
    t0 = wp.max((hf.high_m[scene] + BAND_MARGIN_M - origin[2]) / d[2], 0.0)
    t1 = wp.min((hf.low_m[scene] - BAND_MARGIN_M - origin[2]) / d[2], max_t)
    # (a ray along a grid axis gets a huge finite inverse, never inf * 0 = nan)
    inv_x = 1.0 / wp.where(wp.abs(d[0]) < 1.0e-12, 1.0e-12, d[0])
    inv_y = 1.0 / wp.where(wp.abs(d[1]) < 1.0e-12, 1.0e-12, d[1])
    ax = (-half - origin[0]) * inv_x
    bx = (half - origin[0]) * inv_x
    ay = (-half - origin[1]) * inv_y
    by = (half - origin[1]) * inv_y
    t0 = wp.max(t0, wp.max(wp.min(ax, bx), wp.min(ay, by)))
    t1 = wp.min(t1, wp.min(wp.max(ax, bx), wp.max(ay, by)))
    if t0 >= t1:
        return hit
    # Triangle tests from a point near the terrain, not from the sonar 10 m away: the products
    # of Moeller-Trumbore then lose far fewer digits to cancellation.
    o = origin + d * t0
    ix = wp.clamp(int(wp.floor((o[0] + half) / hf.spacing_m)), 0, cells - 1)
    iy = wp.clamp(int(wp.floor((o[1] + half) / hf.spacing_m)), 0, cells - 1)
    step_x = wp.where(d[0] < 0.0, -1, 1)
    step_y = wp.where(d[1] < 0.0, -1, 1)
    base = scene * hf.grid_size * hf.grid_size
    top_base = scene * cells * cells
    t_in = float(0.0)
    span = t1 - t0
    while t_in < span:
        # distances (from o) to the cell's next x and y borders
        next_x = (float(ix + (step_x + 1) / 2) * hf.spacing_m - half - o[0]) * inv_x
        next_y = (float(iy + (step_y + 1) / 2) * hf.spacing_m - half - o[1]) * inv_y
        t_out = wp.min(wp.min(next_x, next_y), span)
        # the ray descends: its lowest point over the cell is where it leaves it
        if o[2] + d[2] * t_out <= hf.cell_top_m[top_base + iy * cells + ix] + BAND_MARGIN_M:
            v00 = base + iy * hf.grid_size + ix
            p00 = hf.points[v00]
            p10 = hf.points[v00 + 1]
            p01 = hf.points[v00 + hf.grid_size]
            p11 = hf.points[v00 + hf.grid_size + 1]
            face = ((scene * cells + iy) * cells + ix) * 2  # as _kernels.terrain_faces numbers them
            t = ray_triangle_t(o, d, p00, p10, p11)
            if t >= 0.0:
                hit.t = t
                hit.face = face
                hit.normal = wp.cross(p10 - p00, p11 - p00)
            t = ray_triangle_t(o, d, p00, p11, p01)
            if t >= 0.0 and t < hit.t:
                hit.t = t
                hit.face = face + 1
                hit.normal = wp.cross(p11 - p00, p01 - p00)
            if hit.face >= 0:
                break
        t_in = t_out
        if next_x < next_y:
            ix += step_x
            if ix < 0 or ix >= cells:
                break
        else:
            iy += step_y
            if iy < 0 or iy >= cells:
                break
    if hit.face >= 0:
        hit.t = hit.t + t0
        if hit.t <= max_t:
            hit.result = True
            hit.normal = wp.normalize(hit.normal)
        else:
            hit.face = -1
            hit.t = NO_HIT_T
    return hit


@wp.func
def box_reached(origin: wp.vec3, d: wp.vec3, low: wp.vec3, high: wp.vec3, max_t: float) -> bool:
    """Does the ray enter the box within max_t (slab test)?"""
    t0 = float(0.0)
    t1 = max_t
    for axis in range(3):
        inv = 1.0 / wp.where(wp.abs(d[axis]) < 1.0e-12, 1.0e-12, d[axis])
        a = (low[axis] - origin[axis]) * inv
        b = (high[axis] - origin[axis]) * inv
        t0 = wp.max(t0, wp.min(a, b))
        t1 = wp.min(t1, wp.max(a, b))
    return t0 <= t1


@wp.func
def scene_query(scene_mesh: wp.uint64, hf: Heightfield, scene: int, origin: wp.vec3, direction: wp.vec3,
                max_t: float) -> SceneHit:
    """First hit of a ray in its scene: through the merged BVH, or the heightfield and the targets' mesh."""
    out = SceneHit()
    if hf.enabled == 0:
        q = wp.mesh_query_ray(scene_mesh, origin, direction, max_t, wp.mesh_get_group_root(scene_mesh, scene))
        out.result = q.result
        out.t = q.t
        out.face = q.face
        out.normal = q.normal
        return out
    out = heightfield_query(hf, scene, origin, direction, max_t)
    reach = max_t
    if out.result:
        reach = out.t
    # most rays pass beside the target: a box test is far cheaper than starting a BVH query
    if not box_reached(origin, direction, hf.target_low_m[scene], hf.target_high_m[scene], reach):
        return out
    q = wp.mesh_query_ray(hf.target_mesh, origin, direction, reach, wp.mesh_get_group_root(hf.target_mesh, scene))
    if q.result:
        out.result = True
        out.t = q.t
        out.face = q.face + hf.terrain_face_count
        out.normal = q.normal
    return out


@wp.kernel
def terrain_cell_tops(points: wp.array(dtype=wp.vec3), grid_size: int, out_top_m: wp.array(dtype=float)):
    """Highest corner of every grid cell of every scene."""
    s, iy, ix = wp.tid()
    v00 = (s * grid_size + iy) * grid_size + ix
    top = wp.max(wp.max(points[v00][2], points[v00 + 1][2]), wp.max(points[v00 + grid_size][2], points[v00 + grid_size + 1][2]))
    cells = grid_size - 1
    out_top_m[(s * cells + iy) * cells + ix] = top


def disabled() -> Heightfield:
    """A ``Heightfield`` that makes ``scene_query`` use the merged BVH (e.g. a batch built by hand)."""
    hf = Heightfield()
    hf.enabled = 0
    return hf


def build_heightfield(enabled: bool, terrain_points: wp.array, scene_count: int, grid_size: int, spacing_m: float,
                      low_m: np.ndarray, high_m: np.ndarray, terrain_face_count: int,
                      target_points: np.ndarray, target_faces: np.ndarray, target_groups: np.ndarray,
                      vertex_scene: np.ndarray, device):
    """The ``Heightfield`` of a scene batch, and the targets' mesh it refers to (keep it alive).

    ``enabled`` False gives a disabled struct and no mesh: ``scene_query`` then uses the merged BVH.
    Target faces index ``target_points`` from 0; ``vertex_scene`` is each target point's scene.
    """
    if not enabled:
        return disabled(), None
    hf = Heightfield()
    hf.enabled = 1
    hf.grid_size = grid_size
    hf.spacing_m = spacing_m
    hf.terrain_face_count = terrain_face_count
    cells = grid_size - 1
    tops = wp.empty(scene_count * cells * cells, dtype=float, device=device)
    wp.launch(terrain_cell_tops, dim=(scene_count, cells, cells), inputs=[terrain_points, grid_size], outputs=[tops], device=device)
    mesh = wp.Mesh(points=wp.array(target_points, dtype=wp.vec3, device=device),
                   indices=wp.array(np.ascontiguousarray(target_faces, dtype=np.int32), dtype=int, device=device),
                   groups=wp.array(target_groups, dtype=int, device=device))
    hf.points = terrain_points
    hf.cell_top_m = tops
    hf.low_m = wp.array(np.asarray(low_m, dtype=np.float32), dtype=float, device=device)
    hf.high_m = wp.array(np.asarray(high_m, dtype=np.float32), dtype=float, device=device)
    hf.target_mesh = mesh.id
    # bounding boxes, widened a little so that the box test never loses a grazing hit
    low = np.full((scene_count, 3), np.inf, dtype=np.float32)
    high = np.full((scene_count, 3), -np.inf, dtype=np.float32)
    np.minimum.at(low, vertex_scene, target_points)
    np.maximum.at(high, vertex_scene, target_points)
    hf.target_low_m = wp.array(low - BOX_MARGIN_M, dtype=wp.vec3, device=device)
    hf.target_high_m = wp.array(high + BOX_MARGIN_M, dtype=wp.vec3, device=device)
    return hf, mesh
