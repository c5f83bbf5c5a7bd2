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
The MPC's prediction model: its states, options and initial state (issue 23 item 2).

One object, :class:`PredictionModel`, says what the OCP (:mod:`kite_mpc.ocp`, the
solver's NLP and the exact rollout alike), the acceptance check and the controller's
initial state (:class:`kite_mpc.mpc.MpcController`) predict.  Its options compose into
the state and the right-hand side instead of into ``if``s of the step:

* the paper's local model (eq. 12 on a curved path): ``d' = v sin(eta2)``,
  ``eta2' = -(a + a_dist) / v - kappa s'``, state ``(d, eta2)``;
* ``roll_lag`` tau [s]: the kite turns with its actual lateral acceleration, a state
  that follows the command, ``a' = (command - a) / tau``;
* ``rate_limit`` [rad/s] (``kite.roll_rate_max``): each shooting interval's command is
  held over it (zero-order hold, as the controller sends it) and moves from the one
  before by at most ``rate_limit h`` of roll: in acceleration
  ``abar rate_limit h / tan(psi_max)`` (the slope of ``F sin(psi) / m`` is at least
  ``F cos(psi_max) / m`` on ``|psi| <= psi_max``, so the bound never lets the roll
  move faster); a constraint in the solver, a clip in the exact rollout.  The command
  before is a state (also with the command-rate cost);
* ``dead_time`` [s]: a command acts that long after it is sent.  The commands sent over
  the last dead time are known (:class:`~kite_mpc.estimator.CommandHistory`, the input
  buffer of Autoware's MPC lateral controller): the initial state is the measured one
  propagated through the dead time with them (:meth:`PredictionModel.delayed_segments`),
  so the OCP's first decision is the one that acts first;
* ``gravity`` g [m/s^2] and a lateral acceleration bias (``disturbance``): the
  acceleration ``a_dist`` that turns the kite without being commanded.  Gravity's
  component across the velocity in the tangent plane of the sphere is
  ``g cos(beta) sin(chi)`` (chi the heading from north towards east, positive right:
  derivation in docs/model-robustness.md; the turn-rate law of Erhard and Strauch
  2013, eq. 5, and Fagiano et al. 2014, in this package's frames), with
  ``chi = chi_path - eta2`` along the horizon from the path's heading and elevation
  where the kite will be (:func:`gravity_profile`).  The bias is the estimator's
  (``estimator.bias_noise``), the same for the whole horizon: a steady side force the
  model does not explain (offset-free MPC, Pannocchia and Rawlings 2003);
* ``learned`` (``learning.enabled``, :mod:`kite_mpc.residual`): the residual r(s / L)
  learned lap after lap at the path position each shooting interval reaches (from where
  x0 is: :func:`positions_ahead` after the state's age and the dead time), a side force
  across the path, its own N parameters (a_dist += r cos(eta2)), and the learned speed
  v(s / L) as the speed along the horizon (:func:`learned_speeds`).

Pure maths (numpy, CasADi expressions through :mod:`kite_mpc.local_model`), no ROS.
"""

from dataclasses import dataclass
import math

import numpy as np

#: [m/s^2] standard gravity (ISO 80000-3), the value of ``mpc.gravity`` when it is on
STANDARD_GRAVITY = 9.80665


@dataclass(frozen=True)
class PredictionModel:
    """The options of the prediction model (units per field); see the module doc."""

    roll_lag: float = 0.0          # [s] first-order lag of the actual acceleration (0: none)
    command_state: bool = False    # [-] the last command is a state (rate cost or limit)
    rate_limit: float = 0.0        # [rad/s] largest rate of the roll command (0: none)
    psi_max: float = math.radians(15)  # [rad] largest roll (converts the rate limit)
    dead_time: float = 0.0         # [s] from a command sent to it acting (0: none)
    gravity: float = 0.0           # [m/s^2] g in the turn rate (0: none)
    disturbance: bool = False      # [-] a lateral acceleration bias (offset-free input)
    command_period: float = 0.0    # [s] the first command goes out this long after the last
    #                                sent (the sample period; 0: an interval)
    learned: bool = False          # [-] the learned residual profile in a_dist (residual.py)

    @classmethod
    def from_params(cls, params, kite=None, sample_period=0.0):
        """Return the model of ``params`` (MpcParams) for ``kite`` (KiteParams, or None)."""
        limit = float(getattr(params, 'rate_limit', False) and kite is not None
                      and kite.roll_rate_max or 0.0)
        return cls(roll_lag=float(getattr(params, 'roll_lag', 0.0)),
                   command_state=(float(getattr(params, 'command_rate_weight', 0.0)) > 0.0
                                  or limit > 0.0),
                   rate_limit=limit,
                   psi_max=float(kite.psi_max) if kite is not None else math.radians(15),
                   dead_time=float(getattr(params, 'dead_time', 0.0)),
                   gravity=float(getattr(params, 'gravity', 0.0)),
                   disturbance=bool(getattr(params, 'disturbance', False)),
                   command_period=float(sample_period),
                   learned=bool(getattr(getattr(params, 'learning', None), 'enabled', False)))

    # -- states ------------------------------------------------------------------------

    @property
    def lagged(self):
        """Return True if the actual acceleration is a state (index 2)."""
        return self.roll_lag > 0.0

    @property
    def nx(self):
        """Return the state dimension: (d, eta2[, actual a][, last command])."""
        return 2 + int(self.lagged) + int(self.command_state)

    @property
    def holds_command(self):
        """Return True if each interval's command is held over it (the rate limit needs it)."""
        return self.rate_limit > 0.0

    @property
    def has_disturbance(self):
        """Return True if the NLP parameters carry a_dist (gravity, bias, learned residual)."""
        return self.gravity > 0.0 or self.disturbance or self.learned

    def disturbance_parameters(self, intervals):
        """
        Return how many NLP parameters a_dist takes (0 without it).

        1 bias + N g_sin + N g_cos, and with ``learned`` N more: the learned residual of
        each interval, a parameter of its own (a learner's failure drops it alone).
        """
        if not self.has_disturbance:
            return 0
        return 1 + (3 if self.learned else 2) * intervals

    # -- right-hand side (exact and solver forms share it) -------------------------------

    def disturbance_accel(self, eta2, bias, g_sin, g_cos, ops, residual=0.0):
        """
        Return a_dist = bias + g cos(beta) sin(chi_path - eta2) + r cos(eta2). *symbolic*.

        ``g_sin``, ``g_cos`` = g cos(beta) sin / cos(chi_path) of the interval
        (:func:`gravity_profile`); ``residual`` r the learned side force across the path
        there (:mod:`kite_mpc.residual`); ``ops`` a module with sin and cos (casadi, numpy).
        """
        return bias + (g_sin + residual) * ops.cos(eta2) - g_cos * ops.sin(eta2)

    def rhs(self, x, command, dist, d_rate, eta2_gain, turning):
        """
        Return [d', eta2'(, a')(, 0)] for the command [accel] acting on the kite.

        ``d_rate`` = v (or its scaled form), ``eta2_gain`` = 1 / v (idem), ``turning``
        the path frame's turning kappa s'; ``dist`` a_dist in the command's units.
        With the lag the kite turns with x[2], which follows the command.
        """
        import casadi as ca
        acting = x[2] if self.lagged else command
        out = [d_rate * ca.sin(x[1]), -eta2_gain * (acting + dist) - turning]
        if self.lagged:
            out.append((command - x[2]) / self.roll_lag)
        if self.command_state:
            out.append(0.0)          # the last command, held (replaced at the interval's end)
        return ca.vertcat(*out)

    def max_step_ratio(self, h, first=False):
        """
        Return the largest command step [abar] over ``h`` [s]: rate_limit h / tan(psi_max).

        ``first``: the step of the first interval's command from the last one sent, made
        over ``command_period`` (when set and shorter than ``h``).
        """
        if first and 0.0 < self.command_period < h:
            h = self.command_period
        return self.rate_limit * h / math.tan(self.psi_max)

    # -- the initial state ---------------------------------------------------------------

    def delayed_segments(self, history, now):
        """
        Return [(roll [rad], duration [s])]: the commands acting over (now, now + dead_time].

        ``history`` a :class:`kite_mpc.estimator.CommandHistory` of the commands as sent
        (time sent); what acts at ``now + s`` was sent at ``now + s - dead_time``.
        """
        if not self.dead_time > 0.0:
            return []
        return history.segments(now - self.dead_time, now)

    def actual_roll(self, was, since, now, history):
        """
        Return the actual roll [rad] at ``now``, from ``was`` at ``since`` (times in s).

        The sent commands (``history``), delayed by the dead time, through the first-order
        lag (none: the delayed command itself).
        """
        segments = history.segments(since - self.dead_time, now - self.dead_time)
        psi = float(was)
        for roll, duration in segments:
            psi = roll if not self.lagged else roll + (psi - roll) * math.exp(
                -duration / self.roll_lag)
        return psi


def positions_ahead(length, s_q, speeds, step, start=0.0):
    """
    Return the arc lengths [m] of the midpoints of the N = len(``speeds``) intervals.

    The kite is taken along a path of ``length`` [m] from Q (arc length ``s_q`` [m]) at
    ``speeds`` [m/s] (each interval's) over intervals of ``step`` [s] after ``start`` [s]
    (the dead time, at the first interval's speed).
    """
    speeds = np.asarray(speeds, dtype=float)
    each = speeds * step
    flown = np.cumsum(each)
    flown -= 0.5 * each
    flown += s_q + speeds[0] * start
    return np.mod(flown, length)


def gravity_profile(path, s_q, speeds, step, gravity, start=0.0):
    """
    Return (g_sin, g_cos) [m/s^2], (N,) each: g cos(beta) sin / cos(chi) ahead on the path.

    At the midpoint of each of the N = len(``speeds``) intervals of ``step`` [s] after
    ``start`` [s] (the dead time), the kite is taken along the path from Q (arc length
    ``s_q`` [m]) at ``speeds`` [m/s] (each interval's speed); beta and chi are the path's
    elevation and heading there (the kite flies them up to its cross-track offset and
    eta2, which the model adds).
    """
    s = positions_ahead(path.length, s_q, speeds, step, start)
    _, beta = path.point(s)
    chi = path.heading(s)
    scale = gravity * np.cos(beta)
    return scale * np.sin(chi), scale * np.cos(chi)


def residual_profile(learner, path, s_q, speeds, step, lift_bound, start=0.0):
    """
    Return the learned residual [m/s^2] of each of the N = len(``speeds``) intervals.

    At the midpoints :func:`positions_ahead` gives (from Q, ``s_q`` [m], after ``start``
    [s]: the state's age and the dead time), clipped to the learner's share of
    ``lift_bound`` abar [m/s^2]; zeros while the correction does not apply.
    """
    s = positions_ahead(path.length, s_q, speeds, step, start)
    return np.asarray(learner.residual_at(s, lift_bound), dtype=float)


def learned_speeds(learner, path, s_q, speed, intervals, step, start=0.0):
    """
    Return the speeds [m/s] of the horizon's intervals from the learned speed profile.

    The measured ``speed`` [m/s] times the learned v(s_k) / v(s_Q) (clipped to [0.5, 2]),
    blended with the held speed by the learner's ``speed_weight(s_k)`` (the learned speed
    only where it predicted the measured speed better than the held one did), two passes
    (the positions depend on the speeds), from where x0 is (``start`` [s] after Q); None
    while the learner has no covered profile (the speed held, or the speed model's: the
    caller's choice).
    """
    here = learner.speed_at(s_q)
    here = float(here[0]) if here is not None else math.nan
    if not here > 0.0:
        return None
    speeds = np.full(intervals, float(speed))
    for _ in range(2):
        learned, weight = learner.speed_and_weight(
            positions_ahead(path.length, s_q, speeds, step, start))
        ratio = np.clip(learned / here, 0.5, 2.0)
        # only where it predicted better than the held speed (ResidualLearner.speed_weight)
        speeds = float(speed) * (1.0 + weight * (ratio - 1.0))
    return speeds
