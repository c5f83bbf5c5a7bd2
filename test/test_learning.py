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

"""The lap-indexed residual learner (issue 31, kite_mpc/residual.py)."""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc import local_model as lm, residual
from kite_mpc.evaluation import scenarios as sc
from kite_mpc.residual import basis, LearningParams, ResidualLearner

DT, V, LENGTH, L0 = 0.05, 20.0, 200.0, 20.0
ABAR = 40.0                                  # [m/s^2] the lift's bound in the synthetic runs


def true_residual(s):
    """Return the synthetic plant's residual [m/s^2] (what the model lacks), periodic."""
    sigma = np.asarray(s) / LENGTH
    return 8.0 * np.sin(2 * np.pi * sigma) + 4.0 * np.cos(4 * np.pi * sigma + 0.5)


def fly_synthetic(learner, seconds, noise=0.0, seed=0, length=LENGTH, residual=None,
                  start=0.0):
    """Feed ``learner`` a kinematic kite turning with the residual; a = K_GL-like feedback."""
    rng = np.random.default_rng(seed)
    residual = true_residual if residual is None else residual
    s, d, eta2 = 0.0, 0.5, 0.05
    for k in range(int(seconds / DT)):
        a = 0.8 * V * eta2 + 0.3 * V * V / L0 * d / L0      # a stabilising turn command
        learner.observe(start + k * DT, s, d, eta2 + noise * rng.standard_normal(), V, a / V,
                        0.0, ABAR, length)
        for _ in range(5):                                  # the plant (Euler, 10 ms)
            r = float(residual(s))
            d += DT / 5 * V * math.sin(eta2)
            eta2 -= DT / 5 * (a + r * math.cos(eta2)) / V
            s = (s + DT / 5 * V * math.cos(eta2)) % length
    return s


def test_basis_is_periodic_and_a_partition():
    for kind, size in (('hat', 12), ('fourier', 9)):
        a, b = basis(kind, size, [0.1, 0.999999]), basis(kind, size, [1.1, -1e-6])
        np.testing.assert_allclose(a, b, atol=1e-4)
    np.testing.assert_allclose(basis('hat', 12, np.linspace(0, 1, 50)).sum(axis=1), 1.0)


@pytest.mark.parametrize('kind,size', [('hat', 40), ('fourier', 11)])
def test_recovers_a_known_periodic_residual(kind, size):
    """Eight laps with eta2 noise of 5 mrad: the profile within 10 % RMS of the truth."""
    learner = ResidualLearner(LearningParams(enabled=True, basis=kind, size=size), DT, L0)
    assert not learner.active
    fly_synthetic(learner, 80.0, noise=0.005)
    assert learner.active and learner.refused == 0
    s = np.linspace(0.0, LENGTH, 400, endpoint=False)
    error = learner.residual_at(s, ABAR) - true_residual(s)
    truth = np.sqrt(np.mean(true_residual(s) ** 2))
    assert np.sqrt(np.mean(error ** 2)) < 0.10 * truth
    info = learner.summary()
    assert info['residual_rms_after'] < 0.5 * info['residual_rms_before']
    assert info['correction_rms'] == pytest.approx(truth, rel=0.15)


def test_refuses_bad_data_and_bounds_the_correction():
    learner = ResidualLearner(LearningParams(enabled=True, max_fraction=0.1), DT, L0)
    fly_synthetic(learner, 40.0)
    theta = learner.accel.theta.copy()
    t = 1000.0
    assert learner.observe(t - 2 * DT, 0.0, 0.0, math.nan, V, 0.0, 0.0, ABAR, LENGTH) == \
        'non_finite'
    assert learner.observe(t - DT, 0.0, 0.0, 2.0, V, 0.0, 0.0, ABAR, LENGTH) == 'not_tracking'
    # a heading jump the learned model does not explain (a glitch): refused
    verdicts = [learner.observe(t + k * DT, 1.0 + V * DT * k, 0.0, 0.5 if k > 5 else 0.0,
                                V, 0.0, 0.0, ABAR, LENGTH) for k in range(12)]
    assert 'outlier' in verdicts
    assert learner.observe(t + 40 * DT, 0.0, 0.0, 0.0, V, 0.0, 0.0, ABAR, LENGTH) == \
        'discontinuity'
    assert learner.refused >= 2
    np.testing.assert_allclose(learner.accel.theta, theta, atol=0.5)   # barely moved
    r = learner.residual_at(np.linspace(0, LENGTH, 100), ABAR)
    assert np.max(np.abs(r)) <= 0.1 * ABAR + 1e-12


