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

"""Flight logs without ROS: identification, its refusals, replay, excitation, run bags."""

import bisect
from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc import bag
from kite_mpc.evaluation import metrics as mt
from kite_mpc.evaluation import run_report
from kite_mpc.evaluation.run_bag import trajectory_bag
from kite_mpc.evaluation.scenarios import default_config_file
from kite_mpc.flightlog import fit as ft
from kite_mpc.flightlog import identify as idf
from kite_mpc.flightlog import replay as rp
from kite_mpc.flightlog import report as flight_report
from kite_mpc.flightlog.excitation import Excitation, ExcitationParams
from kite_mpc.flightlog.log import read_flight
from kite_mpc.flightlog.simflight import simulate_flight
from kite_mpc.nodes import parameters as params


@pytest.fixture(scope='module')
def values():
    return params.load_layered(default_config_file())


@pytest.fixture(scope='module')
def dynamic_flight(values, tmp_path_factory):
    """60 s of K_GL, then 20 s of roll steps, on the dynamic plant (shipped kite, seed 1)."""
    plant = replace(params.plant_params(values), fidelity='dynamic')
    path = tmp_path_factory.mktemp('flights') / 'dynamic.mcap'
    simulate_flight(path, values, plant, duration=80.0, seed=1,
                    excitation=ExcitationParams(start=60.0, duration=20.0, seed=1))
    return path, plant


def test_identify_recovers_the_dynamic_plants_actuator_gain_and_noise(dynamic_flight, values):
    path, plant = dynamic_flight
    from kite_mpc.dynamic_plant import DynamicPlant
    kite = params.kite_params(values)
    truth = DynamicPlant(plant, kite)
    gain = 0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient / truth.mass
    found = idf.identify(read_flight(path), values, sweep=False)
    assert abs(found.dead_time - plant.actuator_dead_time) <= 0.020
    assert found.roll_lag == pytest.approx(plant.roll_time_constant, rel=0.25)
    assert found.turn_gain == pytest.approx(gain, rel=0.15)
    assert found.position_noise == pytest.approx(plant.position_noise, rel=0.30)
    assert found.velocity_noise == pytest.approx(plant.velocity_noise, rel=0.30)
    # gravity turns the kite towards the ground: G of the order of g, positive
    assert 0.5 * plant.gravity < found.gravity < 1.5 * plant.gravity
    lo, hi = found.dead_time_interval
    assert lo <= found.dead_time <= hi
    assert not math.isfinite(found.rate_limit)          # 5 deg steps: never saturated
    assert not math.isfinite(found.rate_limit_interval[1])


def test_identify_writes_a_partial_parameter_file_with_each_fits_quality(
        dynamic_flight, values, tmp_path, capsys):
    path, _ = dynamic_flight
    out = tmp_path / 'my_kite.yaml'
    # the flown L0 (20 m) only: the law's check decides the lift coefficient
    assert idf.main([str(path), '--out', str(out), '--l0-sweep', '20']) == 0
    written = params.load_yaml_values(str(out))
    for name in ('guidance.command_delay', 'estimator.position_noise',
                 'estimator.velocity_noise', 'estimator.roll_time_constant', 'mpc.roll_lag',
                 'mpc.dead_time', 'estimator.dead_time', 'mpc.gravity'):
        assert name in written, name
        params.check_value(params.SPEC_BY_NAME[name], written[name])
    assert written['mpc.roll_lag'] == written['estimator.roll_time_constant']
    text = out.read_text()
    assert '95 % interval' in text and 'R^2' in text and 'steady RMS d' in text
    # 5 deg steps never drive the 0.7 rad/s actuator into its limit: said, not written
    assert 'kite.roll_rate_max' not in written and 'mpc.rate_limit' not in written
    assert '# roll_rate_max: not identifiable' in text
    assert '# lookahead: kept 20 m' in text          # no other L0 flown
    # the law's lift coefficient: written or kept, never both (the decision against a
    # known truth: test_identify_rate.py, test_the_law_check_writes_the_fitted_lift_...)
    assert ('kite.lift_coefficient' in written) + text.count('# lift_coefficient: kept') == 1
    assert "the OCP's own" in text                  # the MPC's gain on its own line
    for line in text.splitlines():   # every value has its comment
        if ':' in line and not line.strip().startswith(('#', '/**', 'ros__')) \
                and not line.strip().endswith(':'):
            assert '#' in line, line
    # merged over the shipped YAML it is a valid configuration
    merged = params.load_layered(default_config_file(), str(out))
    params.check_values(merged)


