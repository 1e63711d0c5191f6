"""Broad phase: the Taichi grid query must equal the NumPy brute-force reference exactly."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tfibre.broadphase import Grid, brute_force_neighbours

LOWER, UPPER = np.zeros(3), np.full(3, 8.0)


def fibre_set(rng, count, outside=0.1):
    """Centres in the 8x8x8 box, a fraction of them up to 1.5 L outside it."""
    centres = rng.uniform(LOWER, UPPER, (count, 3))
    out = rng.random(count) < outside
    centres[out] = rng.uniform(LOWER - 1.5, UPPER + 1.5, (int(out.sum()), 3))
    return centres


def queries(rng, count):
    points = rng.uniform(LOWER - 1.0, UPPER + 1.0, (count, 3))
    return points, rng.uniform(0.5, 1.5, count)


def move_within(rng, centres, fraction, distance):
    """Move a random subset by random displacements of length < distance."""
    moved = np.flatnonzero(rng.random(len(centres)) < fraction)
    step = rng.normal(size=(moved.size, 3))
    step *= (rng.uniform(0.0, 1.0, moved.size) * distance / np.linalg.norm(step, axis=1))[:, None]
    out = centres.copy()
    out[moved] += step
    return out, moved


def assert_same_pairs(grid, points, radii, centres, include):
    found = grid.query(points, radii, centres, include, method="grid")
    expected = brute_force_neighbours(points, radii, centres, include)
    cells = grid.query(points, radii, centres, include, method="cells")     # the NumPy search of the cells
    assert found.dtype == expected.dtype == cells.dtype == np.int32
    assert found.shape == expected.shape
    np.testing.assert_array_equal(found, expected)
    np.testing.assert_array_equal(cells, expected)
    return found


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_query_equals_brute_force_on_random_fibres_and_masks(seed):
    rng = np.random.default_rng(seed)
    centres = fibre_set(rng, 3000)
    grid = Grid.build(centres, LOWER, UPPER, cell_size=1.0, skin=0.5)
    points, radii = queries(rng, 300)
    for keep in (1.0, 0.6, 0.1, 0.0):
        include = rng.random(len(centres)) < keep
        found = assert_same_pairs(grid, points, radii, centres, include)
        if keep == 1.0:
            assert len(found) > 1000          # the comparison is not vacuous


def test_query_pairs_are_sorted_by_query_then_fibre():
    rng = np.random.default_rng(3)
    centres = fibre_set(rng, 2000)
    grid = Grid.build(centres, LOWER, UPPER)
    points, radii = queries(rng, 100)
    found = grid.query(points, radii, centres, np.ones(len(centres), bool), method="grid")
    keys = found[:, 0].astype(np.int64) * len(centres) + found[:, 1]
    assert np.all(np.diff(keys) > 0)


@pytest.mark.parametrize("seed", [4, 5])
def test_query_uses_current_centres_after_moves_within_the_skin(seed):
    rng = np.random.default_rng(seed)
    centres = fibre_set(rng, 3000)
    grid = Grid.build(centres, LOWER, UPPER, cell_size=1.0, skin=0.5)
    current, moved = move_within(rng, centres, 0.3, grid.skin)
    assert moved.size > 500 and not grid.stale(current, moved)
    points, radii = queries(rng, 300)
    include = rng.random(len(centres)) < 0.8
    found = assert_same_pairs(grid, points, radii, current, include)
    # the moves matter: the binned centres would give a different answer
    assert not np.array_equal(found, brute_force_neighbours(points, radii, centres, include))


def test_fibres_moved_across_cells_and_out_of_the_box_are_still_found():
    rng = np.random.default_rng(6)
    centres = fibre_set(rng, 2000)
    # put fibres next to cell faces and the box walls, then push them across by < skin
    centres[:400] = np.round(centres[:400]) + rng.uniform(-0.05, 0.05, (400, 3))
    grid = Grid.build(centres, LOWER, UPPER, cell_size=1.0, skin=0.5)
    current = centres.copy()
    current[:400] += rng.choice([-0.45, 0.45], (400, 3)) / np.sqrt(3.0)
    assert not grid.stale(current, np.arange(400))
    points = np.concatenate([current[:400] + rng.uniform(-0.6, 0.6, (400, 3)),
                             rng.uniform(LOWER - 1, UPPER + 1, (100, 3))])
    radii = rng.uniform(0.5, 1.5, len(points))
    assert_same_pairs(grid, points, radii, current, np.ones(len(centres), bool))


@pytest.mark.parametrize("cell_size, skin, upper", [(0.7, 0.3, (8.0, 5.0, 3.3)),
                                                   (2.5, 1.0, (8.0, 8.0, 8.0)),
                                                   (0.4, 0.05, (4.0, 4.0, 4.0))])
def test_query_equals_brute_force_for_other_cell_sizes_and_boxes(cell_size, skin, upper):
    rng = np.random.default_rng(int(cell_size * 10))
    centres = fibre_set(rng, 2500)
    grid = Grid.build(centres, LOWER, upper, cell_size=cell_size, skin=skin)
    assert np.all(grid.shape == np.ceil(np.asarray(upper) / cell_size))
    current, moved = move_within(rng, centres, 0.5, skin)
    assert not grid.stale(current, moved)
    points, radii = queries(rng, 200)
    assert_same_pairs(grid, points, radii, current, rng.random(len(centres)) < 0.7)


def test_query_with_more_pairs_than_the_first_capacity():
    rng = np.random.default_rng(8)
    centres = fibre_set(rng, 3000)
    grid = Grid.build(centres, LOWER, UPPER)
    points, radii = np.array([[4.0, 4.0, 4.0], [1.0, 7.0, 2.0]]), np.array([4.0, 3.5])
    found = assert_same_pairs(grid, points, radii, centres, np.ones(len(centres), bool))
    assert len(found) > max(256, 64 * len(points))


def test_empty_queries_and_empty_fibre_sets_give_no_pairs():
    rng = np.random.default_rng(9)
    centres = fibre_set(rng, 100)
    grid = Grid.build(centres, LOWER, UPPER)
    none = grid.query(np.zeros((0, 3)), np.zeros(0), centres, np.ones(100, bool))
    assert none.shape == (0, 2)
    empty = Grid.build(np.zeros((0, 3)), LOWER, UPPER)
    points, radii = queries(rng, 10)
    assert empty.query(points, radii, np.zeros((0, 3)), np.zeros(0, bool)).shape == (0, 2)


def test_stale_detects_a_move_beyond_the_skin_only_for_the_fibres_asked_about():
    rng = np.random.default_rng(10)
    centres = fibre_set(rng, 500)
    centres[17] = (3.3, 4.2, 4.7)
    grid = Grid.build(centres, LOWER, UPPER, skin=0.5)
    everyone = np.arange(500)
    assert not grid.stale(centres, everyone)
    assert not grid.stale(centres, np.zeros(0, np.int64))
    current = centres.copy()
    current[17] += np.array([0.3, 0.4, 0.0]) * 1.001        # |move| = 0.5005 > skin
    assert grid.stale(current, everyone)
    assert grid.stale(current, np.array([3, 17]))
    assert not grid.stale(current, np.delete(everyone, 17))
    current[17] = centres[17] + np.array([0.0, 0.0, 0.5])    # exactly the skin: still exact
    assert not grid.stale(current, everyone)
    # why it matters: a fibre moved 2.6 cells away is missed by the stale grid
    far = centres.copy()
    far[17] = centres[17] + np.array([2.6, 0.0, 0.0])
    assert grid.stale(far, everyone)
    only = np.zeros(500, bool)
    only[17] = True
    point, radius = far[17:18], np.array([0.5])
    assert brute_force_neighbours(point, radius, far, only).tolist() == [[0, 17]]
    assert grid.query(point, radius, far, only, method="grid").shape == (0, 2)


def test_rebuilt_grid_is_exact_again_after_large_moves():
    rng = np.random.default_rng(11)
    centres = fibre_set(rng, 2000)
    grid = Grid.build(centres, LOWER, UPPER)
    current, moved = move_within(rng, centres, 0.5, 3.0)
    assert grid.stale(current, moved)
    grid = Grid.build(current, LOWER, UPPER)
    assert not grid.stale(current, moved)
    points, radii = queries(rng, 200)
    assert_same_pairs(grid, points, radii, current, np.ones(len(centres), bool))


# Lattice coordinates (multiples of 1/4) put centres exactly on cell faces and box walls,
# make moves of exactly the skin possible, and make every squared distance exact, so ties
# |centre - point| == radius are decided identically by both implementations.
quarter = st.integers(-8, 24).map(lambda k: k / 4.0)
lattice_point = st.tuples(quarter, quarter, quarter)


@settings(max_examples=60, deadline=None)
@given(
    centres=st.lists(lattice_point, max_size=40),
    points=st.lists(lattice_point, max_size=6),
    radii=st.lists(st.integers(2, 6).map(lambda k: k / 4.0), min_size=6, max_size=6),
    cell_size=st.sampled_from([0.5, 1.0, 1.25]),
    skin=st.sampled_from([0.0, 0.25, 0.5, 1.0]),
    upper=st.integers(1, 4),
    data=st.data(),
)
def test_small_lattice_sets_match_brute_force_with_ties_and_moves(
        centres, points, radii, cell_size, skin, upper, data):
    centres = np.array(centres, float).reshape(-1, 3)
    points = np.array(points, float).reshape(-1, 3)
    radii = np.array(radii[:len(points)], float)
    grid = Grid.build(centres, LOWER, np.full(3, float(upper)), cell_size=cell_size, skin=skin)
    include = np.array(data.draw(st.lists(st.booleans(), min_size=len(centres),
                                          max_size=len(centres))), bool)
    assert_same_pairs(grid, points, radii, centres, include)
    # move some fibres by lattice steps of length <= skin (exactly the skin allowed)
    steps = np.array([(a, b, c) for a in range(-4, 5) for b in range(-4, 5) for c in range(-4, 5)
                      if (a * a + b * b + c * c) / 16.0 <= skin * skin]) / 4.0
    choice = data.draw(st.lists(st.integers(0, len(steps) - 1), min_size=len(centres),
                                max_size=len(centres)))
    current = centres + steps[np.array(choice, int)].reshape(-1, 3)
    assert not grid.stale(current, np.arange(len(centres)))
    assert_same_pairs(grid, points, radii, current, include)


def _brute_candidates(centres, sphere, sphere_diameter, sphere_velocity, moving, speeds, horizon):
    """Every candidate pair by the defining distance bounds, over all pairs (the m^2 oracle)."""
    reach = 0.5 * sphere_diameter + 0.5 + np.linalg.norm(sphere_velocity) * horizon
    speed = np.zeros(len(centres))
    speed[moving] = speeds
    distance = np.linalg.norm(centres - sphere, axis=1)
    sphere_fibres = set(np.flatnonzero(distance <= reach + speed * horizon).tolist())
    pairs = set()
    is_moving = np.zeros(len(centres), bool)
    is_moving[moving] = True
    for a in moving:
        gap = np.linalg.norm(centres - centres[a], axis=1)
        for b in np.flatnonzero(gap <= 1.0 + (speed[a] + speed) * horizon):
            if b != a and (not is_moving[b] or a < b):
                pairs.add((int(a), int(b)))
    return sphere_fibres, pairs


@pytest.mark.parametrize("seed,movers", [(0, 0), (1, 1), (2, 40), (3, 90), (4, 91), (5, 400)])
def test_candidate_pairs_equal_the_all_pairs_oracle(seed, movers):
    from tfibre.broadphase import BroadPhase
    from tfibre.state import Contacts, State

    rng = np.random.default_rng(seed)
    centres = rng.uniform(LOWER, UPPER, (1500, 3))
    moving = np.sort(rng.choice(len(centres), movers, replace=False)).astype(np.int64)
    speeds = rng.uniform(0.0, 3.0, movers)
    state = State(0.0, np.array([4.0, 4.0, 4.0]), centres, np.tile([1.0, 0, 0], (1500, 1)), Contacts())
    broad = BroadPhase(centres, UPPER)
    found = broad.candidates(state, 0.5, np.array([0.0, 0.0, -1.0]), moving, speeds, 0.3)
    sphere_fibres, pairs = _brute_candidates(centres, state.sphere_position, 0.5,
                                             np.array([0.0, 0.0, -1.0]), moving, speeds, 0.3)
    assert set(found.sphere_fibres.tolist()) == sphere_fibres
    assert len(found.sphere_fibres) == len(sphere_fibres)
    got = list(zip(found.pair_a.tolist(), found.pair_b.tolist()))
    assert set(got) == pairs and len(got) == len(pairs)
    # order: moving-static by (moving fibre, partner), then moving-moving by (a, b)
    static = [(a, b) for a, b in got if b not in set(moving.tolist())]
    both = [(a, b) for a, b in got if b in set(moving.tolist())]
    assert got == static + both and static == sorted(static) and both == sorted(both)
    # the same query again after other fibres stopped (the static mask follows the movers)
    again = broad.candidates(state, 0.5, np.zeros(3), moving[: movers // 2], speeds[: movers // 2], 0.3)
    _, pairs = _brute_candidates(centres, state.sphere_position, 0.5, np.zeros(3),
                                 moving[: movers // 2], speeds[: movers // 2], 0.3)
    assert set(zip(again.pair_a.tolist(), again.pair_b.tolist())) == pairs


@pytest.mark.parametrize("seed,movers", [(0, 1), (1, 40), (2, 400)])
def test_neighbours_after_a_step_equal_the_grid_query(seed, movers):
    """BroadPhase.neighbours after a step of the last candidates (movers advanced by v dt,
    then a projection's small moves): the same (a, b) pairs as a grid query, whether they
    come from the step's candidate pairs (movers with slack) or the grid (the others, and
    every fibre once the projection moved centres by more than the slack allows)."""
    from tfibre.broadphase import BroadPhase
    from tfibre.state import Contacts, State

    rng = np.random.default_rng(seed)
    count, horizon = 1500, 0.3
    centres = rng.uniform(LOWER, UPPER, (count, 3))
    moving = np.sort(rng.choice(count, movers, replace=False)).astype(np.int64)
    velocity = rng.normal(size=(movers, 3)) * rng.uniform(0.0, 2.0, (movers, 1))
    velocity[0] = 0.0                                  # a mover at rest has no slack
    state = State(0.0, np.array([4.0, 4.0, 4.0]), centres.copy(), np.tile([1.0, 0, 0], (count, 1)), Contacts())
    broad = BroadPhase(centres, UPPER)
    broad.candidates(state, 0.5, np.zeros(3), moving, np.linalg.norm(velocity, axis=1), horizon)
    dt = 0.4 * horizon
    broad.step_taken(dt)
    state.centres[moving] += velocity * dt
    pushed = rng.choice(count, 30, replace=False)          # a projection's moves, some off movers
    shift = rng.normal(size=(30, 3)) * 1e-7
    state.centres[pushed] += shift
    broad.moved(state.centres, np.union1d(moving, pushed))          # every move is told
    broad.projected(float(np.max(np.linalg.norm(shift, axis=1))))
    fibres = np.unique(np.concatenate([moving, rng.choice(count, 20, replace=False)]))
    radius = 1.0 + 1e-9

    def as_set(a, b):
        assert len(set(zip(a.tolist(), b.tolist()))) == len(a)      # each pair once
        return set(zip(a.tolist(), b.tolist()))

    def from_grid():
        found = broad.grid.query(state.centres[fibres], np.full(len(fibres), radius), state.centres,
                                 np.ones(count, np.int32))
        return as_set(fibres[found[:, 0]], found[:, 1].astype(np.int64))

    covered = broad._step.covers(fibres, radius)
    assert covered.sum() == (movers - 1 if movers > 1 else 0)   # every mover but the one at rest
    assert as_set(*broad.neighbours(state.centres, fibres, radius)) == from_grid()
    broad.projected(1.0)                                    # beyond any slack: the grid answers
    assert not np.any(broad._step.covers(fibres, radius))
    assert as_set(*broad.neighbours(state.centres, fibres, radius)) == from_grid()


def test_auto_query_uses_the_brute_force_only_where_it_is_cheaper_and_agrees():
    from tfibre.broadphase import BRUTE_FORCE_PAIRS

    rng = np.random.default_rng(5)
    centres = fibre_set(rng, 3000)
    grid = Grid.build(centres, LOWER - 2, UPPER + 2)
    include = np.ones(3000, np.int32)
    for count in (1, 2, 50):
        points, radii = queries(rng, count)
        assert (count * 3000 <= BRUTE_FORCE_PAIRS) == (count <= 2)
        np.testing.assert_array_equal(grid.query(points, radii, centres, include),
                                      grid.query(points, radii, centres, include, method="grid"))


def test_auto_query_searches_the_cells_in_numpy_where_they_hold_few_fibres():
    """A big sphere's query (radius 5.5 L) among 20,000 fibres: the cells hold few enough for
    NumPy, and the pairs are the Taichi kernel's and the brute force's; radii at the exact
    distance of a fibre, plus or minus a few ulps, decide alike."""
    from tfibre.broadphase import NUMPY_GRID_FIBRES

    rng = np.random.default_rng(6)
    centres = rng.uniform(0.0, 30.0, (20000, 3))
    grid = Grid.build(centres, np.full(3, -1.0), np.full(3, 31.0))
    include = (rng.random(20000) < 0.9).astype(np.int32)
    point = np.array([[15.0, 15.0, 15.0]])
    _, slots = grid._cell_slots(point, np.array([5.5]), NUMPY_GRID_FIBRES)
    assert 0 < len(slots) <= NUMPY_GRID_FIBRES
    for radius in (5.5, 1.0, 0.0):
        np.testing.assert_array_equal(grid.query(point, np.array([radius]), centres, include),
                                      grid.query(point, np.array([radius]), centres, include, method="grid"))
    points = centres[rng.integers(0, 20000, 40)] + rng.normal(0.0, 0.01, (40, 3))
    offset = centres[rng.integers(0, 20000, 40)] - points
    radii = np.minimum(np.sqrt(offset[:, 0] ** 2 + offset[:, 1] ** 2 + offset[:, 2] ** 2), 2.0)
    radii *= 1 + rng.integers(-3, 4, 40) * 2.2e-16
    assert_same_pairs(grid, points, radii, centres, include)


@pytest.mark.parametrize("seed,recent_limit", [(0, 4096), (1, 4096), (2, 40)])
def test_neighbour_lists_answer_as_the_brute_force_through_random_moves(seed, recent_limit, monkeypatch):
    """NeighbourLists.query against brute_force_neighbours over 80 rounds of moves (each
    reported), with bodies that move, bodies that stay, the sphere (index N) and masks that
    change: the same pairs in the same order; lists are reused (far fewer made than asked),
    moved fibres are found outside the lists, and a small RECENT_LIMIT starts the lists again."""
    from tfibre import broadphase
    from tfibre.broadphase import NeighbourLists

    monkeypatch.setattr(broadphase, "RECENT_LIMIT", recent_limit)
    rng = np.random.default_rng(seed)
    count = 1500
    centres = rng.uniform(LOWER, UPPER, (count, 3))
    grid = Grid.build(centres, LOWER - 2, UPPER + 2, cell_size=1.0, skin=10.0)   # never stale here
    lists = NeighbourLists(count, skin=0.2)
    sphere = np.array([4.0, 4.0, 4.0])
    cluster = rng.choice(count, 40, replace=False)
    asked = found_outside = 0
    for round_ in range(80):
        if round_ % 10 == 9:                                    # some leave the cluster, others join
            cluster = np.concatenate([cluster[10:], rng.choice(count, 10, replace=False)])
        moving = np.unique(cluster)
        step = rng.normal(size=(len(moving), 3)) * rng.uniform(0.0, 0.04, (len(moving), 1))
        centres[moving] += step
        sphere = sphere + rng.normal(size=3) * 0.02
        lists.moved(moving)
        bodies = np.unique(np.concatenate([moving[: 25], rng.choice(count, 10, replace=False)]))
        points = centres[bodies]
        radii = rng.uniform(0.9, 1.1, len(bodies))
        include = (rng.random(count) < 0.8).astype(np.int32)
        include[moving] = 0 if round_ % 2 else include[moving]
        bodies = np.concatenate([[count], bodies])
        points = np.vstack([sphere[None], points])
        radii = np.concatenate([[1.6], radii])
        got = lists.query(grid, bodies, points, radii, centres, include)
        expected = brute_force_neighbours(points, radii, centres, include)
        assert got.dtype == np.int32
        np.testing.assert_array_equal(got, expected)
        asked += len(bodies)
        stamp = lists.stamp[got[:, 1]]
        found_outside += int(np.count_nonzero(stamp >= lists.made_stamp[bodies[got[:, 0]]]))
    assert found_outside > 100
    if recent_limit < 100:                  # restarted: every list made again after each restart
        assert len(lists.recent) <= recent_limit and lists.made > asked / 3
    else:
        assert lists.made < asked / 3


def test_near_sphere_and_the_candidates_agree_with_the_grid_after_moves():
    """BroadPhase.near_sphere and candidates (through the neighbour lists) after reported moves
    of fibres near the sphere: the grid query's fibres, and the all-pairs oracle's pairs."""
    from tfibre.broadphase import BroadPhase
    from tfibre.state import Contacts, State

    rng = np.random.default_rng(8)
    count = 1500
    centres = rng.uniform(LOWER, UPPER, (count, 3))
    state = State(0.0, np.array([4.0, 4.0, 4.0]), centres, np.tile([1.0, 0, 0], (count, 1)), Contacts())
    broad = BroadPhase(centres, UPPER)
    for round_ in range(12):
        near = np.flatnonzero(np.linalg.norm(state.centres - state.sphere_position, axis=1) < 2.0)
        moving = np.sort(rng.choice(near, min(len(near), 20), replace=False)).astype(np.int64)
        speeds = rng.uniform(0.0, 2.0, len(moving))
        found = broad.candidates(state, 1.0, np.array([0.0, 0.0, -1.0]), moving, speeds, 0.05)
        sphere_fibres, pairs = _brute_candidates(state.centres, state.sphere_position, 1.0,
                                                 np.array([0.0, 0.0, -1.0]), moving, speeds, 0.05)
        assert set(found.sphere_fibres.tolist()) == sphere_fibres
        assert set(zip(found.pair_a.tolist(), found.pair_b.tolist())) == pairs
        state.centres[moving] += rng.normal(size=(len(moving), 3)) * 0.03
        state.sphere_position = state.sphere_position + np.array([0.0, 0.0, -0.03])
        broad.refresh(state.centres, moving)
        expected = broad.grid.query(state.sphere_position[None], np.array([1.0 + 1e-9]), state.centres,
                                    np.ones(count, np.int32))[:, 1]
        np.testing.assert_array_equal(broad.near_sphere(state.centres, state.sphere_position, 1.0 + 1e-9), expected)


def _moving_state(rng, count, movers, horizon_speed=1.0):
    """A random dense state, `movers` fibres moving with random velocities and spins."""
    from tfibre.state import Contacts, State, Velocities

    centres = rng.uniform(LOWER, UPPER, (count, 3))
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    state = State(0.0, np.array([4.0, 4.0, 4.0]), centres, directions, Contacts())
    moving = np.sort(rng.choice(count, movers, replace=False)).astype(np.int64)
    velocity = rng.normal(size=(movers, 3)) * horizon_speed
    spin = np.cross(rng.normal(size=(movers, 3)), directions[moving]) * horizon_speed
    velocity[:3] = 0.0                                       # some movers at rest
    return state, Velocities(np.array([0.0, 0.0, -1.0]), moving, velocity, spin)


def _prefilter_keeps(state, velocities, a, b, horizon):
    """(P,) bool: the pairs (a, b) that fibre_crossing_times' prefilter keeps (its NumPy code)."""
    from tfibre.contacts import _may_cross, _triple_coefficients

    x, p = state.centres, state.directions
    lo, hi = np.minimum(a, b), np.maximum(a, b)           # as find_events passes them
    (vl, wl), (vh, wh) = velocities.of(lo), velocities.of(hi)
    return _may_cross(_triple_coefficients(x[lo], vl, p[lo], wl, x[hi], vh, p[hi], wh), horizon)


