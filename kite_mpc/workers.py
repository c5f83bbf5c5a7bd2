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
Who runs the solve: a worker thread, one job in flight at a time.

The caller (``MpcController``) writes the request into the OCP's buffers and hands a
job to the worker, which runs nothing but the solver's C code (CasADi releases the GIL),
then collects the answer itself.  :func:`start_worker` chooses by parameter: the native
hand-off (``mpc.native_handoff``, :mod:`kite_mpc.handoff`: a thread that never leaves C)
or a Python thread (portable), to which the native one degrades if it cannot be made
ready.  Both give jobs with the same interface (``finished``, ``wait``, ``error``,
``solve_time``, ``solution``).

Background work beside the ticks (a run-time rebuild of the solver) runs through an
:class:`OffTickGate`: its Python pauses while a tick is under way or due, so that it
never holds the GIL, nor takes a CPU, when the tick needs them.
"""

import contextlib
import math
import os
import queue
import sys
import threading
import time

from kite_mpc.solvers import Degraded, degraded_reason

#: gives the CPU (and the GIL) away for a moment
_yield = getattr(os, 'sched_yield', lambda: time.sleep(0.0))


class JobRecord:
    """What the caller keeps of one solve handed to a worker (either kind of worker)."""

    __slots__ = ('request', 'step_index', 'epoch', 'collect', 'raw', 'solution', 'error',
                 'solve_time', 'end_time')

    def __init__(self, request, step_index, epoch, collect):
        self.request = request
        self.step_index = step_index
        self.epoch = epoch
        self.collect = collect      # raw answer -> OcpSolution, run by the caller
        self.raw = None
        self.solution = None
        self.error = None
        self.solve_time = math.nan
        self.end_time = math.nan    # [s] time.perf_counter() when the solve ended


class Job(JobRecord):
    """
    One solve handed to the worker thread.

    The worker calls ``run()`` only; the caller turns its return value into the
    OcpSolution with ``collect(raw)`` once the job is finished (``MpcController``),
    so that the worker does no Python work the caller would wait for.  ``_signal`` is a
    plain lock held from creation until the worker is done: the caller first polls
    ``finished`` (yielding the CPU, not holding the GIL) for up to ``spin`` seconds, then
    blocks on the lock; a blocked thread on an idle virtual CPU can take 0.1-1 ms to wake.
    """

    __slots__ = ('run', 'finished', '_signal')

    def __init__(self, request, step_index, epoch, run, collect):
        super().__init__(request, step_index, epoch, collect)
        self.run = run
        self.finished = False
        self._signal = threading.Lock()
        self._signal.acquire()

    def finish(self):
        """Mark the job done and wake the waiting caller (worker thread)."""
        self.finished = True
        self._signal.release()

    def wait(self, timeout, spin=0.0):
        """Return True if the job is done within ``timeout`` [s] (caller thread)."""
        start = now = time.perf_counter()
        end = start + min(spin, timeout)
        while not self.finished and now < end:
            _yield()                 # releases the GIL: the worker's last lines need it
            now = time.perf_counter()
        if self.finished:
            return True
        remaining = start + timeout - now
        if remaining > 0.0:
            return self._signal.acquire(timeout=remaining) or self.finished
        return self._signal.acquire(blocking=False) or self.finished


class NativeJob(JobRecord):
    """
    One solve handed to the native worker (:class:`kite_mpc.handoff.NativeHandoff`).

    The interface of :class:`Job`; ``finished``, ``solve_time`` and ``error`` come from
    the worker's state, which describes this job until the next one is submitted (only
    after this one has been harvested).
    """

    __slots__ = ('_handoff', '_done')

    def __init__(self, request, step_index, epoch, handoff, collect):
        super().__init__(request, step_index, epoch, collect)
        self._handoff = handoff
        self._done = False

    @property
    def finished(self):
        """Return True once the worker is done with this job."""
        if not self._done and not self._handoff.busy:
            self.finish()
        return self._done

    def finish(self, error=None):
        """Record the worker's timing and outcome of this job (or ``error``)."""
        start, end, raised = self._handoff.last()
        self.solve_time, self.end_time = end - start, end
        if error is None and raised:
            error = RuntimeError('the solver raised a C++ exception (native hand-off)')
        self.error = error
        self._done = True

    def wait(self, timeout, spin=0.0):
        """Return True if the job is done within ``timeout`` [s] (caller thread)."""
        if self.finished:
            return True
        self._handoff.wait(timeout, spin)    # in C, without the GIL
        return self.finished


