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

"""The learned speed acts only where it predicts better than the held one (issue 38 item 5)."""

import numpy as np

from kite_mpc.prediction_model import learned_speeds
from kite_mpc.residual import LearningParams, ResidualLearner

DT, V, LENGTH, L0 = 0.05, 20.0, 200.0, 20.0
ABAR = 40.0
N, H = 20, 0.1                                  # the horizon: 20 intervals of 0.1 s


class _Path:
    length = LENGTH


def fly(learner, seconds, speed_of, t0=0.0, s=0.0):
    """Feed ``learner`` a kite on the path at the speed ``speed_of(s)`` [m/s]; return s."""
    for k in range(int(seconds / DT)):
        v = float(speed_of(s))
        learner.observe(t0 + k * DT, s, 0.0, 0.0, v, 0.0, 0.0, ABAR, LENGTH)
        s = (s + DT * v) % LENGTH
    return s


def on_place(s):
    """Return a speed [m/s] that follows the place (what the profile can predict)."""
    return V * (1.0 + 0.25 * np.sin(2.0 * np.pi * s / LENGTH))


def test_the_learned_speed_acts_only_where_it_predicts_better():
    learner = ResidualLearner(LearningParams(enabled=True), DT, L0)
    learner.horizon = N * H
    s = fly(learner, 60.0, on_place)
    assert learner.covered
    state = learner.summary()
    # the speed follows the place: the learned one predicts it better, and is used
    assert state['speed_error_ratio'] < 0.8 and state['speed_weight'] > 0.7
    ahead = learned_speeds(learner, _Path, s, V, N, H)
    assert np.ptp(ahead) > 0.1 * V
    # the kite's speed no longer follows the place (another wind): the profile, which
    # keeps its memory, predicts worse than the held speed, and the held speed is used
    s = fly(learner, 60.0, lambda s: V, t0=60.0, s=s)
    state = learner.summary()
    assert state['speed_error_ratio'] > 1.0 and state['speed_acts'] == 0.0
    assert np.ptp(learner.speed_at(np.linspace(0.0, LENGTH, 40))) > 0.1 * V   # still there
    np.testing.assert_array_equal(learned_speeds(learner, _Path, s, V, N, H), np.full(N, V))


def test_the_speed_check_is_saved_with_the_profile(tmp_path):
    params = LearningParams(enabled=True)
    learner = ResidualLearner(params, DT, L0)
    s = fly(learner, 40.0, on_place)
    learner.save(tmp_path / 'profile.json')
    again = ResidualLearner(params, DT, L0)
    again.load(tmp_path / 'profile.json')
    np.testing.assert_array_equal(again.speed_weights(), learner.speed_weights())
    np.testing.assert_allclose(learned_speeds(again, _Path, s, V, N, H),
                               learned_speeds(learner, _Path, s, V, N, H))
