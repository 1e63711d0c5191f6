"""The dilute limit by brute force: one sphere meeting one fibre, integrated independently.

    python demos/single_encounter.py [--sigma 0.05 0.1 0.2 0.5] [--aspect-ratio 20]
                                     [--fibres free pinned] [--hits 2000] [--workers 2]

At small nL^3 the sphere meets fibres one at a time, so every first-order (in n)
statistic is an integral over single encounters. Here a sphere falls from above
a fibre of random (isotropic) orientation, with a horizontal offset uniform over
the square of side 1 + sigma centred on the fibre (every offset at which the
vertical path passes within sigma/2 of the fibre lies inside it). Each encounter
is integrated with scipy's solve_ivp from the paper's equations alone, written
out again here rather than taken from tfibre: sphere (2.1) without the
disturbance flow, fibre (2.2)-(2.3), and a single contact force found from the
scalar complementarity condition (force >= 0, separation rate >= 0). Contacts
on the fibre's side and on its ends are both included (the contact point is the
nearest point of the segment). A fibre is either free (neutrally buoyant, it
moves only while pushed) or pinned.

Per encounter: the delay (time lost against free fall at U0 = 1), the sideways
displacement, the contact time. With encounters a Poisson process in the fall
distance, at density n over the offset square of area A = (1 + sigma)^2:

    (C_d - 1)        = n A <delay>                 (C_d = 1 / U_ave, first order)
    contacting fibres = n A <contact time>          (time-averaged count)
    collisions per L  = n A P(hit)                  (theory pi n L sigma / 4 as sigma -> 0)
    D_h = (U_s / 4) n A <dx^2 + dy^2>,  D_v = (U_s^3 / 2) n A <delay^2>   (5.2)-(5.5)

(averages over all offsets, misses counting zero; reported per nL^3 at U_s = 1).
The offsets that miss are found geometrically and never integrated, so the cost
is per hit; intervals are 90 % normal intervals of the ratio estimator.

For a pinned fibre this is the small-sphere theory of section 4.2 without its
sigma -> 0 limit (the fibre ends included); for a free fibre it is the dilute
slope of Fig. 5 that the paper's equations imply. Output: a markdown table on
stdout (committed as demos/results/single_encounter.md).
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

from tfibre import theory          # the theory columns only; the encounters use nothing from tfibre

Z90 = 1.6448536269514722          # two-sided 90 % normal quantile
CONTACT_STEP = 2e-3               # solve_ivp max_step in contact [L/U0]
FREE_STEP = 5e-3                  # and in free fall (the gap is not monotonic: do not step over a touch)


class Encounter:
    """One sphere (diameter sigma), one fibre (length 1, aspect ratio r), no hydrodynamic interactions."""

    def __init__(self, sigma: float, aspect_ratio: float, pinned: bool, mobility_scale: float = 1.0):
        self.sigma, self.pinned = sigma, pinned
        self.mu_sphere = 1.0 / (3.0 * math.pi * sigma)                       # (2.1)
        # (2.2), times (I + pp), and (2.3); mobility_scale != 1 only for the diagnostic --fibre-mobility-scale
        self.mu_translation = mobility_scale * math.log(2.0 * aspect_ratio) / (4.0 * math.pi)
        self.mu_rotation = mobility_scale * 3.0 * math.log(2.0 * aspect_ratio) / math.pi
        self.weight = np.array([0.0, 0.0, -3.0 * math.pi * sigma])            # U0 = 1

    def nearest(self, y):
        sphere, centre, direction = y[0:3], y[3:6], y[6:9] / np.linalg.norm(y[6:9])
        along = float(np.clip((sphere - centre) @ direction, -0.5, 0.5))
        normal = sphere - centre - along * direction
        distance = float(np.linalg.norm(normal))
        return distance, normal / distance, along, direction

    def rates(self, t, y, touching):
        fall = self.mu_sphere * self.weight
        if not touching:
            return np.concatenate([fall, np.zeros(6)])
        _, normal, along, direction = self.nearest(y)
        cos = normal @ direction
        approach = normal @ fall                  # separation rate without the contact force
        compliance = self.mu_sphere
        if not self.pinned:
            compliance += self.mu_translation * (1 + cos**2) + self.mu_rotation * along**2 * (1 - cos**2)
        force = max(0.0, -approach / compliance)  # complementarity, one contact
        sphere = self.mu_sphere * (self.weight + force * normal)
        if self.pinned:
            return np.concatenate([sphere, np.zeros(6)])
        centre = -self.mu_translation * force * (normal + cos * direction)
        turn = -self.mu_rotation * force * along * (normal - cos * direction)
        return np.concatenate([sphere, centre, turn])

    def gap(self, t, y, touching):
        """Event: the sphere reaches the fibre (terminal, falling through zero)."""
        return self.nearest(y)[0] - self.sigma / 2

    def lift(self, t, y, touching):
        """Event: the free separation rate turns positive, so the contact force would be negative."""
        return self.nearest(y)[1] @ (self.mu_sphere * self.weight)

    gap.terminal, gap.direction = True, -1     # solve_ivp reads these through the bound methods
    lift.terminal, lift.direction = True, 1

    def run(self, offset, direction):
        """(delay, dx, dy, contact time, contacts) of a sphere starting above a fibre at the origin."""
        start = 0.5 + self.sigma
        y = np.concatenate([[offset[0], offset[1], start], np.zeros(3), direction])
        t, contact_time, contacts = 0.0, 0.0, 0
        while contacts < 50:
            p = y[6:9] / np.linalg.norm(y[6:9])
            bottom = y[5] - 0.5 * abs(p[2]) - self.sigma      # below the fibre: no touch is left
            falling = solve_ivp(self.rates, (t, t + max(y[2] - bottom, 0.0) + 1e-9), y, args=(False,),
                                events=self.gap, rtol=1e-10, atol=1e-12, max_step=FREE_STEP)
            t, y = falling.t[-1], falling.y[:, -1]
            if falling.status != 1:
                break
            contacts += 1
            sliding = solve_ivp(self.rates, (t, t + 100.0), y, args=(True,), events=self.lift,
                                rtol=1e-10, atol=1e-12, max_step=CONTACT_STEP)
            contact_time += sliding.t[-1] - t
            t, y = sliding.t[-1], sliding.y[:, -1]
            if sliding.status != 1:
                raise RuntimeError(f"contact did not end (offset {offset}, direction {direction})")
        return t - (start - y[2]), y[0] - offset[0], y[1] - offset[1], contact_time, contacts


def segment_distance_2d(point, a, b):
    """Distance from a point to the segment ab in the plane."""
    ab = b - a
    s = np.clip((point - a) @ ab / max(ab @ ab, 1e-300), 0.0, 1.0)
    return float(np.linalg.norm(point - a - s * ab))


def hit_sample(task):
    """Draw offsets until the vertical path passes within sigma/2 of the fibre; integrate that one.
    Returns (draws, delay, dx, dy, contact time, contacts)."""
    sigma, aspect_ratio, pinned, seed, index, scale = task
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    encounter = Encounter(sigma, aspect_ratio, pinned, scale)
    half = 0.5 + sigma / 2
    draws = 0
    while True:
        draws += 1
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        offset = rng.uniform(-half, half, 2)
        end = 0.5 * direction[:2]
        if segment_distance_2d(offset, -end, end) < sigma / 2:
            return (draws, *encounter.run(offset, direction))


def ratio(values, draws):
    """Ratio estimator sum(values)/sum(draws) and its 90 % half-width (delta method)."""
    estimate = values.sum() / draws.sum()
    spread = np.std(values - estimate * draws, ddof=1) / draws.mean() / math.sqrt(len(draws))
    return estimate, Z90 * spread


def statistics(sigma, aspect_ratio, pinned, hits, seed, pool, mobility_scale=1.0):
    tasks = [(sigma, aspect_ratio, pinned, seed, i, mobility_scale) for i in range(hits)]
    out = np.array(pool.map(hit_sample, tasks, chunksize=max(1, hits // 64)))
    draws, delay, dx, dy, contact, contacts = out.T
    area = (1 + sigma) ** 2
    per = lambda values: tuple(area * v for v in ratio(values, draws))
    return {"drag": per(delay), "contacting": per(contact), "collisions": per(np.ones_like(draws)),
            "D_h": tuple(v / 4 for v in per(dx**2 + dy**2)), "D_v": tuple(v / 2 for v in per(delay**2)),
            "recontacts": float(np.mean(contacts > 1)), "hits": hits}


def fmt(value, half):
    return f"{value:.4g} ± {half:.2g}"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sigma", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.5])
    parser.add_argument("--aspect-ratio", type=float, default=20.0)
    parser.add_argument("--fibres", nargs="+", choices=["free", "pinned"], default=["pinned", "free"])
    parser.add_argument("--hits", type=int, default=2000, help="integrated encounters per row")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=os.cpu_count())
    parser.add_argument("--fibre-mobility-scale", type=float, default=1.0,
                        help="diagnostic: multiply the fibre mobilities (2.2)-(2.3) by this (default 1: the paper's)")
    args = parser.parse_args(argv)
    started = time.perf_counter()
    rows = []
    with Pool(args.workers) as pool:
        for kind in args.fibres:
            for sigma in args.sigma:
                s = statistics(sigma, args.aspect_ratio, kind == "pinned", args.hits, args.seed, pool,
                               args.fibre_mobility_scale)
                rows.append((kind, sigma, s))
                print(f"{kind} sigma={sigma:g}: (C_d-1)/nL^3 = {fmt(*s['drag'])}", file=sys.stderr)
    wall = time.perf_counter() - started
    command = " ".join(["python demos/single_encounter.py", *(argv if argv is not None else sys.argv[1:])])
    lines = ["# Single encounters: the dilute limit of the paper's equations, integrated independently", "",
             f"Command: `{command}` ({wall:.0f} s on {args.workers} workers). r = {args.aspect_ratio:g}, isotropic "
             f"fibres, no hydrodynamic interactions, {args.hits} integrated encounters per row; 90 % intervals. "
             + (f"**Fibre mobilities scaled by {args.fibre_mobility_scale:g} (diagnostic, not the paper's "
                "equations).** " if args.fibre_mobility_scale != 1.0 else "") +
             "Every column is per nL^3 (first order in n, U_s = 1). Theory (`tfibre.theory`, fixed fibres, sigma -> 0): "
             "eq. (4.6) pi sigma^2/12, collision rate pi sigma/4, (5.4) D_h, (5.5) D_v.", "",
             "| fibres | sigma/L | (C_d - 1)/nL^3 | eq. (4.6) | contacting fibres / nL^3 | collisions per L / nL^3 "
             "| pi sigma/4 | D_h / nL^3 | (5.4) | D_v / nL^3 | (5.5) | encounters with a second touch |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind, sigma, s in rows:
        dh, dv = theory.small_sphere_diffusivities(1.0, sigma, 1.0)
        lines.append(f"| {kind} | {sigma:g} | {fmt(*s['drag'])} | {theory.small_sphere_drag(1.0, sigma) - 1:.4g} | "
                     f"{fmt(*s['contacting'])} | {fmt(*s['collisions'])} | "
                     f"{theory.small_sphere_collision_rate(1.0, sigma):.4g} | {fmt(*s['D_h'])} | {dh:.3g} | "
                     f"{fmt(*s['D_v'])} | {dv:.3g} | {100 * s['recontacts']:.1f} % |")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
