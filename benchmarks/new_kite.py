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
A new kite through the nodes (issue 37 item 5): docs/new-kite.md's path on the stranger kite.

    python benchmarks/new_kite.py [--seeds 3] [--excite 60] [--flight 60]

On ``benchmarks/kites/stranger.yaml`` (a kite no shipped YAML knows; the plant gets its
truth, the ground its data sheet), every flight as installed processes on real DDS in a
claimed domain, per seed (``plant.seed``):

1. the ``excite`` flight: ``plant`` + ``guidance`` + ``recorder`` + ``excite``
   (``excitation.kind: rate``, 10 deg), and beside it, each in its own namespace, the
   shipped YAML's flight (``controller``, ``mpc.mode: auto``, the data sheet only) and
   K_GL alone at the stranger's best L0 (``mpc.mode: guidance``: issue 37's reference);
2. ``identify`` on the excite bag (``--params-file`` the data sheet): the profile;
3. the learning flight: ``controller`` with the data sheet and the profile,
   ``learning.enabled``, ``learning.file``;
4. the final flight: the same with the saved ``learning.file`` loaded.

Each flight's steady RMS d is computed from its bag's true states (``kite_state_true``,
capture + 5 s, as ``benchmarks/profile_check.py``), the roll-command rate from its
``mpc_decision``. Prints one line per seed and the ratios final / shipped and final /
K_GL alone.
``test/test_new_kite.py`` flies a short version of it.
"""

import argparse
from dataclasses import dataclass
import importlib.util
import math
from pathlib import Path
import signal
import sys
import tempfile
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
#: the stranger kite's parameter file (its data sheet and, for the plant, its truth)
STRANGER = ROOT / 'benchmarks' / 'kites' / 'stranger.yaml'
#: the excitation of step 1: into the rate limit (R T_r / 2 = 5 deg for 0.6 rad/s, 0.3 s)
EXCITE = {'excitation.kind': 'rate', 'excitation.amplitude': math.radians(10.0)}


def load_helpers():
    """Import test/ros_processes.py (the process helpers of the tests)."""
    if 'ros_processes' in sys.modules:
        return sys.modules['ros_processes']
    spec = importlib.util.spec_from_file_location('ros_processes',
                                                  ROOT / 'test' / 'ros_processes.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@dataclass
class Flight:
    """One flight's result: steady RMS d [m] (true state) and RMS roll-command rate."""

    steady_d: float        # [m] capture + 5 s, inf if never captured
    roll_rate: float       # [rad/s] RMS of the roll_cmd rate over the same stretch
    mpc_share: float       # [-] share of the mpc_decision ticks whose law was the MPC's


def stranger_values():
    """Return the parameter values the ground has: the shipped YAML + the stranger's."""
    from kite_mpc.evaluation.scenarios import default_config_file
    from kite_mpc.nodes import parameters as params
    values = params.load_layered(default_config_file())
    values.update(params.load_yaml_values(str(STRANGER)))
    return values


def warm(*files, learning=False):
    """
    Build the MPC of the shipped YAML + ``files`` once here: the JIT cache the nodes read.

    A cold compile takes 10-35 s on a loaded 2-core machine, while the node's plant flies
    without a command; built here first (as test/conftest.py does for the shipped YAML),
    the controller starts in seconds.
    """
    from kite_mpc.evaluation.scenarios import default_config_file
    from kite_mpc.nodes import parameters as params
    from kite_mpc.ocp import KiteOcp
    from kite_mpc.prediction_model import PredictionModel
    values = params.load_layered(default_config_file())
    for f in files:
        values.update(params.load_yaml_values(str(f)))
    values['learning.enabled'] = learning      # the learned residual is in the NLP
    prm = params.mpc_params(values)
    if prm.jit:
        KiteOcp(prm, PredictionModel.from_params(prm, params.kite_params(values),
                                                 values['mpc.sample_period']))


