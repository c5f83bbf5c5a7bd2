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
The fits of ``identify``: the actuator (dead time, lag, rate limit) and the turn rate.

**Model.** Heading chi and speed v from the measured velocity (``v_east = r cos(beta)
phi_dot = v sin(chi)``, ``v_north = r beta_dot = v cos(chi)``). The actual roll follows the
command through a dead time T_d and a first-order lag T_r whose rate is limited to R::

    psi_dot = clip((u(t - T_d) - psi) / T_r, -R, R)

and the turn rate is eq. (1) with the geodesic term of the sphere and gravity's::

    chi_dot = K(v) v sin(psi) + (v / r) tan(beta) sin(chi) + G cos(beta) sin(chi) / v + b

``K = F_lift / (m v^2)`` [1/m] is the turn-rate gain, ``G`` [m/s^2] the gravity term, ``b``
[rad/s] a constant turn-rate bias; ``K(v) = K + K' (v - v_median)``.

**Joint fit.** Integrated over windows of ``WINDOW`` s the law is linear in (K, G, b, K')
for given (T_d, T_r, R): least squares per point. The three actuator values are searched
jointly (:func:`fit_actuator_and_turn_rate`): the simulated actuator carries the rate
limit inside it (one pass simulates every (T_r, R) pair of a stage at once; the dead time
shifts it), on a grid that zooms in three stages to 1 ms, 6 % of the lag and 8 % of the
limit around the best, on the high-passed windows (:meth:`TurnRateFit.solve`: in closed
loop the slow model mismatch correlates with the commands). Intervals: the profile
likelihood -- every point evaluated whose residual lies within the 95 % bound, projected
on each value. The rate limit is *not identifiable* when the bound holds a point without
limit (the log never drives the actuator into it): ``rate_limit`` is then inf.
"""

from dataclasses import dataclass
import math

import numpy as np

from kite_mpc.flightlog.log import FlightLogError, require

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
#: [rad/s] rate limits of the actual roll of the joint search's first stage (and none)
RATE_GRID = np.geomspace(0.2, 4.0, 14)
#: [m/s] samples slower than this are left out (the heading is undefined)
MIN_SPEED = 3.0
#: [-] chi-square quantile (1 degree of freedom, 95 %) of the profile intervals
CHI2_95 = 3.84
#: [s] dead times of the joint (dead time, lag) grid of the profile intervals
PROFILE_DEAD_TIMES = np.arange(0.0, 0.3001, 0.005)
#: [s] lags of that grid
PROFILE_LAGS = np.geomspace(0.03, 1.5, 41)
#: [s] widest 95 % interval of the dead time, [-] of the lag (relative to it), of a log
#: that pins them down each (three times the tolerance of benchmarks/identification.py:
#: its `excite` rate flights gave at most 35 ms and 55 %, its 90 s K_GL-only flights at
#: least 70 ms); wider: not identifiable alone (only the pair is), and they "trade off"
#: where their correlation over the 95 % region is below TRADE_OFF_CORRELATION
SEPARABLE_DEAD_TIME = 0.060
SEPARABLE_LAG = 0.75
TRADE_OFF_CORRELATION = -0.5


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

def actuator_response(cmd_t, cmd_u, t_end, lags, rate_limits=math.inf, step=ACTUATOR_STEP,
                      on_command=False):
    """
    Return (grid [s], psi [len(lags), len(grid)]): the actual roll for each lag, no dead time.

    The command is held between its receive times (0 before the first); psi starts at the
    first command; each step is exact for the lag (``psi += (u - psi)(1 - exp(-h/T))``),
    then limited to the rate limit [rad/s] (one per lag, or one for all; inf: none).
    ``on_command``: the limit acts on the command before the lag instead (a slew-limited
    command, as the MPC's model has ``kite.roll_rate_max``).
    """
    grid = np.arange(0.0, t_end + step, step)
    idx = np.searchsorted(cmd_t, grid, side='right') - 1
    u = np.where(idx >= 0, cmd_u[np.maximum(idx, 0)], 0.0)
    lags = np.asarray(lags, dtype=float)
    a = 1.0 - np.exp(-step / lags)
    limit = np.broadcast_to(np.asarray(rate_limits, dtype=float), lags.shape) * step
    psi = np.empty((grid.size, lags.size))
    x = np.full(lags.size, float(u[0]))
    slewed = x.copy()
    limited = bool(np.any(np.isfinite(limit)))
    for k in range(grid.size):
        psi[k] = x
        if on_command and limited:
            slewed = slewed + np.clip(u[k] - slewed, -limit, limit)
            x = x + (slewed - x) * a
            continue
        dx = (u[k] - x) * a
        x = x + (np.clip(dx, -limit, limit) if limited else dx)
    return grid, np.ascontiguousarray(psi.T)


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
        """Return x minus its centred moving average over about ``highpass`` s (last axis)."""
        h = self._half
        n = x.shape[-1]
        c = np.concatenate((np.zeros(x.shape[:-1] + (1,)), np.cumsum(x, axis=-1)), axis=-1)
        k = np.arange(n)
        lo, hi = np.maximum(k - h, 0), np.minimum(k + h + 1, n)
        return x - (c[..., hi] - c[..., lo]) / (hi - lo)

    def highpass_rss(self, psi_rows, gains=False):
        """
        Return the residual sum of squares of the high-passed fit for each row of rolls.

        ``psi_rows`` [n, states]: the actual roll at the states for n candidates; the same
        least squares as ``solve(..., highpass=True)``, by the normal equations at once.
        ``gains``: return (RSS, the turn-rate gain K of each row's fit).
        """
        d = self.data
        lateral = d.v * np.sin(psi_rows)
        dt = np.diff(d.t)

        def windows(y):
            c = np.zeros_like(y)
            c[:, 1:] = np.cumsum(0.5 * (y[:, 1:] + y[:, :-1]) * dt, axis=1)
            return self._highpass(c[:, self.j] - c[:, self.i])
        x0, x2 = windows(lateral), windows(lateral * (d.v - self.speed))
        g, y = self._grav_hp, self._y_hp
        cols = (x0, np.broadcast_to(g, x0.shape), x2)
        gram = np.empty((len(x0), 3, 3))
        rhs = np.empty((len(x0), 3))
        for a in range(3):
            rhs[:, a] = cols[a] @ y
            for b in range(a, 3):
                gram[:, a, b] = gram[:, b, a] = np.einsum('ij,ij->i', cols[a], cols[b])
        coef = np.linalg.solve(gram + 1e-12 * np.eye(3), rhs[..., None])[..., 0]
        rss = float(y @ y) - np.einsum('ij,ij->i', coef, rhs)
        return (rss, coef[:, 0]) if gains else rss

    def highpass_residuals(self, psi_at_states):
        """Return the residuals of the high-passed fit (those :meth:`highpass_rss` sums)."""
        coef, _, _ = self.solve(psi_at_states, highpass=True)
        d = self.data
        lateral = d.v * np.sin(psi_at_states)
        c = _cumulative(d.t, lateral)
        c_slope = _cumulative(d.t, lateral * (d.v - self.speed))
        X = np.column_stack([self._highpass(c[self.j] - c[self.i]), self._grav_hp,
                             self._highpass(c_slope[self.j] - c_slope[self.i])])
        return self._y_hp - X @ coef

    def effective_samples(self, residuals):
        """
        Return the number of independent residuals: N over their correlation time.

        The integrated autocorrelation time (samples) of ``residuals``, summed over the
        initial positive lags, never below the window's own overlap ``m`` (white noise
        through the window: exactly m). The closed loop's model mismatch leaves slow
        residuals: counting them as N / m independent ones made the 95 % intervals
        exclude the truth.
        """
        r = np.asarray(residuals, dtype=float) - float(np.mean(residuals))
        n = r.size
        var = float(r @ r) / max(n, 1)
        if n < 4 or var <= 0.0:
            return float(max(1, n // self.m))
        size = 1 << int(math.ceil(math.log2(2 * n)))
        spectrum = np.fft.rfft(r, size)
        acf = np.fft.irfft(spectrum * np.conj(spectrum), size)[:n] / (var * n)
        tau = 1.0
        for k in range(1, min(n // 4, 20 * self.m)):
            if acf[k] <= 0.0:
                break
            tau += 2.0 * acf[k]
        return float(max(1.0, n / max(tau, float(self.m))))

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


@dataclass
class ActuatorFit:
    """The joint fit's result: each actuator value with its 95 % profile interval."""

    dead_time: float                     # [s]
    dead_time_interval: tuple
    roll_lag: float                      # [s]
    roll_lag_interval: tuple
    rate_limit: float                    # [rad/s] inf: none found (or not identifiable)
    rate_limit_interval: tuple           # (low, inf): not identifiable
    rate_on_command: bool                # [-] the limit fits best on the command (slew)
    saturation: float                    # [-] share of the flight the limit binds
    coef: np.ndarray                     # (K, G, b, K') of the full band
    se: np.ndarray                       # their standard errors
    r2: float                            # [-] of the full-band fit
    correlation: float = math.nan        # [-] of dead time and lag over the 95 % region
    widening: float = math.nan           # [-] profile over conditional interval (the larger)
    separable: bool = True               # [-] the log pins dead time and lag down each
    delay_interval: tuple = (math.nan, math.nan)   # [s] of dead time + lag (95 %)
    gain_interval: tuple = (math.nan, math.nan)    # [1/m] of K over the 95 % region
    effective_samples: float = math.nan  # [-] independent residuals behind the bound

    @property
    def rate_identifiable(self):
        """Return True when the log pins the rate limit down (its interval is bounded)."""
        return math.isfinite(self.rate_limit_interval[1])


def _evaluate(fit, data, dead_times, lags, rates, on_command=False):
    """
    Return the rows (T_d, T_r, R, RSS, K) of every dead time with every (lag, rate) pair.

    K: the turn-rate gain of the high-passed fit at that point.

    One actuator pass simulates all pairs; each dead time shifts it (shift-invariant).
    """
    dead_times = np.unique(np.clip(np.asarray(dead_times, dtype=float), 0.0, None))
    lags, rates = (np.asarray(a, dtype=float) for a in (lags, rates))
    grid, psi = actuator_response(data.cmd_t, data.cmd_u, data.t[-1], lags, rates,
                                  on_command=on_command)
    rows = []
    for td in dead_times:
        rss, gain = fit.highpass_rss(delayed(grid, psi, data.t, td), gains=True)
        rows.extend(zip(np.full(len(lags), td), lags, rates, rss, gain))
    return np.array(rows, dtype=float)


def delayed(grid, psi, t, dead_time):
    """
    Return the rolls ``psi`` [pairs, len(grid)] at the times ``t`` - ``dead_time`` [s].

    Linear interpolation on the uniform ``grid`` of :func:`actuator_response`: one index
    and weight for all pairs (clamped to the grid's ends).
    """
    at = np.clip((t - dead_time) / (grid[1] - grid[0]), 0.0, grid.size - 1.000001)
    k = at.astype(int)
    w = at - k
    return psi[:, k] * (1.0 - w) + psi[:, k + 1] * w


def _pairs(lags, rates):
    lag, rate = np.meshgrid(np.asarray(lags, float), np.asarray(rates, float), indexing='ij')
    return lag.ravel(), rate.ravel()


def _around(rate, factors):
    """Return the rates of a zoom stage around ``rate`` (around no limit: the largest)."""
    if not math.isfinite(rate):
        return np.concatenate((RATE_GRID[-3:], [math.inf]))
    return rate * np.asarray(factors)


def _interval(values, inside):
    v = values[inside]
    return (float(v.min()), float(v.max())) if v.size else (math.nan, math.nan)


def _joint(fit, data, start, rate_limit, on_command):
    """Return (every row evaluated, the best (T_d, T_r, R)) of the joint search."""
    given = rate_limit is not None
    rates0 = [rate_limit] if given else np.concatenate((RATE_GRID, [math.inf]))
    # a rate limit delays like a dead time: the first stage reaches down to none
    stages = ((np.arange(-start[0], 0.0401, 0.01), np.geomspace(0.4, 2.5, 13), None),
              (np.arange(-0.015, 0.01501, 0.0025), np.geomspace(0.8, 1.25, 7),
               np.geomspace(0.75, 1.33, 7)),
              (np.arange(-0.004, 0.00401, 0.001), np.geomspace(0.94, 1.06, 5),
               np.geomspace(0.92, 1.08, 5)))
    rows, best = [], start + (math.inf,)
    for shifts, lag_factors, rate_factors in stages:
        rates = rates0 if rate_factors is None or given else _around(best[2], rate_factors)
        lags, rs = _pairs(best[1] * lag_factors, rates)
        rows.append(_evaluate(fit, data, best[0] + shifts, lags, rs, on_command))
        allrows = np.concatenate(rows)
        best = tuple(allrows[int(np.argmin(allrows[:, 3])), :3])
    # one-dimensional scans at the best, so that wide intervals are not cut by the zoom
    td, lag, rate = best
    rows.append(_evaluate(fit, data, DEAD_TIMES, [lag], [rate], on_command))
    rows.append(_evaluate(fit, data, [td], LAGS, np.full(len(LAGS), rate), on_command))
    if not given:
        scan = np.concatenate((RATE_GRID, [math.inf]))
        rows.append(_evaluate(fit, data, [td], np.full(len(scan), lag), scan, on_command))
    return np.concatenate(rows), best


def _saturation(data, lag, rate, on_command):
    """Return the share of the flight the rate limit binds (of the roll or the command)."""
    if not math.isfinite(rate):
        return 0.0
    if not on_command:
        _, psi = actuator_response(data.cmd_t, data.cmd_u, data.t[-1], [lag], [rate])
        return float(np.mean(np.abs(np.diff(psi[0])) >= 0.999 * rate * ACTUATOR_STEP))
    grid = np.arange(0.0, data.t[-1] + ACTUATOR_STEP, ACTUATOR_STEP)
    idx = np.maximum(np.searchsorted(data.cmd_t, grid, side='right') - 1, 0)
    u, x, bound, step = data.cmd_u[idx], float(data.cmd_u[0]), 0, rate * ACTUATOR_STEP
    for uk in u:
        bound += abs(uk - x) > step
        x += min(step, max(-step, uk - x))
    return bound / len(u)


def _roll_at_states(data, td, lag, rate, on_command):
    """Return the simulated actual roll at the state stamps for (T_d, T_r, R)."""
    grid, psi = actuator_response(data.cmd_t, data.cmd_u, data.t[-1], [lag], [rate],
                                  on_command=on_command)
    return np.interp(data.t - td, grid, psi[0])


def _width(values):
    return float(values.max() - values.min()) if values.size else 0.0


def _separable(grid_rows, allrows, inside_all, cond_td, cond_lag, bound, best_rss, lag):
    """
    Return (correlation, widening, separable): how far dead time and lag trade off.

    ``correlation``: of T_d and T_r over the points of the joint grid inside the 95 %
    bound (a long ridge T_d + T_r = const: near -1); ``widening``: the profile interval
    (the other refit) over the conditional one (the other held at the best), the larger
    of the two; ``separable`` where the profile intervals are no wider than
    SEPARABLE_DEAD_TIME and SEPARABLE_LAG x the lag: each value then means
    what it says; otherwise only their pair does (the one that predicts the flight best).
    """
    inside = grid_rows[:, 3] <= best_rss * bound
    corr = math.nan
    if inside.sum() >= 3:
        a, b = grid_rows[inside, 0], grid_rows[inside, 1]
        if a.std() > 0.0 and b.std() > 0.0:
            corr = float(np.corrcoef(a, b)[0, 1])
    td_step = float(PROFILE_DEAD_TIMES[1] - PROFILE_DEAD_TIMES[0])
    lag_step = lag * (float(PROFILE_LAGS[1] / PROFILE_LAGS[0]) - 1.0)
    prof_td, prof_lag = _width(allrows[inside_all, 0]), _width(allrows[inside_all, 1])
    c_td = _width(cond_td[cond_td[:, 3] <= best_rss * bound, 0])
    c_lag = _width(cond_lag[cond_lag[:, 3] <= best_rss * bound, 1])
    widening = max(prof_td / max(c_td, td_step), prof_lag / max(c_lag, lag_step))
    separable = not (prof_td > SEPARABLE_DEAD_TIME or prof_lag > SEPARABLE_LAG * lag)
    return corr, float(widening), bool(separable)


def fit_actuator_and_turn_rate(data, rate_limit=None):
    """
    Return the ActuatorFit of a flight: T_d, T_r, R jointly, then K, G, b, K'.

    ``rate_limit`` [rad/s]: None fits it, a value (inf: none) holds it. A coarse (T_d, T_r)
    grid without a limit sets the high-pass; then three joint stages, each around the best
    of the one before, for the limit on the roll and on the command (the command's where
    it fits better beyond the 95 % bound); then the joint (T_d, T_r) grid at the limit
    found, so that the intervals are profile-likelihood ones (each value with the other
    refit): every point evaluated inside the bound, projected. The bound counts the
    independent residuals (:meth:`TurnRateFit.effective_samples`), not the windows. A
    limit the bound cannot tell from none is not identifiable: then T_d and T_r are those
    of the model without a limit. Where the region is wide (:func:`_separable`) the log
    cannot tell dead time from lag: not ``separable``; the best pair stays.
    """
    first = TurnRateFit(data)
    coarse = _evaluate(first, data, DEAD_TIMES, LAGS, np.full(len(LAGS), math.inf))
    td0, lag0 = coarse[int(np.argmin(coarse[:, 3])), :2]
    # the high-pass scaled to the response found: slow actuators keep their slow part
    fit = TurnRateFit(data, highpass=float(np.clip(4.0 * (td0 + lag0), HIGHPASS,
                                                   3.0 * HIGHPASS)))
    roll, command = (_joint(fit, data, (td0, lag0), rate_limit, on) for on in (False, True))
    # the bound from the residuals' own correlation time at the best fit
    n_eff = fit.effective_samples(fit.highpass_residuals(
        _roll_at_states(data, *roll[1], False)))
    bound = 1.0 + CHI2_95 / n_eff
    # the limit on the command only where it fits clearly better (beyond the 95 % bound)
    on_command = command[0][:, 3].min() * bound < roll[0][:, 3].min() and \
        math.isfinite(command[1][2])
    allrows, (td, lag, rate) = command if on_command else roll
    best_rss = float(allrows[:, 3].min())
    inside = allrows[:, 3] <= best_rss * bound
    rate_int = _interval(allrows[:, 2], inside)
    if not math.isfinite(rate_int[1]) and math.isfinite(rate):
        # not identifiable: T_d and T_r of the model without a limit, as the file has it
        allrows, (td, lag, rate) = _joint(fit, data, (td0, lag0), math.inf, False)
        on_command = False
    # the joint grid (profile intervals) and the scans of one with the other held
    grid_rows = _evaluate(fit, data, PROFILE_DEAD_TIMES, PROFILE_LAGS,
                          np.full(len(PROFILE_LAGS), rate), on_command)
    if grid_rows[:, 3].min() < allrows[:, 3].min():
        # the zoom found a local minimum on a ridge: refine around the grid's best
        gtd, glag = grid_rows[int(np.argmin(grid_rows[:, 3])), :2]
        fine = _evaluate(fit, data, gtd + np.arange(-0.005, 0.00501, 0.001),
                         glag * np.geomspace(0.94, 1.06, 7), np.full(7, rate), on_command)
        allrows = np.concatenate((allrows, fine))
        td, lag = allrows[int(np.argmin(allrows[:, 3])), :2]
    cond_td = _evaluate(fit, data, PROFILE_DEAD_TIMES, [lag], [rate], on_command)
    cond_lag = _evaluate(fit, data, [td], PROFILE_LAGS, np.full(len(PROFILE_LAGS), rate),
                         on_command)
    allrows = np.concatenate((allrows, grid_rows, cond_td, cond_lag))
    best_rss = float(allrows[:, 3].min())
    inside = allrows[:, 3] <= best_rss * bound
    corr, widening, separable = _separable(grid_rows, allrows, inside, cond_td, cond_lag,
                                           bound, best_rss, lag)
    coef, rss, cov = fit.solve(_roll_at_states(data, td, lag, rate, on_command))
    total = float(np.sum((fit.y - fit.y.mean()) ** 2))
    delay = allrows[inside, 0] + allrows[inside, 1]
    # the gain's profile interval: K over the 95 % region, relative to K at the best
    k_best = float(allrows[int(np.argmin(allrows[:, 3])), 4])
    k_lo, k_hi = (float(coef[0]) * float(x) / k_best
                  for x in _interval(allrows[:, 4], inside)) if k_best > 0.0 \
        else (math.nan, math.nan)
    return ActuatorFit(
        dead_time=float(td), dead_time_interval=_interval(allrows[:, 0], inside),
        roll_lag=float(lag), roll_lag_interval=_interval(allrows[:, 1], inside),
        rate_limit=float(rate) if math.isfinite(rate_int[1]) else math.inf,
        rate_limit_interval=rate_int, rate_on_command=bool(on_command),
        saturation=_saturation(data, lag, rate, on_command), coef=coef,
        se=np.sqrt(np.maximum(np.diag(cov), 0.0)),
        r2=1.0 - rss / total if total > 0 else math.nan, correlation=corr,
        widening=widening,
        separable=separable, delay_interval=(float(delay.min()), float(delay.max())),
        gain_interval=(k_lo, k_hi),
        effective_samples=float(n_eff))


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
