"""Contact LCP: w = A N + q, 0 <= N perp w >= 0, for symmetric PSD (often singular) A.

Problems are built as a physical Delassus system: A = B B^T with B the (scaled) contact
Jacobian, q = B y + s with y a free velocity and s >= 0 separating gap rates. Such an LCP
always has a solution; the force N need not be unique when B has dependent rows, but
the velocity u = y + B^T N (the projection of y onto {u: B u + s >= 0}) and the rates w are.
"""

import itertools
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
from hypothesis import given, settings, strategies as st

from tfibre.solver import LCPError, LCPResult, complementarity_residual, solve_lcp

REGULARIZATION = 1e-10


# ------------------------------------------------------------------ oracle and checks

def regularized(A):
    mean = max(float(np.mean(np.diag(A))), np.finfo(float).tiny)
    return A + REGULARIZATION * mean * np.eye(len(A))


def enumerate_regularized(A, q):
    """The solution of the regularized LCP, found by trying all 2^K active sets (LU solves).

    A + eps I is positive definite, so exactly one force vector is complementary; returns
    it and its worst sign violation.
    """
    K = len(q)
    A_reg = regularized(A)
    best, best_violation = None, np.inf
    for mask in itertools.product((False, True), repeat=K):
        active = np.array(mask, bool)
        N = np.zeros(K)
        if active.any():
            N[active] = np.linalg.solve(A_reg[np.ix_(active, active)], -q[active])
        w = A_reg @ N + q
        violation = max(0.0, -N[active].min(initial=0.0), -w[~active].min(initial=0.0))
        if violation < best_violation:
            best, best_violation = N, violation
    return best, best_violation


def enumerate_unregularized(A, q, tol=1e-9):
    """Every distinct force vector the active-set enumeration finds for the singular LCP.

    For each active set, the minimum-norm least-squares force on it, kept when it solves
    A_SS N_S = -q_S and is complementary. Different sets can give different valid N.
    """
    K = len(q)
    scale = max(1.0, float(np.abs(q).max()))
    found = []
    for mask in itertools.product((False, True), repeat=K):
        active = np.array(mask, bool)
        N = np.zeros(K)
        if active.any():
            N[active] = np.linalg.lstsq(A[np.ix_(active, active)], -q[active], rcond=None)[0]
        w = A @ N + q
        if (np.all(N >= -tol * scale) and np.all(w >= -tol * scale)
                and np.all(np.abs(w[active]) <= tol * scale)):
            if not any(np.allclose(N, other, atol=1e-7 * scale) for other in found):
                found.append(N)
    return found


def assert_complementary(result, A, q, tol=1e-8):
    N, w = result.force, result.rate
    scale = max(1.0, float(np.abs(q).max()))
    assert N.shape == w.shape == q.shape
    assert np.all(np.isfinite(N))
    assert np.all(N >= 0.0)
    np.testing.assert_allclose(w, A @ N + q, rtol=0, atol=1e-12 * scale * max(1.0, N.max(initial=0)))
    # the regularization is a compliance: a contact carrying N closes at eps * N at most
    compliance = 1e-10 * float(np.mean(np.diag(A))) * N
    assert np.all(w >= -tol * scale - 1.01 * compliance)
    assert np.all(np.abs(N * w) <= tol * scale * max(1.0, N.max(initial=0)) + 1.01 * compliance * N)
    assert result.residual <= 1e-10
    assert result.residual == pytest.approx(
        complementarity_residual(N, regularized(A) @ N + q, scale), abs=1e-15)


def delassus_problem(rng, K, rank, duplicates=0, near_parallel=0, jitter=1e-6, zero_gaps=0.3):
    """A = B B^T, q = B y + s (s >= 0, some exactly 0) with B of shape (K, rank)."""
    B = rng.normal(size=(K, rank))
    for k in range(duplicates):                       # two identical contacts
        B[K - 1 - k] = B[k]
    for k in range(near_parallel):                    # two almost identical contacts
        i = duplicates + k
        B[K - 1 - duplicates - k] = B[i] + jitter * rng.normal(size=rank)
    y = rng.normal(size=rank)
    s = rng.uniform(0.0, 1.0, K) * (rng.random(K) > zero_gaps)
    for k in range(duplicates):
        s[K - 1 - k] = s[k]
    return B, B @ B.T, B @ y + s, y


