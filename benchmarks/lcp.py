"""Benchmark: the contact solves of a large cluster, side by side: the LCP with A dense against
A sparse, and the frictional solve's Gauss-Seidel fallback in NumPy against Python floats.

The LCP (default), two parts, each timing both routes in one run:

* systems: the two LCPs of tests/data/cluster-lcp-n120.npz (the sphere's cluster at
  nL^3 = 120, 1,086 contacts: a step's velocity solve, warm-started, and its drift
  projection), solved by solver.solve_lcp from the dense ndarray and from the scipy.sparse
  matrix, best of `--repeat`, BLAS on one thread (as the engine solves them); and the
  projection LCP's leading sub-systems of 64 to 512 contacts, for the crossover.
* steps (with --checkpoint FILE): `--steps` engine steps from a checkpoint, once on each of
  the `--routes`: "dense", the large LCPs dense (constraints.SPARSE_LCP_FROM set out of
  reach); "sparse", as the engine takes them (from SPARSE_LCP_FROM contacts
  MobilityBlocks.lcp_delassus: a SplitDelassus round a large sphere); "one", A always as one
  scipy.sparse matrix (MobilityBlocks.sparse_delassus, the route before session 29); each in its own process from the same saved state, alternating
  `--rounds` times; the first step of each (Taichi's kernel compilation) is left out.

    python benchmarks/lcp.py --out benchmarks/lcp.md
    python benchmarks/lcp.py --checkpoint n120.ckpt --steps 40 --out benchmarks/lcp.md
    python benchmarks/lcp.py --checkpoint sigma5.ckpt --routes one,sparse --steps 300 --out benchmarks/lcp-sigma5-steps.md
    python benchmarks/lcp.py --gauss-seidel --out benchmarks/gauss-seidel.md
    python benchmarks/lcp.py --large-sphere 240 --out benchmarks/lcp-large-sphere.md

A large sphere's LCPs (--large-sphere SECONDS): a realization of sigma = 5 L at nL^3 = 11.4
(demos/sweeps/figures/drag-n11.4-s5.toml, seed 1, 144,039 fibres) runs for SECONDS, and every
`--every`-th LCP the engine solves as a constraints.SplitDelassus (a ContactBlocks cluster of
SPARSE_LCP_FROM contacts or more; velocity and projection) is kept with its MobilityBlocks.
Each is then built and solved both ways, best of `--repeat`: A as one scipy.sparse matrix
(MobilityBlocks.sparse_delassus, the sphere's dense block stored in it, its principal blocks
factored whole by SuperLU: the route before session 29) and as SplitDelassus (Woodbury's
identity on the fibres' part).

The Gauss-Seidel fallback (--gauss-seidel): `friction._gauss_seidel`, one contact at a time in
Python floats, against the same sweep written with NumPy per contact (its form before session
25, `numpy_sweep`), on random problems of 30-300 contacts. At nL^3 = 48 with friction
(Fig. 14) the fallback was 70 % of a realization (py-spy), half of it NumPy's cost per call
on one contact's three numbers. Both give the same forces bit for bit (tests/test_friction.py
checks it with `numpy_sweep`).

A checkpoint of the dense case: `tfibre run default --set fibres.concentration=120 --set
column.width=8 --set column.depth=8 --set column.height=32 --set output.checkpoint_interval=0.25
--checkpoint n120.ckpt`, stopped (Ctrl-C) once the sphere is a few L into the column (some
30 minutes here).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import scipy.sparse

DATA = Path(__file__).resolve().parent.parent / "tests" / "data" / "cluster-lcp-n120.npz"

CHILD = r"""
import json, sys, time
import tfibre.constraints as constraints
import tfibre.solver as solver
import tfibre.confinement as confinement
from tfibre import checkpoint
if sys.argv[2] == "dense":
    constraints.SPARSE_LCP_FROM = 10 ** 9
if sys.argv[2] == "one":          # one scipy.sparse matrix, the sphere's block in it (before session 29)
    constraints.MobilityBlocks.lcp_delassus = constraints.MobilityBlocks.sparse_delassus
spent = [0.0, 0]
def timed(function):
    def wrapper(*args, **kwargs):
        start = time.perf_counter()
        try:
            return function(*args, **kwargs)
        finally:
            spent[0] += time.perf_counter() - start
            spent[1] += 1
    return wrapper
solver.solve_lcp = confinement.solve_lcp = timed(solver.solve_lcp)
with open(sys.argv[1], "rb") as stream:     # a checkpoint of another build is fine here: the
    written_by = checkpoint._load(stream, sys.argv[1])["source"]   # routes are compared on one state
checkpoint.source_digest = lambda: written_by
_, simulation = checkpoint.load(sys.argv[1])
simulation.checkpoint = None
simulation.step()                                    # Taichi compiles its kernels here
spent[:] = [0.0, 0]
start = time.perf_counter()
for _ in range(int(sys.argv[3])):
    simulation.step()
