"""Monolayer groundwork (section 7): initial configurations by random sequential addition.

Geometry and units: the monolayer is the x-z plane (x horizontal, z vertical,
gravity -z); lengths are in fibre lengths (L = 1). A fibre is a unit segment in
that plane, given by its centre (2,) [L] and unit direction (2,) [-]; its ends
are centre -/+ direction / 2. Fibres are infinitely thin lines (section 2.2),
so two fibres intersect when their segments cross or merely touch.
Concentration nL^2 is the number of fibres per unit area (per L^2).

Section 7.2 of the paper: "placing each fibre down at random in turn
discarding any placement in which fibres intersect" (random sequential
addition, RSA). Up to nL^2 = 6 the paper finds the order parameter of such
placements indistinguishable from Frenkel & Eppenga's (1985) Monte-Carlo
equilibrium of hard lines, which is isotropic for nL^2 < 7.

Boundary rule (`periodic`, default True). Fibre centres are uniform in the
rectangle [0, width] x [0, height]; ends may poke out of it by up to L/2, as in
the 3-D column (README, "Units and geometry"): the paper's column has no side
walls, only a finite region filled with fibres. During placement the
intersection test uses the periodic (minimum) image of the rectangle, so a
fibre near x = 0 is also kept from crossing the images of fibres near
x = width (and likewise in z). Why: with an open rectangle the fibres within
L of its edges have fewer neighbours to be rejected by, so RSA packs them
denser than the bulk (measured at nL^2 = 6, 20 x 40 L, 10 seeds: the outer
1 L strip holds 16 % more fibres per area than the interior; periodic: 0.3 %
fewer, noise); with periodic images every point of the rectangle sees the
statistics of an infinite monolayer at the requested nL^2, including the
column top the sphere enters. Since width, height >= 2 L, two real segments
within reach of each other are each other's minimum image, so the periodic
test contains the open one: a periodic placement never intersects in the
real, non-periodic column either. `periodic=False` gives the open rectangle
(fibres tested only against the real segments).

Budget (`max_attempts`). RSA of infinitely thin needles never jams (a trial
parallel to its neighbours always fits somewhere), but the trials per kept
fibre grow with nL^2. Measured (20 x 20 L, one seed; marginal = trials per
kept fibre over the last 10 % placed, total = all trials / N):

    nL^2       1    2    4    6    8    10   12   15   20
    marginal   2.0  4.5  19   48   89   147  228  351  594
    total      1.5  2.3  6.8  16   32   50   80   127  217

Beyond nL^2 ~ 6 the marginal cost grows about as (nL^2)^2, i.e. the density
grows as the cube root of the trials. The default cap is
DEFAULT_ATTEMPTS_PER_FIBRE = 100 trials in total per requested fibre: six
times what nL^2 = 6 needs, enough for nL^2 = 13; on 20 x 40 L it stops at
nL^2 = 13.7 when asked for 14, 13.9 for 15 and 15.4 for 20 (then after 12 s,
22 s, 37 s). Past the cap a ValueError names the concentration reached and
the limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

HALF_LENGTH = 0.5                  # [L] half the fibre length
MIN_PERIOD = 2 * 2 * HALF_LENGTH   # [L] the shortest side of a periodic placement: two fibre lengths, so that
                                   # a fibre and its nearest image never overlap one another's neighbourhood
CELL_SIZE = 1.0                    # [L] minimum grid cell: segments of length L meet only if centres are within L
DEFAULT_ATTEMPTS_PER_FIBRE = 100   # default budget: total attempts <= this * requested fibres
MIN_BATCH, MAX_BATCH = 64, 1 << 15  # candidates drawn per batch (changes the cost, never the law)


# ---------------------------------------------------------------------------
# Exact segment-segment intersection
# ---------------------------------------------------------------------------

def _orientation(origin_x, origin_z, end_x, end_z, point_x, point_z):
    """Cross product (end - origin) x (point - origin) [L^2]: > 0 where point is left of origin -> end."""
    return (end_x - origin_x) * (point_z - origin_z) - (end_z - origin_z) * (point_x - origin_x)


def _in_bounding_box(start_x, start_z, end_x, end_z, point_x, point_z):
    """Whether the point lies in the axis-aligned box of the segment start-end (bool).

    For a point collinear with the segment this is exactly "on the segment".
    """
    return ((np.minimum(start_x, end_x) <= point_x) & (point_x <= np.maximum(start_x, end_x))
            & (np.minimum(start_z, end_z) <= point_z) & (point_z <= np.maximum(start_z, end_z)))


def _segments_intersect_components(ax0, az0, ax1, az1, bx0, bz0, bx1, bz1) -> np.ndarray:
    """segments_intersect on 1-D coordinate arrays of equal length (the hot path)."""
    side_a0 = np.sign(_orientation(bx0, bz0, bx1, bz1, ax0, az0))
    side_a1 = np.sign(_orientation(bx0, bz0, bx1, bz1, ax1, az1))
    side_b0 = np.sign(_orientation(ax0, az0, ax1, az1, bx0, bz0))
    side_b1 = np.sign(_orientation(ax0, az0, ax1, az1, bx1, bz1))
    hit = (side_a0 * side_a1 < 0) & (side_b0 * side_b1 < 0)          # proper crossing
    # an end exactly on the other's line (rare): touching if it lies on the other segment
    for side, (px, pz), (sx, sz, ex, ez) in (
            (side_a0, (ax0, az0), (bx0, bz0, bx1, bz1)), (side_a1, (ax1, az1), (bx0, bz0, bx1, bz1)),
            (side_b0, (bx0, bz0), (ax0, az0, ax1, az1)), (side_b1, (bx1, bz1), (ax0, az0, ax1, az1))):
        on_line = np.flatnonzero(side == 0)
        if on_line.size:
            hit[on_line] |= _in_bounding_box(sx[on_line], sz[on_line], ex[on_line], ez[on_line],
                                             px[on_line], pz[on_line])
    return hit


def segments_intersect(a_start, a_end, b_start, b_end) -> np.ndarray:
    """Whether segment a (a_start-a_end) and segment b (b_start-b_end) cross or touch.

    Arrays (..., 2) [L] (x, z), broadcast against each other; returns (...,) bool.
    Orientation (cross-product) test: the segments properly cross when each
    one's ends lie strictly on opposite sides of the other's line; they touch
    when an end lies on the other segment (zero orientation and inside its
    bounding box), which covers an end on a side (a T), shared ends and
    collinear overlap. Collinear disjoint segments and parallel segments
    on different lines do not intersect. The only rounding is in the four
    cross products; coordinates on a common grid (integers, halves) are exact.
    """
    arrays = np.broadcast_arrays(*(np.asarray(point, np.float64) for point in (a_start, a_end, b_start, b_end)))
    if arrays[0].shape[-1:] != (2,):
        raise ValueError(f"segment ends must have shape (..., 2), got {arrays[0].shape}")
    shape = arrays[0].shape[:-1]
    flat = [np.ascontiguousarray(point.reshape(-1, 2).T) for point in arrays]
    return _segments_intersect_components(*flat[0], *flat[1], *flat[2], *flat[3]).reshape(shape)


def fibres_intersect(centres_a, directions_a, centres_b, directions_b) -> np.ndarray:
    """Whether unit fibres a and b (centres (..., 2) [L], unit directions (..., 2)) intersect, (...,) bool."""
    centres_a, centres_b = np.asarray(centres_a, np.float64), np.asarray(centres_b, np.float64)
    half_a = HALF_LENGTH * np.asarray(directions_a, np.float64)
    half_b = HALF_LENGTH * np.asarray(directions_b, np.float64)
    return segments_intersect(centres_a - half_a, centres_a + half_a, centres_b - half_b, centres_b + half_b)


# ---------------------------------------------------------------------------
# Cell grid (cells of at least 1 L) and the grid-accelerated pair search
# ---------------------------------------------------------------------------

@dataclass(frozen=True)
class _CellGrid:
    """Fibre centres binned in cells of at least CELL_SIZE, in compressed (CSR) form.

    origin (2,) [L]; extent (2,) [L]; cells (2,) counts along x, z; members:
    fibre indices sorted by cell; cell_starts (n_cells + 1,): cell k holds
    members[cell_starts[k]:cell_starts[k + 1]]. periodic: cells wrap (the
    extent is the period).
    """
    origin: np.ndarray
    extent: np.ndarray
    cells: np.ndarray
    members: np.ndarray
    cell_starts: np.ndarray
    periodic: bool

    def cell_of(self, points: np.ndarray) -> np.ndarray:
        """(Q, 2) integer cell coordinates of points (clamped into the grid)."""
        scaled = (points - self.origin) * (self.cells / self.extent)
        return np.clip(np.floor(scaled).astype(np.int64), 0, self.cells - 1)


def _build_grid(centres, origin, extent, periodic) -> _CellGrid:
    extent = np.maximum(np.asarray(extent, np.float64), 1e-12)
    cells = np.maximum(np.floor(extent / CELL_SIZE).astype(np.int64), 1)   # cell size extent/cells >= 1 L
    most = max(4 * len(centres), 4096)          # sparse fibres over a large area: coarser cells, bounded memory
    if cells.prod() > most:
        cells = np.maximum(np.floor(cells / math.sqrt(cells.prod() / most)).astype(np.int64), 1)
    grid = _CellGrid(np.asarray(origin, np.float64), extent, cells, np.empty(0, np.int64),
                     np.zeros(int(cells.prod()) + 1, np.int64), periodic)
    if len(centres) == 0:
        return grid
    coordinates = grid.cell_of(centres)
    flat = coordinates[:, 1] * cells[0] + coordinates[:, 0]
    members = np.argsort(flat, kind="stable")
    starts = np.searchsorted(flat[members], np.arange(int(cells.prod()) + 1))
    return _CellGrid(grid.origin, extent, cells, members, starts, periodic)


def _axis_neighbours(index: np.ndarray, count: int, periodic: bool):
    """Neighbouring cells of each query along one axis: (cells (Q, k), image shifts (Q, k) in periods).

    Open grid: the cells index - 1 .. index + 1, -1 where outside. Periodic:
    wrapped, with the whole number of periods added to reach the image next to
    the query; a grid of fewer than 3 cells lists each of its cells once,
    the image shift then chosen per pair (see _intersecting_against).
    """
    if periodic and count < 3:
        cells = np.broadcast_to(np.arange(count), (len(index), count))
        return cells, np.zeros(cells.shape)
    neighbours = index[:, None] + np.arange(-1, 2)[None, :]
    if periodic:
        wrapped = neighbours % count
        return wrapped, ((neighbours - wrapped) // count).astype(np.float64)
    return np.where((neighbours >= 0) & (neighbours < count), neighbours, -1), np.zeros(neighbours.shape)


def _expand_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of arange(s, s + c) over (starts, counts), vectorized."""
    total = int(counts.sum())
    offsets = np.repeat(starts - (np.cumsum(counts) - counts), counts)
    return offsets + np.arange(total)


