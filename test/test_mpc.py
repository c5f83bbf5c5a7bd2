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

"""MpcController: acceptance (notes §1.6), every fallback reason, deadline, warm start."""

from dataclasses import replace
import math
import sys
import threading
import time

import numpy as np
import pytest
from test_ocp import flyable_curvature, numpy_rollout

from kite_mpc import local_model as lm
from kite_mpc.local_model import chord_terms
from kite_mpc.mpc import FallbackReason, MpcController, MpcParams
from kite_mpc.ocp import KiteOcp, OcpSolution

KITE = lm.KiteParams()
L0 = 20.0            # [m] config/kite_mpc.yaml
DELTA = 0.05         # [s]
BUDGET = 2.0         # [s] generous: only the deadline tests are about time
#: the shipped MPC with the paper's cost pair and model (no dead time, no rate limit:
#: test_model_options.py tests those)
PARAMS = replace(MpcParams(), cost='lyapunov', dead_time=0.0, rate_limit=False)


@pytest.fixture(scope='module')
def controller():
    """Return the shipped MpcController with the paper's cost, built once for the module."""
    ctrl = MpcController(PARAMS, KITE, L0, DELTA)
    yield ctrl
    ctrl.close()


class Scripted:
    """A solve_fn for tests: delegates to the real solver, then tampers with the answer."""

    def __init__(self, real=None, tamper=None, hang=None, raises=None):
        self.real, self.tamper, self.hang, self.raises = real, tamper, hang, raises
        self.requests = []
        self.release = threading.Event()

    def __call__(self, request):
        self.requests.append(request)
        if self.raises is not None:
            raise self.raises
        if self.hang is not None:
            self.release.wait(self.hang)
        sol = self.real(request) if self.real is not None else OcpSolution(
            controls=np.zeros(len(request.guess_controls)), states=request.guess_states,
            success=True, status='scripted', iterations=0, objective=0.0)
        return self.tamper(request, sol) if self.tamper is not None else sol


def scripted_controller(**kwargs):
    """Return a small controller (N = 10) whose solver is a Scripted around the real one."""
    prm = replace(PARAMS, intervals=10)
    script = Scripted(**kwargs)
    ctrl = MpcController(prm, KITE, L0, DELTA, solve_fn=script)
    if script.real is None and 'real' not in kwargs:
        script.real = ctrl.ocp.solve
    return ctrl, script


def wait_until_idle(ctrl, timeout):
    """Wait up to ``timeout`` [s] for the controller's worker to finish a (late) solve."""
    t_end = time.monotonic() + timeout
    while ctrl.busy and time.monotonic() < t_end:
        time.sleep(0.001)