wall = time.perf_counter() - start
state = simulation.state
print(json.dumps({"wall": wall, "lcp": spent[0], "lcps": spent[1], "contacts": len(state.contacts),
                  "time": state.time}))
"""


def cluster_systems() -> dict:
    data = np.load(DATA)
    systems = {}
    for name in ("velocity", "projection"):
        q = data[f"{name}_q"]
        A = scipy.sparse.csr_matrix((data[f"{name}_value"], (data[f"{name}_row"], data[f"{name}_col"])),
                                    shape=(q.size, q.size))
        initial = data[f"{name}_initial_active"] if f"{name}_initial_active" in data else None
        systems[name] = (A, q, initial)
    return systems


def time_systems(repeat: int) -> list[dict]:
    from tfibre.solver import one_blas_thread, solve_lcp

    rows = []
    with one_blas_thread():
        for name, (A, q, initial) in cluster_systems().items():
            dense = A.toarray()
            best = {"dense": np.inf, "sparse": np.inf}
            for _ in range(repeat):                    # alternate, so that load hits both alike
                for route, matrix in (("dense", dense), ("sparse", A)):
                    start = time.perf_counter()
                    result = solve_lcp(matrix, q, initial_active=initial)
                    best[route] = min(best[route], time.perf_counter() - start)
            rows.append({"system": name, "contacts": q.size, "stored": A.nnz, "pivots": result.iterations,
                         "carrying": int(np.count_nonzero(result.force > 0)), **best})
    return rows


def time_sizes(repeat: int, sizes=(64, 128, 192, 256, 384, 512)) -> list[dict]:
    """The projection LCP's leading K x K sub-systems, dense against sparse: where the
    sparse route starts to pay (constraints.SPARSE_LCP_FROM)."""
    from tfibre.solver import one_blas_thread, solve_lcp

    A, q, _ = cluster_systems()["projection"]
    rows = []
    with one_blas_thread():
        for size in sizes:
            sub, rates = A[:size][:, :size].tocsr(), q[:size]
            best = {"dense": np.inf, "sparse": np.inf}
            for _ in range(repeat):
                for route, matrix in (("dense", sub.toarray()), ("sparse", sub)):
                    start = time.perf_counter()
                    result = solve_lcp(matrix, rates)
                    best[route] = min(best[route], time.perf_counter() - start)
            rows.append({"contacts": size, "pivots": result.iterations, **best})
    return rows


def time_steps(path: str, steps: int, rounds: int, routes=("dense", "sparse")) -> dict:
    runs = {route: [] for route in routes}
    for _ in range(rounds):
        for route in routes:
            process = subprocess.run([sys.executable, "-c", CHILD, path, route, str(steps)], capture_output=True,
                                     text=True, env={**os.environ, "TI_LOG_LEVEL": "error"})
            if process.returncode != 0:
                raise SystemExit(f"{route} steps failed:\n{process.stderr[-2000:]}")
            runs[route].append(json.loads(process.stdout.strip().splitlines()[-1]))
    return runs


def numpy_sweep(A, q, friction, force, sweeps):
    """Projected block Gauss-Seidel as friction._gauss_seidel computed it before: NumPy calls
    on each contact's 3-vectors (the reference of its bit-for-bit test)."""
    from tfibre.friction import project_on_cone

    count = len(force)
    friction = np.broadcast_to(np.asarray(friction, np.float64), (count,))
    blocks = A.reshape(count, 3, count, 3)
    step = np.array([1.0 / np.linalg.eigvalsh(blocks[k, :, k, :]).max() for k in range(count)])
    flat = force.ravel().copy()
    for _ in range(sweeps):
        for k in range(count):
            rows = slice(3 * k, 3 * k + 3)
            rate = A[rows] @ flat + q[rows]
            modified = rate.copy()
            modified[0] += friction[k] * np.hypot(rate[1], rate[2])
            flat[rows] = project_on_cone((flat[rows] - step[k] * modified)[None], friction[k])[0]
    return flat.reshape(count, 3)


def problem(contacts: int, seed: int = 1):
    """A random Coulomb problem (A = B B^T / 3K + 0.05 I, most contacts closing) and a start."""
    from tfibre.friction import project_on_cone

    rng = np.random.default_rng(seed)
    B = rng.normal(size=(3 * contacts, 3 * contacts + 4))
    A = B @ B.T / (3 * contacts) + 0.05 * np.eye(3 * contacts)
    q = rng.normal(size=3 * contacts)
    q[0::3] -= 0.5
    return A, q, project_on_cone(rng.normal(size=(contacts, 3)), 0.4)


