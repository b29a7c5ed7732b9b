"""Warp kernels of the simulator. Launched by ``render.SideScanRenderer`` and ``terrain``.

Kernels run unchanged on the CPU and on CUDA. Physics switches are runtime fields of
``SonarParams`` rather than ``wp.static`` branches, so one compiled module serves every model
(CPU compilation costs seconds per variant; the branches are uniform across a launch).
"""

import warp as wp

# Nothing here is differentiated: skip the adjoint code (faster compiles, no loop warnings).
wp.set_module_options({"enable_backward": False})

FIXED_POINT_SCALE = 16777216.0  # 2^24: returns are summed as int64 multiples of 2^-24
LABEL_SEABED = 0
LABEL_HIGHLIGHT = 1
LABEL_SHADOW = 2
LABEL_NO_DATA = 3
COUNT_SHIFT = 65536  # two 16-bit counters share one int32: low = seabed/shadow, high = target/miss


@wp.struct
class SonarParams:
    # Geometry
    altitude_m: float
    closest_range_m: float
    ping_count: int
    first_ping_m: float
    ping_spacing_m: float
    # Range bins
    bin_count: int
    bin_near_m: float
    bin_size_m: float
    ground_range: int
    max_slant_range_m: float
    # Rays
    rays_per_bin: int
    along_rays: int
    beam_width_h_rad: float
    # Physics (full model only)
    full: int
    beam_tilt_rad: float
    beam_width_v_rad: float
    absorption_db_per_m: float
    tvg_exponent: float
    texture_contrast: float
    texture_wavelength_m: float
    use_texture_image: int
    texture_extent_m: float
    speckle_looks: int
    # Numerics
    deterministic: int


@wp.func
def fbm(state: wp.uint32, xy: wp.vec2, octaves: int, persistence: float) -> float:
    """Fractal Brownian motion of Perlin noise, normalised to about [-1, 1]."""
    total = float(0.0)
    amplitude = float(1.0)
    norm = float(0.0)
    frequency = float(1.0)
    for o in range(octaves):
        # a fixed offset per octave decorrelates the lattices
        offset = wp.vec2(17.13 * float(o), 31.71 * float(o))
        total += amplitude * wp.noise(state, xy * frequency + offset)
        norm += amplitude
        amplitude *= persistence
        frequency *= 2.0
    return total / norm


@wp.kernel
def terrain_heights(
    scene_seed: wp.array(dtype=wp.uint32),
    scene_amplitude_m: wp.array(dtype=float),
    scene_wavelength_m: wp.array(dtype=float),
    scene_persistence: wp.array(dtype=float),
    octaves: int,
    grid_size: int,
    spacing_m: float,
    # Outputs
    out_points: wp.array(dtype=wp.vec3),
):
    s, iy, ix = wp.tid()
    half = 0.5 * float(grid_size - 1) * spacing_m
    x = float(ix) * spacing_m - half
    y = float(iy) * spacing_m - half
    state = wp.rand_init(wp.int32(scene_seed[s]))
    z = scene_amplitude_m[s] * fbm(state, wp.vec2(x, y) / scene_wavelength_m[s], octaves, scene_persistence[s])
    out_points[(s * grid_size + iy) * grid_size + ix] = wp.vec3(x, y, z)


