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

"""The flight equivalent of an actuator: the truth identify is judged against (issue 37)."""

import math

import numpy as np

from kite_mpc.flightlog.actuators import ActuatorModel, flight_equivalent, STEP
from kite_mpc.flightlog.actuators import turn_gain_equivalent
from kite_mpc.flightlog.fit import actuator_response

DEAD_TIME = 0.06     # [s]


def _flight(model, seconds=30.0, seed=3):
    """Return (cmd_t, cmd_u, t, roll): 20 Hz commands of random steps and the true roll."""
    rng = np.random.default_rng(seed)
    cmd_t = np.arange(0.0, seconds, 0.05)
    cmd_u = np.repeat(rng.uniform(-0.35, 0.35, cmd_t.size // 10 + 1), 10)[:cmd_t.size]
    grid = np.arange(0.0, seconds, STEP)
    held = cmd_u[np.maximum(np.searchsorted(cmd_t, grid - DEAD_TIME, side='right') - 1, 0)]
    roll = model.response(held, psi0=cmd_u[0])     # at rest at the first command
    t = np.arange(0.0, seconds - 0.1, 0.025)          # a 40 Hz state stream
    return cmd_t, cmd_u, t, np.interp(t, grid, roll)


def _error(cmd_t, cmd_u, t, roll, dead_time, lag, rate):
    grid, psi = actuator_response(cmd_t, cmd_u, t[-1], [lag], [rate])
    return math.sqrt(np.mean((np.interp(t - dead_time, grid, psi[0]) - roll) ** 2))


def test_an_actuator_inside_the_model_class_gives_its_own_values():
    lag = ActuatorModel('lag', dead_time=0.0, lag=0.3, rate_limit=0.5)
    td, found_lag, rate, error = flight_equivalent(*_flight(lag))
    assert abs(td - DEAD_TIME) <= 0.003
    assert abs(found_lag / 0.3 - 1.0) <= 0.04 and abs(rate / 0.5 - 1.0) <= 0.04
    assert error < math.radians(0.1)


def test_a_servo_flight_equivalent_predicts_its_roll_better_than_its_step_equivalent():
    servo = ActuatorModel('servo', dead_time=0.0, lag=0.1, damping=0.8, rate_limit=0.8)
    flight = _flight(servo)
    td, lag, rate, error = flight_equivalent(*flight)
    step_td, step_lag = servo.equivalent()
    step_error = _error(*flight, DEAD_TIME + step_td, step_lag, servo.rate_limit)
    assert error < 0.8 * step_error
    assert error == _error(*flight, td, lag, rate) or \
        abs(error - _error(*flight, td, lag, rate)) < 0.05 * error


def test_the_turn_gain_equivalent_is_the_gain_of_a_kite_that_turns_by_eq_1():
    # a kite whose heading follows eq. (1) with the sphere's and gravity's terms exactly,
    # its gain falling with speed: the equivalent is K at the median speed
    radius, k, k_slope, g, bias = 200.0, 0.3, -0.004, 6.0, 0.01
    t = np.arange(0.0, 60.0, 0.025)
    rng = np.random.default_rng(5)
    roll = np.interp(t, np.arange(0.0, 61.0, 0.5), rng.uniform(-0.3, 0.3, 122))
    v = 25.0 + 6.0 * np.sin(2 * np.pi * t / 13.0)
    beta = 0.5 + 0.2 * np.sin(2 * np.pi * t / 17.0)
    chi = np.empty_like(t)
    chi[0] = 0.3
    for i in range(t.size - 1):      # explicit Euler on the 40 Hz grid, 10 sub-steps
        x, h = chi[i], (t[i + 1] - t[i]) / 10.0
        for _ in range(10):
            gain = k + k_slope * (v[i] - np.median(v))
            x += h * (gain * v[i] * np.sin(roll[i]) + v[i] / radius * np.tan(beta[i])
                      * np.sin(x) + g * np.cos(beta[i]) * np.sin(x) / v[i] + bias)
        chi[i + 1] = x
    found = turn_gain_equivalent(t, beta, chi, v, roll, radius)
    assert abs(found / k - 1.0) < 0.02, found
    # another gain gives another value: the fit reads the roll's term, not a constant
    assert abs(turn_gain_equivalent(t, beta, chi, v, 0.5 * roll, radius) / (2 * k) - 1) < 0.05
