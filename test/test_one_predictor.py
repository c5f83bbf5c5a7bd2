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
One owner per delay (issue 39 item 2; docs/design.md, "Who predicts over the delays").

Through the nodes' own pieces, headless: the guidance node's law (GuidanceCore), its
message, the mpc node's MpcController step. The guidance message's state is the state
itself and only its K_GL is predicted over guidance.command_delay; the MPC predicts its
x0 over mpc.dead_time once. With both set to the same delay (as ``identify`` writes
them), the MPC's x0 is the state predicted over that delay, once, and the K_GL that
flies alone is the law at that same predicted state. A loop in which guidance and MPC
both predict puts x0 twice the delay ahead: these tests fail then.
"""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc.evaluation import scenarios as sc
from kite_mpc.nodes import parameters as params

COMMAND = 0.12      # [rad] the roll held by the test's kite
PERIOD = 0.05       # [s] the MPC's period


def _values(**changes):
    values = params.load_layered(sc.default_config_file())
    values.update({'mpc.mode': 'guidance', 'mpc.jit': False, 'mpc.native_handoff': False,
                   'mpc.generated_solver': False, 'estimator.enabled': False})
    values.update(changes)
    return values


def _fly_node_pieces(values, ticks=12):
    """
    Fly a kite with COMMAND held through the guidance node's law and message and the MPC.

    Return (x0 of the last step, its measurement, the guidance sample of it, the result).
    """
    from kite_mpc.mpc import MpcController
    from kite_mpc.nodes import messages as msgs
    from kite_mpc.nodes.guidance_node import GuidanceCore
    from kite_mpc.plant import KitePlant, PlantParams
    core = GuidanceCore(values)
    plant = KitePlant(PlantParams(tether_length=core.radius), core.kite)
    # 4 m left of the eight, 0.3 rad off its tangent: d moves ~7 m/s, eta2 turns
    plant.reset(*sc.initial_state(core.path, 0.1 * core.path.length, 4.0, 0.3))
    controller = MpcController(params.mpc_params(values), core.kite,
                               lookahead=values['guidance.lookahead'],
                               sample_period=values['mpc.sample_period'])
    try:
        for k in range(ticks):
            m = plant.measure()
            out = core.law.compute(m, COMMAND)     # the guidance node's _on_state
            sample = msgs.parse_guidance(msgs.guidance_message(int(k * PERIOD * 1e9), out,
                                                               math.nan))
            # the mpc node's _solve on the shipped loop (no link options)
            result = controller.step(sample.d, sample.eta2, sample.speed, sample.lift, 1.0,
                                     curvature=sample.curvature, guidance_accel=sample.a_s)
            controller.command_sent(COMMAND)       # what went out: the kite's command
            if k + 1 < ticks:
                plant.advance(COMMAND, PERIOD)
    finally:
        controller.close()
    return np.asarray(result.predicted[0]), m, sample, result


def _law_at(values, meas):
    """Return the guidance law's output at ``meas`` (a law of its own: a fresh tracker)."""
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.path import make_path
    radius = values['kite.tether_length']
    path = make_path(params.path_params(values), radius)
    law = GuidanceLaw(path, params.kite_params(values), params.guidance_params(values), radius)
    return law.compute(meas.phi, meas.beta, meas.phi_dot, meas.beta_dot)


def _ahead(values, meas, delay):
    from kite_mpc.delay import predict_measurement
    return predict_measurement(meas, COMMAND, delay, params.kite_params(values),
                               values['kite.tether_length'])


def _check_once(values, delay):
    """Check that the MPC's x0 and the K_GL that flies lie ``delay`` ahead, once."""
    from kite_mpc.nodes.plan import guidance_at_x0
    x0, meas, sample, result = _fly_node_pieces(values)
    raw = _law_at(values, meas)
    once = _law_at(values, _ahead(values, meas, delay))
    twice = _law_at(values, _ahead(values, meas, 2.0 * delay))
    # the message's state is the state's own: the MPC's input
    assert sample.d == pytest.approx(float(raw.d), abs=1e-9)
    assert sample.eta2 == pytest.approx(float(raw.eta2), abs=1e-9)
    assert sample.a_s == pytest.approx(float(raw.a_s), abs=1e-9)
    # the test has power: one delay moves d and eta2 well beyond the tolerances below
    step_d, step_e = abs(float(once.d - raw.d)), abs(float(once.eta2 - raw.eta2))
    assert step_d > 0.3 and step_e > 0.02, (step_d, step_e)
    # x0 (the local model through the commands sent) is the state one delay ahead
    err = (abs(x0[0] - float(once.d)), abs(x0[1] - float(once.eta2)))
    assert err[0] < 0.1 * step_d and err[1] < 0.2 * step_e, \
        (err, step_d, step_e, x0, float(twice.d))
    # K_GL alone (mode guidance: the message's) is the law at that predicted state, and
    # K_GL at x0 (the MPC's own u = 0: its local model there) is nearer it than the state's
    assert sample.K_GL == pytest.approx(float(once.roll), abs=1e-9)
    assert abs(sample.K_GL - float(raw.roll)) > 1e-3
    at_x0 = guidance_at_x0(result, values['kite.psi_max'], math.nan)
    assert at_x0 == pytest.approx(sample.K_GL, abs=0.5 * abs(sample.K_GL - float(raw.roll)))


