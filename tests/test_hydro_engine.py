"""The engine with long-range hydrodynamics (physics.hydrodynamics, tfibre.hydro.Hydrodynamic).

The pair, sphere-fibre and Faxen integrals are tested against quadrature in
test_hydro.py; here: the stresslet elimination against a dense saddle-point
solve, a lone fibre against direct quadrature of the sphere's flow (2.5),
the effective mobility's symmetry and positivity, and the invariants of
whole runs.
"""

import math
from types import SimpleNamespace

import numpy as np
import scipy.linalg
import pytest
from scipy.integrate import quad_vec

from tfibre import hydro
from tfibre.engine import Simulation
from tfibre.invariants import InvariantChecker
from tfibre.mobility import IsolatedBodies, for_scene
from tfibre.scene import SceneError, load_scene

ASPECT = 20.0
SIGMA = 0.5


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def _state(sphere, centres, directions):
    return SimpleNamespace(sphere_position=np.asarray(sphere, np.float64),
                           centres=np.asarray(centres, np.float64).reshape(-1, 3),
                           directions=_unit(np.asarray(directions, np.float64).reshape(-1, 3)))


def _weight_column(n):
    forces = np.zeros((3 + 6 * n, 1))
    forces[2, 0] = -3.0 * math.pi * SIGMA
    return forces


def test_sphere_alone_falls_at_U0_with_hydrodynamics():
    scene = load_scene("default", ["physics.hydrodynamics=true", "fibres.concentration=0", "column.height=16"])
    simulation = Simulation(scene)
    report = simulation.step()
    assert np.array_equal(report.sphere_velocity, [0.0, 0.0, -1.0])
    summary = simulation.run()
    assert summary["status"] == "completed"
    assert summary["drag_coefficient"] == pytest.approx(1.0, abs=1e-12)


def test_lone_fibre_moves_with_the_sphere_flow_averaged_over_its_length():
    """A fibre 2 L from a falling sphere: force- and torque-free, it translates at the mean of
    the flow (2.5), turns with its first moment (2.3) and carries the stresslet (2.11) that keeps
    it rigid; the sphere feels that stresslet's flow through Faxen's law (2.18)."""
    sphere, x, p = np.array([0.3, -0.2, 0.1]), np.array([1.2, 1.5, -0.7]), _unit([0.4, -0.3, 0.8])
    a = 0.5 * SIGMA
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 1, kernel=False)
    out = mobility.apply(_state(sphere, x, p), np.arange(1), _weight_column(1))[:, 0]
    weight = np.array([0.0, 0.0, -3.0 * math.pi * SIGMA])
    opts = dict(epsabs=0.0, epsrel=1e-12)
    flow = lambda s: hydro.sphere_disturbance(x + s * p - sphere, a)[0] @ weight
    mean = quad_vec(flow, -0.5, 0.5, **opts)[0]
    first = quad_vec(lambda s: s * flow(s), -0.5, 0.5, **opts)[0]
    turn = 12.0 * (first - (first @ p) * p)
    stresslet = -2.0 * math.pi / math.log(2 * ASPECT) * (first @ p)      # (2.11) with the weight s
    faxen = quad_vec(lambda s: hydro.sphere_disturbance(sphere - x - s * p, a)[0] @ (12 * s * stresslet * p),
                     -0.5, 0.5, **opts)[0]
    assert np.allclose(out[3:6], mean, rtol=0, atol=1e-10 * np.linalg.norm(mean))
    assert np.allclose(out[6:9], turn, rtol=0, atol=1e-10 * np.linalg.norm(turn))
    assert mobility.last_stresslets[0, 0] == pytest.approx(stresslet, rel=1e-10)
    assert np.allclose(out[0:3], weight / (3 * math.pi * SIGMA) + faxen, rtol=0, atol=1e-12)


