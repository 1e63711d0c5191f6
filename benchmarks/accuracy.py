"""Benchmark: what each numerics preset and each accuracy knob costs and changes in C_d, same seeds.

    python benchmarks/accuracy.py [--seeds 4] [--workers 2] [--out benchmarks/accuracy.md]

For paper-n1 (nL^3 = 1, free fibres), paper-n12 (nL^3 = 12) and a pinned
small-sphere bed (sigma = 0.1 L, r = 100, n L sigma^2 = 1/16 in a 4 x 4 x 64
column, the theory-check geometry), each realization (seed 1..S) runs under
the presets "fast", "default" and "accurate", under one-knob variations of
"default" (each changes one key), and under a converged reference (the
accurate preset with half its step and sliding cap). The table gives the wall
time per realization (one process per core: --workers), the mean C_d - 1 with
its 90 % interval, and the paired difference from the reference (the same
seeds, so the realization-to-realization scatter cancels; in the chaotic
dense paper-n12 the paths part, and the paired difference is scatter too)
with its 90 % interval; the plot (accuracy.png) draws that difference against
the wall time. Then the order of accuracy on a case with an exact answer: a
sphere (sigma = 0.5 L) dropped onto a pinned horizontal fibre 30 degrees off
its axis slides round it and falls on; the time its centre takes from z = 9
to z = 7 (the fibre at z = 8) is 2 + R ln(1/tan 15 deg) - R cos 30 deg with
R = sigma/2 (tfibre.theory.pinned_fibre_slide_time); the error against
max_step, no sliding cap, for both integrators.
"""

import argparse
import json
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
    times, positions, _, _ = simulation.trajectory.arrays()
    exact = 2.0 + theory.pinned_fibre_slide_time(sigma, theta0) - radius * math.cos(theta0)
    return abs(crossing_time(times, 9.0 - positions[:, 2], 2.0) - exact), simulation.steps


# (label, overrides): the presets, one-knob variations of "default", and the converged reference
SETTINGS = [
    ("fast", ["numerics.preset=fast"]),
    ("default", []),
    ("accurate", ["numerics.preset=accurate"]),
    ("max_step 0.05", ["numerics.max_step=0.05"]),
    ("max_step 0.0125", ["numerics.max_step=0.0125"]),
    ("contact_turn 0.2", ["numerics.contact_turn=0.2"]),
    ("contact_turn 0.05", ["numerics.contact_turn=0.05"]),
    ("integrator midpoint", ["numerics.integrator=midpoint"]),
    ("gap_tolerance 1e-8", ["numerics.gap_tolerance=1e-8"]),
    ("gap_tolerance 1e-10", ["numerics.gap_tolerance=1e-10"]),
    ("slide_samples 4", ["numerics.slide_samples=4"]),
    ("lcp_tolerance 1e-8", ["numerics.lcp_tolerance=1e-8"]),
    ("reference", ["numerics.preset=accurate", "numerics.max_step=0.0025", "numerics.contact_turn=0.015"]),
]


def run_one(job):
    """{label, setting, seed, wall, steps, drag (None unless completed), status, message} of one
    realization (in a worker process)."""
    label, setting, sets, seed = job
    base, scene_sets = SCENES[label]
    summary = Simulation(load_scene(base, scene_sets + sets + [f"scene.seed={seed}"])).run()
    return {"label": label, "setting": setting, "seed": seed, "wall": summary["wall_seconds"],
            "steps": summary["steps"], "drag": summary["drag_coefficient"], "status": summary["status"],
            "message": summary["message"]}


def _drag(row) -> float:
    return math.nan if row["drag"] is None else row["drag"]


