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
``identify``: the kite's roll actuator, turn rate and sensor noise from a flight log.

    ros2 run kite_mpc identify FLIGHT.mcap --out MY_KITE.yaml [--params-file KITE.yaml]

From ``kite_state`` (phi, beta and their rates) and ``roll_cmd`` (with its receive time)
alone; the tether length and the kite's mass, area and air density come from
``--params-file`` over the shipped YAML (or the bag's recorded parameters).

**Model.** Heading chi and speed v from the measured velocity (``v_east = r cos(beta)
phi_dot = v sin(chi)``, ``v_north = r beta_dot = v cos(chi)``). The actual roll follows the
command through a dead time T_d and a first-order lag T_r, rate limited (the limit
fitted among ``RATE_LIMITS``, or given with ``--rate-limit``)::

    psi_dot = (u(t - T_d) - psi) / T_r

and the turn rate is eq. (1) with the geodesic term of the sphere and gravity's::

    chi_dot = K(v) v sin(psi) + (v / r) tan(beta) sin(chi) + G cos(beta) sin(chi) / v + b

``K = F_lift / (m v^2)`` [1/m] is the turn-rate gain (the lift over the mass of eq. (1),
``rho A C_L / (2 m)`` for the package's kite); ``G`` [m/s^2] the gravity term (gravity's
tangential pull ``-g cos(beta)`` on local north, seen across the velocity: ``g cos(beta)
sin(chi)`` to the right, the ``+`` of a right turn; ``G = g`` for a kite whose only other
lateral force is the lift); ``b`` [rad/s] a constant turn-rate bias.

**Fit.** Integrated over windows of ``WINDOW`` s (no differentiation of the noisy
heading), the turn-rate law is linear in (K, G, b, K') for given (T_d, T_r, rate limit):
least squares for every point of a grid (the actuator response is shift-invariant, so it
is simulated once per lag and shifted per dead time), refined around the best. The dead
time, lag and rate limit are chosen on the high-passed windows (``TurnRateFit.solve``: in
closed loop the slow model mismatch correlates with the commands and would pull them), K,
G, b, K' then from the full band. ``K(v) = K + K' (v - v_median)``: K is the gain at the
flight's median speed. Each value's quality: its standard error (K, G) or the interval
where the residual stays within the 95 % profile bound (T_d, T_r). Noise: the white part
of the position and velocity noise from the residual of each sample against the line
through its neighbours (the motion contributes about 1 % of it at 40 Hz; a slowly
wandering bias none). The best L0: K_GL flown on the
fitted model (:func:`sweep_lookahead`) for each L0 of ``--l0-sweep``.

Refused (exit code 2, naming what is missing): no kite_state or no velocities in it, no
roll_cmd, less than ``MIN_DURATION`` s of both, a command that does not excite the roll
(range below ``MIN_EXCITATION``), or a dead time or lag the fit cannot pin down (its
interval wider than ``MAX_DEAD_TIME_INTERVAL`` / ``MAX_LAG_INTERVAL``).
"""

import argparse
from dataclasses import dataclass, field, replace
import datetime
import math
import sys
from typing import Dict, List, Tuple

import numpy as np

from kite_mpc.flightlog.log import FlightLogError, read_flight, require
from kite_mpc.plant import KitePlant

EXIT_BAD_INPUT = 2
#: [s] least length of flight with both kite_state and roll_cmd
MIN_DURATION = 30.0
#: [rad] least range (5th to 95th percentile) of the roll command
MIN_EXCITATION = math.radians(2.0)
#: [s] integration window of the turn-rate fit
WINDOW = 0.2
#: [s] moving average removed before the dead time and lag are fitted (TurnRateFit.solve)
HIGHPASS = 1.0
#: [s] resolution of the simulated actuator response
ACTUATOR_STEP = 0.0025
#: [s] dead times tried first (then refined)
DEAD_TIMES = np.arange(0.0, 0.3001, 0.01)
#: [s] roll lags tried first (then refined)
LAGS = np.geomspace(0.03, 1.5, 24)
#: [rad/s] rate limits of the actual roll tried (inf: none)
RATE_LIMITS = (0.35, 0.5, 0.7, 1.0, 1.4, math.inf)
#: [s] widest 95 % interval of the dead time that is accepted
MAX_DEAD_TIME_INTERVAL = 0.12
#: [-] widest 95 % interval of the lag, relative to the lag, that is accepted
MAX_LAG_INTERVAL = 1.0
#: [m/s] samples slower than this are left out (the heading is undefined)
MIN_SPEED = 3.0
#: [-] chi-square quantile (1 degree of freedom, 95 %) of the profile intervals
CHI2_95 = 3.84


@dataclass
class Identified:
    """What the fit found; each value with its quality."""

    dead_time: float                  # [s] T_d
    dead_time_interval: Tuple[float, float]
    roll_lag: float                   # [s] T_r
    roll_lag_interval: Tuple[float, float]
    rate_limit: float                 # [rad/s] of the actual roll (inf: none), fitted or given
    turn_gain: float                  # [1/m] K = F_lift / (m v^2)
    turn_gain_se: float               # [1/m] standard error
    gravity: float                    # [m/s^2] G
    gravity_se: float                 # [m/s^2]
    bias: float                       # [rad/s] b
    r2: float                         # [-] of the turn-rate fit
    position_noise: float             # [m] white, per axis
    velocity_noise: float             # [m/s] white, per axis
    noise_samples: int                # [-] residuals behind each noise value
    duration: float                   # [s] flight used
    commands: int                     # [-] roll commands used
    excitation: float                 # [rad] 5-95 % range of the roll command
    latency: float = math.nan         # [s] median state-to-command latency (ticks), if any
    lookahead: float = math.nan       # [m] best L0 on the fitted model
    sweep: List[Tuple[float, float]] = field(default_factory=list)  # (L0, steady RMS d)


# --------------------------------------------------------------------------- data

@dataclass
class FlightData:
    """The arrays the fit uses."""

    t: np.ndarray        # [s] state stamps, from the first command
    phi: np.ndarray      # [rad]
    beta: np.ndarray     # [rad]
    chi: np.ndarray      # [rad] heading, unwrapped
    v: np.ndarray        # [m/s]
    v_east: np.ndarray   # [m/s] measured
    v_north: np.ndarray  # [m/s] measured
    cmd_t: np.ndarray    # [s] roll_cmd receive times, same origin
    cmd_u: np.ndarray    # [rad]
    radius: float        # [m]


def flight_data(flight, radius):
    """Return the FlightData of a Flight (FlightLogError naming what is missing)."""
    require(flight, 'kite_state', 'states')
    require(flight, 'roll_cmd', 'commands')
    s, c = flight.states, flight.commands
    rates = s['azimuth_rate'], s['elevation_rate']
    if not (np.all(np.isfinite(rates[0])) and np.all(np.isfinite(rates[1]))):
        raise FlightLogError(f'{flight.source}: kite_state has no velocities (azimuth and '
                             'elevation rates are needed for the heading)')
    t0 = float(c.time[0])
    t = s.time - t0
    keep = t >= 0.0
    if keep.sum() < 10:
        raise FlightLogError(f'{flight.source}: no kite_state after the first roll_cmd')
    phi, beta = s['azimuth'][keep], s['elevation'][keep]
    ve = radius * np.cos(beta) * rates[0][keep]
    vn = radius * rates[1][keep]
    chi = np.unwrap(np.arctan2(ve, vn))
    return FlightData(t=t[keep], phi=phi, beta=beta, chi=chi, v=np.hypot(ve, vn), v_east=ve,
                      v_north=vn, cmd_t=c.time - t0, cmd_u=c['roll'], radius=float(radius))


def check_excitation(data, source):
    """Raise FlightLogError unless the log is long enough and the roll command varies."""
    span = min(data.t[-1], data.cmd_t[-1])
    if span < MIN_DURATION:
        raise FlightLogError(f'{source}: too short: {span:.1f} s of kite_state with roll_cmd, '
                             f'identification needs at least {MIN_DURATION:g} s')
    lo, hi = np.percentile(data.cmd_u, [5, 95])
    if hi - lo < MIN_EXCITATION:
        raise FlightLogError(
            f'{source}: no excitation: the roll command spans {math.degrees(hi - lo):.2f} deg '
            f'(5-95 %), identification needs {math.degrees(MIN_EXCITATION):g} deg; fly the '
            'excitation manoeuvre (ros2 run kite_mpc excite)')
    return float(hi - lo)


# --------------------------------------------------------------------------- actuator

def actuator_response(cmd_t, cmd_u, t_end, lags, rate_limit=math.inf, step=ACTUATOR_STEP):
    """
    Return (grid [s], psi [len(lags), len(grid)]): the actual roll for each lag, no dead time.

    The command is held between its receive times (0 before the first); psi starts at the
    first command; each step is exact for the lag (``psi += (u - psi)(1 - exp(-h/T))``),
    then limited to ``rate_limit`` [rad/s].
    """
    grid = np.arange(0.0, t_end + step, step)
    idx = np.searchsorted(cmd_t, grid, side='right') - 1
    u = np.where(idx >= 0, cmd_u[np.maximum(idx, 0)], 0.0)
    lags = np.asarray(lags, dtype=float)
    a = 1.0 - np.exp(-step / lags)
    psi = np.empty((lags.size, grid.size))
    x = np.full(lags.size, float(u[0]))
    limit = rate_limit * step
    for k in range(grid.size):
        psi[:, k] = x
        dx = (u[k] - x) * a
        if math.isfinite(limit):
            dx = np.clip(dx, -limit, limit)
        x = x + dx
    return grid, psi


def _cumulative(t, y):
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(t))
    return out


class TurnRateFit:
    """The windows of the turn-rate fit and the least squares for one actuator response."""

    def __init__(self, data: FlightData, window=WINDOW, highpass=HIGHPASS):
        """Precompute the windows and the regressors that do not depend on the roll."""
        self.data = d = data
        dt = float(np.median(np.diff(d.t)))
        self.m = m = max(1, int(round(window / dt)))
        ok = d.v > MIN_SPEED
        i = np.arange(len(d.t) - m)
        i = i[ok[i] & ok[i + m]]
        self.i, self.j = i, i + m
        geo = (d.v / d.radius) * np.tan(d.beta) * np.sin(d.chi)
        grav = np.cos(d.beta) * np.sin(d.chi) / np.maximum(d.v, MIN_SPEED)
        cg, cgrav = _cumulative(d.t, geo), _cumulative(d.t, grav)
        self.y = (d.chi[self.j] - d.chi[self.i]) - (cg[self.j] - cg[self.i])
        self.x_grav = cgrav[self.j] - cgrav[self.i]
        self.x_time = d.t[self.j] - d.t[self.i]
        self.independent = max(1, len(self.i) // m)   # windows that do not overlap
        self.speed = float(np.median(d.v[ok]))       # [m/s] v_ref: K is the gain there
        self._half = max(1, int(round(0.5 * highpass / dt)))
        self._y_hp = self._highpass(self.y)
        self._grav_hp = self._highpass(self.x_grav)

    def _highpass(self, x):
        """Return x minus its centred moving average over about ``highpass`` s."""
        h = self._half
        c = np.concatenate(([0.0], np.cumsum(x)))
        k = np.arange(len(x))
        lo, hi = np.maximum(k - h, 0), np.minimum(k + h + 1, len(x))
        return x - (c[hi] - c[lo]) / (hi - lo)

    def solve(self, psi_at_states, highpass=False):
        """
        Return (coefficients (K, G, b, K'), residual sum of squares, covariance).

        ``highpass``: fit the windows with their moving average over ``HIGHPASS`` s removed
        (no bias then): the fast response to the roll only, where the slow mismatch of
        the model (wind, speed changes), which the closed loop correlates with the
        commands, cannot pull the dead time and the lag.
        """
        d = self.data
        lateral = d.v * np.sin(psi_at_states)
        c = _cumulative(d.t, lateral)
        c_slope = _cumulative(d.t, lateral * (d.v - self.speed))
        X = np.column_stack([c[self.j] - c[self.i], self.x_grav, self.x_time,
                             c_slope[self.j] - c_slope[self.i]])
        y = self.y
        if highpass:
            X = np.column_stack([self._highpass(X[:, 0]), self._grav_hp,
                                 self._highpass(X[:, 3])])
            y = self._y_hp
        coef, _, _, _ = np.linalg.lstsq(X, y, rcond=None)
        resid = y - X @ coef
        rss = float(resid @ resid)
        dof = max(1, len(self.y) - X.shape[1])
        # overlapping windows: scale the covariance to the independent ones
        cov = np.linalg.pinv(X.T @ X) * (rss / dof) * self.m
        return coef, rss, cov


def _profile(grid_values, rss, best_rss, n):
    """Return the (low, high) of the values whose RSS is within the 95 % profile bound."""
    bound = best_rss * (1.0 + CHI2_95 / max(n, 1))
    inside = grid_values[rss <= bound]
    return (float(inside.min()), float(inside.max())) if inside.size else (math.nan,) * 2


def fit_actuator_and_turn_rate(data, rate_limits=RATE_LIMITS):
    """
    Return (T_d, its interval, T_r, its interval, rate limit, coef, se, r2) of the best fit.

    A coarse (T_d, T_r) grid without a rate limit, then around its best a finer grid for
    each rate limit of ``rate_limits`` [rad/s] (inf: none), then a finest grid at the best
    rate limit; intervals from the residual profile of the grids.
    """
    def search(fit, dead_times, lags, rate):
        dead_times = np.unique(np.clip(np.asarray(dead_times, dtype=float), 0.0, None))
        lags = np.asarray(lags, dtype=float)
        grid, psi = actuator_response(data.cmd_t, data.cmd_u, data.t[-1], lags, rate)
        table = np.full((len(dead_times), len(lags)), np.inf)
        for a, td in enumerate(dead_times):
            for b in range(len(lags)):
                at = np.interp(data.t - td, grid, psi[b])
                table[a, b] = fit.solve(at, highpass=True)[1]
        a, b = np.unravel_index(int(np.argmin(table)), table.shape)
        return dict(rss=float(table[a, b]), td=float(dead_times[a]), lag=float(lags[b]),
                    table=table, dead_times=dead_times, lags=lags, rate=rate)

    first = TurnRateFit(data)
    coarse = search(first, DEAD_TIMES, LAGS, math.inf)
    # the high-pass scaled to the response found: slow actuators keep their slow part
    fit = TurnRateFit(data, highpass=float(np.clip(4.0 * (coarse['td'] + coarse['lag']),
                                                   HIGHPASS, 3.0 * HIGHPASS)))
    fine = min((search(fit, coarse['td'] + np.arange(-0.06, 0.0601, 0.01),
                       coarse['lag'] * np.geomspace(0.6, 1.6, 11), rate)
                for rate in rate_limits), key=lambda r: r['rss'])
    best = search(fit, fine['td'] + np.arange(-0.01, 0.01001, 0.0025),
                  fine['lag'] * np.geomspace(0.9, 1.1, 7), fine['rate'])
    n = fit.independent
    wide_td = search(fit, DEAD_TIMES, [best['lag']], best['rate'])
    wide_lag = search(fit, [best['td']], LAGS, best['rate'])
    intervals = []
    for grids in ((fine['dead_times'], fine['table'].min(axis=1), wide_td['dead_times'],
                   wide_td['table'][:, 0]),
                  (fine['lags'], fine['table'].min(axis=0), wide_lag['lags'],
                   wide_lag['table'][0])):
        intervals.append(_merge(_profile(grids[0], grids[1], best['rss'], n),
                                _profile(grids[2], grids[3], best['rss'], n)))
    grid, psi = actuator_response(data.cmd_t, data.cmd_u, data.t[-1], [best['lag']],
                                  best['rate'])
    at = np.interp(data.t - best['td'], grid, psi[0])
    coef, rss, cov = fit.solve(at)
    total = float(np.sum((fit.y - fit.y.mean()) ** 2))
    r2 = 1.0 - rss / total if total > 0 else math.nan
    se = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return (best['td'], intervals[0], best['lag'], intervals[1], best['rate'], coef, se,
            r2)


def _merge(a, b):
    values = [x for x in a + b if math.isfinite(x)]
    return (min(values), max(values)) if values else (math.nan, math.nan)


# --------------------------------------------------------------------------- noise

def _line_residual(t, x):
    """Return (residual of x_k against the line through its neighbours, variance factor)."""
    h1, h2 = t[1:-1] - t[:-2], t[2:] - t[1:-1]
    wa, wb = h2 / (h1 + h2), h1 / (h1 + h2)
    e = x[1:-1] - (wa * x[:-2] + wb * x[2:])
    return e, 1.0 + wa ** 2 + wb ** 2


def white_noise(data):
    """Return (position noise [m], velocity noise [m/s], samples): the white part, per axis."""
    d = data
    east = d.radius * np.cos(d.beta) * np.unwrap(d.phi)
    north = d.radius * d.beta
    out = []
    for a, b in ((east, north), (d.v_east, d.v_north)):
        parts = []
        for x in (a, b):
            e, f = _line_residual(d.t, x)
            parts.append(e ** 2 / f)
        # robust to outliers: the median of a chi-square(1) sample is 0.455 of its mean
        out.append(math.sqrt(float(np.median(np.concatenate(parts))) / 0.4549))
    return out[0], out[1], 2 * (len(d.t) - 2)


# --------------------------------------------------------------------------- L0 sweep

def sweep_lookahead(values, found, lookaheads, duration=40.0, seeds=(0, 1), speed=None):
    """
    Return [(L0, steady RMS d)] of K_GL flown on the fitted model for each L0.

    The fitted model: the package's kinematic plant (``realistic``: wind-window speed
    scaled to the log's median ``speed``, gusts of the file) with the fitted lag, the
    lift coefficient that gives the fitted K, gravity's turn rate G, the fitted noise
    and the commands delayed by the fitted dead time.
    """
    from kite_mpc.evaluation.metrics import capture_time, CaptureParams, rms, steady_state
    from kite_mpc.evaluation.scenarios import cached_path, initial_state
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import parameters as params
    from kite_mpc.speed_profile import wind_window
    kite = fitted_kite(params.kite_params(values), found.turn_gain)
    radius = values['kite.tether_length']
    path = cached_path(params.path_params(values), radius)
    base = replace(params.plant_params(values), fidelity='realistic', tether_length=radius,
                   roll_time_constant=found.roll_lag, position_noise=found.position_noise,
                   velocity_noise=found.velocity_noise)
    if speed is not None:
        window = float(wind_window(path.center_azimuth if hasattr(path, 'center_azimuth')
                                   else 0.0, values['path.center_elevation'],
                                   base.reel_out_factor))
        base = replace(base, wind_speed=speed / (base.glide_ratio * max(window, 0.05)))
    delta = values['mpc.sample_period']
    delay_ticks = found.dead_time / delta
    out = []
    for L0 in lookaheads:
        g = replace(params.guidance_params(values), lookahead=float(L0))
        results = []
        for seed in seeds:
            plant = GravityPlant(replace(base, seed=int(seed)), kite, found.gravity)
            law = GuidanceLaw(path, kite, g, radius)
            truth = GuidanceLaw(path, kite, g, radius)
            phi0, beta0, chi0 = initial_state(path, 0.0, 5.0, 0.0)
            plant.reset(phi=phi0, beta=beta0, heading=chi0)
            fifo = [0.0] * (int(math.ceil(delay_ticks)) + 1)
            frac = math.ceil(delay_ticks) - delay_ticks
            times, ds, eta2s = [], [], []
            for k in range(int(duration / delta)):
                m = plant.measure()
                out_g = law.compute(m.phi, m.beta, m.phi_dot, m.beta_dot)
                tr = plant.true_state()
                gt = truth.compute(tr.phi, tr.beta, tr.phi_dot, tr.beta_dot)
                times.append(k * delta)
                ds.append(gt.d if gt.valid else math.nan)
                eta2s.append(gt.eta2 if gt.valid else math.nan)
                fifo.append(out_g.roll if out_g.valid else 0.0)
                fifo.pop(0)
                # the dead time: the command of ceil(D / delta) ticks ago, then the next
                plant.advance(fifo[0], frac * delta)
                plant.advance(fifo[1], (1.0 - frac) * delta)
            t_c = capture_time(times, ds, eta2s, CaptureParams())
            results.append(rms(steady_state(times, ds, t_c, 5.0)) if math.isfinite(t_c)
                           else math.inf)
        out.append((float(L0), float(np.mean(results))))
    return out


def fitted_kite(kite, turn_gain):
    """Return ``kite`` with the lift coefficient that gives F_lift / (m v^2) = turn_gain."""
    c_l = 2.0 * kite.mass * turn_gain / (kite.air_density * kite.wing_area)
    return replace(kite, lift_coefficient=float(c_l))


class GravityPlant(KitePlant):
    """The kinematic plant with gravity's turn rate G cos(beta) sin(chi) / v added."""

    def __init__(self, params, kite, gravity):
        """Build the plant; ``gravity`` [m/s^2] is G of the turn-rate law."""
        self.gravity = float(gravity)
        super().__init__(params, kite)

    def _derivative(self, x, command, gust):
        dx = super()._derivative(x, command, gust)
        beta = np.clip(x[..., 1], self.params.min_elevation, self.params.max_elevation)
        v = self.speed_at(x[..., 0], beta, gust)
        dx[..., 2] = dx[..., 2] + self.gravity * np.cos(beta) * np.sin(x[..., 2]) / v
        return dx


# --------------------------------------------------------------------------- all of it

#: [m] look-ahead distances of the L0 sweep by default
LOOKAHEADS = (6.0, 8.0, 10.0, 12.0, 15.0, 20.0)


def identify(flight, values, rate_limit=None, lookaheads=LOOKAHEADS, sweep=True, strict=True):
    """
    Return the Identified of a Flight (``values``: the kite's parameter values).

    ``rate_limit`` [rad/s] of the actual roll: None fits it from RATE_LIMITS, inf: none.
    ``strict``: refuse a dead time or lag whose interval is too wide (False: report it).
    """
    data = flight_data(flight, values['kite.tether_length'])
    excitation = check_excitation(data, flight.source)
    rates = RATE_LIMITS if rate_limit is None else (rate_limit,)
    td, td_int, lag, lag_int, rate, coef, se, r2 = fit_actuator_and_turn_rate(data, rates)
    if strict and not (td_int[1] - td_int[0] <= MAX_DEAD_TIME_INTERVAL):
        raise FlightLogError(
            f'{flight.source}: cannot identify the dead time: its 95 % interval '
            f'{td_int[0] * 1e3:.0f}-{td_int[1] * 1e3:.0f} ms is wider than '
            f'{MAX_DEAD_TIME_INTERVAL * 1e3:.0f} ms (not enough excitation in roll_cmd: fly '
            'the excitation manoeuvre, ros2 run kite_mpc excite)')
    if strict and not (lag_int[1] - lag_int[0] <= MAX_LAG_INTERVAL * lag):
        raise FlightLogError(
            f'{flight.source}: cannot identify the roll lag: its 95 % interval '
            f'{lag_int[0]:.3f}-{lag_int[1]:.3f} s is wider than {MAX_LAG_INTERVAL:.0%} of '
            f'{lag:.3f} s (not enough excitation in roll_cmd: fly the excitation manoeuvre)')
    pos, vel, n_noise = white_noise(data)
    latency = math.nan
    if flight.latency is not None and np.any(np.isfinite(flight.latency)):
        latency = float(np.nanmedian(flight.latency))
    found = Identified(dead_time=td, dead_time_interval=td_int, roll_lag=lag, rate_limit=rate,
                       roll_lag_interval=lag_int, turn_gain=float(coef[0]),
                       turn_gain_se=float(se[0]), gravity=float(coef[1]),
                       gravity_se=float(se[1]), bias=float(coef[2]), r2=float(r2),
                       position_noise=pos, velocity_noise=vel, noise_samples=n_noise,
                       duration=float(data.t[-1]), commands=int(len(data.cmd_t)),
                       excitation=excitation, latency=latency)
    if sweep and lookaheads:
        found.sweep = sweep_lookahead(values, found, lookaheads,
                                      speed=float(np.median(data.v)))
        found.lookahead = min(found.sweep, key=lambda s: s[1])[0]
    return found


def parameter_file(found, values, source):
    """Return the partial parameter file (YAML text) of ``found``, quality in comments."""
    from kite_mpc.nodes import parameters as params
    kite = fitted_kite(params.kite_params(values), found.turn_gain)
    rel = found.turn_gain_se / abs(found.turn_gain) if found.turn_gain else math.inf
    delay = found.dead_time + (found.latency if math.isfinite(found.latency) else 0.0)
    td = found.dead_time_interval
    lag = found.roll_lag_interval
    noise_rel = 1.0 / math.sqrt(max(found.noise_samples / 2, 1))
    sweep = ', '.join(f'{L0:g}: {d:.3f}' for L0, d in found.sweep)
    entries: Dict[str, List[Tuple[str, object, str]]] = {
        'kite': [('lift_coefficient', round(kite.lift_coefficient, 4),
                  f'[-] from the turn-rate gain K = F_lift / (m v^2) = {found.turn_gain:.4f} '
                  f'1/m +- {100 * rel:.1f} % (1 sigma; R^2 {found.r2:.3f}) with mass '
                  f'{kite.mass:g} kg, area {kite.wing_area:g} m^2, rho {kite.air_density:g}')],
        'guidance': [('command_delay', round(delay, 4),
                      f'[s] latency {found.latency * 1e3:.1f} ms + dead time '
                      f'{found.dead_time * 1e3:.1f} ms (delay compensation)')],
        'estimator': [
            ('position_noise', round(found.position_noise, 4),
             f'[m] white part per axis, +- {100 * noise_rel:.1f} % from '
             f'{found.noise_samples} residuals'),
            ('velocity_noise', round(found.velocity_noise, 4),
             f'[m/s] white part per axis, +- {100 * noise_rel:.1f} %'),
            ('roll_time_constant', round(found.roll_lag, 4),
             f'[s] roll lag, 95 % interval {lag[0]:.3f}-{lag[1]:.3f} s'),
            ('dead_time', round(found.dead_time, 4),
             f'[s] actuator dead time, 95 % interval {td[0] * 1e3:.0f}-{td[1] * 1e3:.0f} ms'),
            ('gravity', round(max(found.gravity, 0.0), 3),
             f'[m/s^2] gravity term G of the turn rate, +- {found.gravity_se:.2f} (1 sigma)')],
        'mpc': [
            ('roll_lag', round(found.roll_lag, 4),
             f'[s] roll lag, 95 % interval {lag[0]:.3f}-{lag[1]:.3f} s'),
            ('dead_time', round(found.dead_time, 4),
             f'[s] actuator dead time, 95 % interval {td[0] * 1e3:.0f}-{td[1] * 1e3:.0f} ms'),
            ('gravity', round(max(found.gravity, 0.0), 3),
             f'[m/s^2] gravity term G, +- {found.gravity_se:.2f} (1 sigma)')],
    }
    if math.isfinite(found.lookahead):
        entries['guidance'].insert(0, (
            'lookahead', float(found.lookahead),
            f'[m] best L0 of K_GL on the fitted model, steady RMS d [m] per L0: {sweep}'))
    if not math.isfinite(found.latency):
        entries['guidance'][-1] = ('command_delay', round(delay, 4),
                                   '[s] dead time (the log has no tick latency)')
    today = datetime.date.today().isoformat()
    lines = [f'# kite_mpc: identified by `identify {source}` on {today}',
             f'# from {found.duration:.1f} s of flight, {found.commands} roll commands, '
             f'excitation {math.degrees(found.excitation):.1f} deg (5-95 %)',
             f'# turn-rate bias b = {found.bias:+.4f} rad/s (not a parameter)',
             '# a partial parameter file: load it over config/kite_mpc.yaml (--params-file)',
             '/**:', '  ros__parameters:']
    for group, items in entries.items():
        lines.append(f'    {group}:')
        for name, value, comment in items:
            text = f'{name}: {value!r}'
            if f'{group}.{name}' not in params.SPEC_BY_NAME:   # not a parameter of this version
                lines.append(f'      # {text:<28} # {comment} (no such parameter here)')
            else:
                lines.append(f'      {text:<30} # {comment}')
    return '\n'.join(lines) + '\n'


def load_values(params_file, flight):
    """Return the parameter values: the shipped YAML, the bag's recorded ones, the file."""
    from kite_mpc.evaluation.scenarios import default_config_file
    from kite_mpc.nodes import parameters as params
    values = params.load_layered(default_config_file())
    values.update({k: v for k, v in flight.parameters.items() if k in values})
    if params_file:
        try:
            values.update(params.load_yaml_values(params_file))
        except (OSError, ValueError) as exc:
            raise FlightLogError(f'cannot read --params-file {params_file}: {exc}') from exc
    return values


def main(argv=None):
    """Run ``identify``; return the exit code (2: the log cannot identify the kite)."""
    p = argparse.ArgumentParser(prog='identify', description='Fit the kite (dead time, roll '
                                'lag, turn-rate gain, gravity term, noise, best L0) to a log.')
    p.add_argument('log', help="MCAP bag with kite_state and roll_cmd")
    p.add_argument('--out', required=True, help='partial parameter file to write (YAML)')
    p.add_argument('--params-file', default='', help='the kite: tether, mass, area, density, '
                   'path (over the shipped YAML and the bag\'s recorded parameters)')
    p.add_argument('--l0-sweep', type=float, nargs='*', default=list(LOOKAHEADS),
                   help='[m] look-ahead distances flown on the fitted model (none: no sweep)')
    p.add_argument('--rate-limit', type=float, default=None,
                   help='[rad/s] rate limit of the actual roll, if known (0: none; default: '
                        'fitted among ' + ', '.join(f'{r:g}' for r in RATE_LIMITS) + ')')
    args = p.parse_args(argv)
    try:
        flight = read_flight(args.log, topics=('kite_state', 'roll_cmd', 'mpc_decision'))
        values = load_values(args.params_file, flight)
        limit = None if args.rate_limit is None else (args.rate_limit or math.inf)
        found = identify(flight, values, limit, tuple(args.l0_sweep), bool(args.l0_sweep))
        text = parameter_file(found, values, args.log)
        with open(args.out, 'w') as handle:
            handle.write(text)
    except (FlightLogError, OSError) as err:
        print(f'identify: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    print(text, end='')
    print(f'identify: wrote {args.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
