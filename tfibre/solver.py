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
single-index rule as its fallback, which terminates in finitely many pivots
for any P-matrix in exact arithmetic. With many redundant or nearly parallel
contacts, rounding can make pivoting cycle; after a bounded number of pivots
the same regularized problem is solved as non-negative least squares
(Lawson-Hanson), which terminates. Convergence is checked, not assumed: the
returned `residual` is max_k |min(N_k, w_k)| / scale, and `solve_lcp` raises
`LCPError` when it exceeds the tolerance or the problem is infeasible. A result
over the tolerance is first polished: pivoted again from its own active set,
each row's violation weighed against that row's own rounding bound (a few large
forces elsewhere, a jammed loop's, otherwise hide a small one).

A large cluster's A (constraints.SPARSE_LCP_FROM contacts) comes as a
constraints.SplitDelassus, the fibres' part sparse and the sphere's part as its rank-3
factors: the same pivoting, its principal blocks solved by Woodbury's identity on the
fibres' part factored by SuperLU (_solve_free_split). A scipy.sparse A is pivoted the same
way, its blocks factored by SuperLU whole.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg

from .constraints import SplitDelassus, assemble, dense, rows_on
from .scene import Numerics
from .state import Velocities, members, pair_keys


class LCPError(RuntimeError):
    """The complementarity solve did not converge."""


_blas_controller = None
BLAS_THREADS_FROM = 32      # contacts from which the solves pin BLAS to one thread (fewer: BLAS does anyway)


def single_threaded_blas(contacts: int):
    """Context: BLAS and LAPACK on one thread (threadpoolctl) for a system of `contacts` rows.

    The contact matrices are at most a few hundred rows: on a machine whose cores
    are shared (parallel sweep workers, other processes), BLAS threads that wait
    for a core cost far more than they save (sigma = 10 L, 220 fibres in the
    cluster: a 250 x 1300 by 1300 x 250 product 35 ms on two threads against
    2.8 ms on one; a 250 x 250 Cholesky 3.3 against 0.37 ms). One thread also
    makes the rounding of such products independent of the machine's core count
    (OpenBLAS splits them differently with more threads). Below BLAS_THREADS_FROM
    contacts BLAS uses one thread by itself, and the switch (13 us) is skipped.
    """
    if contacts < BLAS_THREADS_FROM:
        return contextlib.nullcontext()
    return one_blas_thread()


def one_blas_thread():
    """Context: BLAS and LAPACK on one thread (threadpoolctl), whatever the work."""
    return blas_threads(1)


def blas_threads(count: int):
    """Context: BLAS and LAPACK on `count` threads (threadpoolctl), whatever the work."""
    global _blas_controller
    if _blas_controller is None:
        from threadpoolctl import ThreadpoolController   # finds the loaded BLAS libraries once
        _blas_controller = ThreadpoolController()
    return _blas_controller.limit(limits=int(count), user_api="blas")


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


def _solve_free(matrix: np.ndarray, rhs: np.ndarray, symmetric: bool = True) -> np.ndarray:
    if rhs.size == 0:
        return rhs.copy()
    if not symmetric:           # hydrodynamic mobilities: symmetric only to the quadrature error
        try:
            return scipy.linalg.solve(matrix, rhs, check_finite=False)
        except (np.linalg.LinAlgError, scipy.linalg.LinAlgWarning):
            return np.linalg.lstsq(matrix, rhs, rcond=None)[0]
    # Cholesky by LAPACK's dpotrf/dpotrs as scipy.linalg.cho_factor/cho_solve call them (upper
    # triangle, no copy flags, not cleaned): the same numbers, without their wrappers' checks
    # and batch dispatch, which cost more than the factorization for a few dozen contacts
    factor, info = scipy.linalg.lapack.dpotrf(matrix, lower=False, overwrite_a=False, clean=False)
    if info > 0:               # not positive definite: the least-squares solution
        return np.linalg.lstsq(matrix, rhs, rcond=None)[0]
    if info < 0:
        raise ValueError(f"LAPACK dpotrf: illegal value in argument {-info}")
    solution, info = scipy.linalg.lapack.dpotrs(factor, rhs, lower=False, overwrite_b=False)
    if info != 0:
        raise ValueError(f"LAPACK dpotrs: illegal value in argument {-info}")
    return solution


SPARSE_BACKWARD_ERROR = 1e-10   # a sparse block solve with more than this backward error is redone dense
WOODBURY_BACKWARD_ERROR = 1e-14  # a Woodbury block solve with more than this is redone by the assembled LU
                                 # (some 3e-17 on the clusters of a sigma = 5 L sphere; 4e-12, and rates off
                                 # by 5e-10, where contacts on the sphere alone leave F only eps I)


def _solve_free_sparse(matrix, rhs: np.ndarray, symmetric: bool) -> np.ndarray:
    """The principal block solve of a sparse A (scipy.sparse): SuperLU, for a symmetric block
    without pivoting on a fill-reducing symmetric ordering (the block, of A + eps I, is
    positive definite: Cholesky in LU's form, whose factors keep the sparsity), else with
    partial pivoting. Where the factorization fails, or its solution is not finite or has a
    backward error |B x - b| / (|B| |x| + |b|) (max norms) above SPARSE_BACKWARD_ERROR, the
    dense solve (_solve_free) of the same block."""
    if rhs.size == 0:
        return rhs.copy()
    block = matrix.tocsc()
    try:
        solution = _sparse_lu(block, symmetric).solve(rhs)
    except RuntimeError:                 # SuperLU: the factor is exactly singular
        solution = None
    row_sums = np.asarray(abs(block).sum(axis=1)).ravel()
    if _backward_stable(block, solution, rhs, row_sums, SPARSE_BACKWARD_ERROR):
        return solution
    return _solve_free(block.toarray(), rhs, symmetric)


def _sparse_lu(block, symmetric: bool):
    """SuperLU's factors of a CSC block: for a symmetric one without pivoting on a fill-reducing
    symmetric ordering (A + eps I is positive definite), else with partial pivoting."""
    if symmetric:
        return scipy.sparse.linalg.splu(block, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                        options={"SymmetricMode": True})
    return scipy.sparse.linalg.splu(block)


def _backward_stable(block, solution, rhs, row_sums, threshold: float) -> bool:
    """A finite `solution` of block x = rhs whose backward error |B x - b| / (|B| |x| + |b|)
    (max norms; |B| from `row_sums`, |B|'s row sums or a bound on them) is within `threshold`."""
    if solution is None or not np.all(np.isfinite(solution)):
        return False
    error = float(np.max(np.abs(block @ solution - rhs)))
    return error <= threshold * (float(np.max(row_sums)) * float(np.max(np.abs(solution)))
                                 + float(np.max(np.abs(rhs))))


def _solve_free_split(block: SplitDelassus, rhs: np.ndarray, symmetric: bool) -> np.ndarray:
    """The principal block solve of a SplitDelassus B = F + V W^T by Woodbury's identity:
    x = z - Z (I + W^T Z)^-1 W^T z, with z = F^-1 b and Z = F^-1 V from one SuperLU
    factorization of the sparse F (as _solve_free_sparse factors a block; F + eps I is
    positive definite) and its solve of four right-hand sides. Where F alone is singular or
    nearly so (a loop of fibres that only the sphere closes), or the backward error
    |B x - b| / (|B| |x| + |b|) (max norms; |B| bounded by |F| + |V| |W|^T) is above
    WOODBURY_BACKWARD_ERROR, the sparse LU of the assembled block (_solve_free_sparse).
    At sigma = 5 L, nL^3 = 11.4 (800 contacts, 350 on the sphere) F's LU has 4,500 entries
    against 140,000 for the assembled block's, and takes 0.8 ms against 10 ms."""
    if rhs.size == 0:
        return rhs.copy()
    fibres, on, rows, mobile = block.fibres.tocsc(), block.on_sphere, block.rows, block.mobile
    try:
        right = np.zeros((rhs.size, 1 + rows.shape[1]))
        right[:, 0] = rhs
        right[on, 1:] = rows
        solved = _sparse_lu(fibres, symmetric).solve(right)
        first, columns = solved[:, 0], solved[:, 1:]
        capacitance = np.eye(rows.shape[1]) + mobile.T @ columns[on]
        solution = first - columns @ np.linalg.solve(capacitance, mobile.T @ first[on])
    except (RuntimeError, np.linalg.LinAlgError):   # SuperLU: F exactly singular; or the capacitance
        solution = None
    row_sums = np.asarray(abs(fibres).sum(axis=1)).ravel()     # |B|'s, bounded above
    row_sums[on] += np.abs(rows) @ np.abs(mobile).sum(axis=0)
    if _backward_stable(block, solution, rhs, row_sums, WOODBURY_BACKWARD_ERROR):
        return solution
    return _solve_free_sparse(block.tocsr(), rhs, symmetric)


ROW_NOISE = 64.0    # the by-row pivot threshold: this many units of rounding of |A| |N| + |q|


def _block_principal_pivoting(A_reg, q, active, tolerance, limit, bilateral=None, by_row=False):
    """Judice-Pires block pivoting with Murty's fallback; None if `limit` pivots do not suffice.
    `bilateral` (bool mask or None): rows whose force has either sign and rate is zero.
    A matrix that is not symmetric to 1e-12 of its largest entry (the hydrodynamic Delassus
    matrix, symmetric to the quadrature error) has its principal blocks solved by LU.
    A_reg dense (ndarray), a SplitDelassus (its blocks by _solve_free_split) or sparse
    (scipy.sparse CSR: its blocks by _solve_free_sparse).
    A violation is pivoted on above the rounding noise of A N: by default one bound for all
    rows, 1e-13 of the largest entry times the largest force; `by_row`, each row's own,
    ROW_NOISE ulps of (|A| |N| + |q|)_k (the polish of solve_lcp: a large force on a few
    rows then no longer hides a small violation on rows that do not carry it)."""
    size = q.size
    sparse = scipy.sparse.issparse(A_reg)
    split = isinstance(A_reg, SplitDelassus)
    if split:
        entry = A_reg.largest_entry()
        symmetric = A_reg.is_symmetric(1e-12 * entry)
    elif sparse:
        entry = float(abs(A_reg).max())
        symmetric = bool(abs(A_reg - A_reg.T).max() <= 1e-12 * entry)
    else:
        symmetric = bool(np.max(np.abs(A_reg - A_reg.T)) <= 1e-12 * np.max(np.abs(A_reg)))
        entry = float(np.max(np.abs(A_reg)))
    scale = max(float(np.max(np.abs(q))), 1.0)
    best_infeasible = size + 1
    backup_budget = 3
    for iteration in range(1, limit + 1):
        force = np.zeros(size)
        free = np.flatnonzero(active)
        if split:
            force[free] = _solve_free_split(A_reg.principal(free), -q[free], symmetric)
        elif sparse:
            force[free] = _solve_free_sparse(A_reg[free][:, free], -q[free], symmetric)
        else:
            force[free] = _solve_free(A_reg.take(free, axis=0).take(free, axis=1), -q[free], symmetric)
        if not np.all(np.isfinite(force)):
            return None, iteration
        rate = A_reg @ force + q
        # pivot only on violations above the rounding noise of A N
        if by_row:
            bound = A_reg.absolute_product(np.abs(force)) if split else abs(A_reg) @ np.abs(force)
            noise = ROW_NOISE * np.finfo(float).eps * (bound + np.abs(q))
            threshold = np.maximum(tolerance * scale * 1e-3, noise)
        else:
            noise = 1e-13 * entry * float(np.max(np.abs(force), initial=0.0))
            threshold = max(tolerance * scale * 1e-3, noise)
        infeasible = (active & (force < -threshold)) | (~active & (rate < -threshold))
        if bilateral is not None:
            infeasible &= ~bilateral
        count = int(np.count_nonzero(infeasible))
        if count == 0:
            return force, iteration
        if count < best_infeasible:
            best_infeasible, backup_budget = count, 3
            active[infeasible] = ~active[infeasible]
        elif backup_budget > 0:
            backup_budget -= 1
            active[infeasible] = ~active[infeasible]
        else:  # Murty's rule: flip only the largest infeasible index
            index = int(np.flatnonzero(infeasible)[-1])
            active[index] = not active[index]
    return None, limit


def _nonnegative_least_squares(A, q, epsilon):
    """The regularized LCP as NNLS (Lawson-Hanson), robust to redundant and near-parallel contacts.

    With A = B B^T (eigen-decomposition), q = B y + b (b in the null space of A),
    min_N>=0 1/2 N.(A + eps I)N + q.N  =  min_N>=0 1/2 |[B^T; sqrt(eps) I] N - [-y; -b/sqrt(eps)]|^2.
    """
    values, vectors = np.linalg.eigh(0.5 * (A + A.T))
    cutoff = 1e-14 * max(float(values.max(initial=0.0)), np.finfo(float).tiny)
    rank = values > cutoff
    B = vectors[:, rank] * np.sqrt(values[rank])
    y = (vectors[:, rank].T @ q) / np.sqrt(values[rank])
    b = q - B @ y
    root = np.sqrt(epsilon)
    matrix = np.vstack([B.T, root * np.eye(q.size)])
    target = np.concatenate([-y, -b / root])
    force, _ = scipy.optimize.nnls(matrix, target, maxiter=50 * q.size + 100)
    return force


def solve_lcp(
    matrix: np.ndarray,
    free_rate: np.ndarray,
    *,
    tolerance: float = Numerics.lcp_tolerance,
    regularization: float = Numerics.lcp_regularization,
    initial_active: np.ndarray | None = None,
    max_iterations: int | None = None,
    bilateral: np.ndarray | None = None,
) -> LCPResult:
    """Solve w = A N + q, 0 <= N  perp  w >= 0 for symmetric PSD A.

    matrix: (K, K) Delassus matrix A [L^-1], an ndarray, or a large cluster's as a
    constraints.SplitDelassus or a scipy.sparse matrix (its principal blocks factored sparse,
    the same pivoting); free_rate: (K,) q
    [L / (L/U0)].
    Block principal pivoting first; if it has not converged within
    `max_iterations` pivots (default 10 K + 50: degenerate, redundant
    contacts), the same regularized problem is solved as a non-negative least
    squares problem. Raises LCPError when the complementarity residual exceeds
    `tolerance`, or when the problem is infeasible (the rates of the
    unregularized A are negative beyond 1e-6 of the rate scale: only the
    regularization's compliance holds the contacts apart).
    `bilateral` (K,) bool: rows that are equalities instead (w = 0, N of either sign: a
    mixed LCP; the frictional drift projection holds pressed contacts at their gap).
    """
    split = isinstance(matrix, SplitDelassus)
    sparse = scipy.sparse.issparse(matrix) or split
    if split:
        A = matrix
    else:
        A = scipy.sparse.csr_matrix(matrix, dtype=np.float64) if sparse else np.asarray(matrix, dtype=np.float64)
    q = np.asarray(free_rate, dtype=np.float64)
    size = q.size
    if size == 0:
        return LCPResult(q.copy(), q.copy(), 0, 0.0)
    scale = max(float(np.max(np.abs(q))), 1.0)
    diagonal_mean = float(np.mean(A.diagonal() if sparse else np.diag(A)))
    if not diagonal_mean > 0.0:
        if np.all(q >= -tolerance * scale):
            return LCPResult(np.zeros(size), q.copy(), 0, 0.0)
        raise LCPError("contact LCP is infeasible: contacts with zero mobility are closing")
    epsilon = regularization * diagonal_mean
    if split:
        A_reg = A.shifted(epsilon)
    else:
        A_reg = A + epsilon * (scipy.sparse.identity(size, format="csr") if sparse else np.eye(size))
    active = (q < 0) if initial_active is None else np.asarray(initial_active, bool).copy()
    limit = max_iterations if max_iterations is not None else 10 * size + 50
    mixed = bilateral is not None
    if mixed:
        bilateral = np.asarray(bilateral, bool)
        active |= bilateral
    force, iterations = _block_principal_pivoting(A_reg, q, active, tolerance, limit, bilateral)
    route = f"{iterations} pivots"
    if force is None:
        if mixed:
            raise LCPError(f"mixed contact LCP did not converge after {iterations} pivots ({size} contacts)")
        force = _nonnegative_least_squares(A.toarray() if sparse else A, q, epsilon)
        route += " and the least-squares fallback"
    force = _signed(force, bilateral)
    residual = _mixed_residual(force, A_reg, q, scale, bilateral)
    if residual > tolerance and np.all(np.isfinite(force)):
        # Polish: pivot again from this active set, each row against its own rounding bound.
        # Where a few contacts carry large forces (a jammed loop's self-balanced forces, set by
        # the regularization: some 650 against 5 at nL^3 = 120), the one bound for all rows
        # exceeds the tolerance and hides a contact closing at 1e-10 that touches none of them.
        start = (force > 0) | bilateral if mixed else force > 0
        polished, more = _block_principal_pivoting(A_reg, q, start, tolerance, limit, bilateral, by_row=True)
        route += f", then {more} by-row pivots"
        if polished is not None:
            polished = _signed(polished, bilateral)
            polished_residual = _mixed_residual(polished, A_reg, q, scale, bilateral)
            if polished_residual < residual:
                force, residual, iterations = polished, polished_residual, iterations + more
    rate = A @ force + q
    if residual > tolerance or not np.all(np.isfinite(force)):
        raise LCPError(
            f"{'mixed ' if mixed else ''}contact LCP did not converge: residual {residual:.3e} > tolerance "
            f"{tolerance:.1e} after {route} ({size} contacts)"
        )
    if mixed:
        return LCPResult(force, rate, iterations, residual)
    violation = -float(np.min(rate))
    if violation > 1e-6 * scale:
        raise LCPError(
            f"contact LCP is infeasible: the contacts cannot all be held apart "
            f"(closing rate {violation:.3e} remains; {size} contacts)"
        )
    return LCPResult(force, rate, iterations, residual)


def _signed(force: np.ndarray, bilateral: np.ndarray | None) -> np.ndarray:
    """The pivoting's forces as the LCP's: N >= 0, a bilateral row's of either sign."""
    clipped = np.maximum(force, 0.0)
    return clipped if bilateral is None else np.where(bilateral, force, clipped)


def _mixed_residual(force, A_reg, q, scale: float, bilateral: np.ndarray | None) -> float:
    """The complementarity residual of the regularized (mixed) LCP: max |min(N, w)| over the
    contact rows and max |w| over the bilateral rows, over `scale`."""
    regular = A_reg @ force + q
    if bilateral is None:
        return complementarity_residual(force, regular, scale)
    return max(complementarity_residual(force[~bilateral], regular[~bilateral], scale),
               float(np.max(np.abs(regular[bilateral]), initial=0.0)) / scale)


# ---------------------------------------------------------------- the velocity solve of a step

@dataclass
class ContactSolve:
    """Velocities of a step and the contact forces behind them."""
    velocities: object          # state.Velocities
    cluster: np.ndarray         # the sphere's cluster during the step
    forces: np.ndarray          # (K,) normal forces of the contacts kept
    force_pairs: np.ndarray     # (K, 2) their pairs
    pivots: int                 # LCP pivots (with friction: Newton iterations and Gauss-Seidel sweeps)
    friction: np.ndarray | None = None       # (K, 3) tangential forces on body a (friction only)
    sliding: np.ndarray | None = None        # (K,) bool: sliding (True) or sticking (friction only)
    force_vectors: np.ndarray | None = None  # (K, 3) whole contact forces on body a (friction only)
    jammed: bool = False                     # friction only: the solve needed the proximal point for
                                             # more than friction.WARM_ITERATIONS Newton iterations
    slip: np.ndarray | None = None           # (K, 3) tangential velocity of a's contact point
                                             # relative to b's (friction only) [U0]
    force_signs: np.ndarray | None = None    # (K,) their contacts' signs (which end, for END_SIDE)
    link_index: np.ndarray | None = None     # (J,) lubricating links in the solve (into state.links)
    link_forces: np.ndarray | None = None    # (J,) their F_lambda at s = lambda (> 0: apart) [mu U0 L]
    link_overlap: np.ndarray | None = None   # (J,) their overlaps lambda [L]
    force_held: np.ndarray | None = None     # (K,) bool: contacts held bilateral by a link (their force
                                             # can pull: lubrication), None without links

    def warm_start(self, fibre_count: int):
        """The next step's starting guess: pair keys of the contacts that carry force; with
        friction (sorted keys, (K, 3) world-frame forces) of them and `jammed`."""
        carrying = self.forces > 0.0
        keys = pair_keys(self.force_pairs[carrying], fibre_count)
        if self.force_vectors is None:
            return keys
        order = np.argsort(keys)
        return keys[order], self.force_vectors[carrying][order], self.jammed


def solve_contacts(model, state, mobility, numerics, counters, warm_start=None,
                   baumgarte: bool = True, lubrication=None) -> ContactSolve:
    """Normal forces and velocities: the LCP on J M J^T with the mobility as an operator.

    Free velocities u0 from the mobility, separation rates q = J u0 plus a
    Baumgarte term closing positive gaps over one maximum step; forces N from
    the LCP; velocities u0 + M J^T N. A zero-force contact separating faster
    than numerics.break_rate breaks; a side contact whose fibres have become
    parallel (|p_a ^ p_b| < numerics.parallel_limit) is dropped, and if it
    carried force the system is solved again without it.
    `warm_start`: pair keys (state.pair_keys) of the contacts that carried force
    in the previous step; with numerics.lcp_warm_start the pivoting starts from
    them and from every contact closing under the free velocities (q < 0, the
    cold start). The regularized LCP has one solution, and the pivoting ends on
    its complementary set unless a contact has force and rate both within the
    pivoting threshold of zero (a contact about to break), where a warm and a
    cold start can end on different sets, equal to that threshold.
    With friction at any contact (physics.frictional) the frictional solve (friction.solve_frictional_contacts) runs;
    `baumgarte=False` leaves the gap term out there (the midpoint's half-step solve).
    `lubrication` (a lubrication.Lubrication, monolayer only): the lubricating links of
    state.links add their rows (the mixed LCP of _solve_with_links); a link at eps_0 whose
    F_lambda pulls ends, and the system is solved again without it; where the mixed LCP does
    not converge (links that cannot all hold: a locked bundle jammed against the sphere's
    push, near-singular forces) the solve's links end and it is solved again without them.
    """
    if model.scene.physics.frictional:
        from .friction import solve_frictional_contacts
        return solve_frictional_contacts(model, state, mobility, numerics, counters, warm_start, baumgarte)
    with single_threaded_blas(len(state.contacts)):
        contacts = state.contacts
        pivots = 0
        while True:
            cluster, movers, rows, bodies = contact_bodies(state, mobility)
            system = assemble(model, state, rows, bodies, mobility)
            operator = getattr(mobility, "free_operator", None) if lubrication is None else None
            free = mobility.free_velocity(state, bodies) if operator is None else operator(state, bodies)
            baumgarte = np.maximum(system.gap - numerics.gap_tolerance, 0.0) / numerics.max_step
            q = (system.jacobian @ free if operator is None else free.left_product(system.jacobian)[:, 0]) + baumgarte
            initial = None
            if numerics.lcp_warm_start and warm_start is not None and len(rows):
                initial = members(pair_keys(contacts.pairs[rows], model.fibre_count), warm_start) | (q < 0)
            links = None if lubrication is None else lubrication.system(model, state, mobility, rows, bodies)
            if links is None:
                result = solve_lcp(system.lcp_matrix, q, tolerance=numerics.lcp_tolerance,
                                   regularization=numerics.lcp_regularization, initial_active=initial)
                held = np.zeros(len(rows), bool)
            else:                            # lubricating links (section 7.1): bilateral rows
                try:
                    result, held = _solve_with_links(system, links, free, q, initial, numerics)
                except LCPError:             # the links cannot all hold (a bundle jammed): they end
                    lubrication.drop(state, links.links, by_solve=True)
                    continue
                link_force = result.force[len(rows):]
                ended = lubrication.at_threshold(state, links, link_force[:len(links.links)])
                if np.any(ended):            # at eps_0 and pulled: the link ends now
                    lubrication.drop(state, links.links[ended])
                    continue
                result = LCPResult(result.force[:len(rows)], result.rate[:len(rows)], result.iterations,
                                   result.residual)
            force = result.force
            pivots += result.iterations
            broken = (force <= 0.0) & (result.rate > numerics.break_rate) & ~held
            parallel = system.cross_norm < numerics.parallel_limit
            drop = broken | parallel
            if not np.any(drop):
                active = rows
                movers_after = movers
                break
            held = held[~drop]
            keep = drop_contacts(contacts, rows, broken, parallel, counters)
            if np.any(parallel & ~broken):    # a parallel contact carried force: solve again without it
                continue
            force = force[~drop]
            active = np.searchsorted(np.flatnonzero(keep), rows[~drop])
            cluster = contacts.sphere_cluster()
            movers_after = mobility.movers(state, cluster)
            break
        if operator is None:
            generalized = free + system.mobility_jt @ result.force
        else:                                # the hydrodynamic mobility: free + M J^T N in one pass
            generalized = free.plus(system.mobility_jt, result.force)
        extra = {}
        if links is not None:
            generalized = generalized + links.mobility_jt @ link_force
            extra = {"link_index": links.links, "link_forces": link_force[:len(links.links)],
                     "link_overlap": links.overlap, "force_held": held}
        velocities = step_velocities(state, mobility, movers, bodies, generalized, movers_after)
        return ContactSolve(velocities, cluster, force, contacts.pairs[active], pivots,
                            force_signs=contacts.sign[active], **extra)


def _solve_with_links(system, links, free, q, initial, numerics):
    """The mixed LCP of the contacts and the lubricating links' rows (lubrication.LinkSystem):
    the links' s = 0 contacts and normal rows are equalities, their sliding rows compliant
    equalities (rate + force / c = 0: the compliance on the diagonal). Returns the LCPResult
    over contacts then link rows, and which contact rows are held (bilateral)."""
    count = len(q)
    J = np.vstack([dense(system.jacobian), links.jacobian])
    MJt = np.hstack([dense(system.mobility_jt), links.mobility_jt])
    delassus = J @ MJt + np.diag(np.concatenate([np.zeros(count), links.compliance]))
    rates = np.concatenate([q, links.jacobian @ free])
    held = np.zeros(count, bool)
    held[links.contact_position] = True
    bilateral = np.concatenate([held, np.ones(len(links.compliance), bool)])
    start = None if initial is None else np.concatenate([initial, np.ones(len(links.compliance), bool)])
    result = solve_lcp(delassus, rates, tolerance=numerics.lcp_tolerance,
                       regularization=numerics.lcp_regularization, initial_active=start, bilateral=bilateral)
    return result, held


def contact_bodies(state, mobility):
    """(cluster, movers, rows, bodies) of a velocity solve: the sphere's cluster, the fibres
    that may move, the contacts acting on the sphere or on them, and the movers whose
    velocities those contacts change."""
    contacts = state.contacts
    cluster = contacts.sphere_cluster()
    movers = mobility.movers(state, cluster)
    rows = rows_on(state, movers)
    touched = contacts.pairs[rows].ravel()
    return cluster, movers, rows, mobility.coupled(movers, touched[touched >= 0])


def drop_contacts(contacts, rows, broken, parallel, counters) -> np.ndarray:
    """Remove the contacts rows[broken | parallel] (counted as broken by force, or dropped as
    parallel); returns the keep mask over the contact list before the removal."""
    counters.broken_by_force += int(np.count_nonzero(broken))
    counters.broken_parallel += int(np.count_nonzero(parallel & ~broken))
    keep = np.ones(len(contacts), bool)
    keep[rows[broken | parallel]] = False
    contacts.keep(keep)
    return keep


def step_velocities(state, mobility, movers, bodies, generalized, movers_after, sphere_spin=None) -> Velocities:
    """The step's Velocities from the generalized velocity (3 + 6 m,) of the sphere and `bodies`:
    movers the contacts do not push keep their free velocity; only `movers_after` move."""
    sphere_velocity = generalized[0:3].copy()
    blocks = generalized[3:].reshape(len(bodies), 2, 3)
    if len(bodies) != len(movers):
        everyone = mobility.free_velocity(state, movers)[3:].reshape(len(movers), 2, 3).copy()
        everyone[np.searchsorted(movers, bodies)] = blocks
        blocks = everyone
    kept = members(movers, movers_after)
    return Velocities(sphere_velocity, movers[kept], blocks[kept, 0], blocks[kept, 1], sphere_spin=sphere_spin)