def flight_result(path, values):
    """Return the :class:`Flight` of a bag (true states, roll_cmd, mpc_decision)."""
    from kite_mpc.evaluation.metrics import capture_time, CaptureParams, rms, steady_state
    from kite_mpc.evaluation.scenarios import cached_path
    from kite_mpc.flightlog.log import read_flight
    from kite_mpc.guidance import GuidanceLaw
    from kite_mpc.nodes import parameters as params
    radius = values['kite.tether_length']
    law = GuidanceLaw(cached_path(params.path_params(values), radius),
                      params.kite_params(values), params.guidance_params(values), radius)
    flight = read_flight(path)
    tr = flight.true_states
    t = tr.time - tr.time[0]
    out = [law.compute(a, b, ad, bd) for a, b, ad, bd in zip(
        tr['azimuth'], tr['elevation'], tr['azimuth_rate'], tr['elevation_rate'])]
    d = [o.d if o.valid else math.nan for o in out]
    eta2 = [o.eta2 if o.valid else math.nan for o in out]
    t_c = capture_time(t, d, eta2, CaptureParams())
    if not math.isfinite(t_c):     # never captured: the share of all its ticks
        return Flight(math.inf, math.nan,
                      float(np.mean(np.asarray(flight.ticks.law) == 'mpc')))
    steady_d = rms(steady_state(t, d, t_c, 5.0))
    ticks = flight.ticks          # mpc_decision: every tick's law and command
    when = ticks.time + flight.t0 - (tr.time[0] + t_c + 5.0)
    after = when >= 0.0
    rate = math.nan
    if np.count_nonzero(after) > 2:
        # per tick over the nominal period (the stamps jitter by more than a tick's step)
        period = float(np.median(np.diff(when[after])))
        r = np.asarray(ticks.roll_cmd, dtype=float)[after]
        rate = float(np.sqrt(np.nanmean((np.diff(r) / period) ** 2)))
    share = float(np.mean(np.asarray(ticks.law)[after] == 'mpc')) if np.any(after) \
        else math.nan
    return Flight(steady_d, rate, share)


def _wait_all(processes, timeout):
    """Wait for every process to exit by itself; return their exit codes."""
    deadline = time.monotonic() + timeout
    codes = []
    for p in processes:
        try:
            codes.append(p.wait(max(1.0, deadline - time.monotonic())))
        except Exception:
            codes.append(None)
    return codes


def _fail(message, processes):
    raise RuntimeError(message + '\n' + '\n'.join(
        f'--- {p.name} ---\n{p.output()[-2500:]}' for p in processes))


def workflow(folder, seed=7, excite=40.0, flight=30.0, namespace='/new_kite',
             l0_sweep=(12.0, 16.0, 20.0), shipped=True, jit=True, kgl=False):
    """
    Fly docs/new-kite.md's path on the stranger kite; return a dict of the results.

    ``excite`` [s] the excite flight (the manoeuvre from 5 s to its end), ``flight`` [s]
    each controller flight. Keys: 'shipped', 'learning', 'final' (:class:`Flight`),
    'profile' (the identified file's text), 'learned' (the learn line of the mpc node),
    'files'. ``shipped`` False: no shipped YAML flight ('shipped' None); ``jit`` False:
    the controller flights with ``mpc.jit`` off (no compile: a check of the path, not of
    the tracking). ``kgl``: K_GL alone (``mpc.mode: guidance``, the data sheet's L0, the
    stranger's best) flown beside them too ('kgl'). Raises RuntimeError with the
    processes' output when a step fails.
    """
    from kite_mpc.flightlog import identify
    rp = load_helpers()
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    sheet = ['--params-file', str(STRANGER)]
    seeded = {'plant.seed': int(seed)}
    values = stranger_values()
    if shipped and jit:
        warm(STRANGER)
    # 1. the excite flight, the shipped YAML's flight beside it
    excite_bag, shipped_bag = folder / 'excite.mcap', folder / 'shipped.mcap'
    kgl_bag = folder / 'kgl.mcap'
    ns_e, ns_s = namespace + '_excite', namespace + '_shipped'
    manoeuvre = dict(EXCITE, **{'excitation.start': 5.0,
                                'excitation.duration': max(1.0, excite - 7.0)})
    compiled = {} if jit else {'mpc.jit': False}
    processes = [
        rp.RosProcess('recorder', ns_e, {'bag_file': str(excite_bag)}, sheet, folder),
        rp.RosProcess('plant', ns_e, seeded, sheet, folder),
        rp.RosProcess('guidance', ns_e, None, sheet, folder),
        rp.RosProcess('excite', ns_e, manoeuvre, sheet, folder)]
    if shipped:
        processes.append(rp.RosProcess('controller', ns_s, dict(
            seeded, bag_file=str(shipped_bag), run_duration=float(excite), **compiled),
            sheet, folder))
    if shipped and kgl:
        processes.append(rp.RosProcess('controller', namespace + '_kgl', dict(
            seeded, bag_file=str(kgl_bag), run_duration=float(excite),
            **{'mpc.mode': 'guidance'}, **compiled), sheet, folder))
    try:
        deadline = time.monotonic() + 60.0
        while 'excitation:' not in processes[3].output() and time.monotonic() < deadline:
            time.sleep(0.2)
        time.sleep(excite)
        shipped_code = max(_wait_all(processes[4:], 30.0), key=lambda c: c != 0) \
            if shipped else 0
    finally:
        codes = [p.stop(signal.SIGINT, timeout=15.0) for p in reversed(processes[:4])]
        for p in processes[4:]:
            p.stop(signal.SIGKILL)
    if codes[-1] != 0 or shipped_code != 0:
        _fail(f'excite flight: recorder {codes[-1]}, shipped controller {shipped_code}',
              processes)
    # 2. identify (the data sheet over the shipped YAML, as a user would)
    profile = folder / 'profile.yaml'
    args = [str(excite_bag), '--out', str(profile), '--params-file', str(STRANGER),
            '--l0-sweep', *map(str, l0_sweep)]
    if identify.main(args) != 0:
        raise RuntimeError(f'identify {" ".join(args)} failed')
    # 3. the learning flight, 4. the final flight (the saved profile loaded)
    learned = folder / 'learned.json'
    if jit:
        warm(STRANGER, profile, learning=True)
    both = sheet + ['--params-file', str(profile)]
    results = {'shipped': flight_result(shipped_bag, values) if shipped else None,
               'kgl': flight_result(kgl_bag, values) if shipped and kgl else None,
               'profile': profile.read_text(),
               'files': {'excite': excite_bag, 'profile': profile, 'learned': learned}}
    for label in ('learning', 'final'):
        path = folder / f'{label}.mcap'
        p = rp.RosProcess('controller', f'{namespace}_{label}', dict(
            seeded, bag_file=str(path), run_duration=float(flight), **compiled,
            **{'mpc.mode': 'auto', 'learning.enabled': True,
               'learning.file': str(learned)}), both, folder)
        try:
            code = p.wait(flight + 60.0)
        except Exception:
            code = None
        finally:
            p.stop(signal.SIGKILL)
        if code != 0 or not learned.exists():
            _fail(f'{label} flight: exit {code}, {learned} '
                  f'{"written" if learned.exists() else "missing"}', [p])
        if label == 'final':
            results['learned'] = next((line for line in p.output().splitlines()
                                       if 'learned profile loaded' in line
                                       or 'not loaded' in line), '')
        results[label] = flight_result(path, values)
    return results


