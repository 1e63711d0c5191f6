"""Benchmark: wall time per realization, old commit against this tree; candidate search against movers.

    python benchmarks/engine.py [--seeds 3 | --seed-values S1,S2] [--against 44b5cb9] [--out benchmarks/results.md]
        [--scenes paper-n1,paper-n12] [--sections realizations,candidates,all-movers,broad-phase]
        [--old-budget 0] [--new-budget 0] [--old-without KEY,...] [--set KEY=VALUE,...]

1. Realizations of the `--scenes` (default paper-n1: nL^3 = 1, 8 x 8 x 64, 4,096
   fibres, and paper-n12: nL^3 = 12, 8 x 8 x 32, 24,576 fibres; also the large-sphere
   points of Figs. 9-11, named sigmaS-nC, e.g. sigma10-n0.6, sigma5-n0.6, sigma2-n11.4:
   the scene of demos/sweeps/figures/drag-nC-sS.toml with r = 20; and hydro-nC, the
   Fig. 5 column with hydrodynamics at nL^3 = C; and dense-nC, the default scene at
   nL^3 = C in Fig. 14's 8 x 8 x 32 column, e.g. dense-n120 (245,760 fibres); and any
   figure sweep of demos/sweeps/figures by name, e.g. fig19-n2-s0.3, with `--seed-values`
   its realizations' seeds (their summaries' scene.seed); the others without hydrodynamics),
   run by this tree and by the commit `--against` (checked out in a temporary git
   worktree), interleaved one realization at a time in fresh processes on the
   same machine. The time is the summary's `wall_seconds` (the event loop,
   without start-up). The table says on how many seeds C_d and steps are the same
   (README, "Performance") and each scene's largest peak resident memory (ru_maxrss of
   the realization's process). `--old-budget S` stops the old commit's realizations
   after S seconds (numerics.max_wall_seconds; 0: none), `--new-budget S` this tree's;
   the table then compares the fall per wall second (L/s) instead, for realizations too
   long to run whole (a run stopped early has not yet met the slower deep column, so its
   L/s flatters it).
2. The candidate search of one step (broadphase.BroadPhase.candidates) on
   paper-n12 with m movers (1k, 5k, all 24,576) at random speeds, against the
   m^2 all-pairs search the engine made before for the moving-moving pairs.
3. A realization of paper-n1 with every fibre declared movable
   (numerics.moving_fibres = "all"): the whole loop with 4,096 movers.
4. The broad-phase query, Taichi grid against NumPy brute force, side by side.
Targets on the 2-core machine: < 15 s per realization at nL^3 = 1, < 90 s at 12;
< 5 min for sigma10-n0.6 and sigma2-n11.4 (issue 13); dense-n120 < 5 min without friction,
< 10 with, peak memory < 4 GB (issue 10).
"""

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RUN = ("import json, resource, sys; from tfibre.engine import Simulation; from tfibre.scene import load_scene; "
       "s = Simulation(load_scene(sys.argv[1], sys.argv[2:])).run(); "
       "r = {k: s[k] for k in ('wall_seconds', 'drag_coefficient', 'steps', 'events', "
       "'status', 'fall_distance', 'fibre_count')}; "
       "r['peak_mb'] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024; print(json.dumps(r))")
FIGURE_SCENES = os.path.join(ROOT, "demos", "sweeps", "figures")


def _toml_value(value) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    return json.dumps(value) if isinstance(value, str) else repr(value)


