"""Constraint types: Jacobian rows against finite-difference gap rates, event times against
brute-force sampling of the gap, transitions between kinds, and the drift projection."""

import numpy as np
import pytest

from tfibre import constraints
from tfibre.confinement import Free3D
from tfibre.constraints import TYPES, contact_geometry, jacobian
from tfibre.events import ContactEvents, apply_events, find_events
from tfibre.broadphase import BroadPhase, Candidates
from tfibre.engine import Counters
from tfibre.mobility import IsolatedBodies
from tfibre.scene import load_scene
from tfibre.state import END_SIDE, SIDE_SIDE, SPHERE, SPHERE_FIBRE, Contacts, Model, State, Velocities

SIGMA = 0.5
NONE = np.zeros(0, np.int64)


class InPlane(Free3D):
    """A stand-in planar confinement: free motion (the test's velocities stay in the plane),
    with end-side first contacts as the monolayer will have them."""
    first_contact_kinds = (SPHERE_FIBRE, END_SIDE)

    def __init__(self, normal):
        self.plane_normal = np.asarray(normal, float)


def _world(centres, directions, sphere=(50.0, 50.0, 50.0), pinned=False):
    scene = load_scene(None, [f"sphere.diameter={SIGMA}", f"fibres.pinned={'true' if pinned else 'false'}"])
    centres = np.asarray(centres, float).reshape(-1, 3)
    directions = np.asarray(directions, float).reshape(-1, 3)
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    model = Model.from_scene(scene, len(centres))
    state = State(0.0, np.asarray(sphere, float), centres.copy(), directions.copy(), Contacts())
    return scene, model, state


def _unit(rng):
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


def _perpendicular(rng, p):
    w = rng.standard_normal(3)
    return w - np.dot(w, p) * p


def _moved(state, velocities, t):
    """The state after time t with frozen velocities (p renormalized), contacts unchanged."""
    moved = state.copy()
    Free3D().advance(moved, velocities, t)
    return moved


def _gap_rate_by_finite_differences(model, state, velocities, h=1e-6):
    rows = np.arange(len(state.contacts))
    plus = contact_geometry(model, _moved(state, velocities, h), rows)[0]
    minus = contact_geometry(model, _moved(state, velocities, -h), rows)[0]
    return (plus - minus) / (2 * h)


def _jacobian_rate(model, state, velocities):
    rows = np.arange(len(state.contacts))
    _, lam, normal, _ = contact_geometry(model, state, rows)
    J = jacobian(state.contacts.pairs, lam, normal, velocities.moving, model.fibre_count, state.contacts.kind)
    v = np.concatenate([velocities.sphere, np.stack([velocities.fibre, velocities.spin], 1).ravel()])
    return J @ v


def _random_velocities(rng, state, fibres):
    spin = np.array([_perpendicular(rng, state.directions[f]) for f in fibres]).reshape(-1, 3)
    return Velocities(rng.standard_normal(3), np.asarray(fibres, np.int64),
                      rng.standard_normal((len(fibres), 3)), spin)


