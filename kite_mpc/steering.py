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
The kite-side steering buffer: play the newest roll plan, bounded, then go safe (no ROS).

Packetized predictive control (Quevedo and Nesic): the ground sends the plan it commits
to, not only its first command, and the kite's control unit plays it while the link is
out. :class:`SteeringBuffer` keeps the newest plan (by the time of its first point, the
tick that sent it: a late or repeated plan is refused) and answers, each tick at ``now``:

* ``plan``: the plan's command for ``now`` (the last point whose time has come), while
  ``now`` is before the plan's end (last point + one step) and the plan's age
  (``now`` - the stamp of the state it answers) is at most ``max_age``;
* ``command``: without a current plan, the newest plain roll_cmd (other people's
  controllers send no plan), while it arrived at most ``max_age`` ago;
* ``hold``: then the last command that went out, for ``hold`` s;
* ``safe``: then ``safe_roll`` in the last turn direction (a loiter circle; 0: wings
  level), until a plan or a command comes again.

So the buffer is safe at most ``max_age + hold`` after the stamp of the newest plan
(or the arrival of the newest command), whatever the link does. What goes out is
limited to ``rate_max`` [rad/s] (the actuator's rate) and to +-``psi_max``.
"""

from dataclasses import dataclass
import math
from typing import Dict, Optional, Sequence, Tuple

MODES = ('none', 'plan', 'command', 'hold', 'safe')


@dataclass(frozen=True)
class SteeringParams:
    """The buffer's bounds."""

    max_age: float = 1.0      # [s] oldest plan (by stamp) / command (by arrival) played
    hold: float = 0.5         # [s] then the last command held this long
    safe_roll: float = 0.13   # [rad] then this roll in the last turn direction
    psi_max: float = 0.35     # [rad] largest roll
    rate_max: float = math.inf  # [rad/s] actuator rate limit

    def __post_init__(self):
        """Refuse bounds that cannot be flown."""
        if not (self.max_age > 0.0 and self.hold >= 0.0 and 0.0 <= self.safe_roll
                <= self.psi_max and self.rate_max > 0.0):
            raise ValueError(f'steering bounds not usable: {self}')

    @property
    def safe_after(self) -> float:
        """Return the longest time [s] from the newest input's stamp to the safe command."""
        return self.max_age + self.hold


@dataclass(frozen=True)
class Plan:
    """A roll plan: command ``rolls[k]`` from ``stamp + offsets[k]`` on."""

    stamp: float                  # [s] stamp of the kite state it answers
    offsets: Tuple[float, ...]    # [s] increasing times of the points after ``stamp``
    rolls: Tuple[float, ...]      # [rad]

    @property
    def issued(self) -> float:
        """Return the time of the plan's first point [s] (the tick that sent it)."""
        return self.stamp + self.offsets[0]

    @property
    def end(self) -> float:
        """Return when the plan runs out [s]: its last point + one step."""
        o = self.offsets
        step = o[-1] - o[-2] if len(o) > 1 else 0.0
        return self.stamp + o[-1] + step

    def at(self, now: float) -> float:
        """Return the plan's command at ``now`` [s] (its first point before it starts)."""
        t, k = now - self.stamp, 0
        while k + 1 < len(self.offsets) and self.offsets[k + 1] <= t:
            k += 1
        return self.rolls[k]


def check_plan(stamp: float, offsets: Sequence[float], rolls: Sequence[float],
               psi_max: float) -> Plan:
    """Return the Plan, or raise ValueError with a reason code (empty, non_finite, ...)."""
    offsets, rolls = tuple(float(x) for x in offsets), tuple(float(x) for x in rolls)
    if not offsets or len(offsets) != len(rolls):
        raise ValueError('empty')
    if not all(map(math.isfinite, offsets + rolls + (float(stamp),))):
        raise ValueError('non_finite')
    if any(b <= a for a, b in zip(offsets, offsets[1:])):
        raise ValueError('not_increasing')
    if max(abs(r) for r in rolls) > psi_max * (1.0 + 1e-9):
        raise ValueError('out_of_range')
    return Plan(float(stamp), offsets, rolls)


class SteeringBuffer:
    """Play the newest plan (or command) for the current time; bounded hold, then safe."""

    def __init__(self, params: SteeringParams):
        self.params = params
        self.plan: Optional[Plan] = None
        self._command: Optional[Tuple[float, float]] = None   # (arrival [s], roll [rad])
        self._out: Optional[float] = None       # [rad] last output
        self._last_t: Optional[float] = None    # [s] time of the last output
        self._fresh_until = -math.inf           # [s] the newest input expires (hold begins)
        self.counts: Dict[str, int] = {m: 0 for m in MODES}
        self.rejected: Dict[str, int] = {}
        self.plans = 0
        self.commands = 0
        self.mode = 'none'
        self.safe_entered = 0                   # [-] times the buffer went safe
        self.safe_delay_max = 0.0               # [s] longest newest input -> safe (<= safe_after)
        self._newest = -math.inf                # [s] stamp of the newest plan / command arrival
        self.safe_since: Optional[float] = None  # [s] when the current safe phase began

    def reject(self, code: str) -> None:
        """Count a refused input under ``code``."""
        self.rejected[code] = self.rejected.get(code, 0) + 1

    def offer_plan(self, plan: Plan) -> bool:
        """Take ``plan`` if it was issued after the current one; return that."""
        if self.plan is not None and plan.issued <= self.plan.issued:
            self.reject('old_plan' if plan.issued < self.plan.issued else 'duplicate_plan')
            return False
        self.plan = plan
        self.plans += 1
        self._newest = max(self._newest, plan.stamp)
        return True

    def offer_command(self, roll: float, now: float) -> bool:
        """Take a plain roll command that arrived at ``now`` [s]; return True if usable."""
        if not (math.isfinite(roll) and abs(roll) <= self.params.psi_max * (1.0 + 1e-9)):
            self.reject('bad_command')
            return False
        self._command = (now, float(roll))
        self.commands += 1
        self._newest = max(self._newest, now)
        return True

    def _target(self, now: float) -> Tuple[Optional[float], str]:
        p, plan = self.params, self.plan
        if plan is not None and now < plan.end and now - plan.stamp <= p.max_age:
            self._fresh_until = max(self._fresh_until, min(plan.end, plan.stamp + p.max_age))
            return plan.at(now), 'plan'
        cmd = self._command
        if cmd is not None and (plan is None or cmd[0] > plan.stamp) \
                and now - cmd[0] <= p.max_age:
            self._fresh_until = max(self._fresh_until, cmd[0] + p.max_age)
            return cmd[1], 'command'
        if self._out is None:
            return None, 'none'            # nothing ever came: nothing to send
        if now <= self._fresh_until + p.hold:
            return self._out, 'hold'
        return math.copysign(p.safe_roll, self._out), 'safe'

    def output(self, now: float) -> Tuple[Optional[float], str]:
        """Return (roll [rad] or None before any input, mode) for the tick at ``now`` [s]."""
        p = self.params
        target, mode = self._target(now)
        if mode == 'safe' and self.mode != 'safe':
            self.safe_entered += 1
            self.safe_since = now
            self.safe_delay_max = max(self.safe_delay_max, now - self._newest)
        elif mode != 'safe':
            self.safe_since = None
        self.mode = mode
        self.counts[mode] += 1
        if target is None:
            return None, mode
        target = min(p.psi_max, max(-p.psi_max, target))
        if self._out is not None and self._last_t is not None and math.isfinite(p.rate_max):
            step = p.rate_max * max(0.0, now - self._last_t)
            target = min(self._out + step, max(self._out - step, target))
        self._out, self._last_t = target, now
        return target, mode