def _copy(path_in, path_out, keep, transform=None):
    """Write the messages of ``keep`` topics of a bag into another (``transform`` values)."""
    result = bag.ReadResult()
    messages = list(bag.read_messages(path_in, keep, result))
    w = bag.BagWriter(path_out)
    for topic in keep:
        w.add_topic('/' + topic, bag.TOPICS[topic])
    for m in messages:
        msg = transform(m) if transform else m.message
        w.write(m.topic, msg, m.log_time, m.publish_time)
    w.close()


def test_identify_refuses_logs_that_cannot_identify_and_names_what_is_missing(
        dynamic_flight, values, tmp_path, capsys):
    path, _ = dynamic_flight
    no_cmd = tmp_path / 'no_roll_cmd.mcap'
    _copy(path, no_cmd, ('kite_state',))
    assert idf.main([str(no_cmd), '--out', str(tmp_path / 'x.yaml')]) == 2
    assert 'no roll_cmd' in capsys.readouterr().err

    flat = tmp_path / 'no_excitation.mcap'
    _copy(path, flat, ('kite_state', 'roll_cmd'),
          lambda m: {'data': 0.05} if m.topic.endswith('roll_cmd') else m.message)
    assert idf.main([str(flat), '--out', str(tmp_path / 'x.yaml')]) == 2
    assert 'no excitation' in capsys.readouterr().err

    plant = replace(params.plant_params(values), fidelity='realistic')
    short = tmp_path / 'short.mcap'
    simulate_flight(short, values, plant, duration=12.0, excitation=ExcitationParams())
    assert idf.main([str(short), '--out', str(tmp_path / 'x.yaml')]) == 2
    assert 'too short' in capsys.readouterr().err

    text = tmp_path / 'notes.txt'
    text.write_text('not a log\nat all\n')
    assert idf.main([str(text), '--out', str(tmp_path / 'x.yaml')]) == 2
    assert 'not a per-tick CSV' in capsys.readouterr().err
    assert not (tmp_path / 'x.yaml').exists()


def test_identify_refuses_a_dead_time_the_flight_cannot_pin_down(values, tmp_path,
                                                                 monkeypatch):
    # roll steps too slow and too few for a dead time: the interval is wide
    plant = replace(params.plant_params(values), fidelity='realistic', position_noise=1.5,
                    velocity_noise=1.5)
    path = tmp_path / 'weak.mcap'
    simulate_flight(path, values, plant, duration=35.0, excitation=ExcitationParams(
        amplitude=math.radians(1.5), dwell=4.0, duration=35.0))
    monkeypatch.setattr(ft, "MIN_EXCITATION", math.radians(0.5))
    with pytest.raises(idf.FlightLogError, match='cannot identify the roll response'):
        idf.identify(read_flight(path), values, sweep=False)


