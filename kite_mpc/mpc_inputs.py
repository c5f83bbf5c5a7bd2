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
The MPC step's inputs (notes §1.6, step 1): the initial state x0 and the NLP's parameters.

:class:`StepInputs` builds them from one measurement: the path's curvatures and the
speeds along the horizon (each checked, unusable ones are a fallback, not a solve), the
model's K_GL at x0 and its offset to the guidance law's published one, the disturbance
inputs, then x0 with the states the prediction model (:mod:`kite_mpc.prediction_model`)
asks for -- the lagged actual acceleration, the last command sent -- propagated through
the dead time with the commands already sent, so the OCP starts when u_0 acts.
"""

from dataclasses import dataclass
import math

import numpy as np

from kite_mpc import local_model as lm
from kite_mpc.local_model import roll_from_accel, wrap_angle

#: Inputs outside this envelope are not given to the solver (reason NON_FINITE, K_GL goes
#: out): far outside, the scaled NLP is so badly conditioned that solvers have been seen
#: to spin without returning (Fatrop with a lift of 1e-9 N), which would block the worker.
ENVELOPE = {
    'speed': (0.1, 1000.0),      # [m/s] v
    'turn': (1e-3, 1e3),         # [-] L0 abar / v^2: lookahead over full-roll turn radius
    'distance': 1e4,             # [-] |d| / L0
    'turn_angle': 2.5,           # [rad] |kappa| L0: the path turns less than this within L0
}


@dataclass(frozen=True)
class OnPath:
    """
    Where the measured state is on the path, and when it was measured.

    For the step's own learning (:mod:`kite_mpc.residual`), learned speeds, gravity and
    residual profiles (``MpcController.step``'s ``on_path``).
    """

    path: object                # [-] the path (kite_mpc.path: length, point, heading, curvature)
    s_q: float                  # [m] arc length of Q, the path point of the state
    stamp: float = math.nan     # [s] the state's own stamp (any clock steady over a flight;
    #                             a state seen again has the same one); NaN: not learned
    curvature: float = math.nan  # [1/m] the path's curvature at Q (NaN: the path's own)


@dataclass(frozen=True)
class Inputs:
    """One step's OCP inputs and the guidance law's command at x0."""

    x0: np.ndarray          # [m, rad, m/s^2] the OCP's initial state, when u_0 acts
    parameters: np.ndarray  # [-] the NLP parameter vector (KiteOcp.parameters)
    guidance_roll: float    # [rad] K_GL: what goes out on a fallback
    guidance_accel: float   # [m/s^2] its lateral acceleration
    usable: bool            # [-] the solver may see them (path, envelope, K_GL finite)


def curvatures(curvature, intervals):
    """Return (the N curvatures [1/m], max |kappa|); (None, nan) if not finite or misshapen."""
    if isinstance(curvature, (float, int)):         # the node's case: kappa at Q
        c = float(curvature)
        return (np.full(intervals, c), abs(c)) if math.isfinite(c) else (None, math.nan)
    try:
        kappa = np.array(curvature, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None, math.nan
    if kappa.size == 1:
        kappa = np.full(intervals, kappa[0])
    if kappa.size != intervals or not np.all(np.isfinite(kappa)):
        return None, math.nan
    return kappa, float(np.max(np.abs(kappa)))


def speed_ratios(speed_ahead, speed, intervals):
    """Return the N speed ratios of ``speed_ahead`` [m/s] to ``speed``; None if unusable."""
    if speed_ahead is None:
        return 1.0
    try:
        ratio = np.array(speed_ahead, dtype=float).reshape(-1) / speed
    except (TypeError, ValueError):
        return None
    if ratio.size != intervals or not np.all((ratio > 0.1) & (ratio < 10.0)):
        return None          # NaN, <= 0 or absurd: not a speed of this kite
    return ratio


def disturbance_inputs(bias, gravity, intervals, residual=None):
    """
    Return (accel_bias [m/s^2], gravity (2, N), residual (N,)) of this step.

    Each is checked alone: a non-finite or misshapen one is 0 (None for the profiles),
    the others stay (a learner's failure does not drop gravity, nor the reverse).
    """
    try:
        bias = float(bias) if bias is not None else 0.0
    except (TypeError, ValueError):
        bias = 0.0
    bias = bias if math.isfinite(bias) else 0.0
    return bias, _profile(gravity, (2, intervals)), _profile(residual, (intervals,))


def _profile(values, shape):
    """Return ``values`` as a finite array of ``shape``, or None."""
    if values is None:
        return None
    try:
        values = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        return None
    return values if values.shape == shape and np.all(np.isfinite(values)) else None


def plausible(x0, par):
    """Return True if the scaled NLP is well posed for this input (see ENVELOPE)."""
    v, L0 = par[0], par[1]
    q = L0 * float(par[2]) * math.sin(par[4]) / float(par[3]) / (v * v)   # L0 abar / v^2
    return (ENVELOPE['speed'][0] <= v <= ENVELOPE['speed'][1]
            and ENVELOPE['turn'][0] <= q <= ENVELOPE['turn'][1]
            and abs(x0[0]) <= ENVELOPE['distance'] * L0)


class StepInputs:
    """
    Builds each step's :class:`Inputs` for one controller (its kite, L0, model and OCP).

    Keeps the one thing it must remember between steps: the actual roll of the lag
    model and the step it was known at (:meth:`reset` forgets it).
    """

    def __init__(self, params, kite, lookahead, sample_period, model, ocp):
        self.params = params
        self.kite = kite
        self.lookahead = float(lookahead)
        self.sample_period = float(sample_period)
        self.model = model
        self.ocp = ocp
        self.intervals = ocp.intervals
        self._zeros = np.zeros(self.intervals)
        self.reset()

    def reset(self):
        """Forget the actual roll (the next step assumes it settled on K_GL's)."""
        self._roll = None            # (actual roll [rad], step index) of the lag model
        self._age = 0.0              # [s] the state's age of this step (age)

    @property
    def state_age(self):
        """Return this step's state age [s] (:meth:`age`: what x0 is propagated over)."""
        return self._age

    def age(self, state_age):
        """Take this step's ``state_age`` [s] (at most 1 s; None, NaN, <= 0: none)."""
        try:
            age = float(state_age or 0.0)
        except (TypeError, ValueError):
            age = 0.0
        self._age = min(1.0, age) if age > 0.0 else 0.0

    def build(self, k, d, eta2, speed, lift, curvature, guidance_accel, actual_roll,
              speed_ahead, accel_bias, gravity, sent, history, residual=None):
        """
        Return step k's :class:`Inputs`; None if the state is non-finite or non-physical.

        The measurement is ``MpcController.step``'s arguments; ``sent``: the roll [rad]
        of the last command that went out (None: none yet); ``history``: the commands
        sent (the dead time's buffer); ``residual`` [m/s^2] the learned one of each
        interval (None: none).
        """
        d, eta2, speed, lift = (float(x) for x in (d, eta2, speed, lift))
        if guidance_accel is not None:
            guidance_accel = float(guidance_accel)
        if (not all(map(math.isfinite, (d, eta2, speed, lift))) or speed <= 0.0
                or lift <= 0.0 or not math.isfinite(guidance_accel or 0.0)):
            return None
        kite, L0 = self.kite, self.lookahead
        x0 = np.array([d, wrap_angle(eta2)])
        kappa, max_kappa = curvatures(curvature, self.intervals)
        ratio = speed_ratios(speed_ahead, speed, self.intervals)
        usable_path = (kappa is not None and max_kappa * L0 <= ENVELOPE['turn_angle']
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
            if not abs(offset) <= lm.accel_bound(lift, kite.mass, kite.psi_max):   # abar
                # only at eta = +-pi, where the law's sign jumps: the law and the model chose
                # opposite turns; the model keeps its own (a constant offset would turn forever)
                offset = 0.0
        bias, gravity, residual = disturbance_inputs(accel_bias, gravity, self.intervals,
                                                     residual)
        par = self.ocp.parameters(speed, L0, lift, kite.mass, kite.psi_max, kappa, offset,
                                  ratio, bias, gravity, residual)
        roll_g = roll_from_accel(accel_g, lift, kite.mass, kite.psi_max)
        if self.ocp.roll_lag > 0.0:    # the actual acceleration, lagging the commands
            x0 = np.append(x0, self._actual_accel(
                k, lift, roll_g if math.isfinite(roll_g) else 0.0, actual_roll, history))
        if self.model.command_state:   # the last command sent (first: K_GL's)
            last = sent if sent is not None and math.isfinite(sent) else roll_g
            x0 = np.append(x0, lm.accel_from_roll(last if math.isfinite(last) else 0.0, lift,
                                                  kite.mass, kite.psi_max))
        x0 = self._through_dead_time(x0, k, lift, par, sent, history)
        usable = usable_path and plausible(x0, par) and math.isfinite(roll_g)
        return Inputs(x0, par, roll_g, accel_g, usable)

    def _actual_accel(self, k, lift, roll_g, actual_roll, history):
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
        else:             # a step that set _roll has returned a command since: history
            was, j = self._roll
            psi = self.model.actual_roll(was, j * delta, k * delta, history)
        psi = min(kite.psi_max, max(-kite.psi_max, psi))
        self._roll = (psi, k)
        return lm.accel_from_roll(psi, lift, kite.mass, kite.psi_max)

    def _through_dead_time(self, x0, k, lift, par, sent, history):
        """Return x0 propagated over its age (state_age) and the dead time, commands sent."""
        if sent is None:             # nothing sent yet: the measured state
            return x0
        kite, now, age = self.kite, k * self.sample_period, self._age
        segments = (history.segments(now - age - self.model.dead_time, now) if age > 0
                    else self.model.delayed_segments(history, now))   # over (stamp, now + T_d]
        for roll, duration in segments:
            accel = lm.accel_from_roll(roll, lift, kite.mass, kite.psi_max)
            x0 = np.asarray(self.ocp.dead_time_fn(x0, accel, duration, par)).reshape(-1)
        return x0
