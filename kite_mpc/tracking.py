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
The kite's position relative to the path: the closest point Q, d, the reference point R.

:class:`PathTracker` follows Q from call to call with the figure-of-eight crossing guard;
one kite in flight is computed on Python floats, arrays of kites (and the first call, a
reset, a lost kite) on numpy.  Frames and signs: :mod:`kite_mpc.sphere`.
"""

from dataclasses import dataclass
import math

import numpy as np

from kite_mpc.sphere import _cross, _cross3, _dot, _unit, local_basis, to_cartesian


@dataclass(frozen=True)
class Projection:
    """
    Kite position relative to the path (floats, or arrays shaped like the input).

    Vectors ``*_xyz`` are unit vectors in the ground frame, shape (..., 3).
    """

    s_q: object              # [m] arc length of the closest point Q
    phi_q: object            # [rad] azimuth of Q
    beta_q: object           # [rad] elevation of Q
    d: object                # [m] signed cross-track distance, > 0 left of travel
    tangent_east: object     # [-] unit tangent at Q, east component
    tangent_north: object    # [-] unit tangent at Q, north component
    curvature: object        # [1/m] geodesic curvature at Q, > 0 turning left
    s_r: object              # [m] arc length of the reference point R = Q + L0
    phi_r: object            # [rad] azimuth of R
    beta_r: object           # [rad] elevation of R
    global_search: object    # [-] True where the global search chose Q this call
    k_xyz: object            # [-] kite position
    q_xyz: object            # [-] Q
    t_xyz: object            # [-] tangent at Q
    r_xyz: object            # [-] R


class PathTracker:
    """
    Stateful projection of one kite (or an array of kites) with the crossing guard.

    Each call first follows the local closest point that continues the previous Q
    (the local maximum of k . p nearest in arc length, at most ``window`` away;
    default max(2 reacquire_distance, length / 20), at most length / 4: more than Q
    moves between two calls at any control rate above a few Hz).
    It keeps that branch while |d| <= ``reacquire_distance`` even where another
    branch is closer, so at the figure-of-eight crossing the signs of d and eta do
    not flip. Otherwise (first call, after reset, or lost) it searches globally: all
    local closest points within ``reacquire_distance`` of the nearest one are
    candidates, and the one whose tangent needs the smallest heading change is
    taken (the nearest one if no heading is given). Choose ``reacquire_distance``
    below the path's smallest radius of curvature, where the local closest point is
    unique and moves continuously.
    """

    def __init__(self, path, reacquire_distance: float, lookahead: float = 0.0,
                 window: float = None):
        """Set up for ``path``; lookahead [m] places R; window [m], see project()."""
        if not reacquire_distance > 0.0:
            raise ValueError('reacquire_distance must be > 0 [m]')
        self.path = path
        self.reacquire_distance = float(reacquire_distance)
        self.lookahead = float(lookahead)
        if window is None:
            window = min(0.25 * path.length, max(2.0 * reacquire_distance, 0.05 * path.length))
        self.window = float(window)
        self._s_prev = None

    def reset(self):
        """Forget the previous closest point: the next call searches globally."""
        self._s_prev = None

    def project(self, phi, beta, heading_east=None, heading_north=None, lookahead=None,
                active=None):
        """
        Project the kite at (phi, beta) [rad]; return a Projection.

        heading_east/north: the kite's velocity (any scale) in the local tangent
        plane, used to prefer the branch needing the smaller heading change.
        lookahead [m]: distance of R ahead of Q (default: the tracker's).
        active: optional boolean mask; where False the state is not updated.
        """
        scalar = np.ndim(phi) == 0 and np.ndim(beta) == 0
        if scalar and (active is None or np.ndim(active) == 0 and active):
            out = self._project_local(float(phi), float(beta), lookahead)
            if out is not None:
                return out
        phi = np.atleast_1d(np.asarray(phi, dtype=float))
        beta = np.atleast_1d(np.asarray(beta, dtype=float))
        phi, beta = np.broadcast_arrays(phi, beta)
        shape = phi.shape
        k = to_cartesian(phi, beta)
        if heading_east is not None and heading_north is not None:
            east, north, _ = local_basis(phi, beta)
            he = np.broadcast_to(np.asarray(heading_east, dtype=float), shape)
            hn = np.broadcast_to(np.asarray(heading_north, dtype=float), shape)
            vel = east * he[..., None] + north * hn[..., None]
        else:
            vel = None
        active = np.ones(shape, dtype=bool) if active is None else \
            np.broadcast_to(np.asarray(active, dtype=bool), shape)
        if self._s_prev is None or self._s_prev.shape != shape:
            self._s_prev = np.full(shape, np.nan)
        s_prev = self._s_prev
        path = self.path

        have_prev = np.isfinite(s_prev)
        s_q = np.zeros(shape)
        use_local = np.zeros(shape, dtype=bool)
        if np.any(have_prev):
            s_l, found = path.local_candidate(k[have_prev], s_prev[have_prev], self.window)
            near = found & (np.abs(path.signed_distance(k[have_prev], s_l))
                            <= self.reacquire_distance)
            s_q[have_prev] = s_l
            use_local[have_prev] = near
        need_global = ~use_local
        if np.any(need_global):
            s_q[need_global] = self._global(k[need_global],
                                            None if vel is None else vel[need_global])
        self._s_prev = np.where(active, s_q, s_prev)

        look = self.lookahead if lookahead is None else float(lookahead)
        fq = path.frame(s_q)
        q, t = fq['p'], fq['t']
        d = path.radius * np.arctan2(_dot(k, _cross(q, t)), _dot(k, q))
        s_r = np.mod(s_q + look, path.length)
        fr = path.frame(s_r)
        out = dict(s_q=s_q, phi_q=fq['phi'], beta_q=fq['beta'], d=d, tangent_east=fq['east'],
                   tangent_north=fq['north'], curvature=fq['curvature'], s_r=s_r,
                   phi_r=fr['phi'], beta_r=fr['beta'], global_search=need_global, k_xyz=k,
                   q_xyz=q, t_xyz=t, r_xyz=fr['p'])
        if scalar:
            out = {key: (val[0] if key.endswith('_xyz') else val[0].item())
                   for key, val in out.items()}
        return Projection(**out)

    def _project_local(self, phi, beta, lookahead):
        """
        Return project() for one kite that continues its previous Q, or None.

        The local branch of project() on Python floats (the common case of a tracked
        kite: no numpy overhead per call); None when it does not apply (first call,
        after reset, several kites, no local candidate, |d| beyond reacquire_distance):
        project() then takes its array path.
        """
        s_prev = self._s_prev
        if s_prev is None or s_prev.shape != (1,) or not math.isfinite(s_prev[0]):
            return None
        path = self.path
        cb = math.cos(beta)
        k = (cb * math.cos(phi), cb * math.sin(phi), math.sin(beta))
        s_q, found = path._local_candidate_scalar(k, float(s_prev[0]), self.window)
        if not found:
            return None
        phi_q, beta_q, q, t, east, north, curvature = path._frame_scalar(s_q)
        c = _cross3(q, t)
        d = path.radius * math.atan2(k[0] * c[0] + k[1] * c[1] + k[2] * c[2],
                                     k[0] * q[0] + k[1] * q[1] + k[2] * q[2])
        if not abs(d) <= self.reacquire_distance:
            return None
        self._s_prev = np.array([s_q])
        look = self.lookahead if lookahead is None else float(lookahead)
        s_r = (s_q + look) % path.length
        phi_r, beta_r, r, _, _, _, _ = path._frame_scalar(s_r)
        return Projection(s_q=s_q, phi_q=phi_q, beta_q=beta_q, d=d, tangent_east=east,
                          tangent_north=north, curvature=curvature, s_r=s_r, phi_r=phi_r,
                          beta_r=beta_r, global_search=False, k_xyz=np.array(k),
                          q_xyz=np.array(q), t_xyz=np.array(t), r_xyz=np.array(r))

    def _global(self, k, vel):
        """Choose among the local closest points as documented in the class."""
        path = self.path
        cand = path.closest_candidates(k)                       # (..., c)
        dist = np.abs(path.signed_distance(k[..., None, :], cand))
        admissible = dist <= np.min(dist, axis=-1, keepdims=True) + self.reacquire_distance
        if vel is None:
            cost = dist
        else:
            t = path.tangent_xyz(cand)
            kk = k[..., None, :]
            t = _unit(t - _dot(t, kk)[..., None] * kk)          # carried to the kite
            v = vel[..., None, :]
            change = np.arctan2(np.linalg.norm(_cross(v, t), axis=-1), _dot(v, t))
            cost = change + 1e-6 * dist
        cost = np.where(admissible, cost, np.inf)
        i = np.argmin(cost, axis=-1)
        return np.take_along_axis(cand, i[..., None], axis=-1)[..., 0]
