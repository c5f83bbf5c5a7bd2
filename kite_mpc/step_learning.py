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
The learning side of an MPC step (issue 38): its sample, and the profiles it predicts with.

:class:`StepLearning` is what :meth:`kite_mpc.mpc.MpcController.step` does with its
learner (:mod:`kite_mpc.residual`).  The step notes its state (:meth:`StepLearning.prepare`)
and takes the sample (:meth:`StepLearning.take`: the :class:`LearningFeed`, the least
squares, the speed check, and the weights the next step reads, solved) while its worker
solves, as the u = 0 rollout is computed meanwhile: on two cores that Python runs beside
the solve instead of before it.  So a step predicts with the profiles of the samples
before its own (one sample in a memory of ``learning.memory``, 90 s shipped); a step that
does not solve takes its sample before it returns.
"""

import math

import numpy as np

from kite_mpc import local_model as lm
from kite_mpc.residual import MAX_GAP


class LearningFeed:
    """
    Feeds a :class:`ResidualLearner` each new state with the known terms of its period.

    The known terms of the time between the last state and this one: the roll commands
    that acted over it (those sent one dead time earlier, from the commands as sent:
    ``history``, a :class:`kite_mpc.estimator.CommandHistory`; through the lag model's
    first-order lag when it has one), gravity (``mpc.gravity``) and the estimator's bias
    (``mpc.disturbance``) at Q, and the path frame's turning kappa s' at Q.  The one feed
    of :class:`kite_mpc.mpc.MpcController` (its step) and of the offline ``learn``.
    """

    def __init__(self, learner, model, kite):
        self.learner = learner
        self.model = model          # kite_mpc.prediction_model.PredictionModel
        self.kite = kite            # kite_mpc.local_model.KiteParams
        self.reset()

    def reset(self):
        """Forget the last state (and the lag model's actual roll)."""
        self._last = None           # (stamp [s], time on the command clock [s], roll [rad])

    def observe(self, stamp, when, history, path, s_q, d, eta2, speed, lift, curvature,
                accel_bias=None):
        """
        Feed one state; return the learner's verdict (never raises on bad input).

        ``stamp`` [s] the state's stamp (its clock); ``when`` [s] the state's time on the
        clock of ``history`` (the controller's: the step's time less the state's age and
        the link delay, as x0 takes it); ``path`` the path (length, point, heading) with
        Q at ``s_q`` [m]; (d [m], eta2 [rad], speed [m/s], lift [N]); ``curvature``
        [1/m] at Q; ``accel_bias`` [m/s^2] the estimator's (None: none).
        """
        learner, model, kite = self.learner, self.model, self.kite
        try:
            stamp, when, s_q = float(stamp), float(when), float(s_q)
            d, eta2, speed, lift, curvature = (float(x) for x in (d, eta2, speed, lift,
                                                                  curvature))
            last = self._last
            if last is not None and stamp == last[0]:
                return 'repeated'                    # not a period flown: nothing to learn
            elapsed = stamp - last[0] if last is not None else self.learner.sample_period
            if not 0.0 < elapsed <= MAX_GAP * self.learner.sample_period:
                last, elapsed = None, self.learner.sample_period
            dead = model.dead_time
            if model.lagged:    # the actual roll through the lag: trapezoid over the period
                was = last[2] if last is not None else history.held(when - elapsed - dead)
                psi = model.actual_roll(was, when - elapsed, when, history)
                accel = 0.5 * sum(float(lm.accel_from_roll(r, lift, kite.mass, kite.psi_max))
                                  for r in (was, psi))
            else:               # the commands sent one dead time earlier, as they acted
                psi = math.nan
                accel = sum(float(lm.accel_from_roll(roll, lift, kite.mass, kite.psi_max))
                            * span for roll, span in history.segments(
                                when - elapsed - dead, when - dead)) / elapsed
            self._last = (stamp, when, psi)
            dist = 0.0
            if model.gravity > 0.0 and math.isfinite(s_q):
                _, beta = path.point(s_q)
                chi = float(path.heading(s_q)) - eta2
                dist += model.gravity * math.cos(float(beta)) * math.sin(chi)
            if model.disturbance and accel_bias is not None and math.isfinite(accel_bias):
                dist += float(accel_bias)
            turn = float(lm.frenet_turn_rate(d, eta2, speed, curvature))
            abar = float(lm.accel_bound(lift, kite.mass, kite.psi_max))
            return learner.observe(stamp, s_q, d, eta2, speed, (accel + dist) / speed, turn,
                                   abar, float(path.length))
        except (TypeError, ValueError, ZeroDivisionError, OverflowError, AttributeError):
            learner.restart()
            self._last = None
            return 'non_finite'


class StepLearning:
    """A controller's learner and its feed, given one sample a step."""

    def __init__(self, learner, model, kite):
        self.learner = learner          # kite_mpc.residual.ResidualLearner
        self.feed = LearningFeed(learner, model, kite)
        self.verdict = None             # the learner's verdict of the last step's sample
        self._pending = None

    def reset(self):
        """Forget the last state (the profile stays) and a sample not yet taken."""
        self.feed.reset()
        self._pending = None

    def prepare(self, on_path, when, history, d, eta2, speed, lift, accel_bias):
        """
        Note this step's state for :meth:`take` (its verdict 'no_stamp' without a stamp).

        ``on_path`` the step's :class:`~kite_mpc.mpc_inputs.OnPath`; ``when`` [s] the
        state's time on the clock of ``history`` (the step's less the state's age, as x0
        takes it); ``history`` the commands sent (read when the sample is taken: before
        this step's command is added).
        """
        self.verdict = None
        stamp = float(on_path.stamp)
        if not math.isfinite(stamp):
            self._pending = None
            self.verdict = 'no_stamp'
            return
        self._pending = (stamp, when, history, on_path, d, eta2, speed, lift, accel_bias)

    def take(self):
        """Take the sample :meth:`prepare` noted (once), and solve what the next step reads."""
        pending, self._pending = self._pending, None
        if pending is None:
            return
        stamp, when, history, on_path, d, eta2, speed, lift, accel_bias = pending
        path, s_q = on_path.path, float(on_path.s_q)
        kappa = float(on_path.curvature)
        if not math.isfinite(kappa):
            kappa = float(np.asarray(path.curvature(s_q)).reshape(-1)[0])
        self.verdict = self.feed.observe(stamp, when, history, path, s_q, d, eta2, speed,
                                         lift, kappa, accel_bias)
        self.learner.prime()
