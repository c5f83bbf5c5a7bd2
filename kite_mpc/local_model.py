# Copyright 2026 kite_mpc developers
#
# Licensed under the Apache License, Version 2.0 (the "License");
# you may not use this file except in compliance with the License.
# You may obtain a copy of the License at
#
#     http://www.apache.org/licenses/LICENSE-2.0
#
# Unless required by applicable law or agreed to in writing, software
# distributed under the License is distributed on an "AS IS" BASIS,
# WITHOUT WARRANTIES OR CONDITIONS OF ANY KIND, either express or implied.
# See the License for the specific language governing permissions and
# limitations under the License.

"""
The paper's local model in path coordinates (d, eta2): eqs. (1)-(7), (10)-(15).

Every named expression of the model is defined here once and used by the guidance law,
the OCP (:mod:`kite_mpc.ocp`), the acceptance check and the evaluation alike; the
functions marked *symbolic* take floats (the per-tick form), numpy arrays and CasADi
SX/MX expressions from the same code.  The last section holds the C1 forms the solver
sees (notes §1.9).

Conventions (design notes §1.5):

* ``d`` [m]: signed cross-track distance, positive when the kite is to the LEFT of
  the path's direction of travel (seen from outside the sphere, left = n x t with
  n the outward normal and t the path tangent).
* ``eta2`` [rad]: heading of the velocity relative to the path tangent at Q,
  positive counter-clockwise (towards the left), so ``d' = v sin(eta2)`` (eq. 10).
* ``eta`` [rad]: angle from L1 (kite -> reference point R) to the velocity,
  ``eta = eta2 + atan(d / L0)`` (notes §1.5) on a straight path, wrapped to (-pi, pi].
* lateral acceleration ``a`` [m/s^2] and roll ``psi`` [rad]: positive turns RIGHT
  (right wing down, the aircraft convention), so ``eta2' = -a / v`` (eq. 10).
"""

from dataclasses import dataclass
import math

import numpy as np

try:  # CasADi is a hard dependency of the MPC, optional for the pure maths.
    import casadi as _ca
except ImportError:  # pragma: no cover - casadi is in requirements.txt
    _ca = None

#: largest argument given to arcsin: keeps derivatives finite (notes §1.9).
ASIN_CLIP = 1.0 - 1e-9

REGION_S1, REGION_S2, REGION_S3 = 1, 2, 3

#: what K_GL commands in S2 / S3: 'published' = +-psi_max (eq. 7), 'continuous' = the
#: S1-boundary value +-2 v^2 / L1 sin(eta_bar) (eq. 11), less than psi_max when eta_bar = pi/2
SATURATIONS = ('published', 'continuous')

#: [-] lower bound of 1 - kappa d in the Frenet kinematics: the closest point Q is only
#: defined within the path's radius of curvature (d < 1 / kappa on the inside of a turn)
FRENET_FLOOR = 0.2
#: [-] half-width of the C1 corner of that bound (1 - kappa d is exact above 0.3)
FRENET_WIDTH = 0.1
#: [rad] |kappa L0| below which the chord terms use their Taylor series
_SMALL_TURN = 1e-4


@dataclass(frozen=True)
class KiteParams:
    """Aerodynamic and mass data of the kite (defaults: kitepower V3-like wing)."""

    mass: float = 22.8                 # [kg] kite + bridle
    wing_area: float = 19.75           # [m^2] projected area
    lift_coefficient: float = 0.59     # [-] C_L
    air_density: float = 1.225         # [kg/m^3] rho
    psi_max: float = math.radians(15)  # [rad] largest roll command
    roll_rate_max: float = 1.0         # [rad/s] fastest the roll command may change (actuator)

    def lift_force(self, speed):
        """F_lift = 1/2 rho A C_L v^2 [N] at apparent speed ``speed`` [m/s]."""
        return 0.5 * self.air_density * self.wing_area * self.lift_coefficient * speed ** 2


# --------------------------------------------------------------------------------------
# One code, three forms: floats, numpy arrays, CasADi expressions
# --------------------------------------------------------------------------------------

def _is_symbolic(*xs):
    return _ca is not None and any(isinstance(x, (_ca.SX, _ca.MX, _ca.DM)) for x in xs)


