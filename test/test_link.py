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

"""The link core (kite_mpc.link): loss statistics, bursts, delays, outages, bounds, seeds."""

import math

import pytest

from kite_mpc.link import DirectionParams, LinkDirection, OutageSchedule

RATE = 40.0    # [Hz] packets offered, like kite_state
N = 40000      # packets per statistic: the loss rate to ~+-0.004 (2 sigma at 20 %)


def run(params, seed=1, n=N, outages=None, poll=1):
    """Offer n packets at RATE; return (fates, delivered (t_sent, t_arrived, seq), link)."""
    link = LinkDirection(params, seed, outages)
    fates, arrived = [], []
    for k in range(n + 200 * poll):
        for j in range(poll):   # taken out ``poll`` times per packet interval
            t = (k + j / poll) / RATE
            if j == 0 and k < n:
                fates.append(link.offer(t, (t, k)))
            arrived += [(s, t, q) for s, q in link.pop_due(t)]
    return fates, arrived, link


def bursts(fates, code='lost'):
    """Return the lengths of the runs of ``code`` in fates."""
    out, n = [], 0
    for f in fates + ['end']:
        if f == code:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out


def test_the_same_seed_repeats_every_fate_and_another_seed_does_not():
    p = DirectionParams(loss=0.2, loss_model='gilbert_elliott', burst_length=4.0,
                        delay=0.02, jitter=0.06, duplicate=0.05)
    a, b, c = (run(p, seed=s, n=3000)[:2] for s in (7, 7, 8))
    assert a == b
    assert a[0] != c[0]


@pytest.mark.parametrize('model, burst', [('bernoulli', 1.0), ('gilbert_elliott', 4.0),
                                          ('gilbert_elliott', 10.0)])
def test_loss_rate_and_mean_burst_length_are_the_ones_asked_for(model, burst):
    fates, _, link = run(DirectionParams(loss=0.2, loss_model=model, burst_length=burst))
    lost = fates.count('lost') / len(fates)
    runs = bursts(fates)
    mean_run = sum(runs) / len(runs)
    assert abs(lost - 0.2) < 0.02 * math.sqrt(burst)       # bursts widen the spread
    expected = 1.0 / (1.0 - 0.2) if model == 'bernoulli' else burst   # geometric runs
    assert abs(mean_run - expected) < 0.1 * expected
    assert link.counts.bursts == len(runs) and link.counts.lost_random == fates.count('lost')


def test_delays_lie_within_delay_plus_jitter_and_crossing_delays_reorder():
    p = DirectionParams(delay=0.02, jitter=0.06)
    _, arrived, link = run(p, n=2000, poll=25)    # taken out every 1 ms
    waits = [b - a for a, b, _ in arrived]
    assert len(arrived) == 2000
    assert 0.02 - 1e-9 <= min(waits) < 0.022 and 0.079 < max(waits) <= 0.081 + 1e-9
    assert 0.079 < link.counts.delay_max <= 0.08
    seqs = [q for _, _, q in arrived]
    assert seqs != sorted(seqs) and link.counts.reordered > 0
    _, fifo, fifo_link = run(DirectionParams(delay=0.02, jitter=0.06, reorder=False), n=2000)
    assert [q for _, _, q in fifo] == sorted(q for _, _, q in fifo)
    assert fifo_link.counts.reordered == 0


def test_duplicates_arrive_twice_at_the_rate_asked_for():
    _, arrived, link = run(DirectionParams(duplicate=0.1, jitter=0.01), n=5000)
    assert abs(link.counts.duplicated / 5000 - 0.1) < 0.02
    assert len(arrived) == 5000 + link.counts.duplicated


def test_scheduled_outages_drop_everything_inside_them_and_nothing_else():
    sched = OutageSchedule(duration=0.5, period=10.0, start=5.0)
    fates, _, link = run(DirectionParams(), n=int(60 * RATE), outages=sched)
    out = [k / RATE for k, f in enumerate(fates) if f == 'outage']
    windows = sched.windows(60.0)
    assert len(windows) == 6 and windows[0] == (5.0, 5.5)
    assert all(any(a <= t < b for a, b in windows) for t in out)
    assert len(out) == 6 * 0.5 * RATE
    assert fates.count('queued') == len(fates) - len(out)
    single = OutageSchedule(duration=2.0, start=3.0)
    assert single.active(3.0) and single.active(4.99) and not single.active(5.0)
    assert not single.active(13.5) and single.windows(100.0) == [(3.0, 5.0)]
    with pytest.raises(ValueError):
        OutageSchedule(duration=2.0, period=1.0)


def test_the_queue_is_bounded_when_nothing_is_taken_out():
    link = LinkDirection(DirectionParams(delay=100.0, max_queue=50), seed=0)
    fates = [link.offer(k * 0.01, k) for k in range(500)]
    assert link.in_flight() == 50 and fates.count('overflow') == 450
    assert link.counts.overflow == 450
    assert link.pop_due(1.0) == [] and len(link.pop_due(200.0)) == 50


@pytest.mark.parametrize('bad', [dict(loss=1.0), dict(loss=-0.1), dict(burst_length=0.5),
                                 dict(loss_model='gauss'), dict(jitter=-1.0),
                                 dict(max_queue=0)])
def test_values_no_link_has_are_refused(bad):
    with pytest.raises(ValueError):
        DirectionParams(**bad)
