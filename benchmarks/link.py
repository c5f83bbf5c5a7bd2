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
The loop over a lossy kite link: each ground mode against itself over a clean link.

    . scripts/env.sh
    nice python benchmarks/link.py [--plants paper dynamic stranger] [--seeds 0 1 2]
        [--loss 0.2] [--outage 0 0.5 2.0] [--modes plan hold]
        [--ground-modes auto mpc guidance] [--shipped] [--duration 35]
        [--json results/link.json]

Each flight runs over real DDS in two ROS domains: the kite domain holds ``plant``
(--plants: ``paper``; ``dynamic`` with config/dynamic_kite.yaml; ``stranger``, the
dynamic plant with benchmarks/kites/stranger.yaml, a kite the package was never tuned
on; the same file goes to every node of both sides), ``steering_buffer``
(mode ``plan``) and a second ``guidance`` node on kite_state_true (the true d, for the
measurement only); the ground domain holds ``controller`` with ``external_kite:=true``
(armed through its lifecycle services; mpc.compensate_age by --compensate-age, on by
default; mpc.link_delay = the link's mean delay, 50 ms, on an impaired link, by
--link-delay; mpc.curvature_ahead by --curvature-ahead, on; on the paper plant, which has
no actuator dead time, mpc.dead_time 0 by --match-dead-time, on; --shipped: none of
the three link options is given, the shipped defaults fly (since issue 40 the ground
measures the link itself; each flight records its ``link_uplink_age``,
``link_downlink``, ``link_downlink_planned``); mpc.mode by --ground-modes,
``auto`` (shipped), ``mpc`` or ``guidance``); ``link_emulator`` is the only path between
them.
Mode ``plan``: roll_cmd and roll_plan go down, the buffer drives the actuator; mode
``hold``: roll_cmd goes straight to the plant, which holds the last one (the baseline).
For every (loss, outage) of the grid the link has Gilbert-Elliott loss of that rate in
bursts of --burst packets both ways, 20 ms + U(0, 60) ms delay each way (reordering) and
outages of that length every --outage-period s from 12 s; (0, 0) is the lossless relay,
always flown. Both modes of a cell share the seed (the same packets are lost).

