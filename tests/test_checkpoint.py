"""Checkpoints: a run stopped (by a request, SIGTERM or SIGKILL) and continued gives the
summary and the recording of the run never stopped, bit for bit; foreign checkpoints are refused."""

import json
import os
import pickle
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from tfibre import api, checkpoint
from tfibre.checkpoint import CheckpointError
from tfibre.invariants import InvariantChecker

SCENE = {"column.height": 20, "output.checkpoint_interval": 3.0}
CLI_SET = ["--set", "column.height=240", "--set", "output.checkpoint_interval=1.0"]   # long enough to be stopped mid-run on a loaded machine


def _same_summary(a: dict, b: dict) -> None:
    a, b = dict(a), dict(b)
    a.pop("wall_seconds"), b.pop("wall_seconds")
    assert a == b


def _same_recording(first: str, second: str) -> None:
    a, b = api.read_recording(first), api.read_recording(second)
    assert np.array_equal(a.times, b.times)
    assert np.array_equal(a.sphere_path, b.sphere_path)
    assert np.array_equal(a.contact_changes, b.contact_changes)
    assert set(a.metrics) == set(b.metrics)
    for name in a.metrics:
        assert np.array_equal(a.metrics[name], b.metrics[name], equal_nan=True), name
    for t in (0.0, a.times[len(a.times) // 3], a.times[len(a.times) // 2], a.times[-1]):
        fa, fb = a.frame_at(t), b.frame_at(t)
        assert np.array_equal(fa.segments, fb.segments)
        assert np.array_equal(fa.contacts, fb.contacts)
    _same_summary(a.summary.to_dict(), b.summary.to_dict())


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    folder = tmp_path_factory.mktemp("whole")
    scene = api.load_scene("default", SCENE)
    summary = api.run(scene, record=str(folder / "whole.rrd"))
    return scene, summary, str(folder / "whole.rrd")


def _stopped_at_step(scene, folder, step, record=True):
    sim = api.simulation(scene, record=str(folder / "part.rrd") if record else "",
                         checkpoint=str(folder / "run.ckpt"))

    def stop(report, state):
        if sim.steps == step:
            sim.stop_request = signal.SIGTERM

    sim.observers.append(api.Callback(stop))
    return sim, api.finish(sim)


def test_a_run_stopped_and_resumed_gives_the_summary_and_recording_of_one_never_stopped(uninterrupted, tmp_path):
    scene, whole, whole_recording = uninterrupted
    sim, stopped = _stopped_at_step(scene, tmp_path, 400)
    assert stopped.status == "interrupted" and "SIGTERM" in stopped.message
    assert sim.checkpoint.written == 1 + int(stopped.sim_time // 3.0)   # periodic ones and the last
    assert api.inspect_recording(str(tmp_path / "part.rrd"))["summary"]["status"] == "interrupted"
    checker = InvariantChecker()
    resumed = api.resume(str(tmp_path / "run.ckpt"), observers=[checker])
    assert resumed.completed
    _same_summary(whole.to_dict(), resumed.to_dict())
    _same_recording(whole_recording, str(tmp_path / "part.rrd"))
    assert not (tmp_path / "run.ckpt").exists()          # removed once the run completed
    assert not (tmp_path / "part.rrd.prefix").exists()
    assert checker.steps > 0 and checker.crossings == 0 and checker.negative_forces == 0 and not checker.nan


def test_a_signal_that_arrives_while_a_checkpoint_is_written_still_stops_the_run(tmp_path, monkeypatch):
    """save() clears stop_request while it pickles the simulation; a SIGTERM whose handler set
    it meanwhile must survive the save, or the run ignores the user's stop (seen in CI: a
    CLI run sent SIGTERM during one of its frequent checkpoints went on to exit 0)."""
    scene = api.load_scene("default", SCENE)
    sim = api.simulation(scene, checkpoint=str(tmp_path / "run.ckpt"))
    dump = pickle.dump

    def signal_during_pickling(obj, *args, **kwargs):
        dump(obj, *args, **kwargs)
        if isinstance(obj, dict) and "simulation" in obj:    # the body, not the header
            sim.stop_request = signal.SIGTERM                 # what api's handler does on SIGTERM

    monkeypatch.setattr(checkpoint.pickle, "dump", signal_during_pickling)
    checkpoint.save(str(tmp_path / "run.ckpt"), sim)
    assert sim.stop_request == signal.SIGTERM
    monkeypatch.setattr(checkpoint.pickle, "dump", dump)
    summary = api.finish(sim)
    assert summary.status == "interrupted" and "SIGTERM" in summary.message


MEMORY_CHILD = """
import resource, sys
import numpy as np
from tfibre import api, checkpoint
sim = api.simulation(api.load_scene("default", ["column.height=16"]))
sim.ballast = np.ones(2 ** 27)                          # 1 GiB that the checkpoint must hold
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
checkpoint.save(sys.argv[1], sim)
print((resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) * 1024)
"""


def test_a_checkpoint_is_written_without_holding_the_runs_arrays_twice(tmp_path):
    """A hydrodynamic nL^3 = 12 run holds 13 GB, 11 GB of which its checkpoint keeps: pickled to
    bytes before writing, the save needed both at once and exhausted a 24 GB machine."""
    path = tmp_path / "big.ckpt"
    grown = int(subprocess.run([sys.executable, "-c", MEMORY_CHILD, str(path)], check=True,
                               capture_output=True, text=True).stdout.split()[-1])
    assert path.stat().st_size > 2 ** 30
    assert grown < 2 ** 27            # the 1 GiB array is not copied (it was: 1.07e9 bytes more)
    with open(path, "rb") as stream:
        header, body = pickle.load(stream), pickle.load(stream)
    assert header["magic"] == checkpoint.MAGIC
    assert body["simulation"].ballast.shape == (2 ** 27,) and body["simulation"].ballast[-1] == 1.0


def test_resuming_twice_from_the_same_checkpoint_gives_the_same_result(uninterrupted, tmp_path):
    scene, whole, _ = uninterrupted
    _stopped_at_step(scene, tmp_path, 250, record=False)
    saved = (tmp_path / "run.ckpt").read_bytes()
    first = api.resume(str(tmp_path / "run.ckpt"))
    (tmp_path / "run.ckpt").write_bytes(saved)
    second = api.resume(str(tmp_path / "run.ckpt"))
    _same_summary(first.to_dict(), second.to_dict())
    _same_summary(whole.to_dict(), first.to_dict())


def _rewrite_header(path, **changes):
    with open(path, "rb") as stream:
        header = pickle.load(stream)
        body = stream.read()
    header.update(changes)
    with open(path, "wb") as stream:
        pickle.dump(header, stream)
        stream.write(body)


@pytest.mark.parametrize("changes,named", [
    ({"version": "0.0.1"}, "tfibre 0.0.1"),
    ({"source": "000000000000"}, "another build"),
    ({"format": 99}, "format 99"),
    ({"magic": "something else"}, "not a tfibre checkpoint"),
])
def test_a_checkpoint_of_another_version_or_build_is_refused(uninterrupted, tmp_path, changes, named):
    scene, _, _ = uninterrupted
    _stopped_at_step(scene, tmp_path, 100, record=False)
    _rewrite_header(tmp_path / "run.ckpt", **changes)
    with pytest.raises(CheckpointError, match=named):
        api.resume(str(tmp_path / "run.ckpt"))


def test_run_refuses_an_existing_checkpoint_of_this_or_another_scene(uninterrupted, tmp_path):
    scene, _, _ = uninterrupted
    _stopped_at_step(scene, tmp_path, 100, record=False)
    with pytest.raises(CheckpointError, match="tfibre resume"):
        api.simulation(scene, checkpoint=str(tmp_path / "run.ckpt"))
    other = api.load_scene("default", {**SCENE, "fibres.concentration": 0.25})
    with pytest.raises(CheckpointError, match="another scene.*fibres.concentration"):
        api.simulation(other, checkpoint=str(tmp_path / "run.ckpt"))
    (tmp_path / "junk.ckpt").write_bytes(b"not a pickle at all")
    with pytest.raises(CheckpointError, match="not a tfibre checkpoint"):
        api.resume(str(tmp_path / "junk.ckpt"))
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        api.resume(str(tmp_path / "missing.ckpt"))


def test_checkpoint_interval_must_be_positive():
    with pytest.raises(api.SceneError, match="output.checkpoint_interval"):
        api.load_scene("default", {"output.checkpoint_interval": 0})


# ---------------------------------------------------------------- the command line, with signals

def _cli(*args, **kwargs):
    return subprocess.run([sys.executable, "-m", "tfibre", *args], capture_output=True, text=True,
                          timeout=300, **kwargs)


def _start_run(folder):
    return subprocess.Popen([sys.executable, "-m", "tfibre", "run", *CLI_SET, "--quiet",
                             "--checkpoint", "run.ckpt", "--record", "run.rrd", "--summary", "run.json"],
                            cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait_for(path, process, seconds=120.0):
    deadline = time.monotonic() + seconds
    while not os.path.exists(path):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "no checkpoint appeared"
        time.sleep(0.02)


@pytest.fixture(scope="module")
def cli_whole(tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli-whole")
    result = _cli("run", *CLI_SET, "--quiet", "--record", "whole.rrd", "--summary", "whole.json", cwd=folder)
    assert result.returncode == 0, result.stderr
    return folder


@pytest.mark.parametrize("how", ["SIGTERM", "SIGKILL"])
def test_cli_run_stopped_by_a_signal_resumes_to_the_same_summary_and_recording(cli_whole, tmp_path, how):
    process = _start_run(tmp_path)
    _wait_for(tmp_path / "run.ckpt", process)
    time.sleep(0.3)
    process.send_signal(getattr(signal, how))
    _, stderr = process.communicate(timeout=120)
    if how == "SIGTERM":
        assert process.returncode == 128 + signal.SIGTERM, stderr
        assert "tfibre resume run.ckpt" in stderr and "Traceback" not in stderr
        assert json.loads((tmp_path / "run.json").read_text())["status"] == "interrupted"
        inspected = _cli("inspect", "run.rrd", "--json", cwd=tmp_path)
        assert inspected.returncode == 0 and json.loads(inspected.stdout)["summary"]["status"] == "interrupted"
    else:
        assert process.returncode == -signal.SIGKILL
        for _ in range(200):       # the recording's writer finishes the file on its own
            if not any("_writer_main" in line for line in _processes()):
                break
            time.sleep(0.05)
    resumed = _cli("resume", "run.ckpt", "--quiet", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    whole = json.loads((cli_whole / "whole.json").read_text())
    _same_summary(whole, json.loads((tmp_path / "run.json").read_text()))
    _same_recording(str(cli_whole / "whole.rrd"), str(tmp_path / "run.rrd"))


def _processes():
    try:
        return subprocess.run(["ps", "-eo", "args"], capture_output=True, text=True).stdout.splitlines()
    except OSError:
        return []


def test_cli_resume_of_a_foreign_file_and_run_over_a_checkpoint_get_one_line_and_exit_2(uninterrupted, tmp_path):
    (tmp_path / "junk.ckpt").write_text("hello")
    result = _cli("resume", "junk.ckpt", cwd=tmp_path)
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "junk.ckpt" in result.stderr and "Traceback" not in result.stderr
    scene, _, _ = uninterrupted
    _stopped_at_step(scene, tmp_path, 100, record=False)
    result = _cli("run", "--set", "column.height=30", "--checkpoint", str(tmp_path / "run.ckpt"),
                  "--summary", str(tmp_path / "s.json"), cwd=tmp_path)
    assert result.returncode == 2 and "another scene" in result.stderr and "column.height" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1 and not (tmp_path / "s.json").exists()
    result = _cli("run", "--checkpoint", "c.ckpt", "--snapshots", "1", cwd=tmp_path)
    assert result.returncode == 2 and "--checkpoint" in result.stderr



def test_a_lubricated_monolayer_resumed_from_a_checkpoint_gives_the_summary_of_one_never_stopped(tmp_path):
    scene = api.load_scene("monolayer", {"fibres.concentration": 1.0, "column.width": 4.0, "column.height": 16.0,
                                         "scene.seed": 1})
    whole = api.run(scene)
    held = {}
    sim = api.simulation(scene, checkpoint=str(tmp_path / "run.ckpt"))

    def stop(report, state):
        if len(state.links) and sim.lubrication.started >= 2 and not held:
            held["links"] = len(state.links)
            sim.stop_request = signal.SIGTERM           # stopped while links hold

    sim.observers.append(api.Callback(stop))
    stopped = api.finish(sim)
    assert stopped.status == "interrupted" and held["links"] > 0
    resumed = api.resume(str(tmp_path / "run.ckpt"))
    assert resumed.completed and resumed.monolayer["lubrication"]["started"] > 0
    _same_summary(whole.to_dict(), resumed.to_dict())
