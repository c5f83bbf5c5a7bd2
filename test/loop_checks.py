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
Tolerances are stated here once. roll_cmd times are the writer's publication stamps
(ros_processes.Probe.sent_since; a stall of the test process does not bunch them); the
mpc node's tick times are its own account of each tick (mpc_decision, Probe.ticks_since).
By design (``mpc.publish_at_deadline: false``) a command goes out as soon as its step
returns, so the intervals between commands vary by as much as the step time does (up to
the budget): the regularity of the period is judged on the ticks, and each command's
publication against its tick's budget. The
timing checks judge the node, not the machine: every window is set against the
bare-timer floor (test/floor_timer.py, a sibling process started by the probe, its
publication stamps received over the same DDS) in the same window, so
host stalls and load that hit a bare rclpy timer as much are not counted against the
node; what the node does beyond that floor is. Percentiles stay in the benchmarks
(benchmarks/loop_timing.py). That the checks still catch a node that misses ticks is
tested with injected skipped and late ticks (test_loop_checks.py).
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
#: [Hz] kite_state's rate (plant.publish_rate, 40 in the shipped YAML); the guidance node
#: publishes one guidance message per state, so guidance comes at this rate too
STATE_RATE = _SHIPPED['plant.publish_rate']
RATE_WINDOW = 5.0            # [s] window of the rate check
COUNT_TOLERANCE = 0.10       # [-] share of ticks the diagnostics' counters may differ by
FLOOR_COUNT_MARGIN = 0.03    # [-] of window / delta: commands fewer than the floor's ticks
IRREGULAR = 0.010            # [s] an interval further than this from delta is irregular
IRREGULAR_MARGIN = 0.05      # [-] share of irregular intervals allowed beyond the floor's
#: [s] a command may go out this long after its tick's budget (the decision, the output
#: stage and the publish call after a step that used the whole budget; the irregularity
#: tolerance of the ticks: the publish call alone has been seen to take 5 ms under load)
LATE_MARGIN = IRREGULAR
GAP = 1.5 * DELTA            # [s] an interval longer than this skipped a period
GAP_MARGIN = 0.01            # [-] of window / delta: gaps allowed beyond the floor's (>= 1)
INTERVAL_MAX = 8.0 * DELTA   # [s] no interval longer than this (nor than the floor's longest
#                             + delta): a stall of the node's own process of ~0.26 s has
#                             been seen on the 2-vCPU VM while a bare timer ran on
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


def check_samples(count, received, window, rate=STATE_RATE, what='states'):
    """
    Check that ``count`` samples judged are all but a few of the ``received`` ones.

    ``received``: how many of the stream the probe itself received in the same ``window``
    [s] (its floor: what the machine delivered in this run); ``rate`` [Hz]: the configured
    rate, what the stream can deliver at most (from the parameters, never a literal).
    The probe must have received at least half of what the rate delivers (else the
    harness is broken) and no more than the rate can (else the rate is not the one the
    test thinks); ``count`` may fall short of ``received`` by the timing checks' margin
    (FLOOR_COUNT_MARGIN of the window's samples, at least 2).
    """
    expected = window * rate
    margin = max(2.0, FLOOR_COUNT_MARGIN * expected)
    summary = (f'{count} {what} judged, {received} received by the probe in {window:.2f} s '
               f'at {rate:g} Hz (about {expected:.0f} sent)')
    assert received >= 0.5 * expected, f'the probe received too few: {summary}'
    assert received <= expected + margin, f'more than the configured rate sends: {summary}'
    assert count >= received - margin, f'samples missing from the judged set: {summary}'


def irregular_share(times, tolerance=IRREGULAR):
    """Return the share of the intervals between ``times`` further than tolerance from delta."""
    intervals = np.diff(np.sort(np.asarray(times, dtype=float)))
    return float(np.mean(np.abs(intervals - DELTA) > tolerance)) if intervals.size else 0.0


