"""Tests for tfibre.scene: loading, overrides, round-trips and one-line validation errors."""

import dataclasses
import json
import re

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from tfibre.scene import (
    SECTIONS, Scene, SceneError, builtin_scenes, load_configuration, load_scene, scene_from_dict,
)


def error_of(func, *args, **kwargs) -> str:
    """The message of the SceneError raised by func; it must be one line."""
    with pytest.raises(SceneError) as info:
        func(*args, **kwargs)
    message = str(info.value)
    assert "\n" not in message
    return message


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return str(path)


# -- defaults, round trips, built-ins ---------------------------------------------------

def test_defaults_round_trip(tmp_path):
    scene = scene_from_dict({})
    assert scene == Scene()
    json.dumps(scene.to_dict())
    assert list(scene.to_dict()) == list(SECTIONS)
    assert load_scene(write(tmp_path, "s.toml", scene.to_toml())) == scene


def test_builtin_default_matches_spec():
    scene = load_scene()
    assert scene == load_scene("default")
    assert (scene.column.width, scene.column.depth, scene.column.height) == (6.0, 6.0, 24.0)
    assert scene.fibres.concentration == 0.5
    assert scene.fibre_count == 432
    assert scene.column_top == 24.0


@pytest.mark.parametrize("name", list(builtin_scenes()))
def test_every_builtin_loads(name, tmp_path):
    scene = load_scene(name)
    assert scene.scene.name == name
    description = builtin_scenes()[name]
    assert description and "\n" not in description
    count = re.search(r"([\d,]+) fibres", description)
    assert count and int(count.group(1).replace(",", "")) == scene.fibre_count
    assert load_scene(write(tmp_path, "s.toml", scene.to_toml())) == scene
    json.dumps(scene.to_dict())


def test_builtin_list():
    names = builtin_scenes()
    assert next(iter(names)) == "default"
    assert set(names) == {"default", "paper-dilute", "paper-n0.5", "paper-n1", "paper-n2",
                          "paper-n12", "vertical", "pinned-bed", "monolayer"}
    assert load_scene("paper-n12").fibre_count == 24_576
    assert load_scene("vertical").fibres.orientation == "vertical"
    bed = load_scene("pinned-bed")
    assert bed.fibres.pinned and bed.sphere.diameter == 0.1


@settings(max_examples=50, deadline=None)
@given(
    name=st.text(max_size=20),
    seed=st.integers(0, 2**63),
    # no subnormals: once Taichi is initialized in the process, the CPU flushes them to zero
    ratio=st.floats(1.0, 1e6, exclude_min=True, allow_subnormal=False),
    concentration=st.floats(0.0, 2.0, allow_subnormal=False),
    step=st.floats(1e-5, 1.0, allow_subnormal=False),   # smaller steps do not fit in memory (refused)
    events=st.integers(1, 10**12),
)
def test_round_trip_random(tmp_path_factory, name, seed, ratio, concentration, step, events):
    scene = scene_from_dict({
        "scene": {"name": name, "seed": seed},
        "fibres": {"aspect_ratio": ratio, "concentration": concentration},
        "numerics": {"max_step": step, "max_events": events},
        "output": {"recording": name},
    })
    path = tmp_path_factory.mktemp("rt") / "s.toml"
    path.write_text(scene.to_toml(), encoding="utf-8")
    assert load_scene(str(path)) == scene


def test_int_accepted_for_float():
    scene = scene_from_dict({"sphere": {"diameter": 1}})
    assert scene.sphere.diameter == 1.0 and isinstance(scene.sphere.diameter, float)


# -- overrides ---------------------------------------------------------------------------

def test_overrides():
    scene = load_scene("default", ["fibres.concentration=1", "physics.hydrodynamics=false",
                                   "fibres.orientation=vertical", " sphere.diameter = 0.25 ",
                                   'output.recording="out.rrd"', "output.summary=run/summary.json"])
    assert scene.fibres.concentration == 1.0 and isinstance(scene.fibres.concentration, float)
    assert scene.physics.hydrodynamics is False
    assert scene.fibres.orientation == "vertical"
    assert scene.sphere.diameter == 0.25
    assert scene.output.recording == "out.rrd"
    assert scene.output.summary == "run/summary.json"
    assert scene.column.width == 6.0  # the rest of the built-in is kept


