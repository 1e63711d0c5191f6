"""The time-invariant Model and the time-varying State of a simulation.

Coordinates: the column spans x in [0, width], y in [0, depth], z in
[0, height] (L = 1); gravity is -z; the sphere starts above the top.
One State type serves every scene: what differs between scenes (pinned
fibres, later hydrodynamics or a monolayer) lives in the Model.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from . import mobility
from .contacts import sphere_fibre_geometry
from .scene import Scene, SceneError, load_configuration

SPHERE = -1  # body index of the sphere in contact pairs


@dataclass(frozen=True)
class Model:
    """What does not change during a run (all lengths in L, times in L/U0)."""
    scene: Scene
    fibre_count: int
    sphere_diameter: float
    aspect_ratio: float
    pinned: bool
    column_size: np.ndarray          # (3,) width, depth, height
    translational_mobility: float    # log(2r)/(4 pi), eq. (2.2)
    rotational_mobility: float       # 3 log(2r)/pi, eq. (2.3)
    sphere_mobility: float           # 1/(3 pi sigma)
    sphere_weight: float             # |W| = 3 pi sigma

    @classmethod
    def from_scene(cls, scene: Scene, fibre_count: int) -> "Model":
        return cls(
            scene=scene,
            fibre_count=fibre_count,
            sphere_diameter=scene.sphere.diameter,
            aspect_ratio=scene.fibres.aspect_ratio,
            pinned=scene.fibres.pinned,
            column_size=np.array([scene.column.width, scene.column.depth, scene.column.height]),
            translational_mobility=mobility.fibre_translational_mobility(scene.fibres.aspect_ratio),
            rotational_mobility=mobility.fibre_rotational_mobility(scene.fibres.aspect_ratio),
            sphere_mobility=mobility.sphere_mobility(scene.sphere.diameter),
            sphere_weight=mobility.sphere_weight(scene.sphere.diameter),
        )

    @property
    def free_fall_velocity(self) -> np.ndarray:
        """W/(3 pi sigma) = (0, 0, -1): the isolated sphere's velocity [U0]."""
        return np.array([0.0, 0.0, -self.sphere_weight * self.sphere_mobility])


SPHERE_FIBRE, SIDE_SIDE, END_SIDE = 0, 1, 2   # contact kinds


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

    def keep(self, mask: np.ndarray) -> None:
        self.pairs, self.sign = self.pairs[mask], self.sign[mask]
        self.kind, self.reference = self.kind[mask], self.reference[mask]

    def copy(self) -> "Contacts":
        return Contacts(self.pairs.copy(), self.sign.copy(), self.kind.copy(), self.reference.copy())

    @property
    def sphere_contacts(self) -> np.ndarray:
        return self.pairs[:, 0] == SPHERE


@dataclass
class State:
    """What changes: positions, orientations and the contact set."""
    time: float
    sphere_position: np.ndarray     # (3,) [L]
    centres: np.ndarray             # (N, 3) [L]
    directions: np.ndarray          # (N, 3) unit vectors
    contacts: Contacts

    def copy(self) -> "State":
        return State(self.time, self.sphere_position.copy(), self.centres.copy(),
                     self.directions.copy(), self.contacts.copy())


def random_directions(count: int, orientation: str, rng: np.random.Generator) -> np.ndarray:
    """Unit vectors, isotropic (uniform on the sphere) or all vertical."""
    if orientation == "vertical":
        directions = np.zeros((count, 3))
        directions[:, 2] = 1.0
        return directions
    vectors = rng.standard_normal((count, 3))
    norms = np.linalg.norm(vectors, axis=1, keepdims=True)
    return vectors / np.maximum(norms, 1e-300)


def initial_state(scene: Scene) -> tuple[Model, State]:
    """Place fibres (random or from the configuration file) and the sphere.

    Random placement: fibre centres uniform in the column, count
    round(nL^3 * volume); orientation isotropic or vertical. The sphere starts
    at the centre of the cross-section, start_height above the column top,
    unless the configuration file gives its position.
    Raises SceneError if the sphere's start intersects a fibre.
    """
    size = np.array([scene.column.width, scene.column.depth, scene.column.height])
    sphere_position = np.array([0.5 * size[0], 0.5 * size[1], size[2] + scene.sphere.start_height])
    if scene.fibres.configuration:
        centres, directions, sphere_start = load_configuration(scene.fibres.configuration, scene)
        if sphere_start is not None:
            sphere_position = np.asarray(sphere_start, np.float64)
    else:
        rng = np.random.default_rng(scene.scene.seed)
        count = scene.fibre_count
        centres = rng.uniform(0.0, 1.0, (count, 3)) * size
        directions = random_directions(count, scene.fibres.orientation, rng)
    model = Model.from_scene(scene, len(centres))
    if len(centres):
        gap, _, _ = sphere_fibre_geometry(sphere_position, model.sphere_diameter, centres, directions)
        worst = int(np.argmin(gap))
        if gap[worst] <= 0.0:
            raise SceneError(
                f"sphere.start_height = {scene.sphere.start_height!r}: the sphere's start at "
                f"{np.round(sphere_position, 4).tolist()} intersects fibre {worst} "
                f"(distance {gap[worst] + 0.5 * model.sphere_diameter:.4g} < sigma/2 = "
                f"{0.5 * model.sphere_diameter:.4g}); raise sphere.start_height or move the fibre"
            )
    state = State(0.0, sphere_position, np.ascontiguousarray(centres, np.float64),
                  np.ascontiguousarray(directions, np.float64), Contacts())
    return model, state