# ------------------------------------------------------------------ brute-force oracle

@settings(max_examples=150, deadline=None)
@given(
    seed=st.integers(0, 2**32 - 1),
    K=st.integers(1, 8),
    rank_deficit=st.integers(-3, 4),
    duplicates=st.integers(0, 2),
    near_parallel=st.integers(0, 1),
)
def test_forces_equal_the_active_set_enumeration_of_the_regularized_lcp(
        seed, K, rank_deficit, duplicates, near_parallel):
    rng = np.random.default_rng(seed)
    rank = max(1, K - rank_deficit)
    duplicates = min(duplicates, K // 2)
    near_parallel = min(near_parallel, K // 2)
    B, A, q, y = delassus_problem(rng, K, rank, duplicates, near_parallel)
    result = solve_lcp(A, q)
    assert_complementary(result, A, q)
    expected, violation = enumerate_regularized(A, q)
    assert violation <= 1e-8 * max(1.0, np.abs(expected).max())
    singular = rank < K or duplicates or near_parallel
    rtol = 1e-4 if singular else 1e-8                 # cond(A + eps I) ~ 1/eps when singular
    np.testing.assert_allclose(result.force, expected, rtol=0,
                               atol=rtol * max(1.0, np.abs(expected).max()))
    # the physical velocity is unique, singular or not
    np.testing.assert_allclose(B.T @ result.force, B.T @ expected, rtol=0,
                               atol=1e-7 * max(1.0, np.abs(expected).max()))


@pytest.mark.parametrize("seed", range(6))
def test_well_conditioned_contacts_match_the_oracle_tightly(seed):
    rng = np.random.default_rng(100 + seed)
    B, A, q, _ = delassus_problem(rng, 8, 12)
    q = q - rng.uniform(0, 1.5, 8)                    # also penetrating contacts: still solvable
    result = solve_lcp(A, q)
    assert_complementary(result, A, q)
    expected, _ = enumerate_regularized(A, q)
    np.testing.assert_allclose(result.force, expected, rtol=1e-9, atol=1e-12)
    assert np.count_nonzero(result.force) >= 1


# ------------------------------------------------------------------ singular systems

@pytest.mark.parametrize("seed", range(5))
def test_velocities_are_unique_when_redundant_contacts_make_forces_non_unique(seed):
    rng = np.random.default_rng(200 + seed)
    K, rank = 7, 3
    B, A, q, y = delassus_problem(rng, K, rank, zero_gaps=0.0)
    q = B @ (y - 2.0 * rng.normal(size=rank))         # push into the contacts, gaps closed
    result = solve_lcp(A, q)
    assert_complementary(result, A, q)
    solutions = enumerate_unregularized(A, q)
    assert solutions, "the singular LCP has solutions"
    for N in solutions:
        np.testing.assert_allclose(B.T @ N, B.T @ result.force, atol=1e-6)
        np.testing.assert_allclose(A @ N + q, result.rate, atol=1e-6)


def test_duplicated_contacts_share_the_force_and_give_the_unique_velocity():
    rng = np.random.default_rng(300)
    row = rng.normal(size=6)
    other = rng.normal(size=6)
    B = np.array([row, other, row])                   # contacts 0 and 2 are the same contact
    y = -(row / row.dot(row))                         # approaching contact 0/2 at rate -1
    q = B @ y
    A = B @ B.T
    result = solve_lcp(A, q)
    assert_complementary(result, A, q)
    solutions = enumerate_unregularized(A, q)
    assert len(solutions) > 1                         # any split between the copies works
    velocities = [B.T @ N for N in solutions]
    for u in velocities:
        np.testing.assert_allclose(u, B.T @ result.force, atol=1e-8)
    # the regularized solution is the minimum-norm one: an even split
    assert result.force[0] == pytest.approx(result.force[2], rel=1e-5)   # cond ~ 1e10
    assert result.force[0] > 0


def test_two_identical_contacts_with_identical_rates():
    A = np.array([[2.0, 2.0], [2.0, 2.0]])
    q = np.array([-1.0, -1.0])
    result = solve_lcp(A, q)
    assert_complementary(result, A, q)
    np.testing.assert_allclose(result.force, [0.25, 0.25], rtol=1e-5)   # cond ~ 1e10
    assert result.force.sum() == pytest.approx(0.5, rel=1e-9)


def test_near_parallel_contacts_give_bounded_forces_and_the_right_velocity():
    rng = np.random.default_rng(400)
    row = rng.normal(size=6)
    for jitter in (1e-4, 1e-7, 1e-10):
        B = np.array([row, row + jitter * rng.normal(size=6), rng.normal(size=6)])
        y = -(row / row.dot(row))
        q = B @ y
        A = B @ B.T
        result = solve_lcp(A, q)
        assert_complementary(result, A, q)
        u = y + B.T @ result.force
        # the two near-copies both end (almost) at rest: u . row ~ 0
        assert abs(u @ row) <= 1e-6 * np.linalg.norm(row)
        assert result.force.max() < 10.0 / row.dot(row)


@pytest.mark.parametrize("K, rank, duplicates, near_parallel",
                         [(40, 15, 3, 0), (40, 15, 0, 2), (120, 90, 4, 0), (120, 90, 0, 3)])
def test_larger_singular_systems_are_complementary_and_independent_of_contact_order(
        K, rank, duplicates, near_parallel):
    rng = np.random.default_rng(K + rank + duplicates)
    B, A, q, _ = delassus_problem(rng, K, rank, duplicates, near_parallel)
    result = solve_lcp(A, q)
    assert_complementary(result, A, q)
    order = rng.permutation(K)
    permuted = solve_lcp(A[np.ix_(order, order)], q[order])
    assert_complementary(permuted, A[np.ix_(order, order)], q[order])
    u, u_perm = B.T @ result.force, B[order].T @ permuted.force
    np.testing.assert_allclose(u_perm, u, atol=1e-6 * max(1.0, np.abs(u).max()))
    np.testing.assert_allclose(permuted.rate, result.rate[order], atol=1e-7)


# ------------------------------------------------------------------ edge cases

def test_no_contacts_give_empty_forces():
    result = solve_lcp(np.zeros((0, 0)), np.zeros(0))
    assert isinstance(result, LCPResult)
    assert result.force.shape == result.rate.shape == (0,)
    assert result.iterations == 0 and result.residual == 0.0


def test_all_separating_contacts_carry_no_force():
    rng = np.random.default_rng(500)
    B = rng.normal(size=(6, 4))
    A = B @ B.T
    q = rng.uniform(0.1, 2.0, 6)
    result = solve_lcp(A, q)
    np.testing.assert_array_equal(result.force, np.zeros(6))
    np.testing.assert_array_equal(result.rate, q)
    assert result.iterations == 1


def test_single_penetrating_contact_is_brought_to_rest():
    result = solve_lcp(np.array([[4.0]]), np.array([-2.0]))
    assert result.force[0] == pytest.approx(0.5, rel=1e-9)
    assert abs(result.rate[0]) <= 1e-9


def test_correct_initial_active_set_converges_at_once():
    rng = np.random.default_rng(600)
    B, A, q, _ = delassus_problem(rng, 8, 10)
    q = q - rng.uniform(0, 1.5, 8)
    first = solve_lcp(A, q)
    again = solve_lcp(A, q, initial_active=first.force > 0)
    assert again.iterations == 1
    np.testing.assert_allclose(again.force, first.force, rtol=1e-12, atol=1e-14)


def test_pivot_limit_hands_the_solve_to_the_least_squares_fallback():
    # guess {0, 1} (both q < 0) is wrong: contact 1 is shielded by contact 0
    A = np.array([[1.0, 0.9], [0.9, 1.0]])
    q = np.array([-1.0, -0.1])
    solved = solve_lcp(A, q)
    assert solved.iterations > 1                      # the case needs a pivot
    np.testing.assert_allclose(solved.force, [1.0, 0.0], atol=1e-9)
    cut_short = solve_lcp(A, q, max_iterations=1)
    np.testing.assert_allclose(cut_short.force, [1.0, 0.0], atol=1e-9)


def test_larger_problem_cut_short_is_still_solved_by_the_fallback():
    rng = np.random.default_rng(700)
    for _ in range(20):
        B, A, q, _ = delassus_problem(rng, 30, 40)         # full rank: solvable for any q
        q = q - rng.uniform(0, 1.0, 30)
        if solve_lcp(A, q).iterations > 1:
            break
    else:
        pytest.fail("no random case needed more than one iteration")
    cut_short = solve_lcp(A, q, max_iterations=1)
    assert_complementary(cut_short, A, q)
    np.testing.assert_allclose(cut_short.force, solve_lcp(A, q).force, atol=1e-7)


# ------------------------------------------------------------------ degenerate systems

# Contacts 0 and 3 are the same contact, 1 and 2 are 1e-6 from parallel: A has rank 3 and the
# LCP is solvable (the enumeration finds N ~ [0.4537, 0, 0.3253, 0.4537]). Intermediate
# active sets carry forces ~1e8, whose rounding in w (~1e-7) once made pivoting cycle
# (Murty's rule flipping contact 3 in and out): the solver now pivots only above that
# rounding noise and hands over to least squares after a bounded number of pivots.
CYCLING_A = np.array([
    [4.366222315175978, -2.7302256356488934, -2.7302242677250685, 4.366222315175978],
    [-2.7302256356488934, 5.098259306261665, 5.098260061264978, -2.7302256356488934],
    [-2.7302242677250685, 5.098260061264978, 5.098260816271528, -2.7302242677250685],
    [4.366222315175978, -2.7302256356488934, -2.7302242677250685, 4.366222315175978]])
CYCLING_Q = np.array([-3.073724852129228, 1.791616000352412, 0.8189028045384941,
                      -3.073724852129228])


def test_cycling_example_is_a_solvable_lcp():
    expected, violation = enumerate_regularized(CYCLING_A, CYCLING_Q)
    assert violation == 0.0
    np.testing.assert_allclose(expected, [0.4537, 0.0, 0.3253, 0.4537], atol=1e-4)


def test_duplicate_and_near_parallel_contacts_together_are_solved():
    result = solve_lcp(CYCLING_A, CYCLING_Q)
    assert_complementary(result, CYCLING_A, CYCLING_Q)


def test_many_duplicate_and_near_parallel_contacts_are_solved():
    for seed in range(20):
        B, A, q, _ = delassus_problem(np.random.default_rng(seed), 40, 13, 3, 2)
        assert_complementary(solve_lcp(A, q), A, q)


def test_heavily_redundant_contacts_are_solved_within_the_default_pivot_limit():
    B, A, q, _ = delassus_problem(np.random.default_rng(1000), 120, 40)
    assert_complementary(solve_lcp(A, q), A, q)


def test_heavily_redundant_contacts_are_solvable_given_enough_pivots():
    B, A, q, _ = delassus_problem(np.random.default_rng(1000), 120, 40)
    result = solve_lcp(A, q, max_iterations=60000)
    assert_complementary(result, A, q)
    assert result.iterations > 50 * 120 + 100


def test_infeasible_lcp_is_not_reported_as_converged():
    A = np.array([[1.0, -1.0], [-1.0, 1.0]])       # J = [+1; -1]: opposite normals
    q = np.array([-1.0, -1.0])                     # both closing: no N >= 0 gives w >= 0
    with pytest.raises(LCPError, match="infeasible"):
        solve_lcp(A, q)


def test_closing_contacts_with_zero_mobility_raise_lcp_error():
    with pytest.raises(LCPError, match="infeasible"):
        solve_lcp(np.zeros((2, 2)), np.array([-1.0, 0.5]))
    assert np.all(solve_lcp(np.zeros((2, 2)), np.array([1.0, 0.5])).force == 0.0)


# ------------------------------------------------------------------ sparse A (large clusters)

CLUSTER_LCP = Path(__file__).parent / "data" / "cluster-lcp-n120.npz"


def cluster_lcp(name):
    """(A sparse, q, initial active set or None) of the sphere's cluster at nL^3 = 120 (8 x 8 x
    32, seed 1): 3.1 L into the column (1,086 contacts on 758 fibres) the step's velocity LCP
    (with its warm start, the contacts that carried force the step before) or its drift
    projection's (cold); "jammed": the velocity LCP 6.8 L into the column (1,012 contacts,
    warm start) on which that run stopped solver_failed before the by-row polish."""
    data = np.load(CLUSTER_LCP)
    q = data[f"{name}_q"]
    A = scipy.sparse.csr_matrix((data[f"{name}_value"], (data[f"{name}_row"], data[f"{name}_col"])),
                                shape=(q.size, q.size))
    return A, q, data[f"{name}_initial_active"] if f"{name}_initial_active" in data else None


def sparse_delassus_problem(rng, K, bodies, duplicates=0):
    """A = B B^T, q = B y + s as in delassus_problem, B's rows each on two of `bodies` bodies
    (6 columns each), as a contact Jacobian is: A sparse."""
    B = np.zeros((K, 6 * bodies))
    for k in range(K):
        for body in rng.choice(bodies, 2, replace=False):
            B[k, 6 * body:6 * body + 6] = rng.normal(size=6)
    for k in range(duplicates):
        B[K - 1 - k] = B[k]
    y = rng.normal(size=6 * bodies)
    s = rng.uniform(0.0, 1.0, K) * (rng.random(K) > 0.3)
    return B @ B.T, B @ y + s


@pytest.mark.parametrize("seed", range(6))
def test_a_sparse_matrix_gives_the_dense_solve_to_rounding(seed):
    """The same pivoting on a scipy.sparse A (its blocks by SuperLU) ends on the dense solve's
    active set, with the forces to rounding: cold, warm-started and mixed (bilateral rows)."""
    rng = np.random.default_rng(seed)
    A, q = sparse_delassus_problem(rng, 150, 60, duplicates=seed % 3)
    q = q - rng.uniform(0.0, 1.0, q.size)
    sparse = scipy.sparse.csr_matrix(A)
    assert sparse.nnz < 0.2 * A.size
    assert_pivots_as_dense(rng, sparse, A, q)


def assert_pivots_as_dense(rng, matrix, A, q):
    """solve_lcp on `matrix` (another form of the ndarray A) takes the dense solve's pivots to
    its active set and forces (to rounding): cold, warm-started and mixed (bilateral rows)."""
    bilateral = np.zeros(q.size, bool)
    bilateral[rng.choice(q.size, 5, replace=False)] = True
    for options in ({}, {"initial_active": rng.random(q.size) < 0.5}, {"bilateral": bilateral}):
        dense, other = solve_lcp(A, q, **options), solve_lcp(matrix, q, **options)
        assert other.iterations == dense.iterations
        assert np.array_equal(other.force > 0, dense.force > 0)
        scale = np.abs(dense.force).max()
        np.testing.assert_allclose(other.force, dense.force, rtol=0, atol=1e-9 * scale)
        if "bilateral" not in options:
            assert_complementary(other, A, q)


def split_problem(rng, K, bodies, on_sphere, duplicates=0):
    """A SplitDelassus F + V W^T (F = B B^T of sparse_delassus_problem, V the sphere's rows of
    `on_sphere` contacts, W = V / (3 pi sigma) as the sphere's mobility makes it), its dense
    A and q: a large sphere's cluster."""
    from tfibre.constraints import SplitDelassus

    F, q = sparse_delassus_problem(rng, K, bodies, duplicates)
    contacts = np.sort(rng.choice(K, on_sphere, replace=False))
    rows = rng.normal(size=(on_sphere, 3))
    rows /= np.linalg.norm(rows, axis=1, keepdims=True)
    mobile = rows / (3.0 * np.pi * 2.0)
    split = SplitDelassus(scipy.sparse.csr_matrix(F), contacts, rows, mobile)
    return split, split.toarray(), q


@pytest.mark.parametrize("seed", range(4))
def test_a_split_matrix_gives_the_dense_solve_to_rounding(seed):
    """The same pivoting on a SplitDelassus (its blocks by Woodbury's identity on the fibres'
    sparse LU) ends on the dense solve's active set, with the forces to rounding: cold,
    warm-started and mixed (bilateral rows)."""
    rng = np.random.default_rng(seed)
    split, A, q = split_problem(rng, 150, 60, 40, duplicates=seed % 3)
    q = q - rng.uniform(0.0, 1.0, q.size)
    assert_pivots_as_dense(rng, split, A, q)


def test_a_split_block_whose_fibre_part_is_singular_is_solved_by_the_assembled_lu(monkeypatch):
    """Contacts on the sphere and on no moving fibre have no fibres' part: F's LU fails
    (exactly singular without regularization), or Woodbury's identity on the regularized F
    loses its digits (the backward error check sees it); both go to the LU of F + V W^T,
    and the forces are the dense solve's."""
    from tfibre import solver
    from tfibre.constraints import SplitDelassus

    rng = np.random.default_rng(5)
    split, A, q = split_problem(rng, 60, 25, 20)
    fibres = split.fibres.tolil()
    for k in split.on_sphere[:3]:             # three contacts with the sphere alone
        fibres[k, :] = 0.0
        fibres[:, k] = 0.0
    split = SplitDelassus(fibres.tocsr(), split.on_sphere, split.rows, split.mobile)
    A = split.toarray()
    q = q - rng.uniform(0.0, 1.0, q.size)
    assembled = []
    direct = solver._solve_free_sparse
    monkeypatch.setattr(solver, "_solve_free_sparse", lambda *a: assembled.append(a[1].size) or direct(*a))
    for regularization in (0.0, 1e-10):
        assembled.clear()
        by_split = solve_lcp(split, q, regularization=regularization)
        dense = solve_lcp(A, q, regularization=regularization)
        assert assembled, "the assembled block's LU was not needed"
        np.testing.assert_allclose(by_split.force, dense.force, rtol=0, atol=1e-8 * np.abs(dense.force).max())
        if regularization:
            assert_complementary(by_split, A, q)
        else:
            assert np.all(by_split.force >= 0.0)
            assert complementarity_residual(by_split.force, A @ by_split.force + q) <= 1e-10


@pytest.mark.parametrize("name", ["velocity", "projection"])
def test_the_cluster_lcps_at_nl3_120_are_solved_sparse_as_dense(name):
    """A real large cluster (a contact shares a body with some 7 others): sparse and dense
    take the same pivots to one active set and the forces to 1e-12 of the largest; the
    projection's rates are gaps (~1e-7), so its forces are small and its residual absolute."""
    A, q, initial = cluster_lcp(name)
    dense, by_sparse = solve_lcp(A.toarray(), q, initial_active=initial), solve_lcp(A, q, initial_active=initial)
    assert by_sparse.iterations == dense.iterations
    assert np.array_equal(by_sparse.force > 0, dense.force > 0)
    np.testing.assert_allclose(by_sparse.force, dense.force, rtol=0, atol=1e-12 * np.abs(dense.force).max())
    assert_complementary(by_sparse, A.toarray(), q)


def jammed_loop_lcp(closing=1e-7, lone=-1.2e-10):
    """Three contacts in a loop (rows e1, e2, -(e1 + e2): their forces balance, A n = 0 for
    n = (1, 1, 1)) all closing at `closing`, which no motion opens: the regularization's
    compliance holds them, with forces closing / eps ~ 800; a fourth contact on a body of
    its own closes at `lone` (~1e-10), out of the warm start's active set."""
    B = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, -1.0, 0.0], [0.0, 0.0, 1.0]])
    q = np.array([-closing, -closing, -closing, lone])
    return B @ B.T, q, np.array([True, True, True, False])


