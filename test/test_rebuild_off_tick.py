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
A run-time rebuild of the solver keeps off the ticks' way (issue 41), core parts.

The compiled-code cache's index: a cache hit loads the library without generating its
source (the whole Fatrop solver's code generation cost ~0.1-0.2 s on every rebuild) and
without building CasADi's plugin; an edited writer or a removed library misses. The
OffTickGate: a paced thread's Python never runs while a tick is under way, and a tick
that does not come never stops it. The node side (a rebuild while flying beside two
busy processes) is test_nodes_controller.py's rebuild test and benchmarks/rebuild_ticks.py.
"""

from dataclasses import replace
import json
import subprocess
import sys
import threading
import time

import casadi as ca
import pytest

from kite_mpc import casadi_internals, codegen, workers
from kite_mpc.mpc_params import MpcParams
from kite_mpc.ocp import KiteOcp

SOURCE = 'double kite_index_test(double x) { return 2.0 * x; }\n'


def _writer(calls, fingerprint=b'v1', source=SOURCE):
    def write(path):
        calls.append(path)
        path.write_text(source)
    write.fingerprint = lambda: fingerprint
    return write


def test_an_index_hit_loads_the_library_without_writing_its_source(tmp_path):
    calls = []
    first, compiled = codegen.compile_cached('kite_index_test', _writer(calls), tmp_path,
                                             'gcc', '-O0')
    assert compiled and len(calls) == 1 and list(tmp_path.glob('kite_index_test_*.key'))
    again, compiled = codegen.compile_cached('kite_index_test', _writer(calls), tmp_path,
                                             'gcc', '-O0')
    assert (again, compiled, len(calls)) == (first, False, 1)      # no source written
    # another fingerprint: the source is written and hashed (same content: no compile)
    same, compiled = codegen.compile_cached('kite_index_test', _writer(calls, b'v2'),
                                            tmp_path, 'gcc', '-O0')
    assert (same, compiled, len(calls)) == (first, False, 2)
    # other flags are another key; a library gone from behind its entry is rebuilt
    assert codegen.compile_cached('kite_index_test', _writer(calls), tmp_path, 'gcc',
                                  '-O1')[1]
    first.unlink()
    rebuilt, compiled = codegen.compile_cached('kite_index_test', _writer(calls), tmp_path,
                                               'gcc', '-O0')
    assert compiled and rebuilt == first and rebuilt.exists()


def test_an_index_entry_naming_another_file_is_not_followed(tmp_path):
    calls = []
    lib, _ = codegen.compile_cached('kite_index_test', _writer(calls), tmp_path, 'gcc', '-O0')
    (index,) = tmp_path.glob('kite_index_test_*.key')
    (tmp_path / 'elsewhere.so').write_bytes(lib.read_bytes())
    index.write_text('elsewhere.so\n')
    assert codegen.compile_cached('kite_index_test', _writer(calls), tmp_path, 'gcc',
                                  '-O0') == (lib, False)
    assert len(calls) == 2          # the source was written again, the entry repaired
    assert index.read_text().strip() == lib.name


def test_a_cached_generated_solver_is_loaded_without_code_generation_or_the_plugin(
        tmp_path, monkeypatch):
    prm = replace(MpcParams(), intervals=2, horizon=0.4, jit=True, jit_flags='-O0',
                  cache_dir=str(tmp_path), generated_solver=True)
    first = KiteOcp(prm)
    assert first.solver_code == 'generated' and first.compiled
    generated, nlpsol = [], []
    real_writer, real_nlpsol = casadi_internals.generated_solver_writer, ca.nlpsol
    monkeypatch.setattr(casadi_internals, 'generated_solver_writer',
                        lambda solver: generated.append(solver) or real_writer(solver))
    monkeypatch.setattr(ca, 'nlpsol', lambda *a: nlpsol.append(a[:2]) or real_nlpsol(*a))
    second = KiteOcp(prm)
    assert second.solver_code == 'generated' and second.compiled == []
    assert generated == [] and nlpsol == [], (generated, nlpsol)
    assert second.libraries == first.libraries
    # the portable path still builds the plugin (it runs it)
    plain = KiteOcp(replace(prm, jit=False))
    assert plain.solver_code == 'plugin' and len(nlpsol) == 1


def _tick_and_work(gate, ticks=12, work_calls=200_000, busy=0.01, period=0.05):
    """Tick ``ticks`` times (busy ``busy`` s each); count the paced calls in and out of ticks."""
    state = {'busy': False}
    counts = [0, 0]        # [outside a tick, inside one]

    def ticker():
        for _ in range(ticks):
            gate.tick_started()
            state['busy'] = True
            time.sleep(busy)
            state['busy'] = False
            gate.tick_done()
            time.sleep(period - busy)

    def call():
        counts[state['busy']] += 1

    thread = threading.Thread(target=ticker)
    thread.start()
    time.sleep(0.002)
    t = time.monotonic()
    with gate.paced():
        for _ in range(work_calls):
            call()
    seconds = time.monotonic() - t
    thread.join()
    return counts, seconds


@pytest.mark.wallclock
def test_a_paced_thread_runs_no_python_while_a_tick_is_under_way():
    gate = workers.OffTickGate(0.05, lead=0.01)
    ticks = 12
    counts, _ = _tick_and_work(gate, ticks=ticks)
    # the gate pauses a paced thread at its next Python call: a call already under way
    # when a tick starts (the thread preempted between the gate's check and the call's
    # body, as beside busy processes) ends inside it: at most one per tick. Ungated, the
    # thread runs thousands of calls inside the ticks' 10 ms each.
    assert counts[1] <= ticks and sum(counts) == 200_000, counts
    assert gate.pauses >= 2


@pytest.mark.wallclock
def test_a_paced_thread_is_not_stopped_when_the_ticks_stop():
    gate = workers.OffTickGate(0.05, lead=0.01)
    gate.tick_started()
    gate.tick_done()
    time.sleep(0.06)            # the next tick was due and did not come
    calls = []

    def call():              # a Python call: where a paced thread checks the gate
        calls.append(None)
    t = time.monotonic()
    with gate.paced():
        for _ in range(100_000):
            call()
    assert len(calls) == 100_000 and time.monotonic() - t < 1.0 and gate.pauses == 0


def test_the_gate_refuses_a_lead_that_leaves_no_time():
    with pytest.raises(ValueError):
        workers.OffTickGate(0.05, lead=0.05)
    with pytest.raises(ValueError):
        workers.OffTickGate(0.0)


def _c_call_of(seconds):
    """Return a C call that holds the interpreter for about ``seconds`` (sum over a range)."""
    n = 200_000
    t = time.perf_counter()
    sum(range(n))
    n = max(1000, int(n * seconds / max(1e-6, time.perf_counter() - t)))
    return lambda: sum(range(n))


#: a process of its own that sleeps to the same schedule: how late the machine wakes a
#: sleeper in the same window (no interpreter shared with the gate's work)
_FLOOR = '''
import json, sys, time
period, ticks = float(sys.argv[1]), int(sys.argv[2])
due, late = time.monotonic() + period, []
for _ in range(ticks):
    time.sleep(max(0.0, due - time.monotonic()))
    late.append(time.monotonic() - due)
    due += period
print(json.dumps(late))
'''


@pytest.mark.wallclock
def test_a_c_call_that_held_the_interpreter_before_starts_only_where_it_fits():
    period, ticks, hold = 0.05, 20, 0.012
    gate = workers.OffTickGate(period, lead=0.005)
    work = _c_call_of(hold)
    late = []
    stop = threading.Event()

    def ticker():        # on a schedule: how late each tick got the interpreter
        due = time.monotonic() + period
        for _ in range(ticks):
            time.sleep(max(0.0, due - time.monotonic()))
            late.append(time.monotonic() - due)
            gate.tick_started()
            time.sleep(0.005)
            gate.tick_done()
            due += period
        stop.set()

    thread = threading.Thread(target=ticker)
    with gate.paced():
        work()                     # timed once: from now on it waits for its room
        floor = subprocess.Popen([sys.executable, '-c', _FLOOR, str(period), str(ticks)],
                                 stdout=subprocess.PIPE, text=True)
        thread.start()
        while not stop.is_set():
            work()
    thread.join()
    floor_late = json.loads(floor.communicate(timeout=30)[0])
    assert gate.room(sum) >= hold
    # ungated (or the C call not placed) 18-19 of the 20 ticks wait 6-12 ms for it; a busy
    # machine wakes the floor's sleeper late too: those are not the gate's. Beside busy
    # processes a C call can take twice the time the gate measured before: two ticks of 20
    # allowed (a suite beside two busy processes failed this once with one allowed)
    count = sum(x > 0.5 * hold for x in late)
    floor_count = sum(x > 0.5 * hold for x in floor_late)
    assert count <= floor_count + 2, ([round(x * 1e3, 1) for x in late],
                                      [round(x * 1e3, 1) for x in floor_late])
