"""Far fibre-pair mobility blocks: NumPy reference vs the Taichi kernel, side by side.

    python benchmarks/hydro.py [--pairs 10000 100000] [--repeats 3] [--suspensions 500 2000 10000]
                               [--steps 20] [--step-settings refresh=0.03 ...]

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

The third table (--steps K, 0: none) is the engine's wall time per step on the Fig. 5 scene
at nL^3 = 1 (6 x 6 x 64, 2,304 fibres, sigma = 0.5, r = 20, seed 1) under each of
--step-settings (comma-separated numerics.hydro_* overrides, e.g. "refresh=0.03,far_distance=4"):
the first step (every pair, the first LU) and the mean of the next K, with the time in the pair
integrals and the LU factorizations the summary counts.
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
    parser.add_argument("--steps", type=int, default=20, help="steps timed per setting (0: no step table)")
    parser.add_argument("--step-settings", nargs="*",
                        default=["refresh=0", "refresh=0.001", "refresh=0.01", "refresh=0.03",
                                 "refresh=0.03,far_distance=4", "refresh=0.03,far_distance=2"])
    parser.add_argument("--peak", type=float, default=2 * 2.6 * 32,
                        help="the CPU's double-precision peak [GFLOP/s] (default: 2 cores x 2.6 GHz x 32 flop/cycle, "
                        "AVX-512 with two FMA units)")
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
        suspension_table(args.suspensions, peak=args.peak)
    if args.steps:
        step_table(args.steps, args.step_settings)


def suspension(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    height = count / 36.0
    centres = rng.uniform(0.0, 1.0, (count, 3)) * [6.0, 6.0, height]
    directions = rng.normal(size=(count, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]
    return centres, directions


def series_terms(radius: np.ndarray) -> np.ndarray:
    """Gegenbauer terms the kernel sums at Simpson nodes `radius` [L] from the other centre
    (kernels.far_pair_mobility's cutoff, tested per chunk of FAR_PAIR_CHUNK terms)."""
    z = 0.5 / radius
    terms = np.full(radius.shape, kernels.FAR_PAIR_CHUNK * kernels.FAR_PAIR_CHUNKS)
    for chunk in range(kernels.FAR_PAIR_CHUNKS - 1, -1, -1):
        last = (chunk + 1) * kernels.FAR_PAIR_CHUNK - 1
        bound = 0.5 * (last + 2.0) * (last + 3.0) * z ** (last + 1)
        terms = np.where(bound < kernels.FAR_PAIR_CUTOFF, (chunk + 1) * kernels.FAR_PAIR_CHUNK, terms)
    return terms


FLOPS_PER_TERM = 15      # one unrolled series term: two recurrences (4 each), two scalings, the sums
                         # e11, e31, e33 (odd n) or e32 (even n) the stresslet needs, z^n
FLOPS_FAR_NODE = 75      # a far node besides its terms: the point, its radius and projections, I and X
                         # from the sums, p_b (I1[1] + X3[1][2]) - n X3[1][1] and the weighted sums
FLOPS_NEAR_NODE = 120    # a near node: the closed form (_near_oseen_moments: roots, a log, ~80 flops)
                         # and the same combination
FLOPS_STRESSLET_PAIR = 25  # the stresslet column of the assembly: g/L A01 p_b, p_a ^ (g^2 A11 p_b), the dot


def stresslet_flops(x: np.ndarray, p: np.ndarray, sample: int = 200_000, seed: int = 2) -> float:
    """Estimated floating-point operations per ordered pair of the stresslet-column kernel
    (kernels.stresslet_pair_columns), from a count of its loop body (the constants above:
    adds and multiplies, a division, root or log as one) over a random sample of the pairs:
    the terms each Simpson node's series needs and whether it is near (closed form)."""
    rng = np.random.default_rng(seed)
    a = rng.integers(0, len(x), sample)
    b = (a + rng.integers(1, len(x), sample)) % len(x)
    counts = hydro._interval_counts(x[a], x[b], hydro.PAPER_INTERVALS, 1.0)
    total = 0.0
    for count in np.unique(counts):
        pick = counts == count
        s = np.linspace(-0.5, 0.5, count + 1)
        radius = np.linalg.norm(x[a[pick], None, :] + s[None, :, None] * p[a[pick], None, :] - x[b[pick], None, :],
                                axis=2)
        near = radius < kernels.FAR_PAIR_RATIO * 0.5
        far_terms = np.where(near, 0, series_terms(np.maximum(radius, 1e-300)))
        total += np.sum(np.where(near, FLOPS_NEAR_NODE, FLOPS_FAR_NODE + FLOPS_PER_TERM * far_terms))
        total += FLOPS_STRESSLET_PAIR * np.count_nonzero(pick)
    return total / sample


def suspension_table(sizes, sample: int = 20_000, peak: float = 0.0) -> None:
    """What the engine computes per configuration at the paper's accuracy: the stresslet columns
    of every ordered pair of N fibres (Hydrodynamic._pair_integrals for all fibres: the in-place
    kernel, then the graded pairs in NumPy), against the NumPy reference on a sample."""
    print()
    print("| fibres N | ordered pairs | kernel route, all pairs [s] | [pairs/s] | est. flop / pair | est. GFLOP/s "
          f"| of peak ({peak:.0f} GFLOP/s) | NumPy reference [pairs/s] (sample) | ratio |")
    print("|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    warm = suspension(40, seed=0)                         # compile the kernel outside the timing
    hydro.Hydrodynamic(20.0, 0.5, 40)._pair_integrals(*warm, np.arange(40), factor=False)
    for count in sizes:
        x, p = suspension(count, seed=count)
        mobility = hydro.Hydrodynamic(20.0, 0.5, count)
        start = time.perf_counter()
        mobility._pair_integrals(x, p, np.arange(count), factor=False)
        taichi = time.perf_counter() - start
        del mobility
        pairs = count * (count - 1)
        flops = stresslet_flops(x, p)
        rate = pairs / taichi
        rng = np.random.default_rng(1)
        a = rng.integers(0, count, sample)
        b = (a + rng.integers(1, count, sample)) % count
        start = time.perf_counter()
        hydro._blocks_for_pairs(x[a], p[a], x[b], p[b], hydro.PAPER_INTERVALS, 1.0, "auto", False, first_column=6)
        numpy_rate = sample / (time.perf_counter() - start)
        print(f"| {count:,} | {pairs:,} | {taichi:.2f} | {rate:.3g} | {flops:.0f} | {rate * flops / 1e9:.1f} | "
              f"{100 * rate * flops / 1e9 / peak:.0f} % | {numpy_rate:.3g} | {rate / numpy_rate:.1f}x |")


def step_table(steps: int, settings) -> None:
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    base = {"column.width": 6.0, "column.depth": 6.0, "column.height": 64.0, "fibres.concentration": 1.0,
            "sphere.diameter": 0.5, "fibres.aspect_ratio": 20.0, "physics.hydrodynamics": True, "scene.seed": 1}
    warm = dict(base, **{"column.height": 16.0, "fibres.concentration": 0.2})   # compile the kernels first
    Simulation(load_scene("default", warm)).step()
    print()
    print(f"| setting | first step [s] | mean of the next {steps} steps [s] | pair blocks / step | pair integrals "
          "[s / step] | LU factorizations |")
    print("|---|---:|---:|---:|---:|---:|")
    for setting in settings:
        keys = dict(base)
        for item in setting.split(","):
            name, value = item.split("=")
            keys[f"numerics.hydro_{name}"] = float(value)
        simulation = Simulation(load_scene("default", keys))
        start = time.perf_counter()
        simulation.step()
        first = time.perf_counter() - start
        mobility = simulation.mobility
        blocks, seconds = mobility.pair_blocks, mobility.pair_seconds
        start = time.perf_counter()
        for _ in range(steps):
            simulation.step()
        rest = (time.perf_counter() - start) / steps
        print(f"| {setting} | {first:.2f} | {rest:.3f} | {(mobility.pair_blocks - blocks) / steps:,.0f} | "
              f"{(mobility.pair_seconds - seconds) / steps:.3f} | {mobility.factorizations} |")


if __name__ == "__main__":
    main()
