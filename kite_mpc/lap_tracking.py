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
The MPC's and K_GL's tracking on the same stretches of the path (issue 38, item 4).

The tracking error of either law varies along the eight (the turns, gravity's side, the
wind window): two RMS over windows flown at different places compare places, not laws.
:class:`LapTracking` cuts the closed path into ``monitor_stretches`` bins of the path
position s of Q and keeps, per bin::

    K_GL's reference  (d / L0)^2 averaged over K_GL's last KGL_PASSES passes through the bin
    the MPC's flight  (d / L0)^2 of its samples over the last lap of path position

The comparison weighs K_GL's reference with the MPC's own samples (like with like: the
stretches the MPC flew, as often as it flew them)::

    ratio = sqrt(sum_MPC (d / L0)^2 / sum_MPC ref_K_GL(bin))          [-]

over the bins both have flown.  ``loss`` (the trip test, :meth:`verdict`): the ratio above
``monitor_tracking`` either

* *broadly*: with the bins of the largest excess over ``monitor_tracking`` x K_GL left out,
  up to ``monitor_burst`` of the bins compared (a burst: a gust, one bad turn), or
* *persistently*: untrimmed, without a break for more than (1 + ``monitor_burst``) laps
  of path position (a single burst of at most that share of a lap has left the MPC's
  window by then; a loss on one stretch every lap has not).

