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

"""One run of a campaign, as a Dask worker flies it: a task dict in, a store row out."""

from dataclasses import asdict
import logging
import os
import socket
import time
import traceback

from kite_mpc.evaluation import controllers as ctl
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import scenarios as sc

#: metrics of a run that depend on the wall clock (never compared between runs)
TIMING_METRICS = ('step_median', 'step_p99', 'late_share')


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


def error_row(task, exc):
    """Return the store row of a task whose run never returned (the worker died)."""
    row = {k: task[k] for k in ('key', 'case', 'overlay', 'controller', 'lookahead', 'seed',
                                'mode', 'phase')}
    row.update(scenario=task['scenario']['name'], status='error', metrics={}, timing={},
               error=f'{type(exc).__name__}: {exc}', worker=None)
    if task.get('cell') is not None:
        row['cell'] = task['cell']
    return row


class _NoHeartbeatAfterTheScheduler(logging.Filter):
    """Drop a worker's 'failed to communicate with scheduler during heartbeat' record."""

    def filter(self, record):
        return not record.getMessage().startswith(
            'Failed to communicate with scheduler during heartbeat')


def quiet_heartbeat():
    """
    Worker of a LocalCluster: no heartbeat failure (with its traceback) on the terminal.

    When the campaign stops (its end, Ctrl-C), the cluster closes the scheduler while a
    worker busy with a run may still send its heartbeat: distributed logs that as an ERROR
    with a traceback, on the terminal the workers share with the client. The client sees
    a worker that really lost its scheduler by itself (its runs fail or the scheduler drops
    it); the record says nothing more. Only for the campaign's own LocalCluster.
    """
    logging.getLogger('distributed.worker').addFilter(_NoHeartbeatAfterTheScheduler())
    return os.getpid()


def warm_up():
    """Worker: import what a run needs (casadi, the evaluation) before the first run."""
    from kite_mpc.evaluation import runner  # noqa: F401
    try:
        from kite_mpc import mpc  # noqa: F401 - casadi
    except ImportError:
        pass
    return os.getpid()
