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
``excite``: fly the identification manoeuvre -- K_GL plus roll steps or a chirp -- on roll_cmd.

    ros2 run kite_mpc plant & ros2 run kite_mpc guidance &
    ros2 run kite_mpc recorder --ros-args -p bag_file:=flight.mcap &
    ros2 run kite_mpc excite --ros-args -p excitation.duration:=20.0

In place of the mpc node (never beside a running one: both would command ``roll_cmd``).
Every ``mpc.sample_period`` it publishes ``clip(K_GL + e(t), +-kite.psi_max)`` from the
newest ``guidance`` (:class:`kite_mpc.flightlog.excitation.Excitation`: ``excitation.*``),
the offset only while |d| <= ``excitation.max_distance`` and the elevation (from
``kite_state``) >= ``excitation.min_elevation``; after ``excitation.duration`` K_GL alone.
Each command also goes out as an ``mpc_decision`` record (law ``excite``, the command and
K_GL; header stamp = the stamp of the state the guidance answered), so a bag holds the
tick's state-to-command latency and ``identify`` writes ``guidance.command_delay`` as
latency + dead time. Guidance older than ``mpc.state_timeout`` sends nothing (WARN). On a
real kite: with the
mpc node deactivated (``ros2 lifecycle set /mpc deactivate``) and a pilot ready.
"""

import math

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from kite_mpc.flightlog.excitation import Excitation, ExcitationParams
from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime
from kite_mpc.nodes.parameter_table import EXCITE_NODE


def excitation_params(values):
    """Return the ExcitationParams of the excitation.* parameters (ParameterError if bad)."""
    try:
        return ExcitationParams(**{k.split('.', 1)[1]: v for k, v in values.items()
                                   if k.startswith('excitation.')})
    except ValueError as exc:
        raise params.ParameterError('excitation', str(exc)) from exc


class ExciteNode(Node):
    """Publish K_GL plus the excitation offset on roll_cmd."""

    def __init__(self, **kwargs):
        super().__init__('excite', **kwargs)
        self._values = params.declare(self, EXCITE_NODE)
        self._excitation = Excitation(excitation_params(self._values))
        self._kite = params.kite_params(self._values)
        self._guidance = None
        self._beta = math.nan
        self._first_ns = None
        self._done = False
        self._pub = self.create_publisher(Float64, 'roll_cmd', msgs.CONTROL_QOS)
        self._decision_pub = self.create_publisher(DiagnosticArray, 'mpc_decision', 10)
        self._decision_name = f'{self.get_fully_qualified_name()}: decision'
        self.create_subscription(JointState, 'guidance', self._on_guidance, msgs.INPUT_QOS)
        self.create_subscription(JointState, 'kite_state', self._on_state,
                                 msgs.EXTERNAL_INPUT_QOS)
        self.create_timer(self._values['mpc.sample_period'], self._on_tick)
        p = self._excitation.params
        self.get_logger().info(
            f'excitation: {p.kind} of {math.degrees(p.amplitude):.1f} deg on K_GL for '
            f'{p.duration:g} s from {p.start:g} s after the first command -> '
            f"{self.resolve_topic_name('roll_cmd')}")

    def _on_guidance(self, msg):
        try:
            self._guidance = msgs.parse_guidance(msg)
        except msgs.Rejected as exc:
            self.get_logger().warning(f'guidance rejected: {exc}', throttle_duration_sec=5.0)

    def _on_state(self, msg):
        try:
            self._beta = msgs.parse_kite_state(msg).beta
        except msgs.Rejected:
            pass

    def _on_tick(self):
        g = self._guidance
        now = self.get_clock().now().nanoseconds
        if g is None or (now - g.stamp_ns) * 1e-9 > self._values['mpc.state_timeout']:
            self.get_logger().warning('no fresh guidance: no roll_cmd sent',
                                      throttle_duration_sec=5.0)
            return
        if self._first_ns is None:
            self._first_ns = now
        t = (now - self._first_ns) * 1e-9
        beta = self._beta if math.isfinite(self._beta) else math.pi / 2
        roll = self._excitation.command(t, g.K_GL, g.d, beta, self._kite.psi_max)
        self._pub.publish(msgs.roll_message(roll))
        self._decision_pub.publish(diag.array(msgs.ns_to_stamp(g.stamp_ns), [diag.status(
            self._decision_name, diag.OK, 'excite', {
                'law': 'excite', 'reason': 'none', 'roll_cmd': roll, 'K_GL': g.K_GL,
                'offset': roll - g.K_GL})]))
        p = self._excitation.params
        if not self._done and t >= p.start + p.duration:
            self._done = True
            self.get_logger().info('excitation done: K_GL alone from now on')


def main(args=None):
    """Run the excite node until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [ExciteNode()], args=args, name='excite')


if __name__ == '__main__':
    raise SystemExit(main())
