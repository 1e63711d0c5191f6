"""Writing: every Rerun call that makes a recording, in a child process or in-process."""

from __future__ import annotations

import json
import os
import time as wallclock
from dataclasses import dataclass, field

import numpy as np


from ..render import CLUSTER_COLOUR, PATH_COLOUR, SPHERE_COLOUR, TOUCHING_COLOUR  # one palette
from .layout import (_FIBRE_INDEX, APPLICATION_ID, CHUNK, CLUSTER, COLUMN_COLOUR, CONTACT_COLOUR,
                     FIBRE_COLOUR, FORCE_COLOUR, FORMAT, FRICTION_COLOUR, METRICS, PLANE, PLANE_ENTITIES,
                     PLANE_ONLY_METRICS, STATIC, TOUCHING, default_blueprint, metric_ranges)

FLUSH_FRAMES = 200                  # the writer sends buffered frames at least this often ...
FLUSH_SECONDS = 2.0                 # ... or after this much wall time (a file) ...
LIVE_FLUSH_SECONDS = 0.25           # ... (a live viewer)
LIVE_FLUSH_TIMEOUT = 30.0           # the end of a live stream waits this long for the viewer [s]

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
        self._plane_height = None        # the column height of a monolayer recording (its /plane copy)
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
            force_scale=info["force_scale"], frame_interval=info["frame_interval"],
            friction=bool(info.get("friction", False)), hydrodynamics=bool(info.get("hydrodynamics", False))))
        stream.log("/scene", rr.TextDocument(info["scene"], media_type="text/plain"), static=True)
        stream.log("/fibres", rr.AnnotationContext([
            (STATIC, "static fibre", FIBRE_COLOUR),
            (CLUSTER, "in the sphere's cluster", CLUSTER_COLOUR),
            (TOUCHING, "touching the sphere", TOUCHING_COLOUR)]), static=True)
        for chunk in range(info.get("chunks", max(1, -(-info["fibre_count"] // CHUNK)))):
            stream.log(f"/fibres/static/{chunk}",
                       rr.LineStrips3D.from_fields(radii=[fibre_radius], class_ids=[STATIC]),
                       static=True)
        stream.log("/fibres/moving", rr.LineStrips3D.from_fields(radii=[fibre_radius], show_labels=False),
                   static=True)
        stream.log("/sphere", rr.Points3D.from_fields(radii=[info["sphere_radius"]],
                                                      colors=[SPHERE_COLOUR]), static=True)
        stream.log("/sphere/path", rr.LineStrips3D.from_fields(radii=[0.015], colors=[PATH_COLOUR]),
                   static=True)
        # with friction the colours are per contact and frame (static ones would override them)
        contact_colours = {} if info.get("friction") else {"colors": [CONTACT_COLOUR]}
        stream.log("/contacts", rr.Points3D.from_fields(radii=[max(0.03, 1.5 * fibre_radius)],
                                                        **contact_colours), static=True)
        stream.log("/contacts/forces", rr.Arrows3D.from_fields(radii=[0.012], colors=[FORCE_COLOUR]),
                   static=True)
        if info.get("friction"):
            stream.log("/contacts/friction", rr.Arrows3D.from_fields(radii=[0.012], colors=[FRICTION_COLOUR]),
                       static=True)
        monolayer = bool(info.get("monolayer", False))
        for name, (label, colour) in METRICS.items():
            if monolayer or name not in PLANE_ONLY_METRICS:
                stream.log(f"/metrics/{name}", rr.SeriesLines(names=label, colors=colour, widths=2.0),
                           static=True)
        width, depth, height = info["column"]
        corners = np.array([[0, 0], [width, 0], [width, depth], [0, depth], [0, 0]], np.float32)
        stream.log("/column", rr.LineStrips3D(
            [np.column_stack([corners, np.full(5, z, np.float32)]) for z in (0.0, height)]
            + [[[x, y, 0.0], [x, y, height]] for x, y in corners[:4]],
            radii=0.01, colors=COLUMN_COLOUR), static=True)
        self._info = info
        self._plane_height = float(height) if monolayer else None
        if monolayer:
            self._start_plane(info)
        if self._live:       # a live viewer needs the layout now; a file gets it at the end
            self._send_blueprint()

    def _start_plane(self, info: dict) -> None:
        """The static styles of the monolayer's 2-D copy (/plane), as of the 3-D entities."""
        rr, stream = self._rr, self.stream
        fibre_radius = info["fibre_radius"]
        stream.log(f"{PLANE}/fibres", rr.AnnotationContext([
            (STATIC, "static fibre", FIBRE_COLOUR),
            (CLUSTER, "in the sphere's cluster", CLUSTER_COLOUR),
            (TOUCHING, "touching the sphere", TOUCHING_COLOUR)]), static=True)
        for chunk in range(info.get("chunks", max(1, -(-info["fibre_count"] // CHUNK)))):
            stream.log(f"{PLANE}/fibres/static/{chunk}",
                       rr.LineStrips2D.from_fields(radii=[fibre_radius], class_ids=[STATIC]), static=True)
        stream.log(f"{PLANE}/fibres/moving", rr.LineStrips2D.from_fields(radii=[fibre_radius], show_labels=False),
                   static=True)
        stream.log(f"{PLANE}/sphere", rr.Points2D.from_fields(radii=[info["sphere_radius"]],
                                                              colors=[SPHERE_COLOUR]), static=True)
        stream.log(f"{PLANE}/sphere/path", rr.LineStrips2D.from_fields(radii=[0.015], colors=[PATH_COLOUR]),
                   static=True)
        stream.log(f"{PLANE}/contacts", rr.Points2D.from_fields(radii=[max(0.03, 1.5 * fibre_radius)],
                                                                colors=[CONTACT_COLOUR]), static=True)
        stream.log(f"{PLANE}/contacts/forces", rr.Arrows2D.from_fields(radii=[0.012], colors=[FORCE_COLOUR]),
                   static=True)
        width, _, height = info["column"]
        stream.log(f"{PLANE}/column", rr.LineStrips2D(
            [[[0.0, 0.0], [width, 0.0], [width, height], [0.0, height], [0.0, 0.0]]],
            radii=0.01, colors=COLUMN_COLOUR), static=True)

    def _plane_columns(self, entity: str, values: dict, lengths: np.ndarray):
        """(entity, columns) of the 2-D copy of a spatial row set, or None: points (x, y, z)
        go to (x, height - z), vectors (vx, vy, vz) to (vx, -vz)."""
        if self._plane_height is None or not entity.startswith(PLANE_ENTITIES) or entity == "/column":
            return None
        rr, height = self._rr, self._plane_height

        def flat(points):
            points = np.asarray(points, np.float32)
            return np.stack([points[..., 0], height - points[..., 2]], axis=-1)

        if "strips" in values:
            columns = rr.LineStrips2D.columns(strips=flat(values["strips"]), **{
                key: values[key] for key in ("class_ids",) if key in values})
        elif "vectors" in values:
            vectors = np.asarray(values["vectors"], np.float32)
            columns = rr.Arrows2D.columns(origins=flat(values["origins"]),
                                          vectors=np.stack([vectors[:, 0], -vectors[:, 2]], axis=-1))
        elif "positions" in values:
            columns = rr.Points2D.columns(positions=flat(values["positions"]))
        else:
            return None
        return PLANE + entity, list(columns.partition(lengths))

    def _send_blueprint(self, extremes: dict | None = None) -> None:
        info = self._info
        self.stream.send_blueprint(
            default_blueprint(info["column"], info["sphere_start"],
                              ranges=metric_ranges(extremes or {}), play=info.get("play", "playing"),
                              monolayer=bool(info.get("monolayer", False))),
            make_active=False, make_default=True)   # as save(path, default_blueprint=...)

    def resume(self, info: dict, prefix: str, until: float, frames: int) -> None:
        """Continue a recording: the static data again, then every temporal row of the
        recording `prefix` up to sim time `until` [L/U0] (the frames a checkpoint has seen:
        `frames` of them, checked)."""
        import pyarrow.compute as pc
        import rerun.chunk as rc

        self.start(info)
        reader = rc.RrdReader(prefix)
        entry = next(e for e in reader.recordings() if e.application_id == APPLICATION_ID)
        limit = _duration_ns(until)
        kept_frames = 0
        for chunk in reader.stream(store=entry).to_chunks():
            if chunk.is_static:
                continue           # sent again by start; a summary of an interrupted run is dropped
            batch = chunk.to_record_batch()
            times = batch.column(batch.schema.get_field_index("sim_time")).cast("int64")
            mask = pc.less_equal(times, limit)
            count = pc.sum(mask).as_py() or 0
            if count == 0:
                continue
            if count < batch.num_rows:
                batch = batch.filter(mask)
            if chunk.entity_path == "/sphere":
                kept_frames += count
            self.stream.send_chunks(rc.Chunk.from_record_batch(batch))
        if kept_frames != frames:
            raise RuntimeError(f"{prefix} holds {kept_frames} of the {frames} frames up to "
                               f"t = {until:.6g} that the checkpoint needs")

    def sync(self) -> None:
        """Everything handed over so far on disk (or sent to the viewer)."""
        self.flush()
        self.stream.flush(timeout_sec=LIVE_FLUSH_TIMEOUT if self._live else 1e38)

    def frames(self, batch: list) -> None:
        for time, event, rows in batch:
            self.frame(time, event, rows)

    def frame(self, time: float, event: int, rows: list) -> None:
        """rows: (entity, length, {field: array}) logged at (time, event)."""
        for entity, length, values in rows:
            self._buffers.setdefault(entity, _Columns()).add(time, event, length, values)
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
            indexes = [rr.TimeColumn("sim_time", duration=np.asarray(buffer.times)),
                       rr.TimeColumn("event", sequence=np.asarray(buffer.events, np.int64))]
            stream.send_columns(entity, indexes=indexes, columns=columns)
            plane = self._plane_columns(entity, values, lengths)
            if plane is not None:
                stream.send_columns(plane[0], indexes=indexes, columns=plane[1])
        self._buffers = {}
        self._last_flush = wallclock.perf_counter()

    def finish(self, summary: dict | None, extremes: dict | None = None) -> None:
        """The rest of the frames, the blueprint (metric axes from each metric's (min, max)
        in `extremes`), the summary (None: none), and the file's footer."""
        self.flush()
        if not self._live and self._info is not None:
            self._send_blueprint(extremes)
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


def _duration_ns(seconds: float) -> int:
    """A sim time as the integer nanoseconds of a `sim_time` row (as rr.TimeColumn stores it)."""
    return int((np.asarray([seconds], np.float64) * 1e9).astype("timedelta64[ns]").astype(np.int64)[0])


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
    signal.signal(signal.SIGTERM, signal.SIG_IGN)  # so does SIGTERM (to a process group)
    acknowledgements = os.dup(1)                   # one byte per "sync" done; anything a library
    os.dup2(2, 1)                                  # prints goes to stderr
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
            if message[0] == "sync":
                os.write(acknowledgements, b"1")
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
        package_root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [package_root] + ([env["PYTHONPATH"]] if env.get("PYTHONPATH") else []))
        self.process = subprocess.Popen(
            [sys.executable, "-c", "import os, sys, tfibre.record.writer as w; code = w._writer_main(); "
             "sys.stderr.flush(); os._exit(code)"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self._errors, env=env)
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
                if self._queue.empty():      # nothing more to batch: let the child have it now
                    pipe.flush()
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

    def sync(self) -> None:
        """Return once the child has written everything handed over so far (RuntimeError if
        it has died)."""
        self.handle(("sync",))
        if self._dead or self.process.stdout.read(1) != b"1":
            self._dead = True
            raise RuntimeError(f"the recording writer died ({self._stderr_tail()})")

    def _stderr_tail(self) -> str:
        self._errors.seek(0)
        lines = self._errors.read().decode(errors="replace").strip().splitlines()
        self._errors.seek(0, 2)
        return lines[-1] if lines else "no message"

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

    def sync(self) -> None:
        """Everything handed over so far written (RuntimeError if the recording has failed)."""
        self.handle(("sync",))
        if self._error is not None:
            raise RuntimeError(self._error)

    def close(self, timeout: float = 0.0) -> str | None:
        return self._error


