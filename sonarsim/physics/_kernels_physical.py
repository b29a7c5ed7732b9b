"""Warp kernels of the physical model (``SonarConfig.physics_version`` 'physical' or 'physical-2').

The legacy kernels in ``_kernels`` are left as they were, so stores made with them still render
bit for bit; these share their helpers (fBm, beam pattern, labels). Version 'physical' renders as
it did when its stores were made (``lobe_scale`` 1, ``coherent`` 0, receiver clipping); version
'physical-2' passes the acoustic lobe's 4 pi (``materials.lobe_scale``), keeps the specular energy
apart from the diffuse (``coherent`` 1) and clips nothing. What differs from the legacy kernels:

- per-view pass geometry with vehicle motion (``VIEW_*`` columns, from ``motion.py``);
- scattering per unit area: Lambert mu cos^2 plus a Kirchhoff specular lobe (``materials.py``),
  weighted per ray by sin(depression) / cos(incidence) times the ratio of hit to aimed ground
  range (``facet_weight``), so that a tilted facet follows the law per unit area (a facet's ray
  count already carries one cos(incidence));
- calibrated images (TVG removes spreading and absorption exactly) with the sonar equation's
  noise floor per range bin (``sonar_equation.py``), the pulse's range blur, speckle correlated over
  the resolution cell (Rician where a pixel holds a coherent glint: ``rician_speckle``) and, in
  version 'physical' only, receiver saturation;
- seabeds with sand ripples and gravel stones.
"""

import warp as wp

from sonarsim.physics._heightfield import Heightfield, scene_query
from sonarsim.physics._kernels import (
    COUNT_SHIFT, FIXED_POINT_SCALE, SonarParams, fbm, gaussian_beam, pixel_label, seabed_reflectivity,
)

wp.set_module_options({"enable_backward": False})

# Columns of the per-view geometry array [view, VIEW_COLUMNS] (float32), filled by pass_geometry.py.
VIEW_ALTITUDE = 0  # mean height of the sonar above z = 0 [m]
VIEW_RANGE = 1  # closest-approach ground range [m]
VIEW_BIN_NEAR = 2  # range of the first bin's near edge, slant or ground [m]
VIEW_FIRST_PING = 3  # along-track position of the first ping [m]
VIEW_CRAB = 4  # crab (look direction minus the track's normal) [rad]
VIEW_COS_PITCH = 5
VIEW_SIN_PITCH = 6
VIEW_COLUMNS = 7
# Per-ping motion [view, ping, PING_COLUMNS]: the heave and roll series, sampled on the host.
PING_HEAVE = 0  # [m]
PING_ROLL = 1  # constant roll plus its series [rad]
PING_COLUMNS = 2

MAX_RAY_INTENSITY = 1.0e7  # keeps the fixed-point sums far from int64 overflow
NO_SATURATION = 3.4028234663852886e38  # float32's largest value: the saturation of version 'physical-2' (no clipping)


@wp.struct
class PassRay:
    origin: wp.vec3
    direction: wp.vec3
    altitude_m: float
    aim_slant_m: float
    sin_depression: float
    psi_rad: float
    roll_rad: float
    aim_bin: int


@wp.func
def pass_ray(p: SonarParams, geometry: wp.array2d(dtype=float), ping_motion: wp.array3d(dtype=float), v: int,
             heading_rad: float, fan_first: int, ping: int, along: int, k: int) -> PassRay:
    """Ray k of a ping of a moving sonar: aimed at the flat seabed from the ping's actual height,
    uniformly in the column coordinate, then turned by crab and pitch (both keep it unit length)."""
    s = geometry[v, VIEW_FIRST_PING] + float(ping) * p.ping_spacing_m
    h = geometry[v, VIEW_ALTITUDE] + ping_motion[v, ping, PING_HEAVE]
    bin_near = geometry[v, VIEW_BIN_NEAR]
    u = bin_near + (float(k - fan_first) + 0.5) * p.bin_size_m / float(p.rays_per_bin)
    aim_slant = u
    if p.ground_range != 0:
        aim_slant = wp.sqrt(u * u + h * h)
    sin_dep = wp.min(h / aim_slant, 1.0)
    cos_dep = wp.sqrt(1.0 - sin_dep * sin_dep)

    track = wp.vec3(wp.cos(heading_rad), wp.sin(heading_rad), 0.0)
    port = wp.vec3(-track[1], track[0], 0.0)
    psi = p.beam_width_h_rad * ((float(along) + 0.5) / float(p.along_rays) - 0.5)
    look = psi + geometry[v, VIEW_CRAB]
    # the fan turned by pitch about the port axis: along-track and vertical components mix
    d_track = wp.sin(look) * cos_dep
    d_up = -sin_dep
    cos_p = geometry[v, VIEW_COS_PITCH]
    sin_p = geometry[v, VIEW_SIN_PITCH]
    ray = PassRay()
    ray.origin = port * (-geometry[v, VIEW_RANGE]) + track * s + wp.vec3(0.0, 0.0, h)
    ray.direction = port * (wp.cos(look) * cos_dep) + track * (d_track * cos_p + d_up * sin_p) \
        + wp.vec3(0.0, 0.0, d_up * cos_p - d_track * sin_p)
    ray.altitude_m = h
    ray.aim_slant_m = aim_slant
    ray.sin_depression = sin_dep
    ray.psi_rad = psi
    ray.roll_rad = ping_motion[v, ping, PING_ROLL]
    ray.aim_bin = int(wp.floor((u - bin_near) / p.bin_size_m))
    return ray


