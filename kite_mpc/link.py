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
A lossy radio link between the kite and the ground, one direction at a time (no ROS).

:class:`LinkDirection` takes packets (any payload) with ``offer(t, payload)`` and gives
back the ones due with ``pop_due(t)``. Each packet, in the order offered:

* is lost during a scheduled outage (:class:`OutageSchedule`, both directions share it),
* else is lost at random: ``bernoulli`` (independent, probability ``loss``) or
  ``gilbert_elliott`` (a two-state Markov chain, Gilbert 1960 / Elliott 1963, with
  every packet lost in the bad state: P(good -> bad) = p, P(bad -> good) = r; the
  stationary loss rate is p / (p + r) = ``loss`` and a burst lasts 1 / r =
  ``burst_length`` packets on average, so r = 1 / burst_length, p = loss r / (1 - loss);
  a good run lasts 1 / p >= 1 packet, so the chain makes loss <= B / (1 + B) with bursts
  of B = ``burst_length``, and a higher loss for that B is refused, not clipped),
* else is delivered after ``delay`` + U(0, ``jitter``) s; with ``reorder`` packets whose
  delays cross arrive out of order (a radio with retries), without it each waits for
  the one before (FIFO),
* and with probability ``duplicate`` a second copy follows with a delay of its own.

The random numbers come from one seeded generator per direction and are drawn in a
fixed number per packet, lost or not, so the n-th packet's fate depends only on the
seed and n: a run is repeatable whatever the timing. The queue is bounded
(``max_queue`` packets in flight; beyond it a packet is dropped and counted as
``overflow``), so nothing grows without bound.

