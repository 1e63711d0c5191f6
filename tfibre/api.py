"""The Python API: load a scene, run it with observers, read recordings and sweep tables back.

Everything the command line does goes through these functions (cli.py only
parses arguments and prints), so the two cannot drift. Units as everywhere in
tfibre: lengths in fibre lengths L, times in L/U0 (U0 = 1: the isolated
sphere's Stokes speed), forces divided by the viscosity.

    >>> import tfibre
    >>> scene = tfibre.load_scene("default", {"column.height": 16})
    >>> summary = tfibre.run(scene)
    >>> summary.completed, summary.drag_coefficient > 1.0
    (True, True)
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from .scene import Scene, SceneError, load_scene


# ---------------------------------------------------------------- summaries

_ADDED_LATER = {"lcp_pivots": None}   # summary keys newer than tfibre 0.1.0's first recordings


@dataclass(frozen=True)
class Summary:
    """The result of one realization: the summary JSON as a typed object (to_dict() gives the JSON).

    drag_coefficient C_d = 1/U_ave over the depth window [10 L, height - 5 L]
    (None unless completed); mean_contacting_fibres over the same window;
    fall_distance [L]; sim_time [L/U0]; events: contact events by kind;
    path_samples (S, 4) rows [t, x, y, z]; speed_profile: mean downward speed
    [U0] per depth bin (None where not crossed).
    """
    version: str
    status: str
    message: str
    scene: dict
    seed: int
    fibre_count: int
    drag_coefficient: float | None
    mean_contacting_fibres: float | None
    fall_distance: float
    sim_time: float
    events: dict
    steps: int
    wall_seconds: float
    max_drift_correction: float
    max_sphere_rise: float
    grid_rebins: int
    lcp_pivots: int | None       # None in summaries written before it was counted
    path_samples: np.ndarray
    speed_profile: dict

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    @classmethod
    def from_dict(cls, data: Mapping) -> "Summary":
        """From the summary JSON; a key this type does not know is an error (ValueError)."""
        values = {**_ADDED_LATER, **dict(data)}
        unknown = set(values) - {f.name for f in dataclasses.fields(cls)}
        if unknown:
            raise ValueError(f"summary keys {sorted(unknown)} are not fields of tfibre.Summary")
        values["path_samples"] = np.asarray(values["path_samples"], np.float64).reshape(-1, 4)
        return cls(**{f.name: values[f.name] for f in dataclasses.fields(cls)})

    def to_dict(self) -> dict:
        """The summary JSON (the same dict, key for key, that `tfibre run` writes)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["path_samples"] = self.path_samples.tolist()
        return out


# ---------------------------------------------------------------- running

class Callback:
    """Observer wrapping a function called with each step's report: f(report, state)."""

    def __init__(self, function: Callable):
        self.function = function

    def start(self, model, state) -> None:
        pass

    def step(self, model, state, report) -> None:
        self.function(report, state)

    def finish(self, model, state, summary) -> None:
        pass


def simulation(scene: Scene | str | Mapping | None = None, *, observers: Iterable = (),
               callback: Callable | None = None, record: str | None = None, live: str | None = None,
               progress: bool = False):
    """A ready-to-run engine.Simulation of `scene` with its observers (see `run`).

    The Simulation is built (and the scene's initial configuration checked)
    before the recording file is created. Raises SceneError for a bad scene
    and OSError for a recording that cannot be created."""
    from .engine import Simulation

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    observers = list(observers)
    if callback is not None:
        observers.append(Callback(callback))
    sim = Simulation(scene, observers=observers, progress=progress)
    record = record if record is not None else scene.output.recording
    if record or live:
        from .record import Recorder
        sim.observers.insert(0, Recorder(record or None, scene.output.frame_interval, live=live))
    return sim


def finish(sim, summary_path: str | None = None) -> Summary:
    """Run a Simulation to its end; write the summary JSON to `summary_path` (atomically) if given."""
    from .files import write_json_atomic

    summary = sim.run()
    if summary_path:
        write_json_atomic(summary_path, summary)
    return Summary.from_dict(summary)


