"""Small-sphere asymptotic theory (sections 4.2, 5 and 7.3 of the paper).

A sphere of diameter sigma (radius a = sigma/2) falls through fixed, infinitely
thin fibres of length L, with d << a << L: it meets one fibre at a time, slides
round it without moving it, and carries on. Units: L = 1, U0 = 1 (an isolated
sphere's speed), time in L/U0; concentration is n L^3 (3-D) or n L^2
(monolayer); sphere_diameter is sigma/L; speed is U_s/U0.

Per collision with a fibre at angle theta to the vertical, first touched at
horizontal offset X0 from the fibre's vertical plane (x = X0/a):

    K(x)      = int_x^1 (1 - t^2)^(1/2) / t dt
              = artanh(s) - s,  s = (1 - x^2)^(1/2)               (4.3)
    dT        = a sin(theta) K(x)            extra time = lag     (4.2)
    delta_1   = a cos(theta) K(x)            along the fibre's horizontal projection
    delta_2   = a - X0                       across it

Collisions with (theta, X0) in (dOmega, dX0) occur per unit depth at the rate
n L |sin theta| dX0 P dOmega (cross-section 2 L a sin theta, P = 1/(4 pi)), so
an average over collisions per unit depth is

    <f> = 2 n L int_0^{pi/2} sin^2(theta) dtheta int_0^a f dX0.

Errata (derived here; the paper's quoted numbers 0.03475 and 0.1103 are right):
  (4.3)  printed closed form K = s + log x - log(1 - s) has the wrong sign on s;
         it equals the integral + 2 s. Correct: K = log((1 + s)/x) - s.
  (4.4)  integrand lacks the cross-section factor sin(theta); (4.5) has it.
  (5.4)  <r^2> and the first line of D_h carry a stray factor a (they are not
         dimensionally consistent); the second line should read
         (n U_s L pi / 32) int_0^a [4 (a - X0)^2 + a^2 K^2] dX0.
  (5.5)  at fixed time a delay dT puts the sphere U_s dT behind (it then moves
         on at U_s), not U0 dT, so D_v carries U_s^3/U0^2 rather than U_s
         (renewal theorem); the two agree at the paper's leading order U_s = U0.
  (7.4)  integrand tan(theta) should be sin^2(theta) tan(theta): the same
         logarithmic divergence, a finite part lower by n L^2 / (2 pi).
  (7.5)  the free fibre's turning cuts (7.4) off at pi/2 - theta ~ (9 sigma ln(2r)/L)^(1/2),
         not sigma/L: the logarithm's coefficient is n L^2 / (2 pi) (monolayer_free_drag).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

CATALAN = 0.915965594177219015054603514932384110774
"""Catalan's constant G = sum_k (-1)^k / (2k + 1)^2."""

BYPASS_INTEGRAL_MEAN = math.pi / 4
"""int_0^1 K(x) dx = int_0^1 (1 - t^2)^(1/2) dt = pi/4 (by parts)."""

BYPASS_INTEGRAL_SQUARE_MEAN = 2 * CATALAN - 1 / 3
"""int_0^1 K(x)^2 dx = 2 G - 1/3 = 1.49860 (twice by parts, then x = sin phi)."""

HORIZONTAL_DIFFUSIVITY_COEFFICIENT = math.pi * (4 / 3 + BYPASS_INTEGRAL_SQUARE_MEAN) / 256
"""D_h / (n L sigma^3 U_s) = pi (1 + 2 G) / 256 = 0.034753 (5.4)."""

VERTICAL_DIFFUSIVITY_COEFFICIENT = 3 * math.pi * BYPASS_INTEGRAL_SQUARE_MEAN / 128
"""D_v / (n L sigma^3 U_s^3 / U0^2) = 3 pi (2 G - 1/3) / 128 = 0.110343 (5.5)."""

# K(x) = artanh(s) - s = sum_{k>=0} s^(2k+3) / (2k+3); 30 terms reach float64
# rounding for s < 1/2, where the closed form would cancel.
_SERIES = 1.0 / (2.0 * np.arange(30) + 3.0)
_SERIES_BELOW = 0.5


def _array(name, value):
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a real number or array of them, got {value!r}") from None


def _require(name, value, ok, requirement):
    if not np.all(ok):
        bad = np.asarray(value)[~np.broadcast_to(ok, np.shape(value))]
        shown = bad.flat[0].item() if bad.size else value
        raise ValueError(f"{name} must be {requirement}, got {shown!r}")


