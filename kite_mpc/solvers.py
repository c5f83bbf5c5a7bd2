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
The OCP's solve behind one small interface, and the one factory that picks it.

A :class:`SolverBackend` is built once from the NLP and then used per tick as: write the
request into :attr:`~SolverBackend.inputs`, :meth:`~SolverBackend.solve` (C code, the GIL
released), read :attr:`~SolverBackend.outputs` and :meth:`~SolverBackend.outcome`.
:func:`build` chooses by parameter (``mpc.jit``, ``mpc.generated_solver``):

* ``portable``: CasADi's solver plugin on interpreted functions (public API only);
* ``jit``: the same plugin on the NLP compiled to C (public API; needs a C compiler);
* ``generated``: the whole Fatrop solver compiled from CasADi's generated C code, with
  its outcome read from the code's memory (:mod:`kite_mpc.casadi_internals`).

An accelerator that cannot be made ready is recorded as :class:`Degraded` and the next,
more portable backend is built instead.
"""

import json
from typing import NamedTuple

import casadi as ca
import numpy as np

from kite_mpc import casadi_internals, codegen


class Degraded(NamedTuple):
    """An accelerator that was asked for but could not be made ready: the portable path runs."""

    parameter: str     # the parameter that asked for it (set it false to silence this)
    reason: str        # why it could not be made ready


def degraded_reason(exc):
    """Return one line saying why an accelerator failed (for logs and /diagnostics)."""
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return f'{type(exc).__name__}: {text[:400]}'


class Buffered:
    """A CasADi Function called through its zero-copy buffer (no per-call conversion)."""

    def __init__(self, fn):
        self.fn = fn
        self.args = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.res = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        self.buffer, self._trigger = fn.buffer()
        for i, a in enumerate(self.args):
            self.buffer.set_arg(i, memoryview(a))
        for i, r in enumerate(self.res):
            self.buffer.set_res(i, memoryview(r))

    def __call__(self):
        """Evaluate with the current ``args``; results land in ``res`` (GIL released)."""
        self._trigger()

    def stats(self):
        """Return the statistics of the last evaluation (solvers)."""
        return self.buffer.stats()


class SolverBackend:
    """
    An NLP solver (a CasADi nlpsol-like Function) called through its buffer.

    ``inputs`` / ``outputs``: numpy arrays by the nlpsol names (x0, p, lbx, ubx, lbg,
    ubg / x, f, ...), written before and read after :meth:`solve`.  This class is the
    portable backend; the others differ in the Function and in how the outcome is read.
    """

    kind = 'portable'
    code = 'plugin'        # what runs the solve: CasADi's plugin or the generated code

    def __init__(self, function):
        self.function = function
        self._buf = Buffered(function)
        self.inputs = {n: self._buf.args[function.index_in(n)] for n in function.name_in()}
        self.outputs = {n: self._buf.res[function.index_out(n)] for n in function.name_out()}

    @property
    def buffer(self):
        """Return the casadi.FunctionBuffer :meth:`solve` evaluates (for the native hand-off)."""
        return self._buf.buffer

    def solve(self):
        """Run the solver on the inputs (the GIL is released meanwhile)."""
        self._buf()

    def outcome(self):
        """Return (success, return status, iterations) of the last solve."""
        stats = self._buf.stats()
        return (bool(stats.get('success', False)), str(stats.get('return_status', '')),
                int(stats.get('iter_count', -1)))

    def stats(self):
        """Return the last solve's Fatrop timers [s] and 'iterations_count' (Fatrop only)."""
        return dict(self._buf.stats()['fatrop'])


class CompiledBackend(SolverBackend):
    """CasADi's solver plugin calling the NLP's functions compiled to C (``mpc.jit``)."""

    kind = 'jit'


