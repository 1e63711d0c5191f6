"""Taichi kernels: data-parallel work with no policy.

Nothing here initializes Taichi at import time. `ensure_taichi()` is the one
place that calls `ti.init`, lazily, on first use; every host wrapper calls it
before launching a kernel. Kernels are module-level and typed, inputs first,
outputs last.
"""



import contextlib
import os
import sys
import threading
import warnings

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")  # keep stdout for results
os.environ.setdefault("TI_LOG_LEVEL", "warn")

with warnings.catch_warnings():   # Taichi's own use of locale.getdefaultlocale (Python 3.11+)
    warnings.simplefilter("ignore", DeprecationWarning)
    import taichi as ti  # noqa: E402

_lock = threading.Lock()
_initialized = False


def ensure_taichi(arch: str | None = None) -> None:
    """Initialize Taichi once (CPU backend unless TFIBRE_ARCH or `arch` says otherwise)."""
    global _initialized
    if _initialized:
        return
    with _lock:
        if _initialized:
            return
        name = arch or os.environ.get("TFIBRE_ARCH", "cpu")
        verbose = os.environ.get("TFIBRE_VERBOSE", "") not in ("", "0")
        # ti.init prints a banner on stdout: to stderr with TFIBRE_VERBOSE (`tfibre --verbose`),
        # else nowhere, so that results on stdout stay clean and stderr quiet
        with contextlib.ExitStack() as stack:
            banner = sys.stderr if verbose else stack.enter_context(open(os.devnull, "w"))
            stack.enter_context(contextlib.redirect_stdout(banner))
            stack.enter_context(warnings.catch_warnings())
            warnings.simplefilter("ignore", DeprecationWarning)
            ti.init(arch=getattr(ti, name), default_fp=ti.f64, default_ip=ti.i32,
                    offline_cache=True)
        _initialized = True


f64_2d = ti.types.ndarray(dtype=ti.f64, ndim=2)
f64_1d = ti.types.ndarray(dtype=ti.f64, ndim=1)
i32_1d = ti.types.ndarray(dtype=ti.i32, ndim=1)
i32_2d = ti.types.ndarray(dtype=ti.i32, ndim=2)


@ti.kernel
def grid_neighbours(
    query_points: f64_2d,        # (Q, 3) query centres [L]
    query_radii: f64_1d,         # (Q,) search radius about each query [L]
    centres: f64_2d,             # (N, 3) current fibre centres [L]
    include: i32_1d,             # (N,) 1 where a fibre may be reported
    cell_start: i32_1d,          # (C + 1,) CSR offsets into cell_fibres
    cell_fibres: i32_1d,         # (N,) fibre indices sorted by cell
    grid_origin: f64_1d,         # (3,) lower corner of cell (0, 0, 0) [L]
    grid_shape: i32_1d,          # (3,) cells per axis
    cell_size: ti.f64,           # [L]
    skin: ti.f64,                # max distance a binned fibre has moved since binning [L]
    out_pairs: i32_2d,           # (capacity, 2) (query index, fibre index)
    out_count: i32_1d,           # (1,) number of pairs found (may exceed capacity)
):
    """Report every included fibre whose current centre is within the query radius.

    Fibres are binned by their centre at binning time; a fibre has moved at most
    `skin` since then, so cells are searched over radius + skin and the
    distance test uses the current centre: the result is exact.
    """
    capacity = out_pairs.shape[0]
    for q in range(query_points.shape[0]):
        radius = query_radii[q]
        reach = radius + skin
        low = ti.Vector([0, 0, 0])
        high = ti.Vector([0, 0, 0])
        for axis in ti.static(range(3)):
            lo = ti.cast(ti.floor((query_points[q, axis] - reach - grid_origin[axis]) / cell_size), ti.i32)
            hi = ti.cast(ti.floor((query_points[q, axis] + reach - grid_origin[axis]) / cell_size), ti.i32)
            low[axis] = ti.max(0, ti.min(lo, grid_shape[axis] - 1))
            high[axis] = ti.max(0, ti.min(hi, grid_shape[axis] - 1))
        for i in range(low[0], high[0] + 1):
            for j in range(low[1], high[1] + 1):
                for k in range(low[2], high[2] + 1):
                    cell = (i * grid_shape[1] + j) * grid_shape[2] + k
                    for slot in range(cell_start[cell], cell_start[cell + 1]):
                        fibre = cell_fibres[slot]
                        if include[fibre] != 0:
                            dx = centres[fibre, 0] - query_points[q, 0]
                            dy = centres[fibre, 1] - query_points[q, 1]
                            dz = centres[fibre, 2] - query_points[q, 2]
                            if dx * dx + dy * dy + dz * dz <= radius * radius:
                                index = ti.atomic_add(out_count[0], 1)
                                if index < capacity:
                                    out_pairs[index, 0] = q
                                    out_pairs[index, 1] = fibre


@ti.func
def _cell_range(point, reach: ti.f64, grid_origin: ti.template(), grid_shape: ti.template(), cell_size: ti.f64):
    """The lowest and highest cell (i, j, k) within `reach` of `point`, clamped to the grid."""
    low = ti.Vector([0, 0, 0])
    high = ti.Vector([0, 0, 0])
    for axis in ti.static(range(3)):
        lo = ti.cast(ti.floor((point[axis] - reach - grid_origin[axis]) / cell_size), ti.i32)
        hi = ti.cast(ti.floor((point[axis] + reach - grid_origin[axis]) / cell_size), ti.i32)
        low[axis] = ti.max(0, ti.min(lo, grid_shape[axis] - 1))
        high[axis] = ti.max(0, ti.min(hi, grid_shape[axis] - 1))
    return low, high


