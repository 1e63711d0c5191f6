"""The command line: outputs of `tfibre run`, and one clear line with exit 2 for every bad input."""

import json
import os
import shutil
import subprocess
import sys
import time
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
    (["run", "--set", "physics.hydrodynamics=true", "--set", "fibres.pinned=true"], "physics.hydrodynamics"),
    (["run", "--set", "physics.friction=-0.3"], "physics.friction"),
    (["run", "--set", "scene.kind=slab"], "scene.kind"),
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
                  "--set", "numerics.stall_time=1", "--set", "column.height=16", "--summary", str(summary), "--quiet")
    assert result.returncode == 3
    assert "no progress" in result.stderr
    data = json.loads(summary.read_text())
    assert data["status"] == "stalled" and data["drag_coefficient"] is None


# ---------------------------------------------------------------- failing early and cleanly

LONG = ["--set", "column.height=2000", "--quiet"]    # minutes of simulation: a check after the run times out


def _unwritable_paths(tmp_path):
    """(label, path) of outputs that cannot be written: a folder, under a file, in a read-only folder."""
    (tmp_path / "folder").mkdir()
    (tmp_path / "file").write_text("")
    cases = [("a folder", tmp_path / "folder"), ("under a file", tmp_path / "file" / "out")]
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    if not os.access(locked, os.W_OK):    # root writes anywhere: then this case does not exist
        cases.append(("a read-only folder", locked / "out"))
    return cases


@pytest.mark.parametrize("flag", ["--summary", "--snapshot-out", "--record"])
def test_unwritable_output_paths_are_refused_before_the_run(flag, tmp_path):
    """--summary, --snapshot-out and --record that cannot be written: one line naming the path,
    exit 2, no traceback, and no run (a 2000 L column would take minutes)."""
    for label, path in _unwritable_paths(tmp_path):
        extra = ["--snapshots", "1"] if flag == "--snapshot-out" else []
        summary = [] if flag == "--summary" else ["--summary", str(tmp_path / "s.json")]
        started = time.monotonic()
        result = _run("run", *LONG, *extra, *summary, flag, str(path))
        assert result.returncode == 2, (label, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in result.stderr, (label, result.stderr)
        assert str(path.parent if label == "under a file" else path) in lines[0] or str(path) in lines[0]
        assert time.monotonic() - started < 60, label
        assert not (tmp_path / "s.json").exists()


def test_tiny_sample_interval_is_refused_naming_the_key(tmp_path):
    result = _run("run", "--set", "output.sample_interval=1e-9", "--summary", str(tmp_path / "s.json"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "output.sample_interval" in result.stderr and "GiB" in result.stderr
    assert not (tmp_path / "s.json").exists()


def test_inspect_into_a_closed_pipe_exits_141_quietly():
    """`tfibre inspect FILE | head`: the reader left before tfibre wrote; nothing on stderr."""
    recording = Path(__file__).resolve().parent.parent / "recordings" / "default.rrd"
    process = subprocess.Popen([sys.executable, "-m", "tfibre", "inspect", str(recording)],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    process.stdout.close()
    error = process.stderr.read().decode()
    process.wait(timeout=120)
    assert error == "" and process.returncode == 141
