"""Confinement: how positions and orientations advance, and the drift projection.

A confinement owns the update of the configuration from a generalized
displacement (the step's velocities times dt, or the projection's shift) and
which contact kinds can form first: `Free3D` now; a plane for the monolayer
(section 7) restricts the same update and detects end-side first contacts.
"""

from __future__ import annotations

import numpy as np

from .constraints import assemble, contact_geometry, rows_on
from .solver import single_threaded_blas, solve_lcp
from .state import SIDE_SIDE, SPHERE, SPHERE_FIBRE, pair_keys


class Free3D:
    """Free motion in three dimensions: x += dx, p = (p + dp)/|p + dp| (2.12).

    First contacts: sphere-fibre, and fibre side-side by the triple product
    (an end meets a side first only on a set of measure zero in 3-D)."""
    plane_normal = None
    first_contact_kinds = (SPHERE_FIBRE, SIDE_SIDE)

    def displace(self, state, fibres: np.ndarray, sphere: np.ndarray, centres: np.ndarray,
                 directions: np.ndarray) -> None:
        """Move the sphere by `sphere` (3,), fibres by `centres` (m, 3) and turn their
        directions by `directions` (m, 3), renormalized."""
        state.sphere_position = state.sphere_position + sphere
        if len(fibres):
            state.centres[fibres] += centres
            p = state.directions[fibres] + directions
            state.directions[fibres] = p / np.linalg.norm(p, axis=1, keepdims=True)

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
        """
        with single_threaded_blas(len(state.contacts)):
            eps = numerics.gap_tolerance
            largest = 0.0
            moved = np.zeros(0, np.int64)
            for _ in range(numerics.projection_sweeps):
                rows = rows_on(state, movers)
                if rows.size == 0:
                    break
                gap, _, _, _ = contact_geometry(model, state, rows)
                held = None if hold is None else np.isin(pair_keys(state.contacts.pairs[rows],
                                                                   model.fibre_count), hold)
                if np.min(gap) >= 0.5 * eps and (held is None or not np.any(gap[held] > 1.5 * eps)):
                    break
                touched = state.contacts.pairs[rows].ravel()
                bodies = mobility.coupled(movers, touched[touched >= 0])
                system = assemble(model, state, rows, bodies, mobility)
                result = solve_lcp(system.delassus, system.gap - eps, tolerance=numerics.lcp_tolerance,
                                   regularization=numerics.lcp_regularization, bilateral=held)
                shift = system.mobility_jt @ result.force
                largest = max(largest, float(np.max(np.abs(shift))))
                blocks = shift[3:].reshape(len(bodies), 2, 3)
                self.displace(state, bodies, shift[0:3], blocks[:, 0], blocks[:, 1])
                moved = np.union1d(moved, bodies[np.any(blocks != 0.0, axis=(1, 2))])
                if np.any(shift[0:3] != 0.0):
                    moved = np.union1d(moved, [SPHERE])
            return largest, moved


def for_scene(scene) -> Free3D:
    """The confinement a scene asks for (a plane for scene.kind = "monolayer", later)."""
    return Free3D()
