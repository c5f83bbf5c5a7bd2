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
A lap-indexed model of what the MPC does not predict (issue 31; docs/learning.md).

The kite flies the same eight again and again: gravity along it, the speed the forces
give, the actuator and the tether act the same way at the same place every lap.  This
module learns, as functions of the normalised arc length sigma = s / L of the path
(periodic), the lateral-acceleration residual r(sigma) [m/s^2] of the prediction model
(:mod:`kite_mpc.prediction_model`) and the speed v(sigma) [m/s]:

    eta2' = -(a + a_dist + r(sigma) cos(eta2)) / v - kappa s'          (eq. 12 + r)

r is a side force across the path (its component across the velocity is r cos(eta2)),
so it enters a_dist exactly as gravity's g_sin does (``prediction_model``).  Over a
sliding window of W ticks the measured heading change Delta eta2 and the model's own
terms give one linear equation in the basis weights theta (r = phi(sigma) . theta):

    y = -(Delta eta2 + int (a + a_dist) / v dt + int kappa s' dt) / int dt / v
      = [int phi(sigma) cos(eta2) / v dt / int dt / v] . theta + noise,

with ``a`` the lateral acceleration of the roll commands acting (the sent ones, through
the dead time).  theta follows by exponentially weighted (forgetting) least squares in
information form, R = lambda R + phi phi^T, b = lambda b + phi y, theta = (R + eps I)^-1 b
(no wind-up: an unvisited weight decays to 0).  The basis is periodic: hat functions on
M nodes (piecewise linear) or a Fourier series of M / 2 harmonics.

Safety: samples with non-finite inputs, a slow kite, |d| > L0, |eta2| > eta2_max, a jump of
the arc length or the step counter (a discontinuity: the window restarts), |y| beyond
twice what the lift can do, or an innovation beyond ``gate`` x its RMS are refused; the
correction is clipped to ``max_fraction`` abar and is zero until every segment of the
path has ``min_samples`` (coverage); a new path or :meth:`ResidualLearner.reset` drops
everything.  Pure numpy, no ROS.
"""

from collections import deque
from dataclasses import dataclass
import json
import math

import numpy as np

#: the periodic bases of the learner (LearningParams.basis)
BASES = ('hat', 'fourier')
#: file format tag of a saved profile
FORMAT = 'kite_mpc.residual/1'


@dataclass(frozen=True)
class LearningParams:
    """Parameters of the learner (the ``learning.*`` section; units per field)."""

    enabled: bool = False          # [-] learn and compose the residual into the model
    basis: str = 'hat'             # [-] 'hat' | 'fourier' (BASES), periodic in s / L
    size: int = 20                 # [-] M: hat nodes, or 2 x harmonics + 1 (fourier)
    window: float = 0.5            # [s] W: one equation per tick over the last W seconds
    memory: float = 90.0           # [s] forgetting time constant of the least squares
    ridge: float = 0.5             # [-] eps of (R + eps I): pulls uncovered weights to 0
    min_samples: float = 10.0      # [-] coverage: samples per segment before it acts
    max_fraction: float = 0.5      # [-] |r| <= this x abar (what the lift can do)
    min_correction: float = 0.05   # [-] acts only if its RMS is at least this x abar
    gate: float = 4.0              # [-] refuse an innovation beyond gate x its RMS
    confidence: float = 1.5        # [-] off while the recent innovations exceed this x RMS
    confidence_time: float = 3.0   # [s] time constant of the recent innovations
    eta2_max: float = 0.6          # [rad] learn only while |eta2| is below this
    min_speed: float = 3.0         # [m/s] learn only above this speed
    speed: bool = True             # [-] the learned speed profile along the horizon
    file: str = ''                 # [-] profile loaded at start and saved ('' none)

    def __post_init__(self):
        checks = [
            (self.basis in BASES, f'basis must be one of {BASES}'),
            (4 <= self.size <= 400, 'size must be in [4, 400]'),
            (self.window > 0.0 and self.memory > 0.0, 'window and memory must be > 0'),
            (self.ridge > 0.0 and self.min_samples >= 0.0,
             'ridge must be > 0 and min_samples >= 0'),
            (0.0 <= self.max_fraction <= 2.0 and 0.0 <= self.min_correction <= 1.0,
             'max_fraction must be in [0, 2] and min_correction in [0, 1]'),
            (self.confidence >= 0.0 and self.confidence_time > 0.0,
             'confidence must be >= 0 and confidence_time > 0'),
            (self.gate > 0.0 and 0.0 < self.eta2_max <= math.pi,
             'gate must be > 0 and eta2_max in (0, pi]'),
            (self.min_speed >= 0.0, 'min_speed must be >= 0'),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)


def basis(kind, size, sigma):
    """Return phi(sigma), shape (len(sigma), size): the periodic basis at s / L = sigma."""
    sigma = np.mod(np.atleast_1d(np.asarray(sigma, dtype=float)), 1.0)
    if kind == 'hat':    # periodic piecewise-linear interpolation on `size` nodes
        x = sigma * size
        i = np.floor(x).astype(int) % size
        w = x - np.floor(x)
        out = np.zeros((sigma.size, size))
        rows = np.arange(sigma.size)
        out[rows, i] = 1.0 - w
        out[rows, (i + 1) % size] += w
        return out
    harmonics = (size - 1) // 2
    k = np.arange(1, harmonics + 1)
    arg = 2.0 * math.pi * np.outer(sigma, k)
    out = np.zeros((sigma.size, size))
    out[:, 0] = 1.0
    out[:, 1:1 + harmonics] = np.cos(arg)
    out[:, 1 + harmonics:1 + 2 * harmonics] = np.sin(arg)
    return out


class _Channel:
    """Forgetting least squares in information form over the basis (one profile)."""

    def __init__(self, size, ridge):
        self.size, self.ridge = size, ridge
        self.clear()

    def clear(self):
        self.R = np.zeros((self.size, self.size))
        self.b = np.zeros(self.size)
        self._theta = np.zeros(self.size)
        self._dirty = False      # theta is solved when asked for, once per update
        self.sq = 0.0            # forgetting sum of squared innovations (and its weight)
        self.sq_weight = 0.0
        self.before = 0.0        # ... of the targets themselves (the residual before)

    def add(self, phi, y, forget):
        innovation = y - float(phi @ self.theta)
        self.R *= forget
        self.b *= forget
        self.R += np.outer(phi, phi)
        self.b += phi * y
        self.sq = forget * self.sq + innovation * innovation
        self.before = forget * self.before + y * y
        self.sq_weight = forget * self.sq_weight + 1.0
        self._dirty = True
        return innovation

    @property
    def theta(self):
        """Return the weights (R + eps I)^-1 b (solved once per update)."""
        if self._dirty:
            self._theta = np.linalg.solve(self.R + self.ridge * np.eye(self.size), self.b)
            self._dirty = False
        return self._theta

    @property
    def rms(self):
        """Return (RMS of the targets, RMS of the innovations) [units of y]."""
        w = max(self.sq_weight, 1e-12)
        return math.sqrt(self.before / w), math.sqrt(self.sq / w)

    def state(self):
        return dict(R=self.R.tolist(), b=self.b.tolist(), sq=self.sq, before=self.before,
                    sq_weight=self.sq_weight)

    def load(self, data):
        R, b = np.asarray(data['R'], dtype=float), np.asarray(data['b'], dtype=float)
        if R.shape != (self.size, self.size) or b.shape != (self.size,) \
                or not (np.all(np.isfinite(R)) and np.all(np.isfinite(b))):
            raise ValueError('the saved profile does not match the basis')
        self.R, self.b = R, b
        self.sq, self.before = float(data['sq']), float(data['before'])
        self.sq_weight = float(data['sq_weight'])
        self._dirty = True


class ResidualLearner:
    """
    The learned residual r(s / L) [m/s^2] and speed v(s / L) [m/s] of one path.

    ``sample_period`` [s] the controller's delta; ``lookahead`` [m] L0.  Feed it every
    tick (:meth:`observe`), read the horizon's profile with :meth:`residual_at` and
    :meth:`speed_at`; :attr:`active` says whether the correction acts.
    """

    def __init__(self, params: LearningParams, sample_period, lookahead):
        self.params = params
        self.sample_period = float(sample_period)
        self.lookahead = float(lookahead)
        #: the basis on 200 points of the path (the correction's RMS)
        self._grid = basis(params.basis, params.size, np.linspace(0.0, 1.0, 200,
                                                                  endpoint=False))
        self.reset()

    # -- life cycle --------------------------------------------------------------------

    def reset(self, path_length=math.nan):
        """Drop everything learned (a reset, or a new path of ``path_length`` [m])."""
        p = self.params
        self.path_length = float(path_length)
        self.accel = _Channel(p.size, p.ridge)
        self.speed = _Channel(p.size, p.ridge)
        self._rms_of, self._rms = None, 0.0
        self.counts = np.zeros(p.size)   # forgetting count of the samples per segment
        self.refused = 0           # samples refused (bad data, outliers)
        self.roll_state = None     # (actual roll [rad], step) of the lag model
        self.accepted = 0
        self.restart()

    def restart(self):
        """Forget the window (a discontinuity): the next equation starts afresh."""
        self._ticks = deque()       # per tick: (known terms, weight, regressor, speed, phi)
        self._last = None           # (step index, s, eta2, turn, speed) of the last tick
        #: the kite tracks (its last tick was usable): the correction acts only then, a
        #: kite far from the path (a gust, a re-capture) flies the nominal model
        self.tracking = False
        self.recent = 0.0           # short mean square of the innovations (confidence)

    def _path(self, length):
        """Drop what was learned on another path (a change of its length)."""
        if not (length > 0.0 and math.isfinite(length)):
            return False
        if not abs(length - self.path_length) <= 1e-6 * length:
            self.reset(length)
        return True

    # -- learning ----------------------------------------------------------------------

    def observe(self, index, s, d, eta2, speed, accel_over_v, turn, lift_bound, length):
        """
        Take one tick; return 'ok', 'window', or why it was refused.

        ``index`` the controller's step counter (consecutive ticks differ by 1), ``s``
        [m] arc length of Q on a path of ``length`` [m], (d [m], eta2 [rad], speed
        [m/s]); ``accel_over_v`` [1/s] = (a + a_dist) / v of the commands acting over
        the last period (known terms; from :func:`observe_controller`), ``turn`` [rad/s]
        kappa s' now; ``lift_bound`` [m/s^2] abar now.
        """
        p, dt = self.params, self.sample_period
        if not self._path(length):
            return 'no_path'
        values = (s, d, eta2, speed, accel_over_v, turn, lift_bound)
        if not all(math.isfinite(float(x)) for x in values):
            self.refused += 1
            self.restart()
            return 'non_finite'
        if speed < p.min_speed or lift_bound <= 0.0 or abs(d) > self.lookahead \
                or abs(eta2) > p.eta2_max:
            self.restart()
            return 'not_tracking'
        last, self._last = self._last, (index, s, eta2, turn, speed)
        self.tracking = True
        if last is None:
            return 'window'
        flown = (s - last[1] + 0.5 * length) % length - 0.5 * length
        if index != last[0] + 1 or abs(flown - speed * dt) > 0.5 * speed * dt + 1.0:
            self.restart()               # a gap, a jump back or forth: no equation spans it
            self._last = (index, s, eta2, turn, speed)
            self.tracking = True
            return 'discontinuity'
        d_eta2 = math.remainder(eta2 - last[2], 2.0 * math.pi)
        sigma = ((s - 0.5 * flown) % length) / length
        phi = basis(p.basis, p.size, sigma)[0]
        inv_v = 0.5 * dt * (1.0 / speed + 1.0 / last[4])        # trapezoids over the period
        self._ticks.append((d_eta2 + accel_over_v * dt + 0.5 * (turn + last[3]) * dt, inv_v,
                            phi * math.cos(eta2) * inv_v, speed, phi))
        width = max(1, int(round(p.window / dt)))
        while len(self._ticks) > width:
            self._ticks.popleft()
        if len(self._ticks) < width:
            return 'window'
        known = sum(t[0] for t in self._ticks)
        weight = sum(t[1] for t in self._ticks)
        reg = sum(t[2] for t in self._ticks) / weight
        y = -known / weight
        if abs(y) > 2.0 * lift_bound:    # more than the lift can do: not this kite's turn
            self.refused += 1
            return 'outlier'
        forget = math.exp(-dt / p.memory)
        if self.active:
            _, rms = self.accel.rms
            innovation = y - float(reg @ self.accel.theta)
            fade = math.exp(-dt / p.confidence_time)
            self.recent = fade * self.recent + (1.0 - fade) * innovation * innovation
            if abs(innovation) > p.gate * max(rms, 0.05 * lift_bound):
                self.refused += 1
                return 'outlier'
        self.accel.add(reg, y, forget)
        self.counts = forget * self.counts + basis('hat', p.size, sigma)[0]
        self.speed.add(self._ticks[-1][4], float(self._ticks[-1][3]), forget)
        self.accepted += 1
        return 'ok'

    # -- what the model uses -----------------------------------------------------------

    def coverage(self):
        """Return (M,) the forgetting count of the samples per path segment (of M)."""
        return self.counts.copy()

    @property
    def coverage_fraction(self):
        """Return the fraction [-] of segments with at least min_samples."""
        if not self.accepted:
            return 0.0
        return float(np.mean(self.coverage() >= self.params.min_samples))

    @property
    def active(self):
        """Return True once every segment is covered (the correction acts)."""
        return self.accepted > 0 and float(self.counts.min()) >= self.params.min_samples

    def correction_rms(self):
        """Return the RMS [m/s^2] of the learned profile over the path (0 if inactive)."""
        if not self.active:
            return 0.0
        theta = self.accel.theta
        if self._rms_of is not theta:     # once per update of theta
            self._rms_of = theta
            self._rms = float(np.sqrt(np.mean((self._grid @ theta) ** 2)))
        return self._rms

    def applies(self, lift_bound):
        """Return True if the correction acts: active, and its RMS >= min_correction abar."""
        return self.active and self.tracking and self.confident and \
            self.correction_rms() >= self.params.min_correction * float(lift_bound)

    @property
    def confident(self):
        """
        Return True unless the recent innovations are far above the profile's RMS.

        The mean square of the innovations over ``confidence_time`` (refused samples
        included) against ``confidence`` x their RMS over the memory: a gust or a lull the
        profile does not describe (the residual then depends on the state, not on the
        place) switches the correction off until the kite flies as learned again.
        ``confidence`` 0: always.
        """
        c = self.params.confidence
        return c <= 0.0 or math.sqrt(self.recent) <= c * self.accel.rms[1]

    def residual_at(self, s, lift_bound):
        """Return r [m/s^2] at arc lengths ``s`` [m], clipped to max_fraction abar; 0 if not on."""
        s = np.atleast_1d(np.asarray(s, dtype=float))
        if not self.applies(lift_bound):
            return np.zeros(s.size)
        p = self.params
        r = basis(p.basis, p.size, s / self.path_length) @ self.accel.theta
        bound = p.max_fraction * float(lift_bound)
        return np.clip(r, -bound, bound)

    def speed_at(self, s):
        """Return the learned speed [m/s] at arc lengths ``s`` [m] (None if inactive)."""
        if not (self.active and self.tracking):
            return None
        p = self.params
        return basis(p.basis, p.size, np.asarray(s, dtype=float) / self.path_length) \
            @ self.speed.theta

    def summary(self):
        """Return the learning state: coverage, RMS before/after, correction size [m/s^2]."""
        before, after = self.accel.rms
        size = self.correction_rms()
        return dict(active=self.active, coverage=self.coverage_fraction,
                    residual_rms_before=before, residual_rms_after=after,
                    correction_rms=size, accepted=self.accepted, refused=self.refused,
                    path_length=self.path_length)

    # -- files -------------------------------------------------------------------------

    def save(self, filename):
        """Write the learned profile (JSON) to ``filename``."""
        p = self.params
        data = dict(format=FORMAT, basis=p.basis, size=p.size, ridge=p.ridge,
                    path_length=self.path_length, accepted=self.accepted,
                    counts=self.counts.tolist(), accel=self.accel.state(),
                    speed=self.speed.state())
        with open(filename, 'w', encoding='utf-8') as f:
            json.dump(data, f)

    def load(self, filename):
        """Read a profile saved by :meth:`save`; ValueError if it is not one of this basis."""
        with open(filename, encoding='utf-8') as f:
            data = json.load(f)
        p = self.params
        if data.get('format') != FORMAT or data.get('basis') != p.basis \
                or int(data.get('size', -1)) != p.size:
            raise ValueError(f'{filename}: not a {p.basis} profile of size {p.size}')
        self.reset(float(data['path_length']))
        self.accel.load(data['accel'])
        self.speed.load(data['speed'])
        self.tracking = True         # until a tick says otherwise
        self.accepted = int(data['accepted'])
        counts = np.asarray(data['counts'], dtype=float)
        if counts.shape != (p.size,) or not np.all(np.isfinite(counts)):
            raise ValueError(f'{filename}: its coverage does not match the basis')
        self.counts = counts


def make_learner(params, sample_period, lookahead):
    """Return the learner of ``params`` (MpcParams: its ``learning``), or None if off."""
    learning = getattr(params, 'learning', None)
    if learning is None or not learning.enabled:
        return None
    return ResidualLearner(learning, sample_period, lookahead)


def observe_controller(controller, path, s_q, d, eta2, speed, lift, curvature,
                       accel_bias=None):
    """
    Feed ``controller``'s learner one tick (before its step); return its verdict or None.

    The known terms of the period just flown: the roll commands acting over it (those
    sent one dead time earlier: the controller's command history, the input buffer of
    the dead time), gravity (``mpc.gravity``) and the estimator's bias
    (``mpc.disturbance``, ``accel_bias`` [m/s^2]) at Q, and the path frame's turning
    kappa s' (``curvature`` [1/m] at Q).  Never raises on bad input (refused instead).
    """
    from kite_mpc import local_model as lm
    learner = getattr(controller, 'learner', None)
    if learner is None or path is None:
        return None
    try:
        d, eta2, speed, lift, curvature = (float(x) for x in (d, eta2, speed, lift,
                                                              curvature))
        s_q = float(s_q)
        kite, model = controller.kite, controller.model
        index = controller._step_index + 1           # the step about to run
        now = index * controller.sample_period
        dead, delta = model.dead_time, controller.sample_period
        history = controller._history
        if model.lagged:        # the actual roll through the lag: trapezoid over the period
            was = getattr(learner, 'roll_state', None)
            if was is None or was[1] != index - 1:
                was = (history.held(now - delta - dead), index - 1)
            psi = model.actual_roll(was[0], now - delta, now, history)
            learner.roll_state = (psi, index)
            accel = 0.5 * sum(float(lm.accel_from_roll(r, lift, kite.mass, kite.psi_max))
                              for r in (was[0], psi))
        else:                   # the commands sent one dead time earlier, as they acted
            accel = sum(float(lm.accel_from_roll(roll, lift, kite.mass, kite.psi_max)) * span
                        for roll, span in history.segments(now - delta - dead, now - dead)
                        ) / delta
        dist = 0.0
        if model.gravity > 0.0 and math.isfinite(s_q):
            _, beta = path.point(s_q)
            chi = float(path.heading(s_q)) - eta2
            dist += model.gravity * math.cos(float(beta)) * math.sin(chi)
        if model.disturbance and accel_bias is not None and math.isfinite(accel_bias):
            dist += float(accel_bias)
        turn = float(lm.frenet_turn_rate(d, eta2, speed, curvature))
        abar = lift * math.sin(kite.psi_max) / kite.mass
        return learner.observe(index, s_q, d, eta2, speed, (accel + dist) / speed, turn,
                               abar, float(path.length))
    except (TypeError, ValueError, ZeroDivisionError, OverflowError):
        learner.restart()
        return 'non_finite'
