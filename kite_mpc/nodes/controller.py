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
``controller``: plant (unless ``external_kite``), guidance and mpc nodes in one process.

    ros2 run kite_mpc controller [--ros-args --params-file my.yaml -p run_duration:=60.0
                                  -p record_file:=run.csv -p bag_file:=run.mcap
                                  -p external_kite:=true]

The nodes are the same classes the ``plant``, ``guidance`` and ``mpc`` executables run.
Each node, the ``controller`` node too, is spun by a SingleThreadedExecutor of its own on
a thread of its own (``runtime.run``; no MultiThreadedExecutor), so the MPC tick never
waits for the plant's or the guidance law's callbacks; the mpc node's timer has a
MutuallyExclusiveCallbackGroup of its own, and the solve runs on the MPC's worker thread
(CasADi releases the GIL while it solves). The ``controller`` node holds the process's
own parameters (external_kite, run_duration, status_period) and logs one status line
every status_period: tick rate, share of MPC commands, cross-track RMS.
``executor``: ``events`` spins the nodes with rclpy's experimental EventsExecutor (C++)
instead, which hands a message from one node's thread to the next faster.
``bag_file`` adds the bag recorder (``kite_mpc.nodes.bag_recorder``) to the process.
``run_duration`` > 0 ends the run with exit code 0 after that time; Ctrl-C and SIGTERM
end it cleanly with exit code 0 too.
"""

from rclpy.node import Node

from kite_mpc.nodes import parameters as params
from kite_mpc.nodes import runtime
from kite_mpc.nodes.bag_recorder import BagRecorderNode
from kite_mpc.nodes.guidance_node import GuidanceNode
from kite_mpc.nodes.mpc_node import MpcNode
from kite_mpc.nodes.plant_node import PlantNode


class ControllerNode(Node):
    """The process's own parameters, the status line and the run duration."""

    def __init__(self, stop_event, **kwargs):
        super().__init__('controller', **kwargs)
        self._values = params.declare(self, params.CONTROLLER_NODE)
        self._stop = stop_event
        self.external_kite = self._values['external_kite']
        self.executor_kind = self._values['executor']     # read by runtime.run
        self.bag_file = self._values['bag_file']
        self._mpc = None
        self._status_period = self._values['status_period']
        self.create_timer(self._status_period, self._on_status)
        duration = self._values['run_duration']
        self._end_timer = None
        if duration > 0.0:
            self._end_timer = self.create_timer(duration, self._on_end)

    def attach(self, mpc_node):
        """Report on ``mpc_node`` in the status line."""
        self._mpc = mpc_node

    def _on_status(self):
        if self._mpc is None:
            return
        ticks, mpc, d_rms = self._mpc.take_status()
        reasons = self._mpc.reasons
        top = ', '.join(f'{k} {v}' for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])[:3])
        share = f'{100.0 * mpc / ticks:.0f} %' if ticks else 'n/a'
        self.get_logger().info(
            f'tick rate {ticks / self._status_period:.1f} Hz, MPC commands {share}, '
            f'cross-track RMS {d_rms:.2f} m' + (f' (fallbacks so far: {top})' if top else ''))

    def _on_end(self):
        self._end_timer.cancel()
        self.get_logger().info(f"run_duration {self._values['run_duration']:g} s reached")
        self._stop.set()


def build(stop_event):
    """Return the nodes of the closed loop: controller, [bag recorder], [plant], guidance, mpc."""
    controller = ControllerNode(stop_event)
    nodes = [controller]
    try:
        if controller.bag_file:   # first: it hears the others' first messages
            nodes.append(BagRecorderNode())
        if not controller.external_kite:
            nodes.append(PlantNode())
        nodes.append(GuidanceNode())
        # a real kite is armed explicitly: with external_kite the mpc node waits
        # unconfigured for configure + activate (its lifecycle services)
        mpc = MpcNode(autostart=False if controller.external_kite else None)
        nodes.append(mpc)
    except Exception:
        for node in reversed(nodes):
            node.destroy_node()
        raise
    controller.attach(mpc)
    return nodes


def main(args=None):
    """Run the closed loop in one process until stopped or run_duration; return exit code."""
    return runtime.run(build, args=args, name='controller')


if __name__ == '__main__':
    raise SystemExit(main())
