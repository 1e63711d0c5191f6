"""Narrow phase: fibre crossing, sphere touch and slide-off times against a sampled oracle.

The oracle is independent of tfibre.contacts: it samples the frozen-velocity motion

    x(t) = x0 + v t,      p(t) = normalize(p0 + w t),      0 <= t <= h

on a dense grid and looks for the events directly. Fibre-fibre: the first sample
interval where the triple product (xa - xb) . (pa ^ pb) changes sign while the
points where the lines meet lie on both segments (|lambda| <= 1/2). Sphere-fibre: the
first sample where the distance from the sphere centre to the segment drops to
sigma/2. Slide-off: the first sample where a closest-point parameter leaves
[-1/2, 1/2]. Spins are generated perpendicular to p0, as the engine's dp/dt is.
"""

import numpy as np
import pytest
from hypothesis import assume, event, given, settings, strategies as st

from tfibre.contacts import fibre_crossing_times, slide_off_times, sphere_touch_times

SAMPLES = 20001
HALF = 0.5


# ------------------------------------------------------------------ oracle

def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def motion(x, v, p, w, t):
    """Centres and unit directions at the sample times t (n,)."""
    return x + v * t[:, None], unit(p + w * t[:, None])


def triple_product(xa, ua, xb, ub):
    return np.einsum("ij,ij->i", xa - xb, np.cross(ua, ub))


def meeting_parameters(xa, ua, xb, ub):
    """Parameters (s, u) of the closest points xa + s ua, xb + u ub of two lines.

    Uses the crossing-lines formula s = ((xb - xa) ^ ub).(ua ^ ub) / |ua ^ ub|^2, which is
    exact for the closest points of any two non-parallel lines. Returns also |ua ^ ub|.
    """
    n = np.cross(ua, ub)
    nn = np.einsum("ij,ij->i", n, n)
    d = xb - xa
    s = np.einsum("ij,ij->i", np.cross(d, ub), n) / nn
    u = np.einsum("ij,ij->i", np.cross(d, ua), n) / nn
    return s, u, np.sqrt(nn)


def triple_samples(args, t):
    xa, va, pa, wa, xb, vb, pb, wb = args
    XA, UA = motion(xa, va, pa, wa, t)
    XB, UB = motion(xb, vb, pb, wb, t)
    return triple_product(XA, UA, XB, UB), (XA, UA, XB, UB)


def crossing_class(args, t_pair):
    """'inside', 'outside' or 'ambiguous' for a sign change bracketed by t_pair (2,)."""
    _, (XA, UA, XB, UB) = triple_samples(args, np.asarray(t_pair, float))
    s, u, cross = meeting_parameters(XA, UA, XB, UB)
    if np.any(cross < 1e-6):
        return "ambiguous"                      # near-parallel: the package's call
    reach = np.maximum(np.abs(s), np.abs(u))
    margin = 1e-9 + np.abs(reach[1] - reach[0])
    if np.all(reach < HALF - margin):
        return "inside"
    if np.all(reach > HALF + margin):
        return "outside"
    return "ambiguous"


def sign_changes(values):
    """Indices i where a sign change happens in (t_i, t_{i+1}], starting from a nonzero sign."""
    s = np.sign(values)
    return np.flatnonzero((s[:-1] != 0) & (s[1:] != s[:-1]))


def check_crossing(args, h, time, sign):
    """Assert the package's (time, sign) for one pair agrees with the sampled oracle."""
    t = np.linspace(0.0, h, SAMPLES)
    dt = t[1] - t[0]
    eps = 1e-12
    triple, _ = triple_samples(args, t)
    changes = sign_changes(triple)
    # no crossing on the fibres strictly before the reported time
    for i in changes[t[changes + 1] < time - eps]:
        assert crossing_class(args, t[i:i + 2]) != "inside", (
            f"missed crossing in [{t[i]:.9g}, {t[i + 1]:.9g}] (package: {time})")
    if not np.isfinite(time):
        assert sign == 0
        return None
    assert 0.0 < time <= h + eps
    bracket = changes[(t[changes] - eps <= time) & (time <= t[changes + 1] + eps)]
    if bracket.size:
        i = int(bracket[0])
        assert crossing_class(args, t[i:i + 2]) != "outside", (
            f"crossing at {time} lies outside the fibres")
        before = np.sign(triple[i])
    else:
        # two roots inside one coarse interval: resolve locally
        fine = np.linspace(max(time - dt, 0.0), min(time + dt, h), 2001)
        local, _ = triple_samples(args, fine)
        near = sign_changes(local)
        assert near.size, f"package reports a crossing at {time} with no sign change nearby"
        i = int(near[0])
        assert abs(fine[i] - time) <= fine[1] - fine[0] + eps
        assert crossing_class(args, fine[i:i + 2]) != "outside"
        before = np.sign(local[i])
    assert sign == before, "sign must be the triple product's sign just before the crossing"
    if changes.size and changes[0] == (bracket[0] if bracket.size else -1):
        assert sign == np.sign(triple[0]), "first crossing: sign is the sign at t = 0"
    return time