@wp.func
def seabed_reflectivity(
    p: SonarParams, point: wp.vec3, seed: wp.uint32, texture: wp.array2d(dtype=float)
) -> float:
    """Relative reflectivity of the seabed at a point (1 on average)."""
    if p.use_texture_image != 0:
        rows = texture.shape[0]
        cols = texture.shape[1]
        u = wp.clamp((point[0] / p.texture_extent_m + 0.5) * float(cols - 1), 0.0, float(cols - 1))
        v = wp.clamp((point[1] / p.texture_extent_m + 0.5) * float(rows - 1), 0.0, float(rows - 1))
        c0 = wp.min(int(u), cols - 2)
        r0 = wp.min(int(v), rows - 2)
        fu = u - float(c0)
        fv = v - float(r0)
        top = texture[r0, c0] * (1.0 - fu) + texture[r0, c0 + 1] * fu
        bottom = texture[r0 + 1, c0] * (1.0 - fu) + texture[r0 + 1, c0 + 1] * fu
        return top * (1.0 - fv) + bottom * fv
    if p.full == 0 or p.texture_contrast == 0.0:
        return 1.0
    state = wp.rand_init(wp.int32(seed))
    value = fbm(state, wp.vec2(point[0], point[1]) / p.texture_wavelength_m, 3, 0.5)
    return wp.max(1.0 + p.texture_contrast * 2.0 * value, 0.05)


@wp.func
def gaussian_beam(angle: float, width: float) -> float:
    """One-way power pattern, -3 dB at +-width/2."""
    x = angle / width
    return wp.exp(-2.7725887 * x * x)


@wp.func
def range_to_bin_coordinate(p: SonarParams, slant_m: float) -> float:
    """Slant range -> the column's coordinate (slant, or flat-seabed ground range) [m]."""
    if p.ground_range != 0:
        return wp.sqrt(wp.max(slant_m * slant_m - p.altitude_m * p.altitude_m, 0.0))
    return slant_m


@wp.func
def bin_index(p: SonarParams, slant_m: float) -> int:
    """Range bin of a return, or -1 outside the image."""
    u = range_to_bin_coordinate(p, slant_m)
    b = int(wp.floor((u - p.bin_near_m) / p.bin_size_m))
    if b < 0 or b >= p.bin_count:
        return -1
    return b


@wp.struct
class FanRay:
    origin: wp.vec3
    direction: wp.vec3
    sin_depression: float
    psi_rad: float
    aim_bin: int


@wp.func
def fan_ray(p: SonarParams, heading_rad: float, fan_first: int, ping: int, along: int, k: int) -> FanRay:
    """Ray k of the fan of one ping and along-track ray, in the scene frame.

    The fan ray k is aimed at a point of the flat seabed z = 0 whose column coordinate is spaced
    uniformly, rays_per_bin to a bin; fan_first rays precede the window.
    """
    u = p.bin_near_m + (float(k - fan_first) + 0.5) * p.bin_size_m / float(p.rays_per_bin)
    h = p.altitude_m
    aim_slant = u
    if p.ground_range != 0:
        aim_slant = wp.sqrt(u * u + h * h)
    sin_dep = wp.min(h / aim_slant, 1.0)
    cos_dep = wp.sqrt(1.0 - sin_dep * sin_dep)

    # Track along the heading, target on the port side at ground distance R.
    track = wp.vec3(wp.cos(heading_rad), wp.sin(heading_rad), 0.0)
    port = wp.vec3(-wp.sin(heading_rad), wp.cos(heading_rad), 0.0)
    s = p.first_ping_m + float(ping) * p.ping_spacing_m
    psi = p.beam_width_h_rad * ((float(along) + 0.5) / float(p.along_rays) - 0.5)
    horizontal = port * wp.cos(psi) + track * wp.sin(psi)
    ray = FanRay()
    ray.origin = port * (-p.closest_range_m) + track * s + wp.vec3(0.0, 0.0, h)
    ray.direction = horizontal * cos_dep + wp.vec3(0.0, 0.0, -sin_dep)
    ray.sin_depression = sin_dep
    ray.psi_rad = psi
    ray.aim_bin = int(wp.floor((u - p.bin_near_m) / p.bin_size_m))
    return ray


