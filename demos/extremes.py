"""Extremes: every case completes with its invariants kept, or stops with a status naming the limit.

    python demos/extremes.py [--budget 60] [--out demos/results/extremes.md]

One realization per cell (seed 1), each with a wall-clock budget
(numerics.max_wall_seconds) so that none can hang. Each row varies one thing
from a small column (4 x 4 x 20, sigma = 0.5 L, r = 20, nL^3 = 3): aspect
ratio 10 to 10^4, sigma/L 0.02 to 10, nL^3 0 to 120, vertical fibres, a
pinned bed, and hand-made configurations (fibres 1e-8 rad from parallel, an
end pushed onto a side, collinear fibres pushed end to end, a sphere next to
the column's side wall, a sphere caged by two pinned fibres). An observer
(tfibre.invariants.InvariantChecker) checks after every step: the sphere-fibre distance is at least sigma/2 (the
smallest gap), no pair of fibres at more than 1e-6 rad passes through the
other (the triple product keeps its sign while both contact points stay
more than 1e-6 L inside the fibres), no normal force is negative, the sphere never rises by more than
1e-6 L in a step, and nothing is NaN. tests/test_extremes.py runs a subset.
"""

import argparse
import math
import os
import tempfile
import time

from tfibre.engine import Simulation
from tfibre.invariants import InvariantChecker
from tfibre.scene import SceneError, load_scene

BASE = ["column.width=4", "column.depth=4", "column.height=20", "fibres.concentration=3"]


def configuration(folder, name, fibres, sphere):
    path = os.path.join(folder, f"{name}.toml")
    with open(path, "w") as stream:
        stream.write(f"fibres = {[list(map(float, f)) for f in fibres]}\nsphere_position = {list(map(float, sphere))}\n")
    return path


def cells(folder):
    for r in (10, 100, 1000, 10000):
        yield f"aspect ratio {r}", BASE + [f"fibres.aspect_ratio={r}"]
    for sigma in (0.02, 0.1, 0.5, 2.0, 5.0, 10.0):
        width = max(4.0, 3 * sigma)
        yield f"sigma {sigma:g}", BASE + [f"sphere.diameter={sigma}", f"column.width={width}",
                                          f"column.depth={width}", "fibres.concentration=1",
                                          f"sphere.start_height={0.5 * sigma + 0.6}"]
    for n in (0, 1, 10, 40, 120):
        yield f"nL^3 {n}", BASE + [f"fibres.concentration={n}"]
    yield "vertical fibres nL^3 5", BASE + ["fibres.orientation=vertical", "fibres.concentration=5"]
    yield "pinned bed nL^3 10", BASE + ["fibres.pinned=true", "fibres.concentration=10"]
    angle = 1e-8
    yield "fibres 1e-8 rad from parallel", BASE + [
        "fibres.configuration=" + repr(configuration(folder, "parallel", [
            (2, 2, 10, 1, 0, 0), (2, 2, 9.99, math.cos(angle), math.sin(angle), 0)], (2, 2, 11)))]
    yield "end pushed onto a side", BASE + [
        "fibres.configuration=" + repr(configuration(folder, "end-side", [
            (2, 2, 10.5, 0, 0, 1), (2, 2, 9.9, 1, 0, 0)], (2.1, 2, 11.5)))]
    yield "collinear fibres end to end", BASE + [
        "fibres.configuration=" + repr(configuration(folder, "end-end", [
            (2, 2, 10.5, 0, 0, 1), (2, 2, 9.4, 0, 0, 1)], (2.05, 2, 11.5)))]
    yield "sphere at the side wall", BASE + ["sphere.start_height=1"] + [
        "fibres.configuration=" + repr(configuration(folder, "wall", [
            (0.1, 2, 10, 0, 1, 0), (0.3, 2, 6, 1, 1, 0)], (0.05, 2, 12)))]
    yield "caged by two pinned fibres", BASE + ["fibres.pinned=true", "numerics.stall_time=2"] + [
        "fibres.configuration=" + repr(configuration(folder, "cage", [
            (3, 2.85, 10, 1, 0, 0), (3, 3.15, 10, 1, 0, 0)], (3, 3, 10.5)))]


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--budget", type=float, default=60.0, help="wall seconds per cell")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "extremes.md"))
    args = parser.parse_args()
    lines = [f"# Extremes (`python demos/extremes.py --budget {args.budget:g}`)", "",
             "| case | fibres | status | steps | C_d | min gap [L] | crossings | negative forces | "
             "max rise [L] | NaN | wall s | message |", "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as folder:
        for name, sets in cells(folder):
            sets = sets + [f"numerics.max_wall_seconds={args.budget}"]
            began = time.perf_counter()
            try:
                checker = InvariantChecker()
                simulation = Simulation(load_scene(None, sets), observers=(checker,))
                summary = simulation.run()
            except SceneError as error:
                lines.append(f"| {name} | | scene refused | | | | | | | | | {error} |")
                print(lines[-1], flush=True)
                continue
            wall = time.perf_counter() - began
            drag = "" if summary["drag_coefficient"] is None else f"{summary['drag_coefficient']:.4f}"
            message = summary["message"].replace("|", "/")[:120]
            lines.append(f"| {name} | {summary['fibre_count']} | {summary['status']} | {summary['steps']} | {drag} | "
                         f"{checker.min_gap:.2e} | {checker.crossings} | {checker.negative_forces} | "
                         f"{checker.max_rise:.1e} | {checker.nan} | {wall:.1f} | {message} |")
            print(lines[-1], flush=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as stream:
        stream.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
