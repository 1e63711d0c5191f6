"""Contact constraints: one type per contact kind (section 2.2).

A contact is a row of `state.Contacts`: a pair (body a, fibre b), a kind, a
sign and a carried reference normal. Its kind names one ConstraintType here,
which owns everything kind-specific:

* `geometry`: gap [L], contact parameters lam_a, lam_b [L] along the two
  bodies, the unit normal n (pushing a away from b) and |p_a ^ p_b|;
* `jacobian_rows`: its rows of J from that geometry; a normal point contact
  has gap rate  n.(v_a + lam_a dp_a/dt) - n.(v_b + lam_b dp_b/dt)  (the
  sphere has no lam), which the three types of today share; a tangential
  (friction) or bilateral (lubrication) type defines rows of its own;
* `held_events`: times within a step at which a held contact changes kind or
  ends (`Transition`s), and `transition`, what happens then;
* `first_contacts`: the new contacts of its kind among a step's candidate
  pairs (broadphase) and the times they form; the confinement says which
  kinds can form first (confinement.first_contact_kinds).

The engine and the solver see only kinds, geometry and Jacobians.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from . import contacts as geo
from .state import END_SIDE, SIDE_SIDE, SPHERE, SPHERE_FIBRE, members


@dataclass
class ContactGeometry:
    """Geometry of K contacts: gap (K,) [L], lam (K, 2) on body a and b [L], normal (K, 3)
    unit from b to a, cross_norm (K,) |p_a ^ p_b| (1 for sphere contacts)."""
    gap: np.ndarray
    lam: np.ndarray
    normal: np.ndarray
    cross_norm: np.ndarray

    @classmethod
    def empty(cls, count: int) -> "ContactGeometry":
        return cls(np.zeros(count), np.zeros((count, 2)), np.zeros((count, 3)), np.ones(count))


@dataclass
class NewContact:
    """A contact that forms during the step: the pair (body a, fibre b), kind, sign, reference."""
    pair: tuple
    kind: int
    sign: float
    reference: np.ndarray | None = None


@dataclass
class Transition:
    """Held contacts `rows` that change at `times` (inf: not in this step) by `name`;
    `data` is what the type needs to apply it (e.g. the triple-product sign)."""
    kind: int
    name: str
    rows: np.ndarray
    times: np.ndarray
    data: np.ndarray | None = None


def normal_point_rows(matrix, index, pairs, lam, normal, slot) -> None:
    """Fill rows `index` of J: gap rate n.(v_a + lam_a dp_a/dt) - n.(v_b + lam_b dp_b/dt).

    pairs (k, 2), lam (k, 2), normal (k, 3) of these rows; slot[f] is fibre f's
    place among the moving bodies (-1: it does not move). The sphere (body a =
    SPHERE) has columns 0:3 and no lam; fibre s has 3 + 6 s (dx/dt) and 6 + 6 s (dp/dt).
    """
    row, column, value = normal_point_entries(index, pairs, lam, normal, slot)
    matrix[row, column] = value


def normal_point_entries(index, pairs, lam, normal, slot) -> tuple:
    """The non-zeros of normal_point_rows' rows as (row, column, value) arrays: the
    sphere's 3 columns, then 6 per moving fibre of the pair (those J may hold)."""
    row, column, value = [], [], []
    with_sphere = pairs[:, 0] == SPHERE
    row.append(np.repeat(index[with_sphere], 3))
    column.append(np.tile(np.arange(3), int(np.count_nonzero(with_sphere))))
    value.append(normal[with_sphere].ravel())
    for end, side in ((0, 1.0), (1, -1.0)):
        body = pairs[:, end]
        s = np.where(body >= 0, slot[np.maximum(body, 0)], -1)
        use = s >= 0
        row.append(np.repeat(index[use], 6))
        column.append((3 + 6 * s[use][:, None] + np.arange(6)).ravel())
        n = side * normal[use]
        value.append(np.concatenate([n, lam[use, end][:, None] * n], axis=1).ravel())
    return np.concatenate(row), np.concatenate(column), np.concatenate(value)


class ConstraintType(ABC):
    """Base of the contact kinds: a normal point contact, unilateral (force >= 0).

    `repeats_pairs`: whether a contact of this kind can form on a pair of bodies already in
    contact (first_contacts then sees those pairs too)."""
    kind: int = -1
    name: str = ""
    repeats_pairs: bool = False

    @abstractmethod
    def geometry(self, model, state, rows: np.ndarray) -> tuple:
        """(gap (K,), lam (K, 2), normal (K, 3), cross_norm (K,)) of the contacts `rows`."""

    def jacobian_rows(self, matrix, index, pairs, lam, normal, slot) -> None:
        """Fill rows `index` of J (see normal_point_rows; a normal point contact)."""
        normal_point_rows(matrix, index, pairs, lam, normal, slot)

    def first_contacts(self, model, state, candidates, velocities, horizon, numerics,
                       confinement) -> tuple[list, float]:
        """([(NewContact, time)], bound): contacts of this kind that form within [0, horizon]
        among `candidates` (sphere_fibres, pair_a, pair_b: pairs not yet in contact), and the
        earliest time the step must stop at (inf: none; it can come before any contact
        when an approach is not resolved)."""
        return [], np.inf

    def held_events(self, state, rows, velocity_of, horizon, numerics, confinement=None) -> list[Transition]:
        """Changes of the held contacts `rows` of this kind within [0, horizon]."""
        return []

    def transition(self, model, state, transition: Transition, keep: np.ndarray, counters) -> None:
        """Apply a due transition: change rows of state.contacts in place, clear `keep` to drop."""

    def after_step(self, state, rows: np.ndarray, plane_normal=None) -> None:
        """Refresh what the contacts `rows` carry from step to step (after the projection);
        `plane_normal`: the confinement's plane (None in 3-D)."""


