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
Native hand-off of a solve to a worker thread that needs no GIL (``handoff.cpp``).

Why: a Python worker thread has to wake up, take the GIL, run a few bytecodes and only
then enter the solver, and the caller has to take the GIL back to see that it is done:
measured here (``python benchmarks/step_phases.py``), ~0.15 ms per step on the way in
and up to 0.7 ms in the tail, on a solve of ~0.6 ms.  Here the worker is a thread that
never leaves C: it sleeps on a futex, is *armed* at the start of a step (it wakes while
the caller prepares the request, spinning with ``sched_yield`` so that it does not take
the other CPU from anybody), and calls the solver's CasADi function buffer the moment the
caller submits; the caller waits in C too (ctypes releases the GIL), spinning for
``spin`` seconds and then sleeping on the futex up to its timeout.  Arms come
periodically (the node's timer), so after two of them the worker also wakes by itself
shortly before the next one is due and spins around that moment (``arm_spin`` in all, once
per interval; ``wake_ahead``): an arm that finds it spinning costs the caller no system
call (the futex wake of a sleeping worker took 25-100 us of every step here,
``benchmarks/step_phases.py``).

The evaluation is CasADi's own buffer evaluation, looked up in the libcasadi already
loaded (:func:`kite_mpc.casadi_internals.function_buffer_eval`, the one use of a CasADi
internal here), on the buffer's own pointer: the same call as the trigger, without
Python.  The C++ source ships with the package and is compiled once with the configured
compiler into the compiled-code cache (:mod:`kite_mpc.codegen`), never inside a tick.
Only one job is in flight at a time; a job still running when the caller gives up keeps
the worker busy until it ends (``busy``), exactly like the Python worker.
"""

import ctypes
from pathlib import Path
import threading

from kite_mpc import casadi_internals
from kite_mpc.codegen import compile_cached

#: the shipped source of the worker
SOURCE = Path(__file__).with_name('handoff.cpp')
#: states of handoff.cpp
IDLE, ARMED, JOB, RUNNING, DONE, STOP = range(6)

_LIBRARIES = {}            # (path) -> loaded ctypes library, one per process
_LOCK = threading.Lock()


def _bind(lib):
    """Declare the C signatures (ctypes releases the GIL during every call)."""
    vp, d = ctypes.c_void_p, ctypes.c_double
    signatures = {
        'kite_handoff_size': ([], ctypes.c_long),
        'kite_handoff_init': ([vp, vp, vp, d, ctypes.c_int], None),
        'kite_handoff_serve': ([vp], ctypes.c_int),
        'kite_handoff_arm': ([vp], ctypes.c_int),
        'kite_handoff_submit': ([vp], ctypes.c_int),
        'kite_handoff_busy': ([vp], ctypes.c_int),
        'kite_handoff_wait': ([vp, d, d], ctypes.c_int),
        'kite_handoff_state': ([vp], ctypes.c_int),
        'kite_handoff_error': ([vp], ctypes.c_int),
        'kite_handoff_start': ([vp], d),
        'kite_handoff_end': ([vp], d),
        'kite_handoff_wakes': ([vp], ctypes.c_long),
        'kite_handoff_stop': ([vp], None),
    }
    for name, (args, res) in signatures.items():
        fn = getattr(lib, name)
        fn.argtypes, fn.restype = args, res
    return lib


def load_library(cache_dir, compiler, flags):
    """Return the compiled worker (ctypes), compiling it on a cache miss."""
    lib_path, _ = compile_cached(
        'kite_handoff', lambda path: path.write_bytes(SOURCE.read_bytes()), cache_dir,
        compiler, flags, suffix='.cpp', libs=('-lstdc++',),
        hint='install a C++ compiler (g++) or set native_handoff false')
    with _LOCK:
        if lib_path not in _LIBRARIES:
            _LIBRARIES[lib_path] = _bind(ctypes.CDLL(str(lib_path)))
        return _LIBRARIES[lib_path]


class NativeHandoff:
    """
    A worker thread that runs ``eval(buffer)`` in C, one job at a time.

    ``eval_address``/``buffer_address``: a C function ``void (void *)`` and its argument
    (by default CasADi's buffer evaluation and a FunctionBuffer, see ``for_buffer``).
    ``arm_spin`` [s]: how long an armed worker spins before it sleeps again;
    ``wake_ahead``: also wake by itself around the next periodic arm.  The owner
    keeps whatever ``buffer_address`` points to alive until :meth:`stop` has returned.
    """

    def __init__(self, lib, eval_address, buffer_address, arm_spin, name='kite_mpc_solver',
                 keep=None, wake_ahead=True):
        self._lib = lib
        self._keep = keep      # what buffer_address points into, kept alive with the worker
        self._h = ctypes.create_string_buffer(lib.kite_handoff_size())
        self._ptr = ctypes.cast(self._h, ctypes.c_void_p)
        lib.kite_handoff_init(self._ptr, eval_address, buffer_address, float(arm_spin),
                              int(bool(wake_ahead)))
        # the thread holds the state block (and the buffer) until it returns, even if this
        # object is dropped while a hung job runs
        self._thread = threading.Thread(target=self._serve, args=(lib, self._h, keep),
                                        name=name, daemon=True)
        self._thread.start()

    @staticmethod
    def _serve(lib, block, keep):
        lib.kite_handoff_serve(ctypes.cast(block, ctypes.c_void_p))

    @classmethod
    def for_buffer(cls, function_buffer, arm_spin, cache_dir, compiler, flags, keep=None,
                   wake_ahead=True):
        """
        Return a hand-off that evaluates a casadi.FunctionBuffer (its trigger, in C).

        ``keep``: what owns the arrays the buffer's arguments and results point into; the
        worker thread holds it (and the buffer) until it returns, so that a solve still
        running when the owner is dropped never writes into freed memory.
        """
        lib = load_library(cache_dir, compiler, flags)
        return cls(lib, casadi_internals.function_buffer_eval(),
                   casadi_internals.buffer_address(function_buffer), arm_spin,
                   keep=(function_buffer, keep), wake_ahead=wake_ahead)

    def arm(self):
        """Wake the worker to spin for the coming job; False if a job is in flight."""
        return bool(self._lib.kite_handoff_arm(self._ptr))

    def submit(self):
        """Start the job on the loaded buffers; False if one is in flight."""
        return bool(self._lib.kite_handoff_submit(self._ptr))

    @property
    def busy(self):
        """Return True while a job is queued or running."""
        return bool(self._lib.kite_handoff_busy(self._ptr))

    @property
    def state(self):
        """Return which of IDLE, ARMED, JOB, RUNNING, DONE, STOP the worker is in."""
        return int(self._lib.kite_handoff_state(self._ptr))

    def wait(self, timeout, spin=0.0):
        """Return True if the job is done within ``timeout`` [s], spinning ``spin`` [s] first."""
        return bool(self._lib.kite_handoff_wait(self._ptr, max(0.0, float(timeout)),
                                                max(0.0, float(spin))))

    def last(self):
        """Return (start, end, raised) of the last job; times on time.perf_counter's clock."""
        lib, p = self._lib, self._ptr
        return lib.kite_handoff_start(p), lib.kite_handoff_end(p), bool(lib.kite_handoff_error(p))

    @property
    def wakes(self):
        """Return how many futex wake system calls the hand-off has made."""
        return int(self._lib.kite_handoff_wakes(self._ptr))

    def stop(self, timeout=1.0):
        """Stop the worker (a running job is finished first, waited for up to ``timeout``)."""
        self._lib.kite_handoff_stop(self._ptr)
        self._thread.join(timeout)

    def is_alive(self):
        """Return True while the worker thread runs."""
        return self._thread.is_alive()
