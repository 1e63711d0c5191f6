"""Headless rendering: orthographic, labelled side-by-side panels of fibres and the sphere.

The renderer takes plain in-memory `Frame`s (from a live simulation through
`frame_from_state`, or from a recording through `tfibre.record.read_frames`)
and a `View`, and returns an RGB uint8 image. Host code here only projects
geometry to pixels and prepares arrays; the rasterizing (anti-aliased thick
segments and filled disks, then compositing) is done by the Taichi kernels
`kernels.raster_segments` and `kernels.composite_layers`. Nothing needs a
display, a GPU, matplotlib or a font file: labels use a built-in 5x7 bitmap
font.

Drawing order (painter's order, back to front): the column outline, static
fibres (fading with depth), the sphere's path so far, fibres of the sphere's
cluster, fibres touching the sphere, the sphere, contact points, then the
labels and the scale bar (in fibre lengths L).
"""

from __future__ import annotations

import math
import os
import sys
from dataclasses import dataclass

import numpy as np

# colours (RGB 0-255); the fibre, cluster and sphere colours match the recording's
BACKGROUND = (255, 255, 255)
GUIDE_COLOUR = (205, 208, 214)
FIBRE_COLOUR = (120, 130, 148)
PATH_COLOUR = (90, 150, 240)
CLUSTER_COLOUR = (240, 130, 30)
TOUCHING_COLOUR = (205, 25, 150)
SPHERE_COLOUR = (40, 110, 230)
CONTACT_COLOUR = (225, 20, 20)
HALO_COLOUR = (255, 255, 255)
INK_COLOUR = (20, 20, 25)

FAST_COLOUR = (200, 35, 45)     # hydrodynamics: static fibres from FIBRE_COLOUR to this by speed
SPEED_LEVELS = 4                # ... in this many colour steps (record.layout.SPEED_RANGE, log scale)

_SPEED_COLOURS = tuple(tuple(round(a + (level / SPEED_LEVELS) * (b - a)) for a, b in zip(FIBRE_COLOUR, FAST_COLOUR))
                       for level in range(1, SPEED_LEVELS + 1))
LAYERS = ("guides", "fibres", *(f"speed{level}" for level in range(1, SPEED_LEVELS + 1)), "path", "cluster",
          "touching", "sphere", "contacts", "halo", "ink")
COLOURS = (GUIDE_COLOUR, FIBRE_COLOUR, *_SPEED_COLOURS, PATH_COLOUR, CLUSTER_COLOUR, TOUCHING_COLOUR,
           SPHERE_COLOUR, CONTACT_COLOUR, HALO_COLOUR, INK_COLOUR)
_LAYER = {name: index for index, name in enumerate(LAYERS)}

DEPTH_FADE = 0.5            # the farthest static fibres are drawn at 1 - DEPTH_FADE opacity
TOUCH_TOLERANCE = 1e-4      # gap [L] under which a fibre counts as touching (geometric fallback)

PLANES = {                  # viewing direction (into the scene) of each named plane
    "xz": (0.0, 1.0, 0.0),  # x right, z up
    "yz": (-1.0, 0.0, 0.0),  # y right, z up
    "xy": (0.0, 0.0, -1.0),  # x right, y up (from above)
}


# ---------------------------------------------------------------- data

