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
The strict Lyapunov pair (G = V_eps, L = -dV_eps/dt along K_GL; notes §5).

The decrease condition (9), ``dG/dt + L <= 0`` under kappa = K_GL on X_f = S1, is checked
on dense grids over S1 for the straight-path model (where it holds with equality), and
measured for the curved-path model of the OCP (where it holds only approximately).
"""

from dataclasses import replace
import math

from kite_mpc import local_model as lm
from kite_mpc.mpc import MpcController, MpcParams
from kite_mpc.local_model import smooth_strict_running_cost
from kite_mpc.ocp import KiteOcp
import numpy as np
import pytest

KITE = lm.KiteParams()
V = 25.0
LIFT = KITE.lift_force(V)


def s1_grid(L0, n=401, d_max=None, v=V):
    """Return (d, eta2) on an n x n grid over S1: |d| <= d_max, |eta| <= eta_bar(d)."""
    d_max = 20.0 * L0 if d_max is None else d_max
    d = np.linspace(-d_max, d_max, n)[:, None]
    eb = lm.eta_bar(lm.l1_length(d, L0), v, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    eta = np.linspace(-1.0, 1.0, n)[None, :] * eb * (1.0 - 1e-9)   # S1 to within rounding
    return np.broadcast_to(d, eta.shape), eta - np.arctan(d / L0)


def rate_along(d, eta2, L0, eps, f_d, f_e2, h=1e-6):
    """Return dV_eps/dt = grad V_eps . (f_d, f_e2) by central differences."""
    gd = (lm.strict_lyapunov(d + h, eta2, V, L0, eps)
          - lm.strict_lyapunov(d - h, eta2, V, L0, eps)) / (2 * h)
    ge = (lm.strict_lyapunov(d, eta2 + h, V, L0, eps)
          - lm.strict_lyapunov(d, eta2 - h, V, L0, eps)) / (2 * h)
    return gd * f_d + ge * f_e2


def test_v_eps_with_eps_zero_is_the_papers_pair():
    d, eta2 = s1_grid(20.0, 101)
    np.testing.assert_allclose(lm.strict_lyapunov(d, eta2, V, 20.0, 0.0),
                               lm.lyapunov(d, eta2, V, 20.0), rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(lm.strict_running_cost(d, eta2, V, 20.0, 0.0),
                               lm.running_cost(d, eta2, V, 20.0), rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize('L0', [8.0, 20.0])
def test_strict_decay_is_minus_dv_eps_dt_along_k_gl(L0):
    # derived once in local_model.strict_decay; here against grad V_eps . f(x, K_GL)
    d, eta2 = s1_grid(L0, 61, d_max=5 * L0)
    f_d, f_e2 = lm.local_dynamics(d, eta2, 0.0, V, L0, LIFT, KITE.mass, KITE.psi_max)
    np.testing.assert_allclose(rate_along(d, eta2, L0, 0.5, f_d, f_e2),
                               lm.strict_lyapunov_rate_s1(d, eta2, V, L0, 0.5),
                               rtol=1e-5, atol=1e-5 * V ** 3 / L0)


@pytest.mark.parametrize('L0', [8.0, 12.0, 20.0])
@pytest.mark.parametrize('eps', [0.25, 0.5, 0.75, 1.0])
def test_decrease_condition_holds_on_a_dense_s1_grid(L0, eps):
    # G = V_eps, L = L_eps, kappa = K_GL (straight path): dG/dt + L = 0 <= 0 on S1, L > 0
    # and V_eps > 0 away from the origin (401 x 401 points, |d| <= 20 L0)
    d, eta2 = s1_grid(L0)
    f_d, f_e2 = lm.local_dynamics(d, eta2, 0.0, V, L0, LIFT, KITE.mass, KITE.psi_max)
    g_dot = lm.strict_lyapunov_rate_s1(d, eta2, V, L0, eps)
    L = lm.strict_running_cost(d, eta2, V, L0, eps)
    scale = V ** 3 / L0
    assert np.max(g_dot + L) <= 1e-12 * scale
    np.testing.assert_allclose(rate_along(d, eta2, L0, eps, f_d, f_e2), g_dot,
                               rtol=1e-4, atol=1e-4 * scale)
    origin = (np.abs(d) < 1e-9) & (np.abs(eta2) < 1e-9)
    assert np.all(L[~origin] > 0.0)
    assert np.all(lm.strict_lyapunov(d, eta2, V, L0, eps)[~origin] > 0.0)
    assert lm.strict_certificate_violation(KITE, L0, eps, V) == (0.0, 0.0)


def test_decrease_condition_fails_for_eps_beyond_one():
    # notes §5: at eps = 1.5 the cross term wins somewhere in S1
    gap, _ = lm.strict_certificate_violation(KITE, 20.0, 1.5, V)
    assert gap > 0.1


def test_certificate_needs_eta_bar_well_below_pi_half_on_the_path():
    # sin(eta_bar(d = 0)) = c L0 with c = F sin(psi_max) / (2 m v^2) (any speed: F ~ v^2).
    # Near eta_bar = pi/2 the paper's term 2 sin^2(eta2) cos(eta) vanishes on the S1
    # boundary and the cross term's -eps sin^2(eta2) wins: for the shipped kite
    # (1 / c = 24.7 m) the pair holds up to L0 = 20 m for every eps <= 1, and fails from
    # L0 = 22 m for every eps > 0 (the frontier in docs/evaluation-results.md).
    c = KITE.lift_force(1.0) * math.sin(KITE.psi_max) / (2 * KITE.mass)
    assert 1.0 / c == pytest.approx(24.7, abs=0.1)
    for eps in (0.1, 0.5, 1.0):
        assert lm.strict_certificate_violation(KITE, 20.0, eps, V)[0] == 0.0
        assert lm.strict_certificate_violation(KITE, 22.0, eps, V)[0] > 0.0
        assert lm.strict_certificate_violation(KITE, 30.0, eps, V)[0] > 0.0
    assert lm.strict_certificate_violation(KITE, 20.0, 0.5, 10.0) == (0.0, 0.0)


def curved_decrease(ocp, L0, eps, kappa, n=201, d_max=None):
    """Return (d, eta2, (dG/dt + L) L0 / v^3) under the OCP's curved K_GL model on S1."""
    d, eta2 = s1_grid(L0, n, d_max=d_max)
    d, eta2 = d.ravel(), eta2.ravel()
    p = np.array([V, L0, LIFT, KITE.mass, KITE.psi_max])
    f = np.asarray(ocp.model.map(d.size)(np.stack([d, eta2]), np.zeros(d.size),
                                         np.tile(p[:, None], d.size), 0.0, kappa)[0])
    g_dot = rate_along(d, eta2, L0, eps, f[0], f[1])
    L = lm.strict_running_cost(d, eta2, V, L0, eps)
    return d, eta2, (g_dot + L) * L0 / V ** 3


