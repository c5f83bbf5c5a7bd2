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
Test-session set-up: every run gets its own ROS_DOMAIN_ID and ROS_LOG_DIR.

The domain is claimed with an exclusive lock file, so concurrent test runs on the
same machine (two developers, CI and a benchmark) never see each other's topics.
Child processes started by the tests inherit both variables.
"""

import fcntl
import os
from pathlib import Path
import sys
import tempfile

import pytest

# the benchmarks import each other by name (scripts run from benchmarks/ have it on
# sys.path); the tests that reuse them do the same
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'benchmarks'))

_held_lock = None   # the claimed domain's lock file, open for the whole session
_config = None      # the session's pytest config (pytest_configure)


def pytest_configure(config):
    global _held_lock, _config
    _config = config
    # a pytest-xdist worker inherits its controller's environment: each claims its own
    worker = os.environ.get('PYTEST_XDIST_WORKER')
    if worker and os.environ.get('KITE_MPC_TEST_DOMAIN_WORKER') != worker:
        os.environ.pop('KITE_MPC_TEST_DOMAIN_ID', None)
        os.environ['KITE_MPC_TEST_DOMAIN_WORKER'] = worker
    if 'KITE_MPC_TEST_DOMAIN_ID' not in os.environ:
        from ros_processes import claim_domain_id
        domain_id, _held_lock = claim_domain_id()
        os.environ['KITE_MPC_TEST_DOMAIN_ID'] = str(domain_id)
    os.environ['ROS_DOMAIN_ID'] = os.environ['KITE_MPC_TEST_DOMAIN_ID']
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='kite_mpc_roslog_'))
    os.environ.setdefault('ROS_LOCALHOST_ONLY', '0')
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')


#: solver sizes the integration tests start nodes with (the default and the rebuild test's)
_NODE_TEST_INTERVALS = (20, 12)


#: tries of an integration test: real processes on a shared 2-vCPU VM are stalled now and
#: then (up to ~0.26 s seen); a real regression fails every try, a stall does not repeat
INTEGRATION_RERUNS = 1


#: pytest-xdist group of the tests judged on real time: one worker runs them one at a time
REAL_TIME_GROUP = 'real_time'


def pytest_collection_modifyitems(config, items):
    """
    Retry integration and wall-clock tests up to INTEGRATION_RERUNS times.

    On pytest-xdist's workers (``--dist loadgroup``, scripts/test.sh) they are one group:
    real-time tests never run beside each other, only beside the core tests of the other
    worker (one busy process to them, as on a shared machine); the rest go by file, and so
    do the integration tests marked ``untimed`` (a deterministic budget in one process, a
    lone node's exit: their verdict does not depend on the machine's timing, and they load
    the other worker no more than a core test; a flight of the nodes beside a real-time
    test does: one made a tick test rerun, so flights stay in the group).
    """
    for item in items:
        retried = item.get_closest_marker('integration') or item.get_closest_marker('wallclock')
        if retried and not item.get_closest_marker('flaky'):
            item.add_marker(pytest.mark.flaky(reruns=INTEGRATION_RERUNS, reruns_delay=1))
        # ('untimed': processes whose verdict holds under any load, beside the group)
        timed = retried and not item.get_closest_marker('untimed')
        # the rest by file: a file's module fixtures are set up on one worker, once
        item.add_marker(pytest.mark.xdist_group(REAL_TIME_GROUP if timed
                                                else item.nodeid.split('::')[0]))


def pytest_runtest_logreport(report):
    """Print why a test is tried again (the rerun summary has no traceback)."""
    if os.environ.get('PYTEST_XDIST_WORKER'):
        return    # the controller gets the report too and prints it on its terminal
    if report.outcome == 'rerun' and report.longrepr is not None:
        crash = getattr(report.longrepr, 'reprcrash', None)
        why = crash.message if crash is not None else str(report.longrepr)
        lines = why.strip().splitlines() or ['?']
        where = f' ({crash.path}:{crash.lineno})' if crash is not None else ''
        line = f'RERUN {report.nodeid} [{report.when}]: {lines[0][:300]}{where}'
        reporter = _config.pluginmanager.get_plugin('terminalreporter') if _config else None
        if reporter is not None:
            reporter.write_line(line)
        else:
            print(line, file=sys.stderr, flush=True)


def pytest_collection_finish(session):
    """
    Compile the shipped JIT solvers once before node tests run (cold cache, e.g. new CI).

    The nodes compile at start-up when ``mpc.jit`` is true and reuse the on-disk cache
    afterwards; a cold compile takes seconds, longer than a test's start-up or rebuild
    window. Building the solvers here fills the same cache the node processes read.
    """
    if not any(item.get_closest_marker('integration') for item in session.items):
        return
    from dataclasses import replace
    from kite_mpc.nodes.parameters import (default_params_file, kite_params, load_yaml_values,
                                           mpc_params)
    from kite_mpc.ocp import KiteOcp
    from kite_mpc.prediction_model import PredictionModel
    values = load_yaml_values(default_params_file())
    params = mpc_params(values)
    if not params.jit:
        return
    # pytest-xdist's workers each come here: the first compiles, the other waits and loads
    # (without the lock, e.g. another user's file, both compile: the cache writes atomically)
    lock = None
    try:
        lock = open(Path(tempfile.gettempdir()) / 'kite_mpc_jit_warm.lock', 'a')
        fcntl.flock(lock, fcntl.LOCK_EX)
    except OSError:
        if lock is not None:
            lock.close()
        lock = None
    try:
        for intervals in _NODE_TEST_INTERVALS:   # the NLP the nodes build: with their model
            prm = replace(params, intervals=intervals)
            KiteOcp(prm, PredictionModel.from_params(prm, kite_params(values),
                                                     values['mpc.sample_period']))
    finally:
        if lock is not None:
            lock.close()


def pytest_sessionfinish(session, exitstatus):
    """End any child process a test left running (the fixtures stop them normally)."""
    try:
        from ros_processes import kill_leftovers
    except ImportError:  # pragma: no cover - the helper sits next to this file
        return
    kill_leftovers()


@pytest.fixture(scope='session')
def ros():
    """Initialise rclpy once for the test process (the probes' context); shut down at end."""
    import rclpy
    rclpy.init()
    try:
        yield
    finally:
        rclpy.try_shutdown()


def pytest_report_header(config):
    return (f"ROS_DOMAIN_ID={os.environ.get('ROS_DOMAIN_ID')} "
            f"ROS_LOG_DIR={os.environ.get('ROS_LOG_DIR')}")
