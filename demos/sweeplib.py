"""Shared helpers of the demos: write sweep files, run them with tfibre.sweep, read their tables.

A demo describes its runs as *groups*: one sweep file per column geometry
(a grid over the keys that do not change the geometry), so that every
realization goes through ``tfibre.sweep`` (resumable, reproducible seeds,
local pool or ``--scheduler`` Dask cluster). A quick run uses the same sweep
files and runs a subset of their points and only the first realizations
(``restrict``), so a later full run reuses whatever the quick run finished.
"""

from __future__ import annotations

import concurrent.futures
import csv
import dataclasses
import hashlib
import json
import math
import os
import sys
import time

from tfibre.sweep import load_sweep, run_sweep

HERE = os.path.dirname(os.path.abspath(__file__))


def stable_seed(name: str) -> int:
    """A base seed fixed by a group name (the same on every machine)."""
    return int(hashlib.sha256(name.encode()).hexdigest()[:8], 16)


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, float)):
        return repr(value)
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"no TOML form for {value!r}")


def sweep_text(*, base: str, realizations: int, seed: int, output: str, fixed: dict, grid: dict,
               comment: str = "", paired: bool = False) -> str:
    """The text of a sweep file (see README, Sweeps); ``paired``: the same seeds at every point."""
    lines = [f"# {line}" for line in comment.splitlines()] if comment else []
    lines += ["[sweep]", f"base = {_toml_value(base)}", f"realizations = {realizations}",
              f"seed = {seed}", f"output = {_toml_value(output)}"]
    lines += ["paired = true"] if paired else []
    lines += ["", "[sweep.set]"]
    lines += [f"{_toml_value(k)} = {_toml_value(v)}" for k, v in fixed.items()]
    if grid:
        lines += ["", "[grid]"]
        lines += [f"{_toml_value(k)} = {_toml_value(list(v))}" for k, v in grid.items()]
    return "\n".join(lines) + "\n"


def write_if_changed(path: str, text: str) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    try:
        with open(path, encoding="utf-8") as stream:
            if stream.read() == text:
                return
    except OSError:
        pass
    with open(path, "w", encoding="utf-8") as stream:
        stream.write(text)


def restrict(sweep, realizations: int | None = None, keep=None, first: int = 0):
    """The same sweep with only its realizations ``first`` to ``realizations`` - 1 per point and the
    points ``keep(values)`` (``first`` > 0 splits a point's realizations between processes).

    Realization r of point p keeps its seed and scene (hence its result file),
    so the restricted sweep's results are a subset of the full sweep's. The
    tables of the restricted sweep count only the kept realizations; points
    not kept show as having none.
    """
    count = sweep.realizations if realizations is None else min(realizations, sweep.realizations)
    points = {i for i, values in enumerate(sweep.points) if keep is None or keep(dict(zip(sweep.grid_keys, values)))}
    jobs = tuple(job for job in sweep.jobs if job.point in points and first <= job.realization < count)
    return dataclasses.replace(sweep, realizations=count, jobs=jobs), points


