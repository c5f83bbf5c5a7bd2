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
The four controllers compared by the evaluation, behind one interface.

Each adapter takes an :class:`Observation` (the path coordinates the guidance law
computed from the measurement, plus the measurement itself) and returns a
:class:`Decision` (the roll command and how it came about):

* ``guidance``: the guidance law K_GL of Silva et al. (2019), eq. (7).
* ``mpc``: :class:`kite_mpc.mpc.MpcController` on top of K_GL with the Lyapunov cost
  (eqs. 12-15, the paper). Every MPC adapter flies the configured ``MpcParams.mode``
  (shipped: 'auto', the MPC under the model-mismatch monitor).
* ``mpc_quadratic``: the same MPC with the quadratic tracking cost.
* ``mpc_strict``: the same MPC with the strict Lyapunov pair (G = V_eps, L = -dV_eps/dt
  along K_GL, notes §5; ``MpcParams.cost_epsilon``).
* ``fixed_l1``: the original Park, Deyst and How (2004) guidance. ``L1`` is fixed and
  the reference point R is where the circle of radius L1 around the kite meets the
  path ahead; ``a_s = 2 v^2 / L1 sin(eta)`` (eq. 2 with that eta), saturated by eq. (1).
  The circle meets the path only while ``|d| <= L1``. Beyond that the law has no
  reference point; this adapter then flies wings level (roll 0, reason
  ``'no_reference'``) and the kite is captured again only if its heading happens to
  bring it back within L1 of the path. That is the failure the paper's section 2.3
  refers to ("would require that d < L1 to function properly"), shown by the
  domain-of-attraction map.
