"""The Python API's contracts: the same results as the command line, callbacks that see every
step, recordings that read back to the run's own states, and the README's worked example."""

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import tfibre
from tfibre.scene import SceneError

ROOT = Path(__file__).resolve().parent.parent
SHORT = {"column.height": 16, "column.width": 4, "column.depth": 4, "fibres.concentration": 3.0}


def _without_wall_time(summary: dict) -> dict:
    return {key: value for key, value in summary.items() if key != "wall_seconds"}


def test_api_and_cli_give_identical_summaries(tmp_path):
    sets = [f"--set={key}={value}" for key, value in SHORT.items()]
    cli = subprocess.run([sys.executable, "-m", "tfibre", "run", *sets, "--quiet",
                          "--summary", str(tmp_path / "cli.json")], capture_output=True, text=True,
                         timeout=300)
    assert cli.returncode == 0, cli.stderr
    from_cli = json.loads((tmp_path / "cli.json").read_text())
    summary = tfibre.run(tfibre.load_scene(None, SHORT), summary_path=str(tmp_path / "api.json"))
    assert _without_wall_time(summary.to_dict()) == _without_wall_time(from_cli)
    assert _without_wall_time(json.loads((tmp_path / "api.json").read_text())) == _without_wall_time(from_cli)
    assert summary.completed and summary.drag_coefficient == from_cli["drag_coefficient"]
    assert summary.path_samples.shape == (len(from_cli["path_samples"]), 4)


def test_summary_round_trips_and_refuses_unknown_keys():
    summary = tfibre.run(tfibre.load_scene(None, {**SHORT, "fibres.concentration": 0.5}))
    again = tfibre.Summary.from_dict(summary.to_dict())
    assert again.to_dict() == summary.to_dict()
    with pytest.raises(ValueError, match="not fields"):
        tfibre.Summary.from_dict({**summary.to_dict(), "surprise": 1})


def test_callback_sees_every_step_in_order_with_its_report():
    seen = []

    def callback(report, state):
        assert report.time == state.time
        seen.append((report.time, report.dt, float(state.sphere_position[2]),
                     len(report.contacts.pairs) == len(state.contacts)))

    summary = tfibre.run(tfibre.load_scene(None, SHORT), callback=callback)
    times = np.array([t for t, _, _, _ in seen])
    assert len(seen) == summary.steps
    assert np.all(np.diff(times) >= 0) and times[-1] == pytest.approx(summary.sim_time)
    np.testing.assert_allclose(np.cumsum([dt for _, dt, _, _ in seen]), times, rtol=1e-12, atol=1e-12)
    assert all(same for _, _, _, same in seen)
    assert seen[-1][2] <= 1e-12    # the last step reaches the column bottom


