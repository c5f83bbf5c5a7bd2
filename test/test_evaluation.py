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
The evaluation tool: metrics against hand-computed values, a small closed loop, figures.

Metrics are checked on synthetic trajectories whose values are worked out by hand in
the comments; the closed-loop tests run short scenarios through the real core.
"""

import csv
import math

import numpy as np
import pytest

from kite_mpc.evaluation import metrics as m
from kite_mpc.evaluation import run_report


def _trajectory(time, d, eta2, roll=None, law=None, reason=None, speed=20.0,
                solve_time=None, step_time=None):
    n = len(time)
    full = np.full(n, math.nan)
    return m.Trajectory(
        time=np.asarray(time, dtype=float), phi=np.zeros(n), beta=np.zeros(n),
        d=np.asarray(d, dtype=float), eta=np.zeros(n), eta2=np.asarray(eta2, dtype=float),
        region=np.ones(n), k_gl=np.zeros(n),
        roll_cmd=np.zeros(n) if roll is None else np.asarray(roll, dtype=float),
        law=np.array(['guidance'] * n if law is None else law, dtype=object),
        reason=np.array([''] * n if reason is None else reason, dtype=object),
        solve_time=full if solve_time is None else np.asarray(solve_time, dtype=float),
        objective=full, baseline_objective=full, speed=np.full(n, speed),
        step_time=None if step_time is None else np.asarray(step_time, dtype=float))


# --- objective ---------------------------------------------------------------------------

def test_objective_on_the_path_and_aligned_is_zero():
    t = np.arange(0.0, 5.0, 0.05)
    assert m.closed_loop_objective(t, 0 * t, 0 * t, 25.0, 40.0) == 0.0


def test_objective_of_constant_heading_error_on_the_path_by_hand():
    # d = 0, eta2 = eta = 0.3 rad, v = 20 m/s, L0 = L1 = 40 m for 2 s:
    # L = 2 v^3 / L1 sin^2(0.3) cos(0.3) = 400 * 0.0873322 * 0.9553365 = 33.3726...
    # V(end) = 1/2 (20 sin 0.3)^2 + 0 = 200 * 0.0873322 = 17.4664...
    t = np.linspace(0.0, 2.0, 41)
    s2 = math.sin(0.3) ** 2
    expected = 2.0 * (2 * 20.0 ** 3 / 40.0) * s2 * math.cos(0.3) + 0.5 * 400.0 * s2
    got = m.closed_loop_objective(t, 0 * t, 0 * t + 0.3, 20.0, 40.0)
    assert got == pytest.approx(expected, rel=1e-12)
    assert got == pytest.approx(84.2117, rel=1e-4)


def test_objective_integrates_by_trapezoid_and_ends_with_lyapunov_of_the_last_tick():
    # Two ticks 0.5 s apart, d = 0, eta2 = 0 then 0.2 rad (v = 10 m/s, L0 = 30 m):
    # J = 0.5 * (0 + 2*1000/30 sin^2 0.2 cos 0.2) * 0.5 + 1/2 (10 sin 0.2)^2
    # L1 = 66.667 * 0.0394695 * 0.9800666 = 2.57884, J = 0.644710 + 1.973475 = 2.618185
    got = m.closed_loop_objective([0.0, 0.5], [0.0, 0.0], [0.0, 0.2], 10.0, 30.0)
    assert got == pytest.approx(2.618185, rel=1e-5)


def test_objective_far_from_the_path_is_the_lyapunov_distance_term():
    # Flying parallel (eta2 = 0) at d = 40 m: L = 0, V = v^2 ln(1 + d^2 / L0^2) = 400 ln 2
    got = m.closed_loop_objective([0.0, 1.0], [40.0, 40.0], [0.0, 0.0], 20.0, 40.0)
    assert got == pytest.approx(400.0 * math.log(2.0), rel=1e-12)


# --- capture -----------------------------------------------------------------------------

def test_capture_time_is_the_start_of_the_first_dwell_long_stay_in_the_tube():
    t = np.arange(0.0, 10.01, 0.5)
    d = np.where(t < 2.0, 10.0, 1.0)
    d[t == 3.5] = 8.0                   # a brief excursion resets the dwell
    eta2 = np.zeros_like(t)
    capture = m.CaptureParams(d_cap=5.0, eta_cap=0.2, dwell=3.0)
    # in the tube from 2.0 to 3.0 (1 s < dwell), out at 3.5, in again from 4.0 on
    assert m.capture_time(t, d, eta2, capture) == pytest.approx(4.0)


def test_capture_needs_the_heading_aligned_too():
    t = np.arange(0.0, 10.01, 0.5)
    d = np.zeros_like(t)
    eta2 = np.where(t < 5.0, 0.5, -0.05)   # on the path but crossing it until t = 5 s
    capture = m.CaptureParams(d_cap=5.0, eta_cap=0.1, dwell=2.0)
    assert m.capture_time(t, d, eta2, capture) == pytest.approx(5.0)


def test_capture_wraps_the_heading_error():
    # eta2 = 2 pi - 0.01 is the same heading as -0.01 rad: aligned.
    t = np.arange(0.0, 4.01, 0.5)
    capture = m.CaptureParams(d_cap=5.0, eta_cap=0.1, dwell=2.0)
    assert m.capture_time(t, 0 * t, 0 * t + 2 * math.pi - 0.01, capture) == 0.0


def test_no_capture_when_the_run_ends_before_the_dwell():
    t = np.arange(0.0, 10.01, 0.5)
    d = np.where(t < 8.0, 20.0, 0.0)       # 2 s in the tube at the end, dwell 3 s
    capture = m.CaptureParams(d_cap=5.0, eta_cap=0.1, dwell=3.0)
    assert math.isnan(m.capture_time(t, d, 0 * t, capture))


def test_run_metrics_by_hand():
    # 0.1 s ticks over 6 s: d = 30 m until t = 1 s, then +2, -2, +2, ... m; eta2 = 0;
    # roll alternating +0.1 / -0.1 rad; MPC command out on 3 ticks of 4, one 'late'.
    t = np.round(np.arange(0.0, 6.0001, 0.1), 10)
    n = t.size                                      # 61 ticks
    d = np.where(t < 1.0, 30.0, np.where(np.arange(n) % 2 == 0, 2.0, -2.0))
    roll = np.where(np.arange(n) % 2 == 0, 0.1, -0.1)
    law = np.array(['guidance' if k % 4 == 3 else 'mpc' for k in range(n)], dtype=object)
    reason = np.array(['late' if k % 4 == 3 else '' for k in range(n)], dtype=object)
    step = np.linspace(0.001, 0.100, n)             # 1 ms ... 100 ms
    tr = _trajectory(t, d, 0 * t, roll=roll, law=law, reason=reason, step_time=step)
    r = m.run_metrics(tr, lookahead=40.0, deadline=0.05,
                      capture=m.CaptureParams(d_cap=5.0, eta_cap=0.1, dwell=3.0))
    assert r.capture_time == pytest.approx(1.0)
    assert r.captured
    assert r.rms_d == pytest.approx(2.0)          # |d| = 2 on every tick after capture
    assert r.max_d == pytest.approx(2.0)
    assert r.rms_roll == pytest.approx(0.1)
    assert r.rms_roll_rate == pytest.approx(0.2 / 0.1)   # every step flips by 0.2 rad
    late_ticks = [k for k in range(n) if k % 4 == 3]     # 3, 7, ..., 59: 15 ticks
    assert r.mpc_share == pytest.approx((n - len(late_ticks)) / n)
    assert dict(r.fallbacks) == {'late': len(late_ticks)}
    assert r.step_median == pytest.approx(0.0505)         # middle of the linspace
    assert r.step_p99 == pytest.approx(0.001 + 0.99 * 0.099)
    # step k is 1 + 1.65 k ms: above 50 ms from k = 30 (50.5 ms) on, 31 of 61 steps
    assert r.late_share == pytest.approx(31 / 61)
    # J: L = 0 (eta2 = 0) so J = V(end) = v^2 ln(1 + d^2 / L0^2) at d = 2 m
    assert r.objective == pytest.approx(400.0 * math.log(1.0 + 4.0 / 1600.0))
    assert r.duration == pytest.approx(6.0)
    assert r.ticks == n


def test_steady_state_window_starts_a_settling_time_after_capture():
    # same run as above: captured at 1 s; with settle = 2 s the window is t >= 3 s, where
    # |d| = 2 m and the roll flips by 0.2 rad every 0.1 s; settle 10 s: nothing left (NaN)
    t = np.round(np.arange(0.0, 6.0001, 0.1), 10)
    n = t.size
    d = np.where(t < 1.0, 30.0, np.where(t < 2.0, 4.0, np.where(np.arange(n) % 2, 1.0, -1.0)))
    roll = np.where(t < 2.5, 0.0, np.where(np.arange(n) % 2 == 0, 0.1, -0.1))
    tr = _trajectory(t, d, 0 * t, roll=roll)
    cap = m.CaptureParams(d_cap=5.0, eta_cap=0.1, dwell=3.0)
    r = m.run_metrics(tr, 40.0, capture=cap, settle=2.0)
    assert r.capture_time == pytest.approx(1.0)
    assert r.steady_rms_d == pytest.approx(1.0)
    assert r.rms_d > 1.5                              # the 4 m second counts there
    assert r.steady_rms_roll_rate == pytest.approx(2.0)
    assert r.rms_roll_rate < 2.0
    late = m.run_metrics(tr, 40.0, capture=cap, settle=10.0)
    assert math.isnan(late.steady_rms_d) and math.isnan(late.steady_rms_roll_rate)
    never = m.run_metrics(_trajectory(t, 0 * t + 30.0, 0 * t), 40.0, capture=cap)
    assert math.isnan(never.steady_rms_d)


def test_metrics_use_the_ground_truth_when_the_simulator_knows_it():
    t = np.arange(0.0, 5.01, 0.5)
    tr = _trajectory(t, 0 * t + 50.0, 0 * t)       # the (noisy) measurement says 50 m off
    tr.d_true = 0 * t + 1.0
    tr.eta2_true = 0 * t
    r = m.run_metrics(tr, 40.0, capture=m.CaptureParams(dwell=1.0))
    assert r.capture_time == 0.0
    assert r.rms_d == pytest.approx(1.0)


def test_guidance_only_run_has_no_mpc_statistics():
    t = np.arange(0.0, 2.01, 0.5)
    r = m.run_metrics(_trajectory(t, 0 * t, 0 * t), 40.0, deadline=0.05)
    assert math.isnan(r.mpc_share) and math.isnan(r.step_median)
    assert r.fallbacks == ()


# --- CSV and run_report ------------------------------------------------------------------

def _write_controller_csv(filename, n=200, dt=0.05):
    """Write a CSV shaped like the ROS controller's record: d decays from 20 m."""
    with open(filename, 'w', newline='') as handle:
        w = csv.writer(handle)
        w.writerow(m.CSV_COLUMNS)
        for k in range(n):
            t = k * dt
            d = 20.0 * math.exp(-t)
            law = 'guidance' if k < 10 else 'mpc'
            reason = 'late' if k < 5 else ('infeasible' if k < 10 else '')
            w.writerow([f'{t:.3f}', 0.1 * t, 0.5, d, 0.0, 0.0, 1, 0.01, 0.02, law, reason,
                        0.002 if k % 2 else 0.004, 1.0, 2.0, 25.0])


