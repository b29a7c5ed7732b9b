"""Warp kernels of survey-geometry side scan: full-swath pings over tiles of procedural seabed.

The physics is the OID views' (``_kernels``): the same fBm relief (``_kernels.fbm``), seabed
reflectivity texture (``_kernels.seabed_reflectivity``), Gaussian beam pattern
(``_kernels.gaussian_beam``), Lambert's law, two-way spreading and absorption against the receiver's
TVG, and the same finalisation (``_kernels.finalize_views``: labels, speckle, additive noise). What
differs is the geometry: every ping of a survey line casts a fan to both sides, port and
starboard, from slant range 0 to the sonar's range, from the vehicle's own pose (position,
heading, roll, pitch), and the seabed is a tile of a world-anchored grid.

``SwathConfig.physics_version`` 'physical-2' adds the physical model's specular lobe
(``_kernels_physical.specular_per_area`` with the acoustic lobe scale, ``materials.py``) to the
targets that have one, weights every ray by the area it stands for (``_kernels_physical.facet_weight``)
and keeps the specular energy apart from the diffuse, so that the finalisation
(``_kernels_physical.finalize_views_physical``) gives glints their Rician statistics; 'legacy' is
Lambert's law alone, as the survey lines were first rendered.
"""

import warp as wp

from sonarsim.physics import _kernels, _kernels_physical

# Nothing here is differentiated: skip the adjoint code (faster compiles).
wp.set_module_options({"enable_backward": False})


@wp.struct
class SwathParams:
    # Range bins (slant range from 0; bin b covers [b, b + 1) * bin_size_m)
    bin_count: int
    bin_size_m: float
    # Rays: the fan of one side is aimed at bins [fan_first_bin, bin_count), rays_per_bin each
    fan_first_bin: int
    fan_count: int
    rays_per_bin: int
    along_rays: int
    first_side: int  # the launch's side index 0 is this side (0 port, 1 starboard)
    max_slant_m: float
    # Beam and gain
    beam_width_h_rad: float
    beam_tilt_rad: float
    beam_width_v_rad: float
    absorption_db_per_m: float
    tvg_exponent: float
    reference_range_m: float
    full: int
    deterministic: int
    # Physics version 'physical-2' (1) or 'legacy' (0): the lobe, facet weights, coherent glints
    coherent: int
    lobe_scale: float


@wp.func
def two_way_gain(s: SwathParams, slant_m: float) -> float:
    """Receiver TVG (10 N log10 r, N = ``tvg_exponent``, plus the absorption) against two-way
    spherical spreading (40 log10 r) and absorption, as a linear factor: r^(N - 4) relative to
    ``reference_range_m`` (the OID views' closest range, so a swath and an OID view of one target
    share one scale). With the default N = 3 a residual 1/r remains, as ``SonarConfig.tvg_exponent``
    documents ("30 log r").
    """
    r_rel = slant_m / s.reference_range_m
    absorption_db = 2.0 * s.absorption_db_per_m * (slant_m - s.reference_range_m)
    loss_db = 40.0 * wp.log10(r_rel) + absorption_db
    gain_db = 10.0 * s.tvg_exponent * wp.log10(r_rel) + absorption_db
    return wp.pow(10.0, (gain_db - loss_db) / 10.0)


@wp.kernel
def tile_heights(
    seed: wp.uint32,
    amplitude_m: float,
    wavelength_m: float,
    persistence: float,
    octaves: int,
    first_ix: int,
    first_iy: int,
    columns: int,
    spacing_m: float,
    # Outputs
    out_points: wp.array(dtype=wp.vec3),
):
    # Vertex (ix, iy) of the tile is vertex (first_ix + ix, first_iy + iy) of one world grid: its
    # coordinates and height depend on the world indices alone, so two tiles that share a border
    # share its vertices bit for bit, whichever block of pings asked for them.
    iy, ix = wp.tid()
    x = float(first_ix + ix) * spacing_m
    y = float(first_iy + iy) * spacing_m
    state = wp.rand_init(wp.int32(seed))
    z = amplitude_m * _kernels.fbm(state, wp.vec2(x, y) / wavelength_m, octaves, persistence)
    out_points[iy * columns + ix] = wp.vec3(x, y, z)


