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

writes into ``--out``:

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
  controller with the best-tuned guidance law (:func:`tuned_comparison`): K_GL flown at
  every L0 of the sweep, the best L0 per scenario (lowest mean steady-state RMS d among
  the L0 that capture on every seed), every other controller on top of the law at the
  config's L0 and at that best L0; the realistic scenarios over seeds 1..``--seeds``
  (mean and standard deviation), J always at the config's (stated) L0.

Runs are spread over ``--jobs`` processes; a progress bar goes to stderr.
"""

import argparse
from concurrent.futures import as_completed, ProcessPoolExecutor
import csv
import math
import multiprocessing
from pathlib import Path
import platform
import sys
import time

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import figures
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.local_model import eta_bar, l1_length

# --------------------------------------------------------------------------- progress


class Progress:
    """A text progress bar (a redrawn line on a terminal, a line per 5 % otherwise)."""

    def __init__(self, total, stream=None, width=30, label='runs'):
        """Count ``total`` units of work."""
        self.total = max(1, int(total))
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.label = label
        self.start = time.monotonic()
        self._tty = bool(getattr(self.stream, 'isatty', lambda: False)())
        self._last_step = -1

    def advance(self, n=1, note=''):
        """Mark ``n`` more units done and redraw."""
        self.done = min(self.total, self.done + n)
        frac = self.done / self.total
        step = int(frac * 20)
        if not self._tty and step == self._last_step and self.done < self.total:
            return
        self._last_step = step
        elapsed = time.monotonic() - self.start
        eta = elapsed / frac * (1.0 - frac) if frac > 0 else math.nan
        bar = '#' * int(frac * self.width) + '.' * (self.width - int(frac * self.width))
        text = (f'[{bar}] {self.done}/{self.total} {self.label} {100 * frac:5.1f} % '
                f'elapsed {_mmss(elapsed)} left {_mmss(eta)} {note}')
        if self._tty:
            self.stream.write('\r' + text[:120].ljust(120))
            if self.done >= self.total:
                self.stream.write('\n')
        else:
            self.stream.write(text + '\n')
        self.stream.flush()


def _mmss(seconds):
    if not math.isfinite(seconds):
        return '--:--'
    return f'{int(seconds) // 60:02d}:{int(seconds) % 60:02d}'


# --------------------------------------------------------------------------- workers

_SETUP = None
_CONTROLLERS = {}


def _init_worker(setup):
    global _SETUP, _CONTROLLERS
    _SETUP = setup
    _CONTROLLERS = {}


def _controller(name):
    if name not in _CONTROLLERS:
        s = _SETUP
        _CONTROLLERS[name] = ctl.make_controller(name, s.kite, s.lookahead, s.sample_period,
                                                 s.budget, s.mpc, s.fixed_l1)
    return _CONTROLLERS[name]


def _run_scenario(scenario, name, seed):
    """Worker: one scenario run; return the trajectory."""
    return sc.simulate(_SETUP, scenario, _controller(name), seed)


def _run_doa_cells(scenario, name, seed, cells):
    """Worker: a batch of grid cells; return [(i, j, capture time, step times, run or None)]."""
    out = []
    for i, j, start in cells:
        tr = sc.simulate(_SETUP, scenario, _controller(name), seed, start=start)
        t_c = mt.capture_time(tr.time, tr.track_d, tr.track_eta2, _SETUP.capture)
        # the runs that did not capture are kept (for --save-runs): they explain the map
        out.append((i, j, t_c, tr.step_time[np.isfinite(tr.step_time)],
                    None if math.isfinite(t_c) else tr))
    return out


class _Inline:
    """Run tasks in this process with the ProcessPoolExecutor interface we use."""

    def __init__(self, setup):
        _init_worker(setup)

    def submit(self, fn, *args):
        class _Done:
            def __init__(self, value):
                self._value = value

            def result(self):
                return self._value
        return _Done(fn(*args))

    def shutdown(self):
        for c in _CONTROLLERS.values():
            c.close()


# --------------------------------------------------------------------------- evaluation

def evaluate(setup, scenario_names=None, controller_names=ctl.NAMES, seed=1, quick=False,
             jobs=1, doa=True, progress_stream=None, duration=None, doa_size=None,
             doa_duration=None):
    """
    Run every (scenario, controller) and the domain-of-attraction grid; return a dict.

    Keys: 'runs' {(scenario, controller): Trajectory}, 'scenarios' [Scenario],
    'doa' (grid, {controller: capture-time array}) or None, 'doa_steps'
    {controller: step times}, 'doa_lost' {(controller, i_eta, i_d): Trajectory} of the
    cells not captured, 'wall_time' [s].
    """
    scenarios = sc.scenarios_by_name(scenario_names, quick, duration)
    names = list(controller_names)
    for n in names:
        if n not in ctl.NAMES:
            raise ValueError(f'unknown controller {n!r}; choose from {", ".join(ctl.NAMES)}')
    grid = sc.doa_grid(quick, doa_size, doa_duration) if doa else None
    doa_scenario = sc.doa_scenario(grid) if doa else None
    cells = sc.doa_starts(setup, grid) if doa else []
    batch = 8
    batches = [cells[k:k + batch] for k in range(0, len(cells), batch)]
    total = len(scenarios) * len(names) + len(batches) * len(names)
    bar = Progress(total, progress_stream)
    start = time.monotonic()
    if jobs > 1:
        pool = ProcessPoolExecutor(max_workers=jobs, mp_context=multiprocessing.get_context(
            'fork'), initializer=_init_worker, initargs=(setup,))
    else:
        pool = _Inline(setup)
    futures = {}
    try:
        # MPC work first: the longest tasks start early and the pool stays busy.
        order = sorted(names, key=lambda n: n not in ctl.MPC_COSTS)
        for n in order:
            for s in scenarios:
                futures[pool.submit(_run_scenario, s, n, seed)] = ('run', s.name, n)
        for n in order:
            for b in batches:
                futures[pool.submit(_run_doa_cells, doa_scenario, n, seed, b)] = ('doa', n, n)
        runs, doa_times, doa_steps, doa_lost = {}, {}, {n: [] for n in names}, {}
        if grid is not None:
            doa_times = {n: np.full((len(grid.eta_values), len(grid.d_values)), np.nan)
                         for n in names}
        pending = list(futures) if isinstance(pool, _Inline) else as_completed(futures)
        for fut in pending:
            kind, a, n = futures[fut]
            value = fut.result()
            if kind == 'run':
                runs[(a, n)] = value
                bar.advance(note=f'{a}/{n}')
            else:
                for i, j, t_c, steps, lost in value:
                    doa_times[n][i, j] = t_c
                    doa_steps[n].append(steps)
                    if lost is not None:
                        doa_lost[(n, i, j)] = lost
                bar.advance(note=f'doa/{n}')
    finally:
        pool.shutdown()
    return dict(runs=runs, scenarios=scenarios, controllers=names,
                doa=(grid, doa_times) if grid is not None else None, doa_lost=doa_lost,
                doa_steps={n: (np.concatenate(v) if v else np.array([]))
                           for n, v in doa_steps.items()},
                wall_time=time.monotonic() - start)


# --------------------------------------------------------------------------- tuned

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
    from dataclasses import replace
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
    seed_list = {s.name: (list(range(1, int(seeds) + 1)) if s.fidelity == 'realistic' else [1])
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
            cells.append(_cell(r[key], '{:.2f}'))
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


# --------------------------------------------------------------------------- tables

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


def _cell(value, fmt):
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
        cells = [_cell(shown[k], f) for k, _, f in TABLE_COLUMNS]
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
        lines.append(f"| {r['controller']} | {r['captured']} | {_cell(r['mean_time'], '{:.2f}')}"
                     f" | {_cell(r['max_time'], '{:.2f}')} |")
    return '\n'.join(lines)


# --------------------------------------------------------------------------- output

def write_outputs(result, setup, out_dir, seed, argv_text, save_runs=False, settle=mt.SETTLE,
                  tuned=None):
    """Write tables, figures (and per-run CSVs); return the list of files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    rows = table_rows(result, setup, settle)
    with open(out / 'results.csv', 'w', newline='') as handle:
        keys = [k for k, _, _ in TABLE_COLUMNS] + ['left_domain']
        w = csv.DictWriter(handle, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: r[k] for k in keys})
    files.append(out / 'results.csv')
    md = ['# kite_mpc evaluation\n', f'Command: `{argv_text}`  ',
          f'Machine: {_machine()}  ',
          f'Wall time: {result["wall_time"]:.0f} s  ',
          f'Seed: {seed}; delta = {setup.sample_period * 1e3:.0f} ms; MPC budget (deadline) '
          f'{setup.budget * 1e3:.0f} ms; L0 = {setup.lookahead:g} m; fixed L1 = '
          f'{setup.fixed_l1:g} m; command delay {setup.command_delay * 1e3:g} ms '
          f'({"compensated" if setup.compensate_delay else "not compensated"}); capture: '
          f'|d| < {setup.capture.d_cap:g} m and |eta2| < '
          f'{math.degrees(setup.capture.eta_cap):g} deg for {setup.capture.dwell:g} s; '
          f'steady state: t >= t_capture + {settle:g} s; K_GL in S2/S3: '
          f'{setup.guidance.saturation}; state estimate: '
          f'{"on" if setup.estimator.enabled else "off"}\n',
          '## Scenarios\n']
    for s in result['scenarios']:
        md.append(f'* `{s.name}`: {s.description}; {s.duration:g} s')
    md += ['', '## Results\n', markdown_table(rows), '']
    if tuned is not None:
        md += ['## Against the best-tuned guidance law\n', tuned_preamble(tuned),
               tuned_markdown(tuned), '']
        files.append(write_tuned(tuned, out))
    if result['doa'] is not None:
        grid, _ = result['doa']
        md += ['## Domain of attraction\n',
               f'{len(grid.d_values)} x {len(grid.eta_values)} starts, d in '
               f'[{min(grid.d_values):g}, {max(grid.d_values):g}] m, eta in (-180, 180] deg, '
               f'great circle, paper plant, at most {grid.duration:g} s each.\n',
               doa_markdown(doa_rows(result), grid), '']
    (out / 'results.md').write_text('\n'.join(md) + '\n')
    files.append(out / 'results.md')
    if result['doa'] is not None:
        files.append(_write_doa_csv(result, out / 'doa.csv'))
    files += write_figures(result, setup, out)
    if save_runs:
        (out / 'runs').mkdir(exist_ok=True)
        for (s, n), tr in result['runs'].items():
            mt.write_csv(tr, out / 'runs' / f'{s}__{n}.csv')
            files.append(out / 'runs' / f'{s}__{n}.csv')
        if result['doa'] is not None:
            grid = result['doa'][0]
            for (n, i, j), tr in sorted(result['doa_lost'].items()):
                name = (f'doa_not_captured__{n}__d{grid.d_values[j]:+.0f}m_eta'
                        f'{math.degrees(grid.eta_values[i]):+.0f}deg.csv')
                mt.write_csv(tr, out / 'runs' / name)
                files.append(out / 'runs' / name)
    return [str(f) for f in files]


