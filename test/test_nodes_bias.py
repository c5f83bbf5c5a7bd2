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
The estimator's lateral acceleration bias on its way to the MPC in ROS (issue 23 item 2).

The guidance node publishes it as ``a_bias`` in ``guidance`` (NaN when the estimator is
off or has no bias state); the mpc node parses it (a publisher without it is still
accepted: no bias) and hands it to ``MpcController.step`` as ``accel_bias``. Over real
DDS: a guidance node fed a kite that turns at a roll its filter is never told of
(no roll_cmd) estimates the bias that turn needs and publishes it; with the bias state
or the estimator switched off at run time the value is NaN.
"""

from dataclasses import dataclass
import math
import subprocess
import sys
import threading
import time

import pytest
from ros_processes import diag_values, Probe, RosProcess
from sensor_msgs.msg import JointState

from kite_mpc.nodes import messages as msgs

FEED_NAMESPACE = '/it_bias_feed'
ROLL = -0.03         # [rad] the roll the fed kite flies (its filter assumes 0: no roll_cmd):
#                      to the left, climbing from the eight's crossing (never to the ground)
BIAS_NOISE = 0.5     # [m/s^2/sqrt(s)] estimator.bias_noise of the guidance node


@dataclass(frozen=True)
class _Out:  # the fields of a core GuidanceOutput the message carries
    d: float = 1.0
    eta: float = 0.05
    eta2: float = 0.05
    L1: float = 30.0
    a_s: float = 0.5
    eta_bar: float = 0.7
    region: int = 1
    roll: float = 0.01
    speed: float = 25.0
    lift: float = 4400.0
    s_q: float = 120.0
    curvature: float = -0.004


# ------------------------------------------------------------------ the message

def test_a_bias_round_trips_and_its_unit_is_named():
    g = msgs.parse_guidance(msgs.guidance_message(42, _Out(), a_bias=-1.25))
    assert g.a_bias == -1.25 and g.d == 1.0 and g.stamp_ns == 42
    assert msgs.GUIDANCE_OPTIONAL_UNITS == {'a_bias': 'm/s^2'}
    assert not set(msgs.GUIDANCE_OPTIONAL_UNITS) & set(msgs.GUIDANCE_NAMES)


def test_a_bias_is_read_by_name_not_by_index():
    m = msgs.guidance_message(1, _Out(), a_bias=2.0)
    m.name, m.position = list(reversed(m.name)), list(reversed(m.position))
    g = msgs.parse_guidance(m)
    assert (g.a_bias, g.d, g.curvature) == (2.0, 1.0, -0.004)


def test_an_old_publisher_without_a_bias_and_a_nan_a_bias_mean_no_bias():
    old = msgs.guidance_message(1, _Out())
    assert list(old.name) == list(msgs.GUIDANCE_NAMES)   # as before the bias existed
    assert msgs.parse_guidance(old).a_bias is None
    assert msgs.parse_guidance(msgs.guidance_message(1, _Out(), a_bias=math.nan)).a_bias is None


@pytest.mark.parametrize('bad', [math.inf, -math.inf])
def test_an_infinite_a_bias_is_rejected(bad):
    with pytest.raises(msgs.Rejected) as err:
        msgs.parse_guidance(msgs.guidance_message(1, _Out(), a_bias=bad))
    assert err.value.code == 'non_finite' and 'a_bias' in err.value.detail


def test_a_bias_without_its_value_is_rejected_as_wrong_length():
    m = msgs.guidance_message(1, _Out(), a_bias=1.0)
    m.position = list(m.position[:-1])
    with pytest.raises(msgs.Rejected) as err:
        msgs.parse_guidance(m)
    assert err.value.code == 'wrong_length'


def test_the_guidance_node_publishes_nan_without_a_bias_state():
    from kite_mpc.nodes import parameters as params
    from kite_mpc.nodes.guidance_node import accel_bias, make_estimator
    from kite_mpc.plant import KitePlant, PlantParams
    values = params.load_yaml_values(params.default_params_file())
    assert math.isnan(accel_bias(None))                  # estimator off
    values['estimator.enabled'] = True
    plant = KitePlant(PlantParams(tether_length=values['kite.tether_length']),
                      params.kite_params(values))
    for noise in (0.0, BIAS_NOISE):
        values['estimator.bias_noise'] = noise
        stream = make_estimator(values)
        assert math.isnan(accel_bias(stream))           # no estimate yet
        t = 0.0
        for _ in range(50):                             # 1 s of a kite turning at ROLL
            stream.step(t, plant.measure())
            plant.advance(ROLL, 0.02)
            t += 0.02
        bias = accel_bias(stream)
        assert math.isnan(bias) if noise == 0.0 else bias * ROLL > 0.0, (noise, bias)


# --------------------------------------------- the mpc node's own parsing and step call

#: run in a process of its own (an rclpy node in the test process leaves threads behind
#: that make later forks crash, see test_monitor): the mpc node built unconfigured, then
#: configured (the real MpcController, mpc.disturbance on), fed guidance messages through
#: its own subscription callback, each tick's solve through its own method
_NODE_CHECK = """
import math, time
import rclpy
from rclpy.context import Context
from rclpy.parameter import Parameter
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.mpc_node import MpcNode
from test_nodes_bias import _Out
values = params.load_yaml_values(params.default_params_file())
values['mpc.disturbance'] = True
context = Context()
rclpy.init(args=[], context=context)
node = MpcNode(autostart=False, context=context, namespace='/test_bias_handoff',
               parameter_overrides=[Parameter(k, value=v) for k, v in values.items()])
