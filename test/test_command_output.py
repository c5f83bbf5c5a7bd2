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
The output stage (kite_mpc.command_output) without ROS: priority, rate limit, envelope.

Envelope > manual > mode; every command within roll_rate_max * delta of the one before;
the escape's turn in the plant's frames; and on the simulated kite (the evaluation's
loop): from low starts heading down, a law that flies wings level reaches the ground
without the envelope and not with it.
"""

from dataclasses import fields, replace
import math

import numpy as np
import pytest

from kite_mpc import command_output as co
from kite_mpc.nodes import parameters as params
from kite_mpc.plant import kinematics

SHIPPED = params.load_yaml_values(params.default_params_file())
KITE = params.kite_params(SHIPPED)
PSI, RATE = KITE.psi_max, KITE.roll_rate_max     # [rad], [rad/s]
DELTA = SHIPPED['mpc.sample_period']             # [s]
STEP = RATE * DELTA                              # [rad] largest change per tick
INSIDE = co.Pose(0.0, math.radians(30.0), 0.0, 0.0)   # above the crossing, flying up


def _stage(**envelope):
    p = params.output_params(SHIPPED)
    return co.CommandOutput(replace(p, envelope=replace(p.envelope, **envelope)))


def _run(stage, rolls, t0=0.0, pose=INSIDE, d=0.0, manual=None):
    """Decide one tick per delta for each law roll; return the Outputs."""
    out = []
    for k, roll in enumerate(rolls):
        now = t0 + k * DELTA
        if pose is not None:
            stage.observe(replace(pose, time=now))
        if manual is not None and manual(k) is not None:
            stage.offer_manual(manual(k), now)
        out.append(stage.decide(roll, 'mpc', '', now, d))
    return out


@pytest.mark.parametrize('cls, prefix', [('ManualParams', 'manual.'),
                                         ('EnvelopeParams', 'envelope.')])
def test_core_defaults_are_the_shipped_yaml_and_every_field_a_parameter(cls, prefix):
    klass = getattr(co, cls)
    for f in fields(klass):
        assert prefix + f.name in params.SPEC_BY_NAME, f.name
        assert f.default == SHIPPED[prefix + f.name], f.name


def test_every_command_moves_at_most_the_rate_limit_and_reaches_the_target():
    stage = _stage()
    outs = _run(stage, [PSI] * 10 + [-PSI] * 15)
    sent = np.array([0.0] + [o.roll for o in outs])   # from neutral
    assert np.max(np.abs(np.diff(sent))) <= STEP + 1e-12
    n = math.ceil(PSI / STEP - 1e-9)
    assert outs[n - 2].roll < PSI and outs[n - 1].roll == pytest.approx(PSI)
    assert outs[n - 1].limited is False and outs[0].limited is True
    assert outs[-1].roll == pytest.approx(-PSI)
    assert all(o.source == co.SOURCE_MODE and o.law == 'mpc' for o in outs)


def test_a_shorter_interval_allows_a_proportionally_smaller_step_and_psi_max_holds():
    stage = _stage()
    stage.observe(INSIDE)
    stage.decide(0.0, 'mpc', '', 0.0, 0.0)
    out = stage.decide(1.0, 'mpc', '', 0.4 * DELTA, 0.0)      # early tick, beyond psi_max
    assert out.roll == pytest.approx(0.4 * STEP) and out.requested == PSI
    out = stage.decide(math.nan, 'mpc', '', 1.4 * DELTA, 0.0)  # never sent: held
    assert out.roll == pytest.approx(0.4 * STEP)


def test_fresh_manual_wins_clipped_and_rate_limited_and_a_stale_one_never_wins():
    stage = _stage()
    timeout = stage.params.manual.timeout
    _run(stage, [0.0] * 3)
    stage.offer_manual(PSI, 3 * DELTA)                 # the pilot: full right
    outs = _run(stage, [-0.1] * 4, t0=3 * DELTA)
    assert [o.source for o in outs] == [co.SOURCE_MANUAL] * 4
    assert [o.reason for o in outs] == [co.REASON_MANUAL] * 4
    assert [o.roll for o in outs] == pytest.approx([STEP * (k + 1) for k in range(4)])
    assert all(o.law_roll == -0.1 for o in outs)        # the law still runs underneath
    late = stage.decide(-0.1, 'mpc', '', 3 * DELTA + timeout + 1e-6, 0.0)
    assert late.source == co.SOURCE_MODE                # older than manual.timeout
    fresh = co.CommandOutput(stage.params)
    fresh.offer_manual(0.1, 0.0)
    assert fresh.decide(0.0, 'mpc', '', timeout, 0.0).source == co.SOURCE_MANUAL


def test_return_from_manual_is_bumpless():
    stage = _stage()
    outs = _run(stage, [-PSI] * 40, manual=lambda k: PSI if k < 15 else None)
    sent = np.array([o.roll for o in outs])
    assert np.max(np.abs(np.diff(sent))) <= STEP + 1e-12
    back = [k for k, o in enumerate(outs) if o.source == co.SOURCE_MODE]
    assert back and outs[back[0] - 1].roll == pytest.approx(PSI)   # manual ended at +psi_max
    assert outs[-1].roll == pytest.approx(-PSI)                      # ... and the law is back


@pytest.mark.parametrize('value, code', [(math.nan, 'non_finite'), (math.inf, 'non_finite'),
                                         (-math.inf, 'non_finite'),
                                         (PSI * 1.01, 'out_of_range'), (-2.0, 'out_of_range')])
def test_bad_manual_commands_are_rejected_counted_and_do_not_replace_a_good_one(value, code):
    stage = _stage()
    assert stage.offer_manual(0.05, 0.0) is None
    assert stage.offer_manual(value, 0.01) == code
    assert stage.manual.rejected[code] == 1 and stage.manual.accepted == 1
    out = stage.decide(0.0, 'mpc', '', 0.02, 0.0)
    assert out.source == co.SOURCE_MANUAL and out.requested == 0.05
    alone = _stage()
    alone.offer_manual(value, 0.0)
    assert alone.decide(0.0, 'mpc', '', 0.01, 0.0).source == co.SOURCE_MODE


def test_disabled_manual_input_is_ignored_and_counted():
    p = params.output_params(dict(SHIPPED, **{'manual.enabled': False}))
    stage = co.CommandOutput(p)
    assert stage.offer_manual(0.1, 0.0) == 'disabled'
    assert stage.decide(0.0, 'mpc', '', 0.01, 0.0).source == co.SOURCE_MODE


def _pose(beta_deg, phi_deg=0.0, heading_deg=0.0):
    return co.Pose(math.radians(phi_deg), math.radians(beta_deg), math.radians(heading_deg), 0.0)


def test_envelope_trips_below_the_elevation_and_clears_only_past_the_margin():
    stage = _stage()
    env = stage.params.envelope
    lo, margin = math.degrees(env.min_elevation), math.degrees(env.margin_angle)
    states = {}
    for name, beta in (('in', lo + 1.0), ('out', lo - 0.1), ('band', lo + 0.5 * margin),
                       ('clear', lo + margin + 0.01)):
        stage.observe(replace(_pose(beta), time=0.0))
        states[name] = stage.decide(0.0, 'mpc', '', 0.0, 0.0)
    assert states['in'].source == co.SOURCE_MODE and states['in'].envelope == 'inside'
    assert states['out'].source == co.SOURCE_ENVELOPE and states['out'].reason == 'envelope'
    assert states['out'].violation == 'elevation' and states['out'].envelope == 'tripped'
    assert states['band'].source == co.SOURCE_ENVELOPE       # hysteresis: still escaping
    assert states['clear'].source == co.SOURCE_MODE and stage.envelope.trips == 1


@pytest.mark.parametrize('pose, d, limit', [
    (_pose(30.0, phi_deg=62.0), 0.0, 'window_angle'),   # acos(cos 30 cos 62) = 66 deg
    (_pose(30.0), 151.0, 'distance'),
])
def test_envelope_trips_on_the_window_angle_and_on_the_distance(pose, d, limit):
    stage = _stage()
    stage.observe(pose)
    out = stage.decide(0.0, 'mpc', '', 0.0, d)
    assert out.source == co.SOURCE_ENVELOPE and out.violation == limit
    off = _stage(enabled=False)
    off.observe(pose)
    assert off.decide(0.0, 'mpc', '', 0.0, d).source == co.SOURCE_MODE


def test_envelope_has_priority_over_manual_and_a_stale_pose_is_not_judged():
    stage = _stage()
    stage.offer_manual(-PSI, 0.0)
    stage.observe(_pose(5.0))
    assert stage.decide(0.0, 'mpc', '', 0.0, 0.0).source == co.SOURCE_ENVELOPE
    fresh = _stage()
    fresh.observe(_pose(5.0))      # measured at t = 0, judged after mpc.state_timeout
    later = fresh.params.state_timeout + 0.01
    assert fresh.decide(0.0, 'mpc', '', later, 0.0).source == co.SOURCE_MODE


@pytest.mark.parametrize('heading_deg, sign', [(90.0, -1.0), (-90.0, 1.0), (160.0, -1.0),
                                               (-160.0, 1.0)])
def test_escape_turns_up_the_short_way_with_full_roll(heading_deg, sign):
    # low, below the escape point: "up" is north (heading 0); positive roll turns right
    p = params.output_params(SHIPPED)
    out, law = co.escape_command(_pose(8.0, heading_deg=heading_deg), 0.0, p)
    assert law == co.LAW_ESCAPE and out == pytest.approx(sign * PSI)


def test_escape_is_proportional_near_the_bearing_and_loiters_at_the_point():
    p = params.output_params(SHIPPED)
    env = p.envelope
    bearing = co.bearing(0.3, 0.2, env.escape_azimuth, env.escape_elevation)
    off = 0.5 * env.escape_heading_band
    roll, law = co.escape_command(co.Pose(0.3, 0.2, bearing - off, 0.0), 0.0, p)
    assert law == co.LAW_ESCAPE and roll == pytest.approx(0.5 * PSI)   # right, half roll
    at = co.Pose(env.escape_azimuth, env.escape_elevation + 0.5 * p.loiter_radius / p.radius,
                 1.0, 0.0)
    assert co.escape_command(at, -0.1, p) == (-env.loiter_roll, co.LAW_ESCAPE_LOITER)
    assert co.escape_command(None, 0.2, p) == (env.loiter_roll, co.LAW_ESCAPE_LOITER)


def test_heading_and_bearing_follow_the_plants_frames():
    radius, speed = 200.0, 25.0
    for beta, chi in ((0.3, 0.4), (0.5, -2.0), (0.2, 3.0)):
        phi_dot, beta_dot, _ = kinematics(beta, chi, 0.0, speed, radius, 1.0, 1.0)
        assert co.heading_from_rates(beta, phi_dot, beta_dot) == pytest.approx(chi)
    assert co.window_angle(0.5, 0.3) == pytest.approx(math.acos(math.cos(0.5) * math.cos(0.3)))
    assert co.bearing(0.0, 0.1, 0.0, 0.5) == pytest.approx(0.0)          # straight up
    assert co.bearing(0.0, 0.1, 0.3, 0.1) == pytest.approx(math.pi / 2, abs=0.05)   # east
    # flying wings level along the bearing (a great circle) reaches the point
    from kite_mpc.plant import KitePlant, PlantParams
    plant = KitePlant(PlantParams(tether_length=radius, speed=speed), KITE)
    start, goal = (-0.4, 0.15), (0.0, 0.45)
    plant.reset(phi=start[0], beta=start[1], heading=co.bearing(*start, *goal))
    far = co.arc_angle(*start, *goal) * radius
    plant.advance(0.0, far / speed)
    m = plant.true_state()
    assert co.arc_angle(m.phi, m.beta, *goal) * radius < 0.5


def test_escape_point_outside_the_envelope_is_refused():
    with pytest.raises(ValueError, match='escape point'):
        co.EnvelopeParams(escape_elevation=math.radians(11.0))
    with pytest.raises(params.ParameterError, match='envelope'):
        params.output_params(dict(SHIPPED, **{'envelope.escape_azimuth': math.radians(70.0)}))
    with pytest.raises(params.ParameterError, match='envelope.loiter_roll'):
        params.check_values(dict(SHIPPED, **{'envelope.loiter_roll': PSI * 1.5}))


# -- on the simulated kite: the evaluation's loop flies the output stage ------------------

def _low_start(setup, fraction, d, turn_deg, duration=15.0):
    """Return (scenario, start): the kite d [m] below the eight's lower edge, heading down."""
    from kite_mpc.evaluation import scenarios as sc
    scenario = replace(sc.scenarios_by_name(['eight_paper'])[0], duration=duration)
    path = sc.cached_path(setup.path, setup.tether_length)
    s0 = fraction * path.length
    _, _, tangent = path.offset_point(s0, d)
    eta2 = float(np.mod(tangent - math.pi - math.radians(turn_deg) + math.pi, 2 * math.pi)
                 - math.pi)    # the heading: straight down, turned by turn_deg
    return scenario, (s0, d, eta2)