@pytest.mark.parametrize("seed,movers,horizon", [(0, 40, 0.01), (1, 200, 0.002), (2, 200, 0.05), (3, 1, 0.1)])
def test_the_crossing_kernel_keeps_every_candidate_the_prefilter_keeps_in_candidate_order(seed, movers, horizon):
    """BroadPhase.crossing_pairs: a subsequence of candidates()' fibre pairs (the same order)
    that holds every pair the NumPy prefilter keeps, and culls the rest of most."""
    from tfibre.broadphase import BroadPhase
    from tfibre.contacts import lengths

    rng = np.random.default_rng(seed)
    state, velocities = _moving_state(rng, 6000, movers)
    speeds = lengths(velocities.fibre)
    broad = BroadPhase(state.centres, UPPER)
    every = broad.candidates(state, 0.5, velocities.sphere, velocities.moving, speeds, horizon)
    listed = list(zip(every.pair_a.tolist(), every.pair_b.tolist()))
    keeps = _prefilter_keeps(state, velocities, every.pair_a, every.pair_b, horizon)
    expected = [pair for pair, keep in zip(listed, keeps) if keep]
    a, b = broad.crossing_pairs(state, velocities, speeds, horizon)
    got = list(zip(a.tolist(), b.tolist()))
    position = {pair: k for k, pair in enumerate(listed)}
    assert all(pair in position for pair in got)                       # candidates only
    assert [position[pair] for pair in got] == sorted(position[pair] for pair in got)   # in their order
    assert set(expected) <= set(got)                                   # every pair the prefilter keeps
    if len(listed) > 1000:
        assert len(got) < 0.5 * len(listed)                             # and it does cull


