"""Headless rendering: sizes, pixels against known geometry, planes, anti-aliasing, determinism, CLI."""

import subprocess
import sys

import imageio.v3 as iio
import numpy as np
import pytest

from tfibre import api, render
from tfibre.scene import load_scene
from tfibre.cli import main
from tfibre.render import Frame, View, render_panels

SIZE = 201              # odd: the window centre is the centre of pixel (100, 100)
MID = SIZE // 2
FOLLOW = 1.0            # window 1 L high: 201 px per L
SCALE = SIZE / FOLLOW
CENTRE = np.array([3.0, 4.0, 5.0])
RADIUS = 0.1


def frame(segments=(), **kw):
    segments = np.asarray(segments, np.float64).reshape(-1, 2, 3)
    kw.setdefault("fibre_radius", 0.025)
    kw.setdefault("sphere_centre", CENTRE)
    kw.setdefault("sphere_radius", RADIUS)
    return Frame(time=kw.pop("time", 0.0), segments=segments, **kw)


def draw(frames, **view):
    view = {"width": SIZE, "height": SIZE, "follow": FOLLOW, **view}
    return render_panels(frames if isinstance(frames, list) else [frames], View(**view))


def pixel(x_offset, up_offset):
    """(row, column) of the pixel whose centre is the given screen offset [L] from the sphere."""
    return MID - int(round(up_offset * SCALE)), MID + int(round(x_offset * SCALE))


def colour(image, row, column):
    return tuple(int(c) for c in image[row, column])


def test_images_have_the_requested_size_and_type():
    image = render_panels([frame(), frame(time=1.0), frame(time=2.0)], View(width=120, height=90))
    assert image.shape == (90, 360, 3) and image.dtype == np.uint8
    image = draw(frame())
    assert image.shape == (SIZE, SIZE, 3)


def test_sphere_disk_lands_at_its_projected_centre():
    image = draw(frame())
    radius_px = RADIUS * SCALE                                      # 20 px
    assert colour(image, MID, MID) == render.SPHERE_COLOUR
    for dr, dc in [(0, 1), (1, 0), (0, -1), (-1, 0), (0.7, 0.7), (-0.7, 0.7)]:
        inside = (int(MID + dr * (radius_px - 2)), int(MID + dc * (radius_px - 2)))
        outside = (int(round(MID + dr * (radius_px + 3))), int(round(MID + dc * (radius_px + 3))))
        assert colour(image, *inside) == render.SPHERE_COLOUR
        assert colour(image, *outside) == render.BACKGROUND


def test_column_window_centres_the_column_and_holds_it():
    column = np.array([4.0, 4.0, 8.0])
    f = frame(sphere_centre=[2.0, 2.0, 4.0], sphere_radius=0.25, column=column)
    image = render_panels([f], View(width=200, height=300))
    blue = np.all(image == render.SPHERE_COLOUR, axis=2)
    rows, columns = np.nonzero(blue)
    assert abs(columns.mean() + 0.5 - 100) < 0.5
    guide = np.any(image != render.BACKGROUND, axis=2) & ~blue
    outline_columns = np.flatnonzero(guide.sum(axis=0) > 100)       # the column's vertical sides
    assert outline_columns.min() + outline_columns.max() == pytest.approx(199, abs=1)
    # the disk's diameter and the outline's width are in the ratio of sphere diameter to width
    width_px = outline_columns.max() - outline_columns.min()
    diameter_px = columns.max() - columns.min() + 1
    assert diameter_px / width_px == pytest.approx(0.5 / 4.0, rel=0.1)


def test_fibre_covers_its_projection_and_nothing_far_from_it():
    # a horizontal fibre 0.3 L above the sphere, 0.8 L long; half thickness 0.025 * 201 = 5 px
    a, b = CENTRE + [-0.4, 0, 0.3], CENTRE + [0.4, 0, 0.3]
    image = draw(frame([[a, b]]))
    row, _ = pixel(0, 0.3)
    for x in np.linspace(-0.38, 0.38, 9):
        _, column = pixel(x, 0.3)
        for dr in (-3, 0, 3):
            assert colour(image, row + dr, column) == render.FIBRE_COLOUR
        assert colour(image, row - 8, column) == render.BACKGROUND
        assert colour(image, row + 8, column) == render.BACKGROUND
    for x in (-0.45, 0.45):                                          # beyond the ends
        assert colour(image, row, pixel(x, 0.3)[1]) == render.BACKGROUND