def _finite(name, value, ok, requirement):
    value = _array(name, value)
    with np.errstate(invalid="ignore"):
        _require(name, value, np.isfinite(value) & ok(value), requirement)
    return value


def _nonnegative(name, value):
    return _finite(name, value, lambda v: v >= 0, "finite and >= 0")


def _positive(name, value):
    return _finite(name, value, lambda v: v > 0, "finite and > 0")


def _margin(margin):
    return _finite("margin", margin, lambda v: v >= 1, "finite and >= 1")


def _out(value):
    value = np.asarray(value, dtype=np.float64)
    return float(value) if value.ndim == 0 else value


def bypass_integral(x):
    """K(x) = int_x^1 (1 - t^2)^(1/2) / t dt = log((1 + s)/x) - s, s = (1 - x^2)^(1/2) (4.3).

    x = X0/a in (0, 1], dimensionless; K(1) = 0, K(x) = -log x + log 2 - 1 + O(x^2)
    as x -> 0. Corrected: the paper prints +s (its form is the integral + 2 s).
    """
    x = _finite("x", x, lambda v: (v > 0) & (v <= 1), "in (0, 1]")
    s = np.sqrt((1.0 - x) * (1.0 + x))
    s2 = s * s
    series = s * s2 * np.polyval(_SERIES[::-1], s2)
    closed = np.log1p(s) - np.log(x) - s
    return _out(np.where(s < _SERIES_BELOW, series, closed))


def _collision(offset, angle, sphere_diameter):
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    angle = _finite("angle", angle, lambda v: (v >= 0) & (v <= math.pi), "in [0, pi] (radians)")
    offset = _array("offset", offset)
    radius = 0.5 * sphere_diameter
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(offset) & (offset > 0) & (offset <= radius)
    _require("offset", np.broadcast_to(offset, np.broadcast(offset, radius).shape), ok,
             "in (0, sphere_diameter/2]")
    return offset, angle, radius


def bypass_time(offset, angle, sphere_diameter):
    """Extra time dT = a sin(theta) K(X0/a) / U0 to slide round one fixed fibre (4.2) [L/U0].

    offset: X0 in (0, a], horizontal distance of the sphere centre from the
    fibre's vertical plane at first contact [L]; angle: theta in [0, pi], fibre
    axis to vertical [rad]; sphere_diameter: sigma = 2a [L]. From (4.1): the
    downward speed is U0 (cos^2 + x^2 sin^2) and dX/dt = U0 x (1 - x^2)^(1/2) sin.
    Equals the vertical lag delta_v (in L) of section 5.
    """
    offset, angle, radius = _collision(offset, angle, sphere_diameter)
    return _out(radius * np.sin(angle) * bypass_integral(offset / radius))


def bypass_displacement(offset, angle, sphere_diameter):
    """Horizontal displacement (delta_1, delta_2) of the path by one collision (section 5) [L].

    delta_1 = a cos(theta) K(X0/a): along the horizontal projection of the fibre
    (the time integral of U0 sin cos (1 - x^2)); delta_2 = a - X0: away from the
    fibre's vertical plane. Arguments as in bypass_time.
    """
    offset, angle, radius = _collision(offset, angle, sphere_diameter)
    along = radius * np.cos(angle) * bypass_integral(offset / radius)
    return _out(along), _out(np.broadcast_to(radius - offset, np.shape(along)))


def small_sphere_collision_rate(concentration, sphere_diameter):
    """Fibres met per unit depth fallen, n int dOmega P 2 L a |sin theta| = pi n L sigma / 4 [1/L]."""
    concentration = _nonnegative("concentration", concentration)
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    return _out(math.pi * concentration * sphere_diameter / 4)


def small_sphere_drag(concentration, sphere_diameter):
    """C_d = 1 + (U0/H) sum dT = 1 + pi n L sigma^2 / 12 (4.5), (4.6); dimensionless.

    The collision average of dT: 2 n L a int sin^3 int_0^a K(X0/a) dX0
    = 2 n L a (2/3) (a pi/4) = n L a^2 pi / 3. Valid only in
    small_sphere_regime (fixed fibres, one at a time); beyond it this
    overestimates the drag (the paper's figure 9).
    """
    concentration = _nonnegative("concentration", concentration)
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    return _out(1.0 + math.pi * concentration * sphere_diameter**2 / 12)


