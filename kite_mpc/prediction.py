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
Where the kite will be: the MPC's predicted (d, eta2) over the horizon put on the sphere.

The OCP predicts the cross-track distance d and the heading error eta2 relative to a
path point that moves along the path; its arc length advances at the Frenet rate
ds/dt = v cos(eta2) / (1 - kappa d) (``local_model.frenet_rate``, as in the OCP).
Each predicted point is the path point at that arc length offset by d along the normal
geodesic (SpherePath.offset_point). Used for ``mpc_prediction`` (rviz, Foxglove, bags).
"""

import numpy as np

from kite_mpc.local_model import frenet_rate


def predicted_positions(path, s_q, predicted, speed, step, curvature=0.0):
    """
    Return (phi, beta) [rad] arrays of the predicted kite positions, or two empty arrays.

    ``predicted``: (N+1, 2) of (d [m], eta2 [rad]) at the shooting nodes, ``step`` [s]
    apart, starting at the path point of arc length ``s_q`` [m]; ``speed`` [m/s] and
    ``curvature`` [1/m] as the OCP had them: one value (held) or N (one per interval).
    Points that are not finite (no prediction) give empty arrays.
    """
    x = np.asarray(predicted, dtype=float)
    if x.ndim != 2 or x.shape[0] < 1 or x.shape[1] != 2 or not np.all(np.isfinite(x)) \
            or not (np.isfinite(s_q) and np.all(np.isfinite(speed)) and step > 0.0):
        return np.empty(0), np.empty(0)
    d, eta2 = x[:, 0], x[:, 1]

    def per_node(value):           # one value per interval, the last one's at the end
        if x.shape[0] == 1:
            return np.asarray(value, dtype=float).reshape(-1)[:1]
        v = np.broadcast_to(np.asarray(value, dtype=float).reshape(-1), (x.shape[0] - 1,))
        return np.append(v, v[-1:])
    rate = frenet_rate(d, eta2, per_node(speed), per_node(curvature))   # the OCP's s'
    s = s_q + np.concatenate([[0.0], np.cumsum(0.5 * (rate[:-1] + rate[1:]) * step)])
    phi, beta, _ = path.offset_point(np.mod(s, path.length), d)
    return np.asarray(phi, dtype=float), np.asarray(beta, dtype=float)
