"""Small-sphere theory against simulation in a pinned fibre bed (issue 4, item 4).

A small sphere (sigma/L = 0.05, 0.1, 0.2) falls through pinned (fixed),
isotropic fibres at n L sigma^2 = 1/16, inside tfibre.theory.small_sphere_regime
with margin 4. The sweeps are demos/sweeps/theory_check_sigma*.toml (run with
tfibre.sweep: resumable, local pool or a Dask cluster). For each point the
simulated C_d - 1, D_h and D_v (mean over the completed realizations with 90 %
intervals: Student t for C_d, jackknife for D_h and D_v, from the sweep's
points.csv) are set against small_sphere_drag (4.6) and
small_sphere_diffusivities (5.4, 5.5) at the measured mean speed U_s = 1/C_d.
Realizations whose sphere got caged between pinned fibres (status "stalled")
are counted and left out of every mean. The same simulated values are also set
against demos/single_encounter.py at the same sigma (one sphere meeting one
pinned fibre, integrated independently, fibre ends included): the first order
in n without the sigma -> 0 limit of the theory.

    python demos/theory_check.py [--realizations N] [--workers 2] [--scheduler tcp://host:8786]
                                 [--hits 4000] [--out demos/results/theory_check.md]

Writes the markdown table (--out) and a CSV beside it.
"""

from __future__ import annotations

import argparse
import glob
import math
import os
import sys

from multiprocessing import Pool

import numpy as np

import single_encounter
from sweeplib import (HERE, fmt, ledger_total, load_groups, read_points, read_results, restrict, run_groups,
                      write_csv)
from tfibre import theory
from tfibre.observables import confidence_interval

TIMESTEP = os.path.join(HERE, "sweeps", "theory_check_timestep.toml")
DILUTION = os.path.join(HERE, "sweeps", "theory_check_dilution.toml")
LEDGER = os.path.join(HERE, "runs", "theory_check", "wall_log.json")
SWEEPS = sorted(glob.glob(os.path.join(HERE, "sweeps", "theory_check_sigma*.toml")),
                key=lambda p: float(p.rsplit("sigma", 1)[1][:-5]))


def agree(sim: float, half: float, expected: float) -> bool:
    return math.isfinite(half) and abs(sim - expected) <= half


def analyse(sweep) -> dict:
    """One row of the table from a finished sweep (one grid point per theory-check sweep)."""
    (point,) = read_points(sweep)
    results = read_results(sweep)
    scene = sweep.jobs[0].scene
    sigma = scene["sphere"]["diameter"]
    n = point["fibres.concentration"]
    height = scene["column"]["height"]
    done = [r for r in results if r["status"] == "completed"]
    statuses = {}
    for r in results:
        statuses[r["status"]] = statuses.get(r["status"], 0) + 1
    cd, cd_half = point["drag_coefficient"], point["drag_coefficient_ci90"]
    speed = 1.0 / cd
    dh_theory, dv_theory = theory.small_sphere_diffusivities(n, sigma, speed)
    cd_theory = theory.small_sphere_drag(n, sigma) - 1.0
    # collisions: sphere-fibre contacts made per L of fall, against pi n L sigma / 4
    collisions = confidence_interval([r["events.contact_made_sphere_fibre"] / r["fall_distance"] for r in done])
    row = {
        "sigma": sigma, "nL3": n, "aspect_ratio": scene["fibres"]["aspect_ratio"],
        "column": f"{scene['column']['width']:g} x {scene['column']['depth']:g} x {height:g}",
        "max_step": scene["numerics"]["max_step"],
        "regime": bool(theory.small_sphere_regime(n, sigma, scene["fibres"]["aspect_ratio"])),
        "margin": min(sigma * scene["fibres"]["aspect_ratio"], min(1.0, n ** -0.5) / sigma),
        "asked": int(point["realizations"]), "completed": int(point["completed"]),
        "incomplete": int(point["incomplete"]), "missing": int(point["missing"]), "statuses": statuses,
        "collisions_per_L": collisions, "collisions_theory": theory.small_sphere_collision_rate(n, sigma),
        "collisions_window": theory.small_sphere_collision_rate(n, sigma) * (height - 15.0),
        "cd1": (cd - 1.0, cd_half), "cd1_theory": cd_theory, "speed": speed,
        # finite-length corrections (not in the theory): the fibre ends add pi n a^2 to the
        # collision cross-section (rate x (1 + sigma/L)); treating an end as a point obstacle
        # (dT = a (-log tan(phi0/2) - cos phi0)) adds pi n a^3/3, i.e. C_d - 1 x (1 + sigma/2L)
        "collisions_ends": theory.small_sphere_collision_rate(n, sigma) * (1.0 + sigma),
        "cd1_ends": cd_theory * (1.0 + sigma / 2.0),
        "dh": (point["D_h"], point["D_h_ci90"]), "dh_theory": dh_theory,
        "dv": (point["D_v"], point["D_v_ci90"]), "dv_theory": dv_theory,
        "wall_seconds": float(np.sum([r["wall_seconds"] for r in results])) if results else math.nan,
    }
    row["agree"] = {name: agree(*row[name], row[name + "_theory"]) for name in ("cd1", "dh", "dv")}
    return row


