"""The Python API: load a scene, run it with observers, read recordings and sweep tables back.

Everything the command line does goes through these functions (cli.py only
parses arguments and prints), so the two cannot drift. Units as everywhere in
tfibre: lengths in fibre lengths L, times in L/U0 (U0 = 1: the isolated
sphere's Stokes speed), forces divided by the viscosity.

    >>> import tfibre
    >>> summary = tfibre.run(tfibre.load_scene("default", {"column.height": 20}))
    >>> summary.completed, round(summary.drag_coefficient, 4)
    (True, 1.0029)
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping, Sequence

import numpy as np

from .scene import Scene, SceneError, load_scene


# ---------------------------------------------------------------- summaries

_ADDED_LATER = {"lcp_pivots": None, "locked_projections": None}   # summary keys newer than tfibre 0.1.0's first recordings
_OPTIONAL_SECTIONS = ("friction", "hydrodynamics", "monolayer")   # keys a summary has only when its scene has that physics


@dataclass(frozen=True, eq=False)
class Summary:
    """The result of one realization: the summary JSON as a typed object (to_dict() gives the JSON).

    status "completed" (else "stalled", "event_limit", "solver_failed", "wall_limit",
    "interrupted", with a message); drag_coefficient C_d = 1/U_ave over the depth window
    [10 L, height - 5 L] (None unless completed); mean_contacting_fibres over
    the same window (None unless completed); fall_distance [L]; sim_time
    [L/U0]; events: counts by kind (contact_made_sphere_fibre,
    contact_made_fibre_fibre, broken_by_force, broken_by_sliding_off,
    broken_parallel, side_contact_reached_end, end_contact_became_side);
    wall_seconds [s] of the event loop; max_drift_correction and
    max_sphere_rise [L]; path_samples (S, 4) rows [t, x, y, z] every
    output.sample_interval; speed_profile {"depth_bin": L, "speeds": mean
    downward speed [U0] per depth bin from the column top, None where not crossed};
    friction (only with physics.friction > 0, else None and absent from the JSON):
    {solves, newton_iterations_max, gauss_seidel_fallbacks, stick_to_slip, slip_to_stick};
    hydrodynamics (only with physics.hydrodynamics, else None and absent): {pair_computations,
    pair_blocks, stresslet_factorizations, refinement_sweeps_max, pair_seconds};
    monolayer (only with scene.kind = "monolayer", else None and absent): {initial_nematic_order,
    and for a completed run mode_fractions {free_fall, rolling, blocked}, blockages,
    mean_blockage_time [L/U0]} (observables.mode_statistics), and lubrication (None when
    physics.lubrication_gap is 0): {gap, started, ended_opening, ended_with_contact,
    ended_by_solve, held_at_end, largest_bundle, steps_with_links} (lubrication.Lubrication.summary).
    Two summaries are equal when their JSON is.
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
    locked_projections: int | None   # drift projections ended on jammed contacts (None: before 0.1.x counted them)
    path_samples: np.ndarray
    speed_profile: dict
    friction: dict | None = None
    hydrodynamics: dict | None = None
    monolayer: dict | None = None

    @property
    def completed(self) -> bool:
        return self.status == "completed"

    @classmethod
    def from_dict(cls, data: Mapping) -> "Summary":
        """From the summary JSON; a key this type does not know is an error (ValueError)."""
        values = {**_ADDED_LATER, **{key: None for key in _OPTIONAL_SECTIONS}, **dict(data)}
        names = {f.name for f in dataclasses.fields(cls)}
        if set(values) - names:
            raise ValueError(f"summary keys {sorted(set(values) - names)} are not fields of tfibre.Summary")
        if names - set(values):
            raise ValueError(f"summary lacks the keys {sorted(names - set(values))}")
        values["path_samples"] = np.asarray(values["path_samples"], np.float64).reshape(-1, 4)
        return cls(**{f.name: values[f.name] for f in dataclasses.fields(cls)})

    def to_dict(self) -> dict:
        """The summary JSON (the same dict, key for key, that `tfibre run` writes; a summary
        read from an older file gains lcp_pivots = None and locked_projections = None)."""
        out = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        out["path_samples"] = self.path_samples.tolist()
        for key in _OPTIONAL_SECTIONS:
            if out[key] is None:
                del out[key]
        return out

    def __eq__(self, other) -> bool:
        return isinstance(other, Summary) and self.to_dict() == other.to_dict()

    __hash__ = None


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
               progress: bool = False, checkpoint: str | None = None):
    """A ready-to-run engine.Simulation of `scene` with its observers (see `run`).

    The Simulation is built (and the scene's initial configuration checked)
    before the recording file is created. Raises SceneError for a bad scene,
    OSError for a recording or checkpoint that cannot be created, and
    CheckpointError (a ValueError) where `checkpoint` names an existing file:
    a checkpoint of this scene is continued with `resume`, never overwritten."""
    from .engine import Simulation
    from .files import check_writable

    if not isinstance(scene, Scene):
        scene = load_scene(scene)
    checkpoint = checkpoint if checkpoint is not None else scene.output.checkpoint
    if checkpoint:
        _refuse_existing_checkpoint(checkpoint, scene)
        check_writable(checkpoint)
    observers = list(observers)
    if callback is not None:
        observers.append(Callback(callback))
    sim = Simulation(scene, observers=observers, progress=progress)
    record = record if record is not None else scene.output.recording
    if record or live:
        from .record import Recorder
        sim.observers.insert(0, Recorder(record or None, scene.output.frame_interval, live=live))
    if checkpoint:
        from .checkpoint import Checkpointer
        sim.checkpoint = Checkpointer(checkpoint, scene.output.checkpoint_interval)
    return sim


