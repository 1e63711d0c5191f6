"""Scene description: the validated, immutable input of one simulation.

Units: lengths in fibre lengths L (L = 1); times in L/U0, where U0 is the
Stokes settling speed of the isolated sphere. A scene is read from TOML (a
built-in name or a file), optionally patched by ``section.key=value``
overrides, and validated; every problem raises :class:`SceneError` with a
one-line message naming the key, the value and the valid range.
"""

import copy
import dataclasses
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "SceneError", "SceneInfo", "Fibres", "Sphere", "Column", "Physics",
    "Numerics", "Output", "Scene", "SECTIONS", "MAX_FIBRES",
    "builtin_scenes", "scene_from_dict", "load_scene", "load_configuration",
    "MEMORY_LIMIT_GIB", "memory_limit_bytes", "estimate_memory", "check_memory",
    "START_HEIGHT_DEFAULT", "auto_start_height",
]

MAX_FIBRES = 2_000_000
"""Largest fibre count accepted (too large for this machine beyond it)."""

MEMORY_LIMIT_GIB = 8.0
"""Largest memory [GiB] a scene may need (estimate_memory); the environment variable
TFIBRE_MEMORY_GIB sets another limit."""
# Peak bytes per item, measured with /usr/bin/time on tfibre run (README, "Memory"): rounded up.
BYTES_BASE = 100e6            # the process: Python, NumPy, Taichi
BYTES_PER_FIBRE = 200         # positions, directions, broad-phase arrays, generation
BYTES_PER_GRID_CELL = 12      # broad-phase grid of 1 L cells over the column and 1 L around it
BYTES_PER_STEP = 250          # the sphere's trajectory, one row per step
BYTES_PER_PATH_SAMPLE = 800   # a path_samples row, as arrays, lists and JSON text
BYTES_PER_DEPTH_BIN = 200     # a speed_profile bin, likewise
BYTES_PER_HYDRO_PAIR = 80     # physics.hydrodynamics: the dense stresslet arrays, per fibre pair N^2
                              # (6 + 1 + 1 doubles: rates, A_SS, its LU; measured 76 at N = 1,152-2,304)
MAX_GRID_CELLS = 2**31 - 1    # the grid kernel indexes cells with 32-bit integers


def memory_limit_bytes() -> float:
    """The memory limit [bytes]: TFIBRE_MEMORY_GIB (a positive number of GiB) or MEMORY_LIMIT_GIB."""
    text = os.environ.get("TFIBRE_MEMORY_GIB", "")
    try:
        gib = float(text) if text else MEMORY_LIMIT_GIB
    except ValueError:
        gib = MEMORY_LIMIT_GIB
    return (gib if math.isfinite(gib) and gib > 0 else MEMORY_LIMIT_GIB) * 2**30


def estimate_memory(scene: "Scene", fibre_count: int | None = None,
                    fall: float | None = None) -> dict[str, float]:
    """Lower bounds of the peak memory [bytes] of one run, by the key that drives each part.

    fibres.concentration: fibre_count (default scene.fibre_count; 0 with a configuration file
    unless given) x BYTES_PER_FIBRE; column: (width + 2)(depth + 2)(height + 2) grid cells x
    BYTES_PER_GRID_CELL; numerics.max_step: fall / max_step steps (the sphere never outruns
    U0, so a fall of `fall` L (default height + start height) takes at least fall / U0 and
    that many steps) x BYTES_PER_STEP; output.sample_interval: fall / interval samples;
    output.depth_bin: height / depth_bin bins; physics.hydrodynamics: fibre_count^2 pairs x
    BYTES_PER_HYDRO_PAIR (the dense stresslet arrays of tfibre.hydro)."""
    c, sphere = scene.column, scene.sphere
    if fibre_count is None:
        fibre_count = 0 if scene.fibres.configuration else scene.fibre_count
    if fall is None:
        start = (max(START_HEIGHT_DEFAULT, auto_start_height(sphere.diameter))
                 if sphere.start_height == "auto" else sphere.start_height)
        fall = c.height + start
    cells = math.ceil(c.width + 2) * math.ceil(c.depth + 2) * math.ceil(c.height + 2)
    hydro = float(fibre_count) ** 2 * BYTES_PER_HYDRO_PAIR if scene.physics.hydrodynamics else 0.0
    return {"fibres.concentration": fibre_count * BYTES_PER_FIBRE,
            "physics.hydrodynamics": hydro,
            "column": cells * BYTES_PER_GRID_CELL,
            "numerics.max_step": (fall / scene.numerics.max_step + 1) * BYTES_PER_STEP,
            "output.sample_interval": (fall / scene.output.sample_interval + 1) * BYTES_PER_PATH_SAMPLE,
            "output.depth_bin": (c.height / scene.output.depth_bin + 1) * BYTES_PER_DEPTH_BIN}


def check_memory(scene: "Scene", source: str, fibre_count: int | None = None,
                 fall: float | None = None) -> None:
    """SceneError naming the key that needs the most memory when estimate_memory exceeds the
    limit (memory_limit_bytes), or when the grid has more cells than its kernel can index."""
    c = scene.column
    parts = estimate_memory(scene, fibre_count, fall)
    limit = memory_limit_bytes()
    largest = max(parts, key=parts.get)
    total = BYTES_BASE + sum(parts.values())
    cells = parts["column"] / BYTES_PER_GRID_CELL
    if total <= limit and cells <= MAX_GRID_CELLS:
        return
    room = limit - BYTES_BASE - (total - BYTES_BASE - parts[largest])   # for the largest part
    need = f"needs about {total / 2**30:.3g} GiB, more than the {limit / 2**30:.3g} GiB limit"
    if cells > MAX_GRID_CELLS or largest == "column":
        key = max(("width", "depth", "height"), key=lambda k: getattr(c, k))
        most = min(MAX_GRID_CELLS, max(room, 0.0) / BYTES_PER_GRID_CELL)
        raise SceneError(
            f"{source}: column.{key} = {_show(getattr(c, key))}: a {c.width:g} x {c.depth:g} x "
            f"{c.height:g} column has a broad-phase grid of {cells:.4g} cells of 1 L^3, which "
            + ("is more than its kernel can index" if cells > MAX_GRID_CELLS else need)
            + f" (valid: (width + 2)(depth + 2)(height + 2) at most {most:.4g} cells)")
    if largest == "physics.hydrodynamics":
        fibres = parts[largest] / BYTES_PER_HYDRO_PAIR
        most = math.sqrt(max(room, 0.0) / BYTES_PER_HYDRO_PAIR)
        raise SceneError(
            f"{source}: physics.hydrodynamics = true: {round(math.sqrt(fibres)):,} fibres need dense N x N mobility "
            f"arrays of {parts[largest] / 2**30:.3g} GiB; the run {need} (valid: at most {math.floor(most):,} fibres "
            f"here, fibres.concentration at most {most / scene.filled_measure:.4g}, or a smaller column; "
            f"TFIBRE_MEMORY_GIB sets the limit)")
    value = {"fibres.concentration": scene.fibres.concentration, "numerics.max_step": scene.numerics.max_step,
             "output.sample_interval": scene.output.sample_interval,
             "output.depth_bin": scene.output.depth_bin}[largest]
    if largest == "fibres.concentration":
        bound = f"at most {max(room, 0.0) / BYTES_PER_FIBRE / scene.filled_measure:.4g} here"
        what = f"{parts[largest] / BYTES_PER_FIBRE:.4g} fibres"
    else:
        per = {"numerics.max_step": BYTES_PER_STEP, "output.sample_interval": BYTES_PER_PATH_SAMPLE,
               "output.depth_bin": BYTES_PER_DEPTH_BIN}[largest]
        count = parts[largest] / per
        what = {"numerics.max_step": f"at least {count:.4g} steps",
                "output.sample_interval": f"at least {count:.4g} path samples",
                "output.depth_bin": f"{count:.4g} depth bins"}[largest]
        bound = (f"at least {value * count * per / room:.4g} here" if room > 0
                 else "none here: shrink the column")
    raise SceneError(f"{source}: {largest} = {_show(value)}: {what}; the run {need} "
                     f"(valid: {bound}; TFIBRE_MEMORY_GIB sets the limit)")