@pytest.mark.parametrize("override", ["fibres.concentration", "concentration=1", "fibres.=1",
                                      ".x=1", "fibres.concentration.x=1", "=1", "fibres.concentration=1\nx=2"])
def test_malformed_override(override):
    message = error_of(load_scene, None, [override])
    assert "override" in message and "malformed" in message


def test_override_unknown_and_bad_value():
    assert "unknown section" in error_of(load_scene, None, ["fibre.concentration=1"])
    message = error_of(load_scene, None, ["fibres.density=1"])
    assert "fibres.density" in message and "concentration" in message
    message = error_of(load_scene, None, ["fibres.concentration=-1"])
    assert "fibres.concentration = -1" in message and ">= 0" in message


def test_relative_configuration_resolved_against_scene_file(tmp_path):
    (tmp_path / "sub").mkdir()
    path = write(tmp_path / "sub", "s.toml", '[fibres]\nconfiguration = "conf.npz"\n')
    scene = load_scene(path)
    assert scene.fibres.configuration == str(tmp_path / "sub" / "conf.npz")
    assert scene.fibres.configuration.startswith("/")


# -- bad scenes: every message names the key and the value --------------------------------

BAD = [
    ({"fibers": {}}, ["fibers", "unknown section", "fibres"]),
    ({"fibres": {"density": 1.0}}, ["fibres.density = 1.0", "unknown key", "concentration"]),
    ({"fibres": 3}, ["fibres = 3", "not a table"]),
    ({"fibres": {"aspect_ratio": "20"}}, ["fibres.aspect_ratio = '20'", "wrong type"]),
    ({"fibres": {"pinned": 1}}, ["fibres.pinned = 1", "wrong type", "true or false"]),
    ({"scene": {"seed": 1.5}}, ["scene.seed = 1.5", "wrong type", "integer"]),
    ({"scene": {"seed": True}}, ["scene.seed = True", "wrong type"]),
    ({"scene": {"seed": -1}}, ["scene.seed = -1", ">= 0"]),
    ({"sphere": {"diameter": float("inf")}}, ["sphere.diameter = inf", "finite"]),
    ({"sphere": {"diameter": float("nan")}}, ["sphere.diameter = nan", "finite"]),
    ({"fibres": {"aspect_ratio": 1.0}}, ["fibres.aspect_ratio = 1.0", "> 1"]),
    ({"fibres": {"aspect_ratio": 0.5}}, ["fibres.aspect_ratio = 0.5", "> 1"]),
    ({"sphere": {"diameter": 0.0}}, ["sphere.diameter = 0.0", "> 0"]),
    ({"sphere": {"diameter": -0.5}}, ["sphere.diameter = -0.5", "> 0"]),
    ({"sphere": {"start_height": -1.0}}, ["sphere.start_height = -1.0", ">= 0"]),
    ({"fibres": {"concentration": -0.1}}, ["fibres.concentration = -0.1", ">= 0"]),
    ({"fibres": {"orientation": "random"}}, ["fibres.orientation = 'random'", "isotropic"]),
    ({"column": {"width": 0.5}}, ["column.width = 0.5", "narrower than a fibre", ">= 1"]),
    ({"column": {"depth": 0.99}}, ["column.depth = 0.99", "narrower than a fibre", ">= 1"]),
    ({"column": {"height": 15.0}}, ["column.height = 15.0", "measurement window", "> 15"]),
    ({"column": {"height": 10}}, ["column.height = 10", "measurement window", "> 15"]),
    ({"physics": {"hydrodynamics": True, "friction": 0.4}}, ["physics.hydrodynamics = true", "not implemented with friction yet"]),
    ({"physics": {"friction": -0.3}}, ["physics.friction = -0.3", "cannot be negative"]),
    ({"scene": {"kind": "monolayer", "seed": -1}}, ["scene.seed = -1", "non-negative"]),
    ({"scene": {"kind": "gel"}}, ["scene.kind = 'gel'", "suspension"]),
    ({"numerics": {"max_step": 0.0}}, ["numerics.max_step = 0.0", "<= 1"]),
    ({"numerics": {"max_step": 2.0}}, ["numerics.max_step = 2.0", "<= 1"]),
    ({"numerics": {"gap_tolerance": 0.01}}, ["numerics.gap_tolerance = 0.01", "1e-3"]),
    ({"numerics": {"lcp_tolerance": 0.0}}, ["numerics.lcp_tolerance = 0.0", "1e-3"]),
    ({"numerics": {"stall_time": 0.0}}, ["numerics.stall_time = 0.0", "> 0"]),
    ({"numerics": {"stall_distance": -1.0}}, ["numerics.stall_distance = -1.0", "> 0"]),
    ({"numerics": {"max_events": 0}}, ["numerics.max_events = 0", ">= 1"]),
    ({"output": {"frame_interval": 0.0}}, ["output.frame_interval = 0.0", "> 0"]),
    ({"numerics": {"contact_turn": 2.0}}, ["numerics.contact_turn = 2.0", "[0, 1]"]),
    ({"output": {"recording": 5}}, ["output.recording = 5", "string"]),
    ({"fibres": {"concentration": 1000.0}}, ["fibres.concentration = 1000.0", "too large", "2,000,000"]),
]


