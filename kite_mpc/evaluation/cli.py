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
``evaluate``: compare the controllers side by side, headless, on the same scenarios and seeds.

    evaluate --out results/ [--quick] [--scenarios ...] [--controllers ...] [--seed N]
             [--l0-sweep L0 ...] [--seeds N] [--settle S]

and, on Dask (:mod:`kite_mpc.evaluation.campaign`, docs/campaigns.md)::

    evaluate campaign [CAMPAIGN.yaml] --out OUT [--scheduler tcp://HOST:PORT] [--workers N]
    evaluate report OUT

The flat form writes into ``--out``:

* ``results.md`` / ``results.csv``: one row per (scenario, controller) with the metrics
  of :mod:`kite_mpc.evaluation.metrics`;
* ``doa.csv``: time to capture for every cell of the (d, eta) grid and controller;
* ``sphere_eight.png`` (path and trajectories on the sphere, the paper's Fig. 1),
  ``doa.png`` (domain of attraction, Fig. 4), ``timeseries_<scenario>.png``
  (d, eta2, roll of the guidance law and the MPCs from the same start),
  ``step_times.png`` (MPC step times against the deadline);
* with ``--save-runs``: ``runs/<scenario>__<controller>.csv`` per-tick records, and
  ``runs/doa_not_captured__*.csv`` for every grid cell a controller did not capture;
* with ``--l0-sweep``: ``tuned.csv`` and a section of ``results.md`` that compares every
  controller with the best-tuned guidance law (:mod:`kite_mpc.evaluation.tuned`): K_GL
  flown at every L0 of the sweep, the best L0 per scenario (lowest mean steady-state RMS d
  among the L0 that capture on every seed), every other controller on top of the law at the
  config's L0 and at that best L0; the realistic scenarios over seeds 1..``--seeds``
  (mean and standard deviation), J always at the config's (stated) L0.

Runs are spread over ``--jobs`` processes (:mod:`kite_mpc.evaluation.runner`); a progress
bar goes to stderr. The tables are :mod:`kite_mpc.evaluation.tables`, the files
:mod:`kite_mpc.evaluation.output`.
"""

import argparse
from dataclasses import replace
from pathlib import Path
import sys

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import run_bag
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.output import write_outputs
from kite_mpc.evaluation.runner import evaluate
from kite_mpc.evaluation.tables import doa_markdown, doa_rows, markdown_table, table_rows
from kite_mpc.evaluation.tuned import tuned_comparison, tuned_markdown, tuned_preamble


def build_parser():
    """Return the argument parser of ``evaluate``."""
    p = argparse.ArgumentParser(
        prog='evaluate',
        description='Closed-loop comparison of the guidance law, the MPC (Lyapunov and '
                    'quadratic cost) and fixed-L1 guidance, headless and faster than real '
                    'time. Writes results.md/.csv and PNG figures into --out.',
        epilog='Campaigns on Dask (sampled cases, resumable, any number of hosts): '
               '"evaluate campaign --help" and "evaluate report OUT" (docs/campaigns.md).')
    p.add_argument('--out', required=True, help='output folder (created)')
    p.add_argument('--quick', action='store_true',
                   help='shorter runs and a coarser domain-of-attraction grid (~1 min)')
    p.add_argument('--scenarios', nargs='+', metavar='NAME',
                   help='scenarios to run (default: all): '
                        + ', '.join(s.name for s in sc.scenario_list())
                        + f'; and {sc.PARAMETERS!r}: the nodes\' flight, from plant.initial_* '
                        'and plant.fidelity of the --config files')
    p.add_argument('--write-start', metavar='SCENARIO', default=None,
                   help='write OUT/start_SCENARIO_seedN.yaml, the plant parameters '
                        '(plant.initial_*, plant.fidelity, plant.seed = --seed) with which '
                        '`controller --params-file` starts that scenario, and exit')
    p.add_argument('--controllers', nargs='+', metavar='NAME', default=list(ctl.NAMES),
                   help='controllers to compare (default: all): ' + ', '.join(ctl.NAMES))
    p.add_argument('--seed', type=int, default=1,
                   help='seed of gusts and noise of the realistic plant (default 1)')
    p.add_argument('--budget', type=float, default=None,
                   help='[s] MPC solve budget per tick (default: mpc.solve_budget of the '
                        'config)')
    p.add_argument('--budget-mode', choices=ctl.BUDGET_MODES, default='wall_clock',
                   help='wall_clock: the budget is a deadline (timing studies, the default); '
                        'deterministic: no deadline, the solver\'s iteration cap decides '
                        '(the same metrics on any machine and load)')
    p.add_argument('--fixed-l1', type=float, default=None,
                   help='[m] L1 of the fixed-L1 guidance (default: L0)')
    p.add_argument('--command-delay', type=float, default=0.0,
                   help='[s] delay from the sample to the command reaching the kite, for '
                        'every controller (default 0, the paper\'s sampled-data loop; the '
                        'ROS mpc node publishes when accepted, see docs/benchmarks.md)')
    p.add_argument('--driver-tick', type=float, default=0.0,
                   help='[s] the kite side takes a new command only at its own ticks, this '
                        'often (a 40 Hz driver: 0.025; default 0: at once)')
    p.add_argument('--loop-timing', default=None, metavar='BAG',
                   help='fly the loop timing of a recorded flight: --command-delay from its '
                        'median state-to-command latency, --driver-tick from its kite_state '
                        'period (what controller --params-file flew)')
    p.add_argument('--compensate', choices=('on', 'off'), default='off',
                   help='delay compensation of K_GL (kite_mpc.delay): guidance.command_delay '
                        '= --command-delay, K_GL at the state predicted that far with the '
                        'command in effect, as the guidance node (the MPC predicts its x0 '
                        'over mpc.dead_time itself); default off: guidance.command_delay of '
                        'the --config files')
    p.add_argument('--config', nargs='+', action='extend', default=None, metavar='YAML',
                   help='parameter file(s) read over the installed config/kite_mpc.yaml, in '
                        'order, as the plant, guidance and mpc nodes read --params-file '
                        '(/** and node sections such as /mpc:, e.g. ros2 param dump output); '
                        'a name no kite_mpc node declares is an error (docs/parameter-files.md)')
    p.add_argument('--namespace', default='',
                   help='namespace of those nodes for the node sections of --config, e.g. '
                        '/kite1 reads /kite1/mpc: (default: none)')
    p.add_argument('--jobs', type=int, default=sc.env_jobs(),
                   help='worker processes (default: min(2, CPUs))')
    p.add_argument('--duration', type=float, default=None,
                   help='[s] simulated time of every scenario (default: by mode, 30-40 s; '
                        'quick 12-16 s)')
    p.add_argument('--no-doa', action='store_true', help='skip the domain-of-attraction grid')
    p.add_argument('--doa-size', type=int, nargs=2, metavar=('N_D', 'N_ETA'), default=None,
                   help='cells of the domain-of-attraction grid (default 13 16; quick 5 4)')
    p.add_argument('--doa-duration', type=float, default=None,
                   help='[s] longest run of a grid cell (default 30; quick 25)')
    p.add_argument('--save-runs', action='store_true',
                   help='also write every run as a per-tick CSV into OUT/runs/')
    p.add_argument('--settle', type=float, default=mt.SETTLE,
                   help='[s] settling time after capture before the steady-state window '
                        '(default %(default)s)')
    p.add_argument('--l0-sweep', type=float, nargs='+', metavar='L0', default=None,
                   help='[m] also fly K_GL at each of these L0, pick the best per scenario '
                        '(steady-state RMS d) and compare every controller with it, the MPCs '
                        'on top of that tuned law (results.md section, tuned.csv)')
    p.add_argument('--seeds', type=int, default=5,
                   help='seeds 1..N of the realistic scenarios in the --l0-sweep comparison '
                        '(default %(default)s)')
    p.add_argument('--saturation', choices=('published', 'continuous'), default=None,
                   help='K_GL in S2/S3 for the law and the MPC model (default: '
                        'guidance.saturation of the config)')
    p.add_argument('--estimator', choices=('on', 'off'), default=None,
                   help='state estimate (kite_mpc.estimator) before guidance and MPC for every '
                        'controller (default: estimator.enabled of the config)')
    p.add_argument('--epsilon', type=float, default=None,
                   help='eps of V_eps for mpc_strict (default: mpc.cost_epsilon of the config)')
    return p


def main(argv=None):
    """Run ``evaluate`` (console script); return the exit code."""
    words = sys.argv[1:] if argv is None else list(argv)
    if words and words[0] in ('campaign', 'report'):    # subcommands: the campaign package
        from kite_mpc.evaluation import campaign
        return campaign.main(words)
    args = build_parser().parse_args(argv)
    argv_text = 'evaluate ' + ' '.join(sys.argv[1:] if argv is None else argv)
    try:
        if not (0.0 <= args.command_delay and 0.0 <= args.driver_tick):
            raise ValueError('--command-delay and --driver-tick must be >= 0 [s]')
        if args.loop_timing:
            args.command_delay, args.driver_tick = run_bag.bag_timing(args.loop_timing)
        setup = sc.load_setup(args.config, budget=args.budget, fixed_l1=args.fixed_l1,
                              command_delay=args.command_delay, driver_tick=args.driver_tick,
                              compensate_delay=args.compensate == 'on',
                              namespace=args.namespace)
        setup = sc.override(setup, saturation=args.saturation, epsilon=args.epsilon,
                            estimator=None if args.estimator is None else args.estimator == 'on')
        setup = replace(setup, budget_mode=args.budget_mode)
        if args.seeds < 1 or not args.settle >= 0.0:
            raise ValueError('--seeds must be >= 1 and --settle >= 0 [s]')
        if args.l0_sweep is not None and not all(x > 0.0 for x in args.l0_sweep):
            raise ValueError('--l0-sweep values must be > 0 [m]')
        sc.scenarios_by_name(args.scenarios, args.quick, args.duration)
        if not args.no_doa:
            sc.doa_grid(args.quick, args.doa_size, args.doa_duration)
        if args.jobs < 1:
            raise ValueError('--jobs must be >= 1')
    except (OSError, ValueError) as err:
        print(f'evaluate: {err}', file=sys.stderr)
        return 2
    if args.write_start:     # the same start and seed through the nodes (issue 39 item 5)
        try:
            scenario = sc.scenarios_by_name([args.write_start])[0]
            text = sc.start_file(setup, scenario, args.seed)
            out = Path(args.out) / f'start_{scenario.name}_seed{args.seed}.yaml'
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(text)
        except (OSError, ValueError) as err:
            print(f'evaluate: {err}', file=sys.stderr)
            return 2
        print(f'wrote {out}: controller --params-file it (after the --config files)')
        return 0
    if any(n in ctl.MPC_COSTS for n in args.controllers) and setup.mpc is None:
        print('evaluate: kite_mpc.mpc is not available; choose --controllers guidance '
              'fixed_l1', file=sys.stderr)
        return 2
    print(f'evaluate: {len(sc.scenarios_by_name(args.scenarios))} scenarios x '
          f'{len(args.controllers)} controllers'
          + ('' if args.no_doa else ' + domain-of-attraction grid')
          + f', {args.jobs} process(es), budget {setup.budget * 1e3:.0f} ms '
          f'({setup.budget_mode})', file=sys.stderr)
    try:
        result = evaluate(setup, args.scenarios, args.controllers, args.seed, args.quick,
                          args.jobs, not args.no_doa, duration=args.duration,
                          doa_size=args.doa_size, doa_duration=args.doa_duration)
        tuned = None
        if args.l0_sweep:
            tuned = tuned_comparison(setup, args.scenarios, args.controllers, args.l0_sweep,
                                     args.seeds, args.quick, args.jobs, args.settle,
                                     args.duration)
    except ValueError as err:
        print(f'evaluate: {err}', file=sys.stderr)
        return 2
    files = write_outputs(result, setup, args.out, args.seed, argv_text, args.save_runs,
                          args.settle, tuned)
    print(markdown_table(table_rows(result, setup, args.settle)))
    if tuned is not None:
        print()
        print(tuned_preamble(tuned))
        print(tuned_markdown(tuned))
    if result['doa'] is not None:
        print()
        print(doa_markdown(doa_rows(result), result['doa'][0]))
    print(f'\nwall time {result["wall_time"]:.1f} s; wrote:')
    runs = [f for f in files if Path(f).parent.name == 'runs']
    for f in files:
        if f not in runs:
            print(f'  {f}')
    if runs:
        print(f'  {Path(runs[0]).parent}/ ({len(runs)} per-tick CSV files)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
