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

"""identify on a kite that is not the package plant: the rate limit, the law's check."""

from dataclasses import replace
import math

import numpy as np
import pytest
import yaml

from kite_mpc.evaluation.scenarios import default_config_file
from kite_mpc.flightlog import fit as ft
from kite_mpc.flightlog import identify as idf
from kite_mpc.flightlog import profile
from kite_mpc.flightlog.actuators import ActuatorModel
from kite_mpc.flightlog.excitation import Excitation, ExcitationParams
from kite_mpc.flightlog.log import read_flight
from kite_mpc.flightlog.simflight import simulate_flight
from kite_mpc.nodes import parameters as params


@pytest.fixture(scope='module')
def values():
    return params.load_layered(default_config_file())


#: seeds of the servo kite's flights: one realization of the gusts and the noise moves the
#: fitted lag by about +-20 % (seeds 0-4 at 40 s: 0.126, 0.101, 0.155, 0.124, 0.146 s
#: against the equivalent 0.116 s), so the tolerances judge the median of three flights
SERVO_SEEDS = (0, 1, 2)


def test_rate_manoeuvre_alternates_and_a_servo_kite_gives_its_rate_limit(values, tmp_path):
    e = Excitation(ExcitationParams(kind='rate', amplitude=math.radians(10.0), seed=2))
    levels = [e.offset(t) for t in np.arange(0.0, 20.0, 0.05)]
    steps = np.diff(levels)
    assert np.all(np.isclose(np.abs(steps[steps != 0.0]), math.radians(20.0)))
    # a second-order servo with a rate limit, sampled by a 40 Hz driver (not the plant's
    # first-order lag): 20 s of K_GL, then 20 s of the rate manoeuvre, on three seeds
    servo = ActuatorModel('servo', dead_time=0.03, lag=0.1, damping=0.8, rate_limit=0.8,
                          tick=0.025)
    plant = replace(params.plant_params(values), fidelity='dynamic')
    flights = []
    for seed in SERVO_SEEDS:
        path = tmp_path / f'servo{seed}.mcap'
        simulate_flight(path, values, plant, duration=40.0, seed=seed, actuator=servo,
                        excitation=ExcitationParams(start=20.0, duration=20.0, seed=seed,
                                                    kind='rate',
                                                    amplitude=math.radians(10.0)))
        found = idf.identify(read_flight(path), values, sweep=False)
        lo, hi = found.rate_limit_interval      # every flight finds a finite rate limit
        assert lo <= found.rate_limit <= hi < math.inf and found.saturation > 0.005
        flights.append(found)

    def median(name):
        return float(np.median([getattr(f, name) for f in flights]))
    dead_time, lag = servo.equivalent()       # its first-order-plus-dead-time equivalent
    assert abs(median('dead_time') - dead_time) <= 0.020
    assert median('roll_lag') == pytest.approx(lag, rel=0.25)
    assert median('rate_limit') == pytest.approx(servo.rate_limit, rel=0.30)
    found = flights[0]
    text = profile.parameter_file(found, values, str(tmp_path / 'servo0.mcap'))
    assert 'roll_rate_max: ' + repr(round(found.rate_limit, 3)) in text
    assert 'rate_limit: True' in text and 'not identifiable' not in text


def _found(turn_gain=0.3):
    return idf.Identified(
        dead_time=0.05, dead_time_interval=(0.04, 0.06), roll_lag=0.25,
        roll_lag_interval=(0.2, 0.3), rate_limit=0.7, rate_limit_interval=(0.6, 0.8),
        saturation=0.02, rate_on_command=False, turn_gain=turn_gain, turn_gain_se=0.01,
        gravity=9.0, gravity_se=0.2, bias=0.0, r2=0.95, position_noise=0.3,
        velocity_noise=0.3, noise_samples=6000, duration=80.0, commands=1600,
        excitation=0.2)


def _timeline(monkeypatch, values, found, perturb=None, duration=3.0):
    """
    Fly the law check once (L0 20 m, seed 0); return the roll commands as the plant got them.

    [(start [s], command [rad], duration [s])] of every span the fitted model was advanced
    by; ``perturb``: the tick whose measurement is moved 0.02 rad in azimuth.
    """
    spans, ticks = [], [0]
    advance, measure = profile.GravityPlant.advance, profile.GravityPlant.measure

    def spy_advance(self, command, duration):
        if duration > 0.0:
            spans.append((float(self.time), float(command), float(duration)))
        return advance(self, command, duration)

    def spy_measure(self):
        m = measure(self)
        ticks[0] += 1
        return replace(m, phi=m.phi + 0.02) if ticks[0] - 1 == perturb else m
    monkeypatch.setattr(profile.GravityPlant, 'advance', spy_advance)
    monkeypatch.setattr(profile.GravityPlant, 'measure', spy_measure)
    profile.fly_law(values, found, [20.0], duration=duration, seeds=(0,))
    monkeypatch.undo()
    return spans


