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
The model-mismatch monitor: whether the kite does what the MPC's model said it would.

Every step the controller predicts (d, eta2) over its horizon for the command that went
out: the MPC's plan when its answer was sent, the model's exact rollout of K_GL (the
u = 0 ``baseline``) when the guidance law was. The monitor keeps that prediction at the
lead ``monitor_lead`` ahead and, when that time has come, compares it with the state
measured then::

    e_k = sqrt(((d_k - d_pred) / L0)^2 + wrap(eta2_k - eta2_pred)^2)      [-]

and ``mismatch`` = the RMS of e over the last ``monitor_window`` seconds. On the model's
own plant e is the measurement noise plus the model's small simplifications (curvature
and speed held over the horizon); a kite that turns faster or later than the model,
lags, or is pushed sideways gives an error that grows with the lead.

Trip and return, with hysteresis:

* untripped, window full and ``mismatch > monitor_bound``: trip (a WARN, once), counted;
  the window starts again from the trip, so that the return is judged on what the
  model predicted for K_GL's own commands only;
* tripped for at least the hold time and ``mismatch < monitor_clear * monitor_bound``
  over a full window: return (an INFO, once), counted. The hold is ``monitor_hold``,
  doubled for each trip that follows a return by less than ``RESTREAK_HOLDS`` holds
  (at most ``MAX_BACKOFF`` doublings), so that a model which predicts the smooth K_GL
  well but not the MPC's sharper commands (a dead time) does not make the controller
  switch back and forth.

What the controller does with a trip is its ``mpc.mode``'s business (:mod:`kite_mpc.mpc`):
'auto' sends K_GL (reason ``model_mismatch``), 'mpc' and 'guidance' only report it.

