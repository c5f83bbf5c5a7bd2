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
Run every (scenario, controller) and the domain-of-attraction grid of ``evaluate``.

:func:`evaluate` spreads the runs over worker processes (each builds its controllers once)
and draws a :class:`Progress` bar on stderr.
"""

from concurrent.futures import as_completed, ProcessPoolExecutor
import hashlib
import math
import multiprocessing
import sys
import tempfile
import time

import numpy as np
import yaml

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.store import dumps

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
                                                 ctl.tick_budget(s.budget_mode, s.budget),
                                                 s.mpc, s.fixed_l1)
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


# --------------------------------------------------------------------------- campaigns

#: campaign workers: resolved-values digest -> (Setup, {(controller, mode): adapter}), the
#: most recent last; a run of another kite, path or L0 builds its own, the oldest goes
_CAMPAIGN_CACHE = {}
#: setups (with their controllers) a campaign worker keeps
CAMPAIGN_CACHE_SIZE = 4


def setup_from_values(values):
    """
    Return the Setup of the resolved parameter values ``values`` ({dotted name: value}).

    Through the evaluation's own loader (scenarios.load_setup): the values are written as a
    parameter file (``/**: ros__parameters``) in a private temporary folder and layered
    over the shipped YAML, exactly as ``evaluate --config`` reads one; every value given
    replaces the shipped one.
    """
    nested = {}
    for name, value in values.items():
        node = nested
        *groups, leaf = name.split('.')
        for g in groups:
            node = node.setdefault(g, {})
        node[leaf] = value
    with tempfile.TemporaryDirectory(prefix='kite_mpc_case_') as folder:
        path = f'{folder}/case.yaml'
        with open(path, 'w') as handle:
            yaml.safe_dump({'/**': {'ros__parameters': nested}}, handle)
        return sc.load_setup(path)


def campaign_controller(values, name, mode):
    """
    Return (Setup, adapter, build time [s]) of a campaign run, built once per process.

    Cached by the digest of ``values`` (the resolved parameters, L0 included): the MPC's
    solver is built (its compiled code loaded) once per kite, path and L0 and reused by
    every seed and scenario. ``mode``: controllers.BUDGET_MODES.
    """
    key = hashlib.sha256(dumps(values).encode()).hexdigest()
    start = time.perf_counter()
    entry = _CAMPAIGN_CACHE.pop(key, None)
    if entry is None:
        entry = (setup_from_values(values), {})
        while len(_CAMPAIGN_CACHE) >= CAMPAIGN_CACHE_SIZE:   # the oldest goes
            for c in _CAMPAIGN_CACHE.pop(next(iter(_CAMPAIGN_CACHE)))[1].values():
                c.close()
    _CAMPAIGN_CACHE[key] = entry       # the most recent last
    setup, built = entry
    if (name, mode) not in built:
        built[(name, mode)] = ctl.make_controller(
            name, setup.kite, setup.lookahead, setup.sample_period,
            ctl.tick_budget(mode, setup.budget), setup.mpc, setup.fixed_l1)
    return setup, built[(name, mode)], time.perf_counter() - start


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
