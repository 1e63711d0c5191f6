"""Small-sphere asymptotics (sections 4.2, 5, 7.3) against their defining integrals and Monte Carlo."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.integrate import dblquad, quad, solve_ivp, tplquad
from scipy.optimize import brentq

from tfibre import theory


def _k_by_quadrature(x):
    """K(x) = int_x^1 (1 - t^2)^(1/2) / t dt, with t = e^u so the 1/t end is smooth."""
    return quad(lambda u: math.sqrt(-math.expm1(2 * u)), math.log(x), 0.0, epsabs=1e-14, epsrel=1e-13,
                limit=200)[0]


def _collision_average_per_depth(f, sphere_diameter, concentration=1.0):
    """n L int dOmega/(4 pi) |sin theta| int_{-a}^{a} f(|X0|, theta) dX0, straight from the geometry."""
    a = sphere_diameter / 2
    # f is even in X0, so integrate X0 over (0, a] and double; the azimuth gives 2 pi.
    value, _ = dblquad(lambda x0, th: math.sin(th) * abs(math.sin(th)) * f(x0, th),
                       0.0, math.pi, 0.0, a, epsabs=1e-13, epsrel=1e-10)
    return concentration * 2 * 2 * math.pi / (4 * math.pi) * value


def _sample_collisions(rng, size, radius):
    """Collisions met by a falling sphere: isotropic fibres weighted by cross-section |sin theta|."""
    out = []
    while sum(len(c[0]) for c in out) < size:
        p = rng.standard_normal((2 * size, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        sin_theta = np.hypot(p[:, 0], p[:, 1])
        keep = rng.random(2 * size) < sin_theta
        p = p[keep]
        theta = np.arccos(np.clip(p[:, 2], -1, 1))
        psi = np.arctan2(p[:, 1], p[:, 0])              # azimuth of the fibre's horizontal projection
        offset = radius * (1.0 - rng.random(len(p)))    # uniform on (0, a]
        side = rng.choice([-1.0, 1.0], len(p))
        out.append((theta, offset, psi, side))
    theta, offset, psi, side = (np.concatenate(c)[:size] for c in zip(*out))
    return theta, offset, psi, side


# --- K(x), eq. (4.3) -------------------------------------------------------------------------------

@pytest.mark.parametrize("x", [1e-12, 1e-6, 0.01, 0.2, 0.5, 0.8, 0.86, 0.87, 0.99, 1 - 1e-9, 1.0])
def test_bypass_integral_closed_form_matches_its_defining_integral(x):
    assert theory.bypass_integral(x) == pytest.approx(_k_by_quadrature(x), rel=1e-11, abs=1e-16)


@settings(max_examples=60, deadline=None)
@given(st.floats(min_value=1e-15, max_value=1.0))
def test_bypass_integral_matches_quadrature_for_any_x_in_unit_interval(x):
    assert theory.bypass_integral(x) == pytest.approx(_k_by_quadrature(x), rel=1e-10, abs=1e-16)


def test_bypass_integral_vanishes_at_one_and_grows_like_minus_log_x():
    assert theory.bypass_integral(1.0) == 0.0
    # K(x) = -log x + log 2 - 1 + O(x^2 log x)
    for x in [1e-3, 1e-5, 1e-8, 1e-100]:
        assert theory.bypass_integral(x) + math.log(x) == pytest.approx(math.log(2) - 1, abs=10 * x + 1e-14)
    assert theory.bypass_integral(1e-100) / -math.log(1e-100) == pytest.approx(1, abs=2e-3)
    # near x = 1: K = s^3/3 + ..., s = (1 - x^2)^(1/2)
    x = 1 - 1e-10
    s = math.sqrt((1 - x) * (1 + x))
    assert theory.bypass_integral(x) == pytest.approx(s**3 / 3, rel=1e-9)


def test_bypass_integral_is_vectorized_float64_positive_and_decreasing():
    x = np.linspace(1e-6, 1, 2001)
    k = theory.bypass_integral(x)
    assert isinstance(k, np.ndarray) and k.dtype == np.float64 and k.shape == x.shape
    assert np.all(np.diff(k) < 0) and np.all(k[:-1] > 0)
    assert isinstance(theory.bypass_integral(0.5), float)
    assert theory.bypass_integral([[0.5, 1.0]]).shape == (1, 2)


def test_printed_closed_form_of_eq_4_3_is_the_integral_plus_twice_s():
    """Erratum: the paper prints (1-x^2)^(1/2) + log x - log(1-(1-x^2)^(1/2)); the sign of s is wrong."""
    for x in [0.05, 0.3, 0.7]:
        s = math.sqrt(1 - x * x)
        printed = s + math.log(x) - math.log(1 - s)
        assert printed - _k_by_quadrature(x) == pytest.approx(2 * s, rel=1e-9)
        assert theory.bypass_integral(x) == pytest.approx(printed - 2 * s, rel=1e-11)


def test_moments_of_bypass_integral_have_closed_forms():
    tight = dict(limit=200, epsabs=1e-14, epsrel=1e-13)
    assert quad(theory.bypass_integral, 0, 1, **tight)[0] == pytest.approx(math.pi / 4, rel=1e-10)
    assert theory.BYPASS_INTEGRAL_MEAN == pytest.approx(math.pi / 4)
    square = quad(lambda x: theory.bypass_integral(x) ** 2, 0, 1, **tight)[0]
    assert square == pytest.approx(theory.BYPASS_INTEGRAL_SQUARE_MEAN, rel=1e-10)
    # Catalan's constant from its defining integral int_0^1 artan(t)/t dt
    assert quad(lambda t: math.atan(t) / t, 0, 1)[0] == pytest.approx(theory.CATALAN, rel=1e-14)


# --- one collision, eqs (4.1), (4.2) and section 5 ----------------------------------------------

def _slide_round_fibre(offset, theta, radius):
    """Integrate the sphere's constrained motion round a fixed fibre (axis z; gravity (0, -sin, cos)).

    The centre moves with the projection of gravity that keeps it at distance a from the axis
    while it presses on the fibre (the normal force balances the normal component of W),
    until the contact normal turns horizontal (y = 0) and the sphere leaves.
    """
    g = np.array([0.0, -math.sin(theta), math.cos(theta)])

    def velocity(_t, q):
        normal = np.array([q[0], q[1], 0.0]) / math.hypot(q[0], q[1])
        return g - min(g @ normal, 0.0) * normal

    leaves = lambda _t, q: q[1]
    leaves.terminal, leaves.direction = True, -1
    start = np.array([offset, math.sqrt(radius**2 - offset**2), 0.0])
    sol = solve_ivp(velocity, (0, 100.0), start, events=leaves, rtol=1e-11, atol=1e-13, max_step=radius / 20)
    t_exit, end = sol.t_events[0][0], sol.y_events[0][0]
    move = end - start
    down = np.array([0.0, -math.sin(theta), math.cos(theta)])
    along = np.array([0.0, math.cos(theta), math.sin(theta)])       # horizontal, in the fibre's plane
    return t_exit - move @ down, move @ along, move[0]


@pytest.mark.parametrize("x0", [0.05, 0.3, 0.7, 0.95])
@pytest.mark.parametrize("theta", [0.3, 1.0, 1.5, 2.5])
def test_bypass_time_and_displacement_equal_the_integrated_sliding_motion_of_eq_4_1(x0, theta):
    sigma = 0.2
    a = sigma / 2
    extra_time, along, across = _slide_round_fibre(x0 * a, theta, a)
    assert theory.bypass_time(x0 * a, theta, sigma) == pytest.approx(extra_time, rel=1e-6, abs=1e-12)
    d1, d2 = theory.bypass_displacement(x0 * a, theta, sigma)
    assert d1 == pytest.approx(along, rel=1e-6, abs=1e-12)
    assert d2 == pytest.approx(across, rel=1e-6)


def test_bypass_functions_broadcast_over_arrays():
    offsets = np.array([[0.01], [0.05], [0.1]])
    angles = np.array([0.2, 1.0, 2.0, math.pi])
    t = theory.bypass_time(offsets, angles, 0.2)
    d1, d2 = theory.bypass_displacement(offsets, angles, 0.2)
    assert t.shape == d1.shape == d2.shape == (3, 4)
    assert np.allclose(t[:, -1], 0, atol=1e-16)                      # vertical fibre: no delay
    assert np.allclose(t, 0.1 * np.sin(angles) * theory.bypass_integral(offsets / 0.1))


# --- the average over collisions, eqs (4.4)-(4.6) --------------------------------------------------

def test_orientation_and_offset_average_of_eq_4_4_gives_n_L_a2_pi_over_3():
    sigma, n = 0.3, 2.5
    a = sigma / 2
    # (1/4 pi) int dOmega n L |sin theta| int_{-a}^{a} dX0 dT(|X0|, theta); the integrand does not
    # depend on the azimuth, which gives 2 pi
    delay = _collision_average_per_depth(lambda x0, th: theory.bypass_time(x0, th, sigma), sigma, n)
    assert delay == pytest.approx(n * a**2 * math.pi / 3, rel=1e-8)
    assert theory.small_sphere_drag(n, sigma) == pytest.approx(1 + delay, rel=1e-8)
    assert theory.small_sphere_drag(n, sigma) == pytest.approx(1 + n * sigma**2 * math.pi / 12)


def test_printed_eq_4_5_triple_integral_gives_the_same_delay():
    """(4.5) as printed, 2 n L a int sin^3 int_0^a dX int_X^a dX' (1 - (X'/a)^2)^(1/2) / X', by tplquad."""
    sigma, n = 0.3, 2.5
    a = sigma / 2
    inner, _ = dblquad(lambda xp, x: math.sqrt(1 - (xp / a) ** 2) / xp, 0, a, lambda x: x, a,
                       epsabs=1e-13, epsrel=1e-10)
    angular = quad(lambda th: math.sin(th) ** 3, 0, math.pi / 2)[0]
    triple, _ = tplquad(lambda xp, x, th: math.sin(th) ** 3 * math.sqrt(1 - (xp / a) ** 2) / xp,
                        0, math.pi / 2, 0, a, lambda th, x: x, a, epsabs=1e-12, epsrel=1e-8)
    assert triple == pytest.approx(angular * inner, rel=1e-7)
    assert 2 * n * a * triple == pytest.approx(theory.small_sphere_drag(n, sigma) - 1, rel=1e-7)