def sphere_gaps(c0, U, sigma, x, v, p, w, t):
    """Distance from the sphere centre to the segment, minus sigma/2, at times t."""
    C = c0 + U * t[:, None]
    X, P = motion(x, v, p, w, t)
    offset = C - X
    s = np.clip(np.einsum("ij,ij->i", offset, P), -HALF, HALF)
    return np.linalg.norm(offset - s[:, None] * P, axis=1) - 0.5 * sigma


def check_touch(c0, U, sigma, x, v, p, w, h, time, touched):
    t = np.linspace(0.0, h, SAMPLES)
    dt = t[1] - t[0]
    gaps = sphere_gaps(c0, U, sigma, x, v, p, w, t)
    first = np.flatnonzero(gaps <= 0.0)
    tol = 1e-9
    if np.isinf(time):
        assert not touched
        assert np.all(gaps > -tol), f"oracle touch at {t[first[0]]} but package: none"
        return
    assert 0.0 <= time <= h
    # nothing touches before the reported time, whether or not it was resolved
    assert np.all(gaps[t < time - 1e-12] > -tol), (
        f"oracle touch at {t[first[0]]} before the package's time {time} (touched={touched})")
    if touched:
        gap_then = sphere_gaps(c0, U, sigma, x, v, p, w, np.array([time]))[0]
        assert gap_then <= 1e-10, f"gap at the reported touch is {gap_then}"
        if time > 0.0:                      # else: overlapping from the start
            assert gap_then >= -tol, f"touch reported after overlap began: gap {gap_then}"
        if first.size:
            assert time <= t[first[0]] + 1e-12
            assert time >= t[first[0]] - dt - 1e-12


def slide_overshoot(args, t):
    xa, va, pa, wa, xb, vb, pb, wb = args
    XA, UA = motion(xa, va, pa, wa, t)
    XB, UB = motion(xb, vb, pb, wb, t)
    s, u, _ = meeting_parameters(XA, UA, XB, UB)
    return np.maximum(np.abs(s), np.abs(u)) - HALF


def check_slide(args, h, time):
    t = np.linspace(0.0, h, SAMPLES)
    over = slide_overshoot(args, t)
    out = np.flatnonzero(over > 0.0)
    tol = 1e-9                              # starting exactly at an end rounds either way
    if np.isinf(time):
        assert np.all(over <= tol), f"oracle: contact point leaves at {t[out[0]]}, package: never"
        return
    if time == 0.0:
        assert over[0] >= -tol, "slides off at once while on both fibres"
        return
    assert over[0] <= tol, "already past an end: the contact must slide off at once"
    assert 0.0 < time <= h
    assert np.all(over[t < time - 1e-12] <= tol), (
        f"oracle: contact point leaves at {t[out[0]]}, before the package's time {time}")
    assert slide_overshoot(args, np.array([time]))[0] >= -tol, "not at a fibre end"
    clear = np.flatnonzero(over > tol)
    # no later exit than the first clear one; where the point never clearly passes an end (it
    # rides on one within rounding, as with no relative motion), a reported exit is at that end
    assert clear.size == 0 or time <= t[clear[0]] + 1e-12, "a later exit than the first"


def rows(*vectors):
    return tuple(np.asarray(vec, float).reshape(1, 3) for vec in vectors)


# ------------------------------------------------------------------ strategies

component = st.floats(-1.0, 1.0, allow_nan=False, allow_subnormal=False)
vector = st.tuples(component, component, component).map(np.array)


@st.composite
def direction(draw):
    raw = draw(vector)
    assume(np.linalg.norm(raw) > 0.1)
    return unit(raw)


def spin_about(p, raw, scale=4.0):
    w = raw - np.dot(raw, p) * p            # dp/dt is perpendicular to p
    return w * scale / np.sqrt(3.0)


velocity_scale = 2.0 / np.sqrt(3.0)         # |v| <= 2
horizons = st.floats(0.005, 0.05)


