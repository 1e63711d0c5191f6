"""Taichi kernels: data-parallel work with no policy.

Nothing here initializes Taichi at import time. `ensure_taichi()` is the one
place that calls `ti.init`, lazily, on first use; every host wrapper calls it
before launching a kernel. Kernels are module-level and typed, inputs first,
outputs last.
"""



import contextlib
import os
import sys
import threading
import warnings

os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")  # keep stdout for results
os.environ.setdefault("TI_LOG_LEVEL", "warn")

with warnings.catch_warnings():   # Taichi's own use of locale.getdefaultlocale (Python 3.11+)
    warnings.simplefilter("ignore", DeprecationWarning)
    import taichi as ti  # noqa: E402

_lock = threading.Lock()
_initialized = False


def ensure_taichi(arch: str | None = None) -> None:
    """Initialize Taichi once (CPU backend unless TFIBRE_ARCH or `arch` says otherwise)."""
    global _initialized
    if _initialized:
        return
    with _lock:
        if _initialized:
            return
        name = arch or os.environ.get("TFIBRE_ARCH", "cpu")
        verbose = os.environ.get("TFIBRE_VERBOSE", "") not in ("", "0")
        # ti.init prints a banner on stdout: to stderr with TFIBRE_VERBOSE (`tfibre --verbose`),
        # else nowhere, so that results on stdout stay clean and stderr quiet
        with contextlib.ExitStack() as stack:
            banner = sys.stderr if verbose else stack.enter_context(open(os.devnull, "w"))
            stack.enter_context(contextlib.redirect_stdout(banner))
            stack.enter_context(warnings.catch_warnings())
            warnings.simplefilter("ignore", DeprecationWarning)
            ti.init(arch=getattr(ti, name), default_fp=ti.f64, default_ip=ti.i32,
                    offline_cache=True)
        _initialized = True


f64_2d = ti.types.ndarray(dtype=ti.f64, ndim=2)
f64_1d = ti.types.ndarray(dtype=ti.f64, ndim=1)
i32_1d = ti.types.ndarray(dtype=ti.i32, ndim=1)
i32_2d = ti.types.ndarray(dtype=ti.i32, ndim=2)


@ti.kernel
def grid_neighbours(
    query_points: f64_2d,        # (Q, 3) query centres [L]
    query_radii: f64_1d,         # (Q,) search radius about each query [L]
    centres: f64_2d,             # (N, 3) current fibre centres [L]
    include: i32_1d,             # (N,) 1 where a fibre may be reported
    cell_start: i32_1d,          # (C + 1,) CSR offsets into cell_fibres
    cell_fibres: i32_1d,         # (N,) fibre indices sorted by cell
    grid_origin: f64_1d,         # (3,) lower corner of cell (0, 0, 0) [L]
    grid_shape: i32_1d,          # (3,) cells per axis
    cell_size: ti.f64,           # [L]
    skin: ti.f64,                # max distance a binned fibre has moved since binning [L]
    out_pairs: i32_2d,           # (capacity, 2) (query index, fibre index)
    out_count: i32_1d,           # (1,) number of pairs found (may exceed capacity)
):
    """Report every included fibre whose current centre is within the query radius.

    Fibres are binned by their centre at binning time; a fibre has moved at most
    `skin` since then, so cells are searched over radius + skin and the
    distance test uses the current centre: the result is exact.
    """
    capacity = out_pairs.shape[0]
    for q in range(query_points.shape[0]):
        radius = query_radii[q]
        reach = radius + skin
        low = ti.Vector([0, 0, 0])
        high = ti.Vector([0, 0, 0])
        for axis in ti.static(range(3)):
            lo = ti.cast(ti.floor((query_points[q, axis] - reach - grid_origin[axis]) / cell_size), ti.i32)
            hi = ti.cast(ti.floor((query_points[q, axis] + reach - grid_origin[axis]) / cell_size), ti.i32)
            low[axis] = ti.max(0, ti.min(lo, grid_shape[axis] - 1))
            high[axis] = ti.max(0, ti.min(hi, grid_shape[axis] - 1))
        for i in range(low[0], high[0] + 1):
            for j in range(low[1], high[1] + 1):
                for k in range(low[2], high[2] + 1):
                    cell = (i * grid_shape[1] + j) * grid_shape[2] + k
                    for slot in range(cell_start[cell], cell_start[cell + 1]):
                        fibre = cell_fibres[slot]
                        if include[fibre] != 0:
                            dx = centres[fibre, 0] - query_points[q, 0]
                            dy = centres[fibre, 1] - query_points[q, 1]
                            dz = centres[fibre, 2] - query_points[q, 2]
                            if dx * dx + dy * dy + dz * dz <= radius * radius:
                                index = ti.atomic_add(out_count[0], 1)
                                if index < capacity:
                                    out_pairs[index, 0] = q
                                    out_pairs[index, 1] = fibre


