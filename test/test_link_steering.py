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

"""The steering buffer's core (kite_mpc.steering) and the roll plan (kite_mpc.nodes.plan)."""

from dataclasses import replace
import math

import numpy as np
import pytest

from kite_mpc.nodes import parameters as params
from kite_mpc.nodes.plan import parse_plan, plan_message, plan_rolls
from kite_mpc.nodes.steering_buffer import steering_params
from kite_mpc.steering import check_plan, SteeringBuffer
from test_model_options import straight_response

VALUES = params.load_yaml_values(params.default_params_file())
P = replace(steering_params(VALUES), rate_max=math.inf)   # the logic, not the actuator
H = VALUES['mpc.horizon'] / VALUES['mpc.intervals']      # [s] plan step


def plan(stamp, rolls, first=0.02):
    return check_plan(stamp, [first + k * H for k in range(len(rolls))], rolls, P.psi_max)


def test_the_plan_is_played_point_by_point_for_the_current_time():
    b = SteeringBuffer(P)
    assert b.output(0.0) == (None, 'none')         # nothing came: nothing is sent
    rolls = [0.01 * k for k in range(20)]
    assert b.offer_plan(plan(10.0, rolls))
    assert b.output(10.0) == (rolls[0], 'plan')    # before its first point: the first
    for k in (0, 1, 5):
        assert b.output(10.02 + k * H + 1e-6) == (rolls[k], 'plan')


def test_past_the_age_bound_the_last_command_is_held_then_the_safe_roll_flies():
    b = SteeringBuffer(P)
    rolls = [-0.1] * 40                             # a plan longer than max_age
    b.offer_plan(plan(10.0, rolls))
    assert b.output(10.0 + P.max_age - 1e-6)[1] == 'plan'
    assert b.output(10.0 + P.max_age + 1e-3) == (-0.1, 'hold')
    assert b.output(10.0 + P.safe_after - 1e-3)[1] == 'hold'
    roll, mode = b.output(10.0 + P.safe_after + 1e-3)
    assert mode == 'safe' and roll == -P.safe_roll   # in the last turn direction
    assert b.safe_delay_max == pytest.approx(P.safe_after + 1e-3)
    assert b.safe_entered == 1 and b.output(100.0) == (-P.safe_roll, 'safe')
    assert b.safe_entered == 1
    b.offer_plan(plan(100.0, [0.2] * 5))            # the link is back: the plan flies
    assert b.output(100.05) == (0.2, 'plan') and b.safe_since is None


def test_a_short_plan_ends_at_its_last_point_plus_one_step():
    b = SteeringBuffer(P)
    b.offer_plan(plan(10.0, [0.05, 0.06], first=0.0))
    assert b.plan.end == pytest.approx(10.0 + 2 * H)
    assert b.output(10.0 + 2 * H - 1e-6) == (0.06, 'plan')
    assert b.output(10.0 + 2 * H + 1e-6) == (0.06, 'hold')
    assert b.output(10.0 + 2 * H + P.hold + 1e-3)[1] == 'safe'


def test_late_and_repeated_plans_are_refused_by_their_time():
    b = SteeringBuffer(P)
    assert b.offer_plan(plan(10.0, [0.1] * 5))
    assert not b.offer_plan(plan(9.95, [0.2] * 5))    # delivered out of order
    assert not b.offer_plan(plan(10.0, [0.2] * 5))    # a duplicate
    assert b.rejected == {'old_plan': 1, 'duplicate_plan': 1}
    assert b.output(10.03)[0] == 0.1


def test_without_a_plan_the_plain_command_is_held_within_the_same_bounds():
    b = SteeringBuffer(P)
    assert b.offer_command(0.15, 5.0)
    assert b.output(5.0 + P.max_age - 1e-3) == (0.15, 'command')
    assert b.output(5.0 + P.max_age + 1e-3) == (0.15, 'hold')
    assert b.output(5.0 + P.safe_after + 1e-3) == (P.safe_roll, 'safe')
    assert not b.offer_command(math.nan, 6.0) and not b.offer_command(10.0, 6.0)
    assert b.rejected == {'bad_command': 2}