def _candidate_pairs(grid: _CellGrid, query_points: np.ndarray):
    """Every member binned in the 3 x 3 cells about each query point.

    Returns (query index, member index, image shift x, image shift z) [L]:
    the shift to add to the member's centre to get its image next to the
    query (scalar zeros for an open grid).
    """
    coordinates = grid.cell_of(query_points)
    along_x, shift_x = _axis_neighbours(coordinates[:, 0], int(grid.cells[0]), grid.periodic)
    along_z, shift_z = _axis_neighbours(coordinates[:, 1], int(grid.cells[1]), grid.periodic)
    flat = along_z[:, :, None] * grid.cells[0] + along_x[:, None, :]
    valid = ((along_z[:, :, None] >= 0) & (along_x[:, None, :] >= 0)).ravel()
    flat = np.where(valid, flat.ravel(), 0)
    counts = np.where(valid, grid.cell_starts[flat + 1] - grid.cell_starts[flat], 0)
    blocks = flat.size // max(len(query_points), 1)
    queries = np.repeat(np.repeat(np.arange(len(query_points)), blocks), counts)
    members = grid.members[_expand_ranges(grid.cell_starts[flat], counts)]
    if not grid.periodic:
        return queries, members, 0.0, 0.0
    shape = (len(query_points), along_z.shape[1], along_x.shape[1])
    shift_x = np.repeat(np.broadcast_to(shift_x[:, None, :] * grid.extent[0], shape).ravel(), counts)
    shift_z = np.repeat(np.broadcast_to(shift_z[:, :, None] * grid.extent[1], shape).ravel(), counts)
    return queries, members, shift_x, shift_z