@wp.func
def specular_per_area(specular: float, two_slope2: float, lobe_scale: float, cos_inc: float) -> float:
    """The Kirchhoff lobe R^2 exp(-tan^2 / 2s^2) / (lobe_scale 2 s^2 cos^4) per unit area per
    steradian (``materials.py``): lobe_scale 4 pi is the acoustic convention, 1 the radar sigma0 form
    of version 'physical'; 0 where the surface has no lobe (R^2 = 0)."""
    if specular <= 0.0:
        return 0.0
    c2 = cos_inc * cos_inc
    tan2 = (1.0 - c2) / c2
    return specular * wp.exp(-tan2 / two_slope2) / (lobe_scale * two_slope2 * c2 * c2)


@wp.func
def backscatter_per_area(mu: float, specular: float, two_slope2: float, lobe_scale: float, cos_inc: float) -> float:
    """sigma(incidence): Lambert mu cos^2 plus the Kirchhoff lobe (``specular_per_area``)."""
    return mu * (cos_inc * cos_inc) + specular_per_area(specular, two_slope2, lobe_scale, cos_inc)


@wp.func
def facet_weight(p: SonarParams, ray: PassRay, t: float, cos_inc: float) -> float:
    """Area a ray stands for on the surface it hits, over the flat-seabed area of the pixel it lands in.

    The fan's rays are spaced evenly in aimed range; where they cross the flat seabed each stands
    for 1/rays of a pixel's area. A facet met at distance t (not at the aimed range) with incidence
    theta collects rays at a density higher by (u / t) sin(depression) / cos(theta) per unit area,
    and the pixel where it lands (slant columns) has a flat-seabed area cos(grazing) larger or
    smaller than the aimed one: sigma times this weight, summed over a pixel's rays and divided by
    their number, is the backscatter per flat-seabed area; on the flat seabed it is exactly sigma.
    """
    h2 = ray.altitude_m * ray.altitude_m
    if p.ground_range != 0:
        return ray.sin_depression * (t / ray.aim_slant_m) / cos_inc
    ground_hit = wp.sqrt(wp.max(t * t - h2, 0.0))
    ground_aim = wp.max(wp.sqrt(wp.max(ray.aim_slant_m * ray.aim_slant_m - h2, 0.0)), 1.0e-3)
    return ray.sin_depression * (ground_hit / ground_aim) / cos_inc


@wp.func
def ray_returns(p: SonarParams, ray: PassRay, weight: float, diffuse: float, glint: float, coherent: int) -> wp.vec2:
    """(diffuse, specular) intensity one ray brings to its bin: sigma per area times the facet
    weight (each capped), times the two-way beam pattern in the full physics. Without ``coherent``
    (version 'physical') both are one incoherent sum in the first component, as its stores were made."""
    intensity = float(0.0)
    if coherent != 0:
        intensity = wp.min(diffuse * weight, MAX_RAY_INTENSITY)
        glint = wp.min(glint * weight, MAX_RAY_INTENSITY)
    else:
        intensity = wp.min((diffuse + glint) * weight, MAX_RAY_INTENSITY)
        glint = 0.0
    if p.full != 0:
        dep = wp.asin(ray.sin_depression)
        # roll lifts the port beam's axis: its depression is the tilt minus the roll
        beam = gaussian_beam(dep - p.beam_tilt_rad + ray.roll_rad, p.beam_width_v_rad)
        beam = beam * gaussian_beam(ray.psi_rad, p.beam_width_h_rad)
        intensity = intensity * beam * beam  # calibrated: TVG removes spreading and absorption
        glint = glint * beam * beam
    return wp.vec2(intensity, glint)


