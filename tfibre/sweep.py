"""Parameter sweeps: many realizations of a scene over a grid of scene keys.

A sweep file (TOML)::

    [sweep]
    base = "default"          # a built-in scene name, or a scene file (relative to this file)
    realizations = 10         # per grid point, >= 1
    seed = 1                  # base seed, >= 0
    output = "sweep-out"      # folder (relative to this file unless absolute)
    record = false            # also write one .rrd per realization
    workers = 4               # local worker processes (default: os.cpu_count())
    paired = false            # true: realization r has the same seed at every grid point

    [sweep.set]               # fixed overrides of the base scene
    "column.height" = 32

    [grid]                    # Cartesian product; the last key varies fastest
    "fibres.concentration" = [0.5, 1.0, 2.0]
    "sphere.diameter" = [0.2, 0.5]

Seeds: realization r of grid point p gets ``scene.seed = derive_seed(seed, p, r)``,
the first 64-bit word of ``numpy.random.SeedSequence(seed, spawn_key=(p, r))``
shifted right by one bit (an integer in [0, 2**63)). They depend only on the
sweep file, never on the order or the machine the realizations run on. With
``paired = true`` realization r of every point takes point 0's seed,
``derive_seed(seed, 0, r)``: the points start from the same random
configurations wherever the grid keys do not enter the placement (a
lubrication gap, a step size), so their differences can be taken
realization by realization (common random numbers); they then run realization
by realization (r = 0 at every point first), so a stopped sweep leaves whole sets.

One job is one realization, ``Simulation(scene).run()`` in a worker process
(a local process pool, or the workers of a dask.distributed cluster). The
submitting process writes each finished realization atomically to
``OUTPUT/realizations/p<point>-r<realization>-<hash>.json`` (the summary plus
its identifiers), where ``hash`` is a digest of the resolved scene (seed
included; output paths excluded; the contents of a ``fibres.configuration``
file included). A rerun skips realizations whose file exists, so a killed
sweep resumes where it stopped, and a changed sweep file never reuses a stale
result. At the end ``results.csv`` (one row per finished realization),
``points.csv`` (one row per grid point: counts, means with 90 % Student-t
intervals, entrance length, diffusivities) and ``profiles.csv`` (mean speed
against depth per point) are written, each atomically.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
import hashlib
import io
import itertools
import json
import math
import os
import sys
import uuid
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from .files import replace_atomic, write_atomic
from .scene import SECTIONS, SceneError, _show, builtin_scenes, load_scene, scene_from_dict

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = ["SweepError", "Job", "Sweep", "SweepReport", "derive_seed", "load_sweep",
           "run_realization", "run_sweep", "write_tables", "EVENT_KINDS"]

LEVEL = 0.9                 # confidence level of every interval in the tables
SWEEP_KEYS = ("base", "realizations", "seed", "output", "record", "workers", "paired", "set")
RESERVED = {
    "scene.seed": "it is derived per realization from sweep.seed",
    "output.recording": "the sweep writes recordings itself (use sweep.record)",
    "output.summary": "the sweep writes one result file per realization",
}
EVENT_KINDS = ("contact_made_sphere_fibre", "contact_made_fibre_fibre", "broken_by_force",
               "broken_by_sliding_off", "broken_parallel")
SUMMARY_COLUMNS = ("status", "message", "fibre_count", "drag_coefficient", "mean_contacting_fibres",
                   "fall_distance", "sim_time", "steps", *(f"events.{k}" for k in EVENT_KINDS),
                   "max_drift_correction", "max_sphere_rise", "wall_seconds", "version")


class SweepError(SceneError):
    """One-line, user-facing problem with a sweep file (or one of its scenes)."""


def derive_seed(base_seed: int, point: int, realization: int) -> int:
    """Seed of realization ``realization`` of grid point ``point``: an integer in [0, 2**63).

    ``SeedSequence(base_seed, spawn_key=(point, realization)).generate_state(1, uint64)[0] >> 1``:
    reproducible, independent of execution order, and distinct streams for distinct indices.
    """
    state = np.random.SeedSequence(base_seed, spawn_key=(point, realization)).generate_state(1, np.uint64)
    return int(state[0] >> np.uint64(1))


@dataclass(frozen=True)
class Job:
    """One realization: grid point index, realization index, seed, resolved scene and its digest."""

    point: int
    realization: int
    seed: int
    values: tuple            # the grid values of the point, in grid-key order
    scene: dict              # fully resolved scene (Scene.to_dict()), seed included
    digest: str              # hash of the scene (see scene_digest)

    @property
    def name(self) -> str:
        return f"p{self.point:04d}-r{self.realization:04d}-{self.digest}"


@dataclass(frozen=True)
class Sweep:
    """A parsed, validated sweep file."""

    path: str
    base: str
    realizations: int
    seed: int
    output: str               # absolute folder
    record: bool
    workers: int
    paired: bool              # every point's realization r has the same seed (point 0's)
    fixed: dict               # "section.key" -> value
    grid: dict                # "section.key" -> list of values
    points: tuple             # per point: tuple of grid values
    jobs: tuple = field(repr=False)

    @property
    def grid_keys(self) -> tuple:
        return tuple(self.grid)

    def result_path(self, job: Job) -> str:
        return os.path.join(self.output, "realizations", job.name + ".json")

    def recording_path(self, job: Job) -> str:
        return os.path.join(self.output, "recordings", f"p{job.point:04d}-r{job.realization:04d}.rrd")

    def checkpoint_path(self, job: Job) -> str:
        """Where a realization in progress saves itself (removed when it has a result)."""
        return os.path.join(self.output, "checkpoints", job.name + ".ckpt")


# ---------------------------------------------------------------- parsing

def _flatten(table: dict, where: str) -> dict:
    """{"section.key": v} from either quoted keys or dotted / nested tables."""
    out = {}
    for name, value in table.items():
        if isinstance(value, dict):
            for key, inner in value.items():
                if isinstance(inner, dict):
                    raise SweepError(f"{where}: {name}.{key}: too deeply nested (valid: \"section.key\" = value)")
                out[f"{name}.{key}"] = inner
        else:
            out[name] = value
    return out


def _check_key(name: str, where: str) -> tuple[str, str]:
    section, dot, key = name.partition(".")
    if not dot or "." in key:
        raise SweepError(f"{where}: {name!r}: not a scene key (valid: \"section.key\", e.g. \"fibres.concentration\")")
    if section not in SECTIONS:
        raise SweepError(f"{where}: {name}: unknown section (valid: {', '.join(SECTIONS)})")
    known = [f.name for f in dataclasses.fields(SECTIONS[section])]
    if key not in known:
        raise SweepError(f"{where}: {name}: unknown key (valid: {', '.join(known)})")
    if name in RESERVED:
        raise SweepError(f"{where}: {name}: cannot be set in a sweep: {RESERVED[name]}")
    return section, key


def _integer(table: dict, key: str, default: Any, minimum: int, where: str) -> int:
    value = table.get(key, default)
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise SweepError(f"{where}: sweep.{key} = {_show(value)}: not an integer >= {minimum} "
                         f"(valid: an integer >= {minimum})")
    return value


# numerics keys added after sweeps had stored results (the engine redesign): left out of the
# digest while at their defaults, which reproduce those results bit for bit, so stored
# realizations stay valid; any other value enters the digest.
LATER_NUMERICS = ("preset", "integrator", "max_wall_seconds", "break_rate", "parallel_limit", "end_margin", "event_window", "slide_samples",
                  "touch_tolerance", "touch_iterations", "lcp_regularization", "lcp_warm_start",
                  "projection_sweeps", "zero_step", "max_zero_steps", "moving_fibres",
                  "friction_iterations", "friction_tolerance", "hydro_intervals_near", "hydro_intervals_far",
                  "hydro_near_distance", "hydro_outer", "hydro_refresh", "hydro_tolerance",
                  "hydro_far_distance", "hydro_refresh_bands", "touch_curvature", "end_hysteresis",
                  "hydro_blas_threads")


def scene_digest(scene: dict) -> str:
    """12 hex digits identifying a resolved scene's result: every key except output paths and
    the checkpoint interval (and LATER_NUMERICS at their defaults), plus the bytes of a ``fibres.configuration`` file."""
    from .scene import START_HEIGHT_DEFAULT, Numerics

    data = json.loads(json.dumps(scene))
    data["output"] = {k: v for k, v in data["output"].items()
                      if k not in ("recording", "summary", "checkpoint", "checkpoint_interval")}
    defaults = Numerics()
    data["numerics"] = {k: v for k, v in data.get("numerics", {}).items()
                        if not (k in LATER_NUMERICS and v == getattr(defaults, k))}
    # a run stopped below the C_d window has the C_d and contact average of one run to the
    # bottom, bit for bit: the key stays out of the digest, and _read_result gives a sweep
    # that runs to the bottom no record of a run stopped early
    data["numerics"].pop("stop_after_window", None)
    if data.get("physics", {}).get("sphere_friction") == "auto":
        del data["physics"]["sphere_friction"]     # added with friction; "auto" keeps older results
    if data.get("physics", {}).get("lubrication_gap") == "auto" and data.get("scene", {}).get("kind") != "monolayer":
        del data["physics"]["lubrication_gap"]     # added with lubrication: "auto" is none in 3-D, as before
    # (in a monolayer "auto" is eps_0 = 2, new physics: it stays in the digest)
    if data.get("sphere", {}).get("start_height") == "auto":
        # the default since "auto" arrived: every sphere stored before it started (and "auto"
        # still starts it) START_HEIGHT_DEFAULT above the top, so it keeps that digest
        data["sphere"]["start_height"] = START_HEIGHT_DEFAULT
    digest = hashlib.sha256(json.dumps(data, sort_keys=True).encode())
    if scene["fibres"]["configuration"]:
        digest.update(_file_digest(scene["fibres"]["configuration"]))
    return digest.hexdigest()[:12]


@functools.lru_cache(maxsize=64)
def _file_digest(path: str) -> bytes:
    try:
        with open(path, "rb") as stream:
            return hashlib.sha256(stream.read()).digest()
    except OSError:
        return b""   # reported when the scene runs


def _relative_to(folder: str, name: str, value: Any) -> Any:
    """A relative fibres.configuration path is read relative to the sweep file."""
    if name == "fibres.configuration" and isinstance(value, str) and value and not os.path.isabs(value):
        return os.path.normpath(os.path.join(folder, value))
    return value


def _with(data: dict, overrides: dict) -> dict:
    data = json.loads(json.dumps(data))
    for name, value in overrides.items():
        section, key = name.split(".")
        data[section][key] = value
    return data


def load_sweep(path: str) -> Sweep:
    """Parse and validate a sweep file; every scene of the grid is validated (SweepError otherwise)."""
    path = os.fspath(path)
    _file_digest.cache_clear()   # configuration files may have changed since the last call
    if not os.path.isfile(path):
        raise SweepError(f"{path}: no such file (valid: a sweep TOML file)")
    try:
        with open(path, "rb") as stream:
            data = tomllib.load(stream)
    except tomllib.TOMLDecodeError as error:
        raise SweepError(f"{path}: not valid TOML: {error}") from None
    except OSError as error:
        raise SweepError(f"{path}: cannot read: {error.strerror or error}") from None
    for name in data:
        if name not in ("sweep", "grid"):
            raise SweepError(f"{path}: [{name}]: unknown table (valid: [sweep], [sweep.set], [grid])")
    table = data.get("sweep")
    if not isinstance(table, dict):
        raise SweepError(f"{path}: missing [sweep] table (valid: [sweep] with base, realizations, seed, output)")
    for name in table:
        if name not in SWEEP_KEYS:
            raise SweepError(f"{path}: sweep.{name}: unknown key (valid: {', '.join(SWEEP_KEYS)})")
    for name in ("base", "realizations", "seed", "output"):
        if name not in table:
            raise SweepError(f"{path}: sweep.{name}: missing (valid: base, realizations, seed and output are required)")
    folder = os.path.dirname(os.path.abspath(path))

    base = table["base"]
    builtins = builtin_scenes()
    if not isinstance(base, str) or not base:
        raise SweepError(f"{path}: sweep.base = {_show(base)}: not a string "
                         f"(valid: a built-in scene ({', '.join(builtins)}) or a scene file)")
    if base not in builtins:
        candidate = base if os.path.isabs(base) else os.path.join(folder, base)
        if not os.path.isfile(candidate):
            raise SweepError(f"{path}: sweep.base = {_show(base)}: no such built-in scene or file "
                             f"(valid: {', '.join(builtins)}, or a scene file relative to the sweep file)")
        base = os.path.normpath(candidate)
    realizations = _integer(table, "realizations", None, 1, path)
    seed = _integer(table, "seed", None, 0, path)
    workers = _integer(table, "workers", os.cpu_count() or 1, 1, path)
    output = table["output"]
    if not isinstance(output, str) or not output.strip():
        raise SweepError(f"{path}: sweep.output = {_show(output)}: not a folder name (valid: a non-empty string)")
    output = os.path.normpath(output if os.path.isabs(output) else os.path.join(folder, output))
    record = table.get("record", False)
    if not isinstance(record, bool):
        raise SweepError(f"{path}: sweep.record = {_show(record)}: wrong type (valid: true or false)")
    paired = table.get("paired", False)
    if not isinstance(paired, bool):
        raise SweepError(f"{path}: sweep.paired = {_show(paired)}: wrong type (valid: true or false)")

    fixed_table = table.get("set", {})
    if not isinstance(fixed_table, dict):
        raise SweepError(f"{path}: sweep.set = {_show(fixed_table)}: not a table "
                         f"(valid: [sweep.set] with \"section.key\" = value)")
    fixed = _flatten(fixed_table, f"{path}: [sweep.set]")
    for name in fixed:
        _check_key(name, f"{path}: [sweep.set]")
    fixed = {name: _relative_to(folder, name, value) for name, value in fixed.items()}
    grid_table = data.get("grid", {})
    if not isinstance(grid_table, dict):
        raise SweepError(f"{path}: grid = {_show(grid_table)}: not a table (valid: [grid] with \"section.key\" = [values])")
    grid = _flatten(grid_table, f"{path}: [grid]")
    for name, values in grid.items():
        _check_key(name, f"{path}: [grid]")
        if name in fixed:
            raise SweepError(f"{path}: [grid] {name}: also in [sweep.set] (valid: a key in one of them)")
        if not isinstance(values, list) or not values:
            raise SweepError(f"{path}: [grid] {name} = {_show(values)}: not a list of values "
                             f"(valid: a non-empty array, e.g. [0.5, 1.0])")
        grid[name] = [_relative_to(folder, name, value) for value in values]

    try:
        base_scene = load_scene(base)
    except SceneError as error:
        raise SweepError(f"{path}: sweep.base: {error}") from None
    base_data = base_scene.to_dict()
    base_data["output"]["recording"] = ""
    base_data["output"]["summary"] = ""
    try:
        base_data = scene_from_dict(_with(base_data, fixed), source=f"{path}: [sweep.set]").to_dict()
    except SceneError as error:
        raise SweepError(str(error)) from None

    keys = list(grid)
    points, jobs = [], []
    for index, values in enumerate(itertools.product(*(grid[k] for k in keys))):
        overrides = dict(zip(keys, values))
        label = ", ".join(f"{k} = {_show(v)}" for k, v in overrides.items())
        source = f"{path}: grid point {index}" + (f" ({label})" if label else "")
        try:
            resolved = scene_from_dict(_with(base_data, overrides), source=source).to_dict()
        except SceneError as error:
            raise SweepError(str(error)) from None
        values = tuple(resolved[k.split(".")[0]][k.split(".")[1]] for k in keys)   # as validated
        points.append(values)
        for realization in range(realizations):
            scene = json.loads(json.dumps(resolved))
            scene["scene"]["seed"] = derive_seed(seed, 0 if paired else index, realization)
            jobs.append(Job(index, realization, scene["scene"]["seed"], values, scene,
                            scene_digest(scene)))
    return Sweep(path=path, base=base, realizations=realizations, seed=seed, output=output,
                 record=record, workers=workers, paired=paired, fixed=fixed, grid=grid,
                 points=tuple(tuple(p) for p in points), jobs=tuple(jobs))


# ---------------------------------------------------------------- one job

class RealizationInterrupted(RuntimeError):
    """A realization stopped by SIGINT, SIGTERM or its wall-time budget
    (numerics.max_wall_seconds): its checkpoint is kept, and the next run of the sweep
    continues it."""


def run_realization(payload: dict) -> dict:
    """Run one realization in a worker: ``payload`` has ``job`` (identifiers), ``scene`` (resolved),
    ``recording`` (a .rrd path or "") and ``checkpoint`` (a path or ""). Returns the record
    written as the realization's JSON.

    The run saves itself to ``checkpoint`` every output.checkpoint_interval of sim time
    (recording into a hidden partial file beside the final one); a realization whose
    checkpoint exists (this scene's, this tfibre's) continues from it, with the same
    result as a run never stopped. A checkpoint that cannot be continued is discarded and
    the realization starts again. Stopped by a signal or by its wall-time budget:
    RealizationInterrupted (no result: the next run continues it)."""
    from . import api
    from .checkpoint import CheckpointError, check_scene, read_header

    job = payload["job"]
    scene = scene_from_dict(payload["scene"], source=f"point {job['point']} realization {job['realization']}")
    saved = payload.get("checkpoint", "")
    partial = ""
    if payload["recording"]:
        folder, name = os.path.split(payload["recording"])
        os.makedirs(folder, exist_ok=True)
        partial = os.path.join(folder, f".partial-{name}" if saved else f".tmp-{uuid.uuid4().hex}.rrd")
    sim, continued_from = None, None
    if saved and os.path.exists(saved):
        try:
            check_scene(saved, read_header(saved), scene)
            sim, header = api.resumed_simulation(saved)
            continued_from = header["time"]
        except (CheckpointError, OSError, RuntimeError):      # stale: start again
            _remove(saved, partial, partial + ".prefix")
    if sim is None:
        if saved:
            os.makedirs(os.path.dirname(saved), exist_ok=True)
            _remove(saved, partial, partial + ".prefix")
        sim = api.simulation(scene, record=partial, checkpoint=saved or "")
    try:
        summary = api.finish(sim).to_dict()
    except BaseException:
        if partial and not saved:
            _remove(partial)
        raise
    if summary["status"] == "interrupted" or (summary["status"] == "wall_limit" and saved):
        raise RealizationInterrupted(f"{summary['message']} (continued from its checkpoint next time)")
    if partial:
        replace_atomic(partial, payload["recording"])
    _remove(saved)
    return {**job, "recording": payload["recording"] or None, "continued_from": continued_from,
            "summary": summary}


def _remove(*paths: str) -> None:
    for path in paths:
        if path and os.path.exists(path):
            os.remove(path)


def _payload(sweep: Sweep, job: Job) -> dict:
    identifiers = {"point": job.point, "realization": job.realization, "seed": job.seed,
                   "digest": job.digest, "grid": dict(zip(sweep.grid_keys, job.values))}
    return {"job": identifiers, "scene": job.scene,
            "recording": sweep.recording_path(job) if sweep.record else "",
            "checkpoint": sweep.checkpoint_path(job)}


# ---------------------------------------------------------------- files



def _read_result(sweep: Sweep, job: Job) -> dict | None:
    """The stored record of a job, or None when it has not finished (or its file is unreadable)."""
    try:
        with open(sweep.result_path(job), encoding="utf-8") as stream:
            record = json.load(stream)
    except (OSError, ValueError):
        return None
    if record.get("digest") != job.digest or "summary" not in record:
        return None
    if _stopped_after_window(record["summary"]["scene"]) and not _stopped_after_window(job.scene):
        return None      # its path ends below the C_d window, and this job's runs to the bottom
    return record


def _stopped_after_window(scene: dict) -> bool:
    return bool(scene.get("numerics", {}).get("stop_after_window", False))


def _write_result(sweep: Sweep, job: Job, record: dict) -> None:
    write_atomic(sweep.result_path(job), json.dumps(record) + "\n")


def _csv_text(header: list, rows: list) -> str:
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator="\n")
    writer.writerow(header)
    for row in rows:
        writer.writerow([_cell(v) for v in row])
    return buffer.getvalue()


def _cell(value) -> str:
    """CSV text: "" for None / nan, exact floats, TOML-style booleans."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return repr(float(value)) if isinstance(value, float) else str(value)


