"""The paper's figures: tables (markdown + CSV) and PNG plots (fig3, fig5, fig13_hi with and without hydrodynamics, the rest without).

    python demos/figures.py fig3|fig5|fig6|fig9|fig10|fig11|fig13|fig13_hi|fig14|fig18|fig19|eps0|mono_small|all [--quick] [--realizations N] [--max-sigma S]
                            [--min-concentration C] [--max-concentration C]
                            [--workers N] [--scheduler tcp://host:8786] [--out demos/results]

fig3   the entrance transient: the sphere's mean speed over the first 16 L at nL^3 = 1.2, with and
       without hydrodynamics (6 x 6 x 24); paper: e-folding distance 3.8 L without, a dip and a rise with.
fig5   with hydrodynamics: C_d - 1 (Fig. 5) and contacting fibres (Fig. 7) against nL^3 = 0.25-1 at
       sigma = 0.5 and 1.0 (6 x 6 x 64), with and without hydrodynamics, and vertical fibres (Fig. 8);
       paper: 0.044 nL^3, 0.5 nL^3 contacting, 0.013 nL^3 vertical.
fig6   C_d - 1 against nL^3 up to 12 (sigma = 0.5, r = 20, 8 x 8 column, 64 L high for
       nL^3 <= 1, else 32 L); paper: 0.072 nL^3 and the departure from linear near nL^3 = 2.
fig9   C_d - 1 against sigma/L from 0.1 to 10 at nL^3 = 0.6; eq. (4.6) small-sphere asymptote,
       the large-sphere value 0.013 nL^3, the paper's peak between 1 and 2 L.
fig10  the same at nL^3 = 11.4.
fig11  C_d - 1 against sigma/L at nL^3 = 0.6 for r = 20, 50, 500 (paper: the r = 500 / r = 20
       ratio is 0.37-0.48, against the mobility ratio log(40)/log(1000) = 0.53).
fig14  C_d against nL^3 from 0.25 to 120 with chi = 0 and chi = 0.4 (Coulomb friction, section 6;
       sigma = 0.5, r = 20, 8 x 8 x 64 for nL^3 <= 1, else 8 x 8 x 32); paper: dilute slopes 0.073
       (chi = 0) and 0.077 (chi = 0.4), and friction raises C_d by about 4/3 at nL^3 = 120.
fig18  monolayer (section 7): C_d against nL^2 = 1-6 at sigma = 0.4 (8 x 32 plane, lubrication eps_0 = 2);
       paper: C_d = 1 + 0.25 nL^2, standard errors.
fig19  monolayer: C_d against sigma = 0.2-0.8 at nL^2 = 2; paper: independent of sigma.
eps0   monolayer: C_d at lubrication eps_0 = 1 and 10 on the seeds of Fig. 19's sigma = 0.4 point
       (eps_0 = 2; a paired sweep), the paired changes of C_d - 1; paper: 5 % for a tenfold change.
mono_small  the monolayer's small-sphere limit (7.5), C_d - 1 = (nL^2/pi) log(L/sigma) + O(1), r = 100:
       free fibres at sigma = 0.02-0.2 and nL^2 = 0.5, and 0.05-0.2 at 0.25 (with the
       single-encounter dilute limit and theory.monolayer_free_drag), pinned at 0.05-0.2 (nL^2 = 0.5).
fig13_hi  the same with and without hydrodynamics at nL^3 = 0.5 and 1 (6 x 6 x 32).
fig13  D_h and D_v of a sigma = 0.2 sphere against nL^3 (scaled by U_s sigma), against
       tfibre.theory.small_sphere_diffusivities (fixed fibres) and the paper's lines (which
       include hydrodynamics: D_v = 0.01 nL^3 U_s sigma, D_h = 0.002 nL^3 U_s sigma).

Every realization runs through tfibre.sweep: the script writes one sweep file per column
geometry under demos/sweeps/figures/ (outputs in demos/runs/figures/, not committed), so a
run is resumable (run the same command again) and can go to a Dask cluster with --scheduler
(each file can also be run alone with `tfibre sweep FILE`). --quick runs a subset of the
points and only the first few realizations of each; a later full run reuses them.
`fig18` and `fig19` with `--from-tables T1,T2,... --name NAME` draw the figure from committed
partial tables instead (demos/results/T.csv; a point in two is the later's), running nothing.
Columns: width = depth = max(8, 3 sigma + 4), height = max(64 if nL^3 <= 1 else 32, 20 + 3 sigma)
(the window [10 L, height - 5 L] is then at least 17 L and 3 sigma long), start height
max(1, sigma/2 + 1); numerics.max_step = min(0.025, sigma/20): a small sphere's C_d converges
only at first order in the step (demos/results/theory_check.md), and the paper's 0.025 is
half a radius at sigma = 0.1.

Outputs (--out, default demos/results): FIG.md, FIG.csv, FIG.png, or FIG-quick.* for --quick.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import sys
from dataclasses import dataclass, field
from multiprocessing import Pool

import numpy as np

import single_encounter
from sweeplib import (HERE, fmt, ledger_total, load_groups, pyplot, read_points, read_results, restrict, run_groups,
                      stable_seed, sweep_text, write_csv, write_if_changed)
from tfibre import theory

SWEEP_DIR = os.path.join(HERE, "sweeps", "figures")
RUN_DIR = os.path.join(HERE, "runs", "figures")    # relative to SWEEP_DIR in the files: ../../runs/figures

PAPER_SLOPE_FIG6 = 0.072          # C_d - 1 = 0.072 nL^3, dilute, no hydrodynamics (Figs. 5-6)
PAPER_NONLINEAR_FIG6 = 2.0        # departure from linear near nL^3 = 2 (Fig. 6)
LARGE_SPHERE_SLOPE = 0.013        # C_d - 1 = 0.013 nL^3, sigma -> infinity (Rosenberg et al.; Figs. 9-10)
PAPER_PEAK = (1.0, 2.0)           # the paper's drag peak, sigma/L between 1 and 2 (Fig. 9)
PAPER_RATIO_500 = (0.37, 0.48)    # (C_d - 1)_{r=500} / (C_d - 1)_{r=20} (Fig. 11)
PAPER_DV, PAPER_DH = 0.01, 0.002  # D / (U_s sigma) per nL^3, with hydrodynamics (Fig. 13)
PAPER_FIG14 = {0.0: 0.073, 0.4: 0.077}   # dilute C_d - 1 per nL^3 without and with friction (section 6)
PAPER_FIG14_RATIO = 4.0 / 3.0     # C_d with friction over without, nL^3 = 120 (section 6)
FIG14_FRICTION = 0.4              # the paper's chi_s = chi_d
PAPER_FIG5, PAPER_FIG7 = 0.044, 0.5   # with hydrodynamics: C_d - 1 and contacting fibres per nL^3 (Figs. 5, 7)
PAPER_FIG8 = 0.013                # with hydrodynamics, vertically aligned fibres: C_d - 1 per nL^3 (Fig. 8)
FIG5_REFRESH = 0.03               # numerics.hydro_refresh of the hydrodynamic runs (benchmarks/hydro-knobs.md)
FIG5_BANDS = 3                    # numerics.hydro_refresh_bands of Figs. 5, 7, 8 (C_d moved <= 1.1e-6; README, Performance)

SIGMAS = [0.1, 0.2, 0.3, 0.5, 0.7, 1.0, 1.5, 2.0, 3.0, 5.0, 7.0, 10.0]


def width(sigma: float) -> float:
    return float(max(8.0, 3.0 * sigma + 4.0))


def height(sigma: float, concentration: float) -> float:
    return float(max(64.0 if concentration <= 1.0 else 32.0, 20.0 + 3.0 * sigma))


def max_step(sigma: float) -> float:
    return float(min(0.025, sigma / 20.0))


@dataclass
class Group:
    """One sweep file: a column geometry and a grid over keys that keep it."""

    name: str
    fixed: dict
    grid: dict
    realizations: int
    comment: str = ""
    paired: bool = False          # every point's realization r has the same seed (sweep.paired)
    seed_of: str = ""             # take the base seed of the group of this name (default: its own)

    @property
    def path(self) -> str:
        return os.path.join(SWEEP_DIR, self.name + ".toml")

    def write(self) -> str:
        text = sweep_text(base="default", realizations=self.realizations, seed=stable_seed(self.seed_of or self.name),
                          paired=self.paired, output=f"../../runs/figures/{self.name}", fixed=self.fixed, grid=self.grid,
                          comment=self.comment + "\nWritten by demos/figures.py; run alone with "
                          f"`tfibre sweep demos/sweeps/figures/{self.name}.toml`.")
        write_if_changed(self.path, text)
        return self.path


@dataclass
class Use:
    """What a figure takes from a group: the points ``keep`` (quick and full) and how many realizations."""

    group: Group
    keep_full: object = None          # callable(values dict) -> bool, None = every point
    keep_quick: object = None         # None = not run in quick mode
    quick_realizations: int = 3


def scene_keys(sigma: float, concentration: float | None, aspect_ratio: float | None = 20.0, **extra) -> dict:
    keys = {"scene.name": "figure", "fibres.orientation": "isotropic", "fibres.pinned": False,
            "physics.hydrodynamics": False, "sphere.diameter": float(sigma),
            "sphere.start_height": float(max(1.0, sigma / 2 + 1.0)),
            "numerics.max_step": max_step(sigma)}
    if aspect_ratio is not None:
        keys["fibres.aspect_ratio"] = float(aspect_ratio)
    if concentration is not None and sigma > (1.0 if concentration > 1.0 else 5.0):
        # the large spheres of Figs. 9-11 not run before the key existed (the points run earlier
        # keep their scenes and results): grazing fibres no longer cut their steps short
        keys["numerics.touch_curvature"] = True
    if concentration is not None:
        keys["fibres.concentration"] = float(concentration)
        keys["column.height"] = height(sigma, concentration)
    keys["column.width"] = keys["column.depth"] = width(sigma)
    keys.update(extra)
    return keys


def full_realizations(sigma: float) -> int:
    return 25 if sigma <= 2.0 else 10      # the paper averages 25 or 10 realizations


# ---------------------------------------------------------------- figure definitions

def fig6_uses() -> list:
    quick = {0.5, 1.0, 2.0, 4.0, 8.0, 12.0}
    low = Group("fig6-h64", scene_keys(0.5, None, **{"column.width": 8.0, "column.depth": 8.0,
                                                       "column.height": 64.0}),
                {"fibres.concentration": [0.25, 0.5, 0.75, 1.0]}, 25,
                "Fig. 6, nL^3 <= 1: sigma = 0.5, r = 20, 8 x 8 x 64, no hydrodynamics.")
    high = Group("fig6-h32", scene_keys(0.5, None, **{"column.width": 8.0, "column.depth": 8.0,
                                                        "column.height": 32.0}),
                 {"fibres.concentration": [1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 12.0]}, 25,
                 "Fig. 6, nL^3 > 1: sigma = 0.5, r = 20, 8 x 8 x 32, no hydrodynamics.")
    pick = lambda v: v["fibres.concentration"] in quick
    return [Use(low, None, pick, 4), Use(high, None, pick, 4)]


def sigma_group(concentration: float, sigma: float, aspect_ratios=(20.0,)) -> Group:
    tag = f"n{concentration:g}-s{sigma:g}"
    grid = {"fibres.aspect_ratio": list(aspect_ratios)} if len(aspect_ratios) > 1 else {}
    keys = scene_keys(sigma, concentration, None if len(aspect_ratios) > 1 else aspect_ratios[0])
    # the last 5 L below the C_d window change neither C_d nor the contact average (the tables'
    # columns), and the realizations already stored, run to the bottom, still count
    keys["numerics.stop_after_window"] = True
    return Group(f"drag-{tag}", keys, grid, full_realizations(sigma),
                 f"C_d against sigma (Figs. 9-11): nL^3 = {concentration:g}, sigma = {sigma:g}, "
                 f"{width(sigma):g} x {width(sigma):g} x {height(sigma, concentration):g}, no hydrodynamics.")


RATIOS = (20.0, 50.0, 500.0)


def fig9_uses() -> list:
    quick = {0.1, 0.2, 0.5, 1.0, 2.0}
    r20 = lambda v: v["fibres.aspect_ratio"] == 20.0
    # shared with fig11: the nL^3 = 0.6 groups hold r = 20, 50 and 500
    return [Use(sigma_group(0.6, s, RATIOS), r20, r20 if s in quick else None, 4) for s in SIGMAS]


def fig10_uses() -> list:
    quick = {0.1, 0.2, 0.5, 1.0}
    return [Use(sigma_group(11.4, s), None, (lambda v: True) if s in quick else None, 3) for s in SIGMAS]


def fig11_uses() -> list:
    quick = {0.5, 1.0, 2.0}
    every = lambda v: True
    return [Use(sigma_group(0.6, s, RATIOS), None, every if s in quick else None, 3) for s in SIGMAS]


def fig13_uses() -> list:
    group = Group("fig13-s0.2", scene_keys(0.2, None, **{"column.width": 8.0, "column.depth": 8.0,
                                                           "column.height": 64.0}),
                  {"fibres.concentration": [0.5, 1.0, 2.0, 3.0, 5.0, 8.0, 12.0]}, 25,
                  "Fig. 13: sigma = 0.2, r = 20, 8 x 8 x 64, no hydrodynamics; D_h, D_v.")
    quick = {0.5, 1.0, 2.0, 5.0}
    return [Use(group, None, lambda v: v["fibres.concentration"] in quick, 8)]


FIG13_HI_COLUMN = (6.0, 32.0)     # [L] Fig. 13 with hydrodynamics: 6 x 6 cross-section (Fig. 5's), 32 L high


def fig13_hi_uses() -> list:
    """Fig. 13 with hydrodynamics: D_h, D_v of a sigma = 0.2 sphere at nL^3 = 0.5 and 1, with and
    without hydrodynamics in the same 6 x 6 x 32 column (the 8 x 8 x 64 column of the
    contact-only Fig. 13 has 4,096 fibres at nL^3 = 1 and 6,400 steps of 0.01: about an hour
    per hydrodynamic realization here)."""
    keys = scene_keys(0.2, None, **{"column.width": FIG13_HI_COLUMN[0], "column.depth": FIG13_HI_COLUMN[0],
                                    "column.height": FIG13_HI_COLUMN[1], "numerics.hydro_refresh": FIG5_REFRESH})
    del keys["physics.hydrodynamics"]
    group = Group("fig13-hi-s0.2", keys, {"fibres.concentration": [0.5, 1.0], "physics.hydrodynamics": [False, True]},
                  25, f"Fig. 13 with hydrodynamics: sigma = 0.2, r = 20, 6 x 6 x {FIG13_HI_COLUMN[1]:g}, "
                  f"numerics.hydro_refresh = {FIG5_REFRESH:g}; D_h, D_v.")
    return [Use(group, None, lambda v: v["fibres.concentration"] == 1.0, 4)]


def fig13_hi(args, run, rows):
    """D_h and D_v scaled by U_s sigma with and without hydrodynamics, against the paper's lines."""
    plt = pyplot()
    d = []
    for r in rows:
        p = r["point"]
        sigma, n = value(r, "sphere.diameter"), value(r, "fibres.concentration")
        scale = sigma / p["drag_coefficient"] if math.isfinite(p["drag_coefficient"]) else math.nan
        d.append({"n": n, "hi": bool(value(r, "physics.hydrodynamics")), "scale": scale,
                  "cd1": (p["drag_coefficient"] - 1.0, p["drag_coefficient_ci90"]),
                  "dh": (p["D_h"] / scale, p["D_h_ci90"] / scale), "dv": (p["D_v"] / scale, p["D_v_ci90"] / scale),
                  "asked": int(p["realizations"]), "completed": int(p["completed"]),
                  "wall": float(np.mean(r["walls"])) if r["walls"] else math.nan})
    d.sort(key=lambda x: (x["hi"], x["n"]))
    md = header("Fig. 13 with hydrodynamics: diffusivities of a sigma = 0.2 sphere (r = 20, 6 x 6 x 32)", args, run,
                rows, cost_estimate(run.every, rows, lambda sc: sc["fibres"]["concentration"]), "fig13_hi",
                f"Hydrodynamic runs with numerics.hydro_refresh = {FIG5_REFRESH:g}. D_h, D_v from the spread of the "
                "sphere's displacements over the C_d window (10-27 L), scaled by U_s sigma (U_s = U0 / C_d), 90 % "
                "jackknife intervals over realizations.")
    md += ["| hydrodynamics | nL^3 | completed/total | C_d - 1 | D_h/(U_s sigma) | paper D_h (HI) | D_v/(U_s sigma) "
           "| paper D_v (HI) | wall s / realization |", "|---|---|---|---|---|---|---|---|---|"]
    for x in d:
        md.append(f"| {'yes' if x['hi'] else 'no'} | {x['n']:g} | {x['completed']}/{x['asked']} | {fmt(*x['cd1'], 3)} "
                  f"| {fmt(*x['dh'], 3)} | {PAPER_DH * x['n']:.3g} | {fmt(*x['dv'], 3)} | {PAPER_DV * x['n']:.3g} | "
                  f"{x['wall']:.0f} |")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for hi, marker in ((False, "o"), (True, "s")):
        mine = [x for x in d if x["hi"] == hi]
        if not mine:
            continue
        n = np.array([x["n"] for x in mine]) * (1.03 if hi else 1.0)
        tag = "with HI" if hi else "no HI"
        ax.errorbar(n, [x["dv"][0] for x in mine], yerr=[np.nan_to_num(x["dv"][1]) for x in mine], fmt=marker,
                    color="tab:red", mfc="none" if not hi else "tab:red", capsize=2, label=f"D$_v$ tfibre, {tag}")
        ax.errorbar(n, [x["dh"][0] for x in mine], yerr=[np.nan_to_num(x["dh"][1]) for x in mine], fmt=marker,
                    color="tab:blue", mfc="none" if not hi else "tab:blue", capsize=2, label=f"D$_h$ tfibre, {tag}")
    grid = np.linspace(0.0, 1.2, 20)
    ax.plot(grid, PAPER_DV * grid, ":", color="tab:red", label=f"paper (HI): D$_v$ = {PAPER_DV} nL$^3$ U$_s$σ")
    ax.plot(grid, PAPER_DH * grid, ":", color="tab:blue", label=f"paper (HI): D$_h$ = {PAPER_DH} nL$^3$ U$_s$σ")
    ax.set_xlabel("nL$^3$")
    ax.set_ylabel("D / (U$_s$ σ)")
    ax.set_title("Fig. 13 with hydrodynamics: σ = 0.2 L, r = 20, 6 x 6 x 32" + suffix(args, rows), fontsize=10)
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    csv_rows = [[int(x["hi"]), x["n"], x["asked"], x["completed"], *x["cd1"], *x["dh"], *x["dv"], x["wall"]] for x in d]
    return md, ["hydrodynamics", "nL3", "realizations", "completed", "cd_minus_1", "cd_minus_1_ci90", "D_h_scaled",
                "D_h_scaled_ci90", "D_v_scaled", "D_v_scaled_ci90", "wall_seconds_per_realization"], csv_rows, fig


