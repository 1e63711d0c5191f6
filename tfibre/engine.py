"""Event-driven integration without hydrodynamic interactions (sections 2.1, 2.2, 2.5).

Each step:
  1. the moving cluster: fibres connected to the sphere through contacts
     (pinned fibres are contact partners that never move);
  2. velocities: contact forces from the LCP (solver.py), the sphere's weight
     W = (0, 0, -3 pi sigma), mobilities (2.1)-(2.3); contacts whose force
     is zero while they separate are broken;
  3. the step: the maximum step, cut to the earliest new contact, the
     earliest slide-off of a held contact, or the sphere reaching the bottom;
  4. advance with frozen velocities, renormalize p (2.12);
  5. update contacts, then project held contacts back to a gap of
     `gap_tolerance` (drift correction), so nothing ever crosses.

Without hydrodynamic interactions a fibre moves only while it is in the
sphere's cluster; static fibres sit in a grid binned once (contacts.Grid).
"""

from __future__ import annotations

import math
import time as wallclock
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from . import contacts as geo
from .scene import Scene
from .solver import LCPError, solve_lcp
from .state import END_SIDE, SIDE_SIDE, SPHERE, SPHERE_FIBRE, Model, State, initial_state

BREAK_RATE = 1e-9        # a zero-force contact separating faster than this breaks [U0]
ZERO_STEP = 1e-13        # steps shorter than this make no progress [L/U0]
MAX_ZERO_STEPS = 20_000  # consecutive zero-length steps before a run is declared stalled
PROJECTION_SWEEPS = 8


@dataclass
class StepInfo:
    """What happened in one step, for observers."""
    dt: float
    cluster: np.ndarray          # fibres touching the sphere directly or through a cluster
    moving: np.ndarray           # fibres that moved in this step
    forces: np.ndarray           # normal forces of the contacts active during the step
    force_pairs: np.ndarray      # (K, 2) their pairs
    sphere_velocity: np.ndarray


class Observer(Protocol):
    def start(self, model: Model, state: State) -> None: ...
    def step(self, model: Model, state: State, info: StepInfo) -> None: ...
    def finish(self, model: Model, state: State, summary: dict) -> None: ...


@dataclass
class Counters:
    made_sphere_fibre: int = 0
    made_fibre_fibre: int = 0
    broken_by_force: int = 0
    slid_off: int = 0
    broken_parallel: int = 0
    reached_end: int = 0          # side contacts whose point reached an end: now end-to-side
    end_became_side: int = 0      # end-to-side contacts whose lines crossed inside: side again

    @property
    def total(self) -> int:
        return (self.made_sphere_fibre + self.made_fibre_fibre + self.broken_by_force
                + self.slid_off + self.broken_parallel + self.reached_end + self.end_became_side)

    def as_dict(self) -> dict:
        return {"contact_made_sphere_fibre": self.made_sphere_fibre,
                "contact_made_fibre_fibre": self.made_fibre_fibre,
                "broken_by_force": self.broken_by_force,
                "broken_by_sliding_off": self.slid_off,
                "broken_parallel": self.broken_parallel,
                "side_contact_reached_end": self.reached_end,
                "end_contact_became_side": self.end_became_side}


@dataclass
class Trajectory:
    """Piecewise-linear sphere path: positions at step ends, cluster size during each step."""
    times: list = field(default_factory=list)
    positions: list = field(default_factory=list)
    cluster_sizes: list = field(default_factory=list)   # during the step ending at times[i]

    def append(self, time: float, position: np.ndarray, cluster_size: int) -> None:
        self.times.append(time)
        self.positions.append(position.copy())
        self.cluster_sizes.append(cluster_size)

    def arrays(self):
        return (np.asarray(self.times), np.asarray(self.positions).reshape(-1, 3),
                np.asarray(self.cluster_sizes))


# ---------------------------------------------------------------- cluster

