"""Hydrodynamic integrals (sections 2.3-2.4, tfibre.hydro) against brute-force quadrature.

Every closed form is checked against scipy.integrate on its defining integral:
the moments to 1e-10 relative error, the tensors and pair blocks to 1e-8
(relative to the largest entry of each block, since single entries of a
tensor can vanish). The references below are written so that the quadrature
itself is accurate: substitutions u = q^1/2 sinh(w) near the line, u = e^w
beyond an end, and odd integrands folded onto [0, h] without cancellation.
"""

import math

import numpy as np
import pytest
from scipy.integrate import quad, quad_vec

from tfibre import hydro

H = 0.5                     # fibre half-length, L = 1
TOL = dict(epsabs=0.0, epsrel=1e-13, limit=1000)


def _unit(v):
    v = np.asarray(v, dtype=np.float64)
    return v / np.linalg.norm(v)


def _rotated(p, angle, axis):
    """p turned by angle about the unit axis (Rodrigues)."""
    p, k = np.asarray(p, float), _unit(axis)
    return p * math.cos(angle) + np.cross(k, p) * math.sin(angle) + k * (k @ p) * (1 - math.cos(angle))


# ---------------------------------------------------------------- references

def _u_moment_reference(a, b, q, m, j):
    """int_a^b u^j (u^2 + q)^(-m/2) du for a < 0 < b; odd j reduced to the unpaired part."""
    if j % 2:
        lo, hi = sorted((abs(a), abs(b)))
        sign = 1.0 if b > -a else -1.0
        return sign * quad(lambda u: u**j * (u * u + q) ** (-m / 2), lo, hi, **TOL)[0]
    rq = math.sqrt(q)
    f = lambda w: (rq * math.sinh(w)) ** j * q ** ((1 - m) / 2) * math.cosh(w) ** (1 - m)
    return quad(f, math.asinh(a / rq), math.asinh(b / rq), points=[0.0], **TOL)[0]


def _moment_reference(y, p, m, k, h=H):
    """int_{-h}^{h} s^k |y - s p|^-m ds by adaptive quadrature, well conditioned."""
    y, p = np.asarray(y, float), np.asarray(p, float)
    t = float(y @ p)
    c = np.cross(y, p)
    q = float(c @ c)
    distance = math.sqrt(q + max(abs(t) - h, 0.0) ** 2)
    if distance > 0.05 * h / H:
        # fold s -> -s: s^k (f(s) + (-1)^k f(-s)); for odd k the difference
        # A^-m - B^-m = (B^2 - A^2)/(A + B) sum_i A^i B^(m-1-i) / (A B)^m, B^2 - A^2 = 4 s t
        if k % 2 == 0:
            f = lambda s: s**k * (((s - t) ** 2 + q) ** (-m / 2) + ((s + t) ** 2 + q) ** (-m / 2))
        else:
            def f(s):
                a_, b_ = math.sqrt((s - t) ** 2 + q), math.sqrt((s + t) ** 2 + q)
                return s**k * 4 * s * t / (a_ + b_) * sum(a_**i * b_ ** (m - 1 - i) for i in range(m)) / (a_ * b_) ** m
        return quad(f, 0.0, h, points=[abs(t)] if abs(t) < h else None, **TOL)[0]
    if abs(t) <= h:
        if k % 2 == 0 or abs(t) > h / 2:
            rq = math.sqrt(q)
            f = lambda w: (t + rq * math.sinh(w)) ** k * q ** ((1 - m) / 2) * math.cosh(w) ** (1 - m)
            return quad(f, math.asinh((-h - t) / rq), math.asinh((h - t) / rq), points=[0.0], **TOL)[0]
        # small odd moments near the centre: binomial in t of u-moments, each without cancellation
        return sum(math.comb(k, j) * t ** (k - j) * _u_moment_reference(-h - t, h - t, q, m, j) for j in range(k + 1))
    sign, tau = math.copysign(1.0, t), abs(t)
    f = lambda w: (sign * (tau - math.exp(w))) ** k * (math.exp(2 * w) + q) ** (-m / 2) * math.exp(w)
    return quad(f, math.log(tau - h), math.log(tau + h), **TOL)[0]


def _tensor_reference(point_tensor, y, p, k, h=H):
    """int s^k T(y - s p) ds for a pointwise (M,3)->(M,3,3) tensor, adaptive, split at the foot."""
    foot = min(max(float(y @ p), -h), h)
    points = [foot] if -h < foot < h else None
    return quad_vec(lambda s: s**k * point_tensor((y - s * p)[None])[0], -h, h, epsabs=0.0, epsrel=1e-12,
                    points=points, limit=2000)[0]


def _cross_matrix(p):
    return np.array([[0.0, -p[2], p[1]], [p[2], 0.0, -p[0]], [-p[1], p[0], 0.0]])


def _line_force_basis(s, p):
    """f(s) of (2.8) as a 3x7 matrix acting on (F, T, S): F + 12 s (T ^ p + S p), L = 1."""
    return np.hstack([np.eye(3), -12 * s * _cross_matrix(p), 12 * s * p[:, None]])


def _rate_basis(s, p):
    """7x3 weights turning u(x + s p) into (velocity, omega = p ^ W, stretching = p.W) rates, L = 1."""
    return np.vstack([np.eye(3), 12 * s * _cross_matrix(p), 12 * s * p[None, :]])


def _inner_reference(x, xb, pb):
    """int J(x - x_b - s p_b) B(s) ds (3x7) by adaptive quadrature."""
    y = x - xb
    foot = min(max(float(y @ pb), -H), H)
    points = [foot] if -H < foot < H else None
    return quad_vec(lambda s: hydro.oseen((y - s * pb)[None])[0] @ _line_force_basis(s, pb), -H, H,
                    epsabs=0.0, epsrel=1e-12, points=points, limit=2000)[0]


def _mobility_simpson_reference(xa, pa, xb, pb, intervals):
    """Same outer Simpson rule as tfibre.hydro, inner integral by quadrature: pins the closed form."""
    nodes, weights = hydro.simpson_rule(intervals, H)
    return sum(w * _rate_basis(s, pa) @ _inner_reference(xa + s * pa, xb, pb) for s, w in zip(nodes, weights))