def main(argv=None):
    """Fly the workflow for each seed; print one line per seed and the ratios."""
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('--seeds', type=int, default=3)
    p.add_argument('--excite', type=float, default=60.0, help='[s] the excite flight')
    p.add_argument('--flight', type=float, default=60.0, help='[s] each controller flight')
    args = p.parse_args(argv)
    rp = load_helpers()
    import os
    domain, lock = rp.claim_domain_id()
    os.environ['ROS_DOMAIN_ID'] = str(domain)
    folder = Path(tempfile.mkdtemp(prefix='kite_mpc_new_kite_'))
    ratios, best = [], []
    try:
        for seed in range(1, args.seeds + 1):
            r = workflow(folder / f'seed{seed}', seed, args.excite, args.flight, kgl=True)
            s, f, learning, k = r['shipped'], r['final'], r['learning'], r['kgl']
            best.append((f.steady_d / k.steady_d, f.roll_rate / k.roll_rate))
            ratios.append((f.steady_d / s.steady_d, f.roll_rate / s.roll_rate))
            print(f'seed {seed}: steady RMS d K_GL alone {k.steady_d:.2f} m '
                  f'({math.degrees(k.roll_rate):.1f} deg/s; final / K_GL {best[-1][0]:.2f}, '
                  f'roll rate {best[-1][1]:.2f}), shipped {s.steady_d:.2f} m, learning flight '
                  f'{learning.steady_d:.2f} m, final {f.steady_d:.2f} m (x{ratios[-1][0]:.2f}); '
                  f'roll-command rate {math.degrees(s.roll_rate):.1f} / '
                  f'{math.degrees(learning.roll_rate):.1f} / {math.degrees(f.roll_rate):.1f} '
                  f'deg/s; MPC share {s.mpc_share:.0%} / {learning.mpc_share:.0%} / '
                  f'{f.mpc_share:.0%}; {r["learned"].split("]: ")[-1]}', flush=True)
    finally:
        rp.kill_leftovers()
        lock.close()
    d, rate = np.array(ratios).T
    flown = np.isfinite(rate)      # the shipped flight captured (a ratio to compare)
    worst = np.max(d[flown]) if np.any(flown) else math.nan
    print(f'final / shipped: steady RMS d {np.mean(d[flown]):.2f} (max {worst:.2f}) over the '
          f'{np.count_nonzero(flown)} seeds the shipped YAML captured on '
          f'({np.count_nonzero(~flown)} never captured), roll-command rate '
          f'{np.mean(rate[flown]):.2f}; files in {folder}')
    d, rate = np.array(best).T
    print(f'final / K_GL alone: steady RMS d {np.mean(d):.2f} (max {np.max(d):.2f}), '
          f'roll-command rate {np.mean(rate):.2f} (max {np.max(rate):.2f})')


if __name__ == '__main__':
    main()
