"""Monolayer initial configurations (section 7.2): exact segment test, grid search, RSA, 2-D nematic order.

The oracles here are independent of tfibre.monolayer: segment intersection by
solving for the lines' crossing parameters (Cramer's rule) and, for parallel
segments, by projecting onto the common line; all-pairs searches are O(N^2).
"""

import math
import re

import numpy as np
import pytest
from scipy import stats
from scipy.spatial import cKDTree

from tfibre.monolayer import (
    DEFAULT_ATTEMPTS_PER_FIBRE,
    intersecting_pairs,
    isotropic_nematic_order_2d,
    nematic_order_2d,
    random_sequential_addition,
    segments_intersect,
)


# --- independent oracles -----------------------------------------------------------------------

def parametric_intersect(a0, a1, b0, b1, parallel_tolerance=1e-12):
    """Oracle: solve a0 + s (a1 - a0) = b0 + t (b1 - b0) for (s, t); intersect iff both in [0, 1].

    Parallel pairs: intersect iff collinear and the projections onto the line overlap.
    Also returns the margin min(s, 1 - s, t, 1 - t) (how far from a touching case).
    """
    a0, a1, b0, b1 = (np.asarray(v, float) for v in np.broadcast_arrays(a0, a1, b0, b1))
    u, v, w = a1 - a0, b1 - b0, b0 - a0
    cross = lambda p, q: p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0]
    denominator = cross(u, v)
    scale = np.linalg.norm(u, axis=-1) * np.linalg.norm(v, axis=-1)
    parallel = np.abs(denominator) <= parallel_tolerance * scale
    safe = np.where(parallel, 1.0, denominator)
    s, t = cross(w, v) / safe, cross(w, u) / safe
    margin = np.minimum.reduce([s, 1 - s, t, 1 - t])
    result = ~parallel & (margin >= 0)
    # parallel: collinear when w is along u; overlap of [0, |u|^2] with the projections of b's ends
    collinear = parallel & (np.abs(cross(u, w)) <= parallel_tolerance * np.linalg.norm(u, axis=-1) ** 2)
    uu = np.einsum("...i,...i->...", u, u)
    p0, p1 = np.einsum("...i,...i->...", w, u), np.einsum("...i,...i->...", b1 - a0, u)
    overlap = (np.maximum(p0, p1) >= 0) & (np.minimum(p0, p1) <= uu)
    return result | (collinear & overlap), np.where(parallel, np.inf, np.abs(margin))


def unit_fibre_ends(centres, directions):
    half = 0.5 * np.asarray(directions)
    return centres - half, centres + half


def brute_force_pairs(centres, directions, period=None):
    """All intersecting pairs (i < j) by testing every pair with the parametric oracle."""
    i, j = np.triu_indices(len(centres), 1)
    partner = centres[j]
    if period is not None:
        delta = partner - centres[i]
        partner = centres[i] + delta - np.asarray(period) * np.round(delta / np.asarray(period))
    a0, a1 = unit_fibre_ends(centres[i], directions[i])
    b0, b1 = unit_fibre_ends(partner, directions[j])
    hit, _ = parametric_intersect(a0, a1, b0, b1)
    return np.stack([i[hit], j[hit]], axis=1)


def random_fibres(rng, count, width, height):
    angle = rng.uniform(0, 2 * np.pi, count)
    return rng.uniform(0, 1, (count, 2)) * [width, height], np.stack([np.cos(angle), np.sin(angle)], 1)


def point_segment_distance(point, start, end):
    along = end - start
    t = np.clip(np.einsum("...i,...i->...", point - start, along) / np.einsum("...i,...i->...", along, along), 0, 1)
    return np.linalg.norm(point - (start + t[..., None] * along), axis=-1)


# --- segments_intersect ------------------------------------------------------------------------

def test_segments_intersect_equals_parametric_oracle_on_random_segments():
    rng = np.random.default_rng(11)
    count = 200_000
    a0, a1, b0, b1 = (rng.uniform(0, 2, (count, 2)) for _ in range(4))
    expected, margin = parametric_intersect(a0, a1, b0, b1)
    clear = margin > 1e-9                     # rounding cannot decide a pair this close to touching
    assert clear.mean() > 0.999
    got = segments_intersect(a0, a1, b0, b1)
    assert 0.2 < expected[clear].mean() < 0.8
    np.testing.assert_array_equal(got[clear], expected[clear])