The first is judged once the MPC's flight covers MIN_SHARE of the bins with K_GL's
reference (half a lap after a return), so a broad loss hands over within a lap.
The path position is unwrapped from step to step (``wrap(s - s_last)``); another path
length drops everything.
"""

from collections import deque
import math

import numpy as np

#: [-] K_GL's reference of a bin is the mean over its last this many passes through it
KGL_PASSES = 3
#: [-] the comparison judges once the MPC's last lap covers this share of the bins that
#: have K_GL's reference
MIN_SHARE = 0.5
#: [-] K_GL's reference is known once it covers this share of the bins
KGL_COVER = 0.8


class LapTracking:
    """Per stretch of the path: K_GL's reference and the MPC's last lap (see the module)."""

    def __init__(self, stretches=20, burst=0.2, lookahead=1.0):
        self.lookahead = float(lookahead)
        self.length = math.nan          # [m] the path's length (nan: no path position yet)
        self.configure(stretches, burst)

    def configure(self, stretches, burst):
        """Take the bins' count and the burst share; another count starts afresh."""
        self.burst = float(burst)
        if getattr(self, 'stretches', None) != int(stretches):
            self.stretches = int(stretches)
            self.reset()

    def reset(self):
        """Forget both laws' tracking (a new run, another path)."""
        n = self.stretches
        self._kgl = [deque() for _ in range(n)]     # [sum, count] per pass, the last few
        self._kgl_sum = np.zeros(n)                 # over those passes, per bin
        self._kgl_n = np.zeros(n)
        self._kgl_bin = -1              # the bin K_GL's present pass is in
        self._s = None                  # [m] the last path position
        self.progress = 0.0             # [m] unwrapped path position
        self.clear_mpc()
        self._shown = self._last

    def clear_mpc(self):
        """Forget the MPC's flight (a trip, a return: it is judged on its flight from now)."""
        n = self.stretches
        self._mpc = deque()             # (progress, bin, e2) over the last lap
        self._mpc_sum = np.zeros(n)
        self._mpc_n = np.zeros(n, dtype=int)
        self._above = None              # progress since which the untrimmed ratio is above
        self._last = (math.nan, math.nan, 0, 0)     # ratio, trimmed ratio, compared, dropped
        if not hasattr(self, '_shown'):
            self._shown = self._last    # the figures of the last comparison made (values)

    def break_off(self):
        """Take a discontinuity: the next position starts a new pass (no unwrapping)."""
        self._s = None
        self._kgl_bin = -1

    # -- the samples ---------------------------------------------------------------------
    def add(self, s, length, d, law):
        """Take the state's path position ``s`` [m] on a path of ``length`` [m], its d [m]."""
        length, s = float(length), float(s)
        if not (length > 0.0 and math.isfinite(s) and math.isfinite(d)):
            return
        if length != self.length:
            self.length = length
            self.reset()
        s = s % length
        if self._s is not None:
            step = (s - self._s + 0.5 * length) % length - 0.5 * length
            self.progress += step
        self._s = s
        b = min(int(s / length * self.stretches), self.stretches - 1)
        e2 = (float(d) / self.lookahead) ** 2
        if law == 'mpc':
            self._kgl_bin = -1
            self._mpc.append((self.progress, b, e2))
            self._mpc_sum[b] += e2
            self._mpc_n[b] += 1
            while self._mpc and self._mpc[0][0] < self.progress - length:
                _, old, o2 = self._mpc.popleft()
                self._mpc_sum[old] -= o2
                self._mpc_n[old] -= 1
        else:
            passes = self._kgl[b]
            if b != self._kgl_bin or not passes:
                if len(passes) >= KGL_PASSES:
                    old, count = passes.popleft()
                    self._kgl_sum[b] -= old
                    self._kgl_n[b] -= count
                passes.append([0.0, 0])
                self._kgl_bin = b
            passes[-1][0] += e2
            passes[-1][1] += 1
            self._kgl_sum[b] += e2
            self._kgl_n[b] += 1

    # -- the comparison --------------------------------------------------------------------
    def reference(self):
        """Return K_GL's mean (d / L0)^2 per bin [-] (nan: not flown)."""
        n = self._kgl_n
        return np.divide(self._kgl_sum, n, out=np.full(n.size, math.nan), where=n > 0)

    @property
    def known(self):
        """Return True once K_GL's reference covers KGL_COVER of the bins."""
        return bool(np.count_nonzero(self._kgl_n) >= KGL_COVER * self.stretches)

    @property
    def in_use(self):
        """Return True once a path position has been given (the lap-indexed test acts)."""
        return math.isfinite(self.length)

    def compare(self, tracking):
        """
        Return (ratio, trimmed ratio, bins compared, bins left out) of the MPC's last lap.

        Ratios of RMS [-] over the bins that both laws have flown (nan: fewer than
        MIN_SHARE of the bins, or K_GL's reference zero there); the trimmed ratio leaves
        out the bins with the largest excess over ``tracking`` x K_GL, at most ``burst``
        of the bins compared.
        """
        ref = self.reference()
        flown = (self._mpc_n > 0) & np.isfinite(ref)
        compared = int(np.count_nonzero(flown))
        if compared < MIN_SHARE * self.stretches:
            return math.nan, math.nan, compared, 0
        mine = self._mpc_sum[flown]
        theirs = self._mpc_n[flown] * ref[flown]          # K_GL's, as often as the MPC flew
        if not np.sum(theirs) > 0.0:
            return math.nan, math.nan, compared, 0
        ratio = math.sqrt(max(np.sum(mine), 0.0) / np.sum(theirs))
        excess = mine - tracking ** 2 * theirs
        drop = min(int(math.floor(self.burst * compared + 1e-9)),
                   int(np.count_nonzero(excess > 0.0)))
        keep = np.ones(compared, dtype=bool)
        if drop > 0:
            keep[np.argpartition(excess, compared - drop)[compared - drop:]] = False
        rest = float(np.sum(theirs[keep]))
        trimmed = math.sqrt(max(float(np.sum(mine[keep])), 0.0) / rest) \
            if rest > 0.0 else math.nan
        return ratio, trimmed, compared, drop

    def verdict(self, tracking):
        """
        Return None, or why the MPC loses against K_GL on the same stretches (a trip).

        Updates the figures of :meth:`values`.  ``tracking`` = ``monitor_tracking`` [-].
        """
        ratio, trimmed, compared, dropped = self.compare(tracking)
        self._last = (ratio, trimmed, compared, dropped)
        if math.isfinite(ratio):
            self._shown = self._last
        if not ratio > tracking:
            self._above = None
        elif self._above is None:
            self._above = self.progress
        where = f'{compared}/{self.stretches} stretches'
        if trimmed > tracking:
            return (f'tracking RMS d {trimmed:.2f} x K_GL\'s on the same {where} '
                    f'({dropped} left out as a burst) > mpc.monitor_tracking {tracking:g}')
        if self._above is not None and (self.progress - self._above
                                        > (1.0 + self.burst) * self.length):
            return (f'tracking RMS d {ratio:.2f} x K_GL\'s on the same {where} for more '
                    f'than a lap > mpc.monitor_tracking {tracking:g}')
        return None

    @property
    def ratio(self):
        """Return the MPC's RMS d over K_GL's on the same stretches [-] (nan: not judged)."""
        return self._last[0]

    @property
    def trimmed(self):
        """Return that ratio with a burst left out [-] (nan: not judged)."""
        return self._last[1]

    def values(self):
        """Return the figures of the last comparison made (kept across a trip)."""
        ratio, trimmed, compared, dropped = self._shown
        return {'monitor_stretches': f'{compared}/{self.stretches}',
                'monitor_lap_ratio': ratio, 'monitor_lap_ratio_trimmed': trimmed}