def scene_of(name: str) -> tuple[str, list]:
    """(base scene, overrides) of a benchmark scene: a built-in name; sigmaS-nC, the
    Figs. 9-11 point of demos/sweeps/figures/drag-nC-sS.toml (its keys, r = 20); hydro-nC,
    the Fig. 5 scene of demos/sweeps/figures/fig5-s0.5.toml (6 x 6 x 64, sigma = 0.5, r = 20,
    numerics.hydro_refresh = 0.03) with hydrodynamics at nL^3 = C; dense-nC, the default
    scene at nL^3 = C in Fig. 14's dense column, 8 x 8 x 32 (nL^3 = 120: 245,760 fibres); or
    the name of a figure sweep in demos/sweeps/figures (fig19-n2-s0.3: its fixed keys)."""
    import tomllib
    if name.startswith("dense-n"):
        return "default", [f"scene.name={name}", "column.width=8.0", "column.depth=8.0", "column.height=32.0",
                           f"fibres.concentration={float(name[len('dense-n'):])!r}"]
    if name.startswith("hydro-n"):
        with open(os.path.join(FIGURE_SCENES, "fig5-s0.5.toml"), "rb") as handle:
            table = tomllib.load(handle)
        table["sweep"]["set"].update({"physics.hydrodynamics": True,
                                      "fibres.concentration": float(name[len("hydro-n"):])})
    elif name.startswith("sigma"):
        sigma, concentration = name[len("sigma"):].split("-n")
        with open(os.path.join(FIGURE_SCENES, f"drag-n{concentration}-s{sigma}.toml"), "rb") as handle:
            table = tomllib.load(handle)
    elif os.path.exists(os.path.join(FIGURE_SCENES, f"{name}.toml")):      # a figure sweep's scene
        with open(os.path.join(FIGURE_SCENES, f"{name}.toml"), "rb") as handle:
            table = tomllib.load(handle)
    else:
        return name, []
    keys = dict(table["sweep"]["set"])
    keys.setdefault("fibres.aspect_ratio", 20.0)
    keys["scene.name"] = name
    return table["sweep"]["base"], [f"{k}={_toml_value(v)}" for k, v in keys.items()]


def _peak(runs) -> str:
    """The largest peak resident memory [MB] of a scene's runs (each its own process)."""
    peaks = [r["peak_mb"] for r in runs if "peak_mb" in r]
    return f"{max(peaks):.0f}" if peaks else "-"


