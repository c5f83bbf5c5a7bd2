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

"""The stale policy of the mpc node as a pure function: hold K_GL, then loiter or level."""

import math

import pytest

from kite_mpc.nodes.stale_policy import (is_stale, LAW_HOLD, LAW_LEVEL, LAW_LOITER,
                                         stale_command)

TIMEOUT, HOLD, LOITER = 0.25, 0.5, math.radians(7.5)


@pytest.mark.parametrize('age, stale', [(0.0, False), (0.25, False), (0.2500001, True),
                                        (math.nan, True), (math.inf, True)])
def test_stale_is_older_than_the_timeout_or_not_a_number(age, stale):
    assert is_stale(age, TIMEOUT) is stale


@pytest.mark.parametrize('k_gl', [0.2, -0.05])
def test_the_last_k_gl_is_held_then_the_kite_loiters_in_its_turn(k_gl):
    assert stale_command(k_gl, 0.3, TIMEOUT, HOLD, LOITER) == (k_gl, LAW_HOLD)
    assert stale_command(k_gl, TIMEOUT + HOLD, TIMEOUT, HOLD, LOITER) == (k_gl, LAW_HOLD)
    roll, law = stale_command(k_gl, TIMEOUT + HOLD + 1e-6, TIMEOUT, HOLD, LOITER)
    assert law == LAW_LOITER and roll == math.copysign(LOITER, k_gl)
    assert stale_command(k_gl, 100.0, TIMEOUT, HOLD, LOITER)[0] == math.copysign(LOITER, k_gl)


def test_a_zero_stale_roll_flies_wings_level():
    assert stale_command(0.2, 5.0, TIMEOUT, HOLD, 0.0) == (0.0, LAW_LEVEL)
    assert stale_command(0.2, 0.5, TIMEOUT, 0.0, 0.0) == (0.0, LAW_LEVEL)
