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
One flight read from an MCAP bag or from the mpc node's per-tick CSV, as arrays.

From a bag (the package's recorder, ``evaluate --save-runs`` or ``ros2 bag record -s mcap`` of
the package's topics, in any namespace):

* ``ticks``: one row per MPC tick from ``mpc_decision`` (law, reason, roll_cmd, K_GL, solve
  time, objectives, the stamp of the state it answered), joined by that stamp to
  ``guidance`` (d, eta, eta2, region, speed) and ``kite_state`` (phi, beta) -- the columns of
  the per-tick CSV, as a :class:`~kite_mpc.evaluation.metrics.Trajectory`;
* ``states`` (``kite_state``), ``true_states`` (``kite_state_true``), ``estimates``
  (``kite_state_estimate``): stamp [s] and the named values;
* ``commands``: every ``roll_cmd`` with its receive time [s];
* ``parameters``: the ``kite_mpc_parameters`` metadata record, if any.

Tick times are the stamps of the states the ticks answered, from the first tick's: the
same axis from a bag and from the CSV (its ``stamp`` column). The latency of a tick is
the receive time of its roll_cmd minus that stamp (bag; the recorder's clock) or the
publication time minus it (CSV).
"""

import ast
import csv
from dataclasses import dataclass, field
import math
from typing import Dict, Optional

import numpy as np

from kite_mpc import bag
from kite_mpc.evaluation.metrics import Trajectory
from kite_mpc.evaluation.run_bag import match_commands


class FlightLogError(ValueError):
    """A flight log that cannot be used for what was asked (the message says what is missing)."""


@dataclass
class Series:
    """Stamped samples of named values (arrays of equal length)."""

    time: np.ndarray                      # [s] stamp (or receive time)
    values: Dict[str, np.ndarray]         # name -> samples

    def __len__(self):
        """Return the number of samples."""
        return len(self.time)

    def __getitem__(self, name):
        """Return the samples of ``name``."""
        return self.values[name]


@dataclass
class Flight:
    """What a log holds (None where it does not)."""

    source: str
    ticks: Optional[Trajectory] = None            # per-tick rows, time from the first tick
    latency: Optional[np.ndarray] = None          # [s] per tick
    t0: float = math.nan                          # [s] stamp of the first tick (epoch)
    states: Optional[Series] = None               # kite_state: phi, beta, phi_dot, beta_dot
    true_states: Optional[Series] = None          # kite_state_true: + heading, speed, roll
    estimates: Optional[Series] = None            # kite_state_estimate
    commands: Optional[Series] = None             # roll_cmd: 'roll' by receive time
    parameters: Dict[str, object] = field(default_factory=dict)
    truncated: bool = False                       # the bag ends without its summary
    topics: Dict[str, str] = field(default_factory=dict)


def is_bag(path):
    """Return whether ``path`` (a file, or a rosbag2 folder's) starts with the MCAP magic."""
    from kite_mpc.bag_folder import storage_file
    try:
        with open(storage_file(path), 'rb') as handle:
            return handle.read(len(bag.MCAP_MAGIC)) == bag.MCAP_MAGIC
    except OSError as exc:
        raise FlightLogError(f'cannot read {path!r}: {exc}') from exc


def read_flight(path, topics=None):
    """Return the :class:`Flight` of a bag or a per-tick CSV (FlightLogError if neither)."""
    if is_bag(path):
        return read_bag(path, topics)
    return read_tick_csv(path)


# --------------------------------------------------------------------------- CSV

def read_tick_csv(path):
    """Return the Flight of a per-tick CSV (``record_file``): ticks and latency only."""
    try:
        with open(path, newline='') as handle:
            rows = list(csv.DictReader(handle))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise FlightLogError(f'{path}: not a per-tick CSV nor an MCAP bag ({exc})') from exc
    if not rows:
        raise FlightLogError(f'{path}: no ticks recorded')
    missing = [c for c in ('time', 'd', 'eta2', 'roll_cmd', 'law') if c not in rows[0]]
    if missing:
        raise FlightLogError(f'{path}: not a per-tick CSV (missing columns {missing})')
    try:
        tr = Trajectory.from_rows(rows, meta={'source': str(path)})
        if 'stamp' in rows[0]:
            stamps = np.array([float(r['stamp']) for r in rows])
        else:
            stamps = tr.time.astype(float)
        latency = (np.array([float(r['latency']) for r in rows]) if 'latency' in rows[0]
                   else np.full(len(rows), math.nan))
    except ValueError as exc:
        raise FlightLogError(f'{path}: unreadable value ({exc})') from exc
    t0 = float(stamps[0])
    tr.time = stamps - t0
    return Flight(source=str(path), ticks=tr, latency=latency, t0=t0)


# --------------------------------------------------------------------------- bag

def _named(msg):
    """Return {name: position} of a JointState."""
    return dict(zip(msg.name, msg.position))


def _stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def _stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def _series(rows, names):
    if not rows:
        return None
    rows.sort(key=lambda r: r[0])
    time = np.array([r[0] for r in rows])
    return Series(time=time, values={n: np.array([r[1].get(n, math.nan) for r in rows])
                                     for n in names})


def _parameters(metadata):
    values = {}
    for key, text in (metadata.get('kite_mpc_parameters') or {}).items():
        try:
            values[key] = ast.literal_eval(text)
        except (ValueError, SyntaxError):
            values[key] = text
    return values


_STATE = ('azimuth', 'elevation')
_FULL = ('azimuth', 'elevation', 'heading', 'speed', 'roll')


def read_bag(path, topics=None):
    """Return the Flight of an MCAP bag (see the module docstring)."""
    wanted = topics or ('kite_state', 'kite_state_true', 'kite_state_estimate', 'guidance',
                        'roll_cmd', 'mpc_decision')
    result = bag.ReadResult()
    states, true, est, commands = [], [], [], []
    guidance, decisions, where = {}, [], {}
    kinds = {}            # recorded topic -> which of the package's topics it is
    order = ('roll_cmd', 'mpc_decision', 'guidance', 'kite_state_true', 'kite_state_estimate',
             'kite_state')

    def kind_of(topic):
        if topic not in kinds:
            kinds[topic] = next((k for k in order if bag.topic_matches(topic, k)), '')
        return kinds[topic]
    try:
        for m in bag.read_messages(path, wanted, result):
            kind = kind_of(m.topic)
            msg = m.message
            if kind == 'roll_cmd':
                commands.append((m.log_time * 1e-9, {'roll': float(msg.data)}))
            elif kind == 'mpc_decision':
                for status in msg.status:
                    if status.name.endswith('decision'):
                        values = {kv.key: kv.value for kv in status.values}
                        decisions.append((_stamp_ns(msg), m.log_time * 1e-9, values))
            elif kind == 'guidance':
                guidance[_stamp_ns(msg)] = _named(msg)
            elif kind:
                named = _named(msg)
                named.update({n + '_rate': v for n, v in zip(msg.name, msg.velocity)})
                row = (_stamp(msg), named)
                if kind == 'kite_state_true':
                    true.append(row)
                elif kind == 'kite_state_estimate':
                    est.append(row)
                else:
                    states.append(row)
                    where[_stamp_ns(msg)] = (named['azimuth'], named['elevation'])
    except bag.BagError as exc:
        raise FlightLogError(str(exc)) from exc
    rates = ('azimuth_rate', 'elevation_rate')
    flight = Flight(source=str(path), truncated=result.truncated, topics=result.topics,
                    parameters=_parameters(result.metadata),
                    states=_series(states, _STATE + rates),
                    true_states=_series(true, _FULL + rates),
                    estimates=_series(est, _FULL + rates),
                    commands=_series(commands, ('roll',)))
    if decisions:
        _ticks(flight, decisions, guidance, where)
    return flight


def _num(values, key):
    try:
        return float(values.get(key, 'nan'))
    except ValueError:
        return math.nan


def _ticks(flight, decisions, guidance, where):
    """Build the per-tick Trajectory of the decisions, joined to guidance and kite_state."""
    decisions.sort(key=lambda d: d[0])
    rows = []
    for stamp_ns, _, v in decisions:   # the header stamp: the state's, exactly
        g = guidance.get(stamp_ns, {})
        phi, beta = where.get(stamp_ns, (math.nan, math.nan))
        reason = v.get('reason', '')
        rows.append({'time': stamp_ns * 1e-9, 'phi': phi, 'beta': beta,
                     'd': g.get('d', math.nan), 'eta': g.get('eta', math.nan),
                     'eta2': g.get('eta2', math.nan), 'region': g.get('region', math.nan),
                     'K_GL': _num(v, 'K_GL'), 'roll_cmd': _num(v, 'roll_cmd'),
                     'law': v.get('law', ''), 'reason': '' if reason == 'none' else reason,
                     'solve_time': _num(v, 'solve_time'), 'objective': _num(v, 'objective'),
                     'baseline_objective': _num(v, 'baseline_objective'),
                     'speed': g.get('speed', math.nan), 'step_time': _num(v, 'step_time')})
    tr = Trajectory.from_rows(rows, meta={'source': flight.source})
    t0 = float(tr.time[0])
    flight.t0 = t0
    stamps = tr.time.copy()
    tr.time = tr.time - t0
    flight.ticks = tr
    commands = flight.commands
    times, values = ((commands.time, commands['roll']) if commands is not None
                     and len(commands) else (np.zeros(0), np.zeros(0)))
    flight.latency, sent = match_commands(stamps, np.array([d[1] for d in decisions]),
                                          tr.roll_cmd, times, values)
    # the roll_cmd message itself where matched: full precision (mpc_decision has 6 digits)
    tr.roll_cmd = np.where(np.isfinite(sent), sent, tr.roll_cmd)


def require(flight, what, need):
    """Raise FlightLogError naming ``what`` is missing unless ``need`` (a Flight field) is set."""
    if getattr(flight, need) is None or not len(getattr(flight, need)):
        topics = ', '.join(sorted(flight.topics)) or 'none'
        raise FlightLogError(f'{flight.source}: no {what} in the log (topics: {topics})')
