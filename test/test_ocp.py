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

"""The OCP (eqs. 8, 12-15): named expressions, costs, rollout, solvers, compiled cache."""

from dataclasses import replace
import math
import os
import time

import casadi as ca
import numpy as np
import pytest

from kite_mpc import local_model as lm
from kite_mpc.guidance import GuidanceLaw, GuidanceParams
from kite_mpc.mpc import MpcParams
from kite_mpc.local_model import (chord_terms, FRENET_FLOOR, FRENET_WIDTH, smooth_clip1,
                                  smooth_max0, terminal_set_residuals)
from kite_mpc.ocp import KiteOcp, OcpRequest
from kite_mpc.path import (from_cartesian, kite_turn_radius_min, make_path, PathParams,
                           to_cartesian, write_csv_table)
from kite_mpc.plant import KitePlant, PlantParams

KITE = lm.KiteParams()
L0 = 20.0   # [m] config/kite_mpc.yaml
WIDTH = MpcParams().smoothing


@pytest.fixture(scope='module')
def ocp():
    """Return the shipped OCP with the paper's cost pair, built once for the module."""
    return KiteOcp(replace(MpcParams(), cost='lyapunov'))


def grid(n_d=41, n_eta=181, speeds=(12.0, 25.0, 38.0), lookaheads=(8.0, 20.0, 60.0)):
    """Return flat arrays (d, eta2, v, L0) over S: |d| <= 4 L0, eta2 in (-pi, pi]."""
    eta2 = np.linspace(-math.pi, math.pi, n_eta + 1)[1:]
    out = []
    for v in speeds:
        for L in lookaheads:
            D, E = np.meshgrid(np.linspace(-4.0, 4.0, n_d) * L, eta2)
            out.append(np.stack([D.ravel(), E.ravel(), np.full(D.size, v),
                                 np.full(D.size, L)]))
    return np.concatenate(out, axis=1)


def params_matrix(v, L):
    """Return the NLP parameter vectors (5, n) for speeds v and lookaheads L."""
    return np.stack([v, L, KITE.lift_force(v), np.full_like(v, KITE.mass),
                     np.full_like(v, KITE.psi_max)])


