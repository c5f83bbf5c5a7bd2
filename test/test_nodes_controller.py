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

"""The installed ``controller`` (plant + guidance + mpc in one process) over real DDS."""

import csv
import os
import signal
import subprocess
import time

import loop_checks as checks
import pytest
from ros_processes import diag_values, Probe, Topology

pytestmark = pytest.mark.integration
NAMESPACE = '/it_controller'


@pytest.fixture(scope='module')
def loop(ros, tmp_path_factory):
    folder = tmp_path_factory.mktemp('controller')
    record = folder / 'ticks.csv'
    probe = Probe(NAMESPACE, floor_period=checks.DELTA)
    topology = Topology('controller', NAMESPACE,
                        dict(checks.OFFSET_PARAMS, record_file=str(record), status_period=1.0),
                        log_dir=folder)
    topology.record = record
    topology.probe = probe
    try:
        yield topology
    finally:
        topology.stop(signal.SIGKILL)
        probe.close()


def test_roll_cmd_arrives_once_per_sample_period(loop):
    checks.check_roll_cmd_rate(loop.probe)


def test_a_stall_of_the_test_process_is_not_counted_against_the_node(loop):
    # SIGSTOP this process for 1 s: its DDS thread stops too, so at SIGCONT the backlog of
    # roll_cmd arrives at once. The timing checks judge the node's publication stamps: a
    # window starting at the resume passes, where its reception times show the burst.
    probe, delta = loop.probe, checks.DELTA
    checks.wait_for_commands(probe)
    waker = subprocess.Popen(['sh', '-c', f'sleep 1; kill -CONT {os.getpid()}'])
    os.kill(os.getpid(), signal.SIGSTOP)
    t0 = time.monotonic() - delta
    waker.wait()
    time.sleep(3.0)
    t1 = t0 + 3.0 - delta
    checks.check_window(probe, t0, t1)
    received = [t for t, _ in probe.rolls_since(t0) if t < t1]
    burst = sum(t < t0 + 2 * delta for t in received)
    assert burst >= 4, f'no burst of receptions at the resume ({burst}): the premise is gone'


def test_closed_loop_captures_the_path_from_an_initial_offset(loop):
    checks.check_captures_from_offset(loop.probe, loop.record)


def test_out_of_range_and_read_only_changes_are_refused_while_the_loop_runs(loop):
    checks.check_refusals_keep_the_loop_running(loop.probe)


def test_solver_rebuild_at_run_time_keeps_the_ticks_on_time(loop):
    checks.check_solver_rebuild_at_run_time(loop.probe)


def test_starved_budget_sends_the_guidance_command_every_tick_and_counts_misses(loop):
    checks.check_starved_budget(loop.probe)


