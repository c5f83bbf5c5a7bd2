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
``mpc.trigger: locked``: where the MPC's tick grid goes so that ticks follow the guidance.

The timer keeps its period delta (one command every period, regular intervals); only its
phase is chosen: ``mpc.lock_margin`` after the typical arrival of fresh guidance. When the
guidance period T and delta are commensurate (n delta = m T, n <= MAX_RATIO), the arrivals'
phases relative to the grid repeat every g = delta / m; the grid is put margin after them
modulo g (at 50 Hz guidance and delta = 50 ms: g = 10 ms, the ticks see the state 0 and
10 ms after its arrival in turn, instead of at a random phase of 0-20 ms). A shift
of more than MAX_STEP is made in steps, one a second, so no interval is further off delta.
Not commensurate, too irregular or too few arrivals: no shift (the plain timer).
Pure logic on times (ns); the mpc node applies the shifts (mpc_node.py).
"""

from collections import deque
import math

import numpy as np

#: largest n of n delta = m T tried
MAX_RATIO = 8
#: [-] |n delta / T - m| below this counts as commensurate
RATIO_TOLERANCE = 0.02
#: [-] share of arrival intervals within 25 % of their median, and of arrivals within a
#: quarter period of the fitted grid, needed to lock
REGULAR_SHARE = 0.5
#: [-] fewest arrivals to lock on
MIN_ARRIVALS = 16
#: [s] largest shift made at once: a larger one is made in steps (one per call of
#: shift), so no interval is more than this off delta (at 40 Hz guidance the pattern is
#: 25 ms long and the shift needed up to 12.5 ms)
MAX_STEP = 0.005


def _lost_for_good(arrivals, i, steps, t, ahead=4):
    """
    Return True if the long interval after arrival ``i`` (``steps`` periods) lost messages.

    Lost messages shift every later arrival by the steps: each of the next ``ahead``
    arrivals is then ``steps + j`` periods after arrival i. A run of messages delivered
    late (a stall of the receiver that delays them without bunching them) comes back to
    the grid within a few arrivals: one of them is ``1 + j`` periods after arrival i,
    and nothing was lost (counted as lost, two such runs in 1.3 s made a 20 ms feed read
    as 19.5 ms and "not commensurate").
    """
    for j in range(min(ahead, arrivals.size - i - 1)):
        if round((arrivals[i + 1 + j] - arrivals[i]) * 1e-9 / t) < steps + j:
            return False
    return True


def _stream_period(arrivals):
    """
    Return the period [s] of the stream that sent ``arrivals`` [ns], or None if irregular.

    Each arrival is given its index on the sender's grid: the next one's, except after an
    interval of two or more median intervals not followed by a burst (messages were lost
    there, not held up). The period is the slope of a line through (index, arrival),
    fitted through the arrivals within a quarter period of the line before (starting
    from the median slope of pairs half the window apart). Delays and
    stalls of the receiving machine thus do not read as a slower sender (the mean of the
    intervals near the median does: a stall makes one long interval and a burst of short
    ones).
    """
    intervals = np.diff(arrivals) * 1e-9
    t = float(np.median(intervals))
    if not t > 0.0 or np.mean(np.abs(intervals - t) <= 0.25 * t) < REGULAR_SHARE:
        return None
    steps = np.round(intervals / t)
    burst_next = np.append(steps[1:] == 0.0, False)
    lost = (steps >= 2.0) & ~burst_next
    for i in np.flatnonzero(lost):
        lost[i] = _lost_for_good(arrivals, i, steps[i], t)
    index = np.concatenate(([0.0], np.cumsum(np.where(lost, steps, 1.0))))
    x = (arrivals - arrivals[0]) * 1e-9
    h = x.size // 2                      # a start the stalls do not pull (Theil-Sen)
    slope = float(np.median((x[h:2 * h] - x[:h]) / (index[h:2 * h] - index[:h])))
    offset = float(np.median(x - slope * index))
    for _ in range(3):
        near = np.abs(x - (offset + slope * index)) <= 0.25 * t
        if np.mean(near) < REGULAR_SHARE or np.ptp(index[near]) == 0.0:
            return None
        slope, offset = np.polyfit(index[near], x[near], 1)
    return float(slope) if slope > 0.0 else None


class PhaseLock:
    """The shift of a tick grid of ``period`` [s] that puts ticks ``margin`` [s] after arrivals."""

    def __init__(self, period, margin, window=64, deadband=1e-3, max_step=MAX_STEP):
        """Keep the last ``window`` arrivals; shifts below ``deadband`` [s] are not made."""
        self.period, self.margin, self.deadband = float(period), float(margin), float(deadband)
        self.max_step = float(max_step)
        self._arrivals = deque(maxlen=int(window))
        self._late = deque(maxlen=20)     # [s] how late the timer's callbacks ran
        self.status = 'no guidance yet'   # or locked, irregular, incommensurate ...
        self.lag = math.nan               # [s] typical arrival -> tick, modulo the pattern
        self.stream_period = math.nan     # [s] median interval of the arrivals

    def add(self, arrival_ns):
        """Note the arrival of fresh guidance at ``arrival_ns`` [ns]."""
        self._arrivals.append(int(arrival_ns))

    def tick(self, lateness):
        """Note how late [s] after its grid point the timer's callback ran this time."""
        self._late.append(float(lateness))

    @property
    def lateness(self):
        """Return the timer's typical lateness [s] (median of the recent ticks; 0 if none)."""
        return float(np.median(self._late)) if self._late else 0.0

    @property
    def scatter(self):
        """
        Return how far [s] the ticks' lateness scatters: twice its median absolute deviation.

        An error of the lag smaller than this is the machine's scheduling, not the phase: no
        shift is made for it (on a loaded machine the lock would chase the noise, each shift
        an interval off delta).
        """
        if len(self._late) < 5:
            return 0.0
        late = np.asarray(self._late)
        return 2.0 * float(np.median(np.abs(late - np.median(late))))

    def shift(self, next_tick_ns):
        """
        Return the shift [s] of the grid through ``next_tick_ns`` (> 0 later), or None.

        At most ``max_step`` in either direction: the rest follows at the next calls.

        The ticks run ``lateness`` after their grid points: that is where they are
        placed margin after the arrivals.

        None: no shift is needed (within the deadband or the lateness' scatter) or none can
        be chosen (too few arrivals, irregular, not commensurate with the period);
        ``status`` says which.
        """
        a = np.asarray(self._arrivals, dtype=np.int64)
        if a.size < MIN_ARRIVALS:
            self.status = f'waiting for guidance ({a.size} of {MIN_ARRIVALS} arrivals)'
            return None
        t = _stream_period(a)
        if t is None:
            self.status = 'irregular guidance'
            return None
        self.stream_period = t
        for n in range(1, MAX_RATIO + 1):
            m = round(n * self.period / t)
            if m >= 1 and abs(n * self.period / t - m) < RATIO_TOLERANCE:
                break
        else:
            self.status = f'guidance period {t * 1e3:.1f} ms not commensurate with delta'
            return None
        g = self.period / m                           # [s] the arrivals' pattern modulo
        tick = next_tick_ns + int(self.lateness * 1e9)
        x = np.mod((tick - a) * 1e-9, g)              # arrival -> next tick, modulo g
        angle = 2.0 * np.pi * x / g
        centre = math.atan2(np.mean(np.sin(angle)), np.mean(np.cos(angle))) * g / (2 * np.pi)
        deviation = np.mod(x - centre + 0.5 * g, g) - 0.5 * g
        self.lag = float(np.mod(centre + np.median(deviation), g))
        error = math.remainder(self.lag - self.margin, g)   # > 0: the tick comes too late
        self.status = 'locked'
        if abs(error) < max(self.deadband, self.scatter):
            return None
        return max(-self.max_step, min(self.max_step, -error))
