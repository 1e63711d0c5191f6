"""Benchmark: the frictional contact solve on the systems of a real run, dense against sparse, and
the proximal point from the last step's forces against the fallback order before it.

A frictional run (default: nL^3 = 48, 8 x 8 x 32, chi = 0.4, sigma = 0.5, numerics.touch_curvature
on) goes for --seconds of wall time while every contact system it solves is kept (every
--every-th from --min-contacts contacts, at most --keep per bin of the table); then each kept system is solved again,
side by side in this process:

  dense    A an ndarray (Newton's G factored by dense LU), the route below SPARSE_FRICTION_FROM
  sparse   A scipy.sparse CSR (G by SuperLU), the route from SPARSE_FRICTION_FROM contacts
  before   dense, without the proximal point from the last step's forces
           (WARM_PROXIMAL_ITERATIONS = 0: Newton from the LCP's forces, then Gauss-Seidel)
  skip     as the engine solves, with newton_first=False where a warm start exists: straight to
           the proximal point from the last forces (what a step does after one that needed it)
  against  with --against REV: the same systems solved by that commit's friction.solve_coulomb (in
           a git worktree, a fresh process), sparse from its SPARSE_FRICTION_FROM as its engine does

    python benchmarks/friction_sparse.py --seconds 420 --against 05ca2c2 --out benchmarks/friction-sparse-session28.md

    python benchmarks/friction_sparse.py --seconds 540 --out benchmarks/friction-sparse.md
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time

import numpy as np
import scipy.sparse

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from tfibre import friction  # noqa: E402
from tfibre.engine import Simulation  # noqa: E402
from tfibre.scene import load_scene  # noqa: E402

BINS = (0, 50, 100, 150, 200, 300, 400, 500, 10**9)
ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
SOLVE_ALL = """
import json, sys, time
import numpy as np, scipy.sparse
from tfibre import friction
data = np.load(sys.argv[1], allow_pickle=True)
out = []
for k in range(int(data["count"])):
    A, q, chi = data[f"A{k}"], data[f"q{k}"], data[f"chi{k}"]
    options = data[f"options{k}"].item()
    held = scipy.sparse.csr_matrix(A) if len(q) // 3 >= friction.SPARSE_FRICTION_FROM else A
    best, result = float("inf"), None
    for _ in range(int(sys.argv[2])):
        start = time.perf_counter()
        result = friction.solve_coulomb(held, q, chi, **options)
        best = min(best, time.perf_counter() - start)
    out.append([best, result.iterations])
