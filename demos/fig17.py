"""Fig. 17: snapshots of a sigma = 0.4 L sphere in a monolayer at nL^2 = 4, in free fall, rolling and
clearing a blockage (section 7.3), rendered headless from a committed recording.

    python demos/fig17.py [--seed 1] [--record demos/results/fig17.rrd] [--out demos/results/fig17.png]
                          [--rerun]

1. Runs `tfibre run monolayer --set fibres.concentration=4 ...` (a 12 x 16 L plane: the early
   phase of the descent, as the paper's snapshots; a frame every 0.25 L/U0) and records it (unless the recording exists
   and --rerun is not given).
2. Picks the four panel times from the recording's mode timeline (/metrics/sphere_mode; 0 free
   fall, 1 rolling, 2 blocked): (a) the last free-fall frame before the sphere first meets a
   fibre inside the plane, (b) the middle of the longest rolling spell before the longest
   blockage, (c) the start of the longest blockage and (d) the first frame after it cleared (its
   last frame if the recording ends blocked). At nL^2 = 4 the sphere touches a fibre in every
   frame inside the plane, so (a) is above the fibres.
3. Renders them face-on with `tfibre render FILE --time a,b,c,d --follow 4` (printed, so the
   figure can be remade or changed by hand); the panel labels name the mode.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, ROOT)

SCENE = ["fibres.concentration=4", "sphere.diameter=0.4", "column.width=12", "column.height=16",
         "output.frame_interval=0.25"]      # a frame every 0.25 L/U0: the recording stays a few MB
FOLLOW = 4.0          # [L] height of the window that follows the sphere


def spells(modes: np.ndarray, mode: int) -> list[tuple[int, int]]:
    """(first, last) frame indices of each run of consecutive frames in `mode`."""
    from tfibre.observables import mode_spells

    return list(zip(*(index.tolist() for index in mode_spells(modes, mode))))


def panel_times(times: np.ndarray, modes: np.ndarray, depths: np.ndarray) -> list[float]:
    """The four panel times (see the module docstring); ValueError if the run shows no blockage
    or no rolling before it."""
    blocked = spells(modes, 2)
    if not blocked:
        raise ValueError("the recording shows no blockage (mode 2): try another --seed")
    first, last = max(blocked, key=lambda s: times[s[1]] - times[s[0]])
    rolling = [s for s in spells(modes, 1) if s[1] < first]
    if not rolling:
        raise ValueError("no rolling spell before the longest blockage: try another --seed")
    roll = max(rolling, key=lambda s: times[s[1]] - times[s[0]])
    entered = np.flatnonzero((depths > 0.0) & (modes > 0))
    meet = int(entered[0]) if entered.size else roll[0]
    fall = [k for k in range(meet) if modes[k] == 0 and depths[k] > -0.5]
    free = fall[-1] if fall else 0
    cleared = min(last + 1, len(times) - 1)
    return [float(times[free]), float(times[(roll[0] + roll[1]) // 2]), float(times[first]), float(times[cleared])]


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--record", default=os.path.join(HERE, "results", "fig17.rrd"))
    parser.add_argument("--out", default=os.path.join(HERE, "results", "fig17.png"))
    parser.add_argument("--rerun", action="store_true", help="run and record again even if the recording exists")
    args = parser.parse_args(argv)
    tfibre = [sys.executable, "-m", "tfibre"]
    if args.rerun or not os.path.exists(args.record):
        command = tfibre + ["run", "monolayer", *[a for key in SCENE for a in ("--set", key)],
                            "--set", f"scene.seed={args.seed}", "--record", args.record, "--quiet",
                            "--summary", os.path.join(HERE, "results", "fig17.summary.json")]
        print(" ".join(command[2:]), file=sys.stderr)
        subprocess.run(command, check=True)
    from tfibre.record.reader import read_timeline

    timeline = read_timeline(args.record)
    height = float(SCENE[3].split("=")[1])
    depths = height - timeline["sphere_path"][:, 2]
    times = panel_times(timeline["times"], timeline["metrics"]["sphere_mode"], depths)
    command = tfibre + ["render", args.record, "--time", ",".join(repr(t) for t in times),
                        "--follow", f"{FOLLOW:g}", "--size", "420x420", "--out", args.out]
    print("tfibre " + " ".join(command[3:]), file=sys.stderr)
    subprocess.run(command, check=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
