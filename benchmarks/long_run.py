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
Long run of the closed loop on the realistic plant: memory, ticks, fallbacks, cross-track.

    . scripts/env.sh
    python benchmarks/long_run.py [--core-duration 3600] [--core-window 600]
                                  [--ros-duration 600] [--ros-window 60]
                                  [--seed 0] [--skip-core] [--skip-ros] [--json out.json]

Part 1, **core** (no ROS, faster than real time): the evaluation's loop
(kite_mpc/evaluation/scenarios.py: the same Setup from the shipped YAML, the same start
as scenario ``eight_realistic``, KitePlant 'realistic' = wind-window speed, roll lag,
gusts, measurement noise; GuidanceLaw; the MpcAdapter that passes curvature and a_s)
for ``--core-duration`` s of flight time, without keeping per-tick rows. Per window of
``--core-window`` s of flight time: ticks, missed ticks (a tick whose command is not a
finite roll within +-psi_max; must be 0), MPC share, fallbacks by reason (``late`` =
the MPC answer missed the tick's wall-clock budget, the guidance command went out),
cross-track RMS of the TRUE state (and of the measured one), resident memory (VmRSS of
this process) at the window's end, and the wall time the window took.

Part 2, **ROS** (real time): the installed ``controller`` executable (plant fidelity
realistic) with ``record_file`` and ``run_duration`` = ``--ros-duration``; its VmRSS
is sampled every ``--ros-window`` s. Per window of ``--ros-window`` s of wall time
(default 1 minute), from the record: ticks published, missed ticks (the slots of the
timer's grid tick_0 + k delta in the window minus the commands published), MPC share,
fallbacks by reason, cross-track RMS of the measured d, VmRSS at the window's end.

Exit code 0; the numbers depend on the machine and on what else runs on it.
"""

import argparse
from collections import Counter
import csv
import json
import math
import os
from pathlib import Path
import tempfile
import threading
import time

import host_stalls
import loop_timing
import numpy as np


def rss_mb(pid='self'):
    """Return the resident set size VmRSS [MB] of a process (nan if it is gone)."""
    try:
        for line in Path(f'/proc/{pid}/status').read_text().splitlines():
            if line.startswith('VmRSS:'):
                return int(line.split()[1]) / 1024.0
    except OSError:
        pass
    return math.nan


class WindowStats:
    """Aggregates of one window (no per-tick storage)."""

    def __init__(self, start):
        self.start = start          # [s] flight or wall time at the window's start
        self.ticks = 0
        self.missed = 0
        self.mpc = 0
        self.reasons = Counter()
        self.d2 = 0.0               # [m^2] sum of d^2 (true state on the core)
        self.dm2 = 0.0              # [m^2] sum of measured d^2
        self.nd = 0
        self.non_finite = 0         # ticks with a non-finite d or command
        self.rss = math.nan         # [MB] at the window's end
        self.wall = math.nan        # [s] wall time the window took

    def row(self, end):
        """Return the window's figures as a dict."""
        return {'start': self.start, 'end': end, 'ticks': self.ticks, 'missed': self.missed,
                'mpc_share': self.mpc / self.ticks if self.ticks else math.nan,
                'fallbacks': dict(self.reasons),
                'd_rms': math.sqrt(self.d2 / self.nd) if self.nd else math.nan,
                'd_rms_measured': math.sqrt(self.dm2 / self.nd) if self.nd else math.nan,
                'non_finite': self.non_finite, 'rss_mb': self.rss, 'wall': self.wall}


def run_core(duration, window, seed=0, progress=True):
    """Fly the core closed loop for ``duration`` s; return (rows, summary)."""
    from kite_mpc.evaluation import scenarios as sc
    from kite_mpc.evaluation.controllers import make_controller, Observation
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.plant import KitePlant

    setup = sc.load_setup()
    scenario = sc.scenarios_by_name(['eight_realistic'])[0]
    path_params, tether = sc.scenario_path_params(setup, scenario)
    path = sc.cached_path(path_params, tether)
    plant = KitePlant(sc.plant_params(setup, scenario, seed), setup.kite)
    s0, d0, eta2_0 = scenario.start(path, setup.lookahead)
    phi0, beta0, chi0 = sc.initial_state(path, s0, d0, eta2_0)
    plant.reset(phi=phi0, beta=beta0, heading=chi0)
    law = GuidanceLaw(path, setup.kite, setup.guidance, tether)
    truth_law = GuidanceLaw(path, setup.kite, setup.guidance, tether)
    controller = make_controller('mpc', setup.kite, setup.lookahead, setup.sample_period,
                                 setup.budget, setup.mpc)
    controller.reset()
    delta, psi_max = setup.sample_period, setup.kite.psi_max
    ticks = int(round(duration / delta))
    per_window = max(1, int(round(window / delta)))
    rows = []
    rss_start = None
    w = WindowStats(0.0)
    wall0 = time.perf_counter()
    w_wall = wall0
    try:
        for k in range(ticks):
            meas = plant.measure()
            g = law.compute(meas.phi, meas.beta, meas.phi_dot, meas.beta_dot)
            obs = Observation(d=g.d, eta2=g.eta2, speed=g.speed, lift=g.lift, k_gl=g.roll,
                              eta=g.eta, valid=bool(g.valid), reason=str(g.reason),
                              curvature=g.curvature, a_s=g.a_s, s_q=g.s_q, path=path)
            dec = controller.command(obs)
            roll = float(dec.roll)
            w.ticks += 1
            if not (math.isfinite(roll) and abs(roll) <= psi_max):
                w.missed += 1
                roll = 0.0
            w.mpc += dec.law == 'mpc'
            if dec.reason:
                w.reasons[dec.reason] += 1
            true = plant.true_state()
            gt = truth_law.compute(true.phi, true.beta, true.phi_dot, true.beta_dot)
            if g.valid and gt.valid and math.isfinite(gt.d) and math.isfinite(g.d):
                w.d2 += gt.d ** 2
                w.dm2 += g.d ** 2
                w.nd += 1
            else:
                w.non_finite += 1
            plant.advance(roll, delta)
            if rss_start is None:
                rss_start = rss_mb()   # after the first tick: solver built and warm
            if (k + 1) % per_window == 0 or k + 1 == ticks:
                now = time.perf_counter()
                w.rss, w.wall = rss_mb(), now - w_wall
                rows.append(w.row((k + 1) * delta))
                if progress:
                    print(_core_line(rows[-1]), flush=True)
                w, w_wall = WindowStats((k + 1) * delta), now
    finally:
        controller.close()
    wall = time.perf_counter() - wall0
    summary = {'flight_time': ticks * delta, 'wall_time': wall,
               'speed_up': ticks * delta / wall, 'ticks': sum(r['ticks'] for r in rows),
               'missed': sum(r['missed'] for r in rows),
               'non_finite': sum(r['non_finite'] for r in rows),
               'fallbacks': dict(sum((Counter(r['fallbacks']) for r in rows), Counter())),
               'rss_start_mb': rss_start, 'rss_end_mb': rows[-1]['rss_mb'] if rows else math.nan,
               'at_edge': bool(np.any(plant.at_edge))}
    return rows, summary


def _reasons(reasons):
    return ', '.join(f'{k} {v}' for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])) \
        or '-'


