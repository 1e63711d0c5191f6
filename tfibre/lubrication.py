"""Lubrication between nearly aligned fibres in a monolayer (section 7.1).

Units: lengths in L (L = 1), forces divided by the viscosity mu (as mobility.py),
so a force density has units U0 and a resistance (force per speed) L.
d = L / r is the fibre diameter.

Derivation of (7.1). Two parallel cylinders of radius a = d/2 whose surfaces
are b apart: across the gap (coordinate x normal to the axes and to the line
of centres) the film is h(x) = b + x^2/a to second order (each surface adds
x^2 / 2a).
  * Sliding along the axes at relative speed U: Couette flow, wall stress U/h,
    so per unit length f_par = U int dx / (b + x^2/a) = pi U (a/b)^(1/2)
    = pi U (d / 2b)^(1/2)                                            (7.1a)
  * Squeezing at gap rate db/dt = -V: Reynolds' equation
    d/dx (h^3/12 dp/dx) = -V gives dp/dx = -12 V x / h^3, p = 3 V a / h^2 (zero
    far away), and per unit length f_perp = int p dx = (3 pi / 2) V (a/b)^(3/2)
    = (3 pi / 2) |db/dt| (d / 2b)^(3/2), resisting the change of gap.  (7.1b)
tests/test_lubrication.py checks both against the integrals (the Couette one
directly, the squeeze one by integrating Reynolds' pressure twice).

The wedge (Fig. 15). Two fibres touching at s = 0 and nearly aligned over an
overlap lambda, gap b(s) = eps d s / (2 lambda) (eps d / 2 at s = lambda).
  * A rotation about the contact point at fixed lambda has db/dt =
    (d s / 2 lambda) deps/dt. The squeeze force is replaced by point forces F_0
    at s = 0 and F_lam at s = lambda with the same force and moment about s = 0:
        moment  int_0^lam s f_perp ds = (pi d lambda^2 / 2) eps^(-3/2) deps/dt
        F_lam = moment / lambda = (pi d lambda / 2) eps^(-3/2) deps/dt
        F_0   = int_0^lam f_perp ds - F_lam = 2 F_lam
    The paper prints F_lam with lambda^2: that is the moment (a typo; its own
    (7.2) follows from F_lam = moment / lambda). With d(eps^(-1/2))/dt =
    -(1/2) eps^(-3/2) deps/dt this integrates to
        pi d eps^(-1/2) = pi d eps_0^(-1/2) - int F_lam / lambda dt        (7.2)
    Here F_lam is the force applied at s = lambda to open the gap (positive
    while it opens). The force the film exerts, N_lam = -F_lam, is what the
    contact solve finds: positive pushing the fibres apart, like a contact force,
    while a load presses them together and the gap closes. So the engine
    advances d(eps^(-1/2))/dt = +N_lam / (pi d lambda): pressed together the
    gap closes, pulled apart it opens (read with N_lam, the printed sign of
    (7.2) would open the gap under compression).
  * Sliding at d lambda/dt: F_par = int_0^lam f_par ds
        = -2 pi eps^(-1/2) lambda d lambda/dt                             (7.3)
    (the paper's, exactly).

The model (section 7.1; `Lubrication`). A fibre's end resting on another's
side (an END_SIDE contact) starts a lubricating link when the pair, closing,
reaches eps <= eps_0 = physics.lubrication_gap (eps = 2 lambda sin(theta) / d
from the angle theta between the fibres and the overlap lambda; see
`gap_ratio`). While linked:
  * a bilateral force N_lam at s = lambda (the end of the overlap: the side
    fibre's end, or the other end of the resting fibre), normal to the side
    fibre, of either sign, holds the relative normal motion there at zero;
  * the contact at s = 0 becomes bilateral too (it absorbs F_0 = 2 F_lam,
    which can pull: lubrication resists separation as well as approach);
  * a tangential force -c dlambda/dt with c = 2 pi eps^(-1/2) lambda (7.3) acts
    between the fibres along the side fibre at the overlap's middle, a
    compliant bilateral row (rate + force / c = 0) of the same solve;
  * the hidden gap eps evolves by (7.2) from eps_0 with the solved N_lam:
    the geometry of the lines stays at the angle the link started at, since the
    gap is a fraction of a fibre diameter (the paper's "on the lengthscale of
    the fibre");
  * the link ends when eps > eps_0 (the step is cut at that time, an event: with
    frozen forces eps^(-1/2) falls linearly while N_lam pulls), or when the contact at s = 0
    ends (the end slid off the side);
  * bundles (fibres connected by links) move with the compound-fibre mobility:
    each of the k fibres has 1/k of the resistance of one fibre of the bundle's
    length l (the span of its fibres along the first one's axis; 2L - lambda
    for a pair), translation and rotation alike, (2.2)-(2.3) with log(2 l r):
    its mobility is k (log(2 l r) / l) / log(2 r) times, and its rotational
    mobility k (log(2 l r) / l^3) / log(2 r) times, a lone fibre's.
Choices where the paper is silent, and why:
  * the start test takes lambda at least START_OVERLAP (L/2): eps of a short
    overlap is small at any angle, and the analysis is for nearly aligned
    fibres (|theta| <= eps_0 d / L for overlaps up to L/2);
  * a link starts only while eps decreases (the pair closing) or on a new
    contact, so a link that has just ended by opening does not restart at once;
  * a link whose eps is at eps_0 and whose N_lam pulls ends within the solve
    (as a contact with zero force separating does), and the solve runs again;
  * where the mixed LCP with the links does not converge (a locked bundle
    jammed against the sphere's push: near-singular forces), that solve's
    links end and it runs again without them (`ended_by_solve`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .state import END_SIDE

DEFAULT_GAP = 2.0          # eps_0 of physics.lubrication_gap = "auto" in a monolayer (the paper: > 1)
START_OVERLAP = 0.5        # [L] the shortest overlap the start test uses (see the module docstring)


# ---------------------------------------------------------------- closed forms (7.1)-(7.3)

def sliding_force_density(speed, gap, diameter):
    """(7.1a) f_par = pi U (d / 2b)^(1/2) [U0]: parallel cylinders of diameter d [L] a gap b [L]
    apart sliding along their axes at relative speed U [U0] (per unit length, per mu)."""
    return math.pi * np.asarray(speed) * np.sqrt(0.5 * diameter / np.asarray(gap))


def squeeze_force_density(gap_rate, gap, diameter):
    """(7.1b) f_perp = (3 pi / 2) db/dt (d / 2b)^(3/2) [U0]: the force per length (per mu) that
    opens the gap b [L] of parallel cylinders of diameter d [L] at rate db/dt [U0] (negative
    while it closes: the film resists either way)."""
    return 1.5 * math.pi * np.asarray(gap_rate) * (0.5 * diameter / np.asarray(gap)) ** 1.5


def squeeze_moment(gap_ratio, gap_ratio_rate, overlap, diameter):
    """int_0^lambda s f_perp ds = (pi d lambda^2 / 2) eps^(-3/2) deps/dt [L U0]: the moment about
    the contact point of the squeeze force of a wedge of overlap lambda [L] turning at fixed
    lambda (the expression the paper prints as F_lambda)."""
    return 0.5 * math.pi * diameter * np.asarray(overlap) ** 2 * np.asarray(gap_ratio) ** -1.5 * gap_ratio_rate


def squeeze_force(gap_ratio, gap_ratio_rate, overlap, diameter):
    """F_lambda = moment / lambda = (pi d lambda / 2) eps^(-3/2) deps/dt [L U0]: the point force at
    s = lambda that replaces the squeeze force (with F_0 = 2 F_lambda at s = 0), applied to open
    the gap at deps/dt (the film's force on the fibres is -F_lambda)."""
    return squeeze_moment(gap_ratio, gap_ratio_rate, overlap, diameter) / np.asarray(overlap)


def inverse_root_gap_rate(film_force, overlap, diameter):
    """(7.2) d(eps^(-1/2))/dt = N_lambda / (pi d lambda) [U0/L]: how the gap ratio answers the
    film's force N_lambda = -F_lambda [L U0] at s = lambda [L] (positive pushing the fibres apart,
    as the contact solve's forces: the gap then closes)."""
    return np.asarray(film_force) / (math.pi * diameter * np.asarray(overlap))


def sliding_resistance(gap_ratio, overlap):
    """(7.3) c = 2 pi eps^(-1/2) lambda [L]: F_par = -c dlambda/dt for a wedge of overlap lambda."""
    return 2.0 * math.pi * np.asarray(overlap) / np.sqrt(np.asarray(gap_ratio))


def gap_ratio(angle_sine, overlap, diameter):
    """eps = 2 lambda sin(theta) / d: the gap at s = lambda of lines at angle theta touching at
    s = 0, in fibre radii (b(lambda) = eps d / 2)."""
    return 2.0 * np.asarray(overlap) * np.asarray(angle_sine) / diameter


def compound_mobility_factors(length, count, aspect_ratio):
    """(translational, rotational) mobility of each of `count` fibres held in a bundle of
    length l [L], relative to a lone fibre: k (log(2 l r) / l) / log(2 r) and
    k (log(2 l r) / l^3) / log(2 r) (each has 1/k of the compound fibre's resistance; 2.2-2.3)."""
    length = np.asarray(length, np.float64)
    logs = np.log(2.0 * length * aspect_ratio) / math.log(2.0 * aspect_ratio)
    return count * logs / length, count * logs / length ** 3


# ---------------------------------------------------------------- lubricating links

@dataclass
class Links:
    """Lubricating links, one row each: the END_SIDE contact at s = 0 they belong to (the end
    `sign` of fibre `end_fibre` on the side of `side_fibre`) and eps^(-1/2) of the hidden gap."""
    end_fibre: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    side_fibre: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    sign: np.ndarray = field(default_factory=lambda: np.zeros(0))
    inverse_root_gap: np.ndarray = field(default_factory=lambda: np.zeros(0))
    version: int = 0

    def __len__(self) -> int:
        return len(self.sign)

    def add(self, end_fibre, side_fibre, sign, inverse_root_gap) -> None:
        self.end_fibre = np.concatenate([self.end_fibre, np.asarray(end_fibre, np.int64).ravel()])
        self.side_fibre = np.concatenate([self.side_fibre, np.asarray(side_fibre, np.int64).ravel()])
        self.sign = np.concatenate([self.sign, np.asarray(sign, np.float64).ravel()])
        self.inverse_root_gap = np.concatenate([self.inverse_root_gap,
                                                np.asarray(inverse_root_gap, np.float64).ravel()])
        self.version += 1

    def keep(self, mask) -> None:
        mask = np.asarray(mask, bool)
        self.end_fibre, self.side_fibre = self.end_fibre[mask], self.side_fibre[mask]
        self.sign, self.inverse_root_gap = self.sign[mask], self.inverse_root_gap[mask]
        self.version += 1

    def copy(self) -> "Links":
        return Links(self.end_fibre.copy(), self.side_fibre.copy(), self.sign.copy(),
                     self.inverse_root_gap.copy(), self.version)

    def contact_rows(self, contacts) -> np.ndarray:
        """(K,) the row of each link's END_SIDE contact in `contacts`, -1 where it has ended."""
        rows = np.flatnonzero(contacts.kind == END_SIDE)
        found = np.full(len(self), -1, np.int64)
        if rows.size == 0 or len(self) == 0:
            return found
        held = {(int(a), int(b), float(s)): int(r) for a, b, s, r in
                zip(contacts.pairs[rows, 0], contacts.pairs[rows, 1], contacts.sign[rows], rows)}
        for k, key in enumerate(zip(self.end_fibre.tolist(), self.side_fibre.tolist(), self.sign.tolist())):
            found[k] = held.get(key, -1)
        return found


@dataclass
class LinkGeometry:
    """Geometry of K links: the overlap lambda (K,) [L]; the point s = lambda on each fibre,
    lam (K, 2) along (end fibre, side fibre) [L], and the unit normal there (K, 3) (the s = 0
    contact's, from the side fibre to the end); the overlap's middle, lam_mid (K, 2), and the
    side fibre's direction there (K, 3); sin(theta) (K,) of the angle between the fibres."""
    overlap: np.ndarray
    lam: np.ndarray
    normal: np.ndarray
    lam_mid: np.ndarray
    tangent: np.ndarray
    angle_sine: np.ndarray


def wedge_geometry(state, end_fibre, side_fibre, sign, normal) -> LinkGeometry:
    """The wedge of END_SIDE contacts (end `sign` of `end_fibre` on `side_fibre`, unit normal
    `normal` from the side to the end): the overlap runs from the resting end into its fibre
    (direction u = -sign p_a) to whichever comes first, the side fibre's end or the resting
    fibre's other end."""
    x, p = state.centres, state.directions
    xa, pa, xb, pb = x[end_fibre], p[end_fibre], x[side_fibre], p[side_fibre]
    sign = np.asarray(sign, np.float64)
    tip = xa + 0.5 * sign[:, None] * pa
    into = -sign[:, None] * pa                                       # u: into the resting fibre
    toward = np.where(np.einsum("ij,ij->i", pb, into) >= 0.0, 1.0, -1.0)
    side_end = xb + 0.5 * toward[:, None] * pb
    reach = np.einsum("ij,ij->i", side_end - tip, into)              # the side fibre's end along u
    overlap = np.clip(reach, 0.0, 1.0)
    count = len(sign)
    lam = np.zeros((count, 2))
    on_side_end = reach < 1.0
    lam[on_side_end, 1] = 0.5 * toward[on_side_end]
    lam[on_side_end, 0] = np.einsum("ij,ij->i", side_end - xa, pa)[on_side_end]
    far_tip = xa - 0.5 * sign[:, None] * pa
    lam[~on_side_end, 0] = -0.5 * sign[~on_side_end]
    lam[~on_side_end, 1] = np.einsum("ij,ij->i", far_tip - xb, pb)[~on_side_end]
    middle = tip + 0.5 * overlap[:, None] * into
    lam_mid = np.column_stack([np.einsum("ij,ij->i", middle - xa, pa), np.einsum("ij,ij->i", middle - xb, pb)])
    angle_sine = np.linalg.norm(np.cross(pa, pb), axis=1)
    return LinkGeometry(overlap, np.clip(lam, -0.5, 0.5), np.asarray(normal, np.float64),
                        np.clip(lam_mid, -0.5, 0.5), pb.copy(), angle_sine)


@dataclass
class LinkSystem:
    """The rows the links `links` add to a contact solve: per link its normal row at
    s = lambda, then its sliding row; J (2K, 3 + 6 m), M J^T, the compliance (2K,) (0 for
    the normal rows, 1/c of (7.3) for the sliding rows) and the position among the solve's
    contact rows of each link's s = 0 contact."""
    links: np.ndarray
    jacobian: np.ndarray
    mobility_jt: np.ndarray
    compliance: np.ndarray
    contact_position: np.ndarray
    overlap: np.ndarray


class Lubrication:
    """Lubricating links of a monolayer (see the module docstring): start, the rows they add
    to the solve, the step they allow, the hidden gap's update and their end."""

    def __init__(self, gap: float, aspect_ratio: float):
        self.gap = float(gap)                           # eps_0
        self.threshold = self.gap ** -0.5               # eps_0^(-1/2)
        self.diameter = 1.0 / float(aspect_ratio)
        self.aspect_ratio = float(aspect_ratio)
        self._before = {}                                 # END_SIDE contact -> start-test eps at the step's start
        self.started = 0
        self.ended_open = 0                               # ended by eps > eps_0
        self.ended_contact = 0                            # ended with their s = 0 contact
        self.ended_solve = 0                              # ended because the solve could not hold them
        self.largest_bundle = 0
        self.link_steps = 0                               # steps with at least one link

    # -- the solve
    def system(self, model, state, mobility, rows: np.ndarray, bodies: np.ndarray):
        """The LinkSystem of the links whose s = 0 contact is among the solve's `rows`, or None."""
        from .constraints import body_slots, normal_point_rows

        links = state.links
        if links is None or len(links) == 0:
            return None
        contact_row = links.contact_rows(state.contacts)
        position = np.full(len(links), -1, np.int64)
        where = {int(r): k for k, r in enumerate(rows)}
        for k, r in enumerate(contact_row):
            position[k] = where.get(int(r), -1)
        used = np.flatnonzero(position >= 0)
        if used.size == 0:
            return None
        geometry = wedge_geometry(state, links.end_fibre[used], links.side_fibre[used], links.sign[used],
                                  state.contacts.reference[contact_row[used]])
        count = used.size
        slot = body_slots(model.fibre_count, bodies)
        pairs = np.column_stack([links.end_fibre[used], links.side_fibre[used]])
        jacobian = np.zeros((2 * count, 3 + 6 * len(bodies)))
        normal_point_rows(jacobian, np.arange(count), pairs, geometry.lam, geometry.normal, slot)
        normal_point_rows(jacobian, count + np.arange(count), pairs, geometry.lam_mid, geometry.tangent, slot)
        overlap = np.maximum(geometry.overlap, 1e-12)
        gap_ratio_now = links.inverse_root_gap[used] ** -2.0
        compliance = np.concatenate([np.zeros(count), 1.0 / sliding_resistance(gap_ratio_now, overlap)])
        mobility_jt = mobility.apply(state, bodies, np.ascontiguousarray(jacobian.T))
        return LinkSystem(used, jacobian, mobility_jt, compliance, position[used], overlap)

    def at_threshold(self, state, system: LinkSystem, normal_force: np.ndarray) -> np.ndarray:
        """(K,) bool: links of `system` at eps = eps_0 whose N_lambda pulls (they end now)."""
        inverse = state.links.inverse_root_gap[system.links]
        return (inverse <= self.threshold * (1.0 + 1e-12)) & (normal_force < 0.0)

    def drop(self, state, links: np.ndarray, by_solve: bool = False) -> None:
        """End the links `links` (indices into state.links): by opening, or (`by_solve`) because
        the mixed LCP with them did not converge."""
        if len(links):
            keep = np.ones(len(state.links), bool)
            keep[links] = False
            state.links.keep(keep)
            if by_solve:
                self.ended_solve += len(links)
            else:
                self.ended_open += len(links)

    # -- the step
    def step_limit(self, state, solve) -> float:
        """The time at which the first pulled link's eps reaches eps_0 with frozen forces (7.2)."""
        forces = getattr(solve, "link_forces", None)
        if forces is None or len(forces) == 0:
            return math.inf
        pulled = forces < 0.0
        if not np.any(pulled):
            return math.inf
        inverse = state.links.inverse_root_gap[solve.link_index[pulled]]
        rate = -inverse_root_gap_rate(forces[pulled], solve.link_overlap[pulled], self.diameter)   # > 0
        return float(np.min(np.maximum(inverse - self.threshold, 0.0) / rate))

    def before_step(self, model, state) -> None:
        """Remember each END_SIDE contact's start-test eps (to tell a closing pair)."""
        self._before = dict(zip(self._keys(state), self._start_test(state).tolist()))

    def after_step(self, model, state, solve, dt: float) -> None:
        """The hidden gaps advance by (7.2) over the step; links whose eps passed eps_0 or whose
        contact has ended are removed; closing pairs at eps <= eps_0 start links."""
        links = state.links
        forces = getattr(solve, "link_forces", None)
        if forces is not None and len(forces):
            self.link_steps += 1
            index = solve.link_index
            links.inverse_root_gap[index] += dt * inverse_root_gap_rate(forces, solve.link_overlap, self.diameter)
            opened = np.zeros(len(links), bool)
            opened[index] = links.inverse_root_gap[index] <= self.threshold * (1.0 + 1e-12)
            if np.any(opened):
                self.ended_open += int(np.count_nonzero(opened))
                links.keep(~opened)
        if len(links):
            gone = links.contact_rows(state.contacts) < 0
            if np.any(gone):
                self.ended_contact += int(np.count_nonzero(gone))
                links.keep(~gone)
        self._start_links(state)
        if len(links):
            self.largest_bundle = max(self.largest_bundle, int(np.max(bundle_sizes(links))))

    def _keys(self, state) -> list:
        contacts = state.contacts
        rows = np.flatnonzero(contacts.kind == END_SIDE)
        return [(int(a), int(b), float(s)) for a, b, s in
                zip(contacts.pairs[rows, 0], contacts.pairs[rows, 1], contacts.sign[rows])]

    def _start_test(self, state) -> np.ndarray:
        """(E,) eps of each END_SIDE contact with lambda at least START_OVERLAP."""
        contacts = state.contacts
        rows = np.flatnonzero(contacts.kind == END_SIDE)
        if rows.size == 0:
            return np.zeros(0)
        geometry = wedge_geometry(state, contacts.pairs[rows, 0], contacts.pairs[rows, 1], contacts.sign[rows],
                                  contacts.reference[rows])
        return gap_ratio(geometry.angle_sine, np.maximum(geometry.overlap, START_OVERLAP), self.diameter)

    def _start_links(self, state) -> None:
        keys = self._keys(state)
        if not keys:
            return
        eps = self._start_test(state)
        links = state.links
        linked = set(zip(links.end_fibre.tolist(), links.side_fibre.tolist(), links.sign.tolist()))
        # one link per pair: a pair resting at both ends of its overlap is already aligned
        per_pair = {}
        for a, b, _ in keys:
            pair = (min(a, b), max(a, b))
            per_pair[pair] = per_pair.get(pair, 0) + 1
        linked_pairs = {(min(a, b), max(a, b)) for a, b, _ in linked}
        start = []
        for k, key in enumerate(keys):
            pair = (min(key[0], key[1]), max(key[0], key[1]))
            if key in linked or pair in linked_pairs or per_pair[pair] > 1 or eps[k] > self.gap:
                continue
            before = self._before.get(key)
            if before is None or eps[k] < before:          # a new contact, or a closing pair
                start.append(key)
                linked_pairs.add(pair)
        if start:
            a, b, s = (np.array(v) for v in zip(*start))
            links.add(a, b, s, np.full(len(start), self.threshold))
            self.started += len(start)

    def summary(self, links) -> dict:
        return {"gap": self.gap, "started": self.started, "ended_opening": self.ended_open,
                "ended_with_contact": self.ended_contact, "ended_by_solve": self.ended_solve, "held_at_end": len(links) if links is not None else 0,
                "largest_bundle": self.largest_bundle, "steps_with_links": self.link_steps}


def bundle_sizes(links: Links) -> np.ndarray:
    """(B,) fibres in each bundle (connected component of the links)."""
    labels, fibres = _bundles(links)
    return np.bincount(labels) if len(fibres) else np.zeros(0, np.int64)


def _bundles(links: Links):
    """(labels, fibres): the bundle of each fibre of `fibres` (sorted fibres in any link), the
    connected components of the links numbered by their lowest fibre, as scipy's
    connected_components numbers them; by union-find in Python, since a step asks for them
    several times and holds tens of links (SciPy's sparse graph cost some 100 us a call,
    14 % of a monolayer step with links)."""
    fibres, inverse = np.unique(np.concatenate([links.end_fibre, links.side_fibre]), return_inverse=True)
    if fibres.size == 0:
        return np.zeros(0, np.int32), fibres
    count = len(links)
    parent = list(range(len(fibres)))

    def root(node: int) -> int:
        while parent[node] != node:
            parent[node] = parent[parent[node]]
            node = parent[node]
        return node

    for a, b in zip(inverse[:count].tolist(), inverse[count:].tolist()):
        ra, rb = root(a), root(b)
        if ra != rb:
            parent[max(ra, rb)] = min(ra, rb)
    names = {}
    labels = np.array([names.setdefault(root(node), len(names)) for node in range(len(fibres))], np.int32)
    return labels, fibres


def mobility_factors(state, aspect_ratio: float):
    """(fibres, translational, rotational): the fibres held in bundles and their mobility
    factors (compound_mobility_factors), or None without links. A bundle's length is the span
    of its fibres' ends along its first fibre's axis."""
    links = getattr(state, "links", None)
    if links is None or len(links) == 0:
        return None
    labels, fibres = _bundles(links)
    translational, rotational = np.ones(len(fibres)), np.ones(len(fibres))
    for label in np.unique(labels):
        members = fibres[labels == label]
        axis = state.directions[members[0]]
        ends = np.concatenate([state.centres[members] - 0.5 * state.directions[members],
                               state.centres[members] + 0.5 * state.directions[members]]) @ axis
        length = max(float(ends.max() - ends.min()), 1.0)
        t, r = compound_mobility_factors(length, len(members), aspect_ratio)
        translational[labels == label], rotational[labels == label] = t, r
    return fibres, translational, rotational


def for_scene(scene):
    """The scene's Lubrication (a monolayer with physics.lubrication_gap > 0), else None."""
    if not scene.monolayer:
        return None
    gap = scene.physics.lubrication_gap_value
    return Lubrication(gap, scene.fibres.aspect_ratio) if gap > 0.0 else None


__all__ = ["Links", "Lubrication", "LinkGeometry", "LinkSystem", "bundle_sizes", "compound_mobility_factors",
           "for_scene", "gap_ratio", "inverse_root_gap_rate", "mobility_factors", "sliding_force_density",
           "sliding_resistance", "squeeze_force", "squeeze_force_density", "squeeze_moment", "wedge_geometry"]
