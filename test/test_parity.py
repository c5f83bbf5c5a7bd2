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
Parity (issue 39 item 6): one short case through the nodes and headless (benchmarks/parity.py).

K_GL on the realistic plant with config/realistic_kite.yaml (the EKF, L0 12 m), seed 1,
25 s from the first command: the ``controller`` over real DDS, judged by ``report`` on the
true d, against ``scenarios.simulate`` of the same files, scenario and seed, flown with
the node flight's timing (its median state-to-command latency as the command delay: the
plant node acts on a command from its arrival).

The tolerance is the spread of the loop itself, measured in the same run: the sample
standard deviation of the headless figure over seeds 1..5 (one realization of the
gusts and noise against another). A node flight of seed 1 has the same gusts but its own
noise draws (one per published state) and its own scheduling: it is one more
realization, so it lies within 3 sd of the headless flight of its seed. Broken variant
it catches (run, docs/parity.md): the headless loop without the case's file (0.29-0.32 m
against the node flights' 0.20-0.22 m, sd 0.011 m); by the numbers, the node flight
judged over the controller's run_duration (start-up included: 10 s of flight, 0.11 m).
"""

import math

import pytest

DURATION = 25.0         # [s] from the first command
SEEDS = (1, 2, 3, 4, 5)  # headless: the spread
SEED = 1
CASE = ('realistic', 'guidance')


@pytest.mark.integration
def test_kgl_through_the_nodes_flies_as_headless_within_the_spread_of_seeds(tmp_path):
    import parity as pa
    plant, mode = CASE
    from kite_mpc.evaluation import run_bag
    nodes, bag_path = pa.node_flight(plant, mode, SEED, DURATION, tmp_path, 'parity')
    assert nodes['judged_d'] == 'true'
    assert nodes['duration'] >= DURATION - 1.0, nodes      # the whole window was flown
    # the same timing: the flight's median state-to-command latency as the command
    # delay; the plant node acts on a command at its arrival (no driver tick)
    delay, tick = run_bag.bag_timing(str(bag_path))
    assert 0.0 < delay < 0.2 and tick == 0.0
    setup = pa.headless_setup(plant, command_delay=delay)
    headless = {s: pa.headless_flight(setup, plant, mode, s, DURATION) for s in SEEDS}
    for key in ('steady_rms_d', 'steady_roll_rate'):
        _, sd = pa.spread([h[key] for h in headless.values()])
        assert math.isfinite(nodes[key]) and sd > 0.0, (key, nodes)   # captured, steady
        assert abs(nodes[key] - headless[SEED][key]) <= 3.0 * sd, \
            (key, f'command delay {delay:.4f} s', nodes, headless)
