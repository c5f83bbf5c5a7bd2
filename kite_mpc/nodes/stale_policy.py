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
What the mpc node sends when its newest guidance is stale (older than mpc.state_timeout).

For ``mpc.stale_hold`` more seconds the last guidance roll K_GL is held (the guidance
law's last command: no jump for a short drop-out); then the kite LOITERS: a constant
roll of ``mpc.stale_roll`` in the direction it was turning, a small circle of radius
m / (1/2 rho A C_L sin psi) (eq. 1) around where it is, so that it stays in the wind
window until the state comes back. ``stale_roll`` = 0 flies wings level (a great circle,
which from the lower half of the eight reaches the ground within seconds). A pure
function of the age: no ROS, no state (tested in test_stale_policy.py).
"""

import math

LAW_HOLD, LAW_LOITER, LAW_LEVEL = 'hold', 'loiter', 'level'


def is_stale(age, state_timeout):
    """Return True if guidance ``age`` [s] old is too old for the MPC (or not a number)."""
    return not age <= state_timeout


def stale_command(k_gl, age, state_timeout, stale_hold, stale_roll):
    """
    Return (roll [rad], law) for guidance ``age`` [s] old, given it is stale.

    ``k_gl`` [rad]: the newest guidance roll; hold it up to state_timeout + stale_hold,
    then loiter with |roll| = stale_roll in its turn direction (level if stale_roll = 0).
    """
    if age <= state_timeout + stale_hold:
        return k_gl, LAW_HOLD
    if stale_roll == 0.0:
        return 0.0, LAW_LEVEL
    return math.copysign(stale_roll, k_gl), LAW_LOITER
