"""The time-invariant Model and the time-varying State of a simulation.

Coordinates: the column spans x in [0, width], y in [0, depth], z in
[0, height] (L = 1); gravity is -z; the sphere starts above the top.
One State type serves every scene: what differs between scenes (pinned
fibres, later hydrodynamics or a monolayer) lives in the Model.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np


from . import mobility
from .contacts import take_rows, sphere_fibre_geometry
from .scene import START_HEIGHT_DEFAULT, Scene, SceneError, auto_start_height, load_configuration

SPHERE = -1  # body index of the sphere in contact pairs


@dataclass(frozen=True)
class Model:
    """What does not change during a run (all lengths in L, times in L/U0)."""
    scene: Scene
    fibre_count: int
    sphere_diameter: float
    aspect_ratio: float
    column_size: np.ndarray          # (3,) width, depth, height
    sphere_weight: float             # |W| = 3 pi sigma (mobilities: mobility.py)

    @classmethod
    def from_scene(cls, scene: Scene, fibre_count: int) -> "Model":
        return cls(
            scene=scene,
            fibre_count=fibre_count,
            sphere_diameter=scene.sphere.diameter,
            aspect_ratio=scene.fibres.aspect_ratio,
            column_size=np.array([scene.column.width, scene.column.depth, scene.column.height]),
            sphere_weight=mobility.sphere_weight(scene.sphere.diameter),
        )

    @property
    def free_fall_velocity(self) -> np.ndarray:
        """W/(3 pi sigma) = (0, 0, -1): the isolated sphere's velocity [U0]."""
        return np.array([0.0, 0.0, -self.sphere_weight * mobility.sphere_mobility(self.sphere_diameter)])


SPHERE_FIBRE, SIDE_SIDE, END_SIDE = 0, 1, 2   # contact kinds: constraints.TYPES[kind] owns each


