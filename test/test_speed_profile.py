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

"""The wind-window speed along the MPC's horizon (kite_mpc.speed_profile) against the plant."""

from dataclasses import replace

import numpy as np
import pytest

from kite_mpc import speed_profile
from kite_mpc.guidance import GuidanceLaw
from kite_mpc.nodes import parameters as params
from kite_mpc.path import make_path
from kite_mpc.plant import KitePlant, simulate_guidance

SHIPPED = params.load_yaml_values(params.default_params_file())
DT = 0.05          # [s] the recording's period
INTERVALS, STEP = 20, 0.1      # [s] the shipped horizon's intervals


@pytest.fixture(scope='module')
def flight():
    """Fly the realistic kite without gusts or noise on the shipped eight under K_GL."""
    kite = params.kite_params(SHIPPED)
    radius = SHIPPED['kite.tether_length']
    path = make_path(params.path_params(SHIPPED), radius)
    law = GuidanceLaw(path, kite, params.guidance_params(SHIPPED), radius)
    plant = KitePlant(replace(params.plant_params(SHIPPED), fidelity='realistic',
                              gust_intensity=0.0, position_noise=0.0, velocity_noise=0.0),
                      kite)
    rec = simulate_guidance(plant, law, 40.0, DT, monitor=law, record_from=15.0)
    return path, plant.params, rec


def test_the_predicted_speeds_are_the_speeds_the_kite_then_flies(flight):
    path, plant, rec = flight
    assert np.max(np.abs(rec['d'])) < 2.0          # on the path: Q is where the kite is
    t, v = rec['time'], rec['speed']
    assert v.max() / v.min() > 1.3                 # the eight's speed changes a lot
    mid = (np.arange(INTERVALS) + 0.5) * STEP
    profile_error, held_error = [], []
    for i in range(0, len(t) - int(2.0 / DT) - 1, 7):
        pred = speed_profile.interval_speeds(path, float(rec['s_q'][i]), float(v[i]),
                                             INTERVALS, STEP, plant.reel_out_factor)
        true = np.interp(t[i] + mid, t, v)
        profile_error.append(np.max(np.abs(pred - true) / true))
        held_error.append(np.max(np.abs(v[i] - true) / true))
    # within a few per cent over the 2 s horizon, where holding the speed is off by much more
    assert np.percentile(profile_error, 90) < 0.05, np.percentile(profile_error, 90)
    assert np.mean(profile_error) < 0.25 * np.mean(held_error), (np.mean(profile_error),
                                                                 np.mean(held_error))


def test_the_plant_and_the_profile_use_the_one_wind_window_factor():
    kite = params.kite_params(SHIPPED)
    plant = KitePlant(replace(params.plant_params(SHIPPED), fidelity='realistic'), kite)
    p = plant.params
    phi, beta = np.array([0.0, 0.3, -0.5]), np.array([0.3, 0.5, 0.2])
    window = speed_profile.wind_window(phi, beta, p.reel_out_factor)
    expected = p.glide_ratio * p.wind_speed * window
    np.testing.assert_allclose(plant.speed_at(phi, beta), np.maximum(p.min_speed, expected))