def test_non_intersecting_segments_are_apart_by_sampled_and_closed_form_distance():
    """Dense sampling: segments reported apart have every sampled point pair at least their
    closed-form distance (min over ends to the other segment) > 0 apart; segments reported
    intersecting have sampled points within the sampling spacing."""
    rng = np.random.default_rng(12)
    a0, a1, b0, b1 = (rng.uniform(0, 1.5, (300, 2)) for _ in range(4))
    got = segments_intersect(a0, a1, b0, b1)
    samples = np.linspace(0, 1, 201)
    pa = a0[:, None] + samples[None, :, None] * (a1 - a0)[:, None]
    pb = b0[:, None] + samples[None, :, None] * (b1 - b0)[:, None]
    sampled = np.array([np.min(np.linalg.norm(x[:, None] - y[None], axis=-1)) for x, y in zip(pa, pb)])
    closed_form = np.minimum.reduce([point_segment_distance(a0, b0, b1), point_segment_distance(a1, b0, b1),
                                     point_segment_distance(b0, a0, a1), point_segment_distance(b1, a0, a1)])
    spacing = np.maximum(np.linalg.norm(a1 - a0, axis=1), np.linalg.norm(b1 - b0, axis=1)) / 200
    assert 40 < got.sum() < 260
    assert np.all(sampled[got] <= spacing[got])
    apart = ~got
    assert np.all(closed_form[apart] > 0)
    assert np.all(sampled[apart] >= closed_form[apart] * (1 - 1e-12))
    assert np.all(sampled[apart] <= closed_form[apart] + spacing[apart])


@pytest.mark.parametrize("a0, a1, b0, b1, expected", [
    ((0, 0), (2, 0), (1, -1), (1, 1), True),          # proper crossing
    ((0, 0), (2, 0), (1, 0), (1, 1), True),           # T: an end on the other's side
    ((0, 0), (2, 0), (1, 1e-9), (1, 1), False),       # end just above the side
    ((0, 0), (1, 0), (1, 0), (2, 1), True),           # shared end
    ((0, 0), (2, 0), (1, 0), (3, 0), True),           # collinear overlap
    ((0, 0), (2, 0), (0.5, 0), (1.5, 0), True),       # collinear, one inside the other
    ((0, 0), (1, 0), (1, 0), (2, 0), True),           # collinear, ends touching
    ((0, 0), (1, 0), (1.5, 0), (2, 0), False),        # collinear, disjoint
    ((0, 0), (1, 1), (2, 2), (3, 3), False),          # collinear diagonal, disjoint
    ((0, 0), (2, 0), (0, 0.5), (2, 0.5), False),      # parallel, different lines
    ((0, 0), (1, 0), (2, -1), (2, 1), False),         # the other's line crosses a's extension only
    ((0, 0), (1, 1), (0, 1), (1, 0), True),           # X
])
def test_segments_intersect_degenerate_cases(a0, a1, b0, b1, expected):
    assert bool(segments_intersect(a0, a1, b0, b1)) is expected
    assert bool(segments_intersect(b1, b0, a1, a0)) is expected      # symmetric in a, b and in each's ends
    assert bool(parametric_intersect(a0, a1, b0, b1)[0]) is expected


def test_segments_intersect_broadcasts():
    a0 = np.zeros((3, 1, 2))
    a1 = np.array([[[2.0, 0.0]]])
    b0 = np.array([[1.0, -1.0], [3.0, -1.0]])
    b1 = b0 + [0.0, 2.0]
    got = segments_intersect(a0, a1, b0, b1)
    assert got.shape == (3, 2)
    assert got[:, 0].all() and not got[:, 1].any()


# --- grid-accelerated search -------------------------------------------------------------------

