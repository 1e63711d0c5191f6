"""Far fibre-pair mobility blocks: NumPy reference vs the Taichi kernel, side by side.

    python benchmarks/hydro.py [--pairs 10000 100000] [--repeats 3] [--suspensions 500 2000 10000]

Random pairs with centres 2.5 to 50 L apart (every Simpson node is far, so
the kernel does all of them and nothing is routed to NumPy), paper Simpson
counts (10, 6): all these pairs get 6 intervals. Times are the best of
--repeats; the kernel's first call (compilation, or the offline cache) is
timed separately and left out. Other jobs may share the cores: compare the
ratio, not the absolute rates. Prints a Markdown table.

The second table (--suspensions) is what the engine does per configuration: every ordered
pair of N fibres placed at random at nL^3 = 1 in a 6 x 6 x (N/36) column, by the engine's
routing (hydro._blocks_for_pairs: the Taichi kernel for every Simpson pair, far nodes by the
series and near ones in closed form, the graded rule in NumPy for segments closer than
0.1 L), against the NumPy reference pair_mobility(outer="auto") timed on a random sample of
the same pairs (its rate is per pair; all N^2 would take hours at N = 10,000).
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
    parser.add_argument("--suspensions", type=int, nargs="*", default=[500, 2000, 10000])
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
        got = hydro.pair_mobility_kernel(*pairs, near=False)
        _, status = kernels.far_pair_mobility_blocks(*pairs, intervals=6)
        diff = (np.abs(got - ref).max(axis=(1, 2)) / np.abs(ref).max(axis=(1, 2))).max()
        t_numpy = best(lambda: hydro.pair_mobility(*pairs), args.repeats)
        t_taichi = best(lambda: hydro.pair_mobility_kernel(*pairs, near=False), args.repeats)
        print(f"| {count:,} | {t_numpy:.3f} | {t_taichi:.4f} | {count / t_numpy:.3g} | {count / t_taichi:.3g} "
              f"| {t_numpy / t_taichi:.1f}x | {int(status.sum())} | {diff:.1e} |")
    if args.suspensions:
        suspension_table(args.suspensions)


def suspension(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    height = count / 36.0
    centres = rng.uniform(0.0, 1.0, (count, 3)) * [6.0, 6.0, height]
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    return centres, directions


def suspension_table(sizes, sample: int = 20_000) -> None:
    print()
    print("| fibres N | ordered pairs | graded (NumPy) | Taichi route [s] | Taichi route [pairs/s] | "
          "NumPy reference [pairs/s] (sample) | ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|")
    for count in sizes:
        x, p = suspension(count, seed=count)
        chunk = max(1, 200_000 // count)
        start = time.perf_counter()
        graded = 0
        for first in range(0, count, chunk):
            beta = np.arange(first, min(count, first + chunk))
            a = np.repeat(np.arange(count), len(beta))
            b = np.tile(beta, count)
            off = a != b
            a, b = a[off], b[off]
            hydro._blocks_for_pairs(x[a], p[a], x[b], p[b], hydro.PAPER_INTERVALS, 1.0, "auto", True)
            close = np.einsum("ij,ij->i", x[a] - x[b], x[a] - x[b]) < 1.1 ** 2
            graded += int(np.count_nonzero(hydro.segment_closest_points(x[a][close], p[a][close], x[b][close],
                                                                        p[b][close], 0.5)[2] < hydro.GRADED_GAP))
        taichi = time.perf_counter() - start
        pairs = count * (count - 1)
        rng = np.random.default_rng(1)
        a = rng.integers(0, count, sample)
        b = (a + rng.integers(1, count, sample)) % count
        start = time.perf_counter()
        hydro.pair_mobility(x[a], p[a], x[b], p[b], hydro.PAPER_INTERVALS, outer="auto")
        numpy_rate = sample / (time.perf_counter() - start)
        print(f"| {count:,} | {pairs:,} | {graded:,} | {taichi:.2f} | {pairs / taichi:.3g} | {numpy_rate:.3g} | "
              f"{pairs / taichi / numpy_rate:.1f}x |")


if __name__ == "__main__":
    main()
