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
Loop timing of the installed closed loop: tick jitter and state-to-command latency.

    . scripts/env.sh
    python benchmarks/loop_timing.py [--duration 60] [--topology controller three_process]
                                     [--realtime 20] [--json results/loop_timing.json]
                                     [-p mpc.publish_at_deadline:=false ...]

For each topology (``controller``: one process; ``three_process``: plant, guidance and
mpc processes) it starts the installed executables with the shipped YAML, lets the loop
run ``--warmup`` s, then measures for ``--duration`` s (default 60):

* **receive jitter**: |interval - delta| of roll_cmd as it arrives in this process
  (DDS delivery and this process's scheduling included), p50 / p99 / max;
* **publish jitter**: the same from the mpc node's own publication times (record_file);
* **timer jitter**: the same from the times the MPC timer fired;
* **missed**: periods without a command (expected count - received count);
* **latency**: publication time - stamp of the kite state the command was computed
  from (state-to-command, same clock on one host), p50 / p99 / max; and its stages:
  stamp -> the guidance's arrival at the mpc node (plant, guidance node, two hops),
  -> the tick (the wait for the timer), -> published (the step);
* the share of MPC commands and the fallback reasons.

A bare ``time.sleep`` loop of period delta in this process is measured first as the
machine's own baseline: the loop cannot be more regular than that; then a bare rclpy
timer (one node, a SingleThreadedExecutor, nothing else): a ROS node's floor; the host's stalls of
a spinning thread (``host_stalls.py``) are probed for 5 s before and after. Target: jitter p99
<= 1 ms at delta = 50 ms. ``--realtime PRIO`` starts the executables with ``chrt -f
PRIO`` (SCHED_FIFO; needs root or an rtprio limit), as a real deployment would.
Not a test: numbers depend on the machine and on what else runs on it.
"""

import argparse
from collections import Counter
import csv
import importlib.util
import json
import os
from pathlib import Path
import signal
import tempfile
import time

import host_stalls
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def load_helpers():
    """Import test/ros_processes.py (the process and probe helpers of the tests)."""
    spec = importlib.util.spec_from_file_location('ros_processes',
                                                  ROOT / 'test' / 'ros_processes.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def claim_domain_id():
    """Lock and return (a free ROS domain id, its lock file): the tests' own claim."""
    return load_helpers().claim_domain_id()


def stats(values):
    """Return p50, p90, p99, max of ``values`` and the share <= 1 ms (nan if empty)."""
    values = np.asarray(values, dtype=float)
    if values.size == 0:
        nan = float('nan')
        return {'p50': nan, 'p90': nan, 'p99': nan, 'mean': nan, 'max': nan, 'le_1ms': nan}
    p50, p90, p99 = np.percentile(values, [50, 90, 99])
    return {'p50': float(p50), 'p90': float(p90), 'p99': float(p99), 'mean': float(values.mean()),
            'max': float(values.max()), 'le_1ms': float(np.mean(values <= 1e-3))}


def jitter(times, delta):
    """Return the stats of |interval - delta| of the event ``times`` [s]."""
    return stats(np.abs(np.diff(np.asarray(times, dtype=float)) - delta))


def baseline(delta, duration):
    """Measure a bare absolute-time sleep loop of period ``delta`` (the machine's floor)."""
    times = []
    t_next = time.monotonic()
    end = t_next + duration
    while t_next < end:
        t_next += delta
        time.sleep(max(0.0, t_next - time.monotonic()))
        times.append(time.monotonic())
    return {'receive_jitter': jitter(times, delta), 'count': len(times),
            'expected': int(round(duration / delta))}


def rclpy_baseline(delta, duration):
    """Measure a bare rclpy timer of period ``delta``: one node, nothing else to do."""
    import rclpy     # imported late, like in main: ROS_DOMAIN_ID is set first
    from rclpy.executors import SingleThreadedExecutor
    node = rclpy.create_node('bench_bare_timer')
    fired = []
    node.create_timer(delta, lambda: fired.append(time.monotonic()))
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + duration
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown()
        node.destroy_node()
    return {'timer_jitter': jitter(fired, delta), 'count': len(fired),
            'expected': int(round(duration / delta))}


def measure(helpers, kind, duration, warmup, delta, folder, extra=None, watch=False):
    """
    Run one topology (``extra``: more -p parameters) and return its timing figures.

    ``watch``: run host_stalls' idle watcher alongside and set the timer's irregular
    intervals against the stalls it saw.
    """
    namespace = f'/bench_{kind}'
    record = folder / f'{kind}.csv'
    probe = helpers.Probe(namespace, name=f'bench_probe_{kind}')
    watcher = host_stalls.Watcher(duration + warmup + 120.0) if watch else None
    topology = helpers.Topology(kind, namespace, dict(extra or {}, record_file=str(record)),
                                log_dir=folder)
    try:
        if not probe.wait_for(lambda: len(probe.roll) > 0, 60.0):
            raise RuntimeError(f'{kind}: no roll_cmd within 60 s\n{topology.outputs()}')
        time.sleep(warmup)
        t0 = time.monotonic()
        time.sleep(duration)
        received = [t for t, _ in probe.rolls_since(t0) if t < t0 + duration]
        t0_wall = time.time() - (time.monotonic() - t0)
    finally:
        codes = topology.stop(signal.SIGINT)
        probe.close()
        if watcher:
            watcher.stop()
    with open(record, newline='') as handle:
        rows = [r for r in csv.DictReader(handle)
                if t0_wall <= float(r['publish_time']) < t0_wall + duration]
    published = [float(r['publish_time']) for r in rows]
    fired = [float(r['tick_time']) for r in rows]
    latency = [float(r['latency']) for r in rows]
    laws = Counter(r['law'] for r in rows)
    reasons = Counter(r['reason'] for r in rows if r['reason'])
    step = [float(r['step_time']) for r in rows if r['step_time'] not in ('', 'nan')]
    # the latency's stages (records of a build without received_time: the whole wait)
    arrived = [float(r.get('received_time') or 'nan') for r in rows]
    stamp = [float(r['stamp']) for r in rows]
    stages = {'to_node': [x - s for x, s in zip(arrived, stamp) if x == x],
              'to_tick': [t - x for x, t in zip(arrived, fired) if x == x],
              'to_publish': [p - t for p, t in zip(published, fired)]}
    return {
        'topology': kind, 'exit_codes': codes, 'expected': int(round(duration / delta)),
        'count': len(received), 'receive_jitter': jitter(received, delta),
        'publish_jitter': jitter(published, delta), 'timer_jitter': jitter(fired, delta),
        'latency': stats(latency), 'step_time': stats(step),
        **{k: stats(v) for k, v in stages.items()},
        'mpc_share': laws['mpc'] / max(1, len(rows)), 'fallbacks': dict(reasons),
        'timer_stalls': _stall_lines(fired, delta, watcher),
    }


def _stall_lines(fired, delta, watcher):
    """Return the timer's jitter > 1 ms and its long intervals set against the stalls."""
    if watcher is None:
        return None
    seen = watcher.stalls()
    return [host_stalls.attribute(fired, delta, seen, 1e-3, 1e-3),
            host_stalls.attribute(fired, delta, seen, 0.5 * delta, 0.015)]


def _ms(d):
    return (f"{d['p50'] * 1e3:6.2f} {d['p90'] * 1e3:6.2f} {d['p99'] * 1e3:6.1f} "
            f"{d['max'] * 1e3:6.1f} {100 * d['le_1ms']:4.0f}%")


def report(results, delta):
    """Print the side-by-side table."""
    print(f'\nloop timing at delta = {delta * 1e3:.0f} ms   '
          '(ms: p50 p90 p99 max, share of values <= 1 ms)')
    head = f"{'':22s}" + ''.join(f'{r["topology"]:>34s}' for r in results)
    print(head)
    for key, label in (('receive_jitter', 'jitter, received'),
                       ('publish_jitter', 'jitter, published'),
                       ('timer_jitter', 'jitter, timer fired'),
                       ('latency', 'state -> command'),
                       ('to_node', '  stamp -> mpc node'),
                       ('to_tick', '  -> tick'),
                       ('to_publish', '  -> published'),
                       ('step_time', 'MPC step time')):
        print(f'{label:22s}' + ''.join(f'{_ms(r[key]):>34s}' if key in r else f'{"":>34s}'
                                       for r in results))
    print(f"{'  (mean)':22s}" + ''.join(
        f"{r['latency']['mean'] * 1e3:>34.2f}" if 'latency' in r else f'{"":>34s}'
        for r in results))
    print(f"{'commands / expected':22s}" + ''.join(
        f"{r['count']:>27d} / {r['expected']:<4d}" for r in results))
    print(f"{'MPC share':22s}" + ''.join(
        f"{r.get('mpc_share', float('nan')) * 100:>33.1f}%" for r in results))
    for r in results:
        if r.get('fallbacks'):
            print(f"fallbacks {r['topology']}: {r['fallbacks']}")
        for attribution in r.get('timer_stalls') or []:
            print(f"{r['topology']}: "
                  f"{host_stalls.describe_attribution(attribution, 'timer intervals')}")


def main(argv=None):
    """Run the benchmark; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=60.0, help='[s] measured time')
    parser.add_argument('--warmup', type=float, default=5.0, help='[s] before measuring')
    parser.add_argument('--topology', nargs='+', default=['controller', 'three_process'],
                        choices=['controller', 'three_process'])
    parser.add_argument('--realtime', type=int, default=0,
                        help='SCHED_FIFO priority for the executables (chrt -f); 0 = off')
    parser.add_argument('--json', default='', help='write the figures to this file')
    parser.add_argument('-p', '--param', action='append', default=[], metavar='NAME:=VALUE',
                        help='extra parameter for every executable, e.g. '
                             'mpc.publish_at_deadline:=false (YAML syntax for the value)')
    args = parser.parse_args(argv)

    import yaml
    extra = {}
    for item in args.param:
        name, _, value = item.partition(':=')
        extra[name] = yaml.safe_load(value)
    helpers = load_helpers()
    if args.realtime:
        helpers.PREFIX[:] = ['chrt', '-f', str(args.realtime)]
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, _lock = claim_domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='kite_mpc_bench_log_'))

    import rclpy
    from kite_mpc.nodes import parameters as params
    delta = params.load_yaml_values(params.default_params_file())['mpc.sample_period']
    folder = Path(tempfile.mkdtemp(prefix='kite_mpc_bench_'))
    print(f'ROS_DOMAIN_ID={os.environ["ROS_DOMAIN_ID"]}, load average '
          f'{os.getloadavg()[0]:.2f} on {os.cpu_count()} cores, records in {folder}')
    stalls_before = host_stalls.probe(5.0)
    print(host_stalls.describe(stalls_before), flush=True)
    results = [dict(baseline(delta, min(args.duration, 20.0)), topology='sleep baseline')]
    rclpy.init()
    try:
        print(f'measuring a bare rclpy timer for {min(args.duration, 20.0):g} s ...', flush=True)
        results.append(dict(rclpy_baseline(delta, min(args.duration, 20.0)),
                            topology='bare rclpy timer'))
        for kind in args.topology:
            print(f'measuring {kind} for {args.duration:g} s ...', flush=True)
            results.append(measure(helpers, kind, args.duration, args.warmup, delta, folder,
                                   extra, watch=True))
    finally:
        helpers.kill_leftovers()
        rclpy.try_shutdown()
    stalls_after = host_stalls.probe(5.0)
    report(results, delta)
    print(f'before: {host_stalls.describe(stalls_before)}')
    print(f'after:  {host_stalls.describe(stalls_after)}')
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(
            {'host_stalls': {'before': stalls_before, 'after': stalls_after},
             'results': results}, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