Per flight, after --settle s from the first command: steady RMS of the true d and the
RMS rate of the roll command the actuator got (sampled at delta), the whole-run rate,
the lowest elevation (a ground hit ends the dynamic plant), the buffer's safe entries
and longest newest-plan -> safe time (its bound: steering.max_age + steering.hold), the
time from each outage's end (the first packet through) to the first plan answering a
fresh state at the kite, warnings per second per cause and exceptions in the logs.
The table prints each cell's ratios ("x ref") to the clean-link flight (the lossless
relay, no delay) of the same plant, seed, kite mode and ground mode; the clean link's
own to the same mode with no link at all (``--modes direct``: the plant in the ground's
domain, no emulator, no buffer; flown on the clean cell only), if flown; and plan /
hold. Not a test: the numbers depend on the machine's load.
"""

import argparse
from collections import Counter, defaultdict
import json
import math
import os
from pathlib import Path
import re
import statistics
import tempfile
import threading
import time

import loop_timing

ROOT = Path(__file__).resolve().parents[1]
DELAY, JITTER = 0.02, 0.06       # [s] each way: 20-80 ms
OUTAGE_START = 12.0              # [s] after the emulator starts (~1 s before the first command)
#: the kites: (plant.fidelity, parameter file loaded after the shipped defaults or None)
PLANTS = {'paper': ('paper', None),
          'dynamic': ('dynamic', ROOT / 'config' / 'dynamic_kite.yaml'),
          'stranger': ('dynamic', ROOT / 'benchmarks' / 'kites' / 'stranger.yaml')}


class KiteSide:
    """What the kite domain shows: true d, the actuator's roll_cmd, plans, diagnostics."""

    def __init__(self, domain):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64
        from trajectory_msgs.msg import JointTrajectory

        from kite_mpc.nodes import messages as msgs
        self._msgs = msgs
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('link_benchmark', context=self.context)
        self.lock = threading.Lock()
        self.d, self.roll, self.plans, self.beta, self.steering = [], [], [], [], None
        q = msgs.EXTERNAL_HISTORY_QOS
        self.node.create_subscription(JointState, 'guidance_true', self._on_guidance, q)
        # the actuator's commands: a deep queue and the publisher's own stamp, so a stall of
        # this process is not read as a gap of the buffer's 40 Hz
        self.node.create_subscription(Float64, 'roll_cmd', self._on_roll,
                                      QoSProfile(depth=200, reliability=q.reliability,
                                                 durability=q.durability, history=q.history))
        self.node.create_subscription(JointTrajectory, 'roll_plan', self._on_plan, q)
        self.node.create_subscription(JointState, 'kite_state_true', self._on_true, q)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag,
                                      msgs.DIAGNOSTICS_QOS)
        self._executor = SingleThreadedExecutor(context=self.context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._executor.spin, daemon=True)
        self._thread.start()

    def _on_guidance(self, msg):
        try:
            g = self._msgs.parse_guidance(msg)
        except self._msgs.Rejected:
            return
        with self.lock:
            self.d.append((g.stamp_ns * 1e-9, g.d))

    def _on_roll(self, msg, info):
        sent = info.get('source_timestamp') or 0       # [ns, system clock] of the publisher
        with self.lock:
            self.roll.append((sent * 1e-9 if sent > 0 else time.time(), msg.data))

    def _on_plan(self, msg):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        with self.lock:
            self.plans.append((time.time(), stamp))

    def _on_true(self, msg):
        try:
            s = self._msgs.parse_full_state(msg)
        except self._msgs.Rejected:
            return
        with self.lock:
            self.beta.append(s.beta)

    def _on_diag(self, msg):
        for status in msg.status:
            if status.name.endswith(': steering'):
                with self.lock:
                    self.steering = {kv.key: kv.value for kv in status.values}

    def close(self):
        """Stop and shut the context down."""
        import rclpy
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def _link_params(loss, outage, args, mode, seed, kite_domain):
    p = {'link.kite_domain': kite_domain, 'link.seed': seed,
         'link.downlink_topics': ('roll_cmd::roll_cmd_ground,roll_plan' if mode == 'plan'
                                  else 'roll_cmd')}
    impaired = loss > 0.0 or outage > 0.0
    for side in ('uplink', 'downlink'):
        p.update({f'link.{side}.loss': loss, f'link.{side}.loss_model': 'gilbert_elliott',
                  f'link.{side}.burst_length': args.burst,
                  f'link.{side}.delay': DELAY if impaired else 0.0,
                  f'link.{side}.jitter': JITTER if impaired else 0.0})
    if outage > 0.0:
        p.update({'link.outage_duration': outage, 'link.outage_period': args.outage_period,
                  'link.outage_start': OUTAGE_START})
    return p


def _warning_bursts(text):
    """
    Return the most warnings of one cause within any 1 s window of one process's log.

    A cause: the logger and its text with the numbers taken out. The middleware's own
    start-up lines (logger ``rcl``) are not the package's.
    """
    times = defaultdict(list)
    for m in re.finditer(r'\[(WARN|ERROR)\] \[(\d+\.\d+)\] \[([^\]]+)\]: ([^\n]*)', text):
        if m.group(3).startswith('rcl'):
            continue
        cause = (m.group(3), re.sub(r'[-+]?\d[\d.e+-]*', '#', m.group(4))[:60])
        times[cause].append(float(m.group(2)))
    worst = 0
    for ts in times.values():
        ts.sort()
        j = 0
        for i, t in enumerate(ts):
            while ts[j] <= t - 1.0:
                j += 1
            worst = max(worst, i - j + 1)
    return worst


def _rms(values):
    return math.sqrt(sum(v * v for v in values) / len(values)) if values else math.nan