class SceneError(ValueError):
    """One-line, user-facing message naming the key, the value and the valid range."""

    def __init__(self, message: str):
        super().__init__(" ".join(str(message).splitlines()))


@dataclass(frozen=True)
class SceneInfo:
    """What is simulated: ``kind`` of scene, random ``seed`` (int >= 0), and a ``name``."""

    kind: str = "suspension"
    seed: int = 1
    name: str = "custom"


@dataclass(frozen=True)
class Fibres:
    """The fibres: aspect ratio r = L/d (> 1), number density nL^3 (fibres per L^3),
    initial ``orientation`` ("isotropic" or "vertical"), whether they are ``pinned``
    (held fixed), and an optional initial ``configuration`` file ("" = generate)."""

    aspect_ratio: float = 20.0
    concentration: float = 0.5
    orientation: str = "isotropic"
    pinned: bool = False
    configuration: str = ""


@dataclass(frozen=True)
class Sphere:
    """The settling sphere: ``diameter`` in L and ``start_height`` in L: the gap from the
    column top to the sphere centre at the start, or "auto" (see START_HEIGHT_AUTO)."""

    diameter: float = 0.5
    start_height: float | str = "auto"


START_HEIGHT_DEFAULT = 1.0
"""``sphere.start_height = "auto"``: the centre starts this far [L] above the column top where the
sphere there touches no fibre (every sphere up to sigma = 1 L; the value every scene had before
"auto"), else just above the highest point a fibre can reach (see auto_start_height)."""
START_CLEARANCE = 0.01
"""Gap [L] left between an auto-placed sphere and the highest point a fibre can reach."""


def auto_start_height(diameter: float) -> float:
    """The start height [L] that clears every fibre of any scene: fibre centres lie in the column,
    so no fibre reaches above top + L/2, and the sphere's lowest point must be above that:
    L/2 + sigma/2 + START_CLEARANCE (``sphere.start_height = "auto"`` takes it when a sphere
    START_HEIGHT_DEFAULT above the top would touch a fibre)."""
    return 0.5 + 0.5 * diameter + START_CLEARANCE


@dataclass(frozen=True)
class Column:
    """The box holding the fibres, in L: x in [0, width], y in [0, depth], z in [0, height]."""

    width: float = 8.0
    depth: float = 8.0
    height: float = 64.0


@dataclass(frozen=True)
class Physics:
    """Physics switches: long-range ``hydrodynamics`` (2.5)-(2.18), and the
    Coulomb ``friction`` coefficient chi = chi_s = chi_d of (6.1) at fibre-fibre contacts (0:
    none) and ``sphere_friction`` at sphere-fibre contacts ("auto": the same as ``friction``)."""

    hydrodynamics: bool = False
    friction: float = 0.0
    sphere_friction: float | str = "auto"   # chi at sphere-fibre contacts; "auto": physics.friction
    lubrication_gap: float | str = "auto"   # eps_0 of section 7.1 (monolayer); "auto": 2 there, none in 3-D

    @property
    def lubrication_gap_value(self) -> float:
        """eps_0 of the monolayer's lubrication (7.1)-(7.3): lubrication_gap, or for "auto"
        lubrication.DEFAULT_GAP (= 2; the paper: "greater than unity"); 0 is none. 3-D scenes
        (semi-dilute: section 2 neglects lubrication) never use it."""
        if self.lubrication_gap == "auto":
            from .lubrication import DEFAULT_GAP
            return DEFAULT_GAP
        return float(self.lubrication_gap)

    @property
    def sphere_contact_friction(self) -> float:
        """chi at sphere-fibre contacts: sphere_friction, or friction where it is "auto"."""
        return self.friction if self.sphere_friction == "auto" else float(self.sphere_friction)

    @property
    def frictional(self) -> bool:
        """Whether any contact has friction (the frictional solve runs)."""
        return self.friction > 0.0 or self.sphere_contact_friction > 0.0


