"""Long-range hydrodynamic integrals (paper sections 2.3-2.4): NumPy reference.

Units: lengths in fibre lengths (L = 1 unless ``length`` is given), forces
divided by the viscosity, so a velocity per unit force has units 1/L.

Building blocks, all vectorized over M field points or fibre pairs, float64:

* ``line_moments``: I[m][k] = int_{-h}^{h} s^k |y - s p|^-m ds, m = 1, 3, 5,
  k = 0..3, in closed form near the segment and by a Gegenbauer series far
  from it (both stable, relative error ~1e-13, see the function).
* ``oseen_line``: int (1, s) J(y - s p) ds, the inner integrals of (2.15) and
  (2.17); ``oseen_line_laplacian``: int (1, s) nabla^2 J(y - s p) ds.
* ``sphere_disturbance`` (2.5), ``sphere_line`` and ``sphere_fibre_tensors``
  (K and L of 2.13); ``faxen_line`` for (2.16), (2.18). H = (1 + a^2/6 nabla^2) J
  exactly, so the Faxen operator of (2.1) applied to J is H with a = sigma/2,
  and sphere-fibre reciprocity holds by construction.
* ``pair_velocity`` / ``pair_mobility``: fibre-fibre blocks of (2.15), (2.17),
  inner integral in closed form, outer by Simpson's rule (the paper's,
  outer="simpson") or, for near pairs, by ``graded_rule`` (outer="graded",
  or "auto" below a switch gap): Gauss panels graded towards the contact.

The Oseen tensor and its Laplacian (nabla acting on the field point y):

    J(y)         = (I/r + y y/r^3) / (8 pi),                 r = |y|
    nabla^2 J(y) = (2 I/r^3 - 6 y y/r^5) / (8 pi)           (r != 0)

since nabla^2(1/r) = 0, nabla^2(y_i y_j) = 2 delta_ij, grad(y_i y_j) = e_i y_j
+ e_j y_i, grad r^-3 = -3 y r^-5 and nabla^2 r^-3 = 6 r^-5:
nabla^2(y_i y_j r^-3) = 2 delta_ij r^-3 - 12 y_i y_j r^-5 + 6 y_i y_j r^-5.
(Tested by finite differences in tests/test_hydro.py.)

Line integrals. For a segment through the origin with unit direction p and
field point y, write t = y.p, n = y - t p (|n|^2 = q = |y ^ p|^2) and
u = s - t, so that y - s p = n - u p and |y - s p|^2 = u^2 + q. Then

    int s^k (y - s p)(y - s p) / r^m ds
        = n n X[m][k][0] - (n p + p n) X[m][k][1] + p p X[m][k][2],
    X[m][k][j] = int s^k u^j r^-m ds   ("mixed moments"),

which keeps every term of the order of the result also when the field point
is 1e-6 from the segment (the expansion in y y, y p, p p instead loses up to
|y.p|^2/q digits there).

The printed equations, derived again (L the fibre length):
* (2.7) should read x'_a + s p'_a - u = log(2r)/(4 pi) (I + p p).f (s times
  the rotation rate p', not s p).
* (2.11) lacks the weight s: dotting (2.7) with s p and integrating (the
  x' and p' terms vanish since int s ds = 0 and p.p' = 0) gives
  S = -(2 pi / log 2r) int s p.u ds.
* (2.10) with (2.8): the contact force N at lambda_a on fibre a gives
  T_a ^ p_a = lambda_a (I - p_a p_a).N, so f_a(s) = (1 + 12 s lambda_a/L^2) N/L
  for a normal force (N perpendicular to p_a), the factor in (2.15)-(2.16);
  a frictional force keeps the projector.
* (2.15) (2.15b is garbled, 2.15a lost its second term): with N on a and -N
  on b,
    M_alpha = 1/L^2 int ds_alpha [ int ds_a (1 + 12 s_a lambda_a/L^2) J(x_alpha + s_alpha p_alpha - x_a - s_a p_a)
                                 - int ds_b (1 + 12 s_b lambda_b/L^2) J(x_alpha + s_alpha p_alpha - x_b - s_b p_b) ]
    Q_alpha = 12/L^4 (I - p_alpha p_alpha) . int ds_alpha s_alpha [ the same bracket ],
  i.e. pair_velocity(alpha <- a; F = N, T = p_a ^ lambda_a N) minus the same
  for b with lambda_b. (2.14): the second Q is Q_b; M_a = log(2r)/(4 pi L) I
  equals (2.2)'s (I + p p) only on normal forces.
* (2.17) p_beta . J is J . p_beta (J symmetric); (2.5), (2.13), (2.16),
  (2.18) check out, and (2.5) is exactly (1 + a^2/6 nabla^2) J.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Sequence

import numpy as np
import scipy.linalg

from .solver import LCPError, blas_threads

__all__ = [
    "M_ORDERS",
    "line_moments",
    "oseen",
    "oseen_laplacian",
    "oseen_line",
    "oseen_line_laplacian",
    "sphere_disturbance",
    "sphere_line",
    "faxen_line",
    "sphere_fibre_tensors",
    "simpson_rule",
    "segment_closest_points",
    "graded_rule",
    "OUTER_RULES",
    "GRADED_GAP",
    "pair_velocity",
    "pair_mobility",
    "oseen_gradient",
    "oseen_second_gradient",
    "point_multipole_mobility",
]

M_ORDERS = (1, 3, 5)
"""Powers m of 1/r for which ``line_moments`` returns I[m][k] (index 0, 1, 2)."""

FAR_RATIO = 4.0
"""A field point with |y| >= FAR_RATIO * half uses the series (ratio h/|y| <= 1/4);
nearer ones the closed form, whose binomial sums then lose at most ~4^3 in
relative accuracy (measured worst 6e-13 at |y| = 2)."""

SERIES_TERMS = 40
"""Gegenbauer terms n = 0..SERIES_TERMS; at h/|y| = 1/4 the first neglected is
below C(45, 4) 4^-41 ~ 3e-20 of the leading one."""

PAPER_INTERVALS = (10, 6)
"""Simpson intervals (near, far) of section 2.4: 10 when fibre centres are at
most one fibre length apart, 6 when further."""

_BINOMIAL = np.array([[math.comb(k, i) for i in range(4)] for k in range(4)], dtype=np.float64)


def _as_points(y: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    y = np.asarray(y, dtype=np.float64)
    p = np.asarray(p, dtype=np.float64)
    y, p = np.broadcast_arrays(np.atleast_2d(y), np.atleast_2d(p))
    return y.reshape(-1, 3), p.reshape(-1, 3)


def _near_u_moments(a: np.ndarray, b: np.ndarray, q: np.ndarray, straddle: np.ndarray) -> np.ndarray:
    """G[m][j] = int_a^b u^j (u^2 + q)^(-m/2) du, m = 1, 3, 5, j = 0..3 [L^(1+j-m)].

    Either a < 0 <= b ("straddle": the foot of the perpendicular is on the
    segment) or 0 <= a < b (the field point is beyond an end, folded so that
    u >= 0). Antiderivatives, with r = (u^2 + q)^(1/2), c = u/r (u = q^(1/2)
    tan(phi), c = sin(phi), u^j r^-m du = q^((j+1-m)/2) sin^j cos^(m-2-j) dphi):

        m=1: asinh(u/q^1/2), r, (u r - q asinh)/2, r^3/3 - q r
        m=3: c/q, -1/r, asinh - c, r + q/r
        m=5: (3c - c^3)/(3 q^2), -1/(3 r^3), c^3/(3q), -1/r + q/(3 r^3)

    Every difference is rewritten without cancellation, using d = b - a,
    sigma = a + b exact from the inputs:
        rb - ra = d sigma / (ra + rb)
        ra rb - q = (a^2 b^2 + q (a^2 + b^2)) / (ra rb + q)
        cb - ca = q P,  P = d sigma / (ra rb (b ra + a rb))      (same sign)
        1 - c = q Q,    Q = 1 / (r (r + u))                        (u >= 0)
    so that the 1/q and 1/q^2 of the m = 3, 5 antiderivatives cancel
    analytically when the point is beyond an end (finite as q -> 0). In the
    straddle case the two ends contribute with the same sign (c is odd), and
    the 1/q, 1/q^2 are the genuine near-segment singularity.
    """
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        ra = np.sqrt(a * a + q)
        rb = np.sqrt(b * b + q)
        d = b - a
        sigma = a + b
        dr = d * sigma / (ra + rb)                               # rb - ra
        rr = (a * a * b * b + q * (a * a + b * b)) / (ra * rb + q)   # ra rb - q
        root_q = np.sqrt(q)
        ca = a / ra
        cb = b / rb

        # m = 1, j = 0: asinh(b/q^1/2) - asinh(a/q^1/2)
        g10_straddle = np.arcsinh(b / root_q) + np.arcsinh(-a / root_q)
        g10_same = np.log1p(d * (1.0 + sigma / (ra + rb)) / (a + ra))
        g10 = np.where(straddle, g10_straddle, g10_same)

        # P = (cb - ca) / q
        p_straddle = (cb - ca) / q
        p_same = d * sigma / (ra * rb * (b * ra + a * rb))
        big_p = np.where(straddle, p_straddle, p_same)

        # m = 5, j = 0: (g(cb) - g(ca)) / (3 q^2), g(c) = c (3 - c^2)
        g50_straddle = (cb * (3.0 - cb * cb) - ca * (3.0 - ca * ca)) / (3.0 * q * q)
        qa = 1.0 / (ra * (ra + a))
        qb = 1.0 / (rb * (rb + b))
        # with e = 1 - c = q Q: g(cb) - g(ca) = (cb - ca)(3 (ea + eb) - (ea^2 + ea eb + eb^2))
        g50_same = big_p * (3.0 * (qa + qb) - q * (qa * qa + qa * qb + qb * qb)) / 3.0
        g50 = np.where(straddle, g50_straddle, g50_same)

        ra3rb3 = (ra * rb) ** 3
        g = np.empty((3, 4) + a.shape)
        g[0, 0] = g10
        g[0, 1] = dr
        g[0, 2] = 0.5 * (b * rb - a * ra) - 0.5 * q * g10
        g[0, 3] = dr * (a * a + b * b + rr) / 3.0
        g[1, 0] = big_p
        g[1, 1] = dr / (ra * rb)
        g[1, 2] = g10 - q * big_p
        g[1, 3] = dr * rr / (ra * rb)
        g[2, 0] = g50
        g[2, 1] = dr * (ra * ra + ra * rb + rb * rb) / (3.0 * ra3rb3)
        g[2, 2] = big_p * (ca * ca + ca * cb + cb * cb) / 3.0
        g[2, 3] = dr * (a * a * b * b + (2.0 / 3.0) * q * (a * a + b * b) - q * rr / 3.0) / ra3rb3
    return g


def _near_mixed_moments(t: np.ndarray, q: np.ndarray, half: float) -> np.ndarray:
    """X[m][k][j] = int_{-h}^{h} s^k (s - t)^j r^-m ds for k + j <= 3, closed form.

    Folding: with sign = sign(t) and s -> sign s, X(t) = sign^(k+j) X(|t|).
    For tau = |t| <= h the u = s - tau interval [-h - tau, h - tau] straddles
    0; for tau > h, v = tau - s in [tau - h, tau + h] > 0 (eps = -1). With
    s = tau + eps w and u = eps w: X = sum_i C(k,i) tau^(k-i) eps^(i+j) G[i+j].
    The binomial sum loses at most ~ (tau/h)^3 <= 4^3 in relative accuracy
    for the near points that use it (|y| < FAR_RATIO h = 4 h).
    """
    sign = np.where(t < 0.0, -1.0, 1.0)
    tau = np.abs(t)
    straddle = tau <= half
    eps = np.where(straddle, 1.0, -1.0)
    a = np.where(straddle, -half - tau, tau - half)
    b = np.where(straddle, half - tau, tau + half)
    g = _near_u_moments(a, b, q, straddle)
    x = np.full((3, 4, 4) + t.shape, np.nan)
    tau_pow = [np.ones_like(tau), tau, tau * tau, tau * tau * tau]
    eps_pow = [np.ones_like(eps), eps, np.ones_like(eps), eps]
    sign_pow = [np.ones_like(sign), sign, np.ones_like(sign), sign]
    with np.errstate(invalid="ignore", over="ignore"):
        for k in range(4):
            for j in range(4 - k):
                acc = np.zeros((3,) + t.shape)
                for i in range(k + 1):
                    acc = acc + _BINOMIAL[k, i] * tau_pow[k - i] * eps_pow[(i + j) % 4] * g[:, i + j]
                x[:, k, j] = sign_pow[(k + j) % 4] * acc
    return x


def _far_moments(x_cos: np.ndarray, radius: np.ndarray, half: float) -> np.ndarray:
    """I[m][k] by the Gegenbauer expansion, for |y| >= FAR_RATIO h.

    |y - s p|^-m = R^-m (1 - 2 x z + z^2)^(-m/2) = R^-m sum_n C_n^(m/2)(x) z^n
    with R = |y|, x = y.p/R, z = s/R. Term by term, with int s^j ds = 2 h^(j+1)/(j+1)
    for even j and 0 for odd j:

        I[m][k] = 2 h^(k+1) R^-m sum_{n: k+n even} C_n^(m/2)(x) (h/R)^n / (k+n+1).

    C_0 = 1, C_1 = 2 lambda x, n C_n = 2 x (n + lambda - 1) C_(n-1) - (n + 2 lambda - 2) C_(n-2).
    |C_n^lambda(x)| <= C(n + 2 lambda - 1, n), so at h/R <= 1/4 the terms fall
    by ~4 per order; no cancellation between the terms, unlike the closed form
    whose binomial sums lose (R/h)^k digits far away.
    """
    z = half / radius
    out = np.zeros((3, 4) + x_cos.shape)
    lam = np.array([0.5, 1.5, 2.5])[:, None]
    c_prev = np.zeros((3,) + x_cos.shape)
    c_curr = np.ones((3,) + x_cos.shape)
    z_pow = np.ones_like(x_cos)
    for n in range(SERIES_TERMS + 1):
        if n == 1:
            c_prev, c_curr = c_curr, 2.0 * lam * x_cos
        elif n > 1:
            c_next = (2.0 * x_cos * (n + lam - 1.0) * c_curr - (n + 2.0 * lam - 2.0) * c_prev) / n
            c_prev, c_curr = c_curr, c_next
        for k in range(n % 2, 4, 2):
            out[:, k] += c_curr * z_pow / (k + n + 1)
        z_pow = z_pow * z
    m = np.array(M_ORDERS, dtype=np.float64)[:, None]
    for k in range(4):
        out[:, k] *= 2.0 * half ** (k + 1) * radius ** (-m)
    return out


def _mixed_moments(y: np.ndarray, p: np.ndarray, half: float, singular: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(X, t, n): X[m][k][j] = int s^k (s - t)^j |y - s p|^-m ds (k + j <= 3), t = y.p, n = y - t p."""
    if singular not in ("raise", "inf"):
        raise ValueError(f"singular must be 'raise' or 'inf', not {singular!r}")
    t = np.einsum("ij,ij->i", y, p)
    n = y - t[:, None] * p
    q = np.einsum("ij,ij->i", *(np.cross(y, p),) * 2)      # |y ^ p|^2, accurate when nearly parallel
    radius = np.sqrt(np.einsum("ij,ij->i", y, y))
    x = np.full((3, 4, 4, len(t)), np.nan)
    far = radius >= FAR_RATIO * half
    if np.any(far):
        moments = _far_moments(t[far] / radius[far], radius[far], half)
        tf = t[far]
        for k in range(4):
            for j in range(4 - k):
                # int s^k (s - t)^j r^-m = sum_i C(j,i) (-t)^(j-i) I[m][k+i]; at |y| >= 4 h
                # each term is of the order of the tensors built from them (see module doc)
                acc = np.zeros_like(moments[:, 0])
                for i in range(j + 1):
                    acc = acc + _BINOMIAL[j, i] * (-tf) ** (j - i) * moments[:, k + i]
                x[:, k, j][:, far] = acc
    near = ~far
    if np.any(near):
        x[:, :, :, near] = _near_mixed_moments(t[near], q[near], half)
        on_segment = near & (q == 0.0) & (np.abs(t) <= half)
        if np.any(on_segment):
            if singular == "raise":
                raise ValueError(
                    f"{int(on_segment.sum())} field point(s) lie on the segment itself "
                    "(|y ^ p| = 0 and |y.p| <= half): the line integrals diverge")
            x[:, :, :, on_segment] = np.inf
    return x, t, n