def _intersecting_against(grid, query_centres, query_directions, centres, directions):
    """(query index, fibre index) of every intersecting (query, grid fibre) pair, via the grid.

    A periodic grid tests the member's image next to the query (its minimum
    image, the period being >= 2 L). Coordinates are relative to the query's
    centre.
    """
    queries, fibres, shift_x, shift_z = _candidate_pairs(grid, query_centres)
    delta_x = centres[:, 0][fibres] + shift_x - query_centres[:, 0][queries]
    delta_z = centres[:, 1][fibres] + shift_z - query_centres[:, 1][queries]
    if grid.periodic and np.any(grid.cells < 3):   # few cells: the minimum image, pair by pair
        delta_x -= grid.extent[0] * np.round(delta_x / grid.extent[0])
        delta_z -= grid.extent[1] * np.round(delta_z / grid.extent[1])
    # two unit segments meet only if their centres are within L (each point is within L/2 of its centre);
    # the 1e-9 slack leaves the decision to the exact test
    near = np.flatnonzero(delta_x * delta_x + delta_z * delta_z <= (2 * HALF_LENGTH) ** 2 * (1 + 1e-9))
    queries, fibres, delta_x, delta_z = queries[near], fibres[near], delta_x[near], delta_z[near]
    half_ax = HALF_LENGTH * query_directions[:, 0][queries]
    half_az = HALF_LENGTH * query_directions[:, 1][queries]
    half_bx = HALF_LENGTH * directions[:, 0][fibres]
    half_bz = HALF_LENGTH * directions[:, 1][fibres]
    hit = _segments_intersect_components(-half_ax, -half_az, half_ax, half_az,
                                         delta_x - half_bx, delta_z - half_bz,
                                         delta_x + half_bx, delta_z + half_bz)
    return queries[hit], fibres[hit]