def test_a_current_plan_wins_over_a_plain_command_and_the_rate_limit_holds():
    b = SteeringBuffer(replace(P, rate_max=1.0))
    b.offer_plan(plan(10.0, [0.0] * 20))
    b.offer_command(0.2, 10.01)
    assert b.output(10.02) == (0.0, 'plan')
    b.offer_plan(plan(10.05, [0.2] * 20))
    roll, _ = b.output(10.12)                       # 0.1 s at 1 rad/s: 0.1 of the 0.2
    assert roll == pytest.approx(0.1)


@pytest.mark.parametrize('offsets, rolls, code', [([], [], 'empty'),
                                                  ([0.0, 0.0], [0.1, 0.1], 'not_increasing'),
                                                  ([0.0], [math.nan], 'non_finite'),
                                                  ([0.0], [1.5], 'out_of_range')])
def test_unusable_plans_are_refused_with_a_reason(offsets, rolls, code):
    with pytest.raises(ValueError, match=code):
        check_plan(1.0, offsets, rolls, P.psi_max)


class _Tick:
    def __init__(self, result, law='mpc', roll=0.05, reason=''):
        self.tick_time, self.roll, self.law, self.result, self.output = 100.04, roll, law, \
            result, None
        self.reason = reason
        self.sample = type('S', (), {'stamp_ns': 100_000_000_000})


def test_the_plan_message_carries_the_rollout_as_rolls_from_the_state_stamp():
    # the expected values come from the plan's definition, not from plan.py's formula:
    # rolls chosen by hand; the rollout's a_s + u of each interval made from them by the
    # model's forward map (local_model.accel_from_roll: a = F_L sin(psi) / m), as the
    # ratio to the largest acceleration abar = a(psi_max) that MpcResult.accel_ratio is
    from kite_mpc import local_model as lm
    lift, mass, psi_max = 4000.0, 20.0, P.psi_max
    abar = lm.accel_from_roll(psi_max, lift, mass, psi_max)
    wanted = [0.05, 0.1, -0.1, 0.2, 0.0, -0.25, 0.15, 0.01, -0.02, 0.03,
              0.12, -0.12, 0.08, 0.0, -0.05, 0.2, 0.1, -0.1, 0.05, 0.0]
    ratio = np.array([lm.accel_from_roll(r, lift, mass, psi_max) / abar for r in wanted])
    ratio[7], ratio[8] = 1.3, -1.1     # beyond the largest acceleration: +-psi_max (clipped)
    wanted[7], wanted[8] = psi_max, -psi_max
    tick = _Tick(type('R', (), {'accel_ratio': ratio}))   # tick 40 ms after the stamp
    link_delay = 0.03
    offsets, rolls = plan_rolls(tick, P.psi_max, 0.1, link_delay)
    # point k is due 40 ms (the tick after the stamp) + 30 ms (link_delay) + k 0.1 s
    assert offsets == pytest.approx([0.07 + 0.1 * k for k in range(20)], abs=1e-12)
    assert offsets[:3] == pytest.approx([0.07, 0.17, 0.27]) and offsets[-1] == pytest.approx(1.97)
    assert rolls[0] == 0.05                           # point 0 is the tick's roll_cmd
    assert rolls == pytest.approx(wanted, abs=1e-12)
    parsed = parse_plan(plan_message(tick.sample.stamp_ns, offsets, rolls), P.psi_max)
    assert parsed.stamp == 100.0 and parsed.rolls == pytest.approx(rolls)
    assert parsed.offsets == pytest.approx(offsets, abs=1e-9)
    # played by the message's meaning: roll k from stamp + offset k until the next point
    # (a zero-order hold), the first point before the plan starts, the last for one step
    b = SteeringBuffer(replace(P, max_age=5.0))       # the whole 2 s plan within its age
    assert b.offer_plan(parsed)
    assert b.output(100.0 + 0.02) == (0.05, 'plan')       # before point 0 is due
    for k in range(20):
        assert b.output(100.0 + 0.07 + 0.1 * k + 0.001) == (pytest.approx(wanted[k]), 'plan')
        assert b.output(100.0 + 0.07 + 0.1 * k + 0.099)[0] == pytest.approx(wanted[k])
    assert b.output(100.0 + 1.97 + 0.1 + 0.001)[1] == 'hold'   # the last point + one step
    held = plan_rolls(_Tick(None, law='manual', roll=0.1, reason='manual'), P.psi_max, H)
    assert held[1] == [0.1, 0.1]                      # no rollout flies: held one step
    assert held[0] == pytest.approx([0.04, 0.04 + H])
    assert plan_rolls(_Tick(None, law='hold', reason='stale'), P.psi_max, H) is None