def random_states(n, seed):
    """Return (d, eta2, v) uniformly in S: |d| <= 3 L0, eta2 in (-pi, pi], v in [15, 35]."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(-3.0, 3.0, n) * L0, rng.uniform(-math.pi, math.pi, n),
            rng.uniform(15.0, 35.0, n))


def assert_valid(result, kite=KITE):
    """Check the invariants every result satisfies, whatever happened."""
    assert math.isfinite(result.roll) and abs(result.roll) <= kite.psi_max + 1e-12
    assert result.law in ('mpc', 'guidance')
    assert (result.reason is None) == (result.law == 'mpc')
    assert result.reason is None or isinstance(result.reason, FallbackReason)
    assert result.step_time >= 0.0


def test_accepted_command_never_worse_than_guidance_and_never_negative_500_states(controller):
    d, eta2, v = random_states(500, seed=11)
    results = []
    for i in range(d.size):
        controller.reset()                               # cold solves from the u = 0 guess
        results.append(controller.step(d[i], eta2[i], v[i], KITE.lift_force(v[i]), BUDGET))
    for r in results:
        assert_valid(r)
    sent = np.array([r.law == 'mpc' for r in results])
    assert sent.mean() > 0.85                              # the check is not vacuous
    J = np.array([r.objective for r in results])
    Jb = np.array([r.baseline_objective for r in results])
    assert np.all(J[sent] <= Jb[sent]) and np.all(J[sent] >= 0.0)
    assert np.mean(1.0 - J[sent] / Jb[sent]) > 0.2        # and the MPC does improve
    # independent re-evaluation, vectorised, with local_model's exact law and cost
    x0 = np.stack([d, lm.wrap_angle(eta2)], axis=1)
    h, M = controller.ocp.step, PARAMS.rk4_substeps
    controls = np.stack([r.controls for r in results])
    _, J_np = numpy_rollout(x0, controls, v, L0, h, M)
    _, Jb_np = numpy_rollout(x0, np.zeros_like(controls), v, L0, h, M)
    np.testing.assert_allclose(Jb_np, Jb, rtol=1e-9)
    np.testing.assert_allclose(J_np[sent], J[sent], rtol=1e-9)
    assert np.all(J_np[sent] <= Jb_np[sent] * (1.0 + 1e-12))
    # what went out: the MPC's a_s + u as a roll, or exactly K_GL
    lift = KITE.lift_force(v)
    K_GL = lm.guidance_roll(x0[:, 0], x0[:, 1], v, L0, lift, KITE.mass, KITE.psi_max)
    roll = np.array([r.roll for r in results])
    np.testing.assert_allclose([r.guidance_roll for r in results], K_GL, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(roll[~sent], K_GL[~sent])
    accel = np.array([r.accel for r in results])
    np.testing.assert_allclose(roll, np.arcsin(KITE.mass * accel / lift), atol=1e-12)


def test_straight_path_and_the_straight_guidance_accel_change_nothing(controller):
    d, eta2, v = random_states(40, seed=21)
    for i in range(d.size):
        lift = KITE.lift_force(v[i])
        a_s = lm.guidance_accel(d[i], lm.wrap_angle(eta2[i]), v[i], L0, lift, KITE.mass,
                                KITE.psi_max)
        controller.reset()
        a = controller.step(d[i], eta2[i], v[i], lift, BUDGET)
        controller.reset()
        b = controller.step(d[i], eta2[i], v[i], lift, BUDGET, curvature=0.0,
                            guidance_accel=a_s)
        assert (a.roll, a.law, a.reason, a.guidance_roll, a.accel, a.iterations) == \
            (b.roll, b.law, b.reason, b.guidance_roll, b.accel, b.iterations)
        assert a.baseline_objective == b.baseline_objective
        np.testing.assert_array_equal(a.predicted, b.predicted)
        np.testing.assert_array_equal(a.controls, b.controls)


def random_curved_steps(controller, n, seed, profile=False):
    """Return the inputs and results of n cold steps with curvature and a sphere law's a_s."""
    rng = np.random.default_rng(seed)
    d, eta2, v = random_states(n, seed)
    N = controller.intervals
    # constant, or varying linearly between two flyable values over the horizon
    kappa = np.linspace(flyable_curvature(rng, n), flyable_curvature(rng, n), N, axis=1) \
        if profile else np.repeat(flyable_curvature(rng, n)[:, None], N, axis=1)
    # within half the radius of curvature (the closest point Q exists only inside it)
    d = d / (3.0 * L0) * np.minimum(3.0 * L0, 0.5 / np.max(np.abs(kappa), axis=1))
    lift = KITE.lift_force(v)
    abar = lm.accel_bound(lift, KITE.mass, KITE.psi_max)
    published = np.empty(n)
    results = []
    for i in range(n):
        model = lm.guidance_accel(d[i], float(lm.wrap_angle(eta2[i])), v[i], L0, lift[i],
                                  KITE.mass, KITE.psi_max, chord=chord_terms(kappa[i, 0] * L0))
        # the sphere's law differs from the circle model by a residual (here up to 0.2 abar)
        published[i] = np.clip(model + rng.uniform(-0.2, 0.2) * abar[i], -abar[i], abar[i])
        controller.reset()
        results.append(controller.step(d[i], eta2[i], v[i], lift[i], BUDGET,
                                       curvature=kappa[i] if profile else kappa[i, 0],
                                       guidance_accel=published[i]))
    return (d, eta2, v, kappa, published), results


