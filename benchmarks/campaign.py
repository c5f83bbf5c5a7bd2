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
Campaign throughput on Dask: 1 and 2 local workers and a scheduler with two workers.

    . scripts/env.sh
    python benchmarks/campaign.py [--cases 16] [--duration 10] [--controllers ...]

One campaign (eight_paper, ``--cases`` sampled kite masses, every controller at the
config's L0, deterministic budget) runs three times into fresh folders: on a LocalCluster
of 1 worker, of 2 workers, and through a ``dask scheduler`` with two ``dask worker``
processes started here on 127.0.0.1 (``--no-nanny``, one thread each). Per configuration:

* runs/s = runs / wall, wall from the first submission to the last row stored (cluster
  start-up and the workers' imports excluded: ``run_campaign`` warms the workers first);
* task = the time a run takes inside its worker (``timing.task_time``: set-up and
  controllers from the worker's cache, the closed loop, the metrics);
* dispatch overhead per run = the mean gap between the end of a run and the start of the
  next on the same worker (``timing.finished`` -> ``started``): what Dask, the
  serialisation and the store add between runs, start-up and the tail left out;
* idle share = (wall x workers - sum of task times) / (wall x workers): everything a
  worker was not running a run, the last runs' tail included.

The Dask overhead must stay under 5 % of a run's time: dispatch overhead / mean task.
The stores must hold identical metrics (printed); ``x first`` is runs/s against the
first configuration (1 local worker by default).
"""

import argparse
from pathlib import Path
import shutil
import sys
import tempfile

import numpy as np

from kite_mpc.evaluation import campaign as cp
from kite_mpc.evaluation.campaign.cluster import start_processes, stop_processes
from kite_mpc.evaluation.store import Store

#: the overhead bound of issue 24: Dask's dispatch overhead per run / a run's time
OVERHEAD_BOUND = 0.05


def measure(plan, out, workers, scheduler=None):
    """Run the plan into ``out``; return the statistics of one configuration."""
    summary = cp.run_campaign(plan, out, scheduler=scheduler, workers=workers,
                              progress=False)
    rows = list(Store(out).load().values())
    task = np.array([r['timing']['task_time'] for r in rows])
    gaps = []
    for pid in {r['worker']['pid'] for r in rows}:
        mine = sorted((r['timing']['started'], r['timing']['finished']) for r in rows
                      if r['worker']['pid'] == pid)
        gaps += [b[0] - a[1] for a, b in zip(mine, mine[1:])]
    wall, n = summary['wall_time'], len(rows)
    used = summary['workers'] or workers
    return dict(runs=n, wall=wall, rate=n / wall, task=float(np.mean(task)),
                gap=float(np.mean(gaps)) if gaps else float('nan'),
                idle=(wall * used - float(np.sum(task))) / (wall * used), workers=used,
                errors=summary['errors'],
                metrics={r['key']: r['metrics'] for r in rows})


def main(argv=None):
    """Run the benchmark; print the table; return 0 (1 if the overhead bound is broken)."""
    p = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    p.add_argument('--cases', type=int, default=16, help='sampled kites (runs = cases x '
                                                          'controllers)')
    p.add_argument('--duration', type=float, default=10.0, help='[s] simulated per run')
    p.add_argument('--controllers', nargs='+', default=['guidance', 'mpc_strict'])
    p.add_argument('--local', type=int, nargs='+', default=[1, 2], metavar='N',
                   help='LocalCluster sizes to measure (default 1 2)')
    p.add_argument('--scheduler', default=None,
                   help='use this running scheduler (two workers) instead of starting one')
    p.add_argument('--out', default=None, help='keep the stores here (default: a temporary '
                                               'folder, removed)')
    args = p.parse_args(argv)
    plan = cp.Plan.make(cp.make_campaign(dict(
        name='benchmark', scenarios=['eight_paper'], controllers=args.controllers,
        duration=args.duration, cases=args.cases, seed=1,
        parameters={'kite.mass': [15.0, 30.0]})))
    root = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix='kite_campaign_'))
    results = {}
    try:
        for workers in args.local:
            label = f'local, {workers} worker' + ('s' if workers > 1 else '')
            folder = root / f'local_{workers}'
            shutil.rmtree(folder, ignore_errors=True)
            results[label] = measure(plan, folder, workers)
        address, procs = (args.scheduler, []) if args.scheduler else \
            start_processes(2, root, timeout=120.0)
        try:
            shutil.rmtree(root / 'scheduler_2workers', ignore_errors=True)
            results['scheduler, 2 workers'] = measure(plan, root / 'scheduler_2workers', 2,
                                                      scheduler=address)
        finally:
            stop_processes(procs)
    finally:
        if not args.out:
            shutil.rmtree(root, ignore_errors=True)
    base = next(iter(results.values()))
    print(f'campaign benchmark: {plan.total} runs (eight_paper, {args.duration:g} s each, '
          f'{", ".join(args.controllers)}, {args.cases} kites), deterministic budget')
    print(f'{"configuration":24s} {"runs":>5s} {"wall [s]":>9s} {"runs/s":>7s} '
          f'{"x first":>10s} {"task [s]":>9s} {"gap [ms]":>9s} {"gap/task":>9s} '
          f'{"idle":>6s}')
    worst = 0.0
    for label, r in results.items():
        share = r['gap'] / r['task']
        worst = max(worst, share)
        print(f'{label:24s} {r["runs"]:5d} {r["wall"]:9.2f} {r["rate"]:7.3f} '
              f'{r["rate"] / base["rate"]:10.2f} {r["task"]:9.3f} {1e3 * r["gap"]:9.2f} '
              f'{100 * share:8.2f}% {100 * r["idle"]:5.1f}%')
    same = all(r['metrics'] == base['metrics'] for r in results.values())
    print(f'metrics identical in every store: {"yes" if same else "NO"}; errors: '
          f'{sum(r["errors"] for r in results.values())}')
    ok = worst < OVERHEAD_BOUND
    print(f'Dask dispatch overhead per run: at most {100 * worst:.2f} % of a run '
          f'({"within" if ok else "ABOVE"} the {100 * OVERHEAD_BOUND:.0f} % bound)')
    return 0 if ok and same else 1


if __name__ == '__main__':
    sys.exit(main())
