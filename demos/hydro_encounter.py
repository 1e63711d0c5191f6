"""The dilute limit with hydrodynamic interactions: one sphere passing one free fibre.

    python demos/hydro_encounter.py [--sigma 0.5] [--aspect-ratio 20] [--samples 1200 500 300 200]
                                    [--half-widths 0.75 1.5 3 6] [--reach 4] [--workers 2]
                                    [--orientation isotropic|vertical]

At small nL^3 every first-order statistic is an integral over encounters with one
fibre at a time. With hydrodynamic interactions a fibre disturbs the sphere also
when they never touch, so the average runs over every fibre the sphere passes: a
free (neutrally buoyant) fibre of isotropic orientation (or, `--orientation vertical`,
aligned with gravity: Fig. 8's fibres) centred at a horizontal offset from the sphere's path, the sphere starting `reach` above the fibre's
centre and followed until it is `reach` below it. Per nL^3 (U_s = U0 = 1):

    C_d - 1            = sum over strata k of A_k <w delay>_k
    contacting fibres  = sum over strata k of A_k <w contact time>_k

with w the fibre's speed of approach relative to the sphere's fall speed at the start: the
offsets are drawn uniformly on the plane `reach` below the sphere (the fibres' density
stays uniform in the incompressible flow), and the fibres met per unit fall are those
crossing it, at that rate (the sphere's flow drags fibres near its path down at about
0.75 sigma/z, so without w the sums carry an O(sigma/reach) bias: 60 encounters of the first
stratum at sigma = 0.5, started 4 and 8 L above, differ in mean delay by -9.3e-5 +/- 2.1e-5
L/U0 without w and by 7e-6 +/- 7e-6 with it, against a mean of 1.9e-3).
where the offsets are drawn in square annuli (strata) about the path: the square of
half-width w_0 (by default 0.75 L, every geometric hit of a sphere up to 0.5 L
lies inside it), then the annuli out to w_1, w_2, ...; A_k is a stratum's area.
The outermost half-width 3 L is the 6 x 6 L cross-section of Figs. 5 and 7, whose
hydrodynamics has no periodic images (README, "Hydrodynamics"), so the sum to it is
the dilute slope those simulations should show; the annuli beyond say what a wider
column would add.

The motion is the paper's model for one sphere and one fibre (sections 2.1-2.4),
written out here from the closed-form sphere-fibre integrals of tfibre.hydro
(K and L of (2.13), and their transposes, the Faxen terms (2.16), (2.18); tested
against quadrature in tests/test_hydro.py): the sphere's weight and a contact
force N n (on the sphere; -N n on the fibre at its contact point lambda) give the
sphere's velocity, the fibre's centre velocity and rotation, with the fibre's
stresslet from its rigidity (2.11). The contact force comes from the scalar
complementarity condition (N >= 0, separation rate >= 0), contacts on the side and at
the ends (the nearest point of the segment), as in demos/single_encounter.py, and
solve_ivp integrates each encounter. `tests/test_hydro_engine.py` checks that
these velocities are those of tfibre's hydrodynamic mobility with one fibre.
Intervals: 90 % normal intervals of each stratum's mean, added in quadrature.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from multiprocessing import Pool

import numpy as np
from scipy.integrate import solve_ivp

from single_encounter import Z90, Encounter, fmt
from tfibre import hydro

RTOL, ATOL = 1e-8, 1e-12           # solve_ivp tolerances (the delays agree with 1e-9 and 1e-7 to 1e-9 L/U0)
MAX_STEP = 0.02                    # [L/U0] in free fall and in contact: do not step over a touch
METHOD = "RK45"


def cross(a, b):
    """a ^ b for 3-vectors (np.cross costs more than the rest of a rate evaluation here)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


