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
The files ``evaluate`` writes into ``--out``: results.md, the CSV tables, the figures, the runs.

:func:`write_outputs` composes ``results.md`` (settings, scenarios, the tables of
:mod:`~kite_mpc.evaluation.tables` and :mod:`~kite_mpc.evaluation.tuned`) and writes the rest.
"""

import math
import multiprocessing
from pathlib import Path
import platform

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import figures
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.tables import (doa_markdown, doa_rows, markdown_table, table_rows,
                                        write_doa_csv, write_results_csv)
from kite_mpc.evaluation.tuned import tuned_markdown, tuned_preamble, write_tuned
from kite_mpc.local_model import eta_bar, l1_length


def write_outputs(result, setup, out_dir, seed, argv_text, save_runs=False, settle=mt.SETTLE,
                  tuned=None):
    """Write tables, figures (and per-run CSVs and MCAP bags); return the files written."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    rows = table_rows(result, setup, settle)
    files.append(write_results_csv(rows, out / 'results.csv'))
    md = ['# kite_mpc evaluation\n', f'Command: `{argv_text}`  ',
          f'Machine: {_machine()}  ',
          f'Wall time: {result["wall_time"]:.0f} s  ',
          f'Seed: {seed}; delta = {setup.sample_period * 1e3:.0f} ms; MPC budget '
          + (f'(deadline) {setup.budget * 1e3:.0f} ms' if setup.budget_mode == 'wall_clock'
             else 'deterministic (no deadline: the iteration cap decides)')
          + f'; L0 = {setup.lookahead:g} m; fixed L1 = '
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
        files.append(write_doa_csv(result, out / 'doa.csv'))
    files += write_figures(result, setup, out)
    if save_runs:
        (out / 'runs').mkdir(exist_ok=True)
        from kite_mpc.evaluation.run_bag import trajectory_bag   # the run as a bag too
        for (s, n), tr in result['runs'].items():
            mt.write_csv(tr, out / 'runs' / f'{s}__{n}.csv')
            trajectory_bag(tr, out / 'runs' / f'{s}__{n}.mcap', setup.command_delay)
            files += [out / 'runs' / f'{s}__{n}.csv', out / 'runs' / f'{s}__{n}.mcap']
        if result['doa'] is not None:
            grid = result['doa'][0]
            for (n, i, j), tr in sorted(result['doa_lost'].items()):
                name = (f'doa_not_captured__{n}__d{grid.d_values[j]:+.0f}m_eta'
                        f'{math.degrees(grid.eta_values[i]):+.0f}deg.csv')
                mt.write_csv(tr, out / 'runs' / name)
                files.append(out / 'runs' / name)
    return [str(f) for f in files]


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