print(json.dumps(out))
"""


def solve_against(against: str, kept, repeats: int):
    """(seconds, iterations) of each kept system solved by the commit `against` (its
    solve_coulomb, in a worktree and a fresh process)."""
    with tempfile.TemporaryDirectory() as folder:
        tree, systems = os.path.join(folder, "old"), os.path.join(folder, "systems.npz")
        arrays = {"count": len(kept)}
        for k, (A, q, chi, options) in enumerate(kept):
            arrays.update({f"A{k}": A, f"q{k}": q, f"chi{k}": chi,
                           f"options{k}": np.array({key: value for key, value in options.items()
                                                    if key != "newton_first"}, dtype=object)})
        np.savez(systems, **arrays)
        subprocess.run(["git", "-C", ROOT, "worktree", "add", "--detach", "-q", tree, against], check=True)
        try:
            env = dict(os.environ, PYTHONPATH=tree, TI_LOG_LEVEL="error")
            out = subprocess.run([sys.executable, "-c", SOLVE_ALL, systems, str(repeats)], capture_output=True,
                                 text=True, env=env, cwd=tree, check=True).stdout
        finally:
            subprocess.run(["git", "-C", ROOT, "worktree", "remove", "--force", tree], check=True)
    return json.loads(out.strip().splitlines()[-1])


def capture(sets: list[str], seconds: float, min_contacts: int, every: int, keep: int):
    """Run the scene for `seconds` of wall time; (kept systems, run summary, solves seen)."""
    kept, seen, per_bin = [], [0], {}
    solve = friction.solve_coulomb

    def keeping(matrix, free_rate, friction_coefficients, **options):
        count = len(free_rate) // 3
        if count >= min_contacts:
            seen[0] += 1
            bin_ = int(np.searchsorted(BINS, count, side="right"))
            if seen[0] % every == 0 and per_bin.get(bin_, 0) < keep:
                per_bin[bin_] = per_bin.get(bin_, 0) + 1
                dense = matrix.toarray() if scipy.sparse.issparse(matrix) else np.array(matrix)
                kept.append((dense, np.array(free_rate), np.array(friction_coefficients), dict(options)))
        return solve(matrix, free_rate, friction_coefficients, **options)

    friction.solve_coulomb = keeping
    try:
        summary = Simulation(load_scene("default", sets + [f"numerics.max_wall_seconds={seconds}"])).run()
    finally:
        friction.solve_coulomb = solve
    return kept, summary, seen[0]


def timed(matrix, q, chi, options, repeats: int):
    best, result = np.inf, None
    for _ in range(repeats):
        start = time.perf_counter()
        result = friction.solve_coulomb(matrix, q, chi, **options)
        best = min(best, time.perf_counter() - start)
    return best, result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--concentration", type=float, default=48.0)
    parser.add_argument("--friction", type=float, default=0.4)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--seconds", type=float, default=300.0, help="wall time of the capturing run")
    parser.add_argument("--min-contacts", type=int, default=30)
    parser.add_argument("--every", type=int, default=7)
    parser.add_argument("--keep", type=int, default=40, help="systems kept per contact-count bin")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--against", default="", help="a commit whose solve_coulomb solves the same systems")
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    sets = [f"fibres.concentration={args.concentration:g}", "column.width=8", "column.depth=8", "column.height=32",
            f"physics.friction={args.friction:g}", f"scene.seed={args.seed}", "numerics.touch_curvature=true"]
    kept, summary, seen = capture(sets, args.seconds, args.min_contacts, args.every, args.keep)
    rows = []
    for A, q, chi, options in kept:
        dense_s, dense = timed(A, q, chi, options, args.repeats)
        sparse_s, sparse = timed(scipy.sparse.csr_matrix(A), q, chi, options, args.repeats)
        held = scipy.sparse.csr_matrix(A) if len(q) // 3 >= friction.SPARSE_FRICTION_FROM else A
        skip_s, skip = timed(held, q, chi, dict(options, newton_first=options.get("initial") is None), args.repeats)
        warm = friction.WARM_PROXIMAL_ITERATIONS
        friction.WARM_PROXIMAL_ITERATIONS = 0
        try:
            before_s, before = timed(A, q, chi, options, 1)
        finally:
            friction.WARM_PROXIMAL_ITERATIONS = warm
        rows.append((len(q) // 3, dense_s, sparse_s, before_s, dense.iterations, before.iterations,
                     dense.proximal, before.fallback, float(np.abs(dense.rate - sparse.rate).max()),
                     float(np.count_nonzero(A)) / A.size, skip_s,
                     dense_s if len(q) // 3 < friction.SPARSE_FRICTION_FROM else sparse_s))
    data = np.array(rows, float).reshape(-1, 12)
    against = np.array(solve_against(args.against, kept, args.repeats), float).reshape(-1, 2) if args.against \
        else np.full((len(rows), 2), np.nan)
    lines = [f"# Frictional solve on a run's contact systems ({platform.machine()}, {os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the end)", "",
             f"Command: `python benchmarks/friction_sparse.py {' '.join(sys.argv[1:] if argv is None else argv)}`", "",
             f"Run: `{' '.join(sets)}`, {args.seconds:g} s of wall time: {summary['steps']} steps to t = "
             f"{summary['sim_time']:.2f}, status {summary['status']}; {seen} solves from {args.min_contacts} "
             f"contacts, {len(kept)} kept (every {args.every}th, at most {args.keep} a bin). Best of {args.repeats} per system; "
             "`before`: the order before session 27 (no proximal point from the last forces; this session's budgets; one run); "
             "`skip`: newton_first=False (the route of a step after one that needed the proximal point).", "",
             "| contacts | systems | A non-zero | dense ms | sparse ms | dense / sparse | before ms | before / dense "
             "| iterations (now, before) | proximal from last forces | Gauss-Seidel before | largest rate difference "
             "dense-sparse | skip ms | engine's route / skip | against ms (iterations) | against / engine's route "
             "| against / skip |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        inside = (data[:, 0] >= lo) & (data[:, 0] < hi)
        mine, theirs = data[inside], against[inside]
        if len(mine) == 0:
            continue
        dense_ms, sparse_ms, before_ms = (1e3 * mine[:, i].sum() / len(mine) for i in (1, 2, 3))
        label = f"{lo}-{hi - 1}" if hi < 10**9 else f">= {lo}"
        lines.append(f"| {label} | {len(mine)} | {100 * mine[:, 9].mean():.1f} % | {dense_ms:.1f} | {sparse_ms:.1f} | "
                     f"{dense_ms / sparse_ms:.2f} | {before_ms:.1f} | {before_ms / dense_ms:.2f} | "
                     f"{mine[:, 4].mean():.0f}, {mine[:, 5].mean():.0f} | {int(mine[:, 6].sum())} | "
                     f"{int(mine[:, 7].sum())} | {mine[:, 8].max():.1e} | {1e3 * mine[:, 10].mean():.1f} | "
                     f"{mine[:, 11].sum() / mine[:, 10].sum():.2f} | {1e3 * theirs[:, 0].mean():.1f} "
                     f"({theirs[:, 1].mean():.0f}) | {theirs[:, 0].sum() / mine[:, 11].sum():.2f} | "
                     f"{theirs[:, 0].sum() / mine[:, 10].sum():.2f} |")
    if len(data):
        lines += ["", f"All kept systems: dense {data[:, 1].sum():.2f} s, sparse {data[:, 2].sum():.2f} s, before "
                      f"{data[:, 3].sum():.2f} s, skip {data[:, 10].sum():.2f} s; SPARSE_FRICTION_FROM = "
                      f"{friction.SPARSE_FRICTION_FROM} contacts (the engine's route: dense below, sparse from it)"
                      + (f"; {args.against}: {against[:, 0].sum():.2f} s." if args.against else ".")]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