:class:`LinkEstimate` is the ground's side: what the link does, measured from the
stamps (each state's age at the tick, the kite side's report of each plan's arrival),
which the mpc node compensates without a hand-set ``mpc.link_delay`` (issue 40).
"""

from collections import deque, OrderedDict
from dataclasses import dataclass, field
import heapq
import math
import random
import threading
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

LOSS_MODELS = ('bernoulli', 'gilbert_elliott')


@dataclass(frozen=True)
class DirectionParams:
    """What one direction of the link does to the packets it carries."""

    loss: float = 0.0                # [-] mean loss rate, in [0, 1)
    loss_model: str = 'bernoulli'    # [-] bernoulli | gilbert_elliott
    burst_length: float = 1.0        # [packets] mean length of a loss burst (gilbert_elliott)
    delay: float = 0.0               # [s] fixed one-way delay
    jitter: float = 0.0              # [s] extra delay, uniform in [0, jitter]
    duplicate: float = 0.0           # [-] probability of a second copy
    reorder: bool = True             # [-] delays may cross (else FIFO)
    max_queue: int = 1000            # [packets] most packets in flight

    def __post_init__(self):
        """Refuse values no link has."""
        if not 0.0 <= self.loss < 1.0:
            raise ValueError(f'loss {self.loss!r} outside [0, 1)')
        if self.loss_model not in LOSS_MODELS:
            raise ValueError(f'loss_model {self.loss_model!r} not one of {LOSS_MODELS}')
        if not self.burst_length >= 1.0:
            raise ValueError(f'burst_length {self.burst_length!r} < 1 packet')
        if not (self.delay >= 0.0 and self.jitter >= 0.0 and 0.0 <= self.duplicate <= 1.0):
            raise ValueError('delay, jitter must be >= 0 and duplicate in [0, 1]')
        if self.max_queue < 1:
            raise ValueError(f'max_queue {self.max_queue!r} < 1')
        if self.loss_model == 'gilbert_elliott' and self.loss > self.max_loss() * (1 + 1e-12):
            raise ValueError(
                f'loss {self.loss!r} in bursts of {self.burst_length!r} packets: the '
                f'Gilbert-Elliott chain makes at most {self.max_loss():.6g} with that burst '
                f'length (a burst is followed by at least one delivered packet: loss <= '
                f'B / (1 + B)); give longer bursts or a lower loss')

    def max_loss(self) -> float:
        """Return the highest loss rate the loss model makes with ``burst_length``."""
        if self.loss_model == 'gilbert_elliott':
            return self.burst_length / (1.0 + self.burst_length)
        return 1.0

    def transitions(self) -> Tuple[float, float]:
        """Return (p, r) of the Gilbert-Elliott chain: P(good -> bad), P(bad -> good)."""
        r = 1.0 / self.burst_length
        return min(1.0, self.loss * r / (1.0 - self.loss)), r   # <= 1 by __post_init__


@dataclass(frozen=True)
class OutageSchedule:
    """Outages of ``duration`` s every ``period`` s from ``start`` s (period 0: one)."""

    duration: float = 0.0   # [s] 0: no outage
    period: float = 0.0     # [s] 0: a single outage at ``start``
    start: float = 0.0      # [s] the first outage's start, since the link started

    def __post_init__(self):
        """Refuse overlapping or negative schedules."""
        if self.duration < 0.0 or self.period < 0.0 or self.start < 0.0:
            raise ValueError('outage duration, period and start must be >= 0')
        if self.period > 0.0 and self.duration >= self.period:
            raise ValueError(f'outage duration {self.duration!r} >= period {self.period!r}')

    def active(self, t: float) -> bool:
        """Return True if the link is out at ``t`` [s since the link started]."""
        if self.duration <= 0.0 or t < self.start:
            return False
        since = t - self.start
        if self.period > 0.0:
            since = math.fmod(since, self.period)
        return since < self.duration

    def time_out(self, until: float) -> float:
        """Return how long [s] the link has been out in [0, ``until``)."""
        return sum(max(0.0, min(b, until) - a) for a, b in self.windows(until))

    def windows(self, until: float) -> List[Tuple[float, float]]:
        """Return the (begin, end) [s] of every outage that begins before ``until``."""
        if self.duration <= 0.0:
            return []
        out, t = [], self.start
        while t < until:
            out.append((t, t + self.duration))
            if self.period <= 0.0:
                break
            t += self.period
        return out


@dataclass
class Counts:
    """What one direction did to its packets, since start."""

    offered: int = 0
    delivered: int = 0
    lost_random: int = 0
    lost_outage: int = 0
    duplicated: int = 0
    overflow: int = 0
    failed: int = 0         # handed over but not published (counted out of delivered)
    reordered: int = 0      # delivered after a packet offered later
    bursts: int = 0         # runs of consecutive random losses
    delay_max: float = 0.0  # [s] largest delay drawn

    def values(self, prefix: str) -> Dict[str, Any]:
        """Return the counts as diagnostic key -> value, keys starting with ``prefix``."""
        return {f'{prefix}{k}': v for k, v in vars(self).items()}


@dataclass(order=True)
class _Packet:
    due: float
    seq: int
    payload: Any = field(compare=False)


class LinkDirection:
    """One direction of the link: a seeded loss / delay / duplication channel."""

    def __init__(self, params: DirectionParams, seed: int,
                 outages: Optional[OutageSchedule] = None, t0: float = 0.0):
        self.params = params
        self.outages = outages or OutageSchedule()
        self.counts = Counts()
        self._rng = random.Random(seed)
        self._t0 = t0                 # [s] the link's start (outage schedule's origin)
        self._bad = False             # [-] Gilbert-Elliott state
        self._lost_last = False       # [-] the previous packet was lost at random
        self._queue: List[_Packet] = []
        self._seq = 0                 # [-] packets offered (copies share their seq)
        self._last_due = -math.inf    # [s] FIFO: no packet before the previous one
        self._delivered_seq = -1      # [-] highest seq delivered (reordering count)
        self._now = t0                # [s] time of the last offer

    def in_outage(self, t: float) -> bool:
        """Return True if the link is out at ``t`` [s, the clock of ``offer``]."""
        return self.outages.active(t - self._t0)

    def _lost(self, u: float) -> bool:
        p = self.params
        if p.loss_model == 'bernoulli':
            return u < p.loss
        up, down = p.transitions()
        self._bad = (u >= down) if self._bad else (u < up)
        return self._bad

    def _delay(self, u: float) -> float:
        return self.params.delay + u * self.params.jitter

    def offer(self, t: float, payload: Any) -> str:
        """Take one packet sent at ``t`` [s]; return its fate: delivered, lost, outage, ..."""
        rng, c = self._rng, self.counts
        draws = [rng.random() for _ in range(4)]     # fixed per packet: repeatable
        seq, self._seq = self._seq, self._seq + 1
        c.offered += 1
        self._now = t
        if self.in_outage(t):
            c.lost_outage += 1
            return 'outage'
        if self._lost(draws[0]):
            c.lost_random += 1
            c.bursts += 0 if self._lost_last else 1
            self._lost_last = True
            return 'lost'
        self._lost_last = False
        fate = self._enqueue(t + self._delay(draws[1]), seq, payload)
        if fate == 'queued' and draws[2] < self.params.duplicate:
            c.duplicated += 1
            self._enqueue(t + self._delay(draws[3]), seq, payload)
        return fate

    def _enqueue(self, due: float, seq: int, payload: Any) -> str:
        if len(self._queue) >= self.params.max_queue:
            self.counts.overflow += 1
            return 'overflow'
        if not self.params.reorder:
            due = max(due, self._last_due)
        self.counts.delay_max = max(self.counts.delay_max, due - self._now)
        self._last_due = max(self._last_due, due)
        heapq.heappush(self._queue, _Packet(due, seq, payload))
        return 'queued'

    def next_due(self) -> Optional[float]:
        """Return when the next packet is due [s], or None if none is in flight."""
        return self._queue[0].due if self._queue else None

    def pop_due(self, t: float) -> List[Any]:
        """Return the payloads due by ``t`` [s], in delivery order."""
        out, c = [], self.counts
        while self._queue and self._queue[0].due <= t:
            packet = heapq.heappop(self._queue)
            c.delivered += 1
            if packet.seq < self._delivered_seq:
                c.reordered += 1
            self._delivered_seq = max(self._delivered_seq, packet.seq)
            out.append(packet.payload)
        return out

    def count_failed(self) -> None:
        """Count a packet ``pop_due`` handed over whose publication failed: not delivered."""
        self.counts.delivered -= 1
        self.counts.failed += 1

    def in_flight(self) -> int:
        """Return the number of packets queued (copies included)."""
        return len(self._queue)

    def values(self, prefix: str) -> Dict[str, Any]:
        """Return the diagnostic values of this direction."""
        p = self.params
        v = self.counts.values(prefix)
        c = self.counts
        v.update({f'{prefix}in_flight': len(self._queue), f'{prefix}loss': p.loss,
                  f'{prefix}loss_model': p.loss_model, f'{prefix}delay': p.delay,
                  f'{prefix}jitter': p.jitter,
                  f'{prefix}loss_measured': (c.lost_random + c.lost_outage) / max(1, c.offered)})
        return v


#: [s] a link's delay at or below this is the ground's own pipeline (a loopback's few ms,
#: which mpc.dead_time already holds as latency): nothing is compensated, the shipped loop
LINK_FLOOR = 0.01
#: [s] without a kite side that acks the plans, a median age up to this is still read as
#: the ground's own pipeline: a loaded loopback's states reach 10-30 ms of age (the
#: suite beside busy processes: its commands then were K_GL at a predicted x0, not the
#: guidance node's)
LOOPBACK_MAX = 0.05
#: [s] a measured delay above this (or below -CLOCK_SLACK) is no link's: the kite's and
#: the ground's clocks are not synchronised, and the stamps say nothing
LINK_MAX = 1.0
#: [s] a one-way delay this far below 0 is still a synchronised clock's rounding
CLOCK_SLACK = 0.005


class LinkEstimate:
    """
    What the link does, measured on the ground from the stamps it already has (no ROS).

    **Uplink**: each new state's age at the tick (tick time - its stamp; :meth:`state`).
    Its median over the last ``window`` states says whether there is a link at all
    (above LINK_FLOOR with a kite side that acks the plans, above LOOPBACK_MAX without:
    a radio; below: the ground's own pipeline, nothing compensated); with a link,
    :meth:`age` gives back this tick's own age, which is exact (synchronised clocks: the
    state's stamp is the kite's).
    **Downlink**: each plan sent (:meth:`sent`, the ground's clock) is reported back by
    the kite side with its own clock at arrival (:meth:`ack`, steering_buffer's
    ``roll_plan_ack``): the one-way delay is arrival - sent; with clocks that disagree
    (a one-way delay outside [-CLOCK_SLACK, LINK_MAX]) half the round trip (ground
    time of the ack - sent). :meth:`downlink` is the median of the last ``window``.
    Nothing heard: 0 (another steering unit, or no link). A median outside
    [0, LINK_MAX] counts as unsynchronised clocks (:attr:`clock_fault`): no age is used.
    """

    def __init__(self, window=40, keep=200):
        self._ages = deque(maxlen=int(window))
        self._downs = deque(maxlen=int(window))
        self._sent = OrderedDict()          # plan key -> ground time [s] it went out
        self._keep = int(keep)
        self._last_stamp = None
        self._lock = threading.Lock()       # sent: the tick's thread; ack: the input's
        self.acks = 0                       # [-] acks matched to a plan sent
        self.round_trips = 0                # [-] of them, measured by half the round trip

    @staticmethod
    def _median(values):
        return float(np.median(values)) if values else math.nan

    def state(self, stamp, age):
        """Take a tick's state: its ``stamp`` (equal for a state seen again), age [s]."""
        if stamp == self._last_stamp or not math.isfinite(age):
            return                           # a state seen again: no new measurement
        self._last_stamp = stamp
        self._ages.append(float(age))

    @property
    def uplink(self):
        """Return the median state age [s] at the tick (NaN: none yet)."""
        return self._median(self._ages)

    @property
    def clock_fault(self):
        """Return True if the median age cannot be a link's (unsynchronised clocks)."""
        up = self.uplink
        return math.isfinite(up) and not -CLOCK_SLACK <= up <= LINK_MAX

    @property
    def linked(self):
        """
        Return True if the states come over a link.

        The median age above LINK_FLOOR with a kite side that acks the plans (a
        steering_buffer across the link), or above LOOPBACK_MAX without one; at most
        LINK_MAX (else the clocks are not synchronised).
        """
        up = self.uplink
        return (LINK_FLOOR if self.acks > 0 else LOOPBACK_MAX) < up <= LINK_MAX

    def age(self, age):
        """Return the age [s] to compensate this tick: its own over a link, else 0."""
        return min(LINK_MAX, max(0.0, float(age))) if self.linked and math.isfinite(age) \
            else 0.0

    def sent(self, key, t):
        """Take plan ``key`` (its ack's key) sent at ground time ``t`` [s]."""
        with self._lock:
            self._sent[key] = float(t)
            while len(self._sent) > self._keep:
                self._sent.popitem(last=False)

    def ack(self, key, arrival, now):
        """
        Take the kite's ack of plan ``key``: its clock at the plan's ``arrival`` [s].

        ``now`` [s]: the ground's clock as the ack arrives. Returns the delay sample [s]
        taken, or None (no such plan sent, or an ack seen again).
        """
        with self._lock:
            t = self._sent.pop(key, None)
        if t is None:
            return None
        one_way = float(arrival) - t
        if -CLOCK_SLACK <= one_way <= LINK_MAX:
            sample = max(0.0, one_way)
        else:                                # clocks apart: half the round trip
            sample = max(0.0, (float(now) - t) / 2.0)
            self.round_trips += 1
        self.acks += 1
        self._downs.append(min(LINK_MAX, sample))
        return sample

    @property
    def downlink_measured(self):
        """Return the median measured downlink delay [s] (NaN: no ack yet)."""
        return self._median(self._downs)

    def downlink(self):
        """Return the downlink delay [s] to plan for: the median, 0 below LINK_FLOOR or none."""
        down = self.downlink_measured
        return down if down > LINK_FLOOR else 0.0

    def lead(self, stamp, age, compensate=True, link_delay=-1.0):
        """
        Take a tick's state and return (uplink age, downlink delay) [s] it plans with.

        ``stamp`` and ``age`` [s] as :meth:`state`; ``compensate`` (mpc.compensate_age):
        the age is used at all; ``link_delay`` [s] (mpc.link_delay): >= 0 overrides the
        measured downlink. A loopback gives (0, 0): the step of before, bit for bit.
        """
        age = float(age) if age is not None else math.nan
        self.state(stamp, age)
        up = self.age(age) if compensate else 0.0
        down = float(link_delay) if link_delay >= 0.0 else self.downlink()
        return up, down

    def values(self):
        """Return the estimate for /diagnostics."""
        return {'link_uplink_age': self.uplink, 'link_linked': self.linked,
                'link_clock_fault': self.clock_fault,
                'link_downlink': self.downlink_measured, 'link_acks': self.acks,
                'link_round_trips': self.round_trips}
