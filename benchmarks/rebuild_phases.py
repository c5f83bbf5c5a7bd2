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
Where a run-time rebuild of the MPC spends its time, phase by phase (core, no ROS).

    . scripts/env.sh
    python benchmarks/rebuild_phases.py [--repeats 3]

Builds ``MpcController`` as the mpc node's rebuild does, for the rebuild test's two
solvers (``mpc.intervals`` 12 with ``mpc.native_handoff`` and ``mpc.generated_solver``
off: CasADi's plugin on the compiled NLP; 20 with both on: the shipped generated
solver), on a warm cache (each is built once first), and prints per phase its wall
time and the calls into CasADi that took longest: the graph build in Python
(``KiteOcp._build_functions``, ``_build_nlp``), the solver (``solvers.build``: the
plugin, code generation, the cache, loading), the worker (``workers.start_worker``:
the native hand-off) and the whole build with the process's CPU time. A thread beside
it that sleeps 1 ms at a time records the longest time it waited for the GIL and a
CPU (``longest gap``). Not a test: numbers depend on the machine's load.
"""

import argparse
import cProfile
import pstats
import threading
import time


def _timed(owner, name, spent):
    """Wrap ``owner.name`` so that its wall time adds up in ``spent[name]``."""
    real = getattr(owner, name)

    def wrapper(*args, **kwargs):
        t = time.perf_counter()
        try:
            return real(*args, **kwargs)
        finally:
            spent[name] = spent.get(name, 0.0) + time.perf_counter() - t
    setattr(owner, name, wrapper)


class GapProbe:
    """A thread that sleeps 1 ms at a time; the longest interval it saw [s]."""

    def __init__(self):
        self.longest, self._stop = 0.0, threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        last = time.perf_counter()
        while not self._stop.is_set():
            time.sleep(0.001)
            now = time.perf_counter()
            self.longest, last = max(self.longest, now - last), now

    def reset(self):
        self.longest = 0.0

    def stop(self):
        self._stop.set()
        self._thread.join()


def main(argv=None):
    """Run the benchmark; return 0."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--repeats', type=int, default=3, help='builds of each solver')
    args = parser.parse_args(argv)

    from kite_mpc import mpc, ocp, solvers, workers
    from kite_mpc.nodes import parameters as params
    values = params.load_yaml_values(params.default_params_file())
    spent = {}
    _timed(ocp.KiteOcp, '_build_functions', spent)
    _timed(ocp.KiteOcp, '_build_nlp', spent)
    _timed(ocp.solvers, 'build', spent)
    _timed(mpc.workers, 'start_worker', spent)
    assert ocp.solvers is solvers and mpc.workers is workers

    def build(intervals, code):
        v = dict(values, **{'mpc.intervals': intervals, 'mpc.native_handoff': code,
                            'mpc.generated_solver': code})
        return mpc.MpcController(params.mpc_params(v), params.kite_params(v),
                                 lookahead=v['guidance.lookahead'],
                                 sample_period=v['mpc.sample_period'])

    cases = ((12, False), (20, True))
    for case in cases:        # warm the cache (and the index) first
        build(*case).close()
    probe = GapProbe()
    print(f'{"solver":34s}{"graph":>8s}{"nlp":>8s}{"solver":>8s}{"worker":>8s}{"total":>8s}'
          f'{"cpu":>8s}{"gap":>8s}   [ms]; the longest calls into CasADi')
    try:
        for case in cases:
            for _ in range(max(1, args.repeats)):
                spent.clear()
                probe.reset()
                profile = cProfile.Profile()
                cpu, t = time.process_time(), time.perf_counter()
                profile.enable()
                controller = build(*case)
                profile.disable()
                total, cpu = time.perf_counter() - t, time.process_time() - cpu
                controller.close()
                stats = pstats.Stats(profile).stats
                calls = sorted(((tt, fn[2]) for fn, (_, _, tt, _, _) in stats.items()
                                if 'casadi' in fn[2] or fn[0] == '~'), reverse=True)[:3]
                label = (f'N={case[0]} ' + ('generated, native hand-off' if case[1]
                                            else 'plugin (jit), Python worker'))
                print(f'{label:34s}' + ''.join(
                    f'{spent.get(k, 0.0) * 1e3:8.1f}' for k in
                    ('_build_functions', '_build_nlp', 'build', 'start_worker'))
                    + f'{total * 1e3:8.1f}{cpu * 1e3:8.1f}{probe.longest * 1e3:8.1f}   '
                    + ', '.join(f'{name.strip("<>")} {tt * 1e3:.0f}' for tt, name in calls))
    finally:
        probe.stop()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
