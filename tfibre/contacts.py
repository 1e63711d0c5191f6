"""Contact geometry, broad phase, narrow phase (section 2.2).

Fibres are infinitely thin segments x + s p, s in [-1/2, 1/2] (L = 1).
Over a step of length h the velocities are frozen, so a body moves as

    x(t) = x0 + v t,      p(t) = (p0 + w t) / |p0 + w t|,   0 <= t <= h,

which at t = h is exactly the renormalized orientation of the engine's step.

* Fibre-fibre: the lines through two fibres meet when the triple product
  (x_a - x_b) . (p_a ^ p_b) vanishes. With unnormalized p(t) it is an exact
  cubic in t (normalizing divides by a positive factor and moves no root).
  A contact forms at the earliest sign change whose contact points both lie
  within the fibres (section 2.2, steps b and c).
* Sphere-fibre: the gap |c - closest point of the segment| - sigma/2 reaches
  zero, on the fibre's side or at an end. Found by conservative advancement
  with a Lipschitz bound on the gap, so a touch is never stepped over.
* End-side, fibres in one plane: the triple product vanishes identically,
  so contacts form when an end of one fibre reaches the other's side
  (`planar_end_side_times`).
The broad phase (which pairs to test) is in broadphase.py.
"""

from __future__ import annotations

import math

import numpy as np

from .scene import Numerics

DEFAULTS = Numerics()     # the defaults of the numerics keys the functions below take
HALF_LENGTH = 0.5
# |p_a ^ p_b| below which the closest-point formulas treat two lines as parallel: a fixed
# degeneracy threshold, 10 times below the smallest numerics.parallel_limit allowed (1e-9;
# default 1e-8) at which held side contacts are dropped, so no held contact reaches it.
PARALLEL_LIMIT = 1e-10
BISECTIONS = 64          # bisection to machine precision on any step up to 1 L/U0


# ---------------------------------------------------------------- geometry

def _dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.einsum("...i,...i->...", a, b)


def take_rows(array: np.ndarray, index: np.ndarray) -> np.ndarray:
    """array[index] for an integer index array (negative ones counted from the end), the same
    rows by np.take: a quarter of fancy indexing's cost for a few thousand rows of a 2-D
    array in NumPy 2.x (72 against 18 us for 3,000 of 36,480)."""
    return array.take(index, axis=0)


def lengths(v: np.ndarray) -> np.ndarray:
    """|v| over the last axis: np.linalg.norm(v, axis=-1) bit for bit (the same square root of
    the same sum), without its argument handling, which dominated for the few rows of a step."""
    return np.sqrt(np.add.reduce(v * v, axis=-1))