class GeneratedBackend(SolverBackend):
    """The whole Fatrop solver as generated C code (``mpc.generated_solver``)."""

    kind = 'generated'
    code = 'generated'

    def __init__(self, generated):
        self._generated = generated          # casadi_internals.GeneratedSolver
        super().__init__(generated.function)

    def outcome(self):
        """Return (success, return status, iterations), read from the code's memory."""
        return self._generated.status()

    def stats(self):
        """Return the Fatrop timers [s] and 'iterations_count' of the last solve."""
        _, _, iterations = self._generated.status()
        return {**dict(zip(casadi_internals.FATROP_TIMERS, self._generated.timers.tolist())),
                'iterations_count': iterations}


class Built(NamedTuple):
    """What :func:`build` returns."""

    backend: SolverBackend
    rollout: ca.Function       # the exact rollout, compiled when the NLP is
    degraded: list             # [Degraded] accelerators asked for but not made ready


class _Plugin:
    """
    CasADi's solver plugin on the interpreted NLP, built on first use only.

    A cache hit of the generated or the compiled solver never needs it (``nlpsol`` with
    Fatrop's structure detection: ~50-100 ms of CPU per build, beside the ticks on a
    run-time rebuild); its code writers and the portable fallback do.  ``fingerprint``
    identifies it without building it: the serialized NLP (a Function of x and p), the
    plugin's name and its options, the same in every process.
    """

    def __init__(self, name, solver, nlp, options):
        self.name, self._args = name, (name, solver, nlp, options)
        self._function = None

    def __call__(self):
        if self._function is None:
            self._function = ca.nlpsol(*self._args)
        return self._function

    def fingerprint(self):
        name, solver, nlp, options = self._args
        problem = ca.Function(f'{name}_nlp', [nlp['x'], nlp['p']], [nlp['f'], nlp['g']])
        text = json.dumps([solver, options], sort_keys=True, default=repr)
        return b'\0'.join([problem.serialize().encode(), text.encode()])


def _generated_writer(plugin):
    """Return the writer of the whole generated solver, fingerprinted (no plugin built)."""
    def write(path):
        casadi_internals.generated_solver_writer(plugin())(path)
    return codegen.fingerprinted(write, plugin.fingerprint, casadi_internals)


def _dependencies_writer(plugin):
    """Return the writer of the plugin's compiled NLP functions, fingerprinted."""
    def write(path):
        codegen.dependencies_writer(plugin())(path)
    return codegen.fingerprinted(write, plugin.fingerprint)


def build(name, solver, nlp, options, rollout, params, cache):
    """
    Return the backend ``params`` ask for (and the rollout alike), or the next portable one.

    ``solver``: the nlpsol plugin ('fatrop', 'ipopt', 'sqpmethod'); ``nlp``, ``options``:
    as for ``casadi.nlpsol``; ``rollout``: a Function compiled along with the NLP under
    ``jit``; ``cache``: a :class:`kite_mpc.codegen.CodeCache`.  ``generated_solver`` needs
    fatrop and jit.  The interpreted plugin is built only where it is used (a cache miss
    writes code from it; the portable path runs it).
    """
    plugin = _Plugin(name, solver, nlp, options)
    backend, degraded = None, []
    if params.jit and params.generated_solver and solver == 'fatrop':
        try:
            # fingerprinted: a cache hit loads the library without generating its code
            generated = cache.load(
                f'{name}_generated', _generated_writer(plugin),
                lambda lib: casadi_internals.GeneratedSolver(lib, name),
                libs=casadi_internals.fatrop_link_flags())
            backend = GeneratedBackend(generated)
        except Exception as exc:   # noqa: B902 - any failure: the next backend
            degraded.append(Degraded('mpc.generated_solver', degraded_reason(exc)))
    if params.jit:
        try:
            if backend is None:
                backend = CompiledBackend(cache.load(
                    name, _dependencies_writer(plugin),
                    lambda lib: ca.nlpsol(name, solver, str(lib), options)))
            rollout = cache.load(rollout.name(), codegen.function_writer(rollout),
                                 lambda lib: ca.external(rollout.name(), str(lib)))
        except Exception as exc:   # noqa: B902 - any failure: plain CasADi functions
            degraded.append(Degraded('mpc.jit', degraded_reason(exc)))
    return Built(backend or SolverBackend(plugin()), rollout, degraded)
