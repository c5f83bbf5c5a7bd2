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

"""identify on a kite that is not the package plant: the rate limit, the law's check."""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc.evaluation.scenarios import default_config_file
from kite_mpc.flightlog import identify as idf
from kite_mpc.flightlog import profile
from kite_mpc.flightlog.actuators import ActuatorModel
from kite_mpc.flightlog.excitation import Excitation, ExcitationParams
from kite_mpc.flightlog.log import read_flight
from kite_mpc.flightlog.simflight import simulate_flight
from kite_mpc.nodes import parameters as params


@pytest.fixture(scope='module')
def values():
    return params.load_layered(default_config_file())


def test_rate_manoeuvre_alternates_and_a_servo_kite_gives_its_rate_limit(values, tmp_path):
    e = Excitation(ExcitationParams(kind='rate', amplitude=math.radians(10.0), seed=2))
    levels = [e.offset(t) for t in np.arange(0.0, 20.0, 0.05)]
    steps = np.diff(levels)
    assert np.all(np.isclose(np.abs(steps[steps != 0.0]), math.radians(20.0)))
    # a second-order servo with a rate limit, sampled by a 40 Hz driver (not the plant's
    # first-order lag): 30 s of K_GL, then 30 s of the rate manoeuvre
    servo = ActuatorModel('servo', dead_time=0.03, lag=0.1, damping=0.8, rate_limit=0.8,
                          tick=0.025)
    path = tmp_path / 'servo.mcap'
    plant = replace(params.plant_params(values), fidelity='dynamic')
    simulate_flight(path, values, plant, duration=60.0, seed=0, actuator=servo,
                    excitation=ExcitationParams(start=30.0, duration=30.0, seed=0,
                                                kind='rate', amplitude=math.radians(10.0)))
    found = idf.identify(read_flight(path), values, sweep=False)
    dead_time, lag = servo.equivalent()       # its first-order-plus-dead-time equivalent
    assert abs(found.dead_time - dead_time) <= 0.020
    assert found.roll_lag == pytest.approx(lag, rel=0.25)
    assert found.rate_limit == pytest.approx(servo.rate_limit, rel=0.30)
    lo, hi = found.rate_limit_interval
    assert lo <= found.rate_limit <= hi < math.inf and found.saturation > 0.005
    text = profile.parameter_file(found, values, str(path))
    assert 'roll_rate_max: ' + repr(round(found.rate_limit, 3)) in text
    assert 'rate_limit: True' in text and 'not identifiable' not in text


def _found(turn_gain=0.3):
    return idf.Identified(
        dead_time=0.05, dead_time_interval=(0.04, 0.06), roll_lag=0.25,
        roll_lag_interval=(0.2, 0.3), rate_limit=0.7, rate_limit_interval=(0.6, 0.8),
        saturation=0.02, rate_on_command=False, turn_gain=turn_gain, turn_gain_se=0.01,
        gravity=9.0, gravity_se=0.2, bias=0.0, r2=0.95, position_noise=0.3,
        velocity_noise=0.3, noise_samples=6000, duration=80.0, commands=1600,
        excitation=0.2)


@pytest.mark.parametrize('fitted_better', [False, True])
def test_the_laws_lift_coefficient_and_l0_are_written_only_where_no_worse(
        values, monkeypatch, fitted_better):
    flown_lift = values['kite.lift_coefficient']

    def fly(values_, found, grid, law_lift=None, **_):
        # a made-up fitted model: the flown lift coefficient is best unless fitted_better;
        # L0 8 m does not capture, 10 m is best but at that edge (no margin), then 12 m
        penalty = 0.5 if (law_lift is None) != fitted_better else 0.0
        d = {8.0: math.inf, 10.0: 0.8, 12.0: 1.0, 15.0: 1.2, 20.0: 1.3}
        return [(L0, d[L0] + penalty) for L0 in grid]
    monkeypatch.setattr(profile, 'fly_law', fly)
    found = _found()
    found.law = profile.law_check(values, found, (8.0, 10.0, 12.0, 15.0))
    text = profile.parameter_file(found, values, 'x.mcap')
    assert found.law.lookahead == 12.0 and 'lookahead: 12.0' in text
    assert found.law.flown == pytest.approx(1.3 + (0.5 if fitted_better else 0.0))
    if fitted_better:
        assert found.law.lift == pytest.approx(found.law.fitted_lift)
        assert f'lift_coefficient: {round(found.law.fitted_lift, 4)!r}' in text
    else:
        assert math.isnan(found.law.lift)
        assert f'# lift_coefficient: kept {flown_lift:g}' in text
    # the MPC's model takes the fitted gain whatever the law's check says
    mpc_part = text.split('\n    mpc:\n')[1]
    assert f'lift_coefficient: {round(found.law.fitted_lift, 4)!r}' in mpc_part
