"""Parameters at their extremes (a fast subset of demos/extremes.py): every case completes with
every invariant kept, or stops with a status that names the limit it crossed; none hangs."""

import math

import numpy as np
import pytest

from tfibre.engine import Simulation
from tfibre.invariants import InvariantChecker
from tfibre.scene import load_scene

SMALL = ["column.width=3", "column.depth=3", "column.height=16", "numerics.max_wall_seconds=60"]
STOPS = ("completed", "stalled", "event_limit", "wall_limit", "solver_failed")


def _run(sets, configuration=None):
    checker = InvariantChecker()
    simulation = Simulation(load_scene(None, SMALL + sets), observers=(checker,))
    summary = simulation.run()
    assert summary["status"] in STOPS
    if summary["status"] != "completed":
        assert summary["message"] and summary["drag_coefficient"] is None
    path = np.asarray(summary["path_samples"])
    assert np.all(np.isfinite(path))
    assert checker.crossings == 0 and checker.min_gap >= 0.0
    assert checker.negative_forces == 0 and not checker.nan
    assert checker.max_upward_speed <= 1e-12 and checker.max_rise <= 1e-6
    return summary


@pytest.mark.parametrize("sets", [
    ["fibres.aspect_ratio=10", "fibres.concentration=3"],
    ["fibres.aspect_ratio=10000", "fibres.concentration=3"],
    ["sphere.diameter=0.02", "fibres.concentration=3", "numerics.preset=fast"],
    ["sphere.diameter=3", "sphere.start_height=2", "fibres.concentration=1", "column.width=8",
     "column.depth=8"],
    ["fibres.concentration=0"],
    ["fibres.concentration=20", "column.height=16.5"],
    ["fibres.orientation=vertical", "fibres.concentration=5"],
    ["fibres.pinned=true", "fibres.concentration=10", "numerics.stall_time=3"],
], ids=["r10", "r1e4", "sigma0.02", "sigma3", "empty", "dense-n20", "vertical-n5", "pinned-n10"])
def test_extreme_parameters_complete_or_name_the_limit(sets):
    summary = _run(sets)
    if "fibres.concentration=0" in sets:
        assert summary["drag_coefficient"] == pytest.approx(1.0, abs=1e-12)


def test_nearly_parallel_fibres_meeting_at_a_tiny_angle(tmp_path):
    """Fibre 1 lies 1e-8 rad off parallel to fibre 0, just below it; the sphere pushes 0 onto 1."""
    angle = 1e-8
    config = tmp_path / "parallel.toml"
    config.write_text(f"fibres = [[1.5, 1.5, 8.0, 1.0, 0.0, 0.0], "
                      f"[1.5, 1.5, 7.99, {math.cos(angle)!r}, {math.sin(angle)!r}, 0.0]]\n"
                      f"sphere_position = [1.5, 1.5, 9.0]\n")
    summary = _run([f'fibres.configuration="{config}"', "numerics.stall_time=3"])
    assert summary["events"]["contact_made_sphere_fibre"] >= 1


def test_wall_clock_budget_stops_a_run_with_a_report():
    summary = Simulation(load_scene("paper-n1", ["numerics.max_wall_seconds=0.3"])).run()
    assert summary["status"] == "wall_limit" and summary["drag_coefficient"] is None
    assert "numerics.max_wall_seconds = 0.3 s" in summary["message"] and "depth" in summary["message"]
