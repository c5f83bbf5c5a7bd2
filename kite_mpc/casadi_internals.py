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
Everything that relies on CasADi beyond its public API, in one place.

* the layout of the C code CasADi generates for a whole Fatrop solver (the generated
  solver backend reads the solve's outcome from its static memory);
* the C++ symbol behind ``Function.buffer()``'s trigger (the native hand-off calls it
  without Python).

Each check fails with a RuntimeError naming the parameter that avoids it; the callers
(:mod:`kite_mpc.solvers`, :mod:`kite_mpc.workers`) then degrade to the portable path.
"""

import ctypes
import os
from pathlib import Path
import shutil
import tempfile

import casadi as ca
import casadi.casadi as _casadi_module
import numpy as np

from kite_mpc import codegen

#: casadi::_function_buffer_eval(void*), Itanium C++ ABI (gcc, clang)
EVAL_SYMBOL = '_ZN6casadi21_function_buffer_evalEPv'

#: appended to CasADi's generated code of the whole Fatrop solver (same translation unit:
#: the solver's memory is static there); {name} is the solver's name
_STATUS_SOURCE = r"""
/* kite_mpc: the outcome of the last solve in memory 0, the first one checked out: the
   function buffer KiteOcp makes right after loading its private copy of this library */
#if CASADI_MAX_NUM_THREADS < 2
#error "compile with -DCASADI_MAX_NUM_THREADS=2: memory 0 is the buffer's, 1 for a direct call"
#endif
CASADI_SYMBOL_EXPORT void {name}_status(long long* flags, double* timers) {{
  const struct casadi_fatrop_data* d = &casadi_f0_mem[0];
  flags[0] = d->success;
  flags[1] = d->return_status;
  flags[2] = d->stats.iterations_count;
  timers[0] = d->stats.time_total;
  timers[1] = d->stats.initialization_time;
  timers[2] = d->stats.eval_hess_time;
  timers[3] = d->stats.eval_jac_time;
  timers[4] = d->stats.eval_grad_time;
  timers[5] = d->stats.eval_obj_time;
  timers[6] = d->stats.eval_cv_time;
  timers[7] = d->stats.compute_sd_time;
}}
"""
#: the Fatrop timers ``{name}_status`` reads, in its order (names of stats()['fatrop'])
FATROP_TIMERS = ('time_total', 'initialization_time', 'eval_hess_time', 'eval_jac_time',
                 'eval_grad_time', 'eval_obj_time', 'eval_cv_time', 'compute_sd_time')


def generated_solver_writer(solver):
    """
    Return write(path): CasADi's C code of the whole Fatrop solver, plus ``<name>_status``.

    The generated code calls Fatrop's C interface itself (no CasADi plugin at run time)
    and keeps the solver's state in one static memory; the appended accessor reads the
    outcome from there.  The code layout it relies on is checked: a CasADi whose code
    differs fails here, with the parameter that avoids this path.
    """
    name = solver.name()

    def write(path):
        codegen.function_writer(solver)(path)
        code = path.read_text()
        needed = (f'CASADI_SYMBOL_EXPORT int {name}(const casadi_real** arg, casadi_real** res, '
                  'casadi_int* iw, casadi_real* w, int mem){\n  return casadi_f0(',
                  'static struct casadi_fatrop_data casadi_f0_mem[CASADI_MAX_NUM_THREADS];')
        if not all(n in code for n in needed):
            raise RuntimeError(f'the generated code of {name} is not laid out as expected '
                               f'(CasADi {ca.__version__}); set generated_solver false')
        path.write_text(code + _STATUS_SOURCE.format(name=name))
    return write


def fatrop_link_flags():
    """Return the compiler arguments that build a generated Fatrop solver against CasADi's."""
    where = Path(ca.__file__).resolve().parent      # Fatrop's headers and library
    return ('-DCASADI_MAX_NUM_THREADS=2', f'-I{where / "include"}', f'-L{where}', '-lfatrop',
            f'-Wl,-rpath,{where}')


class GeneratedSolver:
    """
    A generated solver loaded privately: its Function and ``<name>_status`` (ctypes).

    The library keeps the solver's memory in static variables, so each KiteOcp loads its
    own copy of the cached file (dlopen shares one load per path): two OCPs in a process
    (a node rebuilding, tests, benchmarks) never share a memory.  The copy is removed
    once loaded.  ``status()`` costs ~1 us, against ~13 us for CasADi's stats() dict.
    """

    def __init__(self, library, name):
        try:        # next to the cache entry; a read-only cache: the temporary folder
            fd, private = tempfile.mkstemp(prefix=f'{Path(library).stem}.', suffix='.so',
                                           dir=str(Path(library).parent))
        except OSError:
            fd, private = tempfile.mkstemp(prefix=f'{Path(library).stem}.', suffix='.so')
        try:
            with os.fdopen(fd, 'wb') as out, open(library, 'rb') as src:
                shutil.copyfileobj(src, out)
            # ctypes first, then CasADi: the same path, so the same load and memory
            self._lib = ctypes.CDLL(private)
            self.function = ca.external(name, private)
        finally:
            os.unlink(private)
        self._fn = getattr(self._lib, f'{name}_status')
        self._fn.restype = None
        self._fn.argtypes = (ctypes.c_void_p, ctypes.c_void_p)
        self.flags = np.zeros(3, dtype=np.int64)
        self.timers = np.zeros(len(FATROP_TIMERS))
        self._args = (self.flags.ctypes.data, self.timers.ctypes.data)

    def status(self):
        """Return (success, return status, iterations) of the buffer's last solve."""
        self._fn(*self._args)
        f = self.flags
        return bool(f[0]), str(int(f[1])), int(f[2])


def function_buffer_eval():
    """Return the address of casadi::_function_buffer_eval in the loaded libcasadi."""
    # dlsym on the extension's handle searches the libraries it depends on: this is the
    # libcasadi already in the process, never a second copy of it
    ext = ctypes.CDLL(_casadi_module._casadi.__file__)
    try:
        return ctypes.cast(getattr(ext, EVAL_SYMBOL), ctypes.c_void_p).value
    except AttributeError as exc:
        raise RuntimeError(f'native hand-off: {EVAL_SYMBOL} not found in libcasadi; '
                           'set native_handoff false') from exc


def buffer_address(function_buffer):
    """Return the C pointer of a casadi.FunctionBuffer (what the trigger passes on)."""
    get = ctypes.pythonapi.PyCapsule_GetPointer
    get.argtypes, get.restype = [ctypes.py_object, ctypes.c_char_p], ctypes.c_void_p
    return get(function_buffer._self(), None)