def _dense_saddle_point(state, forces, intervals=hydro.PAPER_INTERVALS):
    """Reference: the grand mobility G (3 + 7 N) from pair_mobility and the sphere integrals,
    solved with the N rigidity rows E = 0 for the stresslets in one dense system."""
    x, p, n = state.centres, state.directions, len(state.centres)
    mu_t, mu_r = math.log(2 * ASPECT) / (4 * math.pi), 3 * math.log(2 * ASPECT) / math.pi
    size = 3 + 7 * n
    grand = np.zeros((size, size))
    grand[0:3, 0:3] = np.eye(3) / (3 * math.pi * SIGMA)
    for i in range(n):
        r = slice(3 + 7 * i, 10 + 7 * i)
        pp = np.outer(p[i], p[i])
        grand[r, r][0:3, 0:3] = mu_t * (np.eye(3) + pp)
        block = np.zeros((7, 7))
        block[0:3, 0:3], block[3:6, 3:6], block[6, 6] = mu_t * (np.eye(3) + pp), mu_r * (np.eye(3) - pp), 2 * mu_r
        grand[r, r] = block
        h0, h1 = hydro.sphere_line(state.sphere_position - x[i], p[i], 0.5, 0.5 * SIGMA)
        rows = np.vstack([h0[0], np.cross(p[i], 12 * h1[0], axis=0), p[i] @ (12 * h1[0])])
        grand[r, 0:3] = rows
        grand[0:3, r] = rows.T
        for j in range(n):
            if i != j:
                grand[r, 3 + 7 * j:10 + 7 * j] = hydro.pair_mobility(x[i], p[i], x[j], p[j], intervals,
                                                                     outer="auto")[0]
    # generalized force (F, m) -> (F, T = p ^ m); unknown stresslets with E = 0
    k = forces.shape[1]
    known = np.zeros((size, k))
    known[0:3] = forces[0:3]
    for i in range(n):
        f, m = forces[3 + 6 * i:6 + 6 * i], forces[6 + 6 * i:9 + 6 * i]
        known[3 + 7 * i:6 + 7 * i] = f
        known[6 + 7 * i:9 + 7 * i] = np.cross(p[i][:, None], m, axis=0)
    s_index = np.array([9 + 7 * i for i in range(n)], int)
    stresslet = np.linalg.solve(grand[np.ix_(s_index, s_index)], -(grand[s_index] @ known))
    known[s_index] = stresslet
    rates = grand @ known
    out = np.zeros((3 + 6 * n, k))
    out[0:3] = rates[0:3]
    for i in range(n):
        out[3 + 6 * i:6 + 6 * i] = rates[3 + 7 * i:6 + 7 * i]
        out[6 + 6 * i:9 + 6 * i] = np.cross(rates[6 + 7 * i:9 + 7 * i], p[i][:, None], axis=0)
    return out, rates[s_index]


def _cluster(count, seed, box=1.6):
    rng = np.random.default_rng(seed)
    return _state([box / 2, box / 2, box + 0.4], rng.uniform(0, box, (count, 3)), rng.standard_normal((count, 3)))


@pytest.mark.parametrize("kernel", [False, True])
def test_stresslet_elimination_equals_the_dense_saddle_point_solve(kernel):
    state = _cluster(7, seed=3, box=3.0)
    rng = np.random.default_rng(4)
    forces = np.zeros((3 + 6 * 7, 4))
    forces[:, 0] = _weight_column(7)[:, 0]
    forces[:, 1:] = rng.standard_normal((3 + 6 * 7, 3))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=kernel)
    out = mobility.apply(state, np.arange(7), forces)
    reference, stretching = _dense_saddle_point(state, forces)
    assert np.max(np.abs(stretching)) < 1e-13                      # the reference keeps fibres rigid
    assert np.allclose(out, reference, rtol=0, atol=1e-12 * np.max(np.abs(reference)))


def test_free_velocity_kept_from_the_first_apply_equals_its_own_solve_and_follows_the_configuration():
    """The weight's column rides along with a configuration's first apply; free_velocity then
    returns it without a solve, equal to the free velocity computed alone, and a moved fibre
    makes both new."""
    state = _cluster(7, seed=8, box=3.0)
    forces = np.random.default_rng(9).standard_normal((3 + 6 * 7, 2))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=False)
    applied = mobility.apply(state, np.arange(7), forces)
    kept = mobility.free_velocity(state, np.arange(7))
    alone = hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=False)
    assert np.allclose(kept, alone.free_velocity(state, np.arange(7)), rtol=0, atol=1e-14 * np.max(np.abs(kept)))
    assert np.allclose(applied, alone.apply(state, np.arange(7), forces), rtol=0,
                       atol=1e-14 * np.max(np.abs(applied)))
    assert np.allclose(kept, mobility.apply(state, np.arange(7), _weight_column(7))[:, 0], rtol=0,
                       atol=1e-14 * np.max(np.abs(kept)))
    state.centres[3] += [0.2, 0.0, 0.0]
    moved = mobility.free_velocity(state, np.arange(7))
    fresh = hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=False).free_velocity(state, np.arange(7))
    assert not np.allclose(moved, kept) and np.allclose(moved, fresh, rtol=0, atol=1e-14 * np.max(np.abs(fresh)))


def test_narrow_product_is_the_matrix_product_to_rounding():
    rng = np.random.default_rng(3)
    matrix = rng.standard_normal((120, 40))
    for k in (0, 1, 2, 5):
        columns = rng.standard_normal((40, k))
        expected = matrix @ columns
        assert hydro.narrow_product(matrix, columns).shape == (120, k)
        assert np.allclose(hydro.narrow_product(matrix, columns), expected, rtol=0, atol=1e-13)