@ti.func
def _cell_distance_squared(point, i: ti.i32, j: ti.i32, k: ti.i32, grid_origin: ti.template(),
                           grid_shape: ti.template(), cell_size: ti.f64) -> ti.f64:
    """Squared distance from `point` to cell (i, j, k)'s box; 0 for the grid's outer cells
    along an axis where the point lies beyond them (they hold every centre out there)."""
    index = ti.Vector([i, j, k])
    total = 0.0
    for axis in ti.static(range(3)):
        low = grid_origin[axis] + index[axis] * cell_size
        high = low + cell_size
        if index[axis] == 0:
            low = -1e300
        if index[axis] == grid_shape[axis] - 1:
            high = 1e300
        gap = ti.max(0.0, ti.max(low - point[axis], point[axis] - high))
        total += gap * gap
    return total


@ti.func
def _row3(array: ti.template(), row: ti.i32):
    return ti.Vector([array[row, 0], array[row, 1], array[row, 2]])


CULL_RELATIVE = 1e-9    # the culling kernels widen every bound by this much, relatively,
CULL_ROUNDING = 1e-12   # and by this much of the magnitudes that round into the tested value


@ti.kernel
def side_side_may_cross(
    movers: i32_1d,              # (m,) moving fibres (sorted)
    velocities: f64_2d,          # (m, 3) dx/dt of the movers [U0]
    spins: f64_2d,               # (m, 3) dp/dt of the movers [U0/L]
    speeds: f64_1d,              # (m,) |dx/dt| [U0]
    fastest: ti.f64,             # max(speeds) [U0]
    horizon: ti.f64,             # the step's horizon h [L/U0]
    centres: f64_2d,             # (N, 3) current fibre centres [L]
    directions: f64_2d,          # (N, 3) unit axes
    cell_centres: f64_2d,        # (N, 3) the same, in the grid's cell order (cell_fibres)
    cell_directions: f64_2d,     # (N, 3)
    cell_mover: i32_1d,          # (N,) in cell order: the fibre's row in movers, -1 if static
    cell_start: i32_1d,          # the broad phase's grid, as in grid_neighbours
    cell_fibres: i32_1d,
    grid_origin: f64_1d,
    grid_shape: i32_1d,
    cell_size: ti.f64,
    skin: ti.f64,
    out_pairs: i32_2d,           # (capacity, 2) (mover, partner) fibres
    out_count: i32_1d,           # (1,) pairs found (may exceed capacity)
):
    """Every pair of a mover a and a fibre b (static, or moving with b > a) whose centres are
    within L + (|v_a| + |v_b|) h and whose triple product may reach zero in [0, h]: not
    |c0| > 2 (|c1| h + |c2| h^2 + |c3| h^3) (contacts._may_cross), each bound widened by
    CULL_RELATIVE and by CULL_ROUNDING times the magnitudes of the terms that round into
    c0..c3 and the distance. A superset of the pairs the NumPy broad phase and prefilter
    keep, whatever the rounding of either; the host tests those exactly. The partners are
    read in cell order (one cell's fibres are contiguous there)."""
    capacity = out_pairs.shape[0]
    for q in range(movers.shape[0]):
        a = movers[q]
        xa, pa = _row3(centres, a), _row3(directions, a)
        va, wa = _row3(velocities, q), _row3(spins, q)
        radius = (1.0 + (speeds[q] + fastest) * horizon) * (1.0 + CULL_RELATIVE) + CULL_ROUNDING
        reach = radius + skin
        low, high = _cell_range(xa, reach, grid_origin, grid_shape, cell_size)
        for i in range(low[0], high[0] + 1):
            for j in range(low[1], high[1] + 1):
                for k in range(low[2], high[2] + 1):
                    if _cell_distance_squared(xa, i, j, k, grid_origin, grid_shape, cell_size) <= reach * reach:
                        cell = (i * grid_shape[1] + j) * grid_shape[2] + k
                        for slot in range(cell_start[cell], cell_start[cell + 1]):
                            b = cell_fibres[slot]
                            row_b = cell_mover[slot]
                            if b != a and (row_b < 0 or b > a):
                                d = xa - _row3(cell_centres, slot)
                                speed_b = 0.0
                                vb = ti.Vector([0.0, 0.0, 0.0])
                                wb = ti.Vector([0.0, 0.0, 0.0])
                                if row_b >= 0:
                                    speed_b = speeds[row_b]
                                    vb, wb = _row3(velocities, row_b), _row3(spins, row_b)
                                near = (1.0 + (speeds[q] + speed_b) * horizon) * (1.0 + CULL_RELATIVE) + CULL_ROUNDING
                                if d.dot(d) <= near * near:
                                    pb = _row3(cell_directions, slot)
                                    dv = va - vb
                                    c0v = pa.cross(pb)
                                    c1v = pa.cross(wb) + wa.cross(pb)
                                    c2v = wa.cross(wb)
                                    c0 = d.dot(c0v)
                                    c1 = d.dot(c1v) + dv.dot(c0v)
                                    c2 = d.dot(c2v) + dv.dot(c1v)
                                    c3 = dv.dot(c2v)
                                    h = horizon
                                    bound = (ti.abs(c1) + (ti.abs(c2) + ti.abs(c3) * h) * h) * h
                                    nd, ndv, nw = d.norm(), dv.norm(), wa.norm() + wb.norm()
                                    nww = wa.norm() * wb.norm()
                                    scale = (nd + h * (nd * nw + ndv) + h * h * (nd * nww + ndv * nw)
                                             + h * h * h * ndv * nww)
                                    if not (ti.abs(c0) > 2.0 * bound * (1.0 + CULL_RELATIVE) + CULL_ROUNDING * scale):
                                        index = ti.atomic_add(out_count[0], 1)
                                        if index < capacity:
                                            out_pairs[index, 0] = a
                                            out_pairs[index, 1] = b


