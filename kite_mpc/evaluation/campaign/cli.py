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
``evaluate campaign`` and ``evaluate report``: the command line of campaigns.

    evaluate campaign [CAMPAIGN.yaml] --out OUT [--scheduler tcp://HOST:PORT] [--workers N]
                      [--save-runs] [--mode deterministic|wall_clock] [overrides ...]
    evaluate report OUT
"""

import argparse
from pathlib import Path
import sys

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation.campaign.cluster import CONNECT_TIMEOUT
from kite_mpc.evaluation.campaign.plan import Plan
from kite_mpc.evaluation.campaign.run import Interrupted, run_campaign
from kite_mpc.evaluation.campaign.spec import CampaignError, make_campaign, read_yaml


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
    doc, base = {}, '.'
    if args.campaign:
        doc = read_yaml(args.campaign)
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
    from kite_mpc.evaluation import report   # matplotlib: not in the workers' imports
    report.main_report([args.out])
    return 0


def main(argv=None):
    """Dispatch ``evaluate campaign`` / ``evaluate report``; return the exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == 'report':
        from kite_mpc.evaluation import report
        return report.main_report(argv[1:])
    return main_campaign(argv[1:] if argv and argv[0] == 'campaign' else argv)
