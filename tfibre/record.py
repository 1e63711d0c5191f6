"""Rerun recordings: the one module that calls the Rerun SDK (pinned to 0.41.x).

Writing: `Recorder` is a simulation observer (start/step/finish) with its own
recording stream (never the global one), sinking to a `.rrd` file, to a live
viewer over gRPC, or both. Reading: `read_frames` (the state at given times)
and `inspect_recording` (scene, duration, frame count, summary).

Entity layout (timelines `sim_time`, a duration in L/U0, and `event`, the
number of contact changes so far; every temporal row has both):

  /__properties/tfibre   recording property: layout format, fibre count, fibre
                         radius, sphere radius, column size, force scale
  /scene                 the resolved scene TOML (static text document)
  /summary               the run summary JSON (static text document, written at the end)
  /fibres                annotation context (static): class 0 static fibre,
                         1 in the sphere's cluster, 2 touching the sphere
  /fibres/static/<k>     fibres with index in [k CHUNK, (k+1) CHUNK) that are not in
                         the cluster (line strips with the fibre's radius, class 0,
                         `tfibre.Fibres:fibre_index`); a chunk is re-logged at a
                         frame only when one of its fibres moved or joined/left the cluster
  /fibres/moving         the sphere's cluster (the fibres that move; in a pinned
                         bed the touched ones), class 1 or 2, with fibre indices
  /sphere                sphere centre (a point with the sphere's radius)
  /sphere/path           the segment from the previous frame's centre to this one;
                         the default blueprint shows all segments up to the time cursor
  /column                the column's outline (static)
  /contacts              contact points (on body b, the fibre) of all active contacts
  /contacts/forces       normal force on the fibre (body b) at each contact point, an
                         arrow of length force * force_scale (1 / |W|: one sphere
                         weight draws 1 L)
  /metrics/sphere_speed      |U| [U0]
  /metrics/running_cd        running drag coefficient: 1 / mean speed so far over the
                             measurement window (over the fall from the start until
                             the sphere is 0.5 L inside the window); its last value is
                             the summary's C_d
  /metrics/contacting_fibres fibres touching the sphere directly or through its cluster
  /metrics/events_per_time   contact changes per unit time since the previous frame
                             (at least half a frame interval back)

Frames are logged every `output.frame_interval` of sim time (at the first
step at or after each multiple, plus t = 0 and the end); static data once.
Frames are buffered and sent in columns (`send_columns`) every FLUSH_FRAMES
frames or FLUSH_SECONDS of wall time (LIVE_FLUSH_SECONDS when streaming). The default blueprint goes with the
data (at the end for a file, so the metric axes fit the data; at the start
for a live viewer). The Rerun calls run in a child process by default (see
`Recorder`), so recording costs the simulation little wall time.
"""

from __future__ import annotations

import json
import math
import os
import socket
import time as wallclock
import warnings
from dataclasses import dataclass, field
from urllib.parse import urlsplit

import numpy as np

from .render import CLUSTER_COLOUR, PATH_COLOUR, SPHERE_COLOUR, TOUCHING_COLOUR  # one palette

APPLICATION_ID = "tfibre"
FORMAT = 2                          # layout version stored in /__properties/tfibre
CHUNK = 512                         # static fibres per /fibres/static/<k> entity
FLUSH_FRAMES = 200                  # the writer sends buffered frames at least this often ...
FLUSH_SECONDS = 2.0                 # ... or after this much wall time (a file) ...
LIVE_FLUSH_SECONDS = 0.25           # ... (a live viewer)
LIVE_FLUSH_TIMEOUT = 30.0           # the end of a live stream waits this long for the viewer [s]
HANDOFF_FRAMES = 64                 # the Recorder hands frames to the writer in batches ...
HANDOFF_SECONDS = 0.2               # ... at least this often
DEFAULT_LIVE_URL = "rerun+http://127.0.0.1:9876/proxy"   # the Rerun viewer's default gRPC URL
CD_MIN_WINDOW = 0.5                 # running C_d uses the window once this far inside it [L]

STATIC, CLUSTER, TOUCHING = 0, 1, 2  # fibre class ids
FIBRE_COLOUR = (150, 160, 175)      # on the viewer's dark background
CONTACT_COLOUR = (255, 40, 40)
FORCE_COLOUR = (250, 220, 40)
COLUMN_COLOUR = (90, 95, 110)
METRICS = {  # entity name: (series name, colour)
    "sphere_speed": ("sphere speed |U| [U0]", (60, 160, 255)),
    "running_cd": ("running C_d", (250, 200, 40)),
    "contacting_fibres": ("contacting fibres", (240, 130, 30)),
    "events_per_time": ("contact events per unit time", (120, 220, 120)),
}

_FIBRE_INDEX = "tfibre.Fibres"       # archetype name of the fibre-index component


class RecordingError(ValueError):
    """A file that is missing, not a Rerun recording, not a tfibre one, or truncated."""