"""

from dataclasses import dataclass, replace
import logging
import math
import time as _time

import numpy as np

from kite_mpc import speed_profile
from kite_mpc.local_model import roll_from_accel, wrap_angle
from kite_mpc.mpc_inputs import OnPath
from kite_mpc.path import local_basis, to_cartesian
from kite_mpc.residual import PROFILE_ERRORS

NAMES = ('guidance', 'mpc', 'mpc_quadratic', 'mpc_strict', 'fixed_l1')
#: the MPC adapters and the cost each uses
MPC_COSTS = {'mpc': 'lyapunov', 'mpc_quadratic': 'quadratic', 'mpc_strict': 'strict_lyapunov'}


@dataclass(frozen=True)
class Observation:
    """What a controller sees at one tick."""

    d: float                 # [m] signed cross-track distance (left of the path > 0)
    eta2: float              # [rad] heading error to the path tangent
    speed: float             # [m/s] kite speed
    lift: float              # [N] lift force at that speed
    k_gl: float              # [rad] guidance-law roll K_GL (eq. 7)
    eta: float = math.nan    # [rad] angle from L1 to the velocity (section 2.3)
    curvature: float = 0.0   # [1/m] geodesic curvature of the path at Q, > 0 turning left
    a_s: float = math.nan    # [m/s^2] the guidance law's lateral acceleration (eq. 11),
    #                          K_GL before eq. (7); NaN: unknown (the MPC uses its model's)
    s_q: float = math.nan    # [m] arc length of Q on the path
    path: object = None      # [-] the SpherePath (for a curvature profile; None: unknown)
    valid: bool = True       # [-] the guidance law had a valid solution
    reason: str = ''         # [-] why not, if not valid
    geometry: object = None  # [-] PathGeometry of the kite and path (None: use the
    #                          straight-path local geometry for the fixed-L1 law)
    accel_bias: float = math.nan  # [m/s^2] the estimator's lateral acceleration bias
    #                          (> 0 turns right; NaN: no estimate)


@dataclass(frozen=True)
class Decision:
    """The command of one tick and how it came about."""

    roll: float                            # [rad] roll command sent to the kite
    law: str                               # [-] 'guidance', 'mpc' or 'fixed_l1'
    reason: str = ''                       # [-] why the controller's own law did not go out
    solve_time: float = math.nan           # [s] optimizer wall time
    step_time: float = math.nan            # [s] whole controller step wall time
    objective: float = math.nan            # [-] OCP objective of the MPC solution
    baseline_objective: float = math.nan   # [-] OCP objective of the u = 0 rollout


class GuidanceController:
    """The guidance law K_GL (eq. 7): the roll the guidance law computed."""

    name = 'guidance'
    uses_mpc = False

    def reset(self):
        """Forget nothing: K_GL is static."""

    def close(self):
        """Release nothing."""

    def command(self, obs):
        """Return K_GL."""
        reason = '' if obs.valid else (obs.reason or 'guidance_invalid')
        return Decision(roll=float(obs.k_gl), law='guidance', reason=reason)


#: how the MPC's budget is judged: 'wall_clock' (the tick's deadline, as the mpc node:
#: results depend on the machine and its load) or 'deterministic' (no deadline; the
#: solver's iteration cap mpc.max_iterations alone ends a solve: the same commands on
#: any machine, the default of campaigns)
BUDGET_MODES = ('wall_clock', 'deterministic')


def tick_budget(mode, budget):
    """Return the budget [s] an adapter passes per step in ``mode``: None if deterministic."""
    if mode not in BUDGET_MODES:
        raise ValueError(f'unknown budget mode {mode!r}; choose from {", ".join(BUDGET_MODES)}')
    return None if mode == 'deterministic' else float(budget)


#: how the MPC adapter gives the path's curvature to the OCP
CURVATURE_MODELS = ('point', 'profile', 'straight')


class MpcAdapter:
    """
    :class:`kite_mpc.mpc.MpcController` with a tick budget; K_GL when guidance is invalid.

    Each step passes the guidance law's a_s (so that u = 0 at x0 is the K_GL the law
    published) and the path's curvature, by ``curvature_model``:

    * ``'point'``: the curvature at Q held over the horizon (what the guidance topic
      carries; the default, as in the ROS mpc node);
    * ``'profile'``: the curvature sampled at the midpoints of the shooting intervals,
      at arc lengths ``s_Q + v (k + 1/2) h`` ahead (needs ``obs.path`` and ``obs.s_q``;
      falls back to 'point' without them);
    * ``'straight'``: the paper's straight-path model (curvature 0, no a_s: the MPC's
      u = 0 is the straight-path K_GL, not the law that flies).
    """

    uses_mpc = True

    def __init__(self, name, mpc_params, kite, lookahead, sample_period, budget,
                 curvature_model='point'):
        """
        Build the MPC (``mpc_params`` a MpcParams, ``budget`` [s] per step).

        ``budget`` None is the deterministic budget mode (:data:`BUDGET_MODES`): no
        deadline, the solver capped at ``mpc.max_iterations`` decides alone. How the step
        waits then decides nothing, so it blocks instead of polling (``spin_wait`` 0) and
        the native worker sleeps between steps (``wake_ahead`` off): the same commands, no
        core spent waiting (a 10 s eight_paper run: 1.9 s -> 0.4 s wall here).
        """
        from kite_mpc.mpc import MpcController  # casadi is imported only when needed
        if curvature_model not in CURVATURE_MODELS:
            raise ValueError(f'curvature_model must be one of {CURVATURE_MODELS}')
        if budget is None:       # latency settings of the real-time loop: nothing to wait for
            mpc_params = replace(mpc_params, spin_wait=0.0, wake_ahead=False)
        self.name = name
        self.params = mpc_params
        self.budget = None if budget is None else float(budget)
        self.curvature_model = curvature_model
        self._mpc = MpcController(mpc_params, kite, lookahead, sample_period)
        self._period = float(sample_period)
        self._ticks = 0          # the state's stamp: one new measurement per tick (k delta)
        n = self._mpc.intervals
        self._ahead = (np.arange(n) + 0.5) * self._mpc.ocp.step   # [s] interval midpoints

    @property
    def learner(self):
        """Return the MPC's residual learner of kite_mpc.residual (None: learning off)."""
        return self._mpc.learner

    def reset(self):
        """
        Drop the warm start, the model monitor's verdict and what was learned (a new run).

        With ``learning.file`` set the run starts from that saved profile, as the mpc node's
        does (``MpcController.load_learned``); none there yet, or not one of this learner's:
        from scratch, with a WARN.
        """
        self._mpc.reset(monitor=True)
        self._ticks = 0
        learner = self._mpc.learner
        if learner is None:
            return
        learner.reset()
        path = learner.params.file
        if path:
            try:
                self._mpc.load_learned(path)
            except PROFILE_ERRORS as exc:
                logging.getLogger(__name__).warning(
                    f'learning.file {path} not loaded ({exc}): learning from scratch')

    def close(self):
        """Release the solver."""
        self._mpc.close()

    def command_sent(self, roll, overridden=False):
        """Tell the MPC the roll [rad] that went out (kite_mpc.command_output)."""
        self._mpc.command_sent(roll, overridden)

    def command(self, obs):
        """Run one MPC step on (d, eta2); K_GL goes out if the guidance law is invalid."""
        if not obs.valid:
            return Decision(roll=float(obs.k_gl), law='guidance',
                            reason=obs.reason or 'guidance_invalid')
        start = _time.perf_counter()
        stamp = self._ticks * self._period      # the simulation measures every tick
        self._ticks += 1
        if self.curvature_model == 'straight':
            r = self._mpc.step(obs.d, obs.eta2, obs.speed, obs.lift, self.budget)
        else:
            a_s = float(obs.a_s)
            bias = float(obs.accel_bias)
            on_path = OnPath(obs.path, obs.s_q, stamp=stamp, curvature=obs.curvature) \
                if obs.path is not None else None
            r = self._mpc.step(obs.d, obs.eta2, obs.speed, obs.lift, self.budget,
                               curvature=self._curvature(obs),
                               guidance_accel=a_s if math.isfinite(a_s) else None,
                               speed_ahead=speed_profile.for_controller(
                                   self._mpc, obs.path, obs.s_q, obs.speed),
                               accel_bias=bias if math.isfinite(bias) else None,
                               on_path=on_path)
        wall = _time.perf_counter() - start
        reason = '' if r.reason is None else getattr(r.reason, 'value', str(r.reason))
        step = getattr(r, 'step_time', math.nan)
        return Decision(roll=float(r.roll), law=str(r.law), reason=reason,
                        solve_time=float(r.solve_time),
                        step_time=float(step if step is not None and math.isfinite(step)
                                        else wall),
                        objective=float(r.objective),
                        baseline_objective=float(r.baseline_objective))

    def _curvature(self, obs):
        """Return the curvature [1/m] at Q, or its profile along the horizon."""
        if (self.curvature_model == 'profile' and obs.path is not None
                and math.isfinite(obs.s_q)):
            s = np.mod(obs.s_q + obs.speed * self._ahead, obs.path.length)
            return np.asarray(obs.path.curvature(s), dtype=float)
        return float(obs.curvature)