@wp.func
def add_return(p: SonarParams, out_energy: wp.array3d(dtype=float), out_energy_fixed: wp.array3d(dtype=wp.int64),
               v: int, ping: int, b: int, intensity: float):
    """Add one ray's intensity to a bin: 64-bit fixed point (order independent) or float atomics."""
    if p.deterministic != 0:
        wp.atomic_add(out_energy_fixed, v, ping, b, wp.int64(intensity * FIXED_POINT_SCALE + 0.5))
    else:
        wp.atomic_add(out_energy, v, ping, b, intensity)


@wp.kernel
def cast_views_physical(
    scene_mesh: wp.uint64,
    terrain: Heightfield,
    terrain_face_count: int,
    p: SonarParams,
    lobe_scale: float,
    coherent: int,
    # Per view
    view_scene: wp.array(dtype=int),
    view_heading_rad: wp.array(dtype=float),
    view_fan_first: wp.array(dtype=int),
    view_fan_count: wp.array(dtype=int),
    view_geometry: wp.array2d(dtype=float),
    view_ping_motion: wp.array3d(dtype=float),
    # Per scene
    scene_mu_target: wp.array(dtype=float),
    scene_specular: wp.array(dtype=float),
    scene_two_slope2: wp.array(dtype=float),
    scene_mu_seabed: wp.array(dtype=float),
    scene_texture_seed: wp.array(dtype=wp.uint32),
    texture: wp.array2d(dtype=float),
    # Outputs, [view, ping, bin]; with ``coherent`` the specular returns go to out_specular*
    out_energy: wp.array3d(dtype=float),
    out_energy_fixed: wp.array3d(dtype=wp.int64),
    out_specular: wp.array3d(dtype=float),
    out_specular_fixed: wp.array3d(dtype=wp.int64),
    out_hits: wp.array3d(dtype=int),
    out_lost: wp.array3d(dtype=int),
):
    v, ping_ray, k = wp.tid()
    if k >= view_fan_count[v]:
        return
    ping = ping_ray / p.along_rays
    ray = pass_ray(p, view_geometry, view_ping_motion, v, view_heading_rad[v], view_fan_first[v], ping,
                   ping_ray - ping * p.along_rays, k)
    scene = view_scene[v]
    # This view's own far window edge (as seen from this ping), so that a view never depends on
    # the other views of its launch: a hit beyond it could not land in the image anyway.
    max_range = view_geometry[v, VIEW_BIN_NEAR] + float(p.bin_count) * p.bin_size_m
    if p.ground_range != 0:
        max_range = wp.sqrt(max_range * max_range + ray.altitude_m * ray.altitude_m)
    hit = scene_query(scene_mesh, terrain, scene, ray.origin, ray.direction, max_range)  # BVH or grid walk
    aim_in_window = ray.aim_bin >= 0 and ray.aim_bin < p.bin_count
    if not hit.result:
        if aim_in_window:
            wp.atomic_add(out_lost, v, ping, ray.aim_bin, COUNT_SHIFT)
        return
    on_target = hit.face >= terrain_face_count
    if on_target and aim_in_window:
        wp.atomic_add(out_lost, v, ping, ray.aim_bin, 1)  # the aimed seabed is in the target's shadow

    t = hit.t
    u = t
    if p.ground_range != 0:
        u = wp.sqrt(wp.max(t * t - ray.altitude_m * ray.altitude_m, 0.0))
    b = int(wp.floor((u - view_geometry[v, VIEW_BIN_NEAR]) / p.bin_size_m))
    if b < 0 or b >= p.bin_count:
        return
    cos_inc = wp.abs(wp.dot(hit.normal, ray.direction))
    returns = wp.vec2(0.0, 0.0)  # (diffuse, specular) intensity of this ray
    if cos_inc > 1.0e-3:
        diffuse = float(0.0)
        glint = float(0.0)
        if on_target:
            diffuse = scene_mu_target[scene] * (cos_inc * cos_inc)
            glint = specular_per_area(scene_specular[scene], scene_two_slope2[scene], lobe_scale, cos_inc)
        else:
            point = ray.origin + ray.direction * t
            mu = scene_mu_seabed[scene] * seabed_reflectivity(p, point, scene_texture_seed[scene], texture)
            diffuse = mu * cos_inc * cos_inc
        returns = ray_returns(p, ray, facet_weight(p, ray, t, cos_inc), diffuse, glint, coherent)

    add_return(p, out_energy, out_energy_fixed, v, ping, b, returns[0])
    if returns[1] > 0.0:
        add_return(p, out_specular, out_specular_fixed, v, ping, b, returns[1])
    if on_target:
        wp.atomic_add(out_hits, v, ping, b, COUNT_SHIFT)
    else:
        wp.atomic_add(out_hits, v, ping, b, 1)


