"""Observables of one realization, computed from its trajectory (section 3.2).

Depth is measured from the column top down to the sphere centre [L].
The sphere's path is piecewise linear in time (velocities are frozen over a
step), so crossing times of a depth are exact by linear interpolation.
"""

from __future__ import annotations

import math

import numpy as np

from . import __version__

WINDOW_TOP = 10.0      # ignore the first 10 L of the fall (section 3.2)
WINDOW_BOTTOM = 5.0    # and the last 5 L


def measurement_window(column_height: float) -> tuple[float, float]:
    """Depth interval [10 L, height - 5 L] over which C_d is measured."""
    return WINDOW_TOP, column_height - WINDOW_BOTTOM


def crossing_time(times: np.ndarray, depths: np.ndarray, depth: float) -> float:
    """First time the sphere centre reaches `depth` (nan if it never does)."""
    reached = np.flatnonzero(depths >= depth)
    if reached.size == 0:
        return math.nan
    i = int(reached[0])
    if i == 0:
        return float(times[0])
    d0, d1 = depths[i - 1], depths[i]
    fraction = (depth - d0) / (d1 - d0) if d1 > d0 else 1.0
    return float(times[i - 1] + fraction * (times[i] - times[i - 1]))


def drag_coefficient(times, depths, column_height) -> float:
    """C_d = |W| / (3 pi sigma U_ave) = 1 / U_ave over the measurement window (U0 = 1)."""
    top, bottom = measurement_window(column_height)
    t_top, t_bottom = crossing_time(times, depths, top), crossing_time(times, depths, bottom)
    if not (math.isfinite(t_top) and math.isfinite(t_bottom)) or t_bottom <= t_top:
        return math.nan
    return (t_bottom - t_top) / (bottom - top)


def mean_contacting_fibres(times, depths, cluster_sizes, column_height) -> float:
    """Time average over the window of the fibres touching the sphere, directly or in its cluster (Fig. 7).

    cluster_sizes[i] is the cluster size during the step (times[i-1], times[i]].
    """
    top, bottom = measurement_window(column_height)
    t_top, t_bottom = crossing_time(times, depths, top), crossing_time(times, depths, bottom)
    if not (math.isfinite(t_top) and math.isfinite(t_bottom)) or t_bottom <= t_top:
        return math.nan
    start = np.clip(times[:-1], t_top, t_bottom)
    end = np.clip(times[1:], t_top, t_bottom)
    weight = end - start
    return float(np.sum(weight * cluster_sizes[1:]) / (t_bottom - t_top))


def sample_path(times, positions, interval) -> np.ndarray:
    """(S, 4) rows [t, x, y, z] of the piecewise-linear path at t = 0, interval, 2 interval, ..."""
    sample_times = np.arange(0.0, times[-1] + 1e-12, interval)
    columns = [np.interp(sample_times, times, positions[:, axis]) for axis in range(3)]
    return np.column_stack([sample_times, *columns])


def speed_profile(times, depths, bin_width, column_height) -> np.ndarray:
    """Mean downward speed over each depth bin [k w, (k+1) w) from the column top [U0].

    A bin's speed is its width over the time taken to cross it (nan where the
    sphere did not cross it). Depth 0 is the column top.
    """
    edges = np.arange(0.0, column_height + 1e-12, bin_width)
    crossings = np.array([crossing_time(times, depths, depth) for depth in edges])
    with np.errstate(invalid="ignore", divide="ignore"):
        return bin_width / np.diff(crossings)


def summarize(simulation, wall_seconds: float) -> dict:
    """The summary JSON of a finished (or stopped) run."""
    model, scene = simulation.model, simulation.scene
    times, positions, clusters = simulation.trajectory.arrays()
    depths = model.column_size[2] - positions[:, 2]
    complete = simulation.status == "completed"
    cd = drag_coefficient(times, depths, model.column_size[2]) if complete else math.nan
    contacting = (mean_contacting_fibres(times, depths, clusters, model.column_size[2])
                  if complete else math.nan)
    counters = simulation.counters
    return {
        "version": __version__,
        "status": simulation.status,
        "message": simulation.message,
        "scene": scene.to_dict(),
        "seed": scene.scene.seed,
        "fibre_count": model.fibre_count,
        "drag_coefficient": None if math.isnan(cd) else cd,
        "mean_contacting_fibres": None if math.isnan(contacting) else contacting,
        "fall_distance": float(positions[0, 2] - positions[-1, 2]),
        "sim_time": float(times[-1]),
        "events": counters.as_dict(),
        "steps": simulation.steps,
        "wall_seconds": wall_seconds,
        "max_drift_correction": simulation.max_projection,
        "max_sphere_rise": simulation.max_sphere_rise,
        # [t, x, y, z] every output.sample_interval, and mean speed per depth bin (nan -> null)
        "path_samples": sample_path(times, positions, scene.output.sample_interval).tolist(),
        "speed_profile": {"depth_bin": scene.output.depth_bin,
                          "speeds": [None if not math.isfinite(v) else float(v) for v in
                                     speed_profile(times, depths, scene.output.depth_bin,
                                                   model.column_size[2])]},
    }


def confidence_interval(values, level: float = 0.9) -> tuple[float, float]:
    """(mean, half-width) of the Student-t confidence interval of the mean at `level`.

    Half-width t_{(1+level)/2, n-1} s / sqrt(n) with s the sample standard
    deviation; nan half-width for fewer than two values.
    """
    from scipy import stats

    data = np.asarray([v for v in values if v is not None and math.isfinite(v)], np.float64)
    if data.size == 0:
        return math.nan, math.nan
    mean = float(np.mean(data))
    if data.size < 2:
        return mean, math.nan
    half = float(stats.t.ppf(0.5 + 0.5 * level, data.size - 1) * np.std(data, ddof=1) / math.sqrt(data.size))
    return mean, half
