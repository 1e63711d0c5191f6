"""Wall time of Figs. 9-11 realizations run to the column bottom and stopped below the C_d window.

    python benchmarks/stop_after_window.py demos/sweeps/figures/drag-n11.4-s2.toml [--realizations 0]
        [--repeat 1] [--out benchmarks/stop-after-window.md]

Runs each realization of the sweep file (its resolved scene, `numerics.stop_after_window`
false then true, alternating `--repeat` times) in this process, one after the other, and
tabulates wall time, steps, fall, C_d and contacting fibres; C_d and the contact average
must agree bit for bit (numerics.stop_after_window's promise), else it exits 1.
"""

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from tfibre.engine import Simulation  # noqa: E402
from tfibre.scene import scene_from_dict  # noqa: E402
from tfibre.sweep import load_sweep  # noqa: E402


def run(scene_dict: dict, stop: bool) -> dict:
    data = json.loads(json.dumps(scene_dict))
    data["numerics"]["stop_after_window"] = stop
    started = time.perf_counter()
    summary = Simulation(scene_from_dict(data)).run()
    return {"stop": stop, "wall": time.perf_counter() - started, "steps": summary["steps"],
            "fall": summary["fall_distance"], "cd": summary["drag_coefficient"],
            "contacting": summary["mean_contacting_fibres"], "status": summary["status"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("sweep")
    parser.add_argument("--realizations", default="0", help="comma-separated realization indices of point 0")
    parser.add_argument("--repeat", type=int, default=1)
    parser.add_argument("--out")
    args = parser.parse_args()
    sweep = load_sweep(args.sweep)
    rows, same = [], True
    for index in (int(v) for v in args.realizations.split(",")):
        job = next(j for j in sweep.jobs if j.point == 0 and j.realization == index)
        for _ in range(args.repeat):
            full, short = run(job.scene, False), run(job.scene, True)
            same &= (full["cd"], full["contacting"]) == (short["cd"], short["contacting"])
            rows.append((index, full, short))
            print(index, full, short, flush=True)
    lines = [f"# numerics.stop_after_window: {os.path.basename(args.sweep)}", "",
             f"`python benchmarks/stop_after_window.py {args.sweep} --realizations {args.realizations} "
             f"--repeat {args.repeat}`", "",
             "| realization | to the bottom: wall s, steps, fall L | stopped below the window | wall ratio | C_d | "
             "contacting fibres | the same bit for bit |", "|---|---|---|---|---|---|---|"]
    for index, full, short in rows:
        lines.append(f"| {index} | {full['wall']:.1f}, {full['steps']}, {full['fall']:.2f} | {short['wall']:.1f}, "
                     f"{short['steps']}, {short['fall']:.2f} | {short['wall'] / full['wall']:.2f} | {full['cd']!r} | "
                     f"{full['contacting']!r} | {(full['cd'], full['contacting']) == (short['cd'], short['contacting'])} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as stream:
            stream.write(text)
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
