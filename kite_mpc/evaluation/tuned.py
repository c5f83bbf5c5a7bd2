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
The comparison of every controller with the best-tuned guidance law (``evaluate --l0-sweep``).

K_GL is flown at every L0 of the sweep and the best L0 per scenario chosen; the other
controllers fly on top of the law at the config's L0 and at that best L0 (over seeds).
"""

import csv
from dataclasses import replace
import math
from pathlib import Path
import time

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.runner import evaluate
from kite_mpc.evaluation.tables import format_cell

#: metrics of the tuned comparison: (RunMetrics field, header, format, scale)
TUNED_METRICS = (
    ('objective', 'J', '{:.0f}', 1.0),
    ('capture_time', 't_capture [s]', '{:.2f}', 1.0),
    ('rms_d', 'RMS d after capture [m]', '{:.3f}', 1.0),
    ('steady_rms_d', 'steady RMS d [m]', '{:.3f}', 1.0),
    ('rms_roll_rate', 'RMS roll rate [deg/s]', '{:.1f}', 180.0 / math.pi),
    ('steady_rms_roll_rate', 'steady RMS roll rate [deg/s]', '{:.1f}', 180.0 / math.pi),
    ('mpc_share', 'MPC out [%]', '{:.0f}', 100.0),
    ('step_p99', 'step p99 [ms]', '{:.2f}', 1e3),
    ('late_share', 'steps > deadline [%]', '{:.2f}', 100.0),
)


def with_lookahead(setup, lookahead):
    """Return ``setup`` with the guidance law's (and so the MPC's) L0 set to ``lookahead`` [m]."""
    return replace(setup, guidance=replace(setup.guidance, lookahead=float(lookahead)))


def tuned_comparison(setup, scenario_names, controller_names, lookaheads, seeds=1,
                     quick=False, jobs=1, settle=mt.SETTLE, duration=None,
                     progress_stream=None):
    """
    Compare every controller with the best-tuned guidance law; return a dict.

    K_GL is flown at every L0 of ``lookaheads`` [m]; its best L0 per scenario is the one
    with the lowest mean steady-state RMS d among those that capture on every seed.  The
    other controllers fly on top of the law at the config's L0 and at that best L0.
    Realistic scenarios run seeds 1..``seeds``, the deterministic paper plant seed 1.
    J is always the paper's measure at the config's L0 (``setup.lookahead``).

    Keys: 'rows' (list of dicts, one per scenario, controller and L0: mean and std of
    each metric of :data:`TUNED_METRICS`, n, best_l0 and the ratios to the best K_GL),
    'best' {scenario: best L0}, 'seeds', 'settle', 'stated_l0', 'wall_time'.
    """
    start = time.monotonic()
    scenarios = sc.scenarios_by_name(scenario_names, quick, duration)
    stated = setup.lookahead
    seed_list = {s.name: (list(range(1, int(seeds) + 1)) if s.fidelity in sc.NOISY_FIDELITIES
                          else [1])
                 for s in scenarios}
    metrics = {}     # (scenario, controller, L0) -> [RunMetrics per seed]

    def fly(names, l0, chosen):
        by_seed = {}
        for s in chosen:
            for seed in seed_list[s.name]:
                by_seed.setdefault(seed, []).append(s.name)
        for seed, scen in sorted(by_seed.items()):
            res = evaluate(with_lookahead(setup, l0), scen, names, seed, quick, jobs,
                           doa=False, duration=duration, progress_stream=progress_stream)
            for (sname, n), tr in res['runs'].items():
                metrics.setdefault((sname, n, float(l0)), []).append(mt.run_metrics(
                    tr, stated, setup.budget, setup.capture, uses_mpc=n in ctl.MPC_COSTS,
                    settle=settle))

    sweep = sorted({float(x) for x in lookaheads} | {float(stated)})
    for l0 in sweep:
        fly(['guidance'], l0, scenarios)
    best = {}
    for s in scenarios:
        def score(l0):
            runs = metrics[(s.name, 'guidance', l0)]
            if not all(r.captured and math.isfinite(r.steady_rms_d) for r in runs):
                return math.inf
            return float(np.mean([r.steady_rms_d for r in runs]))
        best[s.name] = min(sweep, key=score)
    others = [n for n in controller_names if n != 'guidance']
    if others:
        for l0 in sorted({float(stated)} | set(best.values())):
            chosen = [s for s in scenarios if l0 in (float(stated), best[s.name])]
            fly(others, l0, chosen)
    rows = []
    for s in scenarios:
        ref = _summary(metrics[(s.name, 'guidance', best[s.name])])
        keys = sorted((k for k in metrics if k[0] == s.name),
                      key=lambda k: (k[1] != 'guidance', k[1], k[2]))
        for key in keys:
            row = dict(scenario=s.name, controller=key[1], lookahead=key[2],
                       best_l0=best[s.name], **_summary(metrics[key]))
            gl_same = _summary(metrics[(s.name, 'guidance', key[2])])
            row['steady_d_vs_best_gl'] = _ratio(row['steady_rms_d'], ref['steady_rms_d'])
            row['roll_rate_vs_best_gl'] = _ratio(row['rms_roll_rate'], ref['rms_roll_rate'])
            row['steady_roll_rate_vs_best_gl'] = _ratio(row['steady_rms_roll_rate'],
                                                        ref['steady_rms_roll_rate'])
            row['capture_vs_best_gl'] = _ratio(row['capture_time'], ref['capture_time'])
            row['j_vs_gl_same_l0'] = _ratio(row['objective'], gl_same['objective'])
            rows.append(row)
    return dict(rows=rows, best=best, seeds=int(seeds), settle=float(settle),
                stated_l0=float(stated), wall_time=time.monotonic() - start)


def _summary(runs):
    """Return mean, std (over seeds, ddof 1; 0 for one run), n and captured of metrics."""
    out = dict(n=len(runs), captured=sum(bool(r.captured) for r in runs))
    for key, _, _, _ in TUNED_METRICS:
        x = np.array([getattr(r, key) for r in runs], dtype=float)
        out[key] = float(np.mean(x)) if x.size and np.all(np.isfinite(x)) else math.nan
        out[key + '_std'] = (float(np.std(x, ddof=1)) if x.size > 1 else 0.0) \
            if math.isfinite(out[key]) else math.nan
    return out


def _ratio(a, b):
    return a / b if math.isfinite(a) and math.isfinite(b) and b != 0.0 else math.nan


def tuned_markdown(tuned):
    """Return the tuned comparison as Markdown: one table, mean ± std over the seeds."""
    heads = ['scenario', 'controller', 'L0 [m]', 'seeds (captured)']
    heads += [h for _, h, _, _ in TUNED_METRICS]
    heads += ['steady d / best K_GL', 'roll rate / best K_GL', 'steady roll rate / best K_GL',
              't_capture / best K_GL', 'J / J_GL (same L0)']
    lines = ['| ' + ' | '.join(heads) + ' |',
             '|' + '|'.join(['---'] * 2 + ['---:'] * (len(heads) - 2)) + '|']
    for r in tuned['rows']:
        mark = ' (best)' if r['controller'] == 'guidance' and r['lookahead'] == r['best_l0'] \
            else ''
        cells = [r['scenario'], r['controller'] + mark, f"{r['lookahead']:g}",
                 f"{r['n']} ({r['captured']})"]
        for key, _, fmt, scale in TUNED_METRICS:
            m, sd = r[key], r[key + '_std']
            if not math.isfinite(m):
                cells.append('-')
            elif r['n'] > 1:
                cells.append(fmt.format(m * scale) + ' ± ' + fmt.format(sd * scale))
            else:
                cells.append(fmt.format(m * scale))
        for key in ('steady_d_vs_best_gl', 'roll_rate_vs_best_gl', 'steady_roll_rate_vs_best_gl',
                    'capture_vs_best_gl', 'j_vs_gl_same_l0'):
            cells.append(format_cell(r[key], '{:.2f}'))
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def tuned_preamble(tuned):
    """Return the sentence that states how the tuned comparison was made."""
    swept = {r['lookahead'] for r in tuned['rows'] if r['controller'] == 'guidance'}
    l0s = ', '.join(f'{x:g}' for x in sorted(swept))
    best = ', '.join(f'{k} {v:g} m' for k, v in tuned['best'].items())
    return (f'K_GL flown at L0 = {l0s} m; best L0 per scenario (lowest mean steady-state '
            f'RMS d among the L0 that capture on every seed): {best}. Realistic scenarios: '
            f'seeds 1..{tuned["seeds"]}, mean ± standard deviation (paper plant: seed 1, '
            f'deterministic); J at the stated L0 = {tuned["stated_l0"]:g} m in every row; '
            f'steady state: t >= t_capture + {tuned["settle"]:g} s; ratios are of the '
            f'means.\n')


def write_tuned(tuned, out_dir):
    """Write tuned.csv; return its path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    keys = list(tuned['rows'][0].keys()) if tuned['rows'] else ['scenario']
    with open(out / 'tuned.csv', 'w', newline='') as handle:
        w = csv.DictWriter(handle, fieldnames=keys)
        w.writeheader()
        for r in tuned['rows']:
            w.writerow(r)
    return out / 'tuned.csv'
