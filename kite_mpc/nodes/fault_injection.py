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
Fault injection for the tests: a broken solver and broken ticks, set by environment only.

No ROS parameter can switch either on; the mpc node reads both variables once at start,
logs an ERROR while one is on and says so in /diagnostics.

* ``KITE_MPC_FAULT_INJECTION`` = ``raise`` | ``garbage`` | ``hang``: :class:`FaultySolver`
  wraps the real solver (every solve raises; returns NaN, out-of-U, failed or misshapen
  answers in turn; or blocks FAULT_HANG s). The core must turn each into a fallback.
  ``rebuild``: the solver is intact, but every run-time rebuild fails (check_rebuild),
  so the node must keep the running MPC and revert the change.
* ``KITE_MPC_TICK_FAULT`` = ``skip:K`` | ``delay:K:S``: :class:`TickFault` makes every
  K-th publishing tick send nothing, or send S seconds late. It stands for a node that
  really misses ticks, so the tests can show that their timing checks catch one.

Unset or empty is off; any other value stops the node at start (exit code 2) naming the
variable.
"""

import math
import os
import time
from dataclasses import replace

from kite_mpc.nodes import parameters as params
from kite_mpc.ocp_types import OcpSolution

#: environment variable that switches the solver fault injector on (tests only).
FAULT_INJECTION_ENV = 'KITE_MPC_FAULT_INJECTION'
#: solver faults (FaultySolver), and 'rebuild': every run-time rebuild of the MPC fails
SOLVER_FAULTS = ('raise', 'garbage', 'hang')
FAULT_MODES = SOLVER_FAULTS + ('rebuild',)
#: [s] how long each solve blocks with KITE_MPC_FAULT_INJECTION=hang (40 ticks of 50 ms).
FAULT_HANG = 2.0


def fault_injection_mode(environ=None) -> str:
    """Return the solver fault mode set by KITE_MPC_FAULT_INJECTION ('' = off)."""
    value = (os.environ if environ is None else environ).get(FAULT_INJECTION_ENV, '')
    if value == '':
        return ''
    if value not in FAULT_MODES:
        raise params.ParameterError(
            FAULT_INJECTION_ENV, f"environment variable is {value!r}, not one of "
                                 f"{', '.join(FAULT_MODES)}: unset it for normal operation")
    return value


def check_rebuild(mode):
    """Raise the injected rebuild failure when ``mode`` is 'rebuild' (else nothing)."""
    if mode == 'rebuild':
        raise RuntimeError(f'injected rebuild failure ({FAULT_INJECTION_ENV}=rebuild)')


class FaultySolver:
    """
    A ``solve_fn`` for MpcController that breaks the real solver on purpose (test hook).

    ``solve`` is the real solver (set once the controller is built). Modes: see the
    module docstring. The core must turn each into a fallback (notes §1.6).
    """

    def __init__(self, mode: str):
        if mode not in SOLVER_FAULTS:
            raise ValueError(f'unknown solver fault mode {mode!r}')
        self.mode = mode
        self.solve = None
        self.calls = 0

    def __call__(self, request):
        """Return a broken answer to ``request`` (or raise, or block), as the mode says."""
        self.calls += 1
        if self.mode == 'raise':
            raise RuntimeError(f'injected solver fault ({FAULT_INJECTION_ENV}=raise)')
        if self.mode == 'hang':
            time.sleep(FAULT_HANG)
            return self.solve(request)
        kind = self.calls % 4
        if kind == 2:   # the real answer with a failed status
            return replace(self.solve(request), success=False)
        # the other answers are garbage at once: no real solve thrown away (on a loaded
        # machine that CPU was the test's, not the fault handling's)
        n = len(request.guess_controls)
        controls = ([math.nan] * n if kind == 0 else      # not finite
                    [1e6] * n if kind == 1 else           # far outside U
                    [0.0] * (n + 3))                       # wrongly shaped
        return OcpSolution(controls=controls, states=request.guess_states, success=True,
                           status='injected garbage', iterations=0, objective=-1e9)


#: environment variable of the tick fault (tests only): skip:K or delay:K:S
TICK_FAULT_ENV = 'KITE_MPC_TICK_FAULT'


class TickFault:
    """Every ``every``-th publishing tick is skipped (``delay`` None) or ``delay`` s late."""

    def __init__(self, every: int, delay=None):
        self.every = int(every)
        self.delay = delay
        self.count = 0
        self.skipped = 0
        self.delayed = 0

    @property
    def label(self) -> str:
        """Return the variable's value this fault was made from."""
        if self.delay is None:
            return f'skip:{self.every}'
        return f'delay:{self.every}:{self.delay:g}'

    def before_publish(self) -> bool:
        """Apply the fault to this tick; return False if it must not publish."""
        self.count += 1
        if self.count % self.every:
            return True
        if self.delay is None:
            self.skipped += 1
            return False
        self.delayed += 1
        time.sleep(self.delay)
        return True


def tick_fault(environ=None):
    """Return the TickFault set by KITE_MPC_TICK_FAULT, or None when it is unset or empty."""
    value = (os.environ if environ is None else environ).get(TICK_FAULT_ENV, '')
    if value == '':
        return None
    parts = value.split(':')
    try:
        if parts[0] == 'skip' and len(parts) == 2:
            fault = TickFault(int(parts[1]))
        elif parts[0] == 'delay' and len(parts) == 3:
            fault = TickFault(int(parts[1]), float(parts[2]))
        else:
            raise ValueError(value)
        if fault.every < 1 or not (fault.delay is None or 0.0 < fault.delay < 10.0):
            raise ValueError(value)
    except ValueError:
        raise params.ParameterError(
            TICK_FAULT_ENV, f'environment variable is {value!r}, not skip:K or delay:K:S '
                            '(K >= 1, 0 < S < 10): unset it for normal operation') from None
    return fault