@pytest.mark.parametrize("seed", range(6))
def test_sphere_fibre_row_is_the_gap_rate_on_the_side_and_at_an_end(seed):
    rng = np.random.default_rng(seed)
    p = _unit(rng)
    lam = rng.uniform(-0.45, 0.45) if seed % 2 == 0 else 0.5 * np.sign(rng.uniform(-1, 1))
    outward = _perpendicular(rng, p) if seed % 2 == 0 else p * np.sign(lam) + 0.3 * _perpendicular(rng, p)
    outward /= np.linalg.norm(outward)
    sphere = np.array([5.0, 5.0, 5.0]) + lam * p + (0.5 * SIGMA + rng.uniform(0, 0.2)) * outward
    _, model, state = _world([5.0, 5.0, 5.0], p, sphere)
    state.contacts.add([(SPHERE, 0)], [1.0], SPHERE_FIBRE)
    velocities = _random_velocities(rng, state, [0])
    np.testing.assert_allclose(_jacobian_rate(model, state, velocities),
                               _gap_rate_by_finite_differences(model, state, velocities), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("seed", range(6))
def test_side_side_row_is_the_gap_rate_of_fibres_in_contact(seed):
    rng = np.random.default_rng(10 + seed)
    pa, pb = _unit(rng), _unit(rng)
    la, lb = rng.uniform(-0.45, 0.45, 2)
    point = np.array([5.0, 5.0, 5.0])
    xa, xb = point - la * pa, point - lb * pb          # the lines meet at `point`
    _, model, state = _world([xa, xb], [pa, pb])
    state.contacts.add([(0, 1)], [1.0 if seed % 2 else -1.0], SIDE_SIDE)
    velocities = _random_velocities(rng, state, [0, 1])
    np.testing.assert_allclose(_jacobian_rate(model, state, velocities),
                               _gap_rate_by_finite_differences(model, state, velocities), rtol=1e-6, atol=1e-8)


@pytest.mark.parametrize("seed", range(6))
def test_end_side_row_is_the_gap_rate_of_an_end_on_a_side(seed):
    rng = np.random.default_rng(20 + seed)
    pa, pb = _unit(rng), _unit(rng)
    end = 1.0 if seed % 2 else -1.0
    lb = rng.uniform(-0.4, 0.4)
    normal = _perpendicular(rng, pb)
    normal /= np.linalg.norm(normal)
    xb = np.array([5.0, 5.0, 5.0])
    tip = xb + lb * pb + rng.uniform(0.0, 1e-3) * normal
    xa = tip - 0.5 * end * pa
    _, model, state = _world([xa, xb], [pa, pb])
    state.contacts.add([(0, 1)], [end], END_SIDE, normal[None])
    velocities = _random_velocities(rng, state, [0, 1])
    np.testing.assert_allclose(_jacobian_rate(model, state, velocities),
                               _gap_rate_by_finite_differences(model, state, velocities), rtol=1e-6, atol=1e-8)


def test_each_kind_names_its_own_type():
    assert [t.kind for t in TYPES] == [SPHERE_FIBRE, SIDE_SIDE, END_SIDE]
    assert len({t.name for t in TYPES}) == len(TYPES)


def _first_time_by_sampling(function, horizon, samples=200_001):
    t = np.linspace(0.0, horizon, samples)
    values = np.array([function(x) for x in t])
    start = np.sign(values[0])
    changed = np.flatnonzero(np.sign(values) != start)
    return t[changed[0]] if changed.size else np.inf


def test_sphere_fibre_first_contact_matches_sampling_of_the_gap():
    rng = np.random.default_rng(3)
    scene, model, state = _world([5.0, 5.0, 5.0], [1.0, 0.2, 0.1], sphere=(5.1, 5.0, 5.6))
    U = np.array([0.05, 0.0, -1.0])
    v, w = np.array([[0.1, 0.0, 0.2]]), np.array([_perpendicular(rng, state.directions[0])]) * 0.5
    velocities = Velocities(U, np.array([0]), v, w)
    found, bound = constraints.SPHERE_FIBRE_TYPE.first_contacts(
        model, state, Candidates(np.array([0]), NONE, NONE), velocities, 0.5, scene.numerics, Free3D())

    def gap(time):
        moved = _moved(state, velocities, time)
        moved.contacts.add([(SPHERE, 0)], [1.0], SPHERE_FIBRE)
        return contact_geometry(model, moved, np.array([0]))[0][0]

    assert [c.pair for c, _ in found] == [(SPHERE, 0)] and found[0][1] == bound
    assert bound == pytest.approx(_first_time_by_sampling(gap, 0.5), abs=5e-6)


def test_side_side_first_contact_matches_sampling_of_the_triple_product():
    scene, model, state = _world([[5.0, 5.0, 5.0], [5.0, 5.0, 5.3]], [[1, 0, 0], [0.3, 1, 0]])
    velocities = Velocities(np.zeros(3), np.array([0, 1]), np.array([[0, 0, 0.4], [0.1, 0, -0.5]]),
                            np.array([[0, 0.3, 0.0], [0.0, 0.0, 0.2]]))
    found, bound = constraints.SIDE_SIDE_TYPE.first_contacts(
        model, state, Candidates(NONE, np.array([0]), np.array([1])), velocities, 0.5, scene.numerics, Free3D())

    def triple(time):
        moved = _moved(state, velocities, time)
        x, p = moved.centres, moved.directions
        return np.dot(x[0] - x[1], np.cross(p[0], p[1]))

    (contact, time), = found
    assert contact.pair == (0, 1) and contact.kind == SIDE_SIDE and time == bound
    assert time == pytest.approx(_first_time_by_sampling(triple, 0.5), abs=5e-6)
    assert contact.sign == np.sign(triple(0.0))


def test_end_side_slide_off_and_crossing_times_match_sampling():
    # the end of fibre 0 rests on fibre 1's side and slides along it towards 1's end
    scene, model, state = _world([[5.0, 5.0, 5.5 + 1e-9], [5.0, 5.0, 5.0]], [[0, 0.2, 1], [1, 0, 0]])
    state.centres[0] = state.centres[1] + np.array([0.3, 0.0, 0.0]) + 0.5 * state.directions[0]
    state.contacts.add([(0, 1)], [-1.0], END_SIDE, np.array([[0.0, 0.0, 1.0]]))
    velocities = Velocities(np.zeros(3), np.array([0, 1]), np.array([[1.0, 0, 0], [0, 0, 0]]),
                            np.zeros((2, 3)))
    transitions = constraints.END_SIDE_TYPE.held_events(state, np.array([0]), velocities.of, 0.5,
                                                        scene.numerics)
    left = next(t for t in transitions if t.name == "left_side")

    def overshoot(time):
        moved = _moved(state, velocities, time)
        tip = moved.centres[0] - 0.5 * moved.directions[0]
        return abs(np.dot(tip - moved.centres[1], moved.directions[1])) - 0.5

    assert left.times[0] == pytest.approx(_first_time_by_sampling(overshoot, 0.5), abs=5e-6)
    assert left.times[0] == pytest.approx(0.2, abs=1e-9)


def test_planar_end_side_first_contact_matches_sampling_for_coplanar_fibres():
    # both fibres in the plane y = 5: the triple product is identically zero
    scene, model, state = _world([[5.0, 5.0, 5.0], [5.2, 5.0, 5.8]], [[1, 0, 0], [0.2, 0, 1]])
    velocities = Velocities(np.zeros(3), np.array([0, 1]), np.array([[0, 0, 0], [0.05, 0, -0.8]]),
                            np.array([[0, 0, 0.0], [0.1, 0, -0.02]]))
    plane = np.array([0.0, 1.0, 0.0])
    pair = Candidates(NONE, np.array([0]), np.array([1]))
    side, _ = constraints.SIDE_SIDE_TYPE.first_contacts(model, state, pair, velocities, 0.5,
                                                        scene.numerics, Free3D())
    assert side == []                      # why the end-side type detects first contact itself
    found, bound = constraints.END_SIDE_TYPE.first_contacts(model, state, pair, velocities, 0.5,
                                                            scene.numerics, InPlane(plane))
    (contact, t), = found

    def distance(time):   # fibre 1's lower end against fibre 0's line, in the plane
        moved = _moved(state, velocities, time)
        tip = moved.centres[1] - 0.5 * moved.directions[1]
        return np.dot(tip - moved.centres[0], np.cross(moved.directions[0], plane))

    assert contact.pair == (1, 0) and contact.kind == END_SIDE and contact.sign == -1.0
    assert t == bound == pytest.approx(_first_time_by_sampling(distance, 0.5), abs=5e-6)
    np.testing.assert_allclose(contact.reference, [0, 0, 1], atol=1e-12)   # from fibre 0 up to the end
    # the contact it makes has zero gap and a Jacobian that is the gap rate
    moved = _moved(state, velocities, t)
    moved.contacts.add([contact.pair], [contact.sign], END_SIDE, contact.reference[None])
    assert contact_geometry(model, moved, np.array([0]))[0][0] == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("beyond, touches", [(-1e-7, True), (1e-7, False), (2e-13, True)])
def test_in_a_plane_an_end_crossing_the_line_beyond_the_sides_end_does_not_touch_it(beyond, touches):
    """Fibre 1, upright, falls with its lower end `beyond` [L] past fibre 0's +x end: it crosses
    0's line there, inside 0 (beyond < 0), past its end by more than contacts.PLANAR_TOUCH (no
    contact: the end goes by the corner), or within that rounding margin (a touch)."""
    scene, model, state = _world([[5.0, 5.0, 5.0], [5.5 + beyond, 5.0, 5.51]], [[1, 0, 0], [0, 0, 1]])
    velocities = Velocities(np.zeros(3), np.array([0, 1]), np.array([[0, 0, 0], [0, 0, -0.1]]),
                            np.zeros((2, 3)))
    pair = Candidates(NONE, np.array([0]), np.array([1]))
    found, bound = constraints.END_SIDE_TYPE.first_contacts(model, state, pair, velocities, 0.5,
                                                            scene.numerics, InPlane([0.0, 1.0, 0.0]))
    if touches:
        (contact, t), = found
        assert contact.pair == (1, 0) and contact.sign == -1.0 and t == pytest.approx(0.1, abs=1e-9)
    else:
        assert found == [] and bound == np.inf


def test_a_held_planar_end_beyond_the_sides_end_keeps_the_sides_in_plane_normal():
    """Fibre 1's lower end rests 5e-7 L past fibre 0's +x end and 1e-9 L above its line: in a
    plane the contact's normal stays 0's in-plane normal (+z, the end's side); the 3-D rule,
    the direction from 0's end point to the tip, lies nearly along 0's axis there."""
    tip = np.array([5.5 + 5e-7, 5.0, 5.0 + 1e-9])
    scene, model, state = _world([[5.0, 5.0, 5.0], tip + [0.0, 0.0, 0.5]], [[1, 0, 0], [0, 0, 1]])
    for plane, expected in ((np.array([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0]), (None, [1.0, 0.0, 0.002])):
        state.contacts = Contacts()
        state.contacts.add([(1, 0)], [-1.0], END_SIDE, np.array([[0.0, 0.0, 1.0]]))
        constraints.END_SIDE_TYPE.after_step(state, np.array([0]), plane)
        np.testing.assert_allclose(state.contacts.reference[0], expected, atol=1e-5)


def test_a_planar_confinement_forms_end_side_contacts_through_the_event_loop():
    """find_events and apply_events with a confinement whose kinds include END_SIDE: the
    end-side contact forms, with its kind, pair, end and normal, and holds at zero gap."""
    scene, model, state = _world([[5.0, 5.0, 5.0], [5.2, 5.0, 5.8]], [[1, 0, 0], [0.2, 0, 1]])
    velocities = Velocities(np.zeros(3), np.array([0, 1]), np.array([[0, 0, 0], [0.05, 0, -0.8]]),
                            np.array([[0, 0, 0.0], [0.1, 0, -0.02]]))
    plane = InPlane(np.array([0.0, 1.0, 0.0]))
    broad = BroadPhase(state.centres, model.column_size)
    dt, events = find_events(model, state, velocities, 0.5, broad, plane, scene.numerics)
    assert [c.kind for c in events.made] == [END_SIDE] and 0.3 < dt < 0.5
    plane.advance(state, velocities, dt)
    counters = _counters_after(state, model, events)
    assert counters.made_fibre_fibre == 1 and state.contacts.kind.tolist() == [END_SIDE]
    assert state.contacts.pairs.tolist() == [[1, 0]] and state.contacts.sign.tolist() == [-1.0]
    gap, lam, normal, _ = contact_geometry(model, state, np.array([0]))
    assert abs(gap[0]) < 1e-9 and lam[0, 0] == -0.5
    np.testing.assert_allclose(normal[0], [0, 0, 1], atol=1e-12)
    # the 3-D confinement does not look for end-side first contacts (measure zero there)
    again = _world([[5.0, 5.0, 5.0], [5.2, 5.0, 5.8]], [[1, 0, 0], [0.2, 0, 1]])[2]
    dt3, events3 = find_events(model, again, velocities, 0.5, BroadPhase(again.centres, model.column_size),
                               Free3D(), scene.numerics)
    assert events3.made == [] and dt3 == 0.5


def _counters_after(state, model, events):
    counters = Counters()
    apply_events(model, state, events, counters)
    return counters


def test_side_contact_reaching_an_end_of_a_becomes_end_on_b_and_reverses_for_b():
    # fibre 0 along x crossing fibre 1 along y; the contact point moves at 1 L/U0 towards
    # an end 0.1 L away: of fibre 0 (it stays body a), or of fibre 1 (the pair turns round)
    cases = (([[4.6, 5.0, 5.0], [5.0, 5.0, 5.0]], [[0, 0, 0], [1.0, 0, 0]], (0, 1)),
             ([[5.0, 5.0, 5.0], [5.0, 4.6, 5.0]], [[0, 1.0, 0], [0, 0, 0]], (1, 0)))
    for centres, fibre_velocity, expect_pair in cases:
        scene, model, state = _world(centres, [[1, 0, 0], [0, 1, 0]])
        state.contacts.add([(0, 1)], [1.0], SIDE_SIDE)
        velocities = Velocities(np.array([0, 0, -1.0]), np.array([0, 1]),
                                np.array(fibre_velocity), np.zeros((2, 3)))
        broad = BroadPhase(state.centres, model.column_size)
        dt, events = find_events(model, state, velocities, 0.5, broad, Free3D(), scene.numerics)
        assert dt == pytest.approx(0.1, abs=1e-6)
        assert [t.name for t in events.transitions] == ["reached_end"]
        Free3D().advance(state, velocities, dt)
        counters = _counters_after(state, model, events)
        assert state.contacts.kind.tolist() == [END_SIDE] and counters.reached_end == 1
        assert tuple(state.contacts.pairs[0]) == expect_pair
        gap, _, normal, _ = contact_geometry(model, state, np.array([0]))
        assert gap[0] == pytest.approx(0.0, abs=1e-9)


def test_end_contact_whose_lines_cross_inside_becomes_a_side_contact_and_one_sliding_off_breaks():
    scene, model, state = _world([[5.0, 5.0, 5.0], [5.0, 5.0, 5.0]], [[1, 0, 0], [0, 1, 0]])
    state.contacts.add([(0, 1), (0, 1)], [1.0, 1.0], END_SIDE, np.array([[0, 0, 1.0], [0, 0, 1.0]]))
    from tfibre.constraints import Transition
    events = ContactEvents([], [Transition(END_SIDE, "crossed", np.array([0]), np.array([0.0]),
                                           np.array([-1.0])),
                                Transition(END_SIDE, "left_side", np.array([1]), np.array([0.0]))])
    counters = _counters_after(state, model, events)
    assert len(state.contacts) == 1 and state.contacts.kind.tolist() == [SIDE_SIDE]
    assert state.contacts.sign.tolist() == [-1.0]
    assert counters.end_became_side == 1 and counters.slid_off == 1


def test_projection_pushes_a_penetrating_contact_back_to_the_gap_tolerance():
    scene, model, state = _world([5.0, 5.0, 5.0], [1.0, 0.0, 0.0], sphere=(5.1, 5.0, 5.0 + 0.5 * SIGMA - 1e-4))
    state.contacts.add([(SPHERE, 0)], [1.0], SPHERE_FIBRE)
    mobility = IsolatedBodies(20, SIGMA, 1)
    before = state.copy()
    shift, moved = Free3D().project(model, state, mobility, np.array([0]), scene.numerics)
    assert moved.tolist() == [-1, 0]       # the sphere (SPHERE = -1) and fibre 0
    gap = contact_geometry(model, state, np.array([0]))[0][0]
    assert scene.numerics.gap_tolerance * 0.5 <= gap <= 2 * scene.numerics.gap_tolerance
    # the sphere and the fibre centre move apart along the normal (z) in the ratio of their
    # mobilities, 1/(3 pi sigma) against log(2r)/(4 pi) (the fibre lies along x)
    sphere_move = state.sphere_position[2] - before.sphere_position[2]
    fibre_move = before.centres[0, 2] - state.centres[0, 2]
    assert sphere_move > 0 and fibre_move > 0 and shift >= sphere_move
    assert sphere_move / fibre_move == pytest.approx(mobility.sphere / mobility.translational, rel=1e-6)
    assert sphere_move + fibre_move + 0.1 * (mobility.rotational * 0.1 * fibre_move / mobility.translational) \
        == pytest.approx(1e-4 + scene.numerics.gap_tolerance, rel=1e-3)
    # a contact that is not penetrating is left alone
    again = state.copy()
    assert Free3D().project(model, again, mobility, np.array([0]), scene.numerics)[0] == 0.0
    np.testing.assert_array_equal(again.sphere_position, state.sphere_position)



@pytest.mark.parametrize("cycle", [True, False])
def test_projection_stops_on_three_fibres_jammed_at_one_point_in_a_cycle_of_sides(cycle, monkeypatch):
    """Three coplanar fibres through one point, each pair in contact there: with the sides
    in a cycle (0 above 1, 1 above 2, 2 above 0) the three gaps sum to zero under any small
    move, so no sweep can open them all: the second sweep finds the first moved none of them,
    and the projection stops there, counted as locked (it used to solve the same system
    numerics.projection_sweeps times). With the sides in order (0 > 1 > 2) one sweep opens
    all three and nothing is counted."""
    import tfibre.confinement as confinement_module

    angles = np.radians([0.0, 60.0, 120.0])
    directions = np.column_stack([np.cos(angles), np.sin(angles), np.zeros(3)])
    scene, model, state = _world([[5.0, 5.0, 5.0]] * 3, directions)
    state.contacts.add([(0, 1), (1, 2), (0, 2)], [1.0, 1.0, -1.0 if cycle else 1.0], SIDE_SIDE)
    solves = []
    original = confinement_module.solve_lcp
    monkeypatch.setattr(confinement_module, "solve_lcp", lambda *a, **k: solves.append(1) or original(*a, **k))
    confinement = Free3D()
    shift, moved = confinement.project(model, state, IsolatedBodies(20, SIGMA, 3), np.array([0, 1, 2]),
                                       scene.numerics)
    gap = contact_geometry(model, state, np.arange(3))[0]
    eps = scene.numerics.gap_tolerance
    if cycle:
        assert confinement.locked_projections == 1 and len(solves) == 1
        assert abs(float(np.sum(gap))) < 1e-3 * eps         # the gaps still sum to zero: none can open
        assert np.min(gap) < 0.5 * eps
    else:
        assert confinement.locked_projections == 0 and len(solves) == 1
        assert np.all(gap >= 0.5 * eps) and moved.tolist() == [0, 1, 2]

def test_jacobian_by_type_equals_the_shared_normal_point_rows(monkeypatch):
    rng = np.random.default_rng(40)
    pairs = np.array([[SPHERE, 0], [0, 1], [2, 1], [1, 3]])
    kinds = np.array([SPHERE_FIBRE, SIDE_SIDE, END_SIDE, SIDE_SIDE])
    lam, normal = rng.uniform(-0.5, 0.5, (4, 2)), rng.standard_normal((4, 3))
    bodies = np.array([0, 1, 3])                     # fibre 2 does not move
    shared = jacobian(pairs, lam, normal, bodies, 4, kinds)
    monkeypatch.setattr(constraints, "_ALL_NORMAL_POINT", False)
    np.testing.assert_array_equal(jacobian(pairs, lam, normal, bodies, 4, kinds), shared)
    assert shared.shape == (4, 3 + 6 * 3)
    np.testing.assert_array_equal(shared[0, 0:3], normal[0])
    np.testing.assert_array_equal(shared[2, 3 + 6:3 + 6 + 3], -normal[2])    # fibre 1 is body b