def _mobility_double_quadrature(xa, pa, xb, pb):
    """Brute-force 7x7 pair mobility: nested adaptive quadrature over both fibres."""
    return quad_vec(lambda s: _rate_basis(s, pa) @ _inner_reference(xa + s * pa, xb, pb), -H, H,
                    epsabs=0.0, epsrel=1e-11, limit=200)[0]


def _block_error(m, ref):
    """Largest error of each (rate, force) block of a 7x7 mobility relative to that block's size.

    A block that vanishes by symmetry is measured against 1e-3 of the largest entry instead.
    """
    cuts = [(0, 3), (3, 6), (6, 7)]
    floor = 1e-3 * np.abs(ref).max()
    return max(np.abs(m[..., r0:r1, c0:c1] - ref[..., r0:r1, c0:c1]).max()
               / max(np.abs(ref[..., r0:r1, c0:c1]).max(), floor)
               for r0, r1 in cuts for c0, c1 in cuts)


def _relative(value, ref):
    return np.abs(value - ref).max() / np.abs(ref).max()


# ------------------------------------------------------------- line moments

Z = np.array([0.0, 0.0, 1.0])


def _moment_cases():
    rng = np.random.default_rng(11)
    cases = {}
    random_points = []
    for radius in np.logspace(-4, 3, 15):
        d = _unit(rng.standard_normal(3))
        random_points.append((radius * d, _unit(rng.standard_normal(3))))
    cases["random_|y|_1e-4_to_1e3"] = random_points
    cases["far_|y|_100"] = [(100 * _unit(rng.standard_normal(3)), _unit(rng.standard_normal(3))) for _ in range(4)]
    cases["beside_segment_1e-6"] = [(np.array([1e-6, 0, t]), Z) for t in (0.0, 0.2, -0.4999, 0.5 - 1e-7)]
    cases["beyond_end_1e-6"] = [(np.array([x, 0, 0.5 + 1e-6]), Z) for x in (0.0, 1e-6, 1e-3)] + \
                               [(np.array([1e-6, 0, -0.5 - 1e-6]), Z)]
    cases["line_extension_q_0"] = [(np.array([0, 0, t]), Z) for t in (0.5 + 1e-3, 0.7, -1.3, 1.99, 2.01, 20.0)]
    cases["line_extension_q_1e-30"] = [(np.array([1e-15, 0, t]), Z) for t in (0.5 + 1e-9, 0.7, -3.0, 100.0)]
    cases["nearly_parallel_1e-6_rad"] = [(t * _rotated(Z, 1e-6, [1, 1, 0]), Z) for t in (0.3, 0.6, -1.5, 3.0, 30.0)]
    cases["large_|y.p|_small_q"] = [(np.array([1e-4, 0, 50.0]), Z), (np.array([0, 1e-8, -1.9]), Z),
                                    (np.array([1e-3, 1e-3, 1e3]), Z)]
    cases["segment_end_plane"] = [(np.array([1e-3, 0, 0.5]), Z), (np.array([2.0, 0, -0.5]), Z)]
    return cases


MOMENT_CASES = _moment_cases()


@pytest.mark.parametrize("case", sorted(MOMENT_CASES))
def test_line_moments_match_quadrature_to_1e_10(case):
    points = MOMENT_CASES[case]
    y = np.array([pt[0] for pt in points])
    p = np.array([pt[1] for pt in points])
    moments = hydro.line_moments(y, p, H)
    assert moments.shape == (3, 4, len(points))
    worst = 0.0
    for i in range(len(points)):
        for im, m in enumerate(hydro.M_ORDERS):
            for k in range(4):
                ref = _moment_reference(y[i], p[i], m, k)
                if ref == 0.0:                      # odd k at y.p = 0: zero by symmetry
                    assert abs(moments[im, k, i]) <= 1e-15 * abs(moments[im, k - 1, i])
                    continue
                worst = max(worst, abs(moments[im, k, i] - ref) / abs(ref))
    assert worst <= 1e-10, f"{case}: worst relative error {worst:.2e}"


def test_line_moments_far_series_and_closed_form_agree_at_the_switch():
    # the two branches meet at |y| = FAR_RATIO h: evaluate both on the same points
    rng = np.random.default_rng(4)
    radius = hydro.FAR_RATIO * H
    d = np.array([_unit(v) for v in rng.standard_normal((50, 3))])
    d[:5] = [Z, -Z, _unit([1, 0, 1e-9]), _unit([1, 0, 1]), _unit([1e-6, 0, 1])]
    t = d @ Z * radius
    series = hydro._far_moments(t / radius, np.full(len(t), radius), H)
    closed = hydro._near_mixed_moments(t, (radius**2 - t**2).clip(0.0), H)[:, :, 0]
    scale = hydro._far_moments(np.zeros(1), np.full(1, radius), H)[:, :, :1]    # |I| at x = 0 (even k)
    scale[:, 1::2] = scale[:, ::2][:, :2] * H                                    # odd k: at most h I[m][k-1]
    assert np.abs(series - closed).max(axis=2).max() / scale.min() < 1e-11


def test_line_moments_scale_with_segment_length():
    # I[m][k](lambda y, lambda h) = lambda^(1+k-m) I[m][k](y, h): no hidden length scale
    rng = np.random.default_rng(5)
    y = rng.standard_normal((20, 3)) * np.logspace(-3, 2, 20)[:, None]
    p = np.array([_unit(v) for v in rng.standard_normal((20, 3))])
    base = hydro.line_moments(y, p, H)
    for lam in (1e-3, 7.0, 1e3):
        scaled = hydro.line_moments(lam * y, p, lam * H)
        for im, m in enumerate(hydro.M_ORDERS):
            for k in range(4):
                np.testing.assert_allclose(scaled[im, k], lam ** (1 + k - m) * base[im, k], rtol=1e-13)


