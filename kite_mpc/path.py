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
The path on the sphere and its arc-length table (the projection onto it: kite_mpc.tracking).

Frames, angles and the metric: :mod:`kite_mpc.sphere`.

A path is a closed curve parameterised by arc length s in [0, length), s growing in
the direction of travel, stored as a periodic cubic spline of (phi(s), beta(s)) on a
uniform arc-length table. All evaluation methods take floats or numpy arrays.
"""

from dataclasses import dataclass
import math
import os

import numpy as np

from kite_mpc.local_model import wrap_angle
from kite_mpc.path_table import _is_clockwise, read_csv_table, write_csv_table  # noqa: F401
from kite_mpc.sphere import (_cross, _cross3, _dot, _unit, from_cartesian, heading_of,
                             local_basis, to_cartesian)

SHAPES = ('lemniscate', 'ellipse', 'great_circle', 'csv')

#: design margin of :func:`check_flyable`: the path may use at most 1/1.25 = 80 % of
#: the lateral acceleration full roll gives, the rest is left for corrections.
FLYABLE_MARGIN = 1.25


@dataclass(frozen=True)
class PathParams:
    """
    Shape and placement of the reference path (all angles in radians).

    ``shape``:

    * ``'lemniscate'``: lemniscate of Gerono in the (phi, beta) chart,
      ``phi = phi_c + W/2 sin(u)``, ``beta = beta_c + H/2 sin(2 u)``: a figure-of-eight
      with its crossing at the centre and lobes left and right.
    * ``'ellipse'``: ``phi = phi_c + W/2 cos(u)``, ``beta = beta_c + H/2 sin(u)``.
    * ``'great_circle'``: the great circle through the centre that is horizontal
      there (its highest point); width/height unused. Half of it lies below the
      horizon: it is meant for tests of the straight-path (local) model.
    * ``'csv'``: a table of (phi, beta) points from ``csv_file`` (for example an
      optimal-control solution), made into a smooth periodic curve: see
      :func:`read_csv_table`. Centre, width and height are not used (the table is
      taken as absolute angles); the table is reversed if its sense differs from
      ``clockwise``.

    ``width`` and ``height`` are FULL extents: the default 60 deg x 12 deg is
    phi_c +- 30 deg and beta_c +- 6 deg.

    ``clockwise`` (the paper flies clockwise) is the sense of travel seen from the
    ground station looking downwind (screen right = -phi, up = +beta). For the
    ellipse and the great circle it means the kite moves to the ground station's
    right (towards -phi) along the top. For the figure-of-eight it means the lobe
    on the ground station's right (phi < phi_c) is flown clockwise and the other one
    counter-clockwise: the kite flies UP through the crossing and turns downward at
    the outer ends. (The view from outside the sphere is the mirror image, so a
    clockwise ellipse is counter-clockwise in a plot with phi to the right.)
    """

    shape: str = 'lemniscate'                    # [-] one of SHAPES
    center_azimuth: float = 0.0                  # [rad] phi of the centre
    center_elevation: float = math.radians(26)   # [rad] beta of the centre
    width: float = math.radians(60)              # [rad] full azimuth extent
    height: float = math.radians(12)             # [rad] full elevation extent
    clockwise: bool = True                       # [-] sense of travel (see above)
    csv_file: str = ''                           # [-] table for shape 'csv'
    samples: int = 1024                          # [-] knots of the arc-length table


class UnflyablePathError(ValueError):
    """The path bends more tightly than the kite can turn."""


# ----------------------------------------------------------------- periodic spline


class _PeriodicSpline:
    """Uniform periodic cubic spline of several columns y[i, :] at knots i * h."""

    def __init__(self, values, period):
        values = np.asarray(values, dtype=float)
        self.n = values.shape[0]
        self.period = float(period)
        self.h = self.period / self.n
        self.y = values
        # (M[i-1] + 4 M[i] + M[i+1]) / 6 = (y[i+1] - 2 y[i] + y[i-1]) / h^2: circulant.
        rhs = (np.roll(values, -1, axis=0) - 2.0 * values + np.roll(values, 1, axis=0))
        rhs /= self.h ** 2
        k = np.arange(self.n)
        lam = (4.0 + 2.0 * np.cos(2.0 * np.pi * k / self.n)) / 6.0
        self.m = np.real(np.fft.ifft(np.fft.fft(rhs, axis=0) / lam[:, None], axis=0))
        self._lists = None       # y, m as nested lists (scalar())

    def __call__(self, x, order=2):
        """Return (value, first, second derivative), each shaped x.shape + (columns,)."""
        x = np.asarray(x, dtype=float)
        u = np.mod(x, self.period) / self.h
        i = np.floor(u).astype(int)
        t = (u - i)[..., None]
        i = np.mod(i, self.n)
        j = np.mod(i + 1, self.n)
        y0, y1, m0, m1 = self.y[i], self.y[j], self.m[i], self.m[j]
        h = self.h
        s = 1.0 - t
        val = s * y0 + t * y1 + h * h / 6.0 * ((s ** 3 - s) * m0 + (t ** 3 - t) * m1)
        d1 = (y1 - y0) / h + h / 6.0 * (-(3.0 * s * s - 1.0) * m0 + (3.0 * t * t - 1.0) * m1)
        d2 = s * m0 + t * m1
        return val, d1, d2

    def scalar(self, x):
        """Return (value, first, second derivative) at one float x, as lists of floats."""
        if self._lists is None:
            self._lists = (self.y.tolist(), self.m.tolist())
        ys, ms = self._lists
        h = self.h
        u = (x % self.period) / h
        i = math.floor(u)
        t = u - i
        i %= self.n
        j = (i + 1) % self.n
        y0, y1, m0, m1 = ys[i], ys[j], ms[i], ms[j]
        s = 1.0 - t
        c = h * h / 6.0
        a, b = s ** 3 - s, t ** 3 - t
        e, f = -(3.0 * s * s - 1.0), 3.0 * t * t - 1.0
        g = h / 6.0
        val = [s * y0[c_] + t * y1[c_] + c * (a * m0[c_] + b * m1[c_]) for c_ in (0, 1)]
        d1 = [(y1[c_] - y0[c_]) / h + g * (e * m0[c_] + f * m1[c_]) for c_ in (0, 1)]
        d2 = [s * m0[c_] + t * m1[c_] for c_ in (0, 1)]
        return val, d1, d2


# --------------------------------------------------------------------------- path


def _shape_function(params):
    """Return (f(u) -> (phi, beta), period of u) of an analytic shape."""
    pc, bc = params.center_azimuth, params.center_elevation
    a, b = 0.5 * params.width, 0.5 * params.height
    sense = 1.0 if params.clockwise else -1.0
    if params.shape == 'lemniscate':
        # u increasing: phi' > 0, beta' > 0 at the crossing (up through the centre).
        def f(u):
            u = sense * u
            return pc + a * np.sin(u), bc + b * np.sin(2.0 * u)
    elif params.shape == 'ellipse':
        # u increasing: phi' < 0 at the top (to the ground station's right).
        def f(u):
            u = sense * u
            return pc + a * np.cos(u), bc + b * np.sin(u)
    elif params.shape == 'great_circle':
        p0 = to_cartesian(pc, bc)
        east, north, _ = local_basis(pc, bc)
        direction = -sense * east  # towards -phi when clockwise

        def f(u):
            xyz = np.cos(u)[..., None] * p0 + np.sin(u)[..., None] * direction
            return from_cartesian(xyz)
    else:
        raise ValueError(f'unknown path shape {params.shape!r}: use one of {SHAPES}')
    return f, 2.0 * np.pi


def _arc_length_table(f, period_u, samples, radius, oversample=16):
    """Sample f at knots equally spaced in arc length; return (phi, beta, length)."""
    m = samples * oversample
    u = np.linspace(0.0, period_u, m + 1)
    phi, beta = f(u[:-1])
    xyz = to_cartesian(phi, beta)
    chord = np.linalg.norm(np.roll(xyz, -1, axis=0) - xyz, axis=-1)
    seg = 2.0 * radius * np.arcsin(np.clip(0.5 * chord, 0.0, 1.0))
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    length = cum[-1]
    if not np.isfinite(length) or length <= 0.0:
        raise ValueError('path has zero length')
    s_knots = np.arange(samples) * (length / samples)
    u_knots = np.interp(s_knots, cum, u)
    phi_k, beta_k = f(u_knots)
    return np.asarray(phi_k, dtype=float), np.asarray(beta_k, dtype=float), length


class SpherePath:
    """
    Closed curve on the sphere of radius ``radius``, parameterised by arc length [m].

    Built by :func:`make_path`. ``length`` [m] is the path's length; every method
    is periodic in s with that period and s grows in the direction of travel.
    """

    def __init__(self, phi_knots, beta_knots, length, radius, params=None):
        """Store the arc-length table (phi, beta at s = i * length / n) as a spline."""
        self.radius = float(radius)
        self.length = float(length)
        self.params = params
        # a path around the zenith axis (a great circle) winds phi by 2 pi: spline the
        # periodic part phi - winding 2 pi s / length.
        phi_knots = np.unwrap(np.asarray(phi_knots, dtype=float))
        n = len(phi_knots)
        step = phi_knots[-1] - phi_knots[-2]
        self._winding = int(np.rint((phi_knots[-1] + step - phi_knots[0]) / (2.0 * np.pi)))
        self._phi_rate = 2.0 * np.pi * self._winding / self.length
        s_knots = np.arange(n) * (self.length / n)
        self._spline = _PeriodicSpline(
            np.stack([phi_knots - self._phi_rate * s_knots, beta_knots], axis=-1), length)
        self.knot_s = np.arange(len(phi_knots)) * self._spline.h
        self.knot_xyz = to_cartesian(phi_knots, beta_knots)  # unit vectors
        self._r_min = None
        self._knot_list = None      # knot_xyz as a list (the scalar fast path)

    # ---------------------------------------------------------------- evaluation
    def _spline_eval(self, s):
        """Return (value, first, second derivative) of (phi, beta) at s, (..., 2) each."""
        val, d1, d2 = self._spline(s)
        if self._winding:
            val = val.copy()
            val[..., 0] = wrap_angle(val[..., 0] + self._phi_rate * np.mod(s, self.length))
            d1 = d1.copy()
            d1[..., 0] += self._phi_rate
        return val, d1, d2

    def _eval(self, s, spline=None):
        """Return (p, p', p'') of the unit-sphere position w.r.t. s [m], shape (..., 3)."""
        val, d1, d2 = self._spline_eval(s) if spline is None else spline
        phi, beta = val[..., 0], val[..., 1]
        dphi, dbeta = d1[..., 0], d1[..., 1]
        ddphi, ddbeta = d2[..., 0], d2[..., 1]
        sp, cp, sb, cb = np.sin(phi), np.cos(phi), np.sin(beta), np.cos(beta)
        shape = phi.shape + (3,)
        p, dp, ddp = np.empty(shape), np.empty(shape), np.empty(shape)
        p[..., 0], p[..., 1], p[..., 2] = cb * cp, cb * sp, sb
        # p' = p_phi phi' + p_beta beta' with p_phi = cb e_phi, p_beta = e_beta;
        # p'' = p_phiphi phi'^2 + 2 p_phibeta phi' beta' - p beta'^2 + p_phi phi'' + p_beta beta''
        # with p_phiphi = -cb (cp, sp, 0) and p_phibeta = -sb e_phi.
        a = cb * dphi
        dp[..., 0] = -sp * a - sb * cp * dbeta
        dp[..., 1] = cp * a - sb * sp * dbeta
        dp[..., 2] = cb * dbeta
        east = cb * ddphi - 2.0 * sb * dphi * dbeta
        north = ddbeta
        radial_phi = -cb * dphi * dphi
        ddp[..., 0] = -sp * east - sb * cp * north + cp * radial_phi - p[..., 0] * dbeta ** 2
        ddp[..., 1] = cp * east - sb * sp * north + sp * radial_phi - p[..., 1] * dbeta ** 2
        ddp[..., 2] = cb * north - p[..., 2] * dbeta ** 2
        return p, dp, ddp

    # ------------------------------------------- one float s (the guidance node's path)
    # The same formulas as _spline_eval, _eval and frame on Python floats: a call on one
    # kite costs microseconds instead of numpy's per-call overhead. Equal to the array
    # versions up to rounding (test_path.py: the scalar fast path).
    def _eval_scalar(self, s):
        """Return (p, p', p'', phi, beta, phi', beta') at one float s; vectors as tuples."""
        (phi, beta), (dphi, dbeta), (ddphi, ddbeta) = self._spline.scalar(s)
        if self._winding:
            w = (phi + self._phi_rate * (s % self.length) + math.pi) % (2.0 * math.pi) - math.pi
            phi = math.pi if w == -math.pi else w
            dphi += self._phi_rate
        sp, cp, sb, cb = math.sin(phi), math.cos(phi), math.sin(beta), math.cos(beta)
        p = (cb * cp, cb * sp, sb)
        a = cb * dphi
        dp = (-sp * a - sb * cp * dbeta, cp * a - sb * sp * dbeta, cb * dbeta)
        east = cb * ddphi - 2.0 * sb * dphi * dbeta
        north = ddbeta
        radial_phi = -cb * dphi * dphi
        db2 = dbeta ** 2
        ddp = (-sp * east - sb * cp * north + cp * radial_phi - p[0] * db2,
               cp * east - sb * sp * north + sp * radial_phi - p[1] * db2,
               cb * north - p[2] * db2)
        return p, dp, ddp, phi, beta, dphi, dbeta

    def _frame_scalar(self, s):
        """Return (phi, beta, p, t, east, north, curvature) at one float s (see frame)."""
        p, dp, ddp, phi, beta, dphi, dbeta = self._eval_scalar(s)
        r = self.radius
        east = r * math.cos(beta) * dphi
        north = r * dbeta
        speed = math.hypot(east, north)
        scale = speed / r
        t = (dp[0] / scale, dp[1] / scale, dp[2] / scale)
        c = _cross3(dp, ddp)
        curvature = r ** 2 * (p[0] * c[0] + p[1] * c[1] + p[2] * c[2]) / speed ** 3
        return phi, beta, p, t, east / speed, north / speed, curvature

    def _refine_scalar(self, k, s, iterations=3):
        """Return _refine(k, s) for one unit vector k (a tuple) and one float s."""
        h = self._spline.h
        for _ in range(iterations):
            _, dp, ddp, _, _, _, _ = self._eval_scalar(s)
            g1 = k[0] * dp[0] + k[1] * dp[1] + k[2] * dp[2]
            g2 = k[0] * ddp[0] + k[1] * ddp[1] + k[2] * ddp[2]
            step = -g1 / g2 if g2 < 0.0 else math.copysign(h, g1) if g1 else 0.0
            s = s + min(h, max(-h, step))
        return s % self.length

    def _local_candidate_scalar(self, k, s_prev, window):
        """Return local_candidate(k, s_prev, window) for one kite: (s, found)."""
        if self._knot_list is None:
            self._knot_list = self.knot_xyz.tolist()
        knots, n, h = self._knot_list, len(self.knot_s), self._spline.h
        w = int(min(n // 2 - 1, max(2, math.ceil(window / h))))
        i0 = round(s_prev / h)
        g = {}

        def dot(o):   # k . p at the knot offset o from i0
            if o not in g:
                x = knots[(i0 + o) % n]
                g[o] = k[0] * x[0] + k[1] * x[1] + k[2] * x[2]
            return g[o]
        # the nearest interior local maximum; on a tie of |offset| the one behind (argmin)
        for m in range(w):
            for o in ((0,) if m == 0 else (-m, m)):
                c = dot(o)
                if c >= dot(o - 1) and c > dot(o + 1):
                    return self._refine_scalar(k, float(self.knot_s[(i0 + o) % n])), True
        return self._refine_scalar(k, float(self.knot_s[(i0 - w) % n])), False

    def frame(self, s):
        """
        Return a dict of path quantities at s (one spline evaluation).

        Keys: phi, beta [rad]; p, t (unit position and tangent, ground frame, (..., 3));
        east, north (unit tangent in the local plane); curvature [1/m] (geodesic,
        > 0 turning left).
        """
        spline = self._spline_eval(s)
        p, dp, ddp = self._eval(s, spline)
        val, d1, _ = spline
        east = self.radius * np.cos(val[..., 1]) * d1[..., 0]
        north = self.radius * d1[..., 1]
        speed = np.hypot(east, north)
        return dict(phi=val[..., 0], beta=val[..., 1], p=p,
                    t=dp / (speed / self.radius)[..., None],
                    east=east / speed, north=north / speed,
                    curvature=self.radius ** 2 * _dot(p, _cross(dp, ddp)) / speed ** 3)

    def point(self, s):
        """Return (phi, beta) [rad] at arc length s [m] (periodic)."""
        val, _, _ = self._spline_eval(s)
        return val[..., 0], val[..., 1]

    def point_xyz(self, s):
        """Return the unit position vector(s) at arc length s (ground frame)."""
        return self._eval(s)[0]

    def tangent_xyz(self, s):
        """Return the unit tangent vector(s) in the direction of travel (ground frame)."""
        return _unit(self._eval(s)[1])

    def tangent(self, s):
        """Return (east, north) of the unit tangent vector in the local tangent plane."""
        val, d1, _ = self._spline_eval(s)
        east = self.radius * np.cos(val[..., 1]) * d1[..., 0]
        north = self.radius * d1[..., 1]
        norm = np.hypot(east, north)
        return east / norm, north / norm

    def heading(self, s):
        """Return the heading [rad] of the direction of travel (from north towards east)."""
        return heading_of(*self.tangent(s))

    def curvature(self, s):
        """Return the geodesic curvature [1/m] at s, positive when the path turns left."""
        # P = r p: kappa_g = n . (P' x P'') / |P'|^3 with n = p.
        return self.frame(s)['curvature']

    def curvature_radius_min(self):
        """Return the smallest radius of geodesic curvature [m] of the path."""
        if self._r_min is None:
            s = np.arange(8 * len(self.knot_s)) * (self.length / (8 * len(self.knot_s)))
            kmax = float(np.max(np.abs(self.curvature(s))))
            self._r_min = math.inf if kmax == 0.0 else 1.0 / kmax
        return self._r_min

    def sample(self, n):
        """Return (phi, beta) arrays of n points equally spaced in s (for nav_msgs/Path)."""
        return self.point(np.arange(int(n)) * (self.length / int(n)))

    def offset_point(self, s, d):
        """
        Return (phi, beta, heading) of the point at signed distance d [m] from s.

        The point lies on the geodesic through the path point at s normal to the path,
        to the LEFT of the direction of travel for d > 0; heading [rad] is the path's
        direction carried there along that geodesic (parallel to the path).
        """
        q = self.point_xyz(s)
        t = self.tangent_xyz(s)
        left = _cross(q, t)
        ang = np.asarray(d, dtype=float)[..., None] / self.radius
        k = np.cos(ang) * q + np.sin(ang) * left
        phi, beta = from_cartesian(k)
        east, north, _ = local_basis(phi, beta)
        return phi, beta, heading_of(_dot(t, east), _dot(t, north))

    # ---------------------------------------------------------------- projection
    def _refine(self, k, s0, iterations=3):
        """Newton-maximise k . p(s) near s0 (the closest point), kept within one knot."""
        h = self._spline.h
        s = np.array(s0, dtype=float)
        for _ in range(iterations):
            _, dp, ddp = self._eval(s)
            g1 = _dot(k, dp)
            g2 = _dot(k, ddp)
            step = np.where(g2 < 0.0, -g1 / np.where(g2 < 0.0, g2, -1.0), np.sign(g1) * h)
            s = s + np.clip(step, -h, h)
        return np.mod(s, self.length)

    def closest_candidates(self, k, count=4):
        """
        Return the arc lengths (shape (..., count)) of local closest points to k.

        k: unit position vectors (..., 3). Candidates are the local maxima of k . p
        over the knot table (the nearest ones), refined by Newton; missing ones are
        filled with the best.
        """
        g = k @ self.knot_xyz.T                       # (..., n)
        prev = np.concatenate([g[..., -1:], g[..., :-1]], axis=-1)
        nxt = np.concatenate([g[..., 1:], g[..., :1]], axis=-1)
        score = np.where((g >= prev) & (g > nxt), g, -np.inf)
        count = min(count, g.shape[-1])
        idx = np.argpartition(-score, count - 1, axis=-1)[..., :count]
        top = np.take_along_axis(score, idx, axis=-1)
        best = np.take_along_axis(idx, np.argmax(top, axis=-1)[..., None], axis=-1)
        idx = np.where(np.isfinite(top), idx, best)
        return self._refine(k[..., None, :], self.knot_s[idx])

    def local_candidate(self, k, s_prev, window):
        """
        Return (s, found): the local closest point continuing s_prev within +-window [m].

        It is the local maximum of k . p over the knots within the window nearest in
        arc length to s_prev, refined; found is False where the window holds none.
        """
        n = len(self.knot_s)
        h = self._spline.h
        w = int(min(n // 2 - 1, max(2, math.ceil(window / h))))
        offsets = np.arange(-w, w + 1)
        i0 = np.rint(np.asarray(s_prev) / h).astype(int)
        idx = np.mod(i0[..., None] + offsets, n)
        g = np.einsum('...j,...ij->...i', k, self.knot_xyz[idx])
        is_max = np.zeros(g.shape, dtype=bool)
        is_max[..., 1:-1] = (g[..., 1:-1] >= g[..., :-2]) & (g[..., 1:-1] > g[..., 2:])
        dist = np.where(is_max, np.abs(offsets), n)
        j = np.argmin(dist, axis=-1)
        found = np.take_along_axis(dist, j[..., None], axis=-1)[..., 0] < n
        s0 = self.knot_s[np.take_along_axis(idx, j[..., None], axis=-1)[..., 0]]
        return self._refine(k, s0), found

    def wrap_s(self, ds):
        """Wrap an arc-length difference to [-length/2, length/2)."""
        return np.mod(np.asarray(ds, dtype=float) + 0.5 * self.length, self.length) \
            - 0.5 * self.length

    def signed_distance(self, k, s):
        """Return the signed geodesic distance [m] of unit vectors k from the path point s."""
        f = self.frame(s)
        return self.radius * np.arctan2(_dot(k, _cross(f['p'], f['t'])), _dot(k, f['p']))


# ---------------------------------------------------------------------- CSV tables


def _csv_shape_function(params):
    phi, beta = read_csv_table(params.csv_file)
    if _is_clockwise(phi, beta) != params.clockwise:
        phi, beta = phi[::-1].copy(), beta[::-1].copy()
    n = len(phi)
    spline = _PeriodicSpline(np.stack([phi, beta], axis=-1), float(n))

    def f(u):
        val, _, _ = spline(u)
        return val[..., 0], val[..., 1]
    return f, float(n)


def make_path(params: PathParams, tether_length: float) -> SpherePath:
    """Build the arc-length parameterised path of ``params`` on a sphere of that radius [m]."""
    if not (math.isfinite(tether_length) and tether_length > 0.0):
        raise ValueError(f'tether_length must be > 0 [m], got {tether_length}')
    if params.samples < 16:
        raise ValueError(f'samples must be >= 16, got {params.samples}')
    if params.shape == 'csv':
        if not params.csv_file:
            raise ValueError("shape 'csv' needs csv_file")
        if not os.path.isfile(params.csv_file):
            raise ValueError(f'path table {params.csv_file!r} not found')
        f, period = _csv_shape_function(params)
    else:
        if params.shape in ('lemniscate', 'ellipse') and not (
                params.width > 0.0 and params.height > 0.0):
            raise ValueError('path width and height must be > 0 [rad]')
        f, period = _shape_function(params)
    phi, beta, length = _arc_length_table(f, period, params.samples, tether_length)
    if params.shape != 'great_circle' and not (
            np.all(beta > 0.0) and np.all(beta < 0.5 * math.pi)):
        raise ValueError(
            f'path leaves the kite domain 0 < beta < 90 deg: beta in '
            f'[{math.degrees(beta.min()):.1f}, {math.degrees(beta.max()):.1f}] deg; '
            f'change center_elevation or height')
    return SpherePath(phi, beta, length, tether_length, params)


def kite_turn_radius_min(kite):
    """Return the kite's smallest turn radius m / (1/2 rho A C_L sin psi_max) [m] (eq. 1)."""
    return kite.mass / (0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient
                        * math.sin(kite.psi_max))


def check_flyable(path, kite, margin=FLYABLE_MARGIN):
    """
    Raise UnflyablePathError unless margin * (kite's smallest turn radius) < path's.

    The lateral acceleration of full roll, v^2 / R = F_lift sin(psi_max) / m (eq. 1),
    gives a turn radius independent of the speed. With the default margin 1.25 the
    path needs at most 80 % of it where it bends most; the rest is the guidance
    law's authority to correct errors there.
    """
    r_kite = kite_turn_radius_min(kite)
    r_path = path.curvature_radius_min()
    if not margin * r_kite < r_path:
        raise UnflyablePathError(
            f'path not flyable: its smallest radius of curvature is {r_path:.1f} m but the '
            f'kite turns no tighter than {r_kite:.1f} m (m={kite.mass} kg, '
            f'A={kite.wing_area} m^2, C_L={kite.lift_coefficient}, '
            f'psi_max={math.degrees(kite.psi_max):.1f} deg), and the margin {margin} '
            f'needs {margin * r_kite:.1f} m. Make the path larger (increase height, '
            f'decrease width of a figure-of-eight), lengthen the tether, or raise psi_max.')