@wp.kernel
def seabed_heights_at(
    seed: wp.uint32,
    amplitude_m: float,
    wavelength_m: float,
    persistence: float,
    octaves: int,
    points_xy: wp.array(dtype=wp.vec2),
    # Outputs
    out_z: wp.array(dtype=float),
):
    """The relief's height at arbitrary points (where targets rest) [m]."""
    i = wp.tid()
    state = wp.rand_init(wp.int32(seed))
    out_z[i] = amplitude_m * _kernels.fbm(state, points_xy[i] / wavelength_m, octaves, persistence)


@wp.kernel
def tile_faces(
    columns: int,
    # Outputs
    out_indices: wp.array(dtype=int),
):
    """Two counter-clockwise triangles (seen from above) per cell of a rows x columns grid."""
    iy, ix = wp.tid()
    cells_x = columns - 1
    v00 = iy * columns + ix
    v10 = v00 + 1
    v01 = v00 + columns
    v11 = v01 + 1
    face = (iy * cells_x + ix) * 2
    out_indices[3 * face + 0] = v00
    out_indices[3 * face + 1] = v10
    out_indices[3 * face + 2] = v11
    out_indices[3 * face + 3] = v00
    out_indices[3 * face + 4] = v11
    out_indices[3 * face + 5] = v01


@wp.func
def fan_direction(sin_dep: float, cos_dep: float, psi: float, side_sign: float, pitch: float, heading: float) -> wp.vec3:
    """World direction of a fan ray of depression asin(sin_dep), along-track angle psi, on one side.

    Body frame x forward, y port, z up: the fan lies in the body's y-z plane, spread by psi
    along-track. Pitch (nose up positive) turns it about y, so a nose-up vehicle looks ahead; then
    the heading (counter-clockwise from +x) turns it into the world.
    """
    body = wp.vec3(cos_dep * wp.sin(psi), side_sign * cos_dep * wp.cos(psi), -sin_dep)
    cp = wp.cos(pitch)
    sp = wp.sin(pitch)
    x1 = body[0] * cp - body[2] * sp
    z1 = body[0] * sp + body[2] * cp
    ch = wp.cos(heading)
    sh = wp.sin(heading)
    return wp.normalize(wp.vec3(x1 * ch - body[1] * sh, x1 * sh + body[1] * ch, z1))


@wp.func
def beam_and_gain(s: SwathParams, sin_dep: float, psi: float, side_sign: float, roll_rad: float, t: float) -> wp.vec2:
    """(one-way beam pattern, ``two_way_gain``) of a ray. Roll (starboard down positive) turns the
    starboard transducer's axis down and the port one's up; the vertical pattern is about that
    axis, the horizontal about psi = 0."""
    axis_depression = s.beam_tilt_rad - side_sign * roll_rad
    beam = _kernels.gaussian_beam(wp.asin(sin_dep) - axis_depression, s.beam_width_v_rad)
    beam = beam * _kernels.gaussian_beam(psi, s.beam_width_h_rad)
    return wp.vec2(beam, two_way_gain(s, t))


@wp.func
def lambert_and_glint(p: _kernels.SonarParams, s: SwathParams, mu: float, target: int,
                      target_specular: wp.array(dtype=float), target_two_slope2: wp.array(dtype=float),
                      cos_inc: float, h: float, aim_slant: float, sin_dep: float, t: float) -> wp.vec2:
    """(diffuse, specular) intensity of one ray before the beam and gain: Lambert mu cos^2 and, in
    version 'physical-2', the lobe of ``target`` (-1: the seabed, none) in the acoustic convention
    (``_kernels_physical.specular_per_area``), each weighted by the area the ray stands for on the
    surface it hits (``_kernels_physical.facet_weight``, 1 on the flat seabed) and capped."""
    intensity = mu * cos_inc * cos_inc  # Lambert's law for backscatter
    if s.coherent == 0:
        return wp.vec2(intensity, 0.0)
    glint = float(0.0)
    weight = float(0.0)
    if cos_inc > 1.0e-3:
        if target >= 0:
            glint = _kernels_physical.specular_per_area(target_specular[target], target_two_slope2[target],
                                                        s.lobe_scale, cos_inc)
        ray = _kernels_physical.PassRay()
        ray.altitude_m = h
        ray.aim_slant_m = aim_slant
        ray.sin_depression = sin_dep
        weight = _kernels_physical.facet_weight(p, ray, t, cos_inc)
    return wp.vec2(wp.min(intensity * weight, _kernels_physical.MAX_RAY_INTENSITY),
                   wp.min(glint * weight, _kernels_physical.MAX_RAY_INTENSITY))


