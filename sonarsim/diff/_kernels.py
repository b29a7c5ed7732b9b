"""Warp kernels of the differentiable forward model, recorded on a ``wp.Tape``.

Four launches per render, each thread one (view, ping, element) of a ping's ground line:

1. ``ground_elements``: the element's height (seabed grid plus the posed target's 2.5-D top),
   its normal, the backscatter it returns (materials, beam pattern, surface area) and the height
   margin it needs to be visible;
2. ``occlusion_terms`` and ``soft_visibility``: the soft shadow test against every nearer
   element of the same ping;
3. ``splat_elements``: the visible energy splatted into slant-range bins with a Gaussian kernel.

Only this module is compiled with adjoints (``enable_backward``); the ordinary renderer's
kernels are left without them, so their bytes and speed do not change. No kernel here carries a
local variable through a dynamic loop (Warp's adjoint of such a loop is wrong): sums go through
atomics, whose adjoints are exact (the gradient tests check it against finite differences).
"""

import warp as wp

from sonarsim.physics._kernels import gaussian_beam
from sonarsim.physics._kernels_physical import backscatter_per_area
from sonarsim.physics.materials import ACOUSTIC_LOBE_SCALE as _ACOUSTIC_LOBE_SCALE

ACOUSTIC_LOBE_SCALE = wp.constant(_ACOUSTIC_LOBE_SCALE)

wp.set_module_options({"enable_backward": True})

TARGET_NONE = 0
TARGET_BOX = 1
TARGET_CYLINDER = 2
EXP_CAP = 50.0  # cap of exp() arguments: exp(50) keeps float32 finite, a shadow is 0 long before
MIN_COS_INCIDENCE = 1.0e-3  # the ordinary renderer's grazing cut-off (cos_inc > 1e-3)
SMOOTH_ABS_EPS = 1.0e-3  # |x| ~ sqrt(x^2 + eps^2) - eps: the resting height is smooth in the tilts


@wp.struct
class DiffParams:
    # Pings and bins
    ping_count: int
    ping_spacing_m: float
    first_ping_m: float
    bin_count: int
    bin_size_m: float
    # The ground line of a ping: elements spaced evenly in ground distance from the track
    element_count: int
    element_near_m: float
    element_spacing_m: float
    # Seabed grid (centred on the scene's origin)
    grid_spacing_m: float
    # Target
    target_kind: int
    edge_m: float
    height_softness_m: float
    normal_step_m: float
    # Visibility
    tau_m: float
    gap_elements: int
    facing_width: float
    # Beam
    use_beam: int
    beam_width_v_rad: float
    along_beam_gain: float
    kernel_sigma_bins: float


@wp.func
def sigmoid(x: float) -> float:
    """Logistic function, written so that neither branch overflows (its adjoint stays finite)."""
    if x >= 0.0:
        return 1.0 / (1.0 + wp.exp(-x))
    e = wp.exp(x)
    return e / (1.0 + e)


@wp.func
def softplus(x: float, t: float) -> float:
    """t log(1 + exp(x / t)): a smooth max(x, 0) of width t."""
    return wp.max(x, 0.0) + t * wp.log(1.0 + wp.exp(-wp.abs(x) / t))


@wp.func
def smooth_abs(x: float) -> float:
    return wp.sqrt(x * x + SMOOTH_ABS_EPS * SMOOTH_ABS_EPS) - SMOOTH_ABS_EPS


@wp.func
def sigma_per_area(mu: float, reflection: float, rms_slope: float, cos_inc: float) -> float:
    """Backscatter per unit area of a material: the physical model's own function (one source
    of truth), called with its arguments (mu, R^2, 2 s^2, the acoustic lobe scale 4 pi of version
    'physical-2', cos incidence)."""
    return backscatter_per_area(mu, reflection, 2.0 * rms_slope * rms_slope, ACOUSTIC_LOBE_SCALE, cos_inc)


