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
``recorder``: the package's topics into an MCAP bag (``bag_file``), in-process, as rosbag2 would.

    ros2 run kite_mpc recorder --ros-args -p bag_file:=flight.mcap     # beside any topology
    ros2 run kite_mpc controller --ros-args -p bag_file:=flight.mcap   # added to the loop

Subscribes (raw: the serialised CDR bytes, never deserialised) to every topic of
:data:`kite_mpc.bag.TOPICS` under the node's namespace -- kite_state, kite_state_true,
kite_state_estimate, guidance, roll_cmd, mpc_prediction, mpc_decision, /diagnostics,
reference_path -- and writes each message with its receive time (ROS clock) as log_time and
its header stamp as publish_time (:class:`kite_mpc.bag.BagWriter`: the file is flushed at
least every 0.5 s, so a killed process leaves a readable bag). The parameter values are
stored in the bag as the metadata record ``kite_mpc_parameters`` (``replay`` and
``identify`` read the tether, kite and path from it).
"""

from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from kite_mpc import bag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime

_CLASSES = {'sensor_msgs/msg/JointState': JointState, 'std_msgs/msg/Float64': Float64,
            'nav_msgs/msg/Path': Path, 'diagnostic_msgs/msg/DiagnosticArray': DiagnosticArray}
#: what the package's publishers offer on each topic (for the bag's offered_qos_profiles)
OFFERED = {'reference_path': msgs.LATCHED_QOS}
#: [-] messages a subscription may queue while the recorder is busy
DEPTH = 200
#: [s] period of the flush check (the writer flushes at most every bag.FLUSH_PERIOD)
FLUSH_CHECK = 0.1


def qos_text(profile):
    """Return an rclpy QoSProfile as rosbag2's offered_qos_profiles YAML."""
    return bag.qos_yaml(reliability=profile.reliability.name.lower(),
                        durability=profile.durability.name.lower(),
                        history=profile.history.name.lower(), depth=profile.depth)


def subscription_qos(topic):
    """Return the QoS the recorder subscribes ``topic`` with (receives every publisher)."""
    if topic == 'reference_path':
        return msgs.LATCHED_QOS
    # kite_state may come from another team's driver with sensor-data QoS: best effort
    # matches it and reliable publishers; the package's own topics are reliable
    reliability = (ReliabilityPolicy.BEST_EFFORT if topic == 'kite_state'
                   else ReliabilityPolicy.RELIABLE)
    return QoSProfile(depth=DEPTH, reliability=reliability,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)


class BagRecorderNode(Node):
    """Write the package's topics to the MCAP bag ``bag_file``."""

    def __init__(self, **kwargs):
        super().__init__('bag_recorder', **kwargs)
        self._values = params.declare(self, [s.name for s in params.SPECS])
        path = self._values['bag_file']
        if not path:
            raise params.ParameterError('bag_file', "is empty: name the .mcap file to write "
                                                    '(-p bag_file:=flight.mcap)')
        metadata = {'kite_mpc_parameters': {k: repr(v) for k, v in self._values.items()}}
        try:
            self._writer = bag.BagWriter(path, metadata=metadata)
        except bag.BagError as exc:
            raise params.ParameterError('bag_file', str(exc)) from exc
        self._subs = []
        for topic, type_name in bag.TOPICS.items():
            name = self.resolve_topic_name(topic)
            self._writer.add_topic(name, type_name,
                                   qos_text(OFFERED.get(topic, msgs.CONTROL_QOS)))
            self._subs.append(self.create_subscription(
                _CLASSES[type_name], topic, self._callback(name), subscription_qos(topic),
                raw=True))
        self.create_timer(FLUSH_CHECK, self._flush)
        self.get_logger().info(f'recording {len(self._subs)} topics into {path} (MCAP, '
                               f'ROS 2 profile as rosbag2 {bag.ROSBAG2_VERSION} writes it)')

    def _callback(self, name):
        writer, clock = self._writer, self.get_clock()

        def on_message(data):
            if writer is self._writer:      # not closed yet
                writer.write_cdr(name, data, clock.now().nanoseconds)
        return on_message

    def _flush(self):
        if self._writer is not None:
            self._writer.flush_due()

    @property
    def messages(self):
        """Return the number of messages written so far."""
        return self._writer.count if self._writer is not None else 0

    def close(self):
        """Write the bag's summary and close it (called by runtime.run at shutdown)."""
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.close()
            self.get_logger().info(f'bag {writer.path}: {writer.count} messages')


def main(args=None):
    """Run the recorder until Ctrl-C / SIGTERM; return the exit code."""
    return runtime.run(lambda stop: [BagRecorderNode()], args=args, name='recorder')


if __name__ == '__main__':
    raise SystemExit(main())
