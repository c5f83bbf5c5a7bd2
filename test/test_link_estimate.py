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
The ground measures the link (issue 40).

kite_mpc.link.LinkEstimate, the plan's ack, and the model monitor judging the kite by the
state's stamp (ROS-free, < 1 s).
"""

import math
import random

import numpy as np
import pytest

from kite_mpc.link import LINK_FLOOR, LinkEstimate
from kite_mpc.monitor import ModelMonitor
from kite_mpc.mpc import MpcParams
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes.plan import ack_message, plan_key, plan_message

DELTA = 0.05           # [s] mpc.sample_period
L0 = 20.0              # [m]


def _ages(link, ages, repeat_every=0):
    """Feed ``link`` one state per tick with these ages; every n-th tick a state seen again."""
    stamp = 0.0
    for k, age in enumerate(ages):
        if not (repeat_every and k % repeat_every == 0 and k):
            stamp = k * DELTA - age
        link.state(stamp, age)


def test_a_loopback_is_no_link_and_nothing_is_compensated():
    link = LinkEstimate()
    rng = random.Random(1)
    _ages(link, [rng.uniform(0.001, 0.006) for _ in range(100)])   # the ground's own ms
    assert not link.linked and not link.clock_fault
    assert link.age(0.004) == 0.0 and link.downlink() == 0.0       # no ack heard: 0
    # a loaded loopback (the suite beside busy processes): 10-40 ms old, no kite side
    # acking plans: still the ground's own pipeline, the guidance node's K_GL on a fallback
    loaded = LinkEstimate()
    _ages(loaded, [rng.uniform(0.01, 0.04) for _ in range(100)])
    assert loaded.uplink > 0.02 and not loaded.linked and loaded.age(0.03) == 0.0


def test_a_radio_links_age_is_compensated_as_measured_and_a_state_seen_again_is_not_counted():
    link = LinkEstimate()
    rng = random.Random(2)
    ages = [rng.uniform(0.02, 0.08) for _ in range(200)]        # 20 ms + U(0, 60 ms)
    _ages(link, ages, repeat_every=5)
    assert not link.linked          # no kite side acks the plans: maybe a loaded loopback
    link.sent(1, 10.0)
    assert link.ack(1, 10.04, 10.08) == pytest.approx(0.04)     # a steering_buffer across
    assert link.linked and 0.02 < link.uplink < 0.08
    assert link.age(0.0613) == 0.0613                            # this tick's own, exact
    # a state seen again is one measurement, not two: the same stamp twice adds nothing
    n = len(link._ages)
    link.state(123.0, 0.05)
    link.state(123.0, 0.10)
    assert len(link._ages) == min(n + 1, link._ages.maxlen)


def test_the_lead_a_tick_plans_with_is_zero_on_a_loopback_and_the_links_over_a_radio():
    rng = random.Random(5)
    loop, radio = LinkEstimate(), LinkEstimate()
    radio.sent(-1, -DELTA)
    radio.ack(-1, -DELTA + 0.05, 0.0)                   # the kite side acks the plans
    for k in range(60):
        loop_age, radio_age = rng.uniform(0.001, 0.006), rng.uniform(0.02, 0.08)
        assert loop.lead(k, loop_age) == (0.0, 0.0)     # the step of before: state_age 0
        up, down = radio.lead(k, radio_age)
        assert up == radio_age                          # this tick's own age, exact
        assert down == pytest.approx(0.05)              # 50 ms, from the acks
        radio.sent(k, k * DELTA)
        radio.ack(k, k * DELTA + 0.05, k * DELTA + 0.1)
    assert radio.lead(100, 0.05) == (0.05, pytest.approx(0.05))
    assert radio.lead(101, 0.05, compensate=False) == (0.0, pytest.approx(0.05))
    assert radio.lead(102, 0.05, link_delay=0.0) == (0.05, 0.0)     # the override
    assert loop.lead(103, 0.004, link_delay=0.03) == (0.0, 0.03)


def test_unsynchronised_clocks_are_not_compensated():
    link = LinkEstimate()
    _ages(link, [3600.02 + 0.001 * k for k in range(40)])      # the kite an hour behind
    assert link.clock_fault and not link.linked and link.age(3600.05) == 0.0
    link = LinkEstimate()
    _ages(link, [-0.5] * 40)                                    # the kite ahead
    assert link.clock_fault and link.age(-0.5) == 0.0


def test_the_downlink_is_the_kites_arrival_minus_sent_or_half_the_round_trip():
    link = LinkEstimate()
    rng = random.Random(3)
    delays = []
    for k in range(60):
        sent = 10.0 + k * DELTA
        link.sent(k, sent)
        delays.append(rng.uniform(0.02, 0.08))
        assert link.ack(k, sent + delays[-1], sent + delays[-1] + 0.03) == pytest.approx(
            delays[-1])
    assert link.ack(5, 99.0, 99.0) is None            # an ack seen again: no plan sent
    assert link.ack(1000, 99.0, 99.0) is None         # no such plan
    assert link.downlink() == pytest.approx(np.median(delays[-40:]))
    # the kite's clock 2 s apart: half the round trip (ground time of the ack - sent)
    link = LinkEstimate()
    for k in range(10):
        link.sent(k, 5.0 + k)
        link.ack(k, 5.0 + k + 2.04, 5.0 + k + 0.1)
    assert link.downlink() == pytest.approx(0.05) and link.round_trips == 10
    # below the floor (a clean relay's ms): 0, the loop unchanged
    link = LinkEstimate()
    link.sent(0, 1.0)
    link.ack(0, 1.0 + LINK_FLOOR / 2, 1.0 + LINK_FLOOR)
    assert link.downlink() == 0.0


def test_the_ack_names_the_plan_by_its_stamp_and_first_point():
    stamp = 1_700_000_000_123_456_789
    msg = plan_message(stamp, [0.073, 0.173], [0.1, 0.2])
    key = plan_key(msg)
    assert key == stamp + 73_000_000                    # the tick's time (+ the lead)
    ack = ack_message(msg, stamp + 150_000_000)
    assert msgs.stamp_to_ns(ack.time_ref) == key
    assert msgs.stamp_to_ns(ack.header.stamp) == stamp + 150_000_000


def _truth(t):
    """(d [m], eta2 [rad]) of a kite weaving across the path, period 4 s."""
    w = 2.0 * math.pi / 4.0
    return 3.0 * math.sin(w * t), 0.3 * math.cos(w * t)


def _fly(by_stamp, seed=4):
    """
    Return the monitor's RMS error of exact predictions seen through a lossy link.

    Each tick a state 20-80 ms old (every fourth tick none new: the one before again);
    the prediction is the truth from where x0 is (the state's stamp + its age = the tick).
    """
    params = MpcParams()
    step = params.horizon / params.intervals
    monitor = ModelMonitor(params, L0, DELTA, step)
    rng = random.Random(seed)
    stamp = None
    for k in range(1, 400):
        t = k * DELTA
        if stamp is None or k % 4:
            stamp = t - rng.uniform(0.02, 0.08)
        d, eta2 = _truth(stamp)
        predicted = np.array([_truth(t + j * step) for j in range(params.intervals + 1)])
        if by_stamp:
            monitor.observe(d, eta2, 25.0, predicted, 'mpc', stamp=stamp, origin=t)
        else:
            monitor.observe(d, eta2, 25.0, predicted, 'mpc')
    return monitor.mismatch


def test_the_monitor_judges_the_kite_by_the_states_stamp_not_by_what_the_link_did():
    by_stamp, by_step = _fly(True), _fly(False)
    # exact predictions: by stamp only the grid's interpolation error is left; by steps
    # the link's age and the lost states read as a model that is off
    assert by_stamp < 0.003, by_stamp
    assert by_step > 10 * by_stamp and by_step > 0.01, (by_step, by_stamp)