def sphere_cluster(model: Model, state: State) -> tuple[np.ndarray, np.ndarray]:
    """(cluster, moving): fibres connected to the sphere through contacts, and those free to move.

    Pinned fibres belong to the cluster when touched but never move nor
    transmit motion. Arrays of sorted fibre indices.
    """
    pairs = state.contacts.pairs
    if len(pairs) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty
    if model.pinned:
        cluster = np.unique(pairs[pairs[:, 0] == SPHERE, 1])
        return cluster, np.zeros(0, np.int64)
    nodes, inverse = np.unique(pairs, return_inverse=True)   # SPHERE (-1) sorts first
    inverse = inverse.reshape(pairs.shape)
    graph = coo_matrix((np.ones(len(pairs)), (inverse[:, 0], inverse[:, 1])),
                       shape=(len(nodes), len(nodes)))
    _, labels = connected_components(graph, directed=False)
    if nodes[0] != SPHERE:
        empty = np.zeros(0, np.int64)
        return empty, empty
    cluster = nodes[(labels == labels[0]) & (nodes != SPHERE)]
    return cluster, cluster


# ---------------------------------------------------------------- contact system

@dataclass
class ContactSystem:
    """Geometry and Jacobian of the contacts acting on the moving bodies."""
    rows: np.ndarray         # indices into state.contacts
    gap: np.ndarray          # (K,) [L]
    lam: np.ndarray          # (K, 2) contact parameters on body a and b
    normal: np.ndarray       # (K, 3) unit, pushes body a away from b
    jacobian: np.ndarray     # (K, ndof)
    mobility_jt: np.ndarray  # (ndof, K) M J^T
    cross_norm: np.ndarray   # (K,) |p_a ^ p_b| (1 for sphere contacts)

    @property
    def delassus(self) -> np.ndarray:
        return self.jacobian @ self.mobility_jt


def contact_geometry(model: Model, state: State, rows: np.ndarray):
    """Gap, contact parameters (on a, on b), normals and |p_a ^ p_b| of the contacts `rows`."""
    contacts = state.contacts
    pairs, sign, kind = contacts.pairs[rows], contacts.sign[rows], contacts.kind[rows]
    count = len(rows)
    gap = np.zeros(count)
    lam = np.zeros((count, 2))
    normal = np.zeros((count, 3))
    cross_norm = np.ones(count)
    x, p = state.centres, state.directions
    with_sphere = kind == SPHERE_FIBRE
    if np.any(with_sphere):
        fibre = pairs[with_sphere, 1]
        g, l, n = geo.sphere_fibre_geometry(state.sphere_position, model.sphere_diameter, x[fibre], p[fibre])
        gap[with_sphere], lam[with_sphere, 1], normal[with_sphere] = g, l, n
    side = kind == SIDE_SIDE
    if np.any(side):
        a, b = pairs[side, 0], pairs[side, 1]
        g, la, lb, n, c = geo.fibre_fibre_geometry(x[a], p[a], x[b], p[b], sign[side])
        gap[side], lam[side, 0], lam[side, 1], normal[side], cross_norm[side] = g, la, lb, n, c
    ends = kind == END_SIDE
    if np.any(ends):
        a, b = pairs[ends, 0], pairs[ends, 1]
        tips = x[a] + 0.5 * sign[ends, None] * p[a]
        g, lb, n = geo.end_side_geometry(tips, x[b], p[b], contacts.reference[rows[ends]])
        gap[ends], lam[ends, 0], lam[ends, 1], normal[ends] = g, 0.5 * sign[ends], lb, n
    return gap, lam, normal, cross_norm


def assemble(model: Model, state: State, rows: np.ndarray, moving: np.ndarray) -> ContactSystem:
    """Contact Jacobian J (gap rates = J v) and M J^T over the moving bodies.

    Degrees of freedom: the sphere (3), then for each moving fibre its centre
    velocity (3) and dp/dt (3). Sphere-fibre row: sphere n, fibre -n and
    -lambda n. Fibre-fibre row: a: n, lambda_a n; b: -n, -lambda_b n.
    """
    gap, lam, normal, cross_norm = contact_geometry(model, state, rows)
    pairs = state.contacts.pairs[rows]
    count = len(rows)
    ndof = 3 + 6 * len(moving)
    slot = np.full(model.fibre_count, -1, np.int64)
    slot[moving] = np.arange(len(moving))
    jacobian = np.zeros((count, ndof))
    index = np.arange(count)
    with_sphere = pairs[:, 0] == SPHERE
    jacobian[with_sphere, 0:3] = normal[with_sphere]
    for column, side in ((0, 1.0), (1, -1.0)):
        body = pairs[:, column]
        s = np.where(body >= 0, slot[np.maximum(body, 0)], -1)
        use = s >= 0
        base = 3 + 6 * s[use]
        for axis in range(3):
            jacobian[index[use], base + axis] = side * normal[use, axis]
            jacobian[index[use], base + 3 + axis] = side * lam[use, column] * normal[use, axis]
    mobility_jt = np.empty((ndof, count))
    mobility_jt[0:3] = model.sphere_mobility * jacobian[:, 0:3].T
    if len(moving):
        p = state.directions[moving]                           # (m, 3)
        blocks = jacobian[:, 3:].reshape(count, len(moving), 2, 3)
        jx, jp = blocks[:, :, 0, :], blocks[:, :, 1, :]
        vx = model.translational_mobility * (jx + np.einsum("kmi,mi->km", jx, p)[..., None] * p)
        vp = model.rotational_mobility * (jp - np.einsum("kmi,mi->km", jp, p)[..., None] * p)
        mobility_jt[3:] = np.stack([vx, vp], axis=2).reshape(count, -1).T
    return ContactSystem(rows, gap, lam, normal, jacobian, mobility_jt, cross_norm)


