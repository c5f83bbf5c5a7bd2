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

The learner's clock is the states' own stamps: a state seen again (the same stamp) is not
learned twice, and each equation spans the time that passed between two states (a missed
tick is two periods, not one).  The commands of the window are those that acted on the
kite between the two states: the state is ``state_age`` old when the step runs (its age
and ``mpc.link_delay``, as x0 takes it), and a command acts ``mpc.dead_time`` after it is
sent (:class:`kite_mpc.step_learning.LearningFeed`, the one feed of the controller and the
offline ``learn``).

Safety: samples with non-finite inputs, a slow kite, |d| > L0, |eta2| > eta2_max, a jump of
the arc length or a gap of the stamps (a discontinuity: the window restarts), |y| beyond
twice what the lift can do, or an innovation beyond ``gate`` x its RMS are refused; a
refused innovation still ages the estimate (forgetting, coverage) and enters the
innovations' RMS, so a lasting change is relearned instead of being refused forever; the
correction is clipped to ``max_fraction`` abar and is zero until every segment of the
path has ``min_samples`` (coverage); a new path or :meth:`ResidualLearner.reset` drops
everything.  Pure numpy, no ROS.
"""

from collections import deque
import copy
from dataclasses import dataclass
import json
import math

import numpy as np

# the periodic basis and its least squares (kite_mpc.learning_basis) are this module's names too
from kite_mpc.learning_basis import at_places, basis, hat_places, profile  # noqa: F401
from kite_mpc.learning_basis import ForgettingLeastSquares

#: the periodic bases of the learner (LearningParams.basis)
BASES = ('hat', 'fourier')
#: file format tag of a saved profile
FORMAT = 'kite_mpc.residual/1'
#: LearningParams fields a learner needs no rebuild of the MPC for (ResidualLearner.configure;
#: basis and size give a new, empty profile); ``enabled`` changes the NLP, ``file`` is the node's
LIVE_FIELDS = ('basis', 'size', 'window', 'memory', 'ridge', 'min_samples', 'max_fraction',
               'min_correction', 'gate', 'confidence', 'confidence_time', 'eta2_max',
               'min_speed', 'speed')
#: [-] a gap between two states longer than this many sample periods restarts the window
MAX_GAP = 4.0
#: [-] the leads (fractions of the horizon) at which the speed's predictions are checked
SPEED_LEADS = (0.25, 0.5, 0.75, 1.0)
#: [-] the learned speed acts where its mean square error is below (1 - margin) x the held
#: speed's, fully below (1 - 2 margin) x (linear in between)
SPEED_MARGIN = 0.1
#: [s] forgetting time constant of the speed check (at most ``learning.memory``)
SPEED_CHECK_MEMORY = 30.0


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


#: what :meth:`ResidualLearner.load` raises for a file that is not a saved profile of
#: its basis (missing, unreadable, another format, a field missing or mistyped): the one
#: list the node and ``evaluate`` catch to learn from scratch instead
PROFILE_ERRORS = (OSError, ValueError, KeyError, TypeError)


class ResidualLearner:
    """
    The learned residual r(s / L) [m/s^2] and speed v(s / L) [m/s] of one path.

    ``sample_period`` [s] the controller's delta (the gap a window spans at most is
    :data:`MAX_GAP` of it); ``lookahead`` [m] L0.  Feed it each new state
    (:meth:`observe`, or :class:`~kite_mpc.step_learning.LearningFeed` which computes the
    known terms), read the horizon's profile with :meth:`residual_at` and :meth:`speed_at`:
    :attr:`covered` says whether every segment has its samples, :meth:`applies` whether the
    correction acts.
    """

    def __init__(self, params: LearningParams, sample_period, lookahead):
        self.params = params
        self.sample_period = float(sample_period)
        self.lookahead = float(lookahead)
        #: [m/s^2] abar of the last sample (what :meth:`summary` judges ``applies`` by)
        self.lift_bound = math.nan
        #: [s] the horizon the speed is predicted over (the controller sets its own)
        self.horizon = 2.0
        self._grid = None
        self.reset()

    # -- life cycle --------------------------------------------------------------------

    def reset(self, path_length=math.nan):
        """Drop everything learned (a reset, or a new path of ``path_length`` [m])."""
        p = self.params
        #: the basis on 200 points of the path (the correction's RMS)
        self._grid = basis(p.basis, p.size, np.linspace(0.0, 1.0, 200, endpoint=False))
        self.path_length = float(path_length)
        self.accel = ForgettingLeastSquares(p.size, p.ridge)
        self.speed = ForgettingLeastSquares(p.size, p.ridge)
        self._rms_of, self._rms = None, 0.0
        self.counts = np.zeros(p.size)   # forgetting count of the samples per segment
        self.refused = 0           # samples refused (bad data, outliers)
        self.accepted = 0
        self._gate_sq, self._gate_weight = 0.0, 0.0    # the outlier gate's (_gate_rms)
        #: per segment (hat weights of M): forgetting sums of the squared errors of the
        #: learned speed's and the held speed's predictions against the speed then measured,
        #: and their weight (:meth:`speed_weight`)
        self.speed_check = np.zeros((3, p.size))
        self._checks, self._weights = 0, None    # speed checks made, the weights of them
        self.restart()

    def restart(self):
        """Forget the window (a discontinuity): the next equation starts afresh."""
        self._ticks = deque()       # per tick: (known terms, weight, regressor, speed, phi, dt)
        self._last = None           # (stamp, s, eta2, turn, speed) of the last usable state
        self._stamp = math.nan      # [s] the stamp of the last state seen (repeats refused)
        #: the kite tracks (its last tick was usable): the correction acts only then, a
        #: kite far from the path (a gust, a re-capture) flies the nominal model
        self.tracking = False
        self.recent = 0.0           # short mean square of the innovations (confidence)
        self._past = deque()        # (stamp, s, speed) of the states of the last horizon

    def configure(self, params: LearningParams):
        """
        Take new settings without losing the profile; return None, or why it was dropped.

        The thresholds act from the next sample on; another ``basis`` or ``size`` is
        another profile (the learned one is dropped, and the text says so); ``window``
        restarts the window.  ``enabled`` is the controller's (it changes the NLP).
        """
        old, self.params = self.params, params
        if (old.basis, old.size) != (params.basis, params.size):
            self.reset(self.path_length)
            return (f'learning.basis/size {old.basis} {old.size} -> {params.basis} '
                    f'{params.size}: the learned profile is dropped (another basis)')
        for channel in (self.accel, self.speed):
            channel.ridge = params.ridge
            channel._dirty = True
        self._rms_of = None
        if old.window != params.window:
            self.restart()
        return None

    def take_over(self, other):
        """
        Continue what ``other`` (the learner of a replaced controller) learned.

        Return None when taken over (or ``other`` is None), else why not: another basis.
        This learner keeps its own settings and L0; a reset of ``other`` is kept too
        (what it has learned since is all that is taken).
        """
        if other is None:
            return None
        mine, theirs = self.params, other.params
        if (mine.basis, mine.size) != (theirs.basis, theirs.size):
            return (f'the learned profile ({theirs.basis} {theirs.size}) is dropped: '
                    f'this controller learns on {mine.basis} {mine.size}')
        self.reset(other.path_length)
        self.accel, self.speed = copy.deepcopy(other.accel), copy.deepcopy(other.speed)
        for channel in (self.accel, self.speed):
            channel.ridge = mine.ridge
            channel._dirty = True
        self.counts = other.counts.copy()
        self.speed_check = other.speed_check.copy()
        self._checks, self._weights = other._checks, None
        self.accepted, self.refused = other.accepted, other.refused
        self._gate_sq, self._gate_weight = other._gate_sq, other._gate_weight
        self.lift_bound = other.lift_bound
        return None

    def _gate_rms(self):
        """
        Return the RMS [m/s^2] of the innovations the outlier gate judges by.

        That of the accepted ones (:attr:`accel`'s, which the confidence gate and the
        diagnostics use) with each refused one in at the gate's size: a lasting change
        widens the gate until it is relearned, a glitch moves it little.
        """
        if not self._gate_weight > 0.0:
            return self.accel.rms[1]
        return math.sqrt(self._gate_sq / self._gate_weight)

    def _path(self, length):
        """Return None on the learned path, 'new_path' (dropped) or 'no_path'."""
        if not (length > 0.0 and math.isfinite(length)):
            return 'no_path'
        if not abs(length - self.path_length) <= 1e-6 * length:
            had = self.accepted > 0
            self.reset(length)
            return 'new_path' if had else None
        return None

    # -- learning ----------------------------------------------------------------------

    def observe(self, stamp, s, d, eta2, speed, accel_over_v, turn, lift_bound, length):
        """
        Take one state; return 'ok', 'window', 'repeated', or why it was refused.

        ``stamp`` [s] the state's own stamp (a state seen again has the same one: not
        learned twice; the equation spans the time between two stamps), ``s`` [m] arc
        length of Q on a path of ``length`` [m], (d [m], eta2 [rad], speed [m/s]);
        ``accel_over_v`` [1/s] = (a + a_dist) / v of the commands acting since the last
        state (known terms; from :class:`~kite_mpc.step_learning.LearningFeed`), ``turn``
        [rad/s] kappa s' now; ``lift_bound`` [m/s^2] abar now.  'new_path': what was learned
        on another path was dropped (this state starts the new one).
        """
        p, dt = self.params, self.sample_period
        path = self._path(length)
        if path == 'no_path':
            return path
        values = (stamp, s, d, eta2, speed, accel_over_v, turn, lift_bound)
        if not all(math.isfinite(float(x)) for x in values):
            self.refused += 1
            self.restart()
            return 'non_finite'
        if stamp == self._stamp:
            return 'repeated'              # the same state again: no period was flown
        self._stamp = stamp
        if speed < p.min_speed or lift_bound <= 0.0 or abs(d) > self.lookahead \
                or abs(eta2) > p.eta2_max:
            self.restart()
            self._stamp = stamp
            return 'not_tracking'
        last, self._last = self._last, (stamp, s, eta2, turn, speed)
        self.tracking = True
        if last is None:
            return path or 'window'
        elapsed = stamp - last[0]
        flown = (s - last[1] + 0.5 * length) % length - 0.5 * length
        if not 0.0 < elapsed <= MAX_GAP * dt \
                or abs(flown - speed * elapsed) > 0.5 * speed * elapsed + 1.0:
            self.restart()               # a gap, a jump back or forth: no equation spans it
            self._last, self._stamp = (stamp, s, eta2, turn, speed), stamp
            self.tracking = True
            return 'discontinuity'
        self._check_speed(stamp, s, speed, elapsed)
        d_eta2 = math.remainder(eta2 - last[2], 2.0 * math.pi)
        sigma = ((s - 0.5 * flown) % length) / length
        phi = basis(p.basis, p.size, sigma)[0]
        inv_v = 0.5 * elapsed * (1.0 / speed + 1.0 / last[4])   # trapezoids over the period
        self._ticks.append((d_eta2 + accel_over_v * elapsed + 0.5 * (turn + last[3]) * elapsed,
                            inv_v, phi * math.cos(eta2) * inv_v, speed, phi, elapsed))
        span = sum(t[5] for t in self._ticks)
        while len(self._ticks) > 1 and span - self._ticks[0][5] >= p.window - 0.5 * dt:
            span -= self._ticks.popleft()[5]
        if span < p.window - 0.5 * dt:
            return 'window'
        known = sum(t[0] for t in self._ticks)
        weight = sum(t[1] for t in self._ticks)
        reg = sum(t[2] for t in self._ticks) / weight
        y = -known / weight
        if abs(y) > 2.0 * lift_bound:    # more than the lift can do: not this kite's turn
            self.refused += 1
            return 'outlier'
        forget = math.exp(-elapsed / p.memory)
        self.lift_bound = float(lift_bound)
        if self.covered:
            rms = self._gate_rms()
            innovation = y - float(reg @ self.accel.theta)
            fade = math.exp(-elapsed / p.confidence_time)
            self.recent = fade * self.recent + (1.0 - fade) * innovation * innovation
            gate = p.gate * max(rms, 0.05 * lift_bound)
            if abs(innovation) > gate:
                # refused, but the estimate ages (coverage too) and the innovation enters
                # its RMS, at the gate's size (a glitch moves it little): a lasting change
                # widens the gate until it is relearned, a larger one is relearned once
                # its segments are no longer covered
                self.refused += 1
                self.accel.age(forget)
                self.speed.age(forget)
                self.counts = forget * self.counts
                self._gate_sq = forget * self._gate_sq + gate * gate
                self._gate_weight = forget * self._gate_weight + 1.0
                return 'outlier'
        innovation = self.accel.add(reg, y, forget)
        self._gate_sq = forget * self._gate_sq + innovation * innovation
        self._gate_weight = forget * self._gate_weight + 1.0
        self.counts = forget * self.counts + basis('hat', p.size, sigma)[0]
        self.speed.add(self._ticks[-1][4], float(self._ticks[-1][3]), forget)
        self.accepted += 1
        return 'ok'

    def _check_speed(self, stamp, s, speed, elapsed):
        """
        Score the learned speed's predictions of this state's ``speed`` against the held one.

        From the states SPEED_LEADS x :attr:`horizon` ago (v_j at s_j), the learned speed
        predicted v_j v(s) / v(s_j) (clipped as :func:`prediction_model.learned_speeds`),
        the held one v_j: their squared errors enter the segments of ``s`` (the place
        predicted) with the profile as it is now.
        """
        past, horizon = self._past, self.horizon
        past.append((stamp, s, speed))
        while len(past) > 2 and stamp - past[1][0] >= horizon:
            past.popleft()
        if not self.accepted or len(past) < 2:
            return
        stamps = np.fromiter((x[0] for x in past), float, len(past))
        ages = stamp - stamps
        picks = sorted({int(np.argmin(np.abs(ages - f * horizon))) for f in SPEED_LEADS})
        picks = [i for i in picks if ages[i] > 0.5 * self.sample_period]
        if not picks:
            return
        p = self.params
        places = np.array([s] + [past[i][1] for i in picks]) / self.path_length
        v = profile(p.basis, p.size, places, self.speed.theta)
        if not np.all(v > 0.0):
            return
        held = np.array([past[i][2] for i in picks])
        learned = held * np.clip(v[0] / v[1:], 0.5, 2.0)
        forget = math.exp(-elapsed / min(SPEED_CHECK_MEMORY, p.memory))
        hat = basis('hat', p.size, s / self.path_length)[0]
        check = self.speed_check
        check *= forget
        check[0] += hat * float(np.mean((learned - speed) ** 2))
        check[1] += hat * float(np.mean((held - speed) ** 2))
        check[2] += hat
        self._checks += 1                # the speed weights change (speed_weights)

    def speed_weights(self):
        """
        Return (M,) per segment the weight [0, 1] of the learned speed against the held one.

        1 where the learned speed's mean square error is below (1 - 2 SPEED_MARGIN) x the
        held speed's, 0 above (1 - SPEED_MARGIN) x it (linear in between), in the segment
        and over the whole path (the product of both); 0 where fewer than ``min_samples``
        checks were made (no evidence: the held speed).
        """
        key = (self._checks, self.params.min_samples)
        if self._weights is not None and self._weights[0] == key:
            return self._weights[1]
        learned, held, weight = self.speed_check

        def better(err, ref):
            gain = 1.0 - err / np.maximum(ref, 1e-12)
            return np.clip((gain - SPEED_MARGIN) / SPEED_MARGIN, 0.0, 1.0)
        # per segment, and over the whole path (a place-wise win by chance on a kite
        # whose speed does not follow the place is not one)
        w = better(learned, held) * better(learned.sum(), held.sum())
        w = np.where(weight >= self.params.min_samples, w, 0.0)
        self._weights = (key, w)         # until the next check (or another min_samples)
        return w

    def speed_weight(self, s):
        """Return the learned speed's weight [0, 1] at arc lengths ``s`` [m] (0: held)."""
        sigma = np.asarray(s, dtype=float) / self.path_length
        return profile('hat', self.params.size, sigma, self.speed_weights())

    def prime(self):
        """Solve now what the next step reads (the weights, the speed weights, the RMS)."""
        _ = (self.accel.theta, self.speed.theta)   # (solved once per update)
        self.speed_weights()
        self.correction_rms()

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
    def covered(self):
        """Return True once every segment has ``min_samples`` (the profile is known)."""
        return self.accepted > 0 and float(self.counts.min()) >= self.params.min_samples

    @property
    def active(self):
        """Return :attr:`covered` (the name of the first rounds)."""
        return self.covered

    def correction_rms(self):
        """Return the RMS [m/s^2] of the learned profile over the path (0 if not covered)."""
        if not self.covered:
            return 0.0
        theta = self.accel.theta
        if self._rms_of is not theta:     # once per update of theta
            self._rms_of = theta
            self._rms = float(np.sqrt(np.mean((self._grid @ theta) ** 2)))
        return self._rms

    def applies(self, lift_bound):
        """Return True if the correction acts: covered, tracking, confident, big enough."""
        return self.covered and self.tracking and self.confident and \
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
        r = profile(p.basis, p.size, s / self.path_length, self.accel.theta)
        bound = p.max_fraction * float(lift_bound)
        return np.clip(r, -bound, bound)

    def speed_and_weight(self, s):
        """
        Return (learned speed [m/s], its weight [0, 1]) at arc lengths ``s`` [m].

        :meth:`speed_at` and :meth:`speed_weight` in one (the hat's places found once);
        (None, None) if not covered.
        """
        if not (self.covered and self.tracking):
            return None, None
        p = self.params
        sigma = np.asarray(s, dtype=float) / self.path_length
        weights = self.speed_weights()
        if p.basis != 'hat':
            return (profile(p.basis, p.size, sigma, self.speed.theta),
                    profile('hat', p.size, sigma, weights))
        places = hat_places(p.size, sigma)
        return at_places(places, self.speed.theta), at_places(places, weights)

    def speed_at(self, s):
        """Return the learned speed [m/s] at arc lengths ``s`` [m] (None if not covered)."""
        if not (self.covered and self.tracking):
            return None
        p = self.params
        sigma = s / self.path_length if isinstance(s, float) \
            else np.asarray(s, dtype=float) / self.path_length
        return profile(p.basis, p.size, sigma, self.speed.theta)

    def summary(self):
        """Return the learning state: coverage, RMS before/after, correction size [m/s^2]."""
        before, after = self.accel.rms
        size = self.correction_rms()
        bound = self.lift_bound
        learned, held, _ = self.speed_check
        speed_ratio = math.sqrt(learned.sum() / held.sum()) if held.sum() > 0.0 else math.nan
        return dict(active=self.covered, covered=self.covered, confident=self.confident,
                    tracking=self.tracking,
                    applies=bool(math.isfinite(bound) and self.applies(bound)),
                    coverage=self.coverage_fraction,
                    residual_rms_before=before, residual_rms_after=after,
                    correction_rms=size, accepted=self.accepted, refused=self.refused,
                    path_length=self.path_length,
                    speed_acts=float(np.mean(self.speed_weights() > 0.0)),
                    speed_weight=float(np.mean(self.speed_weights())),
                    speed_error_ratio=speed_ratio)

    # -- files -------------------------------------------------------------------------

    def save(self, filename):
        """Write the learned profile (JSON) to ``filename``."""
        p = self.params
        data = dict(format=FORMAT, basis=p.basis, size=p.size, ridge=p.ridge,
                    path_length=self.path_length, accepted=self.accepted,
                    counts=self.counts.tolist(), accel=self.accel.state(),
                    speed=self.speed.state(), speed_check=self.speed_check.tolist())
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
        self._gate_sq, self._gate_weight = self.accel.sq, self.accel.sq_weight
        self.tracking = True         # until a tick says otherwise
        self.accepted = int(data['accepted'])
        counts = np.asarray(data['counts'], dtype=float)
        if counts.shape != (p.size,) or not np.all(np.isfinite(counts)):
            raise ValueError(f'{filename}: its coverage does not match the basis')
        self.counts = counts
        check = np.asarray(data.get('speed_check', np.zeros((3, p.size))), dtype=float)
        if check.shape != (3, p.size) or not np.all(np.isfinite(check)):
            raise ValueError(f'{filename}: its speed check does not match the basis')
        self.speed_check = check     # (a profile of round 4: none, the held speed first)
        self._checks, self._weights = self._checks + 1, None


def make_learner(params, sample_period, lookahead):
    """Return the learner of ``params`` (MpcParams: its ``learning``), or None if off."""
    learning = getattr(params, 'learning', None)
    if learning is None or not learning.enabled:
        return None
    return ResidualLearner(learning, sample_period, lookahead)
