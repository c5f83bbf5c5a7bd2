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
Campaigns: many evaluation runs described once, run on Dask, resumable and reproducible.

    evaluate campaign [CAMPAIGN.yaml] --out OUT [--scheduler tcp://HOST:PORT] [--workers N]
                      [--save-runs] [--mode deterministic|wall_clock] [overrides ...]
    evaluate report OUT

A campaign (:class:`Campaign`, from a YAML file and/or flags) names a base parameter file
(layered over the shipped config/kite_mpc.yaml, as ``evaluate --config``), scenarios,
controllers, an L0 sweep, seeds and sampled parameter ranges: N cases, each a config
overlay drawn reproducibly from the campaign seed (:func:`sample_cases`). Every run is a
pure function of (resolved parameter values, scenario, controller, L0, seed, evaluation
options) and has a stable key, the hash of exactly those (:func:`run_key`).

With an L0 sweep, K_GL is flown at every L0 of the sweep for every case, scenario and
seed; the best L0 of each (case, scenario) (:func:`best_lookahead`: lowest mean steady-state
RMS d among the L0 that capture on every seed, as ``evaluate --l0-sweep``) is chosen as
soon as its sweep is in, and every other controller then flies on top of the law at that
L0. Without a sweep every controller flies at the config's L0.

Runs go to Dask (:mod:`distributed`): with no address a LocalCluster of worker processes
on this machine, with ``--scheduler`` (or ``DASK_SCHEDULER_ADDRESS``) a running cluster.
Each finished run is appended to the store (:mod:`~kite_mpc.evaluation.store`) at once;
a campaign started again with the same OUT skips what is there. The deterministic budget
mode (the default) makes every metric a function of the key alone (see
:data:`kite_mpc.evaluation.controllers.BUDGET_MODES`).
"""

import argparse
from dataclasses import asdict, dataclass, field
import hashlib
import json
import math
import os
from pathlib import Path
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback

import numpy as np

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.store import dumps, Store

#: the campaign description written into OUT (the plan a restart must match)
PLAN_FILE = 'campaign.json'
#: metrics of a run that depend on the wall clock (never compared between runs)
TIMING_METRICS = ('step_median', 'step_p99', 'late_share')
#: the keys a campaign YAML may hold
YAML_KEYS = ('name', 'config', 'scenarios', 'controllers', 'l0_sweep', 'seeds', 'duration',
             'settle', 'mode', 'cases', 'seed', 'parameters', 'set', 'doa')
#: [s] how long to try to reach a scheduler before giving up
CONNECT_TIMEOUT = 10.0


class CampaignError(ValueError):
    """A campaign that cannot run as described (bad input): the message names the cause."""


# --------------------------------------------------------------------------- description

@dataclass(frozen=True)
class Range:
    """One sampled parameter: uniform (or log-uniform) in [low, high]."""

    name: str           # [-] dotted ROS parameter name (kite_mpc.nodes.parameter_table)
    low: float          # [unit of the parameter] smallest value
    high: float         # [unit of the parameter] largest value
    scale: str = 'uniform'   # [-] 'uniform' or 'log' (log-uniform: needs low > 0)

    def value(self, u, kind):
        """Return the value at the quantile ``u`` in [0, 1) as the parameter's type."""
        if self.scale == 'log':
            x = math.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        else:
            x = self.low + u * (self.high - self.low)
        x = min(self.high, max(self.low, x))
        return int(round(x)) if kind is int else float(x)


@dataclass(frozen=True)
class Campaign:
    """What a campaign runs (the YAML's keys; see docs/campaigns.md)."""

    name: str = 'campaign'          # [-] shown in the report
    config: str = ''                # [-] base parameter file over the shipped YAML ('' none)
    scenarios: tuple = ()           # [-] scenario names (kite_mpc.evaluation.scenarios)
    controllers: tuple = ('guidance', 'mpc_strict')   # [-] controller names
    l0_sweep: tuple = ()            # [m] K_GL's look-aheads (empty: the config's L0 only)
    seeds: tuple = (1,)             # [-] plant seeds of every run
    duration: float = None          # [s] simulated time of every run (None: the scenario's)
    settle: float = mt.SETTLE       # [s] settling time before the steady-state window
    mode: str = 'deterministic'     # [-] budget mode (controllers.BUDGET_MODES)
    cases: int = 1                  # [-] sampled cases (1 without parameters: the base)
    seed: int = 1                   # [-] campaign seed of the sampling
    parameters: tuple = ()          # [-] Range per sampled parameter
    fixed: dict = field(default_factory=dict)   # [-] values set in every case ('set:')
    doa: tuple = ()                 # [-] (cells in d, cells in eta, duration [s]) of the
    #                                 domain-of-attraction grid per case ('doa:'; () none)

    def describe(self):
        """Return the description as plain JSON data (what campaign.json holds)."""
        d = asdict(self)
        d['parameters'] = [asdict(r) for r in self.parameters]
        return d


def _spec(name):
    from kite_mpc.nodes.parameter_table import SPEC_BY_NAME   # data only, no rclpy
    if name not in SPEC_BY_NAME:
        import difflib
        close = difflib.get_close_matches(name, list(SPEC_BY_NAME), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ''
        raise CampaignError(f"unknown parameter '{name}'{hint}: not in "
                            f"kite_mpc/nodes/parameter_table.py")
    return SPEC_BY_NAME[name]


def _range(name, text):
    """Return the Range of a YAML entry: [lo, hi], [lo, hi, log] or {min, max, scale}."""
    spec = _spec(name)
    if spec.kind not in (float, int):
        raise CampaignError(f"parameter '{name}' is a {spec.kind.__name__}: only numbers "
                            f"can be sampled (set it under 'set:')")
    scale = 'uniform'
    if isinstance(text, dict):
        unknown = set(text) - {'min', 'max', 'scale'}
        if unknown or not {'min', 'max'} <= set(text):
            raise CampaignError(f"range of '{name}': expected {{min, max[, scale]}}, got "
                                f"{text!r}")
        low, high, scale = text['min'], text['max'], text.get('scale', 'uniform')
    elif isinstance(text, (list, tuple)) and len(text) in (2, 3):
        low, high = text[0], text[1]
        scale = text[2] if len(text) == 3 else 'uniform'
    else:
        raise CampaignError(f"range of '{name}': expected [min, max] or [min, max, log], "
                            f"got {text!r}")
    try:
        low, high = float(low), float(high)
    except (TypeError, ValueError):
        raise CampaignError(f"range of '{name}': min and max must be numbers, got "
                            f"{text!r}") from None
    if scale not in ('uniform', 'log'):
        raise CampaignError(f"range of '{name}': scale must be 'uniform' or 'log', got "
                            f"{scale!r}")
    if not (math.isfinite(low) and math.isfinite(high)):
        raise CampaignError(f"range of '{name}': min and max must be finite")
    if low > high:
        raise CampaignError(f"range of '{name}': min {low:g} > max {high:g} "
                            f"[{spec.unit}]")
    if scale == 'log' and not low > 0.0:
        raise CampaignError(f"range of '{name}': a log scale needs min > 0, got {low:g}")
    for bound, v in (('min', low), ('max', high)):
        if (spec.low is not None and v < spec.low) or (spec.high is not None and v > spec.high):
            raise CampaignError(f"range of '{name}': {bound} {v:g} [{spec.unit}] is outside "
                                f"the parameter's range [{spec.low:g}, {spec.high:g}]")
    return Range(name, low, high, scale)


def _names(value, what):
    if isinstance(value, str):
        value = value.split()
    if not isinstance(value, (list, tuple)) or not value:
        raise CampaignError(f'{what}: expected a non-empty list, got {value!r}')
    return tuple(str(v) for v in value)


def _seeds(value):
    if isinstance(value, int) and not isinstance(value, bool):
        if value < 1:
            raise CampaignError(f'seeds: expected N >= 1 (seeds 1..N) or a list, got {value}')
        return tuple(range(1, value + 1))
    if isinstance(value, (list, tuple)) and value and all(
            isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in value):
        return tuple(sorted(set(int(s) for s in value)))
    raise CampaignError(f'seeds: expected N >= 1 or a list of integers >= 0, got {value!r}')


def make_campaign(doc, base_dir='.'):
    """
    Return the :class:`Campaign` of a YAML mapping ``doc``; raise CampaignError if bad.

    Checks names (scenarios, controllers, parameters against parameter_table.SPECS),
    ranges (min <= max, inside the parameter's own range) and the fixed values.
    ``config`` is resolved against ``base_dir``, then the current folder, then the
    installed share/kite_mpc/config.
    """
    if not isinstance(doc, dict):
        raise CampaignError(f'a campaign is a mapping of {", ".join(YAML_KEYS)}')
    unknown = sorted(set(doc) - set(YAML_KEYS))
    if unknown:
        raise CampaignError(f'unknown campaign key(s) {unknown}; known: {", ".join(YAML_KEYS)}')
    kw = {}
    if 'name' in doc:
        kw['name'] = str(doc['name'])
    if doc.get('config'):
        kw['config'] = resolve_config(str(doc['config']), base_dir)
    if 'scenarios' not in doc:
        raise CampaignError('scenarios: name at least one scenario')
    kw['scenarios'] = _names(doc['scenarios'], 'scenarios')
    try:
        sc.scenarios_by_name(kw['scenarios'])
    except ValueError as err:
        raise CampaignError(str(err)) from None
    if 'controllers' in doc:
        kw['controllers'] = _names(doc['controllers'], 'controllers')
    for n in kw.get('controllers', Campaign.controllers):
        if n not in ctl.NAMES:
            raise CampaignError(f'unknown controller {n!r}; choose from {", ".join(ctl.NAMES)}')
    if doc.get('l0_sweep'):
        try:
            sweep = tuple(sorted({float(x) for x in doc['l0_sweep']}))
        except (TypeError, ValueError):
            raise CampaignError(f"l0_sweep: expected numbers [m], got {doc['l0_sweep']!r}") \
                from None
        if not all(x > 0.0 for x in sweep):
            raise CampaignError('l0_sweep: every L0 must be > 0 [m]')
        _check_value('guidance.lookahead', sweep[0])
        _check_value('guidance.lookahead', sweep[-1])
        kw['l0_sweep'] = sweep
    if 'seeds' in doc:
        kw['seeds'] = _seeds(doc['seeds'])
    for key in ('duration', 'settle'):
        if doc.get(key) is not None:
            try:
                kw[key] = float(doc[key])
            except (TypeError, ValueError):
                raise CampaignError(f'{key}: expected seconds, got {doc[key]!r}') from None
    if 'duration' in kw and not kw['duration'] > 0.0:
        raise CampaignError('duration must be > 0 [s]')
    if 'settle' in kw and not kw['settle'] >= 0.0:
        raise CampaignError('settle must be >= 0 [s]')
    if 'mode' in doc:
        if doc['mode'] not in ctl.BUDGET_MODES:
            raise CampaignError(f"mode: {doc['mode']!r} is not one of "
                                f"{', '.join(ctl.BUDGET_MODES)}")
        kw['mode'] = str(doc['mode'])
    for key in ('cases', 'seed'):
        if key in doc:
            v = doc[key]
            if not isinstance(v, int) or isinstance(v, bool) or v < (1 if key == 'cases' else 0):
                raise CampaignError(f'{key}: expected an integer >= '
                                    f'{1 if key == "cases" else 0}, got {v!r}')
            kw[key] = int(v)
    params = doc.get('parameters') or {}
    if not isinstance(params, dict):
        raise CampaignError("parameters: expected a mapping 'name: [min, max]'")
    kw['parameters'] = tuple(_range(str(k), v) for k, v in sorted(params.items()))
    fixed = doc.get('set') or {}
    if not isinstance(fixed, dict):
        raise CampaignError("set: expected a mapping 'name: value'")
    for k, v in fixed.items():
        _check_value(str(k), v)
    both = sorted(set(fixed) & set(params))
    if both:
        raise CampaignError(f'{both[0]!r} is both sampled (parameters) and set (set)')
    kw['fixed'] = {str(k): fixed[k] for k in sorted(fixed)}
    if doc.get('doa'):
        kw['doa'] = _doa(doc['doa'])
    if not kw['parameters']:
        kw['cases'] = 1
    return Campaign(**kw)


def _doa(value):
    """Return (n_d, n_eta, duration) of 'doa: true' or 'doa: {size: [N_D, N_ETA], duration}'."""
    if value is True:
        value = {}
    if not isinstance(value, dict) or set(value) - {'size', 'duration'}:
        raise CampaignError(f'doa: expected true or {{size: [N_D, N_ETA], duration: S}}, '
                            f'got {value!r}')
    try:
        grid = sc.doa_grid(False, value.get('size'), value.get('duration'))
    except (TypeError, ValueError) as err:
        raise CampaignError(f'doa: {err}') from None
    if not grid.duration > 0.0:
        raise CampaignError('doa: duration must be > 0 [s]')
    return (len(grid.d_values), len(grid.eta_values), grid.duration)


def _check_value(name, value):
    from kite_mpc.nodes.parameters import check_value   # ROS-free
    try:
        check_value(_spec(name), value)
    except ValueError as err:
        raise CampaignError(str(err)) from None


def resolve_config(name, base_dir='.'):
    """Return the path of a parameter file named in a campaign (see make_campaign)."""
    candidates = [Path(base_dir) / name, Path(name)]
    shipped = sc.default_config_file()
    if shipped:
        candidates.append(Path(shipped).parent / name)
    for c in candidates:
        if c.is_file():
            return str(c.resolve())
    raise CampaignError(f"config: parameter file '{name}' not found (looked in "
                        f"{', '.join(str(c.parent) for c in candidates)})")


def load_campaign(filename):
    """Return the :class:`Campaign` of a YAML file."""
    import yaml
    try:
        with open(filename) as handle:
            doc = yaml.safe_load(handle) or {}
    except OSError as err:
        raise CampaignError(f'cannot read campaign {filename}: {err.strerror}') from None
    except yaml.YAMLError as err:
        raise CampaignError(f'campaign {filename} is not YAML: {err}') from None
    return make_campaign(doc, Path(filename).resolve().parent)


# --------------------------------------------------------------------------- the plan

def quantile(campaign_seed, case, name):
    """
    Return the quantile in [0, 1) of parameter ``name`` in case ``case``.

    From SHA-256 of (campaign seed, case, name): the same on every machine and numpy
    version, and independent of the number of cases and of the other parameters, so a
    campaign grown from 50 to 100 cases keeps its first 50.
    """
    digest = hashlib.sha256(f'{int(campaign_seed)}/{int(case)}/{name}'.encode()).digest()
    return int.from_bytes(digest[:8], 'big') / 2.0 ** 64


def sample_cases(campaign):
    """Return [(case index, overlay {name: value})]: the fixed values plus the samples."""
    out = []
    for i in range(campaign.cases):
        overlay = dict(campaign.fixed)
        for r in campaign.parameters:
            overlay[r.name] = r.value(quantile(campaign.seed, i, r.name), _spec(r.name).kind)
        out.append((i, overlay))
    return out


def base_values(campaign):
    """Return the shipped YAML's values with the campaign's base file over them."""
    from kite_mpc.nodes import parameters as params
    return params.load_layered(sc.default_config_file(), campaign.config or '')


def case_values(base, overlay):
    """Return the resolved values of a case; raise CampaignError naming a bad value."""
    from kite_mpc.nodes.parameters import check_values
    values = dict(base)
    values.update(overlay)
    try:
        check_values({k: v for k, v in values.items() if _known(k)})
    except ValueError as err:
        raise CampaignError(str(err)) from None
    return values


def _known(name):
    from kite_mpc.nodes.parameter_table import SPEC_BY_NAME
    return name in SPEC_BY_NAME


def digest(value):
    """Return the SHA-256 hex digest of the canonical JSON of ``value``."""
    return hashlib.sha256(dumps(value).encode()).hexdigest()


def run_key(values, scenario, controller, seed, mode, settle, start=None):
    """
    Return the stable key of a run: 16 hex digits of the hash of what it depends on.

    ``values`` are the resolved parameter values (L0 included as guidance.lookahead),
    ``scenario`` a Scenario, ``start`` (s0, d0, eta2_0) a domain-of-attraction cell's start
    (None: the scenario's); canonical JSON (sorted keys, exact floats), so the key is
    independent of the order of anything and of the machine that computes it.
    """
    what = dict(values=values, scenario=asdict(scenario), controller=str(controller),
                seed=int(seed), mode=str(mode), settle=float(settle))
    if start is not None:
        what['start'] = [float(x) for x in start]
    return digest(what)[:16]


@dataclass
class Plan:
    """The runs of a campaign: cases, scenarios, and how the phases follow each other."""

    campaign: Campaign
    base: dict
    cases: list                 # [(index, overlay, values)]
    scenarios: list             # [Scenario]

    @classmethod
    def make(cls, campaign):
        """Resolve the campaign (reads the parameter files; raises CampaignError if bad)."""
        try:
            base = base_values(campaign)
        except (OSError, ValueError) as err:
            raise CampaignError(f'config: {err}') from None
        for n in campaign.fixed:
            _spec(n)
        cases = [(i, ov, case_values(base, ov)) for i, ov in sample_cases(campaign)]
        try:
            scen = sc.scenarios_by_name(list(campaign.scenarios), False, campaign.duration)
        except ValueError as err:
            raise CampaignError(str(err)) from None
        mpcs = [n for n in campaign.controllers if n in ctl.MPC_COSTS]
        if mpcs:
            from kite_mpc.nodes import parameters as params
            try:
                params.mpc_params(cases[0][2])
            except ImportError:
                raise CampaignError(f'kite_mpc.mpc is not available (casadi?): cannot run '
                                    f'{mpcs}') from None
        return cls(campaign, base, cases, scen)

    @property
    def tuned(self):
        """Return True if K_GL's L0 is swept and the others fly at the best L0."""
        return bool(self.campaign.l0_sweep)

    @property
    def others(self):
        """Return the controllers that fly on top of the tuned law (all but guidance)."""
        return [n for n in self.campaign.controllers if n != 'guidance'] if self.tuned \
            else list(self.campaign.controllers)

    def task(self, case, scenario, controller, lookahead, seed, cell=None):
        """
        Return the task dict of one run (what a worker needs, and its key).

        ``cell`` (i_eta, i_d, (s0, d0, eta2_0)): a domain-of-attraction start.
        """
        index, overlay, values = case
        c = self.campaign
        run_values = dict(values)
        run_values['guidance.lookahead'] = float(lookahead)
        stated = float(values['guidance.lookahead'])
        start = None if cell is None else [float(x) for x in cell[2]]
        key = run_key(run_values, scenario, controller, seed, c.mode, c.settle, start)
        phase = 'doa' if cell is not None else \
            'sweep' if self.tuned and controller == 'guidance' else 'run'
        return dict(key=key, case=index, overlay=overlay, values=run_values,
                    scenario=asdict(scenario), controller=controller,
                    lookahead=float(lookahead), stated_l0=stated, seed=int(seed),
                    mode=c.mode, settle=c.settle, phase=phase, start=start,
                    cell=None if cell is None else [int(cell[0]), int(cell[1])])

    @property
    def doa_grid(self):
        """Return the DoaGrid of the campaign, None without one."""
        c = self.campaign
        return sc.doa_grid(False, c.doa[:2], c.doa[2]) if c.doa else None

    def doa_tasks(self):
        """Return the grid runs: every case and controller at the case's L0, the first seed."""
        grid = self.doa_grid
        if grid is None:
            return []
        scenario = sc.doa_scenario(grid)
        out = []
        for case in self.cases:
            l0 = float(case[2]['guidance.lookahead'])
            for cell in sc.doa_starts(_Lookahead(l0), grid):
                for n in self.campaign.controllers:
                    out.append(self.task(case, scenario, n, l0, self.campaign.seeds[0], cell))
        return out

    def first_tasks(self):
        """Return the tasks known at the start: the sweep (tuned) or every run."""
        c = self.campaign
        out = []
        for case in self.cases:
            for s in self.scenarios:
                for seed in c.seeds:
                    if self.tuned:
                        for l0 in c.l0_sweep:
                            out.append(self.task(case, s, 'guidance', l0, seed))
                    else:
                        for n in c.controllers:
                            out.append(self.task(case, s, n, case[2]['guidance.lookahead'],
                                                 seed))
        return out + self.doa_tasks()

    def sweep_keys(self, case, scenario):
        """Return {L0: [keys over the seeds]} of K_GL's sweep of (case, scenario)."""
        return {l0: [self.task(case, scenario, 'guidance', l0, seed)['key']
                     for seed in self.campaign.seeds] for l0 in self.campaign.l0_sweep}

    def tuned_tasks(self, case, scenario, best_l0):
        """Return the runs of the other controllers at the best L0 of (case, scenario)."""
        return [self.task(case, scenario, n, best_l0, seed)
                for n in self.others for seed in self.campaign.seeds]

    @property
    def total(self):
        """Return the number of runs of the whole campaign."""
        c = self.campaign
        per = len(c.seeds) * (len(c.l0_sweep) + len(self.others) if self.tuned
                              else len(c.controllers))
        grid = self.doa_grid
        cells = len(grid.d_values) * len(grid.eta_values) if grid else 0
        return len(self.cases) * (len(self.scenarios) * per + cells * len(c.controllers))

    def describe(self):
        """Return what campaign.json holds: the campaign, its cases and the base values."""
        return dict(campaign=self.campaign.describe(), base_digest=digest(self.base),
                    cases=[dict(case=i, overlay=ov) for i, ov, _ in self.cases],
                    scenarios=[asdict(s) for s in self.scenarios], total=self.total,
                    doa=asdict(self.doa_grid) if self.campaign.doa else None)


@dataclass(frozen=True)
class _Lookahead:
    """What scenarios.doa_starts reads of a Setup: L0 [m]."""

    lookahead: float


def best_lookahead(sweep_rows):
    """
    Return the best L0 of K_GL from {L0: [store rows over the seeds]}.

    The lowest mean steady-state RMS d among the L0 that capture on every seed (as
    ``evaluate --l0-sweep``, kite_mpc.evaluation.tuned); the smallest L0 of the sweep
    when none does.
    """
    def score(l0):
        rows = sweep_rows[l0]
        d = [(r.get('metrics') or {}).get('steady_rms_d') for r in rows]
        if not rows or any(r.get('status') != 'ok' for r in rows) or any(
                x is None or not math.isfinite(x) for x in d):
            return math.inf
        return float(np.mean(d))
    return min(sorted(sweep_rows), key=score)


# --------------------------------------------------------------------------- workers

def run_task(task):
    """
    Worker: fly one run; return its store row (never raises: an error is a row too).

    The setup and controllers come from :mod:`kite_mpc.evaluation.runner`'s per-process
    cache, keyed by the resolved values (a new kite, path or L0 builds new ones).
    """
    from kite_mpc.evaluation import runner
    import kite_mpc
    row = {k: task[k] for k in ('key', 'case', 'overlay', 'controller', 'lookahead', 'seed',
                                'mode', 'phase')}
    row['scenario'] = task['scenario']['name']
    if task.get('cell') is not None:
        row['cell'] = task['cell']
    row['worker'] = dict(host=socket.gethostname(), pid=os.getpid(),
                         package=os.path.dirname(os.path.abspath(kite_mpc.__file__)))
    start, started = time.perf_counter(), time.time()
    try:
        setup, controller, built = runner.campaign_controller(task['values'],
                                                              task['controller'], task['mode'])
        scenario = sc.Scenario(**task['scenario'])
        t0 = time.perf_counter()
        tr = sc.simulate(setup, scenario, controller, task['seed'], start=task.get('start'))
        run_time = time.perf_counter() - t0
        m = mt.run_metrics(tr, task['stated_l0'], setup.budget, setup.capture,
                           uses_mpc=task['controller'] in ctl.MPC_COSTS,
                           settle=task['settle'])
        values = asdict(m)
        values['fallbacks'] = dict(m.fallbacks)
        row['metrics'] = {k: v for k, v in values.items() if k not in TIMING_METRICS}
        row['timing'] = {k: values[k] for k in TIMING_METRICS}
        row['timing'].update(run_time=run_time, build_time=built,
                             budget=None if task['mode'] == 'deterministic' else setup.budget)
        row['status'], row['error'] = 'ok', None
        if task.get('save_runs'):
            row['ticks'] = tr.to_rows()
    except Exception as exc:   # noqa: BLE001 - recorded, the campaign goes on
        row['status'] = 'error'
        row['error'] = f'{type(exc).__name__}: {exc}\n' + traceback.format_exc(limit=8)
        row['metrics'], row['timing'] = {}, {}
    row['timing'].update(task_time=time.perf_counter() - start, started=started,
                         finished=time.time())   # epoch [s]: gaps between a worker's runs
    return row


# --------------------------------------------------------------------------- the driver

class Interrupted(Exception):
    """The campaign was stopped (SIGINT): what finished is in the store."""


def connect(scheduler=None, workers=None, timeout=CONNECT_TIMEOUT):
    """
    Return (client, cluster or None): a running scheduler's, else a LocalCluster's.

    ``scheduler`` None: ``DASK_SCHEDULER_ADDRESS`` if set, else a LocalCluster of
    ``workers`` processes (default min(2, CPUs)), one thread each. Raises CampaignError
    if the scheduler cannot be reached within ``timeout`` [s].
    """
    import logging
    from distributed import Client, LocalCluster
    address = scheduler or os.environ.get('DASK_SCHEDULER_ADDRESS') or None
    if address:
        try:
            client = Client(address, timeout=f'{float(timeout)}s')
        except (OSError, TimeoutError, ValueError) as err:
            raise CampaignError(f'cannot reach the Dask scheduler {address}: '
                                f'{type(err).__name__}: {err}') from None
        return client, None
    n = int(workers) if workers else sc.env_jobs()
    if n < 1:
        raise CampaignError('--workers must be >= 1')
    # the worker processes start with SIGINT ignored (inherited through exec): a Ctrl-C
    # in the terminal, which reaches the whole process group, is the client's alone
    main = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                               dashboard_address=':0', silence_logs=logging.ERROR)
    finally:
        if main:
            signal.signal(signal.SIGINT, previous)
    return cluster.get_client(), cluster


def check_plan_file(out, plan):
    """Raise CampaignError if OUT holds another campaign's plan."""
    path = Path(out) / PLAN_FILE
    if not path.is_file():
        return
    try:
        old = json.loads(path.read_text())
    except ValueError:
        raise CampaignError(f'{path} is not a campaign description: choose another --out') \
            from None
    new = json.loads(dumps(plan.describe()))
    old = old.get('plan') or {}
    for p in (old, new):     # where the base file lies does not matter, its values do
        p.get('campaign', {}).pop('config', None)
    if old != new:
        mine, theirs = new['campaign'], old.get('campaign', {})
        differ = sorted(k for k in set(mine) | set(theirs) if mine.get(k) != theirs.get(k))
        what = ', '.join(differ) or 'base parameter values'
        raise CampaignError(f'{out} holds another campaign (it differs in: {what}); '
                            f'choose another --out')


def run_campaign(plan, out, scheduler=None, workers=None, save_runs=False, retry_errors=False,
                 progress=True, stream=None, connect_timeout=CONNECT_TIMEOUT):
    """
    Run what the store in ``out`` does not hold yet; return a summary dict.

    Keys: total, skipped (done before), ran, errors (this time), wall_time [s] from the
    first submission to the last row stored, address, local, workers. Raises
    CampaignError (bad input, unreachable scheduler: before anything is written) or
    Interrupted (SIGINT; the finished runs are in the store).
    """
    from distributed import as_completed
    stream = sys.stderr if stream is None else stream
    check_plan_file(out, plan)
    store = Store(out)
    done = {k: r for k, r in store.load().items()
            if r.get('status') == 'ok' or (r.get('status') == 'error' and not retry_errors)}
    client, cluster = connect(scheduler, workers, connect_timeout)   # nothing written yet
    try:     # every worker imports the package now, not in its first run
        client.run(_warm_up)
    except KeyboardInterrupt:
        _shutdown(client, cluster, {})
        raise
    start = time.monotonic()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _write_atomically(out / PLAN_FILE, json.dumps(
        dict(plan=json.loads(dumps(plan.describe()))), indent=1, sort_keys=True) + '\n')
    store.open()
    if save_runs:
        (out / 'runs').mkdir(exist_ok=True)
    skipped = sum(1 for t in _all_known_keys(plan, done) if t in done)
    if skipped:
        print(f'campaign: {skipped} of {plan.total} runs already in the store {store.path}: '
              f'skipped', file=stream)
    bar = _bar(plan.total, skipped, progress, stream)
    ran = errors = 0
    futures = {}
    pending_groups = {}

    def submit(tasks, priority):
        out_futures = []
        for t in tasks:
            if t['key'] in done:
                continue
            t = dict(t, save_runs=bool(save_runs))
            f = client.submit(run_task, t, key=f'kite-run-{t["key"]}', pure=False,
                              priority=priority, retries=0)
            futures[f] = t
            out_futures.append(f)
        return out_futures

    def tuned_ready(group):
        case, s = group
        keys = plan.sweep_keys(case, s)
        if not all(k in done for ks in keys.values() for k in ks):
            return None
        return plan.tuned_tasks(case, s, best_lookahead(
            {l0: [done[k] for k in ks] for l0, ks in keys.items()}))

    try:
        first = submit(plan.first_tasks(), 0)
        if plan.tuned:
            for case in plan.cases:
                for s in plan.scenarios:
                    later = tuned_ready((case, s))
                    if later is None:
                        pending_groups[(case[0], s.name)] = (case, s)
                    else:
                        first += submit(later, 1)   # their sweep is already in the store
        ac = as_completed(first)
        for fut in ac:
            task = futures.pop(fut)
            try:
                row = fut.result()
            except Exception as exc:   # noqa: BLE001 - e.g. KilledWorker after retries
                row = _error_row(task, exc)
            fut.release()
            ticks = row.pop('ticks', None)
            if ticks is not None:
                _write_ticks(out / 'runs' / f'{row["key"]}.csv', ticks, row)
            store.append(row)
            done[row['key']] = json.loads(dumps(row))
            ran += 1
            errors += row['status'] != 'ok'
            bar.update(1)
            if plan.tuned and task['phase'] == 'sweep':
                gid = (task['case'], task['scenario']['name'])
                if gid in pending_groups:
                    later = tuned_ready(pending_groups[gid])
                    if later is not None:
                        del pending_groups[gid]
                        for f in submit(later, 1):
                            ac.add(f)
    except KeyboardInterrupt:
        bar.close()
        store.close()
        _shutdown(client, cluster, futures)
        stored = len(Store(out).load())      # as on disk (the signal may cut a bookkeeping)
        raise Interrupted(f'interrupted: {stored} of {plan.total} runs in the store; start '
                          f'it again with the same --out to finish') from None
    wall = time.monotonic() - start
    bar.close()
    store.close()
    address = client.scheduler.address
    n_workers = len(client.scheduler_info().get('workers', {}))
    _shutdown(client, cluster, futures)
    return dict(total=plan.total, skipped=skipped, ran=ran, errors=errors, wall_time=wall,
                address=address, local=cluster is not None, workers=n_workers)


def _warm_up():
    """Worker: import what a run needs (casadi, the evaluation) before the first run."""
    from kite_mpc.evaluation import runner  # noqa: F401
    try:
        from kite_mpc import mpc  # noqa: F401 - casadi
    except ImportError:
        pass
    return os.getpid()


def _all_known_keys(plan, done):
    """Return the keys of the runs known without running anything more."""
    keys = [t['key'] for t in plan.first_tasks()]
    if plan.tuned:
        for case in plan.cases:
            for s in plan.scenarios:
                sweep = plan.sweep_keys(case, s)
                if all(k in done for ks in sweep.values() for k in ks):
                    best = best_lookahead({l0: [done[k] for k in ks]
                                           for l0, ks in sweep.items()})
                    keys += [t['key'] for t in plan.tuned_tasks(case, s, best)]
    return keys


def _write_atomically(path, text):
    """Write ``text`` to ``path`` through a temporary file and a rename (never half)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix='.tmp-')
    with os.fdopen(fd, 'w') as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)


def _error_row(task, exc):
    row = {k: task[k] for k in ('key', 'case', 'overlay', 'controller', 'lookahead', 'seed',
                                'mode', 'phase')}
    row.update(scenario=task['scenario']['name'], status='error', metrics={}, timing={},
               error=f'{type(exc).__name__}: {exc}', worker=None)
    if task.get('cell') is not None:
        row['cell'] = task['cell']
    return row


def _write_ticks(filename, ticks, row):
    """Write a run's per-tick CSV atomically (a store row implies its file)."""
    tr = mt.Trajectory.from_rows(ticks, meta=dict(key=row['key']))
    fd, tmp = tempfile.mkstemp(dir=filename.parent, prefix='.tmp-', suffix='.csv')
    os.close(fd)
    mt.write_csv(tr, tmp)
    os.replace(tmp, filename)


def _bar(total, initial, enabled, stream):
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, unit='run', desc='campaign', file=stream,
                disable=not enabled, dynamic_ncols=True, smoothing=0.1)