# ---------------------------------------------------------------- simulation

@dataclass
class Velocities:
    sphere: np.ndarray                 # (3,)
    moving: np.ndarray                 # (m,) fibre indices
    fibre: np.ndarray                  # (m, 3) dx/dt
    spin: np.ndarray                   # (m, 3) dp/dt

    def of(self, fibres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dx/dt, dp/dt) of the given fibres, zero for those not moving."""
        fibres = np.asarray(fibres, np.int64)
        velocity = np.zeros((len(fibres), 3))
        spin = np.zeros((len(fibres), 3))
        if len(self.moving):
            slot = np.minimum(np.searchsorted(self.moving, fibres), len(self.moving) - 1)  # sorted
            moves = self.moving[slot] == fibres
            velocity[moves], spin[moves] = self.fibre[slot[moves]], self.spin[slot[moves]]
        return velocity, spin


@dataclass
class ContactEvents:
    """Contact changes due at the end of a step."""
    made: list                 # [((body_a, fibre_b), sign)] new sphere-fibre and side contacts
    reached_end: np.ndarray    # SIDE_SIDE rows whose contact point reached a fibre end
    left_side: np.ndarray      # END_SIDE rows whose end left the other fibre (slid off)
    crossed: np.ndarray        # END_SIDE rows whose lines now cross inside both fibres
    crossed_sign: np.ndarray   # triple-product sign before that crossing


END_CROSSING_MARGIN = 1e-9     # an end contact becomes a side contact this far inside a fibre [L]


class Simulation:
    """One realization: the event loop, its counters, trajectory and observers.

    >>> sim = Simulation(load_scene("default")); summary = sim.run()
    """

    def __init__(self, scene: Scene, observers: tuple = (), progress: bool = False):
        self.scene = scene
        self.model, self.state = initial_state(scene)
        self.observers = list(observers)
        self.progress = progress
        self.counters = Counters()
        self.trajectory = Trajectory()
        self.steps = 0
        self.status = "not started"
        self.message = ""
        self.max_projection = 0.0           # largest drift corrected [L]
        self.max_sphere_rise = 0.0          # largest upward sphere displacement in one step [L]
        self.rebins = 0                     # grid rebinnings after fibres moved beyond the skin
        size = self.model.column_size
        lower = np.array([-1.0, -1.0, -1.0])
        upper = size + 1.0
        self.grid = geo.Grid.build(self.state.centres, lower, upper, cell_size=1.0, skin=0.5)
        self._was_moving = np.zeros(0, np.int64)
        self._static = np.ones(self.model.fibre_count, np.int32)

    # ------------------------------------------------------------ solve
    def solve(self) -> tuple[Velocities, StepInfo]:
        """Velocities of all moving bodies; breaks zero-force separating contacts."""
        model, state = self.model, self.state
        numerics = self.scene.numerics
        cluster, moving = sphere_cluster(model, state)
        rows = self._rows_on(moving)
        system = assemble(model, state, rows, moving)
        free = np.zeros(system.jacobian.shape[1])
        free[0:3] = model.free_fall_velocity
        baumgarte = np.maximum(system.gap - numerics.gap_tolerance, 0.0) / numerics.max_step
        q = system.jacobian @ free + baumgarte
        result = solve_lcp(system.delassus, q, tolerance=numerics.lcp_tolerance)
        force = result.force
        broken = (force <= 0.0) & (result.rate > BREAK_RATE)
        parallel = system.cross_norm < geo.PARALLEL_LIMIT * 1e2
        drop = broken | parallel
        if np.any(drop):
            self.counters.broken_by_force += int(np.count_nonzero(broken))
            self.counters.broken_parallel += int(np.count_nonzero(parallel & ~broken))
            keep = np.ones(len(state.contacts), bool)
            keep[rows[drop]] = False
            if np.any(parallel & ~broken):   # a parallel contact carried force: re-solve without it
                state.contacts.keep(keep)
                return self.solve()
            state.contacts.keep(keep)
            force = force[~drop]
            pairs_active = state.contacts.pairs[np.searchsorted(np.flatnonzero(keep), rows[~drop])]
            cluster, moving_after = sphere_cluster(model, state)
        else:
            pairs_active = state.contacts.pairs[rows]
            moving_after = moving
        generalized = free + system.mobility_jt @ result.force
        sphere_velocity = generalized[0:3].copy()
        blocks = generalized[3:].reshape(len(moving), 2, 3)
        keep_moving = np.isin(moving, moving_after)
        velocities = Velocities(sphere_velocity, moving[keep_moving],
                                blocks[keep_moving, 0], blocks[keep_moving, 1])
        info = StepInfo(0.0, cluster, velocities.moving, force, pairs_active, sphere_velocity)
        return velocities, info

    def _rows_on(self, moving: np.ndarray) -> np.ndarray:
        """Contacts acting on the sphere or on a moving fibre."""
        pairs = self.state.contacts.pairs
        if len(pairs) == 0:
            return np.zeros(0, np.int64)
        on = (pairs[:, 0] == SPHERE) | np.isin(pairs[:, 0], moving) | np.isin(pairs[:, 1], moving)
        return np.flatnonzero(on)

    # ------------------------------------------------------------ events
    def next_events(self, velocities: Velocities, horizon: float):
        """Earliest event time in [0, horizon] and the contacts made or slid off then."""
        model, state = self.model, self.state
        n = model.fibre_count
        moving = velocities.moving
        centre, U = state.sphere_position, velocities.sphere
        step = horizon
        new_pairs, new_signs, new_times = [], [], []

        static = self._static
        static[self._was_moving] = 1
        static[moving] = 0
        self._was_moving = moving
        existing = self._contact_keys()

        # sphere against every fibre it can reach
        reach = 0.5 * model.sphere_diameter + geo.HALF_LENGTH + np.linalg.norm(U) * horizon
        speed = np.linalg.norm(velocities.fibre, axis=1) if len(moving) else np.zeros(0)
        points = np.vstack([centre[None], state.centres[moving]])
        radii = np.concatenate([[reach], 2 * geo.HALF_LENGTH + speed * horizon])
        found = self.grid.query(points, radii, state.centres, static) if n else \
            np.zeros((0, 2), np.int32)
        vel = velocities.of

        # sphere-fibre candidates: static ones from the grid, moving ones directly
        sphere_static = found[found[:, 0] == 0, 1].astype(np.int64)
        if len(moving):
            d = np.linalg.norm(state.centres[moving] - centre, axis=1)
            near = d <= reach + speed * horizon
            sphere_fibres = np.concatenate([sphere_static, moving[near]])
        else:
            sphere_fibres = sphere_static
        if sphere_fibres.size:
            keys = sphere_fibres + 1
            sphere_fibres = sphere_fibres[~np.isin(keys, existing)]
        if sphere_fibres.size:
            v, w = vel(sphere_fibres)
            t, touched = geo.sphere_touch_times(centre, U, model.sphere_diameter,
                                                state.centres[sphere_fibres], v,
                                                state.directions[sphere_fibres], w, horizon)
            finite = np.isfinite(t)
            if np.any(finite):
                step = min(step, float(np.min(t[finite])))
                hit = finite & touched
                new_pairs += [(SPHERE, int(f)) for f in sphere_fibres[hit]]
                new_signs += [1.0] * int(np.count_nonzero(hit))
                new_times += list(t[hit])

        # fibre-fibre candidates: moving vs static (grid) and moving vs moving
        if len(moving):
            fq = found[found[:, 0] > 0]
            a = moving[fq[:, 0] - 1]
            b = fq[:, 1].astype(np.int64)
            if len(moving) > 1:
                ia, ib = np.triu_indices(len(moving), 1)
                gap = np.linalg.norm(state.centres[moving[ia]] - state.centres[moving[ib]], axis=1)
                close = gap <= 2 * geo.HALF_LENGTH + (speed[ia] + speed[ib]) * horizon
                a = np.concatenate([a, moving[ia[close]]])
                b = np.concatenate([b, moving[ib[close]]])
            lo, hi = np.minimum(a, b), np.maximum(a, b)
            keys = (lo + 1) * (n + 1) + (hi + 1)
            fresh = ~np.isin(keys, existing)
            lo, hi = lo[fresh], hi[fresh]
            if lo.size:
                va, wa = vel(lo)
                vb, wb = vel(hi)
                t, sign = geo.fibre_crossing_times(state.centres[lo], va, state.directions[lo], wa,
                                                   state.centres[hi], vb, state.directions[hi], wb,
                                                   horizon)
                finite = np.isfinite(t)
                if np.any(finite):
                    step = min(step, float(np.min(t[finite])))
                    new_pairs += list(zip(lo[finite].tolist(), hi[finite].tolist()))
                    new_signs += list(sign[finite])
                    new_times += list(t[finite])

        # held fibre-fibre contacts: a side contact point reaching an end, an end leaving
        # the other fibre's side, or the lines of an end contact crossing inside both fibres
        reached, left, crossed, crossed_signs = [], [], [], []
        contacts = state.contacts
        if len(contacts) and len(moving):
            pairs = contacts.pairs
            on = (pairs[:, 0] != SPHERE) & (np.isin(pairs[:, 0], moving) | np.isin(pairs[:, 1], moving))
            for kind in (SIDE_SIDE, END_SIDE):
                rows = np.flatnonzero(on & (contacts.kind == kind))
                if rows.size == 0:
                    continue
                a, b = pairs[rows, 0], pairs[rows, 1]
                (va, wa), (vb, wb) = vel(a), vel(b)
                xa, pa, xb, pb = state.centres[a], state.directions[a], state.centres[b], state.directions[b]
                if kind == SIDE_SIDE:
                    t = geo.slide_off_times(xa, va, pa, wa, xb, vb, pb, wb, horizon)
                    reached.append((rows, t))
                else:
                    t = geo.end_slide_off_times(xa, va, pa, wa, contacts.sign[rows], xb, vb, pb, wb, horizon)
                    left.append((rows, t))
                    tc, sc = geo.fibre_crossing_times(xa, va, pa, wa, xb, vb, pb, wb, horizon,
                                                      end_margin=END_CROSSING_MARGIN)
                    crossed.append((rows, tc))
                    crossed_signs.append(sc)
                    t = np.minimum(t, tc)
                if np.any(np.isfinite(t)):
                    step = min(step, float(np.min(t)))

        limit = step * (1 + 1e-12) + 1e-15
        made = [(p, s) for p, s, t in zip(new_pairs, new_signs, new_times) if t <= limit]

        def due(groups):
            return np.concatenate([rows[t <= limit] for rows, t in groups]) if groups else np.zeros(0, np.int64)

        crossing_rows = due(crossed)
        crossing_signs = (np.concatenate([s[t <= limit] for (rows, t), s in zip(crossed, crossed_signs)])
                          if crossed else np.zeros(0))
        events = ContactEvents(made, due(reached), due(left), crossing_rows, crossing_signs)
        return step, events

    def apply_events(self, events: ContactEvents) -> None:
        """Update the contact set at the end of a step (positions already advanced)."""
        model, state, counters = self.model, self.state, self.counters
        contacts = state.contacts
        keep = np.ones(len(contacts), bool)
        if events.reached_end.size:
            rows = events.reached_end
            _, lam, normal, _ = contact_geometry(model, state, rows)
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
        if events.crossed.size:
            contacts.kind[events.crossed] = SIDE_SIDE
            contacts.sign[events.crossed] = events.crossed_sign
            counters.end_became_side += len(events.crossed)
        if events.left_side.size:
            keep[events.left_side] = False
            counters.slid_off += len(events.left_side)
        if not np.all(keep):
            contacts.keep(keep)
        if events.made:
            pairs = [p for p, _ in events.made]
            kinds = [SPHERE_FIBRE if p[0] == SPHERE else SIDE_SIDE for p in pairs]
            contacts.add(pairs, [s for _, s in events.made], kinds)
            spheres = kinds.count(SPHERE_FIBRE)
            counters.made_sphere_fibre += spheres
            counters.made_fibre_fibre += len(kinds) - spheres

    def _refresh_end_normals(self) -> None:
        """Carry each END_SIDE normal along: the unit vector from b's axis to a's end now."""
        contacts, state = self.state.contacts, self.state
        rows = np.flatnonzero(contacts.kind == END_SIDE)
        if rows.size == 0:
            return
        a, b = contacts.pairs[rows, 0], contacts.pairs[rows, 1]
        tips = state.centres[a] + 0.5 * contacts.sign[rows, None] * state.directions[a]
        lam_b = np.clip(np.einsum("ij,ij->i", tips - state.centres[b], state.directions[b]), -0.5, 0.5)
        separation = tips - state.centres[b] - lam_b[:, None] * state.directions[b]
        length = np.linalg.norm(separation, axis=1)
        fine = length > 0.0
        contacts.reference[rows[fine]] = separation[fine] / length[fine, None]

    def _contact_keys(self) -> np.ndarray:
        n = self.model.fibre_count
        pairs = self.state.contacts.pairs
        low, high = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
        return (low + 1) * (n + 1) + (high + 1)

    # ------------------------------------------------------------ motion
    def advance(self, velocities: Velocities, dt: float) -> None:
        state = self.state
        state.sphere_position = state.sphere_position + velocities.sphere * dt
        if len(velocities.moving):
            m = velocities.moving
            state.centres[m] += velocities.fibre * dt
            p = state.directions[m] + velocities.spin * dt
            state.directions[m] = p / np.linalg.norm(p, axis=1, keepdims=True)
        state.time += dt

    def project(self) -> None:
        """Drift correction: push held contacts back to gap >= gap_tolerance.

        Solves the position-level LCP  g + A d >= eps, d >= 0, complementary,
        and moves the bodies by M J^T d (linearized, repeated until satisfied).
        """
        model, state = self.model, self.state
        eps = self.scene.numerics.gap_tolerance
        for _ in range(PROJECTION_SWEEPS):
            _, moving = sphere_cluster(model, state)
            rows = self._rows_on(moving)
            if rows.size == 0:
                return
            gap, _, _, _ = contact_geometry(model, state, rows)
            if np.min(gap) >= 0.5 * eps:
                return
            system = assemble(model, state, rows, moving)
            result = solve_lcp(system.delassus, system.gap - eps,
                               tolerance=self.scene.numerics.lcp_tolerance)
            shift = system.mobility_jt @ result.force
            self.max_projection = max(self.max_projection, float(np.max(np.abs(shift))))
            state.sphere_position = state.sphere_position + shift[0:3]
            if len(moving):
                blocks = shift[3:].reshape(len(moving), 2, 3)
                state.centres[moving] += blocks[:, 0]
                p = state.directions[moving] + blocks[:, 1]
                state.directions[moving] = p / np.linalg.norm(p, axis=1, keepdims=True)

    # ------------------------------------------------------------ loop
    def run(self) -> dict:
        """Run until the sphere reaches the column bottom or the run stalls; return the summary."""
        from .observables import summarize   # local: observables imports engine types

        model, state, numerics = self.model, self.state, self.scene.numerics
        start_wall = wallclock.perf_counter()
        for observer in self.observers:
            observer.start(model, state)
        self.trajectory.append(state.time, state.sphere_position, 0)
        bar = self._progress_bar()
        progress_time, progress_z = state.time, state.sphere_position[2]
        zero_steps = 0
        self.status = "running"
        try:
            while True:
                velocities, info = self.solve()
                horizon = min(numerics.max_step, self._sliding_step(velocities, info))
                if velocities.sphere[2] < 0.0:
                    horizon = min(horizon, state.sphere_position[2] / -velocities.sphere[2])
                dt, events = self.next_events(velocities, max(horizon, 0.0))
                z_before = state.sphere_position[2]
                self.advance(velocities, dt)
                self.apply_events(events)
                self.project()
                self._refresh_end_normals()
                self._rebin_if_needed(velocities.moving)
                self.steps += 1
                self.max_sphere_rise = max(self.max_sphere_rise, state.sphere_position[2] - z_before)
                info.dt = dt
                self.trajectory.append(state.time, state.sphere_position, len(info.cluster))
                for observer in self.observers:
                    observer.step(model, state, info)
                if bar is not None:
                    bar.update(max(0.0, z_before - state.sphere_position[2]))
                # termination and progress checks
                if state.sphere_position[2] <= 1e-12:
                    self.status = "completed"
                    break
                zero_steps = zero_steps + 1 if dt < ZERO_STEP else 0
                if state.sphere_position[2] < progress_z - numerics.stall_distance:
                    progress_time, progress_z = state.time, state.sphere_position[2]
                if zero_steps > MAX_ZERO_STEPS or state.time - progress_time > numerics.stall_time:
                    self._stall(info, zero_steps > MAX_ZERO_STEPS, progress_time)
                    break
                if self.counters.total >= numerics.max_events:
                    self.status = "event_limit"
                    self.message = (f"stopped after numerics.max_events = {numerics.max_events} "
                                    f"events at t = {state.time:.4f}")
                    break
        except LCPError as error:
            depth = model.column_size[2] - state.sphere_position[2]
            self.status = "solver_failed"
            self.message = f"{error} at t = {state.time:.4f}, depth {depth:.4f} L"
        finally:
            if bar is not None:
                bar.close()
        wall = wallclock.perf_counter() - start_wall
        summary = summarize(self, wall)
        for observer in self.observers:
            observer.finish(model, state, summary)
        return summary

    def _sliding_step(self, velocities: Velocities, info: StepInfo) -> float:
        """Step cap while the sphere slides on fibres: its contact normals turn by <= contact_turn.

        A normal of a sphere-fibre contact turns at |U - v_contact|_tangential / (sigma/2);
        with velocities frozen over a step the path cuts the curve, so the error of the
        frozen-velocity step is first order in that angle.
        """
        turn = self.scene.numerics.contact_turn
        state, model = self.state, self.model
        contacts = state.contacts
        rows = np.flatnonzero(contacts.kind == SPHERE_FIBRE)
        if turn <= 0.0 or rows.size == 0:
            return math.inf
        _, lam, normal, _ = contact_geometry(model, state, rows)
        fibre_velocity, fibre_spin = velocities.of(contacts.pairs[rows, 1])
        velocity = fibre_velocity + lam[:, 1:2] * fibre_spin
        relative = velocities.sphere - velocity
        tangential = relative - np.einsum("ij,ij->i", relative, normal)[:, None] * normal
        rate = np.linalg.norm(tangential, axis=1).max() / (0.5 * model.sphere_diameter)
        return turn / rate if rate > 0.0 else math.inf

    def _stall(self, info: StepInfo, piled_up: bool, since: float) -> None:
        state = self.state
        depth = self.model.column_size[2] - state.sphere_position[2]
        bodies = info.cluster[:12].tolist()
        more = "" if len(info.cluster) <= 12 else f" and {len(info.cluster) - 12} more"
        if piled_up:
            reason = f"more than {MAX_ZERO_STEPS} events at one instant"
        else:
            reason = (f"the sphere fell less than numerics.stall_distance = "
                      f"{self.scene.numerics.stall_distance} L since t = {since:.4f}")
        self.status = "stalled"
        self.message = (f"no progress: {reason}; t = {state.time:.4f}, depth {depth:.4f} L, "
                        f"{len(state.contacts)} contacts, cluster fibres {bodies}{more}")

    def _rebin_if_needed(self, moved: np.ndarray) -> None:
        """Rebin the grid when a fibre has moved further than the skin since binning."""
        if self.grid.stale(self.state.centres, moved):
            size = self.model.column_size
            lower = np.minimum(np.array([-1.0, -1.0, -1.0]), self.state.centres.min(axis=0) - 1.0)
            upper = np.maximum(size + 1.0, self.state.centres.max(axis=0) + 1.0)
            self.grid = geo.Grid.build(self.state.centres, lower, upper, cell_size=1.0, skin=0.5)
            self.rebins += 1

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm import tqdm
        total = float(self.state.sphere_position[2])
        return tqdm(total=total, unit="L", desc="falling", delay=3.0, leave=False,
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} L [{elapsed}<{remaining}]")
