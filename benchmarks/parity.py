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
Parity: each case flown through the nodes and headless, with the same files and seed.

    . scripts/env.sh
    nice python benchmarks/parity.py [--cases realistic:guidance paper:mpc dynamic:auto]
        [--duration 60] [--seed 1] [--repeats 1] [--seeds 3] [--loop-timing]
        [--budget-mode wall_clock] [--files PROFILE.yaml] [--json results/parity.json]

A case is PLANT:MODE. PLANT: ``paper`` (the shipped YAML alone), ``realistic``
(config/realistic_kite.yaml) or ``dynamic`` (config/dynamic_kite.yaml), each the
``eight_PLANT`` scenario of ``evaluate`` (15 m left at the crossing, eta2 = -20 deg);
MODE: ``mpc.mode`` (``guidance``: K_GL alone, ``mpc``, ``auto``). ``--files``: more
parameter files after the case's, both ways (a profile ``identify`` wrote).

**Through the nodes**: the installed ``controller`` (plant, guidance and mpc nodes in one
process, the simulated plant, real DDS in a ROS domain of its own) with ``--params-file``
the case's file, then the start file ``evaluate --write-start`` writes for the scenario and
seed (``scenarios.start_file``: ``plant.initial_*``, ``plant.fidelity``, ``plant.seed``),
``-p mpc.mode:=MODE -p run_duration:=DURATION -p bag_file:=...``; the bag is judged by
``report`` (``kite_mpc.flightlog.report``: the true cross-track d of ``kite_state_true``,
the steady window from capture + ``metrics.SETTLE``, the roll-command rate, the MPC share).
``--repeats N`` flies it N times: the run-to-run spread of one seed through the nodes.

