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
The paper's optimal control problem P(x_tk) (eqs. 8, 12-15) as a parametric CasADi NLP.

Model (eq. 12, extended to curved paths by Frenet kinematics and a chord model of eta),
cost ``G = V``, ``L = local_model.running_cost`` (or quadratic), terminal set S1 and input
set U; direct multiple shooting with RK4, built once, x0 and the per-tick values as
parameters. The solver sees C1 corners of the kinks (``smooth_max0``); the exact rollout
(:meth:`KiteOcp.evaluate`) judges every answer and the u = 0 baseline alike. Optional
accelerators (compiled NLP, the whole solver generated as C) fall back to the portable
path, recorded in ``KiteOcp.degraded``. Full account: docs/design.md.
"""

from dataclasses import dataclass
import ctypes
import hashlib
import math
import os
from pathlib import Path
import shutil
import subprocess
import sys
import tempfile
from typing import NamedTuple

import casadi as ca
import numpy as np

from kite_mpc import local_model as lm

#: order of the kite/law parameters (units: m/s, m, N, kg, rad); the NLP parameter vector
#: continues with the guidance-acceleration offset [m/s^2] and N curvatures [1/m]
PARAMETERS = ('speed', 'lookahead', 'lift', 'mass', 'psi_max')
#: index of a_offset in the NLP parameter vector; the curvatures follow it
OFFSET_INDEX = len(PARAMETERS)

#: [-] lower bound of 1 - kappa d in the Frenet kinematics: the closest point Q is only
#: defined within the path's radius of curvature (d < 1 / kappa on the inside of a turn)
FRENET_FLOOR = 0.2
#: [-] half-width of the C1 corner of that bound (1 - kappa d is exact above 0.3)
FRENET_WIDTH = 0.1
#: [rad] |kappa L0| below which the chord terms use their Taylor series
_SMALL_TURN = 1e-4

SOLVERS = ('fatrop', 'ipopt', 'sqpmethod')
COSTS = ('lyapunov', 'quadratic', 'strict_lyapunov')

_NX, _NU = 2, 1   # state and control dimensions


class Degraded(NamedTuple):
    """An accelerator that was asked for but could not be made ready: the portable path runs."""

    parameter: str     # the parameter that asked for it (set it false to silence this)
    reason: str        # why it could not be made ready


def degraded_reason(exc):
    """Return one line saying why an accelerator failed (for logs and /diagnostics)."""
    text = ' '.join(str(exc).split()) or type(exc).__name__
    return f'{type(exc).__name__}: {text[:400]}'


def default_cache_dir():
    """Return the folder for compiled solvers: $XDG_CACHE_HOME/kite_mpc or ~/.cache/kite_mpc."""
    base = os.environ.get('XDG_CACHE_HOME') or os.path.join(os.path.expanduser('~'), '.cache')
    return Path(base) / 'kite_mpc'


# --------------------------------------------------------------------------------------
# Named expressions (symbolic; CasADi SX/MX or numbers)
# --------------------------------------------------------------------------------------

def smooth_max0(x, width):
    """
    Return a C1 max(x, 0): 0 below -width, x above +width, (x + width)^2 / (4 width) between.

    The one smoothing primitive of the OCP (notes §1.9).  It is >= max(x, 0), equal to it
    outside the band |x| < width, and has a continuous derivative (a Huber-type corner),
    which is what Newton-type solvers need; kinks made them take thousands of iterations.
    """
    return ca.if_else(x >= width, x,
                      ca.if_else(x <= -width, 0.0, (x + width) ** 2 / (4.0 * width)))


def smooth_clip1(z, width):
    """Return a C1 clip(z, -1, 1) = z - max(z - 1, 0) + max(-z - 1, 0) (smooth_max0 corners)."""
    return z - smooth_max0(z - 1.0, width) + smooth_max0(-z - 1.0, width)


def chord_terms(turn):
    """
    Return (A, B) = ((1 - cos t) / t, sin(t) / t) for the turn t = kappa L0 [rad].

    On a circle of curvature kappa through Q (tangent x, left y), the point an arc L0
    ahead is ``L0 (B, A)``.  Exactly (0, 1) for t = 0 (Taylor series for |t| < 1e-4),
    so a straight path gives the paper's geometry.  Numbers or CasADi expressions.
    """
    if isinstance(turn, (float, int)):      # the per-tick path: no numpy on a scalar
        if abs(turn) < _SMALL_TURN:
            return 0.5 * turn, 1.0 - turn * turn / 6.0
        return (1.0 - math.cos(turn)) / turn, math.sin(turn) / turn
    if isinstance(turn, (ca.SX, ca.MX, ca.DM)):
        small = ca.fabs(turn) < _SMALL_TURN
        safe = ca.if_else(small, 1.0, turn)
        return (ca.if_else(small, 0.5 * turn, (1.0 - ca.cos(turn)) / safe),
                ca.if_else(small, 1.0 - turn * turn / 6.0, ca.sin(turn) / safe))
    turn = np.asarray(turn, dtype=float)
    small = np.abs(turn) < _SMALL_TURN
    safe = np.where(small, 1.0, turn)
    A = np.where(small, 0.5 * turn, (1.0 - np.cos(turn)) / safe)
    B = np.where(small, 1.0 - turn * turn / 6.0, np.sin(turn) / safe)
    return (float(A), float(B)) if A.ndim == 0 else (A, B)


def curved_eta(d, eta2, L0, chord):
    """
    Return eta = eta2 + atan((d - L0 A) / (L0 B)), not wrapped (section 2.3 on a circle).

    The angle from L1 (kite -> R, R an arc L0 ahead of Q on a circle with chord terms
    ``chord = (A, B)``, :func:`chord_terms`) to the velocity; ``(0, 1)`` gives notes
    §1.5's ``eta2 + atan(d / L0)``.  Valid for |kappa L0| < pi (B > 0).  *symbolic*.
    """
    A, B = chord
    atan = ca.atan if isinstance(d, (ca.SX, ca.MX)) or isinstance(eta2, (ca.SX, ca.MX)) \
        else np.arctan
    return eta2 + atan((d - L0 * A) / (L0 * B))


def frenet_turn_rate(d, eta2, speed, curvature):
    """
    Return kappa v cos(eta2) / (1 - kappa d) [rad/s]: the turning of the path frame.

    Frenet kinematics of the closest point Q moving along a path of curvature kappa
    (``s' = v cos(eta2) / (1 - kappa d)``, d > 0 left, kappa > 0 turning left):
    ``eta2' = -a / v - kappa s'``.  ``1 - kappa d`` is bounded below by FRENET_FLOOR
    with a C1 corner (:func:`smooth_max0`), the same in the solver and the evaluation;
    kappa = 0 gives exactly 0.  *symbolic*.
    """
    g = 1.0 - curvature * d
    g = FRENET_FLOOR + smooth_max0(g - FRENET_FLOOR, FRENET_WIDTH)
    return curvature * speed * ca.cos(eta2) / g


def curved_sin_cos(d, eta2, L0, chord):
    """
    Return (sin eta, cos eta) of :func:`curved_eta` without its atan, nor a sin of eta.

    ``eta - eta2`` is the angle of ``(x, y) = (L0 B, d - L0 A)`` (chord terms ``chord``),
    so both come from sin(eta2), cos(eta2) and that vector's norm; smooth and periodic in
    eta2 (no wrapping).  *symbolic*.
    """
    A, B = chord
    x, y = L0 * B, d - L0 * A          # (cos, sin) of eta - eta2, times their norm
    n = ca.sqrt(x * x + y * y)
    return ((x * ca.sin(eta2) + y * ca.cos(eta2)) / n,
            (x * ca.cos(eta2) - y * ca.sin(eta2)) / n)


def exact_guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, chord=(0.0, 1.0),
                         saturation='published'):
    """
    Return a_s of the guidance law K_GL exactly as eq. (11), symbolically.

    ``saturation`` (``local_model.SATURATIONS``): S2/S3 give full roll (eq. 7) or the
    S1-boundary value (eq. 11).

    The same law as ``local_model.guidance_accel`` (numpy), written with CasADi's
    ``if_else`` from local_model's symbolic pieces (eta wrapped by atan2, eq. 4 for
    eta_bar, notes §1.1), at the eta of :func:`curved_eta` with chord terms ``chord``
    (the default (0, 1) is the straight path).
    """
    L1 = lm.l1_length(d, L0)
    e = curved_eta(d, eta2, L0, chord)
    eta = ca.atan2(ca.sin(e), ca.cos(e))
    s_bar = lm.sin_eta_bar(L1, speed, lift, mass, psi_max)
    k = 2.0 * speed * speed / L1
    outside = lm.accel_bound(lift, mass, psi_max) if saturation == 'published' else k * s_bar
    return ca.if_else(ca.fabs(eta) <= ca.asin(s_bar), k * ca.sin(eta), ca.sign(eta) * outside)


def model_guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, chord=(0.0, 1.0),
                         saturation='published'):
    """
    Return the model's a_s(x; kappa) at one state (floats): eq. (11) at the curved eta.

    ``local_model.guidance_accel`` (eqs. 2, 4, 11; notes §1.1) written with ``math`` for
    one state (it runs every tick: local_model's array code costs ~25 us), eta from
    :func:`curved_eta` wrapped to (-pi, pi] like ``local_model.wrap_angle``.
    """
    A, B = chord
    d, eta2, speed, L0, lift = float(d), float(eta2), float(speed), float(L0), float(lift)
    L1 = math.sqrt(d * d + L0 * L0)
    # numpy's elementary functions on floats (~1 us each): bit for bit local_model's
    eta = (eta2 + float(np.arctan((d - L0 * A) / (L0 * B))) + math.pi) % (2.0 * math.pi) \
        - math.pi
    if eta == -math.pi:
        eta = math.pi
    s_bar = min(1.0, lift * L1 * float(np.sin(psi_max)) / (2.0 * mass * speed * speed))
    k = 2.0 * speed * speed / L1
    if abs(eta) <= float(np.arcsin(s_bar)):
        return k * float(np.sin(eta))
    if saturation == 'published':      # eq. (7): full roll, lm.accel_bound
        return math.copysign(lift * float(np.sin(psi_max)) / mass, eta)
    return math.copysign(k * s_bar, eta)


def smooth_guidance_accel(d, eta2, speed, L0, lift, mass, psi_max, width, chord=(0.0, 1.0),
                          saturation='published'):
    """
    Return the model of a_s (eq. 11) the solver uses (notes §1.9), symbolically.

    Eq. (11) equals ``abar clip(k sin(clip(eta, -pi/2, pi/2)) / abar, -1, 1)`` with
    ``k = 2 v^2 / L1`` for eta in (-pi, pi].  The inner clip is already C1 (sin is flat at
    pi/2; sin(eta) is :func:`curved_sin_cos`'s, without a sin of its own);
    the outer one, the roll saturation at ``abar``, becomes :func:`smooth_clip1`
    with width ``width`` [-], so the model is exactly eq. (11) except where the
    unsaturated ``|k sin(...)| / abar`` is within ``width`` of 1 (error <= width / 4).
    eta is :func:`curved_eta` with chord terms ``chord`` (default: straight path); it is
    *not* wrapped: the solver is handed ``x0`` with
    eta(0) in (-pi, pi] and the model keeps the branch of eq. (11) it starts on; only a
    plan that turns through eta = +-pi (flying straight away from the path) sees the
    other branch late, which the exact acceptance rollout catches.

    With ``saturation`` 'published' (eq. 7) the law jumps from ``k`` to ``abar`` at
    |eta| = pi/2 where eta_bar = pi/2 (``k < abar``): the model ramps ``z`` from ``k / abar``
    to ``1 + width`` over ``width`` rad beyond pi/2 (C1 smoothstep, :func:`published_ramp`),
    beyond the corner of the outer clip, which makes it exactly full roll there; where
    ``k >= abar (1 + width)`` it stays beyond the corner throughout, as before.
    """
    L1 = lm.l1_length(d, L0)
    eta = curved_eta(d, eta2, L0, chord)
    half_pi = 0.5 * np.pi
    abar = lm.accel_bound(lift, mass, psi_max)
    sin_eta, _ = curved_sin_cos(d, eta2, L0, chord)
    k_ratio = 2.0 * speed * speed / L1 / abar
    if saturation == 'published':
        # towards 1 + width: past the corner of smooth_clip1, so exactly full roll there
        ramp = published_ramp(ca.fabs(eta) - half_pi, width)
        outside = k_ratio + (1.0 + width - k_ratio) * ramp
    else:
        outside = k_ratio
    z = ca.if_else(ca.fabs(eta) <= half_pi, k_ratio * sin_eta, ca.sign(eta) * outside)
    return abar * smooth_clip1(z, width)


def published_ramp(t, width):
    """Return the C1 smoothstep 3 x^2 - 2 x^3 of x = clip(t / width, 0, 1). *symbolic*."""
    x = ca.fmin(1.0, ca.fmax(0.0, t / width))
    return x * x * (3.0 - 2.0 * x)


def smooth_running_cost(d, eta2, speed, L0, width):
    """
    Return L(x) = (2 v^3 / L1) sin^2(eta2) smooth_max0(cos(eta)) for the solver (eq. 14).

    ``local_model.running_cost`` with its ``max(cos eta, 0)`` made C1: still >= 0 on S,
    and equal to ``-dV/dt`` wherever ``cos(eta) >= width``, i.e. on all of S1 when
    ``cos(eta_bar) >= width`` and on S1 but a band of ``acos(width)`` ... pi/2 otherwise
    (notes §1.3, §1.7).
    """
    L1 = lm.l1_length(d, L0)
    c = (L0 * ca.cos(eta2) - d * ca.sin(eta2)) / L1   # cos(eta), eta = eta2 + atan(d/L0)
    return 2.0 * speed ** 3 / L1 * ca.sin(eta2) ** 2 * smooth_max0(c, width)


def smooth_strict_running_cost(d, eta2, speed, L0, eps, width):
    """
    Return L_eps = (v^3 / L0) smooth_max0(strict_decay) for the solver (notes §5, §1.9).

    ``local_model.strict_running_cost`` with its ``max(., 0)`` made C1: >= 0 on S, equal
    to -dV_eps/dt along K_GL wherever ``strict_decay >= width``.  *symbolic*.
    """
    return speed ** 3 / L0 * smooth_max0(lm.strict_decay(d, eta2, L0, eps), width)


def terminal_set_residuals(d, eta2, speed, L0, lift, mass, psi_max, chord=(0.0, 1.0)):
    """
    Return (cos(eta), k sin(eta) / abar): x in S1 iff the first >= 0 and |second| <= 1.

    S1 = {|eta| <= eta_bar} (eq. 4) with ``sin(eta_bar) = min(1, abar / k)``
    (notes §1.1, ``k = 2 v^2 / L1``): for eta_bar < pi/2 it is ``cos eta >= 0`` and
    ``|sin eta| <= abar / k``, for eta_bar = pi/2 (``k <= abar``) the second always
    holds.  eta is :func:`curved_eta` (chord terms ``chord``, default straight).  Both
    residuals are smooth and periodic in eta2: no wrapping of eta needed.
    """
    L1 = lm.l1_length(d, L0)
    s, c = curved_sin_cos(d, eta2, L0, chord)
    return c, 2.0 * speed * speed / L1 * s / lm.accel_bound(lift, mass, psi_max)


def quadratic_running_cost(d, eta2, u, L0, abar, params):
    """Return the quadratic tracking cost q_d (d/L0)^2 + q_eta (2 sin(eta2/2))^2 + r (u/abar)^2."""
    return (params.weight_distance * (d / L0) ** 2
            + params.weight_heading * (2.0 * ca.sin(0.5 * eta2)) ** 2
            + params.weight_control * (u / abar) ** 2)


def quadratic_terminal_cost(d, eta2, L0, params):
    """Return the quadratic terminal cost p_d (d/L0)^2 + p_eta (2 sin(eta2/2))^2."""
    return (params.terminal_weight_distance * (d / L0) ** 2
            + params.terminal_weight_heading * (2.0 * ca.sin(0.5 * eta2)) ** 2)


def _rk4(f, x, u, h, substeps):
    """Integrate x' = f(x, u)[0] and q' = f(x, u)[1] over h with RK4 (substeps steps)."""
    dt = h / substeps
    q = 0.0
    for _ in range(substeps):
        k1, l1 = f(x, u)
        k2, l2 = f(x + 0.5 * dt * k1, u)
        k3, l3 = f(x + 0.5 * dt * k2, u)
        k4, l4 = f(x + dt * k3, u)
        x = x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        q = q + dt / 6.0 * (l1 + 2.0 * l2 + 2.0 * l3 + l4)
    return x, q


def _function_writer(fn):
    """Return write(path): generate the C code of ``fn`` into ``path`` (absolute, no chdir)."""
    def write(path):
        gen = ca.CodeGenerator(path.name)
        gen.add(fn)
        gen.generate(str(path.parent) + os.sep)
    return write


def _dependencies_writer(solver):
    """
    Return write(path): ``solver.generate_dependencies`` into ``path`` without a chdir.

    CasADi writes the dependencies of an nlpsol only into the working directory, which
    is process-wide: a node changing it would move every other thread's relative paths.
    The serialized solver is handed to a short-lived Python process that runs there
    instead (byte-identical code, so the cache keys are unchanged; ~0.3 s per start).
    """
    def write(path):
        code = ('import sys, casadi; casadi.Function.deserialize(sys.stdin.read())'
                f'.generate_dependencies({path.name!r})')
        try:
            subprocess.run([sys.executable, '-c', code], input=solver.serialize(), text=True,
                           cwd=str(path.parent), check=True, capture_output=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, 'stderr', '') or str(exc)
            raise RuntimeError(f'jit: generating the solver code failed '
                               f'({detail.strip()[-500:]})') from exc
    return write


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


def _generated_solver_writer(solver):
    """
    Return write(path): CasADi's C code of the whole Fatrop solver, plus ``<name>_status``.

    The generated code calls Fatrop's C interface itself (no CasADi plugin at run time)
    and keeps the solver's state in one static memory; the appended accessor reads the
    outcome from there.  The code layout it relies on is checked: a CasADi whose code
    differs fails here, with the parameter that avoids this path.
    """
    name = solver.name()

    def write(path):
        _function_writer(solver)(path)
        code = path.read_text()
        needed = (f'CASADI_SYMBOL_EXPORT int {name}(const casadi_real** arg, casadi_real** res, '
                  'casadi_int* iw, casadi_real* w, int mem){\n  return casadi_f0(',
                  'static struct casadi_fatrop_data casadi_f0_mem[CASADI_MAX_NUM_THREADS];')
        if not all(n in code for n in needed):
            raise RuntimeError(f'the generated code of {name} is not laid out as expected '
                               f'(CasADi {ca.__version__}); set generated_solver false')
        path.write_text(code + _STATUS_SOURCE.format(name=name))
    return write


class _GeneratedSolver:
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


def compile_cached(name, write_source, cache_dir, compiler, flags, suffix='.c', libs=(),
                   hint='install a C compiler or set jit false'):
    """
    Return (path, compiled_now) of a shared library built from generated or shipped source.

    ``write_source(path)`` writes the source into a temporary ``name + suffix``; the
    library is ``cache_dir/name_<key>.so`` with the key a hash of the source, the CasADi
    version, the compiler, the flags (a space-separated string) and ``libs`` (after the
    source: libraries such as ``('-lstdc++',)``, include and library folders), compiled
    only when that file does not exist yet and installed atomically, so that concurrent
    starts see all of it or nothing.  A failed compilation raises RuntimeError with the
    compiler's message and ``hint``.
    """
    flags = str(flags).split()
    with tempfile.TemporaryDirectory(prefix='kite_mpc_jit_') as tmp:
        src = Path(tmp) / f'{name}{suffix}'
        write_source(src)   # never through the process cwd: nodes are multi-threaded
        key = hashlib.sha256(b'\0'.join(
            [src.read_bytes(), ca.__version__.encode(), compiler.encode()]
            + [f.encode() for f in [*flags, *libs]])).hexdigest()[:24]
        lib = Path(cache_dir) / f'{name}_{key}.so'
        if lib.exists():
            return lib, False
        lib.parent.mkdir(parents=True, exist_ok=True)
        out = Path(tmp) / lib.name
        cmd = [compiler, *flags, '-fPIC', '-shared', str(src), '-o', str(out), *libs]
        try:
            subprocess.run(cmd, check=True, capture_output=True, text=True)
        except (OSError, subprocess.CalledProcessError) as exc:
            detail = getattr(exc, 'stderr', '') or str(exc)
            raise RuntimeError(f"'{' '.join(cmd)}' failed ({detail.strip()[-500:]}); "
                               + hint) from exc
        part = lib.with_name(f'{lib.name}.{os.getpid()}.part')
        shutil.copyfile(out, part)
        os.replace(part, lib)        # atomic: a concurrent start sees all or nothing
        return lib, True


# --------------------------------------------------------------------------------------
# Data passed to and from a solver
# --------------------------------------------------------------------------------------

@dataclass(frozen=True)
class OcpRequest:
    """One solve: the measured state, the parameters and the initial guess."""

    x0: np.ndarray              # [m, rad] (2,) measured (d, eta2), eta2 wrapped
    parameters: np.ndarray      # [-] (6 + N,) see KiteOcp.parameters
    guess_states: np.ndarray    # [m, rad] (N+1, 2) initial guess of the shooting nodes
    guess_controls: np.ndarray  # [m/s^2] (N,) initial guess of u


@dataclass(frozen=True)
class OcpSolution:
    """What a solver returned (not yet checked: the controller does that)."""

    controls: np.ndarray   # [m/s^2] (N,) u on each interval
    states: np.ndarray     # [m, rad] (N+1, 2) shooting nodes (solver's smooth model)
    success: bool          # [-] the solver reported success
    status: str            # [-] the solver's return status
    iterations: int        # [-] iterations taken
    objective: float       # [-] the solver's own objective (smooth model), unscaled


@dataclass(frozen=True)
class Evaluation:
    """Exact rollout of a control sequence (eq. 11 for a_s, total accel clipped to U)."""

    states: np.ndarray      # [m, rad] (N+1, 2) predicted (d, eta2)
    objective: float        # [-] sum of RK4 integrals of L plus G(x(T)) (eq. 8)
    eta_final: float        # [rad] eta at T (model's, curved_eta), wrapped to (-pi, pi]
    eta_bar_final: float    # [rad] eta_bar at T (eq. 4)
    accel_ratio: np.ndarray  # [-] (N,) (a(x_k) + u_k) / abar before clipping
    accel: float            # [m/s^2] total accel applied on the first interval (clipped)

    def terminal_in_s1(self, tolerance):
        """Return True if |eta(T)| <= eta_bar(T) + tolerance [rad] (x(T) in S1, eq. 13)."""
        return bool(abs(self.eta_final) <= self.eta_bar_final + tolerance)


# --------------------------------------------------------------------------------------
# The OCP
# --------------------------------------------------------------------------------------

class _Buffered:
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


class KiteOcp:
    """
    The OCP built once as a parametric NLP, its solver and the exact evaluation rollout.

    ``params`` is a ``kite_mpc.mpc.MpcParams`` (horizon, intervals, rk4_substeps, solver,
    cost, max_iterations, tolerance, barrier_init, smoothing, terminal_margin, jit,
    jit_compiler, jit_flags, cache_dir, solver_wall_time, generated_solver, quadratic
    weights).

    Not re-entrant: :meth:`solve` and :meth:`evaluate` each reuse one set of buffers, so
    call each from one thread at a time (``MpcController`` solves in its worker thread and
    evaluates in the caller's).
    """

    def __init__(self, params):
        if params.solver not in SOLVERS:
            raise ValueError(f'solver must be one of {SOLVERS}, got {params.solver!r}')
        if params.cost not in COSTS:
            raise ValueError(f'cost must be one of {COSTS}, got {params.cost!r}')
        if params.intervals < 1 or params.rk4_substeps < 1 or not params.horizon > 0.0:
            raise ValueError('need horizon > 0, intervals >= 1, rk4_substeps >= 1')
        if not 0.0 < params.smoothing < 1.0:
            raise ValueError('smoothing must be in (0, 1)')
        self.params = params
        #: the guidance law's S2/S3 roll the model uses (local_model.SATURATIONS)
        self.saturation = getattr(params, 'guidance_saturation', 'published')
        if self.saturation not in lm.SATURATIONS:
            raise ValueError(f'guidance_saturation must be one of {lm.SATURATIONS}')
        self.intervals = int(params.intervals)
        self.step = float(params.horizon) / self.intervals        # [s] h
        self.cache_dir = Path(params.cache_dir) if params.cache_dir else default_cache_dir()
        self.compiled = []      # libraries this instance had to compile (cache misses)
        self.libraries = []     # compiled libraries in use (jit only)
        self._build_functions()
        self._build_nlp()
        self._build_solver()

    # -- symbolic pieces ---------------------------------------------------------------

    def _running_cost(self, x, u, p, smooth=False):
        """Physical running cost L(x, u): eq. (14) (exact, or C1 for the solver) or quadratic."""
        v, L0, F, m, psi = (p[i] for i in range(5))
        if self.params.cost == 'lyapunov':
            if smooth:
                return smooth_running_cost(x[0], x[1], v, L0, self.params.smoothing)
            return lm.running_cost(x[0], x[1], v, L0)
        if self.params.cost == 'strict_lyapunov':
            eps = self.params.cost_epsilon
            # + (v^3 / L0) w (u / abar)^2: zero under K_GL (u = 0), so (9) is unchanged
            effort = v ** 3 / L0 * self.params.cost_control_weight \
                * (u / lm.accel_bound(F, m, psi)) ** 2
            if smooth:
                return smooth_strict_running_cost(x[0], x[1], v, L0, eps,
                                                  self.params.smoothing) + effort
            return lm.strict_running_cost(x[0], x[1], v, L0, eps) + effort
        return quadratic_running_cost(x[0], x[1], u, L0, lm.accel_bound(F, m, psi), self.params)

    def _terminal_cost(self, x, p):
        """Terminal cost G(x): V (eq. 14) or the quadratic one."""
        if self.params.cost == 'lyapunov':
            return lm.lyapunov(x[0], x[1], p[0], p[1])
        if self.params.cost == 'strict_lyapunov':
            return lm.strict_lyapunov(x[0], x[1], p[0], p[1], self.params.cost_epsilon)
        return quadratic_terminal_cost(x[0], x[1], p[1], self.params)

    def _build_functions(self):
        """Exact evaluation rollout, the stage-cost functions and the model (physical units)."""
        N, M, h = self.intervals, int(self.params.rk4_substeps), self.step
        p = ca.SX.sym('p', len(PARAMETERS))
        v, L0, F, m, psi = (p[i] for i in range(5))
        x = ca.SX.sym('x', _NX)
        u = ca.SX.sym('u')
        off, kap = ca.SX.sym('a_offset'), ca.SX.sym('kappa')
        abar = lm.accel_bound(F, m, psi)
        sat = self.saturation
        #: the running cost the evaluation integrates (exact, eq. 14)
        self.stage_cost = ca.Function('kite_stage_cost', [x, u, p],
                                      [self._running_cost(x, u, p)], ['x', 'u', 'p'], ['L'])
        #: the running cost the solver integrates (C1 corner, notes §1.9)
        self.solver_stage_cost = ca.Function(
            'kite_solver_stage_cost', [x, u, p], [self._running_cost(x, u, p, smooth=True)],
            ['x', 'u', 'p'], ['L'])
        #: the solver's model of a_s and the exact one on a straight path, for tests and plots
        self.model_accel = ca.Function(
            'kite_model_accel', [x, p],
            [smooth_guidance_accel(x[0], x[1], v, L0, F, m, psi, self.params.smoothing,
                                   saturation=sat),
             exact_guidance_accel(x[0], x[1], v, L0, F, m, psi, saturation=sat)], ['x', 'p'],
            ['smooth', 'exact'])

        # the model with curvature kappa and offset: a(x) = a_s(x; kappa) + a_offset
        chord = chord_terms(kap * L0)
        a_model = exact_guidance_accel(x[0], x[1], v, L0, F, m, psi, chord, sat) + off
        a_smooth = smooth_guidance_accel(x[0], x[1], v, L0, F, m, psi, self.params.smoothing,
                                         chord, sat) + off
        turn = frenet_turn_rate(x[0], x[1], v, kap)
        w = ca.fmin(abar, ca.fmax(-abar, a_model + u))          # a + u clipped to U
        xdot = ca.vertcat(v * ca.sin(x[1]), -w / v - turn)       # eq. (12) on a curve
        #: f(x, u) of the evaluation (exact saturations) and of the solver (C1, U unclipped),
        #: and the model's a(x) in both, for tests and plots
        self.model = ca.Function(
            'kite_model', [x, u, p, off, kap],
            [xdot, ca.vertcat(v * ca.sin(x[1]), -(a_smooth + u) / v - turn), a_model, a_smooth],
            ['x', 'u', 'p', 'a_offset', 'kappa'], ['f', 'f_solver', 'a', 'a_solver'])
        f_exact = ca.Function('f_exact', [x, u, p, off, kap], [xdot, self._running_cost(x, u, p)])
        a_fn = ca.Function('a_exact', [x, p, off, kap], [a_model])

        x0 = ca.SX.sym('x0', _NX)
        U = ca.SX.sym('U', N)
        P = ca.SX.sym('P', OFFSET_INDEX + 1 + N)
        pk, a_off = P[:OFFSET_INDEX], P[OFFSET_INDEX]
        v, L0, F, m, psi = (P[i] for i in range(5))
        abar = lm.accel_bound(F, m, psi)
        xs, ratios, J = [x0], [], 0.0
        xk = x0
        for k in range(N):
            kk = P[OFFSET_INDEX + 1 + k]
            ratios.append((a_fn(xk, pk, a_off, kk) + U[k]) / abar)
            xk, q = _rk4(lambda xx, uu: f_exact(xx, uu, pk, a_off, kk), xk, U[k], h, M)
            J = J + q
            xs.append(xk)
        J = J + self._terminal_cost(xk, pk)                     # eq. (8)
        e_T = curved_eta(xk[0], xk[1], L0, chord_terms(P[OFFSET_INDEX + N] * L0))
        eta_T = ca.atan2(ca.sin(e_T), ca.cos(e_T))
        eb_T = ca.asin(lm.sin_eta_bar(lm.l1_length(xk[0], L0), v, F, m, psi))
        ratio = ca.vertcat(*ratios)
        accel0 = abar * ca.fmin(1.0, ca.fmax(-1.0, ratio[0]))
        # one flat output: [x (2 (N+1)), J, eta_T, eta_bar_T, ratio (N), accel0]
        self._rollout_fn = ca.Function(
            'kite_rollout', [x0, U, P],
            [ca.vertcat(ca.vec(ca.horzcat(*xs)), J, eta_T, eb_T, ratio, accel0)],
            ['x0', 'u', 'p'], ['out'])

    def _build_nlp(self):
        """
        Multiple-shooting NLP in scaled variables, stage-ordered for Fatrop.

        Scaled state ``(d / L0, eta2)``, control ``u / abar``, Lyapunov cost ``/ v^2``.
        The named expressions are called in these units (``v = L0 = 1``, a lift that
        makes ``abar = L0 abar / v^2``, curvature ``kappa L0``), which is exact since they
        are homogeneous, and every parameter-only factor (the chord terms included) is
        formed once per interval instead of once per RK4 stage.
        """
        prm = self.params
        N, M, h = self.intervals, int(prm.rk4_substeps), self.step
        sym = ca.MX if prm.jit else ca.SX
        p = sym.sym('p', OFFSET_INDEX + 1 + N)
        v, L0, F, m, psi = (p[i] for i in range(5))
        abar = lm.accel_bound(F, m, psi)
        base = [v / L0, abar / v, L0 * abar / (v * v), p[OFFSET_INDEX] / abar]
        chords = [chord_terms(p[OFFSET_INDEX + 1 + k] * L0) for k in range(N)]
        consts = [ca.vertcat(*base, p[OFFSET_INDEX + 1 + k] * L0, *chords[k])
                  for k in range(N)]                         # per interval, not per stage
        c = ca.SX.sym('c', 7)
        rate_d, rate_eta2, q, off_s, turn, A, B = (c[i] for i in range(7))
        xs = ca.SX.sym('xs', _NX)      # (d / L0, eta2)
        us = ca.SX.sym('us')           # u / abar
        w_s = prm.smoothing
        half_pi = 0.5 * np.pi          # sin(psi_max) = 1 with lift = q, mass = 1: abar = q
        a_over_abar = smooth_guidance_accel(xs[0], xs[1], 1.0, 1.0, q, 1.0, half_pi, w_s,
                                            (A, B), self.saturation) / q + off_s
        rhs = ca.vertcat(rate_d * ca.sin(xs[1]),                                    # eq. (12)
                         -rate_eta2 * (a_over_abar + us)
                         - rate_d * frenet_turn_rate(xs[0], xs[1], 1.0, turn))
        if prm.cost == 'lyapunov':
            stage = rate_d * smooth_running_cost(xs[0], xs[1], 1.0, 1.0, w_s)       # L / v^2
        elif prm.cost == 'strict_lyapunov':                                        # L_eps / v^2
            stage = rate_d * (smooth_strict_running_cost(xs[0], xs[1], 1.0, 1.0,
                                                         prm.cost_epsilon, w_s)
                              + prm.cost_control_weight * us * us)
        else:
            stage = quadratic_running_cost(xs[0], xs[1], us, 1.0, 1.0, prm)
        f_solver = ca.Function('f_solver', [xs, us, c], [rhs, stage])
        x_end, dJ = _rk4(lambda xx, uu: f_solver(xx, uu, c), xs, us, h, M)
        # One shooting interval: RK4 end state, cost integral, U residual (eq. 15) / abar.
        # SX (interpreted) inlines it into one flat expression graph, the fastest to
        # interpret; MX (jit) keeps N calls of one function, so the generated C code holds
        # its derivatives once: ~5x faster to compile and ~1.5x faster to run.
        interval = ca.Function('kite_interval', [xs, us, c], [x_end, dJ, a_over_abar + us],
                               {'is_diff_in': [True, True, False]})   # c: parameters only

        w, g, lbg, ubg, eq = [], [], [], [], []
        X = sym.sym('X0', _NX)
        w.append(X)
        J = 0.0
        for k in range(N):
            Uk = sym.sym(f'U{k}')
            w.append(Uk)
            X_end, dJ, bound = interval(X, Uk, consts[k])
            J = J + dJ
            Xn = sym.sym(f'X{k + 1}', _NX)
            w.append(Xn)
            g += [Xn - X_end]                        # gap closing, +1 on x_{k+1} (Fatrop)
            lbg += [0.0, 0.0]
            ubg += [0.0, 0.0]
            eq += [True, True]
            g += [bound]                             # U at the start of each interval
            lbg += [-1.0]
            ubg += [1.0]
            eq += [False]
            X = Xn
        if prm.cost == 'lyapunov':
            J = J + lm.lyapunov(X[0], X[1], 1.0, 1.0)                    # V / v^2
        elif prm.cost == 'strict_lyapunov':
            J = J + lm.strict_lyapunov(X[0], X[1], 1.0, 1.0, prm.cost_epsilon)   # V_eps / v^2
        else:
            J = J + quadratic_terminal_cost(X[0], X[1], 1.0, prm)
        # x(T) in S1 (eq. 13): cos(eta) >= 0 and |k sin(eta) / abar| <= 1
        c_T, s_T = terminal_set_residuals(X[0], X[1], 1.0, 1.0, consts[-1][2], 1.0, half_pi,
                                          chords[-1])
        margin = prm.terminal_margin
        g += [c_T, s_T]
        lbg += [margin, -1.0 + margin]
        ubg += [np.inf, 1.0 - margin]
        eq += [False, False]
        self._nlp = {'x': ca.vertcat(*w), 'f': J, 'g': ca.vertcat(*g), 'p': p}
        self._equality = eq
        self._lbg = np.array(lbg, dtype=float)
        self._ubg = np.array(ubg, dtype=float)
        nw = self._nlp['x'].numel()
        self._lbx = np.full(nw, -np.inf)
        self._ubx = np.full(nw, np.inf)
        iu = np.arange(N) * (_NX + _NU) + _NX          # indices of the controls in w
        self._lbx[iu] = -2.0                           # |a_s| <= abar: |u| <= 2 abar
        self._ubx[iu] = 2.0

    def _solver_options(self):
        prm = self.params
        common = {'print_time': False, 'error_on_fail': False}
        if prm.solver == 'ipopt':
            return {**common, 'ipopt': {
                'print_level': 0, 'sb': 'yes', 'max_iter': int(prm.max_iterations),
                'tol': prm.tolerance, 'max_wall_time': prm.solver_wall_time,
                'mu_init': prm.barrier_init}}
        if prm.solver == 'fatrop':
            return {**common, 'structure_detection': 'auto', 'equality': self._equality,
                    'fatrop': {'print_level': 0, 'max_iter': int(prm.max_iterations),
                               'tolerance': prm.tolerance, 'mu_init': prm.barrier_init}}
        return {**common, 'qpsol': 'qrqp', 'max_iter': int(prm.max_iterations),
                'print_header': False, 'print_iteration': False, 'print_status': False,
                'tol_pr': prm.tolerance, 'tol_du': prm.tolerance,
                'convexify_strategy': 'eigen-clip',
                'qpsol_options': {'print_iter': False, 'print_header': False,
                                  'print_info': False, 'error_on_fail': False}}

    @property
    def solver_code(self):
        """Return 'generated' (the whole solver compiled from CasADi's C code) or 'plugin'."""
        return 'generated' if self._generated is not None else 'plugin'

    @property
    def jit_in_use(self):
        """Return True if the NLP functions run compiled (jit asked for and made ready)."""
        return self.params.jit and not any(d.parameter == 'mpc.jit' for d in self.degraded)

    def _build_solver(self):
        """
        Build the solver: generated code, CasADi's plugin on compiled or on plain functions.

        Each accelerator (``generated_solver``, ``jit``) that cannot be made ready (no
        compiler, a CasADi whose generated code it does not know, an unloadable library)
        is recorded in ``degraded`` and the next, more portable path is built instead.
        """
        prm = self.params
        opts = self._solver_options()
        solver = plain = ca.nlpsol('kite_ocp', prm.solver, self._nlp, opts)
        rollout = self._rollout_fn
        self._generated = None
        self.degraded = []
        if prm.jit and prm.generated_solver and prm.solver == 'fatrop':
            # the whole solver as C: Fatrop's C interface called by generated code
            where = Path(ca.__file__).resolve().parent      # Fatrop's headers and library
            try:
                self._generated = self._load(
                    'kite_ocp_generated', _generated_solver_writer(plain),
                    lambda lib: _GeneratedSolver(lib, 'kite_ocp'),
                    libs=('-DCASADI_MAX_NUM_THREADS=2', f'-I{where / "include"}',
                          f'-L{where}', '-lfatrop', f'-Wl,-rpath,{where}'))
                solver = self._generated.function
            except Exception as exc:   # noqa: B902 - any failure: the next path
                self.degraded.append(Degraded('mpc.generated_solver', degraded_reason(exc)))
        if prm.jit:
            try:
                if self._generated is None:   # CasADi's plugin calling the compiled NLP
                    solver = self._load('kite_ocp', _dependencies_writer(plain),
                                        lambda lib: ca.nlpsol('kite_ocp', prm.solver, str(lib),
                                                              opts))
                rollout = self._load('kite_rollout', _function_writer(rollout),
                                     lambda lib: ca.external('kite_rollout', str(lib)))
            except Exception as exc:   # noqa: B902 - any failure: plain CasADi functions
                self.degraded.append(Degraded('mpc.jit', degraded_reason(exc)))
                if self._generated is None:
                    solver = plain
                rollout = self._rollout_fn
        self.solver = solver
        self.rollout = rollout
        self._solve_buf = _Buffered(solver)
        self._rollout_buf = _Buffered(rollout)
        idx = {name: solver.index_in(name) for name in ('x0', 'p', 'lbx', 'ubx', 'lbg', 'ubg')}
        a = self._solve_buf.args
        self._in_w0, self._in_p = a[idx['x0']], a[idx['p']]
        self._in_lbx, self._in_ubx = a[idx['lbx']], a[idx['ubx']]
        a[idx['lbg']][:] = self._lbg
        a[idx['ubg']][:] = self._ubg
        self._out_w = self._solve_buf.res[solver.index_out('x')]
        self._out_f = self._solve_buf.res[solver.index_out('f')]
        # only the bounds of x_0 change from solve to solve (load)
        self._in_lbx[:] = self._lbx
        self._in_ubx[:] = self._ubx
        self._w0_views = self._stage_views(self._in_w0)
        self._w_views = self._stage_views(self._out_w)

    def _stage_views(self, w):
        """Return views (x_0..x_{N-1} (N, 2), u (N,), x_N (2,)) of a stage-ordered w."""
        n = self.intervals * (_NX + _NU)
        body = w[:n].reshape(self.intervals, _NX + _NU)    # rows (x_k, u_k)
        return body[:, :_NX], body[:, _NX], w[n:]

    def _load(self, name, write_source, load, libs=()):
        """Load the cached library of ``name``; a cached file that fails to load is rebuilt."""
        lib = self._compiled(name, write_source, libs)
        try:
            return load(lib)
        except RuntimeError:
            if lib in self.compiled:
                raise
            lib.unlink(missing_ok=True)      # stale or foreign file under the same key
            self.libraries.remove(lib)
            return load(self._compiled(name, write_source, libs))

    def _compiled(self, name, write_source, libs=()):
        """Return a shared library of generated C code, compiling only on a cache miss."""
        lib, fresh = compile_cached(name, write_source, self.cache_dir, self.params.jit_compiler,
                                    self.params.jit_flags, libs=libs)
        if fresh:
            self.compiled.append(lib)
        self.libraries.append(lib)
        return lib

    # -- numeric interface -------------------------------------------------------------

    def parameters(self, speed, lookahead, lift, mass, psi_max, curvature=0.0,
                   accel_offset=0.0):
        """
        Return the NLP parameter vector: PARAMETERS, then a_offset, then N curvatures.

        ``curvature`` [1/m] is one value (held over the horizon) or N (one per shooting
        interval); ``accel_offset`` [m/s^2] is the model's a_offset (see the module doc).
        """
        kappa = np.asarray(curvature, dtype=float)
        if kappa.ndim == 0:
            kappa = np.full(self.intervals, float(kappa))
        elif kappa.shape != (self.intervals,):
            raise ValueError(f'curvature must be one value or {self.intervals}, '
                             f'got shape {kappa.shape}')
        return np.concatenate([[speed, lookahead, lift, mass, psi_max, accel_offset], kappa])

    def evaluate(self, x0, controls, parameters):
        """Roll out ``controls`` [m/s^2] from ``x0`` with the exact model and cost."""
        N = self.intervals
        buf = self._rollout_buf
        buf.args[0][:] = x0
        buf.args[1][:] = controls
        buf.args[2][:] = parameters
        buf()
        r = buf.res[0]
        n = 2 * (N + 1)
        return Evaluation(states=r[:n].reshape(N + 1, _NX).copy(), objective=float(r[n]),
                          eta_final=float(r[n + 1]), eta_bar_final=float(r[n + 2]),
                          accel_ratio=r[n + 3:n + 3 + N].copy(), accel=float(r[n + 3 + N]))

    def solve(self, request):
        """Solve the NLP from the request's guess; return the raw solution (unchecked)."""
        self.load(request)
        self.run()
        return self.unload()

    def load(self, request):
        """
        Write the request into the solver's input buffers (first third of :meth:`solve`).

        ``load``, ``run``, ``unload`` split :meth:`solve` so that a worker thread can
        do only ``run`` (C code, GIL released) while the caller does the Python work;
        ``unload`` must come before the next ``load``.
        """
        N = self.intervals
        par = np.asarray(request.parameters, dtype=float)
        v, L0, lift, mass, psi_max = (float(x) for x in par[:OFFSET_INDEX])
        abar = lift * math.sin(psi_max) / mass                 # lm.accel_bound (eq. 15)
        A0, B0 = chord_terms(float(par[OFFSET_INDEX + 1]) * L0)
        xs = np.array(request.guess_states, dtype=float).reshape(N + 1, _NX)
        xs[:, 0] /= L0
        d0, e0 = float(request.x0[0]) / L0, float(request.x0[1])
        # The solver's a_s model needs eta(0) in (-pi, pi] (see smooth_guidance_accel);
        # V, L and f are 2 pi-periodic in eta2, so shifting eta2 changes nothing else.
        eta0 = e0 + math.atan((d0 - A0) / B0)
        shift = math.remainder(eta0, 2.0 * math.pi) - eta0
        xs[:, 1] += shift
        xs[0] = (d0, e0 + shift)
        w_x, w_u, w_xN = self._w0_views
        w_x[:] = xs[:N]
        w_xN[:] = xs[N]
        np.divide(request.guess_controls, abar, out=w_u)
        self._in_p[:] = par
        self._in_lbx[:_NX] = self._in_ubx[:_NX] = xs[0]
        self._loaded = (v, L0, abar, shift)

    def run(self):
        """Run the solver on the loaded buffers (the GIL is released meanwhile)."""
        self._solve_buf()

    @property
    def solve_buffer(self):
        """Return the solver's casadi.FunctionBuffer (what :meth:`run` evaluates)."""
        return self._solve_buf.buffer

    def solver_stats(self):
        """Return the last solve's Fatrop timers [s] and 'iterations_count' (Fatrop only)."""
        if self._generated is not None:
            _, _, iterations = self._generated.status()
            return {**dict(zip(FATROP_TIMERS, self._generated.timers.tolist())),
                    'iterations_count': iterations}
        return dict(self._solve_buf.stats()['fatrop'])

    def _outcome(self):
        """Return (success, return status, iterations) of the last :meth:`run`."""
        if self._generated is not None:
            return self._generated.status()
        stats = self._solve_buf.stats()
        return (bool(stats.get('success', False)), str(stats.get('return_status', '')),
                int(stats.get('iter_count', -1)))

    def unload(self):
        """Return the solution of the last :meth:`run` as an OcpSolution."""
        N = self.intervals
        v, L0, abar, shift = self._loaded
        success, status, iterations = self._outcome()
        w_x, w_u, w_xN = self._w_views
        states = np.empty((N + 1, _NX))
        states[:N] = w_x
        states[N] = w_xN
        states[:, 0] *= L0
        states[:, 1] -= shift
        return OcpSolution(
            controls=w_u * abar, states=states,
            success=success, status=status, iterations=iterations,
            objective=float(self._out_f[0]) * (1.0 if self.params.cost == 'quadratic'
                                               else v * v))
