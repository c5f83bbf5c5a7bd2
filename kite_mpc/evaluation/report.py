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
``evaluate report OUT``: the tables and figures of a campaign, made from its store alone.

Per (case, scenario): K_GL's best L0 (:func:`kite_mpc.evaluation.store.best_lookahead`)
and, for every other controller flown on top of it, the ratios of the means over the
seeds, controller / best K_GL, of the steady-state RMS d and of the steady-state RMS
roll-command rate. Their distribution over the cases (min, p10, median, p90, max and the
shares against issue 23's targets: d ratio <= 0.8, > 1.05; roll-rate ratio <= 1.2) is
printed and written to ``report.md``, each case to ``ratios.csv``, the worst cases with
their overlays to ``report.md``, and the figures ``ratio_distribution.png`` (empirical
distribution functions) and ``ratio_vs_parameters.png`` (the d ratio against each
sampled parameter). Without an L0 sweep the reference is K_GL at the same L0. With a
domain-of-attraction grid (``doa:``), the captured cells per case and controller and the
maps ``doa_case<i>.png`` of the first cases.
"""

import argparse
import csv
import json
import math
from pathlib import Path
import sys

from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FixedLocator, FuncFormatter, NullFormatter
import numpy as np

from kite_mpc.evaluation.figures import COLORS, LABELS
from kite_mpc.evaluation.store import best_lookahead, metric, PLAN_FILE, Store

#: (store metric, column of ratios.csv) of the two ratios the report is about
RATIOS = (('steady_rms_d', 'steady_d_ratio'), ('steady_rms_roll_rate', 'steady_roll_rate_ratio'))
#: issue 23 item 4's targets: (column, comparison, bound)
TARGETS = (('steady_d_ratio', '<=', 0.8), ('steady_d_ratio', '>', 1.05),
           ('steady_roll_rate_ratio', '<=', 1.2))
#: the columns of a distribution (:func:`distribution`) in the tables
QUANTILES = ('min', 'p10', 'median', 'p90', 'max')
#: ticks of the (logarithmic) ratio axes
RATIO_TICKS = (0.1, 0.2, 0.3, 0.5, 0.8, 1.0, 1.2, 1.5, 2.0, 3.0, 5.0, 10.0)
#: cases whose domain-of-attraction map is drawn
DOA_FIGURES = 4
#: cases shown in the worst-cases table
WORST = 5


def load(out):
    """Return (plan dict, {key: row}) of a campaign folder; raise ValueError if none."""
    out = Path(out)
    plan_file = out / PLAN_FILE
    if not plan_file.is_file():
        raise ValueError(f'{out} holds no campaign ({PLAN_FILE} missing)')
    plan = json.loads(plan_file.read_text())['plan']
    return plan, Store(out).load()


def _mean(rows, name):
    x = [metric(r, name) for r in rows]
    return float(np.mean(x)) if x and all(math.isfinite(v) for v in x) else math.nan


def case_rows(plan, rows):
    """
    Return one dict per (case, scenario, controller other than K_GL) with the ratios.

    Keys: case, scenario, controller, best_l0, seeds (ok rows), gl_steady_rms_d,
    gl_steady_rms_roll_rate, steady_rms_d, steady_rms_roll_rate, the ratios of
    :data:`RATIOS`, and the overlay's values (``param:<name>``).
    """
    ok = [r for r in rows.values() if r.get('status') == 'ok' and r.get('phase') != 'doa']
    tuned = bool(plan['campaign']['l0_sweep'])
    overlays = {c['case']: c['overlay'] for c in plan['cases']}
    groups = {}
    for r in ok:
        groups.setdefault((r['case'], r['scenario']), []).append(r)
    out = []
    for (case, scen), rs in sorted(groups.items()):
        sweep = {}
        for r in rs:
            if r['controller'] == 'guidance' and (r.get('phase') == 'sweep' or not tuned):
                sweep.setdefault(float(r['lookahead']), []).append(r)
        by = {}
        for r in rs:
            if r['controller'] != 'guidance':
                by.setdefault((r['controller'], float(r['lookahead'])), []).append(r)
        for (name, l0), runs in sorted(by.items()):
            best = best_lookahead(sweep) if tuned and sweep else l0
            ref = sweep.get(best, [])
            row = dict(case=case, scenario=scen, controller=name, lookahead=l0, best_l0=best,
                       seeds=len(runs), gl_seeds=len(ref),
                       captured=sum(bool((r['metrics'] or {}).get('captured')) for r in runs),
                       gl_captured=sum(bool((r['metrics'] or {}).get('captured')) for r in ref))
            for m, col in RATIOS:
                row['gl_' + m] = _mean(ref, m)
                row[m] = _mean(runs, m)
                a, b = row[m], row['gl_' + m]
                row[col] = a / b if math.isfinite(a) and math.isfinite(b) and b > 0 else math.nan
            for k, v in sorted(overlays.get(case, {}).items()):
                row['param:' + k] = v
            out.append(row)
    return out


def distribution(values):
    """Return n, min, p10, median, p90, max of the finite ``values`` (NaN if none)."""
    x = np.asarray([v for v in values if math.isfinite(v)], dtype=float)
    if not x.size:
        return dict(n=0, min=math.nan, p10=math.nan, median=math.nan, p90=math.nan,
                    max=math.nan)
    return dict(n=int(x.size), min=float(x.min()), p10=float(np.percentile(x, 10)),
                median=float(np.median(x)), p90=float(np.percentile(x, 90)),
                max=float(x.max()))


def _share(values, op, bound):
    x = [v for v in values if math.isfinite(v)]
    if not x:
        return math.nan
    hit = [v <= bound if op == '<=' else v > bound for v in x]
    return float(np.mean(hit))


def _fmt(v, f='{:.3f}'):
    if isinstance(v, float) and not math.isfinite(v):
        return '-'
    return f.format(v) if isinstance(v, (int, float)) else str(v)


def summary_markdown(plan, rows, cases):
    """Return report.md: the campaign, the counts, the distributions and the worst cases."""
    c = plan['campaign']
    errors = [r for r in rows.values() if r.get('status') != 'ok']
    modes = sorted({str(r.get('mode')) for r in rows.values()})
    lines = [f"# Campaign {c['name']}\n",
             f"{len(rows)} of {plan['total']} runs in the store ({len(errors)} errors); "
             f"budget mode {', '.join(modes) or c['mode']}; scenarios "
             f"{', '.join(c['scenarios'])}; controllers {', '.join(c['controllers'])}; "
             f"seeds {', '.join(str(s) for s in c['seeds'])}; "
             + (f"K_GL's L0 swept over {', '.join(f'{x:g}' for x in c['l0_sweep'])} m per case, "
                f"the others on top of the best (lowest mean steady RMS d among the L0 that "
                f"capture on every seed)" if c['l0_sweep'] else "every controller at the "
                "config's L0") + f"; steady state t >= t_capture + {c['settle']:g} s; "
             f"{len(plan['cases'])} case(s), campaign seed {c['seed']}"
             + (f", base file {c['config']}" if c['config'] else '') + '.\n']
    if c['parameters']:
        lines.append('Sampled: ' + '; '.join(
            f"{p['name']} in [{p['low']:g}, {p['high']:g}]"
            + (' (log-uniform)' if p['scale'] == 'log' else '') for p in c['parameters'])
            + '.\n')
    if c['fixed']:
        lines.append('Set in every case: ' + ', '.join(f'{k} = {v}' for k, v in
                                                       c['fixed'].items()) + '.\n')
    names = sorted({r['controller'] for r in cases})
    lines += ['## Ratios to the best-tuned K_GL over the cases\n',
              'Ratio of the means over the seeds, controller / K_GL at its best L0, per '
              '(case, scenario).\n',
              '| controller | ratio | cases | min | p10 | median | p90 | max | '
              + ' | '.join(f'share {op} {b:g}' for col, op, b in TARGETS) + ' |',
              '|---|---|' + '---:|' * (6 + len(TARGETS))]
    for n in names:
        mine = [r for r in cases if r['controller'] == n]
        for _, col in RATIOS:
            x = [r[col] for r in mine]
            dist = distribution(x)
            shares = [_fmt(_share(x, op, b) * 100, '{:.0f} %') if tcol == col else ''
                      for tcol, op, b in TARGETS]
            lines.append(f"| {n} | {col.replace('_', ' ')} | {dist['n']} | "
                         + ' | '.join(_fmt(dist[k]) for k in QUANTILES)
                         + ' | ' + ' | '.join(shares) + ' |')
    lines.append('')
    for n in names:
        mine = [r for r in cases if r['controller'] == n]
        no_gl = sum(r['gl_captured'] < r['gl_seeds'] or not r['gl_seeds'] for r in mine)
        no_me = sum(r['captured'] < r['seeds'] for r in mine)
        lost = sum(not math.isfinite(r['steady_d_ratio']) for r in mine)
        lines.append(f'{n}: {len(mine)} (case, scenario) pairs, {lost} without a ratio: the '
                     f'best K_GL missed the capture (or its steady window) on some seed in '
                     f'{no_gl}, {n} in {no_me}.')
    lines.append('')
    lines += ['## Worst cases (largest steady d ratio)\n',
              '| controller | case | scenario | best L0 [m] | K_GL steady RMS d [m] | '
              'steady RMS d [m] | d ratio | roll-rate ratio | overlay |',
              '|---|---:|---|---:|---:|---:|---:|---:|---|']
    for n in names:
        mine = sorted((r for r in cases if r['controller'] == n
                       and math.isfinite(r['steady_d_ratio'])),
                      key=lambda r: -r['steady_d_ratio'])
        for r in mine[:WORST]:
            ov = ', '.join(f"{k[6:]}={v:.4g}" if isinstance(v, float) else f'{k[6:]}={v}'
                           for k, v in r.items() if k.startswith('param:'))
            lines.append(f"| {n} | {r['case']} | {r['scenario']} | {r['best_l0']:g} | "
                         f"{_fmt(r['gl_steady_rms_d'])} | {_fmt(r['steady_rms_d'])} | "
                         f"{_fmt(r['steady_d_ratio'], '{:.2f}')} | "
                         f"{_fmt(r['steady_roll_rate_ratio'], '{:.2f}')} | {ov or '-'} |")
    lines.append('')
    if errors:
        lines += ['## Errors\n']
        for r in errors[:20]:
            first = (r.get('error') or '').strip().splitlines()[:1]
            lines.append(f"* `{r['key']}` case {r['case']} {r['scenario']} {r['controller']} "
                         f"L0 {r['lookahead']:g} seed {r['seed']}: {first[0] if first else '?'}")
        lines.append('')
    return '\n'.join(lines)


def doa_maps(plan, rows):
    """
    Return ({case: {controller: capture times (eta x d), NaN: not captured}}, {case: L0}).

    Empty without a domain-of-attraction grid in the campaign; a cell not (yet) in the
    store or in error is NaN too (counted apart by :func:`doa_markdown`).
    """
    grid = plan.get('doa')
    maps, l0s = {}, {}
    if not grid:
        return maps, l0s
    shape = (len(grid['eta_values']), len(grid['d_values']))
    for r in rows.values():
        if r.get('phase') != 'doa' or r.get('status') != 'ok':
            continue
        i, j = r['cell']
        t = maps.setdefault(r['case'], {}).setdefault(r['controller'], np.full(shape, np.nan))
        t[i, j] = metric(r, 'capture_time')
        l0s[r['case']] = float(r['lookahead'])
    return maps, l0s


def doa_markdown(plan, rows, maps):
    """Return the domain-of-attraction section: captured cells per case and controller."""
    grid = plan['doa']
    cells = len(grid['eta_values']) * len(grid['d_values'])
    names = list(plan['campaign']['controllers'])
    done = {}
    for r in rows.values():
        if r.get('phase') == 'doa' and r.get('status') == 'ok':
            done[(r['case'], r['controller'])] = done.get((r['case'], r['controller']), 0) + 1
    lines = ['## Domain of attraction\n',
             f"{len(grid['d_values'])} x {len(grid['eta_values'])} starts per case, d in "
             f"[{min(grid['d_values']):g}, {max(grid['d_values']):g}] m, eta over (-180, 180] "
             f"deg, great circle, paper plant, at most {grid['duration']:g} s each, at the "
             f"case's L0. Captured cells of {cells} (cells run, if fewer):\n",
             '| case | ' + ' | '.join(names) + ' |', '|---:|' + '---:|' * len(names)]
    for case in sorted({c['case'] for c in plan['cases']}):
        cells_of = []
        for n in names:
            t = maps.get(case, {}).get(n)
            ok = int(np.sum(np.isfinite(t))) if t is not None else 0
            ran = done.get((case, n), 0)
            cells_of.append(f'{ok}' + ('' if ran == cells else f' ({ran} run)'))
        lines.append(f'| {case} | ' + ' | '.join(cells_of) + ' |')
    return '\n'.join(lines) + '\n'


def doa_figures(plan, maps, l0s, out, limit=DOA_FIGURES):
    """Draw the maps of the first ``limit`` cases (figures.domain_of_attraction_figure)."""
    from kite_mpc.evaluation.figures import domain_of_attraction_figure
    grid = plan['doa']
    return [domain_of_attraction_figure(Path(out) / f'doa_case{case}.png', grid['d_values'],
                                        grid['eta_values'], maps[case], l0s[case],
                                        t_max=grid['duration'])
            for case in sorted(maps)[:limit]]


def write_cases_csv(cases, filename):
    """Write one row per (case, scenario, controller); return ``filename``."""
    keys = []
    for r in cases:
        keys += [k for k in r if k not in keys]
    with open(filename, 'w', newline='') as handle:
        w = csv.DictWriter(handle, fieldnames=keys or ['case'])
        w.writeheader()
        for r in cases:
            w.writerow(r)
    return filename


def _figure(width, height):
    fig = Figure(figsize=(width, height), dpi=110, layout='constrained')
    FigureCanvasAgg(fig)
    return fig


def distribution_figure(cases, filename):
    """Draw the empirical distribution of both ratios per controller; return the path."""
    fig = _figure(9.0, 3.8)
    bounds = {'steady_d_ratio': (0.8, 1.0, 1.05), 'steady_roll_rate_ratio': (1.0, 1.2)}
    for k, (_, col) in enumerate(RATIOS):
        ax = fig.add_subplot(1, 2, k + 1)
        for i, n in enumerate(sorted({r['controller'] for r in cases})):
            x = np.sort([r[col] for r in cases if r['controller'] == n
                         and math.isfinite(r[col]) and r[col] > 0])
            if x.size:
                ax.step(np.concatenate([[x[0]], x]), np.arange(x.size + 1) / x.size,
                        where='post', color=COLORS.get(n, f'C{i}'),
                        label=f'{LABELS.get(n, n)} ({x.size})')
        for b in bounds[col]:
            ax.axvline(b, color='0.5', lw=0.8, ls='--')
        ax.set_xscale('log')
        ax.xaxis.set_major_locator(FixedLocator(RATIO_TICKS))
        ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f'{v:g}'))
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel(col.replace('_', ' ') + ' (controller / best K_GL)')
        ax.set_ylabel('share of cases')
        ax.set_ylim(0.0, 1.02)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, loc='lower right')
    fig.savefig(filename)
    return str(filename)


def parameters_figure(cases, filename):
    """Draw the steady d ratio against each sampled parameter; return the path (or None)."""
    params = sorted({k for r in cases for k in r if k.startswith('param:')
                     and isinstance(r[k], (int, float)) and not isinstance(r[k], bool)})
    if not params:
        return None
    cols = min(4, len(params))
    rows_n = int(math.ceil(len(params) / cols))
    fig = _figure(3.0 * cols, 2.6 * rows_n)
    for k, p in enumerate(params):
        ax = fig.add_subplot(rows_n, cols, k + 1)
        for i, n in enumerate(sorted({r['controller'] for r in cases})):
            pts = [(r[p], r['steady_d_ratio']) for r in cases if r['controller'] == n
                   and math.isfinite(r['steady_d_ratio'])]
            if pts:
                x, y = zip(*pts)
                ax.scatter(x, y, s=10, color=COLORS.get(n, f'C{i}'), label=n)
        ax.axhline(1.0, color='0.5', lw=0.8, ls='--')
        ax.set_xlabel(p[6:])
        ax.set_ylabel('steady d ratio')
        ax.grid(alpha=0.3)
    fig.savefig(filename)
    return str(filename)


def make_report(out):
    """Write report.md, ratios.csv and the figures into ``out``; return (text, files)."""
    plan, rows = load(out)
    out = Path(out)
    cases = case_rows(plan, rows)
    text = summary_markdown(plan, rows, cases)
    maps, l0s = doa_maps(plan, rows)
    if plan.get('doa'):
        text += '\n' + doa_markdown(plan, rows, maps)
    files = []
    (out / 'report.md').write_text(text + '\n')
    files.append(str(out / 'report.md'))
    files.append(str(write_cases_csv(cases, out / 'ratios.csv')))
    if cases:
        files.append(distribution_figure(cases, out / 'ratio_distribution.png'))
        f = parameters_figure(cases, out / 'ratio_vs_parameters.png')
        if f:
            files.append(f)
    files += doa_figures(plan, maps, l0s, out)
    return text, files


def main_report(argv):
    """Run ``evaluate report OUT``; return the exit code (2: no campaign there)."""
    p = argparse.ArgumentParser(prog='evaluate report',
                                description='Remake the report of a campaign from its store '
                                            '(OUT/runs.jsonl), without running anything.')
    p.add_argument('out', help='the campaign output folder')
    args = p.parse_args(argv)
    try:
        text, files = make_report(args.out)
    except (OSError, ValueError) as err:
        print(f'evaluate report: {err}', file=sys.stderr)
        return 2
    print(text)
    print('wrote:')
    for f in files:
        print(f'  {f}')
    return 0
