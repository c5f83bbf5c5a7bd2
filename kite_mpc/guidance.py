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
The guidance law K_GL on the sphere (paper section 2, eqs. 1-7 and 11).

From the kite's (phi, beta, phi_dot, beta_dot) and the path it computes, with the
conventions of :mod:`kite_mpc.local_model`:

* the closest point Q and the signed cross-track distance d (crossing-guarded
  projection, :class:`kite_mpc.tracking.PathTracker`);
* ``eta2``: the angle from the path tangent at Q (carried to the kite along the
  geodesic QK, i.e. the direction parallel to the path) to the velocity;
* ``eta``: the angle from L1 -- the direction of the geodesic from the kite to the
  reference point R at arc length L0 ahead of Q -- to the velocity (section 2.3).
  On a straight path (a great circle, in the limit r -> infinity) it equals
  ``eta2 + atan(d / L0)`` (notes §1.5); on a curved path it also holds the angle
  by which the path bends within L0, which gives the law its curvature feed-forward
  (Park et al. 2004): on the path with eta2 = 0 it asks about v^2 kappa;
* ``L1 = sqrt(d^2 + L0^2)`` as the paper computes it;
* ``eta_bar``, the region S1/S2/S3, ``a_s`` (eq. 11) and the roll (eq. 7), from the
  named expressions of the local model.

