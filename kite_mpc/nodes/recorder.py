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
The mpc node's per-tick CSV (``record_file``): one row per published command.

Each row also holds the kite position (phi, beta) of the state the tick answered, taken
from ``kite_state`` by stamp: a row waits up to WAIT_TICKS periods for its state, then is
written without it (nan). Rows are written in tick order. The last columns are the mode
and the output stage's decision (kite_mpc.command_output): source, what it requested and
what the law proposed [rad], rate limited (0/1), the envelope's state and violation.
"""

from collections import deque
import csv
import math

#: columns of the CSV; the first 15 are what kite_mpc.evaluation reads.
COLUMNS = ('time', 'phi', 'beta', 'd', 'eta', 'eta2', 'region', 'K_GL', 'roll_cmd',
           'law', 'reason', 'solve_time', 'objective', 'baseline_objective', 'speed',
           'step_time', 'stamp', 'input_age', 'latency', 'tick_time', 'publish_time',
           'guidance_roll', 'iterations', 'received_time', 'mode', 'source', 'requested',
           'law_roll', 'rate_limited', 'envelope', 'envelope_violation')
#: [-] sample periods a row waits for its kite state before it is written without it
WAIT_TICKS = 2.5


class TickRecorder:
    """Write the ticks of the mpc node (``Tick``) to ``path``, matched to their kite states."""

    def __init__(self, path, sample_period):
        self._handle = open(path, 'w', newline='', buffering=1)   # OSError: the caller's
        self._writer = csv.writer(self._handle)
        self._writer.writerow(COLUMNS)
        self._wait = WAIT_TICKS * sample_period
        self._states = {}             # stamp_ns -> (phi, beta) of recent kite states
        self._order = deque()         # their stamps, oldest first (at most 128 kept)
        self._pending = deque()       # ticks waiting for their kite state

    def add_state(self, stamp_ns, phi, beta):
        """Remember the position of the kite state stamped ``stamp_ns``."""
        if stamp_ns not in self._states:
            self._order.append(stamp_ns)
            if len(self._order) > 128:
                self._states.pop(self._order.popleft(), None)
        self._states[stamp_ns] = (phi, beta)

    def add_tick(self, tick):
        """Queue the tick's row; write the rows whose state has arrived or waited enough."""
        self._pending.append(tick)
        self._flush(now=tick.time)

    def close(self):
        """Write every row still waiting (without its state if it never came) and close."""
        if self._handle is not None:
            self._flush(now=math.inf)
            self._handle.close()
            self._handle = None

    def _flush(self, now):
        while self._pending:
            first = self._pending[0]
            where = self._states.get(first.sample.stamp_ns)
            if where is None and now - first.time < self._wait:
                return
            self._pending.popleft()
            self._write(first, where or (math.nan, math.nan))

    def _write(self, tick, where):
        s, r, o = tick.sample, tick.result, tick.output

        def num(name):
            return float(getattr(r, name)) if r is not None else math.nan
        self._writer.writerow([
            f'{tick.time:.6f}', where[0], where[1], s.d, s.eta, s.eta2, s.region, s.K_GL,
            tick.roll, tick.law, tick.reason, num('solve_time'), num('objective'),
            num('baseline_objective'), s.speed, num('step_time'), f'{s.stamp_ns * 1e-9:.6f}',
            f'{tick.input_age:.6f}', f'{tick.latency:.6f}', f'{tick.tick_time:.6f}',
            f'{tick.publish_time:.6f}', num('guidance_roll'),
            int(r.iterations) if r is not None else -1, f'{tick.received_time:.6f}',
            tick.mode, *((o.source, o.requested, o.law_roll, int(o.limited), o.envelope,
                          o.violation or 'none') if o is not None else ('',) * 6)])