def test_drops_on_a_path_change_and_reset():
    learner = ResidualLearner(LearningParams(enabled=True), DT, L0)
    fly_synthetic(learner, 40.0)
    assert learner.active
    learner.observe(0, 0.0, 0.0, 0.0, V, 0.0, 0.0, ABAR, 1.5 * LENGTH)   # another path
    assert not learner.active and learner.accepted == 0
    assert np.all(learner.residual_at([0.0, 50.0], ABAR) == 0.0)
    fly_synthetic(learner, 40.0)
    learner.reset()
    assert not learner.active and learner.accepted == 0


def test_saved_profile_round_trips(tmp_path):
    params = LearningParams(enabled=True)
    learner = ResidualLearner(params, DT, L0)
    fly_synthetic(learner, 40.0)
    learner.save(tmp_path / 'profile.json')
    again = ResidualLearner(params, DT, L0)
    again.load(tmp_path / 'profile.json')
    s = np.linspace(0.0, LENGTH, 57)
    np.testing.assert_array_equal(again.residual_at(s, ABAR), learner.residual_at(s, ABAR))
    np.testing.assert_array_equal(again.speed_at(s), learner.speed_at(s))
    assert again.active and again.path_length == LENGTH
    with pytest.raises(ValueError):
        ResidualLearner(replace(params, size=12), DT, L0).load(tmp_path / 'profile.json')


class _Path:
    """A closed straight path of the synthetic runs: only its length matters (no gravity)."""

    length = LENGTH


def _controller(learning=True, mode='mpc', **changes):
    """Return an MpcController of the shipped config (learning on/off, ``mode``)."""
    from kite_mpc.mpc import MpcController
    setup = sc.load_setup()
    params = replace(setup.mpc, mode=mode, **changes,
                     learning=replace(setup.mpc.learning, enabled=learning))
    return MpcController(params, setup.kite, L0, DT)


def fly_controller(mpc, seconds, every=1, age=0, residual=None):
    """
    Fly ``mpc`` through its public step on the local model with a residual; return RMS d.

    The plant: d' = v sin(eta2), eta2' = -(a + r(s) cos(eta2)) / v on a straight closed
    path, a the roll command acting after the model's dead time.  A state is measured
    every ``every`` ticks (the step ticks on the newest: the same state, the same stamp,
    until the next) and reaches the step ``age`` ticks after its stamp (a link); the
    step's ``state_age`` is its age at the tick.  RMS d of the last 15 s.
    """
    from kite_mpc.mpc_inputs import OnPath
    kite = mpc.kite
    residual = true_residual if residual is None else residual
    lift = kite.lift_force(V)
    delay = int(round(mpc.model.dead_time / DT))
    s, d, eta2, queue, ds = 0.0, 3.0, 0.1, [0.0] * delay, []
    measured = []                                   # (stamp, s, d, eta2), oldest first
    for k in range(int(seconds / DT)):
        if k % every == 0:
            measured.append((k * DT, s, d, eta2))
        ready = [m for m in measured if m[0] <= (k - age) * DT + 1e-9]
        stamp, s_m, d_m, eta2_m = ready[-1] if ready else measured[0]
        result = mpc.step(d_m, eta2_m, V, lift, None, state_age=k * DT - stamp,
                          on_path=OnPath(_Path, s_m, stamp=stamp, curvature=0.0))
        queue.append(result.roll)
        a = float(lm.accel_from_roll(queue.pop(0), lift, kite.mass, kite.psi_max))
        for _ in range(5):
            d += DT / 5 * V * math.sin(eta2)
            eta2 -= DT / 5 * (a + float(residual(s)) * math.cos(eta2)) / V
            s = (s + DT / 5 * V * math.cos(eta2)) % LENGTH
        ds.append(d)
    tail = np.asarray(ds[-int(15.0 / DT):])
    return float(np.sqrt(np.mean(tail ** 2)))