def test_run_report_summarises_a_controller_csv(tmp_path, capsys):
    csv_file = tmp_path / 'closed_loop.csv'
    _write_controller_csv(csv_file)
    from kite_mpc.flightlog import report as flight_report   # a CSV as a flight log
    summary, png = flight_report.report(csv_file, tmp_path / 'out',
                                        m.CaptureParams(d_cap=5.0, eta_cap=0.1, dwell=1.0))
    # d = 20 exp(-t) < 5 m from t > ln 4 = 1.386 s: first tick 1.40 s
    assert summary['capture_time_s'] == pytest.approx(1.40)
    assert summary['ticks'] == 200
    assert summary['duration_s'] == pytest.approx(199 * 0.05)
    assert summary['mpc_share'] == pytest.approx(190 / 200)
    assert summary['fallbacks'] == {'late': 5, 'infeasible': 5}
    assert summary['solve_time_median_s'] == pytest.approx(0.003)
    after = 20.0 * np.exp(-np.arange(28, 200) * 0.05)
    assert summary['rms_d_after_capture_m'] == pytest.approx(float(np.sqrt(np.mean(after ** 2))))
    out = capsys.readouterr().out
    assert 'MPC command out     95.0 %' in out and 'late: 5' in out
    assert png.endswith('closed_loop.png')
    with open(png, 'rb') as handle:
        assert handle.read(8) == b'\x89PNG\r\n\x1a\n'