@pytest.mark.parametrize("data, parts", BAD, ids=[str(d) for d, _ in BAD])
def test_bad_scene(data, parts):
    message = error_of(scene_from_dict, data, source="test.toml")
    assert message.startswith("test.toml: ")
    for part in parts:
        assert part in message


def test_bad_scene_file_names_file_and_key(tmp_path):
    path = write(tmp_path, "bad.toml", "[fibres]\naspect_ratio = 1\n")
    message = error_of(load_scene, path)
    assert path in message and "fibres.aspect_ratio = 1" in message and "> 1" in message


def test_missing_file(tmp_path):
    path = str(tmp_path / "nope.toml")
    message = error_of(load_scene, path)
    assert path in message and "no such file" in message and "paper-n1" in message


def test_unparsable_toml(tmp_path):
    path = write(tmp_path, "broken.toml", "[fibres\nconcentration = = 1\n")
    message = error_of(load_scene, path)
    assert path in message and "not valid TOML" in message


def test_huge_configuration_count_not_checked_when_file_given():
    scene = scene_from_dict({"fibres": {"concentration": 1000.0, "configuration": "/x.npz"}})
    assert scene.fibres.configuration == "/x.npz"


def test_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        Scene().fibres.concentration = 1.0


# -- configuration files -----------------------------------------------------------------

SCENE = scene_from_dict({"column": {"width": 4.0, "depth": 4.0, "height": 20.0}})


def test_configuration_npz(tmp_path):
    path = tmp_path / "c.npz"
    np.savez(path, centres=[[1, 1, 1], [4, 4, 20]], directions=[[0, 0, 2], [1, 1, 0]],
             sphere_position=[2, 2, 21])
    centres, directions, sphere = load_configuration(str(path), SCENE)
    assert centres.dtype == np.float64 and centres.shape == (2, 3)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0)
    np.testing.assert_allclose(directions[0], [0, 0, 1])
    np.testing.assert_array_equal(sphere, [2, 2, 21])


def test_configuration_toml(tmp_path):
    path = write(tmp_path, "c.toml", "fibres = [[1, 1, 1, 0, 3, 0], [0.5, 0.5, 0.5, 1, 0, 0]]\n")
    centres, directions, sphere = load_configuration(path, SCENE)
    np.testing.assert_array_equal(centres, [[1, 1, 1], [0.5, 0.5, 0.5]])
    np.testing.assert_array_equal(directions, [[0, 1, 0], [1, 0, 0]])
    assert sphere is None
    centres, directions, sphere = load_configuration(
        write(tmp_path, "e.toml", "fibres = []\nsphere_position = [1, 1, 25]\n"), SCENE)
    assert centres.shape == (0, 3) and directions.shape == (0, 3)
    np.testing.assert_array_equal(sphere, [1, 1, 25])


def npz(tmp_path, **arrays):
    path = tmp_path / "bad.npz"
    np.savez(path, **arrays)
    return str(path)


