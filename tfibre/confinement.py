"""Confinement: how positions and orientations advance, and the drift projection.

A confinement owns the update of the configuration from a generalized
displacement (the step's velocities times dt, or the projection's shift) and
which contact kinds can form first: `Free3D`, and `Plane` for the monolayer
(section 7), which restricts the same update and detects end-side first contacts.
"""

from __future__ import annotations

import math

import numpy as np

from . import events
from .constraints import assemble, contact_geometry, rows_on
from .contacts import cross_product, lengths
from .solver import LCPError, single_threaded_blas, solve_lcp
from .state import END_SIDE, SIDE_SIDE, SPHERE, SPHERE_FIBRE, members, pair_keys


class Free3D:
    """Free motion in three dimensions: x += dx, p = (p + dp)/|p + dp| (2.12).

    First contacts: sphere-fibre, and fibre side-side by the triple product
    (an end meets a side first only on a set of measure zero in 3-D)."""
    plane_normal = None
    first_contact_kinds = (SPHERE_FIBRE, SIDE_SIDE)
    LOCKED_CHANGE = 0.01         # a sweep that changes no unmet gap by this much (relative to eps): locked

    def __init__(self):
        self.locked_projections = 0   # projections stopped at a sweep that could not move the unmet gaps

    def displace(self, state, fibres: np.ndarray, sphere: np.ndarray, centres: np.ndarray,
                 directions: np.ndarray) -> None:
        """Move the sphere by `sphere` (3,), fibres by `centres` (m, 3) and turn their
        directions by `directions` (m, 3), renormalized."""
        state.sphere_position = state.sphere_position + sphere
        if len(fibres):
            state.centres[fibres] += centres
            p = state.directions[fibres] + directions
            state.directions[fibres] = p / lengths(p)[..., None]

    def crossed_by_projection(self, model, state, fibres, centres_before, directions_before, broadphase,
                              start=None) -> list:
        """Contacts the drift projection made by pushing fibres through each other
        (events.crossed_by_projection: side-side, against the sweep's start; `start` is the
        plane's)."""
        return events.crossed_by_projection(model, state, fibres, centres_before, directions_before, broadphase)

    def projected(self, movers: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """The bodies whose contacts the drift projection corrects after a step: the movers of
        the end-of-step contact set."""
        return movers

    def step_limit(self, state, velocities) -> float:
        """A cap on the step from the confinement (none in 3-D)."""
        return np.inf

    def check(self, model, state, moved: np.ndarray, broadphase, start=None, repair: bool = True) -> list:
        """A guard after each step: nothing to check in 3-D (the events and the projection's
        crossing test keep fibres apart); returns the contacts that repair a crossing (none)."""
        return []

    def advance(self, state, velocities, dt: float) -> None:
        """The step with frozen velocities (2.1)-(2.3), (2.12)."""
        self.displace(state, velocities.moving, velocities.sphere * dt, velocities.fibre * dt,
                      velocities.spin * dt)
        state.time += dt

    def project(self, model, state, mobility, movers: np.ndarray, numerics,
                hold: np.ndarray | None = None) -> tuple[float, np.ndarray]:
        """Drift correction: push held contacts back to gap >= gap_tolerance.

        Solves the position-level LCP  g + A d >= eps, d >= 0, complementary, and
        moves the bodies by M J^T d (linearized, up to numerics.projection_sweeps
        times, until every gap is at least eps/2). Returns the largest shift [L] and
        the bodies it moved: the fibres (sorted), and the sphere as SPHERE (-1) first.
        `hold`: pair keys (state.pair_keys) of contacts that are brought back to
        g = eps from either side (d of either sign: the frictional engine holds the
        contacts that carried force there, so that no gap term lowers their normal
        forces in the next solve; README, "Friction"); they also count as done only
        within eps/2 of eps.

        A sweep that changed none of the gaps still unmet after it (below eps/2; of a held
        contact, also above 1.5 eps) by LOCKED_CHANGE eps ends the projection (counted in
        locked_projections): those contacts are jammed, their forces balancing on the bodies
        (three fibres pressed together at one point in a cycle of sides, a > b > c > a: no move
        opens all three), and every further sweep would solve the same system to the same end,
        its compliance (numerics.lcp_regularization) leaving those gaps where they are. (A gap
        that another contact's large correction moved, even the wrong way, is not jammed: the
        next sweep corrects it.)
        """
        with single_threaded_blas(len(state.contacts)):
            eps = numerics.gap_tolerance
            largest = 0.0
            moved = np.zeros(0, np.int64)
            before = None
            for _ in range(numerics.projection_sweeps):
                rows = rows_on(state, movers)
                if rows.size == 0:
                    break
                geometry = contact_geometry(model, state, rows)
                gap = geometry[0]
                held = None if hold is None else members(pair_keys(state.contacts.pairs[rows],
                                                                   model.fibre_count), hold)
                unmet = gap < 0.5 * eps
                if held is not None:
                    unmet |= held & (gap > 1.5 * eps)
                if not np.any(unmet):
                    break
                if before is not None and np.all(np.abs(gap[unmet] - before[unmet]) < self.LOCKED_CHANGE * eps):
                    self.locked_projections += 1
                    break
                before = gap
                touched = state.contacts.pairs[rows].ravel()
                bodies = mobility.coupled(movers, touched[touched >= 0])
                system = assemble(model, state, rows, bodies, mobility, geometry)
                result = solve_lcp(system.lcp_matrix, system.gap - eps, tolerance=numerics.lcp_tolerance,
                                   regularization=numerics.lcp_regularization, bilateral=held)
                shift = system.mobility_jt @ result.force
                largest = max(largest, float(np.max(np.abs(shift))))
                blocks = shift[3:].reshape(len(bodies), 2, 3)
                self.displace(state, bodies, shift[0:3], blocks[:, 0], blocks[:, 1])
                moved = np.union1d(moved, bodies[np.any(blocks != 0.0, axis=(1, 2))])
                if np.any(shift[0:3] != 0.0):
                    moved = np.union1d(moved, [SPHERE])
            return largest, moved


class Plane(Free3D):
    """A monolayer (section 7): fibre centres and axes and the sphere's centre in the plane
    y = plane_y, motion in it (translation in the plane, rotation about its normal e = y).

    The mobilities are the 3-D ones (the monolayer sits between two half-spaces of fluid),
    and every force of a frictionless monolayer lies in the plane (the weight, and contact
    normals: the sphere's from its centre to a point of a fibre, an end-side one normal to the
    side's axis within the plane), so in-plane forces give in-plane velocities, (2.2)-(2.3)
    with p in the plane; `displace` puts the y components back to the plane exactly all the
    same, so that rounding never lets a body drift out of it. First contacts: sphere-fibre, and
    an end of one fibre reaching the other's side (two coplanar lines always meet, so the
    triple product of the 3-D test is identically zero; section 7)."""
    first_contact_kinds = (SPHERE_FIBRE, END_SIDE)

    def __init__(self, plane_y: float):
        super().__init__()
        self.plane_y = float(plane_y)
        self.plane_normal = np.array([0.0, 1.0, 0.0])

    def crossed_by_projection(self, model, state, fibres, centres_before, directions_before, broadphase,
                              start=None) -> list:
        """In the plane an end is pushed across a side (events.planar_crossed_by_projection),
        against where the fibres were when the projection began (`start`)."""
        return events.planar_crossed_by_projection(model, state, fibres, centres_before, directions_before,
                                                   broadphase, self.plane_normal, start)

    def projected(self, movers: np.ndarray, moved: np.ndarray) -> np.ndarray:
        """The movers and every fibre that moved in the step: a contact whose pair an event at
        the end of the step cut off from the sphere still has the step's drift to correct (in
        a plane an end drifting through a side is a crossing)."""
        return np.union1d(movers, moved)

    def step_limit(self, state, velocities) -> float:
        """The step at which the frozen-velocity drift of a held end-side contact reaches
        PLANAR_DRIFT: the gap's second derivative is at most A = (|w_a|^2 + |w_b|^2)/2 +
        2 |w_b| |v_a - v_b| + |w_a| |w_b| (the end and the side point turning, L = 1), so
        dt = sqrt(2 PLANAR_DRIFT / A). In a plane an end drifting across a side is a crossing;
        the drift projection corrects what is left, and REPAIR_DISTANCE is 100 times this."""
        rows = np.flatnonzero(state.contacts.kind == END_SIDE)
        if rows.size == 0:
            return np.inf
        (va, wa), (vb, wb) = velocities.of(state.contacts.pairs[rows, 0]), velocities.of(state.contacts.pairs[rows, 1])
        turn_a, turn_b = lengths(wa), lengths(wb)
        bend = (0.5 * (turn_a ** 2 + turn_b ** 2) + 2.0 * turn_b * lengths(va - vb)
                + turn_a * turn_b)
        largest = float(np.max(bend))
        return math.sqrt(2.0 * PLANAR_DRIFT / largest) if largest > 0.0 else np.inf

    def check(self, model, state, moved: np.ndarray, broadphase, start=None, repair: bool = True) -> list:
        """The fibres that moved in the step against their neighbours in the plane (the exact
        segment test of tfibre.monolayer). A crossing where an end of one lies within
        REPAIR_DISTANCE of the other fibre, on the other side of its axis from where it was at
        the step's start (`start`: centres, directions of `moved` then), is the step's drift
        at an end that has just slid off a side's end: the returned END_SIDE contact on its
        old side lets the projection put it back. Any other crossing (an end that passed a
        side unseen), or one left after the repair (`repair` False), raises CrossingError:
        the run must not go on from it."""
        if len(moved) == 0:
            return []
        from .monolayer import fibres_intersect

        found = broadphase.grid.query(state.centres[moved], np.full(len(moved), 1.0 + 1e-9), state.centres,
                                      np.ones(model.fibre_count, np.int32))
        a, b = moved[found[:, 0]], found[:, 1].astype(np.int64)
        keep = a != b
        a, b = a[keep], b[keep]
        flat = [0, 2]
        crossing = fibres_intersect(state.centres[a][:, flat], state.directions[a][:, flat],
                                    state.centres[b][:, flat], state.directions[b][:, flat])
        if not np.any(crossing):
            return []
        a, b = a[crossing], b[crossing]
        repairs = self._repairs(state, a, b, moved, start) if repair and start is not None else None
        if repairs is None:
            i, j = sorted((int(a[0]), int(b[0])))
            raise CrossingError(f"fibres {i} and {j} cross in the monolayer's plane after a step (an end "
                                f"passed a side unseen, or a drift the projection left; README, \"Monolayer\")")
        return repairs

    def _repairs(self, state, a, b, moved, start):
        """END_SIDE contacts for the crossing pairs (a, b) whose crossing is an end just across
        the other's axis (see check), or None if some pair's is not."""
        from .constraints import NewContact

        e = self.plane_normal
        then = lambda f: ((start[0][np.searchsorted(moved, f)], start[1][np.searchsorted(moved, f)])
                          if members(f, moved) else (state.centres[f], state.directions[f]))
        contacts = state.contacts
        resting = {(int(p[0]), int(p[1]), float(sg)) for p, k, sg in zip(contacts.pairs, contacts.kind, contacts.sign)
                   if k == END_SIDE}
        repairs = []
        for i, j in {tuple(sorted((int(x), int(y)))) for x, y in zip(a, b)}:
            found = None
            for end_fibre, side_fibre in ((i, j), (j, i)):
                for sign in (1.0, -1.0):
                    if (end_fibre, side_fibre, sign) in resting:    # held: the projection's to keep
                        continue
                    tip = state.centres[end_fibre] + 0.5 * sign * state.directions[end_fibre]
                    x, p = state.centres[side_fibre], state.directions[side_fibre]
                    along = np.clip((tip - x) @ p, -0.5, 0.5)
                    if np.linalg.norm(tip - x - along * p) > REPAIR_DISTANCE:
                        continue
                    (x0, p0), (xs0, ps0) = then(end_fibre), then(side_fibre)
                    side_normal = cross_product(ps0, e)
                    before = (x0 + 0.5 * sign * p0 - xs0) @ side_normal
                    now = (tip - x) @ cross_product(p, e)
                    if before != 0.0 and np.sign(now) != np.sign(before):
                        found = NewContact((end_fibre, side_fibre), END_SIDE, sign,
                                           np.sign(before) * side_normal / np.linalg.norm(side_normal))
            if found is None:
                return None
            repairs.append(found)
        return repairs

    def displace(self, state, fibres, sphere, centres, directions) -> None:
        super().displace(state, fibres, sphere, centres, directions)
        state.sphere_position[1] = self.plane_y
        if len(fibres):
            state.centres[fibres, 1] = self.plane_y
            p = state.directions[fibres]
            p[:, 1] = 0.0
            state.directions[fibres] = p / lengths(p)[..., None]


PLANAR_DRIFT = 1e-7
"""[L] the largest frozen-velocity drift of a held end-side contact in one step (Plane.step_limit)."""

REPAIR_DISTANCE = 1e-5
"""[L] an end this close to a fibre it crossed in a step is the step's drift, repaired by a
contact (Plane.check); 100 times the drift Plane.step_limit allows in a step."""


class CrossingError(LCPError):
    """Two fibres intersect after a step (a missed event): the run stops as solver_failed."""


def for_scene(scene) -> Free3D:
    """The confinement a scene asks for: the plane y = column.depth / 2 for scene.kind =
    "monolayer", else free 3-D motion."""
    if scene.monolayer:
        return Plane(0.5 * scene.column.depth)
    return Free3D()