def _write_doa_csv(result, filename):
    grid, times = result['doa']
    with open(filename, 'w', newline='') as handle:
        w = csv.writer(handle)
        w.writerow(['d0_m', 'eta0_deg'] + [f'{n}_capture_s' for n in times])
        for i, eta in enumerate(grid.eta_values):
            for j, d in enumerate(grid.d_values):
                w.writerow([d, math.degrees(eta)] + [times[n][i, j] for n in times])
    return filename


def write_figures(result, setup, out):
    """Write the PNG figures; return their paths."""
    files = []
    runs = result['runs']
    names = result['controllers']
    eight = next((s for s in result['scenarios'] if s.name == 'eight_paper'),
                 next((s for s in result['scenarios'] if s.path_kind == 'eight'), None))
    shown = eight or (result['scenarios'][0] if result['scenarios'] else None)
    if shown is not None:
        pp, tether = sc.scenario_path_params(setup, shown)
        path = sc.cached_path(pp, tether)
        phi, beta = path.sample(400)
        trajs = {n: (runs[(shown.name, n)].track_phi, runs[(shown.name, n)].track_beta)
                 for n in names}
        files.append(figures.sphere_figure(
            out / 'sphere_eight.png' if shown.path_kind == 'eight' else out / 'sphere.png',
            np.append(phi, phi[0]), np.append(beta, beta[0]), tether, trajs,
            title=f'{shown.name}: path (blue) and kite trajectories'))
    if result['doa'] is not None:
        grid, times = result['doa']
        kite, L0 = setup.kite, setup.lookahead
        v = setup.plant.speed
        lift = kite.lift_force(v)

        def eb(d):
            return float(eta_bar(l1_length(d, L0), v, lift, kite.mass, kite.psi_max))
        files.append(figures.domain_of_attraction_figure(
            out / 'doa.png', grid.d_values, grid.eta_values, times, L0,
            fixed_l1=setup.fixed_l1 if 'fixed_l1' in times else None, eta_bar=eb,
            t_max=grid.duration))
    for s in result['scenarios']:
        trajs = {n: runs[(s.name, n)] for n in names if n != 'fixed_l1'}
        if trajs:
            files.append(figures.time_series_figure(
                out / f'timeseries_{s.name}.png', trajs, title=f'{s.name}: {s.description}',
                capture=setup.capture))
    steps = {}
    for n in names:
        if n in ctl.MPC_COSTS:
            parts = [runs[(s.name, n)].step_time for s in result['scenarios']]
            parts.append(result['doa_steps'].get(n, np.array([])))
            steps[n] = np.concatenate([np.asarray(p, dtype=float) for p in parts])
    if steps:
        files.append(figures.step_time_histogram(
            out / 'step_times.png', steps, setup.budget,
            title='MPC step time, every tick of every run (scenarios + domain of attraction)'))
    return files


