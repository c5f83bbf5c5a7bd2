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
Recorded closed-loop trajectories and the metrics computed from them.

Every metric is a pure function of a :class:`Trajectory` (arrays sampled at the
controller ticks), so tests check it against hand-computed values on synthetic
trajectories, and the headless evaluation and the ROS ``controller`` CSV
(:func:`read_csv`) are judged by the same code.

Definitions (used in the README table):

* **objective** ``J`` (:func:`closed_loop_objective`): the OCP's cost (eq. 8 with
  eq. 14 and notes §1.2, §1.3, §1.7) accumulated along the run,
  ``J = int_0^T L(d, eta2) dt + V(d(T), eta2(T))`` with ``L = running_cost`` and
  ``V = lyapunov`` from :mod:`kite_mpc.local_model`, ``v`` the speed at each tick,
  the integral by the trapezoidal rule over the ticks.
* **time to capture** ``t_c`` (:func:`capture_time`): the first tick time after which
  ``|d| < d_cap`` and ``|eta2| < eta_cap`` hold at every tick for at least
  ``dwell`` seconds; NaN if that never happens within the run.
* **RMS / max |d| after capture**: over the ticks with ``t >= t_c`` (NaN if never captured).
* **steady-state RMS d / roll rate** (:func:`steady_state`): over the ticks with
  ``t >= t_c + settle`` (``settle`` [s], default :data:`SETTLE`), so that the decay of the
  capture transient is left out; NaN if never captured or the run ends before.
* **RMS roll / roll rate**: of the commanded roll over the whole run; the rate is the
  finite difference between consecutive ticks.
* **MPC share**: the share of ticks whose published command came from the MPC.
* **step time median / p99 / late share**: of the MPC step (wall clock) against the
  deadline (the budget), over the ticks where the MPC ran.
