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

"""plant, guidance and mpc as three processes: the same checks as for ``controller``."""

import signal
import time

import loop_checks as checks
import pytest
from ros_processes import diag_level, diag_values, Probe, Topology

from kite_mpc.nodes import parameters as params

pytestmark = pytest.mark.integration
NAMESPACE = '/it_three'


@pytest.fixture(scope='module')
def loop(ros, tmp_path_factory):
    folder = tmp_path_factory.mktemp('three_process')
    record = folder / 'ticks.csv'
    probe = Probe(NAMESPACE, floor_period=checks.DELTA)
    # record_file is declared by the mpc node only; the others ignore it.
    topology = Topology('three_process', NAMESPACE,
                        dict(checks.OFFSET_PARAMS, record_file=str(record)), log_dir=folder)
    topology.record = record
    topology.probe = probe
    try:
        yield topology
    finally:
        topology.stop(signal.SIGKILL)
        probe.close()


def test_roll_cmd_arrives_once_per_sample_period(loop):
    checks.check_roll_cmd_rate(loop.probe)


def test_closed_loop_captures_the_path_from_an_initial_offset(loop):
    checks.check_captures_from_offset(loop.probe, loop.record)


def test_out_of_range_and_read_only_changes_are_refused_while_the_loop_runs(loop):
    checks.check_refusals_keep_the_loop_running(loop.probe)


def test_starved_budget_sends_the_guidance_command_every_tick_and_counts_misses(loop):
    checks.check_starved_budget(loop.probe)


def test_reference_path_is_latched_in_the_ground_frame_and_the_trail_is_bounded(loop):
    from nav_msgs.msg import Path

    from kite_mpc.nodes import messages as msgs
    shipped = params.load_yaml_values(params.default_params_file())
    got = {'reference_path': [], 'kite_trail': []}
    node = loop.probe.node
    subs = [node.create_subscription(Path, 'reference_path', got['reference_path'].append,
                                     msgs.LATCHED_QOS),   # joins late: needs transient local
            node.create_subscription(Path, 'kite_trail', got['kite_trail'].append,
                                     msgs.TRAIL_QOS)]
    try:
        assert loop.probe.wait_for(lambda: got['reference_path'] and len(got['kite_trail']) > 2,
                                   10.0), got
    finally:
        for sub in subs:
            node.destroy_subscription(sub)
    path = got['reference_path'][0]
    assert path.header.frame_id == 'ground'
    assert len(path.poses) == shipped['visual.path_points']
    radius = shipped['kite.tether_length']
    for pose in path.poses:
        p = pose.pose.position
        assert (p.x ** 2 + p.y ** 2 + p.z ** 2) ** 0.5 == pytest.approx(radius)
        assert p.x > 0.0 and p.z > 0.0   # downwind and above the ground station
    trail = got['kite_trail'][-1]
    assert trail.header.frame_id == 'ground'
    assert 0 < len(trail.poses) <= shipped['visual.trail_length']


def test_guidance_node_rejects_malformed_kite_states_and_keeps_going(loop):
    from ros_processes import diag_values

    from kite_mpc.nodes import messages as msgs
    probe = loop.probe
    publisher = probe.node.create_publisher(msgs.JointState, 'kite_state', msgs.CONTROL_QOS)

    def rejected(since):
        s = probe.last_status('guidance', since=since)
        return int(diag_values(s).get('kite_state_rejected_misnamed', 0)) if s else None
    # The plant publishes kite_state at plant.publish_rate (40 Hz): a malformed message not
    # taken within 25 ms is overwritten in the depth-1 subscription (a stall), so up to 10 are sent
    # until 3 are counted; every count must be one of the messages sent.
    sent = 0
    try:
        time.sleep(1.0)   # discovery of the new publisher
        t0 = time.monotonic()
        before = probe.wait_for(lambda: rejected(t0), 5.0)
        assert before is not None, 'no /diagnostics from the guidance node'
        while sent < 10:
            m = msgs.kite_state_message(probe.node.get_clock().now().nanoseconds, 0.0, 0.5,
                                        0.1, 0.0)
            m.name = ['phi', 'beta']
            publisher.publish(m)
            sent += 1
            time.sleep(0.1)
            if sent >= 3 and (rejected(t0) or 0) - before >= 3:
                break
    finally:
        probe.node.destroy_publisher(publisher)
    t1 = time.monotonic()
    assert probe.wait_for(lambda: (rejected(t1) or 0) - before >= 3, 5.0), (sent, before)
    assert rejected(t1) - before <= sent
    assert loop.process('guidance').alive()
    assert '(misnamed)' in loop.process('guidance').output()
    checks.check_roll_cmd_rate(probe)


def test_killed_guidance_process_goes_stale_then_recovers_after_restart(loop):
    probe = loop.probe
    checks.wait_for_commands(probe)
    loop.process('guidance').stop(signal.SIGKILL)
    t_kill = time.monotonic()
    # Stale policy: roll_cmd keeps coming every delta; after the hold the kite loiters.
    time.sleep(2.0)
    level, values, message = checks.mpc_status(probe)
    assert level == 2 and 'stale' in message, message
    rolls = probe.rolls_since(t_kill)
    checks.check_window(probe, t_kill, t_kill + 2.0)
    loiter = params.load_yaml_values(params.default_params_file())['mpc.stale_roll']
    late = [v for t, v in rolls if t > t_kill + 1.2]   # > timeout 0.25 + hold 0.5 (+ slack)
    assert late and all(abs(v) == loiter for v in late) and len(set(late)) == 1
    t_restart = time.monotonic()
    loop.replace('guidance', dict(checks.OFFSET_PARAMS))
    ok = probe.wait_for(lambda: probe.guidance_since(t_restart), 60.0)
    assert ok, loop.outputs()
    t_back = time.monotonic()

    # the mpc node discovers the new process on its own, on a loaded machine seconds after
    # the probe (DDS discovery): judged on the node's status, not a fixed time after ours
    def resumed():
        status = probe.last_status('mpc', t_back)
        return status if (status is not None and diag_level(status) < 2
                          and int(diag_values(status)['mpc_commands']) > 0) else None
    assert probe.wait_for(resumed, 15.0), checks.mpc_status(probe)[2]
    t_resumed = time.monotonic()
    time.sleep(0.5)
    recent = [v for t, v in probe.rolls_since(t_resumed)]
    assert any(abs(v) != loiter for v in recent), 'still loitering after the restart'
    checks.check_captured(probe, since=t_back)


def test_sigint_and_sigterm_end_each_process_with_exit_code_0(loop):
    codes = [loop.process('plant').stop(signal.SIGTERM, timeout=15.0),
             loop.process('guidance').stop(signal.SIGINT, timeout=15.0),
             loop.process('mpc').stop(signal.SIGTERM, timeout=15.0)]
    assert codes == [0, 0, 0], loop.outputs()
