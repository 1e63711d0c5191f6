"""Sweeps: seeds, tables, a real dask.distributed LocalCluster, kill-and-resume, bad files, and the
across-realization statistics (Student-t interval, entrance length, diffusivities)."""

import csv
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

import tfibre
from tfibre.cli import main
from tfibre.observables import (confidence_interval, diffusivities, entrance_length, entrance_speed,
                                jackknife_interval, mean_speed_profile)
from tfibre.sweep import (SweepError, _payload, _write_result, derive_seed, load_sweep,
                          run_realization, run_sweep, write_tables)

# 2 points x 2 realizations of a short, dilute column (a realization takes well under a second)
SWEEP = """\
[sweep]
base = "default"
realizations = 2
seed = 11
output = "{output}"
workers = 2

[sweep.set]
"column.height" = 16

[grid]
"fibres.concentration" = [0.5, 1.0]
"""


def _sweep_file(folder: Path, output: str, text: str = SWEEP) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{output}.toml"
    path.write_text(text.format(output=output))
    return path


def _rows(path, drop=("wall_seconds",)):
    with open(path, newline="") as stream:
        rows = list(csv.DictReader(stream))
    return [{k: v for k, v in row.items() if k not in drop} for row in rows]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted local run of SWEEP."""
    folder = tmp_path_factory.mktemp("sweep")
    sweep = load_sweep(_sweep_file(folder, "full"))
    report = run_sweep(sweep, progress=False)
    return folder, sweep, report


# ---------------------------------------------------------------- seeds and jobs

def test_seeds_are_reproducible_distinct_and_independent_of_the_rest_of_the_file(tmp_path):
    seeds = {(p, r): derive_seed(11, p, r) for p in range(40) for r in range(40)}
    assert len(set(seeds.values())) == len(seeds)
    assert all(0 <= s < 2 ** 63 for s in seeds.values())
    assert derive_seed(11, 3, 5) == seeds[3, 5] and derive_seed(12, 3, 5) != seeds[3, 5]
    first = load_sweep(_sweep_file(tmp_path, "a"))
    again = load_sweep(_sweep_file(tmp_path, "b"))   # same file, other output folder
    assert [j.seed for j in first.jobs] == [j.seed for j in again.jobs]
    assert [j.seed for j in first.jobs] == [seeds[j.point, j.realization] for j in first.jobs]
    assert [j.scene["scene"]["seed"] for j in first.jobs] == [j.seed for j in first.jobs]
    more = load_sweep(_sweep_file(tmp_path, "c", SWEEP.replace("realizations = 2", "realizations = 3")))
    assert {(j.point, j.realization, j.seed) for j in first.jobs} < {(j.point, j.realization, j.seed)
                                                                      for j in more.jobs}
    # a changed scene changes every result key, so stale results are never reused
    changed = load_sweep(_sweep_file(tmp_path, "d", SWEEP.replace('"column.height" = 16',
                                                                  '"column.height" = 17')))
    assert not {j.name for j in first.jobs} & {j.name for j in changed.jobs}
    assert [j.values for j in first.jobs] == [(0.5,), (0.5,), (1.0,), (1.0,)]


def test_demo_restriction_splits_a_points_realizations_between_processes_keeping_their_seeds(tmp_path):
    """demos/sweeplib.restrict: realizations [first, count) of the kept points, each job the
    full sweep's own (so two processes given [0, k) and [k, n) run every job once)."""
    from demo_loader import demo_module

    sweeplib = demo_module("sweeplib")
    full = load_sweep(_sweep_file(tmp_path, "split", SWEEP.replace("realizations = 2", "realizations = 5")))
    dense = lambda values: values["fibres.concentration"] == 1.0
    head, points = sweeplib.restrict(full, 3, dense)
    tail, _ = sweeplib.restrict(full, None, dense, first=3)
    assert points == {1}
    assert [j.realization for j in head.jobs] == [0, 1, 2] and [j.realization for j in tail.jobs] == [3, 4]
    assert [j.name for j in head.jobs + tail.jobs] == [j.name for j in full.jobs if j.point == 1]