class SphereFibre(ConstraintType):
    """The sphere on fibre b, on its side or at an end: gap = |c - closest point| - sigma/2.

    It ends only by force: the closest point moves from the side to an end
    continuously, so side and end are one type."""
    kind, name = SPHERE_FIBRE, "sphere-fibre"

    def geometry(self, model, state, rows):
        fibre = state.contacts.pairs[rows, 1]
        gap, lam_b, normal = geo.sphere_fibre_geometry(
            state.sphere_position, model.sphere_diameter, geo.take_rows(state.centres, fibre),
            geo.take_rows(state.directions, fibre))
        lam = np.zeros((len(rows), 2))
        lam[:, 1] = lam_b
        return gap, lam, normal, np.ones(len(rows))

    def first_contacts(self, model, state, candidates, velocities, horizon, numerics, confinement):
        """The sphere against the candidate fibres: conservative advancement of the gap."""
        fibres = candidates.sphere_fibres
        if fibres.size == 0:
            return [], np.inf
        v, w = velocities.of(fibres)
        t, touched = geo.sphere_touch_times(state.sphere_position, velocities.sphere, model.sphere_diameter,
                                            geo.take_rows(state.centres, fibres), v, geo.take_rows(state.directions, fibres),
                                            w, horizon,
                                            touch_tolerance=numerics.touch_tolerance,
                                            max_iterations=numerics.touch_iterations,
                                            curvature=numerics.touch_curvature
                                            or confinement.plane_normal is not None)
        finite = np.isfinite(t)
        if not np.any(finite):
            return [], np.inf
        hit = finite & touched
        found = [(NewContact((SPHERE, int(f)), SPHERE_FIBRE, 1.0), time) for f, time in zip(fibres[hit], t[hit])]
        return found, float(np.min(t[finite]))


class SideSide(ConstraintType):
    """Fibres a and b touching along their sides: the lines meet; n = sign (p_a ^ p_b)/|p_a ^ p_b|.

    sign is the triple product's sign before the contact formed, so the gap
    (x_a - x_b).n stays positive while the fibres keep their sides."""
    kind, name = SIDE_SIDE, "side-side"

    def geometry(self, model, state, rows):
        pairs, sign = state.contacts.pairs[rows], state.contacts.sign[rows]
        a, b = pairs[:, 0], pairs[:, 1]
        x, p = state.centres, state.directions
        gap, lam_a, lam_b, normal, cross_norm = geo.fibre_fibre_geometry(geo.take_rows(x, a), geo.take_rows(p, a),
                                                                          geo.take_rows(x, b), geo.take_rows(p, b), sign)
        return gap, np.column_stack([lam_a, lam_b]), normal, cross_norm

    def first_contacts(self, model, state, candidates, velocities, horizon, numerics, confinement):
        """Candidate fibre pairs whose segments pass through each other: the cubic (2.2)."""
        a, b = candidates.pair_a, candidates.pair_b
        if a.size == 0:
            return [], np.inf
        (va, wa), (vb, wb) = velocities.of(a), velocities.of(b)
        x, p = state.centres, state.directions
        t, sign = geo.fibre_crossing_times(geo.take_rows(x, a), va, geo.take_rows(p, a), wa,
                                           geo.take_rows(x, b), vb, geo.take_rows(p, b), wb, horizon)
        finite = np.isfinite(t)
        if not np.any(finite):
            return [], np.inf
        found = [(NewContact((int(i), int(j)), SIDE_SIDE, float(s)), time)
                 for i, j, s, time in zip(a[finite], b[finite], sign[finite], t[finite])]
        return found, float(np.min(t[finite]))

    def held_events(self, state, rows, velocity_of, horizon, numerics, confinement=None):
        a, b = state.contacts.pairs[rows, 0], state.contacts.pairs[rows, 1]
        (va, wa), (vb, wb) = velocity_of(a), velocity_of(b)
        x, p = state.centres, state.directions
        t = geo.slide_off_times(x[a], va, p[a], wa, x[b], vb, p[b], wb, horizon,
                                samples=numerics.slide_samples, margin=numerics.end_hysteresis)
        return [Transition(self.kind, "reached_end", rows, t)]

    def transition(self, model, state, transition, keep, counters):
        """A contact point reached an end: the end now rests on the other side (END_SIDE),
        or, where both points passed an end, the fibres part."""
        contacts, rows = state.contacts, transition.rows
        _, lam, normal, _ = self.geometry(model, state, rows)
        over_a, over_b = np.abs(lam[:, 0]) - 0.5, np.abs(lam[:, 1]) - 0.5
        both = (over_a > 0.0) & (over_b > 0.0)          # two ends meet: the fibres part
        keep[rows[both]] = False
        counters.slid_off += int(np.count_nonzero(both))
        on_a = ~both & (over_a >= over_b)                # the end of a now rests on b's side
        on_b = ~both & ~on_a                             # the end of b rests on a's side
        contacts.kind[rows[~both]] = END_SIDE
        contacts.sign[rows[on_a]] = np.sign(lam[on_a, 0])
        contacts.reference[rows[on_a]] = normal[on_a]
        contacts.pairs[rows[on_b]] = contacts.pairs[rows[on_b]][:, ::-1]
        contacts.sign[rows[on_b]] = np.sign(lam[on_b, 1])
        contacts.reference[rows[on_b]] = -normal[on_b]
        counters.reached_end += int(np.count_nonzero(~both))