def plot(table, path):
    """Wall time against C_d - C_d(reference) per scene (paired, 90 % interval), one point per
    setting; settings with the default's C_d (to 1e-7) are drawn but not labelled."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, axes = plt.subplots(1, len(SCENES), figsize=(5.6 * len(SCENES), 4.8), constrained_layout=True)
    for axis, label in zip(axes, SCENES):
        default = table[label]["default"][1:]
        for setting, (wall, diff, half) in table[label].items():
            if setting == "reference":
                continue
            preset = setting in ("fast", "default", "accurate")
            axis.errorbar(wall, diff, yerr=None if math.isnan(half) else half,
                          fmt="s" if preset else "o", color="C3" if preset else "C0", capsize=3)
            if preset or not np.allclose((diff, half), default, rtol=0.0, atol=1e-7, equal_nan=True):
                axis.annotate(setting, (wall, diff), fontsize=7, xytext=(4, 3), textcoords="offset points")
        axis.axhline(0.0, color="0.6", lw=0.8)
        axis.set_xscale("log")
        axis.set_yscale("symlog", linthresh=1e-4)
        axis.set_xlabel("wall time per realization [s]")
        axis.set_ylabel("C_d - C_d(reference), paired, 90 % interval")
        axis.set_title(f"{label} (unlabelled: C_d as default's to 1e-7)", fontsize=10)
    figure.savefig(path, dpi=110)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "accuracy.md"))
    args = parser.parse_args()
    from concurrent.futures import ProcessPoolExecutor

    # every realization's result is kept in OUT.jsonl as it arrives; a rerun reuses them
    store = os.path.splitext(args.out)[0] + ".jsonl"
    results = {}
    if os.path.exists(store):
        with open(store) as stream:
            for line in stream:
                row = json.loads(line)
                results[row["label"], row["setting"], row["seed"]] = row
    jobs = [(label, setting, sets, seed) for label in SCENES for setting, sets in SETTINGS
            for seed in range(1, args.seeds + 1) if (label, setting, seed) not in results]
    jobs.sort(key=lambda job: job[1] != "reference")         # the longest first
    with ProcessPoolExecutor(max_workers=args.workers) as pool, open(store, "a") as stream:
        for row in pool.map(run_one, jobs):
            results[row["label"], row["setting"], row["seed"]] = row
            stream.write(json.dumps(row) + "\n")
            stream.flush()
            print(row, flush=True)
    lines = [f"# Accuracy knobs and presets: cost and effect on C_d ({platform.machine()}, "
             f"{os.cpu_count()} cores, {args.workers} realizations at a time)", "",
             f"Command: `python benchmarks/accuracy.py --seeds {args.seeds} --workers {args.workers}`; "
             f"seeds 1..{args.seeds}; intervals are 90 % Student-t; the plot is accuracy.png.", "",
             "Presets: " + "; ".join(f"`{name}` {values or '(the defaults)'}" for name, values in PRESETS.items()),
             "", "Reference: " + ", ".join(dict(SETTINGS)["reference"]) + ".", "",
             "| scene | setting | wall s / realization | steps / realization | C_d - 1 | "
             "C_d - C_d(reference), paired |", "|---|---|---|---|---|---|"]
    table, failed = {}, []
    seeds = range(1, args.seeds + 1)
    for label in SCENES:
        table[label] = {}
        reference = np.array([_drag(results[label, "reference", seed]) for seed in seeds])
        for setting, _ in SETTINGS:
            rows = [results[label, setting, seed] for seed in seeds]
            failed += [f"{label}, {setting}, seed {row['seed']}: {row['status']} ({row['message']})"
                       for row in rows if row["status"] != "completed"]
            wall = np.mean([row["wall"] for row in rows])
            steps = np.mean([row["steps"] for row in rows])
            drag = np.array([_drag(row) for row in rows])
            mean, half = confidence_interval(drag - 1.0)
            diff_mean, diff_half = confidence_interval(drag - reference)
            table[label][setting] = (wall, diff_mean, diff_half)
            done = int(np.isfinite(drag - reference).sum())
            lines.append(f"| {label} | {setting} | {wall:.2f} | {steps:.0f} | "
                         f"{mean:.4f} +/- {half:.4f} | {diff_mean:+.5f} +/- {diff_half:.5f}"
                         + (f" ({done} of {args.seeds} seeds)" if done < args.seeds else "") + " |")
    if failed:
        lines += ["", "Realizations that did not complete (left out of the means):", ""]
        lines += [f"* {line}" for line in failed]
    plot(table, os.path.join(os.path.dirname(args.out), "accuracy.png"))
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
