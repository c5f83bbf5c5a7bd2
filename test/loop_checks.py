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
Checks of the running closed loop, shared by the one- and three-process test modules.

So ``controller`` and plant + guidance + mpc are held to the very same behaviour.
Tolerances are stated here once; roll_cmd times are the middleware's reception times in
the test process (ros_processes.Probe) on a 2-core machine shared with other work, so
they include DDS delivery but not the test process's own Python scheduling. On
this (virtual) machine even a bare ``time.sleep`` loop shows stalls of ~50 ms now and
then (and more while other jobs run), so the checks bound the count and the median
tightly and the single worst interval loosely; benchmarks/loop_timing.py measures the
percentiles.
"""

import csv
import math
import time

import numpy as np
from ros_processes import diag_level, diag_values

from kite_mpc.nodes import parameters as params

_SHIPPED = params.load_yaml_values(params.default_params_file())
DELTA = _SHIPPED['mpc.sample_period']         # [s] 0.05 in the shipped YAML
SHIPPED_BUDGET = _SHIPPED['mpc.solve_budget']  # [s]
RATE_WINDOW = 5.0            # [s] window of the rate check
COUNT_TOLERANCE = 0.10       # [-] share of commands more or fewer than window / delta
INTERVAL_P50_TOLERANCE = 0.005   # [s] half of the intervals within delta +- this
INTERVAL_MAX = 8.0 * DELTA   # [s] no interval longer than this: the 2-vCPU VM stalls a
#                             process for up to ~0.26 s now and then (a bare sleep loop
#                             there: max 100-210 ms), which is not the node missing a tick
#: initial offset: 10 deg above the path's centre (the crossing of the eight), ~35 m.
OFFSET_PARAMS = {'plant.initial_elevation': math.radians(36.0)}
CAPTURE_D = 4.0              # [m] |d| below this ...
CAPTURE_ETA2 = 0.25          # [rad] ... and |eta2| below this ...
CAPTURE_DWELL = 3.0          # [s] ... for this long = captured
CAPTURE_TIMEOUT = 30.0       # [s] after the first command


def wait_for_commands(probe, timeout=60.0):
    """Wait until roll_cmd flows; fail with a clear message otherwise."""
    ok = probe.wait_for(lambda: len(probe.roll) >= 10, timeout)
    assert ok, f'no roll_cmd on {probe.namespace} within {timeout} s'


def check_regular(times, window):
    """Check that publications at ``times`` [s] over ``window`` [s] come once per delta."""
    times = np.asarray(times, dtype=float)
    intervals = np.diff(times)
    expected = window / DELTA
    allowed = max(2.0, COUNT_TOLERANCE * expected)
    assert abs(len(times) - expected) <= allowed, (len(times), expected)
    deviation = np.abs(intervals - DELTA)
    assert np.percentile(deviation, 50) < INTERVAL_P50_TOLERANCE, np.percentile(deviation, 50)
    assert intervals.max() < INTERVAL_MAX, intervals.max()
    return intervals


def check_roll_cmd_rate(probe):
    """Check that roll_cmd arrives once per delta over RATE_WINDOW."""
    wait_for_commands(probe)
    t0 = time.monotonic()
    time.sleep(RATE_WINDOW)
    return check_regular([t for t, _ in probe.rolls_since(t0)], RATE_WINDOW)


def check_captures_from_offset(probe, record):
    """Check that the loop starts off the path (OFFSET_PARAMS) and captures it."""
    wait_for_commands(probe)
    with open(record, newline='') as handle:
        first = next(csv.DictReader(handle))
    assert abs(float(first['d'])) > 20.0, f"the run should start off the path: {first['d']} m"
    check_captured(probe, since=probe.roll[0][0])


def check_captured(probe, since):
    """Check |d| < CAPTURE_D and |eta2| < CAPTURE_ETA2 for CAPTURE_DWELL within the timeout."""
    def captured():
        now = time.monotonic()
        recent = probe.guidance_since(max(since, now - CAPTURE_DWELL))
        if now - since < CAPTURE_DWELL or len(recent) < 0.8 * CAPTURE_DWELL * 20:
            return False
        return all(abs(g.d) < CAPTURE_D and abs(g.eta2) < CAPTURE_ETA2 for _, g in recent)
    ok = probe.wait_for(captured, CAPTURE_TIMEOUT + CAPTURE_DWELL, period=0.2)
    d = [g.d for _, g in probe.guidance_since(time.monotonic() - CAPTURE_DWELL)]
    assert ok, f'not captured: |d| up to {max(map(abs, d), default=math.nan):.2f} m recently'


def mpc_status(probe, since=None):
    """Return (level, values) of the newest mpc diagnostics received after ``since``."""
    since = time.monotonic() if since is None else since
    status = probe.wait_for(lambda: probe.last_status('mpc', since), 5.0)
    assert status is not None, 'no /diagnostics from the mpc node'
    return diag_level(status), diag_values(status), status.message


def check_refusals_keep_the_loop_running(probe):
    """Check that out-of-range, read-only and inconsistent values are refused with a reason."""
    wait_for_commands(probe)
    t0 = time.monotonic()
    (ok, reason), = probe.set_parameters('mpc', {'mpc.horizon': -1.0})
    assert not ok and 'mpc.horizon' in reason and 'range' in reason, reason
    (ok, reason), = probe.set_parameters('mpc', {'mpc.solve_budget': 0.2})
    assert not ok and 'mpc.sample_period' in reason, reason
    (ok, reason), = probe.set_parameters('mpc', {'mpc.sample_period': 0.02})
    assert not ok and 'read-only' in reason, reason
    (ok, reason), = probe.set_parameters('mpc', {'mpc.solver': 'cplex'})
    assert not ok and 'one of' in reason, reason
    time.sleep(max(0.0, t0 + 2.0 - time.monotonic()))
    check_regular([t for t, _ in probe.rolls_since(t0) if t < t0 + 2.0], 2.0)


def check_solver_rebuild_at_run_time(probe):
    """Check that valid mpc.* changes rebuild the solver (and its hand-off) in time."""
    wait_for_commands(probe)
    t0 = time.monotonic()
    values = mpc_status(probe)[1]
    # the shipped mpc.native_handoff and mpc.generated_solver
    assert (values['solver_handoff'], values['solver_code']) == ('native', 'generated')

    def rebuild(intervals, shipped_code):
        """Change N with both code switches (shipped, or both off) in one atomic request."""
        (ok, reason), = probe.set_parameters('mpc', {'mpc.intervals': intervals,
                                                     'mpc.native_handoff': shipped_code,
                                                     'mpc.generated_solver': shipped_code},
                                             atomically=True)
        assert ok, reason
    rebuild(12, False)
    time.sleep(2.0)
    values = mpc_status(probe)[1]
    assert (values['solver_handoff'], values['solver_code']) == ('python', 'plugin')
    rebuild(20, True)
    time.sleep(1.0)
    check_regular([t for t, _ in probe.rolls_since(t0) if t < t0 + 3.0], 3.0)
    level, values, _ = mpc_status(probe)
    assert int(values['solver_rebuilds']) >= 2
    assert (values['solver_handoff'], values['solver_code']) == ('native', 'generated')


def check_starved_budget(probe):
    """Check budget < any solve time: ticks on time, guidance command out, misses counted."""
    wait_for_commands(probe)
    (ok, reason), = probe.set_parameters('mpc', {'mpc.solve_budget': 1e-6})
    assert ok, reason
    try:
        time.sleep(1.5)   # let the diagnostics window turn over
        _, before, _ = mpc_status(probe)
        t0 = time.monotonic()
        time.sleep(RATE_WINDOW)
        times = np.array([t for t, _ in probe.rolls_since(t0)])
        t1 = time.monotonic()
        level, after, message = mpc_status(probe)
    finally:
        (ok, reason), = probe.set_parameters('mpc', {'mpc.solve_budget': SHIPPED_BUDGET})
        assert ok, reason
    check_regular(times[times < t1], t1 - t0)

    def grew(key):
        return int(after[key]) - int(before[key])
    ticks, misses, mpc = grew('published'), grew('deadline_misses'), grew('mpc_commands')
    # a host stall longer than mpc.state_timeout can make a tick stale: it sends the stale
    # policy's command without a solve, so it is no deadline miss
    stale = grew('hold_commands') + grew('loiter_commands')
    assert ticks >= (1.0 - COUNT_TOLERANCE) * RATE_WINDOW / DELTA
    assert mpc == 0, 'no MPC command can be on time with a 1 us budget'
    assert misses + stale == ticks and stale <= COUNT_TOLERANCE * ticks, (misses, stale, ticks)
    assert after['last_law'] == 'guidance'
    assert level == 1 and 'deadline' in message   # WARN while it misses
