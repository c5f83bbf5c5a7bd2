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
How long ``report`` takes on a long bag: a synthetic flight with the recorder's topics and rates.

    python benchmarks/flight_report.py [--minutes 10] [--repeats 3]

Writes a bag of ``--minutes`` of flight with every topic the recorder writes at the shipped
rates (kite_state, kite_state_true, guidance at 40 Hz; roll_cmd, mpc_prediction with 21
poses, mpc_decision with the mpc node's keys at 20 Hz; /diagnostics of three nodes at 1 Hz),
then times the whole report (read, join, summary, figure) ``--repeats`` times and prints the
median and the worst, against the 10 s target.
"""

import argparse
import math
import os
import statistics
import tempfile
import time

from kite_mpc import bag
from kite_mpc.flightlog.report import report
from kite_mpc.nodes import messages as names

GUIDANCE = ('d', 'eta', 'eta2', 'L1', 'a_s', 'eta_bar', 'region', 'K_GL', 'speed', 'lift',
            's_q', 'curvature')


def write_flight(path, minutes):
    """Write the synthetic bag; return (messages, seconds it took)."""
    start = time.perf_counter()
    w = bag.BagWriter(path)
    for topic in ('kite_state', 'kite_state_true', 'guidance', 'roll_cmd', 'mpc_prediction',
                  'mpc_decision', '/diagnostics'):
        w.add_topic(topic if topic.startswith('/') else '/' + topic, bag.TOPICS[topic])
    t0 = 1_797_552_000 * 1_000_000_000
    n = int(minutes * 60 * 40)
    for k in range(n):
        t = k * 0.025
        stamp = t0 + k * 25_000_000
        phi, beta = 0.5 * math.sin(0.3 * t), 0.45 + 0.1 * math.sin(0.6 * t)
        d = 3.0 * math.exp(-t / 5.0) * math.cos(t) + 0.1 * math.sin(7.0 * t)
        w.write('/kite_state', bag.joint_state_dict(stamp, names.STATE_NAMES, (phi, beta),
                                                    (0.15, 0.06)), stamp + 200_000)
        w.write('/kite_state_true', bag.joint_state_dict(
            stamp, names.FULL_STATE_NAMES, (phi, beta, 1.0, 25.0, 0.1),
            (0.15, 0.06, math.nan, math.nan, math.nan)), stamp + 200_000)
        roll = 0.2 * math.sin(0.6 * t)
        w.write('/guidance', bag.joint_state_dict(
            stamp, GUIDANCE, (d, 0.01, 0.01, 20.0, 1.0, 0.5, 1.0, roll, 25.0, 3000.0, t * 25.0,
                              0.01)), stamp + 2_000_000)
        if k % 2 == 0:
            sent = stamp + 8_000_000
            w.write('/roll_cmd', {'data': roll}, sent)
            pose = {'header': {'stamp': bag.stamp_dict(stamp), 'frame_id': 'ground'},
                    'pose': {'position': {'x': 150.0, 'y': 20.0, 'z': 80.0},
                             'orientation': {'x': 0.0, 'y': 0.0, 'z': 0.0, 'w': 1.0}}}
            w.write('/mpc_prediction', {'header': pose['header'], 'poses': [pose] * 21},
                    sent + 100_000)
            values = {'law': 'mpc', 'reason': 'none', 'roll_cmd': f'{roll:.6g}',
                      'K_GL': f'{roll:.6g}', 'solve_time': '0.0011', 'step_time': '0.0015',
                      'objective': '12.5', 'baseline_objective': '13.1', 'iterations': 3,
                      'state_stamp': f'{stamp * 1e-9:.9f}', 'tick_time': '1.79755e+09',
                      'publish_time': '1.79755e+09', 'input_age': '0.0021',
                      'prediction_points': 21}
            w.write('/mpc_decision', bag.diagnostic_dict(stamp, '/mpc: decision', 0, 'mpc',
                                                         values), sent + 150_000)
        if k % 40 == 0:
            for node in ('plant', 'guidance', 'mpc'):
                w.write('/diagnostics', bag.diagnostic_dict(
                    stamp, f'/{node}: {node}', 0, 'ok', {f'value_{i}': i for i in range(30)}),
                    stamp + 300_000)
    w.close()
    return w.count, time.perf_counter() - start


def main(argv=None):
    """Write the bag, time the report, print the record."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--minutes', type=float, default=10.0)
    p.add_argument('--repeats', type=int, default=3)
    args = p.parse_args(argv)
    folder = tempfile.mkdtemp(prefix='kite_mpc_flight_report_')
    path = os.path.join(folder, 'flight.mcap')
    count, wrote = write_flight(path, args.minutes)
    size = os.path.getsize(path) / 1e6
    print(f'bag: {args.minutes:g} min, {count} messages, {size:.1f} MB (written in '
          f'{wrote:.1f} s)')
    times, cpu = [], []
    for _ in range(args.repeats):
        start, start_cpu = time.perf_counter(), time.process_time()
        summary, _ = report(path, folder)
        times.append(time.perf_counter() - start)
        cpu.append(time.process_time() - start_cpu)
    load = os.getloadavg()[0]
    print(f"report of {summary['ticks']} ticks: wall median {statistics.median(times):.2f} s, "
          f'worst {max(times):.2f} s; CPU median {statistics.median(cpu):.2f} s, worst '
          f'{max(cpu):.2f} s of {args.repeats} (target < 10 s); load average {load:.1f} on '
          f'{os.cpu_count()} CPUs')


if __name__ == '__main__':
    main()