def cross_product(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a ^ b over the last axis (length 3): np.cross bit for bit (each component one rounded
    difference of two rounded products, as np.cross forms it), a third of its cost."""
    shape = np.broadcast_shapes(np.shape(a), np.shape(b))
    a, b = np.broadcast_to(a, shape), np.broadcast_to(b, shape)
    product = np.empty(shape)
    np.subtract(a[..., 1] * b[..., 2], a[..., 2] * b[..., 1], out=product[..., 0])
    np.subtract(a[..., 2] * b[..., 0], a[..., 0] * b[..., 2], out=product[..., 1])
    np.subtract(a[..., 0] * b[..., 1], a[..., 1] * b[..., 0], out=product[..., 2])
    return product


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / lengths(v)[..., None]


def sphere_fibre_geometry(sphere_position, sphere_diameter, centres, directions):
    """Gap, contact parameter and unit normal (fibre -> sphere) for sphere-fibre pairs.

    centres, directions: (P, 3). Returns gap (P,) = distance - sigma/2 [L],
    lam (P,) in [-1/2, 1/2], normal (P, 3).
    """
    offset = sphere_position - centres
    lam = np.clip(_dot(offset, directions), -HALF_LENGTH, HALF_LENGTH)
    separation = offset - lam[..., None] * directions
    distance = lengths(separation)
    normal = separation / np.maximum(distance, 1e-300)[..., None]
    return distance - 0.5 * sphere_diameter, lam, normal


def line_parameters(xa, pa, xb, pb):
    """Parameters (lam_a, lam_b) of the closest points of the lines xa + s pa, xb + s pb.

    pa, pb need not be unit: lam is returned in units of length (scaled by |p|).
    Parallel lines give the parameters of the projection of xb's centre.
    """
    na = lengths(pa)
    nb = lengths(pb)
    ua = pa / na[..., None]
    ub = pb / nb[..., None]
    w = xa - xb
    b = _dot(ua, ub)
    d = _dot(ua, w)
    e = _dot(ub, w)
    denominator = 1.0 - b * b
    safe = np.where(denominator > PARALLEL_LIMIT**2, denominator, 1.0)
    lam_a = np.where(denominator > PARALLEL_LIMIT**2, (b * e - d) / safe, -d)
    lam_b = np.where(denominator > PARALLEL_LIMIT**2, (e - b * d) / safe, 0.0)
    return lam_a, lam_b


def fibre_fibre_geometry(xa, pa, xb, pb, sign):
    """Gap, contact parameters and unit normal of fibre-fibre contacts.

    The normal is sign * (pa ^ pb)/|pa ^ pb| and points from b to a; the gap
    sign * (xa - xb) . normal_unsigned is the signed distance of the lines,
    positive while the fibres are on the side recorded when the contact formed.
    Returns gap (P,), lam_a (P,), lam_b (P,), normal (P, 3), cross_norm (P,).
    """
    cross = cross_product(pa, pb)
    cross_norm = lengths(cross)
    normal = sign[..., None] * cross / np.maximum(cross_norm, 1e-300)[..., None]
    gap = _dot(xa - xb, normal)
    lam_a, lam_b = line_parameters(xa, pa, xb, pb)
    return gap, lam_a, lam_b, normal, cross_norm


def end_side_geometry(tips, xb, pb, reference):
    """Gap, contact parameter on b and normal of END_SIDE contacts (an end of a on b's side).

    tips (P, 3): the end points of fibre a; reference (P, 3): the contact's unit
    normal, which points from b's axis to the end. The gap is the separation
    along that normal, so it changes sign if the end passes through b's axis.
    Returns gap (P,), lam_b (P,) in [-1/2, 1/2], normal (P, 3) = reference.
    """
    lam_b = np.clip(_dot(tips - xb, pb), -HALF_LENGTH, HALF_LENGTH)
    separation = tips - xb - lam_b[..., None] * pb
    return _dot(separation, reference), lam_b, reference


# ---------------------------------------------------------------- narrow phase

def _bisect(function, low, high, iterations=BISECTIONS):
    """Vectorized bisection for a sign change of function between low and high."""
    f_low = function(low)
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        f_mid = function(middle)
        same = np.sign(f_mid) == np.sign(f_low)
        if np.all(np.where(same, middle == low, middle == high)):
            break     # no bracket changes: each later halving would repeat this one exactly
        low = np.where(same, middle, low)
        f_low = np.where(same, f_mid, f_low)
        high = np.where(same, high, middle)
    return low, high


SCALAR_BISECTIONS = 48   # _bisect_cubic: this many brackets or fewer are bisected in Python floats
# (the crossover measured: 0.13 ms for 9 brackets against 0.78 ms in NumPy, equal near 50)


def _sign(x: float) -> float:
    """np.sign of a Python float: 1, -1, 0 (signed as x) or nan."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else x * 0.0


def _bisect_one(function, low: float, high: float) -> tuple[float, float]:
    """_bisect's bracket (low, high) for one function of a Python float, bit for bit: the same
    halvings, signs compared as np.sign's, and the same stop."""
    f_low = function(low)
    for _ in range(BISECTIONS):
        middle = 0.5 * (low + high)
        f_mid = function(middle)
        if _sign(f_mid) == _sign(f_low):
            if middle == low:
                break     # as in _bisect: the bracket stays, and so would every later one
            low, f_low = middle, f_mid
        else:
            if middle == high:
                break
            high = middle
    return low, high


def _bisect_cubic(coeff: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """The low ends after BISECTIONS halvings of brackets [low, high] (r,) [L/U0] of sign
    changes of the cubics ((c3 t + c2) t + c1) t + c0, coeff (r, 4) = (c0, c1, c2, c3).

    _bisect's result, bit for bit: a few brackets (at most SCALAR_BISECTIONS, the usual
    case) are bisected in Python floats with the same operations, without NumPy's per-call
    cost over 64 halvings; more go through _bisect."""
    if len(low) > SCALAR_BISECTIONS:
        return _bisect(lambda t: ((coeff[:, 3] * t + coeff[:, 2]) * t + coeff[:, 1]) * t + coeff[:, 0],
                       low, high)[0]
    return np.array([_bisect_one(lambda t: ((c3 * t + c2) * t + c1) * t + c0, lo, hi)[0]
                     for (c0, c1, c2, c3), lo, hi in zip(coeff.tolist(), low.tolist(), high.tolist())],
                    dtype=np.float64).reshape(len(low))


def fibre_crossing_times(xa, va, pa, wa, xb, vb, pb, wb, horizon, end_margin=0.0, prefilter=True):
    """Earliest time in (0, horizon] at which fibres a and b pass through each other.

    A crossing counts when both contact points lie within 1/2 - end_margin of
    the fibre centres (end_margin > 0 keeps a contact resting on an end from
    re-forming on roundoff).

    Inputs (P, 3): centres x, velocities v, unit directions p, spins w = dp/dt.
    Returns (time (P,), sign (P,)): time = inf where no crossing inside both
    fibres occurs; sign is the sign of the triple product just before it.

    `prefilter`: pairs whose triple product cannot reach zero in the step, |c0| > 2 (|c1| h
    + |c2| h^2 + |c3| h^3), are answered inf at once. Its value at every time the search
    evaluates then keeps the sign of c0: it stays more than |c0|/2 from zero, and the
    rounding of its Horner evaluation is some 1e-15 of |c0| + that sum. Every row is
    computed on its own, so the others' results are the same, bit for bit (tested against
    prefilter=False); most candidate pairs of a short step are answered so (sigma = 2 L,
    nL^3 = 11.4: 4,000 pairs a step).
    """
    count = len(xa)
    time = np.full(count, np.inf)
    sign = np.zeros(count)
    if count == 0:
        return time, sign
    coeff = _triple_coefficients(xa, va, pa, wa, xb, vb, pb, wb)   # triple(t) = sum_k coeff_k t^k
    if prefilter:
        rows = np.flatnonzero(_may_cross(coeff, horizon))
        if rows.size < count:
            if rows.size:
                time[rows], sign[rows] = _crossing_times_of(
                    coeff[rows], xa[rows], va[rows], pa[rows], wa[rows], xb[rows], vb[rows], pb[rows], wb[rows],
                    horizon, end_margin)
            return time, sign
    return _crossing_times_of(coeff, xa, va, pa, wa, xb, vb, pb, wb, horizon, end_margin)


def _may_cross(coeff: np.ndarray, horizon: float) -> np.ndarray:
    """(P,) bool: False where the triple product's cubic, coeff (P, 4), cannot reach zero in
    [0, horizon]: |c0| > 2 (|c1| h + |c2| h^2 + |c3| h^3) (fibre_crossing_times' prefilter)."""
    with np.errstate(over="ignore", invalid="ignore"):
        bound = (np.abs(coeff[:, 1]) + (np.abs(coeff[:, 2]) + np.abs(coeff[:, 3]) * horizon) * horizon) * horizon
        return ~(np.abs(coeff[:, 0]) > 2.0 * bound)


def _triple_coefficients(xa, va, pa, wa, xb, vb, pb, wb) -> np.ndarray:
    """(P, 4) c0..c3 of the triple product (x_a - x_b).(p_a ^ p_b) over a step with frozen
    velocities, exact for the unnormalized p(t) = p + w t (fibre_crossing_times)."""
    d0, dv = xa - xb, va - vb
    c0_vec = cross_product(pa, pb)
    c1_vec = cross_product(pa, wb) + cross_product(wa, pb)
    c2_vec = cross_product(wa, wb)
    return np.stack(
        [_dot(d0, c0_vec), _dot(d0, c1_vec) + _dot(dv, c0_vec),
         _dot(d0, c2_vec) + _dot(dv, c1_vec), _dot(dv, c2_vec)], axis=1)


def _crossing_times_of(coeff, xa, va, pa, wa, xb, vb, pb, wb, horizon, end_margin):
    """fibre_crossing_times from the triple product's cubic coefficients (P, 4)."""
    count = len(xa)
    time = np.full(count, np.inf)
    sign = np.zeros(count)

    def triple(t, rows=slice(None)):
        c = coeff[rows]
        return ((c[:, 3] * t + c[:, 2]) * t + c[:, 1]) * t + c[:, 0]

    # split [0, h] at the real critical points: triple is monotone on each piece.
    # Roots of 3 c3 t^2 + 2 c2 t + c1 in the cancellation-free form t = q/a, c/q.
    a3, a2, a1 = 3.0 * coeff[:, 3], 2.0 * coeff[:, 2], coeff[:, 1]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        disc = a2 * a2 - 4.0 * a3 * a1
        real = disc >= 0.0
        q = -0.5 * (a2 + np.where(a2 >= 0.0, 1.0, -1.0) * np.sqrt(np.maximum(disc, 0.0)))
        r1 = np.where(real, q / a3, np.nan)
        r2 = np.where(real, a1 / q, np.nan)
    breaks = np.full((count, 2), horizon)
    for column, r in enumerate((r1, r2)):
        ok = np.isfinite(r) & (r > 0.0) & (r < horizon)
        breaks[:, column] = np.where(ok, r, horizon)
    breaks.sort(axis=1)
    edges = np.column_stack([np.zeros(count), breaks, np.full(count, horizon)])

    for piece in range(3):
        pending = np.flatnonzero(~np.isfinite(time))
        if pending.size == 0:
            break
        lo, hi = edges[pending, piece], edges[pending, piece + 1]
        f_lo, f_hi = triple(lo, pending), triple(hi, pending)
        # a strict sign change: touching zero at a critical point (double root) is no crossing
        change = (hi > lo) & (f_lo != 0.0) & (np.sign(f_hi) == -np.sign(f_lo))
        rows = pending[change]
        if rows.size == 0:
            continue
        # the last instant still on the original side: the step ends there
        t_root = _bisect_cubic(coeff[rows], lo[change], hi[change])
        # contact points at the root, with the normalized directions of that instant
        pa_t = _normalize(pa[rows] + wa[rows] * t_root[:, None])
        pb_t = _normalize(pb[rows] + wb[rows] * t_root[:, None])
        xa_t = xa[rows] + va[rows] * t_root[:, None]
        xb_t = xb[rows] + vb[rows] * t_root[:, None]
        lam_a, lam_b = line_parameters(xa_t, pa_t, xb_t, pb_t)
        reach = HALF_LENGTH - end_margin
        inside = (np.abs(lam_a) <= reach) & (np.abs(lam_b) <= reach)
        inside &= lengths(cross_product(pa_t, pb_t)) > PARALLEL_LIMIT
        hit = rows[inside]
        time[hit] = t_root[inside]
        sign[hit] = np.sign(f_lo[change][inside])
    return time, sign


def sphere_touch_times(sphere_position, sphere_velocity, sphere_diameter,
                       centres, velocities, directions, spins, horizon,
                       touch_tolerance=DEFAULTS.touch_tolerance, max_iterations=DEFAULTS.touch_iterations,
                       curvature=False):
    """Earliest time in [0, horizon] at which the sphere touches each fibre.

    Conservative advancement: the gap changes no faster than
    V = |U - v| + |w|/2, so advancing by gap/V never steps over a touch.
    Returns (time (P,), touched (P,) bool). time = inf: no touch within the
    horizon. touched False with finite time: advancement had not resolved the
    approach by then, so the step must not go beyond that time.
    `curvature`: approaches left unresolved go on by ``_curvature_advancement``
    (a gap bound of second order, for a gap that stays tiny without closing).
    """
    count = len(centres)
    time = np.zeros(count)
    bound = (lengths(sphere_velocity - velocities)
             + HALF_LENGTH * lengths(spins) + 1e-300)
    active = np.arange(count)
    touched = np.zeros(count, bool)
    iteration = 0
    # the last few approaches (often one grazing or just-separated fibre for most of the
    # iterations) go on one by one in Python floats: the same roundings, without NumPy's per-call cost
    while iteration < max_iterations and active.size > SCALAR_APPROACHES:
        iteration += 1
        t = time[active][:, None]
        gap, _, _ = sphere_fibre_geometry(
            sphere_position + sphere_velocity * t, sphere_diameter,
            centres[active] + velocities[active] * t,
            _normalize(directions[active] + spins[active] * t))
        done = gap <= touch_tolerance
        touched[active[done]] = True
        advance = time[active] + np.maximum(gap, 0.0) / bound[active]
        beyond = ~done & (advance > horizon)
        time[active[beyond]] = np.inf
        keep = ~done & ~beyond
        time[active[keep]] = advance[keep]
        active = active[keep]
    if active.size and iteration < max_iterations:
        sphere = (np.asarray(sphere_position, np.float64).tolist(),
                  np.asarray(sphere_velocity, np.float64).tolist(), 0.5 * sphere_diameter)
        for i in active.tolist():
            time[i], touched[i] = _advance_one(
                sphere, centres[i].tolist(), velocities[i].tolist(), directions[i].tolist(), spins[i].tolist(),
                float(time[i]), float(bound[i]), horizon, touch_tolerance, max_iterations - iteration)
    if curvature:
        open_ = np.flatnonzero(np.isfinite(time) & ~touched)
        if open_.size:
            time[open_], touched[open_] = _curvature_advancement(
                sphere_position, sphere_velocity, 0.5 * sphere_diameter, centres[open_], velocities[open_],
                directions[open_], spins[open_], time[open_], horizon, touch_tolerance, max_iterations)
    return time, touched


def _curvature_advancement(sphere_position, sphere_velocity, radius, centres, velocities, directions, spins,
                           start, horizon, touch_tolerance, iterations):
    """(time, touched) of sphere-fibre approaches from `start`, advanced by a second-order bound.

    In the frame that moves with the fibre's centre and turns with it the segment is
    fixed and convex, so the distance D(t) from it to the sphere's centre, as a function
    of that centre's path c(t) there, has D'' >= -|c''| (the distance to a convex set is
    convex and 1-Lipschitz). With frozen velocities, relative velocity u = U - v, spin w
    (|w| the turning rate, |d/dt of it| <= |w|^2) and r = |c - x| <= r_now + |u| (horizon - t):
    |c''| <= B = 2 |w| |u| + 2 |w|^2 r. Hence D(t + s) >= D + D' s - B s^2 / 2, where the
    rate D' = n . (u - lam dp/dt) is exact (the closest point's own motion does not change
    the distance to first order), and the gap cannot close before the smallest root
    s = (D' + sqrt(D'^2 + 2 B g)) / B of the bound (g/(-D') for B = 0 and D' < 0; never
    for B = 0, D' >= 0). Each iteration advances by the larger of that and the linear
    gap / V; a grazing gap of 1e-9 L that the linear bound crosses in steps of 1e-9 is
    crossed in steps of ~sqrt(2 g / B)."""
    count = len(centres)
    time = np.array(start, np.float64)
    touched = np.zeros(count, bool)
    relative = sphere_velocity - velocities
    speed = lengths(relative)
    turn = lengths(spins)
    linear = speed + HALF_LENGTH * turn + 1e-300
    active = np.arange(count)
    for _ in range(iterations):
        if active.size == 0:
            break
        t = time[active][:, None]
        raw = directions[active] + spins[active] * t
        size = lengths(raw)[..., None]
        p = raw / size
        centre = centres[active] + velocities[active] * t
        gap, lam, normal = sphere_fibre_geometry(sphere_position + sphere_velocity * t, 2.0 * radius, centre, p)
        done = gap <= touch_tolerance
        touched[active[done]] = True
        p_rate = (spins[active] - _dot(p, spins[active])[:, None] * p) / size
        rate = _dot(normal, relative[active] - lam[:, None] * p_rate)
        reach = (lengths(sphere_position + sphere_velocity * t - centre)
                 + speed[active] * (horizon - time[active]))
        bend = 2.0 * turn[active] * speed[active] + 2.0 * turn[active] ** 2 * reach
        g = np.maximum(gap, 0.0)
        with np.errstate(divide="ignore", invalid="ignore"):
            quadratic = np.where(bend > 0.0, (rate + np.sqrt(rate * rate + 2.0 * bend * g)) / bend,
                                 np.where(rate < 0.0, g / -rate, np.inf))
        advance = time[active] + np.maximum(quadratic, g / linear[active])
        beyond = ~done & (advance > horizon)
        time[active[beyond]] = np.inf
        keep = ~done & ~beyond
        time[active[keep]] = advance[keep]
        active = active[keep]
    return time, touched


SCALAR_APPROACHES = 4   # sphere_touch_times: this many approaches or fewer go on in _advance_one


def _advance_one(sphere, centre, velocity, direction, spin, start, bound, horizon, touch_tolerance,
                 iterations):
    """(time, touched): the conservative advancement of one sphere-fibre approach in Python floats.

    sphere: (position (3,) [L], velocity (3,) [U0], radius sigma/2 [L]); the fibre's centre
    [L], velocity [U0], unit direction and spin dp/dt [1/(L/U0)] as 3-lists; start time and
    the gap-rate bound V = |U - v| + |w|/2 [U0]; at most `iterations` advancements.
    The same operations in the same order as one row of sphere_touch_times' vector loop
    (NumPy's norm sums (x^2 + y^2) + z^2 and its einsum dot product (x + z) + y), so the
    result is the same bit for bit (tests/test_narrow_phase.py checks it).
    """
    (sx, sy, sz), (ux, uy, uz), radius = sphere
    cx, cy, cz = centre
    vx, vy, vz = velocity
    dx, dy, dz = direction
    wx, wy, wz = spin
    t = start
    for _ in range(iterations):
        px, py, pz = dx + wx * t, dy + wy * t, dz + wz * t
        norm = math.sqrt((px * px + py * py) + pz * pz)
        px, py, pz = px / norm, py / norm, pz / norm
        ox = (sx + ux * t) - (cx + vx * t)
        oy = (sy + uy * t) - (cy + vy * t)
        oz = (sz + uz * t) - (cz + vz * t)
        lam = min(max((ox * px + oz * pz) + oy * py, -HALF_LENGTH), HALF_LENGTH)
        ex, ey, ez = ox - lam * px, oy - lam * py, oz - lam * pz
        gap = math.sqrt((ex * ex + ey * ey) + ez * ez) - radius
        if gap <= touch_tolerance:
            return t, True
        advance = t + max(gap, 0.0) / bound
        if advance > horizon:
            return math.inf, False
        t = advance
    return t, False


SCALAR_EXITS = 8   # slide_off_times: this many exit brackets or fewer are bisected in Python floats
# (one NumPy halving costs ~80 us whatever the rows, one in Python floats ~6 us a row)


def _side_overshoot_one(t, row):
    """max(|lam_a|, |lam_b|) - 1/2 of one held side contact at time t [L/U0] in Python floats;
    row: (xa, va, pa, wa, xb, vb, pb, wb), 3-lists. The operations of slide_off_times'
    overshoot and line_parameters in their order (norms (x^2 + y^2) + z^2, einsum dot
    products (x + z) + y, as _advance_one), so the value is theirs bit for bit."""
    xa, va, pa, wa, xb, vb, pb, wb = row
    ax, ay, az = xa[0] + va[0] * t, xa[1] + va[1] * t, xa[2] + va[2] * t
    bx, by, bz = xb[0] + vb[0] * t, xb[1] + vb[1] * t, xb[2] + vb[2] * t
    units = []
    for p, w in ((pa, wa), (pb, wb)):
        px, py, pz = p[0] + w[0] * t, p[1] + w[1] * t, p[2] + w[2] * t
        norm = math.sqrt((px * px + py * py) + pz * pz)              # _normalize
        px, py, pz = px / norm, py / norm, pz / norm
        norm = math.sqrt((px * px + py * py) + pz * pz)              # line_parameters' own norm
        units.append((px / norm, py / norm, pz / norm))
    (uax, uay, uaz), (ubx, uby, ubz) = units
    wx, wy, wz = ax - bx, ay - by, az - bz
    b = (uax * ubx + uaz * ubz) + uay * uby
    d = (uax * wx + uaz * wz) + uay * wy
    e = (ubx * wx + ubz * wz) + uby * wy
    denominator = 1.0 - b * b
    if denominator > PARALLEL_LIMIT**2:
        lam_a, lam_b = abs((b * e - d) / denominator), abs((e - b * d) / denominator)
    else:
        lam_a, lam_b = abs(-d), 0.0
    return (lam_a if (lam_a >= lam_b or lam_a != lam_a) else lam_b) - HALF_LENGTH   # np.maximum keeps NaN


def _first_exit_times(overshoot, count, horizon, samples, overshoot_of_row=None):
    """Earliest t in [0, horizon] with overshoot(t, rows) > 0, by sampling then bisection.

    An excursion shorter than horizon/samples can go unseen (its depth is then
    second order in that interval). inf where the overshoot stays <= 0.
    `overshoot_of_row(row)`: the function t -> overshoot of that row in Python floats, the
    same bit for bit; with it, up to SCALAR_EXITS brackets are bisected row by row.
    """
    time = np.full(count, np.inf)
    if count == 0:
        return time
    grid = np.linspace(0.0, horizon, samples + 1)
    over = overshoot(np.broadcast_to(grid[:, None], (samples + 1, count)), np.arange(count))
    outside = over > 0.0
    leaving = np.flatnonzero(outside.any(axis=0))
    if leaving.size == 0:
        return time
    first = np.argmax(outside[:, leaving], axis=0)        # first sample beyond an end
    already = first == 0                                  # past an end at the start: leave now
    time[leaving[already]] = 0.0
    rows = leaving[~already]
    if rows.size:
        low, high = grid[first[~already] - 1], grid[first[~already]]
        if overshoot_of_row is not None and rows.size <= SCALAR_EXITS:
            time[rows] = [_bisect_one(overshoot_of_row(row), lo, hi)[1]
                          for row, lo, hi in zip(rows.tolist(), low.tolist(), high.tolist())]
        else:
            time[rows] = _bisect(lambda t: overshoot(t, rows), low, high)[1]
    return time


def slide_off_times(xa, va, pa, wa, xb, vb, pb, wb, horizon, samples=DEFAULTS.slide_samples, margin=0.0):
    """Earliest time in [0, horizon] at which a held side contact point passes a fibre end by
    more than `margin` [L] (numerics.end_hysteresis; 0: reaches it).

    The overshoot max(|lam_a|, |lam_b|) - 1/2 - margin of the lines' closest points is
    sampled `samples` times per step and the first exit refined by bisection.
    Returns time (P,), inf where both contact points stay within the fibres.
    """
    def overshoot(t, rows):
        tt = t[..., None]
        lam_a, lam_b = line_parameters(xa[rows] + va[rows] * tt, _normalize(pa[rows] + wa[rows] * tt),
                                       xb[rows] + vb[rows] * tt, _normalize(pb[rows] + wb[rows] * tt))
        return np.maximum(np.abs(lam_a), np.abs(lam_b)) - HALF_LENGTH - margin   # x - 0.0 is x, bit for bit

    def overshoot_of_row(row):
        values = [v[row].tolist() for v in (xa, va, pa, wa, xb, vb, pb, wb)]
        return lambda t: _side_overshoot_one(t, values) - margin

    return _first_exit_times(overshoot, len(xa), horizon, samples, overshoot_of_row)


def end_slide_off_times(xa, va, pa, wa, end, xb, vb, pb, wb, horizon, samples=DEFAULTS.slide_samples,
                        margin=0.0):
    """Earliest time at which the end x_a + end p_a/2 of a held END_SIDE contact leaves b's side.

    The end leaves when its projection onto b's axis passes an end of b by more than
    `margin` [L] (PLANAR_CORNER in a plane, else 0).
    Returns time (P,), inf where it stays on b within the horizon.
    """
    def overshoot(t, rows):
        tt = t[..., None]
        tip = xa[rows] + va[rows] * tt + 0.5 * end[rows][..., None] * _normalize(pa[rows] + wa[rows] * tt)
        return np.abs(_dot(tip - xb[rows] - vb[rows] * tt, _normalize(pb[rows] + wb[rows] * tt))) - HALF_LENGTH - margin

    return _first_exit_times(overshoot, len(xa), horizon, samples)


PLANAR_CORNER = 1e-6
"""[L] In a plane, a held end-side contact holds until its end is this far beyond the side's
end: it is the step two ends pressed tip to tip make each time their contact passes from one
fibre's end on the other's side to the reverse: with 1e-9 L such a pair flipped every step at
dt ~ 4e-8 (nL^2 = 6, 8 x 32, seed 1: 80,000 steps for 0.004 L/U0 at t = 4.28); with 1e-6 L
it passes (measured: the same run reached t = 14.5 in 14,000 steps). 1e-6 L is 5e-5 fibre
diameters at r = 20."""

PLANAR_TOUCH = 1e-12
"""[L] In a plane, an end that crosses a side's line at most this far beyond the side's end
makes an end-side contact (the rounding of the crossing's position: two ends meeting end to
end turn past each other exactly at the corner, where a test without it can miss the end
entering the other's side by 1e-16 L). Not PLANAR_CORNER: an end that crosses the line's
extension beyond the side's end has not met the side, and the side it comes from is the
wrong one once it moves along the side (two fibres meeting tip to tip at a small angle: the
end crosses the extension at a lateral offset of angle x distance, 1e-9 L; a contact there
kept the end on the far side of the other's line while the other's end rested on this one's
side, the projection parted the two ends along their axes past PLANAR_CORNER and the contact
slid off, to be made again 5e-5 L/U0 later: 5,000 times in 0.75 L/U0; README, "Monolayer")."""


def _planar_distance_one(row, end: float, plane: list):
    """t -> f(t) of planar_end_side_times for one pair in Python floats, bit for bit: row (x1,
    v1, p1, w1, x2, v2, p2, w2) 3-lists, the end's fibre first; the operations of its
    `distance` in their order (norms (x^2 + y^2) + z^2, the einsum dot (x + z) + y, the
    components of cross_product)."""
    x1, v1, p1, w1, x2, v2, p2, w2 = row
    half = 0.5 * end
    ex, ey, ez = plane

    def distance(t: float) -> float:
        qx, qy, qz = p1[0] + w1[0] * t, p1[1] + w1[1] * t, p1[2] + w1[2] * t
        norm = math.sqrt((qx * qx + qy * qy) + qz * qz)
        ox = ((x1[0] + v1[0] * t) + half * (qx / norm) - x2[0]) - v2[0] * t
        oy = ((x1[1] + v1[1] * t) + half * (qy / norm) - x2[1]) - v2[1] * t
        oz = ((x1[2] + v1[2] * t) + half * (qz / norm) - x2[2]) - v2[2] * t
        ax, ay, az = p2[0] + w2[0] * t, p2[1] + w2[1] * t, p2[2] + w2[2] * t
        norm = math.sqrt((ax * ax + ay * ay) + az * az)
        ax, ay, az = ax / norm, ay / norm, az / norm
        cx, cy, cz = ay * ez - az * ey, az * ex - ax * ez, ax * ey - ay * ex
        return (ox * cx + oz * cz) + oy * cy
    return distance


def planar_end_side_times(xa, va, pa, wa, xb, vb, pb, wb, horizon, plane_normal,
                          samples=DEFAULTS.slide_samples, skip=None):
    """Earliest time at which an end of one fibre of a pair reaches the other's side, in a plane.

    For fibres whose axes lie in the plane with unit normal e, the triple
    product is identically zero; the generic first contact is an end meeting
    a side. For the end tip = x_a + s p_a/2 (s = +1, -1) of fibre a on fibre b,
    the signed in-plane distance f(t) = (tip - x_b).(p_b ^ e) changes sign
    with the tip's projection |lam_b| = |(tip - x_b).p_b| <= 1/2; likewise the
    ends of b on a. The first sign change is found on `samples` points per
    step, then bisected to the last instant on the original side (a shorter
    excursion is missed; its depth is second order in horizon/samples).

    Inputs (P, 3) as in fibre_crossing_times; `skip` (P, 4) bool (default none)
    leaves out the ends (a's +1, a's -1, b's +1, b's -1) that already rest on
    the other fibre. Returns (time (P,), swap (P,) bool: the end is b's, end
    (P,) +1/-1, reference (P, 3) the unit normal from the side fibre's axis to
    the end at contact); time = inf where none.
    """
    count = len(xa)
    time = np.full(count, np.inf)
    swap = np.zeros(count, bool)
    end = np.zeros(count)
    reference = np.zeros((count, 3))
    if count == 0:
        return time, swap, end, reference
    e = np.asarray(plane_normal, np.float64)
    grid = np.linspace(0.0, horizon, samples + 1)
    bodies = ((xa, va, pa, wa, xb, vb, pb, wb, False), (xb, vb, pb, wb, xa, va, pa, wa, True))
    for body, (x1, v1, p1, w1, x2, v2, p2, w2, swapped) in enumerate(bodies):
        for column, s in enumerate((1.0, -1.0)):
            tested = np.ones(count, bool) if skip is None else ~skip[:, 2 * body + column]
            def distances(rows):
                """f(t) (and lam_b(t) with along=True) of the rows `rows`, gathered once (the
                bisection calls it up to BISECTIONS times)."""
                x1r, v1r, p1r, w1r = x1[rows], v1[rows], p1[rows], w1[rows]
                x2r, v2r, p2r, w2r = x2[rows], v2[rows], p2[rows], w2[rows]

                def distance(t, along=False):
                    tt = t[..., None]
                    tip = x1r + v1r * tt + 0.5 * s * _normalize(p1r + w1r * tt)
                    offset = tip - x2r - v2r * tt
                    axis = _normalize(p2r + w2r * tt)
                    f = _dot(offset, cross_product(axis, e))
                    return (f, _dot(offset, axis)) if along else f
                return distance

            f = distances(np.arange(count))(np.broadcast_to(grid[:, None], (samples + 1, count)))
            start = np.sign(f[0])
            crossed = (np.sign(f[1:]) == -start[None]) & (start[None] != 0.0) & tested[None]
            rows = np.flatnonzero(crossed.any(axis=0))
            if rows.size == 0:
                continue
            first = np.argmax(crossed[:, rows], axis=0)
            distance = distances(rows)
            if rows.size <= SCALAR_EXITS:        # a few brackets: row by row in Python floats
                def distance_of_row(row):
                    return _planar_distance_one([v[row].tolist() for v in (x1, v1, p1, w1, x2, v2, p2, w2)],
                                                s, e.tolist())
                low = np.array([_bisect_one(distance_of_row(row), lo, hi)[0] for row, lo, hi in
                                zip(rows.tolist(), grid[first].tolist(), grid[first + 1].tolist())])
            else:
                low, _ = _bisect(distance, grid[first], grid[first + 1])
            _, along = distance(low, along=True)
            inside = np.abs(along) <= HALF_LENGTH + PLANAR_TOUCH
            better = inside & (low < time[rows])
            hit = rows[better]
            time[hit], swap[hit], end[hit] = low[better], swapped, s
            t_hit = low[better][:, None]
            axis = _normalize(p2[hit] + w2[hit] * t_hit)
            reference[hit] = start[hit, None] * cross_product(axis, e)
    return time, swap, end, reference