def test_guidance_roll_and_fallback_are_the_published_k_gl_on_curved_paths(controller):
    (d, eta2, v, kappa, published), results = random_curved_steps(controller, 60, seed=31)
    lift = KITE.lift_force(v)
    want = lm.roll_from_accel(published, lift, KITE.mass, KITE.psi_max)
    for i, r in enumerate(results):
        assert_valid(r)
        assert r.guidance_roll == want[i]
        if r.law == 'guidance':
            assert r.roll == want[i] and r.accel == published[i]
        # u = 0 at x0 is the published K_GL: the first interval of the baseline applies it
        x0 = np.array([d[i], lm.wrap_angle(eta2[i])])
        par = controller.ocp.parameters(v[i], L0, lift[i], KITE.mass, KITE.psi_max, kappa[i],
                                        published[i] - lm.guidance_accel(
                                            x0[0], x0[1], v[i], L0, lift[i], KITE.mass,
                                            KITE.psi_max, chord=chord_terms(kappa[i, 0] * L0)))
        base = controller.ocp.evaluate(x0, np.zeros(controller.intervals), par)
        assert base.objective == r.baseline_objective
        assert base.accel == pytest.approx(published[i], abs=1e-12 * abs(published[i]) + 1e-12)


@pytest.mark.parametrize('profile', [False, True])
def test_accepted_command_never_worse_than_guidance_on_curved_paths(controller, profile):
    (d, eta2, v, kappa, published), results = random_curved_steps(controller, 150, seed=41,
                                                                  profile=profile)
    sent = np.array([r.law == 'mpc' for r in results])
    # the rest is mostly INFEASIBLE: S1 out of reach within T when flying away from a tight
    # turn, or a + u beyond U between the nodes by more than bound_tolerance (0.02 here)
    assert sent.mean() > 0.65
    J = np.array([r.objective for r in results])
    Jb = np.array([r.baseline_objective for r in results])
    assert np.all(J[sent] <= Jb[sent]) and np.all(J[sent] >= 0.0)
    # independent re-evaluation with test_ocp's numpy Frenet model
    lift = KITE.lift_force(v)
    x0 = np.stack([d, lm.wrap_angle(eta2)], axis=1)
    offset = np.array([published[i] - lm.guidance_accel(
        x0[i, 0], x0[i, 1], v[i], L0, lift[i], KITE.mass, KITE.psi_max,
        chord=chord_terms(kappa[i, 0] * L0)) for i in range(d.size)])
    controls = np.stack([r.controls for r in results])
    h, M = controller.ocp.step, PARAMS.rk4_substeps
    _, J_np = numpy_rollout(x0, controls, v, L0, h, M, kappa, offset)
    _, Jb_np = numpy_rollout(x0, np.zeros_like(controls), v, L0, h, M, kappa, offset)
    np.testing.assert_allclose(Jb_np, Jb, rtol=1e-9)
    assert np.all(J_np[sent] <= Jb_np[sent] * (1.0 + 1e-9))


@pytest.mark.parametrize('curvature', [math.nan, math.inf, np.zeros(3), 'x', 1.0])
def test_unusable_curvature_sends_the_published_k_gl(controller, curvature):
    # 1.0 [1/m]: the path turns 20 rad within L0, beyond the model's envelope
    lift = KITE.lift_force(25.0)
    r = controller.step(10.0, 0.2, 25.0, lift, BUDGET, curvature=curvature,
                        guidance_accel=-12.0)
    assert r.reason is FallbackReason.NON_FINITE
    k_gl = lm.roll_from_accel(-12.0, lift, KITE.mass, KITE.psi_max)
    assert r.roll == r.guidance_roll == k_gl
    assert_valid(r)


def test_non_finite_guidance_accel_flies_wings_level(controller):
    r = controller.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET, curvature=0.01,
                        guidance_accel=math.nan)
    assert r.reason is FallbackReason.NON_FINITE and r.roll == 0.0
    assert_valid(r)


def test_u0_rollout_is_the_prediction_when_the_guidance_law_goes_out():
    ctrl, _ = scripted_controller(raises=RuntimeError('solver exploded'))
    try:
        r = ctrl.step(30.0, 0.5, 25.0, KITE.lift_force(25.0), BUDGET)
        ev = ctrl.ocp.evaluate(np.array([30.0, 0.5]), np.zeros(10),
                               ctrl.ocp.parameters(25.0, L0, KITE.lift_force(25.0),
                                                   KITE.mass, KITE.psi_max))
        np.testing.assert_array_equal(r.predicted, ev.states)
        assert r.baseline_objective == ev.objective and math.isnan(r.objective)
    finally:
        ctrl.close()


def test_tiny_budget_falls_back_late_with_the_guidance_roll(controller):
    controller.reset()
    r = controller.step(25.0, 0.3, 25.0, KITE.lift_force(25.0), 1e-6)
    assert r.reason is FallbackReason.LATE and r.law == 'guidance'
    assert r.roll == lm.guidance_roll(25.0, 0.3, 25.0, L0, KITE.lift_force(25.0), KITE.mass,
                                      KITE.psi_max)
    assert_valid(r)