"""

from collections import Counter
import csv
from dataclasses import dataclass, field, fields
import math

import numpy as np

from kite_mpc.local_model import lyapunov, running_cost, wrap_angle

#: Columns of the per-tick CSV the ROS ``controller`` writes (same order).
CSV_COLUMNS = ('time', 'phi', 'beta', 'd', 'eta', 'eta2', 'region', 'K_GL', 'roll_cmd',
               'law', 'reason', 'solve_time', 'objective', 'baseline_objective', 'speed')
#: Extra columns the headless evaluation records (ground truth of the simulated plant).
EXTRA_COLUMNS = ('step_time', 'd_true', 'eta2_true', 'roll', 'phi_true', 'beta_true')

#: [s] default settling time after capture before the steady-state window starts
SETTLE = 5.0

_TEXT_COLUMNS = ('law', 'reason')
_ATTR = {'K_GL': 'k_gl'}


@dataclass(frozen=True)
class CaptureParams:
    """Thresholds that define 'captured the path' (see :func:`capture_time`)."""

    d_cap: float = 5.0                   # [m] |d| below which the kite is on the path
    eta_cap: float = math.radians(10.0)  # [rad] heading error eta2 below which it is aligned
    dwell: float = 3.0                   # [s] both must hold this long without a break


@dataclass
class Trajectory:
    """
    One closed-loop run sampled at the controller ticks (arrays of equal length).

    ``d``/``eta2`` are what the controller saw (from the measurement); ``d_true`` /
    ``eta2_true`` the ground truth when a simulator knows it (metrics use the truth
    when present). ``law`` is 'mpc', 'guidance' or the name of another law per tick,
    ``reason`` the fallback reason ('' when the MPC command went out).
    """

    time: np.ndarray                 # [s]
    phi: np.ndarray                  # [rad] azimuth (measured)
    beta: np.ndarray                 # [rad] elevation (measured)
    d: np.ndarray                    # [m] cross-track distance seen by the controller
    eta: np.ndarray                  # [rad] angle from L1 to the velocity
    eta2: np.ndarray                 # [rad] heading error to the path tangent
    region: np.ndarray               # [-] 1, 2, 3 (eqs. 4-6)
    k_gl: np.ndarray                 # [rad] guidance-law roll K_GL (eq. 7)
    roll_cmd: np.ndarray             # [rad] roll command sent to the kite
    law: np.ndarray                  # which law's command went out
    reason: np.ndarray               # why the MPC command did not go out ('' if it did)
    solve_time: np.ndarray           # [s] optimizer wall time (NaN without MPC)
    objective: np.ndarray            # [-] OCP objective of the MPC solution
    baseline_objective: np.ndarray   # [-] OCP objective of the u = 0 rollout
    speed: np.ndarray                # [m/s] speed used by the controller
    step_time: np.ndarray = None     # [s] whole MPC step wall time (NaN without MPC)
    d_true: np.ndarray = None        # [m] true cross-track distance (simulator)
    eta2_true: np.ndarray = None     # [rad] true heading error (simulator)
    roll: np.ndarray = None          # [rad] actual roll of the kite (simulator)
    phi_true: np.ndarray = None      # [rad] true azimuth (simulator)
    beta_true: np.ndarray = None     # [rad] true elevation (simulator)
    meta: dict = field(default_factory=dict)  # controller, scenario, seed, lookahead, ...

    def __len__(self):
        """Return the number of ticks."""
        return len(self.time)

    @property
    def track_d(self):
        """Return the cross-track distance metrics use [m]: the truth if known."""
        return self.d if self.d_true is None else self.d_true

    @property
    def track_eta2(self):
        """Return the heading error metrics use [rad]: the truth if known."""
        return self.eta2 if self.eta2_true is None else self.eta2_true

    @property
    def track_phi(self):
        """Return the azimuth for plots [rad]: the truth if known."""
        return self.phi if self.phi_true is None else self.phi_true

    @property
    def track_beta(self):
        """Return the elevation for plots [rad]: the truth if known."""
        return self.beta if self.beta_true is None else self.beta_true

    @classmethod
    def from_rows(cls, rows, meta=None):
        """Build a trajectory from a list of dicts keyed by CSV column name."""
        columns = {}
        names = [c for c in CSV_COLUMNS + EXTRA_COLUMNS if rows and c in rows[0]]
        for name in names:
            values = [r[name] for r in rows]
            if name in _TEXT_COLUMNS:
                columns[name] = np.array(['' if v is None else str(v) for v in values],
                                         dtype=object)
            else:
                columns[name] = np.array([_to_float(v) for v in values], dtype=float)
        for name in CSV_COLUMNS:
            if name not in columns:
                if name in _TEXT_COLUMNS:
                    columns[name] = np.array([''] * len(rows), dtype=object)
                else:
                    columns[name] = np.full(len(rows), np.nan)
        kwargs = {_ATTR.get(k, k): v for k, v in columns.items()}
        return cls(meta=dict(meta or {}), **kwargs)

    def to_rows(self):
        """Return the trajectory as a list of dicts keyed by CSV column name."""
        names = list(CSV_COLUMNS) + [c for c in EXTRA_COLUMNS if getattr(self, c) is not None]
        arrays = [getattr(self, _ATTR.get(n, n)) for n in names]
        return [dict(zip(names, values)) for values in zip(*arrays)]


def _to_float(value):
    if value is None:
        return math.nan
    if isinstance(value, (int, float, np.floating, np.integer)):
        return float(value)
    text = str(value).strip()
    if text.lower() in ('', 'none', 'nan', 'null'):
        return math.nan
    return float(text)


def read_csv(filename, meta=None):
    """Read a per-tick CSV (the ROS ``controller`` record or :func:`write_csv`)."""
    with open(filename, newline='') as handle:
        rows = list(csv.DictReader(handle))
    if not rows:
        raise ValueError(f'{filename}: no ticks recorded')
    missing = [c for c in ('time', 'd', 'eta2', 'roll_cmd', 'law') if c not in rows[0]]
    if missing:
        raise ValueError(f'{filename}: missing columns {missing}')
    return Trajectory.from_rows(rows, meta=meta)


def write_csv(trajectory, filename):
    """Write a trajectory as a per-tick CSV with the ROS ``controller`` columns first."""
    rows = trajectory.to_rows()
    names = list(rows[0].keys()) if rows else list(CSV_COLUMNS)
    with open(filename, 'w', newline='') as handle:
        writer = csv.DictWriter(handle, fieldnames=names)
        writer.writeheader()
        for row in rows:
            writer.writerow({k: _fmt(v) for k, v in row.items()})


def _fmt(value):
    if isinstance(value, (float, np.floating)):
        return repr(float(value))
    return value


# --- the metrics -------------------------------------------------------------------------

def closed_loop_objective(time, d, eta2, speed, lookahead):
    """
    Return J = int L(d, eta2) dt + V(d(T), eta2(T)) along a recorded run.

    The OCP objective (eq. 8 with G = V, L = running cost; eq. 14, notes §1.2, §1.3,
    §1.7) evaluated on the closed loop: trapezoidal rule over the ticks, the speed of
    each tick in both L and V, the Lyapunov function at the last tick.
    """
    time = np.asarray(time, dtype=float)
    d = np.asarray(d, dtype=float)
    eta2 = np.asarray(eta2, dtype=float)
    speed = np.broadcast_to(np.asarray(speed, dtype=float), time.shape)
    if time.size == 0:
        return math.nan
    cost = running_cost(d, eta2, speed, lookahead)
    integral = float(np.sum(0.5 * (cost[1:] + cost[:-1]) * np.diff(time)))
    return integral + float(lyapunov(d[-1], eta2[-1], speed[-1], lookahead))


def capture_time(time, d, eta2, params=CaptureParams()):
    """
    Return the first tick time after which |d| < d_cap and |eta2| < eta_cap hold for dwell.

    Both conditions must hold at every tick in [t_c, t_c + dwell] and the run must last
    that long; NaN if no such tick exists.
    """
    time = np.asarray(time, dtype=float)
    ok = (np.abs(np.asarray(d, dtype=float)) < params.d_cap) & \
         (np.abs(wrap_angle(np.asarray(eta2, dtype=float))) < params.eta_cap)
    start = None
    for k in range(time.size):
        if not ok[k]:
            start = None
            continue
        if start is None:
            start = k
        if time[k] - time[start] >= params.dwell - 1e-9:
            return float(time[start])
    return math.nan


def rms(values):
    """Return the root mean square of ``values`` (NaN if empty)."""
    values = np.asarray(values, dtype=float)
    return float(np.sqrt(np.mean(values ** 2))) if values.size else math.nan


def after_capture(time, values, t_capture):
    """Return the samples of ``values`` with time >= t_capture (empty if never captured)."""
    time = np.asarray(time, dtype=float)
    values = np.asarray(values, dtype=float)
    if not math.isfinite(t_capture):
        return values[:0]
    return values[time >= t_capture - 1e-12]


def steady_state(time, values, t_capture, settle=SETTLE):
    """Return the samples of ``values`` with time >= t_capture + settle (empty if none)."""
    return after_capture(time, values, t_capture + settle)


def rate(time, values):
    """Return the finite-difference rate between consecutive ticks [unit/s]."""
    time = np.asarray(time, dtype=float)
    values = np.asarray(values, dtype=float)
    return np.diff(values) / np.diff(time)


def lap_rms(time, values, speed, path_length):
    """
    Return (lap duration [s], (n,) RMS of ``values`` per whole lap): the learning curve.

    A lap is ``path_length`` [m] at the run's mean ``speed`` [m/s]; the steady window
    of the learning runs starts at the third lap (``2 * duration``; docs/learning.md).
    """
    time, values = np.asarray(time, dtype=float), np.asarray(values, dtype=float)
    v = float(np.nanmean(np.asarray(speed, dtype=float)))
    if not (v > 0.0 and path_length > 0.0) or time.size == 0:
        return math.nan, np.zeros(0)
    lap = path_length / v
    laps = int((time[-1] - time[0]) // lap)
    start = time[0]
    return lap, np.array([rms(values[(time >= start + i * lap) & (time < start + (i + 1) * lap)])
                          for i in range(laps)])


def mpc_share(law):
    """Return the share of ticks whose command came from the MPC ('mpc')."""
    law = np.asarray(law, dtype=object)
    return float(np.mean(law == 'mpc')) if law.size else math.nan


def fallback_counts(law, reason):
    """Return {reason: ticks} for the ticks where the MPC ran but its command did not go out."""
    return dict(Counter(str(r) for lw, r in zip(law, reason)
                        if lw != 'mpc' and str(r) not in ('', 'nan', 'None')))


def step_time_stats(step_time, deadline):
    """Return (median, p99, share over the deadline) of the finite MPC step times [s]."""
    t = np.asarray(step_time, dtype=float)
    t = t[np.isfinite(t)]
    if t.size == 0:
        return math.nan, math.nan, math.nan
    late = float(np.mean(t > deadline)) if math.isfinite(deadline) else math.nan
    return float(np.median(t)), float(np.percentile(t, 99)), late


@dataclass(frozen=True)
class Tracking:
    """How a run tracked: the figures ``evaluate`` and ``report`` both judge (one code)."""

    capture_time: float           # [s] time to capture (NaN: not captured)
    rms_d: float                  # [m] RMS |d| after capture
    max_d: float                  # [m] max |d| after capture
    steady_rms_d: float           # [m] RMS |d| for t >= t_c + settle
    rms_roll_rate: float          # [rad/s] RMS roll-command rate, whole run
    steady_rms_roll_rate: float   # [rad/s] RMS roll-command rate, the steady window


def tracking(time, d, eta2, roll_cmd, capture=CaptureParams(), settle=SETTLE):
    """
    Return the :class:`Tracking` of one run (``d``, ``eta2``: the ones judged).

    The steady window starts ``settle`` [s] after the capture (:func:`steady_state`); the
    roll-command rate is the finite difference between consecutive ticks (:func:`rate`),
    each rate counted at the later tick. Ticks of one time (a ROS tick that answered the
    same state again: tick times are the stamps of the states) count once, the last.
    """
    time = np.asarray(time, dtype=float)
    t_c = capture_time(time, d, eta2, capture)
    d_after = np.abs(after_capture(time, d, t_c))
    last = np.append(time[1:] > time[:-1], True) if time.size else np.zeros(0, dtype=bool)
    t_r, roll = time[last], np.asarray(roll_cmd, dtype=float)[last]
    roll_rate = rate(t_r, roll) if t_r.size > 1 else np.zeros(0)
    return Tracking(
        capture_time=t_c, rms_d=rms(d_after),
        max_d=float(np.max(d_after)) if d_after.size else math.nan,
        steady_rms_d=rms(steady_state(time, d, t_c, settle)),
        rms_roll_rate=rms(roll_rate),
        steady_rms_roll_rate=rms(steady_state(t_r[1:], roll_rate, t_c, settle)))


@dataclass(frozen=True)
class RunMetrics:
    """The README table's numbers for one run (NaN where a metric does not apply)."""

    objective: float           # [-] closed_loop_objective J
    capture_time: float        # [s] time to capture (NaN: not captured)
    captured: bool             # [-] captured within the run
    rms_d: float               # [m] RMS |d| after capture
    max_d: float               # [m] max |d| after capture
    rms_roll: float            # [rad] RMS commanded roll
    rms_roll_rate: float       # [rad/s] RMS commanded roll rate
    mpc_share: float           # [-] share of ticks with the MPC command out (NaN: no MPC)
    step_median: float         # [s] median MPC step time
    step_p99: float            # [s] 99th percentile of the MPC step time
    late_share: float          # [-] share of MPC steps over the deadline
    fallbacks: tuple = ()      # ((reason, ticks), ...) sorted by reason
    duration: float = math.nan  # [s] last tick time - first tick time
    ticks: int = 0              # [-] number of ticks
    steady_rms_d: float = math.nan          # [m] RMS |d| for t >= t_c + settle
    steady_rms_roll_rate: float = math.nan  # [rad/s] RMS roll-command rate, same window


