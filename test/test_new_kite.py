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
The whole new-kite path through the nodes on a kite no shipped YAML knows (issue 37 item 5).

docs/new-kite.md's flights on ``benchmarks/kites/stranger.yaml``, as installed processes
on real DDS (``benchmarks/new_kite.py``, short): the ``excite`` flight, ``identify``, a
learning flight with the profile, then ``auto`` with the profile and the learned file:
each step's file is what the next one loads. Short flights and ``mpc.jit`` off (no
compile), so this checks the path, not the tracking: the final flight against the shipped
YAML's (issue 37's target) is ``python benchmarks/new_kite.py`` (docs/new-kite.md).
"""

import math
import re

import pytest

import new_kite

#: [s] the excite flight (identify needs >= 30 s of log) and each controller flight
EXCITE, FLIGHT = 42.0, 10.0


@pytest.mark.integration
def test_a_stranger_kite_is_excited_identified_learned_and_flown_with_both(tmp_path):
    r = new_kite.workflow(tmp_path, seed=7, excite=EXCITE, flight=FLIGHT,
                          namespace='/it_new_kite', l0_sweep=(16.0,), shipped=False,
                          jit=False)
    text = r['profile']
    # identify wrote the actuator it found (not the data sheet's): dead time and lag
    found = {name: float(value) for name, value in re.findall(
        r'^\s+(dead_time|roll_lag):\s+([0-9.]+)', text, re.M)}
    assert set(found) == {'dead_time', 'roll_lag'}, text
    assert found['roll_lag'] > 0.0 and found['dead_time'] != 0.06, text
    # the learning flight flew the profile and saved what it learned; the final flight
    # flew the profile too and loaded that file
    assert 'learned profile loaded' in r['learned'], r['learned']
    assert r['files']['learned'].stat().st_size > 0
    for label in ('learning', 'final'):
        assert math.isfinite(r[label].mpc_share), (label, r[label])