@dataclass(frozen=True)
class Numerics:
    """Integrator controls: ``max_step`` (L/U0), contact ``gap_tolerance`` (L), LCP residual
    ``lcp_tolerance`` (dimensionless), stall detection (the sphere moving less than
    ``stall_distance`` L in ``stall_time`` L/U0), and a cap ``max_events`` on contact events.
    ``contact_turn`` (radians) caps the step while the sphere slides on a fibre: the
    contact normal may turn by at most this angle per step (0 = no cap).
    ``preset`` ("fast", "default", "accurate") sets the accuracy knobs of PRESETS that the
    scene does not set itself; the resolved scene records the preset and every value."""

    preset: str = "default"
    integrator: str = "euler"         # "euler" (frozen velocities, the paper's) or "midpoint"
    max_step: float = 0.025
    contact_turn: float = 0.1
    gap_tolerance: float = 1e-9
    lcp_tolerance: float = 1e-10
    stall_time: float = 20.0
    stall_distance: float = 0.01
    max_events: int = 10_000_000
    max_wall_seconds: float = 0.0     # stop a run after this much wall time [s] in one process (0: no limit)
    stop_after_window: bool = False   # end a run (completed) once the sphere is below the C_d window
    # contact events and the constraint solve (README, "Scene reference", for each)
    break_rate: float = 1e-9          # a zero-force contact separating faster than this breaks [U0]
    parallel_limit: float = 1e-8      # |p_a ^ p_b| below which a side contact is dropped as parallel
    end_margin: float = 1e-9          # an end contact turns into a side contact this far inside [L]
    end_hysteresis: float = 0.0       # a side contact turns into an end contact this far beyond the end [L]
    event_window: float = 1e-12       # events within this relative time of the earliest happen together
    slide_samples: int = 16           # samples per step of the slide-off search
    touch_tolerance: float = 1e-11    # sphere-fibre gap counted as touching [L]
    touch_iterations: int = 200       # conservative-advancement iterations per step
    touch_curvature: bool = False     # unresolved approaches go on by a second-order gap bound (3-D; a plane: always)
    lcp_regularization: float = 1e-10 # contact compliance, relative to the mean Delassus diagonal
    lcp_warm_start: bool = True       # start the pivoting from the last step's active contacts
    projection_sweeps: int = 8        # drift projection: linearized LCP sweeps per step
    zero_step: float = 1e-13          # a step shorter than this makes no progress [L/U0]
    max_zero_steps: int = 20_000      # consecutive zero steps before a run is declared stalled
    moving_fibres: str = "cluster"    # "cluster" (section 2.5) or "all" (benchmark: every fibre moves)
    friction_iterations: int = 60     # Newton iterations of a frictional solve before its fallback
    friction_tolerance: float = 1e-7  # residual accepted from a frictional solve (rates / max(|q|, 1))
    # long-range hydrodynamics (physics.hydrodynamics; README, "Hydrodynamics")
    hydro_intervals_near: int = 10    # Simpson intervals of the outer pair integral, centres <= near distance
    hydro_intervals_far: int = 6      # ... and beyond it (section 2.4: 10 and 6)
    hydro_near_distance: float = 1.0  # centre distance that separates near from far pairs [L]
    hydro_outer: str = "auto"         # "auto": graded rule for pairs closer than 0.1 L; "simpson": the paper's
    hydro_refresh: float = 0.0        # keep pair integrals until a fibre moved or turned this much [L] (0: always)
    hydro_refresh_bands: int = 0      # > 0: the move threshold doubles per distance band 2^k-2^(k+1) L (0: one band)
    hydro_tolerance: float = 1e-12    # stresslet residual accepted, relative to the right-hand side
    hydro_far_distance: float = 0.0   # pairs with centres further apart are point multipoles [L] (0: none)
    hydro_blas_threads: int = 1       # BLAS threads of the stresslet block's products, solves and LU


@dataclass(frozen=True)
class Output:
    """Output paths ("" = none): ``recording`` written every ``frame_interval`` L/U0, and ``summary``.

    The summary samples the sphere's position every ``sample_interval`` L/U0
    (for diffusivities) and its mean speed over depth bins of ``depth_bin`` L
    (for the entrance length).
    """

    recording: str = ""
    frame_interval: float = 0.1
    summary: str = ""
    sample_interval: float = 0.25
    depth_bin: float = 0.5
    checkpoint: str = ""                # checkpoint file (tfibre.checkpoint; "" = none)
    checkpoint_interval: float = 10.0   # sim time between checkpoints [L/U0]


@dataclass(frozen=True)
class Scene:
    """A complete, validated scene (build it with :func:`load_scene` or :func:`scene_from_dict`)."""

    scene: SceneInfo = field(default_factory=SceneInfo)
    fibres: Fibres = field(default_factory=Fibres)
    sphere: Sphere = field(default_factory=Sphere)
    column: Column = field(default_factory=Column)
    physics: Physics = field(default_factory=Physics)
    numerics: Numerics = field(default_factory=Numerics)
    output: Output = field(default_factory=Output)

    def to_dict(self) -> dict:
        """Fully resolved ``{"scene": {...}, "fibres": {...}, ...}``; JSON-serializable."""
        return dataclasses.asdict(self)

    def to_toml(self) -> str:
        """TOML text that :func:`load_scene` parses back to an equal scene
        (a relative ``fibres.configuration`` is then read relative to the file)."""
        lines = ["# tfibre scene, fully resolved"]
        for section, table in self.to_dict().items():
            lines += ["", f"[{section}]"]
            lines += [f"{key} = {_toml_value(value)}" for key, value in table.items()]
        return "\n".join(lines) + "\n"

    @property
    def fibre_count(self) -> int:
        """Number of generated fibres, round(nL^3 * width * depth * height), or for a
        monolayer round(nL^2 * width * height) (meaningful only when ``fibres.configuration``
        is "")."""
        return round(self.fibres.concentration * self.filled_measure)

    @property
    def filled_measure(self) -> float:
        """The volume [L^3] (suspension) or, for a monolayer, the area [L^2] filled with fibres."""
        c = self.column
        return c.width * c.height * (1.0 if self.monolayer else c.depth)

    @property
    def monolayer(self) -> bool:
        """Whether fibres and sphere are confined to the plane y = column.depth / 2 (section 7)."""
        return self.scene.kind == "monolayer"

    @property
    def column_top(self) -> float:
        """Height of the column top, z = column.height, in L."""
        return self.column.height


# numerics.preset -> the accuracy knobs it sets (keys the scene names itself win). "default" is
# the paper's method and the defaults above (frozen velocities: the step error is first order);
# "fast" doubles the step and loosens the sliding cap and, with physics.hydrodynamics, reuses pair
# integrals until a fibre moved 3e-2 L (the threshold doubling per distance band) and treats pairs
# more than 4 L apart as point multipoles (README, "Hydrodynamics"); "accurate" takes a five times smaller
# step, a three times tighter sliding cap and tighter tolerances. (The midpoint integrator,
# second order while the sphere slides round a fibre, is not in it: in dense clusters it makes
# many more contact events; README, "Presets".)
PRESETS: dict[str, dict[str, Any]] = {
    "fast": {"max_step": 0.05, "contact_turn": 0.2, "slide_samples": 8,
             "hydro_refresh": 0.1, "hydro_refresh_bands": 3, "hydro_far_distance": 4.0, "hydro_tolerance": 1e-8},
    "default": {},
    "accurate": {"integrator": "midpoint", "max_step": 0.005, "contact_turn": 0.03, "slide_samples": 64,
                 "gap_tolerance": 1e-10, "lcp_tolerance": 1e-12, "touch_tolerance": 1e-12},
}

