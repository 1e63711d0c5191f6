"""Products with A_SS of the stresslet solve, GMRES (this tree) against iterative refinement.

    python benchmarks/gmres_products.py SECONDS

On every stresslet solve of an nL^3 = 1 hydrodynamic run (benchmarks/engine.py's hydro-n1,
the Fig. 5 column, seed 1, numerics.preset = fast, step 0.05, stopped after SECONDS), the
passes over A_SS that GMRES took against those that refinement, hydro's solve until session
26, needs on the same LU, matrix and right-hand side to the same tolerance (counted, not
timed: the count does not depend on the machine's load). Solves during which the LU was
made again are left out."""
import os
import sys

import numpy as np
import scipy.linalg

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from engine import scene_of  # noqa: E402

import tfibre.engine as engine  # noqa: E402
import tfibre.hydro as hydro  # noqa: E402
from tfibre.scene import load_scene  # noqa: E402
from tfibre.solver import one_blas_thread  # noqa: E402

records = []
inner = hydro.Hydrodynamic._stresslets

def refinement_products(self, rhs, tolerance):
    factor = self._stresslet_factor
    dtype = factor[0].dtype
    solution = scipy.linalg.lu_solve(factor, rhs.astype(dtype)).astype(np.float64)
    active = np.arange(rhs.shape[1])
    products = column_products = 0
    for sweep in range(30):
        residual = rhs[:, active] - self._stresslet_matrix @ solution[:, active]
        products += 1
        column_products += len(active)
        error = np.max(np.abs(residual), axis=0)
        done = error <= tolerance
        if np.all(done):
            return products, column_products
        active, residual = active[~done], residual[:, ~done]
        solution[:, active] += scipy.linalg.lu_solve(factor, residual.astype(dtype)).astype(np.float64)
    return 99, column_products

def wrapped(self, stretching):
    rhs = -stretching
    if rhs.size:
        scale = max(float(np.max(np.abs(rhs))), np.finfo(float).tiny)
        factor_before = self.factorizations
        with one_blas_thread():
            old = refinement_products(self, rhs, self.tolerance * scale)
        calls = []
        product = hydro.narrow_product

        def counting(matrix, columns):
            calls.append(columns.shape[1])
            return product(matrix, columns)
        hydro.narrow_product = counting
        try:
            out = inner(self, stretching)
        finally:
            hydro.narrow_product = product
        records.append((rhs.shape[1], old[0], old[1], len(calls), sum(calls), self.factorizations - factor_before))
        return out
    return inner(self, stretching)

hydro.Hydrodynamic._stresslets = wrapped
base, keys = scene_of("hydro-n1")
keys += ["scene.seed=1", "numerics.preset=fast", "numerics.max_step=0.05", f"numerics.max_wall_seconds={sys.argv[1]}"]
sim = engine.Simulation(load_scene(base, keys))
summary = sim.run()
r = np.array(records)
clean = r[r[:, 5] == 0]          # solves that ended on the LU they started on
print("solves", len(r), "on one LU", len(clean), "fall", summary["fall_distance"], "LUs", summary["hydrodynamics"]["stresslet_factorizations"])
print("refinement products (passes over A_SS)", int(clean[:, 1].sum()), "column products", int(clean[:, 2].sum()))
print("GMRES products", int(clean[:, 3].sum()), "column products", int(clean[:, 4].sum()))
print("mean columns", clean[:, 0].mean(), "refinement products/solve", clean[:, 1].mean(), "GMRES", clean[:, 3].mean())
for lo, hi in ((1, 1), (2, 5), (6, 1000)):
    pick = (clean[:, 0] >= lo) & (clean[:, 0] <= hi)
    if pick.any():
        print(f"  columns {lo}-{hi}: {pick.sum()} solves, refinement {clean[pick,1].mean():.2f}, GMRES {clean[pick,3].mean():.2f} products a solve")