def test_line_moments_odd_in_direction_and_zero_at_symmetric_points():
    rng = np.random.default_rng(6)
    y = rng.standard_normal((10, 3))
    p = np.array([_unit(v) for v in rng.standard_normal((10, 3))])
    plus, minus = hydro.line_moments(y, p, H), hydro.line_moments(y, -p, H)
    for k in range(4):
        np.testing.assert_allclose(minus[:, k], (-1) ** k * plus[:, k], rtol=1e-14, atol=0)
    # y perpendicular to p: odd moments vanish exactly (s -> -s)
    y_perp = np.cross(p, rng.standard_normal((10, 3)))
    odd = hydro.line_moments(y_perp, p, H)[:, 1::2]
    assert np.all(np.abs(odd) <= 1e-15 * np.abs(hydro.line_moments(y_perp, p, H)[:, ::2]))


def test_line_moments_raise_on_the_segment_and_return_inf_when_asked():
    on_segment = np.array([[0, 0, 0.2], [0, 0, 0.5], [0, 0, -0.5]])
    for y in on_segment:
        with pytest.raises(ValueError, match="on the segment"):
            hydro.line_moments(y, Z, H)
    moments = hydro.line_moments(np.vstack([on_segment, [[0, 0, 0.5 + 1e-12]]]), Z, H, singular="inf")
    assert np.all(np.isinf(moments[:, :, :3]))
    assert np.all(np.isfinite(moments[:, :, 3]))
    with pytest.raises(ValueError):
        hydro.line_moments(on_segment, Z, H, singular="ignore")


# -------------------------------------------------------- Oseen line tensors

def _tensor_cases():
    rng = np.random.default_rng(12)
    cases = [(r * _unit(rng.standard_normal(3)), _unit(rng.standard_normal(3))) for r in np.logspace(-4, 3, 8)]
    cases += [(np.array([1e-4, 0, 0.1]), Z), (np.array([1e-6, 0, 0.3]), Z), (np.array([0, 1e-4, 0.5 + 1e-4]), Z),
              (np.array([0, 0, -0.7]), Z), (1.5 * _rotated(Z, 1e-6, [1, 0, 0]), Z)]
    cases += [(np.array([1 / r, 0, 0.37]), Z) for r in (10, 100, 1000)]       # fibre-diameter gaps, r = L/d
    return cases


TENSOR_CASES = _tensor_cases()


@pytest.mark.parametrize("index", range(len(TENSOR_CASES)))
def test_oseen_line_and_its_laplacian_match_quadrature(index):
    y, p = TENSOR_CASES[index]
    a0, a1 = hydro.oseen_line(y, p, H)
    b0, b1 = hydro.oseen_line_laplacian(y, p, H)
    assert a0.shape == (1, 3, 3)
    for k, value in ((0, a0), (1, a1)):
        assert _relative(value[0], _tensor_reference(hydro.oseen, y, p, k)) < 1e-8
        np.testing.assert_allclose(value[0], value[0].T, rtol=0, atol=1e-15 * np.abs(value).max())
    for k, value in ((0, b0), (1, b1)):
        assert _relative(value[0], _tensor_reference(hydro.oseen_laplacian, y, p, k)) < 1e-8


def _laplacian_fd(function, y, step):
    """Fourth-order central-difference Laplacian of a tensor field at points y."""
    total = 0.0
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = step
        f = [function(y + c * e) for c in (-2, -1, 0, 1, 2)]
        total = total + (-f[0] + 16 * f[1] - 30 * f[2] + 16 * f[3] - f[4]) / (12 * step**2)
    return total


def test_laplacian_of_the_oseen_tensor_is_2I_over_r3_minus_6yy_over_r5():
    rng = np.random.default_rng(7)
    y = rng.standard_normal((6, 3)) * np.array([0.5, 1, 2, 3, 5, 8])[:, None]
    fd = _laplacian_fd(hydro.oseen, y, 1e-2 * np.linalg.norm(y, axis=1).min())
    assert _relative(fd, hydro.oseen_laplacian(y)) < 1e-6
    # and integrated along a segment: nabla^2_y of int (1, s) J(y - s p) ds
    p = _unit([0.3, -0.2, 1.0])
    pts = np.array([[0.4, 0.1, 0.2], [0.0, 0.3, 0.9], [1.5, -1.0, 0.5], [0.1, 0.2, -0.6]])
    for k in (0, 1):
        fd = _laplacian_fd(lambda v: hydro.oseen_line(v, p, H)[k], pts, 2e-3)
        assert _relative(fd, hydro.oseen_line_laplacian(pts, p, H)[k]) < 1e-6


# ---------------------------------------------------------------- the sphere

def test_printed_sphere_disturbance_is_one_plus_a2_over_6_laplacian_of_J():
    rng = np.random.default_rng(8)
    for a in (0.01, 0.25, 1.0):
        x = rng.standard_normal((20, 3)) * a * np.linspace(1.0, 30, 20)[:, None]
        x[0] = [a * (1 + 1e-9), 0, 0]
        expected = hydro.oseen(x) + a**2 / 6 * hydro.oseen_laplacian(x)
        np.testing.assert_allclose(hydro.sphere_disturbance(x, a), expected, rtol=1e-13,
                                   atol=1e-15 * np.abs(expected).max())
        # on the surface H = I/(6 pi a): the sphere's own velocity per unit force (no slip)
        surface = a * np.array([_unit(v) for v in rng.standard_normal((5, 3))])
        np.testing.assert_allclose(hydro.sphere_disturbance(surface, a), np.broadcast_to(np.eye(3) / (6 * math.pi * a),
                                   (5, 3, 3)), atol=1e-14 / a)