def test_curved_path_decrease_condition_holds_only_approximately():
    # On a path of curvature kappa the OCP's model adds the Frenet turn rate to eta2' and
    # K_GL aims at R on the curve: dG/dt + L > 0 on about half of S1 (the side where the
    # path turns towards the kite).  Measured on 201 x 201 points, |d| <= min(20 L0,
    # 1 / (2 kappa)) (the closest point is defined only within the radius of curvature):
    # the worst (dG/dt + L) L0 / v^3 is 0.5-0.9 kappa L0 for V_eps (eps = 0.5), against
    # 0.8-3.5 kappa L0 for the paper's pair (eps = 0); it vanishes with kappa.
    ocp = KiteOcp(replace(MpcParams(), cost='strict_lyapunov', intervals=2))
    for L0 in (8.0, 20.0):
        for kappa in (1 / 200.0, 1 / 60.0):
            d_max = min(20.0 * L0, 0.5 / kappa)
            _, _, gap = curved_decrease(ocp, L0, 0.5, kappa, d_max=d_max)
            _, _, gap_paper = curved_decrease(ocp, L0, 0.0, kappa, d_max=d_max)
            assert 0.0 < np.max(gap) < 0.9 * kappa * L0
            assert np.max(gap) < np.max(gap_paper)
    # straight (kappa = 0): the OCP's model gives the local model's equality
    _, _, gap = curved_decrease(ocp, 20.0, 0.5, 0.0, n=101)
    assert np.max(gap) < 1e-6