def test_hydrodynamic_columns_give_the_full_product_its_rows_and_its_combinations():
    """apply_operator's M F is apply's, bit for bit, in full; its products with a force
    combination (one gemv) and with a Jacobian (dense or CSR, over the bodies it touches) are
    those of the full matrix to rounding; no force reads nothing and gives zeros."""
    import scipy.sparse
    state = _cluster(7, seed=21)
    rng = np.random.default_rng(22)
    forces = rng.standard_normal((3 + 42, 4))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=False)
    columns = mobility.apply_operator(state, np.arange(7), forces)
    full = columns.toarray()
    assert np.array_equal(full, hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=False).apply(state, np.arange(7), forces))
    scale = np.max(np.abs(full))
    combination = rng.standard_normal(4)
    assert np.allclose(columns @ combination, full @ combination, rtol=0, atol=1e-13 * scale)
    assert np.array_equal(columns @ np.zeros(4), np.zeros(3 + 42))
    jacobian = np.zeros((5, 3 + 42))
    jacobian[:, 0:3] = rng.standard_normal((5, 3))
    for fibre in (1, 4):                                   # two fibres touched, the rest not
        jacobian[:, 3 + 6 * fibre:9 + 6 * fibre] = rng.standard_normal((5, 6))
    expected = jacobian @ full
    assert np.allclose(columns.left_product(jacobian), expected, rtol=0, atol=1e-13 * np.max(np.abs(expected)))
    assert np.allclose(jacobian @ columns, expected, rtol=0, atol=1e-13 * np.max(np.abs(expected)))
    assert np.allclose(columns.left_product(scipy.sparse.csr_matrix(jacobian)), expected, rtol=0,
                       atol=1e-13 * np.max(np.abs(expected)))
    assert columns.left_product(np.zeros((0, 3 + 42))).shape == (0, 4)
    # the free velocity kept with the first columns at a configuration is the weight's column
    weight = np.zeros((3 + 42, 1))
    weight[2, 0] = -mobility.weight
    kept = mobility.free_velocity(state, np.arange(7))
    alone = hydro.Hydrodynamic(ASPECT, SIGMA, 7, kernel=False).apply(state, np.arange(7), weight)[:, 0]
    assert np.allclose(kept, alone, rtol=0, atol=1e-13 * np.max(np.abs(alone)))


def test_the_stresslet_lu_is_made_again_once_its_extra_sweeps_cost_a_new_one():
    """The ski-rental rule of _stresslets: the first solve on an LU sets the baseline; the
    sweeps beyond it add up, and the block is factored again once they reach the price of an
    LU (_stale_budget, which grows with N: about 17 sweeps at N = 2,304, 60 at 13,824)."""
    state = _cluster(8, seed=9)
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 8, refresh=1e-2, kernel=False)
    mobility.free_velocity(state, np.arange(8))
    budget = hydro._stale_budget(8)
    assert budget == 2.0
    factored = mobility.factorizations
    mobility._fresh_sweeps = None
    mobility._age(3)                                   # the baseline
    mobility._age(3)
    mobility._age(4)                                   # one beyond it
    assert mobility.factorizations == factored and mobility._stale_sweeps == 1
    mobility._age(4)                                   # two: an LU's price at N = 8
    assert mobility.factorizations == factored + 1 and mobility._fresh_sweeps is None
    assert 16 < hydro._stale_budget(2304) < 18 and 55 < hydro._stale_budget(13824) < 65


@pytest.mark.parametrize("refresh", [0.0, 1e-2])
def test_stresslets_refined_on_the_single_precision_lu_meet_the_tolerance_in_float64(refresh):
    """The LU of A_SS is float32 (a preconditioner); the refinement's float64 residuals bring
    every stresslet solve to numerics.hydro_tolerance, fresh or stale, and to the direct
    float64 solve within the block's conditioning; a stale LU only costs sweeps."""
    state = _cluster(8, seed=9)
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 8, refresh=refresh, kernel=False)
    mobility.free_velocity(state, np.arange(8))
    assert mobility._stresslet_factor[0].dtype == np.float32
    rng = np.random.default_rng(10)
    for move, columns in enumerate((3, 1, 2, 5)):              # one getrs for 3 or more columns
        state.centres[move] += [0.03, 0.0, -0.02]               # past the refresh: new rows, old LU
        mobility.free_velocity(state, np.arange(8))
        stretching = rng.standard_normal((8, columns))
        solution = mobility._stresslets(stretching)
        matrix = mobility._stresslet_matrix
        residual = np.max(np.abs(matrix @ solution + stretching))
        assert residual <= mobility.tolerance * np.max(np.abs(stretching))
        direct = np.linalg.solve(matrix, -stretching)
        assert np.allclose(solution, direct, rtol=0, atol=1e-11 * np.max(np.abs(direct)))
    assert 1 <= mobility.refinement_sweeps <= hydro.STRESSLET_SWEEPS