def test_recording_reads_back_the_positions_the_run_had(tmp_path):
    path = str(tmp_path / "run.rrd")
    states = {}

    def keep(report, state):   # the run's own sphere and fibres after every step
        states[report.time] = (state.sphere_position.copy(), state.centres.copy(), state.directions.copy())

    summary = tfibre.run(tfibre.load_scene(None, SHORT), record=path, callback=keep)
    data = tfibre.read_recording(path)
    assert data.summary.to_dict() == summary.to_dict() and data.fibre_count == summary.fibre_count
    assert data.times[0] == 0.0 and data.times[-1] == pytest.approx(summary.sim_time, abs=1e-9)
    step_times = np.array(sorted(states))
    for k in (1, len(data.times) // 2, len(data.times) - 1):
        t = step_times[np.argmin(np.abs(step_times - data.times[k]))]
        assert t == pytest.approx(data.times[k], abs=1e-9)
        sphere, centres, directions = states[t]
        np.testing.assert_allclose(data.sphere_path[k], sphere, atol=1e-5)
        got_centres, got_directions = data.fibres_at(data.times[k])
        np.testing.assert_allclose(got_centres, centres, atol=2e-5)
        np.testing.assert_allclose(got_directions, directions, atol=2e-6)
    assert np.all(np.diff(data.contact_changes) >= 0) and data.contact_changes[-1] > 0
    assert np.isfinite(data.metrics["sphere_speed"]).all()
    assert data.metrics["running_cd"][-1] == pytest.approx(summary.drag_coefficient, rel=1e-9)


def test_scenes_load_from_names_files_dicts_and_override_maps(tmp_path):
    from_name = tfibre.load_scene("default", ["fibres.concentration=2"])
    from_map = tfibre.load_scene("default", {"fibres.concentration": 2.0})
    from_dict = tfibre.load_scene(from_name.to_dict())
    assert from_name == from_map == from_dict == tfibre.load_scene(from_name)
    file = tmp_path / "s.toml"
    file.write_text(from_name.to_toml())
    assert tfibre.load_scene(file) == from_name
    assert tfibre.load_scene({"fibres": {"concentration": 2.0}}, {"scene.seed": 4}).scene.seed == 4
    with pytest.raises(SceneError, match="fibres.colour: unknown key"):
        tfibre.load_scene(None, {"fibres.colour": 1})
    with pytest.raises(SceneError, match="concentration"):
        tfibre.load_scene({"fibres": {"concentration": -1.0}})


def test_sweep_tables_read_back_as_arrays(tmp_path):
    sweep = tmp_path / "s.toml"
    sweep.write_text('[sweep]\nbase = "default"\nrealizations = 2\nseed = 3\noutput = "out"\nworkers = 1\n'
                     '[sweep.set]\n"column.height" = 16.0\n"column.width" = 4.0\n"column.depth" = 4.0\n'
                     '[grid]\n"fibres.concentration" = [1.0]\n')
    report = tfibre.run_sweep(str(sweep), workers=1)
    assert report.completed == 2 and report.missing == 0
    results = tfibre.read_table(report.tables["results"], as_frame=False)
    assert results["drag_coefficient"].dtype == np.float64 and len(results["drag_coefficient"]) == 2
    points = tfibre.read_table(report.tables["points"], as_frame=False)
    assert points["completed"].tolist() == [2.0] and points["fibres.concentration"].tolist() == [1.0]
    assert points["drag_coefficient"][0] == pytest.approx(np.mean(results["drag_coefficient"]))


def _readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("## Python API", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, re.S)
    assert len(blocks) == 1
    return blocks[0]


def test_readme_worked_example_runs(tmp_path, capsys):
    cwd = os.getcwd()
    os.chdir(tmp_path)
    try:
        exec(compile(_readme_example(), "README.md (Python API)", "exec"), {})
    finally:
        os.chdir(cwd)
    out = capsys.readouterr().out
    assert "C_d" in out and "frames" in out
    assert (tmp_path / "dense.png").stat().st_size > 1000 and (tmp_path / "dense.rrd").exists()


def test_command_line_is_quiet_unless_verbose(tmp_path):
    rec = tmp_path / "r.rrd"
    base = [sys.executable, "-m", "tfibre"]
    run = subprocess.run(base + ["run", "--set=column.height=16", "--quiet", "--record", str(rec),
                                 "--summary", str(tmp_path / "s.json")],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0 and run.stderr == ""
    render = subprocess.run(base + ["render", str(rec), "--time", "2", "--out", str(tmp_path / "p.png")],
                            capture_output=True, text=True, timeout=300)   # Taichi rasterizes
    assert render.returncode == 0 and render.stderr == ""
    loud = subprocess.run(base + ["--verbose", "render", str(rec), "--time", "2", "--out",
                                  str(tmp_path / "p.png")], capture_output=True, text=True, timeout=300)
    assert loud.returncode == 0 and "[Taichi]" in loud.stderr


def test_closed_pipe_ends_quietly_with_status_141(tmp_path):
    process = subprocess.Popen([sys.executable, "-m", "tfibre", "scenes"], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE)
    process.stdout.close()            # the reader goes away before tfibre writes (like `| head`)
    error = process.stderr.read().decode()
    process.wait(timeout=120)
    assert error == "" and process.returncode == 141


def test_module_examples_hold():
    import doctest

    import tfibre.api
    import tfibre.engine

    for module in (tfibre.api, tfibre.engine):
        result = doctest.testmod(module)
        assert result.attempted > 0 and result.failed == 0, module.__name__


def test_summaries_compare_by_their_json_and_refuse_missing_keys():
    summary = tfibre.run(tfibre.load_scene(None, {**SHORT, "fibres.concentration": 0.5}))
    assert summary == tfibre.Summary.from_dict(summary.to_dict())
    assert isinstance(summary.drag_coefficient, float)
    incomplete = summary.to_dict()
    del incomplete["steps"]
    with pytest.raises(ValueError, match="lacks the keys"):
        tfibre.Summary.from_dict(incomplete)
