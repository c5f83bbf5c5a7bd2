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
A campaign on Dask: submit what the store does not hold, append every row as it comes in.

:func:`run_campaign` submits the runs known at the start (K_GL's sweep, or every run),
then each (case, scenario)'s other controllers once its sweep is in the store; a run
that raises is a row too, a killed worker's run is run again by Dask, and a Ctrl-C
(:class:`Interrupted`) leaves the finished runs in the store for a restart to skip.
"""

import json
import os
from pathlib import Path
import sys
import tempfile
import time

from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation.campaign.cluster import connect, CONNECT_TIMEOUT, shutdown
from kite_mpc.evaluation.campaign.plan import check_plan_file, write_plan_file
from kite_mpc.evaluation.campaign.task import error_row, quiet_heartbeat, run_task, warm_up
from kite_mpc.evaluation.store import dumps, Store


class Interrupted(Exception):
    """The campaign was stopped (SIGINT): what finished is in the store."""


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
        client.run(warm_up)
        if cluster is not None:
            client.run(quiet_heartbeat)
    except KeyboardInterrupt:
        shutdown(client, cluster, {})
        raise
    start = time.monotonic()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    write_plan_file(out, plan)
    store.open()
    if save_runs:
        (out / 'runs').mkdir(exist_ok=True)
    skipped = sum(1 for t in plan.known_keys(done) if t in done)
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

    try:
        first = submit(plan.first_tasks(), 0)
        if plan.tuned:
            for case in plan.cases:
                for s in plan.scenarios:
                    later = plan.swept_tasks(case, s, done)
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
                row = error_row(task, exc)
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
                    later = plan.swept_tasks(*pending_groups[gid], done)
                    if later is not None:
                        del pending_groups[gid]
                        for f in submit(later, 1):
                            ac.add(f)
    except KeyboardInterrupt:
        bar.close()
        store.close()
        shutdown(client, cluster, futures)
        stored = len(Store(out).load())      # as on disk (the signal may cut a bookkeeping)
        raise Interrupted(f'interrupted: {stored} of {plan.total} runs in the store; start '
                          f'it again with the same --out to finish') from None
    wall = time.monotonic() - start
    bar.close()
    store.close()
    address = client.scheduler.address
    n_workers = len(client.scheduler_info().get('workers', {}))
    shutdown(client, cluster, futures)
    return dict(total=plan.total, skipped=skipped, ran=ran, errors=errors, wall_time=wall,
                address=address, local=cluster is not None, workers=n_workers)


def _write_ticks(filename, ticks, row):
    """Write a run's per-tick CSV atomically (a store row implies its file)."""
    tr = mt.Trajectory.from_rows(ticks, meta=dict(key=row['key']))
    fd, tmp = tempfile.mkstemp(dir=filename.parent, prefix='.tmp-', suffix='.csv')
    os.close(fd)
    mt.write_csv(tr, tmp)
    os.replace(tmp, filename)


def _bar(total, initial, enabled, stream):
    """Return the progress bar (tqdm; disabled: counts, prints nothing)."""
    from tqdm import tqdm
    return tqdm(total=total, initial=initial, unit='run', desc='campaign', file=stream,
                disable=not enabled, dynamic_ncols=True, smoothing=0.1)