def test_a_block_too_ill_conditioned_for_a_single_precision_lu_is_solved_on_a_float64_one():
    """Condition number 1e12 over 60 directions: on a float32 LU (rounding ~ 6e-8 x 1e12)
    some 24 eigenvalues of A_SS LU^-1 are far from 1, more than the GMRES iterations allowed,
    so the solve factors in float64 and meets a loose tolerance (1e-3; its residual ~ 1e-16
    x 1e12). (At 8 fibres and 1e9 GMRES would converge on the float32 LU: 8 iterations are
    exact.)"""
    rng = np.random.default_rng(12)
    basis, _ = np.linalg.qr(rng.standard_normal((60, 60)))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 60, kernel=False, tolerance=1e-3)
    mobility._stresslet_matrix = basis @ np.diag(np.logspace(0, -12, 60)) @ basis.T
    mobility._factor()
    stretching = rng.standard_normal((60, 2))
    solution = mobility._stresslets(stretching)
    assert mobility._stresslet_factor[0].dtype == np.float64 and mobility.factorizations == 3
    residual = np.max(np.abs(mobility._stresslet_matrix @ solution + stretching))
    assert residual <= 1e-3 * np.max(np.abs(stretching))


def _refinement_products(matrix: np.ndarray, factor, rhs: np.ndarray, tolerance: float) -> int:
    """Products with `matrix` that iterative refinement on the LU `factor` needs to bring every
    column of `rhs` to `tolerance` (max norm): the stresslet solve before session 26."""
    solution = scipy.linalg.lu_solve(factor, rhs.astype(factor[0].dtype)).astype(np.float64)
    for products in range(1, 100):
        residual = rhs - matrix @ solution
        if np.max(np.abs(residual)) <= tolerance:
            return products
        solution += scipy.linalg.lu_solve(factor, residual.astype(factor[0].dtype)).astype(np.float64)
    raise AssertionError("refinement did not converge")


def test_gmres_on_a_stale_lu_needs_no_more_products_than_refinement_and_meets_the_tolerance():
    """A stale LU (the block's 64 fibres moved 0.05 L since it was made): GMRES's iterations,
    one product each, are no more than refinement's products to the same tolerance (GMRES
    searches a space that holds every refined iterate), and its residual, formed from the
    Arnoldi relation, is the true one's: A_SS S + E checked directly."""
    state = _cluster(64, seed=21)
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 64, refresh=1e-3, kernel=False, tolerance=1e-12)
    mobility.free_velocity(state, np.arange(64))
    stale = mobility._stresslet_factor
    rng = np.random.default_rng(22)
    state.centres += rng.uniform(-0.05, 0.05, state.centres.shape)
    mobility.free_velocity(state, np.arange(64))           # new pair integrals
    mobility._stresslet_factor, mobility._fresh_sweeps = stale, None      # on the old LU, as a baseline
    stretching = rng.standard_normal((64, 3))
    matrix = mobility._stresslet_matrix
    tolerance = 1e-12 * np.max(np.abs(stretching))
    refined = _refinement_products(matrix, stale, -stretching, tolerance)
    mobility.refinement_sweeps = 0
    solution = mobility._stresslets(stretching)
    assert mobility._stresslet_factor is stale                # converged on it
    assert np.max(np.abs(matrix @ solution + stretching)) <= tolerance
    assert 1 <= mobility.refinement_sweeps <= refined
    print("GMRES iterations", mobility.refinement_sweeps, "refinement products", refined)


def test_refresh_recomputes_the_pairs_of_fibres_that_moved_past_it_and_keeps_the_rest():
    """With refresh 1e-3 L: a fibre moved 2e-3 gets its row and column of pair integrals again,
    so the result equals a fresh computation (the refinement on the old LU converges to
    1e-12); one moved 5e-4 keeps its old integrals, an error of the order of the move."""
    state = _cluster(6, seed=5)
    forces = np.random.default_rng(6).standard_normal((3 + 36, 3))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 6, refresh=1e-3, kernel=False)
    mobility.apply(state, np.arange(6), forces)
    state.centres[2] += [2e-3, -1e-3, 0.0]
    state.directions[4] = _unit(state.directions[4] + [0.0, 3e-3, 0.0])
    refreshed = mobility.apply(state, np.arange(6), forces)
    fresh = hydro.Hydrodynamic(ASPECT, SIGMA, 6, kernel=False).apply(state, np.arange(6), forces)
    assert mobility.factorizations == 1 and mobility.pair_computations == 2
    assert np.allclose(refreshed, fresh, rtol=0, atol=1e-11 * np.max(np.abs(fresh)))
    state.centres[1] += [5e-4, 0.0, 0.0]
    stale = mobility.apply(state, np.arange(6), forces)
    fresh = hydro.Hydrodynamic(ASPECT, SIGMA, 6, kernel=False).apply(state, np.arange(6), forces)
    assert mobility.pair_computations == 2
    difference = np.max(np.abs(stale - fresh)) / np.max(np.abs(fresh))
    assert 1e-9 < difference < 5e-3


