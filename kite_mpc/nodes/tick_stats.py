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
What the mpc node keeps of its ticks, and the thread that publishes at a deadline.

The Tick record, the counts and /diagnostics windows (:class:`TickStats`), and
:class:`DeadlinePublisher`, which publishes at tick + budget without blocking the executor.
"""

from collections import Counter
from dataclasses import dataclass
import math
import queue
import threading
import time
import traceback

from kite_mpc.nodes import diagnostics as diag
from kite_mpc.nodes import messages as msgs
from kite_mpc.nodes.stale_policy import LAW_HOLD, LAW_LEVEL, LAW_LOITER


@dataclass(frozen=True)
class Tick:
    """What one MPC tick did (for the record, the status line and tests)."""

    time: float                # [s] publication, since the node started
    tick_time: float           # [s] ROS time of the timer tick (since the epoch)
    publish_time: float        # [s] ROS time of the publication (since the epoch)
    sample: msgs.GuidanceSample
    roll: float                # [rad] published roll_cmd
    law: str                   # [-] mpc, guidance, hold, loiter, level, manual, escape(_loiter)
    reason: str                # [-] '' when the MPC command went out
    input_age: float           # [s] tick time - stamp of the state used
    latency: float             # [s] publication - stamp of the state used
    result: object = None      # core MpcResult (None when no step ran)
    received_time: float = math.nan   # [s] ROS time the guidance used arrived here
    output: object = None      # command_output.Output: source, envelope, rate limit
    mode: str = ''             # [-] mpc.mode of the tick


class TickStats:
    """Counts since start, windows since the last /diagnostics, the controller's status line."""

    def __init__(self):
        self.laws = Counter()               # law -> ticks since start
        self.reasons = Counter()            # fallback reason -> ticks since start
        self.overruns = 0                   # steps that returned after their deadline
        self.misses = 0                     # 'late' fallbacks in the window
        (self.solve, self.step, self.age, self.jitter, self.latency, self.overrun,
         self.kgl_diff) = (diag.Window() for _ in range(7))
        self._lock = threading.Lock()       # the status line is read from another thread
        self._ticks, self._mpc, self._d = 0, 0, diag.Window()

    def account(self, tick):
        """Count one published tick."""
        self.laws[tick.law] += 1
        if tick.reason:
            self.reasons[tick.reason] += 1
        if tick.reason == 'late':
            self.misses += 1
        self.age.add(tick.input_age)
        self.latency.add(tick.latency)
        r = tick.result
        if r is not None:
            self.solve.add(float(r.solve_time))
            self.step.add(float(r.step_time))
            self.kgl_diff.add(abs(float(r.guidance_roll) - tick.sample.K_GL))
        with self._lock:
            self._ticks += 1
            self._mpc += tick.law == 'mpc'
            self._d.add(tick.sample.d)

    def overran(self, overrun):
        """Count a step that returned ``overrun`` [s] after its deadline."""
        self.overruns += 1
        self.overrun.add(overrun)

    def take_status(self):
        """Return (ticks, mpc ticks, cross-track RMS [m]) since the last call, and reset."""
        with self._lock:
            out = (self._ticks, self._mpc, self._d.rms)
            self._ticks, self._mpc = 0, 0
            self._d.reset()
        return out

    def values(self):
        """Return the /diagnostics values of the counts and the window."""
        laws, published = self.laws, sum(self.laws.values())
        out = {
            'published': published, 'mpc_commands': laws['mpc'],
            'guidance_commands': laws['guidance'], 'hold_commands': laws[LAW_HOLD],
            'loiter_commands': laws[LAW_LOITER] + laws[LAW_LEVEL],
            'mpc_share': laws['mpc'] / published if published else math.nan,
            'deadline_misses': self.reasons['late'], 'deadline_misses_window': self.misses,
            'solve_time_mean_window': self.solve.mean, 'solve_time_max_window': self.solve.max,
            'step_time_max_window': self.step.max,
            'input_age_mean_window': self.age.mean, 'input_age_max_window': self.age.max,
            'latency_max_window': self.latency.max, 'tick_jitter_max_window': self.jitter.max,
            'step_overruns': self.overruns, 'step_overrun_max_window': self.overrun.max,
            'guidance_roll_difference_max_window': self.kgl_diff.max,
        }
        for reason in sorted(self.reasons):
            out[f'fallback_{reason}'] = self.reasons[reason]
        return out

    def reset_window(self):
        """Start the next /diagnostics window."""
        for w in (self.solve, self.step, self.age, self.jitter, self.kgl_diff, self.latency,
                  self.overrun):
            w.reset()
        self.misses = 0


class DeadlinePublisher:
    """A thread that calls ``send(*args)`` at each submitted deadline, in order."""

    def __init__(self, send, logger):
        self._send, self._logger = send, logger
        self._jobs = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name='mpc_deadline', daemon=True)
        self._thread.start()

    def submit(self, deadline, args):
        """Call send(*args) at ``deadline`` [s, time.monotonic]."""
        self._jobs.put((deadline, args))

    def stop(self, timeout=1.0):
        """Send what is queued, then end the thread."""
        self._jobs.put(None)
        self._thread.join(timeout)

    def _run(self):
        while True:
            job = self._jobs.get()
            if job is None:
                return
            deadline, args = job
            wait = deadline - time.monotonic()
            if wait > 0.0:
                time.sleep(wait)
            try:
                self._send(*args)
            except Exception:   # noqa: B902 - logged; the next tick publishes again
                self._logger.error('publishing the command failed:\n' + traceback.format_exc(),
                                   throttle_duration_sec=5.0)
