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

"""The step benchmarks still run against the core (short versions; no time is asserted)."""

import re

import mpc_step
import pytest
import solver_iteration
import step_phases


@pytest.mark.parametrize('compare, names', [
    ('native_handoff', ('python', 'native')), ('generated_solver', ('plugin', 'generated'))])
def test_step_phases_prints_every_phase_for_both_variants(capsys, compare, names):
    step_phases.main(['--loops', '1', '--loop-steps', '30', '--compare', compare])
    out = capsys.readouterr().out
    assert re.search(rf'steps that sent the MPC command: {names[0]} \d+, {names[1]} \d+', out)
    for phase in step_phases.PHASES:
        row = next(line for line in out.splitlines() if line.startswith(phase))
        assert len(re.findall(r'\d+\.\d+', row)) == 6, row   # 2 x (p50, p99) + 2 ratios


def test_solver_iteration_prints_the_functions_and_the_fit(capsys):
    solver_iteration.main(['--loops', '1', '--states', '20', '--calls', '50'])
    out = capsys.readouterr().out
    for name in solver_iteration.FUNCTIONS + solver_iteration.TIMERS + ('time_total',):
        assert re.search(rf'^{name}\s+-?\d+\.\d+', out, re.M), name


def test_mpc_step_times_solves_and_fails_loudly_on_a_row_of_fallbacks(capsys):
    args = ['--solvers', 'fatrop+jit+gen+native', '--intervals', '20', '--loops', '1',
            '--loop-steps', '40', '--states', '20', '--repeats', '1']
    assert mpc_step.main(args) == 0            # mode mpc: every row times the solve
    rows = [line.split() for line in capsys.readouterr().out.splitlines()
            if line.startswith('fatrop+jit+gen+native ')]
    assert [row[2:4] for row in rows] == [['loop', 'mpc'], ['random', 'mpc']]
    assert mpc_step.main(args + ['--mode', 'guidance']) == 1   # K_GL every step, no solve
    err = capsys.readouterr().err
    assert 'FAILED' in err and 'N=20 loop (0.0 %)' in err and 'N=20 random (0.0 %)' in err


def test_mpc_step_rows_with_and_without_learning_take_turns_on_the_same_draws():
    """The two rows of a ratio are measured side by side: chunk by chunk, the same draws."""
    calls = []

    def run(ctrl, rng):
        calls.append((ctrl, float(rng.uniform())))
        return [ctrl]
    rows = mpc_step.interleaved(['off', 'on'], [(1, 0), (1, 1), (1, 2)], run)
    assert rows == [['off'] * 3, ['on'] * 3]
    assert [c for c, _ in calls] == ['off', 'on'] * 3
    draws = [x for _, x in calls]
    assert draws[0::2] == draws[1::2] and len(set(draws[0::2])) == 3


def test_mpc_step_learning_rows_time_an_active_profile(capsys):
    """--learning: a +learn row per row, the learned profile acting on every step, ratios."""
    args = ['--solvers', 'fatrop+jit+gen+native', '--intervals', '20', '--loops', '1',
            '--loop-steps', '20', '--states', '10', '--repeats', '1', '--learning']
    assert mpc_step.main(args) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines()
            if line.startswith('fatrop+jit+gen+native+learn ')]
    assert [row[2] for row in rows] == ['loop', 'random']
    assert all(row[16] == '100' for row in rows)           # lrn %: the profile acted
    ratios = re.findall(r'^#\s+fatrop\+jit\+gen\+native\+learn\s+N=20\s*(\w+)\s+'
                        r'(\d+\.\d+) (\d+\.\d+)', out, re.M)
    assert [r[0] for r in ratios] == ['loop', 'random']