def test_the_step_velocity_in_one_pass_is_the_free_velocity_plus_the_contact_forces_velocities():
    """free_operator(...).plus(M J^T, N): one pass over the stresslet rates for the step's
    velocity, equal to free_velocity + (M J^T) @ N to rounding; the contact rows of the free
    operator (left_product) are J @ free_velocity."""
    state = _cluster(9, seed=17, box=2.0)
    rng = np.random.default_rng(18)
    forces = rng.standard_normal((3 + 54, 4))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 9, refresh=1e-3, kernel=False)
    columns = mobility.apply_operator(state, np.arange(9), forces)
    free = mobility.free_velocity(state, np.arange(9))
    operator = mobility.free_operator(state, np.arange(9))
    force = rng.uniform(0.0, 2.0, 4)
    expected = free + columns @ force
    np.testing.assert_allclose(operator.plus(columns, force), expected, rtol=0, atol=1e-14 * np.max(np.abs(expected)))
    jacobian = rng.standard_normal((5, 3 + 54))
    np.testing.assert_allclose(operator.left_product(jacobian)[:, 0], jacobian @ free, rtol=1e-13)
    state.centres[0] += [0.01, 0.0, 0.0]                      # a new configuration: new free velocity
    assert not np.array_equal(mobility.free_velocity(state, np.arange(9)), free)


def test_force_columns_are_kept_under_refresh_and_recomputed_where_a_fibre_moved_past_it():
    """With refresh 1e-3 L the force columns of the contact sources (fibres 1 and 4) are kept
    from one configuration to the next as the stresslet columns are: the row of a fibre moved
    2e-3 is computed again (equal to a fresh column), the row of one moved 5e-4 is not, a
    source moved past the refresh gets its whole column again, and a source no longer used
    is dropped."""
    state = _cluster(8, seed=15)
    forces = np.zeros((3 + 48, 2))
    rng = np.random.default_rng(16)
    for fibre in (1, 4):
        forces[3 + 6 * fibre:9 + 6 * fibre] = rng.standard_normal((6, 2))
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 8, refresh=1e-3, kernel=False)
    mobility.apply(state, np.arange(8), forces)
    before = {beta: column.copy() for beta, column in mobility._force_cache.items()}
    assert set(before) == {1, 4}
    state.centres[2] += [2e-3, 0.0, 0.0]                  # past the refresh
    state.centres[6] += [5e-4, 0.0, 0.0]                  # not
    state.centres[4] += [0.0, 0.0, -3e-3]                 # a source, past it
    mobility.apply(state, np.arange(8), forces)
    fresh = hydro.Hydrodynamic(ASPECT, SIGMA, 8, kernel=False)
    fresh.apply(state, np.arange(8), forces)
    kept = mobility._force_cache[1]
    assert np.array_equal(kept[2], fresh._force_cache[1][2]) and not np.array_equal(kept[2], before[1][2])
    assert np.array_equal(kept[6], before[1][6]) and not np.array_equal(kept[6], fresh._force_cache[1][6])
    assert np.array_equal(mobility._force_cache[4], fresh._force_cache[4])
    only_one = forces.copy()
    only_one[3 + 6 * 4:9 + 6 * 4] = 0.0
    state.centres[0] += [2e-3, 0.0, 0.0]
    mobility.apply(state, np.arange(8), only_one)
    state.centres[0] += [2e-3, 0.0, 0.0]
    mobility.apply(state, np.arange(8), only_one)
    assert set(mobility._force_cache) == {1}


@pytest.mark.parametrize("far_distance, bands", [(0.0, 0), (2.0, 0), (0.0, 2)])
def test_in_place_kernel_writes_the_stresslet_arrays_the_numpy_reference_computes(far_distance, bands):
    """kernels.stresslet_pair_columns (the kernel route: rows and columns of the refreshed
    fibres written in place) against the batched NumPy reference, for all pairs and for a
    refresh of some fibres, with nearly touching pairs (the graded rule), a Simpson node
    lying on the other fibre (left to NumPy), near and far interval counts and, with
    far_distance, point multipoles, and with distance bands (each refreshed fibre computing
    some of its bands): equal to rounding."""
    rng = np.random.default_rng(11)
    n = 60
    x = rng.uniform(0.0, 1.0, (n, 3)) * [2.5, 2.5, 6.0]
    p = _unit(rng.standard_normal((n, 3)))
    x[1] = x[0] + [0.0, 0.03, 0.0]                       # nearly touching: graded
    p[2], p[3] = _unit([0.0, 0.0, 1.0]), _unit([1.0, 0.0, 0.0])
    x[3] = x[2] - 0.5 * p[2] + [0.3, 0.0, 0.0]           # fibre 2's end node lies on fibre 3
    arrays = []
    for kernel in (False, True):
        mobility = hydro.Hydrodynamic(ASPECT, SIGMA, n, kernel=kernel, far_distance=far_distance,
                                      refresh=0.01, refresh_bands=bands)
        mobility._pair_integrals(x, p, np.arange(n))
        moved = np.sort(rng.choice(n, 9, replace=False)) if not kernel else moved
        x2 = x.copy()
        x2[moved] += 0.05
        fibres = np.unique(np.concatenate([[0, 2], moved]))
        masks = np.arange(len(fibres)) % (2 ** (bands + 1) - 1) + 1 if bands else None   # every mix of bands
        mobility._pair_integrals(x2, p, fibres, masks)
        arrays.append((mobility._stresslet_rates, mobility._stresslet_matrix, mobility.pair_blocks))
    (rates_numpy, matrix_numpy, blocks_numpy), (rates_kernel, matrix_kernel, blocks_kernel) = arrays
    assert blocks_numpy == blocks_kernel
    from tfibre import kernels
    left_alpha, left_beta, computed = kernels.stresslet_pair_columns_into(
        x, p, np.arange(n), hydro.PAPER_INTERVALS, 1.0, far_distance, np.zeros((n, 6, n)), np.zeros((n, n)))
    assert (2, 3) in set(zip(left_alpha.tolist(), left_beta.tolist()))   # the node on fibre 3: left to the host
    assert computed == n * (n - 1)
    assert np.all(np.isfinite(rates_kernel)) and np.all(np.isfinite(matrix_kernel))
    assert np.max(np.abs(rates_kernel - rates_numpy)) <= 1e-13 * np.max(np.abs(rates_numpy))
    assert np.max(np.abs(matrix_kernel - matrix_numpy)) <= 1e-13 * np.max(np.abs(matrix_numpy))


