"""Checkpoints: a running Simulation saved atomically, and continued bit for bit.

A checkpoint holds the whole time-varying state of one realization (the
engine.Simulation with its State, contacts, counters, trajectory, broad-phase
grid, LCP warm start and stall bookkeeping) and the state of its Recorder,
pickled, behind a header that names the format, the tfibre version, a digest
of tfibre's source and the scene. Continuing it runs exactly the steps the
uninterrupted run would have run, so the summary (all but wall_seconds) and
the recording read back equal, bit for bit.

A checkpoint is written every ``output.checkpoint_interval`` of sim time (at the
end of the first step at or after each multiple), when the run is stopped by
SIGINT or SIGTERM (status ``interrupted``) or by ``numerics.max_wall_seconds``,
and removed when the run completes. It is refused (CheckpointError, one line)
when it was written by another tfibre version or another build of its source
(the steps could differ), or when it belongs to another scene than the one it
is asked to continue. Checkpoints are pickles: open only ones you wrote.

Observers other than the Recorder (snapshots, videos, callbacks) are not
saved: a continued run starts them afresh at the checkpoint's state.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
import pickle
import tempfile
from dataclasses import dataclass

MAGIC = "tfibre-checkpoint"
FORMAT = 1
RESUMABLE = ("running", "interrupted", "wall_limit")   # statuses a checkpoint may hold


class CheckpointError(ValueError):
    """A checkpoint that cannot be continued here (one line: the file and why)."""


@functools.lru_cache(maxsize=1)
def source_digest() -> str:
    """12 hex digits of the bytes of every .py file of this tfibre (a checkpoint is only
    continued by the code that wrote it)."""
    root = os.path.dirname(os.path.abspath(__file__))
    digest = hashlib.sha256()
    for folder, subfolders, files in sorted(os.walk(root)):
        subfolders.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(folder, name)
                digest.update(os.path.relpath(path, root).encode())
                with open(path, "rb") as stream:
                    digest.update(stream.read())
    return digest.hexdigest()[:12]


def scene_identity(scene) -> dict:
    """The scene as a checkpoint compares it: every key except the output paths
    (a continued run may write its summary, recording and checkpoint elsewhere)."""
    data = scene.to_dict()
    data["output"] = {key: value for key, value in data["output"].items()
                      if key not in ("recording", "summary", "checkpoint")}
    return data


@dataclass
class Checkpointer:
    """Writes a Simulation's checkpoint to `path` every `interval` of sim time [L/U0]."""
    path: str
    interval: float
    summary_path: str = ""       # where the run writes its summary (a continued run does too)
    next_time: float = 0.0
    written: int = 0             # checkpoints written by this process

    def __post_init__(self):
        if not (self.interval > 0.0 and math.isfinite(self.interval)):
            raise ValueError(f"checkpoint interval {self.interval}: must be a positive time")

    def schedule(self, time: float) -> None:
        """The next checkpoint: the first multiple of the interval after `time`."""
        self.next_time = (math.floor(time / self.interval + 1e-9) + 1) * self.interval

    def due(self, time: float) -> bool:
        return time + 1e-12 >= self.next_time

    def write(self, simulation) -> None:
        """Save `simulation` (and its Recorder, synced to disk first) atomically."""
        save(self.path, simulation, summary_path=self.summary_path)
        self.written += 1
        self.schedule(simulation.state.time)


def _recorder_of(simulation):
    from .record import Recorder

    return next((o for o in simulation.observers if isinstance(o, Recorder)), None)


