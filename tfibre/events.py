"""Contact events of a step (section 2.2): the earliest new contact or change of a held one.

`find_events` cuts the step to the earliest event: a new contact of a
candidate pair (broadphase) found by its constraint type's `first_contacts`,
or a change of a held contact found by its type's `held_events`. Events
within `numerics.event_window` (relative; absolute zero_step/100) of the
earliest happen together. `apply_events` then updates the contact set at the
end of the step: the types' transitions first, then removals, then the new
contacts (appended in candidate order).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .broadphase import Candidates
from .constraints import SPHERE_FIBRE_TYPE, TYPES, NewContact, Transition, _resting_ends, body_mask
from .contacts import (PARALLEL_LIMIT, PLANAR_TOUCH, cross_product, lengths, line_parameters,
                       sphere_fibre_geometry, take_rows)
from .state import END_SIDE, SIDE_SIDE, SPHERE, SPHERE_FIBRE, members, pair_keys


@dataclass
class ContactEvents:
    """Contact changes due at the end of a step."""
    made: list = field(default_factory=list)          # [constraints.NewContact]
    transitions: list = field(default_factory=list)   # [Transition] restricted to the due rows


def find_events(model, state, velocities, horizon: float, broadphase, confinement, numerics):
    """(dt, ContactEvents): the earliest event time in [0, horizon] and what happens then."""
    moving = velocities.moving
    velocity_of = velocities.of
    step = horizon
    found = []           # (NewContact, time)
    speeds = lengths(velocities.fibre) if len(moving) else np.zeros(0)
    # a dense step's fibre pairs: those that may cross, culled by a kernel (the same events)
    culled = confinement.plane_normal is None and len(moving) > 0 and broadphase.culls(len(moving))
    candidates = broadphase.candidates(state, model.sphere_diameter, velocities.sphere, moving,
                                       speeds, horizon, fibre_pairs=not culled)
    if culled:
        candidates = Candidates(candidates.sphere_fibres, *broadphase.crossing_pairs(state, velocities, speeds,
                                                                                      horizon))
    existing = pair_keys(state.contacts.pairs, model.fibre_count)

    # new contacts: each kind that can form first (the confinement says which) among the
    # candidate pairs not yet in contact
    fibres = candidates.sphere_fibres
    if fibres.size:
        fibres = fibres[~members(pair_keys(np.column_stack([np.full(fibres.size, SPHERE), fibres]),
                                           model.fibre_count), existing)]
    lo, hi = np.minimum(candidates.pair_a, candidates.pair_b), np.maximum(candidates.pair_a, candidates.pair_b)
    every_pair = Candidates(fibres, lo, hi)
    if lo.size:
        fresh = ~members(pair_keys(np.column_stack([lo, hi]), model.fibre_count), existing)
        lo, hi = lo[fresh], hi[fresh]
    fresh_candidates = Candidates(fibres, lo, hi)
    for constraint in TYPES:
        if constraint.kind in confinement.first_contact_kinds:
            made, bound = constraint.first_contacts(model, state,
                                                    every_pair if constraint.repeats_pairs else fresh_candidates,
                                                    velocities, horizon, numerics, confinement)
            step = min(step, bound)
            found += made

    # held contacts on a moving fibre: each type's own events
    held = []
    contacts = state.contacts
    if len(contacts) and len(moving):
        pairs = contacts.pairs
        mask = body_mask(model.fibre_count, moving)
        on = (pairs[:, 0] != SPHERE) & (mask[pairs[:, 0] + 1] | mask[pairs[:, 1] + 1])
        for constraint in TYPES:
            rows = np.flatnonzero(on & (contacts.kind == constraint.kind))
            if rows.size == 0:
                continue
            transitions = constraint.held_events(state, rows, velocity_of, horizon, numerics, confinement)
            for transition in transitions:
                held.append(transition)
            times = np.concatenate([transition.times for transition in transitions]) if transitions else []
            if np.any(np.isfinite(times)):
                step = min(step, float(np.min(times)))

    limit = step * (1 + numerics.event_window) + numerics.zero_step / 100
    made = [contact for contact, time in found if time <= limit]
    due = []
    for transition in held:
        now = transition.times <= limit
        if np.any(now):
            due.append(Transition(transition.kind, transition.name, transition.rows[now],
                                  transition.times[now],
                                  None if transition.data is None else transition.data[now]))
    broadphase.step_taken(step)
    return step, ContactEvents(made, due)


def apply_events(model, state, events: ContactEvents, counters) -> None:
    """Update the contact set at the end of a step (positions already advanced)."""
    contacts = state.contacts
    keep = np.ones(len(contacts), bool)
    for transition in events.transitions:
        TYPES[transition.kind].transition(model, state, transition, keep, counters)
    if not np.all(keep):
        contacts.keep(keep)
    if events.made:
        references = [np.zeros(3) if c.reference is None else c.reference for c in events.made]
        contacts.add([c.pair for c in events.made], [c.sign for c in events.made],
                     [c.kind for c in events.made], references)
        spheres = sum(1 for c in events.made if c.kind == SPHERE_FIBRE)
        counters.made_sphere_fibre += spheres
        counters.made_fibre_fibre += len(events.made) - spheres


def touched_by_projection(model, state, broadphase, numerics) -> list:
    """Sphere-fibre contacts the drift projection made: fibres it brought within touch of the
    sphere (gap < numerics.touch_tolerance) that the sphere did not hold.

    The projection moves the sphere by up to its largest shift to close the gaps of held
    contacts; next to a fibre the step was cut short of (an approach the conservative
    advancement had not resolved), that can push the sphere into it. Such a fibre
    touches the sphere: it becomes a contact, and is projected with the others."""
    if model.fibre_count == 0:
        return []
    reach = 0.5 * model.sphere_diameter + 0.5 + 1e-9
    fibres = broadphase.near_sphere(state.centres, state.sphere_position, reach)
    held = state.contacts.touching_sphere()
    fibres = fibres[~members(fibres, held)]
    if fibres.size == 0:
        return []
    gap, _, _ = sphere_fibre_geometry(state.sphere_position, model.sphere_diameter,
                                      state.centres[fibres], state.directions[fibres])
    return [NewContact((SPHERE, int(f)), SPHERE_FIBRE, 1.0) for f in fibres[gap < numerics.touch_tolerance]]


NEIGHBOUR_RADIUS = 1.0 + 1e-9     # [L] centre distance within which the projection's crossings are sought


def _neighbour_pairs(model, state, fibres, centres_before, broadphase, fresh: bool,
                     near=None, moved=None, coplanar=None) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) sorted unique fibre pairs, lo < hi, of a fibre of `fibres` (moved by a
    projection from `centres_before`) and a neighbour whose centre is within L (the broad
    phase's neighbours); `fresh`: only pairs not in contact; `near(lo, hi)`: a mask of the
    pairs to keep, applied before the rest; `moved`: |centres - centres_before| of `fibres`,
    where the caller has it; `coplanar`: a bound on |triple product| that `near` applies (in
    3-D), with which many fibres' neighbours are culled by a kernel first (the same pairs)."""
    empty = np.zeros(0, np.int64)
    if len(fibres) == 0:
        return empty, empty
    if moved is None:
        moved = lengths(state.centres[fibres] - centres_before)
    broadphase.projected(float(np.max(moved)))
    if coplanar is not None and broadphase.culls(len(fibres)):
        a, b = broadphase.coplanar_neighbours(state, fibres, NEIGHBOUR_RADIUS, coplanar)
    else:
        a, b = broadphase.neighbours(state.centres, fibres, NEIGHBOUR_RADIUS)
        keep = a != b
        a, b = a[keep], b[keep]
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    if near is not None:
        keep = near(lo, hi)
        lo, hi = lo[keep], hi[keep]
    keys = np.unique(pair_keys(np.column_stack([lo, hi]), model.fibre_count))
    if fresh:
        keys = keys[~members(keys, pair_keys(state.contacts.pairs, model.fibre_count))]
    n = model.fibre_count + 1
    return keys // n - 1, keys % n - 1


