"""The monolayer as a scene (section 7): placement in the plane, the plane's contacts and
confinement, the sphere's modes, bad scenes, and the invariants of a short run."""

import numpy as np
import pytest

from tfibre import contacts as geo
from tfibre.confinement import CrossingError, Free3D, Plane, for_scene
from tfibre.constraints import NewContact
from tfibre.engine import Simulation
from tfibre.events import planar_crossed_by_projection
from tfibre.monolayer import intersecting_pairs
from tfibre.observables import mode_statistics, sphere_modes
from tfibre.scene import SceneError, load_scene
from tfibre.state import END_SIDE, SPHERE, Contacts, State

MONOLAYER = ["scene.kind=\"monolayer\"", "sphere.diameter=0.4"]


def _scene(*extra):
    return load_scene(None, MONOLAYER + list(extra))


def test_a_monolayer_scene_places_nL2_times_the_area_fibres_in_the_column_mid_plane():
    scene = _scene("fibres.concentration=2", "column.width=6", "column.height=20")
    simulation = Simulation(scene)
    state, model = simulation.state, simulation.model
    plane = 0.5 * scene.column.depth
    assert model.fibre_count == scene.fibre_count == round(2 * 6 * 20)
    assert np.all(state.centres[:, 1] == plane) and np.all(state.directions[:, 1] == 0.0)
    assert state.sphere_position[1] == plane
    assert len(intersecting_pairs(state.centres[:, [0, 2]], state.directions[:, [0, 2]])) == 0
    assert isinstance(simulation.confinement, Plane) and isinstance(for_scene(load_scene(None)), Free3D)
    assert 0.0 <= simulation.initial_nematic_order < 0.3


@pytest.mark.parametrize("extra, needle", [
    (["physics.hydrodynamics=true"], "not available for a monolayer"),
    (["physics.friction=0.4"], "not implemented for a monolayer"),
    (["fibres.orientation=\"vertical\""], "random sequential addition"),
    (["fibres.concentration=13"], "nL^2 <= 12"),
    (["scene.kind=\"slab\""], "unknown scene kind"),
    (["column.width=1.5"], "column.width = 1.5: random sequential addition"),
])
def test_bad_monolayer_scenes_are_refused_with_one_line_naming_the_key(extra, needle):
    with pytest.raises(SceneError) as error:
        _scene(*extra)
    assert needle in str(error.value) and "\n" not in str(error.value)


def test_a_configuration_out_of_the_monolayer_plane_is_refused(tmp_path):
    plane = 0.5 * _scene().column.depth
    path = tmp_path / "fibres.toml"
    path.write_text(f"fibres = [[2.0, {plane}, 10.0, 1.0, 0.0, 0.0], [3.0, {plane + 0.1}, 12.0, 0.0, 0.0, 1.0]]\n")
    with pytest.raises(SceneError) as error:
        Simulation(_scene(f"fibres.configuration=\"{path}\"", "column.width=6", "column.height=20"))
    assert "not in the monolayer's plane" in str(error.value) and "fibre 1" in str(error.value)


def test_the_plane_keeps_every_body_in_it_exactly():
    state = State(0.0, np.array([1.0, 2.0, 5.0]), np.array([[1.0, 2.0, 3.0]]), np.array([[0.6, 0.0, 0.8]]),
                  Contacts())
    plane = Plane(2.0)
    plane.displace(state, np.array([0]), np.array([0.1, 1e-9, -0.2]), np.array([[0.0, 3e-10, 0.1]]),
                   np.array([[0.01, 1e-7, 0.0]]))
    assert state.sphere_position[1] == 2.0 and state.centres[0, 1] == 2.0 and state.directions[0, 1] == 0.0
    assert np.linalg.norm(state.directions[0]) == pytest.approx(1.0, abs=1e-15)


class _Grid:
    """A broad phase stand-in: every fibre is every fibre's neighbour."""

    def query(self, points, radii, centres, include):
        return np.array([(i, j) for i in range(len(points)) for j in range(len(centres))], np.int64)


class _BroadPhase:
    grid = _Grid()

    def projected(self, distance):
        pass

    def neighbours(self, centres, fibres, radius):
        found = self.grid.query(centres[fibres], None, centres, None)
        return np.asarray(fibres)[found[:, 0]], found[:, 1]