def test_report_cli_rejects_a_csv_without_the_controller_columns(tmp_path):
    from kite_mpc.flightlog import report
    bad = tmp_path / 'bad.csv'
    bad.write_text('a,b\n1,2\n')
    assert report.main([str(bad), '--out', str(tmp_path)]) == 2


def test_csv_round_trip_keeps_every_column(tmp_path):
    t = np.arange(0.0, 1.01, 0.25)
    tr = _trajectory(t, t * 2.0, t * 0.1, roll=t * 0.01, step_time=t * 1e-3)
    tr.d_true = t * 3.0
    m.write_csv(tr, tmp_path / 'run.csv')
    back = m.read_csv(tmp_path / 'run.csv')
    np.testing.assert_array_equal(back.d, tr.d)
    np.testing.assert_array_equal(back.d_true, tr.d_true)
    np.testing.assert_array_equal(back.step_time, tr.step_time)
    assert list(back.law) == list(tr.law)
    assert back.eta2_true is None


# --- closed loop on the core -------------------------------------------------------------

@pytest.fixture(scope='module')
def setup():
    # learning off: the MPC from the first tick (the paper's claims); with learning on
    # (shipped) a run starts handed over, K_GL flying while it learns (test_learning.py)
    from dataclasses import replace
    from kite_mpc.evaluation import scenarios as sc
    shipped = sc.load_setup()
    learning = replace(shipped.mpc.learning, enabled=False)
    return replace(shipped, mpc=replace(shipped.mpc, learning=learning))


def _scenario(name, duration):
    from dataclasses import replace

    from kite_mpc.evaluation import scenarios as sc
    return replace(sc.scenarios_by_name([name])[0], duration=duration)


