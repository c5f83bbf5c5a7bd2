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
The simulated kite: a point mass on the sphere of radius r, steered by its roll angle.

State ``(phi, beta, heading, roll)`` [rad] (frames of :mod:`kite_mpc.path`):

* ``heading`` chi: angle of the velocity in the local tangent plane from local north
  e_beta (towards the zenith) towards east e_phi (+phi), so
  ``v_east = r cos(beta) phi_dot = v sin(chi)`` and ``v_north = r beta_dot = v cos(chi)``.
  Seen from outside the sphere chi grows clockwise: a right turn increases it.
* ``roll`` psi: positive turns RIGHT (eq. 1), as in :mod:`kite_mpc.local_model`.

Equations of motion (speed v, lift F = kite.lift_force(v))::

    phi_dot  = v sin(chi) / (r cos(beta))
    beta_dot = v cos(chi) / r
    chi_dot  = F sin(psi) / (m v) + (v / r) tan(beta) sin(chi)

The last term is the turning of local north along a great circle (Clairaut:
cos(beta) sin(chi) is constant on a geodesic), so psi = 0 flies a great circle; the
first is the lateral acceleration a_l = F sin(psi) / m of eq. (1) turning the
velocity. The turn radius v^2 / a_l = m / (1/2 rho A C_L sin psi) does not depend on v.

Fidelities (this module; ``'dynamic'``, the point mass driven by forces, is
:mod:`kite_mpc.dynamic_plant`: build any of them with
:func:`kite_mpc.plants.make_plant`):

* ``'paper'``: constant speed ``speed``, roll = command at once, no gusts, no noise.
* ``'realistic'``: speed from the wind window, Loyd's crosswind speed with reel-out
  ``v = E v_w (cos(beta) cos(phi) - f)`` (Loyd 1980; f = 1/3 maximises pumping power),
  floored at ``min_speed``; gusts ``v_w (1 + g)`` with g a seeded Ornstein-Uhlenbeck
  process (standard deviation ``gust_intensity``, correlation time
  ``gust_time_constant``); first-order roll lag ``roll_time_constant``; seeded white
  measurement noise on position and velocity.

