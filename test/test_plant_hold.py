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
The plant node's hold (issue 39 item 3): a command acts on the kite from its arrival.

Before, each tick advanced the plant over the whole interval since the last tick with
the newest command: a command that arrived 15 ms before a tick acted 25 ms, from before
it was sent (up to one plant period of negative delay), and the dynamic plant's dead
time ran from the interval's start. The headless loop (``scenarios.simulate``) acts a
command at its delay; the node must do the same for the two to fly one loop.
"""

import pytest

MS = 1_000_000   # [ns]


@pytest.fixture
def node():
    import rclpy
    from rclpy.context import Context
    from rclpy.parameter import Parameter
    from kite_mpc.evaluation.scenarios import default_config_file
    from kite_mpc.nodes import parameters as params
    from kite_mpc.nodes.plant_node import PlantNode
    shipped = params.load_yaml_values(default_config_file())
    context = Context()
    rclpy.init(args=[], context=context)
    n = PlantNode(context=context,
                  parameter_overrides=[Parameter(k, value=v) for k, v in shipped.items()])
    try:
        yield n
    finally:
        n.destroy_node()
        rclpy.shutdown(context=context)


def _spans(node, monkeypatch):
    spans = []
    advance = type(node._plant).advance

    def spy(plant, command, duration):
        spans.append((float(command), round(float(duration), 9)))
        return advance(plant, command, duration)
    monkeypatch.setattr(type(node._plant), 'advance', spy)
    return spans


class _Clock:
    """A clock the test sets: the arrival times of the commands."""

    def __init__(self, ns):
        self.nanoseconds = ns

    def now(self):
        return self


def test_a_command_acts_from_its_arrival_the_one_before_until_then(node, monkeypatch):
    from std_msgs.msg import Float64
    spans = _spans(node, monkeypatch)
    t0 = node._last_ns                         # the last tick
    clock = _Clock(t0 + 10 * MS)
    monkeypatch.setattr(node, 'get_clock', lambda: clock)
    node._on_roll_cmd(Float64(data=0.1))       # arrives 10 ms after it
    node._step(t0 + 25 * MS)                   # the next tick
    assert spans == [(0.0, 0.010), (0.1, 0.015)]
    # two commands within one interval: each from its own arrival
    spans.clear()
    clock.nanoseconds = t0 + 30 * MS
    node._on_roll_cmd(Float64(data=0.2))
    clock.nanoseconds = t0 + 42 * MS
    node._on_roll_cmd(Float64(data=-0.3))
    node._step(t0 + 50 * MS)
    assert spans == [(0.1, 0.005), (0.2, 0.012), (-0.3, 0.008)]
    # no new command: the last one is held over the whole interval
    spans.clear()
    node._step(t0 + 75 * MS)
    assert spans == [(-0.3, 0.025)]