def _shutdown(client, cluster, futures):
    try:
        if futures:
            client.cancel(list(futures))
        client.close(timeout=5)
    except Exception:   # noqa: BLE001 - shutting down anyway
        pass
    if cluster is not None:
        try:
            cluster.close(timeout=10)
        except Exception:   # noqa: BLE001
            pass


# --------------------------------------------------------------------------- command line

def campaign_parser():
    """Return the argument parser of ``evaluate campaign``."""
    p = argparse.ArgumentParser(
        prog='evaluate campaign',
        description='Run a campaign (YAML and/or flags) on Dask: a LocalCluster, or a '
                    'running scheduler with --scheduler. Every finished run is appended to '
                    'OUT/runs.jsonl; started again with the same --out it skips what is '
                    'done. Writes the report (evaluate report OUT) at the end.')
    p.add_argument('campaign', nargs='?', help='campaign YAML (docs/campaigns.md)')
    p.add_argument('--out', required=True, help='output folder: store, plan, report')
    p.add_argument('--scheduler', default=None,
                   help='address of a running Dask scheduler, tcp://HOST:PORT (default: '
                        'DASK_SCHEDULER_ADDRESS, else a LocalCluster on this machine)')
    p.add_argument('--workers', type=int, default=None,
                   help='worker processes of the LocalCluster (default: min(2, CPUs))')
    p.add_argument('--save-runs', action='store_true',
                   help='also write every run as a per-tick CSV OUT/runs/<key>.csv')
    p.add_argument('--retry-errors', action='store_true',
                   help='run again the runs the store holds as errors')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--connect-timeout', type=float, default=CONNECT_TIMEOUT,
                   help='[s] to reach --scheduler before giving up (default %(default)s)')
    g = p.add_argument_group('overrides of the YAML (or the whole description without one)')
    g.add_argument('--config', default=None, help='base parameter file (over the shipped YAML)')
    g.add_argument('--scenarios', nargs='+', metavar='NAME', default=None)
    g.add_argument('--controllers', nargs='+', metavar='NAME', default=None)
    g.add_argument('--l0-sweep', type=float, nargs='+', metavar='L0', default=None)
    g.add_argument('--seeds', type=int, default=None, help='seeds 1..N')
    g.add_argument('--duration', type=float, default=None, help='[s] of every run')
    g.add_argument('--settle', type=float, default=None, help='[s] before the steady state')
    g.add_argument('--mode', choices=ctl.BUDGET_MODES, default=None,
                   help='MPC budget: deterministic (no deadline, iteration cap; default) or '
                        'wall_clock (the deadline of mpc.solve_budget, for timing studies)')
    g.add_argument('--cases', type=int, default=None, help='sampled cases')
    g.add_argument('--sample-seed', type=int, default=None, help='campaign seed of the sampling')
    g.add_argument('--range', action='append', default=[], metavar='NAME=MIN:MAX[:log]',
                   help='a sampled parameter (repeatable)')
    return p