@pytest.mark.parametrize('d0, eta2_0', [(15.0, 0.0), (-40.0, 0.5), (30.0, -2.5)])
def test_initial_state_puts_the_kite_at_the_requested_d_and_eta2(setup, d0, eta2_0):
    # The plant's heading grows clockwise, eta2 counter-clockwise: the start must come
    # out of the guidance law as asked, on both sides of the path.
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.guidance import GuidanceLaw
    path = sc.cached_path(sc.great_circle_params(), sc.GREAT_CIRCLE_TETHER)
    phi, beta, chi = sc.initial_state(path, -300.0, d0, eta2_0)
    law = GuidanceLaw(path, setup.kite, setup.guidance, sc.GREAT_CIRCLE_TETHER)
    r, v = sc.GREAT_CIRCLE_TETHER, 25.0
    g = law.compute(phi, beta, v * math.sin(chi) / (r * math.cos(beta)), v * math.cos(chi) / r)
    assert g.valid
    assert g.d == pytest.approx(d0, abs=1e-6)
    assert g.eta2 == pytest.approx(eta2_0, abs=1e-6)


def test_guidance_law_captures_the_great_circle_from_an_offset(setup):
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    tr = sc.simulate(setup, _scenario('gc_offset', 10.0), ctl.GuidanceController())
    r = m.run_metrics(tr, setup.lookahead, capture=setup.capture)
    assert tr.track_d[0] == pytest.approx(15.0, abs=1e-6)
    assert r.captured and r.capture_time < 5.0
    assert r.max_d < 1.5
    # K_GL is what went out, every tick once the roll has ramped up from neutral at the
    # rate limit (kite.roll_rate_max, kite_mpc.command_output)
    step = setup.kite.roll_rate_max * setup.sample_period
    ramp = int(math.ceil(abs(tr.k_gl[0]) / step - 1e-9))
    np.testing.assert_array_equal(tr.roll_cmd[ramp:], tr.k_gl[ramp:])
    assert np.max(np.abs(np.diff(np.concatenate([[0.0], tr.roll_cmd])))) <= step + 1e-12
    assert len(tr) == 201 and tr.time[-1] == pytest.approx(10.0)


def test_guidance_law_turns_back_when_flying_away_from_the_path(setup):
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    tr = sc.simulate(setup, _scenario('gc_away', 12.0), ctl.GuidanceController())
    assert abs(math.degrees(tr.eta[0])) > 160.0            # starts heading away (S2/S3)
    assert tr.region[0] in (2, 3)
    assert m.run_metrics(tr, setup.lookahead, capture=setup.capture).captured


def test_fixed_l1_reference_point_lies_l1_away_on_the_path_ahead(setup):
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.plant import KiteMeasurement
    path = sc.cached_path(sc.great_circle_params(), sc.GREAT_CIRCLE_TETHER)
    r = path.radius
    for d0 in (-15.0, 0.0, 12.0):
        phi, beta, chi = sc.initial_state(path, 100.0, d0, 0.0)
        meas = KiteMeasurement(phi, beta, 25 * math.sin(chi) / (r * math.cos(beta)),
                               25 * math.cos(chi) / r, 25.0, chi, 0.0, 0.0, False)
        geo = ctl.PathGeometry.from_measurement(path, meas, 100.0, d0)
        s_r = geo.reference_point(20.0)
        p = path.point_xyz(s_r)
        dist = r * math.atan2(np.linalg.norm(np.cross(p, geo.k)), float(p @ geo.k))
        assert dist == pytest.approx(20.0, abs=1e-3)
        # on a great circle R is sqrt(L1^2 - d^2) ahead of Q: eta = eta2 + asin(d / L1)
        assert s_r - 100.0 == pytest.approx(math.sqrt(400.0 - d0 ** 2), abs=0.05)
        assert geo.fixed_l1_eta(20.0) == pytest.approx(
            ctl.fixed_l1_eta_straight(d0, 0.0, 20.0), abs=2e-3)
        assert math.isnan(ctl.PathGeometry(path, geo.k, geo.velocity, 100.0, 25.0)
                          .reference_point(20.0))


def test_fixed_l1_flies_wings_level_and_never_captures_beyond_l1(setup):
    # 60 m beside the path, parallel to it, L1 = 20 m: the L1 circle misses the path,
    # Park et al.'s law has no reference point and the kite flies straight on.
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    law = ctl.FixedL1Controller(setup.kite, 20.0)
    tr = sc.simulate(setup, _scenario('gc_far', 8.0), law)
    r = m.run_metrics(tr, setup.lookahead, capture=setup.capture)
    assert not r.captured
    assert np.all(tr.roll_cmd == 0.0)
    assert dict(r.fallbacks) == {'no_reference': len(tr)}
    assert np.all(np.abs(tr.track_d) > 55.0)
    # the guidance law with L1 = sqrt(d^2 + L0^2) captures from the same start
    gl = sc.simulate(setup, _scenario('gc_far', 8.0), ctl.GuidanceController())
    assert m.run_metrics(gl, setup.lookahead, capture=setup.capture).captured


