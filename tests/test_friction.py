"""Coulomb friction (section 6): the frictional solve, its invariants, and exact single-contact answers."""

import math
from pathlib import Path

import numpy as np
import pytest

from tfibre import friction as fr
from tfibre import theory
from tfibre.engine import Counters, Simulation
from tfibre.invariants import InvariantChecker
from tfibre.observables import crossing_time
from tfibre.scene import load_scene
from tfibre.solver import solve_contacts, solve_lcp


def _check_coulomb(A, q, chi, result, tolerance=1e-8):
    """Every condition of (6.1)-(6.4) at a solution, on the rates w = A F + q."""
    force, rate = result.force, result.rate
    scale = max(float(np.max(np.abs(q))), 1.0)
    normal, tangent = force[:, 0], force[:, 1:]
    chi = np.broadcast_to(np.asarray(chi, np.float64), normal.shape)      # one for all, or per contact
    size = np.linalg.norm(tangent, axis=1)
    slip = np.linalg.norm(rate[:, 1:], axis=1)
    assert np.all(normal >= 0.0)
    assert np.all(rate[:, 0] >= -tolerance * scale)
    assert np.all(np.abs(normal * rate[:, 0]) <= tolerance * scale * max(1.0, normal.max()))
    assert np.all(size <= chi * normal * (1 + 1e-14) + 1e-300)               # (6.3), exactly
    sticking = normal > 0.0
    sticking &= ~result.sliding
    assert np.all(slip[sticking] <= max(1e-7, math.sqrt(2.0) * tolerance) * scale)   # (6.2): |Phi_t| per component
    sliding = result.sliding
    if np.any(sliding):                # (6.4) to the tolerance: the slip across T is |Phi_t|'s part
        assert size[sliding] == pytest.approx(chi[sliding] * normal[sliding], rel=1e-9)
        along = np.einsum("ij,ij->i", rate[sliding, 1:], tangent[sliding]) / size[sliding] ** 2
        across = rate[sliding, 1:] - along[:, None] * tangent[sliding]
        assert np.all(np.linalg.norm(across, axis=1) <= math.sqrt(2.0) * tolerance * scale)
    # where the slip fixes the direction to 1e-7 (tolerance / slip), the friction is along it exactly
    slides = sliding & (slip > 1e-9) & (1e-7 * slip > math.sqrt(2.0) * tolerance * scale)
    if np.any(slides):
        expected = -chi[slides, None] * normal[slides, None] * rate[slides, 1:] / slip[slides, None]
        assert np.allclose(tangent[slides], expected, rtol=1e-7, atol=1e-9 * scale)
    assert np.all(-np.einsum("ij,ij->i", tangent, rate[:, 1:]) >= -1e-9 * scale)   # dissipates


def _random_problem(seed, contacts):
    rng = np.random.default_rng(seed)
    B = rng.normal(size=(3 * contacts, 3 * contacts + 4))
    A = B @ B.T / (3 * contacts) + 0.05 * np.eye(3 * contacts)
    q = rng.normal(size=3 * contacts)
    q[0::3] -= 0.5                     # most contacts closing
    return A, q


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("chi", [0.05, 0.4, 1.5])
def test_coulomb_solve_meets_every_friction_condition(seed, chi):
    A, q = _random_problem(seed, 5)
    result = fr.solve_coulomb(A, q, chi, tolerance=1e-11, regularization=1e-12)
    _check_coulomb(A, q, chi, result)
    assert result.residual <= 1e-11
    assert not result.fallback


def test_coulomb_solve_with_zero_friction_is_the_frictionless_lcp():
    A, q = _random_problem(11, 6)
    result = fr.solve_coulomb(A, q, 0.0, tolerance=1e-12, regularization=1e-12)
    lcp = solve_lcp(A[0::3, 0::3], q[0::3], tolerance=1e-12, regularization=1e-12)
    assert np.all(result.force[:, 1:] == 0.0)
    assert np.allclose(result.force[:, 0], lcp.force, rtol=1e-9, atol=1e-12)


def test_newton_matrix_is_the_derivative_of_the_alart_curnier_function():
    rng = np.random.default_rng(3)
    A, q = _random_problem(3, 4)
    chi = 0.4
    rho = 1.0 / np.diag(A).reshape(-1, 3).mean(axis=1)
    force = rng.normal(size=(4, 3)) + np.array([1.0, 0.0, 0.0])
    rate = (A @ force.ravel() + q).reshape(-1, 3)
    _, pieces = fr._alart_curnier(force, rate, rho, chi)
    G = fr._newton_matrix(A, rho, chi, pieces)
    h = 1e-7
    for _ in range(5):
        direction = rng.normal(size=(4, 3))

        def phi(f):
            return fr._alart_curnier(f, (A @ f.ravel() + q).reshape(-1, 3), rho, chi)[0].ravel()
        numeric = (phi(force + h * direction) - phi(force - h * direction)) / (2 * h)
        assert np.allclose(G @ direction.ravel(), numeric, rtol=1e-6, atol=1e-7)


