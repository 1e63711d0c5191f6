"""Benchmark: what each numerics preset costs and what it changes in C_d, on the same seeds.

    python benchmarks/accuracy.py [--seeds 4] [--out benchmarks/accuracy.md]

For paper-n1 (nL^3 = 1, free fibres), paper-n12 (nL^3 = 12) and a pinned
small-sphere bed (sigma = 0.1 L, r = 100, n L sigma^2 = 1/16 in a 4 x 4 x 64
column, the theory-check geometry), each realization (seed 1..S) runs under
the presets "fast", "default" and "accurate". The table gives the wall time per
realization, the mean C_d - 1 with its 90 % interval, and the paired
difference from "accurate" (the same seeds, so the realization-to-realization
scatter cancels) with its 90 % interval.
"""

import argparse
import os
import platform

import numpy as np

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
    with open(args.out, "w") as stream:
        stream.write("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