def test_fixed_l1_equals_k_gl_on_the_path_when_l1_equals_l0(setup):
    # d = 0: both laws aim at the point L0 = L1 ahead (eq. 2 with the same eta).
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.local_model import guidance_roll
    kite, v = setup.kite, 25.0
    lift = kite.lift_force(v)
    for eta2 in (-0.4, 0.1, 0.3):
        k_gl = float(guidance_roll(0.0, eta2, v, 20.0, lift, kite.mass, kite.psi_max))
        obs = ctl.Observation(d=0.0, eta2=eta2, speed=v, lift=lift, k_gl=k_gl)
        assert ctl.FixedL1Controller(kite, 20.0).command(obs).roll == pytest.approx(k_gl)


def test_mpc_improves_the_ocp_objective_of_the_guidance_law_on_the_great_circle(setup):
    # The paper's claim, by the OCP's own measure J = int L dt + V(end), on one start.
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    scen = _scenario('gc_offset', 8.0)
    mpc = ctl.make_controller('mpc', setup.kite, setup.lookahead, setup.sample_period,
                              setup.budget, setup.mpc)
    try:
        tr = sc.simulate(setup, scen, mpc)
    finally:
        mpc.close()
    gl = sc.simulate(setup, scen, ctl.GuidanceController())
    r = m.run_metrics(tr, setup.lookahead, setup.budget, setup.capture, uses_mpc=True)
    r_gl = m.run_metrics(gl, setup.lookahead, capture=setup.capture)
    assert r.mpc_share > 0.5
    assert math.isfinite(r.step_median) and r.step_median < setup.sample_period
    assert r.objective < r_gl.objective
    # every tick either the MPC's command or K_GL went out, with a reason for the latter
    for law, reason in zip(tr.law, tr.reason):
        assert (law == 'mpc' and reason == '') or (law == 'guidance' and reason != '')


def test_realistic_plant_is_seeded_the_same_for_every_controller(setup):
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    scen = _scenario('eight_realistic', 2.0)
    a = sc.simulate(setup, scen, ctl.GuidanceController(), seed=7)
    b = sc.simulate(setup, scen, ctl.GuidanceController(), seed=7)
    c = sc.simulate(setup, scen, ctl.GuidanceController(), seed=8)
    np.testing.assert_array_equal(a.d, b.d)
    assert not np.array_equal(a.d, c.d)
    assert np.any(a.d != a.d_true)                 # the controller sees noisy measurements


def test_command_delay_holds_the_previous_command_until_the_new_one_arrives(setup):
    # Paper plant: its roll is the command applied last. Without delay the kite flies
    # tick k-1's command into tick k; with a delay of one full period, tick k-2's.
    from dataclasses import replace

    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    scen = _scenario('gc_offset', 1.0)
    now = sc.simulate(setup, scen, ctl.GuidanceController())
    np.testing.assert_allclose(now.roll[1:], now.roll_cmd[:-1])
    late = sc.simulate(replace(setup, command_delay=setup.sample_period), scen,
                       ctl.GuidanceController())
    np.testing.assert_allclose(late.roll[2:], late.roll_cmd[:-2])
    assert late.roll[1] == 0.0


# --- the CLI -----------------------------------------------------------------------------

def test_cli_writes_tables_and_non_empty_figures(tmp_path, capsys):
    from kite_mpc.evaluation import cli
    out = tmp_path / 'results'
    code = cli.main(['--out', str(out), '--quick', '--scenarios', 'gc_offset',
                     '--controllers', 'guidance', 'mpc', 'fixed_l1', '--duration', '4',
                     '--doa-size', '2', '2', '--doa-duration', '6', '--jobs', '1',
                     '--save-runs'])
    assert code == 0
    for name in ('results.md', 'results.csv', 'doa.csv', 'sphere.png', 'doa.png',
                 'timeseries_gc_offset.png', 'step_times.png',
                 'runs/gc_offset__mpc.csv'):
        f = out / name
        assert f.is_file() and f.stat().st_size > 0, name
    for png in out.glob('*.png'):
        assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    with open(out / 'results.csv') as handle:
        rows = list(csv.DictReader(handle))
    assert [r['controller'] for r in rows] == ['guidance', 'mpc', 'fixed_l1']
    assert float(rows[0]['objective_vs_guidance']) == 0.0
    with open(out / 'doa.csv') as handle:
        assert len(list(csv.DictReader(handle))) == 4
    text = capsys.readouterr().out
    assert '| gc_offset | mpc |' in text and 'captured cells (of 4)' in text
    # the per-tick record is what run_report reads
    summary = run_report.summarize(m.read_csv(out / 'runs' / 'gc_offset__mpc.csv'))
    assert summary['ticks'] == 81


