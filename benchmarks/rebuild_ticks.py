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
Tick regularity of the flying ``controller`` while its solver is rebuilt at run time.

    . scripts/env.sh
    python benchmarks/rebuild_ticks.py [--rebuilds 4] [--busy 2] [--quiet 5] [--json FILE]

Starts the installed ``controller`` (plant + guidance + mpc in one process, the shipped
YAML) with the bare-timer floor beside it (test/floor_timer.py, started by the tests'
probe, test/ros_processes.py), lets it fly, then measures a ``--quiet`` window without
any change and a window of ``--rebuilds`` run-time rebuilds in a row, as
test_nodes_controller.py's rebuild test does: ``mpc.intervals`` 12 with both code
switches off (``mpc.native_handoff``, ``mpc.generated_solver``), then 20 with both on
(the shipped solver again), each one atomic request, the next one once the node's
/diagnostics say the rebuild is done. For each window it prints the node's roll_cmd
and the floor's ticks side by side (publication stamps, as the timing checks judge
them, test/loop_checks.py): count, skipped periods (> 1.5 delta), the share of
irregular intervals (> 10 ms off delta), the longest interval, and the node's
irregular share over the floor's (the checks allow the floor's + 5 points), and the
verdict of the tests' check_window on it. From the node's record_file it then says where
the node's irregular intervals came from: the timer firing off its period, or a step
(tick to publication) longer or shorter than its neighbour's; and the window's laws
and fallback reasons.

