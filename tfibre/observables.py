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


def window_unmeasured(depths, column_height) -> str:
    """Why the sphere's path (depths [L] from the column top, in time order) gives no C_d over
    the window: "" when it crossed the whole window, from its top (started at or above it) to
    its bottom; else the reason, one line."""
    top, bottom = measurement_window(column_height)
    if len(depths) == 0:
        return "no path"
    if depths[0] > top:
        return (f"the sphere started {depths[0]:.4g} L below the column top, inside the C_d window "
                f"[{top:g}, {bottom:g}] L")
    if not np.any(np.asarray(depths) >= bottom):
        return f"the sphere did not reach the bottom of the C_d window, {bottom:g} L below the top"
    return ""


def drag_coefficient(times, depths, column_height) -> float:
    """C_d = |W| / (3 pi sigma U_ave) = 1 / U_ave over the measurement window (U0 = 1); nan
    unless the sphere crossed the whole window (window_unmeasured)."""
    top, bottom = measurement_window(column_height)
    t_top, t_bottom = crossing_time(times, depths, top), crossing_time(times, depths, bottom)
    if (not (math.isfinite(t_top) and math.isfinite(t_bottom)) or t_bottom <= t_top
            or window_unmeasured(depths, column_height)):
        return math.nan
    return (t_bottom - t_top) / (bottom - top)


def mean_contacting_fibres(times, depths, cluster_sizes, column_height) -> float:
    """Time average over the window of the fibres touching the sphere, directly or in its cluster (Fig. 7).

    cluster_sizes[i] is the cluster size during the step (times[i-1], times[i]]; nan unless
    the sphere crossed the whole window.
    """
    top, bottom = measurement_window(column_height)
    t_top, t_bottom = crossing_time(times, depths, top), crossing_time(times, depths, bottom)
    if (not (math.isfinite(t_top) and math.isfinite(t_bottom)) or t_bottom <= t_top
            or window_unmeasured(depths, column_height)):
        return math.nan
    start = np.clip(times[:-1], t_top, t_bottom)
    end = np.clip(times[1:], t_top, t_bottom)
    weight = end - start
    return float(np.sum(weight * cluster_sizes[1:]) / (t_bottom - t_top))


SPHERE_MODES = ("free_fall", "rolling", "blocked")
"""The sphere's modes in a monolayer (section 7.3), by the fibres touching it during a step:
none, free fall; one, rolling along it (pushing it, and whatever it pushes); two or more,
blocked ("strikes another fibre which blocks its motion": two or more fibres must be pushed
apart before it can go on)."""


def sphere_modes(touching) -> np.ndarray:
    """Index into SPHERE_MODES of each step, from the number of fibres touching the sphere."""
    return np.minimum(np.asarray(touching, np.int64), 2)


def mode_spells(modes, mode: int) -> tuple[np.ndarray, np.ndarray]:
    """(first, last) indices (S,), (S,) of each run of consecutive entries of `modes` equal to `mode`."""
    inside = np.concatenate([[False], np.asarray(modes) == mode, [False]])
    return np.flatnonzero(inside[1:] & ~inside[:-1]), np.flatnonzero(~inside[1:] & inside[:-1]) - 1


def mode_statistics(times, depths, touching, column_height) -> dict:
    """Over the C_d window: the fraction of time in each of SPHERE_MODES, the blockages (blocked
    spells that begin inside the window) and their mean duration [L/U0] (the time to clear
    one; None without blockages). Empty when the sphere did not cross the window."""
    top, bottom = measurement_window(column_height)
    t_top, t_bottom = crossing_time(times, depths, top), crossing_time(times, depths, bottom)
    if (not (math.isfinite(t_top) and math.isfinite(t_bottom)) or t_bottom <= t_top
            or window_unmeasured(depths, column_height)):
        return {}
    modes = sphere_modes(touching[1:])                        # step i covers (times[i-1], times[i]]
    start, end = times[:-1], times[1:]
    weight = np.clip(end, t_top, t_bottom) - np.clip(start, t_top, t_bottom)
    fractions = {name: float(np.sum(weight[modes == k]) / (t_bottom - t_top)) for k, name in enumerate(SPHERE_MODES)}
    begins, ends = mode_spells(modes, 2)                      # first and last step of each blocked spell
    spell_start, spell_end = start[begins], end[ends]
    inside = (spell_start >= t_top) & (spell_start < t_bottom)
    durations = spell_end[inside] - spell_start[inside]
    return {"mode_fractions": fractions, "blockages": int(inside.sum()),
            "mean_blockage_time": float(np.mean(durations)) if durations.size else None}


