"""The event loop (sections 2.1, 2.2, 2.5): one realization, its counters, trajectory and observers.

Each step:
  1. velocities: the contact forces and the velocities they give
     (solver.solve_contacts: the mobility's free velocities and operator,
     the constraint types' Jacobians, the LCP; zero-force separating and
     parallel contacts break);
  2. the step: the maximum step, capped while the sphere slides round a fibre
     (numerics.contact_turn), cut to the earliest contact event
     (events.find_events: new contacts of broad-phase candidates, changes of
     held contacts) or to the sphere reaching the bottom;
  3. advance with frozen velocities (the confinement), update the contacts
     (events.apply_events), project held contacts back to a gap of
     numerics.gap_tolerance (the confinement's drift projection; a fibre the
     projection pushes the sphere onto becomes a contact and is projected
     too), refresh what held contacts carry, rebin the broad phase if needed;
  4. report the step (state.StepReport) to the observers.

Which fibres move, and how, is the mobility's business (mobility.py: without
hydrodynamics only the sphere's cluster moves); contact kinds are
constraint types (constraints.py). The Simulation runs the loop and nothing else.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time as wallclock
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from . import confinement as confinements
from . import lubrication as lubrications
from . import mobility as mobilities
from .broadphase import BroadPhase
from .constraints import contact_geometry
from .contacts import lengths
from .events import (ContactEvents, apply_events, find_events, refresh_held,
                     sliding_step_limit, touched_by_projection)
from .observables import measurement_window, summarize
from .scene import Scene
from .solver import LCPError, solve_contacts
from .state import SPHERE, Model, State, StepReport, contact_changes, initial_state, members, pair_keys

class Observer(Protocol):
    def start(self, model: Model, state: State) -> None: ...
    def step(self, model: Model, state: State, report: StepReport) -> None: ...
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
    # friction (not contact events: outside `total` and the summary's "events")
    friction_solves: int = 0          # frictional contact solves
    friction_iterations_max: int = 0  # most Newton iterations of one solve
    friction_fallbacks: int = 0       # solves that needed the Gauss-Seidel fallback
    friction_proximal: int = 0        # solves that the proximal point fallback found
    friction_residual_max: float = 0.0  # largest residual accepted (rates / max(|q|, 1))
    stick_to_slip: int = 0            # held contacts that went from sticking to sliding
    slip_to_stick: int = 0            # and back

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

    def friction_dict(self) -> dict:
        return {"solves": self.friction_solves, "newton_iterations_max": self.friction_iterations_max,
                "gauss_seidel_fallbacks": self.friction_fallbacks, "proximal_fallbacks": self.friction_proximal,
                "residual_max": self.friction_residual_max,
                "stick_to_slip": self.stick_to_slip, "slip_to_stick": self.slip_to_stick}


@dataclass
class Trajectory:
    """Piecewise-linear sphere path: positions at step ends, and during each step the size of
    the sphere's cluster and the number of fibres touching the sphere."""
    times: list = field(default_factory=list)
    positions: list = field(default_factory=list)
    cluster_sizes: list = field(default_factory=list)   # during the step ending at times[i]
    touching: list = field(default_factory=list)        # the same, fibres touching the sphere

    def append(self, time: float, position: np.ndarray, cluster_size: int, touching: int = 0) -> None:
        self.times.append(time)
        self.positions.append(position.copy())
        self.cluster_sizes.append(cluster_size)
        self.touching.append(touching)

    def arrays(self):
        """(times, positions (T, 3), cluster sizes, touching counts)."""
        return (np.asarray(self.times), np.asarray(self.positions).reshape(-1, 3),
                np.asarray(self.cluster_sizes), np.asarray(self.touching))


def _with_start_positions(known: tuple, more: tuple) -> tuple:
    """(fibres, centres, directions) of two such sets (fibres sorted, with the positions each
    had then) united, sorted; a fibre in both keeps its position in `known` (the earlier)."""
    fibres, centres, directions = known
    new = ~members(more[0], fibres)
    if not np.any(new):
        return known
    every = np.concatenate([fibres, more[0][new]])
    order = np.argsort(every, kind="stable")
    return (every[order], np.concatenate([centres, more[1][new]])[order],
            np.concatenate([directions, more[2][new]])[order])


