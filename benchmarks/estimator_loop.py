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
The state estimator in the installed closed loop: estimate error and tracking, on / off.

    . scripts/env.sh
    python benchmarks/estimator_loop.py [--seeds 1 2 3] [--warmup 10] [--duration 30]
                                        [-p name:=value ...]

For each seed it runs ``controller`` on the realistic plant (``plant.fidelity:
realistic``, gusts, roll lag, 0.3 m noise) with ``estimator.enabled`` false, then true,
waits ``--warmup`` s after the first roll_cmd (capture), then measures ``--duration`` s
against the plant's ``kite_state_true``:

* the 2-D position error [m] of ``kite_state`` (raw) and of ``kite_state_estimate``, RMS,
  and the RMS of the estimate's errors normalised by its own std (about 1: consistent);
* the RMS of the true cross-track distance d [m] (K_GL's projection of the true state)
  and of the roll rate of roll_cmd [rad/s] (what the kite's actuator does).

Not a test: the numbers depend on the machine and what else runs on it.
"""

import argparse
import math
import os
from pathlib import Path
import tempfile
import threading
import time

import numpy as np
import loop_timing
import yaml


def run(helpers, seed, enabled, warmup, duration, extra, folder):
    """Return the measures of one closed loop (a dict)."""
    from sensor_msgs.msg import JointState

    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import messages as msgs
    from kite_mpc.nodes import parameters as params
    from kite_mpc.path import make_path
    namespace = f"/bench_estimator_{seed}_{'on' if enabled else 'off'}"
    values = dict(params.load_yaml_values(params.default_params_file()))
    settings = dict({'plant.fidelity': 'realistic', 'plant.seed': seed,
                     'estimator.enabled': enabled}, **extra)
    values.update(settings)
    probe = helpers.Probe(namespace)
    lock, got = threading.Lock(), {'kite_state_true': {}, 'kite_state_estimate': {}}

    def keep(store):
        def callback(msg):
            s = msgs.parse_full_state(msg)
            with lock:
                store[s.stamp_ns] = s
        return callback
    for topic, store in got.items():
        probe.node.create_subscription(JointState, topic, keep(store), msgs.CONTROL_QOS)
    loop = helpers.Topology('controller', namespace, settings, log_dir=folder)
    try:
        if not probe.wait_for(lambda: probe.rolls_since(0.0), 60.0):
            raise RuntimeError(loop.outputs())
        time.sleep(warmup)
        t0 = time.monotonic()
        with probe.lock:
            s0 = max(s.stamp_ns for _, s in probe.states)
        time.sleep(duration)
        rolls = [v for t, v in probe.rolls_since(t0)]
        with probe.lock:
            raw = {s.stamp_ns: s for _, s in probe.states if s.stamp_ns >= s0}
        with lock:
            true = {k: v for k, v in got['kite_state_true'].items() if k >= s0}
            est = {k: v for k, v in got['kite_state_estimate'].items() if k >= s0}
    finally:
        loop.stop()
        probe.close()
    r = values['kite.tether_length']

    def err(a, b):
        dphi = (a.phi - b.phi + math.pi) % (2 * math.pi) - math.pi
        return math.hypot(dphi * r * math.cos(b.beta), (a.beta - b.beta) * r)
    stamps = sorted(set(true) & set(raw))
    law = GuidanceLaw(make_path(params.path_params(values), r), params.kite_params(values),
                      params.guidance_params(values), r)
    d = [law.compute(true[k].phi, true[k].beta, true[k].phi_dot, true[k].beta_dot).d
         for k in stamps]
    out = {'seed': seed, 'estimator': 'on' if enabled else 'off', 'states': len(stamps),
           'raw_error': math.sqrt(np.mean([err(raw[k], true[k]) ** 2 for k in stamps])),
           'd_true_rms': math.sqrt(np.nanmean(np.square(d))),
           'roll_rate_rms': math.sqrt(np.mean(np.square(np.diff(rolls)
                                                        / values['mpc.sample_period'])))}
    both = [k for k in stamps if k in est]
    if both:
        e = np.array([[(est[k].phi - true[k].phi + math.pi) % (2 * math.pi) - math.pi,
                       est[k].beta - true[k].beta,
                       (est[k].heading - true[k].heading + math.pi) % (2 * math.pi) - math.pi,
                       est[k].speed - true[k].speed] for k in both])
        z = e / np.array([est[k].std[:4] for k in both])
        out.update(estimate_error=math.sqrt(np.mean([err(est[k], true[k]) ** 2 for k in both])),
                   z_rms=' '.join(f'{x:.2f}' for x in np.sqrt(np.mean(z ** 2, axis=0))))
    return out


def main(argv=None):
    """Run the loops and print one row per seed and setting."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seeds', type=int, nargs='+', default=[1, 2, 3])
    parser.add_argument('--warmup', type=float, default=10.0)
    parser.add_argument('--duration', type=float, default=30.0)
    parser.add_argument('-p', '--param', action='append', default=[],
                        help='name:=value passed to the controller (YAML value)')
    args = parser.parse_args(argv)
    extra = {}
    for item in args.param:
        name, _, value = item.partition(':=')
        extra[name] = yaml.safe_load(value)
    helpers = loop_timing.load_helpers()
    if 'ROS_DOMAIN_ID' not in os.environ:
        domain, _lock = helpers.claim_domain_id()
        os.environ['ROS_DOMAIN_ID'] = str(domain)
    os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='kite_mpc_bench_log_'))
    folder = Path(tempfile.mkdtemp(prefix='kite_mpc_bench_'))
    import rclpy
    rclpy.init()
    rows = []
    try:
        for seed in args.seeds:
            for enabled in (False, True):
                rows.append(run(helpers, seed, enabled, args.warmup, args.duration, extra,
                                folder))
                print(rows[-1], flush=True)
    finally:
        helpers.kill_leftovers()
        rclpy.try_shutdown()
    print('\n| seed | estimator | raw position error [m] | estimate error [m] | z RMS '
          '(phi, beta, chi, v) | RMS d true [m] | RMS roll rate [rad/s] |')
    print('|---|---|---|---|---|---|---|')
    for row in rows:
        print(f"| {row['seed']} | {row['estimator']} | {row['raw_error']:.3f} | "
              f"{row.get('estimate_error', math.nan):.3f} | {row.get('z_rms', '-')} | "
              f"{row['d_true_rms']:.3f} | {row['roll_rate_rms']:.3f} |")
    for enabled in ('off', 'on'):
        sel = [r for r in rows if r['estimator'] == enabled]
        d = [r['d_true_rms'] for r in sel]
        rate = [r['roll_rate_rms'] for r in sel]
        print(f'estimator {enabled}: RMS d true {np.mean(d):.3f} +- {np.std(d):.3f} m, '
              f'RMS roll rate {np.mean(rate):.3f} +- {np.std(rate):.3f} rad/s '
              f'({len(sel)} seeds)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