def gauss_seidel_lines(args) -> list[str]:
    from tfibre.friction import _gauss_seidel

    lines = [f"# Gauss-Seidel fallback of the frictional solve ({platform.machine()}, {os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the start)", "",
             "Command: `python " + " ".join(["benchmarks/lcp.py"] + sys.argv[1:]) + "`", "",
             f"{args.sweeps} sweeps on a random problem, chi = 0.4, best of {args.repeat}:", "",
             "| contacts | NumPy per contact [s] | Python floats [s] | ratio | same forces |", "|---:|---:|---:|---:|---|"]
    for contacts in (30, 120, 300):
        A, q, force = problem(contacts)
        best = {"numpy": np.inf, "floats": np.inf}
        for _ in range(args.repeat):
            for name, sweep in (("numpy", numpy_sweep), ("floats", _gauss_seidel)):
                start = time.perf_counter()
                result = sweep(A, q, 0.4, force, args.sweeps)
                best[name] = min(best[name], time.perf_counter() - start)
                if name == "numpy":
                    reference = result
        same = np.array_equal(result.view(np.int64), reference.view(np.int64))
        lines.append(f"| {contacts} | {best['numpy']:.3f} | {best['floats']:.3f} | "
                     f"{best['numpy'] / best['floats']:.1f} | {'bit for bit' if same else 'NO'} |")
    return lines


def large_sphere_systems(seconds: float, every: int) -> list:
    """(MobilityBlocks, q, solve_lcp options) of the split LCPs of a sigma = 5 L run (docstring)."""
    from tfibre import confinement, constraints, solver
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from engine import scene_of

    base, sets = scene_of("sigma5-n11.4")
    sets += ["scene.seed=1", f"numerics.max_wall_seconds={seconds!r}"]
    kept, seen, built = [], [0], [None]
    split, solve = constraints.MobilityBlocks.lcp_delassus, solver.solve_lcp

    def building(blocks):
        built[0] = blocks
        return split(blocks)

    def keeping(matrix, rates, **options):
        if isinstance(matrix, constraints.SplitDelassus):
            seen[0] += 1
            if seen[0] % every == 0:
                kept.append((built[0], np.array(rates), dict(options)))
        return solve(matrix, rates, **options)

    constraints.MobilityBlocks.lcp_delassus = building
    solver.solve_lcp = confinement.solve_lcp = keeping
    try:
        Simulation(load_scene(base, sets)).run()
    finally:
        constraints.MobilityBlocks.lcp_delassus = split
        solver.solve_lcp = confinement.solve_lcp = solve
    return kept


def large_sphere_lines(args) -> list[str]:
    from tfibre.solver import one_blas_thread, solve_lcp

    load = os.getloadavg()[0]
    systems = large_sphere_systems(args.large_sphere, args.every)
    lines = [f"# A large sphere's contact LCPs: one sparse matrix against SplitDelassus ({platform.machine()}, "
             f"{os.cpu_count()} cores, load average {load:.1f} at the start)", "",
             "Command: `python " + " ".join(["benchmarks/lcp.py"] + sys.argv[1:]) + "`", "",
             f"sigma = 5 L, nL^3 = 11.4 (19 x 19 x 35, 144,039 fibres, seed 1), {args.large_sphere:g} s of the run; "
             f"every {args.every}th LCP solved with a SplitDelassus ({len(systems)} systems), each built and "
             f"solved both ways, best of {args.repeat}, BLAS on one thread. Build: MobilityBlocks.sparse_delassus "
             "against split_delassus; solve: solver.solve_lcp on each (the same options and warm start).", "",
             "| contacts | on the sphere | stored: one matrix / split | pivots | build one / split [ms] | "
             "solve one / split [ms] | both / both | forces differ by (of the largest) |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    totals = np.zeros(2)
    with one_blas_thread():
        for blocks, rates, options in systems:
            best = {route: [np.inf, np.inf] for route in ("one", "split")}
            for _ in range(args.repeat):                # alternate, so that load hits both alike
                for route, build in (("one", blocks.sparse_delassus), ("split", blocks.split_delassus)):
                    start = time.perf_counter()
                    matrix = build()
                    middle = time.perf_counter()
                    result = solve_lcp(matrix, rates, **options)
                    end = time.perf_counter()
                    best[route] = [min(best[route][0], middle - start), min(best[route][1], end - middle)]
                    if route == "one":
                        one, stored = result, matrix.nnz
                    else:
                        split, split_stored = result, matrix.fibres.nnz + 6 * len(matrix.on_sphere)
            scale = max(float(np.abs(one.force).max()), 1e-300)
            both = [sum(best["one"]), sum(best["split"])]
            totals += both
            lines.append(f"| {rates.size} | {len(blocks.split_delassus().on_sphere)} | {stored:,} / {split_stored:,} | "
                         f"{one.iterations} / {split.iterations} | {1e3 * best['one'][0]:.2f} / {1e3 * best['split'][0]:.2f} | "
                         f"{1e3 * best['one'][1]:.2f} / {1e3 * best['split'][1]:.2f} | {both[0] / both[1]:.2f} | "
                         f"{float(np.abs(one.force - split.force).max()) / scale:.1e} |")
    lines += ["", f"In all: {1e3 * totals[0]:.0f} ms as one matrix, {1e3 * totals[1]:.0f} ms split "
              f"({totals[0] / max(totals[1], 1e-300):.2f} times)."]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5, help="solves of each system on each route (best kept)")
    parser.add_argument("--checkpoint", help="a checkpoint to time engine steps from (see the docstring)")
    parser.add_argument("--steps", type=int, default=40, help="steps timed from the checkpoint, each route")
    parser.add_argument("--rounds", type=int, default=2, help="runs of each route from the checkpoint")
    parser.add_argument("--routes", default="dense,sparse", help="the routes timed from the checkpoint: dense, "
                        "sparse (the engine's), one (see the docstring)")
    parser.add_argument("--gauss-seidel", action="store_true",
                        help="time the frictional Gauss-Seidel fallback instead (see the docstring)")
    parser.add_argument("--sweeps", type=int, default=20, help="Gauss-Seidel sweeps a run")
    parser.add_argument("--large-sphere", type=float, metavar="SECONDS",
                        help="time a sigma = 5 L run's LCPs, one sparse matrix against split (see the docstring)")
    parser.add_argument("--every", type=int, default=200, help="with --large-sphere: keep every N-th split LCP")
    parser.add_argument("--out", help="write the Markdown table here (else print it)")
    args = parser.parse_args()
    if args.large_sphere:
        lines = large_sphere_lines(args)
    else:
        lines = gauss_seidel_lines(args) if args.gauss_seidel else lcp_lines(args)
    text = "\n".join(lines) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    print(text)
    return 0


