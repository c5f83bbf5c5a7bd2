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
Operating a kite over real DDS: mode switch, manual override, envelope, rate limit.

One installed ``mpc`` node for the whole module, fed by the test: guidance and kite_state
at 40 Hz (a feeder thread), roll_cmd_manual from a best-effort (sensor-data) publisher as
a pilot's teleop node sends it. ``mpc.mode`` is changed through the node's
set_parameters service; every published command is also in the node's record_file,
where consecutive commands are checked against kite.roll_rate_max.
"""

import csv
import math
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import pytest
from rclpy.qos import qos_profile_sensor_data
from std_msgs.msg import Float64
from ros_processes import diag_level, diag_values, Probe, RosProcess, run_to_exit
from test_nodes_mpc_policy import _Output

from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params

pytestmark = pytest.mark.integration
NAMESPACE = '/it_operating'
SHIPPED = params.load_yaml_values(params.default_params_file())
PSI = SHIPPED['kite.psi_max']                         # [rad]
DELTA = SHIPPED['mpc.sample_period']                  # [s]
STEP = SHIPPED['kite.roll_rate_max'] * DELTA          # [rad] largest change per period
#: [s] manual.timeout and mpc.state_timeout of the node under test: longer than the shipped
#: 0.3 and 0.25 s, so that a stall of this test process's feeder (up to ~0.26 s seen on the
#: 2-vCPU VM) does not end the override or make the guidance stale in mid-check
TIMEOUT = 0.5
TOL = 1e-9                                            # [rad] float formatting of the record
FEED = 0.025                                          # [s] guidance and kite_state period
#: the kite inside the envelope: above the crossing of the eight, flying up
INSIDE = dict(phi=0.0, beta=math.radians(30.0), heading=0.0)
#: below envelope.min_elevation, flying west (-phi): the escape turns right (north, up)
LOW = dict(phi=0.0, beta=math.radians(5.0), heading=-math.pi / 2)


class Feeder:
    """Publish guidance (one state) and the kite's pose every FEED until closed."""

    def __init__(self, probe, out):
        node = probe.node
        self.probe, self.out, self.pose = probe, out, dict(INSIDE)
        self.clock = node.get_clock()
        self.state_pub = node.create_publisher(msgs.JointState, 'kite_state', msgs.CONTROL_QOS)
        self.manual_pub = node.create_publisher(Float64, 'roll_cmd_manual',
                                                qos_profile_sensor_data)
        self.manual = None            # [rad] sent every FEED while not None
        self.decisions = []           # (time [s, monotonic], {key: value}) of mpc_decision
        self._lock = threading.Lock()
        node.create_subscription(DiagnosticArray, 'mpc_decision', self._on_decision,
                                 msgs.CONTROL_QOS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _on_decision(self, msg):
        with self._lock:
            self.decisions.append((time.monotonic(), diag_values(msg.status[0])))

    def decisions_since(self, t0):
        """Return the mpc_decision values received after ``t0`` [s, monotonic]."""
        with self._lock:
            return [v for t, v in self.decisions if t >= t0]

    def _run(self):
        radius, speed = SHIPPED['kite.tether_length'], 25.0
        next_t = time.monotonic()
        while not self._stop.is_set():
            now = self.clock.now().nanoseconds
            p = self.pose
            self.probe.guidance_pub.publish(msgs.guidance_message(now, self.out))
            self.state_pub.publish(msgs.kite_state_message(
                now, p['phi'], p['beta'],
                speed * math.sin(p['heading']) / (radius * math.cos(p['beta'])),
                speed * math.cos(p['heading']) / radius))
            if self.manual is not None:
                self.manual_pub.publish(Float64(data=float(self.manual)))
            next_t += FEED
            time.sleep(max(0.0, next_t - time.monotonic()))

    def close(self):
        """Stop the thread."""
        self._stop.set()
        self._thread.join(timeout=2.0)


@pytest.fixture(scope='module')
def loop(ros, tmp_path_factory):
    folder = tmp_path_factory.mktemp('operating')
    record = folder / 'ticks.csv'
    probe = Probe(NAMESPACE)
    # mode mpc: the fed state stands still, which the model monitor (auto) would judge
    process = RosProcess('mpc', NAMESPACE, {'diagnostics.period': 0.25, 'mpc.mode': 'mpc',
                                            'manual.timeout': TIMEOUT,
                                            'mpc.state_timeout': TIMEOUT,
                                            'record_file': str(record)}, log_dir=folder)
    feeder = Feeder(probe, _Output(d=6.0, eta2=0.05))
    try:
        assert probe.wait_for(lambda: len(probe.roll) >= 20, 60.0), process.output()[-3000:]
        yield probe, process, feeder, record
    finally:
        feeder.close()
        process.stop()
        probe.close()


def _status(probe, since, timeout=3.0):
    status = probe.wait_for(lambda: probe.last_status('mpc', since=since), timeout)
    assert status is not None, 'no /diagnostics from the mpc node'
    return diag_level(status), diag_values(status), status.message


def _steps(values):
    return [abs(b - a) for a, b in zip(values, values[1:])]


def test_mode_switch_at_run_time_takes_effect_at_the_next_tick(loop):
    probe, process, feeder, _ = loop
    try:
        (ok, reason), = probe.set_parameters('mpc', {'mpc.mode': 'guidance'})
        assert ok, reason
        t_set = time.time()
        time.sleep(1.0)
        after = [v for v in feeder.decisions_since(time.monotonic() - 0.9)
                 if float(v['tick_time']) > t_set + DELTA]
        assert len(after) >= 10 and all(v['mode'] == 'guidance' and v['reason'] == 'mode'
                                        and v['law'] == 'guidance' for v in after), after[:3]
        level, values, _ = _status(probe, time.monotonic())
        assert values['mode'] == 'guidance'
        (ok, reason), = probe.set_parameters('mpc', {'mpc.mode': 'not_a_mode'})
        assert not ok and 'not_a_mode' in reason
    finally:
        (ok, reason), = probe.set_parameters('mpc', {'mpc.mode': 'mpc'})
        assert ok, reason
    t_back = time.time()
    time.sleep(1.0)
    back = [v for v in feeder.decisions_since(time.monotonic() - 0.9)
            if float(v['tick_time']) > t_back + DELTA]
    assert back and all(v['mode'] == 'mpc' and v['reason'] != 'mode' for v in back)
    reasons = [v['reason'] for v in back]   # the MPC solves again (a first one may be late)
    assert sum(v['law'] == 'mpc' for v in back) >= 0.5 * len(back), reasons


def test_manual_override_wins_while_fresh_and_hands_back_bumplessly(loop):
    probe, process, feeder, _ = loop
    t0 = time.monotonic()
    law = [float(v['roll_cmd']) for v in feeder.decisions_since(t0 - 0.5)]
    assert law and min(law) > -PSI + 4 * STEP        # the law flies well clear of -psi_max
    ramp = (max(law) + PSI) / STEP * DELTA            # [s] to -psi_max at the rate limit
    w0 = time.time()
    feeder.manual = -PSI                              # the pilot: full left
    try:
        time.sleep(1.0 + ramp)
        w1 = time.time()
    finally:
        feeder.manual = None
    time.sleep(TIMEOUT + 1.5)
    rolls = [v for t, v in probe.rolls_since(t0)]
    assert max(_steps(rolls)) <= STEP + TOL, max(_steps(rolls))   # into manual and out
    seen = feeder.decisions_since(t0)
    during = [v for v in seen if w0 + 0.2 < float(v['tick_time']) < w1 - 0.1]
    assert during and all(v['source'] == 'manual' and v['reason'] == 'manual'
                          for v in during), during[:3]
    held = [float(v['roll_cmd']) for v in during if float(v['tick_time']) > w0 + ramp + 0.2]
    assert len(held) >= 10 and all(r == pytest.approx(-PSI, rel=1e-5) for r in held)
    # the mode's law ran underneath: the MPC kept solving (its model knows the command that
    # went out, so with mpc.rate_limit its own roll stays within reach of the pilot's)
    assert all(math.isfinite(float(v['step_time'])) for v in during)
    assert sum(int(v['iterations']) > 0 for v in during) >= 0.5 * len(during), during[:3]
    after = [v for v in seen if float(v['tick_time']) > w1 + TIMEOUT + 0.2]
    assert after and all(v['source'] == 'mode' for v in after), after[:3]   # stale: no win
    last = after[-1]
    assert float(last['roll_cmd']) == pytest.approx(float(last['law_roll']), rel=1e-5)
    level, values, _ = _status(probe, time.monotonic())
    assert int(values['manual_commands']) >= len(during) and values['manual_active'] == 'False'


def test_bad_manual_commands_are_rejected_and_counted(loop):
    probe, process, feeder, _ = loop
    before = _status(probe, time.monotonic())[1]
    t0 = time.monotonic()
    for value in (math.nan, math.inf, 2.0 * PSI, -1.0):
        feeder.manual = value
        time.sleep(0.3)
    feeder.manual = None
    time.sleep(0.5)
    level, values, _ = _status(probe, time.monotonic())

    def grew(code):
        return int(values[f'manual_rejected_{code}']) - int(before[f'manual_rejected_{code}'])
    assert grew('non_finite') >= 5 and grew('out_of_range') >= 5, values
    assert int(values['manual_accepted']) == int(before['manual_accepted'])
    assert all(v['source'] == 'mode' for v in feeder.decisions_since(t0))
    assert process.alive()
    assert '(non_finite; 1 so far)' in process.output()
    assert '(out_of_range; 1 so far)' in process.output()


def test_envelope_trips_escapes_over_manual_and_recovers_with_an_error_meanwhile(loop):
    probe, process, feeder, _ = loop
    trips = int(_status(probe, time.monotonic())[1]['envelope_trips'])
    t0 = time.monotonic()
    feeder.pose, feeder.manual = dict(LOW), -PSI      # low, and the pilot pushing left
    try:
        time.sleep(2.0)
        level, values, message = _status(probe, time.monotonic())
    finally:
        feeder.pose, feeder.manual = dict(INSIDE), None
    escaping = feeder.decisions_since(t0 + 0.3)
    assert level == 2 and 'ENVELOPE elevation' in message, message
    assert values['envelope'] == 'tripped' and int(values['envelope_trips']) == trips + 1
    assert escaping and all(v['source'] == 'envelope' and v['reason'] == 'envelope'
                            for v in escaping[:20])
    # turning up: from west to north is a right turn (positive roll), reached at the rate
    assert max(float(v['roll_cmd']) for v in escaping) == pytest.approx(PSI, rel=1e-5)
    assert 'ENVELOPE: elevation limit crossed' in process.output()
    time.sleep(1.0)
    level, values, message = _status(probe, time.monotonic())
    assert level < 2 and values['envelope'] == 'inside', message
    assert all(v['source'] == 'mode' for v in feeder.decisions_since(time.monotonic() - 0.5))
    assert 'back inside the envelope' in process.output()
    # an escape point outside the envelope is refused at run time, the old one kept
    (ok, reason), = probe.set_parameters('mpc', {'envelope.escape_elevation': 0.1})
    assert not ok and 'escape point' in reason, reason


def test_rate_limit_never_exceeded_by_any_command_sent(loop):
    probe, process, feeder, record = loop
    with open(record, newline='') as handle:
        rows = list(csv.DictReader(handle))
    # the record is written as the states arrive: the rows so far, every one a command sent
    rolls = [float(r['roll_cmd']) for r in rows]
    assert len(rolls) > 100 and max(_steps(rolls)) <= STEP + TOL
    sources = {r['source'] for r in rows}
    assert {'mode', 'manual', 'envelope'} <= sources, sources
    limited = sum(r['rate_limited'] == '1' for r in rows)
    assert limited >= 5, limited        # the switches above needed the limit
    received = [v for _, v in probe.rolls_since(0.0)]
    assert max(_steps(received)) <= STEP + TOL


def test_an_unusable_envelope_stops_the_node_at_start_naming_it(ros):
    code, output = run_to_exit('mpc', {'envelope.escape_elevation': 0.1}, timeout=60.0,
                               namespace=NAMESPACE + '_start')
    assert code == 2 and "parameter 'envelope'" in output and 'escape point' in output, output
