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
Delay compensation in the guidance node (guidance.command_delay).

A guidance node fed by the test: with a delay set, every guidance message's K_GL is the
law at the state predicted that far ahead with the newest roll_cmd held (kite_mpc.delay),
the K_GL that flies alone, while its state (d, eta2, ...), from which the MPC predicts its
own x0, stays the law at the state itself (one owner per delay, docs/design.md); with 0
K_GL too is the law at the state, and the parameter changes at run time.
"""

import time

from ros_processes import diag_values, Probe, RosProcess

NAMESPACE = '/it_delay'
DELAY = 0.04        # [s]
COMMAND = 0.05      # [rad]


def _shipped():
    from kite_mpc.nodes import parameters as params
    return params.load_yaml_values(params.default_params_file())


def test_guidance_answers_the_state_predicted_over_the_command_delay(ros, tmp_path):
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from kite_mpc.delay import predict_measurement
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import messages as msgs
    from kite_mpc.nodes import parameters as params
    from kite_mpc.path import make_path
    from kite_mpc.plant import KitePlant, PlantParams
    values = _shipped()
    radius = values['kite.tether_length']
    kite = params.kite_params(values)
    path = make_path(params.path_params(values), radius)
    probe = Probe(NAMESPACE)
    node = RosProcess('guidance', NAMESPACE,
                      {'guidance.command_delay': DELAY, 'diagnostics.period': 0.2},
                      log_dir=tmp_path)
    try:
        state_pub = probe.node.create_publisher(JointState, 'kite_state', msgs.CONTROL_QOS)
        roll_pub = probe.node.create_publisher(Float64, 'roll_cmd', msgs.CONTROL_QOS)
        assert probe.wait_for(lambda: state_pub.get_subscription_count() > 0
                              and roll_pub.get_subscription_count() > 0, 20.0), node.output()
        plant = KitePlant(PlantParams(tether_length=radius), kite)
        clock = probe.node.get_clock()
        sent = {}
        # 4 m beside the path, 0.3 rad off its tangent, again at each feed: K_GL unsaturated
        from kite_mpc.evaluation.scenarios import initial_state
        start = initial_state(path, 0.1 * path.length, 4.0, 0.3)

        def feed(seconds, period=0.02):
            plant.reset(*start)
            for _ in range(int(seconds / period)):
                roll_pub.publish(Float64(data=COMMAND))
                m = plant.measure()
                stamp = clock.now().nanoseconds
                sent[stamp] = m
                state_pub.publish(msgs.kite_state_message(stamp, m.phi, m.beta, m.phi_dot,
                                                          m.beta_dot))
                plant.advance(COMMAND, period)
                time.sleep(period)

        def compare(t0):
            """
            Return the errors of the node's messages since t0.

            (n, max |K_GL - law ahead|, max |K_GL - law at the state|, max |state - law
            at the state|).
            """
            # both laws follow every state sent, in order, as the node's does
            ahead_law = GuidanceLaw(path, kite, params.guidance_params(values), radius)
            raw_law = GuidanceLaw(path, kite, params.guidance_params(values), radius)
            want = {}
            for stamp, m in sorted(sent.items()):
                a = predict_measurement(m, COMMAND, DELAY, kite, radius)
                want[stamp] = (ahead_law.compute(a.phi, a.beta, a.phi_dot, a.beta_dot),
                               raw_law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot))
            err_ahead = err_raw = err_state = 0.0
            n = 0
            for _, g in probe.guidance_since(t0):
                if g.stamp_ns not in want:
                    continue
                ahead, raw = want[g.stamp_ns]
                err_ahead = max(err_ahead, abs(g.K_GL - float(ahead.roll)))
                err_raw = max(err_raw, abs(g.K_GL - float(raw.roll)))
                err_state = max(err_state, abs(g.d - float(raw.d)),
                                abs(g.eta2 - float(raw.eta2)), abs(g.a_s - float(raw.a_s)))
                n += 1
            return n, err_ahead, err_raw, err_state

        def heard():                 # the node has roll_cmd before its states count
            status = probe.last_status('guidance')
            return status is not None and int(diag_values(status).get(
                'roll_cmd_accepted', 0)) > 0
        for _ in range(50):
            feed(0.2)
            if heard():
                break
        assert heard(), node.output()
        feed(0.2)
        t0 = time.monotonic()
        feed(1.0)
        n, err_ahead, err_raw, err_state = compare(t0)
        assert n >= 20, node.output()
        # eta2 turns by a / v * 40 ms ~ 0.02 rad, d moves by v sin(eta2) * 40 ms: K_GL moves
        assert err_ahead < 1e-6 and err_raw > 1e-3, (err_ahead, err_raw)
        assert err_state < 1e-6, err_state      # the MPC's input: not predicted here
        assert probe.set_parameters('guidance', {'guidance.command_delay': 0.0}) == \
            [(True, '')]
        time.sleep(0.2)
        t0 = time.monotonic()
        feed(0.6)
        n, err_ahead, err_raw, err_state = compare(t0)
        assert n >= 10 and err_raw < 1e-6 and err_ahead > 1e-3, (n, err_ahead, err_raw)
        assert err_state < 1e-6, err_state
        assert probe.set_parameters('guidance', {'guidance.command_delay': 2.0})[0][0] is False
        assert node.alive(), node.output()
    finally:
        node.stop()
        probe.close()