def small_sphere_diffusivities(concentration, sphere_diameter, speed):
    """(D_h, D_v) of the sphere about its mean fall (5.4), (5.5) [L U0].

    speed: U_s/U0 > 0, the mean sedimentation speed (1/small_sphere_drag
    within this theory, or a measured value). Independent collisions at rate
    pi n L sigma/4 per depth, depth gained at U_s:
      D_h = (U_s/4) <delta_1^2 + delta_2^2> = pi (1 + 2G)/256 n L sigma^3 U_s,
            <r^2> = 4 D_h t (5.2);
      D_v = (U_s^3/2) <dT^2> = 3 pi (2G - 1/3)/128 n L sigma^3 U_s^3,
            <(z - U_s t)^2> = 2 D_v t (5.3).
    Corrected: the paper's (5.5) has U_s for U_s^3 (equal at its leading order
    U_s = U0): the time-of-flight variance per depth <dT^2> becomes a position
    variance at fixed time as U_s^3 <dT^2> (renewal theorem).
    """
    concentration = _nonnegative("concentration", concentration)
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    speed = _positive("speed", speed)
    scale = concentration * sphere_diameter**3
    return (_out(HORIZONTAL_DIFFUSIVITY_COEFFICIENT * scale * speed),
            _out(VERTICAL_DIFFUSIVITY_COEFFICIENT * scale * speed**3))


def small_sphere_regime(concentration, sphere_diameter, aspect_ratio, margin=3.0):
    """Whether 1/r << sigma/L << min(1, (n L^3)^(-1/2)) holds, each by a factor margin.

    That is margin/r <= sigma <= min(1, (n L^3)^(-1/2)) / margin: the sphere is
    thick against the fibres (d << a), small against them (a << L, so they do
    not move), and small against the fibre spacing (n L)^(-1/2) (one fibre at a
    time; section 4.2). Returns bool or a bool array (broadcast).
    """
    concentration = _nonnegative("concentration", concentration)
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    aspect_ratio = _positive("aspect_ratio", aspect_ratio)
    margin = _margin(margin)
    with np.errstate(divide="ignore"):
        upper = np.minimum(1.0, 1.0 / np.sqrt(concentration))
    ok = (margin / aspect_ratio <= sphere_diameter) & (sphere_diameter <= upper / margin)
    return bool(ok) if np.ndim(ok) == 0 else ok


# Monolayer (section 7.3): fibres and sphere centre in one vertical plane,
# orientations uniform in angle, n fibres per unit area.

def monolayer_bypass_time(distance, angle):
    """Extra time dT = s sin^2(theta) / cos(theta) to roll off a fixed fibre (section 7.3) [L/U0].

    distance: s in [0, 1], from the contact point down the fibre to its lower
    end [L]; angle: theta in [0, pi/2), fibre to vertical [rad]. The sphere
    slides at U0 cos(theta) for a time s / cos(theta) while descending
    s cos(theta), which free fall covers in s cos(theta).
    """
    distance = _finite("distance", distance, lambda v: (v >= 0) & (v <= 1), "in [0, 1] (fibre lengths)")
    angle = _finite("angle", angle, lambda v: (v >= 0) & (v < math.pi / 2), "in [0, pi/2) (radians)")
    return _out(distance * np.sin(angle) ** 2 / np.cos(angle))


def monolayer_delay(concentration, cutoff):
    """(U0/H) sum dT over fibres up to pi/2 - cutoff from vertical (7.4); dimensionless.

    = (n L^2/pi) int_0^{pi/2 - eps} sin^2 tan dtheta
    = (n L^2/pi) (-log sin(eps) - cos^2(eps)/2),  eps = cutoff in (0, pi/2].
    Rate per depth n sin(theta) ds dtheta (2/pi) over theta in [0, pi/2], s in
    [0, 1], times monolayer_bypass_time. Corrected: the paper's integrand is
    tan(theta); its divergence is the same, its finite part +n L^2/(2 pi).
    """
    concentration = _nonnegative("concentration", concentration)
    cutoff = _finite("cutoff", cutoff, lambda v: (v > 0) & (v <= math.pi / 2), "in (0, pi/2] (radians)")
    return _out(concentration / math.pi * (-np.log(np.sin(cutoff)) - 0.5 * np.cos(cutoff) ** 2))