@wp.func
def grid_height(heights: wp.array2d(dtype=float), p: DiffParams, x: float, y: float) -> float:
    """Bilinear height of the seabed grid at (x, y) [m]; the grid's edge values beyond it."""
    rows = heights.shape[0]
    cols = heights.shape[1]
    u = wp.clamp(x / p.grid_spacing_m + 0.5 * float(cols - 1), 0.0, float(cols - 1))
    v = wp.clamp(y / p.grid_spacing_m + 0.5 * float(rows - 1), 0.0, float(rows - 1))
    c0 = wp.min(int(u), cols - 2)
    r0 = wp.min(int(v), rows - 2)
    fu = u - float(c0)
    fv = v - float(r0)
    top = heights[r0, c0] * (1.0 - fu) + heights[r0, c0 + 1] * fu
    bottom = heights[r0 + 1, c0] * (1.0 - fu) + heights[r0 + 1, c0 + 1] * fu
    return top * (1.0 - fv) + bottom * fv


@wp.func
def target_rotation(pose: wp.array(dtype=float)) -> wp.mat33:
    """Yaw @ pitch @ roll, as ``targets.target_mesh`` turns a body (roll first)."""
    cy = wp.cos(pose[2])
    sy = wp.sin(pose[2])
    ct = wp.cos(pose[3])
    st = wp.sin(pose[3])
    cr = wp.cos(pose[4])
    sr = wp.sin(pose[4])
    yaw = wp.mat33(cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0)
    pitch = wp.mat33(ct, 0.0, st, 0.0, 1.0, 0.0, -st, 0.0, ct)
    roll = wp.mat33(1.0, 0.0, 0.0, 0.0, cr, -sr, 0.0, sr, cr)
    return yaw * pitch * roll


@wp.struct
class TargetTop:
    height_m: float  # absolute height of the body's top over (x, y) [m]
    footprint: float  # soft indicator of (x, y) being under the body, in [0, 1]


@wp.func
def body_top(p: DiffParams, dims: wp.array(dtype=float), rot: wp.mat33, q0: wp.vec3, centre_z: float) -> TargetTop:
    """Top of the posed body above a point whose body coordinates at the centre's height are q0.

    A vertical line through the point is q(z) = q0 + b z in body coordinates (b = R^T e_z). Box:
    the top face q_z = h_z, its footprint the box's x and y extents there (the tilted side faces'
    thin upward strips are left to the footprint's soft edge). Cylinder (axis body x): the upper
    root of q_y^2 + q_z^2 = r^2, its footprint where the root is real and within the length.
    """
    b = wp.vec3(rot[2, 0], rot[2, 1], rot[2, 2])
    out = TargetTop()
    hx = 0.5 * dims[0]
    e = p.edge_m
    if p.target_kind == TARGET_BOX:
        hy = 0.5 * dims[1]
        hz = 0.5 * dims[2]
        z = (hz - q0[2]) / b[2]
        qx = q0[0] + b[0] * z
        qy = q0[1] + b[1] * z
        out.height_m = centre_z + z
        out.footprint = sigmoid((hx - qx) / e) * sigmoid((hx + qx) / e) * sigmoid((hy - qy) / e) * sigmoid((hy + qy) / e)
    else:
        r = 0.5 * dims[1]
        a = b[1] * b[1] + b[2] * b[2]
        bb = q0[1] * b[1] + q0[2] * b[2]
        c = q0[1] * q0[1] + q0[2] * q0[2] - r * r
        disc = bb * bb - a * c
        # a softplus of the discriminant rounds the silhouette (a 2.5-D wall anyway) over the
        # footprint's edge width, so that the root's slope stays finite and smooth there
        z = (-bb + wp.sqrt(softplus(disc, 2.0 * r * e) + 1.0e-8)) / a
        qx = q0[0] + b[0] * z
        out.height_m = centre_z + z
        out.footprint = sigmoid(disc / (a * 2.0 * r * e)) * sigmoid((hx - qx) / e) * sigmoid((hx + qx) / e)
    return out


@wp.struct
class Surface:
    height_m: float
    on_target: float  # share of the surface that is the target's, in [0, 1]