@st.composite
def fibre_pairs(draw):
    xa, pa, pb = draw(vector), draw(direction()), draw(direction())
    if draw(st.integers(0, 2)) == 0:        # anywhere nearby
        xb = xa + draw(vector) * draw(st.sampled_from([0.2, 0.5, 1.0]))
    else:                                   # lines a small distance apart, near the fibres
        normal = np.cross(pa, pb)
        assume(np.linalg.norm(normal) > 1e-3)
        la, lb = draw(st.floats(-0.6, 0.6)), draw(st.floats(-0.6, 0.6))
        distance = draw(st.floats(1e-4, 0.04)) * draw(st.sampled_from([-1.0, 1.0]))
        xb = xa + la * pa - lb * pb + distance * unit(normal)
    va, vb = draw(vector) * velocity_scale, draw(vector) * velocity_scale
    normal = np.cross(pa, pb)
    if draw(st.booleans()) and np.linalg.norm(normal) > 1e-6:   # head towards the other line
        va = va + np.sign(np.dot(xb - xa, normal)) * draw(st.floats(0.0, 1.5)) * unit(normal)
        va = va * min(1.0, 2.0 / max(np.linalg.norm(va), 1e-300))   # keep |v| <= 2
    wa, wb = spin_about(pa, draw(vector)), spin_about(pb, draw(vector))
    return xa, va, pa, wa, xb, vb, pb, wb


@st.composite
def held_contacts(draw):
    """Two fibres whose lines meet at t = 0 at parameters within both fibres."""
    xa, pa, pb = draw(vector), draw(direction()), draw(direction())
    assume(np.linalg.norm(np.cross(pa, pb)) > 0.05)
    la = draw(st.floats(-HALF, HALF))
    lb = draw(st.floats(-HALF, HALF))
    xb = xa + la * pa - lb * pb
    va, vb = draw(vector) * velocity_scale, draw(vector) * velocity_scale
    wa, wb = spin_about(pa, draw(vector)), spin_about(pb, draw(vector))
    return xa, va, pa, wa, xb, vb, pb, wb


# ------------------------------------------------------------------ fibre crossings

@settings(max_examples=150, deadline=None)
@given(fibre_pairs(), horizons)
def test_crossing_time_and_sign_match_sampled_oracle(pair, h):
    args = rows(*pair)
    triple0 = triple_product(args[0], args[2], args[4], args[6])[0]
    assume(abs(triple0) > 1e-9)             # not already coplanar at t = 0
    time, sign = fibre_crossing_times(*args, h)
    event("crossing" if np.isfinite(time[0]) else "no crossing")
    check_crossing(args, h, time[0], sign[0])


def test_crossing_times_vectorized_batch_matches_oracle_row_by_row():
    rng = np.random.default_rng(20240611)
    count, h = 400, 0.05
    xa = rng.uniform(-1, 1, (count, 3))
    xb = xa + rng.uniform(-0.4, 0.4, (count, 3))
    pa, pb = unit(rng.normal(size=(count, 3))), unit(rng.normal(size=(count, 3)))
    va, vb = rng.uniform(-1, 1, (2, count, 3)) * velocity_scale
    wa = np.array([spin_about(p, r) for p, r in zip(pa, rng.uniform(-1, 1, (count, 3)))])
    wb = np.array([spin_about(p, r) for p, r in zip(pb, rng.uniform(-1, 1, (count, 3)))])
    time, sign = fibre_crossing_times(xa, va, pa, wa, xb, vb, pb, wb, h)
    hits = 0
    for k in range(count):
        args = tuple(arr[k:k + 1] for arr in (xa, va, pa, wa, xb, vb, pb, wb))
        hits += check_crossing(args, h, time[k], sign[k]) is not None
    assert hits > 20                        # the batch exercises real crossings


def test_crossing_prefilter_changes_no_result_bit_for_bit():
    """The prefilter answers inf at once for pairs whose triple product cannot reach zero in
    the step; over pairs from far off to within the bound of a crossing (the normal offset
    spread over the prefilter's threshold), the times and signs are those of the full search."""
    rng = np.random.default_rng(7)
    count, h = 3000, 0.05
    xa = rng.uniform(-1, 1, (count, 3))
    pa, pb = unit(rng.normal(size=(count, 3))), unit(rng.normal(size=(count, 3)))
    normal = unit(np.cross(pa, pb))
    in_plane = rng.uniform(-0.5, 0.5, (count, 1)) * pa + rng.uniform(-0.5, 0.5, (count, 1)) * pb
    xb = xa + in_plane + 10.0 ** rng.uniform(-6, 0, (count, 1)) * rng.choice([-1, 1], (count, 1)) * normal
    va, vb = rng.uniform(-1, 1, (2, count, 3)) * velocity_scale
    wa = np.array([spin_about(p, r) for p, r in zip(pa, rng.uniform(-1, 1, (count, 3)))])
    wb = np.array([spin_about(p, r) for p, r in zip(pb, rng.uniform(-1, 1, (count, 3)))])
    args = (xa, va, pa, wa, xb, vb, pb, wb, h)
    time, sign = fibre_crossing_times(*args)
    full_time, full_sign = fibre_crossing_times(*args, prefilter=False)
    assert np.array_equal(time, full_time) and np.array_equal(sign, full_sign)
    crossings = np.isfinite(time).sum()
    assert 50 < crossings < count - 500          # both kinds, and many pairs answered at once


