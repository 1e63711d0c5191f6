"""Benchmark: the cost of Coulomb friction, chi = 0 against chi > 0 on the same seeds, side by side.

Each realization runs in its own process (so that its peak memory is its own), interleaved
by seed: frictionless, frictional, next seed. The child times the three parts of a step
(the velocity solve, the event search, the drift projection) by wrapping the engine's
functions, and reports its peak resident memory.

    python benchmarks/friction.py --scenes paper-n1,paper-n12 --seeds 3 --out benchmarks/friction.md
    python benchmarks/friction.py --scenes n120 --seeds 1 --budget 1800     # nL^3 = 120, 8 x 8 x 32
    python benchmarks/friction.py --scenes n120 --seeds 1 --frictions 0 --out F.md   # one chi only

Scenes: built-in names, or nC for nL^3 = C in an 8 x 8 x 32 column (Fig. 14's dense points).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import tfibre.engine as engine
from tfibre.scene import load_scene
spent = {"solve": 0.0, "events": 0.0, "projection": 0.0}
def timed(function, name):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            spent[name] += time.perf_counter() - start
    return wrapper
engine.solve_contacts = timed(engine.solve_contacts, "solve")
engine.find_events = timed(engine.find_events, "events")
engine.Simulation._project = timed(engine.Simulation._project, "projection")
scene = load_scene(sys.argv[1], json.loads(sys.argv[2]))
start = time.perf_counter()
summary = engine.Simulation(scene).run()
wall = time.perf_counter() - start
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0   # kB -> MB on Linux
print(json.dumps({"status": summary["status"], "message": summary["message"],
                  "drag_coefficient": summary["drag_coefficient"],
                  "mean_contacting_fibres": summary["mean_contacting_fibres"],
                  "fibre_count": summary["fibre_count"], "steps": summary["steps"],
                  "wall": wall, "loop": summary["wall_seconds"], "peak_mb": peak, "spent": spent,
                  "friction": summary.get("friction"), "sim_time": summary["sim_time"]}))
"""


def _scene(name: str) -> tuple[str, list[str]]:
    """(base scene, overrides) of a benchmark scene name."""
    if name.startswith("n") and name[1:].replace(".", "", 1).isdigit():
        return "default", [f"fibres.concentration={name[1:]}", "column.width=8", "column.depth=8",
                           "column.height=32"]
    return name, []


def run_one(name: str, chi: float, seed: int, budget: float) -> dict:
    base, overrides = _scene(name)
    overrides = overrides + [f"physics.friction={chi}", f"scene.seed={seed}"]
    if budget:
        overrides.append(f"numerics.max_wall_seconds={budget}")
    process = subprocess.run([sys.executable, "-c", CHILD, base, json.dumps(overrides)],
                             capture_output=True, text=True, env={**os.environ, "TI_LOG_LEVEL": "error"})
    if process.returncode != 0:
        raise SystemExit(f"{name} chi={chi} seed={seed} failed:\n{process.stderr[-2000:]}")
    return json.loads(process.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", default="paper-n1,paper-n12")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--friction", type=float, default=0.4)
    parser.add_argument("--frictions", default="", help="the chi values to run, comma-separated "
                        "(default: 0 and --friction)")
    parser.add_argument("--budget", type=float, default=0.0, help="numerics.max_wall_seconds per realization")
    parser.add_argument("--out", default="")
    args = parser.parse_args()
    try:
        frictions = [float(v) for v in args.frictions.split(",")] if args.frictions else [0.0, args.friction]
    except ValueError:
        parser.error(f"--frictions {args.frictions!r}: expected comma-separated numbers")
    rows = []
    for name in args.scenes.split(","):
        for seed in range(1, args.seeds + 1):
            for chi in frictions:
                result = run_one(name, chi, seed, args.budget)
                result.update(scene=name, chi=chi, seed=seed)
                rows.append(result)
                print(json.dumps(result), flush=True)
    lines = [f"# Friction benchmark ({platform.machine()}, {os.cpu_count()} cores, load average "
             f"{os.getloadavg()[0]:.1f} at the end)", "",
             f"Command: `python benchmarks/friction.py --scenes {args.scenes} --seeds {args.seeds}"
             f"{f' --budget {args.budget:g}' if args.budget else ''}"
             f"{f' --frictions {args.frictions}' if args.frictions else ''}`", "",
             "One process per realization, interleaved by seed (chi = 0, then chi = "
             f"{args.friction:g}); the event loop's wall time and its parts (solve: contact forces and "
             "velocities; events: the event search; projection: the drift projection), peak resident memory.", "",
             "| scene | fibres | chi | seed | status | C_d | contacting | steps | loop s | solve s | events s | "
             "projection s | peak MB | Newton max | stick-slip |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        f = r["friction"] or {}
        cd = "-" if r["drag_coefficient"] is None else f"{r['drag_coefficient']:.4f}"
        contacting = "-" if r["mean_contacting_fibres"] is None else f"{r['mean_contacting_fibres']:.2f}"
        lines.append(f"| {r['scene']} | {r['fibre_count']} | {r['chi']:g} | {r['seed']} | {r['status']} | {cd} | "
                     f"{contacting} | {r['steps']} | {r['loop']:.1f} | {r['spent']['solve']:.1f} | "
                     f"{r['spent']['events']:.1f} | {r['spent']['projection']:.1f} | {r['peak_mb']:.0f} | "
                     f"{f.get('newton_iterations_max', '-')} | "
                     f"{(f['stick_to_slip'] + f['slip_to_stick']) if f else '-'} |")
    lines += ["", "Ratios (chi > 0 over chi = 0, same seeds, mean over seeds):", "",
              "| scene | loop time ratio | steps ratio |", "|---|---|---|"]
    for name in args.scenes.split(","):
        pairs = [(a, b) for a in rows for b in rows if a["scene"] == b["scene"] == name and a["seed"] == b["seed"]
                 and a["chi"] == 0.0 and b["chi"] > 0.0]
        if pairs:
            loop = sum(b["loop"] / a["loop"] for a, b in pairs) / len(pairs)
            steps = sum(b["steps"] / a["steps"] for a, b in pairs) / len(pairs)
            lines.append(f"| {name} | {loop:.2f} | {steps:.2f} |")
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as stream:
            stream.write(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