@pytest.mark.parametrize("width, height, count, period", [
    (10.0, 10.0, 600, None),
    (7.3, 3.4, 150, None),
    (0.6, 12.0, 40, None),            # narrower than a cell
    (10.0, 10.0, 600, "box"),
    (2.5, 7.3, 110, "box"),           # fewer than 3 cells across: minimum image pair by pair
    (3.0, 2.0, 40, "box"),
])
def test_grid_search_equals_brute_force_all_pairs(width, height, count, period):
    rng = np.random.default_rng(int(width * 10 + count))
    centres, directions = random_fibres(rng, count, width, height)
    if period is None:
        centres[: count // 10] += rng.uniform(-3, 3, (count // 10, 2))    # some outside the box
    period = (width, height) if period == "box" else None
    expected = brute_force_pairs(centres, directions, period)
    got = intersecting_pairs(centres, directions, period)
    assert len(expected) > 10
    np.testing.assert_array_equal(got, expected[np.lexsort((expected[:, 1], expected[:, 0]))])


def test_grid_search_with_far_outliers_stays_exact_and_small():
    """Centres spread over 2e6 L (a grid of 1 L cells would need 4e12 cells): coarser cells, same pairs."""
    rng = np.random.default_rng(4)
    centres, directions = random_fibres(rng, 300, 8.0, 8.0)
    centres[:4] = [[-1e6, 0.0], [1e6, 1e6], [1e6 + 0.3, 1e6], [0.0, -1e6]]   # two of them crossing
    directions[1:3] = [[1.0, 0.0], [0.0, 1.0]]
    expected = brute_force_pairs(centres, directions)
    got = intersecting_pairs(centres, directions)
    assert [1, 2] in expected.tolist() and len(expected) > 10
    np.testing.assert_array_equal(got, expected[np.lexsort((expected[:, 1], expected[:, 0]))])


# --- random sequential addition ----------------------------------------------------------------

@pytest.mark.parametrize("periodic", [True, False])
def test_no_two_placed_fibres_intersect(periodic):
    centres, directions = random_sequential_addition(6.0, 10.0, 10.0, np.random.default_rng(7), periodic=periodic)
    assert len(centres) == 600
    assert len(brute_force_pairs(centres, directions)) == 0                 # in the real (open) rectangle
    if periodic:                                                            # and between periodic images
        assert len(brute_force_pairs(centres, directions, (10.0, 10.0))) == 0


def test_placement_reproducible_from_seed_with_count_round_of_concentration_times_area():
    first = random_sequential_addition(3.0, 8.0, 6.0, np.random.default_rng(42))
    again = random_sequential_addition(3.0, 8.0, 6.0, 42)
    other = random_sequential_addition(3.0, 8.0, 6.0, 43)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    assert not np.array_equal(first[0], other[0])
    for concentration, width, height in [(3.0, 8.0, 6.0), (1.3, 7.7, 3.1), (0.01, 5.0, 5.0), (0.0, 4.0, 4.0)]:
        centres, directions = random_sequential_addition(concentration, width, height, 1)
        assert len(centres) == len(directions) == round(concentration * width * height)
        assert np.all((centres >= 0) & (centres <= [width, height]))
        np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, rtol=0, atol=1e-15)


def test_attempts_are_counted_per_placement_and_rise_with_concentration():
    _, _, attempts = random_sequential_addition(6.0, 10.0, 10.0, 3, return_attempts=True)
    assert attempts[0] >= 1 and np.all(np.diff(attempts) >= 1)
    _, _, sparse = random_sequential_addition(1.0, 10.0, 10.0, 3, return_attempts=True)
    # RSA of lines at nL^2 = 6 needs about 17 trials per fibre (README); at nL^2 = 1, about 1.4
    assert 1.0 < sparse[-1] / len(sparse) < 2.5 < 8 < attempts[-1] / len(attempts) < 40


ORDER_SEEDS = 40


@pytest.fixture(scope="module")
def placements_at_6():
    """nL^2 = 6 (below Frenkel & Eppenga's nL^2 = 7) in a periodic 10 x 10 L rectangle, 40 seeds."""
    return [random_sequential_addition(6.0, 10.0, 10.0, seed) for seed in range(ORDER_SEEDS)]


