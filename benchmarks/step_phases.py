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
Where the time of one MPC step goes: its phases, timed on mpc_step.py's closed loops.

    . scripts/env.sh
    python benchmarks/step_phases.py [--set FIELD=VALUE ...]

Wraps the methods of one MpcController (instance attributes only; the package is not
changed) with perf_counter marks and prints p50 / p90 / p99 [ms] over the steps that
sent the MPC command:

* ``before hand-off``: from the call to the hand-off of the solve (checks, parameters,
  warm start rollout, loading the solver's buffers);
* ``to worker``: hand-off until the worker starts the solver;
* ``solver``: the solver's C code (the worker's only work);
* ``back to caller``: solver end until the caller reads the answer out;
* ``read-out``: the answer out of the buffers (solver statistics included), warm start;
* ``acceptance``: the exact rollout of the answer and the checks (a)-(d);
* ``whole step``.
"""

import argparse
from dataclasses import replace
import sys
import time

import mpc_step
import numpy as np

from kite_mpc.mpc import MpcController
from kite_mpc.nodes.parameters import kite_params, load_yaml_values, mpc_params

PHASES = ('before hand-off', 'to worker', 'solver', 'back to caller', 'read-out',
          'acceptance', 'whole step')


def instrument(ctrl, marks):
    """Wrap the controller's phases so that each records its start time in ``marks``."""
    ocp = ctrl.ocp
    run, submit, harvest, accept = ocp.run, ctrl._worker.submit, ctrl._harvest, ctrl._accept

    def timed_run():
        marks['solver'] = time.perf_counter()
        run()
        marks['solver_end'] = time.perf_counter()

    def timed_submit(job):
        marks['submit'] = time.perf_counter()
        submit(job)

    def timed_harvest(job):
        marks['harvest'] = time.perf_counter()
        return harvest(job)

    def timed_accept(*args):
        marks['accept'] = time.perf_counter()
        return accept(*args)
    ocp.run, ctrl._worker.submit = timed_run, timed_submit
    ctrl._harvest, ctrl._accept = timed_harvest, timed_accept


def main(argv=None):
    """Run the closed loops of mpc_step.py and print the phases."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    ap.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE')
    ap.add_argument('--loops', type=int, default=6)
    ap.add_argument('--loop-steps', type=int, default=200)
    args = ap.parse_args(argv)
    values = load_yaml_values(mpc_step.PARAMS_FILE)
    kite, prm = kite_params(values), mpc_params(values)
    for item in args.set:
        key, _, value = item.partition('=')
        prm = replace(prm, **{key: type(getattr(prm, key))(value)})
    lookahead, delta = values['guidance.lookahead'], values['mpc.sample_period']
    budget = values['mpc.solve_budget']
    ctrl = MpcController(prm, kite, lookahead, delta)
    marks, rows = {}, []
    try:
        mpc_step.run_random(ctrl, kite, np.random.default_rng(0), 10, budget)   # warm-up
        instrument(ctrl, marks)
        step = ctrl.step

        def timed_step(*a, **k):
            marks.clear()
            t0 = time.perf_counter()
            r = step(*a, **k)
            t1 = time.perf_counter()
            if r.law == 'mpc':
                m = marks
                rows.append((m['submit'] - t0, m['solver'] - m['submit'],
                             m['solver_end'] - m['solver'], m['harvest'] - m['solver_end'],
                             m['accept'] - m['harvest'], t1 - m['accept'], t1 - t0))
            return r
        ctrl.step = timed_step
        mpc_step.run_loops(ctrl, kite, np.random.default_rng(1), args.loops, args.loop_steps,
                           budget)
    finally:
        ctrl.close()
    a = np.array(rows) * 1e3
    print(f'# {" ".join(sys.argv[1:]) or "(defaults)"}: {len(rows)} steps that sent the MPC '
          f'command, solver {prm.solver}{"+jit" if prm.jit else ""}, N = {prm.intervals}')
    print(f'{"phase":<18}{"p50 ms":>8}{"p90 ms":>8}{"p99 ms":>8}')
    for j, name in enumerate(PHASES):
        p50, p90, p99 = np.percentile(a[:, j], [50, 90, 99])
        print(f'{name:<18}{p50:>8.3f}{p90:>8.3f}{p99:>8.3f}')


if __name__ == '__main__':
    main()