FLATTENED = ("events", "monolayer")
"""Summary tables whose scalar entries become columns SECTION.KEY[.KEY] (a monolayer's mode
fractions, blockages and mean clearing time: monolayer.mode_fractions.blocked, ...)."""


def _leaves(value, name: str):
    """(column, value) of every scalar in the nested dict `value` under `name`."""
    if isinstance(value, dict):
        for key, inner in value.items():
            yield from _leaves(inner, f"{name}.{key}")
    elif not isinstance(value, list):
        yield name, value


def _summary_columns(summaries: list) -> list:
    """Every scalar summary value: SUMMARY_COLUMNS first, then any others the summaries hold."""
    columns = list(SUMMARY_COLUMNS)
    for summary in summaries:
        for key, value in summary.items():
            if key in FLATTENED and isinstance(value, dict):
                names = [name for name, _ in _leaves(value, key)]
            elif key == "seed" or isinstance(value, (dict, list)):
                continue
            else:
                names = [key]
            columns += [name for name in names if name not in columns]
    return columns


def _summary_value(summary: dict, column: str):
    section, _, rest = column.partition(".")
    if section in FLATTENED and rest:
        value = summary.get(section)
        for key in rest.split("."):
            value = value.get(key) if isinstance(value, dict) else None
        return value
    return summary.get(column)