@ti.kernel
def projection_may_cross(
    fibres: i32_1d,              # (m,) fibres the drift projection moved
    bound: ti.f64,               # |triple product| above which a pair is not tested [L]
    radius: ti.f64,              # centre distance within which pairs are sought [L]
    centres: f64_2d,             # (N, 3) current fibre centres [L]
    directions: f64_2d,          # (N, 3) unit axes
    cell_centres: f64_2d,        # (N, 3) the same, in the grid's cell order (cell_fibres)
    cell_directions: f64_2d,     # (N, 3)
    cell_start: i32_1d,          # the broad phase's grid, as in grid_neighbours
    cell_fibres: i32_1d,
    grid_origin: f64_1d,
    grid_shape: i32_1d,
    cell_size: ti.f64,
    skin: ti.f64,
    out_pairs: i32_2d,           # (capacity, 2) (moved fibre, neighbour)
    out_count: i32_1d,           # (1,) pairs found (may exceed capacity)
):
    """Every pair of a fibre a of `fibres` and another b whose centres are within `radius`
    and whose triple product |(x_a - x_b).(p_a ^ p_b)| is at most `bound` (both widened as
    in side_side_may_cross): a superset of events.crossed_by_projection's nearly coplanar
    neighbour pairs; a pair of two moved fibres is reported from each."""
    capacity = out_pairs.shape[0]
    wide = radius * (1.0 + CULL_RELATIVE) + CULL_ROUNDING
    reach = wide + skin
    for q in range(fibres.shape[0]):
        a = fibres[q]
        xa, pa = _row3(centres, a), _row3(directions, a)
        low, high = _cell_range(xa, reach, grid_origin, grid_shape, cell_size)
        for i in range(low[0], high[0] + 1):
            for j in range(low[1], high[1] + 1):
                for k in range(low[2], high[2] + 1):
                    if _cell_distance_squared(xa, i, j, k, grid_origin, grid_shape, cell_size) <= reach * reach:
                        cell = (i * grid_shape[1] + j) * grid_shape[2] + k
                        for slot in range(cell_start[cell], cell_start[cell + 1]):
                            b = cell_fibres[slot]
                            if b != a:
                                d = xa - _row3(cell_centres, slot)
                                if d.dot(d) <= wide * wide:
                                    triple = d.dot(pa.cross(_row3(cell_directions, slot)))
                                    if ti.abs(triple) <= bound * (1.0 + CULL_RELATIVE) + CULL_ROUNDING * (1.0 + d.norm()):
                                        index = ti.atomic_add(out_count[0], 1)
                                        if index < capacity:
                                            out_pairs[index, 0] = a
                                            out_pairs[index, 1] = b

# ---------------------------------------------------------------- rendering

f32_3d = ti.types.ndarray(dtype=ti.f32, ndim=3)
u8_3d = ti.types.ndarray(dtype=ti.u8, ndim=3)


@ti.kernel
def raster_segments(
    segments: f64_2d,            # (M, 4) x0, y0, x1, y1 in pixels (x right, y down; pixel
                                 # (row i, column j) has its centre at (j + 0.5, i + 0.5))
    half_width: f64_1d,          # (M,) half thickness [px]; a disk is a segment of zero length
    weight: f64_1d,              # (M,) opacity in [0, 1]
    layer: i32_1d,               # (M,) coverage layer the segment is drawn into
    coverage: f32_3d,            # (layers, H, W) coverage, accumulated by max
):
    """Anti-aliased coverage of thick segments (capsules) and disks.

    Coverage of a pixel is clamp(half_width + 1/2 - distance, 0, 1) times the
    weight, with distance from the pixel centre to the segment: full inside,
    a one-pixel linear ramp across the edge. Parallel over segments, each
    looping over the pixels of its clipped bounding box; the max is order-
    independent, so the result is deterministic.
    """
    height = coverage.shape[1]
    width = coverage.shape[2]
    for m in range(segments.shape[0]):
        x0, y0 = segments[m, 0], segments[m, 1]
        x1, y1 = segments[m, 2], segments[m, 3]
        h = half_width[m]
        reach = h + 1.0
        jlo = ti.cast(ti.floor(ti.max(ti.min(x0, x1) - reach, -1.0)), ti.i32)
        jhi = ti.cast(ti.floor(ti.min(ti.max(x0, x1) + reach, width + 1.0)), ti.i32)
        ilo = ti.cast(ti.floor(ti.max(ti.min(y0, y1) - reach, -1.0)), ti.i32)
        ihi = ti.cast(ti.floor(ti.min(ti.max(y0, y1) + reach, height + 1.0)), ti.i32)
        jlo, ilo = ti.max(jlo, 0), ti.max(ilo, 0)
        jhi, ihi = ti.min(jhi, width - 1), ti.min(ihi, height - 1)
        dx, dy = x1 - x0, y1 - y0
        length2 = dx * dx + dy * dy
        inverse = 0.0
        if length2 > 0.0:
            inverse = 1.0 / length2
        w = weight[m]
        l = layer[m]
        for i in range(ilo, ihi + 1):
            py = i + 0.5
            for j in range(jlo, jhi + 1):
                px = j + 0.5
                t = ti.min(ti.max(((px - x0) * dx + (py - y0) * dy) * inverse, 0.0), 1.0)
                ex = px - (x0 + t * dx)
                ey = py - (y0 + t * dy)
                c = ti.min(ti.max(h + 0.5 - ti.sqrt(ex * ex + ey * ey), 0.0), 1.0) * w
                if c > 0.0:
                    ti.atomic_max(coverage[l, i, j], ti.cast(c, ti.f32))