@pytest.mark.parametrize("as_sparse", [False, True])
def test_a_small_closing_contact_beside_a_jammed_loop_is_found_by_the_by_row_polish(as_sparse):
    """The loop's ~800 forces raise the one pivot threshold for all rows (1e-13 of the largest
    entry times the largest force) above the lone contact's 1.2e-10, so the pivoting stops
    with it closing, over the 1e-10 tolerance; the polish, each row against its own rounding
    bound, takes it in. Without the polish (by_row never tried) the same LCP fails."""
    from tfibre.solver import _block_principal_pivoting

    A, q, initial = jammed_loop_lcp()
    matrix = scipy.sparse.csr_matrix(A) if as_sparse else A
    A_reg = regularized(A)
    first, _ = _block_principal_pivoting(scipy.sparse.csr_matrix(A_reg) if as_sparse else A_reg, q,
                                         initial.copy(), 1e-10, 100)
    assert first is not None and first[3] == 0.0 and first[:3].min() > 700.0      # stopped, lone one open
    assert complementarity_residual(first, A_reg @ first + q) > 1e-10
    result = solve_lcp(matrix, q, initial_active=initial)
    assert result.residual <= 1e-10
    assert result.force[3] == pytest.approx(1.2e-10, rel=1e-6)
    np.testing.assert_allclose(result.force[:3], first[:3], rtol=1e-9)


