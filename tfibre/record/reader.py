"""Reading recordings back: frames at given times, and what a recording holds."""

from __future__ import annotations

import json
import math
import os
import warnings

import numpy as np


from .layout import (_FIBRE_INDEX, APPLICATION_ID, FORMAT, METRICS, PLANE_ONLY_METRICS, SLIDE_COLOUR, TOUCHING, RecordingError,
                     speeds_from_colours)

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
    from ..render import Frame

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
        speed = np.zeros(n) if props.get("hydrodynamics") else None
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
            if speed is not None and entity != "/fibres/moving" and len(fibres):
                colours = _cell(table, f"{entity}:LineStrips3D:colors", i)
                packed = _ints_or_floats(colours).astype(np.uint32) if colours is not None else np.zeros(0, np.uint32)
                if len(packed) == len(fibres):
                    speed[fibres] = speeds_from_colours((packed >> 24) & 0xFF)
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
        friction = sliding = None
        if props.get("friction"):
            arrows = _flat(_cell(table, "/contacts/friction:Arrows3D:vectors", i), 3)
            friction = (np.linalg.norm(arrows, axis=1) / force_scale if len(arrows) == len(contacts)
                        else np.zeros(len(contacts)))
            colours = _cell(table, "/contacts:Points3D:colors", i)
            packed = _ints_or_floats(colours).astype(np.uint32) if colours is not None else np.zeros(0, np.uint32)
            red = (packed >> 24) & 0xFF
            sliding = (red == SLIDE_COLOUR[0]) if len(packed) == len(contacts) else np.zeros(len(contacts), bool)
        metrics = {}
        for name in METRICS:
            if name in PLANE_ONLY_METRICS and f"/metrics/{name}:Scalars:scalars" not in table.column_names:
                continue                       # not a monolayer recording
            value = _cell(table, f"/metrics/{name}:Scalars:scalars", i)
            values = _ints_or_floats(value)
            metrics[name] = float(values[0]) if len(values) else math.nan
        event = _cell(table, "event", i)
        values = {
            "time": snap * 1e-9, "segments": segments, "fibre_radius": float(props["fibre_radius"]),
            "sphere_centre": recording.sphere_positions[index].copy(),
            "sphere_radius": float(props["sphere_radius"]), "in_cluster": in_cluster,
            "touching": touching, "path": recording.sphere_positions[:index + 1].copy(),
            "contacts": contacts, "column": column, "contact_forces": forces, "speed": speed,
            "contact_friction": friction, "contact_sliding": sliding,
            "metrics": metrics, "event": int(event.as_py()) if event is not None and event.is_valid else 0,
        }
        frames.append(Frame(**values))
    return frames


def read_timeline(path: str) -> dict:
    """Every frame's time, sphere centre, contact-change count and metrics, as arrays.

    Returns {"times": (F,) [L/U0], "sphere_path": (F, 3) [L], "contact_changes": (F,),
    "metrics": {name: (F,)}, "scene": TOML text, "summary": dict, "fibre_count": N}.
    RecordingError for a bad file."""
    recording = _open(path)
    sphere = recording.store.reader("sim_time", contents=["/sphere"]).to_arrow_table()
    events = (np.asarray(sphere.column("event").combine_chunks().to_numpy(zero_copy_only=False), np.int64)
              if "event" in sphere.column_names else np.zeros(recording.sphere_times.size, np.int64))
    table = recording.store.reader("sim_time", contents=["/metrics/**"], fill_latest_at=False,
                                   using_index_values=recording.sphere_times).to_arrow_table()
    rows = {int(t): i for i, t in enumerate(_durations(table))}
    metrics = {}
    for name in METRICS:
        column = f"/metrics/{name}:Scalars:scalars"
        if name in PLANE_ONLY_METRICS and column not in table.column_names:
            continue                           # not a monolayer recording
        values = np.full(recording.sphere_times.size, np.nan)
        if column in table.column_names:
            for k, t in enumerate(recording.sphere_times):
                if int(t) in rows:
                    cell = _ints_or_floats(table.column(column)[rows[int(t)]])
                    if len(cell):
                        values[k] = cell[0]
        metrics[name] = values
    return {"times": recording.sphere_times * 1e-9, "sphere_path": recording.sphere_positions.copy(),
            "contact_changes": events, "metrics": metrics, "scene": recording.scene_toml,
            "summary": recording.summary, "fibre_count": recording.fibre_count}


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

