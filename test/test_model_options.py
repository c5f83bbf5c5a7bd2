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
The prediction model's options (issue 23 item 2): dead time, rate limit, gravity, bias.

Each against a direct computation: the dead-time propagation against the closed-form
response of the local model to the commands sent, the rate limit on the exact rollout's
commands, gravity's lateral acceleration against the projection of the gravity vector,
the EKF's bias state against a side force injected into the simulated kite, and one
short closed loop per option.
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc import local_model as lm
from kite_mpc.estimator import EstimatorParams, KiteEstimator, lateral_disturbance
from kite_mpc.guidance import GuidanceLaw, GuidanceParams
from kite_mpc.local_model import KiteParams
from kite_mpc.mpc import MpcController, MpcParams
from kite_mpc.path import local_basis, make_path, PathParams
from kite_mpc.plant import KitePlant, PlantParams
from kite_mpc.prediction_model import gravity_profile, STANDARD_GRAVITY

KITE = KiteParams()
L0 = 20.0
DELTA = 0.05
#: a small OCP, not compiled (fast to build), without the shipped dead time and rate limit
SMALL = replace(MpcParams(), intervals=10, horizon=1.0, jit=False, generated_solver=False,
                native_handoff=False, dead_time=0.0, rate_limit=False)


def straight_response(d0, eta2_0, accel, v, t):
    """Return (d, eta2) of d' = v sin(eta2), eta2' = -accel / v after t (closed form)."""
    eta2 = eta2_0 - accel * t / v
    if abs(accel) < 1e-12:
        return d0 + v * t * math.sin(eta2_0), eta2
    return d0 + v * v / accel * (math.cos(eta2) - math.cos(eta2_0)), eta2


def test_dead_time_propagation_equals_the_response_to_the_commands_sent():
    """x0 of the OCP is the measured state flown through the dead time by the buffer."""
    dead = 0.08                                   # two commands in flight over 0.08 s
    prm = replace(SMALL, dead_time=dead, cost='lyapunov')
    v = 25.0
    lift = KITE.lift_force(v)
    with MpcController(prm, KITE, L0, DELTA) as ctrl:
        first = ctrl.step(2.0, 0.05, v, lift, 1.0)   # nothing sent yet: x0 as measured
        assert first.predicted[0, 0] == pytest.approx(2.0)
        second = ctrl.step(2.5, 0.02, v, lift, 1.0)
        sent = (first.roll, second.roll)
        third = ctrl.step(3.0, -0.01, v, lift, 1.0)
    # each acts dead = 0.08 s after it was sent (steps at k delta): over (t, t + 0.08] the
    # 1st command (sent at t - 2 delta) for dead - delta, then the 2nd for delta
    accel = [lm.accel_from_roll(r, lift, KITE.mass, KITE.psi_max) for r in sent]
    d, eta2 = straight_response(3.0, -0.01, accel[0], v, dead - DELTA)
    d, eta2 = straight_response(d, eta2, accel[1], v, DELTA)
    assert third.predicted[0, 0] == pytest.approx(d, abs=1e-6)
    assert third.predicted[0, 1] == pytest.approx(eta2, abs=1e-7)
    assert abs(third.predicted[0, 0] - 3.0) > 0.05    # the propagation did move it


def test_dead_time_propagation_matches_the_kinematic_plant():
    """The buffer's response is the simulated kite's: the plant flown by the same command."""
    tether = 600.0
    path = make_path(PathParams(shape='great_circle', center_azimuth=0.0,
                                center_elevation=math.radians(30.0)), tether)
    plant = KitePlant(PlantParams(tether_length=tether, speed=25.0), KITE)
    phi, beta, chi = path.offset_point(np.array(-300.0 % path.length), np.array(4.0))
    plant.reset(phi=float(phi), beta=float(beta), heading=float(chi) + 0.05)
    law = GuidanceLaw(path, KITE, GuidanceParams(lookahead=L0), tether)
    m = plant.measure()
    g0 = law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot)
    prm = replace(SMALL, dead_time=0.05, cost='lyapunov')
    with MpcController(prm, KITE, L0, DELTA) as ctrl:
        roll = 0.1
        ctrl._sent = roll                        # one command in flight: sent a tick ago
        ctrl._history.add(0.0, roll)
        ctrl._step_index = 1
        out = ctrl.step(g0.d, g0.eta2, g0.speed, g0.lift, 1.0, curvature=g0.curvature,
                        guidance_accel=g0.a_s)
    plant.advance(roll, 0.05)
    m = plant.measure()
    g1 = law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot)
    assert out.predicted[0, 0] == pytest.approx(g1.d, abs=0.02)
    assert out.predicted[0, 1] == pytest.approx(g1.eta2, abs=2e-3)