GOOD = {"centres": [[1.0, 1.0, 1.0]], "directions": [[0.0, 0.0, 1.0]]}
BAD_NPZ = [
    ({"centres": [[1.0, 1.0]], "directions": [[0.0, 0.0, 1.0]]}, "centres has shape (1, 2)"),
    ({"centres": [[1.0, 1.0, 1.0]], "directions": [0.0, 0.0, 1.0]}, "directions has shape (3,)"),
    ({**GOOD, "directions": [[0.0, 0.0, 1.0], [0.0, 0.0, 1.0]]}, "1 centres but 2 directions"),
    ({**GOOD, "directions": [[0.0, 0.0, 0.0]]}, "fibre 0: direction is zero"),
    ({**GOOD, "centres": [[1.0, 1.0, np.nan]]}, "fibre 0: centre"),
    ({"centres": [[1.0, 1.0, 1.0], [5.0, 1.0, 1.0]], "directions": [[0, 0, 1], [0, 0, 1]]},
     "fibre 1: centre [5.0, 1.0, 1.0] is outside the column"),
    ({**GOOD, "centres": [[1.0, 1.0, -0.1]]}, "outside the column"),
    ({"centres": [[1.0, 1.0, 1.0]]}, "missing array 'directions'"),
    ({"directions": [[0.0, 0.0, 1.0]]}, "missing array 'centres'"),
    ({**GOOD, "sphere_position": [1.0, 2.0]}, "sphere_position has shape (2,)"),
    ({**GOOD, "sphere_position": [1.0, 2.0, np.inf]}, "sphere_position"),
    ({**GOOD, "centers": [[1.0, 1.0, 1.0]]}, "unknown array 'centers'"),
    ({**GOOD, "centres": [["a", "b", "c"]]}, "centres has dtype"),
]


@pytest.mark.parametrize("arrays, part", BAD_NPZ, ids=[p for _, p in BAD_NPZ])
def test_bad_configuration_npz(tmp_path, arrays, part):
    path = npz(tmp_path, **arrays)
    message = error_of(load_configuration, path, SCENE)
    assert message.startswith(path + ": ") and part in message


BAD_CONF_TOML = [
    ("fibres = [[1, 1, 1, 0, 0]]", "fibre 0:"),
    ("fibres = [[1, 1, 1, 0, 0, 1], [1, 1, 1, 0, 0, 0]]", "fibre 1: direction is zero"),
    ("fibres = [[1, 1, 30, 0, 0, 1]]", "outside the column"),
    ("fibres = [[1, 1, 1, true, 0, 1]]", "fibre 0:"),
    ("fibres = 3", "not a list"),
    ("sphere_position = [1, 1, 1]", "missing key 'fibres'"),
    ('fibres = []\nsphere_position = ["a", 1, 1]', "sphere_position"),
    ("fibres = []\nsphere_position = [1, 1]", "sphere_position has shape (2,)"),
    ("fibres = []\nsphere = [1, 1, 1]", "unknown key 'sphere'"),
    ("fibres = [[1, 1, 1, 0, 0, 1]", "not valid TOML"),
]


@pytest.mark.parametrize("text, part", BAD_CONF_TOML, ids=[p for _, p in BAD_CONF_TOML])
def test_bad_configuration_toml(tmp_path, text, part):
    path = write(tmp_path, "bad.toml", text + "\n")
    message = error_of(load_configuration, path, SCENE)
    assert message.startswith(path + ": ") and part in message


def test_bad_configuration_file(tmp_path):
    assert "no such file" in error_of(load_configuration, str(tmp_path / "x.npz"), SCENE)
    assert "no such file" in error_of(load_configuration, str(tmp_path / "x.toml"), SCENE)
    assert "(valid: .npz, .toml)" in error_of(load_configuration, write(tmp_path, "c.csv", "1"), SCENE)
    assert "cannot read .npz" in error_of(load_configuration, write(tmp_path, "c.npz", "junk"), SCENE)


def test_presets_set_the_knobs_a_scene_does_not_set_and_the_resolved_scene_records_both():
    from tfibre.scene import PRESETS, Numerics

    default = load_scene(None)
    assert load_scene(None, ["numerics.preset=default"]).numerics == default.numerics
    accurate = load_scene(None, ["numerics.preset=accurate", "numerics.max_step=0.02"])
    assert accurate.numerics.preset == "accurate" and accurate.numerics.max_step == 0.02   # explicit wins
    for key, value in PRESETS["accurate"].items():
        if key != "max_step":
            assert getattr(accurate.numerics, key) == value
    assert accurate.numerics.stall_time == Numerics().stall_time      # not a preset knob
    again = scene_from_dict(accurate.to_dict())                        # the resolved scene reloads
    assert again == accurate and again.to_dict()["numerics"]["preset"] == "accurate"
    fast = load_scene(accurate, ["numerics.preset=fast"])              # switching a resolved scene
    assert fast.numerics.max_step == 0.02 and fast.numerics.contact_turn == PRESETS["fast"]["contact_turn"]
    assert fast.numerics.lcp_tolerance == Numerics().lcp_tolerance
    with pytest.raises(SceneError, match="numerics.preset = 'quick': unknown preset"):
        load_scene(None, ["numerics.preset=quick"])