def profile_error(learner, residual=None):
    """Return the RMS error of the learned profile over the path / the truth's RMS."""
    residual = true_residual if residual is None else residual
    grid = np.linspace(0.0, LENGTH, 200, endpoint=False)
    truth = residual(grid)
    learned = basis(learner.params.basis, learner.params.size, grid / LENGTH) \
        @ learner.accel.theta
    return float(np.sqrt(np.mean((learned - truth) ** 2) / np.mean(truth ** 2)))


def test_closed_loop_tracks_better_with_the_learned_residual():
    """The same MPC and plant: the learned term must be used, and halve the error."""
    with _controller(False) as off:
        nominal = fly_controller(off, 45.0)
        assert off.learner is None
    with _controller(True) as on:
        learned = fly_controller(on, 45.0)
        summary = on.learner.summary()
    assert summary['covered'] and summary['applies'] and summary['correction_rms'] > 3.0
    assert learned < 0.5 * nominal, (learned, nominal)


def test_the_nlp_uses_the_learned_residual():
    """On the path, a learned side force: the solver's first commands take it out."""
    from kite_mpc.mpc_inputs import OnPath
    with _controller(True) as mpc:
        fly_synthetic(mpc.learner, 40.0)                 # a learned profile (public learner)
        lift = mpc.kite.lift_force(V)
        abar = lm.accel_bound(lift, mpc.kite.mass, mpc.kite.psi_max)
        assert mpc.learner.applies(abar)
        grid = np.linspace(0.0, LENGTH, 200, endpoint=False)
        s_q = float(grid[np.argmax(true_residual(grid))])   # where r peaks (about 10 m/s^2)
        r = float(mpc.learner.residual_at(s_q + V * mpc.model.dead_time, abar)[0])
        assert r > 5.0
        on = mpc.step(0.0, 0.0, V, lift, None,
                      on_path=OnPath(_Path, s_q, stamp=0.0, curvature=0.0))
        mpc.learner.reset()
        mpc.reset()
        off = mpc.step(0.0, 0.0, V, lift, None,
                       on_path=OnPath(_Path, s_q, stamp=1.0, curvature=0.0))
    assert on.law == 'mpc' and off.law == 'mpc'
    # u (on top of K_GL) cancels the side force r cos(eta2) = r over the first intervals
    shift = float(np.mean(on.controls[:3] - off.controls[:3]))
    assert shift == pytest.approx(-r, rel=0.35), (shift, r)


def test_a_repeated_state_is_learned_once():
    """States at 10 Hz, ticks at 20 Hz: each state learned once, over the time it spans."""
    with _controller(True, mode='guidance') as mpc:
        fly_controller(mpc, 60.0, every=2)
        learner = mpc.learner
        states = 60.0 / (2 * DT)
        assert learner.covered and 0.8 * states < learner.accepted <= states
        assert profile_error(learner) < 0.15, profile_error(learner)


def test_the_sample_is_taken_while_the_worker_solves(monkeypatch):
    """Each step's sample goes to the learner once, while its solve runs (none: before it ends)."""
    import time
    from kite_mpc import step_learning
    from kite_mpc.mpc_inputs import OnPath
    taken, real_take = [], step_learning.StepLearning.take

    def spy(self):
        if self._pending is not None:
            taken.append(controller.busy)        # the solve still running
        real_take(self)
    monkeypatch.setattr(step_learning.StepLearning, 'take', spy)
    for mode, solving in (('mpc', True), ('guidance', False)):
        taken.clear()
        with _controller(True, mode=mode, native_handoff=False) as controller:
            real_run = controller.ocp.run
            controller.ocp.run = lambda: (time.sleep(0.01), real_run())[1]
            lift = controller.kite.lift_force(V)
            verdicts = [controller.step(1.0, 0.05, V, lift, None, on_path=OnPath(
                _Path, V * DT * k, stamp=DT * k, curvature=0.0)).learning for k in range(6)]
        assert taken == [solving] * 6, (mode, taken)
        assert None not in verdicts and verdicts[0] == 'window', verdicts