def save(path: str, simulation, summary_path: str = "") -> None:
    """Write the checkpoint of `simulation` to `path` atomically (temporary file, fsync, rename).

    The Recorder, if any, first hands its frames to its writer and waits until
    they are on disk, so the recording holds every frame the checkpoint has seen."""
    from . import __version__
    from .files import replace_atomic

    recorder = _recorder_of(simulation)
    if recorder is not None:
        recorder.sync()
    checkpointer = simulation.checkpoint
    header = {"magic": MAGIC, "format": FORMAT, "version": __version__, "source": source_digest(),
              "scene": scene_identity(simulation.scene), "scene_toml": simulation.scene.to_toml(),
              "time": float(simulation.state.time), "steps": simulation.steps,
              "status": simulation.status, "summary_path": summary_path,
              "recording": recorder.path if recorder is not None else "",
              "checkpoint_interval": None if checkpointer is None else checkpointer.interval}
    folder = os.path.dirname(os.path.abspath(path))
    handle, temporary = tempfile.mkstemp(prefix=".tmp-", suffix=".ckpt", dir=folder)
    try:
        os.chmod(temporary, 0o644)     # mkstemp makes it private
        with os.fdopen(handle, "wb") as stream:
            pickle.dump(header, stream, pickle.HIGHEST_PROTOCOL)
            # the body is pickled straight into the file: pickled to bytes first, a hydrodynamic
            # run's arrays (11.5 GB at nL^3 = 12) would be held twice
            _dump_body(stream, simulation, recorder)
        replace_atomic(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.remove(temporary)
        raise


def _dump_body(stream, simulation, recorder) -> None:
    """Pickle the Simulation (without its observers, checkpointer and stop request) and its
    Recorder into `stream`."""
    observers, checkpointer, stop = simulation.observers, simulation.checkpoint, simulation.stop_request
    simulation.observers, simulation.checkpoint, simulation.stop_request = [], None, None
    try:
        pickle.dump({"simulation": simulation, "recorder": recorder}, stream, pickle.HIGHEST_PROTOCOL)
    finally:
        # a SIGINT or SIGTERM that arrived while pickling set stop_request: keep it (restoring
        # the old None would lose the user's stop, and the run would go on to its end)
        arrived = simulation.stop_request
        simulation.observers, simulation.checkpoint = observers, checkpointer
        simulation.stop_request = stop if arrived is None else arrived


def read_header(path: str) -> dict:
    """The header of the checkpoint at `path` (CheckpointError if it is not one, or not
    continuable by this tfibre)."""
    from . import __version__

    with _opened(path) as stream:
        header = _load(stream, path)
    if not isinstance(header, dict) or header.get("magic") != MAGIC:
        raise CheckpointError(f"{path}: not a tfibre checkpoint")
    if header.get("format") != FORMAT:
        raise CheckpointError(f"{path}: checkpoint format {header.get('format')} "
                              f"(this tfibre reads format {FORMAT})")
    if header.get("version") != __version__:
        raise CheckpointError(f"{path}: written by tfibre {header.get('version')}, this is tfibre "
                              f"{__version__}: a checkpoint is continued only by the version that wrote it")
    if header.get("source") != source_digest():
        raise CheckpointError(f"{path}: written by another build of tfibre {__version__} (source "
                              f"{header.get('source')}, this is {source_digest()}): its steps could differ")
    if header.get("status") not in RESUMABLE:
        raise CheckpointError(f"{path}: holds a run that ended ({header.get('status')})")
    return header


def check_scene(path: str, header: dict, scene) -> None:
    """CheckpointError unless the checkpoint belongs to `scene` (output paths aside)."""
    if header["scene"] != scene_identity(scene):
        ours, theirs = scene_identity(scene), header["scene"]
        keys = [f"{section}.{key}" for section in ours for key in ours[section]
                if theirs.get(section, {}).get(key) != ours[section][key]]
        raise CheckpointError(f"{path}: a checkpoint of another scene "
                              f"({header['scene']['scene']['name']!r}; differs in "
                              f"{', '.join(keys[:4]) or 'its keys'})")


def load(path: str, scene=None):
    """(header, Simulation) from the checkpoint at `path`, with its Recorder (if it had one)
    among the observers, ready for `Simulation.run()` to continue; CheckpointError if the
    file cannot be continued (or belongs to another scene than `scene`)."""
    header = read_header(path)
    if scene is not None:
        check_scene(path, header, scene)
    with _opened(path) as stream:
        _load(stream, path)
        body = _load(stream, path)
    simulation = body["simulation"]
    simulation.observers = [body["recorder"]] if body["recorder"] is not None else []
    simulation.checkpoint = None
    simulation.stop_request = None
    return header, simulation


def _opened(path: str):
    try:
        return open(path, "rb")
    except FileNotFoundError:
        raise CheckpointError(f"{path}: no such checkpoint") from None
    except IsADirectoryError:
        raise CheckpointError(f"{path}: is a folder, not a checkpoint") from None
    except OSError as error:
        raise CheckpointError(f"{path}: {error.strerror}") from None


def _load(stream, path: str):
    try:
        return pickle.load(stream)
    except Exception:  # noqa: BLE001 - any unpickling failure is a damaged or foreign file
        raise CheckpointError(f"{path}: not a tfibre checkpoint, or truncated") from None
