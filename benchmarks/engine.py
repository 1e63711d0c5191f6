"""Benchmark: wall time per realization and events per second; broad phase Taichi grid vs NumPy.

    python benchmarks/engine.py [--seeds 3] [--out benchmarks/results.md]

Runs, one realization at a time on this machine, the paper-n1 scene
(nL^3 = 1, 8 x 8 x 64, 4,096 fibres) and paper-n12 (nL^3 = 12, 8 x 8 x 32,
24,576 fibres) without hydrodynamics, and times the broad-phase query that
the engine makes every step (sphere plus moving fibres against all fibres)
with the Taichi grid kernel and with the NumPy brute force, side by side.
Targets on the 2-core machine: < 15 s per realization at nL^3 = 1, < 90 s at 12.
"""

import argparse
import os
import platform
import time

import numpy as np

from tfibre.contacts import Grid, brute_force_neighbours
from tfibre.engine import Simulation
from tfibre.scene import load_scene


def realizations(name, seeds):
    rows = []
    for seed in range(1, seeds + 1):
        summary = Simulation(load_scene(name, [f"scene.seed={seed}"])).run()
        events = sum(summary["events"].values())
        rows.append((summary["wall_seconds"], events, summary["steps"], summary["drag_coefficient"]))
    return np.array(rows, dtype=float)


def broad_phase(name, queries, repeats):
    simulation = Simulation(load_scene(name))
    state = simulation.state
    rng = np.random.default_rng(0)
    points = state.centres[rng.choice(len(state.centres), queries, replace=False)]
    radii = np.full(queries, 1.05)
    include = np.ones(len(state.centres), np.int32)
    grid = simulation.grid
    grid.query(points, radii, state.centres, include, method="grid")            # compile / warm up
    start = time.perf_counter()
    for _ in range(repeats):
        fast = grid.query(points, radii, state.centres, include, method="grid")
    grid_time = (time.perf_counter() - start) / repeats
    start = time.perf_counter()
    for _ in range(max(1, repeats // 10)):
        slow = brute_force_neighbours(points, radii, state.centres, include)
    brute_time = (time.perf_counter() - start) / max(1, repeats // 10)
    assert np.array_equal(fast, slow)
    return grid_time, brute_time


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results.md"))
    args = parser.parse_args()
    lines = [f"# Engine benchmark ({platform.processor() or platform.machine()}, {os.cpu_count()} cores)", "",
             f"Command: `python benchmarks/engine.py --seeds {args.seeds}`", "",
             "| scene | fibres | realizations | wall s / realization (mean, max) | events / realization | steps / realization | events / s | steps / s |",
             "|---|---|---|---|---|---|---|---|"]
    for name, fibres in (("paper-n1", 4096), ("paper-n12", 24576)):
        rows = realizations(name, args.seeds)
        wall, events, steps = rows[:, 0], rows[:, 1], rows[:, 2]
        lines.append(f"| {name} | {fibres} | {args.seeds} | {wall.mean():.2f}, {wall.max():.2f} | {events.mean():.0f} | "
                     f"{steps.mean():.0f} | {events.sum() / wall.sum():.1f} | {steps.sum() / wall.sum():.0f} |")
        print(lines[-1], flush=True)
    lines += ["", "Broad phase, one query batch (radius 1.05 L) against all fibres, same results checked equal:", "",
              "| scene | queries | Taichi grid ms | NumPy brute force ms | ratio |", "|---|---|---|---|---|"]
    for name in ("paper-n1", "paper-n12"):
        for queries in (1, 30):
            grid_time, brute_time = broad_phase(name, queries, 200)
            lines.append(f"| {name} | {queries} | {grid_time * 1e3:.3f} | {brute_time * 1e3:.3f} | {brute_time / grid_time:.1f} |")
            print(lines[-1], flush=True)
    with open(args.out, "w") as stream:
        stream.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