def fig14_uses() -> list:
    keys = lambda h: scene_keys(0.5, None, **{"column.width": 8.0, "column.depth": 8.0, "column.height": h})
    chi = [0.0, FIG14_FRICTION]
    low = Group("fig14-h64", keys(64.0), {"fibres.concentration": [0.25, 0.5, 1.0], "physics.friction": chi}, 25,
                "Fig. 14, nL^3 <= 1: sigma = 0.5, r = 20, 8 x 8 x 64, no hydrodynamics, chi = 0 and 0.4.")
    high = Group("fig14-h32", keys(32.0), {"fibres.concentration": [2.0, 4.0, 8.0, 12.0, 24.0, 48.0, 120.0],
                                           "physics.friction": chi}, 10,
                 "Fig. 14, nL^3 > 1: sigma = 0.5, r = 20, 8 x 8 x 32, no hydrodynamics, chi = 0 and 0.4.")
    # which contacts' friction raises the dilute drag: chi at fibre-fibre and at sphere-fibre contacts apart
    split = Group("fig14-split", {**keys(64.0), "fibres.concentration": 1.0},
                  {"physics.friction": chi, "physics.sphere_friction": chi}, 25,
                  "Fig. 14, which contacts: nL^3 = 1, 8 x 8 x 64, chi at fibre-fibre and sphere-fibre contacts apart.")
    quick = {0.25, 0.5, 1.0, 2.0, 4.0, 12.0}
    pick = lambda v: v["fibres.concentration"] in quick
    return [Use(low, None, pick, 8), Use(high, None, pick, 4), Use(split, None, lambda v: True, 8)]


FIG3_COLUMN = (6.0, 24.0)         # [L] width (= depth) and height of Fig. 3's column: the first 16 L of the fall
PAPER_FIG3 = 3.8                  # entrance length without hydrodynamics at nL^3 = 1.2 [L] (Fig. 3)


def fig3_uses() -> list:
    """Fig. 3: the sphere's mean speed over the first 16 L of its fall at nL^3 = 1.2, with and
    without hydrodynamics (sigma = 0.5, r = 20, the Fig. 5 column's 6 x 6 cross-section, 24 L
    high: only the first 16 L are plotted, so the 64 L column's other 40 L would only cost time
    in the hydrodynamic runs)."""
    keys = scene_keys(0.5, 1.2, **{"column.width": FIG3_COLUMN[0], "column.depth": FIG3_COLUMN[0],
                                   "column.height": FIG3_COLUMN[1], "numerics.hydro_refresh": FIG5_REFRESH})
    del keys["physics.hydrodynamics"]                          # a grid key here
    group = Group("fig3", keys, {"physics.hydrodynamics": [False, True]}, 25,
                  f"Fig. 3: the entrance transient, nL^3 = 1.2, sigma = 0.5, r = 20, 6 x 6 x {FIG3_COLUMN[1]:g}, "
                  f"with and without hydrodynamics (numerics.hydro_refresh = {FIG5_REFRESH:g}).")
    return [Use(group, None, lambda v: True, 8)]


