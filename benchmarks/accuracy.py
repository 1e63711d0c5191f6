"""Benchmark: what each numerics preset costs and what it changes in C_d, on the same seeds.

    python benchmarks/accuracy.py [--seeds 4] [--out benchmarks/accuracy.md]

For paper-n1 (nL^3 = 1, free fibres), paper-n12 (nL^3 = 12) and a pinned
small-sphere bed (sigma = 0.1 L, r = 100, n L sigma^2 = 1/16 in a 4 x 4 x 64
column, the theory-check geometry), each realization (seed 1..S) runs under
the presets "fast", "default" and "accurate". The table gives the wall time per
realization, the mean C_d - 1 with its 90 % interval, and the paired
difference from "accurate" (the same seeds, so the realization-to-realization
scatter cancels) with its 90 % interval. Then the order of accuracy on a case
with an exact answer: a sphere (sigma = 0.5 L) dropped onto a pinned
horizontal fibre 30 degrees off its axis slides round it and falls on; the
time its centre takes from z = 9 to z = 7 (the fibre at z = 8) is
2 + R ln(1/tan 15 deg) - R cos 30 deg with R = sigma/2 (tests/test_engine.py
derives it); the error against max_step, no sliding cap, for both integrators.
"""

import argparse
import math
import os
import platform
import tempfile

import numpy as np

from tfibre import theory
from tfibre.engine import Simulation
from tfibre.observables import confidence_interval
from tfibre.scene import PRESETS, load_scene

SCENES = {
    "paper-n1": ("paper-n1", []),
    "paper-n12": ("paper-n12", []),
    "pinned small sphere": ("default", ["fibres.pinned=true", "fibres.aspect_ratio=100", "sphere.diameter=0.1",
                                        "column.width=4", "column.depth=4", "column.height=64",
                                        "fibres.concentration=6.25"]),
}


def slide_error(max_step, integrator, sigma=0.5, theta0=math.radians(30.0)):
    """(|time error|, steps) of the sphere sliding round a pinned fibre (see the module docstring)."""
    from tfibre.observables import crossing_time

    radius = sigma / 2
    with tempfile.TemporaryDirectory() as folder:
        config = os.path.join(folder, "one.toml")
        with open(config, "w") as stream:
            stream.write(f"fibres = [[2.0, 2.0, 8.0, 0.0, 1.0, 0.0]]\n"
                         f"sphere_position = [{2 + radius * math.sin(theta0)!r}, 2.0, 9.0]\n")
        scene = load_scene(None, [f'fibres.configuration="{config}"', "fibres.pinned=true",
                                  f"sphere.diameter={sigma}", "column.width=4", "column.depth=4",
                                  "column.height=16", f"numerics.max_step={max_step}",
                                  "numerics.contact_turn=0", f"numerics.integrator={integrator}"])
        simulation = Simulation(scene)
        simulation.run()
    times, positions, _ = simulation.trajectory.arrays()
    exact = 2.0 + theory.pinned_fibre_slide_time(sigma, theta0) - radius * math.cos(theta0)
    return abs(crossing_time(times, 9.0 - positions[:, 2], 2.0) - exact), simulation.steps


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "accuracy.md"))
    args = parser.parse_args()
    presets = ("fast", "default", "accurate")
    lines = [f"# Presets: cost and effect on C_d ({platform.machine()}, {os.cpu_count()} cores)", "",
             f"Command: `python benchmarks/accuracy.py --seeds {args.seeds}`; seeds 1..{args.seeds}; "
             "intervals are 90 % Student-t.", "",
             "Presets: " + "; ".join(f"`{name}` {values or '(the defaults)'}" for name, values in PRESETS.items()), "",
             "| scene | preset | wall s / realization | steps / realization | C_d - 1 | C_d - C_d(accurate), paired |",
             "|---|---|---|---|---|---|"]
    for label, (base, sets) in SCENES.items():
        results = {}
        for preset in presets:
            rows = []
            for seed in range(1, args.seeds + 1):
                summary = Simulation(load_scene(base, sets + [f"scene.seed={seed}",
                                                              f"numerics.preset={preset}"])).run()
                assert summary["status"] == "completed", summary["message"]
                rows.append((summary["wall_seconds"], summary["steps"], summary["drag_coefficient"]))
                print(label, preset, seed, rows[-1], flush=True)
            results[preset] = np.array(rows)
        reference = results["accurate"][:, 2]
        for preset in presets:
            wall, steps, drag = results[preset].T
            mean, half = confidence_interval(drag - 1.0)
            diff_mean, diff_half = confidence_interval(drag - reference)
            lines.append(f"| {label} | {preset} | {wall.mean():.2f} | {steps.mean():.0f} | "
                         f"{mean:.4f} +/- {half:.4f} | {diff_mean:+.4f} +/- {diff_half:.4f} |")
    lines += ["", "Order of accuracy: a sphere sliding round a pinned fibre (exact answer; "
              "numerics.contact_turn = 0):", "",
              "| max_step | euler: steps | euler: time error | ratio | midpoint: steps | midpoint: time error | ratio |",
              "|---|---|---|---|---|---|---|"]
    previous = {}
    for max_step in (0.04, 0.02, 0.01, 0.005, 0.0025):
        cells = [f"{max_step:g}"]
        for integrator in ("euler", "midpoint"):
            error, steps = slide_error(max_step, integrator)
            ratio = f"{previous[integrator] / error:.2f}" if integrator in previous else ""
            previous[integrator] = error
            cells += [f"{steps}", f"{error:.2e}", ratio]
        lines.append("| " + " | ".join(cells) + " |")
        print(lines[-1], flush=True)
    with open(args.out, "w") as stream:
        stream.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
