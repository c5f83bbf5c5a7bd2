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
cost ``G = V`` (or V_eps, or quadratic), ``L`` to match, terminal set S1 and input set U;
direct multiple shooting with RK4, built once, x0 and the per-tick values as parameters.
Every expression comes from :mod:`kite_mpc.local_model`: the solver sees its C1 forms,
the exact rollout (:meth:`KiteOcp.evaluate`) judges every answer and the u = 0 baseline
alike.  How the NLP is solved (portable, compiled, generated) is :mod:`kite_mpc.solvers`'
choice.  Full account: docs/design.md.
"""

import math

import casadi as ca
import numpy as np

from kite_mpc import codegen, local_model as lm, solvers
# the request, answer and rollout types live with the names of the solvers and costs
from kite_mpc.ocp_types import COSTS, Evaluation, OcpRequest, OcpSolution, SOLVERS  # noqa: F401
from kite_mpc.prediction_model import PredictionModel

#: order of the kite/law parameters (units: m/s, m, N, kg, rad); the NLP parameter vector
#: continues with the guidance-acceleration offset [m/s^2], N curvatures [1/m] and N speed
#: ratios [-] (each interval's speed over the speed at x0; the lift goes with its square)
PARAMETERS = ('speed', 'lookahead', 'lift', 'mass', 'psi_max')
#: index of a_offset in the NLP parameter vector; the curvatures follow it
OFFSET_INDEX = len(PARAMETERS)

_NX, _NU = 2, 1   # state and control dimensions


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


# --------------------------------------------------------------------------------------
# The OCP
# --------------------------------------------------------------------------------------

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

    def __init__(self, params, model=None):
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
        #: the prediction model (kite_mpc.prediction_model): states and options; without a
        #: kite (``model`` None) the one of ``params`` with no rate limit
        self.prediction = model if model is not None else PredictionModel.from_params(params)
        #: [s] first-order roll lag of the model (0: the paper's, roll = command at once);
        #: with a lag the state has a third component, the actual lateral acceleration
        self.roll_lag = self.prediction.roll_lag
        #: [-] w_c of the command-rate cost; the model's last command state (also with the
        #: rate limit) is the command [m/s^2] of the interval before (at x0: the last sent)
        self.command_rate_weight = float(getattr(params, 'command_rate_weight', 0.0))
        self.nx = self.prediction.nx
        #: index of the first a_dist parameter (bias, N g_sin, N g_cos[, N residual]) in
        #: the NLP vector
        self.disturbance_index = OFFSET_INDEX + 1 + 2 * self.intervals
        self._cache = codegen.CodeCache(params.cache_dir, params.jit_compiler, params.jit_flags)
        self.cache_dir = self._cache.cache_dir
        self.compiled = self._cache.compiled      # libraries this instance had to compile
        self.libraries = self._cache.libraries    # compiled libraries in use (jit only)
        self._build_functions()
        self._build_nlp()
        self._build_solver()

    # -- symbolic pieces ---------------------------------------------------------------

    def _rate_cost(self, x, command, p):
        """Return (v^3 / L0) w_r ((command - a) / abar)^2: the lagged roll's rate (0 without)."""
        if not (self.roll_lag > 0.0 and self.params.roll_rate_weight > 0.0):
            return 0.0
        v, L0, F, m, psi = (p[i] for i in range(5))
        return v ** 3 / L0 * self.params.roll_rate_weight \
            * ((command - x[2]) / lm.accel_bound(F, m, psi)) ** 2

    def _command_rate_cost(self, last, command, p, h):
        """Return (v^3 / L0) h w_c ((command - last) / abar)^2: one interval's command step."""
        v, L0, F, m, psi = (p[i] for i in range(5))
        return v ** 3 / L0 * h * self.command_rate_weight \
            * ((command - last) / lm.accel_bound(F, m, psi)) ** 2

    def _running_cost(self, x, u, p, smooth=False):
        """Physical running cost L(x, u): eq. (14) (exact, or C1 for the solver) or quadratic."""
        v, L0, F, m, psi = (p[i] for i in range(5))
        if self.params.cost == 'lyapunov':
            if smooth:
                return lm.smooth_running_cost(x[0], x[1], v, L0, self.params.smoothing)
            return lm.running_cost(x[0], x[1], v, L0)
        if self.params.cost == 'strict_lyapunov':
            eps = self.params.cost_epsilon
            # + (v^3 / L0) w (u / abar)^2: zero under K_GL (u = 0), so (9) is unchanged
            effort = v ** 3 / L0 * self.params.cost_control_weight \
                * (u / lm.accel_bound(F, m, psi)) ** 2
            if smooth:
                return lm.smooth_strict_running_cost(x[0], x[1], v, L0, eps,
                                                     self.params.smoothing) + effort
            return lm.strict_running_cost(x[0], x[1], v, L0, eps) + effort
        return lm.quadratic_running_cost(x[0], x[1], u, L0, lm.accel_bound(F, m, psi),
                                         self.params)

    def _terminal_cost(self, x, p):
        """Terminal cost G(x): V (eq. 14) or the quadratic one."""
        if self.params.cost == 'lyapunov':
            return lm.lyapunov(x[0], x[1], p[0], p[1])
        if self.params.cost == 'strict_lyapunov':
            return lm.strict_lyapunov(x[0], x[1], p[0], p[1], self.params.cost_epsilon)
        return lm.quadratic_terminal_cost(x[0], x[1], p[1], self.params)

    def _build_functions(self):
        """Exact evaluation rollout, the stage-cost functions and the model (physical units)."""
        N, M, h = self.intervals, int(self.params.rk4_substeps), self.step
        p = ca.SX.sym('p', len(PARAMETERS))
        v, L0, F, m, psi = (p[i] for i in range(5))
        x = ca.SX.sym('x', self.nx)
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
            [lm.smooth_guidance_accel(x[0], x[1], v, L0, F, m, psi, self.params.smoothing, sat),
             lm.guidance_accel(x[0], x[1], v, L0, F, m, psi, sat)], ['x', 'p'],
            ['smooth', 'exact'])

        # the model with curvature kappa and offset: a(x) = a_s(x; kappa) + a_offset
        model = self.prediction
        chord = lm.chord_terms(kap * L0)
        a_model = lm.guidance_accel(x[0], x[1], v, L0, F, m, psi, sat, chord) + off
        a_smooth = lm.smooth_guidance_accel(x[0], x[1], v, L0, F, m, psi, self.params.smoothing,
                                            sat, chord) + off
        turn = lm.frenet_turn_rate(x[0], x[1], v, kap)
        w = ca.fmin(abar, ca.fmax(-abar, a_model + u))          # a + u clipped to U
        #: a_dist's parameters of one interval: bias, g cos(beta) sin(chi_path), ... cos(..),
        #: the learned residual (0 without learning)
        dist = ca.SX.sym('dist', 4)
        a_dist = model.disturbance_accel(x[1], dist[0], dist[1], dist[2], ca, dist[3]) \
            if model.has_disturbance else 0.0
        held = ca.SX.sym('held')    # the interval's command, held over it (rate limit)
        acting = held if model.holds_command else w
        xdot = model.rhs(x, acting, a_dist, v, 1.0 / v, turn)   # eq. (12) on a curve
        f_solver = model.rhs(x, a_smooth + u, a_dist, v, 1.0 / v, turn)
        #: f(x, u) of the evaluation (exact saturations) and of the solver (C1, U unclipped),
        #: and the model's a(x) in both, for tests and plots (no a_dist, no held command)
        self.model = ca.Function(
            'kite_model', [x, u, p, off, kap],
            [ca.substitute(e, ca.vertcat(dist, held), ca.DM.zeros(5))
             for e in (model.rhs(x, w, a_dist, v, 1.0 / v, turn), f_solver)]
            + [a_model, a_smooth],
            ['x', 'u', 'p', 'a_offset', 'kappa'], ['f', 'f_solver', 'a', 'a_solver'])
        f_exact = ca.Function('f_exact', [x, u, held, p, off, kap, dist],
                              [xdot, self._running_cost(x, u, p) + self._rate_cost(x, acting, p)])
        a_fn = ca.Function('a_exact', [x, p, off, kap], [a_model])
        #: one stretch of the dead time: x after ``duration`` [s] with the command [m/s^2]
        #: (total acceleration) acting, at interval 0's speed, curvature and a_dist
        dur = ca.SX.sym('duration')
        P = ca.SX.sym('P', self.disturbance_index + model.disturbance_parameters(N))
        p0, off0, kap0, dist0 = self._interval_parameters(P, 0)
        a_dist0 = model.disturbance_accel(x[1], dist0[0], dist0[1], dist0[2], ca, dist0[3]) \
            if model.has_disturbance else 0.0
        f_dead = ca.Function('f_dead', [x, held, P], [model.rhs(
            x, held, a_dist0, p0[0], 1.0 / p0[0], lm.frenet_turn_rate(x[0], x[1], p0[0], kap0))])
        xd = x
        for _ in range(4):
            xd, _q = _rk4(lambda xx, uu: (f_dead(xx, uu, P), 0.0), xd, held, dur / 4.0, 1)
        #: x0 propagated over one stretch of the dead time (kite_mpc.prediction_model)
        self.dead_time_fn = ca.Function('kite_dead_time', [x, held, dur, P], [xd],
                                        ['x', 'command', 'duration', 'p'], ['x_after'])

        x0 = ca.SX.sym('x0', self.nx)
        U = ca.SX.sym('U', N)
        v, L0, F, m, psi = (P[i] for i in range(5))
        abar = lm.accel_bound(F, m, psi)
        xs, ratios, J = [x0], [], 0.0
        xk = x0
        for k in range(N):
            pk, off_k, kk, dist_k = self._interval_parameters(P, k)
            sk = P[OFFSET_INDEX + 1 + N + k]
            # interval k at its own speed v s_k: lift (and so abar, a_s, a_offset) ~ v^2
            ratios.append((a_fn(xk, pk, off_k, kk) + U[k]) / (abar * sk ** 2))
            x_start = xk
            command = abar * sk ** 2 * ca.fmin(1.0, ca.fmax(-1.0, ratios[-1]))
            if model.rate_limit > 0.0:   # the command moves at most the rate limit allows
                step = abar * sk ** 2 * model.max_step_ratio(h, first=k == 0)
                command = ca.fmin(x_start[-1] + step, ca.fmax(x_start[-1] - step, command))
            xk, q = _rk4(lambda xx, uu: f_exact(xx, uu, command, pk, off_k, kk, dist_k),
                         xk, U[k], h, M)
            J = J + q
            if model.command_state:      # the command at the interval's start
                if self.command_rate_weight > 0.0:
                    J = J + self._command_rate_cost(x_start[-1], command, pk, h)
                xk = ca.vertcat(xk[:-1], command)
            xs.append(xk)
            if k == 0:
                accel0 = command
        J = J + self._terminal_cost(xk, pk)           # eq. (8), at the last interval's speed
        eta_T = lm.eta_from_eta2(xk[0], xk[1], L0, lm.chord_terms(P[OFFSET_INDEX + N] * L0))
        eb_T = ca.asin(lm.sin_eta_bar(lm.l1_length(xk[0], L0), v, F, m, psi))
        ratio = ca.vertcat(*ratios)
        # one flat output: [x (nx (N+1)), J, eta_T, eta_bar_T, ratio (N), accel0]
        self._rollout_fn = ca.Function(
            'kite_rollout', [x0, U, P],
            [ca.vertcat(ca.vec(ca.horzcat(*xs)), J, eta_T, eb_T, ratio, accel0)],
            ['x0', 'u', 'p'], ['out'])

    def _interval_parameters(self, P, k):
        """Return (p, a_offset, kappa, a_dist's 4) of interval k from the NLP vector P."""
        N = self.intervals
        v, L0, F, m, psi = (P[i] for i in range(5))
        kk, sk = P[OFFSET_INDEX + 1 + k], P[OFFSET_INDEX + 1 + N + k]
        pk = ca.vertcat(v * sk, L0, F * sk ** 2, m, psi)
        if self.prediction.has_disturbance:
            i = self.disturbance_index
            learned = P[i + 1 + 2 * N + k] if self.prediction.learned else 0.0
            dist = ca.vertcat(P[i], P[i + 1 + k], P[i + 1 + N + k], learned)
        else:
            dist = ca.DM.zeros(4)
        return pk, P[OFFSET_INDEX] * sk ** 2, kk, dist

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
        model = self.prediction
        p = sym.sym('p', self.disturbance_index + model.disturbance_parameters(N))
        v, L0, F, m, psi = (p[i] for i in range(5))
        abar = lm.accel_bound(F, m, psi)
        base = [v / L0, abar / v, L0 * abar / (v * v), p[OFFSET_INDEX] / abar]
        chords = [lm.chord_terms(p[OFFSET_INDEX + 1 + k] * L0) for k in range(N)]
        i_dist = self.disturbance_index
        consts = [ca.vertcat(*base, p[OFFSET_INDEX + 1 + k] * L0, *chords[k],
                             p[OFFSET_INDEX + 1 + N + k],
                             *([p[i_dist] / abar, p[i_dist + 1 + k] / abar,
                                p[i_dist + 1 + N + k] / abar,
                                (p[i_dist + 1 + 2 * N + k] if model.learned else 0.0) / abar]
                               if model.has_disturbance else []))
                  for k in range(N)]                         # per interval, not per stage
        c = ca.SX.sym('c', consts[0].numel())
        rate_d, rate_eta2, q, off_s, turn, A, B, s = (c[i] for i in range(8))
        nx = self.nx
        xs = ca.SX.sym('xs', nx)       # (d / L0, eta2[, actual a / abar][, last command / abar])
        us = ca.SX.sym('us')           # u / abar
        w_s = prm.smoothing
        half_pi = 0.5 * np.pi          # sin(psi_max) = 1 with lift = q, mass = 1: abar = q
        # the interval's speed is s v (s = 1: the speed at x0); a_s / abar does not depend
        # on it (a_s and abar ~ v^2), the command a_s + u in units of x0's abar does
        a_over_abar = lm.smooth_guidance_accel(xs[0], xs[1], 1.0, 1.0, q, 1.0, half_pi, w_s,
                                               self.saturation, (A, B)) / q + off_s
        command = s * s * a_over_abar + us
        turning = rate_d * s * lm.frenet_turn_rate(xs[0], xs[1], 1.0, turn)
        # a_dist / abar (gravity and bias, kite_mpc.prediction_model), 0 without
        dist = model.disturbance_accel(xs[1], c[8], c[9], c[10], ca, c[11]) \
            if model.has_disturbance else 0.0
        held = ca.SX.sym('held') if model.holds_command else command
        rhs = model.rhs(xs, held, dist, rate_d * s, rate_eta2 / s, turning)   # eq. (12)
        # costs / v^2 of x0 (L ~ v^3, the (u / abar)^2 terms ~ v^3 / abar^2 ~ 1 / v)
        if prm.cost == 'lyapunov':
            stage = rate_d * s ** 3 * lm.smooth_running_cost(xs[0], xs[1], 1.0, 1.0, w_s)
        elif prm.cost == 'strict_lyapunov':
            stage = rate_d * (s ** 3 * lm.smooth_strict_running_cost(xs[0], xs[1], 1.0, 1.0,
                                                                     prm.cost_epsilon, w_s)
                              + prm.cost_control_weight * us * us / s)
        else:
            stage = lm.quadratic_running_cost(xs[0], xs[1], us / (s * s), 1.0, 1.0, prm)
        if self.roll_lag > 0.0 and prm.roll_rate_weight > 0.0:     # _rate_cost / v^2
            stage = stage + rate_d * prm.roll_rate_weight * (held - xs[2]) ** 2 / s
        if model.holds_command:   # the command of the interval's start, held over it
            f_solver = ca.Function('f_solver', [xs, us, held, c], [rhs, stage])
            x_end, dJ = _rk4(lambda xx, uu: f_solver(xx, uu, command, c), xs, us, h, M)
        else:
            f_solver = ca.Function('f_solver', [xs, us, c], [rhs, stage])
            x_end, dJ = _rk4(lambda xx, uu: f_solver(xx, uu, c), xs, us, h, M)
        if model.command_state:   # this interval's command is the next one's last
            step = command - xs[nx - 1]
            if self.command_rate_weight > 0.0:       # _command_rate_cost / v^2
                dJ = dJ + rate_d * h * self.command_rate_weight * step * step / s
            x_end = ca.vertcat(x_end[:nx - 1], command)
        # One shooting interval: RK4 end state, cost integral, U residual (eq. 15) / abar
        # (and the command's step / abar at the interval's speed, with the rate limit).
        # SX (interpreted) inlines it into one flat expression graph, the fastest to
        # interpret; MX (jit) keeps N calls of one function, so the generated C code holds
        # its derivatives once: ~5x faster to compile and ~1.5x faster to run.
        outputs = [x_end, dJ, command / (s * s)]
        if model.rate_limit > 0.0:
            outputs.append(step / (s * s))
        interval = ca.Function('kite_interval', [xs, us, c], outputs,
                               {'is_diff_in': [True, True, False]})   # c: parameters only

        w, g, lbg, ubg, eq = [], [], [], [], []
        X = sym.sym('X0', nx)
        w.append(X)
        J = 0.0
        for k in range(N):
            Uk = sym.sym(f'U{k}')
            w.append(Uk)
            X_end, dJ, bound, *rate = interval(X, Uk, consts[k])
            J = J + dJ
            Xn = sym.sym(f'X{k + 1}', nx)
            w.append(Xn)
            g += [Xn - X_end]                        # gap closing, +1 on x_{k+1} (Fatrop)
            lbg += [0.0] * nx
            ubg += [0.0] * nx
            eq += [True] * nx
            g += [bound]                             # U at the start of each interval
            lbg += [-1.0]
            ubg += [1.0]
            eq += [False]
            if rate:                                 # the rate limit of the command
                bound = model.max_step_ratio(h, first=k == 0)
                g += rate
                lbg += [-bound]
                ubg += [bound]
                eq += [False]
            X = Xn
        s_T = consts[-1][7]            # the terminal cost at the last interval's speed
        if prm.cost == 'lyapunov':
            J = J + s_T ** 2 * lm.lyapunov(X[0], X[1], 1.0, 1.0)                 # V / v^2
        elif prm.cost == 'strict_lyapunov':
            J = J + s_T ** 2 * lm.strict_lyapunov(X[0], X[1], 1.0, 1.0, prm.cost_epsilon)
        else:
            J = J + lm.quadratic_terminal_cost(X[0], X[1], 1.0, prm)
        # x(T) in S1 (eq. 13): cos(eta) >= 0 and |k sin(eta) / abar| <= 1
        c_T, s_T = lm.terminal_set_residuals(X[0], X[1], 1.0, 1.0, consts[-1][2], 1.0, half_pi,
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
        iu = np.arange(N) * (nx + _NU) + nx            # indices of the controls in w
        self._lbx[iu] = -2.0                           # |a_s| <= abar: |u| <= 2 abar
        self._ubx[iu] = 2.0                            # (times s^2 of a speed profile: load)
        self._iu = iu

    def _solver_options(self):
        prm = self.params
        iterations = int(prm.rti_iterations if getattr(prm, 'iteration_mode', '') == 'rti'
                         else prm.max_iterations)
        common = {'print_time': False, 'error_on_fail': False}
        if prm.solver == 'ipopt':
            return {**common, 'ipopt': {
                'print_level': 0, 'sb': 'yes', 'max_iter': iterations,
                'tol': prm.tolerance, 'max_wall_time': prm.solver_wall_time,
                'mu_init': prm.barrier_init}}
        if prm.solver == 'fatrop':
            return {**common, 'structure_detection': 'auto', 'equality': self._equality,
                    'fatrop': {'print_level': 0, 'max_iter': iterations,
                               'tolerance': prm.tolerance, 'mu_init': prm.barrier_init}}
        return {**common, 'qpsol': 'qrqp', 'max_iter': iterations,
                'print_header': False, 'print_iteration': False, 'print_status': False,
                'tol_pr': prm.tolerance, 'tol_du': prm.tolerance,
                'convexify_strategy': 'eigen-clip',
                'qpsol_options': {'print_iter': False, 'print_header': False,
                                  'print_info': False, 'error_on_fail': False}}

    @property
    def solver_code(self):
        """Return 'generated' (the whole solver compiled from CasADi's C code) or 'plugin'."""
        return self.backend.code

    @property
    def jit_in_use(self):
        """Return True if the NLP functions run compiled (jit asked for and made ready)."""
        return self.params.jit and not any(d.parameter == 'mpc.jit' for d in self.degraded)

    def _build_solver(self):
        """Build the backend :mod:`kite_mpc.solvers` chooses; set its constant inputs."""
        prm = self.params
        built = solvers.build('kite_ocp', prm.solver, self._nlp, self._solver_options(),
                              self._rollout_fn, prm, self._cache)
        self.backend, self.rollout, self.degraded = built
        self.solver = self.backend.function
        self._rollout_buf = solvers.Buffered(self.rollout)
        inputs, outputs = self.backend.inputs, self.backend.outputs
        self._in_w0, self._in_p = inputs['x0'], inputs['p']
        self._in_lbx, self._in_ubx = inputs['lbx'], inputs['ubx']
        inputs['lbg'][:] = self._lbg
        inputs['ubg'][:] = self._ubg
        self._out_w, self._out_f = outputs['x'], outputs['f']
        # only the bounds of x_0 change from solve to solve (load)
        self._in_lbx[:] = self._lbx
        self._in_ubx[:] = self._ubx
        self._w0_views = self._stage_views(self._in_w0)
        self._w_views = self._stage_views(self._out_w)

    def _stage_views(self, w):
        """Return views (x_0..x_{N-1} (N, nx), u (N,), x_N (nx,)) of a stage-ordered w."""
        nx = self.nx
        n = self.intervals * (nx + _NU)
        body = w[:n].reshape(self.intervals, nx + _NU)     # rows (x_k, u_k)
        return body[:, :nx], body[:, nx], w[n:]

    # -- numeric interface -------------------------------------------------------------

    def parameters(self, speed, lookahead, lift, mass, psi_max, curvature=0.0,
                   accel_offset=0.0, speed_ratio=1.0, accel_bias=0.0, gravity=None,
                   residual=None):
        """
        Return the NLP parameter vector: PARAMETERS, a_offset, N curvatures, N speed ratios.

        ``curvature`` [1/m] is one value (held over the horizon) or N (one per shooting
        interval); ``accel_offset`` [m/s^2] is the model's a_offset (see the module doc);
        ``speed_ratio`` [-] each interval's speed over ``speed`` (one value or N; 1: the
        speed held); an interval's lift is ``lift`` times its square.  With a_dist in the
        model (``prediction.has_disturbance``) the vector continues with ``accel_bias``
        [m/s^2] and ``gravity`` = (g_sin, g_cos) [m/s^2], N each
        (:func:`kite_mpc.prediction_model.gravity_profile`; None: no gravity), then with
        learning (``prediction.learned``) the learned ``residual`` [m/s^2], N (None: 0).
        """
        def per_interval(value, name):
            x = np.asarray(value, dtype=float)
            if x.ndim == 0:
                return np.full(self.intervals, float(x))
            if x.shape != (self.intervals,):
                raise ValueError(f'{name} must be one value or {self.intervals}, '
                                 f'got shape {x.shape}')
            return x
        parts = [[speed, lookahead, lift, mass, psi_max, accel_offset],
                 per_interval(curvature, 'curvature'), per_interval(speed_ratio, 'speed_ratio')]
        if self.prediction.has_disturbance:
            g_sin, g_cos = (0.0, 0.0) if gravity is None else gravity
            parts += [[accel_bias], per_interval(g_sin, 'gravity'),
                      per_interval(g_cos, 'gravity')]
            if self.prediction.learned:
                parts.append(per_interval(0.0 if residual is None else residual, 'residual'))
        return np.concatenate(parts)

    def evaluate(self, x0, controls, parameters):
        """Roll out ``controls`` [m/s^2] from ``x0`` with the exact model and cost."""
        N = self.intervals
        buf = self._rollout_buf
        buf.args[0][:] = x0
        buf.args[1][:] = controls
        buf.args[2][:] = parameters
        buf()
        r = buf.res[0]
        n = self.nx * (N + 1)
        return Evaluation(states=r[:n].reshape(N + 1, self.nx).copy(), objective=float(r[n]),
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
        abar = float(lm.accel_bound(lift, mass, psi_max))     # eq. 15
        A0, B0 = lm.chord_terms(float(par[OFFSET_INDEX + 1]) * L0)
        xs = np.array(request.guess_states, dtype=float).reshape(N + 1, self.nx)
        xs[:, 0] /= L0
        xs[:, _NX:] /= abar
        d0, e0 = float(request.x0[0]) / L0, float(request.x0[1])
        # The solver's a_s model needs eta(0) in (-pi, pi] (see lm.smooth_guidance_accel);
        # V, L and f are 2 pi-periodic in eta2, so shifting eta2 changes nothing else.
        eta0 = e0 + math.atan((d0 - A0) / B0)
        shift = math.remainder(eta0, 2.0 * math.pi) - eta0
        xs[:, 1] += shift
        xs[0, :_NX] = (d0, e0 + shift)
        xs[0, _NX:] = np.asarray(request.x0[_NX:], dtype=float) / abar
        w_x, w_u, w_xN = self._w0_views
        w_x[:] = xs[:N]
        w_xN[:] = xs[N]
        np.divide(request.guess_controls, abar, out=w_u)
        self._in_p[:] = par
        self._in_lbx[:self.nx] = self._in_ubx[:self.nx] = xs[0]
        # |u| <= 2 abar at each interval's speed
        box = 2.0 * par[OFFSET_INDEX + 1 + N:self.disturbance_index] ** 2
        self._in_lbx[self._iu], self._in_ubx[self._iu] = -box, box
        self._loaded = (v, L0, abar, shift)

    def run(self):
        """Run the solver on the loaded buffers (the GIL is released meanwhile)."""
        self.backend.solve()

    @property
    def solve_buffer(self):
        """Return the solver's casadi.FunctionBuffer (what :meth:`run` evaluates)."""
        return self.backend.buffer

    def solver_stats(self):
        """Return the last solve's Fatrop timers [s] and 'iterations_count' (Fatrop only)."""
        return self.backend.stats()

    def unload(self):
        """Return the solution of the last :meth:`run` as an OcpSolution."""
        N = self.intervals
        v, L0, abar, shift = self._loaded
        success, status, iterations = self.backend.outcome()
        w_x, w_u, w_xN = self._w_views
        states = np.empty((N + 1, self.nx))
        states[:N] = w_x
        states[N] = w_xN
        states[:, 0] *= L0
        states[:, 1] -= shift
        states[:, _NX:] *= abar
        return OcpSolution(
            controls=w_u * abar, states=states,
            success=success, status=status, iterations=iterations,
            objective=float(self._out_f[0]) * (1.0 if self.params.cost == 'quadratic'
                                               else v * v))