def _wrap_scalar(a):
    """Wrap one float to (-pi, pi]: numpy's wrap bit for bit (float ``%`` is np.mod)."""
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


def _fmin_scalar(a, b):
    """np.fmin of two floats: the smaller, NaN only if both are."""
    return b if a != a else (a if b != b or a <= b else b)


def _fmax_scalar(a, b):
    """np.fmax of two floats: the larger, NaN only if both are."""
    return b if a != a else (a if b != b or a >= b else b)


def _sign_scalar(a):
    """np.sign of a float."""
    return a if a != a else (1.0 if a > 0.0 else (-1.0 if a < 0.0 else 0.0))


class _Ops:
    """
    The elementary functions of the expressions, for one kind of argument.

    'symbolic' (CasADi), 'array' (numpy) or 'scalar' (floats: the per-tick form, several
    times faster than numpy's array machinery on a scalar and bit for bit the same
    numbers: numpy's transcendental functions, correctly rounded sqrt, Python branches).
    """

    def __init__(self, kind):
        sym = kind == 'symbolic'
        lib = _ca if sym else np
        self.sin, self.cos, self.sqrt, self.log = lib.sin, lib.cos, lib.sqrt, lib.log
        self.atan = _ca.atan if sym else np.arctan
        self.atan2 = _ca.atan2 if sym else np.arctan2
        self.asin = _ca.asin if sym else np.arcsin
        self.fmin, self.fmax = (_ca.fmin, _ca.fmax) if sym else (np.fmin, np.fmax)
        self.fabs = _ca.fabs if sym else np.abs
        self.sign = _ca.sign if sym else np.sign
        if sym:
            self.where = _ca.if_else
            self.wrap = lambda e: _ca.atan2(_ca.sin(e), _ca.cos(e))
        elif kind == 'scalar':
            self.sqrt, self.fabs = math.sqrt, abs        # IEEE: the same numbers as numpy
            self.fmin, self.fmax, self.sign = _fmin_scalar, _fmax_scalar, _sign_scalar
            self.where = lambda cond, a, b: a if cond else b
            self.wrap = _wrap_scalar
        else:
            self.where = np.where
            self.wrap = lambda e: wrap_angle(e)


_SYMBOLIC = _Ops('symbolic') if _ca is not None else None
_ARRAY, _SCALAR = _Ops('array'), _Ops('scalar')
_NUMBER = (float, int)


def _ops(*xs):
    for x in xs:
        if not isinstance(x, _NUMBER):
            return _SYMBOLIC if _is_symbolic(*xs) else _ARRAY
    return _SCALAR


# --------------------------------------------------------------------------------------
# Geometry (section 2.3, notes §1.5) and the Frenet kinematics of a curved path
# --------------------------------------------------------------------------------------

def wrap_angle(a):
    """Wrap an angle to (-pi, pi] (floats, numpy; ``atan2(sin, cos)`` symbolically)."""
    if isinstance(a, (float, int)):
        return _wrap_scalar(a)
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def l1_length(d, L0):
    """L1 = sqrt(d^2 + L0^2) [m] (section 2.3). *symbolic*."""
    return _ops(d, L0).sqrt(d * d + L0 * L0)


def chord_terms(turn):
    """
    Return (A, B) = ((1 - cos t) / t, sin(t) / t) for the turn t = kappa L0 [rad].

    On a circle of curvature kappa through Q (tangent x, left y), the point an arc L0
    ahead is ``L0 (B, A)``.  Exactly (0, 1) for t = 0 (Taylor series for |t| < 1e-4),
    so a straight path gives the paper's geometry.  *symbolic*.
    """
    if isinstance(turn, (float, int)):      # the per-tick path: no numpy on a scalar
        if abs(turn) < _SMALL_TURN:
            return 0.5 * turn, 1.0 - turn * turn / 6.0
        return (1.0 - math.cos(turn)) / turn, math.sin(turn) / turn
    if _is_symbolic(turn):
        ca = _ca
        small = ca.fabs(turn) < _SMALL_TURN
        safe = ca.if_else(small, 1.0, turn)
        return (ca.if_else(small, 0.5 * turn, (1.0 - ca.cos(turn)) / safe),
                ca.if_else(small, 1.0 - turn * turn / 6.0, ca.sin(turn) / safe))
    turn = np.asarray(turn, dtype=float)
    small = np.abs(turn) < _SMALL_TURN
    safe = np.where(small, 1.0, turn)
    A = np.where(small, 0.5 * turn, (1.0 - np.cos(turn)) / safe)
    B = np.where(small, 1.0 - turn * turn / 6.0, np.sin(turn) / safe)
    return (float(A), float(B)) if A.ndim == 0 else (A, B)


