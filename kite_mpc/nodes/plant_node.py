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
``plant``: the simulated kite (core KitePlant or DynamicPlant, by plant.fidelity) in real time.

Every 1/``plant.publish_rate`` s it advances the plant by the wall time elapsed since
the last tick, each roll command acting from the moment it arrived and held until the
next (zero-order hold, like the actuator; the dynamic plant's dead time runs from the
arrival),
then publishes the measurement on ``kite_state`` stamped with the time it was taken
(with the seeded position and velocity noise of plant.position_noise / velocity_noise
when plant.fidelity is realistic; exact on the paper plant), and the true state
(azimuth, elevation, heading, speed, actual roll) with the same stamp on
``kite_state_true``, the ground truth an estimate is judged against (and ``report``
judges the true d on). The wall time's uneven steps do not change the wind: the plants
draw their gusts on a fixed grid of simulated time (``plant.grid_steps``), so one
``plant.seed`` gives the same gusts from run to run.
Subscribes ``roll_cmd``; a bad command is rejected (counted, logged, not applied).
Before the first command the roll is 0; with ``plant.wait_for_command`` (default) the
kite does not move at all until then (its state is published, stamped now), so a run
starts the same whatever order the processes come up in.

On simulated time (``use_sim_time``) the plant is the clock: a wall-clock timer
advances the simulated time by ``plant.clock_step`` every clock_step /
``plant.real_time_factor`` wall seconds, publishes it on ``/clock`` (rosgraph_msgs/Clock,
starting at 0 like a simulator) and integrates the kite every 1/publish_rate simulated
seconds, stamped with the simulated time. The other nodes' timers, stamps and ages then
follow /clock; the MPC's solver budget stays wall-clock (a compute limit).

Run-time changes of kite.* and plant.* (except initial_* and publish_rate, read-only)
rebuild the plant and continue from the current true state.

