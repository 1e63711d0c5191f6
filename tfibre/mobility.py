"""Single-body mobilities: slender-body fibres (eqs 2.2-2.3) and the Stokes sphere.

Units: lengths in fibre lengths L (L = 1), forces divided by the viscosity mu,
so a mobility has units of 1/L (translation) or 1/L^3 (rotation of the unit
direction vector p per unit moment lambda * N).

A fibre at centre x with unit direction p, acted on by point forces N_k at
x + lambda_k p, moves with (no imposed flow, u = 0):

    dx/dt = log(2r) / (4 pi L)     (I + p p) . sum_k N_k                  (2.2)
    dp/dt = 3 log(2r) / (pi L^3)   (I - p p) . sum_k lambda_k N_k         (2.3)

Both follow from the slender-body force balance (2.7) with the linear force
density (2.8); tests/test_mobility.py checks them against that integral.
A sphere of diameter sigma moves at F / (3 pi sigma) (Stokes).
"""

from __future__ import annotations

import math

import numpy as np


def fibre_translational_mobility(aspect_ratio: float) -> float:
    """Coefficient log(2r)/(4 pi) of (I + p p) in eq. (2.2), for L = 1 [1/L]."""
    return math.log(2.0 * aspect_ratio) / (4.0 * math.pi)


def fibre_rotational_mobility(aspect_ratio: float) -> float:
    """Coefficient 3 log(2r)/pi of (I - p p) in eq. (2.3), for L = 1 [1/L^3]."""
    return 3.0 * math.log(2.0 * aspect_ratio) / math.pi


def sphere_mobility(sphere_diameter: float) -> float:
    """Stokes mobility 1/(3 pi sigma) of a sphere of diameter sigma [1/L]."""
    return 1.0 / (3.0 * math.pi * sphere_diameter)


def sphere_weight(sphere_diameter: float) -> float:
    """|W| = 3 pi sigma, so that an isolated sphere falls at U0 = 1."""
    return 3.0 * math.pi * sphere_diameter


def fibre_velocity(
    direction: np.ndarray,
    force: np.ndarray,
    moment: np.ndarray,
    aspect_ratio: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (dx/dt, dp/dt) of fibres from net force and first moment.

    direction: (..., 3) unit p; force: (..., 3) sum_k N_k; moment: (..., 3)
    sum_k lambda_k N_k. Returns arrays of the same shape (eqs 2.2, 2.3).
    """
    p = np.asarray(direction, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64)
    m = np.asarray(moment, dtype=np.float64)
    f_par = np.sum(p * f, axis=-1, keepdims=True) * p
    m_par = np.sum(p * m, axis=-1, keepdims=True) * p
    velocity = fibre_translational_mobility(aspect_ratio) * (f + f_par)
    spin = fibre_rotational_mobility(aspect_ratio) * (m - m_par)
    return velocity, spin