def test_exact_accel_is_the_guidance_law_of_local_model():
    d, eta2, v, L = grid()
    x, p = ca.SX.sym('x', 2), ca.SX.sym('p', 5)
    f = ca.Function('a', [x, p], [lm.guidance_accel(x[0], x[1], p[0], p[1], p[2], p[3],
                                                    p[4])]).map(d.size)
    got = np.asarray(f(np.stack([d, eta2]), params_matrix(v, L))).ravel()
    want = lm.guidance_accel(d, eta2, v, L, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    eta = lm.eta_from_eta2(d, eta2, L)
    away = np.abs(np.abs(eta) - math.pi) > 1e-9       # the law's sign jump at eta = pi
    np.testing.assert_allclose(got[away], want[away], rtol=1e-12, atol=1e-9)


def test_smooth_accel_equals_eq11_outside_the_saturation_band(ocp):
    d, eta2, v, L = grid()
    # the solver's model holds for eta = eta2 + atan(d / L0) in (-pi, pi] (it is handed x0
    # with eta2 shifted by 2 pi when needed)
    raw = eta2 + np.arctan(d / L)
    eta2 = eta2 + (lm.wrap_angle(raw) - raw)
    out = ocp.model_accel.map(d.size)(np.stack([d, eta2]), params_matrix(v, L))
    smooth, exact = np.asarray(out[0]).ravel(), np.asarray(out[1]).ravel()
    abar = lm.accel_bound(KITE.lift_force(v), KITE.mass, KITE.psi_max)
    L1 = lm.l1_length(d, L)
    eta = lm.eta_from_eta2(d, eta2, L)
    z = 2.0 * v * v / L1 * np.sin(np.clip(eta, -math.pi / 2, math.pi / 2)) / abar
    far = np.abs(np.abs(z) - 1.0) >= WIDTH                 # outside the C1 corner
    front = np.abs(eta) < math.pi - 1e-9
    # eq. (7) as published jumps from k to abar at |eta| = pi/2 where eta_bar = pi/2
    # (k < abar): the model ramps over WIDTH rad beyond pi/2 (published_ramp)
    k = 2.0 * v * v / L1
    ramp = (np.abs(eta) > math.pi / 2) & (np.abs(eta) < math.pi / 2 + WIDTH) & (k < abar)
    assert ocp.saturation == 'published'
    keep = front & ~ramp
    np.testing.assert_allclose(smooth[far & keep], exact[far & keep], rtol=1e-12,
                               atol=1e-9)
    # inside the band the smooth saturation stays within width / 4 of eq. (11), and <= abar
    assert np.all(np.abs(smooth - exact)[keep] <= WIDTH / 4.0 * abar[keep] + 1e-9)
    assert np.all(np.abs(smooth) <= abar + 1e-9)
    # in the ramp it lies between the S1-boundary value and full roll
    assert np.all(np.abs(smooth[ramp]) >= np.minimum(k[ramp], abar[ramp]) * (1 - WIDTH) - 1e-9)


def test_smoothing_primitives_are_c1_and_bound_the_kinks():
    x = np.linspace(-2.0, 2.0, 4001)
    sym = ca.SX.sym('x')
    f = ca.Function('f', [sym], [smooth_max0(sym, 0.1), ca.jacobian(smooth_max0(sym, 0.1), sym),
                                 smooth_clip1(sym, 0.1)])
    m, dm, c = (np.asarray(o).ravel() for o in f.map(x.size)(x))
    assert np.all(m >= np.maximum(x, 0.0) - 1e-15)               # never below max(x, 0)
    assert np.max(np.abs(np.diff(dm))) < 0.01                     # derivative continuous
    np.testing.assert_allclose(m[np.abs(x) >= 0.1], np.maximum(x, 0.0)[np.abs(x) >= 0.1])
    assert np.all(np.abs(c) <= 1.0) and np.all(np.diff(c) >= 0.0)
    np.testing.assert_allclose(c[np.abs(np.abs(x) - 1.0) >= 0.1],
                               np.clip(x, -1.0, 1.0)[np.abs(np.abs(x) - 1.0) >= 0.1])


def test_running_cost_is_nonnegative_on_S_and_minus_vdot_in_S1(ocp):
    d, eta2, v, L = grid()
    X, P = np.stack([d, eta2]), params_matrix(v, L)
    u = np.zeros(d.size)
    exact = np.asarray(ocp.stage_cost.map(d.size)(X, u, P)).ravel()
    solver = np.asarray(ocp.solver_stage_cost.map(d.size)(X, u, P)).ravel()
    lift = KITE.lift_force(v)
    eta = lm.eta_from_eta2(d, eta2, L)
    in_s1 = lm.region(eta, lm.eta_bar(lm.l1_length(d, L), v, lift, KITE.mass,
                                      KITE.psi_max)) == lm.REGION_S1
    minus_vdot = -lm.lyapunov_rate_s1(d, eta2, v, L)
    assert np.all(exact >= 0.0) and np.all(solver >= 0.0)         # notes §1.7
    assert in_s1.mean() > 0.2 and (~in_s1).mean() > 0.2
    np.testing.assert_allclose(exact[in_s1], minus_vdot[in_s1], rtol=1e-12, atol=1e-9)
    # the solver's C1 version: exact wherever cos(eta) >= width, above it elsewhere
    clear = in_s1 & (np.cos(eta) >= WIDTH)
    np.testing.assert_allclose(solver[clear], minus_vdot[clear], rtol=1e-12, atol=1e-9)
    scale = 2.0 * v ** 3 / lm.l1_length(d, L) * np.sin(eta2) ** 2
    assert np.all(solver - exact >= -1e-9)
    assert np.all(solver - exact <= scale * WIDTH / 4.0 + 1e-9)


def test_guidance_law_meets_decrease_condition_9_with_equality_in_S1():
    # grad V . f(x, K_GL(x)) = -L(x) on S1 (eq. 9), derived symbolically once
    x, p = ca.SX.sym('x', 2), ca.SX.sym('p', 5)
    v, L = p[0], p[1]
    V = lm.lyapunov(x[0], x[1], v, L)
    a = lm.guidance_accel(x[0], x[1], v, L, p[2], p[3], p[4])
    f = ca.vertcat(v * ca.sin(x[1]), -a / v)                             # eq. (12), u = 0
    lhs = ca.jtimes(V, x, f) + lm.running_cost(x[0], x[1], v, L)
    d, eta2, vv, LL = grid(n_d=21, n_eta=91)
    res = np.asarray(ca.Function('r', [x, p], [lhs]).map(d.size)(
        np.stack([d, eta2]), params_matrix(vv, LL))).ravel()
    eta = lm.eta_from_eta2(d, eta2, LL)
    eb = lm.eta_bar(lm.l1_length(d, LL), vv, KITE.lift_force(vv), KITE.mass, KITE.psi_max)
    in_s1 = np.abs(eta) <= eb
    scale = vv ** 3 / LL
    assert np.max(np.abs(res[in_s1]) / scale[in_s1]) < 1e-12


def test_u0_rollout_objective_equals_V_at_x0_in_S1(ocp):
    # discrete form of (9) with equality: V(x(T)) + integral of L = V(x0) along K_GL
    rng = np.random.default_rng(7)
    count = 0
    for _ in range(200):
        v = rng.uniform(15.0, 35.0)
        d, eta2 = rng.uniform(-3.0, 3.0) * L0, rng.uniform(-math.pi, math.pi)
        lift = KITE.lift_force(v)
        eb = lm.eta_bar(lm.l1_length(d, L0), v, lift, KITE.mass, KITE.psi_max)
        if abs(lm.eta_from_eta2(d, eta2, L0)) > eb:
            continue
        count += 1
        ev = ocp.evaluate(np.array([d, eta2]), np.zeros(ocp.intervals),
                          ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max))
        V0 = lm.lyapunov(d, eta2, v, L0)
        assert ev.objective == pytest.approx(V0, rel=1e-3, abs=1e-6 * v * v)
        assert ev.terminal_in_s1(0.0)                     # S1 is invariant under K_GL
    assert count > 40