def run_metrics(trajectory, lookahead, deadline=math.nan, capture=CaptureParams(),
                uses_mpc=None, settle=SETTLE):
    """
    Return the :class:`RunMetrics` of a trajectory.

    ``lookahead`` is L0 [m] (for J: the paper's measure at that stated L0, whatever L0
    the controller flew with); ``deadline`` the MPC budget [s]; ``uses_mpc`` says whether
    the MPC ran (default: some tick has a finite solve or step time); ``settle`` [s] the
    settling time of the steady-state window (:func:`steady_state`).
    """
    tr = trajectory
    d, eta2 = tr.track_d, tr.track_eta2
    figures = tracking(tr.time, d, eta2, tr.roll_cmd, capture, settle)
    t_c = figures.capture_time
    step = tr.step_time if tr.step_time is not None else tr.solve_time
    if uses_mpc is None:
        uses_mpc = bool(np.any(np.isfinite(step)) or np.any(np.asarray(tr.law) == 'mpc'))
    median, p99, late = step_time_stats(step, deadline) if uses_mpc else (math.nan,) * 3
    return RunMetrics(
        objective=closed_loop_objective(tr.time, d, eta2, tr.speed, lookahead),
        capture_time=t_c,
        captured=math.isfinite(t_c),
        rms_d=figures.rms_d,
        max_d=figures.max_d,
        rms_roll=rms(tr.roll_cmd),
        rms_roll_rate=figures.rms_roll_rate,
        mpc_share=mpc_share(tr.law) if uses_mpc else math.nan,
        step_median=median,
        step_p99=p99,
        late_share=late,
        fallbacks=tuple(sorted(fallback_counts(tr.law, tr.reason).items())),
        duration=float(tr.time[-1] - tr.time[0]) if len(tr) else math.nan,
        ticks=len(tr),
        steady_rms_d=figures.steady_rms_d,
        steady_rms_roll_rate=figures.steady_rms_roll_rate,
    )


def metric_names():
    """Return the field names of :class:`RunMetrics` in table order."""
    return [f.name for f in fields(RunMetrics)]
