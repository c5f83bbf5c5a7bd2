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
Positions and directions on the sphere of the tether: frames, conversions, small vector helpers.

Frames and angles (used by the plant, the guidance law and the nodes alike):

* Ground frame at the ground station: x downwind, y to the LEFT of an observer
  looking downwind, z up (REP 103). The kite on a tether of length r sits at
  ``r (cos(beta) cos(phi), cos(beta) sin(phi), sin(beta))``: azimuth ``phi`` is a yaw
  about z from the downwind direction (positive to the left seen from the ground
  station), elevation ``beta`` is measured up from the ground. See
  :func:`to_cartesian`. The kite's domain is ``0 < beta < pi/2``.
* Local tangent plane at the kite: ``east`` = e_phi (direction of increasing phi),
  ``north`` = e_beta (towards the zenith), outward normal n = e_phi x e_beta. A chart
  plot with phi to the right and beta up is therefore the view from OUTSIDE the
  sphere (from downwind, looking back at the ground station); the ground station
  sees it mirrored left-right.
* Metric (design notes §3): ``ds^2 = r^2 (cos(beta)^2 dphi^2 + dbeta^2)``; every
  length here (arc length s, d, L0, curvature radii) is metres on the sphere.
* Signs follow :mod:`kite_mpc.local_model`: d > 0 when the kite is to the LEFT of
  the direction of travel seen from outside the sphere (left = n x t).
"""

import numpy as np


def to_cartesian(phi, beta, radius=1.0):
    """Return the position [m] (x downwind, y left, z up) of (phi, beta) at ``radius``."""
    phi = np.asarray(phi, dtype=float)
    beta = np.asarray(beta, dtype=float)
    cb = np.cos(beta)
    return radius * np.stack([cb * np.cos(phi), cb * np.sin(phi), np.sin(beta)], axis=-1)


def from_cartesian(xyz):
    """Return (phi, beta) [rad] of a position (any length > 0) in the ground frame."""
    xyz = np.asarray(xyz, dtype=float)
    x, y, z = xyz[..., 0], xyz[..., 1], xyz[..., 2]
    return np.arctan2(y, x), np.arctan2(z, np.hypot(x, y))


def local_basis(phi, beta):
    """Return the unit vectors (east = e_phi, north = e_beta, n outward) at (phi, beta)."""
    phi = np.asarray(phi, dtype=float)
    beta = np.asarray(beta, dtype=float)
    sp, cp, sb, cb = np.sin(phi), np.cos(phi), np.sin(beta), np.cos(beta)
    zero = np.zeros_like(phi + beta)
    east = np.stack([-sp + zero, cp + zero, zero], axis=-1)
    north = np.stack([-sb * cp, -sb * sp, cb + zero], axis=-1)
    normal = np.stack([cb * cp, cb * sp, sb + zero], axis=-1)
    return east, north, normal


def _dot(a, b):
    return np.einsum('...i,...i->...', a, b)


def _cross(a, b):
    """Cross product of (..., 3) arrays (cheaper than np.cross for small arrays)."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


def _cross3(a, b):
    """Cross product of two 3-sequences of floats, as a tuple."""
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _unit(a):
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    return a / np.where(n > 0.0, n, 1.0)


def heading_of(east, north):
    """Return the heading [rad] of a tangent vector: angle from north towards east."""
    return np.arctan2(east, north)
