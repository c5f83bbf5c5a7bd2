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

"""The loop timing a profile was identified on, flown by the evaluation (issue 32 item 5)."""

from dataclasses import replace

import numpy as np
import pytest

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.run_bag import bag_timing, trajectory_bag


def test_commands_act_at_the_kites_driver_ticks_held_in_between():
    assert sc.driver_time(0.03, 0.0) == 0.03
    assert sc.driver_time(0.03, 0.025) == pytest.approx(0.05)
    assert sc.driver_time(0.05, 0.025) == pytest.approx(0.05)     # on a tick: at once
    assert sc.driver_time(0.03, 0.025, phase=0.01) == pytest.approx(0.035)
    held, steps = sc._Held(), []
    held.send(0.02, 1.0)
    held.send(0.07, 2.0)
    held.advance(lambda roll, dt: steps.append((roll, round(dt, 9))), 0.05)
    held.advance(lambda roll, dt: steps.append((roll, round(dt, 9))), 0.05)
    assert steps == [(0.0, 0.02), (1.0, 0.03), (1.0, 0.02), (2.0, 0.03)]


def test_evaluate_flies_the_bags_loop_timing(tmp_path):
    setup = sc.load_setup()
    scenario = replace(sc.scenarios_by_name(['eight_realistic'])[0], duration=6.0)
    runs = {}
    for name, timing in (('none', {}), ('delay', dict(command_delay=0.06)),
                         ('driver', dict(command_delay=0.06, driver_tick=0.025,
                                         driver_phase=0.0))):
        tr = sc.simulate(replace(setup, **timing), scenario, ctl.make_controller(
            'guidance', setup.kite, setup.lookahead, setup.sample_period, setup.budget))
        runs[name] = tr
    # the delay and the driver's tick change what the kite flies, not the time axis
    assert len(runs['none']) == len(runs['delay']) == len(runs['driver'])
    assert not np.allclose(runs['none'].roll, runs['delay'].roll)
    assert not np.allclose(runs['delay'].roll, runs['driver'].roll)
    trajectory_bag(runs['delay'], tmp_path / 'run.mcap', command_delay=0.06)
    delay, tick = bag_timing(tmp_path / 'run.mcap')
    assert delay == pytest.approx(0.06, abs=1e-6)
    assert tick == pytest.approx(setup.sample_period)