@ti.kernel
def composite_layers(
    coverage: f32_3d,            # (layers, H, W) coverage in [0, 1], back to front
    colours: f64_2d,             # (layers, 3) RGB in [0, 1]
    background: f64_1d,          # (3,) RGB in [0, 1]
    image: u8_3d,                # (H, W, 3) output
):
    """Blend the layers over the background in order ("over"), round to 8 bits."""
    for i, j in ti.ndrange(coverage.shape[1], coverage.shape[2]):
        for channel in ti.static(range(3)):
            value = background[channel]
            for l in range(coverage.shape[0]):
                a = ti.cast(coverage[l, i, j], ti.f64)
                value = value * (1.0 - a) + colours[l, channel] * a
            image[i, j, channel] = ti.cast(ti.floor(ti.min(ti.max(value, 0.0), 1.0) * 255.0 + 0.5),
                                           ti.u8)


# ---------------------------------------------------------------- far fibre-pair mobility

f64_3d = ti.types.ndarray(dtype=ti.f64, ndim=3)

FAR_PAIR_RATIO = 4.0
"""Same as hydro.FAR_RATIO: a Simpson node y with |y| >= FAR_PAIR_RATIO * half
uses the Gegenbauer series; a pair with any nearer node is flagged."""


FAR_PAIR_CHUNK = 6
FAR_PAIR_CHUNKS = 7
"""The Gegenbauer series is unrolled in FAR_PAIR_CHUNKS chunks of FAR_PAIR_CHUNK terms
(at most n = 0..41; hydro.SERIES_TERMS always sums n = 0..40), the cutoff tested after
each chunk; unrolled, every recurrence coefficient is a constant (2.5x faster than a loop)."""

FAR_PAIR_CUTOFF = 1e-18
"""The kernel stops the series once the bound on the next term falls below this
(relative to the leading terms): 12 terms at 25 L, 37 at the 2 L switch."""


@ti.func
def _log1p(x: ti.f64) -> ti.f64:
    """log(1 + x), accurate for small x (Goldberg: log(u) x / (u - 1), u = 1 + x rounded)."""
    u = 1.0 + x
    out = x
    if u != 1.0:
        out = ti.log(u) * x / (u - 1.0)
    return out


@ti.func
def _asinh_positive(z: ti.f64) -> ti.f64:
    """asinh(z) for z >= 0 (no cancellation there)."""
    return ti.log(z + ti.sqrt(z * z + 1.0))


@ti.func
def _near_oseen_moments(t: ti.f64, q: ti.f64, half: ti.f64):
    """(I1[0], I1[1], X3[0][0..2], X3[1][0..2]) in closed form near a segment, as
    hydro._near_mixed_moments and hydro._near_u_moments (m = 1, 3) compute them:
    folded to tau = |t|, u-moments G by cancellation-free antiderivatives, then
    X[m][k][j] = sign^(k+j) sum_i C(k, i) tau^(k-i) eps^(i+j) G[m][i+j] for k <= 1."""
    sign = 1.0
    if t < 0.0:
        sign = -1.0
    tau = ti.abs(t)
    eps = 1.0
    a = -half - tau
    b = half - tau
    straddle = tau <= half
    if not straddle:
        eps = -1.0
        a = tau - half
        b = tau + half
    ra = ti.sqrt(a * a + q)
    rb = ti.sqrt(b * b + q)
    d = b - a
    sigma = a + b
    dr = d * sigma / (ra + rb)                                   # rb - ra
    rr = (a * a * b * b + q * (a * a + b * b)) / (ra * rb + q)    # ra rb - q
    g10 = 0.0
    big_p = 0.0
    if straddle:
        root_q = ti.sqrt(q)
        g10 = _asinh_positive(b / root_q) + _asinh_positive(-a / root_q)
        big_p = (b / rb - a / ra) / q
    else:
        g10 = _log1p(d * (1.0 + sigma / (ra + rb)) / (a + ra))
        big_p = d * sigma / (ra * rb * (b * ra + a * rb))
    g11 = dr
    g30, g31, g32, g33 = big_p, dr / (ra * rb), g10 - q * big_p, dr * rr / (ra * rb)
    i10 = g10
    i11 = sign * (tau * g10 + eps * g11)
    x300 = g30
    x301 = sign * eps * g31
    x302 = g32
    x310 = sign * (tau * g30 + eps * g31)
    x311 = tau * eps * g31 + g32                                 # sign^2 = eps^2 = 1
    x312 = sign * (tau * g32 + eps * g33)
    return ti.Vector([i10, i11, x300, x301, x302, x310, x311, x312])