def test_a_paired_sweep_gives_every_point_the_same_seeds_and_the_same_placements(tmp_path):
    text = SWEEP.replace("workers = 2", "workers = 2\npaired = true").replace(
        '"fibres.concentration" = [0.5, 1.0]', '"numerics.max_step" = [0.02, 0.01]')
    sweep = load_sweep(_sweep_file(tmp_path, "paired", text))
    assert sweep.paired
    seeds = {(j.point, j.realization): j.seed for j in sweep.jobs}
    assert seeds == {(p, r): derive_seed(11, 0, r) for p in (0, 1) for r in (0, 1)}
    assert seeds[0, 0] != seeds[0, 1]
    assert len({j.name for j in sweep.jobs}) == 4          # the results still differ by point
    from tfibre.scene import scene_from_dict
    from tfibre.state import initial_state
    for r in (0, 1):
        first, second = (initial_state(scene_from_dict(j.scene))[1] for j in sweep.jobs if j.realization == r)
        assert np.array_equal(first.centres, second.centres) and len(first.centres) > 0
    run_sweep(sweep, progress=False, max_jobs=2, workers=1)       # a sweep stopped after two: one whole pair
    assert {(j.point, j.realization) for j in sweep.jobs if os.path.exists(sweep.result_path(j))} == {(0, 0), (1, 0)}
    unpaired = load_sweep(_sweep_file(tmp_path, "unpaired", text.replace("paired = true", "paired = false")))
    assert [j.seed for j in unpaired.jobs] == [derive_seed(11, j.point, j.realization) for j in unpaired.jobs]


# ---------------------------------------------------------------- local run, tables

def test_local_sweep_writes_one_row_per_realization_and_one_per_point(reference):
    folder, sweep, report = reference
    assert (report.ran, report.skipped, report.failures, report.missing) == (4, 0, {}, 0)
    results = _rows(folder / "full" / "results.csv", drop=())
    assert [(r["point"], r["realization"]) for r in results] == [("0", "0"), ("0", "1"), ("1", "0"), ("1", "1")]
    assert [int(r["seed"]) for r in results] == [j.seed for j in sweep.jobs]
    assert [r["fibres.concentration"] for r in results] == ["0.5", "0.5", "1.0", "1.0"]
    for column in ("status", "drag_coefficient", "mean_contacting_fibres", "fall_distance", "sim_time",
                   "steps", "events.contact_made_sphere_fibre", "events.broken_by_sliding_off", "wall_seconds"):
        assert all(r[column] != "" for r in results), column
    assert len(list((folder / "full" / "realizations").glob("*.json"))) == 4
    points = _rows(folder / "full" / "points.csv", drop=())
    assert [p["fibres.concentration"] for p in points] == ["0.5", "1.0"]
    for point in points:
        assert (point["realizations"], point["completed"], point["incomplete"], point["missing"]) == ("2", "2", "0", "0")
        mine = [float(r["drag_coefficient"]) for r in results if r["point"] == point["point"]]
        mean, half = confidence_interval(mine)
        assert float(point["drag_coefficient"]) == pytest.approx(mean, rel=1e-12)
        assert float(point["drag_coefficient_ci90"]) == pytest.approx(half, rel=1e-9, abs=1e-12)
    profiles = _rows(folder / "full" / "profiles.csv", drop=())
    assert len(profiles) == 2 * 16 / 0.5 and {p["count"] for p in profiles} == {"2"}
    # results are complete: a second run does nothing
    again = run_sweep(sweep, progress=False)
    assert (again.ran, again.skipped) == (0, 4)