def _before_projection(state, rows, fibres, centres_before, directions_before):
    """Centres and directions of fibres `rows` before the projection moved `fibres` (sorted)."""
    x, p = state.centres[rows], state.directions[rows]
    where = np.minimum(np.searchsorted(fibres, rows), len(fibres) - 1)
    hit = fibres[where] == rows
    x[hit], p[hit] = centres_before[where[hit]], directions_before[where[hit]]
    return x, p


def crossed_by_projection(model, state, fibres, centres_before, directions_before, broadphase) -> list:
    """Side-side contacts the drift projection made: pairs of a fibre of `fibres` (moved by the
    projection from centres_before, directions_before) and a neighbour that the projection
    pushed through each other (the triple product changed sign while the lines meet inside
    both fibres, at more than numerics' degeneracy angle). Each becomes a contact with the
    sign it had before, so that the next projection puts the pair back on its own sides.

    The pairs are first cut to those nearly coplanar now: one the projection pushed through
    has triple products of opposite signs (or zero) before and after, so |after| is at most
    their difference, which the test below bounds by each pair's `reach`; with the largest
    moves of any fibre in place of the pair's own, that bound holds for every pair (and the
    cut keeps every pair the test would find, each computed alike: the same contacts)."""
    if len(fibres) == 0:
        return []
    moved_x = lengths(state.centres[fibres] - centres_before)
    moved_p = lengths(state.directions[fibres] - directions_before)
    largest_x, largest_p = 2.0 * float(np.max(moved_x)), 2.0 * float(np.max(moved_p))
    bound = (2.0 * (largest_x + (NEIGHBOUR_RADIUS + 2.0 * largest_x) * largest_p) + 1e-12) * (1.0 + 1e-9)

    def nearly_coplanar(lo, hi):
        x, p = state.centres, state.directions
        after = np.einsum("ij,ij->i", take_rows(x, lo) - take_rows(x, hi), cross_product(take_rows(p, lo), take_rows(p, hi)))
        return np.abs(after) <= bound

    lo, hi = _neighbour_pairs(model, state, fibres, centres_before, broadphase, fresh=True, near=nearly_coplanar,
                              moved=moved_x, coplanar=bound)
    if lo.size == 0:
        return []
    before = lambda rows: _before_projection(state, rows, fibres, centres_before, directions_before)

    def sign_inside(xa, pa, xb, pb, cross=None):
        cross = cross_product(pa, pb) if cross is None else cross
        la, lb = line_parameters(xa, pa, xb, pb)
        inside = (np.abs(la) <= 0.5) & (np.abs(lb) <= 0.5) & (lengths(cross) > PARALLEL_LIMIT)
        return np.sign(np.einsum("ij,ij->i", xa - xb, cross)), inside

    (xa, pa), (xb, pb) = before(lo), before(hi)
    cross = cross_product(pa, pb)
    triple = np.einsum("ij,ij->i", xa - xb, cross)
    # Only a pair whose triple product the projection's moves can bring to zero is tested
    # further: with d = x_a - x_b and c = p_a ^ p_b, |c| <= 1, the change of d.c is at most
    # |dd| + |d'| (|dp_a| + |dp_b|) (doubled, plus 1e-12, for rounding). Each row is
    # computed on its own, so the pairs kept are tested as they were among all.
    dx = lengths(state.centres[lo] - xa) + lengths(state.centres[hi] - xb)
    dp = lengths(state.directions[lo] - pa) + lengths(state.directions[hi] - pb)
    reach = 2.0 * (dx + (lengths(xa - xb) + dx) * dp) + 1e-12
    maybe = (triple != 0.0) & (np.abs(triple) <= reach)
    lo, hi = lo[maybe], hi[maybe]
    sign_before, inside_before = sign_inside(xa[maybe], pa[maybe], xb[maybe], pb[maybe], cross[maybe])
    sign_after, inside_after = sign_inside(state.centres[lo], state.directions[lo],
                                           state.centres[hi], state.directions[hi])
    crossed = inside_after & inside_before & (sign_before != 0) & (sign_after != sign_before)
    return [NewContact((int(i), int(j)), SIDE_SIDE, float(s))
            for i, j, s in zip(lo[crossed], hi[crossed], sign_before[crossed])]