def test_diagonal_fibre_in_xz_plane():
    a, b = CENTRE + [-0.45, 0.2, -0.15], CENTRE + [0.15, -0.3, 0.45]  # y does not show in xz
    image = draw(frame([[a, b]]))
    for t in np.linspace(0.05, 0.95, 10):
        p = a + t * (b - a) - CENTRE
        assert colour(image, *pixel(p[0], p[2])) == render.FIBRE_COLOUR
        normal = np.array([1.0, -1.0]) / np.sqrt(2)                  # perpendicular on screen
        far = p[[0, 2]] + 10 / SCALE * normal
        assert colour(image, *pixel(far[0], far[1])) == render.BACKGROUND


def test_highlighted_fibres_have_the_highlight_colours():
    segments = [[CENTRE + [-0.4, 0, z], CENTRE + [0.4, 0, z]] for z in (0.2, 0.3, 0.4)]
    image = draw(frame(segments, in_cluster=[False, True, True], touching=[False, False, True]))
    assert colour(image, *pixel(0.35, 0.2)) == render.FIBRE_COLOUR
    assert colour(image, *pixel(0.35, 0.3)) == render.CLUSTER_COLOUR
    assert colour(image, *pixel(0.35, 0.4)) == render.TOUCHING_COLOUR
    assert len({render.FIBRE_COLOUR, render.CLUSTER_COLOUR, render.TOUCHING_COLOUR,
                render.SPHERE_COLOUR, render.CONTACT_COLOUR}) == 5


def test_hydrodynamic_frames_colour_static_fibres_by_speed_on_a_log_scale():
    from tfibre.record.layout import SPEED_RANGE

    segments = [[CENTRE + [-0.4, 0, z], CENTRE + [0.4, 0, z]] for z in (0.2, 0.3, 0.4, -0.3)]
    low, high = SPEED_RANGE
    speeds = [0.1 * low, high, np.sqrt(low * high) * 0.99, 2 * high]
    image = draw(frame(segments, speed=speeds, in_cluster=[False, False, False, True]))
    assert colour(image, *pixel(0.35, 0.2)) == render.FIBRE_COLOUR                # below the range
    assert colour(image, *pixel(0.35, 0.3)) == render.FAST_COLOUR                 # at its top
    half_way = colour(image, *pixel(0.35, 0.4))                                    # level 2 of 4
    assert half_way == render.COLOURS[render.LAYERS.index("speed2")]
    assert colour(image, *pixel(0.35, -0.3)) == render.CLUSTER_COLOUR            # the cluster wins
    plain = draw(frame(segments[:1]))
    assert np.array_equal(plain, draw(frame(segments[:1], speed=[0.0])))           # slow = no speed


def test_touching_defaults_to_geometry_and_contacts_are_drawn():
    fibre = [CENTRE + [-0.3, 0, RADIUS], CENTRE + [0.3, 0, RADIUS]]  # grazes the sphere top
    f = frame([fibre], contacts=[CENTRE + [0, 0, RADIUS]])
    assert f.touching.tolist() == [True]
    image = draw(f)
    assert colour(image, *pixel(0.25, RADIUS)) == render.TOUCHING_COLOUR
    assert colour(image, *pixel(0.0, RADIUS)) == render.CONTACT_COLOUR


def test_path_so_far_is_a_thin_line_above_the_sphere():
    path = [CENTRE + [0, 0, 0.45], CENTRE + [0, 0, 0.2], CENTRE]
    image = draw(frame(path=path))
    row, column = pixel(0, 0.3)
    assert colour(image, row, column) == render.PATH_COLOUR
    assert colour(image, row, column + 3) == render.BACKGROUND


def test_edges_are_anti_aliased():
    # a horizontal fibre whose edge falls between pixel centres: partial coverage there
    z = 0.3 + 0.37 / SCALE
    image = draw(frame([[CENTRE + [-0.4, 0, z], CENTRE + [0.4, 0, z]]]))
    _, column = pixel(0.1, 0)
    profile = image[MID - 80:MID - 40, column, 0].astype(int)        # red channel across the line
    background, fibre = render.BACKGROUND[0], render.FIBRE_COLOUR[0]
    assert profile.min() == fibre and profile.max() == background
    assert np.any((profile > fibre) & (profile < background))
    # the sphere's rim too
    rim = image[MID, MID:MID + 30, 0].astype(int)
    assert np.any((rim > render.SPHERE_COLOUR[0]) & (rim < background))


@pytest.mark.parametrize("plane, expected", [
    ("xz", (0.2, 0.4)),       # (right, up) = (x, z)
    ("yz", (0.3, 0.4)),       # (y, z)
    ("xy", (0.2, 0.3)),       # (x, y)
])
def test_planes_project_correctly(plane, expected):
    offset = np.array([0.2, 0.3, 0.4])
    image = draw(frame(contacts=[CENTRE + offset]), plane=plane)
    assert colour(image, *pixel(*expected)) == render.CONTACT_COLOUR
    others = {(0.2, 0.4), (0.3, 0.4), (0.2, 0.3)} - {expected}
    for other in others:
        assert colour(image, *pixel(*other)) != render.CONTACT_COLOUR