def test_prediction_and_decision_are_published_every_tick_stamped_with_the_state(loop):
    import math
    import threading

    from diagnostic_msgs.msg import DiagnosticArray
    from nav_msgs.msg import Path

    from kite_mpc.nodes import messages as msgs
    from kite_mpc.nodes import parameters as params
    shipped = params.load_yaml_values(params.default_params_file())
    probe, got, lock = loop.probe, {'path': [], 'decision': []}, threading.Lock()

    def keep(kind):
        def callback(msg):
            with lock:
                got[kind].append(msg)
        return callback
    subs = [probe.node.create_subscription(Path, 'mpc_prediction', keep('path'),
                                           msgs.CONTROL_QOS),
            probe.node.create_subscription(DiagnosticArray, 'mpc_decision', keep('decision'),
                                           msgs.CONTROL_QOS)]
    try:
        checks.wait_for_commands(probe)
        assert probe.wait_for(lambda: len(got['decision']) >= 40 and len(got['path']) >= 40,
                              10.0), {k: len(v) for k, v in got.items()}
    finally:
        for sub in subs:
            probe.node.destroy_subscription(sub)
    with lock:
        paths, decisions = list(got['path']), list(got['decision'])
    stamp = {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in decisions}
    states = {s.stamp_ns: s for _, s in list(probe.states)}
    r, n = shipped['kite.tether_length'], shipped['mpc.intervals']
    joined = 0
    for path in paths[5:]:
        assert path.header.frame_id == 'ground'
        key = (path.header.stamp.sec, path.header.stamp.nanosec)
        decision = stamp.get(key)
        if decision is None:
            continue
        joined += 1
        values = {kv.key: kv.value for kv in decision.status[0].values}
        assert decision.status[0].message == values['law'] in ('mpc', 'guidance')
        assert len(path.poses) == n + 1 == int(values['prediction_points'])
        for pose in path.poses:   # on the sphere of the tether length
            p = pose.pose.position
            assert abs(math.sqrt(p.x ** 2 + p.y ** 2 + p.z ** 2) - r) < 1e-6 * r
        state = states.get(key[0] * 1_000_000_000 + key[1])
        if state is not None:     # the first predicted point is where the kite was
            x, y, z = msgs.sphere_to_ground(state.phi, state.beta, r)
            p = path.poses[0].pose.position
            assert math.dist((x, y, z), (p.x, p.y, p.z)) < 0.5, (values, (x, y, z), p)
    assert joined >= 30, f'only {joined} predictions share a stamp with a decision'


def test_status_line_reports_tick_rate_mpc_share_and_cross_track_rms(loop):
    text = loop.process('controller').output()
    lines = [line for line in text.splitlines() if 'tick rate' in line]
    assert lines, text[-2000:]
    assert 'MPC commands' in lines[-1] and 'cross-track RMS' in lines[-1]


def test_sigint_ends_the_controller_with_exit_code_0_and_a_complete_record(loop):
    code = loop.process('controller').stop(signal.SIGINT, timeout=15.0)
    assert code == 0, loop.outputs()
    with open(loop.record, newline='') as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) > 100
    from kite_mpc.evaluation.metrics import CSV_COLUMNS
    assert set(CSV_COLUMNS) <= set(rows[0])
    laws = {r['law'] for r in rows}
    assert 'mpc' in laws and laws <= {'mpc', 'guidance', 'hold', 'loiter'}
    assert all(r['phi'] != 'nan' for r in rows[-20:]), 'record lacks the kite position'


def test_events_executor_and_locked_trigger_run_the_same_loop(ros, tmp_path):
    """With executor events and mpc.trigger locked: regular commands, capture, clean exit."""
    namespace = NAMESPACE + '_events'
    record = tmp_path / 'ticks.csv'
    probe = Probe(namespace, floor_period=checks.DELTA)
    topology = Topology('controller', namespace,
                        dict(checks.OFFSET_PARAMS, record_file=str(record), executor='events',
                             **{'mpc.trigger': 'locked'}), log_dir=tmp_path)
    try:
        checks.check_captures_from_offset(probe, record)
        checks.check_roll_cmd_rate(probe)

        def phase():
            status = probe.last_status('mpc')
            return status and diag_values(status)['phase_lock']
        # locked (a status may say irregular now and then when the host stalls)
        assert probe.wait_for(lambda: phase() == 'locked', 5.0), phase()
        assert topology.process('controller').stop(signal.SIGINT, timeout=15.0) == 0
    finally:
        topology.stop(signal.SIGKILL)
        probe.close()
    with open(record, newline='') as handle:
        rows = list(csv.DictReader(handle))[-40:]
    # the newest guidance arrived before each tick, at most one kite-state period (25 ms)
    # + margin before it; a delivery that a host stall held up makes a tick answer the
    # one before (one in ten allowed)
    lag = [float(r['tick_time']) - float(r['received_time']) for r in rows]
    assert all(x >= 0.0 for x in lag), lag
    assert sum(x < 0.03 for x in lag) >= 0.9 * len(lag), lag