def test_perpendicular_fibres_approaching_head_on_cross_at_gap_over_speed():
    # a along x at the origin; b along y, 0.03 above, falling at speed 1.5
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.1, -0.2, 0.03], [0, 0, -1.5], [0, 1, 0], [0, 0, 0])
    time, sign = fibre_crossing_times(*args, 0.05)
    assert time[0] == pytest.approx(0.03 / 1.5, abs=1e-14)
    assert sign[0] == -1.0                  # (xa - xb).(x ^ y) = -0.03 < 0 at t = 0
    check_crossing(args, 0.05, time[0], sign[0])


def test_crossing_reported_as_last_instant_on_the_original_side():
    args = rows([0, 0, 0], [0, 0, 0.7], [1, 0, 0], [0, 0, 0],
                [0, 0, 0.02], [0, 0, -0.8], [0, 1, 0], [0, 0, 0])
    time, sign = fibre_crossing_times(*args, 0.05)
    assert time[0] == pytest.approx(0.02 / 1.5, abs=1e-14)
    triple, _ = triple_samples(args, time)
    assert np.sign(triple[0]) in (sign[0], 0.0)


def test_lines_crossing_beyond_a_fibre_end_make_no_contact():
    # b passes through the line of a at x = 0.8, beyond a's end at x = 0.5
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.8, 0, 0.03], [0, 0, -1.5], [0, 1, 0], [0, 0, 0])
    time, sign = fibre_crossing_times(*args, 0.05)
    assert np.isinf(time[0]) and sign[0] == 0
    check_crossing(args, 0.05, time[0], sign[0])


def test_second_sign_change_inside_the_fibres_after_one_outside_is_the_contact():
    # triple(t) = 0.17 - 1.02 t + 1.36 t^2 = 1.36 (t - 1/4)(t - 1/2): at t = 1/4 the meeting
    # point lies beyond b's end (lambda_b = 0.51), at t = 1/2 on both fibres
    args = rows([0, 0.51, 0.17], [0, 0, 0], [1, 0, 0], [0, 2, 0],
                [0, 0, 0], [0, 0, 0], [0, 1, 0], [-4, 0, 2])
    time, sign = fibre_crossing_times(*args, 0.6)
    assert time[0] == pytest.approx(0.5, abs=1e-12)
    assert sign[0] == -1.0                  # the side just before the second crossing
    check_crossing(args, 0.6, time[0], sign[0])


def test_fibres_approaching_to_a_near_tangent_miss_make_no_contact():
    # triple(t) = d (1 + 16 t^2) - t/2: its minimum at t = 1/4 is +2e-9 > 0
    args = rows([0, 0.5, 0.0625 + 1e-9], [0, 0, 0], [1, 0, 0], [0, 4, 0],
                [0, 0, 0], [0, 0, 0], [0, 1, 0], [-4, 0, 1])
    time, sign = fibre_crossing_times(*args, 0.5)
    assert np.isinf(time[0]) and sign[0] == 0


def test_fibres_touching_tangentially_make_no_contact():
    # triple(t) = (1 + 16 t^2)/16 - t/2 = (t - 1/4)^2: lines touch at t = 1/4, no sign change
    args = rows([0, 0.5, 0.0625], [0, 0, 0], [1, 0, 0], [0, 4, 0],
                [0, 0, 0], [0, 0, 0], [0, 1, 0], [-4, 0, 1])
    time, _ = fibre_crossing_times(*args, 0.5)
    assert np.isinf(time[0])


def test_crossing_found_when_the_cubic_coefficient_is_tiny():
    # With vb = 0 the triple product is exactly the quadratic 0.64 (t - 1/4)(t - 1/2) and the
    # crossing at 1/4 is found; a relative velocity of 1e-18 adds a cubic term 8e-18 t^3.
    args = rows([0, 0.48, 0.08], [0, 0, 0], [1, 0, 0], [0, 2, 0],
                [0, 0, 0], [0, 0, -1e-18], [0, 1, 0], [-4, 0, 1])
    time, _ = fibre_crossing_times(*args, 0.6)
    assert time[0] == pytest.approx(0.25, abs=1e-9)


def test_crossing_times_of_nothing_is_empty():
    empty = np.zeros((0, 3))
    time, sign = fibre_crossing_times(*(empty,) * 8, 0.05)
    assert time.shape == (0,) and sign.shape == (0,)


# ------------------------------------------------------------------ sphere touches

@st.composite
def sphere_cases(draw):
    x, p = draw(vector), draw(direction())
    v, w = draw(vector) * velocity_scale, spin_about(p, draw(vector))
    sigma = draw(st.floats(0.05, 0.5))
    # sphere starting at a gap of 0 .. 0.25 from a point beside or beyond the fibre
    s = draw(st.floats(-0.7, 0.7))
    normal = draw(direction())
    gap = draw(st.floats(0.0, 0.25))
    c0 = x + s * p + (0.5 * sigma + gap) * normal
    U = draw(vector) * draw(st.sampled_from([1.0, 3.0]))
    return c0, U, sigma, x, v, p, w