class HydroEncounter:
    """A sphere (diameter sigma) and one free fibre (length 1, aspect ratio r) with the
    sphere-fibre hydrodynamic interactions; lengths in L, forces over the viscosity, U0 = 1."""

    def __init__(self, sigma: float, aspect_ratio: float):
        self.sigma, self.radius = float(sigma), 0.5 * float(sigma)
        self.mu_sphere = 1.0 / (3.0 * math.pi * sigma)                      # (2.1)
        self.mu_translation = math.log(2.0 * aspect_ratio) / (4.0 * math.pi)   # (2.2): times (I + p p)
        self.mu_rotation = 3.0 * math.log(2.0 * aspect_ratio) / math.pi       # (2.3): times (I - p p)
        self.stretching = 2.0 * self.mu_rotation                            # E per S, the self part of (2.11)
        self.weight = np.array([0.0, 0.0, -3.0 * math.pi * sigma])

    def coupling(self, sphere, centre, direction) -> np.ndarray:
        """(7, 3): the fibre's (U, omega, E) per unit force on the sphere, (2.13) with the
        stretching rate E = p . (12 int s H ds); its transpose is the sphere's velocity per
        unit (F, T, S) on the fibre (the Faxen terms)."""
        h0, h1 = hydro.sphere_line((sphere - centre)[None], direction[None], 0.5, self.radius)
        w = 12.0 * h1[0]
        p = direction
        turn = np.array([p[1] * w[2] - p[2] * w[1], p[2] * w[0] - p[0] * w[2], p[0] * w[1] - p[1] * w[0]])
        return np.vstack([h0[0], turn, p @ w])                       # p ^ w column by column

    def motion(self, coupling, direction, sphere_force, fibre_force, fibre_torque):
        """(sphere velocity, fibre centre velocity, dp/dt) under these forces and torque, the
        stresslet S = -E/stretching making the fibre rigid."""
        rates = coupling @ sphere_force
        p = direction
        rates[0:3] += self.mu_translation * (fibre_force + p * (p @ fibre_force))
        rates[3:6] += self.mu_rotation * (fibre_torque - p * (p @ fibre_torque))
        stresslet = -rates[6] / self.stretching
        sphere = self.mu_sphere * sphere_force + coupling.T @ np.concatenate([fibre_force, fibre_torque, [stresslet]])
        return sphere, rates[0:3], cross(rates[3:6], p)

    nearest = Encounter.nearest       # (distance, unit normal, lambda, direction) of the segment's nearest point

    def _parts(self, y):
        distance, normal, along, direction = self.nearest(y)
        coupling = self.coupling(y[0:3], y[3:6], direction)
        zero = np.zeros(3)
        free = self.motion(coupling, direction, self.weight, zero, zero)
        approach = normal @ (free[0] - free[1] - along * free[2])        # the gap's rate without contact
        return distance, normal, along, direction, coupling, free, approach

    def rates(self, t, y, touching):
        distance, normal, along, direction, coupling, free, approach = self._parts(y)
        motion = free
        if touching:
            unit = self.motion(coupling, direction, normal, -normal, cross(direction, -along * normal))
            compliance = normal @ (unit[0] - unit[1] - along * unit[2])
            force = max(0.0, -approach / compliance)                     # complementarity, one contact
            motion = tuple(a + force * b for a, b in zip(free, unit))
        return np.concatenate(motion)

    def gap(self, t, y, touching):
        """Event: the sphere reaches the fibre (terminal, falling through zero)."""
        return self.nearest(y)[0] - self.radius

    def lift(self, t, y, touching):
        """Event: the separation rate without the contact force turns positive."""
        return self._parts(y)[6]

    gap.terminal, gap.direction = True, -1
    lift.terminal, lift.direction = True, 1

    def run(self, offset, direction, reach: float):
        """(weight, delay, contact time, contacts) of the sphere from `reach` above the fibre's
        centre to `reach` below it, the fibre centred at the origin, the path at horizontal
        `offset`; weight: the fibre's approach speed over the sphere's fall speed at the start."""
        y = np.concatenate([[offset[0], offset[1], reach], np.zeros(3), direction])

        def passed(t, y, touching):
            return y[2] - y[5] + reach
        passed.terminal, passed.direction = True, -1

        # the fibres met per unit fall are those crossing the plane `reach` below the sphere, at the
        # rate of their approach: offsets drawn uniformly on that plane (the density stays uniform in
        # the incompressible flow) count with the approach speed over the sphere's fall speed
        sphere, fibre, _ = self.rates(0.0, y, False).reshape(3, 3)
        weight = (sphere[2] - fibre[2]) / sphere[2]
        t, contact_time, contacts = 0.0, 0.0, 0
        while contacts < 50:
            # in free fall, segments no longer than the gap over the largest approach speed (the
            # sphere's U0 and the fibre's, at most the flow's, as much again), so no touch falls
            # inside a step
            segment = max(MAX_STEP, 0.5 * self.gap(t, y, False))
            falling = solve_ivp(self.rates, (t, t + segment), y, args=(False,), events=(self.gap, passed),
                                rtol=RTOL, atol=ATOL, max_step=segment, method=METHOD)
            t, y = falling.t[-1], falling.y[:, -1]
            if falling.status == 0:
                if t > 100.0 * reach:
                    raise RuntimeError(f"fall did not end (offset {offset}, direction {direction})")
                continue
            if falling.status != 1:
                raise RuntimeError(f"fall failed: {falling.message} (offset {offset}, direction {direction})")
            if len(falling.t_events[1]):
                break
            contacts += 1
            sliding = solve_ivp(self.rates, (t, t + 100.0), y, args=(True,), events=self.lift,
                                rtol=RTOL, atol=ATOL, max_step=MAX_STEP, method=METHOD)
            contact_time += sliding.t[-1] - t
            t, y = sliding.t[-1], sliding.y[:, -1]
            if sliding.status != 1:
                raise RuntimeError(f"contact did not end (offset {offset}, direction {direction})")
        return weight, t - (reach - y[2]), contact_time, contacts