def write_tables(sweep: Sweep) -> dict:
    """Write results.csv, points.csv and profiles.csv from the finished realizations.

    Returns the table paths and the counts {"completed", "incomplete", "missing"}.
    Realizations whose status is not "completed" are counted as incomplete and
    left out of every mean; missing ones have not finished yet.
    """
    from .observables import (confidence_interval, diffusivities, entrance_length,
                              jackknife_interval, mean_speed_profile)

    keys = list(sweep.grid_keys)
    result_rows, point_rows, profile_rows = [], [], []
    totals = {"completed": 0, "incomplete": 0, "missing": 0}
    by_point: dict[int, list] = {i: [] for i in range(len(sweep.points))}
    records = []
    for job in sweep.jobs:
        record = _read_result(sweep, job)
        if record is None:
            totals["missing"] += 1
            continue
        records.append((job, record))
        by_point[job.point].append(record["summary"])
        totals["completed" if record["summary"]["status"] == "completed" else "incomplete"] += 1
    columns = _summary_columns([record["summary"] for _, record in records])
    for job, record in records:
        result_rows.append([job.point, job.realization, job.seed, *job.values,
                            *(_summary_value(record["summary"], c) for c in columns),
                            job.digest, record.get("recording")])
    for index, values in enumerate(sweep.points):
        summaries = by_point[index]
        done = [s for s in summaries if s["status"] == "completed"]
        cd = confidence_interval([s["drag_coefficient"] for s in done], LEVEL)
        contacting = confidence_interval([s["mean_contacting_fibres"] for s in done], LEVEL)
        height = float(done[0]["scene"]["column"]["height"]) if done else math.nan
        depth_bin = float(done[0]["speed_profile"]["depth_bin"]) if done else math.nan
        profiles = [s["speed_profile"]["speeds"] for s in done]
        paths = [s["path_samples"] for s in done]

        def fit_length(subset):
            depths, mean, _, _ = mean_speed_profile(subset, depth_bin)
            return entrance_length(depths, mean)[0]

        if done:
            depths, mean, half, count = mean_speed_profile(profiles, depth_bin, LEVEL)
            length, speed_far = entrance_length(depths, mean)
            length_half = jackknife_interval(fit_length, profiles, LEVEL)[1]
            horizontal = jackknife_interval(lambda p: diffusivities(p, height)[0], paths, LEVEL)
            vertical = jackknife_interval(lambda p: diffusivities(p, height)[1], paths, LEVEL)
            profile_rows += [[index, *values, float(d), m, h, int(c)]
                             for d, m, h, c in zip(depths, mean, half, count)]
        else:
            length = speed_far = length_half = math.nan
            horizontal = vertical = (math.nan, math.nan)
        point_rows.append([index, *values, sweep.realizations, len(done), len(summaries) - len(done),
                           sweep.realizations - len(summaries), *cd, *contacting,
                           length, length_half, speed_far, *horizontal, *vertical])
    paths = {name: os.path.join(sweep.output, f"{name}.csv") for name in ("results", "points", "profiles")}
    write_atomic(paths["results"], _csv_text(
        ["point", "realization", "seed", *keys, *columns, "scene_hash", "recording"], result_rows))
    write_atomic(paths["points"], _csv_text(
        ["point", *keys, "realizations", "completed", "incomplete", "missing",
         "drag_coefficient", "drag_coefficient_ci90", "mean_contacting_fibres", "mean_contacting_fibres_ci90",
         "entrance_length", "entrance_length_ci90", "entrance_speed_far", "D_h", "D_h_ci90", "D_v", "D_v_ci90"],
        point_rows))
    write_atomic(paths["profiles"], _csv_text(
        ["point", *keys, "depth", "mean_speed", "mean_speed_ci90", "count"], profile_rows))
    return {"tables": paths, **totals}