A plant that fails (kite_mpc.plant.PlantFailure: the kite hit the ground or its state
became non-finite, plant.fidelity dynamic) is not advanced again: one ERROR names the
reason, nothing more is published on kite_state / kite_state_true, and /diagnostics
reports ERROR with the reason until the node is restarted.
"""

import threading

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rosgraph_msgs.msg import Clock as ClockMessage
from std_msgs.msg import Float64

from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime

#: longest wall-time gap integrated in one tick [s]: after a stall the plant does not jump.
MAX_STEP = 0.25
#: /clock: reliable, keep last 1 (matches rclpy's best-effort clock subscription too)
CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)


class PlantNode(Node):
    """Integrate the simulated kite and publish its measured state."""

    def __init__(self, **kwargs):
        super().__init__('plant', **kwargs)
        self._values = params.declare(self, params.PLANT_NODE)
        self._lock = threading.Lock()
        self._plant = self._make_plant(self._values)
        self._roll_cmd = 0.0                   # [rad] newest command received
        self._held = 0.0                       # [rad] the command in effect at _last_ns
        self._pending = []                     # [(arrival [ns], roll [rad])] since then
        self._commands = diag.InputHealth(self.get_logger(), 'roll_cmd')
        self._ticks = 0
        self._late = diag.Window()             # [s] timer lateness in the diagnostics window
        self._failure = None                   # [-] PlantFailure text once the kite crashed
        self._slack_warned = False             # [-] the slack tether was reported (once)

        group = MutuallyExclusiveCallbackGroup()
        self._state_pub = self.create_publisher(msgs.JointState, 'kite_state', msgs.CONTROL_QOS)
        self._true_pub = self.create_publisher(msgs.JointState, 'kite_state_true',
                                               msgs.CONTROL_QOS)
        self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics',
                                               msgs.DIAGNOSTICS_QOS)
        self.create_subscription(Float64, 'roll_cmd', self._on_roll_cmd,
                                 msgs.EXTERNAL_INPUT_QOS, callback_group=group)
        self._period = 1.0 / self._values['plant.publish_rate']
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._last_ns = self.get_clock().now().nanoseconds
        if self._sim_time:   # the plant is the clock: /clock from a wall-clock timer
            self._clock_pub = self.create_publisher(ClockMessage, '/clock', CLOCK_QOS)
            self._sim_ns = self._last_ns = self._next_state_ns = 0
            step = self._values['plant.clock_step']
            self._clock_step_ns = int(round(step * 1e9))
            self.create_timer(step / self._values['plant.real_time_factor'], self._on_clock,
                              callback_group=group, clock=Clock(clock_type=ClockType.STEADY_TIME))
        else:
            self.create_timer(self._period, self._on_tick, callback_group=group)
            self._publish_state(self._last_ns)
        self.create_timer(self._values['diagnostics.period'], self._on_diagnostics)
        self.add_on_set_parameters_callback(params.on_set_callback(self._values, self._apply))
        self.get_logger().info(
            f"simulating the kite ({self._values['plant.fidelity']} model) at "
            f"{self._values['plant.publish_rate']:g} Hz on "
            f"{self.resolve_topic_name('kite_state')}" + (
                f", publishing /clock at {self._values['plant.real_time_factor']:g}x real "
                'time' if self._sim_time else ''))

    def _make_plant(self, values, previous=None):
        from kite_mpc.plants import make_plant
        try:
            plant = make_plant(params.plant_params(values), params.kite_params(values))
        except params.ParameterError:
            raise
        except (ValueError, TypeError) as exc:
            raise params.ParameterError('plant', str(exc)) from exc
        if previous is not None:  # run-time rebuild: continue from where the kite is
            true = previous.true_state()
            kwargs = {'speed': true.speed} if hasattr(plant, 'full_state') else {}
            plant.reset(phi=true.phi, beta=true.beta, heading=true.heading, roll=true.roll,
                        **kwargs)
        return plant

    def _apply(self, values, changed):
        if any(n.startswith(('kite.', 'plant.')) for n in changed):
            with self._lock:
                self._plant = self._make_plant(values, previous=self._plant)

    def _on_roll_cmd(self, msg):
        try:
            roll = msgs.parse_roll(msg)
        except msgs.Rejected as exc:
            self._commands.reject(exc.code, exc.detail)
            return
        self._commands.accepted += 1
        self._roll_cmd = roll
        # it acts from its arrival (the same callback group as the ticks: no lock needed)
        self._pending.append((self.get_clock().now().nanoseconds, roll))

    def _on_clock(self):
        """Advance the simulated time one clock step, publish /clock and the state when due."""
        self._sim_ns += self._clock_step_ns
        self._clock_pub.publish(ClockMessage(clock=Time(nanoseconds=self._sim_ns).to_msg()))
        if self._sim_ns >= self._next_state_ns:
            while self._next_state_ns <= self._sim_ns:
                self._next_state_ns += int(round(self._period * 1e9))
            self._step(self._sim_ns)

    def _on_tick(self):
        self._step(self.get_clock().now().nanoseconds)

    def _step(self, now_ns):
        """Integrate the kite up to ``now_ns`` (ROS time) and publish its state stamped so."""
        dt = min(MAX_STEP, max(0.0, (now_ns - self._last_ns) * 1e-9))
        self._late.add(max(0.0, dt - self._period))
        self._last_ns = now_ns
        pending, self._pending = self._pending, []
        if self._values['plant.wait_for_command'] and self._commands.accepted == 0:
            dt = 0.0   # frozen at the initial state until the controller is up
        if self._failure is not None:
            return   # the kite crashed: nothing new to publish
        from kite_mpc.plant import PlantFailure
        # each command acts from the moment it arrived, the one before it until then
        # (zero-order hold at the kite; the dead time's clock starts at the arrival)
        pieces, t, held = [], now_ns - int(round(dt * 1e9)), self._held
        for arrival, roll in pending:
            at = min(max(arrival, t), now_ns)
            if at > t:
                pieces.append((held, (at - t) * 1e-9))
                t = at
            held = roll
        if now_ns > t and dt > 0.0:
            pieces.append((held, (now_ns - t) * 1e-9))
        self._held = held
        with self._lock:
            try:
                for roll, span in pieces:
                    self._plant.advance(roll, span)
            except PlantFailure as exc:
                self._failure = str(exc)
                self.get_logger().error(f'the simulated kite failed, no longer advanced nor '
                                        f'published: {exc}')
                return
        if bool(getattr(self._plant, 'slack_seen', False)) and not self._slack_warned:
            self._slack_warned = True
            self.get_logger().warn('the tether went slack (negative tension): the dynamic '
                                   'plant keeps the kite on the sphere, what follows is not '
                                   'physical')
        self._ticks += 1
        self._publish_state(now_ns)

    def _publish_state(self, stamp_ns):
        with self._lock:
            m = self._plant.measure()
            true = self._plant.true_state()
        self._state_pub.publish(msgs.kite_state_message(stamp_ns, m.phi, m.beta,
                                                        m.phi_dot, m.beta_dot))
        self._true_pub.publish(msgs.full_state_message(stamp_ns, true))

    def _on_diagnostics(self):
        with self._lock:
            true = self._plant.true_state()
        phi, beta, heading, roll = true.phi, true.beta, true.heading, true.roll
        values = {'ticks': self._ticks, 'roll_cmd': self._roll_cmd,
                  'tick_late_max_window': self._late.max, 'phi': phi, 'beta': beta,
                  'heading': heading, 'roll': roll}
        values.update(self._commands.values())
        if self._values['plant.fidelity'] == 'dynamic':
            values.update(tension=true.tension, slack=bool(true.slack),
                          slack_seen=bool(self._plant.slack_seen))
        level, text = diag.OK, f'simulating, roll command {self._roll_cmd:+.3f} rad'
        if self._commands.accepted == 0:
            level, text = diag.WARN, ('no roll_cmd received yet: ' + (
                'waiting at the initial state' if self._values['plant.wait_for_command']
                else 'flying with roll 0'))
        if self._failure is not None:
            level, text = diag.ERROR, f'plant failed: {self._failure}'
        self._late.reset()
        status = diag.status(f'{self.get_fully_qualified_name()}: plant', level, text, values)
        self._diag_pub.publish(diag.array(self.get_clock().now().to_msg(), [status]))


def main(args=None):
    """Run the plant node until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [PlantNode()], args=args, name='plant')


if __name__ == '__main__':
    raise SystemExit(main())