def _segments(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N, 2, 3) end points x -/+ p/2 of fibres (float32)."""
    ends = np.stack([centres - 0.5 * directions, centres + 0.5 * directions], axis=1)
    return ends.astype(np.float32)


# ---------------------------------------------------------------- live address

def live_url(address: str | None = None) -> str:
    """The gRPC URL for `--live [ADDRESS]`.

    None: the viewer's default on this machine (DEFAULT_LIVE_URL); PORT: that
    port on 127.0.0.1; HOST:PORT; or a full `rerun+http://HOST:PORT/proxy`
    (also `rerun://`, `rerun+https://`) URL. ValueError if malformed.
    """
    if address is None or address == "":
        return DEFAULT_LIVE_URL
    text = address.strip()
    if text.isdigit():
        text = f"127.0.0.1:{text}"
    if "://" not in text:
        text = f"rerun+http://{text}"
    parts = urlsplit(text)
    if parts.scheme not in ("rerun", "rerun+http", "rerun+https"):
        raise ValueError(f"--live {address}: the scheme must be rerun+http://, rerun+https:// "
                         f"or rerun:// (e.g. rerun+http://127.0.0.1:9876/proxy)")
    try:
        port = parts.port
    except ValueError:
        port = None
    if not parts.hostname or port is None or not 0 < port < 65536:
        raise ValueError(f"--live {address}: expected HOST:PORT or rerun+http://HOST:PORT/proxy")
    path = parts.path if parts.path not in ("", "/") else "/proxy"
    host = f"[{parts.hostname}]" if ":" in parts.hostname else parts.hostname
    return f"{parts.scheme}://{host}:{port}{path}"


def check_live(url: str, timeout: float = 2.0) -> None:
    """Raise RecordingError unless something accepts TCP connections at `url`'s host and port.

    (The SDK would otherwise wait for a viewer and drop the data.)
    """
    parts = urlsplit(url)
    try:
        with socket.create_connection((parts.hostname, parts.port), timeout=timeout):
            pass
    except OSError as error:
        raise RecordingError(
            f"--live: no Rerun viewer is listening at {url} ({error.strerror or error}); "
            f"start one on this machine with `rerun --bind 127.0.0.1`, or pass --live ADDRESS"
        ) from None


# ---------------------------------------------------------------- blueprint

def default_blueprint(column=(6.0, 6.0, 24.0), sphere_start=None, *, ranges: dict | None = None,
                      play: str = "playing"):
    """The default layout: a 3-D view following the sphere, time series of the metrics.

    The 3-D view (left; the summary and scene texts are tabs beside it) looks
    at the sphere from the front (-y) and a little above, about 7 L away, and
    tracks /sphere as it falls; /sphere/path shows every segment up to the
    time cursor. One time series per metric on the right; `ranges` maps metric
    names to (low, high) y ranges (else auto). `play`: "playing" (from the
    start), "following" (the cursor at the end) or "paused". Side panels
    start collapsed.
    """
    import rerun.blueprint as rrb
    from rerun.blueprint.components import Eye3DKind, PanelState, PlayState

    width, depth, height = (float(v) for v in column)
    start = (np.array([0.5 * width, 0.5 * depth, height + 1.0]) if sphere_start is None
             else np.asarray(sphere_start, np.float64))
    eye = start + np.array([0.0, -7.0, 1.5])
    path_range = rrb.VisibleTimeRanges(timeline="sim_time", start=rrb.TimeRangeBoundary.infinite(),
                                       end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    view = rrb.Spatial3DView(
        name="column (follows the sphere)", origin="/",
        contents=["+ /fibres/**", "+ /sphere/**", "+ /contacts/**", "+ /column"],
        eye_controls=rrb.EyeControls3D(kind=Eye3DKind.Orbital, position=eye.tolist(),
                                       look_target=start.tolist(), eye_up=[0.0, 0.0, 1.0],
                                       tracking_entity="/sphere"),
        background=[20, 22, 28],
        line_grid=rrb.LineGrid3D(visible=False),
        overrides={"/sphere/path": path_range},
    )
    ranges = ranges or {}
    series = [rrb.TimeSeriesView(name=label, origin=f"/metrics/{name}",
                                 plot_legend=rrb.PlotLegend(visible=False),
                                 axis_y=(rrb.ScalarAxis(range=ranges[name], zoom_lock=False)
                                         if name in ranges else None))
              for name, (label, _) in METRICS.items()]
    left = rrb.Tabs(view, rrb.TextDocumentView(name="summary", origin="/summary"),
                    rrb.TextDocumentView(name="scene", origin="/scene"), active_tab=0)
    state = {"playing": PlayState.Playing, "following": PlayState.Following,
             "paused": PlayState.Paused}[play]
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Vertical(*series), column_shares=[3, 2]),
        rrb.BlueprintPanel(state=PanelState.Collapsed),
        rrb.SelectionPanel(state=PanelState.Collapsed),
        rrb.TimePanel(state=PanelState.Collapsed, timeline="sim_time", play_state=state),
        auto_layout=False, auto_views=False,
    )


def metric_ranges(extremes: dict) -> dict:
    """y ranges of the metric panels from each metric's (min, max): from 0 (C_d: from just
    below its minimum) to a tenth above the maximum."""
    ranges = {}
    for name, (low, high) in extremes.items():
        if not (math.isfinite(low) and math.isfinite(high)):
            continue
        if name == "running_cd":
            bottom = math.floor(10 * min(low, 1.0) - 1) / 10
            ranges[name] = (bottom, high + 0.1 * (high - bottom))
        else:
            ranges[name] = (0.0, 1.1 * max(high, 1.0))
    return ranges


# ---------------------------------------------------------------- writing
#
# The Recorder (an observer in the simulation's process) computes each frame's
# arrays with NumPy and hands them to a _Writer, which owns the recording
# stream and makes every Rerun call. By default the _Writer runs in a child
# process fed through a pipe (_ChildWriter), so importing the SDK, building
# the blueprint and encoding chunks overlap the simulation instead of adding
# to it; `background=False` keeps it in-process.

@dataclass
class _Columns:
    """Buffered rows of one entity, sent with send_columns."""
    times: list = field(default_factory=list)
    events: list = field(default_factory=list)
    fields: dict = field(default_factory=dict)      # name -> list of per-row arrays
    lengths: list = field(default_factory=list)

    def add(self, time: float, event: int, length: int, values: dict) -> None:
        self.times.append(time)
        self.events.append(event)
        self.lengths.append(length)
        for name, value in values.items():
            self.fields.setdefault(name, []).append(value)


class _Writer:
    """Owns the recording stream: static data, buffered frames, the summary."""

    def __init__(self, path: str | None, live: str | None):
        import rerun as rr

        self._rr = rr
        self.stream = rr.RecordingStream(APPLICATION_ID, make_default=False)
        sinks = []
        if path:
            try:
                sinks.append(rr.FileSink(path))
            except RuntimeError as error:
                raise OSError(0, f"cannot write the recording ({error})", path) from None
        if live:
            sinks.append(rr.GrpcSink(live))
        self.stream.set_sinks(*sinks)
        self._live = bool(live)
        self._flush_seconds = LIVE_FLUSH_SECONDS if live else FLUSH_SECONDS
        self._info = None
        self._buffers: dict[str, _Columns] = {}
        self._frames = 0
        self._last_flush = wallclock.perf_counter()

    def handle(self, message: tuple) -> None:
        getattr(self, message[0])(*message[1:])

    def start(self, info: dict) -> None:
        rr, stream = self._rr, self.stream
        fibre_radius = info["fibre_radius"]
        stream.send_property("tfibre", rr.AnyValues(
            format=FORMAT, fibre_count=info["fibre_count"], fibre_radius=fibre_radius,
            sphere_radius=info["sphere_radius"], column=np.asarray(info["column"], np.float64),
            force_scale=info["force_scale"], frame_interval=info["frame_interval"]))
        stream.log("/scene", rr.TextDocument(info["scene"], media_type="text/plain"), static=True)
        stream.log("/fibres", rr.AnnotationContext([
            (STATIC, "static fibre", FIBRE_COLOUR),
            (CLUSTER, "in the sphere's cluster", CLUSTER_COLOUR),
            (TOUCHING, "touching the sphere", TOUCHING_COLOUR)]), static=True)
        for chunk in range(max(1, -(-info["fibre_count"] // CHUNK))):
            stream.log(f"/fibres/static/{chunk}",
                       rr.LineStrips3D.from_fields(radii=[fibre_radius], class_ids=[STATIC]),
                       static=True)
        stream.log("/fibres/moving", rr.LineStrips3D.from_fields(radii=[fibre_radius], show_labels=False),
                   static=True)
        stream.log("/sphere", rr.Points3D.from_fields(radii=[info["sphere_radius"]],
                                                      colors=[SPHERE_COLOUR]), static=True)
        stream.log("/sphere/path", rr.LineStrips3D.from_fields(radii=[0.015], colors=[PATH_COLOUR]),
                   static=True)
        stream.log("/contacts", rr.Points3D.from_fields(radii=[max(0.03, 1.5 * fibre_radius)],
                                                        colors=[CONTACT_COLOUR]), static=True)
        stream.log("/contacts/forces", rr.Arrows3D.from_fields(radii=[0.012], colors=[FORCE_COLOUR]),
                   static=True)
        for name, (label, colour) in METRICS.items():
            stream.log(f"/metrics/{name}", rr.SeriesLines(names=label, colors=colour, widths=2.0),
                       static=True)
        width, depth, height = info["column"]
        corners = np.array([[0, 0], [width, 0], [width, depth], [0, depth], [0, 0]], np.float32)
        stream.log("/column", rr.LineStrips3D(
            [np.column_stack([corners, np.full(5, z, np.float32)]) for z in (0.0, height)]
            + [[[x, y, 0.0], [x, y, height]] for x, y in corners[:4]],
            radii=0.01, colors=COLUMN_COLOUR), static=True)
        self._info = info
        self._extremes = {name: (math.inf, -math.inf) for name in METRICS}
        if self._live:       # a live viewer needs the layout now; a file gets it at the end
            self._send_blueprint()

    def _send_blueprint(self) -> None:
        info = self._info
        self.stream.send_blueprint(
            default_blueprint(info["column"], info["sphere_start"],
                              ranges=metric_ranges(self._extremes), play=info.get("play", "playing")),
            make_active=False, make_default=True)   # as save(path, default_blueprint=...)

    def frames(self, batch: list) -> None:
        for time, event, rows in batch:
            self.frame(time, event, rows)

    def frame(self, time: float, event: int, rows: list) -> None:
        """rows: (entity, length, {field: array}) logged at (time, event)."""
        for entity, length, values in rows:
            self._buffers.setdefault(entity, _Columns()).add(time, event, length, values)
            name = entity[len("/metrics/"):]
            if name in self._extremes:
                low, high = self._extremes[name]
                value = float(values["scalars"][0])
                self._extremes[name] = (min(low, value), max(high, value))
        self._frames += 1
        if (self._frames % FLUSH_FRAMES == 0
                or wallclock.perf_counter() - self._last_flush > self._flush_seconds):
            self.flush()

    def flush(self) -> None:
        rr, stream = self._rr, self.stream
        archetypes = (("strips", rr.LineStrips3D), ("positions", rr.Points3D),
                      ("vectors", rr.Arrows3D), ("scalars", rr.Scalars))
        for entity, buffer in self._buffers.items():
            lengths = np.asarray(buffer.lengths)
            values = {name: np.concatenate(rows) for name, rows in buffer.fields.items()}
            index = values.pop("fibre_index", None)
            kind = next(kind for name, kind in archetypes if name in values)
            columns = list(kind.columns(**values).partition(lengths))
            if index is not None:
                columns += list(rr.DynamicArchetype.columns(
                    _FIBRE_INDEX, components={"fibre_index": index}).partition(lengths))
            stream.send_columns(entity, indexes=[
                rr.TimeColumn("sim_time", duration=np.asarray(buffer.times)),
                rr.TimeColumn("event", sequence=np.asarray(buffer.events, np.int64))],
                columns=columns)
        self._buffers = {}
        self._last_flush = wallclock.perf_counter()

    def finish(self, summary: dict | None) -> None:
        self.flush()
        if not self._live and self._info is not None:
            self._send_blueprint()
        if summary is not None:
            self.stream.log("/summary", self._rr.TextDocument(json.dumps(summary, indent=2),
                                                              media_type="text/plain"), static=True)
        problem = None
        try:    # a live viewer that went away must not hang the run (nor lose the file's footer)
            self.stream.flush(timeout_sec=LIVE_FLUSH_TIMEOUT if self._live else 1e38)
        except Exception as error:  # noqa: BLE001 - the SDK raises RuntimeError on gRPC failures
            problem = str(error).strip().splitlines()[0] if str(error).strip() else repr(error)
        self.stream.disconnect()
        if problem:
            raise RuntimeError(f"live stream: {problem}")


class _NoPandas:
    """Import hook for the writer process: pyarrow imports pandas, when installed, on its first
    conversion (about 0.3 s of CPU); nothing the writer calls needs it."""

    def find_spec(self, name, path=None, target=None):
        if name == "pandas" or name.startswith("pandas."):
            raise ImportError("pandas is not used by the recording writer")
        return None


def _writer_main() -> int:
    """Child process: run a _Writer on pickled messages from stdin (until EOF)."""
    import pickle
    import sys

    if "pandas" not in sys.modules:
        sys.meta_path.insert(0, _NoPandas())

    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # Ctrl-C stops the run; keep what arrived
    source = sys.stdin.buffer
    path, live = pickle.load(source)
    try:
        writer = _Writer(path, live)
    except OSError as error:
        sys.stderr.write(f"{error.strerror}\n")
        return 1
    finished = False
    try:
        while not finished:
            try:
                message = pickle.load(source)
            except EOFError:
                break
            writer.handle(message)
            finished = message[0] == "finish"
        if not finished:      # the simulation's process went away: keep what arrived (no summary)
            writer.finish(None)
    except Exception as error:  # noqa: BLE001 - one line for the Recorder's warning
        sys.stderr.write(f"{type(error).__name__}: {error}\n")
        return 1
    return 0


class _ChildWriter:
    """A _Writer in a child process: messages are pickled here and written by a thread."""

    def __init__(self, path: str | None, live: str | None):
        import pickle
        import queue
        import subprocess
        import sys
        import threading

        import tempfile

        self._pickle = pickle
        self._errors = tempfile.TemporaryFile()
        package_root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [package_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self.process = subprocess.Popen(
            [sys.executable, "-c", "import os, sys, tfibre.record as r; code = r._writer_main(); "
             "sys.stderr.flush(); os._exit(code)"],
            stdin=subprocess.PIPE, stderr=self._errors, env=env)
        self._queue: queue.Queue = queue.Queue()
        self._dead = False
        self._thread = threading.Thread(target=self._send, daemon=True)
        self._thread.start()
        self._put((path, live))

    def _put(self, message) -> None:
        self._queue.put(self._pickle.dumps(message, protocol=self._pickle.HIGHEST_PROTOCOL))

    def _send(self) -> None:
        pipe = self.process.stdin
        while True:
            data = self._queue.get()
            if data is None:
                break
            try:
                pipe.write(data)
            except (BrokenPipeError, OSError):      # the writer died: drop what comes
                self._dead = True
                break
        try:
            pipe.close()
        except OSError:
            pass

    def handle(self, message: tuple) -> None:
        if not self._dead:
            self._put(message)

    def close(self, timeout: float = 600.0) -> str | None:
        """Wait for the child to finish; an error message, or None."""
        self._queue.put(None)
        self._thread.join(timeout)
        try:
            self.process.wait(timeout=timeout)
        except Exception as error:  # noqa: BLE001 - a hung writer must not hang the run
            self.process.kill()
            return f"the recording writer did not finish ({error})"
        self._errors.seek(0)
        errors = self._errors.read()
        self._errors.close()
        if self.process.returncode != 0:
            lines = errors.decode(errors="replace").strip().splitlines()
            return lines[-1] if lines else f"the recording writer exited with {self.process.returncode}"
        return None


class _InProcessWriter:
    """A _Writer in this process; the first error stops it (the run goes on) and is reported."""

    def __init__(self, path: str | None, live: str | None):
        self._writer = _Writer(path, live)
        self._error = None

    def handle(self, message: tuple) -> None:
        if self._error is None:
            try:
                self._writer.handle(message)
            except Exception as error:  # noqa: BLE001 - a failed recording must not stop the run
                self._error = f"{type(error).__name__}: {error}"

    def close(self, timeout: float = 0.0) -> str | None:
        return self._error


class Recorder:
    """Observer that writes a tfibre recording (see the module docstring for the layout).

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
        writer = _InProcessWriter
        if background:
            writer = _ChildWriter
        try:
            self._writer = writer(self.path, live)
        except OSError:     # no child process here (e.g. no interpreter to start): in-process
            self._writer = _InProcessWriter(self.path, live)
        self.written = f"streamed live to {live}" if live else None   # printed by `tfibre run`

    # -- observer protocol
    def start(self, model, state) -> None:
        from .observables import measurement_window

        n = model.fibre_count
        self._model = model
        self.fibre_count = n
        self._fibre_radius = float(0.5 / model.aspect_ratio)
        self.force_scale = 1.0 / float(model.sphere_weight)
        self._height = float(model.column_size[2])
        self._window = measurement_window(self._height)
        self._writer.handle(("start", {
            "fibre_count": n, "fibre_radius": self._fibre_radius,
            "sphere_radius": float(0.5 * model.sphere_diameter),
            "column": [float(v) for v in model.column_size], "force_scale": self.force_scale,
            "frame_interval": self.frame_interval, "scene": model.scene.to_toml(),
            "sphere_start": [float(v) for v in state.sphere_position], "play": self.play}))
        self._active = np.zeros(n, bool)         # in /fibres/moving at the last frame
        self._moved = np.ones(n, bool)           # moved since the last frame (all: first frame)
        self._events = 0
        self._pairs_seen = None
        self._keys = np.zeros(0, np.int64)        # sorted keys of the contact pairs
        self._keys = self._contact_keys(state)
        self._info = None
        self._speed = float(np.linalg.norm(model.free_fall_velocity))
        self._start_z = float(state.sphere_position[2])
        self._previous = (float(state.time), float(state.sphere_position[2]))
        self._crossings = [None, None]            # times the centre reached the window top, bottom
        self._last_frame = None                   # (time, events, position)
        self._history = []                        # (time, events) of the last frames
        self._cluster_keys = None                 # the contact keys self._cluster belongs to
        self._batch = []                          # frames not yet handed to the writer
        self._last_handoff = wallclock.perf_counter()
        self._had_contacts = False
        self._next_frame = 0.0
        self._frame(model, state)

    def step(self, model, state, info) -> None:
        if len(info.moving):
            self._moved[np.asarray(info.moving, np.int64)] = True
        self._count_events(state)
        self._info = info
        self._track_window(state)
        if state.time + 1e-12 >= self._next_frame:
            self._frame(model, state)

    def finish(self, model, state, summary) -> None:
        self._count_events(state)
        if self._last_frame is None or state.time > self._last_frame[0]:
            self._frame(model, state)
        self._hand_off()
        self._writer.handle(("finish", summary))
        self.error = self._writer.close()
        if self.error:
            import sys
            sys.stderr.write(f"tfibre: warning: the recording failed: {self.error}\n")

    # -- helpers
    def _count_events(self, state) -> None:
        """Contact changes (pairs made or broken) since the last call."""
        keys = self._contact_keys(state)
        if keys is not self._keys:
            self._events += int(np.setxor1d(keys, self._keys, assume_unique=True).size)
            self._keys = keys

    def _contact_keys(self, state) -> np.ndarray:
        """Sorted keys of the active contact pairs (the same array while the contacts are unchanged)."""
        pairs = state.contacts.pairs
        if self._pairs_seen is pairs:
            return self._keys
        self._pairs_seen = pairs
        n = self.fibre_count
        keys = np.unique((pairs[:, 0] + 1) * (n + 2) + (pairs[:, 1] + 1)) if len(pairs) else \
            np.zeros(0, np.int64)
        return self._keys if np.array_equal(keys, self._keys) else keys

    def _track_window(self, state) -> None:
        """Times the centre first reaches the window's top and bottom (linear within a step,
        as observables.crossing_time)."""
        t1, z1 = float(state.time), float(state.sphere_position[2])
        t0, z0 = self._previous
        self._previous = (t1, z1)
        for slot, depth in enumerate(self._window):
            level = self._height - depth
            if self._crossings[slot] is None and z1 <= level:
                fraction = (z0 - level) / (z0 - z1) if z0 > z1 else 1.0
                self._crossings[slot] = t0 + fraction * (t1 - t0)

    def _running_cd(self, time: float, z: float) -> float:
        """1 / mean speed so far: over the window once 0.5 L inside it, else from the start."""
        (top, bottom), (t_top, t_bottom) = self._window, self._crossings
        if t_bottom is not None and t_top is not None:
            return (t_bottom - t_top) / (bottom - top)
        depth = self._height - z
        if t_top is not None and depth - top >= CD_MIN_WINDOW:
            return (time - t_top) / (depth - top)
        fall = self._start_z - z
        return time / fall if fall > 1e-9 else math.nan

    def _frame(self, model, state) -> None:
        from .constraints import contact_geometry
        from .state import SPHERE

        time = float(state.time)
        self._next_frame = (math.floor(time / self.frame_interval + 1e-9) + 1) * self.frame_interval
        event = self._events
        rows = []
        if self._cluster_keys is not self._keys:       # the contacts changed: recompute
            self._cluster = state.contacts.sphere_cluster()
            self._cluster_keys = self._keys
        cluster = self._cluster
        active = np.zeros(model.fibre_count, bool)
        active[cluster] = True
        pairs = state.contacts.pairs
        touching = pairs[pairs[:, 0] == SPHERE, 1] if len(pairs) else np.zeros(0, np.int64)

        # fibres: the static chunks whose content changed, and the cluster
        changed = np.flatnonzero((self._moved & ~active) | (active ^ self._active))
        for chunk in np.unique(changed // CHUNK):
            lo, hi = chunk * CHUNK, min((chunk + 1) * CHUNK, model.fibre_count)
            indices = np.arange(lo, hi)[~active[lo:hi]]
            rows.append((f"/fibres/static/{chunk}", len(indices), {
                "strips": _segments(state.centres[indices], state.directions[indices]),
                "fibre_index": indices.astype(np.int32)}))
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

        # contacts and their normal forces
        count = len(state.contacts)
        if count or self._had_contacts:
            points = vectors = np.zeros((0, 3), np.float32)
            if count:
                _, lam, normal, _ = contact_geometry(model, state, np.arange(count))
                fibre = pairs[:, 1]
                points = (state.centres[fibre] + lam[:, 1:2] * state.directions[fibre])
                force = self._contact_forces(pairs, model.fibre_count)
                vectors = (-normal * (force * self.force_scale)[:, None]).astype(np.float32)
                points = points.astype(np.float32)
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
        speed = (float(np.linalg.norm(self._info.sphere_velocity)) if self._info is not None
                 else self._speed)
        metrics = {"sphere_speed": speed,
                   "running_cd": self._running_cd(time, float(state.sphere_position[2])),
                   "contacting_fibres": float(cluster.size),
                   "events_per_time": rate}
        for name, value in metrics.items():
            if math.isfinite(value):
                rows.append((f"/metrics/{name}", 1, {"scalars": np.array([value])}))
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

    def _contact_forces(self, pairs: np.ndarray, n: int) -> np.ndarray:
        """Normal force of each active contact in the last step (0 for contacts made since)."""
        force = np.zeros(len(pairs))
        info = self._info
        if info is None or len(info.force_pairs) == 0:
            return force
        known_pairs = np.asarray(info.force_pairs).reshape(-1, 2)
        known = (known_pairs[:, 0] + 1) * (n + 2) + known_pairs[:, 1] + 1
        keys = (pairs[:, 0] + 1) * (n + 2) + pairs[:, 1] + 1
        order = np.argsort(known)
        slot = np.minimum(np.searchsorted(known[order], keys), len(known) - 1)
        hit = known[order][slot] == keys
        force[hit] = np.asarray(info.forces, np.float64)[order][slot[hit]]
        return np.maximum(force, 0.0)


def contact_points(model, state) -> np.ndarray:
    """(K, 3) contact points on body b (the fibre) of every active contact."""
    from .constraints import contact_geometry

    rows = np.arange(len(state.contacts))
    if rows.size == 0:
        return np.zeros((0, 3), np.float32)
    _, lam, _, _ = contact_geometry(model, state, rows)
    fibre = state.contacts.pairs[:, 1]
    return (state.centres[fibre] + lam[:, 1:2] * state.directions[fibre]).astype(np.float32)


# ---------------------------------------------------------------- reading

class _Recording:
    """A loaded tfibre recording: its chunk store and static data."""

    def __init__(self, path: str):
        import rerun.chunk as rc

        self.path = str(path)
        if not os.path.exists(self.path):
            raise RecordingError("no such file")
        if not os.path.isfile(self.path):
            raise RecordingError("not a file")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            try:
                reader = rc.RrdReader(self.path)
                entries = [e for e in reader.recordings() if e.application_id == APPLICATION_ID]
                others = {e.application_id for e in reader.recordings()}
                if not entries:
                    if others:
                        raise RecordingError(
                            f"a Rerun recording, but not a tfibre one (application "
                            f"{', '.join(sorted(map(repr, others)))})")
                    raise RecordingError("truncated or empty: no recording inside")
                self.entry = entries[0]
                self.store = reader.stream(store=self.entry).collect()
            except RecordingError:
                raise
            except (RuntimeError, ValueError, OSError) as error:
                text = str(error)
                if "Not an RRD file" in text or "too small" in text:
                    raise RecordingError("not a Rerun recording (.rrd)") from None
                if "not found" in text:
                    raise RecordingError("no such file") from None
                detail = text.split(": ", 1)[-1]
                raise RecordingError(f"truncated or corrupt recording ({detail})") from None
        self.footer = not any("no footer" in str(w.message) for w in caught)
        static = self.store.reader(None, contents=["/scene", "/summary", "/__properties/tfibre"])
        row = _first_row(static.to_arrow_table())
        self.scene_toml = _text(row, "/scene:TextDocument:text")
        properties = {key.split(":")[-1]: value for key, value in row.items()
                      if key.startswith("property:tfibre:")}
        if self.scene_toml is None:
            raise RecordingError("a Rerun recording, but not a tfibre one (no /scene)")
        if "format" not in properties:
            raise RecordingError(f"a tfibre recording in an older layout (before format {FORMAT}); "
                                 f"record the run again")
        if _scalar(properties["format"]) != FORMAT:
            raise RecordingError(f"a tfibre recording in layout format {_scalar(properties['format'])}; "
                                 f"this tfibre reads format {FORMAT}")
        summary = _text(row, "/summary:TextDocument:text")
        if summary is None:
            raise RecordingError("truncated: the run's summary is missing (a recording cut "
                                 "short, or of a run that was interrupted)")
        try:
            self.summary = json.loads(summary)
        except json.JSONDecodeError:
            raise RecordingError("corrupt: the summary is not JSON") from None
        self.properties = {key: _scalar(value) for key, value in properties.items()}
        self.fibre_count = int(self.properties["fibre_count"])
        sphere = self.store.reader("sim_time", contents=["/sphere"]).to_arrow_table()
        self.sphere_times = _durations(sphere)
        self.sphere_positions = _points(sphere, "/sphere:Points3D:positions", len(self.sphere_times))
        if self.sphere_times.size == 0:
            raise RecordingError("truncated: no frames")

    @property
    def duration(self) -> float:
        return float(self.sphere_times[-1] * 1e-9)


def _scalar(value):
    return value[0] if isinstance(value, list) and len(value) == 1 else value


def _first_row(table) -> dict:
    if table.num_rows == 0:
        return {}
    return {name: table.column(name)[0].as_py() for name in table.column_names}


def _text(row: dict, column: str):
    value = row.get(column)
    if isinstance(value, list):
        value = value[0] if value else None
    return value


def _durations(table) -> np.ndarray:
    """int64 nanoseconds of the sim_time column."""
    import pyarrow as pa

    return table.column("sim_time").combine_chunks().cast(pa.int64()).to_numpy(zero_copy_only=False)


def _flat(value, width: int) -> np.ndarray:
    """A nested Arrow list scalar flattened to (M, width) float64 (empty when null)."""
    if value is None or not value.is_valid:
        return np.zeros((0, width))
    array = value.values
    while hasattr(array, "flatten") and not _is_primitive(array):
        array = array.flatten()
    return np.asarray(array.to_numpy(zero_copy_only=False), np.float64).reshape(-1, width)


def _is_primitive(array) -> bool:
    import pyarrow as pa

    return not (pa.types.is_list(array.type) or pa.types.is_fixed_size_list(array.type)
                or pa.types.is_large_list(array.type))


def _ints(value) -> np.ndarray:
    if value is None or not value.is_valid:
        return np.zeros(0, np.int64)
    return np.asarray(value.values.to_numpy(zero_copy_only=False), np.int64)


def _points(table, column: str, rows: int) -> np.ndarray:
    """(rows, 3): the first point of each row (nan where a row has none)."""
    if column not in table.column_names:
        return np.full((rows, 3), np.nan)
    col = table.column(column).combine_chunks()
    if col.null_count == 0:
        flat = col.flatten().flatten().to_numpy(zero_copy_only=False)
        if flat.size == 3 * rows:             # one point per row (always, for /sphere)
            return np.asarray(flat, np.float64).reshape(rows, 3)
    out = np.full((rows, 3), np.nan)
    for i in range(rows):
        point = _flat(col[i], 3)
        if len(point):
            out[i] = point[0]
    return out


def _nanoseconds(time: float) -> int:
    return int(round(float(time) * 1e9))


def _open(path: str) -> "_Recording":
    """Load a recording; every failure is a RecordingError with a one-line reason."""
    try:
        return _Recording(path)
    except RecordingError:
        raise
    except Exception as error:  # noqa: BLE001 - whatever the SDK raises on a damaged file
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise RecordingError(f"unreadable recording ({first})") from None


def read_frames(path: str, times) -> list:
    """The recorded state at each time in `times` (latest-at: the last frame at or before it).

    Returns one tfibre.render.Frame per time, with contact_forces, metrics and event filled.
    Float data come back at float32 precision. Raises RecordingError for a
    missing, foreign or truncated file and ValueError for a negative time.
    """
    from .render import Frame

    times = [float(t) for t in times]
    for t in times:
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"time {t:g} is outside the recording (times are >= 0)")
    recording = _open(path)
    n = recording.fibre_count
    query = np.array([_nanoseconds(t) for t in times], np.int64)
    frame_times = recording.sphere_times
    # snap each request to the frame at or before it (the first frame for earlier times)
    slot = np.maximum(np.searchsorted(frame_times, query, side="right") - 1, 0)
    snapped = frame_times[slot]
    unique = np.unique(snapped)
    table = recording.store.reader(
        "sim_time", contents=["/fibres/**", "/sphere/**", "/contacts/**", "/metrics/**"],
        fill_latest_at=True, using_index_values=unique).to_arrow_table()
    rows = {int(t): i for i, t in enumerate(_durations(table))}
    names = table.column_names
    static_chunks = sorted({name.split(":")[0] for name in names
                            if name.startswith("/fibres/static/")})
    props = recording.properties
    column = np.asarray(props.get("column", [np.nan] * 3), np.float64)
    force_scale = float(props.get("force_scale", 1.0))
    frames = []
    for request, snap, index in zip(times, snapped, slot):
        i = rows[int(snap)]
        segments = np.full((n, 2, 3), np.nan)
        in_cluster = np.zeros(n, bool)
        touching = np.zeros(n, bool)
        for entity in static_chunks + ["/fibres/moving"]:
            strips_col = f"{entity}:LineStrips3D:strips"
            if strips_col not in names:
                continue
            strips = _flat(table.column(strips_col)[i], 6).reshape(-1, 2, 3)
            fibres = _ints(table.column(f"{entity}:{_FIBRE_INDEX}:fibre_index")[i])
            if len(strips) != len(fibres):
                raise RecordingError(f"corrupt: {entity} has {len(strips)} strips and "
                                     f"{len(fibres)} fibre indices")
            segments[fibres] = strips
            if entity == "/fibres/moving" and len(fibres):
                classes = _ints(table.column(f"{entity}:LineStrips3D:class_ids")[i])
                in_cluster[fibres] = True
                touching[fibres[classes == TOUCHING]] = True
        if n and np.isnan(segments[:, 0, 0]).any():
            missing = int(np.isnan(segments[:, 0, 0]).sum())
            raise RecordingError(f"corrupt: {missing} of {n} fibres missing at t = {snap * 1e-9:g}")
        contacts = _flat(_cell(table, "/contacts:Points3D:positions", i), 3)
        vectors = _flat(_cell(table, "/contacts/forces:Arrows3D:vectors", i), 3)
        forces = (np.linalg.norm(vectors, axis=1) / force_scale if len(vectors) == len(contacts)
                  else np.zeros(len(contacts)))
        metrics = {}
        for name in METRICS:
            value = _cell(table, f"/metrics/{name}:Scalars:scalars", i)
            values = _ints_or_floats(value)
            metrics[name] = float(values[0]) if len(values) else math.nan
        event = _cell(table, "event", i)
        values = {
            "time": snap * 1e-9, "segments": segments, "fibre_radius": float(props["fibre_radius"]),
            "sphere_centre": recording.sphere_positions[index].copy(),
            "sphere_radius": float(props["sphere_radius"]), "in_cluster": in_cluster,
            "touching": touching, "path": recording.sphere_positions[:index + 1].copy(),
            "contacts": contacts, "column": column, "contact_forces": forces,
            "metrics": metrics, "event": int(event.as_py()) if event is not None and event.is_valid else 0,
        }
        frames.append(Frame(**values))
    return frames