def _engine_system(chi=0.4, contacts=4):
    """A real contact system from a dense frictional run: the first step with `contacts` or more."""
    scene = load_scene("default", ["column.height=16", "fibres.concentration=5", f"physics.friction={chi}"])
    simulation = Simulation(scene)
    for _ in range(3000):
        simulation.step()
        state = simulation.state
        if len(state.contacts) >= contacts:
            cluster = state.contacts.sphere_cluster()
            movers = simulation.mobility.movers(state, cluster)
            from tfibre.constraints import rows_on
            rows = rows_on(state, movers)
            system = fr.assemble_frictional(simulation.model, state, rows, movers, simulation.mobility)
            free = simulation.mobility.free_velocity(state, movers)
            q = (system.jacobian @ free).ravel()
            return system.delassus, q
    raise AssertionError("no step with enough contacts")


def test_coulomb_solve_finds_the_same_state_from_any_start():
    """chi_s = chi_d: the state is unique; Newton from the LCP, from zero, from rest at the cone's
    rim and from random forces, and Gauss-Seidel, all end on it."""
    A, q = _engine_system()
    count = len(q) // 3
    chi = 0.4
    reference = fr.solve_coulomb(A, q, chi, tolerance=1e-12, regularization=1e-12)
    _check_coulomb(A, q, chi, reference)
    rng = np.random.default_rng(0)
    starts = [np.zeros((count, 3)), np.tile([10.0, 4.0, 0.0], (count, 1))]
    starts += [np.abs(rng.normal(size=(count, 3))) * [5.0, 1.0, 1.0] for _ in range(4)]
    scale = max(1.0, float(np.max(np.abs(reference.force))))
    for start in starts:
        other = fr.solve_coulomb(A, q, chi, tolerance=1e-12, regularization=1e-12, initial=start)
        assert np.allclose(other.force, reference.force, rtol=0, atol=1e-7 * scale)
    A_reg = A + 1e-12 * np.mean(np.diag(A)) * np.eye(len(q))
    relaxed = fr._gauss_seidel(A_reg, q, chi, np.zeros((count, 3)), 4000)
    assert np.allclose(relaxed, reference.force, rtol=0, atol=1e-5 * scale)


def test_zero_friction_through_the_frictional_solve_gives_the_frictionless_velocities():
    scene = load_scene("default", ["column.height=16", "fibres.concentration=5"])
    simulation = Simulation(scene)
    compared = 0
    for _ in range(700):
        state = simulation.state
        if len(state.contacts):
            a = solve_contacts(simulation.model, state.copy(), simulation.mobility, scene.numerics, Counters())
            b = fr.solve_frictional_contacts(simulation.model, state.copy(), simulation.mobility,
                                             scene.numerics, Counters())
            assert np.allclose(a.velocities.sphere, b.velocities.sphere, rtol=0, atol=1e-9)
            assert np.array_equal(a.velocities.moving, b.velocities.moving)
            assert np.allclose(a.velocities.fibre, b.velocities.fibre, rtol=0, atol=1e-9)
            assert np.allclose(a.velocities.spin, b.velocities.spin, rtol=0, atol=1e-9)
            assert np.allclose(b.velocities.sphere_spin, 0.0, atol=1e-12)
            assert np.all(b.friction == 0.0)
            compared += 1
        simulation.step()
    assert compared > 50


def test_frictional_dense_run_keeps_every_invariant():
    scene = load_scene("default", ["column.height=16", "fibres.concentration=5", "physics.friction=0.4"])
    checker = InvariantChecker()
    summary = Simulation(scene, observers=(checker,)).run()
    assert summary["status"] == "completed"
    assert checker.crossings == 0 and not checker.nan and checker.negative_forces == 0
    assert checker.min_gap >= -1e-9
    assert checker.max_upward_speed <= 1e-9 and checker.max_rise <= 1e-9   # W.U = dissipation >= 0
    assert checker.max_friction_ratio <= 1.0 + 1e-12                       # (6.3)
    assert checker.min_friction_dissipation >= 0.0                         # sliding: exactly
    assert checker.max_sticking_slip <= scene.numerics.friction_tolerance   # sticking: to the solve's tolerance
    assert checker.sliding > 0 and checker.max_misalignment <= 1e-9        # (6.4)
    counts = summary["friction"]
    assert counts["solves"] >= summary["steps"]
    assert counts["stick_to_slip"] > 0 and counts["slip_to_stick"] > 0
    assert counts["gauss_seidel_fallbacks"] == 0


def test_summary_reports_friction_only_when_the_scene_has_it():
    plain = Simulation(load_scene("default", ["column.height=16", "fibres.concentration=0"])).run()
    assert "friction" not in plain
    rough = Simulation(load_scene("default", ["column.height=16", "fibres.concentration=0",
                                              "physics.friction=0.4"])).run()
    assert rough["friction"]["solves"] == rough["steps"] and rough["drag_coefficient"] == plain["drag_coefficient"]


