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
The tables of ``evaluate``: results and domain-of-attraction rows, Markdown and CSV.

One row per (scenario, controller) with the metrics of :mod:`kite_mpc.evaluation.metrics`
in the units of :data:`TABLE_COLUMNS`.
"""

import csv
import math

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt

TABLE_COLUMNS = (
    ('scenario', 'scenario', '{}'),
    ('controller', 'controller', '{}'),
    ('objective', 'J', '{:.1f}'),
    ('objective_vs_guidance', 'J vs K_GL [%]', '{:+.1f}'),
    ('capture_time', 't_capture [s]', '{:.2f}'),
    ('rms_d', 'RMS d [m]', '{:.3f}'),
    ('steady_rms_d', 'steady RMS d [m]', '{:.3f}'),
    ('max_d', 'max d [m]', '{:.3f}'),
    ('rms_roll', 'RMS roll [deg]', '{:.2f}'),
    ('rms_roll_rate', 'RMS roll rate [deg/s]', '{:.1f}'),
    ('steady_rms_roll_rate', 'steady RMS roll rate [deg/s]', '{:.1f}'),
    ('mpc_share', 'MPC out [%]', '{:.1f}'),
    ('step_median', 'step median [ms]', '{:.2f}'),
    ('step_p99', 'step p99 [ms]', '{:.2f}'),
    ('late_share', 'steps > deadline [%]', '{:.1f}'),
    ('fallbacks', 'fallbacks (ticks)', '{}'),
)


def table_rows(result, setup, settle=mt.SETTLE):
    """Return the results table as a list of dicts (physical units as in TABLE_COLUMNS)."""
    rows = []
    for s in result['scenarios']:
        base = None
        if (s.name, 'guidance') in result['runs']:
            base = mt.run_metrics(result['runs'][(s.name, 'guidance')], setup.lookahead,
                                  setup.budget, setup.capture).objective
        for n in result['controllers']:
            tr = result['runs'][(s.name, n)]
            r = mt.run_metrics(tr, setup.lookahead, setup.budget, setup.capture,
                               uses_mpc=n in ctl.MPC_COSTS, settle=settle)
            rel = 100.0 * (r.objective - base) / base if base and math.isfinite(base) \
                else math.nan
            rows.append(dict(
                scenario=s.name, controller=n, objective=r.objective,
                objective_vs_guidance=rel, capture_time=r.capture_time, rms_d=r.rms_d,
                max_d=r.max_d, rms_roll=math.degrees(r.rms_roll), steady_rms_d=r.steady_rms_d,
                rms_roll_rate=math.degrees(r.rms_roll_rate), mpc_share=100.0 * r.mpc_share,
                steady_rms_roll_rate=math.degrees(r.steady_rms_roll_rate),
                step_median=1e3 * r.step_median, step_p99=1e3 * r.step_p99,
                late_share=100.0 * r.late_share,
                fallbacks=' '.join(f'{k}:{v}' for k, v in r.fallbacks) or '-',
                left_domain=bool(tr.meta.get('at_edge', False))))
    return rows


def format_cell(value, fmt):
    """Return ``value`` formatted with ``fmt``, '-' for NaN and inf."""
    if isinstance(value, float) and not math.isfinite(value):
        return '-'
    return fmt.format(value)


def markdown_table(rows):
    """
    Return the rows as a GitHub Markdown table.

    '-' marks what does not apply; t_capture says 'never' for a run that did not capture,
    and its J is left out ('-'): it would only say where the run was cut off.
    """
    head = '| ' + ' | '.join(h for _, h, _ in TABLE_COLUMNS) + ' |'
    rule = '|' + '|'.join('---' if k in ('scenario', 'controller', 'fallbacks') else '---:'
                          for k, _, _ in TABLE_COLUMNS) + '|'
    lines = [head, rule]
    for r in rows:
        shown = dict(r)
        if not math.isfinite(r['capture_time']):
            shown.update(objective=math.nan, objective_vs_guidance=math.nan)
        cells = [format_cell(shown[k], f) for k, _, f in TABLE_COLUMNS]
        if not math.isfinite(r['capture_time']):
            cells[[k for k, _, _ in TABLE_COLUMNS].index('capture_time')] = 'never'
        lines.append('| ' + ' | '.join(cells) + ' |')
    return '\n'.join(lines)


def doa_rows(result):
    """Return per-controller domain-of-attraction summaries."""
    grid, times = result['doa']
    rows = []
    every = np.all([np.isfinite(t) for t in times.values()], axis=0)
    for n, t in times.items():
        ok = np.isfinite(t)
        rows.append(dict(controller=n, captured=int(ok.sum()), cells=int(t.size),
                         mean_time=float(np.mean(t[every])) if every.any() else math.nan,
                         max_time=float(np.max(t[ok])) if ok.any() else math.nan))
    return rows


def doa_markdown(rows, grid):
    """Return the domain-of-attraction summary as a Markdown table."""
    lines = [f'| controller | captured cells (of {rows[0]["cells"]}) | mean t_capture '
             f'where all capture [s] | max t_capture [s] |', '|---|---:|---:|---:|']
    for r in rows:
        lines.append(f"| {r['controller']} | {r['captured']} | "
                     f"{format_cell(r['mean_time'], '{:.2f}')} | "
                     f"{format_cell(r['max_time'], '{:.2f}')} |")
    return '\n'.join(lines)


def write_results_csv(rows, filename):
    """Write the results table (:func:`table_rows`) as CSV; return ``filename``."""
    with open(filename, 'w', newline='') as handle:
        keys = [k for k, _, _ in TABLE_COLUMNS] + ['left_domain']
        w = csv.DictWriter(handle, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in keys})
    return filename


def write_doa_csv(result, filename):
    """Write the capture time of every grid cell and controller as CSV; return ``filename``."""
    grid, times = result['doa']
    with open(filename, 'w', newline='') as handle:
        w = csv.writer(handle)
        w.writerow(['d0_m', 'eta0_deg'] + [f'{n}_capture_s' for n in times])
        for i, eta in enumerate(grid.eta_values):
            for j, d in enumerate(grid.d_values):
                w.writerow([d, math.degrees(eta)] + [times[n][i, j] for n in times])
    return filename