def run_groups(sweeps: list, *, scheduler: str | None, workers: int | None, progress: bool = True,
               ledger: str | None = None) -> float:
    """Run every sweep (a ``Sweep``, already restricted); return the wall time [s].

    ``ledger``: a JSON file to which this call appends {"wall", "ran", "workers", "scheduler",
    "when"} when it ran any realization, so the wall time of a result built over several
    (resumed) invocations can be reported (:func:`ledger_total`).

    Locally the sweeps run one after another, each on a pool of ``workers``
    processes. With a Dask ``scheduler`` they are submitted concurrently (one
    client each), so the cluster sees every realization at once.
    """
    start = time.perf_counter()
    failures = {}
    ran = []

    def one(sweep, show):
        report = run_sweep(sweep, scheduler=scheduler, workers=workers, progress=show)
        ran.append(report.ran)
        if report.interrupted:
            _append_ledger(ledger, time.perf_counter() - start, sum(ran), workers, scheduler)
            raise KeyboardInterrupt
        failures.update({f"{sweep.path}: {name}": error for name, error in report.failures.items()})
        return report

    if scheduler and len(sweeps) > 1:
        with concurrent.futures.ThreadPoolExecutor(max_workers=len(sweeps)) as pool:
            for future in [pool.submit(one, sweep, False) for sweep in sweeps]:
                future.result()
    else:
        for sweep in sweeps:
            if progress:
                print(f"  {os.path.relpath(sweep.path)}: {len(sweep.jobs)} realization(s)", file=sys.stderr)
            one(sweep, progress)
    for name, error in failures.items():
        print(f"failed: {name}: {error}", file=sys.stderr)
    if failures:
        print(f"{len(failures)} realization(s) failed; run the same command again to retry them", file=sys.stderr)
    wall = time.perf_counter() - start
    _append_ledger(ledger, wall, sum(ran), workers, scheduler)
    return wall


def _append_ledger(path, wall, ran, workers, scheduler) -> None:
    if not path or not ran:
        return
    entries = read_ledger(path)
    entries.append({"wall": wall, "ran": ran, "workers": workers or os.cpu_count(),
                    "scheduler": scheduler, "when": time.strftime("%Y-%m-%d %H:%M:%S")})
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", encoding="utf-8") as stream:
        json.dump(entries, stream, indent=1)


def read_ledger(path) -> list:
    try:
        with open(path, encoding="utf-8") as stream:
            return json.load(stream)
    except (OSError, ValueError):
        return []


def ledger_total(path) -> tuple[float, int, int]:
    """(wall seconds, realizations run, invocations) summed over a ledger."""
    entries = read_ledger(path)
    return sum(e["wall"] for e in entries), sum(e["ran"] for e in entries), len(entries)


def read_points(sweep, points=None) -> list[dict]:
    """Rows of the sweep's points.csv as dicts of floats (strings left as they are), kept points only."""
    path = os.path.join(sweep.output, "points.csv")
    with open(path, newline="", encoding="utf-8") as stream:
        rows = list(csv.DictReader(stream))
    out = []
    for row in rows:
        if points is not None and int(row["point"]) not in points:
            continue
        out.append({k: _number(v) for k, v in row.items()})
    return out


def read_results(sweep, points=None) -> list[dict]:
    """Rows of the sweep's results.csv (one per finished realization), kept points only."""
    path = os.path.join(sweep.output, "results.csv")
    with open(path, newline="", encoding="utf-8") as stream:
        rows = list(csv.DictReader(stream))
    keep = {(job.point, job.realization) for job in sweep.jobs}
    return [{k: _number(v) for k, v in row.items()} for row in rows
            if (int(row["point"]), int(row["realization"])) in keep
            and (points is None or int(row["point"]) in points)]


def _number(text: str):
    if text == "":
        return math.nan
    try:
        return float(text)
    except ValueError:
        return text


def load_groups(paths):
    return [load_sweep(path) for path in paths]


def pyplot():
    """matplotlib.pyplot with the Agg backend, or exit with one line if matplotlib is missing."""
    try:
        import matplotlib
    except ImportError:
        sys.exit("demos: matplotlib is not installed (valid: pip install -e '.[plots]')")
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def fmt(value: float, half: float = math.nan, digits: int = 4) -> str:
    """'mean ± half' with a fixed number of significant digits (blank for nan)."""
    if not math.isfinite(value):
        return "-"
    if not math.isfinite(half):
        return f"{value:.{digits}g}"
    return f"{value:.{digits}g} ± {half:.2g}"


def write_csv(path: str, header: list, rows: list) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", newline="", encoding="utf-8") as stream:
        writer = csv.writer(stream, lineterminator="\n")
        writer.writerow(header)
        for row in rows:
            writer.writerow(["" if isinstance(v, float) and not math.isfinite(v) else
                             (f"{v:.6g}" if isinstance(v, float) else v) for v in row])