@ti.func
def _simpson_pair_sums(xa, pa, xb, pb, n_int: ti.i32, half: ti.f64, near_pairs: ti.i32,
                       stresslet_only: ti.template()):
    """The double integrals (A00, A01, A10, A11) of one pair by Simpson's rule on alpha (n_int
    intervals) and the inner integral on beta, and the pair's status (as far_pair_mobility).
    `stresslet_only` (static): only A01 p_b and A11 p_b, the stresslet's columns, returned as
    the first columns of A01 and A11 (the rest zero); per node the inner integral times p_b
    is p_b (I1[1] + X3[1][2]) - n X3[1][1] (n . p_b = 0, |p_b| = 1), a sixth of the work."""
    inv8pi = 1.0 / (8.0 * 3.141592653589793)
    step = 2.0 * half / n_int
    eye = ti.Matrix.identity(ti.f64, 3)
    pp = pb.outer_product(pb)
    u0 = ti.Matrix.zero(ti.f64, 3, 3)
    u1 = ti.Matrix.zero(ti.f64, 3, 3)
    w0 = ti.Matrix.zero(ti.f64, 3, 3)
    w1 = ti.Matrix.zero(ti.f64, 3, 3)
    status = 0
    for node in range(n_int + 1):
        s = node * step - half
        if node == n_int:
            s = half
        weight = 2.0
        if node % 2 == 1:
            weight = 4.0
        if node == 0 or node == n_int:
            weight = 1.0
        weight *= step / 3.0
        y = xa + s * pa - xb
        radius = ti.sqrt(y.dot(y))
        t = y.dot(pb)
        i10, i11 = 0.0, 0.0
        x300, x301, x302, x310, x311, x312 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        if radius < FAR_PAIR_RATIO * half:
            cross = y.cross(pb)
            q = cross.dot(cross)
            if near_pairs == 0 or (q == 0.0 and ti.abs(t) <= half):
                status = 1                   # not asked, or on the segment: the host decides
            else:
                near = _near_oseen_moments(t, q, half)
                i10, i11 = near[0], near[1]
                x300, x301, x302, x310, x311, x312 = near[2], near[3], near[4], near[5], near[6], near[7]
        else:
            x_cos = t / radius
            z = half / radius
            # Gegenbauer C_n^(1/2) (c1) and C_n^(3/2) (c3); sums e* (k = 0..3)
            c1_prev, c1 = 0.0, 1.0
            c3_prev, c3 = 0.0, 1.0
            e10, e11 = 0.0, 0.0
            e30, e31, e32, e33 = 0.0, 0.0, 0.0, 0.0
            z_pow = 1.0
            active = 1
            for chunk in ti.static(range(FAR_PAIR_CHUNKS)):          # unrolled in chunks:
                if active == 1:                                      # constant coefficients
                    for slot in ti.static(range(FAR_PAIR_CHUNK)):
                        n = ti.static(chunk * FAR_PAIR_CHUNK + slot)
                        if ti.static(n == 1):
                            c1_prev, c1 = c1, x_cos
                            c3_prev, c3 = c3, 3.0 * x_cos
                        elif ti.static(n > 1):
                            c1_next = ti.static((2.0 * n - 1.0) / n) * x_cos * c1 - ti.static((n - 1.0) / n) * c1_prev
                            c3_next = ti.static((2.0 * n + 1.0) / n) * x_cos * c3 - ti.static((n + 1.0) / n) * c3_prev
                            c1_prev, c1 = c1, c1_next
                            c3_prev, c3 = c3, c3_next
                        r1 = c1 * z_pow
                        r3 = c3 * z_pow
                        if ti.static(n % 2 == 0):
                            e10 += r1 * ti.static(1.0 / (n + 1))
                            e30 += r3 * ti.static(1.0 / (n + 1))
                            e32 += r3 * ti.static(1.0 / (n + 3))
                        else:
                            e11 += r1 * ti.static(1.0 / (n + 2))
                            e31 += r3 * ti.static(1.0 / (n + 2))
                            e33 += r3 * ti.static(1.0 / (n + 4))
                        z_pow *= z
                    # |C_m^(3/2)| <= (m + 1)(m + 2)/2: stop once every later term is below
                    # FAR_PAIR_CUTOFF of the leading O(1) ones (tail < 2 FAR_PAIR_CUTOFF at z <= 1/4)
                    last = ti.static((chunk + 1) * FAR_PAIR_CHUNK - 1)
                    if ti.static(0.5 * (last + 2.0) * (last + 3.0)) * z_pow < FAR_PAIR_CUTOFF:
                        active = 0
            inv_r = 1.0 / radius
            inv_r3 = inv_r * inv_r * inv_r
            h2 = half * half
            i10 = 2.0 * half * inv_r * e10
            i11 = 2.0 * h2 * inv_r * e11
            i30 = 2.0 * half * inv_r3 * e30
            i31 = 2.0 * h2 * inv_r3 * e31
            i32 = 2.0 * h2 * half * inv_r3 * e32
            i33 = 2.0 * h2 * h2 * inv_r3 * e33
            # X3[k][j] from I3 by the binomial theorem (s = u + t)
            x300, x301, x302 = i30, i31 - t * i30, i32 - 2.0 * t * i31 + t * t * i30
            x310, x311, x312 = i31, i32 - t * i31, i33 - 2.0 * t * i32 + t * t * i31
        if status == 0:
            nv = y - t * pb
            if ti.static(stresslet_only):
                column = (pb * (i11 + x312) - nv * x311) * inv8pi
                for c in ti.static(range(3)):
                    u1[c, 0] += weight * column[c]
                    w1[c, 0] += (weight * s) * column[c]
            else:
                nn = nv.outer_product(nv)
                npn = nv.outer_product(pb) + pb.outer_product(nv)
                a0 = (eye * i10 + nn * x300 - npn * x301 + pp * x302) * inv8pi
                a1 = (eye * i11 + nn * x310 - npn * x311 + pp * x312) * inv8pi
                u0 += weight * a0
                u1 += weight * a1
                w0 += (weight * s) * a0
                w1 += (weight * s) * a1
    return u0, u1, w0, w1, status


