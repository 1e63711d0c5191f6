"""Linear complementarity solve for the contact normal forces.

Given the Delassus matrix A = J M J^T (symmetric positive semi-definite: J
the contact Jacobian, M the block-diagonal mobility) and the free separation
rates q, find forces N and rates w with

    w = A N + q,   N >= 0,   w >= 0,   N_k w_k = 0  for every contact k.

Redundant or near-parallel contacts make A singular. We solve the
regularized problem with A + eps I (eps relative to the mean diagonal, 1e-10
by default): it is a P-matrix, so the LCP has exactly one solution, which
tends to the minimum-norm force set of the singular problem as eps -> 0.
The regularization is a contact compliance; its effect on the rates is
eps * N, far below every tolerance the engine uses.

The method is block principal pivoting (Judice & Pires 1994) with Murty's
single-index rule as the fallback, which terminates in finitely many pivots
for any P-matrix. Convergence is checked, not assumed: the returned
`residual` is max_k |min(N_k, w_k)| / scale, and `solve_lcp` raises
`LCPError` when it exceeds the tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg


class LCPError(RuntimeError):
    """The complementarity solve did not converge."""


@dataclass(frozen=True)
class LCPResult:
    force: np.ndarray       # N, (K,), >= 0
    rate: np.ndarray        # w = A N + q with the unregularized A, (K,)
    iterations: int
    residual: float         # max |min(N, w)| scaled by max(|q|, 1)


def complementarity_residual(force: np.ndarray, rate: np.ndarray, scale: float = 1.0) -> float:
    """max_k |min(N_k, w_k)| / scale: zero exactly at a solution of the LCP."""
    if force.size == 0:
        return 0.0
    return float(np.max(np.abs(np.minimum(force, rate)))) / scale


def _solve_free(matrix: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    if rhs.size == 0:
        return rhs.copy()
    try:
        factor = scipy.linalg.cho_factor(matrix, check_finite=False)
        return scipy.linalg.cho_solve(factor, rhs, check_finite=False)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]


def solve_lcp(
    matrix: np.ndarray,
    free_rate: np.ndarray,
    *,
    tolerance: float = 1e-10,
    regularization: float = 1e-10,
    initial_active: np.ndarray | None = None,
    max_iterations: int | None = None,
) -> LCPResult:
    """Solve w = A N + q, 0 <= N  perp  w >= 0 for symmetric PSD A.

    matrix: (K, K) Delassus matrix A [L^-1]; free_rate: (K,) q [L / (L/U0)].
    initial_active: optional boolean (K,) guess of contacts carrying force.
    Raises LCPError when the residual exceeds `tolerance` after pivoting.
    """
    A = np.asarray(matrix, dtype=np.float64)
    q = np.asarray(free_rate, dtype=np.float64)
    size = q.size
    if size == 0:
        return LCPResult(q.copy(), q.copy(), 0, 0.0)
    scale = max(float(np.max(np.abs(q))), 1.0)
    diagonal_mean = max(float(np.mean(np.diag(A))), np.finfo(float).tiny)
    A_reg = A + regularization * diagonal_mean * np.eye(size)
    feasibility = tolerance * scale * 1e-3  # pivot on violations above this

    active = (q < 0) if initial_active is None else np.asarray(initial_active, bool).copy()
    best_infeasible = size + 1
    backup_budget = 3
    limit = max_iterations if max_iterations is not None else 50 * size + 100
    force = np.zeros(size)
    for iteration in range(1, limit + 1):
        force = np.zeros(size)
        free = np.flatnonzero(active)
        force[free] = _solve_free(A_reg[np.ix_(free, free)], -q[free])
        rate_reg = A_reg @ force + q
        infeasible = (active & (force < -feasibility)) | (~active & (rate_reg < -feasibility))
        count = int(np.count_nonzero(infeasible))
        if count == 0:
            break
        if count < best_infeasible:
            best_infeasible = count
            backup_budget = 3
            active[infeasible] = ~active[infeasible]
        elif backup_budget > 0:
            backup_budget -= 1
            active[infeasible] = ~active[infeasible]
        else:  # Murty's rule: flip only the largest infeasible index
            index = int(np.flatnonzero(infeasible)[-1])
            active[index] = not active[index]
    force = np.maximum(force, 0.0)
    rate = A @ force + q
    rate_reg = A_reg @ force + q
    residual = complementarity_residual(force, rate_reg, scale)
    if residual > tolerance or not np.all(np.isfinite(force)):
        raise LCPError(
            f"contact LCP did not converge: residual {residual:.3e} > tolerance {tolerance:.1e} "
            f"after {iteration} pivots ({size} contacts)"
        )
    return LCPResult(force, rate, iteration, residual)
