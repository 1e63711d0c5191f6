"""Single-body mobilities against their defining slender-body integrals (eqs 2.2, 2.3, 2.7-2.10)."""

import math

import numpy as np
import pytest
from scipy.integrate import quad

from tfibre import mobility


def _force_density_from_velocity(direction, velocity, spin, aspect_ratio):
    """f(s) from (2.7) with u = 0: (x' + s p') = log(2r)/(4 pi) (I + p p) f(s)."""
    inverse = (np.eye(3) - 0.5 * np.outer(direction, direction)) * 4 * math.pi / math.log(2 * aspect_ratio)
    return lambda s: inverse @ (velocity + s * spin)


@pytest.mark.parametrize("aspect_ratio", [5.0, 20.0, 500.0])
def test_rigid_motion_from_eqs_2_2_and_2_3_balances_force_and_torque_of_slender_body_integral(aspect_ratio):
    rng = np.random.default_rng(3)
    for _ in range(5):
        p = rng.standard_normal(3)
        p /= np.linalg.norm(p)
        force = rng.standard_normal(3)
        lam = rng.uniform(-0.5, 0.5)
        velocity, spin = mobility.fibre_velocity(p, force, lam * force, aspect_ratio)
        f = _force_density_from_velocity(p, velocity, spin, aspect_ratio)
        net = np.array([quad(lambda s: f(s)[i], -0.5, 0.5)[0] for i in range(3)])
        torque = np.array([quad(lambda s: np.cross(s * p, f(s))[i], -0.5, 0.5)[0] for i in range(3)])
        stresslet = quad(lambda s: s * p @ f(s), -0.5, 0.5)[0]
        # (2.10): the fluid force balances the contact force and its torque p ^ lambda N;
        # a rigid fibre in no flow has zero stresslet (2.11) with u = 0
        np.testing.assert_allclose(net, force, atol=1e-10)
        np.testing.assert_allclose(torque, np.cross(p, lam * force), atol=1e-10)
        assert abs(stresslet) < 1e-10
        assert abs(spin @ p) < 1e-12          # dp/dt stays perpendicular to p


def test_mobility_coefficients_have_closed_forms():
    r = 20.0
    assert mobility.fibre_translational_mobility(r) == pytest.approx(math.log(40) / (4 * math.pi))
    assert mobility.fibre_rotational_mobility(r) == pytest.approx(3 * math.log(40) / math.pi)
    sigma = 0.5
    # weight 3 pi sigma and Stokes mobility 1/(3 pi sigma): an isolated sphere falls at U0 = 1
    assert mobility.sphere_weight(sigma) * mobility.sphere_mobility(sigma) == pytest.approx(1.0)


def test_fibre_moves_twice_as_fast_along_its_axis_as_across_it():
    p = np.array([0.0, 0.0, 1.0])
    along, _ = mobility.fibre_velocity(p, p, np.zeros(3), 20.0)
    across, _ = mobility.fibre_velocity(p, np.array([1.0, 0, 0]), np.zeros(3), 20.0)
    assert along[2] == pytest.approx(2 * across[0])
