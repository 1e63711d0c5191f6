"""Coulomb friction at contacts (section 6): the frictional contact solve.

The law, (6.1)-(6.4) with chi_s = chi_d = chi (`physics.friction`): contact k carries
the force F_k = N_k n_k + T_k on body a (minus it on body b), T_k in the tangent plane, and

    N >= 0,  w_n >= 0,  N w_n = 0              unilateral, as without friction
    |T| <= chi N                               (6.3)
    |T| <  chi N  =>  w_t = 0                  sticking (6.2)
    |T| =  chi N  =>  T = -chi N w_t / |w_t|   sliding (6.4): the friction opposes the slip

where w = (n, t1, t2) . (velocity of a's material point at the contact minus b's), the
normal part w_n the gap rate of the frictionless engine.

Kinematics (the paper is silent on them; derived here, README "Friction"). Fibres are
the paper's lines: the contact point of fibre f at lam along it moves at
x_f' + lam p_f', and a force there has no lever arm about the fibre's own axis, so the
fibre's spin about its axis neither enters nor is driven. The sphere (radius a = sigma/2)
is torque-free in the fluid: a contact force applied at its material point -a n from the
centre turns it, with the Stokes rotational mobility 1/(8 pi a^3) = 1/(pi sigma^3):

    U = U_free + sum F / (3 pi sigma),   omega = sum (-a n) ^ F / (pi sigma^3),
    velocity of the sphere's contact point = U + omega ^ (-a n),

so that the sphere can roll along a fibre as well as slide (tfibre.theory has the
single-contact solutions: rolling without slip at (3/7) sin(beta) U0 on a pinned fibre).
The generalized forces are then (F_sphere, T_sphere, per fibre sum F, sum lam F), and the
contact system is w = A F + q with A = J M J^T over 3 rows per contact.

The solve (why this method): the Coulomb conditions are written as the Alart-Curnier
equations (Alart & Curnier 1991) with rho_k > 0 per contact,

    Phi_n = N - max(0, N - rho w_n) = 0
    Phi_t = T - proj_{disk of radius chi max(0, N - rho w_n)} (T - rho w_t) = 0,

whose zeros are exactly the states above, with the exact (round) friction disk: no
polyhedral cone, so the friction opposes the slip exactly. They are solved by a
semismooth Newton method with an Armijo line search on |Phi / rho|^2: quadratic near the
solution, a few iterations from the last step's forces (where that start fails, Newton
starts again from the frictionless LCP's normal forces). At a contact near the rim of its
friction disk the function is not differentiable and both branches (stick and slide) are
elements of its generalized Jacobian; where the line search fails on the iterate's
branches, the other is tried (`_branch_choices`; without it one of three nL^3 = 12
realizations of benchmarks/friction.py stops unconverged). Each iteration is one solve of
the 3K system: dense LU, or from SPARSE_FRICTION_FROM contacts (a contact shares a body with
a few others: A some 5 % non-zero at 130 contacts) SuperLU on the sparse G, as the
frictionless pivoting factors its large blocks. There A is held as its 3 x 3 blocks (BSR),
so that G = B1 + B2 A is one 3 x 3 product a block scattered into CSR arrays whose layout is
kept for the solve, and SuperLU factors G^T (its CSC arrays are G's CSR) in minimum-degree
order on G^T + G (A's pattern is symmetric): at 250-290 contacts 1.5 times faster than the
column order, and the general sparse product took as long as the factorization. The paper's fixed/sliding iteration
(all contacts fixed, switch violators, repeat) guesses the sliding directions from the
previous iterate and needs an outer loop on them; here the stick, slide and separation
branches and the directions are all Newton unknowns. Where Newton from the last step's
forces fails, it is nearly always on a nearly indeterminate loop (below), and the proximal
point method (_proximal) from those forces solves it, in some 15-50 Newton iterations
(nL^3 = 48: half the solves of a jammed sphere's first minutes, which Gauss-Seidel's 500
sweeps had solved; benchmarks/friction-sparse.md), up to some 1,000 in a cluster of 260
contacts with a slow mode of A (eigenvalue 2e-6 of its mean diagonal: each proximal
iteration moves it by c / (c + lambda)). Once a solve has needed it, the next step's solve
(solve_frictional_contacts: ContactSolve.jammed in the warm start) goes straight to it
(newton_first=False): on a jammed cluster Newton from the last forces failed at every step of
the sphere's cluster from some 250 contacts on, and the proximal point starts from the same
forces whether Newton ran first or not. Where that fails too, Newton starts from
the frictionless LCP's normal forces; where that fails (a line search that stalls, or the
iteration budget), projected Gauss-Seidel on the cone (with De Saxce's modified velocity)
takes over and Newton polishes its result. Where that too misses the tolerance, the
proximal point method goes on from where the one from the last forces stopped (a mode of A
near 1e-8 of its mean diagonal moves by c / (c + lambda) an iteration: one system of 145
contacts at nL^3 = 48 needed 7,730 iterations), else solves it from the LCP's forces or the
best so far; a solve that
still misses numerics.friction_tolerance raises FrictionError, which stops the run with
status `solver_failed`. That tolerance (1e-7 of the rate scale by default, against the LCP's
1e-10) is looser because of statically indeterminate loops: sticking contacts that close
a loop of fibres carry internal forces that move nothing (the null space of A), fixed
only by the regularization's compliance; where such a loop has a contact on the
stick-slip boundary, Newton and Gauss-Seidel (at a rate of eps per sweep) resolve it
slowly. Dense runs (nL^3 = 12) need about 1e-7 (benchmarks/friction.md); the rates are
then right to 1e-7 U0.

The gap term that lets positive gaps close over a maximum step enters only through its
part in the range of A (`_in_range`): its part along a loop's null space no force can meet,
and it would force the loop to slip at a rate set by the gaps' rounding. Starting guess: the last step's forces of the contacts that persist,
else the frictionless LCP's normal forces. As in the frictionless solve the matrix is
regularized by eps I (numerics.lcp_regularization of the mean diagonal): a contact
compliance that makes redundant contacts harmless.

Where the contacts close a loop that is nearly, but not exactly, statically indeterminate
(eigenvalues of A from 5e-14 to 6e-6 of its largest besides exact null modes; at nL^3 = 24,
three fibres pressed together in a triangle, say), the free motion strains the loop at
some 1e-7 U0 that no force within the friction cones can stop, so the loop slides that
slowly, and Newton's tangential rows along it are nearly singular: it stalls on a stick-slip
assignment that is not the solution (9 of 10 nL^3 = 24 realizations stopped there,
residual 1e-7 to 7e-6, before _proximal; in another, Newton's line search stalled at 5e-5
on the problem and on its proximal subproblems up to c = 1e-3 of the mean diagonal). The
last fallback, the proximal point method (Rockafellar 1976), solves the problem as the
limit of the problems w = (A + c I) F + (q - c F_k) from F_k, each with a compliance c added
to every contact, so that Newton meets a matrix whose near-null modes have eigenvalue c: a
fixed point solves the original problem, and each iteration moves the loop's internal
forces by its strain over c until the friction cones stop them. c adapts (_proximal): it
shrinks while Newton solves the subproblems, and grows where Newton cannot.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from .constraints import (SPARSE_LCP_FROM, ContactBlocks, MobilityBlocks, body_slots, contact_geometry, dense,
                          jacobian, takes_blocks)
from .solver import LCPError, single_threaded_blas, solve_lcp
from .state import SPHERE, pair_keys

NEWTON_ITERATIONS = 60        # per solve, before the Gauss-Seidel fallback
WARM_ITERATIONS = 12          # from the last step's forces, before starting again from the LCP's
GAUSS_SEIDEL_SWEEPS = 500     # of the fallback (it reaches about 1e-8 of the rate scale in a few hundred)
ARMIJO = 1e-4
PROXIMAL_COMPLIANCE = (1e-3, 0.7, 10.0, 1e-7, 1.0)  # the proximal point fallback's c relative to A's mean
                              # diagonal: first, shrink and growth factors, least, largest (_proximal)
PROXIMAL_ITERATIONS = 10000   # Newton iterations of one proximal point attempt, all its subproblems together
WARM_PROXIMAL_ITERATIONS = 1500  # of the proximal point attempt from the last step's forces where Newton
                              # from them fails (before the LCP's start and Gauss-Seidel; at 262 contacts
                              # one needed 975, where 400 left it to the fallbacks: 3,134 iterations)
SPARSE_FRICTION_FROM = 100    # contacts from which a ContactBlocks system gives the solve its A sparse and
                              # Newton factors G by SuperLU (nL^3 = 48: 1.0 against 2.4 ms a factorization
                              # at 130 contacts, A 5 % non-zero; benchmarks/friction-sparse.md)
SPARSE_ORDERING = "MMD_AT_PLUS_A"


class FrictionError(LCPError):
    """The frictional contact solve did not converge."""


@dataclass(frozen=True)
class CoulombResult:
    force: np.ndarray       # (K, 3) (N, T1, T2) in each contact's frame [viscosity L U0]
    rate: np.ndarray        # (K, 3) w = A F + q with the unregularized A [U0]
    sliding: np.ndarray     # (K,) bool: on the rim of the friction disk with N > 0
    iterations: int         # Newton iterations (plus Gauss-Seidel sweeps where it fell back)
    residual: float         # max |Phi / rho| / max(|q|, 1)
    fallback: bool          # the Gauss-Seidel fallback ran
    proximal: bool = False  # the proximal point fallback found it


# ---------------------------------------------------------------- the Coulomb problem w = A F + q

def project_on_cone(vector: np.ndarray, friction) -> np.ndarray:
    """Euclidean projection of (K, 3) (n, t1, t2) vectors on the cones |t| <= chi n (chi: a
    number or (K,))."""
    friction = np.broadcast_to(np.asarray(friction, np.float64), (len(vector),))
    normal, tangent = vector[:, 0], vector[:, 1:]
    size = np.linalg.norm(tangent, axis=1)
    out = vector.copy()
    polar = friction * size <= -normal                     # projects to the apex
    outside = ~polar & (size > friction * normal)
    scale = (normal + friction * size) / (1.0 + friction * friction)
    out[polar] = 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        out[outside, 0] = scale[outside]
        out[outside, 1:] = (friction[outside] * scale[outside] / size[outside])[:, None] * tangent[outside]
    return out


def _alart_curnier(force, rate, rho, friction):
    """Phi (K, 3) and what its generalized Jacobian needs, at forces and rates (K, 3)."""
    augmented = force[:, 0] - rho * rate[:, 0]               # N - rho w_n
    pressed = augmented > 0.0
    radius = friction * np.maximum(augmented, 0.0)
    trial = force[:, 1:] - rho[:, None] * rate[:, 1:]        # T - rho w_t
    size = np.linalg.norm(trial, axis=1)
    slide = size > radius
    phi = np.empty_like(force)
    phi[:, 0] = force[:, 0] - np.maximum(augmented, 0.0)
    projected = trial.copy()
    with np.errstate(invalid="ignore", divide="ignore"):
        projected[slide] = (radius[slide] / size[slide])[:, None] * trial[slide]
    phi[:, 1:] = force[:, 1:] - projected
    return phi, (pressed, radius, trial, size, slide)


def _newton_matrix(A, rho, friction, pieces):
    """G = B1 + B2 A, the generalized Jacobian of Phi(F) with w = A F + q (3K, 3K): an
    ndarray, or a scipy.sparse CSC matrix where A is sparse (B1, B2 are 3 x 3 blocks on the
    diagonal, so G has A's pattern and its diagonal)."""
    pressed, radius, trial, size, slide = pieces
    count = len(rho)
    friction = np.broadcast_to(np.asarray(friction, np.float64), (count,))
    B1 = np.zeros((count, 3, 3))
    B2 = np.zeros((count, 3, 3))
    B1[~pressed, 0, 0] = 1.0
    B2[pressed, 0, 0] = rho[pressed]
    stick = ~slide
    B2[stick, 1, 1] = B2[stick, 2, 2] = rho[stick]
    if np.any(slide):
        s = np.flatnonzero(slide)
        direction = trial[s] / size[s, None]                          # zeta / |zeta|
        across = np.eye(2) - direction[:, :, None] * direction[:, None, :]
        ratio = radius[s] / size[s]
        tilt = friction[s] * pressed[s]
        B1[s, 1:, 1:] = np.eye(2) - ratio[:, None, None] * across
        B1[s, 1:, 0] = -tilt[:, None] * direction
        B2[s, 1:, 1:] = (rho[s] * ratio)[:, None, None] * across
        B2[s, 1:, 0] = (rho[s] * tilt)[:, None] * direction
    if scipy.sparse.issparse(A):
        return _block_newton_matrix(_blocks(A), B1, B2)
    G = np.einsum("kij,kjm->kim", B2, A.reshape(count, 3, 3 * count)).reshape(3 * count, 3 * count)
    for i in range(3):
        for j in range(3):
            G[i::3, j::3][np.diag_indices(count)] += B1[:, i, j]
    return G


def _blocks(A):
    """A sparse 3K x 3K matrix as 3 x 3 blocks (BSR, sorted block columns)."""
    A = A if A.format == "bsr" and A.blocksize == (3, 3) else scipy.sparse.bsr_matrix(A, blocksize=(3, 3))
    A.sort_indices()
    return A


def _shift(A, c: float):
    """A + c I, of A's kind (for a BSR A with all its diagonal blocks, the same pattern)."""
    if not scipy.sparse.issparse(A):
        return A + c * np.eye(len(A))
    where = _csr_layout(A)[1] if A.format == "bsr" and A.blocksize == (3, 3) else None
    if where is None:
        return A + c * scipy.sparse.identity(A.shape[0], format="csr")
    data = A.data.copy()
    data[where, np.arange(3)[:, None], np.arange(3)[:, None]] += c
    return scipy.sparse.bsr_matrix((data, A.indices, A.indptr), shape=A.shape)


def _block_newton_matrix(A, B1, B2):
    """G = B1 + B2 A for a BSR A and block-diagonal B1, B2 (K, 3, 3) as CSR: G has A's block
    pattern plus the diagonal, so each block is one 3 x 3 product, and the CSR arrays are the
    blocks' entries scattered row by row (the general sparse product and its conversions took
    as long as SuperLU's factorization at 260 contacts)."""
    rows, where, target, columns, pointer = _csr_layout(A)
    if where is None:                              # a missing diagonal block: the general product
        count = len(A.indptr) - 1
        diagonal = (np.arange(count), np.arange(count + 1))
        B1, B2 = (scipy.sparse.bsr_matrix((B, *diagonal), shape=A.shape).tocsr() for B in (B1, B2))
        return (B2 @ A + B1).tocsr()
    blocks = np.matmul(B2[rows], A.data)
    blocks[where] += B1
    data = np.empty(blocks.size)
    data[target] = blocks.ravel()
    return scipy.sparse.csr_matrix((data, columns, pointer), shape=A.shape)


_LAYOUT: list = []                     # the last (indices, indptr, layout) of _csr_layout


def _csr_layout(A):
    """(block row of each block, the diagonal blocks (None if one is missing), CSR position of
    each block entry, CSR column indices, CSR row pointer) of a BSR A's pattern. The entry
    (i, c) of block b, the p-th of block row k, goes to 9 s_k + 3 n_k i + 3 p + c (s_k: the blocks before row k, n_k: the blocks in it). Kept for the
    last pattern: a solve's shifted matrices have A's."""
    if _LAYOUT and np.array_equal(_LAYOUT[1], A.indptr) and np.array_equal(_LAYOUT[0], A.indices):
        return _LAYOUT[2]
    count = len(A.indptr) - 1
    per_row = np.diff(A.indptr)
    rows = np.repeat(np.arange(count), per_row)
    where = np.flatnonzero(A.indices == rows)
    where = where if len(where) == count else None
    first = 9 * A.indptr[rows] + 3 * (np.arange(len(rows)) - A.indptr[rows])
    target = (first[:, None, None] + (3 * per_row[rows])[:, None, None] * np.arange(3)[None, :, None]
              + np.arange(3)[None, None, :]).ravel()
    columns = np.empty(9 * len(rows), np.int64)
    columns[target] = np.broadcast_to(3 * A.indices[:, None, None] + np.arange(3)[None, None, :],
                                      (len(rows), 3, 3)).ravel()
    pointer = np.empty(3 * count + 1, np.int64)
    pointer[:-1] = (9 * A.indptr[:-1, None] + 3 * per_row[:, None] * np.arange(3)[None, :]).ravel()
    pointer[-1] = 9 * len(rows)
    _LAYOUT[:] = [A.indices.copy(), A.indptr.copy(), (rows, where, target, columns, pointer)]
    return _LAYOUT[2]


def _newton_step(G, right: np.ndarray) -> np.ndarray:
    """G^-1 right: dense LU, or where G is sparse SuperLU (on G^T, whose CSC arrays are G's CSR,
    in SPARSE_ORDERING: A's pattern is symmetric); least squares where G is singular (an
    ill-conditioned G is met by the line search)."""
    if scipy.sparse.issparse(G):
        G = G.tocsr()
        transposed = scipy.sparse.csc_matrix((G.data, G.indices, G.indptr), shape=G.shape[::-1])
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", scipy.sparse.linalg.MatrixRankWarning)
                return scipy.sparse.linalg.splu(transposed, permc_spec=SPARSE_ORDERING).solve(right, trans="T")
        except RuntimeError:                       # exactly singular
            G = G.toarray()
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            return scipy.linalg.solve(G, right, check_finite=False)
    except (np.linalg.LinAlgError, ValueError):
        return np.linalg.lstsq(G, right, rcond=None)[0]


def _diagonal(matrix) -> np.ndarray:
    return matrix.diagonal() if scipy.sparse.issparse(matrix) else np.diag(matrix)


def _branch_choices(pieces, near=1e-3):
    """The elements of the generalized Jacobian to try: the branches of the iterate, and, where
    some contact lies within `near` (relative) of the friction disk's rim, the same with those
    contacts on the other branch (stick for slide and back): at the rim, where a contact on
    the stick-slip boundary brings the iterates, both are elements of it, and the line
    search can stall on one of them."""
    pressed, radius, trial, size, slide = pieces
    yield pieces
    rim = pressed & (np.abs(size - radius) <= near * np.maximum(radius, 1e-300))
    if np.any(rim):
        yield pressed, radius, trial, size, slide ^ rim


def _residual(phi, rho, scale):
    return float(np.max(np.abs(phi / rho[:, None]))) / scale if phi.size else 0.0


def _newton(A, q, rho, friction, force, tolerance, scale, limit):
    """Semismooth Newton on the Alart-Curnier equations; (force, iterations, residual, ok)."""
    def evaluate(f):
        phi, pieces = _alart_curnier(f, (A @ f.ravel() + q).reshape(-1, 3), rho, friction)
        return phi, pieces, 0.5 * float(np.sum((phi / rho[:, None]) ** 2))

    phi, pieces, merit = evaluate(force)
    for iteration in range(limit + 1):
        residual = _residual(phi, rho, scale)
        if residual <= tolerance:
            return force, iteration, residual, True
        if iteration == limit:
            break
        best = None
        for branches in _branch_choices(pieces):
            step = _newton_step(_newton_matrix(A, rho, friction, branches), -phi.ravel()).reshape(-1, 3)
            if not np.all(np.isfinite(step)):
                continue
            length = 1.0
            while length > 1e-10:
                trial = force + length * step
                trial_phi, trial_pieces, trial_merit = evaluate(trial)
                if trial_merit <= (1.0 - 2.0 * ARMIJO * length) * merit:
                    break
                length *= 0.5
            else:
                continue                           # the line search stalled on this branch
            if best is None or trial_merit < best[3]:
                best = (trial, trial_phi, trial_pieces, trial_merit)
            if length == 1.0:
                break                              # a full step: no need for the other branch
        if best is None:
            break
        force, phi, pieces, merit = best
    return force, limit, _residual(phi, rho, scale), False


def _project_one(normal: float, t1: float, t2: float, friction: float) -> tuple[float, float, float]:
    """project_on_cone of one vector (n, t1, t2) in Python floats: the same operations in the
    same order, so the same numbers bit for bit (tested), without NumPy's cost per call, which
    was half of a Gauss-Seidel sweep (one contact at a time; nL^3 = 48 with friction)."""
    size = math.sqrt(t1 * t1 + t2 * t2)                  # np.linalg.norm's sum of the squares
    if friction * size <= -normal:                       # projects to the apex
        return 0.0, 0.0, 0.0
    if size > friction * normal:
        scale = (normal + friction * size) / (1.0 + friction * friction)
        factor = friction * scale / size
        return scale, factor * t1, factor * t2
    return normal, t1, t2


def _gauss_seidel(A, q, friction, force, sweeps):
    """Projected block Gauss-Seidel on the cone with De Saxce's modified velocity."""
    count = len(force)
    friction = np.broadcast_to(np.asarray(friction, np.float64), (count,)).tolist()
    A = A.toarray() if scipy.sparse.issparse(A) else A       # a fallback: row slices dense
    blocks = A.reshape(count, 3, count, 3)
    step = [1.0 / float(np.linalg.eigvalsh(blocks[k, :, k, :]).max()) for k in range(count)]
    flat = force.ravel().copy()
    for _ in range(sweeps):
        for k in range(count):
            rows = slice(3 * k, 3 * k + 3)
            r0, r1, r2 = (A[rows] @ flat + q[rows]).tolist()
            m0 = r0 + friction[k] * float(np.hypot(r1, r2))          # the modified normal rate
            f0, f1, f2 = flat[rows].tolist()
            h = step[k]
            flat[rows] = _project_one(f0 - h * m0, f1 - h * r1, f2 - h * r2, friction[k])
    return flat.reshape(count, 3)


def _proximal(A_reg, q, rho, friction, force, tolerance, scale, limit, budget, compliance=None):
    """The proximal point method on w = A_reg F + q (module docstring): Newton (at most `limit`
    iterations) on w = (A_reg + c I) F + (q - c F_k) from F_k for F_{k+1}, c = c_rel x A_reg's
    mean diagonal, until the original problem's residual meets `tolerance` or the `budget` of
    Newton iterations is spent; (force, iterations, residual, ok, c_rel at the end). c_rel
    starts at `compliance`, else PROXIMAL_COMPLIANCE's first (a run that spent its budget goes
    on where it stopped).

    c_rel adapts (PROXIMAL_COMPLIANCE): after a subproblem Newton solved it shrinks (each
    iteration moves a mode of eigenvalue lambda by c / (c + lambda) of its distance to the
    fixed point, so a small c converges fast), after one Newton did not solve it grows tenfold
    and the iteration goes on from F_k (a large c makes the subproblem easy: its near-null
    modes get eigenvalue c)."""
    count = len(rho)
    mean = float(np.mean(_diagonal(A_reg)))
    first, shrink, grow, floor, ceiling = PROXIMAL_COMPLIANCE
    compliance = first if compliance is None else compliance
    iterations, residual = 0, math.inf
    while iterations < budget:
        c = compliance * mean
        shifted = _shift(A_reg, c)
        rho_shifted = 1.0 / _diagonal(shifted).reshape(count, 3).mean(axis=1)
        solved, used, _, ok = _newton(shifted, q - c * force.ravel(), rho_shifted, friction, force,
                                      1e-3 * tolerance, scale, limit)
        iterations += max(used, 1)
        if not ok or not np.all(np.isfinite(solved)):
            compliance = min(compliance * grow, ceiling)
            continue
        force = solved
        phi, _ = _alart_curnier(force, (A_reg @ force.ravel() + q).reshape(-1, 3), rho, friction)
        residual = _residual(phi, rho, scale)
        if residual <= tolerance:
            return force, iterations, residual, True, compliance
        compliance = max(compliance * shrink, floor)
    return force, iterations, residual, False, compliance


def solve_coulomb(matrix: np.ndarray, free_rate: np.ndarray, friction, *,
                  tolerance: float, regularization: float, initial: np.ndarray | None = None,
                  max_iterations: int = NEWTON_ITERATIONS, newton_first: bool = True) -> CoulombResult:
    """Solve the Coulomb contact problem w = A F + q for K contacts (module docstring).

    matrix: (3K, 3K) A = J M J^T over the rows (n, t1, t2) of each contact [1/L], an
    ndarray or a scipy.sparse matrix (Newton's G then sparse too, factored by SuperLU);
    free_rate: (3K,) q [U0]; friction: chi >= 0, one for all or (K,) per contact; initial: (K, 3) starting forces, or None
    for the frictionless LCP's normal forces; newton_first=False skips Newton from `initial` and
    starts with the proximal point from it (the caller's last solve needed the proximal point:
    on a jammed cluster Newton from the last forces fails at every step, and its iterations
    were half to four fifths of a solve at 260 contacts). Raises FrictionError when the residual
    (rates, relative to max(|q|, 1)) stays above `tolerance`, or when the contacts cannot
    all be held apart.
    """
    sparse = scipy.sparse.issparse(matrix)
    A = scipy.sparse.csr_matrix(matrix, dtype=np.float64) if sparse else np.asarray(matrix, np.float64)
    q = np.asarray(free_rate, np.float64)
    count = q.size // 3
    friction = np.broadcast_to(np.asarray(friction, np.float64), (count,)).copy()
    if count == 0:
        empty = np.zeros((0, 3))
        return CoulombResult(empty, empty.copy(), np.zeros(0, bool), 0, 0.0, False)
    scale = max(float(np.max(np.abs(q))), 1.0)
    diagonal = _diagonal(A)
    mean = float(np.mean(diagonal))
    if not mean > 0.0:
        if np.all(q[0::3] >= -tolerance * scale):
            zero = np.zeros((count, 3))
            return CoulombResult(zero, q.reshape(-1, 3).copy(), np.zeros(count, bool), 0, 0.0, False)
        raise FrictionError("frictional contact problem is infeasible: contacts with zero mobility are closing")
    A_reg = _shift(A, regularization * mean)
    if sparse:
        A_reg = _blocks(A_reg)                 # Newton's G = B1 + B2 A block by block
    rho = 1.0 / np.maximum(diagonal.reshape(count, 3).mean(axis=1), 1e-300)
    iterations, fallback, proximal = 0, False, False
    unfinished = None                          # (force, c_rel) where the warm proximal point stopped
    attempts = []                              # (residual, force) of every attempt: the best is kept
    if initial is not None:                    # the last step's forces (a few iterations: near, or not)
        converged = False
        if newton_first:
            force, used, residual, converged = _newton(A_reg, q, rho, friction, np.asarray(initial, float).copy(),
                                                       tolerance, scale, min(max_iterations, WARM_ITERATIONS))
            iterations += used
            attempts.append((residual, force))
        if not converged:                      # a nearly indeterminate loop, as a rule: see _proximal
            force, used, residual, proximal, compliance = _proximal(
                A_reg, q, rho, friction, np.asarray(initial, float).copy(), tolerance, scale, max_iterations,
                WARM_PROXIMAL_ITERATIONS)
            iterations += used
            attempts.append((residual, force))
            if not proximal and np.isfinite(residual):
                unfinished = (force, compliance)
    if not any(r <= tolerance for r, _ in attempts):      # the frictionless LCP's normal forces
        normal_block = A[0::3][:, 0::3] if sparse else A[0::3, 0::3]
        if sparse and count < SPARSE_LCP_FROM:
            normal_block = normal_block.toarray()
        normal = solve_lcp(normal_block, q[0::3], tolerance=tolerance, regularization=regularization)
        start = np.zeros((count, 3))
        start[:, 0] = normal.force
        force, used, residual, converged = _newton(A_reg, q, rho, friction, start, tolerance, scale,
                                                   max_iterations)
        iterations += normal.iterations + used
        attempts.append((residual, force))
    if not any(r <= tolerance for r, _ in attempts):
        fallback = True
        best = min(attempts, key=lambda a: a[0])[1]
        guess = _gauss_seidel(A_reg, q, friction, project_on_cone(best, friction), GAUSS_SEIDEL_SWEEPS)
        attempts.append((_residual(_alart_curnier(guess, (A_reg @ guess.ravel() + q).reshape(-1, 3), rho,
                                                  friction)[0], rho, scale), guess))
        force, used, residual, converged = _newton(A_reg, q, rho, friction, guess, tolerance, scale,
                                                   max_iterations)
        iterations += GAUSS_SEIDEL_SWEEPS + used
        attempts.append((residual, force))
    if not any(r <= tolerance for r, _ in attempts):      # a nearly indeterminate loop: see _proximal
        # the proximal point from the last forces where it stopped (it converges, slowly, where a
        # mode of A lies near 1e-8 of its mean diagonal: 7,730 iterations at 145 contacts), then
        # from the LCP's forces and from the best so far
        begins = [unfinished] if unfinished is not None else []
        begins += [(start, None), (project_on_cone(min(attempts, key=lambda a: a[0])[1], friction), None)]
        for begin, compliance in begins:
            force, used, residual, proximal, _ = _proximal(A_reg, q, rho, friction, begin.copy(), tolerance, scale,
                                                           max_iterations, PROXIMAL_ITERATIONS, compliance)
            iterations += used
            attempts.append((residual, force))
            if proximal:
                break
    residual, force = min(attempts, key=lambda a: a[0])
    force = force.copy()
    if not residual <= tolerance or not np.all(np.isfinite(force)):
        raise FrictionError(
            f"frictional contact solve did not converge: residual {residual:.3e} > "
            f"numerics.friction_tolerance {tolerance:.1e} after {iterations} iterations and the "
            f"Gauss-Seidel and proximal point fallbacks ({count} contacts, friction up to {friction.max():g})")
    # round onto the cone: N >= 0 and |T| <= chi N hold exactly, not to the tolerance
    force[:, 0] = np.maximum(force[:, 0], 0.0)
    size = np.linalg.norm(force[:, 1:], axis=1)
    over = size > friction * force[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        force[over, 1:] *= (friction[over] * force[over, 0] / size[over])[:, None]
    rate = (A @ force.ravel() + q).reshape(-1, 3)
    _, pieces = _alart_curnier(force, (A_reg @ force.ravel() + q).reshape(-1, 3), rho, friction)
    sliding = pieces[4] & (force[:, 0] > 0.0)
    violation = -float(np.min(rate[:, 0]))
    if violation > 1e-6 * scale:
        raise FrictionError(f"frictional contact problem is infeasible: the contacts cannot all be held "
                            f"apart (closing rate {violation:.3e} remains; {count} contacts)")
    return CoulombResult(force, rate, sliding, iterations, residual, fallback, proximal)


# ---------------------------------------------------------------- contact frames and the system

def tangent_frames(normal: np.ndarray, axis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Unit tangents (t1, t2), (K, 3) each, of contacts with unit normals n: t1 along the part
    of fibre b's axis `axis` normal to n (where that is shorter than 1e-6, the coordinate axis
    least aligned with n), t2 = n ^ t1. The disk law is isotropic: the frame only names axes."""
    t1 = axis - np.einsum("ij,ij->i", axis, normal)[:, None] * normal
    size = np.linalg.norm(t1, axis=1)
    poor = size < 1e-6
    if np.any(poor):
        spare = np.eye(3)[np.argmin(np.abs(normal[poor]), axis=1)]
        t1[poor] = spare - np.einsum("ij,ij->i", spare, normal[poor])[:, None] * normal[poor]
        size[poor] = np.linalg.norm(t1[poor], axis=1)
    t1 /= size[:, None]
    return t1, np.cross(normal, t1)


@dataclass
class FrictionalSystem:
    """The 3-row-per-contact system of `rows` over the sphere (translation and rotation) and `bodies`."""
    rows: np.ndarray
    bodies: np.ndarray
    gap: np.ndarray          # (K,) [L]
    frames: np.ndarray       # (K, 3, 3): n, t1, t2 of each contact (rows of the 3 x 3)
    cross_norm: np.ndarray   # (K,)
    jacobian: object         # (3K, 3 + 6 m): rates from the sphere's U and the fibres (an ndarray,
                             # or from SPARSE_FROM contacts a constraints.ContactBlocks)
    spin_jacobian: np.ndarray  # (3K, 3): rates from the sphere's omega
    mobility_jt: object      # (3 + 6 m, 3K) (an ndarray, or a constraints.MobilityBlocks)
    spin_jt: np.ndarray      # (3, 3K): omega per unit force of each row

    @property
    def delassus(self) -> np.ndarray:
        """A = J M J^T + J_omega M_omega J_omega^T (3K, 3K) [1/L]; J M J^T block by block
        where J is held as its blocks (each row touches at most two bodies: the dense
        product's (3K)^2 (3 + 6 m) flops were an eighth of a step at nL^3 = 120)."""
        if isinstance(self.mobility_jt, MobilityBlocks):
            translation = self.mobility_jt.delassus()
        else:
            translation = self.jacobian @ self.mobility_jt
        return translation + self.spin_jacobian @ self.spin_jt

    @property
    def coulomb_matrix(self):
        """A for solve_coulomb: the entries of `delassus`, held sparse from SPARSE_FRICTION_FROM
        contacts of a ContactBlocks system (MobilityBlocks.sparse_delassus; the sphere's
        rotation adds to its contacts' rows only), where each contact shares a body with a
        few others and the dense 3K x 3K factorizations were most of a step (nL^3 = 48)."""
        if not isinstance(self.mobility_jt, MobilityBlocks) or len(self.rows) < SPARSE_FRICTION_FROM:
            return self.delassus
        on_sphere = np.flatnonzero(np.any(self.spin_jacobian != 0.0, axis=1))
        spin = self.spin_jacobian[on_sphere] @ self.spin_jt[:, on_sphere]
        rows = np.repeat(on_sphere, len(on_sphere))
        columns = np.tile(on_sphere, len(on_sphere))
        size = 3 * len(self.rows)
        return (self.mobility_jt.sparse_delassus()
                + scipy.sparse.csr_matrix((spin.ravel(), (rows, columns)), shape=(size, size)))


def assemble_frictional(model, state, rows, bodies, mobility) -> FrictionalSystem:
    """The frictional contact system of the contacts `rows` acting on the sphere and `bodies`."""
    gap, lam, normal, cross_norm = contact_geometry(model, state, rows)
    pairs = state.contacts.pairs[rows]
    t1, t2 = tangent_frames(normal, state.directions[pairs[:, 1]]) if len(rows) else (normal, normal)
    frames = np.stack([normal, t1, t2], axis=1)                      # (K, 3, 3)
    directions = frames.reshape(-1, 3)
    row_pairs, row_lam = np.repeat(pairs, 3, axis=0), np.repeat(lam, 3, axis=0)
    if takes_blocks(len(rows), mobility):
        # three normal point rows a contact (n, t1, t2): the frictionless engine's blocks
        matrix = ContactBlocks(row_pairs, row_lam, directions, body_slots(model.fibre_count, bodies), len(bodies))
        mobility_jt = matrix.mobility_jt(state, bodies, mobility)
    else:
        matrix = jacobian(row_pairs, row_lam, directions, bodies, model.fibre_count)
        mobility_jt = mobility.apply(state, bodies, matrix.T)
    # the sphere's contact point -a n turns with omega: d.(omega ^ (-a n)) = -a (n ^ d).omega
    spin = np.zeros((3 * len(rows), 3))
    with_sphere = np.repeat(pairs[:, 0] == SPHERE, 3)
    radius = 0.5 * model.sphere_diameter
    spin[with_sphere] = -radius * np.cross(np.repeat(normal, 3, axis=0)[with_sphere], directions[with_sphere])
    spin_jt = mobility.sphere_rotational * spin.T
    return FrictionalSystem(rows, bodies, gap, frames, cross_norm, matrix, spin, mobility_jt, spin_jt)


# ---------------------------------------------------------------- the velocity solve of a step

def _largest_eigenvalue(A) -> float:
    """The largest eigenvalue of the symmetric A (an ndarray or scipy.sparse): Lanczos (ARPACK,
    from a fixed start, to 1e-8) above 64 rows, else the dense eigenvalues."""
    size = A.shape[0]
    if size > 64:
        try:
            return float(scipy.sparse.linalg.eigsh(A, k=1, which="LA", tol=1e-8, v0=np.ones(size),
                                                   return_eigenvectors=False)[0])
        except scipy.sparse.linalg.ArpackNoConvergence:
            pass
    return float(np.linalg.eigvalsh(dense(A))[-1])


def _in_range(A, vector):
    """The part of `vector` in the range of the symmetric PSD A (eigenvalues above 1e-12 of the
    largest): the gap term's part that contact forces can meet. Its part in the null space of
    A (a loop of sticking contacts whose gaps differ) no force can change, and left in it would
    force slip at a rate set by the gaps' rounding, on the stick-slip boundary. The null space
    alone from LAPACK's MRRR (eigh's subset by value), the largest eigenvalue by Lanczos: 3.6
    times faster than the whole eigendecomposition at 262 contacts, where that was some 0.17 s
    of a step. (A pivoted Cholesky factorization was 7 times faster, but it cuts by pivots,
    not eigenvalues.) Where eigenvalues lie within about 1e-12 of the largest of the cut, as
    two loops of tests/data/friction-jam-n48.npz do, the split there is fixed only to some
    1e-4 (the eigenvectors of such a cluster are), by any method."""
    if not np.any(vector):
        return vector
    largest = _largest_eigenvalue(A)
    if not largest > 0.0:
        return np.zeros_like(vector)
    values, null = scipy.linalg.eigh(dense(A), subset_by_value=(-np.inf, 1e-12 * largest), driver="evr",
                                     check_finite=False)
    if len(values) == 0:
        return vector
    return vector - null @ (null.T @ vector)


def _initial_forces(frames, keys, warm_start):
    """Starting forces (K, 3) in the contact frames from the last step's world-frame forces,
    or None when no contact persists (then the frictionless LCP gives the start)."""
    if warm_start is None or len(warm_start[0]) == 0 or len(keys) == 0:
        return None
    known, vectors = warm_start[:2]
    slot = np.minimum(np.searchsorted(known, keys), len(known) - 1)
    hit = known[slot] == keys
    if not np.any(hit):
        return None
    world = np.where(hit[:, None], vectors[slot], 0.0)
    return np.einsum("kij,kj->ki", frames, world)


def solve_frictional_contacts(model, state, mobility, numerics, counters, warm_start=None,
                              baumgarte: bool = True):
    """Contact forces and velocities with Coulomb friction (solve_coulomb): chi =
    physics.friction at fibre-fibre contacts, physics.sphere_contact_friction at the sphere's.

    As solver.solve_contacts (movers, Baumgarte term, breaking zero-force separating
    contacts, dropping parallel side contacts), with three rows per contact and the
    sphere's rotation. warm_start: (sorted pair keys, (K, 3) world-frame forces) of the last
    step. `baumgarte=False` leaves out the term that lets a positive gap close over one
    maximum step (the midpoint's half-step state lies O(dt^2) off the contacts; the allowance
    would lower the normal forces, and so the friction bounds, by O(dt)). Returns a solver.ContactSolve whose `friction` holds the tangential forces and
    `sliding` the contacts on the rim of the friction disk.
    """
    from .solver import ContactSolve, contact_bodies, drop_contacts, step_velocities

    physics = model.scene.physics
    with single_threaded_blas(3 * len(state.contacts)):
        contacts = state.contacts
        iterations = 0
        while True:
            cluster, movers, rows, bodies = contact_bodies(state, mobility)
            system = assemble_frictional(model, state, rows, bodies, mobility)
            free = mobility.free_velocity(state, bodies)
            q = (system.jacobian @ free).reshape(-1, 3)
            matrix = system.coulomb_matrix
            if baumgarte:
                closing = np.zeros((len(rows), 3))
                closing[:, 0] = np.maximum(system.gap - numerics.gap_tolerance, 0.0) / numerics.max_step
                q += _in_range(matrix, closing.ravel()).reshape(-1, 3)
            keys = pair_keys(contacts.pairs[rows], model.fibre_count)
            initial = _initial_forces(system.frames, keys, warm_start)
            with_sphere = contacts.pairs[rows, 0] == SPHERE
            friction = np.where(with_sphere, physics.sphere_contact_friction, physics.friction)
            jammed = warm_start is not None and len(warm_start) > 2 and warm_start[2]
            result = solve_coulomb(matrix, q.ravel(), friction, tolerance=numerics.friction_tolerance,
                                   regularization=numerics.lcp_regularization, initial=initial,
                                   max_iterations=numerics.friction_iterations, newton_first=not jammed)
            iterations += result.iterations
            counters.friction_solves += 1
            counters.friction_iterations_max = max(counters.friction_iterations_max, result.iterations)
            counters.friction_fallbacks += int(result.fallback)
            counters.friction_proximal += int(result.proximal)
            counters.friction_residual_max = max(counters.friction_residual_max, result.residual)
            broken = (result.force[:, 0] <= 0.0) & (result.rate[:, 0] > numerics.break_rate)
            parallel = system.cross_norm < numerics.parallel_limit
            drop = broken | parallel
            if not np.any(drop):
                break
            keep = drop_contacts(contacts, rows, broken, parallel, counters)
            if np.any(parallel & ~broken):        # it may have carried force: solve again without it
                continue
            # the broken contacts carried no force: the solution stands without them
            break
        kept = ~drop
        if np.any(drop):     # rows of the contacts kept, in the contact list after contacts.keep
            pairs_active = contacts.pairs[np.searchsorted(np.flatnonzero(keep), rows[kept])]
        else:
            pairs_active = contacts.pairs[rows]
        flat = result.force.ravel()
        generalized = free + system.mobility_jt @ flat
        spin = system.spin_jt @ flat
        world = np.einsum("kij,ki->kj", system.frames, result.force)          # (K, 3) on body a
        tangential = world - result.force[:, :1] * system.frames[:, 0]
        slip = np.einsum("kij,ki->kj", system.frames[:, 1:], result.rate[:, 1:])   # (K, 3) a relative to b
        if np.any(drop):
            cluster = contacts.sphere_cluster()
        movers_after = mobility.movers(state, contacts.sphere_cluster())
        velocities = step_velocities(state, mobility, movers, bodies, generalized, movers_after, sphere_spin=spin)
        return ContactSolve(velocities, cluster, result.force[kept, 0], pairs_active, iterations,
                            friction=tangential[kept], sliding=result.sliding[kept],
                            force_vectors=world[kept], slip=slip[kept],
                            jammed=result.proximal and result.iterations > WARM_ITERATIONS)