class NativeWorker:
    """The solver thread in C (kite_mpc.handoff): armed at the start of every step."""

    kind = 'native'

    def __init__(self, ocp, params):
        from kite_mpc.handoff import NativeHandoff   # compiles the worker on a cache miss
        self.handoff = NativeHandoff.for_buffer(
            ocp.solve_buffer, params.spin_wait, ocp.cache_dir, params.jit_compiler,
            params.jit_flags, keep=ocp, wake_ahead=params.wake_ahead)

    def arm(self):
        self.handoff.arm()

    def job(self, request, step_index, epoch, ocp):
        """Return the job that solves ``request`` loaded into ``ocp``'s buffers."""
        return NativeJob(request, step_index, epoch, self.handoff, lambda raw: ocp.unload())

    def submit(self, job):
        if not self.handoff.submit():          # never: a step submits only when idle
            job.finish(RuntimeError('native hand-off refused the job (worker busy)'))

    def stop(self):
        self.handoff.stop(timeout=0.0)

    def join(self, timeout=None):
        self.handoff.stop(timeout)


class PythonWorker(threading.Thread):
    """The solver thread: takes jobs one at a time, never more than one in flight."""

    kind = 'python'

    def __init__(self):
        super().__init__(name='kite_mpc_solver', daemon=True)
        self._jobs = queue.SimpleQueue()

    def arm(self):
        """Nothing to prepare: the thread wakes when the job comes."""

    def job(self, request, step_index, epoch, ocp):
        """Return the job that solves ``request`` loaded into ``ocp``'s buffers."""
        return Job(request, step_index, epoch, ocp.run, lambda raw: ocp.unload())

    def submit(self, job):
        self._jobs.put(job)

    def stop(self):
        self._jobs.put(None)

    def run(self):
        while True:
            job = self._jobs.get()
            if job is None:
                return
            t = time.perf_counter()
            try:
                job.raw = job.run()
            except BaseException as exc:   # noqa: B902 - reported to the caller as EXCEPTION
                job.error = exc
            job.end_time = time.perf_counter()
            job.solve_time = job.end_time - t
            job.finish()


def _c_key(function):
    """Return what identifies a C function across calls (a bound method is new each time)."""
    return (getattr(function, '__module__', None),
            getattr(function, '__qualname__', None) or type(function).__name__)


def start_worker(ocp, params, native=True):
    """
    Return (worker, degraded): the native hand-off if asked for and ready, else a Python thread.

    ``native`` False (an injected solve function) always gives the Python thread;
    ``degraded``: [Degraded] when ``params.native_handoff`` could not be made ready.
    """
    degraded = []
    if native and params.native_handoff:
        try:
            return NativeWorker(ocp, params), degraded
        except Exception as exc:   # noqa: B902 - any failure: the Python worker
            degraded.append(Degraded('mpc.native_handoff', degraded_reason(exc)))
    worker = PythonWorker()
    worker.start()
    return worker, degraded