def test_solver_running_cost_is_non_negative_and_exact_outside_its_band():
    d = np.linspace(-100, 100, 201)[:, None]
    eta2 = np.linspace(-math.pi, math.pi, 181)[None, :]
    d, eta2 = np.broadcast_arrays(d, eta2)
    import casadi as ca
    x = ca.SX.sym('x', 2)
    fn = ca.Function('L', [x], [smooth_strict_running_cost(x[0], x[1], V, 20.0, 0.5, 0.05)])
    smooth = np.asarray(fn.map(d.size)(np.stack([d.ravel(), eta2.ravel()]))).ravel()
    exact = lm.strict_running_cost(d.ravel(), eta2.ravel(), V, 20.0, 0.5)
    b = lm.strict_decay(d.ravel(), eta2.ravel(), 20.0, 0.5)
    assert np.all(smooth >= exact - 1e-9) and np.all(exact >= 0.0)
    far = np.abs(b) >= 0.05
    np.testing.assert_allclose(smooth[far], exact[far], rtol=1e-12, atol=1e-9)


@pytest.fixture(scope='module')
def strict_controller():
    ctrl = MpcController(replace(MpcParams(), cost='strict_lyapunov'), KITE, 12.0, 0.05)
    yield ctrl
    ctrl.close()


def test_strict_mpc_never_worse_than_k_gl_by_its_own_cost(strict_controller):
    # acceptance (d) by the cost in use; the optimal objective is never negative
    rng = np.random.default_rng(3)
    used = 0
    for d, eta2 in zip(rng.uniform(-36, 36, 40), rng.uniform(-math.pi, math.pi, 40)):
        strict_controller.reset()
        r = strict_controller.step(d, eta2, V, LIFT, 2.0)
        assert math.isfinite(r.baseline_objective) and r.baseline_objective >= 0.0
        if r.law == 'mpc':
            used += 1
            assert 0.0 <= r.objective <= r.baseline_objective
    assert used >= 30


def test_strict_mpc_closes_an_offset_faster_than_the_papers_cost(strict_controller):
    # eta2 = 0, d = 2 m: the paper's L vanishes, L_eps does not
    paper = MpcController(replace(MpcParams(), cost='lyapunov'), KITE, 12.0, 0.05)
    try:
        out = {}
        for name, ctrl in (('paper', paper), ('strict', strict_controller)):
            ctrl.reset()
            d, eta2 = 2.0, 0.0
            for _ in range(40):                           # 2 s of the local model
                r = ctrl.step(d, eta2, V, LIFT, 2.0)
                for _ in range(10):
                    d, eta2 = d + V * math.sin(eta2) * 0.005, eta2 - r.accel / V * 0.005
            out[name] = abs(d)
        assert out['strict'] < out['paper']
    finally:
        paper.close()


def test_cost_epsilon_range_is_enforced():
    with pytest.raises(ValueError, match='cost_epsilon'):
        MpcParams(cost='strict_lyapunov', cost_epsilon=1.5)
    with pytest.raises(ValueError, match='guidance_saturation'):
        MpcParams(guidance_saturation='clipped')


def test_controller_reports_whether_its_pair_is_certified(strict_controller):
    assert strict_controller.certificate_gap == 0.0              # L0 = 12 m
    far = MpcController(replace(MpcParams(), cost='strict_lyapunov'), KITE, 23.0, 0.05)
    try:
        assert far.certificate_gap > 0.0
    finally:
        far.close()


def test_control_weight_leaves_k_gl_and_its_objective_unchanged():
    # (v^3 / L0) w (u / abar)^2 vanishes at u = 0: the u = 0 rollout (acceptance (d)'s
    # baseline) and the decrease condition under K_GL are those of L_eps alone
    # the exact rollout is what is judged here: interpreted, nothing to compile
    quick = replace(MpcParams(), cost='strict_lyapunov', jit=False, generated_solver=False)
    plain = KiteOcp(replace(quick, cost_control_weight=0.0))
    weighted = KiteOcp(replace(quick, cost_control_weight=2.0))
    par = plain.parameters(V, 12.0, LIFT, KITE.mass, KITE.psi_max)
    x0 = np.array([6.0, 0.2])
    zeros = np.zeros(plain.intervals)
    assert weighted.evaluate(x0, zeros, par).objective == pytest.approx(
        plain.evaluate(x0, zeros, par).objective, rel=1e-12)
    u = np.full(plain.intervals, 0.5)
    assert weighted.evaluate(x0, u, par).objective > plain.evaluate(x0, u, par).objective
    with pytest.raises(ValueError, match='cost_control_weight'):
        MpcParams(cost_control_weight=-1.0)