def numpy_rollout(x0, controls, v, L, h, substeps, curvature=0.0, offset=0.0):
    """
    Vectorised RK4 of eq. (12) with local_model's exact a_s, L and V (cf. KiteOcp).

    ``curvature`` [1/m] (scalar, (n,) or (n, N)) and ``offset`` [m/s^2] (scalar or (n,))
    give the curved-path model written out independently of ocp.py: Frenet kinematics,
    eta to R on a circle, a = a_s + offset and a + u clipped to U.
    """
    lift = KITE.lift_force(v)
    abar = lm.accel_bound(lift, KITE.mass, KITE.psi_max)
    n, N = controls.shape
    kappa = np.broadcast_to(np.asarray(curvature, dtype=float).reshape(
        (-1, 1) if np.ndim(curvature) == 1 else np.shape(curvature)), (n, N))
    offset = np.broadcast_to(offset, (n,))

    def f(d, e, u, kap):
        turn = kap * L
        t = np.where(turn == 0.0, 1.0, turn)
        A = np.where(turn == 0.0, 0.0, (1.0 - np.cos(turn)) / t)   # R - Q = L (B, A)
        B = np.where(turn == 0.0, 1.0, np.sin(turn) / t)
        eta2_law = e + np.arctan((d - L * A) / (L * B)) - np.arctan(d / L)
        a = lm.guidance_accel(d, eta2_law, v, L, lift, KITE.mass, KITE.psi_max) + offset
        a = np.clip(a + u, -abar, abar)
        g = 1.0 - kap * d - FRENET_FLOOR                             # C1 floor of 1 - kappa d
        g = FRENET_FLOOR + np.where(g >= FRENET_WIDTH, g, np.where(
            g <= -FRENET_WIDTH, 0.0, (g + FRENET_WIDTH) ** 2 / (4.0 * FRENET_WIDTH)))
        return (v * np.sin(e), -a / v - kap * v * np.cos(e) / g,
                lm.running_cost(d, e, v, L))

    d, e = x0[:, 0].copy(), x0[:, 1].copy()
    J = np.zeros_like(d)
    states = [np.stack([d, e], axis=1)]
    dt = h / substeps
    for k in range(N):
        u, kap = controls[:, k], kappa[:, k]
        for _ in range(substeps):
            k1 = f(d, e, u, kap)
            k2 = f(d + 0.5 * dt * k1[0], e + 0.5 * dt * k1[1], u, kap)
            k3 = f(d + 0.5 * dt * k2[0], e + 0.5 * dt * k2[1], u, kap)
            k4 = f(d + dt * k3[0], e + dt * k3[1], u, kap)
            d = d + dt / 6.0 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            e = e + dt / 6.0 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            J = J + dt / 6.0 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
        states.append(np.stack([d, e], axis=1))
    return np.stack(states, axis=1), J + lm.lyapunov(d, e, v, L)


def test_evaluation_rollout_is_rk4_of_the_exact_local_model(ocp):
    rng = np.random.default_rng(3)
    n, N = 200, ocp.intervals
    v = rng.uniform(15.0, 35.0, n)
    x0 = np.stack([rng.uniform(-3.0, 3.0, n) * L0, rng.uniform(-math.pi, math.pi, n)], 1)
    abar = lm.accel_bound(KITE.lift_force(v), KITE.mass, KITE.psi_max)
    controls = rng.uniform(-1.5, 1.5, (n, N)) * abar[:, None]     # also exercises the clip
    states, J = numpy_rollout(x0, controls, v, L0, ocp.step, ocp.params.rk4_substeps)
    for i in range(n):
        ev = ocp.evaluate(x0[i], controls[i],
                          ocp.parameters(v[i], L0, KITE.lift_force(v[i]), KITE.mass,
                                         KITE.psi_max))
        np.testing.assert_allclose(ev.states, states[i], rtol=1e-9, atol=1e-7)
        assert ev.objective == pytest.approx(J[i], rel=1e-9)


def flyable_curvature(rng, n):
    """Return n curvatures [1/m] uniformly in the flyable range |kappa| < 1 / (1.25 r_min)."""
    return rng.uniform(-1.0, 1.0, n) / (1.25 * kite_turn_radius_min(KITE))


def test_curved_path_rollout_is_rk4_of_the_frenet_model_with_offset(ocp):
    rng = np.random.default_rng(4)
    n, N = 200, ocp.intervals
    v = rng.uniform(15.0, 35.0, n)
    x0 = np.stack([rng.uniform(-2.0, 2.0, n) * L0, rng.uniform(-math.pi, math.pi, n)], 1)
    abar = lm.accel_bound(KITE.lift_force(v), KITE.mass, KITE.psi_max)
    controls = rng.uniform(-1.5, 1.5, (n, N)) * abar[:, None]
    kappa = flyable_curvature(rng, n * N).reshape(n, N)              # a profile per state
    offset = rng.uniform(-0.3, 0.3, n) * abar
    states, J = numpy_rollout(x0, controls, v, L0, ocp.step, ocp.params.rk4_substeps,
                              kappa, offset)
    for i in range(n):
        ev = ocp.evaluate(x0[i], controls[i], ocp.parameters(
            v[i], L0, KITE.lift_force(v[i]), KITE.mass, KITE.psi_max, kappa[i], offset[i]))
        np.testing.assert_allclose(ev.states, states[i], rtol=1e-9, atol=1e-7)
        assert ev.objective == pytest.approx(J[i], rel=1e-9)


def test_straight_path_without_offset_is_the_papers_model_expression_by_expression(ocp):
    # kappa = 0, a_offset = 0: the curved model's f (exact and solver's) is eq. (12) with
    # the straight-path a_s, bit for bit, and the chord terms are exactly (0, 1)
    assert chord_terms(0.0) == (0.0, 1.0)
    d, eta2, v, L = grid(n_d=21, n_eta=61)
    raw = eta2 + np.arctan(d / L)
    eta2 = eta2 + (lm.wrap_angle(raw) - raw)           # eta(0) in (-pi, pi], as solve() hands it
    X, P = np.stack([d, eta2]), params_matrix(v, L)
    abar = lm.accel_bound(KITE.lift_force(v), KITE.mass, KITE.psi_max)
    u = np.linspace(-1.5, 1.5, d.size) * abar
    zero = np.zeros(d.size)
    out = ocp.model.map(d.size)(X, u, P, zero, zero)
    f, f_solver, a, a_solver = (np.asarray(o) for o in out)
    smooth, exact = (np.asarray(o).ravel() for o in ocp.model_accel.map(d.size)(X, P))
    np.testing.assert_array_equal(a.ravel(), exact)
    np.testing.assert_array_equal(a_solver.ravel(), smooth)
    np.testing.assert_array_equal(f[0], v * np.sin(eta2))
    np.testing.assert_array_equal(f_solver[1], -(smooth + u) / v)
    np.testing.assert_array_equal(f[1], -np.clip(exact + u, -abar, abar) / v)
    # and the per-tick (float) form of eq. (11) on a straight path is the numpy one
    for i in range(0, d.size, 97):
        assert lm.guidance_accel(float(d[i]), float(eta2[i]), float(v[i]), float(L[i]),
                                 float(KITE.lift_force(v[i])), KITE.mass,
                                 KITE.psi_max) == lm.guidance_accel(
            d[i:i + 1], eta2[i:i + 1], v[i:i + 1], L[i:i + 1], KITE.lift_force(v[i:i + 1]),
            KITE.mass, KITE.psi_max)[0]


