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
An evaluation run (a :class:`~kite_mpc.evaluation.metrics.Trajectory`) written as a bag.

``evaluate --save-runs`` writes every run so, beside its CSV: the bag holds the package's
topics as the nodes publish them, so ``report`` and ``replay`` read it as a recorded
flight. The clock of simulated bags starts at :data:`EPOCH_NS` (also that of
:mod:`kite_mpc.flightlog.simflight`).
"""

import math

import numpy as np

from kite_mpc import bag

#: [ns] epoch of the simulated flights' clock (2026-12-18 00:00 UTC)
EPOCH_NS = 1_797_552_000 * 1_000_000_000

#: [s] a roll_cmd is matched to the tick whose decision was received within this time
MATCH_WINDOW = 0.025


def trajectory_bag(trajectory, path_out, command_delay=0.0):
    """
    Write an evaluation run (a metrics.Trajectory) as a bag of the package's topics.

    One message per tick on /kite_state (phi, beta as measured; no rates), /kite_state_true
    (phi, beta, roll where known), /guidance (d, eta, eta2, region, K_GL, speed),
    /roll_cmd (received ``command_delay`` s after the state) and /mpc_decision (law,
    reason, solve and step time, objectives), stamped at the tick time.
    """
    from kite_mpc.nodes import messages as names   # the JointState names (imports rclpy)
    tr = trajectory
    writer = bag.BagWriter(path_out, metadata={'kite_mpc_run': {
        k: repr(v) for k, v in tr.meta.items()}})
    for topic in ('kite_state', 'kite_state_true', 'guidance', 'roll_cmd', 'mpc_decision'):
        writer.add_topic('/' + topic, bag.TOPICS[topic])
    nan = math.nan
    guidance_names = ('d', 'eta', 'eta2', 'region', 'K_GL', 'speed')

    def col(name, k):
        values = getattr(tr, name)
        return float(values[k]) if values is not None else nan
    for k in range(len(tr)):
        stamp = EPOCH_NS + int(round(float(tr.time[k]) * 1e9))
        sent = stamp + int(round(command_delay * 1e9))
        writer.write('/kite_state', bag.joint_state_dict(
            stamp, names.STATE_NAMES, (col('phi', k), col('beta', k))), stamp)
        writer.write('/kite_state_true', bag.joint_state_dict(
            stamp, names.FULL_STATE_NAMES, (col('phi_true', k), col('beta_true', k), nan, nan,
                                            col('roll', k))), stamp)
        writer.write('/guidance', bag.joint_state_dict(
            stamp, guidance_names, [col(a, k) for a in ('d', 'eta', 'eta2', 'region', 'k_gl',
                                                        'speed')]), stamp)
        writer.write('/roll_cmd', {'data': col('roll_cmd', k)}, sent, sent)
        law = str(tr.law[k])
        writer.write('/mpc_decision', bag.diagnostic_dict(
            stamp, 'evaluate: decision', 0 if law == 'mpc' else 1, law,
            {'law': law, 'reason': str(tr.reason[k]) or 'none',
             'roll_cmd': repr(col('roll_cmd', k)), 'K_GL': repr(col('k_gl', k)),
             'solve_time': repr(col('solve_time', k)), 'step_time': repr(col('step_time', k)),
             'objective': repr(col('objective', k)),
             'baseline_objective': repr(col('baseline_objective', k))}), sent)
    writer.close()


def match_commands(stamps, received, rolls, times, values):
    """
    Return per tick (roll_cmd receive time - state stamp [s], that roll_cmd [rad]).

    Tick k: its state ``stamps`` [s], its decision ``received`` [s] with the command
    ``rolls`` [rad] it printed; the roll_cmd messages: receive ``times`` [s], ``values``.
    """
    out = np.full(len(stamps), math.nan)
    sent = np.full(len(stamps), math.nan)
    if not len(times):
        return out, sent
    lo = np.searchsorted(times, received - MATCH_WINDOW)
    hi = np.searchsorted(times, received + MATCH_WINDOW)
    for k in range(len(stamps)):
        # mpc_decision prints the command with 6 significant digits: the same command
        # within that, the closest in value (ticks near saturation differ by 1e-6 rad)
        tolerance = 5e-6 * abs(rolls[k]) + 1e-12
        best = None
        for j in range(lo[k], hi[k]):
            miss = abs(values[j] - rolls[k])
            if miss <= tolerance and (best is None or miss < abs(values[best] - rolls[k])):
                best = j
        if best is not None:
            out[k] = times[best] - stamps[k]
            sent[k] = values[best]
    return out, sent


def _stamp(msg):
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def bag_timing(path):
    """
    Return (command delay [s], driver tick [s]) of the loop a bag was flown in.

    The delay: the median state-to-command latency of its ticks (``mpc_decision``'s
    stamp to the ``roll_cmd``'s receive time), else 0; the kite side's tick: the median
    period of its ``kite_state`` stamps (the driver samples commands at its state rate),
    0 for a ``controller`` flight of the simulated plant (recorded ``external_kite``
    false: the plant node acts on a command from its arrival).
    """
    states, commands, decisions = [], [], []
    result = bag.ReadResult()
    for m in bag.read_messages(path, ('kite_state', 'roll_cmd', 'mpc_decision'), result):
        if bag.topic_matches(m.topic, 'roll_cmd'):
            commands.append((m.log_time * 1e-9, float(m.message.data)))
        elif bag.topic_matches(m.topic, 'mpc_decision'):
            for status in m.message.status:
                if status.name.endswith('decision'):
                    roll = {kv.key: kv.value for kv in status.values}.get('roll_cmd', 'nan')
                    decisions.append((_stamp(m.message), m.log_time * 1e-9,
                                      float(roll)))
        elif bag.topic_matches(m.topic, 'kite_state'):
            states.append(_stamp(m.message))
    delay = 0.0
    if decisions and commands:
        decisions.sort()
        commands.sort()
        d, c = np.array(decisions), np.array(commands)
        latency, _ = match_commands(d[:, 0], d[:, 1], d[:, 2], c[:, 0], c[:, 1])
        if np.any(np.isfinite(latency)):
            delay = float(np.nanmedian(latency))
    tick = float(np.median(np.diff(np.sort(states)))) if len(states) > 2 else 0.0
    recorded = (result.metadata or {}).get('kite_mpc_parameters') or {}
    if recorded.get('external_kite') in ('False', 'false', False):
        tick = 0.0    # the package's plant node: a command acts from its arrival
    return max(delay, 0.0), max(tick, 0.0)