@wp.kernel
def cast_views(
    scene_mesh: wp.uint64,
    terrain_face_count: int,
    p: SonarParams,
    # Per view
    view_scene: wp.array(dtype=int),
    view_heading_rad: wp.array(dtype=float),
    view_fan_first: wp.array(dtype=int),
    view_fan_count: wp.array(dtype=int),
    # Per scene
    scene_mu_target: wp.array(dtype=float),
    scene_mu_seabed: wp.array(dtype=float),
    scene_texture_seed: wp.array(dtype=wp.uint32),
    texture: wp.array2d(dtype=float),
    # Outputs, [view, ping, bin]
    out_energy: wp.array3d(dtype=float),
    out_energy_fixed: wp.array3d(dtype=wp.int64),
    out_hits: wp.array3d(dtype=int),
    out_lost: wp.array3d(dtype=int),
):
    v, ping_ray, k = wp.tid()
    if k >= view_fan_count[v]:
        return
    ping = ping_ray / p.along_rays
    ray = fan_ray(p, view_heading_rad[v], view_fan_first[v], ping, ping_ray - ping * p.along_rays, k)
    origin = ray.origin
    direction = ray.direction
    aim_bin = ray.aim_bin

    scene = view_scene[v]
    # One query through the scene's own BVH group: terrain and target faces together, so the
    # first hit decides what the ray sees. Faces past terrain_face_count belong to targets.
    hit = wp.mesh_query_ray(scene_mesh, origin, direction, p.max_slant_range_m, wp.mesh_get_group_root(scene_mesh, scene))
    aim_in_window = aim_bin >= 0 and aim_bin < p.bin_count
    if not hit.result:
        # Nothing within the window's range: the aimed bin records a lost ray (no data).
        if aim_in_window:
            wp.atomic_add(out_lost, v, ping, aim_bin, COUNT_SHIFT)
        return
    on_target = hit.face >= terrain_face_count
    if on_target and aim_in_window:
        # The seabed this ray was aimed at is occluded: the target's acoustic shadow. (On a
        # flat seabed the aimed bin is exactly where the ray would have landed; over relief it
        # is within the relief's amplitude of it.)
        wp.atomic_add(out_lost, v, ping, aim_bin, 1)

    t = hit.t
    normal = hit.normal
    b = bin_index(p, t)
    if b < 0:
        return
    cos_inc = wp.abs(wp.dot(normal, direction))
    mu = scene_mu_target[scene]
    if not on_target:
        point = origin + direction * t
        mu = scene_mu_seabed[scene] * seabed_reflectivity(p, point, scene_texture_seed[scene], texture)
    intensity = mu * cos_inc * cos_inc  # Lambert's law for backscatter

    if p.full != 0:
        dep = wp.asin(ray.sin_depression)
        beam = gaussian_beam(dep - p.beam_tilt_rad, p.beam_width_v_rad) * gaussian_beam(ray.psi_rad, p.beam_width_h_rad)
        r_rel = t / p.closest_range_m
        # two-way spherical spreading (40 log r) and absorption, against the receiver's TVG. The TVG is
        # documented as 10 N log r but computed here as N log r (3 log r): a known slip of the legacy
        # model, kept because changing it would change the bytes of every legacy store (README).
        loss_db = 40.0 * wp.log10(r_rel) + 2.0 * p.absorption_db_per_m * (t - p.closest_range_m)
        gain_db = p.tvg_exponent * wp.log10(r_rel) + 2.0 * p.absorption_db_per_m * (t - p.closest_range_m)
        intensity = intensity * beam * beam * wp.pow(10.0, (gain_db - loss_db) / 10.0)

    if p.deterministic != 0:
        wp.atomic_add(out_energy_fixed, v, ping, b, wp.int64(intensity * FIXED_POINT_SCALE + 0.5))
    else:
        wp.atomic_add(out_energy, v, ping, b, intensity)
    if on_target:
        wp.atomic_add(out_hits, v, ping, b, COUNT_SHIFT)
    else:
        wp.atomic_add(out_hits, v, ping, b, 1)