def intersecting_pairs(centres, directions, period=None) -> np.ndarray:
    """Every pair (i, j), i < j, of intersecting unit fibres, found with a cell grid; (P, 2) int, sorted.

    centres (N, 2) [L], directions (N, 2) unit. period: None for fibres in
    the open plane; (width, height) [L], each >= 2, to test minimum images of
    a periodic rectangle [0, width] x [0, height] (centres inside it).
    Each fibre is tested only against the fibres binned in the 3 x 3 cells
    (cells >= 1 L) about its centre, with the exact `fibres_intersect`.
    """
    centres = np.asarray(centres, np.float64).reshape(-1, 2)
    directions = np.asarray(directions, np.float64).reshape(-1, 2)
    if len(centres) < 2:
        return np.empty((0, 2), np.int64)
    if period is not None:
        period = _checked_period(period)
        grid = _build_grid(centres, np.zeros(2), period, periodic=True)
    else:
        low = centres.min(axis=0)
        grid = _build_grid(centres, low, centres.max(axis=0) - low, periodic=False)
    first, second = _intersecting_against(grid, centres, directions, centres, directions)
    keep = first < second
    pairs = np.unique(np.stack([first[keep], second[keep]], axis=1), axis=0)
    return pairs.reshape(-1, 2).astype(np.int64)


def _checked_period(period) -> np.ndarray:
    period = np.asarray(period, np.float64).reshape(2)
    if not np.all(period >= MIN_PERIOD):
        raise ValueError(f"a periodic rectangle needs width and height >= 2 L, got {period.tolist()}")
    return period


# ---------------------------------------------------------------------------
# Random sequential addition (section 7.2)
# ---------------------------------------------------------------------------