# ---------------------------------------------------------------- execution

@dataclass
class SweepReport:
    """Outcome of :func:`run_sweep`: counts of jobs, failures (job name -> one-line error) and tables."""

    total: int
    skipped: int              # already finished before this run
    ran: int = 0              # finished in this run
    failures: dict = field(default_factory=dict)
    completed: int = 0        # over the whole sweep, from the tables
    incomplete: int = 0
    missing: int = 0
    tables: dict = field(default_factory=dict)
    interrupted: bool = False
    stop_signal: int = 0      # the signal that interrupted it (2 SIGINT, 15 SIGTERM), else 0
    sweep: Any = None         # the Sweep that ran


def _one_line(error: BaseException) -> str:
    text = " ".join(str(error).split()) or type(error).__name__
    return f"{type(error).__name__}: {text}"


def run_sweep(sweep: Sweep, *, scheduler: str | None = None, workers: int | None = None,
              progress: bool = True, max_jobs: int | None = None,
              select: Callable[[Job], bool] | None = None) -> SweepReport:
    """Run every unfinished realization, write each one as it arrives, then write the tables.

    ``scheduler``: address of a running dask.distributed scheduler (else a local process pool
    of ``workers`` or ``sweep.workers`` processes). ``max_jobs`` and ``select`` restrict which
    unfinished jobs run now (the rest stay missing; a later call runs them).
    A job that raises is reported in ``failures`` and left missing, so a rerun retries it.
    """
    todo = [job for job in sweep.jobs if _read_result(sweep, job) is None]
    if sweep.paired:     # realization by realization, so that a stopped sweep leaves whole pairs
        todo.sort(key=lambda job: (job.realization, job.point))
    report = SweepReport(total=len(sweep.jobs), skipped=len(sweep.jobs) - len(todo), sweep=sweep)
    if select is not None:
        todo = [job for job in todo if select(job)]
    if max_jobs is not None:
        todo = todo[:max_jobs]
    check_outputs(sweep)
    client = _connect(scheduler) if todo and scheduler else None
    os.makedirs(os.path.join(sweep.output, "realizations"), exist_ok=True)
    from tqdm import tqdm

    bar = tqdm(total=report.total, initial=report.skipped, desc="realizations", unit="run",
               file=sys.stderr, disable=not progress or not todo, dynamic_ncols=True)

    def finished(job: Job, record: dict | None, error: BaseException | None) -> None:
        if error is not None:
            report.failures[job.name] = _one_line(error)
        else:
            _write_result(sweep, job, record)
            report.ran += 1
        bar.update(1)

    restore_sigterm = _sigterm_interrupts(report)
    try:
        if client is not None:
            _run_dask(sweep, todo, client, finished)
        elif todo:
            _run_local(sweep, todo, workers or sweep.workers, finished)
    except KeyboardInterrupt:
        report.interrupted = True
        report.stop_signal = report.stop_signal or 2     # SIGINT, unless SIGTERM said otherwise
    finally:
        bar.close()
        if client is not None:
            client.close()
        counts = write_tables(sweep)
        report.tables = counts.pop("tables")
        for name, value in counts.items():
            setattr(report, name, value)
        restore_sigterm()
    return report