def test_the_state_age_enters_the_prediction_before_the_dead_time():
    """x0 is flown over the state's age, then the dead time, with the commands sent."""
    from kite_mpc import local_model as lm
    from kite_mpc.local_model import KiteParams
    from kite_mpc.mpc import MpcController, MpcParams
    kite, delta, v = KiteParams(), 0.05, 25.0
    prm = replace(MpcParams(), intervals=10, horizon=1.0, jit=False, generated_solver=False,
                  native_handoff=False, dead_time=0.05, rate_limit=False, cost='lyapunov')
    lift = kite.lift_force(v)
    with MpcController(prm, kite, 20.0, delta) as ctrl:
        sent = [ctrl.step(2.0 + 0.1 * k, 0.03, v, lift, 1.0,
                          state_age=math.nan if k == 3 else None).roll for k in range(5)]
        aged = ctrl.step(3.0, -0.01, v, lift, 1.0, state_age=2 * delta)
    # the state is 0.1 s old: what acts over (stamp, now + dead time] was sent over
    # (now - 0.15 s, now], the last three commands, one period each
    d, eta2 = 3.0, -0.01
    for roll in sent[-3:]:
        accel = lm.accel_from_roll(roll, lift, kite.mass, kite.psi_max)
        d, eta2 = straight_response(d, eta2, accel, v, delta)
    assert aged.predicted[0, 0] == pytest.approx(d, abs=1e-6)
    assert aged.predicted[0, 1] == pytest.approx(eta2, abs=1e-7)
    assert abs(aged.predicted[0, 0] - 3.0) > 0.1     # the propagation did move it


def test_the_curvature_ahead_follows_the_path_from_q_and_starts_with_the_laws_own():
    from kite_mpc.nodes.plan import curvature_ahead
    from kite_mpc.path import make_path
    path = make_path(params.path_params(VALUES), VALUES['kite.tether_length'])
    n, v, s_q = VALUES['mpc.intervals'], 25.0, 0.3 * path.length
    kappa = curvature_ahead(path, s_q, v, H, n, at_q=0.0123)
    assert kappa.shape == (n,) and kappa[0] == 0.0123
    for k in (1, 7, n - 1):
        ahead = np.mod(s_q + v * k * H, path.length)
        assert kappa[k] == pytest.approx(float(path.curvature(ahead)))
    assert np.ptp(kappa) > 1e-3                     # the eight's turn changes ahead
    slower = curvature_ahead(path, s_q, v, H, n, 0.0123, speed_ahead=np.full(n, 0.5 * v))
    assert slower[2] == pytest.approx(kappa[1])      # half the speed: half the arc


def test_the_path_the_step_predicts_on_starts_where_x0_is_after_the_age_and_dead_time():
    # issue 33: x0 is propagated over the state's age, mpc.link_delay and the dead time;
    # a curvature taken at the stale Q made a known 50 ms each way cost 0.17 m (0.03 m
    # lossless) on the paper plant, with or without the age compensation (0.035 m so)
    from types import SimpleNamespace
    from kite_mpc.nodes.plan import curvature_ahead, PlanPublisher
    from kite_mpc.path import make_path
    path = make_path(params.path_params(VALUES), VALUES['kite.tether_length'])
    n, v, s_q, lead = VALUES['mpc.intervals'], 25.0, 0.3 * path.length, 0.15
    kappa = curvature_ahead(path, s_q, v, H, n, at_q=0.0123, lead=lead)
    for k in (0, 1, n - 1):
        s_k = np.mod(s_q + v * (lead + k * H), path.length)
        assert kappa[k] == pytest.approx(float(path.curvature(s_k)))
    dead = 0.05
    controller = SimpleNamespace(model=SimpleNamespace(dead_time=dead), intervals=n,
                                 ocp=SimpleNamespace(step=H))
    sample = SimpleNamespace(s_q=s_q, speed=v, curvature=0.0123)
    plan = PlanPublisher.__new__(PlanPublisher)
    for ahead in (False, True):
        plan._values = {'mpc.curvature_ahead': ahead}
        fresh = plan.curvature(controller, path, sample, None, state_age=None)
        aged = plan.curvature(controller, path, sample, None, state_age=0.1)
        here = float(path.curvature(np.mod(s_q + v * (0.1 + dead), path.length)))
        assert np.ravel(fresh)[0] == 0.0123       # no link options: the law's own at Q
        assert np.ravel(aged)[0] == pytest.approx(here)       # aged: where x0 is
        assert abs(here - 0.0123) > 1e-4
        assert np.size(aged) == (n if ahead else 1)