def curved_eta(d, eta2, L0, chord=None):
    """
    Return eta = eta2 + atan((d - L0 A) / (L0 B)), not wrapped (section 2.3 on a circle).

    The angle from L1 (kite -> R, R an arc L0 ahead of Q on a circle with chord terms
    ``chord = (A, B)``, :func:`chord_terms`) to the velocity; ``None`` is the straight
    path, notes §1.5's ``eta2 + atan(d / L0)``.  Valid for |kappa L0| < pi (B > 0).
    *symbolic*.
    """
    o = _ops(d, eta2, L0)
    if chord is None:
        return eta2 + o.atan(d / L0)
    A, B = chord
    return eta2 + o.atan((d - L0 * A) / (L0 * B))


def eta_from_eta2(d, eta2, L0, chord=None):
    """Heading to L1: :func:`curved_eta` wrapped to (-pi, pi] (notes §1.5). *symbolic*."""
    return _ops(d, eta2, L0).wrap(curved_eta(d, eta2, L0, chord))


def curved_sin_cos(d, eta2, L0, chord=None):
    """
    Return (sin eta, cos eta) of :func:`curved_eta` without its atan, nor a sin of eta.

    ``eta - eta2`` is the angle of ``(x, y) = (L0 B, d - L0 A)`` (chord terms ``chord``),
    so both come from sin(eta2), cos(eta2) and that vector's norm; smooth and periodic in
    eta2 (no wrapping).  *symbolic*.
    """
    o = _ops(d, eta2, L0)
    A, B = (0.0, 1.0) if chord is None else chord
    x, y = L0 * B, d - L0 * A          # (cos, sin) of eta - eta2, times their norm
    n = o.sqrt(x * x + y * y)
    s, c = o.sin(eta2), o.cos(eta2)
    return (x * s + y * c) / n, (x * c - y * s) / n


def _frenet_scale(d, curvature):
    """Return 1 - kappa d, bounded below by FRENET_FLOOR with a C1 corner (smooth_max0)."""
    g = 1.0 - curvature * d
    return FRENET_FLOOR + smooth_max0(g - FRENET_FLOOR, FRENET_WIDTH)


def frenet_rate(d, eta2, speed, curvature):
    """
    Return s' = v cos(eta2) / (1 - kappa d) [m/s]: how fast Q moves along the path.

    Frenet kinematics of the closest point Q (d > 0 left, kappa > 0 turning left);
    ``1 - kappa d`` is bounded below by FRENET_FLOOR with a C1 corner
    (:func:`smooth_max0`), the same in the solver, the evaluation and the prediction.
    *symbolic*.
    """
    g = _frenet_scale(d, curvature)
    return speed * _ops(eta2, g).cos(eta2) / g


def frenet_turn_rate(d, eta2, speed, curvature):
    """Return kappa s' [rad/s], the turning of the path frame (eta2' = -a / v - kappa s')."""
    g = _frenet_scale(d, curvature)
    return curvature * speed * _ops(eta2, g).cos(eta2) / g


# --------------------------------------------------------------------------------------
# The guidance law K_GL (eqs. 1-7, 11)
# --------------------------------------------------------------------------------------

def sin_eta_bar(L1, speed, lift, mass, psi_max):
    """
    Return sin(eta_bar) = min(1, F_lift L1 sin(psi_max) / (2 m v^2)).

    Eq. (4) with the correction of notes §1.1. *symbolic*.
    """
    o = _ops(L1, speed, lift, psi_max)
    return o.fmin(1.0, lift * L1 * o.sin(psi_max) / (2.0 * mass * speed * speed))


