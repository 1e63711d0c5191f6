"""Single-body mobilities: slender-body fibres (eqs 2.2-2.3) and the Stokes sphere.

Units: lengths in fibre lengths L (L = 1), forces divided by the viscosity mu,
so a mobility has units of 1/L (translation) or 1/L^3 (rotation of the unit
direction vector p per unit moment lambda * N).

A fibre at centre x with unit direction p, acted on by point forces N_k at
x + lambda_k p, moves with (no imposed flow, u = 0):

    dx/dt = log(2r) / (4 pi L)     (I + p p) . sum_k N_k                  (2.2)
    dp/dt = 3 log(2r) / (pi L^3)   (I - p p) . sum_k lambda_k N_k         (2.3)

Both follow from the slender-body force balance (2.7) with the linear force
density (2.8); tests/test_mobility.py checks them against that integral.
A sphere of diameter sigma moves at F / (3 pi sigma) (Stokes).
"""

from __future__ import annotations

import math

import numpy as np


def fibre_translational_mobility(aspect_ratio: float) -> float:
    """Coefficient log(2r)/(4 pi) of (I + p p) in eq. (2.2), for L = 1 [1/L]."""
    return math.log(2.0 * aspect_ratio) / (4.0 * math.pi)


def fibre_rotational_mobility(aspect_ratio: float) -> float:
    """Coefficient 3 log(2r)/pi of (I - p p) in eq. (2.3), for L = 1 [1/L^3]."""
    return 3.0 * math.log(2.0 * aspect_ratio) / math.pi


def sphere_mobility(sphere_diameter: float) -> float:
    """Stokes mobility 1/(3 pi sigma) of a sphere of diameter sigma [1/L]."""
    return 1.0 / (3.0 * math.pi * sphere_diameter)


def sphere_rotational_mobility(sphere_diameter: float) -> float:
    """Stokes rotational mobility 1/(8 pi a^3) = 1/(pi sigma^3) of a sphere of diameter sigma [1/L^3]."""
    return 1.0 / (math.pi * sphere_diameter**3)


def sphere_weight(sphere_diameter: float) -> float:
    """|W| = 3 pi sigma, so that an isolated sphere falls at U0 = 1."""
    return 3.0 * math.pi * sphere_diameter


