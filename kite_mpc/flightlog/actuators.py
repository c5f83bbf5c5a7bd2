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
Kites whose steering actuator is not the package plant's: test kites for ``identify``.

:class:`ActuatedPlant` is the dynamic plant (:mod:`kite_mpc.dynamic_plant`, untouched) with
its actuator (D9) replaced by an :class:`ActuatorModel`: the kite side samples the command
every ``tick`` s (a driver's timer, 0: continuously), applies it after ``dead_time`` and
moves the roll by one of

* ``lag``: ``psi_dot = clip((u - psi) / lag, +-rate_limit)`` (the package plant's form);
* ``servo``: a second-order servo ``psi_ddot = w^2 (u - psi) - 2 zeta w psi_dot`` with
  ``w = 1 / lag``, ``zeta = damping``, its rate ``psi_dot`` limited to ``rate_limit``;
* ``slew``: the command slew-limited to ``rate_limit``, then a first-order ``lag``;
* ``integrator``: a rate-limited integrator with a smooth limit,
  ``psi_dot = rate_limit tanh((u - psi) / (rate_limit lag))``.

What ``identify`` should find on such a kite: ``lag`` and ``slew`` are inside identify's
model class (a dead time, a first-order lag, a hard rate limit on the roll or on the
command): their own values, the dead time with the mean sample-and-hold delay ``tick /
2``. ``servo`` and ``integrator`` are not: for them two equivalents, neither of them the
one truth --

* :meth:`ActuatorModel.equivalent`: the first-order-plus-dead-time response closest to
  the small-signal step response (least squares, no rate limit), and the model's rate
  limit;
* :func:`flight_equivalent`: the model of identify's class (dead time, lag, hard limit on
  the roll) whose roll is closest (least squares) to the actuator's true roll on the
  flight's own commands: the best that class can do on that flight, what a fit of a
  noiseless log would find. A rate-limited servo in a large manoeuvre reads some of its
  second-order delay as dead time, a smooth limit a slightly longer lag.

The turn-rate gain has the same question on the dynamic plant, whose lift goes with the
apparent wind, not with the kite's speed: :func:`turn_gain_equivalent` is identify's turn-rate
model fitted to the true heading on the true roll (the actuator known, no noise), the gain
that model class has on that flight.
"""

from bisect import bisect_right
from dataclasses import dataclass, replace
import math

import numpy as np

from kite_mpc.dynamic_plant import DynamicPlant
from kite_mpc.flightlog.fit import actuator_response, delayed, FlightData, TurnRateFit

KINDS = ('lag', 'servo', 'slew', 'integrator')
#: [s] integration step of the actuator
STEP = 0.001


@dataclass(frozen=True)
class ActuatorModel:
    """A steering actuator: the kite side's sampling, dead time and roll dynamics."""

    kind: str = 'lag'
    dead_time: float = 0.05      # [s] after the kite side sampled the command
    lag: float = 0.25            # [s] lag (servo: 1 / natural frequency)
    rate_limit: float = 0.7      # [rad/s] largest rate of the actual roll
    damping: float = 0.8         # [-] servo only
    tick: float = 0.0            # [s] the kite side samples the command this often (0: always)
    tick_phase: float = 0.0      # [s] first sample after the start

    def __post_init__(self):
        """Check the kind (ValueError)."""
        if self.kind not in KINDS:
            raise ValueError(f'kind must be one of {KINDS}, got {self.kind!r}')

    def rate(self, u, psi, psi_dot, u_slew):
        """Return (psi_dot, psi_ddot, u_slew_dot) of the roll dynamics at one instant."""
        r, lag = self.rate_limit, self.lag
        if self.kind == 'lag':
            return min(r, max(-r, (u - psi) / lag)), 0.0, 0.0
        if self.kind == 'integrator':
            return r * math.tanh((u - psi) / (r * lag)), 0.0, 0.0
        if self.kind == 'slew':
            return (u_slew - psi) / lag, 0.0, min(r, max(-r, (u - u_slew) / STEP))
        w = 1.0 / lag
        return psi_dot, w * w * (u - psi) - 2.0 * self.damping * w * psi_dot, 0.0

    def response(self, u, step=STEP, linear=False, psi0=0.0):
        """Return the roll for the command samples ``u`` (every ``step`` s, no dead time)."""
        model = replace(self, rate_limit=math.inf) if linear else self
        state = Roll(model, psi0)
        out = np.empty(len(u))
        for k, uk in enumerate(u):
            out[k] = state.psi
            state.advance(float(uk), step)
        return out

    def equivalent(self):
        """Return (dead time [s], lag [s]) of the closest first-order-plus-dead-time response."""
        if self.kind in ('lag', 'slew'):     # slew: a lag after a rate-limited command
            return self.dead_time + 0.5 * self.tick, self.lag
        t = np.arange(0.0, 8.0 * self.lag + 0.5, STEP)
        y = self.response(np.full(t.size, 0.01), linear=True) / 0.01
        best = (math.inf, 0.0, self.lag)
        for td in np.arange(0.0, 2.0 * self.lag, 0.001):
            for lag in np.geomspace(0.3, 3.0, 91) * self.lag:
                fopdt = np.where(t > td, 1.0 - np.exp(-(t - td) / lag), 0.0)
                err = float(np.sum((fopdt - y) ** 2))
                if err < best[0]:
                    best = (err, td, lag)
        return self.dead_time + 0.5 * self.tick + best[1], best[2]


class Roll:
    """The state of one actuator model's roll."""

    def __init__(self, model, psi=0.0):
        """Start at rest at ``psi`` [rad]."""
        self.model, self.psi, self.psi_dot, self.u_slew = model, psi, 0.0, psi

    def advance(self, u, duration):
        """Move the roll for ``duration`` s under the command ``u`` (semi-implicit Euler)."""
        n = max(1, int(math.ceil(duration / STEP - 1e-9)))
        h = duration / n
        m = self.model
        for _ in range(n):
            rate, accel, slew = m.rate(u, self.psi, self.psi_dot, self.u_slew)
            if m.kind == 'servo':
                self.psi_dot = min(m.rate_limit, max(-m.rate_limit, self.psi_dot + h * accel))
                self.psi += h * self.psi_dot
            else:
                self.psi += h * rate
            self.u_slew += h * slew


class ActuatedPlant(DynamicPlant):
    """The dynamic plant with the roll of an ActuatorModel (its own actuator switched off)."""

    def __init__(self, params, kite, model: ActuatorModel):
        """Build the plant (``params``: PlantParams of the dynamic plant)."""
        self.model = model
        super().__init__(replace(params, actuator_dead_time=0.0), kite)

    def reset(self, *args, **kwargs):
        """Reset the plant and the actuator (at the initial roll, at rest)."""
        super().reset(*args, **kwargs)
        self._roll = Roll(self.model, float(self._x[4]))
        self._sent = [(-math.inf, float(self._x[4]))]   # (time sent [s], command)

    def _derivative(self, x, command, gust, ops):
        dx = super()._derivative(x, command, gust, ops)
        return dx[:4] + (0.0 * dx[4],)      # the roll moves in advance(), not here

    def _command_at_kite(self, t):
        m = self.model
        s = t - m.dead_time
        if m.tick > 0.0:
            s = m.tick_phase + math.floor((s - m.tick_phase) / m.tick + 1e-9) * m.tick
        return self._sent[max(0, bisect_right(self._sent, (s, math.inf)) - 1)][1]

    def advance(self, roll_command, duration):
        """Send ``roll_command`` [rad] now and integrate ``duration`` [s]."""
        u = float(roll_command)
        u = 0.0 if not math.isfinite(u) else min(self.kite.psi_max, max(-self.kite.psi_max, u))
        self._sent.append((self.time, u))
        if len(self._sent) > 4000:
            del self._sent[:2000]
        n = max(1, int(math.ceil(duration / 0.0025 - 1e-9)))
        h = duration / n
        for _ in range(n):
            self._roll.advance(self._command_at_kite(self.time), h)
            self._x = self._x[:4] + (self._roll.psi,)
            super().advance(self._roll.psi, h)


def flight_equivalent(cmd_t, cmd_u, t, roll):
    """
    Return (dead time [s], lag [s], rate limit [rad/s], RMS error [rad]) closest to ``roll``.

    ``cmd_t``, ``cmd_u``: the commands (receive times [s], roll [rad]) as identify reads
    them; ``t``, ``roll``: the actuator's true roll at those times (same clock). A grid
    over dead time (0-200 ms), lag (0.05-0.8 s) and rate limit on the roll (0.2-3 rad/s
    or none), then two zoom stages around the best, each model simulated by identify's
    own :func:`kite_mpc.flightlog.fit.actuator_response`. ``inf``: no limit fits better.
    """
    t, roll = np.asarray(t, dtype=float), np.asarray(roll, dtype=float)
    coarse = (np.arange(0.0, 0.2001, 0.005), np.geomspace(0.05, 0.8, 25),
              np.concatenate((np.geomspace(0.2, 3.0, 15), [math.inf])))
    best, error = (0.0, 0.25, math.inf), math.inf
    for stage, (shift, factor) in enumerate(((None, None), (0.002, 1.11), (0.001, 1.03))):
        if stage == 0:
            dead_times, lags, rates = coarse
        else:
            dead_times = best[0] + np.arange(-6, 7) * shift
            zoom = np.geomspace(1.0 / factor, factor, 9)
            lags = best[1] * zoom
            rates = best[2] * zoom if math.isfinite(best[2]) else np.array([math.inf])
        lag, rate = (a.ravel() for a in np.meshgrid(lags, rates, indexing='ij'))
        grid, psi = actuator_response(cmd_t, cmd_u, t[-1], lag, rate)
        for td in np.unique(np.clip(dead_times, 0.0, None)):
            err = np.mean((delayed(grid, psi, t, td) - roll) ** 2, axis=1)
            i = int(np.argmin(err))
            if err[i] < error:
                error, best = float(err[i]), (float(td), float(lag[i]), float(rate[i]))
    return best + (math.sqrt(error),)


def turn_gain_equivalent(t, beta, chi, v, roll, radius):
    """
    Return the turn-rate gain K [1/m] of identify's model fitted to a flight's true motion.

    ``t`` [s], ``beta`` [rad], ``chi`` [rad, unwrapped], ``v`` [m/s]: the true states;
    ``roll`` [rad]: the true roll at them; ``radius`` [m]: the tether. The least squares
    of :class:`kite_mpc.flightlog.fit.TurnRateFit` (eq. (1) with the sphere's and gravity's
    terms, K(v) = K + K' (v - v_median), full band as identify writes K) on the true roll
    instead of a fitted actuator's: what identify would find on a noiseless log with its
    actuator known.
    """
    t, beta, chi, v, roll = (np.asarray(a, dtype=float) for a in (t, beta, chi, v, roll))
    data = FlightData(t=t, phi=np.zeros_like(t), beta=beta, chi=chi, v=v,
                      v_east=v * np.sin(chi), v_north=v * np.cos(chi), cmd_t=t, cmd_u=roll,
                      radius=float(radius))
    coef, _, _ = TurnRateFit(data).solve(roll)
    return float(coef[0])