def test_refresh_bands_recompute_a_moved_fibres_near_pairs_and_keep_its_far_ones_until_the_move_doubles():
    """refresh_bands = 2 (bands: under 2 L, 2-4 L, beyond 4 L): a fibre moved 1.5 refresh gets its
    pairs within 2 L again and keeps the others; moved on to 2.5 refresh from the start, its 2-4 L
    pairs too; a turn past refresh recomputes every band."""
    x = np.array([[0.0, 0.0, 0.0], [1.2, 0.0, 0.0], [3.0, 0.0, 0.0], [6.0, 0.0, 0.0]])
    p = _unit([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [1.0, 1.0, 0.0], [0.0, 1.0, 1.0]])
    refresh = 0.01
    state = _state([0.0, 0.0, 20.0], x, p)
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 4, kernel=False, refresh=refresh, refresh_bands=2)
    forces = _weight_column(4)
    mobility.apply(state, np.arange(4), forces)
    def reference():
        other = hydro.Hydrodynamic(ASPECT, SIGMA, 4, kernel=False)
        other.apply(state, np.arange(4), forces)
        return other._stresslet_matrix
    def stale():                          # the entries (alpha, beta) that differ from a fresh computation
        return {(a, b) for a in range(4) for b in range(4)
                if abs(mobility._stresslet_matrix[a, b] - reference()[a, b]) > 1e-13}
    state.centres[0] += [0.0, 1.5 * refresh, 0.0]
    mobility.apply(state, np.arange(4), forces)
    assert stale() == {(0, 2), (2, 0), (0, 3), (3, 0)}          # 3 and 6 L away: kept
    state.centres[0] += [0.0, 1.0 * refresh, 0.0]               # 2.5 refresh from the start
    mobility.apply(state, np.arange(4), forces)
    assert stale() == {(0, 3), (3, 0)}                          # 6 L away: kept until 4 refresh
    state.directions[0] = _unit(state.directions[0] + [1.5 * refresh, 0.0, 0.0])
    mobility.apply(state, np.arange(4), forces)
    assert stale() == set()


def test_effective_mobility_is_symmetric_to_the_quadrature_error_and_positive_definite():
    """Reciprocity: the Schur complement of a symmetric grand mobility is symmetric; with
    Simpson's rule its asymmetry is the quadrature error (~1e-3 of the entries at 1 L); every
    eigenvalue of the symmetric part is positive (dissipation W . U >= 0)."""
    n = 8
    state = _cluster(n, seed=7, box=2.0)
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, n, kernel=False)
    matrix = mobility.apply(state, np.arange(n), np.eye(3 + 6 * n))
    # in the coordinates (F, T) the operator is symmetric; (F, m) -> (U, pdot) keeps that
    asymmetry = np.max(np.abs(matrix - matrix.T)) / np.max(np.abs(matrix))
    assert asymmetry < 5e-3
    exact = hydro.Hydrodynamic(ASPECT, SIGMA, n, intervals=(200, 200), kernel=False)
    precise = exact.apply(state, np.arange(n), np.eye(3 + 6 * n))
    assert np.max(np.abs(precise - precise.T)) / np.max(np.abs(precise)) < asymmetry / 20
    values = np.linalg.eigvalsh(0.5 * (matrix + matrix.T))
    # p-components of m give no torque: one zero mode per fibre; the rest positive
    assert np.sum(np.abs(values) < 1e-12 * values.max()) == n
    assert values.min() > -1e-12 * values.max()


