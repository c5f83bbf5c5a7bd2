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

"""The MPC's predicted (d, eta2) put on the sphere (kite_mpc.prediction), for mpc_prediction."""

import math

import numpy as np

from kite_mpc.path import make_path, PathParams, to_cartesian
from kite_mpc.prediction import predicted_positions

R = 200.0
CIRCLE = make_path(PathParams(shape='great_circle'), R)
EIGHT = make_path(PathParams(), R)


def _geodesic(phi0, beta0, phi1, beta1):
    a, b = to_cartesian(phi0, beta0), to_cartesian(phi1, beta1)
    return R * np.arccos(np.clip(np.sum(a * b, axis=-1), -1.0, 1.0))


def test_parallel_flight_stays_at_its_offset_and_advances_v_h_per_step():
    n, v, h, d = 20, 25.0, 0.1, 7.0
    predicted = np.column_stack([np.full(n + 1, d), np.zeros(n + 1)])
    phi, beta = predicted_positions(CIRCLE, 10.0, predicted, v, h)
    assert phi.shape == beta.shape == (n + 1,)
    # every point is d from the path (left of it: d > 0) at the arc length s_q + v h k
    for k in (0, n // 2, n):
        p, b, _ = CIRCLE.offset_point(10.0 + v * h * k, d)
        assert _geodesic(phi[k], beta[k], p, b) < 0.05 * v * h + 1e-6
    steps = _geodesic(phi[:-1], beta[:-1], phi[1:], beta[1:])
    np.testing.assert_allclose(steps, v * h * math.cos(d / R), rtol=1e-3)


def test_the_first_point_is_where_the_state_is():
    s_q, d = 0.3 * EIGHT.length, -4.0
    predicted = np.array([[d, 0.2], [d + 1.0, 0.1], [d + 1.5, 0.0]])
    phi, beta = predicted_positions(EIGHT, s_q, predicted, 25.0, 0.1, curvature=0.01)
    p, b, _ = EIGHT.offset_point(s_q, d)
    assert _geodesic(phi[0], beta[0], p, b) < 1e-4   # [m] (arccos near 1)


def test_a_heading_error_slows_the_progress_along_the_path():
    n, v, h = 10, 25.0, 0.1
    straight = np.zeros((n + 1, 2))
    crossing = np.column_stack([np.zeros(n + 1), np.full(n + 1, 0.5)])
    a = predicted_positions(CIRCLE, 0.0, straight, v, h)
    b = predicted_positions(CIRCLE, 0.0, crossing, v, h)
    ratio = _geodesic(b[0][0], b[1][0], b[0][-1], b[1][-1]) / _geodesic(
        a[0][0], a[1][0], a[0][-1], a[1][-1])
    assert abs(ratio - math.cos(0.5)) < 1e-3


def test_no_finite_prediction_gives_an_empty_path():
    bad = np.full((5, 2), np.nan)
    for args in ((bad, 25.0, 0.1), (np.zeros((5, 2)), math.nan, 0.1),
                 (np.zeros((5, 3)), 25.0, 0.1)):
        phi, beta = predicted_positions(EIGHT, 0.0, *args)
        assert phi.size == 0 and beta.size == 0


def test_each_interval_advances_at_its_own_speed():
    # mpc.speed_model wind_window: the OCP flew interval k at speeds[k]; so does the picture
    n, h = 20, 0.1
    speeds = np.linspace(20.0, 30.0, n)
    predicted = np.zeros((n + 1, 2))
    phi, beta = predicted_positions(CIRCLE, 10.0, predicted, speeds, h)
    steps = _geodesic(phi[:-1], beta[:-1], phi[1:], beta[1:])
    # trapezoidal in the node speeds (the last interval's speed at the end)
    nodes = np.append(speeds, speeds[-1])
    np.testing.assert_allclose(steps, 0.5 * (nodes[:-1] + nodes[1:]) * h, rtol=1e-3)
    held = predicted_positions(CIRCLE, 10.0, predicted, 25.0, h)
    same = predicted_positions(CIRCLE, 10.0, predicted, np.full(n, 25.0), h)
    np.testing.assert_allclose(np.array(same), np.array(held), atol=1e-12)
