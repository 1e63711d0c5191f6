"""Fig. 16: initial monolayer configurations at nL^2 = 1, 2, 4 and 6 (section 7.2).

Each panel is the initial state of `tfibre run monolayer` with the concentration
set (random sequential addition, periodic placement; tfibre/monolayer.py),
drawn by the headless renderer that `tfibre render` uses, face-on (the x-z
plane). The panel label gives nL^2 and the 2-D nematic order parameter of the
placement (0 isotropic, 1 aligned; an isotropic placement of N fibres has about
sqrt(pi / (4 N)) from the finite sample).

    python demos/fig16.py [--out demos/results/fig16.png] [--seed 1]
"""

from __future__ import annotations

import argparse
import os
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

CONCENTRATIONS = (1.0, 2.0, 4.0, 6.0)      # nL^2 of the paper's four panels
WIDTH, HEIGHT = 10.0, 16.0                 # [L] the plane shown (the shortest column with a C_d window)


def initial_frame(concentration: float, seed: int):
    """(Frame, nematic order, fibre count) of the monolayer scene's initial state."""
    from tfibre.engine import Simulation
    from tfibre.monolayer import nematic_order_2d
    from tfibre.render import frame_from_state
    from tfibre.scene import load_scene

    scene = load_scene("monolayer", {"fibres.concentration": concentration, "column.width": WIDTH,
                                     "column.height": HEIGHT, "scene.seed": seed})
    simulation = Simulation(scene)
    state = simulation.state
    frame = frame_from_state(simulation.model, state)
    frame.path = frame.sphere_centre[None]
    order = nematic_order_2d(state.directions[:, [0, 2]])
    return frame, order, simulation.model.fibre_count


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(HERE, "results", "fig16.png"))
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    from tfibre.render import View, render_panels, write_png

    frames, labels = [], []
    for concentration in CONCENTRATIONS:
        frame, order, count = initial_frame(concentration, args.seed)
        frames.append(frame)
        labels.append(f"nL^2 = {concentration:g}, S = {order:.3f}")
        print(f"nL^2 = {concentration:g}: {count} fibres, nematic order S = {order:.4f}")
    image = render_panels(frames, View(plane="xz", width=420, height=760), labels)
    write_png(args.out, image)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