def test_the_command_window_follows_the_state_age():
    """A state 0.3 s old (a link): the commands regressed are those that acted on it."""
    with _controller(True, mode='guidance') as mpc:
        fly_controller(mpc, 60.0, age=6)
        assert mpc.learner.covered
        assert profile_error(mpc.learner) < 0.1


def test_the_residual_and_gravity_start_where_x0_is():
    """The NLP's residual and gravity profiles from x0's path position (age + dead time)."""
    from kite_mpc.mpc_inputs import OnPath
    from kite_mpc.path import make_path
    from kite_mpc.nodes import parameters as params
    from kite_mpc.prediction_model import gravity_profile, positions_ahead
    values = params.load_layered(params.default_params_file())
    path = make_path(params.path_params(values), values['kite.tether_length'])
    with _controller(True, mode='guidance', gravity=9.81) as mpc:
        mpc.retune(replace(mpc.params, learning=replace(mpc.params.learning, speed=False)))
        fly_synthetic(mpc.learner, 60.0, length=path.length,
                      residual=lambda s: 0.6 * true_residual(np.asarray(s) / path.length
                                                             * LENGTH))
        seen = {}
        parameters = mpc.ocp.parameters

        def spy(*args, **kwargs):
            seen['gravity'], seen['residual'] = args[9], args[10]
            return parameters(*args, **kwargs)
        mpc.ocp.parameters = spy
        lift = mpc.kite.lift_force(V)
        abar = lm.accel_bound(lift, mpc.kite.mass, mpc.kite.psi_max)
        s_q, age = 100.0, 0.5
        for k in range(2):          # the first step has sent nothing yet: x0 is the state
            mpc.step(0.0, 0.0, V, lift, None, state_age=age,
                     on_path=OnPath(path, s_q + V * DT * k, stamp=k * DT))
            mpc.command_sent(0.0)
        s_q += V * DT
        lead = age + mpc.model.dead_time
        assert lead >= 0.5
        speeds, h = np.full(mpc.intervals, V), mpc.ocp.step
        expected = mpc.learner.residual_at(positions_ahead(path.length, s_q, speeds, h, lead),
                                           abar)
        stale = mpc.learner.residual_at(positions_ahead(path.length, s_q, speeds, h,
                                                        mpc.model.dead_time), abar)
        assert np.max(np.abs(expected - stale)) > 0.2
        np.testing.assert_allclose(seen['residual'], expected, rtol=1e-9, atol=1e-9)
        g_sin, g_cos = gravity_profile(path, s_q, speeds, h, 9.81, lead)
        np.testing.assert_allclose(seen['gravity'][0], g_sin, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(seen['gravity'][1], g_cos, rtol=1e-9, atol=1e-9)


def test_a_lasting_change_is_relearned():
    """The residual changes mid-flight (beyond the gate): refused at first, then relearned."""
    learner = ResidualLearner(LearningParams(enabled=True, memory=20.0, gate=1.5), DT, L0)
    fly_synthetic(learner, 40.0)
    assert learner.covered and profile_error(learner) < 0.1

    def changed(s):         # half a lap on: the first harmonic flips, beyond the gate
        return true_residual(np.asarray(s) + 0.5 * LENGTH)
    fly_synthetic(learner, 60.0, residual=changed, start=1000.0)
    assert learner.refused > 0                    # the gate did refuse the change at first
    assert profile_error(learner, changed) < 0.2, profile_error(learner, changed)


def test_what_was_learned_survives_a_rebuild_and_live_settings():
    """Another L0 keeps the profile, another basis drops it, a reset stays reset."""
    from kite_mpc.mpc import MpcController
    with _controller(True, mode='guidance') as old:
        fly_synthetic(old.learner, 40.0)
        theta = old.learner.accel.theta.copy()
        note = old.retune(replace(old.params, learning=replace(old.params.learning, gate=8.0,
                                                               min_samples=5.0)))
        assert note is None and old.learner.params.gate == 8.0 and old.learner.covered
        np.testing.assert_array_equal(old.learner.accel.theta, theta)
        with MpcController(old.params, old.kite, 2.0 * L0, DT) as new:   # guidance.lookahead
            assert new.continue_from(old) is None
            assert new.learner.covered and new.learner.lookahead == 2.0 * L0
            assert new.learner.params.gate == 8.0
            np.testing.assert_allclose(new.learner.accel.theta, theta)
            note = new.retune(replace(new.params, learning=replace(new.params.learning,
                                                                   size=12)))
            assert note and 'dropped' in note and not new.learner.covered
        old.learner.reset()                               # a reset during the rebuild
        with MpcController(old.params, old.kite, L0, DT) as new:
            fly_synthetic(new.learner, 40.0)              # (as if loaded from learning.file)
            assert new.continue_from(old) is None and not new.learner.covered


def test_a_saved_profile_loads_for_a_new_run_and_a_foreign_one_is_refused(tmp_path):
    """learning.file through the public load: the profile, or from scratch with an error."""
    with _controller(True, mode='auto') as first:
        fly_synthetic(first.learner, 40.0)
        assert first.learner.covered
        first.learner.save(tmp_path / 'covered.json')
        theta = first.learner.accel.theta.copy()
    with _controller(True, mode='auto') as again:
        again.load_learned(tmp_path / 'covered.json')
        assert again.learner.covered
        np.testing.assert_allclose(again.learner.accel.theta, theta)
        assert again.monitor.tripped     # K_GL captures with learning on (docs/learning.md)
        (tmp_path / 'other.json').write_text('{"format": 0}')
        with pytest.raises(ValueError):
            again.load_learned(tmp_path / 'other.json')
        assert not again.learner.covered                   # from scratch
    with _controller(False) as off, pytest.raises(ValueError):
        off.load_learned(tmp_path / 'covered.json')


def test_learning_curve_per_lap_and_its_figure(tmp_path):
    from kite_mpc.evaluation.figures import learning_curve_figure
    from kite_mpc.evaluation.metrics import lap_rms
    t = np.arange(0.0, 50.0 + DT / 2, DT)
    d = np.where(t < 20.0, 2.0, 0.5)                         # learned after two laps of 10 s
    lap, laps = lap_rms(t, d, np.full(t.size, V), V * 10.0)
    assert lap == pytest.approx(10.0) and laps.size == 5
    np.testing.assert_allclose(laps, [2.0, 2.0, 0.5, 0.5, 0.5])
    out = learning_curve_figure(tmp_path / 'curve.png', {'learning': [laps, laps]},
                                {'K_GL': [laps * 0 + 2.0]})
    assert (tmp_path / 'curve.png').stat().st_size > 1000 and str(out).endswith('.png')


def test_monitor_compares_like_with_like():
    """A prediction error does not take the MPC away while it tracks better than K_GL did."""
    from kite_mpc.mpc import MpcParams
    from kite_mpc.monitor import ModelMonitor
    params = MpcParams()
    monitor = ModelMonitor(params, L0, DT, params.horizon / params.intervals)

    def fly(seconds, law, d, predicted_eta2):
        tripped_at = None
        for k in range(int(seconds / DT)):
            rows = np.tile([d, predicted_eta2], (params.intervals + 1, 1))
            if monitor.observe(d, 0.0, V, rows, law) and tripped_at is None:
                tripped_at = k * DT
        return tripped_at

    # K_GL's record: 2 m, the model off by 0.4 rad for it too (a kite unlike the model)
    assert fly(25.0, 'guidance', 2.0, 0.4) is None
    assert monitor.tracking_kgl == pytest.approx(2.0 / L0)
    # the MPC tracks to 1 m while its predictions are off by 0.5 rad (> the bound 0.3)
    assert fly(30.0, 'mpc', 1.0, 0.5) is None and monitor.mismatch > monitor.bound
    # then it tracks to 3 m, predicting well: handed back within about one window
    late = fly(30.0, 'mpc', 3.0, 0.0)
    assert late is not None and late <= params.monitor_tracking_window + 1.0
    assert monitor.tripped and monitor.trips == 1
    before = ModelMonitor(replace(params, monitor_tracking=0.0), L0, DT, monitor.step)
    monitor = before                                         # the monitor before: it trips
    assert fly(25.0, 'guidance', 2.0, 0.4) is None and fly(30.0, 'mpc', 1.0, 0.5) is not None


def test_confidence_gate_switches_the_correction_off_in_a_gust():
    """Innovations far above the profile's RMS (a turn it does not explain): correction off."""
    learner = ResidualLearner(LearningParams(enabled=True), DT, L0)
    fly_synthetic(learner, 40.0)
    assert learner.applies(ABAR) and learner.confident
    for k in range(60):       # 3 s of an unexplained 0.2 rad/s turn (a gust), below outliers
        learner.observe(1000.0 + k * DT, V * DT * k, 0.0, 0.01 * k, V, 0.0, 0.0, ABAR, LENGTH)
    assert not learner.confident and not learner.applies(ABAR)
    assert np.all(learner.residual_at([0.0, 50.0], ABAR) == 0.0)
    fly_synthetic(learner, 20.0, start=2000.0)        # flying as learned again: back on
    assert learner.confident and learner.applies(ABAR)


def test_monitor_with_learning_waits_for_the_mpc_tracking_unless_gross():
    """After a return, the ratio test trips at once only if the error is gross or learning off."""
    from kite_mpc.mpc import MpcParams
    from kite_mpc.monitor import GROSS, ModelMonitor

    def flown(learning, offset):
        params = MpcParams(learning=LearningParams(enabled=learning))
        monitor = ModelMonitor(params, L0, DT, params.horizon / params.intervals)
        monitor.tripped = True          # handed over (with learning: the start)
        tripped_at = None
        for k in range(int(30.0 / DT)):  # K_GL 25 s (predicted to 0.05 rad), then the MPC
            law, e = ('guidance', 0.05) if k * DT < 25.0 else ('mpc', offset)
            rows = np.tile([1.0, e], (params.intervals + 1, 1))
            if monitor.observe(1.0, 0.0, V, rows, law) and law == 'mpc':
                tripped_at = k * DT - 25.0
                break
        assert monitor.returns == 1
        return tripped_at

    p = MpcParams()
    known = 0.25 * p.monitor_tracking_window       # the MPC's tracking known (RATIO_MIN_SHARE)
    assert flown(False, 0.05 * 1.3 * p.monitor_ratio) < 0.6 * known   # before: at once
    # learning: waits for the tracking (then it decides: no better than K_GL's here, trips)
    assert flown(True, 0.05 * 1.3 * p.monitor_ratio) >= known - DT
    assert flown(True, 0.05 * 1.3 * GROSS * p.monitor_ratio) < 0.6 * known   # gross: at once


@pytest.mark.parametrize('kind,size', [('hat', 5), ('hat', 20), ('fourier', 21)])
def test_the_profile_at_many_places_and_the_basis_at_one_are_the_basis_matrix(kind, size):
    # the step's fast paths (no basis matrix; one place without arrays) give the same numbers
    rng = np.random.default_rng(size)
    sigma = np.concatenate([rng.uniform(-2.0, 3.0, 400), [0.0, 1.0, 1.0 - 1e-12, 3.0 / size]])
    weights = rng.normal(size=size)
    matrix = residual.basis(kind, size, sigma)
    assert np.allclose(residual.profile(kind, size, sigma, weights), matrix @ weights,
                       rtol=0.0, atol=1e-12)
    for x in sigma[:40].tolist() + [0.0, 1.0, 3.0 / size]:
        assert np.array_equal(residual.basis(kind, size, x), residual.basis(kind, size, [x]))