class RunningDrag:
    """The drag coefficient so far, step by step (the recordings' running C_d).

    1 / mean speed over the measurement window once the sphere is
    `min_window` L inside it (the final value is the summary's C_d), before
    that over the fall from the start. Window crossings are linear within a
    step, as in crossing_time.
    """

    def __init__(self, column_height: float, start_time: float, start_z: float, min_window: float = 0.5):
        self.height = float(column_height)
        self.window = measurement_window(self.height)
        self.min_window = min_window
        self.start_z = float(start_z)
        self.previous = (float(start_time), float(start_z))
        self.crossings = [None, None]      # times the centre reached the window top, bottom

    def update(self, time: float, z: float) -> None:
        t1, z1 = float(time), float(z)
        t0, z0 = self.previous
        self.previous = (t1, z1)
        for slot, depth in enumerate(self.window):
            level = self.height - depth
            if self.crossings[slot] is None and z1 <= level:
                fraction = (z0 - level) / (z0 - z1) if z0 > z1 else 1.0
                self.crossings[slot] = t0 + fraction * (t1 - t0)

    def value(self, time: float, z: float) -> float:
        (top, bottom), (t_top, t_bottom) = self.window, self.crossings
        if t_bottom is not None and t_top is not None:
            return (t_bottom - t_top) / (bottom - top)
        depth = self.height - z
        if t_top is not None and depth - top >= self.min_window:
            return (time - t_top) / (depth - top)
        fall = self.start_z - z
        return time / fall if fall > 1e-9 else math.nan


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
    crossings = crossing_times(times, depths, edges)
    with np.errstate(invalid="ignore", divide="ignore"):
        return bin_width / np.diff(crossings)


def crossing_times(times, depths, levels) -> np.ndarray:
    """crossing_time of each of `levels` [L] (nan where never reached), bit for bit, in
    O((levels + steps) log steps): the first index at which the running maximum of the depths
    reaches a level is the first at which the depths do."""
    times, depths = np.asarray(times, np.float64), np.asarray(depths, np.float64)
    levels = np.asarray(levels, np.float64)
    out = np.full(levels.shape, math.nan)
    if depths.size == 0:
        return out
    deepest = np.maximum.accumulate(depths)
    first = np.searchsorted(deepest, levels, side="left")
    reached = first < depths.size
    i = first[reached]
    at_start = i == 0
    previous = np.maximum(i - 1, 0)
    d0, d1 = depths[previous], depths[i]
    level = levels[reached]
    with np.errstate(invalid="ignore", divide="ignore"):
        fraction = np.where(d1 > d0, (level - d0) / np.where(d1 > d0, d1 - d0, 1.0), 1.0)
    value = times[previous] + fraction * (times[i] - times[previous])
    out[reached] = np.where(at_start, times[0], value)
    return out