def pair_keys(pairs: np.ndarray, fibre_count: int) -> np.ndarray:
    """One integer per unordered body pair (the sphere is body -1): (lo + 1)(N + 1) + hi + 1."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    low, high = np.minimum(pairs[:, 0], pairs[:, 1]), np.maximum(pairs[:, 0], pairs[:, 1])
    return (low + 1) * (fibre_count + 1) + (high + 1)


def members(values, pool) -> np.ndarray:
    """np.isin(values, pool) for integers (indices, pair keys): True where a value is in `pool`.
    A binary search in the sorted pool; np.isin's argument handling and sorts dominated the
    few-element calls of a step."""
    values, pool = np.asarray(values, np.int64), np.sort(np.asarray(pool, np.int64).ravel())
    if pool.size == 0:
        return np.zeros(values.shape, bool)
    return pool[np.minimum(np.searchsorted(pool, values), pool.size - 1)] == values


@dataclass
class Contacts:
    """Active contacts, one row each.

    pairs[k] = (body_a, fibre_b): body_a is SPHERE or a fibre. kind[k]:
      SPHERE_FIBRE  the sphere on fibre b (side or end); sign = +1;
      SIDE_SIDE     fibres a and b touching along their sides; sign[k] = +1 or -1 is
                    the sign of the triple product (x_a - x_b).(p_a ^ p_b) before the
                    contact formed (section 2.2);
      END_SIDE      the end x_a + sign[k] p_a / 2 of fibre a pressed on the side of b
                    (a side contact whose point reached an end of a); reference[k] is
                    the unit normal from b's axis to that end, carried from step to step.
    """
    pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    sign: np.ndarray = field(default_factory=lambda: np.zeros(0))
    kind: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    reference: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))

    version: int = 0     # incremented whenever contacts are added or removed (in-place changes
                         # of kind, sign or pair order leave it: the cluster and pair keys ignore them)

    def __len__(self) -> int:
        return len(self.sign)

    def add(self, pairs, sign, kind, reference=None) -> None:
        pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
        count = len(pairs)
        reference = np.zeros((count, 3)) if reference is None else np.asarray(reference, float).reshape(-1, 3)
        self.pairs = np.concatenate([self.pairs, pairs])
        self.sign = np.concatenate([self.sign, np.asarray(sign, np.float64).reshape(count)])
        self.kind = np.concatenate([self.kind, np.broadcast_to(np.asarray(kind, np.int64), (count,))])
        self.reference = np.concatenate([self.reference, reference])
        self.version += 1

    def keep(self, mask: np.ndarray) -> None:
        self.pairs, self.sign = self.pairs[mask], self.sign[mask]
        self.kind, self.reference = self.kind[mask], self.reference[mask]
        self.version += 1

    def copy(self) -> "Contacts":
        return Contacts(self.pairs.copy(), self.sign.copy(), self.kind.copy(), self.reference.copy(),
                        self.version)

    def touching_sphere(self) -> np.ndarray:
        """Fibres in contact with the sphere (in contact order)."""
        return self.pairs[self.pairs[:, 0] == SPHERE, 1]

    def sphere_cluster(self) -> np.ndarray:
        """Sorted fibres connected to the sphere through contacts (section 2.5), cached by version."""
        cached = getattr(self, "_cluster", None)
        if cached is not None and cached[0] == self.version:
            return cached[1]
        cluster = _connected_to_sphere(self.pairs)
        self._cluster = (self.version, cluster)
        return cluster


def _connected_to_sphere(pairs: np.ndarray) -> np.ndarray:
    """Sorted fibres joined to the sphere by a chain of contacts `pairs` (K, 2): a breadth-first
    search over the contact list, one sweep per link of the longest chain (a few hundred
    microseconds less than a sparse graph's connected components for the ~100 contacts of a
    cluster)."""
    empty = np.zeros(0, np.int64)
    if len(pairs) == 0:
        return empty
    if np.all(pairs[:, 0] == SPHERE):           # sphere contacts only: the touched fibres
        return np.unique(pairs[:, 1])
    nodes, inverse = np.unique(pairs, return_inverse=True)   # SPHERE (-1) sorts first
    if nodes[0] != SPHERE:
        return empty
    a, b = inverse.reshape(pairs.shape).T
    reached = np.zeros(len(nodes), bool)
    reached[0] = True
    while True:
        growing = reached[a] != reached[b]          # contacts with one body reached
        if not growing.any():
            break
        reached[a[growing]] = True
        reached[b[growing]] = True
    return nodes[1:][reached[1:]]


@dataclass
class State:
    """What changes: positions, orientations and the contact set."""
    time: float
    sphere_position: np.ndarray     # (3,) [L]
    centres: np.ndarray             # (N, 3) [L]
    directions: np.ndarray          # (N, 3) unit vectors
    contacts: Contacts
    links: object = None            # lubrication.Links of a lubricated monolayer (section 7.1), else None

    def copy(self) -> "State":
        return State(self.time, self.sphere_position.copy(), self.centres.copy(),
                     self.directions.copy(), self.contacts.copy(),
                     None if self.links is None else self.links.copy())


@dataclass
class Velocities:
    """Frozen velocities of a step: the sphere, and the fibres `moving` (sorted)."""
    sphere: np.ndarray                 # (3,) [U0]
    moving: np.ndarray                 # (m,) fibre indices
    fibre: np.ndarray                  # (m, 3) dx/dt [U0]
    spin: np.ndarray                   # (m, 3) dp/dt [U0/L]
    sphere_spin: np.ndarray | None = None   # (3,) the sphere's angular velocity [U0/L] (with friction)
    _lookup: dict = field(default_factory=dict, repr=False, compare=False)   # of()'s tables

    def of(self, fibres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(dx/dt, dp/dt) of the given fibres, zero for those not moving.

        By a table from fibre index to row of (fibre; 0) and (spin; 0), built at the first call
        over the largest index asked for: two gathers a call (the thousands of candidate pairs
        of a dense step were a binary search and masked copies each)."""
        fibres = np.asarray(fibres, np.int64)
        if len(self.moving) == 0 or len(fibres) == 0:
            return np.zeros((len(fibres), 3)), np.zeros((len(fibres), 3))
        table = self._lookup.get("slot")
        size = int(max(fibres.max(), self.moving[-1])) + 1
        if table is None or len(table) < size:
            table = np.full(size, len(self.moving), np.int64)   # the zero row
            table[self.moving] = np.arange(len(self.moving))
            self._lookup["slot"] = table
            if "rows" not in self._lookup:
                self._lookup["rows"] = (np.vstack([self.fibre, np.zeros((1, 3))]),
                                        np.vstack([self.spin, np.zeros((1, 3))]))
        slot = table[fibres] if fibres.min() >= 0 else np.where(fibres >= 0, table[np.maximum(fibres, 0)],
                                                                  len(self.moving))   # the sphere: 0
        velocity_rows, spin_rows = self._lookup["rows"]
        return take_rows(velocity_rows, slot), take_rows(spin_rows, slot)