def lcp_lines(args) -> list[str]:

    load = os.getloadavg()[0]
    lines = [f"# Contact LCP of a large cluster: A dense against A sparse ({platform.machine()}, "
             f"{os.cpu_count()} cores, load average {load:.1f} at the start)", "",
             "Command: `python " + " ".join(["benchmarks/lcp.py"] + sys.argv[1:]) + "`", "",
             "The LCPs of tests/data/cluster-lcp-n120.npz (nL^3 = 120, 8 x 8 x 32, seed 1, the sphere 3.1 L "
             "into the column), `solver.solve_lcp` on the dense ndarray and on the scipy.sparse matrix, "
             f"best of {args.repeat}, BLAS on one thread:", "",
             "| system | contacts | stored entries | pivots | carrying force | dense [ms] | sparse [ms] | dense / sparse |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for row in time_systems(args.repeat):
        lines.append(f"| {row['system']} | {row['contacts']:,} | {row['stored']:,} | {row['pivots']} | "
                     f"{row['carrying']:,} | {1e3 * row['dense']:.1f} | {1e3 * row['sparse']:.1f} | "
                     f"{row['dense'] / row['sparse']:.1f} |")
    lines += ["", "Its leading K x K sub-systems (the projection's), the same way:", "",
              "| contacts | pivots | dense [ms] | sparse [ms] | dense / sparse |", "|---:|---:|---:|---:|---:|"]
    for row in time_sizes(args.repeat):
        lines.append(f"| {row['contacts']} | {row['pivots']} | {1e3 * row['dense']:.2f} | {1e3 * row['sparse']:.2f} | "
                     f"{row['dense'] / row['sparse']:.2f} |")
    if args.checkpoint:
        runs = time_steps(args.checkpoint, args.steps, args.rounds, tuple(args.routes.split(",")))
        lines += ["", f"Engine steps from `{args.checkpoint}`: {args.steps} steps a run after one untimed, "
                  f"{args.rounds} runs a route, alternating (each its own process):", "",
                  "| route | s / step (each run) | LCP s / step | LCPs / step | contacts at the end |",
                  "|---|---|---:|---:|---:|"]
        for route, results in runs.items():
            per_step = ", ".join(f"{r['wall'] / args.steps:.3f}" for r in results)
            lcp = np.mean([r["lcp"] for r in results]) / args.steps
            lcps = np.mean([r["lcps"] for r in results]) / args.steps
            lines.append(f"| {route} | {per_step} | {lcp:.3f} | {lcps:.2f} | {results[-1]['contacts']:,} |")
        for route in runs:
            if route != "sparse" and "sparse" in runs:
                ratio = np.mean([r["wall"] for r in runs[route]]) / np.mean([r["wall"] for r in runs["sparse"]])
                lines += ["", f"Step time, {route} over sparse (mean of the runs): {ratio:.2f}"]
    return lines


if __name__ == "__main__":
    sys.exit(main())