def test_a_frictional_solve_that_does_not_converge_stops_the_run(monkeypatch):
    monkeypatch.setattr(fr, "GAUSS_SEIDEL_SWEEPS", 1)
    monkeypatch.setattr(fr, "PROXIMAL_ITERATIONS", 1)
    monkeypatch.setattr(fr, "WARM_PROXIMAL_ITERATIONS", 1)
    scene = load_scene("default", ["column.height=16", "fibres.concentration=5", "physics.friction=0.4",
                                   "numerics.friction_iterations=1"])
    summary = Simulation(scene).run()
    assert summary["status"] == "solver_failed"
    assert "frictional contact solve did not converge" in summary["message"]
    assert summary["drag_coefficient"] is None


NEARLY_INDETERMINATE_LOOP = Path(__file__).parent / "data" / "friction-loop-n24.npz"
"""The contact system at which `tfibre run` of an 8 x 8 x 32 column at nL^3 = 24, sigma = 0.5,
chi = 0.4, scene.seed = 3 stopped solver_failed at t = 51.92 before the proximal point fallback:
10 contacts, three of them a triangle of fibres whose 9 rows span three modes of A with
eigenvalues 2e-13 to 2.4e-12 (A's largest: 3.7)."""


def test_a_nearly_indeterminate_loop_that_newton_cannot_solve_is_solved_by_the_proximal_fallback(monkeypatch):
    data = np.load(NEARLY_INDETERMINATE_LOOP)
    A, q, chi = data["matrix"], data["free_rate"], data["friction"]
    options = dict(tolerance=0.1 * float(data["tolerance"]), regularization=float(data["regularization"]),
                   initial=data["initial"])           # a tenth of the run's tolerance (1e-7)
    assert np.sum(np.linalg.eigvalsh(A) < 1e-12 * np.linalg.eigvalsh(A).max()) == 3
    with monkeypatch.context() as without:
        without.setattr(fr, "PROXIMAL_ITERATIONS", 0)
        without.setattr(fr, "WARM_PROXIMAL_ITERATIONS", 0)
        with pytest.raises(fr.FrictionError, match="did not converge"):
            fr.solve_coulomb(A, q, chi, **options)
    result = fr.solve_coulomb(A, q, chi, **options)
    assert result.proximal
    assert result.residual <= options["tolerance"]
    # (6.1)-(6.4) to the solve's tolerance: the triangle slides at ~5e-7 U0, so its sliding
    # direction is fixed only to tolerance / slip (the residual of (6.4) is the slip across T)
    tolerance, force, rate = options["tolerance"], result.force, result.rate
    normal, tangent, slip = force[:, 0], force[:, 1:], rate[:, 1:]
    speed = np.linalg.norm(slip, axis=1)
    assert np.all(normal >= 0.0) and np.all(rate[:, 0] >= -tolerance)
    assert np.all(np.abs(normal * rate[:, 0]) <= tolerance * max(1.0, normal.max()))
    assert np.all(np.linalg.norm(tangent, axis=1) <= chi * normal * (1 + 1e-14))              # (6.3), exactly
    sticking = (normal > 0.0) & ~result.sliding
    assert np.all(speed[sticking] <= math.sqrt(2.0) * tolerance)                               # (6.2)
    sliding = result.sliding
    assert np.linalg.norm(tangent[sliding], axis=1) == pytest.approx(chi[sliding] * normal[sliding], rel=1e-9)
    across = slip[sliding] - np.einsum("ij,ij->i", slip[sliding], tangent[sliding])[:, None] * tangent[sliding] \
        / np.einsum("ij,ij->i", tangent[sliding], tangent[sliding])[:, None]
    assert np.all(np.linalg.norm(across, axis=1) <= math.sqrt(2.0) * tolerance)                # (6.4)
    assert np.all(np.einsum("ij,ij->i", tangent, slip) <= 0.0)                                 # dissipates
    loop = [3, 5, 6]                     # the triangle: all three slide, at rates near the run's tolerance
    assert np.all(sliding[loop]) and np.all(speed[loop] < 1e-5)


JAMMED_CLUSTER = Path(__file__).parent / "data" / "friction-jam-n48.npz"
"""A contact system of an 8 x 8 x 32 column at nL^3 = 48, sigma = 0.5, chi = 0.4, scene.seed = 1,
with the step's warm start: 44 contacts, 35 sliding at the solution, A with 6 null modes
(loops of fibres); the first minutes of that run were such systems, half of them solved only
by Gauss-Seidel's 500 sweeps after Newton stalled (575 iterations a solve)."""


def _jammed_cluster():
    data = np.load(JAMMED_CLUSTER)
    return data["matrix"], data["free_rate"], data["friction"], dict(
        tolerance=float(data["tolerance"]), regularization=float(data["regularization"]), initial=data["initial"])


