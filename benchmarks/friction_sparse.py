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

    python benchmarks/friction_sparse.py --seconds 540 --out benchmarks/friction-sparse.md
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time

import numpy as np
import scipy.sparse

sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))

from tfibre import friction  # noqa: E402
from tfibre.engine import Simulation  # noqa: E402
from tfibre.scene import load_scene  # noqa: E402

BINS = (0, 50, 100, 150, 200, 300, 500, 10**9)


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
    parser.add_argument("--out", default=None)
    args = parser.parse_args(argv)
    sets = [f"fibres.concentration={args.concentration:g}", "column.width=8", "column.depth=8", "column.height=32",
            f"physics.friction={args.friction:g}", f"scene.seed={args.seed}", "numerics.touch_curvature=true"]
    kept, summary, seen = capture(sets, args.seconds, args.min_contacts, args.every, args.keep)
    rows = []
    for A, q, chi, options in kept:
        dense_s, dense = timed(A, q, chi, options, args.repeats)
        sparse_s, sparse = timed(scipy.sparse.csr_matrix(A), q, chi, options, args.repeats)
        warm = friction.WARM_PROXIMAL_ITERATIONS
        friction.WARM_PROXIMAL_ITERATIONS = 0
        try:
            before_s, before = timed(A, q, chi, options, 1)
        finally:
            friction.WARM_PROXIMAL_ITERATIONS = warm
        rows.append((len(q) // 3, dense_s, sparse_s, before_s, dense.iterations, before.iterations,
                     dense.proximal, before.fallback, float(np.abs(dense.rate - sparse.rate).max()),
                     float(np.count_nonzero(A)) / A.size))
    data = np.array(rows, float).reshape(-1, 10)
    lines = [f"# Frictional solve on a run's contact systems ({platform.machine()}, {os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the end)", "",
             f"Command: `python benchmarks/friction_sparse.py {' '.join(sys.argv[1:] if argv is None else argv)}`", "",
             f"Run: `{' '.join(sets)}`, {args.seconds:g} s of wall time: {summary['steps']} steps to t = "
             f"{summary['sim_time']:.2f}, status {summary['status']}; {seen} solves from {args.min_contacts} "
             f"contacts, {len(kept)} kept (every {args.every}th, at most {args.keep} a bin). Best of {args.repeats} per system; "
             "`before`: the order before this change (no proximal point from the last forces; one run).", "",
             "| contacts | systems | A non-zero | dense ms | sparse ms | dense / sparse | before ms | before / dense "
             "| iterations (now, before) | proximal from last forces | Gauss-Seidel before | largest rate difference "
             "dense-sparse |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        mine = data[(data[:, 0] >= lo) & (data[:, 0] < hi)]
        if len(mine) == 0:
            continue
        dense_ms, sparse_ms, before_ms = (1e3 * mine[:, i].sum() / len(mine) for i in (1, 2, 3))
        label = f"{lo}-{hi - 1}" if hi < 10**9 else f">= {lo}"
        lines.append(f"| {label} | {len(mine)} | {100 * mine[:, 9].mean():.1f} % | {dense_ms:.1f} | {sparse_ms:.1f} | "
                     f"{dense_ms / sparse_ms:.2f} | {before_ms:.1f} | {before_ms / dense_ms:.2f} | "
                     f"{mine[:, 4].mean():.0f}, {mine[:, 5].mean():.0f} | {int(mine[:, 6].sum())} | "
                     f"{int(mine[:, 7].sum())} | {mine[:, 8].max():.1e} |")
    if len(data):
        lines += ["", f"All kept systems: dense {data[:, 1].sum():.2f} s, sparse {data[:, 2].sum():.2f} s, before "
                      f"{data[:, 3].sum():.2f} s; SPARSE_FRICTION_FROM = {friction.SPARSE_FRICTION_FROM} contacts."]
    text = "\n".join(lines) + "\n"
    print(text)
    if args.out:
        with open(args.out, "w") as handle:
            handle.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