@pytest.mark.parametrize('periods', [0.0, 1.0, 2.0, 0.3, 1.4])
def test_the_law_check_flies_the_dead_time_exactly(values, monkeypatch, periods):
    # a measurement moved at tick m changes what the plant gets first at m delta + D:
    # never earlier (causal), never later (the dead time, not one period more or less)
    delta = values['mpc.sample_period']
    found = replace(_found(), dead_time=periods * delta, position_noise=0.01,
                    velocity_noise=0.01, rate_limit=math.inf)
    plain = _timeline(monkeypatch, values, found)
    m = 30
    moved = _timeline(monkeypatch, values, found, perturb=m)
    total = sum(span[2] for span in plain)
    assert total == pytest.approx(3.0, abs=delta)          # the whole flight was flown
    # the same spans until the change; the change where the command acts
    first = next(a[0] for a, b in zip(plain, moved) if a[1] != b[1])
    assert first == pytest.approx(m * delta + found.dead_time, abs=1e-9)
    held = [a for a in plain if a[0] < m * delta + found.dead_time - 1e-9]
    assert held == moved[:len(held)]


def test_the_law_check_flies_the_logged_latency_too(values, monkeypatch):
    delta = values['mpc.sample_period']
    found = replace(_found(), dead_time=0.6 * delta, latency=0.3 * delta,
                    position_noise=0.01, velocity_noise=0.01, rate_limit=math.inf)
    plain = _timeline(monkeypatch, values, found)
    moved = _timeline(monkeypatch, values, found, perturb=30)
    first = next(a[0] for a, b in zip(plain, moved) if a[1] != b[1])
    assert first == pytest.approx(30 * delta + 0.9 * delta, abs=1e-9)


def _flight_of_a_misconfigured_law(values, tmp_path, law_lift):
    """Return (values, Identified): K_GL flown with C_L ``law_lift`` on the shipped kite."""
    plant = replace(params.plant_params(values), fidelity='realistic', seed=3)
    law_values = dict(values, **{'kite.lift_coefficient': law_lift})
    path = tmp_path / f'law_{law_lift:g}.mcap'
    simulate_flight(path, values, plant, duration=60.0, seed=3, transport_delay=0.05,
                    law_values=law_values,
                    excitation=ExcitationParams(start=30.0, duration=30.0, seed=3))
    flown = dict(values, **{'kite.lift_coefficient': law_lift})
    found = idf.identify(read_flight(path), flown, sweep=False)
    return flown, found


def test_the_law_check_writes_the_fitted_lift_where_the_flown_one_is_known_wrong(
        values, tmp_path):
    # the law flew believing 2.5x the kite's lift: it rolls 2.5x too little and tracks
    # loosely; the fitted lift coefficient (the truth, within the gain's tolerance) flies
    # the law better on the fitted model, so the check writes it; at the flown L0 only
    truth = values['kite.lift_coefficient']
    flown, found = _flight_of_a_misconfigured_law(values, tmp_path, 2.5 * truth)
    check = profile.law_check(flown, found, (), speed=None, duration=30.0, seeds=(0,))
    found.law = check
    assert check.fitted_lift == pytest.approx(truth, rel=0.15)
    assert check.lift == pytest.approx(check.fitted_lift)
    assert check.best < check.flown
    written = yaml.safe_load(profile.parameter_file(found, flown, 'x.mcap'))
    kite = written['/**']['ros__parameters']['kite']
    assert kite['lift_coefficient'] == pytest.approx(round(check.fitted_lift, 4))


def test_the_law_check_keeps_a_flown_lift_that_is_the_truth(values, tmp_path):
    # the law flew with the kite's own lift coefficient: the check never detunes it
    # (it keeps it, or writes a fitted one within the gain's tolerance of the truth)
    truth = values['kite.lift_coefficient']
    flown, found = _flight_of_a_misconfigured_law(values, tmp_path, truth)
    check = profile.law_check(flown, found, (), speed=None, duration=30.0, seeds=(0,))
    assert math.isnan(check.lift) or check.lift == pytest.approx(truth, rel=0.15)
    assert check.best <= check.flown