def _core_line(r):
    return (f"{r['start'] / 60:6.0f}-{r['end'] / 60:<4.0f} {r['ticks']:7d} {r['missed']:6d} "
            f"{100 * r['mpc_share']:6.1f} {r['d_rms']:8.2f} {r['d_rms_measured']:8.2f} "
            f"{r['rss_mb']:8.1f} {r['wall']:7.1f}  {_reasons(r['fallbacks'])}")


CORE_HEAD = (f"{'min':>11s} {'ticks':>7s} {'missed':>6s} {'MPC %':>6s} {'d RMS':>8s} "
             f"{'d meas':>8s} {'RSS MB':>8s} {'wall s':>7s}  fallbacks")


def run_ros(duration, window, folder, namespace='/long_run', extra=None, progress=True):
    """Run ``controller`` for ``duration`` s of real time; return (rows, summary)."""
    from kite_mpc.nodes import parameters as params
    helpers = loop_timing.load_helpers()
    delta = params.load_yaml_values(params.default_params_file())['mpc.sample_period']
    record = Path(folder) / 'long_run.csv'
    process = helpers.RosProcess(
        'controller', namespace,
        dict(extra or {}, **{'plant.fidelity': 'realistic', 'record_file': str(record),
                             'run_duration': float(duration), 'status_period': 60.0}),
        log_dir=folder)
    samples = []                       # (wall time since start [s], VmRSS [MB])
    stop = threading.Event()

    def monitor():
        t0 = time.monotonic()
        samples.append((0.0, rss_mb(process.proc.pid)))
        while not stop.wait(min(window, 10.0)):
            samples.append((time.monotonic() - t0, rss_mb(process.proc.pid)))
    thread = threading.Thread(target=monitor, daemon=True)
    watcher = host_stalls.Watcher(duration + 90.0)
    try:
        end = time.monotonic() + 60.0   # first ticks in the record (start-up)
        while time.monotonic() < end and (not record.exists() or
                                          len(record.read_text().splitlines()) < 3):
            time.sleep(0.2)
        thread.start()
        code = process.wait(duration + 60.0)
    finally:
        stop.set()
        process.stop()
        watcher.stop()
    thread.join(timeout=2.0)
    with open(record, newline='') as handle:
        rows_in = list(csv.DictReader(handle))
    publish = np.array([float(r['publish_time']) for r in rows_in])
    t_start = publish[0]
    # The timer runs on the absolute grid tick_0 + k delta; a window is a range of slots
    # k and its missed ticks are its slots minus the commands published in it.
    tick_0 = float(rows_in[0]['tick_time'])
    slot = np.array([int(round((float(r['tick_time']) - tick_0) / delta)) for r in rows_in])
    per_window = max(1, int(round(window / delta)))
    last = int(slot.max())
    rows = []
    n_windows = last // per_window + 1
    rss_start = samples[0][1] if samples else math.nan
    for i in range(n_windows):
        ka, kb = i * per_window, min((i + 1) * per_window, last + 1)
        sel = [r for r, k in zip(rows_in, slot) if ka <= k < kb]
        w = WindowStats(i * window)
        w.ticks = len(sel)
        w.missed = max(0, (kb - ka) - len(sel))
        w.mpc = sum(r['law'] == 'mpc' for r in sel)
        w.reasons = Counter(r['reason'] for r in sel if r['reason'])
        d = np.array([float(r['d']) for r in sel])
        rolls = np.array([float(r['roll_cmd']) for r in sel])
        w.non_finite = int(np.sum(~np.isfinite(d)) + np.sum(~np.isfinite(rolls)))
        fin = d[np.isfinite(d)]
        w.nd, w.dm2 = len(fin), float(np.sum(fin ** 2))
        w.d2 = w.dm2
        later = [m for t, m in samples if t >= (i + 1) * window - 1.0]
        w.rss = later[0] if later else (samples[-1][1] if samples else math.nan)
        rows.append(w.row((i + 1) * window))
        if progress:
            print(_ros_line(rows[-1]), flush=True)
    stalls = host_stalls.attribute([float(r['tick_time']) for r in rows_in], delta,
                                   watcher.stalls(), 0.5 * delta, 0.015)
    finite_rss = [m for _, m in samples if math.isfinite(m)]
    half = [m for t, m in samples if t >= 0.5 * duration and math.isfinite(m)]
    intervals = np.diff(publish)
    summary = {'exit_code': code, 'duration': float(publish[-1] - t_start),
               'ticks': len(rows_in), 'expected': last + 1,
               'missed': sum(r['missed'] for r in rows),
               'non_finite': sum(r['non_finite'] for r in rows),
               'max_interval': float(intervals.max()) if intervals.size else math.nan,
               'max_abs_roll': float(np.max(np.abs([float(r['roll_cmd']) for r in rows_in]))),
               'fallbacks': dict(sum((Counter(r['fallbacks']) for r in rows), Counter())),
               'rss_start_mb': rss_start,
               'rss_end_mb': finite_rss[-1] if finite_rss else math.nan,
               'rss_max_mb': max(finite_rss) if finite_rss else math.nan,
               'rss_second_half_growth_mb': half[-1] - half[0] if half else math.nan,
               'long_intervals': stalls}
    return rows, summary