def test_the_crossing_kernel_keeps_pairs_exactly_at_the_prefilters_edge():
    """Pairs whose horizon puts |c0| at 2 (|c1| h + |c2| h^2 + |c3| h^3) to the last bit (the
    prefilter's decision at its edge, by bisection on h): every pair it keeps, the kernel keeps."""
    from tfibre.broadphase import BroadPhase
    from tfibre.contacts import lengths

    rng = np.random.default_rng(11)
    kept = 0
    for trial in range(30):
        state, velocities = _moving_state(rng, 2, 1 + trial % 2, horizon_speed=1.0)
        state.centres[1] = state.centres[0] + rng.normal(size=3) * 0.2       # within L
        velocities.fibre[:] = rng.normal(size=velocities.fibre.shape)
        velocities._lookup.clear()
        speeds = lengths(velocities.fibre)
        a, b = np.array([0]), np.array([1])
        low, high = 0.0, 10.0
        if not _prefilter_keeps(state, velocities, a, b, high)[0]:
            continue
        for _ in range(200):                                      # the last h it culls, the first it keeps
            middle = 0.5 * (low + high)
            if middle in (low, high):
                break
            low, high = (low, middle) if _prefilter_keeps(state, velocities, a, b, middle)[0] else (middle, high)
        broad = BroadPhase(state.centres, UPPER)
        for horizon in (low, high):
            every = broad.candidates(state, 0.5, velocities.sphere, velocities.moving, speeds, horizon)
            if len(every.pair_a) == 0 or not _prefilter_keeps(state, velocities, every.pair_a, every.pair_b,
                                                               horizon)[0]:
                continue
            found = broad.crossing_pairs(state, velocities, speeds, horizon)
            assert len(found[0]) == 1
            kept += 1
    assert kept >= 10


