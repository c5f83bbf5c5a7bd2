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