SECTIONS: dict[str, type] = {
    "scene": SceneInfo, "fibres": Fibres, "sphere": Sphere, "column": Column,
    "physics": Physics, "numerics": Numerics, "output": Output,
}

# (section, key) -> (accepts(value), problem when not accepted, valid range).
_Rule = tuple[Callable[[Any], bool], str | Callable[[Any], str], str]
_RULES: dict[tuple[str, str], _Rule] = {
    ("scene", "kind"): (lambda v: v in ("suspension", "monolayer"), "unknown scene kind",
                        '"suspension" or "monolayer"'),
    ("scene", "seed"): (lambda v: v >= 0, "seed must be non-negative", "an integer >= 0"),
    ("fibres", "aspect_ratio"): (lambda v: v > 1, "a fibre must be longer than it is thick", "> 1"),
    ("fibres", "concentration"): (lambda v: v >= 0, "concentration must be non-negative", ">= 0"),
    ("fibres", "orientation"): (
        lambda v: v in ("isotropic", "vertical"), "unknown orientation", '"isotropic" or "vertical"'),
    ("sphere", "diameter"): (lambda v: v > 0, "diameter must be positive", "> 0"),
    ("sphere", "start_height"): (lambda v: v == "auto" or v >= 0, "start height must be non-negative",
                                 '>= 0, or "auto"'),
    ("column", "width"): (lambda v: v >= 1, "a column narrower than a fibre length is rejected", ">= 1"),
    ("column", "depth"): (lambda v: v >= 1, "a column narrower than a fibre length is rejected", ">= 1"),
    ("column", "height"): (
        lambda v: v > 15,
        "C_d is measured over the column minus its first 10 L and last 5 L, "
        "so a column of 15 L or less has no measurement window", "> 15"),
    ("numerics", "hydro_intervals_near"): (lambda v: 2 <= v <= 1000 and v % 2 == 0,
                                           "Simpson's rule needs an even interval count", "an even integer in [2, 1000]"),
    ("numerics", "hydro_intervals_far"): (lambda v: 2 <= v <= 1000 and v % 2 == 0,
                                          "Simpson's rule needs an even interval count", "an even integer in [2, 1000]"),
    ("numerics", "hydro_near_distance"): (lambda v: v >= 0, "a distance cannot be negative", ">= 0"),
    ("numerics", "hydro_outer"): (lambda v: v in ("auto", "simpson"), "unknown outer rule", '"auto" or "simpson"'),
    ("numerics", "hydro_refresh"): (lambda v: 0 <= v <= 1, "refresh threshold out of range", ">= 0 and <= 1"),
    ("numerics", "hydro_refresh_bands"): (lambda v: 0 <= v <= 8, "refresh bands out of range", "an integer in [0, 8]"),
    ("numerics", "hydro_tolerance"): (lambda v: 0 < v <= 1e-3, "tolerance out of range", "> 0 and <= 1e-3"),
    ("numerics", "hydro_far_distance"): (lambda v: v == 0 or v >= 1.5,
                                         "point multipoles need centres well beyond one fibre length apart",
                                         "0 (off) or >= 1.5"),
    ("physics", "friction"): (lambda v: v >= 0.0, "a friction coefficient cannot be negative", ">= 0"),
    ("physics", "lubrication_gap"): (lambda v: v == "auto" or (v >= 0.0 and math.isfinite(v)),
                                     "a gap ratio is finite and cannot be negative", '>= 0 (0: none) or "auto"'),
    ("physics", "sphere_friction"): (lambda v: v == "auto" or v >= 0.0, "a friction coefficient cannot be negative",
                                     '>= 0, or "auto" (physics.friction)'),
    ("numerics", "preset"): (lambda v: v in PRESETS, "unknown preset", '"fast", "default" or "accurate"'),
    ("numerics", "integrator"): (lambda v: v in ("euler", "midpoint"), "unknown integrator",
                                 '"euler" or "midpoint"'),
    ("numerics", "max_step"): (lambda v: 0 < v <= 1, "step out of range", "> 0 and <= 1"),
    ("numerics", "gap_tolerance"): (lambda v: 0 < v <= 1e-3, "tolerance out of range", "> 0 and <= 1e-3"),
    ("numerics", "lcp_tolerance"): (lambda v: 0 < v <= 1e-3, "tolerance out of range", "> 0 and <= 1e-3"),
    ("numerics", "stall_time"): (lambda v: v > 0, "stall time must be positive", "> 0"),
    ("numerics", "stall_distance"): (lambda v: v > 0, "stall distance must be positive", "> 0"),
    ("numerics", "contact_turn"): (lambda v: 0 <= v <= 1, "contact turn must be in [0, 1] radian", "[0, 1]"),
    ("numerics", "max_events"): (lambda v: v >= 1, "at least one event is needed", "an integer >= 1"),
    ("numerics", "max_wall_seconds"): (lambda v: v >= 0, "a wall-time budget cannot be negative",
                                       ">= 0 (0: no limit)"),
    ("numerics", "break_rate"): (lambda v: 0 < v <= 1e-3, "break rate out of range", "> 0 and <= 1e-3"),
    ("numerics", "parallel_limit"): (lambda v: 1e-9 <= v <= 1e-3,
                                     "parallel limit out of range (below 1e-9 held contacts would reach "
                                     "the closest-point formulas' own degeneracy threshold, 1e-10)",
                                     ">= 1e-9 and <= 1e-3"),
    ("numerics", "end_margin"): (lambda v: 0 < v <= 1e-3, "end margin out of range", "> 0 and <= 1e-3"),
    ("numerics", "end_hysteresis"): (lambda v: 0 <= v <= 1e-4, "end hysteresis out of range", ">= 0 and <= 1e-4"),
    ("numerics", "event_window"): (lambda v: 0 <= v <= 1e-6, "event window out of range", ">= 0 and <= 1e-6"),
    ("numerics", "slide_samples"): (lambda v: 1 <= v <= 4096, "slide samples out of range", "an integer in [1, 4096]"),
    ("numerics", "touch_tolerance"): (lambda v: 0 < v <= 1e-6, "touch tolerance out of range", "> 0 and <= 1e-6"),
    ("numerics", "touch_iterations"): (lambda v: 1 <= v <= 100_000, "touch iterations out of range",
                                       "an integer in [1, 100000]"),
    ("numerics", "lcp_regularization"): (lambda v: 0 < v <= 1e-4, "regularization out of range", "> 0 and <= 1e-4"),
    ("numerics", "projection_sweeps"): (lambda v: 1 <= v <= 1000, "projection sweeps out of range",
                                        "an integer in [1, 1000]"),
    ("numerics", "zero_step"): (lambda v: 0 < v <= 1e-6, "zero step out of range", "> 0 and <= 1e-6"),
    ("numerics", "max_zero_steps"): (lambda v: v >= 1, "at least one zero step is needed", "an integer >= 1"),
    ("numerics", "friction_tolerance"): (lambda v: 0 < v <= 1e-3, "tolerance out of range", "> 0 and <= 1e-3"),
    ("numerics", "friction_iterations"): (lambda v: 1 <= v <= 10_000, "friction iterations out of range",
                                          "an integer in [1, 10000]"),
    ("numerics", "hydro_blas_threads"): (lambda v: 1 <= v <= 256, "BLAS threads out of range",
                                       "an integer in [1, 256]"),
    ("numerics", "moving_fibres"): (lambda v: v in ("cluster", "all"), "unknown moving-fibre rule",
                                    '"cluster" or "all"'),
    ("output", "frame_interval"): (lambda v: v > 0, "frame interval must be positive", "> 0"),
    ("output", "sample_interval"): (lambda v: v > 0, "sample interval must be positive", "> 0"),
    ("output", "checkpoint_interval"): (lambda v: 0 < v < math.inf, "checkpoint interval must be a positive time",
                                        "> 0, finite"),
    ("output", "depth_bin"): (lambda v: 0 < v <= 16, "depth bin must be positive and at most 16 L", "(0, 16]"),
}

