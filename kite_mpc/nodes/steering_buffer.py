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
``steering_buffer``: the kite-side node between the radio and the steering actuator.

What would run on the kite's control unit. Subscribes ``roll_plan``
(trajectory_msgs/JointTrajectory from the mpc node, kite_mpc.nodes.plan) and
``roll_cmd_ground`` (std_msgs/Float64: the ground's plain roll_cmd, e.g. relayed by
link_emulator with ``roll_cmd::roll_cmd_ground``), both best effort; every
1/``steering.rate`` s it publishes ``roll_cmd`` to the actuator: the newest plan's
command for now, else the newest plain command, within ``steering.max_age``; then the
last command held for ``steering.hold``; then ``steering.safe_roll`` in the last turn
direction (kite_mpc.steering.SteeringBuffer), limited to kite.roll_rate_max. Before
any input nothing is sent (the actuator's own default). Each change to hold or safe is
logged (at most once a second per cause) and the counts of each mode, the plans and
commands received and refused go to ``/diagnostics`` (WARN while holding, ERROR
while safe). A new plan (or, without plans, a new command) is also sent on at once, so
the buffer adds no sampling delay to the link's. Plans are ordered by their time, so a
late or repeated plan is refused (counted, not logged: reordering is what links do).
The first plan after a hold or the safe roll (the link back after an outage; the ground's
plain command may have flown in between) is spliced
onto the command that went out last (kite_mpc.nodes.plan.splice_plan): the step between
the two decays at ``steering.splice_rate_share`` x kite.roll_rate_max, so the return
adds at most that to the plan's own roll rate; ``splices`` and ``splice_max`` (the largest
step taken out, rad) go to ``/diagnostics``, with ``returns_plan`` and
``returns_command``: how often a plan or the ground's plain command took over first after
a hold or the safe roll. Each plan that arrives is acknowledged on
``roll_plan_ack`` (sensor_msgs/TimeReference: this clock at its arrival and the plan's
key, kite_mpc.nodes.plan.ack_message), which the ground measures the downlink's delay by
(kite_mpc.link.LinkEstimate; the link relays it up with kite_state).
"""

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import TimeReference
from std_msgs.msg import Float64
from trajectory_msgs.msg import JointTrajectory

from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime
from kite_mpc.nodes.plan import ACK_TOPIC, ack_message, parse_plan, splice_plan
from kite_mpc.steering import SteeringBuffer, SteeringParams

#: the buffer's modes after which a new plan is spliced: it flew its own roll (hold, safe),
#: which no plan foresaw. A plan replacing a plan (or the ground's command) is not: spliced
#: every 50 ms, the splice is a rate limiter inside the loop (2026-12-25, benchmarks/link.py,
#: paper plant, lossy link, auto: 0.69 -> 5.49 m; docs/link.md)
SPLICED_MODES = ('hold', 'safe')


def steering_params(values):
    """Return the SteeringParams of the steering.* and kite.* values."""
    try:
        return SteeringParams(max_age=values['steering.max_age'], hold=values['steering.hold'],
                              safe_roll=values['steering.safe_roll'],
                              psi_max=values['kite.psi_max'],
                              rate_max=values['kite.roll_rate_max'])
    except ValueError as exc:
        raise params.ParameterError('steering', str(exc)) from exc


class SteeringBufferNode(Node):
    """Play the newest roll plan to the actuator each tick; bounded hold, then safe."""

    def __init__(self, **kwargs):
        super().__init__('steering_buffer', **kwargs)
        self._values = params.declare(self, params.STEERING_NODE)
        self.buffer = SteeringBuffer(steering_params(self._values))
        self._last_roll = None          # [rad] the command that went out last
        self._own_roll = False          # [-] hold or safe flew since the last plan taken
        self.splices, self.splice_max = 0, 0.0
        #: the returns from hold / safe, by what took over first: a plan (spliced), or the
        #: ground's plain command (over a lossy link either may come back first; the buffer's
        #: rate limit slews to it, and the first plan after it is spliced onto that)
        self.returns = {'plan': 0, 'command': 0}
        self._pub = self.create_publisher(Float64, 'roll_cmd', msgs.CONTROL_QOS)
        self._ack_pub = self.create_publisher(TimeReference, ACK_TOPIC, msgs.CONTROL_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               msgs.DIAGNOSTICS_QOS)
        self.create_subscription(JointTrajectory, 'roll_plan', self._on_plan,
                                 msgs.EXTERNAL_HISTORY_QOS)
        self.create_subscription(Float64, 'roll_cmd_ground', self._on_command,
                                 msgs.EXTERNAL_HISTORY_QOS)
        self._plans = diag.InputHealth(self.get_logger(), 'roll_plan', log_period=1.0)
        self._commands = diag.InputHealth(self.get_logger(), 'roll_cmd_ground', log_period=1.0)
        self.create_timer(1.0 / self._values['steering.rate'], self._on_tick)
        self.create_timer(self._values['diagnostics.period'], self._on_diagnostics)
        self.add_on_set_parameters_callback(params.on_set_callback(self._values, self._apply))
        p = self.buffer.params
        self.get_logger().info(
            f"steering at {self._values['steering.rate']:g} Hz -> "
            f"{self.resolve_topic_name('roll_cmd')}: plays roll_plan / roll_cmd_ground up to "
            f'{p.max_age:g} s old, holds {p.hold:g} s, then rolls {p.safe_roll:g} rad')

    def _apply(self, values, changed):
        self.buffer.params = steering_params(values)

    def _now(self):
        return self.get_clock().now().nanoseconds * 1e-9

    def _on_plan(self, msg):
        arrival_ns = self.get_clock().now().nanoseconds
        try:
            plan = parse_plan(msg, self.buffer.params.psi_max)
        except msgs.Rejected as exc:
            self.buffer.reject(exc.code)
            self._plans.reject(exc.code, exc.detail)
            return
        self._ack_pub.publish(ack_message(msg, arrival_ns))   # the downlink's delay, measured
        if self._last_roll is not None and self._own_roll and plan.issued > self._issued():
            now = self._now()
            step = abs(self._last_roll - plan.at(now))
            plan = splice_plan(plan, now, self._last_roll,
                               self._values['steering.splice_rate_share']
                               * self.buffer.params.rate_max,
                               1.0 / self._values['steering.rate'], self.buffer.params.psi_max)
            if step > 1e-9:
                self.splices += 1
                self.splice_max = max(self.splice_max, step)
        if self.buffer.offer_plan(plan):
            self._own_roll = False
            self._plans.accepted += 1
            self._on_tick()       # at once: the link's delay, not the tick's, on top

    def _issued(self):
        plan = self.buffer.plan
        return -float('inf') if plan is None else plan.issued

    def _on_command(self, msg):
        try:
            roll = msgs.parse_roll(msg)
        except msgs.Rejected as exc:
            self.buffer.reject('bad_command')
            self._commands.reject(exc.code, exc.detail)
            return
        if self.buffer.offer_command(roll, self._now()):
            self._commands.accepted += 1
            if self.buffer.plan is None:
                self._on_tick()

    def _on_tick(self):
        before = self.buffer.mode
        roll, mode = self.buffer.output(self._now())
        if roll is not None:
            self._pub.publish(msgs.roll_message(roll))
            self._last_roll = roll
        self._own_roll = self._own_roll or mode in SPLICED_MODES
        if before in SPLICED_MODES and mode in self.returns:
            self.returns[mode] += 1
        if mode != before and mode in ('hold', 'safe'):
            p = self.buffer.params
            text = (f'no plan or command younger than {p.max_age:g} s: holding the last '
                    f'command for {p.hold:g} s' if mode == 'hold' else
                    f'safe: rolling {p.safe_roll:g} rad in the last turn direction')
            self.get_logger().warning(text, throttle_duration_sec=1.0)
        elif mode != before and before in ('hold', 'safe'):
            self.get_logger().info(f'{mode} again after {before}', throttle_duration_sec=1.0)

    def _on_diagnostics(self):
        b = self.buffer
        values = {f'ticks_{m}': n for m, n in b.counts.items()}
        values.update(mode=b.mode, plans=b.plans, commands=b.commands,
                      safe_entered=b.safe_entered, safe_after=b.params.safe_after,
                      safe_delay_max=b.safe_delay_max, splices=self.splices,
                      splice_max=self.splice_max, returns_plan=self.returns['plan'],
                      returns_command=self.returns['command'])
        values.update({f'rejected_{k}': v for k, v in b.rejected.items()})
        if b.plan is not None:
            values['plan_age'] = self._now() - b.plan.stamp
        values.update(self._plans.values())
        values.update(self._commands.values())
        level = {'safe': diag.ERROR, 'hold': diag.WARN, 'none': diag.WARN}.get(b.mode, diag.OK)
        status = diag.status(f'{self.get_fully_qualified_name()}: steering', level, b.mode,
                             values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [status]))


def main(args=None):
    """Run the steering buffer until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [SteeringBufferNode()], args=args, name='steering_buffer')


if __name__ == '__main__':
    raise SystemExit(main())
