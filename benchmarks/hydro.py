"""Far fibre-pair mobility blocks: NumPy reference vs the Taichi kernel, side by side.

    python benchmarks/hydro.py [--pairs 10000 100000] [--repeats 3]

Random pairs with centres 2.5 to 50 L apart (every Simpson node is far, so
the kernel does all of them and nothing is routed to NumPy), paper Simpson
counts (10, 6): all these pairs get 6 intervals. Times are the best of
--repeats; the kernel's first call (compilation, or the offline cache) is
timed separately and left out. Other jobs may share the cores: compare the
ratio, not the absolute rates. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from tfibre import hydro, kernels


def far_pairs(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    unit = lambda v: v / np.linalg.norm(v, axis=1)[:, None]
    offset = unit(rng.normal(size=(count, 3))) * rng.uniform(2.5, 50.0, size=(count, 1))
    xa = rng.normal(size=(count, 3))
    return xa, unit(rng.normal(size=(count, 3))), xa - offset, unit(rng.normal(size=(count, 3)))


def best(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return min(times)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, nargs="+", default=[10_000, 100_000])
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()

    start = time.perf_counter()
    kernels.ensure_taichi()
    warm = far_pairs(16)
    hydro.pair_mobility_kernel(*warm)
    first = time.perf_counter() - start

    print(f"CPU: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; "
          f"Taichi init + first kernel call {first:.2f} s (not in the table)")
    print()
    print("| pairs | NumPy [s] | Taichi [s] | NumPy [pairs/s] | Taichi [pairs/s] | Taichi / NumPy | routed | max block rel. diff |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|")
    for count in args.pairs:
        pairs = far_pairs(count, seed=count)
        ref = hydro.pair_mobility(*pairs)
        got = hydro.pair_mobility_kernel(*pairs)
        _, status = kernels.far_pair_mobility_blocks(*pairs, intervals=6)
        diff = (np.abs(got - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))).max()
        t_numpy = best(lambda: hydro.pair_mobility(*pairs), args.repeats)
        t_taichi = best(lambda: hydro.pair_mobility_kernel(*pairs), args.repeats)
        print(f"| {count:,} | {t_numpy:.3f} | {t_taichi:.4f} | {count / t_numpy:.3g} | {count / t_taichi:.3g} "
              f"| {t_numpy / t_taichi:.1f}x | {int(status.sum())} | {diff:.1e} |")


if __name__ == "__main__":
    main()