def fixed_l1_eta_straight(d, eta2, l1):
    """
    Return eta to the fixed-L1 reference point on a straight path, NaN if |d| > L1.

    R lies sqrt(L1^2 - d^2) ahead of Q on the path, so the line of sight from the kite
    makes the angle -asin(d / L1) with the tangent and eta = eta2 + asin(d / L1)
    (Park et al. 2004; the L0 law's eta = eta2 + atan(d / L0) in the same geometry).
    """
    if abs(d) > l1:
        return math.nan
    return float(wrap_angle(eta2 + math.asin(d / l1)))


def _tangential(x, k):
    """Return the unit component of x in the tangent plane at the unit vector k."""
    t = x - np.dot(x, k) * k
    n = np.linalg.norm(t)
    return t / n if n > 0.0 else t


def _signed_angle(a, b, k):
    """Return the angle from a to b in the tangent plane at k, > 0 counter-clockwise (left)."""
    return float(np.arctan2(np.dot(np.cross(a, b), k), np.dot(a, b)))


@dataclass(frozen=True)
class PathGeometry:
    """The kite relative to the real path, for laws that need more than (d, eta2)."""

    path: object          # [-] kite_mpc.path.SpherePath
    k: np.ndarray         # [-] unit position of the kite (ground frame)
    velocity: np.ndarray  # [m/s] velocity of the kite (ground frame, tangent at k)
    s_q: float            # [m] arc length of the closest point Q
    d: float              # [m] signed cross-track distance

    @classmethod
    def from_measurement(cls, path, meas, s_q, d):
        """Build it from a KiteMeasurement and the guidance law's Q and d."""
        r = path.radius
        east, north, _ = local_basis(meas.phi, meas.beta)
        vel = east * (r * math.cos(meas.beta) * meas.phi_dot) + north * (r * meas.beta_dot)
        return cls(path, to_cartesian(meas.phi, meas.beta), vel, float(s_q), float(d))

    def _distance(self, s):
        """Return the geodesic distance [m] from the kite to the path points at s."""
        p = self.path.point_xyz(s)
        return self.path.radius * np.arctan2(np.linalg.norm(np.cross(p, self.k), axis=-1),
                                             p @ self.k)

    def reference_point(self, l1, refinements=2, points=64):
        """
        Return the arc length of R: the first path point ahead of Q at distance l1 [m].

        Distances are geodesic on the sphere. NaN when there is none, i.e. when the
        circle of radius l1 around the kite does not meet the path ahead: |d| > l1,
        or the path stays inside the circle for the whole search span (a full loop).
        The first sample beyond l1 is bracketed on a coarse grid, the bracket is
        resampled ``refinements`` times and the crossing interpolated linearly.
        """
        if abs(self.d) > l1:
            return math.nan
        span = min(self.path.length, 4.0 * l1 + 2.0 * abs(self.d))
        s = self.s_q + np.linspace(0.0, span, points + 1)
        for level in range(refinements + 1):
            dist = self._distance(s)
            beyond = np.nonzero(dist >= l1)[0]
            if beyond.size == 0:
                return math.nan
            j = int(beyond[0])
            if j == 0:
                return float(s[0])
            if level < refinements:
                s = np.linspace(s[j - 1], s[j], points + 1)
        w = (l1 - dist[j - 1]) / (dist[j] - dist[j - 1])
        return float(s[j - 1] + w * (s[j] - s[j - 1]))

    def fixed_l1_eta(self, l1):
        """Return eta [rad] from the kite-to-R direction to the velocity, NaN without R."""
        s_r = self.reference_point(l1)
        if not math.isfinite(s_r):
            return math.nan
        los = _tangential(self.path.point_xyz(s_r), self.k)
        return _signed_angle(los, self.velocity, self.k)