**Headless**: ``scenarios.simulate`` of the same scenario, seed and files
(``scenarios.load_setup``, the nodes' loader), the adapter with the files' ``mpc.cost``
and ``mpc.mode`` (``controllers.make_controller``), the budget ``mpc.solve_budget`` by
``--budget-mode``, judged by ``metrics.run_metrics`` on the true d. ``--seeds N`` also flies
seeds 1..N headless: the seed-to-seed spread (what one realization of gusts and noise
moves the figures). ``--loop-timing`` flies it once more with the timing of the first
node flight's bag (``run_bag.bag_timing``: its median state-to-command latency as the
command delay; the driver's tick 0: the plant node acts on a command from its arrival),
as ``evaluate --loop-timing`` of that bag.

Prints per case: steady RMS d (true) [m], steady roll-command rate [deg/s], MPC share [%]
of each flight and the ratio nodes / headless; the spreads; for MPC cases also the
MPC/K_GL ratio when the same plant's guidance case is in the same run. Not a test: the
node flights depend on the machine's load (docs/parity.md records the numbers).
"""

import argparse
from dataclasses import replace
import json
import math
import os
from pathlib import Path
import statistics
import sys
import tempfile
import time

ROOT = Path(__file__).resolve().parents[1]
#: PLANT -> (parameter file over the shipped YAML or None, evaluate's scenario)
PLANTS = {'paper': (None, 'eight_paper'),
          'realistic': (ROOT / 'config' / 'realistic_kite.yaml', 'eight_realistic'),
          'dynamic': (ROOT / 'config' / 'dynamic_kite.yaml', 'eight_dynamic')}
MODES = ('guidance', 'mpc', 'auto')
DEFAULT_CASES = ('realistic:guidance', 'paper:mpc', 'dynamic:auto')
#: the figures compared (summary keys of report / run_metrics)
FIGURES = ('steady_rms_d', 'steady_roll_rate', 'mpc_share')
#: [s] run_duration beyond the flight: the controller's start-up (nodes, MPC build) to
#: the first command (~10 s on a loaded 2-core machine)
STARTUP = 25.0


def parse_case(text):
    """Return (plant, mode) of 'PLANT:MODE' (ValueError if unknown)."""
    plant, _, mode = text.partition(':')
    if plant not in PLANTS or mode not in MODES:
        raise ValueError(f'case {text!r}: PLANT:MODE with PLANT in {sorted(PLANTS)} and '
                         f'MODE in {list(MODES)}')
    return plant, mode


#: --files: parameter files read after every case's own, both ways (e.g. an identify profile)
EXTRA_FILES = []


def case_files(plant):
    """Return the parameter files of a plant's case (over the shipped YAML), then --files."""
    config, _ = PLANTS[plant]
    return ([str(config)] if config is not None else []) + list(EXTRA_FILES)


def write_start(plant, seed, folder):
    """Write the start file of the plant's scenario and seed (evaluate --write-start)."""
    from kite_mpc.evaluation import scenarios as sc
    setup = sc.load_setup(case_files(plant))
    scenario = sc.scenarios_by_name([PLANTS[plant][1]])[0]
    path = Path(folder) / f'start_{scenario.name}_seed{seed}.yaml'
    path.write_text(sc.start_file(setup, scenario, seed))
    return path


def node_flight(plant, mode, seed, duration, folder, name, extra=None, startup=STARTUP):
    """
    Fly a case through ``controller``; return (figures dict, bag path).

    A ROS domain of its own (the tests' claim), the case's file and the start file as
    ``--params-file``; ``run_duration`` ``duration`` + ``startup`` [s] (the process's
    start-up comes first); the bag judged over ``duration`` s (:func:`judged`).
    """
    import loop_timing
    helpers = loop_timing.load_helpers()
    folder = Path(folder)
    start = write_start(plant, seed, folder)
    bag_path = folder / f'{name}.mcap'
    args = []
    for f in case_files(plant) + [str(start)]:
        args += ['--params-file', f]
    params = {'mpc.mode': mode, 'run_duration': float(duration + startup),
              'bag_file': str(bag_path),
              'status_period': 1.0}
    params.update(extra or {})
    domain, lock = helpers.claim_domain_id()
    try:
        p = helpers.RosProcess('controller', '', params, ros_args=args, log_dir=folder,
                               env={'ROS_DOMAIN_ID': str(domain)})
        try:
            code = p.wait(duration + startup + 60.0)
        finally:
            p.stop(timeout=15.0)
    finally:
        lock.close()
    if code != 0:
        raise RuntimeError(f'controller exited {code}:\n{p.output()[-2000:]}')
    return judged(bag_path, duration), bag_path


def _cut(trajectory, keep):
    """Return ``trajectory`` with only the ticks ``keep`` (a boolean mask)."""
    from dataclasses import fields
    import numpy as np
    n = len(trajectory)
    changes = {f.name: getattr(trajectory, f.name)[keep] for f in fields(trajectory)
               if isinstance(getattr(trajectory, f.name), np.ndarray)
               and len(getattr(trajectory, f.name)) == n}
    return replace(trajectory, **changes)


def judged(bag_path, duration):
    """
    Return the figures of a node flight's bag over its first ``duration`` s (a dict).

    ``report``'s own judgement (the true d of kite_state_true, ``run_report.summarize``) on
    the ticks from the first command to ``duration`` later: the headless flight's window
    (run_duration counts from the process's start, the nodes' start-up included).
    """
    import numpy as np
    from kite_mpc.evaluation import run_report
    from kite_mpc.flightlog.identify import load_values
    from kite_mpc.flightlog.log import read_flight
    from kite_mpc.flightlog.report import true_track
    flight = read_flight(str(bag_path), topics=('kite_state', 'kite_state_true', 'guidance',
                                                'roll_cmd', 'mpc_decision'))
    ticks = flight.ticks
    truth = true_track(flight, load_values(None, flight))
    if truth is not None:
        ticks.d_true, ticks.eta2_true, ticks.phi_true, ticks.beta_true = truth
    keep = np.asarray(ticks.time, dtype=float) <= float(duration) + 1e-6
    latency = None if flight.latency is None else np.asarray(flight.latency)[keep]
    summary = run_report.summarize(_cut(ticks, keep), latency=latency)
    times = np.asarray(ticks.time, dtype=float)[keep]
    period = float(load_values(None, flight)['mpc.sample_period'])
    return {'steady_rms_d': summary['steady_rms_d_m'],
            'steady_roll_rate': math.degrees(summary['steady_roll_rate_rms_rad_s']),
            'mpc_share': 100.0 * summary['mpc_share'],
            'capture_time': summary['capture_time_s'],
            'judged_d': summary['judged_d'], 'ticks': summary['ticks'],
            'duration': summary['duration_s'],
            'latency_median': summary['latency_median_s'],
            'latency_p99': summary['latency_p99_s'],
            # the host's starvation: tick intervals longer than 1.2 periods
            'gaps': int(np.sum(np.diff(times) > 1.2 * period))}


def headless_setup(plant, command_delay=0.0, driver_tick=0.0, budget_mode='wall_clock'):
    """Return the Setup of a plant's case (the nodes' loader, the same files)."""
    from kite_mpc.evaluation import scenarios as sc
    setup = sc.load_setup(case_files(plant), command_delay=command_delay,
                          driver_tick=driver_tick)
    return replace(setup, budget_mode=budget_mode)


def headless_controller(setup, mode):
    """Return the adapter of ``mpc.mode`` ``mode`` with the files' mpc.cost."""
    from kite_mpc.evaluation import controllers as ctl
    if mode == 'guidance':
        return ctl.make_controller('guidance', setup.kite, setup.lookahead,
                                   setup.sample_period, None)
    name = {cost: n for n, cost in ctl.MPC_COSTS.items()}[setup.mpc.cost]
    return ctl.make_controller(name, setup.kite, setup.lookahead, setup.sample_period,
                               ctl.tick_budget(setup.budget_mode, setup.budget),
                               replace(setup.mpc, mode=mode), setup.fixed_l1)


def headless_flight(setup, plant, mode, seed, duration, controller=None):
    """Fly a case headless (scenarios.simulate); return its figures dict."""
    from kite_mpc.evaluation import metrics as mt
    from kite_mpc.evaluation import scenarios as sc
    scenario = sc.scenarios_by_name([PLANTS[plant][1]], duration=duration)[0]
    own = controller is None
    controller = controller or headless_controller(setup, mode)
    try:
        tr = sc.simulate(setup, scenario, controller, seed)
    finally:
        if own:
            controller.close()
    m = mt.run_metrics(tr, setup.lookahead, setup.budget, setup.capture,
                       uses_mpc=mode != 'guidance')
    return {'steady_rms_d': m.steady_rms_d,
            'steady_roll_rate': math.degrees(m.steady_rms_roll_rate),
            'mpc_share': 100.0 * m.mpc_share if mode != 'guidance' else 0.0,
            'capture_time': m.capture_time, 'judged_d': 'true', 'ticks': m.ticks,
            'duration': m.duration}


def spread(values):
    """Return (mean, sample standard deviation) of finite ``values`` (nan if < 2)."""
    v = [x for x in values if math.isfinite(x)]
    if not v:
        return math.nan, math.nan
    return statistics.fmean(v), (statistics.stdev(v) if len(v) > 1 else math.nan)


def _ratio(a, b):
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0.0 else math.nan


def run_case(plant, mode, args, folder):
    """Fly one case both ways; return its record (dict)."""
    record = {'case': f'{plant}:{mode}', 'plant': plant, 'mode': mode, 'seed': args.seed,
              'duration': args.duration, 'files': case_files(plant), 'nodes': [],
              'headless': None, 'headless_seeds': {}, 'loop_timing': None}
    for r in range(args.repeats):
        t0 = time.monotonic()
        fig, bag_path = node_flight(plant, mode, args.seed, args.duration, folder,
                                    f'{plant}_{mode}_seed{args.seed}_run{r}')
        fig['wall_s'] = time.monotonic() - t0
        if fig['duration'] < args.duration - 1.0:
            print(f"  nodes run {r}: only {fig['duration']:.1f} s from the first command "
                  '(a start-up longer than STARTUP)', file=sys.stderr)
        record['nodes'].append(fig)
        if r == 0:
            first_bag = bag_path
        print(f'  nodes run {r}: ' + _line(fig), file=sys.stderr, flush=True)
    setup = headless_setup(plant, budget_mode=args.budget_mode)
    controller = headless_controller(setup, mode)
    try:
        for seed in sorted({args.seed} | set(range(1, args.seeds + 1))):
            fig = headless_flight(setup, plant, mode, seed, args.duration, controller)
            record['headless_seeds'][seed] = fig
            print(f'  headless seed {seed}: ' + _line(fig), file=sys.stderr, flush=True)
    finally:
        controller.close()
    record['headless'] = record['headless_seeds'][args.seed]
    if args.loop_timing and record['nodes']:
        from kite_mpc.evaluation import run_bag
        delay, tick = run_bag.bag_timing(str(first_bag))
        timed = headless_setup(plant, delay, tick, args.budget_mode)
        fig = headless_flight(timed, plant, mode, args.seed, args.duration)
        fig.update(command_delay=delay, driver_tick=tick)
        record['loop_timing'] = fig
        print(f'  headless, loop timing {1e3 * delay:.1f} ms / {1e3 * tick:.1f} ms: '
              + _line(fig), file=sys.stderr, flush=True)
    return record


def _line(fig):
    text = (f"d {fig['steady_rms_d']:.3f} m, rate {fig['steady_roll_rate']:.1f} deg/s, "
            f"MPC {fig['mpc_share']:.0f} %, captured {fig['capture_time']:.2f} s")
    if 'gaps' in fig:
        text += (f", latency median {1e3 * fig['latency_median']:.1f} ms, "
                 f"{fig['gaps']} tick gaps > 1.2 periods")
    return text


def table(records):
    """Return the records side by side as markdown text."""
    rows = ['| case | figure | nodes (mean +- sd of runs) | headless seed | nodes / headless '
            '| headless seeds mean +- sd | headless, loop timing |',
            '|---|---|---|---|---|---|---|']
    for rec in records:
        for key in FIGURES:
            n_mean, n_sd = spread([f[key] for f in rec['nodes']])
            h = rec['headless'][key]
            s_mean, s_sd = spread([f[key] for f in rec['headless_seeds'].values()])
            lt = rec['loop_timing'][key] if rec['loop_timing'] else math.nan
            rows.append(f"| {rec['case']} | {key} | {n_mean:.3f} +- {n_sd:.3f} | {h:.3f} | "
                        f'{_ratio(n_mean, h):.3f} | {s_mean:.3f} +- {s_sd:.3f} | {lt:.3f} |')
    by_plant = {(r['plant'], r['mode']): r for r in records}
    for (plant, mode), rec in by_plant.items():
        base = by_plant.get((plant, 'guidance'))
        if mode == 'guidance' or base is None:
            continue
        n = _ratio(spread([f['steady_rms_d'] for f in rec['nodes']])[0],
                   spread([f['steady_rms_d'] for f in base['nodes']])[0])
        h = _ratio(rec['headless']['steady_rms_d'], base['headless']['steady_rms_d'])
        rows.append(f"| {rec['case']} | MPC/K_GL steady RMS d | {n:.3f} | {h:.3f} | "
                    f'{_ratio(n, h):.3f} | | |')
    return '\n'.join(rows)


def main(argv=None):
    """Run the benchmark; return the exit code."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--cases', nargs='+', default=list(DEFAULT_CASES), metavar='PLANT:MODE')
    p.add_argument('--duration', type=float, default=60.0, help='[s] of each flight')
    p.add_argument('--seed', type=int, default=1, help='seed of both flights')
    p.add_argument('--repeats', type=int, default=1, help='node flights per case')
    p.add_argument('--seeds', type=int, default=1,
                   help='also fly seeds 1..N headless (the seed-to-seed spread)')
    p.add_argument('--loop-timing', action='store_true',
                   help='also fly headless with the first node flight\'s bag timing')
    p.add_argument('--budget-mode', default='wall_clock',
                   choices=('wall_clock', 'deterministic'))
    p.add_argument('--files', nargs='+', default=[], metavar='YAML',
                   help='parameter files read after each case\'s own, by the nodes and '
                        'headless alike (e.g. the profile identify wrote)')
    p.add_argument('--out', default=None, help='folder for bags and logs (default: temporary)')
    p.add_argument('--json', default=None, help='write the records here')
    args = p.parse_args(argv)
    try:
        cases = [parse_case(c) for c in args.cases]
    except ValueError as err:
        p.error(str(err))
    if args.repeats < 1 or args.seeds < 1 or not args.duration > 0.0:
        p.error('--repeats and --seeds must be >= 1, --duration > 0')
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    EXTRA_FILES[:] = [str(Path(f).resolve()) for f in args.files]
    folder = Path(args.out or tempfile.mkdtemp(prefix='kite_mpc_parity_'))
    folder.mkdir(parents=True, exist_ok=True)
    print(f'parity: {len(cases)} case(s), {args.duration:g} s, seed {args.seed}, '
          f'{args.repeats} node flight(s) each; load {os.getloadavg()[0]:.2f}; {folder}',
          file=sys.stderr, flush=True)
    records = []
    for plant, mode in cases:
        print(f'{plant}:{mode}', file=sys.stderr, flush=True)
        records.append(run_case(plant, mode, args, folder))
    print(table(records))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(records, indent=1, default=str))
    return 0


if __name__ == '__main__':
    sys.exit(main())
