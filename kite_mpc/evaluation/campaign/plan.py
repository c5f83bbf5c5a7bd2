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
The plan of a campaign: its resolved cases, the runs (tasks) and the order of the phases.

With an L0 sweep, K_GL's runs come first; the best L0 of each (case, scenario)
(:func:`kite_mpc.evaluation.store.best_lookahead`) decides the other controllers' runs.
The plan is written into OUT (:data:`~kite_mpc.evaluation.store.PLAN_FILE`) and a restart
must match it.
"""

from dataclasses import asdict, dataclass
import json
import os
from pathlib import Path
import tempfile

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.campaign.sampling import (base_values, case_values, digest, run_key,
                                                   sample_cases)
from kite_mpc.evaluation.campaign.spec import Campaign, CampaignError, parameter_spec
from kite_mpc.evaluation.store import best_lookahead, dumps, PLAN_FILE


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
            parameter_spec(n)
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

    def swept_tasks(self, case, scenario, done):
        """
        Return the runs at the best L0 of (case, scenario), None until its sweep is done.

        ``done`` {key: store row}: K_GL's sweep over every seed must be in it.
        """
        keys = self.sweep_keys(case, scenario)
        if not all(k in done for ks in keys.values() for k in ks):
            return None
        return self.tuned_tasks(case, scenario, best_lookahead(
            {l0: [done[k] for k in ks] for l0, ks in keys.items()}))

    def known_keys(self, done):
        """Return the keys of the runs known without running anything more."""
        keys = [t['key'] for t in self.first_tasks()]
        if self.tuned:
            for case in self.cases:
                for s in self.scenarios:
                    keys += [t['key'] for t in self.swept_tasks(case, s, done) or []]
        return keys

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


def write_plan_file(out, plan):
    """Write the plan into OUT (atomically: a restart never reads half of it)."""
    _write_atomically(Path(out) / PLAN_FILE, json.dumps(
        dict(plan=json.loads(dumps(plan.describe()))), indent=1, sort_keys=True) + '\n')


def _write_atomically(path, text):
    """Write ``text`` to ``path`` through a temporary file and a rename (never half)."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix='.tmp-')
    with os.fdopen(fd, 'w') as handle:
        handle.write(text)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
