"""Contacts the drift projection makes (events.crossed_by_projection) against an unfiltered oracle.

crossed_by_projection tests only the pairs whose triple product the projection's
moves could bring to zero; the oracle tests every pair within 1 L of a moved fibre
by the same formula. They must agree exactly, on moves that push many pairs through
each other and on moves too small to push any.
"""

import numpy as np
import pytest

from tfibre.broadphase import BroadPhase
from tfibre.contacts import PARALLEL_LIMIT, line_parameters
from tfibre.events import crossed_by_projection
from tfibre.state import SIDE_SIDE, Contacts, Model, State, pair_keys


def _oracle(state, fibres, centres_before, directions_before, fibre_count):
    """(lo, hi, sign before) of every pair with a moved fibre that changed sides inside both."""
    x, p = state.centres, state.directions
    x0, p0 = x.copy(), p.copy()
    x0[np.array(sorted(fibres))], p0[np.array(sorted(fibres))] = centres_before, directions_before
    held = set(pair_keys(state.contacts.pairs, fibre_count).tolist())
    out = []
    for a in range(fibre_count):
        for b in range(a + 1, fibre_count):
            if not (a in fibres or b in fibres) or np.linalg.norm(x[a] - x[b]) > 1.0 + 1e-9:
                continue
            if pair_keys(np.array([[a, b]]), fibre_count)[0] in held:
                continue
            signs, insides = [], []
            for xx, pp in ((x0, p0), (x, p)):
                cross = np.cross(pp[a], pp[b])
                la, lb = line_parameters(xx[a][None], pp[a][None], xx[b][None], pp[b][None])
                insides.append(abs(la[0]) <= 0.5 and abs(lb[0]) <= 0.5 and np.linalg.norm(cross) > PARALLEL_LIMIT)
                signs.append(np.sign(np.einsum("ij,ij->i", (xx[a] - xx[b])[None], cross[None])[0]))
            if insides[0] and insides[1] and signs[0] != 0 and signs[1] != signs[0]:
                out.append((a, b, signs[0]))
    return out


@pytest.mark.parametrize("seed, size", [(0, 1e-2), (1, 1e-4), (2, 1e-9), (3, 0.0)])
def test_pairs_pushed_through_each_other_are_found_as_by_testing_every_pair(seed, size):
    rng = np.random.default_rng(seed)
    count = 300
    centres = rng.uniform(0.0, 3.0, (count, 3))
    directions = rng.standard_normal((count, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    # make pairs that nearly meet: fibre 2k + 1 passes within 1e-6 L of fibre 2k's line
    for k in range(0, 60, 2):
        normal = np.cross(directions[k], directions[k + 1])
        normal /= np.linalg.norm(normal)
        centres[k + 1] = (centres[k] + rng.uniform(-0.3, 0.3) * directions[k]
                          + rng.uniform(-0.3, 0.3) * directions[k + 1] + rng.uniform(-1e-6, 1e-6) * normal)
    contacts = Contacts()
    contacts.add([(0, 1)], [1.0], [SIDE_SIDE])          # a held pair is never reported
    state = State(0.0, np.array([10.0, 10.0, 10.0]), centres, directions, contacts)
    model = Model(None, count, 0.5, 20.0, np.array([3.0, 3.0, 3.0]), 1.0)
    fibres = np.sort(rng.choice(count, 80, replace=False))
    before_x, before_p = centres[fibres].copy(), directions[fibres].copy()
    moved_p = directions[fibres] + size * rng.standard_normal((80, 3))
    state.centres[fibres] += size * rng.standard_normal((80, 3))
    state.directions[fibres] = moved_p / np.linalg.norm(moved_p, axis=1, keepdims=True)
    found = crossed_by_projection(model, state, fibres, before_x, before_p, BroadPhase(state.centres, model.column_size))
    expected = _oracle(state, set(fibres.tolist()), before_x, before_p, count)
    assert [(c.pair[0], c.pair[1], c.sign) for c in found] == expected
    if size >= 1e-4:
        assert len(expected) > 0            # the comparison is not vacuous