def test_tuned_comparison_picks_the_best_l0_and_flies_the_mpc_on_top_of_it(setup):
    # K_GL on the paper-plant eight at L0 = 8 and 20 m: the smaller L0 tracks tighter
    # (the measurement), so it is the best; the MPC flies at 20 m (the config's)
    # and at 8 m; the realistic eight over 2 seeds gives a spread; J at the stated 20 m.
    from kite_mpc.evaluation import tuned as tu
    tuned = tu.tuned_comparison(setup, ['eight_paper', 'eight_realistic'],
                                ['guidance', 'mpc_strict'], [8.0], seeds=2, jobs=1,
                                duration=14.0)
    assert tuned['stated_l0'] == setup.lookahead == 20.0
    assert tuned['best']['eight_paper'] == 8.0
    rows = {(r['scenario'], r['controller'], r['lookahead']): r for r in tuned['rows']}
    assert set(rows) >= {('eight_paper', 'guidance', 8.0), ('eight_paper', 'guidance', 20.0),
                         ('eight_paper', 'mpc_strict', 8.0),
                         ('eight_paper', 'mpc_strict', 20.0)}
    best = rows[('eight_paper', 'guidance', 8.0)]
    assert best['steady_d_vs_best_gl'] == 1.0 and best['n'] == 1
    assert best['steady_rms_d'] < rows[('eight_paper', 'guidance', 20.0)]['steady_rms_d']
    real = rows[('eight_realistic', 'guidance', 20.0)]
    assert real['n'] == 2 and real['steady_rms_d_std'] > 0.0     # two seeds, two results
    # the MPC's J is judged at the stated L0 against K_GL's at the same L0 (acceptance (d)
    # holds per tick by the OCP's own cost, J is the paper's measure along the run)
    for key, r in rows.items():
        assert math.isfinite(r['objective'])
        if key[1] == 'mpc_strict':
            assert r['mpc_share'] > 0.9
    text = tu.tuned_markdown(tuned)
    assert '| eight_paper | guidance (best) | 8 |' in text
    assert '± ' in text


def test_cli_l0_sweep_writes_the_tuned_section(tmp_path, capsys):
    from kite_mpc.evaluation import cli
    code = cli.main(['--out', str(tmp_path), '--scenarios', 'gc_offset', '--no-doa',
                     '--controllers', 'guidance', '--duration', '8', '--jobs', '1',
                     '--l0-sweep', '10', '--settle', '2', '--saturation', 'continuous'])
    assert code == 0
    md = (tmp_path / 'results.md').read_text()
    assert '## Against the best-tuned guidance law' in md
    assert 'steady state: t >= t_capture + 2 s' in md and 'K_GL in S2/S3: continuous' in md
    with open(tmp_path / 'tuned.csv') as handle:
        rows = list(csv.DictReader(handle))
    assert sorted(float(r['lookahead']) for r in rows) == [10.0, 20.0]
    assert cli.main(['--out', str(tmp_path), '--l0-sweep', '-1', '--no-doa']) == 2


def test_cli_rejects_unknown_scenarios_and_controllers(tmp_path, capsys):
    from kite_mpc.evaluation import cli
    assert cli.main(['--out', str(tmp_path), '--scenarios', 'nowhere']) == 2
    assert cli.main(['--out', str(tmp_path), '--controllers', 'pid', '--no-doa',
                     '--scenarios', 'gc_offset']) == 2
    assert 'unknown' in capsys.readouterr().err


def test_progress_bar_reaches_the_total():
    import io

    from kite_mpc.evaluation.runner import Progress
    stream = io.StringIO()
    bar = Progress(40, stream)
    for _ in range(40):
        bar.advance()
    lines = stream.getvalue().splitlines()
    assert 0 < len(lines) <= 21                    # one line per 5 % off a terminal
    assert lines[-1].startswith('[' + '#' * 30 + '] 40/40 runs 100.0 %')


def test_markdown_table_marks_what_does_not_apply():
    from kite_mpc.evaluation import tables
    row = {k: math.nan for k, _, _ in tables.TABLE_COLUMNS}
    row.update(scenario='s', controller='guidance', objective=12.345, fallbacks='-',
               capture_time=2.0)
    never = dict(row, controller='fixed_l1', capture_time=math.nan)
    lines = tables.markdown_table([row, never]).splitlines()
    assert lines[2].startswith('| s | guidance | 12.3 | - | 2.00 | - |')
    assert lines[3].startswith('| s | fixed_l1 | - | - | never | - |')


def test_evaluation_imports_no_ros():
    import subprocess
    import sys
    code = ('import sys; import kite_mpc.evaluation.cli, kite_mpc.evaluation.run_report; '
            'sys.exit(int("rclpy" in sys.modules))')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0


# --- report judges what evaluate judges ----------------------------------------------------