def test_arbitrary_direction():
    # looking along +y is the xz plane exactly
    f = frame([[CENTRE + [-0.4, 0.1, 0.3], CENTRE + [0.3, -0.2, 0.1]]], contacts=[CENTRE + 0.2])
    np.testing.assert_array_equal(draw(f, direction=(0.0, 2.0, 0.0)), draw(f, plane="xz"))
    # looking along (1, 1, 0): screen right is (1, -1, 0)/sqrt(2), up is z
    d = 0.2
    image = draw(frame(contacts=[CENTRE + [d, -d, 0.1]]), direction=(1.0, 1.0, 0.0))
    assert colour(image, *pixel(d * np.sqrt(2), 0.1)) == render.CONTACT_COLOUR


def test_rendering_is_deterministic(tmp_path):
    rng = np.random.default_rng(3)
    centres = rng.uniform([0, 0, 0], [4, 4, 8], (3000, 3))
    directions = rng.normal(size=(3000, 3))
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    segments = np.stack([centres - directions / 2, centres + directions / 2], axis=1)
    flags = rng.random(3000) < 0.05
    f = Frame(time=1.25, segments=segments, fibre_radius=0.025, sphere_centre=[2, 2, 4],
              sphere_radius=0.25, in_cluster=flags, touching=flags & (rng.random(3000) < 0.5),
              path=[[2, 2, 9], [2, 2, 4]], contacts=centres[:20], column=[4, 4, 8])
    first = render_panels([f, f], View(width=300, height=400))
    second = render_panels([f, f], View(width=300, height=400))
    assert first.tobytes() == second.tobytes()
    # the two panels of the same frame differ only in the separator column
    np.testing.assert_array_equal(first[:, 1:300], first[:, 301:600])
    render.write_png(str(tmp_path / "a.png"), first)
    render.write_png(str(tmp_path / "b.png"), second)
    assert (tmp_path / "a.png").read_bytes() == (tmp_path / "b.png").read_bytes()


def test_labels_and_scale_bar():
    assert render.time_label(12.5) == "t = 12.5"
    assert render.time_label(0.0) == "t = 0"
    assert render.time_label(3.14159) == "t = 3.14"
    mask = render.text_mask("t = 12.5", 2)
    assert mask.shape == (14, 2 * (6 * 8 - 1))
    image = draw(frame())
    ink = np.all(image == render.INK_COLOUR, axis=2)
    assert ink[:20, :60].sum() > 20                                  # the label, top left
    # scale bar: a 1-2-5 length under 30 % of the width: 0.2 L = 40 px at 201 px/L
    bar_rows = ink[SIZE - 20:].sum(axis=1)
    assert abs(bar_rows.max() - 0.2 * SCALE) <= 3
    with pytest.raises(ValueError):
        render_panels([frame()], View(), labels=["a", "b"])


def test_view_validation():
    for bad in [dict(plane="zx"), dict(direction=(0, 0, 0)), dict(width=3), dict(follow=-1.0)]:
        with pytest.raises(ValueError):
            View(**bad)
    assert render.parse_times(["0,1.5", "3"]) == [0.0, 1.5, 3.0]
    assert render.parse_size("640x480") == (640, 480)
    assert render.parse_direction("1,0,-1") == (1.0, 0.0, -1.0)


def test_frame_from_a_live_simulation():
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    simulation = Simulation(load_scene(None, ["column.height=16"]))
    f = render.frame_from_state(simulation.model, simulation.state)
    assert f.segments.shape == (simulation.model.fibre_count, 2, 3)
    assert not f.in_cluster.any() and not f.touching.any() and len(f.contacts) == 0
    assert f.fibre_radius == pytest.approx(0.5 / simulation.model.aspect_ratio)
    assert f.speed is None
    np.testing.assert_allclose(f.column, simulation.model.column_size)


def test_frame_from_a_hydrodynamic_step_carries_speeds_not_an_all_moving_cluster():
    from tfibre.engine import Simulation
    from tfibre.scene import load_scene

    simulation = Simulation(load_scene(None, ["column.height=16", "column.width=2", "column.depth=2",
                                              "fibres.concentration=1", "physics.hydrodynamics=true"]))
    report = simulation.step()
    f = render.frame_from_state(simulation.model, simulation.state, report)
    assert len(report.moving) == simulation.model.fibre_count and not f.in_cluster.any()
    assert f.speed.shape == (simulation.model.fibre_count,) and np.all(f.speed > 0)
    # the sphere's flow falls off with distance: the nearest fibre moves faster than the farthest
    distance = np.linalg.norm(simulation.state.centres - simulation.state.sphere_position, axis=1)
    assert f.speed[np.argmin(distance)] > 3 * f.speed[np.argmax(distance)]