@ti.kernel
def far_pair_mobility(
    x_alpha: f64_2d,             # (M, 3) centres of the receiving fibres [L]
    p_alpha: f64_2d,             # (M, 3) their unit directions
    x_beta: f64_2d,              # (M, 3) centres of the source fibres [L]
    p_beta: f64_2d,              # (M, 3) their unit directions
    intervals: i32_1d,           # (M,) even Simpson interval count per pair
    length: ti.f64,              # fibre length L [L]
    near_pairs: ti.i32,          # 1: nodes within FAR_PAIR_RATIO half in closed form too; 0: flag them
    first_column: ti.i32,        # columns first_column..6 of each block are written (0: all; 6: the stresslet's)
    out_mobility: f64_3d,        # (M, 7, 7 - first_column) block of hydro.pair_mobility (outer="simpson")
    out_status: i32_1d,          # (M,) 0 done; 1 a node near beta not computed (block not set)
):
    """hydro.pair_mobility, outer="simpson": far nodes by the series, near ones in closed form.

    Per pair (parallel over pairs), per Simpson node s_j on alpha, field point
    y = x_alpha + s_j p_alpha - x_beta: the line moments I1[0..1], I3[0..3] of
    beta by the Gegenbauer series (hydro._far_moments, m = 1, 3 only), the
    mixed moments X[m][k][j] = sum_i C(j,i) (-t)^(j-i) I[m][k+i], the inner
    integrals 8 pi A_k = I X1[k][0] + n n X3[k][0] - (n p + p n) X3[k][1]
    + p p X3[k][2] (hydro.oseen_line), summed with weights w_j and w_j s_j;
    then the 7 x 7 assembly of hydro.pair_mobility. A node nearer than
    FAR_PAIR_RATIO * half to beta's centre (where hydro switches to its closed
    form) takes the closed form of _near_oseen_moments when near_pairs is 1; when
    it is 0, or the node lies on beta itself (the integrals diverge), the pair
    gets out_status 1 and is left for the host to route.
    """
    half = 0.5 * length
    for m in range(x_alpha.shape[0]):
        xa = ti.Vector([x_alpha[m, 0], x_alpha[m, 1], x_alpha[m, 2]])
        pa = ti.Vector([p_alpha[m, 0], p_alpha[m, 1], p_alpha[m, 2]])
        xb = ti.Vector([x_beta[m, 0], x_beta[m, 1], x_beta[m, 2]])
        pb = ti.Vector([p_beta[m, 0], p_beta[m, 1], p_beta[m, 2]])
        u0, u1, w0, w1, status = _simpson_pair_sums(xa, pa, xb, pb, intervals[m], half, near_pairs, False)
        out_status[m] = status
        if status == 0:
            block = _mobility_block(pa, pb, u0, u1, w0, w1, length)
            _store_block(out_mobility, m, block, first_column)


@ti.func
def _store_block(out: ti.template(), m: ti.i32, block, first_column: ti.i32):
    """Columns first_column..6 of the 7 x 7 `block` into out[m, :, 0..6 - first_column]."""
    for a in ti.static(range(7)):
        for b in ti.static(range(7)):
            if b >= first_column:
                out[m, a, b - first_column] = block[a, b]


@ti.func
def _mobility_block(pa, pb, a00, a01, a10, a11, length: ti.f64):
    """The 7 x 7 block from the double integrals A_mn = int int s_alpha^m s_beta^n J (as
    hydro._mobility_from_sums): rows (velocity, omega, stretching) of alpha, columns (F, T, S)
    of beta."""
    g = 12.0 / (length * length * length)
    # columns (F, T, S): f0 = F/L, f1 = g (T ^ p_b + S p_b); T ^ p_b = -[p_b]x T
    cb = ti.Matrix([[0.0, -pb[2], pb[1]], [pb[2], 0.0, -pb[0]], [-pb[1], pb[0], 0.0]])
    ca = ti.Matrix([[0.0, -pa[2], pa[1]], [pa[2], 0.0, -pa[0]], [-pa[1], pa[0], 0.0]])
    uf = a00 / (length * length)
    ut = -g / length * (a01 @ cb)
    us = g / length * (a01 @ pb)
    wf = g / length * a10
    wt = -g * g * (a11 @ cb)
    ws = g * g * (a11 @ pb)
    of = ca @ wf
    ot = ca @ wt
    os_ = ca @ ws
    sf = wf.transpose() @ pa
    st = wt.transpose() @ pa
    ss = pa.dot(ws)
    block = ti.Matrix.zero(ti.f64, 7, 7)
    for a in ti.static(range(3)):
        for b in ti.static(range(3)):
            block[a, b] = uf[a, b]
            block[a, 3 + b] = ut[a, b]
            block[3 + a, b] = of[a, b]
            block[3 + a, 3 + b] = ot[a, b]
        block[a, 6] = us[a]
        block[3 + a, 6] = os_[a]
        block[6, a] = sf[a]
        block[6, 3 + a] = st[a]
    block[6, 6] = ss
    return block


@ti.func
def _multipole_sums(xa, pa, xb, pb, length: ti.f64):
    """The double integrals (A00, A01, A10, A11) of one pair to leading order in L/|R| (as
    point_multipole_mobility)."""
    inv8pi = 1.0 / (8.0 * 3.141592653589793)
    second = length * length * length / 12.0
    y = xa - xb
    inv_r = 1.0 / ti.sqrt(y.dot(y))
    inv_r3 = inv_r * inv_r * inv_r
    inv_r5 = inv_r3 * inv_r * inv_r
    inv_r7 = inv_r5 * inv_r * inv_r
    eye = ti.Matrix.identity(ti.f64, 3)
    yy = y.outer_product(y)
    ya, yb, ab = y.dot(pa), y.dot(pb), pa.dot(pb)
    sym_by = pb.outer_product(y) + y.outer_product(pb)
    sym_ay = pa.outer_product(y) + y.outer_product(pa)
    oseen = (eye * inv_r + yy * inv_r3) * inv8pi
    grad_b = ((sym_by - eye * yb) * inv_r3 - 3.0 * yy * yb * inv_r5) * inv8pi
    grad_a = ((sym_ay - eye * ya) * inv_r3 - 3.0 * yy * ya * inv_r5) * inv8pi
    second_ab = (-eye * (ab * inv_r3 - 3.0 * ya * yb * inv_r5)
                 + (pb.outer_product(pa) + pa.outer_product(pb)) * inv_r3 - 3.0 * sym_by * ya * inv_r5
                 - 3.0 * (sym_ay * yb + yy * ab) * inv_r5 + 15.0 * yy * ya * yb * inv_r7) * inv8pi
    return length * length * oseen, -length * second * grad_b, length * second * grad_a, -second * second * second_ab


