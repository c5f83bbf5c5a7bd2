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
Where a Fatrop iteration's time goes: the NLP's functions alone, then inside the solver.

    . scripts/env.sh
    python benchmarks/solver_iteration.py [--set FIELD=VALUE ...]

Part 1 calls each function of the compiled NLP (``nlp_f``, ``nlp_g``, ``nlp_grad_f``,
``nlp_jac_g``, ``nlp_hess_l``: objective, constraints, gradient, Jacobian, Hessian of the
Lagrangian) through its function buffer at a typical point, 3000 times, and prints the
median and the minimum per call [us].  Part 2 runs mpc_step.py's closed loops and random
states and fits Fatrop's own timers of every solve (``KiteOcp.solver_stats``) to
``a + b * iterations``: ``b`` is the cost of one iteration by part (function evaluations,
search direction, the rest), ``a`` the fixed cost of a solve.  Fatrop only (the shipped
solver); the numbers depend on the machine, compare configurations with ``--set``.
"""

import argparse
from dataclasses import replace
import sys
import time

import mpc_step
import numpy as np

from kite_mpc.mpc import MpcController
from kite_mpc.nodes.parameters import kite_params, load_yaml_values, mpc_params

FUNCTIONS = ('nlp_f', 'nlp_g', 'nlp_grad_f', 'nlp_jac_g', 'nlp_hess_l')
TIMERS = ('eval_hess_time', 'eval_jac_time', 'eval_grad_time', 'eval_obj_time',
          'eval_cv_time', 'compute_sd_time', 'initialization_time')


def time_functions(ctrl, prm, calls=3000):
    """
    Return {name: (median, min) [us]} of the NLP functions at the last solve's point.

    The functions are taken from CasADi's plugin on the same compiled NLP (a generated
    solver has them inside its own C code, the same code, not callable one by one).
    """
    from kite_mpc.ocp import KiteOcp
    from kite_mpc.solvers import Buffered as _Buffered
    ocp, out = ctrl.ocp, {}
    plugin = ocp if ocp.solver_code == 'plugin' else KiteOcp(
        replace(prm, generated_solver=False), ocp.prediction)   # the same model
    for name in FUNCTIONS:
        fn = plugin.solver.get_function(name)
        buf = _Buffered(fn)
        for i in range(fn.n_in()):
            src = {'x': ocp._out_w, 'p': ocp._in_p}.get(fn.name_in(i))
            buf.args[i][:] = src if src is not None else 1.0
        t = np.empty(calls)
        for k in range(calls):
            t0 = time.perf_counter()
            buf()
            t[k] = time.perf_counter() - t0
        out[name] = (np.median(t) * 1e6, t.min() * 1e6)
    return out


def main(argv=None):
    """Print both parts for the shipped configuration (with --set overrides)."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    ap.add_argument('--set', action='append', default=[], metavar='FIELD=VALUE')
    ap.add_argument('--loops', type=int, default=4, help='closed loops of 200 steps')
    ap.add_argument('--states', type=int, default=300, help='random states')
    ap.add_argument('--calls', type=int, default=3000, help='calls per function (part 1)')
    args = ap.parse_args(argv)
    values = load_yaml_values(mpc_step.PARAMS_FILE)
    kite = kite_params(values)
    # learning off: these time the solve (with learning a run starts handed over to K_GL;
    # mpc_step.py --learning times the learning work)
    shipped = mpc_params(values)
    prm = mpc_step.override(replace(shipped, learning=replace(shipped.learning,
                                                              enabled=False)), args.set)
    if prm.solver != 'fatrop':
        raise SystemExit('solver_iteration.py reads Fatrop\'s timers: use mpc.solver fatrop')
    ctrl = MpcController(prm, kite, values['guidance.lookahead'], values['mpc.sample_period'])
    budget, stats = values['mpc.solve_budget'], []
    unload = ctrl.ocp.unload

    def recording_unload():
        stats.append(ctrl.ocp.solver_stats())
        return unload()
    try:
        mpc_step.run_random(ctrl, kite, np.random.default_rng(0), 10, budget)    # warm-up
        funcs = time_functions(ctrl, prm, args.calls)
        ctrl.ocp.unload = recording_unload
        mpc_step.run_loops(ctrl, kite, np.random.default_rng(1), args.loops, 200, budget)
        mpc_step.run_random(ctrl, kite, np.random.default_rng(2), args.states, budget)
    finally:
        ctrl.close()
    print(f'# {" ".join(sys.argv[1:]) or "(defaults)"}: {mpc_step.config_label(prm)}, '
          f'N = {prm.intervals}, jit_flags {prm.jit_flags!r}')
    print(f'{"function":<14}{"median us":>11}{"min us":>9}')
    for name, (med, low) in funcs.items():
        print(f'{name:<14}{med:>11.1f}{low:>9.1f}')
    its = np.array([s['iterations_count'] for s in stats], dtype=float)
    basis = np.vstack([np.ones_like(its), its]).T

    def fit(v):
        return np.linalg.lstsq(basis, np.asarray(v) * 1e3, rcond=None)[0]
    print(f'# {len(stats)} solves, iterations median {np.median(its):.0f}, p99 '
          f'{np.percentile(its, 99):.0f}; Fatrop timers fitted to a + b * iterations [ms]')
    print(f'{"timer":<22}{"a (per solve)":>15}{"b (per iter)":>14}')
    total = fit([s['time_total'] for s in stats])
    parts = 0.0
    for key in TIMERS:
        a, b = fit([s[key] for s in stats])
        parts += b
        print(f'{key:<22}{a:>15.4f}{b:>14.4f}')
    print(f'{"rest":<22}{"":>15}{total[1] - parts:>14.4f}')
    print(f'{"time_total":<22}{total[0]:>15.4f}{total[1]:>14.4f}')


if __name__ == '__main__':
    main()