@wp.func
def surface_at(heights: wp.array2d(dtype=float), p: DiffParams, pose: wp.array(dtype=float),
               dims: wp.array(dtype=float), x: float, y: float) -> Surface:
    """Height of the scene at (x, y): max(seabed, target top), made smooth (softplus over the
    seabed, times the target's soft footprint), so that it depends smoothly on pose and size."""
    seabed = grid_height(heights, p, x, y)
    out = Surface()
    out.height_m = seabed
    out.on_target = 0.0
    if p.target_kind == TARGET_NONE:
        return out
    rot = target_rotation(pose)
    # the body rests on the seabed under its position: its lowest point touches it
    ground = grid_height(heights, p, pose[0], pose[1])
    if p.target_kind == TARGET_BOX:
        half_up = 0.5 * dims[2]
        lift = 0.5 * (dims[0] * smooth_abs(rot[2, 0]) + dims[1] * smooth_abs(rot[2, 1]) + dims[2] * smooth_abs(rot[2, 2]))
    else:
        half_up = 0.5 * dims[1]
        lift = 0.5 * dims[0] * smooth_abs(rot[2, 0]) + 0.5 * dims[1] * wp.sqrt(1.0 - rot[2, 0] * rot[2, 0])
    # targets.target_mesh turns the body about its bottom centre: the geometric centre moves
    cx = pose[0] + half_up * rot[0, 2]
    cy = pose[1] + half_up * rot[1, 2]
    q0 = wp.transpose(rot) * wp.vec3(x - cx, y - cy, 0.0)
    top = body_top(p, dims, rot, q0, ground + lift)
    above = softplus(top.height_m - seabed, p.height_softness_m)
    out.height_m = seabed + top.footprint * above
    out.on_target = top.footprint * sigmoid((top.height_m - seabed) / p.height_softness_m)
    return out


@wp.kernel
def ground_elements(
    p: DiffParams,
    # Differentiated
    heights: wp.array2d(dtype=float),
    pose: wp.array(dtype=float),
    dims: wp.array(dtype=float),
    materials: wp.array2d(dtype=float),
    sensor: wp.array(dtype=float),
    # Per view
    view_heading_rad: wp.array(dtype=float),
    view_range_m: wp.array(dtype=float),
    # Outputs, [view, ping, element]
    out_elevation: wp.array3d(dtype=float),
    out_energy: wp.array3d(dtype=float),
    out_slant_m: wp.array3d(dtype=float),
    out_on_target: wp.array3d(dtype=float),
):
    v, ping, j = wp.tid()
    heading = view_heading_rad[v]
    track = wp.vec2(wp.cos(heading), wp.sin(heading))
    port = wp.vec2(-track[1], track[0])
    altitude = sensor[0]
    s = p.first_ping_m + float(ping) * p.ping_spacing_m
    g = p.element_near_m + (float(j) + 0.5) * p.element_spacing_m
    xy = port * (g - view_range_m[v]) + track * s
    here = surface_at(heights, p, pose, dims, xy[0], xy[1])
    # the normal from central differences of the smooth surface (a step below the soft edges)
    e = p.normal_step_m
    zx = (surface_at(heights, p, pose, dims, xy[0] + e, xy[1]).height_m - surface_at(heights, p, pose, dims, xy[0] - e, xy[1]).height_m) / (2.0 * e)
    zy = (surface_at(heights, p, pose, dims, xy[0], xy[1] + e).height_m - surface_at(heights, p, pose, dims, xy[0], xy[1] - e).height_m) / (2.0 * e)
    dz = here.height_m - altitude  # below the sonar: negative
    slant = wp.sqrt(g * g + dz * dz)
    stretch = wp.sqrt(1.0 + zx * zx + zy * zy)  # surface area per ground area
    cos_inc = (g * (zx * port[0] + zy * port[1]) - dz) / (slant * stretch)
    c = wp.max(cos_inc, MIN_COS_INCIDENCE)
    w = here.on_target
    sigma = (1.0 - w) * sigma_per_area(materials[0, 0], materials[0, 1], materials[0, 2], c) \
        + w * sigma_per_area(materials[1, 0], materials[1, 1], materials[1, 2], c)
    energy = sigma * p.element_spacing_m * stretch * sigmoid(cos_inc / p.facing_width)
    if p.use_beam != 0:
        dep = wp.atan2(-dz, g)
        beam = gaussian_beam(dep - sensor[1], p.beam_width_v_rad)
        energy = energy * beam * beam * p.along_beam_gain
    out_elevation[v, ping, j] = dz / g
    out_energy[v, ping, j] = energy
    out_slant_m[v, ping, j] = slant
    out_on_target[v, ping, j] = w