def monolayer_drag(concentration, sphere_diameter):
    """C_d ~ 1 + (n L^2 / pi) log(L / sigma) (7.5), leading logarithm; dimensionless.

    concentration: n L^2 >= 0; sphere_diameter: sigma/L in (0, 1). The fibre
    turned by the sphere cuts (7.4) off at pi/2 - theta ~ sigma/L; the O(1)
    constant beside the logarithm is not determined (monolayer_delay gives it
    for an explicit cutoff). As printed; derived here, the cutoff is the square root
    of that and the coefficient half: monolayer_free_drag.
    """
    concentration = _nonnegative("concentration", concentration)
    sphere_diameter = _finite("sphere_diameter", sphere_diameter, lambda v: (v > 0) & (v < 1),
                              "in (0, 1) (fibre lengths)")
    return _out(1.0 + concentration / math.pi * np.log(1.0 / sphere_diameter))


# The divergence of (7.4) cut off by the fibre's turning (derived here; the paper states the cutoff
# pi/2 - theta ~ sigma/L without derivation). A free fibre nearly horizontal, tilt e (its +s end
# lower), the sphere on it at s from its centre: the sphere's weight 3 pi sigma presses it at s and
# turns it at de/dt = (3 ln(2r)/pi) (3 pi sigma) s = beta s (2.3), while the sphere slides along it
# at ds/dt = sin(e) ~ e. So s'' = beta s: with tau = beta^(1/2) t and e = beta^(1/2) E,
# s = s0 cosh(tau) + E0 sinh(tau), and the sphere leaves at |s| = 1/2 after tau_exit (closed form
# below), against the pinned fibre's (1/2 - s0)/e. The fibre's translation (compliance
# (3/4) sigma ln(2r) against the sphere's, section 2.5) changes the delay by O(beta^(1/2)).
# Matching this inner region (e ~ beta^(1/2)) to the pinned delay (7.4) outside it:
#     (C_d - 1)/(n L^2) = (1/pi) [ (1/2) log(1/beta) - 1/2 + c ] + o(1),
#     c = lim_{E -> inf} [ int_{-E}^{E} dE0 int_{-1/2}^{1/2} ds0 tau_exit(s0, E0) - log E ] = 3/2 + log 2
# (-1/2 is the finite part of the corrected (7.4), monolayer_delay; c was found by quadrature to 13
# digits, tests/test_theory.py). The logarithm's coefficient is n L^2/(2 pi), half of (7.5)'s: the
# cutoff is pi/2 - theta ~ (9 (sigma/L) ln(2r))^(1/2), not sigma/L.

MONOLAYER_TURN_CONSTANT = 1.5 + math.log(2.0)


def monolayer_turn_rate(sphere_diameter, aspect_ratio):
    """beta = 9 (sigma/L) ln(2r) [(U0/L)^2]: a free fibre's tilt rate per unit distance of the sphere from its centre.

    A sphere of weight 3 pi sigma (U0 = 1) resting at s from the centre of a nearly horizontal
    free fibre turns it at de/dt = beta s, by the rotational mobility 3 ln(2r)/pi (2.3).
    """
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    aspect_ratio = _finite("aspect_ratio", aspect_ratio, lambda v: v > 0.5, "> 1/2")
    return _out(9.0 * sphere_diameter * np.log(2.0 * aspect_ratio))


def monolayer_turn_exit_time(position, tilt):
    """tau_exit: scaled time for s'' = s from s(0) = position, s'(0) = tilt to |s| = 1/2; dimensionless.

    tau_exit = log((1/2 + D) / |s0 + E0|),  D = (1/4 - s0^2 + E0^2)^(1/2),
    from s = A e^tau + B e^-tau with A = (s0 + E0)/2, B = (s0 - E0)/2 (the larger root of
    A x^2 -+ x/2 + B = 0, x = e^tau, for the end A's sign leads to). position in [-1/2, 1/2]
    [L]; tilt E0 = e0 / beta^(1/2). Times beta^(-1/2) it is the time [L/U0] a small sphere
    stays on a nearly horizontal free fibre (monolayer_turn_rate); infinite at s0 = -E0.
    """
    position = _finite("position", position, lambda v: np.abs(v) <= 0.5, "in [-1/2, 1/2] (fibre lengths)")
    tilt = _finite("tilt", tilt, lambda v: np.ones_like(v, bool), "finite")
    root = np.sqrt(0.25 - position**2 + tilt**2)
    lead = np.abs(position + tilt)
    # (1/2 + D)/|u| - 1 with D - |u| = (1/4 - 2 s0 u)/(D + |u|), u = s0 + E0: no cancellation at large E0
    with np.errstate(divide="ignore", invalid="ignore"):
        excess = (0.5 + (0.25 - 2.0 * position * (position + tilt)) / (root + lead)) / lead
        return _out(np.where(lead == 0.0, np.inf, np.log1p(excess)))


