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
u = 0 ``baseline``) when the guidance law's was. The monitor keeps that prediction at the
lead ``monitor_lead`` ahead and, when that time has come, compares it with the state
measured then::

    e = sqrt(((d - d_pred) / L0)^2 + wrap(eta2 - eta2_pred)^2)      [-]

Errors of the MPC's predictions go into one window, errors of the predictions of K_GL
(made when K_GL went out and K_GL flew the whole lead) into another, each the last
``monitor_window`` seconds of them. ``mismatch`` is the RMS of the first, ``reference``
of the second. On the model's own plant both are the measurement noise plus the model's
simplifications (curvature and speed held over the horizon); a kite that turns later
than the model (a dead time), or harder, or is pushed sideways gives errors that grow
with the lead, and most for the MPC's own sharp commands, which exploit the model.

Trip and return, with hysteresis (measurements: docs/monitor.md):

* untripped, and ``mismatch > monitor_bound`` over a full window, or, once K_GL's
  ``reference`` is known, the MPC's RMS error over at least ``RATIO_MIN_SHARE`` of a
  window above ``monitor_ratio`` x ``reference``: trip (a WARN, once), counted; both
  windows start again, so that the return is judged on K_GL's own flight;
* tripped for at least the hold and ``reference < monitor_clear * monitor_bound`` over a
  full window: return (an INFO, once), counted. The hold is ``monitor_hold``,
  multiplied by ``BACKOFF`` for each relapse, a trip that follows a return by less than
  ``RESTREAK_HOLDS`` holds (at most ``MAX_BACKOFF`` times): a model which predicts the
  smooth K_GL well but not the MPC's sharper commands (a dead time) would otherwise make
  the controller switch back and forth.

Like with like (issue 31): the tracking of both laws is kept too, the RMS of d / L0 over
the last ``monitor_tracking_window`` seconds each flew (``tracking_mpc``,
``tracking_kgl``; K_GL's is the last full window of its flight, kept across trips).  Once
K_GL's is known, a prediction error does not trip while the MPC's tracking (over at least
``RATIO_MIN_SHARE`` of that window) is better, and the absolute bound waits for it (the
ratio test, the relapse's, does not): a model that is off but lets the MPC track
better than the law is not taken away; and the
MPC's tracking above ``monitor_tracking`` x K_GL's over a full tracking window (about a
lap) trips by itself (0: off), the promise that switching is never much worse than not.
With learning on (``learning.enabled``, the run started handed over) the ratio test waits
for the MPC's own tracking too, unless the error is gross (above ``GROSS`` x the ratio
test): a model that predicts K_GL well predicts the MPC's sharper commands worse at first,
whatever the MPC's flight; and a trip is a relapse only when its error is gross (the
absolute bound, or above ``GROSS`` x the ratio test): the model changes as it learns, but a
model that throws the kite off again right after a return waits ``BACKOFF`` x longer.

What the controller does with a trip is its ``mpc.mode``'s business (:mod:`kite_mpc.mpc`):
'auto' sends K_GL (reason ``model_mismatch``), 'mpc' only reports it; in 'guidance' the
MPC's commands never go out, so there is nothing to trip on (K_GL's reference is kept).

