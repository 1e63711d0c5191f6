"""The event-driven engine: exact limits, invariants on random runs, reproducibility, no-progress."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from tfibre import mobility
from tfibre.contacts import sphere_fibre_geometry
from tfibre.constraints import contact_geometry
from tfibre.engine import Simulation
from tfibre import theory
from tfibre.invariants import InvariantChecker
from tfibre.observables import path_displacements, sample_path
from tfibre.scene import load_scene


def _scene(*overrides, base="default"):
    return load_scene(base, list(overrides))


def test_isolated_sphere_falls_at_stokes_speed():
    summary = Simulation(_scene("fibres.concentration=0", "column.height=20")).run()
    assert summary["status"] == "completed"
    assert summary["drag_coefficient"] == pytest.approx(1.0, abs=1e-12)
    assert summary["sim_time"] == pytest.approx(summary["fall_distance"], rel=1e-12)
    assert summary["events"]["contact_made_sphere_fibre"] == 0


@pytest.mark.parametrize("seed", [4, 5])
def test_random_dense_run_keeps_every_invariant(seed):
    scene = _scene("fibres.concentration=3", "column.width=4", "column.depth=4", "column.height=16",
                   f"scene.seed={seed}")
    checker = InvariantChecker()
    simulation = Simulation(scene, observers=(checker,))
    summary = simulation.run()
    assert summary["status"] == "completed"
    assert checker.forces > 0, "the run must exercise contacts"
    assert summary["events"]["contact_made_fibre_fibre"] > 0
    if seed == 5:   # this realization has side contacts reaching an end and turning back
        assert summary["events"]["side_contact_reached_end"] > 0
        assert summary["events"]["end_contact_became_side"] > 0
    assert checker.crossings == 0 and checker.negative_forces == 0 and not checker.nan
    assert checker.min_gap >= 0.0                 # sphere-fibre distance >= sigma/2
    assert checker.max_upward_speed <= 1e-12       # non-negative dissipation W.U >= 0
    assert checker.max_rise <= 1e-6               # drift correction moves the sphere up by < 1e-6 L
    assert summary["max_drift_correction"] < 2e-3
    # every held contact at the end is at non-negative gap
    rows = np.arange(len(simulation.state.contacts))
    gap, _, _, _ = contact_geometry(simulation.model, simulation.state, rows)
    assert np.all(gap >= 0.0)


def test_same_seed_gives_the_same_run_and_another_seed_does_not():
    scene = _scene("column.height=16", "fibres.concentration=1")
    first, second = Simulation(scene).run(), Simulation(scene).run()
    for summary in (first, second):
        summary.pop("wall_seconds")
    assert first == second
    other = Simulation(_scene("column.height=16", "fibres.concentration=1", "scene.seed=2")).run()
    assert other["drag_coefficient"] != first["drag_coefficient"]


def _one_fibre_scene(tmp_path, centre, direction, sphere, *extra):
    path = tmp_path / "one.npz"
    np.savez(path, centres=np.array([centre], float), directions=np.array([direction], float),
             sphere_position=np.array(sphere, float))
    return _scene(f"fibres.configuration={path}", *extra)


def _reference_collision(sigma, r, centre, direction, sphere, t_end):
    """Independent integration of one sphere-fibre collision: scalar contact force, solve_ivp."""
    mu_s, mu_t, mu_r = (mobility.sphere_mobility(sigma), mobility.fibre_translational_mobility(r),
                        mobility.fibre_rotational_mobility(r))
    weight = np.array([0, 0, -mobility.sphere_weight(sigma)])

    def rates(t, y, in_contact):
        c, x, p = y[0:3], y[3:6], y[6:9] / np.linalg.norm(y[6:9])
        if not in_contact:
            return np.concatenate([mu_s * weight, np.zeros(6)])
        lam = np.clip((c - x) @ p, -0.5, 0.5)
        n = c - x - lam * p
        n /= np.linalg.norm(n)
        free_rate = n @ (mu_s * weight)
        stiffness = mu_s + mu_t * (1 + (n @ p) ** 2) + mu_r * lam**2 * (1 - (n @ p) ** 2)
        force = max(0.0, -free_rate / stiffness)
        U = mu_s * (weight + force * n)
        v = -mu_t * force * (n + (n @ p) * p)
        w = -mu_r * force * lam * (n - (n @ p) * p)
        return np.concatenate([U, v, w])

    y0 = np.concatenate([sphere, centre, direction]).astype(float)
    touch = lambda t, y, c: sphere_fibre_geometry(y[0:3], sigma, y[3:6][None], y[6:9][None])[0][0]
    touch.terminal = True
    first = solve_ivp(rates, (0, t_end), y0, args=(False,), events=touch, rtol=1e-11, atol=1e-12)
    t_touch = first.t[-1]

    def release(t, y, c):
        c_, x, p = y[0:3], y[3:6], y[6:9] / np.linalg.norm(y[6:9])
        lam = np.clip((c_ - x) @ p, -0.5, 0.5)
        n = c_ - x - lam * p
        return (n / np.linalg.norm(n)) @ (mu_s * weight)   # free rate turns positive: lift-off
    release.terminal = True
    second = solve_ivp(rates, (t_touch, t_end), first.y[:, -1], args=(True,), events=release,
                       rtol=1e-11, atol=1e-12, max_step=1e-3)
    return t_touch, second.t[-1], second.y[:, -1]


@pytest.mark.parametrize("max_step", [0.025, 0.0025])
def test_single_collision_matches_independent_integration(tmp_path, max_step):
    centre, direction, sphere = [3.1, 3.0, 20.0], [1.0, 0.0, 0.0], [3.0, 3.05, 20.6]
    scene = _one_fibre_scene(tmp_path, centre, direction, sphere, f"numerics.max_step={max_step}")
    times, positions = [], []

    class Path:
        def start(self, model, state): pass
        def step(self, model, state, report):
            times.append(state.time)
            positions.append(np.concatenate([state.sphere_position, state.centres[0], state.directions[0]]))
        def finish(self, *args): pass

    simulation = Simulation(scene, observers=(Path(),))
    simulation.run()
    t_touch, t_release, y_release = _reference_collision(0.5, 20.0, np.array(centre), np.array(direction),
                                                         np.array(sphere), 10.0)
    assert 0.3 < t_touch < 0.4 and t_release > t_touch + 0.5
    times = np.asarray(times)
    positions = np.asarray(positions)
    at = np.searchsorted(times, t_release)
    # compare the state at the reference lift-off time (engine path interpolated)
    engine = positions[at - 1] + (positions[at] - positions[at - 1]) * (
        (t_release - times[at - 1]) / (times[at] - times[at - 1]))
    error = np.max(np.abs(engine[0:6] - y_release[0:6]))
    # the frozen-velocity step is first-order accurate: error shrinks with the step
    # measured: 1.1e-2 at max_step 0.025 and 1.1e-3 at 0.0025 (first order)
    assert error < 0.6 * max_step, error


def test_caged_sphere_is_reported_as_no_progress(tmp_path):
    path = tmp_path / "cage.npz"
    np.savez(path, centres=np.array([[3.0, 2.85, 10.0], [3.0, 3.15, 10.0]]),
             directions=np.array([[1.0, 0, 0], [1.0, 0, 0]]), sphere_position=np.array([3.0, 3.0, 10.5]))
    scene = _scene(f"fibres.configuration={path}", "fibres.pinned=true", "numerics.stall_time=2",
                   "column.height=16")     # the sphere at z = 10.5 starts above the C_d window
    summary = Simulation(scene).run()
    assert summary["status"] == "stalled"
    assert summary["drag_coefficient"] is None
    assert "no progress" in summary["message"] and "depth" in summary["message"]
    assert summary["sim_time"] < 5.0


def test_only_fibres_of_the_sphere_cluster_ever_move():
    scene = _scene("column.height=16", "fibres.concentration=2")
    in_cluster = set()

    class Clusters:
        def start(self, model, state): pass
        def step(self, model, state, report):
            in_cluster.update(report.moving.tolist())
            assert set(report.moving.tolist()) <= set(report.cluster.tolist())
        def finish(self, *args): pass

    simulation = Simulation(scene, observers=(Clusters(),))
    before = simulation.state.copy()
    simulation.run()
    moved = np.flatnonzero(np.any(simulation.state.centres != before.centres, axis=1)
                           | np.any(simulation.state.directions != before.directions, axis=1))
    assert moved.size > 0
    assert set(moved.tolist()) <= in_cluster


def test_pinned_bed_fibres_never_move():
    scene = load_scene("pinned-bed", ["column.height=16", "fibres.concentration=4"])
    simulation = Simulation(scene)
    before = simulation.state.copy()
    summary = simulation.run()
    assert summary["events"]["contact_made_sphere_fibre"] > 0
    np.testing.assert_array_equal(simulation.state.centres, before.centres)
    np.testing.assert_array_equal(simulation.state.directions, before.directions)


def test_side_contact_reaching_a_fibre_end_does_not_chatter():
    # this realization once made and slid off the same end contact ~10^5 times
    summary = Simulation(load_scene("paper-n1", ["scene.seed=21"])).run()
    assert summary["status"] == "completed"
    assert summary["events"]["side_contact_reached_end"] >= 1
    assert sum(summary["events"].values()) < 500
    assert summary["steps"] < 4000


def test_contact_turn_caps_the_step_while_the_sphere_slides_round_a_fibre(tmp_path):
    path = tmp_path / "one.npz"
    np.savez(path, centres=np.array([[3.0, 3.0, 10.0]]), directions=np.array([[1.0, 0, 0]]),
             sphere_position=np.array([3.0, 3.02, 10.5]))
    turn, sigma = 0.05, 0.1
    angles = []

    class Normals:
        previous = None
        def start(self, model, state): pass
        def step(self, model, state, report):
            # pinned fibre along x through (y, z) = (3, 10): the normal is the yz offset
            offset = state.sphere_position[1:] - np.array([3.0, 10.0])
            normal = offset / np.linalg.norm(offset)
            if len(state.contacts) and self.previous is not None:
                angles.append(float(np.arccos(np.clip(normal @ self.previous, -1, 1))))
            self.previous = normal if len(state.contacts) else None
        def finish(self, *args): pass

    def run(value):
        angles.clear()
        scene = _scene(f"fibres.configuration={path}", "fibres.pinned=true", f"sphere.diameter={sigma}",
                       f"numerics.contact_turn={value}", "column.height=16")
        summary = Simulation(scene, observers=(Normals(),)).run()
        assert summary["status"] == "completed"
        return summary, max(angles)

    capped, capped_angle = run(turn)
    uncapped, uncapped_angle = run(0.0)
    assert capped_angle <= 1.1 * turn           # first order: the frozen step turns a little less
    assert uncapped_angle > 3 * turn            # an uncapped 1/40 step turns the normal far more
    assert capped["steps"] > uncapped["steps"]


def _slide_round_a_pinned_fibre(tmp_path, max_step, integrator):
    """A sphere (sigma = 0.5) dropped onto a pinned horizontal fibre with its centre R sin(30 deg)
    off the fibre's axis (R = sigma/2); returns (time at which the centre reaches z = 7, exact).

    The slide round the fibre takes theory.pinned_fibre_slide_time; the sphere would have
    fallen the R cos(theta0) of the slide in R cos(theta0)/U0. From z = 9 to z = 7 (the fibre
    at z = 8): t = 2 + slide time - R cos(theta0)."""
    from tfibre.observables import crossing_time

    sigma, theta0 = 0.5, math.radians(30.0)
    radius = sigma / 2
    config = tmp_path / f"one-{max_step}-{integrator}.toml"
    config.write_text(f"fibres = [[2.0, 2.0, 8.0, 0.0, 1.0, 0.0]]\n"
                      f"sphere_position = [{2 + radius * math.sin(theta0)!r}, 2.0, 9.0]\n")
    scene = load_scene(None, [f'fibres.configuration="{config}"', "fibres.pinned=true",
                              f"sphere.diameter={sigma}", "column.width=4", "column.depth=4",
                              "column.height=16", f"numerics.max_step={max_step}",
                              "numerics.contact_turn=0", f"numerics.integrator={integrator}"])
    simulation = Simulation(scene)
    assert simulation.run()["status"] == "completed"
    times, positions, _, _ = simulation.trajectory.arrays()
    exact = 2.0 + theory.pinned_fibre_slide_time(sigma, theta0) - radius * math.cos(theta0)
    return crossing_time(times, 9.0 - positions[:, 2], 2.0), exact


def test_sliding_round_a_fibre_converges_at_first_order_with_euler_and_second_with_midpoint(tmp_path):
    errors = {}
    for integrator in ("euler", "midpoint"):
        for max_step in (0.02, 0.01):
            got, exact = _slide_round_a_pinned_fibre(tmp_path, max_step, integrator)
            errors[integrator, max_step] = abs(got - exact)
    euler_ratio = errors["euler", 0.02] / errors["euler", 0.01]
    midpoint_ratio = errors["midpoint", 0.02] / errors["midpoint", 0.01]
    assert 1.8 < euler_ratio < 2.3          # first order: the error halves with the step
    assert midpoint_ratio > 3.2             # second order: it falls fourfold
    assert errors["midpoint", 0.02] < 0.02 * errors["euler", 0.02]


def test_midpoint_does_not_break_and_remake_a_zero_force_contact_at_every_step():
    """paper-n12, seed 1: near t = 19.19 a zero-force fibre-fibre contact separated under the
    start velocities (the solve broke it) and closed under the half-step ones (an event made it
    again 4e-7 L/U0 later), 5,600 times by t = 20; euler makes 57 fibre-fibre contacts by then."""
    import signal

    simulation = Simulation(load_scene("paper-n12", ["numerics.integrator=midpoint"]))

    class StopAt20:
        start = finish = lambda self, *args: None

        def step(self, model, state, report):
            if state.time > 20.0:
                simulation.stop_request = signal.SIGTERM

    checker = InvariantChecker()
    simulation.observers += [StopAt20(), checker]
    summary = simulation.run()
    assert summary["status"] == "interrupted"
    assert summary["events"]["contact_made_fibre_fibre"] < 150
    assert summary["steps"] < 2000
    assert checker.crossings == 0 and checker.negative_forces == 0


def test_projection_never_pushes_the_sphere_into_a_fibre_it_does_not_hold():
    """nL^3 = 20, seed 1: at t = 4.11 the step was cut 7.9e-11 L short of fibre 1458 (an approach
    the conservative advancement had not resolved), then the drift projection moved the sphere
    by 6e-5 L for its other contacts and into that fibre (gap -3.7e-5 L) before the engine
    redesign. Now a fibre the projection brings within touch becomes a contact."""
    scene = _scene("column.width=3", "column.depth=3", "column.height=16.5", "fibres.concentration=20")
    worst = []

    class Gap:
        def start(self, model, state):
            pass

        def step(self, model, state, report):
            gap, _, _ = sphere_fibre_geometry(state.sphere_position, model.sphere_diameter,
                                              state.centres, state.directions)
            worst.append(float(gap.min()))

        def finish(self, model, state, summary):
            pass

    summary = Simulation(scene, observers=(Gap(),)).run()
    assert summary["status"] == "completed"
    assert min(worst) >= 0.0


def test_projection_never_pushes_fibres_through_each_other():
    """nL^3 = 30, seed 1: before the engine redesign the drift projection moved two fibres of
    the cluster through each other twice (they were a step's last instant short of touching,
    not in contact) and the sphere 4.4e-6 L into a fibre. Now a pair the projection pushes
    through each other becomes a contact with the side it had, and is projected back."""
    scene = _scene("column.width=3", "column.depth=3", "column.height=16", "fibres.concentration=30")
    checker = InvariantChecker()
    summary = Simulation(scene, observers=(checker,)).run()
    assert summary["status"] == "completed"
    assert checker.crossings == 0 and checker.min_gap >= 0.0


def test_touch_curvature_in_3d_keeps_the_invariants_and_stops_cutting_steps_at_grazing_fibres():
    """numerics.touch_curvature in 3-D: a large sphere (sigma = 4 L, over 32 contacts: the
    sparse contact system too) takes fewer steps, none of them cut short with no event
    (an approach left unresolved), and every invariant holds."""
    from tfibre import engine as engine_module

    def run(curvature):
        scene = _scene("sphere.diameter=4", "sphere.start_height=3", "column.width=10", "column.depth=10",
                       "column.height=16", "fibres.concentration=0.8", "numerics.max_step=0.025",
                       "scene.seed=3", f"numerics.touch_curvature={'true' if curvature else 'false'}")
        checker = InvariantChecker()
        simulation = Simulation(scene, observers=(checker,))
        cut, contacts = [], []
        original = engine_module.find_events

        def find_events(model, state, velocities, horizon, *args):
            dt, events = original(model, state, velocities, horizon, *args)
            cut.append(dt < horizon and not events.made and not events.transitions)
            contacts.append(len(state.contacts))
            return dt, events

        engine_module.find_events = find_events
        try:
            summary = simulation.run()
        finally:
            engine_module.find_events = original
        assert summary["status"] == "completed"
        assert checker.crossings == 0 and checker.negative_forces == 0 and not checker.nan
        assert checker.min_gap >= 0.0 and checker.max_upward_speed <= 1e-12 and checker.max_rise <= 1e-6
        assert max(contacts) >= 32
        return summary, int(np.sum(cut))

    linear, linear_cut = run(False)
    curved, curved_cut = run(True)
    assert linear_cut > 100 and curved_cut <= 2         # measured: 216 and 0
    assert curved["steps"] < linear["steps"]
    # only where steps end changes: C_d 1.39859 against 1.39871
    assert abs(curved["drag_coefficient"] - linear["drag_coefficient"]) < 0.01 * (linear["drag_coefficient"] - 1)


def test_a_run_whose_large_lcps_are_solved_sparse_follows_the_dense_run(monkeypatch):
    """From constraints.SPARSE_LCP_FROM contacts the velocity and projection LCPs take A
    sparse (MobilityBlocks.split_delassus: Woodbury's identity on SuperLU blocks of the fibres'
    part). With the threshold lowered to
    32 a dense contact-only run solves its large clusters that way, and follows the run that
    solves them dense: the same steps and contacts, the bodies within rounding of it."""
    import scipy.sparse

    from tfibre import constraints, solver

    scene = load_scene("default", ["column.height=16", "column.width=4", "column.depth=4",
                                   "fibres.concentration=40"])
    steps = 600

    def run():
        simulation = Simulation(scene)
        for _ in range(steps):
            simulation.step()
        return simulation.state

    dense = run()
    monkeypatch.setattr(constraints, "SPARSE_LCP_FROM", 32)
    sparse_sizes = []
    solve = solver.solve_lcp

    def counting(matrix, rates, **options):
        if scipy.sparse.issparse(matrix) or isinstance(matrix, constraints.SplitDelassus):
            sparse_sizes.append(rates.size)
        return solve(matrix, rates, **options)

    monkeypatch.setattr(solver, "solve_lcp", counting)
    monkeypatch.setattr("tfibre.confinement.solve_lcp", counting)
    sparse = run()
    assert len(sparse_sizes) > 50 and min(sparse_sizes) >= 32
    assert sparse.time == pytest.approx(dense.time, rel=1e-12)
    assert len(sparse.contacts) == len(dense.contacts) > 32
    np.testing.assert_array_equal(sparse.contacts.pairs, dense.contacts.pairs)
    np.testing.assert_allclose(sparse.sphere_position, dense.sphere_position, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sparse.centres, dense.centres, rtol=0, atol=1e-9)



def test_a_run_stopped_below_the_cd_window_has_the_full_runs_cd_and_contacts_bit_for_bit():
    keys = ("column.height=16", "fibres.concentration=3", "column.width=4", "column.depth=4", "scene.seed=4")
    full_run = Simulation(_scene(*keys))
    short_run = Simulation(_scene(*keys, "numerics.stop_after_window=true"))
    full, short = full_run.run(), short_run.run()
    assert full["drag_coefficient"] > 1.0 and full["mean_contacting_fibres"] > 0.0
    for key in ("status", "drag_coefficient", "mean_contacting_fibres"):
        assert short[key] == full[key]
    assert "below the C_d window" in short["message"] and full["message"] == ""
    # the same path, ended at the first step at which the sphere and its last path sample have
    # passed the window's bottom (16 - 5 L), so the samples' diffusivities are the same too
    times, positions = short_run.trajectory.arrays()[:2]
    full_times, full_positions = full_run.trajectory.arrays()[:2]
    assert np.array_equal(times, full_times[:len(times)])
    assert np.array_equal(positions, full_positions[:len(times)])
    samples, full_samples = np.asarray(short["path_samples"]), np.asarray(full["path_samples"])
    assert np.array_equal(samples, full_samples[:len(samples)])
    assert 16.0 - samples[-1, 3] >= 11.0 and 16.0 - positions[-1, 2] >= 11.0
    assert sum(sample_path(times[:-1], positions[:-1], 0.25)[-1:, 3] <= 5.0) == 0    # one step earlier: not yet
    for paths in ([samples], [full_samples]):
        assert path_displacements(paths * 2, 16.0)[0].size > 0
    assert np.array_equal(path_displacements([samples] * 2, 16.0)[1], path_displacements([full_samples] * 2, 16.0)[1])
    assert short["steps"] < full["steps"] and short["fall_distance"] < full["fall_distance"]