def fig3(args, run, rows):
    """Mean speed against depth over the first 16 L, with the entrance-length fit (Fig. 3)."""
    from tfibre.observables import ENTRANCE_FIT_DEPTH, entrance_speed

    plt = pyplot()
    (sweep,) = run.sweeps
    profiles = {}
    with open(os.path.join(sweep.output, "profiles.csv"), newline="", encoding="utf-8") as stream:
        for line in csv.DictReader(stream):
            key = line["physics.hydrodynamics"] in ("True", "true", "1")
            profiles.setdefault(key, []).append([float(line[k]) if line[k] else math.nan
                                                 for k in ("depth", "mean_speed", "mean_speed_ci90")])
    fig, ax = plt.subplots(figsize=(7, 4.5))
    md = header("Fig. 3: the sphere's mean speed over the first 16 L (nL^3 = 1.2, sigma = 0.5, r = 20)", args, run,
                rows, cost_estimate(run.every, rows, lambda sc: sc["fibres"]["concentration"]), "fig3",
                f"Column 6 x 6 x {FIG3_COLUMN[1]:g} (the paper's cross-section; only the first 16 L are used). "
                f"Hydrodynamic runs with numerics.hydro_refresh = {FIG5_REFRESH:g}. Mean speed per 0.5 L depth bin "
                "over the completed realizations (90 % Student-t intervals); entrance length l from the fit "
                f"U = U_inf + (1 - U_inf) exp(-z/l) over z <= {ENTRANCE_FIT_DEPTH:g} L, its 90 % interval by "
                "the jackknife over realizations.")
    md += ["| hydrodynamics | completed/total | entrance length l [L] | U_inf [U0] | speed at 2 L | at 6 L | at 10 L "
           "| at 15.75 L | minimum speed (depth) | C_d (window 10-19 L) | wall s / realization |",
           "|---|---|---|---|---|---|---|---|---|---|---|"]
    csv_rows = []
    for r in sorted(rows, key=lambda r: bool(value(r, "physics.hydrodynamics"))):
        hi = bool(value(r, "physics.hydrodynamics"))
        p = r["point"]
        table = np.array(sorted(profiles.get(hi, [])))
        table = table[table[:, 0] <= ENTRANCE_FIT_DEPTH] if len(table) else np.zeros((0, 3))
        at = lambda z: fmt(*table[np.argmin(np.abs(table[:, 0] - z)), 1:], 3) if len(table) else "-"
        low = int(np.nanargmin(table[:, 1])) if len(table) else None
        label = "with hydrodynamics" if hi else "without hydrodynamics"
        if len(table):
            ax.errorbar(table[:, 0], table[:, 1], yerr=table[:, 2], fmt="+" if hi else "D", ms=4, capsize=2,
                        color="tab:red" if hi else "tab:blue", label=f"tfibre, {label} (90 % CI)")
        if math.isfinite(p["entrance_length"]):
            z = np.linspace(0.0, ENTRANCE_FIT_DEPTH, 100)
            ax.plot(z, entrance_speed(z, p["entrance_speed_far"], p["entrance_length"]), "-", lw=0.8,
                    color="tab:red" if hi else "tab:blue", label=f"fit, l = {p['entrance_length']:.2f} L")
        minimum = f"{table[low, 1]:.3f} ({table[low, 0]:g} L)" if low is not None else "-"
        wall = np.mean(r["walls"]) if r["walls"] else math.nan
        md.append(f"| {'yes' if hi else 'no'} | {int(p['completed'])}/{int(p['realizations'])} | "
                  f"{fmt(p['entrance_length'], p['entrance_length_ci90'], 3)} | {p['entrance_speed_far']:.3f} | "
                  f"{at(2.0)} | {at(6.0)} | {at(10.0)} | {at(15.75)} | {minimum} | "
                  f"{fmt(p['drag_coefficient'], p['drag_coefficient_ci90'], 4)} | {wall:.0f} |")
        csv_rows += [[int(hi), *row] for row in table]
    paper_z = np.linspace(0.0, ENTRANCE_FIT_DEPTH, 100)
    paper_far = 1.0 / (1.0 + PAPER_SLOPE_FIG6 * 1.2)
    ax.plot(paper_z, entrance_speed(paper_z, paper_far, PAPER_FIG3), "--", color="0.4", lw=0.8,
            label=f"paper, no HI: e-folding {PAPER_FIG3} L to 1/C$_d$ = {paper_far:.3f}")
    md += ["", f"Paper (Fig. 3, 25 realizations): without hydrodynamics an exponential decay from U0 with an "
           f"e-folding distance of {PAPER_FIG3} L (drawn in the plot as a decay to the paper's own steady speed "
           f"1/C_d = 1/(1 + {PAPER_SLOPE_FIG6} x 1.2) = {paper_far:.3f}); with them the speed first decreases, then "
           "rises again as the sphere's disturbance clears fibres from below it."]
    ax.set_xlabel("depth below the column top z / L")
    ax.set_ylabel("mean speed U / U$_0$")
    ax.set_xlim(0.0, ENTRANCE_FIT_DEPTH)
    ax.set_ylim(0.85, 1.02)
    ax.set_title("Fig. 3: nL$^3$ = 1.2, σ = 0.5 L, r = 20" + suffix(args, rows), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    return md, ["hydrodynamics", "depth", "mean_speed", "mean_speed_ci90"], csv_rows, fig


def fig5_uses() -> list:
    """Figs. 5, 7 and 8 with hydrodynamics (6 x 6 x 64, the paper's column), against the same
    without; sigma = 1.0 L too (the hypothesis that the paper's contact geometry took sigma as
    the sphere's radius)."""
    def keys(sigma, orientation="isotropic"):
        fixed = scene_keys(sigma, None, **{"column.width": 6.0, "column.depth": 6.0, "column.height": 64.0,
                                           "fibres.orientation": orientation,
                                           "numerics.hydro_refresh": FIG5_REFRESH,
                                           "numerics.hydro_refresh_bands": FIG5_BANDS})
        del fixed["physics.hydrodynamics"]                     # a grid key here
        return fixed
    grid = {"fibres.concentration": [0.25, 0.5, 1.0], "physics.hydrodynamics": [False, True]}
    groups = [Group(f"fig5-s{sigma:g}", keys(sigma), grid, 25,
                    f"Figs. 5, 7: sigma = {sigma:g}, r = 20, 6 x 6 x 64, with and without hydrodynamics "
                    f"(numerics.hydro_refresh = {FIG5_REFRESH:g}, {FIG5_BANDS} distance bands).") for sigma in (0.5, 1.0)]
    groups.append(Group("fig8-vertical", keys(0.5, "vertical"), grid, 25,
                        "Fig. 8: vertically aligned fibres, sigma = 0.5, r = 20, 6 x 6 x 64, with and without "
                        "hydrodynamics."))
    quick = lambda v: True
    dense = lambda v: v["fibres.concentration"] == 1.0
    return [Use(groups[0], None, quick, 3), Use(groups[1], None, dense, 1), Use(groups[2], None, dense, 1)]


PAPER_FIG18 = 0.25                # monolayer: C_d = 1 + 0.25 nL^2 (Fig. 18, sigma = 0.4)
MONOLAYER_COLUMN = (8.0, 32.0)    # [L] width x height of the monolayer figures' plane (README, "Monolayer")


def monolayer_keys(sigma: float, **extra) -> dict:
    """The monolayer figures' scene: the plane MONOLAYER_COLUMN, lubrication at its default, r = 20."""
    keys = scene_keys(sigma, None, **{"scene.kind": "monolayer", "column.width": MONOLAYER_COLUMN[0],
                                      "column.height": MONOLAYER_COLUMN[1]})
    keys.update(extra)
    return keys


def fig18_uses() -> list:
    group = Group("fig18-s0.4", monolayer_keys(0.4), {"fibres.concentration": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]}, 10,
                  "Fig. 18: monolayer, sigma = 0.4, r = 20, 8 x 32 plane, lubrication eps_0 = 2 (auto).")
    quick = {1.0, 2.0, 4.0, 6.0}
    return [Use(group, None, lambda v: v["fibres.concentration"] in quick, 2)]


def fig19_uses() -> list:
    quick = {0.2, 0.4, 0.8}
    groups = [Group(f"fig19-n2-s{sigma:g}", monolayer_keys(sigma, **{"fibres.concentration": 2.0}), {}, 10,
                    f"Fig. 19: monolayer, nL^2 = 2, sigma = {sigma:g}, r = 20, 8 x 32 plane, lubrication eps_0 = 2 (auto).")
              for sigma in (0.2, 0.3, 0.4, 0.5, 0.6, 0.8)]
    every = lambda v: True
    wide = [Group(f"fig19-n2-s{sigma:g}-w12", monolayer_keys(sigma, **{"fibres.concentration": 2.0,
                                                                       "column.width": 12.0}), {},
                  10, f"Fig. 19's sigma = {sigma:g} point on a 12 L wide plane (the figure's: 8 L): does the width "
                  f"change C_d? (run alone: --groups fig19-n2-s{sigma:g}-w12 --name fig19-s{sigma:g}-w12)")
            for sigma in (0.6, 0.8)]
    # sigma = 0.8 again on both planes with seeds of their own (the width question's 1.9 s.e. hint)
    more = [Group(f"fig19-n2-s0.8{plane}-more", monolayer_keys(0.8, **{"fibres.concentration": 2.0,
                                                                      "column.width": width}), {},
                  10, f"Fig. 19's sigma = 0.8 point on a {width:g} L plane, ten more realizations with seeds of their "
                  f"own (run alone: --groups fig19-n2-s0.8{plane}-more --name fig19-s0.8{plane}-more)")
            for plane, width in (("", 8.0), ("-w12", 12.0))]
    return [*(Use(group, None, every if float(group.fixed["sphere.diameter"]) in quick else None, 2)
              for group in groups), *(Use(group, None, None, 2) for group in wide + more)]


def eps0_uses() -> list:
    """eps_0 of the lubrication (section 7.1) at 1 and 10 on the realizations of Fig. 19's
    sigma = 0.4 point (eps_0 = 2): the same seeds, so the same initial configurations."""
    (fig19,) = [use.group for use in fig19_uses() if use.group.name == "fig19-n2-s0.4"]
    group = Group("eps0-n2-s0.4", dict(fig19.fixed), {"physics.lubrication_gap": [1.0, 10.0]}, fig19.realizations,
                  "eps_0 sensitivity (section 7.1): Fig. 19's sigma = 0.4, nL^2 = 2 scene at eps_0 = 1 and 10, "
                  "on the seeds of fig19-n2-s0.4 (eps_0 = 2).", paired=True, seed_of=fig19.name)
    return [Use(fig19, None, lambda v: True, 3), Use(group, None, lambda v: True, 3)]


MONO_SMALL_FREE = (0.02, 0.05, 0.1, 0.2)          # sigma/L of the free-fibre points
MONO_SMALL_PINNED = (0.05, 0.1, 0.2)              # and of the pinned ones (they stall: (7.4) diverges)
MONO_SMALL_DILUTER = (0.05, 0.1, 0.2)             # free again at half the concentration (second order in n)
MONO_SMALL_CONCENTRATION, MONO_SMALL_ASPECT_RATIO = 0.5, 100.0


def mono_small_uses() -> list:
    """The small-sphere limit (7.4)-(7.5) in a dilute monolayer: free fibres (40 realizations a point) and
    pinned ones (10: most stall on a nearly horizontal fibre)."""
    def keys(sigma, pinned, concentration=MONO_SMALL_CONCENTRATION):
        return monolayer_keys(sigma, **{"fibres.concentration": concentration,
                                        "fibres.aspect_ratio": MONO_SMALL_ASPECT_RATIO, "fibres.pinned": pinned})
    groups = [Group(f"mono-small-free-s{sigma:g}", keys(sigma, False), {}, 40,
                    f"(7.5): monolayer, nL^2 = 0.5, sigma = {sigma:g}, r = 100, 8 x 32 plane, free fibres.")
              for sigma in MONO_SMALL_FREE]
    groups += [Group(f"mono-small-pinned-s{sigma:g}", keys(sigma, True), {}, 10,
                     f"(7.4): monolayer, nL^2 = 0.5, sigma = {sigma:g}, r = 100, 8 x 32 plane, pinned fibres.")
               for sigma in MONO_SMALL_PINNED]
    groups += [Group(f"mono-small-n0.25-free-s{sigma:g}", keys(sigma, False, 0.5 * MONO_SMALL_CONCENTRATION), {}, 40,
                     f"(7.5): monolayer, nL^2 = 0.25, sigma = {sigma:g}, r = 100, 8 x 32 plane, free fibres.")
               for sigma in MONO_SMALL_DILUTER]
    return [Use(group, None, lambda v: True, 4) for group in groups]


# ---------------------------------------------------------------- running and collecting

@dataclass
class Run:
    every: list                                     # every use of the figure (for the full-run estimate)
    uses: list
    sweeps: list = field(default_factory=list)      # restricted Sweeps, one per use
    kept: list = field(default_factory=list)        # point indices per use
    skipped: list = field(default_factory=list)     # sphere diameters left out by --max-sigma
    skipped_concentrations: list = field(default_factory=list)   # left out by --max-concentration
    wall: float = 0.0


def prepare(uses: list, quick: bool, realizations: int | None, max_sigma: float | None = None,
            max_concentration: float | None = None, min_concentration: float | None = None,
            first_realization: int = 0) -> Run:
    run = Run(list(uses), [])
    low = -math.inf if min_concentration is None else min_concentration
    high = math.inf if max_concentration is None else max_concentration
    for use in uses:
        use.group.write()      # every sweep file of the figure, so each can be run alone
    for use in uses:
        keep = use.keep_quick if quick else (use.keep_full or (lambda v: True))
        if keep is None:
            continue
        if max_concentration is not None or min_concentration is not None:
            outside = [c for c in use.group.grid.get("fibres.concentration", []) if not low <= c <= high]
            run.skipped_concentrations += outside
            keep = (lambda k: lambda v: k(v) and low <= v.get("fibres.concentration", 0.0) <= high)(keep)
        if max_sigma is not None and use.group.fixed["sphere.diameter"] > max_sigma:
            run.skipped.append(use.group.fixed["sphere.diameter"])
            continue
        (sweep,) = load_groups([use.group.path])
        count = realizations or (use.quick_realizations if quick else None)
        restricted, points = restrict(sweep, count, keep, first_realization)
        run.uses.append(use)
        run.sweeps.append(restricted)
        run.kept.append(points)
    return run


