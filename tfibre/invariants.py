"""An observer that checks the invariants of every step by brute force (for tests and demos).

After every step: the smallest sphere-fibre gap (distance - sigma/2 >= 0
expected), crossings (a pair of fibres, one of them moved in the step, whose
lines met inside both fibres before and after the step with the triple
product (x_a - x_b).(p_a ^ p_b) of opposite signs: one passed through the
other), negative normal forces, the sphere's largest rise in a step and its
largest upward velocity (frictionless contacts without hydrodynamics dissipate,
so the sphere never moves up but by drift correction), and NaN. It uses only
the closed-form geometry (contacts.line_parameters, sphere_fibre_geometry),
not the engine's event detection, and looks at every pair within 1 L of a
moved fibre (cost: moved fibres x all fibres per step).

Pairs within 1e-6 rad of parallel never count as crossing (their triple
product is round-off and their closest points are not defined), nor do lines
meeting within 1e-6 L of an end (an end resting on a side swings past the
other line there without passing through the fibre).
"""

from __future__ import annotations

import math

import numpy as np

from .contacts import line_parameters, sphere_fibre_geometry

PARALLEL_ANGLE = 1e-6   # [rad]
END_MARGIN = 1e-6       # [L]


class InvariantChecker:
    """Observer: counts and extremes of the invariants over a run (see the module docstring)."""

    def __init__(self):
        self.steps = 0
        self.forces = 0                  # positive normal forces seen
        self.negative_forces = 0
        self.min_gap = math.inf          # [L]
        self.max_rise = 0.0              # [L]
        self.max_upward_speed = -math.inf  # [U0]
        self.crossings = 0
        self.nan = False
        self.previous = None

    def start(self, model, state):
        self.previous = state.copy()

    @staticmethod
    def _inside_signs(state, a, b):
        """(lines meet inside both fibres, sign of the triple product) of the pairs a, b."""
        la, lb = line_parameters(state.centres[a], state.directions[a], state.centres[b], state.directions[b])
        cross = np.cross(state.directions[a], state.directions[b])
        reach = 0.5 - END_MARGIN
        inside = (np.abs(la) <= reach) & (np.abs(lb) <= reach) & (np.linalg.norm(cross, axis=1) > PARALLEL_ANGLE)
        return inside, np.sign(np.einsum("ij,ij->i", state.centres[a] - state.centres[b], cross))

    def step(self, model, state, report):
        self.steps += 1
        if len(state.centres):
            gap, _, _ = sphere_fibre_geometry(state.sphere_position, model.sphere_diameter,
                                              state.centres, state.directions)
            self.min_gap = min(self.min_gap, float(gap.min()))
        forces = np.asarray(report.forces)
        self.forces += int(np.count_nonzero(forces > 0))
        self.negative_forces += int(np.count_nonzero(forces < 0))
        self.max_upward_speed = max(self.max_upward_speed, float(report.sphere_velocity[2]))
        self.max_rise = max(self.max_rise, float(state.sphere_position[2] - self.previous.sphere_position[2]))
        self.nan |= not (np.all(np.isfinite(state.centres)) and np.all(np.isfinite(state.sphere_position)))
        moved = np.flatnonzero(np.any(state.centres != self.previous.centres, axis=1))
        if moved.size:
            near = np.linalg.norm(state.centres[moved][:, None] - state.centres[None], axis=2) < 1.0
            ia, ib = np.nonzero(near)
            a, b = moved[ia], ib
            keep = a != b
            inside_now, sign_now = self._inside_signs(state, a[keep], b[keep])
            inside_before, sign_before = self._inside_signs(self.previous, a[keep], b[keep])
            self.crossings += int(np.count_nonzero(inside_now & inside_before & (sign_now != sign_before)))
        self.previous = state.copy()

    def finish(self, model, state, summary):
        pass