def test_guidance_and_mpc_do_not_both_predict_over_the_dead_time():
    delay = 0.09
    _check_once(_values(**{'guidance.command_delay': delay, 'mpc.dead_time': delay}), delay)


def _found(latency, dead_time, kite):
    from kite_mpc.flightlog import identify as idf
    gain = 0.5 * kite.air_density * kite.wing_area * kite.lift_coefficient / kite.mass
    return idf.Identified(
        dead_time=dead_time, dead_time_interval=(dead_time - 0.01, dead_time + 0.01),
        roll_lag=0.25, roll_lag_interval=(0.2, 0.3), rate_limit=math.inf,
        rate_limit_interval=(0.6, math.inf), saturation=0.0, rate_on_command=False,
        turn_gain=gain, turn_gain_se=0.001, gravity=0.0, gravity_se=0.2, bias=0.0, r2=0.95,
        position_noise=0.3, velocity_noise=0.3, noise_samples=6000, duration=80.0,
        commands=1600, excitation=0.2, latency=latency)


def test_the_profile_identify_writes_is_flown_with_the_delay_counted_once(tmp_path):
    from kite_mpc.flightlog import profile
    latency, dead_time = 0.035, 0.055
    base = params.load_layered(sc.default_config_file())
    out = tmp_path / 'kite.yaml'
    found = _found(latency, dead_time, params.kite_params(base))   # the shipped kite's gain
    out.write_text(profile.parameter_file(found, base, 'x.mcap'))
    loaded = params.load_layered(sc.default_config_file(), str(out))
    delay = latency + dead_time
    # in the terms of one owner per delay: K_GL's and the MPC's from the state's stamp,
    # the filter's model the actuator's dead time alone
    assert loaded['guidance.command_delay'] == pytest.approx(delay)
    assert loaded['mpc.dead_time'] == pytest.approx(delay)
    assert loaded['estimator.dead_time'] == pytest.approx(dead_time)
    # the nodes' pieces fly it with the delay counted once
    values = _values(**{k: loaded[k] for k in ('guidance.command_delay', 'mpc.dead_time')})
    _check_once(values, delay)
    # and so does the headless loop, from the same file
    setup = sc.load_setup(str(out))
    assert setup.guidance.command_delay == pytest.approx(delay)
    assert setup.mpc.dead_time == pytest.approx(delay)
    _check_headless(setup)


class _Spy:
    """A K_GL controller that keeps every Observation it was given."""

    name = 'spy'
    uses_mpc = False

    def __init__(self):
        self.seen = []

    def reset(self):
        self.seen.clear()

    def close(self):
        pass

    def command(self, obs):
        from kite_mpc.evaluation.controllers import Decision
        self.seen.append(obs)
        return Decision(roll=float(obs.k_gl), law='guidance')


def _check_headless(setup):
    """Check the headless loop: the MPC's input is the state's, K_GL predicted (not both)."""
    from kite_mpc import local_model as lm
    scenario = replace(sc.scenarios_by_name(['eight_paper'])[0], duration=3.0)
    spy = _Spy()
    sc.simulate(setup, scenario, spy, seed=1)
    kite, L0 = setup.kite, setup.lookahead
    ahead = state = 0
    for obs in spy.seen:
        # d, eta and a_s come from one state (eq. 11 at eta2 = eta - atan(d / L0))
        a_s = float(lm.guidance_accel(obs.d, obs.eta - math.atan(obs.d / L0), obs.speed, L0,
                                      obs.lift, kite.mass, kite.psi_max,
                                      setup.guidance.saturation))
        state += abs(a_s - obs.a_s) < 1e-9
        # ... and K_GL does not: it is the law at the state predicted over the delay
        at_state = float(lm.roll_from_accel(obs.a_s, obs.lift, kite.mass, kite.psi_max))
        ahead += abs(obs.k_gl - at_state) > 1e-4
    n = len(spy.seen)
    assert n >= 50 and state == n and ahead >= 0.9 * n, (n, state, ahead)


def test_replay_flies_the_guidance_node_law_k_gl_alone_predicted(tmp_path):
    # replay on a recorded flight with guidance.command_delay: the replayed guidance is the
    # state's own (d as with no delay), only K_GL differs (the law at the predicted state)
    from kite_mpc import bag
    from kite_mpc.flightlog import replay as rp
    from kite_mpc.flightlog.simflight import simulate_flight
    values = _values()
    plant = replace(params.plant_params(values), fidelity='realistic')
    flight = tmp_path / 'flight.mcap'
    simulate_flight(flight, values, plant, duration=2.0)
    states = []
    for m in bag.read_messages(flight, ('kite_state',)):
        at = dict(zip(m.message.name, m.message.position))
        rate = dict(zip(m.message.name, m.message.velocity))
        states.append((rp._stamp_ns(m.message), at['azimuth'], at['elevation'],
                       rate['azimuth'], rate['elevation']))
    outs = {}
    for delay in (0.0, 0.1):
        replayer = rp.Replayer(dict(values, **{'guidance.command_delay': delay}))
        try:
            replayer.command(0.0, COMMAND)
            outs[delay] = [replayer.on_state(*s) for s in states]
        finally:
            replayer.close()
    pairs = [(a, b) for a, b in zip(outs[0.0], outs[0.1]) if a is not None and b is not None]
    assert len(pairs) > 30
    assert max(abs(a.d - b.d) + abs(a.eta2 - b.eta2) for a, b in pairs) < 1e-12
    assert max(abs(a.roll - b.roll) for a, b in pairs) > 1e-3