The speed is measured: ``v = |(r cos(beta) phi_dot, r beta_dot)|`` (notes §3), and the
lift is ``kite.lift_force(v)``.
"""

from dataclasses import dataclass
import math

import numpy as np

from kite_mpc import local_model as lm
from kite_mpc.sphere import _cross, _cross3, local_basis
from kite_mpc.tracking import PathTracker


@dataclass(frozen=True)
class GuidanceParams:
    """Tuning of the guidance law."""

    lookahead: float = 20.0           # [m] L0: distance of R ahead of Q along the path
    reacquire_distance: float = 10.0  # [m] |d| beyond which the projection searches globally
    min_speed: float = 1.0            # [m/s] below it the law is not evaluated (v -> 0 guard)
    saturation: str = 'published'     # [-] S2/S3: 'published' +-psi_max (eq. 7) | 'continuous'
    command_delay: float = 0.0        # [s] K_GL (only) is the law at the state predicted this
    #                                   far ahead (kite_mpc.delay.DelayedGuidance; 0: off);
    #                                   the law itself does not use it


@dataclass(frozen=True)
class GuidanceOutput:
    """
    One evaluation of K_GL (floats, or arrays shaped like the input).

    When ``valid`` is False every number is 0.0 (never NaN) and ``reason`` says why:
    ``non_finite_input``, ``outside_domain`` (beta not in (0, pi/2)),
    ``speed_too_low`` or ``internal_error``; it is '' when valid.
    """

    valid: object      # [-] the law could be evaluated
    reason: object     # [-] '' when valid, else why not
    d: object          # [m] signed cross-track distance, > 0 left of the direction of travel
    eta: object        # [rad] angle from L1 to the velocity, (-pi, pi]
    eta2: object       # [rad] angle from the path tangent to the velocity, (-pi, pi]
    L1: object         # [m] sqrt(d^2 + L0^2)
    a_s: object        # [m/s^2] lateral acceleration of K_GL, > 0 turns right (eq. 11)
    eta_bar: object    # [rad] saturation angle (eq. 4, notes §1.1)
    region: object     # [-] 1, 2 or 3 for S1, S2, S3 (0 when not valid)
    roll: object       # [rad] K_GL (eq. 7), within +-psi_max
    speed: object      # [m/s] v used
    lift: object       # [N] F_lift(v) used
    s_q: object        # [m] arc length of Q
    phi_q: object      # [rad] azimuth of Q
    beta_q: object     # [rad] elevation of Q
    phi_r: object      # [rad] azimuth of R
    beta_r: object     # [rad] elevation of R
    curvature: object  # [1/m] geodesic curvature of the path at Q, > 0 turning left


_FIELDS = ('d', 'eta', 'eta2', 'L1', 'a_s', 'eta_bar', 'roll', 'speed', 'lift', 's_q',
           'phi_q', 'beta_q', 'phi_r', 'beta_r', 'curvature')


class GuidanceLaw:
    """
    K_GL for one kite (float inputs) or for an array of kites (array inputs).

    The projection is stateful (crossing guard): keep one GuidanceLaw per kite, or
    per array of kites evaluated together, and call reset() when the kite jumps.
    """

    def __init__(self, path, kite, params: GuidanceParams, tether_length: float):
        """Bind the law to a path made for ``tether_length`` [m] and a kite."""
        if abs(path.radius - tether_length) > 1e-9 * tether_length:
            raise ValueError(f'the path was made for a tether of {path.radius} m, '
                             f'not {tether_length} m')
        if not params.lookahead > 0.0:
            raise ValueError('lookahead L0 must be > 0 [m]')
        if params.saturation not in lm.SATURATIONS:
            raise ValueError(f'saturation must be one of {lm.SATURATIONS}')
        self.path = path
        self.kite = kite
        self.params = params
        self.radius = float(tether_length)
        self.tracker = PathTracker(path, params.reacquire_distance, params.lookahead)

    def reset(self):
        """Forget the previous closest point (the next call projects globally)."""
        self.tracker.reset()

    def compute(self, phi, beta, phi_dot, beta_dot) -> GuidanceOutput:
        """Evaluate K_GL at angles [rad] and rates [rad/s]; never raises, never NaN."""
        scalar = all(np.ndim(x) == 0 for x in (phi, beta, phi_dot, beta_dot))
        if scalar:
            try:
                out = self._compute_scalar(float(phi), float(beta), float(phi_dot),
                                           float(beta_dot))
            except Exception:   # noqa: B902 - the array path below reports it
                out = None
            if out is not None:
                return out
        try:
            arrays = np.broadcast_arrays(*(np.atleast_1d(np.asarray(x, dtype=float))
                                           for x in (phi, beta, phi_dot, beta_dot)))
            with np.errstate(all='ignore'):   # masked entries may overflow harmlessly
                out = self._compute(*arrays)
        except Exception as err:  # the safety net must not fall over: report instead
            shape = () if scalar else np.broadcast(phi, beta, phi_dot, beta_dot).shape
            out = _invalid(shape or (1,), f'internal_error: {type(err).__name__}: {err}')
        if scalar:
            out = {k: (v[0].item() if isinstance(v, np.ndarray) else v) for k, v in out.items()}
        return GuidanceOutput(**out)

    def _compute_scalar(self, phi, beta, phi_dot, beta_dot):
        """
        Return compute() for one kite in flight on Python floats, or None.

        The same formulas as _compute for the common case (finite state in the domain,
        speed >= min_speed, the tracker continuing its Q); None otherwise, before any
        state changed, and _compute answers.
        """
        kite, L0, r = self.kite, self.params.lookahead, self.radius
        if not (math.isfinite(phi) and math.isfinite(beta) and math.isfinite(phi_dot)
                and math.isfinite(beta_dot) and 0.0 < beta < 0.5 * math.pi):
            return None
        sp, cp, sb, cb = math.sin(phi), math.cos(phi), math.sin(beta), math.cos(beta)
        ve, vn = r * cb * phi_dot, r * beta_dot
        speed = math.hypot(ve, vn)
        if not (math.isfinite(speed) and speed >= self.params.min_speed):
            return None
        proj = self.tracker._project_local(phi, beta, None)
        if proj is None:
            return None
        k = proj.k_xyz.tolist()
        # vel = east ve + north vn, east = (-sp, cp, 0), north = (-sb cp, -sb sp, cb)
        vel = (-sp * ve + -sb * cp * vn, cp * ve + -sb * sp * vn, 0.0 * ve + cb * vn)
        t_k = _tangential3(proj.t_xyz.tolist(), k)
        l1_dir = _tangential3(proj.r_xyz.tolist(), k)
        eta2 = _signed_angle3(t_k, vel, k)
        eta = _signed_angle3(l1_dir, vel, k)
        d = proj.d
        lift = kite.lift_force(speed)
        L1 = float(lm.l1_length(d, L0))
        eb = float(lm.eta_bar(L1, speed, lift, kite.mass, kite.psi_max))
        eta2_law = eta - math.atan(d / L0)      # see _compute
        a_s = float(lm.guidance_accel(d, eta2_law, speed, L0, lift, kite.mass, kite.psi_max,
                                      self.params.saturation))
        roll = float(lm.roll_from_accel(a_s, lift, kite.mass, kite.psi_max))
        values = dict(d=d, eta=eta, eta2=eta2, L1=L1, a_s=a_s, eta_bar=eb, roll=roll,
                      speed=speed, lift=lift, s_q=proj.s_q, phi_q=proj.phi_q,
                      beta_q=proj.beta_q, phi_r=proj.phi_r, beta_r=proj.beta_r,
                      curvature=proj.curvature)
        if not all(math.isfinite(v) for v in values.values()):
            out = {key: 0.0 for key in _FIELDS}
            out.update(region=0, valid=False, reason='internal_error: non-finite result')
            return GuidanceOutput(**out)
        region = int(lm.region(eta, eb))
        return GuidanceOutput(valid=True, reason='', region=region, **values)

    def _compute(self, phi, beta, phi_dot, beta_dot):
        kite, L0, r = self.kite, self.params.lookahead, self.radius
        shape = phi.shape
        finite = np.isfinite(phi) & np.isfinite(beta) & np.isfinite(phi_dot) & \
            np.isfinite(beta_dot)
        in_domain = finite & (beta > 0.0) & (beta < 0.5 * math.pi)
        # sanitise so that no NaN/inf reaches the maths; those entries are masked out.
        phi_s = np.where(in_domain, phi, 0.0)
        beta_s = np.where(in_domain, beta, 0.5)
        ve = np.where(in_domain, r * np.cos(beta_s) * phi_dot, 0.0)
        vn = np.where(in_domain, r * beta_dot, 0.0)
        speed = np.hypot(ve, vn)
        fast = in_domain & np.isfinite(speed) & (speed >= self.params.min_speed)
        ve = np.where(fast, ve, 0.0)
        vn = np.where(fast, vn, 1.0)
        speed = np.where(fast, speed, 1.0)

        proj = self.tracker.project(phi_s, beta_s, ve, vn, active=fast)
        k = proj.k_xyz
        east, north, _ = local_basis(phi_s, beta_s)
        vel = east * ve[..., None] + north * vn[..., None]
        # path tangent carried to the kite along the geodesic QK (exactly t_Q when Q
        # is the closest point), and the initial direction of the geodesic K -> R.
        t_k = _tangential(proj.t_xyz, k)
        l1_dir = _tangential(proj.r_xyz, k)
        eta2 = _signed_angle(t_k, vel, k)
        eta = _signed_angle(l1_dir, vel, k)
        d = proj.d

        lift = kite.lift_force(speed)
        L1 = lm.l1_length(d, L0)
        eb = lm.eta_bar(L1, speed, lift, kite.mass, kite.psi_max)
        # guidance_accel takes (d, eta2) and forms eta = eta2 + atan(d / L0): passing
        # eta - atan(d / L0) makes it evaluate eq. (11) at the geometric eta.
        eta2_law = eta - np.arctan(d / L0)
        a_s = lm.guidance_accel(d, eta2_law, speed, L0, lift, kite.mass, kite.psi_max,
                                self.params.saturation)
        roll = lm.roll_from_accel(a_s, lift, kite.mass, kite.psi_max)   # eqs. (1), (7)
        region = lm.region(eta, eb)

        reason = np.where(~finite, 'non_finite_input',
                          np.where(~in_domain, 'outside_domain',
                                   np.where(~fast, 'speed_too_low', '')))
        values = dict(d=d, eta=eta, eta2=eta2, L1=L1, a_s=a_s, eta_bar=eb, roll=roll,
                      speed=speed, lift=lift, s_q=proj.s_q, phi_q=proj.phi_q,
                      beta_q=proj.beta_q, phi_r=proj.phi_r, beta_r=proj.beta_r,
                      curvature=proj.curvature)
        ok = fast.copy()
        for key in _FIELDS:
            ok &= np.isfinite(values[key])
        reason = np.where(fast & ~ok, 'internal_error: non-finite result', reason)
        out = {key: np.where(ok, np.broadcast_to(values[key], shape), 0.0) for key in _FIELDS}
        out['region'] = np.where(ok, region, 0).astype(int)
        out['valid'] = ok
        out['reason'] = reason
        return out


def _s1_constant(kite):
    """Return c [1/m] with sin(eta_bar) = min(1, c L1): F sin(psi_max) / (2 m v^2), any v."""
    return 0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient \
        * math.sin(kite.psi_max) / (2.0 * kite.mass)


def s1_boundary_rate(d, eta_sign, speed, kite, lookahead):
    """
    Return d/dt (|eta| - eta_bar) [rad/s] on the S1 boundary under K_GL (local model).

    With theta = atan(d / L0), on |eta| = eta_bar < pi/2 (sign of eta ``eta_sign``):
    ``-(v / L1) (sin(eta_bar) + sign(eta) sin(2 theta) / (2 cos(eta_bar)))``, and
    ``-(v / L1) (2 - cos(theta)^2)`` where eta_bar = pi/2 (L1 >= 1/c). Positive values
    mean the state LEAVES S1: eta_bar(L1) shrinks faster than eta as |d| falls. So
    S1 is not invariant for all d (paper, section 3.2, item 2): only for
    |d| < :func:`s1_exit_distance`, or where eta and d have the same sign.
    """
    L0 = lookahead
    L1 = np.hypot(d, L0)
    theta = np.arctan(np.asarray(d, dtype=float) / L0)
    s = np.minimum(1.0, _s1_constant(kite) * L1)
    eb = np.arcsin(np.minimum(s, lm.ASIN_CLIP))
    inner = -(speed / L1) * (np.sin(eb) + np.sign(eta_sign) * np.sin(2.0 * theta)
                             / (2.0 * np.cos(eb)))
    return np.where(s < 1.0, inner, -(speed / L1) * (2.0 - np.cos(theta) ** 2))


def s1_exit_distance(kite, lookahead):
    """
    Return d* [m]: the smallest |d| where the S1 boundary stops repelling (any speed).

    Inside |d| < d* the whole boundary of S1 points inwards (s1_boundary_rate < 0);
    infinite when c L0 >= 1 (eta_bar = pi/2 everywhere).
    """
    c, L0 = _s1_constant(kite), float(lookahead)
    if c * L0 >= 1.0:
        return math.inf
    d_max = math.sqrt(1.0 / c ** 2 - L0 ** 2)   # eta_bar reaches pi/2 here

    def rate(d):   # the dangerous side: eta > 0 with d < 0
        return float(s1_boundary_rate(-d, 1.0, 1.0, kite, L0))
    grid = np.linspace(0.0, d_max, 2001)[1:-1]
    bad = np.nonzero([rate(d) > 0.0 for d in grid])[0]
    lo, hi = (0.0, grid[bad[0]]) if bad[0] == 0 else (grid[bad[0] - 1], grid[bad[0]])
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if rate(mid) > 0.0 else (mid, hi)
    return lo


def invariant_level(kite, lookahead, speed):
    """
    Return V* = v^2 ln(1 + d*^2 / L0^2): {x in S1 : V(x) < V*} is invariant under K_GL.

    V does not increase in S1 and V >= v^2 ln(1 + d^2 / L0^2), so such a state keeps
    |d| < d* (:func:`s1_exit_distance`), where the S1 boundary repels: it never
    leaves S1 (local model; on the sphere up to terms of order |d| / r).
    """
    d_star = s1_exit_distance(kite, lookahead)
    return speed ** 2 * math.log1p((d_star / lookahead) ** 2)


def _invalid(shape, reason):
    out = {key: np.zeros(shape) for key in _FIELDS}
    out['region'] = np.zeros(shape, dtype=int)
    out['valid'] = np.zeros(shape, dtype=bool)
    out['reason'] = np.full(shape, reason, dtype=object)
    return out


def _tangential3(x, k):
    """Return _tangential for one vector pair (sequences of 3 floats), as a tuple."""
    c = x[0] * k[0] + x[1] * k[1] + x[2] * k[2]
    t = (x[0] - c * k[0], x[1] - c * k[1], x[2] - c * k[2])
    n = math.sqrt(t[0] * t[0] + t[1] * t[1] + t[2] * t[2])
    n = n if n > 0.0 else 1.0
    return (t[0] / n, t[1] / n, t[2] / n)


def _signed_angle3(a, b, k):
    """Return _signed_angle for one triple of 3-vectors (sequences of floats)."""
    c = _cross3(a, b)
    return math.atan2(c[0] * k[0] + c[1] * k[1] + c[2] * k[2],
                      a[0] * b[0] + a[1] * b[1] + a[2] * b[2])


def _tangential(x, k):
    """Return the unit component of x in the tangent plane at unit vector k."""
    t = x - np.sum(x * k, axis=-1, keepdims=True) * k
    n = np.linalg.norm(t, axis=-1, keepdims=True)
    return t / np.where(n > 0.0, n, 1.0)


def _signed_angle(a, b, k):
    """Return the angle from a to b in the tangent plane at k, > 0 counter-clockwise (left)."""
    return np.arctan2(np.sum(_cross(a, b) * k, axis=-1), np.sum(a * b, axis=-1))