def test_solver_that_raises_falls_back_exception():
    ctrl, _ = scripted_controller(raises=RuntimeError('solver exploded'))
    try:
        r = ctrl.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET)
        assert r.reason is FallbackReason.EXCEPTION
        assert_valid(r)
    finally:
        ctrl.close()


@pytest.mark.wallclock     # wall-clock bounds: a host stall can break one try
def test_hung_solver_is_late_and_the_next_steps_still_answer_in_time():
    ctrl, script = scripted_controller(hang=30.0)
    lift = KITE.lift_force(25.0)
    try:
        budget = 0.02
        t = time.perf_counter()
        r1 = ctrl.step(10.0, 0.2, 25.0, lift, budget)
        assert time.perf_counter() - t < budget + 0.03     # slack: a loaded 2-core machine
        assert r1.reason is FallbackReason.LATE and ctrl.busy
        t = time.perf_counter()
        r2 = ctrl.step(10.5, 0.2, 25.0, lift, budget)      # worker still busy: no 2nd solve
        assert time.perf_counter() - t < budget
        assert r2.reason is FallbackReason.LATE and len(script.requests) == 1
        assert_valid(r1)
        assert_valid(r2)
        script.hang = None
        script.release.set()                                # the hung solve finishes late
        wait_until_idle(ctrl, 10.0)
        r3 = ctrl.step(11.0, 0.2, 25.0, lift, BUDGET)
        assert r3.law == 'mpc', r3.reason
        # the late answer was not used for control, but it warm-started this solve
        late = script.requests[0]
        assert len(script.requests) == 2
        assert not np.array_equal(script.requests[1].guess_controls, np.zeros(10))
        assert late.x0[0] == 10.0
    finally:
        ctrl.close()


def test_late_answer_of_the_real_solver_is_read_out_by_the_next_step_as_its_warm_start():
    # the Python worker runs only ocp.run; the caller loads and unloads the solver's buffers
    ctrl = MpcController(replace(PARAMS, native_handoff=False), KITE, L0, DELTA)
    ocp, loaded = ctrl.ocp, []
    real_run, real_load = ocp.run, ocp.load
    ocp.run = lambda: (time.sleep(0.1), real_run())
    ocp.load = lambda request: (loaded.append(request), real_load(request))
    lift = KITE.lift_force(25.0)
    try:
        r1 = ctrl.step(10.0, 0.2, 25.0, lift, 0.02)
        assert r1.reason is FallbackReason.LATE and ctrl.busy and len(loaded) == 1
        wait_until_idle(ctrl, 10.0)
        ocp.run = real_run
        r2 = ctrl.step(10.0, 0.2, 25.0, lift, BUDGET)
        assert r2.law == 'mpc', r2.reason
        assert len(loaded) == 2 and not np.array_equal(loaded[1].guess_controls,
                                                       np.zeros(ctrl.intervals))
        cold = MpcController(PARAMS, KITE, L0, DELTA)
        try:
            fresh = cold.step(10.0, 0.2, 25.0, lift, BUDGET)   # same state, no warm start
        finally:
            cold.close()
        assert fresh.law == 'mpc'
        assert r2.objective == pytest.approx(fresh.objective, rel=1e-2, abs=1e-6)
    finally:
        ctrl.close()


@pytest.mark.wallclock     # wall-clock bounds: a host stall can break one try
@pytest.mark.parametrize('spin', [0.0, 0.005, 1.0])
def test_waiting_for_the_worker_spins_then_blocks_and_never_overruns_the_timeout(spin):
    from kite_mpc.workers import Job as _Job
    job = _Job(None, 1, 1, None, None)
    t = time.perf_counter()
    assert not job.wait(0.03, spin)                          # nobody finishes it
    assert 0.03 <= time.perf_counter() - t < 0.03 + 0.02
    for delay in (0.002, 0.015):                             # during and after the spin
        job = _Job(None, 1, 1, None, None)
        timer = threading.Timer(delay, job.finish)
        timer.start()
        t = time.perf_counter()
        assert job.wait(1.0, spin)
        assert time.perf_counter() - t < delay + 0.05
        timer.join()
    assert _Job(None, 1, 1, None, None).wait(0.0, spin) is False