def test_rate_limit_holds_in_the_exact_rollout_and_the_commands_sent():
    """No command of the rollout steps faster than kite.roll_rate_max; nor what goes out."""
    kite = replace(KITE, roll_rate_max=0.5)
    prm = replace(SMALL, rate_limit=True, cost='strict_lyapunov')
    v = 25.0
    lift = kite.lift_force(v)
    with MpcController(prm, kite, L0, DELTA) as ctrl:
        ocp, model = ctrl.ocp, ctrl.model
        abar = lm.accel_bound(lift, kite.mass, kite.psi_max)
        par = ocp.parameters(v, L0, lift, kite.mass, kite.psi_max)
        rng = np.random.default_rng(3)
        for _ in range(20):
            controls = rng.uniform(-2.0, 2.0, ocp.intervals) * abar
            x0 = np.array([rng.uniform(-10, 10), rng.uniform(-1, 1), rng.uniform(-1, 1) * abar])
            ev = ocp.evaluate(x0, controls, par)
            steps = np.abs(np.diff(ev.states[:, -1]))
            assert steps[0] <= abar * model.max_step_ratio(ocp.step, first=True) + 1e-9
            assert np.all(steps <= abar * model.max_step_ratio(ocp.step) + 1e-9)
            assert np.max(steps) > 0.99 * abar * model.max_step_ratio(ocp.step)   # it binds
        out = [ctrl.step(d, 0.0, v, lift, 1.0) for d in (0.0, 15.0, 15.0, -15.0, -15.0)]
    # what the MPC sends turns at most at the rate limit (the slope bound is conservative)
    steps = [abs(b.roll - a.roll) for a, b in zip(out, out[1:]) if b.law == 'mpc']
    assert len(steps) >= 3
    assert max(steps) <= kite.roll_rate_max * DELTA * (1 + 1e-6)
    assert max(steps) > 0.5 * kite.roll_rate_max * DELTA


def test_gravity_lateral_acceleration_is_the_projection_of_the_gravity_vector():
    """Gravity across the velocity g cos(beta) sin(chi) (> 0: right) is g . (its right)."""
    path = make_path(PathParams(), 200.0)
    s = np.linspace(0.0, path.length, 37)[:-1]
    speeds = np.full(s.size, 1e-9)               # no flight along the horizon: at s itself
    for si in s:
        g_sin, g_cos = gravity_profile(path, si, speeds[:1], 1.0, STANDARD_GRAVITY)
        phi, beta = (float(x) for x in path.point(si))
        chi = float(path.heading(si))
        east, north, _ = local_basis(phi, beta)
        right = math.cos(chi) * east - math.sin(chi) * north   # chi grows clockwise: right
        direct = float(np.dot([0.0, 0.0, -STANDARD_GRAVITY], right))
        for eta2 in (0.0, 0.3, -0.7):             # the kite's heading is chi_path - eta2
            kite_chi = chi - eta2
            right = math.cos(kite_chi) * east - math.sin(kite_chi) * north
            direct = float(np.dot([0.0, 0.0, -STANDARD_GRAVITY], right))
            model = float(g_sin[0] * math.cos(eta2) - g_cos[0] * math.sin(eta2))
            assert model == pytest.approx(direct, abs=1e-9)
            assert lateral_disturbance(beta, kite_chi, 0.0, STANDARD_GRAVITY) == \
                pytest.approx(direct, abs=1e-9)
    # size: flying east at 26 deg elevation, gravity pulls right at g cos(26 deg)
    assert lateral_disturbance(math.radians(26), math.pi / 2, 0.0, STANDARD_GRAVITY) == \
        pytest.approx(STANDARD_GRAVITY * math.cos(math.radians(26)))


def test_gravity_turns_the_models_kite_right_when_flying_east():
    """a_dist > 0 (rightwards) makes eta2 fall, as a positive roll does (eq. 12)."""
    prm = replace(SMALL, gravity=STANDARD_GRAVITY, dead_time=0.1, cost='lyapunov')
    with MpcController(prm, KITE, L0, DELTA) as ctrl:
        ocp = ctrl.ocp
        v = 25.0
        lift = KITE.lift_force(v)
        gs = np.full(ocp.intervals, 8.0)          # g cos(beta) sin(chi_path): flying east
        par = ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max,
                             gravity=(gs, np.zeros(ocp.intervals)))
        x = np.asarray(ocp.dead_time_fn(np.array([0.0, 0.0]), 0.0, 0.1, par)).ravel()
    assert x[1] == pytest.approx(-8.0 * 0.1 / v, rel=1e-3)   # eta2' = -a_dist / v
    assert x[0] < 0.0                                         # drifting right