@ti.kernel
def point_multipole_mobility(
    x_alpha: f64_2d,             # (M, 3) centres of the receiving fibres [L]
    p_alpha: f64_2d,             # (M, 3) their unit directions
    x_beta: f64_2d,              # (M, 3) centres of the source fibres [L]
    p_beta: f64_2d,              # (M, 3) their unit directions
    length: ti.f64,              # fibre length L [L]
    first_column: ti.i32,        # as far_pair_mobility
    out_mobility: f64_3d,        # (M, 7, 7 - first_column) block of hydro.point_multipole_mobility
):
    """hydro.point_multipole_mobility: the pair blocks to leading order in L/|R|, from the
    Oseen tensor J and its derivatives (p . nabla) J, (q . nabla)(p . nabla) J at R = x_alpha -
    x_beta (hydro.oseen_gradient, hydro.oseen_second_gradient)."""
    for m in range(x_alpha.shape[0]):
        xa = ti.Vector([x_alpha[m, 0], x_alpha[m, 1], x_alpha[m, 2]])
        pa = ti.Vector([p_alpha[m, 0], p_alpha[m, 1], p_alpha[m, 2]])
        xb = ti.Vector([x_beta[m, 0], x_beta[m, 1], x_beta[m, 2]])
        pb = ti.Vector([p_beta[m, 0], p_beta[m, 1], p_beta[m, 2]])
        a00, a01, a10, a11 = _multipole_sums(xa, pa, xb, pb, length)
        block = _mobility_block(pa, pb, a00, a01, a10, a11, length)
        _store_block(out_mobility, m, block, first_column)


def point_multipole_blocks(x_alpha, p_alpha, x_beta, p_beta, length: float = 1.0, first_column: int = 0):
    """Host wrapper of ``point_multipole_mobility``: blocks (M, 7, 7 - first_column) float64
    (first_column 6: the stresslet columns only)."""
    import numpy as np

    ensure_taichi()
    xa, pa, xb, pb = (np.ascontiguousarray(v, dtype=np.float64).reshape(-1, 3)
                      for v in (x_alpha, p_alpha, x_beta, p_beta))
    blocks = np.empty((len(xa), 7, 7 - first_column), dtype=np.float64)
    if len(xa):
        point_multipole_mobility(xa, pa, xb, pb, float(length), int(first_column), blocks)
    return blocks


def far_pair_mobility_blocks(x_alpha, p_alpha, x_beta, p_beta, intervals, length: float = 1.0,
                             near: bool = False, first_column: int = 0):
    """Host wrapper of ``far_pair_mobility``: (blocks (M, 7, 7 - first_column), status (M,) int32).
    `near`: compute nodes near beta in closed form too (else those pairs get status 1);
    `first_column` 6: the stresslet columns only (a seventh of the memory traffic).

    Arrays are made contiguous float64 (int32 for ``intervals``, one even count
    per pair). Blocks of pairs with status 1 are zero: the caller must compute
    them another way (hydro.pair_mobility_kernel routes them to NumPy).
    """
    import numpy as np

    ensure_taichi()
    xa, pa, xb, pb = (np.ascontiguousarray(v, dtype=np.float64).reshape(-1, 3)
                      for v in (x_alpha, p_alpha, x_beta, p_beta))
    counts = np.ascontiguousarray(np.broadcast_to(np.asarray(intervals, dtype=np.int32), (len(xa),)))
    if np.any(counts < 2) or np.any(counts % 2):
        raise ValueError("Simpson's rule needs even interval counts >= 2")
    blocks = np.zeros((len(xa), 7, 7 - first_column), dtype=np.float64)
    status = np.zeros(len(xa), dtype=np.int32)
    if len(xa):
        far_pair_mobility(xa, pa, xb, pb, counts, float(length), int(bool(near)), int(first_column), blocks,
                          status)
    return blocks, status