def _roll_rate(rolls, t0, t1, delta):
    """Return the RMS rate [deg/s] of the held roll command sampled every delta in [t0, t1]."""
    rolls = sorted(rolls)
    out, k, held, t, prev = [], 0, None, t0, None
    while t <= t1:
        while k < len(rolls) and rolls[k][0] <= t:
            held = rolls[k][1]
            k += 1
        if held is not None and prev is not None:
            out.append((held - prev) / delta)
        prev, t = held, t + delta
    return math.degrees(_rms(out))


def _resumes(kite, ground_states, outage):
    """Return [s] from each outage's end (first packet back) to the first fresh plan."""
    if outage <= 0.0:
        return []
    plans = sorted(kite.plans)
    arrivals = sorted([t for t, _ in plans] + ground_states)
    out = []
    for a, b in zip(arrivals, arrivals[1:]):
        if b - a > 0.8 * outage:          # the gap of an outage: b is the first packet back
            back = b - DELAY
            fresh = [t for t, stamp in plans if t >= back and stamp >= back - DELAY - JITTER]
            out.append((fresh[0] - back) if fresh else math.inf)
    return out


def fly(h, args, plant, seed, loss, outage, mode, domains, folder, ground='auto'):
    """Fly one flight (kite side ``mode``, ground mpc.mode ``ground``); return its measurements."""
    ground_domain, kite_domain = domains
    direct = mode == 'direct'       # no link: the kite in the ground's own domain
    if direct:
        kite_domain = ground_domain
    kite_env = {'ROS_DOMAIN_ID': str(kite_domain)}
    fidelity, file = PLANTS[plant]
    extra = ['--params-file', str(file)] if file is not None else []
    ros_args = extra + ['-p', f'plant.fidelity:={fidelity}']
    log = Path(tempfile.mkdtemp(prefix=f'{plant}_{mode}_{ground}_{loss}_{outage}_',
                                dir=folder))
    procs = []
    kite = KiteSide(kite_domain)
    probe = h.Probe('/', name='link_benchmark_ground')
    try:
        procs.append(h.RosProcess('plant', env=kite_env, ros_args=ros_args, log_dir=log))
        procs.append(h.RosProcess('guidance', env=kite_env, log_dir=log, ros_args=extra + [
            '-r', '__node:=guidance_true', '-r', 'kite_state:=kite_state_true',
            '-r', 'guidance:=guidance_true', '-p', 'estimator.enabled:=false']))
        if mode == 'plan':
            procs.append(h.RosProcess('steering_buffer', env=kite_env, log_dir=log,
                                      ros_args=extra + ([] if args.buffer_rate_max is None else
                                                        ['-p', 'kite.roll_rate_max:='
                                                         f'{args.buffer_rate_max}'])))
        lead = DELAY + 0.5 * JITTER if (loss > 0.0 or outage > 0.0) else 0.0
        options = {} if args.shipped else {
            'mpc.compensate_age': args.compensate_age,
            'mpc.link_delay': lead if args.link_delay else 0.0,
            'mpc.curvature_ahead': args.curvature_ahead}
        procs.append(h.RosProcess('controller', params={
            'external_kite': True, 'mpc.mode': ground, **options,
            # the paper plant has no actuator dead time (plant.actuator_dead_time: dynamic)
            **({'mpc.dead_time': 0.0} if plant == 'paper' and args.match_dead_time else {})},
            ros_args=extra, log_dir=log))
        probe.arm('mpc')
        if not direct:
            procs.append(h.RosProcess('link_emulator', log_dir=log, params=_link_params(
                loss, outage, args, mode, seed, kite_domain)))
        if not probe.wait_for(lambda: kite.roll, 20.0):
            raise RuntimeError('no roll_cmd reached the kite:\n' + '\n'.join(
                p.output()[-2000:] for p in procs))
        t0 = kite.roll[0][0]
        while time.time() < t0 + args.duration:
            time.sleep(0.2)
        mpc = probe.last_status('mpc')
    finally:
        codes = h.stop_all(procs)
        outputs = [p.output() for p in procs]
        logs = '\n'.join(outputs)
        states = [t + (time.time() - time.monotonic()) for t, _ in probe.states]
        probe.close()
        kite.close()
    with kite.lock:
        d = [v for t, v in kite.d if t >= t0 + args.settle]
        steady = (t0 + args.settle, t0 + args.duration)
        result = {
            'plant': plant, 'seed': seed, 'loss': loss, 'outage': outage, 'mode': mode,
            'ground': ground, 'shipped': args.shipped, 'buffer_rate_max': args.buffer_rate_max,
            'rms_d': _rms(d), 'max_d': max(map(abs, d)) if d else math.nan,
            'rate': _roll_rate(kite.roll, *steady, 0.05),
            'rate_whole': _roll_rate(kite.roll, t0, t0 + args.duration, 0.05),
            'min_elevation_deg': math.degrees(min(kite.beta)) if kite.beta else math.nan,
            'ground_hit': 'plant failed' in logs or (min(kite.beta) <= 0.0 if kite.beta
                                                     else True),
            'exceptions': logs.count('Traceback'),
            'warnings_per_s_max': max(map(_warning_bursts, outputs)),
            'exit_codes': codes, 'resume_s': _resumes(kite, states, outage),
            'mpc_share': float(h.diag_values(mpc).get('mpc_share', 'nan')) if mpc else math.nan,
            # what the ground measured of the link (issue 40; NaN: not reported)
            **{k: float(h.diag_values(mpc).get(k, 'nan')) if mpc else math.nan
               for k in ('link_uplink_age', 'link_downlink', 'link_downlink_planned')}}
        if kite.steering is not None:
            s = kite.steering
            result.update(safe_entered=int(s['safe_entered']),
                          safe_delay_max=float(s['safe_delay_max']),
                          safe_after=float(s['safe_after']))
    return result


