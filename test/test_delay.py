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

"""Delay compensation (kite_mpc.delay): the prediction against the plant it predicts."""

from dataclasses import replace
import math

from kite_mpc.delay import predict_measurement
from kite_mpc.local_model import KiteParams
from kite_mpc.plant import KitePlant, PlantParams
import numpy as np
import pytest

KITE = KiteParams()
R = 200.0


def _distance(a, b):
    """Return the distance [m] between two measurements' positions on the sphere."""
    def xyz(m):
        return np.array([math.cos(m.beta) * math.cos(m.phi), math.cos(m.beta) * math.sin(m.phi),
                         math.sin(m.beta)]) * R
    return float(np.linalg.norm(xyz(a) - xyz(b)))


@pytest.mark.parametrize('command', [0.0, 0.2, -KITE.psi_max])
def test_prediction_is_where_the_paper_plant_flies_with_the_command_held(command):
    plant = KitePlant(replace(PlantParams(), tether_length=R, fidelity='paper'), KITE)
    plant.reset(phi=0.1, beta=0.5, heading=1.0)
    now = plant.measure()
    for delay in (0.01, 0.03, 0.05):
        plant.reset(phi=0.1, beta=0.5, heading=1.0)
        plant.advance(command, delay)
        truth = plant.measure()
        ahead = predict_measurement(now, command, delay, KITE, R)
        held = _distance(now, truth)                 # what an uncompensated law sees
        assert held > 0.2                            # [m] the kite moved (25 m/s)
        assert _distance(ahead, truth) < 1e-3 * held
        assert ahead.heading == pytest.approx(truth.heading, abs=1e-6)
        assert ahead.time == pytest.approx(now.time + delay)


def test_roll_lag_starts_from_the_actual_roll():
    plant = KitePlant(replace(PlantParams(), tether_length=R, fidelity='paper'), KITE)
    plant.reset(phi=0.0, beta=0.6, heading=0.5)
    now = plant.measure()
    # the roll is still 0 and follows a full-roll command with tau = 0.25 s: the turn is
    # smaller than with the roll there at once
    lagged = predict_measurement(now, KITE.psi_max, 0.05, KITE, R, roll=0.0,
                                 roll_time_constant=0.25)
    at_once = predict_measurement(now, KITE.psi_max, 0.05, KITE, R)
    turn_lag, turn = lagged.heading - now.heading, at_once.heading - now.heading
    assert 0.0 < turn_lag < 0.5 * turn
    assert lagged.roll == pytest.approx(KITE.psi_max * (1.0 - math.exp(-0.05 / 0.25)),
                                        rel=1e-3)


@pytest.mark.parametrize('delay, command', [(0.0, 0.1), (-0.01, 0.1), (0.02, math.nan),
                                            (0.02, math.inf)])
def test_no_delay_or_a_bad_input_gives_the_measurement_itself(delay, command):
    plant = KitePlant(replace(PlantParams(), tether_length=R, fidelity='paper'), KITE)
    now = plant.measure()
    assert predict_measurement(now, command, delay, KITE, R) is now
    broken = replace(now, phi_dot=math.nan)
    assert predict_measurement(broken, 0.1, 0.02, KITE, R) is broken