def _run(*args):
    return subprocess.run([sys.executable, "-m", "tfibre", *args], capture_output=True, text=True,
                          timeout=300)


def test_run_snapshots_writes_a_png_of_panels(tmp_path):
    out = tmp_path / "snaps" / "s.png"
    result = _run("run", "--snapshots", "0,1", "--set", "column.height=16", "--quiet",
                  "--summary", str(tmp_path / "s.json"), "--snapshot-out", str(out))
    assert result.returncode == 0, result.stderr
    image = iio.imread(out)
    assert image.shape == (800, 2 * 480, 3)
    assert np.any(np.all(image == render.SPHERE_COLOUR, axis=2))


def test_render_subcommand_draws_panels_from_a_recording(tmp_path):
    recording, out = tmp_path / "r.rrd", tmp_path / "r.png"
    result = _run("run", "--set", "column.height=16", "--quiet", "--record", str(recording),
                  "--summary", str(tmp_path / "s.json"))
    assert result.returncode == 0, result.stderr
    result = _run("render", str(recording), "--time", "0", "--time", "1.5,3", "--size", "200x300",
                  "--plane", "yz", "--out", str(out))
    assert result.returncode == 0, result.stderr
    image = iio.imread(out)
    assert image.shape == (300, 3 * 200, 3)
    assert np.any(np.all(image == render.SPHERE_COLOUR, axis=2))


def test_render_draws_scenes_at_their_start_side_by_side_with_their_placements_order(tmp_path):
    out = tmp_path / "start.png"
    code = main(["render", "monolayer", "default", "--set", "column.width=4", "--set", "column.height=16",
                 "--size", "200x300", "--out", str(out)])
    assert code == 0
    image = iio.imread(out)
    assert image.shape == (300, 2 * 200, 3)
    assert np.any(np.all(image == render.SPHERE_COLOUR, axis=2))
    frame, label = api.initial_frame(load_scene("monolayer", ["column.width=4", "column.height=16"]))
    assert frame.time == 0.0 and len(frame.segments) == round(2 * 4 * 16) and not frame.contacts.size
    assert label.startswith("nL^2 = 2  S = 0.")
    assert api.initial_frame(load_scene(None, ["column.height=16"]))[1] == "nL^3 = 0.5"


def test_render_asks_a_recording_for_times_and_a_scene_for_set_keys(tmp_path, capsys):
    recording = tmp_path / "r.rrd"
    assert main(["run", "--set", "column.height=16", "--quiet", "--record", str(recording),
                 "--summary", str(tmp_path / "s.json")]) == 0
    capsys.readouterr()
    for args, named in ((["render", str(recording)], "needs --time"),
                        (["render", str(recording), "--time", "1", "--set", "sphere.diameter=0.2"], "--set")):
        assert main(args) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and named in err[0]


@pytest.mark.parametrize("args, named", [
    (["run", "--snapshots", "abc"], "--snapshots"),
    (["run", "--snapshots", "-1"], "--snapshots"),
    (["run", "--snapshots", "1,,2"], "--snapshots"),
    (["run", "--snapshots", "nan"], "--snapshots"),
    (["run", "--snapshots", "0", "--size", "big"], "--size"),
    (["run", "--snapshots", "0", "--direction", "0,0,0"], "--direction"),
    (["run", "--snapshots", "0", "--follow", "-2"], "--follow"),
    (["run", "--snapshots", "0", "--plane", "zx"], "--plane"),
    (["render", "missing.rrd", "--time", "1"], "missing.rrd"),
    (["render", "missing.rrd", "--time", "x"], "--time"),
    (["render", "monolayer", "--time", "1"], "--time 0"),
    (["render", "nosuch-scene"], "nosuch-scene"),
    (["render", "monolayer", "--set", "fibres.concentration=99"], "fibres.concentration"),
])
def test_bad_render_options_exit_2_with_one_line(args, named, capsys):
    try:
        code = main(args)
    except SystemExit as exit:          # argparse errors (e.g. --plane choices)
        code = exit.code
    assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and named in err[0]


def test_video_without_ffmpeg_is_one_clear_line(tmp_path, capsys, monkeypatch):
    if render.video_unavailable_reason() is None:   # plugin installed here: simulate its absence
        monkeypatch.setattr(render, "video_unavailable_reason",
                            lambda: "imageio's ffmpeg plugin is not installed (pip install imageio-ffmpeg)")
    assert main(["run", "--video", str(tmp_path / "v.mp4")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "ffmpeg" in err[0]