@pytest.mark.parametrize("sigma, gap", [(0.5, 1e-6), (0.5, 1e-3), (0.5, 2.0), (0.02, 1e-6), (2.0, 1e-4), (0.5, 50.0)])
def test_K_and_L_of_2_13_match_quadrature_of_printed_H(sigma, gap):
    a = sigma / 2
    rng = np.random.default_rng(int(1e3 * sigma + gap))
    x_sph = np.array([0.1, -0.2, 0.3])
    p = _unit(rng.standard_normal(3))
    lam = rng.uniform(-0.45, 0.45)
    normal = _unit(np.cross(p, rng.standard_normal(3)))
    x_fibre = x_sph + (a + gap * a) * normal - lam * p          # closest fibre point a(1 + gap) from the centre
    k_tensor, l_tensor = hydro.sphere_fibre_tensors(x_fibre[None], p[None], x_sph, sigma)

    def h_on_fibre(s):
        return hydro.sphere_disturbance((x_fibre + s * p - x_sph)[None], a)[0]

    points = [lam] if -H < lam < H else None
    k_ref = quad_vec(h_on_fibre, -H, H, epsabs=0, epsrel=1e-12, points=points)[0]
    l_ref = 12 * (np.eye(3) - np.outer(p, p)) @ quad_vec(lambda s: s * h_on_fibre(s), -H, H, epsabs=0, epsrel=1e-12,
                                                          points=points)[0]
    assert _relative(k_tensor[0], k_ref) < 1e-8
    assert _relative(l_tensor[0], l_ref) < 1e-8
    # the Faxen integrals (2.16), (2.18): (1 + sigma^2/24 nabla^2) J on the same fibre is the same tensor
    f0, f1 = hydro.faxen_line(x_sph - x_fibre, p, H, sigma)
    assert _relative(f0[0], _tensor_reference(lambda v: hydro.oseen(v) + sigma**2 / 24 * hydro.oseen_laplacian(v),
                                              x_sph - x_fibre, p, 0)) < 1e-8
    np.testing.assert_allclose(f0[0], k_tensor[0], rtol=1e-13, atol=1e-16)


# ---------------------------------------------------- fibre-fibre pair blocks

def _pair_cases():
    ex, ey, ez = np.eye(3)
    return {
        "generic_near": (np.zeros(3), _unit([1, 0.2, 0.1]), np.array([0.1, 0.3, 0.5]), _unit([0.3, 1, 0.2])),
        "generic_far": (np.zeros(3), _unit([1, 0.2, 0.1]), np.array([0.9, 1.0, 0.6]), _unit([0.3, 1, 0.2])),
        "crossing_centres_gap_1e-4": (np.zeros(3), ex, 1e-4 * ez, ey),
        "crossing_skew_gap_1e-3": (np.zeros(3), ex, np.array([0.23, 0.1, 1e-3]), _unit([1, 1, 0])),
        "end_near_side_1e-4": (np.zeros(3), ex, np.array([0.5 + 1e-4, 0.2, 0.0]), ey),
        "side_by_side_parallel_1e-6_rad": (np.zeros(3), ex, np.array([0.1, 0.2, 0.0]), _rotated(ex, 1e-6, ez)),
        "end_to_end_parallel_1e-6_rad": (np.zeros(3), ex, np.array([1.2, 1e-7, 0.0]), _rotated(ex, 1e-6, ey)),
        "crossing_gap_diameter_r10": (np.zeros(3), ex, np.array([0.1, -0.2, 0.1]), ey),
        "crossing_gap_diameter_r1000": (np.zeros(3), ex, np.array([0.1, -0.2, 1e-3]), _unit([1, 2, 0])),
        "distant_5L": (np.zeros(3), ex, np.array([3.0, 4.0, 0.0]), _unit([0, 1, 1])),
    }


PAIR_CASES = _pair_cases()


@pytest.mark.parametrize("case", sorted(PAIR_CASES))
def test_pair_mobility_closed_form_inner_integral_matches_quadrature(case):
    xa, pa, xb, pb = PAIR_CASES[case]
    for intervals in (6, 10):
        mob = hydro.pair_mobility(xa, pa, xb, pb, intervals=intervals)[0]
        ref = _mobility_simpson_reference(xa, pa, xb, pb, intervals)
        assert _block_error(mob, ref) < 1e-8, case