def main():
    """Fly the grid; print and optionally store the table."""
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--seeds', nargs='+', type=int, default=[0, 1, 2])
    ap.add_argument('--loss', nargs='+', type=float, default=[0.2])
    ap.add_argument('--outage', nargs='+', type=float, default=[0.0, 0.5, 2.0])
    ap.add_argument('--outage-period', type=float, default=10.0)
    ap.add_argument('--burst', type=float, default=4.0)
    ap.add_argument('--plants', nargs='+', default=['paper', 'dynamic'], choices=list(PLANTS))
    ap.add_argument('--modes', nargs='+', default=['plan', 'hold'],
                    choices=['plan', 'hold', 'direct'],
                    help='the kite side: steering_buffer plays the plan | the plant holds '
                    'the last relayed roll_cmd | direct: no link at all, the plant in the '
                    "ground's domain (flown on the clean cell only)")
    ap.add_argument('--ground-modes', nargs='+', default=['auto'],
                    choices=['auto', 'mpc', 'guidance'], help='mpc.mode of the controller')
    ap.add_argument('--shipped', action='store_true',
                    help='give the controller no link option (compensate_age, link_delay, '
                    'curvature_ahead): the shipped defaults')
    ap.add_argument('--duration', type=float, default=35.0)
    ap.add_argument('--settle', type=float, default=10.0)
    ap.add_argument('--compensate-age', action=argparse.BooleanOptionalAction, default=True,
                    help='mpc.compensate_age of the controller (default: on)')
    ap.add_argument('--link-delay', action=argparse.BooleanOptionalAction, default=True,
                    help='mpc.link_delay = the mean downlink delay (50 ms) on impaired links')
    ap.add_argument('--curvature-ahead', action=argparse.BooleanOptionalAction, default=True,
                    help='mpc.curvature_ahead of the controller (default: on)')
    ap.add_argument('--match-dead-time', action=argparse.BooleanOptionalAction, default=True,
                    help='mpc.dead_time 0 on the paper plant, which has none (default: on)')
    ap.add_argument('--buffer-rate-max', type=float, default=None,
                    help="kite.roll_rate_max of steering_buffer only [rad/s] (default: the "
                    "kite's, as every node)")
    ap.add_argument('--json', default='')
    args = ap.parse_args()
    h = loop_timing.load_helpers()
    ground_domain, lock_g = h.claim_domain_id()
    kite_domain, lock_k = h.claim_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(ground_domain)
    import rclpy
    rclpy.init()
    folder = Path(tempfile.mkdtemp(prefix='kite_link_'))
    cells = [(0.0, 0.0)] + [(ls, o) for ls in args.loss for o in args.outage
                            if (ls, o) != (0.0, 0.0)]
    results = []
    try:
        for plant in args.plants:
            for seed in args.seeds:
                for loss, outage in cells:
                    for ground in args.ground_modes:
                        for mode in args.modes:
                            if mode == 'direct' and (loss, outage) != (0.0, 0.0):
                                continue
                            r = fly(h, args, plant, seed, loss, outage, mode,
                                    (ground_domain, kite_domain), folder, ground)
                            results.append(r)
                            print(json.dumps(r), flush=True)
    finally:
        h.kill_leftovers()
        rclpy.try_shutdown()
        lock_g.close()
        lock_k.close()
    report(results)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=1))


