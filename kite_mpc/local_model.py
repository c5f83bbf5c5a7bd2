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

Conventions (design notes §1.5), used by the guidance law, the OCP, the acceptance
check and the evaluation alike:

* ``d`` [m]: signed cross-track distance, positive when the kite is to the LEFT of
  the path's direction of travel (seen from outside the sphere, left = n x t with
  n the outward normal and t the path tangent).
* ``eta2`` [rad]: heading of the velocity relative to the path tangent at Q,
  positive counter-clockwise (towards the left), so ``d' = v sin(eta2)`` (eq. 10).
* ``eta`` [rad]: angle from L1 (kite -> reference point R) to the velocity,
  ``eta = eta2 + atan(d / L0)`` (notes §1.5), wrapped to (-pi, pi].
* lateral acceleration ``a`` [m/s^2] and roll ``psi`` [rad]: positive turns RIGHT
  (right wing down, the aircraft convention), so ``eta2' = -a / v`` (eq. 10).

Every function works on floats and numpy arrays; the ones marked *symbolic* also
accept CasADi SX/MX expressions.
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


@dataclass(frozen=True)
class KiteParams:
    """Aerodynamic and mass data of the kite (defaults: kitepower V3-like wing)."""

    mass: float = 22.8                 # [kg] kite + bridle
    wing_area: float = 19.75           # [m^2] projected area
    lift_coefficient: float = 0.59     # [-] C_L
    air_density: float = 1.225         # [kg/m^3] rho
    psi_max: float = math.radians(15)  # [rad] largest roll command

    def lift_force(self, speed):
        """F_lift = 1/2 rho A C_L v^2 [N] at apparent speed ``speed`` [m/s]."""
        return 0.5 * self.air_density * self.wing_area * self.lift_coefficient * speed ** 2


def _is_symbolic(*xs):
    return _ca is not None and any(isinstance(x, (_ca.SX, _ca.MX, _ca.DM)) for x in xs)


class _Ops:
    """The few elementary functions needed, dispatched to numpy or CasADi."""

    def __init__(self, symbolic):
        lib = _ca if symbolic else np
        self.sin, self.cos, self.sqrt, self.log = lib.sin, lib.cos, lib.sqrt, lib.log
        self.atan = _ca.atan if symbolic else np.arctan
        self.atan2 = _ca.atan2 if symbolic else np.arctan2
        self.asin = _ca.asin if symbolic else np.arcsin
        self.fmin, self.fmax = (_ca.fmin, _ca.fmax) if symbolic else (np.fmin, np.fmax)


def _ops(*xs):
    return _Ops(_is_symbolic(*xs))


def wrap_angle(a):
    """Wrap an angle to (-pi, pi] (numpy; use ``atan2(sin, cos)`` symbolically)."""
    a = np.asarray(a, dtype=float)
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.where(w == -np.pi, np.pi, w)


def l1_length(d, L0):
    """L1 = sqrt(d^2 + L0^2) [m] (section 2.3). *symbolic*."""
    return _ops(d, L0).sqrt(d * d + L0 * L0)


def eta_from_eta2(d, eta2, L0):
    """Heading to L1: eta = eta2 + atan(d / L0), wrapped to (-pi, pi] (notes §1.5). *symbolic*."""
    o = _ops(d, eta2, L0)
    e = eta2 + o.atan(d / L0)
    if _is_symbolic(d, eta2, L0):
        return o.atan2(o.sin(e), o.cos(e))
    return wrap_angle(e)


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


def guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, saturation='published'):
    """
    Lateral acceleration a_s [m/s^2] of the guidance law K_GL (eqs. 2, 7 and 11).

    In S1 ``2 v^2 / L1 sin(eta)``.  In S2 / S3 (``saturation``, :data:`SATURATIONS`):
    'published' gives full roll ``+- abar`` (eq. 7: +-psi_max); 'continuous' gives
    ``+- 2 v^2 / L1 sin(eta_bar)`` (eq. 11), continuous on S.  The two differ only where
    eta_bar = pi/2 (then ``2 v^2 / L1 <= abar``); elsewhere both are full roll.
    """
    L1 = l1_length(d, L0)
    eta = eta_from_eta2(d, eta2, L0)
    s_bar = sin_eta_bar(L1, speed, lift, mass, psi_max)
    eb = np.arcsin(s_bar)
    k = 2.0 * speed * speed / L1
    outside = accel_bound(lift, mass, psi_max) if saturation == 'published' else k * s_bar
    return np.where(np.abs(eta) <= eb, k * np.sin(eta), np.sign(eta) * outside)


def roll_from_accel(accel, lift, mass, psi_max):
    """Roll psi = arcsin(m a / F_lift) within [-psi_max, psi_max] (eqs. 1, 3). *symbolic*."""
    o = _ops(accel, lift, psi_max)
    s = o.sin(psi_max)
    return o.asin(o.fmin(s, o.fmax(-s, mass * accel / lift)))


def guidance_roll(d, eta2, speed, L0, lift, mass, psi_max, saturation='published'):
    """Roll command [rad] of the guidance law K_GL(d, eta) (eq. 7; see guidance_accel)."""
    return roll_from_accel(guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, saturation),
                           lift, mass, psi_max)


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