def monolayer_free_drag(concentration, sphere_diameter, aspect_ratio):
    """C_d ~ 1 + (n L^2/pi) [ (1/2) log(1/beta) - 1/2 + c ] for free fibres, beta << 1; dimensionless.

    beta = monolayer_turn_rate (9 sigma ln(2r)), c = MONOLAYER_TURN_CONSTANT = 3/2 + log 2, so
    C_d - 1 = (n L^2/(2 pi)) [log(4 / beta) + 2]: (7.5) with half its coefficient and its constant
    (the derivation is above). First order in n L^2; valid when beta << 1 (sigma/L << 1/(9 ln 2r)).
    """
    concentration = _nonnegative("concentration", concentration)
    beta = monolayer_turn_rate(sphere_diameter, aspect_ratio)
    return _out(1.0 + concentration / math.pi * (0.5 * np.log(1.0 / beta) - 0.5 + MONOLAYER_TURN_CONSTANT))


def monolayer_regime(concentration, sphere_diameter, aspect_ratio, margin=3.0):
    """Whether 1/r << sigma/L << 1 and n L^2 << 1 hold, each by a factor margin (section 7.3).

    margin/r <= sigma <= 1/margin and n L^2 <= 1/margin: a sphere thick against
    the fibres, small against them, in a monolayer dilute enough that it meets
    one fibre at a time. Returns bool or a bool array (broadcast). The free-fibre
    asymptote monolayer_free_drag needs more: beta = monolayer_turn_rate << 1,
    sigma << 1/(9 ln 2r) (0.02 L at r = 100).
    """
    concentration = _nonnegative("concentration", concentration)
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    aspect_ratio = _positive("aspect_ratio", aspect_ratio)
    margin = _margin(margin)
    ok = ((margin / aspect_ratio <= sphere_diameter) & (sphere_diameter <= 1.0 / margin)
          & (concentration <= 1.0 / margin))
    return bool(ok) if np.ndim(ok) == 0 else ok


def pinned_fibre_slide_time(sphere_diameter, angle):
    """Time [L/U0] a sphere takes to slide round a pinned, infinitely thin horizontal fibre.

    Frictionless and without hydrodynamics the sphere moves at the part of its
    free-fall velocity U0 tangential to the contact: with theta the angle of
    the contact normal from the vertical and R = sigma/2, d theta/dt = U0
    sin(theta) / R, so tan(theta/2) = tan(theta0/2) e^(U0 t/R). The normal force
    vanishes at theta = pi/2, where the sphere leaves: after
    R ln(1/tan(theta0/2)), from a first touch at theta0 = `angle` (the sphere
    dropped R sin(theta0) off the fibre's axis). Derived here; the paper is
    silent on it. tests/test_theory.py checks it against solve_ivp.
    """
    radius = 0.5 * _positive("sphere_diameter", sphere_diameter)
    angle = _finite("angle", angle, lambda a: (a > 0) & (a < 0.5 * np.pi), "in (0, pi/2) rad")
    return _out(radius * np.log(1.0 / np.tan(0.5 * angle)))


