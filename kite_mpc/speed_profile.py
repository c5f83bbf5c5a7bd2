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
The kite's speed along the MPC's horizon (issue: the model the realistic kite needs).

Loyd's crosswind speed of a kite reeling out at f v_w in the wind window is
``v = G v_w (cos(beta) cos(phi) - f)`` (the realistic plant, ``kite_mpc.plant``): it
changes by a factor of about two along a figure of eight. The OCP holds the measured
speed over its horizon unless it is told the speed of each shooting interval: here it
is predicted as the measured speed times the ratio of the wind-window factor at the
path point the kite reaches (s_Q plus the arc flown) to the one at Q, so neither the
wind speed nor the glide ratio need be known, only f.
"""

import numpy as np

#: how the MPC predicts the speed along its horizon (mpc.speed_model)
SPEED_MODELS = ('held', 'wind_window')
#: [-] the wind-window factor is not taken below this (the kite flies at the window's
#: edge at its floor speed, not at zero)
MIN_WINDOW = 0.05


def wind_window(phi, beta, reel_out_factor):
    """Return cos(beta) cos(phi) - f: Loyd's crosswind speed over G v_w (arrays or floats)."""
    return np.cos(beta) * np.cos(phi) - reel_out_factor


def speed_ahead(path, s_q, speed, times, reel_out_factor):
    """
    Return the speed [m/s] predicted at ``times`` [s] ahead (increasing, from 0).

    The kite is taken along the path from Q (arc length ``s_q`` [m]) at the predicted
    speed itself (one pass of the trapezoidal rule over the times, then the speeds
    again at the places so reached); ``speed`` [m/s] is the speed measured now.
    """
    times = np.asarray(times, dtype=float)

    def window(s):
        phi, beta = path.point(np.mod(s, path.length))
        return np.maximum(MIN_WINDOW, wind_window(phi, beta, reel_out_factor))
    here = float(window(s_q))

    def at(s):
        return speed * window(s) / here
    v = at(s_q + speed * times)
    t = np.concatenate(([0.0], times))
    vv = np.concatenate(([speed], v))
    flown = np.cumsum(0.5 * (vv[1:] + vv[:-1]) * np.diff(t))
    return at(s_q + flown)


def interval_speeds(path, s_q, speed, intervals, step, reel_out_factor):
    """Return the speed [m/s] at the midpoints of ``intervals`` intervals of ``step`` [s]."""
    return speed_ahead(path, s_q, speed, (np.arange(intervals) + 0.5) * step, reel_out_factor)


def for_controller(controller, path, s_q, speed):
    """
    Return the speeds [m/s] of ``controller``'s shooting intervals, or None (speed held).

    None unless its ``mpc.speed_model`` is wind_window and the path and Q (``s_q`` [m])
    are known; ``controller`` an MpcController, ``speed`` [m/s] the measured speed.
    """
    prm = controller.params
    if prm.speed_model != 'wind_window' or path is None or not np.isfinite(s_q):
        return None
    return interval_speeds(path, s_q, speed, controller.intervals, controller.ocp.step,
                           prm.reel_out_factor)