@settings(max_examples=150, deadline=None)
@given(sphere_cases(), horizons)
def test_sphere_touch_time_matches_sampled_oracle(case, h):
    c0, U, sigma, x, v, p, w = case
    time, touched = sphere_touch_times(c0, U, sigma, x[None], v[None], p[None], w[None], h)
    event("touch" if touched[0] else "unresolved" if np.isfinite(time[0]) else "no touch")
    check_touch(c0, U, sigma, x, v, p, w, h, time[0], touched[0])


def test_sphere_touch_times_vectorized_batch_matches_oracle_row_by_row():
    rng = np.random.default_rng(7)
    count, h, sigma = 300, 0.05, 0.3
    c0 = np.array([0.1, -0.2, 0.3])
    U = np.array([0.5, -2.0, -1.0])
    x = c0 + rng.uniform(-0.6, 0.6, (count, 3))
    p = unit(rng.normal(size=(count, 3)))
    v = rng.uniform(-1, 1, (count, 3)) * velocity_scale
    w = np.array([spin_about(pp, r) for pp, r in zip(p, rng.uniform(-1, 1, (count, 3)))])
    time, touched = sphere_touch_times(c0, U, sigma, x, v, p, w, h)
    for k in range(count):
        check_touch(c0, U, sigma, x[k], v[k], p[k], w[k], h, time[k], touched[k])
    assert np.count_nonzero(touched) > 10


def test_sphere_falling_onto_the_side_of_a_horizontal_fibre():
    sigma = 0.2
    c0, U = np.array([0.1, 0.0, 0.13]), np.array([0.0, 0.0, -1.0])
    fibre = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0])
    time, touched = sphere_touch_times(c0, U, sigma, *fibre, 0.05)
    assert touched[0] and time[0] == pytest.approx(0.03, abs=1e-10)
    check_touch(c0, U, sigma, *(f[0] for f in fibre), 0.05, time[0], touched[0])


def test_sphere_falling_onto_the_end_of_a_vertical_fibre():
    sigma = 0.2
    fibre = rows([0, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0, 0])
    # on the axis: touches the end point when the centre is at 0.5 + 0.1
    time, touched = sphere_touch_times(np.array([0, 0, 0.62]), np.array([0, 0, -2.0]),
                                       sigma, *fibre, 0.05)
    assert touched[0] and time[0] == pytest.approx(0.01, abs=1e-10)
    # off the axis by 0.06: touches when the centre is 0.08 above the end point
    c0, U = np.array([0.06, 0, 0.61]), np.array([0, 0, -1.0])
    time, touched = sphere_touch_times(c0, U, sigma, *fibre, 0.05)
    assert touched[0] and time[0] == pytest.approx(0.03, abs=1e-10)
    check_touch(c0, U, sigma, *(f[0] for f in fibre), 0.05, time[0], touched[0])


def test_sphere_passing_a_fibre_end_never_touches():
    fibre = rows([0, 0, 0], [0, 0, 0], [0, 0, 1], [0, 0, 0])
    c0, U = np.array([0.3, 0, 0.7]), np.array([-2.0, 0, 0])
    time, touched = sphere_touch_times(c0, U, 0.2, *fibre, 0.05)
    assert np.isinf(time[0]) and not touched[0]


def test_sphere_touching_a_spinning_fibre_end():
    # fibre along x spinning about z: its end at (0.5, 0) sweeps towards +y at speed 2
    sigma = 0.1
    fibre = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 4, 0])
    c0 = np.array([0.45, 0.12, 0.0])
    time, touched = sphere_touch_times(c0, np.zeros(3), sigma, *fibre, 0.05)
    assert touched[0]
    check_touch(c0, np.zeros(3), sigma, *(f[0] for f in fibre), 0.05, time[0], touched[0])


def test_unresolved_grazing_approach_returns_a_finite_time_before_any_touch():
    # sliding parallel to the fibre at a constant gap of 1e-6: advancement moves in
    # steps of gap / speed and runs out of iterations long before the horizon
    sigma = 0.2
    c0, U = np.array([-0.3, 0.0, 0.1 + 1e-6]), np.array([1.0, 0, 0])
    fibre = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0])
    time, touched = sphere_touch_times(c0, U, sigma, *fibre, 0.05)
    assert np.isfinite(time[0]) and not touched[0]
    assert 0.0 < time[0] < 0.05
    check_touch(c0, U, sigma, *(f[0] for f in fibre), 0.05, time[0], touched[0])