_TYPE_NAMES = {float: "a number", int: "an integer", bool: "true or false", str: "a string"}
_AUTO_KEYS = {("sphere", "start_height"), ("physics", "sphere_friction"), ("physics", "lubrication_gap")}    # float keys that also take the string "auto"


def _show(value: Any) -> str:
    """repr of a value, shortened to keep messages readable."""
    text = repr(value)
    return text if len(text) <= 80 else text[:77] + "..."


def _fields(section: str) -> dict[str, dataclasses.Field]:
    return {f.name: f for f in dataclasses.fields(SECTIONS[section])}


def _check_value(section: str, key: str, value: Any, source: str) -> Any:
    """Type-check, convert (int -> float) and range-check one known key."""
    kind = _fields(section)[key].type
    if (section, key) in _AUTO_KEYS:       # a number, or the string "auto"
        if value == "auto":
            return value
        kind = float
    accepts, problem, valid = _RULES.get((section, key), (lambda v: True, "", _TYPE_NAMES[kind]))
    where = f"{source}: {section}.{key} = {_show(value)}"
    if kind is float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    elif kind is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    else:
        ok = isinstance(value, kind)
    if not ok:
        raise SceneError(f"{where}: wrong type, expected {_TYPE_NAMES[kind]} (valid: {valid})")
    if kind is float:
        try:
            value = float(value)
        except OverflowError:
            value = math.inf
        if not math.isfinite(value):
            raise SceneError(f"{where}: must be finite (valid: {valid})")
    if not accepts(value):
        text = problem(value) if callable(problem) else problem
        raise SceneError(f"{where}: {text} (valid: {valid})")
    return value


def scene_from_dict(data: dict, *, source: str = "<dict>") -> Scene:
    """Validate ``{"section": {"key": value}}`` (missing keys take defaults) into a Scene."""
    if not isinstance(data, Mapping):
        raise SceneError(f"{source}: scene = {_show(data)}: not a table (valid: tables {', '.join(SECTIONS)})")
    for section in data:
        if section not in SECTIONS:
            raise SceneError(f"{source}: [{section}]: unknown section (valid: {', '.join(SECTIONS)})")
    parts = {}
    for section, cls in SECTIONS.items():
        table = data.get(section, {})
        known = _fields(section)
        if not isinstance(table, Mapping):
            raise SceneError(f"{source}: {section} = {_show(table)}: not a table "
                             f"(valid: a [{section}] table with keys {', '.join(known)})")
        values = {}
        for key, value in table.items():
            if key not in known:
                raise SceneError(f"{source}: {section}.{key} = {_show(value)}: unknown key "
                                 f"(valid: {', '.join(known)})")
            values[key] = _check_value(section, key, value, source)
        if section == "numerics":     # the preset's knobs, where the scene sets none itself
            for key, value in PRESETS[values.get("preset", "default")].items():
                values.setdefault(key, value)
        parts[section] = cls(**values)
    scene = Scene(**parts)
    numerics = scene.numerics
    if scene.physics.hydrodynamics and scene.fibres.pinned:
        raise SceneError(f"{source}: physics.hydrodynamics = true: not implemented for a pinned bed "
                         f"(fibres.pinned = true; valid: hydrodynamics = false there)")
    if scene.physics.hydrodynamics and scene.physics.frictional:
        raise SceneError(f"{source}: physics.hydrodynamics = true: not implemented with friction yet "
                         f"(physics.friction = {_show(scene.physics.friction)}, physics.sphere_friction = "
                         f"{_show(scene.physics.sphere_friction)}; valid: both 0 with hydrodynamics)")
    if scene.monolayer:
        _check_monolayer(scene, source)
    elif scene.physics.lubrication_gap != "auto" and scene.physics.lubrication_gap != 0.0:
        raise SceneError(f"{source}: physics.lubrication_gap = {_show(scene.physics.lubrication_gap)}: lubrication "
                         f"between fibres is modelled in a monolayer only (section 7.1; semi-dilute suspensions "
                         f"neglect it, section 2) (valid: \"auto\" or 0 with scene.kind = \"{scene.scene.kind}\")")
    if numerics.touch_tolerance >= numerics.gap_tolerance:
        # the drift projection leaves held contacts at gap_tolerance; a pair that separates
        # from there must not count as touching again, or it is made and broken at one instant
        # until numerics.max_zero_steps stops the run (paper-n12 seed 1 with both at 1e-11)
        raise SceneError(f"{source}: numerics.touch_tolerance = {_show(numerics.touch_tolerance)}: not below "
                         f"numerics.gap_tolerance = {_show(numerics.gap_tolerance)}, the gap held contacts are "
                         f"projected to (valid: touch_tolerance < gap_tolerance)")
    if scene.fibres.configuration == "":
        c = scene.column
        n = scene.fibres.concentration * scene.filled_measure
        box = f"{c.width:g} x {c.height:g} plane" if scene.monolayer else f"{c.width:g} x {c.depth:g} x {c.height:g} column"
        if not math.isfinite(n) or round(n) > MAX_FIBRES:
            raise SceneError(
                f"{source}: fibres.concentration = {_show(scene.fibres.concentration)}: "
                f"a {box} gives {n:.4g} fibres, too large for this machine (valid: at most {MAX_FIBRES:,} fibres)")
    check_memory(scene, source)
    return scene