def test_pair_velocity_is_the_pair_mobility_applied_to_the_generalized_force():
    rng = np.random.default_rng(9)
    n = 40
    xa, xb = rng.uniform(-1, 1, (n, 3)), rng.uniform(-1, 1, (n, 3))
    pa = np.array([_unit(v) for v in rng.standard_normal((n, 3))])
    pb = np.array([_unit(v) for v in rng.standard_normal((n, 3))])
    force, torque, stresslet = rng.standard_normal((n, 3)), rng.standard_normal((n, 3)), rng.standard_normal(n)
    velocity, rotation, stretching = hydro.pair_velocity(xa, pa, xb, pb, force, torque, stresslet)
    rates = np.einsum("mij,mj->mi", hydro.pair_mobility(xa, pa, xb, pb),
                      np.hstack([force, torque, stresslet[:, None]]))
    np.testing.assert_allclose(velocity, rates[:, :3], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(rotation, np.cross(rates[:, 3:6], pa), rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(stretching, rates[:, 6], rtol=1e-12, atol=1e-13)
    np.testing.assert_allclose(np.einsum("ma,ma->m", rotation, pa), 0, atol=1e-14)
    # the paper's rule: 10 intervals for centres at most L apart, 6 beyond
    distance = np.linalg.norm(xa - xb, axis=1)
    for count, rows in ((10, distance <= 1.0), (6, distance > 1.0)):
        fixed = hydro.pair_velocity(xa[rows], pa[rows], xb[rows], pb[rows], force[rows], torque[rows], stresslet[rows],
                                    intervals=count)
        np.testing.assert_array_equal(fixed[0], velocity[rows])
    with pytest.raises(ValueError):
        hydro.pair_velocity(xa, pa, xb, pb, force, torque, stresslet, intervals=7)


SIMPSON_PAIRS = {
    "near (centres 0.59 L apart)": PAIR_CASES["generic_near"],
    "far (centres 1.47 L apart)": PAIR_CASES["generic_far"],
}


@pytest.mark.parametrize("name", sorted(SIMPSON_PAIRS))
def test_simpson_rule_error_against_double_quadrature_falls_at_fourth_order(name):
    # measured (largest error of a block relative to that block): near 1.3e-3 at
    # 6 intervals, 2.7e-4 at 10; far 2.3e-3 at 6, 2.9e-4 at 10; both fall 16-fold
    # per halving from 10 to 40 (6 -> 10 is 5x near, 7.8x far; (10/6)^4 = 7.7)
    xa, pa, xb, pb = SIMPSON_PAIRS[name]
    ref = _mobility_double_quadrature(xa, pa, xb, pb)
    errors = {n: _block_error(hydro.pair_mobility(xa, pa, xb, pb, intervals=n)[0], ref) for n in (6, 10, 20, 40)}
    assert errors[6] < 3e-3 and errors[10] < 4e-4
    for n in (10, 20):
        assert 12 < errors[n] / errors[2 * n] < 20, errors


@pytest.mark.parametrize("name", sorted(SIMPSON_PAIRS))
def test_pair_mobility_is_reciprocal_to_the_simpson_error(name):
    # the exact mobility from beta to alpha is the transpose of alpha to beta;
    # Simpson on the outer integral breaks it only at its fourth-order error
    # (measured, largest block error: near 1.1e-2 at 6 intervals, 9.4e-4 at 10,
    # 2.1e-7 at 80; far 3.8e-3, 5.0e-4, 1.2e-7; the exact double integrals are
    # reciprocal to 2e-15)
    xa, pa, xb, pb = SIMPSON_PAIRS[name]
    asymmetry = {}
    for n in (6, 10, 20, 40, 80):
        forward = hydro.pair_mobility(xa, pa, xb, pb, intervals=n)[0]
        backward = hydro.pair_mobility(xb, pb, xa, pa, intervals=n)[0]
        asymmetry[n] = _block_error(forward, backward.T)
    assert asymmetry[10] < 2e-3
    assert asymmetry[80] < 5e-7
    for n in (10, 20, 40):
        assert 12 < asymmetry[n] / asymmetry[2 * n] < 20, asymmetry


def _oseen_gradient(r):
    """d J_ij / d r_k at r (3,): (-delta_ij r_k + delta_ik r_j + delta_jk r_i)/|r|^3 - 3 r_i r_j r_k/|r|^5, / 8 pi."""
    d = np.linalg.norm(r)
    eye = np.eye(3)
    g = (-np.einsum("ij,k->ijk", eye, r) + np.einsum("ik,j->ijk", eye, r) + np.einsum("jk,i->ijk", eye, r)) / d**3
    return (g - 3 * np.einsum("i,j,k->ijk", r, r, r) / d**5) / (8 * math.pi)


def test_distant_fibres_interact_as_point_forces_and_point_stresslets():
    rng = np.random.default_rng(10)
    pa, pb = _unit([1, 0.3, -0.2]), _unit([0.2, -0.5, 1])
    direction = _unit([0.3, 0.8, 0.5])
    force = rng.standard_normal(3)
    errors = {}
    for distance in (50.0, 100.0):
        r = distance * direction                                    # x_alpha - x_beta
        u_f, rot_f, _ = hydro.pair_velocity(r, pa, np.zeros(3), pb, force, np.zeros(3), 0.0)
        u_s, _, _ = hydro.pair_velocity(r, pa, np.zeros(3), pb, np.zeros(3), np.zeros(3), 1.0)
        point_force = hydro.oseen(r)[0] @ force
        # alpha turns with the velocity gradient: dp/dt = (I - pp).(p.grad) u
        grad_u = np.einsum("ijk,j->ik", _oseen_gradient(r), force)       # d u_i / d x_k
        point_rotation = (np.eye(3) - np.outer(pa, pa)) @ grad_u @ pa
        # point stresslet S p p: u = -S p_j p_k dJ_ij/dx_k = S R (3 (p.R)^2/R^2 - 1) / (8 pi R^3)
        cos_b = direction @ pb
        point_stresslet = direction * (3 * cos_b**2 - 1) / (8 * math.pi * distance**2)
        errors[distance] = (_relative(u_f[0], point_force), _relative(rot_f[0], point_rotation),
                            _relative(u_s[0], point_stresslet))
        for e in errors[distance]:
            assert e < (1.0 / distance) ** 2
    for near, far in zip(errors[50.0], errors[100.0]):
        assert 3.5 < near / far < 4.5                                # the error is O((L/R)^2)


def test_oseen_gradients_match_finite_differences_of_the_oseen_tensor():
    rng = np.random.default_rng(21)
    y = rng.normal(size=(6, 3)) * 2.0
    p = rng.normal(size=(6, 3))
    q = rng.normal(size=(6, 3))
    p, q = p / np.linalg.norm(p, axis=1)[:, None], q / np.linalg.norm(q, axis=1)[:, None]
    h = 1e-5
    first = (hydro.oseen(y + h * p) - hydro.oseen(y - h * p)) / (2 * h)
    assert np.max(np.abs(first - hydro.oseen_gradient(y, p))) < 1e-9 * np.max(np.abs(first))
    assert np.allclose(hydro.oseen_gradient(y[:1], p[:1])[0], np.einsum("ijk,k->ij", _oseen_gradient(y[0]), p[0]))
    second = (hydro.oseen_gradient(y + h * q, p) - hydro.oseen_gradient(y - h * q, p)) / (2 * h)
    assert np.max(np.abs(second - hydro.oseen_second_gradient(y, p, q))) < 1e-9 * np.max(np.abs(second))
    assert np.allclose(hydro.oseen_second_gradient(y, p, q), hydro.oseen_second_gradient(y, q, p), rtol=1e-13)


def test_point_multipole_blocks_approach_the_pair_integrals_as_the_inverse_square_distance():
    """Point multipoles against the pair integrals (Simpson, 200 intervals: exact to ~1e-10
    here): the largest block error relative to the block falls as (L/R)^2, 1.5 % at 3 L."""
    rng = np.random.default_rng(22)
    worst = {}
    for distance in (3.0, 6.0, 12.0):
        errors = []
        for _ in range(12):
            pa, pb, direction = (_unit(rng.normal(size=3)) for _ in range(3))
            r = (distance * direction)[None]
            exact = hydro.pair_mobility(r, pa[None], np.zeros((1, 3)), pb[None], 200)[0]
            point = hydro.point_multipole_mobility(r, pa[None], np.zeros((1, 3)), pb[None])[0]
            errors.append(np.max(np.abs(point - exact)) / np.max(np.abs(exact)))
        worst[distance] = max(errors)
    assert worst[3.0] < 0.02
    assert 3.0 < worst[3.0] / worst[6.0] < 5.5 and 3.0 < worst[6.0] / worst[12.0] < 5.5, worst


def test_point_multipole_blocks_are_exactly_reciprocal_and_the_kernel_equals_numpy():
    from tfibre import kernels

    xa, pa, xb, pb = _random_far_pairs(300, seed=23, lo=1.5, hi=40.0)
    ref = hydro.point_multipole_mobility(xa, pa, xb, pb)
    back = hydro.point_multipole_mobility(xb, pb, xa, pa)
    assert np.max(np.abs(ref - np.transpose(back, (0, 2, 1)))) <= 1e-14 * np.max(np.abs(ref))
    _assert_sub_blocks_close(kernels.point_multipole_blocks(xa, pa, xb, pb), ref, 1e-13, 1e-16)


# ------------------------------------------- graded outer rule for near pairs

EX, EY, EZ = np.eye(3)


def _near_pair_cases(gap):
    """Pairs whose segments are `gap` apart (by construction), alpha = x axis, L = 1."""
    th = 1e-6
    skew = _unit([1, 3, 0])
    return {
        "crossing_centres": (np.zeros(3), EX, gap * EZ, EY),
        "crossing_skew": (np.zeros(3), EX, np.array([0.23, 0.1, gap]), _unit([1, 1, 0])),
        "crossing_near_beta_end": (np.zeros(3), EX, np.array([0.1, 0, gap]) - 0.45 * skew, skew),
        "crossing_near_alpha_end": (np.zeros(3), EX, np.array([0.45, 0, gap]), skew),
        "alpha_end_near_beta_side": (np.zeros(3), EX, np.array([0.5 + gap, 0.2, 0.0]), EY),
        "beta_end_near_alpha_side": (np.zeros(3), EX, np.array([0.1, 0.5 + gap, 0.0]), EY),
        "side_by_side_parallel": (np.zeros(3), EX, np.array([0.3, 0.0, gap]), EX),
        "side_by_side_diverging_1e-6_rad": (np.zeros(3), EX, np.array([0.3, gap + 0.5 * th, 0]), _rotated(EX, th, EZ)),
        "shallow_crossing_1e-6_rad": (np.zeros(3), EX, np.array([0.3, 0.0, gap]), _rotated(EX, th, EZ)),
        "end_to_end_collinear": (np.zeros(3), EX, np.array([1 + gap, 0.0, 0.0]), EX),
        "end_to_end_1e-6_rad": (np.zeros(3), EX, np.array([1 + gap, 0.5 * th, 0.0]), _rotated(EX, th, EZ)),
    }


def _inner_closed_form(x, xb, pb):
    """int J(x - x_b - s p_b) B(s) ds (3x7) from the closed-form A0, A1 (tested above against quadrature)."""
    a0, a1 = (a[0] for a in hydro.oseen_line((x - xb)[None], pb[None], H))
    return np.hstack([a0, -12 * a1 @ _cross_matrix(pb), 12 * (a1 @ pb)[:, None]])


def _singular_points(xa, pa, xb, pb):
    """Points of alpha [s] near which the outer integrand varies on the scale of the gap, with that scale.

    The closest point of the two segments (brute force: alpha's parameter minimizing the
    distance to segment beta, by bounded minimization on a fine grid's best cell) and the
    feet of beta's ends on alpha, clamped, each with its distance from fibre beta's end or side.
    """
    from scipy.optimize import minimize_scalar

    def distance(s):
        y = xa + s * pa - xb
        t = min(max(float(y @ pb), -H), H)
        return float(np.linalg.norm(y - t * pb))
    grid = np.linspace(-H, H, 2001)
    best = grid[np.argmin([distance(s) for s in grid])]
    res = minimize_scalar(distance, bounds=(max(best - 1e-3, -H), min(best + 1e-3, H)), method="bounded",
                          options=dict(xatol=1e-14))
    points = [min([(res.x, distance(res.x)), (-H, distance(-H)), (H, distance(H))], key=lambda c: c[1])]
    for end in (xb - H * pb, xb + H * pb):
        s = min(max(float((end - xa) @ pa), -H), H)
        points.append((s, float(np.linalg.norm(xa + s * pa - end))))
    return points


def _mobility_outer_adaptive(xa, pa, xb, pb, inner=_inner_closed_form, epsrel=1e-12):
    """7x7 pair mobility, outer integral by adaptive quadrature split at the singular points.

    Between breakpoints (the ends of alpha and ``_singular_points``) each side of each piece is
    integrated in w with s = s_0 +- d sinh(w) (d the distance at s_0, floor 1e-13), which turns the
    log(1/d)-peak into a smooth bump, by quad_vec to epsrel: an independent rule (adaptive
    Gauss-Kronrod, substitution) from the graded Gauss-Legendre panels of tfibre.hydro.
    """
    features = [(s, max(d, 1e-13)) for s, d in _singular_points(xa, pa, xb, pb)]
    points = []
    for s in sorted({-H, H, *(s for s, _ in features)}):
        if not points or s - points[-1] > 1e-12:             # no slivers between coincident features
            points.append(s)
    points[-1] = H
    scale = [min(math.hypot(p - s, d) for s, d in features) for p in points]
    total = np.zeros((7, 7))
    for a, b, da, db in zip(points[:-1], points[1:], scale[:-1], scale[1:]):
        middle = min(max(0.5 * (a + b + db - da), a), b)
        for s0, sign, length, d in ((a, 1.0, middle - a, da), (b, -1.0, b - middle, db)):
            if length <= 0.0:
                continue

            def f(w, s0=s0, sign=sign, d=d):
                s = s0 + sign * d * math.sinh(w)
                return _rate_basis(s, pa) @ inner(xa + s * pa, xb, pb) * d * math.cosh(w)
            # epsabs: entries are O(1e-2..1) (1/(8 pi) log); pieces far below that need no relative accuracy
            total += quad_vec(f, 0.0, math.asinh(length / d), epsabs=1e-16, epsrel=epsrel, limit=2000)[0]
    return total


GRADED_GAPS = (1e-2, 1e-5, 1e-8)


@pytest.mark.parametrize("gap", GRADED_GAPS)
@pytest.mark.parametrize("case", sorted(_near_pair_cases(1.0)))
def test_graded_outer_rule_matches_adaptive_quadrature_to_1e_6_at_every_gap(case, gap):
    # measured (largest block error, outer nodes) at gaps 1e-2 / 1e-5 / 1e-8 L: 4e-12..2e-11 with
    # 59-169 nodes / 2e-11..9e-10 with 89-301 / 6e-11..4e-9 with 105-360 (worst: nearly parallel
    # side by side, shallow crossing); the paper's Simpson rule (10 intervals) is off by 0.03-24
    xa, pa, xb, pb = _near_pair_cases(gap)[case]
    seg_gap = hydro.segment_closest_points(xa[None], pa[None], xb[None], pb[None], H)[2][0]
    assert seg_gap == pytest.approx(gap, rel=1e-3 if "1e-6" not in case else 0.02)
    ref = _mobility_outer_adaptive(xa, pa, xb, pb)
    graded = hydro.pair_mobility(xa, pa, xb, pb, outer="graded")[0]
    assert _block_error(graded, ref) < 1e-6 * (1e-2 if gap > 1e-3 else 0.1), case
    simpson = hydro.pair_mobility(xa, pa, xb, pb, intervals=10)[0]
    assert _block_error(simpson, ref) > 1e-2                    # what it replaces
    nodes = hydro.graded_rule(xa[None], pa[None], xb[None], pb[None], H)[1]
    assert len(nodes) < 400


def test_adaptive_reference_agrees_with_fully_nested_quadrature_near_contact():
    # the reference above uses the closed-form inner integral; here the inner integral is
    # quadrature too (quad_vec split at the foot), on a crossing 1e-3 L apart: same to 1e-10
    xa, pa, xb, pb = _near_pair_cases(1e-3)["crossing_skew"]
    nested = _mobility_outer_adaptive(xa, pa, xb, pb, inner=_inner_reference, epsrel=1e-10)
    closed = _mobility_outer_adaptive(xa, pa, xb, pb)
    assert _block_error(closed, nested) < 1e-9
    assert _block_error(hydro.pair_mobility(xa, pa, xb, pb, outer="graded")[0], nested) < 1e-9


def test_closed_form_inner_integral_holds_1e_8_from_the_segment():
    for y in ([1e-8, 0, 0.1], [0, 1e-8, 0.5 + 1e-8], [1e-8, 0, -0.4999]):
        y = np.array(y)
        a0, a1 = hydro.oseen_line(y, Z, H)
        for k, value in ((0, a0), (1, a1)):
            assert _relative(value[0], _tensor_reference(hydro.oseen, y, Z, k)) < 1e-8


def test_graded_rule_error_falls_geometrically_with_its_node_count():
    # crossing at the centres 1e-6 L apart; measured nodes / largest block error:
    # tol 1e-4: 46 / 1.6e-4, 1e-6: 80 / 1.0e-6, 1e-8: 128 / 4.5e-9, 1e-10: 176 / 4.2e-11,
    # 1e-12: 226 / 1.4e-12 (about 10x per 22 nodes)
    xa, pa, xb, pb = _near_pair_cases(1e-6)["crossing_centres"]
    ref = _mobility_outer_adaptive(xa, pa, xb, pb)
    counts, errors = [], []
    for tol in (1e-4, 1e-6, 1e-8, 1e-10):
        counts.append(len(hydro.graded_rule(xa[None], pa[None], xb[None], pb[None], H, tol=tol)[1]))
        errors.append(_block_error(hydro.pair_mobility(xa, pa, xb, pb, outer="graded", tol=tol)[0], ref))
    assert counts == sorted(counts) and counts[-1] < 250
    assert all(e1 < e0 / 20 for e0, e1 in zip(errors, errors[1:])), errors
    assert errors[-1] < 1e-9


@pytest.mark.parametrize("gap", (1e-3, 1e-8))
def test_graded_pair_mobility_is_reciprocal(gap):
    # beta -> alpha is the transpose of alpha -> beta; the two directions use different
    # nodes, so this checks the rule's own error: measured worst block 3e-8 (side by side
    # diverging at 1e-6 rad, gap 1e-8), 4e-9 and below for the others, 2e-11 at gap 1e-3
    worst = 0.0
    for case, (xa, pa, xb, pb) in _near_pair_cases(gap).items():
        forward = hydro.pair_mobility(xa, pa, xb, pb, outer="graded")[0]
        backward = hydro.pair_mobility(xb, pb, xa, pa, outer="graded")[0]
        worst = max(worst, _block_error(forward, backward.T))
    assert worst < 1e-7


def test_graded_rule_handles_lines_intersecting_at_a_simpson_node():
    # beta crosses alpha exactly (gap 0) at the 4th node of 10-interval Simpson: the paper's
    # rule evaluates the log-singular inner integral there; the graded rule has no node there
    nodes, _ = hydro.simpson_rule(10, H)
    xa, pa = np.zeros(3), EX
    xb, pb = nodes[3] * EX + 0.2 * EY, EY
    with pytest.raises(ValueError, match="on the segment"):
        hydro.pair_mobility(xa, pa, xb, pb, intervals=10)
    graded = hydro.pair_mobility(xa, pa, xb, pb, outer="graded")[0]
    assert np.all(np.isfinite(graded))
    assert _block_error(graded, _mobility_outer_adaptive(xa, pa, xb, pb)) < 1e-8
    pair, s, w = hydro.graded_rule(xa[None], pa[None], xb[None], pb[None], H)
    assert np.all(s != nodes[3]) and w.sum() == pytest.approx(1.0, rel=1e-14)


def test_auto_outer_rule_uses_graded_below_the_switch_gap_and_simpson_above():
    cases = list(_near_pair_cases(1e-4).values()) + [PAIR_CASES["generic_far"], PAIR_CASES["distant_5L"]]
    xa, pa, xb, pb = (np.array([c[i] for c in cases]) for i in range(4))
    auto = hydro.pair_mobility(xa, pa, xb, pb, outer="auto", graded_gap=0.1)
    graded = hydro.pair_mobility(xa, pa, xb, pb, outer="graded")
    simpson = hydro.pair_mobility(xa, pa, xb, pb)
    np.testing.assert_array_equal(auto[:-2], graded[:-2])
    np.testing.assert_array_equal(auto[-2:], simpson[-2:])
    rng = np.random.default_rng(3)
    force, torque, stresslet = rng.standard_normal((len(xa), 3)), rng.standard_normal((len(xa), 3)), rng.standard_normal(len(xa))
    velocity = hydro.pair_velocity(xa, pa, xb, pb, force, torque, stresslet, outer="auto")[0]
    np.testing.assert_allclose(velocity, np.einsum("mij,mj->mi", auto[:, :3], np.hstack([force, torque, stresslet[:, None]])),
                               rtol=1e-12, atol=1e-14)
    with pytest.raises(ValueError, match="outer"):
        hydro.pair_mobility(xa, pa, xb, pb, outer="gauss")


# ---------------------------------------------------------------- Taichi far-pair kernel

def _random_far_pairs(count, seed, lo=1.0, hi=50.0):
    """Random pairs with centre distances uniform in [lo, hi] L, random directions."""
    rng = np.random.default_rng(seed)
    unit = lambda v: v / np.linalg.norm(v, axis=1)[:, None]
    offset = unit(rng.normal(size=(count, 3))) * rng.uniform(lo, hi, size=(count, 1))
    xa = rng.normal(size=(count, 3))
    return xa, unit(rng.normal(size=(count, 3))), xa - offset, unit(rng.normal(size=(count, 3)))


@pytest.mark.parametrize("intervals", [6, 10, (10, 6)])
def test_pair_mobility_kernel_equals_numpy_on_far_pairs(intervals):
    xa, pa, xb, pb = _random_far_pairs(400, seed=9)
    ref = hydro.pair_mobility(xa, pa, xb, pb, intervals, outer="simpson")
    got = hydro.pair_mobility_kernel(xa, pa, xb, pb, intervals, near=False)   # the series branch alone
    scale = np.abs(ref).max(axis=(1, 2))
    assert np.all(np.abs(got - ref).max(axis=(1, 2)) <= 1e-12 * scale)
    # each (F, T, S) x (velocity, omega, stretching) sub-block to 1e-12 of itself, above
    # the rounding floor of the sums (the stresslet sub-blocks are ~1e-6 of the block far away)
    _assert_sub_blocks_close(got, ref, 1e-12, 1e-15)


def _assert_sub_blocks_close(got, ref, relative, floor):
    """Every (F, T, S) x (velocity, omega, stretching) sub-block of each 7 x 7 block within
    `relative` of its own size plus `floor` of the whole block's."""
    scale = np.abs(ref).max(axis=(1, 2))
    groups = [slice(0, 3), slice(3, 6), slice(6, 7)]
    for rows in groups:
        for cols in groups:
            sub = np.abs(ref[:, rows, cols]).max(axis=(1, 2))
            err = np.abs(got[:, rows, cols] - ref[:, rows, cols]).max(axis=(1, 2))
            assert np.all(err <= relative * sub + floor * scale)


def test_pair_mobility_kernel_routes_pairs_with_near_nodes_to_numpy_when_asked():
    from tfibre import kernels

    xa, pa, xb, pb = _random_far_pairs(50, seed=3, lo=1.0, hi=1.5)
    _, status = kernels.far_pair_mobility_blocks(xa, pa, xb, pb, np.full(50, 6))
    assert np.all(status == 1)                               # some node is nearer than 4 h to beta's centre
    ref = hydro.pair_mobility(xa, pa, xb, pb, 6)
    assert np.array_equal(hydro.pair_mobility_kernel(xa, pa, xb, pb, 6, near=False), ref)


@pytest.mark.parametrize("lo, hi", [(0.15, 0.6), (0.6, 1.2), (1.2, 2.6)])
def test_pair_mobility_kernel_closed_form_near_nodes_equal_numpy(lo, hi):
    """Near nodes in the kernel's closed form (m = 1, 3) against NumPy's, centres 0.15-2.6 L
    apart (segments crossing, beyond ends, nearly touching): every sub-block to 3e-12 of
    itself (each closed form is accurate to ~6e-13 near |y| = 2 L, hydro.FAR_RATIO)."""
    from tfibre import kernels

    xa, pa, xb, pb = _random_far_pairs(400, seed=11, lo=lo, hi=hi)
    _, status = kernels.far_pair_mobility_blocks(xa, pa, xb, pb, np.full(400, 10), near=True)
    assert np.all(status == 0)
    ref = hydro.pair_mobility(xa, pa, xb, pb, (10, 6), outer="simpson")
    got = hydro.pair_mobility_kernel(xa, pa, xb, pb, (10, 6))
    _assert_sub_blocks_close(got, ref, 3e-12, 1e-14)


def test_pair_mobility_kernel_hands_a_node_on_the_other_fibre_to_numpy_which_raises():
    # alpha's Simpson node s = 0 sits on beta (crossing lines through both centres)
    xa, pa = np.zeros((1, 3)), np.array([[1.0, 0.0, 0.0]])
    xb, pb = np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]])
    with pytest.raises(ValueError, match="on the segment"):
        hydro.pair_mobility_kernel(xa, pa, xb, pb, 6)


def test_importing_hydro_does_not_initialize_taichi():
    import subprocess
    import sys

    code = "import sys, tfibre.hydro; assert 'taichi' not in sys.modules, 'taichi imported'"
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("far_distance", [0.0, 2.0])
@pytest.mark.parametrize("kernel", [False, True])
def test_stresslet_columns_alone_equal_those_of_the_whole_blocks_bit_for_bit(kernel, far_distance):
    """What the stresslet block keeps, computed alone (a seventh of the kernel's output):
    the same numbers as column 6 of the whole 7 x 7 blocks, every rule included."""
    xa, pa, xb, pb = _random_far_pairs(600, seed=31, lo=0.05, hi=6.0)
    full = hydro._blocks_for_pairs(xa, pa, xb, pb, (10, 6), 1.0, "auto", kernel, far_distance)
    alone = hydro._blocks_for_pairs(xa, pa, xb, pb, (10, 6), 1.0, "auto", kernel, far_distance, first_column=6)
    assert alone.shape == (600, 7, 1) and np.array_equal(alone, full[:, :, 6:])
