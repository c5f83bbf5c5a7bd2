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
The model-mismatch monitor on plants that are and are not the MPC's model (issue 23 item 3).

For each case (a scenario of the evaluation, optionally with a kite that is not the one
the controllers believe, or a command delay) three laws fly the same seeds, every one an
:class:`kite_mpc.mpc.MpcController` of the shipped configuration on top of the same K_GL:

* ``guidance``: mode 'guidance' (K_GL every tick; the monitor judges the model's
  prediction of K_GL),
* ``mpc``: mode 'mpc' (today's MPC; the monitor only reports),
* ``auto``: mode 'auto' (the shipped: the MPC under the monitor).

Printed per case and law: steady RMS d [m] (true state, t >= --steady s; mean and spread
over the seeds), the ratio to K_GL's, the steady RMS roll-command rate ratio, the share
of MPC commands, the monitor's trips / returns, and its mismatch statistic over the
steady window (median and 95th percentile; the bound is mpc.monitor_bound; for the
``guidance`` law the model's error for K_GL's commands, the monitor's reference).

Run: ``. scripts/env.sh && nice -n 5 python benchmarks/monitor_plants.py --seeds 3``
(``--cases``, ``--duration``, ``--set mpc.monitor_bound=0.2`` for other values).
"""

import argparse
from dataclasses import replace
import math
import time

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import scenarios as sc

#: case -> (scenario, config overlay ('' = the shipped YAML), plant kite changes, delay [s])
CASES = {
    'paper': ('eight_paper', '', {}, 0.0),
    'realistic': ('eight_realistic', '', {}, 0.0),
    'realistic_profile': ('eight_realistic', 'realistic_kite.yaml', {}, 0.0),
    'delay': ('eight_realistic', '', {}, 0.05),
    'heavy': ('eight_realistic', '', {'mass': 2.0}, 0.0),
    'light': ('eight_realistic', '', {'mass': 0.5}, 0.0),
    'low_lift': ('eight_realistic', '', {'lift_coefficient': 0.5}, 0.0),
    'dynamic': ('eight_dynamic', '', {}, 0.0),
    'dynamic_profile': ('eight_dynamic', 'realistic_kite.yaml', {}, 0.0),
}
LAWS = ('guidance', 'mpc', 'auto')


class Recording:
    """An MPC adapter that also records the monitor's mismatch and verdict every tick."""

    def __init__(self, adapter):
        self.adapter = adapter
        self.name = adapter.name
        self.uses_mpc = True
        self.mismatch, self.tripped = [], []

    def reset(self):
        self.adapter.reset()
        self.mismatch, self.tripped = [], []

    def close(self):
        self.adapter.close()

    def command(self, obs):
        dec = self.adapter.command(obs)
        mon = self.adapter._mpc.monitor
        # the MPC's prediction error; K_GL's (the reference) when only K_GL flies
        self.mismatch.append(mon.reference if self.adapter.params.mode == 'guidance'
                             else mon.mismatch)
        self.tripped.append(mon.tripped)
        return dec

    @property
    def monitor(self):
        return self.adapter._mpc.monitor


def config_path(name):
    """Return the path of a partial config file of the package's config/ ('' for none)."""
    if not name:
        return None
    return str(sc.Path(sc.default_config_file()).parent / name)


def parse_sets(items):
    """Return {MpcParams field: value} from 'mpc.field=value' strings."""
    out = {}
    for item in items or ():
        key, _, value = item.partition('=')
        field = key.split('.', 1)[1] if key.startswith('mpc.') else key
        for kind in (int, float):
            try:
                value = kind(value)
                break
            except ValueError:
                continue
        out[field] = value
    return out


def run_case(case, seeds, duration, steady, sets, lookahead=None, laws=LAWS):
    """Fly the laws on one case; return {law: dict of per-seed arrays}."""
    scenario_name, overlay, kite_changes, delay = CASES[case]
    setup = sc.load_setup(config_path(overlay), command_delay=delay)
    if lookahead:
        setup = replace(setup, guidance=replace(setup.guidance, lookahead=float(lookahead)))
    setup = replace(setup, mpc=replace(setup.mpc, **sets))
    scenario = sc.scenarios_by_name([scenario_name], duration=duration)[0]
    plant_kite = replace(setup.kite, **{k: getattr(setup.kite, k) * f
                                        for k, f in kite_changes.items()})
    original = sc.make_plant
    sc.make_plant = lambda pp, kite: original(pp, plant_kite)   # the kite is not the model
    seed_list = list(range(1, seeds + 1)) if scenario.fidelity != 'paper' else [1]
    out = {}
    try:
        for law in laws:
            adapter = ctl.MpcAdapter('mpc_strict', replace(setup.mpc, mode=law), setup.kite,
                                     setup.lookahead, setup.sample_period, setup.budget)
            rec = Recording(adapter)
            rows = {k: [] for k in ('rms_d', 'rate', 'share', 'trips', 'returns', 'm50',
                                    'm95', 'failed')}
            try:
                for seed in seed_list:
                    tr = sc.simulate(setup, scenario, rec, seed=seed)
                    t = np.asarray(tr.time)
                    w = t >= steady
                    d = np.asarray(tr.d_true, dtype=float)
                    roll = np.asarray(tr.roll_cmd, dtype=float)
                    rate = np.diff(roll) / np.diff(t)
                    m = np.asarray(rec.mismatch, dtype=float)[w[:len(rec.mismatch)]]
                    m = m[np.isfinite(m)]
                    rows['rms_d'].append(math.sqrt(np.nanmean(d[w] ** 2)))
                    rows['rate'].append(math.sqrt(np.mean(rate[w[1:]] ** 2)))
                    rows['share'].append(float(np.mean(tr.law[w] == 'mpc')))
                    rows['trips'].append(rec.monitor.trips)
                    rows['returns'].append(rec.monitor.returns)
                    rows['m50'].append(np.median(m) if m.size else math.nan)
                    rows['m95'].append(np.percentile(m, 95) if m.size else math.nan)
                    rows['failed'].append(bool(tr.meta.get('failure')))
            finally:
                rec.close()
            out[law] = {k: np.array(v, dtype=float) for k, v in rows.items()}
    finally:
        sc.make_plant = original
    return out


def report(case, res):
    """Print one case's table."""
    base = next(iter(res.values()))
    print(f'\n## {case}  ({CASES[case][0]}, overlay {CASES[case][1] or "-"}, plant kite '
          f'{CASES[case][2] or "as believed"}, delay {CASES[case][3]:g} s)')
    print('| law | steady RMS d [m] | / K_GL | rate / K_GL | MPC out | trips | returns '
          '| mismatch p50 | p95 |')
    print('|---|---:|---:|---:|---:|---:|---:|---:|---:|')
    for law, r in res.items():
        ratio = r['rms_d'] / base['rms_d']
        rate = r['rate'] / base['rate']
        print(f"| {law} | {r['rms_d'].mean():.3f} +- {r['rms_d'].std():.3f} | "
              f"{ratio.mean():.2f} ({ratio.min():.2f}-{ratio.max():.2f}) | {rate.mean():.2f} | "
              f"{100 * r['share'].mean():.0f} % | {r['trips'].mean():.1f} | "
              f"{r['returns'].mean():.1f} | {np.nanmean(r['m50']):.3f} | "
              f"{np.nanmean(r['m95']):.3f} |" + (' FAILED RUNS' if r['failed'].any() else ''))


def main(argv=None):
    """Run the cases; print a markdown table per case."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--cases', default=','.join(CASES),
                    help=f'comma separated, of {", ".join(CASES)}')
    ap.add_argument('--seeds', type=int, default=2, help='seeds 1..n (noisy plants)')
    ap.add_argument('--duration', type=float, default=40.0, help='[s] simulated per run')
    ap.add_argument('--steady', type=float, default=10.0, help='[s] steady window from')
    ap.add_argument('--set', action='append', help='mpc.FIELD=VALUE over the YAML')
    ap.add_argument('--l0', default='', help='[m] comma separated L0 values (default: the '
                    "config's); each case flies at each")
    ap.add_argument('--laws', default=','.join(LAWS), help='comma separated, of ' +
                    ', '.join(LAWS) + ' (the first is the reference)')
    args = ap.parse_args(argv)
    sets = parse_sets(args.set)
    print(f'# monitor_plants: seeds {args.seeds}, {args.duration:g} s, steady t >= '
          f'{args.steady:g} s, overrides {sets or "none"}')
    t0 = time.monotonic()
    for case in args.cases.split(','):
        for l0 in (args.l0.split(',') if args.l0 else [None]):
            if l0:
                print(f'\n# L0 = {l0} m')
            report(case, run_case(case, args.seeds, args.duration, args.steady, sets,
                                  l0 and float(l0), tuple(args.laws.split(','))))
    print(f'\nwall time {time.monotonic() - t0:.0f} s')


if __name__ == '__main__':
    main()