def _doc_from_args(args):
    import yaml
    doc, base = {}, '.'
    if args.campaign:
        try:
            with open(args.campaign) as handle:
                doc = yaml.safe_load(handle) or {}
        except OSError as err:
            raise CampaignError(f'cannot read campaign {args.campaign}: {err.strerror}') \
                from None
        except yaml.YAMLError as err:
            raise CampaignError(f'campaign {args.campaign} is not YAML: {err}') from None
        if not isinstance(doc, dict):
            raise CampaignError(f'campaign {args.campaign}: expected a mapping')
        base = Path(args.campaign).resolve().parent
    for key, value in (('config', args.config), ('scenarios', args.scenarios),
                       ('controllers', args.controllers), ('l0_sweep', args.l0_sweep),
                       ('seeds', args.seeds), ('duration', args.duration),
                       ('settle', args.settle), ('mode', args.mode), ('cases', args.cases),
                       ('seed', args.sample_seed)):
        if value is not None:
            doc[key] = value
    if args.config is not None:
        base = '.'
        doc['config'] = str(Path(args.config).resolve()) if Path(args.config).is_file() \
            else args.config
    for text in args.range:
        name, _, spec = text.partition('=')
        parts = spec.split(':')
        if not name or len(parts) not in (2, 3):
            raise CampaignError(f'--range {text!r}: expected NAME=MIN:MAX[:log]')
        try:
            value = [float(parts[0]), float(parts[1])] + parts[2:]
        except ValueError:
            raise CampaignError(f'--range {text!r}: MIN and MAX must be numbers') from None
        doc.setdefault('parameters', {})
        doc['parameters'] = dict(doc['parameters'] or {}, **{name: value})
    return doc, base