def test_the_fast_preset_sets_the_hydrodynamic_knobs_and_default_keeps_the_papers_method():
    fast = load_scene(None, ["numerics.preset=fast", "physics.hydrodynamics=true"]).numerics
    assert (fast.hydro_refresh, fast.hydro_refresh_bands, fast.hydro_far_distance, fast.hydro_tolerance) == \
        (0.1, 3, 4.0, 1e-8)
    default = load_scene(None, ["physics.hydrodynamics=true"]).numerics
    assert (default.hydro_refresh, default.hydro_refresh_bands, default.hydro_far_distance,
            default.hydro_tolerance) == (0.0, 0, 0.0, 1e-12)
    mine = load_scene(None, ["numerics.preset=fast", "numerics.hydro_refresh=0"]).numerics
    assert mine.hydro_refresh == 0.0 and mine.hydro_far_distance == 4.0          # explicit wins


def test_every_preset_runs_a_short_scene_to_completion():
    from tfibre.engine import Simulation

    sets = ["column.height=16", "column.width=4", "column.depth=4", "fibres.concentration=2"]
    steps = {}
    for preset in ("fast", "default", "accurate"):
        summary = Simulation(load_scene(None, sets + [f"numerics.preset={preset}"])).run()
        assert summary["status"] == "completed" and summary["max_sphere_rise"] <= 1e-9
        steps[preset] = summary["steps"]
    assert steps["fast"] < steps["default"] < steps["accurate"]


# -- failing early: memory, the sphere's start, configurations ----------------------------

@pytest.mark.parametrize("override, key", [
    ("output.sample_interval=1e-9", "output.sample_interval"),
    ("output.depth_bin=1e-9", "output.depth_bin"),
    ("numerics.max_step=1e-8", "numerics.max_step"),
])
def test_scenes_that_cannot_fit_in_memory_are_refused_naming_the_key(override, key, monkeypatch):
    monkeypatch.delenv("TFIBRE_MEMORY_GIB", raising=False)
    message = error_of(load_scene, None, [override])
    assert message.count(key) == 1 and "GiB" in message and "8 GiB limit" in message
    bound = float(re.search(r"valid: at least ([0-9.e+-]+) here", message).group(1))
    section, name = key.split(".")
    assert getattr(getattr(load_scene(None, [f"{key}={bound * 1.01}"]), section), name) > bound


def test_hydrodynamic_scene_too_large_for_its_dense_arrays_is_refused_with_the_largest_concentration(monkeypatch):
    """physics.hydrodynamics keeps N x N arrays (80 bytes a pair): nL^3 = 12 in 6 x 6 x 32 (13,824
    fibres, 14 GiB) is refused naming the key and the largest concentration that fits; that
    concentration loads, and without hydrodynamics the same scene needs no such memory."""
    monkeypatch.delenv("TFIBRE_MEMORY_GIB", raising=False)
    column = ["column.width=6", "column.depth=6", "column.height=32"]
    message = error_of(load_scene, None, column + ["physics.hydrodynamics=true", "fibres.concentration=12"])
    assert "physics.hydrodynamics = true" in message and "13,824 fibres" in message and "8 GiB limit" in message
    largest = float(re.search(r"fibres.concentration at most ([0-9.e+-]+)", message).group(1))
    assert 8.0 < largest < 12.0
    load_scene(None, column + ["physics.hydrodynamics=true", f"fibres.concentration={0.99 * largest}"])
    load_scene(None, column + ["fibres.concentration=12"])


def test_very_wide_empty_column_is_refused_by_its_grid(monkeypatch):
    monkeypatch.delenv("TFIBRE_MEMORY_GIB", raising=False)
    sets = ["fibres.concentration=0", "column.width=100000", "column.depth=100000"]
    assert "broad-phase grid" in error_of(load_scene, None, sets)
    assert "column.width" in error_of(load_scene, None, sets)
    load_scene(None, ["fibres.concentration=0", "column.width=2000", "column.depth=2000"])


