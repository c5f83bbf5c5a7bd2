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
A plant that is not the model: a point-mass kite on a rigid tether, driven by forces.

``plant.fidelity: dynamic`` (issue 23 item 1). The package's other plant
(:class:`kite_mpc.plant.KitePlant`) flies the very kinematics the OCP, the guidance law
and the EKF use (speed from Loyd's formula, turn rate = lift sin(psi) / (m v)); here the
speed, the turn rate and the tether tension are outcomes of the forces, as in the
published point-mass models of airborne wind energy: Loyd (1980), Houska & Diehl (2007,
"Optimal control for power generating kites", ECC), Fagiano, Milanese & Piga (2010,
"High-altitude wind power generation", IEEE Trans. Energy Convers. 25(1)), Erhard &
Strauch (2013, "Control of towing kites for seagoing vessels", IEEE TCST 21(5)), Fechner
et al. (2015, "Dynamic model of a pumping kite power system", Renewable Energy 83; the
one-point model KPS3 of KiteModels.jl).

Frames (:mod:`kite_mpc.sphere`): ground x downwind, y left, z up; the kite at
``p = r n`` with ``n = (cb cp, cb sp, sb)`` (c/s: cos/sin of beta and phi), local
east e = e_phi, north N = e_beta, outward normal n. Vectors below are written in the
local basis (e, N, n).

State ``(phi, beta, v_e, v_n, psi)``: position, the tangential velocity's east and north
components [m/s] and the actual roll psi [rad] (positive turns RIGHT, as in
:mod:`kite_mpc.local_model` eq. (1)); besides it the actuator's dead-time buffer, the
gust g and the sensor bias b.

Equations (one per line, numbered as in the code):

(D1) wind at height h = r sin(beta), power-law shear (IEC 61400-1 normal wind profile)
     with turbulence g (Ornstein-Uhlenbeck, as the realistic plant's gusts)::

         W = v_w (1 + g) (h / h_ref)^alpha,     w = W x_hat = W (-sp, -sb cp, cb cp)

(D2) kite velocity: tangential plus the radial reel-out speed v_r = f v_w (constant
     winch speed; the radius itself is held at r, as Fagiano et al. 2010 and Erhard &
     Strauch 2013 do)::

         v_k = (v_e, v_n, v_r)

(D3) apparent wind ``v_a = w - v_k = (a_e, a_n, a_r)``, |v_a|, tangential part
     ``a_t = sqrt(a_e^2 + a_n^2)``.
(D4) lift direction at zero roll: the tether direction n without its part along v_a
     (the wing's plane contains the tether; Fagiano et al. 2010 eq. 4, Fechner 2015)
     ``e_L0 = (-a_r a_e, -a_r a_n, a_t^2) / (|v_a| a_t)``; the roll tilts it about v_a
     towards the kite's right ``e_y = e_L0 x e_a = (-a_n, a_e, 0) / a_t``::

         F_L = 1/2 rho A C_L |v_a|^2 (cos(psi) e_L0 + sin(psi) e_y)

(D5) drag along the apparent wind, the tether's drag lumped at the kite (a tether whose
     speed grows linearly from the ground to the kite: Houska & Diehl 2007, Argatov et
     al. 2009, Fechner 2015 use the same r d_t / 4 equivalent area)::

         F_D = 1/2 rho (A C_D + C_D,t d_t r / 4) |v_a| v_a

(D6) gravity of the kite and of half the tether (the usual lumping: Fagiano et al. 2010,
     Fechner 2015 KPS3 with one segment), ``m_t = rho_t pi d_t^2 / 4 r``; the inertia
     of the kite and a third of the tether. Both are what a straight rigid tether
     turning about the ground station gives: its potential energy m_t g h / 2 and its
     kinetic energy (m_t / 3) v^2 / 2 (a rod about its end), so energy is conserved::

         m_g = m_k + m_t / 2,   m_i = m_k + m_t / 3,   F_G = -m_g g (0, cb, sb)

(D7) motion on the sphere (Lagrange's equations of a point mass at fixed radius, in the
     components of the tangential velocity; Fagiano et al. 2010 eq. 1 with
     theta = pi/2 - beta)::

         phi_dot  = v_e / (r cb)
         beta_dot = v_n / r
         v_e_dot  = F_e / m_i + tan(beta) v_e v_n / r
         v_n_dot  = F_n / m_i - tan(beta) v_e^2 / r

     With F = 0 this is the great circle of :func:`kite_mpc.plant.kinematics`
     (chi_dot = (v / r) tan(beta) sin(chi)); a lateral force F_y turns the velocity at
     F_y / (m_i v): the package's model (turn radius m / (1/2 rho A C_L sin psi) when the
     lift is the only force) is the limit of no drag, no gravity and no wind.
(D8) the tether is the constraint: its tension T (pulling the kite towards the ground
     station) is what keeps the kite on the sphere, the radial force balance::

         T = F_r + m_i (v_e^2 + v_n^2) / r      (F_r: outward part of F_L + F_D + F_G)

     T < 0 would need a pushing tether: ``slack`` is flagged in the measurement and
     ``slack_seen`` after any advance() that ended slack (the simulation keeps the
     constraint, so what follows a slack tether is not physical).
(D9) actuator (roll): the command reaches the kite after the dead time T_d (a buffer of
     the commands sent), then a first-order lag tau with a rate limit (Erhard & Strauch
     2013 model the steering actuator as a lag with dead time)::

         psi_dot = clip((u(t - T_d) - psi) / tau, -psi_dot_max, psi_dot_max)

(D10) sensor: the measured position is the true one plus white noise (std sigma_p per
      axis) plus a slowly wandering bias b (east, north; Ornstein-Uhlenbeck with std
      sigma_b and correlation time tau_b: GNSS errors correlated over minutes), the
      velocity plus white noise (std sigma_v per axis).

Integration: fixed-step RK4 (roll command and gust held over a step, at most
``step_size``); the gust and the bias step on the grid of simulated time ``k step_size``
(``plant.grid_steps``: one seed, the same gusts however ``advance`` is called). One
kite is integrated with float math (about 70 us a step), an array of kites
(``reset(phi=array, ...)``) with numpy, from the same expressions.

Stops: a kite that reaches the ground (beta < ``min_elevation``) or whose state becomes
non-finite raises :class:`kite_mpc.plant.PlantFailure` with the reason; near the zenith
beta is clamped to ``max_elevation`` (the chart's singularity) and ``at_edge`` set, as
the kinematic plant does.
"""

from collections import deque
import math

import numpy as np

from kite_mpc.plant import grid_steps, KiteMeasurement, PlantFailure, reset_state

#: [m/s] a_t below this is taken as this in (D4): the apparent wind exactly along the
#: tether leaves the lift's direction undefined (a numerical guard, not physics)
_A_T_FLOOR = 1e-9


class _Scalar:
    """The elementary functions for one kite (floats: several times faster than numpy)."""

    sin, cos, sqrt, tan, atan2, hypot = (math.sin, math.cos, math.sqrt, math.tan,
                                         math.atan2, math.hypot)

    @staticmethod
    def clip(x, lo, hi):
        return lo if x < lo else (hi if x > hi else x)

    @staticmethod
    def maximum(a, b):
        return a if a > b else b

    @staticmethod
    def power(a, b):
        return a ** b


class _Array:
    """The same for an array of kites (numpy)."""

    sin, cos, sqrt, tan, atan2, hypot = np.sin, np.cos, np.sqrt, np.tan, np.arctan2, np.hypot
    clip, maximum, power = staticmethod(np.clip), staticmethod(np.maximum), \
        staticmethod(np.power)


def _wrap(a, ops):
    """Wrap an angle to [-pi, pi) (float % is np.mod)."""
    if ops is _Scalar:
        return (a + math.pi) % (2.0 * math.pi) - math.pi
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


class DynamicPlant:
    """Point-mass kite on a rigid tether, driven by forces (see the module docstring)."""

    noisy = True       # [-] measure() != true_state(): judge runs by the true state
    realistic = True   # [-] KitePlant's name of the same (not the paper plant)

    def __init__(self, params, kite):
        """Check the parameters and reset to the initial state."""
        self._check(params, kite)
        self.params = params
        self.kite = kite
        p = params
        r = p.tether_length
        self.tether_mass = p.tether_density * math.pi * 0.25 * p.tether_diameter ** 2 * r
        self.mass = kite.mass + self.tether_mass / 3.0                          # (D6) m_i
        self.weight_mass = kite.mass + 0.5 * self.tether_mass                   # (D6) m_g
        half_rho = 0.5 * kite.air_density
        self._k_lift = half_rho * kite.wing_area * kite.lift_coefficient        # (D4)
        self._drag_area = (kite.wing_area * p.drag_coefficient
                           + p.tether_drag_coefficient * p.tether_diameter * r / 4.0)
        self._k_drag = half_rho * self._drag_area                               # (D5)
        self.reel_out_speed = p.reel_out_factor * p.wind_speed                  # (D2)
        self.reset()

    @staticmethod
    def _check(p, kite):
        positive = ('tether_length', 'step_size', 'roll_time_constant', 'gust_time_constant',
                    'actuator_rate_limit', 'shear_reference_height',
                    'position_bias_time_constant')
        for name in positive:
            value = getattr(p, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be > 0, got {value}')
        non_negative = ('wind_speed', 'reel_out_factor', 'min_speed', 'gust_intensity',
                        'position_noise', 'velocity_noise', 'drag_coefficient',
                        'tether_diameter', 'tether_density', 'tether_drag_coefficient',
                        'gravity', 'shear_exponent', 'actuator_dead_time',
                        'position_bias')
        for name in non_negative:
            value = getattr(p, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f'{name} must be finite and >= 0, got {value}')
        if not 0.0 <= p.min_elevation < p.max_elevation < 0.5 * math.pi:
            raise ValueError('need 0 <= min_elevation < max_elevation < pi/2')
        if not kite.mass > 0.0:
            raise ValueError(f'kite mass must be > 0, got {kite.mass}')

    # ------------------------------------------------------------------ physics
    def wind_at(self, beta, gust=0.0, ops=_Scalar):
        """Return W [m/s], the wind speed at the kite's height r sin(beta) (D1)."""
        p = self.params
        h = ops.maximum(p.tether_length * ops.sin(beta), 0.0)
        return p.wind_speed * (1.0 + gust) * ops.power(h / p.shear_reference_height,
                                                       p.shear_exponent)

    def _forces(self, phi, beta, ve, vn, psi, gust, ops):
        """Return (F_e, F_n, F_r) [N] of (D1)-(D6) in the local basis and |v_a| [m/s]."""
        sp, cp = ops.sin(phi), ops.cos(phi)
        sb, cb = ops.sin(beta), ops.cos(beta)
        w = self.wind_at(beta, gust, ops)                                        # (D1)
        a_e = -w * sp - ve                                                       # (D3)
        a_n = -w * sb * cp - vn
        a_r = w * cb * cp - self.reel_out_speed
        a_t = ops.maximum(ops.sqrt(a_e * a_e + a_n * a_n), _A_T_FLOOR)
        va = ops.sqrt(a_t * a_t + a_r * a_r)
        lift = self._k_lift * va                                                 # (D4)
        c, s = ops.cos(psi) * lift / a_t, ops.sin(psi) * lift * va / a_t
        drag = self._k_drag * va                                                 # (D5)
        mg = self.weight_mass * self.params.gravity                              # (D6)
        f_e = -c * a_r * a_e - s * a_n + drag * a_e
        f_n = -c * a_r * a_n + s * a_e + drag * a_n - mg * cb
        f_r = c * a_t * a_t + drag * a_r - mg * sb
        return f_e, f_n, f_r, va

    def _derivative(self, x, command, gust, ops):
        phi, beta, ve, vn, psi = x
        p = self.params
        r = p.tether_length
        f_e, f_n, _, _ = self._forces(phi, beta, ve, vn, psi, gust, ops)
        cb = ops.cos(beta)
        tb = ops.tan(beta)
        m = self.mass
        rate = p.actuator_rate_limit
        return (ve / (r * cb), vn / r,                                           # (D7)
                f_e / m + tb * ve * vn / r, f_n / m - tb * ve * ve / r,
                ops.clip((command - psi) / p.roll_time_constant, -rate, rate))   # (D9)

    def tension(self, x=None):
        """Return the tether tension T [N] of (D8) at state ``x`` (default: the current)."""
        ops = _Scalar if self._scalar else _Array
        phi, beta, ve, vn, psi = self._x if x is None else x
        _, _, f_r, _ = self._forces(phi, beta, ve, vn, psi, self.gust, ops)
        return f_r + self.mass * (ve * ve + vn * vn) / self.params.tether_length

    @property
    def glide_ratio(self):
        """Return E_eff = C_L A / (C_D A + C_D,t d_t r / 4) [-] (inf without drag): (D4), (D5)."""
        lift_area = self.kite.lift_coefficient * self.kite.wing_area
        return lift_area / self._drag_area if self._drag_area > 0.0 else math.inf

    def equilibrium_speed(self, phi, beta, gust=0.0):
        """
        Return Loyd's crosswind speed E_eff (W cos(beta) cos(phi) - v_r) [m/s], >= min_speed.

        The speed a kite without gravity settles to where the wind's tangential part is
        small (Loyd 1980), E_eff the :attr:`glide_ratio` with the tether's drag; the
        speed at reset. Without drag (E_eff infinite) it is min_speed.
        """
        ops = _Array if np.ndim(phi) or np.ndim(beta) else _Scalar
        floor = self.params.min_speed
        if math.isinf(self.glide_ratio):
            return floor + 0.0 * phi * beta
        window = self.wind_at(beta, gust, ops) * ops.cos(beta) * ops.cos(phi) \
            - self.reel_out_speed
        return ops.maximum(floor, self.glide_ratio * window)

    # ------------------------------------------------------------------ state
    def reset(self, phi=None, beta=None, heading=None, roll=0.0, speed=None):
        """
        Set the state (defaults: the initial_* parameters); arrays give N kites.

        ``speed`` [m/s] of the tangential velocity along ``heading`` defaults to
        :meth:`equilibrium_speed` there; the dead-time buffer holds ``roll``.
        """
        p = self.params
        phi, beta, heading, roll = reset_state(p, self.kite, phi, beta, heading, roll)
        self._scalar = phi.ndim == 0
        v = self.equilibrium_speed(phi, beta) if speed is None else \
            np.broadcast_to(np.asarray(speed, dtype=float), phi.shape)
        if not np.all(np.isfinite(v)):
            raise ValueError('initial speed must be finite')
        x = (phi, beta, v * np.sin(heading), v * np.cos(heading), roll)
        self._x = tuple(float(c) for c in x) if self._scalar else tuple(np.array(c) for c in x)
        self.time = 0.0
        shape = phi.shape
        self.at_edge = False if self._scalar else np.zeros(shape, dtype=bool)
        gust_seed, noise_seed, bias_seed = np.random.SeedSequence(p.seed).spawn(3)
        self._gust_rng = np.random.default_rng(gust_seed)
        self._noise_rng = np.random.default_rng(noise_seed)
        self._bias_rng = np.random.default_rng(bias_seed)
        self.gust = 0.0 if self._scalar else np.zeros(shape)
        # the bias starts from its stationary distribution (D10)
        b = p.position_bias * self._bias_rng.standard_normal(shape + (2,))
        self.bias = b
        first = self._x[4]
        self._buffer = deque([(-math.inf, first)])   # (time it takes effect [s], command)
        self.slack_seen = False if self._scalar else np.zeros(shape, dtype=bool)

    @property
    def state(self):
        """Return the state as KitePlant has it: phi, beta, heading, roll, shape (4,) or (N, 4)."""
        phi, beta, ve, vn, psi = self._x
        return np.stack(np.broadcast_arrays(phi, beta, np.arctan2(ve, vn), psi), axis=-1)

    @property
    def full_state(self):
        """Return (phi, beta, v_e, v_n, psi) [rad, rad, m/s, m/s, rad]."""
        return self._x

    # ------------------------------------------------------------------ advance
    def _command_at(self, t):
        buf = self._buffer
        while len(buf) > 1 and buf[1][0] <= t + 1e-9:
            buf.popleft()
        return buf[0][1]

    def advance(self, roll_command, duration: float) -> None:
        """
        Send ``roll_command`` [rad] now and integrate ``duration`` [s] (RK4 steps <= step_size).

        The command is clipped to +-psi_max (a non-finite one taken as 0) and reaches the
        roll after ``actuator_dead_time`` (D9). Raises PlantFailure on a ground hit or a
        non-finite state (the state is left as it was before the failing step).
        """
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f'duration must be finite and >= 0 [s], got {duration}')
        p, kite = self.params, self.kite
        if self._scalar:
            u = float(roll_command) if np.ndim(roll_command) == 0 else \
                float(np.asarray(roll_command).reshape(-1)[0])
            u = 0.0 if not math.isfinite(u) else min(kite.psi_max, max(-kite.psi_max, u))
        else:
            u = np.broadcast_to(np.asarray(roll_command, dtype=float),
                                self._x[0].shape).copy()
            u[~np.isfinite(u)] = 0.0
            u = np.clip(u, -kite.psi_max, kite.psi_max)
        self._buffer.append((self.time + p.actuator_dead_time, u))
        if duration == 0.0:
            return
        ops = _Scalar if self._scalar else _Array
        grid = p.step_size   # the gust and the bias step on the grid of simulated time
        a_gust = math.exp(-grid / p.gust_time_constant)
        s_gust = p.gust_intensity * math.sqrt(1.0 - a_gust * a_gust)
        a_bias = math.exp(-grid / p.position_bias_time_constant)
        s_bias = p.position_bias * math.sqrt(1.0 - a_bias * a_bias)
        x = self._x
        f = self._derivative
        for end, h, on_grid in grid_steps(self.time, duration, grid):
            cmd = self._command_at(self.time)
            g = self.gust
            k1 = f(x, cmd, g, ops)
            k2 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k1)), cmd, g, ops)
            k3 = f(tuple(a + 0.5 * h * b for a, b in zip(x, k2)), cmd, g, ops)
            k4 = f(tuple(a + h * b for a, b in zip(x, k3)), cmd, g, ops)
            new = tuple(a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                        for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))
            new = self._check_step(new, ops)
            x = (_wrap(new[0], ops),) + new[1:]
            self._x = x
            if p.gust_intensity > 0.0 and on_grid:
                self.gust = a_gust * g + s_gust * (
                    self._gust_rng.standard_normal() if self._scalar
                    else self._gust_rng.standard_normal(np.shape(g)))
            if p.position_bias > 0.0 and on_grid:
                self.bias = a_bias * self.bias + s_bias * self._bias_rng.standard_normal(
                    np.shape(self.bias))
            self.time = end
        slack = self.tension() < 0.0
        self.slack_seen = self.slack_seen | slack

    def _check_step(self, x, ops):
        p = self.params
        beta = x[1]
        if self._scalar:
            if not all(math.isfinite(c) for c in x):
                raise PlantFailure('non_finite', f'the state became non-finite at t = '
                                   f'{self.time:.3f} s: {x}')
            if beta < p.min_elevation:
                raise PlantFailure('ground', f'the kite hit the ground (elevation '
                                   f'{math.degrees(beta):.2f} deg < min_elevation '
                                   f'{math.degrees(p.min_elevation):.2f} deg) at t = '
                                   f'{self.time:.3f} s')
            if beta > p.max_elevation:
                self.at_edge = True
                x = (x[0], p.max_elevation) + x[2:]
            return x
        finite = np.all([np.isfinite(c) for c in x], axis=0)
        if not np.all(finite):
            raise PlantFailure('non_finite', f'the state of {int(np.sum(~finite))} kite(s) '
                               f'became non-finite at t = {self.time:.3f} s')
        low = beta < p.min_elevation
        if np.any(low):
            raise PlantFailure('ground', f'{int(np.sum(low))} kite(s) hit the ground '
                               f'(elevation < min_elevation) at t = {self.time:.3f} s')
        high = beta > p.max_elevation
        if np.any(high):
            self.at_edge = self.at_edge | high
            x = (x[0], np.minimum(beta, p.max_elevation)) + x[2:]
        return x

    # ------------------------------------------------------------- measurement
    def true_state(self) -> KiteMeasurement:
        """Return the state without noise (with the tether tension)."""
        return self._measurement(noise=False)

    def measure(self) -> KiteMeasurement:
        """Return the state with fresh white noise and the current bias (D10)."""
        return self._measurement(noise=True)

    def _measurement(self, noise):
        p = self.params
        phi, beta, ve, vn, psi = self._x
        r = p.tether_length
        tension = self.tension()
        if noise:
            n = self._noise_rng.standard_normal(np.shape(phi) + (4,))
            b = self.bias
            phi = _wrap(phi + (p.position_noise * n[..., 0] + b[..., 0]) / (r * np.cos(beta)),
                        _Array)
            beta = beta + (p.position_noise * n[..., 1] + b[..., 1]) / r
            ve = ve + p.velocity_noise * n[..., 2]
            vn = vn + p.velocity_noise * n[..., 3]
        out = dict(phi=phi, beta=beta, phi_dot=ve / (r * np.cos(beta)), beta_dot=vn / r,
                   speed=np.hypot(ve, vn), heading=np.arctan2(ve, vn), roll=psi,
                   at_edge=self.at_edge, tension=tension, slack=tension < 0.0)
        if self._scalar:
            out = {k: np.asarray(val).item() for k, val in out.items()}
        return KiteMeasurement(time=self.time, **out)