def _refuse_existing_checkpoint(path: str, scene: Scene) -> None:
    import os

    from .checkpoint import CheckpointError, check_scene, read_header

    if not os.path.lexists(path):
        return
    header = read_header(path)                  # CheckpointError: not one, or not ours to continue
    check_scene(path, header, scene)           # CheckpointError: another scene's
    raise CheckpointError(f"{path}: a checkpoint of this scene at t = {header['time']:.4f} exists: "
                          f"continue it with `tfibre resume {path}`, or remove it")


def resumed_simulation(checkpoint: str, *, observers: Iterable = (), callback: Callable | None = None,
                       progress: bool = False):
    """(Simulation, header) continued from the checkpoint file `checkpoint`, which it goes on
    writing; its Recorder (if it had one) continues the same recording file. `observers`
    and `callback` start at the checkpoint's state. CheckpointError (a ValueError, one
    line) for a file that cannot be continued; OSError for a missing recording."""
    from .checkpoint import Checkpointer, load

    header, sim = load(checkpoint)
    sim.observers += list(observers) + ([Callback(callback)] if callback is not None else [])
    sim.progress = progress
    sim.checkpoint = Checkpointer(checkpoint, sim.scene.output.checkpoint_interval)
    return sim, header


def resume(checkpoint: str, *, observers: Iterable = (), callback: Callable | None = None,
           summary_path: str | None = None, progress: bool = False) -> Summary:
    """Continue the run saved in the checkpoint file `checkpoint` to its end (see `run`) and
    return its Summary: the same, bit for bit (wall_seconds aside: it adds up), as the run
    that was never stopped. The summary goes to `summary_path` (default: where the original
    run wrote it)."""
    sim, header = resumed_simulation(checkpoint, observers=observers, callback=callback, progress=progress)
    return finish(sim, summary_path or header["summary_path"] or None)