def line_moments(y: np.ndarray, p: np.ndarray, half: float, singular: str = "raise") -> np.ndarray:
    """Line moments I[m][k] = int_{-half}^{half} s^k |y - s p|^-m ds [L^(1+k-m)].

    y: (M, 3) field points relative to the segment centre [L]; p: (M, 3) or
    (3,) unit directions; half: half-length h of the segment [L].
    Returns an array of shape (3, 4, M): index [i, k] is m = M_ORDERS[i] = 1,
    3, 5 and k = 0..3, so ``I1, I3, I5 = line_moments(y, p, h)``.

    Method. With t = y.p, q = |y|^2 - t^2 = |y ^ p|^2 (the squared distance
    from the line, computed from the cross product so that nearly parallel y
    and p keep their relative accuracy) and u = s - t, |y - s p|^2 = u^2 + q:
    * |y| < 4 h (FAR_RATIO): closed form of the u-moments int u^j (u^2 + q)^(-m/2) du
      (see ``_near_u_moments``: asinh / log1p forms, every difference of end
      values rewritten without cancellation, q-regular forms beyond the ends
      so that q = 0 on the extension of the line is exact), then s = u + t by
      the binomial theorem (|t| < 4 h, so at most ~2 digits lost for k = 3);
    * |y| >= 4 h: the Gegenbauer series of |y - s p|^-m in s/|y| (see
      ``_far_moments``), which has no cancellation.
    Measured (tests/test_hydro.py): relative error < 1e-12 against adaptive
    quadrature far away (|y| = 100), 1e-6 beside the segment, 1e-6 beyond an
    end, on the extension of the line (q = 0 or 1e-30), nearly parallel and
    at large |y.p| with small q.

    Singularity: the integrals diverge when the field point lies on the closed
    segment (q = 0 and |t| <= half; like log for m = 1 and like q^((1-m)/2)
    as the point approaches it). With singular="raise" (default) such points
    raise ValueError; with singular="inf" their moments are returned as +inf.
    Points merely near the segment are finite (I5 ~ 4/(3 q^2) overflows only
    for q < ~1e-154).
    """
    y, p = _as_points(y, p)
    x, _, _ = _mixed_moments(y, p, float(half), singular)
    return np.ascontiguousarray(x[:, :, 0])


def oseen(y: np.ndarray) -> np.ndarray:
    """Oseen tensor J(y) = (I/r + y y/r^3) / (8 pi), (M, 3) -> (M, 3, 3) [1/L]."""
    y = np.atleast_2d(np.asarray(y, dtype=np.float64))
    r = np.linalg.norm(y, axis=-1)[:, None, None]
    return (np.eye(3) / r + y[:, :, None] * y[:, None, :] / r**3) / (8.0 * math.pi)


def oseen_laplacian(y: np.ndarray) -> np.ndarray:
    """nabla^2 J(y) = (2 I/r^3 - 6 y y/r^5) / (8 pi), (M, 3) -> (M, 3, 3) [1/L^3]."""
    y = np.atleast_2d(np.asarray(y, dtype=np.float64))
    r = np.linalg.norm(y, axis=-1)[:, None, None]
    return (2.0 * np.eye(3) / r**3 - 6.0 * y[:, :, None] * y[:, None, :] / r**5) / (8.0 * math.pi)


