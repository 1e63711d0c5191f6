"""Recordings: what is written reads back (float32), inspect, bad files, live streaming over gRPC.

Nothing here needs a display: recordings are written to files or streamed to
a `rerun --save` gRPC server bound to 127.0.0.1, and read back with
tfibre.record.read_frames.
"""

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tfibre import record
from tfibre.cli import main
from tfibre.constraints import contact_geometry
from tfibre.engine import Simulation
from tfibre.record import RecordingError, Recorder, inspect_recording, read_frames
from tfibre.scene import load_scene
from tfibre.state import SPHERE

# dense enough for clusters and contacts, two static chunks (768 fibres), about 18 L/U0
DENSE = ["fibres.concentration=3", "column.width=4", "column.depth=4", "column.height=16"]
SHORT = ["column.height=16", "column.width=4", "column.depth=4"]
RERUN = shutil.which("rerun") or str(Path(sys.executable).parent / "rerun")


def _contact_points(model, state):
    """Contact points on fibre b, from the contact geometry itself (not the step report)."""
    rows = np.arange(len(state.contacts))
    if rows.size == 0:
        return np.zeros((0, 3), np.float32)
    _, lam, _, _ = contact_geometry(model, state, rows)
    fibre = state.contacts.pairs[:, 1]
    return (state.centres[fibre] + lam[:, 1:2] * state.directions[fibre]).astype(np.float32)


class Spy:
    """Observer after the Recorder: copies the state at every frame the Recorder logs."""

    def __init__(self, recorder):
        self.recorder = recorder
        self.frames = []
        self._seen = 0

    def _capture(self, model, state, report):
        if self.recorder.frames == self._seen:
            return
        self._seen = self.recorder.frames
        cluster = state.contacts.sphere_cluster()
        pairs = state.contacts.pairs
        self.frames.append({
            "time": state.time,
            "segments": record._segments(state.centres, state.directions),
            "sphere": state.sphere_position.astype(np.float32),
            "cluster": cluster.copy(),
            "touching": np.sort(pairs[pairs[:, 0] == SPHERE, 1]) if len(pairs) else np.zeros(0, int),
            "contacts": _contact_points(model, state),
            "speed": None if report is None else float(np.linalg.norm(report.sphere_velocity)),
        })

    def start(self, model, state):
        self._capture(model, state, None)

    def step(self, model, state, report):
        self._capture(model, state, report)

    def finish(self, model, state, summary):
        self._capture(model, state, None)


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    path = str(tmp_path_factory.mktemp("rec") / "dense.rrd")
    scene = load_scene(None, DENSE)
    simulation = Simulation(scene)
    recorder = Recorder(path, scene.output.frame_interval)
    spy = Spy(recorder)
    simulation.observers = [recorder, spy]
    summary = simulation.run()
    assert summary["status"] == "completed"
    assert recorder.error is None
    return path, spy.frames, summary, simulation.model


def _nearest(frames, predicate):
    return next(f for f in frames if predicate(f))


