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
The excitation manoeuvre for system identification: roll steps or a chirp on top of K_GL.

The command is ``clip(K_GL + e(t), -psi_max, psi_max)``: the guidance law keeps the kite on
its path (it is globally attracting) while the offset ``e(t)`` excites the roll actuator
and the turn rate. ``e`` is zero outside the manoeuvre's window and whenever the kite is
outside the safe bounds (|d| above ``max_distance`` or the elevation below
``min_elevation``), so the law alone brings it back. Kinds:

* ``steps``: a seeded random sequence of +-``amplitude`` held ``dwell`` to 3 ``dwell`` s
  each (a random binary sequence: flat spectrum up to about 1 / dwell);
* ``rate``: the steps with every level the opposite of the one before (each step
  ``2 amplitude``): with ``amplitude`` above ``R T_r / 2`` (R the actuator's rate limit,
  T_r its lag; 10 deg for 0.7 rad/s and 0.25 s) the steps drive the actuator into its
  rate limit, which ``identify`` then fits;
* ``chirp``: ``amplitude sin(2 pi f(t) t)``, f sweeping from ``f_start`` to ``f_end``
  exponentially over the duration.

ROS-free; the ``excite`` node (:mod:`kite_mpc.flightlog.excite_node`) flies it through ROS.
"""

from dataclasses import dataclass
import math

import numpy as np

KINDS = ('steps', 'chirp', 'rate')


@dataclass(frozen=True)
class ExcitationParams:
    """The manoeuvre (defaults: 5 deg steps for 20 s, only within 10 m of the path)."""

    kind: str = 'steps'                      # [-] 'steps' | 'chirp' | 'rate'
    amplitude: float = math.radians(5.0)     # [rad] size of the roll offset
    start: float = 0.0                       # [s] from the first command
    duration: float = 20.0                   # [s] length of the manoeuvre
    dwell: float = 0.4                       # [s] steps: shortest hold of one level
    f_start: float = 0.2                     # [Hz] chirp: first frequency
    f_end: float = 2.0                       # [Hz] chirp: last frequency
    max_distance: float = 10.0               # [m] no offset while |d| is above this
    min_elevation: float = math.radians(10.0)  # [rad] no offset below this elevation
    seed: int = 0                            # [-] steps: seed of the sequence

    def __post_init__(self):
        """Check the values (ValueError naming the field)."""
        if self.kind not in KINDS:
            raise ValueError(f'kind must be one of {KINDS}, got {self.kind!r}')
        for name in ('amplitude', 'duration', 'dwell', 'f_start', 'f_end', 'max_distance'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be > 0, got {value!r}')
        if self.amplitude > math.radians(30.0):
            raise ValueError('amplitude above 30 deg is not a safe excitation')


class Excitation:
    """The offset e(t) of one manoeuvre (the step sequence drawn once from the seed)."""

    def __init__(self, params: ExcitationParams = ExcitationParams()):
        """Draw the step times and signs."""
        self.params = p = params
        rng = np.random.default_rng(p.seed)
        edges, signs, t, sign = [0.0], [], 0.0, 1.0
        while t < p.duration:
            signs.append(sign)
            t += p.dwell * (1.0 + 2.0 * rng.random())
            edges.append(t)
            flip = rng.random() < 0.7 or p.kind == 'rate'
            sign = -sign if flip else sign
        self._edges = np.array(edges)
        self._signs = np.array(signs)

    def offset(self, t):
        """Return e(t) [rad], ``t`` [s] from the first command (0 outside the window)."""
        p = self.params
        tau = t - p.start
        if not 0.0 <= tau < p.duration:
            return 0.0
        if p.kind == 'chirp':
            rate = math.log(p.f_end / p.f_start) / p.duration
            phase = 2.0 * math.pi * p.f_start * (math.exp(rate * tau) - 1.0) / rate
            return p.amplitude * math.sin(phase)
        k = int(np.searchsorted(self._edges, tau, side='right')) - 1
        return p.amplitude * float(self._signs[min(max(k, 0), len(self._signs) - 1)])

    def command(self, t, k_gl, d, beta, psi_max):
        """Return the roll command [rad]: K_GL plus e(t) within the safe bounds, clipped."""
        p = self.params
        safe = abs(d) <= p.max_distance and beta >= p.min_elevation
        roll = k_gl + (self.offset(t) if safe else 0.0)
        return min(psi_max, max(-psi_max, roll))