def test_sphere_already_touching_reports_time_zero():
    fibre = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0])
    time, touched = sphere_touch_times(np.array([0, 0, 0.09]), np.array([0, 0, 1.0]), 0.2,
                                       *fibre, 0.05)
    assert touched[0] and time[0] == 0.0


# ------------------------------------------------------------------ slide-off

@settings(max_examples=150, deadline=None)
@given(held_contacts(), horizons)
def test_slide_off_time_matches_sampled_oracle(pair, h):
    args = rows(*pair)
    # slide_off_times samples the step 16 times: an excursion past an end shorter than h/16
    # can go unseen (the hand-built tests below pin resolved ones); this property covers
    # exits that persist.
    over = slide_overshoot(args, np.linspace(0.0, h, SAMPLES))
    out = np.flatnonzero(over > 1e-9)
    assume(not out.size or np.all(over[out[0]:] > 0.0))
    time = slide_off_times(*args, h)
    event("slides off" if np.isfinite(time[0]) else "stays on")
    check_slide(args, h, time[0])


def test_contact_sliding_off_the_end_at_a_known_time():
    # b (along z) crosses a (along x) at x = 0.45 and moves along +x at speed 1
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.45, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0])
    time = slide_off_times(*args, 0.1)
    assert time[0] == pytest.approx(0.05, abs=1e-12)
    assert slide_off_times(*args, 0.04)[0] == np.inf      # still on the fibre at the end
    check_slide(args, 0.1, time[0])


def test_a_side_contact_with_an_end_hysteresis_holds_until_its_point_is_that_far_beyond_the_end():
    # as above: the point reaches a's end at t = 0.05 and passes it at speed 1 (numerics.end_hysteresis)
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.45, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0])
    assert slide_off_times(*args, 0.1, margin=1e-6)[0] == pytest.approx(0.05 + 1e-6, abs=1e-12)
    assert slide_off_times(*args, 0.1, margin=0.0)[0] == slide_off_times(*args, 0.1)[0]
    assert slide_off_times(*args, 0.05 + 5e-7, margin=1e-6)[0] == np.inf
    held = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],        # already beyond, within the margin
                [0.5 + 5e-7, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0])
    assert slide_off_times(*held, 0.1, margin=1e-6)[0] == pytest.approx(5e-7, abs=1e-12)


def test_contact_sliding_off_the_end_of_a_tilting_fibre_at_a_known_time():
    # b centred at (0, 0, 0.3) along -z, tilting in the xz plane: p_b ~ (2t, 0, -1), so the
    # meeting point sits at lambda_b = 0.3 sqrt(1 + 4 t^2), which reaches 1/2 at t = 2/3
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0, 0, 0.3], [0, 0, 0], [0, 0, -1], [2, 0, 0])
    time = slide_off_times(*args, 1.0)
    assert time[0] == pytest.approx(2 / 3, abs=1e-12)
    check_slide(args, 1.0, time[0])


def test_contact_already_past_an_end_slides_off_now():
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.6, 0, 0], [1, 0, 0], [0, 0, 1], [0, 0, 0])
    assert slide_off_times(*args, 0.05)[0] == 0.0


def test_contact_point_leaving_and_returning_within_the_step_is_reported():
    # lambda_a(t) = 0.497 + 0.4 t - 8 t^2 leaves a's end at t = 0.00919 and is back by 0.0408
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.497, 0, 0], [0.4, 0, -2], [0, 0, 1], [-4, 0, 0])
    t_exit = (0.4 - np.sqrt(0.16 - 0.096)) / 16
    assert slide_off_times(*args, 0.02)[0] == pytest.approx(t_exit, abs=1e-12)  # sanity
    assert slide_off_times(*args, 0.05)[0] == pytest.approx(t_exit, abs=1e-12)


def test_first_of_several_exits_is_reported():
    # the same motion over a longer step: lambda_a leaves at 0.00919, returns at 0.0408, and
    # later the contact point leaves b's end (lambda_b = 2 t sqrt(1 + 16 t^2) > 1/2)
    args = rows([0, 0, 0], [0, 0, 0], [1, 0, 0], [0, 0, 0],
                [0.497, 0, 0], [0.4, 0, -2], [0, 0, 1], [-4, 0, 0])
    t_exit = (0.4 - np.sqrt(0.16 - 0.096)) / 16
    assert slide_off_times(*args, 0.45)[0] == pytest.approx(t_exit, abs=1e-12)


def test_slide_off_times_of_nothing_is_empty():
    empty = np.zeros((0, 3))
    assert slide_off_times(*(empty,) * 8, 0.05).shape == (0,)


# ------------------------------------------------------------------ exact fast paths