def test_offset_makes_u0_at_x0_the_published_guidance_accel(ocp):
    rng = np.random.default_rng(8)
    for _ in range(100):
        v, kappa = rng.uniform(15.0, 35.0), flyable_curvature(rng, 1)[0]
        lift = KITE.lift_force(v)
        abar = lm.accel_bound(lift, KITE.mass, KITE.psi_max)
        d, eta2 = rng.uniform(-2.0, 2.0) * L0, rng.uniform(-3.0, 3.0)
        published = rng.uniform(-1.0, 1.0) * abar          # what a law on the sphere says
        model = lm.guidance_accel(d, eta2, v, L0, lift, KITE.mass, KITE.psi_max,
                                  chord=chord_terms(kappa * L0))
        ev = ocp.evaluate(np.array([d, eta2]), np.zeros(ocp.intervals), ocp.parameters(
            v, L0, lift, KITE.mass, KITE.psi_max, kappa, published - model))
        assert ev.accel == pytest.approx(published, rel=0, abs=1e-12 * abar)


@pytest.fixture(scope='module')
def circle_csv(tmp_path_factory):
    """Return a CSV table of a small circle on the sphere: angular radius 0.3 rad."""
    centre = to_cartesian(0.0, math.radians(35.0))
    e1 = np.cross([0.0, 0.0, 1.0], centre)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(centre, e1)
    t = np.linspace(0.0, 2.0 * math.pi, 256, endpoint=False)
    rho = 0.3
    pts = math.cos(rho) * centre + math.sin(rho) * (np.cos(t)[:, None] * e1
                                                    + np.sin(t)[:, None] * e2)
    phi, beta = from_cartesian(pts)
    f = tmp_path_factory.mktemp('circle') / 'circle.csv'
    write_csv_table(str(f), phi, beta)
    return str(f)


@pytest.mark.parametrize('clockwise', [True, False])
def test_u0_rollout_on_a_circle_matches_the_sphere_guidance_law_better_than_straight(
        ocp, circle_csv, clockwise):
    # the sphere's law K_GL (guidance.py) flown on the plant at 100 Hz (almost continuous)
    # from four starts, against the OCP's u = 0 rollout over the horizon
    r, v = 200.0, 25.0
    path = make_path(PathParams(shape='csv', csv_file=circle_csv, clockwise=clockwise), r)
    kappa_true = math.copysign(1.0 / math.tan(0.3) / r, 1.0 if clockwise else -1.0)
    starts = [(10.0, 0.3), (-10.0, -0.2), (25.0, -0.6), (-5.0, 0.5)]
    law = GuidanceLaw(path, KITE, GuidanceParams(lookahead=L0), r)
    plant = KitePlant(PlantParams(tether_length=r, speed=v), KITE)
    ph, be, hd = (np.array(x) for x in zip(*(path.offset_point(0.3 * path.length, d0)
                                             for d0, _ in starts)))
    plant.reset(phi=ph, beta=be, heading=hd - np.array([e0 for _, e0 in starts]))
    per = int(round(ocp.step / 0.01))
    rec = []
    for i in range(ocp.intervals * per + 1):
        m = plant.measure()
        g = law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot)
        if i % per == 0:
            rec.append(np.stack([g.d, g.eta2], axis=1))
        if i == 0:
            g0 = g
        plant.advance(g.roll, 0.01)
    truth = np.stack(rec, axis=1)                        # (starts, N + 1, 2)
    np.testing.assert_allclose(g0.curvature, kappa_true, rtol=1e-3)   # sign: > 0 left turn
    lift = KITE.lift_force(v)
    for j in range(len(starts)):
        x0 = np.array([g0.d[j], g0.eta2[j]])
        errors = {}
        for name, kappa in (('curved', g0.curvature[j]), ('no_curvature', 0.0)):
            model = lm.guidance_accel(x0[0], x0[1], v, L0, lift, KITE.mass, KITE.psi_max,
                                      chord=chord_terms(kappa * L0))
            for off_name, off in (('', g0.a_s[j] - model), ('_no_offset', 0.0)):
                ev = ocp.evaluate(x0, np.zeros(ocp.intervals),
                                  ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max, kappa,
                                                 off))
                errors[name + off_name] = np.sqrt(np.mean((ev.states[:, 0]
                                                           - truth[j, :, 0]) ** 2))
        best_straight = min(errors['no_curvature'], errors['no_curvature_no_offset'])
        assert errors['curved'] < 0.15                  # [m] RMS over the 2 s horizon
        assert errors['curved'] < 0.3 * best_straight, errors