def random_sequential_addition(concentration, width, height, rng, max_attempts=None, *,
                               periodic=True, return_attempts=False):
    """Fibres placed one at a time at random, discarding any placement that intersects an earlier one.

    concentration: nL^2 [fibres per L^2], >= 0; width, height [L] of the
    rectangle [0, width] x [0, height] (x horizontal, z vertical); rng: a
    numpy Generator or a seed. Each trial fibre has a centre uniform in the
    rectangle and a direction uniform on the circle; it is kept if it meets
    no fibre kept before it (exact segment test, against the fibres in the
    3 x 3 cells of 1 L about its centre; minimum images when `periodic`, see
    the module docstring for the boundary rule). N = round(nL^2 * width *
    height) fibres are kept.

    Trials are drawn and tested in batches, but each trial is judged against
    exactly the fibres kept before it in trial order, so the law is that of
    one-at-a-time addition, and a seed gives the same placement (the batch
    sizes depend only on the trials drawn so far).

    max_attempts: cap on the total number of trials (default
    DEFAULT_ATTEMPTS_PER_FIBRE * N). Raises ValueError, naming the
    concentration reached and the cap, when N fibres are not placed within it.

    Returns (centres (N, 2) [L], directions (N, 2) unit), in placement order;
    with return_attempts also attempts (N,) int: the trial number (1-based)
    at which each fibre was kept.
    """
    concentration, width, height = float(concentration), float(width), float(height)
    if not (math.isfinite(concentration) and concentration >= 0):
        raise ValueError(f"concentration nL^2 must be finite and >= 0, got {concentration}")
    if not (math.isfinite(width) and math.isfinite(height) and width > 0 and height > 0):
        raise ValueError(f"width and height must be finite and > 0, got {width} x {height}")
    if periodic:
        _checked_period((width, height))
    rng = np.random.default_rng(rng)
    area = width * height
    target = int(round(concentration * area))
    if max_attempts is None:
        max_attempts = DEFAULT_ATTEMPTS_PER_FIBRE * target
    max_attempts = int(max_attempts)
    size = np.array([width, height])
    centres = np.empty((target, 2))
    directions = np.empty((target, 2))
    kept_at = np.empty(target, np.int64)
    placed, attempts, acceptance = 0, 0, 1.0
    while placed < target:
        if attempts >= max_attempts:
            raise ValueError(
                f"random sequential addition stopped at nL^2 = {placed / area:.3f} ({placed} of {target} "
                f"fibres, target nL^2 = {concentration:g}): the limit of {max_attempts} attempts "
                f"({max_attempts / max(target, 1):g} per fibre) is spent (the default, "
                f"{DEFAULT_ATTEMPTS_PER_FIBRE} per fibre, reaches about nL^2 = 13): lower the "
                f"concentration or raise max_attempts")
        remaining = target - placed
        batch = int(np.clip(math.ceil(1.5 * remaining / acceptance), MIN_BATCH, MAX_BATCH))
        batch = min(batch, max_attempts - attempts)
        trial_centres = rng.uniform(0.0, 1.0, (batch, 2)) * size
        angle = rng.uniform(0.0, 2.0 * math.pi, batch)
        trial_directions = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        # against the fibres kept in earlier batches
        grid = _build_grid(centres[:placed], np.zeros(2), size, periodic)
        rejected = np.zeros(batch, bool)
        hit_trials, _ = _intersecting_against(grid, trial_centres, trial_directions,
                                              centres[:placed], directions[:placed])
        rejected[hit_trials] = True
        survivors = np.flatnonzero(~rejected)
        # against earlier trials of this batch that are themselves kept: in trial order
        keep = np.ones(len(survivors), bool)
        if len(survivors) > 1:
            survivor_grid = _build_grid(trial_centres[survivors], np.zeros(2), size, periodic)
            first, second = _intersecting_against(survivor_grid, trial_centres[survivors],
                                                  trial_directions[survivors], trial_centres[survivors],
                                                  trial_directions[survivors])
            earlier = first < second
            first, second = first[earlier], second[earlier]
            order = np.lexsort((first, second))          # by the later trial, so keep[first] is final
            for early, late in zip(first[order].tolist(), second[order].tolist()):
                if keep[early]:
                    keep[late] = False
        accepted = survivors[keep][:remaining]
        count = len(accepted)
        centres[placed:placed + count] = trial_centres[accepted]
        directions[placed:placed + count] = trial_directions[accepted]
        kept_at[placed:placed + count] = attempts + accepted + 1
        placed += count
        if placed == target and count:
            attempts += int(accepted[-1]) + 1     # trials after the last one needed are not counted
        else:
            attempts += batch
        acceptance = max(len(survivors[keep]) / batch, 1e-6)
    if return_attempts:
        return centres, directions, kept_at
    return centres, directions


# ---------------------------------------------------------------------------
# 2-D nematic order (section 7.2, Frenkel & Eppenga 1985)
# ---------------------------------------------------------------------------