``--busy N`` starts N CPU-bound processes (``python3 -c "while True: pass"``) for the
whole run and kills them at the end: the load of a busy workstation.
Not a test: the numbers depend on the machine and on what else runs on it.
"""

import argparse
from collections import Counter
import csv
import json
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def figures(times, delta, tolerance):
    """Return count, gaps, irregular share and the longest interval of ``times`` [s]."""
    t = np.sort(np.asarray(times, dtype=float))
    intervals = np.diff(t)
    if intervals.size == 0:
        return {'count': int(t.size), 'gaps': 0, 'irregular': float('nan'),
                'longest': float('nan')}
    return {'count': int(t.size), 'gaps': int(np.sum(intervals > 1.5 * delta)),
            'irregular': float(np.mean(np.abs(intervals - delta) > tolerance)),
            'longest': float(intervals.max())}


def judge(checks, probe, t0, t1):
    """Return the window's node and floor figures and the timing checks' verdict."""
    node = figures(probe.sent_since(t0, t1), checks.DELTA, checks.IRREGULAR)
    floor = figures(probe.floor_since(t0, t1), checks.DELTA, checks.IRREGULAR)
    try:
        checks.check_window(probe, t0, t1)
        verdict = 'pass'
    except AssertionError as exc:
        verdict = f'FAIL: {str(exc).splitlines()[0]}'
    return {'window': t1 - t0, 'node': node, 'floor': floor, 'verdict': verdict}


def attribute(record, t0_wall, t1_wall, delta, tolerance):
    """
    Return where the node's irregular intervals in [t0_wall, t1_wall) come from (record_file).

    'timer': the tick fired off its period (tick_time intervals); 'step': the tick fired
    on time and its step (tick to publication) took longer or shorter than its
    neighbour's; plus the laws and fallback reasons of the window's ticks.
    """
    with open(record, newline='') as handle:
        rows = [r for r in csv.DictReader(handle)
                if t0_wall <= float(r['publish_time']) < t1_wall]
    tick = np.array([float(r['tick_time']) for r in rows])
    sent = np.array([float(r['publish_time']) for r in rows])
    out = {'timer': 0, 'step': 0, 'laws': dict(Counter(r['law'] for r in rows)),
           'reasons': dict(Counter(r['reason'] for r in rows if r['reason'])),
           'step_max': float(np.max(sent - tick)) if rows else float('nan')}
    for k in np.flatnonzero(np.abs(np.diff(sent) - delta) > tolerance):
        late_timer = abs(tick[k + 1] - tick[k] - delta) > 0.5 * tolerance
        out['timer' if late_timer else 'step'] += 1
    return out


def rebuild(checks, probe, intervals, code):
    """Ask for N = ``intervals`` with both code switches ``code``; return when it is done."""
    t = time.monotonic()
    (ok, reason), = probe.set_parameters('mpc', {'mpc.intervals': intervals,
                                                 'mpc.native_handoff': code,
                                                 'mpc.generated_solver': code},
                                         atomically=True)
    if not ok:
        raise RuntimeError(f'the rebuild was refused: {reason}')
    values = checks.wait_until_idle(probe, timeout=60.0)
    return time.monotonic() - t, (values['solver_handoff'], values['solver_code'])


def report(rows):
    """Print the windows side by side."""
    print(f"\n{'window':28s}{'':>8s}{'count':>7s}{'gaps':>6s}{'irregular':>11s}"
          f"{'longest':>10s}{'ratio':>8s}  verdict")
    for label, r in rows:
        ratio = (r['node']['irregular'] / r['floor']['irregular']
                 if r['floor']['irregular'] > 0 else float('inf')
                 if r['node']['irregular'] > 0 else 1.0)
        for who in ('node', 'floor'):
            f = r[who]
            print(f"{label if who == 'node' else '':28s}{who:>8s}{f['count']:7d}{f['gaps']:6d}"
                  f"{f['irregular'] * 100:10.1f}%{f['longest'] * 1e3:8.1f}ms"
                  + (f'{ratio:8.2f}  {r["verdict"]}' if who == 'node' else ''))
        a = r['attribution']
        print(f"{'':28s}irregular intervals of the node: {a['timer']} the timer fired off its "
              f"period, {a['step']} a step longer or shorter (longest step "
              f"{a['step_max'] * 1e3:.1f} ms); laws {a['laws']}, fallbacks {a['reasons']}")


def main(argv=None):
    """Run the benchmark; return 0 (1 if the rebuild window fails the timing checks)."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--rebuilds', type=int, default=4, help='rebuilds in a row (>= 1)')
    parser.add_argument('--busy', type=int, default=0,
                        help='CPU-bound processes to start beside it (one per core: 2)')
    parser.add_argument('--quiet', type=float, default=5.0,
                        help='[s] window without a change, measured first (0: none)')
    parser.add_argument('--json', default='', help='write the figures to this file')
    args = parser.parse_args(argv)

    sys.path.insert(0, str(ROOT / 'test'))     # the tests' probe, floor and checks
    import loop_checks as checks
    import ros_processes as helpers

    busy = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
            for _ in range(max(0, args.busy))]
    try:
        if 'ROS_DOMAIN_ID' not in os.environ:
            domain, _lock = helpers.claim_domain_id()
            os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='kite_mpc_bench_log_'))
        import rclpy
        rclpy.init()
        folder = Path(tempfile.mkdtemp(prefix='kite_mpc_rebuild_'))
        print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}, {len(busy)} busy processes, '
              f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, logs in '
              f'{folder}', flush=True)
        rows, durations = [], []
        namespace = '/bench_rebuild'
        probe = helpers.Probe(namespace, name='bench_rebuild_probe', floor_period=checks.DELTA)
        record = folder / 'ticks.csv'
        topology = helpers.Topology('controller', namespace, {'record_file': str(record)},
                                    log_dir=folder)
        wall = time.time() - time.monotonic()     # monotonic -> the record's wall clock
        try:
            checks.wait_for_commands(probe)
            checks.wait_until_idle(probe, timeout=60.0)
            time.sleep(2.0)
            if args.quiet > 0.0:
                t0 = time.monotonic()
                time.sleep(args.quiet)
                t1 = time.monotonic()
                rows.append(('no change', judge(checks, probe, t0, t1)))
                rows[-1][1]['record'] = (t0 + wall, t1 + wall)
            t0 = time.monotonic()
            for k in range(max(1, args.rebuilds)):
                seconds, solver = rebuild(checks, probe, *((12, False) if k % 2 == 0
                                                           else (20, True)))
                durations.append(seconds)
                print(f'rebuild {k + 1}: {seconds:.2f} s from the request to the node idle '
                      f'({solver[0]} hand-off, {solver[1]} solver)', flush=True)
            if args.rebuilds % 2:
                rebuild(checks, probe, 20, True)      # the shipped solver again
            time.sleep(1.0)
            t1 = time.monotonic()
            rows.append((f'{max(1, args.rebuilds)} rebuilds', judge(checks, probe, t0, t1)))
            rows[-1][1]['record'] = (t0 + wall, t1 + wall)
        finally:
            topology.stop(signal.SIGINT)
            probe.close()
            helpers.kill_leftovers()
            rclpy.try_shutdown()
    finally:
        for p in busy:
            p.kill()
            p.wait()
    time.sleep(0.5)
    for _, r in rows:
        r['attribution'] = attribute(record, *r.pop('record'), checks.DELTA, checks.IRREGULAR)
    report(rows)
    print(f'rebuild durations [s]: {", ".join(f"{d:.2f}" for d in durations)}')
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({'busy': len(busy), 'windows': dict(rows),
                                               'rebuild_seconds': durations}, indent=2))
    return 0 if rows and rows[-1][1]['verdict'] == 'pass' else 1


if __name__ == '__main__':
    raise SystemExit(main())