Time is counted in steps of ``sample_period``; a jump in the measured d that no kite can
make in one step (or a non-finite state) is a discontinuity (a reset, a re-acquired path)
and drops the predictions still waiting, without a verdict.
"""

from collections import deque
import logging
import math

import numpy as np

from kite_mpc.lap_tracking import LapTracking

#: [-] a trip within this many holds after the last return is a relapse
RESTREAK_HOLDS = 4.0
#: [-] each relapse multiplies the hold by this
BACKOFF = 4.0
#: [-] at most this many multiplications of monitor_hold
MAX_BACKOFF = 3
#: [-] |d change| in one step beyond (this x v delta + JUMP_NOISE) is a discontinuity
JUMP_SPEEDS = 2.0
#: [m] allowance of measurement noise in the discontinuity test
JUMP_NOISE = 2.0
#: [-] the ratio test judges the MPC once this share of a window of its errors is in
RATIO_MIN_SHARE = 0.25
#: [-] with learning, before the MPC's tracking is known, the ratio test trips only above
#: this x monitor_ratio (a gross error)
GROSS = 2.0
#: [-] evidence for a return after the MPC lost on the same stretches: the model's error
#: for K_GL below this x its error when the MPC was handed back (it has learned, or the
#: kite changed)
EVIDENCE = 0.8
#: [-] laps of path position the MPC flies after a return without a loss to forget losses
FORGIVE_LAPS = 2.0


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


class _Window:
    """The last ``size`` squared errors and their running sum."""

    def __init__(self, size):
        self.size = size
        self.clear()

    def clear(self):
        self._e2 = deque()
        self._sum = 0.0

    def add(self, e2):
        self._e2.append(e2)
        self._sum += e2
        if len(self._e2) > self.size:
            self._sum -= self._e2.popleft()

    def __len__(self):
        return len(self._e2)

    def rms(self, least=None):
        """Return the RMS [-] of the errors held, nan if fewer than ``least`` (default: size)."""
        n = len(self._e2)
        if n < (self.size if least is None else max(1, least)):
            return math.nan
        return math.sqrt(max(self._sum, 0.0) / n)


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
        self._streak = 0            # [-] relapses: the hold is x BACKOFF per relapse
        self._k = 0                 # [-] steps observed
        self._since = 0             # [-] step of the last trip or return
        self._window = None
        self._lap = None            # the lap-indexed comparison (kite_mpc.lap_tracking)
        self._losses = 0            # [-] losses on the same stretches since the MPC kept
        self._lost_ref = None       # [-] the model's error for K_GL at the last loss (None:
        #                             the last trip was no loss)
        self._return_progress = 0.0  # [m] path position of the last return
        self.configure(params)
        self.tripped = self._first_return = self.start_handed_over

    # -- parameters and life cycle -------------------------------------------------------
    def configure(self, params):
        """Take the monitor_* fields of ``params`` (a MpcParams); keeps state and counters."""
        delta = self.sample_period
        self.bound = float(params.monitor_bound)
        self.clear = float(params.monitor_clear)
        self.ratio = float(params.monitor_ratio)
        self.hold = float(params.monitor_hold)
        self.tracking = float(getattr(params, 'monitor_tracking', 0.0))
        self.start_handed_over = self.tracking > 0.0 and bool(
            getattr(getattr(params, 'learning', None), 'enabled', False))
        tracking = max(1, int(round(getattr(params, 'monitor_tracking_window', 20.0) / delta)))
        stretches = int(getattr(params, 'monitor_stretches', 20))
        burst = self.burst = float(getattr(params, 'monitor_burst', 0.2))
        if self._lap is None:
            self._lap = LapTracking(stretches, burst, self.lookahead)
        else:
            self._lap.configure(stretches, burst)
        if getattr(self, '_track_size', None) != tracking:
            self._track_size = tracking
            self._track_mpc = _Window(tracking)   # (d / L0)^2 while the MPC's commands fly
            self._track_kgl = _Window(tracking)   # ... while K_GL's fly
            self._kgl_record = math.nan           # RMS of K_GL's last full window
        # a lead beyond the horizon is the horizon (the prediction ends there)
        lead = max(1, int(math.floor(min(params.monitor_lead, params.horizon) / delta + 1e-9)))
        window = max(1, int(round(params.monitor_window / delta)))
        if getattr(self, '_lead', None) != lead or self._window != window:
            self._lead, self._window = lead, window
            self._mpc = _Window(window)         # errors of what the MPC's commands did
            self._kgl = _Window(window)         # errors of what K_GL's commands did
            self.forget()

    def forget(self):
        """Drop the predictions waiting for their time (a discontinuity); the rest stays."""
        self._pending = deque()     # (due step, made at step, law, d_pred, eta2_pred); by
        #                             stamp: (due time, made at step, law, origin, predicted)
        if self._lap is not None:
            self._lap.break_off()
        self._last = None           # (d, eta2, speed) of the last observation
        self._last_stamp = None     # [s] its stamp (by stamp)
        self._last_mpc = -1         # step of the last MPC command

    def reset(self):
        """
        Forget everything, the verdict, the windows and the counters too (a new run).

        With learning on (``learning.enabled``) and the tracking test (``monitor_tracking``
        > 0) a run starts handed over: K_GL (its proven domain of attraction) flies while
        the residual is learned, until its tracking is known (one tracking window) and the
        model predicts it well (the return); then the MPC is judged against it. Also with
        a covered profile loaded (``learning.file``): K_GL captures, the monitor hands back
        (docs/learning.md, "A covered profile from the start: tried, not kept").
        """
        self.trips = self.returns = 0
        self.tripped = self._first_return = self.start_handed_over
        self._streak = self._k = self._since = 0
        self._mpc.clear()
        self._kgl.clear()
        self._track_mpc.clear()
        self._track_kgl.clear()
        self._kgl_record = math.nan
        self._lap.reset()
        self._losses, self._lost_ref, self._return_progress = 0, None, 0.0
        self.forget()

    def take_over(self, other):
        """Continue the verdict, windows and counts of ``other`` (a replaced controller's)."""
        self.trips, self.returns, self.tripped = other.trips, other.returns, other.tripped
        self._first_return = other._first_return
        self._streak, self._since, self._k = other._streak, other._since, other._k
        if other._window == self._window:
            self._mpc, self._kgl = other._mpc, other._kgl
        if other._track_size == self._track_size:
            self._track_mpc, self._track_kgl = other._track_mpc, other._track_kgl
            self._kgl_record = other._kgl_record
        if other._lap.stretches == self._lap.stretches:
            self._lap = other._lap
            self._lap.configure(self._lap.stretches, self.burst)
        self._losses, self._lost_ref = other._losses, other._lost_ref
        self._return_progress = other._return_progress

    # -- the statistic ---------------------------------------------------------------------
    @property
    def mismatch(self):
        """Return the RMS error [-] of the MPC's predictions over the window (nan: not full)."""
        return self._mpc.rms()

    @property
    def reference(self):
        """Return the RMS error [-] of the model's predictions of K_GL (nan: not full)."""
        return self._kgl.rms()

    @property
    def tracking_mpc(self):
        """Return the RMS d / L0 [-] of the MPC's flight over the tracking window (nan: short)."""
        return self._track_mpc.rms(RATIO_MIN_SHARE * self._track_size)

    @property
    def tracking_kgl(self):
        """Return the RMS d / L0 [-] of K_GL's last full tracking window (nan: none yet)."""
        return self._kgl_record

    def _tracks_better(self):
        """Return True if the MPC tracks better than K_GL did (both known; test on)."""
        if self.tracking <= 0.0:
            return False
        if self._lap.in_use:            # on the same stretches
            return self._lap.trimmed < 1.0      # (a burst left out, as in the trip test)
        return self.tracking_mpc < self._kgl_record

    def _mpc_known(self):
        """Return True once the MPC's own tracking is known (with s: on K_GL's stretches)."""
        if self._lap.in_use:
            return math.isfinite(self._lap.ratio)
        return math.isfinite(self.tracking_mpc)

    def _kgl_known(self):
        """Return True once K_GL's tracking is known (with s: on most of the lap)."""
        if self._lap.in_use:
            return self._lap.known
        return math.isfinite(self._kgl_record)

    def _evidence(self, held):
        """
        Return True if a return is justified beyond the hold and K_GL's prediction.

        After the MPC lost on the same stretches (the lap-indexed test) the model that lost
        must have changed: its error for K_GL below EVIDENCE x its error when the MPC was
        handed back (it has learned, or the kite changed), or, without that evidence, a
        retry after ``monitor_hold`` x BACKOFF per loss in a row (at most MAX_BACKOFF).
        """
        if self._lost_ref is None:
            return True
        if self.reference < EVIDENCE * self._lost_ref:
            return True
        return held >= self.hold * BACKOFF ** min(self._losses, MAX_BACKOFF)

    def _waits_for_tracking(self, early, ref):
        """
        Return True if the ratio test waits for the MPC's own tracking (learning on).

        With learning the MPC is handed back on a model that predicts K_GL well; its
        sharper commands are predicted worse at first, whatever its flight.  Until its
        tracking is known (``RATIO_MIN_SHARE`` of a tracking window) only a gross error,
        above ``GROSS`` x the ratio test, trips; then the tracking decides (above).
        """
        return (self.start_handed_over and not self._mpc_known()
                and early <= GROSS * self.ratio * ref)

    @property
    def current_hold(self):
        """Return the hold [s] in force for the present (or next) trip."""
        return self.hold * BACKOFF ** self._streak

    def values(self):
        """Return the monitor's state as diagnostic values."""
        return {'monitor_state': 'tripped' if self.tripped else 'ok',
                'monitor_mismatch': self.mismatch, 'monitor_reference': self.reference,
                'monitor_bound': self.bound, 'monitor_trips': self.trips,
                'monitor_returns': self.returns, 'monitor_hold': self.current_hold,
                'monitor_tracking_mpc': self.tracking_mpc,
                'monitor_tracking_kgl': self.tracking_kgl, 'monitor_losses': self._losses,
                **self._lap.values()}

    def observe(self, d, eta2, speed, predicted, law, s=None, length=None, stamp=None,
                origin=None):
        """
        Take the state measured at this step and the prediction made for what went out.

        ``d`` [m], ``eta2`` [rad], ``speed`` [m/s] as given to the step; ``predicted``
        (N+1, >=2) the step's predicted (d, eta2) (NaN: none); ``law`` 'mpc' or
        'guidance': whose command went out; ``s`` [m] the path position of the state's Q
        on a closed path of ``length`` [m] (the step's ``on_path``; None: the tracking
        is compared over time windows). Updates the verdict for the next step and
        returns it (True: tripped). ``stamp`` [s]: the state's own time (issue 40, a
        link): the prediction is judged by it (:meth:`_observe_at`); ``origin`` [s]: the
        time of ``predicted``'s first point on the stamps' clock (the stamp + the age the
        step compensated). None: by steps, the state taken as measured at the step.
        """
        by_stamp = stamp is not None and math.isfinite(stamp) and origin is not None \
            and math.isfinite(origin)
        if by_stamp != getattr(self, '_by_stamp', False):
            self._by_stamp = by_stamp
            self.forget()               # the waiting predictions are of the other kind
        if by_stamp:
            return self._observe_at(d, eta2, speed, predicted, law, float(stamp),
                                    float(origin), s, length)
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
        self._track(x, law, k, s, length)
        pending = self._pending
        while pending and pending[0][0] <= k:
            due, made, by, dp, ep = pending.popleft()
            if due == k:
                self._error(x, dp, ep, by, made)
        if law == 'mpc':
            self._last_mpc = k
        if predicted is not None:
            at = prediction_at(predicted, self.step, self._lead * self.sample_period)
            if at is not None:
                pending.append((k + self._lead, k, law, *at))
        self._judge(k)
        return self.tripped

    def _track(self, x, law, k, s, length):
        """Take the new state ``x`` of step ``k`` into each law's tracking (and its stretch)."""
        if s is not None and length is not None:
            # whose flight: the MPC's, its single fallbacks included, until K_GL flew a lead
            flight = 'mpc' if law == 'mpc' or k - self._last_mpc <= self._lead else 'kgl'
            self._lap.add(s, length, x[0], flight)
        track = self._track_mpc if law == 'mpc' else self._track_kgl
        track.add((x[0] / self.lookahead) ** 2)
        if law != 'mpc' and len(self._track_kgl) >= self._track_size:
            self._kgl_record = self._track_kgl.rms()

    def _error(self, x, d_pred, eta2_pred, by, made):
        """Take the error of the prediction made at step ``made`` by law ``by`` against ``x``."""
        e2 = ((x[0] - d_pred) / self.lookahead) ** 2 + _wrap(x[1] - eta2_pred) ** 2
        if by == 'mpc':
            self._mpc.add(e2)
        elif self._last_mpc < made:     # K_GL flew the whole lead: the model of K_GL
            self._kgl.add(e2)

    def _observe_at(self, d, eta2, speed, predicted, law, stamp, origin, s=None, length=None):
        """
        :meth:`observe` by the state's stamp: what the link did to it is not the model's.

        Each prediction waits for the first new state stamped at or after its due time
        (``origin`` + the lead) and is compared at that stamp, read on its grid (at most
        one sampling period late: else the state was lost, and so is the comparison). A
        state seen again (its stamp not newer: nothing came over the link) is neither
        judged nor tracked again; the prediction of its step waits like any other. The
        jump test allows the time between the stamps.
        """
        self._k += 1
        k, delta = self._k, self.sample_period
        x = (float(d), float(eta2), float(speed))
        last, last_stamp = self._last, getattr(self, '_last_stamp', None)
        new = last_stamp is None or stamp > last_stamp
        if new:
            periods = 1.0 if last_stamp is None else max(1.0, (stamp - last_stamp) / delta)
            if not all(map(math.isfinite, x)) or (
                    last is not None and abs(x[0] - last[0]) >
                    JUMP_SPEEDS * max(x[2], last[2]) * delta * periods + JUMP_NOISE):
                self.forget()
                self._last = x if all(map(math.isfinite, x)) else None
                self._last_stamp = stamp
                return self.tripped
            self._last, self._last_stamp = x, stamp
            self._track(x, law, k, s, length)
            pending = self._pending
            while pending and pending[0][0] <= stamp + 1e-9:
                due, made, by, start, p = pending.popleft()
                if stamp - due > delta:
                    continue                 # no state near its time came
                at = prediction_at(p, self.step, stamp - start)
                if at is not None:
                    self._error(x, at[0], at[1], by, made)
        if law == 'mpc':
            self._last_mpc = k
        if predicted is not None:
            p = np.asarray(predicted, dtype=float)
            if p.ndim == 2 and p.shape[1] >= 2:
                due = origin + self._lead * delta
                queue = self._pending
                if queue and queue[-1][0] > due:     # keep them by due time
                    queue = deque(sorted(list(queue) + [(due, k, law, origin, p[:, :2])],
                                         key=lambda e: e[0]))
                    self._pending = queue
                else:
                    queue.append((due, k, law, origin, p[:, :2].copy()))
        self._judge(k)
        return self.tripped

    def _judge(self, k):
        held = (k - self._since) * self.sample_period
        lead, window = self._lead * self.sample_period, self._window * self.sample_period
        if not self.tripped:
            m, ref = self.mismatch, self.reference
            early = self._mpc.rms(RATIO_MIN_SHARE * self._window)
            worse = self._track_mpc.rms()
            lap, lost = self._lap, None
            if lap.in_use and self.tracking > 0.0:
                lost = lap.verdict(self.tracking)
                if self._losses and (lap.progress - self._return_progress
                                     > FORGIVE_LAPS * lap.length):
                    self._losses = 0        # the MPC kept: its losses are forgiven
            gross = False
            if lost is not None:
                why = lost
            elif (not lap.in_use and self.tracking > 0.0
                  and worse > self.tracking * self._kgl_record):
                why = (f'tracking RMS d / L0 {worse:.3f} > mpc.monitor_tracking '
                       f'{self.tracking:g} x K_GL\'s {self._kgl_record:.3f}')
            elif self._tracks_better():
                return          # a model that is off, but the MPC flies better: keep it
            elif m > self.bound and not (self.tracking > 0.0 and self._kgl_known()
                                         and not self._mpc_known()):
                # (the absolute bound waits for the MPC's own tracking once K_GL's is known)
                why = f'RMS error {m:.3f} > mpc.monitor_bound {self.bound:g}'
                gross = True
            elif early > self.ratio * ref and not self._waits_for_tracking(early, ref):
                why = (f'RMS error {early:.3f} > mpc.monitor_ratio {self.ratio:g} x its '
                       f'error {ref:.3f} for K_GL')
                gross = early > GROSS * self.ratio * ref
            else:
                return
            if self.returns and held < RESTREAK_HOLDS * self.current_hold \
                    and not self._first_return and (gross or not self.start_handed_over):
                # (with learning only a gross one: the model changes as it learns, and
                # the tracking test bounds what a mild return costs)
                self._streak = min(self._streak + 1, MAX_BACKOFF)
            elif self.returns:
                self._streak = 0
            self.tripped, self._since = True, k
            self.trips += 1
            # a loss on the same stretches: the return needs evidence (_evidence)
            self._lost_ref = self._kgl.rms(1) if lost is not None else None
            self._losses += lost is not None
            self._first_return = False
            action = ('handing over to K_GL' if self.mode == 'auto' else
                      f'mode {self.mode}: reported only')
            self.logger.warning(
                f'model mismatch: the kite does not do what the MPC model predicts ({why}, '
                f'{lead:g} s ahead over {window:g} s): {action} for at least '
                f'{self.current_hold:g} s (trip {self.trips})')
            self._mpc.clear()       # judged afresh after a return
            self._kgl.clear()       # the return is judged on K_GL's flight from now on
            self._track_mpc.clear()
            self._track_kgl.clear()
            lap.clear_mpc()
            self._pending.clear()   # (the MPC's predictions still waiting included)
        elif (held >= self.current_hold and self.reference < self.clear * self.bound
              and (self.tracking <= 0.0 or self._kgl_known()) and self._evidence(held)):
            self.tripped, self._since = False, k
            self.returns += 1
            self._mpc.clear()       # the MPC is judged on its flight from now on only
            self._track_mpc.clear()
            self._lap.clear_mpc()
            self._return_progress = self._lap.progress
            self.logger.info(
                f'model mismatch cleared (RMS error {self.reference:.3f} of the model\'s '
                f'prediction of K_GL < {self.clear:g} x mpc.monitor_bound {self.bound:g}) '
                f'after {held:.1f} s: the MPC resumes (return {self.returns})')