# Coulomb friction at a pinned fibre (section 6; issue 10, item 2). Derived here: the paper
# gives the friction law (6.1)-(6.4) but no single-contact solution, and is silent on the
# sphere's rotation. Model: no hydrodynamic interaction; the sphere (radius a = sigma/2) has
# translational mobility 1/(3 pi sigma) and rotational mobility 1/(pi sigma^3), weight
# W = 3 pi sigma (so U0 = 1), and is torque-free in the fluid, so the contact force F, applied
# at the sphere's material point -a n from its centre, turns it:
#     U = (W + F)/(3 pi sigma),  omega = (-a n) ^ F / (pi sigma^3).
# The fibre is an infinitely thin, pinned straight line; the contact is at the point of its
# axis nearest the centre, n points from there to the centre, and the sphere's contact point
# slips at v_slip = U + omega ^ (-a n) (the pinned fibre's material does not move).
# Sustained contact: n.U = 0 (the Stokes motion is first order, so only the velocity is
# constrained). Then n.v_slip = 0 and, for any tangential F_t,
#     v_slip = W_t/(3 pi sigma) + F_t (1/(3 pi sigma) + a^2/(pi sigma^3))
#            = W_t/(3 pi sigma) + 7 F_t/(12 pi sigma):
# the single contact's tangential mobility is isotropic, so the slip and the friction lie
# along the tangential part of gravity, |W_t| = 3 pi sigma sin(angle), with `angle` the tilt
# of the contact normal from the vertical, and N = -W.n = 3 pi sigma cos(angle).
#   sticking (6.1), (6.2) with chi_s = chi_d = chi: v_slip = 0 needs F_t = -(4/7) W_t, allowed
#     (6.3) while |F_t| <= chi N, i.e. tan(angle) <= 7 chi / 4; the sphere then rolls without
#     slip at V = (3/7) sin(angle) U0 (it is not held still: torque-free, it turns as fast as
#     the friction's torque drives it, omega = V/a), whatever sigma;
#   sliding (6.1), (6.4): F_t = -chi N along the slip, V = (sin - chi cos)(angle) U0,
#     omega = 3 chi cos(angle) U0/(2 sigma), slip speed (sin - 7 chi cos / 4)(angle) U0 > 0
#     exactly when tan(angle) > 7 chi / 4: the two regimes partition the angles and the state
#     is unique, V = max((3/7) sin, sin - chi cos)(angle) U0.
# Power (with mu = 1): W.U = 3 pi sigma |U|^2 + pi sigma^3 |omega|^2 + chi N |v_slip|, since
# the contact force's power on the rigid sphere, F.U + T.omega, equals F.v_slip = -chi N |v_slip|.

class PinnedContactMotion(NamedTuple):
    """Steady state of a sphere on one pinned fibre (see `inclined_fibre_motion`)."""

    regime: object           # "sticking" (rolls without slip) or "sliding"; str, or an array of them
    speed: object            # V = U.e, along the downhill tangent e [U0]
    angular_velocity: object  # omega.(n ^ e) [U0/L]; the other components vanish
    normal_force: object     # N = F.n >= 0 [viscosity L U0; the weight is 3 pi sigma]
    tangential_force: object  # F_t = F.e, <= 0 (friction points uphill) [viscosity L U0]
    slip_speed: object       # v_slip.e >= 0, zero when sticking [U0]


def _pinned_contact(sphere_diameter, angle, friction):
    sphere_diameter = _positive("sphere_diameter", sphere_diameter)
    angle = _finite("angle", angle, lambda v: (v >= 0) & (v < 0.5 * math.pi), "in [0, pi/2) rad")
    friction = _nonnegative("friction", friction)
    sin, cos = np.sin(angle), np.cos(angle)
    weight = 3 * math.pi * sphere_diameter
    sticking = 4 * sin <= 7 * friction * cos           # tan(angle) <= 7 chi/4, (6.3)
    normal = weight * cos
    tangential = np.where(sticking, -4 / 7 * weight * sin, -friction * normal)   # (6.2) / (6.4)
    speed = np.where(sticking, 3 / 7 * sin, sin - friction * cos)
    spin = -0.5 * sphere_diameter * tangential / (math.pi * sphere_diameter**3)
    slip = np.where(sticking, 0.0, sin - 1.75 * friction * cos)
    return sphere_diameter, angle, friction, sticking, speed, spin, normal, tangential, slip