def _machine():
    cpu = platform.processor() or platform.machine()
    try:
        with open('/proc/cpuinfo') as handle:
            for line in handle:
                if line.startswith('model name'):
                    cpu = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return f'{cpu}, {multiprocessing.cpu_count()} CPUs, Python {platform.python_version()}'


# --------------------------------------------------------------------------- CLI

def build_parser():
    """Return the argument parser of ``evaluate``."""
    p = argparse.ArgumentParser(
        prog='evaluate',
        description='Closed-loop comparison of the guidance law, the MPC (Lyapunov and '
                    'quadratic cost) and fixed-L1 guidance, headless and faster than real '
                    'time. Writes results.md/.csv and PNG figures into --out.')
    p.add_argument('--out', required=True, help='output folder (created)')
    p.add_argument('--quick', action='store_true',
                   help='shorter runs and a coarser domain-of-attraction grid (~1 min)')
    p.add_argument('--scenarios', nargs='+', metavar='NAME',
                   help='scenarios to run (default: all): '
                        + ', '.join(s.name for s in sc.scenario_list()))
    p.add_argument('--controllers', nargs='+', metavar='NAME', default=list(ctl.NAMES),
                   help='controllers to compare (default: all): ' + ', '.join(ctl.NAMES))
    p.add_argument('--seed', type=int, default=1,
                   help='seed of gusts and noise of the realistic plant (default 1)')
    p.add_argument('--budget', type=float, default=None,
                   help='[s] MPC solve budget per tick (default: mpc.solve_budget of the '
                        'config)')
    p.add_argument('--fixed-l1', type=float, default=None,
                   help='[m] L1 of the fixed-L1 guidance (default: L0)')
    p.add_argument('--command-delay', type=float, default=0.0,
                   help='[s] delay from the sample to the command reaching the kite, for '
                        'every controller (default 0, the paper\'s sampled-data loop; the '
                        'ROS mpc node publishes when accepted, see docs/benchmarks.md)')
    p.add_argument('--compensate', choices=('on', 'off'), default='off',
                   help='delay compensation (kite_mpc.delay): every law sees the state '
                        'predicted over --command-delay with the command in effect '
                        '(default off)')
    p.add_argument('--config', default=None,
                   help='kite_mpc YAML (default: the installed config/kite_mpc.yaml)')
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
    args = build_parser().parse_args(argv)
    argv_text = 'evaluate ' + ' '.join(sys.argv[1:] if argv is None else argv)
    try:
        if not 0.0 <= args.command_delay:
            raise ValueError('--command-delay must be >= 0 [s]')
        setup = sc.load_setup(args.config, budget=args.budget, fixed_l1=args.fixed_l1,
                              command_delay=args.command_delay,
                              compensate_delay=args.compensate == 'on')
        setup = sc.override(setup, saturation=args.saturation, epsilon=args.epsilon,
                            estimator=None if args.estimator is None else args.estimator == 'on')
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
    if any(n in ctl.MPC_COSTS for n in args.controllers) and setup.mpc is None:
        print('evaluate: kite_mpc.mpc is not available; choose --controllers guidance '
              'fixed_l1', file=sys.stderr)
        return 2
    print(f'evaluate: {len(sc.scenarios_by_name(args.scenarios))} scenarios x '
          f'{len(args.controllers)} controllers'
          + ('' if args.no_doa else ' + domain-of-attraction grid')
          + f', {args.jobs} process(es), budget {setup.budget * 1e3:.0f} ms', file=sys.stderr)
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