@ti.kernel
def stresslet_pair_columns(
    centres: f64_2d,             # (N, 3) fibre centres [L]
    directions: f64_2d,          # (N, 3) unit directions
    rows: i32_1d,                # (R,) the fibres whose row and column are computed
    bands: i32_1d,               # (N,) bit k set: the fibre's pairs in distance band k are computed (0: none)
    band_count: ti.i32,          # B: bands k < B are centre distances in [2^k, 2^(k+1)) L (band 0 from 0),
                                 # band B everything beyond 2^B L (B = 0: one band, every distance)
    intervals_near: ti.i32,      # Simpson intervals for centres at most near_distance apart
    intervals_far: ti.i32,       # and beyond
    near_distance: ti.f64,       # [L]
    far_distance: ti.f64,        # [L] centres further apart are point multipoles (0: none)
    length: ti.f64,              # fibre length L [L]
    out_rates: f64_3d,           # (N, 6, N) (U, omega) of alpha per unit stresslet of beta, written in place
    out_matrix: f64_2d,          # (N, N) the stretching rate E of alpha per unit stresslet of beta, in place
    out_status: i32_2d,          # (2 R, N) per pair: 0 written, 1 left for the host (as far_pair_mobility), -1 not a pair
):
    """The stresslet columns (column 6 of hydro.pair_mobility, outer="simpson") of the
    ordered pairs with a fibre f of `rows` in either place whose centre distance lies in a
    band of f's `bands`, written straight into the stresslet arrays of hydro.Hydrodynamic:
    the row pass (r, j) takes alpha = rows[r] and beta = j != alpha, the column pass (R + r, j)
    alpha = j and beta = rows[r] unless j's own row pass writes that pair (its band is in j's
    bands too), so no entry is written twice. The interval count follows hydro._interval_counts
    (near when |x_alpha - x_beta| <= near_distance), the far-field multipoles
    hydro._blocks_for_pairs; the graded pairs of outer="auto" are the host's (it overwrites
    them). The series and closed forms of far_pair_mobility and point_multipole_mobility
    (shared ti.funcs), with only the stresslet's column of each node's inner integral and of
    the 7 x 7 assembly formed (_simpson_pair_sums with stresslet_only): the same numbers to
    rounding (1e-15 relative, tests/test_hydro_engine.py)."""
    half = 0.5 * length
    count = rows.shape[0]
    for slot, j in ti.ndrange(2 * count, centres.shape[0]):
        r = slot % count
        alpha, beta = rows[r], j
        if slot >= count:
            alpha, beta = j, rows[r]
        status = -1
        d = ti.Vector([centres[alpha, 0] - centres[beta, 0], centres[alpha, 1] - centres[beta, 1],
                       centres[alpha, 2] - centres[beta, 2]])
        squared = d[0] * d[0] + d[1] * d[1] + d[2] * d[2]
        band = 0
        edge = 4.0                                   # (2^(k+1))^2
        for k in range(band_count):
            if squared >= edge:
                band = k + 1
            edge *= 4.0
        bit = 1 << band
        wanted = (bands[rows[r]] & bit) != 0
        if slot >= count and (bands[j] & bit) != 0:
            wanted = False                           # j's row pass writes (j, rows[r])
        if alpha != beta and wanted:
            xa = ti.Vector([centres[alpha, 0], centres[alpha, 1], centres[alpha, 2]])
            pa = ti.Vector([directions[alpha, 0], directions[alpha, 1], directions[alpha, 2]])
            xb = ti.Vector([centres[beta, 0], centres[beta, 1], centres[beta, 2]])
            pb = ti.Vector([directions[beta, 0], directions[beta, 1], directions[beta, 2]])
            first = ti.Vector.zero(ti.f64, 3)          # A01 p_b
            second = ti.Vector.zero(ti.f64, 3)         # A11 p_b
            if far_distance > 0.0 and squared > far_distance * far_distance:
                a00, a01, a10, a11 = _multipole_sums(xa, pa, xb, pb, length)
                first, second = a01 @ pb, a11 @ pb
                status = 0
            else:
                n_int = intervals_near
                if ti.sqrt(squared) > near_distance:
                    n_int = intervals_far
                u0, u1, w0, w1, flag = _simpson_pair_sums(xa, pa, xb, pb, n_int, half, 1, True)
                first = ti.Vector([u1[0, 0], u1[1, 0], u1[2, 0]])
                second = ti.Vector([w1[0, 0], w1[1, 0], w1[2, 0]])
                status = flag
            if status == 0:
                # the stresslet column of _mobility_block: U = g/L A01 p_b, omega = p_a ^ (g^2 A11 p_b),
                # E = p_a . (g^2 A11 p_b), g = 12/L^3
                g = 12.0 / (length * length * length)
                velocity = (g / length) * first
                turning = (g * g) * second
                spin = pa.cross(turning)
                for c in ti.static(range(3)):
                    out_rates[alpha, c, beta] = velocity[c]
                    out_rates[alpha, 3 + c, beta] = spin[c]
                out_matrix[alpha, beta] = pa.dot(turning)
        out_status[slot, j] = status


def stresslet_pair_columns_into(centres, directions, rows, intervals, near_distance: float, far_distance: float,
                                out_rates, out_matrix, length: float = 1.0, bands=None, band_count: int = 0):
    """Host wrapper of ``stresslet_pair_columns``: writes into `out_rates` (N, 6, N) and
    `out_matrix` (N, N) (C-contiguous float64, passed to the kernel without a copy) and returns
    the pairs the kernel left, as (alpha, beta) index arrays: those with a Simpson node on the
    other fibre (hydro routes them to NumPy), and the number of pairs computed. `bands` (R,) per row: the bit mask of distance
    bands (see the kernel) whose pairs are computed; None: all."""
    import numpy as np

    ensure_taichi()
    for name, array in (("out_rates", out_rates), ("out_matrix", out_matrix)):
        if array.dtype != np.float64 or not array.flags.c_contiguous:
            raise ValueError(f"{name} must be C-contiguous float64 (written in place)")
    x = np.ascontiguousarray(centres, dtype=np.float64)
    p = np.ascontiguousarray(directions, dtype=np.float64)
    rows = np.ascontiguousarray(rows, dtype=np.int32)
    n = len(x)
    masks = np.zeros(n, dtype=np.int32)
    masks[rows] = (1 << (band_count + 1)) - 1 if bands is None else np.asarray(bands, dtype=np.int32)
    status = np.empty((2 * len(rows), n), dtype=np.int32)
    near, far = (int(v) for v in intervals)
    if len(rows) and n > 1:
        stresslet_pair_columns(x, p, rows, masks, int(band_count), near, far, float(near_distance),
                               float(far_distance), float(length), out_rates, out_matrix, status)
    else:
        status.fill(-1)
    slot, j = np.nonzero(status == 1)
    first = slot < len(rows)
    alpha = np.where(first, rows[slot % max(len(rows), 1)], j)
    beta = np.where(first, j, rows[slot % max(len(rows), 1)])
    return alpha.astype(np.int64), beta.astype(np.int64), int(np.count_nonzero(status >= 0))