Time is counted in steps of ``sample_period``; a jump in the measured state that no kite
can make in one step (or a non-finite one) is a discontinuity (a reset, a re-acquired
path) and restarts the window without a verdict.
"""

from collections import deque
import logging
import math

import numpy as np

#: [-] a trip within this many holds after the last return doubles the next hold
RESTREAK_HOLDS = 4.0
#: [-] at most this many doublings of monitor_hold
MAX_BACKOFF = 5
#: [-] |d change| in one step beyond (this x v delta + JUMP_NOISE) is a discontinuity
JUMP_SPEEDS = 2.0
#: [m] allowance of measurement noise in the discontinuity test
JUMP_NOISE = 2.0


def _wrap(a):
    """Return the angle a [rad] wrapped into (-pi, pi]."""
    return math.atan2(math.sin(a), math.cos(a))


def prediction_at(predicted, step, lead):
    """
    Return (d, eta2) of ``predicted`` ((N+1, >=2) on a grid of ``step`` [s]) at ``lead`` [s].

    Linear interpolation between the grid points (eta2 without wrapping: a prediction is
    continuous); None if the lead is beyond the horizon or the prediction is not finite.
    """
    p = np.asarray(predicted, dtype=float)
    s = lead / step
    i = int(math.floor(s))
    last = p.shape[0] - 1 if p.ndim == 2 else -1      # index of the point at the horizon
    if p.ndim != 2 or p.shape[1] < 2 or s > last:
        return None
    w = s - i
    row = p[i, :2] if w == 0.0 else (1.0 - w) * p[i, :2] + w * p[i + 1, :2]
    if not np.all(np.isfinite(row)):
        return None
    return float(row[0]), float(row[1])


class ModelMonitor:
    """
    Predicted against measured (d, eta2) at a lead, RMS over a window, bound + hysteresis.

    ``params``: the controller's MpcParams (its ``monitor_*`` fields), ``lookahead`` L0
    [m] (the scale of d), ``sample_period`` [s] (one :meth:`observe` per period),
    ``step`` [s] the prediction's grid (the OCP's h). ``logger``: anything with
    ``warning(str)`` and ``info(str)`` (a logging.Logger, an rclpy logger).
    """

    def __init__(self, params, lookahead, sample_period, step, logger=None):
        self.lookahead = float(lookahead)
        self.sample_period = float(sample_period)
        self.step = float(step)
        self.logger = logger or logging.getLogger('kite_mpc.monitor')
        self.trips = 0              # [-] trips since start
        self.returns = 0            # [-] returns since start
        self.tripped = False        # [-] the model is judged wrong now
        self.mode = 'auto'          # [-] the controller's mode (for the log lines only)
        self._streak = 0            # [-] doublings of the hold now in force
        self._k = 0                 # [-] steps observed
        self._since = 0             # [-] step of the last trip or return
        self.configure(params)

    # -- parameters and life cycle -------------------------------------------------------
    def configure(self, params):
        """Take the monitor_* fields of ``params`` (a MpcParams); keeps state and counters."""
        delta = self.sample_period
        self.bound = float(params.monitor_bound)
        self.clear = float(params.monitor_clear)
        self.hold = float(params.monitor_hold)
        # a lead beyond the horizon is the horizon (the prediction ends there)
        lead = max(1, int(math.floor(min(params.monitor_lead, params.horizon) / delta + 1e-9)))
        window = max(1, int(round(params.monitor_window / delta)))
        if getattr(self, '_lead', None) != lead or getattr(self, '_window', None) != window:
            self._lead, self._window = lead, window
            self.forget()

    def forget(self):
        """Drop the predictions and the window (a discontinuity); verdict and counts stay."""
        self._pending = deque()     # (due step, d_pred, eta2_pred)
        self._errors = deque()      # e of the last window, squared
        self._sum = 0.0
        self._last = None           # (d, eta2, speed) of the last observation

    def reset(self):
        """Forget everything, the verdict and the counters too (a new run)."""
        self.trips = self.returns = 0
        self.tripped = False
        self._streak = self._k = self._since = 0
        self.forget()

    def take_over(self, other):
        """Continue the verdict and counts of ``other`` (the monitor of a replaced controller)."""
        self.trips, self.returns, self.tripped = other.trips, other.returns, other.tripped
        self._streak, self._since, self._k = other._streak, other._since, other._k

    # -- the statistic ---------------------------------------------------------------------
    @property
    def mismatch(self):
        """Return the RMS of e [-] over the window (nan while it is not full)."""
        n = len(self._errors)
        return math.sqrt(max(self._sum, 0.0) / n) if n >= self._window else math.nan

    @property
    def current_hold(self):
        """Return the hold [s] in force for the present (or next) trip."""
        return self.hold * 2.0 ** self._streak

    def values(self):
        """Return the monitor's state as diagnostic values."""
        return {'monitor_state': 'tripped' if self.tripped else 'ok',
                'monitor_mismatch': self.mismatch, 'monitor_bound': self.bound,
                'monitor_trips': self.trips, 'monitor_returns': self.returns,
                'monitor_hold': self.current_hold}

    def observe(self, d, eta2, speed, predicted):
        """
        Take the state measured at this step and the prediction made for what went out.

        ``d`` [m], ``eta2`` [rad], ``speed`` [m/s] as given to the step; ``predicted``
        (N+1, >=2) the step's predicted (d, eta2) (NaN: none). Updates the verdict for
        the next step and returns it (True: tripped).
        """
        self._k += 1
        k = self._k
        x = (float(d), float(eta2), float(speed))
        last = self._last
        if not all(map(math.isfinite, x)) or (
                last is not None and abs(x[0] - last[0]) >
                JUMP_SPEEDS * max(x[2], last[2]) * self.sample_period + JUMP_NOISE):
            self.forget()
            self._last = x if all(map(math.isfinite, x)) else None
            return self.tripped
        self._last = x
        pending = self._pending
        while pending and pending[0][0] <= k:
            due, dp, ep = pending.popleft()
            if due == k:
                e2 = ((x[0] - dp) / self.lookahead) ** 2 + _wrap(x[1] - ep) ** 2
                self._errors.append(e2)
                self._sum += e2
                if len(self._errors) > self._window:
                    self._sum -= self._errors.popleft()
        if predicted is not None:
            at = prediction_at(predicted, self.step, self._lead * self.sample_period)
            if at is not None:
                pending.append((k + self._lead, *at))
        self._judge(k)
        return self.tripped

    def _judge(self, k):
        m = self.mismatch
        if not math.isfinite(m):
            return
        held = (k - self._since) * self.sample_period
        if not self.tripped and m > self.bound:
            if self.returns and held < RESTREAK_HOLDS * self.current_hold:
                self._streak = min(self._streak + 1, MAX_BACKOFF)
            elif self.returns:
                self._streak = 0
            self.tripped, self._since = True, k
            self.trips += 1
            action = ('handing over to K_GL' if self.mode == 'auto' else
                      f'mode {self.mode}: reported only')
            self.logger.warning(
                f'model mismatch: the kite does not do what the MPC model predicts (RMS '
                f'error {m:.3f} > mpc.monitor_bound {self.bound:g} over '
                f'{self._window * self.sample_period:g} s at {self._lead * self.sample_period:g}'
                f' s ahead): {action} for at least {self.current_hold:g} s (trip {self.trips})')
            self._errors.clear()        # the return is judged on K_GL's flight only
            self._sum = 0.0
            self._pending.clear()
        elif self.tripped and held >= self.current_hold and m < self.clear * self.bound:
            self.tripped, self._since = False, k
            self.returns += 1
            self.logger.info(
                f'model mismatch cleared (RMS error {m:.3f} < {self.clear:g} x '
                f'mpc.monitor_bound {self.bound:g}) after {held:.1f} s: the MPC resumes '
                f'(return {self.returns})')