def test_frames_read_back_to_the_logged_state_in_float32(recorded):
    path, truth, summary, model = recorded
    with_cluster = _nearest(truth, lambda f: len(f["cluster"]) >= 2)
    with_contact = _nearest(truth[len(truth) // 2:], lambda f: len(f["contacts"]) >= 1)
    picks = [truth[0], truth[len(truth) // 3], with_cluster, with_contact, truth[-1]]
    times = [f["time"] for f in picks]
    frames = read_frames(path, times)
    assert [f.time for f in frames] == pytest.approx(times, abs=1e-9)
    for got, want in zip(frames, picks):
        np.testing.assert_array_equal(got.segments, want["segments"].astype(np.float64))
        np.testing.assert_array_equal(got.sphere_centre, want["sphere"].astype(np.float64))
        assert got.sphere_radius == pytest.approx(0.5 * model.sphere_diameter)
        assert got.fibre_radius == pytest.approx(0.5 / model.aspect_ratio)
        assert np.flatnonzero(got.in_cluster).tolist() == want["cluster"].tolist()
        assert np.flatnonzero(got.touching).tolist() == want["touching"].tolist()
        np.testing.assert_array_equal(got.contacts, want["contacts"].astype(np.float64))
        assert len(got.contact_forces) == len(got.contacts) and np.all(got.contact_forces >= 0)
        # the path: the sphere centre at every frame up to this one
        upto = [f["sphere"] for f in truth if f["time"] <= want["time"] + 1e-12]
        np.testing.assert_array_equal(got.path, np.array(upto, np.float64))
        assert got.metrics["contacting_fibres"] == len(want["cluster"])
        if want["speed"] is not None:
            assert got.metrics["sphere_speed"] == pytest.approx(want["speed"], rel=1e-12)
        np.testing.assert_array_equal(got.column, model.column_size)
    assert any(np.any(f.contact_forces > 0) for f in read_frames(
        path, [f["time"] for f in truth if len(f["contacts"])][:20]))


def test_reading_between_frames_gives_the_latest_frame_at_or_before(recorded):
    path, truth, _, _ = recorded
    a, b = truth[40], truth[41]
    between = 0.5 * (a["time"] + b["time"])
    late = read_frames(path, [between, 1e6])
    assert late[0].time == pytest.approx(a["time"], abs=1e-9)
    np.testing.assert_array_equal(late[0].sphere_centre, a["sphere"].astype(np.float64))
    assert late[1].time == pytest.approx(truth[-1]["time"], abs=1e-9)
    with pytest.raises(ValueError):
        read_frames(path, [-1.0])


def test_metrics_and_timelines(recorded):
    path, truth, summary, _ = recorded
    last = read_frames(path, [truth[-1]["time"]])[0]
    assert last.metrics["running_cd"] == pytest.approx(summary["drag_coefficient"], rel=1e-9)
    assert last.path[-1, 2] == pytest.approx(0.0, abs=1e-6)
    events = [f.event for f in read_frames(path, [f["time"] for f in truth[::10]])]
    assert events == sorted(events) and events[-1] > 0
    total = sum(summary["events"][k] for k in ("contact_made_sphere_fibre", "contact_made_fibre_fibre",
                                               "broken_by_force", "broken_by_sliding_off"))
    assert 0 < last.event <= 2 * total + 10
    assert all(np.isfinite(v) for k, v in last.metrics.items())


def test_inspect_and_the_blueprint_travel_with_the_file(recorded, capsys):
    path, truth, summary, model = recorded
    info = inspect_recording(path)
    assert info["frames"] == len(truth)
    assert info["duration"] == pytest.approx(summary["sim_time"], abs=1e-9)
    assert info["summary"] == json.loads(json.dumps(summary))
    assert "concentration = 3" in info["scene"] and info["fibre_count"] == model.fibre_count
    import rerun.chunk as rc
    assert rc.RrdReader(path).blueprints(), "the default blueprint is missing"
    assert main(["inspect", path]) == 0
    out = capsys.readouterr().out
    assert f"{len(truth)} frames" in out and f"duration {summary['sim_time']:.4f}" in out
    assert "[fibres]" in out and f"{summary['drag_coefficient']:.4f}" in out
    assert main(["inspect", path, "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["frames"] == len(truth)


def _other_recording(path, application="someone-else"):
    import rerun as rr
    stream = rr.RecordingStream(application, make_default=False)
    stream.save(str(path))
    stream.set_time("sim_time", duration=0.0)
    stream.log("/points", rr.Points3D([[0.0, 0.0, 0.0]]))
    stream.flush()
    stream.disconnect()
    return str(path)


def test_bad_files_get_one_line_and_exit_2(recorded, tmp_path, capsys):
    path = recorded[0]
    data = Path(path).read_bytes()
    bad = {"missing": str(tmp_path / "missing.rrd"), "folder": str(tmp_path)}
    bad["random"] = str(tmp_path / "random.rrd")
    Path(bad["random"]).write_bytes(np.random.default_rng(0).bytes(4096))
    bad["empty"] = str(tmp_path / "empty.rrd")
    Path(bad["empty"]).write_bytes(b"")
    for fraction in (0.05, 0.5, 0.97):
        name = f"truncated-{fraction}"
        bad[name] = str(tmp_path / f"{name}.rrd")
        Path(bad[name]).write_bytes(data[:int(len(data) * fraction)])
    bad["other"] = _other_recording(tmp_path / "other.rrd")
    bad["tfibre-id-only"] = _other_recording(tmp_path / "tfibre-id.rrd", "tfibre")
    for name, bad_path in bad.items():
        for command in (["inspect", bad_path], ["render", bad_path, "--time", "1"]):
            assert main(command) == 2, (name, command)
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and err.startswith("tfibre: error: "), (name, err)
            assert "Traceback" not in err
        with pytest.raises(RecordingError):
            read_frames(bad_path, [0.0])
    messages = {}
    for name in ("random", "truncated-0.5", "other"):
        with pytest.raises(RecordingError) as caught:
            inspect_recording(bad[name])
        messages[name] = str(caught.value)
    assert "not a Rerun recording" in messages["random"]
    assert "truncated" in messages["truncated-0.5"]
    assert "not a tfibre one" in messages["other"]


def test_live_url_forms():
    assert record.live_url(None) == "rerun+http://127.0.0.1:9876/proxy"
    assert record.live_url("9000") == "rerun+http://127.0.0.1:9000/proxy"
    assert record.live_url("example.org:9000") == "rerun+http://example.org:9000/proxy"
    assert record.live_url("rerun+https://h:1/proxy") == "rerun+https://h:1/proxy"
    for bad in ("http://h:1", "h", "h:port", "h:0"):
        with pytest.raises(ValueError):
            record.live_url(bad)


def _free_port() -> int:
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_live_without_a_viewer_is_one_line_and_exit_2(capsys):
    port = _free_port()
    assert main(["run", "--set", "column.height=16", "--quiet", "--live", f"127.0.0.1:{port}"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no Rerun viewer is listening" in err


def test_live_streams_to_a_local_grpc_server(tmp_path):
    port = _free_port()
    saved = tmp_path / "live.rrd"
    # its own process group: the `rerun` script starts the viewer binary as a child, and both must stop
    server = subprocess.Popen([RERUN, "--bind", "127.0.0.1", "--port", str(port), "--save", str(saved)],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 30
        while True:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
                break
            except OSError:
                assert server.poll() is None and time.monotonic() < deadline, "no gRPC server"
                time.sleep(0.1)
        summary_path, both = tmp_path / "s.json", tmp_path / "both.rrd"
        code = main(["run", "--quiet", "--summary", str(summary_path), "--live", f"127.0.0.1:{port}",
                     "--record", str(both), *sum((["--set", s] for s in SHORT), [])])
        assert code == 0
        summary = json.loads(summary_path.read_text())
        deadline = time.monotonic() + 20
        while True:   # the server writes what it received; wait for the summary to arrive
            try:
                info = inspect_recording(str(saved))
                break
            except RecordingError:
                assert time.monotonic() < deadline, "the live stream did not arrive"
                time.sleep(0.2)
    finally:
        os.killpg(server.pid, signal.SIGINT)
        try:
            server.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        try:
            os.killpg(server.pid, signal.SIGKILL)     # whatever of the group is left
        except ProcessLookupError:
            pass
        server.wait()
    assert info["summary"]["drag_coefficient"] == pytest.approx(summary["drag_coefficient"])
    assert info["duration"] == pytest.approx(summary["sim_time"], abs=1e-9)
    last, = read_frames(str(saved), [summary["sim_time"]])
    assert last.sphere_centre[2] == pytest.approx(0.0, abs=1e-6)
    assert len(last.segments) == summary["fibre_count"]
    # --live with --record: the file holds the same frames
    assert inspect_recording(str(both))["frames"] == info["frames"]
    middle = 0.5 * summary["sim_time"]
    streamed, written = read_frames(str(saved), [middle])[0], read_frames(str(both), [middle])[0]
    np.testing.assert_array_equal(streamed.segments, written.segments)
    np.testing.assert_array_equal(streamed.path, written.path)


def test_in_process_writer_and_unwritable_paths(tmp_path, capsys):
    scene = load_scene(None, SHORT + ["output.frame_interval=0.5"])
    path = str(tmp_path / "fg.rrd")
    simulation = Simulation(scene)
    simulation.observers = [Recorder(path, scene.output.frame_interval, background=False)]
    summary = simulation.run()
    info = inspect_recording(path)
    assert info["frames"] == pytest.approx(summary["sim_time"] / 0.5 + 2, abs=1)
    assert os.path.getsize(path) < 400_000
    code = main(["run", "--set", "column.height=16", "--quiet", "--record",
                 str(tmp_path / "no" / "such" / "folder" / "x.rrd")])
    assert code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "x.rrd" in err


def test_an_interrupted_run_leaves_a_readable_file_that_says_so(tmp_path):
    scene = load_scene(None, SHORT)
    simulation = Simulation(scene)
    path = str(tmp_path / "cut.rrd")
    recorder = Recorder(path, scene.output.frame_interval)
    recorder.start(simulation.model, simulation.state)
    assert recorder._writer.close() is None       # the simulation's process stops here
    with pytest.raises(RecordingError, match="summary is missing"):
        inspect_recording(path)


def test_hydrodynamic_recording_logs_fibres_that_moved_visibly_coloured_by_speed(tmp_path, monkeypatch):
    """With hydrodynamics every fibre moves: static chunks are slabs in height, re-logged only
    when a fibre in them moved more than HYDRO_RECORD_TOLERANCE, so every frame reads back
    within that of the true state; the recording says it has hydrodynamics and colours the
    static fibres by speed (the slow ones at the plain fibre colour)."""
    from tfibre.record import recorder as recorder_module
    from tfibre.record.layout import FIBRE_COLOUR, speed_colours, speeds_from_colours

    tolerance = 0.02                     # slabs and skipping (off by default, see the recorder)
    monkeypatch.setattr(recorder_module, "HYDRO_RECORD_TOLERANCE", tolerance)
    monkeypatch.setattr(recorder_module, "HYDRO_CHUNK", 64)
    path = str(tmp_path / "hydro.rrd")
    scene = load_scene(None, ["physics.hydrodynamics=true", "fibres.concentration=1", "column.width=3",
                              "column.depth=3", "column.height=16", "output.frame_interval=0.5",
                              "numerics.hydro_refresh=0.03"])                 # the recording, not the physics
    simulation = Simulation(scene)
    recorder = Recorder(path, scene.output.frame_interval)
    spy = Spy(recorder)
    simulation.observers = [recorder, spy]
    assert simulation.run()["status"] == "completed"
    assert recorder.error is None and len(recorder._chunks) == 3          # 144 fibres, 64 a slab
    truth = spy.frames
    frames = read_frames(path, [f["time"] for f in truth])
    worst = max(float(np.max(np.abs(got.segments - want["segments"]))) for got, want in zip(frames, truth))
    assert 1e-3 < worst <= 2 * tolerance                                 # ends: centre + p/2 both off
    from tfibre.record.reader import _open
    assert bool(_open(path).properties["hydrodynamics"]) is True
    assert np.array_equal(speed_colours(np.array([0.0, 1e-4]))[:, :3], [FIBRE_COLOUR] * 2)
    assert speed_colours(np.array([1.0]))[0, 0] == 255
    # the speeds come back from the colours, to their resolution (4.5 % in speed)
    speeds = np.array([0.012, 0.05, 0.3, 0.9])
    np.testing.assert_allclose(speeds_from_colours(speed_colours(speeds)[:, 0]), speeds, rtol=0.025)
    static = ~(frames[-1].in_cluster | frames[-1].touching)
    assert frames[-1].speed is not None and np.all(frames[-1].speed[static] >= 1e-2)