def _simulated_bag(path, seconds=30.0):
    """
    Write a bag as the nodes record a simulated flight.

    kite_state (noisy) and its true state at 40 Hz, guidance on the measurement, K_GL at
    20 Hz (roll_cmd, mpc_decision). Return (tick stamps [s], the true d and eta2 at the
    ticks, the commands) by a law of the test's own on the plant's true state.
    """
    from dataclasses import replace

    from kite_mpc import bag
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import messages as names
    from kite_mpc.plants import make_plant
    setup = sc.load_setup()
    radius = setup.tether_length
    path_ = sc.cached_path(setup.path, radius)
    plant = make_plant(replace(setup.realistic, seed=1), setup.kite)
    plant.reset(*sc.initial_state(path_, 0.0, 3.0, 0.1))
    law = GuidanceLaw(path_, setup.kite, setup.guidance, radius)
    truth = GuidanceLaw(path_, setup.kite, setup.guidance, radius)
    w = bag.BagWriter(path)
    for topic in ('kite_state', 'kite_state_true', 'guidance', 'roll_cmd', 'mpc_decision'):
        w.add_topic('/' + topic, bag.TOPICS[topic])
    epoch, period, roll = 1_700_000_000 * 10 ** 9, 0.025, 0.0
    stamps, d_true, eta2_true, rolls = [], [], [], []
    for k in range(int(seconds / period)):
        stamp = epoch + k * int(period * 1e9)
        m_, t_ = plant.measure(), plant.true_state()
        w.write('/kite_state', bag.joint_state_dict(stamp, names.STATE_NAMES, (m_.phi, m_.beta),
                                                    (m_.phi_dot, m_.beta_dot)), stamp)
        w.write('/kite_state_true', bag.joint_state_dict(
            stamp, names.FULL_STATE_NAMES, (t_.phi, t_.beta, t_.heading, t_.speed, t_.roll),
            (t_.phi_dot, t_.beta_dot) + (math.nan,) * 3), stamp)
        g = law.compute(m_.phi, m_.beta, m_.phi_dot, m_.beta_dot)
        gt = truth.compute(t_.phi, t_.beta, t_.phi_dot, t_.beta_dot)
        w.write('/guidance', bag.joint_state_dict(
            stamp, ('d', 'eta', 'eta2', 'region', 'K_GL', 'speed'),
            (g.d, g.eta, g.eta2, g.region, g.roll, g.speed)), stamp + 10 ** 6)
        if k % 2 == 0:       # a 20 Hz tick answers every other state
            roll = float(g.roll)
            sent = stamp + 15 * 10 ** 6
            w.write('/roll_cmd', {'data': roll}, sent, sent)
            w.write('/mpc_decision', bag.diagnostic_dict(
                stamp, 'mpc: decision', 1, 'guidance',
                {'law': 'guidance', 'reason': 'mode', 'roll_cmd': repr(roll),
                 'K_GL': repr(roll)}), sent)
            stamps.append(stamp * 1e-9)
            d_true.append(float(gt.d))
            eta2_true.append(float(gt.eta2))
            rolls.append(roll)
        plant.advance(roll, period)
    w.close()
    return np.array(stamps), np.array(d_true), np.array(eta2_true), np.array(rolls)


def test_report_of_a_bag_with_the_true_state_judges_the_true_d_and_says_so(tmp_path, capsys):
    from kite_mpc.flightlog import report as flight_report
    from kite_mpc.flightlog.log import read_flight
    stamps, d_true, eta2_true, rolls = _simulated_bag(tmp_path / 'sim.mcap')
    summary, _ = flight_report.report(tmp_path / 'sim.mcap', tmp_path / 'out')
    printed = capsys.readouterr().out
    assert summary['judged_d'] == 'true'
    assert 'd judged            true cross-track d (kite_state_true' in printed
    # evaluate's own figures (metrics.tracking) on the true d at the ticks
    want = m.tracking(stamps - stamps[0], d_true, eta2_true, rolls)
    assert math.isfinite(want.steady_rms_d), want
    assert summary['capture_time_s'] == pytest.approx(want.capture_time, abs=1e-9)
    assert summary['steady_rms_d_m'] == pytest.approx(want.steady_rms_d, rel=1e-9)
    assert summary['steady_roll_rate_rms_rad_s'] == pytest.approx(
        want.steady_rms_roll_rate, rel=1e-9)
    # the guidance message's d (the noisy measurement) is another figure: not the one judged
    seen = run_report.summarize(read_flight(tmp_path / 'sim.mcap').ticks)
    assert seen['judged_d'] == 'guidance'
    assert abs(seen['steady_rms_d_m'] - summary['steady_rms_d_m']) > 1e-3, (seen, summary)


def test_tracking_is_the_figures_of_run_metrics():
    t = np.arange(0.0, 20.0, 0.05)
    d = 10.0 * np.exp(-t) + 0.2 * np.sin(3.0 * t)
    tr = _trajectory(t, d, 0.05 * np.exp(-t), roll=0.1 * np.sin(t))
    figures = m.tracking(t, d, tr.eta2, tr.roll_cmd)
    r = m.run_metrics(tr, 20.0)
    assert (figures.capture_time, figures.rms_d, figures.max_d, figures.steady_rms_d,
            figures.rms_roll_rate, figures.steady_rms_roll_rate) == \
        (r.capture_time, r.rms_d, r.max_d, r.steady_rms_d, r.rms_roll_rate,
         r.steady_rms_roll_rate)
    s = run_report.summarize(tr)
    assert (s['capture_time_s'], s['steady_rms_d_m'], s['steady_roll_rate_rms_rad_s']) == \
        (r.capture_time, r.steady_rms_d, r.steady_rms_roll_rate)


# --- repeatable flights: the gusts by simulated time -------------------------------------