node.trigger_configure()
ctrl = node._controller
assert ctrl.params.disturbance
calls = []
step = ctrl.step
def recording_step(*args, **kwargs):
    calls.append(kwargs.get('accel_bias', 'not passed'))
    return step(*args, **kwargs)
ctrl.step = recording_step
def tick(a_bias):
    stamp = node.get_clock().now().nanoseconds
    node._on_guidance(msgs.guidance_message(stamp, _Out(), a_bias))
    assert node._latest.stamp_ns == stamp, node._health.values()
    node._needs_reset = True                       # the same warm start for each
    roll, law, reason, result = node._solve(node._latest, time.monotonic() + 5.0)
    assert law == 'mpc', (law, reason)
    return roll
rolls = {b: tick(b) for b in (6.0, None, math.nan, -6.0)}
assert calls == [6.0, None, None, -6.0], calls
assert rolls[None] == rolls[math.nan], rolls
# a bias that turns the kite right already needs less right roll, and the other way
assert rolls[6.0] < rolls[None] - 1e-3 and rolls[-6.0] > rolls[None] + 1e-3, rolls
latest = node._latest
stamp = node.get_clock().now().nanoseconds
node._on_guidance(msgs.guidance_message(stamp, _Out(), math.inf))
assert node._latest is latest and node._health.rejected['non_finite'] == 1
node.destroy_node()
rclpy.shutdown(context=context)
print('BIAS HANDOFF OK', rolls)
"""


def test_the_mpc_node_hands_the_parsed_bias_to_the_step_and_the_ocp_uses_it():
    import os
    from pathlib import Path
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(
        [str(Path(__file__).resolve().parent)] + os.environ.get('PYTHONPATH', '').split(
            os.pathsep)))
    run = subprocess.run([sys.executable, '-c', _NODE_CHECK], capture_output=True, text=True,
                         timeout=300, env=env)
    assert run.returncode == 0 and 'BIAS HANDOFF OK' in run.stdout, (run.stdout[-2000:],
                                                                     run.stderr[-3000:])


# ------------------------------------------------------------- over real DDS

class RawGuidance:
    """The guidance messages as they arrive: (stamp [ns], {name: value})."""

    def __init__(self, probe):
        self.lock = threading.Lock()
        self.items = []
        self._sub = probe.node.create_subscription(JointState, 'guidance', self._keep,
                                                   msgs.CONTROL_QOS)

    def _keep(self, msg):
        with self.lock:
            self.items.append((msgs.stamp_to_ns(msg.header.stamp),
                               dict(zip(msg.name, msg.position))))

    def since(self, stamp_ns):
        with self.lock:
            return [v for s, v in self.items if s >= stamp_ns]


@pytest.mark.integration
def test_guidance_node_publishes_the_bias_of_an_unmodelled_turn_and_nan_without(
        ros, tmp_path):
    from kite_mpc import local_model as lm
    from kite_mpc.nodes import parameters as params
    from kite_mpc.plant import KitePlant, PlantParams
    values = params.load_yaml_values(params.default_params_file())
    kite = params.kite_params(values)
    probe = Probe(FEED_NAMESPACE)
    raw = RawGuidance(probe)
    node = RosProcess('guidance', FEED_NAMESPACE, {'estimator.enabled': True,
                                                   'estimator.bias_noise': BIAS_NOISE,
                                                   'diagnostics.period': 0.2},
                      log_dir=tmp_path)
    try:
        pub = probe.node.create_publisher(JointState, 'kite_state', msgs.CONTROL_QOS)
        plant = KitePlant(PlantParams(tether_length=values['kite.tether_length']), kite)
        clock = probe.node.get_clock()
        last = [None]

        def feed(seconds, period=0.02):
            """Publish the kite's state every ``period``; it flies ROLL in stamp time."""
            for _ in range(int(seconds / period)):
                now = clock.now().nanoseconds
                if last[0] is not None:
                    plant.advance(ROLL, (now - last[0]) * 1e-9)
                last[0] = now
                m = plant.measure()
                pub.publish(msgs.kite_state_message(now, m.phi, m.beta, m.phi_dot,
                                                    m.beta_dot))
                time.sleep(period)
        assert probe.wait_for(lambda: pub.get_subscription_count() > 0, 20.0), node.output()
        for _ in range(50):          # until the node's side of the discovery is there too
            feed(0.2)
            if raw.since(0):
                break
        assert raw.since(0), node.output()
        t0 = clock.now().nanoseconds
        feed(3.0)                    # the filter converges on the bias of the turn
        t1 = clock.now().nanoseconds
        feed(1.0)
        got = raw.since(t1)
        assert len(got) > 20, (len(got), node.output())
        assert all('a_bias' in v and math.isfinite(v['a_bias']) for v in raw.since(t0))
        # the turn at ROLL that no roll_cmd explains: the bias is that turn's acceleration
        speed = got[-1]['speed']
        want = lm.accel_from_roll(ROLL, kite.lift_force(speed), kite.mass, kite.psi_max)
        bias = sum(v['a_bias'] for v in got) / len(got)
        assert abs(want) > 1.0 and abs(bias - want) < 0.25 * abs(want), (bias, want)
        # what the mpc node reads of it
        with probe.lock:
            sample = probe.guidance[-1][1]
        assert sample.a_bias is not None and abs(sample.a_bias - want) < 0.25 * abs(want)
        status = probe.wait_for(lambda: probe.last_status('guidance',
                                                          since=time.monotonic() - 0.3), 5.0)
        v = diag_values(status)
        assert abs(float(v['estimator_accel_bias']) - want) < 0.25 * abs(want), v
        assert 0.0 < float(v['estimator_std_accel_bias']) < 0.5 * abs(want), v

        for change in ({'estimator.bias_noise': 0.0}, {'estimator.enabled': False}):
            assert probe.set_parameters('guidance', change) == [(True, '')], change
            t2 = clock.now().nanoseconds
            feed(0.5)
            got = raw.since(t2)
            assert len(got) > 5, (change, len(got), node.output())
            assert all(math.isnan(v['a_bias']) for v in got), (change, got[-1])
            with probe.lock:
                assert probe.guidance[-1][1].a_bias is None, change
        assert node.alive(), node.output()
    finally:
        node.stop()
        probe.close()