def test_the_by_row_polish_also_serves_the_mixed_lcp():
    """The same loop and lone contact with a bilateral row besides (a contact held at its gap,
    separating at 0.3: its force pulls): the mixed LCP's pivoting stops as the plain one's
    does, and the polish takes the lone contact in; the bilateral row keeps its rate at 0
    (to the regularization's compliance)."""
    A4, q4, initial4 = jammed_loop_lcp()
    A = np.zeros((5, 5))
    A[:4, :4], A[4, 4] = A4, 1.0
    q, initial = np.append(q4, 0.3), np.append(initial4, True)
    bilateral = np.array([False, False, False, False, True])
    result = solve_lcp(A, q, initial_active=initial, bilateral=bilateral)
    assert result.residual <= 1e-10
    assert result.force[3] == pytest.approx(1.2e-10, rel=1e-6)
    assert result.force[4] == pytest.approx(-0.3, rel=1e-9)
    compliance = REGULARIZATION * float(np.mean(np.diag(A))) * abs(result.force[4])
    assert abs(result.rate[4]) <= 1.01 * compliance          # held at its gap, to the compliance


@pytest.mark.parametrize("as_sparse", [False, True])
def test_the_jammed_cluster_lcp_at_nl3_120_meets_the_tolerance(as_sparse):
    """The LCP that stopped an nL^3 = 120 run (residual 1.48e-10 > 1e-10 after 22 pivots:
    contacts closing at 1.5e-10 beside a jammed loop carrying some 650): solved to 1e-12."""
    A, q, initial = cluster_lcp("jammed")
    dense = A.toarray()
    result = solve_lcp(A if as_sparse else dense, q, initial_active=initial)
    assert result.residual <= 1e-12
    assert np.all(result.force >= 0.0) and result.force.max() > 600.0
    # recomputed densely (the sparse product rounds otherwise: its terms are ~1e3, an ulp 2e-13)
    assert complementarity_residual(result.force, regularized(dense) @ result.force + q) <= 1e-12
    compliance = REGULARIZATION * float(np.mean(np.diag(dense))) * result.force
    assert np.all(dense @ result.force + q >= -1e-12 - 1.01 * compliance)