def inclined_fibre_motion(sphere_diameter, angle, friction):
    """Motion of a sphere resting on a pinned fibre inclined at `angle` to the horizontal.

    sphere_diameter: sigma [L]; angle: beta in [0, pi/2) [rad]; friction: chi = chi_s = chi_d
    >= 0 (6.1). The sphere's centre is a = sigma/2 directly above the axis, in the fibre's
    vertical plane (an invariant plane by symmetry, but unstable to a sideways offset: that is
    `pinned_fibre_slide_time_with_friction` at theta -> 0). Contact-only model of the
    comment above: U = (W + F)/(3 pi sigma), omega = T/(pi sigma^3), torque-free sphere.
    With e the downhill fibre direction, n the upward normal in the vertical plane:

        N = 3 pi sigma cos(beta)
        sticking, tan(beta) <= 7 chi/4:  F_t = -(12/7) pi sigma sin(beta),
            V = (3/7) sin(beta), omega = 6 sin(beta)/(7 sigma) = V/a (rolls, no slip) (6.2), (6.3)
        sliding,  tan(beta) >  7 chi/4:  F_t = -chi N (6.4),
            V = sin(beta) - chi cos(beta), omega = 3 chi cos(beta)/(2 sigma),
            v_slip = sin(beta) - (7/4) chi cos(beta)

    Speeds in U0, omega in U0/L (about n ^ e, so the sphere rolls downhill), forces in
    viscosity L U0. Critical friction chi_c = (4/7) tan(beta) (`sticking_friction_threshold`),
    critical angle beta_c = atan(7 chi/4) (`sticking_angle_limit`); V is continuous there,
    (3/7) sin(beta_c). chi = 0 gives V = sin(beta), the part of U0 along the fibre. The rolling
    speed does not depend on sigma: rolling, the sphere's drag along e is
    3 pi sigma + pi sigma^3/a^2 = 7 pi sigma against the weight's 3 pi sigma sin(beta).
    Returns a PinnedContactMotion (regime, speed, angular_velocity, normal_force,
    tangential_force, slip_speed); broadcasts over arrays.
    """
    _, _, _, sticking, speed, spin, normal, tangential, slip = _pinned_contact(
        sphere_diameter, angle, friction)
    regime = np.where(sticking, "sticking", "sliding")
    return PinnedContactMotion(regime.item() if regime.ndim == 0 else regime, _out(speed), _out(spin),
                               _out(normal), _out(tangential), _out(slip))


def sticking_friction_threshold(angle):
    """chi_c = (4/7) tan(angle): a sphere on a pinned fibre whose contact normal is tilted
    `angle` [rad, in [0, pi/2)] from the vertical rolls without slip for chi >= chi_c, slides
    for chi < chi_c (`inclined_fibre_motion`); dimensionless."""
    angle = _finite("angle", angle, lambda v: (v >= 0) & (v < 0.5 * math.pi), "in [0, pi/2) rad")
    return _out(4 / 7 * np.tan(angle))


def sticking_angle_limit(friction):
    """beta_c = atan(7 chi/4) [rad]: the largest contact tilt at which friction chi >= 0 holds a
    sphere on a pinned fibre to rolling without slip (inverse of sticking_friction_threshold)."""
    friction = _nonnegative("friction", friction)
    return _out(np.arctan(1.75 * friction))


def friction_dissipation_rate(sphere_diameter, angle, friction):
    """Frictional dissipation chi N |v_slip| [viscosity L U0^2] of a sphere on a pinned fibre.

    = 3 pi sigma chi cos(angle) (sin(angle) - (7/4) chi cos(angle)) while sliding, 0 while
    sticking (tan(angle) <= 7 chi/4); >= 0. angle: tilt of the contact normal from the vertical
    (the fibre's inclination beta, or theta round a horizontal fibre). It closes the balance
    W.U = 3 pi sigma V^2 + pi sigma^3 omega^2 + chi N |v_slip| (`pinned_contact_power`).
    """
    _, _, friction, _, _, _, normal, _, slip = _pinned_contact(sphere_diameter, angle, friction)
    return _out(friction * normal * slip)


def pinned_contact_power(sphere_diameter, angle, friction):
    """(weight power W.U, translational 3 pi sigma |U|^2, rotational pi sigma^3 |omega|^2,
    frictional chi N |v_slip|) of a sphere on a pinned fibre [viscosity L U0^2].

    The first equals the sum of the other three (all >= 0): the contact force's power on the
    rigid sphere, F.U + ((-a n) ^ F).omega = F.v_slip, is minus the frictional dissipation.
    W.U = 3 pi sigma V sin(angle): 3 pi sigma (3/7) sin^2 sticking, 3 pi sigma sin (sin - chi cos)
    sliding. Arguments as in inclined_fibre_motion.
    """
    sphere_diameter, angle, friction, _, speed, spin, normal, _, slip = _pinned_contact(
        sphere_diameter, angle, friction)
    drag = 3 * math.pi * sphere_diameter
    return (_out(drag * speed * np.sin(angle)), _out(drag * speed**2),
            _out(math.pi * sphere_diameter**3 * spin**2), _out(friction * normal * slip))