class SideForcePlant(KitePlant):
    """The paper plant with a constant lateral acceleration ``side`` [m/s^2] (> 0: right)."""

    side = 0.0

    def _derivative(self, x, command, gust):
        dx = super()._derivative(x, command, gust)
        dx[..., 2] += self.side / self.params.speed
        return dx


def fly_side_force(side, controller=None, duration=25.0, bias_noise=0.5):
    """Fly K_GL (or ``controller`` with the EKF's bias) on the side-forced kite; return d, b."""
    tether = 600.0
    path = make_path(PathParams(shape='great_circle', center_azimuth=0.0,
                                center_elevation=math.radians(30.0)), tether)
    plant = SideForcePlant(PlantParams(tether_length=tether, speed=25.0), KITE)
    plant.side = side
    phi, beta, chi = path.offset_point(np.array(-300.0 % path.length), np.array(3.0))
    plant.reset(phi=float(phi), beta=float(beta), heading=float(chi))
    law = GuidanceLaw(path, KITE, GuidanceParams(lookahead=L0), tether)
    est = KiteEstimator(EstimatorParams(enabled=True, roll_time_constant=0.0,
                                        bias_noise=bias_noise), KITE, tether)
    d, bias = [], []
    for _ in range(int(duration / DELTA)):
        e = est.update(plant.measure())
        g = law.compute(e.phi, e.beta, e.phi_dot, e.beta_dot)
        roll = g.roll
        if controller is not None:
            roll = controller.step(g.d, g.eta2, g.speed, g.lift, 1.0, curvature=g.curvature,
                                   guidance_accel=g.a_s, accel_bias=est.accel_bias).roll
        t = plant.true_state()
        d.append(law.compute(t.phi, t.beta, t.phi_dot, t.beta_dot).d)
        bias.append(est.accel_bias)
        plant.advance(roll, DELTA)
        est.predict(roll, DELTA)
    return np.array(d), np.array(bias)


def test_ekf_bias_state_converges_to_a_constant_side_force():
    """A steady 3 m/s^2 side force: the bias estimate converges to it; without it, 0."""
    d, bias = fly_side_force(3.0)
    assert np.mean(bias[-100:]) == pytest.approx(3.0, rel=0.1)
    assert abs(np.mean(d[-100:])) > 0.3           # K_GL itself keeps a steady offset
    _, none = fly_side_force(3.0, bias_noise=0.0)
    assert np.all(none == 0.0)                    # no bias state: the old filter


def test_offset_free_mpc_removes_the_steady_offset_of_a_side_force():
    """With the bias in its model the MPC flies the side-forced kite onto the path."""
    prm = replace(SMALL, disturbance=True)
    d_gl, _ = fly_side_force(3.0)
    with MpcController(prm, KITE, L0, DELTA) as ctrl:
        d_mpc, _ = fly_side_force(3.0, ctrl)
    steady_gl, steady_mpc = abs(np.mean(d_gl[-100:])), abs(np.mean(d_mpc[-100:]))
    assert steady_mpc < 0.25 * steady_gl


@pytest.mark.parametrize('option', [dict(dead_time=0.05), dict(rate_limit=True),
                                    dict(gravity=STANDARD_GRAVITY)])
def test_each_option_flies_the_dynamic_eight(option):
    """One short closed loop per option on the dynamic plant: captured, MPC out, no worse."""
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.evaluation.controllers import make_controller
    from kite_mpc.evaluation.metrics import run_metrics
    setup = sc.load_setup()
    setup = replace(setup, mpc=replace(setup.mpc, **option))
    scenario = replace(sc.scenarios_by_name(['eight_dynamic'])[0], duration=16.0)
    # the deterministic budget (None): the MPC's share is the software's, not the machine's load
    ctrl = make_controller('mpc_strict', setup.kite, setup.lookahead, setup.sample_period,
                           None, setup.mpc)
    try:
        tr = sc.simulate(setup, scenario, ctrl, seed=1)
    finally:
        ctrl.close()
    m = run_metrics(tr, setup.lookahead, setup.budget, setup.capture)
    assert m.captured and m.mpc_share > 0.9
    assert np.all(np.isfinite(tr.roll_cmd)) and np.max(np.abs(tr.roll_cmd)) <= KITE.psi_max