def test_a_jam_that_newton_cannot_solve_from_the_last_forces_is_solved_by_the_proximal_point_from_them(monkeypatch):
    A, q, chi, options = _jammed_cluster()
    count = len(q) // 3
    A_reg = A + options["regularization"] * np.mean(np.diag(A)) * np.eye(3 * count)
    rho = 1.0 / np.diag(A).reshape(count, 3).mean(axis=1)
    *_, converged = fr._newton(A_reg, q, rho, chi, options["initial"].copy(), options["tolerance"], 1.0,
                               fr.WARM_ITERATIONS)
    assert not converged                                       # Newton stalls on the loops' null modes
    result = fr.solve_coulomb(A, q, chi, **options)
    assert result.proximal and not result.fallback and result.iterations < 100
    _check_coulomb(A, q, chi, result, tolerance=options["tolerance"])
    with monkeypatch.context() as before:                      # the order before: LCP start, Gauss-Seidel
        before.setattr(fr, "WARM_PROXIMAL_ITERATIONS", 0)
        old = fr.solve_coulomb(A, q, chi, **options)
    assert old.fallback and old.iterations > fr.GAUSS_SEIDEL_SWEEPS
    # the same motion: rates within 4.2e-6 U0 of each other (the near-null modes' slow slip is
    # fixed only to residual / eigenvalue); the loops' internal forces differ (they move nothing)
    assert np.allclose(old.rate, result.rate, rtol=0, atol=1e-5)


def test_the_sparse_coulomb_solve_is_the_dense_one():
    """A held sparse (scipy.sparse): Newton's G has the dense one's entries, and the solve takes
    the same iterations to the same rates, on the jammed cluster and on random problems."""
    import scipy.sparse

    problems = [_jammed_cluster()]
    for seed in range(3):
        A, q = _random_problem(seed, 30)
        problems.append((A, q, np.full(30, 0.4), dict(tolerance=1e-10, regularization=1e-10)))
    for A, q, chi, options in problems:
        count = len(q) // 3
        force = np.abs(np.random.default_rng(1).normal(size=(count, 3)))
        rho = 1.0 / np.diag(A).reshape(count, 3).mean(axis=1)
        _, pieces = fr._alart_curnier(force, (A @ force.ravel() + q).reshape(-1, 3), rho, chi)
        dense_G = fr._newton_matrix(A, rho, chi, pieces)
        sparse_G = fr._newton_matrix(scipy.sparse.csr_matrix(A), rho, chi, pieces)
        assert scipy.sparse.issparse(sparse_G)
        assert np.allclose(sparse_G.toarray(), dense_G, rtol=1e-14, atol=1e-15 * np.abs(dense_G).max())
        dense = fr.solve_coulomb(A, q, chi, **options)
        sparse = fr.solve_coulomb(scipy.sparse.csr_matrix(A), q, chi, **options)
        assert sparse.iterations == dense.iterations and sparse.proximal == dense.proximal
        assert np.allclose(sparse.rate, dense.rate, rtol=0, atol=1e-12)
        assert np.array_equal(sparse.sliding, dense.sliding)
        _check_coulomb(A, q, chi, sparse, tolerance=max(options["tolerance"], 1e-8))


# ---------------------------------------------------------------- exact single-contact answers

def _inclined_fibre_run(tmp_path, beta, chi):
    """A sphere (sigma = 0.5) dropped onto a pinned fibre inclined at beta, in its vertical plane:
    (theory prediction, [(U.e, U.n, N, F.e, omega.(n ^ e), sliding)] of every step in contact)."""
    sigma = 0.5
    direction = np.array([math.cos(beta), 0.0, -math.sin(beta)])          # e, downhill
    normal = np.array([math.sin(beta), 0.0, math.cos(beta)])              # n, up from the fibre
    config = tmp_path / "inclined.toml"
    config.write_text(f"fibres = [[3.0, 2.0, 8.0, {float(direction[0])!r}, 0.0, {float(direction[2])!r}]]\n"
                      f"sphere_position = [3.0, 2.0, 9.0]\n")
    scene = load_scene(None, [f'fibres.configuration="{config}"', "fibres.pinned=true", f"sphere.diameter={sigma}",
                              "column.width=6", "column.depth=4", "column.height=16",
                              f"physics.friction={chi}"])
    seen = []

    class Watch:
        def start(self, model, state): pass
        def finish(self, *args): pass

        def step(self, model, state, report):
            along = (state.sphere_position - np.array([3.0, 2.0, 8.0])) @ direction
            if len(report.forces) == 1 and report.forces[0] > 0 and abs(along) < 0.45:   # on the side
                U, F = report.sphere_velocity, report.friction[0]
                seen.append((U @ direction, U @ normal, report.forces[0], F @ direction,
                             report.sphere_spin @ np.cross(normal, direction), bool(report.sliding[0])))

    Simulation(scene, observers=(Watch(),)).run()
    return theory.inclined_fibre_motion(sigma, beta, chi), np.array(seen)


