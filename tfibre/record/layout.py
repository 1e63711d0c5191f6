"""The recording format: entity names, constants, palette, and the viewer's default layout.

(see tfibre/record/__init__.py for the entity layout)
"""

from __future__ import annotations

import math

import numpy as np

APPLICATION_ID = "tfibre"
FORMAT = 2                          # layout version stored in /__properties/tfibre
CHUNK = 512                         # static fibres per /fibres/static/<k> entity
CD_MIN_WINDOW = 0.5                 # running C_d uses the window once this far inside it [L]

STATIC, CLUSTER, TOUCHING = 0, 1, 2  # fibre class ids
FIBRE_COLOUR = (150, 160, 175)      # on the viewer's dark background
CONTACT_COLOUR = (255, 40, 40)
FORCE_COLOUR = (250, 220, 40)
STICK_COLOUR = (60, 200, 255)       # a sticking contact (friction only)
SLIDE_COLOUR = (255, 40, 40)        # a sliding contact (friction only; CONTACT_COLOUR otherwise)
FRICTION_COLOUR = (80, 255, 160)
COLUMN_COLOUR = (90, 95, 110)
FAST_COLOUR = (255, 120, 30)        # hydrodynamics: fibres coloured by speed, FIBRE_COLOUR to this
SPEED_RANGE = (1e-2, 1.0)           # ... on a log scale between these speeds [U0]
METRICS = {  # entity name: (series name, colour)
    "sphere_speed": ("sphere speed |U| [U0]", (60, 160, 255)),
    "running_cd": ("running C_d", (250, 200, 40)),
    "contacting_fibres": ("contacting fibres", (240, 130, 30)),
    "events_per_time": ("contact events per unit time", (120, 220, 120)),
    "sphere_mode": ("sphere mode: 0 free fall, 1 rolling, 2 blocked", (230, 120, 230)),   # monolayer only
}
PLANE_ONLY_METRICS = ("sphere_mode",)   # logged (and shown) only in monolayer recordings
PLANE = "/plane"                    # monolayer recordings: 2-D copies of the spatial entities here,
PLANE_ENTITIES = ("/fibres", "/sphere", "/contacts", "/column")   # at (x, height - z): depth down

_FIBRE_INDEX = "tfibre.Fibres"       # archetype name of the fibre-index component


class RecordingError(ValueError):
    """A file that is missing, not a Rerun recording, not a tfibre one, or truncated."""


def speed_weight(speed: np.ndarray) -> np.ndarray:
    """(N,) in [0, 1]: log(speed / SPEED_RANGE[0]) / log(SPEED_RANGE[1] / SPEED_RANGE[0]),
    clipped (speed in U0); the position of a fibre's colour between slow and fast."""
    low, high = SPEED_RANGE
    with np.errstate(divide="ignore"):
        return np.clip(np.log(np.maximum(np.asarray(speed, np.float64), 1e-300) / low) / math.log(high / low),
                       0.0, 1.0)


def speed_colours(speed: np.ndarray) -> np.ndarray:
    """(N, 4) uint8 colours of fibres moving at `speed` [U0] (hydrodynamic recordings): the
    static fibre colour at SPEED_RANGE[0] and below, FAST_COLOUR at SPEED_RANGE[1] and above,
    interpolated in log(speed) between: the sphere's disturbance flow made visible."""
    slow, fast = np.array(FIBRE_COLOUR, np.float64), np.array(FAST_COLOUR, np.float64)
    rgb = slow + speed_weight(speed)[:, None] * (fast - slow)
    return np.column_stack([np.rint(rgb), np.full(len(rgb), 255.0)]).astype(np.uint8)


def speeds_from_colours(red: np.ndarray) -> np.ndarray:
    """The inverse of ``speed_colours`` from the red channel (N,): speeds [U0] to the
    colour's resolution (the red channel has 105 levels over SPEED_RANGE, 4.5 % in speed),
    SPEED_RANGE[0] for the slowest colour."""
    low, high = SPEED_RANGE
    weight = np.clip((np.asarray(red, np.float64) - FIBRE_COLOUR[0]) / (FAST_COLOUR[0] - FIBRE_COLOUR[0]), 0.0, 1.0)
    return low * (high / low) ** weight