@pytest.mark.parametrize('fidelity', ['realistic', 'dynamic'])
def test_one_seed_gives_the_same_gusts_however_the_time_is_split(fidelity):
    """The plant node advances by the wall time elapsed: its splits must not draw gusts."""
    from dataclasses import replace

    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.plants import make_plant
    setup = sc.load_setup()
    params_ = replace(setup.realistic, fidelity=fidelity, seed=3, gust_intensity=0.3)
    rng = np.random.default_rng(7)
    runs = []
    for split in ('ticks', 'jitter'):
        plant = make_plant(params_, setup.kite)
        plant.reset()
        gusts, t = [], 0.0
        for k in range(80):              # 4 s of 50 ms commands, as the node's periods
            if split == 'ticks':
                pieces = [0.05]
            else:                        # the wall clock's uneven intervals
                cut = np.sort(rng.uniform(0.0, 0.05, 3))
                pieces = np.diff(np.concatenate([[0.0], cut, [0.05]]))
            for h in pieces:
                plant.advance(0.1 * math.sin(0.5 * k * 0.05), float(h))
            t += 0.05
            gusts.append(float(np.asarray(plant.gust)))
        runs.append((np.array(gusts), plant.true_state()))
    (g1, s1), (g2, s2) = runs
    assert np.std(g1) > 0.01                        # the gusts do blow
    np.testing.assert_allclose(g2, g1, rtol=0, atol=1e-12)
    # the flights differ only by the integration's split (RK4 steps), not by the wind
    assert abs(s2.phi - s1.phi) * setup.tether_length < 0.05
    assert abs(s2.beta - s1.beta) * setup.tether_length < 0.05


def test_time_grid_steps_end_on_the_grid_and_at_the_end():
    from kite_mpc.plant import grid_steps
    steps = grid_steps(0.004, 0.023, 0.01)
    ends = [e for e, _, _ in steps]
    assert ends == pytest.approx([0.01, 0.02, 0.027])
    assert [on for _, _, on in steps] == [True, True, False]
    assert sum(h for _, h, _ in steps) == pytest.approx(0.023)
    assert [on for _, _, on in grid_steps(0.027, 0.003, 0.01)] == [True]
    assert grid_steps(0.03, 0.0, 0.01) == []


# --- same start and seed in evaluate and in controller ---------------------------------------

def test_a_scenario_and_seed_are_the_same_flight_in_evaluate_and_in_the_nodes(tmp_path):
    """Give the plant node a scenario's start and seed (evaluate --write-start); back."""
    from dataclasses import replace

    from kite_mpc.evaluation import cli
    from kite_mpc.evaluation import controllers as ctl
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.nodes import parameters as params
    assert cli.main(['--out', str(tmp_path), '--write-start', 'eight_realistic',
                     '--seed', '2']) == 0
    start = tmp_path / 'start_eight_realistic_seed2.yaml'
    values = params.load_layered(sc.default_config_file(), str(start))
    setup = sc.load_setup()
    scenario = sc.scenarios_by_name(['eight_realistic'], duration=4.0)[0]
    # the plant node's plant (plant_node._make_plant) is evaluate's, seed included
    node_plant = params.plant_params(values)
    want = sc.plant_params(setup, scenario, 2)
    assert node_plant == replace(want, initial_azimuth=node_plant.initial_azimuth,
                                 initial_elevation=node_plant.initial_elevation,
                                 initial_heading=node_plant.initial_heading)
    flown = sc.simulate(setup, scenario, ctl.GuidanceController(), seed=2)
    assert (flown.phi_true[0], flown.beta_true[0]) == pytest.approx(
        (node_plant.initial_azimuth, node_plant.initial_elevation), abs=1e-12)
    # and the nodes' flight from those files, headless: the same flight
    back = sc.simulate(sc.load_setup(str(start)),
                       sc.scenarios_by_name([sc.PARAMETERS], duration=4.0)[0],
                       ctl.GuidanceController(), seed=2)
    assert back.meta['fidelity'] == 'realistic'
    np.testing.assert_allclose(back.d_true, flown.d_true, rtol=0, atol=1e-9)
    np.testing.assert_allclose(back.d, flown.d, rtol=0, atol=1e-9)
    # the great circle is not the nodes' path: refused by name
    assert cli.main(['--out', str(tmp_path), '--write-start', 'gc_offset']) == 2
    assert sc.PARAMETERS not in [s.name for s in sc.scenarios_by_name(None)]


def test_the_roll_rate_counts_a_repeated_tick_time_once():
    # a ROS tick that answered the same state again has its time (the state's stamp): the
    # rate is between the last commands of 0.00, 0.05 and 0.10 s, not a division by zero
    t = np.array([0.0, 0.05, 0.05, 0.10])
    roll = np.array([0.0, 0.01, 0.02, 0.04])
    figures = m.tracking(t, np.zeros(4), np.zeros(4), roll)
    assert figures.rms_roll_rate == pytest.approx(math.sqrt((0.4 ** 2 + 0.4 ** 2) / 2))