MONOLAYER_MAX_CONCENTRATION = 12.0
"""Largest nL^2 a random monolayer is placed at (random sequential addition slows as the
square of nL^2 beyond 6 and stops near 13.7: tfibre.monolayer)."""


def _check_monolayer(scene: Scene, source: str) -> None:
    """What a monolayer (section 7) supports: no long-range hydrodynamics (as in the paper),
    frictionless contacts, random isotropic placement (random sequential addition) up to
    MONOLAYER_MAX_CONCENTRATION."""
    if scene.physics.hydrodynamics:
        raise SceneError(f"{source}: physics.hydrodynamics = true: not available for a monolayer "
                         f"(scene.kind = \"monolayer\"; section 7.3 of the paper has none; valid: false)")
    if scene.physics.frictional:
        raise SceneError(f"{source}: physics.friction = {_show(scene.physics.friction)}: not implemented for a "
                         f"monolayer yet (valid: 0 with scene.kind = \"monolayer\")")
    if scene.fibres.configuration == "" and scene.fibres.orientation != "isotropic":
        raise SceneError(f"{source}: fibres.orientation = {_show(scene.fibres.orientation)}: a random monolayer "
                         f"is placed isotropically by random sequential addition (valid: \"isotropic\", or a "
                         f"fibres.configuration file)")
    if scene.fibres.configuration == "":
        from .monolayer import MIN_PERIOD
        for name in ("width", "height"):
            side = getattr(scene.column, name)
            if side < MIN_PERIOD:
                raise SceneError(f"{source}: column.{name} = {_show(side)}: random sequential addition places a "
                                 f"monolayer periodically on a plane at least {MIN_PERIOD:g} L on each side "
                                 f"(valid: >= {MIN_PERIOD:g} for scene.kind = \"monolayer\")")
    if scene.fibres.configuration == "" and scene.fibres.concentration > MONOLAYER_MAX_CONCENTRATION:
        raise SceneError(f"{source}: fibres.concentration = {_show(scene.fibres.concentration)}: beyond what random "
                         f"sequential addition places in reasonable time (valid: nL^2 <= "
                         f"{MONOLAYER_MAX_CONCENTRATION:g} for scene.kind = \"monolayer\")")


def _builtin_files() -> dict:
    """Built-in scene name -> resource, "default" first, then by name."""
    folder = resources.files(__package__ or "tfibre").joinpath("scenes")
    entries = {e.name[:-5]: e for e in folder.iterdir() if e.name.endswith(".toml")}
    return {name: entries[name] for name in sorted(entries, key=lambda n: (n != "default", n))}


def builtin_scenes() -> dict[str, str]:
    """Built-in scene name -> one-line description (the file's leading "# " comment)."""
    out = {}
    for name, entry in _builtin_files().items():
        first = (entry.read_text(encoding="utf-8").splitlines() or [""])[0]
        out[name] = first[2:].strip() if first.startswith("# ") else ""
    return out


