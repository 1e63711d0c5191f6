"""Rerun recordings: the one module that calls the Rerun SDK (pinned to 0.41.x).

Entity layout (timeline `sim_time`, seconds = L/U0):
  /scene                 the resolved scene TOML (static text document)
  /fibres/static/<k>     static fibres, chunk k of CHUNK fibres by index; a chunk is
                         re-logged only when one of its fibres starts or stops moving
  /fibres/moving         fibres of the sphere's cluster, every frame while any moves
  /sphere                sphere centre with its radius
  /sphere/path           the path so far (line strip)
  /contacts              active contact points
  /metrics/sphere_speed  |U| [U0]
  /metrics/contacts      number of active contacts
  /summary               the run summary (static JSON text document)
"""

from __future__ import annotations

import json

import numpy as np

CHUNK = 512
FIBRE_COLOUR = (150, 160, 175)
MOVING_COLOUR = (230, 120, 40)
SPHERE_COLOUR = (40, 110, 230)
CONTACT_COLOUR = (220, 30, 30)


def _segments(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N, 2, 3) end points x -/+ p/2 of fibres (float32)."""
    ends = np.stack([centres - 0.5 * directions, centres + 0.5 * directions], axis=1)
    return ends.astype(np.float32)


class Recorder:
    """Observer that writes a `.rrd` file through its own recording stream."""

    def __init__(self, path: str, frame_interval: float):
        import rerun as rr

        self._rr = rr
        self.path = path
        self.frame_interval = frame_interval
        self.stream = rr.RecordingStream("tfibre", make_default=False)
        self.stream.save(path)
        self._next_frame = 0.0
        self._path_points: list = []
        self._static_mask = None
        self._moving_logged = False

    # -- observer protocol
    def start(self, model, state) -> None:
        rr, stream = self._rr, self.stream
        stream.log("/scene", rr.TextDocument(model.scene.to_toml(), media_type="text/plain"),
                   static=True)
        self.fibre_radius = float(0.5 / model.aspect_ratio)
        self._static_mask = np.ones(model.fibre_count, bool)
        stream.set_time("sim_time", duration=0.0)
        for chunk in range(0, model.fibre_count, CHUNK):
            self._log_chunk(state, chunk // CHUNK)
        self._frame(model, state, np.zeros(3), np.zeros(0, np.int64))

    def step(self, model, state, info) -> None:
        moving_mask = np.zeros(model.fibre_count, bool)
        moving_mask[info.moving] = True
        changed = np.flatnonzero(moving_mask == self._static_mask)
        if state.time + 1e-12 < self._next_frame and changed.size == 0:
            return
        self.stream.set_time("sim_time", duration=state.time)
        if changed.size:
            self._static_mask = ~moving_mask
            for chunk in np.unique(changed // CHUNK):
                self._log_chunk(state, int(chunk))
        if state.time + 1e-12 >= self._next_frame:
            self._frame(model, state, info.sphere_velocity, info.moving)

    def finish(self, model, state, summary) -> None:
        self.stream.set_time("sim_time", duration=state.time)
        self._frame(model, state, np.zeros(3), np.zeros(0, np.int64))
        self.stream.log("/summary", self._rr.TextDocument(json.dumps(summary, indent=2),
                                                          media_type="text/plain"), static=True)
        self.stream.flush()
        self.stream.disconnect()

    # -- helpers
    def _log_chunk(self, state, chunk: int) -> None:
        rr = self._rr
        indices = np.arange(chunk * CHUNK, min((chunk + 1) * CHUNK, len(state.centres)))
        indices = indices[self._static_mask[indices]]
        self.stream.log(f"/fibres/static/{chunk}",
                        rr.LineStrips3D(_segments(state.centres[indices], state.directions[indices]),
                                        radii=self.fibre_radius, colors=FIBRE_COLOUR))

    def _frame(self, model, state, sphere_velocity, moving) -> None:
        rr, stream = self._rr, self.stream
        self._next_frame = (np.floor(state.time / self.frame_interval + 1e-9) + 1) * self.frame_interval
        radius = 0.5 * model.sphere_diameter
        stream.log("/sphere", rr.Points3D([state.sphere_position], radii=radius, colors=SPHERE_COLOUR))
        self._path_points.append(state.sphere_position.astype(np.float32))
        stream.log("/sphere/path", rr.LineStrips3D([np.array(self._path_points)], radii=0.01,
                                                   colors=SPHERE_COLOUR))
        if len(moving) or self._moving_logged:
            stream.log("/fibres/moving",
                       rr.LineStrips3D(_segments(state.centres[moving], state.directions[moving]),
                                       radii=self.fibre_radius, colors=MOVING_COLOUR))
            self._moving_logged = len(moving) > 0
        points = contact_points(model, state)
        stream.log("/contacts", rr.Points3D(points, radii=0.03, colors=CONTACT_COLOUR))
        stream.log("/metrics/sphere_speed", rr.Scalars(float(np.linalg.norm(sphere_velocity))))
        stream.log("/metrics/contacts", rr.Scalars(float(len(state.contacts))))


def contact_points(model, state) -> np.ndarray:
    """(K, 3) contact points on body b (the fibre) of every active contact."""
    from .engine import contact_geometry

    rows = np.arange(len(state.contacts))
    if rows.size == 0:
        return np.zeros((0, 3), np.float32)
    _, lam, _, _ = contact_geometry(model, state, rows)
    fibre = state.contacts.pairs[:, 1]
    return (state.centres[fibre] + lam[:, 1:2] * state.directions[fibre]).astype(np.float32)
