"""Lubrication between nearly aligned fibres (section 7.1): the closed forms (7.1)-(7.3)
against the lubrication integrals they come from, the wedge geometry, and the compound
fibre mobilities."""

import math

import numpy as np
import pytest
from scipy import integrate

from tfibre import lubrication as lub
from tfibre import mobility

DIAMETER = 0.05                # d = L / r at r = 20 [L]
RADIUS = 0.5 * DIAMETER


def _film(gap):
    """The film across two parallel cylinders of radius d/2 a gap b apart: h(x) = b + x^2/a."""
    return lambda x: gap + x * x / RADIUS


@pytest.mark.parametrize("gap", [1e-4, 1e-3, 1e-2 * DIAMETER, 0.3 * DIAMETER])
def test_the_sliding_force_density_is_the_couette_stress_integrated_across_the_film(gap):
    speed = 0.7
    h = _film(gap)
    value, _ = integrate.quad(lambda x: speed / h(x), -np.inf, np.inf, epsabs=0.0, epsrel=1e-12, limit=200)
    assert lub.sliding_force_density(speed, gap, DIAMETER) == pytest.approx(value, rel=1e-8)


@pytest.mark.parametrize("gap", [1e-4, 1e-2 * DIAMETER, 0.3 * DIAMETER])
def test_the_squeeze_force_density_is_reynolds_pressure_integrated_across_the_film(gap):
    approach = 0.4                                     # the gap closes at this rate: db/dt = -approach
    h = _film(gap)
    # Reynolds: d/dx (h^3 / 12 dp/dx) = db/dt with p -> 0 far away: dp/dx = 12 approach x / h^3 (x < 0
    # side mirrored), p(x) = int_x^inf 12 approach s / h(s)^3 ds; the force is int p dx (twice x > 0)
    scale = math.sqrt(gap * RADIUS)                    # the film's width

    def pressure(x):
        return integrate.quad(lambda s: 12.0 * approach * s / h(s) ** 3, x, np.inf,
                              epsabs=0.0, epsrel=1e-12, limit=200)[0]

    half = integrate.quad(pressure, 0.0, 50 * scale, epsabs=0.0, epsrel=1e-11, limit=400)[0]
    tail = integrate.quad(pressure, 50 * scale, np.inf, epsabs=0.0, epsrel=1e-10, limit=400)[0]
    force = 2.0 * (half + tail)
    # the pressure pushes the surfaces apart while the gap closes: the force that opens the gap at
    # db/dt is minus it (7.1b with db/dt = -approach)
    assert -lub.squeeze_force_density(-approach, gap, DIAMETER) == pytest.approx(force, rel=1e-8)


@pytest.mark.parametrize("overlap, eps", [(1.0, 0.5), (0.4, 2.0), (0.7, 10.0)])
def test_the_wedge_point_forces_have_the_moment_and_force_of_the_squeeze_distribution(overlap, eps):
    rate = 0.3                                          # deps/dt, turning about s = 0 at fixed lambda

    def density(s):
        gap = eps * DIAMETER * s / (2 * overlap)          # b(s) = eps d s / (2 lambda)
        return lub.squeeze_force_density(DIAMETER * s * rate / (2 * overlap), gap, DIAMETER)

    moment = integrate.quad(lambda s: s * density(s), 0.0, overlap, epsabs=0.0, epsrel=1e-12)[0]
    total = integrate.quad(density, 0.0, overlap, epsabs=0.0, epsrel=1e-12, limit=200)[0]
    f_lambda = lub.squeeze_force(eps, rate, overlap, DIAMETER)
    assert lub.squeeze_moment(eps, rate, overlap, DIAMETER) == pytest.approx(moment, rel=1e-8)
    assert f_lambda * overlap == pytest.approx(moment, rel=1e-8)      # F_lambda = moment / lambda
    assert total - f_lambda == pytest.approx(2.0 * f_lambda, rel=1e-8)  # F_0 = 2 F_lambda
    # the paper prints lambda^2 in F_lambda: that is the moment, lambda times the force
    assert 0.5 * math.pi * overlap ** 2 * DIAMETER * eps ** -1.5 * rate == pytest.approx(moment, rel=1e-12)


@pytest.mark.parametrize("overlap, eps", [(1.0, 0.5), (0.3, 3.0)])
def test_the_sliding_resistance_is_the_sliding_density_integrated_over_the_wedge(overlap, eps):
    speed = 1.3                                         # dlambda/dt

    def density(s):
        return lub.sliding_force_density(speed, eps * DIAMETER * s / (2 * overlap), DIAMETER)

    force = integrate.quad(density, 0.0, overlap, epsabs=0.0, epsrel=1e-12, limit=200)[0]
    assert lub.sliding_resistance(eps, overlap) * speed == pytest.approx(force, rel=1e-8)        # (7.3)


def test_the_gap_evolves_as_7_2_under_a_varying_force():
    overlap, eps0 = 0.6, 2.0

    def force(t):
        return 0.02 * math.sin(3.0 * t) - 0.01        # pushes apart, then together [L U0]

    def rate(t, y):                                   # F_lambda = (pi d lambda / 2) eps^(-3/2) deps/dt
        return [2.0 * force(t) * y[0] ** 1.5 / (math.pi * DIAMETER * overlap)]

    times = np.linspace(0.0, 4.0, 9)
    solution = integrate.solve_ivp(rate, (0.0, 4.0), [eps0], t_eval=times, rtol=1e-12, atol=1e-14)
    for t, eps in zip(times, solution.y[0]):
        impulse = integrate.quad(force, 0.0, t, epsabs=1e-15, epsrel=1e-13)[0]
        closed = math.pi * DIAMETER * eps0 ** -0.5 - impulse / overlap      # (7.2)
        assert math.pi * DIAMETER * eps ** -0.5 == pytest.approx(closed, rel=1e-9)
        # the engine integrates the film's force N = -F: d(eps^(-1/2))/dt = N / (pi d lambda)
        assert rate(t, [eps])[0] * -0.5 * eps ** -1.5 == pytest.approx(
            lub.inverse_root_gap_rate(-force(t), overlap, DIAMETER), rel=1e-12)


