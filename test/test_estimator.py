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
The state estimator (EKF on the sphere) against the simulated kite's true state.

Consistency, not just "runs": on the realistic plant (gusts, wind-window speed, roll lag,
noise) flown by K_GL on the estimate, the errors are much smaller than the measurement
noise and lie within the filter's own standard deviations as often as a Gaussian would.
"""

from dataclasses import replace
import math

from kite_mpc.estimator import EstimatorParams, KiteEstimator
from kite_mpc.guidance import GuidanceLaw, GuidanceParams
from kite_mpc.local_model import KiteParams
from kite_mpc.path import make_path, PathParams
from kite_mpc.plant import KitePlant, PlantParams
import numpy as np
import pytest

KITE = KiteParams()
R = 200.0
PATH = make_path(PathParams(), R)
DELTA = 0.05


def fly(fidelity, seed, duration=30.0, params=EstimatorParams(enabled=True), lookahead=15.0):
    """Fly K_GL on the estimate; return (true states, estimates, stds) per tick (N, 5)."""
    plant = KitePlant(PlantParams(tether_length=R, fidelity=fidelity, seed=seed), KITE)
    phi, beta, chi = PATH.offset_point(np.array(0.0), np.array(5.0))
    plant.reset(phi=float(phi), beta=float(beta), heading=float(chi))
    law = GuidanceLaw(PATH, KITE, GuidanceParams(lookahead=lookahead), R)
    est = KiteEstimator(params, KITE, R)
    true, estimate, std = [], [], []
    for _ in range(int(duration / DELTA)):
        e = est.update(plant.measure())
        t = plant.true_state()
        true.append([t.phi, t.beta, t.heading, t.speed, t.roll])
        estimate.append([e.phi, e.beta, e.heading, e.speed, e.roll])
        std.append(est.std())
        roll = law.compute(e.phi, e.beta, e.phi_dot, e.beta_dot).roll
        plant.advance(roll, DELTA)
        est.predict(roll, DELTA)
    return np.array(true), np.array(estimate), np.array(std)


def errors(true, estimate):
    """Return the errors per tick: position [m] east/north, heading [rad], speed, roll."""
    e = estimate - true
    e[:, 0] = (e[:, 0] + math.pi) % (2 * math.pi) - math.pi
    e[:, 2] = (e[:, 2] + math.pi) % (2 * math.pi) - math.pi
    return e


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_estimate_is_consistent_with_its_covariance_on_the_realistic_kite(seed):
    true, est, std = fly('realistic', seed)
    e = errors(true, est)[40:]            # after 2 s of convergence
    s = std[40:]
    z = e / s                              # normalised errors
    for i in range(5):
        assert np.mean(np.abs(z[:, i]) <= 3.0) >= 0.95, i
    for i in range(4):       # the roll (never measured) is estimated conservatively
        assert 0.2 < math.sqrt(np.mean(z[:, i] ** 2)) < 2.0, i
    # 2-D position to half the 0.3 m noise per axis (0.42 m in 2-D), heading and speed well
    # inside their noise
    pos = np.hypot(e[:, 0] * R * np.cos(true[40:, 1]), e[:, 1] * R)
    assert math.sqrt(np.mean(pos ** 2)) < 0.15
    assert math.sqrt(np.mean(e[:, 2] ** 2)) < 0.3 / 25.0
    assert math.sqrt(np.mean(e[:, 3] ** 2)) < 0.3
    # the actual roll (not measured) is recovered from the turn rate through the lag model
    assert math.sqrt(np.mean(e[:, 4] ** 2)) < math.radians(2.0)


def test_estimate_of_the_noiseless_paper_kite_follows_the_truth():
    true, est, _ = fly('paper', 0, duration=10.0,
                       params=EstimatorParams(enabled=True, roll_time_constant=0.0))
    e = errors(true, est)
    assert np.max(np.abs(e[:, 0] * R)) < 0.05 and np.max(np.abs(e[:, 1] * R)) < 0.05
    assert np.max(np.abs(e[:, 3])) < 0.05


def test_estimate_starts_from_the_first_measurement_and_reset_forgets():
    est = KiteEstimator(EstimatorParams(enabled=True), KITE, R)
    plant = KitePlant(PlantParams(tether_length=R), KITE)
    m = plant.measure()
    assert est.estimate(m) is m and np.all(np.isnan(est.std()))
    e = est.update(m)
    assert e.phi == m.phi and e.beta == m.beta
    assert e.speed == pytest.approx(m.speed)
    est.reset()
    assert est.x is None


def test_non_finite_measurement_keeps_the_prediction():
    est = KiteEstimator(EstimatorParams(enabled=True), KITE, R)
    plant = KitePlant(PlantParams(tether_length=R), KITE)
    est.update(plant.measure())
    est.predict(0.1, DELTA)
    before = est.x.copy()
    bad = replace(plant.measure(), phi=math.nan)
    est.update(bad)
    np.testing.assert_array_equal(est.x, before)


def test_parameters_are_checked():
    with pytest.raises(ValueError):
        EstimatorParams(position_noise=0.0)
    with pytest.raises(ValueError):
        EstimatorParams(speed_noise=-1.0)
    with pytest.raises(ValueError):
        EstimatorParams(substeps=0)


def test_evaluation_gives_every_controller_the_estimate():
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    setup = sc.load_setup()
    scenario = replace(sc.scenarios_by_name(['eight_realistic'])[0], duration=8.0)
    seen = {}
    for on in (False, True):
        tr = sc.simulate(sc.override(setup, estimator=on), scenario, ctl.GuidanceController(), 1)
        seen[on] = math.sqrt(np.nanmean((tr.d - tr.d_true) ** 2))
    assert seen[False] > 0.25                     # the raw 0.3 m noise
    assert seen[True] < 0.5 * seen[False]