@pytest.mark.parametrize("seed,moved,bound", [(0, 30, 1e-3), (1, 300, 1e-2), (2, 5, 0.2)])
def test_the_coplanar_kernel_keeps_every_neighbour_pair_within_the_bound(seed, moved, bound):
    """BroadPhase.coplanar_neighbours: pairs of neighbours() (a != b) only, and every one whose
    |(x_lo - x_hi).(p_lo ^ p_hi)| (events.crossed_by_projection's NumPy test) is at most bound."""
    from tfibre.broadphase import BroadPhase
    from tfibre.contacts import cross_product

    rng = np.random.default_rng(seed)
    state, _ = _moving_state(rng, 6000, 1)
    fibres = np.sort(rng.choice(6000, moved, replace=False)).astype(np.int64)
    broad = BroadPhase(state.centres, UPPER)
    radius = 1.0 + 1e-9
    a, b = broad.neighbours(state.centres, fibres, radius)
    a, b = a[a != b], b[a != b]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    x, p = state.centres, state.directions
    triple = np.einsum("ij,ij->i", x[lo] - x[hi], cross_product(p[lo], p[hi]))
    expected = set(zip(a[np.abs(triple) <= bound].tolist(), b[np.abs(triple) <= bound].tolist()))
    got_a, got_b = broad.coplanar_neighbours(state, fibres, radius, bound)
    got = list(zip(got_a.tolist(), got_b.tolist()))
    assert len(set(got)) == len(got) and set(got) <= set(zip(a.tolist(), b.tolist()))
    assert expected <= set(got)
    assert len(got) < len(a)