def test_far_distance_makes_distant_pairs_point_multipoles_and_leaves_near_pairs_exact():
    state = _cluster(6, seed=8, box=6.0)
    forces = np.random.default_rng(9).standard_normal((3 + 36, 2))
    exact = hydro.Hydrodynamic(ASPECT, SIGMA, 6, kernel=False).apply(state, np.arange(6), forces)
    above_all = hydro.Hydrodynamic(ASPECT, SIGMA, 6, kernel=False, far_distance=50.0)
    assert np.array_equal(above_all.apply(state, np.arange(6), forces), exact)
    approximate = {}
    for kernel in (False, True):
        mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 6, kernel=kernel, far_distance=1.5)
        approximate[kernel] = mobility.apply(state, np.arange(6), forces)
    assert np.allclose(approximate[True], approximate[False], rtol=0, atol=1e-13 * np.max(np.abs(exact)))
    difference = np.max(np.abs(approximate[False] - exact)) / np.max(np.abs(exact))
    assert 1e-6 < difference < 0.05


def test_scene_selects_the_hydrodynamic_mobility_and_its_knobs():
    scene = load_scene("default", ["physics.hydrodynamics=true", "numerics.hydro_intervals_far=4",
                                   "numerics.hydro_outer=\"simpson\"", "fibres.concentration=0.01"])
    mobility = for_scene(scene, 3)
    assert isinstance(mobility, hydro.Hydrodynamic)
    assert mobility.intervals == (10, 4) and mobility.outer == "simpson"
    assert isinstance(mobility.projection, IsolatedBodies)
    assert isinstance(for_scene(load_scene("default"), 3), IsolatedBodies)


def test_blas_threads_of_the_stresslet_solve_are_a_scene_key_and_change_only_the_rounding(monkeypatch):
    from threadpoolctl import threadpool_info

    scene = load_scene("default", ["physics.hydrodynamics=true", "numerics.hydro_blas_threads=2"])
    assert for_scene(scene, 3).threads == 2 and for_scene(load_scene("default", ["physics.hydrodynamics=true"]), 3).threads == 1
    state = _cluster(40, seed=3, box=4.0)
    forces = np.random.default_rng(4).standard_normal((3 + 6 * 40, 3))
    results, seen = {}, {}
    for threads in (1, 2):
        mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 40, kernel=False, threads=threads)
        solve = mobility._stresslets

        def counting(*args, _solve=solve, _threads=threads, **kwargs):
            seen[_threads] = {info["num_threads"] for info in threadpool_info() if info["user_api"] == "blas"}
            return _solve(*args, **kwargs)

        monkeypatch.setattr(mobility, "_stresslets", counting)
        results[threads] = mobility.apply(state, np.arange(40), forces)
    assert seen == {1: {1}, 2: {2}}
    scale = np.max(np.abs(results[1]))
    assert np.allclose(results[2], results[1], rtol=0, atol=1e-13 * scale)


@pytest.mark.parametrize("overrides, needle", [
    (["physics.hydrodynamics=true", "fibres.pinned=true"], "pinned"),
    (["physics.hydrodynamics=true", "physics.friction=0.4"], "friction"),
    (["numerics.hydro_intervals_near=7"], "even"),
    (["numerics.hydro_outer=\"gauss\""], "unknown outer rule"),
    (["numerics.hydro_far_distance=1.2"], "beyond one fibre length"),
])
def test_unsupported_hydrodynamic_scenes_are_refused_with_one_line(overrides, needle):
    with pytest.raises(SceneError) as error:
        load_scene("default", overrides)
    assert needle in str(error.value) and "\n" not in str(error.value)


def test_dense_hydrodynamic_run_keeps_the_invariants():
    """nL^3 = 3 in a 2 x 2 x 16 column (192 fibres, all moving): no crossing, sphere-fibre gap
    >= 0, normal forces >= 0, and the weight's power W . U_sph > 0 at every step (with the
    contacts doing no work it is the whole dissipation)."""
    scene = load_scene("default", ["physics.hydrodynamics=true", "fibres.concentration=3", "column.width=2",
                                   "column.depth=2", "column.height=16", "sphere.start_height=0.3",
                                   "scene.seed=2"])
    checker = InvariantChecker()
    simulation = Simulation(scene, observers=(checker,))
    checker.start(simulation.model, simulation.state)
    contacts = 0
    for _ in range(60):
        report = simulation.step()
        checker.step(simulation.model, simulation.state, report)
        contacts += len(report.forces)
        assert report.sphere_velocity[2] < 0.0
        assert len(report.moving) > 100                    # every fibre moves in the flow
    assert contacts > 0
    assert checker.crossings == 0 and checker.negative_forces == 0 and not checker.nan
    assert checker.min_gap >= -1e-9


def test_summary_has_a_hydrodynamics_section_only_with_hydrodynamics():
    from tfibre.api import Summary

    common = ["fibres.concentration=0.3", "column.width=2", "column.depth=2", "column.height=16"]
    with_hydro = Simulation(load_scene("default", common + ["physics.hydrodynamics=true"])).run()
    section = with_hydro["hydrodynamics"]
    assert with_hydro["status"] == "completed"
    assert with_hydro["fibre_count"] == 19
    assert section["pair_computations"] == with_hydro["steps"]            # once per configuration
    assert section["pair_blocks"] >= with_hydro["steps"] * 19 * 18        # every ordered pair each time
    assert section["stresslet_factorizations"] == section["pair_computations"]
    assert Summary.from_dict(with_hydro).to_dict() == with_hydro
    without = Simulation(load_scene("default", common)).run()
    assert "hydrodynamics" not in without and Summary.from_dict(without).hydrodynamics is None