def _sigterm_interrupts(report: "SweepReport") -> Callable[[], None]:
    """Make SIGTERM stop the sweep as SIGINT does (KeyboardInterrupt: the tables are written),
    once; a second SIGTERM while they are written is ignored. Returns the function restoring the
    previous handler. Only the main thread can set handlers: elsewhere nothing changes."""
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def stop(number, frame):
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        report.stop_signal = number
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, stop)
    return lambda: signal.signal(signal.SIGTERM, previous)


def check_outputs(sweep: Sweep) -> None:
    """SweepError (one line: the sweep file, the path and what is wrong) unless every output of
    the sweep can be written: the output folder, realizations/, recordings/ (with record) and
    the three tables. Checked before anything runs."""
    from .files import check_writable

    folders = [sweep.output, os.path.join(sweep.output, "realizations")]
    if sweep.record:
        folders.append(os.path.join(sweep.output, "recordings"))
    paths = [os.path.join(folder, "probe") for folder in folders]
    paths += [os.path.join(sweep.output, f"{name}.csv") for name in ("results", "points", "profiles")]
    for path in paths:
        try:
            check_writable(path)
        except OSError as error:
            reason = {21: "is a folder", 13: "permission denied"}.get(error.errno, error.strerror or str(error))
            where = os.path.dirname(path) if path.endswith("probe") else path
            raise SweepError(f"{sweep.path}: sweep.output = {_show(sweep.output)}: cannot write "
                             f"{where}: {reason} (valid: a folder this process can create and write)") from None


