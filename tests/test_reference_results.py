"""Contact-only results pinned bit for bit: every built-in scene's C_d, steps and events.

The values are those of the engine before its redesign (commit 44b5cb9); a change
to any of them must come with the bug fix that explains it (and a test of that bug).
paper-n12 differs: before, the drift projection pushed the sphere into a fibre it did
not hold (the sphere 4.9e-7 L inside it) and once pushed two fibres through each other
(a crossing); now such a fibre or pair becomes a contact and is projected back, and the
run (chaotic at nL^3 = 12) takes another path: C_d 1.3741 before, the value below now
(tests/test_engine.py::test_projection_never_pushes_the_sphere_into_a_fibre_it_does_not_hold
and ::test_projection_never_pushes_fibres_through_each_other fail on 44b5cb9).
scripts/pin_summaries.py checks more cases (theory-check sweeps, recorded scenes).

The last bits depend on the machine, through the OpenBLAS kernels that run (its DYNAMIC_ARCH
build picks them by CPU at load time). PINNED holds the values of the machines these pins were
made on (Intel CPUs with AVX-512, OpenBLAS's SkylakeX kernels). Where OpenBLAS runs its Haswell
kernels three C_d differ, with the same steps and events: default and paper-n2 by 1.3e-15 and
4.4e-16 relative, paper-n12 (chaotic at nL^3 = 12) by 2.9e-7; HASWELL_KERNELS pins those. Seen
on two AMD EPYC machines with NumPy 2.4.6 and SciPy 1.17.1, one with AVX2 only and one with
AVX-512 (so it is the BLAS kernel, not NumPy's SIMD loops); session 16's code gives the same
default and paper-n2 there.
"""

import pytest

import threadpoolctl

from tfibre.engine import Simulation
from tfibre.scene import load_scene

PINNED = {
    "default": (1.0219142092509084, 1031, {"contact_made_sphere_fibre": 11, "contact_made_fibre_fibre": 1, "broken_by_force": 12, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 0, "end_contact_became_side": 0}),
    "paper-dilute": (1.0027597371730508, 2626, {"contact_made_sphere_fibre": 15, "contact_made_fibre_fibre": 0, "broken_by_force": 15, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 0, "end_contact_became_side": 0}),
    "paper-n0.5": (1.0143369589826066, 2644, {"contact_made_sphere_fibre": 18, "contact_made_fibre_fibre": 0, "broken_by_force": 18, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 0, "end_contact_became_side": 0}),
    "paper-n1": (1.0108190026481156, 2692, {"contact_made_sphere_fibre": 44, "contact_made_fibre_fibre": 4, "broken_by_force": 47, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 1, "end_contact_became_side": 0}),
    "paper-n12": (1.4315572501471119, 2041, {"contact_made_sphere_fibre": 246, "contact_made_fibre_fibre": 126, "broken_by_force": 343, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 18, "end_contact_became_side": 1}),
    "paper-n2": (1.0204198944306404, 1419, {"contact_made_sphere_fibre": 43, "contact_made_fibre_fibre": 7, "broken_by_force": 49, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 1, "end_contact_became_side": 0}),
    "pinned-bed": (1.000059542867997, 1017, {"contact_made_sphere_fibre": 2, "contact_made_fibre_fibre": 0, "broken_by_force": 2, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 0, "end_contact_became_side": 0}),
    "vertical": (0.9999999999999665, 1011, {"contact_made_sphere_fibre": 2, "contact_made_fibre_fibre": 0, "broken_by_force": 2, "broken_by_sliding_off": 0, "broken_parallel": 0, "side_contact_reached_end": 0, "end_contact_became_side": 0}),
}

HASWELL_KERNELS = {"default": 1.0219142092509097, "paper-n12": 1.4315568347807415, "paper-n2": 1.0204198944306409}


def _openblas_kernel() -> str:
    """The kernel family OpenBLAS chose on this CPU ("haswell", "skylakex", ...), lower case."""
    import numpy  # noqa: F401  (loads the OpenBLAS that NumPy and SciPy use)
    kernels = [info.get("architecture", "") for info in threadpoolctl.threadpool_info()
               if info.get("internal_api") == "openblas"]
    return kernels[0].lower() if kernels else ""


@pytest.mark.parametrize("name", sorted(PINNED))
def test_built_in_scene_gives_its_pinned_result_bit_for_bit(name):
    drag, steps, events = PINNED[name]
    if _openblas_kernel() == "haswell":
        drag = HASWELL_KERNELS.get(name, drag)
    summary = Simulation(load_scene(name)).run()
    assert summary["status"] == "completed"
    assert (summary["drag_coefficient"], summary["steps"], summary["events"]) == (drag, steps, events)


def test_declaring_every_fibre_movable_changes_nothing_but_rounding():
    """Without hydrodynamics a fibre that no contact pushes does not move, so the "all" rule
    (a benchmark option) gives the cluster rule's run up to renormalization round-off."""
    sets = ["column.height=16", "column.width=4", "column.depth=4", "fibres.concentration=2"]
    cluster = Simulation(load_scene(None, sets)).run()
    everyone = Simulation(load_scene(None, sets + ['numerics.moving_fibres="all"'])).run()
    assert everyone["events"] == cluster["events"] and everyone["steps"] == cluster["steps"]
    assert everyone["drag_coefficient"] == pytest.approx(cluster["drag_coefficient"], rel=1e-9)
