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

"""The mpc node's learning side (kite_mpc/nodes/learning.py): file, reset, diagnostics."""

from types import SimpleNamespace

from std_srvs.srv import Trigger

from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.learning import NodeLearning
from kite_mpc.residual import LearningParams, ResidualLearner
from test_learning import _controller, DT, fly_synthetic, L0


class _Logger:
    def __init__(self):
        self.lines = []

    def __getattr__(self, level):
        return lambda text, **kw: self.lines.append((level, text))


class _Node:
    """What NodeLearning uses of an rclpy node: a service and a logger."""

    def __init__(self):
        self.services, self.logger = {}, _Logger()

    def create_service(self, kind, name, callback):
        self.services[name] = (kind, callback)

    def get_logger(self):
        return self.logger


def test_the_shipped_learning_parameters_build_and_are_off():
    values = params.load_layered(params.default_params_file())
    mpc = params.mpc_params(values)
    assert isinstance(mpc.learning, LearningParams) and not mpc.learning.enabled
    assert mpc.learning.speed and mpc.learning.file == ''    # from scratch (docs/learning.md)


def test_second_flight_starts_learned_and_reset_drops_it(tmp_path):
    profile = str(tmp_path / 'learned.json')
    values = {'learning.file': profile, 'learning.save_period': 0.0}
    node = _Node()
    first = NodeLearning(node, values)
    controller = SimpleNamespace(learner=ResidualLearner(LearningParams(enabled=True), DT, L0))
    first.attach(controller)                     # no file yet: from scratch
    fly_synthetic(controller.learner, 40.0)
    state = first.values(controller)
    assert state['learning'] == 'applies' and state['learning_coverage'] == 1.0
    assert state['learning_covered'] and state['learning_applies']
    assert state['learning_confident']
    assert state['learning_correction_rms'] > 1.0
    first.save(controller)                       # (the node's close)
    node2 = _Node()
    second = NodeLearning(node2, values)
    with _controller(True, mode='auto') as again:    # the MPC the node builds
        second.attach(again)
        assert second.values(again)['learning_covered']   # applies once a sample gives abar
        assert 'learned profile loaded' in node2.logger.lines[-1][1]
        kind, reset = node.services['~/reset_learning']
        assert kind is Trigger
        first.attach(again)
        response = reset(Trigger.Request(), Trigger.Response())
        assert response.success and not again.learner.active
        assert not (tmp_path / 'learned.json').exists()
    off = SimpleNamespace(learner=None)
    first.attach(off)
    assert not reset(Trigger.Request(), Trigger.Response()).success
    assert first.values(off) == {'learning': 'off'}


def test_diagnostics_tell_covered_applies_and_confident_apart():
    """A covered profile in a gust: covered, but neither confident nor applied."""
    from test_learning import LENGTH, V
    node = NodeLearning(_Node(), {'learning.file': '', 'learning.save_period': 0.0})
    controller = SimpleNamespace(learner=ResidualLearner(LearningParams(enabled=True), DT, L0))
    state = node.values(controller)
    assert state['learning'] == 'learning' and not state['learning_covered']
    fly_synthetic(controller.learner, 40.0)
    for k in range(60):       # 3 s of an unexplained 0.2 rad/s turn (a gust)
        controller.learner.observe(1000.0 + k * DT, V * DT * k, 0.0, 0.01 * k, V, 0.0, 0.0,
                                   40.0, LENGTH)
    state = node.values(controller)
    assert state['learning'] == 'covered' and state['learning_covered']
    assert not state['learning_applies'] and not state['learning_confident']


def test_a_reset_during_a_rebuild_resets_both_learners():
    """The reset service resets the running controller's learner and the one being built."""
    running = SimpleNamespace(learner=ResidualLearner(LearningParams(enabled=True), DT, L0))
    node = _Node()
    learning = NodeLearning(node, {'learning.file': '', 'learning.save_period': 0.0},
                            lambda: running)
    built = SimpleNamespace(learner=ResidualLearner(LearningParams(enabled=True), DT, L0))
    learning.attach(built)                       # a rebuild's new controller
    fly_synthetic(running.learner, 40.0)
    fly_synthetic(built.learner, 40.0)
    _, reset = node.services['~/reset_learning']
    assert reset(Trigger.Request(), Trigger.Response()).success
    assert not running.learner.covered and not built.learner.covered
    assert built.learner.take_over(running.learner) is None and not built.learner.covered


def test_learn_from_a_bag_writes_the_profile_the_node_loads(tmp_path):
    """The offline learner on a recorded (synthetic) flight recovers the residual."""
    import math
    import numpy as np
    from kite_mpc import bag
    from kite_mpc.flightlog import learn
    from kite_mpc.nodes.messages import GUIDANCE_NAMES
    from test_learning import true_residual, V
    values = params.load_layered(params.default_params_file())
    kite = params.kite_params(values)
    length = 434.8786256853004              # [m] the shipped eight
    lift = kite.lift_force(V)
    delay = int(round(values['mpc.dead_time'] / DT))
    writer = bag.BagWriter(str(tmp_path / 'flight.mcap'))
    writer.add_topic('/guidance', bag.TOPICS['guidance'])
    writer.add_topic('/roll_cmd', bag.TOPICS['roll_cmd'])
    s, d, eta2, queue = 0.0, 0.5, 0.05, [0.0] * delay
    for k in range(int(60.0 / DT)):
        t_ns = int(k * DT * 1e9) + 1_000_000_000
        g = dict(d=d, eta=0.0, eta2=eta2, L1=L0, a_s=0.0, eta_bar=1.0, region=1, K_GL=0.0,
                 speed=V, lift=lift, s_q=s, curvature=0.0)
        writer.write('/guidance', bag.joint_state_dict(
            t_ns, GUIDANCE_NAMES, [g[n] for n in GUIDANCE_NAMES]), t_ns, t_ns)
        a = 2.0 * V * eta2 + 0.5 * V * V / L0 * d / L0     # firm: |eta2| stays small
        roll = math.asin(max(-1.0, min(1.0, a * kite.mass / lift)))
        writer.write('/roll_cmd', {'data': roll}, t_ns + 1000, t_ns + 1000)
        queue.append(roll)
        acting = kite.lift_force(V) * math.sin(queue.pop(0)) / kite.mass
        for _ in range(5):
            r = float(true_residual(s / length * 200.0))
            d += DT / 5 * V * math.sin(eta2)
            eta2 -= DT / 5 * (acting + r * math.cos(eta2)) / V
            s = (s + DT / 5 * V * math.cos(eta2)) % length
    writer.close()
    out = tmp_path / 'learned.json'
    assert learn.main([str(tmp_path / 'flight.mcap'), '--out', str(out)]) == 0
    learner = ResidualLearner(params.mpc_params(values).learning, DT, L0)
    learner.load(str(out))
    grid = np.linspace(0.0, length, 100, endpoint=False)
    truth = true_residual(grid / length * 200.0)
    error = learner.residual_at(grid, 40.0) - truth
    assert learner.active and np.sqrt(np.mean(error ** 2)) < 0.25 * np.sqrt(np.mean(truth ** 2))
    assert learn.main([str(tmp_path / 'missing.mcap'), '--out', str(out)]) == 2
