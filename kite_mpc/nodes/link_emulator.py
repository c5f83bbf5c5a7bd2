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
import signal
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
import rclpy
from rclpy.executors import SingleThreadedExecutor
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
         'roll_plan': 'trajectory_msgs/msg/JointTrajectory'}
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


class LinkEmulator:
    """The two sides' nodes, the two channels and the delivery thread."""

    def __init__(self, ground: Node, values, kite_context, stop):
        self.ground = ground
        self._values = values
        try:
            outages = OutageSchedule(values['link.outage_duration'], values['link.outage_period'],
                                     values['link.outage_start'])
            now = time.monotonic()
            self.channels = {side: LinkDirection(direction_params(values, side),
                                                 values['link.seed'] * 2 + i, outages, now)
                             for i, side in enumerate(SIDES)}
            topics = {side: parse_topics(values[f'link.{side}_topics']) for side in SIDES}
        except ValueError as exc:
            raise params.ParameterError('link', str(exc)) from exc
        self.kite = Node('link_emulator', context=kite_context, enable_rosout=False)
        self._stop = stop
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
        ground.get_logger().info(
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
                due = [p for c in self.channels.values() for p in c.pop_due(now)]
                if not due:
                    nexts = [t for t in (c.next_due() for c in self.channels.values())
                             if t is not None]
                    self._cond.wait(min([0.1] + [t - now for t in nexts]))
                    continue
            for publisher, data in due:
                try:
                    publisher.publish(data)
                except Exception as exc:   # a context shutting down: the run is ending
                    self.ground.get_logger().warning(f'relay failed: {exc}',
                                                     throttle_duration_sec=1.0)

    def _on_diagnostics(self):
        values = {}
        with self._cond:
            out = self.channels['uplink'].in_outage(time.monotonic())
            for side, channel in self.channels.items():
                values.update(channel.values(f'{side}_'))
        if out != self._outage:
            self._outage = out
            self.ground.get_logger().info('link outage: nothing passes' if out
                                          else 'link back after the outage')
        values.update(outage=out, kite_domain=self._values['link.kite_domain'])
        level, text = (diag.WARN, 'outage') if out else (diag.OK, 'relaying')
        status = diag.status(f'{self.ground.get_fully_qualified_name()}: link', level, text,
                             values)
        for node, pub in zip((self.ground, self.kite), self._diag_pubs):
            pub.publish(diag.array(node.get_clock().now().to_msg(), [status]))

    def close(self):
        """Stop the delivery thread."""
        self._stop.set()
        with self._cond:
            self._cond.notify()
        self._thread.join(timeout=2.0)


def main(args=None):
    """Run the emulator until Ctrl-C / SIGTERM; return the exit code."""
    sys.setswitchinterval(runtime.SWITCH_INTERVAL)
    argv = runtime.with_default_params(sys.argv if args is None else args)
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    logger = rclpy.logging.get_logger('link_emulator')
    kite_context = rclpy.Context()
    emulator, executors, threads = None, [], []
    try:
        ground = Node('link_emulator')
        try:
            values = params.declare(ground, params.LINK_NODE)
            domain = values['link.kite_domain']
            if domain == rclpy.get_default_context().get_domain_id():
                raise params.ParameterError('link.kite_domain', f'{domain} is the ground '
                                            'domain (ROS_DOMAIN_ID): the link would not be '
                                            'the only path')
            rclpy.init(args=[argv[0]], context=kite_context, domain_id=domain,
                       signal_handler_options=SignalHandlerOptions.NO)
            emulator = LinkEmulator(ground, values, kite_context, stop)
        except params.ParameterError as exc:
            logger.fatal(f'cannot start: {exc}')
            return runtime.EXIT_BAD_PARAMETER
        for node, context in ((ground, None), (emulator.kite, kite_context)):
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            executors.append(executor)
            thread = threading.Thread(target=runtime._spin, args=(executor, stop, logger),
                                      daemon=True)
            threads.append(thread)
            thread.start()
        while not stop.wait(0.2):
            pass
    finally:
        stop.set()
        if emulator is not None:
            emulator.close()
        for thread in threads:
            thread.join(timeout=5.0)
        for executor in executors:
            executor.shutdown(timeout_sec=1.0)
        rclpy.try_shutdown(context=kite_context)
        rclpy.try_shutdown()
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return runtime.EXIT_OK


if __name__ == '__main__':
    raise SystemExit(main())