@pytest.mark.parametrize("chi, regime", [(0.4, "sticking"), (0.2, "sliding")])
def test_sphere_on_an_inclined_pinned_fibre_rolls_or_slides_as_derived(tmp_path, chi, regime):
    """tan(30 deg) = 0.577: below 7 chi/4 = 0.7 it rolls without slip at (3/7) sin(beta),
    above 7 chi/4 = 0.35 it slides at sin(beta) - chi cos(beta) (tfibre.theory)."""
    exact, seen = _inclined_fibre_run(tmp_path, math.radians(30.0), chi)
    assert exact.regime == regime
    assert len(seen) > 20
    steady = seen[2:]                             # the first steps still close the contact's gap
    assert np.allclose(steady[:, 0], exact.speed, rtol=1e-9)
    assert np.allclose(steady[:, 1], 0.0, atol=1e-9)
    assert np.allclose(steady[:, 2], exact.normal_force, rtol=1e-9)
    assert np.allclose(steady[:, 3], exact.tangential_force, rtol=1e-9)
    assert np.allclose(steady[:, 4], exact.angular_velocity, rtol=1e-9)
    assert np.all(steady[:, 5] == (regime == "sliding"))


def _round_fibre_time(tmp_path, chi, max_step, integrator):
    """Time at which a sphere dropped 30 degrees off-centre onto a pinned horizontal fibre
    reaches z = 7 (the fibre at z = 8), and theory's (as test_engine's frictionless case)."""
    sigma, theta0 = 0.5, math.radians(30.0)
    radius = sigma / 2
    config = tmp_path / f"round-{chi}-{max_step}-{integrator}.toml"
    config.write_text(f"fibres = [[2.0, 2.0, 8.0, 0.0, 1.0, 0.0]]\n"
                      f"sphere_position = [{2 + radius * math.sin(theta0)!r}, 2.0, 9.0]\n")
    scene = load_scene(None, [f'fibres.configuration="{config}"', "fibres.pinned=true", f"sphere.diameter={sigma}",
                              "column.width=4", "column.depth=4", "column.height=16",
                              f"numerics.max_step={max_step}", "numerics.contact_turn=0",
                              f"numerics.integrator={integrator}", f"physics.friction={chi}"])
    simulation = Simulation(scene)
    summary = simulation.run()
    assert summary["status"] == "completed"
    assert summary["friction"]["stick_to_slip"] == 1 and summary["friction"]["slip_to_stick"] == 0
    times, positions, _, _ = simulation.trajectory.arrays()
    exact = 2.0 + theory.pinned_fibre_slide_time_with_friction(sigma, theta0, chi) - radius * math.cos(theta0)
    return crossing_time(times, 9.0 - positions[:, 2], 2.0), exact


def test_time_round_a_pinned_fibre_with_friction_converges_to_the_derived_one(tmp_path):
    """chi = 0.5: the sphere pivots (sticks) up to atan(7/8) = 41 degrees, then slides off."""
    errors = {}
    for integrator in ("euler", "midpoint"):
        for max_step in (0.02, 0.01):
            got, exact = _round_fibre_time(tmp_path, 0.5, max_step, integrator)
            errors[integrator, max_step] = abs(got - exact)
    assert 1.8 < errors["euler", 0.02] / errors["euler", 0.01] < 2.3          # first order
    assert errors["midpoint", 0.02] / errors["midpoint", 0.01] > 2.2          # towards second order
    assert errors["midpoint", 0.01] < 1e-4 < errors["euler", 0.01]


# ---------------------------------------------------------------- recordings

def test_recording_shows_stick_or_slip_per_contact_and_the_friction_arrows(tmp_path):
    from tfibre.record import Recorder, read_frames
    from tfibre.record.reader import _open

    path = str(tmp_path / "friction.rrd")
    scene = load_scene("default", ["column.height=16", "fibres.concentration=5", "physics.friction=0.4"])
    forces = []

    class Collect:          # what the engine reported at each frame time
        def start(self, model, state): pass
        def finish(self, *args): pass
        def step(self, model, state, report):
            view = report.contacts
            forces.append((state.time, view.forces.copy(), np.linalg.norm(view.friction, axis=1), view.sliding.copy()))

    recorder = Recorder(path, 0.5)
    summary = Simulation(scene, observers=(recorder, Collect())).run()
    assert summary["status"] == "completed"
    assert _open(path).properties["friction"]
    frames = read_frames(path, np.arange(0.0, summary["sim_time"], 0.5))
    with_contacts = [f for f in frames if len(f.contacts)]
    assert with_contacts
    both = np.concatenate([f.contact_sliding for f in with_contacts])
    assert both.any() and not both.all()               # sliding and sticking contacts both shown
    for frame in with_contacts:
        assert frame.contact_friction.shape == frame.contact_forces.shape
        assert np.all(frame.contact_friction <= 0.4 * frame.contact_forces * (1 + 1e-6) + 1e-6)
        # the frame is the engine's state at its time
        time, normal, size, slides = min(forces, key=lambda row: abs(row[0] - frame.time))
        assert np.allclose(frame.contact_forces, normal, rtol=1e-5, atol=1e-6)
        assert np.allclose(frame.contact_friction, size, rtol=1e-5, atol=1e-6)
        assert np.array_equal(frame.contact_sliding, slides)
    plain = str(tmp_path / "plain.rrd")
    Simulation(load_scene("default", ["column.height=16"]), observers=(Recorder(plain, 0.5),)).run()
    assert not _open(plain).properties.get("friction")
    assert read_frames(plain, [1.0])[0].contact_sliding is None