#: (fraction of the path, d [m], heading from straight down [deg]): 13.6 deg and 8 deg up,
#: below both lobes
LOW_STARTS = [(0.375, 25.0, 30.0), (0.875, -25.0, 0.0), (0.375, 45.0, -30.0)]


@pytest.mark.parametrize('fraction, d, turn', LOW_STARTS)
def test_envelope_escape_keeps_the_simulated_kite_off_the_ground(fraction, d, turn):
    """Wings level (fixed-L1 guidance beyond L1) from low and heading down hits the ground."""
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.evaluation.controllers import make_controller
    setup = sc.load_setup()
    scenario, start = _low_start(setup, fraction, d, turn)
    assert math.degrees(sc.initial_state(sc.cached_path(setup.path, setup.tether_length),
                                         *start)[1]) < 14.0
    runs = {}
    for name, enabled in (('fixed_l1', False), ('fixed_l1', True), ('guidance', True)):
        s = replace(setup, envelope=replace(setup.envelope, enabled=enabled))
        c = make_controller(name, s.kite, s.lookahead, s.sample_period, s.budget, s.mpc)
        runs[name, enabled] = sc.simulate(s, scenario, c, seed=1, start=start)
    assert runs['fixed_l1', False].meta['at_edge'], 'the start must lead into the ground'
    assert all(law == 'fixed_l1' for law in runs['fixed_l1', False].law)
    for key in (('fixed_l1', True), ('guidance', True)):
        tr = runs[key]
        assert not tr.meta['at_edge'] and tr.meta['failure'] is None, key
        assert np.min(tr.beta) > math.radians(2.0), key
        rolls = np.asarray(tr.roll_cmd, dtype=float)
        assert np.max(np.abs(np.diff(rolls))) <= STEP + 1e-12, key
    escaped = runs['fixed_l1', True]
    laws = list(escaped.law)
    assert co.LAW_ESCAPE in laws and laws[-1] == 'fixed_l1'   # escaped, then back to the law
    reasons = [r for law, r in zip(laws, escaped.reason) if law.startswith('escape')]
    assert set(reasons) == {co.REASON_ENVELOPE}


def test_evaluation_commands_respect_the_rate_limit_on_the_realistic_eight():
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.evaluation.controllers import make_controller
    setup = sc.load_setup()
    scenario = replace(sc.scenarios_by_name(['eight_realistic'])[0], duration=6.0)
    c = make_controller('guidance', setup.kite, 8.0, setup.sample_period, setup.budget)
    tr = sc.simulate(replace(setup, guidance=replace(setup.guidance, lookahead=8.0)),
                     scenario, c, seed=2)
    steps = np.abs(np.diff(np.asarray(tr.roll_cmd, dtype=float)))
    assert np.max(steps) <= STEP + 1e-12
    assert np.sum(steps > 0.99 * STEP) > 5     # K_GL at L0 = 8 m on noise: the limit acts
