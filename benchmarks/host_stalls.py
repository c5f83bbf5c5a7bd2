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
How often the host takes the CPU away from this machine (for the benchmarks' headers).

On a virtual machine the host can deschedule a virtual CPU without the guest seeing it
(no steal time in /proc/stat); a thread spinning on the clock sees it as a jump. A step,
tick or sleep that meets such a stall takes that much longer, whatever the code does:
the benchmarks print this probe next to their timings so the two can be told apart.

    python benchmarks/host_stalls.py [--seconds 5]

:class:`Watcher` runs, next to a benchmark, an otherwise idle process that sleeps in
5 ms steps and records every wake-up more than 1 ms late (wall-clock times): a stall
of the machine, since that process does nothing else. :func:`attribute` then says how
many of a loop's irregular intervals overlap one, and how many would by chance.
"""

import argparse
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

SLEEP = 0.005      # [s] the watcher's sleep
LATE = 0.001       # [s] a wake-up this much later than asked is recorded


def probe(seconds=2.0, gap=1e-4):
    """
    Spin on the clock for ``seconds``; return the stalls longer than ``gap`` [s].

    Returns a dict: ``rate`` [1/s], ``mean`` and ``max`` [ms], ``share`` of the time.
    """
    gaps = []
    last = start = time.perf_counter()
    while last - start < seconds:
        now = time.perf_counter()
        if now - last > gap:
            gaps.append(now - last)
        last = now
    if not gaps:
        return {'rate': 0.0, 'mean': 0.0, 'max': 0.0, 'share': 0.0, 'seconds': seconds}
    return {'rate': len(gaps) / seconds, 'mean': 1e3 * float(np.mean(gaps)),
            'max': 1e3 * max(gaps), 'share': sum(gaps) / seconds, 'seconds': seconds}


def describe(stalls):
    """Return the one-line summary of a :func:`probe` result."""
    return (f'host stalls seen by a spinning thread over {stalls["seconds"]:.0f} s: '
            f'{stalls["rate"]:.0f}/s, mean {stalls["mean"]:.2f} ms, max {stalls["max"]:.1f} ms, '
            f'{100 * stalls["share"]:.1f} % of the time (0 on a quiet machine)')




def watch(seconds, path):
    """Sleep in SLEEP steps for ``seconds``; append each late wake-up to ``path``."""
    end = time.time() + seconds
    with open(path, 'a', buffering=1) as out:    # a line per stall, kept if killed
        try:
            while time.time() < end:
                t = time.time()
                time.sleep(SLEEP)
                t_back = time.time()
                if t_back - t > SLEEP + LATE:
                    out.write(f'{t:.6f} {t_back:.6f}\n')
        except KeyboardInterrupt:   # Watcher.stop
            pass


class Watcher:
    """An idle process that records the machine's stalls while a benchmark runs."""

    def __init__(self, seconds):
        self._path = Path(tempfile.mkdtemp(prefix='kite_mpc_stalls_')) / 'stalls.txt'
        self._proc = subprocess.Popen([sys.executable, __file__, '--watch', str(self._path),
                                       '--seconds', str(seconds)])

    def stop(self):
        """Ask the watcher to write what it saw and end (SIGINT)."""
        if self._proc.poll() is None:
            self._proc.send_signal(signal.SIGINT)

    def stalls(self, timeout=10.0):
        """Return [(start, end)] [s, wall clock] once the watcher has finished."""
        try:
            self._proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        try:
            lines = self._path.read_text().splitlines()
        except OSError:
            return []
        return [tuple(float(x) for x in line.split()) for line in lines
                if len(line.split()) == 2]


def attribute(times, delta, stalls, tolerance, min_stall, seed=0):
    """
    Return how many intervals of ``times`` off by more than ``tolerance`` overlap a stall.

    ``times`` [s, wall clock] are event times (ticks, publications) meant to be delta
    apart; an interval is off when |interval - delta| > ``tolerance`` [s]; only the
    stalls longer than ``min_stall`` [s] count. The dict has ``off`` (intervals off),
    ``with_stall`` (of those, overlapping a stall) and ``chance``: the share of random
    windows of the same lengths, anywhere in the run, that overlap a stall (what
    independent events would give).
    """
    times = np.asarray(times, dtype=float)
    gaps = np.diff(times)
    idx = np.flatnonzero(np.abs(gaps - delta) > tolerance)
    spans = np.array(stalls, dtype=float).reshape(-1, 2)
    spans = spans[spans[:, 1] - spans[:, 0] - SLEEP > min_stall]

    def overlaps(a, b):
        return bool(np.any((spans[:, 0] < b) & (spans[:, 1] > a)))
    hit = sum(overlaps(times[i], times[i + 1]) for i in idx)
    chance = float('nan')
    if idx.size and times.size > 1:
        rng = np.random.default_rng(seed)
        lengths = rng.choice(gaps[idx], 2000)
        starts = rng.uniform(times[0], times[-1] - lengths)
        chance = float(np.mean([overlaps(a, a + w) for a, w in zip(starts, lengths)]))
    return {'intervals': int(gaps.size), 'off': int(idx.size), 'with_stall': int(hit),
            'chance': chance, 'tolerance': tolerance, 'min_stall': min_stall,
            'stalls': int(spans.shape[0]),
            'longest_stall': float(np.max(spans[:, 1] - spans[:, 0])) if spans.size else 0.0}


def describe_attribution(a, what='intervals'):
    """Return the one-line summary of an :func:`attribute` result."""
    head = (f'{a["off"]} of {a["intervals"]} {what} off by > {1e3 * a["tolerance"]:g} ms')
    tail = (f'{a["stalls"]} stalls > {1e3 * a["min_stall"]:g} ms (longest '
            f'{1e3 * a["longest_stall"]:.0f} ms) of an idle process sleeping '
            f'{1e3 * SLEEP:.0f} ms steps')
    if not a['off']:
        return f'{head}; the watcher saw {tail}'
    return (f'{head}, {a["with_stall"]} of them ({100 * a["with_stall"] / a["off"]:.0f} %) '
            f'overlap one of the {tail} ({100 * a["chance"]:.0f} % would by chance)')


if __name__ == '__main__':
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[1])
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--watch', default='', help='run as the idle watcher, write to this file')
    args = ap.parse_args()
    if args.watch:
        watch(args.seconds, args.watch)
    else:
        print(describe(probe(args.seconds)))
