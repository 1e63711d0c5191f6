"""Benchmark: the hydrodynamic accuracy knobs, cost and effect on C_d on the same seeds.

Every setting runs the same seeds (each realization in its own process, --workers at a
time); the table gives wall time, steps, C_d, contacting fibres, and the per-seed C_d
difference from the paper's method (the first setting) with its mean and standard error.
A second table times single steps of the nL^3 = 1, 6 x 6 x 64 column (2,304 fibres) for
each refresh threshold.

    python benchmarks/hydro_knobs.py --seeds 4 --workers 2 --out benchmarks/hydro-knobs.md
    python benchmarks/hydro_knobs.py --only multipoles --seeds 3 --out benchmarks/hydro-knobs-far.md

--only TEXT[,TEXT...] runs the paper method and the settings whose name contains one of the
TEXTs (side by side, the same seeds).

Scene: sigma = 0.5 L, r = 20, nL^3 = 1, random orientation, a 3 x 3 x 32 column (288
fibres: small enough to run every setting; the knobs' effects, not the paper's C_d).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor

BASE = ["physics.hydrodynamics=true", "fibres.concentration=1", "column.width=3", "column.depth=3",
        "column.height=32"]

SETTINGS = [
    ("paper method (default)", []),
    ("outer Simpson everywhere", ['numerics.hydro_outer="simpson"']),
    ("intervals (6, 4)", ["numerics.hydro_intervals_near=6", "numerics.hydro_intervals_far=4"]),
    ("intervals (20, 12)", ["numerics.hydro_intervals_near=20", "numerics.hydro_intervals_far=12"]),
    ("refresh 1e-3 L", ["numerics.hydro_refresh=0.001"]),
    ("refresh 1e-2 L", ["numerics.hydro_refresh=0.01"]),
    ("refresh 3e-2 L", ["numerics.hydro_refresh=0.03"]),
    ("refresh 1e-2 L, distance bands 3", ["numerics.hydro_refresh=0.01", "numerics.hydro_refresh_bands=3"]),
    ("refresh 3e-2 L, distance bands 3", ["numerics.hydro_refresh=0.03", "numerics.hydro_refresh_bands=3"]),
    ("point multipoles beyond 2 L", ["numerics.hydro_far_distance=2"]),
    ("point multipoles beyond 4 L", ["numerics.hydro_far_distance=4"]),
    ("multipoles beyond 3 L + refresh 3e-2 L", ["numerics.hydro_far_distance=3", "numerics.hydro_refresh=0.03"]),
    ("refresh 3e-2 L, distance bands 5", ["numerics.hydro_refresh=0.03", "numerics.hydro_refresh_bands=5"]),
    ("refresh 1e-1 L, distance bands 3", ["numerics.hydro_refresh=0.1", "numerics.hydro_refresh_bands=3"]),
    ("stresslet tolerance 1e-8", ["numerics.hydro_tolerance=1e-8"]),
    ("the fast preset's hydrodynamic knobs (refresh 1e-1 L, 3 bands, multipoles beyond 4 L, tolerance 1e-8)",
     ["numerics.hydro_refresh=0.1", "numerics.hydro_refresh_bands=3", "numerics.hydro_far_distance=4",
      "numerics.hydro_tolerance=1e-8"]),
    ("numerics.preset = fast (those four, max_step 0.05, contact_turn 0.2, slide_samples 8)", ["numerics.preset=fast"]),
    ("no hydrodynamics", ["physics.hydrodynamics=false"]),
]

def _chosen(only: str, name: str) -> bool:
    """Whether --only's comma-separated texts pick the setting `name` (every one when empty)."""
    return any(text in name for text in only.split(","))


STEP_CHILD = r"""
import json, sys, time
from tfibre.engine import Simulation
from tfibre.scene import load_scene
scene = load_scene("default", json.loads(sys.argv[1]))
simulation = Simulation(scene)
simulation.step()                                   # Taichi compilation, first integrals
start = time.perf_counter()
steps = int(sys.argv[2])
for _ in range(steps):
    simulation.step()
wall = (time.perf_counter() - start) / steps
m = simulation.mobility
print(json.dumps({"fibres": simulation.model.fibre_count, "per_step": wall,
                  "blocks_per_step": m.pair_blocks / (steps + 1), "factorizations": m.factorizations}))
"""


def run_one(overrides, seed):
    sets = [a for o in BASE + overrides + [f"scene.seed={seed}"] for a in ("--set", o)]
    out = f"/tmp/hydro-knobs-{os.getpid()}-{abs(hash((tuple(overrides), seed)))}.json"
    start = time.perf_counter()
    subprocess.run([sys.executable, "-m", "tfibre", "run", "default", *sets, "--quiet", "--summary", out],
                   check=True)
    summary = json.load(open(out))
    os.remove(out)
    summary["wall"] = time.perf_counter() - start
    return summary