def eta_bar(L1, speed, lift, mass, psi_max):
    """Saturation angle eta_bar in (0, pi/2] (eq. 4, notes §1.1)."""
    return np.arcsin(np.asarray(sin_eta_bar(L1, speed, lift, mass, psi_max), dtype=float))


def accel_bound(lift, mass, psi_max):
    """Input bound abar = F sin(psi_max) / m [m/s^2]: full roll (eqs. 1, 15; notes §1.8)."""
    return lift * _ops(lift, psi_max).sin(psi_max) / mass


def region(eta, eta_bar_value):
    """Region of S (eqs. 4-6): 1 if |eta| <= eta_bar, 2 if eta > eta_bar, 3 if eta < -eta_bar."""
    eta = np.asarray(eta, dtype=float)
    return np.where(np.abs(eta) <= eta_bar_value, REGION_S1,
                    np.where(eta > 0.0, REGION_S2, REGION_S3)).astype(int)


def guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, saturation='published',
                   chord=None):
    """
    Lateral acceleration a_s [m/s^2] of the guidance law K_GL (eqs. 2, 7 and 11).

    In S1 ``2 v^2 / L1 sin(eta)``.  In S2 / S3 (``saturation``, :data:`SATURATIONS`):
    'published' gives full roll ``+- abar`` (eq. 7: +-psi_max); 'continuous' gives
    ``+- 2 v^2 / L1 sin(eta_bar)`` (eq. 11), continuous on S.  The two differ only where
    eta_bar = pi/2 (then ``2 v^2 / L1 <= abar``); elsewhere both are full roll.  eta is
    :func:`eta_from_eta2` with chord terms ``chord`` (None: straight path).  *symbolic*.
    """
    o = _ops(d, eta2, speed, L0, lift, psi_max)
    L1 = l1_length(d, L0)
    eta = eta_from_eta2(d, eta2, L0, chord)
    s_bar = sin_eta_bar(L1, speed, lift, mass, psi_max)
    k = 2.0 * speed * speed / L1
    outside = accel_bound(lift, mass, psi_max) if saturation == 'published' else k * s_bar
    return o.where(o.fabs(eta) <= o.asin(s_bar), k * o.sin(eta), o.sign(eta) * outside)


def roll_from_accel(accel, lift, mass, psi_max):
    """
    Roll psi = arcsin(m a / F_lift) within [-psi_max, psi_max] (eqs. 1, 3). *symbolic*.

    A NaN acceleration gives -psi_max (fmin / fmax ignore NaN).
    """
    o = _ops(accel, lift, psi_max)
    s = o.sin(psi_max)
    return o.asin(o.fmin(s, o.fmax(-s, mass * accel / lift)))


def accel_from_roll(roll, lift, mass, psi_max):
    """Lateral acceleration a = F_lift sin(psi) / m, psi within [-psi_max, psi_max] (eq. 1)."""
    o = _ops(roll, lift, psi_max)
    return lift * o.sin(o.fmin(psi_max, o.fmax(-psi_max, roll))) / mass


def guidance_roll(d, eta2, speed, L0, lift, mass, psi_max, saturation='published'):
    """Roll command [rad] of the guidance law K_GL(d, eta) (eq. 7; see guidance_accel)."""
    return roll_from_accel(guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, saturation),
                           lift, mass, psi_max)


# --------------------------------------------------------------------------------------
# Lyapunov functions and running costs (section 3.2, eq. 14; notes §1.2, §1.3, §5)
# --------------------------------------------------------------------------------------

def lyapunov(d, eta2, speed, L0):
    """
    Lyapunov function V = 1/2 (v sin eta2)^2 + v^2 (ln(L0^2 + d^2) - ln(L0^2)).

    Section 3.2 with the correction of notes §1.2. *symbolic*.
    """
    o = _ops(d, eta2, speed, L0)
    return 0.5 * (speed * o.sin(eta2)) ** 2 + speed ** 2 * o.log(1.0 + (d * d) / (L0 * L0))


