"""The dilute limit by brute force: one sphere meeting one fibre, integrated independently.

    python demos/single_encounter.py [--sigma 0.05 0.1 0.2 0.5] [--aspect-ratio 20]
                                     [--fibres free pinned] [--hits 2000] [--workers 2]
    python demos/single_encounter.py --plane [--min-tilt 0.05] [--check-steps K] [--engine K] ...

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

--plane: the monolayer of section 7.3 (committed as demos/results/single_encounter_plane.md).
Fibre and path lie in one vertical plane, the fibre's angle uniform over [0, pi),
the path's offset uniform over a width 1 + sigma: per nL^2, (C_d - 1) = n (1 + sigma)
<delay>. The same equations, which keep every motion in the plane. On pinned fibres
the mean delay diverges (7.4), so pinned rows need --min-tilt (fibres that close to
horizontal are left out; the theory is the corrected (7.4) with that cutoff); on
free fibres the turning fibre cuts the divergence off (tfibre.theory.monolayer_free_drag).
A small sphere can stay long on a nearly horizontal fibre, so contacts use long steps
under error control; --check-steps K repeats K encounters with 25 times shorter steps in
contact and 10 times in free fall.
--engine K runs the first K encounters of each row through tfibre's monolayer engine too.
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

from tfibre import theory          # the theory columns; the encounters use nothing else from tfibre (engine_delay, --engine, runs its engine on purpose)

Z90 = 1.6448536269514722          # two-sided 90 % normal quantile
CONTACT_STEP = 2e-3               # solve_ivp max_step in contact [L/U0]
FREE_STEP = 5e-3                  # and in free fall (the gap is not monotonic: do not step over a touch)
ENGINE_MIN_SIGMA = 0.02           # --engine: smaller spheres take the engine sigma/20 steps, too many for a check
PLANE_CONTACT_STEP = 0.05         # in contact in the plane: long slides; error control resolves the end (see --check-steps)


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

    def run(self, offset, direction, start=None, contact_step=CONTACT_STEP, free_step=FREE_STEP, horizon=100.0):
        """(delay, dx, dy, contact time, contacts) of a sphere starting above a fibre at the origin.

        start: the sphere's starting height (default 0.5 + sigma, above every fibre; free fall before
        the first touch adds no delay); contact_step, free_step: solve_ivp's max_step in contact and
        in free fall [L/U0]; horizon: the longest contact allowed [L/U0]."""
        start = 0.5 + self.sigma if start is None else start
        y = np.concatenate([[offset[0], offset[1], start], np.zeros(3), direction])
        t, contact_time, contacts = 0.0, 0.0, 0
        while contacts < 50:
            p = y[6:9] / np.linalg.norm(y[6:9])
            bottom = y[5] - 0.5 * abs(p[2]) - self.sigma      # below the fibre: no touch is left
            falling = solve_ivp(self.rates, (t, t + max(y[2] - bottom, 0.0) + 1e-9), y, args=(False,),
                                events=self.gap, rtol=1e-10, atol=1e-12, max_step=free_step)
            t, y = falling.t[-1], falling.y[:, -1]
            if falling.status != 1:
                break
            contacts += 1
            sliding = solve_ivp(self.rates, (t, t + horizon), y, args=(True,), events=self.lift,
                                rtol=1e-10, atol=1e-12, max_step=contact_step)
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


def plane_start(offset, direction, sigma):
    """A starting height sigma above the highest fibre point within sigma/2 of the path x = offset (the plane)."""
    ends = np.outer([-0.5, 0.5], direction[[0, 2]])                    # the ends' (x, z)
    heights = [z for x, z in ends if abs(x - offset) <= sigma / 2]
    if direction[0] != 0.0:
        for x in (offset - sigma / 2, offset + sigma / 2):
            along = x / direction[0]
            if abs(along) <= 0.5:
                heights.append(along * direction[2])
    return max(heights) + sigma


def plane_hit_sample(task):
    """The monolayer (section 7): fibre and path in the plane y = 0, the fibre's angle theta to the
    vertical uniform over [0, pi) less the band |theta - pi/2| < min_tilt, the path's offset uniform
    over a width 1 + sigma. Returns (draws, delay, dx, dy, contact time, contacts)."""
    sigma, aspect_ratio, pinned, seed, index, min_tilt, contact_step, free_fraction = task
    draws, offset, direction = plane_draw(sigma, seed, index, min_tilt)
    encounter = Encounter(sigma, aspect_ratio, pinned)
    # a long horizon: a nearly horizontal fibre holds a small sphere for ~ beta^(-1/2) log(1/|s0 + E0|)
    return (draws, *encounter.run(np.array([offset, 0.0]), direction, plane_start(offset, direction, sigma),
                                  contact_step=contact_step, free_step=min(FREE_STEP, free_fraction * sigma),
                                  horizon=1e5))


def plane_draw(sigma, seed, index, min_tilt):
    """Encounter `index`'s draws: (draws, offset [L], direction) of the first that hits."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index,)))
    half = 0.5 + sigma / 2
    draws = 0
    while True:
        draws += 1
        theta = rng.uniform(0.0, math.pi - 2 * min_tilt)
        theta += 2 * min_tilt if theta > 0.5 * math.pi - min_tilt else 0.0
        direction = np.array([math.sin(theta), 0.0, math.cos(theta)])
        offset = rng.uniform(-half, half)
        if abs(offset) - 0.5 * abs(direction[0]) < sigma / 2:
            return draws, offset, direction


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


