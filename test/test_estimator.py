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


# ----------------------------------------------------- the stream the guidance node runs

def test_command_history_splits_the_interval_where_commands_took_effect():
    from kite_mpc.estimator import CommandHistory
    h = CommandHistory()
    assert h.segments(0.0, 0.02) == [(0.0, 0.02)]          # 0 before the first command
    h.add(0.01, 0.1)
    h.add(0.03, -0.2)
    seg = h.segments(0.0, 0.04)
    assert [r for r, _ in seg] == [0.0, 0.1, -0.2]
    assert [d for _, d in seg] == pytest.approx([0.01, 0.02, 0.01])
    assert h.segments(0.03, 0.05) == [(-0.2, pytest.approx(0.02))]
    assert h.held(0.02) == 0.1 and h.held(1.0) == -0.2
    h.add(10.0, 0.05)                                      # old ones go, the one before stays
    assert h.held(9.0) == -0.2 and h.segments(9.0, 10.5)[-1] == (0.05, pytest.approx(0.5))


def fly_stream(seed, duration=30.0, rate=50.0, period=0.05, lag=0.01):
    """
    Fly K_GL on the stream's estimate as the nodes run it.

    States at ``rate`` [Hz], a roll command every ``period`` [s] taking effect ``lag`` [s]
    after the state it answers; return (true, estimate, std) per state (N, 5).
    """
    from kite_mpc.estimator import EstimatorStream
    plant = KitePlant(PlantParams(tether_length=R, fidelity='realistic', seed=seed), KITE)
    phi, beta, chi = PATH.offset_point(np.array(0.0), np.array(5.0))
    plant.reset(phi=float(phi), beta=float(beta), heading=float(chi))
    law = GuidanceLaw(PATH, KITE, GuidanceParams(lookahead=15.0), R)
    stream = EstimatorStream(EstimatorParams(enabled=True), KITE, R, reset_gap=0.5)
    h, t, roll, next_cmd = 1.0 / rate, 0.0, 0.0, 0.0
    true, estimate, std = [], [], []
    pending = None
    for _ in range(int(duration * rate)):
        e, _ = stream.step(t, plant.measure())
        s = plant.true_state()
        true.append([s.phi, s.beta, s.heading, s.speed, s.roll])
        estimate.append([e.phi, e.beta, e.heading, e.speed, e.roll])
        std.append(stream.filter.std())
        if t >= next_cmd - 1e-9:
            pending = (t + lag, law.compute(e.phi, e.beta, e.phi_dot, e.beta_dot).roll)
            next_cmd += period
        if pending is not None and pending[0] < t + h:   # the command lands inside the step
            plant.advance(roll, pending[0] - t)
            roll = pending[1]
            stream.command(pending[0], roll)
            plant.advance(roll, t + h - pending[0])
            pending = None
        else:
            plant.advance(roll, h)
        t += h
    return np.array(true), np.array(estimate), np.array(std)


def test_stream_of_states_and_commands_is_consistent_on_the_realistic_kite():
    true, est, std = fly_stream(seed=4)
    e = errors(true, est)[100:]
    z = e / std[100:]
    for i in range(4):
        assert np.mean(np.abs(z[:, i]) <= 3.0) >= 0.95, i
        assert 0.2 < math.sqrt(np.mean(z[:, i] ** 2)) < 2.0, i
    pos = np.hypot(e[:, 0] * R * np.cos(true[100:, 1]), e[:, 1] * R)
    assert math.sqrt(np.mean(pos ** 2)) < 0.15       # the raw 2-D noise is 0.42 m


def test_stream_restarts_after_a_gap_and_a_jump_and_skips_older_states():
    from kite_mpc.estimator import EstimatorStream
    plant = KitePlant(PlantParams(tether_length=R), KITE)
    stream = EstimatorStream(EstimatorParams(enabled=True), KITE, R, reset_gap=0.5)
    m = plant.measure()
    assert stream.step(0.0, m)[1] == stream.START
    plant.advance(0.0, 0.02)
    e, event = stream.step(0.02, plant.measure())
    assert event is None and math.isfinite(stream.filter.nis)
    assert stream.step(0.01, plant.measure()) == (None, stream.OUT_OF_ORDER)
    plant.advance(0.0, 1.0)
    m = plant.measure()
    e, event = stream.step(1.02, m)                   # 1 s without a state
    assert event == stream.GAP and e.phi == m.phi and e.beta == m.beta
    jumped = replace(m, phi=m.phi + 0.5)              # 100 m away: not this kite any more
    e, event = stream.step(1.04, jumped)
    assert event == stream.DIVERGED and e.phi == jumped.phi
    assert stream.counts == {'start': 1, 'update': 4, 'out_of_order': 1, 'reset_gap': 1,
                             'reset_diverged': 1}


def test_stream_carries_its_estimate_over_a_parameter_change_on_the_same_tether():
    from kite_mpc.estimator import EstimatorStream
    plant = KitePlant(PlantParams(tether_length=R), KITE)
    old = EstimatorStream(EstimatorParams(enabled=True), KITE, R, reset_gap=0.5)
    old.step(0.0, plant.measure())
    old.command(0.01, 0.1)
    new = EstimatorStream(EstimatorParams(enabled=True, position_noise=1.0), KITE, R, 0.5)
    new.carry_over(old)
    np.testing.assert_array_equal(new.filter.x, old.filter.x)
    assert new.last_time == 0.0 and new.commands.held(0.02) == 0.1
    other = EstimatorStream(EstimatorParams(enabled=True), KITE, 2 * R, 0.5)
    other.carry_over(old)                              # another sphere: start again
    assert other.filter.x is None and other.last_time is None