def lyapunov_rate_s1(d, eta2, speed, L0):
    """dV/dt along K_GL in S1: -(2 v^3 / L1) sin^2(eta2) cos(eta) (section 3.2). *symbolic*."""
    o = _ops(d, eta2, speed, L0)
    eta = eta2 + o.atan(d / L0)
    return -(2.0 * speed ** 3 / l1_length(d, L0)) * o.sin(eta2) ** 2 * o.cos(eta)


def running_cost(d, eta2, speed, L0):
    """
    L(x) = (2 v^3 / L1) sin^2(eta2) max(cos(eta), 0) >= 0 on S (eq. 14; notes §1.3, §1.7).

    Equals -dV/dt inside S1 (where |eta| <= eta_bar <= pi/2), so the decrease
    condition (9) holds with equality on X_f = S1. *symbolic*.
    """
    o = _ops(d, eta2, speed, L0)
    eta = eta2 + o.atan(d / L0)
    return (2.0 * speed ** 3 / l1_length(d, L0)) * o.sin(eta2) ** 2 * o.fmax(o.cos(eta), 0.0)


def strict_lyapunov(d, eta2, speed, L0, eps):
    """
    Return V_eps = v^2 [1/2 sin^2(eta2) + ln(1 + rho^2) + eps rho sin(eta2) / sqrt(1 + rho^2)].

    rho = d / L0 (notes §5): V of section 3.2 plus a cross term that makes dV_eps/dt
    strictly negative along K_GL in S1 away from the origin (eps = 0 gives V). *symbolic*.
    """
    o = _ops(d, eta2, speed, L0, eps)
    rho = d / L0
    s = o.sin(eta2)
    return speed ** 2 * (0.5 * s * s + o.log(1.0 + rho * rho)
                         + eps * rho * s / o.sqrt(1.0 + rho * rho))


def strict_decay(d, eta2, L0, eps):
    """
    Return b [-] with dV_eps/dt = -(v^3 / L0) b along K_GL in S1 (straight path).

    With rho = d / L0, q = sqrt(1 + rho^2), eq. (10) and a_s = 2 v^2 / L1 sin(eta)
    (eq. 11 in S1, L1 = L0 q, eta = eta2 + atan(rho)):
    ``b = 2 sin^2(eta2) cos(eta) / q + eps (2 rho^2 c^2 + 2 rho c s - s^2) / q^3``,
    s, c = sin, cos(eta2).  The first term is the paper's -Vdot L0 / v^3. *symbolic*.
    """
    o = _ops(d, eta2, L0, eps)
    rho = d / L0
    q2 = 1.0 + rho * rho
    q = o.sqrt(q2)
    s, c = o.sin(eta2), o.cos(eta2)
    cos_eta = (c - rho * s) / q
    return 2.0 * s * s * cos_eta / q + eps * (2.0 * rho * rho * c * c + 2.0 * rho * c * s
                                              - s * s) / (q2 * q)


def strict_lyapunov_rate_s1(d, eta2, speed, L0, eps):
    """dV_eps/dt along K_GL in S1 (straight path): -(v^3 / L0) strict_decay. *symbolic*."""
    return -(speed ** 3 / L0) * strict_decay(d, eta2, L0, eps)


def strict_running_cost(d, eta2, speed, L0, eps):
    """
    L_eps(x) = (v^3 / L0) max(strict_decay, 0) >= 0 on S (notes §5, §1.7).

    Equals -dV_eps/dt along K_GL wherever that is >= 0.  That holds on all of S1 (so
    the decrease condition (9) holds with equality on X_f = S1) when eps <= 1 and
    eta_bar stays well below pi/2 near the path: for the shipped kite up to L0 = 20 m,
    not from 22 m on (:func:`strict_certificate_violation` checks a configuration).
    *symbolic*.
    """
    o = _ops(d, eta2, speed, L0, eps)
    return (speed ** 3 / L0) * o.fmax(strict_decay(d, eta2, L0, eps), 0.0)