@wp.kernel
def occlusion_terms(
    p: DiffParams,
    elevation: wp.array3d(dtype=float),
    # Outputs, [view, ping, element]
    out_occlusion: wp.array3d(dtype=float),
):
    """One term exp(m_ij / tau) per pair (j, nearer element i beyond the gap), summed by atomics:
    m_ij = (a_i - a_j) g_j is the height [m] by which the line of sight over i passes above j
    (a = elevation slope from the sonar). A thread per pair rather than a loop per element keeps
    the sum free of a loop-carried variable, whose adjoint Warp's replayed loops get wrong."""
    v, ping, j, i = wp.tid()
    if i > j - p.gap_elements:
        return
    g_j = p.element_near_m + (float(j) + 0.5) * p.element_spacing_m
    margin = (elevation[v, ping, i] - elevation[v, ping, j]) * g_j
    wp.atomic_add(out_occlusion, v, ping, j, wp.exp(wp.min(margin / p.tau_m, EXP_CAP)))


@wp.kernel
def soft_visibility(
    occlusion: wp.array3d(dtype=float),
    # Outputs, [view, ping, element]
    out_visibility: wp.array3d(dtype=float),
):
    """visibility_j = 1 / (1 + sum_i exp(m_ij / tau)) = sigmoid(-M_j / tau) of the soft maximum
    M_j = tau log sum_i exp(m_ij / tau) of the margins: tends to 1 (seen) or 0 (shadow) as tau -> 0."""
    v, ping, j = wp.tid()
    out_visibility[v, ping, j] = 1.0 / (1.0 + occlusion[v, ping, j])


@wp.func
def bin_ground_width(p: DiffParams, bin_near_m: float, altitude: float, b: int) -> float:
    """Flat-seabed ground width of slant bin b [m] (the area a pixel stands for, per ping)."""
    lo = bin_near_m + float(b) * p.bin_size_m
    hi = lo + p.bin_size_m
    h2 = altitude * altitude
    return wp.max(wp.sqrt(wp.max(hi * hi - h2, 0.0)) - wp.sqrt(wp.max(lo * lo - h2, 0.0)), 1.0e-4)


@wp.kernel
def splat_elements(
    p: DiffParams,
    sensor: wp.array(dtype=float),
    view_bin_near_m: wp.array(dtype=float),
    energy: wp.array3d(dtype=float),
    visibility: wp.array3d(dtype=float),
    slant_m: wp.array3d(dtype=float),
    on_target: wp.array3d(dtype=float),
    speckle: wp.array3d(dtype=float),
    # Outputs, [view, ping, bin]
    out_image: wp.array3d(dtype=float),
    out_seabed_weight: wp.array3d(dtype=float),
    out_seabed_visible: wp.array3d(dtype=float),
    out_target_visible: wp.array3d(dtype=float),
):
    """Each element's visible energy spread over the bins by a Gaussian of its slant range
    (sigma in bins), integrated over each bin (erf), so the weights sum to 1; divided by the
    bin's flat-seabed ground width, a flat seabed reads its backscatter per area as the
    physical model's calibrated image does."""
    v, ping, j = wp.tid()
    bin_near = view_bin_near_m[v]
    x = (slant_m[v, ping, j] - bin_near) / p.bin_size_m
    sigma = p.kernel_sigma_bins
    first = wp.max(int(wp.floor(x - 4.0 * sigma)), 0)
    last = wp.min(int(wp.floor(x + 4.0 * sigma)), p.bin_count - 1)
    value = energy[v, ping, j] * visibility[v, ping, j]
    seabed = 1.0 - on_target[v, ping, j]
    scale = 1.0 / (1.4142135 * sigma)
    for b in range(first, last + 1):
        w = 0.5 * (wp.erf((float(b + 1) - x) * scale) - wp.erf((float(b) - x) * scale))
        width = bin_ground_width(p, bin_near, sensor[0], b)
        wp.atomic_add(out_image, v, ping, b, value * w * speckle[v, ping, b] / width)
        wp.atomic_add(out_seabed_weight, v, ping, b, seabed * w)
        wp.atomic_add(out_seabed_visible, v, ping, b, seabed * w * visibility[v, ping, j])
        wp.atomic_add(out_target_visible, v, ping, b, (1.0 - seabed) * w * visibility[v, ping, j])
