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

"""Start-up of the installed executables: bad values, run_duration, an external kite."""

import signal

import pytest
from ros_processes import run_to_exit

pytestmark = pytest.mark.integration


@pytest.mark.parametrize('executable, name, value, words', [
    ('mpc', 'mpc.horizon', -1.0, ['mpc.horizon', 'range']),
    ('plant', 'plant.publish_rate', 0.0, ['plant.publish_rate', 'range']),
    ('guidance', 'path.shape', 'spiral', ['path.shape', 'one of']),
    ('mpc', 'mpc.solve_budget', 0.08, ['mpc.solve_budget', 'mpc.sample_period']),
    ('controller', 'kite.psi_max', 2.0, ['kite.psi_max', 'range']),
])
def test_bad_value_at_start_exits_non_zero_naming_the_parameter(ros, executable, name, value,
                                                                words):
    code, output = run_to_exit(executable, {name: value}, timeout=60.0,
                               namespace='/it_startup')
    assert code == 2, output
    for word in words:
        assert word in output, output


def test_unflyable_path_stops_the_guidance_node_with_the_reason(ros):
    code, output = run_to_exit('guidance', {'path.width': 1.5, 'path.height': 0.02},
                               timeout=60.0, namespace='/it_startup')
    assert code == 2 and 'flyable' in output, output


def test_controller_runs_for_run_duration_then_exits_0(ros, tmp_path):
    record = tmp_path / 'run.csv'
    code, output = run_to_exit('controller', {'run_duration': 3.0, 'record_file': str(record)},
                               timeout=60.0, namespace='/it_duration')
    assert code == 0, output
    assert 'run_duration 3 s reached' in output
    assert len(record.read_text().splitlines()) > 1


def _drive_external_kite(probe, qos, commands=20, timeout=60.0):
    """
    Be the kite driver: publish kite_state with ``qos`` until ``commands`` roll_cmd came.

    The kite crosses the figure-of-eight's centre 5 deg above it, flying east; return its
    elevation [rad].
    """
    import math
    import time

    from kite_mpc.nodes import messages as msgs
    clock = probe.node.get_clock()
    publisher = probe.node.create_publisher(msgs.JointState, 'kite_state', qos)
    phi, beta, phi_dot = 0.0, math.radians(31.0), 25.0 / (200.0 * math.cos(0.54))
    end = time.monotonic() + timeout
    while time.monotonic() < end and len(probe.roll) < commands:
        publisher.publish(msgs.kite_state_message(clock.now().nanoseconds, phi, beta,
                                                  phi_dot, 0.0))
        time.sleep(0.02)
    return beta


def test_controller_with_an_external_kite_steers_the_state_it_is_given(ros):
    """external_kite: no plant in the process; it follows the kite_state published here."""
    from ros_processes import Probe, RosProcess

    from kite_mpc.nodes import messages as msgs
    namespace = '/it_external'
    probe = Probe(namespace)
    process = RosProcess('controller', namespace, {'external_kite': True})
    try:
        probe.arm()   # an external kite is armed explicitly (lifecycle)
        beta = _drive_external_kite(probe, msgs.CONTROL_QOS)
        assert len(probe.roll) >= 20, process.output()
        assert not probe.states or all(abs(s.beta - beta) < 1e-12 for _, s in probe.states), \
            'a plant is running although the kite is external'
        assert probe.guidance and abs(probe.guidance[-1][1].d) > 5.0
        assert 'simulating the kite' not in process.output()
    finally:
        code = process.stop(signal.SIGINT, timeout=15.0)
        probe.close()
    assert code == 0


def test_accelerators_that_cannot_be_made_ready_leave_the_controller_flying(ros, tmp_path):
    """No compiler: jit, generated solver and native hand-off degrade with one WARN each."""
    from ros_processes import diag_values, Probe, RosProcess
    namespace = '/it_degraded'
    probe = Probe(namespace)
    process = RosProcess('controller', namespace,
                         {'mpc.jit_compiler': 'no-such-cc', 'mpc.cache_dir': str(tmp_path),
                          'diagnostics.period': 0.5})
    try:
        assert probe.wait_for(lambda: len(probe.roll) >= 20, 60.0), process.output()
        status = probe.wait_for(lambda: probe.last_status('mpc'), 5.0)
        values = diag_values(status)
        assert (values['solver_handoff'], values['solver_code'], values['solver_jit']) == \
            ('python', 'plugin', 'False'), values
        for name in ('mpc.native_handoff', 'mpc.jit'):
            assert name in values['accelerator_fallback'], values['accelerator_fallback']
        assert int(values['mpc_commands']) > 0
        assert process.alive()
    finally:
        code = process.stop(signal.SIGINT, timeout=15.0)
        probe.close()
    output = process.output()
    warnings = [line for line in output.splitlines()
                if '[WARN]' in line and 'cannot be used' in line]
    assert {w.split(' is true')[0].split()[-1] for w in warnings} == \
        {'mpc.generated_solver', 'mpc.jit', 'mpc.native_handoff'}, output[-3000:]
    assert all('no-such-cc' in w for w in warnings), warnings
    assert code == 0, output[-3000:]