def _approaches(rng, count, sigma):
    """Fibres near a sphere of diameter sigma at the origin: gaps from 1e-12 to 1 L, some grazing,
    some static, some moving and spinning; the sphere falls at a random speed."""
    direction = unit(rng.standard_normal((count, 3)))
    normal = unit(np.cross(direction, rng.standard_normal((count, 3))))
    gap = 10.0 ** rng.uniform(-12, 0, count)
    centres = normal * (0.5 * sigma + gap)[:, None] + direction * rng.uniform(-0.7, 0.7, (count, 1))
    moving = rng.random(count) < 0.5
    velocities = np.where(moving[:, None], rng.normal(0.0, 0.3, (count, 3)), 0.0)
    spins = np.where(moving[:, None], np.cross(rng.normal(0.0, 0.5, (count, 3)), direction), 0.0)
    sphere_velocity = np.array([0.0, 0.0, -1.0]) * rng.uniform(0.1, 1.0) + rng.normal(0.0, 0.05, 3)
    return np.zeros(3), sphere_velocity, centres, velocities, direction, spins


@pytest.mark.parametrize("sigma", [0.1, 2.0, 10.0])
def test_sphere_touch_times_scalar_tail_is_the_vector_loop_bit_for_bit(sigma, monkeypatch):
    """The last few approaches advance in Python floats (contacts._advance_one): the same
    times and touches, bit for bit, as the NumPy loop run to the end (SCALAR_APPROACHES = 0)."""
    import tfibre.contacts as contacts
    rng = np.random.default_rng(11)
    for trial in range(60):
        count = int(rng.integers(1, 12))
        sphere, velocity, centres, v, p, w = _approaches(rng, count, sigma)
        horizon = float(rng.choice([0.025, 0.0025, 0.1]))
        iterations = int(rng.choice([3, 50, 200]))
        args = (sphere, velocity, sigma, centres, v, p, w, horizon)
        fast = contacts.sphere_touch_times(*args, touch_tolerance=1e-11, max_iterations=iterations)
        monkeypatch.setattr(contacts, "SCALAR_APPROACHES", 0)
        slow = contacts.sphere_touch_times(*args, touch_tolerance=1e-11, max_iterations=iterations)
        monkeypatch.undo()
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1]), trial


def test_crossing_bisection_in_python_floats_is_the_vector_bisection_bit_for_bit(monkeypatch):
    """A few crossing brackets are bisected in Python floats (contacts._bisect_cubic): the
    same crossing times and signs, bit for bit, as the NumPy bisection (SCALAR_BISECTIONS = 0)."""
    import tfibre.contacts as contacts
    rng = np.random.default_rng(12)
    for trial in range(200):
        count = int(rng.integers(1, 12 if trial % 4 else 80))     # a few, and past SCALAR_BISECTIONS
        xa = rng.uniform(-0.3, 0.3, (count, 3))
        xb = rng.uniform(-0.3, 0.3, (count, 3))
        pa, pb = unit(rng.standard_normal((count, 3))), unit(rng.standard_normal((count, 3)))
        va, vb = rng.normal(0, 1, (count, 3)), np.where(rng.random((count, 1)) < 0.5, 0.0, rng.normal(0, 1, (count, 3)))
        wa, wb = np.cross(rng.normal(0, 2, (count, 3)), pa), np.cross(rng.normal(0, 2, (count, 3)), pb)
        args = (xa, va, pa, wa, xb, vb, pb, wb, float(rng.choice([0.025, 0.1, 0.5])))
        fast = contacts.fibre_crossing_times(*args)
        monkeypatch.setattr(contacts, "SCALAR_BISECTIONS", 0)
        slow = contacts.fibre_crossing_times(*args)
        monkeypatch.undo()
        assert np.array_equal(fast[0], slow[0]) and np.array_equal(fast[1], slow[1]), trial
    low, high = np.array([0.0, 0.0, 0.1]), np.array([1.0, 0.5, 0.3])
    coeff = np.array([[-1.0, 2.0, 0.0, 0.0], [0.3, -1.0, 0.0, 1e-3], [np.nan, 1.0, 0.0, 0.0]])
    expected = contacts._bisect(lambda t: ((coeff[:, 3] * t + coeff[:, 2]) * t + coeff[:, 1]) * t + coeff[:, 0],
                                low, high)[0]
    assert np.array_equal(contacts._bisect_cubic(coeff, low, high), expected, equal_nan=True)


