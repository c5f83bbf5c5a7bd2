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
monitor judges the model on its exact rollout of K_GL's own commands), or while the
learned correction the model leans on is switched off by its confidence gate (a gust:
``_unsure``); 'guidance' sends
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
from kite_mpc.mpc_inputs import OnPath, StepInputs  # noqa: F401 (the step's on_path)
# the parameters and their choices are kite_mpc.mpc's names too
from kite_mpc.mpc_params import ITERATION_MODES, LIVE_FIELDS, MODES, MpcParams  # noqa: F401
from kite_mpc.ocp import KiteOcp, OFFSET_INDEX
from kite_mpc.ocp_types import OcpRequest
from kite_mpc.prediction_model import gravity_profile, learned_speeds, PredictionModel
from kite_mpc.prediction_model import residual_profile
from kite_mpc.residual import make_learner, MAX_GAP
from kite_mpc.step_learning import StepLearning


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
    learning: str = None            # [-] the learner's verdict on this step's state
    #                                 (kite_mpc.residual: 'ok', 'repeated', ...; None: none)
    notes: tuple = ()               # [-] what the step could not use (text for a log line):
    #                                 a gravity or learned profile that failed, dropped alone


def _await(job, spin):
    """Wait for a solve without a deadline (budget None: the iteration cap ends it)."""
    while not job.wait(1.0, spin):
        pass