def _cell(table, column: str, row: int):
    return table.column(column)[row] if column in table.column_names else None


def _ints_or_floats(value) -> np.ndarray:
    if value is None or not value.is_valid:
        return np.zeros(0)
    return np.asarray(value.values.to_numpy(zero_copy_only=False), np.float64)


def inspect_recording(path: str) -> dict:
    """Scene TOML, duration, frame count and summary of a tfibre recording (RecordingError if bad)."""
    recording = _open(path)
    summary = recording.summary
    return {
        "path": recording.path,
        "size_bytes": os.path.getsize(recording.path),
        "recording_id": recording.entry.recording_id,
        "format": int(recording.properties["format"]),
        "scene_name": (summary.get("scene", {}).get("scene", {}).get("name")),
        "scene": recording.scene_toml,
        "fibre_count": recording.fibre_count,
        "duration": recording.duration,
        "frames": int(recording.sphere_times.size),
        "frame_interval": float(recording.properties.get("frame_interval", math.nan)),
        "footer": recording.footer,
        "summary": summary,
    }


def format_inspection(info: dict) -> str:
    """The text `tfibre inspect` prints: the scene, duration, frame count and summary."""
    summary = info["summary"]
    events = summary.get("events", {})

    def show(value, digits=4):
        return "n/a" if value is None else f"{value:.{digits}f}"

    lines = [
        f"{info['path']}: tfibre recording (format {info['format']}), "
        f"{info['size_bytes'] / 1e6:.2f} MB",
        f"  scene {info['scene_name']!r}, {info['fibre_count']} fibres, seed {summary.get('seed')}",
        f"  duration {info['duration']:.4f} L/U0, {info['frames']} frames "
        f"(output.frame_interval = {info['frame_interval']:g})",
        f"  status {summary.get('status')}" + (f": {summary['message']}" if summary.get("message") else ""),
        f"  drag coefficient C_d      {show(summary.get('drag_coefficient'))}",
        f"  mean contacting fibres    {show(summary.get('mean_contacting_fibres'), 3)}",
        f"  fell {summary.get('fall_distance', math.nan):.2f} L in {summary.get('sim_time', math.nan):.2f} "
        f"L/U0, {summary.get('steps')} steps, events " + ", ".join(f"{k} {v}" for k, v in events.items()),
        f"  wall time {summary.get('wall_seconds', math.nan):.2f} s, tfibre {summary.get('version')}",
        "",
        "scene:",
        info["scene"].rstrip(),
    ]
    return "\n".join(lines)