def test_a_stresslet_solve_that_misses_its_tolerance_stops_the_run_as_solver_failed():
    scene = load_scene("default", ["physics.hydrodynamics=true", "fibres.concentration=0.3", "column.width=2",
                                   "column.depth=2", "column.height=16", "numerics.hydro_tolerance=1e-300"])
    summary = Simulation(scene).run()
    assert summary["status"] == "solver_failed"
    assert "stresslet system" in summary["message"] and "\n" not in summary["message"]
    assert summary["drag_coefficient"] is None


@pytest.mark.parametrize("refresh", [0.0, 0.03])
def test_a_pickled_hydrodynamic_mobility_continues_bit_for_bit_and_small(refresh):
    """Checkpoints pickle the Simulation: the mobility leaves out what the next configuration
    recomputes (everything at refresh 0), and gives the same results as one never pickled."""
    import pickle

    state = _cluster(40, seed=12, box=3.0)
    forces = np.random.default_rng(13).standard_normal((3 + 6 * 40, 3))
    kept = hydro.Hydrodynamic(ASPECT, SIGMA, 40, refresh=refresh)
    kept.apply(state, np.arange(40), forces)
    data = pickle.dumps(kept)
    copy = pickle.loads(data)
    if refresh == 0.0:
        assert len(data) < 20_000                        # 40 x 40 x 7 doubles would be 90 kB
    for move in (0.0, 0.05):
        state.centres[3] += move
        assert np.array_equal(copy.apply(state, np.arange(40), forces), kept.apply(state, np.arange(40), forces))


@pytest.mark.parametrize("along", [0.2, 0.5])
def test_the_hydrodynamic_single_encounter_demo_moves_as_the_engines_mobility_with_one_fibre(along):
    """demos/hydro_encounter.py writes the one-sphere-one-fibre motion out from the
    sphere-fibre integrals; under the weight and a contact force (side, lambda = 0.2, and an
    end, lambda = 0.5) it gives the velocities of hydro.Hydrodynamic with one fibre."""
    from demo_loader import demo_module

    module = demo_module("hydro_encounter")
    encounter = module.HydroEncounter(SIGMA, ASPECT)
    direction = _unit([0.3, -0.5, 0.8])
    centre = np.array([0.1, 0.2, -0.3])
    normal = _unit(np.cross(direction, [1.0, 0.0, 0.0]))
    sphere = centre + along * direction + (0.5 * SIGMA + 1e-3) * normal
    state = _state(sphere, centre, direction)
    mobility = hydro.Hydrodynamic(ASPECT, SIGMA, 1, kernel=False)
    forces = np.zeros((9, 2))
    forces[2, 0] = -3.0 * math.pi * SIGMA                            # the weight
    forces[0:3, 1], forces[3:6, 1], forces[6:9, 1] = normal, -normal, -along * normal   # contact: N, sum lambda N
    expected = mobility.apply(state, np.array([0]), forces)
    coupling = encounter.coupling(sphere, centre, direction)
    zero = np.zeros(3)
    for column, (sphere_force, fibre_force, torque) in enumerate(
            [(encounter.weight, zero, zero), (normal, -normal, np.cross(direction, -along * normal))]):
        got = np.concatenate(encounter.motion(coupling, direction, sphere_force, fibre_force, torque))
        np.testing.assert_allclose(got, expected[:, column], rtol=1e-11, atol=1e-13 * np.max(np.abs(expected)))
    assert abs(expected[2, 0] + 1.0) > 1e-3        # the fibre changes the sphere's fall: the coupling is tested


def test_the_hydrodynamic_single_encounter_demo_draws_vertical_fibres_at_the_isotropic_offsets():
    """`--orientation vertical` (Fig. 8's fibres) keeps each encounter's offset and gives the
    z axis; an encounter whose vertical fibre sits inside the sphere's path touches it
    and delays the sphere."""
    from demo_loader import demo_module

    module = demo_module("hydro_encounter")
    for index in range(5):
        offset, direction = module.draw(7, 0, index, 0.0, 0.75)
        vertical_offset, vertical = module.draw(7, 0, index, 0.0, 0.75, "vertical")
        assert np.array_equal(offset, vertical_offset)
        assert np.array_equal(vertical, [0.0, 0.0, 1.0]) and not np.array_equal(direction, vertical)
    weight, delay, contact_time, contacts = module.HydroEncounter(SIGMA, ASPECT).run(
        np.array([0.05, 0.0]), np.array([0.0, 0.0, 1.0]), 2.0)
    assert contacts >= 1 and contact_time > 0.0 and delay > 0.0 and weight > 0.0