def test_slide_off_bisection_in_python_floats_is_the_vector_bisection_bit_for_bit(monkeypatch):
    """A few slide-off brackets are bisected in Python floats (contacts._side_overshoot_one,
    _bisect_one): the same exit times, bit for bit, as the NumPy bisection (SCALAR_EXITS = 0),
    for contacts near the ends, turning fibres and nearly parallel ones."""
    import tfibre.contacts as contacts
    rng = np.random.default_rng(23)
    exits = 0
    for trial in range(300):
        count = int(rng.integers(1, 6 if trial % 5 else 20))    # a few, and past SCALAR_EXITS
        pa = unit(rng.standard_normal((count, 3)))
        pb = unit(pa + rng.choice([1e-6, 1e-3, 1.0], (count, 1)) * rng.standard_normal((count, 3)))
        la, lb = rng.uniform(-0.5, 0.5, (2, count))
        xa = rng.uniform(-1, 1, (count, 3))
        xb = xa + la[:, None] * pa - lb[:, None] * pb
        va, vb = rng.normal(0, 1, (count, 3)), np.where(rng.random((count, 1)) < 0.5, 0.0, rng.normal(0, 1, (count, 3)))
        wa, wb = np.cross(rng.normal(0, 3, (count, 3)), pa), np.cross(rng.normal(0, 3, (count, 3)), pb)
        args = (xa, va, pa, wa, xb, vb, pb, wb, float(rng.choice([0.025, 0.1, 0.5])))
        fast = slide_off_times(*args)
        monkeypatch.setattr(contacts, "SCALAR_EXITS", 0)
        slow = slide_off_times(*args)
        monkeypatch.undo()
        assert np.array_equal(fast, slow), trial
        exits += int(np.count_nonzero(np.isfinite(fast) & (fast > 0.0)))
    assert exits > 100          # many brackets were bisected


def _bisect_every_halving(function, low, high, iterations=64):
    """The bisection without the early stop: all `iterations` halvings (the oracle)."""
    f_low = function(low)
    for _ in range(iterations):
        middle = 0.5 * (low + high)
        f_mid = function(middle)
        same = np.sign(f_mid) == np.sign(f_low)
        low, f_low, high = np.where(same, middle, low), np.where(same, f_mid, f_low), np.where(same, high, middle)
    return low, high


def test_bisections_stopping_once_the_bracket_stays_equal_every_halving_done():
    """contacts._bisect and _bisect_cubic stop once no bracket changes (each later halving
    would repeat the last): the same brackets, bit for bit, as all BISECTIONS halvings, for
    sign changes, brackets without one, zero-width brackets, zeros and NaN at the ends."""
    import tfibre.contacts as contacts
    rng = np.random.default_rng(31)
    for trial in range(300):
        count = int(rng.integers(1, 70))
        coeff = rng.normal(size=(count, 4)) * np.exp(rng.normal(0.0, 3.0, (count, 4)))
        coeff[rng.random(count) < 0.1, 0] = 0.0                 # a root at the low end
        coeff[rng.random(count) < 0.05] = np.nan
        low = rng.uniform(0.0, 0.02, count) * (rng.random(count) < 0.7)
        high = low + rng.uniform(0.0, 0.05, count) * (rng.random(count) < 0.95)   # some zero-width
        cubic = lambda t: ((coeff[:, 3] * t + coeff[:, 2]) * t + coeff[:, 1]) * t + coeff[:, 0]
        expected = _bisect_every_halving(cubic, low, high)
        got = contacts._bisect(cubic, low, high)
        assert all(np.array_equal(g, e, equal_nan=True) for g, e in zip(got, expected)), trial
        assert np.array_equal(contacts._bisect_cubic(coeff, low, high), expected[0], equal_nan=True), trial


def test_curvature_advancement_in_3d_never_steps_over_a_touch():
    """The second-order gap bound (numerics.touch_curvature) on general 3-D approaches: sphere
    and fibre moving and the fibre turning in any direction, the gap starting tiny (grazing or
    just separated), a few linear iterations first; never beyond the first touch found by fine
    sampling."""
    import tfibre.contacts as geo

    rng = np.random.default_rng(17)
    horizon = 0.05
    for trial in range(60):
        radius = float(rng.choice([0.25, 2.0, 5.0]))
        direction = unit(rng.standard_normal(3))
        normal = unit(np.cross(direction, rng.standard_normal(3)))
        sphere = np.zeros(3)
        centre = sphere - normal * (radius + 10.0 ** rng.uniform(-10, -3)) - direction * rng.uniform(-0.45, 0.45)
        velocity = rng.normal(size=3)
        fibre_velocity = rng.normal(size=3) * 0.3
        spin = np.cross(rng.normal(size=3), direction)
        args = (sphere, velocity, 2 * radius, centre[None], fibre_velocity[None], direction[None], spin[None], horizon)
        t = np.linspace(0.0, horizon, 50_001)
        gap = geo.sphere_fibre_geometry(sphere + velocity * t[:, None], 2 * radius,
                                        centre + fibre_velocity * t[:, None], unit(direction + spin * t[:, None]))[0]
        closes = np.flatnonzero(gap <= 0.0)
        truth = t[closes[0]] if closes.size else np.inf
        got, _ = geo.sphere_touch_times(*args, touch_tolerance=1e-11, max_iterations=5, curvature=True)
        assert got[0] <= truth + horizon / 50_000, trial