class OffTickGate:
    """
    Lets background threads run Python only while the periodic tick does not need it.

    The tick calls :meth:`tick_started` when it starts and :meth:`tick_done` when it has
    sent its command. A thread inside :meth:`paced` pauses at its next Python function
    call while a tick is under way, or from ``lead`` [s] before the next tick is due
    (the last start + ``period``) until it starts (at most ``lead`` / 2 past its due
    time: a tick that does not come, an inactive node, never stops the work), and goes
    on once the tick is done. A C function call (building or serializing a CasADi
    Function holds the interpreter for its whole length) cannot be paused once under
    way: the gate times every one the paced thread makes, and one that has held it
    longer than ``C_CALL_MIN`` before starts only where twice that time (at most
    ``C_CALL_ROOM`` of the period) is left before the next tick, else right after it.
    What pauses is the thread's own Python, through a profile function of that thread
    only (``sys.setprofile``).

    Why: on a loaded machine a thread that holds the GIL can be preempted by another
    process, and the tick that wakes then waits for the GIL until that thread runs
    again (measured beside two busy processes: a run-time rebuild made 7-10 % of the
    ticks' intervals irregular while a bare timer stayed regular); a 10-20 ms
    serialization begun just before a tick delayed it by as much.
    """

    C_CALL_MIN = 0.001     # [s] C calls that took longer than this are placed between ticks
    C_CALL_ROOM = 0.6      # [-] of the period: the most room a C call waits for

    def __init__(self, period, lead=0.01):
        if not period > 0.0 or not 0.0 <= lead < period:
            raise ValueError('need period > 0 and 0 <= lead < period')
        self.period, self.lead = float(period), float(lead)
        self._cond = threading.Condition()
        self._busy_since = None     # [s, monotonic] start of the tick under way
        self._due = None            # [s, monotonic] when the next tick is due
        self.pauses = 0             # times a paced thread waited for a tick
        self.c_calls = {}           # (module, name) -> longest time [s] a C call took
        self._local = threading.local()

    def tick_started(self):
        """Call at the start of every tick (from the tick's thread)."""
        now = time.monotonic()
        with self._cond:
            self._busy_since = now
            self._due = now + self.period

    def tick_done(self):
        """Call once the tick has sent its command: paced threads go on."""
        with self._cond:
            self._busy_since = None
            self._cond.notify_all()

    def _blocked_until(self, now, room=0.0):
        """
        Return until when [s, monotonic] a paced thread must wait at ``now``, or None.

        ``room`` [s]: the time the thread needs before the next tick is due (a C call).
        """
        if self._busy_since is not None:     # a tick under way (not longer than a period)
            end = self._busy_since + self.period
            return end if now < end else None
        due = self._due
        if due is not None and due - max(self.lead, room) <= now < due + 0.5 * self.lead:
            return due + 0.5 * self.lead
        return None

    def wait(self, room=0.0):
        """Return once the tick does not need the interpreter for ``room`` [s]."""
        with self._cond:
            paused = False
            while True:
                until = self._blocked_until(time.monotonic(), room)
                if until is None:
                    break
                paused = True
                self._cond.wait(max(0.0, until - time.monotonic()))
            self.pauses += paused

    def room(self, function):
        """Return the room [s] a C call of ``function`` needs before a tick (0: none)."""
        longest = self.c_calls.get(_c_key(function), 0.0)
        if longest <= self.C_CALL_MIN:
            return 0.0
        return min(2.0 * longest, self.C_CALL_ROOM * self.period)

    def _profile(self, frame, event, arg):
        if event == 'call':
            due = self._due
            if self._busy_since is not None or due is not None and \
                    due - self.lead <= time.monotonic() < due + 0.5 * self.lead:
                self.wait()
        elif event == 'c_call':
            room = self.room(arg)
            if room > 0.0:
                self.wait(room)
            self._local.calls.append((arg, time.perf_counter()))
        elif event in ('c_return', 'c_exception') and self._local.calls:
            function, start = self._local.calls.pop()
            took, key = time.perf_counter() - start, _c_key(function)
            if took > self.c_calls.get(key, 0.0):
                self.c_calls[key] = took

    @contextlib.contextmanager
    def paced(self):
        """Run the block of the calling thread paced by the ticks (see the class)."""
        previous = sys.getprofile()
        self._local.calls = []
        sys.setprofile(self._profile)
        try:
            yield self
        finally:
            sys.setprofile(previous)