# ---------------------------------------------------------------- rendering

f32_3d = ti.types.ndarray(dtype=ti.f32, ndim=3)
u8_3d = ti.types.ndarray(dtype=ti.u8, ndim=3)


@ti.kernel
def raster_segments(
    segments: f64_2d,            # (M, 4) x0, y0, x1, y1 in pixels (x right, y down; pixel
                                 # (row i, column j) has its centre at (j + 0.5, i + 0.5))
    half_width: f64_1d,          # (M,) half thickness [px]; a disk is a segment of zero length
    weight: f64_1d,              # (M,) opacity in [0, 1]
    layer: i32_1d,               # (M,) coverage layer the segment is drawn into
    coverage: f32_3d,            # (layers, H, W) coverage, accumulated by max
):
    """Anti-aliased coverage of thick segments (capsules) and disks.

    Coverage of a pixel is clamp(half_width + 1/2 - distance, 0, 1) times the
    weight, with distance from the pixel centre to the segment: full inside,
    a one-pixel linear ramp across the edge. Parallel over segments, each
    looping over the pixels of its clipped bounding box; the max is order-
    independent, so the result is deterministic.
    """
    height = coverage.shape[1]
    width = coverage.shape[2]
    for m in range(segments.shape[0]):
        x0, y0 = segments[m, 0], segments[m, 1]
        x1, y1 = segments[m, 2], segments[m, 3]
        h = half_width[m]
        reach = h + 1.0
        jlo = ti.cast(ti.floor(ti.max(ti.min(x0, x1) - reach, -1.0)), ti.i32)
        jhi = ti.cast(ti.floor(ti.min(ti.max(x0, x1) + reach, width + 1.0)), ti.i32)
        ilo = ti.cast(ti.floor(ti.max(ti.min(y0, y1) - reach, -1.0)), ti.i32)
        ihi = ti.cast(ti.floor(ti.min(ti.max(y0, y1) + reach, height + 1.0)), ti.i32)
        jlo, ilo = ti.max(jlo, 0), ti.max(ilo, 0)
        jhi, ihi = ti.min(jhi, width - 1), ti.min(ihi, height - 1)
        dx, dy = x1 - x0, y1 - y0
        length2 = dx * dx + dy * dy
        inverse = 0.0
        if length2 > 0.0:
            inverse = 1.0 / length2
        w = weight[m]
        l = layer[m]
        for i in range(ilo, ihi + 1):
            py = i + 0.5
            for j in range(jlo, jhi + 1):
                px = j + 0.5
                t = ti.min(ti.max(((px - x0) * dx + (py - y0) * dy) * inverse, 0.0), 1.0)
                ex = px - (x0 + t * dx)
                ey = py - (y0 + t * dy)
                c = ti.min(ti.max(h + 0.5 - ti.sqrt(ex * ex + ey * ey), 0.0), 1.0) * w
                if c > 0.0:
                    ti.atomic_max(coverage[l, i, j], ti.cast(c, ti.f32))


@ti.kernel
def composite_layers(
    coverage: f32_3d,            # (layers, H, W) coverage in [0, 1], back to front
    colours: f64_2d,             # (layers, 3) RGB in [0, 1]
    background: f64_1d,          # (3,) RGB in [0, 1]
    image: u8_3d,                # (H, W, 3) output
):
    """Blend the layers over the background in order ("over"), round to 8 bits."""
    for i, j in ti.ndrange(coverage.shape[1], coverage.shape[2]):
        for channel in ti.static(range(3)):
            value = background[channel]
            for l in range(coverage.shape[0]):
                a = ti.cast(coverage[l, i, j], ti.f64)
                value = value * (1.0 - a) + colours[l, channel] * a
            image[i, j, channel] = ti.cast(ti.floor(ti.min(ti.max(value, 0.0), 1.0) * 255.0 + 0.5),
                                           ti.u8)