def strict_certificate_violation(kite, L0, eps, speed, d_max=None, points=801):
    """
    Return (max over S1 of (dV_eps/dt + L_eps) L0 / v^3, max of -V_eps / v^2) on a grid.

    The decrease condition (9) with G = V_eps, L = L_eps and kappa = K_GL, and the positive
    definiteness of V_eps, checked on a ``points`` x ``points`` grid over
    |d| <= d_max (default 20 L0) and |eta| <= eta_bar(d) (straight-path model).  Both
    numbers are <= 0 (up to rounding) where the pair is a certificate for this kite and L0.
    """
    d_max = 20.0 * L0 if d_max is None else d_max
    d = np.linspace(-d_max, d_max, points)[:, None]
    lift = kite.lift_force(speed)
    eb = eta_bar(l1_length(d, L0), speed, lift, kite.mass, kite.psi_max)
    eta = np.linspace(-1.0, 1.0, points)[None, :] * eb
    eta2 = eta - np.arctan(d / L0)
    b = strict_decay(d, eta2, L0, eps)
    gap = np.max(np.maximum(-b, 0.0))          # (dV_eps/dt + L_eps) L0 / v^3 = max(-b, 0)
    v_eps = strict_lyapunov(d, eta2, 1.0, L0, eps)
    return float(gap), float(np.max(-v_eps))


def local_dynamics(d, eta2, u, speed, L0, lift, mass, psi_max, saturation='published'):
    """f(x, u) = (v sin eta2, -(a_s(x) + u) / v) (eqs. 10, 12), exact a_s of eq. 11."""
    a = guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, saturation) + u
    return speed * np.sin(eta2), -a / speed


# --------------------------------------------------------------------------------------
# The solver's C1 forms (notes §1.9): what the NLP sees; the exact forms above judge
# --------------------------------------------------------------------------------------

def smooth_max0(x, width):
    """
    Return a C1 max(x, 0): 0 below -width, x above +width, (x + width)^2 / (4 width) between.

    The one smoothing primitive (notes §1.9).  It is >= max(x, 0), equal to it outside
    the band |x| < width, and has a continuous derivative (a Huber-type corner), which is
    what Newton-type solvers need; kinks made them take thousands of iterations.
    *symbolic*.
    """
    o = _ops(x, width)
    return o.where(x >= width, x, o.where(x <= -width, 0.0, (x + width) ** 2 / (4.0 * width)))


def smooth_clip1(z, width):
    """Return a C1 clip(z, -1, 1) = z - max(z - 1, 0) + max(-z - 1, 0) (smooth_max0 corners)."""
    return z - smooth_max0(z - 1.0, width) + smooth_max0(-z - 1.0, width)


def published_ramp(t, width):
    """Return the C1 smoothstep 3 x^2 - 2 x^3 of x = clip(t / width, 0, 1). *symbolic*."""
    o = _ops(t, width)
    x = o.fmin(1.0, o.fmax(0.0, t / width))
    return x * x * (3.0 - 2.0 * x)


def smooth_guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, width,
                          saturation='published', chord=None):
    """
    Return the model of a_s (eq. 11) the solver uses (notes §1.9). *symbolic*.

    Eq. (11) equals ``abar clip(k sin(clip(eta, -pi/2, pi/2)) / abar, -1, 1)`` with
    ``k = 2 v^2 / L1`` for eta in (-pi, pi].  The inner clip is already C1 (sin is flat at
    pi/2; sin(eta) is :func:`curved_sin_cos`'s, without a sin of its own); the outer one,
    the roll saturation at ``abar``, becomes :func:`smooth_clip1` with width ``width``
    [-], so the model is exactly eq. (11) except where the unsaturated
    ``|k sin(...)| / abar`` is within ``width`` of 1 (error <= width / 4).  eta is
    :func:`curved_eta`, *not* wrapped: the solver is handed x0 with eta(0) in (-pi, pi]
    and the model keeps the branch of eq. (11) it starts on; only a plan that turns
    through eta = +-pi (flying straight away from the path) sees the other branch late,
    which the exact acceptance rollout catches.

    With ``saturation`` 'published' (eq. 7) the law jumps from ``k`` to ``abar`` at
    |eta| = pi/2 where eta_bar = pi/2 (``k < abar``): the model ramps ``z`` from
    ``k / abar`` to ``1 + width`` over ``width`` rad beyond pi/2 (:func:`published_ramp`),
    beyond the corner of the outer clip, which makes it exactly full roll there.
    """
    o = _ops(d, eta2, speed, L0, lift, psi_max)
    L1 = l1_length(d, L0)
    eta = curved_eta(d, eta2, L0, chord)
    half_pi = 0.5 * np.pi
    abar = accel_bound(lift, mass, psi_max)
    sin_eta, _ = curved_sin_cos(d, eta2, L0, chord)
    k_ratio = 2.0 * speed * speed / L1 / abar
    if saturation == 'published':
        # towards 1 + width: past the corner of smooth_clip1, so exactly full roll there
        ramp = published_ramp(o.fabs(eta) - half_pi, width)
        outside = k_ratio + (1.0 + width - k_ratio) * ramp
    else:
        outside = k_ratio
    z = o.where(o.fabs(eta) <= half_pi, k_ratio * sin_eta, o.sign(eta) * outside)
    return abar * smooth_clip1(z, width)