def test_orientations_have_no_preferred_axis_below_nL2_7(placements_at_6):
    """Section 7.2: isotropic for nL^2 < 7. The complex order <exp(2 i theta)> and <exp(4 i theta)>
    of each placement average to zero over seeds, within 4 standard errors (from the spread over seeds)."""
    for harmonic in (2, 4):
        values = np.array([np.mean((d[:, 0] + 1j * d[:, 1]) ** harmonic) for _, d in placements_at_6])
        for part in (values.real, values.imag):
            standard_error = part.std(ddof=1) / math.sqrt(len(part))
            assert abs(part.mean()) < 4 * standard_error


def test_order_parameter_is_that_of_an_isotropic_phase_with_short_range_alignment(placements_at_6):
    """N S^2 = 1 + (1/N) sum_{i != j} cos 2(theta_i - theta_j). In an isotropic phase (no long-range
    order) the pairs further apart than a few L contribute nothing on average, so N <S^2> equals the
    short-range correlation sum g (pairs within 3 L); RSA's local alignment (rejection removes
    crossing, i.e. non-parallel, neighbours) makes g > 1, so <S> is sqrt(g) times the independent
    needles' isotropic_nematic_order_2d(N) (Rayleigh: E S = sqrt(pi g / (4 N))). Tolerance: 4
    standard errors over the seeds. A nematic placement fails: its long-range pairs add N S_0^2."""
    squared, local, order = [], [], []
    for centres, directions in placements_at_6:
        count = len(centres)
        phase = (directions[:, 0] + 1j * directions[:, 1]) ** 2
        pairs = cKDTree(centres, boxsize=[10.0, 10.0]).query_pairs(3.0, output_type="ndarray")
        local.append(1 + 2 * np.real(phase[pairs[:, 0]] * np.conj(phase[pairs[:, 1]])).sum() / count)
        order.append(nematic_order_2d(directions))
        squared.append(count * order[-1] ** 2)
    long_range = np.array(squared) - np.array(local)
    assert abs(long_range.mean()) < 4 * long_range.std(ddof=1) / math.sqrt(len(long_range))
    g = np.mean(local)
    assert 3.0 < g < 12.0                        # measured 6.7 at nL^2 = 6 (README)
    expected = math.sqrt(g) * isotropic_nematic_order_2d(600)
    order = np.array(order)
    assert abs(order.mean() - expected) < 4 * order.std(ddof=1) / math.sqrt(len(order))


def test_order_parameter_of_sparse_placement_matches_independent_isotropic_needles():
    """At nL^2 = 0.25 rejections are rare (g ~ 1 + 0.21 nL^2 = 1.05): <S> over 200 seeds matches
    isotropic_nematic_order_2d(N) within 4 standard errors (std of S from E S^2 = g/N)."""
    order = np.array([nematic_order_2d(random_sequential_addition(0.25, 10.0, 10.0, seed)[1])
                      for seed in range(200)])
    expected = isotropic_nematic_order_2d(25)
    standard_error = math.sqrt(1.05 / 25 - expected ** 2) / math.sqrt(len(order))
    assert abs(order.mean() - expected) < 4 * standard_error


def test_centres_uniform_over_cells(placements_at_6):
    """Chi-square of the centres pooled over seeds in 5 x 5 cells of 2 x 2 L, edge cells included
    (the periodic rule leaves no denser edge strip); RSA's exclusion makes counts sub-Poisson,
    so the test is conservative against uniformity and sensitive to any bias."""
    centres = np.concatenate([c for c, _ in placements_at_6])
    counts, _, _ = np.histogram2d(centres[:, 0], centres[:, 1], bins=5, range=[[0, 10], [0, 10]])
    assert stats.chisquare(counts.ravel()).pvalue > 1e-3
    edge = np.ones((5, 5), bool)
    edge[1:-1, 1:-1] = False
    assert abs(counts[edge].mean() / counts[~edge].mean() - 1) < 0.03


def test_open_rectangle_packs_its_edges_denser():
    """Why the default is periodic: in an open rectangle the outer 1 L strip has fewer neighbours to
    reject a trial, so RSA packs it denser (measured 16 % at nL^2 = 6)."""
    strip = interior = 0
    for seed in range(6):
        centres, _ = random_sequential_addition(6.0, 10.0, 10.0, seed, periodic=False)
        in_strip = np.any((centres < 1) | (centres > 9), axis=1)
        strip, interior = strip + in_strip.sum(), interior + (~in_strip).sum()
    assert strip / 36.0 > 1.08 * interior / 64.0


