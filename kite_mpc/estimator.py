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
State estimate of the kite on the sphere: an extended Kalman filter (issue 15 item 3).

State ``x = (phi, beta, chi, v, psi)``: azimuth, elevation [rad], heading chi [rad] (from
local north towards east, as :mod:`kite_mpc.plant`), speed v [m/s] and actual roll psi
[rad].  Prediction: the plant's kinematics on the sphere (``plant.kinematics``, the same
equations the simulator integrates) with the roll command held over the tick, the roll
following it with the first-order lag ``roll_time_constant`` (0: psi = command), the
speed and the heading's unmodelled turning as random walks.  Measurement: position
(phi, beta) and velocity (east, north), white noise of the given standard deviations,
the model :mod:`kite_mpc.plant` simulates.  The Jacobians are forward differences of
the discrete prediction and of the measurement function.

The estimate is returned as a :class:`kite_mpc.plant.KiteMeasurement`, so the guidance
law (and through it the MPC) takes it in place of the raw measurement: both laws see
the same estimate, comparisons stay fair.  :class:`EstimatorStream` runs the filter on
stamped measurements and the roll commands as they were sent (what the guidance node
does): restarts after a gap or a divergence, counts what happened.  Pure numpy, no ROS.
"""

from collections import Counter, deque
from dataclasses import dataclass
import math

import numpy as np

from kite_mpc.plant import kinematics, KiteMeasurement

_NX = 6
_PHI, _BETA, _CHI, _V, _PSI, _BIAS = range(_NX)


@dataclass(frozen=True)
class EstimatorParams:
    """Noise model and options of the estimator (units per field)."""

    enabled: bool = False              # [-] estimate the state before guidance and MPC
    position_noise: float = 0.3        # [m] std of the position measurement per axis
    velocity_noise: float = 0.3        # [m/s] std of the velocity measurement per axis
    heading_noise: float = 0.02        # [rad/sqrt(s)] random walk of the heading (unmodelled)
    speed_noise: float = 3.0           # [m/s/sqrt(s)] random walk of the speed (wind, gusts)
    roll_noise: float = 0.01           # [rad/sqrt(s)] random walk of the actual roll
    roll_time_constant: float = 0.25   # [s] first-order roll lag of the kite (0: none)
    substeps: int = 2                  # [-] RK4 steps per prediction
    gravity: float = 0.0               # [m/s^2] g of gravity's turn rate in the model (0: none)
    dead_time: float = 0.0             # [s] a command acts this long after it is sent
    bias_noise: float = 0.0            # [m/s^2/sqrt(s)] random walk of the lateral
    #                                    acceleration bias (0: no bias state, it stays 0)
    bias_initial_std: float = 2.0      # [m/s^2] its standard deviation at the start

    def __post_init__(self):
        if not (self.position_noise > 0.0 and self.velocity_noise > 0.0):
            raise ValueError('position_noise and velocity_noise must be > 0')
        if min(self.heading_noise, self.speed_noise, self.roll_noise,
               self.roll_time_constant, self.gravity, self.dead_time, self.bias_noise,
               self.bias_initial_std) < 0.0:
            raise ValueError('process noises, roll_time_constant, gravity, dead_time and '
                             'the bias std must be >= 0')
        if self.substeps < 1:
            raise ValueError('substeps must be >= 1')


def _wrap(a):
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def lateral_disturbance(beta, chi, bias, gravity):
    """
    Return the lateral acceleration [m/s^2] (> 0 turns right) no roll commands.

    ``gravity`` g [m/s^2] across the velocity in the tangent plane: ``g cos(beta)
    sin(chi)`` (down is -cos(beta) north; the right of a heading chi is
    (cos chi, -sin chi) in (east, north)), plus the bias [m/s^2].  The same term as the
    MPC's a_dist (:mod:`kite_mpc.prediction_model`).
    """
    return bias + gravity * math.cos(beta) * math.sin(chi)


def predict_state(x, command, duration, kite, radius, roll_time_constant, substeps,
                  gravity=0.0):
    """
    Return the state ``x`` = (phi, beta, chi, v, psi[, bias]) ``duration`` [s] later (RK4).

    The plant's kinematics on the sphere (``plant.kinematics``) with the roll command
    [rad] held and the speed constant; the roll follows the command with the first-order
    lag ``roll_time_constant`` [s] (0: at once), clipped to +-psi_max; the heading turns
    also with :func:`lateral_disturbance` (``gravity`` [m/s^2] and the bias, held).  The
    model of the filter's prediction and of the delay compensation (:mod:`kite_mpc.delay`).
    """
    tau = roll_time_constant
    n = len(x)

    def f(x):
        v = max(x[_V], 0.1)
        psi = x[_PSI] if tau > 0.0 else command
        dphi, dbeta, dchi = kinematics(x[_BETA], x[_CHI], psi, v, radius, kite.lift_force(v),
                                       kite.mass)
        bias = x[_BIAS] if n > _BIAS else 0.0
        if gravity > 0.0 or bias != 0.0:
            dchi = dchi + lateral_disturbance(x[_BETA], x[_CHI], bias, gravity) / v
        out = np.zeros(n)
        out[:_BIAS] = (dphi, dbeta, dchi, 0.0, (command - x[_PSI]) / tau if tau > 0.0
                       else 0.0)
        return out

    h = duration / substeps
    for _ in range(substeps):
        k1 = f(x)
        k2 = f(x + 0.5 * h * k1)
        k3 = f(x + 0.5 * h * k2)
        k4 = f(x + h * k3)
        x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    if tau <= 0.0:
        x[_PSI] = command
    x[_PSI] = min(kite.psi_max, max(-kite.psi_max, x[_PSI]))
    return x


class KiteEstimator:
    """EKF over (phi, beta, chi, v, psi) for one kite on a sphere of radius ``tether_length``."""

    def __init__(self, params: EstimatorParams, kite, tether_length: float):
        """Bind the filter to a kite (KiteParams) on a tether of ``tether_length`` [m]."""
        self.params = params
        self.kite = kite
        self.radius = float(tether_length)
        self.reset()

    def reset(self):
        """Forget the estimate: the next update starts from that measurement."""
        self.x = None
        self.P = None
        self.time = 0.0
        self.nis = math.nan       # [-] normalised innovation squared of the last update
        self.innovation = None    # its innovation (phi, beta [rad], v_east, v_north [m/s])
        #: the commands as they act (sent + dead_time), for the prediction
        self._sent = CommandHistory(keep=self.params.dead_time + 1.0)

    # ------------------------------------------------------------------ model
    def _step(self, x, command, duration):
        """Return the RK4 prediction of ``x`` over ``duration`` [s]."""
        return predict_state(x, command, duration, self.kite, self.radius,
                             self.params.roll_time_constant, self.params.substeps,
                             self.params.gravity)

    @property
    def accel_bias(self):
        """Return the estimated lateral acceleration bias [m/s^2] (> 0 turns right; 0 first)."""
        return 0.0 if self.x is None else float(self.x[_BIAS])

    def _h(self, x):
        """Return the measurement (phi, beta, v_east, v_north) of the state ``x``."""
        return np.array([x[_PHI], x[_BETA], x[_V] * math.sin(x[_CHI]),
                         x[_V] * math.cos(x[_CHI])])

    def _measurement_cov(self, beta):
        p, r = self.params, self.radius
        sp, sv = p.position_noise, p.velocity_noise
        return np.diag([(sp / (r * math.cos(beta))) ** 2, (sp / r) ** 2, sv * sv, sv * sv])

    # --------------------------------------------------------------- filter
    def predict(self, command, duration):
        """
        Propagate the estimate over ``duration`` [s] with the roll command [rad] sent now.

        With ``dead_time`` the command acts that long later: the commands sent before
        fly the kite meanwhile (a buffer of them, as the actuator's).
        """
        if self.x is None or not duration > 0.0:
            return
        command = float(command) if math.isfinite(command) else 0.0
        command = min(self.kite.psi_max, max(-self.kite.psi_max, command))
        dead = self.params.dead_time
        if dead > 0.0:
            t = self.time
            self._sent.add(t + dead, command)
            for roll, part in self._sent.segments(t, t + duration):
                self._predict(roll, part)
            return
        self._predict(command, duration)

    def _predict(self, command, duration):
        """Propagate over ``duration`` [s] with the roll command [rad] acting (held)."""
        x0 = self.x
        x1 = self._step(x0.copy(), command, duration)
        F = np.empty((_NX, _NX))
        for j in range(_NX):
            e = 1e-6 * max(1.0, abs(x0[j]))
            xp = x0.copy()
            xp[j] += e
            F[:, j] = (self._step(xp, command, duration) - x1) / e
        p = self.params
        q = np.array([1e-6 / self.radius, 1e-6 / self.radius, p.heading_noise,
                      p.speed_noise, p.roll_noise, p.bias_noise]) ** 2 * duration
        self.P = F @ self.P @ F.T + np.diag(q)
        x1[_PHI], x1[_CHI] = _wrap(x1[_PHI]), _wrap(x1[_CHI])
        self.x = x1
        self.time += duration

    def update(self, meas):
        """Fuse a KiteMeasurement (phi, beta, phi_dot, beta_dot); return the estimate."""
        r = self.radius
        ve = r * math.cos(meas.beta) * meas.phi_dot
        vn = r * meas.beta_dot
        z = np.array([meas.phi, meas.beta, ve, vn])
        self.nis = math.nan
        if not np.all(np.isfinite(z)):
            return self.estimate(meas)
        if self.x is None:
            p = self.params
            v = max(math.hypot(ve, vn), 0.1)
            self.x = np.array([meas.phi, meas.beta, math.atan2(ve, vn), v, 0.0, 0.0])
            R = self._measurement_cov(meas.beta)
            bias_var = p.bias_initial_std ** 2 if p.bias_noise > 0.0 else 0.0
            self.P = np.diag([R[0, 0], R[1, 1], (p.velocity_noise / v) ** 2,
                              p.velocity_noise ** 2, self.kite.psi_max ** 2, bias_var])
            self.time = float(meas.time)
            return self.estimate(meas)
        x = self.x
        hx = self._h(x)
        H = np.zeros((4, _NX))
        H[0, _PHI] = H[1, _BETA] = 1.0
        H[2, _CHI], H[2, _V] = x[_V] * math.cos(x[_CHI]), math.sin(x[_CHI])
        H[3, _CHI], H[3, _V] = -x[_V] * math.sin(x[_CHI]), math.cos(x[_CHI])
        y = z - hx
        y[0] = _wrap(y[0])
        self.innovation = y
        S = H @ self.P @ H.T + self._measurement_cov(x[_BETA])
        K = np.linalg.solve(S, H @ self.P).T            # P H^T S^-1 (S, P symmetric)
        self.nis = float(y @ np.linalg.solve(S, y))     # chi-square, 4 dof, if consistent
        x = x + K @ y
        joseph = np.eye(_NX) - K @ H
        self.P = joseph @ self.P @ joseph.T + K @ self._measurement_cov(x[_BETA]) @ K.T
        x[_PHI], x[_CHI] = _wrap(x[_PHI]), _wrap(x[_CHI])
        x[_V] = max(x[_V], 0.1)
        self.x = x
        return self.estimate(meas)

    def estimate(self, meas=None):
        """Return the estimate as a KiteMeasurement (``meas`` itself before the first update)."""
        if self.x is None:
            return meas
        phi, beta, chi, v, psi = (float(a) for a in self.x[:_BIAS])
        r = self.radius
        return KiteMeasurement(
            phi=phi, beta=beta, phi_dot=v * math.sin(chi) / (r * math.cos(beta)),
            beta_dot=v * math.cos(chi) / r, speed=v, heading=chi, roll=psi,
            time=getattr(meas, 'time', self.time), at_edge=getattr(meas, 'at_edge', False))

    def std(self):
        """Return the standard deviations of (phi, beta, chi, v, psi) (NaN before the first)."""
        if self.P is None:
            return np.full(_BIAS, math.nan)
        return np.sqrt(np.diag(self.P)[:_BIAS])

    @property
    def bias_std(self):
        """Return the standard deviation of the bias [m/s^2] (NaN before the first update)."""
        return math.nan if self.P is None else float(math.sqrt(self.P[_BIAS, _BIAS]))


#: [-] an update whose normalised innovation squared exceeds this (100 sigma) does not
#: describe the kite the filter tracks (a jump of the source, a diverged filter): the
#: filter restarts from that measurement.
DIVERGED_NIS = 1e4


class CommandHistory:
    """The roll commands [rad] with the time [s] each took effect, for the prediction."""

    def __init__(self, keep: float = 5.0):
        self.keep = keep          # [s] older commands are dropped (one before stays)
        self._items = deque()     # (time, roll), time not decreasing

    def add(self, time: float, roll: float) -> None:
        """Record that ``roll`` [rad] is in effect from ``time`` [s] on."""
        if self._items and time < self._items[-1][0]:
            time = self._items[-1][0]         # a clock that went back: keep the order
        self._items.append((float(time), float(roll)))
        while len(self._items) > 1 and self._items[1][0] < time - self.keep:
            self._items.popleft()

    def clear(self) -> None:
        """Forget every command (the kite holds 0 until the next one)."""
        self._items.clear()

    def held(self, time: float) -> float:
        """Return the command in effect at ``time`` [s] (0 before the first one)."""
        roll = 0.0
        for t, r in self._items:
            if t > time:
                break
            roll = r
        return roll

    def segments(self, t0: float, t1: float):
        """Return [(roll, duration)] covering (t0, t1] as the commands took effect."""
        out, start, roll = [], t0, self.held(t0)
        for t, r in self._items:
            if t <= t0:
                continue
            if t >= t1:
                break
            out.append((roll, t - start))
            start, roll = t, r
        out.append((roll, t1 - start))
        return [(r, d) for r, d in out if d > 0.0]


class EstimatorStream:
    """
    :class:`KiteEstimator` on stamped measurements and the roll commands sent.

    :meth:`step` predicts from the previous measurement's time to this one's with the
    commands as they took effect (:class:`CommandHistory`), then fuses it.  A gap longer
    than ``reset_gap`` [s] or an innovation beyond :data:`DIVERGED_NIS` restarts the filter
    from the measurement; an older stamp than the last is not fused.  ``counts`` holds
    how often each event happened.
    """

    START, GAP, DIVERGED, OUT_OF_ORDER = 'start', 'reset_gap', 'reset_diverged', 'out_of_order'

    def __init__(self, params: EstimatorParams, kite, tether_length: float, reset_gap: float):
        """Bind a new filter to a kite on a tether; ``reset_gap`` [s] as guidance.reset_gap."""
        self.filter = KiteEstimator(params, kite, tether_length)
        self.commands = CommandHistory()
        self.reset_gap = float(reset_gap)
        self.last_time = None     # [s] time of the last fused measurement
        self.counts = Counter()   # event -> count; 'update' counts every fused measurement

    def carry_over(self, previous: 'EstimatorStream') -> None:
        """Continue from ``previous``'s estimate and commands (a run-time parameter change)."""
        if previous.filter.x is not None and previous.filter.radius == self.filter.radius:
            self.filter.x, self.filter.P = previous.filter.x.copy(), previous.filter.P.copy()
            self.filter.time = previous.filter.time
            self.last_time = previous.last_time
        self.commands = previous.commands
        self.counts = previous.counts

    def command(self, time: float, roll: float) -> None:
        """Record the roll command [rad] sent (taking effect) at ``time`` [s]."""
        self.commands.add(time, roll)

    def step(self, time: float, meas):
        """Return (estimate as KiteMeasurement or None, event or None) for ``meas`` at ``time``."""
        f = self.filter
        event = None
        if self.last_time is None or f.x is None:
            event = self.START
        elif time < self.last_time:
            self.counts[self.OUT_OF_ORDER] += 1
            return None, self.OUT_OF_ORDER
        elif time - self.last_time > self.reset_gap:
            event = self.GAP
        else:
            for roll, duration in self.commands.segments(self.last_time, time):
                f.predict(roll, duration)
        if event is not None:
            f.reset()
        estimate = f.update(meas)
        if event is None and (f.nis > DIVERGED_NIS or not np.all(np.isfinite(f.x))
                              or not np.all(np.isfinite(f.P))):
            event = self.DIVERGED
            f.reset()
            estimate = f.update(meas)
        if f.x is None:           # a non-finite first measurement: nothing to start from
            return meas, event
        self.last_time = float(time)
        self.counts['update'] += 1
        if event is not None:
            self.counts[event] += 1
        return estimate, event