def main_campaign(argv):
    """Run ``evaluate campaign``; return the exit code (2: bad input, 130: interrupted)."""
    args = campaign_parser().parse_args(argv)
    try:
        doc, base = _doc_from_args(args)
        plan = Plan.make(make_campaign(doc, base))
        if args.workers is not None and args.workers < 1:
            raise CampaignError('--workers must be >= 1')
        print(f'campaign {plan.campaign.name}: {len(plan.cases)} case(s) x '
              f'{len(plan.scenarios)} scenario(s) x {len(plan.campaign.seeds)} seed(s), '
              f'{plan.total} runs, budget mode {plan.campaign.mode}', file=sys.stderr)
        summary = run_campaign(plan, args.out, args.scheduler, args.workers, args.save_runs,
                               args.retry_errors, progress=not args.no_progress,
                               connect_timeout=args.connect_timeout)
    except CampaignError as err:
        print(f'evaluate campaign: {err}', file=sys.stderr)
        return 2
    except Interrupted as err:
        print(f'evaluate campaign: {err}', file=sys.stderr)
        return 130
    except KeyboardInterrupt:     # before the first run was submitted
        print('evaluate campaign: interrupted before any run', file=sys.stderr)
        return 130
    where = 'LocalCluster' if summary['local'] else 'scheduler'
    print(f"campaign: {summary['total']} runs; {summary['skipped']} already in the store "
          f"(skipped), {summary['ran']} run now ({summary['errors']} errors) on the "
          f"{where} {summary['address']} in {summary['wall_time']:.1f} s")
    from kite_mpc.evaluation import report
    report.main_report([args.out])
    return 0


def main(argv=None):
    """Dispatch ``evaluate campaign`` / ``evaluate report``; return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == 'report':
        from kite_mpc.evaluation import report
        return report.main_report(argv[1:])
    return main_campaign(argv[1:] if argv and argv[0] == 'campaign' else argv)