@wp.kernel
def cast_swath(
    mesh: wp.uint64,
    terrain_face_count: int,
    p: _kernels.SonarParams,
    s: SwathParams,
    # Per ping of the block
    ping_position: wp.array(dtype=wp.vec3),
    ping_heading_rad: wp.array(dtype=float),
    ping_roll_rad: wp.array(dtype=float),
    ping_pitch_rad: wp.array(dtype=float),
    # Materials
    face_target: wp.array(dtype=int),
    target_mu: wp.array(dtype=float),
    target_specular: wp.array(dtype=float),
    target_two_slope2: wp.array(dtype=float),
    seabed_mu: float,
    texture_seed: wp.uint32,
    texture: wp.array2d(dtype=float),
    # Outputs, [ping * 2 + side, 1, bin] (side 0 port, 1 starboard); out_specular*: the lobe's
    out_energy: wp.array3d(dtype=float),
    out_energy_fixed: wp.array3d(dtype=wp.int64),
    out_specular: wp.array3d(dtype=float),
    out_specular_fixed: wp.array3d(dtype=wp.int64),
    out_hits: wp.array3d(dtype=int),
    out_lost: wp.array3d(dtype=int),
):
    ping, launch_side, k = wp.tid()
    side = s.first_side + launch_side
    along = k / s.fan_count  # along-track ray, then fan ray f
    f = k - along * s.fan_count
    origin = ping_position[ping]
    h = origin[2]  # height over the reference plane
    # Aim at a slant range spaced uniformly, rays_per_bin to a bin, on the flat seabed z = 0 below
    # the vehicle: on a flat seabed every bin then receives the same number of rays, as in the
    # OID views, and the pixel is the mean return per aimed ray.
    aim_slant = (float(s.fan_first_bin) + (float(f) + 0.5) / float(s.rays_per_bin)) * s.bin_size_m
    sin_dep = wp.min(h / wp.max(aim_slant, 1.0e-3), 1.0)
    cos_dep = wp.sqrt(1.0 - sin_dep * sin_dep)
    aim_bin = s.fan_first_bin + f / s.rays_per_bin
    side_sign = 1.0 - 2.0 * float(side)  # +1 port (left of the heading), -1 starboard
    psi = s.beam_width_h_rad * ((float(along) + 0.5) / float(s.along_rays) - 0.5)
    direction = fan_direction(sin_dep, cos_dep, psi, side_sign, ping_pitch_rad[ping], ping_heading_rad[ping])
    v = ping * 2 + side
    aim_in_window = aim_bin >= 0 and aim_bin < s.bin_count
    hit = wp.mesh_query_ray(mesh, origin, direction, s.max_slant_m)
    if not hit.result:
        if aim_in_window:
            wp.atomic_add(out_lost, v, 0, aim_bin, _kernels.COUNT_SHIFT)
        return
    on_target = hit.face >= terrain_face_count
    if on_target and aim_in_window:
        # The seabed this ray was aimed at is hidden by a target: its acoustic shadow.
        wp.atomic_add(out_lost, v, 0, aim_bin, 1)

    t = hit.t
    b = int(wp.floor(t / s.bin_size_m))
    if b < 0 or b >= s.bin_count:
        return
    cos_inc = wp.abs(wp.dot(hit.normal, direction))
    mu = float(0.0)
    target = int(-1)  # the seabed
    if on_target:
        target = face_target[hit.face - terrain_face_count]
        mu = target_mu[target]
    else:
        mu = seabed_mu * _kernels.seabed_reflectivity(p, origin + direction * t, texture_seed, texture)
    returns = lambert_and_glint(p, s, mu, target, target_specular, target_two_slope2, cos_inc, h, aim_slant, sin_dep, t)
    if s.full != 0:
        beam_gain = beam_and_gain(s, sin_dep, psi, side_sign, ping_roll_rad[ping], t)
        beam = beam_gain[0]  # (this order of products keeps version 'legacy' bit for bit)
        returns = wp.vec2(returns[0] * beam * beam * beam_gain[1], returns[1] * beam * beam * beam_gain[1])
    intensity = returns[0]
    glint = returns[1]
    _kernels_physical.add_return(p, out_energy, out_energy_fixed, v, 0, b, intensity)
    if glint > 0.0:
        _kernels_physical.add_return(p, out_specular, out_specular_fixed, v, 0, b, glint)
    if on_target:
        wp.atomic_add(out_hits, v, 0, b, _kernels.COUNT_SHIFT)
    else:
        wp.atomic_add(out_hits, v, 0, b, 1)