def collect(run: Run) -> list:
    """One dict per kept point: grid values, scene, points.csv row, per-realization wall times."""
    rows = []
    for use, sweep, points in zip(run.uses, run.sweeps, run.kept):
        results = read_results(sweep, points)
        for point in read_points(sweep, points):
            index = int(point["point"])
            job = next(j for j in sweep.jobs if j.point == index)
            mine = [r for r in results if int(r["point"]) == index]
            rows.append({"group": use.group.name, "scene": job.scene, "point": point,
                         "walls": [r["wall_seconds"] for r in mine], "results": mine,
                         "full_realizations": use.group.realizations})
    return rows


def value(row, key):
    section, name = key.split(".")
    return row["scene"][section][name]


def cost_estimate(uses: list, rows: list, axis) -> tuple[float, bool]:
    """Rough core-seconds of the full figure: each full point costs the mean wall time per
    realization of the measured point nearest in log(axis) (same group kind); True when some
    points lie outside the measured range (then the estimate is a lower bound)."""
    hydrodynamic = lambda scene: bool(scene["physics"]["hydrodynamics"])
    measured = [(axis(r["scene"]), np.mean(r["walls"]), hydrodynamic(r["scene"])) for r in rows if r["walls"]]
    if not measured:
        return math.nan, True
    total, outside = 0.0, False
    for use in uses:
        (sweep,) = load_groups([use.group.path])
        keep = use.keep_full or (lambda v: True)
        for index, values in enumerate(sweep.points):
            if not keep(dict(zip(sweep.grid_keys, values))):
                continue
            job = next(j for j in sweep.jobs if j.point == index)
            x = axis(job.scene)
            # the nearest measured point with the same physics (hydrodynamic runs cost 100 times more)
            alike = [m for m in measured if m[2] == hydrodynamic(job.scene)] or measured
            nearest = min(alike, key=lambda m: abs(math.log(m[0]) - math.log(x)))
            outside |= x > 1.01 * max(m[0] for m in alike)
            total += nearest[1] * use.group.realizations
    return total, outside


def ledger_path(output: str) -> str:
    """The wall-time ledger of the outputs named `output` (FIG, FIG-quick or --name)."""
    return os.path.join(RUN_DIR, f"wall_log-{output}.json")


def hours(seconds: float) -> str:
    return f"{seconds / 3600:.1f} core-h" if seconds >= 3600 else f"{seconds / 60:.0f} core-min"


NO_HI_NOTE = ("No hydrodynamic interactions, isotropic free fibres. Means over the completed realizations "
              "with 90 % Student-t intervals (jackknife for the diffusivities).")


def header(title: str, args, run: Run, rows: list, estimate: tuple, name: str, note: str = NO_HI_NOTE) -> list:
    asked = sorted({int(r["point"]["realizations"]) for r in rows})
    done = sum(int(r["point"]["completed"]) for r in rows)
    total = sum(int(r["point"]["realizations"]) for r in rows)
    command = f"python demos/figures.py {name}{' --quick' if args.quick else ''}"
    if args.realizations:
        command += f" --realizations {args.realizations}"
    if getattr(args, "groups", None):
        command += f" --groups {args.groups} --name {args.name}"
    elif getattr(args, "name", None):
        command += f" --name {args.name}"
    lines = [f"# {title}", ""]
    if args.quick:
        lines += [f"**QUICK RUN** (`{command}`): a subset of the points, {'/'.join(map(str, asked))} "
                  f"realization(s) per point ({done} completed of {total}); the intervals are wide and the "
                  "paper's statistics (25 or 10 realizations per point) need the full run.", ""]
    else:
        if run.skipped:
            command += f" --max-sigma {args.max_sigma:g}"
        bounds = "".join(f" --{flag}-concentration {value:g}" for flag, value in
                         (("min", args.min_concentration), ("max", args.max_concentration)) if value is not None)
        if run.skipped_concentrations:
            command += bounds
        lines += [f"Full run (`{command}`): {done} realizations completed of {total}.", ""]
        if run.skipped_concentrations:
            left = ", ".join(f"{c:g}" for c in sorted(set(run.skipped_concentrations)))
            lines += [f"**Not run here:** concentration = {left} ({bounds.strip()}); "
                      "see the README for their cost.", ""]
        if run.skipped:
            left = ", ".join(f"{s:g}" for s in sorted(set(run.skipped)))
            lines += [f"**Not run here:** sigma/L = {left} (--max-sigma {args.max_sigma:g}); these points need the "
                      "cluster (see the estimate below and the README).", ""]
    sim = sum(sum(r["walls"]) for r in rows)
    total, ran, calls = ledger_total(ledger_path(args.output))
    if getattr(args, "tables_only", False):
        wall = (f"Tabulated (`{command} --tables-only`) from the realizations finished so far, run by other "
                f"invocations; {sim:.0f} s of simulation summed over those in the table. ")
    else:
        wall = (f"Wall time here: {total:.0f} s in all over {calls} invocation(s) of this command that ran {ran} "
                f"realization(s) (this invocation: {run.wall:.0f} s), on {args.workers or os.cpu_count()} local "
                f"worker(s) of a shared 2-core machine; {sim:.0f} s of simulation summed over the realizations in "
                f"the table (some may have been run by another figure sharing its sweeps). ")
    lines += [f"{wall}Estimated full run: {hours(estimate[0])}"
              f"{' or more (points beyond the measured ones are costed as the largest measured one; large spheres cost far more)' if estimate[1] else ''}.",
              "", note, ""]
    return lines


def suffix(args, rows) -> str:
    """Title suffix of a quick run: its realization count per point."""
    if not args.quick:
        return ""
    asked = sorted({int(r["point"]["realizations"]) for r in rows})
    return f"\nQUICK RUN: {'/'.join(map(str, asked))} realizations per point"


def save(base: str, md: list, csv_header: list, csv_rows: list, fig) -> None:
    os.makedirs(os.path.dirname(base), exist_ok=True)
    with open(base + ".md", "w", encoding="utf-8") as stream:
        stream.write("\n".join(md) + "\n")
    write_csv(base + ".csv", csv_header, csv_rows)
    fig.savefig(base + ".png", dpi=120)


def drag_rows(rows):
    out = []
    for r in rows:
        p = r["point"]
        out.append({"nL3": value(r, "fibres.concentration"), "sigma": value(r, "sphere.diameter"),
                    "r": value(r, "fibres.aspect_ratio"), "cd1": p["drag_coefficient"] - 1.0,
                    "cd1_ci": p["drag_coefficient_ci90"], "contacting": p["mean_contacting_fibres"],
                    "contacting_ci": p["mean_contacting_fibres_ci90"], "asked": int(p["realizations"]),
                    "completed": int(p["completed"]), "incomplete": int(p["incomplete"]),
                    "missing": int(p["missing"]), "wall": float(np.mean(r["walls"])) if r["walls"] else math.nan,
                    "column": f"{value(r, 'column.width'):g} x {value(r, 'column.depth'):g} x "
                              f"{value(r, 'column.height'):g}",
                    "max_step": value(r, "numerics.max_step"), "row": r})
    return out


DRAG_CSV = ["nL3", "sigma", "aspect_ratio", "column", "max_step", "realizations", "completed", "incomplete",
            "missing", "cd_minus_1", "cd_minus_1_ci90", "mean_contacting_fibres", "mean_contacting_fibres_ci90",
            "wall_seconds_per_realization"]


def drag_csv(d):
    return [d["nL3"], d["sigma"], d["r"], d["column"], d["max_step"], d["asked"], d["completed"], d["incomplete"],
            d["missing"], d["cd1"], d["cd1_ci"], d["contacting"], d["contacting_ci"], d["wall"]]