def _describe(loss, outage, mode='plan', burst=4.0):
    if mode == 'direct':
        return 'no link (one domain)'
    if loss <= 0.0 and outage <= 0.0:
        return 'clean (lossless relay)'
    text = f'{100 * loss:g} % GE bursts {burst:g}, 20-80 ms'
    return text + (f', {outage:g} s outages' if outage > 0.0 else '')


def report(results):
    """Print per plant, cell, kite mode and ground mode: RMS d, rate, x the clean link."""
    by = {(r['plant'], r['seed'], r['loss'], r['outage'], r['mode'], r.get('ground', 'auto')):
          r for r in results}
    rows = defaultdict(list)
    for (plant, seed, loss, outage, mode, ground), r in by.items():
        # the reference: a lossy link's is the clean link (same kite side and mode); the
        # clean link's the same mode with no link at all (--modes direct), if flown
        base = by.get((plant, seed, 0.0, 0.0, mode, ground))
        if mode != 'direct' and (loss, outage) == (0.0, 0.0):
            base = by.get((plant, seed, 0.0, 0.0, 'direct', ground)) or base
        other = by.get((plant, seed, loss, outage, 'hold', ground))
        rows[(plant, loss, outage, mode, ground)].append((
            r['rms_d'], r['rate'], r['rms_d'] / base['rms_d'] if base else math.nan,
            r['rate'] / base['rate'] if base else math.nan,
            r['rms_d'] / other['rms_d'] if other and mode == 'plan' else math.nan,
            r['mpc_share']))

    def cell(values):
        values = [v for v in values if math.isfinite(v)]
        if not values:
            return '-'
        if len(values) == 1:
            return f'{values[0]:.2f}'
        return f'{statistics.mean(values):.2f} ({min(values):.2f}-{max(values):.2f})'
    print('\n| plant | link | kite | ground mode | steady RMS d [m] | roll rate [deg/s] | '
          'd x ref | rate x ref | plan / hold | mpc share | seeds |\n'
          '|---|---|---|---|---:|---:|---:|---:|---:|---:|---:|')
    for key in sorted(rows, key=lambda k: (k[0], k[4], k[1], k[2], k[3])):
        cols = list(zip(*rows[key]))
        print(f'| {key[0]} | {_describe(key[1], key[2], key[3])} | {key[3]} | {key[4]} | '
              + ' | '.join(cell(c) for c in cols) + f' | {len(rows[key])} |')
    safety = Counter()
    for r in results:
        safety['flights'] += 1
        safety['ground hits'] += bool(r['ground_hit'])
        safety['exceptions'] += r['exceptions']
        safety['worst warnings/s of one cause'] = max(safety['worst warnings/s of one cause'],
                                                      r['warnings_per_s_max'])
    print(dict(safety))
    for r in results:
        if r['outage'] >= 2.0 and r['mode'] == 'plan':
            print(f"{r['plant']} seed {r['seed']} {r['outage']} s outages: safe entered "
                  f"{r.get('safe_entered')} x, newest plan -> safe max "
                  f"{r.get('safe_delay_max', math.nan):.3f} s (bound {r.get('safe_after')}), "
                  f"resume after link return [s] {[round(x, 2) for x in r['resume_s']]}")


if __name__ == '__main__':
    main()