def add_encounters(rows: list, hits: int, workers: int | None) -> None:
    """The same comparison against demos/single_encounter.py: single encounters with a pinned fibre
    integrated at the row's own sigma (fibre ends included), first order in n, at the measured U_s."""
    with Pool(workers) as pool:
        for row in rows:
            s = single_encounter.statistics(row["sigma"], row["aspect_ratio"], True, hits, seed=1, pool=pool)
            n, speed = row["nL3"], row["speed"]
            row["encounter"] = {"cd1": tuple(n * v for v in s["drag"]),
                                "collisions": tuple(n * v for v in s["collisions"]),
                                "dh": tuple(n * speed * v for v in s["D_h"]),
                                "dv": tuple(n * speed**3 * v for v in s["D_v"]), "hits": hits}
            # both are estimates: agreement when the difference lies inside the combined interval
            row["agree_encounter"] = {
                name: abs(row[name][0] - row["encounter"][name][0]) <= math.hypot(row[name][1],
                                                                                  row["encounter"][name][1])
                for name in ("cd1", "dh", "dv")}


def encounter_report(rows: list) -> str:
    if not rows or "encounter" not in rows[0]:
        return ""
    lines = ["", "Against the single-encounter quadrature (`demos/single_encounter.py`: one sphere meeting one pinned "
             f"fibre, integrated with solve_ivp at the same sigma, fibre ends included, first order in n; "
             f"{rows[0]['encounter']['hits']} integrated encounters per row, 90 % intervals; scaled by n and the "
             "measured U_s as in (5.4)-(5.5)). \"agree\": the difference lies inside the two intervals combined "
             "in quadrature.", "",
             "| sigma/L | C_d - 1 sim | C_d - 1 quadrature | collisions / L sim | quadrature | D_h sim | D_h quadrature "
             "| D_v sim | D_v quadrature | agree |", "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        e = r["encounter"]
        failed = [label for name, label in (("cd1", "C_d"), ("dh", "D_h"), ("dv", "D_v"))
                  if not r["agree_encounter"][name]]
        lines.append(f"| {r['sigma']:g} | {fmt(*r['cd1'], 3)} | {fmt(*e['cd1'], 3)} | {fmt(*r['collisions_per_L'], 3)} "
                     f"| {fmt(*e['collisions'], 3)} | {fmt(*r['dh'], 3)} | {fmt(*e['dh'], 3)} | {fmt(*r['dv'], 3)} | "
                     f"{fmt(*e['dv'], 3)} | {'yes' if not failed else 'no (' + ', '.join(failed) + ')'} |")
    checks = [r["agree_encounter"][k] for r in rows for k in ("cd1", "dh", "dv")]
    lines += ["", f"Agreement with the quadrature: {sum(checks)} of {len(checks)}."]
    return "\n".join(lines) + "\n"


def yes_no(row) -> str:
    failed = [label for name, label in (("cd1", "C_d"), ("dh", "D_h"), ("dv", "D_v")) if not row["agree"][name]]
    return "yes" if not failed else "no (" + ", ".join(failed) + ")"


def timestep_rows(sweep) -> list:
    """C_d - 1 against numerics.max_step (the convergence side check)."""
    scene = sweep.jobs[0].scene
    sigma, n = scene["sphere"]["diameter"], scene["fibres"]["concentration"]
    rows = []
    for point in read_points(sweep):
        rows.append({"max_step": point["numerics.max_step"], "steps_per_radius": sigma / 2 / point["numerics.max_step"],
                     "asked": int(point["realizations"]), "completed": int(point["completed"]),
                     "cd1": (point["drag_coefficient"] - 1.0, point["drag_coefficient_ci90"]),
                     "theory": theory.small_sphere_drag(n, sigma) - 1.0, "sigma": sigma, "nL3": n})
    return rows


def timestep_report(rows: list) -> str:
    if not rows:
        return ""
    lines = ["", f"Time step (`demos/sweeps/theory_check_timestep.toml`: sigma/L = {rows[0]['sigma']:g}, "
             f"nL^3 = {rows[0]['nL3']:g}, pinned, {rows[0]['asked']} realizations per step; "
             f"theory C_d - 1 = {rows[0]['theory']:.4f}):", "",
             "| numerics.max_step | a / max_step | completed/total | C_d - 1 sim | sim / theory |",
             "|---|---|---|---|---|"]
    for r in rows:
        cd1, half = r["cd1"]
        lines.append(f"| {r['max_step']:g} | {r['steps_per_radius']:.3g} | {r['completed']}/{r['asked']} | "
                     f"{fmt(cd1, half, 3)} | {cd1 / r['theory']:.2f} ± {half / r['theory']:.2f} |")
    return "\n".join(lines) + "\n"


def dilution_report(sweep, rows: list) -> str:
    """C_d - 1 per nL^3 against n L sigma^2 at one sigma, against the quadrature at that sigma."""
    scene = sweep.jobs[0].scene
    sigma = scene["sphere"]["diameter"]
    match = [r for r in rows if r["sigma"] == sigma and "encounter" in r]
    per_n = tuple(v / match[0]["nL3"] for v in match[0]["encounter"]["cd1"]) if match else None
    lines = ["", f"Dilution (`demos/sweeps/theory_check_dilution.toml`: sigma/L = {sigma:g}, pinned, the set-up of "
             f"the sigma = {sigma:g} row at three concentrations, {sweep.realizations} realizations each, new seeds; "
             "theory and quadrature are first order in n):", "",
             "| n L sigma^2 | nL^3 | completed/total | C_d - 1 sim | (C_d - 1)/nL^3 sim | quadrature | (4.6) | "
             "sim / quadrature |", "|---|---|---|---|---|---|---|---|"]
    for point in read_points(sweep):
        n = point["fibres.concentration"]
        cd1, half = point["drag_coefficient"] - 1.0, point["drag_coefficient_ci90"]
        q = per_n[0] if per_n else math.nan
        lines.append(f"| {n * sigma**2:.4g} | {n:g} | {int(point['completed'])}/{int(point['realizations'])} | "
                     f"{fmt(cd1, half, 3)} | {fmt(cd1 / n, half / n, 3)} | "
                     f"{fmt(*per_n, 3) if per_n else 'not computed'} | "
                     f"{(theory.small_sphere_drag(n, sigma) - 1.0) / n:.4g} | {cd1 / n / q:.2f} ± {half / n / q:.2f} |")
    return "\n".join(lines) + "\n"


def report(rows: list, args, wall: float) -> str:
    worker_seconds = sum(r["wall_seconds"] for r in rows)
    asked = rows[0]["asked"] if rows else 0
    total, ran, calls = ledger_total(LEDGER)
    lines = [
        "# Small-sphere theory against simulation (pinned fibres)",
        "",
        "Issue 4, item 4. Pinned (fixed) isotropic fibres, no hydrodynamic interactions, a small sphere "
        "at n L sigma^2 = 1/16, inside `tfibre.theory.small_sphere_regime` (margin >= 3). Simulated values "
        "are means over the completed realizations with 90 % intervals (Student t for C_d, leave-one-out "
        "jackknife for D_h and D_v, as in the sweep's `points.csv`); theory: `small_sphere_drag` (4.6) and "
        "`small_sphere_diffusivities` (5.4, 5.5, with U_s^3 in D_v) at the measured U_s = 1/C_d. "
        "Diffusivities in L U0. \"agree\": the theory lies inside the simulation's 90 % interval.",
        "",
        f"Command: `python demos/theory_check.py{' --realizations ' + str(args.realizations) if args.realizations else ''}` "
        f"({total:.0f} s wall here in all, over {calls} invocation(s) that ran {ran} realizations, on 2 local "
        f"workers of a shared 2-core machine (this invocation: {wall:.0f} s); {worker_seconds:.0f} s of "
        f"simulation summed over the realizations of the table). "
        f"Sweeps: `demos/sweeps/theory_check_sigma*.toml`, {asked} realizations per point.",
        "",
        "| sigma/L | nL^3 | realizations completed/total | C_d - 1 sim | C_d - 1 theory | D_h sim | D_h theory "
        "| D_v sim | D_v theory | agree |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['sigma']:g} | {r['nL3']:g} | {r['completed']}/{r['asked']} | {fmt(*r['cd1'], 3)} | "
            f"{r['cd1_theory']:.4f} | {fmt(*r['dh'], 3)} | {r['dh_theory']:.3g} | {fmt(*r['dv'], 3)} | "
            f"{r['dv_theory']:.3g} | {yes_no(r)} |")
    lines += [
        "",
        "Set-up and checks per point:",
        "",
        "| sigma/L | column (W x D x H, L) | r | max_step | regime margin | collisions / L sim | theory pi nL sigma/4 "
        "| with ends x (1 + sigma) | collisions in window (theory) | C_d - 1 with ends x (1 + sigma/2) (estimate) "
        "| U_s | not completed | sim s / realization |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        others = ", ".join(f"{k} {v}" for k, v in r["statuses"].items() if k != "completed") or "none"
        if r["missing"]:
            others += f", missing {r['missing']}"
        total = r["completed"] + r["incomplete"]
        lines.append(
            f"| {r['sigma']:g} | {r['column']} | {r['aspect_ratio']:g} | {r['max_step']:g} | {r['margin']:.2f} "
            f"({'in' if r['regime'] else 'OUT of'} regime) | {fmt(*r['collisions_per_L'], 3)} | "
            f"{r['collisions_theory']:.3f} | {r['collisions_ends']:.3f} | {r['collisions_window']:.0f} | "
            f"{r['cd1_ends']:.4f} | {r['speed']:.4f} | {others} | "
            f"{r['wall_seconds'] / max(total, 1):.1f} |")
    checks = [r["agree"][k] for r in rows for k in ("cd1", "dh", "dv")]
    lines += [
        "",
        f"Agreement within the 90 % interval: {sum(checks)} of {len(checks)} comparisons (at 90 % about "
        f"{0.1 * len(checks):.1f} misses are expected by chance alone if the theory were exact). The theory is "
        "the leading order in sigma/L, 1/r and n L sigma^2. The collision rate shows the first "
        "finite-length correction directly: the ends of a fibre add pi n a^2 to its collision cross-section "
        "2 L a sin(theta), a fraction sigma/L more collisions (column \"with ends\"). Treating an end as a point "
        "obstacle (delay a (-log tan(phi0/2) - cos phi0) for a first touch at angle phi0 from the vertical) "
        "adds a fraction sigma/(2L) to C_d - 1 (column \"C_d - 1 with ends\": an estimate, which neglects the "
        "side collisions cut short by sliding off a fibre end). Realizations that did not complete (a sphere "
        "caged between pinned fibres: status \"stalled\") are left out of every mean.",
    ]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sweeps", nargs="+", default=SWEEPS, help="theory-check sweep files")
    parser.add_argument("--realizations", type=int, help="run only the first N realizations of each point")
    parser.add_argument("--workers", type=int, default=None, help="local worker processes")
    parser.add_argument("--scheduler", help="address of a running dask.distributed scheduler")
    parser.add_argument("--out", default=os.path.join(HERE, "results", "theory_check.md"))
    parser.add_argument("--notes", help="a markdown file appended to the report (discussion)")
    parser.add_argument("--no-timestep", action="store_true",
                        help="skip the side checks (max_step convergence and dilution sweeps)")
    parser.add_argument("--hits", type=int, default=4000,
                        help="integrated encounters per sigma for the single-encounter quadrature (0: skip it)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    sweeps = [restrict(s, args.realizations)[0] for s in load_groups(args.sweeps)]
    timestep = [] if args.no_timestep else [restrict(s, args.realizations)[0] for s in load_groups([TIMESTEP])]
    dilution = [] if args.no_timestep else [restrict(s, args.realizations)[0] for s in load_groups([DILUTION])]
    wall = run_groups(sweeps + timestep + dilution, scheduler=args.scheduler, workers=args.workers, progress=not args.quiet,
                      ledger=LEDGER)
    rows = [analyse(s) for s in sweeps]
    if args.hits:
        add_encounters(rows, args.hits, args.workers)
    text = report(rows, args, wall) + encounter_report(rows)
    if timestep:
        text += timestep_report(timestep_rows(timestep[0]))
    if dilution:
        text += dilution_report(dilution[0], rows)
    if args.notes:
        with open(args.notes, encoding="utf-8") as stream:
            text += "\n" + stream.read()
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, "w", encoding="utf-8") as stream:
        stream.write(text)
    header = ["sigma", "nL3", "aspect_ratio", "max_step", "asked", "completed", "stalled", "other_incomplete",
              "collisions_per_L", "collisions_per_L_ci90", "collisions_per_L_theory", "speed",
              "cd_minus_1", "cd_minus_1_ci90", "cd_minus_1_theory", "D_h", "D_h_ci90", "D_h_theory",
              "D_v", "D_v_ci90", "D_v_theory", "agree_cd", "agree_D_h", "agree_D_v"]
    write_csv(os.path.splitext(args.out)[0] + ".csv", header, [
        [r["sigma"], r["nL3"], r["aspect_ratio"], r["max_step"], r["asked"], r["completed"],
         r["statuses"].get("stalled", 0), r["incomplete"] - r["statuses"].get("stalled", 0),
         *r["collisions_per_L"], r["collisions_theory"], r["speed"], *r["cd1"], r["cd1_theory"],
         *r["dh"], r["dh_theory"], *r["dv"], r["dv_theory"],
         *("yes" if r["agree"][k] else "no" for k in ("cd1", "dh", "dv"))] for r in rows])
    if not args.quiet:
        print(text)
        print(f"wrote {os.path.relpath(args.out)} ({wall:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