def summarize(simulation, wall_seconds: float) -> dict:
    """The summary JSON of a finished (or stopped) run."""
    model, scene = simulation.model, simulation.scene
    times, positions, clusters, touching = simulation.trajectory.arrays()
    depths = model.column_size[2] - positions[:, 2]
    complete = simulation.status == "completed"
    unmeasured = window_unmeasured(depths, model.column_size[2]) if complete else ""
    cd = drag_coefficient(times, depths, model.column_size[2]) if complete else math.nan
    contacting = (mean_contacting_fibres(times, depths, clusters, model.column_size[2])
                  if complete else math.nan)
    counters = simulation.counters
    return {
        "version": __version__,
        "status": simulation.status,
        "message": simulation.message or (f"C_d not measured: {unmeasured}" if unmeasured else ""),
        "scene": scene.to_dict(),
        "seed": scene.scene.seed,
        "fibre_count": model.fibre_count,
        "drag_coefficient": None if math.isnan(cd) else float(cd),
        "mean_contacting_fibres": None if math.isnan(contacting) else float(contacting),
        "fall_distance": float(positions[0, 2] - positions[-1, 2]),
        "sim_time": float(times[-1]),
        "events": counters.as_dict(),
        "steps": simulation.steps,
        "wall_seconds": wall_seconds,
        "max_drift_correction": simulation.max_projection,
        "max_sphere_rise": simulation.max_sphere_rise,
        "grid_rebins": simulation.rebins,
        "lcp_pivots": simulation.pivots,
        "locked_projections": simulation.confinement.locked_projections,
        **({"friction": counters.friction_dict()} if scene.physics.frictional else {}),
        **({"hydrodynamics": simulation.mobility.summary()} if scene.physics.hydrodynamics else {}),
        **({"monolayer": {"initial_nematic_order": simulation.initial_nematic_order,
                          **(mode_statistics(times, depths, touching, model.column_size[2]) if complete else {}),
                          "lubrication": (simulation.lubrication.summary(simulation.state.links)
                                          if simulation.lubrication is not None else None)}}
           if scene.monolayer else {}),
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


# ---------------------------------------------------------------- across realizations
#
# Statistics of many realizations of one scene (differing only in seed),
# computed from their summaries: the mean speed against depth and its
# entrance length (Figs. 3-4), and the sphere's diffusivities (section 5).
# Units: depths and lengths in L, speeds in U0, times in L/U0, diffusivities
# in L^2 / (L/U0) = L U0 (divide by sigma U_s for the paper's Fig. 13 scale).

ENTRANCE_FIT_DEPTH = 16.0   # the entrance length is fitted over the first 16 L of the column (Fig. 3)


def mean_speed_profile(profiles, depth_bin: float, level: float = 0.9):
    """Mean downward speed against depth across realizations (Figs. 3-4).

    ``profiles`` holds one list per realization of mean speeds per depth bin
    of width ``depth_bin`` L from the column top (a summary's
    ``speed_profile["speeds"]``; None or nan where a bin was not crossed).
    Returns arrays ``(depths, mean, half_width, count)``: bin centres
    (k + 1/2) depth_bin [L], the mean speed [U0] over the realizations that
    crossed the bin, the Student-t half-width at ``level`` (nan for fewer than
    two), and that number of realizations.
    """
    rows = [np.array([math.nan if v is None else float(v) for v in speeds], np.float64)
            for speeds in profiles]
    size = max((len(row) for row in rows), default=0)
    table = np.full((len(rows), size), math.nan)
    for i, row in enumerate(rows):
        table[i, :len(row)] = row
    depths = (np.arange(size) + 0.5) * depth_bin
    mean, half = np.full(size, math.nan), np.full(size, math.nan)
    count = np.isfinite(table).sum(axis=0)
    for k in range(size):
        mean[k], half[k] = confidence_interval(table[:, k], level)
    return depths, mean, half, count


def entrance_speed(depth, speed_far, length):
    """U(z) = U_inf + (1 - U_inf) exp(-z / l): the sphere enters at U0 = 1 and relaxes to U_inf."""
    return speed_far + (1.0 - speed_far) * np.exp(-np.asarray(depth) / length)


def entrance_length(depths, speeds, fit_depth: float = ENTRANCE_FIT_DEPTH) -> tuple[float, float]:
    """``(l, U_inf)``: least-squares fit of :func:`entrance_speed` to a speed profile.

    ``depths`` [L] from the column top and mean ``speeds`` [U0] (nan values
    are ignored), fitted over depths <= ``fit_depth`` (the paper's Fig. 3 uses
    the first 16 L: l is about 3.8 L at nL^3 = 1.2 without hydrodynamics).
    The entrance length ``l`` is an e-folding depth in L. Returns nan for
    ``l`` when it is not determined (fewer than three points, the fit fails,
    or the speed does not change with depth so l has no finite variance).
    """
    import warnings

    from scipy.optimize import OptimizeWarning, curve_fit

    z, u = np.asarray(depths, np.float64), np.asarray(speeds, np.float64)
    keep = np.isfinite(z) & np.isfinite(u) & (z <= fit_depth)
    z, u = z[keep], u[keep]
    if z.size < 3:
        return math.nan, math.nan
    tail = u[z >= 0.5 * z.max()]
    guess = (float(np.clip(np.mean(tail), 1e-3, 5.0)), max(0.25 * float(z.max()), 1e-2))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", OptimizeWarning)
        try:
            (speed_far, length), covariance = curve_fit(
                entrance_speed, z, u, p0=guess, bounds=([0.0, 1e-6], [10.0, 1e6]), maxfev=20_000)
        except (RuntimeError, ValueError):
            return math.nan, math.nan
    if not np.all(np.isfinite(covariance)) or abs(1.0 - speed_far) < 1e-6:
        return math.nan, float(speed_far)   # no decay: l is not determined
    return float(length), float(speed_far)


def path_displacements(paths, column_height: float):
    """Displacements of the sphere inside the measurement window, on a common lag grid.

    ``paths`` holds one (S, 4) array per realization of rows [t, x, y, z]
    sampled at a fixed interval (a summary's ``path_samples``). Each
    realization's clock starts when its centre crosses depth 10 L (the first
    10 L of the fall are skipped, as for C_d); lags run at the sample interval
    up to the shortest time any realization took to reach depth
    ``column_height`` - 5 L, so every lag is one all realizations reached.
    Positions between samples are interpolated linearly. Realizations that
    never cross both depths are left out. Returns ``(lags, displacements)``:
    lags (T,) [L/U0] and displacements (n, T, 3) [L].
    """
    top, bottom = measurement_window(column_height)
    starts, spans, arrays = [], [], []
    for path in paths:
        path = np.asarray(path, np.float64).reshape(-1, 4)
        if len(path) < 2:
            continue
        depth = column_height - path[:, 3]
        t_top, t_bottom = crossing_time(path[:, 0], depth, top), crossing_time(path[:, 0], depth, bottom)
        if math.isfinite(t_top) and math.isfinite(t_bottom) and t_bottom > t_top:
            arrays.append(path)
            starts.append(t_top)
            spans.append(t_bottom - t_top)
    if not arrays:
        return np.zeros(0), np.zeros((0, 0, 3))
    interval = float(np.median(np.diff(arrays[0][:, 0])))
    lags = np.arange(0.0, min(spans) + 1e-9 * interval, interval)
    out = np.empty((len(arrays), len(lags), 3))
    for i, (path, start) in enumerate(zip(arrays, starts)):
        at = start + lags
        for axis in range(3):
            series = np.interp(at, path[:, 0], path[:, 1 + axis])
            out[i, :, axis] = series - series[0]
    return lags, out


def diffusivities(paths, column_height: float) -> tuple[float, float]:
    """``(D_h, D_v)`` of the sphere from the spread of its displacements across realizations [L U0].

    Section 5, eqs (5.1)-(5.3): <r^2> = 4 D_h t for the horizontal
    displacement r (mean over realizations of dx^2 + dy^2; the mean
    horizontal drift is zero by symmetry) and Var(z - <U> t) = 2 D_v t for
    the vertical one (the sample variance of dz across realizations). D_h and
    D_v are the slopes of straight-line least-squares fits (with an
    intercept, which absorbs the non-diffusive start) over the lags of
    :func:`path_displacements`. nan with fewer than two realizations or
    three lags.
    """
    lags, moved = path_displacements(paths, column_height)
    if moved.shape[0] < 2 or len(lags) < 3:
        return math.nan, math.nan
    spread_h = np.mean(moved[:, :, 0] ** 2 + moved[:, :, 1] ** 2, axis=0)
    spread_v = np.var(moved[:, :, 2], axis=0, ddof=1)
    slope_h = np.polyfit(lags, spread_h, 1)[0]
    slope_v = np.polyfit(lags, spread_v, 1)[0]
    return float(slope_h / 4.0), float(slope_v / 2.0)


def jackknife_interval(estimator, samples, level: float = 0.9) -> tuple[float, float]:
    """(estimate, half-width): ``estimator(samples)`` with a leave-one-out jackknife interval.

    For statistics of the whole set of realizations (an entrance length from
    the mean profile, a diffusivity from the spread of displacements) that
    have no per-realization values to average. The half-width is
    t_{(1+level)/2, n-1} times the jackknife standard error
    sqrt((n-1)/n sum_i (theta_(i) - theta_(.))^2); nan when fewer than three
    samples or any leave-one-out estimate is nan. ``estimator`` maps a list of
    samples to a float.
    """
    from scipy import stats

    samples = list(samples)
    estimate = float(estimator(samples))
    n = len(samples)
    if n < 3 or not math.isfinite(estimate):
        return estimate, math.nan
    leave_one_out = np.array([estimator(samples[:i] + samples[i + 1:]) for i in range(n)], np.float64)
    if not np.all(np.isfinite(leave_one_out)):
        return estimate, math.nan
    error = math.sqrt((n - 1) / n * float(np.sum((leave_one_out - leave_one_out.mean()) ** 2)))
    return estimate, float(stats.t.ppf(0.5 + 0.5 * level, n - 1) * error)