def _remakes_broken(events, before: np.ndarray, after_solve: np.ndarray, fibre_count: int) -> bool:
    """True if a contact the step makes is one the step's solve broke (in `before`, not in
    `after_solve`: contact pairs at the step's start and after its solve)."""
    if not events.made:
        return False
    broken = np.setdiff1d(pair_keys(before, fibre_count), pair_keys(after_solve, fibre_count))
    if broken.size == 0:
        return False
    made = pair_keys(np.array([contact.pair for contact in events.made]), fibre_count)
    return bool(members(made, broken).any())


class Simulation:
    """One realization: the event loop, its counters, trajectory and observers.

    >>> from tfibre.scene import load_scene
    >>> summary = Simulation(load_scene("default", ["column.height=20"])).run()
    >>> summary["status"], summary["steps"]
    ('completed', 853)
    """

    def __init__(self, scene: Scene, observers: tuple = (), progress: bool = False):
        self.scene = scene
        self.model, self.state = initial_state(scene)
        self.mobility = mobilities.for_scene(scene, self.model.fibre_count)
        self.confinement = confinements.for_scene(scene)
        self.lubrication = lubrications.for_scene(scene)     # None but in a lubricated monolayer
        self.broadphase = BroadPhase(self.state.centres, self.model.column_size)
        self.observers = list(observers)
        self.progress = progress
        self.counters = Counters()
        self.trajectory = Trajectory()
        self.steps = 0
        self.status = "not started"
        self.message = ""
        self.max_projection = 0.0           # largest drift corrected [L]
        self.max_sphere_rise = 0.0          # largest upward sphere displacement in one step [L]
        self.pivots = 0                     # LCP pivots of the velocity solves
        self._warm_start = None
        self._sliding = (np.zeros(0, np.int64), np.zeros(0, bool))   # friction: last step's pressed contacts
        # the run loop's own bookkeeping (state of the Simulation, so that a checkpoint holds it)
        self.wall_seconds_before = 0.0      # wall time of the runs this one continues [s]
        self._progress = (0.0, 0.0)         # (time, height) of the last stall_distance of fall
        self._zero_steps = 0                # consecutive steps shorter than numerics.zero_step
        self.checkpoint = None              # a checkpoint.Checkpointer, or None
        self.stop_request = None            # a signal number: stop cleanly after this step
        if scene.monolayer:                 # the placement's 2-D nematic order (section 7.2)
            from .monolayer import nematic_order_2d
            self.initial_nematic_order = (float(nematic_order_2d(self.state.directions[:, [0, 2]]))
                                          if self.model.fibre_count else None)

    @property
    def rebins(self) -> int:
        """Grid rebinnings after fibres moved beyond the broad phase's skin."""
        return self.broadphase.rebins

    def step(self) -> StepReport:
        """One step of the loop (see the module docstring); returns its report."""
        model, state, numerics = self.model, self.state, self.scene.numerics
        before, version = state.contacts.pairs.copy(), state.contacts.version
        lubrication = self.lubrication
        if lubrication is not None:
            lubrication.before_step(model, state)
        solve = solve_contacts(model, state, self.mobility, numerics, self.counters, self._warm_start,
                               lubrication=lubrication)
        self._warm_start = solve.warm_start(model.fibre_count)
        self.pivots += solve.pivots
        if solve.sliding is not None:
            self._count_stick_slip(solve)
        velocities = solve.velocities
        horizon = min(numerics.max_step, sliding_step_limit(model, state, velocities, numerics.contact_turn),
                      self.confinement.step_limit(state, velocities))
        if lubrication is not None:        # a pulled link reaching eps_0 ends the step (7.2)
            horizon = min(horizon, lubrication.step_limit(state, solve))
        if velocities.sphere[2] < 0.0:
            horizon = min(horizon, state.sphere_position[2] / -velocities.sphere[2])
        if numerics.integrator == "midpoint" and len(state.contacts):
            velocities = self._midpoint_velocities(velocities, max(horizon, 0.0))
        dt, events = find_events(model, state, velocities, max(horizon, 0.0), self.broadphase,
                                 self.confinement, numerics)
        if velocities is not solve.velocities and _remakes_broken(events, before, state.contacts.pairs,
                                                                  model.fibre_count):
            # the half-step velocities close a contact the start solve broke (zero force,
            # separating): this step keeps the start velocities, which separate it
            velocities = solve.velocities
            dt, events = find_events(model, state, velocities, max(horizon, 0.0), self.broadphase,
                                     self.confinement, numerics)
        z_before = state.sphere_position[2]
        start = (state.centres[velocities.moving].copy(), state.directions[velocities.moving].copy())
        self.confinement.advance(state, velocities, dt)
        self.broadphase.moved(state.centres, velocities.moving)
        apply_events(model, state, events, self.counters)
        movers = self.confinement.projected(self.mobility.movers(state, state.contacts.sphere_cluster()),
                                            velocities.moving)
        checked = (velocities.moving, *start)
        projected = self._project(movers, self._hold(solve))
        refresh_held(state, self.confinement.plane_normal)
        if self.confinement.plane_normal is not None:    # the plane's check: the projection's fibres too
            checked = _with_start_positions(checked, projected)
        repairs = self.confinement.check(model, state, checked[0], self.broadphase, checked[1:])
        if repairs:                            # an end's drift across a side (the plane): back
            apply_events(model, state, ContactEvents(repairs), self.counters)
            projected = self._project(self.confinement.projected(
                self.mobility.movers(state, state.contacts.sphere_cluster()), velocities.moving), self._hold(solve))
            refresh_held(state, self.confinement.plane_normal)
            checked = _with_start_positions(checked, projected)
            self.confinement.check(model, state, checked[0], self.broadphase, checked[1:], repair=False)
        if lubrication is not None:
            lubrication.after_step(model, state, solve, dt)
        made, broken = (contact_changes(before, state.contacts.pairs, model.fibre_count)
                        if state.contacts.version != version else (before[:0], before[:0]))
        self.broadphase.refresh(state.centres, velocities.moving)
        self.steps += 1
        self.max_sphere_rise = max(self.max_sphere_rise, state.sphere_position[2] - z_before)
        self.trajectory.append(state.time, state.sphere_position, len(solve.cluster),
                               int(np.count_nonzero(solve.force_pairs[:, 0] == SPHERE)))
        moving = np.any(velocities.fibre != 0.0, axis=1) | np.any(velocities.spin != 0.0, axis=1)
        moved = velocities.moving[moving]
        return StepReport(state.time, dt, solve.cluster, moved, solve.forces,
                          solve.force_pairs, velocities.sphere, made_pairs=made, broken_pairs=broken,
                          transitions={t.name: len(t.rows) for t in events.transitions},
                          friction=solve.friction, sliding=solve.sliding, slip=solve.slip,
                          sphere_spin=solve.velocities.sphere_spin,
                          speeds=lengths(velocities.fibre[moving]), force_signs=solve.force_signs,
                          force_held=solve.force_held, link_forces=solve.link_forces,
                          _geometry=self._geometry, _state=state)

    def _count_stick_slip(self, solve) -> None:
        """Count the contacts carrying force in this step and the last whose friction changed
        between sticking and sliding."""
        pressed = solve.forces > 0.0
        keys = pair_keys(solve.force_pairs[pressed], self.model.fibre_count)
        sliding = solve.sliding[pressed]
        before_keys, before_sliding = self._sliding
        common, now, then = np.intersect1d(keys, before_keys, assume_unique=True, return_indices=True)
        if common.size:
            self.counters.stick_to_slip += int(np.count_nonzero(sliding[now] & ~before_sliding[then]))
            self.counters.slip_to_stick += int(np.count_nonzero(~sliding[now] & before_sliding[then]))
        self._sliding = (keys, sliding)

    def _hold(self, solve):
        """With friction, the pair keys of the contacts that carried force in the step (kept by
        _count_stick_slip): the projection brings them back to the gap tolerance
        (Free3D.project); else None."""
        return None if solve.sliding is None else self._sliding[0]

    def _project(self, movers, hold=None) -> tuple:
        """The confinement's drift projection; a body it pushes onto or through another that it
        did not hold (the sphere onto a fibre, a fibre through a fibre) makes a contact there,
        and the projection is repeated with it (up to numerics.projection_sweeps times).
        `hold`: contacts brought back to the gap tolerance from either side (friction).
        Returns (fibres, centres, directions): in a plane the fibres it moved (sorted) and where
        each was before it first moved them (for the plane's crossing check); in 3-D none."""
        model, state, numerics = self.model, self.state, self.scene.numerics
        first = (np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)))
        for _ in range(numerics.projection_sweeps):
            centres, directions = state.centres[movers], state.directions[movers]
            shift, moved = self.confinement.project(model, state, self.mobility.projection, movers, numerics, hold)
            self.max_projection = max(self.max_projection, shift)
            if shift == 0.0:
                return first
            made = touched_by_projection(model, state, self.broadphase, numerics)   # the sphere
            moved = moved[moved != SPHERE]                        # or a fibre may have moved
            self.broadphase.moved(state.centres, moved)
            if moved.size:
                slot = np.searchsorted(movers, moved)
                start = None
                if self.confinement.plane_normal is not None:     # only the plane reads them
                    first = start = _with_start_positions(first, (moved, centres[slot], directions[slot]))
                made += self.confinement.crossed_by_projection(model, state, moved, centres[slot], directions[slot],
                                                               self.broadphase, start)
            if not made:
                return first
            apply_events(model, state, ContactEvents(made), self.counters)
            movers = self.mobility.movers(state, state.contacts.sphere_cluster())
        return first

    def _midpoint_velocities(self, velocities, horizon: float):
        """The explicit midpoint rule: the velocities of the configuration half a step on.

        The step the start velocities would take (to the earliest event) is found,
        a copy of the state is advanced by half of it, and the contact solve there
        gives the velocities the step then uses from its start; events are found
        with those velocities, so no contact is missed. While the sphere slides
        round a fibre the error falls as the square of the step (the frozen start
        velocities: linearly). The half-step solve keeps the start's contact set:
        it breaks nothing, so the movers are the start's. A step whose half-step
        velocities would close again a contact that the start solve has just
        broken keeps the start velocities (step() falls back to euler there):
        else a contact at zero force can break and re-form every step at an
        instant, the start solve separating it and the half-step one closing it.
        """
        model, state, numerics = self.model, self.state, self.scene.numerics
        trial_step, _ = find_events(model, state, velocities, horizon, self.broadphase,
                                    self.confinement, numerics)
        if trial_step <= 0.0:
            return velocities
        trial = state.copy()
        self.confinement.advance(trial, velocities, 0.5 * trial_step)
        # the contact set is the start's: a contact whose force vanishes at the half step is
        # not broken there (the next step's solve decides that, from its start, as euler does),
        # so the bodies that move and the contacts that hold are those of the start solve
        holding = dataclasses.replace(numerics, break_rate=math.inf)
        return solve_contacts(model, trial, self.mobility, holding, Counters(), self._warm_start,
                              baumgarte=not self.scene.physics.frictional, lubrication=self.lubrication).velocities

    def _geometry(self, rows):
        return contact_geometry(self.model, self.state, rows)

    def run(self) -> dict:
        """Run until the sphere reaches the column bottom (with numerics.stop_after_window: passes
        the C_d window's), the run stalls, a limit is reached or a stop is requested (stop_request, set by a signal handler); return the summary.

        A Simulation loaded from a checkpoint continues where it was saved; its
        observers are resumed (observer.resume, where they have it) or started."""
        model, state = self.model, self.state
        start_wall = wallclock.perf_counter()
        if self.status == "not started":
            for observer in self.observers:
                observer.start(model, state)
            self.trajectory.append(state.time, state.sphere_position, 0)
            self._progress = (state.time, state.sphere_position[2])
        else:                      # continued from a checkpoint
            for observer in self.observers:
                getattr(observer, "resume", observer.start)(model, state)
        self.status, self.message = "running", ""
        if self.checkpoint is not None:
            self.checkpoint.schedule(state.time)
        bar = self._progress_bar()
        try:
            while True:
                z_before = state.sphere_position[2]
                report = self.step()
                for observer in self.observers:
                    observer.step(model, state, report)
                if bar is not None:
                    bar.update(max(0.0, z_before - state.sphere_position[2]))
                if self._finished(report, start_wall):
                    break
                if self.checkpoint is not None and self.checkpoint.due(state.time):
                    self.checkpoint.write(self)
        except LCPError as error:
            depth = model.column_size[2] - state.sphere_position[2]
            self.status = "solver_failed"
            self.message = f"{error} at t = {state.time:.4f}, depth {depth:.4f} L"
        finally:
            if bar is not None:
                bar.close()
        wall = self.wall_seconds_before + wallclock.perf_counter() - start_wall
        if self.checkpoint is not None and self.status in ("interrupted", "wall_limit"):
            self.wall_seconds_before = wall
            self.checkpoint.write(self)          # the state to continue from
        elif self.checkpoint is not None and self.status == "completed" and os.path.exists(self.checkpoint.path):
            os.remove(self.checkpoint.path)     # nothing left to continue
        summary = summarize(self, wall)
        for observer in self.observers:
            observer.finish(model, state, summary)
        return summary

    def _finished(self, report: StepReport, start_wall: float) -> bool:
        """Termination and progress checks after a step: True (with status and message) to stop."""
        model, state, numerics = self.model, self.state, self.scene.numerics
        depth = model.column_size[2] - state.sphere_position[2]
        if state.sphere_position[2] <= 1e-12:
            self.status = "completed"
            return True
        if numerics.stop_after_window and self._below_window(depth):
            self.status = "completed"
            self.message = (f"stopped at depth {depth:.4f} L, below the C_d window "
                            f"(numerics.stop_after_window)")
            return True
        self._zero_steps = self._zero_steps + 1 if report.dt < numerics.zero_step else 0
        if state.sphere_position[2] < self._progress[1] - numerics.stall_distance:
            self._progress = (state.time, state.sphere_position[2])
        if self._zero_steps > numerics.max_zero_steps or state.time - self._progress[0] > numerics.stall_time:
            self._stall(report, self._zero_steps > numerics.max_zero_steps, self._progress[0])
            return True
        if self.counters.total >= numerics.max_events:
            self.status = "event_limit"
            self.message = (f"stopped after numerics.max_events = {numerics.max_events} "
                            f"events at t = {state.time:.4f}")
            return True
        if numerics.max_wall_seconds and wallclock.perf_counter() - start_wall > numerics.max_wall_seconds:
            self.status = "wall_limit"
            self.message = (f"stopped after numerics.max_wall_seconds = {numerics.max_wall_seconds:g} s "
                            f"at t = {state.time:.4f}, depth {depth:.4f} L, {self.steps} steps")
            return True
        if self.stop_request is not None:
            import signal
            name = signal.Signals(self.stop_request).name
            self.status = "interrupted"
            self.message = f"stopped by {name} at t = {state.time:.4f}, depth {depth:.4f} L, {self.steps} steps"
            return True
        return False

    def _below_window(self, depth: float) -> bool:
        """True once the sphere's centre [depth, L from the top] has passed the C_d window's
        bottom, and so has its last path sample (output.sample_interval), and, in a monolayer,
        no blocked spell is open (every spell beginning in the window has ended): the summary's
        C_d, contact average, mode statistics and the path samples' diffusivities are then
        those of a run to the bottom, bit for bit, since they use the path only up to there."""
        height = self.model.column_size[2]
        bottom = measurement_window(height)[1]
        if depth < bottom or (self.scene.monolayer and self.trajectory.touching[-1] >= 2):
            return False
        times, positions = self.trajectory.times, self.trajectory.positions
        sample_time = np.arange(0.0, times[-1] + 1e-12, self.scene.output.sample_interval)[-1]  # as sample_path
        step = len(times) - 1
        while step > 0 and times[step - 1] > sample_time:
            step -= 1
        if step == 0:
            return False
        sample_z = np.interp(sample_time, times[step - 1:step + 1], [positions[step - 1][2], positions[step][2]])
        return height - sample_z >= bottom

    def _stall(self, report: StepReport, piled_up: bool, since: float) -> None:
        state = self.state
        depth = self.model.column_size[2] - state.sphere_position[2]
        bodies = report.cluster[:12].tolist()
        more = "" if len(report.cluster) <= 12 else f" and {len(report.cluster) - 12} more"
        if piled_up:
            reason = f"more than {self.scene.numerics.max_zero_steps} events at one instant"
        else:
            reason = (f"the sphere fell less than numerics.stall_distance = "
                      f"{self.scene.numerics.stall_distance} L since t = {since:.4f}")
        self.status = "stalled"
        self.message = (f"no progress: {reason}; t = {state.time:.4f}, depth {depth:.4f} L, "
                        f"{len(state.contacts)} contacts, cluster fibres {bodies}{more}")

    def _progress_bar(self):
        if not self.progress:
            return None
        from tqdm import tqdm
        total = float(self.state.sphere_position[2])
        return tqdm(total=total, unit="L", desc="falling", delay=3.0, leave=False,
                    bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total:.1f} L [{elapsed}<{remaining}]")
