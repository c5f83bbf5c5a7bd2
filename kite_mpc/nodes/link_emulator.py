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
``link_emulator``: a lossy radio link between a kite ROS domain and a ground ROS domain.

    link_emulator --ros-args -p link.kite_domain:=12 -p link.uplink.loss:=0.2 ...

One process, two rclpy contexts: the ground side in the process's ROS_DOMAIN_ID, the
kite side in ``link.kite_domain``. Each topic of ``link.uplink_topics`` (kite ->
ground) and ``link.downlink_topics`` (ground -> kite) is subscribed on one side (best
effort, keep last 10: it hears reliable and best-effort publishers alike) and published
on the other (reliable), as serialized bytes, through the seeded loss / delay /
duplication / outage channel of its direction (kite_mpc.link.LinkDirection; all topics
of a direction share it, as they share a radio). A thread of its own hands each packet
over when it is due (monotonic clock: the link is physical). Counters of both
directions go to ``/diagnostics`` on both sides every diagnostics.period (WARN while an
outage lasts); the start and end of each outage are logged once (INFO).
A topic is ``name``, ``name:type`` (e.g. std_msgs/msg/Float64) or
``name:type:other_name`` (published under another name on the far side, e.g.
``roll_cmd::roll_cmd_ground`` for the steering buffer); the package's topics have
their type built in (:data:`TYPES`). Nothing else connects the two domains.
"""

import importlib
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from kite_mpc.link import DirectionParams, LinkDirection, OutageSchedule
from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime

#: the package's topics and their types (other topics: name:type)
TYPES = {'kite_state': 'sensor_msgs/msg/JointState',
         'kite_state_true': 'sensor_msgs/msg/JointState',
         'kite_state_estimate': 'sensor_msgs/msg/JointState',
         'guidance': 'sensor_msgs/msg/JointState',
         'roll_cmd': 'std_msgs/msg/Float64', 'roll_cmd_manual': 'std_msgs/msg/Float64',
         'roll_plan': 'trajectory_msgs/msg/JointTrajectory',
         'roll_plan_ack': 'sensor_msgs/msg/TimeReference'}
SIDES = ('uplink', 'downlink')


def parse_topics(text):
    """Return [(name, type, far-side name)] of a ``link.*_topics`` value; ValueError if bad."""
    out = []
    for item in (t.strip() for t in text.split(',')):
        if not item:
            continue
        name, kind, far = (item.split(':') + ['', ''])[:3]
        kind = kind or TYPES.get(name, '')
        if not name or kind.count('/') != 2:
            raise ValueError(f'topic {item!r}: give name:package/msg/Type (the type of '
                             f'{name!r} is not built in)')
        out.append((name, kind, far or name))
    return out


def direction_params(values, side):
    """Return the DirectionParams of ``side`` (uplink | downlink) from the link.* values."""
    p = f'link.{side}.'
    return DirectionParams(loss=values[p + 'loss'], loss_model=values[p + 'loss_model'],
                           burst_length=values[p + 'burst_length'], delay=values[p + 'delay'],
                           jitter=values[p + 'jitter'], duplicate=values[p + 'duplicate'],
                           reorder=values[p + 'reorder'], max_queue=values['link.max_queue'])


def _message_type(kind):
    """Return the message class of ``package/msg/Type``."""
    package, _, name = kind.split('/')
    try:
        return getattr(importlib.import_module(f'{package}.msg'), name)
    except (AttributeError, ModuleNotFoundError, ValueError) as exc:
        raise params.ParameterError('link', f'no message type {kind!r}: {exc}') from exc


def hand_over(due, logger):
    """
    Publish each ``(channel, (publisher, data))`` of ``due``; return how many went out.

    ``pop_due`` counted each as delivered: one whose publication fails (a context
    shutting down, a middleware error) is counted out of it (``failed``) and logged
    (WARN, at most once a second).
    """
    sent = 0
    for channel, (publisher, data) in due:
        try:
            publisher.publish(data)
            sent += 1
        except Exception as exc:   # noqa: B902 - rclpy raises several kinds
            channel.count_failed()
            logger.warning(f'relay of a packet on {publisher.topic_name} failed, not '
                           f'delivered ({channel.counts.failed} so far): {exc}',
                           throttle_duration_sec=1.0)
    return sent


class LinkEmulator(Node):
    """The ground side's node, the kite side's node, the two channels and the delivery thread."""

    def __init__(self, kite_context, stop):
        super().__init__('link_emulator')
        self._stop = stop
        self._thread = None
        self.kite = None
        try:
            self._setup(kite_context)
        except Exception:          # a parameter that cannot be used: leave nothing behind
            self.close()
            if self.kite is not None:
                self.kite.destroy_node()
            rclpy.try_shutdown(context=kite_context)
            self.destroy_node()
            raise

    def _setup(self, kite_context):
        values = self._values = params.declare(self, params.LINK_NODE)
        domain = values['link.kite_domain']
        if domain == self.context.get_domain_id():
            raise params.ParameterError('link.kite_domain', f'{domain} is the ground domain '
                                        '(ROS_DOMAIN_ID): the link would not be the only path')
        try:
            outages = OutageSchedule(values['link.outage_duration'], values['link.outage_period'],
                                     values['link.outage_start'])
            now = self._t0 = time.monotonic()
            self._outages = outages
            self.channels = {side: LinkDirection(direction_params(values, side),
                                                 values['link.seed'] * 2 + i, outages, now)
                             for i, side in enumerate(SIDES)}
            topics = {side: parse_topics(values[f'link.{side}_topics']) for side in SIDES}
        except ValueError as exc:
            raise params.ParameterError('link', str(exc)) from exc
        rclpy.init(args=[sys.argv[0] if sys.argv else 'link_emulator'], context=kite_context,
                   domain_id=domain, signal_handler_options=SignalHandlerOptions.NO)
        ground = self
        self.kite = Node('link_emulator', context=kite_context, enable_rosout=False)
        self._cond = threading.Condition()
        self._outage = False
        ends = {'uplink': (self.kite, ground), 'downlink': (ground, self.kite)}
        for side in SIDES:
            source, sink = ends[side]
            for name, kind, far in topics[side]:
                cls = _message_type(kind)
                pub = sink.create_publisher(cls, far, msgs.CONTROL_QOS)
                source.create_subscription(cls, name, self._relay(side, pub),
                                           msgs.EXTERNAL_HISTORY_QOS, raw=True)
        self._diag_pubs = [n.create_publisher(DiagnosticArray, '/diagnostics',
                                              msgs.DIAGNOSTICS_QOS) for n in (ground, self.kite)]
        ground.create_timer(values['diagnostics.period'], self._on_diagnostics)
        self._thread = threading.Thread(target=self._deliver, name='link_delivery',
                                        daemon=True)
        self._thread.start()
        self.get_logger().info(
            f"relaying {', '.join(t[0] for t in topics['uplink'])} kite (domain "
            f"{values['link.kite_domain']}) -> ground, "
            f"{', '.join(t[0] for t in topics['downlink'])} ground -> kite; "
            + '; '.join(f'{s}: {self._describe(self.channels[s].params)}' for s in SIDES)
            + (f"; outages of {outages.duration:g} s every {outages.period:g} s from "
               f"{outages.start:g} s" if outages.duration > 0 else ''))

    @staticmethod
    def _describe(p):
        burst = f' (bursts of {p.burst_length:g})' if p.loss_model == 'gilbert_elliott' else ''
        return (f'loss {100 * p.loss:g} %{burst}, delay {1e3 * p.delay:g} + '
                f'U(0, {1e3 * p.jitter:g}) ms, duplicates {100 * p.duplicate:g} %')

    def _relay(self, side, publisher):
        channel = self.channels[side]

        def on_message(data):
            with self._cond:
                channel.offer(time.monotonic(), (publisher, data))
                self._cond.notify()
        return on_message

    def _deliver(self):
        """Publish every packet when it is due, until stopped."""
        while not self._stop.is_set():
            with self._cond:
                now = time.monotonic()
                due = [(c, p) for c in self.channels.values() for p in c.pop_due(now)]
                if not due:
                    nexts = [t for t in (c.next_due() for c in self.channels.values())
                             if t is not None]
                    self._cond.wait(min([0.1] + [t - now for t in nexts]))
                    continue
            hand_over(due, self.get_logger())

    def _on_diagnostics(self):
        now = time.monotonic()
        elapsed = now - self._t0            # [s] since the link started (the schedule's clock)
        values = {'elapsed': elapsed, 'outage_time': self._outages.time_out(elapsed)}
        with self._cond:
            out = self.channels['uplink'].in_outage(now)
            for side, channel in self.channels.items():
                values.update(channel.values(f'{side}_'))
        if out != self._outage:
            self._outage = out
            self.get_logger().info('link outage: nothing passes' if out
                                   else 'link back after the outage')
        values.update(outage=out, kite_domain=self._values['link.kite_domain'])
        level, text = (diag.WARN, 'outage') if out else (diag.OK, 'relaying')
        status = diag.status(f'{self.get_fully_qualified_name()}: link', level, text, values)
        for node, pub in zip((self, self.kite), self._diag_pubs):
            pub.publish(diag.array(node.get_clock().now().to_msg(), [status]))

    def close(self):
        """Stop the delivery thread (runtime.run calls this before destroying the nodes)."""
        self._stop.set()
        if self._thread is not None:
            with self._cond:
                self._cond.notify()
            self._thread.join(timeout=2.0)
            self._thread = None


def main(args=None):
    """Run the emulator until Ctrl-C / SIGTERM; return the exit code."""
    def make_nodes(stop):
        emulator = LinkEmulator(rclpy.Context(), stop)
        return [emulator, emulator.kite]    # both spun, closed, destroyed by runtime.run
    return runtime.run(make_nodes, args=args, name='link_emulator')


if __name__ == '__main__':
    raise SystemExit(main())
