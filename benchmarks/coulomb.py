"""Benchmark: the frictional solve's Gauss-Seidel fallback, per contact in Python floats against
the same sweep written with NumPy per contact (its form before session 25), side by side.

At nL^3 = 48 with friction (Fig. 14) the fallback was 70 % of a realization (py-spy), half of
it NumPy's cost per call on one contact's three numbers. Both sweeps give the same forces bit
for bit (tests/test_friction.py checks it with `numpy_sweep` below).

    python benchmarks/coulomb.py --out benchmarks/coulomb.md
"""

from __future__ import annotations

import argparse
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np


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


def main() -> int:
    from tfibre.friction import _gauss_seidel

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweeps", type=int, default=20)
    parser.add_argument("--repeat", type=int, default=3, help="runs of each (best kept), alternating")
    parser.add_argument("--out", help="write the Markdown table here (else print it)")
    args = parser.parse_args()
    lines = [f"# Gauss-Seidel fallback of the frictional solve ({platform.machine()}, {os.cpu_count()} cores, "
             f"load average {os.getloadavg()[0]:.1f} at the start)", "",
             "Command: `python " + " ".join(["benchmarks/coulomb.py"] + sys.argv[1:]) + "`", "",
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
    text = "\n".join(lines) + "\n"
    if args.out:
        Path(args.out).write_text(text)
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