def test_a_frictional_run_stopped_and_resumed_gives_the_uninterrupted_result(tmp_path):
    import signal

    from tfibre import api

    scene = api.load_scene("default", {"column.height": 16, "fibres.concentration": 3, "physics.friction": 0.4,
                                       "output.checkpoint_interval": 2.0})
    whole = api.run(scene)
    sim = api.simulation(scene, checkpoint=str(tmp_path / "run.ckpt"))

    def stop(report, state):
        if sim.steps == 300:
            sim.stop_request = signal.SIGTERM

    sim.observers.append(api.Callback(stop))
    assert api.finish(sim).status == "interrupted"
    resumed = api.resume(str(tmp_path / "run.ckpt"))
    a, b = whole.to_dict(), resumed.to_dict()
    a.pop("wall_seconds"), b.pop("wall_seconds")
    assert a == b and a["friction"]["stick_to_slip"] > 0


def test_friction_can_act_at_fibre_contacts_only_or_at_the_sphere_only():
    """physics.sphere_friction sets chi at the sphere's contacts apart from the fibres' ("auto":
    the same); with 0 there the sphere's contacts carry no friction and the sphere never turns."""
    seen = {"sphere": 0, "fibres": 0}

    class Watch:
        def start(self, model, state): pass
        def finish(self, *args): pass
        def step(self, model, state, report):
            if len(report.forces):
                at_sphere = report.force_pairs[:, 0] == -1
                assert np.all(report.friction[at_sphere] == 0.0)
                assert np.all(report.sphere_spin == 0.0)
                seen["sphere"] += int(np.count_nonzero(at_sphere & (report.forces > 0)))
                seen["fibres"] += int(np.count_nonzero(np.any(report.friction[~at_sphere] != 0.0, axis=1)))

    scene = load_scene("default", ["column.height=16", "fibres.concentration=5", "physics.friction=0.4",
                                   "physics.sphere_friction=0"])
    assert Simulation(scene, observers=(Watch(),)).run()["status"] == "completed"
    assert seen["sphere"] > 0 and seen["fibres"] > 0
    only_sphere = load_scene("default", ["column.height=16", "fibres.concentration=0",
                                         "physics.sphere_friction=0.4"])
    assert only_sphere.physics.frictional and "friction" in Simulation(only_sphere).run()
    assert load_scene("default", ["physics.friction=0.3"]).physics.sphere_contact_friction == 0.3
    with pytest.raises(Exception, match="physics.sphere_friction"):
        load_scene("default", ["physics.sphere_friction=-1"])


def test_a_large_frictional_system_held_as_blocks_gives_the_dense_products():
    """From SPARSE_FROM contacts the frictional system keeps J and M J^T as the frictionless
    engine's blocks (three rows a contact): its Delassus matrix, J v and M J^T f are the
    dense route's to rounding, and systems below SPARSE_FROM stay dense."""
    import scipy.sparse

    from tfibre.constraints import SPARSE_FROM, ContactBlocks, rows_on

    scene = load_scene("default", ["column.height=16", "column.width=4", "column.depth=4",
                                   "fibres.concentration=40", "physics.friction=0.4"])
    simulation = Simulation(scene)
    for _ in range(2000):
        simulation.step()
        state = simulation.state
        movers = simulation.mobility.movers(state, state.contacts.sphere_cluster())
        rows = rows_on(state, movers)
        if len(rows) >= SPARSE_FROM:
            break
    else:
        raise AssertionError("no step with SPARSE_FROM contacts")
    blocks = fr.assemble_frictional(simulation.model, state, rows, movers, simulation.mobility)
    dense = fr.assemble_frictional(simulation.model, state, rows[:SPARSE_FROM - 1], movers, simulation.mobility)
    assert isinstance(blocks.jacobian, ContactBlocks) and isinstance(dense.jacobian, np.ndarray)
    expanded = fr.FrictionalSystem(blocks.rows, blocks.bodies, blocks.gap, blocks.frames, blocks.cross_norm,
                                   blocks.jacobian.toarray(), blocks.spin_jacobian,
                                   blocks.mobility_jt.toarray(), blocks.spin_jt)
    reference = expanded.delassus
    assert np.allclose(blocks.delassus, reference, rtol=0, atol=1e-14 * np.max(np.abs(reference)))
    assert np.allclose(blocks.delassus, blocks.delassus.T, rtol=0, atol=1e-14 * np.max(np.abs(reference)))
    free = simulation.mobility.free_velocity(state, movers)
    assert np.allclose(blocks.jacobian @ free, expanded.jacobian @ free, rtol=0, atol=1e-13)
    force = np.random.default_rng(3).normal(size=3 * len(rows))
    assert np.allclose(blocks.mobility_jt @ force, expanded.mobility_jt @ force, rtol=0, atol=1e-13)
    # from SPARSE_FRICTION_FROM contacts the solve gets A sparse: the same entries, bit for bit
    assert blocks.coulomb_matrix is not None and dense.coulomb_matrix.shape == dense.delassus.shape
    with pytest.MonkeyPatch.context() as lower:
        lower.setattr(fr, "SPARSE_FRICTION_FROM", SPARSE_FROM)
        sparse = blocks.coulomb_matrix
    assert scipy.sparse.issparse(sparse)
    assert np.array_equal(sparse.toarray(), blocks.delassus)
    assert np.all(sparse.diagonal() > 0.0)