ORIENTATIONS = ("isotropic", "vertical")


def draw(seed: int, stratum: int, index: int, inner: float, outer: float, orientation: str = "isotropic"):
    """Encounter `index` of a stratum: an isotropic direction (`orientation` "vertical": the
    z axis, the same offsets) and an offset uniform over the square annulus
    inner < max(|x|, |y|) <= outer (inner = 0: the square)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(stratum, index)))
    direction = rng.normal(size=3)
    direction /= np.linalg.norm(direction)
    if orientation == "vertical":
        direction = np.array([0.0, 0.0, 1.0])
    while True:
        offset = rng.uniform(-outer, outer, 2)
        if np.max(np.abs(offset)) > inner:
            return offset, direction


def sample(task):
    sigma, aspect_ratio, reach, seed, stratum, index, inner, outer, orientation = task
    offset, direction = draw(seed, stratum, index, inner, outer, orientation)
    return HydroEncounter(sigma, aspect_ratio).run(offset, direction, reach)


def strata_statistics(sigma, aspect_ratio, reach, seed, half_widths, samples, pool,
                      orientation: str = "isotropic") -> list:
    """Per stratum: (outer half-width, area, (mean delay, half), (mean contact time, half), hits fraction)."""
    rows, inner = [], 0.0
    for k, (outer, count) in enumerate(zip(half_widths, samples)):
        tasks = [(sigma, aspect_ratio, reach, seed, k, i, inner, outer, orientation) for i in range(count)]
        out = np.array(pool.map(sample, tasks, chunksize=max(1, count // 64)))
        weight, delay, contact, contacts = out.T
        delay, contact = weight * delay, weight * contact
        area = (2 * outer) ** 2 - (2 * inner) ** 2
        mean = lambda v: (float(v.mean()), Z90 * float(v.std(ddof=1)) / math.sqrt(len(v)))
        rows.append({"inner": inner, "outer": outer, "area": area, "delay": mean(delay), "contact": mean(contact),
                     "touching_delay": mean(delay * (contacts > 0)), "hits": float(np.mean(contacts > 0)),
                     "count": count})
        inner = outer
    return rows


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, nargs="+", default=[0.5])
    parser.add_argument("--aspect-ratio", type=float, default=20.0)
    parser.add_argument("--half-widths", type=float, nargs="+", default=[0.75, 1.5, 3.0, 6.0],
                        help="outer half-widths [L] of the square strata about the path")
    parser.add_argument("--samples", type=int, nargs="+", default=[1200, 500, 300, 200], help="encounters per stratum")
    parser.add_argument("--reach", type=float, default=4.0, help="start and end heights about the fibre [L]")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--orientation", choices=ORIENTATIONS, default="isotropic",
                        help="the fibres' orientation: isotropic (Figs. 5, 7) or vertical (Fig. 8)")
    args = parser.parse_args(argv)
    if len(args.samples) != len(args.half_widths):
        parser.error("--samples: one count per --half-widths stratum")
    if any(b <= a for a, b in zip(args.half_widths, args.half_widths[1:])) or args.half_widths[0] <= 0:
        parser.error("--half-widths: positive and increasing")
    if any(s < 2 for s in args.samples):
        parser.error("--samples: at least 2 per stratum")
    if args.reach <= 1.0:
        parser.error(f"--reach = {args.reach:g}: must exceed 1 L")
    if min(args.sigma) <= 0:
        parser.error("--sigma: must be positive")
    started = time.perf_counter()
    results = []
    with Pool(args.workers) as pool:
        for sigma in args.sigma:
            rows = strata_statistics(sigma, args.aspect_ratio, args.reach, args.seed, args.half_widths,
                                     args.samples, pool, args.orientation)
            results.append((sigma, rows))
            print(f"sigma={sigma:g}: " + ", ".join(f"{r['area'] * r['delay'][0]:.4g}" for r in rows), file=sys.stderr)
    wall = time.perf_counter() - started
    command = " ".join(["python demos/hydro_encounter.py", *(argv if argv is not None else sys.argv[1:])])
    figures = "Figs. 5 and 7" if args.orientation == "isotropic" else "Fig. 8 (vertical fibres)"
    lines = [f"# Single encounters with hydrodynamic interactions: the dilute limit of {figures}", "",
             f"Command: `{command}` ({wall:.0f} s on {args.workers} worker(s)). r = {args.aspect_ratio:g}, free "
             f"{args.orientation} fibres, the sphere from {args.reach:g} L above a fibre's centre to {args.reach:g} L below it; "
             "per nL^3 (first order in n, U0 = 1), 90 % intervals. Strata: square annuli of offsets about the path, "
             "each row the sum over the strata out to its half-width (3 L: the 6 x 6 L column of Figs. 5, 7).", "",
             "| sigma/L | offsets out to half-width [L] | encounters | hits in the last stratum | (C_d - 1)/nL^3 "
             "| of it, the last stratum | of it, encounters with a contact | contacting fibres / nL^3 |",
             "|---|---|---|---|---|---|---|---|"]
    for sigma, rows in results:
        sums = {key: [0.0, 0.0] for key in ("delay", "touching_delay", "contact")}    # value, variance
        count = 0
        for r in rows:
            for key, total in sums.items():
                total[0] += r["area"] * r[key][0]
                total[1] += (r["area"] * r[key][1]) ** 2
            count += r["count"]
            shown = {key: fmt(value, math.sqrt(variance)) for key, (value, variance) in sums.items()}
            lines.append(f"| {sigma:g} | {r['outer']:g} | {count} | {100 * r['hits']:.1f} % | {shown['delay']} | "
                         f"{fmt(r['area'] * r['delay'][0], r['area'] * r['delay'][1])} | {shown['touching_delay']} | "
                         f"{shown['contact']} |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