def test_excitation_adds_bounded_steps_only_inside_its_window_and_safe_bounds():
    p = ExcitationParams(amplitude=math.radians(5.0), start=2.0, duration=10.0, seed=3)
    e = Excitation(p)
    t = np.arange(0.0, 14.0, 0.01)
    offsets = np.array([e.offset(x) for x in t])
    inside = (t >= 2.0) & (t < 12.0)
    assert np.all(offsets[~inside] == 0.0)
    assert set(np.round(np.abs(offsets[inside]), 12)) == {round(p.amplitude, 12)}
    assert np.any(offsets[inside] > 0) and np.any(offsets[inside] < 0)
    psi_max = math.radians(15.0)
    assert e.command(3.0, 0.1, 20.0, 0.5, psi_max) == 0.1        # |d| too large: K_GL
    assert e.command(3.0, 0.1, 1.0, 0.05, psi_max) == 0.1        # too low: K_GL
    assert abs(e.command(3.0, psi_max, 1.0, 0.5, psi_max)) <= psi_max
    chirp = Excitation(replace(p, kind='chirp'))
    c = np.array([chirp.offset(x) for x in t])
    assert np.max(np.abs(c)) <= p.amplitude + 1e-12 and np.any(c[inside] != 0.0)
    with pytest.raises(ValueError, match='kind'):
        ExcitationParams(kind='sine')


def test_replay_with_the_recorded_settings_reproduces_k_gl_and_the_mpc(values, tmp_path):
    # a recorded flight: K_GL on the realistic plant, with the guidance topic it published
    plant = replace(params.plant_params(values), fidelity='realistic')
    flight = tmp_path / 'flight.mcap'
    simulate_flight(flight, values, plant, duration=6.0)
    summary = rp.replay(str(flight), values, str(tmp_path / 'replay.mcap'))
    assert summary['ticks'] >= 100 and summary['recorded_ticks'] == 0
    # the K_GL replayed equals the one the recorded commands carried (no excitation)
    out = bag.ReadResult()
    replayed = [m for m in bag.read_messages(tmp_path / 'replay.mcap', None, out)]
    topics = {m.topic for m in replayed}
    assert {'/kite_state', '/roll_cmd', '/replay/guidance', '/replay/roll_cmd',
            '/replay/mpc_decision'} <= topics
    stamps = sorted(m.publish_time for m in replayed if m.topic == '/replay/guidance')
    by_stamp = {m.publish_time: dict(zip(m.message.name, m.message.position))['K_GL']
                for m in replayed if m.topic == '/replay/guidance'}
    # each command was K_GL of the newest state before it was sent: the same number
    matched = []
    for m in replayed:
        if m.topic == '/roll_cmd':
            k = bisect.bisect_right(stamps, m.publish_time) - 1
            if k >= 0:
                matched.append(abs(by_stamp[stamps[k]] - m.message.data))
    assert len(matched) > 100 and max(matched) == 0.0
    # and the MPC ticked on them: its commands are K_GL or its own, within psi_max
    assert summary['mpc_share'] > 0.5
    assert np.all(np.abs(summary['roll']) <= values['kite.psi_max'] + 1e-12)


def test_replay_runs_both_ticks_of_a_state_the_live_node_ticked_twice_on(values, tmp_path):
    # a late timer ticks twice on one state, the second 20 ms after the first: the replay
    # must run both, each at its own time, or its warm start and rate limit part from the
    # live chain's (the recorded decisions here come from the replay's own tick)
    plant = replace(params.plant_params(values), fidelity='realistic')
    flight = tmp_path / 'flight.mcap'
    simulate_flight(flight, values, plant, duration=3.0)
    live, recorded = rp.Replayer(values, budget=1.0), tmp_path / 'live.mcap'
    writer = bag.BagWriter(str(recorded))
    writer.add_topic('/kite_state', bag.TOPICS['kite_state'])
    writer.add_topic('/mpc_decision', bag.TOPICS['mpc_decision'])
    written = 0
    try:
        for k, m in enumerate(bag.read_messages(flight, ('kite_state',))):
            msg, stamp = m.message, rp._stamp_ns(m.message)
            writer.write('/kite_state', bag.joint_state_dict(
                stamp, msg.name, msg.position, msg.velocity), m.log_time, m.publish_time)
            at, rate = dict(zip(msg.name, msg.position)), dict(zip(msg.name, msg.velocity))
            g = live.on_state(stamp, at['azimuth'], at['elevation'], rate['azimuth'],
                              rate['elevation'])
            for age in ((0.005, 0.025) if k in (3, 20) else (0.005,)) if g else ():
                roll, law, _ = live.tick(g, stamp * 1e-9 + age)
                ns = stamp + int(age * 1e9)
                writer.write('/mpc_decision', bag.diagnostic_dict(
                    stamp, 'mpc: decision', 0, law,
                    {'law': law, 'roll_cmd': repr(roll), 'input_age': repr(age)}), ns, ns)
                written += 1
    finally:
        writer.close()
        live.close()
    summary = rp.replay(str(recorded), values, str(tmp_path / 'replay.mcap'), budget=1.0)
    assert summary['ticks'] == summary['recorded_ticks'] == written > 50
    assert np.max(np.abs(summary['roll'] - summary['recorded'])) < 1e-12