def _dyads(n: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    nn = n[:, :, None] * n[:, None, :]
    np_pn = n[:, :, None] * p[:, None, :] + p[:, :, None] * n[:, None, :]
    pp = p[:, :, None] * p[:, None, :]
    return nn, np_pn, pp


def _oseen_line_from(x: np.ndarray, n: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(A0, A1, B0, B1) from the mixed moments; B are the Laplacian integrals."""
    nn, np_pn, pp = _dyads(n, p)
    eye = np.eye(3)
    out = []
    for k in (0, 1):
        # int s^k (y-sp)(y-sp)/r^3 ds = nn X3[k][0] - (np+pn) X3[k][1] + pp X3[k][2]
        dyad3 = nn * x[1, k, 0][:, None, None] - np_pn * x[1, k, 1][:, None, None] + pp * x[1, k, 2][:, None, None]
        out.append((eye * x[0, k, 0][:, None, None] + dyad3) / (8.0 * math.pi))
    for k in (0, 1):
        dyad5 = nn * x[2, k, 0][:, None, None] - np_pn * x[2, k, 1][:, None, None] + pp * x[2, k, 2][:, None, None]
        out.append((2.0 * eye * x[1, k, 0][:, None, None] - 6.0 * dyad5) / (8.0 * math.pi))
    return out[0], out[1], out[2], out[3]


def oseen_line(y: np.ndarray, p: np.ndarray, half: float, singular: str = "raise") -> tuple[np.ndarray, np.ndarray]:
    """Oseen tensor integrated along a segment with weights 1 and s.

    A0 = int_{-h}^{h} J(y - s p) ds [1],  A1 = int_{-h}^{h} s J(y - s p) ds [L]:
    the velocity at y of a line-force density f(s) = f0 + s f1 on the segment
    is A0.f0 + A1.f1; these are the inner integrals of (2.15) and (2.17).
    Closed form: 8 pi A_k = I I1[k] + n n X3[k][0] - (n p + p n) X3[k][1] + p p X3[k][2]
    (module doc). y: (M, 3); p: (M, 3) or (3,) unit; returns two (M, 3, 3)
    symmetric tensors. ``singular`` as in ``line_moments``.
    """
    y, p = _as_points(y, p)
    x, _, n = _mixed_moments(y, p, float(half), singular)
    a0, a1, _, _ = _oseen_line_from(x, n, p)
    return a0, a1


def oseen_line_laplacian(y: np.ndarray, p: np.ndarray, half: float, singular: str = "raise") -> tuple[np.ndarray, np.ndarray]:
    """B0 = int nabla^2 J(y - s p) ds [1/L^2],  B1 = int s nabla^2 J(y - s p) ds [1/L].

    nabla^2 acts on the field point y (the sphere centre in 2.16, 2.18).
    Closed form: 8 pi B_k = 2 I I3[k] - 6 (n n X5[k][0] - (n p + p n) X5[k][1] + p p X5[k][2]).
    """
    y, p = _as_points(y, p)
    x, _, n = _mixed_moments(y, p, float(half), singular)
    _, _, b0, b1 = _oseen_line_from(x, n, p)
    return b0, b1


def sphere_disturbance(x: np.ndarray, radius: float) -> np.ndarray:
    """H(x) of (2.5), the flow at x per unit force on a sphere of radius a at 0 [1/L].

    H = I/(24 pi a) (3 a/r + a^3/r^3) + x x/(8 pi a r^2) (a/r - a^3/r^3)
      = J(x) + (a^2/6) nabla^2 J(x)
    (expand: I/(8 pi r) + a^2 I/(24 pi r^3) + x x/(8 pi r^3) - a^2 x x/(8 pi r^5),
    and (a^2/6)(2 I/r^3 - 6 x x/r^5)/(8 pi) = a^2 (I/r^3 - 3 x x/r^5)/(24 pi)).
    Evaluated as printed. x: (M, 3) [L]; returns (M, 3, 3).
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    a = float(radius)
    r = np.linalg.norm(x, axis=-1)[:, None, None]
    ar = a / r
    iso = (3.0 * ar + ar**3) / (24.0 * math.pi * a)
    dyad = (ar - ar**3) / (8.0 * math.pi * a * r**2)
    return np.eye(3) * iso + x[:, :, None] * x[:, None, :] * dyad


def sphere_line(y: np.ndarray, p: np.ndarray, half: float, radius: float, singular: str = "raise") -> tuple[np.ndarray, np.ndarray]:
    """int (1, s) H(y - s p) ds for a sphere of radius a: (A0 + a^2/6 B0, A1 + a^2/6 B1).

    H is even, so with y = x_sph - x_fibre this is int (1, s) H(x_fibre + s p - x_sph) ds
    of (2.13). Needs the moments m = 1, 3, 5. Returns two (M, 3, 3) [1, L].
    """
    y, p = _as_points(y, p)
    x, _, n = _mixed_moments(y, p, float(half), singular)
    a0, a1, b0, b1 = _oseen_line_from(x, n, p)
    c = float(radius) ** 2 / 6.0
    return a0 + c * b0, a1 + c * b1


def faxen_line(y: np.ndarray, p: np.ndarray, half: float, sphere_diameter: float, singular: str = "raise") -> tuple[np.ndarray, np.ndarray]:
    """int (1, s) (1 + sigma^2/24 nabla^2) J(y - s p) ds, the Faxen integrals of (2.16), (2.18).

    y = x_sph - x_fibre. Because (1 + sigma^2/24 nabla^2) J = H with a = sigma/2,
    this equals ``sphere_line(y, p, half, sigma/2)``: the sphere velocity a
    fibre's force induces is the transpose of the fibre velocity the sphere's
    force induces (K, L of 2.13), as reciprocity requires.
    """
    return sphere_line(y, p, half, 0.5 * float(sphere_diameter), singular)


def sphere_fibre_tensors(x_fibre: np.ndarray, p_fibre: np.ndarray, x_sphere: np.ndarray, sphere_diameter: float,
                         length: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """K and L of (2.13): fibre velocity and rotation rate per unit force on the sphere.

    K = (1/L) int H(x + s p - x_sph) ds [1/L],
    L = (12/L^3) (I - p p) . int s H(x + s p - x_sph) ds [1/L^2],
    with a = sigma/2 in H. x_fibre, p_fibre: (M, 3); x_sphere: (3,) or (M, 3).
    The fibre's line never passes through the sphere centre in a valid
    configuration (distance >= sigma/2), so these are always finite.
    """
    xf, pf = _as_points(x_fibre, p_fibre)
    y = np.broadcast_to(np.asarray(x_sphere, dtype=np.float64), xf.shape) - xf
    h0, h1 = sphere_line(y, pf, 0.5 * length, 0.5 * float(sphere_diameter))
    proj = np.eye(3) - pf[:, :, None] * pf[:, None, :]
    return h0 / length, 12.0 / length**3 * proj @ h1


def simpson_rule(intervals: int, half: float) -> tuple[np.ndarray, np.ndarray]:
    """Composite Simpson nodes and weights on [-half, half] (intervals even >= 2)."""
    n = int(intervals)
    if n < 2 or n % 2:
        raise ValueError(f"Simpson's rule needs an even number of intervals >= 2, not {intervals}")
    nodes = np.linspace(-half, half, n + 1)
    weights = np.full(n + 1, 2.0)
    weights[1::2] = 4.0
    weights[0] = weights[-1] = 1.0
    return nodes, weights * (2.0 * half / n) / 3.0


def _interval_counts(x_alpha: np.ndarray, x_beta: np.ndarray, intervals: int | Sequence[int], near_distance: float) -> np.ndarray:
    if np.ndim(intervals) == 0:
        return np.full(len(x_alpha), int(intervals))
    near, far = (int(v) for v in intervals)
    distance = np.linalg.norm(x_alpha - x_beta, axis=-1)
    return np.where(distance > near_distance, far, near)


GRADED_RATIO = 4.0
"""Geometric grading factor of the ``outer="graded"`` rule: seen from the
nearest singularity of the outer integrand (distance D from a panel's near
end), a panel spans [D, GRADED_RATIO D], so the singularity lies 2/(RATIO - 1)
= 1 half-length beyond the panel's end in the panel's own coordinate, and a
Gauss rule of n points converges like rho^(-2n) with the Bernstein ellipse
rho = 2 + 3^(1/2) = 3.73 (or better: the singularity is also off the axis)."""

GRADED_TOL = 1e-10
"""Target error of one panel of the graded rule relative to L times the size
of the integrand: a panel of length ell gets n = ceil(log(ell/(tol L)) /
(2 log rho)) Gauss points (1 to GRADED_MAX_ORDER), so that panels much
shorter than L, whose share of the integral is small, get few points."""

GRADED_MAX_ORDER = 16
"""Most Gauss-Legendre points per panel."""

GRADED_DISTANCE_FLOOR = 1e-12
"""Smallest distance [L] to a singular point the grading resolves: a feature
closer than this (the lines intersect, the integrand has a true log
singularity) is graded down to panels of 1e-12 L, whose neglected structure
weighs ~1e-12 log(1e12) ~ 3e-11 of the integral."""

_NODE_CHUNK = 4096
"""Outer nodes per call of ``oseen_line`` in the graded rule."""

_GAUSS = {n: np.polynomial.legendre.leggauss(n) for n in range(1, GRADED_MAX_ORDER + 1)}


def segment_closest_points(x_alpha, p_alpha, x_beta, p_beta, half: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closest points of two segments x + s p, |s| <= half: (s_alpha, t_beta, distance), each (M,) [L].

    Ericson's clamped solution (Real-Time Collision Detection, 5.1.9): the
    line-line parameter of alpha, clamped, then beta's parameter for it,
    clamped, then alpha's again. Nearly parallel pairs (|p_a ^ p_b|^2 < 1e-24)
    start from s = 0, any point of a parallel overlap being closest.
    """
    r = x_alpha - x_beta
    b = np.einsum("ij,ij->i", p_alpha, p_beta)
    c = np.einsum("ij,ij->i", p_alpha, r)
    f = np.einsum("ij,ij->i", p_beta, r)
    cross = np.cross(p_alpha, p_beta)
    denom = np.einsum("ij,ij->i", cross, cross)             # 1 - b^2, accurate when nearly parallel
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-24, (b * f - c) / denom, 0.0)
    s = np.clip(s, -half, half)
    t = np.clip(b * s + f, -half, half)
    s = np.clip(b * t - c, -half, half)
    gap = x_alpha + s[:, None] * p_alpha - x_beta - t[:, None] * p_beta
    return s, t, np.sqrt(np.einsum("ij,ij->i", gap, gap))


def _singular_features(xa, pa, xb, pb, half):
    """(M, 3) positions s_f on alpha [L] and distances d_f [L] of the singularities of the outer integrand.

    The inner integral g(s) = int J(x_alpha + s p_alpha - x_beta - t p_beta) (1, t) dt
    is analytic in s except where its integrand's branch points
    t = t(s) +- i q(s)^(1/2) hit the ends t = +-half (|x_alpha + s p_alpha -
    e_beta|^2 = 0 for an end e_beta: complex s at the foot of e_beta on
    alpha's line, imaginary part its distance from that line) or pinch the
    contour (q(s) = 0 with |t| < half: where alpha's line comes closest to
    beta's, imaginary part the line distance over sin(angle)). Each is
    represented by a real point of [-half, half] and a distance below or at
    its true distance from that point: the clamped feet of beta's two ends
    with their distances, and the closest points of the two segments with the
    segment distance (which bounds the pinch's distance from below).
    """
    s_c, _, d_c = segment_closest_points(xa, pa, xb, pb, half)
    s_f = [s_c]
    d_f = [d_c]
    for sign in (-1.0, 1.0):
        end = xb + sign * half * pb
        s_e = np.clip(np.einsum("ij,ij->i", end - xa, pa), -half, half)
        gap = xa + s_e[:, None] * pa - end
        s_f.append(s_e)
        d_f.append(np.sqrt(np.einsum("ij,ij->i", gap, gap)))
    return np.stack(s_f, axis=1), np.stack(d_f, axis=1)


def graded_rule(x_alpha, p_alpha, x_beta, p_beta, half: float, tol: float = GRADED_TOL,
                ratio: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Outer quadrature over fibre alpha graded towards the near-singularities of the inner integral.

    Returns (pair, nodes, weights), flat arrays over all pairs: node s [L] on
    alpha and weight [L] of pair index ``pair`` (non-decreasing), so that
    int_{-half}^{half} g(s) ds ~ sum over that pair's nodes of w g(s).

    Why this rule. Near a contact the closed-form inner integral g(s) over
    fibre beta peaks like log(1/distance) where the fibres come closest
    (and turns over a length of the gap where alpha passes beta's ends), so
    the paper's Simpson rule, whose node spacing L/10 is fixed, has an O(1)
    error at every contact. g is analytic in s on [-half, half] apart from
    a few complex singular points at a distance d from the real axis
    (``_singular_features``). A geometric mesh (the hp-quadrature of
    Schwab 1994 for near-singular integrands) splits [-half, half] at the
    real parts of these points and, on each side of each one, uses panels
    [d, ratio d], [ratio d, ratio^2 d], ... measured from it (a first panel of
    length d at it), so every panel's length is at most (ratio - 1) times its
    distance from the singularity and Gauss-Legendre converges on every panel
    at the same geometric rate, whatever the gap: the number of panels grows
    only like log(L/d)/log(ratio). Since a panel of length ell carries a
    share ~ell/L of the integral, its order is chosen from its length
    (``GRADED_TOL``): the big panels get ~9 points, those at the scale of the
    gap 1 or 2. Gauss nodes are interior, so no node falls on a breakpoint,
    in particular not at the intersection of two lines that cross (gap 0,
    a true log singularity, graded down to GRADED_DISTANCE_FLOOR L).
    Preferred to a sinh change of variables (Johnston & Elliott 2005), which
    clusters nodes at one point per interval: here an interval can have
    three (closest point and beta's two ends, all near when nearly
    parallel fibres lie side by side), and the mesh treats them alike.

    x_alpha, p_alpha, x_beta, p_beta: (M, 3) [L, unit]; half: fibre half-length [L].
    """
    xa, pa, xb, pb = (np.asarray(v, dtype=np.float64) for v in (x_alpha, p_alpha, x_beta, p_beta))
    m = len(xa)
    ratio = GRADED_RATIO if ratio is None else float(ratio)
    log_ratio = math.log(ratio)
    rho = 1.0 + 2.0 / (ratio - 1.0)
    rho = rho + math.sqrt(rho * rho - 1.0)                   # Bernstein ellipse of the worst panel
    s_f, d_f = _singular_features(xa, pa, xb, pb, half)
    d_f = np.maximum(d_f, GRADED_DISTANCE_FLOOR * 2.0 * half)
    # breakpoints: the two ends of alpha and the three feature points, each
    # with its distance from the nearest singular point (min over features)
    points = np.concatenate([np.full((m, 1), -half), np.full((m, 1), half), s_f], axis=1)
    dist = np.sqrt((points[:, :, None] - s_f[:, None, :]) ** 2 + d_f[:, None, :] ** 2).min(axis=2)
    order = np.argsort(points, axis=1, kind="stable")
    points = np.take_along_axis(points, order, axis=1)
    dist = np.take_along_axis(dist, order, axis=1)
    a, b = points[:, :-1], points[:, 1:]                     # (M, 4) sub-intervals
    d_a, d_b = dist[:, :-1], dist[:, 1:]
    # each sub-interval graded from both ends towards where the distances balance
    middle = np.clip(0.5 * (a + b + d_b - d_a), a, b)
    start = np.concatenate([a, b], axis=1).ravel()
    direction = np.concatenate([np.ones_like(a), -np.ones_like(b)], axis=1).ravel()
    length = np.concatenate([middle - a, b - middle], axis=1).ravel()
    scale = np.concatenate([d_a, d_b], axis=1).ravel()
    side_pair = np.repeat(np.arange(m), 8)
    keep = length > 0.0
    start, direction, length, scale, side_pair = (v[keep] for v in (start, direction, length, scale, side_pair))
    # panels of a side: offsets 0, d, d ratio, d ratio^2, ... < length, then length
    with np.errstate(divide="ignore"):
        levels = np.where(length > scale, np.ceil(np.log(length / scale) / log_ratio), 0.0).astype(np.int64)
    panels = levels + 1
    side = np.repeat(np.arange(len(start)), panels)
    k = np.arange(len(side)) - np.repeat(np.cumsum(panels) - panels, panels)
    lo = np.where(k == 0, 0.0, scale[side] * ratio ** (k - 1.0))
    hi = np.minimum(scale[side] * ratio ** k.astype(np.float64), length[side])
    lo = np.minimum(lo, hi)
    ends0 = start[side] + direction[side] * lo
    ends1 = start[side] + direction[side] * hi
    mid, half_width = 0.5 * (ends0 + ends1), 0.5 * np.abs(ends1 - ends0)
    width = 2.0 * half_width
    with np.errstate(divide="ignore"):
        n_points = np.ceil(np.log(width / (tol * 2.0 * half)) / (2.0 * math.log(rho)))
    n_points = np.clip(np.nan_to_num(n_points, nan=1.0, neginf=1.0), 1, GRADED_MAX_ORDER).astype(np.int64)
    panel_pair = side_pair[side]
    pair_parts, node_parts, weight_parts = [], [], []
    for n in np.unique(n_points):
        rows = np.flatnonzero(n_points == n)
        xi, wi = _GAUSS[int(n)]
        node_parts.append((mid[rows, None] + half_width[rows, None] * xi[None, :]).ravel())
        weight_parts.append((half_width[rows, None] * wi[None, :]).ravel())
        pair_parts.append(np.repeat(panel_pair[rows], int(n)))
    pair = np.concatenate(pair_parts)
    order = np.argsort(pair, kind="stable")
    return pair[order], np.concatenate(node_parts)[order], np.concatenate(weight_parts)[order]


def _graded_sums(xa, pa, xb, pb, half, tol):
    """(U0, U1, W0, W1) of ``_outer_sums`` by the graded rule."""
    pair, nodes, weights = graded_rule(xa, pa, xb, pb, half, tol)
    terms = np.empty((len(pair), 4, 3, 3))
    for lo in range(0, len(pair), _NODE_CHUNK):              # chunks stay in cache (2x faster)
        part = slice(lo, lo + _NODE_CHUNK)
        rows = pair[part]
        y = xa[rows] + nodes[part, None] * pa[rows] - xb[rows]
        a0, a1 = oseen_line(y, pb[rows], half)
        w0 = weights[part, None, None]
        w1 = (weights[part] * nodes[part])[:, None, None]
        terms[part, 0], terms[part, 1], terms[part, 2], terms[part, 3] = w0 * a0, w0 * a1, w1 * a0, w1 * a1
    first = np.flatnonzero(np.r_[True, pair[1:] != pair[:-1]])
    sums = np.zeros((len(xa), 4, 3, 3))
    sums[pair[first]] = np.add.reduceat(terms, first, axis=0)
    return np.moveaxis(sums, 1, 0)


OUTER_RULES = ("simpson", "graded", "auto")
"""Outer rules of ``pair_velocity`` / ``pair_mobility``: the paper's Simpson rule
for every pair, the graded rule for every pair, or ("auto") graded for pairs
whose segments are closer than ``graded_gap`` L and Simpson for the rest."""

GRADED_GAP = 0.1
"""Default switch distance of outer="auto" [L]: segments closer than this use
the graded rule. Measured with 10 Simpson intervals (largest block error):
gap 0.1 L 1.7e-2 crossing at the centres, 1.4e-2 end near a side, 8.5e-3
parallel; gap 0.3 L 1.2e-4, 1e-2, 3e-4 (Simpson's own far-pair level,
1e-3 - 1e-2 in some small blocks). The graded rule uses 41-80 nodes at 0.1 L
(Simpson 11), 1e-12 accurate."""


def _outer_sums(x_alpha, p_alpha, x_beta, p_beta, intervals, near_distance, length,
                outer="simpson", graded_gap=GRADED_GAP, tol=GRADED_TOL):
    """Outer sums over fibre alpha of the closed-form inner integrals over beta.

    Returns (U0, U1, W0, W1), each (M, 3, 3):  U_k = sum_j w_j A_k(y_j),
    W_k = sum_j w_j s_j A_k(y_j), with y_j = x_alpha + s_j p_alpha - x_beta,
    by Simpson's rule (``intervals``, ``near_distance``), the graded rule, or
    graded for segment distances below graded_gap * length ("auto").
    """
    if outer not in OUTER_RULES:
        raise ValueError(f"outer must be one of {OUTER_RULES}, not {outer!r}")
    xa, pa = _as_points(x_alpha, p_alpha)
    xb, pb = _as_points(x_beta, p_beta)
    xa, pa, xb, pb = np.broadcast_arrays(xa, pa, xb, pb)
    half = 0.5 * length
    if outer == "simpson":
        graded = np.zeros(len(xa), dtype=bool)
    elif outer == "graded":
        graded = np.ones(len(xa), dtype=bool)
    else:
        graded = segment_closest_points(xa, pa, xb, pb, half)[2] < graded_gap * length
    sums = np.zeros((4, len(xa), 3, 3))
    if np.any(graded):
        sums[:, graded] = _graded_sums(xa[graded], pa[graded], xb[graded], pb[graded], half, tol)
    simpson = np.flatnonzero(~graded)
    counts = _interval_counts(xa, xb, intervals, near_distance * length)
    for count in np.unique(counts[simpson]):
        rows = simpson[counts[simpson] == count]
        nodes, weights = simpson_rule(int(count), half)
        y = xa[rows, None, :] + nodes[None, :, None] * pa[rows, None, :] - xb[rows, None, :]
        pr = np.repeat(pb[rows], len(nodes), axis=0)
        a0, a1 = oseen_line(y.reshape(-1, 3), pr, half)
        a0 = a0.reshape(len(rows), len(nodes), 3, 3)
        a1 = a1.reshape(len(rows), len(nodes), 3, 3)
        sums[0, rows] = np.einsum("j,mjab->mab", weights, a0)
        sums[1, rows] = np.einsum("j,mjab->mab", weights, a1)
        sums[2, rows] = np.einsum("j,mjab->mab", weights * nodes, a0)
        sums[3, rows] = np.einsum("j,mjab->mab", weights * nodes, a1)
    return sums, pa, pb


def pair_velocity(x_alpha, p_alpha, x_beta, p_beta, force, torque, stresslet,
                  intervals: int | Sequence[int] = PAPER_INTERVALS, near_distance: float = 1.0,
                  length: float = 1.0, outer: str = "simpson", graded_gap: float = GRADED_GAP,
                  tol: float = GRADED_TOL) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Motion of fibre alpha in the flow of fibre beta's generalized force, (2.6)-(2.8), (2.15), (2.17).

    Fibre beta carries the line-force density (2.8)
        f(s) = F/L + 12 s (T ^ p_beta + S p_beta)/L^3
    (force F [F], torque T about its centre [F L], stresslet S [F L]); its flow
    u(x) = int J(x - x_beta - s p_beta) f(s) ds = A0 F/L + A1 12 (T ^ p + S p)/L^3
    with A0, A1 from ``oseen_line``. Fibre alpha, as in (2.2), (2.3), (2.11), sees
        velocity     = (1/L) int u(x_alpha + s p_alpha) ds                       [F/L]
        W            = (12/L^3) int s u(x_alpha + s p_alpha) ds                   [F/L^2]
        rotation     = dp_alpha/dt = (I - p_alpha p_alpha) . W
        stretching   = p_alpha . W  (the rate conjugate to S; (2.11) reads
                       S_alpha = -(2 pi/log 2r) (L^3/12) stretching)
    The outer integral over alpha is Simpson's rule: ``intervals`` is an even
    count for all pairs, or a (near, far) pair chosen per pair by whether the
    centres are more than near_distance * L apart (paper: 10 and 6).
    Accuracy of the outer rule (largest block error against nested adaptive
    quadrature, tests/test_hydro.py): centres 0.59 L apart 1.3e-3 at 6
    intervals, 2.7e-4 at 10; 1.47 L apart 2.3e-3 and 2.9e-4; fourth order
    beyond. Where the fibres nearly touch the inner integral has a log-type
    peak (~ log 1/gap) that Simpson's rule does not resolve: crossing with a
    1e-3 L gap 0.47 at 6 intervals and 0.27 at 10; an end 1e-4 L from a
    side 1.3 and 0.7. A Simpson node exactly on fibre beta raises ValueError
    (``line_moments``).
    outer="graded" uses ``graded_rule`` instead (Gauss-Legendre panels graded
    geometrically towards the closest point and beta's ends, per-panel
    tolerance ``tol``): largest block error below 4e-9 for gaps 1e-2 to 1e-8 L
    (crossing, an end near a side, end to end, parallel and 1e-6 rad from it)
    with 59-360 nodes, no node on fibre beta even where the lines intersect;
    about 10x Simpson's cost. outer="auto": graded for segments closer than
    graded_gap * L, Simpson (``intervals``) for the rest, the engine's choice.
    All arrays (M, 3), stresslet (M,); returns
    (velocity (M, 3), rotation (M, 3), stretching (M,)).
    """
    sums, pa, pb = _outer_sums(x_alpha, p_alpha, x_beta, p_beta, intervals, near_distance, length,
                               outer, graded_gap, tol)
    f = np.broadcast_to(np.asarray(force, dtype=np.float64), pa.shape)
    t = np.broadcast_to(np.asarray(torque, dtype=np.float64), pa.shape)
    s = np.broadcast_to(np.asarray(stresslet, dtype=np.float64), pa.shape[:1])
    g = 12.0 / length**3
    f0 = f / length                                         # uniform part of (2.8)
    f1 = g * (np.cross(t, pb) + s[:, None] * pb)            # linear part: f = f0 + s f1
    velocity = (np.einsum("mab,mb->ma", sums[0], f0) + np.einsum("mab,mb->ma", sums[1], f1)) / length
    w = g * (np.einsum("mab,mb->ma", sums[2], f0) + np.einsum("mab,mb->ma", sums[3], f1))
    stretching = np.einsum("ma,ma->m", pa, w)
    rotation = w - stretching[:, None] * pa
    return velocity, rotation, stretching


def _cross_matrix(p: np.ndarray) -> np.ndarray:
    """[p]_x with [p]_x v = p ^ v, (M, 3) -> (M, 3, 3)."""
    z = np.zeros(len(p))
    return np.stack([np.stack([z, -p[:, 2], p[:, 1]], -1),
                     np.stack([p[:, 2], z, -p[:, 0]], -1),
                     np.stack([-p[:, 1], p[:, 0], z], -1)], axis=1)


def pair_mobility(x_alpha, p_alpha, x_beta, p_beta, intervals: int | Sequence[int] = PAPER_INTERVALS,
                  near_distance: float = 1.0, length: float = 1.0, outer: str = "simpson",
                  graded_gap: float = GRADED_GAP, tol: float = GRADED_TOL) -> np.ndarray:
    """The (M, 7, 7) pair mobility from (F, T, S) on beta to (velocity, omega, stretching) of alpha.

    omega = p_alpha ^ W is the angular velocity (rotation = omega ^ p_alpha);
    these are the rates conjugate to (F, T, S): the power of f on u is
    F.velocity + T.omega + S stretching, since (T ^ p).W = T.(p ^ W). With the
    exact outer integral the matrix from alpha to beta is the transpose of the
    one from beta to alpha (J symmetric and even); with Simpson's rule only to
    its error. Same conventions as ``pair_velocity``.
    """
    sums, pa, pb = _outer_sums(x_alpha, p_alpha, x_beta, p_beta, intervals, near_distance, length,
                               outer, graded_gap, tol)
    return _mobility_from_sums(sums, pa, pb, length)


def _mobility_from_sums(sums: np.ndarray, pa: np.ndarray, pb: np.ndarray, length: float) -> np.ndarray:
    """The 7 x 7 blocks from the double integrals sums = (A00, A01, A10, A11), (4, M, 3, 3),
    A_mn = int int s_alpha^m s_beta^n J(x_alpha + s_alpha p_alpha - x_beta - s_beta p_beta)."""
    g = 12.0 / length**3
    cross_b = _cross_matrix(pb)
    # columns: f0 = F/L, f1 = g (T ^ p_b + S p_b) = g (-[p_b]x T + S p_b)
    def columns(s0, s1):
        return np.concatenate([s0 / length, -g * s1 @ cross_b, g * (s1 @ pb[:, :, None])], axis=2)
    u_rows = columns(sums[0], sums[1]) / length            # (M, 3, 7)
    w_rows = g * columns(sums[2], sums[3])
    omega_rows = _cross_matrix(pa) @ w_rows
    stretch_rows = np.einsum("ma,mab->mb", pa, w_rows)[:, None, :]
    return np.concatenate([u_rows, omega_rows, stretch_rows], axis=1)


# ---------------------------------------------------------------- point multipoles (far field)
#
# Beyond a cutoff (numerics.hydro_far_distance) a fibre pair can be treated as point
# multipoles at the centres. With R = x_alpha - x_beta and d = s_alpha p_alpha - s_beta p_beta
# (|d| <= L < |R|), Taylor's series J(R + d) = sum_k (d . nabla)^k J(R) / k! in the double
# integrals A_mn above, with int s^0 ds = L, int s ds = 0 and int s^2 ds = L^3/12, gives to
# leading order in L/|R|:
#
#     A00 = L^2 J,  A01 = -(L^4/12) (p_beta . nabla) J,  A10 = (L^4/12) (p_alpha . nabla) J,
#     A11 = -(L^3/12)^2 (p_alpha . nabla)(p_beta . nabla) J,
#
# i.e. fibre beta as a point force F plus a force dipole (T ^ p_beta + S p_beta) p_beta (its
# rotlet and stresslet) at its centre, and fibre alpha sees the flow u and the gradient
# (p_alpha . nabla) u at its centre: velocity = u(x_alpha), W = (p_alpha . nabla) u(x_alpha).
# Each next term is smaller by (L/|R|)^2 (the k + 2 terms carry int s^2 or s^4), so each
# block's relative error falls as |R|^-2 (tests/test_hydro.py). The blocks are reciprocal
# exactly: J is even, its gradient odd, and each derivative tensor symmetric in (i, j).


def oseen_gradient(y: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(p . nabla) J(y) = ([-I (y.p) + p y + y p]/r^3 - 3 y y (y.p)/r^5) / (8 pi),
    (M, 3), (M, 3) -> (M, 3, 3) [1/L^2]."""
    y, p = _as_points(y, p)
    r = np.linalg.norm(y, axis=-1)[:, None, None]
    yp = np.einsum("mi,mi->m", y, p)[:, None, None]
    yy = y[:, :, None] * y[:, None, :]
    sym = p[:, :, None] * y[:, None, :] + y[:, :, None] * p[:, None, :]
    return ((sym - np.eye(3) * yp) / r**3 - 3.0 * yy * yp / r**5) / (8.0 * math.pi)


def oseen_second_gradient(y: np.ndarray, p: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(q . nabla)(p . nabla) J(y), (M, 3) x 3 -> (M, 3, 3) [1/L^3]: the q-derivative of
    ``oseen_gradient`` term by term (grad r^-3 = -3 y r^-5, grad r^-5 = -5 y r^-7)."""
    y, p = _as_points(y, p)
    q = np.broadcast_to(np.asarray(q, dtype=np.float64), y.shape)
    r = np.linalg.norm(y, axis=-1)[:, None, None]
    yp = np.einsum("mi,mi->m", y, p)[:, None, None]
    yq = np.einsum("mi,mi->m", y, q)[:, None, None]
    pq = np.einsum("mi,mi->m", p, q)[:, None, None]
    outer = lambda a, b: a[:, :, None] * b[:, None, :]
    sym = lambda a, b: outer(a, b) + outer(b, a)
    yy = outer(y, y)
    out = (-np.eye(3) * (pq / r**3 - 3.0 * yp * yq / r**5)
           + sym(p, q) / r**3 - 3.0 * sym(p, y) * yq / r**5
           - 3.0 * (sym(q, y) * yp + yy * pq) / r**5 + 15.0 * yy * yp * yq / r**7)
    return out / (8.0 * math.pi)


def point_multipole_mobility(x_alpha, p_alpha, x_beta, p_beta, length: float = 1.0) -> np.ndarray:
    """``pair_mobility`` to leading order in L/|x_alpha - x_beta| (point multipoles, above):
    (M, 7, 7), relative error O((L/R)^2) per block. Same conventions as ``pair_mobility``."""
    xa, pa = _as_points(x_alpha, p_alpha)
    xb, pb = _as_points(x_beta, p_beta)
    xa, pa, xb, pb = np.broadcast_arrays(xa, pa, xb, pb)
    r = xa - xb
    second = length**3 / 12.0                               # int s^2 ds
    sums = np.stack([length**2 * oseen(r), -length * second * oseen_gradient(r, pb),
                     length * second * oseen_gradient(r, pa), -second**2 * oseen_second_gradient(r, pb, pa)])
    return _mobility_from_sums(sums, pa, pb, length)


def pair_mobility_kernel(x_alpha, p_alpha, x_beta, p_beta, intervals: int | Sequence[int] = PAPER_INTERVALS,
                         near_distance: float = 1.0, length: float = 1.0, near: bool = True) -> np.ndarray:
    """``pair_mobility(..., outer="simpson")`` by the Taichi kernel ``kernels.far_pair_mobility``.

    Same arguments and result (M, 7, 7) as ``pair_mobility`` with the
    Simpson outer rule. The kernel evaluates the inner integral by the same
    two branches as ``line_moments``: the Gegenbauer series for field points
    with |y| >= FAR_RATIO * half (2 L from beta's centre at L = 1) and the
    cancellation-free closed form nearer (m = 1, 3). With near=False a pair
    with any node nearer is routed to NumPy ``pair_mobility`` instead (the
    benchmark of the far branch alone); so is a pair with a node on fibre
    beta itself (NumPy raises there). Equal to the NumPy reference to 1e-12
    relative (tests/test_hydro.py). Importing this module does not import
    or initialize Taichi; the first call does (``kernels.ensure_taichi``).
    """
    from tfibre import kernels                               # lazy: Taichi only on first use

    xa, pa = _as_points(x_alpha, p_alpha)
    xb, pb = _as_points(x_beta, p_beta)
    xa, pa, xb, pb = (np.ascontiguousarray(v) for v in np.broadcast_arrays(xa, pa, xb, pb))
    counts = _interval_counts(xa, xb, intervals, near_distance * length)
    for count in np.unique(counts):
        simpson_rule(int(count), 0.5 * length)               # same validation as pair_mobility
    blocks, status = kernels.far_pair_mobility_blocks(xa, pa, xb, pb, counts, length, near=near)
    routed = np.flatnonzero(status != 0)
    for count in np.unique(counts[routed]):
        rows = routed[counts[routed] == count]
        blocks[rows] = pair_mobility(xa[rows], pa[rows], xb[rows], pb[rows], int(count),
                                     length=length, outer="simpson")
    return blocks


# ---------------------------------------------------------------- the engine's hydrodynamic mobility
#
# Generalized forces of a fibre (F, T, S): net force, torque about its centre, stresslet
# (2.8)-(2.10); their conjugate rates (U, omega, E): centre velocity, angular velocity,
# stretching rate E = p . (12/L^3) int s (xdot + s pdot) ds, which is zero for a rigid
# fibre. Write G for the grand mobility from (F_sph; F, T, S of every fibre) to (U_sph; U,
# omega, E of every fibre): the Stokes and slender-body self terms on the diagonal,
#
#     U = log(2r)/(4 pi L) (I + p p) F              (2.2)
#     omega = 3 log(2r)/(pi L^3) (I - p p) T        (2.3), pdot = omega ^ p
#     E = 6 log(2r)/(pi L^3) S                      ((2.7) . s p, integrated: the self part of 2.11)
#
# and the pair blocks (2.15), (2.17) (``pair_mobility``), the sphere-fibre blocks K, L of
# (2.13) and their transposes, the Faxen terms (2.16), (2.18) (``sphere_line``) off it.
# Rigidity E = 0 for every fibre fixes the stresslets: with A_SS the (N, N) block of G from
# S to E, S = -A_SS^-1 E_direct, where E_direct is the stretching the other forces cause;
# this is (2.11) for every fibre at once. The effective mobility the contact solve sees is
# then the Schur complement G_ee - G_eS A_SS^-1 G_Se, applied column by column (``apply``).
# Why dense: the stresslet block is N x N (2,300 fibres at nL^3 = 1 in 6 x 6 x 64: 42 MB, an
# LU of 4e9 flops, ~0.1 s) and is factored once per configuration; every contact column then
# costs one back-substitution. The pair integrals (N^2 blocks, computed per configuration)
# dominate the cost; GMRES would need them too.


def _blocks_for_pairs(xa, pa, xb, pb, intervals, near_distance, outer, kernel: bool,
                      far_distance: float = 0.0, first_column: int = 0) -> np.ndarray:
    """pair_mobility blocks (P, 7, 7 - first_column) with the Simpson counts of `intervals`
    (near, far); first_column 6 gives the stresslet columns only (what the stresslet block
    keeps), computed the same way.

    With `kernel` the Taichi kernel computes every Simpson pair (far nodes by the series,
    near ones in closed form); pairs closer than GRADED_GAP L take the graded rule in NumPy
    where outer = "auto", as do those the kernel flags (a node on the other fibre, where
    NumPy raises). Without `kernel`, NumPy ``pair_mobility(outer=outer)`` for all.
    far_distance > 0 [L]: pairs whose centres are further apart are point multipoles
    (``point_multipole_mobility``, by the Taichi kernel with `kernel`)."""
    width = 7 - first_column
    if far_distance > 0.0 and len(xa):
        far = np.einsum("ij,ij->i", xa - xb, xa - xb) > far_distance**2
        if np.any(far):
            from tfibre import kernels                       # lazy: Taichi only on first use
            blocks = np.empty((len(xa), 7, width))
            blocks[far] = (kernels.point_multipole_blocks(xa[far], pa[far], xb[far], pb[far], first_column=first_column)
                           if kernel else point_multipole_mobility(xa[far], pa[far], xb[far], pb[far])[:, :, first_column:])
            near = ~far
            blocks[near] = _blocks_for_pairs(xa[near], pa[near], xb[near], pb[near], intervals,
                                             near_distance, outer, kernel, first_column=first_column)
            return blocks
    counts = _interval_counts(xa, xb, intervals, near_distance)
    if not kernel or not len(xa):
        blocks = np.zeros((len(xa), 7, width))
        for count in np.unique(counts):
            rows = np.flatnonzero(counts == count)
            blocks[rows] = pair_mobility(xa[rows], pa[rows], xb[rows], pb[rows], int(count),
                                         near_distance=near_distance, outer=outer)[:, :, first_column:]
        return blocks
    from tfibre import kernels                               # lazy: Taichi only on first use
    blocks, status = kernels.far_pair_mobility_blocks(xa, pa, xb, pb, counts, near=True, first_column=first_column)
    graded = np.zeros(len(xa), bool)
    if outer == "auto":
        close = np.flatnonzero(np.einsum("ij,ij->i", xa - xb, xa - xb) < (1.0 + GRADED_GAP) ** 2)
        graded[close] = segment_closest_points(xa[close], pa[close], xb[close], pb[close], 0.5)[2] < GRADED_GAP
    if np.any(graded):
        blocks[graded] = pair_mobility(xa[graded], pa[graded], xb[graded], pb[graded], intervals,
                                       near_distance=near_distance, outer="graded")[:, :, first_column:]
    flagged = np.flatnonzero((status != 0) & ~graded)
    for count in np.unique(counts[flagged]):
        rows = flagged[counts[flagged] == count]
        blocks[rows] = pair_mobility(xa[rows], pa[rows], xb[rows], pb[rows], int(count),
                                     near_distance=near_distance, outer="simpson")[:, :, first_column:]
    return blocks


def narrow_product(matrix: np.ndarray, columns: np.ndarray) -> np.ndarray:
    """matrix @ columns for a large C-ordered matrix (m, n) and few columns (n, k): up to
    GEMV_COLUMNS columns one gemv each, more as (columns^T matrix^T)^T. Each is memory-bound,
    a pass over the matrix, and OpenBLAS's gemm does that pass at a third of gemv's speed
    (one thread, N x N at N = 13,824: one gemv 0.096 s, gemm with 2 columns 0.29, 4 0.27, 16
    0.38), while its gemm for 2-16 columns in C order costs two to four times the transposed
    product (n = 2,304: 8.7 against 5.5 ms for A_SS and two columns, 54 against 35 ms for the
    6 N x N stresslet rates); the same sums, rounded in another order."""
    if columns.shape[1] <= GEMV_COLUMNS:
        out = np.empty((matrix.shape[0], columns.shape[1]))
        for i in range(columns.shape[1]):
            out[:, i] = matrix @ columns[:, i]
        return out
    return (columns.T @ matrix.T).T


GEMV_COLUMNS = 2


def _generalized(sphere: np.ndarray, rates: np.ndarray, directions: np.ndarray) -> np.ndarray:
    """(3 + 6 n, ...) generalized velocities from the sphere's velocity (3, ...) and the fibres'
    (U, omega) (n, 6, ...): per fibre xdot = U and pdot = omega ^ p."""
    n = len(rates)
    out = np.empty((3 + 6 * n,) + rates.shape[2:])
    out[0:3] = sphere
    fibre = out[3:].reshape((n, 2, 3) + rates.shape[2:])
    fibre[:, 0] = rates[:, 0:3]
    p = directions[:, :, None] if rates.ndim == 3 else directions
    fibre[:, 1] = np.cross(rates[:, 3:6], p, axis=1)
    return out


class HydrodynamicColumns:
    """M F (3 + 6 N, k) of the hydrodynamic mobility kept as its parts: the sphere's velocity
    (3, k), the fibres' direct (U, omega) (N, 6, k) and the stresslets S (N, k), whose flow on
    every fibre is the (6 N x N) stresslet rates times S. Formed in full (`toarray`) that
    product reads the 6 N^2 rates for all k columns at once, which OpenBLAS does at a third of
    its speed for one (a k-column gemm against a gemv: 0.27 against 0.09 s for N x N at
    N = 13,824, one thread); the contact solve needs only the contact bodies' rows (the
    Delassus matrix, `left_product`) and one combination (the velocities, `@ force`), a single
    gemv. `__array_ufunc__ = None` makes NumPy hand `J @ self` to __rmatmul__."""

    __array_ufunc__ = None

    def __init__(self, sphere: np.ndarray, direct: np.ndarray, stresslets: np.ndarray, flow: np.ndarray,
                 directions: np.ndarray, threads: int = 1):
        self.sphere, self.direct, self.stresslets = sphere, direct, stresslets
        self.flow, self.directions = flow, directions        # (N, 6, N) rates per S; (N, 3)
        self.threads = threads                               # BLAS threads of its products
        n, k = stresslets.shape
        self.shape = (3 + 6 * n, k)

    def toarray(self) -> np.ndarray:
        """(3 + 6 N, k) in full."""
        n, k = self.stresslets.shape
        with blas_threads(self.threads):
            rates = self.direct + narrow_product(self.flow.reshape(6 * n, n), self.stresslets).reshape(n, 6, k)
        return _generalized(self.sphere, rates, self.directions)

    def __matmul__(self, force: np.ndarray) -> np.ndarray:
        """M F f (3 + 6 N,) for a combination f (k,) of the columns: one pass over the rates."""
        n = len(self.stresslets)
        f = np.asarray(force, np.float64)
        if not np.any(f):                  # no contact force (none, or all zero): nothing to read
            return np.zeros(self.shape[0])
        with blas_threads(self.threads):
            rates = self.direct @ f + (self.flow.reshape(6 * n, n) @ (self.stresslets @ f)).reshape(n, 6)
        return _generalized(self.sphere @ f, rates, self.directions)

    def plus(self, other: "HydrodynamicColumns", force: np.ndarray) -> np.ndarray:
        """(3 + 6 N,) this one-column operator (the free velocity) plus `other` @ `force` (the
        contact forces' velocities at the same configuration), in one pass over the rates:
        the step's velocity, which the two products apart would read them twice for."""
        n = len(self.stresslets)
        f = np.asarray(force, np.float64)
        with blas_threads(self.threads):
            stresslets = self.stresslets[:, 0] + other.stresslets @ f
            rates = self.direct[:, :, 0] + other.direct @ f + (self.flow.reshape(6 * n, n) @ stresslets).reshape(n, 6)
        return _generalized(self.sphere[:, 0] + other.sphere @ f, rates, self.directions)

    def rows(self, fibres: np.ndarray) -> np.ndarray:
        """(3 + 6 m, k): the sphere's rows and those of `fibres` (m,), in that order."""
        with blas_threads(self.threads):
            rates = self.direct[fibres] + np.matmul(self.flow[fibres], self.stresslets)
        return _generalized(self.sphere, rates, self.directions[fibres])

    def left_product(self, jacobian) -> np.ndarray:
        """J M F (K, k) for J (K, 3 + 6 N), an ndarray or scipy.sparse: over the sphere's columns
        and those of the fibres J touches."""
        n, k = self.stresslets.shape
        if jacobian.shape[0] == 0:
            return np.zeros((0, k))
        if hasattr(jacobian, "indices"):                        # CSR
            jacobian = jacobian.tocsr()
            used = np.unique((jacobian.indices[jacobian.indices >= 3] - 3) // 6)
        else:
            used = np.flatnonzero(np.any(np.asarray(jacobian)[:, 3:].reshape(len(jacobian), n, 6) != 0.0, axis=(0, 2)))
        columns = np.concatenate([np.arange(3), (3 + 6 * used[:, None] + np.arange(6)).ravel()])
        part = jacobian[:, columns]
        product = part @ self.rows(used)
        return np.asarray(product.toarray() if hasattr(product, "toarray") else product)

    def __rmatmul__(self, jacobian) -> np.ndarray:
        return self.left_product(jacobian)


class Hydrodynamic:
    """The mobility with long-range hydrodynamic interactions (2.5)-(2.18): every fibre moves.

    Implements the engine's mobility interface (tfibre.mobility): `movers` are all fibres,
    every velocity depends on every force (`coupled`), the free velocity is the motion of the
    whole suspension under the sphere's weight, and `apply` is the Schur complement of the
    stresslets described above. Lengths in L (L = 1), forces divided by the viscosity.

    Per configuration (cached: the arrays are compared with those of the last computation)
    the pair integrals of every ordered pair are computed once, keeping their stresslet
    columns, and the stresslet block is LU-factored; the force and torque columns of a fibre
    are computed when a contact force acts on it. `refresh` > 0 [L]: a fibre's pair
    integrals (its row and column) are computed again only once its centre or direction
    has changed by more than that (max norm) since they last were, and the stresslets are
    solved by GMRES on the last LU (0: every pair at every configuration, the paper's
    method). The sphere-fibre integrals are always current. `refresh_bands` B > 0 scales the
    centre threshold with distance: a fibre's pairs with centres 2^k to 2^(k+1) L apart (k < B;
    the first band from 0, the last beyond 2^B) are recomputed once it moved refresh 2^k (or
    turned refresh) since they were, so a pair's block changes by about refresh relative to
    itself at every distance (0: one band, the threshold refresh at every distance).
    `intervals` (near, far) and `near_distance` [L]: Simpson's rule of section 2.4; `outer`:
    "auto" (graded rule for nearly touching pairs) or "simpson" (the paper's everywhere).
    `far_distance` > 0 [L]: pairs with centres further apart are point multipoles (a force,
    rotlet and stresslet at each centre; 0: none, the paper's method).
    `threads`: BLAS threads of the stresslet block's products, solves and LU (see apply_operator).
    The drift projection uses `projection`, the isolated-body mobility (any positive
    metric corrects drift; it moves only the bodies in contact).
    """

    def __init__(self, aspect_ratio: float, sphere_diameter: float, fibre_count: int,
                 intervals: Sequence[int] = PAPER_INTERVALS, near_distance: float = 1.0,
                 outer: str = "auto", refresh: float = 0.0, kernel: bool = True,
                 tolerance: float = None, far_distance: float = 0.0, refresh_bands: int = 0,
                 threads: int = 1):
        from .mobility import IsolatedBodies, fibre_rotational_mobility, fibre_translational_mobility, \
            sphere_mobility, sphere_weight
        if outer not in OUTER_RULES:
            raise ValueError(f"outer must be one of {OUTER_RULES}, not {outer!r}")
        self.translational = fibre_translational_mobility(aspect_ratio)
        self.rotational = fibre_rotational_mobility(aspect_ratio)
        self.stretching = 2.0 * self.rotational               # 6 log(2r)/pi, E per S
        self.sphere = sphere_mobility(sphere_diameter)
        self.weight = sphere_weight(sphere_diameter)
        self.radius = 0.5 * sphere_diameter
        self.fibre_count = fibre_count
        self.intervals = tuple(int(v) for v in intervals)
        self.near_distance = float(near_distance)
        self.outer = outer
        self.refresh = float(refresh)
        self.far_distance = float(far_distance)
        self.refresh_bands = int(refresh_bands)
        self.threads = int(threads)            # BLAS threads of the stresslet block's products, solves, LU
        self.kernel = kernel
        self.tolerance = STRESSLET_TOLERANCE if tolerance is None else float(tolerance)
        self.projection = IsolatedBodies(aspect_ratio, sphere_diameter, fibre_count, rule="all")
        self._all = np.arange(fibre_count, dtype=np.int64)
        self._configuration = None         # (sphere, centres, directions) of the cached arrays
        self._pairs_at = None              # (B + 1, N, 3) centres, directions at which each fibre's pairs of each
                                           # distance band were computed
        self._stresslet_factor = None
        self._fresh_sweeps = None          # GMRES iterations of the first solve on the last LU
        self._stale_sweeps = 0             # iterations beyond those since (_age)
        self._force_cache = {}             # source fibre -> its (N, 7, 6) force columns (see _update)
        self._force_used = set()           # sources whose columns were used at this configuration
        self._free_columns = None          # the free velocity's parts at the cached configuration
        self._free = None                  # and the vector (free_velocity)
        self.pair_computations = 0         # how often pair integrals were computed (all or some fibres)
        self.pair_blocks = 0               # pair blocks computed in all
        self.factorizations = 0            # LU factorizations of the stresslet block
        self.refinement_sweeps = 0         # most GMRES iterations one stresslet solve took (the summary's name)
        self.pair_seconds = 0.0            # wall time in pair integrals [s]

    # -- the interface
    def movers(self, state, cluster: np.ndarray) -> np.ndarray:
        """Every fibre moves in the disturbance flow."""
        return self._all

    def coupled(self, movers: np.ndarray, touched: np.ndarray) -> np.ndarray:
        """Every mover's velocity depends on every contact force."""
        return movers

    def free_velocity(self, state, bodies: np.ndarray) -> np.ndarray:
        """(3 + 6 N,) the motion under the sphere's weight alone: the sphere falls, the fibres
        move in its disturbance and their stresslets' flows (computed with the configuration's
        first `apply`, see there)."""
        free = self.free_operator(state, bodies)
        if self._free is None:
            with blas_threads(self.threads):                 # as in apply
                self._free = free @ np.ones(1)
        return self._free.copy()

    def free_operator(self, state, bodies: np.ndarray) -> HydrodynamicColumns:
        """The free velocity as a one-column HydrodynamicColumns: the contact solve takes the
        contact bodies' rows of it (`left_product`) and the step's velocity in one pass over
        the stresslet rates with the contact forces' (`plus`), where the full vector
        (free_velocity) would cost a pass of its own (9 GB at N = 13,824)."""
        if len(bodies) != self.fibre_count:
            raise ValueError("the hydrodynamic mobility acts on all fibres at once")
        with blas_threads(self.threads):                    # as in apply
            self._update(state)
        if self._free_columns is None:
            self.apply_operator(state, bodies, np.zeros((3 + 6 * len(bodies), 0)))
        return self._free_columns

    def apply(self, state, bodies: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """M F for generalized forces F (3 + 6 N, k) = (F_sph; per fibre sum N, sum lambda N),
        with the stresslets eliminated; returns (3 + 6 N, k) = (U_sph; per fibre xdot, pdot):
        apply_operator's columns in full."""
        return self.apply_operator(state, bodies, forces).toarray()

    def apply_operator(self, state, bodies: np.ndarray, forces: np.ndarray) -> HydrodynamicColumns:
        """M F as a HydrodynamicColumns (constraints.assemble takes it where a mobility has it):
        the contact solve then reads the N x 6 N stresslet rates twice a step, for the free
        velocity and for the velocities of its forces, one column each.

        The first call at a configuration also computes the free velocity (the weight's column)
        and keeps it: the contact solve asks for both at every step, and one GMRES over
        k + 1 columns reads the N x N array once per iteration for all of them.

        BLAS and LAPACK run on `threads` threads here (numerics.hydro_blas_threads, default one:
        the products, solves and LU of the stresslet block): with the machine's second core busy
        (a sweep's other worker), OpenBLAS's second thread made the N x N product of the stresslet
        solve 5 times slower (13.8 against 2.4 ms at N = 2,304), on an idle machine it halves it;
        one thread also keeps the rounding, and so the run, independent of the machine's core
        count (with more, the rounding depends on the count)."""
        if len(bodies) != self.fibre_count:
            raise ValueError("the hydrodynamic mobility acts on all fibres at once")
        with blas_threads(self.threads):
            self._update(state)
            if self._free_columns is None:
                weight = np.zeros((3 + 6 * self.fibre_count, 1))
                weight[2, 0] = -self.weight
                both = self._columns(state, np.concatenate([np.asarray(forces, np.float64), weight], axis=1))
                k = both.shape[1] - 1
                self._free_columns = HydrodynamicColumns(both.sphere[:, k:], both.direct[:, :, k:],
                                                         both.stresslets[:, k:], both.flow, both.directions,
                                                         self.threads)
                self.last_stresslets = both.stresslets[:, :k]
                return HydrodynamicColumns(both.sphere[:, :k], both.direct[:, :, :k], both.stresslets[:, :k],
                                           both.flow, both.directions, self.threads)
            return self._columns(state, forces)

    def _columns(self, state, forces: np.ndarray) -> HydrodynamicColumns:
        n, k = self.fibre_count, forces.shape[1]
        p = state.directions
        blocks = forces[3:].reshape(n, 2, 3, k)
        force, moment = blocks[:, 0], blocks[:, 1]                       # (N, 3, k)
        torque = np.cross(p[:, :, None], moment, axis=1)                 # T = p ^ sum lambda N
        sphere_force = forces[0:3]
        sources = np.flatnonzero(np.any(force != 0.0, axis=(1, 2)) | np.any(torque != 0.0, axis=(1, 2)))
        # direct rates (U, omega, E) of every fibre (N, 7, k) and the sphere's velocity (3, k)
        rates = np.einsum("nij,jk->nik", self._sphere_to_fibre, sphere_force)
        sphere = self.sphere * sphere_force
        ft = np.concatenate([force, torque], axis=1)                     # (N, 6, k)
        self._compute_force_columns(sources)
        for beta in sources:              # a gemm over the columns that load beta (a contact's: one or two)
            loads = np.flatnonzero(np.any(ft[beta] != 0.0, axis=0))
            rates[:, :, loads] += (self._force_cache[int(beta)].reshape(7 * n, 6) @ ft[beta][:, loads]).reshape(n, 7, -1)
            sphere += self._fibre_to_sphere[beta][:, :6] @ ft[beta]
        pp = p[sources, :, None] * p[sources, None, :]
        rates[sources, 0:3] += self.translational * (force[sources] + pp @ force[sources])
        rates[sources, 3:6] += self.rotational * (torque[sources] - pp @ torque[sources])
        # rigidity: stresslets S with E = 0, (2.11) for all fibres together
        stresslet = self._stresslets(rates[:, 6])
        sphere += self._fibre_to_sphere[:, :, 6].T @ stresslet
        self.last_stresslets = stresslet
        return HydrodynamicColumns(sphere, rates[:, :6], stresslet, self._stresslet_rates, p.copy(),
                                   self.threads)

    def __getstate__(self) -> dict:
        """What a checkpoint keeps: no cached integrals that the next configuration recomputes
        anyway (all of them at refresh 0; at refresh > 0 the pair integrals, the force columns
        kept and the LU they are refined on stay, since later steps depend on them), so a resumed run is the same bit for
        bit and its checkpoint small.

        This object forgets its configuration too (its next call recomputes that
        configuration's arrays, as the restored copy's does): a recomputed column and a cached
        one can differ in the last bit, since a GMRES solve's rounding depends on the columns
        solved with it (the first call at a configuration solves the weight's column with the
        forces', a later one only the forces'; measured with NumPy 2.4.6 and SciPy 1.17.1,
        whose OpenBLAS getrs gives other bits for 3 right-hand sides than for the first 3 of 4).
        So a run that goes on after a checkpoint and one resumed from it stay the same bit for
        bit. (A checkpoint falls after a step that moved the sphere, whose configuration is new
        to both, except one written on SIGINT or SIGTERM after a zero-length step.)"""
        self._configuration, self._free_columns, self._free = None, None, None
        if self.refresh == 0.0:
            self._force_cache, self._force_used = {}, set()
        state = dict(self.__dict__)
        for name in ("_sphere_to_fibre", "_fibre_to_sphere"):
            state.pop(name, None)
        if self.refresh == 0.0:
            state.update(_pairs_at=None, _stresslet_factor=None)
            for name in ("_stresslet_rates", "_stresslet_matrix"):
                state.pop(name, None)
        return state

    def summary(self) -> dict:
        """The summary's "hydrodynamics" section: how often pair integrals were computed
        (for all fibres or some), the pair blocks in all, LU factorizations of the stresslet
        block, the most GMRES iterations of one stresslet solve, wall time in pair integrals."""
        return {"pair_computations": self.pair_computations, "pair_blocks": self.pair_blocks,
                "stresslet_factorizations": self.factorizations,
                "refinement_sweeps_max": self.refinement_sweeps, "pair_seconds": self.pair_seconds}

    # -- the integrals of a configuration
    def _update(self, state) -> None:
        current = (state.sphere_position, state.centres, state.directions)
        if self._configuration is not None and all(np.array_equal(a, b) for a, b in zip(current, self._configuration)):
            return
        self._configuration = tuple(np.array(v, dtype=np.float64) for v in current)
        self._free_columns, self._free = None, None
        x, p = self._configuration[1], self._configuration[2]
        self._sphere_blocks(self._configuration[0], x, p)
        if self._pairs_at is None or self.refresh == 0.0:
            self._force_cache, self._force_used = {}, set()
            self._pair_integrals(x, p, np.arange(len(x)))
            return
        # band k is due once the fibre's centre moved refresh 2^k, or it turned refresh, since
        # that band's pairs were computed (a far pair changes as move / distance, but as the turn)
        shift = self.refresh * 2.0 ** np.arange(self.refresh_bands + 1)[:, None]
        due = ((np.max(np.abs(x[None] - self._pairs_at[0]), axis=2) > shift)
               | (np.max(np.abs(p[None] - self._pairs_at[1]), axis=2) > self.refresh))
        masks = np.sum(due * (1 << np.arange(self.refresh_bands + 1))[:, None], axis=0)
        moved = np.flatnonzero(masks)
        self._refresh_force_columns(x, p, moved)
        if moved.size:
            self._pair_integrals(x, p, moved, masks[moved])

    def _refresh_force_columns(self, x, p, moved: np.ndarray) -> None:
        """Keep the force columns of the sources used at the last configuration, under the
        refresh rule of the stresslet columns (they are the same pair integrals): a source
        due in any band is computed again in full when next used, and in a kept column the
        rows of the fibres due in any band are computed again now (every band: as often as
        the stresslet columns or more). Columns not used at the last configuration are
        dropped (4.6 MB each at N = 13,824)."""
        due = set(moved.tolist())
        kept = {beta: column for beta, column in self._force_cache.items()
                if beta in self._force_used and beta not in due}
        self._force_cache, self._force_used = kept, set()
        if not kept or not moved.size:
            return
        sources = np.fromiter(kept, np.int64)
        blocks = self._force_blocks(x, p, np.tile(moved, len(sources)), np.repeat(sources, len(moved)))
        for slot, beta in enumerate(sources.tolist()):
            kept[beta][moved] = blocks[slot * len(moved):(slot + 1) * len(moved)]

    def _sphere_blocks(self, sphere, x, p) -> None:
        """K, L of (2.13) as (N, 7, 3) rows (U, omega, E) per unit sphere force, and their
        transposes, the Faxen terms (2.16), (2.18): (N, 3, 7) sphere velocity per (F, T, S)."""
        n = len(x)
        h0, h1 = sphere_line(np.broadcast_to(sphere, x.shape) - x, p, 0.5, self.radius) if n else \
            (np.zeros((0, 3, 3)), np.zeros((0, 3, 3)))
        w = 12.0 * h1                                                     # (12/L^3) int s H ds
        omega = np.cross(p[:, :, None], w, axis=1)                        # p ^ W, column by column
        stretch = np.einsum("ni,nij->nj", p, w)[:, None, :]
        self._sphere_to_fibre = np.concatenate([h0, omega, stretch], axis=1)
        self._fibre_to_sphere = np.transpose(self._sphere_to_fibre, (0, 2, 1)).copy()

    def _pair_integrals(self, x, p, fibres: np.ndarray, bands: np.ndarray = None, factor: bool = True) -> None:
        """Stresslet columns of the ordered pairs with a fibre of `fibres` (sorted) in either
        place, at the current configuration, restricted to the distance bands of that fibre's
        bit mask in `bands` (None: all; see refresh_bands); all pairs when `fibres` is
        everyone, and then the stresslet block is factored again (unless `factor` is False: a
        benchmark of the pair integrals alone)."""
        n = len(x)
        everyone = len(fibres) == n and bands is None
        mine = np.full(len(fibres), (1 << (self.refresh_bands + 1)) - 1) if bands is None else bands
        if everyone:
            self._pairs_at = (np.repeat(x[None], self.refresh_bands + 1, axis=0),
                              np.repeat(p[None], self.refresh_bands + 1, axis=0))
            self._stresslet_rates = np.zeros((n, 6, n))       # (U, omega) of alpha per S of beta
            self._stresslet_matrix = np.zeros((n, n))         # A_SS: E of alpha per S of beta
            self._stresslet_matrix[np.arange(n), np.arange(n)] = self.stretching   # the self term
        else:
            for band in range(self.refresh_bands + 1):
                due = fibres[(mine >> band) & 1 == 1]
                self._pairs_at[0][band, due] = x[due]
                self._pairs_at[1][band, due] = p[due]
        self.pair_computations += 1
        masks = np.zeros(n, np.int64)                  # per fibre: the bands this refresh computes
        masks[fibres] = mine
        started = time.perf_counter()
        if self.kernel:
            self._pair_columns_in_place(x, p, fibres, masks)
        else:
            self._pair_columns_by_batch(x, p, fibres, masks)
        self.pair_seconds += time.perf_counter() - started
        if factor and (everyone or self._stresslet_factor is None):
            self._factor()

    def _bands_of(self, squared: np.ndarray) -> np.ndarray:
        """Distance band of centre separations sqrt(`squared`) [L]: k for [2^k, 2^(k+1)) (0 below
        2 L), refresh_bands beyond 2^refresh_bands L (as kernels.stresslet_pair_columns)."""
        band = np.zeros(np.shape(squared), np.int64)
        edge = 4.0
        for _ in range(self.refresh_bands):
            band += squared >= edge
            edge *= 4.0
        return band

    def _wanted(self, x, a, b, masks, row_pass: np.ndarray) -> np.ndarray:
        """Which ordered pairs (a, b) this refresh computes: a row pair (a refreshed) when its band
        is one of a's; a column pair (b refreshed) when its band is one of b's and not one of a's
        (a's own row pass has it)."""
        d = x[a] - x[b]
        bit = 1 << self._bands_of(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1] + d[:, 2] * d[:, 2])
        return (a != b) & np.where(row_pass, (masks[a] & bit) != 0,
                                   ((masks[b] & bit) != 0) & ((masks[a] & bit) == 0))

    def _pair_columns_by_batch(self, x, p, fibres: np.ndarray, masks: np.ndarray) -> None:
        """The stresslet columns of the pairs a refresh computes (_wanted), by _blocks_for_pairs
        in batches (the NumPy reference, kernel=False)."""
        n = len(x)
        chunk = max(1, 100_000 // max(n, 1))                              # fibres per batch
        for start in range(0, len(fibres), chunk):
            batch = fibres[start:start + chunk]
            # rows: alpha in the batch, every beta; columns: beta in the batch, every alpha
            a = np.concatenate([np.repeat(batch, n), np.tile(np.arange(n), len(batch))])
            b = np.concatenate([np.tile(np.arange(n), len(batch)), np.repeat(batch, n)])
            row_pass = np.arange(len(a)) < len(batch) * n
            keep = self._wanted(x, a, b, masks, row_pass)
            a, b = a[keep], b[keep]
            blocks = _blocks_for_pairs(x[a], p[a], x[b], p[b], self.intervals, self.near_distance,
                                       self.outer, self.kernel, self.far_distance, first_column=6)
            self.pair_blocks += len(a)
            self._stresslet_rates[a, :, b] = blocks[:, :6, 0]
            self._stresslet_matrix[a, b] = blocks[:, 6, 0]   # in place: alpha != beta here

    def _pair_columns_in_place(self, x, p, fibres: np.ndarray, masks: np.ndarray) -> None:
        """The same by the Taichi kernel kernels.stresslet_pair_columns, which writes the stresslet
        arrays in place; then the pairs it leaves to NumPy: nearly touching segments (the
        graded rule of outer="auto") and pairs with a Simpson node on the other fibre."""
        from tfibre import kernels                               # lazy: Taichi only on first use
        n = len(x)
        left_alpha, left_beta, computed = kernels.stresslet_pair_columns_into(
            x, p, fibres, self.intervals, self.near_distance, self.far_distance,
            self._stresslet_rates, self._stresslet_matrix, bands=masks[fibres], band_count=self.refresh_bands)
        self.pair_blocks += computed
        graded_alpha = graded_beta = np.zeros(0, np.int64)
        near = fibres[(masks[fibres] & 1) == 1]        # pairs within 1 + GRADED_GAP L lie in band 0
        if self.outer == "auto" and len(near):
            found = []
            chunk = max(1, 2_000_000 // max(n, 1))
            for start in range(0, len(near), chunk):
                offset = x[near[start:start + chunk]][:, None, :] - x[None, :, :]
                rows, others = np.nonzero(np.einsum("rjk,rjk->rj", offset, offset) < (1.0 + GRADED_GAP) ** 2)
                found.append((near[start + rows], others))
            mine = np.concatenate([f for f, _ in found])
            others = np.concatenate([o for _, o in found])
            keep = mine != others
            mine, others = mine[keep], others[keep]
            outside = (masks[others] & 1) == 0           # (j, f) is f's column unless j's row pass has it
            alpha = np.concatenate([mine, others[outside]])
            beta = np.concatenate([others, mine[outside]])
            close = segment_closest_points(x[alpha], p[alpha], x[beta], p[beta], 0.5)[2] < GRADED_GAP
            graded_alpha, graded_beta = alpha[close], beta[close]
            if len(graded_alpha):
                blocks = pair_mobility(x[graded_alpha], p[graded_alpha], x[graded_beta], p[graded_beta],
                                       self.intervals, near_distance=self.near_distance, outer="graded")[:, :, 6]
                self._stresslet_rates[graded_alpha, :, graded_beta] = blocks[:, :6]
                self._stresslet_matrix[graded_alpha, graded_beta] = blocks[:, 6]
        if len(left_alpha):
            graded = set(zip(graded_alpha.tolist(), graded_beta.tolist()))
            keep = np.array([(a, b) not in graded for a, b in zip(left_alpha.tolist(), left_beta.tolist())], bool)
            left_alpha, left_beta = left_alpha[keep], left_beta[keep]
            counts = _interval_counts(x[left_alpha], x[left_beta], self.intervals, self.near_distance)
            for count in np.unique(counts):
                pick = counts == count
                a, b = left_alpha[pick], left_beta[pick]
                blocks = pair_mobility(x[a], p[a], x[b], p[b], int(count), near_distance=self.near_distance,
                                       outer="simpson")[:, :, 6]
                self._stresslet_rates[a, :, b] = blocks[:, :6]
                self._stresslet_matrix[a, b] = blocks[:, 6]

    def _factor(self, dtype=np.float32) -> None:
        """LU of the stresslet block, in single precision unless `dtype` says otherwise: the
        preconditioner of the float64 GMRES in _stresslets (mixed precision, as LAPACK's
        dsgesv does it by refinement; half the memory and time of a float64 LU)."""
        n = len(self._stresslet_matrix)
        with warnings.catch_warnings():          # a singular LU shows in the GMRES residual
            warnings.simplefilter("ignore", scipy.linalg.LinAlgWarning)
            self._stresslet_factor = scipy.linalg.lu_factor(self._stresslet_matrix.astype(dtype), overwrite_a=True,
                                                            check_finite=False) if n else None
        self.factorizations += 1
        self._fresh_sweeps = None                # the iterations of the first solve on it (the baseline)
        self._stale_sweeps = 0                   # iterations beyond the baseline since it was made

    def _lu_solve(self, rhs: np.ndarray) -> np.ndarray:
        """(N, k) float64: the last LU applied to `rhs`, one getrs for all columns from
        MULTIPLE_RHS_FROM on, else column by column (single precision, one thread: two
        right-hand sides cost twice one, 0.19 against 0.096 s at N = 13,824, but 8 only
        0.24 s; at N = 2,304: 6 and 9 against 3 ms for 1)."""
        dtype = self._stresslet_factor[0].dtype
        if rhs.shape[1] >= MULTIPLE_RHS_FROM:
            return scipy.linalg.lu_solve(self._stresslet_factor, rhs.astype(dtype), check_finite=False).astype(np.float64)
        columns = [scipy.linalg.lu_solve(self._stresslet_factor, rhs[:, i].astype(dtype),
                                         check_finite=False) for i in range(rhs.shape[1])]
        return np.stack(columns, axis=1).astype(np.float64) if columns else np.zeros_like(rhs)

    def _stresslets(self, stretching: np.ndarray) -> np.ndarray:
        """S (N, k) with A_SS S = -stretching, to `tolerance` (numerics.hydro_tolerance) of |b|:
        flexible GMRES in float64 (_krylov), right-preconditioned by the last LU, which is
        single precision (_factor) and, while pair integrals are refreshed fibre by fibre, of
        an older A_SS. An iteration is one back-substitution and one float64 product with the
        current A_SS, as a sweep of iterative refinement (S += LU^-1 (b - A_SS S), this solve
        until session 26) is; refinement keeps only the last correction, GMRES the best
        combination of all of them, so it never needs more products for the same residual
        (the refined S lies in the space GMRES searches) and needs fewer on a stale LU. Only
        the number of iterations depends on the LU (2-3 after a fresh one). A column is
        iterated until its own residual meets the tolerance (of the largest |b|), so the later
        products read A_SS for fewer columns (one or two: a gemv each). The LU is made again
        when a solve does not converge in STRESSLET_SWEEPS iterations (or stagnates), and for
        the next solve once the iterations its age has cost, beyond those of its first solve,
        add up to the price of a new one (_stale_budget: the ski-rental rule, at most twice
        the best schedule's cost); a block too ill-conditioned for a single-precision LU (no
        convergence after a fresh one) is solved on a float64 LU."""
        rhs = -stretching
        if rhs.size == 0:
            return np.zeros_like(rhs)
        scale = max(float(np.max(np.abs(rhs))), np.finfo(float).tiny)
        solution = np.zeros_like(rhs)
        residual = rhs
        for attempt in range(3):                  # the last LU; a fresh one; a fresh float64 one
            iterations, error = self._krylov(residual, solution, self.tolerance * scale)
            if error <= self.tolerance * scale:
                self.refinement_sweeps = max(self.refinement_sweeps, iterations)
                self._age(iterations)
                return solution
            residual = rhs - narrow_product(self._stresslet_matrix, solution)   # go on from the best so far
            if attempt < 2:
                self._factor(np.float32 if attempt == 0 else np.float64)
        raise HydrodynamicError(f"the stresslet system (2.11) is singular or ill-conditioned: residual "
                                f"{error / scale:.2e} of the right-hand side after a fresh float64 LU and "
                                f"{STRESSLET_SWEEPS} GMRES iterations ({len(rhs)} fibres)")

    def _krylov(self, residual: np.ndarray, solution: np.ndarray, tolerance: float) -> tuple[int, float]:
        """Flexible GMRES (Saad 1993) for A_SS d = `residual` (N, k), its columns in lockstep,
        preconditioned on the right by the LU; adds d to `solution` (N, k) in place and returns
        (iterations, the largest max-norm residual of a column that did not meet `tolerance`,
        0 if all did).

        A column after j iterations: Z_j = LU^-1 V_j, A_SS Z_j = V_{j+1} H_j (Arnoldi, modified
        Gram-Schmidt), d = Z_j y with y minimizing |beta e_1 - H_j y| (beta = |r|). Its residual
        r - A_SS d = V_{j+1} (beta e_1 - H_j y) is formed from that relation, without another
        product: the relation holds to the rounding of the float64 products and projections
        (some j 1e-16 |r|, far below any tolerance), so the max norm tested is the true
        residual's (the tests check A_SS S + E directly). A column leaves once that meets
        `tolerance`; the others go on until all have, or until STRESSLET_SWEEPS iterations, or
        until one stagnates (its residual's 2-norm, which GMRES never raises, did not fall),
        and then each takes its best d so far."""
        n = residual.shape[0]
        live = np.flatnonzero(np.max(np.abs(residual), axis=0) > tolerance)   # columns above the tolerance
        if live.size == 0:
            return 0, 0.0
        m = STRESSLET_SWEEPS
        beta = np.linalg.norm(residual[:, live], axis=0)
        # V and Z of every live column, by slot (n, slots) an iteration, allocated as the
        # iterations go (a step with hundreds of contact columns: 0.1 GB each at N = 13,824)
        basis = [residual[:, live] / beta]
        steps = []
        hessenberg = np.zeros((m + 1, m, len(live)))
        slots = np.arange(len(live))                       # the slots still iterating
        last = beta.copy()                                 # 2-norm of each slot's residual
        for j in range(m):
            z = self._lu_solve(basis[j][:, slots])
            steps.append(np.zeros((n, len(live))))
            steps[j][:, slots] = z
            w = narrow_product(self._stresslet_matrix, z)
            del z
            for i in range(j + 1):
                h = np.einsum("ns,ns->s", basis[i][:, slots], w)
                hessenberg[i, j, slots] = h
                w -= basis[i][:, slots] * h
            h = np.linalg.norm(w, axis=0)
            hessenberg[j + 1, j, slots] = h
            basis.append(np.zeros((n, len(live))))
            basis[j + 1][:, slots] = w / np.where(h > 0.0, h, 1.0)      # h = 0: d is exact
            # the least-squares fits of all slots at once (tiny (j + 2) x (j + 1) problems)
            small = np.moveaxis(hessenberg[:j + 2, :j + 1, slots], 2, 0)
            target = np.zeros((len(slots), j + 2))
            target[:, 0] = beta[slots]
            fit = np.einsum("sij,sj->si", np.linalg.pinv(small), target)
            left = target - np.einsum("sij,sj->si", small, fit)
            sizes = np.linalg.norm(left, axis=1)
            errors = np.max(np.abs(sum(basis[i][:, slots] * left[:, i] for i in range(j + 2))), axis=0)
            done = errors <= tolerance
            stop = j == m - 1 or not np.all(sizes[~done] < last[slots[~done]])
            take = np.flatnonzero(done | stop)
            if take.size:
                solution[:, live[slots[take]]] += sum(steps[i][:, slots[take]] * fit[take, i] for i in range(j + 1))
            if stop or np.all(done):
                return j + 1, float(np.max(errors[~done], initial=0.0))
            last[slots] = sizes
            slots = slots[~done]
        return m, 0.0                                      # not reached: the last iteration stops

    def _age(self, sweeps: int) -> None:
        """Count a converged solve's iterations (`sweeps`) against the LU; factor again for the
        next solve once the iterations beyond its first solve's add up to _stale_budget."""
        if self._fresh_sweeps is None:
            self._fresh_sweeps, self._stale_sweeps = sweeps, 0
            return
        self._stale_sweeps += max(sweeps - self._fresh_sweeps, 0)
        if self._stale_sweeps >= _stale_budget(self.fibre_count):
            self._factor()

    def _compute_force_columns(self, sources: np.ndarray) -> None:
        """The (F, T) columns of the fibres `sources` not yet computed (at this configuration,
        or, with refresh > 0, kept from earlier ones: _refresh_force_columns), in one batch:
        (N, 7, 6) rates of every fibre per unit force and torque on the source (its own row
        zero: `apply` adds the self terms)."""
        self._force_used.update(int(b) for b in sources)
        missing = [int(b) for b in sources if int(b) not in self._force_cache]
        if not missing:
            return
        x, p = self._configuration[1], self._configuration[2]
        n = len(x)
        blocks = self._force_blocks(x, p, np.tile(np.arange(n), len(missing)), np.repeat(missing, n))
        for slot, beta in enumerate(missing):
            self._force_cache[beta] = blocks[slot * n:(slot + 1) * n].copy()

    def _force_blocks(self, x, p, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """(len(a), 7, 6): the rates (U, omega, E) of fibre a per unit force and torque on
        fibre b, pair by pair (zero where a = b: `apply` adds the self terms)."""
        off = a != b
        blocks = np.zeros((len(a), 7, 7))
        started = time.perf_counter()
        blocks[off] = _blocks_for_pairs(x[a[off]], p[a[off]], x[b[off]], p[b[off]], self.intervals,
                                        self.near_distance, self.outer, self.kernel, self.far_distance)
        self.pair_seconds += time.perf_counter() - started
        self.pair_blocks += int(np.count_nonzero(off))
        return blocks[:, :, :6].copy()


STRESSLET_TOLERANCE = 1e-12
"""Default largest stresslet residual |A_SS S + E| accepted, relative to max |E|
(numerics.hydro_tolerance)."""

STRESSLET_SWEEPS = 10
"""GMRES iterations on the last LU before the stresslet block is factored again."""

MULTIPLE_RHS_FROM = 3
"""Right-hand sides from which _lu_solve makes one getrs call for all (fewer: one each)."""


def _stale_budget(fibre_count: int) -> float:
    """The price of a stresslet LU in solve iterations (an N^2 product and back-substitutions,
    a few columns; measured as refinement sweeps, which cost the same): an LU is 2 N^3/3, an
    iteration some N^2, so the price grows with N, as
    N^0.7 / 13 over the sizes measured (one thread: 17 sweeps at N = 2,304, a 0.13 s LU against
    7.5 ms; 59 at 13,824, 27 s against 0.46 s); at least 2."""
    return max(2.0, fibre_count ** 0.7 / 13.0)


class HydrodynamicError(LCPError):
    """The stresslet system could not be solved (a singular configuration): the run stops
    with status solver_failed, as for a contact solve that does not converge."""