@pytest.mark.parametrize('state', [(math.nan, 0.1, 25.0), (10.0, math.inf, 25.0),
                                   (10.0, 0.1, 0.0), (10.0, 0.1, -3.0)])
def test_non_finite_or_non_physical_state_falls_back_non_finite(controller, state):
    d, eta2, v = state
    r = controller.step(d, eta2, v, KITE.lift_force(25.0), BUDGET)
    assert r.reason is FallbackReason.NON_FINITE and r.roll == 0.0
    assert_valid(r)


def test_solver_returning_nan_falls_back_non_finite():
    ctrl, _ = scripted_controller(tamper=lambda req, sol: replace(
        sol, controls=np.full_like(sol.controls, math.nan)))
    try:
        r = ctrl.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET)
        assert r.reason is FallbackReason.NON_FINITE
        assert_valid(r)
    finally:
        ctrl.close()


def test_slow_kite_flying_away_cannot_reach_S1_in_the_horizon_falls_back_infeasible(
        controller):
    # at 8 m/s full roll turns 0.65 rad/s: 1.3 rad in T = 2 s, short of the 2.1 rad needed
    v, d, eta2 = 8.0, 0.0, math.pi - 0.05
    controller.reset()
    r = controller.step(d, eta2, v, KITE.lift_force(v), BUDGET)
    assert r.reason is FallbackReason.INFEASIBLE
    base = controller.ocp.evaluate(np.array([d, eta2]), np.zeros(controller.intervals),
                                   controller.ocp.parameters(v, L0, KITE.lift_force(v),
                                                             KITE.mass, KITE.psi_max))
    assert not base.terminal_in_s1(0.0)
    assert_valid(r)


def test_answer_outside_U_falls_back_infeasible():
    ctrl, _ = scripted_controller(tamper=lambda req, sol: replace(
        sol, controls=np.full_like(sol.controls, 3.0 * lm.accel_bound(
            req.parameters[2], req.parameters[3], req.parameters[4]))))
    try:
        r = ctrl.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET)
        assert r.reason is FallbackReason.INFEASIBLE
    finally:
        ctrl.close()


def test_worse_answer_claiming_success_falls_back_not_better():
    # a mild steady right turn on top of K_GL: within U, ends in S1, but costs more
    def worse(req, sol):
        return replace(sol, controls=np.full_like(sol.controls, 1.0), success=True)

    ctrl, _ = scripted_controller(tamper=worse)
    try:
        x0 = np.array([10.0, 0.2])
        par = ctrl.ocp.parameters(25.0, L0, KITE.lift_force(25.0), KITE.mass, KITE.psi_max)
        ev = ctrl.ocp.evaluate(x0, np.ones(10), par)
        base = ctrl.ocp.evaluate(x0, np.zeros(10), par)
        assert ev.terminal_in_s1(0.0) and np.max(np.abs(ev.accel_ratio)) <= 1.0
        assert ev.objective > base.objective
        r = ctrl.step(x0[0], x0[1], 25.0, KITE.lift_force(25.0), BUDGET)
        assert r.reason is FallbackReason.NOT_BETTER
        assert r.roll == r.guidance_roll
    finally:
        ctrl.close()


def test_good_answer_without_solver_success_falls_back_solver_failed():
    ctrl, _ = scripted_controller(tamper=lambda req, sol: replace(sol, success=False,
                                                                  status='Maximum_Iterations'))
    try:
        r = ctrl.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET)
        assert r.reason is FallbackReason.SOLVER_FAILED
    finally:
        ctrl.close()


@pytest.mark.parametrize('args', [(None, 0.1, 25.0, 4000.0, 0.03), ('x', 0.1, 25.0, 4000.0, 0.03),
                                  (10.0, 0.1, 25.0, math.nan, 0.03),
                                  (10.0, 0.1, 25.0, 4000.0, math.nan),
                                  (10.0, 0.1, 25.0, 4000.0, -1.0),
                                  (1e300, 0.1, 25.0, 4000.0, 0.03),
                                  (10.0, 1e9, 25.0, 4000.0, 0.03),
                                  (10.0, 0.1, 1e-3, 4000.0, 0.03),
                                  (10.0, 0.1, 25.0, 1e-9, 0.03)])
def test_step_never_raises_whatever_it_is_given(controller, args):
    assert_valid(controller.step(*args))
    # and it never leaves a solver spinning on nonsense: a valid state's solve may run late
    # (a host stall past the 30 ms budget), but it ends
    wait_until_idle(controller, 5.0)
    assert not controller.busy