def test_a_best_effort_kite_driver_is_heard(ros):
    """A driver publishing kite_state with qos_profile_sensor_data gets roll_cmd back."""
    from rclpy.qos import qos_profile_sensor_data
    from ros_processes import Probe, RosProcess
    namespace = '/it_best_effort'
    probe = Probe(namespace)
    process = RosProcess('controller', namespace, {'external_kite': True})
    try:
        probe.arm()   # an external kite is armed explicitly (lifecycle)
        _drive_external_kite(probe, qos_profile_sensor_data)
        assert len(probe.roll) >= 20, process.output()[-3000:]
        assert probe.guidance and abs(probe.guidance[-1][1].d) > 5.0
        assert 'incompatible QoS' not in process.output()
    finally:
        code = process.stop(signal.SIGINT, timeout=15.0)
        probe.close()
    assert code == 0


def test_on_simulated_time_the_plant_is_the_clock_at_its_real_time_factor(ros, tmp_path):
    """use_sim_time: /clock from the plant at 2x; stamps, ticks and run_duration follow it."""
    import csv
    import time

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from ros_processes import RosProcess
    from rosgraph_msgs.msg import Clock

    record = tmp_path / 'sim.csv'
    clock = []   # (wall time received [s], simulated time [s])
    node = rclpy.create_node('clock_probe', namespace='/it_sim_time')
    node.create_subscription(Clock, '/clock', lambda m: clock.append(
        (time.monotonic(), m.clock.sec + m.clock.nanosec * 1e-9)),
        QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    process = RosProcess('controller', '/it_sim_time',
                         {'use_sim_time': True, 'plant.real_time_factor': 2.0,
                          'run_duration': 10.0, 'record_file': str(record)}, log_dir=tmp_path)
    try:
        end = time.monotonic() + 90.0
        while process.alive() and time.monotonic() < end:
            executor.spin_once(timeout_sec=0.05)
        code = process.wait(5.0)
    finally:
        process.stop()
        executor.shutdown()
        node.destroy_node()
    output = process.output()
    assert code == 0 and 'run_duration 10 s reached' in output, output[-3000:]
    assert clock, 'no /clock from the plant'
    # the simulated time ran at about twice the wall time (a host stall only slows it)
    (w0, s0), (w1, s1) = clock[len(clock) // 10], clock[-1]
    assert 1.4 < (s1 - s0) / (w1 - w0) <= 2.1, ((s1 - s0), (w1 - w0))
    assert s1 <= 12.0, s1     # /clock started at 0 and stopped with the run (10 s + start)
    with open(record, newline='') as handle:
        rows = list(csv.DictReader(handle))
    stamps = [float(r['stamp']) for r in rows]
    assert stamps and 0.0 < stamps[0] and stamps[-1] <= s1 + 1e-6, (stamps[:3], stamps[-3:])
    from kite_mpc.nodes import parameters as params
    delta = params.load_yaml_values(params.default_params_file())['mpc.sample_period']
    ticks = [float(r['tick_time']) for r in rows]
    assert abs(len(rows) - (ticks[-1] - ticks[0]) / delta) <= 0.1 * len(rows)   # one per delta
    ages = [float(r['input_age']) for r in rows]
    assert max(ages) < 0.25, max(ages)   # stamps and ages on the same (simulated) clock
    share = sum(r['law'] == 'mpc' for r in rows) / len(rows)
    late = sum(r['law'] != 'mpc' and r['reason'] == 'late' for r in rows) / len(rows)
    # the MPC sends its command on most ticks; the rest are late (its budget is wall-clock
    # time: 20 ms of the 25 ms a period lasts here, which a loaded machine exceeds more often)
    reasons = sorted({(r['law'], r['reason']) for r in rows})
    assert share > 0.1 and share + late > 0.9, (share, late, reasons)