def test_memory_limit_is_set_by_the_environment(monkeypatch):
    from tfibre.scene import MEMORY_LIMIT_GIB, estimate_memory, memory_limit_bytes

    monkeypatch.delenv("TFIBRE_MEMORY_GIB", raising=False)
    assert memory_limit_bytes() == MEMORY_LIMIT_GIB * 2**30 == 8 * 2**30
    sets = ["output.sample_interval=1e-6"]     # a 25 L fall: 2.5e7 samples, about 19 GiB
    error_of(load_scene, None, sets)
    monkeypatch.setenv("TFIBRE_MEMORY_GIB", "64")
    scene = load_scene(None, sets)
    assert scene.output.sample_interval == 1e-6
    assert 16 * 2**30 < estimate_memory(scene)["output.sample_interval"] < 64 * 2**30


def test_default_start_height_is_auto_and_fits_any_sphere(tmp_path):
    """"auto" keeps 1 L wherever the sphere there touches no fibre (so every scene valid before
    keeps its start, bit for bit), and otherwise starts it clear of every fibre."""
    from tfibre.scene import auto_start_height
    from tfibre.state import initial_state

    assert Scene().sphere.start_height == "auto"
    for sigma in (0.02, 0.5, 0.99):
        _, state = initial_state(load_scene(None, [f"sphere.diameter={sigma}"]))
        assert state.sphere_position[2] == 24.0 + 1.0
    for sigma in (3.0, 10.0):
        scene = load_scene(None, [f"sphere.diameter={sigma}", "column.width=12", "column.depth=12"])
        _, state = initial_state(scene)
        assert state.sphere_position[2] == 24.0 + auto_start_height(sigma)
        assert auto_start_height(sigma) == pytest.approx(0.5 + 0.5 * sigma + 0.01)
    _, state = initial_state(load_scene(None, ["sphere.diameter=1.5", "fibres.concentration=0"]))
    assert state.sphere_position[2] == 25.0                 # nothing in the way: 1 L as before
    message = error_of(lambda: initial_state(load_scene(None, ["sphere.diameter=3", "sphere.start_height=1"])))
    assert "sphere.start_height = 1.0" in message           # a height set by hand is kept
    assert load_scene(None, ["sphere.start_height=auto"]) == load_scene(None, ['sphere.start_height="auto"'])
    assert "sphere.start_height" in error_of(load_scene, None, ["sphere.start_height=high"])
    assert load_scene(write(tmp_path, "s.toml", Scene().to_toml())) == Scene()


def _configuration(tmp_path, fibres, sphere=None):
    text = f"fibres = {fibres}\n" + (f"sphere_position = {sphere}\n" if sphere is not None else "")
    return write(tmp_path, "config.toml", text)


@pytest.mark.parametrize("sphere, part", [
    ([-0.5, 2, 21], "outside the column's cross-section"),
    ([2, 4.5, 21], "outside the column's cross-section"),
    ([2, 2, 9.5], "inside the C_d window"),
])
def test_configuration_sphere_outside_the_section_or_inside_the_window_names_the_file(tmp_path, sphere, part):
    path = _configuration(tmp_path, [[1, 1, 5, 1, 0, 0]], sphere)
    message = error_of(load_configuration, path, SCENE)
    assert message.startswith(path) and part in message and "sphere_position" in message
    assert "start_height" not in message


def test_configuration_sphere_on_a_fibre_names_the_file_not_the_start_height(tmp_path):
    from tfibre.state import initial_state

    path = _configuration(tmp_path, [[2, 2, 15, 1, 0, 0]], [2.1, 2, 15.1])
    scene = load_scene(None, [f"fibres.configuration={path}", "column.width=4", "column.depth=4",
                              "column.height=20"])
    message = error_of(lambda: initial_state(scene))
    assert message.startswith(path) and "sphere_position" in message and "fibre 0" in message
    assert "start_height" not in message


