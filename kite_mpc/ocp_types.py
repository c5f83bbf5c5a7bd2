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
What passes to and from the OCP (:mod:`kite_mpc.ocp`), and the solvers and costs it knows.

A request, a solver's raw answer and the exact rollout that judges it.

Plain data (numpy), no CasADi: :mod:`kite_mpc.mpc_params` checks its choices against these
names without building anything.
"""

from dataclasses import dataclass

import numpy as np

SOLVERS = ('fatrop', 'ipopt', 'sqpmethod')
COSTS = ('lyapunov', 'quadratic', 'strict_lyapunov')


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