def _ros_line(r):
    return (f"{r['start'] / 60:6.1f}-{r['end'] / 60:<4.1f} {r['ticks']:7d} {r['missed']:6d} "
            f"{100 * r['mpc_share']:6.1f} {r['d_rms']:8.2f} {r['rss_mb']:8.1f}  "
            f"{_reasons(r['fallbacks'])}")


ROS_HEAD = (f"{'min':>11s} {'ticks':>7s} {'missed':>6s} {'MPC %':>6s} {'d RMS':>8s} "
            f"{'RSS MB':>8s}  fallbacks")


def main(argv=None):
    """Run the long run; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--core-duration', type=float, default=3600.0,
                        help='[s] flight time of the core run')
    parser.add_argument('--core-window', type=float, default=600.0, help='[s] flight time')
    parser.add_argument('--ros-duration', type=float, default=600.0,
                        help='[s] real time through the ROS nodes')
    parser.add_argument('--ros-window', type=float, default=60.0, help='[s] wall time')
    parser.add_argument('--seed', type=int, default=0, help='gusts and noise of the core run')
    parser.add_argument('--skip-core', action='store_true')
    parser.add_argument('--skip-ros', action='store_true')
    parser.add_argument('--json', default='', help='write the figures to this file')
    args = parser.parse_args(argv)
    out = {}
    print(f'load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores', flush=True)
    if not args.skip_core:
        print(f'\ncore closed loop, realistic plant, {args.core_duration:g} s of flight time, '
              f'windows of {args.core_window:g} s (d RMS: true state)\n{CORE_HEAD}', flush=True)
        rows, summary = run_core(args.core_duration, args.core_window, args.seed)
        print(f"core: {summary['ticks']} ticks, {summary['missed']} missed, "
              f"{summary['non_finite']} non-finite, wall {summary['wall_time']:.0f} s "
              f"({summary['speed_up']:.1f}x real time), RSS {summary['rss_start_mb']:.1f} -> "
              f"{summary['rss_end_mb']:.1f} MB, fallbacks {_reasons(summary['fallbacks'])}")
        out['core'] = {'windows': rows, 'summary': summary}
    if not args.skip_ros:
        if 'ROS_DOMAIN_ID' not in os.environ:
            domain, _lock = loop_timing.claim_domain_id()
            os.environ['ROS_DOMAIN_ID'] = str(domain)
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        os.environ.setdefault('ROS_LOG_DIR', tempfile.mkdtemp(prefix='kite_mpc_long_log_'))
        folder = Path(tempfile.mkdtemp(prefix='kite_mpc_long_'))
        print(f'\nROS controller, realistic plant, {args.ros_duration:g} s real time, windows '
              f'of {args.ros_window:g} s (d RMS: measured), record in {folder}\n{ROS_HEAD}',
              flush=True)
        rows, summary = run_ros(args.ros_duration, args.ros_window, folder)
        print(f"ros: exit code {summary['exit_code']}, {summary['ticks']} ticks of "
              f"{summary['expected']} expected, {summary['missed']} missed, longest interval "
              f"{summary['max_interval'] * 1e3:.0f} ms, max |roll| {summary['max_abs_roll']:.4f} "
              f"rad, RSS {summary['rss_start_mb']:.1f} -> {summary['rss_end_mb']:.1f} MB "
              f"(max {summary['rss_max_mb']:.1f}; second half {summary['rss_second_half_growth_mb']:+.1f}), "
              f"fallbacks {_reasons(summary['fallbacks'])}")
        print('ros: ' + host_stalls.describe_attribution(summary['long_intervals'],
                                                         'tick intervals'))
        out['ros'] = {'windows': rows, 'summary': summary}
    print(f'load average after: {os.getloadavg()[0]:.2f}')
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