Both clip the roll (command) to +-psi_max of the kite, integrate with fixed-step RK4
(roll command and gust held over a step), and keep the kite in its domain:
beta is clamped to [min_elevation, max_elevation] after each step (the ground
below, the chart's singular zenith above) and the measurement's ``at_edge`` flag is
set; the state never becomes NaN. Gravity, tether sag and apparent-wind effects on
the heading are not modelled (as in the paper's model).

The gust (and the dynamic plant's sensor bias) steps on the fixed grid of simulated time
``k step_size`` since the reset, one draw per grid point (:func:`grid_steps`), so one seed
gives the same gusts however the caller splits the time into ``advance`` calls (the plant
node's wall-clock intervals, issue 39 item 8); the measurement noise is one draw per
``measure``.

Every method works for one kite (float state, shape (4,)) or, after
``reset(phi=array, ...)``, for an array of N independent kites (state (N, 4)), each
with its own gust and noise stream: that is how the tests simulate grids of initial
states at once.
"""

from dataclasses import dataclass
import math

import numpy as np

from kite_mpc.speed_profile import wind_window

FIDELITIES = ('paper', 'realistic', 'dynamic')
#: fidelities whose measurement is noisy: judge a run by the true state
NOISY_FIDELITIES = ('realistic', 'dynamic')


class PlantFailure(RuntimeError):
    """
    The simulated kite left the domain where its numbers mean anything (issue 23 item 6).

    ``reason``: 'ground' (elevation below plant.min_elevation) or 'non_finite' (the
    state became NaN or infinite); the message says when and how.
    """

    def __init__(self, reason, message):
        super().__init__(f'{reason}: {message}')
        self.reason = reason
        self.message = message


@dataclass(frozen=True)
class PlantParams:
    """Parameters of the simulated kite (defaults: see the package README for sources)."""

    tether_length: float = 200.0                 # [m] r, radius of the sphere
    fidelity: str = 'paper'                      # [-] 'paper' | 'realistic' | 'dynamic'
    speed: float = 25.0                          # [m/s] constant speed ('paper')
    wind_speed: float = 10.0                     # [m/s] v_w ('realistic')
    glide_ratio: float = 5.0                     # [-] E = L/D of kite + tether ('realistic')
    reel_out_factor: float = 1.0 / 3.0           # [-] f = reel-out speed / v_w ('realistic')
    min_speed: float = 8.0                       # [m/s] floor of the speed ('realistic')
    roll_time_constant: float = 0.25             # [s] first-order roll lag ('realistic')
    gust_intensity: float = 0.1                  # [-] std of v_w / mean - 1 ('realistic')
    gust_time_constant: float = 4.0              # [s] gust correlation time ('realistic')
    position_noise: float = 0.3                  # [m] std per axis ('realistic')
    velocity_noise: float = 0.3                  # [m/s] std per axis ('realistic')
    seed: int = 0                                # [-] seed of gusts and noise
    step_size: float = 0.01                      # [s] fixed RK4 step (largest)
    initial_azimuth: float = 0.0                 # [rad] phi at reset
    initial_elevation: float = math.radians(26)  # [rad] beta at reset
    initial_heading: float = math.radians(66)    # [rad] chi at reset (~ default eight's
    #                                              tangent at its crossing)
    min_elevation: float = 0.0                   # [rad] lower clamp of beta (ground)
    max_elevation: float = math.radians(89)      # [rad] upper clamp of beta (zenith)
    # -- 'dynamic' only (kite_mpc.dynamic_plant; sources in docs/dynamic-plant.md) -------
    drag_coefficient: float = 0.1                # [-] C_D of the wing alone: L/D = 5.9 at
    #                                              C_L 0.59, a leading-edge inflatable kite
    #                                              in traction (V3 kite: van der Vlugt et
    #                                              al. 2019, Renew. Energy 131)
    tether_diameter: float = 0.01                # [m] d_t (kitepower V3 tether: Cayon et
    #                                              al., EKF-AWE system_properties)
    tether_density: float = 724.0                # [kg/m^3] rho_t of a braided Dyneema
    #                                              tether (Fechner et al. 2015; EKF-AWE)
    tether_drag_coefficient: float = 1.0         # [-] C_D,t of a cylinder in cross-flow
    #                                              (Hoerner 1965; 0.958 Fechner 2015, 1.2
    #                                              EKF-AWE), lumped at the kite with
    #                                              area d_t r / 4 (Houska & Diehl 2007)
    gravity: float = 9.81                        # [m/s^2] g (standard gravity 9.80665)
    shear_exponent: float = 0.14                 # [-] alpha of (h / h_ref)^alpha (1/7 law,
    #                                              Hellmann; IEC 61400-1 NWP uses 0.2)
    shear_reference_height: float = 100.0        # [m] h_ref where wind_speed is the mean
    #                                              wind (about the eight's height)
    actuator_dead_time: float = 0.05             # [s] T_d from command to actuator (issue
    #                                              23: a few tens of ms)
    actuator_rate_limit: float = 0.7             # [rad/s] largest |d psi / dt| of the actual
    #                                              roll (issue 23: a 40 deg/s actuator)
    position_bias: float = 0.5                   # [m] std of the wandering position bias per
    #                                              axis (GNSS: metre-level, correlated over
    #                                              minutes; Groves 2013, ch. 9)
    position_bias_time_constant: float = 60.0    # [s] correlation time of that bias (OU)


@dataclass(frozen=True)
class KiteMeasurement:
    """State of the kite as measured (floats, or arrays for an array of kites)."""

    phi: object        # [rad] azimuth
    beta: object       # [rad] elevation
    phi_dot: object    # [rad/s]
    beta_dot: object   # [rad/s]
    speed: object      # [m/s] |velocity|
    heading: object    # [rad] chi, from north towards east
    roll: object       # [rad] actual roll psi
    time: float        # [s] simulation time
    at_edge: object    # [-] beta was clamped to the domain edge since the last reset
    tension: object = math.nan   # [N] tether tension ('dynamic'; NaN: not modelled)
    slack: object = False        # [-] the tension is negative: the tether would be slack


def _wrap(a):
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def kinematics(beta, chi, psi, speed, radius, lift, mass):
    """
    Return (phi_dot, beta_dot, chi_dot) [rad/s] of the point mass on the sphere (see above).

    ``lift`` [N] at ``speed`` [m/s], roll ``psi`` [rad], sphere ``radius`` [m]; the
    equations of the module docstring, shared by the simulator and kite_mpc.estimator.
    Floats or numpy arrays.
    """
    lateral = lift * np.sin(psi) / mass                                   # eq. (1)
    cb, sb = np.cos(beta), np.sin(beta)
    sc, cc = np.sin(chi), np.cos(chi)
    return (speed * sc / (radius * cb), speed * cc / radius,
            lateral / speed + (speed / radius) * (sb / cb) * sc)


def grid_steps(time, duration, grid):
    """
    Return [(end [s], h [s], on_grid)]: ``duration`` from ``time`` split on the time grid.

    The pieces end on the multiples of ``grid`` [s] (since t = 0) and at ``time +
    duration``; ``on_grid`` says the piece ends on a grid point (a gust step is due there).
    A time within 1e-6 ``grid`` of a grid point counts as on it.
    """
    steps, t, end = [], float(time), float(time) + float(duration)
    tol = 1e-6 * grid
    while end - t > tol:
        boundary = (math.floor(t / grid + 1e-6) + 1) * grid
        if boundary < end - tol:
            steps.append((boundary, boundary - t, True))
            t = boundary
        else:
            steps.append((end, end - t, abs(boundary - end) <= tol))
            t = end
    return steps


def reset_state(params, kite, phi, beta, heading, roll):
    """
    Return (phi, beta, heading, roll) [rad] of a reset, broadcast to one shape.

    None takes the ``initial_*`` parameter; beta is clamped to the plant's elevation range
    and the roll to +-psi_max; a non-finite value raises ValueError (both plants' reset).
    """
    phi = params.initial_azimuth if phi is None else phi
    beta = params.initial_elevation if beta is None else beta
    heading = params.initial_heading if heading is None else heading
    arrays = np.broadcast_arrays(*(np.asarray(x, dtype=float)
                                   for x in (phi, beta, heading, roll)))
    if not all(np.all(np.isfinite(a)) for a in arrays):
        raise ValueError('initial state must be finite')
    phi, beta, heading, roll = (np.array(a) for a in arrays)
    return (phi, np.clip(beta, params.min_elevation, params.max_elevation), heading,
            np.clip(roll, -kite.psi_max, kite.psi_max))


class KitePlant:
    """Fixed-step RK4 simulation of one kite or of an array of kites."""

    def __init__(self, params: PlantParams, kite):
        """Check the parameters and reset to the initial state."""
        if params.fidelity not in FIDELITIES:
            raise ValueError(f'fidelity must be one of {FIDELITIES}, got {params.fidelity!r}')
        if params.fidelity == 'dynamic':
            raise ValueError("fidelity 'dynamic' is kite_mpc.dynamic_plant.DynamicPlant: "
                             'build plants with kite_mpc.plants.make_plant')
        positive = ['tether_length', 'step_size']
        positive += ['speed'] if params.fidelity == 'paper' else \
            ['wind_speed', 'glide_ratio', 'min_speed', 'roll_time_constant',
             'gust_time_constant']
        for name in positive:
            value = getattr(params, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f'{name} must be > 0, got {value}')
        for name in ('gust_intensity', 'position_noise', 'velocity_noise'):
            if not getattr(params, name) >= 0.0:
                raise ValueError(f'{name} must be >= 0')
        if not 0.0 <= params.min_elevation < params.max_elevation < 0.5 * math.pi:
            raise ValueError('need 0 <= min_elevation < max_elevation < pi/2')
        self.params = params
        self.kite = kite
        self.realistic = params.fidelity == 'realistic'
        self.noisy = self.realistic
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self, phi=None, beta=None, heading=None, roll=0.0):
        """Set the state (defaults: the initial_* parameters); arrays give N kites."""
        p = self.params
        state = np.stack(reset_state(p, self.kite, phi, beta, heading, roll), axis=-1)
        self.state = state
        self.time = 0.0
        self.at_edge = np.zeros(state.shape[:-1], dtype=bool)
        gust_seed, noise_seed = np.random.SeedSequence(p.seed).spawn(2)
        self._gust_rng = np.random.default_rng(gust_seed)
        self._noise_rng = np.random.default_rng(noise_seed)
        self.gust = np.zeros(state.shape[:-1])

    def speed_at(self, phi, beta, gust=0.0):
        """Return the speed [m/s] at (phi, beta) for the fidelity (realistic: eq. of Loyd)."""
        p = self.params
        if not self.realistic:
            return np.full(np.shape(phi + beta + gust), p.speed) if np.ndim(phi) else p.speed
        window = wind_window(phi, beta, p.reel_out_factor)
        return np.maximum(p.min_speed, p.glide_ratio * p.wind_speed * (1.0 + gust) * window)

    def _derivative(self, x, command, gust):
        p, kite = self.params, self.kite
        phi, beta, chi, psi = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        beta = np.clip(beta, p.min_elevation, p.max_elevation)
        r = p.tether_length
        v = self.speed_at(phi, beta, gust)
        if not self.realistic:
            psi = command
        dx = np.empty_like(x)
        dx[..., 0], dx[..., 1], dx[..., 2] = kinematics(beta, chi, psi, v, r,
                                                        kite.lift_force(v), kite.mass)
        dx[..., 3] = (command - psi) / p.roll_time_constant if self.realistic else 0.0
        return dx

    def advance(self, roll_command, duration: float) -> None:
        """
        Hold ``roll_command`` [rad] for ``duration`` [s] (RK4 steps of at most step_size).

        The command is clipped to +-psi_max; a non-finite command is taken as 0.
        ``duration`` is split at the multiples of step_size since the reset
        (:func:`grid_steps`), where the gust takes its next value.
        """
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f'duration must be finite and >= 0 [s], got {duration}')
        if duration == 0.0:
            return
        p, kite = self.params, self.kite
        command = np.broadcast_to(np.asarray(roll_command, dtype=float),
                                  self.state.shape[:-1]).copy()
        command[~np.isfinite(command)] = 0.0
        command = np.clip(command, -kite.psi_max, kite.psi_max)
        x = self.state
        a = math.exp(-p.step_size / p.gust_time_constant)
        for end, h, on_grid in grid_steps(self.time, duration, p.step_size):
            gust = self.gust
            k1 = self._derivative(x, command, gust)
            k2 = self._derivative(x + 0.5 * h * k1, command, gust)
            k3 = self._derivative(x + 0.5 * h * k2, command, gust)
            k4 = self._derivative(x + h * k3, command, gust)
            x = x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            beta = x[..., 1]
            edge = (beta < p.min_elevation) | (beta > p.max_elevation) | ~np.isfinite(beta)
            if np.any(edge):
                x[..., 1] = np.clip(np.nan_to_num(beta, nan=p.min_elevation),
                                    p.min_elevation, p.max_elevation)
                self.at_edge = self.at_edge | edge
            x[..., 0] = _wrap(x[..., 0])
            x[..., 2] = _wrap(x[..., 2])
            if not self.realistic:
                x[..., 3] = command
            elif p.gust_intensity > 0.0 and on_grid:   # the gust's next grid value
                noise = self._gust_rng.standard_normal(np.shape(gust))
                self.gust = a * gust + p.gust_intensity * math.sqrt(1.0 - a * a) * noise
            self.time = end
        self.state = x

    # ------------------------------------------------------------- measurement
    def true_state(self) -> KiteMeasurement:
        """Return the state without noise."""
        return self._measurement(noise=False)

    def measure(self) -> KiteMeasurement:
        """Return the state with fresh seeded noise ('realistic'; = true_state for 'paper')."""
        return self._measurement(noise=self.realistic)

    def _measurement(self, noise):
        p = self.params
        x = self.state
        phi, beta, chi, psi = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        r = p.tether_length
        v = self.speed_at(phi, beta, self.gust)
        ve, vn = v * np.sin(chi), v * np.cos(chi)
        if noise:
            shape = np.shape(phi)
            n = self._noise_rng.standard_normal(shape + (4,))
            phi = _wrap(phi + p.position_noise * n[..., 0] / (r * np.cos(beta)))
            beta = beta + p.position_noise * n[..., 1] / r
            ve = ve + p.velocity_noise * n[..., 2]
            vn = vn + p.velocity_noise * n[..., 3]
        speed = np.hypot(ve, vn)
        out = dict(phi=phi, beta=beta, phi_dot=ve / (r * np.cos(beta)), beta_dot=vn / r,
                   speed=speed, heading=np.arctan2(ve, vn), roll=psi, at_edge=self.at_edge)
        if self.state.ndim == 1:
            out = {k: np.asarray(val).item() for k, val in out.items()}
        return KiteMeasurement(time=self.time, **out)


def simulate_guidance(plant, law, duration, control_period, monitor=None, record_from=0.0):
    """
    Fly ``law`` (a GuidanceLaw) on ``plant`` for ``duration`` [s]; return arrays.

    Every ``control_period`` [s] the law is evaluated on plant.measure() and its roll
    held (zero-order hold) until the next tick. ``monitor`` (another GuidanceLaw on
    the same path) is evaluated on the true state, so noise does not enter the
    recorded errors; it defaults to ``law`` when the fidelity has no noise. Ticks
    before ``record_from`` [s] are flown but not recorded (nor monitored).
    Returns a dict of time [s] and, shaped (ticks,) + kites, the monitor's d, eta,
    eta2, eta_bar, region, valid, speed and s_q and the commanded roll.
    """
    if monitor is None and plant.noisy:
        raise ValueError('a noisy plant needs a separate monitor law')
    keys = ('d', 'eta', 'eta2', 'eta_bar', 'region', 'valid', 'speed', 's_q')
    rec = {k: [] for k in keys + ('roll', 'time')}
    ticks = int(round(duration / control_period))
    for _ in range(ticks + 1):
        m = plant.measure()
        out = law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot)
        if plant.time >= record_from - 1e-9:
            if monitor is not None:
                t = plant.true_state()
                mon = monitor.compute(t.phi, t.beta, t.phi_dot, t.beta_dot)
            else:
                mon = out
            for k in keys:
                rec[k].append(np.copy(getattr(mon, k)))
            rec['roll'].append(np.copy(out.roll))
            rec['time'].append(plant.time)
        plant.advance(out.roll, control_period)
    return {k: np.array(v) for k, v in rec.items()}
