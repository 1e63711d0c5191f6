"""The Recorder: a simulation observer that gathers each frame from the step reports."""

from __future__ import annotations

import math
import os
import time as wallclock

import numpy as np

from .layout import CD_MIN_WINDOW, CHUNK, CLUSTER, SLIDE_COLOUR, STICK_COLOUR, TOUCHING, _segments, speed_colours
from .writer import _ChildWriter, _InProcessWriter

HYDRO_CHUNK = 64                 # fibres per static slab with hydrodynamics (sorted by height)
HYDRO_RECORD_TOLERANCE = 0.01    # a fibre that moved or turned more than this [L] is logged again
# (with its speed colour of then: a fibre re-logged less often than every frame moves under
# 0.1 U0 at the default frame interval, so its colour is at most a few frames stale there).
# Fig. 5's column (2,304 fibres): 48 kB a frame instead of 96; 36.7 MB for a whole run.
# An earlier viewer check (its `--screenshot-to` picture taken before the file had loaded)
# showed such files empty; the check now waits for the load and they pass.

PLANE_CHUNK = 96                 # fibres per static slab of a monolayer recording (sorted by height)

HANDOFF_FRAMES = 64                 # the Recorder hands frames to the writer in batches ...
HANDOFF_SECONDS = 0.2               # ... at least this often
FINAL_FRAME_GAP = 2e-9              # the final state gets its own frame this long after the last [L/U0]