@pytest.mark.parametrize('fitted_better', [False, True])
def test_the_decision_keeps_a_margin_and_the_flown_pair_on_a_tie(values, fitted_better):
    # the rule of law_check on given sweeps (what the flights gave): L0 8 m does not
    # capture, 10 m is best but sits at that edge (no margin), so 12 m wins; the flown
    # lift coefficient unless the fitted one flies better
    flown_lift = values['kite.lift_coefficient']
    d = {8.0: math.inf, 10.0: 0.8, 12.0: 1.0, 15.0: 1.2, 20.0: 1.3}
    sweep = sorted(d.items())
    assert profile.with_margin(sweep, 20.0) == sweep[2:]
    assert profile.with_margin(sweep, 10.0) == sweep[1:]   # the flown L0 always counts
    worse = [(L0, x + 0.5) for L0, x in sweep]
    found = _found()
    fitted = profile.fitted_kite(params.kite_params(values), found.turn_gain).lift_coefficient
    sweeps = (worse, sweep) if fitted_better else (sweep, worse)
    found.law = profile.decide(flown_lift, 20.0, fitted, *sweeps)
    text = profile.parameter_file(found, values, 'x.mcap')
    assert found.law.lookahead == 12.0 and 'lookahead: 12.0' in text
    assert found.law.flown == pytest.approx(1.3 + (0.5 if fitted_better else 0.0))
    assert found.law.best == pytest.approx(1.0)
    if fitted_better:
        assert found.law.lift == pytest.approx(fitted)
        assert f'lift_coefficient: {round(fitted, 4)!r}' in text
    else:
        assert math.isnan(found.law.lift)
        assert f'# lift_coefficient: kept {flown_lift:g}' in text
    # the MPC's model takes the fitted gain whatever the law's check says
    mpc_part = text.split('\n    mpc:\n')[1]
    assert f'lift_coefficient: {round(fitted, 4)!r}' in mpc_part
    # nothing captures: both kept
    never = [(L0, math.inf) for L0, _ in sweep]
    none = profile.decide(flown_lift, 20.0, fitted, never, never)
    assert math.isnan(none.lift) and math.isnan(none.lookahead)


def test_a_kgl_only_flight_says_dead_time_and_lag_trade_off_and_keeps_the_best_pair(
        values, tmp_path, capsys):
    # 90 s of K_GL alone on the dynamic plant with a slow actuator (100 ms, 0.4 s): the
    # log holds their sum, not each; before, the dead time's 95 % interval was 0-90 ms
    plant = replace(params.plant_params(values), fidelity='dynamic', actuator_dead_time=0.1,
                    roll_time_constant=0.4, actuator_rate_limit=0.4)
    path = tmp_path / 'kgl.mcap'
    simulate_flight(path, values, plant, duration=90.0, seed=0)
    flight = read_flight(path)
    found = idf.identify(flight, values, sweep=False)
    lo, hi = found.dead_time_interval
    assert lo <= 0.1 <= hi and hi - lo > 0.040              # honest: wide, with the truth
    lo, hi = found.roll_lag_interval
    assert lo <= 0.4 <= hi
    assert not found.separable and found.correlation <= -0.5
    lo, hi = found.delay_interval                           # their sum is pinned
    assert lo <= 0.5 <= hi and hi - lo < 0.5
    # the pair written predicts the flight at least as well as the truth's
    data = ft.flight_data(flight, values['kite.tether_length'])
    fit = ft.TurnRateFit(data, highpass=float(np.clip(4.0 * 0.5, 1.0, 3.0)))

    def rss(td, lag):
        grid, psi = ft.actuator_response(data.cmd_t, data.cmd_u, data.t[-1], [lag])
        return fit.highpass_rss(np.interp(data.t - td, grid, psi[0])[None, :])[0]
    assert rss(found.dead_time, found.roll_lag) <= rss(0.1, 0.4)
    text = profile.parameter_file(found, values, str(path))
    assert 'trade off on this flight' in text and 'excitation.kind: rate' in text
    written = yaml.safe_load(text)['/**']['ros__parameters']
    assert written['mpc']['dead_time'] == pytest.approx(round(found.dead_time, 4))
    assert written['mpc']['roll_lag'] == pytest.approx(round(found.roll_lag, 4))