@dataclass
class ContactView:
    """The contacts at the end of a step, for observers: K rows."""
    pairs: np.ndarray      # (K, 2) body a (SPHERE = -1 or a fibre), fibre b
    kinds: np.ndarray      # (K,) SPHERE_FIBRE, SIDE_SIDE, END_SIDE
    points: np.ndarray     # (K, 3) contact point on fibre b [L]
    normals: np.ndarray    # (K, 3) unit, from b to a
    forces: np.ndarray     # (K,) normal force of the step's solve, 0 for contacts made since [mu U0 L]
    friction: np.ndarray | None = None   # (K, 3) friction force on body a (with friction) [mu U0 L]
    sliding: np.ndarray | None = None    # (K,) bool: sliding, else sticking (with friction)


@dataclass
class StepReport:
    """What one step did, for observers (recorders, renderers, user callbacks).

    `contacts`, `cluster_now` and `touching` describe the state at the end of
    the step; they are computed on first use, and are valid while the
    observer's `step` call runs (the state moves on after it).
    """
    time: float                  # at the end of the step [L/U0]
    dt: float                    # [L/U0]
    cluster: np.ndarray          # fibres touching the sphere directly or through a cluster, during the step
    moving: np.ndarray           # fibres that moved in this step
    forces: np.ndarray           # normal forces of the contacts active during the step
    force_pairs: np.ndarray      # (K, 2) their pairs
    sphere_velocity: np.ndarray  # (3,) [U0]
    made_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))    # made in the step
    broken_pairs: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))  # broken in it
    transitions: dict = field(default_factory=dict)   # held-contact events of the step, by name
                                                      # (reached_end, crossed, left_side): counts
    friction: np.ndarray | None = None       # (K, 3) friction forces on body a of force_pairs (friction)
    sliding: np.ndarray | None = None        # (K,) bool: those contacts sliding, else sticking
    slip: np.ndarray | None = None           # (K, 3) their slip velocities (a relative to b) [U0]
    sphere_spin: np.ndarray | None = None    # (3,) the sphere's angular velocity [U0/L] (friction)
    speeds: np.ndarray | None = None         # (len(moving),) their centre speeds [U0]
    force_signs: np.ndarray | None = None    # (K,) signs of the force_pairs' contacts (tell apart two
                                             # END_SIDE contacts of one pair, in a monolayer)
    force_held: np.ndarray | None = None     # (K,) bool: of those, the ones a lubricating link holds
                                             # (bilateral: their force may pull), None without links
    link_forces: np.ndarray | None = None    # (J,) F_lambda of the step's lubricating links [mu U0 L]
    _geometry: object = None     # callable(rows) -> (gap, lam, normal, cross_norm) of the end state
    _state: object = None
    _cache: dict = field(default_factory=dict)

    def refreshed(self) -> "StepReport":
        """The same report with its end-of-step views recomputed from the state as it is now
        (for an observer's finish after a run that stopped within a step)."""
        return dataclasses.replace(self, _cache={})

    @property
    def contact_changes(self) -> int:
        """Contacts made or broken in the step (by force, sliding off an end, parallel)."""
        return len(self.made_pairs) + len(self.broken_pairs)

    @property
    def contacts(self) -> ContactView:
        if "contacts" not in self._cache:
            self._cache["contacts"] = contact_view(self._state, self._geometry, self.forces, self.force_pairs,
                                                   self.friction, self.sliding, self.force_signs)
        return self._cache["contacts"]

    @property
    def cluster_now(self) -> np.ndarray:
        """The sphere's cluster of the contact set at the end of the step (sorted)."""
        if "cluster" not in self._cache:
            self._cache["cluster"] = self._state.contacts.sphere_cluster()
        return self._cache["cluster"]

    @property
    def touching(self) -> np.ndarray:
        return self._state.contacts.touching_sphere()