def _run_local(sweep: Sweep, todo: list, workers: int, finished) -> None:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    context = multiprocessing.get_context("spawn")   # no fork of a process holding threads
    pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(todo))), mp_context=context,
                               initializer=_die_with_parent, initargs=(os.getpid(),))
    try:
        futures = {pool.submit(run_realization, _payload(sweep, job)): job for job in todo}
        for future in as_completed(futures):
            job = futures[future]
            try:
                record = future.result()
            except BrokenProcessPool as error:
                finished(job, None, RuntimeError(f"a worker process died ({error})"))
                continue
            except Exception as error:  # a bug or an unreadable input in one realization
                finished(job, None, error)
                continue
            finished(job, record, None)
    except BaseException:
        _stop_workers(pool)
        raise
    pool.shutdown(wait=True)


WORKER_GRACE = 5.0   # seconds a worker has to stop after SIGTERM before it is killed


def _die_with_parent(parent: int) -> None:
    """Worker initializer: on Linux the kernel SIGKILLs this worker when the sweep process dies,
    even by SIGKILL (prctl PR_SET_PDEATHSIG), so no worker outlives it; elsewhere a no-op."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGKILL))   # 1: PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            return
        if os.getppid() != parent:        # the sweep died before the request took effect
            os._exit(1)


def _stop_workers(pool) -> None:
    """An interrupted sweep: cancel the queued jobs, SIGTERM the running workers, SIGKILL any
    still alive after WORKER_GRACE seconds, and reap them all (no orphans, no zombies)."""
    import time

    processes = list((getattr(pool, "_processes", None) or {}).values())
    pool.shutdown(wait=False, cancel_futures=True)
    for process in processes:
        if process.is_alive():
            process.terminate()
    deadline = time.monotonic() + WORKER_GRACE
    for process in processes:
        process.join(max(0.0, deadline - time.monotonic()))
        if process.is_alive():
            process.kill()
            process.join(1.0)


def _connect(address: str):
    """A dask.distributed Client of the running scheduler at ``address`` (SweepError if none)."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise SweepError(f"--scheduler {address}: dask.distributed is not installed "
                         f"(valid: pip install 'tfibre[dask]')") from None
    try:
        return Client(address, timeout="20s")
    except (OSError, TimeoutError, ValueError, TypeError) as error:
        raise SweepError(f"--scheduler {address}: cannot connect to a dask scheduler: {_one_line(error)} "
                         f"(valid: the address of a running scheduler, e.g. tcp://host:8786)") from None


def _run_dask(sweep: Sweep, todo: list, client, finished) -> None:
    """Submit every job to the cluster; write each result here as it arrives."""
    from dask.distributed import as_completed

    token = uuid.uuid4().hex[:8]
    futures = {}
    for job in todo:
        future = client.submit(run_realization, _payload(sweep, job), pure=False,
                               key=f"tfibre-{job.name}-{token}")
        futures[future] = job
    for future in as_completed(list(futures)):
        job = futures[future]
        try:
            record = future.result()
        except Exception as error:  # raised in the worker (or the worker was lost)
            finished(job, None, error)
            continue
        finished(job, record, None)
        future.release()