def planar_crossed_by_projection(model, state, fibres, centres_before, directions_before, broadphase,
                                 plane_normal, start=None) -> list:
    """End-side contacts the drift projection made in a plane (the monolayer's counterpart of
    crossed_by_projection): an end of a fibre that the projection pushed across the axis of a
    neighbour (its signed distance from that axis changed sign, the end within the
    neighbour's length afterwards), one of the pair having moved in this sweep (`fibres`,
    from centres_before, directions_before). Ends already resting on the other fibre are left
    out. Each becomes an END_SIDE contact whose normal is the side the end was on before,
    so that the next projection puts it back there.

    `start` (fibres sorted, centres, directions): where the fibres the projection has moved
    so far were when it began; "before" is then that, not the start of this sweep. Two fibres
    lying on each other with their ends together (a fully overlapped bundle) can cross at the
    corner in one sweep with only one end inside the other's length (a contact is made for
    it), and cross back in the next with the other end inside: against the sweep's start that
    end came from the wrong side, and its contact would hold the two ends on opposite sides,
    a pair of gaps summing to zero that no move opens (nL^2 = 6, fig18-s0.4 p5 r4, t = 32.18)."""
    lo, hi = _neighbour_pairs(model, state, fibres, centres_before, broadphase, fresh=False)
    if lo.size == 0:
        return []
    skip = _resting_ends(state.contacts, lo, hi, model.fibre_count)
    e = np.asarray(plane_normal, np.float64)
    before = (fibres, centres_before, directions_before) if start is None else start
    then = {body: _before_projection(state, rows, *before) for body, rows in (("lo", lo), ("hi", hi))}
    now = {"lo": (state.centres[lo], state.directions[lo]), "hi": (state.centres[hi], state.directions[hi])}
    made = []
    for column, (end_body, side_body, sign) in enumerate((("lo", "hi", 1.0), ("lo", "hi", -1.0),
                                                          ("hi", "lo", 1.0), ("hi", "lo", -1.0))):
        def offsets(frame):
            (xe, pe), (xs, ps) = frame[end_body], frame[side_body]
            tip = xe + 0.5 * sign * pe
            side_normal = cross_product(ps, e)
            return np.einsum("ij,ij->i", tip - xs, side_normal), np.einsum("ij,ij->i", tip - xs, ps), side_normal
        f_then, _, normal_then = offsets(then)
        f_now, along_now, _ = offsets(now)
        crossed = ((f_then != 0.0) & (np.sign(f_now) == -np.sign(f_then))
                   & (np.abs(along_now) <= 0.5 + PLANAR_TOUCH))
        if skip is not None:
            crossed &= ~skip[:, column]
        ends, sides = (lo, hi) if end_body == "lo" else (hi, lo)
        for k in np.flatnonzero(crossed):
            reference = np.sign(f_then[k]) * normal_then[k] / np.linalg.norm(normal_then[k])
            made.append(NewContact((int(ends[k]), int(sides[k])), END_SIDE, sign, reference))
    return made