class FixedL1Controller:
    """Park-Deyst-How guidance with a fixed L1 [m]; wings level where |d| > L1."""

    name = 'fixed_l1'
    uses_mpc = False
    needs_geometry = True

    def __init__(self, kite, l1):
        """Use kite data ``kite`` (KiteParams) and the fixed look-ahead ``l1`` [m]."""
        self.kite = kite
        self.l1 = float(l1)

    def reset(self):
        """Forget nothing: the law is static."""

    def close(self):
        """Release nothing."""

    def command(self, obs):
        """Return 2 v^2 / L1 sin(eta) as a roll (eqs. 1, 2), or 0 with no reference point."""
        if not obs.valid:
            return Decision(roll=0.0, law='fixed_l1', reason=obs.reason or 'guidance_invalid')
        if obs.geometry is None:
            eta = fixed_l1_eta_straight(obs.d, obs.eta2, self.l1)
        else:
            eta = obs.geometry.fixed_l1_eta(self.l1)
        if not math.isfinite(eta):
            return Decision(roll=0.0, law='fixed_l1', reason='no_reference')
        accel = 2.0 * obs.speed ** 2 / self.l1 * math.sin(eta)
        roll = roll_from_accel(accel, obs.lift, self.kite.mass, self.kite.psi_max)
        return Decision(roll=float(np.asarray(roll)), law='fixed_l1')


def make_controller(name, kite, lookahead, sample_period, budget, mpc_params=None,
                    fixed_l1=None, curvature_model='point'):
    """
    Return the adapter called ``name`` (one of :data:`NAMES`).

    ``mpc_params`` (MpcParams, default: its defaults) is used with the cost of
    :data:`MPC_COSTS` ('lyapunov' for 'mpc', 'quadratic' for 'mpc_quadratic',
    'strict_lyapunov' for 'mpc_strict'); ``fixed_l1`` [m] defaults to L0; ``budget`` [s]
    per tick, None: no deadline (:func:`tick_budget`).
    """
    if name == 'guidance':
        return GuidanceController()
    if name == 'fixed_l1':
        return FixedL1Controller(kite, lookahead if fixed_l1 is None else fixed_l1)
    if name in MPC_COSTS:
        if mpc_params is None:
            from kite_mpc.mpc import MpcParams
            mpc_params = MpcParams()
        return MpcAdapter(name, replace(mpc_params, cost=MPC_COSTS[name]), kite, lookahead,
                          sample_period, budget, curvature_model)
    raise ValueError(f'unknown controller {name!r}; choose from {", ".join(NAMES)}')