def test_the_one_contact_cone_projection_is_project_on_cone_bit_for_bit():
    """friction._project_one (Gauss-Seidel's, in Python floats) against the vectorized
    projection: inside, outside, at the apex, on the rim, with chi = 0, zero tangents and -0."""
    rng = np.random.default_rng(11)
    vectors = rng.normal(size=(4000, 3)) * rng.choice([1e-8, 1.0, 1e3], size=(4000, 1))
    vectors[:50, 1:] = 0.0
    vectors[50:100, 0] = -0.0
    chi = rng.choice([0.0, 0.1, 0.4, 1.0, 3.0], size=4000)
    rim = np.arange(100, 150)                          # |t| = chi n exactly (as rounding gives it)
    vectors[rim, 0] = np.abs(vectors[rim, 0])
    vectors[rim, 1:] *= (chi[rim] * vectors[rim, 0] / np.linalg.norm(vectors[rim, 1:], axis=1))[:, None]
    expected = fr.project_on_cone(vectors, chi)
    got = np.array([fr._project_one(*vector, mu) for vector, mu in zip(vectors.tolist(), chi.tolist())])
    assert np.array_equal(got.view(np.int64), expected.view(np.int64))


def test_gauss_seidel_is_the_vectorized_sweep_bit_for_bit():
    """The Gauss-Seidel fallback in Python floats gives the forces of the sweep written with
    NumPy per contact (its form before; benchmarks/lcp.py keeps it), bit for bit, with a
    friction coefficient per contact."""
    import importlib.util

    path = Path(__file__).resolve().parent.parent / "benchmarks" / "lcp.py"
    spec = importlib.util.spec_from_file_location("lcp_benchmark", path)
    benchmark = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(benchmark)
    A, q, force = benchmark.problem(12, seed=5)
    chi = np.random.default_rng(7).choice([0.0, 0.4, 1.0], size=12)
    expected = benchmark.numpy_sweep(A, q, chi, force, 7)
    got = fr._gauss_seidel(A, q, chi, force, 7)
    assert np.array_equal(got.view(np.int64), expected.view(np.int64))


LARGE_JAM = Path(__file__).parent / "data" / "friction-jam-n48-262.npz"
"""A contact system of the run of JAMMED_CLUSTER 820 s of wall time later (the sphere some 6 L
into the column): 262 contacts, A held sparse (786 x 786, 22 entries a row) with 67 null modes and
a slow mode near 2e-6 of its mean diagonal, with the step's warm start."""


def _large_jam():
    import scipy.sparse

    data = np.load(LARGE_JAM)
    A = scipy.sparse.csr_matrix((data["data"], data["indices"], data["indptr"]), shape=tuple(data["shape"]))
    return A, data["free_rate"], data["friction"], dict(
        tolerance=float(data["tolerance"]), regularization=float(data["regularization"]), initial=data["initial"])


def test_a_large_jam_is_solved_by_the_proximal_point_from_the_last_forces_without_the_fallbacks(monkeypatch):
    """Its proximal point from the last forces needs more than 400 Newton iterations (session 27's
    budget, after which the fallbacks took 3,134 in all): within WARM_PROXIMAL_ITERATIONS now.
    Skipping the warm Newton (newton_first=False) gives the same iterate, 12 iterations sooner.
    Stopped by a small budget, the proximal point goes on after the fallbacks where it stopped
    (its force and compliance), to the same iterate."""
    A, q, chi, options = _large_jam()
    result = fr.solve_coulomb(A, q, chi, **options)
    assert result.proximal and not result.fallback
    assert 400 < result.iterations <= fr.WARM_ITERATIONS + fr.WARM_PROXIMAL_ITERATIONS
    _check_coulomb(A.toarray(), q, chi, result, tolerance=options["tolerance"])
    skipped = fr.solve_coulomb(A, q, chi, newton_first=False, **options)
    assert skipped.iterations == result.iterations - fr.WARM_ITERATIONS
    assert np.array_equal(skipped.force, result.force)
    monkeypatch.setattr(fr, "WARM_PROXIMAL_ITERATIONS", 200)
    resumed = fr.solve_coulomb(A, q, chi, newton_first=False, **options)
    assert resumed.proximal and resumed.fallback          # the LCP's start and Gauss-Seidel ran between
    assert np.array_equal(resumed.force, result.force)


