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
``learn``: the lap-indexed residual learned from a recorded flight (issue 31).

    ros2 run kite_mpc learn FLIGHT.mcap --out LEARNED.json [--params-file X.yaml]

The recorded ``guidance`` messages (d, eta2, speed, lift, s_q, curvature, a_bias), one per
state (their stamps: a state recorded twice is learned once, a missed one spans its time),
and the recorded ``roll_cmd`` go through the very feed and learner the mpc node's step
runs (:class:`kite_mpc.step_learning.LearningFeed` on the model of the settings: the shipped
YAML, the bag's recorded parameters, then ``--params-file``; ``learning.*`` of those,
enabled whatever they say).  The commands and the states are on the log's clock (as the
node receives them), each state known by its stamp.  The profile written is what
``learning.file`` loads: the next flight starts learned from yesterday's.  Exit code 2 when
the log or the settings cannot be used.
"""

import argparse
from dataclasses import replace
import math
import sys

from kite_mpc import bag
from kite_mpc.flightlog.log import FlightLogError, is_bag

EXIT_BAD_INPUT = 2


def make_feed(values):
    """Return (the feed, the command history) of the settings ``values`` (learning on)."""
    from kite_mpc.estimator import CommandHistory
    from kite_mpc.nodes import parameters as params
    from kite_mpc.prediction_model import PredictionModel
    from kite_mpc.residual import ResidualLearner
    from kite_mpc.step_learning import LearningFeed
    mpc = params.mpc_params(values)
    kite = params.kite_params(values)
    sample_period = float(values['mpc.sample_period'])
    learning = replace(mpc.learning, enabled=True)
    model = PredictionModel.from_params(replace(mpc, learning=learning), kite, sample_period)
    learner = ResidualLearner(learning, sample_period, values['guidance.lookahead'])
    return LearningFeed(learner, model, kite), CommandHistory(keep=model.dead_time + 2.0)


def learn(path, values):
    """Learn from the bag ``path`` with ``values``; return (learner, verdict counts)."""
    from kite_mpc.nodes.messages import GUIDANCE_NAMES
    from kite_mpc.path import make_path
    from kite_mpc.nodes import parameters as params
    if not is_bag(path):
        raise FlightLogError(f'{path}: not an MCAP bag (learn needs guidance and roll_cmd)')
    try:
        feed, history = make_feed(values)
        path_ = make_path(params.path_params(values), values['kite.tether_length'])
    except (ValueError, TypeError, OSError) as exc:
        raise FlightLogError(f'the settings cannot be used: {exc}') from exc
    result = bag.ReadResult()
    events = sorted(bag.read_messages(path, ('guidance', 'roll_cmd'), result),
                    key=lambda m: m.log_time)
    if not any(bag.topic_matches(m.topic, 'guidance') for m in events):
        raise FlightLogError(f'{path}: no guidance in the bag (topics: '
                             f"{', '.join(sorted(result.topics)) or 'none'})")
    t0, counts = None, {}
    for m in events:
        t0 = m.log_time if t0 is None else t0
        if bag.topic_matches(m.topic, 'roll_cmd'):
            history.add((m.log_time - t0) * 1e-9, float(m.message.data))
            continue
        g = dict(zip(m.message.name, m.message.position))
        if not all(k in g for k in GUIDANCE_NAMES):
            counts['malformed'] = counts.get('malformed', 0) + 1
            continue
        stamp = _stamp_ns(m)
        # the state's time on the commands' clock: when it was received, as the mpc node
        # takes it (mpc.compensate_age off: the recorder's and the kite's clocks need not
        # agree); its own stamp tells a new state from one recorded again
        when = (m.log_time - t0) * 1e-9
        stamp = when if stamp is None else stamp * 1e-9
        verdict = feed.observe(stamp, when, history, path_, g['s_q'], g['d'], g['eta2'],
                               g['speed'], g['lift'], g['curvature'],
                               g.get('a_bias', math.nan))
        counts[verdict] = counts.get(verdict, 0) + 1
    return feed.learner, counts


def _stamp_ns(message):
    """Return the header stamp [ns] of a recorded message (None: none or zero)."""
    try:
        stamp = message.message.header.stamp
        ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    except (AttributeError, TypeError, ValueError):
        return None
    return ns if ns > 0 else None


def main(argv=None):
    """Run ``learn``; return the exit code (2: the log or the settings cannot be used)."""
    p = argparse.ArgumentParser(prog='learn', description='Learn the lap-indexed residual '
                                '(learning.file) from a recorded flight.')
    p.add_argument('log', help='MCAP bag with guidance and roll_cmd')
    p.add_argument('--out', required=True, help='profile to write (JSON, for learning.file)')
    p.add_argument('--params-file', default='', help='the settings (partial YAML, over the '
                   "shipped one and the bag's recorded parameters)")
    args = p.parse_args(argv)
    try:
        from kite_mpc.flightlog.identify import load_values
        from kite_mpc.flightlog.log import read_flight
        if not is_bag(args.log):
            raise FlightLogError(f'{args.log}: not an MCAP bag')
        values = load_values(args.params_file, read_flight(args.log, topics=('roll_cmd',)))
        learner, counts = learn(args.log, values)
    except (FlightLogError, OSError) as exc:
        print(f'learn: {exc}', file=sys.stderr)
        return EXIT_BAD_INPUT
    state = learner.summary()
    if not learner.accepted:
        print(f'learn: no usable sample in {args.log} ({counts})', file=sys.stderr)
        return EXIT_BAD_INPUT
    learner.save(args.out)
    covered = 'active' if state['active'] else 'not yet covered'
    print(f"learn: {state['accepted']} samples ({state['refused']} refused), coverage "
          f"{100 * state['coverage']:.0f} %, residual RMS {state['residual_rms_before']:.2f} "
          f"-> {state['residual_rms_after']:.2f} m/s^2, correction "
          f"{state['correction_rms']:.2f} m/s^2 ({covered}) -> {args.out}")
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