def run_in(tree, name, sets):
    env = dict(os.environ, PYTHONPATH=tree, TI_LOG_LEVEL="error")
    out = subprocess.run([sys.executable, "-c", RUN, name, *sets], capture_output=True, text=True,
                         env=env, cwd=tree, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def old_against_new(against, seeds: list, scenes=("paper-n1", "paper-n12"), old_budget=0.0, new_budget=0.0,
                    old_without=(), extra=()):
    """Rows (scene, fibres, old summaries, new summaries); `old_without`: scene keys left out of
    the old commit's runs (keys it does not know, e.g. numerics.touch_curvature before it existed);
    `extra`: KEY=VALUE keys added to every scene."""
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        tree = os.path.join(folder, "old")
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", "-q", tree, against], check=True)
        try:
            for name in scenes:
                base, keys = scene_of(name)
                keys = keys + list(extra)
                old, new = [], []
                for seed in seeds:
                    sets = keys + [f"scene.seed={seed}"]
                    budget = [f"numerics.max_wall_seconds={old_budget:g}"] if old_budget else []
                    old_sets = [k for k in sets if k.split("=", 1)[0] not in old_without]
                    old.append(run_in(tree, base, old_sets + budget))
                    budget = [f"numerics.max_wall_seconds={new_budget:g}"] if new_budget else []
                    new.append(run_in(ROOT, base, sets + budget))
                    print(name, seed, old[-1]["wall_seconds"], old[-1]["status"], new[-1]["wall_seconds"],
                          new[-1]["status"], old[-1]["drag_coefficient"], new[-1]["drag_coefficient"], flush=True)
                rows.append((name, new[0]["fibre_count"], old, new))
        finally:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", tree], check=True)
    return rows


def candidate_search(movers_list, repeats):
    from tfibre.broadphase import BroadPhase
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    simulation = Simulation(load_scene("paper-n12"))
    state = simulation.state
    n = len(state.centres)
    rng = np.random.default_rng(0)
    rows = []
    for m in movers_list:
        moving = np.sort(rng.choice(n, min(m, n), replace=False)).astype(np.int64)
        speeds = rng.uniform(0.0, 1.0, len(moving))
        broad = BroadPhase(state.centres, simulation.model.column_size)
        broad.candidates(state, 0.5, np.array([0, 0, -1.0]), moving, speeds, 0.025)   # warm up
        start = time.perf_counter()
        for _ in range(repeats):
            found = broad.candidates(state, 0.5, np.array([0, 0, -1.0]), moving, speeds, 0.025)
        grid_time = (time.perf_counter() - start) / repeats
        pairs = m * (m - 1) // 2
        old_time = None
        if pairs <= 2e7:   # the m^2 search the engine made before (np.triu_indices over movers)
            start = time.perf_counter()
            ia, ib = np.triu_indices(len(moving), 1)
            gap = np.linalg.norm(state.centres[moving[ia]] - state.centres[moving[ib]], axis=1)
            close = gap <= 1.0 + (speeds[ia] + speeds[ib]) * 0.025
            old_time = time.perf_counter() - start
            moving_moving = int(np.count_nonzero(np.isin(found.pair_b, moving)))
            assert moving_moving == int(np.count_nonzero(close))
        rows.append((len(moving), len(found.pair_a), grid_time, old_time, pairs))
        print(rows[-1], flush=True)
    return rows


def broad_phase(name, queries, repeats):
    from tfibre.broadphase import brute_force_neighbours
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    simulation = Simulation(load_scene(name))
    state = simulation.state
    rng = np.random.default_rng(0)
    points = state.centres[rng.choice(len(state.centres), queries, replace=False)]
    radii = np.full(queries, 1.05)
    include = np.ones(len(state.centres), np.int32)
    grid = simulation.broadphase.grid
    grid.query(points, radii, state.centres, include, method="grid")            # compile / warm up
    start = time.perf_counter()
    for _ in range(repeats):
        fast = grid.query(points, radii, state.centres, include, method="grid")
    grid_time = (time.perf_counter() - start) / repeats
    start = time.perf_counter()
    for _ in range(max(1, repeats // 10)):
        slow = brute_force_neighbours(points, radii, state.centres, include)
    brute_time = (time.perf_counter() - start) / max(1, repeats // 10)
    start = time.perf_counter()
    for _ in range(repeats):
        cells = grid.query(points, radii, state.centres, include, method="cells")
    cells_time = (time.perf_counter() - start) / repeats
    assert np.array_equal(fast, slow) and np.array_equal(cells, slow)
    return grid_time, brute_time, cells_time


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3, help="seeds 1 to this")
    parser.add_argument("--seed-values", default="",
                        help="comma-separated seeds instead (e.g. a figure sweep's realizations)")
    parser.add_argument("--against", default="44b5cb9", help="the commit to compare with")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results.md"))
    parser.add_argument("--scenes", default="paper-n1,paper-n12",
                        help="comma-separated: built-in scenes and sigmaS-nC figure points (sigma10-n0.6)")
    parser.add_argument("--sections", default="realizations,candidates,all-movers,broad-phase",
                        help="which parts to run (comma-separated)")
    parser.add_argument("--old-budget", type=float, default=0.0,
                        help="stop the old commit's realizations after this many seconds (0: none)")
    parser.add_argument("--new-budget", type=float, default=0.0,
                        help="stop this tree's realizations after this many seconds (0: none)")
    parser.add_argument("--old-without", default="",
                        help="comma-separated scene keys left out of the old commit's runs (keys it does not know)")
    parser.add_argument("--set", default="", dest="extra",
                        help="comma-separated KEY=VALUE scene keys added to every scene, both trees "
                             "(e.g. numerics.hydro_refresh_bands=3)")
    args = parser.parse_args()
    sections = set(args.sections.split(","))
    load = os.getloadavg()[0]
    command = " ".join(["python benchmarks/engine.py"] + sys.argv[1:])
    lines = [f"# Engine benchmark ({platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
             f"load average {load:.1f} at the start)", "", f"Command: `{command}`"]
    if "realizations" in sections:
        lines += ["", f"Wall time per realization (the event loop), commit {args.against} against this tree, "
                  "interleaved, same seeds"
                  + (f"; the old commit's runs stopped after {args.old_budget:g} s, so the fall per wall "
                     "second (L/s) compares them" if args.old_budget else "") + ":", "",
                  "| scene | fibres | realizations | old s (mean, max) | new s (mean, max) | new / old | "
                  "old, new L fallen per wall s | new status | events / realization | steps / realization | "
                  "same C_d and steps | largest C_d difference | old, new peak memory MB |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        scenes = [name for name in args.scenes.split(",") if name]
        if args.old_without:
            lines.insert(-2, f"The old commit's runs leave out {args.old_without} (a key it does not know).")
            lines.insert(-2, "")
        if args.extra:
            lines.insert(-2, f"Every run sets {args.extra}.")
            lines.insert(-2, "")
        seeds = ([int(v) for v in args.seed_values.split(",")] if args.seed_values
                 else list(range(1, args.seeds + 1)))
        for name, fibres, old, new in old_against_new(args.against, seeds, scenes, args.old_budget,
                                                      args.new_budget, tuple(filter(None, args.old_without.split(","))),
                                                      tuple(filter(None, args.extra.split(",")))):
            t_old = np.array([r["wall_seconds"] for r in old])
            t_new = np.array([r["wall_seconds"] for r in new])
            rate_old = sum(r["fall_distance"] for r in old) / t_old.sum()
            rate_new = sum(r["fall_distance"] for r in new) / t_new.sum()
            events = np.mean([sum(r["events"].values()) for r in new])
            steps = np.mean([r["steps"] for r in new])
            status = ", ".join(sorted({r["status"] for r in new}))
            stopped = sum(r["status"] == "wall_limit" for r in old + new)
            same = sum(o["drag_coefficient"] == n["drag_coefficient"] and o["steps"] == n["steps"]
                       for o, n in zip(old, new))
            same_text = f"{same} of {len(old)}" + (f" (runs stopped by a budget: {stopped})" if stopped else "")
            ratio = f"{t_new.sum() / t_old.sum():.2f}" if not stopped else f"{rate_old / rate_new:.2f} (by L/s)"
            differences = [abs(o["drag_coefficient"] - n["drag_coefficient"]) for o, n in zip(old, new)
                           if o["drag_coefficient"] is not None and n["drag_coefficient"] is not None]
            difference = f"{max(differences):.1e}" if differences else "-"
            lines.append(f"| {name} | {fibres} | {len(seeds)} | {t_old.mean():.2f}, {t_old.max():.2f} | "
                         f"{t_new.mean():.2f}, {t_new.max():.2f} | {ratio} | {rate_old:.3f}, {rate_new:.3f} | "
                         f"{status} | {events:.0f} | {steps:.0f} | {same_text} | {difference} | "
                         f"{_peak(old)}, {_peak(new)} |")
    if "candidates" not in sections:
        return finish(args, lines, sections)
    lines += ["", "Candidate search of one step on paper-n12 (24,576 fibres) with m movers at random "
              "speeds in [0, 1] U0, step 0.025 (mean of 20):", "",
              "| movers m | candidate pairs | BroadPhase.candidates ms | per mover us | "
              "m^2 search before (moving-moving only) ms | m(m-1)/2 pairs |", "|---|---|---|---|---|---|"]
    for m, pairs, grid_time, old_time, all_pairs in candidate_search((1000, 5000, 24576), 20):
        before = f"{old_time * 1e3:.1f}" if old_time is not None else f"not run ({all_pairs:.1e} pairs)"
        lines.append(f"| {m} | {pairs} | {grid_time * 1e3:.1f} | {grid_time / m * 1e6:.2f} | {before} | "
                     f"{all_pairs:.2e} |")
    return finish(args, lines, sections)


def finish(args, lines, sections):
    """The remaining sections (all-movers, broad-phase), then write the table."""
    if "all-movers" in sections:
        all_movers(lines)
    if "broad-phase" in sections:
        broad_phase_table(lines)
    with open(args.out, "w") as stream:
        stream.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def all_movers(lines):
    everyone = run_in(ROOT, "paper-n1", ['numerics.moving_fibres="all"'])
    cluster = run_in(ROOT, "paper-n1", [])
    lines += ["", f"paper-n1 (seed 1) with every fibre movable (numerics.moving_fibres = \"all\", 4,096 movers): "
              f"{everyone['wall_seconds']:.1f} s, {everyone['steps']} steps, C_d {everyone['drag_coefficient']:.10f}; "
              f"cluster rule: {cluster['wall_seconds']:.1f} s, {cluster['steps']} steps, "
              f"C_d {cluster['drag_coefficient']:.10f}."]


def broad_phase_table(lines):
    lines += ["", "Broad phase, one query batch (radius 1.05 L) against all fibres, same results checked equal "
              "(the engine uses the brute force where queries x fibres <= 8192, else the NumPy search of "
              "the grid cells where they hold at most 4,096 fibres, else the Taichi kernel):", "",
              "| scene | queries | Taichi grid ms | NumPy brute force ms | NumPy grid cells ms | "
              "brute / Taichi |", "|---|---|---|---|---|---|"]
    for name in ("paper-n1", "paper-n12"):
        for queries in (1, 30):
            grid_time, brute_time, cells_time = broad_phase(name, queries, 200)
            lines.append(f"| {name} | {queries} | {grid_time * 1e3:.3f} | {brute_time * 1e3:.3f} | "
                         f"{cells_time * 1e3:.3f} | {brute_time / grid_time:.1f} |")


if __name__ == "__main__":
    main()