def gaps(times):
    """Return how many intervals between ``times`` are longer than GAP (a skipped period)."""
    return int(np.sum(np.diff(np.sort(np.asarray(times, dtype=float))) > GAP))


def check_regular(times, window, floor, tolerance=IRREGULAR, ticks=None):
    """
    Check that publications at ``times`` [s] over ``window`` [s] come once per delta.

    ``floor``: the bare timer's ticks received in the same window (Probe.floor_since).
    Judged against it: a command every period (not fewer than the floor's ticks, never
    more than one per period), no more skipped periods and no larger share of irregular
    intervals than the floor's plus a margin, and no interval longer than INTERVAL_MAX
    or the floor's longest + delta. ``tolerance`` [s]: how far from delta an interval of
    the node may be by design (mpc.trigger guidance: the guidance period more).
    ``ticks``: [(tick, publication)] [s] of the node's own account (Probe.ticks_since);
    given, the period's regularity is judged on the tick times, and no larger share of
    the commands than the floor's irregular share plus the margin may go out later than
    the shipped mpc.solve_budget + LATE_MARGIN after their tick (a smaller budget set by
    a test only makes them earlier). Without, on the publication times.
    """
    times = np.sort(np.asarray(times, dtype=float))
    floor = np.sort(np.asarray(floor, dtype=float))
    expected = window / DELTA
    assert floor.size >= 0.25 * expected, \
        f'the floor timer sent {floor.size} ticks in {window:.1f} s: the test harness is broken'
    margin = max(2.0, FLOOR_COUNT_MARGIN * expected)
    floor_intervals = np.diff(floor)
    beats, late, what = times, 0.0, 'commands'
    if ticks is not None:
        ticks = np.asarray(ticks, dtype=float).reshape(-1, 2)
        beats, what = np.sort(ticks[:, 0]), 'ticks'
        delays = ticks[:, 1] - ticks[:, 0]
        late = float(np.mean(delays > SHIPPED_BUDGET + LATE_MARGIN)) if delays.size else 0.0
    summary = (f'node: {times.size} commands, {beats.size} {what}, {gaps(beats)} gaps, '
               f'{irregular_share(beats, tolerance):.0%} irregular'
               + (f', {late:.0%} out later than {SHIPPED_BUDGET * 1e3:.0f} + '
                  f'{LATE_MARGIN * 1e3:.0f} ms '
                  f'after their tick (longest {delays.max() * 1e3:.1f} ms)'
                  if ticks is not None and delays.size else '')
               + f'; floor: {floor.size} ticks, {gaps(floor)} gaps, '
               f'{irregular_share(floor):.0%} irregular (window {window:.2f} s, delta {DELTA} s)')
    assert times.size >= floor.size - margin, f'missed ticks: {summary}'
    assert times.size <= expected + margin, f'more than one command per period: {summary}'
    if ticks is not None:
        assert abs(beats.size - times.size) <= margin, \
            f'the node\'s account (mpc_decision) does not match its commands: {summary}'
    assert gaps(beats) <= gaps(floor) + max(1.0, GAP_MARGIN * expected), \
        f'skipped periods: {summary}'
    assert irregular_share(beats, tolerance) <= irregular_share(floor) + IRREGULAR_MARGIN, \
        f'late or early {what}: {summary}'
    assert late <= irregular_share(floor) + IRREGULAR_MARGIN, \
        f'late commands after their tick: {summary}'
    intervals = np.diff(beats)
    longest = max(INTERVAL_MAX, (floor_intervals.max() if floor_intervals.size else 0) + DELTA)
    assert intervals.max() < longest, f'an interval of {intervals.max():.3f} s: {summary}'
    return intervals