@wp.func
def bin_energy(p: SonarParams, energy: wp.array3d(dtype=float), energy_fixed: wp.array3d(dtype=wp.int64), v: int,
               ping: int, b: int) -> float:
    """Summed returns of one bin (0 outside the image)."""
    if b < 0 or b >= p.bin_count:
        return 0.0
    if p.deterministic != 0:
        return float(energy_fixed[v, ping, b]) / FIXED_POINT_SCALE
    return energy[v, ping, b]


SPECKLE_STREAM = 4194304  # 2^22: speckle draws use rand_init offsets past the noise's per-pixel ones
SPECKLE_LOOK_STRIDE = 1048576  # 2^20 offsets per look


@wp.func
def look_phasor(p: SonarParams, seed: wp.uint32, ping: int, b: int, cell_pings: int, cell_bins: int,
                look: int) -> wp.vec2:
    """One look's sum of unit complex Gaussians over the pixel's cell_pings x cell_bins grid samples
    (re, im), the samples shared with the neighbouring pixels: the draw of ``cell_speckle`` and
    ``rician_speckle`` alike."""
    stride = p.bin_count + cell_bins
    re = float(0.0)
    im = float(0.0)
    for i in range(cell_pings):
        for j in range(cell_bins):
            state = wp.rand_init(wp.int32(seed), SPECKLE_STREAM + look * SPECKLE_LOOK_STRIDE + (ping + i) * stride + b + j)
            re += wp.randn(state)
            im += wp.randn(state)
    return wp.vec2(re, im)


@wp.func
def cell_speckle(p: SonarParams, seed: wp.uint32, ping: int, b: int, cell_pings: int, cell_bins: int) -> float:
    """Speckle of mean 1, correlated over the resolution cell: each look is |sum of unit complex
    Gaussians over cell_pings x cell_bins grid samples|^2 normalised, the samples shared with the
    neighbouring pixels (so neighbours overlap in (cell - lag) / cell of their sums); L looks averaged."""
    total = float(0.0)
    for look in range(p.speckle_looks):
        z = look_phasor(p, seed, ping, b, cell_pings, cell_bins, look)
        re = z[0]
        im = z[1]
        total += (re * re + im * im) / (2.0 * float(cell_pings * cell_bins))
    return total / float(p.speckle_looks)


@wp.func
def rician_speckle(p: SonarParams, seed: wp.uint32, ping: int, b: int, cell_pings: int, cell_bins: int,
                   coherent: float, diffuse: float) -> float:
    """Intensity of a pixel whose coherent (specular) part adds to its diffuse phasor:
    (1/L) sum over looks of |sqrt(coherent) + sqrt(diffuse) z|^2, z the look's unit complex Gaussian
    of ``cell_speckle`` (same draws, correlated over the resolution cell). Pure diffuse pixels are
    exponential (contrast 1 for one look), pure coherent ones have no speckle, mixed ones are Rician
    with K = coherent / diffuse: mean coherent + diffuse, contrast sqrt(1 + 2K) / (1 + K)."""
    total = float(0.0)
    amplitude = wp.sqrt(coherent)
    scale = wp.sqrt(diffuse / (2.0 * float(cell_pings * cell_bins)))
    for look in range(p.speckle_looks):
        z = look_phasor(p, seed, ping, b, cell_pings, cell_bins, look)
        re = z[0]
        im = z[1]
        a = amplitude + scale * re
        c = scale * im
        total += a * a + c * c
    return total / float(p.speckle_looks)


@wp.func
def blurred_energy(p: SonarParams, pulse_spill: float, energy: wp.array3d(dtype=float),
                   energy_fixed: wp.array3d(dtype=wp.int64), v: int, ping: int, b: int) -> float:
    """A bin's summed returns after the pulse spreads each over c tau / 2 in range: a share
    ``pulse_spill`` reaches each neighbouring bin."""
    value = (1.0 - 2.0 * pulse_spill) * bin_energy(p, energy, energy_fixed, v, ping, b)
    if pulse_spill > 0.0:
        value += pulse_spill * (bin_energy(p, energy, energy_fixed, v, ping, b - 1) + bin_energy(p, energy, energy_fixed, v, ping, b + 1))
    return value


