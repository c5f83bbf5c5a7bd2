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
The timing floor of the integration tests: a bare rclpy timer in a process of its own.

    python test/floor_timer.py NAMESPACE PERIOD

Publishes ``floor_tick`` (std_msgs/Float64, the CONTROL_QOS of roll_cmd) once per
``PERIOD`` seconds from a SingleThreadedExecutor with nothing else to do. The probe
receives it exactly like roll_cmd (the middleware's reception time), so both see the
same host stalls, DDS delivery and load: what roll_cmd shows beyond this floor in the
same window is the node's (ros_processes.Probe.floor_since, loop_checks.check_regular).
"""

import sys


def main(argv):
    namespace, period = argv[1], float(argv[2])
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from std_msgs.msg import Float64

    from kite_mpc.nodes import messages as msgs
    rclpy.init()
    node = rclpy.create_node('floor_timer', namespace=namespace)
    pub = node.create_publisher(Float64, 'floor_tick', msgs.CONTROL_QOS)
    node.create_timer(period, lambda: pub.publish(Float64(data=0.0)))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    sys.exit(main(sys.argv))