def run(scene: Scene | str | Mapping | None = None, *, observers: Iterable = (),
        callback: Callable | None = None, record: str | None = None, live: str | None = None,
        summary_path: str | None = None, progress: bool = False) -> Summary:
    """Run one realization to its end and return its Summary.

    scene: a Scene, or anything load_scene takes. observers: objects with
    start(model, state), step(model, state, report) and finish(model, state,
    summary) (tfibre.render.Snapshots, tfibre.render.Video, your own).
    callback: f(report, state) after every step, in order (report: a
    tfibre.state.StepReport, valid during the call). record: a .rrd path
    (default: the scene's output.recording); live: a Rerun viewer URL
    (tfibre.record.live_url). summary_path: also write the summary JSON there,
    atomically. progress: a progress bar on stderr for runs over 3 s.
    """
    sim = simulation(scene, observers=observers, callback=callback, record=record, live=live,
                     progress=progress)
    return finish(sim, summary_path)


# ---------------------------------------------------------------- recordings

@dataclass(frozen=True)
class RecordingData:
    """A recording read back as NumPy arrays (float32 precision for positions).

    times (F,): frame times [L/U0]; sphere_path (F, 3) [L]; events (F,): contact
    changes (made or broken) up to each frame; metrics: {name: (F,) values};
    scene: the resolved scene TOML; summary: the run's Summary.
    """
    path: str
    times: np.ndarray
    sphere_path: np.ndarray
    events: np.ndarray
    metrics: dict
    scene: str
    summary: Summary
    fibre_count: int

    def fibres_at(self, time: float) -> tuple[np.ndarray, np.ndarray]:
        """(centres (N, 3), unit directions (N, 3)) at the latest frame at or before `time`."""
        frame = self.frame_at(time)
        centres = frame.segments.mean(axis=1)
        directions = frame.segments[:, 1] - frame.segments[:, 0]
        return centres, directions / np.linalg.norm(directions, axis=1, keepdims=True)

    def frame_at(self, time: float):
        """The tfibre.render.Frame at the latest frame at or before `time`."""
        from .record import read_frames
        return read_frames(self.path, [time])[0]


def read_recording(path: str) -> RecordingData:
    """Read a tfibre recording (RecordingError, a ValueError, for a bad file)."""
    from .record.reader import read_timeline

    timeline = read_timeline(path)
    return RecordingData(path=str(path), summary=Summary.from_dict(timeline.pop("summary")), **timeline)


def inspect_recording(path: str) -> dict:
    """Scene, duration, frame count and summary of a recording (what `tfibre inspect` prints)."""
    from .record import inspect_recording as inspect
    return inspect(path)


def render_recording(path: str, times: Sequence[float], out: str, view=None) -> list:
    """Draw the recording's state at `times` into one PNG of side-by-side panels; the frames drawn."""
    from .record import read_frames
    from .render import View, render_panels, write_png

    frames = read_frames(path, times)
    write_png(out, render_panels(frames, view or View()))
    return frames


# ---------------------------------------------------------------- sweeps

def run_sweep(path: str, *, scheduler: str | None = None, workers: int | None = None,
              progress: bool = False):
    """Run (or resume) the sweep file at `path`; returns a tfibre.sweep.SweepReport."""
    from .sweep import load_sweep, run_sweep as run_loaded

    return run_loaded(load_sweep(path), scheduler=scheduler, workers=workers, progress=progress)


def read_table(path: str, *, as_frame: bool | None = None):
    """A sweep table (results.csv, points.csv, profiles.csv) as {column: array}, or a pandas
    DataFrame (as_frame True; None: when pandas is installed). Numbers become float64
    (empty cells nan), other columns stay strings."""
    import csv

    with open(path, newline="", encoding="utf-8") as handle:
        rows = list(csv.reader(handle))
    if not rows:
        raise ValueError(f"{path}: empty table")
    header, body = rows[0], rows[1:]
    columns = {}
    for index, name in enumerate(header):
        cells = [row[index] if index < len(row) else "" for row in body]
        try:
            columns[name] = np.array([float(c) if c != "" else np.nan for c in cells], np.float64)
        except ValueError:
            columns[name] = np.array(cells, dtype=object)
    if as_frame is None:
        import importlib.util
        as_frame = importlib.util.find_spec("pandas") is not None
    if as_frame:
        import pandas
        return pandas.DataFrame(columns)
    return columns


__all__ = ["Scene", "SceneError", "Summary", "RecordingData", "Callback", "load_scene", "run",
           "simulation", "finish", "read_recording", "inspect_recording", "render_recording", "run_sweep",
           "read_table"]