class Recorder:
    """Observer that writes a tfibre recording (see tfibre/record/__init__.py for the layout).

    `path`: a `.rrd` file (None or "" for none); `live`: a gRPC URL (see
    `live_url`) to stream to as well. `background` (default True): make the
    Rerun calls in a child process. `play`: the blueprint's initial play state
    ("playing" from the start, "following" at the end, "paused"). Raises OSError if the file cannot be
    created. After `finish`, `error` is None or why the recording failed.
    """

    def __init__(self, path: str | None, frame_interval: float, *, live: str | None = None,
                 background: bool = True, play: str = "playing"):
        self.path = path or None
        self.play = play
        self.live = live
        self.frame_interval = float(frame_interval)
        self.error = None
        self.frames = 0
        if not self.path and not live:
            raise ValueError("Recorder needs a path or a live URL")
        if self.path:
            folder = os.path.dirname(os.path.abspath(self.path))
            if not os.path.isdir(folder):
                raise OSError(2, "no such folder for the recording", self.path)
            with open(self.path, "wb"):      # OSError now rather than in the writer
                pass
        self.background = background
        self._writer = self._new_writer()
        self.written = f"streamed live to {live}" if live else None   # printed by `tfibre run`

    def _new_writer(self):
        if self.background:
            try:
                return _ChildWriter(self.path, self.live)
            except OSError:     # no child process here (e.g. no interpreter to start): in-process
                pass
        return _InProcessWriter(self.path, self.live)

    # -- observer protocol
    def start(self, model, state) -> None:
        from ..observables import RunningDrag

        n = model.fibre_count
        self.fibre_count = n
        self._fibre_radius = float(0.5 / model.aspect_ratio)
        self.force_scale = 1.0 / float(model.sphere_weight)
        self._info = {
            "fibre_count": n, "fibre_radius": self._fibre_radius,
            "sphere_radius": float(0.5 * model.sphere_diameter),
            "column": [float(v) for v in model.column_size], "force_scale": self.force_scale,
            "frame_interval": self.frame_interval, "scene": model.scene.to_toml(),
            "sphere_start": [float(v) for v in state.sphere_position], "play": self.play,
            "friction": bool(model.scene.physics.frictional),
            "hydrodynamics": bool(model.scene.physics.hydrodynamics),
            "monolayer": bool(model.scene.monolayer)}
        self._extremes = {}                       # metric name -> (min, max) so far
        self._active = np.zeros(n, bool)         # in /fibres/moving at the last frame
        self._moved = np.ones(n, bool)           # moved since the last frame (all: first frame)
        if model.scene.physics.hydrodynamics:
            # every fibre moves: static chunks are slabs of HYDRO_CHUNK fibres in height, and a
            # chunk is logged again only when one of its fibres has moved or turned more than
            # HYDRO_RECORD_TOLERANCE since it was (far from the sphere they hardly move)
            order = np.argsort(state.centres[:, 2], kind="stable")
            self._chunks = [np.sort(order[i:i + HYDRO_CHUNK]) for i in range(0, n, HYDRO_CHUNK)]
            self._logged = (state.centres.copy(), state.directions.copy())
        elif model.scene.monolayer:
            # the fibres the sphere pushes aside lie near it: slabs of PLANE_CHUNK fibres in height,
            # so that a frame logs again the one or two slabs they are in, not half the plane
            order = np.argsort(state.centres[:, 2], kind="stable")
            self._chunks = [np.sort(order[i:i + PLANE_CHUNK]) for i in range(0, n, PLANE_CHUNK)]
            self._logged = None
        else:
            self._chunks = [np.arange(i, min(i + CHUNK, n)) for i in range(0, n, CHUNK)]
            self._logged = None
        self._chunk_of = np.zeros(n, np.int64)
        for k, members in enumerate(self._chunks):
            self._chunk_of[members] = k
        self._info["chunks"] = max(1, len(self._chunks))
        self._writer.handle(("start", self._info))
        self._events = 0                          # contact changes (made or broken) so far
        self._report = None
        self._speed = float(np.linalg.norm(model.free_fall_velocity))
        self._drag = RunningDrag(model.column_size[2], state.time, state.sphere_position[2],
                                 CD_MIN_WINDOW)
        self._last_frame = None                   # (time, events, position)
        self._history = []                        # (time, events) of the last frames
        self._batch = []                          # frames not yet handed to the writer
        self._last_handoff = wallclock.perf_counter()
        self._had_contacts = False
        self._next_frame = 0.0
        self._frame_centres = (float(state.time), state.centres.copy())   # hydrodynamics: fibre speeds
        self._frame(state, None)

    def step(self, model, state, report) -> None:
        if len(report.moving) and self._logged is None:
            self._moved[np.asarray(report.moving, np.int64)] = True
        self._events += report.contact_changes
        self._report = report
        self._drag.update(state.time, state.sphere_position[2])
        if state.time + 1e-12 >= self._next_frame:
            self._frame(state, report)

    def finish(self, model, state, summary) -> None:
        # the final state, unless the last frame shows it (to the nanosecond of the sim_time
        # timeline: a continued recording is cut at its checkpoint's last frame by that time)
        if self._last_frame is None or state.time > self._last_frame[0] + FINAL_FRAME_GAP:
            self._frame(state, None if self._report is None else self._report.refreshed())
        self._hand_off()
        self._writer.handle(("finish", summary, self._extremes))
        self.error = self._writer.close()
        if self.error:
            import sys
            sys.stderr.write(f"tfibre: warning: the recording failed: {self.error}\n")

    # -- checkpoints (tfibre.checkpoint)
    def sync(self) -> None:
        """Hand every frame so far to the writer and wait until it has written them."""
        self._hand_off()
        self._writer.sync()

    def __getstate__(self) -> dict:
        """What a checkpoint keeps: everything but the writer (synced first: no frames in hand)."""
        if self._batch:
            raise RuntimeError("Recorder.sync() before pickling: frames are still in hand")
        return {key: value for key, value in self.__dict__.items()
                if key not in ("_writer", "_batch", "_last_handoff")}

    def resume(self, model, state) -> None:
        """Continue the recording at `path` from a checkpoint: its frames up to the checkpoint
        are kept (moved aside to PATH.prefix while they are copied into the new file), those
        after it dropped. OSError if the recording is missing; RuntimeError if it lacks frames
        the checkpoint has seen."""
        self.live, self.written, self.error = None, None, None     # a live viewer is not reconnected
        prefix = self.path + ".prefix"
        if not os.path.exists(prefix):        # (it exists when an earlier continuation was cut short)
            if not os.path.isfile(self.path):
                raise OSError(2, "the recording this checkpoint continues is missing", self.path)
            os.replace(self.path, prefix)
        self._writer = self._new_writer()
        self._batch, self._last_handoff = [], wallclock.perf_counter()
        self._writer.handle(("resume", self._info, prefix, self._last_frame[0], self.frames))
        self._writer.sync()
        os.remove(prefix)

    # -- helpers
    def _frame(self, state, report) -> None:
        """Gather one frame from the step's report (None: the start, no contacts yet)."""
        time = float(state.time)
        self._next_frame = (math.floor(time / self.frame_interval + 1e-9) + 1) * self.frame_interval
        event = self._events
        rows = []
        n = self.fibre_count
        cluster = report.cluster_now if report is not None else np.zeros(0, np.int64)
        active = np.zeros(n, bool)
        active[cluster] = True
        touching = report.touching if report is not None else np.zeros(0, np.int64)

        # fibres: the static chunks whose content changed, and the cluster
        speed = None
        if self._logged is not None:   # hydrodynamics: who moved visibly; colours by speed
            then, centres = self._frame_centres
            speed = np.linalg.norm(state.centres - centres, axis=1) / max(time - then, 1e-300)
            self._frame_centres = (time, state.centres.copy())
            self._moved |= ((np.max(np.abs(state.centres - self._logged[0]), axis=1) > HYDRO_RECORD_TOLERANCE)
                            | (np.max(np.abs(state.directions - self._logged[1]), axis=1) > HYDRO_RECORD_TOLERANCE))
        changed = np.flatnonzero((self._moved & ~active) | (active ^ self._active))
        for chunk in np.unique(self._chunk_of[changed]):
            members = self._chunks[chunk]
            indices = members[~active[members]]
            values = {"strips": _segments(state.centres[indices], state.directions[indices]),
                      "fibre_index": indices.astype(np.int32)}
            if speed is not None:
                values["colors"] = speed_colours(speed[indices])
                self._logged[0][members] = state.centres[members]
                self._logged[1][members] = state.directions[members]
            rows.append((f"/fibres/static/{chunk}", len(indices), values))
        if cluster.size or self._active.any():
            classes = np.full(cluster.size, CLUSTER, np.uint16)
            classes[np.isin(cluster, touching)] = TOUCHING
            rows.append(("/fibres/moving", cluster.size, {
                "strips": _segments(state.centres[cluster], state.directions[cluster]),
                "class_ids": classes, "fibre_index": cluster.astype(np.int32)}))
        self._active = active
        self._moved[:] = False

        # the sphere and its path
        position = state.sphere_position.astype(np.float32)
        previous = position if self._last_frame is None else self._last_frame[2]
        rows.append(("/sphere", 1, {"positions": position[None]}))
        rows.append(("/sphere/path", 1, {"strips": np.stack([previous, position])[None]}))

        # contacts and their normal forces (on the fibre, body b)
        contacts = report.contacts if report is not None else None
        count = 0 if contacts is None else len(contacts.pairs)
        if count or self._had_contacts:
            points = vectors = np.zeros((0, 3), np.float32)
            if count:
                vectors = (-contacts.normals * (contacts.forces * self.force_scale)[:, None]).astype(np.float32)
                points = contacts.points.astype(np.float32)
            if self._info["friction"]:     # stick (blue) or slip (red), and the friction arrows
                colours = np.zeros((count, 4), np.uint8)
                friction = np.zeros((count, 3), np.float32)
                if count:
                    colours[:] = STICK_COLOUR + (255,)
                    colours[contacts.sliding] = SLIDE_COLOUR + (255,)
                    friction = (-contacts.friction * self.force_scale).astype(np.float32)
                rows.append(("/contacts", count, {"positions": points, "colors": colours}))
                rows.append(("/contacts/friction", count, {"origins": points, "vectors": friction}))
            else:
                rows.append(("/contacts", count, {"positions": points}))
            rows.append(("/contacts/forces", count, {"origins": points, "vectors": vectors}))
            self._had_contacts = count > 0

        # metrics
        # events per unit time since the latest frame at least half an interval back
        # (the final frame can come just after the one before)
        rate = 0.0
        for then, events_then in reversed(self._history):
            if time - then >= 0.5 * self.frame_interval:
                rate = (event - events_then) / (time - then)
                break
        self._history = (self._history + [(time, event)])[-3:]
        speed = float(np.linalg.norm(report.sphere_velocity)) if report is not None else self._speed
        metrics = {"sphere_speed": speed,
                   "running_cd": self._drag.value(time, float(state.sphere_position[2])),
                   "contacting_fibres": float(cluster.size),
                   "events_per_time": rate}
        if self._info["monolayer"]:         # the mode of the frame's step (section 7.3)
            from ..observables import sphere_modes
            metrics["sphere_mode"] = float(sphere_modes(len(touching)))
        for name, value in metrics.items():
            if math.isfinite(value):
                rows.append((f"/metrics/{name}", 1, {"scalars": np.array([value])}))
                low, high = self._extremes.get(name, (math.inf, -math.inf))
                self._extremes[name] = (min(low, value), max(high, value))
        self._batch.append((time, event, rows))
        if (len(self._batch) >= HANDOFF_FRAMES
                or wallclock.perf_counter() - self._last_handoff > HANDOFF_SECONDS):
            self._hand_off()
        self._last_frame = (time, event, position)
        self.frames += 1

    def _hand_off(self) -> None:
        if self._batch:
            self._writer.handle(("frames", self._batch))
            self._batch = []
        self._last_handoff = wallclock.perf_counter()
