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
Tick jitter and share of MPC commands with and without a saturated core, side by side.

    . scripts/env.sh
    python benchmarks/load_jitter.py [--duration 60] [--topology controller]
                                     [--busy 1] [--busy-core -1] [--pin-nodes 0]
                                     [--json results/load_jitter.json]

For each topology it runs the installed closed loop twice with the shipped YAML: once
as it is ("idle") and once while ``--busy`` processes spin a pure-Python busy loop, each
pinned with ``os.sched_setaffinity`` to ``--busy-core`` (default: the last core, i.e.
core 1 of a 2-core machine) -- the "other core saturated". ``--pin-nodes C`` also pins
the kite_mpc executables to core C (``taskset -c C``), so the load cannot push them off
their core either; by default the OS places them. The measurement itself is
benchmarks/loop_timing.py's ``measure`` (receive / publish / timer jitter as
|interval - delta| p50 / p90 / p99 / max, commands vs expected, MPC share, fallbacks).
Printed: both columns and the ratio loaded / idle per figure. Not a test: the numbers
depend on the machine and on what else runs on it (test/test_faults_load.py checks the
period under load with a loose tolerance).
"""

import argparse
import contextlib
import json
import os
from pathlib import Path
import subprocess
import sys
import tempfile
import time

import loop_timing

#: the busy loop each load process runs (pinned to one core, then spinning).
BUSY_CODE = ('import os, sys\n'
             'os.sched_setaffinity(0, {int(sys.argv[1])})\n'
             'while True:\n'
             '    pass\n')


def default_busy_core():
    """Return the last core this process may run on (core 1 of a 2-core machine)."""
    return max(os.sched_getaffinity(0))


@contextlib.contextmanager
def busy_load(count=1, core=None):
    """Run ``count`` busy-loop processes pinned to ``core`` while the block runs."""
    core = default_busy_core() if core is None or core < 0 else int(core)
    procs = [subprocess.Popen([sys.executable, '-c', BUSY_CODE, str(core)])
             for _ in range(int(count))]
    try:
        time.sleep(0.5)   # let them reach the loop
        dead = [p.pid for p in procs if p.poll() is not None]
        if dead:
            raise RuntimeError(f'busy-load processes {dead} ended at once (core {core}?)')
        yield procs
    finally:
        for p in procs:   # only the processes started here, by their pid
            p.kill()
            p.wait(timeout=5.0)


def cpu_share(pids, seconds):
    """Return the CPU share [-] of the processes ``pids`` over ``seconds`` (from /proc)."""
    def ticks():
        total = 0
        for pid in pids:
            try:
                fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            total += int(fields[11]) + int(fields[12])   # utime + stime
        return total
    hz = os.sysconf('SC_CLK_TCK')
    a = ticks()
    time.sleep(seconds)
    return (ticks() - a) / hz / seconds


_FIGURES = (('timer_jitter', 'jitter, timer fired'), ('publish_jitter', 'jitter, published'),
            ('receive_jitter', 'jitter, received'), ('latency', 'state -> command'),
            ('step_time', 'MPC step time'))


def _ratio(a, b):
    return b / a if a > 0 else float('inf') if b > 0 else 1.0


def report(pairs, delta):
    """Print idle | loaded | ratio for every figure of every topology."""
    print(f'\nload jitter at delta = {delta * 1e3:.0f} ms  (ms; ratio = loaded / idle)')
    for kind, idle, loaded in pairs:
        print(f"\n{kind}: load = {loaded['busy']} busy process(es) on core "
              f"{loaded['busy_core']} using {100 * loaded['busy_cpu']:.0f} % of a core"
              + (f", nodes pinned to core {loaded['pinned']}" if loaded['pinned'] is not None
                 else ''))
        print(f"{'':24s}{'idle p50/p99/max':>24s}{'loaded p50/p99/max':>24s}"
              f"{'ratio p50/p99/max':>22s}")
        for key, label in _FIGURES:
            a, b = idle[key], loaded[key]
            cells = [' '.join(f'{d[q] * 1e3:6.2f}' for q in ('p50', 'p99', 'max'))
                     for d in (a, b)]
            ratios = ' '.join(f'{_ratio(a[q], b[q]):6.2f}' for q in ('p50', 'p99', 'max'))
            print(f'{label:24s}{cells[0]:>24s}{cells[1]:>24s}{ratios:>22s}')
        for key, label in (('count', 'commands received'), ('expected', 'commands expected')):
            print(f'{label:24s}{idle[key]:>24d}{loaded[key]:>24d}'
                  f'{_ratio(idle[key], loaded[key]):>22.3f}')
        print(f"{'missed (expected - got)':24s}{idle['expected'] - idle['count']:>24d}"
              f"{loaded['expected'] - loaded['count']:>24d}")
        print(f"{'MPC share':24s}{100 * idle['mpc_share']:>23.1f}%"
              f"{100 * loaded['mpc_share']:>23.1f}%"
              f"{_ratio(idle['mpc_share'], loaded['mpc_share']):>22.3f}")
        print(f"fallbacks idle:   {idle['fallbacks']}")
        print(f"fallbacks loaded: {loaded['fallbacks']}")


def main(argv=None):
    """Run the benchmark; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=60.0, help='[s] per run')
    parser.add_argument('--warmup', type=float, default=5.0, help='[s] before measuring')
    parser.add_argument('--topology', nargs='+', default=['controller'],
                        choices=['controller', 'three_process'])
    parser.add_argument('--busy', type=int, default=1, help='busy-loop processes')
    parser.add_argument('--busy-core', type=int, default=-1,
                        help='core of the busy loops (-1: the last core)')
    parser.add_argument('--pin-nodes', type=int, default=None, metavar='CORE',
                        help='pin the kite_mpc executables to this core (taskset)')
    parser.add_argument('--json', default='', help='write the figures to this file')
    args = parser.parse_args(argv)

    helpers = loop_timing.load_helpers()
    if args.pin_nodes is not None:
        helpers.PREFIX[:] = ['taskset', '-c', str(args.pin_nodes)]
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, _lock = loop_timing.claim_domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='kite_mpc_bench_log_'))

    import rclpy
    from kite_mpc.nodes import parameters as params
    delta = params.load_yaml_values(params.default_params_file())['mpc.sample_period']
    folder = Path(tempfile.mkdtemp(prefix='kite_mpc_load_'))
    core = default_busy_core() if args.busy_core < 0 else args.busy_core
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}, load average '
          f'{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, records in {folder}')
    pairs = []
    rclpy.init()
    try:
        for kind in args.topology:
            print(f'{kind}: idle for {args.duration:g} s ...', flush=True)
            sub = folder / 'idle'
            sub.mkdir(exist_ok=True)
            idle = loop_timing.measure(helpers, kind, args.duration, args.warmup, delta, sub)
            print(f'{kind}: with {args.busy} busy process(es) on core {core} ...', flush=True)
            sub = folder / 'loaded'
            sub.mkdir(exist_ok=True)
            with busy_load(args.busy, core) as procs:
                share = cpu_share([p.pid for p in procs], 1.0)
                loaded = loop_timing.measure(helpers, kind, args.duration, args.warmup,
                                             delta, sub)
            loaded.update(busy=args.busy, busy_core=core, busy_cpu=share,
                          pinned=args.pin_nodes)
            pairs.append((kind, idle, loaded))
    finally:
        helpers.kill_leftovers()
        rclpy.try_shutdown()
    report(pairs, delta)
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(
            [{'topology': k, 'idle': a, 'loaded': b} for k, a, b in pairs], indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