def test_solver_returning_nonsense_objects_falls_back_without_raising():
    for junk in (None, 'ok', OcpSolution(controls=np.zeros(3), states=np.zeros((2, 2)),
                                         success=True, status='', iterations=1,
                                         objective=0.0)):
        ctrl, _ = scripted_controller(tamper=lambda req, sol, junk=junk: junk)
        try:
            r = ctrl.step(10.0, 0.2, 25.0, KITE.lift_force(25.0), BUDGET)
            assert r.reason is FallbackReason.EXCEPTION
            assert_valid(r)
        finally:
            ctrl.close()


def closed_loop(ctrl, steps, d=40.0, eta2=0.8, v=25.0):
    """Fly the local model (eq. 10) with the applied acceleration held over delta."""
    lift = KITE.lift_force(v)
    out = []
    for _ in range(steps):
        r = ctrl.step(d, eta2, v, lift, BUDGET)
        out.append(r)
        for _ in range(10):
            d, eta2 = d + v * math.sin(eta2) * DELTA / 10, eta2 - r.accel / v * DELTA / 10
        eta2 = float(lm.wrap_angle(eta2))
    return out, (d, eta2)


def test_same_inputs_give_the_same_outputs_after_reset(controller):
    controller.reset()
    a, _ = closed_loop(controller, 15)
    controller.reset()
    b, _ = closed_loop(controller, 15)
    assert sum(r.law == 'mpc' for r in a) >= 12
    for x, y in zip(a, b):
        assert (x.roll, x.law, x.reason, x.iterations) == (y.roll, y.law, y.reason, y.iterations)
        assert x.objective == y.objective or (math.isnan(x.objective) and math.isnan(y.objective))
        np.testing.assert_array_equal(x.predicted, y.predicted)


def test_closed_loop_converges_to_the_path_and_beats_the_guidance_law(controller):
    controller.reset()
    results, (d, eta2) = closed_loop(controller, 80)
    assert sum(r.law == 'mpc' for r in results) >= 0.9 * len(results)
    assert abs(d) < 25.0 and abs(eta2) < 0.5
    assert all(r.objective <= r.baseline_objective for r in results if r.law == 'mpc')


def test_next_solve_starts_from_the_shifted_previous_solution():
    ctrl, script = scripted_controller()
    try:
        lift = KITE.lift_force(25.0)
        # eta = 0.4 + atan(1.5) in S1 (0.6 would be just past pi/2, where eq. (7) jumps to
        # full roll and the solver's model ramps to it: that answer may be rejected)
        r1 = ctrl.step(30.0, 0.4, 25.0, lift, BUDGET)
        assert r1.law == 'mpc'
        ctrl.step(30.0, 0.4, 25.0, lift, BUDGET)
        # h = T / N = 0.2 s, delta = 0.05 s: each new interval averages 3/4 and 1/4 of the
        # old ones it overlaps (u = 0 past the old horizon)
        u = np.concatenate([r1.controls, [0.0]])
        np.testing.assert_allclose(script.requests[1].guess_controls,
                                   0.75 * u[:-1] + 0.25 * u[1:], rtol=1e-12)
    finally:
        ctrl.close()


@pytest.mark.parametrize('solver', ['ipopt', 'sqpmethod'])
def test_other_solvers_run_the_same_step(solver):
    ctrl = MpcController(replace(PARAMS, solver=solver, intervals=10), KITE, L0, DELTA)
    try:
        d, eta2, v = random_states(20, seed=5)
        results = [ctrl.step(d[i], eta2[i], v[i], KITE.lift_force(v[i]), BUDGET)
                   for i in range(d.size)]
        for r in results:
            assert_valid(r)
            assert r.law == 'guidance' or 0.0 <= r.objective <= r.baseline_objective
        assert sum(r.law == 'mpc' for r in results) >= 14
    finally:
        ctrl.close()


def test_quadratic_cost_controller_is_accepted_only_when_no_worse():
    ctrl = MpcController(replace(PARAMS, cost='quadratic', intervals=10), KITE, L0, DELTA)
    try:
        d, eta2, v = random_states(40, seed=9)
        results = []
        for i in range(d.size):
            ctrl.reset()
            results.append(ctrl.step(d[i], eta2[i], v[i], KITE.lift_force(v[i]), BUDGET))
        sent = [r for r in results if r.law == 'mpc']
        assert len(sent) >= 30
        assert all(0.0 <= r.objective <= r.baseline_objective for r in sent)
    finally:
        ctrl.close()