@dataclass
class Frame:
    """One state to draw (lengths in L). Construct with keywords.

    time            sim time [L/U0]
    segments        (N, 2, 3) fibre end points
    fibre_radius    fibre radius d/2 = 1/(2r)
    sphere_centre   (3,)
    sphere_radius   sigma/2
    in_cluster      (N,) bool: moving / in the sphere's cluster (default: none)
    touching        (N,) bool: in contact with the sphere (default: from geometry,
                    a gap under TOUCH_TOLERANCE)
    path            (P, 3) sphere path so far (default: the centre only)
    contacts        (K, 3) contact points (default: none)
    column          (3,) column size (width, depth, height), drawn as an outline and
                    used as the default window; None: fit the window to the content
    speed           (N,) fibre centre speeds [U0] (hydrodynamics; default None): static
                    fibres coloured from FIBRE_COLOUR to FAST_COLOUR in SPEED_LEVELS steps
                    over record.layout.SPEED_RANGE on a log scale, as the recording's colours
    """
    time: float
    segments: np.ndarray
    fibre_radius: float
    sphere_centre: np.ndarray
    sphere_radius: float
    in_cluster: np.ndarray | None = None
    touching: np.ndarray | None = None
    path: np.ndarray | None = None
    contacts: np.ndarray | None = None
    column: np.ndarray | None = None
    contact_forces: np.ndarray | None = None   # (K,) normal forces (read from a recording)
    contact_friction: np.ndarray | None = None  # (K,) friction force magnitudes (friction recordings)
    contact_sliding: np.ndarray | None = None   # (K,) bool: sliding, else sticking (friction recordings)
    metrics: dict | None = None                # {name: value} of /metrics/* (from a recording)
    event: int = 0                             # contact changes up to `time` (from a recording)
    speed: np.ndarray | None = None            # (N,) fibre speeds [U0] (hydrodynamics)

    def __post_init__(self):
        self.time = float(self.time)
        self.segments = np.asarray(self.segments, np.float64).reshape(-1, 2, 3)
        count = len(self.segments)
        self.fibre_radius = float(self.fibre_radius)
        self.sphere_centre = np.asarray(self.sphere_centre, np.float64).reshape(3)
        self.sphere_radius = float(self.sphere_radius)
        self.in_cluster = (np.zeros(count, bool) if self.in_cluster is None
                           else np.asarray(self.in_cluster, bool).reshape(count))
        if self.touching is None:
            gap = segment_distance(self.segments, self.sphere_centre) - self.sphere_radius
            self.touching = gap <= TOUCH_TOLERANCE
        else:
            self.touching = np.asarray(self.touching, bool).reshape(count)
        self.path = (self.sphere_centre[None].copy() if self.path is None
                     else np.asarray(self.path, np.float64).reshape(-1, 3))
        self.contacts = (np.zeros((0, 3)) if self.contacts is None
                         else np.asarray(self.contacts, np.float64).reshape(-1, 3))
        if self.column is not None:
            self.column = np.asarray(self.column, np.float64).reshape(3)
        if self.speed is not None:
            self.speed = np.asarray(self.speed, np.float64).reshape(count)