def test_report_of_an_evaluation_run_bag_equals_the_report_of_its_csv(tmp_path):
    n = 300
    time = np.arange(n) * 0.05
    d = 15.0 * np.exp(-time / 2.0) * np.cos(time)
    law = np.array(['mpc'] * n, dtype=object)
    law[::7] = 'guidance'
    reason = np.array([''] * n, dtype=object)
    reason[::7] = 'late'
    roll = 0.2 * np.sin(time)
    tr = mt.Trajectory(time=time, phi=0.1 * np.sin(time), beta=np.full(n, 0.45), d=d,
                       eta=np.zeros(n), eta2=0.1 * np.exp(-time), region=np.ones(n),
                       k_gl=roll * 0.9, roll_cmd=roll, law=law, reason=reason,
                       solve_time=np.full(n, 0.002), objective=np.ones(n),
                       baseline_objective=np.ones(n), speed=np.full(n, 25.0),
                       step_time=np.full(n, 0.003), meta={'scenario': 'x'})
    mt.write_csv(tr, tmp_path / 'run.csv')
    trajectory_bag(tr, tmp_path / 'run.mcap', command_delay=0.01)
    a = run_report.summarize(read_flight(tmp_path / 'run.mcap').ticks)
    b = run_report.summarize(read_flight(tmp_path / 'run.csv').ticks)
    assert a['ticks'] == b['ticks'] == n and a['fallbacks'] == b['fallbacks'] == {'late': 43}
    for key in ('capture_time_s', 'steady_rms_d_m', 'roll_rate_rms_rad_s', 'mpc_share'):
        assert a[key] == pytest.approx(b[key], rel=1e-6), key   # stamps in whole ns
    latency = read_flight(tmp_path / 'run.mcap').latency
    assert latency == pytest.approx(np.full(n, 0.01), abs=1e-6)


def test_report_refuses_what_it_cannot_report_with_exit_code_2(tmp_path, capsys, values):
    text = tmp_path / 'x.txt'
    text.write_text('a,b\n1,2\n')
    assert flight_report.main([str(text)]) == 2
    assert 'missing columns' in capsys.readouterr().err
    plant = replace(params.plant_params(values), fidelity='paper')
    no_ticks = tmp_path / 'no_ticks.mcap'
    simulate_flight(no_ticks, values, plant, duration=2.0)
    assert flight_report.main([str(no_ticks)]) == 2
    assert 'no mpc_decision ticks' in capsys.readouterr().err
    assert flight_report.main([str(tmp_path / 'missing.mcap')]) == 2


def test_the_flight_log_tools_import_without_ros():
    import subprocess
    import sys
    code = ('import sys; import kite_mpc.bag, kite_mpc.flightlog.identify, '
            'kite_mpc.flightlog.report, kite_mpc.flightlog.replay, kite_mpc.flightlog.simflight; '
            'sys.exit(int("rclpy" in sys.modules))')
    assert subprocess.run([sys.executable, '-c', code]).returncode == 0