def check_window(probe, t0, t1, tolerance=IRREGULAR):
    """
    check_regular of the roll_cmd published in [t0, t1) against the probe's floor.

    Publication times (the writer's source stamps), not reception times: a stall of the
    test process delivers the backlog of both streams as a burst when it ends (a window
    starting there would count the burst as the node's), and the floor may not have been
    flowing yet to share it. Where the floor started (or stopped) ticking inside the
    window, only the part it covers is judged: what the machine did before it ran is not
    known. Where the probe has the node's account of its ticks (``ticks_since``), the
    ticks in the window are judged with it (check_regular's ``ticks``).
    """
    times = probe.sent_since(t0, t1)
    floor, window = probe.floor_since(t0, t1), t1 - t0
    if floor:
        t0 = max(t0, floor[0] - DELTA) if floor[0] - t0 > 2.0 * DELTA else t0
        t1 = min(t1, floor[-1] + DELTA) if t1 - floor[-1] > 2.0 * DELTA else t1
        assert t1 - t0 >= 0.5 * window, \
            f'the floor timer ticked over {t1 - t0:.2f} s of {window:.2f} s: the harness is broken'
    times = [t for t in times if t0 <= t < t1]
    ticks = probe.ticks_since(t0, t1) if hasattr(probe, 'ticks_since') else None
    return check_regular(times, t1 - t0, probe.floor_since(t0, t1), tolerance, ticks)


def check_roll_cmd_rate(probe):
    """Check that roll_cmd arrives once per delta over RATE_WINDOW."""
    wait_for_commands(probe)
    t0 = time.monotonic()
    time.sleep(RATE_WINDOW)
    return check_window(probe, t0, t0 + RATE_WINDOW)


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
        if now - since < CAPTURE_DWELL or len(recent) < 0.5 * CAPTURE_DWELL * STATE_RATE:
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
    check_window(probe, t0, t0 + 2.0)


def wait_until_idle(probe, timeout=20.0):
    """Wait for a status from now on saying no rebuild is under way; return its values."""
    since = time.monotonic()

    def idle():
        status = probe.last_status('mpc', since)
        return status is not None and diag_values(status)['solver_rebuilding'] == 'False' \
            and diag_values(status)
    values = probe.wait_for(idle, timeout, period=0.1)
    assert values, f'the mpc node is still rebuilding its solver after {timeout} s'
    return values


def check_solver_rebuild_at_run_time(probe):
    """Check that valid mpc.* changes rebuild the solver (and its hand-off) in time."""
    wait_for_commands(probe)

    def rebuild(intervals, shipped_code):
        """Change N with both code switches (shipped, or both off) in one atomic request."""
        (ok, reason), = probe.set_parameters('mpc', {'mpc.intervals': intervals,
                                                     'mpc.native_handoff': shipped_code,
                                                     'mpc.generated_solver': shipped_code},
                                             atomically=True)
        assert ok, reason

    # a known start, also on a retry: no rebuild under way, the shipped solver in use
    values = wait_until_idle(probe)
    if (values['solver_handoff'], values['solver_code']) != ('native', 'generated'):
        rebuild(20, True)
        values = wait_until_idle(probe)
    assert (values['solver_handoff'], values['solver_code']) == ('native', 'generated')
    rebuilds = int(values['solver_rebuilds'])
    t0 = time.monotonic()
    rebuild(12, False)
    values = wait_until_idle(probe)
    assert (values['solver_handoff'], values['solver_code']) == ('python', 'plugin')
    rebuild(20, True)
    t1 = time.monotonic()
    values = wait_until_idle(probe)
    time.sleep(max(0.0, t1 + 1.0 - time.monotonic()))
    check_window(probe, t0, time.monotonic())
    assert int(values['solver_rebuilds']) >= rebuilds + 2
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
        t1 = time.monotonic()
        level, after, message = mpc_status(probe)
    finally:
        (ok, reason), = probe.set_parameters('mpc', {'mpc.solve_budget': SHIPPED_BUDGET})
        assert ok, reason
    check_window(probe, t0, t1)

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
