"""Broad phase: which body pairs can touch within a step (every candidate pair, one place).

Fibre centres are binned in a uniform grid (cell 1 L), rebinned only when a
fibre has moved further than the skin (0.5 L) since binning; a Taichi kernel
(kernels.grid_neighbours) answers "every fibre within radius r of a point",
exactly, with the current centres. Candidates of one step, with frozen
velocities over a step of length h:

* sphere-fibre: centre distance <= sigma/2 + L/2 + (|U| + |v_f|) h;
* fibre-fibre (a moving, b static or moving): centre distance <= L + (|v_a| + |v_b|) h
  (two segments of length L meet only if their centres are within L).

Moving-static pairs come from grid queries about the moving fibres, and
moving-moving pairs from a k-d tree of the movers (scipy.spatial.cKDTree), so
the cost grows with the number of movers, not its square (a few movers,
m^2 <= BRUTE_FORCE_PAIRS, are paired among themselves directly).
The step's queries about the sphere and the movers reuse neighbour lists
(`NeighbourLists`, Verlet lists): each body's list holds every fibre within
its query radius plus LIST_SKIN of where it was when the list was made, and
serves while the moves since then cannot have brought another fibre within
the radius; the grid makes a list only when that fails.
The cell size, skins and lists change only the cost, never the candidates.
`brute_force_neighbours` is the NumPy reference of the grid query.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .contacts import HALF_LENGTH, lengths, take_rows
from .state import members

CELL_SIZE = 1.0   # [L]
SKIN = 0.5        # [L]
QUERY_SLACK = 1e-9         # relative widening of the moving-moving query radius before the exact test
BRUTE_FORCE_PAIRS = 8192   # grid queries of at most this many (query, fibre) pairs use the brute force
NUMPY_GRID_FIBRES = 4096   # other "auto" queries whose cells hold at most this many fibres: NumPy, not Taichi
LIST_SKIN = 0.25           # [L] the candidate queries' neighbour lists reach this much beyond the query radius
LIST_ROUNDING = 1e-9       # [L] added to the lists' reuse bound for the rounding of the distances it sums
RECENT_LIMIT = 4096        # fibres reported as moved after which the neighbour lists start again
CULL_PAIRS = 4000          # "auto" culling: the kernels where a step's fibres have more neighbours than this
CULLING = "auto"           # "auto", "kernel" or "numpy" (tests set it): who culls a step's fibre pairs


@dataclass
class Grid:
    """Uniform grid of fibre centres; exact for fibres moved less than `skin` since binning.

    cell_size and skin in L. `binned_centres` are the centres at binning time.
    """
    origin: np.ndarray
    shape: np.ndarray
    cell_size: float
    skin: float
    cell_start: np.ndarray
    cell_fibres: np.ndarray
    binned_centres: np.ndarray
    fibre_slot: np.ndarray = None    # (N,) each fibre's slot in cell_fibres

    def __post_init__(self):
        if self.fibre_slot is None:
            self.fibre_slot = np.empty(len(self.cell_fibres), np.int64)
            self.fibre_slot[self.cell_fibres] = np.arange(len(self.cell_fibres))

    @classmethod
    def build(cls, centres: np.ndarray, lower: np.ndarray, upper: np.ndarray,
              cell_size: float = 1.0, skin: float = 0.5) -> "Grid":
        lower = np.asarray(lower, np.float64)
        shape = np.maximum(np.ceil((np.asarray(upper) - lower) / cell_size).astype(np.int32), 1)
        cells = cls._cell_index(centres, lower, shape, cell_size)
        order = np.argsort(cells, kind="stable").astype(np.int32)
        counts = np.bincount(cells, minlength=int(np.prod(shape)))
        start = np.zeros(counts.size + 1, np.int32)
        np.cumsum(counts, out=start[1:])
        return cls(lower, shape, float(cell_size), float(skin), start, order, centres.copy())

    @staticmethod
    def _cell_index(centres, origin, shape, cell_size):
        ijk = np.floor((centres - origin) / cell_size).astype(np.int64)
        ijk = np.clip(ijk, 0, shape - 1)
        return ((ijk[:, 0] * shape[1] + ijk[:, 1]) * shape[2] + ijk[:, 2]).astype(np.int64)

    def stale(self, centres: np.ndarray, fibres: np.ndarray) -> bool:
        """True if any of `fibres` has moved more than the skin since binning."""
        if fibres.size == 0:
            return False
        moved = lengths(centres[fibres] - self.binned_centres[fibres])
        return bool(np.any(moved > self.skin))

    def query(self, points: np.ndarray, radii: np.ndarray, centres: np.ndarray,
              include: np.ndarray, method: str = "auto") -> np.ndarray:
        """(query, fibre) pairs with |centre - point| <= radius and include[fibre], sorted.

        method "grid": the Taichi kernel; "cells": the same cells searched in NumPy
        (`cell_neighbours`); "brute": brute_force_neighbours; "auto": the brute force where
        queries x fibres <= BRUTE_FORCE_PAIRS, else NumPy where the cells hold at most
        NUMPY_GRID_FIBRES fibres (a kernel launch costs more than either there: one query
        about a sigma = 5 L sphere, 14k fibres: 0.3 ms Taichi, 0.05 ms NumPy), else the
        Taichi kernel. All give the same pairs (the same test, |c - x|^2 <= r^2 summed
        x, y, z, on every fibre a search reaches)."""
        if method == "brute" or (method == "auto" and len(points) * len(centres) <= BRUTE_FORCE_PAIRS):
            return brute_force_neighbours(points, radii, centres, include)
        if method in ("auto", "cells"):
            points = np.asarray(points, np.float64).reshape(-1, 3)
            radii = np.asarray(radii, np.float64)
            found = self._cell_slots(points, radii, None if method == "cells" else NUMPY_GRID_FIBRES)
            if found is not None:
                query, slots = found
                return cell_neighbours(points, radii, centres, include, query, self.cell_fibres[slots])
        from . import kernels   # imported lazily: importing tfibre never loads Taichi
        kernels.ensure_taichi()
        points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
        radii = np.ascontiguousarray(radii, np.float64)
        include_i = np.ascontiguousarray(include, np.int32)
        centres = np.ascontiguousarray(centres, np.float64)
        capacity = max(256, 64 * len(points))
        while True:
            pairs = np.zeros((capacity, 2), np.int32)
            count = np.zeros(1, np.int32)
            kernels.grid_neighbours(points, radii, centres, include_i, self.cell_start,
                                    self.cell_fibres, self.origin, self.shape.astype(np.int32),
                                    self.cell_size, self.skin, pairs, count)
            found = int(count[0])
            if found <= capacity:
                break
            capacity = found
        return _sorted_pairs(pairs[:found], len(centres))


    def _cell_slots(self, points: np.ndarray, radii: np.ndarray, limit: int | None = None):
        """(query (F,), slot (F,)): every binned fibre (its slot in cell_fibres) in the cells
        that kernels.grid_neighbours searches for each query: those within radius + skin [L].
        None where they are more than `limit` (found early where the cells' mean occupancy
        says they will be more than twice that)."""
        reach = (radii + self.skin)[:, None]
        top = self.shape - 1
        low = np.clip(np.floor((points - reach - self.origin) / self.cell_size).astype(np.int64), 0, top)
        high = np.clip(np.floor((points + reach - self.origin) / self.cell_size).astype(np.int64), 0, top)
        extent = high - low + 1                                        # (Q, 3) cells per axis
        cells = np.prod(extent, axis=1)
        if limit is not None and cells.sum() * len(self.cell_fibres) > 2 * limit * (len(self.cell_start) - 1):
            return None
        query = np.repeat(np.arange(len(points)), cells)
        local = np.arange(int(cells.sum())) - np.repeat(np.cumsum(cells) - cells, cells)
        extent, low = extent[query], low[query]
        k = low[:, 2] + local % extent[:, 2]
        j = low[:, 1] + (local // extent[:, 2]) % extent[:, 1]
        i = low[:, 0] + local // (extent[:, 2] * extent[:, 1])
        cell = (i * self.shape[1] + j) * self.shape[2] + k
        start = self.cell_start[cell].astype(np.int64)
        count = self.cell_start[cell + 1] - start
        if limit is not None and count.sum() > limit:
            return None
        first = np.repeat(np.cumsum(count) - count, count)
        slots = np.arange(int(count.sum())) - first + np.repeat(start, count)
        return np.repeat(query, count), slots


def cell_neighbours(points, radii, centres, include, query, fibres):
    """Grid.query from a superset of candidates: the (query, fibre) pairs of `query`, `fibres`
    (F,) with |centre - point|^2 <= radius^2 and include[fibre], sorted; the test is
    brute_force_neighbours' (and the kernel's), so any superset gives the same pairs."""
    pairs = _near_pairs(points, radii, np.asarray(centres, np.float64), np.asarray(include), query, fibres)
    return _sorted_pairs(pairs, len(centres))


def _sorted_pairs(pairs: np.ndarray, fibre_count: int) -> np.ndarray:
    """Distinct (query, fibre) pairs sorted by query, then fibre (one integer key each: 4 times
    faster than a two-key lexsort at a few thousand pairs)."""
    return take_rows(pairs, np.argsort(pairs[:, 0].astype(np.int64) * max(fibre_count, 1) + pairs[:, 1]))


def _squared_lengths(offset: np.ndarray) -> np.ndarray:
    """|offset|^2 of (P, 3) rows, summed x, y, z: the one distance test of every query here
    (the grid kernel's, bit for bit)."""
    return offset[:, 0] * offset[:, 0] + offset[:, 1] * offset[:, 1] + offset[:, 2] * offset[:, 2]


def _near_pairs(points, radii, centres, include, query, fibres) -> np.ndarray:
    """(query, fibre) int32 pairs of the given ones with |centre - point|^2 <= radius^2 (the
    grid's test) and include[fibre], in the order given."""
    offset = take_rows(centres, fibres) - take_rows(points, query)
    squared = _squared_lengths(offset)
    radius = radii.take(query)
    near = (squared <= radius * radius) & (include.take(fibres) != 0)
    pairs = np.empty((int(np.count_nonzero(near)), 2), np.int32)
    pairs[:, 0], pairs[:, 1] = query[near], fibres[near]
    return pairs


def brute_force_neighbours(points, radii, centres, include):
    """NumPy reference for Grid.query: every included fibre within each radius, sorted."""
    q, f = np.nonzero(_within(points, radii, centres) & np.asarray(include, bool)[None, :])
    return np.column_stack([q, f]).astype(np.int32)


def _within(points, radii, centres) -> np.ndarray:
    """(Q, N) bool: |centre - point|^2 <= radius^2, summed x, y, z (the grid kernel's test)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    radii = np.asarray(radii, np.float64)
    offset = np.asarray(centres, np.float64)[None, :, :] - points[:, None, :]
    squared = offset[..., 0] * offset[..., 0] + offset[..., 1] * offset[..., 1] + offset[..., 2] * offset[..., 2]
    return squared <= (radii * radii)[:, None]


@dataclass
class StepPairs:
    """The fibre pairs of a step's candidates, kept for the crossing tests after it.

    With frozen velocities, fibres `moving` at `speeds` (m,) [U0] and the others static,
    pair_a, pair_b hold every pair (a moving) whose centres were within
    L + (|v_a| + |v_b|) horizon. After a step dt, and projections that moved centres by
    at most `displacement` in all, a pair of a mover a within r <= L + |v_a| (horizon - dt)
    - 2 displacement then was within L + |v_a| horizon at the start: it is among them."""
    moving: np.ndarray
    speeds: np.ndarray
    horizon: float
    pair_a: np.ndarray
    pair_b: np.ndarray
    dt: float | None = None            # the step taken (None: not yet)
    displacement: float = 0.0          # [L], summed over the projections since

    def covers(self, fibres: np.ndarray, radius: float) -> np.ndarray:
        """(len(fibres),) bool: the fibres whose neighbours within `radius` are all in the pairs
        (the slack doubled, plus 1e-12 L for rounding)."""
        if self.dt is None or len(self.moving) == 0:
            return np.zeros(len(fibres), bool)
        slot = np.minimum(np.searchsorted(self.moving, fibres), len(self.moving) - 1)
        slack = self.speeds[slot] * (self.horizon - self.dt)
        need = radius - 2 * HALF_LENGTH + 4.0 * self.displacement + 1e-12
        return (self.moving[slot] == fibres) & (slack >= 2.0 * need)


class NeighbourLists:
    """Neighbour lists (Verlet lists) of the bodies the steps query about: body k (fibre k,
    or the sphere as index `fibre_count`) holds every fibre whose centre was within
    radius[k] [L] of made_at[k], where the body was when its list was made.

    moved() is told of every fibre whose centre changed (a fibre it is not told of has not
    moved) and stamps it with the report's number. A fibre g within r of body k now either
    has moved since list k was made (stamp >= made_stamp[k]: among `recent`, tested
    directly) or has not, and then it was within r + |x_k - made_at[k]| of made_at[k]: in
    the list while r + |x_k - made_at[k]| <= radius[k] (with LIST_ROUNDING for rounding).
    Lists failing that, and those with less than half the skin left when one fails, are
    made again by a grid query of their radius plus `skin`. Answers equal grid.query's:
    the same test on a superset, in the same order."""

    def __init__(self, fibre_count: int, skin: float = LIST_SKIN):
        self.skin = float(skin)
        self.fibre_count = int(fibre_count)
        count = self.fibre_count + 1
        self.radius = np.full(count, -np.inf)                  # -inf: no list
        self.made_at = np.zeros((count, 3))
        self.made_stamp = np.zeros(count, np.int64)
        self.sizes = np.zeros(count, np.int64)
        self.lists = [None] * count
        self.stamp = np.full(self.fibre_count, -1, np.int64)   # the last report naming each fibre
        self.reports = 0
        self.recent = np.zeros(0, np.int64)                    # every fibre reported since the lists were cleared
        self.made = 0                                          # lists made (for the benchmark's counters)

    def moved(self, fibres: np.ndarray) -> None:
        """Fibres `fibres` may have moved since the last report."""
        if len(fibres) == 0:
            return
        fibres = np.asarray(fibres, np.int64)
        new = fibres[self.stamp[fibres] < 0]
        if new.size:
            if len(self.recent) + new.size > RECENT_LIMIT:    # start again: no list, nothing recent
                self.radius[:] = -np.inf
                self.stamp[self.recent] = -1
                self.recent = np.zeros(0, np.int64)
                new = fibres
            self.recent = np.concatenate([self.recent, new])
        self.stamp[fibres] = self.reports
        self.reports += 1

    def query(self, grid: Grid, bodies: np.ndarray, points: np.ndarray, radii: np.ndarray,
              centres: np.ndarray, include: np.ndarray) -> np.ndarray:
        """grid.query(points, radii, centres, include) for the bodies `bodies` (Q,) at `points`
        (Q, 3): (query, fibre) int32 pairs, sorted by query, then fibre."""
        bodies = np.asarray(bodies, np.int64)
        need = radii + lengths(points - self.made_at[bodies]) + LIST_ROUNDING
        left = self.radius[bodies] - need
        if np.any(left < 0.0):
            remake = left < 0.5 * self.skin
            self._make(grid, bodies[remake], points[remake], radii[remake], centres)
        made = self.made_stamp[bodies]
        fibres = np.concatenate([self.lists[k] for k in bodies.tolist()])
        query = np.repeat(np.arange(len(bodies)), self.sizes[bodies])
        unmoved = self.stamp[fibres] < made[query]             # not moved since the list was made
        pairs = _near_pairs(points, radii, centres, include, query[unmoved], fibres[unmoved])
        recent = self.recent[include[self.recent] != 0]
        recent = recent[self.stamp[recent] >= np.min(made)] if recent.size else recent
        if recent.size == 0:
            return pairs
        query = np.repeat(np.arange(len(bodies)), recent.size)     # moved since (some lists)
        fibres = np.tile(recent, len(bodies))
        later = self.stamp[fibres] >= made[query]
        extra = _near_pairs(points, radii, centres, include, query[later], fibres[later])
        if len(extra) == 0:
            return pairs
        extra = _sorted_pairs(extra, self.fibre_count)
        key = lambda found: found[:, 0].astype(np.int64) * self.fibre_count + found[:, 1]
        merged = np.empty((len(pairs) + len(extra), 2), np.int32)   # extra into pairs, in key order
        place = np.searchsorted(key(pairs), key(extra)) + np.arange(len(extra))
        listed = np.ones(len(merged), bool)
        listed[place] = False
        merged[place] = extra
        merged[listed] = pairs
        return merged

    def _make(self, grid: Grid, bodies, points, radii, centres) -> None:
        wide = radii + self.skin
        found = grid.query(points, wide, centres, np.ones(self.fibre_count, np.int32))
        ends = np.searchsorted(found[:, 0], np.arange(1, len(bodies)))
        for k, fibres in zip(bodies.tolist(), np.split(found[:, 1].astype(np.int64), ends)):
            self.lists[k] = fibres
        self.sizes[bodies] = np.diff(np.concatenate([[0], ends, [len(found)]]))
        self.radius[bodies] = wide
        self.made_at[bodies] = points
        self.made_stamp[bodies] = self.reports
        self.made += len(bodies)


@dataclass
class Candidates:
    """Pairs to test in a step: fibres the sphere can reach, and fibre pairs (a moving)."""
    sphere_fibres: np.ndarray   # (S,) fibre indices
    pair_a: np.ndarray          # (P,) fibre indices (moving)
    pair_b: np.ndarray          # (P,) fibre indices (static or moving)


CULL_CELL = 0.5     # [L] the culling kernels' grid: cells of this size,
CULL_SKIN = 0.1     # [L] rebinned when a fibre has moved this far since binning


class CullingGrid:
    """The culling kernels' own grid (kernels.side_side_may_cross, projection_may_cross):
    finer cells and a thinner skin than the broad phase's (a kernel searches radius + skin,
    so these visit a third as many fibres: at nL^3 = 120, 13 L^3 of fibres about each query
    against 45), with every fibre's current centre and direction copied in cell order
    (one cell's fibres in contiguous rows). Told of every move (BroadPhase.moved), it
    updates the copies and rebins before a kernel runs when a fibre has gone beyond the skin."""

    def __init__(self, column_size: np.ndarray):
        self.column_size = np.asarray(column_size, np.float64)
        self.grid = None
        self.centres = self.directions = None     # (N, 3) in cell order
        self.mover = None                         # (N,) int32 in cell order: -1, or a mover's row in a call
        self.told = []                            # fibres told moved since the last prepare
        self.rebins = 0

    def moved(self, fibres) -> None:
        if self.grid is not None and len(fibres):
            self.told.append(np.asarray(fibres, np.int64))

    def prepare(self, state) -> None:
        """Bring the copies up to the current state: rebin if a fibre told moved is now more
        than the skin from where it was binned, else copy the moved fibres' rows."""
        if self.grid is not None and self.told:
            fibres = np.unique(np.concatenate(self.told))
            if self.grid.stale(state.centres, fibres):
                self.grid = None
            else:
                slots = self.grid.fibre_slot[fibres]
                self.centres[slots] = state.centres[fibres]
                self.directions[slots] = state.directions[fibres]
        self.told = []
        if self.grid is None:
            centres = state.centres
            lower = np.minimum(np.full(3, -1.0), centres.min(axis=0) - 1.0)
            upper = np.maximum(self.column_size + 1.0, centres.max(axis=0) + 1.0)
            self.grid = Grid.build(centres, lower, upper, cell_size=CULL_CELL, skin=CULL_SKIN)
            order = self.grid.cell_fibres
            self.centres, self.directions = centres.take(order, axis=0), state.directions.take(order, axis=0)
            self.mover = np.full(len(centres), -1, np.int32)
            self.rebins += 1

    def ordered(self) -> tuple[np.ndarray, np.ndarray]:
        return self.centres, self.directions


class BroadPhase:
    """The grid of all fibres and the candidate search of each step."""

    def __init__(self, centres: np.ndarray, column_size: np.ndarray):
        self.column_size = np.asarray(column_size, np.float64)
        self.fibre_count = len(centres)
        self.grid = self._build(centres)
        self.rebins = 0                                   # rebinnings after fibres moved beyond the skin
        self._static = np.ones(self.fibre_count, np.int32)
        self._was_moving = np.zeros(0, np.int64)
        self._step = None                                 # the last candidates' StepPairs
        self.lists = NeighbourLists(len(centres))              # the sphere's and the movers' neighbour lists
        self._everyone = np.ones(self.fibre_count, np.int32)
        self._culling = None         # the culling kernels' CullingGrid, made on first use

    def _build(self, centres: np.ndarray) -> Grid:
        lower = np.array([-1.0, -1.0, -1.0])
        upper = self.column_size + 1.0
        if len(centres):
            lower = np.minimum(lower, centres.min(axis=0) - 1.0)
            upper = np.maximum(upper, centres.max(axis=0) + 1.0)
        return Grid.build(centres, lower, upper, cell_size=CELL_SIZE, skin=SKIN)

    def candidates(self, state, sphere_diameter: float, sphere_velocity: np.ndarray,
                   moving: np.ndarray, speeds: np.ndarray, horizon: float, fibre_pairs: bool = True) -> Candidates:
        """Candidate pairs for a step of `horizon` with the sphere at `sphere_velocity` and
        fibres `moving` (sorted) at translational `speeds` (m,); the others static.

        Sphere candidates: static ones in grid order, then moving ones; fibre pairs:
        moving-static by (moving fibre, partner), then moving-moving (a < b) likewise
        (`fibre_pairs` False: none; crossing_pairs gives those that may cross)."""
        n = self.fibre_count
        static = self._static
        static[self._was_moving] = 1
        static[moving] = 0
        self._was_moving = moving
        centre, centres = state.sphere_position, state.centres
        reach = 0.5 * sphere_diameter + HALF_LENGTH + np.linalg.norm(sphere_velocity) * horizon
        queried = moving if fibre_pairs else moving[:0]
        points = np.vstack([centre[None], centres[queried]])
        radii = np.concatenate([[reach], 2 * HALF_LENGTH + speeds[:len(queried)] * horizon])
        found = (self.lists.query(self.grid, np.concatenate([[n], queried]), points, radii, centres, static)
                 if n else np.zeros((0, 2), np.int32))

        sphere_fibres = found[found[:, 0] == 0, 1].astype(np.int64)
        if len(moving):
            distance = lengths(centres[moving] - centre)
            near = distance <= reach + speeds * horizon
            sphere_fibres = np.concatenate([sphere_fibres, moving[near]])

        pair_a = pair_b = np.zeros(0, np.int64)
        if not fibre_pairs:
            self._step = None          # no pairs kept: neighbours() queries the lists
            return Candidates(sphere_fibres, pair_a, pair_b)
        if len(moving):
            with_static = found[found[:, 0] > 0]
            pair_a = moving[with_static[:, 0] - 1]
            pair_b = with_static[:, 1].astype(np.int64)
        if len(moving) > 1:
            a, b = self._moving_pairs(centres, moving, speeds, horizon)
            pair_a, pair_b = np.concatenate([pair_a, a]), np.concatenate([pair_b, b])
        self._step = StepPairs(moving, speeds, horizon, pair_a, pair_b)
        return Candidates(sphere_fibres, pair_a, pair_b)

    def __getstate__(self):
        """Pickled (a checkpoint) without the culling grid, which is made again on use."""
        return {**self.__dict__, "_culling": None}

    def culls(self, fibres: int) -> bool:
        """True where the culling kernels take a step's fibre pairs (crossing_pairs,
        coplanar_neighbours): `fibres` fibres whose centres have more than CULL_PAIRS
        neighbours within L between them at the column's mean density (or CULLING says so).
        Either way the same pairs are tested: this changes only the cost."""
        if CULLING != "auto":
            return CULLING == "kernel"
        density = self.fibre_count / max(float(np.prod(self.column_size)), 1e-300)
        return fibres * density * (4.0 / 3.0 * np.pi) > CULL_PAIRS

    def _culling_grid(self, state) -> "CullingGrid":
        if self._culling is None:
            self._culling = CullingGrid(self.column_size)
        self._culling.prepare(state)
        return self._culling

    def _launch(self, kernel, arguments, capacity: int) -> np.ndarray:
        """A culling kernel's (P, 2) int64 pairs, the output grown until it holds them all."""
        from . import kernels   # imported lazily: importing tfibre never loads Taichi
        kernels.ensure_taichi()
        grid = self._culling.grid
        while True:
            pairs = np.zeros((capacity, 2), np.int32)
            count = np.zeros(1, np.int32)
            kernel(*arguments, grid.cell_start, grid.cell_fibres, grid.origin, grid.shape.astype(np.int32),
                   grid.cell_size, grid.skin, pairs, count)
            if int(count[0]) <= capacity:
                return pairs[:int(count[0])].astype(np.int64)
            capacity = int(count[0])

    def crossing_pairs(self, state, velocities, speeds: np.ndarray, horizon: float) -> tuple[np.ndarray, np.ndarray]:
        """(pair_a, pair_b): the fibre pairs of candidates() (in its order) that may cross in
        the step, for one Taichi kernel in place of the neighbour lists, the pairs' gathers
        and the prefilter's cubic coefficients (the cost of a dense step: nL^3 = 120, 55,000
        candidates of which 76 pass the prefilter).

        kernels.side_side_may_cross culls with every bound widened, so it keeps every pair the
        prefilter (contacts.fibre_crossing_times) keeps; of those, the ones candidates() holds
        are chosen here by its own exact tests, computed alike (moving-static: the squared
        distance against (L + |v_a| h)^2; moving-moving: the distance against
        L + (|v_a| + |v_b|) h), so the crossing search sees the same pairs in the same order,
        less some it answers inf: the same events, bit for bit."""
        from . import kernels
        moving = velocities.moving
        if len(moving) == 0:
            empty = np.zeros(0, np.int64)
            return empty, empty
        centres = np.ascontiguousarray(state.centres, np.float64)
        culling = self._culling_grid(state)
        cell_centres, cell_directions = culling.centres, culling.directions
        mover_slots = culling.grid.fibre_slot[moving]
        culling.mover[mover_slots] = np.arange(len(moving), dtype=np.int32)
        arguments = (np.ascontiguousarray(moving, np.int32), np.ascontiguousarray(velocities.fibre, np.float64),
                     np.ascontiguousarray(velocities.spin, np.float64), np.ascontiguousarray(speeds, np.float64),
                     float(np.max(speeds)), float(horizon), centres,
                     np.ascontiguousarray(state.directions, np.float64), cell_centres, cell_directions,
                     culling.mover)
        try:
            found = self._launch(kernels.side_side_may_cross, arguments, max(256, 4 * len(moving)))
        finally:
            culling.mover[mover_slots] = -1
        a, b = found[:, 0], found[:, 1]
        row_a = np.searchsorted(moving, a)
        row_b = np.minimum(np.searchsorted(moving, b), len(moving) - 1)
        static = moving[row_b] != b
        offset = take_rows(centres, b) - take_rows(centres, a)
        squared = _squared_lengths(offset)
        radius = (2 * HALF_LENGTH + speeds * horizon).take(row_a)
        near_static = static & (squared <= radius * radius)
        distance = lengths(take_rows(centres, a) - take_rows(centres, b))
        close = ~static & (distance <= 2 * HALF_LENGTH + (speeds.take(row_a) + speeds.take(row_b)) * horizon)
        order = []
        for keep in (near_static, close):          # candidates() order: static partners, then moving
            rows = np.flatnonzero(keep)
            order.append(rows[np.argsort(a[rows] * max(self.fibre_count, 1) + b[rows], kind="stable")])
        rows = np.concatenate(order)
        return a[rows], b[rows]

    def coplanar_neighbours(self, state, fibres: np.ndarray, radius: float, bound: float) -> tuple[np.ndarray, np.ndarray]:
        """(a, b): the pairs of neighbours(centres, fibres, radius) with a != b whose triple
        product |(x_a - x_b).(p_a ^ p_b)| may be at most `bound`, by one Taichi kernel
        (kernels.projection_may_cross, every bound widened) and the neighbours' own exact
        distance test; a superset of those the caller's exact test keeps (in another order)."""
        from . import kernels
        fibres = np.asarray(fibres, np.int64)
        centres = np.ascontiguousarray(state.centres, np.float64)
        arguments = (np.ascontiguousarray(fibres, np.int32), float(bound), float(radius), centres,
                     np.ascontiguousarray(state.directions, np.float64), *self._culling_grid(state).ordered())
        found = self._launch(kernels.projection_may_cross, arguments, max(256, 4 * len(fibres)))
        a, b = found[:, 0], found[:, 1]
        offset = take_rows(centres, b) - take_rows(centres, a)
        squared = _squared_lengths(offset)
        near = squared <= radius * radius
        return a[near], b[near]

    def near_sphere(self, centres: np.ndarray, sphere_position: np.ndarray, reach: float) -> np.ndarray:
        """The fibres (sorted, int64) whose centres are within `reach` [L] of the sphere's centre."""
        if self.fibre_count == 0:
            return np.zeros(0, np.int64)
        found = self.lists.query(self.grid, np.array([self.fibre_count]), np.asarray(sphere_position)[None],
                                 np.array([reach]), centres, self._everyone)
        return found[:, 1].astype(np.int64)

    def step_taken(self, dt: float) -> None:
        """The step of the last candidates was taken, `dt` [L/U0] of their horizon."""
        if self._step is not None:
            self._step.dt, self._step.displacement = float(dt), 0.0

    def projected(self, distance: float) -> None:
        """A projection after that step moved fibre centres by at most `distance` [L]."""
        if self._step is not None:
            self._step.displacement += float(distance)

    def neighbours(self, centres: np.ndarray, fibres: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
        """(a, b): every fibre b whose centre is within `radius` [L] of a fibre a of `fibres`
        (b = a included), the pairs of grid.query(centres[fibres], radius) in another order.

        After a step, a mover f whose step left it slack for the radius (StepPairs.covers)
        has every such neighbour among the step's candidate pairs of f: those are kept by
        the grid's own test; the other fibres query the grid."""
        fibres = np.asarray(fibres, np.int64)
        record = self._step
        reused = record.covers(fibres, radius) if record is not None else np.zeros(len(fibres), bool)
        a, b = [], []
        if np.any(reused):
            chosen = fibres[reused]
            from_a, from_b = members(record.pair_a, chosen), members(record.pair_b, chosen)
            one = np.concatenate([chosen, record.pair_a[from_a], record.pair_b[from_b]])
            other = np.concatenate([chosen, record.pair_b[from_a], record.pair_a[from_b]])
            offset = take_rows(centres, other) - take_rows(centres, one)
            squared = _squared_lengths(offset)
            near = squared <= radius * radius
            a.append(one[near])
            b.append(other[near])
        if not np.all(reused):
            rest = fibres[~reused]
            found = self.lists.query(self.grid, rest, take_rows(centres, rest), np.full(len(rest), radius),
                                     centres, self._everyone)
            a.append(rest[found[:, 0]])
            b.append(found[:, 1].astype(np.int64))
        return np.concatenate(a), np.concatenate(b)

    def _moving_pairs(self, centres, moving, speeds, horizon):
        """Moving pairs a < b with |x_a - x_b| <= L + (|v_a| + |v_b|) h, ordered by (a, b).

        Each mover queries L + 2 |v| h (slightly widened): of a pair within
        L + (|v_a| + |v_b|) h, the faster fibre's query finds the other (many movers:
        every pair within the largest such radius, a superset); the exact test then
        keeps the pairs within the bound, each once."""
        m = len(moving)
        radii = (2 * HALF_LENGTH + 2 * speeds * horizon) * (1 + QUERY_SLACK) + QUERY_SLACK
        if m * m <= BRUTE_FORCE_PAIRS:                 # few movers: among themselves directly
            within = _within(centres[moving], radii, centres[moving])
            # a pair either query found, each once, in (a, b) order: the sorted distinct
            # keys that the k-d tree's branch forms
            first, second = np.nonzero(np.triu(within | within.T, 1))
        else:    # many: a k-d tree of the movers, every pair within the largest radius (sigma = 10 L,
            # 220 movers: 0.2 ms, against 0.9 ms for grid queries about each mover)
            from scipy.spatial import cKDTree
            found = cKDTree(centres[moving]).query_pairs(float(np.max(radii)), output_type="ndarray")
            one, other = found[:, 0].astype(np.int64), found[:, 1].astype(np.int64)
            keys = np.unique(np.minimum(one, other) * m + np.maximum(one, other))
            first, second = keys // m, keys % m
            later = second > first
            first, second = first[later], second[later]
        distance = lengths(centres[moving[first]] - centres[moving[second]])
        close = distance <= 2 * HALF_LENGTH + (speeds[first] + speeds[second]) * horizon
        return moving[first[close]], moving[second[close]]

    def moved(self, centres: np.ndarray, fibres: np.ndarray) -> None:
        """Fibres `fibres` may have moved (the step's advance, a projection). Every move of a
        fibre must be told here before the next query (the neighbour lists and the culling
        kernels' cell-ordered copies rely on it)."""
        self.lists.moved(fibres)
        if self._culling is not None:
            self._culling.moved(fibres)

    def refresh(self, centres: np.ndarray, moved: np.ndarray) -> None:
        """After a step that moved the fibres `moved`: rebin when one has gone further than
        the skin since binning."""
        if self.grid.stale(centres, moved):
            self.grid = self._build(centres)
            self.rebins += 1