def test_dense_runs_are_the_same_bit_for_bit_whether_kernels_or_numpy_cull(monkeypatch):
    """The culling kernels change the cost only: a dense run's steps, trajectory and final
    fibres are identical with every step culled by the kernels and with none."""
    from tfibre import broadphase
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    runs = {}
    for mode in ("numpy", "kernel"):
        monkeypatch.setattr(broadphase, "CULLING", mode)
        simulation = Simulation(load_scene("paper-n12", ["numerics.max_events=400"]))
        summary = simulation.run()
        runs[mode] = (summary, simulation.trajectory.arrays()[1], simulation.state.centres.copy(),
                      simulation.state.directions.copy())
    (first, *arrays), (second, *others) = runs["numpy"], runs["kernel"]
    assert first["steps"] == second["steps"] > 200 and first["status"] == second["status"] == "event_limit"
    for one, other in zip(arrays, others):
        np.testing.assert_array_equal(one, other)


def test_the_culling_grid_follows_told_moves_and_rebins_past_its_skin():
    """CullingGrid: its cell-ordered copies equal the state's rows after told moves within the
    skin (no rebinning), and a move past the skin rebins it on the next prepare."""
    from tfibre.broadphase import CULL_SKIN, CullingGrid

    rng = np.random.default_rng(5)
    state, _ = _moving_state(rng, 3000, 1)
    culling = CullingGrid(UPPER)
    culling.prepare(state)
    assert culling.rebins == 1
    for distance, rebinned in ((0.5 * CULL_SKIN, 1), (2.0 * CULL_SKIN, 2)):
        moved = rng.choice(3000, 40, replace=False)
        step = rng.normal(size=(40, 3))
        state.centres[moved] += distance * step / np.linalg.norm(step, axis=1)[:, None]
        state.directions[moved] = np.roll(state.directions[moved], 1, axis=1)
        culling.moved(moved)
        culling.prepare(state)
        assert culling.rebins == rebinned
        order = culling.grid.cell_fibres
        np.testing.assert_array_equal(culling.centres, state.centres[order])
        np.testing.assert_array_equal(culling.directions, state.directions[order])