@wp.kernel
def finalize_views_physical(
    p: SonarParams,
    saturation: float,
    pulse_spill: float,
    speckle_cell_pings: int,
    speckle_cell_bins: int,
    coherent: int,
    view_seed: wp.array(dtype=wp.uint32),
    view_noise_level: wp.array(dtype=float),
    noise_floor: wp.array2d(dtype=float),
    energy: wp.array3d(dtype=float),
    energy_fixed: wp.array3d(dtype=wp.int64),
    specular: wp.array3d(dtype=float),
    specular_fixed: wp.array3d(dtype=wp.int64),
    hits: wp.array3d(dtype=int),
    lost: wp.array3d(dtype=int),
    # Outputs
    out_image: wp.array3d(dtype=float),
    out_labels: wp.array3d(dtype=wp.uint8),
):
    v, ping, b = wp.tid()
    rays = p.rays_per_bin * p.along_rays
    value = blurred_energy(p, pulse_spill, energy, energy_fixed, v, ping, b) / float(rays)
    glint = float(0.0)
    if coherent != 0:
        glint = blurred_energy(p, pulse_spill, specular, specular_fixed, v, ping, b) / float(rays)
    out_labels[v, ping, b] = pixel_label(hits[v, ping, b], lost[v, ping, b], rays)
    if p.full != 0:
        state = wp.rand_init(wp.int32(view_seed[v]), ping * p.bin_count + b)
        if p.speckle_looks > 0:
            if coherent != 0:
                value = rician_speckle(p, view_seed[v], ping, b, speckle_cell_pings, speckle_cell_bins, glint, value)
            else:
                value = value * cell_speckle(p, view_seed[v], ping, b, speckle_cell_pings, speckle_cell_bins)
        else:
            value = value + glint
        # the sonar equation's noise floor of this range bin, plus any extra (ablation) noise
        noise = noise_floor[v, b] + view_noise_level[v]
        value = value + noise * (-wp.log(1.0 - wp.randf(state)))
        value = wp.min(value, saturation)  # version 'physical' only: 'physical-2' passes the float32 maximum
    else:
        value = value + glint
    out_image[v, ping, b] = value


@wp.kernel
def terrain_heights_seabed(
    scene_seed: wp.array(dtype=wp.uint32),
    scene_amplitude_m: wp.array(dtype=float),
    scene_wavelength_m: wp.array(dtype=float),
    scene_persistence: wp.array(dtype=float),
    scene_ripple: wp.array(dtype=wp.vec4),
    scene_stones: wp.array(dtype=wp.vec2),
    octaves: int,
    grid_size: int,
    spacing_m: float,
    # Outputs
    out_points: wp.array(dtype=wp.vec3),
):
    """fBm relief (as ``_kernels.terrain_heights``) plus sand ripples and gravel stones.

    scene_ripple: (height [m], wavelength [m], crest normal direction [rad], defect strength);
    scene_stones: (largest stone height [m], stone size [m]).
    """
    s, iy, ix = wp.tid()
    half = 0.5 * float(grid_size - 1) * spacing_m
    x = float(ix) * spacing_m - half
    y = float(iy) * spacing_m - half
    xy = wp.vec2(x, y)
    state = wp.rand_init(wp.int32(scene_seed[s]))
    z = scene_amplitude_m[s] * fbm(state, xy / scene_wavelength_m[s], octaves, scene_persistence[s])
    ripple = scene_ripple[s]
    if ripple[0] > 0.0:
        wavelength = ripple[1]
        across = x * wp.cos(ripple[2]) + y * wp.sin(ripple[2])
        # defects: a slowly varying phase bends, splits and ends crests; the height wanders
        bend = fbm(wp.rand_init(wp.int32(scene_seed[s]), 1), xy / (4.0 * wavelength), 2, 0.5)
        fade = wp.clamp(0.75 + 0.6 * fbm(wp.rand_init(wp.int32(scene_seed[s]), 2), xy / (2.5 * wavelength), 2, 0.5), 0.2, 1.0)
        phase = 6.2831853 * (across / wavelength + ripple[3] * bend)
        z += 0.5 * ripple[0] * fade * wp.sin(phase)
    stones = scene_stones[s]
    if stones[0] > 0.0:
        bump = wp.noise(wp.rand_init(wp.int32(scene_seed[s]), 3), xy / stones[1])
        z += stones[0] * wp.max(bump - 0.3, 0.0) / 0.7
    out_points[(s * grid_size + iy) * grid_size + ix] = wp.vec3(x, y, z)