def refresh_held(state, plane_normal=None) -> None:
    """Let each type refresh what its contacts carry from step to step (`plane_normal`: the
    confinement's plane, None in 3-D)."""
    for constraint in TYPES:
        rows = np.flatnonzero(state.contacts.kind == constraint.kind)
        if rows.size:
            constraint.after_step(state, rows, plane_normal)


def sliding_step_limit(model, state, velocities, turn: float) -> float:
    """Step cap while the sphere slides on fibres: its contact normals turn by <= `turn` [rad].

    A normal of a sphere-fibre contact turns at |U - v_contact|_tangential / (sigma/2);
    with velocities frozen over a step the path cuts the curve, so the error of the
    frozen-velocity step is first order in that angle (numerics.contact_turn; 0: no cap).
    """
    contacts = state.contacts
    rows = np.flatnonzero(contacts.kind == SPHERE_FIBRE)
    if turn <= 0.0 or rows.size == 0:
        return np.inf
    _, lam, normal, _ = SPHERE_FIBRE_TYPE.geometry(model, state, rows)
    fibre_velocity, fibre_spin = velocities.of(contacts.pairs[rows, 1])
    velocity = fibre_velocity + lam[:, 1:2] * fibre_spin
    relative = velocities.sphere - velocity
    tangential = relative - np.einsum("ij,ij->i", relative, normal)[:, None] * normal
    rate = lengths(tangential).max() / (0.5 * model.sphere_diameter)
    return turn / rate if rate > 0.0 else np.inf