def segment_distance(segments: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(N,) distance from `point` to each segment (N, 2, 3)."""
    a, b = segments[:, 0], segments[:, 1]
    d = b - a
    length2 = np.einsum("ij,ij->i", d, d)
    t = np.einsum("ij,ij->i", point - a, d) / np.where(length2 > 0, length2, 1.0)
    t = np.clip(t, 0.0, 1.0)
    return np.linalg.norm(a + t[:, None] * d - point, axis=1)


@dataclass(frozen=True)
class View:
    """An orthographic view.

    plane       "xz" (default; x right, z up), "yz" (y right, z up) or "xy" (x right, y up)
    direction   an arbitrary viewing direction (dx, dy, dz), into the scene; overrides plane.
                Screen up is world z projected on the screen (y when looking along z).
    width, height   pixels per panel
    follow      None: the window holds the whole column (and the sphere's path);
                a number: a window `follow` L high, centred on the sphere in each panel
    """
    plane: str = "xz"
    direction: tuple | None = None
    width: int = 480
    height: int = 800
    follow: float | None = None

    def __post_init__(self):
        if self.direction is None and self.plane not in PLANES:
            raise ValueError(f"plane {self.plane!r}: expected one of {', '.join(PLANES)}")
        if self.direction is not None:
            d = np.asarray(self.direction, np.float64)
            if d.shape != (3,) or not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0:
                raise ValueError(f"direction {self.direction!r}: expected three finite numbers, "
                                 "not all zero")
        for name in ("width", "height"):
            value = getattr(self, name)
            if isinstance(value, bool) or int(value) != value or not 16 <= value <= 8192:
                raise ValueError(f"{name} {value!r}: expected an integer in [16, 8192] pixels")
            object.__setattr__(self, name, int(value))
        if self.follow is not None and not (math.isfinite(self.follow) and self.follow > 0):
            raise ValueError(f"follow {self.follow!r}: expected a window size > 0 L")

    def basis(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(right, up, forward) unit vectors; forward points into the scene."""
        forward = np.asarray(self.direction if self.direction is not None else PLANES[self.plane],
                             np.float64)
        forward = forward / np.linalg.norm(forward)
        up = np.array([0.0, 0.0, 1.0])
        if abs(forward @ up) > 0.999:
            up = np.array([0.0, 1.0, 0.0])
        up = up - (up @ forward) * forward
        up /= np.linalg.norm(up)
        right = np.cross(forward, up)
        return right, up, forward


# ---------------------------------------------------------------- font

_FONT_HEX = (
    "000000000000005f00000007000700147f147f14242a7f2a12231308646236495522500005030000001c224100"
    "0041221c0014083e081408083e080800503000000808080808006060000020100804023e5149453e00427f4000"
    "42615149462141454b311814127f1027454545393c4a49493001710905033649494936064949291e0036360000"
    "00563600000814224100141414141400412214080201510906324979413e7e1111117e7f494949363e41414122"
    "7f4141221c7f494949417f090909013e4149497a7f0808087f00417f41002040413f017f081422417f40404040"
    "7f020c027f7f0408107f3e4141413e7f090909063e4151215e7f09192946464949493101017f01013f4040403f"
    "1f2040201f3f4038403f631408146307087008076151494543007f41410002040810200041417f000402010204"
    "4040404040000102040020545454787f484444383844444420384444487f3854545418087e0901020c5252523e"
    "7f0804047800447d40002040443d007f1028440000417f40007c041804787c0804047838444444387c14141408"
    "081414187c7c080404084854545420043f4440203c4040207c1c2040201c3c4030403c44281028440c5050503c"
    "4464544c44000836410000007f000000413608001008081008"
)
# (95, 7, 5) glyphs of ASCII 32..126: a classic 5x7 font, column bytes with bit 0 at the top
_GLYPHS = ((np.frombuffer(bytes.fromhex(_FONT_HEX), np.uint8).reshape(95, 1, 5)
            >> np.arange(7, dtype=np.uint8).reshape(1, 7, 1)) & 1).astype(bool)
GLYPH_WIDTH, GLYPH_HEIGHT = 5, 7


def text_mask(text: str, scale: int = 1) -> np.ndarray:
    """(7 s, 6 s len - s) bool bitmap of `text` (unknown characters draw as '?')."""
    if not text:
        return np.zeros((GLYPH_HEIGHT * scale, 0), bool)
    codes = [ord(c) - 32 if 32 <= ord(c) < 127 else ord("?") - 32 for c in text]
    spaced = np.concatenate([np.pad(_GLYPHS[c], ((0, 0), (0, 1))) for c in codes], axis=1)[:, :-1]
    return np.kron(spaced, np.ones((scale, scale), bool))


def _blit(layer: np.ndarray, mask: np.ndarray, row: int, column: int) -> None:
    """Max a bool mask into a float layer at (row, column), clipped."""
    h, w = layer.shape
    r0, c0 = max(row, 0), max(column, 0)
    r1, c1 = min(row + mask.shape[0], h), min(column + mask.shape[1], w)
    if r1 <= r0 or c1 <= c0:
        return
    part = mask[r0 - row:r1 - row, c0 - column:c1 - column]
    np.maximum(layer[r0:r1, c0:c1], part.astype(np.float32), out=layer[r0:r1, c0:c1])


def _dilate(mask: np.ndarray, radius: int) -> np.ndarray:
    out = np.pad(mask, radius)
    grown = np.zeros_like(out)
    for dr in range(-radius, radius + 1):
        for dc in range(-radius, radius + 1):
            grown |= np.roll(np.roll(out, dr, 0), dc, 1)
    return grown


def time_label(time: float) -> str:
    """'t = 12.5': up to two decimals, trailing zeros dropped."""
    text = f"{time:.2f}".rstrip("0").rstrip(".")
    return f"t = {'0' if text in ('-0', '') else text}"


def frame_label(frame: "Frame") -> str:
    """The default panel label: the time, and in a monolayer the sphere's mode
    ('t = 12.5  rolling'; observables.SPHERE_MODES, from the frame's sphere_mode metric)."""
    from .observables import SPHERE_MODES

    mode = (frame.metrics or {}).get("sphere_mode", math.nan)
    if not math.isfinite(mode):
        return time_label(frame.time)
    return f"{time_label(frame.time)}  {SPHERE_MODES[int(mode)].replace('_', ' ')}"


# ---------------------------------------------------------------- projection

@dataclass
class _Projection:
    right: np.ndarray
    up: np.ndarray
    forward: np.ndarray
    scale: float              # px per L
    centre: np.ndarray        # (2,) screen coordinates (right, up) [L] at pixel `pixel_centre`
    pixel_centre: np.ndarray  # (2,) x, y [px]

    def screen(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) world coordinates along (right, up) [L]."""
        return np.stack([points @ self.right, points @ self.up], axis=-1)

    def pixels(self, points: np.ndarray) -> np.ndarray:
        """(..., 2) pixel coordinates x (right), y (down) of world points."""
        s = self.screen(points) - self.centre
        return np.stack([self.pixel_centre[0] + s[..., 0] * self.scale,
                         self.pixel_centre[1] - s[..., 1] * self.scale], axis=-1)


def _box_corners(size: np.ndarray) -> np.ndarray:
    corners = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)], np.float64)
    return corners * size


_BOX_EDGES = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]


def _font_scale(view: View) -> int:
    return max(1, int(round(min(view.height, 1.6 * view.width) / 320)))


def _projections(frames: list[Frame], view: View) -> list[_Projection]:
    right, up, forward = view.basis()
    s = _font_scale(view)
    pad = 4 * s
    if view.follow is not None:
        scale = view.height / view.follow
        middle = np.array([view.width / 2, view.height / 2])
        return [_Projection(right, up, forward, scale,
                            np.array([f.sphere_centre @ right, f.sphere_centre @ up]), middle)
                for f in frames]
    # one window for all panels: the column, every fibre end, the sphere and its path
    points, spheres = [], []
    for f in frames:
        if f.column is not None:
            points.append(_box_corners(f.column))
        points += [f.segments.reshape(-1, 3), f.path]
        spheres.append((f.sphere_centre, f.sphere_radius))
    allpoints = np.concatenate([p for p in points if len(p)] or [np.zeros((0, 3))])
    allpoints = allpoints[np.all(np.isfinite(allpoints), axis=1)]
    screen = np.stack([allpoints @ right, allpoints @ up], axis=-1)
    low = screen.min(axis=0) if len(screen) else np.full(2, np.inf)
    high = screen.max(axis=0) if len(screen) else np.full(2, -np.inf)
    for centre, radius in spheres:
        c = np.array([centre @ right, centre @ up])
        low, high = np.minimum(low, c - radius), np.maximum(high, c + radius)
    extent = np.maximum(high - low, 1e-6)
    top = GLYPH_HEIGHT * s + 2 * pad                   # the time label
    bottom = 2 * GLYPH_HEIGHT * s + 2 * pad            # the scale bar and its label
    usable = np.array([view.width - 2 * pad, view.height - top - bottom], np.float64)
    usable = np.maximum(usable, 8.0)
    scale = float(np.min(usable / extent))
    pixel_centre = np.array([view.width / 2, top + usable[1] / 2])
    return [_Projection(right, up, forward, scale, (low + high) / 2, pixel_centre) for _ in frames]


def _nice_length(limit: float) -> float:
    """The largest 1, 2 or 5 x 10^k not above `limit` (> 0)."""
    exponent = math.floor(math.log10(limit))
    for mantissa in (5, 2, 1):
        value = mantissa * 10.0 ** exponent
        if value <= limit * (1 + 1e-9):
            return value
    return 10.0 ** exponent


# ---------------------------------------------------------------- panels

class _Primitives:
    """Screen-space segments (and disks: zero-length segments) for the raster kernel."""

    def __init__(self):
        self.parts = []

    def add(self, start: np.ndarray, end: np.ndarray, half_width, weight, layer: str) -> None:
        start = np.asarray(start, np.float64).reshape(-1, 2)
        end = np.asarray(end, np.float64).reshape(-1, 2)
        count = len(start)
        if count == 0:
            return
        rows = np.empty((count, 7))
        rows[:, 0:2], rows[:, 2:4] = start, end
        rows[:, 4] = half_width
        rows[:, 5] = weight
        rows[:, 6] = _LAYER[layer]
        self.parts.append(rows[np.all(np.isfinite(rows), axis=1)])

    def arrays(self):
        rows = np.concatenate(self.parts) if self.parts else np.zeros((0, 7))
        return (np.ascontiguousarray(rows[:, 0:4]), np.ascontiguousarray(rows[:, 4]),
                np.ascontiguousarray(rows[:, 5]), np.ascontiguousarray(rows[:, 6], np.int32))


def _panel(frame: Frame, label: str, view: View, projection: _Projection,
           separator: bool) -> np.ndarray:
    from . import kernels

    width, height = view.width, view.height
    scale = projection.scale
    s = _font_scale(view)
    pad = 4 * s
    coverage = np.zeros((len(LAYERS), height, width), np.float32)
    prims = _Primitives()

    # column outline and the panel separator
    if frame.column is not None:
        corners = projection.pixels(_box_corners(frame.column))
        edges = np.array(_BOX_EDGES)
        prims.add(corners[edges[:, 0]], corners[edges[:, 1]], 0.5, 1.0, "guides")
    if separator:
        prims.add([0.5, 0.0], [0.5, float(height)], 0.5, 1.0, "guides")

    # fibres by group
    ends = projection.pixels(frame.segments)                     # (N, 2, 2)
    half = max(0.5, frame.fibre_radius * scale)
    touching = frame.touching
    cluster = frame.in_cluster & ~touching
    static = ~(frame.in_cluster | touching)
    if np.any(static):
        depth = frame.segments[static].mean(axis=1) @ projection.forward
        if frame.column is not None:
            span = _box_corners(frame.column) @ projection.forward
            near, far = span.min(), span.max()
        else:
            near, far = depth.min(), depth.max()
        fraction = np.clip((depth - near) / (far - near), 0.0, 1.0) if far > near else 0.0
        level = np.zeros(int(np.count_nonzero(static)), np.int64)
        if frame.speed is not None:                       # 0: slow, 1..SPEED_LEVELS: faster
            from .record.layout import speed_weight
            level = np.ceil(speed_weight(frame.speed[static]) * SPEED_LEVELS).astype(np.int64)
        opacity = 1.0 - DEPTH_FADE * np.broadcast_to(fraction, level.shape)
        indices = np.flatnonzero(static)
        for value in np.unique(level):
            rows = indices[level == value]
            prims.add(ends[rows, 0], ends[rows, 1], half, opacity[level == value],
                      "fibres" if value == 0 else f"speed{value}")
    prims.add(ends[cluster, 0], ends[cluster, 1], half, 1.0, "cluster")
    prims.add(ends[touching, 0], ends[touching, 1], half, 1.0, "touching")

    # the sphere's path, the sphere, the contacts
    if len(frame.path) > 1:
        path = projection.pixels(frame.path)
        prims.add(path[:-1], path[1:], 0.75, 1.0, "path")
    centre = projection.pixels(frame.sphere_centre)
    prims.add(centre, centre, max(0.5, frame.sphere_radius * scale), 1.0, "sphere")
    if len(frame.contacts):
        dots = projection.pixels(frame.contacts)
        prims.add(dots, dots, max(1.5, 1.6 * half), 1.0, "contacts")

    # scale bar (bottom left) in fibre lengths, and the labels
    bar = _nice_length(0.3 * width / scale)
    bar_px = bar * scale
    x0, y_bar = pad + s + 0.5, height - pad - s - 0.5           # on pixel centres: crisp
    tick = 2.0 * s
    bar_lines = [((x0, y_bar), (x0 + bar_px, y_bar)), ((x0, y_bar - tick), (x0, y_bar)),
                 ((x0 + bar_px, y_bar - tick), (x0 + bar_px, y_bar))]
    for a, b in bar_lines:
        prims.add(a, b, 0.5 * s, 1.0, "ink")
        prims.add(a, b, 1.5 * s + 0.5, 0.85, "halo")
    texts = [(label, pad, pad),
             (f"{bar:g} L", int(y_bar - tick - s - GLYPH_HEIGHT * s), int(x0))]
    for text, row, column in texts:
        mask = text_mask(text, s)
        if mask.size:
            _blit(coverage[_LAYER["ink"]], mask, row, column)
            halo = _dilate(mask, s)
            _blit(coverage[_LAYER["halo"]], halo, row - s, column - s)
    coverage[_LAYER["halo"]] *= np.float32(0.85)

    kernels.ensure_taichi()
    segments, half_widths, weights, layers = prims.arrays()
    if len(segments):
        kernels.raster_segments(segments, half_widths, weights, layers, coverage)
    image = np.zeros((height, width, 3), np.uint8)
    colours = np.asarray(COLOURS, np.float64) / 255.0
    kernels.composite_layers(coverage, colours, np.asarray(BACKGROUND, np.float64) / 255.0, image)
    return image


def render_panels(frames: list[Frame], view: View | None = None,
                  labels: list[str] | None = None) -> np.ndarray:
    """(H, W * len(frames), 3) uint8: one labelled panel per frame, side by side.

    Without `view.follow` every panel shares one window (the column and the
    sphere's path over all frames), so panels compare at the same scale.
    Labels default to the frame times ("t = 12.5"), with the sphere's mode in a
    monolayer (frame_label).
    """
    view = view or View()
    frames = list(frames)
    if not frames:
        raise ValueError("render_panels needs at least one frame")
    if labels is None:
        labels = [frame_label(f) for f in frames]
    if len(labels) != len(frames):
        raise ValueError(f"{len(labels)} labels for {len(frames)} frames")
    projections = _projections(frames, view)
    panels = [_panel(f, str(label), view, p, separator=k > 0)
              for k, (f, label, p) in enumerate(zip(frames, labels, projections))]
    return np.concatenate(panels, axis=1)


from .files import check_writable  # noqa: E402  (OSError now if a PNG or MP4 path cannot be written)


def write_png(path: str, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG (creates the folder)."""
    import imageio.v3 as iio

    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    iio.imwrite(path, np.ascontiguousarray(image, np.uint8), extension=".png")


# ---------------------------------------------------------------- command-line values

def parse_times(values, option: str = "--snapshots") -> list[float]:
    """Times from 'T1,T2,...' strings (one or several); ValueError with one line if bad."""
    items = [item.strip() for value in ([values] if isinstance(values, str) else values)
             for item in str(value).split(",")]
    times = []
    for item in items:
        try:
            time = float(item)
        except ValueError:
            time = math.nan
        if not (math.isfinite(time) and time >= 0):
            raise ValueError(f"{option} {item!r}: expected non-negative sim times in L/U0, "
                             "e.g. 0,12.5")
        times.append(time)
    if not times:
        raise ValueError(f"{option}: expected at least one time")
    return times


def parse_size(value: str) -> tuple[int, int]:
    """'WxH' -> (W, H) pixels; ValueError if malformed or outside [16, 8192]."""
    parts = value.lower().split("x")
    try:
        width, height = (int(p) for p in parts)
    except ValueError:
        raise ValueError(f"--size {value!r}: expected WIDTHxHEIGHT in pixels, e.g. 480x800") from None
    if not (16 <= width <= 8192 and 16 <= height <= 8192):
        raise ValueError(f"--size {value!r}: width and height must be in [16, 8192] pixels")
    return width, height


def parse_direction(value: str) -> tuple[float, float, float]:
    """'DX,DY,DZ' -> a non-zero finite direction; ValueError otherwise."""
    try:
        direction = tuple(float(p) for p in value.split(","))
    except ValueError:
        direction = ()
    if len(direction) != 3 or not all(map(math.isfinite, direction)) or not any(direction):
        raise ValueError(f"--direction {value!r}: expected three numbers DX,DY,DZ, not all zero")
    return direction


def view_from_options(plane: str | None = None, direction: str | None = None,
                      follow: float | None = None, size: str | None = None) -> View:
    """A View from command-line strings (ValueError with one line if bad)."""
    width, height = parse_size(size) if size else (View.width, View.height)
    if follow is not None and not (math.isfinite(follow) and follow > 0):
        raise ValueError(f"--follow {follow!r}: expected a window height > 0 in L")
    return View(plane=plane or "xz", direction=parse_direction(direction) if direction else None,
                width=width, height=height, follow=follow)


# ---------------------------------------------------------------- video

def video_unavailable_reason() -> str | None:
    """None if imageio can write MP4 through its ffmpeg plugin, else why not (one line)."""
    try:
        import imageio_ffmpeg
    except ImportError:
        return "--video needs imageio's ffmpeg plugin: pip install imageio[ffmpeg]"
    try:
        imageio_ffmpeg.get_ffmpeg_exe()
    except Exception as error:   # noqa: BLE001 - any failure to find the binary
        return f"--video: imageio's ffmpeg plugin has no ffmpeg binary ({error})"
    return None


# ---------------------------------------------------------------- live simulation

def frame_from_state(model, state, report=None, path: np.ndarray | None = None) -> Frame:
    """A Frame of a live simulation's state at the end of the step that `report` describes.

    The cluster, touching fibres and contact points come from the step's
    report (state.StepReport); the fibres that moved in that step count as
    in the cluster too, except with hydrodynamics, where every fibre moves
    and the frame carries their speeds instead. Without a report the state
    must have no contacts (a start). `path` is the sphere path so far
    (default: the current centre only).
    """
    count = model.fibre_count
    in_cluster = np.zeros(count, bool)
    touching = np.zeros(count, bool)
    contacts = np.zeros((0, 3), np.float32)
    hydrodynamic = bool(model.scene.physics.hydrodynamics)
    speed = np.zeros(count) if hydrodynamic else None
    if report is not None:
        in_cluster[report.cluster_now] = True
        moving = np.asarray(report.moving, np.int64)
        if hydrodynamic and report.speeds is not None:
            speed[moving] = report.speeds
        elif len(moving):
            in_cluster[moving] = True
        touching[report.touching] = True
        contacts = report.contacts.points.astype(np.float32)
    elif len(state.contacts):
        raise ValueError("frame_from_state: a state with contacts needs its step's report")
    segments = np.stack([state.centres - 0.5 * state.directions,
                         state.centres + 0.5 * state.directions], axis=1)
    metrics = None
    if model.scene.monolayer:          # the panel label names the sphere's mode (section 7.3)
        from .observables import sphere_modes
        metrics = {"sphere_mode": float(sphere_modes(int(np.count_nonzero(touching))))}
    return Frame(time=state.time, metrics=metrics, segments=segments, fibre_radius=0.5 / model.aspect_ratio,
                 sphere_centre=state.sphere_position.copy(),
                 sphere_radius=0.5 * model.sphere_diameter, in_cluster=in_cluster,
                 touching=touching,
                 path=state.sphere_position[None] if path is None else path,
                 contacts=contacts, column=np.asarray(model.column_size), speed=speed)


class Snapshots:
    """Observer: a frame at the first step at or after each requested time; one PNG at the end.

    Requested times past the end of the run are drawn at the final state (with
    a note on stderr); labels give the time actually drawn.
    """

    def __init__(self, times, path: str, view: View | None = None):
        self.times = sorted(float(t) for t in times)
        self.path = path
        self.written = None
        check_writable(path)
        self.view = view or View()
        self.frames: list[Frame] = []
        self._pending = list(self.times)
        self._trail: list[np.ndarray] = []
        self._report = None

    def _capture(self, model, state, report) -> None:
        due = 0
        while due < len(self._pending) and self._pending[due] <= state.time + 1e-12:
            due += 1
        if due:
            frame = frame_from_state(model, state, report, np.array(self._trail))
            self.frames += [frame] * due
            del self._pending[:due]

    def start(self, model, state) -> None:
        self._trail = [state.sphere_position.copy()]
        self._capture(model, state, None)

    def step(self, model, state, report) -> None:
        self._trail.append(state.sphere_position.copy())
        self._report = report
        if self._pending:
            self._capture(model, state, report)

    def finish(self, model, state, summary) -> None:
        if self._pending:
            late = ", ".join(f"{t:g}" for t in self._pending)
            sys.stderr.write(f"tfibre: snapshot time(s) {late} after the end of the run "
                             f"(t = {state.time:.4g}): drawn at the end\n")
            report = None if self._report is None else self._report.refreshed()
            self.frames += [frame_from_state(model, state, report, np.array(self._trail))] \
                * len(self._pending)
            self._pending = []
        write_png(self.path, render_panels(self.frames, self.view))
        self.written = f"snapshots ({len(self.frames)} panels) -> {self.path}"


class Video:
    """Observer: an MP4 with a frame every `interval` of sim time (needs imageio's ffmpeg plugin)."""

    def __init__(self, path: str, interval: float, view: View | None = None, fps: int = 25):
        reason = video_unavailable_reason()
        if reason:
            raise RuntimeError(reason)
        self.path, self.interval, self.view, self.fps = path, interval, view or View(), fps
        check_writable(path)
        self.written = None
        self._count = 0
        self._writer = None
        self._next = 0.0
        self._trail: list[np.ndarray] = []
        self._report = None

    def _append(self, model, state, report) -> None:
        image = render_panels([frame_from_state(model, state, report, np.array(self._trail))],
                              self.view)
        pad_rows, pad_columns = image.shape[0] % 2, image.shape[1] % 2   # even sizes for H.264
        if pad_rows or pad_columns:
            image = np.pad(image, ((0, pad_rows), (0, pad_columns), (0, 0)), constant_values=255)
        self._writer.append_data(image)
        self._count += 1
        self._next = (math.floor(state.time / self.interval + 1e-9) + 1) * self.interval

    def start(self, model, state) -> None:
        import imageio.v2 as imageio

        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        self._writer = imageio.get_writer(self.path, fps=self.fps, macro_block_size=1)
        self._trail = [state.sphere_position.copy()]
        self._append(model, state, None)

    def step(self, model, state, report) -> None:
        self._trail.append(state.sphere_position.copy())
        self._report = report
        if state.time + 1e-12 >= self._next:
            self._append(model, state, report)

    def finish(self, model, state, summary) -> None:
        self._append(model, state, None if self._report is None else self._report.refreshed())
        self._writer.close()
        self.written = f"video ({self._count} frames) -> {self.path}"
