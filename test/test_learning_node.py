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
from test_learning import DT, fly_synthetic, L0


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


def test_second_flight_starts_learned_and_reset_drops_it(tmp_path):
    profile = str(tmp_path / 'learned.json')
    values = {'learning.file': profile, 'learning.save_period': 0.0}
    node = _Node()
    first = NodeLearning(node, values)
    controller = SimpleNamespace(learner=ResidualLearner(LearningParams(enabled=True), DT, L0))
    first.attach(controller)                     # no file yet: from scratch
    fly_synthetic(controller.learner, 40.0)
    state = first.values(controller)
    assert state['learning'] == 'active' and state['learning_coverage'] == 1.0
    assert state['learning_correction_rms'] > 1.0
    first.save(controller)                       # (the node's close)
    second = NodeLearning(_Node(), values)
    again = SimpleNamespace(learner=ResidualLearner(LearningParams(enabled=True), DT, L0))
    second.attach(again)
    assert second.values(again)['learning'] == 'active'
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
