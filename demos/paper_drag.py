"""Reproduce the paper's Figs. 5 and 7 without hydrodynamic interactions (section 3.2).

sigma = 0.5 L, r = 20, isotropic orientation, 8 x 8 cross-section, column 64 L
(32 L above nL^3 = 1), nL^3 in {0.25, 0.5, 1, 2}. For each point, REALIZATIONS
seeds (1..R) are run on a local process pool; the table gives C_d - 1 and the
mean number of contacting fibres, each as mean +/- 90 % Student-t interval,
and the wall time. Paper: C_d - 1 ~ 0.072 nL^3, contacting ~ 0.9 nL^3.
A pinned-bed column (fixed fibres, same geometry) is added for comparison
with the fixed-fibre theory (4.6), C_d - 1 = nL sigma^2 pi / 12.

    python demos/paper_drag.py [--realizations 25] [--workers 2] [--out demos/results/paper_drag.md]
"""

import argparse
import json
import math
import os
import sys
import time
from multiprocessing import Pool

from tfibre.engine import Simulation
from tfibre.observables import confidence_interval
from tfibre.scene import load_scene

CONCENTRATIONS = [0.25, 0.5, 1.0, 2.0]


def one(job):
    concentration, seed, pinned, max_step = job
    height = 64 if concentration <= 1 else 32
    scene = load_scene(None, [f"fibres.concentration={concentration}", f"scene.seed={seed}",
                              "column.width=8", "column.depth=8", f"column.height={height}",
                              "sphere.diameter=0.5", "fibres.aspect_ratio=20",
                              f"fibres.pinned={'true' if pinned else 'false'}", "scene.name=paper-drag",
                              f"numerics.max_step={max_step}"])
    summary = Simulation(scene).run()
    return {"concentration": concentration, "seed": seed, "pinned": pinned, "max_step": max_step,
            "status": summary["status"],
            "drag_coefficient": summary["drag_coefficient"],
            "mean_contacting_fibres": summary["mean_contacting_fibres"],
            "events": summary["events"], "steps": summary["steps"], "wall_seconds": summary["wall_seconds"]}


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--realizations", type=int, default=25)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--fine-step", type=float, default=0.005,
                        help="also run nL^3 = 1 at this maximum step (time-step convergence)")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "paper_drag.md"))
    args = parser.parse_args()
    points = [(c, pinned, 0.025) for pinned in (False, True) for c in CONCENTRATIONS]
    points += [(1.0, pinned, args.fine_step) for pinned in (False, True)]
    jobs = [(c, s, pinned, step) for c, pinned, step in points for s in range(1, args.realizations + 1)]
    start = time.perf_counter()
    with Pool(args.workers) as pool:
        rows = pool.map(one, jobs, chunksize=1)
    total = time.perf_counter() - start
    lines = [
        "# Drag without hydrodynamic interactions (paper Figs. 5 and 7)",
        "",
        f"sigma = 0.5 L, r = 20, isotropic, 8 x 8 column (64 L high, 32 L above nL^3 = 1); "
        f"{args.realizations} realizations per point (seeds 1..{args.realizations}); "
        f"90 % Student-t intervals. Command: `python demos/paper_drag.py --realizations {args.realizations}` "
        f"({total:.0f} s on {args.workers} workers).",
        "",
        "| fibres | nL^3 | max_step | C_d - 1 | (C_d - 1)/nL^3 | contacting fibres | contacting/nL^3 | realizations | completed | wall s / realization |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c, pinned, step in points:
        sel = [r for r in rows if r["concentration"] == c and r["pinned"] == pinned and r["max_step"] == step]
        done = [r for r in sel if r["status"] == "completed"]
        cd, cd_half = confidence_interval([r["drag_coefficient"] - 1 for r in done])
        nc, nc_half = confidence_interval([r["mean_contacting_fibres"] for r in done])
        wall = sum(r["wall_seconds"] for r in sel) / len(sel)
        lines.append(f"| {'pinned' if pinned else 'free'} | {c} | {step} | {cd:.4f} ± {cd_half:.4f} | {cd / c:.4f} ± {cd_half / c:.4f} | "
                     f"{nc:.3f} ± {nc_half:.3f} | {nc / c:.3f} ± {nc_half / c:.3f} | {len(sel)} | {len(done)} | {wall:.2f} |")
    lines += ["", "Pinned-bed realizations that did not complete had the sphere caged (status stalled); they are "
              "left out of the means.",
              "", "Paper (free fibres, no hydrodynamics): (C_d - 1)/nL^3 = 0.072, contacting/nL^3 = 0.9.",
              f"Fixed-fibre theory (4.6) for sigma = 0.5: (C_d - 1)/nL^3 = pi sigma^2 / 12 = {math.pi * 0.25 / 12:.4f}.", ""]
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as stream:
        stream.write("\n".join(lines))
    with open(os.path.splitext(args.out)[0] + ".json", "w") as stream:
        json.dump(rows, stream, indent=1)
    print("\n".join(lines))


if __name__ == "__main__":
    sys.exit(main())