def plane_statistics(sigma, aspect_ratio, pinned, hits, seed, pool, min_tilt=0.0):
    """Per n L^2: the width 1 + sigma of the offsets, times the fraction 1 - 2 min_tilt/pi of angles drawn."""
    tasks = [(sigma, aspect_ratio, pinned, seed, i, min_tilt, PLANE_CONTACT_STEP, 0.25) for i in range(hits)]
    out = np.array(pool.map(plane_hit_sample, tasks, chunksize=max(1, hits // 64)))
    draws, delay, dx, _, contact, contacts = out.T
    width = (1 + sigma) * (1 - 2 * min_tilt / math.pi)
    per = lambda values: tuple(width * v for v in ratio(values, draws))
    return {"drag": per(delay), "contacting": per(contact), "collisions": per(np.ones_like(draws)),
            "D_h": tuple(v / 2 for v in per(dx**2)), "recontacts": float(np.mean(contacts > 1)),
            "longest": float(contact.max()), "hits": hits}


def plane_step_check(sigma, aspect_ratio, pinned, count, seed, pool, min_tilt=0.0):
    """Largest |delay difference| [L/U0] over the first `count` encounters between the demo's steps
    (PLANE_CONTACT_STEP, sigma/4 in free fall) and 25 and 10 times finer ones (CONTACT_STEP, sigma/40)."""
    runs = [np.array(pool.map(plane_hit_sample, [(sigma, aspect_ratio, pinned, seed, i, min_tilt, step, free)
                                                 for i in range(count)]))
            for step, free in ((PLANE_CONTACT_STEP, 0.25), (CONTACT_STEP, 0.025))]
    return float(np.max(np.abs(runs[0][:, 1] - runs[1][:, 1]))), float(np.max(np.abs(runs[1][:, 1])))


def engine_delay(task):
    """The same plane encounter through tfibre's monolayer engine (one fibre from a configuration
    file): (delay [L/U0], steps). The one place this script uses tfibre's engine."""
    sigma, aspect_ratio, pinned, seed, index, min_tilt, preset = task
    _, offset, direction = plane_draw(sigma, seed, index, min_tilt)     # plane_hit_sample's encounter
    import tempfile
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene
    width, height, plane = 4.0, 16.0, 4.0                 # plane: y = column.depth / 2 (depth 8)
    centre = np.array([0.5 * width - offset, plane, 0.5 * height])
    sphere = np.array([0.5 * width, plane, centre[2] + plane_start(offset, direction, sigma)])
    with tempfile.TemporaryDirectory() as folder:
        path = os.path.join(folder, "encounter.toml")
        with open(path, "w") as out:
            out.write(f"fibres = [[{', '.join(repr(float(v)) for v in (*centre, *direction))}]]\n"
                      f"sphere_position = [{', '.join(repr(float(v)) for v in sphere)}]\n")
        scene = load_scene(None, {"scene.kind": "monolayer", "sphere.diameter": sigma, "column.width": width,
                                  "column.height": height, "column.depth": 2 * plane, "fibres.aspect_ratio": aspect_ratio,
                                  "fibres.pinned": pinned, "fibres.configuration": path,
                                  "numerics.preset": preset})
        simulation = Simulation(scene)
    state = simulation.state
    bottom = centre[2] - 0.5 * abs(direction[2]) - sigma
    while state.sphere_position[2] > bottom or len(state.contacts):
        simulation.step()
    return state.time - (sphere[2] - state.sphere_position[2]), simulation.steps


def plane_engine_check(sigma, aspect_ratio, pinned, count, seed, pool, min_tilt, preset):
    """Delays of the first `count` encounters, integrated here and by the engine: (largest |difference|,
    mean |difference|, mean delay) [L/U0]."""
    here = np.array(pool.map(plane_hit_sample, [(sigma, aspect_ratio, pinned, seed, i, min_tilt,
                                                 PLANE_CONTACT_STEP, 0.25) for i in range(count)]))[:, 1]
    engine = np.array(pool.map(engine_delay, [(sigma, aspect_ratio, pinned, seed, i, min_tilt, preset)
                                              for i in range(count)]))[:, 0]
    difference = np.abs(engine - here)
    return float(difference.max()), float(difference.mean()), float(here.mean())


def plane_table(rows, args, wall, command):
    """The monolayer rows: (C_d - 1)/nL^2 against the corrected (7.4) (pinned, with the angle band
    cut out) and the turning fibre's asymptote (free, tfibre.theory.monolayer_free_drag)."""
    lines = ["# Single encounters in a monolayer: the dilute limit of section 7.3, integrated independently", "",
             f"Command: `{command}` ({wall:.0f} s on {args.workers} workers). r = {args.aspect_ratio:g}, fibre "
             f"and path in one vertical plane, angles uniform, no hydrodynamic interactions, {args.hits} integrated "
             "encounters per row; 90 % intervals. Every column is per nL^2 (first order in n, U_s = 1). "
             + (f"Pinned rows leave out fibres within {args.min_tilt:g} rad of horizontal, where (7.4) diverges; "
                "their theory is the corrected (7.4) with that cutoff (`theory.monolayer_delay`, sigma -> 0). "
                if "pinned" in args.fibres else "") +
             "Free rows' theory is `theory.monolayer_free_drag`, the asymptote for beta = 9 sigma ln(2r) << 1: "
             "(1/(2 pi)) [log(4/beta) + 2]; the paper's (7.5) is (1/pi) log(L/sigma) + O(1).", "",
             "| fibres | sigma/L | beta | (C_d - 1)/nL^2 | theory | (7.5) log term | contacting fibres / nL^2 "
             "| collisions per L / nL^2 | 2/pi + sigma | D_h / nL^2 | longest contact | second touch |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for kind, sigma, s in rows:
        beta = theory.monolayer_turn_rate(sigma, args.aspect_ratio)
        predicted = (theory.monolayer_delay(1.0, args.min_tilt) if kind == "pinned"
                     else theory.monolayer_free_drag(1.0, sigma, args.aspect_ratio) - 1)
        lines.append(f"| {kind} | {sigma:g} | {beta:.3g} | {fmt(*s['drag'])} | {predicted:.4g} | "
                     f"{math.log(1 / sigma) / math.pi:.4g} | {fmt(*s['contacting'])} | {fmt(*s['collisions'])} | "
                     f"{2 / math.pi + sigma:.4g} | {fmt(*s['D_h'])} | {s['longest']:.3g} | "
                     f"{100 * s['recontacts']:.1f} % |")
    return lines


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
    parser.add_argument("--plane", action="store_true",
                        help="the monolayer (section 7): fibre and path in one vertical plane, results per nL^2")
    parser.add_argument("--min-tilt", type=float, default=0.0,
                        help="with --plane: leave out fibres within this angle [rad] of horizontal (needed for pinned)")
    parser.add_argument("--check-steps", type=int, default=0, metavar="K",
                        help="with --plane: first compare K encounters per row at the demo's steps and finer ones")
    parser.add_argument("--engine", type=int, default=0, metavar="K",
                        help="with --plane: also run the first K encounters per row through tfibre's monolayer "
                             "engine at each of --engine-presets and compare the delays")
    parser.add_argument("--engine-presets", nargs="+", choices=["fast", "default", "accurate"],
                        default=["default", "accurate"])
    args = parser.parse_args(argv)
    if args.plane and args.fibre_mobility_scale != 1.0:
        parser.error("--fibre-mobility-scale is not available with --plane")
    if args.plane and "pinned" in args.fibres and args.min_tilt <= 0.0:
        parser.error("--plane with pinned fibres needs --min-tilt > 0: their mean delay diverges (7.4)")
    if not 0.0 <= args.min_tilt < 0.5 * math.pi:
        parser.error(f"--min-tilt = {args.min_tilt:g}: must be in [0, pi/2) rad")
    if not args.plane and (args.min_tilt or args.check_steps or args.engine):
        parser.error("--min-tilt, --check-steps and --engine need --plane")
    if args.plane:
        return plane_main(args, argv)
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


def plane_main(args, argv) -> int:
    started = time.perf_counter()
    rows, checks, engine = [], [], []
    with Pool(args.workers) as pool:
        for kind in args.fibres:
            for sigma in args.sigma:
                cutoff = args.min_tilt if kind == "pinned" else 0.0
                if args.check_steps:
                    checks.append((kind, sigma, *plane_step_check(sigma, args.aspect_ratio, kind == "pinned",
                                                                  args.check_steps, args.seed, pool, cutoff)))
                    print(f"{kind} sigma={sigma:g}: step check {checks[-1][2]:.2e}", file=sys.stderr)
                for preset in args.engine_presets if args.engine and sigma >= ENGINE_MIN_SIGMA else []:
                    engine.append((kind, sigma, preset, *plane_engine_check(
                        sigma, args.aspect_ratio, kind == "pinned", args.engine, args.seed, pool, cutoff, preset)))
                    print(f"{kind} sigma={sigma:g} engine {preset}: {engine[-1][3]:.2e}", file=sys.stderr)
                s = plane_statistics(sigma, args.aspect_ratio, kind == "pinned", args.hits, args.seed, pool, cutoff)
                rows.append((kind, sigma, s))
                print(f"{kind} sigma={sigma:g}: (C_d-1)/nL^2 = {fmt(*s['drag'])}", file=sys.stderr)
    wall = time.perf_counter() - started
    command = " ".join(["python demos/single_encounter.py", *(argv if argv is not None else sys.argv[1:])])
    lines = plane_table(rows, args, wall, command)
    if checks:
        lines += ["", f"Step check: the first {args.check_steps} encounters of each row again with max_step "
                  f"{CONTACT_STEP:g} in contact and sigma/40 in free fall (the rows use {PLANE_CONTACT_STEP:g} "
                  "and sigma/4):", "", "| fibres | sigma/L | largest delay difference [L/U0] | largest delay |",
                  "|---|---|---|---|"]
        lines += [f"| {kind} | {sigma:g} | {diff:.2e} | {largest:.3g} |" for kind, sigma, diff, largest in checks]
    if engine:
        lines += ["", f"The engine: the first {args.engine} encounters of each row with sigma >= {ENGINE_MIN_SIGMA:g} "
                  "again through tfibre's monolayer "
                  "engine (`scene.kind = \"monolayer\"`, one fibre from a configuration file, `numerics.preset` as "
                  "given), delays compared with this script's:", "",
                  "| fibres | sigma/L | preset | largest delay difference [L/U0] | mean difference | mean delay |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {kind} | {sigma:g} | {preset} | {worst:.2e} | {mean:.2e} | {delay:.3g} |"
                  for kind, sigma, preset, worst, mean, delay in engine]
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