def _two_fibres(offset):
    """Fibre 0 along x at the origin; fibre 1 along z with its lower end `offset` above 0's axis."""
    centres = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.5 + offset]])
    directions = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    return State(0.0, np.array([5.0, 0.0, 5.0]), centres, directions, Contacts())


def test_an_end_the_projection_pushes_across_a_side_becomes_an_end_side_contact_on_its_old_side():
    state = _two_fibres(1e-9)
    before = state.centres.copy(), state.directions.copy()
    state.centres[1, 2] -= 3e-9                                     # the projection's push
    model = Simulation(_scene("fibres.concentration=0", "column.width=4", "column.height=20")).model
    model = type(model)(**{**model.__dict__, "fibre_count": 2})
    made = planar_crossed_by_projection(model, state, np.array([1]), before[0][[1]], before[1][[1]],
                                        _BroadPhase(), np.array([0.0, 1.0, 0.0]))
    assert len(made) == 1
    contact = made[0]
    assert isinstance(contact, NewContact) and contact.kind == END_SIDE
    assert contact.pair == (1, 0) and contact.sign == -1.0               # fibre 1's lower end on 0's side
    np.testing.assert_allclose(contact.reference, [0.0, 0.0, 1.0], atol=1e-15)   # the side it came from
    # resting there already: not made again
    state.contacts.add([(1, 0)], [-1.0], [END_SIDE], [contact.reference])
    assert planar_crossed_by_projection(model, state, np.array([1]), before[0][[1]], before[1][[1]],
                                        _BroadPhase(), np.array([0.0, 1.0, 0.0])) == []


def test_the_plane_guard_stops_a_run_on_a_crossing_instead_of_going_on():
    state = _two_fibres(-1e-6)                                     # the end is below 0's axis: crossed
    model = Simulation(_scene("fibres.concentration=0", "column.width=4", "column.height=20")).model
    model = type(model)(**{**model.__dict__, "fibre_count": 2})
    with pytest.raises(CrossingError, match="fibres 0 and 1 cross"):
        Plane(0.0).check(model, state, np.array([1]), _BroadPhase())
    Plane(0.0).check(model, _two_fibres(1e-9), np.array([1]), _BroadPhase())   # touching is not crossing


def test_a_fibre_the_projection_alone_pushed_across_a_sides_corner_is_checked_from_where_it_was():
    """Traced in a Fig. 19 realization (sigma = 0.4 L, seed 8526494947729600113, t = 36.11):
    two fibres at rest, touched by the sphere at a step's end, are moved by the projection
    only. Its first sweep pushed an end across the other's line just beyond that side's end
    (a corner: no contact, contacts.PLANAR_TOUCH), its second back within the side on the
    wrong side (no change of side in that sweep), and the step's check looked only at the
    step's movers: the crossing went on unseen until it grew into a CrossingError. The check
    now takes the projection's fibres, from where each was before the projection moved it."""
    from tfibre.engine import _with_start_positions

    model = Simulation(_scene("fibres.concentration=0", "column.width=4", "column.height=20")).model
    model = type(model)(**{**model.__dict__, "fibre_count": 2})
    e = np.array([0.0, 1.0, 0.0])
    # a narrow-angled corner as traced: fibre 1 at 80 degrees to fibre 0, its lower end over
    # 0's right end, 0's end 2.7e-8 L beyond 1's end (so never on 1's side)
    up = np.array([-np.cos(np.radians(80.0)), 0.0, np.sin(np.radians(80.0))])
    place = lambda x, z: np.array([x, 0.0, z]) + 0.5 * up       # fibre 1's centre for its lower end at (x, z)
    state = State(0.0, np.array([5.0, 0.0, 5.0]), np.array([[0.0, 0.0, 0.0], place(0.5 - 7e-9, 2.6e-8)]),
                  np.array([[1.0, 0.0, 0.0], up]), Contacts())
    start = state.centres[[1]].copy(), state.directions[[1]].copy()
    sweeps = [(0.5 + 1.8e-9, -1.5e-8), (0.5 - 6.9e-9, -1.1e-8)]     # where the end went, sweep by sweep
    for x, z in sweeps:
        before = state.centres[[1]].copy(), state.directions[[1]].copy()
        state.centres[1] = place(x, z)
        assert planar_crossed_by_projection(model, state, np.array([1]), *before, _BroadPhase(), e) == []
    assert intersecting_pairs(state.centres[:, [0, 2]], state.directions[:, [0, 2]]).tolist() == [[0, 1]]
    nothing = np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))
    assert Plane(0.0).check(model, state, nothing[0], _BroadPhase(), nothing[1:]) == []     # the miss
    checked = _with_start_positions(nothing, (np.array([1]), *start))
    (repair,) = Plane(0.0).check(model, state, checked[0], _BroadPhase(), checked[1:])
    assert repair.pair == (1, 0) and repair.kind == END_SIDE and repair.sign == -1.0
    np.testing.assert_allclose(repair.reference, [0.0, 0.0, 1.0], atol=1e-15)      # back to its side