def mean_error(values):
    n = len(values)
    mean = sum(values) / n
    if n < 2:
        return mean, math.nan
    return mean, math.sqrt(sum((v - mean) ** 2 for v in values) / (n - 1) / n)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=4)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--step-steps", type=int, default=10)
    parser.add_argument("--skip-steps", action="store_true", help="leave out the 2,304-fibre step timing")
    parser.add_argument("--only", default="", help="the paper method and the settings whose name contains this")
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    seeds = list(range(1, args.seeds + 1))
    settings = [row for index, row in enumerate(SETTINGS) if index == 0 or _chosen(args.only, row[0])]
    jobs = [(name, overrides, seed) for name, overrides in settings for seed in seeds]
    with ThreadPoolExecutor(args.workers) as pool:
        results = list(pool.map(lambda job: run_one(job[1], job[2]), jobs))
    by = {}
    for (name, _, seed), summary in zip(jobs, results):
        by.setdefault(name, {})[seed] = summary
    reference = by[SETTINGS[0][0]]
    lines = ["# Hydrodynamic accuracy knobs: cost and effect on C_d (same seeds)", "",
             f"`python benchmarks/hydro_knobs.py --seeds {args.seeds} --workers {args.workers}"
             f"{f' --only {args.only}' if args.only else ''}` on "
             f"{platform.machine()}, {os.cpu_count()} cores ({args.workers} realizations at a time). "
             "Scene: " + ", ".join(BASE) + " (288 fibres), sigma = 0.5 L, r = 20. "
             "dC_d: per-seed difference from the paper's method, mean +- standard error.", "",
             "| setting | wall per realization [s] | steps | C_d | contacting fibres | dC_d vs paper method | max abs dC_d |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, _ in settings:
        runs = by[name]
        wall = mean_error([runs[s]["wall"] for s in seeds])[0]
        steps = mean_error([runs[s]["steps"] for s in seeds])[0]
        cd, cd_err = mean_error([runs[s]["drag_coefficient"] for s in seeds])
        contacts = mean_error([runs[s]["mean_contacting_fibres"] for s in seeds])[0]
        diff = [runs[s]["drag_coefficient"] - reference[s]["drag_coefficient"] for s in seeds]
        d, d_err = mean_error(diff)
        status = {runs[s]["status"] for s in seeds}
        note = "" if status == {"completed"} else f" ({', '.join(sorted(status))})"
        lines.append(f"| {name}{note} | {wall:.0f} | {steps:.0f} | {cd:.4f} +- {cd_err:.4f} | {contacts:.3f} | "
                     f"{d:+.2e} +- {d_err:.1e} | {max(abs(v) for v in diff):.1e} |")
    if not args.skip_steps:
        lines += ["", "Single steps of nL^3 = 1 in a 6 x 6 x 64 column (the paper's Fig. 5 column), "
                  f"sphere entering the top, mean of {args.step_steps} steps after the first:", "",
                  "| setting | fibres | wall per step [s] | pair blocks per step | LU factorizations |",
                  "|---|---:|---:|---:|---:|"]
        big = ["physics.hydrodynamics=true", "fibres.concentration=1", "column.width=6", "column.depth=6",
               "column.height=64"]
        steps = [("paper method", []), ("refresh 1e-3 L", ["numerics.hydro_refresh=0.001"]),
                 ("refresh 1e-2 L", ["numerics.hydro_refresh=0.01"]),
                 ("refresh 3e-2 L", ["numerics.hydro_refresh=0.03"]),
                 ("refresh 1e-2 L, distance bands 3", ["numerics.hydro_refresh=0.01",
                                                       "numerics.hydro_refresh_bands=3"]),
                 ("refresh 3e-2 L, distance bands 3", ["numerics.hydro_refresh=0.03",
                                                       "numerics.hydro_refresh_bands=3"]),
                 ("point multipoles beyond 3 L", ["numerics.hydro_far_distance=3"]),
                 ("multipoles beyond 3 L + refresh 3e-2 L", ["numerics.hydro_far_distance=3",
                                                             "numerics.hydro_refresh=0.03"])]
        for name, extra in [row for index, row in enumerate(steps) if index == 0 or _chosen(args.only, row[0])]:
            out = subprocess.run([sys.executable, "-c", STEP_CHILD, json.dumps(big + extra), str(args.step_steps)],
                                 check=True, capture_output=True, text=True).stdout
            row = json.loads(out.strip().splitlines()[-1])
            lines.append(f"| {name} | {row['fibres']} | {row['per_step']:.3f} | {row['blocks_per_step']:,.0f} | "
                         f"{row['factorizations']} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text)


if __name__ == "__main__":
    main()
