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
The timing checks of the integration tests still fail when the node misses ticks.

loop_checks.check_regular judges roll_cmd against the bare-timer floor of the same
window, so that host stalls and load do not fail it. Shown here that this relaxation
lets no real fault through: on synthetic times (skipped, late, doubled commands; a
stall the floor shares) and on the real ``controller`` with ticks skipped or delayed
by the test hook KITE_MPC_TICK_FAULT (kite_mpc.nodes.fault_injection).
"""

import math

import loop_checks as checks
import numpy as np
import pytest
from ros_processes import diag_values, Probe, RosProcess

from kite_mpc.nodes import fault_injection as faults
from kite_mpc.nodes.parameters import ParameterError

DELTA = checks.DELTA
WINDOW = 5.0


def _grid(n=int(WINDOW / DELTA), jitter=0.0005, seed=0):
    rng = np.random.default_rng(seed)
    return np.arange(n) * DELTA + rng.uniform(0.0, jitter, n)


def test_a_regular_node_passes_against_a_regular_floor():
    checks.check_regular(_grid(seed=1), WINDOW, _grid(seed=2))


def test_a_stall_the_floor_shares_is_not_counted_against_the_node():
    def stalled(times):   # the whole machine stops for 0.3 s at t = 2 s
        times = times.copy()
        times[(times > 2.0) & (times < 2.3)] = 2.3
        return np.unique(times)
    checks.check_regular(stalled(_grid(seed=1)), WINDOW, stalled(_grid(seed=2)))
    with pytest.raises(AssertionError):   # ... but it is when the floor did not see it
        checks.check_regular(stalled(_grid(seed=1)), WINDOW, _grid(seed=2))


@pytest.mark.parametrize('every', [5, 10, 20])
def test_skipped_ticks_fail(every):
    times = _grid()
    with pytest.raises(AssertionError, match='missed|skipped'):
        checks.check_regular(np.delete(times, np.arange(every - 1, times.size, every)),
                             WINDOW, _grid(seed=3))


@pytest.mark.parametrize('every, delay', [(2, 0.015), (3, 0.02), (4, 0.03)])
def test_late_ticks_fail(every, delay):
    times = _grid()
    times[every - 1::every] += delay
    with pytest.raises(AssertionError, match='late|skipped'):
        checks.check_regular(times, WINDOW, _grid(seed=3))


def test_more_than_one_command_per_period_fails():
    times = _grid()
    with pytest.raises(AssertionError, match='more than one'):
        checks.check_regular(np.sort(np.concatenate([times, times[::5] + 0.01])), WINDOW,
                             _grid(seed=3))


def test_a_floor_that_did_not_run_fails_as_a_broken_harness():
    with pytest.raises(AssertionError, match='harness'):
        checks.check_regular(_grid(), WINDOW, _grid()[:10])


def _account(ticks, steps):
    """Return the node's account of its ticks: (tick, publication), each step's time after."""
    return np.column_stack([ticks, ticks + steps])


def test_commands_as_their_steps_return_are_judged_by_the_ticks_and_the_budget():
    # published as soon as the step returns (the default): the intervals between commands
    # vary by the step times (here 1-19 ms: a fifth of the intervals off by more than the
    # irregularity tolerance), the ticks do not
    rng = np.random.default_rng(4)
    ticks = _grid(seed=1)
    steps = rng.uniform(0.001, checks.SHIPPED_BUDGET - 0.001, ticks.size)
    sent = ticks + steps
    assert checks.irregular_share(sent) > 0.15
    with pytest.raises(AssertionError, match='late or early commands'):
        checks.check_regular(sent, WINDOW, _grid(seed=2))
    checks.check_regular(sent, WINDOW, _grid(seed=2), ticks=_account(ticks, steps))
    late = steps.copy()
    late[::4] += checks.SHIPPED_BUDGET + checks.LATE_MARGIN   # every fourth after its budget
    with pytest.raises(AssertionError, match='late commands after their tick'):
        checks.check_regular(ticks + late, WINDOW, _grid(seed=2), ticks=_account(ticks, late))
    shifted = ticks.copy()
    shifted[2::3] += 0.015                         # every third tick itself late
    with pytest.raises(AssertionError, match='late or early ticks'):
        checks.check_regular(shifted + steps, WINDOW, _grid(seed=2),
                             ticks=_account(shifted, steps))
    with pytest.raises(AssertionError, match='missed|skipped'):
        keep = np.ones(ticks.size, bool)
        keep[9::10] = False                        # every tenth tick sends nothing
        checks.check_regular(sent[keep], WINDOW, _grid(seed=2),
                             ticks=_account(ticks[keep], steps[keep]))


class _Probe:
    """The two things check_window asks a Probe: roll_cmd and floor publication times."""

    def __init__(self, rolls, floor):
        self.rolls, self.floor = np.asarray(rolls), np.asarray(floor)

    def sent_since(self, t0, t1=math.inf):
        return [t for t in self.rolls if t0 <= t < t1]

    def floor_since(self, t0, t1=math.inf):
        return [t for t in self.floor if t0 <= t < t1]


def test_a_window_is_judged_where_the_floor_ran():
    # the floor starts 1.5 s into the window; late ticks of the node before that are not
    # known to be the node's, so they are not judged: after, a skipped tick still is
    floor = _grid(seed=2)
    floor = floor[floor > 1.5]
    node = _grid(seed=1)
    stalled = node.copy()
    stalled[1:28:2] += 0.015                    # every other tick of the first 1.4 s late
    with pytest.raises(AssertionError):
        checks.check_regular(stalled, WINDOW, floor)    # the whole window: fails
    checks.check_window(_Probe(stalled, floor), 0.0, WINDOW)
    skipping = np.delete(stalled, np.flatnonzero(stalled > 2.0)[::5])
    with pytest.raises(AssertionError, match='missed|skipped'):
        checks.check_window(_Probe(skipping, floor), 0.0, WINDOW)
    with pytest.raises(AssertionError, match='harness'):   # a floor that ran too little
        checks.check_window(_Probe(node, floor[floor > 0.6 * WINDOW]), 0.0, WINDOW)


def test_tick_fault_is_parsed_from_the_environment_only():
    env = faults.TICK_FAULT_ENV
    assert faults.tick_fault({}) is None and faults.tick_fault({env: ''}) is None
    assert faults.tick_fault({env: 'skip:10'}).label == 'skip:10'
    assert faults.tick_fault({env: 'delay:3:0.035'}).label == 'delay:3:0.035'
    for bad in ('skip', 'skip:0', 'delay:3', 'delay:3:-1', 'slow:1'):
        with pytest.raises(ParameterError, match=env):
            faults.tick_fault({env: bad})
    fault = faults.tick_fault({env: 'skip:3'})
    assert [fault.before_publish() for _ in range(6)] == [True, True, False] * 2


@pytest.mark.integration
@pytest.mark.parametrize('fault, match', [('skip:10', 'missed|skipped'),
                                          ('delay:3:0.035', 'late|skipped')])
def test_the_rate_check_fails_on_a_controller_that_misses_ticks(ros, tmp_path, fault, match):
    namespace = f"/it_tick_fault_{fault.split(':')[0]}"
    probe = Probe(namespace, floor_period=DELTA)
    process = RosProcess('controller', namespace, {'diagnostics.period': 0.5},
                         log_dir=tmp_path, env={faults.TICK_FAULT_ENV: fault})
    try:
        with pytest.raises(AssertionError, match=match):
            checks.check_roll_cmd_rate(probe)
        status = probe.wait_for(lambda: probe.last_status('mpc'), 5.0)
        assert diag_values(status)['tick_fault'] == fault
        assert 'FAULT INJECTION' in status.message
    finally:
        process.stop()
        probe.close()
    assert faults.TICK_FAULT_ENV in process.output()