def sigma_axis(ax) -> None:
    """Log sigma axis from 0.08 to 12 with plain tick labels."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.set_xlim(0.08, 12)
    ax.xaxis.set_major_locator(FixedLocator([0.1, 0.2, 0.5, 1, 2, 5, 10]))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def errorbar(ax, x, y, err, **kw):
    err = np.where(np.isfinite(err), err, 0.0)
    return ax.errorbar(x, y, yerr=err, fmt=kw.pop("fmt", "o"), capsize=3, **kw)


def log_errorbar(ax, x, y, err, **kw):
    """Error bars on a log axis: clip the lower end at a tenth of the value."""
    y, err = np.asarray(y, float), np.where(np.isfinite(err), err, 0.0)
    lower = np.minimum(err, 0.9 * y)
    return ax.errorbar(x, y, yerr=[lower, err], fmt=kw.pop("fmt", "o"), capsize=3, **kw)


# ---------------------------------------------------------------- figures

ENCOUNTER_HITS = 2000


def free_encounters(sigma: float, workers: int | None, aspect_ratio: float = 20.0) -> dict:
    """The dilute limit for free fibres from demos/single_encounter.py (per nL^3, U_s = 1)."""
    with Pool(workers) as pool:
        return single_encounter.statistics(sigma, aspect_ratio, False, ENCOUNTER_HITS, seed=1, pool=pool)


def fig6(args, run, rows):
    plt = pyplot()
    d = sorted(drag_rows(rows), key=lambda x: x["nL3"])
    n = np.array([x["nL3"] for x in d])
    cd1 = np.array([x["cd1"] for x in d])
    ci = np.array([x["cd1_ci"] for x in d])
    dilute = (n <= 1.0) & np.isfinite(cd1)
    slope = float(np.sum(n[dilute] * cd1[dilute]) / np.sum(n[dilute] ** 2)) if dilute.any() else math.nan
    encounter, encounter_half = free_encounters(0.5, args.workers)["drag"]
    fig, ax = plt.subplots(figsize=(7, 5))
    grid = np.linspace(0, 12.5, 100)
    ax.plot(grid, PAPER_SLOPE_FIG6 * grid, ":", color="k", label=f"paper: {PAPER_SLOPE_FIG6} nL$^3$ (dilute, no HI)")
    ax.plot(grid, encounter * grid, "-", color="tab:gray", lw=1,
            label=f"single-encounter quadrature, free fibres: {encounter:.3f} nL$^3$")
    if math.isfinite(slope):
        ax.plot(grid, slope * grid, "--", color="tab:blue", alpha=0.7,
                label=f"fit to nL$^3$ ≤ 1 here: {slope:.3f} nL$^3$")
    ax.axvline(PAPER_NONLINEAR_FIG6, color="tab:red", ls="-.", lw=1,
               label=f"paper: departure from linear near nL$^3$ = {PAPER_NONLINEAR_FIG6:g}")
    errorbar(ax, n, cd1, ci, color="tab:blue", label="tfibre (90 % CI)")
    ax.set_xlim(0, 12.5)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("nL$^3$")
    ax.set_ylabel("C$_d$ − 1")
    ax.set_title("Fig. 6: σ = 0.5 L, r = 20, no hydrodynamics" + suffix(args, rows))
    ax.legend(loc="upper left", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    md = header("Fig. 6: C_d - 1 against nL^3 (sigma = 0.5, r = 20)", args, run, rows,
                cost_estimate(run.every, rows, lambda s: s["fibres"]["concentration"]), "fig6")
    md += ["| nL^3 | column | completed/total | C_d - 1 | (C_d - 1)/nL^3 | paper 0.072 nL^3 | contacting fibres "
           "| wall s / realization |", "|---|---|---|---|---|---|---|---|"]
    for x in d:
        md.append(f"| {x['nL3']:g} | {x['column']} | {x['completed']}/{x['asked']} | {fmt(x['cd1'], x['cd1_ci'], 3)} | "
                  f"{fmt(x['cd1'] / x['nL3'], x['cd1_ci'] / x['nL3'], 3)} | {PAPER_SLOPE_FIG6 * x['nL3']:.3f} | "
                  f"{fmt(x['contacting'], x['contacting_ci'], 3)} | {x['wall']:.1f} |")
    md += ["", f"Least-squares slope through the origin over nL^3 <= 1: {slope:.4f} (paper: {PAPER_SLOPE_FIG6}). "
           f"The dilute limit of the paper's equations for free fibres, integrated one encounter at a time "
           f"(`demos/single_encounter.py`, {ENCOUNTER_HITS} encounters): {fmt(encounter, encounter_half, 2)}."]
    return md, DRAG_CSV, [drag_csv(x) for x in d], fig


def sigma_figure(args, run, rows, concentration, name, number):
    plt = pyplot()
    d = sorted(drag_rows(rows), key=lambda x: x["sigma"])
    s = np.array([x["sigma"] for x in d])
    cd1 = np.array([x["cd1"] for x in d])
    ci = np.array([x["cd1_ci"] for x in d])
    fig, ax = plt.subplots(figsize=(7, 5))
    finite = cd1[np.isfinite(cd1) & (cd1 > 0)]
    low = float(finite.min()) / 4 if finite.size else 1e-3
    high = float(finite.max()) * 4 if finite.size else 1.0
    high = max(high, 3 * LARGE_SPHERE_SLOPE * concentration)
    low = min(low, LARGE_SPHERE_SLOPE * concentration / 3)
    grid = np.geomspace(0.08, 12, 200)
    asym = theory.small_sphere_drag(concentration, grid) - 1.0
    show = asym <= high
    ax.plot(grid[show], asym[show], "--", color="k", label="eq. (4.6): π nL σ²/12 (small sphere, fixed fibres)")
    ax.axhline(LARGE_SPHERE_SLOPE * concentration, color="tab:green", ls=":",
               label=f"large sphere: {LARGE_SPHERE_SLOPE} nL$^3$ = {LARGE_SPHERE_SLOPE * concentration:.3g}")
    ax.axvspan(*PAPER_PEAK, color="tab:orange", alpha=0.15, label="paper: drag peak, σ between 1 and 2 L")
    log_errorbar(ax, s, cd1, ci, color="tab:blue", label="tfibre (90 % CI)")
    sigma_axis(ax)
    ax.set_yscale("log")
    ax.set_ylim(low, high)
    ax.set_xlabel("σ / L")
    ax.set_ylabel("C$_d$ − 1")
    ax.set_title(f"Fig. {number}: nL$^3$ = {concentration:g}, r = 20, no hydrodynamics"
                 + suffix(args, rows))
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    md = header(f"Fig. {number}: C_d - 1 against sigma/L at nL^3 = {concentration:g} (r = 20)", args, run, rows,
                cost_estimate(run.every, rows, lambda sc: sc["sphere"]["diameter"]), name)
    md += ["| sigma/L | column | max_step | completed/total | C_d - 1 | eq. (4.6) | 0.013 nL^3 | contacting fibres "
           "| wall s / realization |", "|---|---|---|---|---|---|---|---|---|"]
    for x in d:
        md.append(f"| {x['sigma']:g} | {x['column']} | {x['max_step']:g} | {x['completed']}/{x['asked']} | "
                  f"{fmt(x['cd1'], x['cd1_ci'], 3)} | {theory.small_sphere_drag(concentration, x['sigma']) - 1:.4g} | "
                  f"{LARGE_SPHERE_SLOPE * concentration:.4g} | {fmt(x['contacting'], x['contacting_ci'], 3)} | "
                  f"{x['wall']:.1f} |")
    if d:
        peak = d[int(np.nanargmax(cd1))]["sigma"] if np.isfinite(cd1).any() else math.nan
        md += ["", f"Largest C_d - 1 here at sigma/L = {peak:g} (of the points run; paper: a peak between 1 and 2 L)."]
    return md, DRAG_CSV + ["eq_4_6", "large_sphere"], [
        drag_csv(x) + [theory.small_sphere_drag(concentration, x["sigma"]) - 1, LARGE_SPHERE_SLOPE * concentration]
        for x in d], fig


def fig11(args, run, rows):
    plt = pyplot()
    d = drag_rows(rows)
    by_r = {}
    for x in d:
        by_r.setdefault(x["r"], []).append(x)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.8))
    colours = {20.0: "tab:blue", 50.0: "tab:orange", 500.0: "tab:green"}
    base = {x["sigma"]: x for x in by_r.get(20.0, [])}
    for r, xs in sorted(by_r.items()):
        xs.sort(key=lambda x: x["sigma"])
        s = np.array([x["sigma"] for x in xs])
        log_errorbar(ax, s * (1 + 0.03 * (list(colours).index(r) - 1)), [x["cd1"] for x in xs],
                     np.array([x["cd1_ci"] for x in xs]), color=colours.get(r), label=f"r = {r:g}")
        if r != 20.0:
            pairs = [(x, base[x["sigma"]]) for x in xs if x["sigma"] in base]
            ratio = np.array([a["cd1"] / b["cd1"] for a, b in pairs])
            # first-order propagation of both intervals
            rel = np.array([math.hypot(a["cd1_ci"] / a["cd1"], b["cd1_ci"] / b["cd1"]) for a, b in pairs])
            errorbar(bx, np.array([a["sigma"] for a, _ in pairs]) * (1 + 0.03 * (list(colours).index(r) - 1)),
                     ratio, ratio * rel, color=colours.get(r), label=f"r = {r:g} / r = 20")
            bx.axhline(math.log(40) / math.log(2 * r), color=colours.get(r), ls="--", lw=1,
                       label=f"log 40 / log {2 * r:g} = {math.log(40) / math.log(2 * r):.2f}")
    ax.axhline(LARGE_SPHERE_SLOPE * 0.6, color="k", ls=":", label="large sphere: 0.013 nL$^3$")
    bx.axhspan(*PAPER_RATIO_500, color="tab:green", alpha=0.15, label="paper: r = 500 / r = 20 is 0.37–0.48")
    for a in (ax, bx):
        sigma_axis(a)
        a.set_xlabel("σ / L")
        a.grid(alpha=0.3, which="both")
    ax.set_yscale("log")
    ax.set_ylabel("C$_d$ − 1")
    bx.set_ylabel("(C$_d$ − 1) / (C$_d$ − 1)$_{r=20}$")
    bx.set_ylim(0, 1.6)
    ax.set_title("Fig. 11: nL$^3$ = 0.6, no hydrodynamics" + suffix(args, rows))
    bx.set_title("ratio to r = 20")
    ax.legend(fontsize=8, loc="upper left")
    bx.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    md = header("Fig. 11: C_d - 1 against sigma/L for r = 20, 50, 500 at nL^3 = 0.6", args, run, rows,
                cost_estimate(run.every, rows, lambda sc: sc["sphere"]["diameter"]), "fig11")
    md += ["| sigma/L | r | completed/total | C_d - 1 | ratio to r = 20 | log 40 / log 2r | wall s / realization |",
           "|---|---|---|---|---|---|---|"]
    csv_rows = []
    for x in sorted(d, key=lambda x: (x["sigma"], x["r"])):
        b = base.get(x["sigma"])
        ratio = x["cd1"] / b["cd1"] if b else math.nan
        md.append(f"| {x['sigma']:g} | {x['r']:g} | {x['completed']}/{x['asked']} | {fmt(x['cd1'], x['cd1_ci'], 3)} | "
                  f"{ratio:.2f} | {math.log(40) / math.log(2 * x['r']):.2f} | {x['wall']:.1f} |")
        csv_rows.append(drag_csv(x) + [ratio, math.log(40) / math.log(2 * x["r"])])
    md += ["", "Paper: r = 500 / r = 20 between 0.37 and 0.48 (for sigma >= 2, the only r = 500 runs)."]
    return md, DRAG_CSV + ["ratio_to_r20", "mobility_ratio"], csv_rows, fig


def fig13(args, run, rows):
    plt = pyplot()
    encounter = free_encounters(0.2, args.workers)
    d = []
    for r in rows:
        p = r["point"]
        sigma, n = value(r, "sphere.diameter"), value(r, "fibres.concentration")
        speed = 1.0 / p["drag_coefficient"]
        scale = speed * sigma
        dh_t, dv_t = theory.small_sphere_diffusivities(n, sigma, speed)
        # free-fibre dilute limit: (5.2)-(5.5) scalings of the single-encounter moments
        dh_q, dv_q = n * speed * encounter["D_h"][0], n * speed**3 * encounter["D_v"][0]
        d.append({"n": n, "sigma": sigma, "speed": speed, "dh": p["D_h"], "dh_ci": p["D_h_ci90"],
                  "dh_q": dh_q, "dv_q": dv_q,
                  "dv": p["D_v"], "dv_ci": p["D_v_ci90"], "scale": scale, "dh_t": dh_t, "dv_t": dv_t,
                  "asked": int(p["realizations"]), "completed": int(p["completed"]),
                  "cd1": (p["drag_coefficient"] - 1.0, p["drag_coefficient_ci90"]),
                  "wall": float(np.mean(r["walls"])) if r["walls"] else math.nan})
    d.sort(key=lambda x: x["n"])
    n = np.array([x["n"] for x in d])
    fig, ax = plt.subplots(figsize=(10, 5))
    grid = np.geomspace(0.3, max(n.max() if n.size else 5, 5) * 1.5, 50)
    log_errorbar(ax, n, [x["dv"] / x["scale"] for x in d], np.array([x["dv_ci"] / x["scale"] for x in d]),
                 color="tab:red", label="D$_v$ tfibre (90 % CI)")
    log_errorbar(ax, n * 1.03, [x["dh"] / x["scale"] for x in d], np.array([x["dh_ci"] / x["scale"] for x in d]),
                 fmt="s", color="tab:blue", label="D$_h$ tfibre (90 % CI)")
    ax.plot(n, [x["dv_t"] / x["scale"] for x in d], "--", color="tab:red",
            label="D$_v$ small-sphere theory (5.5), fixed fibres")
    ax.plot(n, [x["dh_t"] / x["scale"] for x in d], "--", color="tab:blue",
            label="D$_h$ small-sphere theory (5.4), fixed fibres")
    ax.plot(n, [x["dv_q"] / x["scale"] for x in d], "-", color="tab:red", lw=1, alpha=0.6,
            label="D$_v$ single-encounter quadrature, free fibres")
    ax.plot(n, [x["dh_q"] / x["scale"] for x in d], "-", color="tab:blue", lw=1, alpha=0.6,
            label="D$_h$ single-encounter quadrature, free fibres")
    ax.plot(grid, PAPER_DV * grid, ":", color="tab:red", label=f"paper (with HI): D$_v$ = {PAPER_DV} nL$^3$ U$_s$σ")
    ax.plot(grid, PAPER_DH * grid, ":", color="tab:blue", label=f"paper (with HI): D$_h$ = {PAPER_DH} nL$^3$ U$_s$σ")
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(grid[0], grid[-1])
    ax.xaxis.set_major_locator(FixedLocator([0.5, 1, 2, 5, 10, 20]))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xlabel("nL$^3$")
    ax.set_ylabel("D / (U$_s$ σ)")
    ax.set_title("Fig. 13: σ = 0.2 L, r = 20, no hydrodynamics" + suffix(args, rows))
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    md = header("Fig. 13: diffusivities of a sigma = 0.2 sphere against nL^3", args, run, rows,
                cost_estimate(run.every, rows, lambda sc: sc["fibres"]["concentration"]), "fig13")
    md += ["Scaled by U_s sigma (U_s = 1/C_d measured). Theory: `small_sphere_diffusivities` (fixed fibres, "
           "valid for nL^3 << 1/(9 sigma^2) = 2.8); paper's lines include hydrodynamic interactions. \"free "
           "quadrature\": the dilute limit for free fibres, first order in n, from single encounters integrated "
           f"independently (`demos/single_encounter.py`, {ENCOUNTER_HITS} encounters; per nL^3 at U_s = 1: "
           f"D_h {fmt(*encounter['D_h'], 2)}, D_v {fmt(*encounter['D_v'], 2)}), scaled by the measured U_s.", "",
           "| nL^3 | completed/total | C_d - 1 | D_h/(U_s sigma) | theory | free quadrature | paper (HI) "
           "| D_v/(U_s sigma) | theory | free quadrature | paper (HI) | wall s / realization |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    rows_csv = []
    for x in d:
        s = x["scale"]
        md.append(f"| {x['n']:g} | {x['completed']}/{x['asked']} | {fmt(*x['cd1'], 3)} | "
                  f"{fmt(x['dh'] / s, x['dh_ci'] / s, 3)} | {x['dh_t'] / s:.3g} | {x['dh_q'] / s:.3g} | "
                  f"{PAPER_DH * x['n']:.3g} | {fmt(x['dv'] / s, x['dv_ci'] / s, 3)} | {x['dv_t'] / s:.3g} | "
                  f"{x['dv_q'] / s:.3g} | {PAPER_DV * x['n']:.3g} | "
                  f"{x['wall']:.1f} |")
        rows_csv.append([x["n"], x["sigma"], x["asked"], x["completed"], x["speed"], x["dh"], x["dh_ci"], x["dh_t"],
                         x["dv"], x["dv_ci"], x["dv_t"], x["dh"] / s, x["dv"] / s, x["dh_q"], x["dv_q"], x["wall"]])
    return md, ["nL3", "sigma", "realizations", "completed", "speed", "D_h", "D_h_ci90", "D_h_theory", "D_v",
                "D_v_ci90", "D_v_theory", "D_h_scaled", "D_v_scaled", "D_h_free_quadrature", "D_v_free_quadrature",
                "wall_seconds_per_realization"], rows_csv, fig


def _slope(points):
    """Least-squares slope through the origin of (nL^3, C_d - 1, 90 % half-width) and its half-width
    (the points' half-widths propagated as independent errors)."""
    n = np.array([p[0] for p in points]); y = np.array([p[1] for p in points]); h = np.array([p[2] for p in points])
    good = np.isfinite(y)
    if not good.any():
        return math.nan, math.nan
    n, y, h = n[good], y[good], h[good]
    weight = np.sum(n * n)
    return float(np.sum(n * y) / weight), float(math.sqrt(np.sum((n * np.nan_to_num(h, nan=0.0)) ** 2)) / weight)


def fig14(args, run, rows):
    plt = pyplot()
    split = drag_rows([r for r in rows if r["group"] == "fig14-split"])
    d = drag_rows([r for r in rows if r["group"] != "fig14-split"])
    for x in d:
        x["chi"] = value(x["row"], "physics.friction")
    d.sort(key=lambda x: (x["chi"], x["nL3"]))
    fig, ax = plt.subplots(figsize=(7, 5))
    md = header("Fig. 14: C_d against nL^3 with and without friction (sigma = 0.5, r = 20)", args, run, rows,
                cost_estimate(run.every, rows, lambda s: s["fibres"]["concentration"]),
                "fig14")
    md += ["| nL^3 | column | chi | completed/total | C_d | C_d - 1 | contacting fibres | wall s / realization |",
           "|---|---|---|---|---|---|---|---|"]
    for x in d:
        md.append(f"| {x['nL3']:g} | {x['column']} | {x['chi']:g} | {x['completed']}/{x['asked']} | "
                  f"{fmt(1 + x['cd1'], x['cd1_ci'], 3)} | {fmt(x['cd1'], x['cd1_ci'], 3)} | "
                  f"{fmt(x['contacting'], x['contacting_ci'], 3)} | {x['wall']:.1f} |")
    md += [""]
    slopes = {}
    for chi, colour, marker in ((0.0, "tab:blue", "o"), (FIG14_FRICTION, "tab:red", "v")):
        mine = [x for x in d if x["chi"] == chi]
        if not mine:
            continue
        slopes[chi] = _slope([(x["nL3"], x["cd1"], x["cd1_ci"]) for x in mine if x["nL3"] <= 1.0])
        errorbar(ax, [x["nL3"] for x in mine], [1 + x["cd1"] for x in mine], [x["cd1_ci"] for x in mine],
                 color=colour, fmt=marker, label=f"tfibre, χ = {chi:g} (90 % CI)")
        grid = np.linspace(0, 1.2, 20)
        ax.plot(grid, 1 + PAPER_FIG14[chi] * grid, ":", color=colour, lw=1,
                label=f"paper, χ = {chi:g}: 1 + {PAPER_FIG14[chi]} nL$^3$ (dilute)")
        md.append(f"Dilute slope (nL^3 <= 1, least squares through the origin), chi = {chi:g}: "
                  f"{fmt(*slopes[chi], 4)} (paper: {PAPER_FIG14[chi]}).")
    both = {}
    for x in d:
        both.setdefault(x["nL3"], {})[x["chi"]] = x
    ratios = []
    for n in sorted(both):
        pair = both[n]
        if 0.0 in pair and FIG14_FRICTION in pair and math.isfinite(pair[0.0]["cd1"]) and math.isfinite(pair[FIG14_FRICTION]["cd1"]):
            a, b = 1 + pair[FIG14_FRICTION]["cd1"], 1 + pair[0.0]["cd1"]
            rel = math.hypot(pair[FIG14_FRICTION]["cd1_ci"] / a, pair[0.0]["cd1_ci"] / b)
            ratios.append((n, a / b, a / b * rel))
    if ratios:
        md += ["", "C_d with friction over C_d without (same nL^3; interval by error propagation):", "",
               "| nL^3 | ratio |", "|---|---|"]
        md += [f"| {n:g} | {fmt(r, h, 3)} |" for n, r, h in ratios]
        md += ["", f"Paper at nL^3 = 120: about {PAPER_FIG14_RATIO:.2f}."]
    if split:
        md += ["", "Which contacts' friction matters (nL^3 = 1, 8 x 8 x 64; `physics.friction` at fibre-fibre "
               "contacts, `physics.sphere_friction` at the sphere's):", "",
               "| chi fibre-fibre | chi sphere-fibre | completed/total | C_d - 1 | (C_d - 1)/nL^3 | contacting fibres |",
               "|---|---|---|---|---|---|"]
        for x in sorted(split, key=lambda x: (value(x["row"], "physics.friction"),
                                              value(x["row"], "physics.sphere_friction"))):
            md.append(f"| {value(x['row'], 'physics.friction'):g} | {value(x['row'], 'physics.sphere_friction'):g} | "
                      f"{x['completed']}/{x['asked']} | {fmt(x['cd1'], x['cd1_ci'], 3)} | "
                      f"{fmt(x['cd1'] / x['nL3'], x['cd1_ci'] / x['nL3'], 3)} | {fmt(x['contacting'], x['contacting_ci'], 3)} |")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("nL$^3$")
    ax.set_ylabel("C$_d$")
    ax.set_title("Fig. 14: σ = 0.5 L, r = 20, no hydrodynamics" + suffix(args, rows))
    ax.legend(loc="upper left", fontsize=8)
    ax.grid(alpha=0.3, which="both")
    fig.tight_layout()
    csv_rows = [[x["chi"], *drag_csv(x)] for x in d]
    return md, ["friction", *DRAG_CSV], csv_rows, fig


def fig5(args, run, rows):
    """C_d - 1 and contacting fibres against nL^3 with and without hydrodynamics (Figs. 5, 7, 8)."""
    plt = pyplot()
    d = drag_rows(rows)
    for x in d:
        x["hi"] = bool(value(x["row"], "physics.hydrodynamics"))
        x["orientation"] = value(x["row"], "fibres.orientation")
    d.sort(key=lambda x: (x["orientation"], x["sigma"], x["hi"], x["nL3"]))
    note = (f"Hydrodynamic runs with numerics.hydro_refresh = {FIG5_REFRESH:g} and hydro_refresh_bands = {FIG5_BANDS} "
            f"(pair integrals of a fibre recomputed once it moved {FIG5_REFRESH:g} L x 2^k for pairs 2^k to 2^(k+1) L "
            "apart; their effect on C_d is measured in benchmarks/hydro-knobs.md), "
            "every other knob at the paper's method. Means over the completed realizations with 90 % "
            "Student-t intervals.")
    md = header("Figs. 5, 7, 8: C_d - 1 and contacting fibres with hydrodynamics (r = 20, 6 x 6 x 64)", args, run,
                rows, cost_estimate(run.every, rows, lambda s: s["fibres"]["concentration"]), "fig5", note)
    md += ["| orientation | sigma | hydrodynamics | nL^3 | completed/total | C_d - 1 | (C_d - 1)/nL^3 | contacting fibres "
           "| contacting/nL^3 | wall s / realization |", "|---|---|---|---|---|---|---|---|---|---|"]
    for x in d:
        md.append(f"| {x['orientation']} | {x['sigma']:g} | {'yes' if x['hi'] else 'no'} | {x['nL3']:g} | "
                  f"{x['completed']}/{x['asked']} | {fmt(x['cd1'], x['cd1_ci'], 4)} | "
                  f"{fmt(x['cd1'] / x['nL3'], x['cd1_ci'] / x['nL3'], 4)} | {fmt(x['contacting'], x['contacting_ci'], 3)} | "
                  f"{fmt(x['contacting'] / x['nL3'], x['contacting_ci'] / x['nL3'], 3)} | {x['wall']:.0f} |")
    md += ["", f"Paper (with hydrodynamics, sigma = 0.5): C_d - 1 = {PAPER_FIG5} nL^3 (Fig. 5), contacting fibres "
           f"{PAPER_FIG7} nL^3 (Fig. 7); vertical fibres {PAPER_FIG8} nL^3 (Fig. 8)."]
    fig, (left, right) = plt.subplots(1, 2, figsize=(11, 4.5))
    grid = np.linspace(0, 1.1, 20)
    styles = {(0.5, False, "isotropic"): ("tab:blue", "o"), (0.5, True, "isotropic"): ("tab:red", "s"),
              (1.0, False, "isotropic"): ("tab:cyan", "^"), (1.0, True, "isotropic"): ("tab:orange", "v"),
              (0.5, False, "vertical"): ("tab:green", "D"), (0.5, True, "vertical"): ("tab:purple", "P"),
              (1.0, False, "vertical"): ("tab:olive", "<"), (1.0, True, "vertical"): ("tab:brown", ">")}
    for (sigma, hi, orientation), (colour, marker) in styles.items():
        mine = [x for x in d if x["sigma"] == sigma and x["hi"] == hi and x["orientation"] == orientation]
        if not mine:
            continue
        label = f"σ = {sigma:g}, {orientation}, {'with' if hi else 'no'} HI"
        errorbar(left, [x["nL3"] for x in mine], [x["cd1"] for x in mine], [x["cd1_ci"] for x in mine],
                 color=colour, fmt=marker, label=label)
        errorbar(right, [x["nL3"] for x in mine], [x["contacting"] for x in mine],
                 [x["contacting_ci"] for x in mine], color=colour, fmt=marker, label=label)
    left.plot(grid, PAPER_FIG5 * grid, ":", color="k", label=f"paper Fig. 5: {PAPER_FIG5} nL$^3$ (HI)")
    left.plot(grid, PAPER_SLOPE_FIG6 * grid, "--", color="gray", lw=1, label=f"paper: {PAPER_SLOPE_FIG6} nL$^3$ (no HI)")
    right.plot(grid, PAPER_FIG7 * grid, ":", color="k", label=f"paper Fig. 7: {PAPER_FIG7} nL$^3$ (HI)")
    orientations = sorted({x["orientation"] for x in d})
    if "vertical" in orientations:
        left.plot(grid, PAPER_FIG8 * grid, "-.", color="tab:purple", lw=1,
                  label=f"paper Fig. 8: {PAPER_FIG8} nL$^3$ (vertical, HI)")
    for ax, ylabel in ((left, "C$_d$ − 1"), (right, "contacting fibres")):
        ax.set_xlabel("nL$^3$")
        ax.set_ylabel(ylabel)
        ax.set_xlim(0, 1.1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="upper left")
    figures = "Figs. 5, 7, 8" if "vertical" in orientations else "Figs. 5, 7"
    fig.suptitle(f"{figures}: r = 20, 6 × 6 × 64, {' and '.join(orientations) or 'isotropic'} fibres" + suffix(args, rows))
    fig.tight_layout()
    csv_rows = [[x["orientation"], int(x["hi"]), *drag_csv(x)] for x in d]
    return md, ["orientation", "hydrodynamics", *DRAG_CSV], csv_rows, fig


def _standard_error(x) -> float:
    """The standard error of the mean from the 90 % Student-t half width (the paper's bars)."""
    from scipy import stats

    n = x["completed"]
    return x["cd1_ci"] / stats.t.ppf(0.95, n - 1) if n > 1 and math.isfinite(x["cd1_ci"]) else math.nan


def _mean_and_error(values) -> tuple[float, float]:
    """Mean and standard error of the mean of `values` (nan where there are fewer than 2)."""
    values = np.asarray(list(values), np.float64)
    if values.size == 0:
        return math.nan, math.nan
    return float(values.mean()), (float(values.std(ddof=1) / math.sqrt(values.size)) if values.size > 1 else math.nan)


MONOLAYER_NOTE = ("Monolayer (section 7), no long-range hydrodynamics, lubrication between nearly aligned fibres "
                  "(physics.lubrication_gap = auto, eps_0 = 2). Means over the completed realizations with "
                  "standard errors (the paper's bars) and 90 % Student-t intervals.")


def monolayer_figure(args, run, rows, axis: str, name: str, title: str):
    """C_d against nL^2 (Fig. 18) or sigma (Fig. 19) for the monolayer."""
    d = sorted(({**x, **mode_means(x["row"]["results"])} for x in drag_rows(rows)), key=lambda x: x[MONOLAYER_AXES[axis]])
    md = header(title, args, run, rows, cost_estimate(run.every, rows, lambda s: (
        s["fibres"]["concentration"] if axis == "concentration" else s["sphere"]["diameter"])), name, MONOLAYER_NOTE)
    body, fig = monolayer_points(d, axis, title + suffix(args, rows))
    return md + body, MONOLAYER_CSV, [monolayer_csv(x) for x in d], fig


MODE_COLUMNS = {"blocked": "monolayer.mode_fractions.blocked", "blockages": "monolayer.blockages",
                "clearing": "monolayer.mean_blockage_time"}
"""The sphere's modes (section 7.3) a monolayer table gives: the fraction of the C_d window's
time blocked, blockages per realization and the mean time to clear one [L/U0] (README, "Monolayer")."""
MONOLAYER_CSV = [*DRAG_CSV, "blocked_fraction", "blockages", "mean_blockage_time"]


def mode_means(results: list) -> dict:
    """Means over a point's completed realizations (results.csv rows) of MODE_COLUMNS (nan where
    the sweep's tables predate them); the clearing time is weighted by blockages."""
    done = [r for r in results if r.get("status") == "completed"]
    number = lambda r, key: float(r.get(MODE_COLUMNS[key], math.nan))
    blocked = [number(r, "blocked") for r in done]
    counts = np.array([number(r, "blockages") for r in done])
    times = np.array([number(r, "clearing") for r in done])
    cleared = np.isfinite(times) & (counts > 0)
    return {"blocked": float(np.mean(blocked)) if done else math.nan,
            "blockages": float(np.mean(counts)) if done else math.nan,
            "clearing": float(np.sum(counts[cleared] * times[cleared]) / np.sum(counts[cleared]))
            if np.any(cleared) else math.nan}


def monolayer_csv(x) -> list:
    return [*drag_csv(x), x.get("blocked", math.nan), x.get("blockages", math.nan), x.get("clearing", math.nan)]


def monolayer_points(d: list, axis: str, title: str) -> tuple[list, object]:
    """The table (and, for Fig. 18, the slope) and the plot of monolayer points `d` (drag_rows'
    dicts, sorted along `axis`; a "table" key, where present, names the committed table a point
    is from)."""
    plt = pyplot()
    key = MONOLAYER_AXES[axis]
    sources = any("table" in x for x in d)
    cell = lambda v, form: "-" if not math.isfinite(v) else format(v, form)
    md = ["| nL^2 | sigma | plane [L] | completed/total | C_d (standard error) | C_d (90 % CI) | paper "
          "| contacting fibres | time blocked | blockages | mean time to clear [L/U0] | wall s / realization |"
          + (" from |" if sources else ""),
          "|---|---|---|---|---|---|---|---|---|---|---|---|" + ("---|" if sources else "")]
    for x in d:
        se = _standard_error(x)
        width, _, height = x["column"].split(" x ")                 # W x D x H: the plane is W x H
        md.append(f"| {x['nL3']:g} | {x['sigma']:g} | {width} x {height} | {x['completed']}/{x['asked']} | "
                  f"{fmt(1 + x['cd1'], se, 3)} | "
                  f"{fmt(1 + x['cd1'], x['cd1_ci'], 3)} | {1 + PAPER_FIG18 * x['nL3']:.3g} | "
                  f"{fmt(x['contacting'], x['contacting_ci'], 3)} | {cell(x.get('blocked', math.nan), '.0%')} | "
                  f"{cell(x.get('blockages', math.nan), '.1f')} | {cell(x.get('clearing', math.nan), '.2f')} | "
                  f"{x['wall']:.0f} |" + (f" `{x.get('table', '')}` |" if sources else ""))
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    xs = [x[key] for x in d]
    errorbar(ax, xs, [1 + x["cd1"] for x in d], [_standard_error(x) for x in d], color="tab:blue",
             label="tfibre (standard error)")
    if axis == "concentration":
        grid = np.linspace(0, 6.5, 20)
        ax.plot(grid, 1 + PAPER_FIG18 * grid, ":", color="k", label=f"paper: 1 + {PAPER_FIG18} nL$^2$")
        fit = _slope([(x["nL3"], x["cd1"], x["cd1_ci"]) for x in d])
        md += ["", f"Slope of C_d - 1 against nL^2 (least squares through the origin, 90 % interval): "
               f"{fmt(*fit, 3)} (paper: {PAPER_FIG18}; "
               f"{'inside' if abs(fit[0] - PAPER_FIG18) <= fit[1] else 'outside'} the interval)."]
        ax.set_xlabel("nL$^2$")
        ax.set_xlim(0, 6.5)
    else:
        ax.axhline(1 + PAPER_FIG18 * 2.0, ls=":", color="k", label="paper's line at nL$^2$ = 2: 1.5")
        ax.set_xlabel("σ / L")
        ax.set_xlim(0, 0.9)
    ax.set_ylabel("C$_d$")
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    return md, fig


MONOLAYER_AXES = {"concentration": "nL3", "sigma": "sigma"}     # a monolayer figure's axis: its drag_rows key
MONOLAYER_TITLES = {"fig18": ("concentration", "Fig. 18: monolayer C_d against nL^2 (sigma = 0.4 L, r = 20)"),
                    "fig19": ("sigma", "Fig. 19: monolayer C_d against sigma (nL^2 = 2, r = 20)")}


def refuse(message: str) -> None:
    """Bad input: one line on stderr and exit status 2."""
    print(message, file=sys.stderr)
    raise SystemExit(2)


def read_drag_table(path: str) -> list:
    """The points of a committed drag table (DRAG_CSV columns) as drag_rows' dicts, less "row"."""
    import csv

    try:
        with open(path, encoding="utf-8", newline="") as stream:
            table = list(csv.DictReader(stream))
    except OSError as error:
        refuse(f"figures: {path}: {error.strerror}")
    if not table or set(DRAG_CSV) - set(table[0]):
        refuse(f"figures: {path}: not a drag table (its columns: {', '.join(DRAG_CSV)})")
    number = lambda text: float(text) if text not in ("", "nan") else math.nan
    return [{"nL3": number(t["nL3"]), "sigma": number(t["sigma"]), "r": number(t["aspect_ratio"]),
             "cd1": number(t["cd_minus_1"]), "cd1_ci": number(t["cd_minus_1_ci90"]),
             "contacting": number(t["mean_contacting_fibres"]),
             "contacting_ci": number(t["mean_contacting_fibres_ci90"]), "asked": int(t["realizations"]),
             "completed": int(t["completed"]), "incomplete": int(t["incomplete"]), "missing": int(t["missing"]),
             "wall": number(t["wall_seconds_per_realization"]), "column": t["column"],
             "max_step": number(t["max_step"]), "blocked": number(t.get("blocked_fraction", "")),
             "blockages": number(t.get("blockages", "")), "clearing": number(t.get("mean_blockage_time", ""))}
            for t in table]


def combined_monolayer(figure: str, tables: list, out: str, name: str) -> tuple:
    """Fig. 18 or 19 from committed partial tables (demos/results/TABLE.csv), one point per
    (nL^2, sigma, plane): a point in two tables is taken from the later one (a rerun), and the
    header says which it replaced."""
    axis, title = MONOLAYER_TITLES[figure]
    chosen, replaced = {}, []
    for table in tables:
        for x in read_drag_table(os.path.join(out, table + ".csv")):
            where = (x["nL3"], x["sigma"], x["column"])
            if where in chosen:
                old = chosen[where]
                replaced.append(f"nL^2 = {where[0]:g}, sigma = {where[1]:g} from `{table}` "
                                f"({x['completed']}/{x['asked']} completed), not `{old['table']}`'s "
                                f"({old['completed']}/{old['asked']})")
            chosen[where] = {**x, "table": table}
    points = sorted(chosen.values(), key=lambda x: x[MONOLAYER_AXES[axis]])
    command = f"python demos/figures.py {figure} --from-tables {','.join(tables)} --name {name}"
    md = [f"# {title}", "",
          f"Combined (`{command}`) from the committed tables {', '.join(f'`{t}.md`' for t in tables)}: no "
          "simulation here; each table's own header gives the command, the code and the wall time of its "
          "points." + (f" A point in two tables is the later's: {'; '.join(replaced)}." if replaced else ""),
          "", MONOLAYER_NOTE, ""]
    body, fig = monolayer_points(points, axis, title)
    return md + body, MONOLAYER_CSV, [monolayer_csv(x) for x in points], fig


def eps0(args, run, rows):
    """C_d against eps_0 on common seeds: per-eps_0 means and the paired changes of C_d - 1."""
    plt = pyplot()
    by_gap = {}                                        # eps_0 -> {seed: C_d} of completed realizations
    for r in rows:
        gap = value(r, "physics.lubrication_gap")
        gap = 2.0 if gap == "auto" else float(gap)     # "auto" is 2 in a monolayer (README, scene keys)
        by_gap[gap] = {int(x["seed"]): x["drag_coefficient"] for x in r["results"]
                       if x["status"] == "completed" and math.isfinite(x["drag_coefficient"])}
    gaps = sorted(by_gap)
    md = header("eps_0 sensitivity: monolayer C_d at eps_0 = 1, 2 and 10 on the same seeds "
                "(nL^2 = 2, sigma = 0.4 L, r = 20)", args, run, rows,
                cost_estimate(run.every, rows, lambda s: s["physics"]["lubrication_gap"] if
                              s["physics"]["lubrication_gap"] != "auto" else 2.0), "eps0", MONOLAYER_NOTE)
    md += ["| eps_0 | completed | C_d (standard error) | C_d - 1 |", "|---|---|---|---|"]
    csv_rows = []
    for gap in gaps:
        mean, se = _mean_and_error(by_gap[gap].values())
        md.append(f"| {gap:g} | {len(by_gap[gap])} | {fmt(mean, se, 3) if by_gap[gap] else '-'} | {mean - 1:.3f} |")
    md += ["", "Paired changes (realizations completed at both eps_0; the same seed, so the same initial "
           "configuration): the mean difference of C_d with its standard error, and that difference as a "
           "fraction of the mean C_d - 1 at the smaller eps_0 (the paper: a tenfold change of eps_0 changes "
           "the additional drag by 5 %).", "",
           "| eps_0 from | to | pairs | mean change of C_d (s.e.) | relative change of C_d - 1 (s.e.) |",
           "|---|---|---|---|---|"]
    for low, high in ((a, b) for i, a in enumerate(gaps) for b in gaps[i + 1:]):
        seeds = sorted(set(by_gap[low]) & set(by_gap[high]))
        change, se = _mean_and_error(by_gap[high][k] - by_gap[low][k] for k in seeds)
        base, _ = _mean_and_error(by_gap[low][k] - 1.0 for k in seeds)
        relative = change / base
        md.append(f"| {low:g} | {high:g} | {len(seeds)} | {fmt(change, se, 3) if seeds else '-'} | "
                  f"{fmt(relative, se / base, 2) if len(seeds) > 1 else '-'} |")
        csv_rows.append([low, high, len(seeds), change, se, relative, se / base])
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    seeds = sorted(set().union(*(set(by_gap[g]) for g in gaps))) if gaps else []
    for k in seeds:
        mine = [g for g in gaps if k in by_gap[g]]
        ax.plot(mine, [by_gap[g][k] for g in mine], "-", color="0.7", lw=0.8)
    means, ses = zip(*(_mean_and_error(by_gap[g].values()) for g in gaps)) if gaps else ((), ())
    errorbar(ax, gaps, means, np.array(ses), color="tab:blue", label="mean (standard error); grey: each seed")
    ax.set_xscale("log")
    ax.set_xlabel("eps$_0$ (fibre radii)")
    ax.set_ylabel("C$_d$")
    ax.set_title("eps$_0$ sensitivity, monolayer nL$^2$ = 2, σ = 0.4 L" + suffix(args, rows), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return md, ["eps0_from", "eps0_to", "pairs", "mean_change_cd", "mean_change_cd_se", "relative_change_cd_minus_1",
                "relative_change_cd_minus_1_se"], csv_rows, fig


PLANE_ENCOUNTER_HITS = 8000


def plane_encounters(sigma: float, workers: int | None) -> dict:
    """The monolayer's dilute limit on free fibres from demos/single_encounter.py --plane (per nL^2)."""
    with Pool(workers) as pool:
        return single_encounter.plane_statistics(sigma, MONO_SMALL_ASPECT_RATIO, False, PLANE_ENCOUNTER_HITS,
                                                 seed=1, pool=pool)


def mono_small(args, run, rows):
    """The small-sphere limit (7.5): C_d - 1 against log(L / sigma), free and pinned fibres, with the
    single-encounter dilute limit and the turning fibre's asymptote (theory.monolayer_free_drag)."""
    plt = pyplot()
    d = drag_rows(rows)
    for x in d:
        x["pinned"] = bool(value(x["row"], "fibres.pinned"))
    d.sort(key=lambda x: (x["pinned"], -x["nL3"], x["sigma"]))
    r = MONO_SMALL_ASPECT_RATIO
    md = header("(7.5): C_d - 1 of a small sphere in a dilute monolayer (nL^2 = 0.5 and 0.25, r = 100)", args, run, rows,
                cost_estimate(run.every, rows, lambda s: s["sphere"]["diameter"]), "mono_small", MONOLAYER_NOTE)
    md += [f"Single encounters: `demos/single_encounter.py --plane` ({PLANE_ENCOUNTER_HITS} encounters a sigma, "
           "seed 1), the same equations integrated independently, first order in n, times nL^2. "
           "Asymptote: `theory.monolayer_free_drag` (the free fibre's turning cuts (7.4) off; "
           "beta = 9 sigma ln(2r) << 1), (nL^2/(2 pi)) [log(4/beta) + 2]. (7.5): the paper's leading "
           "logarithm (nL^2/pi) log(L/sigma), with an O(1) constant it does not give.", "",
           "| fibres | nL^2 | sigma | beta | completed/total | C_d - 1 (90 % CI) | single encounters x nL^2 (90 %) "
           "| asymptote | (7.5) | wall s / realization |", "|---|---|---|---|---|---|---|---|---|---|"]
    encounters = {}
    for x in d:
        beta, n = theory.monolayer_turn_rate(x["sigma"], r), x["nL3"]
        if x["pinned"]:
            single, asymptote = "diverges (7.4)", "diverges"
        else:
            if x["sigma"] not in encounters:
                encounters[x["sigma"]] = plane_encounters(x["sigma"], args.workers)
            s = encounters[x["sigma"]]
            single = fmt(n * s["drag"][0], n * s["drag"][1], 3)
            asymptote = f"{theory.monolayer_free_drag(n, x['sigma'], r) - 1:.3g}"
        md.append(f"| {'pinned' if x['pinned'] else 'free'} | {n:g} | {x['sigma']:g} | {beta:.3g} | "
                  f"{x['completed']}/{x['asked']} | {fmt(x['cd1'], x['cd1_ci'], 3)} | {single} | {asymptote} | "
                  f"{theory.monolayer_drag(n, x['sigma']) - 1:.3g} | {x['wall']:.0f} |")
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    series = sorted({(x["pinned"], x["nL3"]) for x in d})
    colours = {(False, MONO_SMALL_CONCENTRATION): "tab:blue", (False, 0.5 * MONO_SMALL_CONCENTRATION): "tab:purple"}
    for pinned, n in series:
        mine = [x for x in d if (x["pinned"], x["nL3"]) == (pinned, n) and math.isfinite(x["cd1"])]
        if not mine:
            continue
        logs = np.log([1 / x["sigma"] for x in mine])
        label = f"tfibre, {'pinned' if pinned else 'free'} fibres, nL$^2$ = {n:g} (90 % CI)"
        errorbar(ax, logs, [x["cd1"] / n for x in mine], [x["cd1_ci"] / n for x in mine],
                 color="tab:red" if pinned else colours.get((pinned, n), "tab:gray"),
                 label=label + (", completed runs only" if pinned else ""))
        if len(mine) >= 2:
            slope, intercept = np.polyfit(logs, [x["cd1"] for x in mine], 1)
            md += ["", f"{'Pinned' if pinned else 'Free'} fibres at nL^2 = {n:g}: C_d - 1 = {slope:.3g} log(L/sigma) "
                   f"{intercept:+.3g} (least squares over the sigma points; (7.5): slope nL^2/pi = "
                   f"{n / math.pi:.3g}; the asymptote's nL^2/(2 pi) = {n / (2 * math.pi):.3g})."]
    if encounters:
        sigmas = sorted(encounters)
        errorbar(ax, np.log(1 / np.array(sigmas)) + 0.03, [encounters[s]["drag"][0] for s in sigmas],
                 [encounters[s]["drag"][1] for s in sigmas], color="k", fmt="s", mfc="none",
                 label="single encounters (90 % CI)")
    grid = np.linspace(1.0, 5.0, 40)
    ax.plot(grid, theory.monolayer_free_drag(1.0, np.exp(-grid), r) - 1, "--", color="tab:green",
            label="asymptote (1/2π)[log(4/β) + 2], β = 9σ ln 2r")
    ax.plot(grid, grid / math.pi, ":", color="k", label="(7.5): (1/π) log(L/σ)")
    ax.set_xlabel("log(L / σ)")
    ax.set_ylabel("(C$_d$ − 1) / nL$^2$")
    ax.set_title("(7.5): dilute monolayer, r = 100" + suffix(args, rows), fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    return md, ["pinned", *DRAG_CSV], [[int(x["pinned"]), *drag_csv(x)] for x in d], fig


FIGURES = {
    "fig3": (fig3_uses, fig3),
    "fig5": (fig5_uses, fig5),
    "fig6": (fig6_uses, fig6),
    "fig9": (fig9_uses, lambda a, r, rows: sigma_figure(a, r, rows, 0.6, "fig9", 9)),
    "fig10": (fig10_uses, lambda a, r, rows: sigma_figure(a, r, rows, 11.4, "fig10", 10)),
    "fig11": (fig11_uses, fig11),
    "fig13": (fig13_uses, fig13),
    "fig13_hi": (fig13_hi_uses, fig13_hi),
    "fig14": (fig14_uses, fig14),
    "fig18": (fig18_uses, lambda a, r, rows: monolayer_figure(a, r, rows, MONOLAYER_TITLES["fig18"][0], "fig18",
                                                              MONOLAYER_TITLES["fig18"][1])),
    "fig19": (fig19_uses, lambda a, r, rows: monolayer_figure(a, r, rows, MONOLAYER_TITLES["fig19"][0], "fig19",
                                                              MONOLAYER_TITLES["fig19"][1])),
    "mono_small": (mono_small_uses, mono_small),
    "eps0": (eps0_uses, eps0),
}


def tabulate(sweeps: list) -> float:
    """Write each sweep's tables from its finished realizations, running none; return 0 s of wall time."""
    from tfibre.sweep import write_tables

    for sweep in sweeps:
        write_tables(sweep)
    return 0.0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("figure", choices=[*FIGURES, "all"])
    parser.add_argument("--quick", action="store_true", help="a subset of the points, few realizations")
    parser.add_argument("--realizations", type=int, help="only the first N realizations of each point")
    parser.add_argument("--workers", type=int, help="local worker processes (default: the CPU count)")
    parser.add_argument("--scheduler", help="address of a running dask.distributed scheduler")
    parser.add_argument("--out", default=os.path.join(HERE, "results"), help="folder of the tables and plots")
    parser.add_argument("--max-sigma", type=float, help="leave out the points with sigma/L above this")
    parser.add_argument("--max-concentration", type=float, help="leave out the grid points with nL^3 above this")
    parser.add_argument("--min-concentration", type=float, help="leave out the grid points with nL^3 below this")
    parser.add_argument("--groups", help="only these sweep groups of the figure (comma-separated sweep file names, "
                        "e.g. fig5-s1,fig8-vertical); the outputs are then named by --name")
    parser.add_argument("--name", help="base name of the outputs (default FIG or FIG-quick); needed with --groups, "
                        "so that a partial run does not overwrite the figure's table")
    parser.add_argument("--from-tables", help="fig18 or fig19 only: draw the figure from these committed partial "
                        "tables of --out (comma-separated names, e.g. fig18-n1-2,fig18-n3-4), running nothing; "
                        "needs --name")
    parser.add_argument("--first-realization", type=int, default=0,
                        help="only realizations from this index on (to split a point between two processes; "
                        "tabulate the whole point afterwards with --tables-only)")
    parser.add_argument("--tables-only", action="store_true",
                        help="run nothing: tabulate the realizations finished so far (the rest counted as missing)")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.from_tables:
        if args.figure not in MONOLAYER_TITLES or not args.name:
            parser.error("--from-tables: fig18 or fig19, with --name")
        md, csv_header, csv_rows, fig = combined_monolayer(args.figure, args.from_tables.split(","), args.out,
                                                           args.name)
        save(os.path.join(args.out, args.name), md, csv_header, csv_rows, fig)
        if not args.quiet:
            print("\n".join(md))
        return 0
    if args.first_realization < 0:
        parser.error(f"--first-realization {args.first_realization}: must be >= 0")
    if args.groups and not args.name:
        parser.error("--groups needs --name (the partial table's output name)")
    if args.name and args.figure == "all":
        parser.error("--name names one figure's outputs: not with 'all'")
    pyplot()     # fail early, before any simulation, if matplotlib is missing
    names = list(FIGURES) if args.figure == "all" else [args.figure]
    for name in names:
        uses_of, draw = FIGURES[name]
        uses = uses_of()
        if args.groups:
            wanted = args.groups.split(",")
            unknown = sorted(set(wanted) - {use.group.name for use in uses})
            if unknown:
                parser.error(f"--groups: {', '.join(unknown)} not a group of {name} "
                             f"(its groups: {', '.join(use.group.name for use in uses)})")
            uses = [use for use in uses if use.group.name in wanted]
        output = args.output = args.name or name + ("-quick" if args.quick else "")
        run = prepare(uses, args.quick, args.realizations, args.max_sigma, args.max_concentration,
                      args.min_concentration, args.first_realization)
        if not args.quiet:
            print(f"{name}: {sum(len(s.jobs) for s in run.sweeps)} realization(s) in {len(run.sweeps)} sweep(s)",
                  file=sys.stderr)
        try:
            if args.tables_only:
                run.wall = tabulate(run.sweeps)
            else:
                run.wall = run_groups(run.sweeps, scheduler=args.scheduler, workers=args.workers,
                                      progress=not args.quiet, ledger=ledger_path(output))
        except KeyboardInterrupt:        # SIGINT, or SIGTERM (the sweeps stop their workers)
            print(f"{name}: interrupted; the finished realizations are kept in demos/runs/figures/ "
                  "and the same command goes on from them", file=sys.stderr)
            return 130
        rows = collect(run)
        md, csv_header, csv_rows, fig = draw(args, run, rows)
        base = os.path.join(args.out, output)
        save(base, md, csv_header, csv_rows, fig)
        if not args.quiet:
            print("\n".join(md))
            print(f"wrote {os.path.relpath(base)}.md/.csv/.png ({run.wall:.0f} s)", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