@pytest.mark.parametrize("fibres, pair", [
    ([[1, 1, 5, 1, 0, 0], [3, 3, 8, 0, 0, 1], [1.2, 1, 5, 0, 1, 0]], "fibres 0 and 2"),       # crossing
    ([[3, 3, 8, 0, 0, 1], [1, 1, 5, 1, 0, 0], [1.3, 1, 5, 1, 0, 0]], "fibres 1 and 2"),      # collinear overlap
    ([[1, 1, 5, 0, 0, 1], [1, 1, 5.5, 1, 0, 0]], "fibres 0 and 1"),                          # end on side
])
def test_configuration_fibres_that_intersect_are_refused_naming_both(tmp_path, fibres, pair):
    message = error_of(load_configuration, _configuration(tmp_path, fibres), SCENE)
    assert pair in message and "touch or cross" in message


def test_configuration_fibres_in_resting_contact_are_accepted(tmp_path):
    """Fibres are infinitely thin lines: a saved state, with contacts 1e-9 L apart, loads again."""
    gap = 1e-9
    fibres = [[1, 1, 5, 1, 0, 0], [1, 1 + gap, 5, 1, 0, 0], [1.2, 1, 5 + gap, 0, 1, 0]]
    centres, _, _ = load_configuration(_configuration(tmp_path, fibres), SCENE)
    assert len(centres) == 3


def test_segment_distances_match_a_bounded_minimization():
    from scipy.optimize import minimize

    from tfibre.scene import _segment_distances

    rng = np.random.default_rng(3)
    xa, xb = rng.uniform(0, 1.2, (200, 3)), rng.uniform(0, 1.2, (200, 3))
    pa, pb = rng.standard_normal((200, 3)), rng.standard_normal((200, 3))
    pa /= np.linalg.norm(pa, axis=1, keepdims=True)
    pb /= np.linalg.norm(pb, axis=1, keepdims=True)
    pb[:20] = pa[:20]                                     # parallel pairs
    got = _segment_distances(xa, pa, xb, pb, 0.5)
    for i in range(200):
        def squared(st):
            return float(np.sum((xa[i] + st[0] * pa[i] - xb[i] - st[1] * pb[i]) ** 2))
        best = min(minimize(squared, start, bounds=[(-0.5, 0.5)] * 2, method="L-BFGS-B").fun
                   for start in ([0, 0], [0.4, -0.4], [-0.4, 0.4]))
        assert got[i] == pytest.approx(np.sqrt(best), abs=1e-6)


def test_drag_coefficient_only_for_a_sphere_that_crossed_the_whole_window():
    """A sphere that starts inside the C_d window gets no C_d (which would be below 1 without a
    contact), and the summary says why."""
    from tfibre.engine import Simulation
    from tfibre.observables import drag_coefficient

    times = np.linspace(0.0, 20.0, 41)
    assert drag_coefficient(times, times - 1.0, 20.0) == pytest.approx(1.0)       # from depth -1
    assert drag_coefficient(times, times + 10.0, 20.0) == pytest.approx(1.0)      # at its top
    assert np.isnan(drag_coefficient(times, times + 10.5, 20.0))                   # inside: [10, 15]
    assert np.isnan(drag_coefficient(times, times + 12.0, 20.0))
    simulation = Simulation(load_scene(None, ["fibres.concentration=0", "column.height=20"]))
    simulation.state.sphere_position[2] = 8.0          # put inside the window after validation
    summary = simulation.run()
    assert summary["status"] == "completed" and summary["drag_coefficient"] is None
    assert summary["mean_contacting_fibres"] is None
    assert "C_d not measured" in summary["message"] and "inside the C_d window" in summary["message"]


def test_touch_tolerance_at_or_above_the_gap_tolerance_is_refused_naming_both():
    """paper-n12 seed 1 with both at 1e-11 made and broke one sphere-fibre contact at one
    instant until max_zero_steps stopped it: a projected gap must not count as touching."""
    from tfibre.scene import PRESETS

    message = error_of(load_scene, None, ["numerics.gap_tolerance=1e-11"])
    assert "numerics.touch_tolerance" in message and "numerics.gap_tolerance" in message
    scene = load_scene(None, ["numerics.gap_tolerance=1e-11", "numerics.touch_tolerance=1e-13"])
    assert scene.numerics.touch_tolerance < scene.numerics.gap_tolerance
    for preset in PRESETS:
        numerics = load_scene(None, [f"numerics.preset={preset}"]).numerics
        assert numerics.touch_tolerance < numerics.gap_tolerance