def test_controller_lowers_the_switch_interval(controller):
    assert sys.getswitchinterval() == pytest.approx(PARAMS.switch_interval)


def test_scalar_roll_and_model_accel_equal_the_numpy_law_on_random_states():
    # the per-tick float forms (eqs. 1, 3, 11) are the array forms' numbers, bit for bit
    from kite_mpc.local_model import roll_from_accel
    rng = np.random.default_rng(21)

    def arr(x):
        return np.array([x])
    for _ in range(2000):
        v = rng.uniform(5.0, 40.0)
        lift = KITE.lift_force(v)
        d, eta2 = rng.uniform(-5.0, 5.0) * L0, rng.uniform(-4.0, 4.0)
        a = rng.uniform(-2.0, 2.0) * lm.accel_bound(lift, KITE.mass, KITE.psi_max)
        assert roll_from_accel(a, lift, KITE.mass, KITE.psi_max) == float(
            lm.roll_from_accel(arr(a), arr(lift), KITE.mass, KITE.psi_max)[0])
        assert lm.guidance_accel(d, eta2, v, L0, lift, KITE.mass, KITE.psi_max) == float(
            lm.guidance_accel(arr(d), arr(eta2), arr(v), L0, arr(lift), KITE.mass,
                              KITE.psi_max)[0])
    assert roll_from_accel(math.nan, 1.0, 1.0, 0.3) == float(
        lm.roll_from_accel(arr(math.nan), arr(1.0), 1.0, 0.3)[0])


def test_scalar_wrap_angle_is_the_numpy_one_bit_for_bit():
    from kite_mpc.local_model import wrap_angle
    rng = np.random.default_rng(22)
    edges = [0.0, -0.0, math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 2 * math.pi, 1e-300,
             -1e-300, 1e6, -1e6, math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0)]
    for a in edges + list(rng.uniform(-50.0, 50.0, 5000)):
        w = wrap_angle(float(a))
        assert w == float(lm.wrap_angle(np.array([a]))[0]) and -math.pi < w <= math.pi, a


def test_scalar_and_array_curvature_give_the_same_step(controller):
    lift = KITE.lift_force(25.0)
    out = []
    for kappa in (0.004, np.float64(0.004), [0.004], np.full(PARAMS.intervals, 0.004)):
        controller.reset()
        out.append(controller.step(12.0, 0.3, 25.0, lift, BUDGET, curvature=kappa))
    for r in out[1:]:
        assert (r.roll, r.law, r.iterations) == (out[0].roll, out[0].law, out[0].iterations)
        np.testing.assert_array_equal(r.controls, out[0].controls)


def test_real_time_iteration_sends_a_checked_iterate_that_the_converged_mode_refuses():
    # one solver iteration per tick: a cold hard state does not converge in one, so the
    # converged mode falls back (SOLVER_FAILED) while rti sends the iterate if it passes
    # the exact checks (a)-(d); ticks after it continue from it and converge on the way
    shipped = MpcParams()
    one = replace(shipped, max_iterations=1)
    rti = replace(shipped, iteration_mode='rti', rti_iterations=1)
    assert KiteOcp(rti)._solver_options()['fatrop']['max_iter'] == 1
    lift = KITE.lift_force(25.0)
    with MpcController(one, KITE, L0, DELTA) as a, MpcController(rti, KITE, L0, DELTA) as b:
        states = [(15.0, 0.4), (-30.0, 1.0), (8.0, -0.6), (40.0, 2.0)]
        refused = sent = 0
        for d, eta2 in states:
            a.reset()
            b.reset()
            ra, rb = a.step(d, eta2, 25.0, lift, BUDGET), b.step(d, eta2, 25.0, lift, BUDGET)
            refused += ra.reason == FallbackReason.SOLVER_FAILED
            assert rb.reason != FallbackReason.SOLVER_FAILED
            if rb.law == 'mpc':
                sent += 1
                assert rb.iterations == ra.iterations and rb.objective <= rb.baseline_objective
        assert refused >= 2 and sent >= 2, (refused, sent)
        # a closed loop on the local model: every command sent still passes (d)
        d, eta2 = 15.0, 0.4
        b.reset()
        for _ in range(40):
            r = b.step(d, eta2, 25.0, lift, BUDGET)
            assert r.law == 'guidance' or r.objective <= r.baseline_objective
            for _ in range(10):
                d += 0.005 * 25.0 * math.sin(eta2)
                eta2 -= 0.005 * r.accel / 25.0
        assert abs(d) < 15.0


