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
Arming a real kite: the mpc node is a lifecycle node, commanding only while ACTIVE.

``controller --ros-args -p external_kite:=true`` is fed kite states from here (the test is
the kite driver) and driven through the standard lifecycle services (change_state,
get_state) from rclpy, as ``ros2 lifecycle set /mpc configure`` / ``activate`` do.
"""

import math
import threading
import time

import pytest
from ros_processes import diag_values, Probe, RosProcess

from kite_mpc.nodes import messages as msgs

pytestmark = pytest.mark.integration
NAMESPACE = '/it_lifecycle'


class _Driver:
    """A kite driver: publishes a kite_state crossing the eight's centre at 50 Hz."""

    def __init__(self, probe):
        self._pub = probe.node.create_publisher(msgs.JointState, 'kite_state', msgs.CONTROL_QOS)
        self._clock = probe.node.get_clock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        phi, beta, phi_dot = 0.0, math.radians(31.0), 25.0 / (200.0 * math.cos(0.54))
        while not self._stop.is_set():
            self._pub.publish(msgs.kite_state_message(self._clock.now().nanoseconds, phi,
                                                      beta, phi_dot, 0.0))
            time.sleep(0.02)

    def close(self):
        self._stop.set()
        self._thread.join(timeout=2.0)


def _status(probe, since):
    status = probe.wait_for(lambda: probe.last_status('mpc', since), 5.0)
    assert status is not None, 'no /diagnostics from the mpc node'
    return status


def test_an_external_kite_is_commanded_only_between_activate_and_deactivate(ros, tmp_path):
    probe = Probe(NAMESPACE)
    process = RosProcess('controller', NAMESPACE,
                         {'external_kite': True, 'diagnostics.period': 0.25}, log_dir=tmp_path)
    driver = _Driver(probe)
    try:
        # unconfigured at start: guidance flows, no command
        assert probe.wait_for(lambda: len(probe.guidance) > 20, 60.0), process.output()
        assert probe.lifecycle_state('mpc') == 'unconfigured'
        time.sleep(1.0)
        status = _status(probe, time.monotonic())
        assert diag_values(status)['lifecycle_state'] == 'unconfigured'
        assert 'configure' in status.message and len(probe.roll) == 0

        assert probe.change_state('mpc', 'configure')
        assert probe.lifecycle_state('mpc') == 'inactive'
        time.sleep(1.0)
        assert len(probe.roll) == 0, 'an inactive node sent roll_cmd'
        assert diag_values(_status(probe, time.monotonic()))['lifecycle_state'] == 'inactive'

        assert probe.change_state('mpc', 'activate')
        t_on = time.monotonic()
        assert probe.lifecycle_state('mpc') == 'active'
        assert probe.wait_for(lambda: len(probe.rolls_since(t_on)) >= 20, 5.0), \
            process.output()[-3000:]
        values = diag_values(_status(probe, time.monotonic()))
        assert values['lifecycle_state'] == 'active' and int(values['mpc_commands']) > 0

        assert probe.change_state('mpc', 'deactivate')
        t_off = time.monotonic()
        time.sleep(1.5)
        late = [t for t, _ in probe.rolls_since(t_off + 0.1)]
        assert not late, f'{len(late)} roll_cmd after deactivate'
        assert probe.lifecycle_state('mpc') == 'inactive'

        assert probe.change_state('mpc', 'activate')     # armed again: commands resume
        t_again = time.monotonic()
        assert probe.wait_for(lambda: len(probe.rolls_since(t_again)) >= 10, 5.0)
        assert process.alive()
    finally:
        driver.close()
        code = process.stop()
        probe.close()
    assert code == 0, process.output()[-3000:]


def test_the_simulated_default_arms_itself(ros, tmp_path):
    probe = Probe(NAMESPACE + '_sim')
    process = RosProcess('controller', NAMESPACE + '_sim', log_dir=tmp_path)
    try:
        assert probe.wait_for(lambda: len(probe.roll) >= 10, 60.0), process.output()
        assert probe.lifecycle_state('mpc') == 'active'
    finally:
        process.stop()
        probe.close()