def test_sweep_on_a_dask_localcluster_gives_the_same_rows(reference, tmp_path):
    import dask.distributed as distributed   # in the test extra: never skipped
    folder, _, _ = reference
    sweep = load_sweep(_sweep_file(tmp_path, "dask"))
    with distributed.LocalCluster(processes=True, n_workers=1, threads_per_worker=1, host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        report = run_sweep(sweep, scheduler=cluster.scheduler_address, progress=False)
    assert (report.ran, report.failures) == (4, {})
    assert _rows(tmp_path / "dask" / "results.csv") == _rows(folder / "full" / "results.csv")
    assert _rows(tmp_path / "dask" / "points.csv") == _rows(folder / "full" / "points.csv")


def _start_sweep(path, workers: int, stderr):
    """`tfibre sweep PATH` in a new session (its own process group), this checkout's tfibre."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(Path(tfibre.__file__).parent.parent), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen([sys.executable, "-m", "tfibre", "sweep", str(path), "--workers", str(workers),
                             "--quiet"], env=env, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=stderr)


def test_killed_sweep_resumes_without_redoing_finished_realizations(reference, tmp_path):
    folder, _, _ = reference
    path = _sweep_file(tmp_path, "killed")
    done = tmp_path / "killed" / "realizations"
    process = _start_sweep(path, 1, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 120
        while not list(done.glob("*.json")) and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        os.killpg(process.pid, signal.SIGKILL)   # the sweep and its worker process
        process.wait()
    before = {p.name: p.read_bytes() for p in done.glob("*.json")}
    assert 1 <= len(before) < 4
    assert not (tmp_path / "killed" / "results.csv").exists()

    report = run_sweep(load_sweep(path), progress=False)
    assert (report.skipped, report.ran, report.missing) == (len(before), 4 - len(before), 0)
    assert all((done / name).read_bytes() == data for name, data in before.items())   # not redone
    assert _rows(tmp_path / "killed" / "results.csv") == _rows(folder / "full" / "results.csv")
    assert _rows(tmp_path / "killed" / "points.csv") == _rows(folder / "full" / "points.csv")


def test_changed_sweep_file_does_not_reuse_stale_results(reference, tmp_path):
    folder, _, _ = reference
    shutil.copytree(folder / "full", tmp_path / "copy")
    text = SWEEP.replace('"column.height" = 16', '"column.height" = 16\n"sphere.diameter" = 0.4')
    counts = write_tables(load_sweep(_sweep_file(tmp_path, "copy", text)))
    assert (counts["completed"], counts["missing"]) == (0, 4)
    assert _rows(tmp_path / "copy" / "results.csv") == []
    assert {p["missing"] for p in _rows(tmp_path / "copy" / "points.csv")} == {"2"}


def test_runs_to_the_bottom_serve_a_sweep_that_stops_below_the_window_but_not_the_reverse(reference, tmp_path):
    folder, _, _ = reference
    stopping = SWEEP.replace('"column.height" = 16', '"column.height" = 16\n"numerics.stop_after_window" = true')
    shutil.copytree(folder / "full", tmp_path / "copy")
    counts = write_tables(load_sweep(_sweep_file(tmp_path, "copy", stopping)))
    assert (counts["completed"], counts["missing"]) == (4, 0)
    assert _rows(tmp_path / "copy" / "results.csv") == _rows(folder / "full" / "results.csv")

    report = run_sweep(load_sweep(_sweep_file(tmp_path, "short", stopping)), progress=False)
    assert report.ran == 4
    short, full = _rows(tmp_path / "short" / "results.csv"), _rows(folder / "full" / "results.csv")
    for key in ("drag_coefficient", "mean_contacting_fibres", "seed"):
        assert [row[key] for row in short] == [row[key] for row in full]
    assert all(float(s["fall_distance"]) < float(f["fall_distance"]) for s, f in zip(short, full))
    counts = write_tables(load_sweep(_sweep_file(tmp_path, "short", SWEEP)))   # runs to the bottom
    assert (counts["completed"], counts["missing"]) == (0, 4)


def test_incomplete_realizations_are_counted_and_left_out_of_the_means(tmp_path):
    text = SWEEP.replace('[grid]\n"fibres.concentration" = [0.5, 1.0]',
                         '[grid]\n"numerics.max_events" = [1]\n"fibres.concentration" = [3.0]')
    sweep = load_sweep(_sweep_file(tmp_path, "cut", text))
    for job in sweep.jobs:   # in this process: no pool needed for the aggregation check
        _write_result(sweep, job, run_realization(_payload(sweep, job)))
    counts = write_tables(sweep)
    assert (counts["completed"], counts["incomplete"], counts["missing"]) == (0, 2, 0)
    results = _rows(tmp_path / "cut" / "results.csv")
    assert {r["status"] for r in results} == {"event_limit"} and {r["drag_coefficient"] for r in results} == {""}
    (point,) = _rows(tmp_path / "cut" / "points.csv")
    assert (point["completed"], point["incomplete"], point["drag_coefficient"], point["D_v"]) == ("0", "2", "", "")


# ---------------------------------------------------------------- bad sweep files

GOOD = '[sweep]\nbase = "default"\nrealizations = 1\nseed = 1\noutput = "o"\n'
BAD_SWEEPS = [
    ("[sweep\n", "not valid TOML"),
    ('[grid]\n"fibres.concentration" = [1]\n', "[sweep]"),
    (GOOD.replace("realizations = 1", "realizations = 0"), "sweep.realizations"),
    (GOOD.replace("realizations = 1", 'realizations = "two"'), "sweep.realizations"),
    (GOOD.replace("seed = 1", "seed = -1"), "sweep.seed"),
    (GOOD.replace("seed = 1\n", ""), "sweep.seed"),
    (GOOD.replace('"default"', '"no-such-scene"'), "sweep.base"),
    (GOOD + "workers = 0\n", "sweep.workers"),
    (GOOD + "record = 1\n", "sweep.record"),
    (GOOD + 'paired = "yes"\n', "sweep.paired"),
    (GOOD + "colour = 1\n", "sweep.colour"),
    (GOOD + "[extra]\n", "[extra]"),
    (GOOD + '[sweep.set]\n"fibres.colour" = 1\n', "fibres.colour"),
    (GOOD + '[sweep.set]\n"scene.seed" = 1\n', "scene.seed"),
    (GOOD + '[sweep.set]\n"column.height" = 10\n', "column.height"),
    (GOOD + '[grid]\n"sphere.diameter" = 0.5\n', "sphere.diameter"),
    (GOOD + '[grid]\n"sphere.diameter" = []\n', "sphere.diameter"),
    (GOOD + '[grid]\n"sphere.diameter" = [0.5, -1]\n', "grid point 1 (sphere.diameter = -1)"),
    (GOOD + '[grid]\n"fibres.orientation" = ["isotropic", "sideways"]\n', "fibres.orientation"),
    (GOOD + '[grid]\n"nosection.key" = [1]\n', "nosection"),
    (GOOD + '[grid]\nconcentration = [1]\n', "concentration"),
    (GOOD + '[sweep.set]\n"sphere.diameter" = 1\n[grid]\n"sphere.diameter" = [1]\n', "sphere.diameter"),
]


@pytest.mark.parametrize("text, named", BAD_SWEEPS)
def test_bad_sweep_file_gets_one_line_and_exit_2(text, named, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert main(["sweep", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("tfibre: error: ") and "Traceback" not in err
    assert named in err
    assert not (tmp_path / "o").exists()
    with pytest.raises(SweepError):
        load_sweep(path)


def test_missing_sweep_file_and_bad_workers_get_exit_2(tmp_path, capsys):
    assert main(["sweep", str(tmp_path / "none.toml")]) == 2
    path = tmp_path / "ok.toml"
    path.write_text(GOOD)
    assert main(["sweep", str(path), "--workers", "0"]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert len(lines) == 2 and "none.toml" in lines[0] and "--workers" in lines[1]


# ---------------------------------------------------------------- statistics

@pytest.mark.parametrize("n", [2, 3, 10, 25])
def test_confidence_interval_matches_scipy_t_interval(n):
    values = np.random.default_rng(n).normal(3.0, 0.7, n)
    mean, half = confidence_interval(values, 0.9)
    low, high = stats.t.interval(0.9, n - 1, loc=np.mean(values), scale=stats.sem(values))
    assert mean == pytest.approx(0.5 * (low + high), rel=1e-14)
    assert half == pytest.approx(0.5 * (high - low), rel=1e-12)
    assert confidence_interval(list(values) + [None, math.nan]) == pytest.approx((mean, half), rel=1e-14)


def test_entrance_length_fit_recovers_a_known_e_folding_depth():
    rng = np.random.default_rng(3)
    depth_bin, length, far = 0.5, 3.8, 0.55
    depths = (np.arange(64) + 0.5) * depth_bin
    profiles = [list(entrance_speed(depths, far, length) + rng.normal(0, 0.02, depths.size)) for _ in range(25)]
    profiles[0][-3:] = [None] * 3        # a bin not crossed in one realization
    centres, mean, half, count = mean_speed_profile(profiles, depth_bin)
    assert np.allclose(centres, depths) and count[-1] == 24 and count[0] == 25
    assert np.all(np.abs(mean - entrance_speed(depths, far, length)) < 3 * half + 1e-12)
    fitted, fitted_far = entrance_length(centres, mean)
    assert fitted == pytest.approx(length, rel=0.05) and fitted_far == pytest.approx(far, abs=0.01)
    assert entrance_length(depths, entrance_speed(depths, 0.3, 2.0)) == pytest.approx((2.0, 0.3), rel=1e-6)
    assert math.isnan(entrance_length(depths, np.ones_like(depths))[0])   # no decay: no length


def _random_walks(rng, count, d_h, d_v, speed=0.8, height=40.0, interval=0.25):
    """Paths [t, x, y, z] of a sphere falling at `speed` with diffusivities d_h, d_v."""
    steps = int((height + 2.0) / speed / interval) + 40
    t = np.arange(steps) * interval
    paths = []
    for _ in range(count):
        xy = 3.0 + np.vstack([[0, 0], np.cumsum(rng.normal(0, math.sqrt(2 * d_h * interval), (steps - 1, 2)), 0)])
        z = height + 1.0 - speed * t + np.concatenate([[0], np.cumsum(rng.normal(0, math.sqrt(2 * d_v * interval),
                                                                                    steps - 1))])
        paths.append(np.column_stack([t, xy, z]).tolist())
    return paths, height


def test_diffusivities_recover_known_values_from_synthetic_random_walks():
    d_h, d_v, count = 0.03, 0.08, 60
    paths, height = _random_walks(np.random.default_rng(7), count, d_h, d_v)
    t = stats.t.ppf(0.95, count - 1)
    for index, truth in ((0, d_h), (1, d_v)):
        estimate, half = jackknife_interval(lambda p: diffusivities(p, height)[index], paths)
        error = half / t                                   # the jackknife standard error
        assert estimate == pytest.approx(diffusivities(paths, height)[index])
        assert abs(estimate - truth) < 4 * error and error < 0.35 * truth, (index, estimate, error)
    still = [[[row[0], 3.0, 3.0, height + 1.0 - 0.8 * row[0]] for row in path] for path in paths[:5]]
    assert diffusivities(still, height) == pytest.approx((0.0, 0.0), abs=1e-12)
    assert all(math.isnan(v) for v in diffusivities(paths[:1], height))


def test_numerics_keys_added_later_keep_stored_digests_at_their_defaults():
    """Realizations stored before the engine redesign added numerics keys keep their digest
    (the new keys at their defaults reproduce those results); another value changes it."""
    from tfibre.scene import load_scene
    from tfibre.sweep import scene_digest

    assert scene_digest(load_scene("default").to_dict()) == "152370effbef"   # as stored before
    assert scene_digest(load_scene("default", ["numerics.break_rate=1e-8"]).to_dict()) != "152370effbef"
    # physics.lubrication_gap = "auto" is no lubrication in 3-D (as before it existed), eps_0 = 2 in a monolayer
    monolayer = [scene_digest(load_scene("monolayer", [f"physics.lubrication_gap={gap}"]).to_dict())
                 for gap in ("\"auto\"", "0", "2")]
    assert len(set(monolayer)) == 3


def test_default_auto_start_height_keeps_the_digest_of_a_start_height_of_1():
    from tfibre.scene import load_scene
    from tfibre.sweep import scene_digest

    assert load_scene("default").sphere.start_height == "auto"
    assert scene_digest(load_scene("default", ["sphere.start_height=1.0"]).to_dict()) == "152370effbef"
    assert scene_digest(load_scene("default", ["sphere.start_height=1.5"]).to_dict()) != "152370effbef"


def test_speed_profile_crossings_are_those_of_crossing_time_bit_for_bit():
    """The speed profile's crossing times, vectorized so that a fine depth_bin costs no more
    than the path, are crossing_time's, for levels before, on and after the path's points."""
    from tfibre.observables import crossing_time, crossing_times, speed_profile

    rng = np.random.default_rng(5)
    times = np.cumsum(rng.uniform(0.0, 0.05, 3000))
    depths = np.cumsum(rng.uniform(-0.01, 0.03, 3000)) - 1.0     # rises now and then, as drift may
    levels = np.concatenate([np.linspace(-2.0, depths.max() + 1.0, 5000), depths[::7]])
    expected = np.array([crossing_time(times, depths, level) for level in levels])
    np.testing.assert_array_equal(crossing_times(times, depths, levels), expected)
    started = time.monotonic()
    assert len(speed_profile(times, depths, 1e-5, 30.0)) == 3_000_000
    assert time.monotonic() - started < 10


# ---------------------------------------------------------------- failing early and cleanly

@pytest.mark.parametrize("blocker, named", [
    ("o", "o"),                                       # the output folder is a file
    ("o/results.csv/", "results.csv"),                # a table is a folder
    ("o/realizations", "realizations"),               # realizations/ is a file
])
def test_sweep_outputs_that_cannot_be_written_are_refused_before_anything_runs(blocker, named, tmp_path, capsys):
    path = tmp_path / "s.toml"
    path.write_text(GOOD)
    target = tmp_path / blocker.rstrip("/")
    target.parent.mkdir(parents=True, exist_ok=True)
    target.mkdir() if blocker.endswith("/") else target.write_text("")
    assert main(["sweep", str(path), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err and named in err and "sweep.output" in err
    assert not list(tmp_path.rglob("*.json"))


def _children(pid: int) -> set:
    """Process ids whose parent is `pid` (from /proc: Linux, as the worker clean-up is)."""
    found = set()
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                found.add(int(entry.name))
    return found


def _alive(pid: int) -> bool:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] not in ("Z", "X")
    except OSError:
        return False


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def _worker_processes(pid: int) -> set:
    """The multiprocessing worker processes among the children of `pid`."""
    workers = set()
    for child in _children(pid):
        try:
            command = Path(f"/proc/{child}/cmdline").read_bytes()
        except OSError:
            continue
        if b"spawn_main" in command:
            workers.add(child)
    return workers


@pytest.mark.parametrize("number", [signal.SIGTERM, signal.SIGKILL], ids=["SIGTERM", "SIGKILL"])
def test_signalled_sweep_leaves_no_worker_and_sigterm_writes_the_tables(number, tmp_path):
    """SIGTERM to the sweep process (not its group) while two workers run long realizations: the
    tables are written, exit 143, and the workers are stopped; SIGKILL: the workers die with it
    (PR_SET_PDEATHSIG). Unstopped, each worker would go on for many seconds."""
    text = SWEEP.replace('"column.height" = 16', '"column.height" = 400')
    path = _sweep_file(tmp_path, "signalled", text)
    process = _start_sweep(path, 2, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 120
        while len(_worker_processes(process.pid)) < 2 and process.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
        workers = _worker_processes(process.pid)
        assert process.poll() is None and len(workers) == 2
        time.sleep(3.0)                                  # into their realizations
        os.kill(process.pid, number)
        code = process.wait(timeout=60)
        deadline = time.monotonic() + 10
        while any(_alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not [pid for pid in workers if _alive(pid)]
    finally:
        try:
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        process.wait()
    tables = tmp_path / "signalled" / "points.csv"
    if number == signal.SIGTERM:
        assert code == 143 and "interrupted" in process.stderr.read().decode()
        assert sum(int(point["missing"]) for point in _rows(tables)) == 4
    else:
        assert code == -signal.SIGKILL and not tables.exists()


def test_a_half_done_realization_continues_from_its_checkpoint_to_the_uninterrupted_result(reference, tmp_path):
    import json as json_module

    from tfibre import api, checkpoint
    from tfibre.scene import scene_from_dict

    folder, _, _ = reference
    text = SWEEP.replace('"column.height" = 16', '"column.height" = 16\n"output.checkpoint_interval" = 1.0')
    text = text.replace("workers = 2", "workers = 1\nrecord = true")
    sweep = load_sweep(_sweep_file(tmp_path, "halfdone", text))
    job = sweep.jobs[3]
    payload = _payload(sweep, job)
    os.makedirs(os.path.dirname(payload["checkpoint"]))
    os.makedirs(os.path.dirname(payload["recording"]))
    partial = os.path.join(os.path.dirname(payload["recording"]),
                           ".partial-" + os.path.basename(payload["recording"]))
    checkpoint.source_digest.cache_clear()     # as the sweep's fresh worker process sees the code
    sim = api.simulation(scene_from_dict(job.scene), record=partial, checkpoint=payload["checkpoint"])

    def stop(report, state):          # as a SIGTERM to the worker would, half way down
        if state.sphere_position[2] < 8.0 and sim.stop_request is None:
            sim.stop_request = signal.SIGTERM

    sim.observers.append(api.Callback(stop))
    assert api.finish(sim).status == "interrupted"
    report = run_sweep(sweep, progress=False)
    assert (report.ran, report.failures) == (4, {})
    record = json_module.loads(open(sweep.result_path(job)).read())
    assert record["continued_from"] > 0
    assert not os.listdir(os.path.dirname(payload["checkpoint"])) and not os.path.exists(partial)
    assert api.read_recording(payload["recording"]).summary.completed
    same = ("wall_seconds", "recording")            # this sweep records; the reference does not
    assert _rows(tmp_path / "halfdone" / "results.csv", same) == _rows(folder / "full" / "results.csv", same)


def test_realizations_out_of_wall_time_continue_on_the_next_run_to_the_uninterrupted_result(reference, tmp_path):
    folder, _, _ = reference
    # a budget well below a realization's wall time (about 0.4 s on an idle machine), so that
    # some realization needs a second one however fast the machine is
    text = SWEEP.replace('"column.height" = 16', '"column.height" = 16\n"numerics.max_wall_seconds" = 0.1\n'
                         '"output.checkpoint_interval" = 0.5')
    sweep = load_sweep(_sweep_file(tmp_path, "budget", text))
    runs = 0
    while True:
        report = run_sweep(sweep, progress=False)
        runs += 1
        if report.missing == 0 or runs == 40:
            break
        assert all("max_wall_seconds" in message for message in report.failures.values())
    assert report.missing == 0 and runs > 1                 # some realization needed a second budget
    keep = ("point", "realization", "seed", "status", "drag_coefficient", "steps", "sim_time",
            "mean_contacting_fibres")
    ours = [{k: r[k] for k in keep} for r in _rows(tmp_path / "budget" / "results.csv")]
    theirs = [{k: r[k] for k in keep} for r in _rows(folder / "full" / "results.csv")]
    assert ours == theirs


def test_a_monolayer_summarys_modes_and_blockages_become_result_columns():
    from tfibre.sweep import SUMMARY_COLUMNS, _summary_columns, _summary_value

    plain = {"status": "completed", "events": {"contact_made_sphere_fibre": 3}, "scene": {"column": {"width": 8}},
             "speed_profile": {"speeds": [1.0]}, "path_samples": [[0.0, 1.0]]}
    monolayer = {**plain, "monolayer": {"mode_fractions": {"free_fall": 0.1, "rolling": 0.3, "blocked": 0.6},
                                        "blockages": 23, "mean_blockage_time": 1.08,
                                        "lubrication": {"started": 12, "largest_bundle": 4}}}
    columns = _summary_columns([plain, monolayer])
    assert columns[:len(SUMMARY_COLUMNS)] == list(SUMMARY_COLUMNS)
    assert columns[len(SUMMARY_COLUMNS):] == [
        "monolayer.mode_fractions.free_fall", "monolayer.mode_fractions.rolling", "monolayer.mode_fractions.blocked",
        "monolayer.blockages", "monolayer.mean_blockage_time", "monolayer.lubrication.started",
        "monolayer.lubrication.largest_bundle"]                   # nested scene, profile and path tables are not
    assert _summary_value(monolayer, "monolayer.mode_fractions.blocked") == 0.6
    assert _summary_value(monolayer, "monolayer.blockages") == 23
    assert _summary_value(plain, "monolayer.blockages") is None            # a 3-D realization: empty cell
    assert _summary_value(plain, "events.contact_made_sphere_fibre") == 3