def test_iteration_mode_is_checked():
    with pytest.raises(ValueError):
        MpcParams(iteration_mode='sometimes')
    with pytest.raises(ValueError):
        MpcParams(rti_iterations=0)


def test_roll_lag_model_starts_from_the_roll_the_sent_commands_give():
    prm = replace(MpcParams(), roll_lag=0.25, roll_rate_weight=0.1, dead_time=0.0,
                  rate_limit=False)
    lift = KITE.lift_force(25.0)
    with MpcController(prm, KITE, L0, DELTA) as ctrl:
        assert ctrl.ocp.nx == 3
        first = ctrl.step(10.0, 0.3, 25.0, lift, BUDGET)
        assert first.predicted.shape == (PARAMS.intervals + 1, 2)
        # the first step assumes the roll settled on K_GL: as if that roll were measured
        ctrl.reset()
        told = ctrl.step(10.0, 0.3, 25.0, lift, BUDGET, actual_roll=first.guidance_roll)
        assert told.baseline_objective == pytest.approx(first.baseline_objective, rel=1e-12)
        # a roll far from K_GL changes what the u = 0 rollout predicts
        ctrl.reset()
        other = ctrl.step(10.0, 0.3, 25.0, lift, BUDGET, actual_roll=-KITE.psi_max)
        assert other.baseline_objective != pytest.approx(first.baseline_objective, rel=1e-3)
        # after commands are sent, the next step's actual roll is the lagged one: the
        # baseline then matches the one told that roll explicitly
        ctrl.reset()
        r1 = ctrl.step(10.0, 0.3, 25.0, lift, BUDGET, actual_roll=0.0)
        r2 = ctrl.step(9.0, 0.25, 25.0, lift, BUDGET)
        lagged = r1.roll * (1.0 - math.exp(-DELTA / 0.25))
        ctrl.reset()
        ctrl.step(10.0, 0.3, 25.0, lift, BUDGET, actual_roll=0.0)
        r2_told = ctrl.step(9.0, 0.25, 25.0, lift, BUDGET, actual_roll=lagged)
        assert r2.baseline_objective == pytest.approx(r2_told.baseline_objective, rel=1e-9)
        for r in (first, told, other, r1, r2):
            assert r.law == 'guidance' or r.objective <= r.baseline_objective


def test_command_rate_cost_starts_from_the_last_command_this_controller_returned():
    prm = replace(MpcParams(), command_rate_weight=0.5, jit=False,   # no compile needed
                  dead_time=0.0, rate_limit=False)
    lift = KITE.lift_force(25.0)
    with MpcController(prm, KITE, L0, DELTA) as ctrl:
        assert ctrl.ocp.nx == 3
        # the first step has no last command: K_GL's, so the u = 0 rollout's first step
        # costs nothing, and it equals the plain OCP's plus the later steps of K_GL
        first = ctrl.step(10.0, 0.3, 25.0, lift, BUDGET)
        x = [10.0, 0.3, lift * math.sin(first.guidance_roll) / KITE.mass]
        par = ctrl.ocp.parameters(25.0, L0, lift, KITE.mass, KITE.psi_max)
        zeros = np.zeros(ctrl.intervals)
        assert first.baseline_objective == pytest.approx(
            ctrl.ocp.evaluate(np.array(x), zeros, par).objective, rel=1e-12)
        # the next step starts from the command the first returned
        second = ctrl.step(9.5, 0.28, 25.0, lift, BUDGET)
        x = [9.5, 0.28, lift * math.sin(first.roll) / KITE.mass]
        assert second.baseline_objective == pytest.approx(
            ctrl.ocp.evaluate(np.array(x), zeros, par).objective, rel=1e-12)
        assert first.law == 'mpc' and first.roll != pytest.approx(first.guidance_roll)
        # reset forgets it
        ctrl.reset()
        again = ctrl.step(10.0, 0.3, 25.0, lift, BUDGET)
        assert again.baseline_objective == pytest.approx(first.baseline_objective, rel=1e-12)