def fibre_velocity(
    direction: np.ndarray,
    force: np.ndarray,
    moment: np.ndarray,
    aspect_ratio: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Velocities (dx/dt, dp/dt) of fibres from net force and first moment.

    direction: (..., 3) unit p; force: (..., 3) sum_k N_k; moment: (..., 3)
    sum_k lambda_k N_k. Returns arrays of the same shape (eqs 2.2, 2.3).
    """
    p = np.asarray(direction, dtype=np.float64)
    f = np.asarray(force, dtype=np.float64)
    m = np.asarray(moment, dtype=np.float64)
    f_par = np.sum(p * f, axis=-1, keepdims=True) * p
    m_par = np.sum(p * m, axis=-1, keepdims=True) * p
    velocity = fibre_translational_mobility(aspect_ratio) * (f + f_par)
    spin = fibre_rotational_mobility(aspect_ratio) * (m - m_par)
    return velocity, spin


# ---------------------------------------------------------------- the mobility interface
#
# A mobility answers, for a configuration (State) and the bodies that may move:
#   movers(state, cluster)        which fibres may move in this step (sorted indices);
#   coupled(movers, touched)      the movers whose velocities depend on contact forces;
#   free_velocity(state, bodies)  the generalized velocity (3 + 6 m,) with no contact force
#                                 (the sphere's weight; later the disturbance flow);
#   apply(state, bodies, F)       M F for generalized forces F (3 + 6 m, k), as a linear
#                                 operator (matrix-free: M is never formed);
#   takes_sparse (optional)       True: apply also takes F as scipy.sparse (J^T of a large
#                                 contact system) and returns M F sparse;
#   apply_operator (optional)     M F as an operator (shape, `@ f`, left_product(J), toarray())
#                                 where M F in full costs more than the solve's products with it
#                                 (hydro.HydrodynamicColumns); constraints.assemble takes it;
#   takes_blocks (optional)       True: M is block-diagonal, with a scalar `sphere` and
#                                 apply_blocks(state, bodies, slot, blocks) for fibre blocks
#                                 (constraints.ContactBlocks: large contact systems).
# Generalized coordinates: the sphere's velocity (3), then per fibre of `bodies` its centre
# velocity dx/dt (3) and dp/dt (3); a generalized force is then (F_sphere, sum N, sum lambda N).
# The contact solve (solver.solve_contacts) sees only this interface and the Jacobians.


class IsolatedBodies:
    """Slender-body mobilities of isolated bodies (2.1)-(2.3), no hydrodynamic interactions.

    With `rule = "cluster"` only the fibres connected to the sphere through
    contacts move (section 2.5: the others feel no force); `"all"` declares
    every fibre movable (a benchmark option: the extra fibres carry no force
    and do not move). A pinned bed (`pinned`) lets no fibre move.
    """

    takes_sparse = True     # apply takes a scipy.sparse J^T (constraints.assemble) and reads its entries
    takes_blocks = True     # apply_blocks gives M J^T block by block (constraints.ContactBlocks)

    def __init__(self, aspect_ratio: float, sphere_diameter: float, fibre_count: int,
                 pinned: bool = False, rule: str = "cluster"):
        self.translational = fibre_translational_mobility(aspect_ratio)
        self.rotational = fibre_rotational_mobility(aspect_ratio)
        self.sphere = sphere_mobility(sphere_diameter)
        self.sphere_rotational = sphere_rotational_mobility(sphere_diameter)   # omega per torque
        self.weight = sphere_weight(sphere_diameter)
        self.fibre_count = fibre_count
        self.aspect_ratio = aspect_ratio
        self.pinned = pinned
        self.rule = rule
        self._all = np.arange(fibre_count, dtype=np.int64)

    @property
    def projection(self) -> "IsolatedBodies":
        """The mobility of the drift projection: this one."""
        return self

    def movers(self, state, cluster: np.ndarray) -> np.ndarray:
        """Fibres free to move: the sphere's cluster, all fibres, or none (pinned)."""
        if self.pinned:
            return self._all[:0]
        return self._all if self.rule == "all" else cluster

    def coupled(self, movers: np.ndarray, touched: np.ndarray) -> np.ndarray:
        """Movers whose velocities contact forces change: with M block-diagonal, the touched ones."""
        if self.rule == "cluster":
            return movers                   # every fibre of the cluster is touched
        return np.intersect1d(movers, touched)

    def free_velocity(self, state, bodies: np.ndarray) -> np.ndarray:
        """(3 + 6 m,) the sphere falling at W/(3 pi sigma) = (0, 0, -1) U0; fibres at rest."""
        velocity = np.zeros(3 + 6 * len(bodies))
        velocity[2] = -self.weight * self.sphere
        return velocity

    def apply(self, state, bodies: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """M F for generalized forces F (3 + 6 m, k): sphere F/(3 pi sigma); fibres (2.2), (2.3).

        For F = J^T (its transpose C-ordered, as the contact solves pass it) only the
        (column, fibre) blocks that hold a bit other than +0 are computed (a contact's
        column touches at most two fibres: with 220 fibres in the cluster, 1/100 of the
        blocks); the others give +0 exactly, as the formula does, and the rest bit for
        bit the same as the dense evaluation (_dense_fibre_blocks), which other F take.
        A scipy.sparse F (J^T of a large contact system, constraints.assemble) gives the
        same numbers, its blocks read from its stored entries instead of a scan of F."""
        if hasattr(forces, "tocsr"):
            return self._apply_sparse(state, bodies, forces.T.tocsr())
        rows = forces.T                                       # (k, 3 + 6 m)
        count = rows.shape[0]
        out = np.zeros(forces.shape)
        out[0:3] = self.sphere * rows[:, 0:3].T
        if len(bodies) and not rows.flags.c_contiguous:       # NumPy's einsum sums another way here
            out[3:] = self._dense_fibre_blocks(state, bodies, rows)
        elif len(bodies):
            fibre_part = rows[:, 3:]
            present = np.any(fibre_part.view(np.int64).reshape(count, len(bodies), 6) != 0, axis=2)
            column, slot = np.nonzero(present)                # (P,): force column k, fibre slot s
            blocks = fibre_part.reshape(count, len(bodies), 2, 3)[column, slot]   # (P, 2, 3)
            vx, vp = self._block_velocities(state, bodies, slot, blocks.reshape(-1, 6))
            first = 3 + 6 * slot[:, None] + np.arange(3)      # (P, 3) rows of dx/dt; dp/dt 3 below
            out[first, column[:, None]] = vx
            out[first + 3, column[:, None]] = vp
        return out

    def apply_blocks(self, state, bodies: np.ndarray, slot: np.ndarray, blocks: np.ndarray) -> np.ndarray:
        """(P, 6) (dx/dt, dp/dt) of fibres `slot` (into bodies) under generalized forces `blocks`
        (P, 6, C-ordered), each alone: M F of a block-diagonal M, block by block (the same
        numbers as apply's blocks)."""
        vx, vp = self._block_velocities(state, bodies, slot, blocks)
        return np.concatenate([vx, vp], axis=1)

    def _block_velocities(self, state, bodies, slot, blocks) -> tuple:
        """(dx/dt, dp/dt) (P, 3) each of fibres `slot` (into bodies) under the generalized
        forces `blocks` (P, 6): (sum N, sum lambda N), by (2.2), (2.3)."""
        p = state.directions[bodies[slot]]                    # (P, 3)
        jx, jp = blocks[:, 0:3], blocks[:, 3:6]
        vx = self.translational * (jx + np.einsum("ij,ij->i", jx, p)[:, None] * p)
        vp = self.rotational * (jp - np.einsum("ij,ij->i", jp, p)[:, None] * p)
        bundled = self._bundle_factors(state, bodies)
        if bundled is not None:            # lubricated bundles (section 7.1): compound mobilities
            vx = vx * bundled[0][slot][:, None]
            vp = vp * bundled[1][slot][:, None]
        return vx, vp

    def _apply_sparse(self, state, bodies: np.ndarray, rows):
        """apply for F^T = `rows` (k, 3 + 6 m), a scipy.sparse CSR matrix: M F as a CSR
        matrix of the (column, fibre) blocks with a stored entry other than +0 (those the
        dense scan finds: the same numbers)."""
        from .constraints import csr

        count, size = rows.shape
        column = np.repeat(np.arange(count), np.diff(rows.indptr))
        place, value = rows.indices.astype(np.int64), rows.data
        held = value.view(np.int64) != 0
        column, place, value = column[held], place[held], value[held]
        on_sphere = place < 3
        out_row, out_column = [place[on_sphere]], [column[on_sphere]]
        out_value = [self.sphere * value[on_sphere]]
        column, place, value = column[~on_sphere], place[~on_sphere] - 3, value[~on_sphere]
        if len(bodies) and place.size:
            keys, block = np.unique(column * len(bodies) + place // 6, return_inverse=True)
            blocks = np.zeros((keys.size, 6))
            blocks[block, place % 6] = value
            column, slot = keys // len(bodies), keys % len(bodies)
            vx, vp = self._block_velocities(state, bodies, slot, blocks)
            out_row.append((3 + 6 * slot[:, None] + np.arange(6)).ravel())
            out_column.append(np.repeat(column, 6))
            out_value.append(np.concatenate([vx, vp], axis=1).ravel())
        return csr(np.concatenate(out_row), np.concatenate(out_column), np.concatenate(out_value), (size, count))

    def _bundle_factors(self, state, bodies: np.ndarray):
        """(translational, rotational) (m,) mobility factors of `bodies` in lubricated bundles
        (lubrication.mobility_factors; 1 for the others), or None where no fibre is bundled."""
        if getattr(state, "links", None) is None or len(state.links) == 0:
            return None
        from .lubrication import mobility_factors

        fibres, translational, rotational = mobility_factors(state, self.aspect_ratio)
        where = np.searchsorted(fibres, bodies)
        where = np.minimum(where, len(fibres) - 1)
        held = fibres[where] == bodies
        if not np.any(held):
            return None
        factor_t, factor_r = np.ones(len(bodies)), np.ones(len(bodies))
        factor_t[held], factor_r[held] = translational[where[held]], rotational[where[held]]
        return factor_t, factor_r

    def _dense_fibre_blocks(self, state, bodies: np.ndarray, rows: np.ndarray) -> np.ndarray:
        """The fibre rows (6 m, k) of M F from rows = F^T (k, 3 + 6 m), every block alike."""
        count = rows.shape[0]
        p = state.directions[bodies]                          # (m, 3)
        blocks = rows[:, 3:].reshape(count, len(bodies), 2, 3)
        jx, jp = blocks[:, :, 0, :], blocks[:, :, 1, :]
        vx = self.translational * (jx + np.einsum("kmi,mi->km", jx, p)[..., None] * p)
        vp = self.rotational * (jp - np.einsum("kmi,mi->km", jp, p)[..., None] * p)
        bundled = self._bundle_factors(state, bodies)
        if bundled is not None:
            vx, vp = vx * bundled[0][None, :, None], vp * bundled[1][None, :, None]
        return np.stack([vx, vp], axis=2).reshape(count, -1).T


def for_scene(scene, fibre_count: int):
    """The mobility a scene asks for: hydro.Hydrodynamic with physics.hydrodynamics, else
    isolated bodies."""
    if scene.physics.hydrodynamics:
        from .hydro import Hydrodynamic
        n = scene.numerics
        return Hydrodynamic(scene.fibres.aspect_ratio, scene.sphere.diameter, fibre_count,
                            intervals=(n.hydro_intervals_near, n.hydro_intervals_far),
                            near_distance=n.hydro_near_distance, outer=n.hydro_outer,
                            refresh=n.hydro_refresh, tolerance=n.hydro_tolerance,
                            far_distance=n.hydro_far_distance, refresh_bands=n.hydro_refresh_bands,
                            threads=n.hydro_blas_threads)
    return IsolatedBodies(scene.fibres.aspect_ratio, scene.sphere.diameter, fibre_count,
                          pinned=scene.fibres.pinned, rule=scene.numerics.moving_fibres)
