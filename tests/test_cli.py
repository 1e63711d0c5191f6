"""The command line: outputs of `tfibre run`, and one clear line with exit 2 for every bad input."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from tfibre.cli import main

SUMMARY_KEYS = {"scene", "seed", "version", "drag_coefficient", "mean_contacting_fibres",
                "fall_distance", "sim_time", "events", "steps", "wall_seconds", "status"}


def _run(*args):
    return subprocess.run([sys.executable, "-m", "tfibre", *args], capture_output=True, text=True,
                          timeout=300)


def test_run_writes_summary_and_a_recording_the_rerun_tool_verifies(tmp_path):
    summary_path, record_path = tmp_path / "s.json", tmp_path / "r.rrd"
    result = _run("run", "--set", "column.height=16", "--summary", str(summary_path),
                  "--record", str(record_path), "--quiet")
    assert result.returncode == 0, result.stderr
    summary = json.loads(summary_path.read_text())
    assert SUMMARY_KEYS <= summary.keys()
    assert summary["scene"]["column"]["height"] == 16
    assert set(summary["events"]) >= {"contact_made_sphere_fibre", "contact_made_fibre_fibre",
                                      "broken_by_force", "broken_by_sliding_off"}
    assert summary["drag_coefficient"] >= 1.0
    assert record_path.stat().st_size > 10_000
    rerun = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")
    verified = subprocess.run([rerun, "rrd", "verify", str(record_path)], capture_output=True, text=True)
    assert verified.returncode == 0, verified.stderr


def test_scenes_lists_every_builtin_with_one_line(capsys):
    assert main(["scenes"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[0].startswith("default")
    assert len(lines) >= 5


def _write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return str(path)


BAD_INPUTS = [
    (["run", "no-such-scene.toml"], "no-such-scene"),
    (["run", "--set", "fibres.colour=3"], "fibres.colour"),
    (["run", "--set", "nosection.key=3"], "nosection"),
    (["run", "--set", "fibres.concentration=lots"], "fibres.concentration"),
    (["run", "--set", "fibres.aspect_ratio=1"], "fibres.aspect_ratio"),
    (["run", "--set", "sphere.diameter=0"], "sphere.diameter"),
    (["run", "--set", "fibres.concentration=-0.5"], "fibres.concentration"),
    (["run", "--set", "column.width=0.5"], "column.width"),
    (["run", "--set", "column.height=12"], "column.height"),
    (["run", "--set", "physics.hydrodynamics=true"], "physics.hydrodynamics"),
    (["run", "--set", "physics.friction=0.3"], "physics.friction"),
    (["run", "--set", "scene.kind=monolayer"], "scene.kind"),
    (["run", "--set", "garbage"], "garbage"),
    (["run", "--bogus-flag"], "--bogus-flag"),
]


@pytest.mark.parametrize("args,named", BAD_INPUTS)
def test_bad_input_gets_one_line_and_exit_2(args, named, tmp_path):
    result = _run(*args, "--summary", str(tmp_path / "s.json")) if args[0] == "run" and "--bogus-flag" not in args \
        else _run(*args)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert named in lines[0]
    assert "Traceback" not in result.stderr
    assert not (tmp_path / "s.json").exists()


def test_unparsable_scene_file_and_bad_configuration_get_exit_2(tmp_path):
    broken = _write(tmp_path, "broken.toml", "[fibres\nconcentration = ")
    result = _run("run", broken)
    assert result.returncode == 2 and "broken.toml" in result.stderr
    config = tmp_path / "c.npz"
    np.savez(config, centres=np.zeros((2, 3)) + 3, directions=np.zeros((2, 3)))
    result = _run("run", "--set", f"fibres.configuration={config}")
    assert result.returncode == 2 and "direction" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_sphere_start_intersecting_a_fibre_gets_exit_2(tmp_path):
    config = tmp_path / "top.npz"
    np.savez(config, centres=np.array([[3.0, 3.0, 23.9]]), directions=np.array([[1.0, 0, 0]]))
    result = _run("run", "--set", f"fibres.configuration={config}", "--set", "sphere.start_height=0")
    assert result.returncode == 2
    assert "sphere.start_height" in result.stderr and "fibre 0" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1


def test_caged_run_exits_3_and_reports_no_drag(tmp_path):
    config = tmp_path / "cage.npz"
    np.savez(config, centres=np.array([[3.0, 2.85, 10.0], [3.0, 3.15, 10.0]]),
             directions=np.array([[1.0, 0, 0], [1.0, 0, 0]]), sphere_position=np.array([3.0, 3.0, 10.5]))
    summary = tmp_path / "s.json"
    result = _run("run", "--set", f"fibres.configuration={config}", "--set", "fibres.pinned=true",
                  "--set", "numerics.stall_time=1", "--summary", str(summary), "--quiet")
    assert result.returncode == 3
    assert "no progress" in result.stderr
    data = json.loads(summary.read_text())
    assert data["status"] == "stalled" and data["drag_coefficient"] is None