def test_the_fallback_over_a_link_is_k_gl_where_x0_is_not_at_the_stale_state():
    from types import SimpleNamespace
    from kite_mpc.nodes.plan import guidance_at_x0
    psi_max = VALUES['kite.psi_max']
    rollout = SimpleNamespace(accel_ratio=np.array([0.5, 0.4]))    # K_GL's, from x0
    assert guidance_at_x0(rollout, psi_max, 0.3) == pytest.approx(
        math.asin(0.5 * math.sin(psi_max)))
    assert guidance_at_x0(SimpleNamespace(accel_ratio=np.array([1.7])), psi_max,
                          0.3) == pytest.approx(psi_max)             # clipped
    for none in (SimpleNamespace(accel_ratio=None), SimpleNamespace(),
                 SimpleNamespace(accel_ratio=np.array([math.nan]))):
        assert guidance_at_x0(none, psi_max, 0.3) == 0.3             # the law's own


def test_a_new_plan_is_spliced_onto_the_command_flying_at_a_bounded_rate():
    # issue 40 item 2: a newer plan's command for now differs from the one going out;
    # the step between them decays at `rate` instead of reaching the actuator at once
    from kite_mpc.nodes.plan import splice_plan
    rate, tick = 0.5, 0.025                        # [rad/s], [s] (steering.rate 40 Hz)
    wanted = [0.1, 0.1, 0.12, 0.12, 0.15, 0.15, 0.15, 0.1, 0.05, 0.0] * 2
    new = plan(50.0, wanted, first=0.02)           # points at 50.02 + 0.1 k
    now = 50.3                                     # the plan arrives 0.3 s after its stamp
    flying = -0.1                                  # what went out last
    spliced = splice_plan(new, now, flying, rate, tick, P.psi_max)
    assert spliced.issued == new.issued and spliced.end == pytest.approx(new.end)
    # by hand: the step is flying - wanted[2] (point 2 is due at 50.22) = -0.22 rad, gone
    # after 0.22 / 0.5 = 0.44 s; in between the offset left at t is -(0.22 - 0.5 (t - now))
    step = flying - 0.12
    b = SteeringBuffer(P)                           # no actuator rate limit: the splice's own
    assert b.offer_plan(spliced)
    ticks = [now + k * tick + 1e-6 for k in range(int(0.68 / tick))]   # within max_age
    out = [b.output(t)[0] for t in ticks]
    assert out[0] == pytest.approx(flying)         # continuous at the splice
    for k, roll in enumerate(out):
        left = max(0.0, abs(step) - rate * k * tick)
        assert roll == pytest.approx(new.at(ticks[k]) - left, abs=1e-9), k
    own = [new.at(t) for t in ticks]
    splice_rate = [abs((a - a0) - (b1 - b0)) / tick
                   for a0, a, b0, b1 in zip(out, out[1:], own, own[1:])]
    assert max(splice_rate) <= rate + 1e-9          # the splice adds at most `rate`
    assert out[int(0.45 / tick) + 1:] == pytest.approx(own[int(0.45 / tick) + 1:])
    # unspliced, the whole step would go out in one tick: 8.8 rad/s
    assert abs(new.at(now) - flying) / tick > 8.0
    # nothing to splice: the plan itself; a splice never leaves +-psi_max
    assert splice_plan(new, now, new.at(now), rate, tick, P.psi_max) is new
    edge = splice_plan(plan(50.0, [P.psi_max] * 20), now, -P.psi_max, rate, tick, P.psi_max)
    assert max(map(abs, edge.rolls)) <= P.psi_max
    assert edge.rolls[-1] == P.psi_max and edge.end == pytest.approx(new.end)
