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
Delay compensation (issue 17 item 3): the state predicted to when the command will act.

A command computed from a state sampled at t reaches the kite at t + delay; until then the
command in effect keeps flying it.  :func:`predict_measurement` integrates the plant's
kinematics on the sphere (``estimator.predict_state``, the EKF's model) over the delay with
that command held and the speed constant.  The roll follows the command at once, or with
the first-order lag ``roll_time_constant`` from the actual roll when that is known (an
estimate).

Who predicts over which delay (issue 39 item 2; docs/design.md, "Who predicts over the
delays"): :class:`DelayedGuidance` gives the guidance law's output at the state itself
(d, eta, eta2, s_q, curvature, a_s, ...: what the MPC's x0 starts from; the MPC predicts
it over its own ``mpc.dead_time``, age and link delay) with only K_GL (``roll``) taken at
the state predicted over ``guidance.command_delay``: the command K_GL sends when it flies
(``mpc.mode`` guidance, the MPC's fallback, the stale hold).  Each delay is so
compensated once on each law's path.  Pure numpy, no ROS.
"""

from dataclasses import replace
import math

import numpy as np

from kite_mpc.estimator import predict_state
from kite_mpc.guidance import GuidanceLaw
from kite_mpc.plant import KiteMeasurement


def predict_measurement(meas, command, delay, kite, radius, roll=None, roll_time_constant=0.0,
                        substeps=2):
    """
    Return the KiteMeasurement ``delay`` [s] after ``meas`` with roll ``command`` [rad] held.

    ``kite``: KiteParams (lift, mass, psi_max); ``radius`` [m]: the tether length;
    ``roll`` [rad]: the actual roll now (None or NaN: the command's); ``substeps``: RK4
    steps.  ``delay`` <= 0, a non-finite input or a kite below 0.1 m/s return ``meas``
    unchanged.
    """
    r = float(radius)
    values = (meas.phi, meas.beta, meas.phi_dot, meas.beta_dot, command, delay)
    if not (delay > 0.0 and all(math.isfinite(float(x)) for x in values)):
        return meas
    phi, beta = float(meas.phi), float(meas.beta)
    ve, vn = r * math.cos(beta) * float(meas.phi_dot), r * float(meas.beta_dot)
    v = math.hypot(ve, vn)
    if v < 0.1:
        return meas
    psi_max = kite.psi_max
    command = min(psi_max, max(-psi_max, float(command)))
    tau = float(roll_time_constant)
    psi = float(roll) if (roll is not None and tau > 0.0 and math.isfinite(roll)) else command
    x = predict_state(np.array([phi, beta, math.atan2(ve, vn), v, psi]), command,
                      float(delay), kite, r, tau, int(substeps))
    phi, beta, chi, _, psi = (float(a) for a in x)
    phi = (phi + math.pi) % (2.0 * math.pi) - math.pi
    return KiteMeasurement(phi=phi, beta=beta, phi_dot=v * math.sin(chi) / (r * math.cos(beta)),
                           beta_dot=v * math.cos(chi) / r, speed=v, heading=chi, roll=psi,
                           time=float(meas.time) + float(delay), at_edge=meas.at_edge)


class DelayedGuidance:
    """
    The guidance law at a state, with K_GL at that state predicted over the command delay.

    ``law`` answers the state itself (the MPC's input); ``ahead`` (its own path tracker:
    the predicted kite is elsewhere on the path) answers the state predicted over
    ``params.command_delay`` [s] with the newest command held (:func:`predict_measurement`),
    and its K_GL replaces the output's ``roll``.  With no delay, or where the predicted
    state has no valid output, the output is the law's at the state, unchanged.
    """

    def __init__(self, path, kite, params, radius):
        """Bind both laws to ``path``, ``kite``, GuidanceParams ``params``, tether ``radius``."""
        self.law = GuidanceLaw(path, kite, params, radius)
        self.ahead = GuidanceLaw(path, kite, params, radius)
        self.kite = kite
        self.radius = float(radius)
        self.delay = float(getattr(params, 'command_delay', 0.0))

    def reset(self):
        """Forget both trackers' previous closest points (the kite may be anywhere)."""
        self.law.reset()
        self.ahead.reset()

    def compute(self, meas, command, roll=None, roll_time_constant=0.0):
        """
        Return the GuidanceOutput at KiteMeasurement ``meas``, K_GL predicted over the delay.

        ``command`` [rad]: the newest roll command sent (held over the delay); ``roll``
        [rad] and ``roll_time_constant`` [s]: the actual roll and its lag when estimated.
        """
        out = self.law.compute(meas.phi, meas.beta, meas.phi_dot, meas.beta_dot)
        if not (self.delay > 0.0 and out.valid):
            return out
        a = predict_measurement(meas, command, self.delay, self.kite, self.radius, roll=roll,
                                roll_time_constant=roll_time_constant)
        ahead = self.ahead.compute(a.phi, a.beta, a.phi_dot, a.beta_dot)
        return replace(out, roll=ahead.roll) if ahead.valid else out