def test_a_bundle_crossed_and_uncrossed_at_its_corner_by_two_sweeps_gets_no_contact_on_the_wrong_side():
    """Traced in a Fig. 18 realization (nL^2 = 6, fig18-s0.4 p5 r4, t = 32.18): fibres 15 and
    881 lay on each other (gaps 4e-10 and 1e-9 L), ends together. A projection sweep pushed
    them across each other at the corner with only 15's end inside 881's length (a contact
    on its old side); the next pushed them back with 881's end now inside 15's length, and
    against that sweep's start 881's end came from the wrong side: a contact holding it there
    made the two corner gaps sum to zero, the projection locked and the step's check stopped
    the run. Against the projection's start nothing crossed at 881's end."""
    from tfibre.engine import _with_start_positions

    model = Simulation(_scene("fibres.concentration=0", "column.width=4", "column.height=20")).model
    model = type(model)(**{**model.__dict__, "fibre_count": 2})
    e, along_x = np.array([0.0, 1.0, 0.0]), np.array([[1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    # fibre 1 lies 1e-9 L above fibre 0; where it goes, sweep by sweep: (x shift, height)
    state = State(0.0, np.array([5.0, 0.0, 5.0]), np.array([[0.0, 0.0, 0.0], [2e-10, 0.0, 1e-9]]), along_x.copy(),
                  Contacts())
    state.contacts.add([(1, 0)], [-1.0], [END_SIDE], [np.array([0.0, 0.0, 1.0])])   # 1's lower-x end rests on 0
    start = _with_start_positions((np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3))),
                                  (np.array([1]), state.centres[[1]].copy(), state.directions[[1]].copy()))
    before = state.centres[[1]].copy(), state.directions[[1]].copy()
    state.centres[1] = [6e-11, 0.0, -7e-11]        # sweep 1: crossed, 0's end inside 1, 1's end beyond 0
    (made,) = planar_crossed_by_projection(model, state, np.array([1]), *before, _BroadPhase(), e, start)
    assert made.pair == (0, 1) and made.sign == 1.0
    np.testing.assert_allclose(made.reference, [0.0, 0.0, -1.0], atol=1e-15)       # fibre 0 below fibre 1
    state.contacts.add([made.pair], [made.sign], [END_SIDE], [made.reference])
    before = state.centres[[1]].copy(), state.directions[[1]].copy()
    state.centres[1] = [-7e-10, 0.0, 1e-9]         # sweep 2: back above, 1's end now inside 0's length
    assert planar_crossed_by_projection(model, state, np.array([1]), *before, _BroadPhase(), e, start) == []
    # against sweep 2's own start, 1's end "came" from below 0 (the contact that locked the
    # projection), and 0's other end from above 1
    wrong = planar_crossed_by_projection(model, state, np.array([1]), *before, _BroadPhase(), e)
    assert sorted((c.pair, c.sign, float(np.sign(c.reference[2]))) for c in wrong) == [((0, 1), -1.0, 1.0),
                                                                                        ((1, 0), 1.0, -1.0)]


def test_start_positions_unite_sorted_and_the_earlier_position_wins():
    from tfibre.engine import _with_start_positions

    known = (np.array([2, 5]), np.array([[2.0] * 3, [5.0] * 3]), np.array([[0.2] * 3, [0.5] * 3]))
    more = (np.array([1, 5, 7]), np.full((3, 3), -1.0), np.full((3, 3), -0.1))
    fibres, centres, directions = _with_start_positions(known, more)
    assert fibres.tolist() == [1, 2, 5, 7]
    assert centres[:, 0].tolist() == [-1.0, 2.0, 5.0, -1.0] and directions[:, 0].tolist() == [-0.1, 0.2, 0.5, -0.1]
    assert _with_start_positions(known, (np.array([5]), more[1][:1], more[2][:1])) is known


def _grazing_case():
    """The sphere sliding along a fibre 2e-9 L below it and not closing: the gap stays tiny."""
    radius = 0.2
    sphere = np.array([0.0, 0.0, radius + 2e-9])
    return (sphere, np.array([0.3, 0.0, 0.0]), 2 * radius, np.array([[0.0, 0.0, 0.0]]), np.zeros((1, 3)),
            np.array([[1.0, 0.0, 0.0]]), np.array([[0.0, 0.0, 1e-3]]))


def test_curvature_advancement_resolves_a_grazing_approach_the_linear_bound_cannot():
    sphere, velocity, diameter, centres, fibre_velocity, directions, spins = _grazing_case()
    horizon = 0.02
    linear, touched = geo.sphere_touch_times(sphere, velocity, diameter, centres, fibre_velocity, directions,
                                             spins, horizon, touch_tolerance=1e-11, max_iterations=200)
    assert np.isfinite(linear[0]) and not touched[0] and linear[0] < 1e-5      # the step would be cut there
    # the fibre turns up at 1e-3 rad/U0 while the sphere moves along it: the gap closes at
    # about 1e-3 * 0.3 t^2 + ..., touching near t = sqrt(2e-9 / 3e-4) ~ 2.6e-3 only if it bends
    # towards the sphere; find the true first touch by fine sampling
    t = np.linspace(0.0, horizon, 200_001)
    gap = geo.sphere_fibre_geometry(sphere + velocity * t[:, None], diameter,
                                    centres + fibre_velocity * t[:, None],
                                    geo._normalize(directions + spins * t[:, None]))[0]
    closes = np.flatnonzero(gap <= 0.0)                   # the advancement is conservative to gap = 0
    truth = t[closes[0]] if closes.size else np.inf
    curved, touched = geo.sphere_touch_times(sphere, velocity, diameter, centres, fibre_velocity, directions,
                                             spins, horizon, touch_tolerance=1e-11, max_iterations=200,
                                             curvature=True)
    assert curved[0] > 100 * linear[0]                               # far past the linear cut
    assert curved[0] <= truth + horizon / 200_000                    # and never beyond the touch
    if np.isfinite(curved[0]):
        assert touched[0]


def test_curvature_advancement_never_steps_over_a_touch():
    rng = np.random.default_rng(5)
    horizon = 0.05
    for _ in range(40):
        sphere = rng.uniform(-0.3, 0.3, 3)
        sphere[1] = 0.0
        direction = geo._normalize(np.array([rng.normal(), 0.0, rng.normal()]))
        normal = np.array([-direction[2], 0.0, direction[0]])
        centre = sphere - normal * (0.2 + rng.uniform(1e-9, 1e-3)) - direction * rng.uniform(-0.4, 0.4)
        velocity = rng.normal(size=3) * [1, 0, 1]
        fibre_velocity = rng.normal(size=3) * [0.3, 0, 0.3]
        spin = np.cross(rng.normal() * np.array([0.0, 1.0, 0.0]), direction)
        args = (sphere, velocity, 0.4, centre[None], fibre_velocity[None], direction[None], spin[None], horizon)
        t = np.linspace(0.0, horizon, 50_001)
        gap = geo.sphere_fibre_geometry(sphere + velocity * t[:, None], 0.4, centre + fibre_velocity * t[:, None],
                                        geo._normalize(direction + spin * t[:, None]))[0]
        closes = np.flatnonzero(gap <= 0.0)
        truth = t[closes[0]] if closes.size else np.inf
        got, _ = geo.sphere_touch_times(*args, touch_tolerance=1e-11, max_iterations=5, curvature=True)
        assert got[0] <= truth + horizon / 50_000


def test_sphere_modes_are_free_fall_rolling_and_blocked_by_the_fibres_touching_it():
    assert sphere_modes([0, 1, 2, 5]).tolist() == [0, 1, 2, 2]
    height = 40.0
    times = np.arange(0.0, 41.0)                    # one step per unit time, falling 1 L per step
    depths = times.copy()
    touching = np.zeros(len(times), np.int64)
    touching[12:15] = 2                             # a blockage of 3 steps inside the window [10, 35]
    touching[20:22] = 1
    touching[25:26] = 3                             # a second, 1 step
    stats = mode_statistics(times, depths, touching, height)
    window = 25.0
    assert stats["blockages"] == 2
    assert stats["mean_blockage_time"] == pytest.approx(2.0)
    assert stats["mode_fractions"]["blocked"] == pytest.approx(4 / window)
    assert stats["mode_fractions"]["rolling"] == pytest.approx(2 / window)
    assert sum(stats["mode_fractions"].values()) == pytest.approx(1.0)
    assert mode_statistics(times[:20], depths[:20], touching[:20], height) == {}   # window not crossed


def test_a_short_monolayer_run_keeps_the_plane_invariants_and_reports_its_modes():
    scene = _scene("fibres.concentration=1", "column.width=6", "column.height=20", "scene.seed=3")
    simulation = Simulation(scene)
    plane = 0.5 * scene.column.depth
    worst = {"gap": np.inf, "force": np.inf}

    class Check:
        def start(self, model, state):
            pass

        def step(self, model, state, report):
            assert np.all(state.centres[:, 1] == plane) and np.all(state.directions[:, 1] == 0.0)
            assert state.sphere_position[1] == plane
            flat = [0, 2]
            assert len(intersecting_pairs(state.centres[:, flat], state.directions[:, flat])) == 0
            gap = geo.sphere_fibre_geometry(state.sphere_position, model.sphere_diameter, state.centres,
                                            state.directions)[0]
            worst["gap"] = min(worst["gap"], float(gap.min()))
            contact_forces = report.forces if report.force_held is None else report.forces[~report.force_held]
            if len(contact_forces):           # lubricated contacts (held) may pull; others only push
                worst["force"] = min(worst["force"], float(np.min(contact_forces)))
            fibre_pairs = state.contacts.pairs[state.contacts.pairs[:, 0] != SPHERE]
            assert np.all(state.contacts.kind[state.contacts.pairs[:, 0] != SPHERE] == END_SIDE)
            assert len(fibre_pairs) == len(state.contacts) - len(state.contacts.touching_sphere())

        def finish(self, model, state, summary):
            pass

    simulation.observers.append(Check())
    summary = simulation.run()
    assert summary["status"] == "completed", summary["message"]
    assert worst["gap"] >= -1e-9 and worst["force"] >= 0.0
    monolayer = summary["monolayer"]
    assert sum(monolayer["mode_fractions"].values()) == pytest.approx(1.0)
    assert monolayer["mode_fractions"]["free_fall"] < 1.0 and summary["drag_coefficient"] > 1.0
    assert "monolayer" not in Simulation(load_scene(None, ["column.height=16"])).run()


def test_a_monolayer_recording_reads_back_in_its_plane_with_its_mode_timeline_and_a_face_on_copy(tmp_path):
    from tfibre import api
    from tfibre.observables import SPHERE_MODES
    from tfibre.record import read_frames
    from tfibre.record.reader import _open, read_timeline
    from tfibre.render import View, frame_label, render_panels

    path = str(tmp_path / "monolayer.rrd")
    scene = _scene("fibres.concentration=1", "column.width=6", "column.height=16")
    summary = api.run(scene, record=path)
    assert summary.completed and summary.monolayer["mode_fractions"]["free_fall"] < 1.0
    frames = read_frames(path, [1.0, 4.0])
    plane = 0.5 * scene.column.depth
    for frame in frames:
        assert np.allclose(frame.segments[:, :, 1], plane, atol=1e-5)        # float32 in the file
    image = render_panels(frames, View(width=120, height=200, plane="xz"))
    assert image.shape == (200, 240, 3)
    timeline = read_timeline(path)
    modes = timeline["metrics"]["sphere_mode"]
    assert np.all(np.isin(modes, [0.0, 1.0, 2.0]))           # every frame has a mode
    assert modes[0] == 0.0 and np.any(modes >= 1.0)           # falls freely first, then meets fibres
    # the 2-D copy of the sphere is the 3-D centre at (x, height - z), frame for frame
    table = _open(path).store.reader("sim_time", contents=["/plane/sphere"]).to_arrow_table()
    column = table.column("/plane/sphere:Points2D:positions").combine_chunks()
    flat = np.asarray(column.flatten().flatten().to_numpy(zero_copy_only=False), np.float64).reshape(-1, 2)
    centres = timeline["sphere_path"]
    assert flat.shape == (len(centres), 2)
    assert np.allclose(flat[:, 0], centres[:, 0], atol=1e-5)
    assert np.allclose(flat[:, 1], scene.column.height - centres[:, 2], atol=1e-4)
    # rendered panels name the mode
    (last,) = read_frames(path, [timeline["times"][-1]])
    assert frame_label(last).endswith(SPHERE_MODES[int(modes[-1])].replace("_", " "))


def test_a_3d_recording_has_no_mode_timeline_and_no_plane_copy(tmp_path):
    from tfibre import api
    from tfibre.record.reader import _open, read_timeline

    path = str(tmp_path / "free.rrd")
    api.run(load_scene("default", {"column.height": 16.0, "fibres.concentration": 0.2}), record=path)
    assert "sphere_mode" not in read_timeline(path)["metrics"]
    table = _open(path).store.reader("sim_time", contents=["/**"]).to_arrow_table()
    assert any(name.startswith("/sphere:") for name in table.column_names)
    assert not any(name.startswith("/plane") for name in table.column_names)


def test_a_lubricated_monolayer_keeps_its_invariants_and_its_links_hold_and_pull():
    import copy
    import signal

    from tfibre.solver import solve_contacts

    scene = _scene("fibres.concentration=2", "column.width=5", "column.height=16", "scene.seed=2")
    simulation = Simulation(scene)
    lubrication = simulation.lubrication
    assert lubrication is not None and lubrication.gap == 2.0          # "auto" in a monolayer
    seen = {"pull": 0, "push": 0, "steps": 0, "checked": 0}
    flat = [0, 2]

    class Check:
        def start(self, model, state):
            pass

        def step(self, model, state, report):
            assert len(intersecting_pairs(state.centres[:, flat], state.directions[:, flat])) == 0
            gap = geo.sphere_fibre_geometry(state.sphere_position, model.sphere_diameter, state.centres,
                                            state.directions)[0]
            assert gap.min() >= -1e-9
            free = report.forces if report.force_held is None else report.forces[~report.force_held]
            assert np.all(free >= 0.0)                    # contacts push; only lubrication pulls
            if report.link_forces is not None:
                seen["pull"] += int(np.count_nonzero(report.link_forces < 0.0))
                seen["push"] += int(np.count_nonzero(report.link_forces > 0.0))
                seen["steps"] += 1
            links = state.links
            assert np.all(links.inverse_root_gap >= lubrication.threshold * (1 - 1e-12))   # eps <= eps_0
            if len(links) and seen["checked"] < 20:     # the links' rows hold in the next solve
                trial, spare = state.copy(), copy.deepcopy(lubrication)
                solve = solve_contacts(model, trial, simulation.mobility, scene.numerics, type(simulation.counters)(),
                                       lubrication=spare)
                rows = np.arange(len(trial.contacts))
                bodies = solve.velocities.moving
                system = spare.system(model, trial, simulation.mobility, rows, bodies)
                if system is not None and solve.link_forces is not None:
                    v, w = solve.velocities.of(bodies)
                    generalized = np.concatenate([solve.velocities.sphere, np.stack([v, w], 1).ravel()])
                    rates = system.jacobian @ generalized
                    count = len(system.links)
                    assert np.max(np.abs(rates[:count])) < 1e-8          # no relative normal motion at lambda
                    seen["checked"] += 1
            if seen["pull"] and seen["push"] and seen["checked"] >= 5 and lubrication.ended_open:
                simulation.stop_request = signal.SIGINT           # seen enough: stop after this step

        def finish(self, model, state, summary):
            pass

    simulation.observers.append(Check())
    summary = simulation.run()
    assert summary["status"] in ("completed", "interrupted"), summary["message"]
    report = summary["monolayer"]["lubrication"]
    assert report["started"] > 0 and report["ended_opening"] > 0 and seen["checked"] > 0
    assert seen["pull"] > 0 and seen["push"] > 0                      # F_lambda of either sign


def test_lubrication_gap_zero_runs_the_unlubricated_monolayer_and_3d_refuses_a_gap():
    simulation = Simulation(_scene("fibres.concentration=0.3", "column.width=4", "column.height=16",
                                   "physics.lubrication_gap=0"))
    assert simulation.lubrication is None and simulation.state.links is None
    assert simulation.run()["monolayer"]["lubrication"] is None
    assert Simulation(load_scene(None, ["column.height=16"])).state.links is None
    with pytest.raises(SceneError) as error:
        load_scene(None, ["physics.lubrication_gap=1.5"])
    assert "monolayer only" in str(error.value) and "\n" not in str(error.value)
    with pytest.raises(SceneError) as error:
        _scene("physics.lubrication_gap=-1")
    assert "physics.lubrication_gap" in str(error.value)


def test_links_the_mixed_solve_cannot_hold_end_and_the_step_is_solved_without_them(monkeypatch):
    from tfibre import solver
    from tfibre.solver import LCPError, solve_contacts

    scene = _scene("fibres.concentration=1", "column.width=4", "column.height=16")
    simulation = Simulation(scene)
    while not len(simulation.state.links):                 # run until a link holds
        simulation.step()
    links = len(simulation.state.links)

    def fails(*args, **kwargs):
        raise LCPError("mixed contact LCP did not converge (stand-in)")

    monkeypatch.setattr(solver, "_solve_with_links", fails)
    solve = solve_contacts(simulation.model, simulation.state, simulation.mobility, scene.numerics,
                           simulation.counters, lubrication=simulation.lubrication)
    assert simulation.lubrication.ended_solve >= 1 and len(simulation.state.links) < links
    assert solve.link_forces is None and np.all(solve.forces >= 0.0)     # contacts only: they push


def _single_encounter_demo():
    """demos/single_encounter.py: one sphere and one fibre integrated by solve_ivp from the paper's
    equations, written out there independently of tfibre's engine."""
    from demo_loader import demo_module

    return demo_module("single_encounter")


@pytest.mark.parametrize("pinned, index", [(False, 0), (False, 3), (True, 1)])
def test_one_fibre_in_the_plane_delays_the_sphere_as_the_independent_integration_does(pinned, index):
    demo = _single_encounter_demo()
    sigma, aspect_ratio, min_tilt = 0.1, 100.0, 0.05
    independent = demo.plane_hit_sample((sigma, aspect_ratio, pinned, 1, index, min_tilt,
                                         demo.PLANE_CONTACT_STEP, 0.25))[1]
    engine, steps = demo.engine_delay((sigma, aspect_ratio, pinned, 1, index, min_tilt, "accurate"))
    assert independent > 0.1 and steps > 100                   # a real encounter, not a miss
    assert engine == pytest.approx(independent, abs=2e-4)


def test_a_monolayer_run_stopped_below_the_cd_window_keeps_its_modes_and_blockages_bit_for_bit():
    keys = ("fibres.concentration=1", "column.width=6", "column.height=20", "scene.seed=3")
    full = Simulation(_scene(*keys)).run()
    stopped = Simulation(_scene(*keys, "numerics.stop_after_window=true"))
    short = stopped.run()
    assert full["monolayer"]["blockages"] > 0
    for key in ("drag_coefficient", "mean_contacting_fibres"):
        assert short[key] == full[key]
    for key in ("mode_fractions", "blockages", "mean_blockage_time"):
        assert short["monolayer"][key] == full["monolayer"][key]
    assert short["fall_distance"] < full["fall_distance"]
    # below the window, a run goes on while the sphere is blocked (its spell began inside)
    stopped.trajectory.touching[-1] = 2
    assert not stopped._below_window(15.5)
    stopped.trajectory.touching[-1] = 1
    assert stopped._below_window(15.5) and not stopped._below_window(14.9)
