"""How far from the sphere a monolayer run moves fibres, against the plane's half-width.

    python benchmarks/monolayer_reach.py SCENE [--set KEY=VALUE ...] [--out FILE.md]

The plane has no walls (README, "Monolayer"): a jam that the sphere pushes reaches the
plane's side edges only if fibres that move lie near them. Each step's moved fibres
(StepReport.moving, the fibres with a nonzero velocity) are compared with the sphere: the
largest lateral distance |x_fibre - x_sphere| of a moved fibre's centre [L], its
distribution over the run (quantiles of the per-step largest), and the nearest approach of
a moved fibre's centre to either side edge (x = 0 or x = column.width) [L].
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))


def main(argv=None) -> int:
    from tfibre.api import simulation
    from tfibre.scene import load_scene

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scene")
    parser.add_argument("--set", action="append", default=[])
    parser.add_argument("--out")
    args = parser.parse_args(argv)
    scene = load_scene(args.scene, args.set)
    width = scene.column.width
    reach, edge, moved_counts = [], [], []

    def step(report, state):
        moved = report.moving
        if len(moved) == 0:
            return
        x = state.centres[moved, 0]
        reach.append(float(np.max(np.abs(x - state.sphere_position[0]))))
        edge.append(float(min(np.min(x), np.min(width - x))))
        moved_counts.append(len(moved))

    sim = simulation(scene, callback=step)
    summary = sim.run()
    reach, edge = np.array(reach), np.array(edge)
    q = np.quantile(reach, [0.5, 0.9, 0.99]) if reach.size else [np.nan] * 3
    lines = [f"# Monolayer reach: {scene.scene.name}, nL^2 = {scene.fibres.concentration:g}, "
             f"sigma = {scene.sphere.diameter:g} L, {width:g} x {scene.column.height:g} L plane",
             "", f"`python benchmarks/monolayer_reach.py {args.scene} "
             + " ".join(f"--set {s}" for s in args.set) + "`", "",
             f"status {summary['status']}, C_d {summary['drag_coefficient']:.4f}, {summary['steps']} steps, "
             f"{summary['wall_seconds']:.0f} s", "",
             "| steps moving fibres | largest moved fibres in a step | lateral reach of moved fibres from the sphere "
             "[L]: median, 90 %, 99 % of steps, largest | nearest approach of a moved fibre to a side edge [L] |",
             "|---|---|---|---|",
             f"| {reach.size} | {max(moved_counts, default=0)} | {q[0]:.2f}, {q[1]:.2f}, {q[2]:.2f}, "
             f"{reach.max() if reach.size else float('nan'):.2f} | {edge.min() if edge.size else float('nan'):.2f} |"]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w", encoding="utf-8") as stream:
            stream.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
