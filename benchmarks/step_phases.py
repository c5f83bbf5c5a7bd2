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

Runs two MpcControllers that differ only in one switch, ``--compare FIELD`` of
MpcParams: by default the hand-off of the solve to the worker thread (``python``: a
Python thread, ``native_handoff`` false; ``native``: the C worker of
``kite_mpc.handoff``); ``--compare generated_solver`` sets CasADi's Fatrop plugin
(``plugin``) against the whole solver compiled from generated C (``generated``).  Their
closed loops are interleaved so that both see the same machine; their methods are wrapped
(instance attributes only; the package is not changed) with perf_counter marks (the native
worker's solver times come from its own clock readings); printed are p50 / p99 [ms] of
each phase and their ratios (second / first, e.g. native / python) over the steps that
sent the MPC command:

* ``before hand-off``: from the call to the hand-off of the solve (checks, parameters,
  warm start rollout, loading the solver's buffers);
* ``arming``: the part of it spent arming the worker (native: a futex wake unless the
  worker is already awake; python: nothing to do);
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

PHASES = ('before hand-off', 'arming', 'to worker', 'solver', 'back to caller', 'read-out',
          'acceptance', 'whole step')
#: the names of the two variants (switch false, switch true) of a --compare field
NAMES = {'native_handoff': ('python', 'native'), 'generated_solver': ('plugin', 'generated')}


def instrument(ctrl, marks):
    """Wrap the controller's phases so that each records its start time in ``marks``."""
    ocp = ctrl.ocp
    run, submit, harvest, accept = ocp.run, ctrl._worker.submit, ctrl._harvest, ctrl._accept
    arm = ctrl._worker.arm
    handoff = getattr(ctrl._worker, 'handoff', None)   # native: the worker times in C

    def timed_arm():
        t = time.perf_counter()
        arm()
        marks['arming'] = time.perf_counter() - t

    def timed_run():
        marks['solver'] = time.perf_counter()
        run()
        marks['solver_end'] = time.perf_counter()

    def timed_submit(job):
        marks['submit'] = time.perf_counter()
        submit(job)

    def timed_harvest(job):
        marks['harvest'] = time.perf_counter()
        if handoff is not None and 'submit' in marks:
            marks['solver'], marks['solver_end'], _ = handoff.last()
        return harvest(job)

    def timed_accept(*args):
        marks['accept'] = time.perf_counter()
        return accept(*args)
    ocp.run, ctrl._worker.submit, ctrl._worker.arm = timed_run, timed_submit, timed_arm
    ctrl._harvest, ctrl._accept = timed_harvest, timed_accept


def measure(ctrl, marks, rows):
    """Return ctrl.step wrapped so that every step that sent the MPC command adds a row."""
    step = ctrl.step

    def timed_step(*a, **k):
        marks.clear()
        t0 = time.perf_counter()
        r = step(*a, **k)
        t1 = time.perf_counter()
        if r.law == 'mpc':
            m = marks
            rows.append((m['submit'] - t0, m['arming'], m['solver'] - m['submit'],
                         m['solver_end'] - m['solver'], m['harvest'] - m['solver_end'],
                         m['accept'] - m['harvest'], t1 - m['accept'], t1 - t0))
        return r
    return timed_step


def main(argv=None):
    """Run the closed loops of mpc_step.py with both variants and print the phases."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    ap.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE')
    ap.add_argument('--loops', type=int, default=6)
    ap.add_argument('--loop-steps', type=int, default=200)
    ap.add_argument('--compare', default='native_handoff', metavar='FIELD',
                    help='the boolean MpcParams field the two variants differ in '
                         '(native_handoff, generated_solver)')
    ap.add_argument('--paced', action='store_true',
                    help='steps delta apart, as the node\'s timer calls them (mpc_step.py)')
    args = ap.parse_args(argv)
    mpc_step.PACED = args.paced
    values = load_yaml_values(mpc_step.PARAMS_FILE)
    kite = kite_params(values)
    # learning off: these time the solve (with learning a run starts handed over to K_GL;
    # mpc_step.py --learning times the learning work)
    shipped = mpc_params(values)
    prm = mpc_step.override(replace(shipped, learning=replace(shipped.learning,
                                                              enabled=False)), args.set)
    lookahead, delta = values['guidance.lookahead'], values['mpc.sample_period']
    budget = values['mpc.solve_budget']
    if not isinstance(getattr(prm, args.compare, None), bool):
        raise SystemExit(f'--compare: {args.compare} is not a boolean field of MpcParams')
    off, on = NAMES.get(args.compare, ('off', 'on'))
    variants = {off: replace(prm, **{args.compare: False}),
                on: replace(prm, **{args.compare: True})}
    ctrls, rows = {}, {name: [] for name in variants}
    try:
        for name, p in variants.items():
            ctrl = ctrls[name] = MpcController(p, kite, lookahead, delta)
            mpc_step.run_random(ctrl, kite, np.random.default_rng(0), 10, budget)  # warm-up
            marks = {}
            instrument(ctrl, marks)
            ctrl.step = measure(ctrl, marks, rows[name])
        for loop in range(args.loops):     # interleaved: both see the same machine
            for name, ctrl in ctrls.items():
                mpc_step.run_loops(ctrl, kite, np.random.default_rng(1 + loop), 1,
                                   args.loop_steps, budget)
    finally:
        for ctrl in ctrls.values():
            ctrl.close()
    table = {name: np.array(r) * 1e3 for name, r in rows.items()}
    print(f'# {" ".join(sys.argv[1:]) or "(defaults)"}: solver {prm.solver}'
          f'{"+jit" if prm.jit else ""}, N = {prm.intervals}; steps that sent the MPC command: '
          + ', '.join(f'{name} {len(a)}' for name, a in table.items()))
    print(f'# {off} = {args.compare} false, {on} = {args.compare} true; loops interleaved; '
          'steps ' + ('delta apart (--paced)' if args.paced else 'back to back'))
    pair = f'{on[0]}/{off[0]}'
    head = f'{"phase":<18}' + ''.join(f'{name + " " + q:>15}' for name in table
                                      for q in ('p50', 'p99')) + f'{"p50 " + pair:>9}' \
        + f'{"p99 " + pair:>9}'
    print(head)
    for j, phase in enumerate(PHASES):
        cells, pct = '', {}
        for name, a in table.items():
            pct[name] = np.percentile(a[:, j], [50, 99])
            cells += f'{pct[name][0]:>15.3f}{pct[name][1]:>15.3f}'
        ratio = pct[on] / np.maximum(pct[off], 1e-9)
        print(f'{phase:<18}{cells}{ratio[0]:>9.2f}{ratio[1]:>9.2f}')


if __name__ == '__main__':
    main()