def smooth_running_cost(d, eta2, speed, L0, width):
    """
    Return L(x) = (2 v^3 / L1) sin^2(eta2) smooth_max0(cos(eta)) for the solver (eq. 14).

    :func:`running_cost` with its ``max(cos eta, 0)`` made C1: still >= 0 on S, and equal
    to ``-dV/dt`` wherever ``cos(eta) >= width``, i.e. on all of S1 when
    ``cos(eta_bar) >= width`` and on S1 but a band of ``acos(width)`` ... pi/2 otherwise
    (notes §1.3, §1.7).  *symbolic*.
    """
    o = _ops(d, eta2, speed, L0)
    L1 = l1_length(d, L0)
    c = (L0 * o.cos(eta2) - d * o.sin(eta2)) / L1   # cos(eta), eta = eta2 + atan(d/L0)
    return 2.0 * speed ** 3 / L1 * o.sin(eta2) ** 2 * smooth_max0(c, width)


def smooth_strict_running_cost(d, eta2, speed, L0, eps, width):
    """
    Return L_eps = (v^3 / L0) smooth_max0(strict_decay) for the solver (notes §5, §1.9).

    :func:`strict_running_cost` with its ``max(., 0)`` made C1: >= 0 on S, equal to
    -dV_eps/dt along K_GL wherever ``strict_decay >= width``.  *symbolic*.
    """
    return speed ** 3 / L0 * smooth_max0(strict_decay(d, eta2, L0, eps), width)


def terminal_set_residuals(d, eta2, speed, L0, lift, mass, psi_max, chord=None):
    """
    Return (cos(eta), k sin(eta) / abar): x in S1 iff the first >= 0 and |second| <= 1.

    S1 = {|eta| <= eta_bar} (eq. 4) with ``sin(eta_bar) = min(1, abar / k)``
    (notes §1.1, ``k = 2 v^2 / L1``): for eta_bar < pi/2 it is ``cos eta >= 0`` and
    ``|sin eta| <= abar / k``, for eta_bar = pi/2 (``k <= abar``) the second always
    holds.  eta is :func:`curved_eta` (chord terms ``chord``, None: straight).  Both
    residuals are smooth and periodic in eta2: no wrapping of eta needed.  *symbolic*.
    """
    L1 = l1_length(d, L0)
    s, c = curved_sin_cos(d, eta2, L0, chord)
    return c, 2.0 * speed * speed / L1 * s / accel_bound(lift, mass, psi_max)


def quadratic_running_cost(d, eta2, u, L0, abar, weights):
    """
    Return q_d (d/L0)^2 + q_eta (2 sin(eta2/2))^2 + r (u/abar)^2, a tracking cost.

    ``weights``: weight_distance, weight_heading, weight_control (MpcParams). *symbolic*.
    """
    return (weights.weight_distance * (d / L0) ** 2
            + weights.weight_heading * (2.0 * _ops(eta2).sin(0.5 * eta2)) ** 2
            + weights.weight_control * (u / abar) ** 2)


def quadratic_terminal_cost(d, eta2, L0, weights):
    """Return p_d (d/L0)^2 + p_eta (2 sin(eta2/2))^2 (terminal_weight_*). *symbolic*."""
    return (weights.terminal_weight_distance * (d / L0) ** 2
            + weights.terminal_weight_heading * (2.0 * _ops(eta2).sin(0.5 * eta2)) ** 2)
