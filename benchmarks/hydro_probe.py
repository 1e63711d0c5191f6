"""Probe: the first steps of a large hydrodynamic column, stopped by a wall-clock budget.

    TFIBRE_MEMORY_GIB=20 python benchmarks/hydro_probe.py [--concentration 12] [--height 32]
        [--seconds 420] [--set KEY=VALUE ...]

The Fig. 5 column of benchmarks/engine.py's hydro-nC scene (6 x 6, sigma = 0.5 L, r = 20,
refresh 3e-2 L) at nL^3 = `--concentration` and height `--height` L, with 3 refresh bands
and point multipoles beyond 4 L unless --set says otherwise; prints every tenth step's wall
time, the sphere's height, the contacts and how many carry force, then the steps, the first step's time (every pair integral
and the first LU), the mean after it, the LUs, pair blocks and peak memory, and with
--breakdown the mean seconds a step (after the first) in each part of the hydrodynamic
mobility (the parts nest: _stresslets holds _factor, _lu_solve and narrow_product). For
costing a realization too long to run (README, "Performance": nL^3 = 12, 13,824 fibres,
12.8 GB).
"""

import argparse
import os
import resource
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from engine import scene_of  # noqa: E402

import tfibre.engine as engine  # noqa: E402
from tfibre.scene import load_scene  # noqa: E402


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--concentration", type=float, default=12.0)
    parser.add_argument("--height", type=float, default=32.0)
    parser.add_argument("--seconds", type=float, default=420.0)
    parser.add_argument("--set", action="append", default=[], dest="extra")
    parser.add_argument("--breakdown", action="store_true")
    args = parser.parse_args()
    seconds = _time_parts() if args.breakdown else None
    base, keys = scene_of(f"hydro-n{args.concentration:g}")
    keys += [f"column.height={args.height:g}", "scene.seed=1", "numerics.hydro_refresh_bands=3",
             "numerics.hydro_far_distance=4", f"numerics.max_wall_seconds={args.seconds:g}"] + args.extra
    simulation = engine.Simulation(load_scene(base, keys))
    print("fibres", len(simulation.state.centres), flush=True)
    times = []
    step = simulation.step

    parts = []

    def timed_step(*a, **k):
        started = time.perf_counter()
        before = dict(seconds) if seconds is not None else None
        report = step(*a, **k)
        times.append(time.perf_counter() - started)
        if seconds is not None:
            parts.append({name: seconds[name] - before.get(name, 0.0) for name in seconds})
        if len(times) <= 3 or len(times) % 10 == 0:
            print("step", len(times), f"{times[-1]:.2f} s", "sphere z", f"{simulation.state.sphere_position[2]:.3f}",
                  "contacts", len(simulation.state.contacts), "carrying force",
                  int(np.count_nonzero(np.asarray(report.forces) > 0.0)), flush=True)
        return report

    simulation.step = timed_step
    summary = simulation.run()
    hydro = summary["hydrodynamics"]
    print("steps", summary["steps"], "first", f"{times[0]:.1f} s", "mean after",
          f"{np.mean(times[1:]) if len(times) > 1 else float('nan'):.2f} s", "fall", f"{summary['fall_distance']:.3f}",
          "LUs", hydro["stresslet_factorizations"], "pair blocks", hydro["pair_blocks"],
          "peak MB", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss // 1024, summary["status"], flush=True)
    if seconds is not None and len(parts) > 1:
        for name in seconds:
            print(f"  {name:24s} {np.mean([p.get(name, 0.0) for p in parts[1:]]):8.3f} s a step")


def _time_parts() -> dict:
    """Wrap the hydrodynamic mobility's parts (and the engine's two largest calls) with wall
    timers; returns the running totals [s] by name."""
    import collections

    import tfibre.hydro as hydro
    seconds = collections.defaultdict(float)

    def wrap(owner, name):
        inner = getattr(owner, name)

        def timed(*a, **k):
            started = time.perf_counter()
            try:
                return inner(*a, **k)
            finally:
                seconds[name] += time.perf_counter() - started
        setattr(owner, name, timed)

    for name in ("apply_operator", "_update", "_pair_integrals", "_compute_force_columns", "_stresslets",
                 "_factor", "_lu_solve"):
        wrap(hydro.Hydrodynamic, name)
    wrap(hydro, "narrow_product")
    wrap(engine, "solve_contacts")
    wrap(engine, "find_events")
    return seconds


if __name__ == "__main__":
    main()