def _segments(centres: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(N, 2, 3) end points x -/+ p/2 of fibres (float32)."""
    ends = np.stack([centres - 0.5 * directions, centres + 0.5 * directions], axis=1)
    return ends.astype(np.float32)


# ---------------------------------------------------------------- blueprint

def default_blueprint(column=(6.0, 6.0, 24.0), sphere_start=None, *, ranges: dict | None = None,
                      play: str = "playing", monolayer: bool = False):
    """The default layout: a 3-D view following the sphere, time series of the metrics.

    The 3-D view (left; the summary and scene texts are tabs beside it) looks
    at the sphere from the front (-y) and a little above, about 7 L away, and
    tracks /sphere as it falls; /sphere/path shows every segment up to the
    time cursor. One time series per metric on the right; `ranges` maps metric
    names to (low, high) y ranges (else auto). `play`: "playing" (from the
    start), "following" (the cursor at the end) or "paused". Side panels
    start collapsed.
    A monolayer recording (`monolayer`) opens on a 2-D view of the plane face-on
    (/plane: x across, depth below the column top down; at first its top, 1.5 times
    as high as wide, where the sphere enters), with the 3-D view as a
    tab beside it, and a time series of the sphere's mode (section 7.3).
    """
    import rerun.blueprint as rrb
    from rerun.blueprint.components import Eye3DKind, PanelState, PlayState

    width, depth, height = (float(v) for v in column)
    start = (np.array([0.5 * width, 0.5 * depth, height + 1.0]) if sphere_start is None
             else np.asarray(sphere_start, np.float64))
    eye = start + np.array([0.0, -7.0, 1.5])
    path_range = rrb.VisibleTimeRanges(timeline="sim_time", start=rrb.TimeRangeBoundary.infinite(),
                                       end=rrb.TimeRangeBoundary.cursor_relative(seconds=0.0))
    view = rrb.Spatial3DView(
        name="column (follows the sphere)", origin="/",
        contents=["+ /fibres/**", "+ /sphere/**", "+ /contacts/**", "+ /column"],
        eye_controls=rrb.EyeControls3D(kind=Eye3DKind.Orbital, position=eye.tolist(),
                                       look_target=start.tolist(), eye_up=[0.0, 0.0, 1.0],
                                       tracking_entity="/sphere"),
        background=[20, 22, 28],
        line_grid=rrb.LineGrid3D(visible=False),
        overrides={"/sphere/path": path_range},
    )
    ranges = ranges or {}
    series = [rrb.TimeSeriesView(name=label, origin=f"/metrics/{name}",
                                 plot_legend=rrb.PlotLegend(visible=False),
                                 axis_y=(rrb.ScalarAxis(range=ranges[name], zoom_lock=False)
                                         if name in ranges else None))
              for name, (label, _) in METRICS.items() if monolayer or name not in PLANE_ONLY_METRICS]
    views = [view]
    if monolayer:
        views.insert(0, rrb.Spatial2DView(
            name="plane (face-on; y is the depth below the column top)", origin=PLANE,
            background=[20, 22, 28],
            visual_bounds=rrb.VisualBounds2D(x_range=[-1.0, width + 1.0],
                                             y_range=[-2.0, min(height + 1.0, 1.5 * (width + 2.0))])))
    left = rrb.Tabs(*views, rrb.TextDocumentView(name="summary", origin="/summary"),
                    rrb.TextDocumentView(name="scene", origin="/scene"), active_tab=0)
    state = {"playing": PlayState.Playing, "following": PlayState.Following,
             "paused": PlayState.Paused}[play]
    return rrb.Blueprint(
        rrb.Horizontal(left, rrb.Vertical(*series), column_shares=[3, 2]),
        rrb.BlueprintPanel(state=PanelState.Collapsed),
        rrb.SelectionPanel(state=PanelState.Collapsed),
        rrb.TimePanel(state=PanelState.Collapsed, timeline="sim_time", play_state=state),
        auto_layout=False, auto_views=False,
    )


def metric_ranges(extremes: dict) -> dict:
    """y ranges of the metric panels from each metric's (min, max): from 0 (C_d: from just
    below its minimum) to a tenth above the maximum."""
    ranges = {}
    for name, (low, high) in extremes.items():
        if not (math.isfinite(low) and math.isfinite(high)):
            continue
        if name == "running_cd":
            bottom = math.floor(10 * min(low, 1.0) - 1) / 10
            ranges[name] = (bottom, high + 0.1 * (high - bottom))
        else:
            ranges[name] = (0.0, 1.1 * max(high, 1.0))
    return ranges