def test_terminal_residuals_describe_S1():
    d, eta2, v, L = grid()
    x, p = ca.SX.sym('x', 2), ca.SX.sym('p', 5)
    f = ca.Function('t', [x, p], list(terminal_set_residuals(x[0], x[1], p[0], p[1], p[2],
                                                             p[3], p[4]))).map(d.size)
    c, s = (np.asarray(o).ravel() for o in f(np.stack([d, eta2]), params_matrix(v, L)))
    lift = KITE.lift_force(v)
    eta = lm.eta_from_eta2(d, eta2, L)
    eb = lm.eta_bar(lm.l1_length(d, L), v, lift, KITE.mass, KITE.psi_max)
    inside = (c >= 0.0) & (np.abs(s) <= 1.0)
    clear = np.abs(np.abs(eta) - eb) > 1e-9
    np.testing.assert_array_equal(inside[clear], (np.abs(eta) <= eb)[clear])


@pytest.mark.parametrize('solver', ['fatrop', 'ipopt', 'sqpmethod'])
def test_each_solver_improves_on_the_guidance_law_near_the_path(solver):
    ocp = KiteOcp(replace(MpcParams(), solver=solver, intervals=10))
    v = 25.0
    par = ocp.parameters(v, L0, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    x0 = np.array([15.0, 0.4])
    base = ocp.evaluate(x0, np.zeros(10), par)
    sol = ocp.solve(OcpRequest(x0, par, base.states, np.zeros(10)))
    assert sol.success, sol.status
    ev = ocp.evaluate(x0, sol.controls, par)
    assert 0.0 <= ev.objective < 0.9 * base.objective
    assert ev.terminal_in_s1(0.0)
    np.testing.assert_allclose(sol.states[0], x0)


def test_solver_handles_states_behind_the_path_across_the_angle_wrap(ocp):
    # eta2 near +-pi: the solver gets eta(0) in (-pi, pi] and returns states continuous
    v = 25.0
    par = ocp.parameters(v, L0, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    for x0 in (np.array([30.0, 3.1]), np.array([-30.0, -3.1]), np.array([5.0, math.pi])):
        base = ocp.evaluate(x0, np.zeros(ocp.intervals), par)
        sol = ocp.solve(OcpRequest(x0, par, base.states, np.zeros(ocp.intervals)))
        assert sol.success, (x0, sol.status)
        np.testing.assert_allclose(sol.states[0], x0, atol=1e-9)
        assert np.max(np.abs(np.diff(sol.states[:, 1]))) < 1.0
        assert ocp.evaluate(x0, sol.controls, par).objective <= base.objective


def test_quadratic_cost_is_nonnegative_and_zero_on_the_path():
    ocp = KiteOcp(replace(MpcParams(), cost='quadratic', intervals=10))
    d, eta2, v, L = grid(n_d=11, n_eta=31)
    X, P = np.stack([d, eta2]), params_matrix(v, L)
    u = np.linspace(-50.0, 50.0, d.size)
    cost = np.asarray(ocp.stage_cost.map(d.size)(X, u, P)).ravel()
    assert np.all(cost >= 0.0)
    par = ocp.parameters(25.0, L0, KITE.lift_force(25.0), KITE.mass, KITE.psi_max)
    assert ocp.evaluate(np.zeros(2), np.zeros(10), par).objective == pytest.approx(0.0,
                                                                                   abs=1e-12)


@pytest.mark.parametrize('bad', [dict(solver='snopt'), dict(cost='l1'), dict(intervals=0),
                                 dict(horizon=0.0), dict(smoothing=0.0)])
def test_invalid_parameters_are_refused(bad):
    with pytest.raises(ValueError):
        MpcParams(**bad)


def test_compiled_solver_is_cached_on_disk_and_matches_the_interpreted_one(
        tmp_path, monkeypatch):
    # short compile: a 2-interval problem at -O0
    prm = replace(MpcParams(), intervals=2, horizon=0.4, jit=True, jit_flags='-O0',
                  cache_dir=str(tmp_path), generated_solver=False)   # CasADi's plugin + jit
    # the build never changes the process-wide cwd (a node's other threads share it)
    cwd, calls = os.getcwd(), []
    monkeypatch.setattr(os, 'chdir', lambda path: calls.append(path))
    first = KiteOcp(prm)
    monkeypatch.undo()
    assert calls == [] and os.getcwd() == cwd
    assert len(first.compiled) == 2 and all(p.exists() for p in first.compiled)
    t = time.perf_counter()
    second = KiteOcp(prm)
    assert second.compiled == [] and second.libraries == first.libraries
    assert time.perf_counter() - t < 5.0        # a cache hit does not compile
    plain = KiteOcp(replace(prm, jit=False))
    v = 25.0
    par = plain.parameters(v, L0, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    x0 = np.array([10.0, 0.3])
    base = plain.evaluate(x0, np.zeros(2), par)
    assert second.evaluate(x0, np.zeros(2), par).objective == pytest.approx(base.objective,
                                                                            rel=1e-12)
    req = OcpRequest(x0, par, base.states, np.zeros(2))
    a, b = second.solve(req), plain.solve(req)
    assert a.success and b.success
    np.testing.assert_allclose(a.controls, b.controls, rtol=1e-6, atol=1e-6)
    assert len(KiteOcp(replace(prm, jit_flags='-O1')).compiled) == 2   # flags are in the key
    # a corrupt entry under the right key (a fresh folder: this process has the first mapped)
    other = tmp_path / 'other'
    other.mkdir()
    for lib in first.libraries:
        (other / lib.name).write_bytes(b'not a shared library')
    third = KiteOcp(replace(prm, cache_dir=str(other)))
    assert [p.name for p in third.compiled] == [p.name for p in first.libraries]   # rebuilt
    assert third.solve(req).success


def test_missing_compiler_degrades_to_plain_casadi_and_says_why(tmp_path):
    prm = replace(MpcParams(), intervals=2, jit=True, jit_compiler='no-such-cc',
                  cache_dir=str(tmp_path), generated_solver=False)
    ocp = KiteOcp(prm)
    (item,) = ocp.degraded
    assert item.parameter == 'mpc.jit' and 'no-such-cc' in item.reason, item
    assert not ocp.jit_in_use and ocp.solver_code == 'plugin' and not ocp.libraries
    plain = KiteOcp(replace(prm, jit=False))
    assert plain.degraded == [] and not plain.jit_in_use
    req = next(_requests(plain, [(10.0, 0.2)]))
    a, b = ocp.solve(req), plain.solve(req)     # the portable path itself
    assert a.success and (a.iterations, a.status) == (b.iterations, b.status)
    np.testing.assert_allclose(a.controls, b.controls, rtol=1e-12, atol=1e-12)


def _same_solution(a, b):
    """Assert two OcpSolutions are equal bit for bit (controls, states, outcome)."""
    np.testing.assert_array_equal(a.controls, b.controls)
    np.testing.assert_array_equal(a.states, b.states)
    assert (a.success, a.status, a.iterations, a.objective) == \
        (b.success, b.status, b.iterations, b.objective)


def _requests(ocp, states, speeds=(18.0, 25.0, 33.0)):
    """Yield OcpRequests from x0 in ``states`` with the u = 0 rollout as the guess."""
    zeros = np.zeros(ocp.intervals)
    for x0 in states:
        for v in speeds:
            par = ocp.parameters(v, L0, KITE.lift_force(v), KITE.mass, KITE.psi_max,
                                 0.004, 0.3)
            yield OcpRequest(np.asarray(x0, float), par,
                             ocp.evaluate(np.asarray(x0, float), zeros, par).states, zeros)


def test_generated_solver_gives_the_plugins_answers_bit_for_bit():
    # the shipped configuration (fatrop, jit, generated_solver) against CasADi's plugin
    # running the same compiled NLP functions, over easy, hard and wrapped states
    shipped = replace(MpcParams(), jit=True, generated_solver=True)
    generated, plugin = KiteOcp(shipped), KiteOcp(replace(shipped, generated_solver=False))
    assert (generated.solver_code, plugin.solver_code) == ('generated', 'plugin')
    states = [(0.0, 0.0), (15.0, 0.4), (-40.0, 1.2), (30.0, 3.1), (-5.0, -math.pi + 0.05),
              (55.0, -2.0)]
    outcomes = set()
    for req in _requests(plugin, states):
        a, b = generated.solve(req), plugin.solve(req)
        _same_solution(a, b)
        stats = generated.solver_stats()
        assert stats['iterations_count'] == a.iterations
        assert 0.0 < stats['eval_hess_time'] < stats['time_total']
        outcomes.add((a.success, a.iterations > 10))
    assert (True, False) in outcomes and (True, True) in outcomes   # easy and hard solves


def test_generated_solver_reports_a_failed_solve_like_the_plugin(tmp_path):
    # an iteration limit the hard states cannot meet: success false, the same iterate
    small = replace(MpcParams(), intervals=4, horizon=0.8, max_iterations=2, jit=True,
                    jit_flags='-O0', cache_dir=str(tmp_path), generated_solver=True)
    generated, plugin = KiteOcp(small), KiteOcp(replace(small, generated_solver=False))
    failed = 0
    for req in _requests(plugin, [(-40.0, 1.2), (30.0, 3.1), (55.0, -2.0), (1.0, 0.1)]):
        a, b = generated.solve(req), plugin.solve(req)
        _same_solution(a, b)
        failed += not a.success
    assert failed >= 3


def test_generated_code_laid_out_otherwise_degrades_to_the_plugin(tmp_path, monkeypatch):
    from kite_mpc import codegen

    real = codegen.function_writer

    def writer(fn):   # the whole solver's code in a layout this package does not know
        if fn.name() == 'kite_ocp':
            return lambda path: path.write_text('int kite_ocp_other_layout;\n')
        return real(fn)
    monkeypatch.setattr(codegen, 'function_writer', writer)
    prm = replace(MpcParams(), intervals=2, jit=True, cache_dir=str(tmp_path),
                  generated_solver=True)
    ocp = KiteOcp(prm)
    (item,) = ocp.degraded
    assert item.parameter == 'mpc.generated_solver' and 'generated_solver false' in item.reason
    assert ocp.solver_code == 'plugin' and ocp.jit_in_use
    req = next(_requests(ocp, [(10.0, 0.2)]))
    assert ocp.solve(req).success


def test_generated_solver_is_fatrop_with_jit_only():
    assert KiteOcp(replace(MpcParams(), intervals=2, jit=False,
                           generated_solver=True)).solver_code \
        == 'plugin'                                   # interpreted: CasADi's plugin
    assert KiteOcp(replace(MpcParams(), intervals=2, solver='ipopt',
                           generated_solver=True)).solver_code == 'plugin'


def test_generated_solvers_in_one_process_keep_their_own_memory():
    # a node rebuilding, or a benchmark, holds two OCPs of one cached library: each has
    # its private copy, so they solve at the same time without touching each other
    import threading
    shipped = replace(MpcParams(), jit=True, generated_solver=True)
    a, b = KiteOcp(shipped), KiteOcp(shipped)
    reqs = list(_requests(a, [(-40.0, 1.2), (15.0, 0.4)], speeds=(25.0,)))
    alone = [a.solve(r) for r in reqs]
    assert alone[0].iterations != alone[1].iterations
    for _ in range(5):
        a.load(reqs[0])
        b.load(reqs[1])
        threads = [threading.Thread(target=o.run) for o in (a, b)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        # a direct call (a second memory of the same library) between run and unload
        a.solver(x0=a._in_w0, p=a._in_p, lbx=a._in_lbx, ubx=a._in_ubx, lbg=a._lbg,
                 ubg=a._ubg)
        _same_solution(a.unload(), alone[0])
        _same_solution(b.unload(), alone[1])


def test_generated_solver_releases_the_gil_while_it_solves():
    # the Python hand-off relies on it: the caller runs Python while the worker solves
    import threading
    ocp = KiteOcp(replace(MpcParams(), jit=True, generated_solver=True))
    reqs = list(_requests(ocp, [(-40.0, 1.2), (30.0, 3.1), (55.0, -2.0)]))
    hard = max(reqs, key=lambda r: ocp.solve(r).iterations)
    counts = []
    for _ in range(5):
        ocp.load(hard)
        span = []

        def run():
            t0 = time.perf_counter()
            ocp.run()
            span.extend((t0, time.perf_counter()))
        worker = threading.Thread(target=run)
        ticks = []
        worker.start()
        while worker.is_alive():
            ticks.append(time.perf_counter())
        worker.join()
        assert ocp.unload().iterations > 10     # a solve of a few ms
        counts.append(sum(span[0] < t < span[1] for t in ticks))   # Python ran meanwhile
    assert max(counts) > 100, counts


def test_generated_solver_loads_its_copy_elsewhere_when_the_cache_is_read_only(monkeypatch):
    import tempfile
    real = tempfile.mkstemp

    def mkstemp(*args, dir=None, **kwargs):
        if dir is not None:
            raise PermissionError(13, 'read-only cache', dir)
        return real(*args, **kwargs)
    monkeypatch.setattr(tempfile, 'mkstemp', mkstemp)
    ocp = KiteOcp(replace(MpcParams(), jit=True, generated_solver=True))
    req = next(iter(_requests(ocp, [(15.0, 0.4)], speeds=(25.0,))))
    assert ocp.solver_code == 'generated' and ocp.solve(req).success


def test_roll_lag_rollout_is_rk4_of_the_lagged_model_and_the_solver_improves_on_it():
    # mpc.roll_lag: the kite turns with its actual acceleration a (third state), which
    # follows the command K_GL(x) + u with the time constant tau (written out here)
    tau, w_r = 0.25, 0.2
    prm = replace(MpcParams(), cost='lyapunov', roll_lag=tau, roll_rate_weight=w_r, jit=False)
    ocp = KiteOcp(prm)
    assert ocp.nx == 3 and KiteOcp(replace(prm, roll_lag=0.0)).nx == 2
    v, h, N = 25.0, ocp.step, ocp.intervals
    lift = KITE.lift_force(v)
    abar = lm.accel_bound(lift, KITE.mass, KITE.psi_max)
    par = ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max)
    rng = np.random.default_rng(3)

    def f(x, u):
        d, e, a = x
        w = float(np.clip(lm.guidance_accel(d, e, v, L0, lift, KITE.mass, KITE.psi_max) + u,
                          -abar, abar))
        cost = lm.running_cost(d, e, v, L0) + v ** 3 / L0 * w_r * ((w - a) / abar) ** 2
        return np.array([v * math.sin(e), -a / v, (w - a) / tau]), cost
    for _ in range(5):
        x0 = np.array([rng.uniform(-30, 30), rng.uniform(-1.0, 1.0), rng.uniform(-1, 1) * abar])
        u = rng.uniform(-0.3, 0.3, N) * abar
        x, J, states = x0.copy(), 0.0, [x0]
        for k in range(N):       # RK4, one step per interval (rk4_substeps 1)
            k1, l1 = f(x, u[k])
            k2, l2 = f(x + 0.5 * h * k1, u[k])
            k3, l3 = f(x + 0.5 * h * k2, u[k])
            k4, l4 = f(x + h * k3, u[k])
            x = x + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            J += h / 6.0 * (l1 + 2 * l2 + 2 * l3 + l4)
            states.append(x)
        J += lm.lyapunov(x[0], x[1], v, L0)
        ev = ocp.evaluate(x0, u, par)
        np.testing.assert_allclose(ev.states, np.array(states), rtol=1e-9, atol=1e-9)
        assert ev.objective == pytest.approx(J, rel=1e-9)
        # the solver, started from the u = 0 rollout, improves on it by the exact measure
        base = ocp.evaluate(x0, np.zeros(N), par)
        sol = ocp.solve(OcpRequest(x0, par, base.states, np.zeros(N)))
        assert sol.states.shape == (N + 1, 3)
        np.testing.assert_allclose(sol.states[0], x0, atol=1e-9)
        if sol.success and ocp.evaluate(x0, sol.controls, par).terminal_in_s1(1e-3):
            assert ocp.evaluate(x0, sol.controls, par).objective <= base.objective + 1e-9


@pytest.mark.parametrize('tau', [0.0, 0.25])
def test_command_rate_cost_prices_each_intervals_step_from_the_last_command(tau):
    # mpc.command_rate_weight: a last state holds the command of the interval before (x0:
    # the last command sent); each interval adds (v^3 / L0) h w_c ((command - last) / abar)^2
    w_c = 0.5
    prm = replace(MpcParams(), cost='lyapunov', roll_lag=tau, jit=False)
    plain, ocp = KiteOcp(prm), KiteOcp(replace(prm, command_rate_weight=w_c))
    assert ocp.nx == plain.nx + 1
    v, h, N = 25.0, ocp.step, ocp.intervals
    lift = KITE.lift_force(v)
    abar = lm.accel_bound(lift, KITE.mass, KITE.psi_max)
    par = ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max)
    rng = np.random.default_rng(5)
    for _ in range(5):
        x0 = np.array([rng.uniform(-30, 30), rng.uniform(-1.0, 1.0)]
                      + [rng.uniform(-1, 1) * abar] * (tau > 0))
        last = rng.uniform(-1, 1) * abar
        u = rng.uniform(-0.3, 0.3, N) * abar
        ref, ev = plain.evaluate(x0, u, par), ocp.evaluate(np.append(x0, last), u, par)
        np.testing.assert_allclose(ev.states[:, :-1], ref.states, rtol=1e-12, atol=1e-12)
        commands = abar * np.clip(ref.accel_ratio, -1.0, 1.0)     # at the intervals' starts
        np.testing.assert_allclose(ev.states[1:, -1], commands, rtol=1e-12, atol=1e-12)
        steps = np.diff(np.concatenate(([last], commands)))
        extra = v ** 3 / L0 * h * w_c * np.sum((steps / abar) ** 2)
        assert ev.objective == pytest.approx(ref.objective + extra, rel=1e-9)
        # the solver sees the cost: from the u = 0 rollout it improves on it by the exact
        # measure, and its first command steps less from the last one than the plain OCP's
        base = ocp.evaluate(np.append(x0, last), np.zeros(N), par)
        sol = ocp.solve(OcpRequest(np.append(x0, last), par, base.states, np.zeros(N)))
        ref_sol = plain.solve(OcpRequest(x0, par, plain.evaluate(x0, np.zeros(N), par).states,
                                         np.zeros(N)))
        mine = ocp.evaluate(np.append(x0, last), sol.controls, par)
        if sol.success and mine.terminal_in_s1(1e-3):
            assert mine.objective <= base.objective + 1e-9
            if ref_sol.success:
                theirs = plain.evaluate(x0, ref_sol.controls, par)
                first = abs(abar * np.clip(mine.accel_ratio[0], -1, 1) - last)
                assert first <= abs(abar * np.clip(theirs.accel_ratio[0], -1, 1) - last) + 1e-6


def _terminal(ocp, x, par):
    """Return G(x) of ``ocp`` (its objective over a horizon of ~0 length)."""
    tiny = KiteOcp(replace(ocp.params, horizon=1e-9, intervals=1))
    return tiny.evaluate(x, np.zeros(1), par).objective


@pytest.mark.parametrize('tau, w_c', [(0.0, 0.0), (0.25, 0.3)])
def test_a_speed_profile_flies_each_interval_at_its_speed_with_the_lift_of_that_speed(tau, w_c):
    # mpc speed profile: interval k at v s_k with the lift F s_k^2 (F ~ v^2), the rest of
    # the model unchanged; checked against one-interval rollouts at those speeds, and the
    # solver's answer for a constant ratio equals the one at the scaled speed and lift
    prm = replace(MpcParams(), cost='strict_lyapunov', roll_lag=tau, command_rate_weight=w_c,
                  jit=False, tolerance=1e-9, max_iterations=200)
    ocp = KiteOcp(prm)
    N, v = ocp.intervals, 25.0
    lift = KITE.lift_force(v)
    ratio = np.linspace(1.0, 1.6, N)
    one = KiteOcp(replace(prm, horizon=ocp.step, intervals=1))

    def ocp_one_par(speed):         # a_offset (0.3 m/s^2 at v) goes with v^2 as well
        return one.parameters(speed, L0, KITE.lift_force(speed), KITE.mass, KITE.psi_max,
                              0.004, 0.3 * (speed / v) ** 2)
    rng = np.random.default_rng(11)
    abar = lm.accel_bound(lift, KITE.mass, KITE.psi_max)
    for _ in range(3):
        x0 = np.array([rng.uniform(-20, 20), rng.uniform(-0.8, 0.8)]
                      + [rng.uniform(-0.5, 0.5) * abar] * ((tau > 0) + (w_c > 0)))
        u = rng.uniform(-0.3, 0.3, N) * abar
        ev = ocp.evaluate(x0, u, ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max, 0.004,
                                                0.3, ratio))
        x, J = x0, 0.0
        for k in range(N):
            step = one.evaluate(x, u[k:k + 1], ocp_one_par(v * ratio[k]))
            np.testing.assert_allclose(ev.states[k + 1], step.states[1], rtol=1e-10,
                                       atol=1e-10)
            J += step.objective - (_terminal(one, step.states[1], ocp_one_par(v * ratio[k]))
                                   if k < N - 1 else 0.0)
            x = step.states[1]
        assert ev.objective == pytest.approx(J, rel=1e-8)
    # a constant ratio s: the same OCP as at speed v s with lift F s^2
    s = 1.3
    x0 = np.array([8.0, 0.3] + [0.2 * abar] * ((tau > 0) + (w_c > 0)))
    scaled = ocp.parameters(v, L0, lift, KITE.mass, KITE.psi_max, 0.004, 0.3, s)
    direct = ocp.parameters(v * s, L0, KITE.lift_force(v * s), KITE.mass, KITE.psi_max,
                            0.004, 0.3 * s * s)
    zeros = np.zeros(N)
    a = ocp.solve(OcpRequest(x0, scaled, ocp.evaluate(x0, zeros, scaled).states, zeros))
    b = ocp.solve(OcpRequest(x0, direct, ocp.evaluate(x0, zeros, direct).states, zeros))
    assert a.success and b.success
    assert ocp.evaluate(x0, zeros, scaled).objective == pytest.approx(
        ocp.evaluate(x0, zeros, direct).objective, rel=1e-10)
    assert a.objective == pytest.approx(b.objective, rel=1e-6)
    np.testing.assert_allclose(a.controls, b.controls, atol=1e-4 * abar)
