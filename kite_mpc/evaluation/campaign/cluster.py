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
The Dask side of a campaign: reach a scheduler or start a LocalCluster, and shut it down.

:func:`start_processes` / :func:`stop_processes` start and stop a real ``dask scheduler``
and ``dask worker`` processes on 127.0.0.1 (the tests and benchmarks/campaign.py).
"""

import os
from pathlib import Path
import signal
import socket
import subprocess
import sys
import threading

from kite_mpc.evaluation import scenarios as sc
from kite_mpc.evaluation.campaign.spec import CampaignError

#: [s] how long to try to reach a scheduler before giving up
CONNECT_TIMEOUT = 10.0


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


def shutdown(client, cluster, futures):
    """Cancel ``futures``, close the client and a LocalCluster (errors ignored)."""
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


def free_port():
    """Return a TCP port free on 127.0.0.1 now."""
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def start_processes(workers, cwd, timeout=60.0):
    """
    Start `dask scheduler` and ``workers`` `dask worker` processes; return (address, procs).

    On 127.0.0.1, one thread per worker, no nanny, no dashboard; ``procs`` is the
    scheduler first, then the workers. Returns once all workers are connected (within
    ``timeout`` [s], else TimeoutError after stopping them).
    """
    dask = str(Path(sys.executable).parent / 'dask')
    port = free_port()
    address = f'tcp://127.0.0.1:{port}'
    quiet = dict(cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    procs = [subprocess.Popen([dask, 'scheduler', '--host', '127.0.0.1', '--port', str(port),
                               '--no-dashboard'], **quiet)]
    try:
        from distributed import Client
        with Client(address, timeout=f'{float(timeout)}s') as client:
            for _ in range(workers):
                procs.append(subprocess.Popen(
                    [dask, 'worker', address, '--nthreads', '1', '--no-nanny',
                     '--no-dashboard', '--host', '127.0.0.1'], **quiet))
            client.wait_for_workers(workers, timeout=timeout)
    except BaseException:
        stop_processes(procs)
        raise
    return address, procs


def stop_processes(procs):
    """Terminate the processes (the workers first); kill one that does not end in 10 s."""
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
    for p in procs:
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