def _where(on_path):
    """Return (s_q [m], the path's length [m]) of ``on_path``, (None, None) if unknown."""
    path = getattr(on_path, 'path', None)
    if path is None:
        return None, None
    s_q, length = float(on_path.s_q), float(getattr(path, 'length', math.nan))
    if not (math.isfinite(s_q) and length > 0.0):
        return None, None
    return s_q, length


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
        #: builds each step's x0 and NLP parameters (kite_mpc.mpc_inputs)
        self.inputs = StepInputs(params, kite, self.lookahead, self.sample_period, self.model,
                                 self.ocp)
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
        #: the lap-indexed residual learner (kite_mpc.residual; None: learning off), fed
        #: by the step itself (its ``on_path``)
        self.learner = make_learner(params, self.sample_period, self.lookahead)
        if self.learner is not None:     # the speed check's leads span this horizon
            self.learner.horizon = self.intervals * self.ocp.step
        self._learning = StepLearning(self.learner, self.model, kite) \
            if self.learner is not None else None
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
            self.inputs.reset()          # the lag model's actual roll
            if getattr(self, '_learning', None) is not None:
                self._learning.reset()   # the learner's last state (its profile stays)
            self._sent = None            # roll [rad] of the last command this step returned
            #: the commands returned, at the step's time (k delta): the dead time's buffer,
            #: over the oldest state a step takes (1 s of age) and the learner's period
            self._history = CommandHistory(keep=self.model.dead_time + 1.0
                                           + (MAX_GAP + 4.0) * self.sample_period)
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
        Take the LIVE_FIELDS (mode, monitor_*) and the learner's live settings of ``params``.

        The other fields of ``params`` are ignored (they need a new MpcController); a
        MpcParams is valid by construction, so an invalid value never gets here.  Takes
        effect at the next step.  The learner's thresholds (``residual.LIVE_FIELDS``;
        ``learning.enabled`` needs a rebuild) keep what was learned; return None, or why
        the learned profile was dropped (another basis or size: a log line's text).
        """
        if not isinstance(params, MpcParams):
            raise TypeError('retune takes a MpcParams')
        new = replace(self.params, **{f: getattr(params, f) for f in LIVE_FIELDS})
        note = None
        learning = getattr(params, 'learning', None)
        if self.learner is not None and learning is not None and learning.enabled:
            note = self.learner.configure(learning)
            new = replace(new, learning=learning)
        self.monitor.configure(new)
        self.monitor.mode = new.mode
        self.params = new
        self._mode = new.mode
        return note

    def continue_from(self, other):
        """
        Take over the live fields, the monitor's verdict and counts and what ``other`` learned.

        What was learned survives a rebuild whose change does not invalidate it (another
        L0, solver, horizon: the profile is indexed by the path position only); another
        basis or size drops it.  Return None, or the text of a log line saying what was
        dropped.  A learner ``other`` reset meanwhile hands over its reset state.
        """
        both = self.learner is not None and other.learner is not None
        # the learner's live settings are the running one's (a change during the build)
        self.retune(replace(other.params, learning=other.params.learning if both
                            else self.params.learning))
        self.monitor.take_over(other.monitor)
        if self.learner is None or other.learner is None:
            return None
        return self.learner.take_over(other.learner)

    def load_learned(self, filename):
        """
        Load a learned profile saved by the learner (``learning.file``) for a new run.

        One of ``residual.PROFILE_ERRORS`` if it is not one of this learner's (the learner
        is then reset: learning from scratch). The node and ``evaluate`` load
        ``learning.file`` through this; the monitor's start is learning's (handed over).
        """
        if self.learner is None:
            raise ValueError('learning is off: no learner to load a profile into')
        try:
            self.learner.load(filename)
        except Exception:
            self.learner.reset()
            raise

    def checkpoint(self):
        """Return the warm start and step counter (for :meth:`restore`: a replayed step)."""
        with self._lock:
            return self._warm, self._step_index

    def restore(self, checkpoint):
        """Go back to a :meth:`checkpoint` (the benchmark replays a step from one state)."""
        with self._lock:
            self._warm, self._step_index = checkpoint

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
             gravity=None, state_age=None, on_path: OnPath = None) -> MpcResult:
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
        (``prediction_model.gravity_profile``; with ``on_path`` the step makes it): a_dist
        of the model, when it has it (``mpc.gravity``, ``mpc.disturbance``); None: 0.
        ``state_age`` [s]: how old the state is now (tick - its stamp, e.g. a radio link's
        delay); x0 is propagated over it before the dead time, with the commands sent (at
        most 1 s); None: 0.

        ``on_path`` (:class:`~kite_mpc.mpc_inputs.OnPath`): where the state is on the path
        and its stamp.  With it the step does the path's work itself, from where x0 is
        (the state's age and the dead time past Q, as the curvature): gravity's profile
        (``mpc.gravity``, unless ``gravity`` is given), and with learning
        (``learning.enabled``) it feeds the learner the state (once per stamp: a state
        seen again is not learned twice), takes the learned speeds (unless
        ``speed_ahead`` is given) and the learned residual, a parameter of its own.  A
        profile that fails is dropped alone, its text in ``MpcResult.notes``.  The model
        monitor compares the laws' tracking on the same stretches of the path by it
        (:mod:`kite_mpc.lap_tracking`).
        """
        t0 = time.perf_counter()
        self.inputs.age(state_age)
        notes = []
        try:
            with np.errstate(all='ignore'):     # absurd inputs end as NON_FINITE, quietly
                result = self._step(t0, budget, on_path, notes, d, eta2, speed, lift,
                                    curvature, guidance_accel, actual_roll, speed_ahead,
                                    accel_bias, gravity)
        except Exception:   # never raises: the guidance law (or wings level) goes out
            result = self._emergency(t0, d, eta2, speed, lift, guidance_accel)
        verdict = self._learning.verdict if self._learning is not None else None
        if notes or verdict is not None:
            result = replace(result, learning=verdict, notes=tuple(notes))
        self._sent = result.roll
        self._history.add(self._step_index * self.sample_period, result.roll)
        try:                # what went out, predicted: judged when its time has come
            # (and the tracking of each law on the stretch of the path it was flown on)
            s_q, length = _where(on_path)
            with np.errstate(all='ignore'):
                # over a link (an age compensated) by the state's stamp, else by steps
                age = self.inputs.state_age
                stamp = float(getattr(on_path, 'stamp', math.nan)) if age > 0.0 else None
                self.monitor.observe(float(d), float(eta2), float(speed), result.predicted,
                                     result.law, s_q, length, stamp,
                                     None if stamp is None else stamp + age)
        except Exception:   # an input the step refused: no verdict, the window restarts
            self.monitor.forget()
        return result

    def _step(self, t0, budget, on_path, notes, *measured):
        """Take the paper's steps: build x0, solve (warm-started), accept, else fall back."""
        mode = self._mode        # read once: a change takes effect at the next step
        self._baseline_states = None
        if self._learning is not None:
            self._learning.verdict = None
        # auto: K_GL while the monitor is tripped, or the model's learned part is unsure
        solving = mode == 'mpc' or (mode == 'auto' and not self.monitor.tripped
                                    and not self._unsure(measured[3]))
        if solving:
            self._worker.arm()   # the native worker wakes while the request is prepared
        with self._lock:
            self._step_index += 1
            k = self._step_index
            epoch = self._epoch
        untimed = budget is None    # deterministic mode (step): no deadline, see _await
        budget = math.inf if untimed else float(budget)
        budget = budget if untimed or math.isfinite(budget) else 0.0
        # 1. x0: the measured state with the model's states, through the dead time; the
        # path's profiles (and the learner's sample) from where x0 is
        residual = None
        if on_path is not None:
            measured, residual = self._on_path(k, on_path, measured, notes)
        try:
            inputs = self.inputs.build(k, *measured, sent=self._sent, history=self._history,
                                       residual=residual)
            if inputs is None:
                return self._unusable(t0)               # no state to compute K_GL from
            if not inputs.usable:
                return self._fallback(t0, inputs, FallbackReason.NON_FINITE)  # no solve
            if not solving:     # K_GL by the mode, or handed over by the monitor: no solve
                self._take_sample()
                return self._fallback(t0, inputs, FallbackReason.MODE if mode == 'guidance'
                                      else FallbackReason.MODEL_MISMATCH)
            # 2. solve within the budget (the u = 0 rollout and the learner's sample meanwhile)
            deadline = t0 + budget - self.params.acceptance_reserve
            job, baseline, reason = self._solve(inputs, k, epoch, deadline, untimed)
            if reason is not None:
                return self._fallback(t0, inputs, reason, baseline)
            # 3. accept the answer if its exact rollout passes (b)-(d); 4. else fall back
            return self._accept(job, inputs, baseline, t0)
        finally:
            self._take_sample()     # (a step that did not reach its solve)

    def _take_sample(self):
        """Take the learner's sample of this step (once; see kite_mpc.step_learning)."""
        if self._learning is not None:
            self._learning.take()

    def _unsure(self, lift):
        """
        Return True while the MPC's model leans on a learned correction it is not sure of.

        The learned profile covers the path and is big enough to act (as
        ``ResidualLearner.applies`` but for the confidence), and the confidence gate has
        turned it off: the kite does what the profile does not describe (a gust), and the
        MPC would fly the nominal model the correction was learned for.  Mode 'auto' then
        sends K_GL (``MODEL_MISMATCH``) until the kite flies as learned again.
        """
        learner = self.learner
        if learner is None or not self.model.learned or learner.confident:
            return False
        abar = float(lm.accel_bound(float(lift), self.kite.mass, self.kite.psi_max))
        return bool(learner.covered and learner.tracking and math.isfinite(abar)
                    and learner.correction_rms() >= learner.params.min_correction * abar)

    def _on_path(self, k, on_path, measured, notes):
        """
        Learn from this state, and return (the step's inputs, the learned residual or None).

        ``measured`` = (d, eta2, speed, lift, curvature, guidance_accel, actual_roll,
        speed_ahead, accel_bias, gravity) as given to the step; the speeds and gravity
        are filled in (when not given) at the path positions from where x0 is.
        """
        (d, eta2, speed, lift, curvature, guidance_accel, actual_roll, speed_ahead,
         accel_bias, gravity) = measured
        model, learner, n, h = self.model, self.learner, self.intervals, self.ocp.step
        path, s_q = on_path.path, float(on_path.s_q)
        if path is None or not math.isfinite(s_q):
            return measured, None
        age = self.inputs.state_age
        start = age + model.dead_time if self._sent is not None else 0.0   # where x0 is
        speed, lift = float(speed), float(lift)
        if learner is not None:     # the sample is taken while the worker solves
            self._learning.prepare(on_path, k * self.sample_period - age, self._history,
                                   d, eta2, speed, lift, accel_bias)
            if learner.params.speed and speed_ahead is None and model.learned:
                try:
                    speed_ahead = learned_speeds(learner, path, s_q, speed, n, h, start)
                except (ArithmeticError, ValueError, TypeError) as exc:
                    notes.append(f'learning: no learned speeds ({exc})')
        try:
            speeds = np.full(n, speed) if speed_ahead is None \
                else np.asarray(speed_ahead, dtype=float).reshape(n)
        except (TypeError, ValueError):
            speeds = np.full(n, speed)          # the step refuses the speeds itself
        if gravity is None and model.gravity > 0.0:
            try:
                gravity = gravity_profile(path, s_q, speeds, h, model.gravity, start)
            except (ArithmeticError, ValueError, TypeError) as exc:
                notes.append(f'mpc.gravity: no gravity profile ({exc}); this step predicts '
                             'without it')
        residual = None
        if learner is not None and model.learned:
            try:
                abar = float(lm.accel_bound(lift, self.kite.mass, self.kite.psi_max))
                residual = residual_profile(learner, path, s_q, speeds, h,
                                            abar if math.isfinite(abar) else 0.0, start)
            except (ArithmeticError, ValueError, TypeError) as exc:
                notes.append(f'learning: no learned residual ({exc}); this step predicts '
                             'without it')
        return (d, eta2, speed, lift, curvature, guidance_accel, actual_roll, speed_ahead,
                accel_bias, gravity), residual

    def _solve(self, inputs, k, epoch, deadline, untimed):
        """
        Hand the OCP to the worker from the best guess; wait for it up to ``deadline``.

        Return (the harvested job, the u = 0 rollout, None), or (None, the rollout if
        made, the FallbackReason) when there is no answer to judge.
        """
        x0, par = inputs.x0, inputs.parameters
        evaluate = self.ocp.evaluate
        baseline = None            # the u = 0 rollout
        job = self._job
        if self._closed or (job is not None and not job.finished):
            return None, None, FallbackReason.LATE      # worker busy: never queue a 2nd solve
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
                return None, baseline, FallbackReason.NON_FINITE
            guess = (baseline.states, self._zeros)
        if time.perf_counter() >= deadline:
            return None, baseline, FallbackReason.LATE
        job = self._submit(OcpRequest(x0, par, *guess), k, epoch)
        if baseline is None:    # the u = 0 rollout, computed while the worker solves
            baseline = evaluate(x0, self._zeros, par)
        self._take_sample()     # and the learner's sample
        if untimed:
            _await(job, self.params.spin_wait)
        elif not job.wait(deadline - time.perf_counter(), self.params.spin_wait):
            return None, baseline, FallbackReason.LATE
        if job.end_time > deadline:     # done by now, but after the deadline (a stalled
            return None, baseline, FallbackReason.LATE   # caller): harvested by the next step
        self._harvest(job)
        if not math.isfinite(baseline.objective):
            return None, baseline, FallbackReason.NON_FINITE
        return job, baseline, None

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

    def _accept(self, job, inputs, baseline, t0):
        """Return the MPC's command if the exact rollout of its answer passes (b)-(d)."""
        prm = self.params
        x0, par = inputs.x0, inputs.parameters

        def fallback(reason, iterations=-1):
            return self._fallback(t0, inputs, reason, baseline, job.solve_time, iterations)

        if job.error is not None:
            return fallback(FallbackReason.EXCEPTION)
        sol = job.solution
        iterations = int(getattr(sol, 'iterations', -1))
        controls = np.asarray(sol.controls, dtype=float).reshape(self.intervals)
        if not np.all(np.isfinite(controls)):
            return fallback(FallbackReason.NON_FINITE, iterations)
        ev = self.ocp.evaluate(x0, controls, par)
        if not (math.isfinite(ev.objective) and np.all(np.isfinite(ev.states))):
            return fallback(FallbackReason.NON_FINITE, iterations)
        if (np.max(np.abs(ev.accel_ratio)) > 1.0 + prm.bound_tolerance
                or not ev.terminal_in_s1(prm.terminal_tolerance)):
            return fallback(FallbackReason.INFEASIBLE, iterations)
        if not bool(sol.success) and prm.iteration_mode != 'rti':
            return fallback(FallbackReason.SOLVER_FAILED, iterations)
        if not ev.objective <= baseline.objective:
            return fallback(FallbackReason.NOT_BETTER, iterations)
        kite = self.kite
        roll = roll_from_accel(ev.accel, float(par[2]), kite.mass, kite.psi_max)
        self._baseline_states = baseline.states[:, :2]   # K_GL's rollout, for the monitor
        return MpcResult(
            roll=roll, law='mpc', reason=None, guidance_roll=inputs.guidance_roll,
            accel=ev.accel, solve_time=job.solve_time, step_time=time.perf_counter() - t0,
            objective=ev.objective, baseline_objective=baseline.objective,
            predicted=ev.states[:, :2], iterations=iterations, controls=controls,
            speeds=_interval_speeds(par, self.intervals), accel_ratio=ev.accel_ratio)

    def _fallback(self, t0, inputs, reason, baseline=None, solve_time=math.nan,
                  iterations=-1):
        """Return K_GL's command with ``reason``, its u = 0 rollout as the prediction."""
        x0, par = inputs.x0, inputs.parameters
        base = baseline if baseline is not None else self.ocp.evaluate(x0, self._zeros, par)
        return MpcResult(
            roll=inputs.guidance_roll, law='guidance', reason=reason,
            guidance_roll=inputs.guidance_roll, accel=inputs.guidance_accel,
            solve_time=solve_time, step_time=time.perf_counter() - t0, objective=math.nan,
            baseline_objective=base.objective, predicted=base.states[:, :2],
            iterations=iterations, controls=self._zeros.copy(),
            speeds=_interval_speeds(par, self.intervals), accel_ratio=base.accel_ratio)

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
        abar = float(lm.accel_bound(float(par[2]), float(par[3]), float(par[4])))  # eq. 15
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