@contextlib.contextmanager
def _stop_on_signals(sim):
    """While the run lasts, SIGINT and SIGTERM ask it to stop cleanly after the current step
    (status "interrupted": a last checkpoint, the summary, a readable recording); a second
    one stops it at once (KeyboardInterrupt). Only in the main thread, where Python allows it."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def request_stop(number, frame):
        if sim.stop_request is not None:
            raise KeyboardInterrupt
        sim.stop_request = number

    previous = {number: signal.signal(number, request_stop) for number in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for number, handler in previous.items():
            signal.signal(number, handler)


def finish(sim, summary_path: str | None = None) -> Summary:
    """Run a Simulation to its end; write the summary JSON atomically to `summary_path`
    (default: the scene's output.summary; "" or None there: no file). The path's folder is
    checked before the run (OSError if it cannot hold the file). SIGINT or SIGTERM during the
    run stops it cleanly (status "interrupted"; sim.stop_request is the signal's number)."""
    from .files import check_writable, write_json_atomic

    summary_path = summary_path or sim.scene.output.summary
    if summary_path:
        check_writable(summary_path)
    if sim.checkpoint is not None:
        sim.checkpoint.summary_path = summary_path or ""
    with _stop_on_signals(sim):
        summary = sim.run()
    if summary_path:
        write_json_atomic(summary_path, summary)
    return Summary.from_dict(summary)


def run(scene: Scene | str | Mapping | None = None, *, observers: Iterable = (),
        callback: Callable | None = None, record: str | None = None, live: str | None = None,
        summary_path: str | None = None, progress: bool = False, checkpoint: str | None = None) -> Summary:
    """Run one realization to its end and return its Summary.

    scene: a Scene, or anything load_scene takes. observers: objects with
    start(model, state), step(model, state, report) and finish(model, state,
    summary) (tfibre.render.Snapshots, tfibre.render.Video, your own).
    callback: f(report, state) after every step, in order (report: a
    tfibre.state.StepReport, valid during the call). record: a .rrd path
    (default: the scene's output.recording); live: a Rerun viewer URL
    (tfibre.record.live_url). summary_path: also write the summary JSON there,
    atomically (default: the scene's output.summary). progress: a progress bar
    on stderr for runs over 3 s. checkpoint: a file to save the run in every
    output.checkpoint_interval of sim time and when it is interrupted (default: the
    scene's output.checkpoint; see tfibre.checkpoint and `resume`).
    """
    sim = simulation(scene, observers=observers, callback=callback, record=record, live=live,
                     progress=progress, checkpoint=checkpoint)
    return finish(sim, summary_path)


# ---------------------------------------------------------------- recordings

@dataclass(frozen=True)
class RecordingData:
    """A recording read back as NumPy arrays (float32 precision for positions).

    path: the file; times (F,): frame times [L/U0]; sphere_path (F, 3) [L];
    contact_changes (F,): contacts made or broken up to each frame (the
    recording's `event` timeline: it holds counts per frame, not a list of
    events; the contacts themselves are in each frame, frame_at(t).contacts and
    .contact_forces); metrics: {name: (F,)} sphere_speed [U0], running_cd,
    contacting_fibres, events_per_time [1/(L/U0)]; scene: the resolved scene
    TOML; summary: the run's Summary; fibre_count: N.
    """
    path: str
    times: np.ndarray
    sphere_path: np.ndarray
    contact_changes: np.ndarray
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
    """What `tfibre inspect` prints: {"path", "size_bytes", "recording_id", "format",
    "scene_name", "scene" (TOML), "fibre_count", "duration" [L/U0], "frames",
    "frame_interval" [L/U0], "footer" (False: the file was cut short), "summary"}."""
    from .record import inspect_recording as inspect
    return inspect(path)


def render_recording(path: str, times: Sequence[float], out: str, view=None) -> list:
    """Draw the recording's state at each of `times` [L/U0] (the latest frame at or before
    it) into one PNG of side-by-side panels at `out`; returns the Frames drawn. view: a
    tfibre.View (default: the xz plane, the whole column, 480 x 800 pixels per panel)."""
    return render_sources([path], times, out, view)


def initial_frame(scene) -> tuple:
    """(Frame, label) of a scene's initial configuration, without running it: the label is
    'nL^2 = 2  S = 0.041' in a monolayer (S: the placement's 2-D nematic order, section 7.2),
    'nL^3 = 0.5' in 3-D. scene: anything load_scene takes."""
    from .render import frame_from_state
    from .state import initial_state

    model, state = initial_state(load_scene(scene))
    frame = frame_from_state(model, state)
    concentration = f"{model.scene.fibres.concentration:g}"
    if not model.scene.monolayer:
        return frame, f"nL^3 = {concentration}"
    from .monolayer import nematic_order_2d
    order = float(nematic_order_2d(state.directions[:, [0, 2]])) if model.fibre_count else 0.0
    return frame, f"nL^2 = {concentration}  S = {order:.3f}"


def is_recording_source(source) -> bool:
    """Whether a render source is a recording (a path ending in .rrd) rather than a scene."""
    return isinstance(source, (str, os.PathLike)) and os.fspath(source).endswith(".rrd")


def render_sources(sources: Sequence, times: Sequence[float] | None, out: str, view=None,
                   overrides=()) -> list:
    """One PNG at `out` of side-by-side panels, source by source: a recording (a path ending
    in .rrd) at each of `times` [L/U0], a scene (a TOML file, a built-in name, a dict or a
    Scene, with `overrides` as load_scene's) at its initial configuration (only t = 0: it is
    not run). Returns the Frames drawn. Raises ValueError for a scene asked for t > 0 or a
    recording without times, SceneError for a bad scene, RecordingError for a bad recording."""
    from .record import read_frames
    from .render import View, frame_label, render_panels, write_png

    frames, labels = [], []
    for source in sources:
        if is_recording_source(source):
            if not times:
                raise ValueError(f"{os.fspath(source)}: a recording needs --time (the sim times to draw)")
            try:
                drawn = read_frames(os.fspath(source), times)
            except ValueError as error:          # RecordingError is one: name the file
                raise type(error)(f"{os.fspath(source)}: {error}") from None
            frames += drawn
            labels += [frame_label(frame) for frame in drawn]
            continue
        if times and any(time != 0.0 for time in times):
            name = os.fspath(source) if isinstance(source, (str, os.PathLike)) else "a scene"
            raise ValueError(f"{name}: a scene is drawn at its start only (--time 0); record a run "
                             "(tfibre run SCENE --record FILE.rrd) to draw later times")
        frame, label = initial_frame(load_scene(source, overrides))
        frames.append(frame)
        labels.append(label)
    write_png(out, render_panels(frames, view or View(), labels))
    return frames


# ---------------------------------------------------------------- sweeps

def run_sweep(path: str, *, scheduler: str | None = None, workers: int | None = None,
              progress: bool = False):
    """Run (or resume) the sweep file at `path`: local worker processes (`workers`, default
    the file's sweep.workers, else the CPU count) or a dask.distributed `scheduler` address.
    Returns a tfibre.sweep.SweepReport: total, skipped, ran, completed, incomplete, missing,
    failures {job: message}, tables {"results", "points", "profiles": CSV paths}, sweep."""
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
        if cells and all(c in ("true", "false") for c in cells):
            columns[name] = np.array([c == "true" for c in cells])
            continue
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


def scenes() -> dict:
    """Built-in scene name -> its one-line description (what `tfibre scenes` lists)."""
    from .scene import builtin_scenes
    return builtin_scenes()


def live_url(address: str | None = None, check: bool = True) -> str:
    """The gRPC URL of a Rerun viewer (None: this machine's default port; HOST:PORT; a
    rerun+http:// URL); with `check`, RecordingError (a ValueError) when none listens."""
    from .record import check_live, live_url as url_of
    url = url_of(address or None)
    if check:
        check_live(url)
    return url


def __getattr__(name):      # the render observers and view, loaded on first use
    if name in ("View", "Snapshots", "Video"):
        from . import render
        return getattr(render, name)
    raise AttributeError(f"module 'tfibre.api' has no attribute {name!r}")


__all__ = ["Scene", "SceneError", "Summary", "RecordingData", "Callback", "load_scene", "run",
           "simulation", "finish", "resume", "resumed_simulation", "scenes", "live_url", "read_recording", "inspect_recording", "render_recording", "render_sources", "initial_frame", "run_sweep",
           "read_table"]