def test_a_sparse_lcp_cut_short_goes_to_the_dense_least_squares_fallback():
    A, q = sparse_delassus_problem(np.random.default_rng(3), 60, 25)
    q = q - np.random.default_rng(4).uniform(0.0, 1.0, q.size)
    full = solve_lcp(A, q)
    assert full.iterations > 1
    cut_short = solve_lcp(scipy.sparse.csr_matrix(A), q, max_iterations=1)
    assert_complementary(cut_short, A, q)
    np.testing.assert_allclose(cut_short.force, full.force, atol=1e-7)


def test_a_sparse_infeasible_lcp_is_not_reported_as_converged():
    A = scipy.sparse.csr_matrix(np.array([[1.0, -1.0], [-1.0, 1.0]]))
    with pytest.raises(LCPError, match="infeasible"):
        solve_lcp(A, np.array([-1.0, -1.0]))


def test_a_sparse_block_that_superlu_cannot_factor_is_solved_dense():
    """An exactly singular block (two identical contacts, no regularization reaching it):
    SuperLU stops; the dense route (Cholesky fails, least squares) solves it instead."""
    from tfibre.solver import _solve_free, _solve_free_sparse

    block = np.array([[2.0, 2.0, 0.0], [2.0, 2.0, 0.0], [0.0, 0.0, 1.0]])
    rhs = np.array([1.0, 1.0, 3.0])
    solution = _solve_free_sparse(scipy.sparse.csr_matrix(block), rhs, symmetric=True)
    np.testing.assert_allclose(solution, _solve_free(block, rhs), rtol=0, atol=1e-14)
    np.testing.assert_allclose(block @ solution, rhs, atol=1e-12)
