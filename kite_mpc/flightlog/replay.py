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
``replay``: what other settings would have commanded on a recorded flight (open loop).

    ros2 run kite_mpc replay FLIGHT.mcap [--params-file X.yaml] [--out REPLAY.mcap]

The recorded ``kite_state`` messages go, in the order they were received and with the
recorded ``roll_cmd`` values in between (the estimator's prediction), through what the
guidance node does (stamp gap reset, the EKF if ``estimator.enabled``, the delay
compensation of K_GL and the guidance law on the sphere:
:class:`kite_mpc.delay.DelayedGuidance`), and at
every recorded MPC tick (``mpc_decision``; without them every ``mpc.sample_period`` on the
newest state) through what the mpc node does (:class:`kite_mpc.mpc.MpcController` with the
tick's budget, the path's curvature and the law's a_s; K_GL on a fallback). Settings: the
shipped YAML, the bag's recorded parameters, then ``--params-file``. The kite does not
react to the replayed commands (open loop): this checks a version or a profile against a
real log before flying it.

The output bag holds the recorded ``/kite_state``, ``/guidance`` and ``/roll_cmd`` and,
beside them, ``/replay/guidance``, ``/replay/roll_cmd`` and ``/replay/mpc_decision``
(law, reason, the replayed and the recorded command), each at the recorded tick's
receive time. With the recorded settings the replay reproduces K_GL exactly (the same
code on the same states) and the MPC's commands to its solver's tolerance.
"""

import argparse
import math
import sys

import numpy as np

from kite_mpc import bag
from kite_mpc.flightlog.log import FlightLogError, is_bag

EXIT_BAD_INPUT = 2
#: [s] default solve budget of a replayed tick (offline: not a real-time deadline)
OFFLINE_BUDGET = 0.5


class Replayer:
    """The guidance node's and the mpc node's processing of one flight, without ROS."""

    def __init__(self, values, budget=None):
        """Build the path, the law, the estimator and the MPC of ``values``."""
        from kite_mpc.delay import DelayedGuidance
        from kite_mpc.estimator import EstimatorStream
        from kite_mpc.mpc import MpcController
        from kite_mpc.nodes import parameters as params
        from kite_mpc.path import check_flyable, make_path
        self.values = values
        self.radius = values['kite.tether_length']
        self.kite = params.kite_params(values)
        try:
            self.path = make_path(params.path_params(values), self.radius)
            check_flyable(self.path, self.kite)
            # the guidance node's law: K_GL alone predicted over guidance.command_delay
            self.law = DelayedGuidance(self.path, self.kite, params.guidance_params(values),
                                       self.radius)
            self.mpc = MpcController(params.mpc_params(values), self.kite,
                                     values['guidance.lookahead'], values['mpc.sample_period'])
        except (ValueError, TypeError, OSError) as exc:
            raise FlightLogError(f'the settings cannot be flown: {exc}') from exc
        self.estimator = None
        if values['estimator.enabled']:
            self.estimator = EstimatorStream(params.estimator_params(values), self.kite,
                                             self.radius, values['guidance.reset_gap'])
        self.budget = values['mpc.solve_budget'] if budget is None else float(budget)
        self.stage = _output_stage(values)
        self.reset_gap = values['guidance.reset_gap']
        self.last_command = 0.0
        self._last_stamp = None

    def command(self, time_s, roll):
        """Take a recorded roll_cmd received at ``time_s`` [s]."""
        self.last_command = float(roll)
        if self.estimator is not None:
            self.estimator.command(time_s, float(roll))

    def on_state(self, stamp_ns, phi, beta, phi_dot, beta_dot):
        """Return the guidance law's output on one recorded kite state (None: rejected)."""
        from kite_mpc.plant import KiteMeasurement
        if self._last_stamp is not None and stamp_ns <= self._last_stamp:
            return None                      # out of order or repeated: the stamp gate
        if self._last_stamp is not None and (stamp_ns - self._last_stamp) * 1e-9 > \
                self.reset_gap:
            self.law.reset()
        self._last_stamp = stamp_ns
        if self.stage is not None:   # the mpc node's output stage sees the raw kite_state
            from kite_mpc.command_output import heading_from_rates, Pose
            self.stage.observe(Pose(phi, beta, heading_from_rates(beta, phi_dot, beta_dot),
                                    stamp_ns * 1e-9))
        meas = KiteMeasurement(phi=phi, beta=beta, phi_dot=phi_dot, beta_dot=beta_dot,
                               speed=math.nan, heading=math.nan, roll=math.nan,
                               time=stamp_ns * 1e-9, at_edge=False)
        roll, tau = None, 0.0
        if self.estimator is not None:
            e, event = self.estimator.step(stamp_ns * 1e-9, meas)
            if event == self.estimator.OUT_OF_ORDER:
                return None
            if self.estimator.filter.x is not None:
                meas = replace_measurement(meas, e)
                roll = float(self.estimator.filter.estimate().roll)
                tau = self.estimator.filter.params.roll_time_constant
        out = self.law.compute(meas, self.last_command, roll=roll, roll_time_constant=tau)
        return out if out.valid else None

    def tick(self, g, now=None):
        """Return (roll, law, reason) of one MPC tick on the guidance ``g`` at ``now`` [s]."""
        from kite_mpc import speed_profile
        try:
            ahead = speed_profile.for_controller(self.mpc, self.path, g.s_q, g.speed)
        except (ArithmeticError, ValueError):
            ahead = None
        r = self.mpc.step(g.d, g.eta2, g.speed, g.lift, self.budget, curvature=g.curvature,
                          guidance_accel=g.a_s, speed_ahead=ahead)
        reason = '' if r.reason is None else str(getattr(r.reason, 'value', r.reason))
        roll, law = (float(r.roll), 'mpc') if r.law == 'mpc' else (float(g.roll), 'guidance')
        # what the node sends: the output stage (clip, rate limit, envelope), and the MPC
        # takes the command that went out as its last one
        from kite_mpc.command_output import SOURCE_MODE
        out = self.stage.decide(roll, law, reason, now, g.d)
        self.mpc.command_sent(out.roll, out.source != SOURCE_MODE)
        return float(out.roll), out.law, out.reason

    def close(self):
        """Release the solver."""
        self.mpc.close()


def _output_stage(values):
    """Return the mpc node's output stage (envelope, clip, rate limit): what it would send."""
    from kite_mpc.command_output import CommandOutput
    from kite_mpc.nodes.parameters import output_params
    return CommandOutput(output_params(values))


def replace_measurement(meas, estimate):
    """Return the KiteMeasurement ``meas`` with the estimate's position and rates."""
    from dataclasses import replace
    return replace(meas, phi=estimate.phi, beta=estimate.beta, phi_dot=estimate.phi_dot,
                   beta_dot=estimate.beta_dot)


def _guidance_values(out):
    return (out.d, out.eta, out.eta2, out.L1, out.a_s, out.eta_bar, out.region, out.roll,
            out.speed, out.lift, out.s_q, out.curvature)


def replay(path, values, out_path, budget=None):
    """Replay ``path`` with ``values``; write ``out_path``; return the comparison dict."""
    from kite_mpc.nodes.messages import GUIDANCE_NAMES   # the guidance topic's names
    if not is_bag(path):
        raise FlightLogError(f'{path}: not an MCAP bag (replay needs kite_state)')
    wanted = ('kite_state', 'roll_cmd', 'guidance', 'mpc_decision')
    result = bag.ReadResult()
    events = []
    for m in bag.read_messages(path, wanted, result):
        events.append(m)
    states = [m for m in events if bag.topic_matches(m.topic, 'kite_state')]
    if not states:
        raise FlightLogError(f'{path}: no kite_state in the bag (topics: '
                             f"{', '.join(sorted(result.topics)) or 'none'})")
    if any(len(m.message.velocity) < 2 for m in states):
        raise FlightLogError(f'{path}: kite_state without velocities: the guidance law needs '
                             'them')
    ticks = {}     # state stamp -> the ticks on that state, in order (a late timer ticks
    for m in events:   # twice on one state: both are replayed, each with its own time)
        if bag.topic_matches(m.topic, 'mpc_decision'):
            for s in m.message.status:
                if s.name.endswith('decision'):
                    values_ = {kv.key: kv.value for kv in s.values}
                    stamp = _stamp_ns(m.message)
                    age = float(values_.get('input_age', 'nan'))
                    tick_time = stamp * 1e-9 + age if math.isfinite(age) else m.log_time * 1e-9
                    ticks.setdefault(stamp, []).append(
                        (m.log_time, float(values_['roll_cmd']), values_.get('law', ''),
                         tick_time))
    recorded_kgl = {_stamp_ns(m.message): dict(zip(m.message.name, m.message.position))['K_GL']
                    for m in events if bag.topic_matches(m.topic, 'guidance')}
    rep = Replayer(values, budget)
    writer = bag.BagWriter(out_path, metadata={'kite_mpc_parameters': {
        k: repr(v) for k, v in values.items()}, 'kite_mpc_replay': {'source': str(path)}})
    for topic in ('kite_state', 'guidance', 'roll_cmd'):
        writer.add_topic('/' + topic, bag.TOPICS[topic])
    for topic in ('guidance', 'roll_cmd', 'mpc_decision'):
        writer.add_topic('/replay/' + topic, bag.TOPICS[topic])
    period_ns = int(round(values['mpc.sample_period'] * 1e9))
    next_tick = None
    rows = []
    kgl_diff = []
    events.sort(key=lambda m: m.log_time)   # as they arrived
    try:
        for m in events:
            if bag.topic_matches(m.topic, 'roll_cmd'):
                rep.command(m.log_time * 1e-9, m.message.data)
                writer.write('/roll_cmd', {'data': float(m.message.data)}, m.log_time,
                             m.publish_time)
                continue
            if bag.topic_matches(m.topic, 'guidance'):
                writer.write('/guidance', m.message, m.log_time, m.publish_time)
                continue
            if not bag.topic_matches(m.topic, 'kite_state'):
                continue
            msg = m.message
            stamp = _stamp_ns(msg)
            writer.write('/kite_state', msg, m.log_time, m.publish_time)
            named = dict(zip(msg.name, msg.position))
            rates = dict(zip(msg.name, msg.velocity))
            g = rep.on_state(stamp, named['azimuth'], named['elevation'],
                             rates['azimuth'], rates['elevation'])
            if g is None:
                continue
            writer.write('/replay/guidance', bag.joint_state_dict(
                stamp, GUIDANCE_NAMES, _guidance_values(g)), m.log_time, stamp)
            if stamp in recorded_kgl:
                kgl_diff.append(abs(g.roll - recorded_kgl[stamp]))
            if ticks:
                on_state = ticks.get(stamp, [])
            elif next_tick is not None and stamp < next_tick:
                on_state = []
            else:
                next_tick = stamp + period_ns
                on_state = [(m.log_time, math.nan, '', m.log_time * 1e-9)]
            for at, recorded, recorded_law, tick_time in on_state:
                roll, law, reason = rep.tick(g, tick_time)
                rows.append((roll, recorded, law, recorded_law))
                writer.write('/replay/roll_cmd', {'data': roll}, at, stamp)
                writer.write('/replay/mpc_decision', bag.diagnostic_dict(
                    stamp, 'replay: decision', 0 if law == 'mpc' else 1, law,
                    {'law': law, 'reason': reason or 'none', 'roll_cmd': repr(roll),
                     'K_GL': repr(g.roll), 'recorded_roll_cmd': repr(recorded),
                     'recorded_law': recorded_law, 'difference': repr(roll - recorded)}),
                    at, stamp)
    finally:
        writer.close()
        rep.close()
    if not rows:
        raise FlightLogError(f'{path}: no tick could be replayed (no valid guidance)')
    roll = np.array([r[0] for r in rows])
    rec = np.array([r[1] for r in rows])
    diff = np.abs(roll - rec)
    return {'ticks': len(rows), 'recorded_ticks': sum(len(t) for t in ticks.values()),
            'mpc_share': float(np.mean([r[2] == 'mpc' for r in rows])),
            'recorded_mpc_share': (float(np.mean([r[3] == 'mpc' for r in rows]))
                                   if ticks else math.nan),
            'k_gl_max_difference': float(max(kgl_diff)) if kgl_diff else math.nan,
            'roll_rms_difference': float(np.sqrt(np.nanmean(diff ** 2))) if ticks
            else math.nan,
            'roll_max_difference': float(np.nanmax(diff)) if ticks else math.nan,
            'roll': roll, 'recorded': rec, 'truncated': result.truncated}


def _stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def main(argv=None):
    """Run ``replay``; return the exit code (2: the log or the settings cannot be used)."""
    p = argparse.ArgumentParser(prog='replay', description='Run guidance and MPC with other '
                                'settings on a recorded flight (open loop).')
    p.add_argument('log', help='MCAP bag with kite_state (and roll_cmd, mpc_decision)')
    p.add_argument('--params-file', default='', help='the settings to try (partial YAML, over '
                   'the shipped one and the bag\'s recorded parameters)')
    p.add_argument('--out', default='', help='bag to write (default: LOG stem + _replay.mcap)')
    p.add_argument('--budget', type=float, default=OFFLINE_BUDGET,
                   help='[s] MPC solve budget per tick (default %(default)s: offline, the '
                        "solver's answer whatever this machine's speed; give "
                        'mpc.solve_budget to see the deadline misses too)')
    args = p.parse_args(argv)
    if not (math.isfinite(args.budget) and args.budget > 0.0):
        print(f'replay: --budget must be > 0 [s], got {args.budget}', file=sys.stderr)
        return EXIT_BAD_INPUT
    out = args.out or (args.log[:-5] if args.log.endswith('.mcap') else args.log) \
        + '_replay.mcap'
    try:
        from kite_mpc.flightlog.identify import load_values
        from kite_mpc.flightlog.log import read_flight
        from kite_mpc.nodes import parameters as params
        if not is_bag(args.log):
            raise FlightLogError(f'{args.log}: not an MCAP bag (replay needs kite_state)')
        flight = read_flight(args.log, topics=('mpc_decision',))
        values = load_values(args.params_file, flight)
        try:
            params.check_values(values)
        except params.ParameterError as exc:
            raise FlightLogError(str(exc)) from exc
        summary = replay(args.log, values, out, args.budget)
    except (FlightLogError, bag.BagError, OSError) as err:
        print(f'replay: {err}', file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"replay {args.log}: {summary['ticks']} ticks replayed "
          f"({summary['recorded_ticks']} recorded)")
    print(f"  MPC command out     {100 * summary['mpc_share']:.1f} % of ticks (recorded "
          f"{100 * summary['recorded_mpc_share']:.1f} %)")
    print(f"  K_GL                max |replayed - recorded| {summary['k_gl_max_difference']:.3g}"
          ' rad')
    print(f"  roll_cmd            replayed - recorded: RMS "
          f"{math.degrees(summary['roll_rms_difference']):.3f} deg, max "
          f"{math.degrees(summary['roll_max_difference']):.3f} deg")
    print(f'  bag                 {out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