class EndSide(ConstraintType):
    """The end x_a + sign p_a/2 of fibre a pressed on the side of b; n (carried as `reference`)
    is the unit vector from b's axis to that end.

    Formed from a side contact whose point reached an end of a (in 3-D an end
    meets a side first only on a set of measure zero) or, for fibres in one
    plane, on its own (`first_contacts`). Ends when the end leaves b's side,
    and becomes a side contact again when the lines cross inside both fibres."""
    kind, name = END_SIDE, "end-side"
    repeats_pairs = True        # in a plane: the two ends of an overlap of nearly aligned fibres

    def geometry(self, model, state, rows):
        contacts = state.contacts
        a, b = contacts.pairs[rows, 0], contacts.pairs[rows, 1]
        sign = contacts.sign[rows]
        tips = state.centres[a] + 0.5 * sign[:, None] * state.directions[a]
        gap, lam_b, normal = geo.end_side_geometry(tips, state.centres[b], state.directions[b],
                                                   contacts.reference[rows])
        return gap, np.column_stack([0.5 * sign, lam_b]), normal, np.ones(len(rows))

    def first_contacts(self, model, state, candidates, velocities, horizon, numerics, confinement):
        """Candidate pairs of fibres in the confinement's plane: an end of one reaching the
        other's side (contacts.planar_end_side_times); the end's fibre becomes body a.

        A pair may already be in contact: an end resting on the other fibre is not tested
        again, but the other ends are, so that two nearly aligned fibres touching at one end
        of their overlap get a second contact at its other end when they would otherwise
        turn through each other (in a plane the lines then cross along the overlap)."""
        a, b = candidates.pair_a, candidates.pair_b
        if a.size == 0 or confinement.plane_normal is None:
            return [], np.inf
        skip = _resting_ends(state.contacts, a, b, model.fibre_count)
        (va, wa), (vb, wb) = velocities.of(a), velocities.of(b)
        t, swap, end, reference = geo.planar_end_side_times(
            state.centres[a], va, state.directions[a], wa, state.centres[b], vb, state.directions[b], wb,
            horizon, confinement.plane_normal, samples=numerics.slide_samples, skip=skip)
        finite = np.flatnonzero(np.isfinite(t))
        if finite.size == 0:
            return [], np.inf
        found = []
        for k in finite:
            pair = (int(b[k]), int(a[k])) if swap[k] else (int(a[k]), int(b[k]))
            found.append((NewContact(pair, END_SIDE, float(end[k]), reference[k]), t[k]))
        return found, float(np.min(t[finite]))

    def held_events(self, state, rows, velocity_of, horizon, numerics, confinement=None):
        contacts = state.contacts
        a, b = contacts.pairs[rows, 0], contacts.pairs[rows, 1]
        (va, wa), (vb, wb) = velocity_of(a), velocity_of(b)
        x, p = state.centres, state.directions
        planar = confinement is not None and confinement.plane_normal is not None
        left = geo.end_slide_off_times(x[a], va, p[a], wa, contacts.sign[rows], x[b], vb, p[b], wb,
                                       horizon, samples=numerics.slide_samples,
                                       margin=geo.PLANAR_CORNER if planar else 0.0)
        crossed, sign = geo.fibre_crossing_times(x[a], va, p[a], wa, x[b], vb, p[b], wb, horizon,
                                                 end_margin=numerics.end_margin)
        return [Transition(self.kind, "left_side", rows, left),
                Transition(self.kind, "crossed", rows, crossed, sign)]

    def transition(self, model, state, transition, keep, counters):
        contacts, rows = state.contacts, transition.rows
        if transition.name == "crossed":     # the lines cross inside both: a side contact again
            contacts.kind[rows] = SIDE_SIDE
            contacts.sign[rows] = transition.data
            counters.end_became_side += len(rows)
        else:                                # the end slid off b
            keep[rows] = False
            counters.slid_off += len(rows)

    def after_step(self, state, rows, plane_normal=None):
        """Carry the normal along: the unit vector from b's axis to a's end now.

        In a plane with unit normal e it is the side's in-plane normal p_b ^ e on the side the
        end was on, also while the end rests beyond b's end (within contacts.PLANAR_CORNER):
        there the direction from b's end point to a's end, the 3-D rule, is that of a vector
        of 1e-8 L, which can lie along b's axis; the solve then finds the end separating along
        the axis, breaks the contact, and the end, crossing b's line within the margin, makes
        it again at once (README, "Monolayer", "Slow realizations")."""
        contacts = state.contacts
        a, b = contacts.pairs[rows, 0], contacts.pairs[rows, 1]
        if plane_normal is not None:
            side_normal = geo.cross_product(state.directions[b], np.asarray(plane_normal, np.float64))
            side_normal /= geo.lengths(side_normal)[:, None]
            side = np.sign(np.einsum("ij,ij->i", contacts.reference[rows], side_normal))
            contacts.reference[rows] = np.where(side[:, None] < 0.0, -side_normal, side_normal)
            return
        tips = state.centres[a] + 0.5 * contacts.sign[rows, None] * state.directions[a]
        lam_b = np.clip(np.einsum("ij,ij->i", tips - state.centres[b], state.directions[b]), -0.5, 0.5)
        separation = tips - state.centres[b] - lam_b[:, None] * state.directions[b]
        length = geo.lengths(separation)
        fine = length > 0.0
        contacts.reference[rows[fine]] = separation[fine] / length[fine, None]


