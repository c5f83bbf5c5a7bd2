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
"""

from dataclasses import dataclass, field
import heapq
import math
import random
from typing import Any, Dict, List, Optional, Tuple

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
