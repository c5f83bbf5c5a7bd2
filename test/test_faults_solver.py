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
Fault table, solver rows: the solver raises, returns garbage, or hangs far past the budget.

Three ``controller`` processes (plant + guidance + mpc, the closed loop), one after the
other (three at once on two CPUs judged the machine's load more than the fault handling),
each with ``KITE_MPC_FAULT_INJECTION`` set to one mode (the mpc node's explicit test hook,
see kite_mpc/nodes/mpc_node.py). In each: roll_cmd once per delta, every |roll_cmd| <=
psi_max, no MPC command ever goes out, the fallback reason is counted, diagnostics say
FAULT INJECTION, the process stays alive and the guidance law keeps the kite on the path.
"""

import contextlib
import math
import os
import time
import types

import loop_checks as checks
import pytest
from ros_processes import diag_level, diag_values, Probe, RosProcess, run_to_exit

from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.fault_injection import FAULT_INJECTION_ENV

pytestmark = pytest.mark.integration
SHIPPED = params.load_yaml_values(params.default_params_file())
PSI_MAX = SHIPPED['kite.psi_max']      # [rad]
WINDOW = checks.RATE_WINDOW            # [s] observed per mode (the count tolerance's window)
ON_PATH = 8.0                          # [m] |d| stays below this (starts on the path)
#: fallback reasons each mode must produce (garbage: NaN, outside U, failed, misshapen)
EXPECTED = {'raise': {'exception'}, 'hang': {'late'},
            'garbage': {'non_finite', 'infeasible', 'solver_failed', 'exception'}}


@contextlib.contextmanager
def fault_injection(mode):
    """Set KITE_MPC_FAULT_INJECTION for the processes started inside (children copy it)."""
    saved = os.environ.get(FAULT_INJECTION_ENV)
    os.environ[FAULT_INJECTION_ENV] = mode
    try:
        yield
    finally:
        if saved is None:
            del os.environ[FAULT_INJECTION_ENV]
        else:
            os.environ[FAULT_INJECTION_ENV] = saved


@pytest.fixture(scope='module')
def loops(ros, tmp_path_factory):
    out = {'folder': tmp_path_factory.mktemp('faults_solver'), 'probes': []}
    try:
        for mode in EXPECTED:
            fly(out, mode)
        yield out
    finally:
        for probe in out['probes']:
            probe.close()


def fly(loops, mode):
    """
    Run one mode's controller alone and observe it over one WINDOW.

    Sets ``loops[mode]``: its probe, t0, t1, the diagnostics before and after, whether the
    process was alive at the end and its output; the process is stopped afterwards.  A
    rerun (conftest) calls it again: a fresh process and window, not the same data.
    """
    namespace = f'/it_faults_{mode}'
    probe = Probe(namespace, floor_period=checks.DELTA)
    loops['probes'].append(probe)
    with fault_injection(mode):
        process = RosProcess('controller', namespace, {'diagnostics.period': 0.25},
                             log_dir=loops['folder'])
    loop = types.SimpleNamespace(probe=probe, process=process)
    try:
        checks.wait_for_commands(loop.probe)
        time.sleep(1.0)
        loop.t0, loop.before = time.monotonic(), _status(loop)
        time.sleep(WINDOW)
        loop.t1, loop.after = time.monotonic(), _status(loop)
        loop.alive = process.alive()
    finally:
        process.stop()
        probe.stop_floor()
    loop.output = process.output()
    loops[mode] = loop


def _status(loop):
    since = time.monotonic()
    s = loop.probe.wait_for(lambda: loop.probe.last_status('mpc', since), 5.0)
    assert s is not None, loop.process.output()[-3000:]
    return diag_level(s), diag_values(s), s.message


def _delta(loop, key):
    return int(loop.after[1].get(key, 0)) - int(loop.before[1].get(key, 0))


@pytest.mark.parametrize('mode', sorted(EXPECTED))
def test_broken_solver_still_gives_a_bounded_command_every_tick(loops, mode):
    loop = loops[mode]
    rolls = [(t, v) for t, v in loop.probe.rolls_since(loop.t0) if t < loop.t1]
    try:
        # a command as soon as the step returns: a solve that runs into the budget (hang)
        # sends its tick's command up to the budget later, by design; the ticks stay on
        # the period and no command goes out later than its budget (check_window)
        checks.check_window(loop.probe, loop.t0, loop.t1)
    except AssertionError:
        fly(loops, mode)   # a rerun (conftest) judges a fresh window, not the same data again
        raise
    assert max(abs(v) for _, v in rolls) <= PSI_MAX
    assert loop.alive, loop.output[-3000:]


@pytest.mark.parametrize('mode', sorted(EXPECTED))
def test_broken_solver_answers_are_never_used_and_the_reason_is_counted(loops, mode):
    loop = loops[mode]
    ticks = _delta(loop, 'published')
    assert ticks >= (1.0 - checks.COUNT_TOLERANCE) * WINDOW / checks.DELTA
    assert _delta(loop, 'mpc_commands') == 0
    # every command is the guidance law's; a host stall longer than mpc.state_timeout can
    # make a few ticks stale, and those send the stale policy's hold (or loiter) command
    stale = _delta(loop, 'hold_commands') + _delta(loop, 'loiter_commands')
    assert _delta(loop, 'guidance_commands') + stale == ticks
    assert stale <= checks.COUNT_TOLERANCE * ticks, loop.after[1]
    got = {r for r in EXPECTED[mode] if _delta(loop, f'fallback_{r}') > 0}
    assert got == EXPECTED[mode], loop.after[1]
    level, values, message = loop.after
    assert level >= 1 and message.startswith(f'FAULT INJECTION {mode}'), message
    assert values['fault_injection'] == mode
    assert values['solver_handoff'] == 'python'     # an injected solver runs in Python
    assert values['solver_code'] == 'injected'
    assert 'FAULT INJECTION ACTIVE' in loop.output


def test_hung_solver_counts_every_tick_as_a_deadline_miss(loops):
    loop = loops['hang']
    # a tick made stale by a host stall sends the stale policy's command: no solve, no miss
    stale = _delta(loop, 'hold_commands') + _delta(loop, 'loiter_commands')
    try:
        assert _delta(loop, 'deadline_misses') + stale == _delta(loop, 'published')
        assert stale <= checks.COUNT_TOLERANCE * _delta(loop, 'published'), loop.after[1]
    except AssertionError:
        fly(loops, 'hang')   # a rerun judges a fresh window
        raise


@pytest.mark.parametrize('mode', sorted(EXPECTED))
def test_guidance_law_keeps_the_kite_on_the_path_while_the_solver_is_broken(loops, mode):
    loop = loops[mode]
    d = [g.d for t, g in loop.probe.guidance_since(loop.t0) if t < loop.t1]
    assert len(d) > 0.8 * WINDOW * SHIPPED['plant.publish_rate']
    assert max(abs(x) for x in d) < ON_PATH and all(math.isfinite(x) for x in d)


def test_unknown_fault_injection_value_stops_the_mpc_node_naming_the_variable(ros):
    with fault_injection('sometimes'):
        code, output = run_to_exit('mpc', timeout=60.0, namespace='/it_faults_bad_env')
    assert code == 2, output
    assert FAULT_INJECTION_ENV in output and 'sometimes' in output


def test_fault_injection_is_off_unless_the_variable_names_a_mode():
    from kite_mpc.nodes.fault_injection import fault_injection_mode
    assert fault_injection_mode({}) == ''
    assert fault_injection_mode({FAULT_INJECTION_ENV: ''}) == ''
    assert fault_injection_mode({FAULT_INJECTION_ENV: 'hang'}) == 'hang'
    with pytest.raises(params.ParameterError):
        fault_injection_mode({FAULT_INJECTION_ENV: '1'})