@wp.func
def pixel_label(packed_hits: int, packed_lost: int, rays: int) -> wp.uint8:
    """Label of a pixel from its packed hit and lost-ray counters (integer logic only)."""
    seabed_hits = packed_hits % COUNT_SHIFT
    target_hits = packed_hits / COUNT_SHIFT
    shadowed = packed_lost % COUNT_SHIFT
    missed = packed_lost / COUNT_SHIFT

    label = wp.uint8(LABEL_SEABED)
    if target_hits > 0 and target_hits >= seabed_hits:
        label = wp.uint8(LABEL_HIGHLIGHT)
    elif shadowed > seabed_hits:
        label = wp.uint8(LABEL_SHADOW)
    elif seabed_hits + target_hits == 0:
        if 2 * missed >= rays:
            label = wp.uint8(LABEL_NO_DATA)
        else:
            label = wp.uint8(LABEL_SHADOW)  # seabed hidden by seabed relief
    return label


@wp.kernel
def finalize_views(
    p: SonarParams,
    view_seed: wp.array(dtype=wp.uint32),
    view_noise_level: wp.array(dtype=float),
    energy: wp.array3d(dtype=float),
    energy_fixed: wp.array3d(dtype=wp.int64),
    hits: wp.array3d(dtype=int),
    lost: wp.array3d(dtype=int),
    # Outputs
    out_image: wp.array3d(dtype=float),
    out_labels: wp.array3d(dtype=wp.uint8),
):
    v, ping, b = wp.tid()
    # Every bin has the same number of aimed rays on a flat seabed: the pixel is the returned
    # energy per aimed ray, i.e. on a flat seabed the mean of mu * cos^2 over the bin's rays.
    rays = float(p.rays_per_bin * p.along_rays)
    value = energy[v, ping, b]
    if p.deterministic != 0:
        value = float(energy_fixed[v, ping, b]) / FIXED_POINT_SCALE
    value = value / rays

    out_labels[v, ping, b] = pixel_label(hits[v, ping, b], lost[v, ping, b], p.rays_per_bin * p.along_rays)

    if p.full != 0:
        state = wp.rand_init(wp.int32(view_seed[v]), ping * p.bin_count + b)
        if p.speckle_looks > 0:
            # gamma(L, 1/L) as the mean of L exponential draws: mean 1, variance 1/L
            speckle = float(0.0)
            for _ in range(p.speckle_looks):
                speckle += -wp.log(1.0 - wp.randf(state))
            value = value * speckle / float(p.speckle_looks)
        noise_level = view_noise_level[v]
        if noise_level > 0.0:
            value = value + noise_level * (-wp.log(1.0 - wp.randf(state)))
    out_image[v, ping, b] = value


@wp.kernel
def terrain_faces(
    grid_size: int,
    # Outputs
    out_indices: wp.array(dtype=int),
    out_groups: wp.array(dtype=int),
):
    """Two counter-clockwise triangles per grid cell, grouped by scene."""
    s, iy, ix = wp.tid()
    cells = grid_size - 1
    v00 = (s * grid_size + iy) * grid_size + ix
    v10 = v00 + 1
    v01 = v00 + grid_size
    v11 = v01 + 1
    face = ((s * cells + iy) * cells + ix) * 2
    out_indices[3 * face + 0] = v00
    out_indices[3 * face + 1] = v10
    out_indices[3 * face + 2] = v11
    out_indices[3 * face + 3] = v00
    out_indices[3 * face + 4] = v11
    out_indices[3 * face + 5] = v01
    out_groups[face] = s
    out_groups[face + 1] = s


@wp.kernel
def terrain_extents(
    points: wp.array(dtype=wp.vec3),
    vertices_per_scene: int,
    centre_vertex: int,
    # Outputs, [scene]
    out_low: wp.array(dtype=float),
    out_high: wp.array(dtype=float),
    out_centre: wp.array(dtype=float),
):
    s, i = wp.tid()
    z = points[s * vertices_per_scene + i][2]
    if i == centre_vertex:
        out_centre[s] = z
    wp.atomic_min(out_low, s, z)
    wp.atomic_max(out_high, s, z)
