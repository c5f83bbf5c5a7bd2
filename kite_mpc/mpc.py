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
Sampled-data MPC on top of the guidance law (section 3, notes §1.6).

:class:`MpcController` answers every :meth:`~MpcController.step` within a wall-clock
budget with a roll command: the MPC's when its answer passes every check, otherwise the
guidance law's K_GL (eq. 7) with a :class:`FallbackReason`.  The checks (notes §1.6):

(a) the solve returned before the deadline, else ``LATE``;
(b) it did not raise (``EXCEPTION``), its answer is finite (``NON_FINITE``), within U
    (``INFEASIBLE``) and the solver reported success (``SOLVER_FAILED``);
(c) the terminal constraint x(T) in S1 holds (``INFEASIBLE``);
(d) its objective is no worse than the u = 0 rollout's (``NOT_BETTER``).

Modes (``MpcParams.mode``, settable at run time: :attr:`MpcController.mode`): 'mpc' sends
the MPC's answer whenever it passes (a)-(d); 'auto' (shipped) does so only while the
model-mismatch monitor (:mod:`kite_mpc.monitor`) finds the kite doing what the model
predicts, and sends K_GL with ``MODEL_MISMATCH`` while it does not (no solve then: the
monitor judges the model on its exact rollout of K_GL's own commands); 'guidance' sends
K_GL every step with ``MODE`` and never solves (the A/B comparison flies the guidance law
alone, with no solver load; back in 'mpc' the first solve starts from the u = 0 guess, the
paper's own first guess). The monitor observes every step in every mode.

(b)-(d) are judged on the controller's own rollout of the returned controls with the
exact eq. (11) and the exact cost (``KiteOcp.evaluate``), never on what the solver says
about itself: the u = 0 baseline goes through the very same function, so (d) compares
like with like, and a solver returning garbage cannot talk its way past the check.

Threading.  The solve runs in one worker thread (CasADi releases the GIL while it
solves) that runs nothing but the solver's C code: the caller writes the request into
the solver's buffers, hands it over, computes the u = 0 rollout meanwhile, polls for the
answer for up to ``MpcParams.spin_wait`` (then blocks, up to the budget) and reads the
answer out itself.  A step that finds the
worker still busy (a hung or slow solve from an earlier step) does not queue another
solve: it falls back at once with ``LATE``.  A late result is never used for control;
when it finishes, a successful one becomes the warm start of the next solve (shifted by
the steps that passed).  ``__init__`` lowers ``sys.setswitchinterval`` (process-wide,
``MpcParams.switch_interval``) so that the waiting thread gets the GIL back within
~0.1 ms instead of CPython's default 5 ms once the worker has finished.
"""

from dataclasses import dataclass, replace
import enum
import math
import sys
import threading
import time

import numpy as np

from kite_mpc import local_model as lm, workers
from kite_mpc.estimator import CommandHistory
from kite_mpc.monitor import ModelMonitor
from kite_mpc.local_model import roll_from_accel, wrap_angle
from kite_mpc.ocp import COSTS, KiteOcp, OcpRequest, OFFSET_INDEX, SOLVERS
from kite_mpc.prediction_model import PredictionModel
from kite_mpc.speed_profile import SPEED_MODELS


class FallbackReason(str, enum.Enum):
    """Why the guidance command went out instead of the MPC's."""

    LATE = 'late'                    # no answer within the budget (or worker still busy)
    SOLVER_FAILED = 'solver_failed'  # the solver did not report success
    INFEASIBLE = 'infeasible'        # outside U or x(T) not in S1 (exact rollout)
    NOT_BETTER = 'not_better'        # objective worse than the u = 0 rollout's
    NON_FINITE = 'non_finite'        # non-finite / non-physical input, or answer
    EXCEPTION = 'exception'          # the solver (or the step) raised
    MODE = 'mode'                    # mpc.mode 'guidance': K_GL every tick, no solve
    MODEL_MISMATCH = 'model_mismatch'  # mode 'auto': the model monitor handed over to K_GL


#: Inputs outside this envelope are not given to the solver (reason NON_FINITE, K_GL goes
#: out): far outside, the scaled NLP is so badly conditioned that solvers have been seen
#: to spin without returning (Fatrop with a lift of 1e-9 N), which would block the worker.
_ENVELOPE = {
    'speed': (0.1, 1000.0),      # [m/s] v
    'turn': (1e-3, 1e3),         # [-] L0 abar / v^2: lookahead over full-roll turn radius
    'distance': 1e4,             # [-] |d| / L0
    'turn_angle': 2.5,           # [rad] |kappa| L0: the path turns less than this within L0
}


#: how much the solver does per tick (MpcParams.iteration_mode)
ITERATION_MODES = ('converged', 'rti')
#: who commands: K_GL alone, the MPC whenever accepted, the MPC under the model monitor
MODES = ('guidance', 'mpc', 'auto')
#: MpcParams fields a running controller takes without a rebuild (MpcController.retune)
LIVE_FIELDS = ('mode', 'monitor_lead', 'monitor_window', 'monitor_bound', 'monitor_clear',
               'monitor_ratio', 'monitor_hold')


@dataclass(frozen=True)
class MpcParams:
    """Parameters of the MPC (OCP, solver, acceptance, deadline)."""

    mode: str = 'auto'                 # [-] 'guidance' | 'mpc' | 'auto' (MODES)
    horizon: float = 2.0               # [s] T, prediction horizon
    intervals: int = 20                # [-] N, shooting intervals (h = T / N)
    rk4_substeps: int = 1              # [-] RK4 steps per interval
    solver: str = 'fatrop'             # [-] 'fatrop' | 'ipopt' | 'sqpmethod' (qrqp)
    cost: str = 'strict_lyapunov'      # [-] 'lyapunov' (G = V, L = -Vdot) | 'quadratic' |
    #                                    'strict_lyapunov' (G = V_eps, L = -dV_eps/dt, notes §5)
    cost_epsilon: float = 0.75         # [-] eps of V_eps (strict_lyapunov), in [0, 1]
    cost_control_weight: float = 0.03  # [-] w of (v^3 / L0) w (u / abar)^2 added to L_eps
    guidance_saturation: str = 'published'  # [-] K_GL in S2/S3 the model assumes
    #                                    (local_model.SATURATIONS; the guidance law's own)
    max_iterations: int = 50           # [-] solver iteration limit
    iteration_mode: str = 'converged'  # [-] 'converged' | 'rti': at most rti_iterations per
    #                                    tick from the shifted previous solution, the iterate
    #                                    used if it passes the exact checks (converged or not)
    rti_iterations: int = 1            # [-] solver iterations per tick in 'rti' mode
    roll_lag: float = 0.0              # [s] first-order roll lag of the model (0: none, the
    #                                    paper's); the actual acceleration is a third state
    roll_rate_weight: float = 0.0      # [-] w_r of (v^3 / L0) w_r ((command - a) / abar)^2,
    #                                    the lagged roll's rate (roll_lag > 0 only)
    speed_model: str = 'held'          # [-] 'held' | 'wind_window': the speed along the
    #                                    horizon (kite_mpc.speed_profile; given by the caller)
    reel_out_factor: float = 1.0 / 3.0  # [-] f of the wind-window speed model
    command_rate_weight: float = 0.0   # [-] w_c of (v^3 / L0) h w_c (step / abar)^2 per
    #                                    interval, step = its command - the one before (the
    #                                    first: - the last command sent)
    tolerance: float = 1e-3            # [-] solver tolerance (scaled NLP)
    barrier_init: float = 1e-3         # [-] initial barrier parameter (fatrop, ipopt)
    smoothing: float = 0.05            # [-] half-width of the C1 corners in the solver
    terminal_margin: float = 0.0       # [-] tightening of x(T) in S1 inside the solver
    terminal_tolerance: float = 1e-3   # [rad] accept |eta(T)| <= eta_bar(T) + this
    bound_tolerance: float = 0.05      # [-] accept |a_s + u| <= (1 + this) abar per node
    jit: bool = True                   # [-] compile the NLP to C (cached on disk)
    jit_compiler: str = 'gcc'          # [-] C compiler for jit
    jit_flags: str = '-O1'             # [-] compiler flags for jit, space separated (cache key)
    cache_dir: str = ''                # [-] compiled-code cache ('' = ~/.cache/kite_mpc)
    solver_wall_time: float = 0.05     # [s] Ipopt max_wall_time (others: max_iterations)
    acceptance_reserve: float = 2e-4   # [s] budget kept back for the acceptance check
    switch_interval: float = 1e-4      # [s] sys.setswitchinterval set by the controller
    spin_wait: float = 2e-3            # [s] poll for the answer this long, then block (and the
    #                                    native worker's spin when armed, see kite_mpc.handoff)
    native_handoff: bool = True        # [-] solve in a worker that never leaves C (handoff.py)
    generated_solver: bool = True      # [-] fatrop + jit: the whole solver as generated C code
    wake_ahead: bool = True            # [-] native worker: awake around the next periodic step
    weight_distance: float = 1.0       # [1/s] quadratic cost: (d / L0)^2
    weight_heading: float = 1.0        # [1/s] quadratic cost: (2 sin(eta2 / 2))^2
    weight_control: float = 0.1        # [1/s] quadratic cost: (u / abar)^2
    terminal_weight_distance: float = 1.0  # [-] quadratic terminal cost: (d / L0)^2
    terminal_weight_heading: float = 1.0   # [-] quadratic terminal cost: (2 sin(eta2/2))^2
    dead_time: float = 0.05            # [s] actuator dead time: x0 propagated through it with
    #                                    the commands already sent (kite_mpc.prediction_model)
    rate_limit: bool = True            # [-] the roll command's rate limit kite.roll_rate_max
    #                                    in the model (held commands, a constraint on steps)
    gravity: float = 0.0               # [m/s^2] g of gravity's turn rate (0: none; 9.80665)
    disturbance: bool = False          # [-] the estimator's lateral acceleration bias in the
    #                                    model (offset-free; step's accel_bias)
    monitor_lead: float = 1.0          # [s] the model monitor checks the prediction this far
    #                                    ahead (kite_mpc.monitor; at most the horizon)
    monitor_window: float = 6.0        # [s] its RMS error is over this long
    monitor_bound: float = 0.3         # [-] trip (mode auto: hand over to K_GL) above this
    monitor_clear: float = 0.5         # [-] return below this x monitor_bound (hysteresis)
    monitor_ratio: float = 1.5         # [-] trip also when the MPC's error exceeds this x the
    #                                    model's error for K_GL's own commands (once known)
    monitor_hold: float = 20.0         # [s] at least this long handed over (x4 for a trip
    #                                    that follows a return closely)

    def __post_init__(self):
        checks = [
            (self.mode in MODES, f'mode must be one of {MODES}'),
            (self.horizon > 0.0, 'horizon must be > 0'),
            (self.intervals >= 1, 'intervals must be >= 1'),
            (self.rk4_substeps >= 1, 'rk4_substeps must be >= 1'),
            (self.solver in SOLVERS, f'solver must be one of {SOLVERS}'),
            (self.cost in COSTS, f'cost must be one of {COSTS}'),
            (0.0 <= self.cost_epsilon <= 1.0, 'cost_epsilon must be in [0, 1]'),
            (self.cost_control_weight >= 0.0, 'cost_control_weight must be >= 0'),
            (self.guidance_saturation in lm.SATURATIONS,
             f'guidance_saturation must be one of {lm.SATURATIONS}'),
            (self.max_iterations >= 1, 'max_iterations must be >= 1'),
            (self.iteration_mode in ITERATION_MODES,
             f'iteration_mode must be one of {ITERATION_MODES}'),
            (self.rti_iterations >= 1, 'rti_iterations must be >= 1'),
            (self.speed_model in SPEED_MODELS, f'speed_model must be one of {SPEED_MODELS}'),
            (0.0 <= self.reel_out_factor < 1.0, 'reel_out_factor must be in [0, 1)'),
            (min(self.roll_lag, self.roll_rate_weight, self.command_rate_weight) >= 0.0,
             'roll_lag, roll_rate_weight and command_rate_weight must be >= 0'),
            (self.tolerance > 0.0 and self.barrier_init > 0.0,
             'tolerance and barrier_init must be > 0'),
            (0.0 < self.smoothing < 1.0, 'smoothing must be in (0, 1)'),
            (0.0 <= self.terminal_margin < 0.5, 'terminal_margin must be in [0, 0.5)'),
            (self.terminal_tolerance >= 0.0 and self.bound_tolerance >= 0.0,
             'terminal_tolerance and bound_tolerance must be >= 0'),
            (self.solver_wall_time > 0.0, 'solver_wall_time must be > 0'),
            (min(self.acceptance_reserve, self.switch_interval, self.spin_wait) >= 0.0,
             'acceptance_reserve, switch_interval and spin_wait must be >= 0'),
            (0.0 <= self.dead_time < 1.0, 'dead_time must be in [0, 1) s'),
            (0.0 <= self.gravity <= 100.0, 'gravity must be in [0, 100] m/s^2'),
            (min(self.weight_distance, self.weight_heading, self.weight_control,
                 self.terminal_weight_distance, self.terminal_weight_heading) >= 0.0,
             'quadratic cost weights must be >= 0'),
            (self.monitor_lead > 0.0, 'monitor_lead must be > 0'),
            (self.monitor_window > 0.0 and self.monitor_bound > 0.0,
             'monitor_window and monitor_bound must be > 0'),
            (0.0 < self.monitor_clear <= 1.0, 'monitor_clear must be in (0, 1]'),
            (self.monitor_ratio >= 1.0, 'monitor_ratio must be >= 1'),
            (self.monitor_hold >= 0.0, 'monitor_hold must be >= 0'),
        ]
        for ok, message in checks:
            if not ok:
                raise ValueError(message)


@dataclass(frozen=True)
class MpcResult:
    """The answer of one step; nodes publish from it and never recompute."""

    roll: float                     # [rad] command to send, finite, within +-psi_max
    law: str                        # [-] 'mpc' | 'guidance'
    reason: FallbackReason | None   # [-] None when the MPC command went out
    guidance_roll: float            # [rad] K_GL at x0 (nan if the input is unusable)
    accel: float                    # [m/s^2] a_s + u applied
    solve_time: float               # [s] wall time of the solver call (nan if not run/late)
    step_time: float                # [s] the whole step
    objective: float                # [-] exact objective of the MPC answer (nan if none)
    baseline_objective: float       # [-] exact objective of the u = 0 rollout
    predicted: np.ndarray           # [m, rad] (N+1, 2) predicted (d, eta2) of what went out
    iterations: int                 # [-] solver iterations (-1 if not run)
    controls: np.ndarray            # [m/s^2] (N,) u of what went out (zeros for guidance)
    speeds: np.ndarray = None       # [m/s] (N,) each interval's speed in the prediction
    #                                 (None: no prediction was made)
    accel_ratio: np.ndarray = None  # [-] (N,) (a_s + u) / abar of each interval of what
    #                                 went out: the roll plan (None: no prediction)


def _await(job, spin):
    """Wait for a solve without a deadline (budget None: the iteration cap ends it)."""
    while not job.wait(1.0, spin):
        pass


def _interval_speeds(par, intervals):
    """Return the (N,) speeds [m/s] of the shooting intervals in the NLP parameters ``par``."""
    start = OFFSET_INDEX + 1 + intervals
    return float(par[0]) * np.asarray(par[start:start + intervals], dtype=float)


class MpcController:
    """
    The MPC step: guidance baseline, warm-started solve within a budget, acceptance.

    ``solve_fn(request: OcpRequest) -> OcpSolution`` replaces the solver (tests inject
    raising, hanging or garbage-returning ones); by default it is ``KiteOcp.solve``.
    """

    def __init__(self, params: MpcParams, kite: lm.KiteParams, lookahead: float,
                 sample_period: float, solve_fn=None):
        if not lookahead > 0.0 or not sample_period > 0.0:
            raise ValueError('lookahead and sample_period must be > 0')
        if params.switch_interval > 0.0:
            sys.setswitchinterval(params.switch_interval)
        self.params = params
        self.kite = kite
        self.lookahead = float(lookahead)
        self.sample_period = float(sample_period)
        #: the prediction model the OCP, the rollout and x0 share (kite_mpc.prediction_model)
        self.model = PredictionModel.from_params(params, kite, self.sample_period)
        self.ocp = KiteOcp(params, self.model)
        self.intervals = self.ocp.intervals
        self._solve_fn = solve_fn
        #: accelerators asked for that could not be made ready (the portable path runs)
        self.degraded = list(self.ocp.degraded)
        self._worker, degraded = workers.start_worker(self.ocp, params, native=solve_fn is None)
        self.degraded += degraded
        self._zeros = np.zeros(self.intervals)
        self._lock = threading.Lock()
        self._job = None                 # the last job handed to the worker, until harvested
        self._closed = False
        self._mode = params.mode
        #: the model-mismatch monitor (kite_mpc.monitor): its logger may be replaced
        self.monitor = ModelMonitor(params, self.lookahead, self.sample_period, self.ocp.step)
        self.monitor.mode = params.mode
        self.reset()

    # -- life cycle --------------------------------------------------------------------

    def reset(self, monitor=False):
        """
        Forget the warm start (and any solve still running): the next step starts fresh.

        The model monitor forgets its predictions (the next state need not follow the last
        one) but keeps its verdict and counts; ``monitor=True`` clears those too (a new run).
        """
        monitor_ = getattr(self, 'monitor', None)
        if monitor_ is not None:
            monitor_.reset() if monitor else monitor_.forget()
        with self._lock:
            self._epoch = getattr(self, '_epoch', 0) + 1
            self._step_index = 0
            self._warm = None            # (controls, step_index) of the last good solve
            self._roll = None            # (actual roll [rad], step index) of the lag model
            self._sent = None            # roll [rad] of the last command this step returned
            #: the commands returned, at the step's time (k delta): the dead time's buffer
            self._history = CommandHistory(keep=self.model.dead_time + 4.0 * self.sample_period)
        # a job still in flight stays the worker's: steps fall back LATE until it is done

    @property
    def mode(self):
        """Return who commands: 'guidance', 'mpc' or 'auto' (MODES; MpcParams.mode)."""
        return self._mode

    @mode.setter
    def mode(self, value):
        """Fly ``value`` (one of MODES, else ValueError) from the next step on."""
        self.retune(replace(self.params, mode=value))

    def retune(self, params: MpcParams):
        """
        Take the LIVE_FIELDS (mode, monitor_*) of ``params`` without a rebuild.

        The other fields of ``params`` are ignored (they need a new MpcController); a
        MpcParams is valid by construction, so an invalid value never gets here.  Takes
        effect at the next step.
        """
        if not isinstance(params, MpcParams):
            raise TypeError('retune takes a MpcParams')
        new = replace(self.params, **{f: getattr(params, f) for f in LIVE_FIELDS})
        self.monitor.configure(new)
        self.monitor.mode = new.mode
        self.params = new
        self._mode = new.mode

    def continue_from(self, other):
        """Take over the live fields and the monitor's verdict and counts of ``other``."""
        self.retune(other.params)
        self.monitor.take_over(other.monitor)

    @property
    def handoff(self):
        """Return how solves reach the worker: 'native' (kite_mpc.handoff) or 'python'."""
        return self._worker.kind

    @property
    def solver_code(self):
        """Return what runs the solve: 'generated' (all C), 'plugin' (CasADi's) or 'injected'."""
        return 'injected' if self._solve_fn is not None else self.ocp.solver_code

    @property
    def certificate_gap(self):
        """
        Return max over S1 of (dG/dt + L) L0 / v^3 under K_GL, straight path (0: certified).

        The decrease condition (9) of the cost in use, checked on a grid by
        ``local_model.strict_certificate_violation`` ('lyapunov': 0 by construction,
        'quadratic': not a Lyapunov pair, NaN).  Speed-independent (F ~ v^2).
        """
        if self.params.cost == 'lyapunov':
            return 0.0
        if self.params.cost == 'quadratic':
            return math.nan
        return lm.strict_certificate_violation(self.kite, self.lookahead,
                                               self.params.cost_epsilon, 1.0)[0]

    @property
    def busy(self):
        """Return True while a solve (on time or late) is still running in the worker."""
        job = self._job
        return job is not None and not job.finished

    def close(self):
        """Stop the worker thread (waits up to 1 s for a running solve)."""
        if self._closed:
            return
        self._closed = True
        self._worker.stop()
        self._worker.join(timeout=1.0)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def command_sent(self, roll, overridden=False):
        """
        Take the roll [rad] that went out after the last step (kite_mpc.command_output).

        It is the command state of the next step (rate limited, or another source's);
        ``overridden``: not the step's law at all (manual, envelope escape), so the kite
        will not fly this step's prediction and the model monitor forgets it.
        """
        self._sent = float(roll)
        # the dead time's buffer holds what went out (a later entry at the same time wins)
        self._history.add(self._step_index * self.sample_period, self._sent)
        if overridden:
            self.monitor.forget()

    # -- the step ----------------------------------------------------------------------

    def step(self, d, eta2, speed, lift, budget: float, curvature=0.0,
             guidance_accel=None, actual_roll=None, speed_ahead=None, accel_bias=None,
             gravity=None, state_age=None) -> MpcResult:
        """
        Return the roll command for state (d [m], eta2 [rad]) within ``budget`` [s].

        ``budget`` None: no deadline (the deterministic mode of the evaluation): the step
        waits for the solver, which stops at ``max_iterations``, so the same inputs give
        the same commands on any machine and load; the wall clock never decides.

        ``curvature`` [1/m]: the path's geodesic curvature at Q (> 0 turning left), held
        over the horizon, or N values, one per shooting interval (a profile along the
        predicted arc length); 0 is the paper's straight path.  ``guidance_accel``
        [m/s^2]: the a_s the guidance law on the sphere published for this state (its
        K_GL); the model's a_offset makes u = 0 at x0 exactly that, and it is what
        goes out on a fallback.  None: the model's own a_s(x0) (a_offset = 0).
        ``actual_roll`` [rad]: the kite's roll now, for the lag model (``roll_lag`` > 0);
        None: from the commands this controller sent.  ``speed_ahead`` [m/s]: the speed
        predicted for each shooting interval (N values, e.g. :mod:`kite_mpc.speed_profile`),
        the lift going with its square; None: ``speed`` held over the horizon.
        ``accel_bias`` [m/s^2]: the estimator's lateral acceleration bias (> 0 turns right),
        and ``gravity`` = (g_sin, g_cos) [m/s^2] of each interval
        (``prediction_model.gravity_for_controller``): a_dist of the model, when it has it
        (``mpc.gravity``, ``mpc.disturbance``); None: 0.  ``state_age`` [s]: how old the
        state is now (tick - its stamp, e.g. a radio link's delay); x0 is propagated over
        it before the dead time, with the commands sent (at most 1 s); None: 0.
        """
        t0 = time.perf_counter()
        self._disturbance = (accel_bias, gravity)
        try:
            age = float(state_age or 0.0)
        except (TypeError, ValueError):
            age = 0.0
        self._state_age = min(1.0, age) if age > 0.0 else 0.0    # NaN, < 0: none
        try:
            with np.errstate(all='ignore'):     # absurd inputs end as NON_FINITE, quietly
                result = self._step(t0, d, eta2, speed, lift, budget, curvature,
                                    guidance_accel, actual_roll, speed_ahead)
        except Exception:   # never raises: the guidance law (or wings level) goes out
            result = self._emergency(t0, d, eta2, speed, lift, guidance_accel)
        self._sent = result.roll
        self._history.add(self._step_index * self.sample_period, result.roll)
        try:                # what went out, predicted: judged when its time has come
            with np.errstate(all='ignore'):
                self.monitor.observe(float(d), float(eta2), float(speed), result.predicted,
                                     result.law)
        except Exception:   # an input the step refused: no verdict, the window restarts
            self.monitor.forget()
        return result

    def _actual_accel(self, k, lift, roll_g, actual_roll):
        """
        Return the actual lateral acceleration [m/s^2] at step k for the lag model.

        ``actual_roll`` [rad] when known (an estimate); else the commands this controller
        sent, through the dead time and the first-order lag (mpc.roll_lag) since the last
        step; the first step assumes the roll settled on the guidance law's ``roll_g``.
        """
        kite, delta = self.kite, self.sample_period
        if actual_roll is not None and math.isfinite(actual_roll):
            psi = float(actual_roll)
        elif self._roll is None:
            psi = roll_g
        else:             # a step that set _roll has returned a command since: _history
            was, j = self._roll
            psi = self.model.actual_roll(was, j * delta, k * delta, self._history)
        psi = min(kite.psi_max, max(-kite.psi_max, psi))
        self._roll = (psi, k)
        return lm.accel_from_roll(psi, lift, kite.mass, kite.psi_max)

    def _disturbance_inputs(self):
        """Return (accel_bias [m/s^2], gravity (2, N) or None) of this step, non-finite: 0."""
        bias, gravity = getattr(self, '_disturbance', (None, None))
        bias = float(bias) if bias is not None and math.isfinite(float(bias)) else 0.0
        if gravity is not None:
            gravity = np.asarray(gravity, dtype=float)
            if gravity.shape != (2, self.intervals) or not np.all(np.isfinite(gravity)):
                gravity = None
        return bias, gravity

    def _through_dead_time(self, x0, k, lift, par):
        """Return x0 propagated over its age (state_age) and the dead time, commands sent."""
        if self._sent is None:       # nothing sent yet: the measured state
            return x0
        kite, now = self.kite, k * self.sample_period
        age = getattr(self, '_state_age', 0.0)   # acting over (stamp, now + dead time]
        segments = (self._history.segments(now - age - self.model.dead_time, now) if age > 0
                    else self.model.delayed_segments(self._history, now))
        for roll, duration in segments:
            accel = lm.accel_from_roll(roll, lift, kite.mass, kite.psi_max)
            x0 = np.asarray(self.ocp.dead_time_fn(x0, accel, duration, par)).reshape(-1)
        return x0

    def _curvatures(self, curvature):
        """Return (the N curvatures [1/m], max |kappa|); (None, nan) if not finite or misshapen."""
        if isinstance(curvature, (float, int)):         # the node's case: kappa at Q
            c = float(curvature)
            return (np.full(self.intervals, c), abs(c)) if math.isfinite(c) else (None, math.nan)
        try:
            kappa = np.array(curvature, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None, math.nan
        if kappa.size == 1:
            kappa = np.full(self.intervals, kappa[0])
        if kappa.size != self.intervals or not np.all(np.isfinite(kappa)):
            return None, math.nan
        return kappa, float(np.max(np.abs(kappa)))

    def _speed_ratios(self, speed_ahead, speed):
        """Return the N speed ratios of ``speed_ahead`` [m/s] to ``speed``; None if unusable."""
        if speed_ahead is None:
            return 1.0
        try:
            ratio = np.array(speed_ahead, dtype=float).reshape(-1) / speed
        except (TypeError, ValueError):
            return None
        if ratio.size != self.intervals or not np.all((ratio > 0.1) & (ratio < 10.0)):
            return None          # NaN, <= 0 or absurd: not a speed of this kite
        return ratio

    def _step(self, t0, d, eta2, speed, lift, budget, curvature, guidance_accel, actual_roll,
              speed_ahead):
        mode = self._mode        # read once: a change takes effect at the next step
        self._baseline_states = None
        solving = mode == 'mpc' or (mode == 'auto' and not self.monitor.tripped)
        if solving:
            self._worker.arm()   # the native worker wakes while the request is prepared
        with self._lock:
            self._step_index += 1
            k = self._step_index
            epoch = self._epoch
        kite, L0 = self.kite, self.lookahead
        untimed = budget is None    # deterministic mode (step): no deadline, see _await
        d, eta2, speed, lift = (float(x) for x in (d, eta2, speed, lift))
        budget = math.inf if untimed else float(budget)
        if guidance_accel is not None:
            guidance_accel = float(guidance_accel)
        if (not all(map(math.isfinite, (d, eta2, speed, lift))) or speed <= 0.0
                or lift <= 0.0 or not math.isfinite(guidance_accel or 0.0)):
            return self._unusable(t0)
        budget = budget if untimed or math.isfinite(budget) else 0.0
        x0 = np.array([d, wrap_angle(eta2)])
        kappa, max_kappa = self._curvatures(curvature)
        ratio = self._speed_ratios(speed_ahead, speed)
        usable_path = (kappa is not None and max_kappa * L0 <= _ENVELOPE['turn_angle']
                       and ratio is not None)
        if not usable_path:
            kappa, ratio = self._zeros, 1.0     # for the fallback's prediction only
        # the model's K_GL at x0 (eq. 11 at the curved eta) and the offset to the law's
        a_model = lm.guidance_accel(float(x0[0]), float(x0[1]), speed, L0, lift, kite.mass,
                                    kite.psi_max, self.params.guidance_saturation,
                                    lm.chord_terms(float(kappa[0]) * L0))
        accel_g, offset = a_model, 0.0
        if guidance_accel is not None:
            accel_g = guidance_accel
            offset = accel_g - a_model
            if not abs(offset) <= lift * math.sin(kite.psi_max) / kite.mass:   # abar
                # only at eta = +-pi, where the law's sign jumps: the law and the model chose
                # opposite turns; the model keeps its own (a constant offset would turn forever)
                offset = 0.0
        bias, gravity = self._disturbance_inputs()
        par = self.ocp.parameters(speed, L0, lift, kite.mass, kite.psi_max, kappa, offset,
                                  ratio, bias, gravity)
        roll_g = roll_from_accel(accel_g, lift, kite.mass, kite.psi_max)
        if self.ocp.roll_lag > 0.0:    # the actual acceleration, lagging the commands
            x0 = np.append(x0, self._actual_accel(
                k, lift, roll_g if math.isfinite(roll_g) else 0.0, actual_roll))
        if self.model.command_state:   # the last command sent (first: K_GL's)
            sent = self._sent if self._sent is not None and math.isfinite(self._sent) \
                else roll_g
            x0 = np.append(x0, lm.accel_from_roll(sent if math.isfinite(sent) else 0.0, lift,
                                                  kite.mass, kite.psi_max))
        x0 = self._through_dead_time(x0, k, lift, par)   # the OCP starts when u_0 acts
        evaluate = self.ocp.evaluate
        baseline = None            # the u = 0 rollout

        def fallback(reason, solve_time=math.nan, iterations=-1):
            base = baseline if baseline is not None else evaluate(x0, self._zeros, par)
            return MpcResult(
                roll=roll_g, law='guidance', reason=reason, guidance_roll=roll_g,
                accel=accel_g, solve_time=solve_time, step_time=time.perf_counter() - t0,
                objective=math.nan, baseline_objective=base.objective,
                predicted=base.states[:, :2], iterations=iterations,
                controls=self._zeros.copy(), speeds=_interval_speeds(par, self.intervals),
                accel_ratio=base.accel_ratio)

        if not (usable_path and self._plausible(x0, par) and math.isfinite(roll_g)):
            return fallback(FallbackReason.NON_FINITE)  # no solve on a non-physical input
        if not solving:     # K_GL by the mode, or handed over by the monitor: no solve
            return fallback(FallbackReason.MODE if mode == 'guidance'
                            else FallbackReason.MODEL_MISMATCH)
        job = self._job
        if self._closed or (job is not None and not job.finished):
            return fallback(FallbackReason.LATE)        # worker busy: never queue a 2nd solve
        if job is not None:
            self._harvest(job)
        guess = None
        if self._warm is not None:                       # the shifted previous solution
            shifted = self._shift(*self._warm, k)
            trial = evaluate(x0, shifted, par)
            if trial.terminal_in_s1(self.params.terminal_tolerance):
                guess = (trial.states, shifted)
        if guess is None:                                # or the u = 0 rollout (paper, §3.2)
            baseline = evaluate(x0, self._zeros, par)
            if not math.isfinite(baseline.objective):
                return fallback(FallbackReason.NON_FINITE)
            guess = (baseline.states, self._zeros)
        deadline = t0 + budget - self.params.acceptance_reserve
        if time.perf_counter() >= deadline:
            return fallback(FallbackReason.LATE)
        job = self._submit(OcpRequest(x0, par, *guess), k, epoch)
        if baseline is None:    # the u = 0 rollout, computed while the worker solves
            baseline = evaluate(x0, self._zeros, par)
        if untimed:
            _await(job, self.params.spin_wait)
        elif not job.wait(deadline - time.perf_counter(), self.params.spin_wait):
            return fallback(FallbackReason.LATE)
        if job.end_time > deadline:     # done by now, but after the deadline (a stalled
            return fallback(FallbackReason.LATE)   # caller): harvested by the next step
        self._harvest(job)
        if not math.isfinite(baseline.objective):
            return fallback(FallbackReason.NON_FINITE)
        return self._accept(job, x0, par, baseline, roll_g, fallback, t0)

    def _submit(self, request, step_index, epoch):
        """Hand one solve to the worker; the worker only runs C code (kite_mpc.workers)."""
        if self._solve_fn is None:
            self.ocp.load(request)  # the buffers are free: the last job was harvested
            job = self._worker.job(request, step_index, epoch, self.ocp)
        else:
            fn = self._solve_fn
            job = workers.Job(request, step_index, epoch, lambda: fn(request), lambda raw: raw)
        self._job = job
        self._worker.submit(job)
        return job

    def _accept(self, job, x0, par, baseline, roll_g, fallback, t0):
        prm = self.params
        if job.error is not None:
            return fallback(FallbackReason.EXCEPTION, job.solve_time)
        sol = job.solution
        iterations = int(getattr(sol, 'iterations', -1))
        controls = np.asarray(sol.controls, dtype=float).reshape(self.intervals)
        if not np.all(np.isfinite(controls)):
            return fallback(FallbackReason.NON_FINITE, job.solve_time, iterations)
        ev = self.ocp.evaluate(x0, controls, par)
        if not (math.isfinite(ev.objective) and np.all(np.isfinite(ev.states))):
            return fallback(FallbackReason.NON_FINITE, job.solve_time, iterations)
        if (np.max(np.abs(ev.accel_ratio)) > 1.0 + prm.bound_tolerance
                or not ev.terminal_in_s1(prm.terminal_tolerance)):
            return fallback(FallbackReason.INFEASIBLE, job.solve_time, iterations)
        if not bool(sol.success) and prm.iteration_mode != 'rti':
            return fallback(FallbackReason.SOLVER_FAILED, job.solve_time, iterations)
        if not ev.objective <= baseline.objective:
            return fallback(FallbackReason.NOT_BETTER, job.solve_time, iterations)
        kite = self.kite
        roll = roll_from_accel(ev.accel, float(par[2]), kite.mass, kite.psi_max)
        self._baseline_states = baseline.states[:, :2]   # K_GL's rollout, for the monitor
        return MpcResult(
            roll=roll, law='mpc', reason=None, guidance_roll=roll_g, accel=ev.accel,
            solve_time=job.solve_time, step_time=time.perf_counter() - t0,
            objective=ev.objective, baseline_objective=baseline.objective,
            predicted=ev.states[:, :2], iterations=iterations, controls=controls,
            speeds=_interval_speeds(par, self.intervals), accel_ratio=ev.accel_ratio)

    def _plausible(self, x0, par):
        """Return True if the scaled NLP is well posed for this input (see _ENVELOPE)."""
        v, L0 = par[0], par[1]
        q = L0 * float(par[2]) * math.sin(par[4]) / float(par[3]) / (v * v)   # L0 abar / v^2
        return (_ENVELOPE['speed'][0] <= v <= _ENVELOPE['speed'][1]
                and _ENVELOPE['turn'][0] <= q <= _ENVELOPE['turn'][1]
                and abs(x0[0]) <= _ENVELOPE['distance'] * L0)

    # -- warm start --------------------------------------------------------------------

    def _harvest(self, job):
        """
        Collect a finished job's answer; keep it as the next warm start if it is good.

        Sets ``job.solution`` (or ``job.error``); the warm start is kept if the answer is
        successful, finite and within 2 abar.
        """
        self._job = None
        if job.error is None:
            try:
                job.solution = job.collect(job.raw)
            except Exception as exc:   # reported as EXCEPTION by _accept
                job.error = exc
        if job.epoch != self._epoch or job.error is not None or job.solution is None:
            return
        try:
            controls = np.asarray(job.solution.controls, dtype=float).reshape(self.intervals)
        except (TypeError, ValueError, AttributeError):
            return
        par = job.request.parameters
        abar = float(par[2]) * math.sin(float(par[4])) / float(par[3])   # eq. 15 bound
        # |u| <= 2 abar for any u in U: a larger (garbage) answer must not seed the next solve;
        # real-time iteration continues from its (unconverged) iterate
        converged = bool(getattr(job.solution, 'success', False)) \
            or self.params.iteration_mode == 'rti'
        if (converged and np.all(np.isfinite(controls))
                and np.max(np.abs(controls)) <= 2.0 * abar * (1.0 + self.params.bound_tolerance)):
            self._warm = (controls, job.step_index)

    def _shift(self, controls, step_index, now_index):
        """
        Shift a control sequence by the time since its step; u = 0 past its horizon.

        Interval i of the new grid covers [t + i h, t + (i + 1) h] of the old one, t the
        elapsed time: its control is the time average of the old piecewise-constant u
        over that span (u = 0, the guidance law, beyond the old horizon).
        """
        n = self.intervals
        s = (now_index - step_index) * self.sample_period / self.ocp.step
        j = int(math.floor(s))
        frac = s - j
        ext = np.concatenate([controls, np.zeros(j + 2)])
        i = np.arange(n) + j
        return (1.0 - frac) * ext[i] + frac * ext[i + 1]

    # -- fallbacks without a usable state ------------------------------------------------

    def _unusable(self, t0):
        """Return wings level (roll 0): the input is non-finite or non-physical, no K_GL."""
        nan = math.nan
        return MpcResult(
            roll=0.0, law='guidance', reason=FallbackReason.NON_FINITE, guidance_roll=nan,
            accel=0.0, solve_time=nan, step_time=time.perf_counter() - t0, objective=nan,
            baseline_objective=nan, predicted=np.full((self.intervals + 1, 2), nan),
            iterations=-1, controls=np.zeros(self.intervals))

    def _emergency(self, t0, d, eta2, speed, lift, guidance_accel=None):
        """Return K_GL if it can be computed, else wings level: the step itself failed."""
        kite = self.kite
        try:
            if guidance_accel is not None:
                accel = float(guidance_accel)
            else:
                accel = float(lm.guidance_accel(float(d), float(wrap_angle(float(eta2))),
                                                float(speed), self.lookahead, float(lift),
                                                kite.mass, kite.psi_max,
                                                self.params.guidance_saturation))
            roll = float(lm.roll_from_accel(accel, float(lift), kite.mass, kite.psi_max))
        except Exception:
            roll = accel = math.nan
        if not (math.isfinite(roll) and abs(roll) <= kite.psi_max):
            roll, accel = 0.0, 0.0
        nan = math.nan
        return MpcResult(
            roll=roll, law='guidance', reason=FallbackReason.EXCEPTION, guidance_roll=roll,
            accel=accel, solve_time=nan, step_time=time.perf_counter() - t0, objective=nan,
            baseline_objective=nan, predicted=np.full((self.intervals + 1, 2), nan),
            iterations=-1, controls=np.zeros(self.intervals))