def _resting_ends(contacts, a: np.ndarray, b: np.ndarray, fibre_count: int) -> np.ndarray:
    """(P, 4) bool for fibre pairs (a, b): whether a's +1 end, a's -1 end, b's +1 end, b's -1
    end already rests on the other fibre (a held END_SIDE contact); None when no pair is in
    contact."""
    rows = np.flatnonzero(contacts.kind == END_SIDE)
    if rows.size == 0:
        return None
    held_a, held_b = contacts.pairs[rows, 0], contacts.pairs[rows, 1]
    n = fibre_count + 1
    keys = {}
    for end_fibre, side_fibre, sign in zip(held_a, held_b, contacts.sign[rows]):
        keys.setdefault(int(min(end_fibre, side_fibre)) * n + int(max(end_fibre, side_fibre)), []).append(
            (int(end_fibre), float(sign)))
    skip = np.zeros((len(a), 4), bool)
    pair = np.minimum(a, b) * n + np.maximum(a, b)
    for k in np.flatnonzero(members(pair, list(keys))):
        for end_fibre, sign in keys[int(pair[k])]:
            skip[k, (0 if end_fibre == a[k] else 2) + (0 if sign > 0 else 1)] = True
    return skip


SPHERE_FIBRE_TYPE, SIDE_SIDE_TYPE, END_SIDE_TYPE = SphereFibre(), SideSide(), EndSide()
TYPES: tuple[ConstraintType, ...] = (SPHERE_FIBRE_TYPE, SIDE_SIDE_TYPE, END_SIDE_TYPE)  # by kind
_ALL_NORMAL_POINT = all(type(t).jacobian_rows is ConstraintType.jacobian_rows for t in TYPES)


def contact_geometry(model, state, rows: np.ndarray):
    """(gap, lam, normal, cross_norm) of the contacts `rows`, each from its own type."""
    rows = np.asarray(rows, np.int64)
    out = ContactGeometry.empty(len(rows))
    kinds = state.contacts.kind[rows]
    for constraint in TYPES:
        mine = kinds == constraint.kind
        if np.any(mine):
            gap, lam, normal, cross_norm = constraint.geometry(model, state, rows[mine])
            out.gap[mine], out.lam[mine], out.normal[mine], out.cross_norm[mine] = gap, lam, normal, cross_norm
    return out.gap, out.lam, out.normal, out.cross_norm


def jacobian(pairs: np.ndarray, lam: np.ndarray, normal: np.ndarray, bodies: np.ndarray,
             fibre_count: int, kinds: np.ndarray | None = None, sparse: bool = False):
    """Contact Jacobian J (K, 3 + 6 m): gap rates = J v, each row from its contact's type.

    Degrees of freedom: the sphere (3), then for each fibre of `bodies`
    (sorted) its centre velocity (3) and dp/dt (3); bodies not in `bodies`
    do not move. kinds (K,): the contacts' kinds (default: all normal point
    contacts, whose rows every type of today shares). `sparse`: J as a
    scipy.sparse CSR matrix of its entries (normal point rows only, as every
    type of today has), the same numbers.
    """
    count = len(pairs)
    slot = body_slots(fibre_count, bodies)
    shape = (count, 3 + 6 * len(bodies))
    index = np.arange(count)
    if sparse:
        if not (kinds is None or _ALL_NORMAL_POINT):
            raise ValueError("a sparse Jacobian needs normal point rows")
        return csr(*normal_point_entries(index, pairs, lam, normal, slot), shape)
    matrix = np.zeros(shape)
    if kinds is None or _ALL_NORMAL_POINT:      # one pass where every type has normal point rows
        normal_point_rows(matrix, index, pairs, lam, normal, slot)
        return matrix
    for constraint in TYPES:
        mine = kinds == constraint.kind
        if np.any(mine):
            constraint.jacobian_rows(matrix, index[mine], pairs[mine], lam[mine], normal[mine], slot)
    return matrix


def body_slots(fibre_count: int, bodies: np.ndarray) -> np.ndarray:
    """(fibre_count,) int64: each fibre's place in `bodies` (its 6 columns at 3 + 6 slot of a
    Jacobian), -1 for a fibre that does not move."""
    slot = np.full(fibre_count, -1, np.int64)
    slot[bodies] = np.arange(len(bodies))
    return slot


def takes_blocks(count: int, mobility) -> bool:
    """True where a system of `count` contacts is held as ContactBlocks (assemble and the
    frictional friction.assemble_frictional): from SPARSE_FROM contacts, every type with normal
    point rows, and a block-diagonal mobility."""
    return count >= SPARSE_FROM and _ALL_NORMAL_POINT and getattr(mobility, "takes_blocks", False)


def csr(row, column, value, shape):
    """scipy.sparse CSR matrix of the entries (row, column, value) (no two at one place)."""
    import scipy.sparse

    order = np.argsort(np.asarray(row, np.int64) * shape[1] + column)   # one key: faster than lexsort
    pointer = np.zeros(shape[0] + 1, np.int64)
    np.cumsum(np.bincount(row, minlength=shape[0]), out=pointer[1:])
    return scipy.sparse.csr_matrix((value[order], column[order], pointer), shape=shape)


def sequential_sums(terms: np.ndarray, start=None) -> np.ndarray:
    """(R,) the sums over axis 1 of `terms` (R, C), each added in order to `start` (R,; default
    0): the order scipy.sparse's CSR products sum a row's stored entries in (from 0, by
    column), which np.sum (pairwise) does not keep. Zero terms change no sum (from +0 a
    running sum is never -0), so rows may be padded with zeros."""
    total = np.zeros(len(terms)) if start is None else np.array(start, np.float64)
    for column in np.asarray(terms).T:
        total = total + column
    return total