def nematic_order_2d(directions) -> float:
    """2-D nematic order parameter S = |<exp(2 i theta)>| of directions (N, 2) [-], in [0, 1].

    theta is the angle of each direction in the plane; S is also the largest
    eigenvalue of the traceless tensor Q = <2 p p - I>, whose entries are
    <cos 2 theta> and <sin 2 theta>. S = 1 for parallel fibres; for N
    independent isotropic fibres its mean is isotropic_nematic_order_2d(N),
    about sqrt(pi / (4 N)).

    Placements by random sequential addition are isotropic but locally
    aligned (a rejection removes a crossing, i.e. non-parallel, neighbour):
    N E S^2 = g = 1 + sum_{j != i} <cos 2 (theta_i - theta_j)>, the
    orientational correlation sum, so E S ~ sqrt(pi g / (4 N)). Measured
    (periodic, pairs within 3 L): g = 1 + (2 / (3 pi)) nL^2 at low
    concentration (the crossing pairs removed; 1.053 at nL^2 = 0.25), 1.34 at
    nL^2 = 1, 1.8 at 2, 3.6 at 4 and 6.7 at 6. No long-range order means g
    stays finite as N grows (S falls as N^-1/2); tests/test_monolayer.py
    checks that N <S^2> equals the short-range sum.
    """
    directions = np.asarray(directions, np.float64).reshape(-1, 2)
    if len(directions) == 0:
        raise ValueError("the nematic order of no fibres is undefined")
    squared_norm = np.einsum("ij,ij->i", directions, directions)
    cos_double = (directions[:, 0] ** 2 - directions[:, 1] ** 2) / squared_norm
    sin_double = 2.0 * directions[:, 0] * directions[:, 1] / squared_norm
    return float(np.hypot(cos_double.mean(), sin_double.mean()))


def isotropic_nematic_order_2d(count: int) -> float:
    """Mean of S = |(1/N) sum_k exp(2 i theta_k)| over N independent uniform angles, [-].

    The phases phi_k = 2 theta_k are uniform, so R = sum_k exp(i phi_k) is a
    planar random walk of N unit steps, with characteristic function
    E exp(i k.R) = J0(|k|)^N. With the identity |r| = int_0^inf (1 - J0(t |r|)) / t^2 dt
    (int_0^inf (1 - J0(u)) / u^2 du = 1), averaging gives
        E|R| = int_0^inf (1 - J0(t)^N) / t^2 dt,   E S = E|R| / N,
    exactly (N = 1: 1; N = 2: 4 / pi). For large N, R is Gaussian with
    variance N/2 per component, |R| Rayleigh: E S = sqrt(pi / (4 N)) (1 + 1/(16 N) + O(N^-2)) (the
    1/(16 N) measured from the exact integral: 1.00125 at N = 50, 1.000313 at N = 200).
    The second moment is exact and simple: E S^2 = 1 / N.
    """
    from scipy import integrate, special

    count = int(count)
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    if count == 1:
        return 1.0
    if count == 2:
        return 2.0 / math.pi   # E|2 cos(phi/2)| / 2
    # J0^N is below 0.403^N past the first zero of J0 (t = 2.405): the integrand there is 1/t^2
    # to 1e-12 within a few N; split at the zeros so quad sees smooth pieces
    upper = 40.0 if count < 12 else 2.405 + 8.0
    zeros = special.jn_zeros(0, 20)
    points = [0.0] + [z for z in zeros if z < upper] + [upper]

    def integrand(t):
        if t < 1e-6:   # 1 - J0^N = N t^2 / 4 - N (2N - 1) t^4 / 64 + ...
            return count / 4.0 - count * (2 * count - 1) * t * t / 64.0
        bessel = special.j0(t)
        if bessel > 0:
            return -math.expm1(count * math.log(bessel)) / (t * t)
        return (1.0 - bessel ** count) / (t * t)

    total = sum(integrate.quad(integrand, a, b, limit=200, epsabs=1e-12, epsrel=1e-10)[0]
                for a, b in zip(points[:-1], points[1:]))
    # tail beyond `upper`: int (1 - J0^N) / t^2 = 1/upper - int J0^N / t^2
    tail = 1.0 / upper - integrate.quad(lambda t: special.j0(t) ** count / (t * t), upper, 2000.0,
                                        limit=2000)[0]
    return (total + tail) / count