def test_collision_rate_is_the_cross_section_averaged_over_isotropic_orientations():
    sigma = 0.3
    rate = _collision_average_per_depth(lambda x0, th: 1.0, sigma, concentration=2.0)
    assert theory.small_sphere_collision_rate(2.0, sigma) == pytest.approx(rate, rel=1e-10)


def test_random_fibres_hit_by_a_falling_sphere_reproduce_collision_rate_and_mean_delay():
    """Brute-force geometry: isotropic fibres with uniform centres, the sphere's vertical path x = y = 0."""
    rng = np.random.default_rng(20240611)
    sigma, count = 0.04, 400_000
    a = sigma / 2
    half = 0.5 + a                                 # farther centres cannot reach the path
    centre = rng.uniform(-half, half, (count, 2))
    p = rng.standard_normal((count, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    rho = np.hypot(p[:, 0], p[:, 1])                                   # sin theta
    offset = np.abs(centre[:, 0] * p[:, 1] - centre[:, 1] * p[:, 0]) / rho
    foot = -(centre[:, 0] * p[:, 0] + centre[:, 1] * p[:, 1]) / rho**2  # nearest point on the fibre
    hit = (offset <= a) & (np.abs(foot) <= 0.5)                        # side hits (ends are O(a/L))
    per_n = (2 * half) ** 2 / count                                    # 1/n per unit depth
    rate = hit.sum() * per_n
    expected_rate = theory.small_sphere_collision_rate(1.0, sigma)
    assert abs(rate - expected_rate) < 4 * math.sqrt(hit.sum()) * per_n
    delays = theory.bypass_time(offset[hit], np.arccos(p[hit, 2]), sigma)
    delay = delays.sum() * per_n
    assert abs(delay - (theory.small_sphere_drag(1.0, sigma) - 1)) < 4 * math.sqrt((delays**2).sum()) * per_n


# --- diffusivities, eqs (5.1)-(5.5) -----------------------------------------------------------------

def test_diffusivities_match_numerical_averages_of_squared_displacements_per_collision():
    sigma, n, speed = 0.25, 3.0, 0.8

    def horizontal(x0, th):
        d1, d2 = theory.bypass_displacement(x0, th, sigma)
        return d1 * d1 + d2 * d2

    mean_square_h = _collision_average_per_depth(horizontal, sigma, n)
    mean_square_v = _collision_average_per_depth(lambda x0, th: theory.bypass_time(x0, th, sigma) ** 2, sigma, n)
    d_h, d_v = theory.small_sphere_diffusivities(n, sigma, speed)
    # <r^2> = 4 D_h t with depth U_s t; Var z(t) = U_s^3 Var T(depth) = 2 D_v t
    assert d_h == pytest.approx(speed * mean_square_h / 4, rel=1e-8)
    assert d_v == pytest.approx(speed**3 * mean_square_v / 2, rel=1e-8)


def test_diffusivity_coefficients_reproduce_the_papers_numbers():
    assert theory.HORIZONTAL_DIFFUSIVITY_COEFFICIENT == pytest.approx(0.03475, abs=5e-6)
    assert theory.VERTICAL_DIFFUSIVITY_COEFFICIENT == pytest.approx(0.1103, abs=5e-5)
    # section 5, sigma = 0.2 L at leading order (U_s = U0): 0.0014 and 0.0044 n L^3 U_s sigma
    d_h, d_v = theory.small_sphere_diffusivities(1.0, 0.2, 1.0)
    assert d_h / 0.2 == pytest.approx(0.0014, abs=5e-5)
    assert d_v / 0.2 == pytest.approx(0.0044, abs=5e-5)
    assert theory.small_sphere_diffusivities(0.0, 0.2, 1.0) == (0.0, 0.0)


def test_sampled_collisions_have_the_closed_form_mean_delay_and_mean_square_displacements():
    rng = np.random.default_rng(5)
    sigma, size = 0.2, 200_000
    theta, offset, _psi, _side = _sample_collisions(rng, size, sigma / 2)
    rate = theory.small_sphere_collision_rate(1.0, sigma)
    delay = theory.bypass_time(offset, theta, sigma)
    d1, d2 = theory.bypass_displacement(offset, theta, sigma)
    d_h, d_v = theory.small_sphere_diffusivities(1.0, sigma, 1.0)
    for sample, expected in [(delay, theory.small_sphere_drag(1.0, sigma) - 1),
                             (delay**2, 2 * d_v), (d1**2 + d2**2, 4 * d_h)]:
        mean, error = rate * sample.mean(), rate * sample.std(ddof=1) / math.sqrt(size)
        assert abs(mean - expected) < 4 * error


def test_random_walk_of_independent_collisions_gives_both_diffusivities_at_fixed_time():
    """Monte Carlo of the process behind (5.2), (5.3): Poisson collisions along the depth, each a pause dT
    and a horizontal jump. At fixed time the vertical variance grows as U_s^3 (not U_s) times the
    time-of-flight variance per depth."""
    rng = np.random.default_rng(11)
    sigma, n, t_end, walks, per_walk = 0.4, 12.0, 40.0, 4000, 240
    rate = theory.small_sphere_collision_rate(n, sigma)
    depth = np.cumsum(rng.exponential(1 / rate, (walks, per_walk)), axis=1)
    assert depth[:, -1].min() > t_end                 # enough collisions drawn for every walk
    collisions = _sample_collisions(rng, walks * per_walk, sigma / 2)
    theta, offset, psi, side = (c.reshape(walks, per_walk) for c in collisions)
    pause = theory.bypass_time(offset, theta, sigma)
    along, across = theory.bypass_displacement(offset, theta, sigma)
    jump = np.stack([along * np.cos(psi) - side * across * np.sin(psi),
                     along * np.sin(psi) + side * across * np.cos(psi)], axis=-1)
    paused = np.cumsum(pause, axis=1)
    rows = np.arange(walks)
    done = (depth + paused <= t_end).sum(axis=1)                      # pauses finished by t_end
    paused_done = np.where(done > 0, paused[rows, done - 1], 0.0)
    z = np.minimum(t_end - paused_done, depth[rows, done])
    arrived = (depth + paused - pause <= t_end).sum(axis=1)
    r = np.where(arrived[:, None] > 0, np.cumsum(jump, axis=1)[rows, arrived - 1], 0.0)

    speed = 1 / theory.small_sphere_drag(n, sigma)
    d_h, d_v = theory.small_sphere_diffusivities(n, sigma, speed)
    assert abs(z.mean() / t_end - speed) < 4 * z.std() / math.sqrt(walks) / t_end + 0.01 * speed
    var_z = z.var(ddof=1)
    assert abs(var_z / (2 * t_end) - d_v) < 4 * var_z * math.sqrt(2 / walks) / (2 * t_end) + 0.02 * d_v
    paper_d_v = theory.VERTICAL_DIFFUSIVITY_COEFFICIENT * n * sigma**3 * speed     # (5.5) as printed
    assert abs(var_z / (2 * t_end) - paper_d_v) > 0.5 * paper_d_v
    r2 = (r**2).sum(axis=1)
    assert abs(r2.mean() / (4 * t_end) - d_h) < 4 * r2.std() / math.sqrt(walks) / (4 * t_end) + 0.02 * d_h


# --- monolayer, eqs (7.4), (7.5) --------------------------------------------------------------------

@pytest.mark.parametrize("theta", [0.0, 0.4, 1.2, 1.5])
def test_monolayer_bypass_time_is_roll_time_minus_free_fall_time(theta):
    down_fibre = np.array([math.sin(theta), -math.cos(theta)])        # unit vector down the fibre
    gravity = np.array([0.0, -1.0])
    slide = (gravity @ down_fibre) * down_fibre                         # normal part balanced by contact
    s = 0.7
    roll_time = s / np.linalg.norm(slide)
    free_fall = s * (-down_fibre[1]) / 1.0
    assert theory.monolayer_bypass_time(s, theta) == pytest.approx(roll_time - free_fall, abs=1e-15)


@pytest.mark.parametrize("cutoff", [0.02, 0.3, 1.0, math.pi / 2])
def test_monolayer_delay_matches_its_integral_over_orientation_and_contact_point(cutoff):
    n = 2.0
    # rate per depth n sin(theta) ds (2/pi) dtheta, theta in [0, pi/2 - cutoff], s in [0, 1]
    value, _ = dblquad(lambda s, th: 2 / math.pi * n * math.sin(th) * theory.monolayer_bypass_time(s, th),
                       0, math.pi / 2 - cutoff, 0, 1, epsabs=1e-12, epsrel=1e-10)
    assert theory.monolayer_delay(n, cutoff) == pytest.approx(value, rel=1e-8, abs=1e-14)


def test_monolayer_delay_diverges_logarithmically_and_printed_eq_7_4_differs_by_a_constant():
    n = 1.5
    for eps in [1e-3, 1e-5]:
        leading = n / math.pi * math.log(1 / eps)
        assert theory.monolayer_delay(n, eps) - leading == pytest.approx(-n / (2 * math.pi), abs=eps)
        printed = n / math.pi * quad(math.tan, 0, math.pi / 2 - eps, limit=200)[0]   # (7.4) as printed
        assert printed - theory.monolayer_delay(n, eps) == pytest.approx(n / (2 * math.pi), abs=eps)


def test_monolayer_drag_is_the_leading_logarithm():
    assert theory.monolayer_drag(2.0, 0.4) == pytest.approx(1 + 2 / math.pi * math.log(2.5))
    sigma = np.array([1e-2, 1e-4, 1e-6])
    gap = theory.monolayer_drag(1.0, sigma) - 1 - theory.monolayer_delay(1.0, sigma)
    assert np.allclose(gap, 1 / (2 * math.pi), atol=1e-3)            # an O(1) constant, not a log


def test_random_monolayer_fibres_crossed_by_the_path_reproduce_the_delay():
    rng = np.random.default_rng(3)
    count, cutoff = 400_000, 0.2
    xc = rng.uniform(-0.5, 0.5, count)                                 # strip of width 1 L
    theta = rng.uniform(0, math.pi, count)                             # fibre direction (sin, cos) in (x, z)
    hit = np.abs(xc) <= 0.5 * np.sin(theta)
    u = -xc[hit] / np.sin(theta[hit])                                 # arc length of the crossing from the centre
    s = np.where(np.cos(theta[hit]) > 0, u + 0.5, 0.5 - u)             # down the fibre to its lower end
    tilt = np.minimum(theta[hit], math.pi - theta[hit])
    keep = tilt <= math.pi / 2 - cutoff
    delays = theory.monolayer_bypass_time(s[keep], tilt[keep])
    per_n = 1.0 / count
    assert abs(delays.sum() * per_n - theory.monolayer_delay(1.0, cutoff)) < 4 * math.sqrt((delays**2).sum()) * per_n
    assert abs(hit.sum() * per_n - 2 / math.pi) < 4 * math.sqrt(hit.sum()) * per_n  # rate n L <sin> = 2 n L/pi


# --- validity ---------------------------------------------------------------------------------------

def test_small_sphere_regime_requires_thick_small_and_sparse_by_the_margin():
    assert theory.small_sphere_regime(0.6, 0.2, 20) is True
    assert theory.small_sphere_regime(0.6, 0.5, 20) is False           # sigma not << L
    assert theory.small_sphere_regime(0.6, 0.1, 20) is False           # 1/r not << sigma
    assert theory.small_sphere_regime(11.4, 0.2, 20) is False          # sigma not << (n L^3)^(-1/2)
    assert theory.small_sphere_regime(100.0, 0.01, 1000) is True
    assert theory.small_sphere_regime(0.0, 0.2, 20) is True
    assert theory.small_sphere_regime(0.6, 0.2, 20, margin=10) is False
    grid = theory.small_sphere_regime(np.array([[0.6], [11.4]]), np.array([0.05, 0.2, 0.5]), 20)
    assert grid.dtype == bool and grid.tolist() == [[False, True, False], [False, False, False]]


def test_monolayer_regime_requires_small_sphere_and_dilute_monolayer():
    assert theory.monolayer_regime(0.2, 0.2, 20) is True
    assert theory.monolayer_regime(2.0, 0.2, 20) is False
    assert theory.monolayer_regime(0.2, 0.5, 20) is False
    assert theory.monolayer_regime(0.2, 0.1, 20) is False
    assert theory.monolayer_regime([0.1, 1.0], 0.2, 50).tolist() == [True, False]


@pytest.mark.parametrize("call, name", [
    (lambda: theory.bypass_integral(0.0), "x"),
    (lambda: theory.bypass_integral(1.5), "x"),
    (lambda: theory.bypass_integral([0.5, -0.1]), "x"),
    (lambda: theory.bypass_integral(float("nan")), "x"),
    (lambda: theory.bypass_integral("half"), "x"),
    (lambda: theory.bypass_time(0.0, 1.0, 0.2), "offset"),
    (lambda: theory.bypass_time(0.2, 1.0, 0.2), "offset"),
    (lambda: theory.bypass_time(0.05, 4.0, 0.2), "angle"),
    (lambda: theory.bypass_time(0.05, 1.0, 0.0), "sphere_diameter"),
    (lambda: theory.bypass_displacement(0.05, -0.1, 0.2), "angle"),
    (lambda: theory.small_sphere_collision_rate(-1.0, 0.2), "concentration"),
    (lambda: theory.small_sphere_drag(-0.1, 0.2), "concentration"),
    (lambda: theory.small_sphere_drag(1.0, -0.2), "sphere_diameter"),
    (lambda: theory.small_sphere_drag(float("inf"), 0.2), "concentration"),
    (lambda: theory.small_sphere_diffusivities(1.0, 0.2, 0.0), "speed"),
    (lambda: theory.small_sphere_diffusivities(1.0, 0.0, 1.0), "sphere_diameter"),
    (lambda: theory.small_sphere_diffusivities(-1.0, 0.2, 1.0), "concentration"),
    (lambda: theory.small_sphere_regime(1.0, 0.2, 0.0), "aspect_ratio"),
    (lambda: theory.small_sphere_regime(1.0, 0.2, 20, margin=0.5), "margin"),
    (lambda: theory.monolayer_bypass_time(1.5, 0.3), "distance"),
    (lambda: theory.monolayer_bypass_time(0.5, math.pi / 2), "angle"),
    (lambda: theory.monolayer_delay(1.0, 0.0), "cutoff"),
    (lambda: theory.monolayer_delay(-1.0, 0.1), "concentration"),
    (lambda: theory.monolayer_drag(1.0, 1.0), "sphere_diameter"),
    (lambda: theory.monolayer_drag(-1.0, 0.5), "concentration"),
    (lambda: theory.monolayer_regime(1.0, -0.2, 20), "sphere_diameter"),
])
def test_invalid_inputs_raise_value_error_naming_the_parameter(call, name):
    with pytest.raises(ValueError, match=rf"^{name} must be"):
        call()


def test_pinned_fibre_slide_time_matches_integrating_the_sliding_motion():
    """d theta/dt = U0 sin(theta)/R from theta0 until the normal force vanishes at pi/2."""
    from scipy.integrate import solve_ivp

    for sigma, theta0 in ((0.5, math.radians(30.0)), (0.1, 0.05), (2.0, 1.2)):
        radius = sigma / 2
        reach = lambda t, y: y[0] - math.pi / 2
        reach.terminal = True
        solution = solve_ivp(lambda t, y: [math.sin(y[0]) / radius], (0, 100), [theta0], events=reach,
                             rtol=1e-12, atol=1e-14)
        assert theory.pinned_fibre_slide_time(sigma, theta0) == pytest.approx(solution.t_events[0][0], rel=1e-9)
    with pytest.raises(ValueError, match="angle"):
        theory.pinned_fibre_slide_time(0.5, 2.0)


# --- Coulomb friction at a pinned fibre (section 6, (6.1)-(6.4)) ---------------------------------
# An independent model: the full 3-D force and torque balance of a torque-free sphere touching a
# pinned line, the contact's state chosen by cases at every instant (stick if the sticking force
# lies in the cone (6.3), else slide with the friction along the resulting slip (6.4), else leave),
# integrated in space with solve_ivp. Nothing below uses the planar reduction of tfibre.theory.

def _tangent_basis(n):
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1)
    return t1, np.cross(n, t1)


def _pinned_line_contact(centre, origin, axis, sigma, chi):
    """(regime, F, U, omega, slip, n) of a sphere [centre] touching the pinned line origin + s axis."""
    a = sigma / 2
    offset = centre - origin
    n = offset - offset.dot(axis) * axis
    n /= np.linalg.norm(n)
    weight = np.array([0.0, 0.0, -3 * math.pi * sigma])
    arm = -a * n                                           # contact point from the centre

    def motion(force):
        u = (weight + force) / (3 * math.pi * sigma)
        w = np.cross(arm, force) / (math.pi * sigma**3)    # torque-free in the fluid
        return u, w, u + np.cross(w, arm)                  # slip against the pinned fibre

    free_slip = motion(np.zeros(3))[2]
    slip_matrix = np.column_stack([motion(e)[2] - free_slip for e in np.eye(3)])
    force = np.linalg.solve(slip_matrix, -free_slip)        # sticking (6.2): no relative motion
    normal = force.dot(n)
    if normal >= 0 and np.linalg.norm(force - normal * n) <= chi * normal * (1 + 1e-12):   # (6.3)
        return ("sticking", force, *motion(force), n)
    t1, t2 = _tangent_basis(n)

    def sliding(psi):                                       # (6.4): F = N (n - chi u)
        direction = math.cos(psi) * t1 + math.sin(psi) * t2
        per_normal = slip_matrix @ (n - chi * direction)
        size = -free_slip.dot(n) / per_normal.dot(n)         # the contact stays closed
        return size, direction, free_slip + size * per_normal

    def across(psi):
        _, direction, slip = sliding(psi)
        return slip.dot(np.cross(n, direction))

    grid = np.linspace(0.0, 2 * math.pi, 25)
    values = [across(p) for p in grid]
    for lo, hi, f_lo, f_hi in zip(grid[:-1], grid[1:], values[:-1], values[1:]):
        if f_lo * f_hi > 0:
            continue
        psi = brentq(across, lo, hi, xtol=1e-15, rtol=1e-15) if f_lo * f_hi < 0 else (lo if f_lo == 0 else hi)
        size, direction, slip = sliding(psi)
        if slip.dot(direction) > 0 and size >= 0:            # friction opposes the slip
            force = size * (n - chi * direction)
            return ("sliding", force, *motion(force), n)
    return ("free", np.zeros(3), *motion(np.zeros(3)), n)


def _inclined_fibre(beta, azimuth=0.7):
    downhill = np.array([math.cos(beta) * math.cos(azimuth), math.cos(beta) * math.sin(azimuth), -math.sin(beta)])
    up = np.array([0.0, 0.0, 1.0]) - (-math.sin(beta)) * downhill
    return downhill, up / np.linalg.norm(up)


def _check_balance(sigma, state):
    """W.U = 3 pi sigma |U|^2 + pi sigma^3 |omega|^2 - F.slip; returns the frictional part -F.slip."""
    _, force, u, w, slip, _ = state
    weight = np.array([0.0, 0.0, -3 * math.pi * sigma])
    friction_power = -force.dot(slip)
    assert weight.dot(u) == pytest.approx(3 * math.pi * sigma * u.dot(u) + math.pi * sigma**3 * w.dot(w)
                                          + friction_power, rel=1e-11, abs=1e-13)
    assert friction_power >= -1e-12
    return friction_power


@pytest.mark.parametrize("sigma, beta, chi", [
    (0.5, 0.3, 0.0), (0.5, 0.3, 0.1), (0.5, 0.3, 0.4), (0.1, 1.2, 0.5), (2.0, 1.2, 3.0),
    (0.05, 0.9, 0.2), (1.0, 1e-3, 0.0), (1.0, 0.0, 0.3),
])
def test_inclined_fibre_motion_matches_the_3d_force_and_torque_balance(sigma, beta, chi):
    downhill, up = _inclined_fibre(beta)
    origin = np.array([0.3, -1.1, 2.0])
    state = _pinned_line_contact(origin + sigma / 2 * up, origin, downhill, sigma, chi)
    regime, force, u, w, slip, n = state
    axis = np.cross(n, downhill)
    got = theory.inclined_fibre_motion(sigma, beta, chi)
    assert got.regime == ("sticking" if beta == 0 else regime)     # at rest both are the same state
    assert np.allclose(u, got.speed * downhill, rtol=0, atol=1e-12)
    assert np.allclose(w, got.angular_velocity * axis, rtol=0, atol=1e-12 / sigma)
    assert got.normal_force == pytest.approx(force.dot(n), rel=1e-11)
    assert got.tangential_force == pytest.approx(force.dot(downhill), rel=1e-10, abs=1e-12)
    assert abs(force.dot(axis)) < 1e-12
    assert got.slip_speed == pytest.approx(slip.dot(downhill), rel=1e-10, abs=1e-12)
    assert abs(got.tangential_force) <= chi * got.normal_force * (1 + 1e-12) or got.regime == "sliding"
    friction_power = _check_balance(sigma, state)
    assert theory.friction_dissipation_rate(sigma, beta, chi) == pytest.approx(friction_power, rel=1e-10, abs=1e-12)
    weight_power, translation, rotation, friction = theory.pinned_contact_power(sigma, beta, chi)
    assert weight_power == pytest.approx(translation + rotation + friction, rel=1e-13, abs=1e-15)
    assert friction == pytest.approx(friction_power, rel=1e-10, abs=1e-12)


def test_inclined_fibre_steady_motion_integrated_in_space_rolls_or_slides_at_the_predicted_speed():
    """Integrate the centre and a body-fixed marker (first at the contact point) for a while."""
    for sigma, beta, chi in ((0.5, 0.4, 0.4), (0.5, 0.4, 0.1), (0.2, 1.0, 0.9)):
        downhill, up = _inclined_fibre(beta, azimuth=-2.0)
        origin = np.zeros(3)
        start = sigma / 2 * up

        def rhs(t, y):
            _, _, u, w, _, _ = _pinned_line_contact(y[:3], origin, downhill, sigma, chi)
            return np.concatenate([u, np.cross(w, y[3:])])

        duration = 2.0
        solution = solve_ivp(rhs, (0, duration), np.concatenate([start, -start]), method="DOP853",
                             rtol=1e-12, atol=1e-13)
        got = theory.inclined_fibre_motion(sigma, beta, chi)
        end = solution.y[:3, -1]
        assert np.allclose(end, start + got.speed * duration * downhill, rtol=0, atol=1e-10)
        marker = solution.y[3:, -1]
        turned = math.atan2(np.cross(-start, marker).dot(np.cross(up, downhill)), (-start).dot(marker))
        expected = got.angular_velocity * duration
        assert turned == pytest.approx(math.remainder(expected, 2 * math.pi), rel=1e-9, abs=1e-10)
        if got.regime == "sticking":                     # rolling without slip: V = omega a
            assert got.speed == pytest.approx(got.angular_velocity * sigma / 2, rel=1e-14)


def test_inclined_fibre_regime_boundary_and_frictionless_limit():
    for beta in (0.05, 0.4, 1.0, 1.5):
        critical = theory.sticking_friction_threshold(beta)
        assert critical == pytest.approx(4 / 7 * math.tan(beta), rel=1e-15)
        assert theory.sticking_angle_limit(critical) == pytest.approx(beta, rel=1e-14)
        downhill, up = _inclined_fibre(beta)
        for factor, regime in ((1 - 1e-6, "sliding"), (1 + 1e-6, "sticking")):
            chi = critical * factor
            got = theory.inclined_fibre_motion(0.5, beta, chi)
            assert got.regime == regime
            assert _pinned_line_contact(0.25 * up, np.zeros(3), downhill, 0.5, chi)[0] == regime
            # V is continuous across the boundary: (3/7) sin(beta) either side
            assert got.speed == pytest.approx(3 / 7 * math.sin(beta), rel=2e-6)
        exact = theory.inclined_fibre_motion(0.5, beta, critical)
        assert exact.slip_speed == pytest.approx(0.0, abs=1e-14)
        assert abs(exact.tangential_force) == pytest.approx(critical * exact.normal_force, rel=1e-13)
        frictionless = theory.inclined_fibre_motion(0.5, beta, 0.0)
        assert frictionless.regime == "sliding" and frictionless.speed == math.sin(beta)
        assert frictionless.angular_velocity == 0.0 and frictionless.tangential_force == 0.0
        assert theory.inclined_fibre_motion(0.5, beta, 1e-9).speed == pytest.approx(math.sin(beta), abs=2e-9)
    # the rolling speed (3/7) sin(beta) is independent of the sphere's size
    speeds = theory.inclined_fibre_motion(np.array([0.01, 0.5, 30.0]), 0.5, 10.0).speed
    assert np.allclose(speeds, 3 / 7 * math.sin(0.5), rtol=1e-15, atol=0)


def test_sticking_states_stay_inside_the_friction_cone_and_speed_is_the_larger_branch():
    beta, chi = np.meshgrid(np.linspace(0, 1.55, 60), np.linspace(0, 3, 61))
    got = theory.inclined_fibre_motion(0.3, beta, chi)
    sticking = got.regime == "sticking"
    assert sticking.any() and (~sticking).any()
    assert np.all(np.abs(got.tangential_force[sticking]) <= chi[sticking] * got.normal_force[sticking]
                  * (1 + 1e-13))
    assert np.all(got.slip_speed[sticking] == 0) and np.all(got.slip_speed[~sticking] > 0)
    assert np.all(np.abs(got.tangential_force[~sticking]) == pytest.approx(
        chi[~sticking] * got.normal_force[~sticking], rel=1e-14))
    assert np.allclose(got.speed, np.maximum(3 / 7 * np.sin(beta), np.sin(beta) - chi * np.cos(beta)),
                       rtol=1e-15, atol=1e-16)
    weight_power, translation, rotation, friction = theory.pinned_contact_power(0.3, beta, chi)
    assert np.all(friction >= 0) and np.all(friction[sticking] == 0)
    assert np.allclose(weight_power, translation + rotation + friction, rtol=1e-13, atol=1e-15)


def _round_fibre_by_integration(sigma, theta0, chi, azimuth=0.4):
    """Drop a sphere theta0 off the top of a pinned horizontal line and integrate until it leaves."""
    axis = np.array([math.cos(azimuth), math.sin(azimuth), 0.0])
    side = np.cross([0.0, 0.0, 1.0], axis)
    origin = np.array([0.2, 0.1, -0.3])
    start = origin + sigma / 2 * (math.cos(theta0) * np.array([0.0, 0.0, 1.0]) + math.sin(theta0) * side)
    regimes = []

    def rhs(t, y):
        state = _pinned_line_contact(y[:3], origin, axis, sigma, chi)
        regimes.append((math.atan2((y[:3] - origin).dot(side), y[2] - origin[2]), state[0]))
        return np.concatenate([state[2], np.cross(state[3], y[3:])])

    level = lambda t, y: y[2] - origin[2]
    level.terminal = True
    solution = solve_ivp(rhs, (0, 100 * sigma), np.concatenate([start, origin - start]), method="DOP853",
                         events=level, rtol=1e-12, atol=1e-14, dense_output=True)
    return solution, origin, side, regimes


@pytest.mark.parametrize("sigma, theta0, chi", [
    (0.5, math.radians(30.0), 0.0), (0.5, math.radians(30.0), 0.1), (0.5, math.radians(30.0), 0.4),
    (0.1, 0.05, 0.3), (2.0, 1.2, 0.4), (0.5, 0.2, 5.0),
])
def test_pinned_fibre_time_with_friction_matches_the_3d_integration(sigma, theta0, chi):
    solution, origin, side, regimes = _round_fibre_by_integration(sigma, theta0, chi)
    leave = solution.t_events[0][0]
    assert theory.pinned_fibre_slide_time_with_friction(sigma, theta0, chi) == pytest.approx(leave, rel=1e-8)
    onset = theory.sticking_angle_limit(chi)
    for theta, regime in regimes:                         # sticking exactly below atan(7 chi / 4)
        if abs(theta - onset) > 1e-9 and 0 < theta < math.pi / 2 - 1e-9:
            assert regime == ("sticking" if theta < onset else "sliding")
    times = np.linspace(0, leave, 9)
    centre = solution.sol(times)[:3].T - origin
    theta = np.arctan2(centre @ side, centre[:, 2])
    assert np.allclose(theory.pinned_fibre_angle_with_friction(sigma, theta0, chi, times), theta,
                       rtol=0, atol=1e-8)
    for t in times[:-1]:                                   # energy balance along the way
        y = solution.sol(t)
        state = _pinned_line_contact(y[:3], origin, np.cross(side, [0.0, 0.0, 1.0]), sigma, chi)
        angle = math.atan2((y[:3] - origin).dot(side), y[2] - origin[2])
        assert theory.friction_dissipation_rate(sigma, angle, chi) == pytest.approx(
            _check_balance(sigma, state), rel=1e-7, abs=1e-10)
        if state[0] == "sticking":                         # it pivots: the contact marker stays put
            assert np.linalg.norm(y[:3] + y[3:] - origin) < 1e-9


def test_pinned_fibre_time_with_friction_limits_and_no_sticking_for_ever():
    for sigma, theta0 in ((0.5, math.radians(30.0)), (0.1, 0.05), (2.0, 1.2), (0.5, 1e-6)):
        frictionless = theory.pinned_fibre_slide_time(sigma, theta0)
        assert theory.pinned_fibre_slide_time_with_friction(sigma, theta0, 0.0) == frictionless
        # dT/dchi = a (1/sin(theta0) - 1) at chi = 0: continuous, steep only for a sphere nearly on top
        assert theory.pinned_fibre_slide_time_with_friction(sigma, theta0, 1e-10) == pytest.approx(
            frictionless + 1e-10 * sigma / 2 * (1 / math.sin(theta0) - 1), rel=1e-9)
        times = theory.pinned_fibre_slide_time_with_friction(sigma, theta0, np.array([0, 0.1, 0.4, 1, 10, 1e4]))
        assert np.all(np.diff(times) > 0) and np.all(np.isfinite(times))
        # rolling all the way round: 7/3 of the frictionless time, never infinite
        assert times[-1] < 7 / 3 * frictionless
        assert times[-1] == pytest.approx(7 / 3 * frictionless, rel=1e-3)
    # regime boundary: started just below atan(7 chi/4) it sticks first, just above it only slides
    chi = 0.4
    onset = theory.sticking_angle_limit(chi)
    below, above = (theory.pinned_fibre_slide_time_with_friction(0.5, onset * f, chi) for f in (1 - 1e-7, 1 + 1e-7))
    slope = 0.25 / (math.sin(onset) - chi * math.cos(onset))    # -dT/dtheta0 = a / V(theta_c)
    assert (below - above) / (2e-7 * onset) == pytest.approx(slope, rel=1e-5)
    assert theory.pinned_fibre_angle_with_friction(0.5, 0.3, chi, [0.0, 1e3]).tolist() == [0.3, math.pi / 2]
    # only theta0 -> 0 (resting on top) takes for ever: like (7 a/3) ln(1/theta0)
    small = theory.pinned_fibre_slide_time_with_friction(0.5, np.array([1e-4, 1e-8]), chi)
    assert small[1] - small[0] == pytest.approx(7 / 12 * math.log(1e4), rel=1e-6)
    for call, name in ((lambda: theory.inclined_fibre_motion(0.5, math.pi / 2, 0.1), "angle"),
                       (lambda: theory.inclined_fibre_motion(0.5, 0.3, -0.1), "friction"),
                       (lambda: theory.pinned_fibre_slide_time_with_friction(0.5, 0.0, 0.1), "angle"),
                       (lambda: theory.pinned_fibre_angle_with_friction(0.5, 0.3, 0.1, -1.0), "time"),
                       (lambda: theory.friction_dissipation_rate(0.0, 0.3, 0.1), "sphere_diameter")):
        with pytest.raises(ValueError, match=rf"^{name} must be"):
            call()


# --- monolayer: (7.4) cut off by the free fibre's turning (monolayer_free_drag) --------------------

@pytest.mark.parametrize("position, tilt", [(0.1, 0.3), (-0.3, 0.1), (0.0, 1e-4), (-0.2, -0.5),
                                            (-0.49, 0.01), (0.5, 0.0), (0.3, -2.0)])
def test_monolayer_turn_exit_time_solves_the_sliding_and_turning_equations(position, tilt):
    def leaves(t, y):
        return abs(y[0]) - 0.5
    leaves.terminal = True
    # ds/dtau = e, de/dtau = s; start just inside so that an end start is not counted at once
    start = 1e-9 if abs(position) == 0.5 else 0.0
    y0 = [position + start * tilt, tilt + start * position]
    run = solve_ivp(lambda t, y: [y[1], y[0]], (start, 100.0), y0, events=leaves, rtol=1e-12, atol=1e-14)
    assert theory.monolayer_turn_exit_time(position, tilt) == pytest.approx(run.t[-1], rel=1e-8, abs=2e-9)


@pytest.mark.filterwarnings("ignore::scipy.integrate.IntegrationWarning")   # one tilt near 1e-3: the total is held to 1e-8 below
def test_the_turning_fibres_inner_integral_exceeds_log_e_by_three_halves_plus_log_two():
    # c = lim int_{-E}^{E} dE0 int ds0 tau_exit - log E; tau_exit(-s0, -E0) = tau_exit(s0, E0)
    def over_positions(tilt):
        edges = [-0.5, -tilt, 0.5] if tilt < 0.5 else [-0.5, 0.5]      # a log singularity at s0 = -E0
        return sum(quad(lambda s: theory.monolayer_turn_exit_time(s, tilt), a, b, limit=200,
                        epsabs=1e-12, epsrel=1e-10)[0] for a, b in zip(edges, edges[1:]))
    span = 200.0
    inner = 2 * quad(over_positions, 0.0, span, points=[0.5], limit=500, epsabs=1e-11, epsrel=1e-11)[0]
    assert inner - math.log(span) == pytest.approx(theory.MONOLAYER_TURN_CONSTANT, abs=1e-8)
    assert theory.MONOLAYER_TURN_CONSTANT == pytest.approx(1.5 + math.log(2), abs=1e-15)


def test_the_turn_exit_time_matches_the_pinned_fibres_slide_far_from_horizontal():
    # E0 >> 1: tau_exit -> (1/2 - s0)/E0, the inner limit of the pinned delay s/cos(theta) (7.4)
    for position in [-0.4, 0.0, 0.3]:
        tilt = 1e4
        assert theory.monolayer_turn_exit_time(position, tilt) * tilt == pytest.approx(0.5 - position, rel=1e-3)


def test_monolayer_free_drag_has_half_the_printed_logarithm_and_its_turn_rate():
    r = 100.0
    beta = theory.monolayer_turn_rate(0.01, r)
    assert beta == pytest.approx(9 * 0.01 * math.log(200))
    n = 0.5
    expected = 1 + n / (2 * math.pi) * (math.log(4 / beta) + 2)
    assert theory.monolayer_free_drag(n, 0.01, r) == pytest.approx(expected, rel=1e-14)
    sigma = np.array([1e-3, 1e-5])
    slope = np.diff(theory.monolayer_free_drag(1.0, sigma, r)) / np.diff(np.log(1 / sigma))
    printed = np.diff(theory.monolayer_drag(1.0, sigma)) / np.diff(np.log(1 / sigma))
    assert slope[0] == pytest.approx(1 / (2 * math.pi)) and printed[0] == pytest.approx(2 * slope[0])
    with pytest.raises(ValueError, match="aspect_ratio"):
        theory.monolayer_turn_rate(0.1, 0.2)
