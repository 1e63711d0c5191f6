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

With friction (report.friction set) also: the largest |T| / (chi N) (at most 1,
(6.3)), the smallest frictional dissipation -T.v_slip of a sliding contact (>= 0),
the largest misalignment 1 + T.v_slip / (|T| |v_slip|) of a sliding contact (0: the
friction opposes the slip exactly, (6.4)), and the largest slip speed of a sticking
contact (0 to the frictional solve's tolerance, (6.2)).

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
        self.max_friction_ratio = 0.0            # |T| / (chi N)
        self.min_friction_dissipation = math.inf  # -T.v_slip per sliding contact [mu U0^2 L]
        self.max_sticking_slip = 0.0             # |v_slip| of a sticking contact [U0]
        self.max_misalignment = 0.0              # 1 + cos(angle between T and v_slip), sliding
        self.sliding = 0                         # sliding contacts seen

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
        if report.friction is not None and len(forces):
            physics = model.scene.physics
            with_sphere = np.asarray(report.force_pairs)[:, 0] == -1
            self._friction(np.where(with_sphere, physics.sphere_contact_friction, physics.friction), forces, report)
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

    def _friction(self, chi, forces, report):
        size = np.linalg.norm(report.friction, axis=1)
        pressed = forces > 0
        bound = chi * forces                    # chi N; a contact with none must carry no friction
        if np.any(size[bound <= 0] > 0):
            self.max_friction_ratio = math.inf
        rough = bound > 0
        if np.any(rough):
            self.max_friction_ratio = max(self.max_friction_ratio, float(np.max(size[rough] / bound[rough])))
        power = -np.einsum("ij,ij->i", report.friction, report.slip)
        speed = np.linalg.norm(report.slip, axis=1)
        sticking = pressed & ~report.sliding
        if np.any(report.sliding):
            self.min_friction_dissipation = min(self.min_friction_dissipation, float(power[report.sliding].min()))
        if np.any(sticking):
            self.max_sticking_slip = max(self.max_sticking_slip, float(speed[sticking].max()))
        slides = report.sliding & (size > 0)
        slides &= speed > 0
        if np.any(slides):
            self.sliding += int(np.count_nonzero(slides))
            cosine = np.einsum("ij,ij->i", report.friction[slides], report.slip[slides]) / (size[slides] * speed[slides])
            self.max_misalignment = max(self.max_misalignment, float(np.max(1.0 + cosine)))

    def finish(self, model, state, summary):
        pass
