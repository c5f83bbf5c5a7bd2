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
The guidance law K_GL: its formulas, guards, symmetry, and its closed loop with the plant.

Closed-loop runs simulate whole grids of kites at once (the core is vectorised).
"""

from dataclasses import replace
import functools
import math
from pathlib import Path

from hypothesis import assume, given, settings, strategies as st
from kite_mpc import local_model as lm
from kite_mpc.guidance import (GuidanceLaw, GuidanceParams, invariant_level,
                               s1_boundary_rate, s1_exit_distance)
from kite_mpc.path import (from_cartesian, local_basis, make_path, PathParams, to_cartesian)
from kite_mpc.plant import KitePlant, PlantParams, simulate_guidance
from kite_mpc.tracking import PathTracker
import numpy as np
import pytest

KITE = lm.KiteParams()
GP = GuidanceParams(lookahead=15.0)   # the L0 these property tests were designed for
L0 = GP.lookahead
R = 200.0
EIGHT = make_path(PathParams(), R)
CIRCLE = make_path(PathParams(shape='great_circle'), R)
SHIPPED_CSV = Path(__file__).resolve().parents[1] / 'config' / 'paths' / \
    'ocp_like_figure_eight.csv'


@functools.lru_cache(maxsize=None)
def _great_circle(radius):
    return make_path(PathParams(shape='great_circle'), radius)


def _law(path, params=GP):
    return GuidanceLaw(path, KITE, params, path.radius)


def kite_state(path, s, d, eta, speed, lookahead=L0):
    """Return (phi, beta, phi_dot, beta_dot) beside s at d whose velocity is eta off L1."""
    phi, beta, _ = path.offset_point(s, d)
    k = to_cartesian(phi, beta)
    target = path.point_xyz(np.asarray(s) + lookahead)
    w = target - np.sum(target * k, axis=-1, keepdims=True) * k
    east, north, _ = local_basis(phi, beta)
    chi = np.arctan2(np.sum(w * east, -1), np.sum(w * north, -1)) - eta   # eta: CCW
    r = path.radius
    return phi, beta, speed * np.sin(chi) / (r * np.cos(beta)), speed * np.cos(chi) / r


def kite_state_eta2(path, s, d, eta2, speed):
    """Return (phi, beta, phi_dot, beta_dot) beside s at d heading eta2 off the path."""
    phi, beta, chi_par = path.offset_point(s, d)
    chi = chi_par - eta2
    r = path.radius
    return phi, beta, speed * np.sin(chi) / (r * np.cos(beta)), speed * np.cos(chi) / r


# ------------------------------------------------------------------ the formulas


@given(st.floats(-60.0, 60.0), st.floats(-3.1, 3.1), st.floats(5.0, 45.0))
@settings(max_examples=40, deadline=None)
def test_law_is_the_local_model_on_a_great_circle_in_the_flat_limit(d, eta2, v):
    path = _great_circle(1e5)
    out = _law(path).compute(*kite_state_eta2(path, 0.0, d, eta2, v))
    lift = KITE.lift_force(v)
    assert out.valid and out.reason == ''
    assert out.d == pytest.approx(d, abs=1e-6)
    assert out.eta2 == pytest.approx(eta2, abs=1e-6)
    assert out.speed == pytest.approx(v, rel=1e-9) and out.lift == pytest.approx(lift)
    eta = float(lm.eta_from_eta2(d, eta2, L0))
    if abs(abs(eta) - math.pi) > 1e-3:
        assert out.eta == pytest.approx(eta, abs=1e-5)
        assert out.roll == pytest.approx(
            float(lm.guidance_roll(d, eta2, v, L0, lift, KITE.mass, KITE.psi_max)), abs=1e-5)
        assert out.a_s == pytest.approx(float(
            lm.guidance_accel(d, eta2, v, L0, lift, KITE.mass, KITE.psi_max)), abs=1e-4)
    assert out.L1 == pytest.approx(math.hypot(d, L0), rel=1e-9)
    assert out.eta_bar == pytest.approx(
        float(lm.eta_bar(out.L1, v, lift, KITE.mass, KITE.psi_max)), rel=1e-9)
    if abs(abs(out.eta) - out.eta_bar) > 1e-5:
        assert out.region == lm.region(out.eta, out.eta_bar)


def test_defaults_leave_s2_and_s3_non_trivial_near_the_path():
    lift = KITE.lift_force(25.0)
    eb = float(lm.eta_bar(L0, 25.0, lift, KITE.mass, KITE.psi_max))
    assert math.radians(20) < eb < math.radians(60)    # on the path: S1 = |eta| <= eta_bar


@pytest.mark.parametrize('path, d', [(CIRCLE, -30.0), (CIRCLE, -8.0), (CIRCLE, 0.0),
                                     (CIRCLE, 25.0), (EIGHT, -9.0), (EIGHT, 0.0),
                                     (EIGHT, 4.0)])
def test_continuous_k_gl_is_continuous_across_s1_s2_s3_and_within_psi_max(path, d):
    # (on the eight |d| stays within the reacquisition distance: farther out the
    # closest point itself can switch between parts of the path as the heading turns)
    eta = np.linspace(-math.pi + 1e-9, math.pi - 1e-9, 2001)
    law = _law(path, replace(GP, saturation='continuous'))
    out = law.compute(*kite_state(path, np.full(eta.shape, 60.0), d, eta, 25.0))
    assert np.all(out.valid)
    assert np.allclose(out.eta, eta, atol=1e-9)
    assert np.all(np.abs(out.roll) <= KITE.psi_max + 1e-12)
    assert set(np.unique(out.region)) >= {1, 2, 3}
    # no jump except where S2 and S3 meet at eta = +-pi (eq. 7: +psi_max vs -psi_max),
    # which is the wrap from the last sample back to the first
    jumps = np.abs(np.diff(out.roll))
    assert np.max(jumps) < 0.03
    assert out.roll[-1] > 0.0 > out.roll[0]
    assert out.roll[-1] == pytest.approx(-out.roll[0], abs=1e-6)
    # at the S1 boundary the roll reaches +-psi_max when eta_bar < pi/2, and eq. (11)
    # keeps it continuous also when eta_bar = pi/2 (eq. 7's psi_max would jump there)
    for side in (1.0, -1.0):
        i = np.argmin(np.abs(out.eta - side * out.eta_bar))
        edge = lm.roll_from_accel(side * 2.0 * 25.0 ** 2 / out.L1[i]
                                  * math.sin(out.eta_bar[i]), out.lift[i], KITE.mass,
                                  KITE.psi_max)
        assert out.roll[i] == pytest.approx(edge, abs=0.01)
        if out.eta_bar[i] < 0.5 * math.pi - 1e-6:
            assert abs(out.roll[i]) == pytest.approx(KITE.psi_max, abs=0.01)
        else:
            assert abs(out.roll[i]) < KITE.psi_max - 0.01


@pytest.mark.parametrize('path, d', [(CIRCLE, -30.0), (CIRCLE, -8.0), (CIRCLE, 0.0),
                                     (CIRCLE, 25.0), (EIGHT, -9.0), (EIGHT, 4.0)])
def test_published_k_gl_gives_full_roll_in_s2_and_s3(path, d):
    # eq. (7) as printed: +psi_max in S2, -psi_max in S3, eq. (3) in S1; it equals the
    # continuous form except where eta_bar = pi/2 (|d| large), where it jumps at pi/2
    eta = np.linspace(-math.pi + 1e-9, math.pi - 1e-9, 2001)
    state = kite_state(path, np.full(eta.shape, 60.0), d, eta, 25.0)
    out = _law(path).compute(*state)
    cont = _law(path, replace(GP, saturation='continuous')).compute(*state)
    assert GP.saturation == 'published'
    assert np.all(out.valid)
    s2, s3, s1 = out.region == 2, out.region == 3, out.region == 1
    assert s2.any() and s3.any()
    assert np.allclose(out.roll[s2], KITE.psi_max, atol=1e-12)
    assert np.allclose(out.roll[s3], -KITE.psi_max, atol=1e-12)
    assert np.array_equal(out.roll[s1], cont.roll[s1])
    wide = out.eta_bar >= 0.5 * math.pi - 1e-9
    differs = ~np.isclose(out.roll, cont.roll, atol=1e-12)
    assert np.all(wide[differs])          # they differ only where eta_bar = pi/2
    assert differs.any() == bool(np.any(wide & ~s1))


def test_saturation_must_be_known():
    with pytest.raises(ValueError, match='saturation'):
        _law(CIRCLE, replace(GP, saturation='clipped'))


@given(st.floats(0.0, 1.0), st.floats(-80.0, 80.0), st.floats(-math.pi, math.pi),
       st.floats(2.0, 80.0))
@settings(max_examples=60, deadline=None)
def test_k_gl_never_exceeds_psi_max_on_the_figure_of_eight(frac, d, eta, v):
    state = kite_state(EIGHT, frac * EIGHT.length, d, eta, v)
    assume(0.0 < state[1] < 0.5 * math.pi)         # above ground
    out = _law(EIGHT).compute(*state)
    assert out.valid
    assert abs(out.roll) <= KITE.psi_max + 1e-12
    assert abs(out.a_s) <= lm.accel_bound(out.lift, KITE.mass, KITE.psi_max) * (1 + 1e-9)


def _mirror_great_circle(phi, beta, phi_dot, beta_dot, path):
    """Reflect a kite state in the plane of a great-circle path (d -> -d, eta -> -eta)."""
    n = np.cross(path.point_xyz(0.0), path.tangent_xyz(0.0))
    m = np.eye(3) - 2.0 * np.outer(n, n)
    r = path.radius
    east, north, _ = local_basis(phi, beta)
    vel = east * (r * math.cos(beta) * phi_dot) + north * (r * beta_dot)
    k2, v2 = m @ to_cartesian(phi, beta), m @ vel
    phi2, beta2 = from_cartesian(k2)
    e2, n2, _ = local_basis(phi2, beta2)
    return float(phi2), float(beta2), float(v2 @ e2) / (r * math.cos(beta2)), \
        float(v2 @ n2) / r


@given(st.floats(0.0, 1.0), st.floats(-60.0, 60.0), st.floats(-3.1, 3.1),
       st.floats(5.0, 40.0))
@settings(max_examples=40, deadline=None)
def test_k_gl_is_odd_under_mirroring(frac, d, eta, v):
    # great circle mirrored in its own plane
    state = kite_state(CIRCLE, 0.2 * frac * R, d, eta, v)
    a = _law(CIRCLE).compute(*map(float, state))
    b = _law(CIRCLE).compute(*_mirror_great_circle(*map(float, state), CIRCLE))
    for key, tol in (('d', 1e-7), ('eta', 1e-7), ('eta2', 1e-7), ('roll', 1e-7),
                     ('a_s', 1e-7 * v * v)):
        assert getattr(b, key) == pytest.approx(-getattr(a, key), abs=tol), key
    # the figure-of-eight centred at phi = 0 is its own mirror image (y -> -y),
    # direction of travel included: mirroring maps K_GL to -K_GL
    phi, beta, phi_dot, beta_dot = map(float, kite_state(EIGHT, frac * EIGHT.length,
                                                         0.15 * d, eta, v))
    a = _law(EIGHT).compute(phi, beta, phi_dot, beta_dot)
    b = _law(EIGHT).compute(-phi, beta, -phi_dot, beta_dot)
    assert b.roll == pytest.approx(-a.roll, abs=1e-7)
    assert b.d == pytest.approx(-a.d, abs=1e-7)


def test_curvature_feed_forward_asks_the_acceleration_the_bend_needs():
    # on the path, along it: eta is half the angle the path turns within L0, so
    # a_s = 2 v^2 / L0 sin(eta) ~ v^2 x (curvature averaged over the look-ahead
    # with weights 2 (L0 - sigma) / L0^2). A left bend (kappa > 0) needs a < 0.
    v = 25.0
    s = np.linspace(0.0, EIGHT.length, 200, endpoint=False)
    out = _law(EIGHT).compute(*kite_state_eta2(EIGHT, s, 0.0, 0.0, v))
    sigma = np.linspace(0.0, L0, 301)
    w = 2.0 * (L0 - sigma) / L0 ** 2
    kappa_avg = np.trapezoid(w * EIGHT.curvature(s[:, None] + sigma), sigma, axis=1)
    need = -v ** 2 * kappa_avg
    bent = np.abs(kappa_avg) > 0.01
    assert np.sum(bent) > 20
    assert np.allclose(out.a_s[bent], need[bent], rtol=0.05)
    assert np.all(np.sign(out.a_s[bent]) == -np.sign(EIGHT.curvature(s[bent])))


# ---------------------------------------------------------------------- the guards


@pytest.mark.parametrize('which', range(4))
@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf])
def test_non_finite_input_gives_invalid_zero_roll_without_raising(which, bad):
    state = [0.0, 0.45, 0.1, 0.05]
    state[which] = bad
    out = _law(EIGHT).compute(*state)
    assert out.valid is False and out.reason == 'non_finite_input'
    assert out.roll == 0.0 and out.region == 0
    for key in ('d', 'eta', 'eta2', 'L1', 'a_s', 'eta_bar', 'speed', 'lift', 's_q'):
        assert getattr(out, key) == 0.0
    # in an array only the bad kite is refused
    batch = [np.array([0.0, 0.0]), np.array([0.45, 0.45]), np.array([0.1, 0.1]),
             np.array([0.05, 0.05])]
    batch[which][1] = bad
    out = _law(EIGHT).compute(*batch)
    assert out.valid.tolist() == [True, False]
    assert out.reason.tolist() == ['', 'non_finite_input'] and out.roll[1] == 0.0


@pytest.mark.parametrize('phi_dot, beta_dot', [(0.0, 0.0), (1e-3, 0.0), (0.0, -4e-3)])
def test_speed_below_min_speed_is_not_evaluated(phi_dot, beta_dot):
    out = _law(EIGHT).compute(0.0, 0.45, phi_dot, beta_dot)
    assert out.valid is False and out.reason == 'speed_too_low' and out.roll == 0.0


@pytest.mark.parametrize('beta', [0.0, -0.1, 0.5 * math.pi, 2.0])
def test_elevation_outside_the_kite_domain_is_refused(beta):
    out = _law(EIGHT).compute(0.0, beta, 0.1, 0.0)
    assert out.valid is False and out.reason == 'outside_domain' and out.roll == 0.0


@given(st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=4, max_size=4))
@settings(max_examples=80, deadline=None)
def test_any_input_gives_finite_output_and_never_raises(values):
    out = _law(EIGHT).compute(*values)
    for key in ('d', 'eta', 'eta2', 'L1', 'a_s', 'eta_bar', 'roll', 'speed', 'lift', 's_q'):
        assert math.isfinite(getattr(out, key)), key
    assert abs(out.roll) <= KITE.psi_max
    assert isinstance(out.reason, str) and (out.reason == '') == out.valid


def test_arrays_of_kites_give_what_single_kites_give():
    s = np.linspace(0.0, EIGHT.length, 25, endpoint=False)
    d = np.linspace(-40.0, 40.0, 25)
    eta = np.linspace(-3.0, 3.0, 25)
    state = kite_state(EIGHT, s, d, eta, 25.0)
    batch = _law(EIGHT).compute(*state)
    for i in range(0, 25, 4):
        one = _law(EIGHT).compute(*(float(x[i]) for x in state))
        assert one.roll == pytest.approx(batch.roll[i], abs=1e-12)
        assert one.d == pytest.approx(batch.d[i], abs=1e-9)
        assert one.region == batch.region[i]


def test_law_refuses_a_path_made_for_another_tether():
    with pytest.raises(ValueError, match='tether'):
        GuidanceLaw(EIGHT, KITE, GP, 250.0)


# ------------------------------------------------------------- closed loop: theory


def _fly(path, state, duration, period, fidelity='paper', speed=25.0, record_from=0.0,
         seed=0, step=0.01, params=GP):
    """Fly K_GL from kite states (phi, beta, chi) arrays; return the record."""
    plant = KitePlant(PlantParams(tether_length=path.radius, fidelity=fidelity, speed=speed,
                                  step_size=min(step, period), seed=seed), KITE)
    plant.reset(*state)
    monitor = _law(path, params) if fidelity == 'realistic' else None
    return simulate_guidance(plant, _law(path, params), duration, period, monitor,
                             record_from), plant


def _s1_grid(n_d=7, n_eta=7, d_max=40.0, frac=0.95, v=25.0):
    d, e = np.meshgrid(np.linspace(-d_max, d_max, n_d), np.linspace(-frac, frac, n_eta))
    d, e = d.ravel(), e.ravel()
    eb = lm.eta_bar(np.hypot(d, L0), v, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    return d, e * eb


def _start(path, s0, d, eta2):
    phi, beta, chi_par = path.offset_point(np.full(np.shape(d), s0), d)
    return phi, beta, chi_par - eta2


def test_lyapunov_rate_along_k_gl_is_the_papers_and_not_positive_in_s1():
    # flat limit (r = 10 km) of the great circle, 2 ms sampling: Vdot by finite
    # differences of V(d, eta2) measured in the plant
    path, v, dt = _great_circle(1e4), 25.0, 0.002
    d0, eta0 = _s1_grid()
    rec, _ = _fly(path, _start(path, 0.0, d0, eta0 - np.arctan(d0 / L0)), 1.0, dt)
    d, e2, region = rec['d'], rec['eta2'], rec['region']
    V = lm.lyapunov(d, e2, v, L0)
    vdot_fd = (V[2:] - V[:-2]) / (2.0 * dt)
    dm, e2m = d[1:-1], e2[1:-1]
    vdot = lm.lyapunov_rate_s1(dm, e2m, v, L0)
    s1 = (region[:-2] == 1) & (region[1:-1] == 1) & (region[2:] == 1)
    assert np.mean(s1) > 0.9
    k = 2.0 * v ** 3 / np.hypot(dm, L0)
    tol = 0.01 * k * np.abs(np.sin(e2m)) + 1e-6 * k     # zero-order hold over 2 ms
    assert np.all(np.abs(vdot_fd - vdot)[s1] <= tol[s1])
    assert np.all(vdot_fd[s1] <= tol[s1])
    assert np.min(vdot_fd[s1]) < -0.3 * np.max(k)       # a real decrease was measured


def test_on_a_200_m_sphere_the_lyapunov_rate_has_the_parallels_curvature_term():
    # On the sphere eta2' = -a/v - (v/r) tan(d/r) cos(eta2) (the parallels of a great
    # circle bend towards it) and the law's eta is the spherical one, so
    # Vdot = Vdot_paper - (v^3/r) tan(d/r) sin(eta2) cos^2(eta2)
    #        - (2 v^3/L1) sin(eta2) cos(eta2) (sin(eta) - sin(eta_flat)).
    path, v, dt = CIRCLE, 25.0, 0.002
    d0, eta0 = _s1_grid(d_max=80.0)
    rec, _ = _fly(path, _start(path, -0.2 * R, d0, eta0 - np.arctan(d0 / L0)), 1.0, dt)
    d, e2, eta, region = rec['d'], rec['eta2'], rec['eta'], rec['region']
    V = lm.lyapunov(d, e2, v, L0)
    vdot_fd = (V[2:] - V[:-2]) / (2.0 * dt)
    dm, e2m, etam = d[1:-1], e2[1:-1], eta[1:-1]
    L1 = np.hypot(dm, L0)
    sphere = -(v ** 3 / R) * np.tan(dm / R) * np.sin(e2m) * np.cos(e2m) ** 2 \
        - (2 * v ** 3 / L1) * np.sin(e2m) * np.cos(e2m) * (
            np.sin(etam) - np.sin(lm.eta_from_eta2(dm, e2m, L0)))
    vdot = lm.lyapunov_rate_s1(dm, e2m, v, L0) + sphere
    s1 = (region[:-2] == 1) & (region[1:-1] == 1) & (region[2:] == 1)
    k = 2.0 * v ** 3 / L1
    tol = 0.01 * k * np.abs(np.sin(e2m)) + 1e-6 * k
    assert np.all(np.abs(vdot_fd - vdot)[s1] <= tol[s1])
    # ... and the term matters: the flat formula alone misses the tolerance, and V
    # can even grow a little inside S1 on a 200 m sphere
    flat_error = np.abs(vdot_fd - lm.lyapunov_rate_s1(dm, e2m, v, L0))
    assert np.any(flat_error[s1] > 3.0 * tol[s1])
    assert np.max(vdot_fd[s1]) > 1.0


def test_s1_boundary_moves_as_derived_so_s1_is_not_invariant_for_every_d():
    # d/dt(|eta| - eta_bar) on the boundary, measured in the plant over a short step
    # (flat limit), equals s1_boundary_rate: it is positive in a band of d where
    # eta and d have opposite signs, so the paper's "S1 is invariant" fails there.
    path, v, h = _great_circle(1e4), 25.0, 1e-4
    d = np.concatenate([np.linspace(-40.0, 40.0, 33), np.linspace(-40.0, 40.0, 33)])
    side = np.repeat([1.0, -1.0], 33)
    eb = lm.eta_bar(np.hypot(d, L0), v, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    state = _start(path, 0.0, d, side * eb * (1 - 1e-9) - np.arctan(d / L0))
    # eq. (11)'s law: on the boundary where eta_bar = pi/2 the published eq. (7) jumps
    # to full roll, and the state sits on the boundary to within rounding
    rec, _ = _fly(path, state, 2 * h, h, params=replace(GP, saturation='continuous'))
    gap = np.abs(rec['eta']) - rec['eta_bar']
    rate_fd = (gap[2] - gap[0]) / (2 * h)
    rate = s1_boundary_rate(d, side, v, KITE, L0)
    assert np.allclose(rate_fd, rate, rtol=0.02, atol=0.01)
    leaving = rate > 0.0
    assert np.any(leaving)
    d_star = s1_exit_distance(KITE, L0)
    assert np.all(np.abs(d[leaving]) > d_star)
    assert np.all(np.sign(d[leaving]) == -side[leaving])


def test_sublevel_set_of_v_inside_s1_is_invariant():
    # {x in S1 : V(x) < V*} with V* = v^2 ln(1 + d*^2/L0^2) (guidance.invariant_level)
    v = 25.0
    path = _great_circle(1000.0)
    d, eta = _s1_grid(n_d=9, n_eta=9, d_max=12.0, frac=1.0 - 1e-3)
    eta2 = eta - np.arctan(d / L0)
    keep = lm.lyapunov(d, eta2, v, L0) < 0.95 * invariant_level(KITE, L0, v)
    assert np.sum(keep) > 30
    rec, _ = _fly(path, _start(path, -0.2 * 1000.0, d[keep], eta2[keep]), 5.0, 0.01)
    assert np.all(rec['valid'])
    assert np.all(rec['region'] == 1)


def test_state_that_leaves_s1_in_the_band_comes_back_and_converges():
    v = 25.0
    path = _great_circle(1000.0)
    d = np.array([-18.0, -15.0, 15.0, 18.0])
    eb = lm.eta_bar(np.hypot(d, L0), v, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    eta = -np.sign(d) * eb * (1 - 1e-6)
    rec, _ = _fly(path, _start(path, -200.0, d, eta - np.arctan(d / L0)), 6.0, 0.01)
    region, t = rec['region'], rec['time']
    assert np.all(np.any(region != 1, axis=0))           # each one leaves S1 ...
    for i in range(len(d)):
        outside = t[region[:, i] != 1]
        assert outside.max() < 1.0                        # ... and is back within 1 s
    assert np.all(np.abs(rec['d'][-1]) < 0.01)


def test_from_s2_and_s3_the_state_enters_s1_within_4_seconds():
    v = 25.0
    path = _great_circle(1000.0)
    d, e = np.meshgrid(np.linspace(-60.0, 60.0, 9), np.linspace(-1.0, 1.0, 10))
    d, e = d.ravel(), e.ravel()
    eb = lm.eta_bar(np.hypot(d, L0), v, KITE.lift_force(v), KITE.mass, KITE.psi_max)
    # eta in S2 = (eta_bar, pi] and S3 = (-pi, -eta_bar), spread over each
    eta = np.sign(e) * (eb + (math.pi - eb) * (0.02 + 0.98 * np.abs(e)))
    eta = np.where(eta > math.pi, math.pi, eta)
    # (measured: at most 3.0 s, from d = -60 m flying straight away from R)
    rec, _ = _fly(path, _start(path, -200.0, d, eta - np.arctan(d / L0)), 4.0, 0.01)
    assert np.all(rec['region'][0] != 1)
    assert np.all(np.any(rec['region'] == 1, axis=0))


# ------------------------------------------------------ closed loop: convergence


GRID_D = np.array([-4.0, -2.0, -0.7, 0.0, 0.7, 2.0, 4.0]) * L0     # |d| up to 4 L0
GRID_ETA = np.radians(np.arange(-150, 181, 30))                   # all of (-pi, pi]
PAPER_PERIOD = 0.05                                               # [s]


@functools.lru_cache(maxsize=None)
def _grid_run(shape, fidelity):
    """Fly the (d, eta) grid (K_GL at 20 Hz paper, 40 Hz realistic); return (record, plant)."""
    path = _great_circle(1000.0) if shape == 'great_circle' else EIGHT
    s0 = -300.0 if shape == 'great_circle' else 0.0   # eight: start at the crossing
    d, eta = (x.ravel() for x in np.meshgrid(GRID_D, GRID_ETA))
    state = _start(path, s0, d, eta - np.arctan(d / L0))
    if fidelity == 'paper':
        rec, plant = _fly(path, state, 30.0, PAPER_PERIOD, step=PAPER_PERIOD)
    else:
        rec, plant = _fly(path, state, 25.0, 0.025, 'realistic', record_from=20.0, seed=3,
                          step=0.025)
    return rec, plant


@pytest.mark.parametrize('shape', ['great_circle', 'lemniscate'])
def test_converges_from_all_of_s_in_the_paper_plant_within_15_s(shape):
    # |d| < 1 m and |eta2| < 0.05 from t = 15 s to the end (30 s) for every grid state
    rec, plant = _grid_run(shape, 'paper')
    late = rec['time'] >= 15.0
    assert np.all(rec['valid'])
    assert np.all(np.abs(rec['d'][late]) < 1.0)
    assert np.all(np.abs(rec['eta2'][late]) < 0.05)
    assert not np.any(plant.at_edge)


@pytest.mark.parametrize('shape', ['great_circle', 'lemniscate'])
def test_converges_from_all_of_s_in_the_realistic_plant_within_20_s(shape):
    # With 0.3 m / 0.3 m/s measurement noise, 10 % gusts and a 0.25 s roll lag the
    # TRUE errors jitter: |eta2| < 0.05 at every instant is too tight (single peaks
    # reach ~0.05). Criterion: RMS over the window 20-25 s of the true d below 1 m
    # and of the true eta2 below 0.05 rad, and no |d| above 2 m.
    rec, plant = _grid_run(shape, 'realistic')
    rms_d = np.sqrt(np.mean(rec['d'] ** 2, axis=0))
    rms_eta2 = np.sqrt(np.mean(rec['eta2'] ** 2, axis=0))
    assert np.all(rec['valid'])
    assert np.max(rms_d) < 1.0 and np.max(rms_eta2) < 0.05
    assert np.max(np.abs(rec['d'])) < 2.0
    assert not np.any(plant.at_edge)


def test_follows_the_figure_of_eight_through_both_crossings():
    # after convergence every kite flies more than a lap, Q moving steadily forward
    # (no jump to the other branch at the crossings) and |d| < 1 m throughout
    rec, _ = _grid_run('lemniscate', 'paper')
    late = rec['time'] >= 12.0
    step = EIGHT.wrap_s(np.diff(rec['s_q'][late], axis=0))
    assert np.all(step > 0.0) and np.all(step < 2.0 * 25.0 * PAPER_PERIOD)
    assert np.all(np.sum(step, axis=0) > EIGHT.length)
    assert np.all(np.abs(rec['d'][late]) < 1.0)


def test_flying_off_the_path_through_the_crossing_keeps_d_where_a_naive_projection_flips():
    # start 10 m before the crossing, 6 m to either side, parallel to the path
    d0 = np.array([6.0, -6.0])
    plant = KitePlant(PlantParams(speed=25.0), KITE)
    plant.reset(*_start(EIGHT, -10.0, d0, np.zeros(2)))
    law = _law(EIGHT)
    d_law, d_naive, s_law = [], [], []
    for _ in range(50):                                 # 1 s: through the crossing
        m = plant.measure()
        out = law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot)
        naive = PathTracker(EIGHT, GP.reacquire_distance).project(m.phi, m.beta)
        d_law.append(out.d)
        s_law.append(out.s_q)
        d_naive.append(naive.d)
        plant.advance(out.roll, 0.02)
    d_law, d_naive = np.array(d_law), np.array(d_naive)
    assert np.all(np.sign(d_law) == np.sign(d0))
    assert np.max(np.abs(np.diff(d_law, axis=0))) < 25.0 * 0.02
    assert np.all(np.abs(EIGHT.wrap_s(np.diff(np.array(s_law), axis=0))) < 1.0)
    flips = np.sign(d_naive) != np.sign(d0)
    assert np.all(np.any(flips, axis=0))


def test_follows_the_shipped_ocp_like_path():
    path = make_path(PathParams(shape='csv', csv_file=str(SHIPPED_CSV)), R)
    rec, _ = _fly(path, _start(path, 30.0, np.array([10.0, -10.0]), np.array([0.5, -0.5])),
                  30.0, 0.05, step=0.05)
    late = rec['time'] >= 12.0
    assert np.all(np.abs(rec['d'][late]) < 1.0)
    assert np.all(np.abs(rec['eta2'][late]) < 0.05)


def test_one_kite_takes_the_scalar_path_and_equals_the_array_path(monkeypatch):
    # a kite weaving about the eight, with states the law refuses mixed in
    s = np.arange(0.0, 1.5 * EIGHT.length, 0.9)
    phi, beta, heading = EIGHT.offset_point(s, 8.0 * np.sin(s / 19.0))
    speed = 25.0 + 5.0 * np.sin(s / 13.0)
    heading = heading + 0.3 * np.sin(s / 11.0)
    phi_dot = speed * np.sin(heading) / (R * np.cos(beta))
    beta_dot = speed * np.cos(heading) / R
    phi_dot[7::50], beta_dot[7::50] = 0.0, 0.0          # speed_too_low
    beta[23::60] = -0.1                                  # outside_domain
    phi[41::70] = math.nan                               # non_finite_input
    array, scalar = GuidanceLaw(EIGHT, KITE, GP, R), GuidanceLaw(EIGHT, KITE, GP, R)
    reference = [array.compute(*(x[i:i + 1] for x in (phi, beta, phi_dot, beta_dot)))
                 for i in range(len(s))]
    vectorised, calls = scalar._compute, []
    monkeypatch.setattr(scalar, '_compute', lambda *a: calls.append(1) or vectorised(*a))
    for i, ref in enumerate(reference):
        out = scalar.compute(phi[i], beta[i], phi_dot[i], beta_dot[i])
        assert (out.valid, out.reason, out.region) == (bool(ref.valid[0]), str(ref.reason[0]),
                                                       int(ref.region[0])), i
        for name in ('d', 'eta', 'eta2', 'L1', 'a_s', 'eta_bar', 'roll', 'speed', 'lift',
                     's_q', 'phi_q', 'beta_q', 'phi_r', 'beta_r', 'curvature'):
            value = getattr(out, name)
            assert isinstance(value, float)
            assert value == pytest.approx(float(getattr(ref, name)[0]), rel=1e-12, abs=1e-9), \
                (i, name)
    refused = np.sum([not r.valid[0] for r in reference])
    assert refused >= 6 and len(calls) == refused + 1   # + the first (global) projection