class ContactBlocks:
    """J (K, 3 + 6 m) of K normal point contacts, held as its incidences: each contact's
    blocks on the sphere (its 3 columns) and on the moving fibres of its pair (6 columns at
    3 + 6 slot), in J's column order; `mobility_jt` gives M J^T the same way. Products are
    summed in the order of the scipy.sparse CSR route (constraints.csr) they replace, so
    every number is that route's bit for bit (tests/test_mobility.py), without its
    construction and dispatch (the step's largest SciPy cost for a few hundred contacts)."""

    def __init__(self, pairs, lam, normal, slot, body_count: int):
        count = len(pairs)
        self.shape = (count, 3 + 6 * body_count)
        contact, start, values = [], [], []
        with_sphere = np.flatnonzero(pairs[:, 0] == SPHERE)
        block = np.zeros((len(with_sphere), 6))
        block[:, 0:3] = geo.take_rows(normal, with_sphere)
        contact.append(with_sphere), start.append(np.zeros(len(with_sphere), np.int64)), values.append(block)
        for end, side in ((0, 1.0), (1, -1.0)):          # as normal_point_entries forms them
            body = pairs[:, end]
            s = np.where(body >= 0, slot[np.maximum(body, 0)], -1)
            use = np.flatnonzero(s >= 0)
            n = side * geo.take_rows(normal, use)
            contact.append(use), start.append(3 + 6 * s[use])
            values.append(np.concatenate([n, lam[use, end][:, None] * n], axis=1))
        contact, start = np.concatenate(contact), np.concatenate(start)
        order = np.argsort(contact * self.shape[1] + start)
        self.contact, self.start = contact[order], start[order]       # (E,): contact, first column
        self.values = geo.take_rows(np.concatenate(values), order)                   # (E, 6), the sphere's padded
        first = np.searchsorted(self.contact, self.contact)           # each contact's first incidence
        self.second = np.arange(len(order)) != first                  # (E,) the contact's second block
        self.on_sphere = self.start == 0

    def mobility_jt(self, state, bodies, mobility) -> "MobilityBlocks":
        """M J^T from the mobility's sphere factor and its fibre blocks (apply_blocks)."""
        w = np.zeros_like(self.values)
        sphere, fibre = np.flatnonzero(self.on_sphere), np.flatnonzero(~self.on_sphere)
        w[sphere] = mobility.sphere * geo.take_rows(self.values, sphere)
        w[fibre] = mobility.apply_blocks(state, bodies, (self.start[fibre] - 3) // 6, geo.take_rows(self.values, fibre))
        return MobilityBlocks(self, w)

    def __matmul__(self, vector: np.ndarray) -> np.ndarray:
        """J v (K,) for v (3 + 6 m,)."""
        padded = np.concatenate([np.asarray(vector, np.float64), np.zeros(3)])
        products = self.values * padded[self.start[:, None] + np.arange(6)]
        out = np.zeros(self.shape[0])
        for second in (False, True):                                 # block by block, in column order
            mine = self.second == second
            rows = self.contact[mine]
            out[rows] = sequential_sums(products[mine], out[rows])
        return out

    def toarray(self) -> np.ndarray:
        """J as an ndarray, as the CSR route's toarray gives it (which adds entries to +0)."""
        out = np.zeros(self.shape)
        for width, mine in ((3, self.on_sphere), (6, ~self.on_sphere)):
            columns = self.start[mine][:, None] + np.arange(width)
            out[self.contact[mine][:, None], columns] = 0.0 + self.values[mine, :width]   # -0 as +0, as CSR's
        return out


class MobilityBlocks:
    """M J^T (3 + 6 m, K) of a ContactBlocks J: w (E, 6), the mobility times each incidence's
    block (the sphere's padded with zeros)."""

    def __init__(self, jacobian: ContactBlocks, w: np.ndarray):
        self.jacobian, self.w = jacobian, w
        self.shape = (jacobian.shape[1], jacobian.shape[0])
        # incidences by body (first column), then contact: the order a CSR row of M J^T holds
        self.by_body = np.argsort(jacobian.start * max(jacobian.shape[0], 1) + jacobian.contact)
        start = jacobian.start[self.by_body]
        self.first = np.flatnonzero(np.diff(start, prepend=-1))                  # each body's first
        self.counts = np.diff(np.append(self.first, len(start)))
        self.body_start = start[self.first]
        self.rank = np.arange(len(start)) - np.repeat(self.first, self.counts)   # place among its body's
        self.body_of = np.repeat(np.arange(len(self.first)), self.counts)        # (E,) by_body order

    def __matmul__(self, force: np.ndarray) -> np.ndarray:
        """M J^T f (3 + 6 m,) for contact forces f (K,)."""
        J, order = self.jacobian, self.by_body
        products = geo.take_rows(self.w, order) * np.asarray(force, np.float64)[J.contact[order]][:, None]
        out = np.zeros(self.shape[0])
        sphere = self._sphere_incidences()
        if sphere:                      # the sphere's many contacts: its 3 rows summed down the column
            out[0:3] = np.cumsum(np.vstack([np.zeros((1, 3)), products[:sphere, 0:3]]), axis=0)[-1]
        fibres = slice(1 if sphere else 0, None)
        body_of = self.body_of[sphere:] - (1 if sphere else 0)
        terms = np.zeros((len(self.body_start[fibres]), 6, int(self.rank[sphere:].max(initial=-1)) + 1))
        terms[body_of, :, self.rank[sphere:]] = products[sphere:]
        sums = sequential_sums(terms.reshape(-1, terms.shape[2])).reshape(-1, 6)
        out[self.body_start[fibres][:, None] + np.arange(6)] = sums
        return out

    def _sphere_incidences(self) -> int:
        """How many incidences are on the sphere (the first ones in by_body order)."""
        return int(self.counts[0]) if len(self.body_start) and self.body_start[0] == 0 else 0

    def delassus(self) -> np.ndarray:
        """J M J^T (K, K): each entry over the blocks its two contacts share, in J's column order.

        The sphere's block comes first in that order (its columns 0-2; a contact's sphere
        incidence is its first), so its K_s^2 entries are three outer products summed in
        column order, onto zeros, as the pair-by-pair sum below forms them (whose gathers of
        K_s^2 rows were most of a large sphere's step); the fibres' blocks are added after."""
        contacts, block, passes = self._delassus_terms()
        out = np.zeros((self.shape[1], self.shape[1]))
        if contacts is not None:
            out[contacts[:, None], contacts[None, :]] = block
        for i, j, products in passes:
            out[i, j] = sequential_sums(products, out[i, j])
        return out

    def sparse_delassus(self):
        """J M J^T as a scipy.sparse CSR matrix of the entries `delassus` forms, each the same
        number bit for bit (the same terms summed in the same order), without the K^2 zeros:
        a contact shares a body with a few others only (some 8 entries a row in the sphere's
        cluster at nL^3 = 120, against 1,086 dense)."""
        return _summed_csr(self.shape[1], *self._delassus_terms())

    def split_delassus(self) -> SplitDelassus:
        """J M J^T as SplitDelassus: the fibres' terms as a sparse CSR matrix (the passes of
        `sparse_delassus`, without the sphere's block) and the sphere's block as its rank-3
        factors, the sphere's rows of J and of M J^T on its contacts."""
        _, _, passes = self._delassus_terms(sphere_block=False)
        return SplitDelassus(_summed_csr(self.shape[1], None, None, passes), *self._sphere_factors())

    def lcp_delassus(self):
        """J M J^T for a large cluster's LCP (ContactSystem.lcp_matrix): `split_delassus` where
        the sphere's K_s^2 block outnumbers the fibres' terms (a large sphere: 250-400 of 500-
        1,150 contacts at sigma = 5 L, LCPs 3 times faster), else `sparse_delassus`'s one CSR
        matrix, bit for bit (nL^3 = 120 at sigma = 0.5 L: a few contacts on the sphere, where
        Woodbury's extra right-hand sides made its LCPs 15 % slower)."""
        _, _, passes = self._delassus_terms(sphere_block=False)
        on_sphere, rows, mobile = self._sphere_factors()
        if len(on_sphere) ** 2 > sum(len(i) for i, _, _ in passes):
            return SplitDelassus(_summed_csr(self.shape[1], None, None, passes), on_sphere, rows, mobile)
        if not len(on_sphere):
            return _summed_csr(self.shape[1], None, None, passes)
        return _summed_csr(self.shape[1], on_sphere, _sphere_block(rows, mobile), passes)

    def _sphere_factors(self):
        """(contacts (K_s,), J's rows (K_s, 3), M J^T's rows (K_s, 3)) of the sphere's incidences."""
        mine = self.by_body[:self._sphere_incidences()]
        return (self.jacobian.contact[mine], geo.take_rows(self.jacobian.values, mine)[:, :3],
                geo.take_rows(self.w, mine)[:, :3])

    def _delassus_terms(self, sphere_block: bool = True):
        """The terms of J M J^T: (contacts, block) of the sphere's contacts (None without any,
        or where `sphere_block` is False) and its K_s x K_s block, then two passes (i, j,
        products) over the ordered pairs of incidences on a fibre, the contact i's first block
        then its second; the entry (i, j) is the block plus each pass's products (rows) added
        in order."""
        J, order = self.jacobian, self.by_body
        contacts = block = None
        sphere = self._sphere_incidences()
        if sphere and sphere_block:
            contacts, values, w = self._sphere_factors()
            block = _sphere_block(values, w)
        size = self.counts[self.body_of[sphere:]]                     # incidences on each one's body
        one = np.repeat(order[sphere:], size)                         # every ordered pair on a fibre
        local = np.arange(len(one)) - np.repeat(np.cumsum(size) - size, size)
        other = order[np.repeat(self.first[self.body_of[sphere:]], size) + local]
        products = geo.take_rows(J.values, one) * geo.take_rows(self.w, other)
        passes = []
        for second in (False, True):                                 # block by block, in column order
            mine = J.second[one] == second
            passes.append((J.contact[one[mine]], J.contact[other[mine]], products[mine]))
        return contacts, block, passes

    def toarray(self) -> np.ndarray:
        """M J^T as an ndarray, as the CSR route's toarray gives it."""
        J = self.jacobian
        out = np.zeros(self.shape)
        for width, mine in ((3, J.on_sphere), (6, ~J.on_sphere)):
            rows = J.start[mine][:, None] + np.arange(width)
            out[rows, J.contact[mine][:, None]] = 0.0 + self.w[mine, :width]
        return out


def _sphere_block(values: np.ndarray, w: np.ndarray) -> np.ndarray:
    """The sphere's K_s x K_s block of J M J^T: three outer products of its rows of J and of
    M J^T, summed in column order onto zeros (as the pair-by-pair sum forms them)."""
    block = np.zeros((len(values), len(values)))
    for column in range(3):
        block = block + np.multiply.outer(values[:, column], w[:, column])
    return block


def _summed_csr(count: int, contacts, block, passes):
    """The (count, count) CSR matrix of Delassus terms (MobilityBlocks._delassus_terms): each
    entry the block's (where `contacts` has it), then each pass's products added in order.
    One stable sort of every term's key gives the entries and where each term adds to (a
    sort per pass, and a search of each pass in the entries so far, were 3 times slower)."""
    import scipy.sparse

    parts = [] if contacts is None else [(contacts[:, None] * count + contacts[None, :]).ravel()]
    parts += [i * count + j for i, j, _ in passes]
    every = np.concatenate(parts) if parts else np.zeros(0, np.int64)
    order = np.argsort(every, kind="stable")
    ordered = every[order]
    first = np.ones(len(ordered), bool)
    first[1:] = ordered[1:] != ordered[:-1]
    slot = np.empty(len(every), np.int64)
    slot[order] = np.cumsum(first) - 1
    keys, values = ordered[first], np.zeros(int(np.count_nonzero(first)))
    done = 0
    if contacts is not None:
        done = block.size
        values[slot[:done]] = block.ravel()
    for _, _, products in passes:          # each pass has every (i, j) at most once
        mine = slot[done:done + len(products)]
        values[mine] = sequential_sums(products, values[mine])
        done += len(products)
    pointer = np.zeros(count + 1, np.int64)
    np.cumsum(np.bincount(keys // count, minlength=count), out=pointer[1:])
    return scipy.sparse.csr_matrix((values, keys % count, pointer), shape=(count, count))


class SplitDelassus:
    """A = F + V W^T (K, K), a large cluster's J M J^T for the complementarity solve: F the
    fibres' terms, sparse (scipy CSR; a contact shares a fibre with a few others), and the
    sphere's K_s x K_s block, dense but of rank 3 (its translation), as its factors: V (K_s,
    3) the sphere's columns of J and W (K_s, 3) its rows of M J^T at its contacts
    `on_sphere` (K_s,). A large sphere has hundreds of contacts (some 350 of 800 at sigma =
    5 L, nL^3 = 11.4): held as one sparse matrix, the block was 30 times F's entries and
    filled its LU in; here the principal blocks are solved by Woodbury's identity on F's
    sparse factors (solver._solve_free_split). [L^-1]"""

    def __init__(self, fibres, on_sphere: np.ndarray, rows: np.ndarray, mobile: np.ndarray):
        self.fibres, self.on_sphere = fibres, np.asarray(on_sphere, np.int64)
        self.rows, self.mobile = np.asarray(rows, np.float64), np.asarray(mobile, np.float64)
        self.shape = fibres.shape

    def diagonal(self) -> np.ndarray:
        out = self.fibres.diagonal().copy()
        out[self.on_sphere] += np.einsum("kc,kc->k", self.rows, self.mobile)
        return out

    def shifted(self, epsilon: float) -> SplitDelassus:
        """A + epsilon I."""
        import scipy.sparse

        return SplitDelassus(self.fibres + epsilon * scipy.sparse.identity(self.shape[0], format="csr"),
                             self.on_sphere, self.rows, self.mobile)

    def __matmul__(self, vector: np.ndarray) -> np.ndarray:
        out = self.fibres @ vector
        out[self.on_sphere] += self.rows @ (self.mobile.T @ vector[self.on_sphere])
        return out

    def absolute_product(self, vector: np.ndarray) -> np.ndarray:
        """|F| x + |V| (|W|^T x) for x >= 0: the bound on |A| x that rounds `@` as it sums."""
        out = abs(self.fibres) @ vector
        out[self.on_sphere] += np.abs(self.rows) @ (np.abs(self.mobile).T @ vector[self.on_sphere])
        return out

    def largest_entry(self) -> float:
        """max |A_ij|, the largest diagonal entry: A = J M J^T is positive semi-definite."""
        return float(np.max(self.diagonal(), initial=0.0))

    def is_symmetric(self, tolerance: float) -> bool:
        """F and V W^T each symmetric to `tolerance` (absolute). V W^T first by W's least-squares
        fit W = V S + R (3 x 3 S): |V W^T - W V^T| <= 2 |V|_1 |R| + |V|_1^2 |S - S^T| entry by
        entry (|V|_1 the largest row sum of |V|), O(K_s) where the K_s^2 entries cost more
        than a pivot's factorization; only where that bound does not decide, the entries."""
        fibres = abs(self.fibres - self.fibres.T)
        if fibres.nnz and float(fibres.max()) > tolerance:
            return False
        if len(self.on_sphere) == 0:
            return True
        fit = np.linalg.lstsq(self.rows, self.mobile, rcond=None)[0]
        rest = self.mobile - self.rows @ fit
        row = float(np.max(np.abs(self.rows).sum(axis=1)))
        if 2.0 * row * float(np.max(np.abs(rest))) + row * row * float(np.max(np.abs(fit - fit.T))) <= tolerance:
            return True
        sphere = self.rows @ self.mobile.T
        return float(np.max(np.abs(sphere - sphere.T))) <= tolerance

    def principal(self, keep: np.ndarray) -> SplitDelassus:
        """The principal block on the rows and columns `keep` (sorted indices)."""
        position = np.full(self.shape[0], -1)
        position[keep] = np.arange(len(keep))
        inside = position[self.on_sphere] >= 0
        return SplitDelassus(self.fibres[keep][:, keep], position[self.on_sphere[inside]],
                             self.rows[inside], self.mobile[inside])

    def tocsr(self):
        """A as one scipy.sparse CSR matrix (the sphere's block stored dense in it)."""
        import scipy.sparse

        count = len(self.on_sphere)
        block = scipy.sparse.csr_matrix(((self.rows @ self.mobile.T).ravel(),
                                         (np.repeat(self.on_sphere, count), np.tile(self.on_sphere, count))),
                                        shape=self.shape)
        return (self.fibres + block).tocsr()

    def toarray(self) -> np.ndarray:
        out = self.fibres.toarray()
        out[np.ix_(self.on_sphere, self.on_sphere)] += self.rows @ self.mobile.T
        return out


def dense(matrix) -> np.ndarray:
    """A ContactSystem matrix as an ndarray (a sparse one expanded)."""
    return matrix.toarray() if hasattr(matrix, "toarray") else matrix


SPARSE_FROM = 32    # contacts from which assemble keeps J (and M J^T) sparse
SPARSE_LCP_FROM = 512   # contacts from which a ContactBlocks system gives the LCP its A sparse (about
                        # where SuperLU overtakes dense Cholesky: benchmarks/lcp.py)


@dataclass
class ContactSystem:
    """Geometry and Jacobian of the contacts `rows` acting on the bodies (sphere + `bodies`).

    From SPARSE_FROM contacts on, `jacobian` holds only its non-zeros (each row at most 15:
    the sphere's 3, 6 per fibre): a ContactBlocks with a MobilityBlocks `mobility_jt` where
    the mobility is block-diagonal (`takes_blocks`), else a scipy.sparse CSR matrix (and
    `mobility_jt` sparse where the mobility takes sparse forces); all take `@` with vectors
    alike, and `dense` expands them."""
    rows: np.ndarray         # indices into state.contacts
    bodies: np.ndarray       # fibres whose velocities enter (sorted)
    gap: np.ndarray          # (K,) [L]
    lam: np.ndarray          # (K, 2) contact parameters on body a and b
    normal: np.ndarray       # (K, 3) unit, pushes body a away from b
    jacobian: object         # (K, 3 + 6 m), ndarray or CSR
    mobility_jt: object      # (3 + 6 m, K) M J^T, ndarray, sparse or an operator (apply_operator)
    cross_norm: np.ndarray   # (K,) |p_a ^ p_b| (1 for sphere contacts)

    @property
    def delassus(self) -> np.ndarray:
        """J M J^T (K, K) [1/L], an ndarray. Sparse, the product is summed over the
        non-zeros only: 15 K^2 multiply-adds at most instead of (3 + 6 m) K^2 (sigma = 10 L:
        200 contacts on 165 fibres, 1.2 ms dense), the same sum up to the order of its terms."""
        if isinstance(self.mobility_jt, MobilityBlocks):
            return self.mobility_jt.delassus()
        if hasattr(self.mobility_jt, "left_product"):           # an operator (apply_operator)
            return self.mobility_jt.left_product(self.jacobian)
        return dense(self.jacobian @ self.mobility_jt)

    @property
    def lcp_matrix(self):
        """A for the complementarity solve (solver.solve_lcp): `delassus`, or from
        SPARSE_LCP_FROM contacts of a ContactBlocks system the same matrix held sparse
        (MobilityBlocks.lcp_delassus: one CSR matrix, or round a large sphere a SplitDelassus,
        the fibres' part sparse and the sphere's block as its rank-3 factors), where a contact
        shares a fibre with a few others only and the dense K x K matrix and its
        factorizations were most of a step (nL^3 = 120)."""
        if isinstance(self.mobility_jt, MobilityBlocks) and len(self.gap) >= SPARSE_LCP_FROM:
            return self.mobility_jt.lcp_delassus()
        return self.delassus


def assemble(model, state, rows: np.ndarray, bodies: np.ndarray, mobility, geometry=None) -> ContactSystem:
    """The contact system of `rows` over the sphere and `bodies`, with M J^T from `mobility`
    (from SPARSE_FROM contacts where every type has normal point rows: as ContactBlocks
    where the mobility is block-diagonal, `takes_blocks`, else sparse, and M J^T sparse too
    where the mobility takes sparse forces, `takes_sparse`). `geometry`: the
    contact_geometry of `rows` in this state, where the caller has it."""
    gap, lam, normal, cross_norm = contact_geometry(model, state, rows) if geometry is None else geometry
    pairs = state.contacts.pairs[rows]
    if takes_blocks(len(rows), mobility):
        blocks = ContactBlocks(pairs, lam, normal, body_slots(model.fibre_count, bodies), len(bodies))
        return ContactSystem(rows, bodies, gap, lam, normal, blocks, blocks.mobility_jt(state, bodies, mobility),
                             cross_norm)
    if len(rows) >= SPARSE_FROM and _ALL_NORMAL_POINT:
        matrix = jacobian(pairs, lam, normal, bodies, model.fibre_count, sparse=True)
        forces = matrix.T if getattr(mobility, "takes_sparse", False) else matrix.toarray().T
    else:
        matrix = jacobian(pairs, lam, normal, bodies, model.fibre_count, state.contacts.kind[rows])
        forces = matrix.T
    apply = getattr(mobility, "apply_operator", mobility.apply)
    return ContactSystem(rows, bodies, gap, lam, normal, matrix, apply(state, bodies, forces), cross_norm)


def rows_on(state, movers: np.ndarray) -> np.ndarray:
    """Contacts acting on the sphere or on a fibre of `movers`."""
    pairs = state.contacts.pairs
    if len(pairs) == 0:
        return np.zeros(0, np.int64)
    on = body_mask(len(state.centres), movers)
    on[0] = True                                          # the sphere
    return np.flatnonzero(on[pairs[:, 0] + 1] | on[pairs[:, 1] + 1])


def body_mask(fibre_count: int, fibres: np.ndarray) -> np.ndarray:
    """(fibre_count + 1,) bool, True at f + 1 for each f of `fibres` (index 0: the sphere, -1):
    membership of contact bodies by lookup (np.isin sorts on every call)."""
    mask = np.zeros(fibre_count + 1, bool)
    mask[np.asarray(fibres, np.int64) + 1] = True
    return mask