def contact_changes(before: np.ndarray, after: np.ndarray, fibre_count: int):
    """(made, broken): the pairs of `after` not in `before`, and of `before` not in `after`."""
    keys_before, keys_after = pair_keys(before, fibre_count), pair_keys(after, fibre_count)
    return after[~members(keys_after, keys_before)], before[~members(keys_before, keys_after)]


def contact_view(state: "State", geometry, forces=None, force_pairs=None, friction=None,
                 sliding=None, force_signs=None) -> ContactView:
    """The ContactView of `state`: geometry(rows) gives each contact's lam and normal;
    forces (and, with friction, friction vectors and sliding flags) of the pairs in
    `force_pairs` (others 0 and sticking). Where a pair holds two contacts (the two ends
    of an overlap, END_SIDE in a monolayer) `force_signs` tells them apart."""
    contacts = state.contacts
    count = len(contacts)
    pairs = contacts.pairs.copy()
    frictional = friction is not None
    if count == 0:
        return ContactView(pairs, contacts.kind.copy(), np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0),
                           np.zeros((0, 3)) if frictional else None, np.zeros(0, bool) if frictional else None)
    _, lam, normal, _ = geometry(np.arange(count))
    fibre = pairs[:, 1]
    points = state.centres[fibre] + lam[:, 1:2] * state.directions[fibre]
    force = np.zeros(count)
    if force_pairs is not None and len(force_pairs):
        n = len(state.centres)
        known = pair_keys(force_pairs, n)
        keys = pair_keys(pairs, n)
        if force_signs is not None and len(np.unique(keys)) < len(keys):
            known = _contact_keys(known, force_pairs, force_signs)
            keys = _contact_keys(keys, pairs, contacts.sign)
        order = np.argsort(known)
        slot = np.minimum(np.searchsorted(known[order], keys), len(known) - 1)
        hit = known[order][slot] == keys
        force[hit] = np.asarray(forces, np.float64)[order][slot[hit]]
    if not frictional:
        return ContactView(pairs, contacts.kind.copy(), points, normal, np.maximum(force, 0.0))
    tangential, slides = np.zeros((count, 3)), np.zeros(count, bool)
    if force_pairs is not None and len(force_pairs):
        tangential[hit] = np.asarray(friction)[order][slot[hit]]
        slides[hit] = np.asarray(sliding)[order][slot[hit]]
    return ContactView(pairs, contacts.kind.copy(), points, normal, np.maximum(force, 0.0), tangential, slides)


def _contact_keys(keys: np.ndarray, pairs: np.ndarray, sign: np.ndarray) -> np.ndarray:
    """One integer per contact where a pair may hold two: the pair key, the order of the pair
    (which fibre's end) and the sign (which end)."""
    return keys * 4 + 2 * (pairs[:, 0] > pairs[:, 1]) + (np.asarray(sign) > 0)


