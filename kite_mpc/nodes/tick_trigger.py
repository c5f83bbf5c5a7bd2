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
What starts the mpc node's ticks (``mpc.trigger``): its timer, the phase lock, the watchdog.

* ``timer``: the timer of period delta ticks.
* ``locked``: the same timer, its phase moved to follow the guidance (``PhaseLock``): once
  a second at most, one interval lengthened or shortened by the shift, delta again after.
* ``guidance``: the first fresh guidance of each timer period ticks (:meth:`on_guidance`);
  a watchdog ``mpc.trigger_window`` into the period ticks with the newest if none came.

Extracted from mpc_node.py; the node calls ``on_tick`` for every tick and reads
:meth:`values` for /diagnostics. Every setting it uses is read-only after start.
"""

import math

from kite_mpc.nodes.phase_lock import PhaseLock

#: trigger locked: the phase is checked every this many ticks
LOCK_EVERY = 20


class TickTrigger:
    """The tick sources of the mpc node; ``active()`` says whether the node commands."""

    def __init__(self, node, settings, on_tick, active, group):
        self._node, self._on_tick, self._active = node, on_tick, active
        self._settings = settings
        self._group = group
        self.period_done = True             # trigger guidance: this period's tick ran
        self.watchdog_ticks = 0
        self.timer = node.create_timer(settings.sample_period, self._on_timer,
                                       callback_group=group)
        self._watchdog = self._watchdog_start = None   # trigger guidance (_on_timer)
        self.phase = (PhaseLock(settings.sample_period, settings.lock_margin)
                      if settings.trigger == 'locked' else None)
        self._shifting = False                         # trigger locked: period changed
        self._lock_ticks = self.phase_shifts = 0

    def on_guidance(self, now_ns):
        """Take the arrival of fresh guidance at ``now_ns`` [ns]: may tick (trigger guidance)."""
        if self.phase is not None:
            self.phase.add(now_ns)
        if self._settings.trigger == 'guidance' and not self.period_done and self._active():
            self.period_done = True     # the period's first fresh guidance ticks now
            self._on_tick()

    def values(self):
        """Return the /diagnostics values of the trigger."""
        return {'trigger': self._settings.trigger, 'watchdog_ticks': self.watchdog_ticks,
                'phase_lock': self.phase.status if self.phase else 'off',
                'phase_lag': self.phase.lag if self.phase else math.nan,
                'phase_shifts': self.phase_shifts}

    def cancel(self):
        """Stop the timer."""
        self.timer.cancel()

    def _on_timer(self):
        """Tick (trigger timer, locked), or open the period for the first fresh guidance."""
        settings = self._settings
        if settings.trigger in ('timer', 'locked'):
            if self._shifting:
                # this call set the shifted next call time: back to delta from here on
                self.timer.timer_period_ns = int(round(settings.sample_period * 1e9))
                self._shifting = False
                self.phase_shifts += 1
            elif self.phase is not None:
                until = self.timer.time_until_next_call()
                if until is not None:
                    self.phase.tick(settings.sample_period - until * 1e-9)
            self._on_tick()
            if self.phase is not None:
                self._relock()
            return
        if not self.period_done and self._active():
            # the closing period got no command (its watchdog was late or re-aligned under
            # a stall): send it now, before the next period opens
            self.watchdog_ticks += 1
            self._on_tick()
        self.period_done = False
        if self._watchdog is None and self._watchdog_start is None:
            # the watchdog runs mpc.trigger_window after this timer's grid point
            delta, window = settings.sample_period, settings.trigger_window
            delay = self.timer.time_until_next_call() * 1e-9 - delta + window
            if delay < 1e-3:
                delay += delta
            self._watchdog_start = self._node.create_timer(delay, self._start_watchdog,
                                                           callback_group=self._group)

    def _relock(self):
        """Trigger locked: move the timer's phase to follow the guidance, once per second."""
        self._lock_ticks += 1
        if self._shifting or self._lock_ticks % LOCK_EVERY:
            return
        until = self.timer.time_until_next_call()
        if until is None:
            return
        shift = self.phase.shift(self._node.get_clock().now().nanoseconds + until)
        if shift is None:
            return
        # no new timer: the next call stays where it is, the one after comes delta + shift
        # later (rcl adds the period when a call fires), then delta again (_on_timer). The
        # one lengthened or shortened interval is the only irregular one.
        self.timer.timer_period_ns = int(round((self._settings.sample_period + shift) * 1e9))
        self._shifting = True

    def _start_watchdog(self):
        """Trigger guidance: start the periodic watchdog (this is its first call)."""
        self._node.destroy_timer(self._watchdog_start)
        self._watchdog_start = None
        self._watchdog = self._node.create_timer(self._settings.sample_period,
                                                 self._on_watchdog, callback_group=self._group)
        self._on_watchdog()

    def _on_watchdog(self):
        """Trigger guidance: tick now if no fresh guidance came within the window."""
        delta, window = self._settings.sample_period, self._settings.trigger_window
        # still mpc.trigger_window after the period timer? (a stall may have shifted it)
        until = self.timer.time_until_next_call() * 1e-9
        if abs((until - (delta - window) + 0.5 * delta) % delta - 0.5 * delta) > 2e-3:
            self._node.destroy_timer(self._watchdog)
            self._watchdog = None                # re-armed by the next period timer
        if not self.period_done:
            self.period_done = True
            self.watchdog_ticks += 1
            self._on_tick()
