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

"""Conversion between core values and ROS messages, and the screening of inputs."""

from dataclasses import dataclass
import math

import pytest
from sensor_msgs.msg import JointState

from kite_mpc.nodes import messages as msgs


@dataclass(frozen=True)
class _Out:  # the fields of a core GuidanceOutput the message carries
    d: float = 3.0
    eta: float = 0.2
    eta2: float = 0.1
    L1: float = 30.15
    a_s: float = 4.0
    eta_bar: float = 0.7
    region: int = 1
    roll: float = -0.05
    speed: float = 25.0
    lift: float = 4400.0
    s_q: float = 120.0
    curvature: float = -0.004


def test_kite_state_round_trip_keeps_every_value():
    m = msgs.kite_state_message(1_500_000_123, 0.1, 0.5, -0.02, 0.03)
    s = msgs.parse_kite_state(m)
    got = (s.stamp_ns, s.phi, s.beta, s.phi_dot, s.beta_dot)
    assert got == (1_500_000_123, 0.1, 0.5, -0.02, 0.03)


def test_kite_state_is_read_by_name_not_by_index():
    m = msgs.kite_state_message(1, 0.1, 0.5, -0.02, 0.03)
    m.name = ['elevation', 'azimuth']
    m.position = [0.5, 0.1]
    m.velocity = [0.03, -0.02]
    s = msgs.parse_kite_state(m)
    assert (s.phi, s.beta, s.phi_dot, s.beta_dot) == (0.1, 0.5, -0.02, 0.03)


def test_true_and_estimated_state_round_trip_and_read_as_kite_state():
    from kite_mpc.plant import KiteMeasurement
    m = KiteMeasurement(phi=0.1, beta=0.5, phi_dot=-0.02, beta_dot=0.03, speed=25.0,
                        heading=1.2, roll=-0.1, time=0.0, at_edge=False)
    std = (1e-3, 2e-3, 0.01, 0.3, 0.02)
    s = msgs.parse_full_state(msgs.full_state_message(7, m, std))
    assert (s.stamp_ns, s.phi, s.beta, s.phi_dot, s.beta_dot) == (7, 0.1, 0.5, -0.02, 0.03)
    assert (s.heading, s.speed, s.roll, s.std) == (1.2, 25.0, -0.1, std)
    assert msgs.parse_full_state(msgs.full_state_message(7, m)).std == ()
    k = msgs.parse_kite_state(msgs.full_state_message(7, m, std))   # a kite_state reader
    assert (k.phi, k.beta, k.phi_dot, k.beta_dot) == (0.1, 0.5, -0.02, 0.03)


def test_guidance_round_trip_keeps_every_value_and_the_state_stamp():
    g = msgs.parse_guidance(msgs.guidance_message(42, _Out()))
    assert g.stamp_ns == 42 and g.K_GL == -0.05 and g.region == 1 and g.d == 3.0
    assert g.lift == 4400.0 and g.s_q == 120.0 and g.curvature == -0.004


def test_guidance_message_names_every_value_for_topic_echo():
    m = msgs.guidance_message(0, _Out())
    assert list(m.name) == list(msgs.GUIDANCE_NAMES)
    assert set(msgs.GUIDANCE_UNITS) == set(msgs.GUIDANCE_NAMES)


def _state(**change):
    m = msgs.kite_state_message(10, 0.1, 0.5, 0.0, 0.0)
    for k, v in change.items():
        setattr(m, k, v)
    return m


@pytest.mark.parametrize('msg, code', [
    (_state(position=[0.1]), 'wrong_length'),
    (_state(velocity=[]), 'wrong_length'),
    (_state(name=['azimuth', 'height']), 'misnamed'),
    (_state(name=['azimuth', 'azimuth']), 'misnamed'),
    (_state(position=[math.nan, 0.5]), 'non_finite'),
    (_state(velocity=[0.0, math.inf]), 'non_finite'),
])
def test_malformed_kite_state_is_rejected_with_a_reason(msg, code):
    with pytest.raises(msgs.Rejected) as err:
        msgs.parse_kite_state(msg)
    assert err.value.code == code


def test_guidance_with_an_impossible_region_is_rejected():
    m = msgs.guidance_message(0, _Out(region=0))
    with pytest.raises(msgs.Rejected, match='region'):
        msgs.parse_guidance(m)


def test_guidance_missing_a_value_is_rejected():
    m = msgs.guidance_message(0, _Out())
    m.name = list(m.name[:-1]) + ['extra']
    with pytest.raises(msgs.Rejected) as err:
        msgs.parse_guidance(m)
    assert err.value.code == 'misnamed'


def test_stamp_gate_rejects_repeats_reordering_and_future_stamps():
    gate = msgs.StampGate()
    gate.check(100, now_ns=1000, max_future_ns=0)
    for stamp, code in ((100, 'duplicate'), (99, 'out_of_order'), (2000, 'future_stamp')):
        with pytest.raises(msgs.Rejected) as err:
            gate.check(stamp, now_ns=1000, max_future_ns=50)
        assert err.value.code == code
    gate.check(1040, now_ns=1000, max_future_ns=50)   # within the clock tolerance
    assert gate.last_ns == 1040


def test_non_finite_roll_command_is_rejected():
    with pytest.raises(msgs.Rejected):
        msgs.parse_roll(msgs.roll_message(math.nan))
    assert msgs.parse_roll(msgs.roll_message(0.1)) == 0.1


def test_ground_frame_x_downwind_y_left_z_up():
    r = 100.0
    assert msgs.sphere_to_ground(0.0, 0.0, r) == pytest.approx((r, 0.0, 0.0))
    assert msgs.sphere_to_ground(math.pi / 2, 0.0, r) == pytest.approx((0.0, r, 0.0), abs=1e-9)
    assert msgs.sphere_to_ground(0.0, math.pi / 2, r) == pytest.approx((0.0, 0.0, r), abs=1e-9)


def test_path_message_lies_on_the_sphere_in_the_ground_frame():
    phis, betas = [0.0, 0.2, -0.2], [0.5, 0.6, 0.4]
    p = msgs.path_message(phis, betas, 200.0, msgs.ns_to_stamp(5))
    assert p.header.frame_id == 'ground' and len(p.poses) == 3
    for pose in p.poses:
        q = pose.pose.position
        assert math.sqrt(q.x ** 2 + q.y ** 2 + q.z ** 2) == pytest.approx(200.0)


def test_stamp_conversion_round_trips():
    assert msgs.stamp_to_ns(msgs.ns_to_stamp(12_345_678_901)) == 12_345_678_901


def test_empty_joint_state_is_rejected_not_crashing():
    with pytest.raises(msgs.Rejected):
        msgs.parse_guidance(JointState())