def random_directions(count: int, orientation: str, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors, isotropic (uniform on the sphere) or all vertical."""
    if orientation == "vertical":
        directions = np.zeros((count, 3))
        directions[:, 2] = 1.0
        return directions
    vectors = rng.standard_normal((count, 3))
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    return vectors / np.maximum(norms, 1e-300)


def monolayer_placement(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(centres, directions) (N, 3) of a random monolayer: random sequential addition in the
    x-z rectangle of the column (tfibre.monolayer, periodic images), in the plane
    y = column.depth / 2. Raises SceneError naming the concentration where the placement
    stops short of it."""
    from .monolayer import random_sequential_addition

    c = scene.column
    try:
        flat_centres, flat_directions = random_sequential_addition(
            scene.fibres.concentration, c.width, c.height, np.random.default_rng(scene.scene.seed))
    except ValueError as error:
        raise SceneError(f"fibres.concentration = {scene.fibres.concentration!r}: {error}") from None
    count = len(flat_centres)
    centres = np.column_stack([flat_centres[:, 0], np.full(count, 0.5 * c.depth), flat_centres[:, 1]])
    directions = np.column_stack([flat_directions[:, 0], np.zeros(count), flat_directions[:, 1]])
    return centres, directions


def initial_state(scene: Scene) -> tuple[Model, State]:
    """Place fibres (random or from the configuration file) and the sphere.

    Random placement: fibre centres uniform in the column, count
    round(nL^3 * volume); orientation isotropic or vertical. The sphere starts
    at the centre of the cross-section, start_height [L] above the column top
    ("auto": START_HEIGHT_DEFAULT where the sphere there touches no fibre, else
    auto_start_height(sigma), clear of every fibre), unless the configuration
    file gives its position.
    Raises SceneError if the sphere's start intersects a fibre (naming the
    configuration file when the position is the file's).
    """
    size = np.array([scene.column.width, scene.column.depth, scene.column.height])
    auto = scene.sphere.start_height == "auto"
    start_height = START_HEIGHT_DEFAULT if auto else scene.sphere.start_height
    sphere_position = np.array([0.5 * size[0], 0.5 * size[1], size[2] + start_height])
    from_file = False
    if scene.fibres.configuration:
        centres, directions, sphere_start = load_configuration(scene.fibres.configuration, scene)
        if sphere_start is not None:
            sphere_position = np.asarray(sphere_start, np.float64)
            from_file = True
    elif scene.monolayer:
        centres, directions = monolayer_placement(scene)
    else:
        rng = np.random.default_rng(scene.scene.seed)
        count = scene.fibre_count
        centres = rng.uniform(0.0, 1.0, (count, 3)) * size
        directions = random_directions(count, scene.fibres.orientation, rng)
    model = Model.from_scene(scene, len(centres))
    if len(centres):
        gap, _, _ = sphere_fibre_geometry(sphere_position, model.sphere_diameter, centres, directions)
        if auto and not from_file and gap.min() <= 0.0:    # "auto": clear of every fibre instead
            sphere_position[2] = size[2] + auto_start_height(model.sphere_diameter)
            gap, _, _ = sphere_fibre_geometry(sphere_position, model.sphere_diameter, centres, directions)
        worst = int(np.argmin(gap))
        if gap[worst] <= 0.0:
            overlap = (f"intersects fibre {worst} (distance {gap[worst] + 0.5 * model.sphere_diameter:.4g} "
                       f"< sigma/2 = {0.5 * model.sphere_diameter:.4g})")
            if from_file:
                raise SceneError(
                    f"{scene.fibres.configuration}: sphere_position {np.round(sphere_position, 4).tolist()} "
                    f"{overlap} (valid: a position at least sigma/2 from every fibre)")
            raise SceneError(
                f"sphere.start_height = {scene.sphere.start_height!r}: the sphere's start at "
                f"{np.round(sphere_position, 4).tolist()} {overlap}; raise sphere.start_height "
                f"(or leave it \"auto\") or move the fibre"
            )
    links = None
    if scene.monolayer and scene.physics.lubrication_gap_value > 0.0:
        from .lubrication import Links
        links = Links()
    state = State(0.0, sphere_position, np.ascontiguousarray(centres, np.float64),
                  np.ascontiguousarray(directions, np.float64), Contacts(), links)
    return model, state