def test_budget_spent_raises_value_error_naming_concentration_and_limit():
    with pytest.raises(ValueError, match=r"limit of 3000 attempts") as error:
        random_sequential_addition(6.0, 10.0, 10.0, 0, max_attempts=3000)
    reached = float(re.search(r"stopped at nL\^2 = ([0-9.]+) \((\d+) of 600", str(error.value)).group(1))
    assert 3.0 < reached < 6.0


def test_default_budget_reaches_nL2_10_and_stops_short_of_20():
    """The default budget (DEFAULT_ATTEMPTS_PER_FIBRE per fibre) reaches nL^2 = 10 and stops short of 20."""
    assert DEFAULT_ATTEMPTS_PER_FIBRE == 100
    assert len(random_sequential_addition(10.0, 4.0, 4.0, 0)[0]) == 160
    with pytest.raises(ValueError, match=r"stopped at nL\^2 = 1[0-9]\.[0-9]+ .*limit of 32000 attempts"):
        random_sequential_addition(20.0, 4.0, 4.0, 0)


@pytest.mark.parametrize("arguments, message", [
    ((-1.0, 10.0, 10.0), "concentration"),
    ((float("nan"), 10.0, 10.0), "concentration"),
    ((1.0, 0.0, 10.0), "width and height"),
    ((1.0, 1.5, 10.0), "periodic rectangle needs width and height >= 2"),
])
def test_bad_arguments_raise_value_error(arguments, message):
    with pytest.raises(ValueError, match=message):
        random_sequential_addition(*arguments, 0)


# --- 2-D nematic order -------------------------------------------------------------------------

def test_nematic_order_2d_limits_and_eigenvalue_form():
    assert nematic_order_2d([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]]) == pytest.approx(1.0)   # head-tail symmetric
    assert nematic_order_2d([[1.0, 0.0], [0.0, 1.0]]) == pytest.approx(0.0, abs=1e-15)
    assert nematic_order_2d([[2.0, 2.0]]) == pytest.approx(1.0)                            # not normalized
    rng = np.random.default_rng(5)
    angle = rng.vonmises(0.3, 2.0, 500)
    directions = np.stack([np.cos(angle), np.sin(angle)], 1)
    tensor = 2 * np.einsum("ni,nj->ij", directions, directions) / len(directions) - np.eye(2)
    assert nematic_order_2d(directions) == pytest.approx(np.linalg.eigvalsh(tensor).max(), rel=1e-12)
    with pytest.raises(ValueError):
        nematic_order_2d(np.empty((0, 2)))


def test_isotropic_nematic_order_exact_mean_and_large_n_form():
    assert isotropic_nematic_order_2d(1) == 1.0
    assert isotropic_nematic_order_2d(2) == pytest.approx(2 / math.pi, rel=1e-12)   # E|cos(phi/2)|
    # the Bessel integral at N = 2, 3 against their closed form / a direct 1-D quadrature
    from scipy import integrate
    direct3 = integrate.dblquad(lambda a, b: abs(1 + np.exp(1j * a) + np.exp(1j * b)) / 3,
                                0, 2 * np.pi, 0, 2 * np.pi, epsabs=1e-10)[0] / (4 * np.pi ** 2)
    assert isotropic_nematic_order_2d(3) == pytest.approx(direct3, rel=1e-7)
    for count in (200, 1000, 4800):
        large_n = math.sqrt(math.pi / (4 * count)) * (1 + 1 / (16 * count))
        assert isotropic_nematic_order_2d(count) == pytest.approx(large_n, rel=2e-6)
    # Monte Carlo of independent uniform angles: within 4 standard errors (E S^2 = 1/N)
    rng = np.random.default_rng(9)
    for count in (5, 40):
        angle = rng.uniform(0, 2 * np.pi, (20_000, count))
        order = np.abs(np.exp(2j * angle).mean(axis=1))
        expected = isotropic_nematic_order_2d(count)
        assert abs(order.mean() - expected) < 4 * math.sqrt((1 / count - expected ** 2) / len(order))
        assert (order ** 2).mean() == pytest.approx(1 / count, rel=0.03)