def test_block_assembly_of_newtons_matrix_and_the_shift_match_the_dense_ones():
    """G = B1 + B2 A block by block (BSR), as the dense G; with a diagonal block missing from A's
    pattern, the general sparse product; A + c I keeps a BSR A's pattern."""
    import scipy.sparse

    A, q = _random_problem(4, 12)
    A[9:12, :] = A[:, 9:12] = 0.0                   # contact 3 has no entries: no diagonal block
    count = len(q) // 3
    force = np.abs(np.random.default_rng(2).normal(size=(count, 3)))
    rho = 1.0 / np.maximum(np.diag(A).reshape(count, 3).mean(axis=1), 1e-3)
    _, pieces = fr._alart_curnier(force, (A @ force.ravel() + q).reshape(-1, 3), rho, 0.4)
    dense_G = fr._newton_matrix(A, rho, 0.4, pieces)
    for matrix in (A, A + np.eye(3 * count)):       # without and with every diagonal block
        expected = dense_G if matrix is A else fr._newton_matrix(matrix, rho, 0.4, pieces)
        blocks = fr._blocks(scipy.sparse.csr_matrix(matrix))
        assert (fr._csr_layout(blocks)[1] is None) == (matrix is A)
        G = fr._newton_matrix(blocks, rho, 0.4, pieces)
        assert np.allclose(G.toarray(), expected, rtol=1e-14, atol=1e-15 * np.abs(expected).max())
        shifted = fr._shift(blocks, 0.25)
        assert np.array_equal(shifted.toarray(), matrix + 0.25 * np.eye(3 * count))
    assert shifted.format == "bsr" and np.array_equal(shifted.indices, blocks.indices)
    assert np.allclose(fr._newton_step(G, q), np.linalg.solve(G.toarray(), q), rtol=1e-10, atol=1e-12)


def test_a_solve_that_needed_the_proximal_point_makes_the_next_one_skip_the_warm_newton(monkeypatch):
    """The engine passes `jammed` (a step's solve needed the proximal point for more than
    WARM_ITERATIONS Newton iterations) in its warm start to the next step's solves as
    newton_first=False."""
    from tfibre import solver

    monkeypatch.setattr(fr, "WARM_ITERATIONS", 0)    # Newton from the last forces cannot converge
    events = []
    solve, warm_start = fr.solve_coulomb, solver.ContactSolve.warm_start

    def watching(*args, **options):
        result = solve(*args, **options)
        events.append(("solve", options["newton_first"], options["initial"] is not None))
        return result

    def passing(self, fibre_count):
        start = warm_start(self, fibre_count)
        events.append(("warm start", start[2] if isinstance(start, tuple) else None))
        return start

    monkeypatch.setattr(fr, "solve_coulomb", watching)
    monkeypatch.setattr(solver.ContactSolve, "warm_start", passing)
    scene = load_scene("default", ["column.height=16", "fibres.concentration=5", "physics.friction=0.4",
                                   "numerics.max_wall_seconds=20"])
    Simulation(scene).run()
    jammed, checked = None, []
    for event in events:
        if event[0] == "warm start":
            jammed = event[1]
        elif event[2] and jammed is not None:        # a solve from the last step's forces
            assert event[1] == (not jammed)
            checked.append(jammed)
    assert len(checked) > 10 and any(checked) and not all(checked)


def test_the_gap_terms_part_in_the_range_of_a_drops_the_modes_below_the_cut_and_keeps_the_rest():
    """_in_range (the null space by MRRR) checked on the whole eigendecomposition. A constructed
    PSD matrix with a null space of 6: the projection on the other 24. The jammed cluster: 4
    exact null modes at 1e-16 of the largest eigenvalue and two loops at 1e-12 and 2e-12, the
    rest above 1e-3; the cut (1e-12 of the largest eigenvalue) falls inside that cluster of six,
    whose single eigenvectors are fixed only to 1e-16 / 1e-12 (any method's split of it is), so
    there the part removed lies in the six modes' span and the rest is kept, as sparse as dense."""
    import scipy.sparse

    rng = np.random.default_rng(5)
    B = rng.normal(size=(30, 24))
    A, _, _, _ = _jammed_cluster()
    for matrix, small in ((B @ B.T, 6), (A, 6)):
        values, vectors = np.linalg.eigh(matrix)
        relative = values / values.max()
        assert np.sum(relative < 1e-10) == small and np.all(relative[small:] > 1e-3)
        for _ in range(3):
            vector = np.zeros(len(matrix))
            vector[0::3] = rng.uniform(0.0, 0.1, len(matrix) // 3)
            for held in (matrix, scipy.sparse.csr_matrix(matrix)):
                projected = fr._in_range(held, vector)
                along, original = vectors.T @ projected, vectors.T @ vector
                assert np.allclose(along[small:], original[small:], rtol=0, atol=1e-12)     # kept
                if matrix is not A:
                    assert np.all(np.abs(along[:small]) <= 1e-12)                            # removed
                assert np.linalg.norm(along[:small]) < np.linalg.norm(original[:small])
                assert np.allclose(fr._in_range(held, projected), projected, rtol=0, atol=1e-12)
    assert np.array_equal(fr._in_range(np.zeros((6, 6)), np.ones(6)), np.zeros(6))
    assert np.array_equal(fr._in_range(np.eye(6), np.ones(6)), np.ones(6))