def test_the_gap_ratio_is_the_gap_at_lambda_in_fibre_radii():
    angle = 0.01
    assert lub.gap_ratio(math.sin(angle), 0.5, DIAMETER) * RADIUS == pytest.approx(0.5 * math.sin(angle), rel=1e-15)


@pytest.mark.parametrize("aspect_ratio", [20.0, 100.0])
def test_compound_mobility_factors_give_k_times_the_slender_body_mobility_of_the_compound_fibre(aspect_ratio):
    # a fibre of length l and diameter d is a unit fibre of aspect ratio l r scaled by l: (2.2) 1/l,
    # (2.3) 1/l^3; each of k fibres in the bundle has k times the compound fibre's mobility
    for length, count in ((1.0, 1), (1.5, 2), (2.0, 2), (2.7, 3)):
        t, r = lub.compound_mobility_factors(length, count, aspect_ratio)
        compound_t = mobility.fibre_translational_mobility(length * aspect_ratio) / length
        compound_r = mobility.fibre_rotational_mobility(length * aspect_ratio) / length ** 3
        assert t * mobility.fibre_translational_mobility(aspect_ratio) == pytest.approx(count * compound_t, rel=1e-14)
        assert r * mobility.fibre_rotational_mobility(aspect_ratio) == pytest.approx(count * compound_r, rel=1e-14)
    assert lub.compound_mobility_factors(1.0, 1, aspect_ratio) == pytest.approx((1.0, 1.0))


class _State:
    def __init__(self, centres, directions):
        self.centres = np.asarray(centres, float)
        self.directions = np.asarray(directions, float)


def test_the_wedge_runs_from_the_resting_end_to_the_first_end_along_it():
    angle = 0.02
    side = ([0.0, 0.0, 0.0], [1.0, 0.0, 0.0])                           # fibre 0 along x, ends at -/+ 0.5
    tip = np.array([0.2, 0.0, 0.0])                                     # the end of fibre 1 rests at x = 0.2
    along = np.array([-math.cos(angle), 0.0, math.sin(angle)])          # fibre 1 runs back along fibre 0
    centre = tip + 0.5 * along                                          # its +1 end is the resting one
    state = _State([side[0], centre], [side[1], -along])
    geometry = lub.wedge_geometry(state, np.array([1]), np.array([0]), np.array([1.0]), np.array([[0.0, 0.0, 1.0]]))
    # the side fibre's -0.5 end is 0.7 along: lambda = 0.7 cos(angle) to it, inside fibre 1's length
    cos, sin = math.cos(angle), math.sin(angle)
    assert geometry.overlap[0] == pytest.approx(0.7 * cos, rel=1e-12)   # to it along fibre 1
    assert geometry.lam[0, 1] == -0.5                                   # that end of the side fibre
    point_a = state.centres[1] + geometry.lam[0, 0] * state.directions[1]   # fibre 1's point nearest it
    assert point_a[0] == pytest.approx(0.2 - 0.7 * cos ** 2, rel=1e-12)
    assert point_a[2] == pytest.approx(0.7 * cos * sin, rel=1e-12)     # the gap lambda sin(theta) there
    assert geometry.angle_sine[0] == pytest.approx(sin, rel=1e-12)
    assert geometry.lam_mid[0, 1] == pytest.approx(0.2 - 0.35 * cos ** 2, rel=1e-12)   # the overlap's middle
    # the side fibre reaches a full length past the resting end: lambda = L, the far point is
    # the resting fibre's other end
    state = _State([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    geometry = lub.wedge_geometry(state, np.array([1]), np.array([0]), np.array([1.0]), np.array([[0.0, 0.0, 1.0]]))
    assert geometry.overlap[0] == 1.0 and geometry.lam[0, 0] == -0.5 and geometry.lam[0, 1] == -0.5
    state = _State([[0.0, 0.0, 0.0], [-0.1, 0.0, 0.0]], [[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    geometry = lub.wedge_geometry(state, np.array([1]), np.array([0]), np.array([1.0]), np.array([[0.0, 0.0, 1.0]]))
    assert geometry.overlap[0] == pytest.approx(0.9) and geometry.lam[0, 1] == -0.5


def test_bundles_are_the_connected_fibres_of_the_links_with_their_compound_length():
    links = lub.Links()
    links.add([3, 4, 9], [4, 5, 10], [1.0, -1.0, 1.0], [1.0, 1.0, 1.0])
    assert sorted(lub.bundle_sizes(links).tolist()) == [2, 3]
    centres = np.zeros((12, 3))
    directions = np.tile([1.0, 0.0, 0.0], (12, 1))
    centres[4, 0], centres[5, 0], centres[10, 0] = 0.5, 1.0, 0.25     # spans: 3, 4, 5 from -0.5 to 1.5
    state = _State(centres, directions)
    state.links = links
    fibres, translational, rotational = lub.mobility_factors(state, 20.0)
    assert fibres.tolist() == [3, 4, 5, 9, 10]
    t3, r3 = lub.compound_mobility_factors(2.0, 3, 20.0)
    t2, r2 = lub.compound_mobility_factors(1.25, 2, 20.0)
    assert translational.tolist() == pytest.approx([t3, t3, t3, t2, t2])
    assert rotational.tolist() == pytest.approx([r3, r3, r3, r2, r2])