def _round_fibre(sphere_diameter, angle, friction):
    radius = 0.5 * _positive("sphere_diameter", sphere_diameter)
    angle = _finite("angle", angle, lambda a: (a > 0) & (a < 0.5 * np.pi), "in (0, pi/2) rad")
    friction = _nonnegative("friction", friction)
    root = np.sqrt(1.0 + friction * friction)
    lag = np.arctan(friction)                 # sin - chi cos = root sin(theta - lag)
    start = np.maximum(angle, np.arctan(1.75 * friction))   # where sliding starts
    stick_time = 7 / 3 * radius * np.log(np.tan(0.5 * start) / np.tan(0.5 * angle))
    return radius, angle, friction, root, lag, start, stick_time


def pinned_fibre_slide_time_with_friction(sphere_diameter, angle, friction):
    """Time [L/U0] to get round a pinned horizontal fibre from theta0 = `angle` to pi/2, friction chi.

    The frictional `pinned_fibre_slide_time`: theta is the contact normal's angle from the
    vertical, in the plane normal to the fibre (sigma [L], angle in (0, pi/2) [rad], chi >= 0).
    Instant by instant this is `inclined_fibre_motion` with beta = theta (the same force and
    torque balance, the tangent now round the fibre), so a d theta/dt = V(theta) with
    V = max((3/7) sin, sin - chi cos)(theta) and a = sigma/2:
      sticking, theta < theta_c = atan(7 chi/4): the sphere pivots about the fibre (its
        material contact point stays on it), tan(theta/2) = tan(theta0/2) e^(3 t/(7 a));
      sliding, theta >= theta_c, with phi = atan(chi), k = (1 + chi^2)^(1/2):
        tan((theta - phi)/2) = tan((theta_s - phi)/2) e^(k t/a), friction opposing the slip
        (6.4), reaching pi/2, where N = 3 pi sigma cos(theta) vanishes and it leaves.
    Total, with theta_s = max(theta0, theta_c):
        T = (7 a/3) ln(tan(theta_s/2)/tan(theta0/2)) + (a/k) ln((k - chi)/tan((theta_s - phi)/2)),
    since tan((pi/2 - phi)/2) = k - chi = 1/(k + chi). chi = 0 gives pinned_fibre_slide_time
    bit for bit; T grows with chi towards (7/3) pinned_fibre_slide_time (rolling all the way).
    The sphere never sticks for ever: a torque-free sphere that sticks still rolls, at
    (3/7) sin(theta) U0, so T is finite for every theta0 > 0 and chi; it diverges only as
    theta0 -> 0 (like (7 a/3) ln(1/theta0) once theta0 < theta_c), the unstable rest above the axis.
    """
    radius, angle, friction, root, lag, start, stick_time = _round_fibre(sphere_diameter, angle, friction)
    slide_time = radius / root * np.log(1.0 / ((root + friction) * np.tan(0.5 * (start - lag))))
    return _out(stick_time + slide_time)


def pinned_fibre_angle_with_friction(sphere_diameter, angle, friction, time):
    """theta(t) [rad] of a sphere going round a pinned horizontal fibre with friction chi.

    The trajectory behind pinned_fibre_slide_time_with_friction (same arguments; time >= 0
    [L/U0] since first contact at theta0 = `angle`): pivoting (sticking) while theta <
    atan(7 chi/4), then sliding. Once the sphere has left (time >= the slide time) this
    returns pi/2, the angle at which it left.
    """
    radius, angle, friction, root, lag, start, stick_time = _round_fibre(sphere_diameter, angle, friction)
    time = _nonnegative("time", time)
    sticking = 2 * np.arctan(np.tan(0.5 * angle) * np.exp(3 * np.minimum(time, stick_time) / (7 * radius)))
    with np.errstate(over="ignore"):
        sliding = lag + 2 * np.arctan(np.tan(0.5 * (start - lag))
                                      * np.exp(root * np.maximum(time - stick_time, 0.0) / radius))
    theta = np.where(time <= stick_time, sticking, np.minimum(sliding, 0.5 * math.pi))
    return _out(theta)