def _parse_toml(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        raise SceneError(f"{source}: not valid TOML: {err}") from None


def _read_text(path: str) -> str:
    try:
        return Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SceneError(f"{path}: no such file") from None
    except (OSError, UnicodeDecodeError) as err:
        raise SceneError(f"{path}: cannot read: {err}") from None


def _parse_override(text: str) -> tuple[str, str, Any]:
    """``"section.key=value"`` -> (section, key, checked value)."""
    where = f"override {text!r}"
    form = "section.key=value, e.g. fibres.concentration=1"
    target, sep, raw = text.partition("=")
    section, dot, key = (part.strip() for part in target.partition("."))
    if not sep or not dot or not section or not key or "." in key or "\n" in raw or "\r" in raw:
        raise SceneError(f"{where}: malformed override (valid: {form})")
    if section not in SECTIONS:
        raise SceneError(f"{where}: [{section}]: unknown section (valid: {', '.join(SECTIONS)})")
    if key not in _fields(section):
        raise SceneError(f"{where}: {section}.{key}: unknown key (valid: {', '.join(_fields(section))})")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare string such as `vertical`
    return section, key, _check_value(section, key, value, where)


def _override_items(overrides) -> list:
    """(section, key, checked value) of "section.key=value" strings or a {"section.key": value} map."""
    if isinstance(overrides, Mapping):
        items = []
        for name, value in overrides.items():
            section, _, key = str(name).partition(".")
            if section not in SECTIONS:
                raise SceneError(f"override {name!r}: [{section}]: unknown section "
                                 f"(valid: {', '.join(SECTIONS)})")
            if key not in _fields(section):
                raise SceneError(f"override {name!r}: {section}.{key}: unknown key "
                                 f"(valid: {', '.join(_fields(section))})")
            items.append((section, key, _check_value(section, key, value, f"override {name!r}")))
        return items
    return [_parse_override(text) for text in ([overrides] if isinstance(overrides, str) else overrides)]


def _switch_resolved_preset(data: dict, preset: str) -> None:
    """A resolved scene (every numerics key named) changing its preset: its knobs that still have
    the old preset's values take the new preset's; the ones set otherwise stay."""
    table = data.get("numerics")
    if not isinstance(table, dict) or set(table) != set(_fields("numerics")) or preset not in PRESETS:
        return
    old = table.get("preset", "default")
    old_values = {**dataclasses.asdict(Numerics()), **PRESETS.get(old, {})}
    for key in set(PRESETS.get(old, {})) | set(PRESETS[preset]):
        if table.get(key) == old_values[key]:
            del table[key]


def load_scene(source: "str | os.PathLike | Mapping | Scene | None" = None,
               overrides: "Sequence[str] | Mapping[str, Any]" = ()) -> Scene:
    """Load a validated Scene.

    source: None (the built-in "default"), a built-in name (`tfibre scenes`), a
    TOML file path, a dict of tables ({"fibres": {"concentration": 2.0}};
    missing keys take their defaults) or a Scene. overrides: "section.key=value"
    strings (the value read as TOML, else a bare string; as `--set`) or a
    mapping {"section.key": value}. A relative ``fibres.configuration`` in a
    file is resolved against the file's folder. ``numerics.preset`` sets the
    knobs the scene does not set itself (overriding it on a resolved Scene
    moves the knobs that still have the old preset's values). Raises
    SceneError (a ValueError) naming the key, the value and the valid range.
    """
    if isinstance(source, Scene):
        source = source.to_dict()
    if isinstance(source, Mapping):
        data, label = copy.deepcopy(dict(source)), "<dict>"
        for section, key, value in _override_items(overrides):
            if (section, key) == ("numerics", "preset"):
                _switch_resolved_preset(data, value)
            table = data.setdefault(section, {})
            if isinstance(table, dict):
                table[key] = value
        return scene_from_dict(data, source=label)
    source = "default" if source is None else os.fspath(source)
    builtins = _builtin_files()
    if source in builtins:
        label = f"built-in scene {source!r}"
        data = _parse_toml(builtins[source].read_text(encoding="utf-8"), label)
    else:
        label = source
        if not os.path.exists(source):
            raise SceneError(f"{source}: no such file (valid: a TOML file or a built-in scene: "
                             f"{', '.join(builtins)})")
        data = _parse_toml(_read_text(source), label)
        fibres = data.get("fibres")
        if isinstance(fibres, dict) and isinstance(fibres.get("configuration"), str):
            conf = fibres["configuration"]
            if conf and not os.path.isabs(conf):
                fibres["configuration"] = os.path.normpath(
                    os.path.join(os.path.dirname(os.path.abspath(source)), conf))
    for section, key, value in _override_items(overrides):
        table = data.setdefault(section, {})
        if isinstance(table, dict):  # otherwise scene_from_dict reports the bad table
            table[key] = value
    return scene_from_dict(data, source=label)


def _as_float_array(value: Any, path: str, name: str) -> np.ndarray:
    array = np.asarray(value)
    if array.dtype == bool or not (np.issubdtype(array.dtype, np.integer)
                                   or np.issubdtype(array.dtype, np.floating)):
        raise SceneError(f"{path}: {name} has dtype {array.dtype} (valid: real numbers)")
    return np.array(array, dtype=np.float64)


def _toml_rows(value: Any, path: str) -> np.ndarray:
    """TOML ``fibres = [[x, y, z, px, py, pz], ...]`` -> (N, 6) array."""
    if not isinstance(value, list):
        raise SceneError(f"{path}: fibres = {_show(value)}: not a list (valid: [[x, y, z, px, py, pz], ...])")
    for i, row in enumerate(value):
        if (not isinstance(row, list) or len(row) != 6
                or any(isinstance(x, bool) or not isinstance(x, (int, float)) for x in row)):
            raise SceneError(f"{path}: fibre {i}: {_show(row)} is not 6 numbers (valid: [x, y, z, px, py, pz])")
    return np.array(value, dtype=np.float64).reshape(len(value), 6)


def load_configuration(path: str, scene: Scene) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Read an initial configuration: fibre ``centres`` (N, 3) in L, unit ``directions`` (N, 3)
    (normalized here) and the optional ``sphere_position`` (3,) in L, from a ``.npz`` (arrays
    centres, directions[, sphere_position]) or a ``.toml`` (``fibres = [[x, y, z, px, py, pz], ...]``,
    optional ``sphere_position = [x, y, z]``). Centres must lie in the column box."""
    path = os.fspath(path)
    suffix = Path(path).suffix.lower()
    if suffix == ".npz":
        valid = ("centres", "directions", "sphere_position")
        if not Path(path).is_file():
            raise SceneError(f"{path}: no such file")
        try:
            with np.load(path, allow_pickle=False) as archive:
                arrays = {name: archive[name] for name in archive.files}
        except Exception as err:  # numpy raises many kinds for a corrupt archive
            raise SceneError(f"{path}: cannot read .npz: {err}") from None
        for name in arrays:
            if name not in valid:
                raise SceneError(f"{path}: unknown array {name!r} (valid: {', '.join(valid)})")
        for name in valid[:2]:
            if name not in arrays:
                raise SceneError(f"{path}: missing array {name!r} (valid: arrays {', '.join(valid)})")
        centres = _as_float_array(arrays["centres"], path, "centres")
        directions = _as_float_array(arrays["directions"], path, "directions")
        sphere = arrays.get("sphere_position")
    elif suffix == ".toml":
        data = _parse_toml(_read_text(path), path)
        for name in data:
            if name not in ("fibres", "sphere_position"):
                raise SceneError(f"{path}: unknown key {name!r} (valid: fibres, sphere_position)")
        if "fibres" not in data:
            raise SceneError(f"{path}: missing key 'fibres' (valid: fibres = [[x, y, z, px, py, pz], ...])")
        rows = _toml_rows(data["fibres"], path)
        centres, directions = rows[:, :3], rows[:, 3:]
        sphere = data.get("sphere_position")
        if sphere is not None and (not isinstance(sphere, list) or any(
                isinstance(x, bool) or not isinstance(x, (int, float)) for x in sphere)):
            raise SceneError(f"{path}: sphere_position = {_show(sphere)}: not numbers (valid: [x, y, z])")
    else:
        raise SceneError(f"{path}: unsupported configuration file type {suffix!r} (valid: .npz, .toml)")

    for name, array in (("centres", centres), ("directions", directions)):
        if array.ndim != 2 or array.shape[1] != 3:
            raise SceneError(f"{path}: {name} has shape {array.shape} (valid: (N, 3))")
    if len(centres) != len(directions):
        raise SceneError(f"{path}: {len(centres)} centres but {len(directions)} directions (valid: equal counts)")
    if len(centres) > MAX_FIBRES:
        raise SceneError(f"{path}: {len(centres):,} fibres, too large for this machine "
                         f"(valid: at most {MAX_FIBRES:,} fibres)")
    for name, array in (("centre", centres), ("direction", directions)):
        bad = np.flatnonzero(~np.isfinite(array).all(axis=1))
        if bad.size:
            raise SceneError(f"{path}: fibre {bad[0]}: {name} {array[bad[0]].tolist()} is not finite "
                             f"(valid: finite numbers)")
    norms = np.linalg.norm(directions, axis=1)
    bad = np.flatnonzero(norms <= 1e-12)
    if bad.size:
        raise SceneError(f"{path}: fibre {bad[0]}: direction is zero (valid: norm > 1e-12)")
    c = scene.column
    box = np.array([c.width, c.depth, c.height])
    bad = np.flatnonzero(((centres < 0) | (centres > box)).any(axis=1))
    if bad.size:
        raise SceneError(f"{path}: fibre {bad[0]}: centre {centres[bad[0]].tolist()} is outside the column "
                         f"(valid: [0, {c.width:g}] x [0, {c.depth:g}] x [0, {c.height:g}])")
    if sphere is not None:
        sphere = _as_float_array(sphere, path, "sphere_position")
        if sphere.shape != (3,):
            raise SceneError(f"{path}: sphere_position has shape {sphere.shape} (valid: (3,))")
        if not np.isfinite(sphere).all():
            raise SceneError(f"{path}: sphere_position {sphere.tolist()} is not finite (valid: finite numbers)")
        from .observables import WINDOW_TOP

        window_top = c.height - WINDOW_TOP
        if not (0 <= sphere[0] <= c.width and 0 <= sphere[1] <= c.depth):
            raise SceneError(f"{path}: sphere_position {sphere.tolist()} is outside the column's cross-section "
                             f"(valid: x in [0, {c.width:g}], y in [0, {c.depth:g}])")
        if sphere[2] < window_top:
            raise SceneError(f"{path}: sphere_position {sphere.tolist()} starts inside the C_d window, "
                             f"which begins {WINDOW_TOP:g} L below the column top (valid: z >= {window_top:g})")
    check_memory(scene, path, fibre_count=len(centres),
                 fall=None if sphere is None else max(float(sphere[2]), 0.0))
    directions = directions / norms[:, None]
    if scene.monolayer:
        _check_in_plane(centres, directions, sphere, 0.5 * c.depth, path)
    _check_fibres_apart(centres, directions, INTERSECTION_DISTANCE, path)
    return (np.ascontiguousarray(centres), np.ascontiguousarray(directions), sphere)



PLANE_TOLERANCE = 1e-12         # [L] a monolayer's fibres and sphere lie this close to its plane


def _check_in_plane(centres, directions, sphere, plane_y: float, path: str) -> None:
    """SceneError for a monolayer configuration whose fibres or sphere leave the plane
    y = plane_y (column.depth / 2): centres, sphere y and direction y components within
    PLANE_TOLERANCE."""
    off = np.flatnonzero((np.abs(centres[:, 1] - plane_y) > PLANE_TOLERANCE)
                         | (np.abs(directions[:, 1]) > PLANE_TOLERANCE))
    if off.size:
        raise SceneError(f"{path}: fibre {off[0]}: centre {centres[off[0]].tolist()}, direction "
                         f"{directions[off[0]].tolist()} is not in the monolayer's plane (valid: centre y = "
                         f"column.depth / 2 = {plane_y:g} and direction y = 0 for scene.kind = \"monolayer\")")
    if sphere is not None and abs(sphere[1] - plane_y) > PLANE_TOLERANCE:
        raise SceneError(f"{path}: sphere_position {sphere.tolist()} is not in the monolayer's plane "
                         f"(valid: y = column.depth / 2 = {plane_y:g})")


INTERSECTION_DISTANCE = 1e-12   # fibres are infinitely thin lines (section 2.2): axes closer than
                                # this [L] touch or cross (a resting contact is 1e-9 L apart)


def _check_fibres_apart(centres: np.ndarray, directions: np.ndarray, diameter: float, path: str) -> None:
    """SceneError naming the first two fibres (by index) whose axes come closer than `diameter`
    [L] (INTERSECTION_DISTANCE: the lines touch or cross): unit-length segments with centres
    (N, 3) and unit directions (N, 3). Candidate pairs from a k-d tree of centres within L + diameter."""
    if len(centres) < 2:
        return
    from scipy.spatial import cKDTree

    from .contacts import HALF_LENGTH

    pairs = cKDTree(centres).query_pairs(2 * HALF_LENGTH + diameter, output_type="ndarray")
    pairs = pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if len(pairs) else pairs
    for start in range(0, len(pairs), 1_000_000):      # bounded memory for dense files
        a, b = pairs[start:start + 1_000_000, 0], pairs[start:start + 1_000_000, 1]
        distance = _segment_distances(centres[a], directions[a], centres[b], directions[b], HALF_LENGTH)
        close = np.flatnonzero(distance < diameter)
        if close.size:
            i, j = int(a[close[0]]), int(b[close[0]])
            raise SceneError(f"{path}: fibres {i} and {j} intersect (their axes are "
                             f"{distance[close[0]]:.3g} L apart: the fibres are infinitely thin lines, "
                             f"which must not touch or cross) (valid: axes more than {diameter:g} L apart)")


def _segment_distances(xa, pa, xb, pb, half: float) -> np.ndarray:
    """Distances (M,) [L] between segments x_a + s p_a and x_b + t p_b, s, t in [-half, half]
    (unit directions): the exact minimum of a convex function over the square: the lines'
    closest points where they lie in it, else the minimum along one of its four edges."""
    w = xa - xb
    c = np.einsum("ij,ij->i", pa, pb)
    d, e = np.einsum("ij,ij->i", pa, w), np.einsum("ij,ij->i", pb, w)

    def distance(s, t, rows=slice(None)):
        return np.linalg.norm(w[rows] + s[:, None] * pa[rows] - t[:, None] * pb[rows], axis=1)

    best = np.full(len(w), np.inf)
    for s_edge in (-half, half):          # s fixed on an edge: t minimizes |w + s pa - t pb|
        s = np.full(len(w), s_edge)
        best = np.minimum(best, distance(s, np.clip(e + s * c, -half, half)))
    for t_edge in (-half, half):          # t fixed: s = clip(-(d - t c))
        t = np.full(len(w), t_edge)
        best = np.minimum(best, distance(np.clip(t * c - d, -half, half), t))
    from .contacts import line_parameters

    s, t = line_parameters(xa, pa, xb, pb)      # the lines' closest points (a point of the
    ok = (np.abs(s) <= half) & (np.abs(t) <= half)   # square either way, so never too small)
    best[ok] = np.minimum(best[ok], distance(s[ok], t[ok], ok))
    return best


def _toml_value(value: Any) -> str:
    """A TOML literal for a str, bool, int or float."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    if isinstance(value, str):
        return _toml_string(value)
    raise TypeError(f"cannot write {type(value).__name__} to TOML")


_ESCAPES = {'"': '\\"', "\\": "\\\\", "\b": "\\b", "\t": "\\t", "\n": "\\n", "\f": "\\f", "\r": "\\r"}


def _toml_string(text: str) -> str:
    """A TOML basic string: quotes, backslashes and control characters escaped."""
    out = [_ESCAPES.get(ch) or (f"\\u{ord(ch):04x}" if ch < " " or ch == "\x7f" else ch) for ch in text]
    return '"' + "".join(out) + '"'
