"""Fig. 16: initial monolayer configurations at nL^2 = 1, 2, 4 and 6 (section 7.2).

Runs `tfibre render` on the four scenes demos/scenes/fig16-n{1,2,4,6}.toml (random
sequential addition on a 10 x 16 L plane, seed 1; tfibre/monolayer.py): a scene
source is drawn at its start without being run, face-on (the x-z plane). Each
panel's label gives nL^2 and the 2-D nematic order parameter S of the placement
(0 isotropic, 1 aligned; an isotropic placement of N fibres has about
sqrt(pi / (4 N)) from the finite sample). The command is printed.

    python demos/fig16.py [--out demos/results/fig16.png]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
CONCENTRATIONS = (1, 2, 4, 6)              # nL^2 of the paper's four panels


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=os.path.join(HERE, "results", "fig16.png"))
    args = parser.parse_args(argv)
    scenes = [os.path.relpath(os.path.join(HERE, "scenes", f"fig16-n{c}.toml")) for c in CONCENTRATIONS]
    command = [sys.executable, "-m", "tfibre", "render", *scenes, "--size", "420x760", "--out", args.out]
    print("tfibre " + " ".join(command[3:]), file=sys.stderr)
    return subprocess.run(command).returncode


if __name__ == "__main__":
    sys.exit(main())
