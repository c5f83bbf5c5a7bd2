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

import json
import math
from pathlib import Path
import subprocess
import sys
import textwrap

import pytest

from kite_mpc.link import DirectionParams, LinkDirection, OutageSchedule

RATE = 40.0    # [Hz] packets offered, like kite_state
N = 100000     # packets per statistic: GE bursts of 10 at 20 %: sigma 0.005 (see below)
SIGMAS = 4.0   # [-] tolerance of the statistics, in standard errors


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


def loss_rate_sigma(params, n):
    """
    Return the standard error of the loss rate measured over ``n`` packets.

    The lost / delivered sequence of the Gilbert-Elliott chain is a two-state Markov
    chain with second eigenvalue lam = 1 - p - r (Bernoulli: 0): its lag-k
    autocorrelation is lam^k, so the variance of the mean of n packets is
    loss (1 - loss) / n * (1 + lam) / (1 - lam) (bursts widen it: 5.4x at 20 % in bursts
    of 4, 15x in bursts of 10).
    """
    lam = 0.0
    if params.loss_model == 'gilbert_elliott':
        p, r = params.transitions()
        lam = 1.0 - p - r
    return math.sqrt(params.loss * (1.0 - params.loss) / n * (1.0 + lam) / (1.0 - lam))


def burst_sigma(params, runs):
    """Return the standard error of the mean burst length over ``runs`` geometric runs."""
    if params.loss_model == 'gilbert_elliott':
        stay = 1.0 - params.transitions()[1]        # P(bad -> bad)
    else:
        stay = params.loss                          # the next packet lost too
    return math.sqrt(stay) / (1.0 - stay) / math.sqrt(runs)


@pytest.mark.parametrize('model, burst, loss', [('bernoulli', 1.0, 0.2),
                                                ('gilbert_elliott', 4.0, 0.2),
                                                ('gilbert_elliott', 10.0, 0.2),
                                                ('gilbert_elliott', 1.0, 0.45),
                                                ('gilbert_elliott', 4.0, 0.75)])
def test_loss_rate_and_mean_burst_length_are_the_ones_asked_for(model, burst, loss):
    p = DirectionParams(loss=loss, loss_model=model, burst_length=burst)
    fates, _, link = run(p)
    lost = fates.count('lost') / len(fates)
    runs = bursts(fates)
    mean_run = sum(runs) / len(runs)
    # a few standard errors, from the packets and the bursts' correlation: dropping the
    # 1 / (1 - loss) of p gives 0.167 for 0.2 (7 sigma in bursts of 4, 6.8 in bursts of 10)
    assert abs(lost - loss) < SIGMAS * loss_rate_sigma(p, len(fates)), lost
    expected = 1.0 / (1.0 - loss) if model == 'bernoulli' else burst   # geometric runs
    assert abs(mean_run - expected) < SIGMAS * burst_sigma(p, len(runs)) + 1e-9, mean_run
    assert link.counts.bursts == len(runs) and link.counts.lost_random == fates.count('lost')


@pytest.mark.parametrize('loss, burst', [(0.8, 1.0), (0.51, 1.0), (0.9, 4.0)])
def test_a_loss_the_chain_cannot_make_with_that_burst_length_is_refused(loss, burst):
    # a burst is followed by at least one delivered packet: loss <= B / (1 + B); the
    # transitions used to clip p at 1 and so made another rate (0.8 with B = 1: 0.5)
    with pytest.raises(ValueError, match='at most'):
        DirectionParams(loss=loss, loss_model='gilbert_elliott', burst_length=burst)
    assert DirectionParams(loss=loss, burst_length=burst).loss == loss   # bernoulli: any
    edge = DirectionParams(loss=burst / (1.0 + burst), loss_model='gilbert_elliott',
                           burst_length=burst)
    assert edge.transitions() == pytest.approx((1.0, 1.0 / burst))     # the largest p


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


class _Publisher:
    topic_name = '/roll_plan'

    def __init__(self, fail):
        self.fail, self.sent = fail, []

    def publish(self, data):
        if self.fail:
            raise RuntimeError('publisher\'s context is not valid')
        self.sent.append(data)


class _Logger:
    def __init__(self):
        self.lines = []

    def warning(self, text, **kwargs):
        self.lines.append((text, kwargs))


def test_a_packet_whose_publication_fails_is_counted_out_of_delivered_and_logged():
    from kite_mpc.nodes.link_emulator import hand_over
    link = LinkDirection(DirectionParams(), seed=0)
    good, bad = _Publisher(False), _Publisher(True)
    for k, pub in enumerate((good, bad, good, bad, bad)):
        link.offer(0.01 * k, (pub, k))
    logger = _Logger()
    sent = hand_over([(link, p) for p in link.pop_due(1.0)], logger)
    assert sent == 2 and good.sent == [0, 2]
    assert link.counts.delivered == 2 and link.counts.failed == 3
    assert link.values('up_')['up_failed'] == 3
    assert len(logger.lines) == 3 and 'not delivered' in logger.lines[0][0]
    assert all(kw.get('throttle_duration_sec') == 1.0 for _, kw in logger.lines)


def test_runtime_runs_nodes_of_two_contexts_then_closes_destroys_and_shuts_both_down(tmp_path):
    # link_emulator's kite side lives in a context of its own (another ROS domain): its
    # executor, close, destruction and context shutdown are runtime.run's (issue 40)
    script = textwrap.dedent('''
        import json, sys
        sys.path.insert(0, %r)
        import rclpy
        from rclpy.node import Node
        from ros_processes import claim_domain_id
        from kite_mpc.nodes import runtime
        (ground_id, lock_g), (kite_id, lock_k) = claim_domain_id(), claim_domain_id()
        import os
        os.environ['ROS_DOMAIN_ID'] = str(ground_id)
        other, seen = rclpy.Context(), {'ticks': 0, 'closed': 0, 'destroyed': []}

        class Counted(Node):
            def destroy_node(self):
                seen['destroyed'].append(self.get_name())
                return super().destroy_node()

        class Ground(Counted):
            def close(self):
                seen['closed'] += 1

        def make_nodes(stop):
            rclpy.init(context=other, domain_id=kite_id)
            ground, kite = Ground('ground'), Counted('kite', context=other)
            seen['nodes'] = (ground, kite)

            def tick():
                seen['ticks'] += 1
                if seen['ticks'] >= 3:
                    stop.set()
            kite.create_timer(0.02, tick)
            return [ground, kite]
        code = runtime.run(make_nodes, args=['test'])
        print(json.dumps(dict(code=code, ticks=seen['ticks'], closed=seen['closed'],
                              other_ok=other.ok(), default_ok=rclpy.ok(),
                              kite_domain=kite_id,
                              destroyed=sorted(seen['destroyed']))))
    ''') % str(Path(__file__).resolve().parent)
    out = subprocess.run([sys.executable, '-c', script], capture_output=True, text=True,
                         timeout=60, cwd=tmp_path)     # kite_mpc from install/, not the sources
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r['code'] == 0 and r['ticks'] >= 3 and r['closed'] == 1   # spun in its context
    assert not r['other_ok'] and not r['default_ok'] and r['destroyed'] == ['ground', 'kite']
